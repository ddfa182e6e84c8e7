"""The demo's touch in-process: primitive_server's plan tracked by a controller, no ROS.

Per target (low, high) and clearance term (off, on; ``clearance.enabled``), the seated G1
settles, the planner plans the touch from the measured posture and the controller (default
``consistent``) tracks it and holds the contact
(:func:`primitive_wbc.planned_touch.run_planned_touch`): QP fallbacks, the plan's transfer
speed and clearance, and the demo's contact statistics (``pre_touch_max_force_n``: the
largest hand force before the touch; goal <= 1 N), with every contact that is not a seated
support.

``--paper-conditions``: the demo's paper_conditions run instead (config/presets/
paper_conditions.yaml: mode paper, its press depth, hold and statistics window).

Writes results/bench/planned_touch.json. Usage:
``python bench/bench_planned_touch.py [--mode consistent] [--targets low high]
[--clearance on off] [--paper-conditions]``
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from primitive_wbc.planned_touch import default_planner, run_planned_touch  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "results" / "bench" / "planned_touch.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mode", default="consistent", choices=("consistent", "paper", "pd"))
    ap.add_argument("--targets", nargs="+", default=["low", "high"])
    ap.add_argument("--clearance", nargs="+", default=["off", "on"], choices=("off", "on"))
    ap.add_argument("--paper-conditions", action="store_true")
    args = ap.parse_args()
    kwargs = {}
    if args.paper_conditions:
        from primitive_wbc.contact_stats import ContactWindow
        from primitive_wbc.paper_conditions import load_paper_conditions

        preset = load_paper_conditions()
        args.mode = preset.overrides.get("torque_controller", {}).get("mode", args.mode)
        kwargs = {"press_depth": preset.press_depth, "window": ContactWindow(**preset.window)}
        if preset.hold_s is not None:
            kwargs["hold_s"] = preset.hold_s
    planner = default_planner()
    runs = {}
    for target in args.targets:
        for c in args.clearance:
            r = run_planned_touch(
                target, args.mode, clearance=(c == "on"), planner=planner, **kwargs
            )
            runs[f"{target}_clearance_{c}"] = {
                **r.summary(),
                "synthesis_iterations": r.trace["plan"].result.iterations,
            }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    doc = {"mode": args.mode, "paper_conditions": args.paper_conditions, "runs": runs}
    OUT.write_text(json.dumps(doc, indent=2, default=float))
    print(
        f"{'run':<22} {'plan s':>6} {'it':>3} {'transfer':>8} {'v_max':>6} {'clear cm':>8} "
        f"{'fb':>3} {'pre N':>6} {'peak x':>6} {'v_app':>6} {'hold s':>6} {'err %':>7} {'σ %':>7}"
    )
    for key, r in runs.items():
        print(
            f"{key:<22} {r['plan_cpu_s']:6.1f} {r['synthesis_iterations']:3d} "
            f"{r['frames']['transfer']:8d} "
            f"{r['transfer_peak_speed_rad_s']:6.2f} {100 * r['plan_clearance_m']:8.2f} "
            f"{r['fallbacks']:3d} {r['pre_touch_max_force_n']:6.2f} "
            f"{r['first_contact_peak_ratio']:6.3f} {r['approach_speed_mps']:6.3f} "
            f"{r['time_to_hold_s']:6.3f} {r['force_mean_error_pct']:7.4f} "
            f"{r['force_std_pct']:7.4f}"
        )
        others = {k: round(v, 1) for k, v in r["contacts_max_n"].items()}
        print(f"{'':<22} contacts besides the seated supports (max N): {others}")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
