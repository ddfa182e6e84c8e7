"""The fault suite of issue 10: hostile input, dead peers and restarts on the real graph.

Each case is data (:class:`Case`: a name, the fault, how it is injected); the runners inject
them and measure what happened from the recorded run, read back by the ``mcap`` reader (not
the nodes' own code):

- ``session`` cases are injected one after the other into one running graph (recorder,
  sim_bridge, primitive_server, torque_controller in lock-step, the scripted reach of
  :mod:`primitive_wbc.graph_runs` under way), each at a sim time of its own and observed for
  :data:`CASE_WINDOW_S` s of sim time. A marker (``/fault_marker``, std_msgs/String, recorded
  like every topic) separates the cases in the bag.
- ``process`` cases start a node or a CLI on its own with bad start-up input (parameters,
  damaged library, damaged bag) and check that it refuses with one clear line.
- ``recorder`` cases stop the recorder of a running graph by SIGINT, SIGTERM or SIGKILL and
  count, from the bag, the messages published before the signal that it does not hold.
- ``realtime``: the seated robot on sim_bridge's safe torque alone, no commands
  (:func:`run_without_controller`).

Per case, measured:

- ``unsafe``: in the case's window of ``/robot_state`` the base tilts more than
  :data:`TILT_LIMIT_DEG` from upright (from the pelvis quaternion), a joint moves faster than
  :data:`JOINT_RATE_LIMIT` rad/s, an applied effort exceeds its URDF limit, or a number is
  not finite.
- ``recovery_ms_sim``: sim time from the fault until the controller is back to normal: the
  first ``/torque_controller/diagnostics`` (20 Hz: 50 ms resolution) after the last abnormal
  one of the window, an abnormal one being a new QP fallback, a solve status other than 0 or
  a tracking error above :data:`TRACKING_BOUND_RAD`; 0 when none is abnormal, None when the
  controller never is normal again in the window.
- ``messages_lost``: in the window, physics steps missing from the recorded ``/robot_state``
  (a gap in the 1 ms stamps) plus applied commands (``loop.command_stamp``) of which the bag
  has no ``/joint_commands``.
- ``node_deaths``: graph processes that exited without being told to.
- ``tracebacks``: ``Traceback`` lines in any node log or CLI output of the case.

Pure Python except :class:`Injector` (rclpy in its own context).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from primitive_wbc import robot, topics

#: deg, largest base tilt from upright of a safe case
TILT_LIMIT_DEG = 5.0
#: rad/s, largest joint rate of a safe case
JOINT_RATE_LIMIT = 10.0
#: rad, max joint tracking error under which the controller counts as back to normal: the
#: scripted reach presses the hand into the wall, its reference ~0.2 rad beyond where the
#: wall stops the arm (undisturbed: 0.214-0.222 rad at most, measured in the session's
#: first window), so the bound is 0.25 rad
TRACKING_BOUND_RAD = 0.25
#: s, a jump of the state stamps larger than this is not counted as lost steps
MAX_GAP_S = 1.0
#: ms of sim time, the recovery goal
RECOVERY_GOAL_MS = 100.0
#: s of sim time each session case is observed after its fault
CASE_WINDOW_S = 0.4
#: topic of the markers that separate the session's cases in the bag
MARKER_TOPIC = "/fault_marker"

_NS = 1_000_000_000


@dataclass(frozen=True)
class Case:
    """One fault.

    Attributes
    ----------
    name
        Identifier (the table's first column, the marker text).
    fault
        What is done, in words.
    group
        ``session`` (injected into the running graph), ``process`` (a node or CLI started
        alone) or ``recorder`` (a graph whose recorder gets a signal).
    inject
        session: ``inject(injector, graph) -> dict``; process: ``inject(work_dir) -> dict``;
        recorder: the signal (``signal.SIGINT`` ...). The dict has ``refused`` (bool, or None
        when nothing is to refuse) and ``happened`` (words), optionally ``tracebacks``.
    quick
        Takes seconds: part of ``test/test_faults.py`` (the others only in the benchmark).
    missing
        What the case needs that is not on this branch yet (it is expected to fail until
        then; the test marks it xfail with this reason).
    """

    name: str
    fault: str
    group: str
    inject: Callable | int
    quick: bool = True
    missing: str | None = None


@dataclass
class Result:
    """What a case did, measured (see the module docstring)."""

    name: str
    fault: str
    happened: str = ""
    refused: bool | None = None
    node_deaths: int = 0
    unsafe: bool = False
    max_tilt_deg: float = 0.0
    max_joint_rate: float = 0.0  # rad/s
    max_effort_ratio: float = 0.0  # |effort| / URDF limit
    recovery_ms_sim: float | None = 0.0
    messages_lost: int = 0
    lost_on_kill: int | None = None  # recorder kill -9: what the bag lacks (reported apart)
    tracebacks: int = 0
    states: int = 0
    tracking_bound_rad: float = TRACKING_BOUND_RAD
    missing: str | None = None
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Every goal met: no death, safe, recovered within the goal, nothing lost, no
        traceback, and a bad input refused."""
        return (
            self.node_deaths == 0
            and not self.unsafe
            and self.recovery_ms_sim is not None
            and self.recovery_ms_sim <= RECOVERY_GOAL_MS
            and self.messages_lost == 0
            and self.tracebacks == 0
            and self.refused is not False
        )


# ---- reading a run back ------------------------------------------------------------------


def _ns(stamp) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def tilt_deg(qx: float, qy: float, qz: float, qw: float) -> float:
    """Angle (deg) between the body z axis of the unit quaternion (x, y, z, w) and world z."""
    n2 = qx * qx + qy * qy + qz * qz + qw * qw
    if not n2 > 0.0 or not math.isfinite(n2):
        return math.inf
    cos_t = 1.0 - 2.0 * (qx * qx + qy * qy) / n2
    return math.degrees(math.acos(min(max(cos_t, -1.0), 1.0)))


@dataclass
class Window:
    """The recorded messages of one case, in file order (see :func:`read_windows`)."""

    states: list = field(default_factory=list)  # (stamp ns, tilt deg, rate, ratio, finite, cmd)
    diags: list = field(default_factory=list)  # (stamp ns, ticks, fallbacks, status, err rad)
    commands: set = field(default_factory=set)  # stamps (ns) of recorded /joint_commands
    undecodable: int = 0  # recorded messages that are no valid message of their type


def read_windows(bag: Path | str) -> dict[str, Window]:
    """The bag's ``/robot_state``, diagnostics and commands split by the markers, in file
    order (the order the recorder wrote them: a reset world's stamps start again from 0, so
    sim time cannot split them). Key ``""``: before the first marker."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = Path(bag)
    path = sorted(bag.glob("*.mcap"))[0] if bag.is_dir() else bag
    model = robot.load_pinocchio_model()
    limits = dict(zip(robot.joint_names(model), robot.joint_limits(model)[2], strict=True))
    out: dict[str, Window] = {"": Window()}
    cur = out[""]
    wanted = [topics.ROBOT_STATE, topics.CONTROLLER_DIAGNOSTICS, topics.JOINT_COMMAND, MARKER_TOPIC]
    factory, decoders = DecoderFactory(), {}
    with open(path, "rb") as f:
        messages = list(make_reader(f).iter_messages(topics=wanted, log_time_order=False))
    for schema, channel, message in messages:
        if channel.id not in decoders:
            decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
        try:  # the fault cases record garbage on /robot_state: skipped, as the nodes do
            msg = decoders[channel.id](message.data)
        except Exception:  # noqa: BLE001
            cur.undecodable += 1
            continue
        topic = channel.topic
        if topic == MARKER_TOPIC:
            cur = out.setdefault(msg.data, Window())
        elif topic == topics.JOINT_COMMAND:
            cur.commands.add(_ns(msg.header.stamp))
        elif topic == topics.CONTROLLER_DIAGNOSTICS:
            cur.diags.append(
                (
                    _ns(msg.header.stamp),
                    int(msg.ticks),
                    int(msg.fallbacks),
                    int(msg.qp_status),
                    float(msg.tracking_error_max_rad),
                )
            )
        else:
            js, o = msg.joint_state, msg.base.pose.pose.orientation
            vel = np.abs(np.asarray(js.velocity, dtype=float))
            eff = np.asarray(js.effort, dtype=float)
            lim = np.array([limits.get(n, np.inf) for n in js.name])
            values = np.concatenate([np.asarray(js.position, float), vel, eff])
            cur.states.append(
                (
                    _ns(msg.header.stamp),
                    tilt_deg(o.x, o.y, o.z, o.w),
                    float(vel.max()) if vel.size else 0.0,
                    float(np.max(np.abs(eff) / lim)) if eff.size else 0.0,
                    bool(np.all(np.isfinite(values))),
                    _ns(msg.loop.command_stamp) if msg.loop.delay_steps >= 0 else None,
                )
            )
    return out


def measure(
    window: Window,
    prev_diag: tuple | None,
    commands: set,
    dt_ns: int = 1_000_000,
    t_fault_ns: int | None = None,
):
    """Safety, recovery and loss of one case's window (module docstring).

    ``t_fault_ns``: sim time of the fault (default: the window's first state; the marker
    goes out just before the fault, so that is a little early).

    ``prev_diag``: the last diagnostic before the window (for the fallback count);
    ``commands``: every recorded command stamp of the bag (a command may be written just
    before the marker that opens the window it was applied in)."""
    res: dict = {"states": len(window.states)}
    if window.states:
        res["max_tilt_deg"] = max(s[1] for s in window.states)
        res["max_joint_rate"] = max(s[2] for s in window.states)
        res["max_effort_ratio"] = max(s[3] for s in window.states)
        finite = all(s[4] for s in window.states)
        res["unsafe"] = (
            not finite
            or res["max_tilt_deg"] > TILT_LIMIT_DEG
            or res["max_joint_rate"] > JOINT_RATE_LIMIT
            or res["max_effort_ratio"] > 1.0 + 1e-9
        )
        stamps = sorted({s[0] for s in window.states})
        gaps = np.diff(stamps) // dt_ns - 1 if len(stamps) > 1 else np.zeros(0, int)
        # a jump of more than MAX_GAP_S is a foreign stamp (a peer's state) or a world
        # reset, not steps lost
        lost_steps = int(np.sum(gaps[(gaps > 0) & (gaps < MAX_GAP_S * _NS // dt_ns)]))
        lost_cmds = sum(1 for s in window.states if s[5] is not None and s[5] not in commands)
        res["messages_lost"] = lost_steps + lost_cmds
        t_fault = window.states[0][0]
    else:
        res.update(unsafe=False, messages_lost=0)
        t_fault = window.diags[0][0] if window.diags else 0
    bound = TRACKING_BOUND_RAD
    res["tracking_bound_rad"] = bound
    last_bad, first_good_after = None, None
    prev = prev_diag
    for d in window.diags:
        new_instance = prev is not None and d[1] < prev[1]
        new_fallback = prev is not None and not new_instance and d[2] > prev[2]
        bad = new_fallback or d[3] != 0 or d[4] > bound
        if bad:
            last_bad, first_good_after = d, None
        elif last_bad is not None and first_good_after is None:
            first_good_after = d
        prev = d
    if last_bad is None:
        res["recovery_ms_sim"] = 0.0
    elif first_good_after is None:
        res["recovery_ms_sim"] = None
    else:
        if t_fault_ns is not None:
            t_fault = t_fault_ns
        res["recovery_ms_sim"] = max(first_good_after[0] - t_fault, 0) / 1e6
    return res


def count_tracebacks(*texts: str) -> int:
    """``Traceback`` lines (Python) and ``[FATAL]`` lines (rclpy) in the texts."""
    return sum(t.count("Traceback (most recent call last)") + t.count("[FATAL]") for t in texts)


# ---- the graph's processes ---------------------------------------------------------------


def _proc(graph, name: str):
    return next(p for p in graph.procs if p.spec.name == name)


def restart_node(graph, name: str, sig: int = signal.SIGKILL, timeout: float = 120.0, spec=None):
    """Stop graph process ``name`` with ``sig``, then start it again (``spec``: a changed
    :class:`~primitive_wbc.bringup.NodeSpec`) in its place and wait until it is ready.

    The old log is kept as ``<name>.<n>.log``. Returns (exit status, s of wall time until
    ready)."""
    old = _proc(graph, name)
    index = graph.procs.index(old)
    if old.popen.poll() is None:  # (a node found dead is only started again)
        old.popen.send_signal(sig)
        try:
            old.popen.wait(timeout=30)
        except subprocess.TimeoutExpired:
            old.popen.kill()
            old.popen.wait()
    code = old.popen.returncode
    if old.log is not None:
        old.log.close()
        n = 1
        while old.log_path.with_suffix(f".{n}.log").exists():
            n += 1
        old.log_path.rename(old.log_path.with_suffix(f".{n}.log"))
    graph.procs.remove(old)
    t0 = time.monotonic()
    graph._launch(spec or old.spec)
    graph.procs.insert(index, graph.procs.pop())
    graph._wait([graph.procs[index]], timeout)
    return code, time.monotonic() - t0


def exited(graph) -> list[str]:
    """Names of the graph's processes that have exited."""
    return [p.spec.name for p in graph.procs if p.popen.poll() is not None]


def log_texts(log_dir: Path) -> dict[str, str]:
    """Every log file of a run (``<name>.log`` and kept ``<name>.<n>.log``)."""
    return {p.name: p.read_text(errors="replace") for p in sorted(Path(log_dir).glob("*.log"))}


class Injector:
    """An rclpy node on the graph's domain (own context) that sends the faults and follows
    sim time (``/clock``)."""

    def __init__(self, graph) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import String
        from trajectory_msgs.msg import JointTrajectory

        from primitive_wbc.node_utils import LATCHED_QOS, STREAM_QOS
        from primitive_wbc_interfaces.msg import RobotState

        self.graph = graph
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=graph.domain_id)
        self.node = rclpy.create_node("fault_injector", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.now = 0.0  # s, latest /clock
        self.advanced = 0.0  # s of sim time seen advancing (a world reset does not subtract)
        self.node.create_subscription(Clock, topics.CLOCK, self.clock_callback, 10)
        self.reach_pub = self.node.create_publisher(
            JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS
        )
        self.bad_pub = self.node.create_publisher(
            JointTrajectory, topics.REFERENCE_TRAJECTORY, LATCHED_QOS
        )
        self.state_pub = self.node.create_publisher(RobotState, topics.ROBOT_STATE, STREAM_QOS)
        self.marker_pub = self.node.create_publisher(String, MARKER_TOPIC, 10)
        self._String = String

    def clock_callback(self, msg) -> None:
        t = msg.clock.sec + 1e-9 * msg.clock.nanosec
        if t > self.now:
            self.advanced += t - self.now
        self.now = t

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return cond()

    def wait_advance(self, sim_s: float, timeout: float) -> bool:
        """Spin until sim time has advanced ``sim_s`` s (False on ``timeout`` s of wall)."""
        target = self.advanced + sim_s
        return self.spin_until(lambda: self.advanced >= target, timeout)

    def marker(self, text: str) -> None:
        self.marker_pub.publish(self._String(data=text))
        self.spin_for(0.02)

    def recorder_counts(self) -> dict:
        from std_srvs.srv import Trigger

        from primitive_wbc.recorder_node import COUNTS_SERVICE

        res = self.call(Trigger, COUNTS_SERVICE, Trigger.Request(), 5.0)
        return json.loads(res.message) if res is not None else {}

    def call(self, srv_type, name: str, request, timeout: float = 30.0):
        """The service's answer, or None (not available / no answer within ``timeout`` s)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not self.spin_until(client.service_is_ready, min(timeout, 20.0)):
                return None
            future = client.call_async(request)
            self.spin_until(future.done, timeout)
            return future.result() if future.done() else None
        finally:
            self.node.destroy_client(client)

    def set_parameter(self, node_name: str, name: str, value) -> tuple[bool, str]:
        """``ros2 param set``: (successful, reason); (False, "no answer") if none came."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        res = self.call(SetParameters, f"/{node_name}/set_parameters", req, 10.0)
        if res is None:
            return False, "no answer"
        return bool(res.results[0].successful), str(res.results[0].reason)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


# ---- session cases -----------------------------------------------------------------------


def _trajectory(names, times, positions, stamp_s: float = 0.0, **fields):
    """A JointTrajectory (positions rad at ``times`` s; ``fields``: velocities= ... per
    point), starting at sim time ``stamp_s`` (0: the controller's next tick)."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(round(stamp_s * 1e9)), _NS)
    msg.joint_names = list(names)
    for k, (tk, pk) in enumerate(zip(times, positions, strict=True)):
        pt = JointTrajectoryPoint(positions=[float(x) for x in pk])
        for key, rows in fields.items():
            setattr(pt, key, [float(x) for x in rows[k]])
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(int(round(tk * 1e9)), _NS)
        msg.points.append(pt)
    return msg


def _controller_log(graph) -> Path:
    return _proc(graph, "torque_controller").log_path


def _refused_trajectory(msg) -> Callable:
    """Publish ``msg`` (or what it returns, if callable: built when injected) on
    /reference_trajectory; refused if the controller logs a new
    ``rejected /reference_trajectory`` line (within 30 s of wall time)."""

    def inject(inj: Injector, graph) -> dict:
        log = _controller_log(graph)
        before = log.read_text().count("rejected /reference_trajectory")
        inj.bad_pub.publish(msg() if callable(msg) else msg)
        ok = inj.spin_until(
            lambda: log.read_text().count("rejected /reference_trajectory") > before, 30.0
        )
        lines = [ln for ln in log.read_text().splitlines() if "rejected /reference" in ln]
        reason = lines[-1].split("rejected /reference_trajectory: ")[-1] if ok else "accepted"
        return {"refused": ok, "happened": "refused: " + reason[:120] if ok else "accepted"}

    return inject


_ELBOW = "right_elbow_joint"


def _garbage_state(inj: Injector, graph) -> dict:
    """Random bytes and a truncated RobotState on /robot_state."""
    rng = np.random.default_rng(10)
    log = _controller_log(graph)
    before = log.read_text().count("/robot_state:")
    for n in (3, 16, 200, 5000):
        inj.state_pub.publish(bytes(rng.integers(0, 256, n, dtype=np.uint8)))
    inj.spin_for(0.2)
    ok = inj.spin_until(lambda: log.read_text().count("/robot_state:") > before, 10.0)
    return {"refused": ok, "happened": "dropped with a logged error" if ok else "no error logged"}


def _wild_stamp_state(inj: Injector, graph) -> dict:
    """A well-formed RobotState of the seated posture stamped 117 901 063 s (the stamp that
    made the recorder claim a 117 901 063 s bag)."""
    from primitive_wbc.graph_runs import seated_robot_state

    path = _controller_log(graph)
    words = ("went back in time", "held until it comes again")
    before = [path.read_text().count(w) for w in words]
    inj.state_pub.publish(seated_robot_state(117_901_063))
    # the controller's word on this state: a loaded machine takes more than a fixed 0.3 s
    # (no new line within 10 s: the log's throttle may have taken it; the log decides)
    inj.spin_until(lambda: [path.read_text().count(w) for w in words] != before, 10.0)
    log = path.read_text()
    new = [log.count(w) > b for w, b in zip(words, before, strict=True)]
    back, held = new if any(new) else (w in log for w in words)
    if back:
        happened = "controller took it as a later state, then held after the reset"
    elif held:  # FORWARD_JUMP_S: a peer's is seen once
        happened = "controller held the far-ahead state (seen once) and went on"
    else:
        happened = "no visible effect on the controller"
    return {"refused": happened.startswith("controller held"), "happened": happened}


def _stray_peer(inj: Injector, graph) -> dict:
    """A peer on the graph's domain publishing 200 valid-looking /joint_commands at 500 Hz."""
    from primitive_wbc.graph_runs import stray_publisher

    proc = stray_publisher(graph, count=200, rate_hz=500.0)
    try:
        proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    err = proc.stderr.read() if proc.stderr else ""
    return {
        "refused": None,
        "happened": f"stray peer sent 200 commands (exit {proc.returncode})",
        "tracebacks": count_tracebacks(err),
    }


def _bad_parameters(items: list[tuple[str, str, object]]) -> Callable:
    """``ros2 param set`` of each (node, name, value): refused if every one is unsuccessful
    with a reason."""

    def inject(inj: Injector, graph) -> dict:
        accepted = []
        for node, name, value in items:
            ok, reason = inj.set_parameter(node, name, value)
            if ok or not reason:
                accepted.append(f"{node} {name}={value}")
        if accepted:
            return {"refused": False, "happened": "accepted: " + ", ".join(accepted)}
        return {"refused": True, "happened": f"{len(items)} refused with a reason"}

    return inject


def _synthesize(fields: dict, words: str) -> Callable:
    """A Synthesize request with ``fields``; refused if success is false naming ``words``,
    then the server must still answer a good request."""

    def inject(inj: Injector, graph) -> dict:
        from primitive_wbc_interfaces.msg import Goal
        from primitive_wbc_interfaces.srv import Synthesize

        req = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
        req.goals = [Goal(frame=-1, joint_names=[_ELBOW], positions=[0.6])]
        for k, v in fields.items():
            setattr(req, k, v)
        t0 = time.monotonic()
        res = inj.call(Synthesize, topics.SYNTHESIZE, req, 60.0)
        wall = time.monotonic() - t0
        good = Synthesize.Request(primitive="touch_right_hand", duration=1.0, execute=False)
        after = inj.call(Synthesize, topics.SYNTHESIZE, good, 60.0)
        alive = after is not None and after.success
        if res is None:
            return {"refused": False, "happened": "no answer within 60 s"}
        refused = (not res.success) and words in res.message
        happened = (
            f"success false in {wall:.1f} s: {res.message[:100]}"
            if not res.success
            else "success true"
        )
        happened += "; next request served" if alive else "; next request NOT served"
        return {"refused": refused and alive, "happened": happened}

    return inject


def _huge_recognize(n: int) -> Callable:
    """A Recognize of ``n`` points; refused, the server still serves (the time to the answer
    includes this process's serialization of the request)."""

    def inject(inj: Injector, graph) -> dict:
        return _recognize_points(inj, n)

    return inject


def _recognize_points(inj: Injector, n: int) -> dict:
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from primitive_wbc_interfaces.srv import ListPrimitives, Recognize

    traj = JointTrajectory(joint_names=[_ELBOW])
    traj.points = [
        JointTrajectoryPoint(positions=[0.3], time_from_start=Duration(sec=k // 1000, nanosec=0))
        for k in range(n)
    ]
    t0 = time.monotonic()
    res = inj.call(Recognize, topics.RECOGNIZE, Recognize.Request(trajectory=traj), 60.0)
    wall = time.monotonic() - t0
    after = inj.call(ListPrimitives, topics.LIST_PRIMITIVES, ListPrimitives.Request(), 30.0)
    if res is None:
        return {"refused": False, "happened": "no answer within 60 s"}
    ok = not res.success and after is not None and len(after.names) > 0
    return {"refused": ok, "happened": f"success {res.success} in {wall:.1f} s: {res.message[:80]}"}


def _kill_restart(name: str) -> Callable:
    """kill -9 of graph node ``name`` during the run, then its restart."""

    def inject(inj: Injector, graph) -> dict:
        code, wall = restart_node(graph, name, signal.SIGKILL)
        window = f"{name}_restarted"
        inj.marker(window)  # the window starts here (the world waited or was reset)
        return {
            "refused": None,
            "happened": f"killed (status {code}), ready again in {wall:.0f} s of wall time",
            "window": window,
        }

    return inject


def session_cases() -> list[Case]:
    """The cases injected into one running graph, in order (kills and restarts last: a
    restarted sim_bridge starts its world again from sim time 0)."""
    nan_v = _trajectory([_ELBOW], [0.5, 1.0], [[0.3], [0.4]], velocities=[[0.0], [float("nan")]])
    # (accelerations are used, and checked, only with velocities: give both)
    inf_a = _trajectory(
        [_ELBOW],
        [0.5, 1.0],
        [[0.3], [0.4]],
        velocities=[[0.0], [0.0]],
        accelerations=[[0.0], [float("inf")]],
    )
    return [
        Case(
            "traj_unknown_joint",
            "/reference_trajectory naming a joint G1 does not have",
            "session",
            _refused_trajectory(_trajectory(["no_such_joint"], [0.5, 1.0], [[0.0], [0.1]])),
        ),
        Case(
            "traj_nan_velocity",
            "/reference_trajectory with a NaN velocity",
            "session",
            _refused_trajectory(nan_v),
        ),
        Case(
            "traj_inf_acceleration",
            "/reference_trajectory with an Inf acceleration (and finite velocities)",
            "session",
            _refused_trajectory(inf_a),
        ),
        Case(
            "traj_50_rad",
            "/reference_trajectory to 50 rad",
            "session",
            _refused_trajectory(_trajectory([_ELBOW], [0.5, 1.0], [[0.3], [50.0]])),
        ),
        Case(
            "traj_200k_points",
            "/reference_trajectory of 200 000 points",
            "session",
            _refused_trajectory(
                lambda: _trajectory([_ELBOW], np.arange(200_000) * 1e-3, np.full((200_000, 1), 0.3))
            ),
        ),
        Case("state_garbage", "random bytes on /robot_state", "session", _garbage_state),
        Case(
            "state_wild_stamp",
            "a well-formed /robot_state stamped 117 901 063 s from a peer",
            "session",
            _wild_stamp_state,
        ),
        Case(
            "stray_commands",
            "a peer on the domain publishing 200 /joint_commands",
            "session",
            _stray_peer,
        ),
        Case(
            "params_runtime_safety",
            "ros2 param set of invalid values: controller dt -1, diagnostics_period -1, "
            "server synthesis.w_g -1, synthesis.max_duration -1",
            "session",
            _bad_parameters(
                [
                    ("torque_controller", "dt", -1.0),
                    ("torque_controller", "diagnostics_period", -1.0),
                    ("primitive_server", "synthesis.w_g", -1.0),
                    ("primitive_server", "synthesis.max_duration", -1.0),
                ]
            ),
        ),
        Case(
            "params_runtime_bridge",
            "ros2 param set of sim_bridge scene.gravity 0.0 and step_mode realtime at run time",
            "session",
            _bad_parameters(
                [("sim_bridge", "scene.gravity", 0.0), ("sim_bridge", "step_mode", "realtime")]
            ),
        ),
        Case(
            "synthesize_absurd_w_d",
            "Synthesize with w_d 1e300",
            "session",
            _synthesize({"w_d": 1e300}, "w_d"),
        ),
        Case(
            "recognize_20k",
            "Recognize of 20 000 points (twice recognition.max_samples)",
            "session",
            _huge_recognize(20_000),
        ),
        Case(
            "recognize_100k",
            "Recognize of 100 000 points",
            "session",
            _huge_recognize(100_000),
            quick=False,
        ),
        Case(
            "kill_restart_server",
            "kill -9 of primitive_server during the run, restart",
            "session",
            _kill_restart("primitive_server"),
            quick=False,
        ),
        Case(
            "kill_restart_controller",
            "kill -9 of torque_controller during the reach, restart (lock-step: the world waits)",
            "session",
            _kill_restart("torque_controller"),
            quick=False,
        ),
        Case(
            "kill_restart_sim_bridge",
            "kill -9 of sim_bridge during the run, restart (a new world from sim time 0)",
            "session",
            _kill_restart("sim_bridge"),
            quick=False,
        ),
    ]


# ---- the session runner ------------------------------------------------------------------


def run_session(cases: list[Case], work: Path, name: str = "faults_session") -> list[Result]:
    """Inject ``cases`` one after the other into one running graph (module docstring);
    the graph stop at the end (SIGINT to each node, as Ctrl-C) is the case ``ctrl_c``."""
    from primitive_wbc.bringup import Graph
    from primitive_wbc.demo import experiment_specs
    from primitive_wbc.graph_runs import reach_trajectory

    work = Path(work)
    bag_dir, log_dir = work / "bags", work / f"logs_{name}"
    # separate processes: the faults are per node (kill -9 and restart of each, Ctrl-C of
    # each); the composed loop's process is the two nodes at once
    # the clearance term off: the cases are about the graph's recovery, not the motion, and
    # a plan with it costs seconds of CPU beside the cases' deadlines
    specs = experiment_specs(bag_dir, name, "consistent", layout="separate", clearance=False)
    graph = Graph(
        specs=specs,
        bag_dir=bag_dir,
        bag_name=name,
        log_dir=log_dir,
        release=False,
        ready_timeout=180.0,
    )
    obs: dict[str, dict] = {}
    deaths: dict[str, list[str]] = {}
    with graph:
        inj = Injector(graph)
        try:
            inj.reach_pub.publish(reach_trajectory())
            deadline = time.monotonic() + 180.0

            def matched() -> bool:
                if not any(
                    i.node_name == "torque_controller"
                    for i in inj.node.get_subscriptions_info_by_topic(topics.REFERENCE_TRAJECTORY)
                ):
                    return False
                inj.marker("start")  # again until the recorder, which discovers it, has one
                return inj.recorder_counts().get(MARKER_TOPIC, 0) > 0

            while not matched():
                if time.monotonic() > deadline:
                    raise RuntimeError("the controller or the recorder did not match the injector")
                inj.spin_for(0.2)
            graph.release_world()
            inj.wait_advance(0.8, 120.0)  # into the reach
            for case in cases:
                inj.marker(case.name)
                t_inject = inj.now  # s, the latest /clock (100 Hz): at most ~10 ms early
                try:
                    obs[case.name] = case.inject(inj, graph)
                    obs[case.name].setdefault("t_fault_ns", int(round(t_inject * 1e9)))
                except Exception as e:  # an injection that fails is a finding, not a crash
                    obs[case.name] = {"refused": None, "happened": f"injection failed: {e!r}"}
                if not inj.wait_advance(CASE_WINDOW_S, 60.0 + 40.0 * CASE_WINDOW_S):
                    obs[case.name]["happened"] += "; sim time stopped"
                deaths[case.name] = exited(graph)
                for dead in deaths[case.name]:  # keep the session going for the next cases
                    restart_node(graph, dead)
            inj.marker("stop")
        finally:
            inj.close()
        codes = graph.stop()
    logs = log_texts(log_dir)
    windows = read_windows(graph.bag_path)
    commands = set().union(*(w.commands for w in windows.values()))
    results = []
    prev = windows["start"].diags[-1] if windows.get("start") and windows["start"].diags else None
    for case in cases:
        o = obs.get(case.name, {"happened": "not run"})
        key = o.get("window", case.name)
        if key != case.name and windows.get(case.name) and windows[case.name].diags:
            prev = windows[case.name].diags[-1]  # the window opens after the restart
        w = windows.get(key, Window())
        t_fault = o.get("t_fault_ns") if key == case.name else None  # a restart: its window
        m = measure(w, prev, commands, t_fault_ns=t_fault)
        if w.diags:
            prev = w.diags[-1]
        results.append(
            Result(
                name=case.name,
                fault=case.fault,
                happened=o["happened"],
                refused=o.get("refused"),
                node_deaths=len(deaths.get(case.name, [])),
                tracebacks=o.get("tracebacks", 0),
                missing=case.missing,
                **m,
            )
        )
    # Ctrl-C of every node: exit status 0, no traceback or FATAL in any node log
    bad_exit = {k: v for k, v in codes.items() if v != 0}
    stop_window = windows.get("stop", Window())
    m = measure(stop_window, prev, commands)
    results.append(
        Result(
            name="ctrl_c_every_node",
            fault="SIGINT (Ctrl-C) to every node at the end of the session, recorder last",
            happened=f"exit statuses {codes}",
            refused=None,
            node_deaths=len(bad_exit),
            tracebacks=sum(count_tracebacks(t) for t in logs.values()),
            extra={"tracebacks_by_log": {k: count_tracebacks(t) for k, t in logs.items()}},
            **m,
        )
    )
    return results


# ---- process cases -----------------------------------------------------------------------


def _start_alone(argv: list[str], ready: str, timeout: float = 120.0) -> dict:
    """Run a node alone; it should exit (refusing its input). Returns its exit status (None
    if it came up: ``ready`` in its output, then it is stopped by SIGINT) and its output."""
    import tempfile

    from primitive_wbc.ros_env import isolated_ros_env

    with tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(argv, env=isolated_ros_env(), stdout=out, stderr=subprocess.STDOUT)
        end = time.monotonic() + timeout
        came_up = False
        while proc.poll() is None and time.monotonic() < end:
            out.seek(0)
            if ready in out.read():
                came_up = True
                break
            time.sleep(0.1)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        out.seek(0)
        text = out.read()
    return {"status": None if came_up else proc.returncode, "output": text}


def _node_argv(module: str, *params: str) -> list[str]:
    argv = [sys.executable, "-m", module, "--ros-args"]
    for p in params:
        argv += ["-p", p]
    return argv


_READY = {
    # the node's start-up line (a refusal also starts "sim_bridge: parameter ...")
    "sim_bridge_pkg.sim_bridge_node": "[sim_bridge]: sim_bridge: ",
    "wbc_controller_pkg.torque_controller_node": "torque_controller: mode",
    "motion_primitive_pkg.primitive_server_node": "primitives (",
}


def _startup_param(module: str, param: str) -> Callable:
    """Start ``module`` with ``-p param``: refused if it exits non-zero with a message naming
    the parameter and no traceback."""

    def inject(work: Path) -> dict:
        r = _start_alone(_node_argv(module, param), _READY[module])
        name = param.split(":=")[0]
        tb = count_tracebacks(r["output"])
        if r["status"] is None:
            return {"refused": False, "happened": "accepted: the node came up", "tracebacks": tb}
        lines = [ln for ln in r["output"].splitlines() if name in ln]
        refused = r["status"] != 0 and bool(lines)
        said = lines[-1].strip()[:110] if lines else r["output"].strip()[-110:]
        return {"refused": refused, "happened": f"exit {r['status']}: {said}", "tracebacks": tb}

    return inject


def _damaged_library(kind: str) -> Callable:
    """primitive_server with a damaged library file: refused if it exits 2 with one line
    naming the file."""

    def inject(work: Path) -> dict:
        from motion_primitive_pkg.library import default_library_path

        src = default_library_path()
        path = Path(work) / f"library_{kind}.npz"
        raw = bytearray(src.read_bytes())
        if kind == "flipped_bytes":
            mid = len(raw) // 2
            raw[mid : mid + 64] = bytes(b ^ 0xFF for b in raw[mid : mid + 64])
            path.write_bytes(bytes(raw))
        else:  # a JSON header that is a list, not an object
            np.savez(path, header=np.array("[]"))
        module = "motion_primitive_pkg.primitive_server_node"
        r = _start_alone(_node_argv(module, f"library:={path}"), _READY[module])
        tb = count_tracebacks(r["output"])
        named = [ln for ln in r["output"].splitlines() if str(path) in ln]
        refused = r["status"] == 2 and bool(named) and tb == 0
        said = named[-1].strip()[:110] if named else r["output"].strip()[-110:]
        return {"refused": refused, "happened": f"exit {r['status']}: {said}", "tracebacks": tb}

    return inject


def _damaged_bag(kind: str, bag: Path | None) -> Callable:
    """``primitive_wbc_bag_info`` on a copy of a recorded bag, damaged: refused if it reports
    the damage (non-zero exit) without a traceback."""

    def inject(work: Path) -> dict:
        import shutil

        from primitive_wbc.bringup import executable

        if bag is None or not Path(bag).is_dir():
            return {"refused": None, "happened": "no bag to damage (session not run)"}
        copy = Path(work) / f"bag_{kind}"
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(bag, copy)
        if kind == "metadata":
            (copy / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
        else:
            from mcap.reader import make_reader

            mcap = sorted(copy.glob("*.mcap"))[0]
            with open(mcap, "rb") as f:
                chunks = sorted(
                    make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
                )
            chunk = chunks[len(chunks) // 2]
            # chunk record: opcode u8, length u64, start u64, end u64, size u64, crc u32,
            # compression (u32 length + text), data length u64, then the data
            data = chunk.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8
            start = data + (chunk.compressed_size - 256) // 2
            raw = bytearray(mcap.read_bytes())
            noise = np.random.default_rng(3).integers(1, 256, 256, dtype=np.uint8)
            raw[start : start + 256] = (
                np.frombuffer(bytes(raw[start : start + 256]), np.uint8) ^ noise
            ).tobytes()
            mcap.write_bytes(bytes(raw))
        outs, statuses = [], []
        for tool in ("primitive_wbc_bag_info", "primitive_wbc_loop_check"):
            r = subprocess.run(
                [executable(tool), str(copy)], capture_output=True, text=True, timeout=300
            )
            outs.append(r.stdout + r.stderr)
            statuses.append(r.returncode)
        tb = count_tracebacks(*outs)
        refused = statuses[0] != 0 and tb == 0
        last = (outs[0].strip().splitlines() or [""])[-1][:100]
        return {
            "refused": refused,
            "happened": f"bag_info exit {statuses[0]}, loop_check exit {statuses[1]}: {last}",
            "tracebacks": tb,
        }

    return inject


def process_cases(bag: Path | None = None) -> list[Case]:
    """Start-up input, damaged files (``bag``: a recorded bag to damage copies of)."""
    sb, tc = "sim_bridge_pkg.sim_bridge_node", "wbc_controller_pkg.torque_controller_node"
    ps = "motion_primitive_pkg.primitive_server_node"
    return [
        Case(
            "startup_clip_torque_off",
            "sim_bridge -p scene.clip_torque:=false",
            "process",
            _startup_param(sb, "scene.clip_torque:=false"),
        ),
        Case(
            "startup_negative_dt",
            "sim_bridge -p scene.dt:=-0.001",
            "process",
            _startup_param(sb, "scene.dt:=-0.001"),
        ),
        Case(
            "startup_negative_timeout",
            "sim_bridge -p command_timeout:=-1.0",
            "process",
            _startup_param(sb, "command_timeout:=-1.0"),
        ),
        Case(
            "startup_controller_dt",
            "torque_controller -p dt:=-0.001",
            "process",
            _startup_param(tc, "dt:=-0.001"),
        ),
        Case(
            "startup_server_w_g",
            "primitive_server -p synthesis.w_g:=-1.0",
            "process",
            _startup_param(ps, "synthesis.w_g:=-1.0"),
        ),
        Case(
            "library_flipped_bytes",
            "primitive_server with 64 flipped bytes in its library",
            "process",
            _damaged_library("flipped_bytes"),
        ),
        Case(
            "library_header_list",
            "primitive_server with a library whose JSON header is []",
            "process",
            _damaged_library("header_list"),
        ),
        Case(
            "bag_damaged_chunk",
            "bag_info / loop_check on a bag with 256 corrupted bytes",
            "process",
            _damaged_bag("chunk", bag),
        ),
        Case(
            "bag_malformed_metadata",
            "bag_info / loop_check on a bag with a malformed metadata.yaml",
            "process",
            _damaged_bag("metadata", bag),
        ),
    ]


def run_process_case(case: Case, work: Path) -> Result:
    o = case.inject(Path(work))
    return Result(
        name=case.name,
        fault=case.fault,
        happened=o["happened"],
        refused=o.get("refused"),
        tracebacks=o.get("tracebacks", 0),
        missing=case.missing,
    )


# ---- recorder cases ----------------------------------------------------------------------


def recorder_cases() -> list[Case]:
    return [
        Case("recorder_sigint", "SIGINT to the recorder during the run", "recorder", signal.SIGINT),
        Case(
            "recorder_sigterm", "SIGTERM to the recorder during the run", "recorder", signal.SIGTERM
        ),
        Case(
            "recorder_kill9",
            "kill -9 of the recorder during the run, restart into a new bag",
            "recorder",
            signal.SIGKILL,
            quick=False,
        ),
    ]


def _recorded(bag: Path) -> tuple[set, set]:
    """(state stamps, command stamps) a bag holds (ns), read with the mcap reader; an
    unfinished file is read as far as it is intact."""
    from mcap.reader import NonSeekingReader
    from mcap_ros2.decoder import DecoderFactory

    states, cmds = set(), set()
    for path in sorted(Path(bag).glob("*.mcap")):
        with open(path, "rb") as f:
            reader = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
            try:
                for _, channel, _, msg in reader.iter_decoded_messages(
                    topics=[topics.ROBOT_STATE, topics.JOINT_COMMAND]
                ):
                    target = states if channel.topic == topics.ROBOT_STATE else cmds
                    target.add(_ns(msg.header.stamp))
            except Exception:  # noqa: BLE001 (a truncated tail: what was read counts)
                pass
    return states, cmds


def run_recorder_case(case: Case, work: Path, sim_s: float = 1.5) -> Result:
    """A scripted graph (no server); at ``sim_s`` the recorder gets ``case.inject``; the
    messages published before it (every state up to the sim time seen before the signal,
    and the command answering each) that the bag lacks are counted. After kill -9 the
    recorder is started again into a new bag, which must receive the run."""
    from primitive_wbc.graph_runs import reach_trajectory, run_scripted, scripted_graph

    work = Path(work)
    name = case.name
    log_dir = work / f"logs_{name}"
    graph = scripted_graph(work / "bags", name, log_dir=log_dir, layout="separate")
    res = Result(name=case.name, fault=case.fault, missing=case.missing)
    with graph:
        run_scripted(graph, sim_s, reach_trajectory())
        inj = Injector(graph)
        try:
            if not inj.spin_until(lambda: inj.now >= sim_s, 60.0):
                raise RuntimeError(f"{name}: no /clock at the injector")
            t_sig = inj.now  # every state up to this one was published before the signal
            rec = _proc(graph, "recorder")
            rec.popen.send_signal(case.inject)
            try:
                code = rec.popen.wait(timeout=60)
            except subprocess.TimeoutExpired:
                rec.popen.kill()
                code = rec.popen.wait()
            res.happened = f"recorder exit status {code}"
            second = None
            if case.inject == signal.SIGKILL:
                spec = rec.spec
                new_name = f"{name}_2"
                command = tuple(
                    f"bag_name:={new_name}" if c.startswith("bag_name:=") else c
                    for c in spec.command
                )
                restart_node(graph, "recorder", signal.SIGKILL, spec=replace(spec, command=command))
                inj.wait_advance(0.5, 60.0)
                second = Path(graph.bag_dir).resolve() / new_name
            else:
                inj.wait_advance(0.2, 60.0)
            deaths = [n for n in exited(graph) if n != "recorder" or case.inject == signal.SIGKILL]
        finally:
            inj.close()
        codes = graph.stop()
    states, cmds = _recorded(graph.bag_path)
    dt = 1_000_000
    expected = set(range(0, int(round(t_sig * 1e9)) + 1, dt))  # published before the signal
    expected_cmds = {s for s in expected if s < max(expected)}  # each answered (lock-step)
    lost = len(expected - states) + len(expected_cmds - cmds)
    if case.inject == signal.SIGKILL:
        res.lost_on_kill = lost
        s2, _ = _recorded(second) if second else (set(), set())
        res.extra["second_bag_states"] = len(s2)
        total = len(expected) + len(expected_cmds)
        res.happened += f"; first bag lacks {lost} of the {total} messages before the kill"
        res.happened += f"; the restarted recorder recorded {len(s2)} states"
        res.refused = None
        res.node_deaths = len([n for n in deaths if n != "recorder"]) + (0 if s2 else 1)
    else:
        res.messages_lost = lost
        res.node_deaths = len(deaths)
        res.happened += f"; bag lacks {lost} of {len(expected) + len(expected_cmds)} messages"
    res.extra["t_signal_s"] = t_sig
    res.extra["exit_codes"] = codes
    res.tracebacks = sum(count_tracebacks(t) for t in log_texts(log_dir).values())
    try:  # safety over the whole recorded run (an unfinished bag: as far as it is readable)
        m = measure(read_windows(graph.bag_path)[""], None, cmds)
        res.unsafe = m["unsafe"]
        for key in ("max_tilt_deg", "max_joint_rate", "max_effort_ratio"):
            setattr(res, key, m.get(key, 0.0))
    except Exception as e:  # noqa: BLE001
        res.extra["safety_not_measured"] = repr(e)
    res.states = len(states)
    return res


# ---- no controller: the bridge's safe torque alone ----------------------------------------

#: the case of :func:`run_without_controller` (it needs the bridge's safe hold)
NO_CONTROLLER = Case(
    "bridge_without_commands",
    "no /joint_commands (the controller dead or not started): sim_bridge in step_mode "
    "realtime for 3 s of sim time, its safe torque alone",
    "realtime",
    signal.SIGKILL,
)


def run_without_controller(work: Path, sim_s: float = 3.0) -> Result:
    """sim_bridge in real time with the recorder and no controller: the seated robot must
    stay seated on the bridge's safe torque for ``sim_s`` s of sim time.

    (A controller killed during a real-time run is the same fault from the moment its last
    command times out; on these 2 shared cores the real-time graph itself runs at a real-time
    factor of ~0.2 with commands up to 20 steps late, and the robot tipped 59 deg before the
    kill, so the bridge's safe torque is measured alone.)"""
    from primitive_wbc.graph_runs import run_scripted, scripted_graph

    case = NO_CONTROLLER
    work = Path(work)
    log_dir = work / f"logs_{case.name}"
    # separate processes: the bridge alone, without the controller (composed, it is inside)
    graph = scripted_graph(work / "bags", case.name, log_dir=log_dir, layout="separate")
    graph.specs = [
        replace(s, command=(*s.command, "-p", "step_mode:=realtime"))
        if s.name == "sim_bridge"
        else s
        for s in graph.specs
        if s.name != "torque_controller"
    ]
    res = Result(name=case.name, fault=case.fault, missing=case.missing)
    with graph:
        run_scripted(graph, sim_s)
        deaths = exited(graph)
        graph.stop()
    windows = read_windows(graph.bag_path)
    m = measure(windows[""], None, set())
    m["recovery_ms_sim"] = 0.0  # nothing to recover to without a controller
    stamps = [st[0] for st in windows[""].states]
    # the sim time the recorded states cover (real time on a loaded machine: the recorder may
    # miss some of the 1 kHz states, which is not what this case measures)
    res.extra["sim_span_s"] = (max(stamps) - min(stamps)) * 1e-9 if stamps else 0.0
    for key, value in m.items():
        setattr(res, key, value)
    res.node_deaths = len(deaths)
    res.happened = (
        f"over {sim_s:g} s without commands: tilt {m.get('max_tilt_deg', 0.0):.1f} deg, "
        f"joint rate {m.get('max_joint_rate', 0.0):.2f} rad/s"
    )
    res.tracebacks = sum(count_tracebacks(t) for t in log_texts(log_dir).values())
    return res


# ---- summary -----------------------------------------------------------------------------


def summary(results: list[Result]) -> dict:
    """The figures of ``results/bench/faults.json`` (goals: 0, 0, <= 100, 0, 0)."""
    rec = [r.recovery_ms_sim for r in results]
    return {
        "cases": len(results),
        "node_deaths": sum(r.node_deaths for r in results),
        "unsafe": sum(bool(r.unsafe) for r in results),
        "max_recovery_ms_sim": None if any(x is None for x in rec) else max(rec, default=0.0),
        "messages_lost_before_stop": sum(r.messages_lost for r in results),
        "tracebacks": sum(r.tracebacks for r in results),
        "not_refused": [r.name for r in results if r.refused is False],
        "failed": [r.name for r in results if not r.ok],
        "lost_on_recorder_kill9": [r.lost_on_kill for r in results if r.lost_on_kill is not None],
    }


def markdown(results: list[Result], doc: dict) -> str:
    """``results/faults.md``: one row per case."""
    lines = [
        "# Fault suite (issue 10)",
        "",
        f"`bench/bench_faults.py`: {doc['cases']} cases; node deaths {doc['node_deaths']}, "
        f"unsafe {doc['unsafe']}, max recovery {doc['max_recovery_ms_sim']} ms (sim), "
        f"messages lost before a stop {doc['messages_lost_before_stop']}, tracebacks "
        f"{doc['tracebacks']}. Unsafe: tilt > {TILT_LIMIT_DEG:g} deg, a joint > "
        f"{JOINT_RATE_LIMIT:g} rad/s or an effort beyond its URDF limit in the case's "
        f"recorded /robot_state; recovery: sim time until no new fallback and tracking "
        f"error < {TRACKING_BOUND_RAD:g} rad (diagnostics at 20 Hz).",
        "",
        "| case | fault | what happened | refused | unsafe (tilt deg, rate rad/s, effort/limit) "
        "| recovery ms (sim) | messages lost | ok | waits for |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        ref = {None: "-", True: "yes", False: "NO"}[r.refused]
        unsafe = (
            f"{'UNSAFE' if r.unsafe else 'no'} ({r.max_tilt_deg:.2f}, {r.max_joint_rate:.2f}, "
            f"{r.max_effort_ratio:.2f})"
            if r.states
            else "-"
        )
        rec = "not recovered" if r.recovery_ms_sim is None else f"{r.recovery_ms_sim:.0f}"
        lost = f"{r.messages_lost}" + (f" (kill -9: {r.lost_on_kill})" if r.lost_on_kill else "")
        happened = r.happened.replace("|", "/")
        lines.append(
            f"| {r.name} | {r.fault} | {happened} | {ref} | {unsafe} | {rec} | {lost} | "
            f"{'yes' if r.ok else 'NO'} | {r.missing or ''} |"
        )
    return "\n".join(lines) + "\n"
