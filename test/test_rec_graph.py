"""Recording a real lock-step graph: bring-up of the recorder, the real sim_bridge and the sim
bridge's echo PD controller (standing in for torque_controller), a few seconds, clean stop.

The bag must be consistent with lock-step physics: every topic sim_bridge publishes per step
has the same count, each recorded ``/joint_commands`` advanced the world by exactly 1 ms, and
the latched ``/robot_description`` is there once.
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
    specs = [s for s in default_specs(tmp_path, "lockstep") if s.name in (RECORDER, "sim_bridge")]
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
    per_step = {t: counts[t] for t in sim_topics}
    assert len(set(per_step.values())) == 1, per_step  # nothing lost on any topic
    assert counts[topics.ROBOT_DESCRIPTION] == 1
    _, mcap_path = resolve_bag(graph.bag_path)
    clock = [
        m.ros_msg.clock.sec * 10**9 + m.ros_msg.clock.nanosec
        for m in read_ros2_messages(str(mcap_path), topics=[topics.CLOCK])
    ]
    steps = np.diff(clock)
    assert set(np.unique(steps)) <= {0, 1_000_000}  # 1 ms per step; 0 = idle re-publication
    n_commands = counts[topics.JOINT_COMMAND]
    assert n_commands > 300  # the ping-pong ran
    # each command recorded stepped the world once (one may be in flight at the stop)
    assert clock[-1] // 1_000_000 in (n_commands, n_commands + 1)
