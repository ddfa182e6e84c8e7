"""PyBullet world of the paper's scene (section 4): G1 seated in front of a wall.

The pure core of ``sim_bridge`` (no rclpy import). A PyBullet world in DIRECT mode (GUI on
request) with a fixed 1 kHz step, ``setRealTimeSimulation(0)`` and an explicit
``physicsClientId`` on every call. The robot is G1 from example-robot-data, loaded from
:func:`primitive_wbc.robot.g1_files` (absolute meshes plus the fingertip contact link
``right_hand_contact``), with a floating base and all 29 joints torque controlled (the
default velocity motors are disabled, a torque is applied every step).

Conventions (the same as :mod:`primitive_wbc.topics`)
-----------------------------------------------------
- Joints are mapped by name between PyBullet and Pinocchio; every array of joint values
  here is in Pinocchio's order (:attr:`SimWorld.joint_names`).
- ``q`` (36,) and ``v`` (35,) follow Pinocchio's free-flyer convention: the base is the
  ``pelvis`` LINK frame (PyBullet reports the base's centre of mass; it is converted), the
  quaternion is x, y, z, w, and the base twist is expressed in the pelvis frame.
- Contact wrench of a link: the sum over PyBullet's contact points of the force the
  environment exerts on the link (normal force plus both lateral friction forces), applied
  at the contact point on the environment's surface (``positionOnB``); the moment is taken
  about the origin of the link frame. Reported in world axes and in the link frame. For the
  right hand the link is ``right_hand_contact``: its origin is the centre of the fingertip
  sphere (r = :data:`primitive_wbc.robot.HAND_CONTACT_RADIUS`, fixed to
  ``right_rubber_hand`` at :data:`primitive_wbc.robot.HAND_CONTACT_OFFSET`); the contact
  point is on the sphere's surface, one radius from that origin along the wall's normal.
  PyBullet flips the normal but not the friction directions when it reports a contact
  pair swapped; :func:`_contact_force` corrects it (tests: all contact forces of the
  seated robot sum to m g with zero horizontal part; a known push reads back).
- The wall is instrumented like a force plate (:data:`FORCE_PLATE`): of every contact
  link's wrench, the part the wall exerts is reported apart (``plate_*``), so that the
  hand's wall contact is told from what the hand meets on its way (the seat, a thigh).
- Torques are clipped to the URDF effort limits (``clip_torque``); the state's ``tau`` is
  the clipped torque, what the joints actually got.

The seated scene
----------------
G1 sits on a flat seat through three links: ``pelvis_contour_link`` (about half the
weight) and both thighs (``left/right_hip_yaw_link``, on the seat's front edge); the feet
carry the rest. The paper's "both hips" are therefore the group {pelvis, both thighs}, all
three are configured contact links, and the configured contacts carry all the weight.

Collision cost
--------------
G1's collision meshes are dense (up to 19 k triangles; hulls of up to 2000 vertices). The
simulation collides reduced hulls (:func:`reduced_hull`, within ``hull_tolerance`` of the
full hull) and only the links listed in ``collision_links``: together a step costs about
half as much, with the same contacts (see config/sim_bridge.yaml).

Model match with Pinocchio
--------------------------
Four G1 links have no ``<inertial>`` (PyBullet would give each 1 kg): their mass is set to
:data:`MASSLESS_KG`, so PyBullet's total mass equals Pinocchio's. Link and joint damping
are set to 0 (PyBullet's defaults are 0.04), since Pinocchio's model has none.
``extra_mass`` (per link, kg) makes links heavier in the simulation only: the model
mismatch knob of the robustness tests; the link's inertia tensor is scaled by the same
factor (same shape, denser material).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from primitive_wbc import params as wbc_params
from primitive_wbc import robot
from sim_bridge_pkg.bridge_config import SCHEMA

log = logging.getLogger(__name__)

#: Mass given to links without ``<inertial>`` in PyBullet, kg (Pinocchio treats them as 0).
MASSLESS_KG = 1e-9
#: Their inertia, kg m^2.
MASSLESS_INERTIA = 1e-12
#: The scene object instrumented like a force plate: its share of every contact link's
#: wrench is reported apart (the hand's wall contact told from what it meets on the way).
FORCE_PLATE = "wall"


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SurfaceConfig:
    """Contact properties of a static object (and the robot's links touching it).

    Attributes
    ----------
    friction : float
        Lateral (Coulomb) friction coefficient, dimensionless.
    restitution : float
        Coefficient of restitution, dimensionless.
    contact_stiffness : float
        Contact stiffness, N/m. ``<= 0``: PyBullet's rigid contact (ERP/constraint based).
    contact_damping : float
        Contact damping, N s/m (used only with a positive stiffness).
    """

    friction: float
    restitution: float
    contact_stiffness: float
    contact_damping: float

    @classmethod
    def from_flat(cls, flat: dict[str, Any], prefix: str) -> SurfaceConfig:
        """From the resolved flat parameters (:data:`bridge_config.SCHEMA`) under ``prefix``."""
        return cls(**{f.name: flat[f"{prefix}.{f.name}"] for f in fields(cls)})


@dataclass(frozen=True)
class SeatConfig:
    """The seat: a box (or two pads with a gap between them along y), top at ``top``.

    Attributes
    ----------
    enabled : bool
        False: no seat (standing scene).
    top : float
        Height of the seat's top face, m.
    x_min, x_max : float
        Back and front edges, m (world x; the robot faces +x).
    width : float
        Total width along y, m, centred on ``y``.
    y : float
        Centre of the seat along y, m.
    gap : float
        Width of a slot along x through the middle of the seat, m (0: one solid box). With
        a gap the seat is two pads, one under each thigh, and the pelvis does not touch it.
    surface : SurfaceConfig
        Friction and contact stiffness of the seat.
    """

    enabled: bool
    top: float
    x_min: float
    x_max: float
    width: float
    y: float
    gap: float
    surface: SurfaceConfig

    @classmethod
    def from_flat(cls, flat: dict[str, Any], prefix: str = "scene.seat") -> SeatConfig:
        return _box_from_flat(cls, flat, prefix)


@dataclass(frozen=True)
class WallConfig:
    """The wall in front of the robot: a static box whose front face is the plane x = ``x``.

    Attributes
    ----------
    enabled : bool
        False: no wall.
    x : float
        World x of the wall's face towards the robot, m.
    thickness, width, height : float
        Box size along x, y, z, m (bottom on the ground, centred on y = ``y``).
    y : float
        Centre along y, m.
    surface : SurfaceConfig
        Friction and contact stiffness of the wall.
    """

    enabled: bool
    x: float
    thickness: float
    width: float
    height: float
    y: float
    surface: SurfaceConfig

    @classmethod
    def from_flat(cls, flat: dict[str, Any], prefix: str = "scene.wall") -> WallConfig:
        return _box_from_flat(cls, flat, prefix)


def _box_from_flat(cls, flat: dict[str, Any], prefix: str):
    """A seat or wall config from the flat parameters under ``prefix`` (its surface too)."""
    values = {f.name: flat[f"{prefix}.{f.name}"] for f in fields(cls) if f.name != "surface"}
    return cls(**values, surface=SurfaceConfig.from_flat(flat, prefix))


@dataclass(frozen=True)
class SceneConfig:
    """Everything the world is built from (see ``config/sim_bridge.yaml`` for the values).

    Attributes
    ----------
    dt : float
        Physics step, s.
    gravity : float
        Gravity along world z, m/s^2 (negative: down).
    solver_iterations : int
        PyBullet constraint solver iterations per step.
    ground : SurfaceConfig
        The ground plane z = 0.
    seat : SeatConfig
    wall : WallConfig
    base_position : tuple[float, float, float]
        Initial position of the pelvis link frame in the world, m.
    base_rpy : tuple[float, float, float]
        Initial roll, pitch, yaw of the pelvis frame, rad.
    posture : dict[str, float]
        Initial joint angles by name, rad (joints not named are 0).
    contact_links : tuple[str, ...]
        Links whose contact wrenches are reported.
    robot_surface : SurfaceConfig
        Friction and stiffness of the robot's links.
    fingertip : SurfaceConfig
        Friction and compliance of the hand's contact link (G1's hand is rubber): replaces
        ``robot_surface`` on that link. Bullet puts the two bodies' contact stiffnesses in
        series (``1 / (1/k_a + 1/k_b)``; a body without one counts as rigid), so the
        fingertip's stiffness is the hand-wall contact's whatever the wall's.
    collision_links : tuple[str, ...]
        Robot links that collide with the environment; the others have no collision at
        all. ``("all",)``: every link with a collision shape. A cost trade-off: G1's
        collision meshes are dense (up to 19 k triangles) and each colliding link costs
        physics time every step, whether it touches anything or not.
    hull_tolerance : float
        m. PyBullet collides each mesh as its convex hull (G1's have up to 2000
        vertices). With a positive tolerance the simulation uses a reduced hull instead:
        the fewest hull vertices (greedy) whose hull lies within this distance inside the
        full hull, everywhere (see :func:`reduced_hull`). 0: the original meshes.
    extra_mass : dict[str, float]
        Mass added to links in the simulation only, kg (model mismatch knob).
    clip_torque : bool
        Clip commanded torques to the URDF effort limits (what the motors can do).
    gui : bool
        Open PyBullet's GUI (default DIRECT).
    """

    dt: float
    gravity: float
    solver_iterations: int
    ground: SurfaceConfig
    seat: SeatConfig
    wall: WallConfig
    base_position: tuple[float, float, float]
    base_rpy: tuple[float, float, float]
    posture: dict[str, float]
    contact_links: tuple[str, ...]
    robot_surface: SurfaceConfig
    fingertip: SurfaceConfig
    collision_links: tuple[str, ...]
    hull_tolerance: float
    extra_mass: dict[str, float]
    clip_torque: bool
    gui: bool

    @classmethod
    def from_params(cls, p: dict[str, Any] | None = None) -> SceneConfig:
        """Build from the nested ``scene`` mapping of a ``sim_bridge`` parameter file; what it
        leaves out takes the schema's default (:data:`bridge_config.SCHEMA`, the one source
        of defaults). :class:`primitive_wbc.params.ParameterError` names a bad value."""
        flat = SCHEMA.resolve(wbc_params.flatten(dict(p or {}), "scene."))
        return cls.from_flat(flat)

    @classmethod
    def from_flat(cls, flat: dict[str, Any]) -> SceneConfig:
        """Build from the resolved flat parameters of the node (:meth:`Schema.resolve`)."""

        def entries(prefix: str) -> dict[str, float]:
            n = len(prefix)
            return {k[n:]: float(v) for k, v in flat.items() if k.startswith(prefix)}

        return cls(
            dt=flat["scene.dt"],
            gravity=flat["scene.gravity"],
            solver_iterations=flat["scene.solver_iterations"],
            ground=SurfaceConfig.from_flat(flat, "scene.ground"),
            seat=SeatConfig.from_flat(flat),
            wall=WallConfig.from_flat(flat),
            base_position=tuple(flat["scene.robot.base_position"]),
            base_rpy=tuple(flat["scene.robot.base_rpy"]),
            posture=entries("scene.robot.posture."),
            contact_links=tuple(flat["scene.contact_links"]),
            robot_surface=SurfaceConfig.from_flat(flat, "scene.robot.surface"),
            fingertip=SurfaceConfig.from_flat(flat, "scene.robot.fingertip"),
            collision_links=tuple(flat["scene.robot.collision_links"]),
            hull_tolerance=flat["scene.robot.hull_tolerance"],
            extra_mass=entries("scene.extra_mass."),
            clip_torque=flat["scene.clip_torque"],
            gui=flat["scene.gui"],
        )


def load_scene_config(path: Path | str | None = None) -> SceneConfig:
    """The scene of ``config/sim_bridge.yaml`` (or of the ROS 2 parameter file ``path``)."""
    return SceneConfig.from_params(wbc_params.load_params("sim_bridge", path)["scene"])


# --------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotState:
    """The robot's state after a step.

    Attributes
    ----------
    time : float
        Sim time, s.
    q : np.ndarray, shape (36,)
        Pelvis link frame position in the world (m), quaternion x, y, z, w, then the 29
        joint angles in Pinocchio's order (rad).
    v : np.ndarray, shape (35,)
        Pelvis linear (m/s) and angular (rad/s) velocity in the pelvis frame, then the joint
        rates (rad/s).
    tau : np.ndarray, shape (29,)
        Joint torque applied during the last step (after clipping), N m.
    """

    time: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray


@dataclass(frozen=True)
class ContactWrench:
    """Total wrench the environment exerts on one contact link.

    Attributes
    ----------
    link : str
        Link name (= Pinocchio frame name).
    force_world : np.ndarray, shape (3,)
        Force, N, world axes.
    torque_world : np.ndarray, shape (3,)
        Moment about the link frame origin, N m, world axes.
    force_local, torque_local : np.ndarray, shape (3,)
        The same wrench in the link frame (what ``/contact_wrenches`` carries).
    in_contact : bool
        At least one contact point this step.
    n_points : int
        Number of contact points.
    plate_force_world, plate_torque_world : np.ndarray, shape (3,)
        The part of the wrench that the instrumented object (:attr:`SimWorld.force_plate`,
        the wall) exerts, N and N m about the link frame origin, world axes; the rest is
        from the other objects (seat, ground). Zero without such an object.
    """

    link: str
    force_world: np.ndarray
    torque_world: np.ndarray
    force_local: np.ndarray
    torque_local: np.ndarray
    in_contact: bool
    n_points: int
    plate_force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    plate_torque_world: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _quat_to_matrix(quat_xyzw) -> np.ndarray:
    return np.array(pb.getMatrixFromQuaternion(quat_xyzw)).reshape(3, 3)


def _rotate_inverse(
    qx: float, qy: float, qz: float, qw: float, x: float, y: float, z: float
) -> tuple[float, float, float]:
    """``R(q)^T p`` for a unit quaternion (x, y, z, w) and a vector p, in plain floats."""
    # p' = p + 2 w' (u' x p) + 2 u' x (u' x p), with the conjugate (u' = -u, w' = w)
    ux, uy, uz = -qx, -qy, -qz
    tx, ty, tz = 2.0 * (uy * z - uz * y), 2.0 * (uz * x - ux * z), 2.0 * (ux * y - uy * x)
    return (
        x + qw * tx + uy * tz - uz * ty,
        y + qw * ty + uz * tx - ux * tz,
        z + qw * tz + ux * ty - uy * tx,
    )


def _contact_force(cp: tuple) -> tuple[float, float, float]:
    """Force (N, world) that body B exerts on body A at one PyBullet contact point.

    ``normalForce * contactNormalOnB + s (f1 d1 + f2 d2)``. When PyBullet reports a contact
    with A and B swapped relative to its internal manifold, it flips the normal but not the
    lateral friction directions (checked on a box pushed on a plane, both creation orders).
    The internal frame is right-handed, ``d1 x d2 = n``, so ``s = sign((d1 x d2) . n)``
    restores the friction on A. Plain floats: this runs for every point at 1 kHz.
    """
    nx, ny, nz = cp[7]
    ax, ay, az = cp[11]
    bx, by, bz = cp[13]
    fn, f1, f2 = cp[9], cp[10], cp[12]
    handed = (ay * bz - az * by) * nx + (az * bx - ax * bz) * ny + (ax * by - ay * bx) * nz
    if handed < 0.0:
        f1, f2 = -f1, -f2
    return (
        fn * nx + f1 * ax + f2 * bx,
        fn * ny + f1 * ay + f2 * by,
        fn * nz + f1 * az + f2 * bz,
    )


# --------------------------------------------------------------------------------------
# Collision hulls
# --------------------------------------------------------------------------------------


def _stl_vertices(path: Path) -> np.ndarray:
    """Vertices (m, (n, 3)) of a binary STL file (the format of G1's meshes)."""
    data = Path(path).read_bytes()
    n = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
    if 84 + 50 * n != len(data):
        raise ValueError(f"{path}: not a binary STL")
    tri = np.dtype([("normal", "<3f4"), ("v", "<9f4"), ("attr", "<u2")])
    return np.frombuffer(data, dtype=tri, count=n, offset=84)["v"].reshape(-1, 3).astype(float)


def reduced_hull(vertices: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """A convex hull with few vertices within ``tolerance`` of the full convex hull.

    Greedy: start from the extreme vertices along the 26 axis and diagonal directions,
    then repeatedly add the full-hull vertex farthest outside the current hull, until no
    full-hull vertex lies more than ``tolerance`` outside. The reduced hull is inside the
    full one (its vertices are full-hull vertices), so it is at most ``tolerance`` smaller
    in every direction.

    Parameters
    ----------
    vertices : np.ndarray, shape (n, 3)
        Mesh vertices, m.
    tolerance : float
        Largest allowed distance of the full hull outside the reduced hull, m.

    Returns
    -------
    points : np.ndarray, shape (k, 3)
        Vertices of the reduced hull, m.
    faces : np.ndarray, shape (f, 3)
        Its triangles, indices into ``points``.
    """
    from scipy.spatial import ConvexHull

    full = vertices[ConvexHull(vertices).vertices]
    dirs = np.array(
        [(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if x or y or z],
        dtype=float,
    )
    chosen = set(int(i) for i in np.argmax(full @ dirs.T, axis=0))
    while True:
        idx = sorted(chosen)
        hull = ConvexHull(full[idx])
        outside = (full @ hull.equations[:, :3].T + hull.equations[:, 3]).max(axis=1)
        worst = int(np.argmax(outside))
        if outside[worst] <= tolerance:
            return full[idx], hull.simplices
        chosen.add(worst)


def sim_urdf(urdf: Path, hull_tolerance: float) -> Path:
    """The URDF PyBullet loads: ``urdf`` with each collision mesh replaced by its reduced
    hull (:func:`reduced_hull`, written once as OBJ files to the cache directory).

    ``hull_tolerance <= 0`` returns ``urdf`` itself. Visual meshes, inertias and
    kinematics are unchanged.
    """
    import hashlib
    import os
    import re

    if hull_tolerance <= 0.0:
        return Path(urdf)
    text = Path(urdf).read_text()
    key = hashlib.sha256(f"{text}|{hull_tolerance:.6g}".encode()).hexdigest()[:12]
    out_dir = robot.cache_dir() / f"sim_hulls_{key}"
    out = out_dir / "robot.urdf"
    if out.is_file():
        return out
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp_suffix = f".tmp{os.getpid()}"

    def replace_mesh(match: re.Match) -> str:
        mesh = Path(match.group(1))
        obj = out_dir / f"{mesh.stem}.obj"
        if not obj.is_file():
            points, faces = reduced_hull(_stl_vertices(mesh), hull_tolerance)
            lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in points]
            lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
            tmp = obj.with_suffix(tmp_suffix)
            tmp.write_text("\n".join(lines) + "\n")
            tmp.replace(obj)
        return f'filename="{obj}"'

    def replace_collision(block: re.Match) -> str:
        return re.sub(r'filename="([^"]+\.(?:STL|stl))"', replace_mesh, block.group(0))

    text = re.sub(r"<collision>.*?</collision>", replace_collision, text, flags=re.S)
    tmp = out.with_suffix(tmp_suffix)
    tmp.write_text(text)
    tmp.replace(out)
    log.info("wrote %s (collision hulls within %.4f m)", out, hull_tolerance)
    return out


# --------------------------------------------------------------------------------------
# World
# --------------------------------------------------------------------------------------


class SimWorld:
    """The PyBullet world: ground, seat, wall and the torque-controlled G1.

    Parameters
    ----------
    config : SceneConfig
        Scene description.
    gui : bool
        Open PyBullet's GUI instead of DIRECT mode (also if ``config.gui``).
    """

    def __init__(self, config: SceneConfig, gui: bool = False):
        self.config = config
        self.dt: float = float(config.dt)
        self._client = pb.connect(pb.GUI if (gui or config.gui) else pb.DIRECT)
        self._cid = {"physicsClientId": self._client}
        self._closed = False
        try:
            self._build()
        except Exception:
            self.close()
            raise

    # ---- construction -----------------------------------------------------------------

    def _build(self) -> None:
        cfg, cid = self.config, self._cid
        pb.resetSimulation(**cid)
        pb.setRealTimeSimulation(0, **cid)
        pb.setGravity(0.0, 0.0, cfg.gravity, **cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.dt, numSolverIterations=cfg.solver_iterations, **cid
        )
        self.object_ids: dict[str, int] = {}
        self._build_static_objects()

        files = robot.g1_files()
        #: The robot's URDF (what /robot_description carries and Pinocchio loads).
        self.urdf_path: Path = files.urdf
        #: The URDF PyBullet loads: the same, with reduced collision hulls.
        self.sim_urdf_path: Path = sim_urdf(files.urdf, cfg.hull_tolerance)
        self.pin_model = robot.load_pinocchio_model(files.urdf)
        self.joint_names: list[str] = robot.joint_names(self.pin_model)
        self.nq, self.nv, self.nj = self.pin_model.nq, self.pin_model.nv, len(self.joint_names)
        self.body = pb.loadURDF(
            str(self.sim_urdf_path),
            list(cfg.base_position),
            pb.getQuaternionFromEuler(cfg.base_rpy),
            useFixedBase=False,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            **cid,
        )
        body = self.body
        self.link_index: dict[str, int] = {}
        joint_index: dict[str, int] = {}
        for j in range(pb.getNumJoints(body, **cid)):
            info = pb.getJointInfo(body, j, **cid)
            self.link_index[info[12].decode()] = j
            if info[2] in (pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC):
                joint_index[info[1].decode()] = j
        self.link_index[pb.getBodyInfo(body, **cid)[0].decode()] = -1
        missing = set(self.joint_names) - set(joint_index)
        if missing or len(joint_index) != self.nj:
            raise RuntimeError(f"PyBullet and Pinocchio joints differ: {sorted(missing)}")
        #: PyBullet joint index of each joint in Pinocchio order.
        self.pb_joint: list[int] = [joint_index[n] for n in self.joint_names]
        unknown = [n for n in cfg.contact_links if n not in self.link_index]
        if unknown:
            raise ValueError(f"unknown contact links: {unknown}")
        self.contact_links: list[str] = list(cfg.contact_links)
        self._contact_row = {self.link_index[n]: i for i, n in enumerate(self.contact_links)}
        #: The object instrumented like a force plate (its share of every contact link's
        #: wrench is reported apart, :meth:`contact_wrenches_into`): the wall, "" without.
        self.force_plate: str = FORCE_PLATE if FORCE_PLATE in self.object_ids else ""
        self._plate_body = self.object_ids.get(self.force_plate)
        unknown = set(cfg.extra_mass) - set(self.link_index)
        if unknown:
            raise ValueError(f"extra_mass: unknown links {sorted(unknown)}")
        unknown = set(cfg.posture) - set(self.joint_names)
        if unknown:
            raise ValueError(f"posture: unknown joints {sorted(unknown)}")

        self._set_dynamics()
        self._set_collisions()
        # Torque control: disable the default velocity motors once.
        pb.setJointMotorControlArray(
            body,
            self.pb_joint,
            pb.VELOCITY_CONTROL,
            targetVelocities=[0.0] * self.nj,
            forces=[0.0] * self.nj,
            **cid,
        )
        _, _, effort = robot.joint_limits(self.pin_model)
        self.effort_limit: np.ndarray = np.asarray(effort, dtype=float)
        # base inertial frame in the pelvis link frame, and its inverse
        info = pb.getDynamicsInfo(body, -1, **cid)
        self._inertial_pos, self._inertial_orn = info[3], info[4]
        self._inv_inertial_pos, self._inv_inertial_orn = pb.invertTransform(info[3], info[4])
        self._tau = np.zeros(self.nj)
        self._tau_list = [0.0] * self.nj
        self._steps = 0
        self._q0 = np.zeros(self.nj)
        for k, n in enumerate(self.joint_names):
            self._q0[k] = cfg.posture.get(n, 0.0)
        self.reset()
        log.info(
            "SimWorld: G1 %d joints, mass %.4f kg, contacts %s, seat %s, wall %s",
            self.nj,
            self.total_mass(),
            self.contact_links,
            cfg.seat.enabled,
            cfg.wall.enabled,
        )

    def _static_box(self, name: str, half: tuple, center: tuple, surface: SurfaceConfig) -> int:
        cid = self._cid
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half), **cid)
        vis = -1
        if self.config.gui:
            vis = pb.createVisualShape(
                pb.GEOM_BOX, halfExtents=list(half), rgbaColor=[0.6, 0.5, 0.4, 1.0], **cid
            )
        body = pb.createMultiBody(0.0, col, vis, list(center), **cid)
        self._apply_surface(body, -1, surface)
        self.object_ids[name] = body
        return body

    def _apply_surface(self, body: int, link: int, s: SurfaceConfig) -> None:
        kw: dict[str, float] = {"lateralFriction": s.friction, "restitution": s.restitution}
        if s.contact_stiffness > 0.0:
            kw["contactStiffness"] = s.contact_stiffness
            kw["contactDamping"] = s.contact_damping
        pb.changeDynamics(body, link, **kw, **self._cid)

    def _build_static_objects(self) -> None:
        cfg, cid = self.config, self._cid
        col = pb.createCollisionShape(pb.GEOM_PLANE, **cid)
        ground = pb.createMultiBody(0.0, col, -1, [0.0, 0.0, 0.0], **cid)
        self._apply_surface(ground, -1, cfg.ground)
        self.object_ids["ground"] = ground
        s = cfg.seat
        if s.enabled:
            hx, hz = 0.5 * (s.x_max - s.x_min), 0.5 * s.top
            cx = 0.5 * (s.x_max + s.x_min)
            if s.gap > 0.0:
                pad = 0.5 * (s.width - s.gap)
                if pad <= 0.0:
                    raise ValueError("seat.gap must be smaller than seat.width")
                for side, sign in (("left", 1.0), ("right", -1.0)):
                    cy = s.y + sign * 0.5 * (s.gap + pad)
                    self._static_box(f"seat_{side}", (hx, 0.5 * pad, hz), (cx, cy, hz), s.surface)
            else:
                self._static_box("seat", (hx, 0.5 * s.width, hz), (cx, s.y, hz), s.surface)
        w = cfg.wall
        if w.enabled:
            half = (0.5 * w.thickness, 0.5 * w.width, 0.5 * w.height)
            center = (w.x + 0.5 * w.thickness, w.y, 0.5 * w.height)
            self._static_box("wall", half, center, w.surface)

    def _set_dynamics(self) -> None:
        cfg, cid, body = self.config, self._cid, self.body
        for name, link in self.link_index.items():
            info = pb.getDynamicsInfo(body, link, **cid)
            mass, inertia = info[0], info[2]
            kw: dict[str, Any] = {"linearDamping": 0.0, "angularDamping": 0.0}
            if link >= 0:
                kw["jointDamping"] = 0.0
            if name in self._links_without_inertial():
                mass, inertia = MASSLESS_KG, (MASSLESS_INERTIA,) * 3
            extra = cfg.extra_mass.get(name, 0.0)
            if extra != 0.0:
                if mass + extra <= 0.0:
                    raise ValueError(f"extra_mass makes {name} massless")
                scale = (mass + extra) / mass
                mass, inertia = mass + extra, tuple(scale * i for i in inertia)
            kw["mass"] = mass
            kw["localInertiaDiagonal"] = list(inertia)
            pb.changeDynamics(body, link, **kw, **cid)
            fingertip = name == robot.HAND_CONTACT_LINK
            self._apply_surface(body, link, cfg.fingertip if fingertip else cfg.robot_surface)

    def _set_collisions(self) -> None:
        links = self.config.collision_links
        if tuple(links) == ("all",):
            self.colliding_links = sorted(self.link_index)
            return
        unknown = set(links) - set(self.link_index)
        if unknown:
            raise ValueError(f"collision_links: unknown links {sorted(unknown)}")
        missing = set(self.contact_links) - set(links)
        if missing:
            raise ValueError(f"contact links must be in collision_links: {sorted(missing)}")
        for name, idx in self.link_index.items():
            if name not in links:
                pb.setCollisionFilterGroupMask(self.body, idx, 0, 0, **self._cid)
        self.colliding_links = sorted(links)

    def _links_without_inertial(self) -> set[str]:
        if not hasattr(self, "_no_inertial"):
            import xml.etree.ElementTree as ET

            root = ET.parse(self.urdf_path).getroot()
            self._no_inertial = {
                lk.get("name") for lk in root.findall("link") if lk.find("inertial") is None
            }
        return self._no_inertial

    # ---- API --------------------------------------------------------------------------

    def initial_q(self) -> np.ndarray:
        """The configured initial configuration q, (36,) (what :meth:`reset` sets)."""
        q = np.zeros(self.nq)
        q[0:3] = self.config.base_position
        q[3:7] = pb.getQuaternionFromEuler(self.config.base_rpy)
        q[7:] = self._q0
        return q

    def total_mass(self) -> float:
        """Total mass of the robot in PyBullet, kg (includes ``extra_mass``)."""
        return float(
            sum(pb.getDynamicsInfo(self.body, k, **self._cid)[0] for k in self.link_index.values())
        )

    @property
    def time(self) -> float:
        """Sim time, s (steps since reset times dt)."""
        return self._steps * self.dt

    @property
    def steps(self) -> int:
        """Number of steps since the last reset."""
        return self._steps

    def reset(self) -> None:
        """Put the robot back in its initial posture at rest, sim time 0, zero torque."""
        cfg, cid, body = self.config, self._cid, self.body
        orn = pb.getQuaternionFromEuler(cfg.base_rpy)
        com_pos, com_orn = pb.multiplyTransforms(
            list(cfg.base_position), orn, self._inertial_pos, self._inertial_orn
        )
        pb.resetBasePositionAndOrientation(body, com_pos, com_orn, **cid)
        pb.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], **cid)
        for k, j in enumerate(self.pb_joint):
            pb.resetJointState(body, j, float(self._q0[k]), 0.0, **cid)
        self._tau[:] = 0.0
        self._steps = 0
        # contact points reflect the last step; recompute for the reset pose
        pb.performCollisionDetection(**cid)

    def step(self, tau: np.ndarray) -> None:
        """Apply joint torques for one step of ``dt``.

        Parameters
        ----------
        tau : np.ndarray, shape (29,)
            Joint torques, N m, in :attr:`joint_names` order. Clipped to the URDF effort
            limits if ``config.clip_torque``.
        """
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.nj,):
            raise ValueError(f"tau must have shape ({self.nj},), got {tau.shape}")
        if not np.all(np.isfinite(tau)):
            raise ValueError("tau must be finite")
        if self.config.clip_torque:
            np.clip(tau, -self.effort_limit, self.effort_limit, out=self._tau)
        else:
            self._tau[:] = tau
        pb.setJointMotorControlArray(
            self.body, self.pb_joint, pb.TORQUE_CONTROL, forces=self._tau.tolist(), **self._cid
        )
        pb.stepSimulation(**self._cid)
        self._steps += 1

    def state(self) -> RobotState:
        """The state after the last step (see :class:`RobotState`)."""
        q = np.empty(self.nq)
        v = np.empty(self.nv)
        self.read_state(q, v)
        return RobotState(time=self.time, q=q, v=v, tau=self._tau.copy())

    @property
    def applied_torque(self) -> np.ndarray:
        """Torque applied in the last step, N m, (29,) (a read-only view, no copy)."""
        view = self._tau.view()
        view.flags.writeable = False
        return view

    def read_state(self, q: np.ndarray, v: np.ndarray) -> None:
        """Write the state into preallocated ``q`` (36,) and ``v`` (35,) (no allocation of
        result arrays; for the 1 kHz loop). Same conventions as :class:`RobotState`."""
        cid, body = self._cid, self.body
        com_pos, com_orn = pb.getBasePositionAndOrientation(body, **cid)
        (px, py, pz), (qx, qy, qz, qw) = pb.multiplyTransforms(
            com_pos, com_orn, self._inv_inertial_pos, self._inv_inertial_orn
        )
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)  # PyBullet drifts by ~1e-8
        qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
        (vx, vy, vz), (wx, wy, wz) = pb.getBaseVelocity(body, **cid)
        # velocity of the link frame origin: v_com + omega x (p_link - p_com)
        rx, ry, rz = px - com_pos[0], py - com_pos[1], pz - com_pos[2]
        vx, vy, vz = vx + wy * rz - wz * ry, vy + wz * rx - wx * rz, vz + wx * ry - wy * rx
        q[0], q[1], q[2], q[3], q[4], q[5], q[6] = px, py, pz, qx, qy, qz, qw
        v[0:3] = _rotate_inverse(qx, qy, qz, qw, vx, vy, vz)  # in the pelvis frame
        v[3:6] = _rotate_inverse(qx, qy, qz, qw, wx, wy, wz)
        for k, s in enumerate(pb.getJointStates(body, self.pb_joint, **cid)):
            q[7 + k] = s[0]
            v[6 + k] = s[1]

    def _link_origin(self, idx: int) -> tuple[tuple, tuple]:
        """World position and quaternion (x, y, z, w) of the URDF frame of link ``idx``."""
        if idx < 0:
            com_pos, com_orn = pb.getBasePositionAndOrientation(self.body, **self._cid)
            return pb.multiplyTransforms(
                com_pos, com_orn, self._inv_inertial_pos, self._inv_inertial_orn
            )
        ls = pb.getLinkState(self.body, idx, computeForwardKinematics=1, **self._cid)
        return ls[4], ls[5]

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """World position (m, (3,)) and rotation matrix ((3, 3)) of a URDF link frame."""
        idx = self.link_index[link]
        if idx < 0:
            q = self.state().q
            return q[0:3].copy(), _quat_to_matrix(q[3:7])
        ls = pb.getLinkState(self.body, idx, computeForwardKinematics=1, **self._cid)
        return np.asarray(ls[4]), _quat_to_matrix(ls[5])

    def contact_wrenches(self) -> dict[str, ContactWrench]:
        """Wrench of the environment on every configured contact link (see module doc)."""
        out: dict[str, ContactWrench] = {}
        world = np.zeros((len(self.contact_links), 6))
        local = np.zeros((len(self.contact_links), 6))
        plate = np.zeros((len(self.contact_links), 6))
        counts = self.contact_wrenches_into(local, world, plate_world=plate)
        for i, name in enumerate(self.contact_links):
            out[name] = ContactWrench(
                name,
                world[i, :3].copy(),
                world[i, 3:].copy(),
                local[i, :3].copy(),
                local[i, 3:].copy(),
                counts[i] > 0,
                counts[i],
                plate[i, :3].copy(),
                plate[i, 3:].copy(),
            )
        return out

    def contact_wrenches_into(
        self,
        local: np.ndarray,
        world: np.ndarray | None = None,
        plate_local: np.ndarray | None = None,
        plate_world: np.ndarray | None = None,
    ) -> list[int]:
        """Write the contact wrenches into preallocated arrays (for the 1 kHz loop).

        Parameters
        ----------
        local : np.ndarray, shape (n_contact_links, 6)
            Out: force (N) and moment about the link origin (N m), link frame, one row per
            :attr:`contact_links` entry.
        world : np.ndarray, shape (n_contact_links, 6), optional
            Out: the same in world axes.
        plate_local, plate_world : np.ndarray, shape (n_contact_links, 6), optional
            Out: the part of each that the instrumented object (:attr:`force_plate`, the
            wall) exerts, link frame / world axes (zero without such an object): a force
            plate's reading, split by link.

        Returns
        -------
        list of int
            Number of contact points per contact link.
        """
        cid, body = self._cid, self.body
        points = [
            cp  # not self-collision (disabled by default), on a contact link
            for cp in pb.getContactPoints(bodyA=body, **cid)
            if cp[2] != body and cp[3] in self._contact_row
        ]
        # the frames of the links in contact, in one call (the base's from its pose)
        in_contact = sorted({cp[3] for cp in points})
        links = [k for k in in_contact if k >= 0]
        origins = {}
        if links:
            states = pb.getLinkStates(body, links, computeForwardKinematics=1, **cid)
            origins = {k: (ls[4], ls[5]) for k, ls in zip(links, states, strict=True)}
        if in_contact and in_contact[0] < 0:
            origins[-1] = self._link_origin(-1)
        acc: dict[int, list[float]] = {}
        plate_body = self._plate_body
        for cp in points:
            link = cp[3]
            a = acc.get(link)
            if a is None:
                (ox, oy, oz), orn = origins[link]
                a = acc[link] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, ox, oy, oz, orn, None]
            fx, fy, fz = _contact_force(cp)
            px, py, pz = cp[6]
            rx, ry, rz = px - a[7], py - a[8], pz - a[9]
            mx, my, mz = ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx
            a[0] += fx
            a[1] += fy
            a[2] += fz
            a[3] += mx
            a[4] += my
            a[5] += mz
            a[6] += 1
            if cp[2] == plate_body:  # the instrumented object's share, apart
                p = a[11]
                if p is None:
                    p = a[11] = [0.0] * 6
                p[0] += fx
                p[1] += fy
                p[2] += fz
                p[3] += mx
                p[4] += my
                p[5] += mz
        local[:] = 0.0
        if world is not None:
            world[:] = 0.0
        if plate_local is not None:
            plate_local[:] = 0.0
        if plate_world is not None:
            plate_world[:] = 0.0
        counts = [0] * len(self.contact_links)
        for link, a in acc.items():
            i = self._contact_row[link]
            counts[i] = a[6]
            qx, qy, qz, qw = a[10]
            n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
            local[i, :3] = _rotate_inverse(qx, qy, qz, qw, a[0], a[1], a[2])  # R^T f
            local[i, 3:] = _rotate_inverse(qx, qy, qz, qw, a[3], a[4], a[5])
            if world is not None:
                world[i] = a[:6]
            p = a[11]
            if p is not None:
                if plate_local is not None:
                    plate_local[i, :3] = _rotate_inverse(qx, qy, qz, qw, p[0], p[1], p[2])
                    plate_local[i, 3:] = _rotate_inverse(qx, qy, qz, qw, p[3], p[4], p[5])
                if plate_world is not None:
                    plate_world[i] = p
        return counts

    def clearance(self, link: str, max_distance: float = 0.1) -> float:
        """Distance from ``link``'s collision shape to the nearest static object (ground,
        seat, wall) at the current pose, m; negative: penetration; ``max_distance`` if
        nothing is nearer. A diagnostic (not for the 1 kHz loop): it runs the collision
        detection of the current pose."""
        cid = self._cid
        idx = self.link_index[link]
        pb.performCollisionDetection(**cid)
        best = float(max_distance)
        for obj in self.object_ids.values():
            for cp in pb.getClosestPoints(self.body, obj, max_distance, linkIndexA=idx, **cid):
                best = min(best, float(cp[8]))
        return best

    def all_contacts(self) -> dict[str, tuple[np.ndarray, int]]:
        """Total force (N, world, (3,)) and point count on every robot link in contact.

        Diagnostic: shows links touching the environment that are not configured.
        """
        out: dict[str, tuple[np.ndarray, int]] = {}
        names = {i: n for n, i in self.link_index.items()}
        for cp in pb.getContactPoints(bodyA=self.body, **self._cid):
            if cp[2] == self.body:
                continue
            f = np.array(_contact_force(cp))
            name = names[cp[3]]
            prev = out.get(name, (np.zeros(3), 0))
            out[name] = (prev[0] + f, prev[1] + 1)
        return out

    def close(self) -> None:
        """Disconnect from PyBullet (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                pb.disconnect(**self._cid)
            except pb.error:
                pass

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


# --------------------------------------------------------------------------------------
# Test baseline: gravity compensation + joint PD
# --------------------------------------------------------------------------------------


def inertia_capped_gains(
    model,
    postures: list[np.ndarray],
    dt: float,
    kp_max: float | np.ndarray = 300.0,
    kp_ratio: float = 0.1,
    kd_ratio: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Joint PD gains that stay stable in an explicit 1 kHz loop.

    For each joint the effective inertia ``m_j = 1 / (M^-1)_jj`` (kg m^2) is taken at its
    smallest over ``postures`` (an extended arm's shoulder inertia drops ~5x), then
    ``Kp = min(kp_max, kp_ratio m_j / dt^2)`` and
    ``Kd = min(2 sqrt(Kp m_j), kd_ratio m_j / dt)`` (critical damping, capped).

    Parameters
    ----------
    model : pinocchio.Model
        Free-flyer model (nv = 35).
    postures : list of np.ndarray, shape (36,)
        Configurations q the gains must hold at.
    dt : float
        Control period, s.
    kp_max : float or np.ndarray, shape (29,)
        Nominal stiffness, N m/rad.

    Returns
    -------
    kp, kd : np.ndarray, shape (29,)
        N m/rad and N m s/rad.
    """
    m_eff = effective_joint_inertia(model, postures)
    kp = np.minimum(kp_max, kp_ratio * m_eff / dt**2)
    kd = np.minimum(2.0 * np.sqrt(kp * m_eff), kd_ratio * m_eff / dt)
    return kp, kd


