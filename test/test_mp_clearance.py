"""Clearance of G1's arms (motion_primitive_pkg.clearance) and collision-free plans, no ROS."""

from dataclasses import replace

import numpy as np
import pytest

from motion_primitive_pkg.clearance import ClearanceModel
from primitive_wbc.robot import SEATED_POSTURE, posture_vector


@pytest.fixture(scope="module")
def model():
    return ClearanceModel()


@pytest.fixture(scope="module")
def seated(model):
    return posture_vector(model.joint_names, SEATED_POSTURE)


def test_seated_hands_rest_in_the_thighs(model, seated):
    """The seated posture's hands lie on the thighs: their hulls overlap the legs' (the
    simulator has no self-collision), which the plans must leave, not deepen."""
    d = model.distances(seated)
    k = int(np.argmin(d))
    assert d[k] < -0.01
    arm, body = model.pairs[k]
    assert arm.endswith("rubber_hand") and ("knee" in body or "hip" in body)
    # lifting the right forearm (elbow flexed to 1 rad) clears that hand from the knee
    lifted = seated.copy()
    lifted[model.joint_names.index("right_elbow_joint")] = 1.0
    k = model.pairs.index(("right_rubber_hand", "right_knee_link"))
    assert model.distances(lifted)[k] > model.distances(seated)[k] + 0.05


def test_gradient_matches_finite_differences(model, seated):
    """n^T (J_2(p2) - J_1(p1)) against central differences of the signed distance, for every
    pair within 5 cm of the seated posture (overlapping ones included)."""
    rng = np.random.default_rng(3)
    q = seated + rng.normal(0.0, 0.02, seated.shape)
    lin = model.linearize(q, below=0.05)
    assert len(lin.pairs) >= 5 and lin.distance_m.min() < 0.0
    eps = 1e-5
    fd = np.zeros_like(lin.gradient)
    for j in range(len(q)):
        e = np.zeros_like(q)
        e[j] = eps
        fd[:, j] = (
            model.distances(q + e)[list(lin.pairs)] - model.distances(q - e)[list(lin.pairs)]
        ) / (2 * eps)
    np.testing.assert_allclose(lin.gradient, fd, atol=1e-5)
    assert np.abs(lin.gradient).max() > 0.1  # m/rad: not all zero


def test_broad_phase_is_exact_near_and_a_bound_far(model, seated):
    q = seated.copy()
    q[model.joint_names.index("right_shoulder_pitch_joint")] = -1.2
    exact = model.distances(q)
    broad = model.distances(q, cutoff=0.05)
    near = exact < 0.05
    assert near.any() and (~near).any()
    np.testing.assert_allclose(broad[near], exact[near], atol=1e-12)
    assert np.all(broad[~near] <= exact[~near] + 1e-12)
    assert np.all(broad[~near] >= 0.05)


def test_references_skip_only_pairs_that_stay_far(model, seated):
    """A pair far at a nearby reference posture is not computed (its distance moves by at
    most lever @ |dq|): the near pairs come out as without references, the others stay
    lower bounds beyond the cutoff; and that bound holds between random nearby postures."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        q_ref = seated + rng.normal(0.0, 0.2, seated.shape)
        q = q_ref + rng.normal(0.0, 0.02, seated.shape)
        exact_ref, exact = model.distances(q_ref), model.distances(q)
        assert np.all(np.abs(exact - exact_ref) <= model._lever @ np.abs(q - q_ref) + 1e-9)
        d = model.distances(q, cutoff=0.03, references=[(q_ref, exact_ref)])
        near = exact < 0.03
        np.testing.assert_allclose(d[near], exact[near], atol=1e-8)
        assert np.all(d[~near] >= 0.03) and np.all(d[~near] <= exact[~near] + 1e-9)


# ---------------------------------------------------------------------- plans
@pytest.fixture(scope="module")
def planner(model):
    from motion_primitive_pkg.goals import ReachIK
    from motion_primitive_pkg.library import default_library
    from motion_primitive_pkg.plan import Planner, primitives_from_library

    lib = default_library()
    prims = primitives_from_library(lib)
    return Planner(prims, ReachIK(), np.random.default_rng(0), clearance_model=model)


@pytest.fixture(scope="module")
def cfg():
    from motion_primitive_pkg.server_config import ServerConfig
    from primitive_wbc.params import flatten, load_params

    return ServerConfig.from_params(flatten(load_params("primitive_server")))


def demo_request(name):
    from motion_primitive_pkg.plan import PlanRequest, RequestGoal
    from primitive_wbc.demo import WALL_NORMAL, wall_targets

    target = {t.name: t for t in wall_targets()}[name]
    goal = RequestGoal(frame=-1, link="right_hand_contact", point=target.point, normal=WALL_NORMAL)
    return target, PlanRequest(primitive="touch_right_hand", duration=3.0, goals=(goal,))


def plan_from_seat(planner, cfg, name, enabled):
    names = planner.ik.joint_names
    current = dict(zip(names, posture_vector(names, SEATED_POSTURE), strict=True))
    c = replace(cfg, clearance=replace(cfg.clearance, enabled=enabled))
    target, request = demo_request(name)
    return target, c, planner.plan(request, c, current=current)


def test_plan_without_the_term_collides(planner, cfg):
    """Today's plan (clearance off): the free left hand hangs ~9 cm into the seat."""
    _, c, plan = plan_from_seat(planner, cfg, "low", enabled=False)
    clear = planner.plan_clearance(plan, c)
    assert clear.distance_m < c.clearance.margin - c.clearance.tolerance
    assert clear.distance_m < -0.05


