"""Closed loop, in-process: the PyBullet sim core plus the controller core (no ROS).

Short runs (the 10 s holds and the comparison tables are in bench/bench_wall_contact.py).
"""

import numpy as np
import pytest

from wbc_controller_pkg.scenarios import run_posture_hold, run_wall_contact

pytest.importorskip("pybullet")


@pytest.mark.parametrize("mode", ["consistent", "paper", "pd"])
def test_seated_posture_is_held(mode):
    r = run_posture_hold(mode, duration=2.0)
    assert r.fallbacks == 0
    assert r.base_drift_m < 0.02, r.summary()
    assert r.base_tilt_rad < 0.1, r.summary()
    assert r.joint_error_max_rad < 0.35, r.summary()
    # seated: the weight rests on the configured contacts
    assert sum(r.support_fz_mean.values()) == pytest.approx(327.1, rel=0.1)


@pytest.fixture(scope="module")
def consistent_wall():
    return run_wall_contact("consistent")


def test_consistent_holds_the_desired_hand_force(consistent_wall):
    r = consistent_wall
    s = r.summary()
    assert np.isfinite(r.contact_time), "the hand never touched the wall"
    assert r.fallbacks == 0, s
    assert r.force_mean_error_pct < 0.1, s
    assert r.force_std_pct < 1.0, s
    assert r.first_contact_peak_ratio < 2.0, s
    assert r.tangential_mean_n < 0.1, s  # the desired force is normal to the wall


def test_hand_contact_switch_is_smooth(consistent_wall):
    r = consistent_wall
    # around the switch the torque moves by no more than a few times its steady ripple
    assert r.torque_step_max < 0.5, r.summary()


def test_force_loop_holds_with_a_heavier_torso():
    r = run_wall_contact("consistent", extra_torso_mass=3.0)
    assert r.fallbacks == 0, r.summary()
    assert r.force_mean_error_pct < 0.5, r.summary()


def test_pd_baseline_does_not_control_the_force():
    # measured for comparison: the Eq. 45 baseline presses with whatever its posture error
    # makes, far from the desired 10 N
    r = run_wall_contact("pd")
    assert np.isfinite(r.contact_time)
    assert r.force_mean_error_pct > 20.0, r.summary()
