"""Scripted runs of the lock-step graph: the same inputs every time, for tests and benchmarks.

A run is sim_bridge + torque_controller + the recorder (the demo's graph without
primitive_server, :func:`primitive_wbc.demo.experiment_specs`) and a reference motion
published by the caller on ``/reference_trajectory`` with an absolute start time. The world is
held (``/sim_bridge/pause``) until the controller has matched the trajectory's publisher, so
the motion is delivered long before sim time reaches its start: with the stamped lock-step
(:mod:`sim_bridge_pkg.sim_bridge_node`) such a run is a function of its inputs, whatever the
machine's load.

Also: :func:`busy_load` (processes that keep every CPU busy) and :func:`stray_publisher` (a
peer on the graph's domain sending valid-looking ``/joint_commands``), the disturbances of
``bench_loop_integrity``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from primitive_wbc import topics
from primitive_wbc.bringup import Graph

#: s of sim time at which the scripted reach starts
REACH_START_S = 0.5


def scripted_graph(
    bag_dir: Path,
    name: str,
    mode: str = "consistent",
    extra_mass: float = 0.0,
    layout: str = "composed",
    foreign_commands: bool = False,
    **kwargs,
) -> Graph:
    """The demo's graph of one run without primitive_server, world held after start-up
    (:func:`run_scripted` releases it); ``layout`` of the lock-step pair as
    :func:`primitive_wbc.bringup.default_specs`. ``foreign_commands``: the composed loop
    also takes ``/joint_commands`` from DDS (``primitive_wbc_loop --foreign-commands``), so
    a peer's commands reach its bridge, are counted and ignored, as with separate processes."""
    from dataclasses import replace

    from primitive_wbc.bringup import LOOP
    from primitive_wbc.demo import experiment_specs

    specs = [
        s
        for s in experiment_specs(Path(bag_dir), name, mode, extra_mass, layout)
        if s.name != "primitive_server"
    ]
    if foreign_commands:
        specs = [
            replace(s, command=(s.command[0], "--foreign-commands", *s.command[1:]))
            if s.name == LOOP
            else s
            for s in specs
        ]
    kwargs.setdefault("ready_timeout", 120)
    return Graph(specs=specs, bag_dir=bag_dir, bag_name=name, release=False, **kwargs)


def reach_trajectory(start_s: float = REACH_START_S):
    """The scripted reach of :func:`wbc_controller_pkg.scenarios.wall_reach` (the same the
    in-process scenarios run) as a JointTrajectory starting at sim time ``start_s``."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from wbc_controller_pkg.scenarios import make_world, wall_reach

    world = make_world()
    try:
        world.reset()
        q0 = world.state().q
        traj = wall_reach(world.pin_model, q0, world.config.wall.x)
    finally:
        world.close()
    msg = JointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(start_s * 1e9)), 10**9)
    msg.joint_names = list(traj.names)
    for k, tk in enumerate(traj.times):
        pt = JointTrajectoryPoint()
        pt.positions = traj.positions[k].tolist()
        pt.velocities = traj.velocities[k].tolist()
        pt.accelerations = traj.accelerations[k].tolist()
        sec = int(tk)
        pt.time_from_start = Duration(sec=sec, nanosec=int(round((tk - sec) * 1e9)))
        msg.points.append(pt)
    return msg


def run_scripted(
    graph: Graph,
    sim_s: float,
    trajectory=None,
    wall_timeout: float | None = None,
    on_release=None,
):
    """With ``graph`` up and held: publish ``trajectory`` (latched), wait until the controller
    has matched it, release the world (then call ``on_release()`` if given) and wait until
    sim time ``sim_s`` (s).

    Returns the wall time (s) from the release to ``sim_s``.

    Raises
    ------
    TimeoutError
        Sim time did not reach ``sim_s`` within ``wall_timeout`` s (default 20 sim_s + 60).
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from primitive_wbc.node_utils import LATCHED_QOS

    ctx = Context()
    rclpy.init(context=ctx, domain_id=graph.domain_id)
    node = rclpy.create_node("scripted_run", context=ctx)
    try:
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        if trajectory is not None:
            from trajectory_msgs.msg import JointTrajectory

            pub = node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS)
            pub.publish(trajectory)
            deadline = time.monotonic() + 60.0
            while not any(
                i.node_name == "torque_controller"
                for i in node.get_subscriptions_info_by_topic(topics.REFERENCE_TRAJECTORY)
            ):
                if time.monotonic() > deadline:
                    raise TimeoutError("torque_controller never subscribed the trajectory")
                executor.spin_once(timeout_sec=0.05)
            executor.spin_once(timeout_sec=0.2)  # the latched sample goes out
        now = [0.0]

        def on_clock(msg: Clock) -> None:
            now[0] = msg.clock.sec + 1e-9 * msg.clock.nanosec

        node.create_subscription(Clock, topics.CLOCK, on_clock, 10)
        t0 = time.monotonic()
        graph.release_world()
        if on_release is not None:
            on_release()
        limit = 20.0 * sim_s + 60.0 if wall_timeout is None else wall_timeout
        while now[0] < sim_s:
            if time.monotonic() - t0 > limit:
                raise TimeoutError(f"sim time {now[0]:.2f} s of {sim_s} s after {limit:.0f} s")
            executor.spin_once(timeout_sec=0.05)
            graph.check_alive()
        return time.monotonic() - t0
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@contextmanager
def busy_load(n: int | None = None):
    """``n`` processes (default: one per CPU) that spin a busy loop until the block ends."""
    if n is None:
        n = os.cpu_count() or 2
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait()


