"""Property-based tests (hypothesis) against running nodes (issue 10).

Generated Synthesize / Recognize requests go to a running primitive_server, generated
``/reference_trajectory`` messages to a running torque_controller and generated
``/joint_commands`` to the sim_bridge it drives in lock-step, generated parameter sets to
both. For every example: the node is alive and answers; a refused input is refused with a
reason (``success: false`` and a message, a logged rejection, a counted rejected command, an
unsuccessful parameter with its reason); an accepted one keeps every torque within its
URDF limit and the state finite; and afterwards the node still serves a good request.

The nodes start once per module; the examples are derandomized (the same every run) and
few (hypothesis' ``max_examples`` below), so the module takes ~1-2 minutes here.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from primitive_wbc import robot, topics
from primitive_wbc.cdr import read_stamp
from primitive_wbc.node_utils import LATCHED_QOS, STREAM_QOS
from primitive_wbc.ros_env import isolated_ros_env, stop_process
from primitive_wbc_interfaces.msg import ControllerDiagnostics, Goal, RobotState
from primitive_wbc_interfaces.srv import Recognize, Synthesize

PROPS = settings(
    max_examples=20,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
#: fewer examples where each costs sim time of the lock-step loop (~1-3 s of wall here)
LOOP_PROPS = settings(PROPS, max_examples=8)
START_TIMEOUT = 120.0  # s of wall time for a node to come up on a loaded machine

MODEL = robot.load_pinocchio_model()
NAMES = robot.joint_names(MODEL)
LOWER, UPPER, EFFORT = robot.joint_limits(MODEL)
EFFORT_LIMIT = dict(zip(NAMES, EFFORT, strict=True))  # N m
PRIMITIVE = "touch_right_hand"
ARM = [n for n in NAMES if n.startswith("right_") and "leg" not in n and "hip" not in n][:7]

# numbers a hostile peer sends: in range, extreme, non-finite
hostile_float = st.one_of(
    st.floats(-3.0, 3.0),
    st.sampled_from([0.0, -1.0, 1e300, -1e300, 1e-300, math.inf, -math.inf, math.nan]),
    st.floats(allow_nan=True, allow_infinity=True),
)
joint_name = st.one_of(st.sampled_from(NAMES), st.sampled_from(["", "no_such_joint", "ÿ"]))


class Client:
    """An rclpy node in its own context, spun by hand."""

    def __init__(self, name: str) -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(cond())

    def call(self, client, request, timeout: float = 60.0):
        future = client.call_async(request)
        self.spin_until(future.done, timeout)
        assert future.done(), f"no answer from {client.srv_name} within {timeout} s"
        return future.result()

    def set_parameter(self, node_name: str, name: str, value):
        from rcl_interfaces.srv import SetParameters

        client = self.node.create_client(SetParameters, f"/{node_name}/set_parameters")
        try:
            assert self.spin_until(client.service_is_ready, 20.0)
            req = SetParameters.Request(
                parameters=[Parameter(name, value=value).to_parameter_msg()]
            )
            return self.call(client, req, 20.0).results[0]
        finally:
            self.node.destroy_client(client)

    def parameters(self, node_name: str) -> dict:
        """Every parameter of a node: name -> rclpy Parameter value."""
        from rcl_interfaces.srv import GetParameters, ListParameters

        lc = self.node.create_client(ListParameters, f"/{node_name}/list_parameters")
        gc = self.node.create_client(GetParameters, f"/{node_name}/get_parameters")
        try:
            assert self.spin_until(lambda: lc.service_is_ready() and gc.service_is_ready(), 30.0)
            names = list(self.call(lc, ListParameters.Request()).result.names)
            values = self.call(gc, GetParameters.Request(names=names)).values
            return {n: parameter_value_to_python(v) for n, v in zip(names, values, strict=True)}
        finally:
            self.node.destroy_client(lc)
            self.node.destroy_client(gc)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def start_node(module: str, log_path: Path, *params: str) -> subprocess.Popen:
    argv = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        argv += ["-p", p]
    with open(log_path, "w") as log:
        proc = subprocess.Popen(argv, env=isolated_ros_env(), stdout=log, stderr=subprocess.STDOUT)
    proc.log_path = log_path
    return proc


def log_count(proc, text: str) -> int:
    return proc.log_path.read_text(errors="replace").count(text)


def assert_alive(*procs) -> None:
    for p in procs:
        assert p.poll() is None, f"{p.args[2]} died:\n{p.log_path.read_text()[-3000:]}"


# ---- primitive_server ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from motion_primitive_pkg.library import default_library

    default_library()  # the cached default library, built here if needed
    log = tmp_path_factory.mktemp("props_server") / "primitive_server.log"
    proc = start_node("motion_primitive_pkg.primitive_server_node", log)
    client = Client("props_server_client")
    srv = {
        "synthesize": client.node.create_client(Synthesize, topics.SYNTHESIZE),
        "recognize": client.node.create_client(Recognize, topics.RECOGNIZE),
    }
    ok = client.spin_until(
        lambda: proc.poll() is not None or all(c.service_is_ready() for c in srv.values()),
        START_TIMEOUT,
    )
    try:
        assert ok and proc.poll() is None, log.read_text()[-3000:]
        yield proc, client, srv
    finally:
        client.close()
        assert stop_process(proc) == 0, log.read_text()[-3000:]
        assert "Traceback" not in log.read_text()


def good_synthesize(client, srv) -> None:
    req = Synthesize.Request(primitive=PRIMITIVE, duration=1.0, execute=False)
    req.goals = [Goal(frame=-1, joint_names=["right_elbow_joint"], positions=[0.6])]
    res = client.call(srv["synthesize"], req)
    assert res.success, res.message


goal_posture = st.builds(
    lambda frame, names, values: Goal(frame=frame, joint_names=names, positions=values),
    st.integers(-3, 400),
    st.lists(joint_name, min_size=0, max_size=3),
    st.lists(hostile_float, min_size=0, max_size=3),
)


@st.composite
def goal_point(draw):
    g = Goal(
        frame=draw(st.integers(-2, 300)), link=draw(st.sampled_from(["right_hand_contact", "x"]))
    )
    g.point.x, g.point.y, g.point.z = (draw(hostile_float) for _ in range(3))
    if draw(st.booleans()):
        g.normal.x = draw(hostile_float)
    return g


sound_synthesize_request = st.builds(
    lambda duration, elbow, frame: Synthesize.Request(
        primitive=PRIMITIVE,
        duration=duration,
        goals=[Goal(frame=frame, joint_names=["right_elbow_joint"], positions=[elbow])],
        execute=False,
    ),
    st.floats(0.5, 3.0),
    st.floats(0.2, 1.2),
    st.just(-1),
)

synthesize_request = st.builds(
    lambda primitive, goals, duration, w_g, w_d, init, it: Synthesize.Request(
        primitive=primitive,
        goals=goals,
        duration=duration,
        w_g=w_g,
        w_d=w_d,
        init=init,
        max_iterations=it,
        execute=False,
    ),
    st.one_of(st.just(PRIMITIVE), st.text(max_size=8)),
    st.lists(st.one_of(goal_posture, goal_point()), max_size=3),
    st.one_of(st.floats(0.0, 4.0), hostile_float),
    st.one_of(st.just(0.0), hostile_float),
    st.one_of(st.just(0.0), hostile_float),
    st.sampled_from(["mean", "random", "", "nonsense"]),
    st.one_of(st.integers(0, 60), st.just(2**32 - 1)),
)


def test_synthesize_answers_every_request_with_a_reason_or_a_sound_motion(server):
    proc, client, srv = server
    counts = {"refused": 0, "accepted": 0}

    @PROPS
    @given(req=st.one_of(synthesize_request, sound_synthesize_request))
    def check(req):
        res = client.call(srv["synthesize"], req)
        assert_alive(proc)
        if not res.success:
            counts["refused"] += 1
            assert res.message.strip(), "refused without a reason"
            assert len(res.trajectory.points) == 0
            return
        counts["accepted"] += 1
        pts = res.trajectory.points
        assert pts, "success with no motion"
        idx = [NAMES.index(n) for n in res.trajectory.joint_names]
        q = np.array([p.positions for p in pts])
        assert np.all(np.isfinite(q))
        assert np.all(q >= LOWER[idx] - 0.02) and np.all(q <= UPPER[idx] + 0.02)
        assert math.isfinite(res.goal_error_rad)

    check()
    assert counts["refused"] and counts["accepted"], counts  # both kinds were generated
    good_synthesize(client, srv)


recognize_request = st.builds(
    lambda names, rows, times: _recognize(names, rows, times),
    st.lists(joint_name, min_size=0, max_size=4),
    st.lists(st.lists(hostile_float, min_size=0, max_size=4), min_size=0, max_size=12),
    st.lists(st.floats(-1.0, 100.0), min_size=0, max_size=12),
)


def _recognize(names, rows, times) -> Recognize.Request:
    traj = JointTrajectory(joint_names=names)
    for k, row in enumerate(rows):
        pt = JointTrajectoryPoint(positions=row)
        t = times[k] if k < len(times) else 0.01 * k
        if math.isfinite(t) and t >= 0.0:
            pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(int(t * 1e9), 10**9)
        traj.points.append(pt)
    return Recognize.Request(trajectory=traj)


def test_recognize_answers_every_request_with_a_reason_or_a_ranking(server):
    from motion_primitive_pkg.demonstrations import joint_names

    proc, client, srv = server
    counts = {"refused": 0, "accepted": 0}
    every = joint_names()
    sound = st.builds(
        lambda rows: _recognize(every, [[x] * len(every) for x in rows], []),
        st.lists(st.floats(-0.5, 0.5), min_size=2, max_size=12),
    )

    @PROPS
    @given(req=st.one_of(recognize_request, sound))
    def check(req):
        res = client.call(srv["recognize"], req)
        assert_alive(proc)
        if not res.success:
            counts["refused"] += 1
            assert res.message.strip(), "refused without a reason"
            return
        counts["accepted"] += 1
        assert res.primitives, "success with no ranking"
        assert not any(math.isnan(x) for x in res.log_likelihood_per_frame)

    check()
    assert counts["refused"] and counts["accepted"], counts


def _server_parameter_sets(params: dict):
    names = sorted(params)
    return st.lists(
        st.tuples(
            st.one_of(st.sampled_from(names), st.just("no_such.parameter")),
            st.one_of(hostile_float, st.integers(-5, 10**6), st.text(max_size=5), st.booleans()),
        ),
        min_size=1,
        max_size=3,
    )


def test_server_parameter_sets_are_applied_or_refused_with_a_reason(server):
    proc, client, srv = server
    original = client.parameters("primitive_server")
    refused = []

    @PROPS
    @given(items=_server_parameter_sets(original))
    def check(items):
        for name, value in items:
            r = client.set_parameter("primitive_server", name, value)
            assert_alive(proc)
            assert r.successful is False or name in original, f"undeclared {name} accepted"
            if r.successful:
                back = client.set_parameter("primitive_server", name, original[name])
                assert back.successful, back.reason  # an accepted value can be undone
            else:
                assert r.reason.strip(), f"{name} = {value!r} refused without a reason"
                refused.append(name)

    check()
    assert refused, "no generated parameter was refused: the generator is not hostile"
    good_synthesize(client, srv)


def test_server_still_serves_after_the_examples(server):
    proc, client, srv = server
    good_synthesize(client, srv)
    assert_alive(proc)


# ---- torque_controller and sim_bridge ------------------------------------------------------


class LoopWatch:
    """The test's view of the lock-step loop: the latest state stamp (raw /robot_state, its
    stamp only), the largest |commanded torque| / limit, the applied efforts and finiteness
    of /joint_states, the diagnostics."""

    def __init__(self, client: Client) -> None:
        n = client.node
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.stamp = None
        self.command_ratio = 0.0
        self.applied_ratio = 0.0
        self.finite = True
        self.diags: list[ControllerDiagnostics] = []
        self.limits = np.array(EFFORT)
        n.create_subscription(RobotState, topics.ROBOT_STATE, self.state_callback, qos, raw=True)
        n.create_subscription(JointState, topics.JOINT_COMMAND, self.command_callback, qos)
        n.create_subscription(JointState, topics.JOINT_STATES, self.joint_states_callback, qos)
        n.create_subscription(
            ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS, self.diags.append, 10
        )

    def state_callback(self, data: bytes) -> None:
        try:
            self.stamp = read_stamp(data)
        except ValueError:
            pass

    def command_callback(self, msg: JointState) -> None:
        if msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0:
            return  # the test's own commands (and any peer's) are checked elsewhere
        lim = np.array([EFFORT_LIMIT.get(x, np.inf) for x in msg.name])
        eff = np.abs(np.asarray(msg.effort, dtype=float))
        if eff.size == lim.size and eff.size:
            self.command_ratio = max(self.command_ratio, float(np.max(eff / lim)))

    def joint_states_callback(self, msg: JointState) -> None:
        values = np.concatenate([msg.position, msg.velocity, msg.effort])
        self.finite &= bool(np.all(np.isfinite(values)))
        lim = np.array([EFFORT_LIMIT[x] for x in msg.name])
        self.applied_ratio = max(self.applied_ratio, float(np.max(np.abs(msg.effort) / lim)))


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    logdir = tmp_path_factory.mktemp("props_loop")
    bridge = start_node("sim_bridge_pkg.sim_bridge_node", logdir / "sim_bridge.log")
    ctrl = start_node(
        "wbc_controller_pkg.torque_controller_node",
        logdir / "torque_controller.log",
        "mode:=consistent",
    )
    client = Client("props_loop_client")
    watch = LoopWatch(client)
    reset = client.node.create_client(Trigger, topics.SIM_RESET)
    traj_pub = client.node.create_publisher(
        JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS
    )
    cmd_pub = client.node.create_publisher(JointState, topics.JOINT_COMMAND, STREAM_QOS)
    try:
        up = client.spin_until(
            lambda: (
                bridge.poll() is not None
                or ctrl.poll() is not None
                or (len(watch.diags) >= 2 and traj_pub.get_subscription_count() > 0)
            ),
            START_TIMEOUT,
        )
        assert up and bridge.poll() is None and ctrl.poll() is None, (
            bridge.log_path.read_text()[-2000:] + ctrl.log_path.read_text()[-2000:]
        )
        yield bridge, ctrl, client, watch, reset, traj_pub, cmd_pub
    finally:
        client.close()
        codes = [stop_process(ctrl), stop_process(bridge)]
        logs = ctrl.log_path.read_text() + bridge.log_path.read_text()
        assert codes == [0, 0], logs[-3000:]
        assert "Traceback" not in logs and "[FATAL]" not in logs


def run_sim(client, watch, sim_s: float, timeout: float = 60.0) -> bool:
    """Spin until the state stamp has advanced ``sim_s`` s."""
    client.spin_until(lambda: watch.stamp is not None, timeout)
    t0 = watch.stamp[0] + 1e-9 * watch.stamp[1]
    return client.spin_until(lambda: watch.stamp[0] + 1e-9 * watch.stamp[1] >= t0 + sim_s, timeout)


def reset_world(client, reset) -> None:
    assert client.spin_until(reset.service_is_ready, 20.0)
    assert client.call(reset, Trigger.Request(), 30.0).success


@st.composite
def sound_trajectories(draw):
    """Arm joints, 2-4 knots 0.05-2 s apart within 0.3 rad of the seated posture (inside
    the limits), velocities finite or absent: what a correct peer sends."""
    names = draw(st.lists(st.sampled_from(ARM), min_size=1, max_size=3, unique=True))
    idx = [NAMES.index(n) for n in names]
    n_points = draw(st.integers(2, 4))
    gaps = draw(st.lists(st.floats(0.05, 2.0), min_size=n_points, max_size=n_points))
    msg = JointTrajectory(joint_names=names)
    t = 0.0
    for k in range(n_points):
        t += gaps[k]
        seated = np.array([robot.SEATED_POSTURE.get(n, 0.0) for n in names])
        q = seated + np.array(
            draw(st.lists(st.floats(-0.3, 0.3), min_size=len(names), max_size=len(names)))
        )
        pt = JointTrajectoryPoint(positions=np.clip(q, LOWER[idx], UPPER[idx]).tolist())
        if draw(st.booleans()):
            pt.velocities = [0.0] * len(names)
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(int(t * 1e9), 10**9)
        msg.points.append(pt)
    if any(len(p.velocities) for p in msg.points):  # all or none
        for p in msg.points:
            p.velocities = [0.0] * len(names)
    return msg


@st.composite
def hostile_trajectories(draw):
    """Any joint names, 0-4 knots at any times with any numbers in any count."""
    names = draw(st.lists(joint_name, min_size=0, max_size=3))
    n_points = draw(st.integers(0, 4))
    msg = JointTrajectory(joint_names=names)
    for _ in range(n_points):
        pt = JointTrajectoryPoint(positions=draw(st.lists(hostile_float, max_size=4)))
        if draw(st.booleans()):
            pt.velocities = draw(st.lists(hostile_float, max_size=4))
            pt.accelerations = draw(st.lists(hostile_float, max_size=4))
        t = draw(hostile_float)
        if math.isfinite(t) and 0.0 <= t < 1e6:
            pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(int(t * 1e9), 10**9)
        msg.points.append(pt)
    return msg


trajectories = st.one_of(sound_trajectories(), hostile_trajectories())


def test_every_trajectory_is_refused_with_a_reason_or_tracked_within_limits(loop):
    bridge, ctrl, client, watch, reset, traj_pub, _ = loop
    counts = {"refused": 0, "accepted": 0}

    @LOOP_PROPS
    @given(msg=trajectories)
    def check(msg):
        reset_world(client, reset)  # every example from the seated start
        assert run_sim(client, watch, 0.05)
        refused0 = log_count(ctrl, "rejected /reference_trajectory")
        accepted0 = log_count(ctrl, "reference trajectory: ")
        watch.command_ratio = watch.applied_ratio = 0.0
        traj_pub.publish(msg)
        assert client.spin_until(
            lambda: (
                log_count(ctrl, "rejected /reference_trajectory") > refused0
                or log_count(ctrl, "reference trajectory: ") > accepted0
            ),
            30.0,
        ), "the trajectory was neither refused nor taken (no log line)"
        refused = log_count(ctrl, "rejected /reference_trajectory") > refused0
        counts["refused" if refused else "accepted"] += 1
        assert run_sim(client, watch, 0.2), "the loop stopped"
        assert_alive(bridge, ctrl)
        assert watch.finite, "non-finite state"
        assert watch.command_ratio <= 1.0 + 1e-9, f"torque {watch.command_ratio:.2f} x limit"
        assert watch.applied_ratio <= 1.0 + 1e-9

    check()
    assert counts["refused"] and counts["accepted"], counts  # both kinds were generated


@st.composite
def commands(draw, stamp):
    names = draw(
        st.one_of(
            st.just(list(NAMES)),
            st.lists(joint_name, min_size=0, max_size=len(NAMES) + 1),
        )
    )
    n_eff = draw(st.sampled_from([len(names), max(len(names) - 1, 0), len(names) + 1]))
    effort = draw(st.lists(hostile_float, min_size=n_eff, max_size=n_eff))
    msg = JointState(name=names, effort=effort)
    if draw(st.booleans()):  # answering the current state, as a second controller would
        msg.header.stamp.sec, msg.header.stamp.nanosec = stamp()
    return msg


def test_every_command_is_counted_or_applied_within_limits(loop):
    bridge, ctrl, client, watch, reset, _, cmd_pub = loop
    # the bridge's reader matched (the watch's own /joint_commands reader, in this node, is
    # the other one: > 0 held at once)
    assert client.spin_until(lambda: cmd_pub.get_subscription_count() >= 2, 20.0)
    invalid = []

    @settings(PROPS, max_examples=12)
    @given(data=st.data())
    def check(data):
        assert run_sim(client, watch, 0.01)
        msg = data.draw(commands(lambda: watch.stamp))
        bad = (
            len(msg.name) != len(msg.effort)
            or len(set(msg.name)) != len(msg.name)
            or any(n not in EFFORT_LIMIT for n in msg.name)
            or not all(math.isfinite(x) for x in msg.effort)
        )
        before = watch.diags[-1].ignored_commands
        watch.applied_ratio = 0.0
        cmd_pub.publish(msg)
        assert run_sim(client, watch, 0.15), "the loop stopped"
        assert_alive(bridge, ctrl)
        assert watch.finite and watch.applied_ratio <= 1.0 + 1e-9
        if bad:
            invalid.append(1)
            # it steps nothing and is counted: ignored (it answers no current state, or
            # the controller answered first) or, if it answered the current state first,
            # rejected as invalid (also counted as ignored)
            assert client.spin_until(lambda: watch.diags[-1].ignored_commands > before, 10.0), (
                "an invalid command was not counted"
            )

    check()
    assert invalid, "no invalid command generated"
    reset_world(client, reset)


def test_controller_parameter_sets_are_applied_or_refused_with_a_reason(loop):
    bridge, ctrl, client, watch, reset, _, _ = loop
    original = client.parameters("torque_controller")
    names = sorted(original)
    refused = []

    @settings(PROPS, max_examples=12)
    @given(
        name=st.one_of(st.sampled_from(names), st.just("no_such.parameter")),
        value=st.one_of(
            hostile_float,
            st.lists(hostile_float, min_size=0, max_size=4),
            st.sampled_from(["paper", "pd", "consistent", "nonsense"]),
            st.integers(-3, 10**6),
            st.booleans(),
        ),
    )
    def check(name, value):
        watch.command_ratio = 0.0
        r = client.set_parameter("torque_controller", name, value)
        assert_alive(ctrl, bridge)
        assert r.successful is False or name in original, f"undeclared {name} accepted"
        if r.successful:
            assert run_sim(client, watch, 0.1), "the loop stopped"
            assert watch.finite and watch.command_ratio <= 1.0 + 1e-9
            back = client.set_parameter("torque_controller", name, original[name])
            assert back.successful, back.reason
        else:
            assert r.reason.strip(), f"{name} = {value!r} refused without a reason"
            refused.append(name)

    check()
    assert refused
    n = len(watch.diags)
    assert run_sim(client, watch, 0.2) and len(watch.diags) > n  # still controlling
    assert watch.diags[-1].qp_status == 0
