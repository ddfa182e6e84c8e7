"""Mocap sources -> human keypoints (motion_primitive_pkg.mocap), on the real clips.

DeepMimic clips of pybullet_data (always installed) and the holosoma climbing mocap
(optional package: those tests skip only where it is absent).
"""

import importlib.util

import numpy as np
import pytest

from motion_primitive_pkg import mocap
from motion_primitive_pkg.mocap import KP
from motion_primitive_pkg.retarget import LIMB_CHILDREN

needs_holosoma = pytest.mark.skipif(
    not mocap.holosoma_available(),
    reason=f"holosoma-retargeting not installed ({mocap.HOLOSOMA_INSTALL})",
)


def _frame(root_wxyz=(1.0, 0.0, 0.0, 0.0), overrides=None) -> np.ndarray:
    """A DeepMimic frame (44,): root at 0.9 m height, every joint at identity / 0 rad."""
    f = np.zeros(44)
    f[0] = 1.0 / 30.0
    f[1:4] = (0.0, 0.9, 0.0)
    f[4:8] = root_wxyz
    for col, width, _ in mocap._DM_JOINTS:
        if width == 4:
            f[col : col + 4] = (1.0, 0.0, 0.0, 0.0)
    for col, value in (overrides or {}).items():
        f[col : col + len(value)] = value
    return f


def _keypoints(frame: np.ndarray) -> np.ndarray:
    with mocap.DeepMimicSkeleton() as skel:
        return skel.keypoints(frame) @ mocap._DM_TO_ZUP.T


def test_deepmimic_walk_shapes_and_rigid_segments():
    walk = mocap.load_deepmimic("humanoid3d_walk")
    assert walk.positions.shape == (39, len(mocap.KEYPOINTS), 3)
    assert walk.fps == pytest.approx(30.0, rel=0.01)
    # Forward kinematics of a rigid skeleton: every segment keeps its length (to float
    # precision) over the whole clip, and left and right limbs are equally long.
    lengths = walk.segment_lengths()
    for name, seg in lengths.items():
        assert np.ptp(seg) < 1e-6, name
    for side_pair in (("right_elbow", "left_elbow"), ("right_knee", "left_knee")):
        a, b = (lengths[k][0] for k in side_pair)
        assert a == pytest.approx(b, abs=1e-6)
    # Human proportions at globalScaling 0.25 (metres): thigh and shank ~0.4 m.
    assert 0.35 < lengths["right_knee"][0] < 0.5
    assert 0.35 < lengths["right_ankle"][0] < 0.5
    # Walking moves the pelvis forward (+x) and keeps it at hip height.
    pelvis = walk.keypoint("pelvis")
    assert pelvis[-1, 0] - pelvis[0, 0] > 0.5
    assert np.all((pelvis[:, 2] > 0.7) & (pelvis[:, 2] < 1.0))


def test_deepmimic_resampling_keeps_the_skeleton_rigid():
    walk = mocap.load_deepmimic("humanoid3d_walk", fps=100.0)
    assert walk.fps == 100.0
    assert walk.n_frames == 127  # 38 intervals of 1/30 s = 1.267 s
    for name, seg in walk.segment_lengths().items():
        assert np.ptp(seg) < 1e-6, name  # slerp of joint rotations, then forward kinematics


def test_identity_pose_geometry_and_quaternion_order():
    # All joints at the identity rotation w,x,y,z = (1, 0, 0, 0): an upright T-less
    # standing pose, facing +x, right side at -y. Read as x,y,z,w (the wrong order) the
    # same numbers are a 180 deg rotation about x and the body would hang upside down.
    kp = _keypoints(_frame())
    assert kp[KP["neck"], 2] > kp[KP["pelvis"], 2] + 0.3
    assert kp[KP["right_ankle"], 2] < kp[KP["right_hip"], 2] - 0.7
    assert kp[KP["right_wrist"], 2] < kp[KP["right_shoulder"], 2] - 0.4
    assert kp[KP["right_shoulder"], 1] < -0.1 < 0.1 < kp[KP["left_shoulder"], 1]
    # Root yawed +90 deg about the vertical (y up in the file): the body turns left, so
    # the right shoulder goes from -y to +x.
    c = np.sqrt(0.5)
    kp_yaw = _keypoints(_frame(root_wxyz=(c, 0.0, c, 0.0)))
    assert kp_yaw[KP["right_shoulder"], 0] > 0.1
    assert abs(kp_yaw[KP["right_shoulder"], 1]) < 0.05
    # Right shoulder rotated -90 deg about the forward axis (x in the file, z right):
    # the arm swings out sideways to shoulder height (abduction of the right arm).
    kp_abd = _keypoints(_frame(overrides={25: (c, -c, 0.0, 0.0)}))
    arm = kp_abd[KP["right_wrist"]] - kp_abd[KP["right_shoulder"]]
    assert arm[1] < -0.4 and abs(arm[2]) < 0.05


