"""Node tests of sim_bridge on a real rclpy graph: the bridge runs in its own process.

Lock-step bridge (started once per module; a command answers the state whose stamp it
carries, see :mod:`sim_bridge_pkg.sim_bridge_node`), a real-time bridge and one with the
standing scene's parameter file, each with ``python -m sim_bridge_pkg.sim_bridge_node`` on a DDS
domain of its own (localhost only) that no other participant uses when the test starts:
other test runs on the machine may start bridges too.
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rclpy
import rclpy.executors
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

from primitive_wbc import robot, topics
from primitive_wbc.params import load_params
from primitive_wbc.recording import clock_stamp_ns
from primitive_wbc.ros_env import claim_domain, isolated_ros_env, stop_process
from primitive_wbc_interfaces.msg import ContactWrenches, RobotState
from sim_bridge_pkg.simulator import load_scene_config

TIMEOUT = 0.2  # s, the real-time bridge's largest command age (200 steps: the test's
# Python client answers a 1 kHz stream late on a loaded machine, by a measured delay)
NO_TIMEOUT = 3600.0  # s, the module's lock-step bridge: a test client pauses between tests
SCENE = load_scene_config()
JOINTS = robot.joint_names(robot.load_pinocchio_model())


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def start_bridge(log: Path, *params: str, domain_id: int | None = None) -> subprocess.Popen:
    args = [sys.executable, "-m", "sim_bridge_pkg.sim_bridge_node", "--ros-args"]
    for p in params:
        args += ["-p", p]
    env = isolated_ros_env(domain_id)
    with open(log, "w") as out:
        return subprocess.Popen(args, env=env, stdout=out, stderr=subprocess.STDOUT)


def stop_bridge(proc: subprocess.Popen) -> int:
    return stop_process(proc)


def _decoded_view(name: str) -> property:
    """A Client's view of the states taken, each deserialized at its first read."""

    def get(self):
        self._decoded()
        return getattr(self, name)

    return property(get)


class Client(Node):
    """Test-side node: records every message of the bridge, sends commands, calls services."""

    def __init__(self, name: str, context=None):
        super().__init__(name, context=context)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        # from /robot_state, every step: its joint state, base odometry and contact wrenches,
        # taken raw (the stamp read off the CDR) and deserialized when a test reads them: a
        # client deserializing each 1 kHz state as it came fell behind the real-time bridge
        # beside two busy loops, and all its answers came older than command_timeout
        self._raw_states: list[bytes] = []
        self._latest_ns = -1
        self._joint_states: list[JointState] = []
        self._loop: list = []  # LoopStatus of every state
        self._base: list[Odometry] = []
        self._base_by_stamp: dict[int, Odometry] = {}
        self._wrenches: list[ContactWrenches] = []
        self.clock: list[int] = []
        # the standard topics (every standard_topics_every steps)
        self.standard_js: list[JointState] = []
        self.standard_base: list[Odometry] = []
        self.create_subscription(RobotState, topics.ROBOT_STATE, self.state_callback, qos, raw=True)
        self.create_subscription(Clock, topics.CLOCK, self.clock_callback, qos)
        self.create_subscription(JointState, topics.JOINT_STATES, self.standard_js.append, qos)
        self.create_subscription(Odometry, topics.BASE_STATE, self.standard_base.append, qos)
        self.cmd_pub = self.create_publisher(JointState, topics.JOINT_COMMAND, qos)
        self.reset_cli = self.create_client(Trigger, topics.SIM_RESET)
        self.pause_cli = self.create_client(SetBool, topics.SIM_PAUSE)
        self.exe = rclpy.executors.SingleThreadedExecutor(context=context)
        self.exe.add_node(self)

    def state_callback(self, data: bytes):
        self._raw_states.append(data)
        self._latest_ns = clock_stamp_ns(data)  # the Header's stamp leads the CDR

    def _decoded(self) -> None:
        """Deserialize the states taken since the last read."""
        for data in self._raw_states[len(self._joint_states) :]:
            m = deserialize_message(data, RobotState)
            self._joint_states.append(m.joint_state)
            self._loop.append(m.loop)
            self._base.append(m.base)
            self._base_by_stamp[stamp_ns(m.header.stamp)] = m.base
            self._wrenches.append(m.contacts)

    joint_states = _decoded_view("_joint_states")
    loop = _decoded_view("_loop")
    base = _decoded_view("_base")
    base_by_stamp = _decoded_view("_base_by_stamp")
    wrenches = _decoded_view("_wrenches")

    def clock_callback(self, m):
        self.clock.append(stamp_ns(m.clock))

    def spin_until(self, pred, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            self.exe.spin_once(timeout_sec=0.01)
        return pred()

    def latest_stamp(self) -> int:
        if self._latest_ns < 0:
            raise IndexError("no /robot_state taken yet")
        return self._latest_ns

    def command(self, effort, names=None, stamp_ns: int | None = None) -> None:
        """Publish a command answering the state ``stamp_ns`` (default: the latest one)."""
        msg = JointState()
        stamp = self.latest_stamp() if stamp_ns is None else stamp_ns
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.name = list(JOINTS if names is None else names)
        msg.effort = [float(e) for e in effort]
        self.cmd_pub.publish(msg)

    def step(self, effort, names=None, timeout: float = 5.0) -> JointState:
        """Send one command and wait for the joint state of the next step."""
        before = self.latest_stamp()
        self.command(effort, names)
        assert self.spin_until(lambda: self.latest_stamp() > before, timeout), "no step"
        js = self.joint_states[-1]
        return js

    def settle(self, seconds: float = 0.3) -> None:
        """Spin for ``seconds``: whatever is in flight arrives."""
        self.spin_until(lambda: False, timeout=seconds)

    def call(self, client, request, timeout: float = 10.0):
        assert client.wait_for_service(timeout_sec=timeout)
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout)
        return future.result()


