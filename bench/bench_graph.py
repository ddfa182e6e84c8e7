"""Real-time factor of the whole graph at 1 kHz in lock-step, and the controller's tick p99.

Brings the graph up with :class:`primitive_wbc.bringup.Graph` (recorder, sim_bridge,
primitive_server, torque_controller as separate processes; lock-step: each command advances
the world by 1 ms) and, once every node is ready, watches it for ``WINDOW`` s of wall time:

- ``rtf`` = sim time advanced / wall time, from the ``header.stamp`` of the controller's
  diagnostics (a low-rate topic, so watching costs the graph nothing) — goal >= 1.0;
- ``tick_us_p99``: the controller's own per-tick p99 (``tick_us_p99`` of its diagnostics,
  the median over the window's reports; and the max);
- ``cpu_us_per_step``: per node, the CPU time (user + system, from ``/proc/<pid>/stat``) it
  spent in the window divided by the 1 ms steps simulated: where the 2 cores go, and a
  figure that holds when other load shares the machine (the RTF does not).

The same is measured without the recorder (``rtf_no_recorder``: the ratio is the recorder's
cost on these 2 shared cores) and with the recorder but without the bring-up's CPU placement
(``rtf_unpinned``, see :mod:`primitive_wbc.bringup`), in the same run. Writes
``results/bench/graph.json`` (and the nodes' logs to ``results/bench/graph_logs/``).

Until ``torque_controller`` exists, ``--controller echo`` runs the sim bridge's echo PD
controller in its place (no diagnostics: RTF from ``/clock``, no tick numbers).

Run: ``.venv/bin/python bench/bench_graph.py [--window 20] [--controller echo]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
LOGS = ROOT / "results" / "bench" / "graph_logs"  # the nodes' logs of the last run

from bench.bench_recorder import cpu_seconds  # noqa: E402
from primitive_wbc import topics  # noqa: E402
from primitive_wbc.bringup import Graph, NodeSpec, default_specs  # noqa: E402
from primitive_wbc.recording import read_summary  # noqa: E402
from primitive_wbc.ros_env import use_isolated_ros_env  # noqa: E402


def watch(graph: Graph, window: float, use_clock: bool) -> dict:
    """Sim time vs wall time (and controller diagnostics) for ``window`` s, in this process."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=graph.domain_id)
    node = rclpy.create_node("bench_graph_watch", context=ctx)
    samples: list[tuple[float, float]] = []  # (wall s, sim s)
    p99: list[float] = []
    medians: list[float] = []
    try:
        if use_clock:
            from rosgraph_msgs.msg import Clock

            def on_clock(msg: Clock) -> None:
                samples.append((time.perf_counter(), msg.clock.sec + 1e-9 * msg.clock.nanosec))

            node.create_subscription(Clock, topics.CLOCK, on_clock, 10)
        else:
            from primitive_wbc_interfaces.msg import ControllerDiagnostics

            def on_diag(msg: ControllerDiagnostics) -> None:
                stamp = msg.header.stamp
                samples.append((time.perf_counter(), stamp.sec + 1e-9 * stamp.nanosec))
                p99.append(msg.tick_us_p99)
                medians.append(msg.tick_us_median)

            node.create_subscription(
                ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS, on_diag, 10
            )
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        t_end = time.perf_counter() + window
        cpu0: dict[str, float] = {}
        while time.perf_counter() < t_end:
            executor.spin_once(timeout_sec=0.05)
            if samples and not cpu0:
                cpu0 = {p.spec.name: cpu_seconds(p.popen.pid) for p in graph.procs}
            graph.check_alive()
        cpu1 = {p.spec.name: cpu_seconds(p.popen.pid) for p in graph.procs}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if len(samples) < 2:
        raise RuntimeError(f"no progress seen in {window} s ({len(samples)} samples)")
    (w0, s0), (w1, s1) = samples[0], samples[-1]
    out = {"rtf": (s1 - s0) / (w1 - w0), "sim_s": s1 - s0, "wall_s": w1 - w0}
    steps = (s1 - s0) / 1e-3
    out["cpu_us_per_step"] = {n: 1e6 * (cpu1[n] - cpu0[n]) / steps for n in cpu0}
    if p99:
        out["tick_us_p99"] = statistics.median(p99)
        out["tick_us_p99_max"] = max(p99)
        out["tick_us_median"] = statistics.median(medians)
    return out