def effective_joint_inertia(model, postures: list[np.ndarray]) -> np.ndarray:
    """Smallest effective inertia ``1 / (M^-1)_jj`` of each joint over ``postures``.

    Parameters
    ----------
    model : pinocchio.Model
        Free-flyer model (nv = 35).
    postures : list of np.ndarray, shape (36,)
        Configurations q.

    Returns
    -------
    np.ndarray, shape (29,)
        kg m^2 (the floating base is free: the inertia a joint torque actually sees).
    """
    import pinocchio as pin

    data = model.createData()
    m_eff = np.full(model.nv - 6, np.inf)
    for q in postures:
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        m_eff = np.minimum(m_eff, 1.0 / np.diag(np.linalg.inv(M))[6:])
    return m_eff


def safe_damping_gains(
    model, postures: list[np.ndarray], dt: float, d_max: float, ratio: float = 0.5
) -> np.ndarray:
    """Joint damping gains (N m s/rad) that are stable when applied explicitly every ``dt``.

    ``d_j = min(d_max, ratio * m_j / dt)`` with ``m_j`` from :func:`effective_joint_inertia`:
    an explicit damping torque ``-d qdot`` overshoots (and diverges for ``d dt / m > 2``) on
    G1's light wrists and ankles, whose inertia is ~1e-4 kg m^2.
    """
    return np.minimum(d_max, ratio * effective_joint_inertia(model, postures) / dt)


