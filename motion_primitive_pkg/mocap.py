"""Real human motion capture -> human keypoint trajectories.

Two sources ship inside registry packages (``/work/shared/DATA.md``):

- **DeepMimic reference clips** in ``pybullet_data`` (joint angles of DeepMimic's own
  humanoid). Keypoints come from forward kinematics of that humanoid
  (``pybullet_data/humanoid/humanoid.urdf``, spherical joints, so PyBullet and not
  Pinocchio), loaded once in a DIRECT client with ``globalScaling=0.25`` (the scale at
  which the clips' root positions are metres). The file stores quaternions **w,x,y,z**;
  PyBullet wants **x,y,z,w**: :func:`_wxyz_to_xyzw` converts. The clips are y up, x
  forward (z to the right); keypoints are turned to z up, x forward, y left.
- **Climbing mocap** of ``holosoma-retargeting`` (global joint positions, z up, m,
  120 frames/s: the package itself downsamples it by 4 to 30 frames/s). It is an optional
  extra (~100 MB wheel); :func:`holosoma_available` tells whether it is installed and
  :func:`load_climb_sequences` raises :class:`MocapUnavailableError` otherwise.

Every source is mapped to one fixed keypoint set, :data:`KEYPOINTS` (15 points, m, world,
z up). Right-hand (and left-hand) reach bouts are segmented out of the climbing sequences
by :func:`segment_reach_bouts` (hand-speed thresholding with hysteresis, see there).

Pure numpy / scipy / PyBullet: no rclpy import.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

#: The keypoint set of every human motion (order of axis 1 of ``HumanMotion.positions``).
KEYPOINTS: tuple[str, ...] = (
    "pelvis",
    "chest",
    "neck",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_hip",
    "right_knee",
    "right_ankle",
    "left_hip",
    "left_knee",
    "left_ankle",
)
KP = {name: i for i, name in enumerate(KEYPOINTS)}

#: Parent of each keypoint in the body tree (pelvis is the root): segments are
#: (parent, child) pairs; their lengths are constant for a rigid skeleton.
KEYPOINT_PARENT: dict[str, str] = {
    "chest": "pelvis",
    "neck": "chest",
    "right_shoulder": "neck",
    "right_elbow": "right_shoulder",
    "right_wrist": "right_elbow",
    "left_shoulder": "neck",
    "left_elbow": "left_shoulder",
    "left_wrist": "left_elbow",
    "right_hip": "pelvis",
    "right_knee": "right_hip",
    "right_ankle": "right_knee",
    "left_hip": "pelvis",
    "left_knee": "left_hip",
    "left_ankle": "left_knee",
}

#: DeepMimic clips (file stems under ``pybullet_data/data/motions``).
DEEPMIMIC_CLIPS: tuple[str, ...] = (
    "humanoid3d_walk",
    "walker/0walk_forward",
    "walker/turn_left0",
    "walker/turn_left1",
    "walker/turn_right0",
    "walker/turn_right1",
    "humanoid3d_punch",
    "humanoid3d_kick",
    "humanoid3d_run",
    "humanoid3d_jump",
    "humanoid3d_spinkick",
    "humanoid3d_spin",
    "humanoid3d_backflip",
    "humanoid3d_cartwheel",
    "humanoid3d_crawl",
    "humanoid3d_dance_a",
    "humanoid3d_dance_b",
    "humanoid3d_getup_facedown",
    "humanoid3d_getup_faceup",
    "humanoid3d_roll",
)
#: The six one-cycle walking demonstrations of one skeleton.
DEEPMIMIC_WALKS: tuple[str, ...] = DEEPMIMIC_CLIPS[:6]

# DeepMimic frame layout (DATA.md): (first column, width) of each joint's angles and the
# PyBullet joint index of humanoid.urdf it drives. Width 4 = quaternion w,x,y,z, 1 = rad.
_DM_JOINTS: tuple[tuple[int, int, int], ...] = (
    (8, 4, 1),  # chest
    (12, 4, 2),  # neck
    (16, 4, 9),  # right hip
    (20, 1, 10),  # right knee
    (21, 4, 11),  # right ankle
    (25, 4, 3),  # right shoulder
    (29, 1, 4),  # right elbow
    (30, 4, 12),  # left hip
    (34, 1, 13),  # left knee
    (35, 4, 14),  # left ankle
    (39, 4, 6),  # left shoulder
    (43, 1, 7),  # left elbow
)
# PyBullet link index of humanoid.urdf for each keypoint (-1 = base = pelvis).
_DM_LINK: dict[str, int] = {
    "pelvis": -1,
    "chest": 1,
    "neck": 2,
    "right_shoulder": 3,
    "right_elbow": 4,
    "right_wrist": 5,
    "left_shoulder": 6,
    "left_elbow": 7,
    "left_wrist": 8,
    "right_hip": 9,
    "right_knee": 10,
    "right_ankle": 11,
    "left_hip": 12,
    "left_knee": 13,
    "left_ankle": 14,
}
#: DeepMimic world (y up, x forward, z right) -> ours (z up, x forward, y left).
_DM_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

# holosoma MOCAP_DEMO_JOINTS names used for each keypoint.
_CLIMB_JOINT: dict[str, str] = {
    "pelvis": "Hips",
    "chest": "Spine1",
    "neck": "Neck",
    "right_shoulder": "RightArm",
    "right_elbow": "RightForeArm",
    "right_wrist": "RightHand",
    "left_shoulder": "LeftArm",
    "left_elbow": "LeftForeArm",
    "left_wrist": "LeftHand",
    "right_hip": "RightUpLeg",
    "right_knee": "RightLeg",
    "right_ankle": "RightFoot",
    "left_hip": "LeftUpLeg",
    "left_knee": "LeftLeg",
    "left_ankle": "LeftFoot",
}
#: Frame rate of the holosoma climbing mocap, frames/s (the package's own loader takes
#: every 4th frame to get its 30 frames/s).
CLIMB_FPS = 120.0
#: Number of climbing sequences shipped (mocap_climb_seq_0..4).
N_CLIMB_SEQUENCES = 5

HOLOSOMA_INSTALL = "pip install --no-deps holosoma-retargeting==0.1.0"


class MocapUnavailableError(RuntimeError):
    """An optional mocap source (holosoma-retargeting) is not installed."""


@dataclass
class HumanMotion:
    """A human keypoint trajectory.

    Attributes
    ----------
    name : str
        Clip name, e.g. ``"humanoid3d_walk"`` or ``"climb_seq_2/right_reach_f1210-1338"``.
    positions : ndarray, shape (T, K, 3)
        Keypoint positions (m), world frame, z up, in the order of :data:`KEYPOINTS`.
    fps : float
        Frame rate (frames/s); frames are uniformly spaced.
    source : str
        ``"deepmimic"`` or ``"holosoma_climb"``.
    meta : dict
        Provenance (source file, frame range in the source, thresholds, ...).
    """

    name: str
    positions: np.ndarray
    fps: float
    source: str
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.positions = np.asarray(self.positions, dtype=float)
        if self.positions.ndim != 3 or self.positions.shape[1:] != (len(KEYPOINTS), 3):
            raise ValueError(
                f"positions must have shape (T, {len(KEYPOINTS)}, 3), got {self.positions.shape}"
            )
        if not np.all(np.isfinite(self.positions)):
            raise ValueError(f"{self.name}: non-finite keypoint positions")

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def duration(self) -> float:
        """Duration (s) from the first to the last frame."""
        return (self.n_frames - 1) / self.fps

    def keypoint(self, name: str) -> np.ndarray:
        """Trajectory (T, 3) of one keypoint (m)."""
        return self.positions[:, KP[name]]

    def segment_lengths(self) -> dict[str, np.ndarray]:
        """Length (m) of each body segment per frame, keyed by the child keypoint: (T,)."""
        return {
            child: np.linalg.norm(self.keypoint(child) - self.keypoint(parent), axis=1)
            for child, parent in KEYPOINT_PARENT.items()
        }


# ---------------------------------------------------------------------------- DeepMimic


def pybullet_data_dir() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath())


def _wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """Quaternion(s) w,x,y,z (DeepMimic files) -> x,y,z,w (PyBullet, Pinocchio)."""
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


def _normalize(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions row-wise: (N, 4), (N, 4), (N,) -> (N, 4)."""
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0.0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    sin_t = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - s, np.sin((1.0 - s) * theta) / sin_t)
    w1 = np.where(small, s, np.sin(s * theta) / sin_t)
    return _normalize(w0[:, None] * q0 + w1[:, None] * q1)


