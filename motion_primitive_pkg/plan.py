"""The plan of a Synthesize request: goals, synthesis, pinned start, guarded touch, transfer.

What primitive_server does with a request, as a pure core (no rclpy import): the node
converts the message into a :class:`PlanRequest`, calls :meth:`Planner.plan` and converts
the :class:`Plan` back. Steps (Takano & Nakamura 2017, Eq. 27 for the synthesis):

1. Check the request (primitive, duration, weights, goals; ``ValueError`` names the
   problem) and resolve its goals into posture goals (:class:`~.goals.GoalResolver`: IK of
   "touch here" points from the measured pelvis pose). A goal with a surface normal is a
   guarded touch: the primitive's motion ends at the pre-contact point, ``approach.distance``
   out along the normal.
2. Synthesize (Eq. 27), then pin the first frames (the motion starts at rest at its own
   first posture; a transfer brings the robot there) and, for a guarded touch, the last
   frames (it arrives at the pre-contact posture at rest), and synthesize again from that.
3. Check that the goals are met (``synthesis.goal_tolerance`` rad, ``ik.tolerance`` m).
   With ``clearance.enabled`` (:mod:`~.clearance`) the pinned postures are moved clear of
   the seat, the wall and the body, the arm without a goal starts from the current posture
   moved clear, and the motion is synthesized again with the clearance term.
4. Append the guarded approach (:mod:`~.approach`), leave out the joints the motion does not
   move, and prepend the minimum-jerk transfer from the current posture (:mod:`~.transfer`);
   with ``clearance.enabled`` both are corrected by the same term (:func:`~.clearance.keep_clear`):
   the corrected transfer re-timed until it keeps ``transfer.max_speed`` and
   ``transfer.max_acceleration`` (:func:`~.transfer.retime`), the other arm moving with the
   creep's own progress to a clear end posture.

Angles rad, lengths m, times s.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from motion_primitive_pkg import synthesis
from motion_primitive_pkg.approach import creep_frames, unit_normal
from motion_primitive_pkg.clearance import ClearanceTerm, keep_clear, project
from motion_primitive_pkg.goals import GoalResolver, GoalSpec, ReachIK, arm_joints_for
from motion_primitive_pkg.hmm import LeftToRightHMM
from motion_primitive_pkg.server_config import (
    MAX_ITERATIONS_LIMIT,
    ServerConfig,
    request_weight,
)
from motion_primitive_pkg.transfer import retime, transfer_frames
from primitive_wbc.robot import SEATED_POSTURE, joint_limits, posture_vector

#: Frames pinned to the motion's own first posture when it starts from the current one
#: (zero velocity and acceleration at the start under the third-difference jerk term; the
#: transfer reaches that posture at rest).
START_FRAMES = (0, 1, 2)
#: Last frames pinned to the pre-contact posture of a guarded touch (from the end).
END_FRAMES = (-3, -2, -1)
#: Frames between the posture goals that keep a guarded touch's motion behind its
#: stand-off plane (0.1 s at 100 frames/s).
CLEARANCE_SPACING = 10
#: Frames before a guarded touch's pinned end without clearance goals: they converge onto
#: the pre-contact posture, and a goal there whips the arm into the pinned end.
CLEARANCE_END_FRAMES = 20


@dataclass(frozen=True)
class Primitive:
    """One primitive of the library as the server uses it."""

    name: str
    hmm: LeftToRightHMM
    joint_names: tuple[str, ...]
    frame_rate: float  # frames/s
    description: str = ""

    @property
    def mean_duration(self) -> float:
        """Expected duration of the motion, s."""
        return (self.hmm.expected_duration_frames() - 1.0) / self.frame_rate


def _field(obj: Any, name: str, default: Any = None) -> Any:
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


def primitives_from_library(library: Any) -> dict[str, Primitive]:
    """Adapt a library (``motion_primitive_pkg.library``) to ``{name: Primitive}``.

    Accepts a mapping name -> primitive, or an object with a ``primitives`` mapping or list;
    each primitive exposes ``hmm``, ``joint_names``, ``frame_rate`` and optionally ``name``
    and ``description``.
    """
    items = _field(library, "primitives", library)
    if isinstance(items, dict):
        pairs = list(items.items())
    else:
        pairs = [(_field(p, "name"), p) for p in items]
    out = {}
    for name, p in pairs:
        out[str(name)] = Primitive(
            name=str(name),
            hmm=_field(p, "hmm"),
            joint_names=tuple(_field(p, "joint_names")),
            frame_rate=float(_field(p, "frame_rate")),
            description=str(_field(p, "description", "") or ""),
        )
    return out


@dataclass(frozen=True)
class RequestGoal:
    """One goal of a request (the fields of ``primitive_wbc_interfaces/Goal``).

    A posture (``joint_names``, ``positions``, rad) or a point for a link (``link``,
    ``point``, world m); a non-zero ``normal`` (world) makes a point goal a guarded touch.
    """

    frame: int = -1
    joint_names: tuple[str, ...] = ()
    positions: tuple[float, ...] = ()
    link: str = ""
    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PlanRequest:
    """A Synthesize request (``primitive_wbc_interfaces/srv/Synthesize``) without ROS.

    ``duration`` 0 = the primitive's mean, s; weights <= 0 = the server's, rad^-2;
    ``max_iterations`` 0 = the server's.
    """

    primitive: str
    duration: float = 0.0
    goals: tuple[RequestGoal, ...] = ()
    w_g: float = 0.0
    w_d: float = 0.0
    init: str = "mean"
    max_iterations: int = 0


@dataclass
class Plan:
    """The answer to a request: the trajectory to execute and how it was made.

    Attributes
    ----------
    joint_names : tuple of str
        The joints the trajectory drives (the others are held by the controller).
    z : ndarray (K, len(joint_names)), rad
        Transfer + synthesized motion + guarded approach, at ``frame_rate``.
    frame_rate : float
        frames/s.
    n_frames : int
        Frames of the synthesized motion (l).
    n_transfer, n_approach : int
        Frames of the transfer before it and of the guarded approach after it.
    result : SynthesisResult
        The last synthesis (all of the primitive's joints).
    w_g, w_d : float
        The weights used, rad^-2.
    goals : list of PostureGoal
        All posture goals of the last synthesis (request's, pins, clearance).
    """

    joint_names: tuple[str, ...]
    z: np.ndarray
    frame_rate: float
    n_frames: int
    n_transfer: int
    n_approach: int
    result: synthesis.SynthesisResult
    w_g: float
    w_d: float
    goals: list = field(default_factory=list)

    def summary(self, prim: str, n_goals: int, cfg: ServerConfig) -> str:
        """One line for the response message and the log."""
        res = self.result
        return (
            (
                f"a transfer of {self.n_transfer} frames from the current posture, then "
                if self.n_transfer
                else ""
            )
            + f"{prim}: {self.n_frames} frames ({(self.n_frames - 1) / self.frame_rate:.3g} s),"
            f" {n_goals} goals, {res.iterations} iterations, max goal error "
            f"{res.goal_error_max:.2e} rad"
            + (
                ""
                if not self.n_approach
                else f", then a guarded approach of {self.n_approach} "
                f"frames ({cfg.approach.distance * 1e3:.0f} mm at "
                f"{cfg.approach.speed * 1e3:.1f} mm/s)"
            )
        )


class PlanError(ValueError):
    """A request that cannot be planned; ``goal_error_rad`` when the synthesis missed."""

    def __init__(self, message: str, goal_error_rad: float = 0.0) -> None:
        super().__init__(message)
        self.goal_error_rad = float(goal_error_rad)


class Planner:
    """Plans Synthesize requests for a library of primitives on G1 (see module doc).

    Parameters
    ----------
    primitives : dict name -> Primitive
    ik : ReachIK
        G1's IK (its ``base`` is set per request to the measured pelvis pose).
    rng : numpy Generator
        For ``init: random``.
    """

    def __init__(
        self,
        primitives: dict[str, Primitive],
        ik: ReachIK,
        rng: np.random.Generator,
        clearance_model=None,
    ) -> None:
        self.primitives = primitives
        self.ik = ik
        self.rng = rng
        #: motion_primitive_pkg.clearance.ClearanceModel (built on the first request with
        #: ``clearance.enabled``: ~2.5 s of CPU, the convex hulls of G1's meshes)
        self.clearance_model = clearance_model
        lower, upper, _ = joint_limits(ik.model)
        self.resolvers: dict[str, GoalResolver] = {}
        for prim in primitives.values():
            idx = [ik.joint_names.index(n) for n in prim.joint_names]
            self.resolvers[prim.name] = GoalResolver(
                list(prim.joint_names), lower[idx], upper[idx], ik
            )

    # ------------------------------------------------------------------ request
    def _frames(self, prim: Primitive, duration: float, cfg: ServerConfig) -> int:
        if not math.isfinite(duration) or duration < 0.0:
            raise PlanError(f"duration must be >= 0 s (0 = the primitive's), got {duration}")
        if duration == 0.0:
            duration = prim.mean_duration
        if duration > cfg.max_duration:
            raise PlanError(f"duration {duration:.3g} s exceeds the limit {cfg.max_duration} s")
        n_frames = int(round(duration * prim.frame_rate)) + 1
        if n_frames < prim.hmm.n_states:
            raise PlanError(
                f"duration {duration:.3g} s is too short for {prim.name!r}: it needs at least "
                f"{(prim.hmm.n_states - 1) / prim.frame_rate:.3g} s "
                f"({prim.hmm.n_states} frames at {prim.frame_rate:g} frames/s)"
            )
        return n_frames

    def _specs(self, goals, n_frames: int, cfg: ServerConfig):
        """Request goals -> GoalSpecs (a guarded touch's point moved out to the
        pre-contact point) and the touch (link, point (3,), unit normal (3,)) or None."""
        specs, touch = [], None
        for g in goals:
            point = tuple(float(c) for c in g.point) if g.link else None
            normal = unit_normal(g.normal)
            if normal is not None:
                if not g.link:
                    raise PlanError("a goal with a normal needs a link and a point")
                if g.frame not in (-1, n_frames - 1):
                    raise PlanError(
                        f"a guarded touch (normal) must be at the last frame, got frame {g.frame}"
                    )
                if touch is not None:
                    raise PlanError("at most one goal may have a normal")
                touch = (g.link, np.array(point), normal)
                # the primitive's motion ends at the pre-contact point
                point = tuple(np.array(point) + cfg.approach.distance * normal)
            specs.append(
                GoalSpec(
                    frame=int(g.frame),
                    joint_names=tuple(g.joint_names),
                    positions=tuple(g.positions),
                    link=g.link,
                    point=point,
                )
            )
        return specs, touch

    # ------------------------------------------------------------------ plan
    def plan(
        self,
        request: PlanRequest,
        cfg: ServerConfig,
        current: dict[str, float] | None = None,
        base: np.ndarray | None = None,
    ) -> Plan:
        """Plan ``request`` (see module doc).

        Parameters
        ----------
        cfg : ServerConfig
            The server's validated parameters.
        current : dict joint name -> rad, optional
            The robot's posture: the motion starts there (a transfer), unless the request
            sets one of frames 0-2 or ``current`` lacks a joint of the primitive.
        base : (7,) m and quaternion x, y, z, w, optional
            Pelvis pose for task-space goals (None: the IK's configured one).

        Raises
        ------
        PlanError
            A ``ValueError`` naming the problem of a bad request or a missed goal.
        """
        if base is not None:
            self.ik.base[:] = base
        prim = self.primitives.get(request.primitive)
        if prim is None:
            raise PlanError(
                f"unknown primitive {request.primitive!r} (known: {', '.join(self.primitives)})"
            )
        n_frames = self._frames(prim, float(request.duration), cfg)
        w_g = request_weight("w_g", request.w_g, cfg.w_g)
        w_d = request_weight("w_d", request.w_d, cfg.w_d)
        weights = cfg.weights
        if request.w_g > 0.0 or request.w_d > 0.0:  # the request's own: fixed
            weights = replace(weights, preset="fixed", w_g=w_g, w_d=w_d)
        else:
            weights = replace(weights, w_d=w_d)
        if len(request.goals) > cfg.max_goals:
            raise PlanError(f"{len(request.goals)} goals exceed the limit of {cfg.max_goals}")
        init = request.init or "mean"
        if init not in ("mean", "random"):
            raise PlanError(f"init must be 'mean' or 'random', got {init!r}")
        max_it = int(request.max_iterations) or cfg.max_iterations
        if max_it > MAX_ITERATIONS_LIMIT:
            raise PlanError(f"max_iterations {max_it} exceeds {MAX_ITERATIONS_LIMIT}")
        layout = synthesis.mean_layout(prim.hmm, n_frames)
        specs, touch = self._specs(request.goals, n_frames, cfg)
        resolver = self.resolvers[prim.name]
        resolver.ik_tolerance = cfg.ik_tolerance
        try:
            request_goals = resolver.resolve(specs, n_frames, layout)
        except PlanError:
            raise
        except ValueError as exc:  # the resolver names the goal and its problem
            raise PlanError(str(exc)) from exc
        goals = list(request_goals)
        q_current = self._start_posture(prim, request_goals, current)

        # the first pass chooses the weights (Weights preset: with "precision", w_g and
        # the deformation term's w_s and reference from the goal-free motion); the later
        # passes (pins, clearance) keep them
        res = synthesis.synthesize_weighted(
            prim.hmm,
            n_frames,
            goals,
            weights,
            prim.frame_rate,
            init=init,
            max_iterations=max_it,
            rtol=cfg.rtol,
            random_state=self.rng,
        )
        w_g, w_d = res.w_g, res.w_d
        w_s, reference = res.w_s, res.reference

        def run(goals, init, clearance=None):
            return synthesis.synthesize(
                prim.hmm,
                n_frames,
                goals,
                w_g=w_g,
                w_d=w_d,
                init=init,
                max_iterations=max_it,
                rtol=cfg.rtol,
                random_state=self.rng,
                w_s=w_s,
                reference=reference,
                clearance=clearance,
            )

        anchored = w_s > 0.0 and not any(g.frame % n_frames in (0, 1, 2) for g in goals)
        if (q_current is not None or touch is not None) and np.all(np.isfinite(res.z)):
            # The motion starts at rest at its own first posture (the transfer brings the
            # robot there) and a guarded touch arrives at its pre-contact posture at rest
            # (the creep starts from zero velocity): pin every joint's first / last frames
            # to where the first pass put them (zero velocity and acceleration under the
            # jerk term) and synthesize again from that result.
            idx = tuple(range(len(prim.joint_names)))
            pin = synthesis.pin_weight(w_g, w_d, w_s)
            pins = []
            if q_current is not None:
                first = tuple(float(x) for x in res.z[0])
                pins += [
                    synthesis.PostureGoal(frame=f, joints=idx, positions=first, weight=pin)
                    for f in START_FRAMES
                ]
            elif anchored:  # keep the primitive's own start (synthesize_weighted)
                pins += [
                    synthesis.PostureGoal(f, idx, tuple(float(x) for x in res.z[f]), pin)
                    for f in START_FRAMES
                ]
            if touch is not None:
                rest = tuple(float(x) for x in res.z[-1])
                pins += [
                    synthesis.PostureGoal(frame=f, joints=idx, positions=rest, weight=pin)
                    for f in END_FRAMES
                ]
            pinned = {g.frame % n_frames for g in pins}
            goals = [g for g in goals if g.frame % n_frames not in pinned] + pins
            res = run(goals, res.z)
        if touch is not None and np.all(np.isfinite(res.z)):
            res, goals = self._keep_clear(prim, res, goals, touch, n_frames, run, cfg)
        if cfg.clearance.enabled and np.all(np.isfinite(res.z)):
            res, goals = self._clear_motion(
                prim, res, goals, request_goals, q_current, touch, n_frames, run, cfg
            )
        if not np.all(np.isfinite(res.z)):
            raise PlanError("synthesis diverged (non-finite trajectory)")
        missed, worst = resolver.check_reached(specs, request_goals, res.z, cfg.goal_tolerance)
        if missed is not None:
            raise PlanError(
                f"{missed}; w_g = {w_g:g}, w_d = {w_d:g} rad^-2",
                goal_error_rad=max(worst, res.goal_error_max),
            )
        z = res.z
        n_approach = 0
        if touch is not None:
            creep = self._guarded_approach(prim, res.z[-1], touch, cfg)
            if cfg.clearance.enabled and len(creep):
                # the creep leans the waist: the other arm keeps clear (its joints only)
                other = "left" if touch[0].startswith("right_") else "right"
                term = self.clearance_term(
                    prim.joint_names, cfg, _arm(other), skip_touch_from=0, push_out=False
                )
                creep = self._clear_creep(prim, res.z[-1], creep, term, _arm(other), w_d)
            n_approach = len(creep)
            z = np.vstack([z, creep])
        # The joints the motion does not move (a reach primitive's legs: constant channels,
        # the posture they were retargeted in) are left out: the controller holds them where
        # it holds them now, instead of being sent back to the demonstrations' posture.
        moving = np.ptp(z, axis=0) > cfg.still_joint_tolerance
        if not moving.any():
            moving[:] = True
        z = z[:, moving]
        names = tuple(n for n, m in zip(prim.joint_names, moving, strict=True) if m)
        n_transfer = 0
        if q_current is not None:
            transfer = transfer_frames(q_current[moving], z[0], cfg.transfer, prim.frame_rate)
            if cfg.clearance.enabled and len(transfer) >= 3:
                # the transfer leaves the rest posture's contacts (hands on the thighs) and
                # keeps clear, ends held (at rest: first and last three frames)
                full = np.tile(q_current, (len(transfer) + 1, 1))
                full[:-1, moving] = transfer
                full[-1, moving] = z[0]
                term = self.clearance_term(
                    prim.joint_names,
                    cfg,
                    (*_arm("left"), *_arm("right")),
                    from_rest=True,
                    push_out=False,
                )
                k = len(full)
                pins = (0, 1, 2, k - 3, k - 2, k - 1)
                path = keep_clear(full, term, w_d, pinned=pins)[:, moving]
                # the correction has no speed bound of its own: the path slowed down until
                # it keeps transfer.max_speed and max_acceleration, at rest at both ends
                tc = cfg.transfer
                transfer = retime(path, tc.max_speed, prim.frame_rate, tc.max_acceleration)[:-1]
            n_transfer = len(transfer)
            z = np.vstack([transfer, z])
        return Plan(
            joint_names=names,
            z=z,
            frame_rate=prim.frame_rate,
            n_frames=n_frames,
            n_transfer=n_transfer,
            n_approach=n_approach,
            result=res,
            w_g=w_g,
            w_d=w_d,
            goals=goals,
        )

    # ------------------------------------------------------------------ pieces
    def _start_posture(
        self, prim: Primitive, goals: list, current: dict[str, float] | None
    ) -> np.ndarray | None:
        """The current posture (d,) the motion must start from, or None: the request sets
        one of the first frames itself, or no (complete) posture is known."""
        if not current or any(g.frame in START_FRAMES for g in goals):
            return None
        if not all(n in current for n in prim.joint_names):
            return None
        return np.array([float(current[n]) for n in prim.joint_names])

    def full_posture(self, prim: Primitive, frame: np.ndarray) -> np.ndarray:
        """G1's whole joint posture (29,) for a frame (d,) of ``prim`` (the joints it lacks
        at the seated posture), rad."""
        return self.posture_of(prim.joint_names, frame)

    def posture_of(self, names, frame: np.ndarray) -> np.ndarray:
        """G1's whole joint posture (29,), rad, for ``frame`` (angles of the joints
        ``names``); the other joints at the seated posture (what the controller holds)."""
        posture = posture_vector(self.ik.joint_names, SEATED_POSTURE)
        posture[[self.ik.joint_names.index(n) for n in names]] = frame
        return posture

    def link_path(self, prim: Primitive, z: np.ndarray, link: str) -> np.ndarray:
        """World positions (K, 3), m, of ``link`` along the frames z (K, d) of ``prim``."""
        return np.array([self.ik.frame_position(self.full_posture(prim, f), link) for f in z])

    def clearance_term(
        self,
        names,
        cfg: ServerConfig,
        joints,
        skip_touch_from=None,
        from_rest=False,
        push_out=True,
    ) -> ClearanceTerm:
        """The clearance term (:class:`~.clearance.ClearanceTerm`) of frames of the joints
        ``names`` (the others at the seated posture) moving ``joints``."""
        if self.clearance_model is None:
            from motion_primitive_pkg.clearance import ClearanceModel

            self.clearance_model = ClearanceModel(
                self.ik.model, cfg.clearance.scene, base=self.ik.base
            )
        self.clearance_model.base[:] = self.ik.base
        lower, upper, _ = joint_limits(self.ik.model)
        idx = [self.ik.joint_names.index(n) for n in names]
        return ClearanceTerm(
            self.clearance_model,
            names,
            posture_vector(self.ik.joint_names, SEATED_POSTURE),
            cfg.clearance.margin,
            cfg.clearance.weight,
            joints,
            skip_touch_from=skip_touch_from,
            from_rest=from_rest,
            push_out=push_out,
            bounds=(lower[idx], upper[idx]),
        )

    def plan_clearance(self, plan: Plan, cfg: ServerConfig):
        """The smallest clearance (:class:`~.clearance.Clearance`) along a plan's whole
        trajectory (transfer, motion, approach): from the first frame's rest contacts on
        (they may be left, not deepened), the touching hand's pairs with the wall left out
        from ``clearance.touch_frames`` before the motion's end."""
        skip = None
        if plan.n_approach:
            skip = plan.n_transfer + plan.n_frames - cfg.clearance.touch_frames
        term = self.clearance_term(plan.joint_names, cfg, (), skip, from_rest=True)
        return term.clearance(plan.z)

    def _clear_motion(
        self, prim, res, goals, request_goals, q_current, touch, n_frames, run, cfg: ServerConfig
    ):
        """Keep both arms clear of the seat, the wall and the body (the clearance term of
        :func:`~.synthesis.synthesize`): the pinned first / last postures are moved clear
        first (:func:`~.clearance.project`), then the motion is synthesized again with the
        term, from the last result."""
        joints = (*_arm("left"), *_arm("right"))
        skip = n_frames - cfg.clearance.touch_frames if touch is not None else None
        term = self.clearance_term(prim.joint_names, cfg, joints, skip_touch_from=skip)
        init = res.z.copy()
        # An arm without a goal of its own (the one that does not touch) starts from its
        # rest posture (the current one, else the motion's first frame) moved clear: the
        # primitive's free arm hangs its hand 9 cm into the seat beside the thigh, a pocket
        # the local (linearized) term cannot leave (projecting the primitive's first frame
        # out of it moved the arm 1.6 rad); from outside it, the term keeps it out while
        # the likelihood pulls it toward the primitive.
        goal_joints = {j for g in request_goals for j in g.joints}
        rest, free = None, set()
        for side in ("left", "right"):
            cols = [prim.joint_names.index(j) for j in _arm(side) if j in prim.joint_names]
            if not cols or goal_joints & set(cols):
                continue
            if rest is None:
                start = res.z[0] if q_current is None else q_current
                rest = project(start, term)
            init[:, cols] = rest[cols]
            free |= set(cols)
        if rest is not None:  # pins of the free arm: its rest posture
            goals = [
                replace(
                    g,
                    positions=tuple(
                        float(rest[j]) if j in free and g.weight > 0.0 else float(p)
                        for j, p in zip(g.joints, g.positions, strict=True)
                    ),
                )
                for g in goals
            ]
        moved, done = {}, {}
        for g in goals:
            f = g.frame % n_frames
            if g.weight > 0.0 and len(g.joints) == len(prim.joint_names) and f not in moved:
                near_end = skip is not None and f >= skip
                key = (g.positions, near_end)
                if key not in done:
                    one = self.clearance_term(
                        prim.joint_names, cfg, joints, skip_touch_from=0 if near_end else None
                    )
                    done[key] = project(np.asarray(g.positions), one)
                moved[f] = done[key]
        goals = [
            replace(g, positions=tuple(float(x) for x in moved[g.frame % n_frames]))
            if g.frame % n_frames in moved and g.weight > 0.0
            else g
            for g in goals
        ]
        out = run(goals, init, clearance=term)
        if not np.all(np.isfinite(out.z)):
            return res, goals
        return out, goals

    def _clear_creep(self, prim, q_pre, creep, term, arm, w_d) -> np.ndarray:
        """The creep (k, d) with the other arm (joints ``arm``) kept clear: it moves with the
        creep's own progress (the smooth, slow profile of :func:`~.approach.creep_frames`)
        from its pre-contact posture to that of the creep's end moved clear
        (:func:`~.clearance.project`), both ends held at rest, and what still falls short on
        the way is corrected by :func:`~.clearance.keep_clear`. (Corrected from the
        pre-contact posture alone, with a free end, its wrist whipped at 3 rad/s in the last
        frames.)"""
        path = np.vstack([q_pre, creep])
        delta = path[-1] - q_pre
        if not np.any(delta):
            return creep
        progress = (path - q_pre) @ delta / (delta @ delta)  # 0 .. 1, creep_fractions
        # the end moved out to the requirement + MODEL_BUFFER: the frames on the way keep
        # clear with room to spare (moved to the requirement only, the correction that
        # keep_clear still made before the held end bent the shoulder at 16 rad/s^2)
        pushing = copy.copy(term)
        pushing.push_out = True
        end = project(path[-1], pushing)
        cols = [k for k, n in enumerate(prim.joint_names) if n in arm]
        path[:, cols] = q_pre[cols] + progress[:, None] * (end[cols] - q_pre[cols])
        k = len(path)
        path = keep_clear(path, term, w_d, pinned=(0, 1, 2, k - 3, k - 2, k - 1))
        return path[1:]

    def _keep_clear(self, prim, res, goals, touch, n_frames, run, cfg: ServerConfig):
        """Keep a guarded touch's motion out of the stand-off until its end (Eq. 27 goals,
        linearised by IK like the touch goal itself).

        The motion ends at the pre-contact point p, ``approach.distance`` out along the
        surface normal n, and the creep goes in from there. Before that the link must stay
        behind the plane through p: a frame with (x - p) . n < -clearance_tolerance is
        pulled back: posture goals (IK of the arm and waist from the frame's posture) put
        the link ``approach.clearance_margin`` behind the plane at the frames of a grid
        (every :data:`CLEARANCE_SPACING`) around the crossing, and the motion is
        synthesized again; at most ``approach.clearance_passes`` times.
        """
        link, point, normal = touch
        pre = point + cfg.approach.distance * normal
        order = [self.ik.joint_names.index(n) for n in prim.joint_names]
        joints = (*arm_joints_for(link), "waist_pitch_joint")
        idx = [k for k, n in enumerate(prim.joint_names) if n in joints]
        last_free = n_frames - len(END_FRAMES)
        clear: dict[int, synthesis.PostureGoal] = {}  # frame -> its clearance goal
        for _ in range(cfg.approach.clearance_passes):
            path = self.link_path(prim, res.z[:last_free], link)
            depth = (path - pre) @ normal
            inside = np.flatnonzero(depth < -cfg.approach.clearance_tolerance)
            if not len(inside):
                break
            # goals on a grid of CLEARANCE_SPACING frames around the frames inside the plane
            # (goals at neighbouring frames, with postures a few hundredths of a radian
            # apart, would make the motion jerk between them)
            grid = {int(f) for f in (inside // CLEARANCE_SPACING) * CLEARANCE_SPACING}
            grid |= {f + CLEARANCE_SPACING for f in grid}
            for f in sorted(g for g in grid if g < last_free - CLEARANCE_END_FRAMES):
                if f in clear and depth[f] >= cfg.approach.clearance_margin:
                    continue
                push = max(cfg.approach.clearance_margin - depth[f], 0.0)
                sol = self.ik.solve(
                    path[f] + push * normal,
                    self.full_posture(prim, res.z[f]),
                    frame_name=link,
                    joints=joints,
                )
                q = sol.posture[order]
                clear[f] = synthesis.PostureGoal(
                    frame=f, joints=tuple(idx), positions=tuple(float(q[i]) for i in idx)
                )
            goals = [g for g in goals if g.frame % n_frames not in clear] + list(clear.values())
            res = run(goals, res.z)
            if not np.all(np.isfinite(res.z)):
                break
        return res, goals

    def _guarded_approach(
        self, prim: Primitive, q_pre: np.ndarray, touch, cfg: ServerConfig
    ) -> np.ndarray:
        """Creep frames (k, d) from the pre-contact posture ``q_pre`` to the touch point."""
        link, point, _ = touch
        order = [self.ik.joint_names.index(n) for n in prim.joint_names]
        # the arm alone runs out of reach within centimetres of the primitive's end
        # posture: the creep may lean the waist too
        joints = (*arm_joints_for(link), "waist_pitch_joint")
        sol = self.ik.solve(point, self.full_posture(prim, q_pre), frame_name=link, joints=joints)
        if sol.error_m > cfg.ik_tolerance:
            raise PlanError(
                f"touch point {point.round(3).tolist()} out of reach of {link} "
                f"({sol.error_m * 1e3:.0f} mm)"
            )
        return creep_frames(q_pre, sol.posture[order], cfg.approach, prim.frame_rate)


def _arm(side: str) -> tuple[str, ...]:
    """G1's arm joints of one side ("left", "right")."""
    return tuple(j.replace("right_", f"{side}_", 1) for j in arm_joints_for("right_hand"))
