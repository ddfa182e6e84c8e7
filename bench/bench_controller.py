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
goal is a paper tick no dearer than the consistent one in the same run.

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
    skip = min(200, n // 10)  # the drop onto the seat and the first cold solve
    sl = np.zeros(n, dtype=bool)
    sl[skip:] = True
    if wall_contact:
        sl &= touching
    qp = ctrl._consistent if mode == "consistent" else None
    return {
        "ticks": int(sl.sum()),
        "qp_iterations_mean": float(np.mean(iters[sl])),
        # share of the run's consistent solves the active-set step gave (the rest: ProxSuite)
        "active_set_share": (
            getattr(qp, "active_set_solves", 0)
            / max(getattr(qp, "active_set_solves", 0) + getattr(qp, "proxsuite_solves", 1), 1)
            if qp is not None
            else 0.0
        ),
        "tick_us_median": float(np.median(tick[sl])),
        "tick_us_p99": float(np.percentile(tick[sl], 99)),
        "tick_us_max": float(np.max(tick[sl])),
        "dynamics_us": stats(dyn[sl]),
        "qp_build_us": stats(build[sl]),
        "qp_solve_us": stats(solve[sl]),
        "sim_step_us": stats(step[sl]),
        "closed_loop_rtf": seconds / wall,
        "fallbacks": int(ctrl.stats.fallbacks),
        "sim_seconds": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="sim time per formulation, s")
    args = ap.parse_args()
    results = {mode: run(mode, args.seconds) for mode in ("paper", "consistent", "pd")}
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
