"""Node ``torque_controller``: the whole-body torque controller, one step per robot state.

Lock-step with ``sim_bridge``: every ``/robot_state`` (RobotState: joints, base, contact
wrenches of one step) with a new stamp runs one control step
(:meth:`WholeBodyController.update`; contacts matched by link name), then publishes
``/joint_commands`` (effort by name) whose header stamp is the state's: the command names
the state it answers, and the bridge steps once per state with the first valid answer
(:mod:`sim_bridge_pkg.sim_bridge_node`). A state the bridge re-publishes while it waits
(same stamp) is answered with the same command again if ours is more than 50 ms overdue (a
command lost at discovery); the bridge ignores the copy if it has stepped already. A stamp
older than the last one means the simulation was reset: the controller forgets its
reference and holds the measured posture (it never replays a motion of the old run).
``/reference_trajectory`` (JointTrajectory, transient local) is tracked from its header
stamp, an absolute sim time (zero: from the next tick); before one arrives the controller
holds the posture of its first state. A trajectory is checked before it is stored: more than
``trajectory.max_points`` points are refused from the count in the serialized message alone
(before it is deserialized), then unknown or repeated joints, positions beyond the joint
limits, non-finite numbers and knot times that do not increase; the log line names the field
and the previous reference is kept. The first tick after it arrives decides with the state's
time: one that has ended is never replayed (the topic is latched: a restarted controller
receives the last one), one under way is joined only if the measured posture is within
``trajectory.max_join_error`` of it (:meth:`WholeBodyController.set_trajectory`).
``/torque_controller/diagnostics`` (ControllerDiagnostics) goes out every
``diagnostics_period`` s of sim time. Time is the stamp of the state being answered: the node
needs no ``/clock`` (the bring-up runs it without ``use_sim_time``, see
:mod:`primitive_wbc.topics`).

The 1 kHz path takes the state as CDR bytes (a ``raw=True`` subscription read by
:mod:`primitive_wbc.cdr`: no Python message per sample) and publishes a command serialized
once and patched in place, on rclpy's EventsExecutor: each typed message or executor wake-up
would cost the graph's real-time factor tens of microseconds per step.

Parameters: :data:`wbc_controller_pkg.config.SCHEMA` (``config/torque_controller.yaml``);
at run time ``mode``, ``diagnostics_period``, the Eq. 34 ``gains.*`` and each contact's
desired ``force`` / ``torque`` (``contacts.<link>.force``, N, world axes) apply; the rest is
read-only (``ros2 param set`` refuses it).
"""

from __future__ import annotations

import struct
import time

import numpy as np
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from primitive_wbc import cdr, topics
from primitive_wbc.cdr import CdrReader, RawMessage, read_stamp
from primitive_wbc.node_utils import LATCHED_QOS, STREAM_QOS, declare_schema, spin_node
from primitive_wbc_interfaces.msg import ContactDiagnostics, ControllerDiagnostics, RobotState
from wbc_controller_pkg.config import SCHEMA, ControllerConfig
from wbc_controller_pkg.controller import WholeBodyController, contact_rows
from wbc_controller_pkg.reference import QuinticTrajectory

#: Seconds (wall) after which a re-published state is answered again.
RESEND_AFTER_S = 0.05
#: Seconds (wall) a stopping node waits for its reliable subscribers to acknowledge.
ACK_WAIT_S = 0.5
#: s of sim time: a state stamped further than this past the last one answered is answered
#: only when it comes again or the next state continues from it (the bridge's
#: re-publication while it waits, its states after a hold). One seen once is a peer's: a
#: state stamped 117 901 063 s, answered, made the real next state go "back in time", and
#: the reset that follows took the controller 275 ms of sim time to recover from under load.
FORWARD_JUMP_S = 1.0


def _stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


_U32 = struct.Struct("<I")