def read_deepmimic_frames(clip: str) -> tuple[np.ndarray, np.ndarray, str]:
    """Read a DeepMimic clip file.

    Parameters
    ----------
    clip : str
        File stem under ``pybullet_data/data/motions`` (see :data:`DEEPMIMIC_CLIPS`).

    Returns
    -------
    t : ndarray, shape (T,)
        Frame times (s) from the per-frame ``dt`` column.
    frames : ndarray, shape (T, 44)
        Raw frames (layout in DATA.md; quaternions w,x,y,z).
    loop : str
        The clip's ``"Loop"`` field.
    """
    path = pybullet_data_dir() / "data" / "motions" / f"{clip}.txt"
    if not path.is_file():
        raise FileNotFoundError(f"DeepMimic clip {clip!r} not found at {path}")
    data = json.loads(path.read_text())
    frames = np.asarray(data["Frames"], dtype=float)
    if frames.ndim != 2 or frames.shape[1] != 44:
        raise ValueError(f"{path}: expected frames of 44 values, got shape {frames.shape}")
    t = np.concatenate([[0.0], np.cumsum(frames[:-1, 0])])
    return t, frames, str(data.get("Loop", "none"))


def _resample_frames(t: np.ndarray, frames: np.ndarray, fps: float) -> np.ndarray:
    """Resample DeepMimic frames to a uniform rate: root position linearly, every rotation
    by slerp, 1-D joints linearly. Returns (T', 44) with column 0 set to 1/fps."""
    n = int(np.floor(t[-1] * fps + 1e-9)) + 1
    tn = np.arange(n) / fps
    idx = np.clip(np.searchsorted(t, tn, side="right") - 1, 0, len(t) - 2)
    s = np.clip((tn - t[idx]) / (t[idx + 1] - t[idx]), 0.0, 1.0)
    out = np.empty((n, 44))
    out[:, 0] = 1.0 / fps
    a, b = frames[idx], frames[idx + 1]
    out[:, 1:4] = a[:, 1:4] + s[:, None] * (b[:, 1:4] - a[:, 1:4])
    quat_cols = [4] + [c for c, w, _ in _DM_JOINTS if w == 4]
    for c in quat_cols:
        out[:, c : c + 4] = _slerp(_normalize(a[:, c : c + 4]), _normalize(b[:, c : c + 4]), s)
    for c, w, _ in _DM_JOINTS:
        if w == 1:
            out[:, c] = a[:, c] + s * (b[:, c] - a[:, c])
    return out


