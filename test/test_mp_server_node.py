"""primitive_server in its own process, driven through its services by a real rclpy graph."""

import math
import os
import subprocess
import sys
import time

import pytest

from primitive_wbc import topics
from primitive_wbc.ros_env import isolated_ros_env

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Duration  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from primitive_wbc_interfaces.msg import Goal  # noqa: E402
from primitive_wbc_interfaces.srv import ListPrimitives, Recognize, Synthesize  # noqa: E402

TIMEOUT = 60.0
#: s, the server's wait for a first /joint_states (its default, 10 s, would slow the tests)
CURRENT_STATE_TIMEOUT = 1.0


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    from motion_primitive_pkg.library import default_library

    default_library()  # build the cached default library here (no timeout) if needed
    env = isolated_ros_env(int(os.environ["ROS_DOMAIN_ID"]))
    log_path = tmp_path_factory.mktemp("server") / "primitive_server.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "motion_primitive_pkg.primitive_server_node",
                "--ros-args",
                "-p",
                f"current_state_timeout:={CURRENT_STATE_TIMEOUT}",
                # the service's plumbing, not the motion: a plan with the clearance term costs
                # seconds of CPU (test_mp_clearance, test_graph_e2e plan with it)
                "-p",
                "clearance.enabled:=false",
            ],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
        )
    proc.log_path = log_path
    yield proc
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def graph(server):
    rclpy.init()
    node = rclpy.create_node("test_primitive_server_client")
    clients = {
        "synthesize": node.create_client(Synthesize, topics.SYNTHESIZE),
        "recognize": node.create_client(Recognize, topics.RECOGNIZE),
        "list": node.create_client(ListPrimitives, topics.LIST_PRIMITIVES),
    }
    received: list[JointTrajectory] = []
    qos = QoSProfile(
        depth=1,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        reliability=ReliabilityPolicy.RELIABLE,
    )
    node.create_subscription(JointTrajectory, topics.REFERENCE_TRAJECTORY, received.append, qos)
    deadline = time.monotonic() + TIMEOUT
    for c in clients.values():
        while not c.wait_for_service(timeout_sec=0.5):
            if server.poll() is not None:
                pytest.fail(f"primitive_server exited:\n{server.log_path.read_text()}")
            if time.monotonic() > deadline:
                pytest.fail("primitive_server did not come up")
    yield node, clients, received
    node.destroy_node()
    rclpy.try_shutdown()


def call(node, client, request, timeout=30.0):
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    assert future.done(), "no answer"
    return future.result()


def wait_matched(node, pub, timeout=TIMEOUT):
    """Spin until the server's reader matched ``pub`` (volatile, depth 1: what is published
    before the match is lost; on a loaded machine the match takes more than a second)."""
    deadline = time.monotonic() + timeout
    while pub.get_subscription_count() < 1:
        assert time.monotonic() < deadline, f"nothing subscribes to {pub.topic_name}"
        rclpy.spin_once(node, timeout_sec=0.02)


def spin_for(node, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.02)


def test_list_primitives_and_introspection(graph):
    node, clients, _ = graph
    res = call(node, clients["list"], ListPrimitives.Request())
    assert "touch_right_hand" in res.names
    k = list(res.names).index("touch_right_hand")
    assert res.num_states[k] == 30
    assert res.frame_rate[k] == 100.0
    assert 0.3 < res.mean_duration[k] < 3.0
    assert "right_shoulder_pitch_joint" in res.joint_names
    for srv in (topics.SYNTHESIZE, topics.RECOGNIZE, topics.LIST_PRIMITIVES):
        assert node.count_publishers(srv + "/_service_event") >= 1


