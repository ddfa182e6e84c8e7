"""The recording core without a ROS graph: definitions, writer, reader summary, replay pacing.

Messages are serialized with rclpy's own CDR serializer and decoded with the independent
reader (``mcap_ros2``) from the complete definitions this project generates.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import yaml
from mcap.records import Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.reader import read_ros2_messages
from rclpy.serialization import serialize_message

from primitive_wbc.msg_defs import DELIMITER, complete_definition, dependencies, type_hash
from primitive_wbc.recorder_node import message_class
from primitive_wbc.recording import (
    BagWriter,
    clock_stamp_ns,
    qos_profile,
    read_metadata,
    read_summary,
    resolve_bag,
)
from primitive_wbc.replay import play

GRAPH_TYPES = [
    "rosgraph_msgs/msg/Clock",
    "sensor_msgs/msg/JointState",
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/WrenchStamped",
    "std_msgs/msg/String",
    "trajectory_msgs/msg/JointTrajectory",
    "primitive_wbc_interfaces/msg/ControllerDiagnostics",
    "primitive_wbc_interfaces/msg/ContactDiagnostics",
    "primitive_wbc_interfaces/msg/Goal",
    "primitive_wbc_interfaces/srv/Synthesize_Request",
    "primitive_wbc_interfaces/srv/Synthesize_Response",
    "std_srvs/srv/Trigger_Response",
]


def _fill(msg, rng: np.random.Generator, depth: int = 0):
    """Set every field of an rclpy message to seeded random values (nested, 2-element lists)."""
    for name, kind in msg.get_fields_and_field_types().items():
        value = getattr(msg, name)
        base = kind.split("<")[0].split("[")[0]
        is_seq = kind.startswith("sequence") or "[" in kind
        if hasattr(value, "get_fields_and_field_types"):
            _fill(value, rng, depth + 1)
            continue
        if is_seq and "/" in kind:
            inner = kind[kind.index("<") + 1 : kind.rindex(">")].split(",")[0]
            pkg, typ = inner.split("/")
            cls = message_class(f"{pkg}/msg/{typ}")
            setattr(
                msg, name, [_fill(cls(), rng, depth + 1) for _ in range(2)] if depth < 2 else []
            )
            continue
        scalar = base.replace("sequence", "")
        if "double" in kind or "float" in kind:
            n = len(value) if "[" in kind and not kind.startswith("sequence") else 3
            vals = rng.normal(size=n).tolist()
            setattr(msg, name, vals if is_seq else vals[0])
        elif "string" in kind:
            setattr(msg, name, [f"s{rng.integers(100)}", "b"] if is_seq else f"s{rng.integers(99)}")
        elif "boolean" in kind:
            setattr(msg, name, bool(rng.integers(2)) if not is_seq else [True, False])
        elif "int" in kind or "octet" in kind or scalar in ("char", "byte"):
            if not is_seq:
                setattr(msg, name, int(rng.integers(0, 100)))
    return msg


def _same(ros_msg, decoded) -> None:
    for name in ros_msg.get_fields_and_field_types():
        a, b = getattr(ros_msg, name), getattr(decoded, name)
        if hasattr(a, "get_fields_and_field_types"):
            _same(a, b)
        elif isinstance(a, list) and a and hasattr(a[0], "get_fields_and_field_types"):
            assert len(a) == len(b)
            for x, y in zip(a, b, strict=True):
                _same(x, y)
        else:
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)


@pytest.mark.parametrize("type_name", GRAPH_TYPES)
def test_complete_definition_decodes_with_independent_reader(type_name):
    rng = np.random.default_rng(3)
    msg = _fill(message_class(type_name)(), rng)
    text = complete_definition(type_name)
    schema = Schema(id=1, name=type_name, encoding="ros2msg", data=text.encode())
    decoded = DecoderFactory().decoder_for("cdr", schema)(serialize_message(msg))
    _same(msg, decoded)
    # every dependency written once, after the delimiter
    headers = [b.split("\n", 1)[0] for b in text.split(DELIMITER)[1:]]
    assert len(headers) == len(set(headers))
    assert all(h.startswith("MSG: ") for h in headers)
    if "Header" in text:
        assert "MSG: builtin_interfaces/Time" in headers


def test_service_event_definition_follows_rosidl():
    text = complete_definition("primitive_wbc_interfaces/srv/Synthesize_Event")
    own = text.split(DELIMITER)[0]
    assert own.splitlines() == [
        "service_msgs/ServiceEventInfo info",
        "Synthesize_Request[<=1] request",
        "Synthesize_Response[<=1] response",
    ]
    headers = [b.split("\n", 1)[0] for b in text.split(DELIMITER)[1:]]
    for dep in (
        "service_msgs/ServiceEventInfo",
        "builtin_interfaces/Time",
        "primitive_wbc_interfaces/Synthesize_Request",
        "primitive_wbc_interfaces/Goal",
        "primitive_wbc_interfaces/Synthesize_Response",
        "trajectory_msgs/JointTrajectory",
        "trajectory_msgs/JointTrajectoryPoint",
        "builtin_interfaces/Duration",
    ):
        assert f"MSG: {dep}" in headers
    assert type_hash("primitive_wbc_interfaces/srv/Synthesize_Event").startswith("RIHS01_")


def test_dependencies_skip_constants_comments_and_primitives():
    text = "uint8 A = 1\n# Foo bar\nstring<=5 s\nint32[3] a\nGoal[] goals\npkg/Other x # c\n"
    assert dependencies(text, "mine") == ["mine/Goal", "pkg/Other"]


def test_missing_definition_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match="no_such_pkg/msg/Nope.msg"):
        complete_definition("no_such_pkg/msg/Nope")
    with pytest.raises(ValueError, match="not a ROS 2 type name"):
        complete_definition("JointState")


def test_clock_stamp():
    from rosgraph_msgs.msg import Clock

    c = Clock()
    c.clock.sec, c.clock.nanosec = 12, 345_000_001
    assert clock_stamp_ns(serialize_message(c)) == 12_345_000_001
    with pytest.raises(ValueError):
        clock_stamp_ns(b"\x00\x01\x00\x00")


def test_writer_round_trip_in_process(tmp_path):
    from sensor_msgs.msg import JointState

    rng = np.random.default_rng(11)
    sent = []
    with BagWriter(tmp_path / "b1") as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState", [qos_profile(depth=5)])
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")  # idempotent
        bag.add_topic("/empty", "std_msgs/msg/String")
        with pytest.raises(ValueError, match="is sensor_msgs/msg/JointState"):
            bag.add_topic("/joint_states", "std_msgs/msg/String")
        with pytest.raises(KeyError, match="/nope"):
            bag.write("/nope", b"", 0)
        for i in range(50):
            q = rng.normal(size=4).tolist()
            sent.append(q)
            bag.write("/joint_states", serialize_message(JointState(position=q)), 10_000 + i * 1000)
    assert bag.close().message_count == 50  # idempotent
    _, mcap_path = resolve_bag(tmp_path / "b1")
    with open(mcap_path, "rb") as f:  # a complete file: every record, CRCs valid, a summary
        kinds = Counter(type(r).__name__ for r in StreamReader(f, validate_crcs=True).records)
    assert kinds["Message"] == 50  # schemas and channels: in the data and the summary
    assert kinds["Schema"] == 2 * 2 and kinds["Channel"] == 2 * 2
    assert kinds["Statistics"] == 1 and kinds["ChunkIndex"] >= 1 and kinds["Footer"] == 1
    got = list(read_ros2_messages(str(mcap_path)))
    assert [list(m.ros_msg.position) for m in got] == sent
    assert [m.log_time_ns for m in got] == [10_000 + i * 1000 for i in range(50)]
    summary = read_summary(tmp_path / "b1")
    assert summary.counts() == {"/joint_states": 50, "/empty": 0}
    assert (summary.start_ns, summary.duration_ns) == (10_000, 49_000)
    meta = read_metadata(tmp_path / "b1")
    assert meta["message_count"] == 50 and meta["duration"]["nanoseconds"] == 49_000
    # metadata.yaml is plain YAML a rosbag2 v9 reader expects: QoS as a list of profiles
    topic = meta["topics_with_message_count"][0]["topic_metadata"]
    assert topic["offered_qos_profiles"][0]["depth"] == 5
    assert topic["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert yaml.safe_load((tmp_path / "b1" / "metadata.yaml").read_text())
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "b1")


def test_unreadable_bag_is_a_clear_error(tmp_path):
    bag = tmp_path / "broken"
    bag.mkdir()
    (bag / "broken_0.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(ValueError, match="not a readable MCAP file"):
        read_summary(bag)


def test_unfinished_recording_is_still_readable(tmp_path):
    """A recorder killed before close: the complete chunks can be summarized and replayed."""
    import shutil

    from std_msgs.msg import String

    from primitive_wbc.recording import iter_raw_messages

    bag = BagWriter(tmp_path / "live", chunk_size=2000)
    bag.add_topic("/s", "std_msgs/msg/String")
    for i in range(300):
        bag.write("/s", serialize_message(String(data=f"m{i:04d}" + "x" * 40)), 1000 * (300 - i))
    bag.flush()  # what is on disk when the process dies now
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    shutil.copy(tmp_path / "live" / "live_0.mcap", crashed / "crashed_0.mcap")
    bag.close()
    summary = read_summary(crashed)
    assert not summary.complete
    n = summary.counts()["/s"]
    assert 200 < n < 300  # the chunk in memory is lost
    rows = list(iter_raw_messages(crashed))
    assert len(rows) == n
    assert [t for _, _, t, _ in rows] == sorted(t for _, _, t, _ in rows)  # log-time order
    assert read_summary(tmp_path / "live").complete


class FakeClock:
    """Wall time that advances 50 us per reading (a busy-wait) and by the slept time."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        self.t += 50e-6
        return self.t

    def sleep(self, s: float) -> None:
        self.t += s


