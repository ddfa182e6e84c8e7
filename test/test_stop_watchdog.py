"""A node stuck at shutdown (issue 10's one-off freeze): the stop is bounded, and its stack shows.

Once, sim_bridge froze after the recorder's SIGINT and ignored SIGINT and SIGTERM until
SIGKILL. A Python signal handler runs only when the main thread returns to Python, so a
main thread stuck in a C call (here a deadlocked ``pthread_mutex_lock`` through ctypes,
with the GIL released or held) looks exactly like that. :func:`spin_node` now bounds the stop
with faulthandler's watchdog (a C thread), armed by the signal even there, and dumps the stacks
on SIGUSR1. Each case runs a real rclpy node under :func:`spin_node` in a process of its own.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from primitive_wbc.node_utils import WATCHDOG_EXIT_STATUS
from primitive_wbc.ros_env import isolated_ros_env

SHUTDOWN_S = 2.0  # the script's shutdown_timeout
START_TIMEOUT = 60.0  # s for rclpy and the node to come up on a loaded machine
EXIT_BOUND = 30.0  # s: generous on a loaded machine, far below "until SIGKILL"

SCRIPT = textwrap.dedent(
    """
    import ctypes, sys, time
    import rclpy
    from rclpy.node import Node
    from primitive_wbc.node_utils import spin_node

    WHERE, GIL = sys.argv[1], sys.argv[2] == "gil"  # where it gets stuck; GIL held there?

    def deadlock():
        lib = ctypes.PyDLL(None) if GIL else ctypes.CDLL(None)  # PyDLL keeps the GIL
        mutex = ctypes.create_string_buffer(64)  # PTHREAD_MUTEX_INITIALIZER: all zeros
        lib.pthread_mutex_lock(mutex)
        lib.pthread_mutex_lock(mutex)  # a normal mutex locked twice: never returns

    class Stuck(Node):
        def __init__(self):
            super().__init__("stuck_node")

        def run(self, executor):
            print("ready", flush=True)
            if WHERE == "run":
                deadlock_in_run_loop()
            while True:
                executor.spin_once(timeout_sec=0.05)

        def close(self):
            if WHERE == "close":
                deadlock_in_close()

    def deadlock_in_run_loop():
        deadlock()

    def deadlock_in_close():
        deadlock()

    spin_node(Stuck, shutdown_timeout=float(sys.argv[3]))
    print("clean exit", flush=True)
    """
)


def start(tmp_path, where: str, gil: str) -> subprocess.Popen:
    script = tmp_path / "stuck.py"
    script.write_text(SCRIPT)
    proc = subprocess.Popen(
        [sys.executable, str(script), where, gil, str(SHUTDOWN_S)],
        env=isolated_ros_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + START_TIMEOUT
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.5)
        if ready and proc.stdout.readline().strip() == "ready":
            time.sleep(0.3)  # into the deadlock (or the spin loop)
            return proc
        if proc.poll() is not None:
            break
    proc.kill()
    out, err = proc.communicate()
    pytest.fail(f"node did not start: {out} {err[-2000:]}")


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int | None, str, str]:
    """(exit status or None if still running after ``timeout`` s, stdout, stderr)."""
    try:
        proc.wait(timeout)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        code = None
        proc.kill()
    out, err = proc.communicate()
    return code, out, err


@pytest.mark.parametrize(
    ("where", "gil", "frame"),
    [
        ("run", "nogil", "deadlock_in_run_loop"),  # the loop stuck before the signal
        ("close", "gil", "deadlock_in_close"),  # the teardown stuck, the GIL held
    ],
)
def test_stuck_node_exits_after_sigint_with_its_stack(tmp_path, where, gil, frame):
    proc = start(tmp_path, where, gil)
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    code, out, err = finish(proc, EXIT_BOUND)
    waited = time.monotonic() - t0
    assert code is not None, f"still running {EXIT_BOUND:.0f} s after SIGINT: {err[-2000:]}"
    assert code == WATCHDOG_EXIT_STATUS, (code, err[-2000:])
    assert waited >= SHUTDOWN_S * 0.9  # it waited for the watchdog, not a crash
    assert "most recent call first" in err and frame in err, err[-3000:]
    assert "clean exit" not in out


def test_sigusr1_dumps_the_stack_of_a_node_stuck_with_the_gil(tmp_path):
    proc = start(tmp_path, "run", "gil")
    try:
        proc.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
        assert proc.poll() is None, "SIGUSR1 ended the process (no stack dump handler)"
    finally:
        proc.kill()
    _, err = proc.communicate()
    assert "most recent call first" in err and "deadlock_in_run_loop" in err, err[-3000:]


def test_clean_stop_exits_0_without_a_dump(tmp_path):
    proc = start(tmp_path, "nowhere", "nogil")
    proc.send_signal(signal.SIGTERM)
    code, out, err = finish(proc, EXIT_BOUND)
    assert code == 0, (code, err[-2000:])
    assert "clean exit" in out
    assert "most recent call first" not in err
    assert not os.path.exists(f"/proc/{proc.pid}/status") or code is not None


STUCK_IGNORING = textwrap.dedent(
    """
    import ctypes, faulthandler, signal, sys
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    faulthandler.register(signal.SIGUSR1)

    def stuck_forever():
        mutex = ctypes.create_string_buffer(64)
        ctypes.PyDLL(None).pthread_mutex_lock(mutex)
        ctypes.PyDLL(None).pthread_mutex_lock(mutex)

    print("ready", flush=True)
    stuck_forever()
    """
)


def test_graph_stop_takes_the_stacks_of_a_stuck_node_before_sigkill(tmp_path):
    """A process that ignores SIGINT and SIGTERM and catches SIGUSR1 (as our nodes do) gets
    SIGUSR1 before SIGKILL: its log then says where it was stuck."""
    from primitive_wbc.bringup import Graph, NodeSpec, catches_signal

    spec = NodeSpec("stuck", (sys.executable, "-c", STUCK_IGNORING), stop_timeout=1.0)
    graph = Graph(specs=[spec], log_dir=tmp_path)
    graph.start()
    pid = graph.procs[0].popen.pid
    deadline = time.monotonic() + START_TIMEOUT
    while "ready" not in (tmp_path / "stuck.log").read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert catches_signal(pid, signal.SIGUSR1)
    assert not catches_signal(pid, signal.SIGUSR2)
    codes = graph.stop()
    assert codes == {"stuck": -signal.SIGKILL}
    log = (tmp_path / "stuck.log").read_text()
    assert "most recent call first" in log and "stuck_forever" in log, log[-2000:]
