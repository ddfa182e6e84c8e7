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


def test_touch_figures_pre_touch_force_time_to_hold_and_approach_speed():
    """The brisk-touch figures of issue 11, on a trace whose answers are known."""
    t, f = _trace()
    f[(t >= 0.3) & (t < 0.33)] = [3.0, 4.0, 0.0]  # a 5 N brush on the way (not the touch)
    # after the onset at 1.0 s: 0.15 s of a ramp, then inside 2 % except one sample at 1.4 s
    ramp = (t >= 1.0) & (t < 1.15)
    f[ramp, 0] = 10.0 * (t[ramp] - 1.0) / 0.15 + 1.5
    f[np.argmin(np.abs(t - 1.4)), 0] = 10.5
    # the hand nears the wall (normal coordinate decreasing) at 3 cm/s, then stops on it
    p = np.zeros((t.size, 3))
    p[:, 0] = np.where(t < 1.0, 0.03 * (1.0 - t), 0.0)
    s = contact_statistics(t, f, 10.0, hand_position_wall=p)
    assert s["pre_touch_max_force_n"] == pytest.approx(5.0)
    assert s["time_to_hold_s"] == pytest.approx(0.401, abs=1e-6)
    assert s["approach_speed_mps"] == pytest.approx(0.03, rel=1e-6)
    assert np.isnan(contact_statistics(t, f, 10.0)["approach_speed_mps"])  # no positions
    f[-1, 0] = 12.0  # out of the band at the end: it never holds
    assert np.isnan(contact_statistics(t, f, 10.0)["time_to_hold_s"])
    with pytest.raises(ValueError, match="hand_position_wall"):
        contact_statistics(t, f, 10.0, hand_position_wall=p[:, :2])


def test_wall_bounces_count_in_the_first_contact_peak_and_other_contacts_before_the_touch():
    """With the wall's share of the hand force (the simulator's force plate), the PD's first
    wall contacts that bounce before the lasting one (38 N on the demo's high target) are
    the first-contact peak, not a force "before the touch"; what the hand meets elsewhere
    (here 6 N against the seat on the way) is ``pre_touch_max_force_n``. Without the share
    the bounces counted as pre-touch force."""
    t, f = _trace()
    wall = f.copy()
    bounce = (t >= 0.6) & (t < 0.62)  # 20 ms wall contacts, 0.4 s before the lasting one
    wall[bounce, 0] = 38.0
    f[bounce, 0] = 38.0
    seat = (t >= 0.2) & (t < 0.25)  # the seat's front pushes the hand up on its way
    f[seat] = [0.0, 0.0, 6.0]
    total = contact_statistics(t, f, 10.0)
    assert total["pre_touch_max_force_n"] == pytest.approx(38.0)  # today's reading
    assert np.isnan(total["other_contact_max_force_n"])
    s = contact_statistics(t, f, 10.0, wall_share=wall)
    assert s["contact_time_s"] == pytest.approx(1.0)  # the lasting contact
    assert s["first_contact_s"] == pytest.approx(0.6)
    assert s["first_contact_peak_ratio"] == pytest.approx(3.8)
    assert s["pre_touch_max_force_n"] == pytest.approx(6.0)
    assert s["other_contact_max_force_n"] == pytest.approx(6.0)
    np.testing.assert_allclose(s["mean"], total["mean"], atol=1e-12)  # the hold: the wall's
    # statistics from the onset (settle_s 0): the bounces are still the peak
    s0 = contact_statistics(t, f, 10.0, ContactWindow(settle_s=0.0), wall_share=wall)
    assert s0["first_contact_peak_ratio"] == pytest.approx(3.8)
    with pytest.raises(ValueError, match="wall_share"):
        contact_statistics(t, f, 10.0, wall_share=wall[:, :2])
