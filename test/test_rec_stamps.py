"""Implausible header stamps do not become the bag's sim time (issue 10).

The recorder takes ``/robot_state`` header stamps as sim time between two ``/clock``
messages (``stamp_topics``); a stray publisher's stamp of 1e8 s made a bag claim a
duration of 117 901 063 s. Now a stamp counts only if it is at most ``stamp_max_ahead`` s
after the latest ``/clock`` and not before the topic's last one
(:class:`primitive_wbc.recording.SimClock`); the core is tested here, then the real recorder
process beside a publisher of ``/clock``, ``/robot_state`` and a stray ``/robot_state``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from mcap_ros2.reader import read_ros2_messages

from primitive_wbc.recording import SimClock, read_summary, resolve_bag

PY = sys.executable
MS = 1_000_000  # ns
N_STEPS = 300
BOGUS_NS = 100_000_000 * 1_000_000_000  # 1e8 s


# ---- the core -----------------------------------------------------------------------------
def test_stamps_advance_sim_time_between_clocks():
    sim = SimClock(max_ahead_ns=1000 * MS)
    assert sim.stamp("/s", 1 * MS)  # before the first /clock: up to max_ahead after 0
    assert sim.now_ns == 1 * MS
    sim.clock(10 * MS)
    assert sim.stamp("/s", 2 * MS) and sim.now_ns == 2 * MS  # a burst of /clock came first
    assert sim.stamp("/s", 11 * MS) and sim.now_ns == 11 * MS
    assert sim.rejected == {}


def test_implausible_stamps_keep_the_current_sim_time():
    sim = SimClock(max_ahead_ns=1000 * MS)
    sim.clock(10 * MS)
    assert sim.stamp("/s", 12 * MS)
    assert not sim.stamp("/s", BOGUS_NS)  # far ahead of /clock
    assert not sim.stamp("/s", 10 * MS + 1001 * MS)  # just beyond the bound
    assert not sim.stamp("/s", 0)  # before the topic's last stamp (a stray default stamp)
    assert not sim.stamp("/s", None)  # unreadable
    assert sim.now_ns == 12 * MS
    assert sim.rejected == {"/s": 4}
    assert sim.stamp("/s", 10 * MS + 1000 * MS)  # the bound itself is accepted
    assert sim.stamp("/other", 5 * MS)  # monotone per topic


def test_clock_going_back_starts_the_stamps_over():
    sim = SimClock(max_ahead_ns=1000 * MS)
    sim.clock(5000 * MS)
    assert sim.stamp("/s", 5001 * MS)
    sim.clock(0)  # /sim/reset
    assert sim.now_ns == 0
    assert sim.stamp("/s", 1 * MS) and sim.now_ns == 1 * MS
    with pytest.raises(ValueError, match="> 0"):
        SimClock(0)


# ---- the real recorder --------------------------------------------------------------------
# Steps of 1 ms: /clock every 10th step (as sim_bridge), /robot_state every step; a stray
# publisher sends a /robot_state stamped 1e8 s at step 100 and one stamped 0 at step 200.
PUBLISHER = textwrap.dedent(
    """
    import json, sys, time
    import rclpy
    from rclpy.duration import Duration
    from rosgraph_msgs.msg import Clock
    from primitive_wbc.node_utils import STREAM_QOS
    from primitive_wbc_interfaces.msg import RobotState

    n, bogus_ns = int(sys.argv[1]), int(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("stamp_test_pub")
    stray_node = rclpy.create_node("stray_publisher")
    clock = node.create_publisher(Clock, "/clock", STREAM_QOS)
    state = node.create_publisher(RobotState, "/robot_state", STREAM_QOS)
    stray = stray_node.create_publisher(RobotState, "/robot_state", STREAM_QOS)
    pubs = (clock, state, stray)
    deadline = time.monotonic() + 30
    while not all(p.get_subscription_count() for p in pubs) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if not all(p.get_subscription_count() for p in pubs):
        sys.exit("recorder did not subscribe")
    time.sleep(0.5)  # the recorder's discovery matched the stray writer too

    def robot_state(t_ns):
        m = RobotState()
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
        return m

    t0 = time.perf_counter()
    for k in range(1, n + 1):
        t_ns = k * 1_000_000
        if k % 10 == 0:
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(t_ns, 1_000_000_000)
            clock.publish(c)
        state.publish(robot_state(t_ns))
        if k == 100:
            stray.publish(robot_state(bogus_ns))
        if k == 200:
            stray.publish(robot_state(0))
        while time.perf_counter() < t0 + k * 1e-3:
            pass
    for p in pubs:
        p.wait_for_all_acked(Duration(seconds=10))
    print(json.dumps({"steps": n}), flush=True)
    """
)


def test_stray_stamp_does_not_stretch_the_bag(tmp_path: Path):
    bag = tmp_path / "bags" / "stamps"
    recorder = subprocess.Popen(
        [PY, "-m", "primitive_wbc.recorder_node", "--ros-args"]
        + ["-p", f"bag_dir:={bag.parent}", "-p", "bag_name:=stamps"]
        + ["-p", "include:=^/(clock|robot_state)$"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    script = tmp_path / "publisher.py"
    script.write_text(PUBLISHER)
    try:
        pub = subprocess.run(
            [PY, str(script), str(N_STEPS), str(BOGUS_NS)],
            capture_output=True,
            text=True,
            timeout=90,
        )
        assert pub.returncode == 0, pub.stderr[-3000:]
    finally:
        recorder.send_signal(signal.SIGINT)
        _, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err[-3000:]
    assert json.loads(pub.stdout.strip().splitlines()[-1]) == {"steps": N_STEPS}

    # every message is recorded, the stray ones too
    assert read_summary(bag).counts() == {"/clock": N_STEPS // 10, "/robot_state": N_STEPS + 2}
    # the bag's time range is the run's sim time: 1 ms (or 0) .. N ms, not 1e8 s
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    start = info["starting_time"]["nanoseconds_since_epoch"]
    assert start in (0, 1 * MS)
    assert start + info["duration"]["nanoseconds"] == N_STEPS * MS
    # the real states at their own stamps, the stray ones at the sim time they came in
    _, mcap_path = resolve_bag(bag)
    exact, stray = 0, []
    for m in read_ros2_messages(str(mcap_path), topics=["/robot_state"]):
        s = m.ros_msg.header.stamp
        t_ns = s.sec * 1_000_000_000 + s.nanosec
        if t_ns in (0, BOGUS_NS):
            stray.append(m.log_time_ns)
        else:
            exact += m.log_time_ns == t_ns
    assert exact == N_STEPS
    assert len(stray) == 2 and all(0 <= t <= N_STEPS * MS for t in stray), stray
    # said once when it happened, counted at the close
    assert err.count("is no plausible sim time") == 1, err[-3000:]
    assert "header stamp 100000000.000 s is no plausible sim time" in err
    assert "/robot_state: 2 header stamps were no plausible sim time" in err
