"""The paper's wall-contact experiment in closed loop (sim core + controller core, no ROS).

Per mode (consistent, paper, pd): the seated G1 holds its posture for ``--hold`` s (largest
joint error over the whole run, and the support loads: measured and the QP's), then in a
second run reaches the wall (:func:`wbc_controller_pkg.scenarios.wall_reach`) and presses it
with the desired 10 N; with the torso 3 kg heavier in the simulation only (the controller's
model unchanged) the wall run is repeated. Force statistics along the wall normal from 1 s
after the first contact to the end (see :mod:`wbc_controller_pkg.scenarios`).

Writes results/wall_contact.json. Usage: ``python bench/bench_wall_contact.py [--hold 10]``
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from wbc_controller_pkg.scenarios import run_posture_hold, run_wall_contact  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "results" / "wall_contact.json"
MODES = ("consistent", "paper", "pd")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--hold", type=float, default=10.0, help="posture-hold run, s of sim time")
    ap.add_argument("--duration", type=float, default=7.5, help="wall run, s of sim time")
    args = ap.parse_args()
    results: dict = {"desired_normal_force_N": 10.0, "unit": "N", "posture_hold": {}}
    for mode in MODES:
        results[mode] = run_wall_contact(mode, duration=args.duration).summary()
        results["posture_hold"][mode] = run_posture_hold(mode, duration=args.hold).summary()
        m3 = run_wall_contact(mode, duration=args.duration, extra_torso_mass=3.0).summary()
        results[f"{mode}_mismatch_3kg"] = m3
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2, default=float))
    head = (
        f"{'run':<26} {'contact s':>9} {'mean N':>8} {'err %':>8} {'std %':>8} {'peak x':>7} "
        f"{'tang N':>7} {'dtau Nm':>8} {'fb':>4}"
    )
    print(head)
    for key in [k for m in MODES for k in (m, f"{m}_mismatch_3kg")]:
        r = results[key]
        print(
            f"{key:<26} {r['contact_time_s']:9.3f} {r['force_mean_N']:8.3f} "
            f"{r['force_mean_error_pct']:8.3f} {r['force_std_pct']:8.3f} "
            f"{r['first_contact_peak_ratio']:7.2f} {r['tangential_mean_N']:7.3f} "
            f"{r['torque_step_max_Nm']:8.3f} {r['fallbacks']:4d}"
        )
    print(f"\nposture hold, {args.hold:.0f} s (loads: mean of the second half, N; QP's in ())")
    short = {"ankle_roll": "foot", "hip_yaw": "thigh", "pelvis_contour": "pelvis"}
    print(
        f"{'mode':<12} {'joint err max rad':>17} {'base drift mm':>13} {'tilt rad':>9} "
        f"{'fb':>4}  loads"
    )
    for mode in MODES:
        h = results["posture_hold"][mode]
        qp = h["support_fz_qp_mean_N"] or {}
        loads = []
        for link, f in h["support_fz_mean_N"].items():
            name = link.replace("_link", "").replace("left_", "L ").replace("right_", "R ")
            for k, v in short.items():
                name = name.replace(k, v)
            loads.append(f"{name} {f:.0f}" + (f" ({qp[link]:.0f})" if link in qp else ""))
        print(
            f"{mode:<12} {h['max_joint_error_rad']:17.4f} {1e3 * h['base_drift_m']:13.2f} "
            f"{h['base_tilt_rad']:9.4f} {h['fallbacks']:4d}  {', '.join(loads)}"
        )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
