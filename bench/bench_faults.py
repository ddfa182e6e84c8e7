"""The fault suite of issue 10 on the real graph (:mod:`primitive_wbc.faults`).

Runs every case: the session (bad trajectories, /robot_state garbage, a stray peer, bad
run-time parameters, absurd requests, kill -9 and restart of primitive_server, torque_controller
and sim_bridge during the run, Ctrl-C of every node at the end), the start-up cases (bad
parameters, damaged library and bag files, each node or CLI alone) and the recorder's SIGINT,
SIGTERM and kill -9 (what the bag lacks then, read back with the mcap reader), and the seated
robot on sim_bridge's safe torque alone (real time, no commands).

Prints a table, writes ``results/faults.md`` and ``results/bench/faults.json`` (``cases``,
``node_deaths``, ``unsafe``, ``max_recovery_ms_sim``, ``messages_lost_before_stop``,
``tracebacks``; goals 0, 0, <= 100, 0, 0; ``per_case``). Run:
``.venv/bin/python bench/bench_faults.py [--quick]`` (``--quick``: the cases of
``test/test_faults.py`` only). Takes ~10 minutes on 2 shared cores.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from primitive_wbc import faults  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="only the quick cases")
    ap.add_argument("--keep", action="store_true", help="keep the bags and logs (printed)")
    ns = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_faults_"))
    t0 = time.monotonic()
    try:
        cases = [c for c in faults.session_cases() if c.quick or not ns.quick]
        print(f"== session: {len(cases)} cases on one graph", flush=True)
        results = faults.run_session(cases, work)
        bag = work / "bags" / "faults_session"
        for case in faults.process_cases(bag):
            if case.quick or not ns.quick:
                print(f"== {case.name}", flush=True)
                results.append(faults.run_process_case(case, work))
        print(f"== {faults.NO_CONTROLLER.name}", flush=True)
        results.append(faults.run_without_controller(work))
        for case in faults.recorder_cases():
            if case.quick or not ns.quick:
                print(f"== {case.name}", flush=True)
                results.append(faults.run_recorder_case(case, work))
    finally:
        if ns.keep:
            print(f"bags and logs kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    doc = faults.summary(results)
    doc["wall_s"] = time.monotonic() - t0
    doc["quick_only"] = ns.quick
    doc["limits"] = {
        "tilt_deg": faults.TILT_LIMIT_DEG,
        "joint_rate_rad_s": faults.JOINT_RATE_LIMIT,
        "tracking_bound_rad": faults.TRACKING_BOUND_RAD,
        "recovery_goal_ms": faults.RECOVERY_GOAL_MS,
        "case_window_s": faults.CASE_WINDOW_S,
    }
    doc["per_case"] = [asdict(r) | {"ok": r.ok} for r in results]

    print()
    print(
        f"{'case':<26} {'refused':>7} {'unsafe':>6} {'tilt':>6} {'rate':>6} {'recov':>6} "
        f"{'lost':>5} {'ok':>3}"
    )
    for r in results:
        rec = "-" if r.recovery_ms_sim is None else f"{r.recovery_ms_sim:.0f}"
        print(
            f"{r.name:<26} {str(r.refused):>7} {str(r.unsafe):>6} {r.max_tilt_deg:>6.2f} "
            f"{r.max_joint_rate:>6.2f} {rec:>6} {r.messages_lost:>5} {'yes' if r.ok else 'NO':>3}"
        )
    keys = ("cases", "node_deaths", "unsafe", "max_recovery_ms_sim", "messages_lost_before_stop")
    print(", ".join(f"{k} {doc[k]}" for k in (*keys, "tracebacks")))
    print(f"failed: {doc['failed']}")
    out = ROOT / "results" / "bench" / "faults.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2, default=str))
    md = ROOT / "results" / "faults.md"
    md.write_text(faults.markdown(results, doc))
    print(f"wrote {out} and {md}")


if __name__ == "__main__":
    main()
