"""Faults and restarts on the whole graph (issue 10): the bring-up's four processes in
lock-step (recorder, sim_bridge, primitive_server, torque_controller), the controller killed
with SIGKILL and restarted; what the robot did is read back from the bag with the
independent ``mcap`` reader.

- Killed while the robot sits, and once mid-reach: sim_bridge's lock-step times out
  (``lockstep_timeout``, wall) and its safe hold (joint PD to the posture at the stop +
  gravity on the unsupported joints) keeps the robot seated for 5 s of sim time: base tilt
  change < 5 deg, no joint faster than 10 rad/s.
- primitive_server stamps each published trajectory with its absolute start (its /clock +
  ``trajectory_lead``). A controller restarted after a reach ended receives that latched
  trajectory and never replays it (logged), holding the measured posture; one restarted
  mid-reach joins it or holds, and says which and why.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from primitive_wbc import topics
from primitive_wbc.bringup import Graph
from primitive_wbc.demo import experiment_specs
from primitive_wbc.params import load_params

pytest.importorskip("pybullet")

HOLD_S = 5.0  # s of sim time under the bridge's safe hold
MID_REACH_HOLD_S = 2.0  # s of it mid-reach (the slow reach must still be under way after)


def _wait_resumed(logs, count: int, timeout: float = 120.0) -> None:
    """Until sim_bridge's log says lock-step resumed ``count`` times: a restarted controller
    answers only once it is up, which on a loaded machine takes seconds of wall time, while
    the bridge's hold runs on in real time."""
    log = logs / "sim_bridge.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and log.read_text().count("lock-step resumed") >= count:
            return
        time.sleep(0.05)
    raise AssertionError(f"lock-step not resumed {count} times within {timeout} s")


MAX_TILT_DEG = 5.0
MAX_JOINT_SPEED = 10.0  # rad/s
WALL = 180.0  # s, the longest any phase may take on a loaded machine
#: s, primitive_server's trajectory_lead
LEAD = float(load_params("primitive_server")["trajectory_lead"])