@pytest.fixture(scope="module")
def clear_plans(planner, cfg):
    """The demo's low and high plans from the seated posture with the clearance term (each
    ~8 s of CPU: planned once for the tests below)."""
    return {name: plan_from_seat(planner, cfg, name, enabled=True) for name in ("low", "high")}


@pytest.mark.parametrize("name", ["low", "high"])
def test_demo_plans_keep_clear_and_meet_the_goal(planner, clear_plans, name):
    """With the clearance term every arm link stays >= margin - tolerance from the seat, the
    wall and the body along the whole plan (transfer, motion, approach; rest contacts of the
    seated posture left, the touching hand and the wall excepted at the end), and the touch
    still lands on its point."""
    target, c, plan = clear_plans[name]
    clear = planner.plan_clearance(plan, c)
    assert clear.distance_m >= c.clearance.margin - c.clearance.tolerance, clear
    last = planner.posture_of(plan.joint_names, plan.z[-1])
    hand = planner.ik.frame_position(last, "right_hand_contact")
    np.testing.assert_allclose(hand, target.point, atol=c.ik_tolerance)
    assert plan.result.goal_error_max <= c.goal_tolerance


@pytest.mark.parametrize("name", ["low", "high"])
def test_corrected_transfer_and_creep_keep_the_transfer_bounds(planner, clear_plans, name):
    """The clearance-corrected transfer starts at rest at the current posture, keeps every
    joint <= transfer.max_speed and max_acceleration, and ends at rest at the motion's first
    frame; the creep corrected for the other arm keeps the same bounds (before: the
    correction lifted the hands out of their rest contacts at 7.3 rad/s, the creep's free end
    whipped the left wrist at 3 rad/s)."""
    from motion_primitive_pkg.transfer import peak_acceleration, peak_speed

    _, c, plan = clear_plans[name]
    fr, nt, nf = plan.frame_rate, plan.n_transfer, plan.n_frames
    transfer = plan.z[: nt + 1]  # the motion's first frame follows the transfer
    assert nt > 0 and plan.n_approach > 0
    seated = posture_vector(planner.ik.joint_names, SEATED_POSTURE)
    np.testing.assert_allclose(planner.posture_of(plan.joint_names, transfer[0]), seated, atol=1e-9)
    prim = planner.primitives["touch_right_hand"].joint_names
    moving = [prim.index(n) for n in plan.joint_names]
    np.testing.assert_allclose(transfer[-1], plan.result.z[0, moving], atol=1e-9)
    assert peak_speed(transfer, fr) <= c.transfer.max_speed
    assert peak_acceleration(transfer, fr) <= c.transfer.max_acceleration
    v = np.diff(transfer, axis=0) * fr
    assert np.abs(v[0]).max() < 0.05 and np.abs(v[-1]).max() < 0.05  # rad/s: at rest
    creep = plan.z[nt + nf - 1 :]  # from the pre-contact posture on
    assert peak_speed(creep, fr) <= c.transfer.max_speed
    assert peak_acceleration(creep, fr) <= c.transfer.max_acceleration


def test_server_scene_is_the_simulators(model, cfg):
    """primitive_server's seat and wall boxes (clearance.seat_box, wall_box) and the model's
    defaults are those of config/sim_bridge.yaml (its seat top moved 2 mm up once and the
    server's box stayed behind), and so is the seated pelvis pose."""
    from motion_primitive_pkg.clearance import SceneBoxes
    from primitive_wbc.params import load_params

    sim = load_params("sim_bridge")["scene"]
    scene = SceneBoxes.from_sim_bridge(sim)
    for boxes in (cfg.clearance.scene, SceneBoxes(), model.scene):
        np.testing.assert_allclose(boxes.seat, scene.seat, atol=1e-12)
        np.testing.assert_allclose(boxes.wall, scene.wall, atol=1e-12)
    base = load_params("primitive_server")["ik"]["base_position"]
    for b in (base, model.base[:3]):
        np.testing.assert_allclose(b, sim["robot"]["base_position"], atol=1e-12)


