"""Node test of torque_controller on a real rclpy graph: the lock-step sim bridge and the
controller each run in their own process; this test process listens and sets parameters."""

from __future__ import annotations

import re
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
import rclpy.executors
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from primitive_wbc import topics
from primitive_wbc.cdr import read_stamp
from primitive_wbc.node_utils import LATCHED_QOS
from primitive_wbc.ros_env import isolated_ros_env, stop_process
from primitive_wbc_interfaces.msg import ControllerDiagnostics, RobotState

SIM_TIME = 1.5  # s of sim time to run
BAD_STAMP_S = 999  # s, the stamp of the malformed-input test's states
WALL_LIMIT = 90.0  # s


def start(module: str, log, *params: str) -> subprocess.Popen:
    args = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, env=isolated_ros_env(), stdout=log, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen) -> None:
    stop_process(proc)


class Listener(Node):
    def __init__(self):
        super().__init__("wbc_node_test")
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.stamps: list[int] = []
        self.diags: list[ControllerDiagnostics] = []
        self.commands: list[JointState] = []
        # raw: the malformed-input test publishes bytes that are no RobotState
        self.create_subscription(RobotState, topics.ROBOT_STATE, self.state_callback, qos, raw=True)
        self.create_subscription(JointState, topics.JOINT_COMMAND, self.cmd_callback, qos)
        self.create_subscription(
            ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS, self.diag_callback, 10
        )
        self.set_params = self.create_client(SetParameters, "/torque_controller/set_parameters")

    def state_callback(self, data: bytes) -> None:
        try:
            sec, nanosec = read_stamp(data)
        except ValueError:
            return  # the malformed-input test's bytes
        if sec != BAD_STAMP_S:
            self.stamps.append(sec * 1_000_000_000 + nanosec)

    def cmd_callback(self, msg: JointState) -> None:
        self.commands.append(msg)

    def diag_callback(self, msg: ControllerDiagnostics) -> None:
        self.diags.append(msg)


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    logdir = tmp_path_factory.mktemp("wbc_node")
    with open(logdir / "bridge.log", "w") as lb, open(logdir / "ctrl.log", "w") as lc:
        bridge = start("sim_bridge_pkg.sim_bridge_node", lb)
        ctrl = start("wbc_controller_pkg.torque_controller_node", lc, "mode:=consistent")
        rclpy.init()
        node = Listener()
        ex = rclpy.executors.SingleThreadedExecutor()
        ex.add_node(node)
        procs = {"bridge": bridge, "ctrl": ctrl}  # the restart test replaces "ctrl"
        try:
            yield node, ex, logdir, procs
        finally:
            ex.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()
            stop(procs["ctrl"])
            stop(bridge)


def spin_until(ex, cond, limit: float) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit:
        ex.spin_once(timeout_sec=0.05)
        if cond():
            return True
    return False


def test_lockstep_control_holds_the_seated_posture(graph):
    node, ex, logdir, _ = graph
    ok = spin_until(
        ex, lambda: node.stamps and node.stamps[-1] >= SIM_TIME * 1e9 and node.diags, WALL_LIMIT
    )
    assert ok, f"sim time did not reach {SIM_TIME} s; logs in {logdir}"
    # lock-step: consecutive 1 ms stamps, one controller tick per state
    steps = np.diff(np.unique(node.stamps))
    assert np.all(steps == 1_000_000)
    d = node.diags[-1]
    assert d.mode == "consistent"
    assert d.fallbacks == 0
    assert d.qp_status == 0
    assert d.ticks >= 0.9 * SIM_TIME * 1000
    assert d.tracking_error_max_rad < 0.35
    assert d.trajectory_time_s < 0.0  # no trajectory: holding
    names = [c.name for c in d.contacts]
    assert "right_hand_contact" in names and "left_ankle_roll_link" in names
    # commands carry every joint by name, with the state's stamp
    cmd = node.commands[-1]
    assert len(cmd.name) == 29 and len(cmd.effort) == 29
    assert np.all(np.isfinite(cmd.effort))
    # the measured wrenches reach the controller (the seat carries the weight)
    fz = sum(c.measured.force.z for c in d.contacts)
    assert 250.0 < fz < 400.0


