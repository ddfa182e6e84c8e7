"""Closed-loop scenarios of the paper's scene, in-process: the sim core plus the controller
core, no ROS. The tests, the benchmarks and the demo reuse them.

- :func:`run_posture_hold`: the seated G1 holds its posture.
- :func:`run_wall_contact`: a scripted right-arm reach (a minimum-jerk move to
  :data:`primitive_wbc.robot.REACH_POSTURE`, a placeholder until primitives exist) puts the
  hand on the wall, which it then presses with the desired normal force (10 N).

Force statistics are the demo's (:func:`primitive_wbc.contact_stats.contact_statistics`), on
the measured hand force in the wall's frame built on the contact's configured normal (the
wall pushing back, -x): onset at the first lasting contact, the first-contact peak in the
transition after it, mean and standard deviation over the hold that follows.

Pure Python: no rclpy import.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from primitive_wbc import robot
from primitive_wbc.contact_stats import ContactWindow, contact_statistics, wall_frame
from wbc_controller_pkg.config import ControllerConfig, load_controller_config
from wbc_controller_pkg.controller import WholeBodyController, contact_rows
from wbc_controller_pkg.reference import QuinticTrajectory

log = logging.getLogger(__name__)

#: The joints the scripted reach moves: the torso leans in, the right arm reaches.
REACH_JOINTS = (
    "waist_pitch_joint",
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
)


def make_world(extra_mass: dict[str, float] | None = None, scene_path=None, scene=None):
    """The sim core's world of ``config/sim_bridge.yaml`` (or of ``scene``, a SceneConfig),
    with ``extra_mass`` (kg, per link) added in the simulation only. Imported lazily: the
    controller core does not need it."""
    from sim_bridge_pkg.simulator import SimWorld, load_scene_config

    cfg = scene if scene is not None else load_scene_config(scene_path)
    if extra_mass:
        merged = dict(cfg.extra_mass)
        for k, m in extra_mass.items():
            merged[k] = merged.get(k, 0.0) + float(m)
        cfg = replace(cfg, extra_mass=merged)
    return SimWorld(cfg)


def reach_goal(
    model,
    q_start: np.ndarray,
    wall_x: float,
    depth: float = 0.01,
    height: float = 0.60,
) -> dict[str, float]:
    """Joint goal of the scripted reach: the fingertip sphere ``depth`` m past the wall plane
    x = ``wall_x`` at ``height`` m, at the start's base pose.

    Seated, G1's arm at REACH_POSTURE falls ~2 cm short of the default scene's wall, so the
    torso leans in: damped least squares on the waist pitch and the right arm's shoulder and
    elbow, starting from REACH_POSTURE (the waist weighted 10x, so the arm moves first).

    Parameters
    ----------
    model : pinocchio.Model
        Free-flyer G1 model.
    q_start : ndarray, shape (36,)
        Configuration the reach starts from.

    Returns
    -------
    dict
        Joint name -> goal angle, rad, for :data:`REACH_JOINTS`.
    """
    import pinocchio as pin

    data = model.createData()
    names = robot.joint_names(model)
    fid = model.getFrameId(robot.HAND_CONTACT_LINK)
    q = np.array(q_start, dtype=float)
    for n, val in robot.REACH_POSTURE.items():
        q[7 + names.index(n)] = val
    iq = np.array([7 + names.index(n) for n in REACH_JOINTS])
    iv = iq - 1
    pin.framesForwardKinematics(model, data, q)
    y = float(data.oMf[fid].translation[1])
    target = np.array([wall_x - robot.HAND_CONTACT_RADIUS + depth, y, height])
    W = np.diag([10.0] + [1.0] * (len(REACH_JOINTS) - 1))
    for _ in range(100):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        e = target - data.oMf[fid].translation
        if np.linalg.norm(e) < 1e-6:
            break
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3, iv]
        q[iq] += 0.5 * np.linalg.solve(J.T @ J + 1e-3 * W, J.T @ e)
    return {n: float(q[i]) for n, i in zip(REACH_JOINTS, iq, strict=True)}


def reach_trajectory(
    joint_names: list[str],
    q_start: np.ndarray,
    goals: list[dict[str, float]],
    durations: list[float],
) -> QuinticTrajectory:
    """Rest-to-rest minimum-jerk segments from ``q_start`` (29,) through each goal in turn.

    Parameters
    ----------
    goals : list of dict
        Joint name -> angle (rad); every goal names the same joints.
    durations : list of float
        Duration of each segment, s.
    """
    if len(goals) != len(durations) or not goals:
        raise ValueError("one duration per goal, at least one goal")
    names = list(goals[0])
    idx = [joint_names.index(n) for n in names]
    knots = [np.asarray(q_start, dtype=float)[idx]] + [
        np.array([g[n] for n in names]) for g in goals
    ]
    times = np.concatenate([[0.0], np.cumsum(durations)])
    p = np.vstack(knots)
    z = np.zeros_like(p)
    return QuinticTrajectory(times, p, z, z, names=names)


def wall_reach(
    model,
    q_start: np.ndarray,
    wall_x: float,
    approach: float = 2.0,
    press: float = 4.0,
    stop: float = 0.5,
    gap: float = 0.006,
    depth: float = 0.003,
) -> QuinticTrajectory:
    """The scripted reach of the wall-contact scenario (a placeholder until primitives exist).

    Three C2 segments: from rest to ``gap`` m before the wall in ``approach`` s, arriving at
    the creep speed; a creep at constant joint rates to ``depth`` m past the wall in
    ``press`` s (the fingertip meets the wall at ~(gap + depth) / press, ~2 mm/s, wherever
    the real contact is: a rigid contact stops the hand within one step, and the
    first-contact spike grows with that speed, ~3 N per mm/s here); a stop in ``stop`` s.
    Positions come from :func:`reach_goal` at the start's base pose.
    """
    names = robot.joint_names(model)
    pre = reach_goal(model, q_start, wall_x, depth=-gap)
    final = reach_goal(model, q_start, wall_x, depth=depth)
    joints = list(pre)
    idx = [names.index(n) for n in joints]
    p_pre = np.array([pre[n] for n in joints])
    p_fin = np.array([final[n] for n in joints])
    vc = (p_fin - p_pre) / press
    p = np.vstack([np.asarray(q_start)[7:][idx], p_pre, p_fin, p_fin + 0.5 * vc * stop])
    vel = np.vstack([np.zeros_like(vc), vc, vc, np.zeros_like(vc)])
    t = np.array([0.0, approach, approach + press, approach + press + stop])
    return QuinticTrajectory(t, p, vel, np.zeros_like(p), names=joints)


@dataclass
class ClosedLoopLog:
    """Per-tick record of a closed-loop run (N ticks)."""

    t: np.ndarray  # (N,) s
    q: np.ndarray  # (N, 36)
    tau: np.ndarray  # (N, 29) N m, commanded
    hand_force: np.ndarray  # (N, 3) N, measured on the hand, world
    hand_force_cmd: np.ndarray  # (N, 3) N, the controller's hand force target
    hand_blend: np.ndarray  # (N,)
    support_fz: np.ndarray  # (N, n_support) N, measured vertical force per support
    support_fz_cmd: np.ndarray  # (N, n_support) N, the QP's vertical force per support (nan: pd)
    tick_us: np.ndarray  # (N,) controller tick cost
    fallbacks: int = 0
    torque_clips: int = 0
    wall_s: float = 0.0  # wall-clock time of the run, s
    support_links: list[str] = field(default_factory=list)

    @property
    def rtf(self) -> float:
        """Real-time factor: sim time over wall time."""
        return float(self.t[-1] + (self.t[1] - self.t[0])) / self.wall_s if self.wall_s else 0.0


def run_closed_loop(
    controller: WholeBodyController,
    world,
    duration: float,
    trajectory: QuinticTrajectory | None = None,
    trajectory_start: float = 0.0,
    record: bool = True,
) -> ClosedLoopLog:
    """Run ``duration`` s of sim time: per 1 ms step, controller.update then world.step.

    The controller reads the contact wrenches as on the graph: link-frame rows of
    ``/robot_state``'s contacts (``wrench_frame="local"``), so the in-process tick is the
    graph's tick (``bench/bench_graph.py`` compares the two).

    The trajectory (if any) is handed to the controller at ``trajectory_start`` s.
    """
    n = int(round(duration / world.dt))
    cfg = controller.cfg
    hand = cfg.hand
    supports = [c.link for c in cfg.contacts if c.link != hand]
    log_t = np.zeros(n)
    log_q = np.zeros((n, world.nq)) if record else np.zeros((0, world.nq))
    log_tau = np.zeros((n, 29)) if record else np.zeros((0, 29))
    log_f = np.zeros((n, 3))
    log_fc = np.zeros((n, 3))
    log_s = np.zeros(n)
    log_sup = np.zeros((n, len(supports)))
    log_sup_cmd = np.zeros((n, len(supports)))
    # rows of each support's vertical force in the QP's stacked wrench (F_qp)
    sup_z = [
        controller.dyn.slices[controller.contact_links.index(name)].start + 2 for name in supports
    ]
    log_tick = np.zeros(n)
    q = np.zeros(world.nq)
    v = np.zeros(world.nv)
    # the measured wrenches as the graph's controller gets them (/robot_state's contacts):
    # link frame, one row per configured contact, rotated to world axes inside the tick
    links = list(world.contact_links)
    local_all = np.zeros((len(links), 6))
    world_all = np.zeros((len(links), 6))  # for the logs
    measured = np.zeros((len(cfg.contacts), 6))
    ours, theirs = contact_rows([c.link for c in cfg.contacts], links)
    hand_row = links.index(hand) if hand in links else None
    support_rows = [(j, links.index(name)) for j, name in enumerate(supports) if name in links]
    hand_slice = controller.hand_slice
    started = trajectory is None
    t_wall = time.perf_counter()
    for k in range(n):
        world.read_state(q, v)
        t = world.time
        if not started and t >= trajectory_start - 1e-9:
            controller.set_trajectory(trajectory, t)
            started = True
        world.contact_wrenches_into(local_all, world_all)
        measured[ours] = local_all[theirs]
        tau = controller.update(t, q, v, measured, wrench_frame="local")
        world.step(tau)
        log_t[k] = t
        if record:
            log_q[k] = q
            log_tau[k] = tau
        if hand:
            if hand_row is None:
                raise KeyError(f"the hand {hand!r} is not a contact link of the world")
            log_f[k] = world_all[hand_row, :3]
            if hand_slice is not None:
                log_fc[k] = controller.F_cmd[hand_slice][:3]
        log_s[k] = controller.stats.hand_blend
        for j, row in support_rows:
            log_sup[k, j] = world_all[row, 2]
        log_sup_cmd[k] = controller.F_qp[sup_z]
        log_tick[k] = controller.stats.tick_us
    wall = time.perf_counter() - t_wall
    return ClosedLoopLog(
        t=log_t,
        q=log_q,
        tau=log_tau,
        hand_force=log_f,
        hand_force_cmd=log_fc,
        hand_blend=log_s,
        support_fz=log_sup,
        support_fz_cmd=log_sup_cmd,
        tick_us=log_tick,
        fallbacks=controller.stats.fallbacks,
        torque_clips=controller.stats.torque_clips,
        wall_s=wall,
        support_links=supports,
    )


def _controller_config(mode: str, config: ControllerConfig | None, **overrides) -> ControllerConfig:
    cfg = config if config is not None else load_controller_config()
    return replace(cfg, mode=mode, **overrides)


@dataclass
class PostureResult:
    """Outcome of :func:`run_posture_hold`."""

    mode: str
    duration: float
    joint_error_max_rad: float  # max over joints and every tick of the run
    joint_error_rms_rad: float  # RMS over joints, at the end
    base_drift_m: float  # pelvis displacement from its start, at the end
    base_tilt_rad: float  # pelvis tilt from its start orientation, at the end
    fallbacks: int
    support_fz_mean: dict[str, float]  # N, measured, mean over the last half of the run
    support_fz_cmd_mean: dict[str, float]  # N, the QP's (nan: pd), the same mean
    weight_n: float  # N, the simulated robot's weight
    log: ClosedLoopLog

    def summary(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-tick arrays)."""
        return {
            "mode": self.mode,
            "duration_s": self.duration,
            "max_joint_error_rad": self.joint_error_max_rad,
            "joint_error_rms_rad": self.joint_error_rms_rad,
            "base_drift_m": self.base_drift_m,
            "base_tilt_rad": self.base_tilt_rad,
            "fallbacks": self.fallbacks,
            "support_fz_mean_N": self.support_fz_mean,
            "support_fz_qp_mean_N": (
                None if self.mode == "pd" else self.support_fz_cmd_mean
            ),  # pd solves no QP
            "weight_N": self.weight_n,
            "rtf": self.log.rtf,
        }