class DeepMimicSkeleton:
    """DeepMimic's humanoid in a private PyBullet DIRECT client, for forward kinematics.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(self) -> None:
        import pybullet as pb

        self._pb = pb
        self.client = pb.connect(pb.DIRECT)
        urdf = pybullet_data_dir() / "humanoid" / "humanoid.urdf"
        self.body = pb.loadURDF(
            str(urdf), globalScaling=0.25, useFixedBase=False, physicsClientId=self.client
        )
        # The base's inertial frame coincides with its link frame (checked): the base pose
        # we set is the pelvis pose.
        offset = pb.getDynamicsInfo(self.body, -1, physicsClientId=self.client)[3]
        if np.linalg.norm(offset) > 1e-9:
            raise RuntimeError("humanoid.urdf base inertial offset is not zero")

    def close(self) -> None:
        if self.client is not None:
            self._pb.disconnect(physicsClientId=self.client)
            self.client = None

    def __enter__(self) -> DeepMimicSkeleton:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def keypoints(self, frame: np.ndarray) -> np.ndarray:
        """Keypoint positions (K, 3), m, in DeepMimic's y-up world, of one raw frame (44,)."""
        pb, c, b = self._pb, self.client, self.body
        pb.resetBasePositionAndOrientation(
            b, frame[1:4].tolist(), _wxyz_to_xyzw(frame[4:8]).tolist(), physicsClientId=c
        )
        for col, width, joint in _DM_JOINTS:
            if width == 4:
                quat = _wxyz_to_xyzw(_normalize(frame[col : col + 4]))
                pb.resetJointStateMultiDof(b, joint, targetValue=quat.tolist(), physicsClientId=c)
            else:
                pb.resetJointState(b, joint, float(frame[col]), physicsClientId=c)
        links = [j for j in _DM_LINK.values() if j >= 0]
        states = pb.getLinkStates(b, links, physicsClientId=c)
        pos = {j: s[4] for j, s in zip(links, states, strict=True)}
        base = pb.getBasePositionAndOrientation(b, physicsClientId=c)[0]
        return np.array([base if j < 0 else pos[j] for j in _DM_LINK.values()])