def test_a_reader_that_matches_after_a_call_still_gets_its_events(graph):
    """A recorder's reader may match the event writer only after a call (discovery is
    asynchronous): the server keeps its events (transient local), so the late reader gets the
    call's request and response. Fails with volatile events: the reader gets nothing."""
    from service_msgs.msg import ServiceEventInfo

    from primitive_wbc_interfaces.srv import ListPrimitives_Event

    node, clients, _ = graph
    call(node, clients["list"], ListPrimitives.Request())
    events: list = []
    qos = QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    sub = node.create_subscription(
        ListPrimitives_Event, topics.LIST_PRIMITIVES + "/_service_event", events.append, qos
    )
    try:
        kinds = lambda: {e.info.event_type for e in events}  # noqa: E731
        wanted = {ServiceEventInfo.REQUEST_RECEIVED, ServiceEventInfo.RESPONSE_SENT}
        deadline = time.monotonic() + TIMEOUT
        while time.monotonic() < deadline and not wanted <= kinds():
            rclpy.spin_once(node, timeout_sec=0.05)
        assert wanted <= kinds(), [e.info.event_type for e in events]
        answered = [e for e in events if e.info.event_type == ServiceEventInfo.RESPONSE_SENT]
        assert "touch_right_hand" in answered[-1].response[0].names  # CONTENTS, not metadata
    finally:
        node.destroy_subscription(sub)


def test_synthesize_joint_goal(graph):
    node, clients, received = graph
    # no /joint_states here yet: planned from the primitive's own start, not executed
    req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
    req.goals = [Goal(frame=-1, joint_names=["right_shoulder_pitch_joint"], positions=[-1.7])]
    res = call(node, clients["synthesize"], req)
    assert res.success, res.message
    traj = res.trajectory
    assert len(traj.points) == 101  # 1 s at 100 frames/s, both ends
    names = list(traj.joint_names)
    # the joints the motion moves: the arms and the waist; the touch primitive's legs and
    # wrists are constant channels, left out for the controller to hold
    assert "right_shoulder_pitch_joint" in names and "waist_pitch_joint" in names
    assert not any(n.endswith(("knee_joint", "ankle_pitch_joint")) for n in names)
    last = traj.points[-1]
    assert last.positions[names.index("right_shoulder_pitch_joint")] == pytest.approx(
        -1.7, abs=1e-3
    )
    assert res.goal_error_rad < 1e-3
    assert len(last.velocities) == len(names) and len(last.accelerations) == len(names)
    t = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in traj.points]
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.0)
    assert math.isfinite(res.psi) and res.iterations >= 1
    assert res.log_likelihood_per_frame == pytest.approx(res.log_likelihood / 101)
    # execute = false: answered, not published.
    spin_for(node, 0.5)
    assert not received


def test_an_executed_request_waits_for_the_current_posture(graph):
    """No /joint_states yet: an executed request is refused after current_state_timeout,
    nothing is published (a motion planned from the primitive's own start began ~1 rad from
    the seated robot, and the controller dropped it after failed solves)."""
    node, clients, received = graph
    req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=True)
    t0 = time.monotonic()
    res = call(node, clients["synthesize"], req)
    assert not res.success
    assert "no /joint_states" in res.message and "current_state_timeout" in res.message
    assert time.monotonic() - t0 >= CURRENT_STATE_TIMEOUT
    assert len(res.trajectory.points) == 0
    spin_for(node, 0.5)
    assert not received


def test_synthesize_touch_here(graph):
    node, clients, _ = graph
    goal = Goal(frame=-1, link="right_hand_contact")
    goal.point.x, goal.point.y, goal.point.z = 0.61, -0.16, 0.80
    req = Synthesize.Request(primitive="touch_right_hand", goals=[goal], execute=False)
    res = call(node, clients["synthesize"], req)
    assert res.success, res.message
    assert res.goal_error_rad < 1e-3


@pytest.mark.parametrize(
    "fields, words",
    [
        ({"primitive": "fly"}, "unknown primitive"),
        ({"duration": -1.0}, "duration"),
        ({"duration": 1e6}, "exceeds"),
        ({"duration": 0.05}, "too short"),
        ({"w_g": float("nan")}, "finite"),
        ({"init": "sideways"}, "init"),
        (
            {"goals": [Goal(frame=500, joint_names=["right_elbow_joint"], positions=[1.0])]},
            "out of range",
        ),
        ({"goals": [Goal(joint_names=["tail_joint"], positions=[0.0])]}, "unknown joints"),
        ({"goals": [Goal(joint_names=["right_elbow_joint"], positions=[float("nan")])]}, "finite"),
        ({"goals": [Goal(joint_names=["right_elbow_joint"], positions=[4.0])]}, "limits"),
        ({"goals": [Goal(joint_names=["right_elbow_joint"], positions=[])]}, "positions"),
        ({"goals": [Goal(link="right_hand_contact")]}, "cannot reach"),
        ({"goals": [Goal(link="nose")]}, "link"),
        ({"goals": [Goal()]}, "empty"),
    ],
)
def test_bad_requests_fail_cleanly(graph, fields, words):
    node, clients, _ = graph
    req = Synthesize.Request(primitive="touch_right_hand", execute=False)
    for k, v in fields.items():
        setattr(req, k, v)
    res = call(node, clients["synthesize"], req)
    assert not res.success
    assert words in res.message, res.message
    assert len(res.trajectory.points) == 0
    # ... and the node keeps serving.
    assert call(node, clients["list"], ListPrimitives.Request()).names