class GravityPD:
    """Gravity compensation plus joint PD: ``tau = g(q)[6:] + Kp (q_d - q) - Kd v``.

    A baseline for tests and benchmarks of the world (the real controllers live in
    ``wbc_controller_pkg``). ``g`` is Pinocchio's ``rnea(q, 0, 0)`` on the same URDF.

    Parameters
    ----------
    model : pinocchio.Model
        Free-flyer model of the robot.
    q_des : np.ndarray, shape (29,)
        Target joint angles, rad.
    kp, kd : np.ndarray, shape (29,)
        Gains, N m/rad and N m s/rad.
    """

    def __init__(self, model, q_des: np.ndarray, kp: np.ndarray, kd: np.ndarray):
        self.model = model
        self.data = model.createData()
        self.q_des = np.array(q_des, dtype=float)
        self.kp, self.kd = np.asarray(kp, dtype=float), np.asarray(kd, dtype=float)
        self._zero = np.zeros(model.nv)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Joint part of the generalized gravity ``g(q)``, N m, shape (29,)."""
        import pinocchio as pin

        return pin.rnea(self.model, self.data, q, self._zero, self._zero)[6:].copy()

    def __call__(self, state: RobotState) -> np.ndarray:
        """Torque (29,), N m, for ``state``."""
        return self.gravity(state.q) + self.kp * (self.q_des - state.q[7:]) - self.kd * state.v[6:]


def unsupported_joints(model, support_links: list[str]) -> np.ndarray:
    """Joints (29,) with no support link among their distal links (True).

    A joint carrying a link that rests on the environment (a foot, a thigh on the seat) has
    its gravity load reacted by the contacts; a free-floating ``g(q)`` on such a joint (the
    legs of a seated robot: computed as if they hung from the pelvis) pushes the supports
    away and tilts the base (measured: 5.9 deg in 5 s held, against 1.5 deg without).
    """
    supported: set[int] = set()
    for link in support_links:
        j = model.frames[model.getFrameId(link)].parentJoint
        while j > 1:  # joint 1 is the free flyer
            supported.add(j)
            j = model.parents[j]
    return np.array([j not in supported for j in range(2, model.njoints)])


class SafeHold:
    """The bridge's safe torque when commands stop: hold the posture of that moment.

    What ros2_control's hold-position does, for a torque-controlled robot: joint PD to the
    joint angles ``q_hold`` captured when the commands stopped, plus gravity compensation
    from the simulated robot's Pinocchio model on the joints that carry no support (the
    waist, arms and head of the seated robot: :func:`unsupported_joints`), clipped to the
    URDF effort limits::

        tau = S g(q)[6:] + Kp (q_hold - q_j) - Kd v_j,   |tau| <= effort limit

    with ``g(q) = rnea(q, 0, 0)`` at the measured free-flyer configuration (the base's tilt
    included) and ``S`` the unsupported joints' selection. The gains are capped by joint
    inertia (:func:`inertia_capped_gains`), so the explicit PD is stable at ``dt`` on G1's
    light wrists and ankles (FACTS.md). Buffers are allocated once.

    Parameters
    ----------
    model : pinocchio.Model
        Free-flyer model of the simulated robot (nv = 35).
    postures : list of np.ndarray, shape (36,)
        Configurations the gains must be stable at (seated and reach).
    dt : float
        Step, s.
    effort_limit : np.ndarray, shape (29,)
        N m.
    kp_max, kp_cap, kd_cap : float
        Stiffness N m/rad and the inertia caps (see ``config/sim_bridge.yaml`` ``hold``).
    support_links : list of str
        Links resting on the environment; empty or None: no gravity compensation.
    """

    def __init__(
        self,
        model,
        postures: list[np.ndarray],
        dt: float,
        effort_limit: np.ndarray,
        kp_max: float,
        kp_cap: float,
        kd_cap: float,
        support_links: list[str] | None = None,
    ) -> None:
        self.model = model
        self.data = model.createData()
        self.dt, self.kp_max, self.kp_cap, self.kd_cap = dt, kp_max, kp_cap, kd_cap
        #: kg m^2, the smallest effective joint inertia over ``postures``
        self.m_eff = effective_joint_inertia(model, postures)
        self.kp, self.kd = self._gains(self.m_eff)
        self.effort_limit = np.asarray(effort_limit, dtype=float)
        nj = model.nv - 6
        #: 1.0 on the joints whose gravity load is compensated, else 0.0
        self.compensated = np.zeros(nj)
        if support_links is not None:
            self.compensated[:] = unsupported_joints(model, list(support_links))
        self.q_hold = np.zeros(nj)
        self.tau = np.zeros(nj)
        self._tmp = np.zeros(nj)

    def _gains(self, m_eff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Kp = min(kp_max, kp_cap m / dt^2), Kd = min(2 sqrt(Kp m), kd_cap m / dt)."""
        kp = np.minimum(self.kp_max, self.kp_cap * m_eff / self.dt**2)
        kd = np.minimum(2.0 * np.sqrt(kp * m_eff), self.kd_cap * m_eff / self.dt)
        return kp, kd

    def capture(self, q: np.ndarray) -> None:
        """Hold the joint angles of configuration ``q`` (36,) from now on, with gains capped
        by the joint inertia at ``q`` too (an arm moved by a motion can be lighter for a
        joint than in the configured postures: with the postures' gains alone a shoulder
        yaw spun up to 14 rad/s in the hold after a reach). Once per hold: it allocates."""
        self.q_hold[:] = q[7:]
        m_eff = np.minimum(self.m_eff, effective_joint_inertia(self.model, [np.asarray(q)]))
        self.kp[:], self.kd[:] = self._gains(m_eff)

    def torque(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The hold torque (29,), N m, at state ``q`` (36,), ``v`` (35,) (a reused buffer)."""
        import pinocchio as pin

        tau, tmp = self.tau, self._tmp
        np.subtract(self.q_hold, q[7:], out=tau)
        tau *= self.kp
        np.multiply(self.kd, v[6:], out=tmp)
        tau -= tmp
        if self.compensated.any():
            np.multiply(
                self.compensated,
                pin.computeGeneralizedGravity(self.model, self.data, q)[6:],
                out=tmp,
            )
            tau += tmp
        np.clip(tau, -self.effort_limit, self.effort_limit, out=tau)
        return tau
