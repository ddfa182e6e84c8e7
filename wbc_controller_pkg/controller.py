"""The whole-body torque controller: one :meth:`WholeBodyController.update` per 1 ms tick.

Per tick (modes ``paper`` and ``consistent``): dynamics (M, h, contact Jacobians), the
reference of Eq. 34 (joints from the trajectory or the hold posture, base holding its initial
pose), the hand-contact state machine, the QP of :mod:`wbc_controller_pkg.qp`, the status
gate and a safe fallback torque. Mode ``pd`` is the Eq. 45 baseline on the same reference.

Hand contact
------------
The hand enters the QP only while it touches: it is switched on when the measured normal
force exceeds ``hand_on_threshold`` and off after ``hand_off_ticks`` ticks below
``hand_off_threshold``. A phase p in [0, 1] rises over ``hand_ramp_time`` while touching and
falls four times faster when not; the blend ``s = smoothstep(p)`` scales the hand's desired
force and (consistent) its row of the consistency projection, so neither the torque nor the
force command jumps at the switch.

In mode ``paper`` the hand's force in the QP is pinned to ``s F_d`` by
``weights.inactive_force`` (``hand.paper_pinned``, the default): zero before the touch, the
desired force while touching, and the other contacts balance the base rows of Eqs. 29-44.
With the hand at Eq. 29's w_F(d) instead (``hand.paper_pinned: false``; its weight blended
geometrically from the pin to w_F(d)) the QP's optimum uses the hand, the longest lever on
the base, to balance the base rows: it asks the wall for tangential and pulling forces a
unilateral, frictional contact cannot give, the rubber-tipped hand slips off, and during the
off hysteresis the force it still asks of the hand in the air (up to 336 N measured) throws
the robot off the seat (bench/bench_paper_conditions.py).

Failed solves and recovery
--------------------------
A tick whose QP fails (a status other than solved, or non-finite data) reuses the last
solved torque for the first ``safe_reuse_ticks`` failed ticks of a streak (computed from a
state a millisecond or two older: the best torque there is; a one-off failure then leaves
the wall force undisturbed), and after that applies the fallback torque
``tau = g(q) + Kp (q_hold - q) - Kd v`` (gravity compensation plus the Eq. 45 joint PD,
inertia-capped gains, to the posture measured at the first failed tick of the streak): the
robot stays where it is, it is not merely damped. The failed solver is cold-started on
the next tick (no warm start and no working set from a failed solve). After
``safe_reanchor_ticks`` failed ticks in a row the reference is re-anchored at the measured
state (the motion is dropped, logged): the joints brake from their measured rates to rest
(a quintic from (q, v, 0) to rest, at most ``safe_brake_acceleration``) and the base holds
its measured pose. A reference the QP cannot follow from where the robot now is (its joint
accelerations are not variables of the QP: a demand beyond the torque limits is infeasible)
would otherwise keep every later solve failing.

Reference trajectories
----------------------
:meth:`WholeBodyController.set_trajectory` checks a trajectory before it is stored (point
count, joint names, joint limits) and the next tick decides on it with the state's time t:
its start is an absolute time (None: t). One that ended before t is never replayed, one under
way at t is joined only if the measured posture is within ``trajectory_max_join_error`` of
its reference there; a refused one leaves the reference as it was (at start-up: the posture of
the first state); ``trajectory_status`` says why, ``stats.trajectories_refused`` counts them.

Closed force loop (consistent, beyond the paper's feed-forward)
---------------------------------------------------------------
``F_cmd = s F_d + xi``, ``d xi / dt = k_i (s F_d - F_measured)`` while touching, each axis
clamped to ``force_loop_limit`` (anti-windup), frozen while the QP's hand force sits on a
bound or a solve failed, and reset when the contact is dropped.

Pure Python: no rclpy import.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from primitive_wbc import robot
from wbc_controller_pkg.config import ControllerConfig
from wbc_controller_pkg.dynamics import NB, RobotDynamics
from wbc_controller_pkg.pd import inertia_capped_gains, pd_torque
from wbc_controller_pkg.qp import ConsistentQP, PaperQP, desired_acceleration
from wbc_controller_pkg.reference import JointReference, QuinticTrajectory

log = logging.getLogger(__name__)

#: Ticks kept for the median / p99 of the tick cost.
TIMING_WINDOW = 1000
# reductions without the ndarray methods' Python-level wrappers
_sum = np.add.reduce
_max = np.maximum.reduce


def smoothstep(x: float) -> float:
    """C1 ramp 0 -> 1 on [0, 1] (3x^2 - 2x^3), clipped outside."""
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def wrench_vector(w: Any) -> np.ndarray:
    """(6,) [force N, torque N m], world axes about the link origin, from a ContactWrench-like
    object (``force_world``, ``torque_world``) or an array; None -> zeros."""
    if w is None:
        return np.zeros(6)
    if hasattr(w, "force_world"):
        return np.concatenate([np.asarray(w.force_world, float), np.asarray(w.torque_world, float)])
    arr = np.array(w, dtype=float).reshape(-1)  # a copy: callers rotate it in place
    if arr.shape == (3,):
        return np.concatenate([arr, np.zeros(3)])
    if arr.shape != (6,):
        raise ValueError(f"wrench must have 3 or 6 components, got {arr.shape}")
    return arr


def contact_rows(ours: Sequence[str], links: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Where a source's per-link wrench rows (``links``: ``/robot_state``'s contacts, the
    simulator's contact links) go among ours (``ours``: the configured contacts, in order).

    Returns
    -------
    (rows of ours, rows of the source): ``measured[ours_rows] = source[source_rows]``; a
    configured contact the source does not name keeps its row untouched.
    """
    index = {name: i for i, name in enumerate(links)}
    return (
        np.array([i for i, k in enumerate(ours) if k in index], dtype=int),
        np.array([index[k] for k in ours if k in index], dtype=int),
    )


