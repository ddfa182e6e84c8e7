"""Benchmark of sim_bridge: physics step cost, step + publish cost, lock-step real-time factor.

Rows
----
- physics step: ``SimWorld.step`` in the seated scene (held by gravity compensation + PD),
  with the configured collision set-up (reduced hulls, colliding links) and, as the
  baseline of the same run, with the original meshes on every link.
- step + publish: the node's ``tick()`` in this process (step, state read, contact
  wrenches, the messages of a step: ``/robot_state`` every step, ``/clock`` and the standard
  topics every 10th), no subscriber.
- lock-step: the bridge process against the minimal echo controller
  (``sim_bridge_pkg.echo_controller``) in another process; real-time factor at 1 kHz =
  sim time / wall time. Baseline of the same run: the same ping-pong with a "null bridge"
  that publishes the same messages per command without physics (the messaging floor).

Usage: ``.venv/bin/python bench/bench_sim_bridge.py [--steps 5000]``; writes
``results/bench/sim_bridge.json``. Numbers are noisy on the shared 2-core machine: compare
the rows of one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from primitive_wbc.ros_env import isolated_ros_env, stop_process  # noqa: E402
from sim_bridge_pkg import simulator as sm  # noqa: E402

# Publishes, per received command, what the bridge publishes per step (clock, robot state;
# every 10th step joint states and odometry) without any physics: the messaging floor.
NULL_BRIDGE = textwrap.dedent(
    """
    import array, time
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from nav_msgs.msg import Odometry
    from geometry_msgs.msg import Wrench
    from primitive_wbc_interfaces.msg import RobotState
    from sensor_msgs.msg import JointState
    from primitive_wbc import robot, topics
    from primitive_wbc.params import load_params
    from sim_bridge_pkg.simulator import load_scene_config

    rclpy.init()
    node = rclpy.create_node("null_bridge")
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    names = robot.joint_names(robot.load_pinocchio_model())
    links = load_scene_config().contact_links
    every = int(load_params("sim_bridge")["standard_topics_every"])
    pc = node.create_publisher(Clock, topics.CLOCK, qos)
    ps = node.create_publisher(RobotState, topics.ROBOT_STATE, qos)
    pb_ = node.create_publisher(Odometry, topics.BASE_STATE, qos)
    pj = node.create_publisher(JointState, topics.JOINT_STATES, qos)
    state = RobotState()
    js = state.joint_state
    js.name = names
    js.position = array.array("d", bytes(8 * len(names)))
    js.velocity = array.array("d", bytes(8 * len(names)))
    js.effort = array.array("d", bytes(8 * len(names)))
    state.contacts.names = list(links)
    state.contacts.wrenches = [Wrench() for _ in links]
    clock = Clock()
    steps = [0]
    def publish():
        s, ns = divmod(steps[0] * 1_000_000, 1_000_000_000)
        clock.clock.sec, clock.clock.nanosec = s, ns
        pc.publish(clock)
        for h in (state.header, js.header, state.base.header, state.contacts.header):
            h.stamp = clock.clock
        ps.publish(state)
        if steps[0] % every == 0:
            pb_.publish(state.base)
            pj.publish(js)
    def on_command(msg):
        steps[0] += 1
        publish()
    node.create_subscription(JointState, topics.JOINT_COMMAND, on_command, qos)
    ex = EventsExecutor()
    ex.add_node(node)
    last = 0.0
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
            if time.monotonic() - last > 0.1:
                publish()
                last = time.monotonic()
    except Exception:
        pass
    finally:
        rclpy.try_shutdown()
    """
)


def stats_us(seconds: list[float]) -> dict[str, float]:
    us = np.asarray(seconds) * 1e6
    return {
        "median": float(np.median(us)),
        "p99": float(np.percentile(us, 99)),
        "max": float(us.max()),
    }


def seated_world(config: sm.SceneConfig) -> tuple[sm.SimWorld, sm.GravityPD]:
    w = sm.SimWorld(config)
    q0 = w.state().q
    ctl = sm.GravityPD(w.pin_model, q0[7:], *sm.inertia_capped_gains(w.pin_model, [q0], w.dt))
    for _ in range(500):
        w.step(ctl(w.state()))
    return w, ctl


def bench_step(n: int) -> dict:
    """Physics step cost, configured scene vs original meshes on all links (interleaved)."""
    cfg = sm.load_scene_config()
    full = dataclasses.replace(cfg, collision_links=("all",), hull_tolerance=0.0)
    worlds = {"configured": seated_world(cfg), "full_meshes_all_links": seated_world(full)}
    times: dict[str, list[float]] = {k: [] for k in worlds}
    for _ in range(10):
        for key, (w, ctl) in worlds.items():
            for _ in range(n // 10):
                tau = ctl(w.state())
                t0 = time.perf_counter()
                w.step(tau)
                times[key].append(time.perf_counter() - t0)
    for w, _ in worlds.values():
        w.close()
    return {k: stats_us(v) for k, v in times.items()}


def bench_tick(n: int) -> dict:
    """The node's tick (step + publish) in this process, no subscriber."""
    import rclpy

    from sim_bridge_pkg.sim_bridge_node import SimBridge

    rclpy.init()
    try:
        node = SimBridge()
        w = node.world
        q0 = w.state().q
        gains = sm.inertia_capped_gains(w.pin_model, [q0], w.dt)
        ctl = sm.GravityPD(w.pin_model, q0[7:], *gains)  # the seated hold, as in bench_step
        times, publish = [], []
        for k in range(n + 500):
            node._cmd[:] = ctl(w.state())  # outside the timed region
            node._cmd_step = w.steps  # a command answering the current state (lock-step)
            t0 = time.perf_counter()
            node.tick()
            if k >= 500:
                times.append(time.perf_counter() - t0)
        for _ in range(n // 5):
            t0 = time.perf_counter()
            node.publish_state()
            publish.append(time.perf_counter() - t0)
        node.close()
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    return {"step_publish": stats_us(times), "publish_only": stats_us(publish)}


def run_pingpong(name: str, bridge_cmd: list[str], n: int, domain: int) -> dict:
    """Start a bridge process and the echo controller; return the echo's report."""
    env = isolated_ros_env(domain)
    log = open(ROOT / "results" / "bench" / f"sim_bridge_pingpong_{name}.log", "w")
    bridge = subprocess.Popen(bridge_cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    try:
        echo = subprocess.run(
            [sys.executable, "-m", "sim_bridge_pkg.echo_controller", "--count", str(n)]
            + ["--timeout", "240"],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
            cwd=ROOT,
        )
        lines = [ln for ln in echo.stdout.splitlines() if ln.startswith("{")]
        if not lines:
            raise RuntimeError(f"echo controller failed: {echo.stdout[-500:]} {echo.stderr[-500:]}")
        return json.loads(lines[-1])
    finally:
        stop_process(bridge)
        log.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000, help="lock-step steps")
    args = parser.parse_args()
    out_dir = ROOT / "results" / "bench"
    out_dir.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()

    step = bench_step(3000)
    tick = bench_tick(3000)
    domain = os.getpid() % 50 + 20
    bridge = run_pingpong(
        "bridge", [sys.executable, "-m", "sim_bridge_pkg.sim_bridge_node"], args.steps, domain
    )
    null = run_pingpong("null", [sys.executable, "-c", NULL_BRIDGE], args.steps, domain + 1)

    dt_us = 1000.0
    result = {
        "step_us_median": step["configured"]["median"],
        "step_us_p99": step["configured"]["p99"],
        "step_publish_us_median": tick["step_publish"]["median"],
        "step_publish_us_p99": tick["step_publish"]["p99"],
        "publish_us_median": tick["publish_only"]["median"],
        "lockstep_rtf": bridge["rtf"],
        "lockstep_steps": bridge["sent"],
        "lockstep_round_trip_us": 1e6 * bridge["wall_s"] / max(1, bridge["sent"]),
        "null_bridge_rtf": null["rtf"],
        "null_bridge_round_trip_us": 1e6 * null["wall_s"] / max(1, null["sent"]),
        "step_us_median_full_meshes_all_links": step["full_meshes_all_links"]["median"],
        "step_us_p99_full_meshes_all_links": step["full_meshes_all_links"]["p99"],
        "rtf_bound_step_publish": dt_us / tick["step_publish"]["median"],
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "goal_lockstep_rtf": 2.0,
    }
    rows = [
        ("physics step (configured)", step["configured"]),
        ("physics step (original meshes, all links)", step["full_meshes_all_links"]),
        ("step + publish (node tick)", tick["step_publish"]),
        ("publish only (state read + messages)", tick["publish_only"]),
    ]
    print(f"{'cost per 1 ms step':45s} {'median us':>10s} {'p99 us':>10s} {'max us':>10s}")
    for name, s in rows:
        print(f"{name:45s} {s['median']:10.0f} {s['p99']:10.0f} {s['max']:10.0f}")
    print()
    print(f"{'lock-step vs echo controller (2 processes)':45s} {'RTF':>10s} {'round trip us':>14s}")
    print(
        f"{'sim_bridge':45s} {result['lockstep_rtf']:10.2f} "
        f"{result['lockstep_round_trip_us']:14.0f}"
    )
    print(
        f"{'null bridge (same messages, no physics)':45s} {result['null_bridge_rtf']:10.2f} "
        f"{result['null_bridge_round_trip_us']:14.0f}"
    )
    print(f"\nupper bound from step + publish alone: RTF {result['rtf_bound_step_publish']:.2f}")
    print(f"load average before/after: {load_before} / {result['loadavg_after']}")
    (out_dir / "sim_bridge.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out_dir / 'sim_bridge.json'}")


if __name__ == "__main__":
    main()
