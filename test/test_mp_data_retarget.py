"""Retargeting real mocap onto G1 by IK (motion_primitive_pkg.retarget)."""

import numpy as np
import pinocchio as pin
import pytest

from motion_primitive_pkg import demonstrations, mocap, retarget
from motion_primitive_pkg.mocap import KP
from primitive_wbc import robot

needs_holosoma = pytest.mark.skipif(
    not mocap.holosoma_available(),
    reason=f"holosoma-retargeting not installed ({mocap.HOLOSOMA_INSTALL})",
)


@pytest.fixture(scope="module")
def rt():
    return retarget.Retargeter()


@pytest.fixture(scope="module")
def walk(rt):
    return rt.whole_body(mocap.load_deepmimic("humanoid3d_walk", fps=100.0))


@pytest.fixture(scope="module")
def touch(rt):
    if not mocap.holosoma_available():
        pytest.skip(f"holosoma-retargeting not installed ({mocap.HOLOSOMA_INSTALL})")
    bouts = demonstrations.reach_bouts("right")
    aligns = rt.reach_alignments(bouts, "right")
    return [rt.seated_reach(b, a, "right") for b, a in zip(bouts, aligns, strict=True)]


def _within_limits(rt, res):
    return np.all(res.joints >= rt.lower - 1e-9) and np.all(res.joints <= rt.upper + 1e-9)


def test_robot_segments_are_g1s(rt):
    # G1's upper arm is shoulder roll -> elbow, 0.18 m; its shank knee -> ankle, 0.32 m.
    assert rt.lengths["right_elbow"] == pytest.approx(0.1845, abs=2e-3)
    assert rt.lengths["right_ankle"] == pytest.approx(0.3176, abs=2e-3)
    assert rt.lengths["left_wrist"] == pytest.approx(rt.lengths["right_wrist"], abs=1e-9)


def test_walk_residual_limits_and_smoothness(rt, walk):
    assert walk.q.shape == (127, rt.model.nq) and walk.fps == 100.0
    assert walk.joint_names == robot.joint_names(rt.model)
    # The targets are a scaled copy of the human with the robot's limb lengths, so they
    # are reachable but for fixed offsets that differ between the skeletons (hip and
    # shoulder placement): measured mean 2.7 mm, max 11.5 mm. A wrong frame or a sign
    # error in a Jacobian gives decimetres.
    summary = walk.residual_summary()
    assert summary["mean_m"] < 0.01
    assert summary["max_m"] < 0.03
    assert _within_limits(rt, walk)
    # Smooth at 100 frames/s: joint speeds of a walk (measured max 6.2 rad/s) and no
    # frame-to-frame flips of a straight limb's yaw (without the temporal term: 16 rad/s).
    v = np.diff(walk.joints, axis=0) * walk.fps
    a = np.diff(walk.joints, 2, axis=0) * walk.fps**2
    assert np.abs(v).max() < 10.0
    assert np.percentile(np.abs(a), 99) < 150.0
    # Feet on the ground: the lowest ankle of the robot is at its ankle height above the
    # sole (the human's lowest ankle is the ground level); scaling the pelvis height
    # instead put them 0.13 m under the floor.
    ankles = np.array(
        [rt.keypoint_positions(q)[[KP["right_ankle"], KP["left_ankle"]], 2] for q in walk.q]
    )
    assert ankles.min() == pytest.approx(retarget.ROBOT_ANKLE_HEIGHT, abs=0.01)
    assert np.percentile(ankles.min(axis=1), 90) < retarget.ROBOT_ANKLE_HEIGHT + 0.02
    # The base walks forward: the human pelvis travel scaled by the leg ratio (< 1).
    travel = walk.q[-1, 0] - walk.q[0, 0]
    assert 0.3 < travel < 1.2
    assert 0.5 < walk.meta["leg_scale"] < 0.9


def test_whole_body_tracks_the_scaled_skeleton(rt, walk):
    # Independent check of the reported residual: robot keypoints by forward kinematics.
    motion = mocap.load_deepmimic("humanoid3d_walk", fps=100.0)
    t = 60
    kp = rt.keypoint_positions(walk.q[t])
    # (the knee and ankle frames are not exactly on the knee axis: 3 um of change)
    shank = np.linalg.norm(kp[KP["right_ankle"]] - kp[KP["right_knee"]])
    assert shank == pytest.approx(rt.lengths["right_ankle"], abs=1e-4)
    # The shank points where the human's does (direction of the scaled skeleton).
    human = motion.keypoint("right_ankle")[t] - motion.keypoint("right_knee")[t]
    robot_dir = kp[KP["right_ankle"]] - kp[KP["right_knee"]]
    cos = human @ robot_dir / np.linalg.norm(human) / np.linalg.norm(robot_dir)
    assert cos > 0.99