def test_desired_wrench_changes_at_run_time(graph):
    node, ex, _, _ = graph
    assert node.set_params.wait_for_service(timeout_sec=10.0)
    value = ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[0.0, 0.0, 50.0]
    )
    req = SetParameters.Request(
        parameters=[Parameter(name="contacts.left_ankle_roll_link.force", value=value)]
    )
    fut = node.set_params.call_async(req)
    assert spin_until(ex, fut.done, 10.0)
    assert fut.result().results[0].successful
    n0 = len(node.diags)

    def updated():
        if len(node.diags) <= n0:
            return False
        c = {c.name: c for c in node.diags[-1].contacts}["left_ankle_roll_link"]
        return abs(c.desired.force.z - 50.0) < 1e-9

    assert spin_until(ex, updated, 20.0)


def set_double(node, ex, name: str, value: float):
    """``ros2 param set /torque_controller <name> <value>``: the SetParameters result."""
    assert node.set_params.wait_for_service(timeout_sec=10.0)
    v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    fut = node.set_params.call_async(
        SetParameters.Request(parameters=[Parameter(name=name, value=v)])
    )
    assert spin_until(ex, fut.done, 10.0)
    return fut.result().results[0]


@pytest.mark.parametrize(
    "name, value, reason",
    [
        ("weights.torque", 1.0, "read-only"),  # the QP is built once
        ("dt", 0.002, "read-only"),
        ("gains.joint_kp", -1.0, "out of range"),  # run-time, but not negative
        ("diagnostics_period", 0.0, "must be > 0"),
        ("gains.joint_kd", float("nan"), "(out of range|finite)"),
    ],
)
def test_read_only_and_bad_values_are_refused_at_run_time(graph, name, value, reason):
    node, ex, _, _ = graph
    result = set_double(node, ex, name, value)
    assert not result.successful and re.search(reason, result.reason), result.reason


def test_diagnostics_period_applies_at_run_time(graph):
    """``diagnostics_period`` set at run time changes the diagnostics' rate (sim time)."""
    node, ex, _, _ = graph

    def periods(after: int) -> np.ndarray:
        t = [d.header.stamp.sec + 1e-9 * d.header.stamp.nanosec for d in node.diags[after:]]
        return np.diff(t)

    try:
        assert set_double(node, ex, "diagnostics_period", 0.2).successful
        n0 = len(node.diags) + 1  # from the first one sent with the new period
        assert spin_until(ex, lambda: len(periods(n0)) >= 4, WALL_LIMIT)
        np.testing.assert_allclose(periods(n0), 0.2, atol=1.5e-3)
    finally:
        assert set_double(node, ex, "diagnostics_period", 0.05).successful
    n1 = len(node.diags) + 1
    assert spin_until(ex, lambda: len(periods(n1)) >= 4, WALL_LIMIT)
    np.testing.assert_allclose(periods(n1), 0.05, atol=1.5e-3)


def test_a_gain_set_at_run_time_changes_the_torque(graph):
    """``gains.joint_kp`` (Eq. 34) set at run time: the commanded torque jumps at the change
    by far more than it moves from tick to tick in the steady seated hold, and settles back
    once the gain is back."""
    node, ex, _, _ = graph

    def efforts(start: int, stop: int | None = None) -> np.ndarray:
        return np.array([c.effort for c in node.commands[start:stop]])

    n0 = len(node.commands)
    assert spin_until(ex, lambda: len(node.commands) > n0 + 200, WALL_LIMIT)
    steady = np.abs(np.diff(efforts(n0), axis=0)).max()  # N m, tick to tick
    n1 = len(node.commands)
    try:
        assert set_double(node, ex, "gains.joint_kp", 1600.0).successful
        assert spin_until(ex, lambda: len(node.commands) > n1 + 200, WALL_LIMIT)
    finally:
        assert set_double(node, ex, "gains.joint_kp", 400.0).successful
    jump = np.abs(np.diff(efforts(n1 - 1), axis=0)).max()
    assert jump > 5.0 * steady and jump > 0.05, (jump, steady)


