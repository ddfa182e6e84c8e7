"""Node test of ``primitive_wbc_loop`` (sim_bridge and torque_controller in one process, the
lock-step handoff a direct call, :mod:`primitive_wbc.composed`) on a real rclpy graph.

Seen from outside, the process is the two nodes: ``/robot_state`` steps by 1 ms with delay 0,
each ``/joint_commands`` carries the stamp of the state it answers, a foreign command for the
current state steps nothing (with ``--foreign-commands`` it is counted and ignored: our
controller answered first), pause, reset and the controller's run-time parameters work, and
SIGINT stops it cleanly.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from primitive_wbc import robot, topics
from primitive_wbc.bringup import executable
from primitive_wbc.node_utils import STREAM_QOS
from primitive_wbc.params import config_dir
from primitive_wbc.ros_env import isolated_ros_env, stop_process
from primitive_wbc_interfaces.msg import RobotState

pytest.importorskip("pybullet")

MS = 1_000_000  # ns


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class Client(Node):
    def __init__(self) -> None:
        super().__init__("composed_client")
        self.states: list[RobotState] = []
        self.commands: list[int] = []  # stamps (ns)
        self.create_subscription(RobotState, topics.ROBOT_STATE, self.states.append, STREAM_QOS)
        self.create_subscription(
            JointState,
            topics.JOINT_COMMAND,
            lambda m: self.commands.append(_ns(m.header.stamp)),
            STREAM_QOS,
        )
        self.pub = self.create_publisher(JointState, topics.JOINT_COMMAND, STREAM_QOS)

    def spin_until(self, cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            rclpy.spin_once(self, timeout_sec=0.02)
            if cond():
                return True
        return False

    def call(self, srv_type, name: str, request, timeout: float = 20.0):
        client = self.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), name
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), name
        return future.result()


def _start(
    tmp_path, *extra: str, nodes=("sim_bridge", "torque_controller")
) -> tuple[subprocess.Popen, object]:
    """``primitive_wbc_loop`` paused, with the params files of ``nodes``; ``extra``: its
    options (``--x``) and ROS arguments (the rest)."""
    config = config_dir()
    command = [
        executable("primitive_wbc_loop"),
        *[x for x in extra if x.startswith("--")],
        "--ros-args",
        *[x for n in nodes for x in ("--params-file", str(config / f"{n}.yaml"))],
        "-p",
        "sim_bridge:start_paused:=true",
        *[x for x in extra if not x.startswith("--")],
    ]
    log = open(tmp_path / "loop.log", "w")  # noqa: SIM115 (closed by the caller)
    proc = subprocess.Popen(command, env=isolated_ros_env(), stdout=log, stderr=subprocess.STDOUT)
    return proc, log


def _tail(log, n: int = 3000) -> str:
    """The last ``n`` characters of the loop's log so far (all of it for 0); ``log``: its
    path or the file the loop writes."""
    return (log if isinstance(log, Path) else Path(log.name)).read_text()[-n:]


def _close(node, proc, log) -> None:
    """The test's client and context down, the loop stopped if still running."""
    node.destroy_node()
    rclpy.try_shutdown()
    if proc.poll() is None:
        stop_process(proc)
    log.close()


@pytest.fixture(params=[False, True], ids=["default", "foreign_commands"])
def loop(tmp_path, request):
    proc, log = _start(tmp_path, *(["--foreign-commands"] if request.param else []))
    rclpy.init()
    node = Client()
    try:
        yield proc, node, tmp_path / "loop.log", request.param
    finally:
        _close(node, proc, log)


