"""rosbag2-compatible MCAP bags: writer and reader-side summary (pure core, no rclpy).

A bag is a directory ``<bags>/<name>/`` holding

- ``<name>_0.mcap``: profile ``ros2``; one schema per type, encoding ``ros2msg`` with the
  complete definition (:func:`primitive_wbc.msg_defs.complete_definition`); one channel per
  topic, message encoding ``cdr``, channel metadata ``offered_qos_profiles`` (YAML, as rosbag2
  writes it) and ``topic_type_hash``; chunked, zstd-compressed, with a summary section
  (statistics, chunk and message indexes), so readers can seek and count without a scan.
- ``metadata.yaml``: rosbag2's bag information, version 9 (Jazzy): storage ``mcap``,
  ``duration`` / ``starting_time`` in ns, ``message_count``, ``topics_with_message_count``
  (name, type, ``serialization_format: cdr``, ``offered_qos_profiles`` as a list of profiles
  with policy names, ``type_description_hash``), ``relative_file_paths``, ``files``,
  ``custom_data``, ``ros_distro``.

The writer takes messages already CDR-serialized (the recorder subscribes with
``raw=True``), so this module never touches ROS. Times are integer nanoseconds; the
recorder passes sim time (the latest ``/clock``) as ``log_time``.

The readers check each chunk's CRC and skip a damaged chunk, reporting it
(:class:`DamagedChunk`, :func:`check_chunks`), and refuse a malformed ``metadata.yaml``
with :class:`BagFormatError` naming the file.
"""

from __future__ import annotations

import heapq
import io
import logging
import os
import struct
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, MessageIndex, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError, breakup_chunk

from primitive_wbc.mcap_writer import McapWriter
from primitive_wbc.msg_defs import complete_definition, type_hash

_log = logging.getLogger(__name__)

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"

#: rmw's "infinite" duration as rosbag2 writes it (RMW_DURATION_INFINITE).
INFINITE = {"sec": 9223372036, "nsec": 854775807}

_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = (
    "system_default",
    "automatic",
    "manual_by_node",
    "manual_by_topic",
    "unknown",
    "best_available",
)