def test_holosoma_missing_raises_a_clear_error(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "holosoma_retargeting" else real(name, *a),
    )
    assert not mocap.holosoma_available()
    with pytest.raises(mocap.MocapUnavailableError, match="pip install --no-deps"):
        mocap.load_climb_sequences()


@pytest.fixture(scope="module")
def climbs():
    if not mocap.holosoma_available():
        pytest.skip(f"holosoma-retargeting not installed ({mocap.HOLOSOMA_INSTALL})")
    return mocap.load_climb_sequences()


@needs_holosoma
def test_climb_sequences_are_a_rigid_human(climbs):
    assert len(climbs) == mocap.N_CLIMB_SEQUENCES
    for seq in climbs:
        assert seq.fps == mocap.CLIMB_FPS
        assert seq.n_frames > 2000
        lengths = seq.segment_lengths()
        # A mocap skeleton: constant limb segments (the 8 Hz low-pass bends them < 1 cm;
        # neck -> shoulder spans the clavicle joint and is not rigid).
        # These are the limbs whose direction the retargeting keeps.
        assert len(LIMB_CHILDREN) == 8
        for name in LIMB_CHILDREN:
            assert np.ptp(lengths[name]) < 0.01, (seq.name, name)
        assert 0.2 < np.median(lengths["right_wrist"]) < 0.35  # forearm
        head_height = seq.keypoint("neck")[:, 2] - seq.keypoint("right_ankle")[:, 2]
        assert head_height.max() > 1.2  # z is up (seq 4 crawls, but starts standing)


@needs_holosoma
@pytest.mark.parametrize("side", ["right", "left"])
def test_reach_bouts(climbs, side):
    p = mocap.ReachBoutParams()
    all_bouts = [b for s in climbs for b in mocap.segment_reach_bouts(s, side, p)]
    # Measured: 27 per hand over the five sequences (6, 5, 6, 4, 6 right).
    assert 20 <= len(all_bouts) <= 40
    for b in all_bouts:
        assert p.min_duration <= b.duration <= p.max_duration
        v = np.linalg.norm(np.gradient(b.keypoint(f"{side}_wrist"), axis=0), axis=1) * b.fps
        # one movement: the hand speeds up from (near) rest and slows down again
        assert v.max() >= p.speed_on
        assert v[0] < 0.6 * v.max() and v[-1] < 0.6 * v.max()
        assert b.meta["travel_m"] >= p.min_travel
    # Bouts of one sequence are ordered and do not overlap.
    for s in climbs:
        frames = [b.meta["frames"] for b in mocap.segment_reach_bouts(s, side, p)]
        for (a0, b0), (a1, _) in zip(frames, frames[1:], strict=False):
            assert a0 < b0 <= a1 + 1  # neighbours may share the slowest frame between them


@needs_holosoma
def test_rising_reaches_move_the_hand_away_from_the_body(climbs):
    p = mocap.ReachBoutParams(min_elevation_gain=0.1)
    bouts = [b for s in climbs for b in mocap.segment_reach_bouts(s, "right", p)]
    assert 10 <= len(bouts) <= 30  # measured: 15
    for b in bouts:
        R = mocap.torso_frames(b.positions)
        rel = np.einsum("tji,tj->ti", R, b.keypoint("right_wrist") - b.keypoint("right_shoulder"))
        elev = mocap.arm_elevation(rel)
        assert elev[-1] - elev[0] >= 0.1  # the arm rises away from the hanging rest
        assert np.linalg.norm(rel[-1] - rel[0]) > 0.03
