"""Guarded approach: the last centimetres of a touch, at a slow, bounded speed.

A motion primitive brings the hand near the surface; meeting the surface at the speed of a
human reach makes an impact (the paper's stated limitation: "a large force spike at the
first contact"). As industrial and humanoid controllers do, the touch therefore ends with a
guarded move: from a pre-contact posture, ``distance`` out along the surface normal, the
link creeps in along the normal at ``speed`` to the touch point (which may lie inside the
surface: the force controller then holds the contact force there).

The creep is a joint-space interpolation between the pre-contact posture and the contact
posture (both from IK), after a short rest at the pre-contact posture, timed so that the
link moves at ``speed`` with smooth (C1, zero jerk at rest) ramps of ``ramp_s`` at both
ends. Over the few centimetres of a creep the
link's path differs from the straight line by far less than a millimetre.

Pure numpy: no rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ApproachConfig:
    """Guarded approach of a touch goal with a surface normal (the values and their
    defaults: ``approach.*`` of :data:`motion_primitive_pkg.server_config.SCHEMA`)."""

    distance: float  # m, pre-contact stand-off along the normal
    speed: float  # m/s, creep speed
    ramp_s: float  # s, smooth start and stop of the creep
    settle_s: float  # s at rest at the pre-contact posture before the creep
    #: before the creep the link stays behind the stand-off plane (primitive_server)
    clearance_tolerance: float  # m a frame may be inside it
    clearance_margin: float  # m behind it a pulled-back frame is put
    clearance_passes: int  # syntheses at most for it

    def __post_init__(self) -> None:
        if not (self.distance > 0 and self.speed > 0 and self.ramp_s >= 0 <= self.settle_s):
            raise ValueError(f"approach needs distance > 0, speed > 0, ramp >= 0: {self}")


def unit_normal(normal) -> np.ndarray | None:
    """The unit vector of ``normal`` (3,), or None for a zero vector (no guarded approach).

    Raises
    ------
    ValueError
        On a non-finite normal.
    """
    n = np.asarray(normal, dtype=float)
    if n.shape != (3,) or not np.all(np.isfinite(n)):
        raise ValueError(f"normal must be a finite 3-vector, got {normal}")
    norm = float(np.linalg.norm(n))
    return None if norm < 1e-9 else n / norm


def creep_fractions(cfg: ApproachConfig, frame_rate: float) -> np.ndarray:
    """Progress s(t) in (0, 1] along the creep at each frame after the pre-contact one.

    The speed profile is ``speed * g(t / ramp) * g((T - t) / ramp)`` with g the smoothstep,
    T = distance / speed + ramp, scaled so that it covers exactly ``distance``.
    """
    if frame_rate <= 0:
        raise ValueError(f"frame rate must be > 0, got {frame_rate}")
    duration = cfg.distance / cfg.speed + cfg.ramp_s
    n = max(2, int(np.ceil(duration * frame_rate)))
    t = np.arange(1, n + 1) / frame_rate
    t_mid = t - 0.5 / frame_rate

    def smoothstep(x):
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)

    if cfg.ramp_s > 0:
        v = smoothstep(t_mid / cfg.ramp_s) * smoothstep((duration - t_mid) / cfg.ramp_s)
    else:
        v = np.ones_like(t_mid)
    s = np.cumsum(v)
    return s / s[-1]


def creep_frames(
    q_pre: np.ndarray, q_contact: np.ndarray, cfg: ApproachConfig, frame_rate: float
) -> np.ndarray:
    """Joint frames (k, d), rad, from just after ``q_pre`` (d,) to ``q_contact`` (d,).

    The first ``settle_s`` of frames stay at ``q_pre``: a robot that lags its reference
    catches up at rest, away from the surface, instead of during the creep (where the
    catching up would hit the surface faster than ``speed``).
    """
    q_pre = np.asarray(q_pre, dtype=float)
    q_contact = np.asarray(q_contact, dtype=float)
    if q_pre.shape != q_contact.shape or q_pre.ndim != 1:
        raise ValueError(f"postures must be (d,) alike, got {q_pre.shape}, {q_contact.shape}")
    s = creep_fractions(cfg, frame_rate)
    s = np.concatenate([np.zeros(int(round(cfg.settle_s * frame_rate))), s])
    return q_pre + s[:, None] * (q_contact - q_pre)
