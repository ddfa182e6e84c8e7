"""Guarded approach: the creep's timing and speed bound."""

import numpy as np
import pytest

from motion_primitive_pkg.approach import ApproachConfig, creep_fractions, creep_frames, unit_normal


def test_creep_covers_the_distance_at_the_speed_with_smooth_ends():
    cfg = ApproachConfig(0.03, 0.005, 0.3, 1.0, 0.002, 0.01, 0)
    fps = 100.0
    s = creep_fractions(cfg, fps)
    assert s[-1] == pytest.approx(1.0)
    assert np.all(np.diff(s) >= 0)
    speed = np.diff(np.concatenate([[0.0], s])) * cfg.distance * fps  # m/s
    assert speed.max() <= cfg.speed * 1.02
    assert speed[:3].max() < 0.2 * cfg.speed and speed[-3:].max() < 0.2 * cfg.speed
    assert len(s) / fps == pytest.approx(cfg.distance / cfg.speed + cfg.ramp_s, abs=0.02)


def test_creep_frames_interpolate_postures_and_reject_bad_input():
    cfg = ApproachConfig(0.01, 0.01, 0.1, 0.5, 0.002, 0.01, 0)
    q0, q1 = np.zeros(3), np.array([1.0, -2.0, 0.5])
    z = creep_frames(q0, q1, cfg, 100.0)
    assert np.all(z[:50] == 0.0) and np.any(z[50] != 0.0)  # 0.5 s at rest, then the creep
    np.testing.assert_allclose(z[-1], q1)
    assert np.all(np.abs(z[:-1]) <= np.abs(q1) + 1e-12)
    with pytest.raises(ValueError):
        creep_frames(q0, np.zeros(2), cfg, 100.0)
    with pytest.raises(ValueError):
        ApproachConfig(0.0, 0.005, 0.3, 1.0, 0.002, 0.01, 0)
    with pytest.raises(ValueError):
        unit_normal([np.nan, 0, 0])
    assert unit_normal([0, 0, 0]) is None
    np.testing.assert_allclose(unit_normal([-2, 0, 0]), [-1, 0, 0])
