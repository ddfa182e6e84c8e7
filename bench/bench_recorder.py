"""Can the Python recorder keep up with the graph's 1 kHz topics? Counts lost, CPU per message.

A publisher process (reliable, depth 10, as sim_bridge) sends the graph's high-rate traffic
at 1 kHz wall time for ``DURATION`` s:
``/clock``, ``/robot_state`` (29 joints, base, 6 contact wrenches) and ``/joint_commands``
at 1 kHz, ``/joint_states`` and ``/base_state`` at 100 Hz = 3200 messages/s. The recorder
(``primitive_wbc_record``) records them in its own process (env ``BENCH_RECORDER_SECONDS``,
``BENCH_RECORDER_PUB_DEPTH``, ``BENCH_RECORDER_EXECUTORS`` change the set-up); afterwards
the bag's counts are compared with what was sent, and the recorder's CPU time (from /proc) is
divided by the messages it wrote. Both executors are measured in the same run (ratios are
what carries over: the 2 cores are shared).

Writes ``results/bench/recorder.json``. Run: ``.venv/bin/python bench/bench_recorder.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from primitive_wbc.recording import read_summary  # noqa: E402
from primitive_wbc.ros_env import isolated_ros_env  # noqa: E402

DURATION = float(os.environ.get("BENCH_RECORDER_SECONDS", "10"))
#: history depth of the publishers (sim_bridge: 10); a reliable keep-last writer drops what a
#: slow reader has not acknowledged once its history is full
PUB_DEPTH = int(os.environ.get("BENCH_RECORDER_PUB_DEPTH", "10"))
EXECUTORS = os.environ.get("BENCH_RECORDER_EXECUTORS", "events,single").split(",")
PY = sys.executable

PUBLISHER = textwrap.dedent(
    """
    import json, sys, time
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from nav_msgs.msg import Odometry
    from geometry_msgs.msg import Wrench
    from primitive_wbc_interfaces.msg import RobotState
    duration, DEPTH = float(sys.argv[1]), int(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node("bench_pub")
    names = [f"joint_{i}" for i in range(29)]
    links = ["left_ankle_roll_link", "right_ankle_roll_link", "pelvis_contour_link",
             "left_hip_yaw_link", "right_hip_yaw_link", "right_hand_contact"]
    pubs = {"/clock": (node.create_publisher(Clock, "/clock", DEPTH), Clock()),
            "/joint_states": (node.create_publisher(JointState, "/joint_states", DEPTH),
                JointState(name=names, position=[0.1] * 29, velocity=[0.2] * 29,
                           effort=[0.3] * 29)),
            "/joint_commands": (node.create_publisher(JointState, "/joint_commands", DEPTH),
                JointState(name=names, effort=[0.3] * 29)),
            "/base_state": (node.create_publisher(Odometry, "/base_state", DEPTH), Odometry())}
    state = RobotState()
    state.joint_state = JointState(name=names, position=[0.1] * 29, velocity=[0.2] * 29,
                                   effort=[0.3] * 29)
    state.contacts.names = links
    state.contacts.wrenches = [Wrench() for _ in links]
    pubs["/robot_state"] = (node.create_publisher(RobotState, "/robot_state", DEPTH), state)
    every = {"/joint_states": 10, "/base_state": 10}  # steps; the others every step
    deadline = time.monotonic() + 30
    while not all(p.get_subscription_count() for p, _ in pubs.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() > deadline:
            sys.exit("recorder did not subscribe")
    n = int(duration * 1000)
    t0 = time.perf_counter()
    late = 0
    for i in range(1, n + 1):
        sec, nsec = divmod(i * 1_000_000, 1_000_000_000)
        for topic, (pub, msg) in pubs.items():
            if i % every.get(topic, 1):
                continue
            if topic == "/clock":
                msg.clock.sec, msg.clock.nanosec = sec, nsec
            else:
                msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
            pub.publish(msg)
        wait = t0 + i * 1e-3 - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        else:
            late += 1
    elapsed = time.perf_counter() - t0
    for pub, _ in pubs.values():
        pub.wait_for_all_acked(rclpy.duration.Duration(seconds=20))
    sent = {t: n // every.get(t, 1) for t in pubs}
    print(json.dumps({"sent": sent, "elapsed_s": elapsed, "late": late}))
    node.destroy_node()
    rclpy.try_shutdown()
    """
)


def cpu_seconds(pid: int) -> float:
    """utime + stime of a live process, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(executor: str, tmp: Path, domain: int) -> dict:
    env = isolated_ros_env(domain)
    bag = tmp / f"bench_{executor}"
    recorder = subprocess.Popen(
        [PY, "-m", "primitive_wbc.recorder_node", "--ros-args", "-p", f"bag_dir:={tmp}"]
        + ["-p", f"bag_name:={bag.name}", "-p", f"executor:={executor}"]
        + ["-p", "exclude:=^/(rosout|parameter_events)$"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    script = tmp / "pub.py"
    script.write_text(PUBLISHER)
    time.sleep(1.0)
    cpu0 = cpu_seconds(recorder.pid)
    pub = subprocess.run(
        [PY, str(script), str(DURATION), str(PUB_DEPTH)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    cpu1 = cpu_seconds(recorder.pid)
    recorder.send_signal(signal.SIGINT)
    recorder.communicate(timeout=60)
    if pub.returncode != 0:
        raise RuntimeError(pub.stderr[-2000:])
    sent = json.loads(pub.stdout.strip().splitlines()[-1])
    got = read_summary(bag).counts()
    n_sent = sum(sent["sent"].values())
    n_got = sum(got.get(t, 0) for t in sent["sent"])
    return {
        "executor": executor,
        "sent": n_sent,
        "recorded": n_got,
        "lost": n_sent - n_got,
        "publish_s": sent["elapsed_s"],
        "msgs_per_s": n_sent / sent["elapsed_s"],
        "recorder_cpu_s": cpu1 - cpu0,
        "recorder_cpu_fraction": (cpu1 - cpu0) / sent["elapsed_s"],
        "cpu_us_per_msg": 1e6 * (cpu1 - cpu0) / max(n_got, 1),
        "bag_mb": (bag / f"{bag.name}_0.mcap").stat().st_size / 1e6,
    }


def main() -> None:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, executor in enumerate(EXECUTORS):
            rows.append(run(executor, Path(tmp), (os.getpid() + k) % 100 + 1))
    print(
        f"recorder, the graph's traffic (3200 msg/s) for {DURATION:.0f} s, "
        f"publisher depth {PUB_DEPTH} "
        "(2 shared cores)"
    )
    print(
        f"{'executor':>8} {'sent':>7} {'lost':>5} {'msg/s':>7} {'cpu %':>6} {'us/msg':>7} {'MB':>6}"
    )
    for r in rows:
        print(
            f"{r['executor']:>8} {r['sent']:>7} {r['lost']:>5} {r['msgs_per_s']:>7.0f} "
            f"{100 * r['recorder_cpu_fraction']:>6.1f} {r['cpu_us_per_msg']:>7.1f} "
            f"{r['bag_mb']:>6.2f}"
        )
    out = ROOT / "results" / "bench" / "recorder.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    doc = {"duration_s": DURATION, "publisher_depth": PUB_DEPTH, "runs": rows}
    out.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