def test_recognize_real_demonstrations(graph):
    from motion_primitive_pkg.demonstrations import demonstrations, joint_names
    from motion_primitive_pkg.primitive_server_node import trajectory_message

    node, clients, _ = graph
    names = tuple(joint_names())
    for primitive in ("touch_right_hand", "walk"):
        demo = demonstrations(primitive)[0]
        # Observed at 50 frames/s: the server resamples to the primitive's 100 frames/s.
        req = Recognize.Request(trajectory=trajectory_message(names, demo[::2], 50.0))
        res = call(node, clients["recognize"], req)
        assert res.success, res.message
        assert res.primitives[0] == primitive
        assert list(res.log_likelihood_per_frame) == sorted(
            res.log_likelihood_per_frame, reverse=True
        )
    bad = call(node, clients["recognize"], Recognize.Request())
    assert not bad.success and "2 points" in bad.message


def test_server_still_alive_and_logged(server):
    assert server.poll() is None
    log = server.log_path.read_text()
    assert "primitives" in log and "synthesize:" in log


def test_motion_starts_at_rest_at_the_current_posture(graph):
    """With /joint_states, a motion begins where the robot is, at rest, and a transfer at
    most transfer.max_speed brings it to the motion's own start (issue 9: pinning the
    motion's first frames there instead whipped the shoulder at 8.7 rad/s)."""
    import numpy as np
    from sensor_msgs.msg import JointState

    from primitive_wbc.params import load_params
    from primitive_wbc.robot import SEATED_POSTURE, joint_names, load_pinocchio_model

    node, clients, received = graph
    names = joint_names(load_pinocchio_model())
    current = {n: SEATED_POSTURE.get(n, 0.0) for n in names}
    current["right_shoulder_pitch_joint"] = 0.2  # the demonstrations begin far from this
    pub = node.create_publisher(JointState, topics.JOINT_STATES, 10)
    wait_matched(node, pub)
    try:
        msg = JointState(name=names, position=[current[n] for n in names])
        for _ in range(20):
            pub.publish(msg)
            spin_for(node, 0.05)
        req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
        res = call(node, clients["synthesize"], req)
        assert res.success, res.message
        traj_names = list(res.trajectory.joint_names)
        first = res.trajectory.points[0]
        for n in traj_names:
            assert first.positions[traj_names.index(n)] == pytest.approx(current[n], abs=1e-3), n
        k = traj_names.index("right_shoulder_pitch_joint")
        assert abs(res.trajectory.points[1].positions[k] - 0.2) < 5e-3  # at rest
        # ...and still ends where the primitive goes (the arm raised, not left at 0.2)
        assert res.trajectory.points[-1].positions[k] < -0.5
        assert "a transfer of" in res.message
        # no joint faster than the transfer's limit until the motion proper starts, nor
        # anywhere near the 8.7 rad/s of a pinned start
        P = np.array([p.positions for p in res.trajectory.points])
        speed = np.abs(np.diff(P, axis=0)).max(axis=1) * 100.0  # rad/s at 100 frames/s
        n_transfer = int(res.message.split("a transfer of ")[1].split()[0])
        limit = load_params("primitive_server")["transfer"]["max_speed"]
        assert 0.3 * 100 <= n_transfer and speed[:n_transfer].max() <= limit * 1.001
        assert speed.max() < 6.0, speed.max()
        # executed: published for the controller (transient local) as answered; no /clock,
        # so stamp zero = start at the controller's next tick
        req.execute = True
        res = call(node, clients["synthesize"], req)
        assert res.success, res.message
        end = time.monotonic() + 10
        while not received and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert received, "no trajectory on /reference_trajectory"
        pub = received[-1]
        assert pub.header.stamp.sec == 0 and pub.header.stamp.nanosec == 0
        assert list(pub.points[0].positions) == list(res.trajectory.points[0].positions)
        assert list(pub.points[-1].positions) == list(res.trajectory.points[-1].positions)
    finally:
        node.destroy_publisher(pub)
        # later tests must not inherit the anchor: publish nothing more; the server keeps
        # the last state, which is the seated posture these tests assume anyway


