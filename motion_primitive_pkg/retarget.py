"""Retargeting human keypoint trajectories to G1 by inverse kinematics (Pinocchio).

The paper converted its mocap "to angles of all the joints in the humanoid robot by
inverse kinematic computation"; this module does that for :class:`~.mocap.HumanMotion`.

Targets (body-size scaling)
---------------------------
Human and robot differ in proportions, so the human keypoints are not targets as they
are. A *scaled skeleton* is built frame by frame:

- Root and trunk: the robot pelvis and torso get **orientation** targets equal to the
  human pelvis and torso frames (x forward, y left, z up; both skeletons stand upright
  with these frames aligned). The hip centre follows the human's scaled by
  ``leg_scale = robot leg length / human leg length`` about the ground (whole-body mode
  only; see :meth:`Retargeter._scaled_skeleton`).
- Shoulders and hips are fixed points of the robot's torso and pelvis: their targets are
  the robot's own offsets (at the neutral configuration) placed by the trunk targets.
- Limbs: each distal segment (shoulder -> elbow -> wrist, hip -> knee -> ankle) keeps
  the **direction** of the human segment and takes the **robot's length**
  (:func:`robot_segment_lengths`).

Modes
-----
- :meth:`Retargeter.whole_body`: floating base free, all 29 joints (e.g. walking).
- :meth:`Retargeter.seated_reach`: the paper's experiment is seated (PAPER.md section 4).
  The base stays at the seated pelvis pose, the legs at
  :data:`primitive_wbc.robot.SEATED_POSTURE`, the waist is regularised towards its seated
  value; only the arm keypoints move, taken relative to the human's torso frame.
  Per bout, a rotation about the shoulder (:class:`ReachAlignment`) takes the human's
  end-of-bout shoulder -> wrist direction onto the robot's at
  :meth:`Retargeter.wall_posture` (fingertip on the wall at x = ``WALL_X``), and a gain
  scales the reaching arm's targets so the bout ends there; the other arm's mean
  direction is rotated onto its seated rest direction. This is where human reach is
  mapped to robot reach: a climber's reach goes from hold to hold, the robot's from its
  lap to the wall. Everything else (timing, the path, elbow bend, the spread between
  bouts) is the human's.

Solver
------
Per frame, damped Gauss-Newton on weighted position (m), orientation (rad) and posture
(rad) residuals, warm-started from the previous frame's solution; after every step the
joints are clamped to the URDF limits, so every output respects them. The residual
keypoint error (m) is reported per frame and keypoint.

Pure numpy / Pinocchio: no rclpy import.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from primitive_wbc import robot

from .mocap import KEYPOINT_PARENT, KP, HumanMotion, torso_frames

logger = logging.getLogger(__name__)

#: G1 frame of each human keypoint; "neck" is a frame added to the torso at the midpoint
#: of the shoulders (``NECK_FRAME``).
NECK_FRAME = "neck_keypoint"
ROBOT_FRAME: dict[str, str] = {
    "pelvis": "pelvis",
    "chest": "torso_link",
    "neck": NECK_FRAME,
    "right_shoulder": "right_shoulder_roll_link",
    "right_elbow": "right_elbow_link",
    "right_wrist": "right_wrist_pitch_link",
    "left_shoulder": "left_shoulder_roll_link",
    "left_elbow": "left_elbow_link",
    "left_wrist": "left_wrist_pitch_link",
    "right_hip": "right_hip_roll_link",
    "right_knee": "right_knee_link",
    "right_ankle": "right_ankle_roll_link",
    "left_hip": "left_hip_roll_link",
    "left_knee": "left_knee_link",
    "left_ankle": "left_ankle_roll_link",
}
#: Limb segments whose human direction is kept (child keypoints).
LIMB_CHILDREN: tuple[str, ...] = (
    "right_elbow",
    "right_wrist",
    "left_elbow",
    "left_wrist",
    "right_knee",
    "right_ankle",
    "left_knee",
    "left_ankle",
)
#: Pelvis pose of the seated scene (m; upright), FACTS.md: 2 mm above the seat.
SEATED_BASE_POSITION = (0.0, 0.0, 0.4708)
#: Height of G1's ``*_ankle_roll_link`` origin above its sole plane (m), FACTS.md.
ROBOT_ANKLE_HEIGHT = 0.035
#: Front face of the scene's wall, x in the world (m), FACTS.md.
WALL_X = 0.63
#: Seated reaches end with the fingertip sphere this far into the wall (m); negative: short
#: of it. The touch primitive is the reach to a pre-contact posture 2 cm before the wall:
#: the contact itself is made by the guarded approach that primitive_server appends to a
#: touch goal with a surface normal (motion_primitive_pkg.approach), at a controlled speed.
WALL_PRESS_DEPTH = -0.02


@dataclass(frozen=True)
class IKWeights:
    """Weights of the IK residuals (position residuals in m, angles in rad)."""

    position: float = 1.0
    #: Distal keypoints (wrists, ankles) weigh more: they carry the task.
    distal: float = 2.0
    orientation: float = 0.3
    #: Regularisation towards the reference posture (rad^-1 scale).
    posture: float = 0.02
    #: The waist towards its seated value in the seated mode.
    waist_seated: float = 0.3
    #: Temporal regularisation towards the previous frame's solution: with a straight
    #: elbow or knee the limb's yaw joint barely moves any keypoint, and without this
    #: term it would swing freely from frame to frame.
    smooth: float = 0.1
    #: Levenberg damping of the Gauss-Newton step.
    damping: float = 1e-4


@dataclass
class RetargetResult:
    """A retargeted motion.

    Attributes
    ----------
    name : str
        Clip name.
    q : ndarray, shape (T, nq)
        Pinocchio configurations (base position m, base quaternion x,y,z,w, joints rad).
    fps : float
        Frame rate (frames/s).
    joint_names : list of str
        Names of ``q[:, 7:]`` (29, Pinocchio order).
    residual_m : ndarray, shape (T, K)
        Distance (m) between each targeted robot keypoint and its target (NaN where the
        keypoint has no target in this mode).
    mode : str
        ``"whole_body"`` or ``"seated_reach_right"`` / ``"seated_reach_left"``.
    meta : dict
        Provenance: source clip meta, scaling, alignment.
    """

    name: str
    q: np.ndarray
    fps: float
    joint_names: list[str]
    residual_m: np.ndarray
    mode: str
    meta: dict = field(default_factory=dict)

    @property
    def joints(self) -> np.ndarray:
        """Joint angles (T, 29), rad."""
        return self.q[:, 7:]

    def residual_summary(self) -> dict[str, float]:
        """Mean and max residual keypoint error over targeted keypoints and frames (m)."""
        r = self.residual_m[~np.isnan(self.residual_m)]
        return {"mean_m": float(r.mean()), "max_m": float(r.max())}


@dataclass(frozen=True)
class ReachAlignment:
    """Rotations (3, 3), in the robot torso frame, applied to the human's arm segment
    directions (human torso frame) in :meth:`Retargeter.seated_reach`.

    ``reach`` is for the reaching arm, ``other`` for the other arm; ``gain`` (>= 1 when
    the human ends with a bent elbow) scales the reaching arm's targets about the shoulder
    so that the bout ends at the wall (see :meth:`Retargeter.reach_alignments`).
    """

    reach: np.ndarray
    other: np.ndarray
    gain: float = 1.0


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation (3, 3) taking direction ``a`` onto direction ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        raise ValueError("opposite directions: rotation is ambiguous")
    return pin.exp3(axis / s * np.arctan2(s, c))


def human_pelvis_frames(positions: np.ndarray) -> np.ndarray:
    """Rotation (T, 3, 3) of the human pelvis: y right hip -> left hip, z pelvis -> chest
    made orthogonal to y, x = y x z (forward). Columns are the axes in world."""
    y = positions[:, KP["left_hip"]] - positions[:, KP["right_hip"]]
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    z = positions[:, KP["chest"]] - positions[:, KP["pelvis"]]
    z -= np.sum(z * y, axis=1, keepdims=True) * y
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


def _arm_directions(motion: HumanMotion, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (T, 3) of the upper arm and forearm in the human torso frame."""
    R = torso_frames(motion.positions)
    out = []
    for parent, child in (
        (f"{side}_shoulder", f"{side}_elbow"),
        (f"{side}_elbow", f"{side}_wrist"),
    ):
        d = motion.keypoint(child) - motion.keypoint(parent)
        d = np.einsum("tji,tj->ti", R, d)
        out.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    return out[0], out[1]


