"""Ctrl-C of a busy node (issue 10): the real torque_controller, fed ``/robot_state`` faster
than it can answer, stops on SIGINT with exit status 0 and logs no FATAL and no traceback.

With rclpy's own signal handlers, Python raised KeyboardInterrupt inside whichever callback
was running; rclpy's EventsExecutor logged it as ``[FATAL] ... Exception in 'subscriptions'
callback`` with an ``Error occurred at:`` trace (and rclpy's signal thread shut the context
down under it). A node that is always inside a callback hits that on almost every stop;
:func:`primitive_wbc.node_utils.spin_node` lets a signal only set a flag, checked between
callbacks. The stop is repeated a few times: the old failure was a race.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest
import rclpy
import rclpy.executors
from rclpy.node import Node
from sensor_msgs.msg import JointState

from primitive_wbc import topics
from primitive_wbc.node_utils import STREAM_QOS
from primitive_wbc.ros_env import isolated_ros_env, stop_process

STOPS = 6  # controller starts and SIGINT stops
TICKS_BEFORE_STOP = 300  # commands seen before the SIGINT: the controller is busy
START_TIMEOUT = 60.0  # s for a controller to start answering (model, QP set-up)

# Publishes valid RobotStates (every G1 joint by name, the configured contacts) with a new
# stamp each, ~3 kHz: more than the controller answers, so it is always in a callback.
PUBLISHER = textwrap.dedent(
    """
    import struct, time
    import rclpy
    from rclpy.serialization import serialize_message
    from primitive_wbc import topics
    from primitive_wbc.graph_runs import seated_robot_state
    from primitive_wbc.node_utils import STREAM_QOS
    from primitive_wbc_interfaces.msg import RobotState

    rclpy.init()
    node = rclpy.create_node("state_flood")
    pub = node.create_publisher(RobotState, topics.ROBOT_STATE, STREAM_QOS)
    data = bytearray(serialize_message(seated_robot_state()))
    k = 0
    try:
        while rclpy.ok():
            k += 1
            struct.pack_into("<iI", data, 4, *divmod(k * 1_000_000, 1_000_000_000))  # stamp
            pub.publish(bytes(data))
            time.sleep(0.0003)
    except KeyboardInterrupt:
        pass
    """
)


class CommandCounter(Node):
    def __init__(self) -> None:
        super().__init__("shutdown_test")
        self.commands = 0
        self.last_command = time.monotonic()
        self.create_subscription(
            JointState, topics.JOINT_COMMAND, self.command_callback, STREAM_QOS
        )
        self.executor_ = rclpy.executors.SingleThreadedExecutor()
        self.executor_.add_node(self)

    def command_callback(self, msg: JointState) -> None:
        self.commands += 1
        self.last_command = time.monotonic()

    def drain(self, quiet: float = 0.5, timeout: float = 30.0) -> None:
        """Take what a stopped controller left in the reader's queue: until no command came
        for ``quiet`` s. Counted after the next start, those made it look busy already (the
        SIGINT then reached the new process while it was still importing site: exit 1)."""
        self.last_command = time.monotonic()
        self.spin_until(lambda: time.monotonic() - self.last_command > quiet, timeout)

    def spin_until(self, pred, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not pred():
            self.executor_.spin_once(timeout_sec=0.02)
        return pred()


@pytest.fixture(scope="module")
def flood(tmp_path_factory):
    script = tmp_path_factory.mktemp("shutdown") / "flood.py"
    script.write_text(PUBLISHER)
    proc = subprocess.Popen([sys.executable, str(script)], env=isolated_ros_env())
    rclpy.init()
    counter = CommandCounter()
    try:
        yield counter
    finally:
        counter.destroy_node()
        rclpy.try_shutdown()
        stop_process(proc)


def test_busy_controller_stops_on_sigint_without_fatal(flood, tmp_path):
    for i in range(STOPS):
        flood.drain()
        log = tmp_path / f"controller_{i}.log"
        with open(log, "w") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "wbc_controller_pkg.torque_controller_node"],
                env=isolated_ros_env(),
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        try:
            before = flood.commands
            # its own commands only: the log says the node is up (the model is built), and
            # the count starts after the last process's queued commands were taken
            ticking = flood.spin_until(
                lambda b=before, log=log: (
                    flood.commands - b >= TICKS_BEFORE_STOP
                    and "torque_controller: mode" in log.read_text()
                ),
                START_TIMEOUT,
            )
            assert ticking, f"stop {i}: controller never answered\n{log.read_text()[-3000:]}"
            status = stop_process(proc, timeout=20.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        text = log.read_text()
        assert status == 0, f"stop {i}: exit status {status}\n{text[-3000:]}"
        for bad in ("FATAL", "Traceback", "Error occurred at", "Exception in"):
            assert bad not in text, f"stop {i}: {bad!r} in the log\n{text[-3000:]}"