def free_domain() -> int:
    """A DDS domain of this test's own: claimed (:func:`claim_domain`'s lock: no graph of
    another test or benchmark on this machine takes it, where "nothing seen for 0.5 s" was
    not proof on a loaded machine) and on which no participant is seen for 0.5 s (a stray
    process of a killed run holds no lock)."""
    for _ in range(101):
        domain = claim_domain(new=True)
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=domain)
        try:
            probe = rclpy.create_node("sim_bridge_test_probe", context=context)
            busy = False
            deadline = time.monotonic() + 0.5
            while not busy and time.monotonic() < deadline:
                busy = any(n != "sim_bridge_test_probe" for n in probe.get_node_names())
                time.sleep(0.05)
            probe.destroy_node()
        finally:
            rclpy.try_shutdown(context=context)
        if not busy:
            return domain
    raise RuntimeError("no free DDS domain")


@pytest.fixture
def graph():
    """(rclpy context, domain id) of a free domain, shut down after the test."""
    domain = free_domain()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    yield context, domain
    rclpy.try_shutdown(context=context)


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    domain = free_domain()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    log = tmp_path_factory.mktemp("bridge") / "sim_bridge.log"
    client = Client("sim_bridge_test_client", context=context)  # first: if it fails, no orphan
    # the test answers by hand and pauses for seconds between tests: no lock-step timeout
    # (test_lockstep_timeout_holds_in_real_time_then_lockstep_resumes sets one)
    proc = start_bridge(
        log,
        "step_mode:=lockstep",
        f"command_timeout:={TIMEOUT}",
        f"lockstep_timeout:={NO_TIMEOUT}",
        domain_id=domain,
    )
    try:
        ok = client.spin_until(lambda: len(client.joint_states) > 0, timeout=60.0)
        assert ok, f"bridge never published: {log.read_text()[-2000:]}"
        assert client.spin_until(lambda: client.cmd_pub.get_subscription_count() > 0)
        yield client, proc, log
    finally:
        client.destroy_node()
        rclpy.try_shutdown(context=context)
        rc = stop_bridge(proc)
        assert rc == 0, f"bridge exit code {rc}: {log.read_text()[-2000:]}"


