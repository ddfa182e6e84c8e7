"""ROS 2 node ``sim_bridge``: the PyBullet world of :mod:`sim_bridge_pkg.simulator` on topics.

Publishes (names and conventions from :mod:`primitive_wbc.topics`), in this order per step:
``/clock``, ``/base_state`` (nav_msgs/Odometry: pelvis frame pose in ``world``, twist in the
pelvis frame), one ``/contact_wrench/<link>`` (geometry_msgs/WrenchStamped, link frame)
per contact link, then ``/joint_states`` LAST (position rad, velocity rad/s, effort = the
torque applied in the step, N m), so a controller that ticks on ``/joint_states`` has
everything of that step. ``/robot_description`` (std_msgs/String) is transient local.

Subscribes ``/joint_commands`` (sensor_msgs/JointState, ``effort`` in N m by ``name``; all
29 joints, any order). Services ``/sim_bridge/reset`` (std_srvs/Trigger: back to the seated
posture, sim time 0) and ``/sim_bridge/pause`` (std_srvs/SetBool, true = pause).

Stepping modes (parameter ``step_mode``)
----------------------------------------
- ``lockstep``: every ``/joint_commands`` message received advances the world by one step
  (1 ms) and publishes the new state; the initial state is published at start, and the
  current state is re-published every ``idle_publish_period`` s of wall time while no
  command arrives, so a controller that starts late still gets the ping-pong going.
  A rejected command also advances the world (the controller ticked): with the previous
  valid command, which stays in force.
- ``realtime``: free-running, one step per ``dt`` of wall time (1 kHz).

Safety: a command with unknown or duplicate joint names, a wrong length or a non-finite
value is rejected with a logged error (throttled) and the previous valid command stays in
force. If no valid command arrived for ``command_timeout`` s (wall time in real-time mode,
sim time in lock-step mode; also before the first command), the torque becomes the safe
damping ``tau = -d * joint rate`` (``d = damping_gain``, capped per joint at half the
stable explicit gain ``m_eff / dt``: G1's wrists and ankles are light), logged once until
commands resume.
"""

from __future__ import annotations

import array
import time

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from primitive_wbc import params as wbc_params
from primitive_wbc import robot, topics
from primitive_wbc.node_utils import LATCHED_QOS, STREAM_QOS, spin_node
from sim_bridge_pkg.raw_messages import RawMessage
from sim_bridge_pkg.simulator import SceneConfig, SimWorld, safe_damping_gains

NODE_NAME = "sim_bridge"

_DESCRIPTIONS = {
    "step_mode": "lockstep (one 1 ms step per /joint_commands) or realtime (1 kHz wall clock)",
    "command_timeout": "s without a valid command before the safe damping torque",
    "damping_gain": "N m s/rad, safe torque = -d * joint rate, d <= damping_gain per joint",
    "idle_publish_period": "s of wall time between re-publications while waiting (lockstep)",
    "publish_wrenches_every": "publish the contact wrenches every n-th step",
    "frame_id": "world frame name",
}


def _f64(n: int) -> array.array:
    """A zeroed ``array.array('d')`` of length n."""
    return array.array("d", bytes(8 * n))


