"""Core tests of the PyBullet world (no ROS): scene, model match, seated hold, contact wrenches."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pybullet as pb
import pytest

from primitive_wbc import robot
from primitive_wbc.params import config_dir
from sim_bridge_pkg import simulator as sm

G = 9.81
HOLD_STEPS = 5000  # 5 s of sim time at 1 kHz
SETTLE_STEPS = 1000  # the first 1 s: the PD deflects under the contact loads


@pytest.fixture(scope="module")
def world():
    w = sm.SimWorld(sm.load_scene_config())
    yield w
    w.close()


def seated_controller(w: sm.SimWorld, target: dict[str, float] | None = None) -> sm.GravityPD:
    """Gravity compensation + joint PD to the seated posture (or ``target`` on top of it)."""
    q_rest = w.state().q.copy()
    q_target = q_rest.copy()
    if target:
        for name, value in target.items():
            q_target[7 + w.joint_names.index(name)] = value
    kp, kd = sm.inertia_capped_gains(w.pin_model, [q_rest, q_target], w.dt)
    return sm.GravityPD(w.pin_model, q_target[7:], kp, kd)


@pytest.fixture(scope="module")
def seated_hold(world):
    """Run the 5 s seated hold once; return base positions (m, (N, 3)) and final wrenches."""
    world.reset()
    ctl = seated_controller(world)
    base = np.empty((HOLD_STEPS, 3))
    fz_sum = np.empty(HOLD_STEPS)
    for k in range(HOLD_STEPS):
        world.step(ctl(world.state()))
        base[k] = world.state().q[:3]
        if k == SETTLE_STEPS:
            q_settled = world.state().q.copy()
        fz_sum[k] = sum(c.force_world[2] for c in world.contact_wrenches().values())
    return {
        "base": base,
        "fz_sum": fz_sum,
        "q": world.state().q.copy(),
        "q_settled": q_settled,
        "base_settled": q_settled[:3],
        "wrenches": world.contact_wrenches(),
        "all": world.all_contacts(),
    }


def _lift(world: sm.SimWorld, dz: float) -> None:
    """Move the robot up by ``dz`` m, at rest (out of every contact)."""
    cid = world._client
    pos, orn = pb.getBasePositionAndOrientation(world.body, physicsClientId=cid)
    pb.resetBasePositionAndOrientation(
        world.body, [pos[0], pos[1], pos[2] + dz], orn, physicsClientId=cid
    )


def test_scene_builds(world):
    assert world.dt == pytest.approx(0.001)
    assert {"ground", "seat", "wall"} <= set(world.object_ids)
    assert world.joint_names == robot.joint_names(robot.load_pinocchio_model())
    assert len(world.joint_names) == 29
    # joints mapped by name: each PyBullet joint index carries the Pinocchio joint's name
    for name, j in zip(world.joint_names, world.pb_joint, strict=True):
        info = pb.getJointInfo(world.body, j, physicsClientId=world._client)
        assert info[1].decode() == name
    # torque control by name: a torque on one joint accelerates that joint, with its sign
    # (in the air: seated, the robot touches seat and ground from the start, and the contact
    # forces are not linear in tau)
    world.reset()
    _lift(world, 0.1)
    tau = np.zeros(29)
    k = world.joint_names.index("right_elbow_joint")
    tau[k] = 1.0
    world.step(tau)
    v_plus = world.state().v[6:].copy()
    np.testing.assert_array_equal(world.state().tau, tau)
    world.reset()
    _lift(world, 0.1)
    world.step(-tau)
    v_minus = world.state().v[6:]
    assert v_plus[k] > 1e-2
    np.testing.assert_allclose(v_minus, -v_plus, atol=1e-9)  # joint rates linear in tau
    # the default velocity motors are off: under zero torque the robot slumps on the seat
    world.reset()
    for _ in range(300):
        world.step(np.zeros(29))
    assert np.abs(world.state().q[7:] - world._q0).max() > 0.05
    world.reset()
    s = world.state()
    assert s.time == 0.0
    np.testing.assert_allclose(s.q[:3], world.config.base_position, atol=1e-9)
    np.testing.assert_allclose(
        s.q[7:], robot.posture_vector(world.joint_names, world.config.posture), atol=1e-9
    )


def test_wall_and_seat_geometry_from_yaml(world):
    cfg = world.config
    lo, hi = pb.getAABB(world.object_ids["wall"], -1, physicsClientId=world._client)
    assert lo[0] == pytest.approx(cfg.wall.x, abs=0.03)  # AABB margin of a few mm
    lo, hi = pb.getAABB(world.object_ids["seat"], -1, physicsClientId=world._client)
    assert hi[2] == pytest.approx(cfg.seat.top, abs=0.03)


def test_seated_supports_are_closed_at_the_initial_pose(world):
    """At the configured posture the pelvis rests on the seat, the thighs on its front edge
    and the soles on the ground, all within 0.1 mm: a controller that holds the posture
    exactly keeps all five supports loaded (issue 11: with the feet 16 mm above the ground
    the QP's foot forces could not exist and the ankles turned 0.2 rad)."""
    world.reset()
    supports = [n for n in world.contact_links if n != robot.HAND_CONTACT_LINK]
    assert len(supports) == 5
    gaps = {n: world.clearance(n) for n in supports}
    assert all(abs(g) < 1e-4 for g in gaps.values()), gaps
    # the feet flat: the ankle roll link level (hip + knee + ankle pitch = 0, roll 0)
    for side in ("left", "right"):
        _, R = world.link_pose(f"{side}_ankle_roll_link")
        assert R[2, 2] == pytest.approx(1.0, abs=1e-8)


def test_standing_scene_has_no_seat_or_wall():
    cfg = sm.load_scene_config(config_dir() / "sim_bridge_standing.yaml")
    with sm.SimWorld(cfg) as w:
        assert set(w.object_ids) == {"ground"}
        assert w.contact_links == [
            "left_ankle_roll_link",
            "right_ankle_roll_link",
            "right_hand_contact",
        ]


def test_total_mass_matches_pinocchio(world):
    model = robot.load_pinocchio_model()
    pin_mass = sum(model.inertias[j].mass for j in range(model.njoints))
    assert world.total_mass() == pytest.approx(pin_mass, abs=1e-6)
    assert pin_mass == pytest.approx(33.34, abs=0.01)


def test_extra_mass_knob():
    cfg = dataclasses.replace(sm.load_scene_config(), extra_mass={"torso_link": 3.0})
    with sm.SimWorld(cfg) as w:
        model = robot.load_pinocchio_model()
        pin_mass = sum(model.inertias[j].mass for j in range(model.njoints))
        assert w.total_mass() == pytest.approx(pin_mass + 3.0, abs=1e-6)
    with pytest.raises(ValueError, match="unknown links"):
        sm.SimWorld(dataclasses.replace(cfg, extra_mass={"no_such_link": 1.0}))


def test_step_rejects_bad_torque(world):
    with pytest.raises(ValueError):
        world.step(np.zeros(28))
    tau = np.zeros(29)
    tau[3] = np.nan
    with pytest.raises(ValueError):
        world.step(tau)


def test_link_poses_and_velocities_match_pinocchio(world):
    """Random state: every link frame agrees with Pinocchio's oMf; velocities with v."""
    rng = np.random.default_rng(7)
    world.reset()
    ctl = seated_controller(world)
    for _ in range(200):  # a moving, contacting state with base velocity
        world.step(ctl(world.state()) + rng.normal(0.0, 3.0, 29))
    s = world.state()
    model = world.pin_model
    data = model.createData()
    pin.forwardKinematics(model, data, s.q, s.v)
    pin.updateFramePlacements(model, data)
    assert np.abs(s.v).max() > 1e-2
    for name, idx in world.link_index.items():
        fid = model.getFrameId(name)
        p, R = world.link_pose(name)
        np.testing.assert_allclose(data.oMf[fid].translation, p, atol=1e-6, err_msg=name)
        np.testing.assert_allclose(data.oMf[fid].rotation, R, atol=1e-6, err_msg=name)
        if idx < 0:
            continue
        ls = pb.getLinkState(world.body, idx, computeLinkVelocity=1, physicsClientId=world._client)
        # PyBullet: linear velocity of the link's centre of mass, angular, world axes
        vel = pin.getFrameVelocity(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        com_offset = np.asarray(ls[0]) - data.oMf[fid].translation
        v_com = vel.linear + np.cross(vel.angular, com_offset)
        np.testing.assert_allclose(v_com, ls[6], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(vel.angular, ls[7], atol=1e-6, err_msg=name)


def test_seated_robot_stays_put(seated_hold, world):
    """5 s under gravity compensation + joint PD.

    Bounds: the rnea gravity torque ignores the contact forces, so the PD deflects under
    them in the first second (FACTS: ~16 mm; here ~14 mm and ~6 degrees of pelvis tilt,
    set by the PD gains). After that the base must not creep by more than 2 mm in 4 s:
    a tenth of the fingertip sphere's 20 mm radius, so a touch target stays a touch
    target; a robot sliding off the seat or tipping over moves centimetres.
    """
    base = seated_hold["base"]
    start = np.asarray(world.config.base_position)
    assert np.linalg.norm(base - start, axis=1).max() < 0.03
    assert np.linalg.norm(base[SETTLE_STEPS:] - base[SETTLE_STEPS], axis=1).max() < 2e-3
    assert np.linalg.norm(seated_hold["base_settled"][:3] - base[SETTLE_STEPS]) < 1e-12
    R = pin.Quaternion(np.asarray(seated_hold["q"][3:7])).matrix()
    R1 = pin.Quaternion(np.asarray(seated_hold["q_settled"][3:7])).matrix()
    assert np.degrees(np.arccos(np.clip(R[2, 2], -1, 1))) < 10.0
    # orientation creep after settling below 0.6 degrees (measured 0.47: roll 0.37, yaw
    # -0.28; below 0.2 before the seated supports were closed at the posture, issue 11: this PD's
    # gravity torques ignore the contacts, the thighs lift off the seat and the pelvis rests
    # on one vertex of its hull, which resists no yaw)
    assert np.degrees(np.linalg.norm(pin.log3(R1.T @ R))) < 0.6


def test_contacts_carry_the_weight(seated_hold, world):
    """Feet and seat contacts (pelvis + thighs) carry the weight within 2 %; nothing else."""
    weight = world.total_mass() * G
    wr = seated_hold["wrenches"]
    fz = sum(c.force_world[2] for c in wr.values())
    assert fz == pytest.approx(weight, rel=0.02)
    assert np.all(np.abs(seated_hold["fz_sum"][SETTLE_STEPS:] - weight) < 0.02 * weight)
    # both feet and the seat group (pelvis + thighs) carry a real share, the hand is free;
    # how the seat load splits between pelvis and thighs is the controller's job (FACTS)
    assert not wr[robot.HAND_CONTACT_LINK].in_contact
    for foot in ("left_ankle_roll_link", "right_ankle_roll_link"):
        assert wr[foot].force_world[2] > 0.1 * weight, foot
    seat = sum(
        wr[n].force_world[2]
        for n in ("pelvis_contour_link", "left_hip_yaw_link", "right_hip_yaw_link")
    )
    assert seat > 0.3 * weight
    # no link outside the configured set touches anything
    assert set(seated_hold["all"]) <= set(world.contact_links)
    # static: the horizontal forces balance (friction signs right), within 1 % of weight
    f_total = sum(c.force_world for c in wr.values())
    assert np.abs(f_total[:2]).max() < 0.01 * weight
    # local and world agree through the link rotation
    for link, c in wr.items():
        _, R = world.link_pose(link)
        np.testing.assert_allclose(R @ c.force_local, c.force_world, atol=1e-9)
        np.testing.assert_allclose(R @ c.torque_local, c.torque_world, atol=1e-9)


def test_hand_push_reads_back_as_the_pushed_force(world):
    """Press the fingertip into the wall with a known force through the arm's torques.

    The right arm's rows of the equation of motion at rest read
    ``g_arm(q) = tau_arm + J_arm^T f`` (the hand is the only contact on the arm), so with
    ``tau_arm = g_arm - J_arm^T f_des + N (PD)`` (N: null-space projector of J_arm) the
    static contact force is ``f = f_des`` exactly. ``J`` is the Jacobian of the contact
    point (the sphere's surface towards the wall), linear part, world axes.
    """
    world.reset()
    reach = robot.REACH_POSTURE
    ctl = seated_controller(world, reach)
    for _ in range(1500):  # PD into the reach posture: the fingertip lands on the wall
        world.step(ctl(world.state()))
    hand = world.contact_wrenches()[robot.HAND_CONTACT_LINK]
    assert hand.in_contact, "the reach posture must put the fingertip on the wall"

    model, data = world.pin_model, world.pin_model.createData()
    arm = [6 + world.joint_names.index(n) for n in world.joint_names if n.startswith("right_s")]
    arm += [6 + world.joint_names.index(n) for n in world.joint_names if n.startswith("right_e")]
    arm += [6 + world.joint_names.index(n) for n in world.joint_names if n.startswith("right_w")]
    assert len(arm) == 7
    fid = model.getFrameId(robot.HAND_CONTACT_LINK)
    f_des = np.array([-10.0, 2.0, -1.5])  # wall on hand, N: pushes back (-x), with friction
    r = np.array([robot.HAND_CONTACT_RADIUS, 0.0, 0.0])  # contact point from sphere centre
    forces, torques = [], []
    for k in range(2500):
        s = world.state()
        tau = ctl(s)
        pin.computeJointJacobians(model, data, s.q)
        pin.updateFramePlacements(model, data)
        J6 = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        J = (J6[:3] - pin.skew(r) @ J6[3:])[:, arm]  # point r off the frame origin
        N = np.eye(7) - np.linalg.pinv(J) @ J
        g = pin.computeGeneralizedGravity(model, data, s.q)[arm]
        pd = tau[np.array(arm) - 6] - g
        tau[np.array(arm) - 6] = g - J.T @ f_des + N @ pd
        world.step(tau)
        if k >= 2000:
            w = world.contact_wrenches()[robot.HAND_CONTACT_LINK]
            assert w.in_contact
            forces.append(w.force_world)
            torques.append(w.torque_world)
    f = np.mean(forces, axis=0)
    # within 2 % of |f_des| (0.21 N) per component
    np.testing.assert_allclose(f, f_des, atol=0.02 * np.linalg.norm(f_des))
    assert np.std(np.asarray(forces)[:, 0]) < 0.05 * np.linalg.norm(f_des)
    # moment about the sphere centre of a force at its surface point: r x f
    np.testing.assert_allclose(np.mean(torques, axis=0), np.cross(r, f), atol=2e-3)
    # no other link touches the wall
    wall = world.object_ids["wall"]
    touching = {
        c[3]
        for c in pb.getContactPoints(bodyA=world.body, bodyB=wall, physicsClientId=world._client)
    }
    assert touching == {world.link_index[robot.HAND_CONTACT_LINK]}


def test_wall_share_is_told_from_another_contact_of_the_hand():
    """The wall is instrumented like a force plate: of the fingertip's wrench, the part the
    wall exerts is reported apart (``plate_*``; /robot_state ``contacts.plate_wrenches``).
    With the fingertip pressed on the wall and a box pressed against it from below (as the
    seat's front or a thigh would meet the hand on its way), the wall's share is the sum
    over PyBullet's hand-wall contact points, the rest the box's, both well above 1 N;
    the seated supports get no wall share. (Before, the one total wrench of the hand could
    not tell the wall's first contacts from a collision on the way.)"""
    w = sm.SimWorld(sm.load_scene_config())
    try:
        assert w.force_plate == "wall"
        cid = {"physicsClientId": w._client}
        ctl = seated_controller(w, robot.REACH_POSTURE)
        for _ in range(1500):  # PD into the reach posture: the fingertip lands on the wall
            w.step(ctl(w.state()))
        hand = w.link_index[robot.HAND_CONTACT_LINK]
        centre = np.array(pb.getLinkState(w.body, hand, **cid)[4])
        r = robot.HAND_CONTACT_RADIUS
        # a thin box under the fingertip, its top 2 mm into the sphere, clear of the wall
        half = (0.02, 0.03, 0.005)
        top = centre[2] - r + 0.002
        box = pb.createMultiBody(
            0.0,
            pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, **cid),
            -1,
            [centre[0] - 0.015, centre[1], top - half[2]],
            **cid,
        )
        for _ in range(200):
            w.step(ctl(w.state()))
        wall = w.object_ids["wall"]

        def share(body):  # N, world: the force of ``body`` on the fingertip, point by point
            points = pb.getContactPoints(bodyA=w.body, bodyB=body, linkIndexA=hand, **cid)
            return np.sum([sm._contact_force(cp) for cp in points], axis=0), len(points)

        (f_wall, n_wall), (f_box, n_box) = share(wall), share(box)
        assert n_wall and n_box, "the fingertip must touch the wall and the box"
        assert np.linalg.norm(f_wall) > 1.0 and np.linalg.norm(f_box) > 1.0
        wr = w.contact_wrenches()
        tip = wr[robot.HAND_CONTACT_LINK]
        np.testing.assert_allclose(tip.plate_force_world, f_wall, atol=1e-9)
        np.testing.assert_allclose(tip.force_world - tip.plate_force_world, f_box, atol=1e-9)
        assert f_box[2] > 1.0  # the box pushes the fingertip up, the wall back (-x)
        assert f_wall[0] < -1.0
        for name, c in wr.items():
            if name != robot.HAND_CONTACT_LINK:
                assert not np.any(c.plate_force_world), name
        # the link-frame rows (what /robot_state carries) are the same shares, rotated
        n = len(w.contact_links)
        local, plate_local, plate_world = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
        w.contact_wrenches_into(local, plate_local=plate_local, plate_world=plate_world)
        i = w.contact_links.index(robot.HAND_CONTACT_LINK)
        R = np.array(pb.getMatrixFromQuaternion(pb.getLinkState(w.body, hand, **cid)[5]))
        R = R.reshape(3, 3)
        np.testing.assert_allclose(R @ plate_local[i, :3], f_wall, atol=1e-9)
        np.testing.assert_allclose(R @ plate_local[i, 3:], plate_world[i, 3:], atol=1e-9)
        np.testing.assert_allclose(R @ (local[i, :3] - plate_local[i, :3]), f_box, atol=1e-9)
    finally:
        w.close()


def test_scene_config_from_params_round_trip():
    cfg = sm.load_scene_config()
    assert cfg.wall.x == pytest.approx(0.63)
    assert cfg.seat.top == pytest.approx(0.3175)
    assert cfg.base_position == pytest.approx((0.0, 0.0, 0.4708))
    assert cfg.posture == robot.SEATED_POSTURE
    assert "pelvis_contour_link" in cfg.contact_links


def test_reduced_hull_within_tolerance():
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(11)
    pts = rng.normal(size=(3000, 3))
    pts = pts / np.linalg.norm(pts, axis=1, keepdims=True) * [0.05, 0.03, 0.1]  # ellipsoid, m
    tol = 1e-3
    red, faces = sm.reduced_hull(pts, tol)
    assert len(red) < 0.5 * len(ConvexHull(pts).vertices)
    assert faces.max() < len(red)
    hull = ConvexHull(red)
    outside = (pts @ hull.equations[:, :3].T + hull.equations[:, 3]).max(axis=1)
    assert outside.max() <= tol + 1e-12  # every point within tol of the reduced hull
    assert all(np.any(np.all(pts == r, axis=1)) for r in red)  # made of input points


def test_collision_setup_keeps_the_seated_contacts():
    """Reduced hulls + the colliding-link subset vs the original meshes on every link:
    the same support contacts and the same seated base pose after 1 s (within 1 mm)."""
    cfg = sm.load_scene_config()
    full = dataclasses.replace(cfg, collision_links=("all",), hull_tolerance=0.0)
    result = {}
    for key, c in (("configured", cfg), ("full", full)):
        with sm.SimWorld(c) as w:
            ctl = seated_controller(w)
            for _ in range(1000):
                w.step(ctl(w.state()))
            result[key] = (w.state().q[:3], set(w.all_contacts()), w.sim_urdf_path)
    assert result["configured"][2] != result["full"][2]  # the reduced-hull URDF is in use
    assert result["configured"][1] == result["full"][1]
    np.testing.assert_allclose(result["configured"][0], result["full"][0], atol=1e-3)
    with pytest.raises(ValueError, match="contact links must be in collision_links"):
        sm.SimWorld(dataclasses.replace(cfg, collision_links=("left_knee_link",)))


def test_safe_damping_is_stable_on_light_joints():
    """The bridge's timeout torque -d qdot: with d capped by the joint inertia the joint
    rates decay; the same damping uncapped (2 N m s/rad on every joint) blows up the wrists."""
    peak = {}
    for capped in (True, False):
        with sm.SimWorld(sm.load_scene_config()) as w:
            for _ in range(100):  # slump under zero torque: joints moving
                w.step(np.zeros(29))
            d = np.full(29, 2.0)
            if capped:
                d = sm.safe_damping_gains(w.pin_model, [w.initial_q()], w.dt, 2.0)
            v = []
            for _ in range(300):
                w.step(-d * w.state().v[6:])
                v.append(np.abs(w.state().v[6:]).max())
            peak[capped] = (max(v[:10]), max(v[-10:]))
    assert peak[True][1] < peak[True][0]  # decays
    assert peak[False][1] > 10 * peak[True][1]  # uncapped: the light joints oscillate


def _tilt_deg(q: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[3] ** 2 + q[4] ** 2), -1.0, 1.0))))