def qos_profile(
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
    liveliness: str = "automatic",
    deadline: Mapping[str, int] | None = None,
    lifespan: Mapping[str, int] | None = None,
    liveliness_lease_duration: Mapping[str, int] | None = None,
) -> dict[str, Any]:
    """One offered QoS profile in rosbag2's metadata-v9 form (policy names, durations sec/nsec).

    Raises
    ------
    ValueError
        On an unknown policy name.
    """
    for value, names in (
        (reliability, _RELIABILITY),
        (durability, _DURABILITY),
        (history, _HISTORY),
        (liveliness, _LIVELINESS),
    ):
        if value not in names:
            raise ValueError(f"unknown QoS policy {value!r}, expected one of {names}")
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(deadline or INFINITE),
        "lifespan": dict(lifespan or INFINITE),
        "liveliness": liveliness,
        "liveliness_lease_duration": dict(liveliness_lease_duration or INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


def clock_stamp_ns(cdr: bytes) -> int:
    """The time in a CDR-serialized ``rosgraph_msgs/msg/Clock`` (or ``builtin_interfaces/Time``).

    Parameters
    ----------
    cdr
        The serialized message: 4-byte encapsulation header, then ``int32 sec, uint32 nanosec``.

    Returns
    -------
    int
        ``sec * 1e9 + nanosec``, ns.
    """
    if len(cdr) < 12:
        raise ValueError(f"a Clock message has 12 bytes, got {len(cdr)}")
    little = cdr[1] & 1
    sec, nanosec = struct.unpack_from("<iI" if little else ">iI", cdr, 4)
    return sec * 1_000_000_000 + nanosec


class SimClock:
    """The sim time that stamps a recording: ``/clock``, advanced between two ``/clock``
    messages by the header stamps of ``stamp_topics`` that are plausible.

    A header stamp is anyone's word (a stray publisher, a replay on the wrong domain): it
    becomes the sim time only if it is at most ``max_ahead_ns`` after the latest ``/clock``
    (0 before the first) and not earlier than the last accepted stamp of its topic. Otherwise
    the message is recorded at the current sim time and counted in :attr:`rejected`. A
    ``/clock`` that goes back (a simulation reset) starts the stamps over. ``/clock`` itself
    is always taken.

    Parameters
    ----------
    max_ahead_ns
        How far (ns, > 0) a header stamp may be ahead of the latest ``/clock``.
    """

    def __init__(self, max_ahead_ns: int) -> None:
        if not max_ahead_ns > 0:
            raise ValueError(f"max_ahead_ns must be > 0, got {max_ahead_ns}")
        self.max_ahead_ns = int(max_ahead_ns)
        #: ns, the log time of the next message
        self.now_ns = 0
        #: ns, the latest /clock (None before the first)
        self.clock_ns: int | None = None
        #: messages per topic whose header stamp was not taken as sim time
        self.rejected: dict[str, int] = {}
        self._last: dict[str, int] = {}

    def clock(self, t_ns: int) -> int:
        """A ``/clock`` message at ``t_ns`` (ns): the sim time now. Returns it."""
        if self.clock_ns is not None and t_ns < self.clock_ns:
            self._last.clear()
        self.clock_ns = self.now_ns = t_ns
        return t_ns

    def stamp(self, topic: str, t_ns: int | None) -> bool:
        """A message of ``topic`` with header stamp ``t_ns`` (ns; None: unreadable).

        Returns
        -------
        bool
            Whether the stamp was taken as the sim time (:attr:`now_ns`); if not, the message
            is recorded at :attr:`now_ns` as it was and counted in :attr:`rejected`.
        """
        last = self._last.get(topic)
        plausible = (
            t_ns is not None
            and t_ns <= (self.clock_ns or 0) + self.max_ahead_ns
            and (last is None or t_ns >= last)
        )
        if not plausible:
            self.rejected[topic] = self.rejected.get(topic, 0) + 1
            return False
        self._last[topic] = self.now_ns = t_ns
        return True


@dataclass
class TopicInfo:
    """A topic of a bag: name, type, offered QoS profiles and how many messages it holds."""

    name: str
    type: str
    offered_qos_profiles: list[dict[str, Any]] = field(default_factory=list)
    message_count: int = 0


@dataclass
class BagSummary:
    """What a bag holds (from ``metadata.yaml`` or the MCAP summary).

    Attributes
    ----------
    path
        The bag directory.
    topics
        Topic name -> :class:`TopicInfo`.
    start_ns, end_ns
        First and last ``log_time``, ns (sim time for this project's bags).
    """

    path: Path
    topics: dict[str, TopicInfo]
    start_ns: int
    end_ns: int
    files: list[str] = field(default_factory=list)
    size_bytes: int = 0
    #: False for an unfinished file (no summary section): counts are what could be read.
    complete: bool = True

    @property
    def duration_ns(self) -> int:
        """``end_ns - start_ns``, ns."""
        return self.end_ns - self.start_ns

    @property
    def message_count(self) -> int:
        """Messages in the bag, all topics."""
        return sum(t.message_count for t in self.topics.values())

    def counts(self) -> dict[str, int]:
        """Topic name -> message count."""
        return {name: t.message_count for name, t in self.topics.items()}


class BagWriter:
    """Write one rosbag2 MCAP bag: ``add_topic`` once per topic, ``write`` each message, ``close``.

    Parameters
    ----------
    path
        The bag directory to create (``bags/<name>``); it must not exist, as for ``ros2 bag
        record``. The MCAP file is ``<name>_0.mcap`` inside it.
    compression
        ``"zstd"`` (rosbag2's default for MCAP), ``"lz4"`` or ``"none"``.
    chunk_size
        MCAP chunk size, bytes.

    Examples
    --------
    >>> with BagWriter(tmp / "run") as bag:  # doctest: +SKIP
    ...     bag.add_topic("/clock", "rosgraph_msgs/msg/Clock", [qos_profile()])
    ...     bag.write("/clock", cdr_bytes, log_time_ns=1_000_000)
    """

    def __init__(
        self, path: Path | str, compression: str = "zstd", chunk_size: int = 1024 * 1024
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag directory {self.path} exists already")
        kinds = {"zstd": "zstd", "lz4": "lz4", "none": ""}
        if compression not in kinds:
            raise ValueError(f"compression must be one of {sorted(kinds)}, got {compression!r}")
        self.path.mkdir(parents=True)
        self.name = self.path.name
        self.mcap_name = f"{self.name}_0.mcap"
        self._stream = open(self.path / self.mcap_name, "wb")  # noqa: SIM115 (closed in close)
        self._writer = McapWriter(
            self._stream, chunk_size=chunk_size, compression=kinds[compression]
        )
        self._writer.start(profile="ros2", library="primitive_wbc.recording")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.topics: dict[str, TopicInfo] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._closed = False

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_topic(
        self, topic: str, type_name: str, offered_qos_profiles: Iterable[Mapping] | None = None
    ) -> None:
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type``); idempotent for the same type.

        Raises
        ------
        ValueError
            If the topic was registered with another type.
        FileNotFoundError
            If the type's definition is not installed.
        """
        if topic in self.topics:
            if self.topics[topic].type != type_name:
                raise ValueError(
                    f"{topic} is {self.topics[topic].type} in this bag, not {type_name}"
                )
            return
        profiles = [dict(p) for p in (offered_qos_profiles or [qos_profile()])]
        if type_name not in self._schemas:
            text = complete_definition(type_name)
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=text.encode()
            )
        metadata = {
            "offered_qos_profiles": yaml.safe_dump(profiles, sort_keys=False),
            "topic_type_hash": type_hash(type_name),
        }
        self._channels[topic] = self._writer.register_channel(
            topic=topic,
            message_encoding="cdr",
            schema_id=self._schemas[type_name],
            metadata=metadata,
        )
        self._sequence[topic] = 0
        self.topics[topic] = TopicInfo(topic, type_name, profiles)

    def write(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append one CDR-serialized message of a registered topic.

        Parameters
        ----------
        data
            The serialized message as received (encapsulation header included).
        log_time_ns
            When it was recorded, ns (sim time here); need not be monotonic across topics.
        publish_time_ns
            When it was published, ns; ``log_time_ns`` if not given.
        """
        if self._closed:
            raise RuntimeError(f"bag {self.path} is closed")
        channel = self._channels.get(topic)
        if channel is None:
            raise KeyError(f"{topic} is not a topic of this bag (add_topic first)")
        log_time_ns = int(log_time_ns)
        self._sequence[topic] += 1
        self._writer.add_message(
            channel_id=channel,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=self._sequence[topic],
        )
        self.topics[topic].message_count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def flush(self) -> None:
        """Put every complete chunk on disk (what a crash now would leave readable)."""
        self._writer.flush()

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    def counts(self) -> dict[str, int]:
        """Topic name -> messages written so far."""
        return {name: t.message_count for name, t in self.topics.items()}

    def summary(self) -> BagSummary:
        """What was written so far."""
        start = self._start_ns or 0
        return BagSummary(
            self.path, dict(self.topics), start, max(self._end_ns, start), [self.mcap_name]
        )

    def close(self) -> BagSummary:
        """Finish the MCAP file (summary section, footer) and write ``metadata.yaml``.

        Idempotent; returns the bag's summary.
        """
        summary = self.summary()
        if self._closed:
            return summary
        self._closed = True
        metadata = bag_metadata(summary)
        self._writer.add_metadata(
            "rosbag2",
            {"ros_distro": ROS_DISTRO, "serialized_metadata": yaml.safe_dump(metadata)},
        )
        self._writer.finish()
        self._stream.close()
        with open(self.path / METADATA_FILE, "w") as f:
            yaml.safe_dump(metadata, f, sort_keys=False)
        summary.size_bytes = (self.path / self.mcap_name).stat().st_size
        _log.info("closed bag %s: %d messages", self.path, summary.message_count)
        return summary


def bag_metadata(summary: BagSummary) -> dict[str, Any]:
    """The ``metadata.yaml`` document (rosbag2 v9) of a bag with one MCAP file."""
    return {
        "rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": summary.duration_ns},
            "starting_time": {"nanoseconds_since_epoch": summary.start_ns},
            "message_count": summary.message_count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.offered_qos_profiles,
                        "type_description_hash": type_hash(t.type),
                    },
                    "message_count": t.message_count,
                }
                for t in summary.topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": list(summary.files),
            "files": [
                {
                    "path": f,
                    "starting_time": {"nanoseconds_since_epoch": summary.start_ns},
                    "duration": {"nanoseconds": summary.duration_ns},
                    "message_count": summary.message_count,
                }
                for f in summary.files
            ],
            "custom_data": {},
            "ros_distro": ROS_DISTRO,
        }
    }


