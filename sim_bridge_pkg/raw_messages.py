"""Messages serialized once and patched in place: the 1 kHz publish path of sim_bridge.

rclpy's ``publish(msg)`` converts the Python message field by field on every call
(~13 us for a WrenchStamped, ~20 us for a 29-joint JointState here); ``publish(bytes)``
of an already serialized message costs ~1.3 and ~6 us. A :class:`RawMessage` serializes a
template message once (CDR, via ``rclpy.serialization``), finds the byte offsets of its
stamp and of the float64 blocks that change every step (by sentinel values), and exposes
them as numpy views on one ``bytearray``. Per step: write the views, publish
``bytes(buffer)``. The layout is verified at construction by deserializing a patched
buffer. Only fixed-size content may change (names and frame ids are fixed in the template).

Pure Python: no node, only ``rclpy.serialization``.
"""

from __future__ import annotations

import struct

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

_SEC, _NANOSEC = 0x5EC0_5EC1, 0x0A5E_C0A5  # sentinel stamp


class RawMessage:
    """A serialized message with writable stamp and float64 blocks.

    Parameters
    ----------
    template : ROS message
        Fully set up message (names, frame ids, array lengths); its stamp field must be
        reachable by ``stamp_path`` and each block's first element set by ``blocks``.
    stamp_path : str
        Attribute path of the ``builtin_interfaces/Time`` to patch (``"header.stamp"``).
    blocks : dict[str, tuple[callable, callable, int]]
        name -> (set_first(msg, value), get_all(msg) -> sequence of floats, length). Each
        block is ``length`` consecutive float64 values in the CDR stream (a Point and a
        Quaternion, a Vector3 pair, a float64[] sequence).
    """

    def __init__(self, template, stamp_path: str, blocks: dict):
        self.msg_type = type(template)
        stamp = _resolve(template, stamp_path)
        stamp.sec, stamp.nanosec = _SEC, _NANOSEC
        for k, (set_first, _, _) in enumerate(blocks.values()):
            set_first(template, _sentinel(k))
        raw = serialize_message(template)
        if raw[:2] != b"\x00\x01":
            raise RuntimeError("expected little-endian CDR (encapsulation 0x0001)")
        self.buffer = bytearray(raw)
        self._stamp_offset = _find_once(raw, struct.pack("<iI", _SEC, _NANOSEC))
        self.views: dict[str, np.ndarray] = {}
        for k, (name, (_, _, length)) in enumerate(blocks.items()):
            offset = _find_once(raw, struct.pack("<d", _sentinel(k)))
            self.views[name] = np.frombuffer(self.buffer, dtype="<f8", count=length, offset=offset)
        self._check(stamp_path, blocks)
        self.set_stamp(0, 0)
        for view in self.views.values():
            view[:] = 0.0

    def _check(self, stamp_path: str, blocks: dict) -> None:
        rng = np.random.default_rng(0)
        expected = {}
        for name, view in self.views.items():
            expected[name] = rng.normal(size=view.shape)
            view[:] = expected[name]
        self.set_stamp(12345, 678)
        msg = deserialize_message(bytes(self.buffer), self.msg_type)
        stamp = _resolve(msg, stamp_path)
        if (stamp.sec, stamp.nanosec) != (12345, 678):
            raise RuntimeError(f"{self.msg_type.__name__}: stamp layout check failed")
        for name, (_, get_all, _) in blocks.items():
            if not np.array_equal(np.asarray(get_all(msg), dtype=float), expected[name]):
                raise RuntimeError(f"{self.msg_type.__name__}: layout check failed for {name}")

    def set_stamp(self, sec: int, nanosec: int) -> None:
        """Write the stamp (s, ns)."""
        struct.pack_into("<iI", self.buffer, self._stamp_offset, sec, nanosec)

    def data(self) -> bytes:
        """The serialized message to pass to ``Publisher.publish``."""
        return bytes(self.buffer)


def _sentinel(k: int) -> float:
    return 1.2345678901234567e-300 * (k + 3)


def _resolve(msg, path: str):
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def _find_once(raw: bytes, pattern: bytes) -> int:
    first = raw.find(pattern)
    if first < 0 or raw.find(pattern, first + 1) >= 0:
        raise RuntimeError("sentinel not found exactly once in the serialized template")
    return first
