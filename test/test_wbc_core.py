"""Core tests of the whole-body controller (no simulator, no ROS): reference sampler, QPs,
fallback, hand-contact blending, configuration."""

import re
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from primitive_wbc import robot
from wbc_controller_pkg.config import ControllerConfig, load_controller_config
from wbc_controller_pkg.controller import WholeBodyController
from wbc_controller_pkg.dynamics import NB
from wbc_controller_pkg.reference import JointReference, QuinticTrajectory, min_jerk_trajectory

SEATED_BASE = (0.0, 0.0, 0.4708)


@pytest.fixture(scope="module")
def cfg() -> ControllerConfig:
    return load_controller_config()


@pytest.fixture(scope="module")
def model():
    return robot.load_pinocchio_model()


def seated_q(ctrl: WholeBodyController) -> np.ndarray:
    return ctrl.dyn.neutral_q(
        robot.posture_vector(ctrl.joint_names, robot.SEATED_POSTURE), SEATED_BASE
    )


#: The QP formulations: the paper's in closed form (the default) and by ProxSuite, the
#: consistent one.
QP_MODES = ["paper", "paper_proxsuite", "consistent"]


def mode_config(cfg: ControllerConfig, mode: str, **overrides) -> ControllerConfig:
    """``cfg`` in ``mode`` (one of QP_MODES, or ``pd``)."""
    if mode == "paper_proxsuite":
        return replace(cfg, mode="paper", qp_paper_closed_form=False, **overrides)
    return replace(cfg, mode=mode, **overrides)


def reach_q(ctrl: WholeBodyController) -> np.ndarray:
    """The seated posture with the right arm raised towards the wall."""
    q = seated_q(ctrl)
    q[7 + ctrl.dyn.joint_index(list(robot.REACH_POSTURE))] = list(robot.REACH_POSTURE.values())
    return q


def random_state(ctrl: WholeBodyController, rng: np.random.Generator):
    """A seated-like random state: posture +- 0.3 rad, tilted base, random velocities."""
    q = seated_q(ctrl)
    q[7:] += rng.uniform(-0.2, 0.2, ctrl.na)
    q[7:] = np.clip(q[7:], ctrl.dyn.lower, ctrl.dyn.upper)
    rot = pin.exp3(rng.normal(0.0, 0.1, 3))
    q[3:7] = pin.Quaternion(rot).coeffs()
    v = rng.normal(0.0, 0.1, ctrl.nv)
    return q, v


# ----------------------------------------------------------------------------- reference
def test_quintic_matches_knots_and_is_c2():
    # a 30 Hz trajectory (as synthesized), smooth underneath, with a random phase per joint
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 1.0 + 1e-9, 1.0 / 30.0)
    phase = rng.uniform(0.0, np.pi, 3)
    p = 0.3 * np.sin(2.0 * np.pi * t[:, None] + phase) * np.sin(np.pi * t[:, None]) ** 2
    traj = QuinticTrajectory(t, p)
    dt = 1e-3
    ts = np.arange(-0.01, t[-1] + 0.01, dt)
    P, V, A = (np.zeros((len(ts), 3)) for _ in range(3))
    for k, tk in enumerate(ts):
        traj.sample(tk, P[k], V[k], A[k])
    # the knots are interpolated
    for tk, pk in zip(t, p, strict=True):
        out = [np.zeros(3) for _ in range(3)]
        traj.sample(tk + 1e-12, *out)
        np.testing.assert_allclose(out[0], pk, atol=1e-9)
    # velocity and acceleration are the derivatives of position and velocity
    v_scale, a_scale = np.abs(V).max(), np.abs(A).max()
    dP = np.diff(P, axis=0) / dt
    np.testing.assert_allclose(dP, 0.5 * (V[1:] + V[:-1]), atol=1e-3 * v_scale)
    np.testing.assert_allclose(np.diff(V, axis=0) / dt, 0.5 * (A[1:] + A[:-1]), atol=1e-2 * a_scale)
    # C2: the acceleration never jumps (bounded jerk), including where the motion starts/ends;
    # finite differences of the 30 Hz knots (the paper's scheme) jump by the whole acceleration
    jerk = np.abs(np.diff(A, axis=0)).max()
    assert jerk < 0.1 * a_scale
    np.testing.assert_allclose(V[0], 0.0)
    np.testing.assert_allclose(A[-1], 0.0)


def test_quintic_uses_given_derivatives():
    traj = QuinticTrajectory([0.0, 1.0], [[0.0], [1.0]], [[0.5], [-0.2]], [[1.0], [2.0]])
    p, v, a = np.zeros(1), np.zeros(1), np.zeros(1)
    traj.sample(1e-9, p, v, a)
    assert v[0] == pytest.approx(0.5, abs=1e-6) and a[0] == pytest.approx(1.0, abs=1e-6)
    traj.sample(1.0 - 1e-9, p, v, a)
    assert p[0] == pytest.approx(1.0, abs=1e-6)
    assert v[0] == pytest.approx(-0.2, abs=1e-6) and a[0] == pytest.approx(2.0, abs=1e-5)


def test_quintic_rejects_bad_input():
    with pytest.raises(ValueError):
        QuinticTrajectory([0.0, 0.0], [[0.0], [1.0]])
    with pytest.raises(ValueError):
        QuinticTrajectory([0.0, 1.0], [[0.0], [np.nan]])