def seated_robot_state(stamp_sec: int = 0):
    """A well-formed ``/robot_state`` of the seated posture at rest (every G1 joint by name,
    the pelvis at its start pose, zero wrenches on the controller's configured contacts),
    stamped ``stamp_sec`` s: what a peer that fakes the robot's state would send."""
    from geometry_msgs.msg import Wrench

    from primitive_wbc import robot
    from primitive_wbc.params import load_params
    from primitive_wbc_interfaces.msg import RobotState

    names = robot.joint_names(robot.load_pinocchio_model())
    msg = RobotState()
    msg.header.stamp.sec = int(stamp_sec)
    msg.joint_state.name = list(names)
    msg.joint_state.position = [float(robot.SEATED_POSTURE.get(n, 0.0)) for n in names]
    msg.joint_state.velocity = [0.0] * len(names)
    msg.joint_state.effort = [0.0] * len(names)
    msg.base.pose.pose.position.z = 0.4708  # m
    msg.base.pose.pose.orientation.w = 1.0
    links = load_params("torque_controller")["contacts"]["names"]
    msg.contacts.names = list(links)
    msg.contacts.wrenches = [Wrench() for _ in links]
    return msg


def stray_publisher(graph: Graph, count: int = 1000, rate_hz: float = 500.0) -> subprocess.Popen:
    """Start a peer on ``graph``'s domain that publishes ``count`` valid-looking
    ``/joint_commands`` (every joint by name, small finite efforts) at ``rate_hz``, stamped as
    a naive peer would: zero (``ros2 topic pub``'s default) or its wall clock, alternately.

    It starts once every subscriber of the graph's ``/joint_commands`` has matched it (the
    bridge, if it takes DDS commands: separate, or composed with ``--foreign-commands``; the
    recorder, if recording and not in the loop's process): under load discovery takes
    seconds, and the commands sent before a subscription matched never reach it."""
    from primitive_wbc.bringup import LOOP, RECORDER

    names = {s.name: s for s in graph.specs}
    loop = names[LOOP].command if LOOP in names else ()
    bridge = "sim_bridge" in names or "--foreign-commands" in loop
    # a recorder in the loop's process subscribes to none: the loop's bridge hands it the
    # foreign commands it hears (primitive_wbc.composed)
    subscribers = (RECORDER in names) + bridge
    return subprocess.Popen(
        [sys.executable, "-m", "primitive_wbc.graph_runs", "--stray", str(count), str(rate_hz)]
        + [str(subscribers)],
        env=graph.env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def _stray_main(count: int, rate_hz: float, subscribers: int = 1) -> int:
    import numpy as np
    import rclpy
    from sensor_msgs.msg import JointState

    from primitive_wbc import robot
    from primitive_wbc.node_utils import STREAM_QOS

    rclpy.init()
    node = rclpy.create_node("stray_publisher")
    pub = node.create_publisher(JointState, topics.JOINT_COMMAND, STREAM_QOS)
    deadline = time.monotonic() + 60.0
    while pub.get_subscription_count() < subscribers and time.monotonic() < deadline:
        time.sleep(0.05)
    names = robot.joint_names(robot.load_pinocchio_model())
    rng = np.random.default_rng(0)
    period = 1.0 / rate_hz
    t_next = time.monotonic()
    for k in range(count):
        msg = JointState()
        msg.name = list(names)
        msg.effort = rng.uniform(-5.0, 5.0, len(names)).tolist()  # N m
        if k % 2:
            msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        t_next += period
        time.sleep(max(t_next - time.monotonic(), 0.0))
    time.sleep(0.5)  # reliable: let the last ones go out
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--stray", nargs="+", metavar="COUNT RATE_HZ [SUBSCRIBERS]", required=True)
    opts = parser.parse_args()
    if not 2 <= len(opts.stray) <= 3:
        parser.error("--stray takes COUNT RATE_HZ [SUBSCRIBERS]")
    count, rate = int(opts.stray[0]), float(opts.stray[1])
    sys.exit(_stray_main(count, rate, *(int(x) for x in opts.stray[2:])))