def test_composed_loop_is_the_two_nodes_seen_from_outside(loop):
    proc, node, log, foreign = loop
    assert node.spin_until(lambda: node.states, 60.0), _tail(log)
    # paused from the start: only the initial state, re-published while it waits
    assert {_ns(s.header.stamp) for s in node.states} == {0}
    # a foreign command answering the current state: our controller answered it already
    names = robot.joint_names(robot.load_pinocchio_model())
    for _ in range(3):
        node.pub.publish(JointState(name=list(names), effort=[0.0] * len(names)))
    counted = 3 if foreign else 0
    n = len(node.states)
    assert node.spin_until(lambda: len(node.states) > n + 2, 10.0)  # re-published, 0.1 s each
    assert node.spin_until(lambda: node.states[-1].loop.ignored_commands >= counted, 10.0)
    assert node.states[-1].loop.ignored_commands == counted
    assert {_ns(s.header.stamp) for s in node.states} == {0}  # it stepped nothing

    assert node.call(SetBool, topics.SIM_PAUSE, SetBool.Request(data=False)).success
    assert node.spin_until(lambda: _ns(node.states[-1].header.stamp) >= 300 * MS, 60.0)
    moving = [s for s in node.states if _ns(s.header.stamp) > 0]
    stamps = [_ns(s.header.stamp) for s in moving]
    assert stamps == list(range(MS, stamps[-1] + 1, MS))  # every 1 ms step, once
    for s in moving:  # the step applied the answer to the state before it
        assert s.loop.delay_steps == 0
        assert _ns(s.loop.command_stamp) == _ns(s.header.stamp) - MS
    assert node.spin_until(lambda: max(node.commands) >= stamps[-1] - 10 * MS, 10.0)
    assert set(range(0, stamps[-1] - 10 * MS, MS)) <= set(node.commands)

    # the controller's run-time parameters: mode yes, a start-up parameter no
    def param(name, kind, **value):
        p = Parameter(name=name, value=ParameterValue(type=kind, **value))
        return SetParameters.Request(parameters=[p])

    srv = "/torque_controller/set_parameters"
    ok = node.call(
        SetParameters, srv, param("mode", ParameterType.PARAMETER_STRING, string_value="pd")
    )
    assert ok.results[0].successful
    no = node.call(
        SetParameters, srv, param("dt", ParameterType.PARAMETER_DOUBLE, double_value=0.002)
    )
    assert not no.results[0].successful

    # reset: sim time 0 again, and stepping on from there
    n = len(node.states)
    assert node.call(Trigger, topics.SIM_RESET, Trigger.Request()).success

    def after_reset() -> list[int]:  # the stamps from the reset's state 0 on
        stamps = [_ns(s.header.stamp) for s in node.states[n:]]
        return stamps[stamps.index(0) :] if 0 in stamps else []

    assert node.spin_until(lambda: len(after_reset()) > 50, 30.0), after_reset()[:5]
    assert after_reset()[:51] == [k * MS for k in range(51)]  # from sim time 0, every step
    assert all(s.loop.delay_steps == 0 for s in node.states[-10:])
    assert stop_process(proc) == 0, _tail(log)
    assert "Traceback" not in _tail(log, 0)


def test_composed_loop_in_real_time(tmp_path):
    """step_mode realtime: the world steps on the wall clock (never faster than real time),
    and each step applies the in-process controller's answer to the state before it."""
    proc, log = _start(tmp_path, "-p", "sim_bridge:step_mode:=realtime")
    rclpy.init()
    node = Client()
    try:
        # paused: the state is re-published (and answered) while it waits
        assert node.spin_until(lambda: len(node.states) >= 2, 60.0), _tail(log)
        assert node.spin_until(lambda: node.commands, 10.0)
        assert node.call(SetBool, topics.SIM_PAUSE, SetBool.Request(data=False)).success
        t0 = time.monotonic()
        assert node.spin_until(lambda: _ns(node.states[-1].header.stamp) >= 500 * MS, 60.0)
        wall = time.monotonic() - t0
        moving = [s for s in node.states if _ns(s.header.stamp) > 0]
        stamps = [_ns(s.header.stamp) for s in moving]
        assert stamps == list(range(MS, stamps[-1] + 1, MS))
        assert wall >= 0.95 * stamps[-1] * 1e-9  # s: not faster than real time
        assert all(s.loop.delay_steps == 0 for s in moving)
        assert all(_ns(s.loop.command_stamp) == _ns(s.header.stamp) - MS for s in moving)
        assert stop_process(proc) == 0, _tail(log)
    finally:
        _close(node, proc, log)