@pytest.mark.parametrize("case", ["seated", "mid-reach"])
def test_safe_hold_keeps_the_seated_robot_seated(case):
    """The bridge's safe torque when commands stop (SafeHold, config/sim_bridge.yaml hold):
    after a controller held the seated posture (or moved the arm towards the wall for 0.5 s)
    and stopped, 5 s of the hold alone: the base tilts < 5 deg, no joint is faster than
    10 rad/s, the joints stay within 0.1 rad of the posture of the stop, the pelvis stays on
    the seat; every torque within the URDF effort limits. (The former damping-only torque
    tilted the base by 56 / 170 deg: bench/bench_safe_hold.py.)"""
    from primitive_wbc.params import load_params

    hold_p = load_params("sim_bridge")["hold"]
    cfg = sm.load_scene_config()
    supports = [c for c in cfg.contact_links if c != robot.HAND_CONTACT_LINK]
    with sm.SimWorld(cfg) as w:
        q0 = w.initial_q()
        qr = q0.copy()
        for name, value in robot.REACH_POSTURE.items():
            qr[7 + w.joint_names.index(name)] = value
        ctl = seated_controller(w, robot.REACH_POSTURE if case == "mid-reach" else None)
        for _ in range(1000 if case == "seated" else 500):
            w.step(ctl(w.state()))
        gains = (hold_p["kp_max"], hold_p["kp_cap"], hold_p["kd_cap"])
        hold = sm.SafeHold(w.pin_model, [q0, qr], w.dt, w.effort_limit, *gains, supports)
        legs = [k for k, n in enumerate(w.joint_names) if n.split("_")[1] in ("hip", "knee")]
        assert not hold.compensated[legs].any() and hold.compensated.sum() == 17
        q, v = np.zeros(w.nq), np.zeros(w.nv)
        w.read_state(q, v)
        hold.capture(q)
        tilt0, z0 = _tilt_deg(q), q[2]
        tilt, speed = 0.0, 0.0
        for _ in range(5000):
            w.read_state(q, v)
            tau = hold.torque(q, v)
            assert np.all(np.abs(tau) <= w.effort_limit)
            w.step(tau)
            tilt = max(tilt, abs(_tilt_deg(q) - tilt0))
            speed = max(speed, float(np.abs(v[6:]).max()))
        w.read_state(q, v)
        assert tilt < 5.0 and speed < 10.0, (tilt, speed)
        assert np.abs(q[7:] - hold.q_hold).max() < 0.1
        assert abs(q[2] - z0) < 0.01  # m: still on the seat
