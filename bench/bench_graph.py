"""Real-time factor of the whole graph at 1 kHz in lock-step, composed and separate, against
the closed loop without ROS; the composed loop in real time.

Brings the graph up with :class:`primitive_wbc.bringup.Graph` (recorder, the lock-step pair,
primitive_server) in each layout of the pair: ``composed`` (sim_bridge and torque_controller
as two nodes of one process, the handoff a direct call: :mod:`primitive_wbc.composed`) and
``separate`` (each its own process, DDS messages), with and without the recorder; composed,
the recorder runs in the loop's process (the default: the loop's own topics written straight
into the bag, ``composed``) or as a process of its own (``composed_recorder_process``). Once
every node is ready it watches each for ``--window`` s of wall time:

- ``rtf`` = sim time advanced / wall time, from the ``header.stamp`` of the controller's
  diagnostics (a low-rate topic, so watching costs the graph nothing);
- ``tick_us_p99``: the controller's own per-tick p99 (``tick_us_p99`` of its diagnostics,
  the median over the window's reports; and the max);
- ``cpu_us_per_step``: per process, the CPU time (user + system, from ``/proc/<pid>/stat``)
  it spent in the window divided by the 1 ms steps simulated.

The baseline, ``in_process_rtf`` and its tick p99, is the same closed loop without ROS
(:func:`wbc_controller_pkg.scenarios.run_closed_loop`: PyBullet step + consistent tick, the
seated hold), run in the same run (the figures are compared as ratios). Goals: composed rtf
>= 0.9 x, separate rtf >= 0.6 x the in-process RTF, the composed tick p99 <= 1.2 x the
in-process one. The same code's speed differs from one process to the next on these
machines (the in-process loop: 780-1270 us per step in six fresh processes, machine shared
with other work; the composed loop's CPU per step on an idle one: 1060-1180 or 1450-1660
us), so ``--rounds`` (3) runs the in-process loop and each goal's layout (``composed``,
``composed_no_recorder``, ``separate``) in turn, and the medians are
compared; every round's RTF is in the JSON (``rtf_each_round``).

``realtime``: the composed graph with sim_bridge in ``step_mode: realtime`` for
``--realtime-s`` s (default 60): deadline misses and the command's age at the step, from the
loop's own per-step timing (:func:`realtime`).

Writes ``results/bench/graph.json`` (and the nodes' logs to ``results/bench/graph_logs/``).
``--controller echo`` runs the sim bridge's echo PD controller in place of torque_controller
(separate processes; no diagnostics: RTF from ``/clock``, no tick numbers).

Run: ``.venv/bin/python bench/bench_graph.py [--window 20] [--realtime-s 60]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
LOGS = ROOT / "results" / "bench" / "graph_logs"  # the nodes' logs of the last run

from bench.bench_recorder import cpu_seconds  # noqa: E402
from primitive_wbc import topics  # noqa: E402
from primitive_wbc.bringup import LOOP, Graph, NodeSpec, default_specs, with_params  # noqa: E402
from primitive_wbc.recording import read_summary  # noqa: E402
from primitive_wbc.ros_env import claim_domain, use_isolated_ros_env  # noqa: E402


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
    layout: str = "composed",
    recorder: str = "in_loop",
    tag: str = "",
) -> dict:
    name = f"graph_{layout}_{int(record)}_{int(pin)}_{recorder}{tag}"
    specs = default_specs(
        tmp / "bags", name, record=record, pin=pin, layout=layout, recorder=recorder
    )
    specs = [s for s in specs if s.name not in skip]
    if controller == "echo":
        specs = default_specs(tmp / "bags", name, record=record, pin=pin, layout="separate")
        specs = [s for s in specs if s.name not in skip and s.name != "torque_controller"]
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
        bag_name=name,
        domain_id=domain,
        log_dir=LOGS / name,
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


#: what precedes the in-process child's figures on its stdout
_CHILD_MARK = "\nin_process figures: "


def in_process(seconds: float) -> dict:
    """The closed loop without ROS (PyBullet step + the consistent tick, the seated hold the
    graph runs) in a fresh process of its own, like each graph's loop (one process's speed
    is one draw, see the module docstring), on the CPUs the bring-up gives the lock-step loop
    (``bringup._cpu_placement``): on a machine shared with other work, a loop held to one CPU
    gets less of it than one the scheduler may move (one such run: in-process RTF 2.0 with
    the scheduler free, in the bench's own process, against the composed loop's 0.6 on its
    CPU beside a test run). Its RTF and the controller's tick percentiles."""
    import subprocess

    from primitive_wbc.bringup import _cpu_placement

    loop_cpus, _ = _cpu_placement()
    out = subprocess.run(
        [sys.executable, __file__, "--in-process-child", str(seconds)],
        check=True,
        capture_output=True,
        text=True,
        preexec_fn=(lambda: os.sched_setaffinity(0, loop_cpus)) if loop_cpus else None,
    )
    # PyBullet's loader writes to stdout without a newline: the figures follow a marker
    return json.loads(out.stdout.rsplit(_CHILD_MARK, 1)[1])