def _tilt(q0: np.ndarray, q1: np.ndarray) -> float:
    import pinocchio as pin

    R0 = pin.Quaternion(q0[6], q0[3], q0[4], q0[5]).toRotationMatrix()
    R1 = pin.Quaternion(q1[6], q1[3], q1[4], q1[5]).toRotationMatrix()
    return float(np.linalg.norm(pin.log3(R0.T @ R1)))


def run_posture_hold(
    mode: str, duration: float = 10.0, config: ControllerConfig | None = None, **overrides
) -> PostureResult:
    """The seated G1 holds the posture it starts in for ``duration`` s of sim time.

    The joint error is the largest over the joints and the whole run (from the first tick);
    the support loads are means over its second half (measured, and the QP's)."""
    world = make_world()
    try:
        world.reset()
        ctrl = WholeBodyController(_controller_config(mode, config, **overrides))
        q0 = world.state().q
        weight = world.total_mass() * abs(world.config.gravity)
        lg = run_closed_loop(ctrl, world, duration)
    finally:
        world.close()
    half = len(lg.t) // 2
    err = lg.q[:, 7:] - q0[7:]
    qe = lg.q[-1]
    return PostureResult(
        mode=mode,
        duration=duration,
        joint_error_max_rad=float(np.max(np.abs(err))),
        joint_error_rms_rad=float(np.sqrt(np.mean((qe[7:] - q0[7:]) ** 2))),
        base_drift_m=float(np.linalg.norm(qe[:3] - q0[:3])),
        base_tilt_rad=_tilt(q0, qe),
        fallbacks=lg.fallbacks,
        support_fz_mean={
            n: float(np.mean(lg.support_fz[half:, j])) for j, n in enumerate(lg.support_links)
        },
        support_fz_cmd_mean={
            n: float(np.mean(lg.support_fz_cmd[half:, j])) for j, n in enumerate(lg.support_links)
        },
        weight_n=weight,
        log=lg,
    )


