"""Node ``recorder`` (console script ``primitive_wbc_record``): every topic of the run to a bag.

What ``ros2 bag record --all --include-hidden-topics --use-sim-time -s mcap`` does, for a pip
install without rosbag2:

- Discovers topics every ``discovery_period`` s (``get_topic_names_and_types``), including the
  hidden ``<service>/_service_event`` topics of service introspection, and subscribes to each
  one that has a publisher and matches ``include`` / not ``exclude`` (Python regexes,
  ``re.search`` on the topic name; empty include = all).
- Topics named in ``preset`` (``topic=pkg/msg/Type[@transient_local]``, comma-separated) are
  subscribed at start, reliable, before any publisher exists, so that a node starting later
  is matched with the recorder during its own discovery and its first messages are not
  missed (a polled discovery subscribes ~1-2 s after a publisher appears: measured 1600
  lost commands of a 1 kHz controller). When the publishers show up, a subscription whose
  QoS does not match theirs is re-created with theirs.
- Subscribes raw (``raw=True``: the CDR bytes, never deserialized) with a QoS adapted to the
  publishers as rosbag2 does: reliable if all publishers are, transient local if all are (so
  ``/robot_description`` and ``/reference_trajectory`` are received even when published before
  the recorder came up), keep-last with a large ``depth`` so a burst at 1 kHz waits in the
  reader's queue instead of being dropped.
- Stamps each message with the latest sim time received (ns) as ``log_time`` (0 before the
  first, as rosbag2 with ``--use-sim-time``): that of ``/clock``, or the header stamp of a
  ``stamp_topics`` message (sim_bridge's state topics, ``/robot_state`` every step,
  ``/joint_states`` and ``/base_state`` every 10th, each at the sim time of its stamp,
  ``/clock`` only every 10th step); such a message and a ``/clock`` message are stamped with
  their own time, whatever order they are taken in (each topic is a DDS reader of its own:
  beside two busy loops, a ``/joint_states`` of 1 ms was taken after the ``/clock`` of 4 ms,
  and recorded at 4 ms when only ``/robot_state`` was a stamp topic). A header stamp counts
  only if it is plausible (:class:`primitive_wbc.recording.SimClock`: at most
  ``stamp_max_ahead`` s after the latest ``/clock``, and not before the topic's last one):
  a stray publisher's stamp of 1e8 s
  does not stretch the bag to 3 years; such a message is recorded at the current sim time,
  warned about once, and counted at the close. "Received" means taken by the executor: when
  the recorder is behind (2 busy cores), rclpy's EventsExecutor takes a burst of one topic
  before the messages of the others queued meanwhile, and a burst of another topic is then
  stamped early. (Exact stamps for every topic need each message's receive time, which
  EventsExecutor does not pass to callbacks; the SingleThreadedExecutor does, but costs 3x
  the CPU per message, more than a core here.)
- Answers ``/recorder/counts`` (std_srvs/Trigger: JSON counts per topic in ``message``), so
  the bring-up can wait until every node's topics actually reach the bag.
- On SIGINT / SIGTERM: keeps taking messages until its queues have been empty for
  ``drain_quiet`` s (at most ``drain_max`` s, for publishers that keep going), then closes
  the bag (a valid MCAP with its summary, plus
  ``metadata.yaml``) and prints the counts per topic.

Parameters: :data:`primitive_wbc.recorder_config.SCHEMA` (defaults, units, ranges; all
start-up only), e.g. ``bag_dir``, ``bag_name``, ``include``, ``exclude``, ``executor``
(``events``: rclpy's EventsExecutor, ~2x cheaper per message here; ``single``).
"""

from __future__ import annotations

import faulthandler
import importlib
import json
import re
import signal
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from primitive_wbc import topics
from primitive_wbc.msg_defs import complete_definition
from primitive_wbc.node_utils import declare_schema
from primitive_wbc.params import ParameterError
from primitive_wbc.recorder_config import SCHEMA
from primitive_wbc.recording import BagSummary, BagWriter, SimClock, clock_stamp_ns, qos_profile

