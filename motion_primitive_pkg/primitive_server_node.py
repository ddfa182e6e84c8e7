"""primitive_server: the motion primitive library behind three services (thin ROS node).

Services (names and types from ``primitive_wbc.topics`` and ``primitive_wbc_interfaces``):

- ``/primitive_server/synthesize`` (Synthesize): goal-conditioned synthesis (Eq. 27 of
  Takano & Nakamura 2017, :mod:`motion_primitive_pkg.synthesis`); goals are joint postures
  or task-space points ("touch here", :mod:`motion_primitive_pkg.goals`). With
  ``execute`` the trajectory is also published on ``/reference_trajectory``
  (trajectory_msgs/JointTrajectory, transient local; positions rad, velocities rad/s,
  accelerations rad/s^2), its ``header.stamp`` the absolute sim time its first point is
  meant for: the newest ``/clock`` at publication plus ``trajectory_lead`` (zero before any
  ``/clock``: "start at the controller's next tick"). A restarted controller, which receives
  the latched last one, never replays one that has ended.
- ``/primitive_server/recognize`` (Recognize): primitives ranked by log-likelihood per
  frame (:mod:`motion_primitive_pkg.recognition`).
- ``/primitive_server/list_primitives`` (ListPrimitives).

Every bad request gets ``success = false`` and a message; the node keeps serving. Service
introspection (CONTENTS) publishes requests and answers on ``<service>/_service_event``
for the recorder. Parameters: :data:`motion_primitive_pkg.server_config.SCHEMA`
(``config/primitive_server.yaml``), checked at start-up and on every run-time change; a
valid change applies to the next request.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.service_introspection import ServiceIntrospectionState
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from motion_primitive_pkg import recognition, synthesis
from motion_primitive_pkg.approach import creep_frames, unit_normal
from motion_primitive_pkg.goals import GoalResolver, GoalSpec, ReachIK, arm_joints_for
from motion_primitive_pkg.hmm import LeftToRightHMM
from motion_primitive_pkg.server_config import (
    MAX_ITERATIONS_LIMIT,
    SCHEMA,
    ServerConfig,
    check_parameter,
    request_weight,
)
from motion_primitive_pkg.transfer import transfer_frames
from primitive_wbc import params as wbc_params
from primitive_wbc import topics
from primitive_wbc.node_utils import LATCHED_QOS, declare_schema, spin_node
from primitive_wbc.robot import (
    SEATED_POSTURE,
    joint_limits,
    joint_names,
    load_pinocchio_model,
    posture_vector,
)
from primitive_wbc_interfaces.srv import ListPrimitives, Recognize, Synthesize

NODE_NAME = "primitive_server"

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


def load_primitives(path: str) -> dict[str, Primitive]:
    """The library at ``path`` ("" = the embedded default library).

    Raises
    ------
    FileNotFoundError, motion_primitive_pkg.library.LibraryFormatError
        No such file, or a malformed one (also: a joint that G1 does not have).
    """
    from motion_primitive_pkg import library

    if not path:
        return primitives_from_library(library.default_library())
    robot_joints = joint_names(load_pinocchio_model())
    return primitives_from_library(library.load_library(path, expected_joint_names=robot_joints))


def _duration_msg(seconds: float) -> Duration:
    ns = int(round(seconds * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def trajectory_message(names: tuple[str, ...], z: np.ndarray, frame_rate: float) -> JointTrajectory:
    """A JointTrajectory (stamp zero) of the synthesized ``z`` (l, d) at ``frame_rate``."""
    v, a = synthesis.trajectory_derivatives(z, frame_rate)
    msg = JointTrajectory()
    msg.joint_names = list(names)
    for t in range(len(z)):
        msg.points.append(
            JointTrajectoryPoint(
                positions=z[t].tolist(),
                velocities=v[t].tolist(),
                accelerations=a[t].tolist(),
                time_from_start=_duration_msg(t / frame_rate),
            )
        )
    return msg


class PrimitiveServer(Node):
    """The primitive server node (see module docstring)."""

    NODE_NAME = NODE_NAME

    def __init__(self, primitives: dict[str, Primitive] | None = None, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # the schema's defaults and the overrides, checked (ParameterError names a bad one)
        flat = declare_schema(self, SCHEMA)
        p = wbc_params.unflatten(flat)
        #: the validated parameters every request reads (replaced on a valid change)
        self.config = ServerConfig.from_params(flat)
        self.rng = np.random.default_rng(int(p["synthesis"]["random_seed"]))
        self.start_from_current = bool(p["start_from_current"])
        self._current_raw: bytes | None = None
        self._base_raw: bytes | None = None

        t0 = time.monotonic()
        self.primitives = primitives if primitives is not None else load_primitives(p["library"])
        model = load_pinocchio_model()
        self.ik = ReachIK(p["ik"]["base_position"], p["ik"]["base_quaternion"], model=model)
        #: the pelvis pose of task-space goals until a /base_state arrives
        self._configured_base = self.ik.base.copy()
        lower, upper, _ = joint_limits(model)
        robot_names = joint_names(model)
        self.resolvers = {}
        for prim in self.primitives.values():
            idx = [robot_names.index(n) for n in prim.joint_names]
            self.resolvers[prim.name] = GoalResolver(
                list(prim.joint_names), lower[idx], upper[idx], self.ik, self.config.ik_tolerance
            )
        self.get_logger().info(
            f"{len(self.primitives)} primitives ({', '.join(self.primitives)}) "
            f"loaded in {time.monotonic() - t0:.2f} s"
        )

        self.add_on_set_parameters_callback(self.parameters_callback)
        self.add_post_set_parameters_callback(self.parameters_applied_callback)

        self.trajectory_pub = self.create_publisher(
            JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS
        )
        #: the newest /clock (ns): read again at publication, see _stamp_start
        self._clock_ns = 0
        self._clock_sub = self.create_subscription(
            Clock, topics.CLOCK, self.clock_callback, QoSProfile(depth=1), raw=True
        )
        if self.start_from_current:
            # raw: the 1 kHz stream is kept as bytes, decoded only when a motion starts
            self.joint_state_sub = self.create_subscription(
                JointState, topics.JOINT_STATES, self.joint_state_callback, 1, raw=True
            )
            # the measured pelvis pose: "touch here" goals are points in the world, and a
            # seated robot's pelvis pitches by degrees over a run (6 deg after 30 s measured),
            # which moves the hand by centimetres
            self.base_state_sub = self.create_subscription(
                Odometry, topics.BASE_STATE, self.base_state_callback, 1, raw=True
            )
        self._primitive_services = [
            self.create_service(Synthesize, topics.SYNTHESIZE, self.synthesize_callback),
            self.create_service(Recognize, topics.RECOGNIZE, self.recognize_callback),
            self.create_service(
                ListPrimitives, topics.LIST_PRIMITIVES, self.list_primitives_callback
            ),
        ]
        if bool(p.get("introspection", True)):
            for srv in self._primitive_services:
                srv.configure_introspection(
                    self.get_clock(), QoSProfile(depth=100), ServiceIntrospectionState.CONTENTS
                )

    # ------------------------------------------------------------------ parameters
    def _config_with(self, params) -> ServerConfig:
        flat = {n: self.get_parameter(n).value for n in SCHEMA.resolve()}
        flat.update({p.name: p.value for p in params if p.name != "use_sim_time"})
        return ServerConfig.from_params(flat)

    def parameters_callback(self, params) -> SetParametersResult:
        """Refuse a run-time change that is non-finite, out of range or read-only."""
        for param in params:
            if param.name == "use_sim_time":
                continue
            reason = check_parameter(param.name, param.value)
            if reason is not None:
                self.get_logger().warning(f"parameter refused: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        try:
            self._config_with(params)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def parameters_applied_callback(self, params) -> None:
        """Apply an accepted change: the next request uses it."""
        self.config = self._config_with(params)
        for resolver in self.resolvers.values():
            resolver.ik_tolerance = self.config.ik_tolerance
        self.get_logger().info(
            "parameters set: " + ", ".join(f"{p.name} = {p.value!r}" for p in params)
        )

    # ------------------------------------------------------------------ synthesize
    def _synthesize(self, request: Synthesize.Request, response: Synthesize.Response) -> None:
        base = self._measured_base() if self.start_from_current else None
        self.ik.base[:] = self._configured_base if base is None else base
        cfg = self.config
        prim = self.primitives.get(request.primitive)
        if prim is None:
            raise ValueError(
                f"unknown primitive {request.primitive!r} (known: {', '.join(self.primitives)})"
            )
        duration = float(request.duration)
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f"duration must be >= 0 s (0 = the primitive's), got {duration}")
        if duration == 0.0:
            duration = prim.mean_duration
        if duration > cfg.max_duration:
            raise ValueError(f"duration {duration:.3g} s exceeds the limit {cfg.max_duration} s")
        n_frames = int(round(duration * prim.frame_rate)) + 1
        if n_frames < prim.hmm.n_states:
            raise ValueError(
                f"duration {duration:.3g} s is too short for {prim.name!r}: it needs at least "
                f"{(prim.hmm.n_states - 1) / prim.frame_rate:.3g} s "
                f"({prim.hmm.n_states} frames at {prim.frame_rate:g} frames/s)"
            )
        w_g = request_weight("w_g", request.w_g, cfg.w_g)
        w_d = request_weight("w_d", request.w_d, cfg.w_d)
        if len(request.goals) > cfg.max_goals:
            raise ValueError(f"{len(request.goals)} goals exceed the limit of {cfg.max_goals}")
        init = request.init or "mean"
        if init not in ("mean", "random"):
            raise ValueError(f"init must be 'mean' or 'random', got {init!r}")
        max_it = int(request.max_iterations) or cfg.max_iterations
        if max_it > MAX_ITERATIONS_LIMIT:
            raise ValueError(f"max_iterations {max_it} exceeds {MAX_ITERATIONS_LIMIT}")
        layout = synthesis.mean_layout(prim.hmm, n_frames)
        specs, touch = [], None
        for g in request.goals:
            point = (g.point.x, g.point.y, g.point.z) if g.link else None
            normal = unit_normal((g.normal.x, g.normal.y, g.normal.z))
            if normal is not None:
                if not g.link:
                    raise ValueError("a goal with a normal needs a link and a point")
                if g.frame not in (-1, n_frames - 1):
                    raise ValueError(
                        f"a guarded touch (normal) must be at the last frame, got frame {g.frame}"
                    )
                if touch is not None:
                    raise ValueError("at most one goal may have a normal")
                touch = (g.link, np.array(point), normal)
                # the primitive's motion ends at the pre-contact point
                point = tuple(np.array(point) + cfg.approach.distance * normal)
            specs.append(
                GoalSpec(
                    frame=g.frame,
                    joint_names=tuple(g.joint_names),
                    positions=tuple(g.positions),
                    link=g.link,
                    point=point,
                )
            )
        request_goals = self.resolvers[prim.name].resolve(specs, n_frames, layout)
        goals = list(request_goals)
        q_current = self._start_posture(prim, request_goals)

        def run(goals, init):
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
            )

        res = run(goals, init)
        if (q_current is not None or touch is not None) and np.all(np.isfinite(res.z)):
            # The motion starts at rest at its own first posture (the transfer brings the
            # robot there) and a guarded touch arrives at its pre-contact posture at rest
            # (the creep starts from zero velocity): pin every joint's first / last frames
            # to where the first pass put them (zero velocity and acceleration under the
            # jerk term) and synthesize again from that result.
            idx = tuple(range(len(prim.joint_names)))
            pins = []
            if q_current is not None:
                first = tuple(float(x) for x in res.z[0])
                pins += [
                    synthesis.PostureGoal(frame=f, joints=idx, positions=first)
                    for f in START_FRAMES
                ]
            if touch is not None:
                rest = tuple(float(x) for x in res.z[-1])
                pins += [
                    synthesis.PostureGoal(frame=f, joints=idx, positions=rest) for f in END_FRAMES
                ]
            pinned = {g.frame % n_frames for g in pins}
            goals = [g for g in goals if g.frame % n_frames not in pinned] + pins
            res = run(goals, res.z)
        if touch is not None and np.all(np.isfinite(res.z)):
            res, goals = self._keep_clear(prim, res, goals, touch, n_frames, run, cfg)
        if not np.all(np.isfinite(res.z)):
            raise ValueError("synthesis diverged (non-finite trajectory)")
        missed, worst = self.resolvers[prim.name].check_reached(
            specs, request_goals, res.z, cfg.goal_tolerance
        )
        if missed is not None:
            response.goal_error_rad = float(max(worst, res.goal_error_max))
            raise ValueError(f"{missed}; w_g = {w_g:g}, w_d = {w_d:g} rad^-2")
        z = (
            res.z
            if touch is None
            else np.vstack([res.z, self._guarded_approach(prim, res.z[-1], touch, cfg)])
        )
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
            n_transfer = len(transfer)
            z = np.vstack([transfer, z])
        response.trajectory = trajectory_message(names, z, prim.frame_rate)
        response.log_likelihood = float(res.log_likelihood)
        response.log_likelihood_per_frame = float(res.log_likelihood / n_frames)
        response.psi = float(res.psi[-1])
        response.iterations = int(res.iterations)
        response.goal_error_rad = float(res.goal_error_max)
        response.success = True
        response.message = (
            (
                f"a transfer of {n_transfer} frames from the current posture, then "
                if n_transfer
                else ""
            )
            + f"{prim.name}: {n_frames} frames ({duration:.3g} s), {len(goals)} goals, "
            f"{res.iterations} iterations, max goal error {res.goal_error_max:.2e} rad"
            + (
                ""
                if touch is None
                else f", then a guarded approach of {len(z) - n_frames} "
                f"frames ({cfg.approach.distance * 1e3:.0f} mm at "
                f"{cfg.approach.speed * 1e3:.1f} mm/s)"
            )
        )

    def _hand_path(self, prim: Primitive, z: np.ndarray, link: str) -> np.ndarray:
        """World positions (K, 3) of ``link`` along the frames z (K, d) of ``prim`` (the
        joints the primitive lacks at the seated posture)."""
        names = self.ik.joint_names
        order = [names.index(n) for n in prim.joint_names]
        posture = posture_vector(names, SEATED_POSTURE)
        out = np.empty((len(z), 3))
        for k, frame in enumerate(z):
            posture[order] = frame
            out[k] = self.ik.frame_position(posture, link)
        return out

    def _keep_clear(self, prim, res, goals, touch, n_frames, run, cfg: ServerConfig):
        """Keep a guarded touch's motion out of the stand-off until its end (Eq. 27 goals,
        linearised by IK like the touch goal itself).

        The motion ends at the pre-contact point p, ``approach.distance`` out along the
        surface normal n, and the creep goes in from there. Before that the link must stay
        behind the plane through p: a frame with (x - p) . n < -clearance_tolerance is
        pulled back: posture goals (IK of the arm and waist from
        the frame's posture) puts the link ``approach.clearance_margin`` behind the plane at
        the frames of a grid (every :data:`CLEARANCE_SPACING`) around the crossing, and the
        motion is synthesized again; at most ``approach.clearance_passes`` times.
        Without it, a 3 s touch of a robot that had sat (and leant 6 deg forward) for 30 s
        crossed the stand-off mid-motion and hit the wall at 62 N.
        """
        link, point, normal = touch
        pre = point + cfg.approach.distance * normal
        names = self.ik.joint_names
        order = [names.index(n) for n in prim.joint_names]
        joints = (*arm_joints_for(link), "waist_pitch_joint")
        idx = [k for k, n in enumerate(prim.joint_names) if n in joints]
        last_free = n_frames - len(END_FRAMES)
        clear: dict[int, synthesis.PostureGoal] = {}  # frame -> its clearance goal
        for _ in range(cfg.approach.clearance_passes):
            path = self._hand_path(prim, res.z[:last_free], link)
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
                posture = posture_vector(names, SEATED_POSTURE)
                posture[order] = res.z[f]
                push = max(cfg.approach.clearance_margin - depth[f], 0.0)
                sol = self.ik.solve(
                    path[f] + push * normal, posture, frame_name=link, joints=joints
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
        names = self.ik.joint_names
        order = [names.index(n) for n in prim.joint_names]
        posture = posture_vector(names, SEATED_POSTURE)  # joints the primitive lacks
        posture[order] = q_pre
        # the arm alone runs out of reach within centimetres of the primitive's end
        # posture: the creep may lean the waist too
        joints = (*arm_joints_for(link), "waist_pitch_joint")
        sol = self.ik.solve(point, posture, frame_name=link, joints=joints)
        if sol.error_m > cfg.ik_tolerance:
            raise ValueError(
                f"touch point {point.round(3).tolist()} out of reach of {link} "
                f"({sol.error_m * 1e3:.0f} mm)"
            )
        return creep_frames(q_pre, sol.posture[order], cfg.approach, prim.frame_rate)

    def base_state_callback(self, raw: bytes) -> None:
        """Keep the robot's latest base state (serialized) for task-space goals."""
        self._base_raw = raw

    def _measured_base(self) -> np.ndarray | None:
        """The latest pelvis pose (7,) in the world (m, quaternion x, y, z, w), or None."""
        if self._base_raw is None:
            return None
        msg = deserialize_message(self._base_raw, Odometry)
        p, o = msg.pose.pose.position, msg.pose.pose.orientation
        base = np.array([p.x, p.y, p.z, o.x, o.y, o.z, o.w])
        norm = float(np.linalg.norm(base[3:]))
        if not np.all(np.isfinite(base)) or abs(norm - 1.0) > 1e-3:
            self.get_logger().warning("ignored a base state that is not a finite unit pose")
            return None
        base[3:] /= norm
        return base

    def joint_state_callback(self, raw: bytes) -> None:
        """Keep the robot's latest joint state (serialized) for motions that start from it."""
        self._current_raw = raw

    def current_posture(self) -> dict[str, float]:
        """The robot's latest joint angles by name, rad (empty before any joint state)."""
        if self._current_raw is None:
            return {}
        msg = deserialize_message(self._current_raw, JointState)
        if len(msg.name) != len(msg.position):
            return {}
        return dict(zip(msg.name, msg.position, strict=True))

    def _start_posture(self, prim: Primitive, goals: list) -> np.ndarray | None:
        """The current posture (d,) a motion must start from (``start_from_current``), or
        None: the request sets one of the first frames itself, or no joint state has
        arrived yet.

        The demonstrations begin wherever the human's arm was; a motion the robot executes
        must begin where the robot is, at rest: a transfer
        (:mod:`motion_primitive_pkg.transfer`) goes from there to the motion's start.
        """
        if not self.start_from_current or any(g.frame in START_FRAMES for g in goals):
            return None
        current = self.current_posture()
        if not all(n in current for n in prim.joint_names):
            if current:
                self.get_logger().warning("joint states lack some joints: motion not anchored")
            return None
        return np.array([float(current[n]) for n in prim.joint_names])

    def synthesize_callback(self, request, response):
        """Synthesize service: never raises; bad requests get success = false."""
        t0 = time.perf_counter()
        try:
            self._synthesize(request, response)
        except ValueError as exc:
            response.success = False
            response.message = str(exc)
            response.trajectory = JointTrajectory()
            self.get_logger().warning(f"synthesize: {exc}")
            return response
        except Exception as exc:  # noqa: BLE001 (the node must keep serving)
            response.success = False
            response.message = f"internal error: {type(exc).__name__}: {exc}"
            response.trajectory = JointTrajectory()
            self.get_logger().error(f"synthesize: {response.message}")
            return response
        if request.execute:
            self._stamp_start(response.trajectory)
            self.trajectory_pub.publish(response.trajectory)
        self.get_logger().info(
            f"synthesize: {response.message} in {1e3 * (time.perf_counter() - t0):.1f} ms"
            + (", published" if request.execute else "")
        )
        return response

    def clock_callback(self, data: bytes) -> None:
        """The newest /clock (CDR: 4-byte header, int32 sec, uint32 nanosec), ns."""
        if len(data) >= 12:
            sec, nanosec = struct.unpack_from("<iI", data, 4)
            self._clock_ns = max(self._clock_ns, sec * 1_000_000_000 + nanosec)

    def _sim_time_now_ns(self) -> int:
        """The sim time now, ns (0: none yet). A synthesis blocks this node's executor for
        up to a second, during which /clock callbacks wait: the newest /clock sample is
        taken from the subscription here, or the stamp would be that second late."""
        sub = self._clock_sub
        with sub.handle:
            while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                self.clock_callback(taken[0])
        return self._clock_ns

    def _stamp_start(self, trajectory: JointTrajectory) -> None:
        """Stamp ``trajectory`` with its start, an absolute sim time: the newest ``/clock``
        at publication plus ``trajectory_lead``, so that the controller's rules apply to it
        (config/torque_controller.yaml ``trajectory.*``: one that ended is never replayed
        by a restarted controller, one under way is joined only close to it). Without a
        /clock yet the stamp stays zero: the controller's next tick."""
        now = self._sim_time_now_ns()
        if now == 0:
            self.get_logger().warning(
                "no /clock yet: trajectory stamped zero (start at the controller's next tick)",
                once=True,
            )
            trajectory.header.stamp.sec, trajectory.header.stamp.nanosec = 0, 0
            return
        start = now + int(round(self.config.trajectory_lead * 1e9))
        trajectory.header.stamp.sec, trajectory.header.stamp.nanosec = divmod(start, 10**9)

    # ------------------------------------------------------------------ recognize
    def _recognize(self, request: Recognize.Request, response: Recognize.Response) -> None:
        traj = request.trajectory
        if len(traj.points) < 2:
            raise ValueError("the trajectory needs at least 2 points")
        limit = self.config.max_samples
        if len(traj.points) > limit:
            raise ValueError(
                f"the trajectory has {len(traj.points)} points, more than the limit of {limit} "
                "(recognition.max_samples)"
            )
        names = list(traj.joint_names)
        if len(set(names)) != len(names):
            raise ValueError("a joint is named twice in the trajectory")
        t = np.array(
            [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points]
        )
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("time_from_start must increase strictly")
        X = np.array([list(p.positions) for p in traj.points], dtype=float)
        if X.ndim != 2 or X.shape[1] != len(names):
            raise ValueError("every point needs one position per joint name")
        if not np.all(np.isfinite(X)):
            raise ValueError("positions must be finite")
        scores = []
        skipped = []
        for prim in self.primitives.values():
            missing = [n for n in prim.joint_names if n not in names]
            if missing:
                skipped.append(prim.name)
                continue
            cols = [names.index(n) for n in prim.joint_names]
            frames = (t[-1] - t[0]) * prim.frame_rate + 1.0
            if frames > limit:
                raise ValueError(
                    f"the trajectory spans {t[-1] - t[0]:.6g} s: {frames:.0f} frames at "
                    f"{prim.name}'s {prim.frame_rate:g} frames/s, more than the limit of "
                    f"{limit} (recognition.max_samples)"
                )
            Xp = recognition.resample_times(t, X[:, cols], prim.frame_rate)
            scores += recognition.rank_primitives(Xp, prim.frame_rate, {prim.name: prim})
        if not scores:
            raise ValueError("the trajectory lacks joints of every primitive")
        scores.sort(
            key=lambda s: -s.log_likelihood_per_frame if s.log_likelihood > -np.inf else np.inf
        )
        response.primitives = [s.name for s in scores]
        response.log_likelihood_per_frame = [float(s.log_likelihood_per_frame) for s in scores]
        response.success = True
        response.message = f"best: {scores[0].name}" + (
            f" (skipped, joints missing: {', '.join(skipped)})" if skipped else ""
        )

    def recognize_callback(self, request, response):
        """Recognize service: never raises; bad requests get success = false."""
        try:
            self._recognize(request, response)
        except Exception as exc:  # noqa: BLE001 (the node must keep serving)
            response.success = False
            response.message = str(exc) if isinstance(exc, ValueError) else f"internal error: {exc}"
            response.primitives = []
            response.log_likelihood_per_frame = []
            self.get_logger().warning(f"recognize: {response.message}")
        return response

    # ------------------------------------------------------------------ list
    def list_primitives_callback(self, request, response):
        """ListPrimitives service."""
        prims = list(self.primitives.values())
        response.names = [p.name for p in prims]
        response.descriptions = [p.description for p in prims]
        response.num_states = [int(p.hmm.n_states) for p in prims]
        response.frame_rate = [float(p.frame_rate) for p in prims]
        response.mean_duration = [float(p.mean_duration) for p in prims]
        response.joint_names = list(prims[0].joint_names) if prims else []
        return response


def main(args=None) -> int:
    """Console script ``primitive_server`` (exit status 2 for a missing or malformed library).

    rclpy's EventsExecutor: the 1 kHz ``/clock`` (and 100 Hz ``/joint_states``) wake-ups
    cost a third of what the SingleThreadedExecutor's do, and this node shares 2 cores with
    the lock-step loop (FACTS.md).
    """
    from rclpy.experimental import EventsExecutor

    from motion_primitive_pkg.library import LibraryFormatError

    try:
        spin_node(PrimitiveServer, args, executor_factory=EventsExecutor)
    except (FileNotFoundError, LibraryFormatError) as err:  # the library file: say which
        print(f"{NODE_NAME}: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