@dataclass
class WallContactResult:
    """Outcome of :func:`run_wall_contact`; forces in N, along the wall normal."""

    mode: str
    extra_torso_mass: float
    desired_n: float
    contact_time: float  # s, onset of the first lasting hand contact (nan: never)
    force_mean_n: float
    force_mean_error_pct: float
    force_std_pct: float
    first_contact_peak_ratio: float
    tangential_mean_n: float  # |mean tangential force| over the hold
    torque_step_max: float  # max |tau_k - tau_{k-1}| from 50 ms before onset to settle, N m
    torque_step_ref: float  # the same before the reach starts (steady holding), N m
    fallbacks: int
    log: ClosedLoopLog

    def summary(self) -> dict[str, Any]:
        """JSON-friendly summary (no per-tick arrays)."""
        return {
            "mode": self.mode,
            "extra_torso_mass_kg": self.extra_torso_mass,
            "desired_normal_force_N": self.desired_n,
            "contact_time_s": self.contact_time,
            "force_mean_N": self.force_mean_n,
            "force_mean_error_pct": self.force_mean_error_pct,
            "force_std_pct": self.force_std_pct,
            "first_contact_peak_ratio": self.first_contact_peak_ratio,
            "tangential_mean_N": self.tangential_mean_n,
            "torque_step_max_Nm": self.torque_step_max,
            "torque_step_holding_Nm": self.torque_step_ref,
            "fallbacks": self.fallbacks,
            "tick_us_median": float(np.median(self.log.tick_us)),
            "rtf": self.log.rtf,
        }


