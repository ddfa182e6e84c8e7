"""A chunked, indexed MCAP writer for a 1 kHz recorder (pure core: no ROS, no rclpy).

Written from the MCAP specification (https://mcap.dev/spec, format version 0): magic,
Header, a data section of Chunk records (each followed by its channels' MessageIndex
records) and Metadata, DataEnd, then a summary section (Schema, Channel, Statistics,
ChunkIndex and MetadataIndex groups, one SummaryOffset per group) and the Footer. What a
recording needs and no more: no attachments, one profile per file.

Why not ``mcap.writer.Writer``: its per-message path builds a record object and several
layers of Python calls, about 12 us per message here; a recorder inside the 1 kHz loop's
process (:mod:`primitive_wbc.composed`) writes two to five messages per 1 ms step, and
their cost was the largest share of the loop's overhead over the plain in-process loop
(``bench/bench_graph.py``). Here a message is one ``struct.pack_into`` and two appends, and
a full chunk is handed to a writer thread: zstd / lz4 compression and ``zlib.crc32``
release the GIL, so on a machine with a second core they run beside the loop.

Readers: the ``mcap`` package's reader reads these files (the tests check it), as any MCAP
reader should.
"""

from __future__ import annotations

import queue
import struct
import sys
import threading
import zlib
from array import array
from collections.abc import Mapping
from typing import BinaryIO

MAGIC = b"\x89MCAP0\r\n"


# record opcodes (spec: "Records")
OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

#: a Message record's opcode, length, channel_id, sequence, log_time, publish_time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = _MESSAGE_HEAD.size - 9  # bytes of the fixed fields after opcode + length
_RECORD_HEAD = struct.Struct("<BQ")

COMPRESSIONS = ("zstd", "lz4", "")

#: array("Q") holds native-order uint64 (8 bytes on every platform CPython supports)
_BIG_ENDIAN = sys.byteorder == "big"