class BagFormatError(ValueError):
    """A bag's ``metadata.yaml`` or MCAP file is malformed; the message names the file."""


@dataclass
class DamagedChunk:
    """A chunk of an MCAP file that fails its CRC or does not decode: its messages are skipped.

    Attributes
    ----------
    number
        Position of the chunk in the file, from 0.
    offset
        Byte offset of the chunk record in the MCAP file.
    start_ns, end_ns
        Log-time range of the chunk's messages, ns (``None`` if unknown: an unfinished file
        whose chunk header is damaged too).
    reason
        Why the chunk cannot be read (CRC mismatch, does not decompress, ...).
    lost
        Topic -> messages in the chunk, from the message indexes that follow it (empty if
        the file has none).
    """

    number: int
    offset: int
    start_ns: int | None
    end_ns: int | None
    reason: str
    lost: dict[str, int] = field(default_factory=dict)

    def describe(self) -> str:
        """One line: where the chunk is, its time range, why it is damaged, what is lost."""
        if self.start_ns is None or self.end_ns is None:
            when = "log time unknown"
        else:
            when = f"log time {self.start_ns * 1e-9:.9f} to {self.end_ns * 1e-9:.9f} s"
        if self.lost:
            per_topic = ", ".join(f"{t} {n}" for t, n in sorted(self.lost.items()))
            what = f"{sum(self.lost.values())} messages lost ({per_topic})"
        else:
            what = "its messages are lost"
        return f"damaged chunk {self.number} at byte {self.offset} ({when}): {self.reason}; {what}"


