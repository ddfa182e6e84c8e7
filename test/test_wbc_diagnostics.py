"""torque_controller's diagnostics, serialized from a template (DiagnosticsWriter): what a
subscriber deserializes is exactly what the controller reported, in every mode, with each
contact's ``active`` flag where it belongs."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from primitive_wbc_interfaces.msg import ControllerDiagnostics
from wbc_controller_pkg.torque_controller_node import (
    _DIAG_FLOATS,
    _DIAG_LOOP,
    DiagnosticsWriter,
)

CONTACTS = ["left_ankle_roll_link", "right_ankle_roll_link", "pelvis", "right_hand_contact"]


def _values(rng) -> dict:
    v = {k: float(rng.normal()) for k in _DIAG_FLOATS}
    v.update({k: int(rng.integers(0, 2**40)) for k in _DIAG_LOOP})
    v.update(
        ticks=int(rng.integers(0, 2**50)),
        fallbacks=int(rng.integers(0, 2**30)),
        qp_status=int(rng.integers(-1, 5)),
        command_delay_steps=int(rng.integers(-1, 3)),
        command_delay_steps_max=int(rng.integers(0, 9)),
        fallback_streak_max=int(rng.integers(0, 2**31)),
        reanchors=int(rng.integers(0, 2**33)),
    )
    return v


def _contacts(rng) -> list[dict]:
    out = []
    for name in CONTACTS:
        commanded = rng.normal(size=6)
        commanded[int(rng.integers(0, 6))] = np.nan  # (pd mode: no QP wrench) sent as 0
        out.append(
            {
                "name": name,
                "active": bool(rng.integers(0, 2)),
                "desired": rng.normal(size=6),
                "measured": rng.normal(size=6),
                "commanded": commanded,
            }
        )
    return out


@pytest.mark.parametrize("mode", ["consistent", "paper", "pd", "consistent"])
def test_template_serializes_what_was_reported(mode):
    rng = np.random.default_rng(len(mode))
    writer = DiagnosticsWriter(CONTACTS)
    for _ in range(3):  # the same template reused: nothing of the last report stays
        values, contacts = _values(rng), _contacts(rng)
        data = writer.serialize((123, 456_000_000), mode, values, contacts)
        d = deserialize_message(data, ControllerDiagnostics)
        assert (d.header.stamp.sec, d.header.stamp.nanosec) == (123, 456_000_000)
        assert d.header.frame_id == "world" and d.mode == mode
        for key, value in values.items():
            assert getattr(d, key) == value, key
        assert [c.name for c in d.contacts] == CONTACTS
        for got, sent in zip(d.contacts, contacts, strict=True):
            assert got.active == sent["active"]
            for field in ("desired", "measured", "commanded"):
                w = getattr(got, field)
                arr = [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z]
                np.testing.assert_array_equal(arr, np.nan_to_num(sent[field]))


@pytest.mark.parametrize("ticks", [1, 2, 3, 100, 999, 1000, 4321])
def test_tick_percentiles_are_numpys(ticks):
    """The report's median and p99 (one partial sort) equal np.median and np.percentile over
    the last window of ticks."""
    from wbc_controller_pkg.controller import TIMING_WINDOW, ControllerStats

    stats = ControllerStats.__new__(ControllerStats)
    stats.tick_history_us = np.random.default_rng(ticks).lognormal(4.5, 0.4, TIMING_WINDOW)
    stats.ticks = ticks
    window = stats.tick_history_us[: min(ticks, TIMING_WINDOW)]
    median, p99 = stats.tick_percentiles()
    assert median == pytest.approx(np.median(window), abs=1e-9)
    assert p99 == pytest.approx(np.percentile(window, 99), abs=1e-9)