def _string(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _string_map(m: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, content: bytes) -> bytes:
    return _RECORD_HEAD.pack(opcode, len(content)) + content


def _compressor(compression: str):
    """bytes -> compressed bytes for a chunk's ``compression`` field."""
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor().compress
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if compression == "":
        return bytes
    raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")


class _Chunk:
    """The chunk being filled: its records (the first ``n`` bytes of ``buf``) and, per
    channel, (log_time, offset) pairs.

    ``buf`` is allocated once at the chunk size and reused (the writer thread hands it back
    once written): grown record by record, a ``bytearray`` is reallocated at every ~12 % of
    growth, ~50 times per 1 MB chunk, each time possibly copying what it holds, on the
    loop's thread. (This buffer did not move the composed loop's tick p99. With the writer
    thread stubbed out that p99 was 1.01-1.07 x the in-process tick against 1.18-1.24 x
    with it, same process, interleaved; a later session measured 1.08-1.24 x stubbed out
    against 1.24-1.37 x, and neither 4 MB chunks nor a writer in a child process moved it
    beyond the machine's noise: the writer is not the whole difference.)
    """

    __slots__ = ("buf", "n", "index", "start", "end")

    def __init__(self, buf: bytearray) -> None:
        self.buf = buf
        self.n = 0
        self.index: dict[int, array] = {}
        self.start = -1
        self.end = 0

    def append(self, data) -> None:
        end = self.n + len(data)
        if end > len(self.buf):  # a record larger than the room left (a trajectory)
            self.buf.extend(bytes(end - len(self.buf)))
        self.buf[self.n : end] = data
        self.n = end


class McapWriter:
    """Write one MCAP file: ``start``, ``register_schema`` / ``register_channel``,
    ``add_message``, ``add_metadata``, ``finish``.

    Parameters
    ----------
    stream
        A binary file opened for writing; left open by :meth:`finish`.
    chunk_size
        Bytes of records after which a chunk is closed and handed to the writer thread.
    compression
        ``"zstd"``, ``"lz4"`` or ``""`` (none).

    Only the thread that calls ``add_message`` may call the other methods; the file is
    written by the writer thread from :meth:`start` until :meth:`finish` returns.
    """

    def __init__(self, stream: BinaryIO, chunk_size: int = 1024 * 1024, compression: str = "zstd"):
        self._compress = _compressor(compression)
        self._compression = compression
        self._stream = stream
        self._chunk_size = int(chunk_size)
        #: chunk buffers written and handed back by the writer thread, for reuse
        self._free: queue.SimpleQueue = queue.SimpleQueue()
        self._chunk = _Chunk(self._new_buffer())
        self._schemas: list[bytes] = []  # Schema records, for the summary
        self._channels: list[bytes] = []  # Channel records, for the summary
        self._channel_counts: dict[int, int] = {}
        self._n_messages = 0
        self._start = -1
        self._end = 0
        self._metadata: list[tuple[str, bytes]] = []
        # written by the writer thread only
        self._chunk_indexes: list[bytes] = []
        self._n_chunks = 0
        self._crc = 0  # of the data section so far
        self._offset = 0
        #: closed chunks on their way to the file: on a crash these are lost with the open one
        self._queue: queue.Queue = queue.Queue(maxsize=2)
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._finished = False

    # ---- the caller's thread ---------------------------------------------------------
    def start(self, profile: str, library: str) -> None:
        """Magic and Header; starts the writer thread."""
        self._write(MAGIC + _record(OP_HEADER, _string(profile) + _string(library)))
        self._thread = threading.Thread(target=self._run, name="mcap_writer", daemon=True)
        self._thread.start()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A Schema record (id from 1), in the current chunk and the summary; its id."""
        sid = len(self._schemas) + 1
        rec = _record(
            OP_SCHEMA,
            struct.pack("<H", sid)
            + _string(name)
            + _string(encoding)
            + struct.pack("<I", len(data))
            + bytes(data),
        )
        self._schemas.append(rec)
        self._chunk.append(rec)
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str]
    ) -> int:
        """A Channel record (id from 0), in the current chunk and the summary; its id."""
        cid = len(self._channels)
        rec = _record(
            OP_CHANNEL,
            struct.pack("<HH", cid, schema_id)
            + _string(topic)
            + _string(message_encoding)
            + _string_map(metadata),
        )
        self._channels.append(rec)
        self._channel_counts[cid] = 0
        self._chunk.append(rec)
        return cid

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """Append one Message record to the current chunk (closed once full)."""
        chunk = self._chunk
        offset = chunk.n
        end = offset + _MESSAGE_HEAD.size + len(data)
        buf = chunk.buf
        if end > len(buf):  # a message larger than the room left (a trajectory)
            buf.extend(bytes(end - len(buf)))
        _MESSAGE_HEAD.pack_into(
            buf,
            offset,
            OP_MESSAGE,
            _MESSAGE_FIELDS + len(data),
            channel_id,
            sequence,
            log_time,
            publish_time,
        )
        buf[offset + _MESSAGE_HEAD.size : end] = data
        chunk.n = end
        index = chunk.index.get(channel_id)
        if index is None:
            index = chunk.index[channel_id] = array("Q")
        index.append(log_time)
        index.append(offset)
        if chunk.start < 0 or log_time < chunk.start:
            chunk.start = log_time
        if log_time > chunk.end:
            chunk.end = log_time
        self._channel_counts[channel_id] += 1
        self._n_messages += 1
        if end >= self._chunk_size:
            self._close_chunk()

    def flush(self) -> None:
        """Write every closed chunk and flush the stream (the chunk being filled stays)."""
        self._queue.join()
        self._stream.flush()

    def add_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """A Metadata record, written after the last chunk (and indexed in the summary)."""
        self._metadata.append((name, _record(OP_METADATA, _string(name) + _string_map(metadata))))

    def finish(self) -> None:
        """The last chunk, the metadata, DataEnd, the summary section and the Footer.

        Raises whatever the writer thread met (e.g. a full disk), once."""
        if self._finished:
            return
        self._finished = True
        self._close_chunk()
        self._queue.put(None)
        if self._thread is not None:
            self._thread.join()
        if self._error is not None:
            raise self._error
        metadata_index = []
        for name, rec in self._metadata:
            metadata_index.append(
                _record(
                    OP_METADATA_INDEX, struct.pack("<QQ", self._offset, len(rec)) + _string(name)
                )
            )
            self._write(rec)
        self._write(_record(OP_DATA_END, struct.pack("<I", self._crc)))

        summary_start = self._offset
        groups: list[tuple[int, list[bytes]]] = [
            (OP_SCHEMA, self._schemas),
            (OP_CHANNEL, self._channels),
            (OP_STATISTICS, [self._statistics()]),
            (OP_CHUNK_INDEX, self._chunk_indexes),
            (OP_METADATA_INDEX, metadata_index),
        ]
        summary = bytearray()
        offsets = bytearray()
        for opcode, records in groups:
            if not records:
                continue
            begin = summary_start + len(summary)
            for rec in records:
                summary += rec
            offsets += _record(
                OP_SUMMARY_OFFSET,
                struct.pack("<BQQ", opcode, begin, summary_start + len(summary) - begin),
            )
        summary_offset_start = summary_start + len(summary)
        tail = bytes(summary + offsets)
        footer_head = _RECORD_HEAD.pack(OP_FOOTER, 20) + struct.pack(
            "<QQ", summary_start, summary_offset_start
        )
        crc = zlib.crc32(footer_head, zlib.crc32(tail))
        self._stream.write(tail + footer_head + struct.pack("<I", crc) + MAGIC)
        self._stream.flush()

    def _statistics(self) -> bytes:
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._channel_counts.items())
        return _record(
            OP_STATISTICS,
            struct.pack(
                "<QHIIIIQQ",
                self._n_messages,
                len(self._schemas),
                len(self._channels),
                0,  # attachments
                len(self._metadata),
                self._n_chunks,
                max(self._start, 0),
                self._end,
            )
            + struct.pack("<I", len(counts))
            + counts,
        )

    def _close_chunk(self) -> None:
        chunk = self._chunk
        if not chunk.n:
            return
        if chunk.index:  # a chunk of schema / channel records only keeps no times
            if self._start < 0 or chunk.start < self._start:
                self._start = chunk.start
            self._end = max(self._end, chunk.end)
        else:
            chunk.start = chunk.end = 0
        self._chunk = _Chunk(self._new_buffer())
        if self._error is not None:  # the writer thread failed: finish() raises it
            return
        self._queue.put(chunk)

    def _new_buffer(self) -> bytearray:
        """A chunk buffer: one the writer thread is done with, or a new one (the chunk
        size and room for the record that closes it)."""
        try:
            return self._free.get_nowait()
        except queue.Empty:
            return bytearray(self._chunk_size + 64 * 1024)

    # ---- the writer thread ----------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._offset += len(data)

    def _run(self) -> None:
        while True:
            chunk = self._queue.get()
            try:
                if chunk is None:
                    return
                if self._error is None:
                    try:
                        self._write_chunk(chunk)
                    except BaseException as exc:  # noqa: BLE001 (re-raised by finish)
                        self._error = exc
            finally:
                self._queue.task_done()

    def _write_chunk(self, chunk: _Chunk) -> None:
        raw = memoryview(chunk.buf)[: chunk.n]  # no longer written to: used in place
        compressed = self._compress(raw)
        start = self._offset
        head = struct.pack("<QQQI", chunk.start, chunk.end, len(raw), zlib.crc32(raw)) + _string(
            self._compression
        )
        self._write(
            _RECORD_HEAD.pack(OP_CHUNK, len(head) + 8 + len(compressed))
            + head
            + struct.pack("<Q", len(compressed))
        )
        self._write(compressed)
        chunk_length = self._offset - start
        index_offsets = bytearray()
        index_start = self._offset
        for cid, pairs in chunk.index.items():
            index_offsets += struct.pack("<HQ", cid, self._offset)
            if _BIG_ENDIAN:
                pairs.byteswap()
            body = pairs.tobytes()
            self._write(_record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(body)) + body))
        self._chunk_indexes.append(
            _record(
                OP_CHUNK_INDEX,
                struct.pack("<QQQQ", chunk.start, chunk.end, start, chunk_length)
                + struct.pack("<I", len(index_offsets))
                + bytes(index_offsets)
                + struct.pack("<Q", self._offset - index_start)
                + _string(self._compression)
                + struct.pack("<QQ", len(compressed), len(raw)),
            )
        )
        self._n_chunks += 1
        raw.release()  # (a bytearray with a view on it cannot grow)
        self._free.put(chunk.buf)  # back to the caller's thread, for a later chunk
