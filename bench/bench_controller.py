"""Per-tick cost of the whole-body controller and the closed-loop real-time factor.

For each formulation (paper, consistent, pd) the seated G1 is held for ``--seconds`` of sim
time by the sim core plus the controller core in one process (no ROS); per tick it records
the controller's cost split into dynamics (Pinocchio), QP build (everything but dynamics and
solve: reference, Eq. 34, projection, QP data) and QP solve (the consistent QP's active-set
step, or ProxSuite update + solve), then the wall-clock real-time factor of the loop. The
bare physics step is timed in the same run as the baseline (the machine is shared and noisy:
compare ratios). ``consistent_wall`` is the consistent controller through the wall-contact
scenario (reach, touch, press 10 N; 7.5 s), its ticks taken while the hand is in contact.
``consistent_proxsuite`` is the consistent controller with ``qp.active_set_step`` off: every
tick solved by ProxSuite (the cost of the solver alone, for comparison). ``paper`` solves the
paper's QP in closed form (``qp.paper_closed_form``), ``paper_proxsuite`` by ProxSuite; the
goal is a paper tick no dearer than the consistent one in the same run. ``paper`` and
``consistent`` run as two halves each, in the order paper, consistent, consistent, paper,
their ticks pooled, so that a load drifting on the shared machine meets both alike.

Writes results/bench/controller.json. Usage: ``python bench/bench_controller.py [--seconds 3]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from wbc_controller_pkg.config import load_controller_config  # noqa: E402
from wbc_controller_pkg.controller import WholeBodyController  # noqa: E402
from wbc_controller_pkg.scenarios import make_world, wall_reach  # noqa: E402

OUT = Path(__file__).resolve().parent.parent / "results" / "bench" / "controller.json"
GOAL_MEDIAN_US, GOAL_P99_US = 120.0, 250.0


def stats(x: np.ndarray) -> dict[str, float]:
    return {
        "median": float(np.median(x)),
        "p99": float(np.percentile(x, 99)),
        "max": float(np.max(x)),
    }


def run(
    mode: str,
    seconds: float,
    wall_contact: bool = False,
    active_set: bool = True,
    closed_form: bool = True,
) -> dict:
    world = make_world()
    world.reset()
    cfg = replace(
        load_controller_config().with_mode(mode),
        qp_active_set_step=active_set,
        qp_paper_closed_form=closed_form,
    )
    ctrl = WholeBodyController(cfg)
    traj, reach_start = None, 0.5
    if wall_contact:
        seconds = 7.5
        traj = wall_reach(ctrl.dyn.model, world.state().q, world.config.wall.x)
    n = int(round(seconds / world.dt))
    q, v = np.zeros(world.nq), np.zeros(world.nv)
    tick, dyn, solve, build, step, iters = (np.zeros(n) for _ in range(6))
    touching = np.zeros(n, dtype=bool)
    t_wall = time.perf_counter()
    for k in range(n):
        world.read_state(q, v)
        if traj is not None and world.time >= reach_start - 1e-9:
            ctrl.set_trajectory(traj, world.time)
            traj = None
        wrenches = world.contact_wrenches()
        tau = ctrl.update(world.time, q, v, wrenches)
        t0 = time.perf_counter()
        world.step(tau)
        step[k] = (time.perf_counter() - t0) * 1e6
        st = ctrl.stats
        tick[k], dyn[k], solve[k], build[k] = st.tick_us, st.dynamics_us, st.solve_us, st.build_us
        iters[k], touching[k] = st.qp_iterations, st.hand_active
    wall = time.perf_counter() - t_wall
    world.close()
    skip = min(200, n // 5)  # the drop onto the seat and the first cold solve
    sl = np.zeros(n, dtype=bool)
    sl[skip:] = True
    if wall_contact:
        sl &= touching
    qp = ctrl._consistent if mode == "consistent" else None
    samples = {
        "tick": tick[sl],
        "dyn": dyn[sl],
        "build": build[sl],
        "solve": solve[sl],
        "step": step[sl],
        "iters": iters[sl],
    }
    solves = (
        (getattr(qp, "active_set_solves", 0), getattr(qp, "proxsuite_solves", 0))
        if qp is not None
        else (0, 0)
    )
    return summarize([(samples, solves, seconds, wall, int(ctrl.stats.fallbacks))])


def summarize(parts: list) -> dict:
    """The table row of one formulation from one run or several (their ticks pooled): each
    part is (samples, (active-set solves, ProxSuite solves), sim seconds, wall seconds,
    fallbacks)."""
    s = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
    n_step = sum(p[1][0] for p in parts)
    n_prox = sum(p[1][1] for p in parts)
    seconds = sum(p[2] for p in parts)
    return {
        "ticks": len(s["tick"]),
        "qp_iterations_mean": float(np.mean(s["iters"])),
        # share of the run's consistent solves the active-set step gave (the rest: ProxSuite)
        "active_set_share": n_step / max(n_step + n_prox, 1),
        "tick_us_median": float(np.median(s["tick"])),
        "tick_us_p99": float(np.percentile(s["tick"], 99)),
        "tick_us_max": float(np.max(s["tick"])),
        "dynamics_us": stats(s["dyn"]),
        "qp_build_us": stats(s["build"]),
        "qp_solve_us": stats(s["solve"]),
        "sim_step_us": stats(s["step"]),
        "closed_loop_rtf": seconds / sum(p[3] for p in parts),
        "fallbacks": sum(p[4] for p in parts),
        "sim_seconds": seconds,
        "runs": len(parts),
        "_parts": parts,
    }


def interleaved(seconds: float) -> tuple[dict, dict]:
    """paper and consistent in the order P C C P, each run half the time, ticks pooled per
    formulation: a load that drifts during the bench (a shared machine) weighs on both
    alike, so their medians compare."""
    half = seconds / 2.0
    runs = [(mode, run(mode, half)) for mode in ("paper", "consistent", "consistent", "paper")]
    pooled = {}
    for mode in ("paper", "consistent"):
        pooled[mode] = summarize([p for m, r in runs if m == mode for p in r["_parts"]])
    return pooled["paper"], pooled["consistent"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="sim time per formulation, s")
    args = ap.parse_args()
    results = {}
    results["paper"], results["consistent"] = interleaved(args.seconds)
    results["pd"] = run("pd", args.seconds)
    results["consistent_wall"] = run("consistent", args.seconds, wall_contact=True)
    results["consistent_proxsuite"] = run("consistent", args.seconds, active_set=False)
    results["paper_proxsuite"] = run("paper", args.seconds, closed_form=False)
    results["closed_loop_rtf"] = results["consistent"]["closed_loop_rtf"]
    results["goal"] = {
        "consistent_tick_us_median": GOAL_MEDIAN_US,
        "consistent_tick_us_p99": GOAL_P99_US,
        # the paper tick (closed form) at most the consistent one, measured in this run
        "paper_tick_us_median": results["consistent"]["tick_us_median"],
    }
    for r in results.values():
        if isinstance(r, dict):
            r.pop("_parts", None)  # the raw samples stay out of the JSON
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(results, indent=2))
    print(
        f"{'formulation':<20} {'tick med':>9} {'p99':>8} {'max':>8} | {'dyn med':>8} "
        f"{'build med':>9} {'solve med':>9} {'solve p99':>9} {'iter':>5} {'step%':>5} | "
        f"{'sim step':>8} {'RTF':>5} {'fb':>3}"
    )
    rows = ("paper", "consistent", "pd", "consistent_wall", "consistent_proxsuite")
    for mode in rows + ("paper_proxsuite",):
        r = results[mode]
        print(
            f"{mode:<20} {r['tick_us_median']:9.1f} {r['tick_us_p99']:8.1f} "
            f"{r['tick_us_max']:8.1f} | "
            f"{r['dynamics_us']['median']:8.1f} {r['qp_build_us']['median']:9.1f} "
            f"{r['qp_solve_us']['median']:9.1f} {r['qp_solve_us']['p99']:9.1f} "
            f"{r['qp_iterations_mean']:5.2f} {100 * r['active_set_share']:5.1f} | "
            f"{r['sim_step_us']['median']:8.1f} {r['closed_loop_rtf']:5.2f} {r['fallbacks']:3d}"
        )
    c = results["consistent"]
    ratio = c["tick_us_median"] / c["sim_step_us"]["median"]
    print(
        f"consistent tick: {c['tick_us_median']:.0f} us median / {c['tick_us_p99']:.0f} us p99 "
        f"(goal {GOAL_MEDIAN_US:.0f} / {GOAL_P99_US:.0f}); {ratio:.2f}x the physics step; "
        f"closed-loop RTF {c['closed_loop_rtf']:.2f}"
    )
    p, pp = results["paper"], results["paper_proxsuite"]
    verdict = "<=" if p["tick_us_median"] <= c["tick_us_median"] else ">"
    print(
        f"paper tick (closed form): {p['tick_us_median']:.0f} us median / "
        f"{p['tick_us_p99']:.0f} us p99 {verdict} consistent {c['tick_us_median']:.0f} us median; "
        f"ProxSuite: {pp['tick_us_median']:.0f} / {pp['tick_us_p99']:.0f} us"
    )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