def _in_process_child(seconds: float) -> dict:
    """:func:`in_process`'s run, in the child process."""
    import numpy as np

    from wbc_controller_pkg.config import load_controller_config
    from wbc_controller_pkg.controller import WholeBodyController
    from wbc_controller_pkg.scenarios import make_world, run_closed_loop

    world = make_world()
    try:
        world.reset()
        log = run_closed_loop(WholeBodyController(load_controller_config()), world, seconds)
    finally:
        world.close()
    from wbc_controller_pkg.controller import TIMING_WINDOW

    tick = log.tick_us[len(log.tick_us) // 10 :]  # the start-up transient left out
    # like for like with the graph's figure (the median over its diagnostics of the
    # controller's p99 over its last TIMING_WINDOW ticks): the same windowed p99, median
    windows = [
        float(np.percentile(tick[k : k + TIMING_WINDOW], 99))
        for k in range(0, len(tick) - TIMING_WINDOW + 1, TIMING_WINDOW)
    ]
    return {
        "rtf": seconds / log.wall_s,
        "sim_s": seconds,
        "wall_s": log.wall_s,
        "tick_us_median": float(np.median(tick)),
        "tick_us_p99_all": float(np.percentile(tick, 99)),
        "tick_us_p99": float(np.median(windows)) if windows else float(np.percentile(tick, 99)),
    }


def realtime(seconds: float, tmp: Path, domain: int) -> dict:
    """The composed graph (recorder, loop, server) with sim_bridge in ``step_mode: realtime``
    for ``seconds`` s of wall time; from the loop's per-step timing (``--timing``):

    - ``deadline_miss_pct``: steps whose command (the answer to the state the step before
      produced) was ready after the step's scheduled start (its 1 ms deadline);
    - ``command_age_us``: the command's age at the step that applies it, from the publication
      of the state it answers to the start of that step (nominally 1 ms minus the step's own
      physics and publication);
    - ``start_late_us``: how late each step started against its schedule;
    - ``answer_us``: from a state's publication to its command (the controller's step).
    """
    import numpy as np

    timing = tmp / "realtime_timing.npz"
    specs = default_specs(tmp / "bags", "realtime")
    specs = with_params(specs, "sim_bridge", step_mode="realtime")
    specs = [
        replace(s, command=(s.command[0], "--timing", str(timing), *s.command[1:]))
        if s.name == LOOP
        else s
        for s in specs
    ]
    graph = Graph(
        specs=specs,
        bag_dir=tmp / "bags",
        bag_name="realtime",
        domain_id=domain,
        log_dir=LOGS / "realtime",
        ready_timeout=120,
    )
    with graph:
        time.sleep(seconds)
        graph.check_alive()
    t = np.load(timing)["times"]
    scheduled, stepped, published, answered = t.T
    if len(t) < 100:
        raise RuntimeError(f"realtime: {len(t)} steps recorded")
    due = scheduled[1:]  # the command answering state k is due when step k + 1 is
    late = answered[:-1] > due
    age = 1e6 * (stepped[1:] - published[:-1])
    start_late = 1e6 * (stepped - scheduled)
    answer = 1e6 * (answered - published)

    def pct(x):
        return {
            "median": float(np.median(x)),
            "p99": float(np.percentile(x, 99)),
            "max": float(np.max(x)),
        }

    return {
        "seconds": seconds,
        "steps": len(t),
        "rtf": (len(t) - 1) * 1e-3 / (stepped[-1] - stepped[0]),
        "deadline_miss_pct": 100.0 * float(np.mean(late)),
        "deadline_misses": int(np.sum(late)),
        "command_age_us_p99": float(np.percentile(age, 99)),
        "command_age_us": pct(age),
        "start_late_us": pct(start_late),
        "answer_us": pct(answer),
    }


#: the layouts whose figures the goals use, run once per round
ROUND_LAYOUTS = {
    "composed": dict(record=True, layout="composed"),
    "composed_no_recorder": dict(record=False, layout="composed"),
    "separate": dict(record=True, layout="separate"),
}


def _median_run(results: list[dict]) -> dict:
    """The run of median RTF among ``results`` (its figures kept together), with the
    median tick p99 over all of them."""
    ranked = sorted(results, key=lambda r: r["rtf"])
    out = dict(ranked[len(ranked) // 2])
    ticks = [r["tick_us_p99"] for r in results if r.get("tick_us_p99") is not None]
    if ticks:
        out["tick_us_p99"] = statistics.median(ticks)
    out["rtf_each"] = [r["rtf"] for r in results]
    return out


def _goal(value: float, goal: float) -> str:
    return "met" if value >= goal else "MISSED"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--window", type=float, default=20.0, help="wall s to watch each graph")
    parser.add_argument(
        "--realtime-s", type=float, default=60.0, help="wall s of the real-time run (0: none)"
    )
    parser.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="runs of the in-process loop and of each goal's "
        "layout (composed, composed_no_recorder, separate); the medians are compared",
    )
    parser.add_argument("--controller", choices=("torque_controller", "echo"), default=None)
    parser.add_argument("--skip", action="append", default=[], help="leave this node out")
    parser.add_argument("--in-process-child", type=float, default=None, help=argparse.SUPPRESS)
    opts = parser.parse_args()
    if opts.in_process_child is not None:  # in_process()'s child: one JSON line
        print(_CHILD_MARK + json.dumps(_in_process_child(opts.in_process_child)), flush=True)
        return
    use_isolated_ros_env()  # this process's DDS as the graph's (its domain is set per run)
    controller = opts.controller
    if controller is None:
        has_node = (ROOT / "wbc_controller_pkg" / "torque_controller_node.py").is_file()
        controller = "torque_controller" if has_node else "echo"
    runs: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)

        def graph(label, **kw):  # each graph on a domain of its own, held by this process
            runs[label] = run(
                controller, window=opts.window, tmp=tmp, domain=claim_domain(), skip=opts.skip, **kw
            )

        # the goals' figures, round by round: the in-process loop, then each layout, so
        # that a drift of the machine's speed (or one process's slow draw, see the module
        # docstring) weighs on each alike; the medians over the rounds are compared
        in_procs: list[dict] = []
        rounds: dict[str, list[dict]] = {k: [] for k in ROUND_LAYOUTS}
        for k in range(opts.rounds):
            in_procs.append(in_process(opts.window / 2))
            for label, kw in ROUND_LAYOUTS.items():
                graph(label, tag=f"_round{k}", **kw)
                rounds[label].append(runs[label])
        graph("composed_recorder_process", record=True, layout="composed", recorder="process")
        graph("separate_no_recorder", record=False, layout="separate")
        in_procs.append(in_process(opts.window / 2))
        rt = realtime(opts.realtime_s, tmp, claim_domain()) if opts.realtime_s > 0 else None
    for label, results in rounds.items():
        runs[label] = _median_run(results)
    # the in-process baseline: the median over the rounds (and one run after them)
    in_rtf = statistics.median(r["rtf"] for r in in_procs)
    in_p99 = statistics.median(r["tick_us_p99"] for r in in_procs)
    in_proc, in_proc_2 = in_procs[0], in_procs[-1]
    comp, sep = runs["composed"], runs["separate"]
    doc = {
        "controller": controller,
        "skipped": opts.skip,
        "window_s": opts.window,
        "in_process_rtf": in_rtf,
        "in_process": {
            "first": in_proc,
            "last": in_proc_2,
            "tick_us_p99": in_p99,
            "rtf_each": [r["rtf"] for r in in_procs],
        },
        "rounds": opts.rounds,
        "rtf_each_round": {k: [r["rtf"] for r in v] for k, v in rounds.items()},
        "composed": {
            "rtf": comp["rtf"],
            "rtf_no_recorder": runs["composed_no_recorder"]["rtf"],
            "tick_us_p99": comp.get("tick_us_p99"),
            "tick_us_median": comp.get("tick_us_median"),
            "rtf_recorder_process": runs["composed_recorder_process"]["rtf"],
            "with_recorder": comp,
            "with_recorder_process": runs["composed_recorder_process"],
            "without_recorder": runs["composed_no_recorder"],
        },
        "separate": {
            "rtf": sep["rtf"],
            "rtf_no_recorder": runs["separate_no_recorder"]["rtf"],
            "tick_us_p99": sep.get("tick_us_p99"),
            "with_recorder": sep,
            "without_recorder": runs["separate_no_recorder"],
        },
        "ratios": {
            "composed_rtf_vs_in_process": comp["rtf"] / in_rtf,
            "separate_rtf_vs_in_process": sep["rtf"] / in_rtf,
        },
        "goals": {"composed_rtf": 0.9, "separate_rtf": 0.6, "composed_tick_p99": 1.2},
        # the earlier keys (the default layout's figures)
        "rtf": comp["rtf"],
        "rtf_no_recorder": runs["composed_no_recorder"]["rtf"],
        "tick_us_p99": comp.get("tick_us_p99"),
    }
    if comp.get("tick_us_p99") is not None:
        doc["ratios"]["composed_tick_p99_vs_in_process"] = comp["tick_us_p99"] / in_p99
    if rt is not None:
        doc["realtime"] = rt
    print(
        f"graph in lock-step at 1 kHz, controller = {controller}, {opts.window:.0f} s each; "
        f"medians over {opts.rounds} rounds of the in-process loop and the goals' layouts"
    )
    print(f"{'':>22} {'rtf':>6} {'x in-proc':>10} {'tick p99 us':>12} {'start s':>8}")
    print(f"{'in process (no ROS)':>22} {in_rtf:6.2f} {1.0:10.2f} {in_p99:12.0f} {'-':>8}")
    for label, r in runs.items():
        tick = r.get("tick_us_p99")
        tick_s = f"{tick:12.0f}" if tick is not None else f"{'-':>12}"
        print(
            f"{label:>22} {r['rtf']:6.2f} {r['rtf'] / in_rtf:10.2f} {tick_s} {r['startup_s']:8.1f}"
        )
    r = doc["ratios"]
    print("goals:")
    c = r["composed_rtf_vs_in_process"]
    print(f"  composed.rtf >= 0.9 x in_process_rtf: {c:.2f} x, {_goal(c, 0.9)}")
    c = r["separate_rtf_vs_in_process"]
    print(f"  separate.rtf >= 0.6 x in_process_rtf: {c:.2f} x, {_goal(c, 0.6)}")
    if "composed_tick_p99_vs_in_process" in r:
        c = r["composed_tick_p99_vs_in_process"]
        print(f"  composed tick p99 <= 1.2 x in-process: {c:.2f} x, {_goal(1.2, c)}")
    if rt is not None:
        print(
            f"real time, composed, {rt['seconds']:.0f} s ({rt['steps']} steps, rtf "
            f"{rt['rtf']:.3f}): deadline missed {rt['deadline_miss_pct']:.2f} % "
            f"({rt['deadline_misses']}), command age at the step p99 "
            f"{rt['command_age_us_p99']:.0f} us (median {rt['command_age_us']['median']:.0f}), "
            f"answer p99 {rt['answer_us']['p99']:.0f} us, step start late p99 "
            f"{rt['start_late_us']['p99']:.0f} us"
        )
    print("CPU per 1 ms step, us (user + system):")
    for label, r in runs.items():
        per = "  ".join(f"{n} {us:.0f}" for n, us in r["cpu_us_per_step"].items())
        total = sum(r["cpu_us_per_step"].values())
        print(f"{label:>22}  {per}  | total {total:.0f}")
    out = ROOT / "results" / "bench" / "graph.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