_INFINITE_NS = 9223372036854775807

#: std_srvs/Trigger; the answer's message is JSON {topic: messages recorded so far}.
COUNTS_SERVICE = "/recorder/counts"


def message_class(type_name: str) -> type:
    """The Python class of ``pkg/msg/Type`` or ``pkg/srv/Foo_Event`` (``Foo.Event``)."""
    package, namespace, name = type_name.split("/")
    module = importlib.import_module(f"{package}.{namespace}")
    if namespace == "srv":
        for suffix in ("_Event", "_Request", "_Response"):
            if name.endswith(suffix):
                return getattr(getattr(module, name[: -len(suffix)]), suffix[1:])
    return getattr(module, name)


def _duration(d) -> dict[str, int]:
    ns = int(d.nanoseconds)
    if ns >= _INFINITE_NS or ns <= 0:
        return {"sec": 9223372036, "nsec": 854775807}
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def offered_profile(qos: QoSProfile) -> dict:
    """An rclpy QoS profile in rosbag2's metadata form (:func:`recording.qos_profile`)."""
    names = {
        "reliability": qos.reliability.name.lower(),
        "durability": qos.durability.name.lower(),
        "history": qos.history.name.lower(),
        "liveliness": qos.liveliness.name.lower(),
    }
    return qos_profile(
        depth=qos.depth,
        deadline=_duration(qos.deadline),
        lifespan=_duration(qos.lifespan),
        liveliness_lease_duration=_duration(qos.liveliness_lease_duration),
        **names,
    )


