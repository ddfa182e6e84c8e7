"""What every node of the graph shares: its QoS profiles and the Jazzy ``main`` idiom.

(rclpy is imported here: this module is for ``*_node.py`` files, not for cores.)
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from primitive_wbc.params import Param, ParameterError, Schema

#: 1 kHz streams: reliable, 1000 deep, so a recorder or a slow subscriber may lag 1 s (of
#: steps) without losing a message (reliable KEEP_LAST drops the oldest sample when full).
STREAM_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: Latched topics (/robot_description, /reference_trajectory): late joiners get the last one.
LATCHED_QOS = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


_PARAMETER_TYPES = {
    "bool": ParameterType.PARAMETER_BOOL,
    "integer": ParameterType.PARAMETER_INTEGER,
    "double": ParameterType.PARAMETER_DOUBLE,
    "string": ParameterType.PARAMETER_STRING,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY,
    "string_array": ParameterType.PARAMETER_STRING_ARRAY,
}


def parameter_descriptor(spec: Param, name: str | None = None) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of a schema entry: type, description, range, read-only.

    A number's range goes into ``floating_point_range`` / ``integer_range`` (inclusive, as
    ROS 2 has it; an exclusive lower bound is enforced by :func:`declare_schema`'s
    callback and stated in ``additional_constraints``).
    """
    d = ParameterDescriptor(
        name=name or spec.name,
        type=_PARAMETER_TYPES[spec.type],
        description=spec.description,
        additional_constraints=spec.constraints(),
        read_only=spec.read_only,
    )
    if spec.type == "double" and (spec.lo is not None or spec.hi is not None):
        lo = -sys.float_info.max if spec.lo is None else float(spec.lo)
        hi = sys.float_info.max if spec.hi is None else float(spec.hi)
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    elif spec.type == "integer" and (spec.lo is not None or spec.hi is not None):
        lo = -(2**63) if spec.lo is None else int(spec.lo) + (1 if spec.lo_open else 0)
        hi = 2**63 - 1 if spec.hi is None else int(spec.hi)
        d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
    return d


def declare_schema(node, schema: Schema) -> dict[str, Any]:
    """Declare every parameter of ``schema`` on ``node``; return the flat start-up values.

    The values are the schema's defaults, replaced by the node's overrides (``--params-file``,
    ``-p``, ``parameter_overrides=``), each checked first: an unknown name or a refused value
    raises :class:`ParameterError` naming it (the node's ``main`` exits with that line, see
    :func:`spin_node`). Then every parameter is declared with its descriptor, and a callback
    refuses run-time changes the schema refuses (read-only, type, range, choices, finite);
    the node's own callbacks apply the accepted ones.
    """
    overrides = {n: p.value for n, p in node._parameter_overrides.items()}
    flat = schema.resolve(overrides)
    for name, value in flat.items():
        spec = schema.find(name)
        node.declare_parameter(name, value, parameter_descriptor(spec, name), ignore_override=True)

    def schema_callback(params) -> SetParametersResult:
        for p in params:
            if p.name == "use_sim_time":
                continue
            reason = schema.check_set(p.name, p.value)
            if reason is not None:
                node.get_logger().warning(f"refused: {reason}")
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(schema_callback)
    return flat


class ShutdownRequested(KeyboardInterrupt):
    """Raised by :class:`StoppableExecutor` between callbacks once SIGINT / SIGTERM came."""


class StoppableExecutor:
    """An executor whose ``spin_once`` raises :class:`ShutdownRequested` after a stop signal.

    The check runs before and after the wrapped executor's ``spin_once``, never inside a
    callback, so a node's own loop (``run``) ends where no callback is half done. Every other
    attribute is the wrapped executor's.
    """

    def __init__(self, executor, stop: threading.Event) -> None:
        self._executor = executor
        self._stop = stop

    def spin_once(self, timeout_sec: float | None = None) -> None:
        if self._stop.is_set():
            raise ShutdownRequested
        self._executor.spin_once(timeout_sec=timeout_sec)
        if self._stop.is_set():
            raise ShutdownRequested

    def __getattr__(self, name: str):
        return getattr(self._executor, name)


#: s a node may take from its first stop signal (or the end of its loop) to its exit before
#: :func:`spin_node`'s watchdog dumps every thread's stack to stderr and exits with status 1.
#: Below the bring-up's SIGINT grace (``Graph.stop_timeout``, 10 s), so a stuck node leaves
#: its stack in its log instead of waiting for SIGKILL.
SHUTDOWN_TIMEOUT_S = 8.0
#: Exit status of a node whose shutdown outlived its watchdog (faulthandler's ``_exit(1)``).
WATCHDOG_EXIT_STATUS = 1