class SimBridge(Node):
    """The sim bridge node (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **kwargs)
        defaults = wbc_params.flatten(wbc_params.load_params(NODE_NAME))
        for name, value in defaults.items():
            if not self.has_parameter(name):
                desc = _DESCRIPTIONS.get(name, "scene parameter, see config/sim_bridge.yaml")
                self.declare_parameter(name, value, ParameterDescriptor(description=desc))
        names = self.list_parameters([], 0).names
        flat = {
            n: self.get_parameter(n).value
            for n in names
            if n != "use_sim_time" and self.get_parameter(n).value is not None
        }
        p = wbc_params.unflatten(flat)
        self.step_mode = str(p["step_mode"])
        if self.step_mode not in ("lockstep", "realtime"):
            raise ValueError(f"step_mode must be lockstep or realtime, got {self.step_mode!r}")
        self.command_timeout = float(p["command_timeout"])
        self.damping_gain = float(p["damping_gain"])
        self.idle_publish_period = float(p["idle_publish_period"])
        self.wrench_every = max(1, int(p["publish_wrenches_every"]))
        self.frame_id = str(p["frame_id"])
        self.scene = SceneConfig.from_params(p["scene"])

        self.world = SimWorld(self.scene)
        w = self.world
        self.nj = len(w.joint_names)
        self._timeout_steps = int(round(self.command_timeout / w.dt))
        self._dt_ns = int(round(w.dt * 1e9))
        self._joint_index = {n: k for k, n in enumerate(w.joint_names)}
        self._q = np.zeros(w.nq)
        self._v = np.zeros(w.nv)
        self._cmd = np.zeros(self.nj)  # the valid command in force, N m
        self._damping = np.zeros(self.nj)
        q0 = w.initial_q()
        q_reach = q0.copy()
        for name, value in robot.REACH_POSTURE.items():
            q_reach[7 + self._joint_index[name]] = value
        #: per joint, N m s/rad: damping_gain, capped for stability on light joints
        self.damping = safe_damping_gains(w.pin_model, [q0, q_reach], w.dt, self.damping_gain)
        self._cached_names: list[str] | None = None
        self._cached_perm: np.ndarray | None = None
        self.paused = False
        self.n_commands = 0
        self.n_rejected = 0
        self.n_timeouts = 0
        self._timed_out = False
        self._last_valid_wall = time.monotonic()
        self._last_valid_step = 0
        self._last_publish_wall = 0.0
        self._rejection_log: dict[str, tuple[float, int]] = {}
        self._stats_every = 5000  # steps between timing reports
        self._stats_wall = time.perf_counter()
        self._stats_busy = 0.0
        self._stats_physics = 0.0
        self._stats_steps = 0

        reliable, latched = STREAM_QOS, LATCHED_QOS
        self._pub_clock = self.create_publisher(Clock, topics.CLOCK, reliable)
        self._pub_joints = self.create_publisher(JointState, topics.JOINT_STATES, reliable)
        self._pub_base = self.create_publisher(Odometry, topics.BASE_STATE, reliable)
        self._pub_wrench = [
            self.create_publisher(WrenchStamped, topics.contact_wrench_topic(n), reliable)
            for n in w.contact_links
        ]
        self._pub_description = self.create_publisher(String, topics.ROBOT_DESCRIPTION, latched)
        self.create_subscription(
            JointState, topics.JOINT_COMMAND, self.joint_commands_callback, reliable
        )
        self.create_service(Trigger, topics.SIM_RESET, self.reset_callback)
        self.create_service(SetBool, topics.SIM_PAUSE, self.pause_callback)
        self._build_messages()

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
        """Serialized templates (see :mod:`sim_bridge_pkg.raw_messages`) for every topic."""
        w, nj = self.world, self.nj

        def set_attr(path):
            *parents, leaf = path.split(".")

            def setter(msg, value):
                for p in parents:
                    msg = getattr(msg, p)
                setattr(msg, leaf, value)

            return setter

        def first_of(field):
            def setter(msg, value):
                getattr(msg, field)[0] = value

            return setter

        self._raw_clock = RawMessage(Clock(), "clock", {})
        js = JointState()
        js.name = list(w.joint_names)
        js.position, js.velocity, js.effort = _f64(nj), _f64(nj), _f64(nj)
        self._raw_js = RawMessage(
            js,
            "header.stamp",
            {
                "position": (first_of("position"), lambda m: m.position, nj),
                "velocity": (first_of("velocity"), lambda m: m.velocity, nj),
                "effort": (first_of("effort"), lambda m: m.effort, nj),
            },
        )
        odom = Odometry()
        odom.header.frame_id = self.frame_id
        odom.child_frame_id = "pelvis"

        def pose7(m):
            p, o = m.pose.pose.position, m.pose.pose.orientation
            return [p.x, p.y, p.z, o.x, o.y, o.z, o.w]

        def twist6(m):
            lin, ang = m.twist.twist.linear, m.twist.twist.angular
            return [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]

        self._raw_odom = RawMessage(
            odom,
            "header.stamp",
            {
                "pose": (set_attr("pose.pose.position.x"), pose7, 7),  # position, quaternion
                "twist": (set_attr("twist.twist.linear.x"), twist6, 6),  # linear, angular
            },
        )

        def wrench6(m):
            f, t = m.wrench.force, m.wrench.torque
            return [f.x, f.y, f.z, t.x, t.y, t.z]

        self._wrench_local = np.zeros((len(w.contact_links), 6))
        self._raw_wrench = []
        for name in w.contact_links:
            m = WrenchStamped()
            m.header.frame_id = name
            raw = RawMessage(
                m, "header.stamp", {"wrench": (set_attr("wrench.force.x"), wrench6, 6)}
            )
            self._raw_wrench.append(raw)

    def publish_state(self) -> None:
        """Publish the current state: clock, base, wrenches, joint states (last).

        Everything is computed and written into the serialized templates first, then the
        messages go out back to back (a subscriber woken by the first finds the rest).
        """
        w = self.world
        sec, nanosec = divmod(w.steps * self._dt_ns, 1_000_000_000)
        q, v = self._q, self._v
        w.read_state(q, v)
        wrenches = w.steps % self.wrench_every == 0
        if wrenches:
            w.contact_wrenches_into(self._wrench_local)
            for i, raw in enumerate(self._raw_wrench):
                raw.set_stamp(sec, nanosec)
                raw.views["wrench"][:] = self._wrench_local[i]
        clock, odom, js = self._raw_clock, self._raw_odom, self._raw_js
        clock.set_stamp(sec, nanosec)
        odom.set_stamp(sec, nanosec)
        odom.views["pose"][:] = q[:7]
        odom.views["twist"][:] = v[:6]
        js.set_stamp(sec, nanosec)
        js.views["position"][:] = q[7:]
        js.views["velocity"][:] = v[6:]
        js.views["effort"][:] = w.applied_torque

        self._pub_clock.publish(clock.data())
        self._pub_base.publish(odom.data())
        if wrenches:
            for raw, pub in zip(self._raw_wrench, self._pub_wrench, strict=True):
                pub.publish(raw.data())
        self._pub_joints.publish(js.data())
        self._last_publish_wall = time.monotonic()

    # ---- commands -----------------------------------------------------------------------

    def _parse_command(self, msg: JointState) -> tuple[str, str] | None:
        """Copy a valid command into ``self._cmd``; else return (kind, error message)."""
        names = msg.name
        if len(names) != self.nj or len(msg.effort) != self.nj:
            return "length", (
                f"rejected /joint_commands: {len(names)} names and {len(msg.effort)} "
                f"efforts, expected {self.nj} of each (all joints, by name)"
            )
        if names != self._cached_names:
            unknown = [n for n in names if n not in self._joint_index]
            if unknown:
                return "unknown", f"rejected /joint_commands: unknown joint names {unknown}"
            if len(set(names)) != self.nj:
                return "duplicate", "rejected /joint_commands: duplicate joint names"
            self._cached_names = list(names)
            self._cached_perm = np.array([self._joint_index[n] for n in names])
        effort = (
            np.frombuffer(msg.effort, dtype=np.float64)
            if isinstance(msg.effort, array.array)
            else np.asarray(msg.effort, dtype=np.float64)
        )
        if not np.isfinite(effort).all():
            bad = [names[k] for k in np.flatnonzero(~np.isfinite(effort))]
            return "non-finite", f"rejected /joint_commands: non-finite effort for {bad}"
        self._cmd[self._cached_perm] = effort
        return None

    def joint_commands_callback(self, msg: JointState) -> None:
        """Validate and store a torque command; in lock-step mode, step once."""
        self.n_commands += 1
        error = self._parse_command(msg)
        if error is None:
            self._last_valid_wall = time.monotonic()
            self._last_valid_step = self.world.steps
            if self._timed_out:
                self._timed_out = False
                self.get_logger().info("valid /joint_commands again: torque control resumed")
        else:
            self.n_rejected += 1
            self._log_rejection(*error)
        if self.step_mode == "lockstep" and not self.paused:
            self.tick()

    def _log_rejection(self, kind: str, error: str) -> None:
        """Log a rejected command, at most once per second per kind of error."""
        now = time.monotonic()
        last, suppressed = self._rejection_log.get(kind, (-1e9, 0))
        if now - last < 1.0:
            self._rejection_log[kind] = (last, suppressed + 1)
            return
        more = f"; {suppressed} more like it in the last second" if suppressed else ""
        self.get_logger().error(f"{error} (previous valid command stays in force{more})")
        self._rejection_log[kind] = (now, 0)

    def _command_expired(self) -> bool:
        if self.step_mode == "lockstep":
            return self.world.steps - self._last_valid_step > self._timeout_steps
        return time.monotonic() - self._last_valid_wall > self.command_timeout

    def tick(self) -> None:
        """One physics step with the command in force (or the safe damping), then publish."""
        t0 = time.perf_counter()
        if self._stats_steps == 0:  # a timing window starts at its first step
            self._stats_wall = t0
        if self._command_expired():
            if not self._timed_out:
                self._timed_out = True
                self.n_timeouts += 1
                self.get_logger().warning(
                    f"no valid /joint_commands for more than {self.command_timeout} s: "
                    f"safe damping torque (-d x joint rate, d <= {self.damping_gain} N m s/rad)"
                )
            np.multiply(self._v[6:], self.damping, out=self._damping)
            np.negative(self._damping, out=self._damping)
            self.world.step(self._damping)
        else:
            self.world.step(self._cmd)
        t1 = time.perf_counter()
        self.publish_state()
        t2 = time.perf_counter()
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
            f"{self.n_rejected} commands rejected, {self.n_timeouts} timeouts"
        )
        self._stats_wall, self._stats_busy, self._stats_steps = now, 0.0, 0
        self._stats_physics = 0.0

    # ---- services -----------------------------------------------------------------------

    def reset_callback(self, request, response):
        """Back to the initial posture at sim time 0; command cleared (zero torque)."""
        self.world.reset()
        self._cmd[:] = 0.0
        self._timed_out = False
        self._last_valid_step = 0
        self._last_valid_wall = time.monotonic()
        self.publish_state()
        response.success = True
        response.message = "scene reset: initial posture, sim time 0"
        self.get_logger().info(response.message)
        return response

    def pause_callback(self, request, response):
        """Pause (true) or resume (false) stepping."""
        self.paused = bool(request.data)
        self._last_valid_wall = time.monotonic()
        response.success = True
        response.message = "paused" if self.paused else "running"
        self.get_logger().info(f"sim_bridge {response.message} at t = {self.world.time:.3f} s")
        return response

    # ---- loop ---------------------------------------------------------------------------

    def run(self, executor) -> None:
        """Spin until shutdown: lock-step waits for commands, real-time steps at 1 kHz."""
        if self.step_mode == "lockstep":
            while rclpy.ok():
                executor.spin_once(timeout_sec=self.idle_publish_period)
                if time.monotonic() - self._last_publish_wall > self.idle_publish_period:
                    self.publish_state()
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
            self.tick()
            next_tick += dt
            if now - next_tick > 0.05:  # more than 50 ms behind: drop the backlog
                self.get_logger().warning(
                    "real-time mode cannot keep 1 kHz: skipping ahead", throttle_duration_sec=5.0
                )
                next_tick = now

    def close(self) -> None:
        """Release the physics world."""
        self.world.close()


def main(args=None) -> None:
    """Console script ``sim_bridge``."""
    from rclpy.experimental import EventsExecutor

    spin_node(SimBridge, args, executor_factory=EventsExecutor)


if __name__ == "__main__":
    main()