class RecorderNode(Node):
    """Records every (matching) topic of the graph to one rosbag2 MCAP bag."""

    def __init__(self) -> None:
        super().__init__("recorder")
        p = declare_schema(self, SCHEMA)  # ParameterError names a bad value
        name = p["bag_name"] or time.strftime("run_%Y%m%d_%H%M%S", time.gmtime())
        self.depth = int(p["depth"])
        self.drain_quiet = float(p["drain_quiet"])
        self.drain_max = float(p["drain_max"])
        self.executor_kind = p["executor"]
        for key in ("include", "exclude"):
            try:
                re.compile(p[key])
            except re.error as e:
                raise ParameterError(f"parameter {key} = {p[key]!r}: not a regex ({e})") from None
        max_ahead = float(p["stamp_max_ahead"])
        self.include = re.compile(p["include"]) if p["include"] else None
        self.exclude = re.compile(p["exclude"]) if p["exclude"] else None
        try:
            self.bag = BagWriter(Path(p["bag_dir"]) / name, compression=p["compression"])
        except FileExistsError:  # never into (or over) an earlier bag
            raise ParameterError(
                f"parameter bag_name = {name!r}: {Path(p['bag_dir']) / name} exists already "
                "(choose another bag_name, or leave it empty for run_<UTC date_time>)"
            ) from None
        self.sim = SimClock(round(max_ahead * 1e9))
        self.stamp_topics = {t.strip() for t in p["stamp_topics"].split(",") if t.strip()}
        self.received = 0
        self._subs: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self._qos: dict[str, tuple[bool, bool]] = {}  # topic -> (reliable, transient local)
        self._unverified: set[str] = set()  # preset subscriptions not yet checked
        self._skipped: set[str] = set()
        self._clock_only = None
        #: topics written by :meth:`write_direct` (no subscription) -> their publishers' node
        #: names in this process, and the number of publishers last seen on the topic
        self._direct: dict[str, tuple[frozenset[str], int]] = {}
        self._direct_others: set[str] = set()  # direct topics whose other publishers we get
        for topic, (type_name, latched) in parse_preset(p["preset"]).items():
            if self._wanted(topic) and self._subscribe(topic, type_name, True, latched):
                self._unverified.add(topic)
        self.discovery_timer = self.create_timer(
            float(p["discovery_period"]), self.discovery_callback
        )
        self.create_service(Trigger, COUNTS_SERVICE, self.counts_callback)
        self.get_logger().info(f"recording to {self.bag.path}")
        self.discovery_callback()

    def counts_callback(self, request: Trigger.Request, response: Trigger.Response):
        """``message`` = JSON ``{topic: messages recorded so far}`` (for the bring-up)."""
        response.success = True
        response.message = json.dumps(self.bag.counts())
        return response

    def _wanted(self, topic: str) -> bool:
        if topic == COUNTS_SERVICE + "/_service_event":
            return False
        if self.include is not None and not self.include.search(topic):
            return False
        return not (self.exclude is not None and self.exclude.search(topic))

    # ---- publishers in this process (primitive_wbc.composed) -----------------------------

    def record_direct(self, topic: str, publisher, node: str, others: bool = False) -> bool:
        """Take ``topic``, published by ``publisher`` (an rclpy Publisher of node ``node`` in
        this process: the type and offered QoS), by :meth:`write_direct`, without a
        subscription: no DDS transport, no callback, no copy (what rosbag2's composable
        recorder gains from intra-process messages).

        Publishers of the topic in other processes are then not recorded (discovery warns
        once if one appears), unless ``others``: ``node`` hears them and writes them too.
        Returns whether the topic is recorded (``include`` / ``exclude``).
        """
        cls = publisher.msg_type
        type_name = f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"
        if not self._wanted(topic):
            return False
        sub = self._subs.pop(topic, None)
        if sub is not None:  # a preset subscription: replaced
            self.destroy_subscription(sub)
            self._unverified.discard(topic)
        nodes, _ = self._direct.get(topic, (frozenset(), 0))
        self._direct[topic] = (nodes | {node}, 0)
        if others:
            self._direct_others.add(topic)
        if topic not in self.bag.topics:
            self.bag.add_topic(topic, type_name, [offered_profile(publisher.qos_profile)])
        self._types[topic] = type_name
        self.get_logger().info(f"recording {topic} [{type_name}] from {node} in this process")
        return True

    def write_direct(self, topic: str, data: bytes, t_ns: int) -> None:
        """Record one serialized message of a :meth:`record_direct` topic, sim time ``t_ns``
        (its stamp); ``/clock`` and ``stamp_topics`` advance the sim time as when received."""
        if topic not in self._direct:
            return
        if topic == topics.CLOCK:
            self.sim.clock(t_ns)
        elif topic in self.stamp_topics:
            self.sim.stamp(topic, t_ns)
        self.bag.write(topic, data, t_ns)

    def _check_direct(self) -> None:
        """Warn once per topic when a direct topic gets a publisher in another process."""
        for topic, (nodes, seen) in self._direct.items():
            if topic in self._direct_others:
                continue
            n = self.count_publishers(topic)
            if n <= seen:
                continue
            self._direct[topic] = (nodes, n)
            others = sorted({e.node_name for e in self.get_publishers_info_by_topic(topic)} - nodes)
            if others:
                self.get_logger().warn(
                    f"{topic} is recorded from {sorted(nodes)} in this process only: the "
                    f"messages of {others} are not in the bag"
                )

    def drain(self, executor) -> None:
        """After a stop: take what is queued until nothing came for ``drain_quiet`` s (at
        most ``drain_max`` s, for publishers that keep going)."""
        self.destroy_timer(self.discovery_timer)
        last, quiet_since = self.received, time.monotonic()
        drain_end = quiet_since + self.drain_max
        while time.monotonic() - quiet_since < self.drain_quiet and rclpy.ok():
            executor.spin_once(timeout_sec=0.01)
            if self.received != last:
                last, quiet_since = self.received, time.monotonic()
            if time.monotonic() > drain_end:
                self.get_logger().warn(f"still receiving after {self.drain_max} s: closing")
                break

    def discovery_callback(self) -> None:
        """Subscribe to each new topic that has a publisher; adapt preset subscriptions."""
        if self._direct:
            self._check_direct()
        for topic, _ in self.get_topic_names_and_types():
            if topic in self._skipped or topic in self._direct or not self._wanted(topic):
                continue
            if topic in self._subs and topic not in self._unverified:
                continue
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            types = sorted({e.topic_type for e in publishers})  # the publishers' types only
            if len(types) != 1:
                self.get_logger().warn(f"{topic} is published as {types}: not recorded")
                if topic in self._subs:
                    self.destroy_subscription(self._subs.pop(topic))
                self._skipped.add(topic)
                continue
            offered = [e.qos_profile for e in publishers]
            reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
            latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
            if topic in self._unverified:
                self._unverified.discard(topic)
                if types[0] != self._types[topic]:
                    self.get_logger().warn(
                        f"{topic} is {types[0]}, not {self._types[topic]} as preset: not recorded"
                    )
                    self.destroy_subscription(self._subs.pop(topic))
                    self._skipped.add(topic)
                elif self._qos[topic] != (reliable, latched):
                    self.get_logger().info(f"{topic}: QoS differs from the preset, resubscribing")
                    self.destroy_subscription(self._subs.pop(topic))
                    self._subscribe(topic, types[0], reliable, latched)
                continue
            self._subscribe(topic, types[0], reliable, latched)
        if topics.CLOCK not in self._subs and self._clock_only is None:
            # Sim time is needed for the stamps even when /clock itself is not recorded.
            unrecorded = not self._wanted(topics.CLOCK) or topics.CLOCK in self._skipped
            if unrecorded and self.count_publishers(topics.CLOCK):
                from rosgraph_msgs.msg import Clock

                try:
                    self._clock_only = self.create_subscription(
                        Clock, topics.CLOCK, self.clock_callback, 100, raw=True
                    )
                except (
                    _rclpy.RCLError
                ) as err:  # e.g. this participant used /clock with another type
                    self.get_logger().error(f"no sim time for the stamps: {err}")
                    self._clock_only = False

    def _subscribe(self, topic: str, type_name: str, reliable: bool, latched: bool) -> bool:
        """Subscribe raw; the bag's channel is registered at the first message (or at close)."""
        try:
            cls = message_class(type_name)
            complete_definition(type_name)
        except (ImportError, AttributeError, ValueError, FileNotFoundError) as err:
            self.get_logger().warn(f"{topic} ({type_name}) not recorded: {err}")
            self._skipped.add(topic)
            return False
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=self.depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        if topic == topics.CLOCK:
            callback = self.clock_callback
        else:
            bag_topics = self.bag.topics

            def callback(
                data: bytes, topic: str = topic, stamps: bool = topic in self.stamp_topics
            ) -> None:
                if stamps:  # its Header's stamp (first in the CDR): the sim time, if plausible
                    self._stamp(topic, data)
                self.received += 1
                if topic not in bag_topics:
                    self._register(topic)
                self.bag.write(topic, data, self.sim.now_ns)

        self._types[topic] = type_name
        self._qos[topic] = (reliable, latched)
        self._subs[topic] = self.create_subscription(cls, topic, callback, qos, raw=True)
        self.get_logger().info(
            f"recording {topic} [{type_name}] "
            f"({'reliable' if reliable else 'best effort'}, "
            f"{'transient local' if latched else 'volatile'})"
        )
        return True

    def _register(self, topic: str) -> None:
        """Add ``topic`` to the bag with the QoS its publishers offer (ours if none is known)."""
        offered = [offered_profile(e.qos_profile) for e in self.get_publishers_info_by_topic(topic)]
        if not offered:
            reliable, latched = self._qos[topic]
            offered = [
                qos_profile(
                    reliability="reliable" if reliable else "best_effort",
                    durability="transient_local" if latched else "volatile",
                )
            ]
        self.bag.add_topic(topic, self._types[topic], offered)

    def _stamp(self, topic: str, data: bytes) -> None:
        """Take a ``stamp_topics`` message's header stamp as sim time if it is plausible."""
        try:
            t_ns = clock_stamp_ns(data)
        except ValueError:
            t_ns = None
        if self.sim.stamp(topic, t_ns) or self.sim.rejected[topic] > 1:
            return
        if self.sim.clock_ns is None:
            clock = "no /clock yet"
        else:
            clock = f"latest /clock {self.sim.clock_ns * 1e-9:.3f} s"
        stamp = "unreadable" if t_ns is None else f"{t_ns * 1e-9:.3f} s"
        self.get_logger().warn(
            f"{topic}: header stamp {stamp} is no plausible sim time ({clock}, "
            f"stamp_max_ahead {self.sim.max_ahead_ns * 1e-9:g} s, or before the topic's last "
            f"stamp): recorded at {self.sim.now_ns * 1e-9:.3f} s; further ones are counted"
        )

    def clock_callback(self, data: bytes) -> None:
        """Advance the sim time stamp; record the message if /clock is recorded."""
        try:
            t_ns = self.sim.clock(clock_stamp_ns(data))
        except ValueError:  # not a Clock (a publisher of another type under the name)
            t_ns = self.sim.now_ns
        self.received += 1
        if topics.CLOCK in self._subs:
            if topics.CLOCK not in self.bag.topics:
                self._register(topics.CLOCK)
            self.bag.write(topics.CLOCK, data, t_ns)

    def close(self) -> BagSummary:
        """Close the bag (idempotent); topics subscribed but silent are listed with 0."""
        for topic, n in sorted(self.sim.rejected.items()):
            self.get_logger().warn(
                f"{topic}: {n} header stamps were no plausible sim time (recorded at the "
                "current sim time)"
            )
        self.sim.rejected.clear()
        if not self.bag.closed:
            for topic in self._subs:
                if topic not in self.bag.topics:
                    self._register(topic)
        return self.bag.close()


