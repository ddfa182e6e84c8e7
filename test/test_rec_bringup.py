"""Bring-up (``primitive_wbc.bringup.Graph``) with the real recorder and dummy node processes.

The dummies stand in for the three nodes: a talker that publishes ``/clock`` and a topic at
200 Hz once the recorder listens, and counts what it sent; a stubborn process that ignores
SIGINT and SIGTERM (stop must escalate to SIGKILL). Checks: readiness in order, a clean stop
with the recorder last, the bag closed and valid with exactly the talker's counts, clear
errors for a node that dies and for one that never becomes ready.
"""

from __future__ import annotations

import json
import os
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from primitive_wbc.bringup import RECORDER, Graph, NodeSpec, default_specs
from primitive_wbc.recording import read_metadata, read_summary

PY = sys.executable

TALKER = textwrap.dedent(
    """
    import json, signal, sys, time
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Int64
    from std_srvs.srv import Trigger
    out = sys.argv[1]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    signal.signal(signal.SIGINT, lambda s, f: stop.append(s))
    node = rclpy.create_node("talker")
    clock = node.create_publisher(Clock, "/clock", 100)
    pub = node.create_publisher(Int64, "/talker/count", 100)
    node.create_service(Trigger, "/talker/trigger", lambda req, res: res)
    while not stop and not (pub.get_subscription_count() and clock.get_subscription_count()):
        rclpy.spin_once(node, timeout_sec=0.01)
    n = 0
    while not stop:
        n += 1
        c = Clock(); c.clock.sec, c.clock.nanosec = divmod(n * 5_000_000, 1_000_000_000)
        clock.publish(c)
        pub.publish(Int64(data=n))
        rclpy.spin_once(node, timeout_sec=0.005)
    pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
    clock.wait_for_all_acked(rclpy.duration.Duration(seconds=5))
    open(out, "w").write(json.dumps({"sent": n}))
    node.destroy_node()
    rclpy.try_shutdown()
    """
)

STUBBORN = textwrap.dedent(
    """
    import signal, time
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, signal.SIG_IGN)
    time.sleep(600)
    """
)


def _recorder_spec(tmp_path) -> NodeSpec:
    return NodeSpec(
        RECORDER,
        (PY, "-m", "primitive_wbc.recorder_node", "--ros-args")
        + ("-p", f"bag_dir:={tmp_path / 'bags'}", "-p", "bag_name:=graph")
        + ("-p", "include:=^/(clock|talker/.*)$"),
        nodes=(RECORDER,),
    )


def test_graph_up_and_down_with_bag(tmp_path):
    talker = tmp_path / "talker.py"
    talker.write_text(TALKER)
    result = tmp_path / "talker.json"
    specs = [
        _recorder_spec(tmp_path),
        NodeSpec(
            "talker",
            (PY, str(talker), str(result)),
            publishers=("/talker/count", "/clock"),
            services=("/talker/trigger",),
            recorded=("/talker/count", "/clock"),
            cpus=(0,),
        ),
        NodeSpec("stubborn", (PY, "-c", STUBBORN), stop_timeout=1.0),
    ]
    graph = Graph(
        specs=specs, bag_dir=tmp_path / "bags", bag_name="graph", log_dir=tmp_path / "logs"
    )
    t0 = time.monotonic()
    with graph:
        assert [p.spec.name for p in graph.procs] == [RECORDER, "talker", "stubborn"]
        graph.wait_ready(10)
        time.sleep(1.0)  # ~200 messages
        assert all(p.popen.poll() is None for p in graph.procs)
        procs = {p.spec.name: p.popen for p in graph.procs}
        # the talker was placed on CPU 0, with every thread it started (rclpy's, DDS's)
        tids = [int(t) for t in os.listdir(f"/proc/{procs['talker'].pid}/task")]
        assert len(tids) > 1
        assert all(os.sched_getaffinity(t) == {0} for t in tids)
        assert os.sched_getaffinity(procs["stubborn"].pid) == os.sched_getaffinity(0)
    assert time.monotonic() - t0 < 60
    assert procs[RECORDER].returncode == 0  # closed cleanly after everyone else
    assert procs["talker"].returncode == 0
    assert procs["stubborn"].returncode == -9  # ignored SIGINT and SIGTERM: killed
    sent = json.loads(result.read_text())["sent"]
    assert sent > 50
    counts = read_summary(graph.bag_path).counts()
    assert counts["/talker/count"] == sent
    assert counts["/clock"] == sent
    assert read_metadata(graph.bag_path)["message_count"] == sum(counts.values())
    log = (tmp_path / "logs" / "recorder.log").read_text()
    assert any(line.split()[:2] == ["/talker/count", str(sent)] for line in log.splitlines())


def test_dead_node_is_reported(tmp_path):
    specs = [NodeSpec("crasher", (PY, "-c", "import sys; sys.exit(3)"), publishers=("/x",))]
    graph = Graph(specs=specs, log_dir=tmp_path, ready_timeout=20)
    with pytest.raises(RuntimeError, match="crasher exited with status 3"):
        with graph:
            pass
    assert graph.procs == []


