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

A transfer bent around the seat and the body (:func:`motion_primitive_pkg.clearance.keep_clear`)
is no longer a minimum-jerk move: the correction that lifts a hand out of its rest contact
moved the left shoulder roll at 7.3 rad/s in one frame. :func:`retime` keeps such a path's
postures (so its clearance) and gives it the time it needs: each step between frames lasts
at least the time its largest joint step takes at ``max_speed``, the step times are spread
over a window (smooth speed changes), and the path is resampled at the frame rate by a C2
spline at rest at both ends. A re-timing rather than a speed penalty in the correction:
a penalty trades the clearance against the speed and bounds neither, while slowing the path
down changes neither its postures nor where it starts and ends.

Pure numpy: no rclpy import.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Peak speed of a minimum-jerk move over its amplitude / duration (at t = T / 2).
MIN_JERK_PEAK = 15.0 / 8.0
#: Fraction of ``max_speed`` :func:`retime` aims at first (the spline between the frames may
#: overshoot the frames' speed a little; it aims lower until the bound holds).
RETIME_AIM = 0.9
#: Frames over which :func:`retime` spreads a step's time (each way): the path's speed changes
#: over >= 2 * this + 1 frames, not from one frame to the next.
RETIME_WINDOW = 5


@dataclass(frozen=True)
class TransferConfig:
    """Transfer from the current posture to the start of a motion (the values and their
    defaults: ``transfer.*`` of :data:`motion_primitive_pkg.server_config.SCHEMA`)."""

    max_speed: float  # rad/s, peak joint speed of the transfer
    min_duration: float  # s
    #: rad/s^2, peak joint acceleration of a re-timed (clearance-corrected) transfer
    max_acceleration: float = math.inf

    def __post_init__(self) -> None:
        if not (self.max_speed > 0 and self.min_duration >= 0 and self.max_acceleration > 0):
            raise ValueError(
                f"transfer needs max_speed > 0 rad/s, min_duration >= 0 s, "
                f"max_acceleration > 0 rad/s^2: {self}"
            )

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


def peak_speed(z: np.ndarray, frame_rate: float) -> float:
    """The largest joint speed, rad/s, between consecutive frames (k, d) rad at ``frame_rate``."""
    z = np.asarray(z, dtype=float)
    if len(z) < 2:
        return 0.0
    return float(np.max(np.abs(np.diff(z, axis=0)))) * float(frame_rate)


def peak_acceleration(z: np.ndarray, frame_rate: float) -> float:
    """The largest joint acceleration, rad/s^2, of frames (k, d) rad at ``frame_rate`` (second
    differences)."""
    z = np.asarray(z, dtype=float)
    if len(z) < 3:
        return 0.0
    return float(np.max(np.abs(np.diff(z, 2, axis=0)))) * float(frame_rate) ** 2


def retime(
    z: np.ndarray,
    max_speed: float,
    frame_rate: float,
    max_acceleration: float = np.inf,
    window: int = RETIME_WINDOW,
    attempts: int = 12,
) -> np.ndarray:
    """The path of frames z (k, d) rad, at rest at both ends, slowed down until no joint
    moves faster than ``max_speed`` rad/s nor accelerates more than ``max_acceleration``
    rad/s^2 between frames at ``frame_rate`` (see module doc).

    Returns frames (n, d), n >= k, with the first and last frame of z exactly, at rest
    there (a clamped cubic spline: zero velocity at both ends); z itself when it already
    keeps both bounds. The postures in between lie on the spline through z's frames.
    """
    from scipy.interpolate import CubicSpline

    z = np.asarray(z, dtype=float)
    if z.ndim != 2 or not np.all(np.isfinite(z)):
        raise ValueError(f"path must be finite (k, d), got shape {z.shape}")
    if not (max_speed > 0.0 and frame_rate > 0.0 and max_acceleration > 0.0):
        raise ValueError(
            f"max_speed, max_acceleration and frame_rate must be > 0: {max_speed}, "
            f"{max_acceleration}, {frame_rate}"
        )

    def keeps(x: np.ndarray) -> bool:
        return (
            peak_speed(x, frame_rate) <= max_speed
            and peak_acceleration(x, frame_rate) <= max_acceleration
        )

    if len(z) < 3 or keeps(z):
        return z
    dt = 1.0 / float(frame_rate)
    step = np.max(np.abs(np.diff(z, axis=0)), axis=1)  # rad, largest joint step per segment
    bend = np.zeros(len(z))  # rad, largest joint second difference per frame
    bend[1:-1] = np.max(np.abs(np.diff(z, 2, axis=0)), axis=1)
    bend = np.maximum(bend[:-1], bend[1:])  # per segment, of its two ends
    aim = RETIME_AIM
    for _ in range(attempts):
        # s per segment: its largest step at the aimed speed, its bend at the aimed acceleration
        tau = np.maximum.reduce(
            [
                np.full(len(step), dt),
                step / (aim * max_speed),
                np.sqrt(bend / (aim * max_acceleration)),
            ]
        )
        # a running maximum then a running mean over the same window: every segment keeps at
        # least its own time, and the time per segment (1 / path speed) changes smoothly
        pad = np.pad(tau, window, mode="edge")
        wide = np.lib.stride_tricks.sliding_window_view(pad, 2 * window + 1).max(axis=1)
        pad = np.pad(wide, window, mode="edge")
        tau = np.lib.stride_tricks.sliding_window_view(pad, 2 * window + 1).mean(axis=1)
        knots = np.concatenate([[0.0], np.cumsum(tau)])
        n = int(np.ceil(knots[-1] / dt - 1e-9))
        knots *= n * dt / knots[-1]  # stretched a little onto the frame grid
        out = CubicSpline(knots, z, axis=0, bc_type="clamped")(np.arange(n + 1) * dt)
        out[0], out[-1] = z[0], z[-1]
        if keeps(out):
            return out
        aim *= 0.9
    raise ValueError(
        f"could not re-time the path under {max_speed} rad/s and {max_acceleration} rad/s^2 "
        f"in {attempts} attempts (peak {peak_speed(out, frame_rate):.3g} rad/s, "
        f"{peak_acceleration(out, frame_rate):.3g} rad/s^2)"
    )
