"""Damaged bags: a corrupted MCAP chunk is found by its CRC and skipped; a malformed
``metadata.yaml`` is one clear line. Bags are written in-process with ``BagWriter`` and
damaged where the independent ``mcap`` reader's chunk index says a chunk's data lies."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from primitive_wbc import bag_info, replay
from primitive_wbc.recording import (
    BagFormatError,
    BagWriter,
    check_chunks,
    iter_raw_messages,
    read_metadata,
    read_summary,
    resolve_bag,
)

PY = sys.executable
N_MSGS = 300
TOPICS = ("/joint_states", "/base_state")
DAMAGED = 2  # the chunk that gets corrupted (of about a dozen)


def _write_bag(path, keep_open: bool = False):
    """A bag of N_MSGS JointStates on two topics, 1 ms apart, in chunks of ~4 kB.

    Returns the writer (closed unless ``keep_open``) and the sent ``(topic, log_time_ns,
    cdr)`` rows. Random positions: the chunks do not compress to nothing.
    """
    rng = np.random.default_rng(3)
    sent = []
    bag = BagWriter(path, chunk_size=4000)
    for topic in TOPICS:
        bag.add_topic(topic, "sensor_msgs/msg/JointState")
    for i in range(N_MSGS):
        topic = TOPICS[1] if i % 3 == 0 else TOPICS[0]
        data = serialize_message(JointState(position=rng.normal(size=8).tolist()))
        t = 1_000_000 * (i + 1)
        bag.write(topic, data, t)
        sent.append((topic, t, data))
    if not keep_open:
        bag.close()
    return bag, sent


def _chunk_indexes(mcap_path):
    with open(mcap_path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    return sorted(indexes, key=lambda i: i.chunk_start_offset)


def _corrupt(mcap_path, index, n: int = 256) -> None:
    """XOR ``n`` bytes in the middle of a chunk's compressed data with non-zero bytes."""
    # chunk record: opcode u8, length u64, start u64, end u64, uncompressed size u64, crc u32,
    # compression (u32 length + text), data length u64, data
    data_start = index.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(index.compression) + 8
    assert index.compressed_size > n + 64
    start = data_start + (index.compressed_size - n) // 2
    raw = bytearray(mcap_path.read_bytes())
    noise = np.random.default_rng(5).integers(1, 256, n, dtype=np.uint8)
    raw[start : start + n] = (np.frombuffer(raw[start : start + n], np.uint8) ^ noise).tobytes()
    mcap_path.write_bytes(bytes(raw))


@pytest.fixture
def damaged(tmp_path):
    """A closed bag with chunk DAMAGED corrupted: (bag, sent rows, its chunk index)."""
    bag = tmp_path / "run"
    _, sent = _write_bag(bag)
    _, mcap_path = resolve_bag(bag)
    indexes = _chunk_indexes(mcap_path)
    assert len(indexes) > DAMAGED + 2
    _corrupt(mcap_path, indexes[DAMAGED])
    return bag, sent, indexes[DAMAGED]


def _in(index, t: int) -> bool:
    return index.message_start_time <= t <= index.message_end_time


def test_intact_bag_has_no_damage(tmp_path, capsys):
    _, sent = _write_bag(tmp_path / "ok")
    assert check_chunks(tmp_path / "ok") == []
    assert [(t, ts, d) for t, _, ts, d in iter_raw_messages(tmp_path / "ok")] == sent
    assert bag_info.main([str(tmp_path / "ok")]) == 0
    assert "damaged" not in capsys.readouterr().out