class Probe:
    """The test's own node: sim time from /clock, the Synthesize service."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rosgraph_msgs.msg import Clock

        from primitive_wbc_interfaces.msg import ControllerDiagnostics

        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("restart_probe", context=self.ctx)
        self.exe = SingleThreadedExecutor(context=self.ctx)
        self.exe.add_node(self.node)
        self.t = -1.0

        def clock_callback(msg) -> None:
            self.t = msg.clock.sec + 1e-9 * msg.clock.nanosec

        self.node.create_subscription(Clock, topics.CLOCK, clock_callback, 10)
        #: (ticks, sim stamp s) of each controller diagnostics report, in arrival order
        self.reports: list[tuple[int, float]] = []

        def diagnostics_callback(msg) -> None:
            s = msg.header.stamp
            self.reports.append((msg.ticks, s.sec + 1e-9 * s.nanosec))

        self.node.create_subscription(
            ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS, diagnostics_callback, 100
        )

    def wait_sim(self, t_s: float, graph: Graph | None = None) -> float:
        """Spin until sim time reaches ``t_s``; the sim time then."""
        deadline = time.monotonic() + WALL
        while self.t < t_s:
            assert time.monotonic() < deadline, f"sim time {self.t:.3f} s, waited for {t_s} s"
            self.exe.spin_once(timeout_sec=0.05)
            if graph is not None:
                graph.check_alive()
        return self.t

    def wait_answering(self, graph: Graph, since: int) -> float:
        """Spin until a restarted controller answers: its first report after the report
        ``since`` (``len(reports)`` before the kill) whose tick count went down (the new
        process counts from 0), and return its stamp, s of sim time. The restart's
        readiness is only the node's publisher; on a loaded machine the new process answers
        seconds later, while the bridge's hold runs on in real time."""
        deadline = time.monotonic() + WALL
        last = self.reports[since - 1][0] if since else 2**63
        k = since
        while True:
            for ticks, stamp in self.reports[k:]:
                if ticks < last:
                    return stamp
                last = ticks
            k = len(self.reports)
            assert time.monotonic() < deadline, "the restarted controller never answered"
            self.exe.spin_once(timeout_sec=0.05)
            graph.check_alive()

    def now(self) -> float:
        """The sim time now: spin until a /clock newer than the last one taken arrives (the
        probe does not spin while the test waits elsewhere, so ``t`` may be old)."""
        old = self.t
        deadline = time.monotonic() + WALL
        while self.t <= old:
            assert time.monotonic() < deadline, f"no /clock after {old:.3f} s"
            self.exe.spin_once(timeout_sec=0.05)
        for _ in range(20):  # the newest of those queued
            self.exe.spin_once(timeout_sec=0.0)
        return self.t

    def synthesize(self, duration: float):
        """The README's touch (a guarded approach onto the wall: it ends at rest, pressing);
        (sim time of the call, the stamped start, the end), s."""
        from geometry_msgs.msg import Point, Vector3

        from primitive_wbc_interfaces.msg import Goal
        from primitive_wbc_interfaces.srv import Synthesize

        req = Synthesize.Request(primitive="touch_right_hand", duration=duration, execute=True)
        goal = Goal(frame=-1, link="right_hand_contact", point=Point(x=0.59, y=-0.16, z=0.70))
        goal.normal = Vector3(x=-1.0, y=0.0, z=0.0)
        req.goals = [goal]
        cli = self.node.create_client(Synthesize, topics.SYNTHESIZE)
        try:
            assert cli.wait_for_service(timeout_sec=60.0)
            t_call = self.t
            fut = cli.call_async(req)
            deadline = time.monotonic() + WALL
            while not fut.done():
                assert time.monotonic() < deadline, "no answer from primitive_server"
                self.exe.spin_once(timeout_sec=0.05)
            res = fut.result()
        finally:
            self.node.destroy_client(cli)
        assert res.success, res.message
        stamp = res.trajectory.header.stamp
        start = stamp.sec + 1e-9 * stamp.nanosec
        end = res.trajectory.points[-1].time_from_start
        return t_call, start, start + end.sec + 1e-9 * end.nanosec

    def close(self) -> None:
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def read_states(bag) -> dict[str, np.ndarray]:
    """Every /robot_state of the bag (idle re-publications dropped): t (s), base tilt (deg),
    joint velocities (rad/s), the bridge's delay (steps; -1: the safe torque)."""
    from mcap_ros2.reader import read_ros2_messages

    rows: dict[int, tuple] = {}
    for m in read_ros2_messages(str(next(bag.glob("*.mcap"))), topics=[topics.ROBOT_STATE]):
        msg = m.ros_msg
        ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        o = msg.base.pose.pose.orientation
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (o.x**2 + o.y**2)))))
        rows[ns] = (tilt, np.abs(np.asarray(msg.joint_state.velocity)).max(), msg.loop.delay_steps)
    keys = sorted(rows)
    return {
        "t": np.array(keys) * 1e-9,
        "tilt": np.array([rows[k][0] for k in keys]),
        "speed": np.array([rows[k][1] for k in keys]),
        "delay": np.array([rows[k][2] for k in keys]),
    }


def window(states: dict, t0: float, t1: float) -> dict:
    keep = (states["t"] >= t0) & (states["t"] <= t1)
    return {k: v[keep] for k, v in states.items()}


@pytest.fixture
def graph(tmp_path):
    # separate processes: the controller is killed and restarted alone
    # restarts, not the motion: without the clearance term's seconds of CPU per plan
    specs = experiment_specs(
        tmp_path / "bags", "restart", "consistent", layout="separate", clearance=False
    )
    g = Graph(
        specs=specs,
        bag_dir=tmp_path / "bags",
        bag_name="restart",
        log_dir=tmp_path / "logs",
        ready_timeout=120,
    )
    with g:
        yield g


