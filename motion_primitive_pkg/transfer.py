"""Transfer: from where the robot is to where a primitive's motion starts, at rest, gently.

The demonstrations begin wherever the human's arm was, not where the robot's is. Pinning the
first frames of the Eq. 27 synthesis to the robot's posture instead (what the server did)
makes the goal-free part of the motion jump there: with the touch primitive of the default
library the first 0.15 s whipped the right shoulder at 8.7 rad/s, a reference that no
torque-limited controller follows (the fallback-on-every-tick state of issue 9).

So a motion that starts from the robot's current posture is: a minimum-jerk transfer
(position, velocity and acceleration continuous, at rest at both ends) from the current
posture to the synthesized motion's first frame, then the motion, synthesized with its own
first frames at rest. The transfer lasts long enough that no joint exceeds ``max_speed``
(the peak speed of a minimum-jerk move of amplitude d over T is 15 d / (8 T)), and at least
``min_duration``.

Pure numpy: no rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Peak speed of a minimum-jerk move over its amplitude / duration (at t = T / 2).
MIN_JERK_PEAK = 15.0 / 8.0


@dataclass(frozen=True)
class TransferConfig:
    """Transfer from the current posture to the start of a motion (the values and their
    defaults: ``transfer.*`` of :data:`motion_primitive_pkg.server_config.SCHEMA`)."""

    max_speed: float  # rad/s, peak joint speed of the transfer
    min_duration: float  # s

    def __post_init__(self) -> None:
        if not (self.max_speed > 0 and self.min_duration >= 0):
            raise ValueError(f"transfer needs max_speed > 0 rad/s, min_duration >= 0 s: {self}")

    def duration(self, q_from, q_to) -> float:
        """Transfer duration, s, for the largest joint amplitude between the two postures."""
        d = float(np.max(np.abs(np.asarray(q_to, float) - np.asarray(q_from, float)), initial=0))
        return max(self.min_duration, MIN_JERK_PEAK * d / self.max_speed)


def transfer_frames(
    q_from: np.ndarray, q_to: np.ndarray, cfg: TransferConfig, frame_rate: float
) -> np.ndarray:
    """Frames (k, d), rad, of the minimum-jerk transfer from ``q_from`` (the first frame)
    up to, not including, ``q_to`` (the motion's first frame, which follows), at
    ``frame_rate`` frames/s; k = 0 when the two postures are the same."""
    q_from = np.asarray(q_from, dtype=float)
    q_to = np.asarray(q_to, dtype=float)
    if q_from.shape != q_to.shape or q_from.ndim != 1:
        raise ValueError(f"postures must be (d,) alike, got {q_from.shape}, {q_to.shape}")
    if not (np.all(np.isfinite(q_from)) and np.all(np.isfinite(q_to))):
        raise ValueError("transfer postures must be finite")
    if frame_rate <= 0:
        raise ValueError(f"frame rate must be > 0, got {frame_rate}")
    if np.array_equal(q_from, q_to):
        return np.zeros((0, len(q_from)))
    n = max(2, int(np.ceil(cfg.duration(q_from, q_to) * frame_rate)))
    s = np.arange(n) / n  # 0 .. (n - 1) / n: the motion's first frame is s = 1
    blend = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
    return q_from + blend[:, None] * (q_to - q_from)