def test_joint_reference_holds_then_tracks_a_subset():
    names = ["a", "b", "c"]
    ref = JointReference(names, np.array([0.1, 0.2, 0.3]))
    q, v, a = ref.sample(5.0)
    np.testing.assert_allclose(q, [0.1, 0.2, 0.3])
    assert not v.any() and not a.any()
    # a trajectory of joint "b" only, first knot after its start: the current value is prepended
    traj = QuinticTrajectory([0.5, 1.0], [[0.6], [0.8]], names=["b"])
    ref.set_trajectory(traj, start_time=10.0)
    q, _, _ = ref.sample(10.0)
    np.testing.assert_allclose(q, [0.1, 0.2, 0.3])
    q, v, _ = ref.sample(10.75)
    assert q[0] == 0.1 and q[2] == 0.3 and 0.6 < q[1] < 0.8 and v[1] > 0
    q, v, a = ref.sample(12.0)
    np.testing.assert_allclose(q, [0.1, 0.8, 0.3])
    with pytest.raises(ValueError):
        ref.set_trajectory(QuinticTrajectory([0.0, 1.0], [[0.0], [1.0]], names=["zz"]), 0.0)


def test_min_jerk_is_rest_to_rest():
    traj = min_jerk_trajectory(np.zeros(2), np.ones(2), 2.0)
    p, v, a = np.zeros(2), np.zeros(2), np.zeros(2)
    traj.sample(1.0, p, v, a)
    np.testing.assert_allclose(p, 0.5)
    np.testing.assert_allclose(v, 1.875 / 2.0)  # peak speed of a minimum-jerk move


