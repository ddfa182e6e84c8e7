"""Which conditions make our ``paper`` mode differ from the paper's Table 1 (issue 11).

In-process (sim core + controller core, no ROS): the scripted reach of
:func:`wbc_controller_pkg.scenarios.run_wall_contact` in mode ``paper``, one condition
changed at a time from ours: the hand's weight in the QP (pinned to s F_d, our default, or
Eq. 29's w_F(d)), the fingertip's contact model (rubber, 2e4 N/m, or PyBullet's rigid
contact), where the reference ends relative to the wall, the Eq. 34 gains, the wall's
friction, the hand's switching (off hysteresis, force ramp). Per condition: the mean
normal-force error and sigma (% of the desired 10 N) over the demo's hold window (from 0.5 s
after the onset) and from the onset (the first contact included, as the paper's Table 1
appears to take them), the fraction of the time in contact after the reference stopped, the
largest hand force, and how far the pelvis moved.

The paper's force (QP) row: error 7 % (low) / 12 % (high), sigma 141 %.

On the whole graph (the demo's ``paper_conditions`` run, low target, ``--paper-conditions``
with one field of config/presets/paper_conditions.yaml changed; error / sigma in %, hold statistics
unless "onset"): reference 10 mm past the wall (ours) 125.9 / 2.5; 1 mm 9.6 / 3.6; 0 mm no
contact (the hand stops short); 1 mm rigid tip 16.5 / 3.7 (peak 1.28x); no guarded approach
(a plain final-frame goal) at 1, 5 and 10 mm, rubber or rigid: no contact (the hand stops
4 mm short); 1 mm, Eq. 29's w_F(d) on the hand, onset: no contact with the 0.1 s ramp, 80.9 /
17.2 with a 1 s ramp; 1 mm, onset: rubber 6.5 / 12.6, rigid with a 0.3 m/s approach 11.0 /
13.7 (peak 1.20x).

Writes results/bench/paper_conditions.json. Usage: ``python bench/bench_paper_conditions.py``
(about 10 s of wall time per condition on a quiet machine).
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from primitive_wbc.contact_stats import ContactWindow, contact_statistics, wall_frame  # noqa: E402
from sim_bridge_pkg.simulator import load_scene_config  # noqa: E402
from wbc_controller_pkg.config import load_controller_config  # noqa: E402
from wbc_controller_pkg.scenarios import run_wall_contact  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "results" / "bench" / "paper_conditions.json"
RIGID = {"contact_stiffness": 0.0, "contact_damping": 0.0}

#: name -> (controller overrides, fingertip overrides, wall friction, press depth m)
CONDITIONS = {
    "ours (pinned hand, rubber tip, 3 mm)": ({}, {}, None, 0.003),
    "paper weight w_F(d) on the hand": ({"hand_paper_pinned": False}, {}, None, 0.003),
    "paper weight, rigid tip": ({"hand_paper_pinned": False}, RIGID, None, 0.003),
    "paper weight, off after 1 tick": (
        {"hand_paper_pinned": False, "hand_off_ticks": 1},
        {},
        None,
        0.003,
    ),
    "paper weight, 1 s force ramp": (
        {"hand_paper_pinned": False, "hand_ramp_time": 1.0},
        {},
        None,
        0.003,
    ),
    "rigid tip": ({}, RIGID, None, 0.003),
    "reference ends on the wall (0 mm)": ({}, {}, None, 0.0),
    "reference ends 2 mm short": ({}, {}, None, -0.002),
    "rigid tip, 0 mm": ({}, RIGID, None, 0.0),
    "gains 100 / 20 (Kp 1/s^2, Kd 1/s)": ({"joint_kp": 100.0, "joint_kd": 20.0}, {}, None, 0.003),
    "wall friction 0.3": ({}, {}, 0.3, 0.003),
}


def run(ctrl: dict, tip: dict, wall_friction: float | None, depth: float) -> dict:
    scene = load_scene_config()
    if tip:
        scene = replace(scene, fingertip=replace(scene.fingertip, **tip))
    if wall_friction is not None:
        wall = scene.wall
        scene = replace(
            scene, wall=replace(wall, surface=replace(wall.surface, friction=wall_friction))
        )
    cfg = replace(load_controller_config(), mode="paper", **ctrl)
    r = run_wall_contact("paper", config=cfg, scene=scene, press_depth=depth)
    lg = r.log
    force_wall = lg.hand_force @ wall_frame(cfg.contact(cfg.hand).normal).T
    fn = force_wall[:, 0]
    onset = contact_statistics(lg.t, force_wall, r.desired_n, ContactWindow(settle_s=0.0))
    late = lg.t > 6.5  # the reference has stopped (reach from 0.5 s, 2 s + 4 s)
    return {
        "controller": ctrl,
        "fingertip": tip or "rubber (config/sim_bridge.yaml)",
        "wall_friction": wall_friction,
        "press_depth_m": depth,
        "contact": bool(np.isfinite(r.contact_time)),
        "force_mean_error_pct": r.force_mean_error_pct,
        "force_std_pct": r.force_std_pct,
        "from_onset": {
            "force_mean_error_pct": onset["force_mean_error_pct"],
            "force_std_pct": onset["force_std_pct"],
        },
        "contact_fraction_late": float(np.mean(fn[late] > 1.0)),
        "max_normal_force_n": float(fn.max()),
        "pelvis_moved_m": float(np.linalg.norm(lg.q[-1, :3] - lg.q[0, :3])),
        "fallbacks": r.fallbacks,
    }


def main() -> None:
    logging.disable(logging.WARNING)
    results = {
        "scenario": "run_wall_contact('paper'), scripted reach, 7.5 s",
        "paper_force_qp": {"force_mean_error_pct": [7.0, 12.0], "force_std_pct": 141.0},
        "conditions": {},
    }
    head = (
        f"{'condition':<38} {'err %':>7} {'σ %':>7} {'err0 %':>7} {'σ0 %':>7} "
        f"{'contact':>7} {'max N':>8} {'pelvis m':>8}"
    )
    print(head)
    for name, spec in CONDITIONS.items():
        r = run(*spec)
        results["conditions"][name] = r
        o = r["from_onset"]
        print(
            f"{name:<38} {r['force_mean_error_pct']:7.1f} {r['force_std_pct']:7.1f} "
            f"{o['force_mean_error_pct']:7.1f} {o['force_std_pct']:7.1f} "
            f"{r['contact_fraction_late']:7.2f} {r['max_normal_force_n']:8.1f} "
            f"{r['pelvis_moved_m']:8.3f}",
            flush=True,
        )
    print("err, σ: hold from 0.5 s after the onset; err0, σ0: from the onset; contact: time")
    print("fraction above 1 N after the reference stopped")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2, default=float))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