def test_touch_with_a_normal_ends_in_a_slow_guarded_approach(graph):
    """With a surface normal, the hand arrives 3 cm out and creeps in at <= 5 mm/s."""
    import numpy as np

    from motion_primitive_pkg.goals import ReachIK
    from primitive_wbc.params import load_params

    node, clients, _ = graph
    approach = load_params("primitive_server")["approach"]
    point = np.array([0.62, -0.16, 0.70])  # sphere centre 1 cm into the wall at x = 0.63 - r
    req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
    g = Goal(frame=-1, link="right_hand_contact")
    g.point.x, g.point.y, g.point.z = point.tolist()
    g.normal.x = -1.0
    req.goals = [g]
    res = call(node, clients["synthesize"], req)
    assert res.success, res.message
    pts = res.trajectory.points
    assert len(pts) > 101 + 100 * approach["distance"] / approach["speed"] * 0.9
    ik = ReachIK()
    # the joints the trajectory leaves out are held (seated posture)
    from primitive_wbc.robot import SEATED_POSTURE, posture_vector

    order = [ik.joint_names.index(n) for n in res.trajectory.joint_names]
    held = posture_vector(ik.joint_names, SEATED_POSTURE)

    def posture(point):
        q = held.copy()
        q[order] = point.positions
        return q

    hand = np.array([ik.frame_position(posture(p)) for p in pts])
    # the pre-contact frame: before the creep (settle + the creep's frames); a transfer from
    # the current posture (if an earlier test published one) may come first
    creep = math.ceil((approach["distance"] / approach["speed"] + approach["ramp"]) * 100)
    settle = int(round(100 * approach["settle"]))
    pre = len(pts) - 1 - settle - max(2, creep)
    assert pre >= 100
    np.testing.assert_allclose(hand[-1], point, atol=3e-3)
    np.testing.assert_allclose(hand[pre], point + [-approach["distance"], 0, 0], atol=3e-3)
    np.testing.assert_allclose(hand[pre + settle], hand[pre], atol=1e-9)  # at rest first
    creep_speed = np.linalg.norm(np.diff(hand[pre:], axis=0), axis=1) * 100.0
    assert creep_speed.max() < 1.1 * approach["speed"]
    # it arrives at the pre-contact posture at rest: no velocity jump into the creep
    v_end = np.abs(np.array(pts[pre].velocities)).max()
    assert v_end < 0.05, v_end
    bad = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
    g.frame = 10
    bad.goals = [g]
    res = call(node, clients["synthesize"], bad)
    assert not res.success and "last frame" in res.message


# ---------------------------------------------------------------------- issue 10
@pytest.mark.parametrize(
    "fields, words",
    [
        ({"w_d": 1e300}, "w_d"),
        ({"w_g": 1e300}, "w_g"),
        ({"w_g": float("inf")}, "w_g must be finite"),
        (
            {"goals": [Goal(frame=-1, joint_names=["right_elbow_joint"], positions=[0.5])] * 101},
            "exceed the limit",
        ),
    ],
)
def test_absurd_weights_and_too_many_goals_are_refused(graph, fields, words):
    node, clients, _ = graph
    req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
    for k, v in fields.items():
        setattr(req, k, v)
    res = call(node, clients["synthesize"], req)
    assert not res.success
    assert words in res.message, res.message
    assert len(res.trajectory.points) == 0


def test_readme_touch_example_is_reachable(graph):
    """README: ``primitive_wbc_goal touch 0.59 -0.16 0.70`` (was 0.62 -0.16 0.64: 3.4 cm
    out of the arm's reach without a normal)."""
    node, clients, _ = graph
    goal = Goal(frame=-1, link="right_hand_contact")
    goal.point.x, goal.point.y, goal.point.z = 0.59, -0.16, 0.70
    req = Synthesize.Request(primitive="touch_right_hand", goals=[goal], execute=False)
    res = call(node, clients["synthesize"], req)
    assert res.success, res.message


