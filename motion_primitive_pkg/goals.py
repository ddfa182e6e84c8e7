"""Task-space goals ("touch here") turned into goal postures for synthesis (beyond the paper).

A goal "put link ``frame_name`` at point ``p`` (world, m)" becomes a goal posture on a few
joints by damped least-squares inverse kinematics on the robot's Pinocchio model:

    dq = J^T (J J^T + lambda^2 I)^-1 (p - oMf.translation),   J = d(oMf.translation)/dq_arm

(position only, 3 rows), restricted to the chosen joints (the right arm by default),
starting from a given posture (the primitive's final mean posture) and with every iterate
clipped to the URDF's joint limits. The base is fixed at the scene's pelvis pose
(seated G1: pelvis at (0, 0, 0.4708) m, upright; ``config/sim_bridge.yaml`` scene.robot).

Pure Pinocchio/numpy: no rclpy import.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from primitive_wbc.robot import HAND_CONTACT_LINK, joint_limits, joint_names, load_pinocchio_model

logger = logging.getLogger(__name__)

#: Joints the "touch here" IK moves by default (G1's right arm).
RIGHT_ARM_JOINTS: tuple[str, ...] = (
    "right_shoulder_pitch_joint",
    "right_shoulder_roll_joint",
    "right_shoulder_yaw_joint",
    "right_elbow_joint",
    "right_wrist_roll_joint",
    "right_wrist_pitch_joint",
    "right_wrist_yaw_joint",
)

#: Seated pelvis pose of the default scene: position (m) and quaternion x, y, z, w.
SEATED_BASE_POSITION = (0.0, 0.0, 0.4708)
SEATED_BASE_QUATERNION = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class IKResult:
    """Outcome of :meth:`ReachIK.solve`.

    Attributes
    ----------
    joints : tuple of str
        Names of the joints the IK moved.
    positions : ndarray, shape (n,)
        Their goal angles, rad.
    posture : ndarray, shape (29,)
        The whole joint posture (Pinocchio joint order), rad.
    error_m : float
        Remaining distance between the link and the target point, m.
    iterations : int
    reached : bool
        ``error_m <= tol``.
    """

    joints: tuple[str, ...]
    positions: np.ndarray
    posture: np.ndarray
    error_m: float
    iterations: int
    reached: bool


class ReachIK:
    """Damped least-squares position IK of one link of G1 with a fixed (seated) base.

    Parameters
    ----------
    base_position : (3,) m
        Pelvis position in the world.
    base_quaternion : (4,) x, y, z, w
        Pelvis orientation in the world.
    model : pinocchio.Model, optional
        G1 with a free-flyer root (``primitive_wbc.robot.load_pinocchio_model()`` if None).
    """

    def __init__(
        self,
        base_position=SEATED_BASE_POSITION,
        base_quaternion=SEATED_BASE_QUATERNION,
        model=None,
    ) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = model if model is not None else load_pinocchio_model()
        self.data = self.model.createData()
        self.joint_names = joint_names(self.model)
        self.lower, self.upper, _ = joint_limits(self.model)
        self.base = np.concatenate([np.asarray(base_position, float), base_quaternion])
        if self.base.shape != (7,):
            raise ValueError("base pose must be a position (3) and a quaternion x, y, z, w (4)")

    def frame_position(self, posture: np.ndarray, frame_name: str = HAND_CONTACT_LINK):
        """World position (m) of ``frame_name`` for a joint posture (29,) in rad."""
        pin = self._pin
        fid = self._frame_id(frame_name)
        q = np.concatenate([self.base, posture])
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).translation.copy()

    def _frame_id(self, frame_name: str) -> int:
        if not self.model.existFrame(frame_name):
            raise ValueError(f"unknown link/frame {frame_name!r}")
        return self.model.getFrameId(frame_name)

    def solve(
        self,
        target: np.ndarray,
        start_posture: np.ndarray,
        frame_name: str = HAND_CONTACT_LINK,
        joints: tuple[str, ...] = RIGHT_ARM_JOINTS,
        damping: float = 1e-2,
        tol: float = 1e-3,
        max_iterations: int = 200,
        max_step: float = 0.2,
        null_gain: float = 0.1,
    ) -> IKResult:
        """Joint angles that put ``frame_name`` at ``target`` (world, m).

        Parameters
        ----------
        target : (3,) m
        start_posture : (29,) rad
            Initial guess (e.g. the primitive's final mean posture); joints outside
            ``joints`` keep these values.
        damping : float
            lambda of the damped least squares, m.
        tol : float
            Position tolerance, m.
        max_step : float
            Largest joint step per iteration, rad.
        null_gain : float
            Gain of the pull toward ``start_posture`` in the task's null space, per
            iteration.
        """
        pin = self._pin
        target = np.asarray(target, dtype=float)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"target must be a finite 3-vector, got {target}")
        unknown = [j for j in joints if j not in self.joint_names]
        if unknown:
            raise ValueError(f"unknown joints {unknown}")
        fid = self._frame_id(frame_name)
        idx = np.array([self.joint_names.index(j) for j in joints])
        posture = np.clip(np.asarray(start_posture, float).copy(), self.lower, self.upper)
        q = np.concatenate([self.base, posture])
        q0 = q[7:].copy()
        err = np.inf
        it = 0
        for it in range(1, max_iterations + 1):  # noqa: B007 (it is reported)
            pin.forwardKinematics(self.model, self.data, q)
            oMf = pin.updateFramePlacement(self.model, self.data, fid)
            e = target - oMf.translation
            err = float(np.linalg.norm(e))
            if err <= tol:
                break
            J6 = pin.computeFrameJacobian(
                self.model, self.data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            J = J6[:3, 6 + idx]  # v columns of the chosen joints
            J_pinv = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(3), np.eye(3))
            # Task step plus a pull toward the start posture in the task's null space, so
            # that the redundant arm stays near the primitive's posture.
            pull = null_gain * (q0[idx] - q[7 + idx])
            dq = J_pinv @ e + (np.eye(len(idx)) - J_pinv @ J) @ pull
            scale = np.max(np.abs(dq)) / max_step
            if scale > 1.0:
                dq /= scale
            q[7 + idx] = np.clip(q[7 + idx] + dq, self.lower[idx], self.upper[idx])
        else:
            pin.forwardKinematics(self.model, self.data, q)
            oMf = pin.updateFramePlacement(self.model, self.data, fid)
            err = float(np.linalg.norm(target - oMf.translation))
        posture = q[7:].copy()
        return IKResult(
            joints=tuple(joints),
            positions=posture[idx].copy(),
            posture=posture,
            error_m=err,
            iterations=it,
            reached=err <= tol,
        )


# ---------------------------------------------------------------------- request goals
@dataclass(frozen=True)
class GoalSpec:
    """One goal as a request states it (the fields of ``primitive_wbc_interfaces/Goal``).

    Either ``joint_names`` + ``positions`` (a goal posture on those joints, rad) or
    ``link`` + ``point`` (put that link at a world point, m; "touch here").
    ``frame`` is the frame index in the synthesized motion, -1 the last.
    """

    frame: int = -1
    joint_names: tuple[str, ...] = ()
    positions: tuple[float, ...] = ()
    link: str = ""
    point: tuple[float, float, float] | None = None


def arm_joints_for(link: str) -> tuple[str, ...]:
    """The arm joints IK moves to place ``link``: the right arm for ``right_*`` links, the
    left arm for ``left_*`` links."""
    if link.startswith("right_"):
        return RIGHT_ARM_JOINTS
    if link.startswith("left_"):
        return tuple(j.replace("right_", "left_", 1) for j in RIGHT_ARM_JOINTS)
    raise ValueError(f"no arm to move for link {link!r} (expected a right_* or left_* link)")


class GoalResolver:
    """Validate request goals and turn them into synthesis ``PostureGoal``s.

    Parameters
    ----------
    joint_names : list of str
        The primitive's joints (its order).
    lower, upper : ndarray (len(joint_names),)
        Joint position limits, rad.
    ik : ReachIK or None
        For task-space goals; None rejects them.
    ik_tolerance : float
        Largest IK residual accepted for a task-space goal, m.
    """

    def __init__(
        self,
        joint_names: list[str],
        lower: np.ndarray,
        upper: np.ndarray,
        ik: ReachIK | None = None,
        ik_tolerance: float = 0.02,
    ) -> None:
        self.joint_names = list(joint_names)
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.ik = ik
        self.ik_tolerance = float(ik_tolerance)

    def resolve(self, specs, n_frames: int, start_postures: np.ndarray):
        """Goal specs -> list of PostureGoal (frames made non-negative).

        Parameters
        ----------
        specs : sequence of GoalSpec
        n_frames : int
            l, frames of the motion.
        start_postures : ndarray (l, d), rad
            Initial guesses for task-space IK at each frame (e.g. the primitive's means
            laid out over the duration), in the primitive's joint order.

        Raises
        ------
        ValueError
            With a message naming the goal and what is wrong with it.
        """
        from motion_primitive_pkg.synthesis import PostureGoal

        goals = []
        for k, spec in enumerate(specs):
            where = f"goal {k}"
            frame = int(spec.frame)
            if not -n_frames <= frame < n_frames:
                raise ValueError(
                    f"{where}: frame {frame} out of range for {n_frames} frames "
                    f"(valid: 0..{n_frames - 1}, or -1 for the last)"
                )
            t = frame % n_frames
            has_joints = len(spec.joint_names) > 0 or len(spec.positions) > 0
            has_link = bool(spec.link)
            if has_joints and has_link:
                raise ValueError(f"{where}: give either joint_names/positions or link/point")
            if not has_joints and not has_link:
                raise ValueError(f"{where}: empty (no joint_names/positions, no link)")
            if has_joints:
                names, pos = self._posture_goal(where, spec)
            else:
                names, pos = self._task_goal(where, spec, start_postures[t])
            idx = tuple(self.joint_names.index(n) for n in names)
            goals.append(PostureGoal(t, idx, tuple(float(p) for p in pos)))
        return goals

    def _posture_goal(self, where: str, spec: GoalSpec):
        names = list(spec.joint_names)
        pos = np.asarray(spec.positions, dtype=float)
        if len(names) != len(pos):
            raise ValueError(f"{where}: {len(names)} joint names but {len(pos)} positions")
        unknown = [n for n in names if n not in self.joint_names]
        if unknown:
            raise ValueError(f"{where}: unknown joints {unknown}")
        if len(set(names)) != len(names):
            raise ValueError(f"{where}: a joint is named twice")
        if not np.all(np.isfinite(pos)):
            raise ValueError(f"{where}: positions must be finite, got {pos.tolist()}")
        for n, p in zip(names, pos, strict=True):
            j = self.joint_names.index(n)
            if not self.lower[j] <= p <= self.upper[j]:
                raise ValueError(
                    f"{where}: {n} = {p:.4g} rad outside its limits "
                    f"[{self.lower[j]:.4g}, {self.upper[j]:.4g}]"
                )
        return names, pos

    def _task_goal(self, where: str, spec: GoalSpec, start: np.ndarray):
        if self.ik is None:
            raise ValueError(f"{where}: task-space goals are not available (no IK model)")
        point = np.asarray(spec.point if spec.point is not None else (np.nan,) * 3, float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"{where}: point must be finite, got {point.tolist()}")
        if not self.ik.model.existFrame(spec.link):
            raise ValueError(f"{where}: unknown link {spec.link!r}")
        joints = arm_joints_for(spec.link)
        missing = [j for j in joints if j not in self.joint_names]
        if missing:
            raise ValueError(f"{where}: the primitive lacks the joints {missing}")
        # The IK model's joint order -> the primitive's order and back.
        order = [self.ik.joint_names.index(n) for n in self.joint_names]
        start_full = np.zeros(len(self.ik.joint_names))
        start_full[order] = start
        res = self.ik.solve(point, start_full, frame_name=spec.link, joints=joints)
        if res.error_m > self.ik_tolerance:
            raise ValueError(
                f"{where}: {spec.link} cannot reach {point.round(3).tolist()} m "
                f"(closest {res.error_m * 100:.1f} cm away, tolerance "
                f"{self.ik_tolerance * 100:.1f} cm)"
            )
        return list(res.joints), res.positions

    def check_reached(
        self, specs, goals, z: np.ndarray, joint_tolerance: float
    ) -> tuple[str | None, float]:
        """Did the synthesized motion meet the request's goals?

        Parameters
        ----------
        specs : sequence of GoalSpec
            The request's goals (as given to :meth:`resolve`).
        goals : list of PostureGoal
            :meth:`resolve`'s answer for ``specs`` (same order).
        z : ndarray (l, d), rad
            The synthesized motion, in the primitive's joint order.
        joint_tolerance : float
            Largest error of a goal posture entry, rad.

        Returns
        -------
        message : str or None
            The first missed goal, with its measured error and the tolerance (None: all met).
            A posture goal is met when each of its joints is within ``joint_tolerance``; a
            task-space goal when its link is within ``ik_tolerance`` (m) of its point.
        worst : float
            Largest joint error over all goal entries, rad.
        """
        worst = 0.0
        message = None
        for k, (spec, goal) in enumerate(zip(specs, goals, strict=True)):
            err = np.abs(z[goal.frame, list(goal.joints)] - np.asarray(goal.positions))
            worst = max(worst, float(err.max()) if err.size else 0.0)
            if message is not None:
                continue
            if spec.link:
                order = [self.ik.joint_names.index(n) for n in self.joint_names]
                posture = np.zeros(len(self.ik.joint_names))
                posture[order] = z[goal.frame]
                miss = float(
                    np.linalg.norm(self.ik.frame_position(posture, spec.link) - spec.point)
                )
                if miss > self.ik_tolerance:
                    message = (
                        f"goal {k} missed: {spec.link} ends {miss * 100:.1f} cm from "
                        f"{np.round(spec.point, 3).tolist()} m (tolerance "
                        f"{self.ik_tolerance * 100:.1f} cm)"
                    )
            elif err.size and err.max() > joint_tolerance:
                j = int(np.argmax(err))
                message = (
                    f"goal {k} missed: {self.joint_names[goal.joints[j]]} ends {err[j]:.3g} rad "
                    f"from its goal at frame {goal.frame} (tolerance {joint_tolerance:g} rad)"
                )
        return message, worst