def test_controller_killed_and_restarted_robot_stays_seated(graph, tmp_path):
    logs = tmp_path / "logs"
    probe = Probe(graph.domain_id)
    phases: dict[str, tuple[float, float]] = {}
    try:
        # 1. a reach (stamped with its absolute start), then a restart after its end
        probe.wait_sim(1.0, graph)
        t_call, start, end = probe.synthesize(3.0)
        assert t_call - 0.05 <= start - LEAD <= probe.t + 0.05, (t_call, start, probe.t)
        probe.wait_sim(end + 0.5, graph)
        since = len(probe.reports)
        graph.kill("torque_controller")
        graph.restart("torque_controller")  # .1: receives the latched, ended reach
        probe.wait_answering(graph, since)  # (a quick one logs no hold to wait the end of)
        t_restart = probe.now()
        t_back = probe.wait_sim(t_restart + 2.0, graph)
        phases["restart after the reach"] = (t_restart, t_back)
        # 2. seated: the controller is killed; 5 s of sim time under the bridge's hold
        t_kill = probe.t
        since = len(probe.reports)
        graph.kill("torque_controller")
        phases["seated hold"] = (t_kill, probe.wait_sim(t_kill + HOLD_S))
        graph.restart("torque_controller")  # .2
        # a goal for a live controller: asked before it answers, the reach starts under the
        # bridge's real-time hold and is well under way when the controller sees it (CI, under
        # load: 0.137 rad into it, so it was rightly refused)
        probe.wait_answering(graph, since)
        # 3. a slower touch: killed mid-reach (2 s of hold), restarted while it is under way;
        # the hold runs in real time until the new process answers, so the touch is slow
        # enough for a restart that takes seconds on a loaded machine (with 6 s it ended
        # 0.3 s before the restarted controller's first 2 s, twice in three loaded runs)
        _, start, end = probe.synthesize(9.0)
        t_kill = probe.wait_sim(start + 1.5, graph)
        since = len(probe.reports)
        graph.kill("torque_controller")
        phases["mid-reach hold"] = (t_kill, probe.wait_sim(t_kill + MID_REACH_HOLD_S))
        resumed = (logs / "sim_bridge.log").read_text().count("lock-step resumed")
        graph.restart("torque_controller")  # .3
        _wait_resumed(logs, resumed + 1)  # the hold runs: it ends when the controller answers
        probe.wait_answering(graph, since)
        t_restart = probe.now()
        t_back = probe.wait_sim(t_restart + 2.0, graph)
        assert t_back < end, "the slow reach ended before the restart: no join decision"
        phases["restart mid-reach"] = (t_restart, t_back)
        # before the stop: stopped first, the controller leaves the bridge waiting, and a slow
        # stop of the others may log one more hold, never resumed
        bridge_log = (logs / "sim_bridge.log").read_text()
    finally:
        probe.close()
    graph.stop()

    states = read_states(graph.bag_path)
    for name, (t0, t1) in phases.items():
        w = window(states, t0, t1)
        assert len(w["t"]) > 0.5 * (t1 - t0) * 1000, (name, len(w["t"]))
        tilt = np.abs(w["tilt"] - w["tilt"][0]).max()
        assert tilt < MAX_TILT_DEG, (name, tilt)
        assert w["speed"].max() < MAX_JOINT_SPEED, (name, w["speed"].max())
        if name.endswith("hold"):  # the hold: the bridge's own torque, never a command
            assert (w["delay"][w["t"] > t0 + 0.1] == -1).mean() > 0.9, name
            assert w["tilt"].max() < 15.0, name  # still seated (upright within 15 deg)
        else:  # restarted: lock-step with the new controller again (delay 0)
            assert (w["delay"][w["t"] > t0 + 1.0] == 0).mean() > 0.9, name
    holds = bridge_log.count("safe hold of the posture")  # a quick restart may not need one
    assert holds >= 2 and bridge_log.count("lock-step resumed") == holds
    after_reach = (logs / "torque_controller.1.log").read_text()
    assert "refused to replay a trajectory that ended" in after_reach
    # a live controller tracks a new one from its stamp (or, delivered late on a loaded
    # machine, joins it at once: the motion starts at rest at the measured posture)
    live = (logs / "torque_controller.2.log").read_text()
    assert "tracking a trajectory of" in live or "joined a trajectory under way" in live
    assert "refused to join" not in live
    mid = (logs / "torque_controller.3.log").read_text()
    assert "joined a trajectory under way" in mid or "refused to join a trajectory under way" in mid
