"""Task-space goals ("touch here"): IK on G1 and the validation of request goals."""

import numpy as np
import pytest

from motion_primitive_pkg.goals import RIGHT_ARM_JOINTS, GoalResolver, GoalSpec, ReachIK
from primitive_wbc.robot import SEATED_POSTURE, joint_limits, posture_vector


@pytest.fixture(scope="module")
def ik():
    return ReachIK()


@pytest.fixture(scope="module")
def start(ik):
    return posture_vector(
        ik.joint_names,
        {**SEATED_POSTURE, "right_shoulder_pitch_joint": -1.4, "right_elbow_joint": 1.2},
    )


def test_ik_reaches_wall_point_with_the_right_arm_only(ik, start):
    target = np.array([0.59, -0.16, 0.75])  # 2 cm before the wall (x = 0.63 - r)
    res = ik.solve(target, start)
    assert res.reached and res.error_m < 1e-3
    assert np.linalg.norm(ik.frame_position(res.posture) - target) < 1e-3
    arm = [ik.joint_names.index(j) for j in RIGHT_ARM_JOINTS]
    others = np.setdiff1d(np.arange(len(ik.joint_names)), arm)
    np.testing.assert_array_equal(res.posture[others], start[others])
    assert np.all(res.posture >= ik.lower) and np.all(res.posture <= ik.upper)


def test_ik_unreachable_respects_limits(ik, start):
    res = ik.solve(np.array([1.5, -0.2, 0.7]), start)  # 1 m beyond the arm
    assert not res.reached and res.error_m > 0.5
    assert np.all(res.posture >= ik.lower - 1e-12) and np.all(res.posture <= ik.upper + 1e-12)


def test_goal_resolver(ik, start):
    names = ik.joint_names
    lower, upper, _ = joint_limits(ik.model)
    resolver = GoalResolver(names, lower, upper, ik)
    layout = np.tile(start, (50, 1))
    goals = resolver.resolve(
        [
            GoalSpec(frame=-1, link="right_hand_contact", point=(0.59, -0.16, 0.75)),
            GoalSpec(frame=10, joint_names=("waist_pitch_joint",), positions=(0.3,)),
        ],
        50,
        layout,
    )
    assert goals[0].frame == 49 and len(goals[0].joints) == 7
    assert goals[1].frame == 10 and goals[1].joints == (names.index("waist_pitch_joint"),)
    bad = [
        (GoalSpec(frame=50, joint_names=("waist_pitch_joint",), positions=(0.3,)), "range"),
        (GoalSpec(joint_names=("waist_pitch_joint",), positions=(9.0,)), "limits"),
        (GoalSpec(link="right_hand_contact", point=(2.0, 0.0, 0.7)), "cannot reach"),
        (GoalSpec(link="torso_link", point=(0.5, 0.0, 0.7)), "no arm"),
        (GoalSpec(link="right_hand_contact", point=(np.nan, 0.0, 0.7)), "finite"),
    ]
    for spec, words in bad:
        with pytest.raises(ValueError, match=words):
            resolver.resolve([spec], 50, layout)
