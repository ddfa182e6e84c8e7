"""The plan of a Synthesize request as a pure core (motion_primitive_pkg.plan), without ROS."""

import subprocess
import sys

import numpy as np
import pytest

from motion_primitive_pkg.goals import ReachIK
from motion_primitive_pkg.plan import (
    PlanError,
    Planner,
    PlanRequest,
    RequestGoal,
    primitives_from_library,
)
from motion_primitive_pkg.server_config import ServerConfig
from primitive_wbc.params import flatten, load_params
from primitive_wbc.robot import SEATED_POSTURE, posture_vector

#: The README's touch: 1 cm into the wall (sphere centre), with the wall's normal.
README_POINT = (0.62, -0.16, 0.70)


@pytest.fixture(scope="module")
def planner():
    from motion_primitive_pkg.library import default_library

    lib = default_library()
    prims = primitives_from_library(lib)
    return Planner(prims, ReachIK(), np.random.default_rng(0))


@pytest.fixture(scope="module")
def cfg():
    flat = {k: v for k, v in flatten(load_params("primitive_server")).items()}
    return ServerConfig.from_params(flat)


def touch_request(point=README_POINT, normal=(-1.0, 0.0, 0.0), **kw):
    goal = RequestGoal(frame=-1, link="right_hand_contact", point=point, normal=normal)
    return PlanRequest(primitive="touch_right_hand", goals=(goal,), **kw)


def test_plan_module_imports_no_ros():
    code = (
        "import sys, motion_primitive_pkg.plan; "
        "sys.exit(any(m.startswith('rclpy') for m in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_guarded_touch_from_the_seated_posture(planner, cfg):
    """Transfer from the seated posture, the motion, a guarded approach onto the point."""
    names = planner.ik.joint_names
    seated = posture_vector(names, SEATED_POSTURE)
    plan = planner.plan(touch_request(), cfg, current=dict(zip(names, seated, strict=True)))
    n = plan.n_transfer + plan.n_frames + plan.n_approach
    assert plan.z.shape == (n, len(plan.joint_names))
    assert plan.n_transfer > 0 and plan.n_approach > 0
    # it starts at the current posture and ends with the link on the point
    full = np.array([planner.posture_of(plan.joint_names, f) for f in (plan.z[0], plan.z[-1])])
    np.testing.assert_allclose(full[0], seated, atol=1e-9)
    hand = planner.ik.frame_position(full[1], "right_hand_contact")
    np.testing.assert_allclose(hand, README_POINT, atol=cfg.ik_tolerance)
    assert plan.result.goal_error_max <= cfg.goal_tolerance


@pytest.mark.parametrize(
    "request_, words",
    [
        (PlanRequest(primitive="nope"), "unknown primitive"),
        (PlanRequest(primitive="touch_right_hand", duration=-1.0), "duration"),
        (PlanRequest(primitive="touch_right_hand", init="zero"), "init"),
        (touch_request(point=(2.0, -0.16, 0.7)), "cannot reach"),
        (
            PlanRequest(
                primitive="touch_right_hand",
                goals=(
                    RequestGoal(
                        frame=10,
                        link="right_hand_contact",
                        point=README_POINT,
                        normal=(-1.0, 0.0, 0.0),
                    ),
                ),
            ),
            "last frame",
        ),
    ],
)
def test_bad_requests_name_the_problem(planner, cfg, request_, words):
    with pytest.raises(PlanError, match=words):
        planner.plan(request_, cfg)