def run(
    controller: str,
    record: bool,
    window: float,
    tmp: Path,
    domain: int,
    skip: list[str],
    pin: bool = True,
) -> dict:
    specs = default_specs(tmp / "bags", f"graph_{int(record)}_{int(pin)}", record=record, pin=pin)
    specs = [s for s in specs if s.name not in skip]
    if controller == "echo":
        specs = [s for s in specs if s.name != "torque_controller"]
        specs.append(
            NodeSpec(
                "echo_controller",
                (sys.executable, "-m", "sim_bridge_pkg.echo_controller", "--count", "0"),
                publishers=(topics.JOINT_COMMAND,),
                recorded=(topics.JOINT_COMMAND,) if record else (),
            )
        )
    graph = Graph(
        specs=specs,
        bag_dir=tmp / "bags",
        bag_name=f"graph_{int(record)}_{int(pin)}",
        domain_id=domain,
        log_dir=LOGS / f"record_{int(record)}_pin_{int(pin)}",
        ready_timeout=120,
    )
    t0 = time.monotonic()
    with graph:
        up_s = time.monotonic() - t0
        time.sleep(2.0)  # let the start-up transient pass
        result = watch(graph, window, use_clock=controller == "echo")
    result["startup_s"] = up_s
    if record:
        summary = read_summary(graph.bag_path)
        result["bag_messages"] = summary.message_count
        result["bag_sim_s"] = summary.duration_ns * 1e-9
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--window", type=float, default=20.0, help="wall s to watch")
    parser.add_argument("--controller", choices=("torque_controller", "echo"), default=None)
    parser.add_argument("--skip", action="append", default=[], help="leave this node out")
    opts = parser.parse_args()
    use_isolated_ros_env()  # this process's DDS as the graph's (its domain is set per run)
    controller = opts.controller
    if controller is None:
        has_node = (ROOT / "wbc_controller_pkg" / "torque_controller_node.py").is_file()
        controller = "torque_controller" if has_node else "echo"
    with tempfile.TemporaryDirectory() as tmp:
        base = os.getpid() % 50 + 1
        with_rec = run(controller, True, opts.window, Path(tmp), base, opts.skip)
        without = run(controller, False, opts.window, Path(tmp), base + 50, opts.skip)
        unpinned = run(controller, True, opts.window, Path(tmp), base + 25, opts.skip, pin=False)
    doc = {
        "controller": controller,
        "skipped": opts.skip,
        "window_s": opts.window,
        "rtf": with_rec["rtf"],
        "tick_us_p99": with_rec.get("tick_us_p99"),
        "rtf_no_recorder": without["rtf"],
        "recorder_rtf_ratio": with_rec["rtf"] / without["rtf"],
        "rtf_unpinned": unpinned["rtf"],
        "with_recorder": with_rec,
        "without_recorder": without,
        "with_recorder_unpinned": unpinned,
    }
    print(f"whole graph in lock-step at 1 kHz, controller = {controller}, {opts.window:.0f} s")
    print(f"{'':>18} {'rtf':>6} {'tick p99 us':>12} {'start s':>8}")
    rows = (("with recorder", with_rec), ("without recorder", without), ("unpinned", unpinned))
    for label, r in rows:
        tick = r.get("tick_us_p99")
        tick_s = f"{tick:12.0f}" if tick is not None else f"{'-':>12}"
        print(f"{label:>18} {r['rtf']:6.2f} {tick_s} {r['startup_s']:8.1f}")
    print(f"recorder cost: rtf x {doc['recorder_rtf_ratio']:.2f}")
    print("CPU per 1 ms step, us (user + system):")
    for label, r in rows:
        per = "  ".join(f"{n} {us:.0f}" for n, us in r["cpu_us_per_step"].items())
        total = sum(r["cpu_us_per_step"].values())
        print(f"{label:>18}  {per}  | total {total:.0f}")
    out = ROOT / "results" / "bench" / "graph.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