class ShutdownWatchdog:
    """Bounds a node's shutdown: :meth:`arm` starts faulthandler's watchdog, a C thread that
    needs no GIL, so it fires even while the main thread is stuck inside a C call (PyBullet,
    rcl, Fast DDS) with the GIL held, where no Python signal handler can run. When it fires,
    it writes every thread's stack to stderr and ends the process (``_exit(1)``).

    :meth:`watch_signals` also arms it from a thread of its own when SIGINT / SIGTERM arrives
    (through :func:`signal.set_wakeup_fd`, written by the interpreter's C-level handler), for
    a main thread stuck in a C call that released the GIL: the Python handler runs only when
    the main thread returns to Python, and until then the stop signals seemed ignored.
    """

    def __init__(self, timeout_s: float = SHUTDOWN_TIMEOUT_S) -> None:
        if not timeout_s > 0.0:
            raise ValueError(f"shutdown timeout must be > 0 s, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.armed = False
        self._lock = threading.RLock()  # re-entered by a signal handler on the main thread
        self._pipe: tuple[int, int] | None = None
        self._previous_fd: int | None = None

    def arm(self) -> None:
        """Start the countdown (once: a later call keeps the first deadline)."""
        with self._lock:
            if self.armed:
                return
            self.armed = True
            faulthandler.dump_traceback_later(self.timeout_s, exit=True, file=sys.__stderr__)

    def watch_signals(self) -> None:
        """Arm on the first stop signal, wherever the main thread is (main thread only)."""
        r, w = os.pipe()
        os.set_blocking(w, False)
        self._pipe = (r, w)
        self._previous_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)

        def wait_for_signal() -> None:
            try:
                while data := os.read(r, 64):  # b"": close() closed the writing end
                    if any(b in (signal.SIGINT, signal.SIGTERM) for b in data):
                        self.arm()
            finally:
                os.close(r)  # here, not in close(): never a read of a reused descriptor

        threading.Thread(target=wait_for_signal, name="stop_signal_watch", daemon=True).start()

    def close(self) -> None:
        """Cancel the countdown, restore the wakeup fd (the process is done)."""
        faulthandler.cancel_dump_traceback_later()
        if self._pipe is not None:
            signal.set_wakeup_fd(-1 if self._previous_fd is None else self._previous_fd)
            os.close(self._pipe[1])  # the reading thread sees end of file and ends
            self._pipe = None


def _install_stop_handlers(stop: threading.Event, watchdog: ShutdownWatchdog | None = None) -> dict:
    """SIGINT and SIGTERM set ``stop`` and arm ``watchdog`` (a second one raises
    KeyboardInterrupt at once).

    Returns the previous handlers, for :func:`signal.signal` to restore.
    """

    def handler(signum: int, frame: object) -> None:
        if watchdog is not None:
            watchdog.arm()
        if stop.is_set():  # asked twice: stop now, wherever the main thread is
            raise KeyboardInterrupt
        stop.set()

    return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}


#: ns, the timer slack of every node's threads (:func:`set_timer_slack`)
TIMER_SLACK_NS = 1

#: prctl(2) option that sets the calling thread's timer slack
_PR_SET_TIMERSLACK = 29


def set_timer_slack(ns: int = TIMER_SLACK_NS) -> bool:
    """Set this thread's timer slack to ``ns`` (Linux; threads created later inherit it).

    Linux lets a timed wait of a normal (SCHED_OTHER) thread end up to its timer slack late,
    50 us by default (prctl(2) PR_SET_TIMERSLACK), and a wait of no time at all sleeps that
    long: ``EventsExecutor.spin_once(timeout_sec=0)``, which the composed loop calls between
    two steps, measured 70 us of wall time for 21 us of CPU here, and 17 us for 17 us at a
    1 ns slack. Returns False where it cannot be set (not Linux)."""
    if not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class LazyPublisher:
    """A publisher that publishes only while it has subscribers: a "lazy" publisher.

    For the composed loop's 1 kHz topics (``/robot_state``, ``/joint_commands``), whose
    in-process consumers (the controller, the recorder) take them by direct call: a message
    no reader matches is dropped by DDS anyway, but handing it over still costs the loop
    ~5 us of CPU per message here. The reader count is re-read by :meth:`refresh`, which the
    loop calls at each pass of its executor (every few ms), so a reader that joins (a
    ``ros2 topic echo``, a recorder process) gets the messages from at most that much
    later than its DDS matching. Everything else (``qos_profile``, ``wait_for_all_acked``,
    ...) is the wrapped publisher's.
    """

    __slots__ = ("publisher", "subscribed")

    def __init__(self, publisher) -> None:
        self.publisher = publisher
        #: whether the last :meth:`refresh` saw a subscriber
        self.subscribed = publisher.get_subscription_count() > 0

    def refresh(self) -> bool:
        self.subscribed = self.publisher.get_subscription_count() > 0
        return self.subscribed

    def publish(self, msg) -> None:
        if self.subscribed:
            self.publisher.publish(msg)

    def __getattr__(self, name: str):
        return getattr(self.publisher, name)