_SKELETON: DeepMimicSkeleton | None = None


def _shared_skeleton() -> DeepMimicSkeleton:
    """One DeepMimic humanoid per process (loading it prints PyBullet's URDF warnings)."""
    global _SKELETON
    if _SKELETON is None or _SKELETON.client is None:
        _SKELETON = DeepMimicSkeleton()
    return _SKELETON


def load_deepmimic(clip: str, fps: float | None = None) -> HumanMotion:
    """Keypoint trajectory of a DeepMimic clip by forward kinematics of its humanoid.

    Parameters
    ----------
    clip : str
        File stem under ``pybullet_data/data/motions`` (see :data:`DEEPMIMIC_CLIPS`).
    fps : float, optional
        Resample the joint angles (slerp) to this rate (frames/s) before forward
        kinematics; by default the clip's own rate (1 / its first ``dt``).

    Returns
    -------
    HumanMotion
        Positions (T, 15, 3), m, z up, x forward, y left.
    """
    t, frames, loop = read_deepmimic_frames(clip)
    src_fps = 1.0 / frames[0, 0]
    target = src_fps if fps is None else float(fps)
    frames_u = _resample_frames(t, frames, target)
    skel = _shared_skeleton()
    kp = np.stack([skel.keypoints(f) for f in frames_u])
    kp = kp @ _DM_TO_ZUP.T
    return HumanMotion(
        name=clip,
        positions=kp,
        fps=target,
        source="deepmimic",
        meta={"file": f"pybullet_data/data/motions/{clip}.txt", "loop": loop, "src_fps": src_fps},
    )


# --------------------------------------------------------------------- holosoma climbing


def holosoma_available() -> bool:
    """Whether the optional holosoma-retargeting package (climbing mocap) is installed."""
    return importlib.util.find_spec("holosoma_retargeting") is not None


def _holosoma_root() -> Path:
    spec = importlib.util.find_spec("holosoma_retargeting")
    if spec is None or not spec.submodule_search_locations:
        raise MocapUnavailableError(
            "the climbing mocap needs the optional package holosoma-retargeting: "
            f"`{HOLOSOMA_INSTALL}` (data only; ~100 MB)"
        )
    return Path(next(iter(spec.submodule_search_locations)))


def holosoma_joint_names() -> list[str]:
    """``MOCAP_DEMO_JOINTS`` of holosoma, read from its source without importing it (its
    import needs dependencies a ``--no-deps`` install does not bring)."""
    src = (_holosoma_root() / "config_types" / "data_type.py").read_text()
    for node in ast.parse(src).body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "MOCAP_DEMO_JOINTS" for t in node.targets
        ):
            return list(ast.literal_eval(node.value))
    raise RuntimeError("MOCAP_DEMO_JOINTS not found in holosoma's data_type.py")


def climb_sequence_files() -> list[Path]:
    """The five climbing mocap files, ``mocap_climb_seq_{0..4}``, in order."""
    root = _holosoma_root() / "demo_data" / "climb"
    files = []
    for i in range(N_CLIMB_SEQUENCES):
        found = sorted((root / f"mocap_climb_seq_{i}").glob("*_joint_positions_*.npy"))
        if not found:
            raise FileNotFoundError(f"no joint-position file for climbing sequence {i} in {root}")
        files.append(found[0])
    return files


