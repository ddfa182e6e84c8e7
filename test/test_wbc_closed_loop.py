"""Closed loop, in-process: the PyBullet sim core plus the controller core (no ROS).

Short runs (the 10 s holds and the comparison tables are in bench/bench_wall_contact.py).
"""

import numpy as np
import pytest

from wbc_controller_pkg.scenarios import run_posture_hold, run_wall_contact

pytest.importorskip("pybullet")


#: Largest joint error allowed over a hold from the first tick, rad: issue 11's 0.05 for the
#: QP modes (measured 1.5e-4 over 2 s; before the seated contacts were closed at the posture
#: and the supports' tangential forces weighted: 0.21 and 0.27); the Eq. 45 baseline, which
#: sags under gravity until the feet take load, 0.05.
HOLD_LIMIT_RAD = {"consistent": 0.05, "paper": 0.05, "pd": 0.1}


@pytest.mark.parametrize("mode", ["consistent", "paper", "pd"])
def test_seated_posture_is_held(mode):
    r = run_posture_hold(mode, duration=2.0)
    assert r.fallbacks == 0
    assert r.base_drift_m < 0.02, r.summary()
    assert r.base_tilt_rad < 0.1, r.summary()
    assert r.joint_error_max_rad < HOLD_LIMIT_RAD[mode], r.summary()
    # seated: the weight rests on the configured contacts
    assert sum(r.support_fz_mean.values()) == pytest.approx(r.weight_n, rel=0.05)
    if mode != "pd":
        # every support carries load, the feet too (not the heel of a tipped foot alone)
        assert min(r.support_fz_mean.values()) > 5.0, r.summary()
        # the QP's split balances the weight as the statics allow
        assert sum(r.support_fz_cmd_mean.values()) == pytest.approx(r.weight_n, rel=0.05)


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


# ------------------------------------------------------------------ failed solves, recovery
def _wall_loop(inject_at: float | None, until: float):
    """The consistent wall contact (scenarios.run_wall_contact's reach), to ``until`` s; with
    ``inject_at``, the solve of the tick at that time gets a non-finite force target (a
    forced non-finite solve: status -2, fallback). Returns (ticks' t, hand normal force,
    QP status per tick, controller)."""
    from wbc_controller_pkg.config import load_controller_config
    from wbc_controller_pkg.controller import WholeBodyController
    from wbc_controller_pkg.scenarios import make_world, wall_reach

    world = make_world()
    try:
        world.reset()
        ctrl = WholeBodyController(load_controller_config(mode="consistent"))
        traj = wall_reach(ctrl.dyn.model, world.state().q, world.config.wall.x)
        qp = ctrl._consistent
        solve = qp.solve

        def solve_maybe_broken(a, F_ref, w_F, hand_active):
            if inject_at is not None and abs(ctrl._t - inject_at) < 5e-4:
                F_ref = F_ref.copy()
                F_ref[0] = np.nan
            return solve(a, F_ref, w_F, hand_active)

        qp.solve = solve_maybe_broken
        q, v = np.zeros(world.nq), np.zeros(world.nv)
        t, fn, status = [], [], []
        n_hand = np.asarray(ctrl.cfg.contact(ctrl.cfg.hand).normal)
        for k in range(int(round(until / world.dt))):
            world.read_state(q, v)
            if k == 500:
                ctrl.set_trajectory(traj, world.time)
            wrenches = world.contact_wrenches()
            tau = ctrl.update(world.time, q, v, wrenches)
            t.append(world.time)
            fn.append(float(n_hand @ wrenches[ctrl.cfg.hand].force_world))
            status.append(ctrl.stats.qp_status)
            world.step(tau)
    finally:
        world.close()
    return np.array(t), np.array(fn), np.array(status), ctrl


def test_injected_failed_solve_recovers_within_10_ms():
    """A forced non-finite solve in the middle of the 10 N wall contact: one fallback tick
    (gravity compensation + joint PD hold), the next tick solves again, and within 10 ms of
    sim time the hand force is back on the undisturbed run's."""
    t_inject, until = 6.0, 6.1  # s: the hand touches at ~5.2 s, the force holds by ~5.5 s
    t, f_ref, _, ctrl_ref = _wall_loop(None, until)
    t2, f_inj, status, ctrl = _wall_loop(t_inject, until)
    assert ctrl_ref.stats.fallbacks == 0
    assert abs(f_ref[t >= t_inject - 0.1].mean() - 10.0) < 0.2  # N: in contact, held
    assert ctrl.stats.fallbacks == 1 and ctrl.stats.recoveries == 1
    assert ctrl.stats.fallback_streak_max == 1 and ctrl.stats.reanchors == 0
    k = int(np.flatnonzero(np.isclose(t2, t_inject, atol=5e-4))[0])
    assert status[k] == -2  # the injected non-finite data, refused before the solver
    assert np.all(status[k + 1 :] == 0)  # solved again from the next tick on
    after = t2 >= t_inject + 0.010
    assert np.abs(f_inj[after] - f_ref[after]).max() < 0.2  # N (2 % of the desired 10 N)


def test_a_reference_beyond_the_torque_limits_is_recovered_from():
    """A right-arm whip (1.5 rad in 0.1 s: no torque-limited arm follows it) makes the QP
    infeasible (its joint accelerations are not variables). The failed ticks stay few: the
    fallback holds the arm, the reference is re-anchored at the measured state (braking to
    rest) after a short streak; then no failure for the rest of the run, the robot seated."""
    from wbc_controller_pkg.config import load_controller_config
    from wbc_controller_pkg.controller import WholeBodyController
    from wbc_controller_pkg.reference import min_jerk_trajectory
    from wbc_controller_pkg.scenarios import _tilt, make_world, run_closed_loop

    world = make_world()
    try:
        world.reset()
        ctrl = WholeBodyController(load_controller_config(mode="consistent"))
        q0 = world.state().q
        names = ["right_shoulder_pitch_joint", "right_elbow_joint", "right_shoulder_roll_joint"]
        start = q0[7:][[ctrl.joint_names.index(n) for n in names]]
        whip = min_jerk_trajectory(start, start + [-1.5, 0.8, -0.3], 0.1, names=names)
        lg = run_closed_loop(ctrl, world, 1.0, whip, trajectory_start=0.5)
        failed = ctrl.stats.fallbacks
        assert failed > 0, "the whip should not be followable (else this tests nothing)"
        assert ctrl.stats.reanchors >= 1
        assert ctrl.stats.fallback_streak_max <= ctrl.cfg.safe_reanchor_ticks + 5
        assert failed <= 30
        rest = run_closed_loop(ctrl, world, 2.0)  # the controller carries on
    finally:
        world.close()
    assert ctrl.stats.fallbacks == failed  # none since
    assert np.degrees(_tilt(lg.q[0], rest.q[-1])) < 5.0  # seated, upright
    assert np.linalg.norm(rest.q[-1, :3] - lg.q[0, :3]) < 0.02  # m