@pytest.mark.parametrize("duration, elbow", [(1.75, 1.0), (1.125, 0.5)])
def test_plans_with_the_term_keep_the_joint_limits(planner, cfg, duration, elbow):
    """The free arm's rest posture moved out of the seat pocket (clearance.project), the
    corrections and the synthesis with the term stay within the joint limits:
    test_properties' requests (an elbow goal, from the primitive's own start) once put the
    left wrist pitch 0.39 rad past its limit (the projected rest posture), and the left wrist
    roll 3.8 rad past its own (the synthesis, at the free last frame)."""
    from motion_primitive_pkg.plan import PlanRequest, RequestGoal
    from primitive_wbc.robot import joint_limits

    goal = RequestGoal(frame=-1, joint_names=("right_elbow_joint",), positions=(elbow,))
    request = PlanRequest(primitive="touch_right_hand", duration=duration, goals=(goal,))
    c = replace(cfg, clearance=replace(cfg.clearance, enabled=True))
    plan = planner.plan(request, c)
    lower, upper, _ = joint_limits(planner.ik.model)
    idx = [planner.ik.joint_names.index(n) for n in plan.joint_names]
    # rad: the limits are a penalty (LIMIT_WEIGHT) beside the clearance term's
    assert np.all(plan.z >= lower[idx] - 1e-3) and np.all(plan.z <= upper[idx] + 1e-3)


#: The seated G1 after the demo's 0.5 s of settling under the paper's QP (mode paper): q
#: (36,) of the free flyer (pelvis position m, quaternion x, y, z, w) and the 29 joints, rad,
#: as the in-process run (primitive_wbc.planned_touch) measured it. Within 8.1e-5 rad of the
#: seated posture, and the plan of the high touch from here is the one that stalled.
PAPER_SETTLED_Q = (
    -2.813804258039454e-06, -1.0620825378282461e-05, 0.47079843282699585,
    3.409624330308764e-05, -1.0354793623697178e-05, -7.20893376161414e-06, 0.999999999339128,
    -1.5012186262715335, 4.623782816433012e-05, 6.420165869256725e-05, 1.2720388541269336,
    0.22920628989003933, -6.635506367829376e-05, -1.5012810821424922, 5.048694252835288e-05,
    7.269342087783186e-05, 1.2721022891486196, 0.22913609183547778, 9.109862087593222e-06,
    5.924883685481906e-06, -2.8021042233626723e-05, 0.2500100435903041,
    -1.182849538369146e-06, 0.10001769363917508, -2.7750212141194086e-06,
    0.2999786797502044, -7.406096986964132e-06, 2.233404252290456e-05,
    2.590537071389379e-06, -2.41667174396705e-06, -0.09998350496352491,
    -3.7519047453941064e-06, 0.30000710136836656, 4.0007430724390723e-07,
    -3.0647087477823704e-05, 2.0744330987825542e-06,
)  # fmt: skip


def test_synthesis_with_the_term_moves_the_free_arm_from_its_rest(planner, cfg):
    """From the paper QP's settled posture the high touch's synthesis with the clearance term
    iterates and the free left arm moves with the primitive. Its first M-step (from the free
    arm's clear rest posture, constant) drove the arm into pairs the linearization did not
    hold; with at most 4 halvings (1/16 of the step) no step gained Psi, the synthesis kept
    its initial trajectory (0 iterations, -30 nats per frame, the left arm still), and the
    right arm's swing alone then lifted the right thigh off the seat under the paper's QP
    (twice, 48 ms): the pelvis re-seated 3.6 mrad pitched back and the hand stopped 0.5 mm
    short of the wall (the demo's paper_conditions run at the high target)."""
    names = planner.ik.joint_names
    q = np.asarray(PAPER_SETTLED_Q)
    current = dict(zip(names, q[7:], strict=True))
    target, request = demo_request("high")
    c = replace(cfg, clearance=replace(cfg.clearance, enabled=True))
    plan = planner.plan(request, c, current=current, base=q[:7].copy())
    assert plan.result.iterations > 0
    left = [k for k, n in enumerate(plan.joint_names) if n.startswith("left_")]
    motion = plan.z[plan.n_transfer : plan.n_transfer + plan.n_frames]
    assert np.ptp(motion[:, left], axis=0).max() > 0.1  # rad (the primitive's: 0.3-0.9)
    assert plan.result.log_likelihood / plan.n_frames > 0.0  # nats per frame (stalled: -30)
    clear = planner.plan_clearance(plan, c)
    assert clear.distance_m >= c.clearance.margin - c.clearance.tolerance, clear
