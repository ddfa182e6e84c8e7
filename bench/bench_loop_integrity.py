"""Loop integrity of the lock-step graph under load and stray traffic (issue 9).

A 20 s lock-step run of sim_bridge + torque_controller + the recorder (the scripted reach to
the wall and its 10 N press, :mod:`primitive_wbc.graph_runs`), in the default composed
layout with the loop also subscribed to ``/joint_commands`` (``--foreign-commands``: a peer's
commands reach the bridge), three times:

- ``quiet``: the machine as it is;
- ``loaded``: every CPU kept busy by other processes (a Python busy loop per CPU);
- ``stray``: a peer on the graph's domain publishing 1000 valid-looking ``/joint_commands``
  at 500 Hz (all joints by name, finite efforts; stamped zero or with its wall clock).

Per condition, from the bag alone (:mod:`primitive_wbc.loop_check`, the ``mcap`` reader):
``max_delay_steps`` (steps between the state a torque was computed from and the step it
was applied in; goal 0), ``ignored_commands`` (the bridge's count: commands that stepped
nothing), ``qp_fallbacks`` (the controller's diagnostics; goal 0), ``rtf`` (sim time over
the wall time of the run) and ``same_as_quiet`` (the ``/robot_state`` series bit-identical
to the quiet run's, stamp by stamp).

Then the README's touch request, with and without a duration (``duration: 0`` = the
primitive's mean), each sent after 30 s seated, on the whole graph (primitive_server
included, as the demo runs it): fallbacks and the demo's force figures.

Writes ``results/bench/loop_integrity.json``. Run:
``.venv/bin/python bench/bench_loop_integrity.py [--sim 20] [--skip-touch]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from primitive_wbc.graph_runs import (  # noqa: E402
    busy_load,
    reach_trajectory,
    run_scripted,
    scripted_graph,
    stray_publisher,
)
from primitive_wbc.loop_check import check_bag, compare_states, state_series  # noqa: E402
from primitive_wbc.report import last_diagnostics  # noqa: E402

CONDITIONS = ("quiet", "loaded", "stray")


def run_condition(name: str, sim_s: float, work: Path, trajectory) -> tuple[dict, dict]:
    # the composed loop (the default) listening on /joint_commands as well, so that the
    # stray peer's commands reach the bridge and must be counted and ignored
    graph = scripted_graph(
        work / "bags", name, log_dir=work / f"logs_{name}", foreign_commands=True
    )
    stray = []
    with graph:
        if name == "loaded":
            with busy_load():
                wall = run_scripted(graph, sim_s, trajectory)
        elif name == "stray":
            wall = run_scripted(
                graph, sim_s, trajectory, on_release=lambda: stray.append(stray_publisher(graph))
            )
        else:
            wall = run_scripted(graph, sim_s, trajectory)
        for p in stray:
            p.wait(timeout=60)
    report = check_bag(graph.bag_path)
    diag = last_diagnostics(graph.bag_path)
    row = {
        "max_delay_steps": report.max_delay_steps,
        "delay_histogram": report.delay_histogram,
        "loop_check_ok": report.ok,
        "steps": report.steps,
        "missing_steps": report.missing_steps,
        "torque_mismatches": report.torque_mismatches,
        "unmatched_stamps": report.unmatched_stamps,
        "bridge_disagrees": report.bridge_disagrees,
        "ignored_commands": report.ignored_commands,
        "rejected_commands": report.rejected_commands,
        "commands_not_applied": report.commands_not_applied,
        "qp_fallbacks": int(diag.fallbacks) if diag is not None else None,
        "controller_delay_steps_max": int(diag.command_delay_steps_max) if diag else None,
        "rtf": sim_s / wall,
    }
    if stray:
        row["stray_exit_code"] = stray[0].returncode
    return row, state_series(graph.bag_path)


def touch_after_seated(duration_s: float, seated_s: float, work: Path) -> dict:
    from primitive_wbc import demo, report

    low = {t.name: t for t in demo.wall_targets()}["low"]
    run = demo.run_touch(
        low,
        "consistent",
        work / "bags",
        work / "logs_touch",
        settle_s=seated_s,
        duration_s=duration_s,
        timeout=600.0,
    )
    trace = report.read_run(run["bag"])
    stats = report.contact_statistics(
        trace.t, trace.force_wall, 10.0, report.ContactWindow(), trace.hand_wall, trace.wall_share
    )
    diag = last_diagnostics(Path(run["bag"]))
    loop = check_bag(run["bag"])
    return {
        "duration_s": duration_s,
        "sent_after_s": seated_s,
        "qp_fallbacks": int(diag.fallbacks),
        "reanchors": int(diag.reanchors),
        "max_delay_steps": loop.max_delay_steps,
        "force_mean_error_pct": stats["force_mean_error_pct"],
        "force_std_pct": stats["force_std_pct"],
        "first_contact_peak_ratio": stats["first_contact_peak_ratio"],
        "approach_speed_mps": stats["approach_speed_mps"],
        "pre_touch_max_force_n": stats["pre_touch_max_force_n"],
        "contact": stats["contact"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sim", type=float, default=20.0, help="s of sim time per condition")
    ap.add_argument("--seated", type=float, default=30.0, help="s seated before the touch")
    ap.add_argument(
        "--skip-touch", action="store_true", help="only the three conditions (updates the JSON)"
    )
    ap.add_argument(
        "--touch-only", action="store_true", help="only the README touches (updates the JSON)"
    )
    ns = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_loop_"))
    doc: dict = {"sim_s": ns.sim, "conditions": {}, "readme_touch": {}}
    try:
        out = ROOT / "results" / "bench" / "loop_integrity.json"
        if (ns.touch_only or ns.skip_touch) and out.exists():  # keep the part not re-run
            doc[("conditions", "readme_touch")[ns.skip_touch]] = json.loads(out.read_text())[
                ("conditions", "readme_touch")[ns.skip_touch]
            ]
        trajectory = reach_trajectory()
        series = {}
        for name in () if ns.touch_only else CONDITIONS:
            print(f"== {name}: {ns.sim:g} s of sim time", flush=True)
            row, series[name] = run_condition(name, ns.sim, work, trajectory)
            doc["conditions"][name] = row
        for name in () if ns.touch_only else CONDITIONS:
            same = compare_states(series["quiet"], series[name])
            doc["conditions"][name]["same_as_quiet"] = same["identical"]
            doc["conditions"][name]["states_compared"] = same["states_compared"]
            doc["conditions"][name]["max_abs_diff_vs_quiet"] = same["max_abs_diff"]
        if not ns.skip_touch:
            for duration in (3.0, 0.0):
                print(f"== README touch, duration {duration:g} s, after {ns.seated:g} s seated")
                try:
                    row = touch_after_seated(duration, ns.seated, work)
                except RuntimeError as e:  # a run that did not execute is a result too
                    row = {"duration_s": duration, "sent_after_s": ns.seated, "error": str(e)}
                doc["readme_touch"][f"duration_{duration:g}"] = row
    finally:
        shutil.rmtree(work, ignore_errors=True)

    print()
    print(f"{'condition':<10} {'max delay':>9} {'ignored':>8} {'fallbacks':>9} {'rtf':>6} same")
    for name, r in doc["conditions"].items():
        print(
            f"{name:<10} {r['max_delay_steps']:>9} {r['ignored_commands']:>8} "
            f"{r['qp_fallbacks']:>9} {r['rtf']:>6.2f} {r['same_as_quiet']}"
        )
    for name, r in doc["readme_touch"].items():
        if "error" in r:
            print(f"README touch {name}: FAILED ({r['error']})")
            continue
        print(
            f"README touch {name}: fallbacks {r['qp_fallbacks']}, delay max "
            f"{r['max_delay_steps']}, force error {r['force_mean_error_pct']:.3f} %, "
            f"σ {r['force_std_pct']:.3f} %, peak {r['first_contact_peak_ratio']:.2f}x"
        )
    out = ROOT / "results" / "bench" / "loop_integrity.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