def test_not_ready_names_what_is_missing(tmp_path):
    specs = [NodeSpec("idle", (PY, "-c", "import time; time.sleep(60)"), services=("/never",))]
    graph = Graph(specs=specs, log_dir=tmp_path, ready_timeout=2)
    with pytest.raises(RuntimeError, match=r"missing \['/never'\]"):
        graph.start()
    codes = graph.stop()
    assert codes["idle"] is not None  # stopped, not left running


def test_default_specs_compose_the_lockstep_pair(tmp_path):
    """The default layout: sim_bridge and torque_controller in one process, both nodes'
    params files, node-qualified overrides, started paused; separate: four processes."""
    from primitive_wbc.bringup import LOOP, with_params

    specs = default_specs(tmp_path, "run1")
    assert [s.name for s in specs] == [RECORDER, LOOP, "primitive_server"]
    loop = with_params(specs, "torque_controller", mode="paper")[1]
    assert loop.command[0].endswith("/primitive_wbc_loop")
    files = [loop.command[i + 1] for i, x in enumerate(loop.command) if x == "--params-file"]
    assert [Path(f).name for f in files] == ["sim_bridge.yaml", "torque_controller.yaml"]
    assert "sim_bridge:start_paused:=true" in loop.command and loop.starts_paused
    assert "torque_controller:mode:=paper" in loop.command
    assert "/joint_commands" in loop.recorded and "/robot_state" in loop.recorded
    separate = with_params(default_specs(tmp_path, "run1", layout="separate"), "sim_bridge", x=1)
    by_name = {s.name: s for s in separate}
    assert "x:=1" in by_name["sim_bridge"].command
    assert "x:=1" not in by_name["torque_controller"].command
    with pytest.raises(ValueError, match="layout"):
        default_specs(tmp_path, "run1", layout="one")


def test_default_specs_use_console_scripts_and_configs(tmp_path):
    specs = default_specs(tmp_path, "run1", layout="separate")
    assert [s.name for s in specs] == [
        RECORDER,
        "sim_bridge",
        "primitive_server",
        "torque_controller",
    ]
    by_name = {s.name: s for s in specs}
    for name in ("sim_bridge", "primitive_server", "torque_controller"):
        assert by_name[name].command[0].endswith("/" + name)
        assert "--ros-args" in by_name[name].command
    assert "use_sim_time:=true" in by_name["primitive_server"].command
    # the lock-step pair shares one CPU, the rest run on the others
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) >= 2:
        assert by_name["sim_bridge"].cpus == by_name["torque_controller"].cpus == (cpus[0],)
        assert by_name[RECORDER].cpus == by_name["primitive_server"].cpus == tuple(cpus[1:])
    unpinned = default_specs(tmp_path, "run1", pin=False, layout="separate")
    assert all(s.cpus is None for s in unpinned)
    assert "use_sim_time:=true" not in by_name["sim_bridge"].command  # it publishes /clock
    # the controller's time is the stamp of the state it answers (primitive_wbc.topics)
    assert "use_sim_time:=true" not in by_name["torque_controller"].command
    assert f"bag_dir:={tmp_path.resolve()}" in by_name[RECORDER].command
    assert "/joint_commands" in by_name["torque_controller"].recorded


