"""primitive_wbc.mcap_writer read back by the independent ``mcap`` reader, CRCs checked."""

import io
import os
import zlib

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from primitive_wbc.mcap_writer import McapWriter


def _write(compression: str, chunk_size: int, n: int = 3000) -> tuple[bytes, list]:
    out = io.BytesIO()
    w = McapWriter(out, chunk_size=chunk_size, compression=compression)
    w.start("ros2", "test")
    sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
    a = w.register_channel("/a", "cdr", sid, {"offered_qos_profiles": "[]"})
    b = w.register_channel("/b", "cdr", sid, {})
    sent = []
    for k in range(n):
        # /a at 1 kHz, /b at 1/3 of it and out of log-time order (stamps run back by 2 ms)
        data = bytes([k % 251]) * (50 + k % 700)
        w.add_message(a, 1_000_000 * k, data, 1_000_000 * k + 7, sequence=k)
        sent.append(("/a", 1_000_000 * k, data))
        if k % 3 == 0:
            t = max(0, 1_000_000 * (k - 2))
            w.add_message(b, t, k.to_bytes(4, "little"), t)
            sent.append(("/b", t, k.to_bytes(4, "little")))
    w.add_metadata("rosbag2", {"ros_distro": "jazzy"})
    w.finish()
    return out.getvalue(), sent


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_indexed_read_gives_every_message_with_its_times(compression):
    data, sent = _write(compression, chunk_size=16 * 1024)
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    assert summary.statistics.message_count == len(sent)
    assert summary.statistics.channel_message_counts == {0: 3000, 1: 1000}
    assert summary.statistics.message_start_time == 0
    assert summary.statistics.message_end_time == 2_999_000_000
    assert len(summary.chunk_indexes) == summary.statistics.chunk_count > 10
    assert {c.compression for c in summary.chunk_indexes} == {compression}
    assert [m.name for m in summary.metadata_indexes] == ["rosbag2"]
    assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [
        ("rosbag2", {"ros_distro": "jazzy"})
    ]
    # through the chunk and message indexes, in log-time order
    got = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=True)]
    times = [t for _, t, _ in got]
    assert times == sorted(times)
    assert sorted(got) == sorted(sent)
    # per topic, as a seek by topic reads it
    b = [m.data for _, _, m in make_reader(io.BytesIO(data)).iter_messages(topics=["/b"])]
    assert b == [d for t, _, d in sent if t == "/b"]
    # publish time and sequence as given
    first = next(make_reader(io.BytesIO(data)).iter_messages(topics=["/a"]))[2]
    assert (first.publish_time, first.sequence) == (7, 0)


def test_sequential_read_validates_the_data_section_and_summary_crcs():
    data, sent = _write("zstd", chunk_size=8 * 1024)
    records = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)
    names = {type(r).__name__ for r in records}
    assert {"Header", "Schema", "Channel", "Message", "MessageIndex", "DataEnd"} <= names
    assert {"Statistics", "ChunkIndex", "SummaryOffset", "Footer", "Metadata"} <= names
    assert sum(type(r).__name__ == "Message" for r in records) == len(sent)
    footer = records[-1]

    # summary CRC: the summary and summary offsets, then the footer up to its crc field
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start : -8 - 4])
    damaged = bytearray(data)
    damaged[200] ^= 0xFF  # inside the first chunk
    with pytest.raises(Exception, match="crc|CRC"):
        list(StreamReader(io.BytesIO(bytes(damaged)), validate_crcs=True).records)


def test_a_bad_compression_is_refused():
    with pytest.raises(ValueError, match="compression"):
        McapWriter(io.BytesIO(), compression="gzip")


def test_a_failing_stream_is_raised_by_finish():
    class Full(io.BytesIO):
        def write(self, b):
            if self.tell() > 4096:
                raise OSError(28, "No space left on device")
            return super().write(b)

    w = McapWriter(Full(), chunk_size=1024, compression="")
    w.start("ros2", "test")
    c = w.register_channel("/a", "cdr", 0, {})
    for k in range(100):
        w.add_message(c, k, bytes(200), k)
    with pytest.raises(OSError, match="No space"):
        w.finish()


def _writer_thread_cpus(placed_on: set[int], isolate: bool) -> set[int]:
    """The CPUs of a writer thread started by this thread held to ``placed_on``, after the
    composed loop's :func:`isolate_calling_thread` if ``isolate``."""
    from primitive_wbc.node_utils import isolate_calling_thread

    before = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, placed_on)
        w = McapWriter(io.BytesIO(), chunk_size=1024, compression="zstd")
        w.start("ros2", "test")
        if isolate:
            isolate_calling_thread()
        c = w.register_channel("/a", "cdr", 0, {})
        for k in range(20):  # chunks for the thread
            w.add_message(c, k, bytes(200), k)
        w.flush()
        placed = os.sched_getaffinity(w._thread.native_id)
        w.finish()
    finally:
        os.sched_setaffinity(0, before)
    assert os.sched_getaffinity(0) == before
    return placed


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_writer_thread_leaves_the_loops_cpu():
    """Started in the composed loop's process (held to one CPU by the bring-up), the writer
    thread runs on the others once the loop has isolated its thread: the compression of a
    full chunk does not preempt the 1 kHz step. In a recorder process of its own (placed on
    the CPUs the loop is not on) it stays where its process is."""
    cpus = sorted(os.sched_getaffinity(0))
    loop_cpu = cpus[0]
    placed = _writer_thread_cpus({loop_cpu}, isolate=True)
    assert loop_cpu not in placed and placed <= set(range(os.cpu_count()))
    recorder_cpus = set(cpus[1:])
    assert _writer_thread_cpus(recorder_cpus, isolate=False) == recorder_cpus


def test_messages_larger_than_a_chunk_and_reused_buffers():
    """Chunk buffers are allocated once at the chunk size and reused once written: a message
    larger than the room left grows the buffer, and no byte of an earlier chunk (a larger
    one, written into the same buffer) leaks into a later one."""
    out = io.BytesIO()
    w = McapWriter(out, chunk_size=4096, compression="zstd")
    w.start("ros2", "test")
    sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
    a = w.register_channel("/a", "cdr", sid, {})
    sent = []
    for k in range(400):
        size = 300_000 if k % 37 == 5 else 40 + (k * 97) % 3000  # 300 kB: > 4 kB + 64 kB
        data = bytes([(k * 7) % 256]) * size
        w.add_message(a, 1_000_000 * k, data, 1_000_000 * k)
        sent.append(data)
    w.finish()
    reader = make_reader(io.BytesIO(out.getvalue()), validate_crcs=True)
    got = [m.data for _, _, m in reader.iter_messages(log_time_order=True)]
    assert got == sent
    assert reader.get_summary().statistics.chunk_count > 100
