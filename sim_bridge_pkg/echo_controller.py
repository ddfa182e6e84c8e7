"""A minimal controller for tests and benchmarks of ``sim_bridge``: one command per state.

On every new ``/robot_state`` stamp it publishes one ``/joint_commands``: gravity
compensation plus a joint PD towards the first posture it saw,
``tau = g(q) + Kp (q0 - q) - Kd qdot`` (N m; ``g`` from Pinocchio at the state's base pose
and joints, gains capped by joint inertia as in :func:`simulator.inertia_capped_gains`),
so the seated robot stays seated and the bridge simulates the contacts of a real run
(under a plain PD the robot slides off the seat). ``--mode pd`` drops ``g``. A state
re-published by the lock-step bridge while it waits (same stamp) is answered again only if
the command is more than 50 ms overdue: the first command after discovery can be lost, and
ignoring repeats would then deadlock the ping-pong. It stops
after ``--count`` commands (0: never) and prints one JSON line with what it measured
(commands sent, wall time, sim time span): bench/bench_sim_bridge.py. With
``--min-subscribers 2`` it waits until a recorder also hears its commands (discovery of a
new participant can take a second here; the ping-pong would run unrecorded meanwhile).

Usage: ``python -m sim_bridge_pkg.echo_controller --count 5000``
"""

from __future__ import annotations

import argparse
import array
import json
import sys
import time

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from primitive_wbc import cdr, robot, topics
from primitive_wbc_interfaces.msg import RobotState
from sim_bridge_pkg.simulator import inertia_capped_gains


class EchoController(Node):
    """Answers each joint state with one torque command (see module docstring)."""

    def __init__(self, count: int = 0, mode: str = "gravity", min_subscribers: int = 1):
        import pinocchio as pin

        super().__init__("echo_controller")
        # depth 1000: a recorder may lag 1 s without losing a command (see sim_bridge_node)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(JointState, topics.JOINT_COMMAND, qos)
        self.create_subscription(
            RobotState, topics.ROBOT_STATE, self.robot_state_callback, qos, raw=True
        )
        self.reader = cdr.CdrReader(cdr.ROBOT_STATE)
        self.count, self.mode, self.min_subscribers = count, mode, min_subscribers
        self.pin = pin
        self.model = robot.load_pinocchio_model()
        self.data = self.model.createData()
        self.q = np.zeros(self.model.nq)
        self.q[6] = 1.0
        self.kp = self.kd = None
        self.sent = 0
        self.q0: np.ndarray | None = None
        self.cmd = JointState()
        self.t_first = self.t_last = 0.0
        self.stamp_first = self.stamp_last = None
        self.last_stamp_ns = -1
        self.duplicates = 0
        self.resent = 0

    def robot_state_callback(self, data: bytes) -> None:
        if self.count and self.sent >= self.count:
            return
        if self.sent == 0 and self.pub.get_subscription_count() < self.min_subscribers:
            return  # not everyone hears the commands yet; the bridge re-publishes the state
        sec, nanosec = cdr.read_stamp(data)
        stamp_ns = sec * 1_000_000_000 + nanosec
        if stamp_ns == self.last_stamp_ns:
            # The bridge re-publishes a state only after idling 0.1 s: either our command
            # for it was lost (a reader that matched us late drops it) or it is paused.
            # Answer again once the command is clearly overdue; else ignore the repeat.
            self.duplicates += 1
            if time.perf_counter() - self.t_last > 0.05:
                self.pub.publish(self.cmd)
                self.resent += 1
                self.t_last = time.perf_counter()
            return
        self.last_stamp_ns = stamp_ns
        views = self.reader.read(data)
        q, v = views["joint_state.position"], views["joint_state.velocity"]
        self.q[:7] = views["base.pose"]
        self.q[7:] = q  # names in Pinocchio order (the bridge's), checked on the first message
        if self.q0 is None:
            names = self.reader.strings["joint_state.name"]
            if names != robot.joint_names(self.model):
                raise RuntimeError("echo_controller expects joint states in Pinocchio order")
            self.q0 = q.copy()
            self.kp, self.kd = inertia_capped_gains(self.model, [self.q.copy()], 1e-3)
            self.cmd.name = list(names)
            self.t_first = time.perf_counter()
            self.stamp_first = stamp_ns
        tau = self.kp * (self.q0 - q) - self.kd * v
        if self.mode == "gravity":
            tau += self.pin.computeGeneralizedGravity(self.model, self.data, self.q)[6:]
        self.cmd.header.stamp.sec, self.cmd.header.stamp.nanosec = sec, nanosec
        self.cmd.effort = array.array("d", tau.tobytes())
        self.pub.publish(self.cmd)
        self.sent += 1
        self.t_last = time.perf_counter()
        self.stamp_last = stamp_ns

    def done(self) -> bool:
        return bool(self.count) and self.sent >= self.count

    def report(self) -> dict:
        wall = self.t_last - self.t_first
        sim = 0.0 if self.stamp_first is None else (self.stamp_last - self.stamp_first) * 1e-9
        return {
            "sent": self.sent,
            "wall_s": wall,
            "sim_s": sim,
            "rtf": sim / wall if wall > 0 else 0.0,
            "duplicates": self.duplicates,
            "resent": self.resent,
        }


def main(args=None) -> None:
    from rclpy.experimental import EventsExecutor

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=0, help="stop after this many commands")
    parser.add_argument(
        "--timeout", type=float, default=0.0, help="give up after s of wall time (0: never)"
    )
    parser.add_argument("--mode", choices=("gravity", "pd"), default="gravity")
    parser.add_argument(
        "--min-subscribers",
        type=int,
        default=1,
        help="start only when this many subscribers hear /joint_commands (2: bridge + recorder)",
    )
    ns, ros_args = parser.parse_known_args(sys.argv[1:] if args is None else args)
    rclpy.init(args=[sys.argv[0], *ros_args])
    node = EchoController(ns.count, ns.mode, ns.min_subscribers)
    executor = EventsExecutor()
    executor.add_node(node)
    t_end = time.monotonic() + ns.timeout if ns.timeout > 0 else float("inf")
    try:
        while rclpy.ok() and not node.done() and time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # EventsExecutor.spin_once can raise a RuntimeError when a signal shuts the context
        # down mid-spin; a shutdown is a clean exit, anything else is a real error
        if rclpy.ok():
            raise
    finally:
        print(json.dumps(node.report()), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