def test_cli_stops_cleanly_on_ctrl_c(tmp_path):
    import signal
    import subprocess

    talker = tmp_path / "talker.py"
    talker.write_text(TALKER)
    rec = _recorder_spec(tmp_path)
    specs = [
        {"name": rec.name, "command": list(rec.command), "nodes": list(rec.nodes)},
        {
            "name": "talker",
            "command": [PY, str(talker), str(tmp_path / "talker.json")],
            "publishers": ["/talker/count"],
            "recorded": ["/talker/count"],
        },
    ]
    (tmp_path / "specs.json").write_text(json.dumps(specs))
    cli = subprocess.Popen(
        [PY, "-m", "primitive_wbc.bringup", "--specs", str(tmp_path / "specs.json")]
        + ["--bag-dir", str(tmp_path / "bags"), "--bag-name", "graph"]
        + ["--log-dir", str(tmp_path / "logs")],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        for line in cli.stderr:
            if "graph up" in line:
                break
        else:
            pytest.fail("bring-up never came up")
        time.sleep(0.5)
        cli.send_signal(signal.SIGINT)  # what Ctrl-C in the terminal does
        _, err = cli.communicate(timeout=60)
    finally:
        cli.kill()
    assert cli.returncode == 0, err
    assert "'recorder': 0" in err and "'talker': 0" in err
    sent = json.loads((tmp_path / "talker.json").read_text())["sent"]
    assert read_summary(tmp_path / "bags" / "graph").counts()["/talker/count"] == sent


def test_children_close_the_bag_when_bringup_is_killed(tmp_path):
    """SIGKILL of the bring-up: the children get SIGTERM (pdeathsig); the bag is still closed."""
    import signal
    import subprocess

    talker = tmp_path / "talker.py"
    talker.write_text(TALKER)
    rec = _recorder_spec(tmp_path)
    script = tmp_path / "up.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import time
            from primitive_wbc.bringup import Graph, NodeSpec
            specs = [NodeSpec({rec.name!r}, {rec.command!r}, nodes={rec.nodes!r}),
                     NodeSpec("talker", ({PY!r}, {str(talker)!r}, {str(tmp_path / "t.json")!r}),
                              publishers=("/talker/count",), recorded=("/talker/count",))]
            g = Graph(specs=specs, log_dir={str(tmp_path / "logs")!r}).start()
            print("up", flush=True)
            time.sleep(600)
            """
        )
    )
    up = subprocess.Popen([PY, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        assert up.stdout.readline().strip() == "up"
        time.sleep(0.5)
        up.send_signal(signal.SIGKILL)
        up.wait(10)
    finally:
        up.kill()
    meta = tmp_path / "bags" / "graph" / "metadata.yaml"
    deadline = time.monotonic() + 30
    while not meta.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert meta.exists(), (tmp_path / "logs" / "recorder.log").read_text()
    time.sleep(0.5)
    assert read_summary(tmp_path / "bags" / "graph").counts()["/talker/count"] > 0


def test_recorder_stops_while_publishers_keep_going(tmp_path):
    """SIGINT to the recorder alone: it drains at most drain_max s, then closes the bag."""
    import signal
    import subprocess

    talker = tmp_path / "talker.py"
    talker.write_text(TALKER)
    rec = _recorder_spec(tmp_path)
    recorder = subprocess.Popen(
        [*rec.command, "-p", "drain_max:=1.0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    pub = subprocess.Popen([PY, str(talker), str(tmp_path / "t.json")])
    lines: list[bytes] = []
    reader = threading.Thread(target=lambda: lines.extend(recorder.stderr), daemon=True)
    reader.start()
    try:
        # recording the talker (a loaded machine takes seconds to start a recorder)
        deadline = time.monotonic() + 60.0
        while not any(b"recording /talker/count" in x for x in list(lines)):
            assert recorder.poll() is None and time.monotonic() < deadline, b"".join(lines)
            time.sleep(0.05)
        time.sleep(1.0)
        recorder.send_signal(signal.SIGINT)
        t0 = time.monotonic()
        recorder.wait(timeout=20)
        assert time.monotonic() - t0 < 5.0
        reader.join(timeout=10)
        err = b"".join(lines)
    finally:
        recorder.kill()
        pub.send_signal(signal.SIGINT)
        pub.wait(10)
    assert recorder.returncode == 0, err
    assert b"still receiving" in err
    assert read_summary(tmp_path / "bags" / "graph").counts()["/talker/count"] > 0


def test_preset_subscriptions_adapt_to_the_publishers(tmp_path):
    """Preset before the publisher exists: a wrong durability is corrected (all recorded), a
    wrong type is dropped with a warning."""
    import signal
    import subprocess

    talker = tmp_path / "talker.py"
    talker.write_text(TALKER)
    rec = _recorder_spec(tmp_path)
    preset = "/talker/count=std_msgs/msg/Int64@transient_local,/clock=std_msgs/msg/String"
    recorder = subprocess.Popen(
        [*rec.command, "-p", f"preset:={preset}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    result = tmp_path / "t.json"
    lines: list[bytes] = []
    reader = threading.Thread(target=lambda: lines.extend(recorder.stderr), daemon=True)
    reader.start()
    try:
        # subscribed (the preset) before the talker exists: wait for it, not a fixed time
        # (a loaded machine starts the recorder in more than a second)
        deadline = time.monotonic() + 60.0
        while not any(b"recording /talker/count" in x for x in list(lines)):
            assert recorder.poll() is None and time.monotonic() < deadline, b"".join(lines)
            time.sleep(0.05)
        pub = subprocess.Popen([PY, str(talker), str(result)])
        # the talker's discovery decides when the recorder adapts (seconds on a loaded machine):
        # wait for both adaptations, then let it record a while
        wanted = (b"QoS differs from the preset, resubscribing", b"/clock is rosgraph_msgs")
        deadline = time.monotonic() + 60.0
        while not all(any(w in x for x in list(lines)) for w in wanted):
            assert recorder.poll() is None and time.monotonic() < deadline, b"".join(lines)
            time.sleep(0.05)
        time.sleep(1.0)
        pub.send_signal(signal.SIGINT)
        pub.wait(20)
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=30)
        reader.join(timeout=10)
        err = b"".join(lines)
    finally:
        recorder.kill()
    assert recorder.returncode == 0, err
    assert b"/talker/count: QoS differs from the preset, resubscribing" in err
    assert b"/clock is rosgraph_msgs/msg/Clock, not std_msgs/msg/String" in err
    counts = read_summary(tmp_path / "bags" / "graph").counts()
    assert counts["/talker/count"] == json.loads(result.read_text())["sent"]
    assert "/clock" not in counts