def test_a_missed_goal_is_not_a_success(graph):
    """A goal weight in range but far below the node precisions (<= 1e3 rad^-2) barely
    moves the motion: the goal is missed, and the answer says so with the measured error
    (was success: true)."""
    from primitive_wbc.params import load_params

    tol = load_params("primitive_server")["synthesis"]["goal_tolerance"]
    node, clients, received = graph
    n = len(received)
    req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, w_g=1.0)
    req.goals = [Goal(frame=-1, joint_names=["right_shoulder_pitch_joint"], positions=[-1.7])]
    res = call(node, clients["synthesize"], req)
    assert not res.success, res.message
    assert "goal 0 missed" in res.message and "right_shoulder_pitch_joint" in res.message
    assert res.goal_error_rad > tol
    assert len(res.trajectory.points) == 0
    spin_for(node, 0.3)
    assert len(received) == n  # execute = true, but nothing was published


def test_recognize_is_bounded(graph):
    from primitive_wbc.params import load_params

    limit = load_params("primitive_server")["recognition"]["max_samples"]
    node, clients, _ = graph
    names = ["right_elbow_joint"]
    big = JointTrajectory(joint_names=names)
    big.points = [
        JointTrajectoryPoint(positions=[0.0], time_from_start=Duration(sec=0, nanosec=k * 1000))
        for k in range(limit + 1)
    ]
    t0 = time.monotonic()
    res = call(node, clients["recognize"], Recognize.Request(trajectory=big))
    assert not res.success and "recognition.max_samples" in res.message, res.message
    assert time.monotonic() - t0 < 10.0
    # two points a day apart: 8.6e6 frames once resampled to 100 frames/s
    from motion_primitive_pkg.demonstrations import joint_names

    every = joint_names()
    long = JointTrajectory(joint_names=every)
    long.points = [
        JointTrajectoryPoint(positions=[0.0] * len(every), time_from_start=Duration(sec=s))
        for s in (0, 86400)
    ]
    res = call(node, clients["recognize"], Recognize.Request(trajectory=long))
    assert not res.success and "spans" in res.message, res.message


def set_parameter(node, name, value):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, "primitive_server")
    assert client.wait_for_services(timeout_sec=10.0)
    future = client.set_parameters([Parameter(name, value=value)])
    rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
    assert future.done()
    return future.result().results[0]


@pytest.mark.parametrize(
    "name, value",
    [
        ("synthesis.w_g", -1.0),
        ("synthesis.max_duration", -1.0),
        ("synthesis.w_d", float("nan")),
        ("synthesis.goal_tolerance", 0.0),
        ("library", "/tmp/other.npz"),
    ],
)
def test_bad_runtime_parameters_are_refused(graph, name, value):
    node, clients, _ = graph
    result = set_parameter(node, name, value)
    assert not result.successful
    assert name in result.reason, result.reason
    # ... and the server still answers with its old values
    req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
    assert call(node, clients["synthesize"], req).success


def test_a_valid_runtime_parameter_applies_to_the_next_request(graph):
    node, clients, _ = graph
    req = Synthesize.Request(primitive="touch_right_hand", duration=3.0, execute=False)
    try:
        assert set_parameter(node, "synthesis.max_duration", 2.0).successful
        res = call(node, clients["synthesize"], req)
        assert not res.success and "exceeds the limit 2.0" in res.message, res.message
    finally:
        assert set_parameter(node, "synthesis.max_duration", 30.0).successful
    assert call(node, clients["synthesize"], req).success


