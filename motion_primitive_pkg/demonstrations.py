"""Demonstrations of the default primitives: real mocap retargeted onto G1, cached.

Each primitive is learned from several real demonstrations (never from copies of one
clip). All are G1 joint trajectories (rad) of the 29 actuated joints in Pinocchio order
(:func:`joint_names`), uniformly sampled at :data:`FPS` frames/s.

=================== ======================================================================
primitive           demonstrations
=================== ======================================================================
touch_right_hand    Right-hand reach bouts of the holosoma climbing mocap in which the arm
                    rises (``ReachBoutParams(min_elevation_gain=0.1)``), retargeted onto
                    the *seated* G1 (:meth:`~.retarget.Retargeter.seated_reach`): each
                    ends with the fingertip at the scene's wall (x = 0.63 m). Bouts whose
                    retarget passes the hand through the robot's lap are dropped.
reach_left_hand     The same for the left hand (mirrored wall point).
walk                The six DeepMimic walking clips (walk, walker/*), whole-body retarget.
=================== ======================================================================

The climbing primitives need the optional package holosoma-retargeting
(:data:`~.mocap.HOLOSOMA_INSTALL`); without it they raise
:class:`~.mocap.MocapUnavailableError`. Results are cached as ``.npz`` under
``primitive_wbc.robot.cache_dir() / "demonstrations"``, keyed by :data:`DATA_VERSION`
and the settings: bump the version whenever the pipeline's output changes.

Pure numpy / Pinocchio / PyBullet: no rclpy import.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from primitive_wbc import robot

from . import mocap
from .retarget import ArmClearance, Retargeter, RetargetResult

logger = logging.getLogger(__name__)

#: Frame rate of every demonstration (frames/s). 100 frames/s gives the reach bouts
#: (0.4-1.5 s) 40-150 frames, enough for a 30-node left-to-right HMM.
FPS = 100.0
#: Version of the demonstration pipeline (part of the cache key).
DATA_VERSION = 8

#: Reach demonstrations whose hand comes closer than this to the robot's own thighs or
#: pelvis (m; negative = through them) are dropped (:class:`~.retarget.ArmClearance`).
MIN_CLEARANCE = 0.0
#: Bout selection of the two reach primitives.
REACH_PARAMS = mocap.ReachBoutParams(min_elevation_gain=0.1)

#: Name -> one-line description of the default primitives.
PRIMITIVES: dict[str, str] = {
    "touch_right_hand": "seated G1: right hand reaches forward to the wall (climbing mocap)",
    "reach_left_hand": "seated G1: left hand reaches forward (climbing mocap)",
    "walk": "whole-body walking cycle (DeepMimic walk + walker/*)",
}
#: The primitives that need holosoma-retargeting.
NEEDS_HOLOSOMA = ("touch_right_hand", "reach_left_hand")


@dataclass
class DemonstrationSet:
    """The demonstrations of one primitive.

    Attributes
    ----------
    name : str
        Primitive name.
    trajectories : list of ndarray, shape (T_k, 29)
        Joint angles (rad), :attr:`joint_names` order, at :attr:`fps`.
    joint_names : list of str
    fps : float
        Frames/s.
    clips : list of str
        Source clip of each demonstration (e.g. ``"climb_seq_2/right_reach_f1210-1338"``).
    residual_mean_m, residual_max_m : ndarray, shape (n_demos,)
        Retargeting residual keypoint error (m) per demonstration.
    base : list of ndarray, shape (T_k, 7)
        Base pose per frame (m, quaternion x,y,z,w): fixed for the seated primitives.
    meta : dict
        Mode, sources, selection parameters.
    """

    name: str
    trajectories: list[np.ndarray]
    joint_names: list[str]
    fps: float
    clips: list[str]
    residual_mean_m: np.ndarray
    residual_max_m: np.ndarray
    base: list[np.ndarray]
    meta: dict = field(default_factory=dict)


def joint_names() -> list[str]:
    """The 29 G1 joint names of every demonstration, in Pinocchio order."""
    return robot.joint_names(robot.load_pinocchio_model())


def available_primitives() -> list[str]:
    """The default primitives that can be built on this install."""
    if mocap.holosoma_available():
        return list(PRIMITIVES)
    return [n for n in PRIMITIVES if n not in NEEDS_HOLOSOMA]


def _cache_path(name: str) -> Path:
    key = json.dumps(
        {"v": DATA_VERSION, "name": name, "fps": FPS, "reach": REACH_PARAMS.__dict__},
        sort_keys=True,
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:10]
    return robot.cache_dir() / "demonstrations" / f"{name}_v{DATA_VERSION}_{digest}.npz"


def _from_results(name: str, results: list[RetargetResult], meta: dict) -> DemonstrationSet:
    summ = [r.residual_summary() for r in results]
    return DemonstrationSet(
        name=name,
        trajectories=[r.joints.copy() for r in results],
        joint_names=list(results[0].joint_names),
        fps=results[0].fps,
        clips=[r.name for r in results],
        residual_mean_m=np.array([s["mean_m"] for s in summ]),
        residual_max_m=np.array([s["max_m"] for s in summ]),
        base=[r.q[:, :7].copy() for r in results],
        meta={**meta, "mode": results[0].mode, "clip_meta": [r.meta for r in results]},
    )


def reach_bouts(side: str) -> list[mocap.HumanMotion]:
    """The rising reach bouts of one hand from all climbing sequences, at :data:`FPS`."""
    bouts = []
    for seq in mocap.load_climb_sequences():
        bouts += mocap.segment_reach_bouts(seq, side, REACH_PARAMS)
    return [mocap.resample(b, FPS) for b in bouts]


def build(name: str, retargeter: Retargeter | None = None) -> DemonstrationSet:
    """Build the demonstrations of a default primitive from the mocap (no cache)."""
    if name not in PRIMITIVES:
        raise KeyError(f"unknown primitive {name!r}; known: {sorted(PRIMITIVES)}")
    rt = retargeter or Retargeter()
    if name in ("touch_right_hand", "reach_left_hand"):
        side = "right" if name == "touch_right_hand" else "left"
        bouts = reach_bouts(side)
        aligns = rt.reach_alignments(bouts, side)
        results = [rt.seated_reach(b, a, side) for b, a in zip(bouts, aligns, strict=True)]
        # Drop the bouts whose retarget passes the hand through the robot's own lap.
        checker = ArmClearance()
        try:
            clearance = [checker.min_distance(r.joints, r.joint_names, side) for r in results]
        finally:
            checker.close()
        dropped = [r.name for r, d in zip(results, clearance, strict=True) if d < MIN_CLEARANCE]
        results = [r for r, d in zip(results, clearance, strict=True) if d >= MIN_CLEARANCE]
        for r, d in zip(results, [d for d in clearance if d >= MIN_CLEARANCE], strict=True):
            r.meta["lap_clearance_m"] = d
        if dropped:
            logger.info("%s: dropped %d bouts through the lap: %s", name, len(dropped), dropped)
        meta = {
            "source": "holosoma_climb",
            "reach_params": dict(REACH_PARAMS.__dict__),
            "dropped_lap_collision": dropped,
        }
    else:
        motions = [mocap.load_deepmimic(c, fps=FPS) for c in mocap.DEEPMIMIC_WALKS]
        results = [rt.whole_body(m) for m in motions]
        meta = {"source": "deepmimic"}
    ds = _from_results(name, results, meta)
    logger.info(
        "built %d demonstrations of %s: residual mean %.4f m, max %.4f m",
        len(results),
        name,
        float(ds.residual_mean_m.mean()),
        float(ds.residual_max_m.max()),
    )
    return ds


def _save(ds: DemonstrationSet, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"traj_{k}": t for k, t in enumerate(ds.trajectories)}
    arrays.update({f"base_{k}": b for k, b in enumerate(ds.base)})
    header = {
        "name": ds.name,
        "joint_names": ds.joint_names,
        "fps": ds.fps,
        "clips": ds.clips,
        "meta": ds.meta,
        "data_version": DATA_VERSION,
    }
    tmp = path.with_name(f"{path.stem}.tmp{os.getpid()}.npz")
    np.savez(
        tmp,
        header=np.array(json.dumps(header)),
        residual_mean_m=ds.residual_mean_m,
        residual_max_m=ds.residual_max_m,
        **arrays,
    )
    tmp.replace(path)


def _load(path: Path) -> DemonstrationSet:
    with np.load(path) as z:
        header = json.loads(str(z["header"]))
        n = len(header["clips"])
        return DemonstrationSet(
            name=header["name"],
            trajectories=[z[f"traj_{k}"] for k in range(n)],
            joint_names=header["joint_names"],
            fps=float(header["fps"]),
            clips=header["clips"],
            residual_mean_m=z["residual_mean_m"],
            residual_max_m=z["residual_max_m"],
            base=[z[f"base_{k}"] for k in range(n)],
            meta=header["meta"],
        )


def demonstration_set(name: str, cache: bool = True) -> DemonstrationSet:
    """The :class:`DemonstrationSet` of a default primitive, built once and cached."""
    if name not in PRIMITIVES:
        raise KeyError(f"unknown primitive {name!r}; known: {sorted(PRIMITIVES)}")
    path = _cache_path(name)
    if cache and path.is_file():
        try:
            return _load(path)
        except (OSError, KeyError, ValueError) as exc:
            logger.warning("rebuilding unreadable demonstration cache %s: %s", path, exc)
    ds = build(name)
    if cache:
        _save(ds, path)
    return ds


def demonstrations(name: str, cache: bool = True) -> list[np.ndarray]:
    """Joint trajectories (T_k, 29), rad, at :data:`FPS`, of a default primitive.

    Joint order: :func:`joint_names`. See the module docstring for the sources.
    """
    return demonstration_set(name, cache=cache).trajectories
