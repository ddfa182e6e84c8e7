"""The paper's Fig. 4 on our data, and leave-one-out recognition over the library's clips.

Fig. 4 (Takano & Nakamura 2017): the right-hand touch primitive, one synthesis with no
goal and two with a goal posture at the final frame, for a low and a high touch target on
the wall; right and left shoulder (pitch) angles over time with the primitive's
distribution band. Here the targets are points on the scene's wall (face at x = 0.63 m in
front of the seated G1) for the fingertip contact point ``right_hand_contact``; the goal
postures come from IK (right arm only, :class:`~motion_primitive_pkg.goals.ReachIK`).

Run ``python -m motion_primitive_pkg.figures`` (or call :func:`main`): it prints the goal
errors, the left arm's deviation and the recognition confusion matrix, and writes
``results/primitives.json`` and ``results/fig4_touch.png``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from motion_primitive_pkg import synthesis
from motion_primitive_pkg.goals import ReachIK
from motion_primitive_pkg.hmm import LeftToRightHMM
from motion_primitive_pkg.recognition import rank_primitives
from motion_primitive_pkg.retarget import WALL_PRESS_DEPTH
from primitive_wbc.robot import HAND_CONTACT_RADIUS

logger = logging.getLogger(__name__)

#: Wall face of the default scene (config/sim_bridge.yaml scene.wall.x), m.
WALL_X = 0.63
#: Fingertip-sphere centre where the touch primitive's motions end: on the plane the
#: demonstrations end on, 2 cm before the wall (retarget.WALL_PRESS_DEPTH); a touch then
#: finishes with primitive_server's guarded approach along the wall normal, m.
TARGET_X = WALL_X - HAND_CONTACT_RADIUS + WALL_PRESS_DEPTH
#: Heights (world z, m) of the low and high touch targets. The seated G1's right arm
#: alone reaches the wall for z in about [0.63, 0.88] m; the demonstrations end at ~0.67 m.
LOW_Z = 0.64
HIGH_Z = 0.86
TOUCH = "touch_right_hand"
#: The touching link (the fingertip contact sphere's centre).
HAND_LINK = "right_hand_contact"
LEFT_ARM = (
    "left_shoulder_pitch_joint",
    "left_shoulder_roll_joint",
    "left_shoulder_yaw_joint",
    "left_elbow_joint",
    "left_wrist_roll_joint",
    "left_wrist_pitch_joint",
    "left_wrist_yaw_joint",
)


@dataclass
class Fig4Result:
    """The three syntheses of Fig. 4 and their numbers (angles rad, positions m)."""

    names: list[str]
    frame_rate: float
    free: synthesis.SynthesisResult
    low: synthesis.SynthesisResult
    high: synthesis.SynthesisResult
    goal_low: np.ndarray
    goal_high: np.ndarray
    goal_joints: tuple[str, ...]
    hand_error_low_m: float
    hand_error_high_m: float
    left_arm_max_dev_rad: float
    left_arm_dev_rad: dict[str, float]
    ik_error_m: tuple[float, float]
    timings_ms: dict[str, float]
    weights: synthesis.Weights | None = None

    def peak_ratios(self) -> dict[str, dict[str, float]]:
        """Peak joint speed and peak jerk over the goal joints (finite differences at the
        frame rate) of the low / high motions over the goal-free one's."""
        idx = [self.names.index(j) for j in self.goal_joints]

        def peaks(z):
            dt = 1.0 / self.frame_rate
            v = np.abs(np.diff(z[:, idx], axis=0)).max() / dt  # rad/s
            j = np.abs(np.diff(z[:, idx], n=3, axis=0)).max() / dt**3  # rad/s^3
            return v, j

        v0, j0 = peaks(self.free.z)
        out: dict[str, dict[str, float]] = {"peak_speed_ratio": {}, "peak_jerk_ratio": {}}
        for k, r in (("low", self.low), ("high", self.high)):
            v, j = peaks(r.z)
            out["peak_speed_ratio"][k] = float(v / v0)
            out["peak_jerk_ratio"][k] = float(j / j0)
        return out