@pytest.mark.parametrize("rate", [1.0, 2.0, 0.5])
def test_play_keeps_the_recorded_spacing(rate):
    clock = FakeClock()
    stamps = [0, 1_000_000, 2_000_000, 50_000_000, 50_000_000, 1_000_000_000]
    out = []
    result = play(
        [("/t", "T", s, bytes([i])) for i, s in enumerate(stamps)],
        lambda topic, data: out.append((clock.t, data)),
        rate=rate,
        clock=clock,
        sleep=clock.sleep,
    )
    assert [d for _, d in out] == [bytes([i]) for i in range(len(stamps))]
    t0 = out[0][0]
    for (t, _), s in zip(out, stamps, strict=True):
        assert t - t0 == pytest.approx(s * 1e-9 / rate, abs=2e-3)
        assert t - t0 >= s * 1e-9 / rate - 1e-12  # never early
    assert result["count"] == len(stamps) and result["bag_s"] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        play([], lambda *a: None, rate=0)


def test_parse_preset():
    from primitive_wbc.bringup import GRAPH_PRESET
    from primitive_wbc.recorder_node import parse_preset

    assert parse_preset("") == {}
    assert parse_preset(" /a=pkg/msg/A , /b=pkg/msg/B@transient_local") == {
        "/a": ("pkg/msg/A", False),
        "/b": ("pkg/msg/B", True),
    }
    graph = parse_preset(GRAPH_PRESET)
    assert graph["/joint_commands"] == ("sensor_msgs/msg/JointState", False)
    assert graph["/reference_trajectory"][1] is True  # latched
    for bad in ("/a", "/a=", "=pkg/msg/A", "/a=pkg/msg/A@durable"):
        with pytest.raises(ValueError):
            parse_preset(bad)
