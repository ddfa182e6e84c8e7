"""Contact statistics of a hand force trace (Table 1's figures)."""

import numpy as np
import pytest

from primitive_wbc.report import ContactWindow, contact_statistics


def _trace(noise_std=0.0, spike=0.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 4.0, 0.001)
    f = np.zeros((t.size, 3))
    touching = t >= 1.0
    f[touching, 0] = 10.0 + noise_std * rng.standard_normal(touching.sum())
    f[(t >= 1.0) & (t < 1.05), 0] += spike
    f[touching, 1] = 0.5
    return t, f


def test_statistics_of_a_clean_hold_are_exact():
    t, f = _trace()
    s = contact_statistics(t, f, 10.0)
    assert s["contact"] and s["contact_time_s"] == pytest.approx(1.0)
    np.testing.assert_allclose(s["mean"], [10.0, 0.5, 0.0], atol=1e-12)
    assert s["force_mean_error_pct"] == pytest.approx(0.0, abs=1e-9)
    assert s["first_contact_peak_ratio"] == pytest.approx(1.0)


def test_spike_counts_in_the_peak_not_in_the_hold_and_noise_in_the_std():
    t, f = _trace(noise_std=0.5, spike=15.0)
    s = contact_statistics(t, f, 10.0, ContactWindow(threshold_n=1.0, settle_s=0.5))
    assert s["first_contact_peak_ratio"] > 2.0
    assert s["force_std_pct"] == pytest.approx(5.0, rel=0.1)
    assert s["force_mean_error_pct"] < 1.0


def test_no_contact_and_bad_input():
    t = np.arange(0.0, 1.0, 0.001)
    s = contact_statistics(t, np.zeros((t.size, 3)), 10.0)
    assert not s["contact"] and np.isnan(s["force_mean_error_pct"])
    with pytest.raises(ValueError, match="expected"):
        contact_statistics(t, np.zeros((t.size, 2)), 10.0)
    with pytest.raises(ValueError, match="desired"):
        contact_statistics(t, np.zeros((t.size, 3)), 0.0)


def test_a_brush_before_the_touch_and_a_bounce_do_not_move_the_onset():
    t, f = _trace()
    f[(t >= 0.3) & (t < 0.33), 0] = 5.0  # 30 ms brush: not the touch
    f[(t >= 1.5) & (t < 1.52), 0] = 0.0  # 20 ms bounce: bridged
    s = contact_statistics(t, f, 10.0)
    assert s["contact_time_s"] == pytest.approx(1.0)
    # the bounce is inside the hold and counts against the mean
    assert s["force_mean_error_pct"] == pytest.approx(100 * 0.02 / 2.5, rel=0.05)


def test_wall_frame_is_the_papers_for_a_wall_facing_minus_x():
    from primitive_wbc.contact_stats import R_WALL_WORLD, wall_frame

    np.testing.assert_allclose(R_WALL_WORLD, [[-1, 0, 0], [0, -1, 0], [0, 0, 1]], atol=1e-15)
    R = wall_frame((0.0, 1.0, 0.0))  # any wall: a rotation with the normal first, z up
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[0], [0, 1, 0])
    np.testing.assert_allclose(R[2], [0, 0, 1])