def fig4(
    primitive: Any,
    weights: synthesis.Weights | None = None,
    y: float | None = None,
) -> Fig4Result:
    """Synthesize the three motions of Fig. 4 from the touch primitive.

    Parameters
    ----------
    primitive : library Primitive
        ``hmm``, ``joint_names`` (G1's order) and ``frame_rate``.
    weights : synthesis.Weights, optional
        How w_g, w_d (and the deformation weight) are chosen; default the ``precision``
        preset (primitive_server's default).
    y : float, optional
        Lateral coordinate of both targets, m; default that of the hand at the
        primitive's final mean posture.
    """
    weights = weights or synthesis.Weights()
    hmm: LeftToRightHMM = primitive.hmm
    names = list(primitive.joint_names)
    ik = ReachIK()
    if names != ik.joint_names:
        raise ValueError("the touch primitive must use G1's joint order")
    final = hmm.means_[-1]
    if y is None:
        y = float(ik.frame_position(final)[1])
    n_frames = int(round(hmm.expected_duration_frames()))
    sols = [ik.solve(np.array([TARGET_X, y, z]), final) for z in (LOW_Z, HIGH_Z)]
    idx = tuple(names.index(j) for j in sols[0].joints)
    timings = {}
    results = {}
    for label, sol in (("free", None), ("low", sols[0]), ("high", sols[1])):
        goals = [] if sol is None else [synthesis.PostureGoal(-1, idx, tuple(sol.positions))]
        t0 = time.perf_counter()
        results[label] = synthesis.synthesize_weighted(
            hmm, n_frames, goals, weights, float(primitive.frame_rate)
        )
        timings[label] = 1e3 * (time.perf_counter() - t0)
    hand_err = [
        float(np.linalg.norm(ik.frame_position(results[k].z[-1]) - np.array([TARGET_X, y, z])))
        for k, z in (("low", LOW_Z), ("high", HIGH_Z))
    ]
    left = [names.index(j) for j in LEFT_ARM]
    zs = [results[k].z[:, left] for k in ("free", "low", "high")]
    per_joint = np.max([np.max(np.abs(a - b), axis=0) for a in zs for b in zs], axis=0)
    dev = float(per_joint.max())
    return Fig4Result(
        names=names,
        frame_rate=float(primitive.frame_rate),
        free=results["free"],
        low=results["low"],
        high=results["high"],
        goal_low=sols[0].positions,
        goal_high=sols[1].positions,
        goal_joints=sols[0].joints,
        hand_error_low_m=hand_err[0],
        hand_error_high_m=hand_err[1],
        left_arm_max_dev_rad=dev,
        left_arm_dev_rad=dict(zip(LEFT_ARM, per_joint.tolist(), strict=True)),
        ik_error_m=(sols[0].error_m, sols[1].error_m),
        timings_ms=timings,
        weights=weights,
    )