def test_a_bad_parameter_at_startup_stops_the_server_with_its_name():
    env = isolated_ros_env(int(os.environ["ROS_DOMAIN_ID"]))
    proc = subprocess.run(
        [sys.executable, "-m", "motion_primitive_pkg.primitive_server_node"]
        + ["--ros-args", "-p", "synthesis.w_g:=-1.0"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode != 0
    assert "synthesis.w_g" in proc.stdout + proc.stderr, proc.stderr[-2000:]


def test_touch_goals_use_the_measured_pelvis_pose(graph):
    """A "touch here" point is in the world: with /base_state the IK places the hand there
    from the measured pelvis pose (a seated G1 pitches forward by degrees over a run), not
    from the configured one."""
    import numpy as np
    from nav_msgs.msg import Odometry

    from motion_primitive_pkg.goals import ReachIK
    from primitive_wbc.params import load_params
    from primitive_wbc.robot import SEATED_POSTURE, posture_vector

    node, clients, _ = graph
    pitch = np.radians(6.0)
    base = np.array([0.01, 0.0, 0.468, 0.0, np.sin(pitch / 2), 0.0, np.cos(pitch / 2)])
    odom = Odometry()
    p, o = odom.pose.pose.position, odom.pose.pose.orientation
    p.x, p.y, p.z = base[:3]
    o.x, o.y, o.z, o.w = base[3:]
    pub = node.create_publisher(Odometry, topics.BASE_STATE, 10)
    wait_matched(node, pub)
    try:
        for _ in range(20):
            pub.publish(odom)
            spin_for(node, 0.05)
        point = np.array([0.62, -0.16, 0.70])
        req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
        g = Goal(frame=-1, link="right_hand_contact")
        g.point.x, g.point.y, g.point.z = point.tolist()
        req.goals = [g]
        res = call(node, clients["synthesize"], req)
        assert res.success, res.message
        # with approach.clearance_passes (off by default: see the README), a guarded touch
        # from there keeps the hand behind the stand-off plane until the last frames before
        # the creep (without the clearance goals this motion crosses it by 3.7 cm mid-way)
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        cli = node.create_client(SetParameters, "/primitive_server/set_parameters")
        value = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=6)
        set_req = SetParameters.Request(
            parameters=[Parameter(name="approach.clearance_passes", value=value)]
        )
        assert call(node, cli, set_req).results[0].successful
        g.normal.x = -1.0
        req.goals = [g]
        req.duration = 3.0
        guarded = call(node, clients["synthesize"], req)
        assert guarded.success, guarded.message
    finally:
        if "cli" in locals():
            value = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=0)
            call(node, cli, SetParameters.Request(
                parameters=[Parameter(name="approach.clearance_passes", value=value)]
            ))  # fmt: skip
        # back to the upright pelvis for the tests after this one
        o.x, o.y, o.z, o.w = 0.0, 0.0, 0.0, 1.0
        p.x, p.y, p.z = load_params("primitive_server")["ik"]["base_position"]
        for _ in range(10):
            pub.publish(odom)
            spin_for(node, 0.05)
        node.destroy_publisher(pub)
    names = list(res.trajectory.joint_names)
    measured, upright = ReachIK(base[:3], base[3:]), ReachIK()
    q = posture_vector(measured.joint_names, SEATED_POSTURE)
    q[[measured.joint_names.index(n) for n in names]] = res.trajectory.points[-1].positions
    tol = load_params("primitive_server")["ik"]["tolerance"]
    assert np.linalg.norm(measured.frame_position(q) - point) < tol
    assert np.linalg.norm(upright.frame_position(q) - point) > 0.02  # the pose matters

    approach = load_params("primitive_server")["approach"]
    names = list(guarded.trajectory.joint_names)
    order = [measured.joint_names.index(n) for n in names]
    q = posture_vector(measured.joint_names, SEATED_POSTURE)
    hand = []
    for pt in guarded.trajectory.points:
        q[order] = pt.positions
        hand.append(measured.frame_position(q))
    hand = np.array(hand)
    creep = math.ceil((approach["distance"] / approach["speed"] + approach["ramp"]) * 100)
    before = len(hand) - 1 - int(round(100 * approach["settle"])) - max(2, creep)
    pre_x = point[0] - approach["distance"]  # the normal is -x
    from motion_primitive_pkg.plan import (
        CLEARANCE_END_FRAMES,
        CLEARANCE_SPACING,
        END_FRAMES,
    )

    # the frames that converge onto the end are free (and the grid spacing before them)
    free = before - CLEARANCE_END_FRAMES - len(END_FRAMES) - CLEARANCE_SPACING
    assert hand[:free, 0].max() <= pre_x + approach["clearance_tolerance"] + 1e-3
