"""What every node of the graph shares: its QoS profiles and the Jazzy ``main`` idiom.

(rclpy is imported here: this module is for ``*_node.py`` files, not for cores.)
"""

from __future__ import annotations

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


def spin_node(make_node: Callable, args=None, executor_factory: Callable | None = None) -> None:
    """Create a node, spin it in a ``spin_once`` loop until shutdown, clean up.

    ``spin_once`` loops because rclpy 7.1.6's MultiThreadedExecutor runs at ~15 Hz here and
    ``EventsExecutor.spin()`` hangs (FACTS.md). A node with its own loop provides ``run``.
    """
    from rclpy.executors import SingleThreadedExecutor

    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        executor = (executor_factory or SingleThreadedExecutor)()
        executor.add_node(node)
        if hasattr(node, "run"):
            node.run(executor)
        else:
            while rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # EventsExecutor.spin_once can raise a RuntimeError when a signal shuts the context
        # down mid-spin; a shutdown is a clean exit, anything else is a real error
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            if hasattr(node, "close"):
                node.close()
            node.destroy_node()
        rclpy.try_shutdown()
