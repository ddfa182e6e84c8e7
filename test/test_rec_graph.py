"""Recording a real lock-step graph: bring-up of the recorder, the real sim_bridge and the sim
bridge's echo PD controller (standing in for torque_controller), a few seconds, clean stop.

The bag must be consistent with lock-step physics: every topic sim_bridge publishes per step
holds every step, every step of the world has its recorded ``/joint_commands``, ``/clock``
advances by exactly 1 ms per step, and the latched ``/robot_description`` is there once.
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages

from primitive_wbc import topics
from primitive_wbc.bringup import RECORDER, Graph, NodeSpec, default_specs
from primitive_wbc.recording import read_summary, resolve_bag

pytest.importorskip("sim_bridge_pkg.sim_bridge_node")


def test_lockstep_graph_recording(tmp_path):
    specs = default_specs(tmp_path, "lockstep", layout="separate")
    specs = [s for s in specs if s.name in (RECORDER, "sim_bridge")]
    sim_topics = specs[1].publishers
    specs.append(
        NodeSpec(
            "echo_controller",
            (sys.executable, "-m", "sim_bridge_pkg.echo_controller", "--count", "0"),
            publishers=(topics.JOINT_COMMAND,),
            recorded=(topics.JOINT_COMMAND,),
        )
    )
    graph = Graph(specs=specs, bag_dir=tmp_path, bag_name="lockstep", log_dir=tmp_path / "logs")
    with graph:
        time.sleep(3.0)
        procs = {p.spec.name: p.popen for p in graph.procs}
    assert {name: p.returncode for name, p in procs.items()} == {
        RECORDER: 0,
        "sim_bridge": 0,
        "echo_controller": 0,
    }, (tmp_path / "logs" / "sim_bridge.log").read_text()[-2000:]
    counts = read_summary(graph.bag_path).counts()
    assert counts[topics.ROBOT_DESCRIPTION] == 1
    _, mcap_path = resolve_bag(graph.bag_path)
    # Nothing lost on any topic: each topic sim_bridge publishes per step holds every step
    # (distinct sim stamps > 0; idle re-publications repeat a stamp, and how many of those
    # before the recorder matched each topic varies).
    stamps: dict[str, set[int]] = {t: set() for t in sim_topics}
    for m in read_ros2_messages(str(mcap_path), topics=list(sim_topics)):
        s = m.ros_msg.clock if m.channel.topic == topics.CLOCK else m.ros_msg.header.stamp
        if s.sec or s.nanosec:
            stamps[m.channel.topic].add(s.sec * 10**9 + s.nanosec)
    per_step = {t: len(v) for t, v in stamps.items()}
    # /robot_state every step; /clock and the standard topics every 10th (and when idle)
    steps_seen = stamps[topics.ROBOT_STATE]
    tenth = {s for s in steps_seen if s % 10_000_000 == 0}
    for t in (topics.CLOCK, topics.JOINT_STATES, topics.BASE_STATE):
        assert tenth <= stamps[t] <= steps_seen, (t, per_step)
    assert all(counts[t] >= per_step[t] for t in sim_topics)
    # each step once, 1 ms apart (stamps from 1 ms on; 0 = the start)
    assert sorted(steps_seen) == [k * 1_000_000 for k in range(1, len(steps_seen) + 1)]
    # the bag's log times are sim time: each /robot_state is stamped with its own stamp
    exact = total = 0
    for m in read_ros2_messages(str(mcap_path), topics=[topics.ROBOT_STATE]):
        s = m.ros_msg.header.stamp
        exact += m.log_time_ns == s.sec * 10**9 + s.nanosec
        total += 1
    assert exact == total
    clock = [
        m.ros_msg.clock.sec * 10**9 + m.ros_msg.clock.nanosec
        for m in read_ros2_messages(str(mcap_path), topics=[topics.CLOCK])
    ]
    # in order; every 10th step (checked above) plus the steps the world idled at
    assert np.all(np.diff(clock) >= 0)
    off_tenth = [c for c in clock if c % 10_000_000]
    assert len(off_tenth) <= len(clock) // 2, off_tenth[:20]
    n_commands = counts[topics.JOINT_COMMAND]
    steps = len(steps_seen)
    assert steps > 300  # the ping-pong ran
    # Every command that stepped the world is in the bag: one answering each state, the
    # state's stamp on it. The bring-up holds the world paused until the controller's
    # commands reach the recorder; the answers to sim_bridge's idle re-publications meanwhile
    # (~10 per s of wall time, as many as the pause lasted: a loaded machine starts slowly)
    # repeat a stamp already answered and stepped nothing.
    command_stamps = [
        m.ros_msg.header.stamp.sec * 10**9 + m.ros_msg.header.stamp.nanosec
        for m in read_ros2_messages(str(mcap_path), topics=[topics.JOINT_COMMAND])
    ]
    assert len(command_stamps) == n_commands
    answered = set(command_stamps)
    # states 0 .. steps-1 ms stepped the world; the last state may be unanswered at the stop
    assert {k * 1_000_000 for k in range(steps)} <= answered, sorted(answered)[:10]
    assert answered <= {k * 1_000_000 for k in range(steps + 1)}, sorted(answered)[-10:]
