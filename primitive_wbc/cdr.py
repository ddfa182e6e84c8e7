"""CDR without the per-field conversion: the 1 kHz publish and take paths of the graph.

rclpy's ``publish(msg)`` converts the Python message field by field on every call
(~13 us for a WrenchStamped, ~20 us for a 29-joint JointState here); ``publish(bytes)``
of an already serialized message costs ~1.3 and ~6 us. The same holds on the taking side:
a typed subscription builds a Python message per sample, a ``raw=True`` one hands over the
bytes.

- :class:`RawMessage` (publishing) serializes a template message once (CDR, via
  ``rclpy.serialization``), finds the byte offsets of its stamps and of the float64 blocks
  that change every step (by sentinel values), and exposes the blocks as numpy views on one
  ``bytearray``. Per step: write the views, publish ``bytes(buffer)``. The layout is
  verified at construction by deserializing a patched buffer. Only fixed-size content may
  change (names and frame ids are fixed in the template).
- :class:`CdrReader` (taking) reads the float64 blocks of a serialized message as numpy
  views on the received bytes, from a schema of the message's fields (:data:`JOINT_STATE`,
  :data:`ODOMETRY`, :data:`CONTACT_WRENCHES`, :data:`ROBOT_STATE`). It walks the CDR layout
  once (XCDR1, little endian: a primitive is aligned to its size, counted from the end of the
  4-byte encapsulation header; a string is a uint32 length including the terminating NUL,
  then the bytes; a sequence a uint32 count, then the items) and afterwards only checks
  that the bytes that fix the layout (frame ids, names, counts) are unchanged.

Pure Python: no node, only ``rclpy.serialization``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

_SEC, _NANOSEC = 0x5EC0_5EC1, 0x0A5E_C0A5  # sentinel stamp (sec + k for the k-th stamp)
_ORIGIN = 4  # CDR alignment is counted from the end of the encapsulation header
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


class RawMessage:
    """A serialized message with writable stamps and float64 blocks.

    Parameters
    ----------
    template : ROS message
        Fully set up message (names, frame ids, array lengths); its stamp fields must be
        reachable by ``stamp_paths`` and each block's first element set by ``blocks``.
    stamp_paths : str or sequence of str
        Attribute path(s) of the ``builtin_interfaces/Time`` fields to patch
        (``"header.stamp"``); :meth:`set_stamp` writes all of them.
    blocks : dict[str, tuple[callable, callable, int]] or (..., int, str)
        name -> (set_first(msg, value), get_all(msg) -> sequence of numbers, length[, dtype]).
        Each block is ``length`` consecutive values of ``dtype`` (default ``"<f8"``; also
        ``"<i4"``, ``"<u4"``, ``"<i8"``, ``"<u8"``) in the CDR stream (a Point and a
        Quaternion, a Vector3 pair, a float64[] sequence, a Time's sec and nanosec).
    """

    def __init__(self, template, stamp_paths: str | Sequence[str], blocks: dict):
        self.msg_type = type(template)
        paths = (stamp_paths,) if isinstance(stamp_paths, str) else tuple(stamp_paths)
        for k, path in enumerate(paths):
            stamp = _resolve(template, path)
            stamp.sec, stamp.nanosec = _SEC + k, _NANOSEC
        blocks = {name: _block(spec) for name, spec in blocks.items()}
        for k, (set_first, _, _, dtype) in enumerate(blocks.values()):
            set_first(template, _sentinel(k, dtype))
        raw = serialize_message(template)
        if raw[:2] != b"\x00\x01":
            raise RuntimeError("expected little-endian CDR (encapsulation 0x0001)")
        self.buffer = bytearray(raw)
        self._stamp_offsets = [
            _find_once(raw, struct.pack("<iI", _SEC + k, _NANOSEC)) for k in range(len(paths))
        ]
        self.views: dict[str, np.ndarray] = {}
        for k, (name, (_, _, length, dtype)) in enumerate(blocks.items()):
            pattern = np.array([_sentinel(k, dtype)], dtype=dtype).tobytes()
            offset = _find_once(raw, pattern)
            self.views[name] = np.frombuffer(self.buffer, dtype=dtype, count=length, offset=offset)
        self._check(paths, blocks)
        self.set_stamp(0, 0)
        for view in self.views.values():
            view[:] = 0.0

    def _check(self, paths: tuple[str, ...], blocks: dict) -> None:
        rng = np.random.default_rng(0)
        expected = {}
        for name, view in self.views.items():
            if view.dtype.kind == "f":
                expected[name] = rng.normal(size=view.shape)
            else:
                expected[name] = rng.integers(0, 1000, size=view.shape).astype(view.dtype)
            view[:] = expected[name]
        self.set_stamp(12345, 678)
        msg = deserialize_message(bytes(self.buffer), self.msg_type)
        for path in paths:
            stamp = _resolve(msg, path)
            if (stamp.sec, stamp.nanosec) != (12345, 678):
                raise RuntimeError(f"{self.msg_type.__name__}: stamp layout check failed")
        for name, (_, get_all, _, dtype) in blocks.items():
            if not np.array_equal(np.asarray(get_all(msg), dtype=dtype), expected[name]):
                raise RuntimeError(f"{self.msg_type.__name__}: layout check failed for {name}")

    def set_stamp(self, sec: int, nanosec: int) -> None:
        """Write the stamp(s) (s, ns)."""
        for offset in self._stamp_offsets:
            _STAMP.pack_into(self.buffer, offset, sec, nanosec)

    def data(self) -> bytes:
        """The serialized message to pass to ``Publisher.publish``."""
        return bytes(self.buffer)


def _block(spec: tuple) -> tuple:
    """(set_first, get_all, length, dtype) of a block given with or without its dtype."""
    if len(spec) == 3:
        return (*spec, "<f8")
    set_first, get_all, length, dtype = spec
    if np.dtype(dtype).str not in _DTYPES:
        raise ValueError(f"block dtype {dtype!r} is not one of {sorted(_DTYPES)}")
    return set_first, get_all, length, np.dtype(dtype).str


#: dtypes a block may have: CDR's little-endian float64 and integers of 4 and 8 bytes
_DTYPES = {"<f8", "<i4", "<u4", "<i8", "<u8"}


def _sentinel(k: int, dtype: str = "<f8"):
    """A value of ``dtype`` that no real message holds, one per block index k."""
    if np.dtype(dtype).kind == "f":
        return 1.2345678901234567e-300 * (k + 3)
    if np.dtype(dtype).itemsize == 4:
        return 0x2A5E_0000 + k  # int32 and uint32 alike
    return 0x2A5E_C0DE_0000_0000 + k


def _resolve(msg, path: str):
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def _find_once(raw: bytes, pattern: bytes) -> int:
    first = raw.find(pattern)
    if first < 0 or raw.find(pattern, first + 1) >= 0:
        raise RuntimeError("sentinel not found exactly once in the serialized template")
    return first


# ---- taking: views on received CDR bytes ---------------------------------------------------


#: Field kinds of a reader schema: (kind, name, width).
#: ``header``: std_msgs/Header; ``string``: one string (fixed); ``strings``: string[] (fixed,
#: kept as a list under ``name``); ``f64``: ``width`` float64s (a Pose, a covariance: view
#: ``name`` unless None); ``f64seq``: a sequence of items of ``width`` float64s each (a
#: float64[], a Wrench[]: view ``name``, shape (count,) or (count, width)); ``i4``, ``u4``,
#: ``i8``, ``u8``: ``width`` little-endian integers of that kind (a Time is ``i4`` of 2: sec
#: and nanosec, the nanosec read as int32: it is < 1e9).
Field = tuple[str, "str | None", int]


def header() -> Field:
    return ("header", None, 0)


def string() -> Field:
    return ("string", None, 0)


def strings(name: str) -> Field:
    return ("strings", name, 0)


def f64(name: str | None, count: int) -> Field:
    return ("f64", name, count)


def f64seq(name: str, width: int = 1) -> Field:
    return ("f64seq", name, width)


def integers(name: str | None, kind: str, count: int = 1) -> Field:
    """``count`` integers of ``kind`` (``"i4"``, ``"u4"``, ``"i8"``, ``"u8"``)."""
    if kind not in _INT_KINDS:
        raise ValueError(f"integer kind must be one of {sorted(_INT_KINDS)}, got {kind!r}")
    return (kind, name, count)


_INT_KINDS = {"i4", "u4", "i8", "u8"}


def nested(prefix: str, schema: Sequence[Field]) -> list[Field]:
    """A message field: the schema of its type with names prefixed ``prefix + "."``."""
    return [(k, None if n is None else f"{prefix}.{n}", w) for k, n, w in schema]


JOINT_STATE = (
    header(),
    strings("name"),
    f64seq("position"),
    f64seq("velocity"),
    f64seq("effort"),
)
#: pose = position (3) + orientation (4); twist = linear (3) + angular (3)
ODOMETRY = (header(), string(), f64("pose", 7), f64(None, 36), f64("twist", 6), f64(None, 36))
#: wrenches, then the instrumented object's name (force_plate) and its share of each
CONTACT_WRENCHES = (
    header(),
    strings("names"),
    f64seq("wrenches", 6),
    string(),
    f64seq("plate_wrenches", 6),
)
#: primitive_wbc_interfaces/LoopStatus: command_stamp (sec, nanosec), delay_steps, counts
LOOP_STATUS = (
    integers("command_stamp", "i4", 2),
    integers("delay_steps", "i4"),
    integers("ignored_commands", "u8"),
    integers("rejected_commands", "u8"),
)
ROBOT_STATE = (
    header(),
    *nested("joint_state", JOINT_STATE),
    *nested("base", ODOMETRY),
    *nested("contacts", CONTACT_WRENCHES),
    *nested("loop", LOOP_STATUS),
)


def read_stamp(data: bytes) -> tuple[int, int]:
    """(sec, nanosec) of a serialized message that starts with a Header (or a Time).

    Raises
    ------
    ValueError
        Shorter than an encapsulation header and a stamp.
    """
    if len(data) < _ORIGIN + 8:
        raise ValueError(f"truncated message ({len(data)} bytes)")
    return _STAMP.unpack_from(data, _ORIGIN)


def _align(pos: int, size: int) -> int:
    return _ORIGIN + (pos - _ORIGIN + size - 1) // size * size


class CdrReader:
    """Reads the float64 blocks of serialized messages of one type (see the module docstring).

    Parameters
    ----------
    schema : sequence of Field
        The message's fields in order (e.g. :data:`ROBOT_STATE`).
    """

    def __init__(self, schema: Sequence[Field]) -> None:
        self.schema = tuple(schema)
        #: the ``strings`` fields of the last layout, by name (a new dict at each parse)
        self.strings: dict[str, list[str]] = {}
        self._size = -1
        self._fixed: list[tuple[int, int, bytes]] = []
        self._blocks: list[tuple[str, int, int, int, str]] = []  # name, offset, count, width, dtype

    def read(self, data: bytes) -> dict[str, np.ndarray]:
        """Views (read-only, on ``data``) of the named float64 blocks.

        Raises
        ------
        ValueError
            Not little-endian plain CDR, or shorter than its own counts say.
        """
        if len(data) != self._size or any(data[a:b] != span for a, b, span in self._fixed):
            self._parse(data)
        out = {}
        for name, offset, count, width, dtype in self._blocks:
            view = np.frombuffer(data, dtype=dtype, count=count * width, offset=offset)
            out[name] = view.reshape(count, width) if width > 1 else view
        return out

    def _parse(self, data: bytes) -> None:
        if data[:2] != b"\x00\x01":
            raise ValueError(f"not little-endian plain CDR (encapsulation {bytes(data[:2]).hex()})")
        n = len(data)
        fixed: list[tuple[int, int]] = []  # byte ranges that fix the layout
        blocks: list[tuple[str, int, int, int, str]] = []
        strs: dict[str, list[str]] = {}

        def u32(pos: int) -> tuple[int, int]:
            start, pos = pos, _align(pos, 4)  # the padding too: zeros, part of the layout
            if pos + 4 > n:
                raise ValueError("truncated message")
            fixed.append((start, pos + 4))
            return _U32.unpack_from(data, pos)[0], pos + 4

        def text(pos: int) -> tuple[str, int]:
            length, pos = u32(pos)
            if pos + length > n:
                raise ValueError("truncated message")
            fixed.append((pos, pos + length))
            return bytes(data[pos : pos + length - 1]).decode(), pos + length

        def numbers(pos: int, name: str | None, count: int, width: int, dtype="<f8") -> int:
            size = int(dtype[2])
            if count:
                pos = _align(pos, size)
            end = pos + size * count * width
            if end > n:
                raise ValueError("truncated message")
            if name is not None:
                blocks.append((name, pos, count, width, dtype))
            return end

        pos = _ORIGIN
        for kind, name, width in self.schema:
            if kind == "header":
                pos = _align(pos, 4) + 8  # the stamp: not part of the layout
                _, pos = text(pos)
            elif kind == "string":
                _, pos = text(pos)
            elif kind == "strings":
                count, pos = u32(pos)
                names = []
                for _ in range(count):
                    s, pos = text(pos)
                    names.append(s)
                strs[name] = names
            elif kind == "f64":
                pos = numbers(pos, name, width, 1)
            elif kind == "f64seq":
                count, pos = u32(pos)
                pos = numbers(pos, name, count, width)
            elif kind in _INT_KINDS:
                pos = numbers(pos, name, width, 1, "<" + kind)
            else:
                raise ValueError(f"unknown field kind {kind!r}")
        # merge adjacent fixed ranges, keep their bytes
        merged: list[list[int]] = []
        for a, b in fixed:
            if merged and merged[-1][1] == a:
                merged[-1][1] = b
            else:
                merged.append([a, b])
        self._fixed = [(a, b, bytes(data[a:b])) for a, b in merged]
        self._blocks = blocks
        self._size = n
        self.strings = strs
