"""Recording round trip on a real rclpy graph: publisher process -> recorder process -> bag.

The bag is read back with the independent reader (``mcap_ros2.reader.read_ros2_messages``)
and compared message by message with what the publisher sent; ``metadata.yaml`` must agree.
Service events: ``mcap_ros2`` 0.6 (like rosidl_adapter) rejects type names ending in
``_Event``, so those are decoded with rclpy's own deserializer from the raw MCAP records, and
their schema halves (``_Request`` / ``_Response``) are checked with ``mcap_ros2``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

from primitive_wbc.recording import read_summary, resolve_bag

PY = sys.executable
N_MSGS = 300
N_CALLS = 3
SERVICE = "/rec_test/list_primitives"

# A publisher process: waits for the recorder's subscriptions, publishes N_MSGS of each topic
# at 1 kHz (sim time = 1 ms per step), calls an introspected service N_CALLS times, waits until
# every reliable message is acknowledged, and prints what it sent as JSON.
PUBLISHER = textwrap.dedent(
    """
    import json, sys, time
    import numpy as np
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
    from rclpy.service_introspection import ServiceIntrospectionState
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from geometry_msgs.msg import WrenchStamped
    from std_msgs.msg import String
    from primitive_wbc_interfaces.srv import ListPrimitives

    n, n_calls, service = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    rclpy.init()
    node = rclpy.create_node("rec_test_pub")
    rng = np.random.default_rng(7)
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    desc = node.create_publisher(String, "/robot_description", latched)
    desc.publish(String(data="<robot name='g1'/>"))  # before the recorder subscribes
    pubs = {
        "/clock": node.create_publisher(Clock, "/clock", 100),
        "/joint_states": node.create_publisher(JointState, "/joint_states", 100),
        "/contact_wrench/left_ankle_roll_link":
            node.create_publisher(WrenchStamped, "/contact_wrench/left_ankle_roll_link", 100),
    }
    def handle(request, response):
        response.names = ["touch_wall", request.__class__.__name__]
        return response
    srv = node.create_service(ListPrimitives, service, handle)
    srv.configure_introspection(
        node.get_clock(), QoSProfile(depth=100), ServiceIntrospectionState.CONTENTS)
    client = node.create_client(ListPrimitives, service)
    deadline = time.monotonic() + 30
    event_topic = service + "/_service_event"
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if (all(p.get_subscription_count() > 0 for p in pubs.values())
                and node.count_subscribers(event_topic) > 0
                and desc.get_subscription_count() > 0):
            break
    else:
        sys.exit("recorder did not subscribe")
    sent = {"positions": [], "wrench_z": [], "stamps_ns": []}
    t0 = time.perf_counter()
    for i in range(1, n + 1):
        t_ns = i * 1_000_000
        stamp = node.get_clock().now().to_msg()
        stamp.sec, stamp.nanosec = divmod(t_ns, 1_000_000_000)
        c = Clock(); c.clock = stamp
        pubs["/clock"].publish(c)
        q = rng.normal(size=3)
        js = JointState(name=["a", "b", "c"], position=q.tolist(), velocity=[0.0] * 3)
        js.header.stamp = stamp
        pubs["/joint_states"].publish(js)
        w = WrenchStamped(); w.header.stamp = stamp; w.header.frame_id = "left_ankle_roll_link"
        w.wrench.force.z = float(i)
        pubs["/contact_wrench/left_ankle_roll_link"].publish(w)
        sent["positions"].append(q.tolist()); sent["wrench_z"].append(float(i))
        sent["stamps_ns"].append(t_ns)
        while time.perf_counter() < t0 + i * 1e-3:
            pass
    for _ in range(n_calls):
        future = client.call_async(ListPrimitives.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=10)
        assert future.result() is not None
    for p in list(pubs.values()) + [desc]:
        p.wait_for_all_acked(Duration(seconds=10))
    for _ in range(20):
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(sent), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    """
)


def _run_recording(tmp_path: Path) -> tuple[dict, str, Path]:
    """Recorder + publisher processes; returns (what was sent, recorder stdout, bag path)."""
    env = dict(os.environ)
    bag = tmp_path / "bags" / "roundtrip"
    recorder = subprocess.Popen(
        [PY, "-m", "primitive_wbc.recorder_node", "--ros-args"]
        + ["-p", f"bag_dir:={bag.parent}", "-p", "bag_name:=roundtrip"]
        # only this test's topics: a foreign graph on a colliding domain id stays out
        + [
            "-p",
            "include:=^/(clock|joint_states|contact_wrench/.*|robot_description|rec_test/.*)$",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    script = tmp_path / "publisher.py"
    script.write_text(PUBLISHER)
    try:
        pub = subprocess.run(
            [PY, str(script), str(N_MSGS), str(N_CALLS), SERVICE],
            env=env,
            capture_output=True,
            text=True,
            timeout=90,
        )
        assert pub.returncode == 0, pub.stderr[-3000:]
    finally:
        recorder.send_signal(signal.SIGINT)
        out, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err[-3000:]
    return json.loads(pub.stdout.strip().splitlines()[-1]), out, bag


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return _run_recording(tmp_path_factory.mktemp("rec"))


def test_bag_layout_and_metadata(recording):
    sent, out, bag = recording
    assert (bag / "metadata.yaml").is_file()
    assert (bag / "roundtrip_0.mcap").is_file()
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["roundtrip_0.mcap"]
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    assert counts["/clock"] == N_MSGS
    assert counts["/joint_states"] == N_MSGS
    assert counts["/contact_wrench/left_ankle_roll_link"] == N_MSGS
    assert counts["/robot_description"] == 1
    assert counts[SERVICE + "/_service_event"] == 2 * N_CALLS  # request received, response sent
    assert info["message_count"] == sum(counts.values())
    # sim time: the first /clock is at 1 ms (the latched description may come before it, at
    # 0), the last at N ms, and the service events after it are stamped with it
    start = info["starting_time"]["nanoseconds_since_epoch"]
    assert start in (0, 1_000_000)
    assert start + info["duration"]["nanoseconds"] == N_MSGS * 1_000_000
    topics = {
        t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]
    }
    desc_qos = topics["/robot_description"]["offered_qos_profiles"][0]
    assert desc_qos["durability"] == "transient_local"
    assert desc_qos["reliability"] == "reliable"
    assert topics["/joint_states"]["type"] == "sensor_msgs/msg/JointState"
    assert topics["/joint_states"]["type_description_hash"].startswith("RIHS01_")
    # the recorder's printed counts and the reader-side summary agree with metadata.yaml
    assert read_summary(bag).counts() == counts
    for topic, n in counts.items():
        assert any(line.split()[:2] == [topic, str(n)] for line in out.splitlines()), out


def test_independent_reader_decodes_what_was_published(recording):
    sent, _, bag = recording
    _, mcap_path = resolve_bag(bag)
    plain = [
        "/clock",
        "/joint_states",
        "/contact_wrench/left_ankle_roll_link",
        "/robot_description",
    ]
    got: dict[str, list] = {t: [] for t in plain}
    for m in read_ros2_messages(str(mcap_path), topics=plain):
        got[m.channel.topic].append((m.log_time_ns, m.ros_msg))
    assert [t for t, _ in got["/clock"]] == sent["stamps_ns"]  # stamped with their own time
    clocks = [c.clock.sec * 1_000_000_000 + c.clock.nanosec for _, c in got["/clock"]]
    assert clocks == sent["stamps_ns"]
    positions = np.array([js.position for _, js in got["/joint_states"]])
    np.testing.assert_array_equal(positions, np.array(sent["positions"]))
    assert [js.name for _, js in got["/joint_states"]][0] == ["a", "b", "c"]
    forces = [w.wrench.force.z for _, w in got["/contact_wrench/left_ankle_roll_link"]]
    assert forces == sent["wrench_z"]
    assert got["/robot_description"][0][1].data == "<robot name='g1'/>"
    # /joint_states is a stamp topic (sim_bridge's): recorded at its own stamp, whatever the
    # order the recorder took the topics in (beside two busy loops, one stamped 1 ms came
    # after the /clock of 4 ms); the wrench, a plain topic, at the latest sim time received
    for t, js in got["/joint_states"]:
        assert t == js.header.stamp.sec * 1_000_000_000 + js.header.stamp.nanosec
    assert all(t > 0 for t, _ in got["/contact_wrench/left_ankle_roll_link"])


def test_service_events_recorded(recording):
    from rclpy.serialization import deserialize_message

    from primitive_wbc_interfaces.srv import ListPrimitives

    _, _, bag = recording
    _, mcap_path = resolve_bag(bag)
    events = []
    with open(mcap_path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages(
            topics=[SERVICE + "/_service_event"]
        ):
            assert schema.name == "primitive_wbc_interfaces/srv/ListPrimitives_Event"
            assert schema.encoding == "ros2msg"
            text = schema.data.decode()
            events.append(deserialize_message(message.data, ListPrimitives.Event))
    assert "MSG: service_msgs/ServiceEventInfo" in text
    assert "MSG: primitive_wbc_interfaces/ListPrimitives_Response" in text
    kinds = sorted(e.info.event_type for e in events)
    assert kinds == [1] * N_CALLS + [2] * N_CALLS  # REQUEST_RECEIVED, RESPONSE_SENT
    responses = [e.response[0] for e in events if e.info.event_type == 2]
    assert all(list(r.names)[0] == "touch_wall" for r in responses)


# A subscriber process: receives /joint_states and /clock of a replay, prints when the replay
# published each /joint_states (its DDS source timestamp, s: the replay's pacing, not this
# process's own scheduling, which on 2 busy cores delivers in bursts) and contents as JSON.
SUBSCRIBER = textwrap.dedent(
    """
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, DurabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    n = int(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("rec_test_sub")
    got = {"t": [], "positions": [], "clock_ns": [], "description": []}
    def on_js(msg, info):
        got["t"].append(info["source_timestamp"] * 1e-9)
        got["positions"].append(list(msg.position))
    def on_clock(msg):
        got["clock_ns"].append(msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)
    node.create_subscription(JointState, "/joint_states", on_js, 1000)
    node.create_subscription(Clock, "/clock", on_clock, 1000)
    node.create_subscription(
        String, "/robot_description", lambda m: got["description"].append(m.data),
        QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    print("ready", flush=True)
    deadline = time.monotonic() + 60
    while (len(got["t"]) < n or len(got["clock_ns"]) < n) and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.01)
    for _ in range(20):
        rclpy.spin_once(node, timeout_sec=0.01)
    print(json.dumps(got), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    """
)


@pytest.mark.parametrize("rate", [1.0, 2.0])
def test_replay_reproduces_the_run(recording, tmp_path, rate):
    sent, _, bag = recording
    script = tmp_path / "subscriber.py"
    script.write_text(SUBSCRIBER)
    sub = subprocess.Popen(
        [PY, str(script), str(N_MSGS)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert sub.stdout.readline().strip() == "ready"
        replay = subprocess.run(
            [PY, "-m", "primitive_wbc.replay", str(bag), "--wait-subscribers", "20"]
            + ["--rate", str(rate), "--topics", "/clock", "/joint_states", "/robot_description"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert replay.returncode == 0, replay.stderr[-3000:]
        out, err = sub.communicate(timeout=60)
    finally:
        sub.kill()
    got = json.loads(out.strip().splitlines()[-1])
    assert got["positions"] == sent["positions"]  # same content, same order, none lost
    assert got["clock_ns"] == sent["stamps_ns"]  # the run's sim time again
    assert got["description"] == ["<robot name='g1'/>"]
    # same spacing: publication (wall, the DDS source timestamp) - recorded time (sim) / rate
    # stays constant: most messages within 10 ms of their due time, and the speed between
    # the 10th and 90th percentile messages within 20 % of the rate (publishing as fast as
    # possible would be ~50x too fast)
    t_rec = np.array(sent["stamps_ns"]) * 1e-9
    t_got = np.array(got["t"])
    lag = t_got - t_rec / rate
    assert np.mean(np.abs(lag - np.median(lag)) < 10e-3) >= 0.8, lag - np.median(lag)
    i, j = int(0.1 * N_MSGS), int(0.9 * N_MSGS)
    speed = (t_rec[j] - t_rec[i]) / (t_got[j] - t_got[i])
    assert abs(speed / rate - 1.0) < 0.2, speed
    assert f"replayed {2 * N_MSGS + 1} messages" in replay.stdout


def test_missing_bag_is_a_clear_error(tmp_path):
    for module in ("primitive_wbc.replay", "primitive_wbc.bag_info"):
        res = subprocess.run(
            [PY, "-m", module, str(tmp_path / "no_such_bag")], capture_output=True, text=True
        )
        assert res.returncode == 2
        assert "no bag at" in res.stderr and "no_such_bag" in res.stderr
        assert "Traceback" not in res.stderr
    (tmp_path / "empty_dir").mkdir()
    res = subprocess.run(
        [PY, "-m", "primitive_wbc.bag_info", str(tmp_path / "empty_dir")],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 2 and "holds no .mcap file" in res.stderr


def test_bag_info_prints_counts(recording):
    _, _, bag = recording
    res = subprocess.run(
        [PY, "-m", "primitive_wbc.bag_info", str(bag)], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    assert "Storage id:        mcap" in res.stdout
    assert "Topic: /joint_states" in res.stdout and f"Count: {N_MSGS} " in res.stdout
    assert "Services:          1" in res.stdout
    assert "WARNING" not in res.stdout