def plot_fig4(res: Fig4Result, path: Path, demonstrations: list[np.ndarray] | None = None):
    """PNG of right and left shoulder pitch over time with the distribution band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(res.free.z)
    t = np.arange(n) / res.frame_rate
    mean, sd = synthesis.distribution_band_of(res.free)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    for ax, joint in zip(
        axes, ("right_shoulder_pitch_joint", "left_shoulder_pitch_joint"), strict=True
    ):
        j = res.names.index(joint)
        for k, demo in enumerate(demonstrations or []):
            td = np.linspace(0.0, t[-1], len(demo))
            ax.plot(td, demo[:, j], color="0.6", lw=0.6, label="demonstrations" if k == 0 else None)
        ax.fill_between(
            t,
            mean[:, j] - 2 * sd[:, j],
            mean[:, j] + 2 * sd[:, j],
            color="C0",
            alpha=0.15,
            label="primitive: mean ± 2σ (γ-weighted)",
        )
        ax.plot(t, res.high.z[:, j], "C3", lw=2, label=f"high target (z = {HIGH_Z} m)")
        ax.plot(t, res.low.z[:, j], "C1", lw=2, label=f"low target (z = {LOW_Z} m)")
        ax.plot(t, res.free.z[:, j], "C0--", lw=1.5, label="no goal")
        if joint in res.goal_joints:
            g = res.goal_joints.index(joint)
            ax.plot([t[-1]], [res.goal_low[g]], "o", color="C1")
            ax.plot([t[-1]], [res.goal_high[g]], "o", color="C3")
        ax.set_title(joint.replace("_joint", "").replace("_", " "))
        ax.set_xlabel("time (s)")
        ax.set_ylabel("angle (rad)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle("Fig. 4 on G1: touch primitive, syntheses with no goal, low and high target")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def leave_one_out(library: Any, demonstration_sets: dict[str, list[np.ndarray]]) -> dict:
    """Leave-one-out recognition over the library's clips.

    For every primitive P and every demonstration k of P, P is re-learned without k (same
    HMM settings) and the held-out k is ranked against the re-learned P and the library's
    other primitives (which never saw it) by log-likelihood per frame.

    Returns
    -------
    dict
        ``names``, ``confusion`` (rows: true primitive, columns: recognised), ``accuracy``.
    """
    names = list(demonstration_sets)
    conf = np.zeros((len(names), len(names)), dtype=int)
    for a, name in enumerate(names):
        base = library.primitives[name]
        params = {
            k: v
            for k, v in base.hmm.to_dict().items()
            if not isinstance(v, np.ndarray) and k != "random_state"
        }
        demos = demonstration_sets[name]
        for k in range(len(demos)):
            rest = [d for i, d in enumerate(demos) if i != k]
            hmm = LeftToRightHMM(**params).fit(np.concatenate(rest), [len(d) for d in rest])
            entries = {
                n: (library.primitives[n].hmm, library.primitives[n].frame_rate)
                for n in names
                if n != name
            }
            entries[name] = (hmm, base.frame_rate)
            ranking = rank_primitives(demos[k], base.frame_rate, entries)
            conf[a, names.index(ranking[0].name)] += 1
    return {
        "names": names,
        "confusion": conf.tolist(),
        "accuracy": float(np.trace(conf) / conf.sum()),
    }


def clearance_summary(duration_s: float = 3.0) -> dict[str, Any]:
    """Clearance of the demo's low / high touch plans (primitive_server's plan from the seated
    posture: transfer, motion, guarded approach; ``primitive_wbc.demo.wall_targets``), with
    the clearance term off and on, and its cost in log-likelihood per frame of the motion
    (nats; off minus on). Distances m (:mod:`motion_primitive_pkg.clearance`)."""
    from dataclasses import replace

    from motion_primitive_pkg.library import default_library
    from motion_primitive_pkg.plan import Planner, PlanRequest, RequestGoal, primitives_from_library
    from motion_primitive_pkg.server_config import ServerConfig
    from primitive_wbc.demo import WALL_NORMAL, wall_targets
    from primitive_wbc.params import flatten, load_params
    from primitive_wbc.robot import SEATED_POSTURE, posture_vector

    lib = default_library()
    prims = primitives_from_library(lib)
    planner = Planner(prims, ReachIK(), np.random.default_rng(0))
    cfg = ServerConfig.from_params(flatten(load_params("primitive_server")))
    names = planner.ik.joint_names
    current = dict(zip(names, posture_vector(names, SEATED_POSTURE), strict=True))
    out: dict[str, Any] = {
        "margin_m": cfg.clearance.margin,
        "weight_m^-2": cfg.clearance.weight,
        "clearance_min_m": {},
        "clearance_pair": {},
        "clearance_frame": {},
        "log_likelihood_per_frame": {},
        "clearance_log_likelihood_cost_per_frame": {},
        "goal_error_rad": {},
    }
    for target in wall_targets():
        goal = RequestGoal(frame=-1, link=HAND_LINK, point=target.point, normal=WALL_NORMAL)
        request = PlanRequest(primitive=TOUCH, duration=duration_s, goals=(goal,))
        ll = {}
        for label, on in (("off", False), ("on", True)):
            c = replace(cfg, clearance=replace(cfg.clearance, enabled=on))
            plan = planner.plan(request, c, current=current)
            clear = planner.plan_clearance(plan, c)
            key = f"{target.name}_{label}"
            out["clearance_min_m"][key] = clear.distance_m
            out["clearance_pair"][key] = list(clear.pair)
            out["clearance_frame"][key] = clear.frame
            ll[label] = plan.result.log_likelihood / plan.n_frames
            out["log_likelihood_per_frame"][key] = ll[label]
            out["goal_error_rad"][key] = plan.result.goal_error_max
            logger.info("%s: clearance %.4f m (%s)", key, clear.distance_m, clear.pair)
        out["clearance_log_likelihood_cost_per_frame"][target.name] = ll["off"] - ll["on"]
    return out


def _format_confusion(rec: dict) -> str:
    names = rec["names"]
    width = max(len(n) for n in names) + 2
    lines = [" " * width + "".join(f"{n[:14]:>16s}" for n in names)]
    for n, row in zip(names, rec["confusion"], strict=True):
        lines.append(f"{n:<{width}s}" + "".join(f"{v:16d}" for v in row))
    return "\n".join(lines)


def _print_clearance(c: dict) -> dict:
    print("Clearance of the demo's plans (clearance term off / on):")
    print(f"  {'plan':10s} {'min clearance (m)':>18s} {'pair':>45s} {'ln P / frame':>13s}")
    for k, v in c["clearance_min_m"].items():
        pair = " / ".join(c["clearance_pair"][k])
        ll = c["log_likelihood_per_frame"][k]
        print(f"  {k:10s} {v:18.4f} {pair:>45s} {ll:13.3f}")
    return c


def main(argv: list[str] | None = None) -> dict:
    """CLI: Fig. 4 + leave-one-out recognition -> results/primitives.json and a PNG."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="results", help="output directory")
    parser.add_argument("--no-recognition", action="store_true")
    parser.add_argument(
        "--clearance-only",
        action="store_true",
        help="only the clearance of the demo's plans (clearance_summary), merged into "
        "primitives.json",
    )
    parser.add_argument(
        "--no-clearance", action="store_true", help="leave out the clearance of the plans"
    )
    ns = parser.parse_args(argv)
    if ns.clearance_only:
        path = Path(ns.out) / "primitives.json"
        summary = json.loads(path.read_text()) if path.is_file() else {}
        summary["clearance"] = _print_clearance(clearance_summary())
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2))
        return summary
    from motion_primitive_pkg import demonstrations as demos
    from motion_primitive_pkg.library import default_library

    out = Path(ns.out)
    lib = default_library()
    touch = lib.primitives[TOUCH]
    res = fig4(touch)
    png = out / "fig4_touch.png"
    plot_fig4(res, png, demos.demonstrations(TOUCH))
    rsp = res.names.index("right_shoulder_pitch_joint")
    lsp = res.names.index("left_shoulder_pitch_joint")
    summary: dict[str, Any] = {
        "primitive": TOUCH,
        "n_frames": len(res.free.z),
        "frame_rate": res.frame_rate,
        "weights": res.weights.preset,
        "goal_pull": res.weights.pull,
        "spread_s": res.weights.spread_s,
        "w_g": {"low": res.low.w_g, "high": res.high.w_g},
        "w_d": res.low.w_d,
        "w_s": {"low": res.low.w_s, "high": res.high.w_s},
        **res.peak_ratios(),
        "log_likelihood_per_frame": {
            k: r.log_likelihood / len(r.z)
            for k, r in (("free", res.free), ("low", res.low), ("high", res.high))
        },
        "targets_m": {"low": [TARGET_X, None, LOW_Z], "high": [TARGET_X, None, HIGH_Z]},
        "goal_joints": list(res.goal_joints),
        "goal_error_rad_low": res.low.goal_error_max,
        "goal_error_rad_high": res.high.goal_error_max,
        "hand_error_m_low": res.hand_error_low_m,
        "hand_error_m_high": res.hand_error_high_m,
        "ik_error_m": list(res.ik_error_m),
        "left_arm_max_dev_rad": res.left_arm_max_dev_rad,
        "left_arm_dev_rad": res.left_arm_dev_rad,
        "right_shoulder_pitch_final_rad": {
            "free": float(res.free.z[-1, rsp]),
            "low": float(res.low.z[-1, rsp]),
            "high": float(res.high.z[-1, rsp]),
        },
        "left_shoulder_pitch_final_rad": {
            "free": float(res.free.z[-1, lsp]),
            "low": float(res.low.z[-1, lsp]),
            "high": float(res.high.z[-1, lsp]),
        },
        "iterations": {
            k: r.iterations for k, r in (("free", res.free), ("low", res.low), ("high", res.high))
        },
        "synthesis_ms": res.timings_ms,
        "figure": str(png),
    }
    print(
        f"Fig. 4 ({TOUCH}, {len(res.free.z)} frames at {res.frame_rate:g} frames/s, "
        f"weights {res.weights.preset}: w_g = {res.low.w_g:.3g} / {res.high.w_g:.3g}, "
        f"w_d = {res.low.w_d:g}, w_s = {res.low.w_s:.3g} rad^-2):"
    )
    print(
        f"  {'':6s} {'r. sh. pitch final':>19s} {'goal err (rad)':>15s} "
        f"{'hand err (mm)':>14s} {'iterations':>11s}"
    )
    for k, r, e in (
        ("free", res.free, None),
        ("low", res.low, res.hand_error_low_m),
        ("high", res.high, res.hand_error_high_m),
    ):
        print(
            f"  {k:6s} {r.z[-1, rsp]:19.3f} {r.goal_error_max:15.2e} "
            f"{'' if e is None else f'{1e3 * e:.1f}':>14s} {r.iterations:11d}"
        )
    ratios = res.peak_ratios()
    print(
        "  peak speed / jerk ratio (goal / no goal): "
        + ", ".join(
            f"{k} {ratios['peak_speed_ratio'][k]:.2f} / {ratios['peak_jerk_ratio'][k]:.2f}"
            for k in ("low", "high")
        )
        + " (goal <= 1.5 / <= 2)"
    )
    print(f"  left arm max deviation between the three: {res.left_arm_max_dev_rad:.4f} rad")
    print(
        "    per joint: "
        + ", ".join(
            f"{j.replace('left_', '').replace('_joint', '')} {v:.3f}"
            for j, v in res.left_arm_dev_rad.items()
        )
    )
    print(f"  figure: {png}")
    if not ns.no_recognition:
        sets = {n: demos.demonstrations(n) for n in lib.names()}
        t0 = time.perf_counter()
        rec = leave_one_out(lib, sets)
        print(
            f"Leave-one-out recognition ({sum(len(v) for v in sets.values())} clips, "
            f"{time.perf_counter() - t0:.1f} s): accuracy {rec['accuracy']:.3f}"
        )
        print(_format_confusion(rec))
        summary["recognition_accuracy"] = rec["accuracy"]
        summary["recognition"] = rec
    if not ns.no_clearance:
        summary["clearance"] = _print_clearance(clearance_summary())
    out.mkdir(parents=True, exist_ok=True)
    path = out / "primitives.json"
    if ns.no_recognition and path.is_file():  # keep the last recognition figures
        old = json.loads(path.read_text())
        for key in ("recognition_accuracy", "recognition"):
            if key in old:
                summary[key] = old[key]
    path.write_text(json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":
    main()