def _load_metadata(meta: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of ``meta``, checked where readers use it.

    Raises
    ------
    BagFormatError
        Not YAML, or not the mapping rosbag2 writes; the message names the file.
    """
    try:
        doc = yaml.safe_load(meta.read_text())
    except UnicodeDecodeError as err:
        raise BagFormatError(f"{meta}: not a text file ({err})") from err
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = getattr(err, "problem", None) or str(err)
        reason = " ".join(f"{where}{problem}".split())  # one line
        raise BagFormatError(f"{meta}: not valid YAML ({reason})") from err

    def fail(msg: str) -> None:
        raise BagFormatError(f"{meta}: {msg}")

    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        fail("no 'rosbag2_bagfile_information' mapping (not a rosbag2 metadata file)")
    paths = info.get("relative_file_paths", [])
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        fail("relative_file_paths must be a list of file names")
    if not isinstance(info.get("message_count", 0), int):
        fail(f"message_count must be an integer, got {info.get('message_count')!r}")
    topics = info.get("topics_with_message_count", [])
    if not isinstance(topics, list):
        fail("topics_with_message_count must be a list")
    for k, t in enumerate(topics):
        name = t.get("topic_metadata", {}).get("name") if isinstance(t, dict) else None
        if not isinstance(t, dict) or not isinstance(name, str):
            fail(f"topics_with_message_count[{k}] has no topic_metadata.name")
        if not isinstance(t.get("message_count"), int):
            fail(f"topics_with_message_count[{k}] ({name}) has no integer message_count")
    return info


def resolve_bag(path: Path | str) -> tuple[Path, Path]:
    """``(bag directory, its MCAP file)`` for a bag directory or an ``.mcap`` file.

    Raises
    ------
    FileNotFoundError
        With a message naming what is missing.
    BagFormatError
        If the bag's ``metadata.yaml`` is malformed.
    """
    path = Path(path)
    if path.is_file() and path.suffix == ".mcap":
        return path.parent, path
    if not path.exists():
        raise FileNotFoundError(f"no bag at {path}: no such directory or .mcap file")
    if not path.is_dir():
        raise FileNotFoundError(f"{path} is neither a bag directory nor an .mcap file")
    meta = path / METADATA_FILE
    if meta.is_file():
        info = _load_metadata(meta)
        files = [path / f for f in info.get("relative_file_paths", [])]
        files = [f for f in files if f.suffix == ".mcap"]
        if files and files[0].is_file():
            return path, files[0]
    found = sorted(path.glob("*.mcap"))
    if not found:
        raise FileNotFoundError(f"{path} holds no .mcap file (is it a bag directory?)")
    return path, found[0]


def read_metadata(path: Path | str) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of a bag's ``metadata.yaml``.

    Raises
    ------
    FileNotFoundError
        No bag, or no ``metadata.yaml``.
    BagFormatError
        A malformed ``metadata.yaml``.
    """
    directory, _ = resolve_bag(path)
    meta = directory / METADATA_FILE
    if not meta.is_file():
        raise FileNotFoundError(f"{directory} has no {METADATA_FILE}")
    return _load_metadata(meta)


def read_summary(path: Path | str) -> BagSummary:
    """Counts per topic, types, QoS and time range of a bag, from its MCAP summary section.

    Uses the ``mcap`` package's reader (independent of the writer above); falls back to a
    scan of the messages if the file has no statistics (an unfinished recording). The
    summary does not look into the chunks: :func:`check_chunks` does.

    Raises
    ------
    FileNotFoundError
        If there is no bag at ``path``.
    BagFormatError
        A malformed ``metadata.yaml``, or a file that is not MCAP.
    """
    directory, mcap_path = resolve_bag(path)
    try:
        return _read_summary(directory, mcap_path)
    except McapError as err:
        summary = _scan_summary(directory, mcap_path)  # an unfinished file: what it holds
        if not summary.topics:
            raise BagFormatError(f"{mcap_path} is not a readable MCAP file: {err!r}") from err
        _log.warning(
            "%s is unfinished (%r): scanned %d messages", mcap_path, err, summary.message_count
        )
        return summary


def _read_summary(directory: Path, mcap_path: Path) -> BagSummary:
    with open(mcap_path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return _scan_summary(directory, mcap_path)
        stats = summary.statistics
        topics: dict[str, TopicInfo] = {}
        for cid, channel in sorted(summary.channels.items()):
            schema = summary.schemas.get(channel.schema_id)
            qos = yaml.safe_load(channel.metadata.get("offered_qos_profiles", "[]")) or []
            topics[channel.topic] = TopicInfo(
                channel.topic,
                schema.name if schema else "",
                qos,
                int(stats.channel_message_counts.get(cid, 0)),
            )
        return BagSummary(
            directory,
            topics,
            int(stats.message_start_time),
            int(stats.message_end_time),
            [mcap_path.name],
            mcap_path.stat().st_size,
        )


# ---------------------------------------------------------------- chunks, checked by CRC
#
# Every chunk of an MCAP file carries the CRC-32 of its uncompressed records. The readers
# below decompress each chunk, compare the CRC, and skip (and report) a chunk that fails, so
# that the intact chunks of a damaged file are still read: with the summary's chunk index
# for a finished file (the index sits in the summary section, apart from the chunks), by
# walking the records from the start for an unfinished one.

_MAGIC = b"\x89MCAP0\r\n"
_HEAD = 9  # a record's opcode (1 byte) and length (uint64 little-endian)

#: ``on_damage`` callback of the readers: called once per damaged chunk.
DamageCallback = Callable[[DamagedChunk], None]


def _log_damage(mcap_path: Path) -> DamageCallback:
    return lambda d: _log.warning("%s: %s (skipped)", mcap_path, d.describe())


def _decode_chunk(body: bytes) -> list[Any]:
    """The records in the chunk record whose body (after opcode and length) is ``body``.

    The CRC is checked unless the writer stored none (0, allowed by the MCAP format).

    Raises
    ------
    _ChunkDamage
        With the parsed chunk (``None`` if its header does not parse) and the reason.
    """
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    except Exception as err:  # noqa: BLE001 - a header that does not parse is damage
        reason = f"chunk header unreadable ({type(err).__name__}: {err})"
        raise _ChunkDamage(None, " ".join(reason.split())) from err
    try:
        return breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError as err:
        reason = f"CRC mismatch (stored {err.expected:#010x}, computed {err.actual:#010x})"
        raise _ChunkDamage(chunk, reason) from err
    except Exception as err:  # noqa: BLE001 - a chunk that does not decompress or parse
        reason = f"does not decode ({type(err).__name__}: {err})"
        raise _ChunkDamage(chunk, " ".join(reason.split())) from err


class _ChunkDamage(Exception):
    def __init__(self, chunk: Chunk | None, reason: str) -> None:
        super().__init__(reason)
        self.chunk, self.reason = chunk, reason


def _read_record(f: io.BufferedReader, offset: int) -> tuple[int, bytes] | None:
    """``(opcode, body)`` of the record at ``offset``; ``None`` where the file breaks off.

    A length beyond the end of the file (a record cut off, or a damaged length) is ``None``
    too, checked before reading.
    """
    f.seek(offset)
    head = f.read(_HEAD)
    if len(head) < _HEAD:
        return None
    length = struct.unpack_from("<Q", head, 1)[0]
    if length > os.fstat(f.fileno()).st_size - offset - _HEAD:
        return None
    return head[0], f.read(length)


def _indexed_counts(
    f: io.BufferedReader, index: ChunkIndex, channels: Mapping[int, Channel]
) -> dict[str, int]:
    """Topic -> messages in a chunk, from its message index records (outside the chunk)."""
    counts: dict[str, int] = {}
    for cid, offset in index.message_index_offsets.items():
        record = _read_record(f, offset)
        if record is None or record[0] != Opcode.MESSAGE_INDEX:
            continue
        try:
            entries = MessageIndex.read(ReadDataStream(io.BytesIO(record[1]))).records
        except Exception:  # noqa: BLE001 - a damaged index only loses the count
            continue
        topic = channels[cid].topic if cid in channels else f"channel {cid}"
        counts[topic] = counts.get(topic, 0) + len(entries)
    return counts


def _indexed_chunk(
    f: io.BufferedReader, index: ChunkIndex, number: int, channels: Mapping[int, Channel]
) -> list[Any] | DamagedChunk:
    """The records of the chunk a chunk index points to, or what is damaged in it.

    ``number`` is the chunk's position in the file (for the report).
    """
    record = _read_record(f, index.chunk_start_offset)
    try:
        if record is None or record[0] != Opcode.CHUNK:
            raise _ChunkDamage(None, "no chunk record at the offset the index gives")
        return _decode_chunk(record[1])
    except _ChunkDamage as damage:
        return DamagedChunk(
            number,
            index.chunk_start_offset,
            index.message_start_time,
            index.message_end_time,
            damage.reason,
            _indexed_counts(f, index, channels),
        )


def _chunk_indexes(f: io.BufferedReader) -> tuple[list[ChunkIndex], dict[int, Channel], dict]:
    """The chunk indexes (in file order), channels and schemas of a finished file.

    Empty if the file has no summary (an unfinished recording).
    """
    try:
        summary = make_reader(f).get_summary()
    except (McapError, EOFError, struct.error, ValueError):
        summary = None
    if summary is None:
        return [], {}, {}
    indexes = sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset)
    return indexes, dict(summary.channels), dict(summary.schemas)


def _walk(f: io.BufferedReader, on_damage: DamageCallback) -> Iterator[Any]:
    """Schema, Channel and Message records of a file read from its start, chunks checked.

    For a file without a chunk index (an unfinished recording): stops where the file breaks
    off; a damaged chunk is reported (with the counts of the message indexes that follow
    it) and skipped, and the walk goes on with the next record.
    """
    f.seek(0)
    if f.read(len(_MAGIC)) != _MAGIC:
        return
    channels: dict[int, Channel] = {}
    pending: DamagedChunk | None = None
    offset, number = len(_MAGIC), 0
    while True:
        record = _read_record(f, offset)
        if record is None:
            break
        opcode, body = record
        if pending is not None and opcode == Opcode.MESSAGE_INDEX:
            try:
                index = MessageIndex.read(ReadDataStream(io.BytesIO(body)))
                ch = channels.get(index.channel_id)
                topic = ch.topic if ch else f"channel {index.channel_id}"
                pending.lost[topic] = pending.lost.get(topic, 0) + len(index.records)
            except Exception:  # noqa: BLE001 - a damaged index only loses the count
                pass
        elif pending is not None:
            on_damage(pending)
            pending = None
        if opcode == Opcode.CHUNK:
            try:
                records = _decode_chunk(body)
            except _ChunkDamage as damage:
                c = damage.chunk
                start, end = (c.message_start_time, c.message_end_time) if c else (None, None)
                pending = DamagedChunk(number, offset, start, end, damage.reason)
                records = []
            number += 1
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.SCHEMA:
                    records = [Schema.read(stream)]
                elif opcode == Opcode.CHANNEL:
                    records = [Channel.read(stream)]
                else:
                    records = [McapMessage.read(stream, len(body))]
            except Exception as err:  # noqa: BLE001 - outside a chunk there is no CRC
                _log.warning("unreadable record at byte %d (%r): skipped", offset, err)
                records = []
        elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
            break
        else:
            records = []
        for r in records:
            if isinstance(r, Channel):
                channels[r.id] = r
            yield r
        offset += _HEAD + len(body)
    if pending is not None:
        on_damage(pending)


def check_chunks(path: Path | str) -> list[DamagedChunk]:
    """Decompress every chunk of a bag and check its CRC: the damaged chunks, in file order.

    Raises
    ------
    FileNotFoundError, BagFormatError
        As :func:`resolve_bag`.
    """
    _, mcap_path = resolve_bag(path)
    damaged: list[DamagedChunk] = []
    with open(mcap_path, "rb") as f:
        indexes, channels, _ = _chunk_indexes(f)
        if indexes:
            for number, index in enumerate(indexes):
                got = _indexed_chunk(f, index, number, channels)
                if isinstance(got, DamagedChunk):
                    damaged.append(got)
        else:
            for _ in _walk(f, damaged.append):
                pass
    return damaged


def _stream_messages(
    mcap_path: Path, on_damage: DamageCallback | None = None
) -> Iterable[tuple[Any, Any, Any]]:
    """``(schema, channel, message)`` records in file order, up to where the file breaks off.

    For a recording that was not closed (recorder killed): its complete chunks are readable,
    the chunk being filled when it died is lost; a damaged chunk is skipped.
    """
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(mcap_path, "rb") as f:
        for record in _walk(f, on_damage or _log_damage(mcap_path)):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, McapMessage) and record.channel_id in channels:
                channel = channels[record.channel_id]
                yield schemas.get(channel.schema_id), channel, record


