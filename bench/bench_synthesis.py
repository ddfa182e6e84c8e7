"""Benchmark: goal-conditioned synthesis (Eq. 27) of 3 s at 100 frames/s (l = 300) from the
30-node, 29-joint touch primitive.

Headline baseline: the per-channel banded solve, the one anybody would write for this
system (diagonal covariances split Eq. 27 into d independent l x l systems of bandwidth 3:
one ``scipy.linalg.solveh_banded`` per joint channel, in a loop). Ours stacks the d channel
systems into one banded matrix and solves them in one LAPACK call. Footnote: the dense
``dl x dl`` solve of the same system (what the paper's matrix inverse would cost).

Prints a table and writes ``results/bench/synthesis.json`` (``synthesis_ms``,
``per_channel_ms``, ``dense_ms``, ``learn_s``, ...). BLAS is pinned to one thread for every
solve, so the ratios compare algorithms, not thread counts. Run:
``.venv/bin/python bench/bench_synthesis.py``.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np
from scipy import linalg

from motion_primitive_pkg import synthesis as S
from motion_primitive_pkg.demonstrations import demonstration_set
from motion_primitive_pkg.figures import HIGH_Z, TARGET_X, TOUCH
from motion_primitive_pkg.goals import ReachIK
from motion_primitive_pkg.hmm import LeftToRightHMM
from motion_primitive_pkg.library import DEFAULT_HMM, default_library

N_FRAMES = 300  # 3 s at 100 frames/s
REPEATS = 30


def main() -> dict:
    lib = default_library()
    prim = lib.primitives[TOUCH]
    hmm = prim.hmm
    ik = ReachIK()
    final = hmm.means_[-1]
    target = np.array([TARGET_X, ik.frame_position(final)[1], HIGH_Z])
    sol = ik.solve(target, final)
    idx = tuple(prim.joint_names.index(j) for j in sol.joints)
    goals = [S.PostureGoal(-1, idx, tuple(sol.positions))]

    # Whole synthesis (forward-backward + banded solves, all iterations).
    runs = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        res = S.synthesize(hmm, N_FRAMES, goals)
        runs.append(1e3 * (time.perf_counter() - t0))
    synth_ms = statistics.median(runs)
    # The server's default weights (precision preset: a goal-free pass, then the goal's)
    prec = []
    for _ in range(REPEATS // 3):
        t0 = time.perf_counter()
        res_p = S.synthesize_weighted(hmm, N_FRAMES, goals, S.Weights(), prim.frame_rate)
        prec.append(1e3 * (time.perf_counter() - t0))
    precision_ms = statistics.median(prec)

    # One linear system of the last iteration: banded vs dense.
    mask, z_g = S.goal_arrays(goals, N_FRAMES, hmm.n_features)
    blocks, rhs = S.system_terms(hmm, res.gamma, mask, z_g, S.DEFAULT_W_G)
    with S.blas_one_thread():
        banded = []
        for _ in range(50):
            t0 = time.perf_counter()
            zb = S.solve_banded(blocks, rhs, S.DEFAULT_W_D, pin_threads=False)
            banded.append(1e3 * (time.perf_counter() - t0))
        # the fair baseline: one banded Cholesky per joint channel
        lower = S.jerk_band_lower(N_FRAMES)
        per_channel = []
        for _ in range(50):
            t0 = time.perf_counter()
            zc = np.empty_like(rhs)
            for j in range(rhs.shape[1]):
                ab = S.DEFAULT_W_D * lower
                ab = ab.copy()
                ab[0] += blocks[:, j]
                zc[:, j] = linalg.solveh_banded(ab, rhs[:, j], lower=True, check_finite=False)
            per_channel.append(1e3 * (time.perf_counter() - t0))
        fb = []
        for _ in range(20):
            t0 = time.perf_counter()
            hmm.forward_backward(zb)
            fb.append(1e3 * (time.perf_counter() - t0))
        dense = []
        for _ in range(2):
            t0 = time.perf_counter()
            zd = S.solve_dense(blocks, rhs, S.DEFAULT_W_D)
            dense.append(1e3 * (time.perf_counter() - t0))
    banded_ms = statistics.median(banded)
    per_channel_ms = statistics.median(per_channel)
    agree_channel = float(np.max(np.abs(zb - zc)))
    dense_ms = min(dense)
    agree = float(np.max(np.abs(zb - zd)))
    # The same synthesis with the dense solve in every iteration (estimated).
    dense_synth_ms = synth_ms - res.solve_ms + res.iterations * dense_ms

    # Learning time of the primitive from its real demonstrations.
    ds = demonstration_set(TOUCH)
    X = np.concatenate(ds.trajectories)
    lengths = [len(x) for x in ds.trajectories]
    t0 = time.perf_counter()
    learned = LeftToRightHMM(**DEFAULT_HMM).fit(X, lengths)
    learn_s = time.perf_counter() - t0

    # The same with full covariances: one banded Cholesky of half-bandwidth 4d - 1
    # (what the per-channel split of the diagonal case avoids).
    full = LeftToRightHMM(**{**DEFAULT_HMM, "covariance_type": "full"}).fit(X, lengths)
    full_runs = []
    for _ in range(5):
        t0 = time.perf_counter()
        res_full = S.synthesize(full, N_FRAMES, goals)
        full_runs.append(1e3 * (time.perf_counter() - t0))
    full_ms = statistics.median(full_runs)
    full_solve_ms = res_full.solve_ms / max(res_full.iterations, 1)

    out = {
        "primitive": TOUCH,
        "n_states": hmm.n_states,
        "n_joints": hmm.n_features,
        "n_frames": N_FRAMES,
        "iterations": res.iterations,
        "goal_error_rad": res.goal_error_max,
        "synthesis_ms": synth_ms,
        "synthesis_ms_p90": float(np.percentile(runs, 90)),
        "synthesis_precision_weights_ms": precision_ms,
        "precision_iterations": res_p.iterations,
        "forward_backward_ms": statistics.median(fb),
        "banded_solve_ms": banded_ms,
        "per_channel_ms": per_channel_ms,
        "per_channel_ratio": per_channel_ms / banded_ms,
        "banded_vs_per_channel_max_abs_rad": agree_channel,
        "dense_ms": dense_ms,
        "dense_synthesis_ms_estimated": dense_synth_ms,
        "solve_ratio": dense_ms / banded_ms,
        "synthesis_ratio": dense_synth_ms / synth_ms,
        "banded_vs_dense_max_abs_rad": agree,
        "learn_s": learn_s,
        "full_cov_synthesis_ms": full_ms,
        "full_cov_solve_ms": full_solve_ms,
        "full_cov_iterations": res_full.iterations,
        "learn_iterations": len(learned.history_),
        "learn_frames": int(X.shape[0]),
        "learn_demonstrations": len(lengths),
    }
    rows = [
        ("synthesis, whole (median)", f"{synth_ms:.1f} ms", f"{res.iterations} EM iterations"),
        (
            "synthesis, precision weights",
            f"{precision_ms:.1f} ms",
            f"goal-free pass + {res_p.iterations} iterations",
        ),
        ("  forward-backward / iteration", f"{out['forward_backward_ms']:.2f} ms", ""),
        ("  banded solve / iteration", f"{banded_ms:.3f} ms", "d channels, one banded Cholesky"),
        (
            "baseline: per-channel banded",
            f"{per_channel_ms:.3f} ms",
            f"{hmm.n_features} x solveh_banded (l = {N_FRAMES}, bandwidth 3)",
        ),
        (
            "  ratio baseline / ours",
            f"{out['per_channel_ratio']:.2f}x",
            f"agree {agree_channel:.1e} rad",
        ),
        (
            "full covariances: synthesis",
            f"{full_ms:.1f} ms",
            f"{res_full.iterations} iterations, {full_solve_ms:.1f} ms per block-banded solve",
        ),
        (
            "learning (Baum-Welch)",
            f"{learn_s:.2f} s",
            f"{len(lengths)} demos, {X.shape[0]} frames, {len(learned.history_)} iterations",
        ),
    ]
    print(f"Synthesis benchmark: {hmm.n_states} nodes, {hmm.n_features} joints, l = {N_FRAMES}")
    for name, value, note in rows:
        print(f"  {name:32s} {value:>12s}   {note}")
    path = Path("results/bench/synthesis.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(
        f"  footnote: dense solve of the same {N_FRAMES * hmm.n_features}^2 system "
        f"{dense_ms:.0f} ms ({out['solve_ratio']:.0f}x ours, agree {agree:.1e} rad); a "
        f"synthesis with dense solves ~{dense_synth_ms / 1e3:.1f} s"
    )
    print(f"  -> {path}")
    return out


if __name__ == "__main__":
    main()
