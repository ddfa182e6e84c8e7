"""Issue 3's closed loop across processes: sim_bridge and torque_controller as separate
processes (lock-step, real rclpy, the bring-up's Graph), every run recorded and read back
from its bag with the independent ``mcap`` reader.

- The seated G1 holds its posture for 10 s of sim time in each mode.
- The scripted reach of :func:`wbc_controller_pkg.scenarios.wall_reach` (published on
  ``/reference_trajectory``, as a primitive's motion would be) with the 10 N desired hand
  force: the consistent controller holds it; with the torso 3 kg heavier in the simulation
  only, still within 0.5 %.

The same scenarios run in-process in test_wbc_closed_loop.py and bench_wall_contact.py.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from primitive_wbc import topics
from primitive_wbc.bringup import Graph

pytest.importorskip("pybullet")

HOLD_S = 10.0  # s of sim time, posture hold
REACH_S = 7.5  # s of sim time, the scripted reach and press (as scenarios.run_wall_contact)
REACH_START_S = 0.5  # s


def _graph(tmp_path, name: str, mode: str, extra_mass: float = 0.0) -> Graph:
    """The demo's graph of one run, without primitive_server (the test sends the motion)."""
    from primitive_wbc.demo import experiment_specs

    specs = [
        s
        for s in experiment_specs(tmp_path / "bags", name, mode, extra_mass)
        if s.name != "primitive_server"
    ]
    return Graph(
        specs=specs,
        bag_dir=tmp_path / "bags",
        bag_name=name,
        log_dir=tmp_path / f"logs_{name}",
        ready_timeout=120,
    )


def _run(graph: Graph, sim_s: float, trajectory=None) -> None:
    """With the graph up: publish ``trajectory`` (latched), wait until sim time ``sim_s``."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from primitive_wbc.node_utils import LATCHED_QOS

    ctx = Context()
    rclpy.init(context=ctx, domain_id=graph.domain_id)
    node = rclpy.create_node("wbc_graph_test", context=ctx)
    try:
        if trajectory is not None:
            from trajectory_msgs.msg import JointTrajectory

            pub = node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS)
            pub.publish(trajectory)
        now = [0.0]

        def on_clock(msg: Clock) -> None:
            now[0] = msg.clock.sec + 1e-9 * msg.clock.nanosec

        node.create_subscription(Clock, topics.CLOCK, on_clock, 10)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + 20.0 * sim_s + 60.0
        while now[0] < sim_s:
            assert time.monotonic() < deadline, f"sim time {now[0]:.2f} s of {sim_s} s"
            executor.spin_once(timeout_sec=0.05)
            graph.check_alive()
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _robot_states(bag) -> tuple[np.ndarray, np.ndarray]:
    """(t (K,), q (K, 36)) of every step in the bag, from :func:`primitive_wbc.report.read_run`."""
    from primitive_wbc.report import read_run

    trace = read_run(bag)
    keep = np.r_[True, np.diff(trace.t) > 0]  # the idle re-publications repeat a state
    return trace.t[keep], trace.q[keep]


def _diagnostics_fallbacks(bag) -> int:
    from mcap_ros2.reader import read_ros2_messages

    last = 0
    for m in read_ros2_messages(
        str(next(bag.glob("*.mcap"))), topics=[topics.CONTROLLER_DIAGNOSTICS]
    ):
        last = m.ros_msg.fallbacks
    return last


@pytest.mark.parametrize("mode", ["consistent", "paper", "pd"])
def test_seated_posture_held_10_s_across_processes(tmp_path, mode):
    from wbc_controller_pkg.scenarios import _tilt

    graph = _graph(tmp_path, f"hold_{mode}", mode)
    with graph:
        _run(graph, HOLD_S)
    t, q = _robot_states(graph.bag_path)
    assert t[-1] >= HOLD_S - 0.01
    assert np.allclose(np.diff(t), 1e-3)  # every 1 ms step recorded
    q0, qe = q[0], q[-1]
    second_half = q[t >= t[-1] / 2]
    assert np.linalg.norm(qe[:3] - q0[:3]) < 0.02  # m, base drift
    assert _tilt(q0, qe) < 0.1  # rad
    assert np.abs(second_half[:, 7:] - q0[7:]).max() < 0.35  # rad, as in-process
    assert _diagnostics_fallbacks(graph.bag_path) == 0


def _reach_trajectory():
    """The in-process scenario's scripted reach as a JointTrajectory starting at 0.5 s."""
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
    msg.header.stamp.sec, msg.header.stamp.nanosec = 0, int(REACH_START_S * 1e9)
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


@pytest.mark.parametrize("extra_mass", [0.0, 3.0])
def test_consistent_holds_10_N_on_the_wall_across_processes(tmp_path, extra_mass):
    from primitive_wbc.contact_stats import contact_statistics
    from primitive_wbc.report import read_run

    name = f"reach_{extra_mass:g}kg"
    graph = _graph(tmp_path, name, "consistent", extra_mass)
    with graph:
        _run(graph, REACH_S, _reach_trajectory())
    trace = read_run(graph.bag_path)
    stats = contact_statistics(trace.t, trace.force_wall, 10.0)
    print(name, {k: stats[k] for k in stats if k.startswith(("force", "first"))})  # pytest -s
    assert stats["contact"], "the hand never touched the wall"
    assert _diagnostics_fallbacks(graph.bag_path) == 0
    if extra_mass == 0.0:
        assert stats["force_mean_error_pct"] < 0.1, stats
        assert stats["force_std_pct"] < 1.0, stats
        assert stats["first_contact_peak_ratio"] < 2.0, stats
    else:  # the model is 3 kg wrong: the closed force loop holds it
        assert stats["force_mean_error_pct"] < 0.5, stats
