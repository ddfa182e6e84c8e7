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
  the latched last one, never replays one that has ended. With ``start_from_current`` an
  executed motion starts from the measured posture: a request waits up to
  ``current_state_timeout`` s for the first ``/joint_states``, then is refused (MoveIt's
  "wait for the current state"); one with ``execute = false`` is planned from what is known.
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

import struct
import sys
import time

import numpy as np
from builtin_interfaces.msg import Duration
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.service_introspection import ServiceIntrospectionState
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from motion_primitive_pkg import recognition, synthesis
from motion_primitive_pkg.goals import ReachIK
from motion_primitive_pkg.plan import (
    PlanError,
    Planner,
    PlanRequest,
    Primitive,
    RequestGoal,
    primitives_from_library,
)
from motion_primitive_pkg.server_config import (
    SCHEMA,
    ServerConfig,
    check_parameter,
)
from primitive_wbc import params as wbc_params
from primitive_wbc import topics
from primitive_wbc.node_utils import LATCHED_QOS, declare_schema, spin_node
from primitive_wbc.robot import (
    joint_names,
    load_pinocchio_model,
)
from primitive_wbc_interfaces.srv import ListPrimitives, Recognize, Synthesize

NODE_NAME = "primitive_server"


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
        #: the plan of every Synthesize request (pure core, motion_primitive_pkg.plan)
        self.planner = Planner(self.primitives, self.ik, self.rng)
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
            # transient local: a recorder that matches the event writer after a call (DDS's
            # discovery is asynchronous; beside two busy loops a request made right after the
            # bring-up came before the match and only its response was in the bag) still
            # receives the call's request and response, from the last 100 events kept
            events = QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            for srv in self._primitive_services:
                srv.configure_introspection(
                    self.get_clock(), events, ServiceIntrospectionState.CONTENTS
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
        self.get_logger().info(
            "parameters set: " + ", ".join(f"{p.name} = {p.value!r}" for p in params)
        )

    # ------------------------------------------------------------------ synthesize
    def _synthesize(self, request: Synthesize.Request, response: Synthesize.Response) -> None:
        """Convert the request, plan it (:mod:`motion_primitive_pkg.plan`), convert back."""
        cfg = self.config
        base = current = None
        if self.start_from_current:
            current = self._wait_for_current_posture(
                cfg.current_state_timeout if request.execute else 0.0
            )
            if not current and request.execute:
                raise ValueError(
                    f"no /joint_states within {cfg.current_state_timeout:g} s "
                    "(current_state_timeout): an executed motion starts from the measured "
                    "posture (start_from_current); is sim_bridge or the robot publishing?"
                )
            base = self._measured_base()
        plan_request = PlanRequest(
            primitive=request.primitive,
            duration=float(request.duration),
            goals=tuple(
                RequestGoal(
                    frame=int(g.frame),
                    joint_names=tuple(g.joint_names),
                    positions=tuple(g.positions),
                    link=g.link,
                    point=(g.point.x, g.point.y, g.point.z),
                    normal=(g.normal.x, g.normal.y, g.normal.z),
                )
                for g in request.goals
            ),
            w_g=float(request.w_g),
            w_d=float(request.w_d),
            init=request.init,
            max_iterations=int(request.max_iterations),
        )
        try:
            plan = self.planner.plan(
                plan_request, cfg, current, self._configured_base if base is None else base
            )
        except PlanError as exc:
            response.goal_error_rad = exc.goal_error_rad
            raise
        res = plan.result
        response.trajectory = trajectory_message(plan.joint_names, plan.z, plan.frame_rate)
        response.log_likelihood = float(res.log_likelihood)
        response.log_likelihood_per_frame = float(res.log_likelihood / plan.n_frames)
        response.psi = float(res.psi[-1])
        response.iterations = int(res.iterations)
        response.goal_error_rad = float(res.goal_error_max)
        response.success = True
        response.message = plan.summary(request.primitive, len(request.goals), cfg)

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

    def _take_newest(self, sub) -> bytes | None:
        """The newest sample waiting in the raw subscription ``sub`` (None: none): a request
        blocks this node's executor, whose callbacks wait behind it (see
        :meth:`_sim_time_now_ns`)."""
        newest = None
        with sub.handle:
            while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                newest = taken[0]
        return newest

    def _wait_for_current_posture(self, timeout: float) -> dict[str, float]:
        """The current posture (:meth:`current_posture`) once a joint state has arrived,
        waiting up to ``timeout`` s of wall time for the first (a request that comes before
        the bridge's first /joint_states has reached this node, e.g. while discovery is
        slow on a loaded machine). The base state is brought up to date too."""
        deadline = time.monotonic() + timeout
        while True:
            raw = self._take_newest(self.joint_state_sub)
            if raw is not None:
                self._current_raw = raw
            raw = self._take_newest(self.base_state_sub)
            if raw is not None:
                self._base_raw = raw
            current = self.current_posture()
            if current or time.monotonic() >= deadline:
                return current
            time.sleep(0.01)

    def current_posture(self) -> dict[str, float]:
        """The robot's latest joint angles by name, rad (empty before any joint state)."""
        if self._current_raw is None:
            return {}
        msg = deserialize_message(self._current_raw, JointState)
        if len(msg.name) != len(msg.position):
            return {}
        return dict(zip(msg.name, msg.position, strict=True))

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