def test_malformed_robot_state_is_dropped_control_goes_on(graph):
    """Bytes that are no RobotState, and a RobotState of unknown joints, are logged and
    dropped; the controller keeps answering the bridge."""
    from rclpy.serialization import serialize_message

    node, ex, logdir, _ = graph
    pub = node.create_publisher(
        RobotState,
        topics.ROBOT_STATE,
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
    )
    # matched with the controller (and this test's own listener)
    assert spin_until(ex, lambda: pub.get_subscription_count() >= 2, 10.0)
    stranger = RobotState()
    stranger.header.stamp.sec = BAD_STAMP_S
    stranger.joint_state.name = ["no_such_joint"]
    stranger.joint_state.position = stranger.joint_state.velocity = [0.0]
    valid = serialize_message(stranger)
    log = logdir / "ctrl.log"
    for data, words in (
        (b"\x00\x01\x00", "/robot_state: truncated message"),
        (b"\x00\x00" + valid[2:], "/robot_state: not little-endian"),
        (valid, "/robot_state: unknown joints"),
    ):
        pub.publish(data)
        # its line, then more than the node's 1 s log throttle before the next (a fixed
        # 1.2 s between publications is less between receipts when one is delivered late)
        assert spin_until(ex, lambda w=words: w in log.read_text(), WALL_LIMIT), words
        spin_until(ex, lambda: False, 1.2)
    assert spin_until(ex, lambda: node.diags, WALL_LIMIT)
    ticks = node.diags[-1].ticks
    assert spin_until(ex, lambda: node.diags[-1].ticks > ticks + 200, 30.0)
    d = node.diags[-1]
    assert d.fallbacks == 0 and d.qp_status == 0
    node.destroy_publisher(pub)


# ----------------------------------------------------------------------------- trajectories
def joint_trajectory(names, times, positions, stamp_s: float = 0.0) -> JointTrajectory:
    """A JointTrajectory of positions only (rad) at ``times`` (s), starting at ``stamp_s``."""
    msg = JointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(stamp_s * 1e9)), 10**9)
    msg.joint_names = list(names)
    for tk, pk in zip(times, positions, strict=True):
        pt = JointTrajectoryPoint(positions=[float(x) for x in pk])
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(int(round(tk * 1e9)), 10**9)
        msg.points.append(pt)
    return msg


def test_trajectory_counts_and_fields_named():
    from rclpy.serialization import serialize_message

    from wbc_controller_pkg.torque_controller_node import trajectory_counts, trajectory_from_msg

    for names, k in ((["a"], 3), (["ab", "abcde", "x"], 7), ([], 0)):
        msg = joint_trajectory(names, np.arange(k) * 0.1, np.zeros((k, len(names))))
        msg.header.frame_id = "frame"[: k % 5]
        assert trajectory_counts(serialize_message(msg)) == (len(names), k)
    with pytest.raises(ValueError, match="truncated"):
        trajectory_counts(serialize_message(msg)[:-3])
    big = joint_trajectory(["a"], np.arange(5) * 0.1, np.zeros((5, 1)))
    with pytest.raises(ValueError, match=r"points: 5 points, more than trajectory.max_points"):
        trajectory_from_msg(big, max_points=4)
    for times, pos, field in (
        ([0.0, 0.1, 0.1], [[0.0], [0.1], [0.2]], r"points\[2\].time_from_start"),
        ([0.0, 0.1, 0.2], [[0.0], [np.nan], [0.2]], r"points\[1\].positions\[0\] \(a\)"),
        ([0.0, 0.1], [[0.0], [0.1, 0.2]], r"points\[1\].positions: 2 values for 1"),
    ):
        msg = joint_trajectory(["a"], times, pos)
        with pytest.raises(ValueError, match=field):
            trajectory_from_msg(msg)
    msg = joint_trajectory(["a"], [0.0, 0.1], [[0.0], [0.1]])
    msg.points[1].velocities = [np.inf]
    msg.points[0].velocities = [0.0]
    with pytest.raises(ValueError, match=r"points\[1\].velocities\[0\] \(a\)"):
        trajectory_from_msg(msg)


def wait_for_log(ex, path, text: str, limit: float) -> bool:
    return spin_until(ex, lambda: text in path.read_text(), limit)