class ExpectedHold:
    """The bridge's safe hold, recomputed here from the published states (N m): joint PD to
    the posture of the state before the first hold step, plus g(q) (Pinocchio's rnea at
    the published q, zero velocity and acceleration) on the joints with no support link
    among their distal links, clipped to the URDF effort limits."""

    def __init__(self):
        import pinocchio as pin

        from sim_bridge_pkg import simulator as sm

        self.pin = pin
        self.model = robot.load_pinocchio_model()
        self.data = self.model.createData()
        q0 = np.zeros(self.model.nq)
        q0[:3], q0[6] = SCENE.base_position, 1.0
        q0[7:] = robot.posture_vector(JOINTS, SCENE.posture)
        q1 = q0.copy()
        for name, value in robot.REACH_POSTURE.items():
            q1[7 + JOINTS.index(name)] = value
        self.sm, self.postures = sm, [q0, q1]
        self.hold = load_params("sim_bridge")["hold"]
        kp, _ = self.gains(q0)
        assert kp.max() == self.hold["kp_max"] and kp.min() < 0.1 * self.hold["kp_max"]
        # joints with a support (feet, thighs, pelvis) below them: the legs; the rest is free
        legs = [n for n in JOINTS if n.split("_")[1] in ("hip", "knee", "ankle")]
        self.free = np.array([n not in legs for n in JOINTS], dtype=float)
        self.effort = robot.joint_limits(self.model)[2]

    def gains(self, q_capture: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inertia-capped gains over the configured postures and the one held."""
        h = self.hold
        postures = [*self.postures, q_capture]
        return self.sm.inertia_capped_gains(
            self.model, postures, SCENE.dt, h["kp_max"], h["kp_cap"], h["kd_cap"]
        )

    @staticmethod
    def q(js: JointState, base: Odometry) -> np.ndarray:
        p, o = base.pose.pose.position, base.pose.pose.orientation
        return np.concatenate([[p.x, p.y, p.z, o.x, o.y, o.z, o.w], js.position])

    def __call__(self, js: JointState, base: Odometry, capture: np.ndarray) -> np.ndarray:
        """The hold torque after state (js, base), holding configuration ``capture``."""
        q = self.q(js, base)
        kp, kd = self.gains(capture)
        zero = np.zeros(self.model.nv)
        g = self.pin.rnea(self.model, self.data, q, zero, zero)[6:]
        tau = self.free * g + kp * (capture[7:] - np.asarray(js.position))
        tau -= kd * np.asarray(js.velocity)
        return np.clip(tau, -self.effort, self.effort)


def hold_torque(js: JointState) -> np.ndarray:
    """A small joint PD to the current posture (N m): keeps commands valid and harmless."""
    return -5.0 * np.asarray(js.velocity)


def test_late_joiner_gets_state_and_description(bridge):
    client, proc, _ = bridge
    # lock-step, no command sent yet by anyone: the state is re-published while waiting
    n = len(client.joint_states)
    assert client.spin_until(lambda: len(client.joint_states) >= n + 2, timeout=2.0)
    js = client.joint_states[-1]
    assert list(js.name) == JOINTS
    assert stamp_ns(js.header.stamp) == 0
    q0 = robot.posture_vector(JOINTS, SCENE.posture)
    np.testing.assert_allclose(js.position, q0, atol=1e-9)  # rad, seated posture at t = 0
    # robot description: transient local, a subscriber that joins late still gets it
    got: list[str] = []
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    sub = client.create_subscription(String, topics.ROBOT_DESCRIPTION, got.append, latched)
    assert client.spin_until(lambda: len(got) > 0, timeout=5.0)
    assert "<robot" in got[0].data and robot.HAND_CONTACT_LINK in got[0].data
    client.destroy_subscription(sub)


def test_lockstep_n_commands_give_n_steps(bridge):
    client, _, _ = bridge
    client.call(client.reset_cli, Trigger.Request())
    assert client.spin_until(lambda: client.latest_stamp() == 0)
    start = client.latest_stamp()
    n_js, n_clock = len(client.joint_states), len(client.clock)
    n_w = len(client.wrenches)
    n_steps = 200
    js = client.joint_states[-1]
    for _ in range(n_steps):  # ping-pong
        js = client.step(hold_torque(js))
    assert client.latest_stamp() == start + n_steps * 1_000_000
    # every command answered the state before it: delay 0, nothing ignored
    loop = client.loop[-1]
    assert loop.delay_steps == 0
    assert stamp_ns(loop.command_stamp) == client.latest_stamp() - 1_000_000
    # a burst: 50 answers to the same state are one step; the other 49 are ignored
    ignored = loop.ignored_commands
    for _ in range(50):
        client.command(np.zeros(29))
    end = start + (n_steps + 1) * 1_000_000
    assert client.spin_until(lambda: client.latest_stamp() >= end)
    client.settle()  # nothing more arrives
    assert client.latest_stamp() == end
    # commands for any other state step nothing: late, zero, future, between two steps
    for stamp in (end - 1_000_000, 0, end + 1_000_000, end + 500_000, end - 7_000_000):
        client.command(np.zeros(29), stamp_ns=stamp)
    client.settle()
    assert client.latest_stamp() == end
    client.step(np.zeros(29))  # the counts arrive with the next state
    assert client.loop[-1].ignored_commands == ignored + 49 + 5
    assert client.loop[-1].rejected_commands == loop.rejected_commands
    assert client.loop[-1].delay_steps == 0
    n_steps += 2
    end = start + n_steps * 1_000_000
    # every step published once (the idle re-publication may repeat the last state only)
    stamps = [stamp_ns(m.header.stamp) for m in client.joint_states[n_js:]]
    new = sorted(set(stamps) - {start})
    assert new == [start + k * 1_000_000 for k in range(1, n_steps + 1)]
    # /clock: monotonic, every 10th step (config/sim_bridge.yaml: clock_every)
    clock = np.array(client.clock[n_clock:])
    assert np.all(np.diff(clock) >= 0)
    assert load_params("sim_bridge")["clock_every"] == 10
    assert set(np.unique(clock)) >= {t for t in new if (t // 1_000_000) % 10 == 0}
    # ... and only those, but for the steps the world idled at (re-published with /clock):
    # a stamp the client got more than once (any round trip slower than the idle period
    # adds one, so no fixed count: on a loaded machine more than 5 of 200)
    seen = Counter(stamps)
    idled = {t for t, n in seen.items() if n > 1} | {start}
    assert {int(c) for c in np.unique(clock) if c % 10_000_000 != 0} <= idled
    # wrenches: one message per step, a wrench per contact link
    msgs = client.wrenches[n_w:]
    assert {stamp_ns(m.header.stamp) for m in msgs} >= set(new)
    assert all(
        list(m.names) == list(SCENE.contact_links) and len(m.wrenches) == len(m.names) for m in msgs
    )
    # the standard topics: every 10th step (config/sim_bridge.yaml), the same content
    every = load_params("sim_bridge")["standard_topics_every"]
    assert every == 10
    by_stamp = {stamp_ns(m.header.stamp): m for m in client.joint_states[n_js:]}
    std = {
        stamp_ns(m.header.stamp): m for m in client.standard_js if stamp_ns(m.header.stamp) > start
    }
    tenth = {t for t in new if (t // 1_000_000) % every == 0}
    assert set(std) >= tenth  # and only those, but for steps the world idled at
    assert set(std) - tenth <= idled
    for t, m in std.items():
        assert list(m.position) == list(by_stamp[t].position)
        assert list(m.effort) == list(by_stamp[t].effort)
    base = {stamp_ns(m.header.stamp) for m in client.standard_base}
    assert set(std) <= base


def test_messages_names_and_units(bridge):
    client, _, _ = bridge
    client.call(client.reset_cli, Trigger.Request())
    assert client.spin_until(lambda: client.latest_stamp() == 0)
    ctl = GravityPDClient()
    js = client.joint_states[-1]
    for _ in range(1000):  # 1 s: past the PD's settling (see test_sim_core)
        js = client.step(ctl(client, js))
    t = client.latest_stamp()
    base = client.base_by_stamp[t]
    assert base.header.frame_id == "world" and base.child_frame_id == "pelvis"
    p, o = base.pose.pose.position, base.pose.pose.orientation
    assert abs(p.z - 0.4708) < 0.03  # m: the pelvis frame, seated (not the base COM)
    assert math.isclose(o.x**2 + o.y**2 + o.z**2 + o.w**2, 1.0, rel_tol=1e-9)
    # effort = the torque applied in the step = the last command
    np.testing.assert_allclose(js.effort, ctl.last, atol=1e-9)
    # the seated robot's weight is on feet and seat: wrench z in link frames -> world
    fz = 0.0
    msgs = client.wrenches
    assert client.spin_until(lambda: stamp_ns(msgs[-1].header.stamp) == t)
    for link, w in zip(msgs[-1].names, msgs[-1].wrenches, strict=True):
        f = np.array([w.force.x, w.force.y, w.force.z])
        fz += f @ link_rotation(js, base, link)[2]  # world z row of R
    mass = 33.342
    assert fz == pytest.approx(mass * 9.81, rel=0.02)  # N, as in the core test
    # the wall's share of each (a force plate's reading by link): nothing touches the wall
    assert msgs[-1].force_plate == "wall"
    assert len(msgs[-1].plate_wrenches) == len(msgs[-1].names)
    for w in msgs[-1].plate_wrenches:
        assert (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z) == (0,) * 6


def test_wall_share_of_the_hand_wrench_is_published(bridge):
    """Joint PD into the reach posture puts the fingertip on the wall: its wrench in
    /robot_state is all the wall's (``contacts.plate_wrenches``, the same link frame), and
    no other link gets a wall share. (The split itself, with another object on the hand:
    test_sim_core.)"""
    client, _, _ = bridge
    client.call(client.reset_cli, Trigger.Request())
    assert client.spin_until(lambda: client.latest_stamp() == 0)
    ctl = GravityPDClient(robot.REACH_POSTURE)
    js = client.joint_states[-1]
    for _ in range(1500):
        js = client.step(ctl(client, js))
    t = client.latest_stamp()
    msgs = client.wrenches
    assert client.spin_until(lambda: stamp_ns(msgs[-1].header.stamp) == t)
    m = msgs[-1]

    def six(w):
        return np.array([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])

    hand = list(m.names).index(robot.HAND_CONTACT_LINK)
    total, wall = six(m.wrenches[hand]), six(m.plate_wrenches[hand])
    assert np.linalg.norm(wall[:3]) > 5.0  # N: the PD presses the fingertip on the wall
    np.testing.assert_allclose(wall, total, atol=1e-12)
    for k, w in enumerate(m.plate_wrenches):
        if k != hand:
            assert not np.any(six(w)), m.names[k]


class GravityPDClient:
    """Gravity compensation + joint PD from the published state (the core's test baseline)."""

    def __init__(self, target: dict[str, float] | None = None):
        """PD to the seated posture, or to ``target`` (joint -> rad) on top of it."""
        from sim_bridge_pkg import simulator as sm

        self.model = robot.load_pinocchio_model()
        q = np.zeros(self.model.nq)
        q[:3] = SCENE.base_position
        q[6] = 1.0
        q[7:] = robot.posture_vector(JOINTS, SCENE.posture)
        q_target = q.copy()
        for name, value in (target or {}).items():
            q_target[7 + JOINTS.index(name)] = value
        kp, kd = sm.inertia_capped_gains(self.model, [q, q_target], SCENE.dt)
        self.pd = sm.GravityPD(self.model, q_target[7:], kp, kd)
        self.sm = sm
        self.last = np.zeros(29)

    def __call__(self, client: Client, js: JointState) -> np.ndarray:
        t = stamp_ns(js.header.stamp)
        assert client.spin_until(lambda: t in client.base_by_stamp)
        base = client.base_by_stamp[t]
        p, o = base.pose.pose.position, base.pose.pose.orientation
        tw = base.twist.twist
        q = np.concatenate([[p.x, p.y, p.z, o.x, o.y, o.z, o.w], js.position])
        v = np.concatenate(
            [
                [tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z],
                js.velocity,
            ]
        )
        state = self.sm.RobotState(time=t * 1e-9, q=q, v=v, tau=np.asarray(js.effort))
        self.last = self.pd(state)
        return self.last


def link_rotation(js: JointState, base: Odometry, link: str) -> np.ndarray:
    """World rotation of ``link`` from the published state (Pinocchio forward kinematics)."""
    import pinocchio as pin

    model = robot.load_pinocchio_model()
    data = model.createData()
    q = np.zeros(model.nq)
    p, o = base.pose.pose.position, base.pose.pose.orientation
    q[:7] = [p.x, p.y, p.z, o.x, o.y, o.z, o.w]
    q[7:] = [dict(zip(js.name, js.position, strict=True))[n] for n in JOINTS]
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId(link)].rotation


def test_bad_commands_rejected_node_stays_up(bridge):
    client, proc, log = bridge
    js = client.joint_states[-1]
    good = np.linspace(-1.0, 1.0, 29)  # N m, small
    js = client.step(good)
    np.testing.assert_allclose(js.effort, good, atol=1e-12)
    unknown = list(JOINTS)
    unknown[3] = "no_such_joint"
    nan = good.copy()
    nan[5] = np.nan
    bad = [
        (good, unknown),  # unknown name
        (good[:-1], JOINTS[:-1]),  # wrong length
        (np.append(good, 0.0), JOINTS),  # names and efforts differ in length
        (nan, None),  # non-finite
        (np.full(29, np.inf), None),
    ]
    rejected = client.loop[-1].rejected_commands
    before = client.latest_stamp()
    for effort, names in bad:  # each answers the current state, none is applied
        client.command(effort, names)
    # bytes that are no JointState (the bridge reads commands raw): rejected
    msg = JointState(name=list(JOINTS), effort=[0.0] * 29)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(before, 1_000_000_000)
    valid = serialize_message(msg)
    # (but the first, with the stamp of the current state: they answer it)
    for garbage in (valid[:6], valid[:-40], valid[:12] + b"\xff" * (len(valid) - 12)):
        client.cmd_pub.publish(garbage)
    client.settle()
    assert client.latest_stamp() == before  # lock-step: no valid answer, no step
    assert proc.poll() is None
    js = client.step(good)  # the first valid answer steps, with its own torque
    np.testing.assert_allclose(js.effort, good, atol=1e-12)
    assert client.loop[-1].rejected_commands == rejected + len(bad) + 3
    # by name, any order: a permuted valid command is applied joint by joint
    perm = np.random.default_rng(3).permutation(29)
    js = client.step(-good[perm], [JOINTS[k] for k in perm])
    np.testing.assert_allclose(js.effort, -good, atol=1e-12)
    text = log.read_text()
    assert "rejected /joint_commands: unknown joint names ['no_such_joint']" in text
    assert "rejected /joint_commands" in text and "non-finite" in text
    assert "rejected /joint_commands: not a valid JointState" in text


def test_lockstep_waits_for_a_valid_answer(bridge):
    """No timeout in lock-step: without a valid answer the world waits (it never steps on
    its own, with a stale command or a safe torque), however long and whatever arrives."""
    client, proc, log = bridge
    client.call(client.reset_cli, Trigger.Request())
    assert client.spin_until(lambda: client.latest_stamp() == 0)
    good = np.full(29, 0.5)
    client.step(good)
    t = client.latest_stamp()
    n_published = len(client.joint_states)
    for _ in range(60):
        client.command(good, ["nope"] * 29)  # invalid answers to the current state
        client.command(good, stamp_ns=t - 1_000_000)  # valid, for the state before
    client.settle(0.5)
    assert client.latest_stamp() == t
    # only idle re-publications of the same state (every idle_publish_period of wall time)
    assert {stamp_ns(js.header.stamp) for js in client.joint_states[n_published:]} <= {t}
    js = client.step(good)
    np.testing.assert_allclose(js.effort, good, atol=1e-12)
    assert client.loop[-1].delay_steps == 0
    assert "safe hold" not in log.read_text()


def test_pause_and_reset_services(bridge):
    client, proc, _ = bridge
    js = client.step(np.zeros(29))
    t = client.latest_stamp()
    assert t > 0
    res = client.call(client.pause_cli, SetBool.Request(data=True))
    assert res.success
    first = np.full(29, 0.25)
    client.command(first)  # the answer to the current state: held while paused
    for _ in range(5):
        client.command(np.zeros(29))  # more answers to the same state: ignored
    client.settle()
    assert client.latest_stamp() == t  # paused: commands do not step
    assert client.call(client.pause_cli, SetBool.Request(data=False)).success
    # resume: exactly one step, with the first answer
    assert client.spin_until(lambda: client.latest_stamp() == t + 1_000_000)
    client.settle()
    assert client.latest_stamp() == t + 1_000_000
    np.testing.assert_allclose(client.joint_states[-1].effort, first, atol=1e-12)
    assert stamp_ns(client.loop[-1].command_stamp) == t
    late = client.latest_stamp()
    res = client.call(client.reset_cli, Trigger.Request())
    assert res.success
    assert client.spin_until(lambda: client.latest_stamp() == 0)
    np.testing.assert_allclose(
        client.joint_states[-1].position, robot.posture_vector(JOINTS, SCENE.posture), atol=1e-9
    )
    assert client.loop[-1].delay_steps == -1  # the reset state: no command applied
    # a command for a state before the reset answers no state of the new run
    client.command(np.zeros(29), stamp_ns=late)
    client.settle()
    assert client.latest_stamp() == 0
    js = client.step(np.zeros(29))
    assert stamp_ns(js.header.stamp) == 1_000_000 and client.loop[-1].delay_steps == 0


def test_realtime_mode_rate_and_command_age(graph, tmp_path):
    """Free-running bridge: /clock advances at 1 kHz at most real time. Each step applies
    the newest command answering a state at most command_timeout old, and says which (its
    stamp) and how late (delay in steps); without one, the safe hold of the posture of that
    moment (delay -1)."""
    log = tmp_path / "sim_bridge_rt.log"
    context, domain = graph  # its own domain: the module's lock-step bridge is still running
    client = Client("sim_bridge_rt_client", context=context)
    proc = start_bridge(log, "step_mode:=realtime", f"command_timeout:={TIMEOUT}", domain_id=domain)
    try:
        assert client.spin_until(lambda: len(client.clock) > 0, timeout=60.0), log.read_text()
        t0_wall, t0_sim = time.monotonic(), client.clock[-1]
        client.settle(1.0)  # no command yet: the safe hold
        sent: dict[int, np.ndarray] = {}  # answered stamp -> effort
        deadline = time.monotonic() + 1.0
        answered = -1
        while time.monotonic() < deadline:  # answer the states as they come
            # take every state in flight, then answer the newest: a client that took one
            # message per answer fell ever further behind the 1 kHz stream on a loaded
            # machine, and every answer came older than command_timeout (none applied)
            client.exe.spin_once(timeout_sec=0.01)
            for _ in range(200):
                client.exe.spin_once(timeout_sec=0.0)
            stamp = client.latest_stamp()
            if stamp != answered:
                effort = 0.2 * np.sin(np.arange(29) + stamp * 1e-6)  # N m, one per state
                client.command(effort, stamp_ns=stamp)
                sent[stamp] = effort
                answered = stamp
        client.command(np.zeros(29), stamp_ns=client.latest_stamp() + 10**9)  # a future state
        client.settle(1.0)  # and then nothing: the hold again after command_timeout
        wall = time.monotonic() - t0_wall
        sim = (client.clock[-1] - t0_sim) * 1e-9
        rtf = sim / wall
        # never faster than real time; slower by whatever CPU share the machine leaves it
        # (0.09 measured with six busy processes on the 2 cores: not a defect of the bridge)
        assert 0.0 < rtf < 1.05, rtf
        stamps = np.array([stamp_ns(m.header.stamp) for m in client.joint_states])
        assert np.all(np.diff(stamps) > 0)
        by_stamp = {
            stamp_ns(m.header.stamp): (m, lp)
            for m, lp in zip(client.joint_states, client.loop, strict=True)
        }
        max_age = int(round(TIMEOUT / SCENE.dt))
        applied = damped = 0
        expected_hold = ExpectedHold()
        q_hold = None
        for s_ns, (m, lp) in sorted(by_stamp.items()):
            prev = by_stamp.get(s_ns - 1_000_000)
            if prev is None:
                q_hold = None
                continue
            if lp.delay_steps >= 0:
                q_hold = None  # a command: the next hold holds the posture of its start
            if lp.delay_steps < 0:  # the safe hold, from the state after step k-1
                assert stamp_ns(lp.command_stamp) == 0
                if prev[1].delay_steps >= 0 or s_ns == 1_000_000:  # a hold starts here:
                    base0 = client.base_by_stamp[s_ns - 1_000_000]
                    q_hold = expected_hold.q(prev[0], base0)  # the posture of that moment
                if q_hold is None:  # (the start of this hold was not received)
                    continue
                base = client.base_by_stamp[s_ns - 1_000_000]
                np.testing.assert_allclose(
                    m.effort, expected_hold(prev[0], base, q_hold), rtol=1e-6, atol=1e-6
                )
                damped += 1
                continue
            cmd = stamp_ns(lp.command_stamp)
            assert cmd in sent, "applied a command nobody sent"
            assert (s_ns - 1_000_000 - cmd) // 1_000_000 == lp.delay_steps <= max_age
            np.testing.assert_allclose(m.effort, sent[cmd], atol=1e-12)
            applied += 1
        assert applied > 50 and damped > 50, (applied, damped)
        assert by_stamp[stamps[-1]][1].delay_steps == -1  # the last: none young enough
        assert by_stamp[stamps[-1]][1].ignored_commands >= 1  # the future one
        assert "safe hold of the posture" in log.read_text()
    finally:
        client.destroy_node()
        assert stop_bridge(proc) == 0


def test_params_file_standing_scene(graph, tmp_path):
    """``--params-file config/sim_bridge_standing.yaml``: the standing scene's contacts."""
    from primitive_wbc.params import config_dir

    log = tmp_path / "sim_bridge_standing.log"
    context, domain = graph
    args = [sys.executable, "-m", "sim_bridge_pkg.sim_bridge_node", "--ros-args"]
    args += ["--params-file", str(config_dir() / "sim_bridge_standing.yaml")]
    client = Client("sim_bridge_standing_client", context=context)
    with open(log, "w") as out:
        proc = subprocess.Popen(
            args, env=isolated_ros_env(domain), stdout=out, stderr=subprocess.STDOUT
        )
    try:
        assert client.spin_until(lambda: len(client.base) > 0, timeout=60.0), log.read_text()
        assert client.base[-1].pose.pose.position.z == pytest.approx(0.8005, abs=1e-6)
        expected = ["left_ankle_roll_link", "right_ankle_roll_link", "right_hand_contact"]
        assert client.spin_until(lambda: len(client.wrenches) > 0, timeout=10.0)
        assert list(client.wrenches[-1].names) == expected
        # no wall: no instrumented object, no shares
        assert client.wrenches[-1].force_plate == ""
        assert len(client.wrenches[-1].plate_wrenches) == 0
        assert "seat False, wall False" in log.read_text()
    finally:
        client.destroy_node()
        assert stop_bridge(proc) == 0


def set_bridge_parameter(client: Client, name: str, value):
    """``ros2 param set /sim_bridge <name> <value>``: the SetParameters result."""
    from rcl_interfaces.msg import Parameter, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter as RclpyParameter

    cli = client.create_client(SetParameters, "/sim_bridge/set_parameters")
    try:
        msg = RclpyParameter(name, value=value).to_parameter_msg()
        req = SetParameters.Request(parameters=[Parameter(name=name, value=msg.value)])
        assert isinstance(req.parameters[0].value, ParameterValue)
        return client.call(cli, req).results[0]
    finally:
        client.destroy_client(cli)


@pytest.mark.parametrize(
    "name, value, reason",
    [
        ("scene.gravity", -1.62, "read-only"),  # the world is built once
        ("step_mode", "realtime", "read-only"),
        ("scene.clip_torque", False, "read-only"),
        ("command_timeout", -1.0, "out of range|must be > 0"),  # run-time, never negative
        ("lockstep_timeout", 0.0, "must be > 0"),
    ],
)
def test_read_only_and_unsafe_values_are_refused_at_run_time(bridge, name, value, reason):
    import re

    client, _, _ = bridge
    result = set_bridge_parameter(client, name, value)
    assert not result.successful and re.search(reason, result.reason), result.reason


def test_standard_topics_rate_applies_at_run_time(bridge):
    """``standard_topics_every`` set at run time: /joint_states every 4th step, then every
    10th again (lock-step, the test steps the world)."""
    client, _, _ = bridge
    client.call(client.reset_cli, Trigger.Request())  # lock-step from state 0 (not holding)

    def standard_steps(n: int, every: int) -> tuple[set[int], set[int]]:
        """(steps whose state went out once and on the standard topics, the steps taken that
        went out once: a state re-published while the bridge waited for the test's answer,
        which a loaded machine makes late, goes out on every topic and tells nothing)"""
        assert set_bridge_parameter(client, "standard_topics_every", every).successful
        client.settle(0.2)
        first = client.latest_stamp() // 1_000_000 + 1
        n_std, n_all = len(client.standard_js), len(client.joint_states)
        for _ in range(n):
            client.step(hold_torque(client.joint_states[-1]))
        client.settle(0.3)
        got = {stamp_ns(m.header.stamp) // 1_000_000 for m in client.standard_js[n_std:]}
        # the states the test answered (the last one is waiting: re-published when idle)
        steps = set(range(first, first + n - 1))
        # a state re-published while the bridge waited goes out on every topic: not a step
        counts: dict[int, int] = {}
        for m in client.joint_states[n_all:]:
            k = stamp_ns(m.header.stamp) // 1_000_000
            counts[k] = counts.get(k, 0) + 1
        once = {k for k in steps if counts.get(k, 0) == 1}
        assert len(once) >= len(steps) // 2, counts  # most answered in time: a real check
        return got & once, once

    try:
        got, steps = standard_steps(40, 4)
        assert got == {k for k in steps if k % 4 == 0}, sorted(got)
    finally:
        got, steps = standard_steps(40, 10)
    assert got == {k for k in steps if k % 10 == 0}, sorted(got)


def test_lockstep_timeout_holds_in_real_time_then_lockstep_resumes(bridge):
    """Lock-step, a controller answered and then stopped: after ``lockstep_timeout`` s (wall,
    set at run time to 0.5 s) the world steps by itself with the safe hold (delay -1), and
    the first valid answer to the current state brings lock-step back (the world waits)."""
    client, _, log = bridge
    client.call(client.reset_cli, Trigger.Request())
    assert set_bridge_parameter(client, "lockstep_timeout", 0.5).successful
    try:
        for _ in range(5):  # a controller answers: the timeout is armed
            client.step(hold_torque(client.joint_states[-1]))
        armed_at = client.latest_stamp()
        n0 = len(client.loop)
        client.settle(2.0)  # ... and is gone
        held = [lp for lp in client.loop[n0:] if lp.delay_steps < 0]
        assert client.latest_stamp() - armed_at > 100 * 1_000_000, "the world did not step"
        assert len(held) > 100 and all(stamp_ns(lp.command_stamp) == 0 for lp in held)
        assert "safe hold of the posture" in log.read_text()
        # the hold goes on (no new timeout can fire now) until a command young enough
        assert set_bridge_parameter(client, "lockstep_timeout", NO_TIMEOUT).successful
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and "lock-step resumed" not in log.read_text():
            client.command(hold_torque(client.joint_states[-1]))  # lags: an old state's
            client.spin_until(lambda: False, timeout=0.01)
        assert "lock-step resumed" in log.read_text()
        # lock-step again: the world waits for the answer to its state, then steps with it
        deadline = time.monotonic() + 60.0
        waiting = -1
        while client.latest_stamp() != waiting:  # the test client drains the hold's states
            assert time.monotonic() < deadline, "the world did not stop"
            waiting = client.latest_stamp()
            client.settle(0.5)
        client.step(hold_torque(client.joint_states[-1]))
        assert client.latest_stamp() == waiting + 1_000_000 and client.loop[-1].delay_steps == 0
    finally:
        assert set_bridge_parameter(client, "lockstep_timeout", NO_TIMEOUT).successful
        client.call(client.reset_cli, Trigger.Request())