@dataclass
class ControllerStats:
    """What the controller reports (diagnostics); times in microseconds."""

    ticks: int = 0
    fallbacks: int = 0
    #: failed ticks in a row now, the longest such streak, streaks that ended in a solve
    fallback_streak: int = 0
    fallback_streak_max: int = 0
    recoveries: int = 0
    #: references re-anchored at the measured posture after a streak of failures
    reanchors: int = 0
    torque_clips: int = 0
    qp_status: int = -1
    qp_iterations: int = 0
    tick_us: float = 0.0
    dynamics_us: float = 0.0
    build_us: float = 0.0
    solve_us: float = 0.0
    #: q_s - q of the joints at the last tick, rad (the two tracking errors below derive from it)
    tracking_error: np.ndarray = field(default_factory=lambda: np.zeros(0))
    trajectory_time_s: float = -1.0
    #: trajectories refused at the tick (ended before it, or too far to join)
    trajectories_refused: int = 0
    hand_active: bool = False
    hand_blend: float = 0.0
    force_integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tick_history_us: np.ndarray = field(default_factory=lambda: np.zeros(TIMING_WINDOW))

    @property
    def tracking_error_rms_rad(self) -> float:
        """RMS over the joints of the last tick's tracking error, rad."""
        e = self.tracking_error
        return math.sqrt(float(e @ e) / len(e)) if len(e) else 0.0

    @property
    def tracking_error_max_rad(self) -> float:
        """Largest absolute joint tracking error of the last tick, rad."""
        return float(np.abs(self.tracking_error).max()) if len(self.tracking_error) else 0.0

    def tick_percentiles(self) -> tuple[float, float]:
        """Median and p99 of the tick cost over the last window, microseconds."""
        n = min(self.ticks, TIMING_WINDOW)
        if n == 0:
            return 0.0, 0.0
        # np.median and np.percentile(h, 99) (linear), from one partial sort (a report is
        # made on the loop's thread: ~10 us instead of ~50 us for the two)
        ranks = sorted(
            {(n - 1) // 2, n // 2, math.floor(0.99 * (n - 1)), math.ceil(0.99 * (n - 1))}
        )
        part = np.partition(self.tick_history_us[:n], ranks)
        median = 0.5 * (part[(n - 1) // 2] + part[n // 2])
        x = 0.99 * (n - 1)
        lo, hi = part[math.floor(x)], part[math.ceil(x)]
        return float(median), float(lo + (hi - lo) * (x - math.floor(x)))


class WholeBodyController:
    """Joint torques that track the reference while the contacts carry the desired wrenches.

    Parameters
    ----------
    config : ControllerConfig
        Frozen configuration (``config/torque_controller.yaml``).
    model : pinocchio.Model, optional
        The controller's model; by default G1 from :mod:`primitive_wbc.robot`.

    Notes
    -----
    Call :meth:`update` once per tick with the measured state. Until a trajectory is set the
    reference holds the posture of the first update; the base reference holds the base pose
    of the first update throughout.
    """

    def __init__(self, config: ControllerConfig, model=None) -> None:
        if config.hand:
            # The hand goes last in the stacked wrench (the QP's projection relies on it).
            others = tuple(c for c in config.contacts if c.link != config.hand)
            config = replace(config, contacts=others + (config.contact(config.hand),))
        self.cfg = config
        self.dyn = RobotDynamics(config.contacts, model)
        dyn = self.dyn
        self.joint_names = dyn.joint_names
        self.na, self.nv, self.nf = dyn.na, dyn.nv, dyn.nf
        self.contact_links = [c.link for c in config.contacts]
        self._link_frame = [dyn.model.getFrameId(n) for n in self.contact_links]
        self.hand = self.contact_links.index(config.hand) if config.hand else None
        self.hand_slice = dyn.slices[self.hand] if self.hand is not None else None
        # Desired wrenches F^(d) (world, about the contact point) and weights per component.
        self.F_desired = np.zeros(self.nf)
        self.w_F = np.zeros(self.nf)
        weight = dyn.mass * dyn.gravity_norm
        for i, c in enumerate(config.contacts):
            s = dyn.slices[i]
            wrench = np.asarray(c.wrench, dtype=float)
            if i != self.hand and c.desired and config.support_weight_share > 0:
                wrench = wrench.copy()
                wrench[:3] += config.support_weight_share * weight * np.asarray(c.normal)
            self.F_desired[s] = wrench[: c.dim]
            self.w_F[s] = config.w_desired_force if c.desired else config.w_other_force
            if c.dim == 6:
                self.w_F[s.start + 3 : s.stop] /= config.moment_length**2
            if i != self.hand and config.w_support_tangential > 0:
                # The supports' tangential forces (axes other than the normal's): their desired
                # value is zero, and a large weight keeps the QP from balancing a load split
                # the statics cannot give by friction couples between seat and feet — internal
                # forces of the closed seat-leg-ground chain, which torques do not set (see
                # config/torque_controller.yaml, weights.support_tangential).
                tangential = np.abs(np.asarray(c.normal, dtype=float)) < 0.5
                self.w_F[s.start : s.start + 3][tangential] = config.w_support_tangential
        # The consistent QP weighs the hand's closed-loop target with w_hand_force instead.
        self.w_F_consistent = self.w_F.copy()
        if self.hand is not None:
            self.w_F_consistent[dyn.slices[self.hand]] = config.w_hand_force
        self._hand_normal = (
            np.asarray(config.contacts[self.hand].normal) if self.hand is not None else None
        )
        self.kp = np.r_[np.full(NB, config.base_kp), np.full(self.na, config.joint_kp)]
        self.kd = np.r_[np.full(NB, config.base_kd), np.full(self.na, config.joint_kd)]
        self.pd_kp, self.pd_kd = self._pd_gains()
        self.stats = ControllerStats()
        self._paper: PaperQP | None = None
        self._consistent: ConsistentQP | None = None
        self.mode = config.mode
        self._build_qp(self.mode)
        # Per-tick buffers.
        self.tau = np.zeros(self.na)
        self.F_cmd = np.zeros(self.nf)
        self.F_qp = np.zeros(self.nf)
        self.F_measured = np.zeros(self.nf)
        self.a_d = np.zeros(self.nv)
        self.a_c = np.zeros(self.nv)
        # q_s (nq), v_s and a_s (nv) of Eq. 34 as rows of one array, so that the joint parts
        # (columns 7:) are the (3, 29) view the reference samples into
        self._ref = np.zeros((3, dyn.nq))
        self._q_ref = self._ref[0]
        self._v_ref = self._ref[1, 1:]
        self._a_ref = self._ref[2, 1:]
        self._active = np.ones(self.nf, dtype=bool)
        self._w_paper = self.w_F.copy()
        self._log_w_inactive = math.log(config.w_inactive_force)
        self._err = np.zeros(self.na)
        self._abs_tau = np.zeros(self.na)
        self._diff = np.zeros(self.nv)
        self._e = np.zeros(3)
        self._q_hold = np.zeros(self.na)  # the fallback's posture (first failed tick)
        self._t = 0.0  # time of the current tick, s
        self._tau_solved = np.zeros(self.na)  # the last solved torque, N m
        self._solved = False  # the last tick solved its QP
        self._drift_contacts = (
            None if config.project_supports or self.hand is None else (self.hand,)
        )
        # Per contact, for the measured wrenches: link, its rows of F_measured (a view), 6-D,
        # link frame id, and whether the contact point differs from the link origin.
        self._measure_rows = [
            (
                c.link,
                self.F_measured[dyn.slices[i]],
                c.dim == 6,
                self._link_frame[i],
                self._link_frame[i] != dyn.frame_ids[i],
            )
            for i, c in enumerate(config.contacts)
        ]
        # The array form of the measured wrenches ((n_contacts, 6), link frames, contact order):
        # one batched rotation to world axes, then F_measured = world.ravel()[take].
        nc = len(config.contacts)
        self._R_links = np.zeros((nc, 3, 3))
        self._w_world = np.zeros((nc, 3, 2))
        self._measure_take = np.concatenate(
            [6 * i + np.arange(c.dim) for i, c in enumerate(config.contacts)]
        )
        self._shifted = [i for i, row in enumerate(self._measure_rows) if row[2] and row[4]]
        self._F_measured_hand = self.F_measured[self.hand_slice] if self.hand is not None else None
        self._F_cmd_hand = self.F_cmd[self.hand_slice] if self.hand is not None else None
        self._F_desired_hand = self.F_desired[self.hand_slice] if self.hand is not None else None
        self.reference: JointReference | None = None
        self._pending: tuple[QuinticTrajectory, float | None] | None = None
        #: what the last pending trajectory became (started, joined or refused, and why),
        #: and how many were decided on (reset() keeps both)
        self.trajectory_status = ""
        self.trajectory_decisions = 0
        self.reset()

    # ------------------------------------------------------------------ set-up
    def _pd_gains(self) -> tuple[np.ndarray, np.ndarray]:
        names = self.joint_names
        seated = robot.posture_vector(names, robot.SEATED_POSTURE)
        reach = seated.copy()
        reach[self.dyn.joint_index(list(robot.REACH_POSTURE))] = list(robot.REACH_POSTURE.values())
        postures = [self.dyn.neutral_q(p, (0.0, 0.0, 0.47)) for p in (seated, reach)]
        return inertia_capped_gains(self.dyn, postures, self.cfg)

    def _build_qp(self, mode: str) -> None:
        if mode == "paper" and self._paper is None:
            self._paper = PaperQP(self.dyn, self.cfg)
        if mode == "consistent" and self._consistent is None:
            hand = self.cfg.hand if self.hand is not None else None
            self._consistent = ConsistentQP(self.dyn, self.cfg, hand)

    def reset(self) -> None:
        """Forget the state: the next update holds its posture and base pose again."""
        self._solved = False
        self.reference = None
        self._base_ref = None
        self._hand_phase = 0.0
        self._hand_on = False
        self._below = 0
        self._xi = np.zeros(3)
        # stats' tracking error and force integral are the controller's buffers (no copies)
        self.stats = ControllerStats(tracking_error=self._err, force_integral=self._xi)
        self.tau[:] = 0.0

    def set_mode(self, mode: str) -> None:
        """Switch among ``paper``, ``consistent`` and ``pd`` (the QP is built on first use)."""
        if mode not in ("paper", "consistent", "pd"):
            raise ValueError(f"unknown mode {mode!r}")
        self._build_qp(mode)
        self.mode = mode
        self._solved = False  # no torque of the other mode is reused

    def set_gains(
        self,
        base_kp: float | None = None,
        base_kd: float | None = None,
        joint_kp: float | None = None,
        joint_kd: float | None = None,
    ) -> None:
        """Change the Eq. 34 gains at run time (base 1/s^2, 1/s; joints 1/s^2, 1/s), in place
        (the next tick's desired accelerations use them); None keeps a gain."""
        for value, arr, part in (
            (base_kp, self.kp, slice(0, NB)),
            (base_kd, self.kd, slice(0, NB)),
            (joint_kp, self.kp, slice(NB, None)),
            (joint_kd, self.kd, slice(NB, None)),
        ):
            if value is not None:
                if not (math.isfinite(value) and value >= 0.0):
                    raise ValueError(f"gains must be finite and >= 0, got {value}")
                arr[part] = value

    def set_desired_wrench(self, link: str, force, torque=(0.0, 0.0, 0.0)) -> None:
        """Change a contact's desired wrench at run time (world axes, N and N m)."""
        i = self.contact_links.index(link)
        s = self.dyn.slices[i]
        w = np.r_[np.asarray(force, float).reshape(3), np.asarray(torque, float).reshape(3)]
        if not np.all(np.isfinite(w)):
            raise ValueError("desired wrench must be finite")
        self.F_desired[s] = w[: s.stop - s.start]

    def desired_wrench(self, link: str) -> np.ndarray:
        """The desired wrench of ``link`` (6,), world axes, N and N m (zeros past its dim)."""
        s = self.dyn.slices[self.contact_links.index(link)]
        out = np.zeros(6)
        out[: s.stop - s.start] = self.F_desired[s]
        return out

    def set_trajectory(self, trajectory: QuinticTrajectory, start_time: float | None = None):
        """Track ``trajectory`` from ``start_time`` (s of the state's clock; None: the next
        update's time).

        The trajectory is checked here, before it is stored (a refused one leaves the current
        reference and any pending trajectory as they are, so the tick never raises on it), and
        decided on at the next :meth:`update`, which knows the state's time t: one that ended
        before t (``start_time + duration < t``) is never replayed (the controller keeps its
        reference); one under way at t is joined only if every joint it names is within
        ``trajectory_max_join_error`` (rad) of its reference at t. :attr:`trajectory_status`
        says what was decided.

        Raises
        ------
        ValueError
            More than ``trajectory_max_points`` points; a joint the robot does not have, or
            one named twice; a first point before the start; a position beyond the joint
            limits (by more than ``trajectory_limit_tolerance`` rad); a start time that is
            not finite. The message names the field (``points[k]`` is the k-th knot).
        """
        cfg = self.cfg
        k = len(trajectory.times)
        if k > cfg.trajectory_max_points:
            raise ValueError(f"points: {k} points, more than trajectory.max_points")
        known = set(self.joint_names)
        unknown = [n for n in trajectory.names if n not in known]
        if unknown:
            raise ValueError(f"joint_names: trajectory names unknown joints: {unknown}")
        if len(set(trajectory.names)) != len(trajectory.names):
            twice = sorted({n for n in trajectory.names if trajectory.names.count(n) > 1})
            raise ValueError(f"joint_names: joints named more than once: {twice}")
        if trajectory.times[0] < 0.0:
            raise ValueError(
                f"points[0].time_from_start: {trajectory.times[0]:.6g} s, before the start"
            )
        if start_time is not None and not math.isfinite(start_time):
            raise ValueError(f"header.stamp: start time {start_time} is not finite")
        idx = self.dyn.joint_index(trajectory.names)
        tol = cfg.trajectory_limit_tolerance
        lower, upper = self.dyn.lower[idx] - tol, self.dyn.upper[idx] + tol
        p = trajectory.positions
        out = (p < lower) | (p > upper)
        if out.any():
            knot, j = (int(x[0]) for x in np.nonzero(out))
            name = trajectory.names[j]
            raise ValueError(
                f"points[{knot}].positions: {name} = {p[knot, j]:.4f} rad is beyond its "
                f"limits [{lower[j] + tol:.4f}, {upper[j] - tol:.4f}] rad "
                f"(tolerance {tol:g} rad)"
            )
        self._pending = (trajectory, start_time)

    def _start_pending(self, t: float, q: np.ndarray) -> None:
        """Decide on the pending trajectory at the state time ``t`` (s), measured posture
        ``q`` (36,): start, join or refuse it (:meth:`set_trajectory`). Never raises: a
        refused trajectory leaves the reference as it was."""
        traj, start = self._pending
        self._pending = None
        self.trajectory_decisions += 1
        saved = self._ref[:, 7:].copy()  # the reference's buffer (a candidate samples into it)
        try:
            why = self._decide(traj, start, t, q)
        except ValueError as e:  # checked in set_trajectory: not expected
            why = f"refused a trajectory: {e}"
        if why is None:
            log.info("%s", self.trajectory_status)
            return
        self._ref[:, 7:] = saved
        self.stats.trajectories_refused += 1
        self.trajectory_status = why
        log.info("%s", why)  # info: the node logs it as a warning

    def _decide(
        self, traj: QuinticTrajectory, start: float | None, t: float, q: np.ndarray
    ) -> str | None:
        """Start or join ``traj`` (and set :attr:`trajectory_status`); else why not."""
        if start is None or start >= t:  # from now, or later
            start = t if start is None else start
            self.reference.set_trajectory(traj, start)
            self.trajectory_status = (
                f"tracking a trajectory of {traj.duration:.3f} s from {start:.3f} s"
            )
            return None
        end = start + traj.duration
        if end < t:
            return (
                f"refused to replay a trajectory that ended at {end:.3f} s (start "
                f"{start:.3f} s + {traj.duration:.3f} s), before this state at {t:.3f} s: "
                "holding the reference"
            )
        # under way: the reference it would give, sampled at t, against the measured posture
        candidate = JointReference(self.joint_names, self.reference.qs, out=self._ref[:, 7:])
        candidate.set_trajectory(traj, start)
        qs = candidate.sample(t)[0]
        idx = self.dyn.joint_index(traj.names)
        err = np.abs(qs[idx] - q[7:][idx])
        j = int(np.argmax(err))
        worst, limit = float(err[j]), self.cfg.trajectory_max_join_error
        if not worst <= limit:  # NaN refuses too
            return (
                f"refused to join a trajectory under way ({t - start:.3f} s of "
                f"{traj.duration:.3f} s from {start:.3f} s): {traj.names[j]} is {worst:.3f} rad "
                f"from its reference, more than trajectory.max_join_error ({limit:g} rad): "
                "holding the reference"
            )
        self.reference = candidate
        self.trajectory_status = (
            f"joined a trajectory under way at {t - start:.3f} s of {traj.duration:.3f} s "
            f"(from {start:.3f} s; largest joint error {worst:.3f} rad)"
        )
        return None

    # ------------------------------------------------------------------ the tick
    def _measured(self, measured: Mapping[str, Any] | None, local: bool = False) -> None:
        """Measured wrenches -> F_measured (about each contact point, world axes).

        ``local``: the arrays are in the link frame (as ``/robot_state``'s contacts carry
        them) and are rotated to world axes with the link's placement at the current q.
        """
        dyn = self.dyn
        if isinstance(measured, np.ndarray):
            self._measured_array(measured, local)
            return
        for link, rows, six, link_frame, _ in self._measure_rows:
            w = measured.get(link) if measured else None
            if w is None:
                rows[:] = 0.0
                continue
            if hasattr(w, "force_world"):  # a ContactWrench: world axes already, no copy
                if not six:
                    rows[:] = w.force_world
                    continue
                rows[:3] = w.force_world
                rows[3:] = w.torque_world
            else:
                arr = wrench_vector(w)
                if local:
                    R = dyn.data.oMf[link_frame].rotation
                    arr[:3] = R @ arr[:3]
                    arr[3:] = R @ arr[3:]
                rows[:] = arr[: rows.shape[0]]
        self._shift_to_contact_points()

    def _measured_array(self, W: np.ndarray, local: bool) -> None:
        """``_measured`` for an array (n_contacts, 6) in contact order (rows of zeros for
        contacts without a measurement)."""
        nc = len(self._measure_rows)
        if W.shape != (nc, 6):
            raise ValueError(f"measured wrenches must have shape ({nc}, 6), got {W.shape}")
        oMf = self.dyn.data.oMf
        if local:
            R = self._R_links
            for i, row in enumerate(self._measure_rows):
                R[i] = oMf[row[3]].rotation
            # columns: force, torque (each R @ x of the link-frame vector)
            np.matmul(R, W.reshape(nc, 2, 3).transpose(0, 2, 1), out=self._w_world)
            world = self._w_world.transpose(0, 2, 1).reshape(-1)
        else:
            world = W.reshape(-1)
        self.F_measured[:] = world[self._measure_take]
        self._shift_to_contact_points()

    def _shift_to_contact_points(self) -> None:
        """Moments of the 6-D measured wrenches about the contact point p instead of the link
        origin o: tau_p = tau_o - r x f, r = p - o."""
        oMf = self.dyn.data.oMf
        for i in self._shifted:
            rows, link_frame = self._measure_rows[i][1], self._measure_rows[i][3]
            r = self.dyn.oMc[i].translation - oMf[link_frame].translation
            f = rows[:3]
            rows[3] -= r[1] * f[2] - r[2] * f[1]
            rows[4] -= r[2] * f[0] - r[0] * f[2]
            rows[5] -= r[0] * f[1] - r[1] * f[0]

    def _hand_state(self) -> float:
        """Update the hand contact's on/off state and ramp; return the blend s in [0, 1]."""
        if self.hand is None:
            return 0.0
        cfg = self.cfg
        fn = float(self._hand_normal @ self._F_measured_hand)
        if not self._hand_on and fn > cfg.hand_on_threshold:
            self._hand_on = True
            self._below = 0
            log.info("hand contact on (%.2f N)", fn)
        elif self._hand_on:
            self._below = self._below + 1 if fn < cfg.hand_off_threshold else 0
            if self._below >= cfg.hand_off_ticks:
                self._hand_on = False
                log.info("hand contact off")
        ramp = max(cfg.hand_ramp_time, cfg.dt)
        step = cfg.dt / ramp if self._hand_on else -4.0 * cfg.dt / ramp
        self._hand_phase = min(max(self._hand_phase + step, 0.0), 1.0)
        if self._hand_phase == 0.0:
            self._xi[:] = 0.0
        return smoothstep(self._hand_phase)

    def update(
        self,
        t: float,
        q: np.ndarray,
        v: np.ndarray,
        measured_wrenches: Mapping[str, Any] | None = None,
        wrench_frame: str = "world",
    ) -> np.ndarray:
        """One control tick.

        Parameters
        ----------
        t : float
            State time, s (sim time).
        q : ndarray, shape (36,)
            Pelvis position (m), quaternion x, y, z, w and 29 joint angles (rad), Pinocchio order.
        v : ndarray, shape (35,)
            Pelvis linear/angular velocity in the pelvis frame and 29 joint rates.
        measured_wrenches : mapping link -> wrench, or ndarray (n_contacts, 6), optional
            Measured wrench on each contact link: a ContactWrench (``force_world``,
            ``torque_world`` about the link origin) or an array (6,) of the same; or all of
            them as one array, a row [force, torque] per configured contact, in
            ``config.contacts`` order (zeros: no measurement) — the fast form.
        wrench_frame : str
            ``"world"`` (default) or ``"local"``: arrays are in the link frame (the
            ``contacts`` of ``/robot_state``), still about the link origin.

        Returns
        -------
        ndarray, shape (29,)
            Joint torques, N m, Pinocchio joint order (a view of an internal buffer).
        """
        t0 = time.perf_counter()
        cfg, dyn, st = self.cfg, self.dyn, self.stats
        self._t = t
        if self.reference is None:
            self.reference = JointReference(self.joint_names, q[7:], out=self._ref[:, 7:])
            self._base_ref = q[:7].copy()
            self._q_ref[:7] = self._base_ref
        if self._pending is not None:
            self._start_pending(t, q)
        qs, vs, as_ = self.reference.sample(t)  # views of _q_ref[7:], _v_ref[6:], _a_ref[6:]
        np.subtract(qs, q[7:], out=self._err)  # the stats' tracking error
        st.trajectory_time_s = self.reference.progress(t)
        finite = math.isfinite(float(_sum(q)) + float(_sum(v)))

        if self.mode == "pd":
            pd_torque(q[7:], v[NB:], qs, vs, self.pd_kp, self.pd_kd, self.tau)
            if cfg.pd_gravity_compensation and finite:
                self.tau += dyn.gravity(q)[NB:]
            st.qp_status, st.solve_us, st.dynamics_us = -1, 0.0, 0.0
            ok = finite and math.isfinite(float(self.tau.sum()))
            if finite:
                dyn.update_kinematics(q)  # the contact frames, for the measured wrenches
            self._measured(measured_wrenches, wrench_frame == "local")
            s = self._hand_state()
            self.F_cmd[:] = 0.0
            self.F_qp[:] = np.nan
            if not ok:
                self._fallback(q, v, finite)
            return self._finish(t0, 0.0, s)

        if not finite:
            self._fallback(q, v, False)
            return self._finish(t0, 0.0, 0.0)
        td = time.perf_counter()
        # the drift J_dot v enters the consistency projection only
        projecting = self.mode == "consistent" and (
            cfg.project_supports or self._hand_phase > 0.0 or self._hand_on
        )
        # without the supports, the projection reads the hand's drift only
        dyn.update(q, v, drift=projecting, drift_contacts=self._drift_contacts)
        t_dyn = time.perf_counter() - td
        self._measured(measured_wrenches, wrench_frame == "local")
        s = self._hand_state()
        desired_acceleration(
            dyn, q, v, self._q_ref, self._v_ref, self._a_ref, self.kp, self.kd, self.a_d, self._diff
        )

        F_cmd = self.F_cmd
        F_cmd[:] = self.F_desired
        hs = self.hand_slice
        if self.mode == "paper":
            w = self.w_F
            if hs is not None:
                self._F_cmd_hand *= s
                w = self._w_paper
                w[:] = self.w_F
                if cfg.hand_paper_pinned:
                    # pinned to s F_d: zero before the touch, the desired force after (the
                    # module docstring, "Hand contact")
                    w[hs] = cfg.w_inactive_force
                else:
                    # the hand's weight goes from "pinned to zero" to w_F(d) geometrically
                    # with the blend, so its entry into the QP does not make the torque jump
                    w[hs] = math.exp((1.0 - s) * self._log_w_inactive + s * math.log(w[hs][0]))
            res = self._paper.solve(self.a_d, F_cmd, w, self._active)
        else:
            qp = self._consistent
            if hs is not None:
                np.multiply(self._F_desired_hand, s, out=self._F_cmd_hand)
                self._F_cmd_hand += self._xi
            a = self.a_d
            if cfg.project_supports or (hs is not None and s > 0.0):  # else a_c = a_d
                a = qp.project(self.a_d, v, dyn.M, s, cfg.project_supports, out=self.a_c)
            res = qp.solve(a, F_cmd, self.w_F_consistent, hand_active=self._hand_on or s > 0.0)
            if res is not None and hs is not None:
                self._force_loop(s, res.F[hs])
        if res is None:
            st.qp_status = self._current_qp().result.status
            self._fallback(q, v, True)
        else:
            self.tau[:] = res.tau
            self.F_qp[:] = res.F
            st.qp_status = res.status
            st.qp_iterations = res.iterations
            self._tau_solved[:] = self.tau
            self._solved = True
            if st.fallback_streak:
                st.recoveries += 1
                log.info("QP solved again after %d failed ticks", st.fallback_streak)
                st.fallback_streak = 0
        st.solve_us = self._current_qp().result.solve_us
        return self._finish(t0, t_dyn * 1e6, s)

    def _force_loop(self, s: float, F_hand_qp: np.ndarray) -> None:
        cfg = self.cfg
        if not (cfg.force_loop_enabled and self._hand_on and s > 0.0):
            return
        fn_qp = float(self._hand_normal @ F_hand_qp)
        if fn_qp >= cfg.hand_force_max - 1e-6 or fn_qp <= 1e-6:
            return  # the QP's hand force is on a bound: freeze the integral (anti-windup)
        e = np.multiply(self._F_desired_hand, s, out=self._e)
        e -= self._F_measured_hand
        # an impact spike must not wind the integral up: the error is clipped to the bound
        # (np.minimum / np.maximum: np.clip's Python-level dispatch costs more than the maths)
        lim = cfg.force_loop_limit
        np.minimum(np.maximum(e, -lim, out=e), lim, out=e)
        e *= cfg.force_loop_ki * cfg.dt
        xi = self._xi
        xi += e
        np.minimum(np.maximum(xi, -lim, out=xi), lim, out=xi)

    def _current_qp(self):
        return self._paper if self.mode == "paper" else self._consistent

    def _fallback(self, q: np.ndarray, v: np.ndarray, finite: bool) -> None:
        """Safe torque (module docstring): gravity compensation plus joint PD to the posture
        of the streak's first failed tick; zero if the state is not finite. Re-anchors the
        reference after ``safe_reanchor_ticks`` failures in a row."""
        st = self.stats
        st.fallbacks += 1
        if st.fallback_streak == 0 and finite:
            self._q_hold[:] = q[7:]
        st.fallback_streak += 1
        st.fallback_streak_max = max(st.fallback_streak_max, st.fallback_streak)
        if finite and self._solved and st.fallback_streak <= self.cfg.safe_reuse_ticks:
            self.tau[:] = self._tau_solved
        elif finite:
            pd_torque(q[7:], v[NB:], self._q_hold, 0.0, self.pd_kp, self.pd_kd, self.tau)
            self.tau += self.dyn.gravity(q)[NB:]
        else:
            self.tau[:] = 0.0
        if not np.all(np.isfinite(self.tau)):
            self.tau[:] = 0.0
        self.F_qp[:] = np.nan
        if st.fallbacks <= 10 or st.fallbacks % 1000 == 0:
            log.warning("QP fallback #%d (status %s)", st.fallbacks, st.qp_status)
        if finite and st.fallback_streak == self.cfg.safe_reanchor_ticks:
            self.reanchor(self._t, q, v)

    def reanchor(self, t: float, q: np.ndarray, v: np.ndarray) -> None:
        """Re-anchor the reference at the measured state at time ``t`` (s): the joints brake
        from ``v`` to rest (module docstring), the base holds the pose of ``q``; the
        trajectory is dropped, the hand's force loop restarts."""
        st = self.stats
        st.reanchors += 1
        qj, vj = q[7:].copy(), v[NB:].copy()
        duration = max(0.1, 2.0 * float(np.max(np.abs(vj))) / self.cfg.safe_brake_acceleration)
        zero = np.zeros_like(qj)
        brake = QuinticTrajectory(
            [0.0, duration],
            np.vstack([qj, qj + 0.5 * duration * vj]),
            np.vstack([vj, zero]),
            np.vstack([zero, zero]),
            names=self.joint_names,
        )
        if self.reference is None:
            self.reference = JointReference(self.joint_names, qj, out=self._ref[:, 7:])
        self.reference.set_hold(qj)
        self.reference.set_trajectory(brake, t)
        self._pending = None
        self._base_ref = q[:7].copy()
        self._q_ref[:7] = self._base_ref
        self._xi[:] = 0.0
        log.warning(
            "reference re-anchored at the measured posture after %d failed ticks",
            st.fallback_streak,
        )

    def _finish(self, t0: float, dyn_us: float, s: float) -> np.ndarray:
        st = self.stats
        lim = self.dyn.effort_limit
        buf = self._abs_tau
        np.abs(self.tau, out=buf)
        buf -= lim
        if _max(buf) > 1e-6:  # beyond the QP's tolerance
            st.torque_clips += 1
            np.clip(self.tau, -lim, lim, out=self.tau)
        st.hand_active = self._hand_on
        st.hand_blend = s
        tick = (time.perf_counter() - t0) * 1e6
        st.tick_us = tick
        st.dynamics_us = dyn_us
        st.build_us = max(tick - dyn_us - st.solve_us, 0.0)
        st.tick_history_us[st.ticks % TIMING_WINDOW] = tick
        st.ticks += 1
        return self.tau

    def contact_report(self) -> list[dict[str, Any]]:
        """Per contact: name, active, desired / measured / commanded (QP) wrench (6,) each."""
        out = []
        for i, c in enumerate(self.cfg.contacts):
            s = self.dyn.slices[i]
            d, m, k = np.zeros(6), np.zeros(6), np.zeros(6)
            d[: c.dim] = self.F_cmd[s] if self.mode != "pd" else self.F_desired[s]
            m[: c.dim] = self.F_measured[s]
            k[: c.dim] = self.F_qp[s]
            active = self._hand_on if i == self.hand else True
            out.append(
                {"name": c.link, "active": active, "desired": d, "measured": m, "commanded": k}
            )
        return out
