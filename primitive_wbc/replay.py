"""``primitive_wbc_replay <bag>``: publish a recorded bag again with its original timing.

What ``ros2 bag play`` does, for a pip install: one publisher per recorded topic, of the
recorded type, with the QoS the original publishers offered (reliability, durability; so a
latched ``/robot_description`` is latched again), and each message published as the CDR bytes
it was recorded as (rclpy's ``Publisher.publish`` takes ``bytes`` and publishes them raw). The
recorded ``/clock`` is published too, so subscribers on ``use_sim_time`` see the run's time.

Timing: message k goes out at wall time ``t0 + (log_time_k - log_time_0) / rate``; the pacing
sleeps when the next message is more than ``SLEEP_AHEAD_S`` ahead and spins (no sleep)
otherwise. If the process falls behind it publishes without waiting until it has caught up.

Damage: every chunk's CRC is checked as it is read; a damaged chunk is skipped with a
warning (its byte offset, time range and the messages it held) and the intact ones are
played. Exit status: 0, 1 if chunks were skipped, 2 if there is no readable bag.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from primitive_wbc.recording import BagSummary, DamagedChunk, iter_raw_messages, read_summary

#: below this lead the pacing busy-waits instead of sleeping (sleep overshoots by ~0.1 ms).
SLEEP_AHEAD_S = 0.002


def play(
    messages: Iterable[tuple[str, str, int, bytes]],
    publish: Callable[[str, bytes], None],
    rate: float = 1.0,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> dict[str, float]:
    """Publish ``(topic, type, log_time_ns, data)`` in order with their original spacing.

    Parameters
    ----------
    messages
        In log-time order (as :func:`recording.iter_raw_messages` yields them).
    publish
        Called as ``publish(topic, data)`` at each message's due time.
    rate
        Speed factor: 2.0 plays twice as fast; must be > 0.

    Returns
    -------
    dict
        ``count``, ``wall_s`` (wall time taken), ``bag_s`` (recorded time span),
        ``max_late_s``, ``median_late_s``, ``p99_late_s`` (lateness of the messages against
        their due times).
    """
    if not rate > 0:
        raise ValueError(f"rate must be > 0, got {rate}")
    t0 = first = None
    count, last = 0, 0
    lateness: list[float] = []
    for topic, _, log_time, data in messages:
        now = clock()
        if t0 is None:
            t0, first = now, log_time
        due = t0 + (log_time - first) * 1e-9 / rate
        while now < due:
            if due - now > SLEEP_AHEAD_S:
                sleep(due - now - SLEEP_AHEAD_S / 2)
            now = clock()
        lateness.append(now - due)
        publish(topic, data)
        count, last = count + 1, log_time
    wall = 0.0 if t0 is None else clock() - t0
    late = sorted(lateness) or [0.0]
    return {
        "count": count,
        "wall_s": wall,
        "bag_s": 0.0 if first is None else (last - first) * 1e-9,
        "max_late_s": late[-1],
        "median_late_s": late[len(late) // 2],
        "p99_late_s": late[min(len(late) - 1, int(0.99 * len(late)))],
    }


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Command-line options (ROS arguments are removed before)."""
    parser = argparse.ArgumentParser(
        prog="primitive_wbc_replay", description="Publish a recorded bag with its timing."
    )
    parser.add_argument("bag", type=Path, help="bag directory (or its .mcap file)")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    parser.add_argument("--topics", nargs="*", default=None, help="only these topics")
    parser.add_argument(
        "--delay", type=float, default=0.5, help="s to wait after creating publishers"
    )
    parser.add_argument(
        "--wait-subscribers",
        type=float,
        default=0.0,
        metavar="TIMEOUT",
        help="wait up to TIMEOUT s until every publisher has a subscriber",
    )
    args = parser.parse_args(argv)
    if not args.rate > 0:
        parser.error(f"--rate must be > 0, got {args.rate}")
    return args


def _qos(profiles: list[dict], count: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(p.get("reliability") == "reliable" for p in profiles) if profiles else True
    latched = bool(profiles) and all(p.get("durability") == "transient_local" for p in profiles)
    depth = max([int(p.get("depth", 0) or 0) for p in profiles] + [100])
    if latched:
        depth = max(depth, min(count, 1000))
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def main(args: list[str] | None = None) -> int:
    """Replay a bag; returns the exit status (1 if chunks were damaged, 2: no readable bag)."""
    import rclpy
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if args is None else ["primitive_wbc_replay", *args]
    opts = parse_args(remove_ros_args(argv)[1:])
    try:
        summary: BagSummary = read_summary(opts.bag)
    except (FileNotFoundError, OSError, ValueError) as err:
        print(f"primitive_wbc_replay: {err}", file=sys.stderr)
        return 2
    wanted = list(summary.topics) if opts.topics is None else opts.topics
    missing = [t for t in wanted if t not in summary.topics]
    if missing:
        print(f"primitive_wbc_replay: not in {opts.bag}: {missing}", file=sys.stderr)
        return 2

    from primitive_wbc.recorder_node import message_class

    rclpy.init(args=argv)
    node = rclpy.create_node("replay")
    status = 0
    try:
        publishers = {}
        for topic in wanted:
            info = summary.topics[topic]
            publishers[topic] = node.create_publisher(
                message_class(info.type),
                topic,
                _qos(info.offered_qos_profiles, info.message_count),
            )
        deadline = time.monotonic() + max(opts.delay, opts.wait_subscribers)
        while time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.01)
            if opts.wait_subscribers > 0 and all(
                p.get_subscription_count() > 0 for p in publishers.values()
            ):
                break
        damaged: list[DamagedChunk] = []

        def skip(chunk: DamagedChunk) -> None:
            damaged.append(chunk)
            print(f"primitive_wbc_replay: WARNING: {chunk.describe()} (skipped)", file=sys.stderr)

        result = play(
            iter_raw_messages(opts.bag, wanted, on_damage=skip),
            lambda topic, data: publishers[topic].publish(data),
            rate=opts.rate,
        )
        for pub in publishers.values():
            pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
        print(
            f"replayed {result['count']} messages of {opts.bag}: {result['bag_s']:.3f} s of bag "
            f"in {result['wall_s']:.3f} s wall (rate {opts.rate:g}; lateness median "
            f"{1e3 * result['median_late_s']:.2f}, p99 {1e3 * result['p99_late_s']:.2f}, "
            f"max {1e3 * result['max_late_s']:.2f} ms)",
            flush=True,
        )
        if damaged:
            lost = sum(sum(d.lost.values()) for d in damaged)
            print(
                f"primitive_wbc_replay: {len(damaged)} damaged chunk(s) of {opts.bag} skipped "
                f"({lost} messages)",
                file=sys.stderr,
            )
            status = 1
    except KeyboardInterrupt:
        status = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