@needs_holosoma
def test_seated_reach_demonstrations(rt, touch):
    assert len(touch) >= 10
    q_seated = rt.q_seated
    legs = [i for i, n in enumerate(rt.joint_names) if "hip" in n or "knee" in n or "ankle" in n]
    waist = rt.joint_names.index("waist_pitch_joint")
    wall_x = retarget.WALL_X
    for res in touch:
        assert res.mode == "seated_reach_right"
        # Seated: base and legs never move, the waist stays near its seated value.
        assert np.array_equal(res.q[:, :7], np.tile(q_seated[:7], (len(res.q), 1)))
        assert np.array_equal(res.joints[:, legs], np.tile(q_seated[7:][legs], (len(res.q), 1)))
        assert np.all(np.abs(res.joints[:, waist] - q_seated[7 + waist]) < 0.15)
        assert _within_limits(rt, res)
        # Residual: targets beyond reach are pulled in by the wall gain, so the elbow
        # is a compromise; measured mean 6-8 mm, max 28 mm over all bouts.
        s = res.residual_summary()
        assert s["mean_m"] < 0.015 and s["max_m"] < 0.04, res.name
        # The reach ends at the wall: fingertip sphere (r = 0.02 m) touching x = 0.63 m.
        tip_end = rt.frame_position(res.q[-1], robot.HAND_CONTACT_LINK)
        tip_start = rt.frame_position(res.q[0], robot.HAND_CONTACT_LINK)
        assert wall_x - robot.HAND_CONTACT_RADIUS - 0.03 < tip_end[0] < wall_x, res.name
        assert tip_end[0] >= tip_start[0] - 1e-3
        # Smooth: measured max 6 rad/s (the fastest crawling reaches, 2 m/s hand speed).
        v = np.diff(res.joints, axis=0) * res.fps
        a = np.diff(res.joints, 2, axis=0) * res.fps**2
        assert np.abs(v).max() < 10.0
        assert np.abs(a).max() < 200.0
    # The reaches differ (real repetitions, not copies): the right shoulder pitch at the
    # start spreads over more than 0.5 rad.
    sp = rt.joint_names.index("right_shoulder_pitch_joint")
    starts = [r.joints[0, sp] for r in touch]
    assert np.ptp(starts) > 0.5


def test_wall_posture_touches_the_wall(rt):
    q = rt.wall_posture("right")
    tip = rt.frame_position(q, robot.HAND_CONTACT_LINK)
    assert tip[0] == pytest.approx(
        retarget.WALL_X - robot.HAND_CONTACT_RADIUS + retarget.WALL_PRESS_DEPTH, abs=1e-4
    )
    assert np.all(q[7:] >= rt.lower) and np.all(q[7:] <= rt.upper)
    ql = rt.wall_posture("left")
    pin.framesForwardKinematics(rt.model, rt.data, ql)
    assert rt.data.oMf[rt.model.getFrameId("left_rubber_hand")].translation[1] > 0.1


def test_mirror_posture():
    m = retarget.mirror_posture(
        {"right_shoulder_roll_joint": -0.35, "right_elbow_joint": 1.2, "waist_yaw_joint": 0.1}
    )
    assert m == {"left_shoulder_roll_joint": 0.35, "left_elbow_joint": 1.2, "waist_yaw_joint": -0.1}


def test_arm_clearance_detects_the_hand_in_the_lap(rt):
    checker = retarget.ArmClearance()
    try:
        names = rt.joint_names
        x = rt.q_seated[7:].copy()
        for joint, value in (
            ("right_shoulder_pitch_joint", 0.3),
            ("right_shoulder_roll_joint", 0.2),
            ("right_elbow_joint", 0.5),
        ):
            x[names.index(joint)] = value  # forearm pressed down into the right thigh
        assert checker.min_distance(x[None], names, "right") < -0.03
        # The wall posture holds the arm well clear of the lap (capped at 5 cm).
        wall = rt.wall_posture("right")[7:]
        assert checker.min_distance(wall[None], names, "right") == pytest.approx(0.05)
    finally:
        checker.close()