class Retargeter:
    """IK retargeting onto G1. Model and data are built once; reuse the instance.

    Parameters
    ----------
    weights : IKWeights, optional
    iterations : int
        Gauss-Newton steps per frame (warm-started from the previous frame).
    """

    def __init__(self, weights: IKWeights | None = None, iterations: int = 4) -> None:
        self.model = robot.load_pinocchio_model()
        torso = self.model.getFrameId("torso_link")
        self._add_neck_frame(torso)
        self.data = self.model.createData()
        self.weights = weights or IKWeights()
        self.iterations = int(iterations)
        self.joint_names = robot.joint_names(self.model)
        self.lower, self.upper, _ = robot.joint_limits(self.model)
        self.frame_ids = {k: self.model.getFrameId(f) for k, f in ROBOT_FRAME.items()}
        self.q_neutral = pin.neutral(self.model)
        self.q_seated = self.seated_configuration()
        self.lengths = robot_segment_lengths(self)
        pin.framesForwardKinematics(self.model, self.data, self.q_neutral)
        oMp = self.data.oMf[self.frame_ids["pelvis"]]
        oMt = self.data.oMf[self.frame_ids["chest"]]
        #: Neutral offsets (m) of hips in the pelvis frame and shoulders in the torso frame.
        self.offset_in_pelvis = {
            k: oMp.actInv(self.data.oMf[self.frame_ids[k]].translation)
            for k in ("right_hip", "left_hip", "chest")
        }
        self.offset_in_torso = {
            k: oMt.actInv(self.data.oMf[self.frame_ids[k]].translation)
            for k in ("right_shoulder", "left_shoulder", "neck")
        }

    # ---------------------------------------------------------------- model helpers
    def _add_neck_frame(self, torso_frame: int) -> None:
        m = self.model
        d = m.createData()
        q = pin.neutral(m)
        pin.framesForwardKinematics(m, d, q)
        mid = 0.5 * (
            d.oMf[m.getFrameId("right_shoulder_pitch_link")].translation
            + d.oMf[m.getFrameId("left_shoulder_pitch_link")].translation
        )
        f = m.frames[torso_frame]
        oMj = d.oMi[f.parentJoint]
        placement = pin.SE3(np.eye(3), oMj.actInv(mid))
        m.addFrame(pin.Frame(NECK_FRAME, f.parentJoint, torso_frame, placement, pin.OP_FRAME))

    def seated_configuration(self, arm_posture: dict[str, float] | None = None) -> np.ndarray:
        """q (nq,) of the seated scene: pelvis at :data:`SEATED_BASE_POSITION`, upright,
        joints at ``SEATED_POSTURE`` updated by ``arm_posture``."""
        q = pin.neutral(self.model)
        q[:3] = SEATED_BASE_POSITION
        posture = dict(robot.SEATED_POSTURE)
        posture.update(arm_posture or {})
        q[7:] = robot.posture_vector(self.joint_names, posture)
        return q

    def keypoint_positions(self, q: np.ndarray) -> np.ndarray:
        """Robot keypoints (K, 3), m, world, at configuration q, order of ``KEYPOINTS``."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[self.frame_ids[k]].translation for k in KP])

    def frame_position(self, q: np.ndarray, frame: str) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.model.getFrameId(frame)].translation.copy()

    def _torso_rotation(self, q: np.ndarray) -> np.ndarray:
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.frame_ids["chest"]].rotation.copy()

    # ---------------------------------------------------------------- IK core
    def _solve(
        self,
        pos_targets: np.ndarray,
        pos_weights: np.ndarray,
        rot_targets: dict[str, np.ndarray],
        q_init: np.ndarray,  # warm start, also the previous frame for ``smooth``
        q_ref: np.ndarray,
        ref_weights: np.ndarray,
        free_v: np.ndarray,
        smooth: bool = True,
    ) -> tuple[np.ndarray, np.ndarray]:
        """IK for one frame.

        pos_targets (K, 3) m (rows with zero weight ignored), pos_weights (K,),
        rot_targets {keypoint: R (3, 3)}, q_ref (nq,) with ref_weights (nv,) over v,
        free_v (nv,) bool mask of the velocity coordinates allowed to move; ``smooth``
        adds the temporal term towards ``q_init`` (off for a sequence's first frame).
        Returns q (nq,) and the residual distances (K,) m (NaN where not targeted).
        """
        m, d, w = self.model, self.data, self.weights
        active = np.flatnonzero(pos_weights > 0)
        cols = np.flatnonzero(free_v)
        q_prev = q_init
        q = q_init.copy()
        for _ in range(self.iterations):
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            rows, errs = [], []
            for k in active:
                fid = self.frame_ids[_KEYS[k]]
                J = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)[:3, cols]
                rows.append(pos_weights[k] * J)
                errs.append(pos_weights[k] * (pos_targets[k] - d.oMf[fid].translation))
            for key, R_des in rot_targets.items():
                fid = self.frame_ids[key]
                M = d.oMf[fid].rotation.T @ R_des
                e = pin.log3(M)  # rotation error in the local frame, rad
                # R -> R exp(w): log3(exp(-w) M) = e - Jlog3(M) M^T w to first order
                J = pin.getFrameJacobian(m, d, fid, pin.LOCAL)[3:, cols]
                rows.append(w.orientation * (pin.Jlog3(M) @ M.T @ J))
                errs.append(w.orientation * e)
            dq_ref = pin.difference(m, q, q_ref)[cols]
            rw = ref_weights[cols]
            A = np.vstack(rows)
            b = np.concatenate(errs)
            dq_prev = pin.difference(m, q, q_prev)[cols]
            sw = np.full(len(cols), w.smooth**2 if smooth else 0.0)
            sw[cols < 6] = 0.0  # the base is free to move
            H = A.T @ A + np.diag(rw**2 + sw + w.damping)
            g = A.T @ b + rw**2 * dq_ref + sw * dq_prev
            dv = np.zeros(m.nv)
            dv[cols] = np.linalg.solve(H, g)
            q = pin.integrate(m, q, dv)
            q[7:] = np.clip(q[7:], self.lower, self.upper)
        pin.framesForwardKinematics(m, d, q)
        res = np.full(len(_KEYS), np.nan)
        for k in active:
            res[k] = np.linalg.norm(pos_targets[k] - d.oMf[self.frame_ids[_KEYS[k]]].translation)
        return q, res

    # ---------------------------------------------------------------- whole body
    def whole_body(self, motion: HumanMotion) -> RetargetResult:
        """Retarget a whole-body motion (floating base free, all joints).

        Feet contacts are not enforced (no ground constraint): the ankles follow the
        scaled skeleton, so a foot may float or sink by the residual error.
        """
        P = motion.positions
        R_pelvis = human_pelvis_frames(P)
        R_torso = torso_frames(P)
        leg_h = (
            np.mean([np.median(motion.segment_lengths()[k]) for k in ("right_knee", "right_ankle")])
            * 2
        )
        leg_scale = (self.lengths["right_knee"] + self.lengths["right_ankle"]) / leg_h
        # Ground level of the human: the lowest ankle keypoint of the clip (m).
        ankles = P[:, [KP["right_ankle"], KP["left_ankle"]], 2]
        ground = (float(ankles.min()), ROBOT_ANKLE_HEIGHT)
        w = self.weights
        T = motion.n_frames
        pos_w = np.full(len(_KEYS), w.position)
        for k in ("right_wrist", "left_wrist", "right_ankle", "left_ankle"):
            pos_w[KP[k]] = w.distal
        pos_w[KP["neck"]] = 0.0  # the torso orientation target covers it
        ref_w = np.full(self.model.nv, w.posture)
        ref_w[:6] = 0.0
        free = np.ones(self.model.nv, dtype=bool)
        q = self.q_neutral.copy()
        q_ref = self.q_neutral.copy()
        qs = np.empty((T, self.model.nq))
        res = np.empty((T, len(_KEYS)))
        for t in range(T):
            tgt = self._scaled_skeleton(P[t], R_pelvis[t], R_torso[t], leg_scale, ground)
            if t == 0:
                q[:3] = tgt[KP["pelvis"]]
                q[3:7] = pin.Quaternion(R_pelvis[t]).coeffs()
            rots = {"pelvis": R_pelvis[t], "chest": R_torso[t]}
            iters = self.iterations
            if t == 0:
                self.iterations = 4 * iters  # cold start
            q, res[t] = self._solve(tgt, pos_w, rots, q, q_ref, ref_w, free, smooth=t > 0)
            self.iterations = iters
            q_ref[:7] = q[:7]
            qs[t] = q
        return RetargetResult(
            name=motion.name,
            q=qs,
            fps=motion.fps,
            joint_names=list(self.joint_names),
            residual_m=res,
            mode="whole_body",
            meta={**motion.meta, "source": motion.source, "leg_scale": float(leg_scale)},
        )

    def _scaled_skeleton(
        self,
        P: np.ndarray,
        R_pelvis: np.ndarray,
        R_torso: np.ndarray,
        leg_scale: float,
        ground: tuple[float, float],
    ) -> np.ndarray:
        """Targets (K, 3), m, of the scaled skeleton for one human frame P (K, 3).

        The hip centre (midpoint of the hip keypoints) is placed at the human's, scaled by
        ``leg_scale`` about the ground: its height above the human's ankle level
        ``ground[0]`` becomes the height above the robot's ankle level ``ground[1]``
        (G1's hips sit 0.13 m below its pelvis frame, a human's at the pelvis height, so
        scaling the pelvis itself would sink the feet).
        """
        tgt = np.zeros((len(_KEYS), 3))
        hip_h = 0.5 * (P[KP["right_hip"]] + P[KP["left_hip"]])
        hip_r = leg_scale * (hip_h - np.array([0.0, 0.0, ground[0]]))
        hip_r[2] += ground[1]
        hip_offset = 0.5 * (self.offset_in_pelvis["right_hip"] + self.offset_in_pelvis["left_hip"])
        pel = hip_r - R_pelvis @ hip_offset
        tgt[KP["pelvis"]] = pel
        for k in ("right_hip", "left_hip", "chest"):
            tgt[KP[k]] = pel + R_pelvis @ self.offset_in_pelvis[k]
        chest = tgt[KP["chest"]]
        o_chest = self.offset_in_torso
        for k in ("right_shoulder", "left_shoulder", "neck"):
            tgt[KP[k]] = chest + R_torso @ o_chest[k]
        for child in LIMB_CHILDREN:
            parent = KEYPOINT_PARENT[child]
            d = P[KP[child]] - P[KP[parent]]
            tgt[KP[child]] = tgt[KP[parent]] + self.lengths[child] * d / np.linalg.norm(d)
        return tgt

    # ---------------------------------------------------------------- seated reach
    def wall_posture(self, side: str = "right") -> np.ndarray:
        """Seated q (nq,) with the fingertip sphere at the wall (IK, cached; see WALL_PRESS_DEPTH).

        Starts from ``REACH_POSTURE`` (mirrored for the left arm) and moves that arm and
        the waist until ``right_hand_contact`` (or, for the left arm, the mirrored point
        of the left hand) is at x = ``WALL_X - HAND_CONTACT_RADIUS + WALL_PRESS_DEPTH``
        at the height and side of ``REACH_POSTURE``'s contact point.
        """
        cache = self.__dict__.setdefault("_wall_q", {})
        if side in cache:
            return cache[side]
        q_reach = self.seated_configuration(dict(robot.REACH_POSTURE))
        p = self.frame_position(q_reach, robot.HAND_CONTACT_LINK)
        p[0] = WALL_X - robot.HAND_CONTACT_RADIUS + WALL_PRESS_DEPTH
        if side == "right":
            frame, q = robot.HAND_CONTACT_LINK, q_reach
        else:
            frame = "left_rubber_hand"
            q = self.seated_configuration(mirror_posture(dict(robot.REACH_POSTURE)))
            p[1] = -p[1]
            off = np.array(robot.HAND_CONTACT_OFFSET) * np.array([1.0, -1.0, 1.0])
            # target of left_rubber_hand: the mirrored contact point minus its offset
            pin.framesForwardKinematics(self.model, self.data, q)
            p = p - self.data.oMf[self.model.getFrameId(frame)].rotation @ off
        fid = self.model.getFrameId(frame)
        cols = np.array(
            [
                6 + i
                for i, n in enumerate(self.joint_names)
                if n.startswith((f"{side}_s", f"{side}_e", "waist"))
            ]
        )
        for _ in range(100):
            pin.computeJointJacobians(self.model, self.data, q)
            pin.updateFramePlacements(self.model, self.data)
            e = p - self.data.oMf[fid].translation
            if np.linalg.norm(e) < 1e-6:
                break
            J = pin.getFrameJacobian(self.model, self.data, fid, pin.LOCAL_WORLD_ALIGNED)
            J = J[:3, cols]
            dv = np.zeros(self.model.nv)
            dv[cols] = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(3), e)
            q = pin.integrate(self.model, q, dv)
            q[7:] = np.clip(q[7:], self.lower, self.upper)
        cache[side] = q
        return q

    def reach_alignments(
        self, bouts: list[HumanMotion], side: str = "right", per_bout: bool = True
    ) -> list[ReachAlignment]:
        """The :class:`ReachAlignment` of each reach bout of a class (see module doc).

        ``reach``: the minimal rotation taking the bout's shoulder -> wrist direction at its
        last frame (human torso frame) onto the robot's shoulder -> wrist direction at
        :meth:`wall_posture`, i.e. the reach ends at the wall; the path there, the elbow
        bend and the timing stay the human's. ``gain``: the robot's shoulder -> wrist
        distance at the wall posture over the distance that the human's last-frame segment
        directions give with the robot's segment lengths (a human ending with a more bent
        elbow than the wall posture gets gain > 1: the IK then straightens the elbow and
        leans the waist to reach the wall). ``other``: the other arm's mean direction over
        the bout onto its direction in the seated rest posture, so that arm moves about
        its rest as the human's did about its mean (in climbing the other hand holds on
        somewhere different in every bout).

        With ``per_bout=False`` each of the three is computed once for the class from
        the bouts' mean directions and distances: the bouts then keep their spread of
        end directions (from the climbing task), so only their mean ends at the wall.
        """
        other = "left" if side == "right" else "right"
        q_wall = self.wall_posture(side)
        robot_reach = self._robot_arm_vector(q_wall, side)
        robot_rest = self._robot_arm_vector(self.q_seated, other)
        ends, other_dirs = [], []
        for b in bouts:
            R = torso_frames(b.positions)
            o = b.keypoint(f"{other}_wrist") - b.keypoint(f"{other}_shoulder")
            o = np.einsum("tji,tj->ti", R, o)
            other_dirs.append(np.mean(o / np.linalg.norm(o, axis=1, keepdims=True), axis=0))
            u_up, u_fore = _arm_directions(b, side)
            end = (
                self.lengths[f"{side}_elbow"] * u_up[-1]
                + self.lengths[f"{side}_wrist"] * u_fore[-1]
            )
            ends.append(end)
        d_wall = float(np.linalg.norm(robot_reach))
        if not per_bout:
            mean_dist = float(np.mean([np.linalg.norm(e) for e in ends]))
            e_mean = np.mean([e / np.linalg.norm(e) for e in ends], axis=0)
            common = ReachAlignment(
                reach=_min_rotation(e_mean, robot_reach),
                other=_min_rotation(np.mean(other_dirs, axis=0), robot_rest),
                gain=d_wall / mean_dist,
            )
            return [common] * len(bouts)
        return [
            ReachAlignment(
                reach=_min_rotation(e, robot_reach),
                other=_min_rotation(o, robot_rest),
                gain=d_wall / float(np.linalg.norm(e)),
            )
            for e, o in zip(ends, other_dirs, strict=True)
        ]

    def _robot_arm_vector(self, q: np.ndarray, side: str) -> np.ndarray:
        """Shoulder -> wrist vector (m) in the robot torso frame at q."""
        kp = self.keypoint_positions(q)
        R = self.data.oMf[self.frame_ids["chest"]].rotation
        return R.T @ (kp[KP[f"{side}_wrist"]] - kp[KP[f"{side}_shoulder"]])

    def seated_reach(
        self, motion: HumanMotion, alignment: ReachAlignment, side: str = "right"
    ) -> RetargetResult:
        """Retarget an upper-body reach onto the seated robot (see module doc).

        Only the waist (3) and arm (14) joints move; base and legs stay seated. Targets:
        elbows and wrists of both arms, built from the robot's shoulder positions (of
        :meth:`wall_posture` for the reaching arm, of the seated rest for the other) with
        robot segment lengths, the aligned human segment directions and the gain.
        """
        if side not in ("right", "left"):
            raise ValueError(f"side must be 'right' or 'left', got {side!r}")
        other = "left" if side == "right" else "right"
        w = self.weights
        q0 = self.q_seated
        tgt = np.zeros((motion.n_frames, len(_KEYS), 3))
        # The reaching arm is placed from the torso of the wall posture (waist leaning as
        # needed to reach the wall), the other arm from the seated torso.
        for arm, A, k, q_torso in (
            (side, alignment.reach, alignment.gain, self.wall_posture(side)),
            (other, alignment.other, 1.0, q0),
        ):
            sh = self.keypoint_positions(q_torso)[KP[f"{arm}_shoulder"]]
            R_t = self._torso_rotation(q_torso)
            u_up, u_fore = _arm_directions(motion, arm)
            el = sh + k * self.lengths[f"{arm}_elbow"] * (u_up @ A.T) @ R_t.T
            wr = el + k * self.lengths[f"{arm}_wrist"] * (u_fore @ A.T) @ R_t.T
            tgt[:, KP[f"{arm}_elbow"]] = el
            tgt[:, KP[f"{arm}_wrist"]] = wr
        pos_w = np.zeros(len(_KEYS))
        for arm in ("right", "left"):
            pos_w[KP[f"{arm}_elbow"]] = w.position
            pos_w[KP[f"{arm}_wrist"]] = w.distal
        free = np.zeros(self.model.nv, dtype=bool)
        movable = [
            i
            for i, n in enumerate(self.joint_names)
            if n.startswith(
                ("waist", "left_s", "left_e", "left_w", "right_s", "right_e", "right_w")
            )
        ]
        free[6 + np.array(movable)] = True
        ref_w = np.full(self.model.nv, w.posture)
        for i, n in enumerate(self.joint_names):
            if n.startswith("waist"):
                ref_w[6 + i] = w.waist_seated
        q = q0.copy()
        qs = np.empty((motion.n_frames, self.model.nq))
        res = np.empty((motion.n_frames, len(_KEYS)))
        iters = self.iterations
        for t in range(motion.n_frames):
            self.iterations = 4 * iters if t == 0 else iters
            q, res[t] = self._solve(tgt[t], pos_w, {}, q, q0, ref_w, free, smooth=t > 0)
            qs[t] = q
        self.iterations = iters
        return RetargetResult(
            name=motion.name,
            q=qs,
            fps=motion.fps,
            joint_names=list(self.joint_names),
            residual_m=res,
            mode=f"seated_reach_{side}",
            meta={
                **motion.meta,
                "source": motion.source,
                "alignment_reach": alignment.reach.tolist(),
                "alignment_other": alignment.other.tolist(),
                "reach_gain": alignment.gain,
            },
        )


_KEYS = tuple(KP)


def robot_segment_lengths(rt: Retargeter) -> dict[str, float]:
    """Robot segment lengths (m) at the neutral configuration, keyed by child keypoint."""
    kp = rt.keypoint_positions(pin.neutral(rt.model))
    return {
        child: float(np.linalg.norm(kp[KP[child]] - kp[KP[parent]]))
        for child, parent in KEYPOINT_PARENT.items()
    }


def mirror_posture(posture: dict[str, float]) -> dict[str, float]:
    """Left/right mirror image of a posture (rad): roll and yaw angles change sign."""
    out = {}
    for name, value in posture.items():
        if name.startswith("right_"):
            other = "left_" + name[len("right_") :]
        elif name.startswith("left_"):
            other = "right_" + name[len("left_") :]
        else:
            other = name
        flip = "roll" in name or "yaw" in name
        out[other] = -value if flip else value
    return out


# ----------------------------------------------------------------- self-collision check
#: Distal arm links checked against the body (the upper arm is attached to the torso).
_ARM_LINKS = (
    "elbow_link",
    "wrist_roll_link",
    "wrist_pitch_link",
    "wrist_yaw_link",
    "rubber_hand",
)


class ArmClearance:
    """Signed distance between an arm and the seated robot's lap (PyBullet meshes).

    The seated-reach IK knows nothing of the robot's own geometry: a human reach that
    starts with the hand low in front of the body (e.g. crawling, hand on the floor) can
    pass the robot's hand through its thighs. This measures it on the URDF's collision
    meshes, in a private PyBullet DIRECT client (base fixed at the seated pelvis pose).
    """

    def __init__(self) -> None:
        import pybullet as pb

        self._pb = pb
        self.client = pb.connect(pb.DIRECT)
        self.body = pb.loadURDF(
            str(robot.g1_files().urdf),
            basePosition=SEATED_BASE_POSITION,
            useFixedBase=True,
            physicsClientId=self.client,
        )
        n = pb.getNumJoints(self.body, physicsClientId=self.client)
        infos = [pb.getJointInfo(self.body, j, physicsClientId=self.client) for j in range(n)]
        self.joint_index = {i[1].decode(): i[0] for i in infos}
        self.link_index = {i[12].decode(): i[0] for i in infos}

    def close(self) -> None:
        if self.client is not None:
            self._pb.disconnect(physicsClientId=self.client)
            self.client = None

    def min_distance(
        self,
        joints: np.ndarray,
        joint_names: list[str],
        side: str,
        stride: int = 2,
        max_distance: float = 0.05,
    ) -> float:
        """Smallest signed distance (m; < 0 = penetration) between the ``side`` arm's
        distal links and the lap links over the frames ``joints[::stride]`` (T, 29),
        capped at ``max_distance`` (m: "at least that far")."""
        pb, c, b = self._pb, self.client, self.body
        arm = [self.link_index[f"{side}_{n}"] for n in _ARM_LINKS]
        if side == "right":
            arm.append(self.link_index[robot.HAND_CONTACT_LINK])
        lap = [self.link_index[n] for n in robot.LAP_LINKS]
        idx = [self.joint_index[n] for n in joint_names]
        best = np.inf
        for x in joints[::stride]:
            for j, v in zip(idx, x, strict=True):
                pb.resetJointState(b, j, float(v), physicsClientId=c)
            for a in arm:
                for o in lap:
                    pts = pb.getClosestPoints(
                        b, b, max_distance, linkIndexA=a, linkIndexB=o, physicsClientId=c
                    )
                    for p in pts:
                        best = min(best, p[8])
        return float(min(best, max_distance))
