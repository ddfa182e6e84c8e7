"""Joint reference sampled at the control rate from a trajectory given at any rate.

A trajectory (``trajectory_msgs/JointTrajectory``-like: knot times, joint names, positions and
optionally velocities and accelerations) is interpolated per segment by the quintic Hermite
polynomial that matches position, velocity and acceleration at both knots. Where velocities
(accelerations) are not given they are estimated at each interior knot by the central
difference of the neighbouring knots' positions (velocities), and set to zero at both ends.
The result is C2 (position, velocity and acceleration continuous, including where the
trajectory starts and ends from rest), so sampling it injects no jerk impulse: jerk is bounded
on every segment. Before the trajectory starts and after it ends the reference holds the
first and the last knot at rest.

This is the q_s, q_dot_s, q_ddot_s of Eq. 34 (the paper finite-differences the synthesized
frames instead, which turns a 30 Hz trajectory into acceleration spikes at 1 kHz).

Pure Python: no rclpy import.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _estimate_derivative(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Central-difference derivative at each knot, zero at both ends. x: (K, n)."""
    dx = np.zeros_like(x)
    if len(t) > 2:
        dx[1:-1] = (x[2:] - x[:-2]) / (t[2:] - t[:-2])[:, None]
    return dx


class QuinticTrajectory:
    """Piecewise quintic Hermite interpolation of a multi-joint trajectory.

    Parameters
    ----------
    times : array_like, shape (K,)
        Knot times, s, strictly increasing (relative to the trajectory's start).
    positions : array_like, shape (K, n)
        Joint positions at the knots, rad.
    velocities, accelerations : array_like, shape (K, n), optional
        Joint rates (rad/s) and accelerations (rad/s^2) at the knots; estimated if omitted.
    names : sequence of str, optional
        Joint names of the n columns.
    """

    def __init__(
        self,
        times: Sequence[float] | np.ndarray,
        positions: np.ndarray,
        velocities: np.ndarray | None = None,
        accelerations: np.ndarray | None = None,
        names: Sequence[str] | None = None,
    ) -> None:
        t = np.asarray(times, dtype=float).reshape(-1)
        p = np.asarray(positions, dtype=float)
        if p.ndim == 1:
            p = p[:, None]
        if p.shape[0] != t.shape[0] or t.shape[0] < 1:
            raise ValueError(f"times {t.shape} and positions {p.shape} disagree")
        if np.any(np.diff(t) <= 0):
            raise ValueError("trajectory times must be strictly increasing")
        if not np.all(np.isfinite(p)):
            raise ValueError("trajectory positions must be finite")
        v = _estimate_derivative(t, p) if velocities is None else np.asarray(velocities, float)
        a = _estimate_derivative(t, v) if accelerations is None else np.asarray(accelerations)
        if v.shape != p.shape or a.shape != p.shape:
            raise ValueError("velocities/accelerations must have the shape of positions")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
            raise ValueError("trajectory velocities and accelerations must be finite")
        self.names = list(names) if names is not None else [f"j{i}" for i in range(p.shape[1])]
        if len(self.names) != p.shape[1]:
            raise ValueError("names and position columns disagree")
        self.times = t
        #: the knots (K, n): rad, rad/s, rad/s^2 (what a JointTrajectory message carries)
        self.positions, self.velocities, self.accelerations = p, v, a
        self.n = p.shape[1]
        self._p0, self._p1 = p[0].copy(), p[-1].copy()
        # Coefficients c[k, i, :] of x(s) = sum_i c_i s^i on segment k, s = t - t_k.
        K = len(t) - 1
        self._c = np.zeros((max(K, 1), 6, self.n))
        for k in range(K):
            T = t[k + 1] - t[k]
            x0, v0, a0 = p[k], v[k], a[k]
            x1, v1, a1 = p[k + 1], v[k + 1], a[k + 1]
            c = self._c[k]
            c[0], c[1], c[2] = x0, v0, 0.5 * a0
            d = x1 - x0 - v0 * T - 0.5 * a0 * T**2
            dv = v1 - v0 - a0 * T
            da = a1 - a0
            c[3] = (10 * d - 4 * dv * T + 0.5 * da * T**2) / T**3
            c[4] = (-15 * d + 7 * dv * T - da * T**2) / T**4
            c[5] = (6 * d - 3 * dv * T + 0.5 * da * T**2) / T**5
        self._seg = 0

    @property
    def duration(self) -> float:
        """Time of the last knot, s."""
        return float(self.times[-1])

    def sample(
        self, t: float, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Write position, velocity and acceleration at time ``t`` (s) into pos, vel, acc (n,)."""
        times = self.times
        if t <= times[0] or len(times) == 1:
            pos[:] = self._p0 if t <= times[0] else self._p1
            vel[:] = 0.0
            acc[:] = 0.0
            return pos, vel, acc
        if t >= times[-1]:
            pos[:] = self._p1
            vel[:] = 0.0
            acc[:] = 0.0
            return pos, vel, acc
        k = self._seg
        if not times[k] <= t < times[k + 1]:
            k = int(np.searchsorted(times, t, side="right")) - 1
            self._seg = k
        s = t - times[k]
        c = self._c[k]
        pos[:] = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        vel[:] = c[1] + s * (2 * c[2] + s * (3 * c[3] + s * (4 * c[4] + s * 5 * c[5])))
        acc[:] = 2 * c[2] + s * (6 * c[3] + s * (12 * c[4] + s * 20 * c[5]))
        return pos, vel, acc


def min_jerk_trajectory(
    q_start: np.ndarray, q_goal: np.ndarray, duration: float, names: Sequence[str] | None = None
) -> QuinticTrajectory:
    """Rest-to-rest minimum-jerk move from ``q_start`` to ``q_goal`` (rad) in ``duration`` s."""
    if duration <= 0:
        raise ValueError("duration must be > 0")
    p = np.vstack([np.asarray(q_start, float), np.asarray(q_goal, float)])
    z = np.zeros_like(p)
    return QuinticTrajectory([0.0, duration], p, z, z, names=names)


class JointReference:
    """The reference of Eq. 34 for all 29 joints: a hold posture overlaid by a trajectory.

    Joints the trajectory does not name keep the hold posture. A trajectory whose first knot
    is after its start gets the current reference prepended at time 0, so it always begins
    where the reference is.

    Parameters
    ----------
    joint_names : sequence of str
        The 29 joint names in Pinocchio order.
    hold : ndarray, shape (29,)
        Initial hold posture, rad.
    out : ndarray, shape (3, 29), optional
        Where the samples go (rows qs, vs, as_; may be a strided view, e.g. of the caller's
        reference vectors): no copy per tick. By default an internal buffer.
    """

    def __init__(
        self, joint_names: Sequence[str], hold: np.ndarray, out: np.ndarray | None = None
    ) -> None:
        self.joint_names = list(joint_names)
        self.na = len(self.joint_names)
        self.hold = np.array(hold, dtype=float).copy()
        # rows: qs, vs, as_ (one buffer: a sample is one matrix product into it)
        self._qva = np.zeros((3, self.na)) if out is None else out
        if self._qva.shape != (3, self.na):
            raise ValueError(f"out must have shape (3, {self.na})")
        self._qva[1:] = 0.0
        self.qs, self.vs, self.as_ = self._qva
        self.qs[:] = self.hold
        self.trajectory: QuinticTrajectory | None = None
        self.start_time = 0.0
        # The trajectory over all 29 joints: per segment k, x(s) = sum_i c[k, i] s^i with the
        # hold posture (constant) for the joints it does not name; the rest postures before
        # its start and after its end.
        self._c = np.zeros((0, 6, self.na))
        self._q_first = self.hold.copy()
        self._q_last = self.hold.copy()
        self._basis = np.zeros((3, 6))  # d^r/ds^r of [1, s, .., s^5], r = 0, 1, 2
        self._basis[0, 0] = 1.0
        self._basis[1, 1] = 1.0
        self._basis[2, 2] = 2.0
        self._seg = 0

    def set_hold(self, hold: np.ndarray) -> None:
        """Hold ``hold`` (rad) and drop any trajectory."""
        self.hold[:] = hold
        self.qs[:] = hold
        self.vs[:] = 0.0
        self.as_[:] = 0.0
        self.trajectory = None

    def set_trajectory(self, trajectory: QuinticTrajectory, start_time: float) -> None:
        """Track ``trajectory`` from ``start_time`` (s, controller clock)."""
        lookup = {n: i for i, n in enumerate(self.joint_names)}
        unknown = [n for n in trajectory.names if n not in lookup]
        if unknown:
            raise ValueError(f"trajectory names unknown joints: {unknown}")
        idx = np.array([lookup[n] for n in trajectory.names], dtype=int)
        if trajectory.times[0] > 0.0:
            p = np.zeros((1, trajectory.n))
            cur = self.qs[idx]
            p[0] = cur
            # Rebuild with the current reference at t = 0 (knots only: derivatives estimated).
            knots_t = np.concatenate([[0.0], trajectory.times])
            knots_p = np.vstack([p, self._knots(trajectory)])
            trajectory = QuinticTrajectory(knots_t, knots_p, names=trajectory.names)
        # Joints the trajectory leaves out hold where the reference is now.
        self.hold[:] = self.qs
        self.trajectory = trajectory
        self.start_time = float(start_time)
        c = np.zeros((len(trajectory._c), 6, self.na))
        c[:, 0, :] = self.hold
        c[:, :, idx] = trajectory._c
        self._c = c
        self._q_first = self.hold.copy()
        self._q_first[idx] = trajectory._p0
        self._q_last = self.hold.copy()
        self._q_last[idx] = trajectory._p1
        self._seg = 0

    @staticmethod
    def _knots(trajectory: QuinticTrajectory) -> np.ndarray:
        out = np.zeros((len(trajectory.times), trajectory.n))
        buf_v, buf_a = np.zeros(trajectory.n), np.zeros(trajectory.n)
        for k, tk in enumerate(trajectory.times):
            trajectory.sample(float(tk), out[k], buf_v, buf_a)
        return out

    def progress(self, t: float) -> float:
        """Time into the trajectory, s (negative while none or before its start)."""
        if self.trajectory is None:
            return -1.0
        return t - self.start_time

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reference (qs, vs, as) of the 29 joints at controller time ``t`` (s).

        The arrays are internal buffers (rows of one array), valid until the next call.
        """
        traj = self.trajectory
        if traj is None:
            return self.qs, self.vs, self.as_
        times = traj.times
        tt = t - self.start_time
        if tt <= times[0] or tt >= times[-1] or len(times) == 1:
            # at rest on the first (last) knot, as QuinticTrajectory.sample
            self.qs[:] = self._q_first if tt <= times[0] else self._q_last
            self.vs[:] = 0.0
            self.as_[:] = 0.0
            return self.qs, self.vs, self.as_
        k = self._seg
        if not times[k] <= tt < times[k + 1]:
            k = int(np.searchsorted(times, tt, side="right")) - 1
            self._seg = k
        s = tt - times[k]
        s2 = s * s
        s3 = s2 * s
        B = self._basis
        B[0, 1:] = (s, s2, s3, s2 * s2, s3 * s2)
        B[1, 2:] = (2.0 * s, 3.0 * s2, 4.0 * s3, 5.0 * s2 * s2)
        B[2, 3:] = (6.0 * s, 12.0 * s2, 20.0 * s3)
        np.matmul(B, self._c[k], out=self._qva)
        return self.qs, self.vs, self.as_