def test_recorder_in_the_loop_process_writes_the_loop_topics_directly(tmp_path):
    """``--record``: the recorder is a third node of the process. The loop's own topics go
    straight into the bag (every state once, at its stamp; every command with the stamp it
    answers), another process's topics through DDS as usual; a publisher of a loop topic in
    another process is warned about (its messages are not recorded); SIGINT closes the bag.
    Read back with mcap's own reader."""
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    from primitive_wbc.recording import read_summary

    bag_args = ["-p", f"recorder:bag_dir:={tmp_path}", "-p", "recorder:bag_name:=inloop"]
    nodes = ("sim_bridge", "torque_controller", "recorder")
    proc, log = _start(tmp_path, "--record", *bag_args, nodes=nodes)
    rclpy.init()
    node = Client()
    marker = node.create_publisher(String, "/test_marker", STREAM_QOS)
    node.create_publisher(RobotState, topics.ROBOT_STATE, STREAM_QOS)  # a foreign publisher
    try:
        assert node.spin_until(lambda: node.states, 60.0), (tmp_path / "loop.log").read_text()
        assert node.spin_until(lambda: marker.get_subscription_count() > 0, 30.0)
        marker.publish(String(data="hello"))
        assert node.call(SetBool, topics.SIM_PAUSE, SetBool.Request(data=False)).success
        assert node.spin_until(lambda: _ns(node.states[-1].header.stamp) >= 300 * MS, 60.0)
        marker.publish(String(data="bye"))
        node.spin_until(lambda: False, 0.5)
        # the recorder drains and closes the bag: the bring-up gives it 3x the grace
        assert stop_process(proc, timeout=30.0) == 0, (tmp_path / "loop.log").read_text()[-3000:]
    finally:
        _close(node, proc, log)
    text = (tmp_path / "loop.log").read_text()
    assert "Traceback" not in text
    assert (
        "recording /robot_state [primitive_wbc_interfaces/msg/RobotState] from sim_bridge" in text
    )
    assert "/robot_state is recorded from ['sim_bridge'] in this process only" in text
    bag = tmp_path / "inloop"
    assert (bag / "metadata.yaml").is_file()
    states, commands, markers = [], [], []
    with open(bag / "inloop_0.mcap", "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic == topics.ROBOT_STATE:
                msg = deserialize_message(message.data, RobotState)
                assert message.log_time == _ns(msg.header.stamp)  # recorded at its sim time
                states.append(_ns(msg.header.stamp))
            elif channel.topic == topics.JOINT_COMMAND:
                msg = deserialize_message(message.data, JointState)
                assert message.log_time == _ns(msg.header.stamp)
                commands.append(_ns(msg.header.stamp))
            elif channel.topic == "/test_marker":
                markers.append(deserialize_message(message.data, String).data)
    moving = sorted(set(states))
    assert moving == list(range(0, moving[-1] + 1, MS)) and moving[-1] >= 300 * MS
    assert states.count(0) >= 1 and len(states) - len(moving) == states.count(0) - 1
    assert set(range(0, moving[-1], MS)) <= set(commands)  # every state answered, in the bag
    assert markers == ["hello", "bye"]
    summary = read_summary(bag)
    assert summary.counts()[topics.ROBOT_STATE] == len(states)
    assert summary.counts()[topics.CLOCK] > 0 and summary.counts()[topics.JOINT_STATES] > 0


ISOLATE = """
import os, threading, time
from primitive_wbc.node_utils import isolate_calling_thread
os.sched_setaffinity(0, {0})
stop = threading.Event()
threads = [threading.Thread(target=stop.wait) for _ in range(3)]
for t in threads:
    t.start()
mine, others, moved = isolate_calling_thread()
after = [sorted(os.sched_getaffinity(t.native_id)) for t in threads]
stop.set()
print((sorted(mine), sorted(others), moved, after, sorted(os.sched_getaffinity(0))))
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_loop_thread_keeps_its_cpu_to_itself():
    """isolate_calling_thread (the composed loop, as it starts): the caller stays where it is,
    every other thread of the process goes to the other CPUs."""
    out = subprocess.run([sys.executable, "-c", ISOLATE], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    mine, others, moved, after, caller = eval(out.stdout)  # noqa: S307 (our own output)
    assert mine == [0] and caller == [0] and 0 not in others and others
    assert moved >= 3
    assert after == [others] * 3
