"""The fault suite's ``recorder_sigint`` case (:func:`primitive_wbc.faults.run_recorder_case`,
the separate layout, an injector node in this process), repeated: where issue 10's one-off
freeze happened. All trials share this process's DDS domain, as the fault suite's cases do.

Per trial: ready or not, node deaths, the exit statuses of :meth:`Graph.stop`, wall time.
Prints a table and writes ``results/bench/recorder_sigint_loop.json``. Run:
``nice -n 5 .venv/bin/python bench/bench_recorder_sigint_loop.py --trials 10``
(``taskset -c 0`` in front: the whole run on CPU 0).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from primitive_wbc import faults  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=3)
    ns = ap.parse_args()
    case = next(c for c in faults.recorder_cases() if c.name == "recorder_sigint")
    rows = []
    for k in range(ns.trials):
        work = Path(tempfile.mkdtemp(prefix="rec_sigint_"))
        t0 = time.monotonic()
        try:
            res = faults.run_recorder_case(case, work)
            row = {
                "trial": k,
                "ok": True,
                "node_deaths": res.node_deaths,
                "messages_lost": res.messages_lost,
                "tracebacks": res.tracebacks,
                "exit_codes": res.extra.get("exit_codes"),
            }
        except Exception as err:  # noqa: BLE001 (a failed start is a result here)
            row = {"trial": k, "ok": False, "error": str(err)[:400]}
        row["wall_s"] = round(time.monotonic() - t0, 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
        shutil.rmtree(work, ignore_errors=True)
    failed = [r for r in rows if not r["ok"]]
    bad_exit = [r for r in rows if r["ok"] and any(v != 0 for v in r["exit_codes"].values())]
    print("| trials | failed | a non-zero exit | cpus |")
    print(f"| {len(rows)} | {len(failed)} | {len(bad_exit)} | {sorted(os.sched_getaffinity(0))} |")
    out = ROOT / "results" / "bench" / "recorder_sigint_loop.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    summary = {"trials": len(rows), "failed": len(failed), "bad_exit": len(bad_exit)}
    summary["cpus"] = sorted(os.sched_getaffinity(0))
    out.write_text(json.dumps({**summary, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
