"""ROS 2 node ``sim_bridge``: the PyBullet world of :mod:`sim_bridge_pkg.simulator` on topics.

Publishes (names and conventions from :mod:`primitive_wbc.topics`), in this order per step:
``/clock``, ``/base_state`` (nav_msgs/Odometry: pelvis frame pose in ``world``, twist in the
pelvis frame), ``/contact_wrenches`` (primitive_wbc_interfaces/ContactWrenches: every
contact link's wrench in its link frame, and the wall's share of each), then
``/joint_states`` LAST (position rad, velocity rad/s, effort = the torque applied in the
step, N m), so a controller that ticks on
``/joint_states`` has everything of that step. ``/robot_description`` (std_msgs/String)
is transient local.

Subscribes ``/joint_commands`` (sensor_msgs/JointState, ``effort`` in N m by ``name``; all
29 joints, any order). Services ``/sim_bridge/reset`` (std_srvs/Trigger: back to the seated
posture, sim time 0) and ``/sim_bridge/pause`` (std_srvs/SetBool, true = pause).

Lock-step protocol: a command names the state it answers
-------------------------------------------------------
A ``/joint_commands`` message answers the state whose stamp its ``header.stamp`` carries
(the controller copies the stamp of the ``/robot_state`` it computed the torque from). The
bridge keeps the pairing, not a message count:

- ``lockstep``: the world steps exactly once per state, with the first valid command that
  answers the current state; until one arrives it waits (no command, no step: there is no
  timeout in sim time). Once a controller has answered (since the start or the last
  reset), ``lockstep_timeout`` s of wall time without a valid answer mean it is gone: the
  world then steps in real time with the safe hold below, so a sim without its controller
  stays safe and visible, until a valid command for a state up to the current one comes: a
  controller is back (a restarted one answers the states it receives, and may lag the
  free-running hold by many), the hold ends and the world waits for the answer to its
  current state, as lock-step does. The timeout is
  seconds: a live controller that is merely slow (a loaded machine) answers in
  milliseconds, and a run with a live controller stays a function of its inputs. A
  command for any other state (late, a duplicate of one already applied, from a stray
  publisher: a zero or foreign stamp) or an invalid one is counted, ignored and never steps
  the world. While no command comes, the current state is
  re-published every ``idle_publish_period`` s of wall time (a controller that starts late,
  or lost a command, answers it). Pause holds a valid answer until resume; reset starts
  again at state 0, and commands for the states before it are then stale.
- ``realtime``: free-running, one step per ``dt`` of wall time (1 kHz). Each step applies
  the newest valid command whose age (the steps since the state it answers) is at most
  ``command_timeout``; an older one is not applied: the safe torque instead.

Every ``/robot_state`` carries in ``loop`` (primitive_wbc_interfaces/LoopStatus) the stamp
of the command applied in the step that led to it, the delay in steps between the state
that command answered and the step it was applied in (0 in lock-step; -1: no command, the
safe torque), and the counts of ignored and rejected commands. From a bag, the delay of
every step can be reconstructed from these stamps and checked against ``/joint_commands``.

Safety: a command with unknown or duplicate joint names, a wrong length or a non-finite
value is rejected with a logged error (throttled) and never applied. In real-time mode,
while no command young enough is in force (also before the first), and in lock-step after
``lockstep_timeout``, the torque is the safe hold (:class:`sim_bridge_pkg.simulator.SafeHold`,
what ros2_control's hold-position does): joint PD to the posture measured when the commands
stopped, plus gravity compensation of the joints that carry no support, clipped to the URDF
effort limits, gains capped by joint inertia (stable at ``dt``); logged once until commands
resume.

Parameters: :data:`sim_bridge_pkg.bridge_config.SCHEMA` (``config/sim_bridge.yaml``); the
timeouts and publication rates apply at run time, the scene is read-only.
"""

from __future__ import annotations

import array
import struct
import time