def test_bag_info_reports_the_damaged_chunk(damaged, capsys):
    bag, sent, index = damaged
    lost = [(topic, t) for topic, t, _ in sent if _in(index, t)]
    assert 0 < len(lost) < N_MSGS / 4
    assert bag_info.main([str(bag)]) == 1
    out = capsys.readouterr().out
    per_topic = ", ".join(f"{t} {sum(1 for x, _ in lost if x == t)}" for t in sorted(TOPICS))
    expected = (
        f"WARNING: damaged chunk {DAMAGED} at byte {index.chunk_start_offset} (log time "
        f"{index.message_start_time * 1e-9:.9f} to {index.message_end_time * 1e-9:.9f} s): "
        f"CRC mismatch (stored 0x"
    )
    lines = [line for line in out.splitlines() if "damaged" in line]
    assert len(lines) == 1 and lines[0].startswith(expected), out
    assert lines[0].endswith(f"; {len(lost)} messages lost ({per_topic})")
    assert f"Messages:          {N_MSGS}" in out  # the summary still counts what was written
    assert bag_info.main([str(bag), "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)
    (chunk,) = doc["damaged_chunks"]
    assert chunk["offset"] == index.chunk_start_offset and sum(chunk["lost"].values()) == len(lost)
    assert (chunk["start_ns"], chunk["end_ns"]) == (
        index.message_start_time,
        index.message_end_time,
    )


def test_replay_reads_only_the_intact_chunks(damaged):
    bag, sent, index = damaged
    reports = []
    rows = list(iter_raw_messages(bag, on_damage=reports.append))
    intact = [row for row in sent if not _in(index, row[1])]
    assert [(t, ts, d) for t, _, ts, d in rows] == intact  # same bytes, order, nothing else
    assert all(type_name == "sensor_msgs/msg/JointState" for _, type_name, _, _ in rows)
    (report,) = reports
    assert report.offset == index.chunk_start_offset and "CRC mismatch" in report.reason
    assert check_chunks(bag) == [report]
    # one topic: the same chunk is skipped, the other topic's messages are not touched
    rows = list(iter_raw_messages(bag, ["/base_state"], on_damage=reports.append))
    assert [(t, ts, d) for t, _, ts, d in rows] == [r for r in intact if r[0] == "/base_state"]
    assert len(reports) == 2


def test_replay_cli_plays_the_intact_chunks_with_a_warning(damaged):
    bag, sent, index = damaged
    n_intact = sum(1 for _, t, _ in sent if not _in(index, t))
    res = subprocess.run(
        [PY, "-m", "primitive_wbc.replay", str(bag), "--delay", "0", "--rate", "10"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "Traceback" not in res.stderr, res.stderr[-3000:]
    assert res.returncode == 1, res.stderr[-3000:]
    assert f"replayed {n_intact} messages of {bag}" in res.stdout
    warning = f"primitive_wbc_replay: WARNING: damaged chunk {DAMAGED} at byte "
    assert warning + f"{index.chunk_start_offset} (log time" in res.stderr
    assert f"1 damaged chunk(s) of {bag} skipped ({N_MSGS - n_intact} messages)" in res.stderr


def test_unfinished_recording_with_a_damaged_chunk(tmp_path):
    """No summary (recorder killed), and a damaged chunk: the walk skips it and goes on."""
    live, sent = _write_bag(tmp_path / "live", keep_open=True)
    live.flush()  # what is on disk when the process dies now
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    copy = crashed / "crashed_0.mcap"
    shutil.copy(tmp_path / "live" / "live_0.mcap", copy)
    live.close()
    # the copy is a prefix of the finished file: the finished file's index locates its chunks
    indexes = [
        i
        for i in _chunk_indexes(resolve_bag(tmp_path / "live")[1])
        if i.chunk_start_offset + i.chunk_length <= copy.stat().st_size
    ]
    assert len(indexes) > DAMAGED + 2
    _corrupt(copy, indexes[DAMAGED])
    on_disk = [row for row in sent if row[1] <= indexes[-1].message_end_time]
    intact = [row for row in on_disk if not _in(indexes[DAMAGED], row[1])]
    summary = read_summary(crashed)
    assert not summary.complete and summary.message_count == len(intact)
    reports = []
    rows = list(iter_raw_messages(crashed, on_damage=reports.append))
    assert [(t, ts, d) for t, _, ts, d in rows] == intact
    (report,) = reports
    assert (report.number, report.offset) == (DAMAGED, indexes[DAMAGED].chunk_start_offset)
    assert sum(report.lost.values()) == len(on_disk) - len(intact)  # from the message indexes
    assert check_chunks(crashed) == [report]


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("rosbag2_bagfile_information: {version: 9\n", "not valid YAML (line 2, column 1: "),
        ("- a\n- list\n", "no 'rosbag2_bagfile_information' mapping"),
        ("rosbag2_bagfile_information: 9\n", "no 'rosbag2_bagfile_information' mapping"),
        (
            "rosbag2_bagfile_information:\n  relative_file_paths: run_0.mcap\n",
            "relative_file_paths must be a list of file names",
        ),
        (
            "rosbag2_bagfile_information:\n  topics_with_message_count: [{message_count: 3}]\n",
            "topics_with_message_count[0] has no topic_metadata.name",
        ),
        (b"\xff\xfe\x00\x81 binary", "not a text file"),
    ],
)
def test_malformed_metadata_is_one_clear_line(tmp_path, capsys, text, reason):
    bag = tmp_path / "run"
    _write_bag(bag)
    meta = bag / "metadata.yaml"
    if isinstance(text, bytes):
        meta.write_bytes(text)
    else:
        meta.write_text(text)
    with pytest.raises(BagFormatError) as err:
        read_metadata(bag)
    assert str(err.value).startswith(f"{meta}: {reason}")
    for main, prog in (
        (bag_info.main, "primitive_wbc_bag_info"),
        (replay.main, "primitive_wbc_replay"),
    ):
        assert main([str(bag)]) == 2
        captured = capsys.readouterr()
        assert captured.err == f"{prog}: {err.value}\n"  # one line, naming the file
        assert "\n" not in str(err.value)


def test_malformed_metadata_cli_has_no_traceback(tmp_path):
    bag = tmp_path / "run"
    _write_bag(bag)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    res = subprocess.run(
        [PY, "-m", "primitive_wbc.bag_info", str(bag)], capture_output=True, text=True
    )
    assert res.returncode == 2
    assert res.stderr.startswith(f"primitive_wbc_bag_info: {bag / 'metadata.yaml'}: not valid YAML")
    assert "Traceback" not in res.stderr and res.stdout == ""
