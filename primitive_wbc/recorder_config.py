"""The recorder's parameter schema (``config/recorder.yaml``; see :mod:`primitive_wbc.params`).

Every parameter is read at start-up (read-only at run time): a bag's topics, compression
and time base are fixed for its lifetime.

Pure Python: no rclpy import.
"""

from __future__ import annotations

from primitive_wbc.params import Param, Schema

SCHEMA = Schema(
    "recorder",
    [
        Param("bag_dir", "bags", "directory of the bags; the bag is <bag_dir>/<bag_name>/"),
        Param("bag_name", "", "bag name; empty = run_<UTC date_time>"),
        Param("include", "", "regex (re.search) of topics to record; empty = every topic"),
        Param("exclude", "", "regex of topics not to record; empty = none"),
        Param("depth", 10000, "reader queue per topic, messages (keep last)", lo=1),
        Param(
            "discovery_period", 0.1, "s between topic discoveries", lo=0.0, lo_open=True, hi=60.0
        ),
        Param(
            "compression",
            "zstd",
            "MCAP chunk compression: zstd (rosbag2's default), lz4 or none",
            choices=("zstd", "lz4", "none"),
        ),
        Param(
            "preset",
            "",
            "topics to subscribe to before their publishers exist: "
            "topic=pkg/msg/Type[@transient_local], comma-separated (reliable; adapted to the "
            "publishers once they appear)",
        ),
        Param(
            "drain_quiet",
            0.3,
            "s without messages before the bag is closed after SIGINT",
            lo=0.0,
            hi=60.0,
        ),
        Param(
            "drain_max",
            5.0,
            "s at most of draining after SIGINT (publishers still running)",
            lo=0.0,
            hi=600.0,
        ),
        Param(
            "executor",
            "events",
            "events (rclpy EventsExecutor) or single (SingleThreadedExecutor)",
            choices=("events", "single"),
        ),
        Param(
            "stamp_topics",
            "/robot_state,/joint_states,/base_state",
            "topics (comma-separated) whose header stamp is the sim time they were published "
            "at (sim_bridge's state topics): such a message is recorded at its own stamp, and "
            "it advances the sim time of the stamps as /clock does",
        ),
        Param(
            "stamp_max_ahead",
            1.0,
            "s a stamp_topics header stamp may be ahead of the latest /clock to count as sim "
            "time; a later (or an earlier than the topic's last) one is recorded at the "
            "current sim time and counted",
            lo=0.0,
            lo_open=True,
            hi=3600.0,
        ),
    ],
)