def isolate_calling_thread() -> tuple[set[int], set[int], int]:
    """Leave the calling thread's CPUs to it: move every other thread of this process (DDS's
    receive, event and discovery threads, rclpy's, the executor's) to the machine's other
    CPUs, when the process is placed on some and others exist (Linux). The composed loop
    calls it as it starts (:mod:`primitive_wbc.composed`); its in-process recorder's MCAP
    writer thread leaves the loop's CPU this way (a writer that placed itself on "the other
    CPUs" went, in a recorder process of its own, onto the lock-step pair's CPU).

    What a real-time process does for its control thread: the composed loop's lock-step
    never waits for DDS, so those threads' wake-ups (a message of another process for the
    recorder, a heartbeat, discovery) only preempt the loop mid-step. Threads created later
    inherit their creator's CPUs (a DDS thread's, the others). Nothing changes where the
    system refuses.

    Returns
    -------
    (the caller's CPUs, the CPUs the others went to, how many threads were moved); the
    second empty and 0 moved when there is nowhere to move them.
    """
    if not sys.platform.startswith("linux"):
        return set(), set(), 0
    import threading

    try:
        mine = os.sched_getaffinity(0)
    except OSError:
        return set(), set(), 0
    others = set(range(os.cpu_count() or 0)) - mine
    moved = 0
    if others:
        me = threading.get_native_id()
        for tid in os.listdir("/proc/self/task"):
            if int(tid) == me:
                continue
            try:
                os.sched_setaffinity(int(tid), others)
                moved += 1
            except OSError:  # ended meanwhile, or not allowed
                pass
    return mine, others, moved


def node_name(make_node: Callable) -> str:
    """A readable name for the node ``make_node`` builds (for error lines)."""
    return getattr(make_node, "NODE_NAME", getattr(make_node, "__name__", "node"))


def spin_node(
    make_node: Callable,
    args=None,
    executor_factory: Callable | None = None,
    shutdown_timeout: float = SHUTDOWN_TIMEOUT_S,
) -> None:
    """Create a node, spin it in a ``spin_once`` loop until SIGINT / SIGTERM, clean up.

    ``make_node`` may also return several nodes of one process: an object with their list
    in ``nodes`` (and ``run`` / ``close`` as a node's), as :mod:`primitive_wbc.composed`.

    ``spin_once`` loops because rclpy 7.1.6's MultiThreadedExecutor runs at ~15 Hz here and
    ``EventsExecutor.spin()`` hangs (FACTS.md). A node with its own loop provides
    ``run(executor)``; its executor's ``spin_once`` raises :class:`ShutdownRequested` once a
    stop signal came.

    A stop signal only sets a flag: the loop ends after the callback that is running, then
    the node is destroyed and the context shut down, in that order, on this thread. (With
    rclpy's own handlers, Python raised KeyboardInterrupt inside whichever callback was
    running, which the EventsExecutor logs as ``[FATAL] Exception in 'subscriptions'
    callback`` with a trace, while rclpy's signal thread shut the context down under it.)
    Called from another thread than the main one, rclpy's handlers are kept.

    The thread's timer slack is set to :data:`TIMER_SLACK_NS` first (:func:`set_timer_slack`).

    Bounded stop (main thread): from the first SIGINT / SIGTERM, or from the end of the loop,
    the process has ``shutdown_timeout`` s to exit; past that a :class:`ShutdownWatchdog`
    writes every thread's stack to stderr and exits with status 1, even when the main thread
    is stuck in a C call. ``kill -USR1 <pid>`` writes the stacks at any time (faulthandler:
    also from a main thread stuck with the GIL held).
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    own_handlers = threading.current_thread() is threading.main_thread()
    set_timer_slack()  # before rclpy.init: the middleware's threads inherit it
    stop = threading.Event()
    previous: dict = {}
    watchdog = ShutdownWatchdog(shutdown_timeout)
    if own_handlers:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        previous = _install_stop_handlers(stop, watchdog)
        watchdog.watch_signals()
        faulthandler.register(signal.SIGUSR1, all_threads=True, file=sys.__stderr__)
    else:
        rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        executor = (executor_factory or SingleThreadedExecutor)()
        for n in getattr(node, "nodes", [node]):
            executor.add_node(n)
        if hasattr(node, "run"):
            node.run(StoppableExecutor(executor, stop))
        else:
            while rclpy.ok() and not stop.is_set():
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as err:  # a bad start-up value: one line naming it, exit status 2
        print(f"{node_name(make_node)}: {err}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
    except RuntimeError:
        # EventsExecutor.spin_once can raise a RuntimeError when the context is shut down
        # from elsewhere mid-spin; a shutdown is a clean exit, anything else is a real error
        if rclpy.ok():
            raise
    finally:
        if own_handlers:
            watchdog.arm()  # the teardown (close, destroy, shutdown) is bounded too
        try:
            if node is not None:
                if hasattr(node, "close"):
                    node.close()
                for n in getattr(node, "nodes", [node]):
                    n.destroy_node()
            rclpy.try_shutdown()
        finally:
            if own_handlers:
                watchdog.close()
                faulthandler.unregister(signal.SIGUSR1)
            for signum, handler in previous.items():
                signal.signal(signum, handler)
