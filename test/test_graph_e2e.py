"""The whole graph end to end: bring-up of the four processes, one goal by service call,
its execution in lock-step, the bag read back by the independent mcap reader, and a replay
that reproduces the recorded joint states."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from primitive_wbc import topics
from primitive_wbc.bringup import Graph, default_specs
from primitive_wbc.recording import read_summary

rclpy = pytest.importorskip("rclpy")

PY = sys.executable
N_REPLAY = 300

# Receives the first N /joint_states of a replay and prints their positions as JSON.
SUBSCRIBER = textwrap.dedent(
    """
    import json, sys, time
    import rclpy
    from sensor_msgs.msg import JointState
    n = int(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("e2e_replay_sub")
    got = []
    node.create_subscription(JointState, "/joint_states",
                             lambda m: got.append([m.header.stamp.sec, m.header.stamp.nanosec,
                                                   list(m.position)]), 1000)
    print("ready", flush=True)
    deadline = time.monotonic() + 300  # the replay's start-up alone takes >60 s when loaded
    while len(got) < n and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.01)
    print(json.dumps(got[:n]), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    """
)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One goal executed on the whole graph; returns the bag and the server's answer."""
    from motion_primitive_pkg.library import default_library
    from primitive_wbc.goal_cli import (
        call_service,
        follow_execution,
        trajectory_duration_s,
        trajectory_start_s,
    )
    from primitive_wbc_interfaces.msg import Goal
    from primitive_wbc_interfaces.srv import Synthesize

    default_library()  # built (or loaded) here, not inside the server's start-up timeout
    tmp = tmp_path_factory.mktemp("e2e")
    specs = default_specs(tmp / "bags", "e2e")
    graph = Graph(
        specs=specs,
        bag_dir=tmp / "bags",
        bag_name="e2e",
        domain_id=int(os.environ["ROS_DOMAIN_ID"]),
        log_dir=tmp / "logs",
    )
    with graph:
        rclpy.init()
        node = rclpy.create_node("e2e_client")
        try:
            req = Synthesize.Request(primitive="touch_right_hand", duration=0.6)
            req.goals = [Goal(frame=-1, joint_names=["right_elbow_joint"], positions=[0.9])]
            response = call_service(node, Synthesize, topics.SYNTHESIZE, req, 60.0)
            assert response.success, response.message
            duration = trajectory_duration_s(response.trajectory)
            start = trajectory_start_s(response.trajectory)
            assert start is not None  # primitive_server stamps its start (trajectory_lead)
            assert follow_execution(node, duration, 60.0, progress=lambda s: None, start_s=start)
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return graph.bag_path, response


def test_bag_has_every_topic_of_the_run_with_consistent_counts(run):
    from mcap_ros2.reader import read_ros2_messages

    from primitive_wbc.recording import read_metadata

    bag, response = run
    meta = read_metadata(bag)
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]
    }
    expected = {
        topics.CLOCK,
        topics.JOINT_STATES,
        topics.BASE_STATE,
        topics.JOINT_COMMAND,
        topics.ROBOT_DESCRIPTION,
        topics.REFERENCE_TRAJECTORY,
        topics.CONTROLLER_DIAGNOSTICS,
        topics.SYNTHESIZE + "/_service_event",
        topics.ROBOT_STATE,
    }
    assert expected <= set(counts), expected - set(counts)
    # the independent reader finds exactly the counts metadata.yaml states
    wanted = [t for t in expected if not t.endswith("_service_event")]  # see test_rec_*
    read = dict.fromkeys(wanted, 0)
    stamps, standard = set(), set()
    trajectory = None
    for m in read_ros2_messages(str(next(bag.glob("*.mcap"))), topics=wanted):
        read[m.channel.topic] += 1
        if m.channel.topic in (topics.ROBOT_STATE, topics.JOINT_STATES):
            s = m.ros_msg.header.stamp
            ns = s.sec * 10**9 + s.nanosec
            (stamps if m.channel.topic == topics.ROBOT_STATE else standard).add(ns)
        if m.channel.topic == topics.REFERENCE_TRAJECTORY:
            trajectory = m.ros_msg
    assert read == {t: counts[t] for t in wanted}
    # one robot state per 1 ms step, each step once (the idle re-publications repeat a stamp)
    steps = sorted(stamps)
    assert len(steps) > 500
    assert np.allclose(np.diff(steps), 1_000_000)
    # the standard /joint_states every 10th step (config/sim_bridge.yaml), and when idle
    assert {s for s in steps if s % 10_000_000 == 0} <= standard <= set(steps)
    assert counts[topics.CLOCK] >= len(steps) // 10  # /clock every 10th step
    assert counts[topics.SYNTHESIZE + "/_service_event"] >= 2  # request and response
    # the executed trajectory is the one the server answered
    assert trajectory is not None
    assert len(trajectory.points) == len(response.trajectory.points)
    assert list(trajectory.points[-1].positions) == pytest.approx(
        list(response.trajectory.points[-1].positions)
    )


def test_replay_reproduces_the_recorded_joint_states(run, tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    bag, _ = run
    recorded = []
    for m in read_ros2_messages(str(next(bag.glob("*.mcap"))), topics=[topics.JOINT_STATES]):
        s = m.ros_msg.header.stamp
        recorded.append([s.sec, s.nanosec, list(m.ros_msg.position)])
        if len(recorded) == N_REPLAY:
            break
    script = tmp_path / "sub.py"
    script.write_text(SUBSCRIBER)
    sub = subprocess.Popen(
        [PY, str(script), str(N_REPLAY)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert sub.stdout.readline().strip() == "ready"
        replay = subprocess.run(
            [PY, "-m", "primitive_wbc.replay", str(bag), "--wait-subscribers", "20"]
            + ["--topics", topics.CLOCK, topics.JOINT_STATES, "--rate", "5"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert replay.returncode == 0, replay.stderr[-3000:]
        out, _ = sub.communicate(timeout=330)
    finally:
        sub.kill()
    got = json.loads(out.strip().splitlines()[-1])
    assert got == recorded


def test_report_reads_the_recorded_run(run):
    from primitive_wbc import robot
    from primitive_wbc.report import read_run

    bag, _ = run
    counts = read_summary(bag).counts()
    trace = read_run(bag)
    # one sample per recorded /robot_state; the hand force in the wall frame, finite
    assert len(trace.t) == counts[topics.ROBOT_STATE] > 500
    assert trace.force_wall.shape == (len(trace.t), 3) and np.isfinite(trace.force_wall).all()
    assert trace.q.shape == (len(trace.t), 36)  # base pose and 29 joints
    assert trace.joint_names == robot.joint_names(robot.load_pinocchio_model())
    assert np.all(np.diff(trace.t) >= 0)