def _scan_summary(directory: Path, mcap_path: Path) -> BagSummary:
    topics: dict[str, TopicInfo] = {}
    start, end = None, 0
    for schema, channel, message in _stream_messages(mcap_path):
        info = topics.setdefault(
            channel.topic, TopicInfo(channel.topic, schema.name if schema else "")
        )
        info.message_count += 1
        start = message.log_time if start is None else min(start, message.log_time)
        end = max(end, message.log_time)
    return BagSummary(
        directory,
        topics,
        start or 0,
        end,
        [mcap_path.name],
        mcap_path.stat().st_size,
        complete=False,
    )


def _indexed_messages(
    f: io.BufferedReader,
    indexes: list[ChunkIndex],
    channels: Mapping[int, Channel],
    wanted: set[int] | None,
    on_damage: DamageCallback,
) -> Iterator[tuple[int, Channel, McapMessage]]:
    """``(log_time, channel, message)`` in log-time order, reading one chunk at a time.

    A heap holds the chunks not yet read (keyed by their first log time) and the messages
    of those read: a chunk is read when the merge reaches its start time, so memory holds
    only the chunks that overlap in time. Ties go in file order.
    """
    heap: list[tuple[int, int, int, int, Any]] = []
    for number, index in enumerate(indexes):
        ids = set(index.message_index_offsets)
        if wanted is None or not ids or ids & wanted:
            heap.append((index.message_start_time, 0, index.chunk_start_offset, number, index))
    heapq.heapify(heap)
    while heap:
        log_time, kind, offset, number, item = heapq.heappop(heap)
        if kind == 1:
            yield log_time, channels[item.channel_id], item
            continue
        got = _indexed_chunk(f, item, number, channels)
        if isinstance(got, DamagedChunk):
            on_damage(got)
            continue
        for k, r in enumerate(got):
            if (
                isinstance(r, McapMessage)
                and r.channel_id in channels
                and (wanted is None or r.channel_id in wanted)
            ):
                heapq.heappush(heap, (r.log_time, 1, offset, k, r))


