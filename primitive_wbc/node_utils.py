"""What every node of the graph shares: its QoS profiles and the Jazzy ``main`` idiom.

(rclpy is imported here: this module is for ``*_node.py`` files, not for cores.)
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

#: 1 kHz streams: reliable, 1000 deep, so a recorder or a slow subscriber may lag 1 s (of
#: steps) without losing a message (reliable KEEP_LAST drops the oldest sample when full).
STREAM_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
#: Latched topics (/robot_description, /reference_trajectory): late joiners get the last one.
LATCHED_QOS = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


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


def _install_stop_handlers(stop: threading.Event) -> dict:
    """SIGINT and SIGTERM set ``stop`` (a second one raises KeyboardInterrupt at once).

    Returns the previous handlers, for :func:`signal.signal` to restore.
    """

    def handler(signum: int, frame: object) -> None:
        if stop.is_set():  # asked twice: stop now, wherever the main thread is
            raise KeyboardInterrupt
        stop.set()

    return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}


def spin_node(make_node: Callable, args=None, executor_factory: Callable | None = None) -> None:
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
    """
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    own_handlers = threading.current_thread() is threading.main_thread()
    stop = threading.Event()
    previous: dict = {}
    if own_handlers:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        previous = _install_stop_handlers(stop)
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
    except RuntimeError:
        # EventsExecutor.spin_once can raise a RuntimeError when the context is shut down
        # from elsewhere mid-spin; a shutdown is a clean exit, anything else is a real error
        if rclpy.ok():
            raise
    finally:
        try:
            if node is not None:
                if hasattr(node, "close"):
                    node.close()
                for n in getattr(node, "nodes", [node]):
                    n.destroy_node()
            rclpy.try_shutdown()
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