# ----------------------------------------------------------------------------- dynamics
def test_dynamics_terms_match_pinocchio_from_scratch(cfg, model):
    # M, h, the contact Jacobians, drifts and placements of RobotDynamics.update (crba in the
    # WORLD convention, whose joint Jacobians stand in for computeJointJacobians) against
    # Pinocchio's own algorithms on a fresh Data, at random states
    ctrl = WholeBodyController(cfg)
    dyn = ctrl.dyn
    m = dyn.model
    rng = np.random.default_rng(21)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for _ in range(5):
        q = pin.neutral(m)
        q[:3] = rng.normal(0.0, 0.5, 3)
        q[3:7] = pin.Quaternion(pin.exp3(rng.normal(0.0, 1.0, 3))).coeffs()
        q[7:] = rng.uniform(dyn.lower, dyn.upper)
        v = rng.normal(0.0, 1.0, dyn.nv)
        dyn.update(q, v)
        ref = m.createData()
        M = pin.crba(m, ref, q).copy()
        M[np.tril_indices(dyn.nv, -1)] = M.T[np.tril_indices(dyn.nv, -1)]
        np.testing.assert_allclose(dyn.M, M, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(dyn.h, pin.nonLinearEffects(m, ref, q, v), rtol=0.0, atol=1e-10)
        pin.forwardKinematics(m, ref, q, v, np.zeros(dyn.nv))
        pin.updateFramePlacements(m, ref)
        for i, (fid, s) in enumerate(zip(dyn.frame_ids, dyn.slices, strict=True)):
            k = s.stop - s.start
            J = pin.computeFrameJacobian(m, ref, q, fid, lwa)[:k]
            np.testing.assert_allclose(dyn.J[s], J, rtol=0.0, atol=1e-12)
            acc = pin.getFrameClassicalAcceleration(m, ref, fid, lwa).vector[:k]
            np.testing.assert_allclose(dyn.dJv[s], acc, rtol=0.0, atol=1e-10)
            np.testing.assert_allclose(dyn.oMc[i].homogeneous, ref.oMf[fid].homogeneous, atol=1e-12)
        assert np.abs(dyn.J).max() > 0.1


# ----------------------------------------------------------------------------- QPs
def _eom_residual(ctrl: WholeBodyController, q, v) -> float:
    dyn = ctrl.dyn
    qp = ctrl._current_qp()
    a = qp.result.a
    lhs = dyn.rnea(q, v, a)
    rhs = dyn.J.T @ qp.result.F
    rhs[NB:] += qp.result.tau  # the QP's torque (the command is clipped to the URDF limits)
    return float(np.abs(lhs - rhs).max())


@pytest.mark.parametrize("mode", QP_MODES)
def test_qp_satisfies_equation_of_motion_on_random_states(cfg, mode):
    ctrl = WholeBodyController(mode_config(cfg, mode))
    rng = np.random.default_rng(42)
    for i in range(20):
        ctrl.reset()
        q, v = random_state(ctrl, rng)
        ctrl.update(0.0, seated_q(ctrl), np.zeros(ctrl.nv))  # hold the seated posture
        ctrl.update(0.001 * (i + 1), q, v)
        assert ctrl.stats.fallbacks == 0, f"state {i}: QP status {ctrl.stats.qp_status}"
        assert _eom_residual(ctrl, q, v) < 1e-6


@pytest.mark.parametrize("mode", QP_MODES)
def test_static_posture_reproduces_inverse_dynamics(cfg, model, mode):
    # no desired force, static posture, reference = the posture: tau is pin.rnea's with the
    # contact forces the QP returns
    zero = tuple(replace(c, wrench=(0.0,) * 6) for c in cfg.contacts)
    ctrl = WholeBodyController(mode_config(cfg, mode, contacts=zero, support_weight_share=0.0))
    q = seated_q(ctrl)
    v = np.zeros(ctrl.nv)
    tau = ctrl.update(0.0, q, v)
    assert ctrl.stats.fallbacks == 0
    data = model.createData()
    # the consistent QP may give up a little base acceleration (its slack): tiny here
    a = ctrl._current_qp().result.a
    assert np.abs(a).max() < 1e-2
    tau_id = pin.rnea(model, data, q, v, a) - ctrl.dyn.J.T @ ctrl.F_qp
    np.testing.assert_allclose(tau, tau_id[NB:], atol=1e-6)
    assert np.abs(tau_id[:NB]).max() < 1e-6  # the base is balanced by the contact forces
    # and the forces carry the weight
    weight = ctrl.dyn.mass * 9.81
    fz = sum(ctrl.F_qp[s][2] for s in ctrl.dyn.slices)
    assert fz == pytest.approx(weight, rel=1e-3)


def test_consistent_solutions_respect_friction_cop_and_torque_limits(cfg):
    ctrl = WholeBodyController(cfg.with_mode("consistent"))
    qp = ctrl._consistent
    mu = cfg.mu
    rng = np.random.default_rng(7)
    checked = 0
    for i in range(20):
        ctrl.reset()
        q, v = random_state(ctrl, rng)
        ctrl.update(0.0, seated_q(ctrl), np.zeros(ctrl.nv))
        ctrl.update(0.001 * (i + 1), q, v)
        assert ctrl.stats.fallbacks == 0
        for k, c in enumerate(ctrl.cfg.contacts):
            f = ctrl.F_qp[ctrl.dyn.slices[k]][:3]
            n = np.asarray(c.normal)
            fn = f @ n
            ft = f - fn * n
            assert fn >= -1e-6
            # the pyramid is inscribed in the cone: |f_t| <= mu fn holds, axis by axis <= mu fn
            assert np.abs(ft).max() <= mu * fn + 1e-6
            if c.kind == "foot":
                R = ctrl.dyn.oMc[k].rotation
                w = ctrl.F_qp[ctrl.dyn.slices[k]]
                fl, tl = R.T @ w[:3], R.T @ w[3:]
                tau_sy = tl[1] - c.sole_z * fl[0]
                tau_sx = tl[0] + c.sole_z * fl[1]
                if fl[2] > 1e-6:
                    x_cop, y_cop = -tau_sy / fl[2], tau_sx / fl[2]
                    assert c.sole_x[0] - 1e-6 <= x_cop <= c.sole_x[1] + 1e-6
                    assert c.sole_y[0] - 1e-6 <= y_cop <= c.sole_y[1] + 1e-6
        assert np.all(np.abs(ctrl.tau) <= ctrl.dyn.effort_limit + 1e-6)
        assert np.all(np.isfinite(qp.slack))
        checked += 1
    assert checked == 20


def test_command_within_torque_limits_when_the_reference_demands_too_much(cfg):
    # Eq. 34 at a huge posture error asks for accelerations no torque within the limits gives:
    # the consistent QP (accelerations fixed but the base's) is then infeasible and falls
    # back; either way the command stays within the URDF limits
    ctrl = WholeBodyController(replace(cfg, mode="consistent", joint_kp=4e3, joint_kd=0.0))
    q = seated_q(ctrl)
    ctrl.update(0.0, q, np.zeros(ctrl.nv))
    q_far = q.copy()
    q_far[7:] += 0.5
    tau = ctrl.update(0.001, q_far, np.zeros(ctrl.nv))
    lim = ctrl.dyn.effort_limit
    assert np.all(np.abs(tau) <= lim)
    if ctrl.stats.fallbacks == 0:
        assert np.all(np.abs(ctrl._consistent.result.tau) <= lim + 1e-6)
    else:
        assert ctrl.stats.qp_status != 0


# ----------------------------------------------------------------------------- fallback
@pytest.mark.parametrize("mode", ["paper_proxsuite", "consistent"])
def test_fallback_on_forced_failure(cfg, mode):
    # max_iter = 1 forces ProxSuite to stop unsolved (the closed form: see
    # test_paper_closed_form_reports_a_singular_system_and_falls_back)
    ctrl = WholeBodyController(mode_config(cfg, mode, qp_max_iter=1))
    q = seated_q(ctrl)
    rng = np.random.default_rng(3)
    v = rng.normal(0.0, 0.5, ctrl.nv)
    tau = ctrl.update(0.0, q, v).copy()
    assert ctrl.stats.fallbacks == 1
    assert ctrl.stats.qp_status != 0
    # gravity compensation + the Eq. 45 PD to the posture of the first failed tick (= q)
    safe = ctrl.dyn.gravity(q)[NB:] - ctrl.pd_kd * v[NB:]
    np.testing.assert_allclose(tau, np.clip(safe, -ctrl.dyn.effort_limit, ctrl.dyn.effort_limit))
    # a non-finite state never reaches the solver: zero torque, counted
    v[3] = np.nan
    tau = ctrl.update(0.001, q, v)
    assert ctrl.stats.fallbacks == 2
    assert np.all(tau == 0.0)


def test_no_fallback_in_normal_operation(cfg):
    ctrl = WholeBodyController(cfg.with_mode("consistent"))
    q = seated_q(ctrl)
    for k in range(50):
        ctrl.update(0.001 * k, q, np.zeros(ctrl.nv))
    assert ctrl.stats.fallbacks == 0 and ctrl.stats.qp_status == 0


# ----------------------------------------------------------------------------- hand contact
@pytest.mark.parametrize("mode", QP_MODES)
def test_hand_contact_switch_does_not_make_the_torque_jump(cfg, mode):
    ctrl = WholeBodyController(mode_config(cfg, mode))
    q = seated_q(ctrl)
    v = np.zeros(ctrl.nv)
    hand = cfg.hand
    n = np.asarray(cfg.contact(hand).normal)
    taus = []
    for k in range(800):
        touching = k >= 100
        wrench = {hand: np.r_[n * (2.0 if touching else 0.0), np.zeros(3)]}
        taus.append(ctrl.update(0.001 * k, q, v, wrench).copy())
    taus = np.array(taus)
    assert ctrl.stats.hand_active
    assert ctrl.stats.hand_blend == pytest.approx(1.0)
    steps = np.abs(np.diff(taus, axis=0)).max(axis=1)
    total = np.abs(taus[-1] - taus[90]).max()
    assert total > 0.3  # the hand force does change the torque ...
    assert steps[95:].max() < 0.05 * total + 1e-3  # ... but smoothly, never in one tick
    # desired hand force reached, ramped in: the command never exceeds it
    cmd = ctrl.F_cmd[ctrl.hand_slice]
    if mode.startswith("paper"):
        np.testing.assert_allclose(cmd, cfg.contact(hand).wrench[:3])


def test_hand_contact_hysteresis(cfg):
    ctrl = WholeBodyController(cfg.with_mode("consistent"))
    q = seated_q(ctrl)
    v = np.zeros(ctrl.nv)
    n = np.asarray(cfg.contact(cfg.hand).normal)
    ctrl.update(0.0, q, v, {cfg.hand: np.r_[n * 1.0, np.zeros(3)]})
    assert ctrl.stats.hand_active
    for k in range(cfg.hand_off_ticks - 1):  # a short loss of contact keeps it on
        ctrl.update(0.001 * (k + 1), q, v, {cfg.hand: np.zeros(6)})
    assert ctrl.stats.hand_active
    for k in range(5):
        ctrl.update(0.1 + 0.001 * k, q, v, {cfg.hand: np.zeros(6)})
    assert not ctrl.stats.hand_active


def test_desired_wrench_changes_at_run_time(cfg):
    ctrl = WholeBodyController(cfg.with_mode("paper"))
    ctrl.set_desired_wrench(cfg.hand, [-5.0, 0.0, 0.0])
    np.testing.assert_allclose(ctrl.desired_wrench(cfg.hand)[:3], [-5.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        ctrl.set_desired_wrench(cfg.hand, [np.nan, 0.0, 0.0])


# ----------------------------------------------------------------------------- config, PD
def test_config_from_yaml_and_validation(cfg):
    assert cfg.mode in ("paper", "consistent", "pd")
    assert cfg.hand == "right_hand_contact"
    hand = cfg.contact(cfg.hand)
    assert hand.wrench[:3] == (-10.0, 0.0, 0.0)  # the hand pushes the wall with 10 N
    assert {c.link for c in cfg.contacts} >= {"left_ankle_roll_link", "right_ankle_roll_link"}
    assert cfg.qp_paper_closed_form  # the YAML's switch; false: ProxSuite
    assert not ControllerConfig.from_params(
        {"qp": {"paper_closed_form": False}}
    ).qp_paper_closed_form
    with pytest.raises(ValueError):
        replace(cfg, mode="nope")
    with pytest.raises(ValueError):
        ControllerConfig.from_params(
            {"mode": "pd", "contacts": {"names": ["x"], "x": {"normal": [0, 0, 0]}}}
        )


def test_support_desired_forces_are_a_quarter_of_the_weight(cfg):
    ctrl = WholeBodyController(cfg)
    weight = ctrl.dyn.mass * 9.81
    for c in ctrl.cfg.contacts:
        if c.link != cfg.hand and c.desired:
            assert ctrl.desired_wrench(c.link)[2] == pytest.approx(0.25 * weight)


@pytest.mark.parametrize("mode", QP_MODES)
def test_supports_carry_the_weight_without_friction_couples(cfg, mode):
    """Seated at rest, the paper's quarter-weight targets: the QP balances the weight with
    the normal forces the statics allow; the tangential forces stay near zero (issue 11).
    Without weights.support_tangential (Eq. 29's weights alone) the QP comes closer to the
    unreachable split by friction couples between feet and seat, internal forces of the closed
    chain that no torque sets (measured: 27 N per foot, 46 N on the pelvis)."""
    ns = len(cfg.contacts) - 1  # every contact but the hand (the last)

    def solve(**overrides):
        ctrl = WholeBodyController(mode_config(cfg, mode, **overrides))
        ctrl.update(0.0, seated_q(ctrl), np.zeros(ctrl.nv))
        assert ctrl.stats.fallbacks == 0
        supports = [ctrl.F_qp[ctrl.dyn.slices[i]][:3] for i in range(ns)]
        return ctrl, np.array(supports)

    ctrl, F = solve()
    weight = ctrl.dyn.mass * 9.81
    assert F[:, 2].sum() == pytest.approx(weight, rel=1e-3)
    assert np.all(F[:, 2] > 0.05 * weight)  # every support carries load, the feet too
    assert np.abs(F[:, :2]).max() < 5.0  # N (measured 3.2)
    _, F_eq29 = solve(w_support_tangential=0.0)
    assert np.abs(F_eq29[:, :2]).max() > 15.0  # N: the couples the weight removes


def test_pd_gains_are_inertia_capped(cfg):
    ctrl = WholeBodyController(cfg.with_mode("pd"))
    assert np.all(ctrl.pd_kp <= cfg.pd_kp_max + 1e-9) and np.all(ctrl.pd_kp > 0)
    wrist = ctrl.joint_names.index("right_wrist_yaw_joint")
    hip = ctrl.joint_names.index("left_hip_pitch_joint")
    assert ctrl.pd_kp[wrist] < ctrl.pd_kp[hip]  # the light wrist gets a capped gain
    q = seated_q(ctrl)
    qd = q.copy()
    qd[7 + hip] += 0.1
    ctrl.update(0.0, qd, np.zeros(ctrl.nv))  # hold qd
    tau = ctrl.update(0.001, q, np.zeros(ctrl.nv))
    assert tau[hip] == pytest.approx(ctrl.pd_kp[hip] * 0.1)  # Eq. 45, no gravity term


# ----------------------------------------------------------------------------- QP speed-ups
def _proxsuite_reference(qp) -> np.ndarray:
    """The consistent QP's data solved from scratch by ProxSuite to 1e-8 (no warm start)."""
    import proxsuite

    ref = proxsuite.proxqp.dense.QP(qp.n, NB, qp.n_in)
    ref.settings.eps_abs = 1e-8
    ref.settings.eps_rel = 0.0
    ref.settings.eps_primal_inf = 1e-10
    ref.init(qp.H, qp.g, qp.A, qp.b, qp.C, qp.l, qp.u)
    ref.solve()
    assert ref.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    return ref.results.x.copy()


def test_active_set_step_gives_the_qp_optimum_on_a_smooth_motion(cfg):
    # a slow motion, the hand pinned, then ramped in (a fake measured force: the hand pushes
    # into nothing): the step (a KKT solve on the last active set) answers nearly every tick
    # while the active set holds, and every solution is the QP's optimum. (While the hand
    # force leaves its apex, and pressing into nothing with many degenerate active rows,
    # ProxSuite answers; on the recorded closed-loop wall contact the step answered 99%.)
    ctrl = WholeBodyController(cfg.with_mode("consistent"))
    qp = ctrl._consistent
    q0 = seated_q(ctrl)
    n = np.asarray(cfg.contact(cfg.hand).normal)
    phase = np.random.default_rng(11).uniform(0.0, np.pi, ctrl.na)
    ticks, on = 400, 100
    by_step = np.zeros(ticks, dtype=bool)
    for k in range(ticks):
        t = 0.001 * k
        q = q0.copy()
        q[7:] += 0.05 * np.sin(2.0 * np.pi * t + phase)
        v = np.zeros(ctrl.nv)
        v[NB:] = 0.1 * np.pi * np.cos(2.0 * np.pi * t + phase)
        before = qp.active_set_solves
        ctrl.update(t, q, v, {cfg.hand: np.r_[n * (10.0 if k >= on else 0.0), np.zeros(3)]})
        by_step[k] = qp.active_set_solves > before
        assert ctrl.stats.fallbacks == 0
        if k % 10 == 5:
            x_ref = _proxsuite_reference(qp)
            np.testing.assert_allclose(ctrl.F_qp, x_ref[: ctrl.nf], atol=1e-5)
            np.testing.assert_allclose(qp.slack, x_ref[ctrl.nf :], atol=1e-8)
            assert _eom_residual(ctrl, q, v) < 1e-6
            Cx = qp.C @ np.r_[ctrl.F_qp, qp.slack]
            assert np.all(Cx <= qp.u + 1e-6) and np.all(Cx >= qp.l - 1e-6)
    assert ctrl.stats.hand_active
    assert by_step[1:on].mean() >= 0.95  # the hand pinned at its apex
    assert by_step.mean() >= 0.5


def test_active_set_step_refuses_a_wrong_working_set(cfg):
    # Eq. 29's weights alone on the supports' tangential forces: the feet then push back at
    # the edge of their friction pyramids (used below)
    ctrl = WholeBodyController(replace(cfg, mode="consistent", w_support_tangential=0.0))
    qp = ctrl._consistent
    q = seated_q(ctrl)
    v = np.zeros(ctrl.nv)
    for k in range(3):
        ctrl.update(0.001 * k, q, v)
    # claim every torque limit active at its upper bound: not the optimum (the torques are
    # far inside their limits), so the step must hand over to ProxSuite
    z = np.zeros(qp.n_in)
    z[qp._r_tau :] = 1.0
    qp._set_working_set(z, np.r_[ctrl.F_qp, qp.slack])
    before = qp.proxsuite_solves
    ctrl.update(0.003, q, v)
    assert qp.proxsuite_solves == before + 1
    assert ctrl.stats.fallbacks == 0
    np.testing.assert_allclose(ctrl.F_qp, _proxsuite_reference(qp)[: ctrl.nf], atol=1e-5)
    # the working set is ProxSuite's again: the next tick is the step's
    ctrl.update(0.004, q, v)
    assert qp.proxsuite_solves == before + 1
    # seated, both feet push back at the edge of their friction pyramids (rows active): ask
    # them for a forward force instead. The old working set still gives a feasible point, on
    # the pyramids' edges, but no longer the optimum: only the multiplier signs tell.
    assert any(r < 10 for r in qp._ws[0])
    for link in ("left_ankle_roll_link", "right_ankle_roll_link"):
        w = ctrl.desired_wrench(link)
        w[0] = 30.0
        ctrl.set_desired_wrench(link, w[:3], w[3:])
    ctrl.update(0.005, q, v)
    assert qp.proxsuite_solves == before + 2
    np.testing.assert_allclose(ctrl.F_qp, _proxsuite_reference(qp)[: ctrl.nf], atol=1e-5)


def test_active_set_step_refuses_non_finite_data(cfg):
    ctrl = WholeBodyController(cfg.with_mode("consistent"))
    qp = ctrl._consistent
    q = seated_q(ctrl)
    ctrl.update(0.0, q, np.zeros(ctrl.nv))
    assert qp._ws is not None
    H = qp.H.copy()
    H[0, 0] = np.nan
    assert qp._active_set_step(H, qp.g) is None
    g = qp.g.copy()
    g[3] = np.inf
    assert qp._active_set_step(qp.H, g) is None
    qp.u[qp._r_tau] = np.nan
    assert qp._active_set_step(qp.H, qp.g) is None
    # through the controller: a non-finite force command reaches the QP, which falls back
    n = np.asarray(cfg.contact(cfg.hand).normal)
    wrench = {cfg.hand: np.r_[10.0 * n, np.zeros(3)]}
    v = np.zeros(ctrl.nv)
    for k in range(1, 50):
        ctrl.update(0.001 * k, q, v, wrench)
    assert ctrl.stats.fallbacks == 0 and ctrl.stats.hand_active
    ctrl._xi[:] = np.nan
    tau = ctrl.update(0.05, q, v, wrench)
    assert ctrl.stats.fallbacks == 1 and ctrl.stats.qp_status == -2
    assert np.all(np.isfinite(tau))


def test_warm_solves_restart_from_the_configured_proximal_parameters(cfg):
    # ProxSuite's internal reset leaves mu at 1/1.1; a warm start that kept it took 60-90
    # iterations per tick through a whole wall contact. Each update restarts from warm_mu.
    ctrl = WholeBodyController(cfg.with_mode("consistent"))
    qp = ctrl._consistent
    q = seated_q(ctrl)
    v = np.zeros(ctrl.nv)
    for k in range(5):
        ctrl.update(0.001 * k, q, v)
    iterations = []
    for k in range(5, 25):
        qp.qp.update(mu_eq=1.0 / 1.1, mu_in=1.0 / 1.1)  # the solver after a reset
        qp._ws = None  # ProxSuite, not the active-set step
        qk = q.copy()
        qk[7:] += 0.002 * np.sin(k + np.arange(ctrl.na))
        ctrl.update(0.001 * k, qk, v)
        iterations.append(ctrl.stats.qp_iterations)
    assert ctrl.stats.fallbacks == 0
    assert max(iterations) <= 10 and np.mean(iterations) <= 5, iterations


def test_measured_wrenches_as_one_array_equal_the_mapping(cfg):
    """The node's fast form (an (n_contacts, 6) array, link frames) gives the same F_measured
    and torque as a mapping link -> wrench; neither changes the caller's arrays."""
    a = WholeBodyController(cfg.with_mode("consistent"))
    b = WholeBodyController(cfg.with_mode("consistent"))
    q = seated_q(a)
    rng = np.random.default_rng(7)
    v = rng.normal(0.0, 0.05, a.nv)
    W = rng.normal(0.0, 20.0, (len(cfg.contacts), 6))
    mapping = {c.link: W[i].copy() for i, c in enumerate(cfg.contacts)}
    for frame in ("local", "world"):
        tau_a = a.update(0.0, q, v, W, wrench_frame=frame).copy()
        tau_b = b.update(0.0, q, v, mapping, wrench_frame=frame)
        np.testing.assert_allclose(a.F_measured, b.F_measured, atol=1e-12)
        np.testing.assert_allclose(tau_a, tau_b, atol=1e-9)
    assert np.abs(a.F_measured).max() > 1.0  # the wrenches did arrive
    for i, c in enumerate(cfg.contacts):  # inputs untouched (rotated copies, not in place)
        np.testing.assert_array_equal(mapping[c.link], W[i])
    with pytest.raises(ValueError, match="shape"):
        a.update(0.001, q, v, W[:-1])


# ----------------------------------------------------------------------------- paper closed form
def _proxsuite_paper(qp) -> np.ndarray:
    """The paper QP's data (PaperQP.dense_data) solved from scratch by ProxSuite to 1e-11."""
    import proxsuite

    H, g, A, b = qp.dense_data()
    ref = proxsuite.proxqp.dense.QP(qp.n, qp.nv, 0)
    ref.settings.eps_abs = 1e-11
    ref.settings.eps_rel = 0.0
    ref.init(H, g, A, b, None, None, None)
    ref.solve()
    assert ref.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
    return ref.results.x.copy()


@pytest.mark.parametrize("posture", ["seated", "reach"])
@pytest.mark.parametrize("hand", ["off", "on"])
def test_paper_closed_form_gives_proxsuites_optimum(cfg, posture, hand):
    # real states: the seated or the reach posture held, perturbed postures and velocities,
    # the hand pinned (no contact) or pressing with its full desired force (ramp done); the
    # hand at Eq. 29's w_F(d) when on (hand.paper_pinned false: the QP chooses its force;
    # pinned to F_d by 1e6 against w_tau 1e-3, the reference solve at eps_abs 1e-11 does not
    # converge, test_paper_conditions checks the pinned force)
    ctrl = WholeBodyController(replace(cfg.with_mode("paper"), hand_paper_pinned=False))
    qp = ctrl._paper
    assert qp.closed_form and qp.qp is None  # no ProxSuite in this mode
    q0 = seated_q(ctrl) if posture == "seated" else reach_q(ctrl)
    v0 = np.zeros(ctrl.nv)
    n = np.asarray(cfg.contact(cfg.hand).normal)
    wrench = {cfg.hand: np.r_[n * (10.0 if hand == "on" else 0.0), np.zeros(3)]}
    ticks = 450 if hand == "on" else 1  # past the 0.4 s ramp
    for k in range(ticks):
        ctrl.update(0.001 * k, q0, v0, wrench)
    assert ctrl.stats.hand_blend == (1.0 if hand == "on" else 0.0)
    rng = np.random.default_rng(5)
    hs = ctrl.hand_slice
    for i in range(6):
        q = q0.copy()
        q[7:] += rng.uniform(-0.05, 0.05, ctrl.na)
        v = rng.normal(0.0, 0.2, ctrl.nv)
        ctrl.update(0.001 * (ticks + i), q, v, wrench)
        assert ctrl.stats.fallbacks == 0 and ctrl.stats.qp_status == 0
        x = _proxsuite_paper(qp)
        np.testing.assert_allclose(qp.result.tau, x[: ctrl.na], rtol=0.0, atol=1e-7)
        np.testing.assert_allclose(qp.result.F, x[ctrl.na :], rtol=0.0, atol=1e-7)
        assert _eom_residual(ctrl, q, v) < 1e-7
        # the hand: pinned to zero by w_inactive_force (1e6) when free, else a force of the
        # QP's choosing (the paper's QP trades it against the torques and the other wrenches)
        f_hand = np.abs(qp.result.F[hs]).max()
        assert f_hand > 1.0 if hand == "on" else f_hand < 1e-2
    assert np.abs(qp.result.tau).max() > 1.0  # not a trivial optimum


def test_paper_closed_form_equals_the_proxsuite_controller(cfg):
    # the switch: the same states through both controllers give the same torque, to the
    # ProxSuite solve's own tolerance (qp.eps_abs = 1e-7 on its residuals)
    a = WholeBodyController(cfg.with_mode("paper"))
    b = WholeBodyController(mode_config(cfg, "paper_proxsuite"))
    assert b._paper.qp is not None
    rng = np.random.default_rng(9)
    q0 = reach_q(a)
    for k in range(30):
        q = q0.copy()
        q[7:] += 0.02 * np.sin(0.1 * k + np.arange(a.na))
        v = rng.normal(0.0, 0.1, a.nv)
        tau_a = a.update(0.001 * k, q, v).copy()
        tau_b = b.update(0.001 * k, q, v)
        np.testing.assert_allclose(tau_a, tau_b, rtol=0.0, atol=1e-5)
        np.testing.assert_allclose(a.F_qp, b.F_qp, rtol=0.0, atol=1e-5)
    assert a.stats.fallbacks == b.stats.fallbacks == 0


def test_paper_closed_form_refuses_non_finite_data(cfg):
    from wbc_controller_pkg.qp import STATUS_NON_FINITE

    ctrl = WholeBodyController(cfg.with_mode("paper"))
    qp = ctrl._paper
    q = seated_q(ctrl)
    v = np.zeros(ctrl.nv)
    ctrl.update(0.0, q, v)
    assert qp.result.ok
    a_d, F_ref, w = ctrl.a_d.copy(), ctrl.F_cmd.copy(), ctrl.w_F.copy()
    active = np.ones(ctrl.nf, dtype=bool)
    for bad in ("a", "F", "w"):
        a_b, F_b, w_b = a_d.copy(), F_ref.copy(), w.copy()
        {"a": a_b, "F": F_b, "w": w_b}[bad][3] = np.nan if bad != "w" else np.inf
        assert qp.solve(a_b, F_b, w_b, active) is None, bad
        assert qp.result.ok is False and qp.result.status == STATUS_NON_FINITE
    assert qp.solve(a_d, F_ref, w, active) is not None  # and solves again
    # through the controller: a non-finite desired wrench reaches the QP, which falls back
    ctrl.F_desired[0] = np.nan
    tau = ctrl.update(0.001, q, v)
    assert ctrl.stats.fallbacks == 1 and ctrl.stats.qp_status == STATUS_NON_FINITE
    assert np.all(np.isfinite(tau))


def test_paper_closed_form_reports_a_singular_system_and_falls_back(cfg):
    from wbc_controller_pkg.qp import STATUS_SINGULAR

    # the hand alone (3 force rows) cannot balance the 6 base rows: A W^-1 A^T is singular
    hand_only = replace(cfg, mode="paper", contacts=(cfg.contact(cfg.hand),))
    ctrl = WholeBodyController(hand_only)
    q = seated_q(ctrl)
    rng = np.random.default_rng(3)
    v = rng.normal(0.0, 0.5, ctrl.nv)
    tau = ctrl.update(0.0, q, v).copy()
    assert ctrl.stats.fallbacks == 1 and ctrl.stats.qp_status == STATUS_SINGULAR
    assert ctrl._paper.result.ok is False
    # the fallback: gravity compensation + the Eq. 45 PD to the posture of the failed tick
    safe = ctrl.dyn.gravity(q)[NB:] - ctrl.pd_kd * v[NB:]
    np.testing.assert_allclose(tau, np.clip(safe, -ctrl.dyn.effort_limit, ctrl.dyn.effort_limit))
    # a solution is returned only if it meets the EoM to eps_abs: with a tolerance below
    # rounding the same well-posed seated QP is refused, not answered with a worse point
    strict = WholeBodyController(replace(cfg, mode="paper", qp_eps_abs=1e-300))
    strict.update(0.0, seated_q(strict), np.zeros(strict.nv))
    assert strict.stats.fallbacks == 1 and strict.stats.qp_status == STATUS_SINGULAR
    assert strict._paper.result.iterations == 1  # it tried one refinement step first


def test_paper_closed_form_allocates_no_arrays_per_tick(cfg):
    import tracemalloc

    ctrl = WholeBodyController(cfg.with_mode("paper"))
    qp = ctrl._paper
    ctrl.update(0.0, seated_q(ctrl), np.zeros(ctrl.nv))
    a_d, F_ref, w = ctrl.a_d.copy(), ctrl.F_cmd.copy(), ctrl.w_F.copy()
    active = np.ones(ctrl.nf, dtype=bool)
    qp.solve(a_d, F_ref, w, active)
    tracemalloc.start()
    try:
        for _ in range(50):
            assert qp.solve(a_d, F_ref, w, active) is not None
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # no temporary of the size of the QP's matrices (24 x 35 and up: 6.7 kB and more; the
    # broadcast product that scaled J by W_F^-1 buffered 7.8 kB per call); a NumPy reduction
    # alone peaks at ~0.9 kB of small objects
    assert peak < 2048, peak


# ----------------------------------------------------------------------------- trajectories
ELBOW = "right_elbow_joint"


def elbow_move(t0: float, t1: float, q0: float, q1: float) -> QuinticTrajectory:
    """A rest-to-rest move of the right elbow from q0 to q1 (rad), knots at t0 and t1 (s)."""
    return QuinticTrajectory([t0, t1], [[q0], [q1]], [[0.0], [0.0]], [[0.0], [0.0]], [ELBOW])


@pytest.fixture(scope="module")
def pd_ctrl(cfg):
    """A cheap controller (mode pd: no QP) for the trajectory rules; reset() per test."""
    return WholeBodyController(replace(cfg, mode="pd", trajectory_max_points=50))


def test_set_trajectory_refuses_bad_ones_and_keeps_the_reference(pd_ctrl):
    ctrl = pd_ctrl
    ctrl.reset()
    q, v = seated_q(ctrl), np.zeros(ctrl.nv)
    j = ctrl.joint_names.index(ELBOW)
    lower, upper = ctrl.dyn.lower[j], ctrl.dyn.upper[j]
    tol = ctrl.cfg.trajectory_limit_tolerance
    ctrl.set_trajectory(elbow_move(0.5, 2.0, 0.3, 0.6))
    ctrl.update(1.0, q, v)
    assert ctrl.stats.trajectory_time_s == 0.0
    many = np.linspace(0.0, 1.0, 51)
    bad = {
        "points: 51 points, more than trajectory.max_points": QuinticTrajectory(
            many, np.full((51, 1), 0.3), names=[ELBOW]
        ),
        f"points[1].positions: {ELBOW} = {upper + 2 * tol:.4f} rad is beyond its limits": (
            elbow_move(0.5, 1.0, 0.3, upper + 2 * tol)
        ),
        "points[0].positions": elbow_move(0.5, 1.0, lower - 2 * tol, 0.3),
        "joint_names: trajectory names unknown joints: ['no_such_joint']": QuinticTrajectory(
            [0.0, 1.0], [[0.0], [1.0]], names=["no_such_joint"]
        ),
        "joint_names: joints named more than once": QuinticTrajectory(
            [0.0, 1.0], [[0.3, 0.3], [0.4, 0.4]], names=[ELBOW, ELBOW]
        ),
        "points[0].time_from_start": elbow_move(-0.5, 1.0, 0.3, 0.4),
    }
    for message, traj in bad.items():
        with pytest.raises(ValueError, match=re.escape(message)):
            ctrl.set_trajectory(traj)
    with pytest.raises(ValueError, match="header.stamp"):
        ctrl.set_trajectory(elbow_move(0.5, 1.0, 0.3, 0.4), float("nan"))
    # the first trajectory goes on; a tick after the refusals is no refused trajectory
    ctrl.update(1.5, q, v)
    assert ctrl.stats.trajectory_time_s == 0.5
    assert ctrl.stats.trajectories_refused == 0
    # within the tolerance of a limit, and as many points as allowed: accepted
    ctrl.set_trajectory(elbow_move(0.5, 1.0, 0.3, upper + 0.5 * tol))
    ctrl.set_trajectory(QuinticTrajectory(many[:50], np.full((50, 1), 0.3), names=[ELBOW]))


@pytest.mark.parametrize("running", [False, True])
def test_a_trajectory_that_ended_is_never_replayed(pd_ctrl, running):
    """The latched /reference_trajectory reaches a (re)started controller after its end: it
    holds the measured posture (or, running, keeps its reference) instead of jumping to the
    trajectory's end."""
    ctrl = pd_ctrl
    ctrl.reset()
    q, v = seated_q(ctrl), np.zeros(ctrl.nv)
    j = ctrl.joint_names.index(ELBOW)
    q[7 + j] = 0.35
    if running:
        ctrl.set_trajectory(elbow_move(0.5, 30.0, 0.35, 0.5))
        ctrl.update(4.0, q, v)
    ctrl.set_trajectory(elbow_move(0.0, 1.0, 0.35, 1.2), start_time=2.0)  # ended at 3 s
    ref_before = ctrl._q_ref[7:].copy()
    for k in range(3):
        ctrl.update(5.0 + 0.001 * k, q, v)
        if running:
            assert ctrl.stats.trajectory_time_s == pytest.approx(1.0 + 0.001 * k)
        else:
            assert ctrl.stats.trajectory_time_s == -1.0
            np.testing.assert_array_equal(ctrl._q_ref[7:], q[7:])  # the measured posture
    assert ctrl._q_ref[7 + j] < 0.5  # not the end of the stale trajectory (1.2 rad)
    if running:
        assert abs(ctrl._q_ref[7 + j] - ref_before[j]) < 0.01
    assert ctrl.stats.trajectories_refused == 1
    assert ctrl.trajectory_status.startswith("refused to replay")
    assert "ended at 3.000 s" in ctrl.trajectory_status
    # the next one, from now, is tracked
    ctrl.set_trajectory(elbow_move(0.0, 1.0, 0.35, 0.4), start_time=None)
    ctrl.update(6.0, q, v)
    assert ctrl.stats.trajectory_time_s == 0.0
    assert ctrl.trajectory_status.startswith("tracking")


@pytest.mark.parametrize("offset, joins", [(0.05, True), (-0.05, True), (0.15, False)])
def test_a_trajectory_under_way_is_joined_only_near_the_posture(pd_ctrl, offset, joins):
    ctrl = pd_ctrl
    ctrl.reset()
    q, v = seated_q(ctrl), np.zeros(ctrl.nv)
    j = ctrl.joint_names.index(ELBOW)
    traj = elbow_move(0.0, 2.0, 0.3, 0.9)
    at_1s = np.zeros(1)
    traj.sample(1.0, at_1s, np.zeros(1), np.zeros(1))  # halfway: 0.6 rad
    q[7 + j] = at_1s[0] + offset
    ctrl.set_trajectory(traj, start_time=9.0)  # before the first state: pending
    ctrl.update(10.0, q, v)  # 1 s into it
    if joins:
        assert ctrl.stats.trajectory_time_s == pytest.approx(1.0)
        assert ctrl._q_ref[7 + j] == pytest.approx(at_1s[0])
        assert ctrl.trajectory_status.startswith("joined")
        assert ctrl.stats.trajectories_refused == 0
    else:
        assert ctrl.stats.trajectory_time_s == -1.0
        np.testing.assert_array_equal(ctrl._q_ref[7:], q[7:])  # holds the measured posture
        assert ctrl.stats.trajectories_refused == 1
        assert f"{ELBOW} is 0.150 rad from its reference" in ctrl.trajectory_status
        assert "trajectory.max_join_error (0.1 rad)" in ctrl.trajectory_status


def test_a_trajectory_that_starts_later_waits_for_its_start(pd_ctrl):
    ctrl = pd_ctrl
    ctrl.reset()
    q, v = seated_q(ctrl), np.zeros(ctrl.nv)
    ctrl.set_trajectory(elbow_move(0.5, 1.0, 0.3, 0.4), start_time=12.0)
    ctrl.update(10.0, q, v)
    assert ctrl.stats.trajectory_time_s == pytest.approx(-2.0)
    assert ctrl.stats.trajectories_refused == 0
    ctrl.update(12.6, q, v)
    assert ctrl.stats.trajectory_time_s == pytest.approx(0.6)