def lowpass(x: np.ndarray, fps: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass along axis 0 (any trailing shape)."""
    from scipy.signal import butter, filtfilt

    b, a = butter(2, cutoff_hz / (0.5 * fps))
    return filtfilt(b, a, x, axis=0)


def load_climb_sequences(cutoff_hz: float = 8.0) -> list[HumanMotion]:
    """The five climbing sequences as keypoint trajectories at 120 frames/s.

    Parameters
    ----------
    cutoff_hz : float
        Zero-phase low-pass cut-off (Hz) against marker jitter (the raw hand speed has
        single-frame spikes); 8 Hz keeps reaching movements (< 3 Hz) intact.

    Raises
    ------
    MocapUnavailableError
        holosoma-retargeting is not installed.
    """
    names = holosoma_joint_names()
    cols = [names.index(_CLIMB_JOINT[k]) for k in KEYPOINTS]
    out = []
    for i, path in enumerate(climb_sequence_files()):
        raw = np.load(path).astype(float)
        if raw.ndim != 3 or raw.shape[1:] != (len(names), 3):
            raise ValueError(f"{path}: expected (T, {len(names)}, 3), got {raw.shape}")
        kp = raw[:, cols]
        if cutoff_hz:
            kp = lowpass(kp, CLIMB_FPS, cutoff_hz)
        out.append(
            HumanMotion(
                name=f"climb_seq_{i}",
                positions=kp,
                fps=CLIMB_FPS,
                source="holosoma_climb",
                meta={
                    "file": f"holosoma_retargeting/demo_data/climb/{path.parent.name}/{path.name}",
                    "cutoff_hz": cutoff_hz,
                },
            )
        )
    return out


# --------------------------------------------------------------------------- bouts


@dataclass(frozen=True)
class ReachBoutParams:
    """Hand-speed thresholds of :func:`segment_reach_bouts` (m/s, s)."""

    #: Each bout has one peak of hand speed above this (m/s) ...
    speed_on: float = 0.5
    #: ... standing out by at least this from the valleys beside it (m/s) ...
    prominence: float = 0.25
    #: ... and extends on both sides until the speed falls below this (m/s) or to the
    #: speed minimum between it and the neighbouring peak.
    speed_off: float = 0.2
    #: Shortest and longest accepted bout (s).
    min_duration: float = 0.3
    max_duration: float = 1.6
    #: The wrist must move at least this far relative to the shoulder (m).
    min_travel: float = 0.10
    #: If set, keep only bouts in which the arm rises by at least this (rad): the
    #: elevation of the shoulder -> wrist direction from the torso's down axis grows from
    #: the first to the last frame (the hand moves away from the resting, hanging arm).
    min_elevation_gain: float | None = None


def torso_frames(positions: np.ndarray) -> np.ndarray:
    """Rotation (T, 3, 3) of the human torso: z pelvis -> neck, y right shoulder -> left
    shoulder (made orthogonal to z), x = y x z (forward). Columns are the axes in world."""
    z = positions[:, KP["neck"]] - positions[:, KP["pelvis"]]
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    y = positions[:, KP["left_shoulder"]] - positions[:, KP["right_shoulder"]]
    y -= np.sum(y * z, axis=1, keepdims=True) * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


def arm_elevation(rel: np.ndarray) -> np.ndarray:
    """Elevation (rad) of shoulder -> wrist vectors (T, 3) given in the torso frame: the
    angle from the torso's down axis (0 hanging, pi/2 horizontal, pi overhead)."""
    return np.arctan2(np.hypot(rel[:, 0], rel[:, 1]), -rel[:, 2])


def segment_reach_bouts(
    motion: HumanMotion, side: str = "right", params: ReachBoutParams | None = None
) -> list[HumanMotion]:
    """Cut hand reach bouts out of a long sequence by hand-speed thresholding.

    The speed is that of the wrist keypoint in the world (m/s, central differences on the
    low-passed positions). Every peak of speed above ``speed_on`` with a prominence of at
    least ``prominence`` seeds one bout; the bout extends to both sides until the speed
    drops below ``speed_off`` (the hand is at rest) or reaches the speed minimum between
    this peak and the next one (two movements in a row are split at the slowest frame
    between them). Bouts shorter than ``min_duration`` or longer than ``max_duration``, or
    in which the wrist moves less than ``min_travel`` relative to the shoulder in the
    torso frame (a whole-body movement carrying a still arm is not a reach), are dropped;
    with ``min_elevation_gain`` set, so are bouts in which the arm does not rise by that
    much (:func:`arm_elevation`, last frame minus first).

    Parameters
    ----------
    motion : HumanMotion
        A long keypoint sequence (e.g. from :func:`load_climb_sequences`).
    side : {"right", "left"}
        Which hand.
    params : ReachBoutParams, optional
        Thresholds (defaults documented on the class).

    Returns
    -------
    list of HumanMotion
        The bouts, named ``"<seq>/<side>_reach_f<a>-<b>"`` after their source frames
        ``a:b`` (end exclusive, at the sequence's rate), meta with thresholds and measures.
    """
    from scipy.signal import find_peaks

    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    p = params or ReachBoutParams()
    wrist = motion.keypoint(f"{side}_wrist")
    speed = np.linalg.norm(np.gradient(wrist, axis=0), axis=1) * motion.fps
    peaks, _ = find_peaks(speed, height=p.speed_on, prominence=p.prominence)
    R = torso_frames(motion.positions)
    # wrist from shoulder in the torso frame, (T, 3)
    rel = np.einsum("tji,tj->ti", R, wrist - motion.keypoint(f"{side}_shoulder"))
    elevation = arm_elevation(rel)
    bouts = []
    for k, pk in enumerate(peaks):
        lo_lim = peaks[k - 1] if k > 0 else 0
        hi_lim = peaks[k + 1] if k + 1 < len(peaks) else motion.n_frames - 1
        valley_lo = lo_lim + int(np.argmin(speed[lo_lim : pk + 1]))
        valley_hi = pk + int(np.argmin(speed[pk : hi_lim + 1]))
        rest_lo = np.flatnonzero(speed[: pk + 1] < p.speed_off)
        rest_hi = pk + np.flatnonzero(speed[pk:] < p.speed_off)
        a = max(valley_lo, int(rest_lo[-1]) if len(rest_lo) else 0)
        b = min(valley_hi, int(rest_hi[0]) if len(rest_hi) else motion.n_frames - 1) + 1
        dur = (b - a - 1) / motion.fps
        if not (p.min_duration <= dur <= p.max_duration):
            continue
        travel = float(np.linalg.norm(rel[a:b] - rel[a], axis=1).max())
        if travel < p.min_travel:
            continue
        gain = float(elevation[b - 1] - elevation[a])
        if p.min_elevation_gain is not None and gain < p.min_elevation_gain:
            continue
        bouts.append(
            HumanMotion(
                name=f"{motion.name}/{side}_reach_f{a}-{b}",
                positions=motion.positions[a:b],
                fps=motion.fps,
                source=motion.source,
                meta={
                    **motion.meta,
                    "parent": motion.name,
                    "frames": [int(a), int(b)],
                    "peak_speed_mps": float(speed[pk]),
                    "end_speeds_mps": [float(speed[a]), float(speed[b - 1])],
                    "travel_m": travel,
                    "elevation_gain_rad": gain,
                    "params": dict(p.__dict__),
                },
            )
        )
    return bouts


def resample(motion: HumanMotion, fps: float) -> HumanMotion:
    """Linear interpolation of the keypoints to a uniform rate ``fps`` (frames/s)."""
    t = np.arange(motion.n_frames) / motion.fps
    n = int(np.floor(t[-1] * fps + 1e-9)) + 1
    tn = np.arange(n) / fps
    flat = motion.positions.reshape(motion.n_frames, -1)
    out = np.stack([np.interp(tn, t, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return HumanMotion(
        name=motion.name,
        positions=out.reshape(n, len(KEYPOINTS), 3),
        fps=float(fps),
        source=motion.source,
        meta={**motion.meta, "resampled_from_fps": motion.fps},
    )