def trajectory_counts(data: bytes) -> tuple[int, int]:
    """(joint names, points) of a serialized JointTrajectory, read from its CDR counts alone.

    Raises
    ------
    ValueError
        Not little-endian plain CDR, or shorter than its own counts say.
    """
    if bytes(data[:2]) != b"\x00\x01":
        raise ValueError(f"not little-endian plain CDR (encapsulation {bytes(data[:2]).hex()})")
    body = memoryview(data)[4:]  # CDR alignment counts from after the encapsulation
    n = len(body)

    def u32(pos: int) -> tuple[int, int]:
        pos = (pos + 3) & ~3
        if pos + 4 > n:
            raise ValueError("truncated message")
        return _U32.unpack_from(body, pos)[0], pos + 4

    length, pos = u32(8)  # after header.stamp: header.frame_id
    names, pos = u32(pos + length)
    for _ in range(names):
        length, pos = u32(pos)
        pos += length
    points, _ = u32(pos)
    return names, points


def _first_bad(ok: np.ndarray) -> tuple[int, ...]:
    return tuple(int(x[0]) for x in np.nonzero(~ok))


def trajectory_from_msg(msg: JointTrajectory, max_points: int | None = None) -> QuinticTrajectory:
    """JointTrajectory -> QuinticTrajectory (velocities/accelerations used when every point
    has them, else estimated; see :mod:`wbc_controller_pkg.reference`).

    Raises
    ------
    ValueError
        Naming the field: no points or more than ``max_points`` (checked before any
        conversion), a point without one position per joint name, a number that is not
        finite, knot times that do not increase.
    """
    pts = msg.points
    if not pts:
        raise ValueError("points: empty trajectory")
    if max_points is not None and len(pts) > max_points:
        raise ValueError(f"points: {len(pts)} points, more than trajectory.max_points")
    names = list(msg.joint_names)
    n = len(names)
    for k, p in enumerate(pts):
        if len(p.positions) != n:
            raise ValueError(
                f"points[{k}].positions: {len(p.positions)} values for {n} joint_names"
            )
    t = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in pts])
    bad = np.nonzero(np.diff(t) <= 0.0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise ValueError(
            f"points[{k}].time_from_start: {t[k]:.9g} s, not after points[{k - 1}]'s "
            f"{t[k - 1]:.9g} s (knot times must increase strictly)"
        )
    fields = {"positions": np.array([p.positions for p in pts], dtype=float)}
    if all(len(p.velocities) == n for p in pts):
        fields["velocities"] = np.array([p.velocities for p in pts], dtype=float)
        if all(len(p.accelerations) == n for p in pts):
            fields["accelerations"] = np.array([p.accelerations for p in pts], dtype=float)
    for field, x in fields.items():
        ok = np.isfinite(x)
        if not ok.all():
            k, j = _first_bad(ok)
            raise ValueError(f"points[{k}].{field}[{j}] ({names[j]}): {x[k, j]} is not finite")
    return QuinticTrajectory(
        t,
        fields["positions"],
        fields.get("velocities"),
        fields.get("accelerations"),
        names=names,
    )


class DiagnosticsWriter:
    """``ControllerDiagnostics`` serialized from a template (:class:`primitive_wbc.cdr.
    RawMessage`), one per mode string: per report the numbers are written into the bytes.

    Building the message field by field and serializing it (twice with an in-process
    recorder) cost ~1 ms per report, 13 us per 1 ms step at the default 20 Hz, on the loop's
    thread; written into the template, ~0.1 ms.
    """

    def __init__(self, contact_names: list[str]) -> None:
        self.contact_names = list(contact_names)
        self._templates: dict[str, tuple[cdr.RawMessage, list[int]]] = {}

    def _template(self, mode: str) -> tuple[cdr.RawMessage, list[int]]:
        found = self._templates.get(mode)
        if found is not None:
            return found
        d = ControllerDiagnostics()
        d.header.frame_id = "world"
        d.mode = mode
        for name in self.contact_names:
            d.contacts.append(ContactDiagnostics(name=name))
        blocks = {
            "counts": (_setter(d, "ticks"), _getter(d, "ticks", "fallbacks"), 2, "<u8"),
            "qp_status": (_setter(d, "qp_status"), _getter(d, "qp_status"), 1, "<i4"),
            "floats": (_setter(d, "tick_us"), _getter(d, *_DIAG_FLOATS), len(_DIAG_FLOATS)),
            "delay": (
                _setter(d, "command_delay_steps"),
                _getter(d, "command_delay_steps", "command_delay_steps_max"),
                2,
                "<i4",
            ),
            "loop": (_setter(d, "ignored_commands"), _getter(d, *_DIAG_LOOP), 4, "<u8"),
            "streak": (
                _setter(d, "fallback_streak_max"),
                _getter(d, "fallback_streak_max"),
                1,
                "<u4",
            ),
            "reanchors": (_setter(d, "reanchors"), _getter(d, "reanchors"), 1, "<u8"),
        }
        for i in range(len(d.contacts)):
            blocks[f"contact{i}"] = (
                lambda m, x, i=i: setattr(m.contacts[i].desired.force, "x", x),
                lambda m, i=i: [
                    getattr(getattr(getattr(m.contacts[i], w), part), axis)
                    for w in ("desired", "measured", "commanded")
                    for part in ("force", "torque")
                    for axis in "xyz"
                ],
                18,
            )
        raw = cdr.RawMessage(d, "header.stamp", blocks)
        # each contact's bool `active` is the byte right after its name (CDR: a string is a
        # uint32 length with the NUL, the bytes, the NUL; a bool is one unaligned byte)
        active = []
        for name in self.contact_names:
            pattern = struct.pack("<I", len(name) + 1) + name.encode() + b"\x00"
            at = bytes(raw.buffer).find(pattern)
            if at < 0 or bytes(raw.buffer).find(pattern, at + 1) >= 0:
                raise RuntimeError(f"diagnostics template: contact name {name!r} not unique")
            active.append(at + len(pattern))
        self._templates[mode] = raw, active
        return raw, active

    def serialize(self, stamp: tuple[int, int], mode: str, values: dict, contacts) -> bytes:
        """The serialized message; ``values``: the scalar fields by name, ``contacts``: the
        controller's :meth:`~WholeBodyController.contact_report` (in ``contact_names``'
        order)."""
        raw, active = self._template(mode)
        raw.set_stamp(*stamp)
        v = raw.views
        v["counts"][:] = (values["ticks"], values["fallbacks"])
        v["qp_status"][0] = values["qp_status"]
        v["floats"][:] = [values[k] for k in _DIAG_FLOATS]
        v["delay"][:] = (values["command_delay_steps"], values["command_delay_steps_max"])
        v["loop"][:] = [values[k] for k in _DIAG_LOOP]
        v["streak"][0] = values["fallback_streak_max"]
        v["reanchors"][0] = values["reanchors"]
        for i, c in enumerate(contacts):
            block = v[f"contact{i}"]
            block[0:6] = c["desired"]
            block[6:12] = c["measured"]
            commanded = block[12:18]
            commanded[:] = c["commanded"]
            commanded[np.isnan(commanded)] = 0.0  # pd mode: no QP wrench
            raw.buffer[active[i]] = 1 if c["active"] else 0
        return raw.data()


#: ControllerDiagnostics' consecutive float64 fields, in message order
_DIAG_FLOATS = (
    "tick_us",
    "tick_us_median",
    "tick_us_p99",
    "solve_us",
    "tracking_error_rms_rad",
    "tracking_error_max_rad",
    "trajectory_time_s",
)
#: its consecutive uint64 loop counts
_DIAG_LOOP = ("ignored_commands", "rejected_commands", "states_not_answered", "recoveries")


def _setter(msg, field: str):
    return lambda m, x: setattr(m, field, type(getattr(msg, field))(x))


def _getter(msg, *fields: str):
    return lambda m: [getattr(m, f) for f in fields]


class TorqueControllerNode(Node):
    """ROS 2 wrapper of :class:`WholeBodyController` (see the module docstring)."""

    NODE_NAME = "torque_controller"

    def __init__(self, subscribe_state: bool = True, **kwargs) -> None:
        """``subscribe_state`` False: no ``/robot_state`` subscription, the states come by
        :meth:`control_step` from the same process (:mod:`primitive_wbc.composed`)."""
        super().__init__(self.NODE_NAME, **kwargs)
        #: start-up values (schema defaults and overrides, checked: ParameterError names a
        #: bad one); the run-time ones are applied by parameters_callback
        params = declare_schema(self, SCHEMA)
        self.cfg = ControllerConfig.from_flat(params)
        self.ctrl = WholeBodyController(self.cfg)
        self.diagnostics_period = params["diagnostics_period"]
        self.joint_names = list(self.ctrl.joint_names)
        nq, nv = self.ctrl.dyn.nq, self.ctrl.dyn.nv
        self.q = np.zeros(nq)
        self.q[6] = 1.0
        self.v = np.zeros(nv)
        self._perm: np.ndarray | None = None
        self._state_reader = CdrReader(cdr.ROBOT_STATE)
        self._layout: dict | None = None  # the reader's names self._perm and _rows are for
        #: measured wrenches, a row per configured contact (link frame), filled from the
        #: message's rows ``_rows_msg`` into ours ``_rows_ours``
        self._wrench = np.zeros((len(self.cfg.contacts), 6))
        self._rows_msg = self._rows_ours = np.zeros(0, dtype=int)
        self._last_key = None
        self._far_ahead: tuple[int, int] | None = None  # a state past FORWARD_JUMP_S, held
        #: states held once for a stamp past FORWARD_JUMP_S (counted as not answered)
        self.far_ahead_states = 0
        self._last_sent_wall = 0.0
        #: the bridge's loop status of the last state (LoopStatus), the largest delay seen
        self.command_delay_steps = -1
        self.command_delay_steps_max = -1
        self.ignored_commands = 0
        self.rejected_commands = 0
        self.states_not_answered = 0
        self._next_diag = 0.0
        self.n_ticks = 0
        #: called with every serialized command published (the composed loop's bridge)
        self.on_publish = None
        #: called as ``record(topic, data, t_ns)`` with every serialized command and
        #: diagnostics message and its stamp (sim time): an in-process recorder
        self.record = None

        reliable, latched = STREAM_QOS, LATCHED_QOS
        self.pub_cmd = self.create_publisher(JointState, topics.JOINT_COMMAND, reliable)
        self.pub_diag = self.create_publisher(
            ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS, 10
        )
        self._diagnostics = DiagnosticsWriter([c.link for c in self.cfg.contacts])
        # raw: a trajectory's size is checked from its counts before it is deserialized
        self.create_subscription(
            JointTrajectory,
            topics.REFERENCE_TRAJECTORY,
            self.trajectory_callback,
            latched,
            raw=True,
        )
        self._decisions_logged = 0  # the controller's trajectory decisions logged
        if subscribe_state:
            self.create_subscription(
                RobotState, topics.ROBOT_STATE, self.robot_state_callback, reliable, raw=True
            )
        self.add_post_set_parameters_callback(self.parameters_callback)
        cmd = JointState()
        cmd.name = list(self.joint_names)
        cmd.effort = [0.0] * len(self.joint_names)

        def first_effort(msg, value):
            msg.effort[0] = value

        #: /joint_commands, serialized once: stamp and effort (N m) patched per tick
        self.cmd = RawMessage(
            cmd,
            "header.stamp",
            {"effort": (first_effort, lambda m: m.effort, len(self.joint_names))},
        )
        self.get_logger().info(
            f"torque_controller: mode {self.ctrl.mode}, {len(self.cfg.contacts)} contacts "
            f"({', '.join(c.link for c in self.cfg.contacts)}), hand {self.cfg.hand}"
        )

    # ---- inputs -------------------------------------------------------------------------
    def trajectory_callback(self, data: bytes) -> None:
        """A JointTrajectory (CDR): checked, then handed to the controller, or refused with
        one log line naming the field (the current reference is kept)."""
        try:
            traj, start = self._trajectory(data)
            self.ctrl.set_trajectory(traj, start)
        except ValueError as e:
            self.get_logger().error(f"rejected /reference_trajectory: {e}")
            return
        self.get_logger().info(
            f"reference trajectory: {len(traj.times)} points, {traj.duration:.2f} s, "
            f"{len(traj.names)} joints"
        )

    def _trajectory(self, data: bytes) -> tuple[QuinticTrajectory, float | None]:
        """The trajectory of a serialized JointTrajectory and its start (s; None: zero)."""
        max_points = self.cfg.trajectory_max_points
        if bytes(data[:2]) == b"\x00\x01":  # else: counted after deserialization
            names, points = trajectory_counts(data)
            if points > max_points:
                raise ValueError(
                    f"points: {points} points, more than trajectory.max_points ({max_points})"
                )
            if names > len(self.joint_names):
                raise ValueError(
                    f"joint_names: {names} names, the robot has {len(self.joint_names)} joints"
                )
        try:
            msg = deserialize_message(data, JointTrajectory)
        except Exception as e:  # rclpy raises its own types on bad bytes
            raise ValueError(f"not a JointTrajectory ({e})") from e
        traj = trajectory_from_msg(msg, max_points)
        start = _stamp_s(msg.header.stamp)
        return traj, (start if start > 0.0 else None)

    def robot_state_callback(self, data: bytes) -> None:
        """RobotState (CDR): one control step per new stamp; a malformed one is logged and
        dropped (no command: the bridge steps on commands only)."""
        try:
            key = read_stamp(data)
            if key == self._last_key:
                self.state_repeated()
                return
            views = self._state_reader.read(data)
        except ValueError as e:
            self.get_logger().error(f"/robot_state: {e}", throttle_duration_sec=1.0)
            return
        strings = self._state_reader.strings  # a new dict whenever the reader re-parsed
        if strings is not self._layout:
            self._layout = None
            n = len(strings["joint_state.name"])
            error = (
                "joint_state needs a position and a velocity per name"
                if len(views["joint_state.position"]) != n
                or len(views["joint_state.velocity"]) != n
                else self._set_layout(strings["joint_state.name"], strings["contacts.names"])
            )
            if error:
                self.get_logger().error(f"/robot_state: {error}", throttle_duration_sec=1.0)
                return
            self._layout = strings
        if self._far_ahead_once(key):  # a well-formed state, stamped far past the last
            return
        self.control_step(
            key,
            views["base.pose"],
            views["base.twist"],
            views["joint_state.position"],
            views["joint_state.velocity"],
            views["contacts.wrenches"],
            views["loop.delay_steps"][0],
            views["loop.ignored_commands"][0],
            views["loop.rejected_commands"][0],
        )

    def _far_ahead_once(self, key: tuple[int, int]) -> bool:
        """True (the state is held, not answered) for a state stamped more than
        :data:`FORWARD_JUMP_S` past the last one answered, unless it is the one held before
        (re-published) or continues from it by at most as much (a loop that went on)."""
        last = self._last_key
        if last is None or key <= last:
            return False
        jump_ns = int(FORWARD_JUMP_S * 1e9)
        ns = key[0] * 1_000_000_000 + key[1]
        if ns - (last[0] * 1_000_000_000 + last[1]) <= jump_ns:
            self._far_ahead = None
            return False
        far = self._far_ahead
        if far is not None and 0 <= ns - (far[0] * 1_000_000_000 + far[1]) <= jump_ns:
            self._far_ahead = None
            return False
        self._far_ahead = key
        self.far_ahead_states += 1
        self.states_not_answered += 1
        self.get_logger().warning(
            f"/robot_state stamped {key[0]}.{key[1]:09d} s, more than {FORWARD_JUMP_S} s past "
            f"the last answered ({last[0]}.{last[1]:09d} s): held until it comes again or "
            "the next state continues from it (a peer's state is seen once)",
            throttle_duration_sec=1.0,
        )
        return True

    def attach_state_source(self, joints: list[str], links: list[str]) -> None:
        """Take states by :meth:`control_step` from an in-process source (the composed loop,
        :mod:`primitive_wbc.composed`) whose joints and contact links are named so.

        Raises
        ------
        ValueError
            The names do not fit the controller (see :meth:`_set_layout`).
        """
        error = self._set_layout(list(joints), list(links))
        if error:
            raise ValueError(f"in-process state source: {error}")

    def control_step(
        self,
        key: tuple[int, int],
        pose: np.ndarray,
        twist: np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray,
        wrenches: np.ndarray,
        delay: int,
        ignored: int,
        rejected: int,
    ) -> np.ndarray:
        """One control step on a new state, its command published on /joint_commands.

        Parameters
        ----------
        key : (sec, nanosec)
            The state's stamp (sim time), copied into the command's header.
        pose : ndarray, shape (7,)
            Pelvis position (m) and quaternion x, y, z, w in the world.
        twist : ndarray, shape (6,)
            Pelvis linear (m/s) and angular (rad/s) velocity, pelvis frame.
        positions, velocities : ndarray, shape (29,)
            Joint angles (rad) and rates (rad/s) in the source's joint order.
        wrenches : ndarray, shape (n_links * 6,) or (n_links, 6)
            Each source contact link's wrench (N, N m), link frame, about its origin.
        delay, ignored, rejected : int
            The source's loop status (``RobotState.loop``).

        Returns
        -------
        ndarray, shape (29,)
            The commanded torques, N m, in this controller's joint order (a view of the
            serialized command: valid until the next step).
        """
        if self._last_key is not None and key < self._last_key:
            self.get_logger().warning(
                f"/robot_state went back in time ({self._last_key[0]}.{self._last_key[1]:09d} "
                f"-> {key[0]}.{key[1]:09d} s): simulation reset, holding the measured posture"
            )
            self.ctrl.reset()
            self._next_diag = 0.0
        self.q[:7] = pose
        self.v[:6] = twist
        self.q[7:][self._perm] = positions
        self.v[6:][self._perm] = velocities
        self._wrench[self._rows_ours] = wrenches.reshape(-1, 6)[self._rows_msg]
        delay = int(delay)
        self.command_delay_steps = delay
        if delay > self.command_delay_steps_max:
            self.command_delay_steps_max = delay
        self.ignored_commands = int(ignored)
        self.rejected_commands = int(rejected)
        t = key[0] + 1e-9 * key[1]
        tau = self.ctrl.update(t, self.q, self.v, self._wrench, wrench_frame="local")
        if self.ctrl.trajectory_decisions != self._decisions_logged:
            self._log_trajectory_decision()
        effort = self.cmd.views["effort"]
        self.cmd.set_stamp(*key)
        effort[:] = tau
        self._last_key = key
        self._publish()
        self.n_ticks += 1
        if t >= self._next_diag:
            self._next_diag = t + self.diagnostics_period
            self.publish_diagnostics(key)
        return effort

    def _log_trajectory_decision(self) -> None:
        self._decisions_logged = self.ctrl.trajectory_decisions
        status = self.ctrl.trajectory_status
        if status.startswith("refused"):
            self.get_logger().warning(f"/reference_trajectory: {status}")
        else:
            self.get_logger().info(f"/reference_trajectory: {status}")

    def _set_layout(self, joints: list[str], links: list[str]) -> str | None:
        """Map a state's joint and contact names to ours; an error message if they don't fit.

        Every joint must be named once, with a position and a velocity; contacts are matched
        by link name (links we do not control are ignored; a configured contact missing
        from the message keeps a zero wrench, with a warning).
        """
        try:
            perm = self.ctrl.dyn.joint_index(joints)
        except ValueError as e:
            return str(e)
        if len(set(perm.tolist())) != len(self.joint_names) or len(perm) != len(joints):
            return "joint_state must name every joint once"
        self._perm = perm
        ours = [c.link for c in self.cfg.contacts]
        self._rows_ours, self._rows_msg = contact_rows(ours, links)
        self._wrench[:] = 0.0
        missing = [k for k in ours if k not in links]
        if missing:
            self.get_logger().warning(f"/robot_state has no contact wrench for {missing}")
        return None

    def _publish(self) -> None:
        data = self.cmd.data()
        self.pub_cmd.publish(data)
        self._last_sent_wall = time.monotonic()
        if self.on_publish is not None:
            self.on_publish(data)
        if self.record is not None and self._last_key is not None:
            sec, nanosec = self._last_key
            self.record(topics.JOINT_COMMAND, data, sec * 1_000_000_000 + nanosec)

    def state_repeated(self) -> None:
        """The state answered last came again (a re-publication while the world waits):
        counted; our command sent again if it is more than ``RESEND_AFTER_S`` overdue."""
        self.states_not_answered += 1
        if time.monotonic() - self._last_sent_wall > RESEND_AFTER_S:
            self._publish()

    def close(self) -> None:
        """At shutdown: let every reliable subscriber (the recorder) acknowledge the last
        commands before the publisher goes, at most ``ACK_WAIT_S`` each; a command the
        bridge applied but the bag lacks would leave its step unaccounted for."""
        from rclpy.duration import Duration

        for pub in (self.pub_cmd, self.pub_diag):
            pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S))

    # ---- diagnostics --------------------------------------------------------------------
    def publish_diagnostics(self, stamp) -> None:
        st = self.ctrl.stats
        median, p99 = st.tick_percentiles()
        values = {
            "ticks": int(st.ticks),
            "fallbacks": int(st.fallbacks),
            "qp_status": int(st.qp_status),
            "tick_us": float(st.tick_us),
            "tick_us_median": median,
            "tick_us_p99": p99,
            "solve_us": float(st.solve_us),
            "tracking_error_rms_rad": float(st.tracking_error_rms_rad),
            "tracking_error_max_rad": float(st.tracking_error_max_rad),
            "trajectory_time_s": float(st.trajectory_time_s),
            "command_delay_steps": self.command_delay_steps,
            "command_delay_steps_max": self.command_delay_steps_max,
            "ignored_commands": self.ignored_commands,
            "rejected_commands": self.rejected_commands,
            "states_not_answered": self.states_not_answered,
            "recoveries": int(st.recoveries),
            "fallback_streak_max": int(st.fallback_streak_max),
            "reanchors": int(st.reanchors),
        }
        data = self._diagnostics.serialize(
            stamp, self.ctrl.mode, values, self.ctrl.contact_report()
        )
        self.pub_diag.publish(data)
        if self.record is not None:
            self.record(topics.CONTROLLER_DIAGNOSTICS, data, stamp[0] * 1_000_000_000 + stamp[1])

    def recorded_publishers(self) -> list[tuple[str, object]]:
        """(topic named to :attr:`record`, its publisher) of each recorded publication."""
        return [
            (topics.JOINT_COMMAND, self.pub_cmd),
            (topics.CONTROLLER_DIAGNOSTICS, self.pub_diag),
        ]

    @staticmethod
    def _fill_wrench(msg, w: np.ndarray) -> None:
        msg.force.x, msg.force.y, msg.force.z = (float(x) for x in w[:3])
        msg.torque.x, msg.torque.y, msg.torque.z = (float(x) for x in w[3:])

    # ---- parameters ---------------------------------------------------------------------
    def parameters_callback(self, params) -> None:
        """Apply accepted run-time changes (:data:`wbc_controller_pkg.config.SCHEMA` refused
        the read-only and invalid ones): ``mode``, ``diagnostics_period``, ``gains.*`` (Eq. 34)
        and ``contacts.<link>.force`` / ``.torque``."""
        links = {c.link for c in self.cfg.contacts}
        for p in params:
            name, value = p.name, p.value
            parts = name.split(".")
            if name == "mode":
                self.ctrl.set_mode(value)
            elif name == "diagnostics_period":
                self.diagnostics_period = float(value)
                self._next_diag = 0.0  # the next tick publishes, then every new period
            elif parts[0] == "gains":
                self.ctrl.set_gains(**{parts[1]: float(value)})
            elif len(parts) == 3 and parts[0] == "contacts" and parts[1] in links:
                self._set(parts[1], parts[2], np.asarray(value, dtype=float))
                continue
            else:
                continue
            self.get_logger().info(f"parameter {name} = {value!r} applied")

    def _set(self, link: str, kind: str, x: np.ndarray) -> None:
        w = self.ctrl.desired_wrench(link)
        if kind == "force":
            w[:3] = x
        else:
            w[3:] = x
        self.ctrl.set_desired_wrench(link, w[:3], w[3:])
        self.get_logger().info(f"desired wrench of {link}: {np.round(w, 3).tolist()}")


def main(args=None) -> None:
    """Console script ``torque_controller``."""
    from rclpy.experimental import EventsExecutor

    spin_node(TorqueControllerNode, args, executor_factory=EventsExecutor)


if __name__ == "__main__":
    main()