def iter_raw_messages(
    path: Path | str,
    topics: Iterable[str] | None = None,
    on_damage: DamageCallback | None = None,
) -> Iterable[tuple[str, str, int, bytes]]:
    """``(topic, type, log_time_ns, cdr bytes)`` of a bag in log-time order.

    Every chunk's CRC is checked: a damaged chunk is skipped and passed to ``on_damage``
    (default: a logged warning), so only intact messages come out. An unfinished file (no
    summary) is read up to where it breaks off and sorted in memory.
    """
    _, mcap_path = resolve_bag(path)
    on_damage = on_damage or _log_damage(mcap_path)
    wanted = None if topics is None else set(topics)
    with open(mcap_path, "rb") as f:
        indexes, channels, schemas = _chunk_indexes(f)
        if indexes:
            ids = None if wanted is None else {i for i, c in channels.items() if c.topic in wanted}
            for log_time, channel, message in _indexed_messages(
                f, indexes, channels, ids, on_damage
            ):
                schema = schemas.get(channel.schema_id)
                yield channel.topic, schema.name if schema else "", log_time, message.data
            return
    rows = [
        (message.log_time, i, channel.topic, schema.name if schema else "", message.data)
        for i, (schema, channel, message) in enumerate(_stream_messages(mcap_path, on_damage))
        if wanted is None or channel.topic in wanted
    ]
    for log_time, _, topic, type_name, data in sorted(rows):
        yield topic, type_name, log_time, data