import numpy as np
import rclpy
from geometry_msgs.msg import Wrench
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from primitive_wbc import cdr, robot, topics
from primitive_wbc.cdr import CdrReader, RawMessage, read_stamp
from primitive_wbc.node_utils import LATCHED_QOS, STREAM_QOS, declare_schema, spin_node
from primitive_wbc_interfaces.msg import ContactWrenches, RobotState
from sim_bridge_pkg.bridge_config import NODE_NAME, SCHEMA
from sim_bridge_pkg.simulator import SafeHold, SceneConfig, SimWorld


def _f64(n: int) -> array.array:
    """A zeroed ``array.array('d')`` of length n."""
    return array.array("d", bytes(8 * n))


class SimBridge(Node):
    """The sim bridge node (see module docstring)."""

    NODE_NAME = NODE_NAME

    def __init__(self, subscribe_commands: bool = True, **kwargs):
        """``subscribe_commands`` False: no ``/joint_commands`` subscription; the commands
        come by :meth:`command_direct` from a controller in the same process
        (:mod:`primitive_wbc.composed`)."""
        super().__init__(NODE_NAME, **kwargs)
        #: start-up values: the schema's defaults and the overrides, checked (ParameterError
        #: names a bad one); the run-time ones are applied by parameters_callback
        p = declare_schema(self, SCHEMA)
        self.step_mode = p["step_mode"]
        self.command_timeout = p["command_timeout"]
        self.lockstep_timeout = p["lockstep_timeout"]
        self.idle_publish_period = p["idle_publish_period"]
        self.standard_every = p["standard_topics_every"]
        self.clock_every = p["clock_every"]
        self._last_published_step = -1
        self.frame_id = p["frame_id"]
        start_paused = p["start_paused"]
        self.scene = SceneConfig.from_flat(p)

        self.world = SimWorld(self.scene)
        w = self.world
        self.nj = len(w.joint_names)
        #: realtime: the oldest command still applied, steps since the state it answers
        self._max_age_steps = max(int(round(self.command_timeout / w.dt)), 1)
        self._dt_ns = int(round(w.dt * 1e9))
        self._joint_index = {n: k for k, n in enumerate(w.joint_names)}
        self._q = np.zeros(w.nq)
        self._v = np.zeros(w.nv)
        self._cmd = np.zeros(self.nj)  # the valid command in force, N m
        q0 = w.initial_q()
        q_reach = q0.copy()
        for name, value in robot.REACH_POSTURE.items():
            q_reach[7 + self._joint_index[name]] = value
        supports = [link for link in self.scene.contact_links if link != robot.HAND_CONTACT_LINK]
        #: the safe torque when commands stop: PD to the posture of that moment (+ gravity)
        self.hold = SafeHold(
            w.pin_model,
            [q0, q_reach],
            w.dt,
            w.effort_limit,
            p["hold.kp_max"],
            p["hold.kp_cap"],
            p["hold.kd_cap"],
            supports if p["hold.gravity_compensation"] else None,
        )
        self._cached_names: list[str] | None = None
        self._cached_perm: np.ndarray | None = None
        self.paused = start_paused
        #: publish_state calls, and those that published a new state (a step or a reset):
        #: an in-process controller (:mod:`primitive_wbc.composed`) answers each new state
        self.publish_serial = 0
        self.state_serial = 0
        #: serialized commands of an in-process controller, also published on
        #: /joint_commands: their copies from DDS are not foreign commands (bytes -> count)
        self._own_commands: dict[bytes, int] = {}
        self._direct_perm: np.ndarray | None = None
        self.n_commands = 0
        #: commands that stepped nothing (other state, duplicate, invalid) and the invalid ones
        self.n_ignored = 0
        self.n_rejected = 0
        self.n_timeouts = 0
        #: the safe hold is in force (no valid command young enough / lock-step timed out)
        self._timed_out = False
        #: lockstep: a controller has answered since the start (or the last reset): only then
        #: does ``lockstep_timeout`` apply (before it, the world waits for the first answer)
        self._armed = False
        #: wall time (monotonic) the current state was first published
        self._state_wall = time.monotonic()
        #: the state a valid command in ``_cmd`` answers (its step index), -1: none yet
        self._cmd_step = -1
        #: lockstep: a valid answer to the current state is in ``_cmd`` (stepped unless paused)
        self._answered = False
        #: the largest delay (steps) of an applied command since start (0 in lock-step)
        self.max_delay_steps = 0
        self._last_publish_wall = 0.0
        self._rejection_log: dict[str, tuple[float, int]] = {}
        self._stats_every = 5000  # steps between timing reports
        self._stats_wall = time.perf_counter()
        self._stats_busy = 0.0
        self._stats_physics = 0.0
        self._stats_steps = 0

        #: called as ``record(topic, data, t_ns)`` with every serialized message of the
        #: 1 kHz stream (``/clock``, ``/robot_state``, ``/base_state``, ``/joint_states``), and
        #: every foreign ``/joint_commands`` heard, with its sim time: an in-process recorder
        #: (:mod:`primitive_wbc.composed`)
        self.record = None

        reliable, latched = STREAM_QOS, LATCHED_QOS
        self._pub_clock = self.create_publisher(Clock, topics.CLOCK, reliable)
        self._pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, reliable)
        self._pub_base = self.create_publisher(Odometry, topics.BASE_STATE, reliable)
        self._pub_state = self.create_publisher(RobotState, topics.ROBOT_STATE, reliable)
        self._pub_description = self.create_publisher(String, topics.ROBOT_DESCRIPTION, latched)
        self._command_reader = CdrReader(cdr.JOINT_STATE)
        #: whether /joint_commands is subscribed (foreign commands are heard and counted)
        self.subscribes_commands = subscribe_commands
        if subscribe_commands:
            self.create_subscription(
                JointState, topics.JOINT_COMMAND, self.joint_commands_callback, reliable, raw=True
            )
        self.create_service(Trigger, topics.SIM_RESET, self.reset_callback)
        self.create_service(SetBool, topics.SIM_PAUSE, self.pause_callback)
        self._build_messages()
        self.add_post_set_parameters_callback(self.parameters_callback)

        self._pub_description.publish(String(data=w.urdf_path.read_text()))
        self.get_logger().info(
            f"sim_bridge: {self.step_mode}, dt {w.dt * 1e3:.1f} ms, {self.nj} joints, "
            f"mass {w.total_mass():.3f} kg, contacts {w.contact_links}, "
            f"seat {self.scene.seat.enabled}, wall {self.scene.wall.enabled}"
            + (
                f", extra mass {self.scene.extra_mass}"
                if any(self.scene.extra_mass.values())
                else ""
            )
        )
        self.publish_state()

    # ---- messages, preallocated once ---------------------------------------------------

    def _build_messages(self) -> None:
        """Serialized templates (see :mod:`primitive_wbc.cdr`) for every topic."""
        w, nj, nc, frame = self.world, self.nj, len(self.world.contact_links), self.frame_id

        def joint_state() -> JointState:
            m = JointState()
            m.name = list(w.joint_names)
            m.position, m.velocity, m.effort = _f64(nj), _f64(nj), _f64(nj)
            return m

        def odometry() -> Odometry:
            m = Odometry()
            m.header.frame_id, m.child_frame_id = frame, "pelvis"
            return m

        def contact_wrenches() -> ContactWrenches:
            m = ContactWrenches()
            m.header.frame_id = frame
            m.names = list(w.contact_links)
            m.wrenches = [Wrench() for _ in range(nc)]
            m.force_plate = w.force_plate
            m.plate_wrenches = [Wrench() for _ in range(nc if w.force_plate else 0)]
            return m

        def field(path):
            def get(msg):
                for part in filter(None, path.split(".")):  # "" is the message itself
                    msg = getattr(msg, part)
                return msg

            return get

        def first(path):  # sets the float64 at ``path``, or element 0 of the float64[] there
            parent, _, leaf = path.rpartition(".")

            def setter(msg, value):
                owner = field(parent)(msg)
                if isinstance(getattr(owner, leaf), float):
                    setattr(owner, leaf, value)
                else:
                    getattr(owner, leaf)[0] = value

            return setter

        def pose7(pose):
            p, o = pose.position, pose.orientation
            return [p.x, p.y, p.z, o.x, o.y, o.z, o.w]

        def twist6(twist):
            lin, ang = twist.linear, twist.angular
            return [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]

        def wrenches6(wrenches):
            return [
                x
                for wr in wrenches
                for x in (wr.force.x, wr.force.y, wr.force.z, wr.torque.x, wr.torque.y, wr.torque.z)
            ]

        def joint_blocks(prefix):
            return {
                k: (first(prefix + k), field(prefix + k), nj)
                for k in ("position", "velocity", "effort")
            }

        def base_blocks(prefix):
            pose, twist = prefix + "pose.pose", prefix + "twist.twist"
            return {
                "pose": (first(pose + ".position.x"), lambda m: pose7(field(pose)(m)), 7),
                "twist": (first(twist + ".linear.x"), lambda m: twist6(field(twist)(m)), 6),
            }

        self._raw_clock = RawMessage(Clock(), "clock", {})
        self._raw_js = RawMessage(joint_state(), "header.stamp", joint_blocks(""))
        self._raw_odom = RawMessage(odometry(), "header.stamp", base_blocks(""))
        state = RobotState()
        state.header.frame_id = frame
        state.joint_state = joint_state()
        state.base = odometry()
        state.contacts = contact_wrenches()
        blocks = joint_blocks("joint_state.") | base_blocks("base.")
        blocks["wrenches"] = (  # a Wrench[] block starts at the first force.x
            lambda m, value: setattr(m.contacts.wrenches[0].force, "x", value),
            lambda m: wrenches6(m.contacts.wrenches),
            6 * nc,
        )
        if w.force_plate:  # the wall's share of each, the same layout
            blocks["plate_wrenches"] = (
                lambda m, value: setattr(m.contacts.plate_wrenches[0].force, "x", value),
                lambda m: wrenches6(m.contacts.plate_wrenches),
                6 * nc,
            )
        blocks["loop.command_stamp"] = (
            lambda m, value: setattr(m.loop.command_stamp, "sec", value),
            lambda m: [m.loop.command_stamp.sec, m.loop.command_stamp.nanosec],
            2,
            "<i4",
        )
        for name, dtype in (
            ("delay_steps", "<i4"),
            ("ignored_commands", "<u8"),
            ("rejected_commands", "<u8"),
        ):
            blocks[f"loop.{name}"] = (
                lambda m, value, n=name: setattr(m.loop, n, value),
                lambda m, n=name: [getattr(m.loop, n)],
                1,
                dtype,
            )
        stamps = [f"{p}header.stamp" for p in ("", "joint_state.", "base.", "contacts.")]
        self._raw_state = RawMessage(state, stamps, blocks)
        views = self._raw_state.views
        #: the last published /robot_state's blocks (numpy views on its serialized bytes)
        self.state_views = views
        self._loop_stamp = views["loop.command_stamp"]
        self._loop_delay = views["loop.delay_steps"]
        self._loop_ignored = views["loop.ignored_commands"]
        self._loop_rejected = views["loop.rejected_commands"]
        self._loop_delay[0] = -1  # the initial state: no command applied
        self._wrench_rows = self._raw_state.views["wrenches"].reshape(nc, 6)
        plate = self._raw_state.views.get("plate_wrenches")
        self._plate_rows = None if plate is None else plate.reshape(nc, 6)

    def publish_state(self) -> None:
        """Publish the current state: ``/robot_state``; every ``clock_every`` steps
        ``/clock`` (first) and every ``standard_topics_every`` steps ``/base_state`` and
        ``/joint_states`` (last); all of them whenever the world idles.

        Everything is computed and written into the serialized templates first, then the
        messages go out back to back (a subscriber woken by the first finds the rest).
        """
        w = self.world
        t_ns = w.steps * self._dt_ns
        sec, nanosec = divmod(t_ns, 1_000_000_000)
        q, v = self._q, self._v
        w.read_state(q, v)
        w.contact_wrenches_into(self._wrench_rows, plate_local=self._plate_rows)
        state = self._raw_state
        state.set_stamp(sec, nanosec)
        views = state.views
        views["pose"][:] = q[:7]
        views["twist"][:] = v[:6]
        views["position"][:] = q[7:]
        views["velocity"][:] = v[6:]
        views["effort"][:] = w.applied_torque
        self._loop_ignored[0] = self.n_ignored
        self._loop_rejected[0] = self.n_rejected
        # /clock and the standard topics at their rates, and with every idle re-publication
        idle = w.steps == self._last_published_step
        record = self.record
        if w.steps % self.clock_every == 0 or idle:
            self._raw_clock.set_stamp(sec, nanosec)
            data = self._raw_clock.data()
            self._pub_clock.publish(data)
            if record is not None:
                record(topics.CLOCK, data, t_ns)
        data = state.data()
        self._pub_state.publish(data)
        if record is not None:
            record(topics.ROBOT_STATE, data, t_ns)
        standard = w.steps % self.standard_every == 0 or idle
        if standard:
            odom, js = self._raw_odom, self._raw_js
            odom.set_stamp(sec, nanosec)
            odom.views["pose"][:] = views["pose"]
            odom.views["twist"][:] = views["twist"]
            js.set_stamp(sec, nanosec)
            js.views["position"][:] = views["position"]
            js.views["velocity"][:] = views["velocity"]
            js.views["effort"][:] = views["effort"]
            base, joints = odom.data(), js.data()
            self._pub_base.publish(base)
            self._pub_joints.publish(joints)
            if record is not None:
                record(topics.BASE_STATE, base, t_ns)
                record(topics.JOINT_STATES, joints, t_ns)
        if not idle:
            self.state_serial += 1
        self.publish_serial += 1
        self._last_published_step = w.steps
        self._last_publish_wall = time.monotonic()

    def recorded_publishers(self) -> list[tuple[str, object]]:
        """(topic named to :attr:`record`, its publisher) of each recorded publication."""
        return [
            (topics.CLOCK, self._pub_clock),
            (topics.ROBOT_STATE, self._pub_state),
            (topics.BASE_STATE, self._pub_base),
            (topics.JOINT_STATES, self._pub_joints),
        ]

    def publish_if_idle(self) -> None:
        """Re-publish the state if nothing went out for ``idle_publish_period`` s (wall)."""
        if time.monotonic() - self._last_publish_wall > self.idle_publish_period:
            self.publish_state()

    # ---- commands -----------------------------------------------------------------------

    def _parse_command(self, data: bytes) -> tuple[str, str] | None:
        """Copy a valid command (serialized JointState) into ``self._cmd``; else return
        (kind, error message)."""
        try:
            effort = self._command_reader.read(data)["effort"]
        except (ValueError, struct.error, UnicodeDecodeError) as e:
            return "malformed", f"rejected /joint_commands: not a valid JointState ({e})"
        names = self._command_reader.strings["name"]
        if len(names) != self.nj or len(effort) != self.nj:
            return "length", (
                f"rejected /joint_commands: {len(names)} names and {len(effort)} "
                f"efforts, expected {self.nj} of each (all joints, by name)"
            )
        if names is not self._cached_names:
            unknown = [n for n in names if n not in self._joint_index]
            if unknown:
                return "unknown", f"rejected /joint_commands: unknown joint names {unknown}"
            if len(set(names)) != self.nj:
                return "duplicate", "rejected /joint_commands: duplicate joint names"
            self._cached_names = names
            self._cached_perm = np.array([self._joint_index[n] for n in names])
        if not np.isfinite(effort).all():
            bad = [names[k] for k in np.flatnonzero(~np.isfinite(effort))]
            return "non-finite", f"rejected /joint_commands: non-finite effort for {bad}"
        self._cmd[self._cached_perm] = effort
        return None

    def joint_commands_callback(self, data: bytes) -> None:
        """A torque command (CDR) answering the state its stamp names (module docstring)."""
        if self._own_commands:
            left = self._own_commands.pop(data, 0) - 1
            if left >= 0:  # the in-process controller's command, applied already
                if left:
                    self._own_commands[data] = left
                return
        self.n_commands += 1
        if self.record is not None:  # a foreign command: into the bag at the sim time now
            self.record(topics.JOINT_COMMAND, data, self.world.steps * self._dt_ns)
        try:
            sec, nanosec = read_stamp(data)
        except ValueError as e:
            self._ignore(("malformed", f"rejected /joint_commands: not a valid JointState ({e})"))
            return
        self._accept(sec, nanosec, self._parse_command, data)

    # ---- an in-process controller (primitive_wbc.composed) -------------------------------

    def attach_controller(self, joint_names: list[str]) -> None:
        """Take commands by :meth:`command_direct` too, ``effort`` in ``joint_names``' order
        (all joints, each once)."""
        if sorted(joint_names) != sorted(self._joint_index) or len(joint_names) != self.nj:
            raise ValueError(
                f"an in-process controller must name every joint of the world once, got "
                f"{len(joint_names)} names"
            )
        self._direct_perm = np.array([self._joint_index[n] for n in joint_names])

    def own_command_published(self, data: bytes) -> None:
        """The in-process controller published ``data`` on /joint_commands: its copy from
        DDS (if subscribed) is not counted as a foreign (ignored) command."""
        if len(self._own_commands) > 4096:  # not subscribed, or copies lost: forget
            self._own_commands.clear()
        self._own_commands[data] = self._own_commands.get(data, 0) + 1

    def command_direct(self, sec: int, nanosec: int, effort: np.ndarray) -> None:
        """A command of the in-process controller: the torques ``effort`` (N m, the order
        of :meth:`attach_controller`) answering the state stamped ``sec``, ``nanosec``.

        The same pairing rules as a /joint_commands message (module docstring): in
        lock-step, the first valid answer to the current state steps the world (now,
        unless paused), anything else is counted and ignored.
        """
        if self._direct_perm is None:
            raise RuntimeError("command_direct before attach_controller")
        self.n_commands += 1
        self._accept(sec, nanosec, self._copy_direct, effort)

    def _copy_direct(self, effort: np.ndarray) -> tuple[str, str] | None:
        if len(effort) != self.nj:
            return "length", f"rejected command: {len(effort)} efforts, expected {self.nj}"
        if not np.isfinite(effort).all():
            bad = np.flatnonzero(~np.isfinite(effort)).tolist()
            return "non-finite", f"rejected command: non-finite effort at {bad}"
        self._cmd[self._direct_perm] = effort
        return None

    def _accept(self, sec: int, nanosec: int, parse, arg) -> None:
        """Apply a command answering the state (``sec``, ``nanosec``) if it is the one the
        protocol takes (``parse(arg)`` copies it into ``_cmd`` or returns an error)."""
        answered_ns = sec * 1_000_000_000 + nanosec
        step, rest = divmod(answered_ns, self._dt_ns)
        if self.step_mode == "lockstep" and self._timed_out:
            self._resume_callback(parse, arg, step, rest)
            return
        if self.step_mode == "lockstep":
            # the first valid answer to the current state, nothing else
            if self._answered or rest or step != self.world.steps:
                self._ignore()
                return
        elif rest or step > self.world.steps or step <= self._cmd_step:
            self._ignore()  # realtime: answers no state yet, or no newer than the one in force
            return
        error = parse(arg)
        if error is not None:
            self._ignore(error)
            return
        self._cmd_step = step
        if self.step_mode == "lockstep":
            self._answered = True
            if not self.paused:
                self.tick()

    def _resume_callback(self, parse, arg, step: int, rest: int) -> None:
        """Lock-step, holding (the controller was gone): a valid command for a state up to
        the current one means a controller is back. The hold ends and the world waits for
        the answer to its current state (a restarted controller may lag the free-running
        hold by many states: it catches up, then answers), applied at once if this is it."""
        if rest or step > self.world.steps or step <= self._cmd_step:
            self._ignore()  # answers no state yet, or none newer than the last applied
            return
        error = parse(arg)
        if error is not None:
            self._ignore(error)
            return
        self._timed_out = False
        self._state_wall = time.monotonic()  # the lock-step timeout counts from here
        self.get_logger().info(
            f"valid /joint_commands again (for t = {step * self.world.dt:.3f} s): lock-step "
            f"resumed at t = {self.world.time:.3f} s"
        )
        if step != self.world.steps:
            self.n_ignored += 1  # an old state's answer: not applied, the world waits
            return
        self._cmd_step = step
        self._answered = True
        if not self.paused:
            self.tick()

    def _ignore(self, error: tuple[str, str] | None = None) -> None:
        """Count a command that steps nothing; log it if it was invalid (``error``)."""
        self.n_ignored += 1
        if error is not None:
            self.n_rejected += 1
            self._log_rejection(*error)

    def _log_rejection(self, kind: str, error: str) -> None:
        """Log a rejected command, at most once per second per kind of error."""
        now = time.monotonic()
        last, suppressed = self._rejection_log.get(kind, (-1e9, 0))
        if now - last < 1.0:
            self._rejection_log[kind] = (last, suppressed + 1)
            return
        more = f"; {suppressed} more like it in the last second" if suppressed else ""
        self.get_logger().error(f"{error} (not applied{more})")
        self._rejection_log[kind] = (now, 0)

    def tick(self) -> None:
        """One physics step with the command in force (realtime: if young enough, else the
        safe hold), then publish the new state with its loop status."""
        t0 = time.perf_counter()
        if self._stats_steps == 0:  # a timing window starts at its first step
            self._stats_wall = t0
        w = self.world
        delay = w.steps - self._cmd_step
        if self.step_mode == "lockstep":
            use_command = self._answered
        else:
            use_command = self._cmd_step >= 0 and delay <= self._max_age_steps
        if use_command:
            if self._timed_out:  # realtime: a command young enough ends the hold
                self._timed_out = False
                self.get_logger().info("valid /joint_commands again: torque control resumed")
            w.step(self._cmd)
            self._armed = True
            self._loop_stamp[:] = divmod(self._cmd_step * self._dt_ns, 1_000_000_000)
            if delay > self.max_delay_steps:
                self.max_delay_steps = delay
        else:  # realtime: no command young enough; lockstep: lockstep_timeout
            if not self._timed_out:
                self._timed_out = True
                self.n_timeouts += 1
                self.hold.capture(self._q)
                why = (
                    f"younger than {self.command_timeout} s"
                    if self.step_mode == "realtime"
                    else f"for {self.lockstep_timeout} s of wall time (controller gone?): "
                    "stepping in real time"
                )
                self.get_logger().warning(
                    f"no valid /joint_commands {why}: safe hold of the posture at "
                    f"t = {w.time:.3f} s (joint PD + gravity, within the URDF effort limits)"
                )
            w.step(self.hold.torque(self._q, self._v))
            self._loop_stamp[:] = 0
            delay = -1
        self._loop_delay[0] = delay
        self._answered = False
        t1 = time.perf_counter()
        self.publish_state()
        t2 = time.perf_counter()
        self._state_wall = time.monotonic()
        self._stats_physics += t1 - t0
        self._stats_busy += t2 - t0
        self._stats_steps += 1
        if self._stats_steps >= self._stats_every:
            self._report_stats()

    def _report_stats(self) -> None:
        """Log the real-time factor and the bridge's own cost per step (every ~5 s of sim)."""
        now = time.perf_counter()
        wall = now - self._stats_wall
        n = self._stats_steps
        self.get_logger().info(
            f"t = {self.world.time:.3f} s: real-time factor {n * self.world.dt / wall:.2f}, "
            f"step + publish {1e6 * self._stats_busy / n:.0f} us/step "
            f"(physics {1e6 * self._stats_physics / n:.0f}), "
            f"{self.n_ignored} commands ignored ({self.n_rejected} invalid), "
            f"largest delay {self.max_delay_steps} steps, {self.n_timeouts} timeouts"
        )
        self._stats_wall, self._stats_busy, self._stats_steps = now, 0.0, 0
        self._stats_physics = 0.0

    # ---- services -----------------------------------------------------------------------

    def reset_callback(self, request, response):
        """Back to the initial posture at sim time 0; no command in force (commands for the
        states before the reset are stale: they answer no state of the new run)."""
        self.world.reset()
        self._cmd[:] = 0.0
        self._cmd_step = -1
        self._answered = False
        self._timed_out = False
        self._armed = False
        self._loop_stamp[:] = 0
        self._loop_delay[0] = -1
        self._last_published_step = -1  # a new state, even if the world was at step 0
        self.publish_state()
        self._state_wall = time.monotonic()
        response.success = True
        response.message = "scene reset: initial posture, sim time 0"
        self.get_logger().info(response.message)
        return response

    def pause_callback(self, request, response):
        """Pause (true) or resume (false) stepping; lock-step: a valid answer to the current
        state that arrived while paused is applied at resume."""
        self.paused = bool(request.data)
        response.success = True
        response.message = "paused" if self.paused else "running"
        self.get_logger().info(f"sim_bridge {response.message} at t = {self.world.time:.3f} s")
        if not self.paused and self.step_mode == "lockstep" and self._answered:
            self.tick()
        return response

    # ---- loop ---------------------------------------------------------------------------

    def run(self, executor) -> None:
        """Spin until shutdown: lock-step waits for commands, real-time steps at 1 kHz."""
        if self.step_mode == "lockstep":
            while rclpy.ok():
                if self._timed_out and not self.paused:
                    self._run_holding(executor)
                    continue
                executor.spin_once(timeout_sec=min(self.idle_publish_period, 0.1))
                self.publish_if_idle()
                now = time.monotonic()
                if (
                    self._armed
                    and not self._answered
                    and not self.paused
                    and now - self._state_wall > self.lockstep_timeout
                ):
                    self.tick()  # the controller is gone: the safe hold, in real time
            return
        dt = self.world.dt
        next_tick = time.perf_counter()
        while rclpy.ok():
            now = time.perf_counter()
            if now < next_tick:
                executor.spin_once(timeout_sec=next_tick - now)
                continue
            if self.paused:
                next_tick = now + dt
                executor.spin_once(timeout_sec=dt)
                continue
            # behind schedule the branch above is never taken: take what has arrived (a
            # command, a service call) before every step, or a late loop starves them
            executor.spin_once(timeout_sec=0.0)
            self.tick()
            next_tick += dt
            if now - next_tick > 0.05:  # more than 50 ms behind: drop the backlog
                self.get_logger().warning(
                    "real-time mode cannot keep 1 kHz: skipping ahead", throttle_duration_sec=5.0
                )
                next_tick = now

    def _run_holding(self, executor) -> None:
        """Lockstep with the controller gone: one step of the safe hold per ``dt`` of wall
        time, until a valid answer to the current state comes (its callback steps with it
        and ends the hold: lock-step resumes), a pause or a reset."""
        dt = self.world.dt
        next_tick = time.perf_counter() + dt
        while rclpy.ok() and self._timed_out and not self.paused:
            now = time.perf_counter()
            if now < next_tick:
                executor.spin_once(timeout_sec=next_tick - now)
                continue
            # behind schedule the branch above is never taken: take what has arrived (a
            # command ends the hold, a service call) before every step
            executor.spin_once(timeout_sec=0.0)
            if not self._timed_out or self.paused:
                break
            self.tick()
            next_tick += dt
            if now - next_tick > 0.05:
                next_tick = now

    # ---- parameters ---------------------------------------------------------------------

    def parameters_callback(self, params) -> None:
        """Apply accepted run-time changes (the schema refused the rest, see
        :data:`sim_bridge_pkg.bridge_config.SCHEMA`): timeouts and publication rates."""
        for p in params:
            if p.name == "command_timeout":
                self.command_timeout = p.value
                self._max_age_steps = max(int(round(p.value / self.world.dt)), 1)
            elif p.name == "lockstep_timeout":
                self.lockstep_timeout = p.value
            elif p.name == "idle_publish_period":
                self.idle_publish_period = p.value
            elif p.name == "standard_topics_every":
                self.standard_every = p.value
            elif p.name == "clock_every":
                self.clock_every = p.value
            else:
                continue
            self.get_logger().info(f"parameter {p.name} = {p.value!r} applied")

    def close(self) -> None:
        """Let reliable subscribers (the recorder) acknowledge the last states (at most
        0.5 s), then release the physics world."""
        from rclpy.duration import Duration

        self._pub_state.wait_for_all_acked(Duration(seconds=0.5))
        self.world.close()


def main(args=None) -> None:
    """Console script ``sim_bridge``."""
    from rclpy.experimental import EventsExecutor

    spin_node(SimBridge, args, executor_factory=EventsExecutor)


if __name__ == "__main__":
    main()