def test_bad_trajectories_are_refused_control_goes_on(graph):
    """A 200 000-point trajectory (refused from its count), one beyond the joint limits and
    one of an unknown joint: each is logged naming the field, the controller keeps its
    reference (a trajectory under way) and keeps answering the bridge."""
    node, ex, logdir, _ = graph
    log = logdir / "ctrl.log"
    pub = node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS)
    assert spin_until(ex, lambda: pub.get_subscription_count() >= 1, 10.0)
    elbow = "right_elbow_joint"
    # the reference before: hold the elbow for 2 min (first knot after the start: the
    # reference is prepended, no jump)
    pub.publish(joint_trajectory([elbow], [1.0, 120.0], [[0.3], [0.3]]))
    assert wait_for_log(ex, log, "reference trajectory: 2 points", WALL_LIMIT)
    assert spin_until(ex, lambda: node.diags and node.diags[-1].trajectory_time_s > 0.0, 30.0)
    n = 200_000
    huge = joint_trajectory([elbow], np.arange(n) * 1e-3, np.full((n, 1), 0.3))
    beyond = joint_trajectory([elbow], [1.0, 2.0], [[0.3], [5.0]])
    stranger = joint_trajectory(["no_such_joint"], [1.0, 2.0], [[0.0], [0.1]])
    expected = (
        (
            huge,
            "rejected /reference_trajectory: points: 200000 points, more than "
            "trajectory.max_points (20000)",
        ),
        (
            beyond,
            f"rejected /reference_trajectory: points[1].positions: {elbow} = 5.0000 rad "
            "is beyond its limits",
        ),
        (
            stranger,
            "rejected /reference_trajectory: joint_names: trajectory names unknown "
            "joints: ['no_such_joint']",
        ),
    )
    for msg, line in expected:  # one at a time: the latched publisher keeps only the last
        pub.publish(msg)
        assert wait_for_log(ex, log, line, WALL_LIMIT), f"no {line!r} in {log}"
    node.destroy_publisher(pub)
    text = log.read_text()
    assert text.count("reference trajectory: ") == 1  # only the first one was taken
    ticks, t_traj = node.diags[-1].ticks, node.diags[-1].trajectory_time_s
    assert spin_until(ex, lambda: node.diags[-1].ticks > ticks + 200, 30.0)
    d = node.diags[-1]
    # the first trajectory is still tracked, from its own start
    assert d.trajectory_time_s > t_traj + 0.15
    assert d.fallbacks == 0 and d.qp_status == 0


def test_restarted_controller_does_not_replay_a_trajectory_that_ended(graph):
    """A controller restarted after the end of the latched trajectory (stamped before the
    states it receives) holds the measured posture: it never jumps to the old motion's end."""
    node, ex, logdir, procs = graph
    assert spin_until(ex, lambda: node.stamps, WALL_LIMIT)
    stop(procs["ctrl"])  # the bridge waits for the next controller
    t_world = node.stamps[-1] * 1e-9
    assert t_world > 1.0
    # from 0.2 s to 0.7 s of sim time: the right elbow raised by 0.9 rad
    pub = node.create_publisher(JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS)
    pub.publish(joint_trajectory(["right_elbow_joint"], [0.0, 0.5], [[0.3], [1.2]], stamp_s=0.2))
    spin_until(ex, lambda: False, 1.0)  # the old controller's last diagnostics
    n_old = len(node.diags)
    with open(logdir / "ctrl2.log", "w") as lc:
        procs["ctrl"] = start("wbc_controller_pkg.torque_controller_node", lc, "mode:=consistent")

    def restarted() -> list[ControllerDiagnostics]:
        """The diagnostics from the first whose tick count went down (the new controller's;
        a late one of the old controller may come first)."""
        last = node.diags[n_old - 1].ticks if n_old else 2**63
        for i in range(n_old, len(node.diags)):
            if node.diags[i].ticks < last:
                return node.diags[i:]
            last = node.diags[i].ticks
        return []

    assert spin_until(ex, lambda: restarted() and restarted()[-1].ticks > 300, WALL_LIMIT), (
        f"the restarted controller did not run; logs in {logdir}"
    )
    # the latched trajectory reaches the new controller when DDS has matched the two (beside
    # two busy loops once more than 300 ticks after its start): wait for its decision
    refusal = "refused to replay a trajectory that ended at 0.700 s"
    log = logdir / "ctrl2.log"
    assert spin_until(ex, lambda: refusal in log.read_text(), WALL_LIMIT), log.read_text()
    spin_until(ex, lambda: False, 0.5)  # diagnostics after the decision
    new = restarted()
    assert all(d.trajectory_time_s == -1.0 for d in new)  # holding, no trajectory
    assert new[-1].fallbacks == 0 and new[-1].tracking_error_max_rad < 0.35
    node.destroy_publisher(pub)