def parse_preset(text: str) -> dict[str, tuple[str, bool]]:
    """``"/a=pkg/msg/A,/b=pkg/msg/B@transient_local"`` -> ``{"/a": ("pkg/msg/A", False), ...}``.

    Raises
    ------
    ValueError
        On an entry without ``=`` or with an unknown ``@`` durability.
    """
    out: dict[str, tuple[str, bool]] = {}
    for entry in filter(None, (e.strip() for e in text.split(","))):
        topic, sep, rest = entry.partition("=")
        type_name, _, durability = rest.partition("@")
        if not sep or not topic or not type_name:
            raise ValueError(f"preset entry {entry!r} is not topic=pkg/msg/Type[@durability]")
        if durability not in ("", "volatile", "transient_local"):
            raise ValueError(f"preset entry {entry!r}: durability {durability!r}")
        out[topic] = (type_name, durability == "transient_local")
    return out


def format_counts(summary: BagSummary) -> str:
    """Counts per topic, one line each, for the console."""
    lines = [f"bag {summary.path}: {summary.message_count} messages"]
    width = max((len(t) for t in summary.topics), default=0)
    for name, info in sorted(summary.topics.items()):
        lines.append(f"  {name:<{width}}  {info.message_count:>8}  {info.type}")
    return "\n".join(lines)


def main(args: list[str] | None = None) -> None:
    """Record until SIGINT / SIGTERM, then close the bag and print the counts per topic."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []

    def request_stop(signum: int, frame: object) -> None:
        stop.append(signum)

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    faulthandler.register(signal.SIGUSR1)  # kill -USR1 <pid>: dump the stacks to stderr
    node = None
    summary = None
    try:
        node = RecorderNode()
        if node.executor_kind == "events":
            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
        node.drain(executor)  # what is queued already
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as err:  # a bad start-up value: one line naming it, exit status 2
        print(f"recorder: {err}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        raise SystemExit(2) from None
    finally:
        if node is not None:
            summary = node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    if summary is not None:
        print(format_counts(summary), flush=True)


if __name__ == "__main__":
    main()
