"""Retargeting real mocap onto G1: residual keypoint error per clip, and IK cost.

For every DeepMimic clip (whole-body mode) and every reach bout of the default touch and
left-reach primitives (seated mode), at 100 frames/s: frames, mean / max residual keypoint
error (m), and the retargeting time per frame. The cost is also given as a ratio to a
baseline measured in the same run (one Pinocchio ``computeJointJacobians`` +
``updateFramePlacements`` of G1: a Gauss-Newton step needs one of those plus 15 frame
Jacobians and a small solve), because the machine's timing is noisy.
It also times building all default demonstrations from scratch (mocap loading,
segmentation, IK) and learning the default library from them.

Writes ``results/bench/retarget.json``.
Run: ``.venv/bin/python bench/bench_retarget.py``.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import pinocchio as pin  # noqa: E402

from motion_primitive_pkg import demonstrations, library, mocap  # noqa: E402
from motion_primitive_pkg.retarget import Retargeter  # noqa: E402

FPS = demonstrations.FPS


def baseline_us(rt: Retargeter, n: int = 2000, repeats: int = 5) -> float:
    """Median over ``repeats`` (after a warm-up) of one Jacobians + placements call, us."""
    q = rt.q_seated.copy()
    times = []
    for r in range(repeats + 1):
        t0 = time.perf_counter()
        for _ in range(n):
            pin.computeJointJacobians(rt.model, rt.data, q)
            pin.updateFramePlacements(rt.model, rt.data)
        if r > 0:
            times.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(times)


def main() -> None:
    rt = Retargeter()
    base = baseline_us(rt)
    rows = []
    for clip in mocap.DEEPMIMIC_CLIPS:
        motion = mocap.load_deepmimic(clip, fps=FPS)
        t0 = time.perf_counter()
        res = rt.whole_body(motion)
        dt = time.perf_counter() - t0
        rows.append(("whole_body", clip, res, dt))
    if mocap.holosoma_available():
        for side in ("right", "left"):
            bouts = demonstrations.reach_bouts(side)
            aligns = rt.reach_alignments(bouts, side)
            for b, a in zip(bouts, aligns, strict=True):
                t0 = time.perf_counter()
                res = rt.seated_reach(b, a, side)
                rows.append((f"seated_{side}", b.name, res, time.perf_counter() - t0))
    print(f"{'mode':<14} {'clip':<36} {'frames':>6} {'mean mm':>8} {'max mm':>8} {'ms/frame':>9}")
    out_rows = []
    for mode, name, res, dt in rows:
        s = res.residual_summary()
        n = len(res.q)
        print(
            f"{mode:<14} {name:<36} {n:>6} {1e3 * s['mean_m']:>8.1f} {1e3 * s['max_m']:>8.1f} "
            f"{1e3 * dt / n:>9.3f}"
        )
        out_rows.append(
            {"mode": mode, "clip": name, "frames": n, **s, "ms_per_frame": 1e3 * dt / n}
        )
    frames = sum(r["frames"] for r in out_rows)
    total = sum(dt for *_, dt in rows)
    per_frame_us = total / frames * 1e6
    print(
        f"\nIK: {frames} frames in {total:.2f} s = {per_frame_us:.0f} us/frame "
        f"({rt.iterations} Gauss-Newton steps) = {per_frame_us / base:.1f} x the baseline "
        f"({base:.1f} us: computeJointJacobians + updateFramePlacements)"
    )
    # Everything from scratch in a fresh cache: demonstrations + default library.
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["PRIMITIVE_WBC_CACHE"] = tmp
        t0 = time.perf_counter()
        sets = {
            n: demonstrations.demonstration_set(n) for n in demonstrations.available_primitives()
        }
        demo_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        lib = library.build_default_library()
        learn_s = time.perf_counter() - t0
        path = library.save_library(lib, Path(tmp) / "lib.npz")
        t0 = time.perf_counter()
        library.load_library(path)
        load_ms = (time.perf_counter() - t0) * 1e3
    print(
        f"default demonstrations from scratch: {demo_s:.2f} s "
        f"({', '.join(f'{k}: {len(v.trajectories)}' for k, v in sets.items())}); "
        f"learning the library: {learn_s:.2f} s; loading it: {load_ms:.1f} ms"
    )
    for k, v in sets.items():
        dropped = v.meta.get("dropped_lap_collision", [])
        if dropped:
            print(f"  {k}: dropped {len(dropped)} bouts through the lap: {', '.join(dropped)}")
    result = {
        "baseline_us": base,
        "ik_us_per_frame": per_frame_us,
        "ik_ratio_to_baseline": per_frame_us / base,
        "frames": frames,
        "demonstrations_build_s": demo_s,
        "library_learn_s": learn_s,
        "library_load_ms": load_ms,
        "n_demonstrations": {k: len(v.trajectories) for k, v in sets.items()},
        "dropped_lap_collision": {
            k: v.meta.get("dropped_lap_collision", []) for k, v in sets.items()
        },
        "clips": out_rows,
    }
    out = ROOT / "results" / "bench" / "retarget.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