def run_wall_contact(
    mode: str,
    duration: float = 7.5,
    extra_torso_mass: float = 0.0,
    reach_start: float = 0.5,
    approach_time: float = 2.0,
    press_time: float = 4.0,
    window: ContactWindow | None = None,
    config: ControllerConfig | None = None,
    scene=None,
    press_depth: float = 0.003,
    **overrides,
) -> WallContactResult:
    """Reach to the wall and press it with the configured hand force (the paper's 10 N).

    Parameters
    ----------
    mode : str
        ``paper``, ``consistent`` or ``pd``.
    duration : float
        Sim time of the run, s.
    extra_torso_mass : float
        Mass added to ``torso_link`` in the simulation only, kg (model mismatch).
    reach_start, approach_time, press_time : float
        When the reach starts and how long its two segments take, s (see :func:`wall_reach`).
    window : ContactWindow, optional
        How the statistics are taken (:func:`primitive_wbc.contact_stats.contact_statistics`,
        the demo's definition: onset, transition with the peak, hold).
    scene : sim_bridge_pkg.simulator.SceneConfig, optional
        The world (default: ``config/sim_bridge.yaml``'s).
    press_depth : float
        m the reach's reference ends past the wall plane (:func:`wall_reach`'s ``depth``).
    """
    world = make_world({"torso_link": extra_torso_mass} if extra_torso_mass else None, None, scene)
    try:
        world.reset()
        cfg = _controller_config(mode, config, **overrides)
        ctrl = WholeBodyController(cfg)
        q0 = world.state().q
        traj = wall_reach(
            ctrl.dyn.model, q0, world.config.wall.x, approach_time, press_time, depth=press_depth
        )
        lg = run_closed_loop(ctrl, world, duration, traj, reach_start)
    finally:
        world.close()
    hand = cfg.contact(cfg.hand)
    n = np.asarray(hand.normal)
    desired = float(n @ np.asarray(hand.wrench[:3]))
    window = ContactWindow() if window is None else window
    force_wall = lg.hand_force @ wall_frame(n).T  # (K, 3): normal, t1, t2
    stats = contact_statistics(lg.t, force_wall, desired, window)
    dtau = np.abs(np.diff(lg.tau, axis=0)).max(axis=1)
    pre = (lg.t[1:] > 0.3) & (lg.t[1:] < reach_start)  # after the drop onto the seat
    ref = float(dtau[pre].max()) if pre.any() else float("nan")
    t_c = stats["contact_time_s"]
    if stats["contact"]:
        sel = (lg.t[1:] >= t_c - 0.05) & (lg.t[1:] <= t_c + window.settle_s)
        step = float(dtau[sel].max())
        mean = stats["mean"]
        tang = float(np.hypot(mean[1], mean[2]))
    else:
        step = tang = float("nan")
    return WallContactResult(
        mode=mode,
        extra_torso_mass=extra_torso_mass,
        desired_n=desired,
        contact_time=t_c,
        force_mean_n=stats["mean"][0],
        force_mean_error_pct=stats["force_mean_error_pct"],
        force_std_pct=stats["force_std_pct"],
        first_contact_peak_ratio=stats["first_contact_peak_ratio"],
        tangential_mean_n=tang,
        torque_step_max=step,
        torque_step_ref=ref,
        fallbacks=lg.fallbacks,
        log=lg,
    )
