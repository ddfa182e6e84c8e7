"""sim_bridge's parameter schema (``config/sim_bridge.yaml``; see :mod:`primitive_wbc.params`).

The one source of every sim_bridge parameter's type, default, unit, range and run-time
behaviour: the node declares its parameters from :data:`SCHEMA`, and
:meth:`sim_bridge_pkg.simulator.SceneConfig.from_params` builds the scene from it. The scene
(``scene.*``) is built once: read-only at run time. Safety-relevant ones cannot be switched
off or made negative: ``scene.clip_torque`` (the URDF effort clamp) must be true,
``scene.dt`` lies in (0, 10 ms], ``command_timeout`` and ``lockstep_timeout`` are positive
and finite, the hold gains are non-negative and capped by joint inertia.

Pure Python: no rclpy import.
"""

from __future__ import annotations

from primitive_wbc import robot
from primitive_wbc.params import Param, Schema

NODE_NAME = "sim_bridge"

#: Links whose contact wrenches are measured (the paper's feet and seat, and the hand).
CONTACT_LINKS = [
    "left_ankle_roll_link",
    "right_ankle_roll_link",
    "left_hip_yaw_link",
    "right_hip_yaw_link",
    "pelvis_contour_link",
    robot.HAND_CONTACT_LINK,
]

#: Links that collide with the environment in the seated scene (see config/sim_bridge.yaml).
COLLISION_LINKS = [
    "pelvis_contour_link",
    *(
        f"{side}_{link}_link"
        for side in ("left", "right")
        for link in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
    ),
    "right_shoulder_yaw_link",
    "right_elbow_link",
    "right_wrist_roll_link",
    "right_wrist_pitch_link",
    "right_wrist_yaw_link",
    robot.HAND_CONTACT_LINK,
]


def _surface(prefix: str, what: str, stiffness: float = 0.0, damping: float = 0.0) -> list[Param]:
    return [
        Param(f"{prefix}.friction", 1.0, f"{what}: Coulomb friction coefficient", lo=0.0),
        Param(f"{prefix}.restitution", 0.0, f"{what}: restitution coefficient", lo=0.0, hi=1.0),
        Param(
            f"{prefix}.contact_stiffness",
            stiffness,
            f"{what}: contact stiffness, N/m (<= 0: PyBullet's rigid contact)",
        ),
        Param(f"{prefix}.contact_damping", damping, f"{what}: contact damping, N s/m", lo=0.0),
    ]


_PARAMS = [
    Param(
        "step_mode",
        "lockstep",
        "lockstep (one step per state, with the command answering it) or realtime (1 kHz wall "
        "clock)",
        choices=("lockstep", "realtime"),
    ),
    Param(
        "command_timeout",
        0.02,
        "s, realtime: largest age of a command (since the state it answers) still applied; "
        "older: the safe hold torque",
        lo=0.0,
        lo_open=True,
        hi=10.0,
        read_only=False,
    ),
    Param(
        "lockstep_timeout",
        3.0,
        "s of wall time, lockstep: once a controller has answered, no valid answer to the "
        "current state for this long means it is gone: the world then steps in real time "
        "with the safe hold torque until a valid answer comes (a live controller that is "
        "merely slow answers within milliseconds)",
        lo=0.0,
        lo_open=True,
        hi=3600.0,
        read_only=False,
    ),
    Param(
        "hold.kp_max",
        300.0,
        "N m/rad, safe hold: joint stiffness towards the posture at the moment commands "
        "stopped, per joint at most hold.kp_cap * m_eff / dt^2",
        lo=0.0,
        hi=1000.0,
    ),
    Param(
        "hold.kp_cap",
        0.1,
        "safe hold: Kp <= kp_cap * m_eff / dt^2 (m_eff = 1/(M^-1)_jj, the smaller of the "
        "seated and reach postures; explicit stability, FACTS.md)",
        lo=0.0,
        hi=0.25,
    ),
    Param(
        "hold.kd_cap",
        0.25,
        "safe hold: Kd = min(2 sqrt(Kp m_eff), kd_cap * m_eff / dt) (capped: at 0.5 a light "
        "wrist chattered into a stuck 10 rad/s in PyBullet after a mid-reach stop)",
        lo=0.0,
        hi=1.0,
    ),
    Param(
        "hold.gravity_compensation",
        True,
        "safe hold: add g(q) (the simulated robot's Pinocchio model) on the joints that carry "
        "no support link (scene.contact_links but the hand: the waist, arms and head seated)",
    ),
    Param(
        "idle_publish_period",
        0.1,
        "s of wall time between re-publications of the current state while lockstep waits",
        lo=0.001,
        hi=10.0,
        read_only=False,
    ),
    Param(
        "standard_topics_every",
        10,
        "publish /joint_states and /base_state every n-th step (10: 100 Hz)",
        lo=1,
        hi=1_000_000,
        read_only=False,
    ),
    Param(
        "clock_every",
        10,
        "publish /clock every n-th step (its stamps: sim time; /robot_state every step)",
        lo=1,
        hi=1_000_000,
        read_only=False,
    ),
    Param("frame_id", "world", "world frame name"),
    Param(
        "start_paused",
        False,
        "start with stepping paused (/sim_bridge/pause false starts it): the bring-up holds "
        "a composed loop this way until the graph is up",
    ),
    Param("scene.dt", 0.001, "s, physics step", lo=0.0, lo_open=True, hi=0.01),
    Param("scene.gravity", -9.81, "m/s^2 along world z (negative: down)", lo=-100.0, hi=100.0),
    Param("scene.solver_iterations", 50, "PyBullet constraint solver iterations", lo=1, hi=10000),
    Param(
        "scene.clip_torque",
        True,
        "clip commands to the URDF effort limits (a safety limit: cannot be switched off)",
        choices=(True,),
    ),
    Param("scene.gui", False, "open PyBullet's GUI (default: DIRECT)"),
    *_surface("scene.ground", "ground"),
    Param("scene.seat.enabled", True, "false: no seat (standing scene)"),
    Param("scene.seat.top", 0.3175, "m, seat surface height", lo=0.0),
    Param("scene.seat.x_min", -0.25, "m, back edge (world x)"),
    Param("scene.seat.x_max", 0.26, "m, front edge (the thighs rest on it: at most ~0.27)"),
    Param("scene.seat.width", 0.45, "m, seat width along y", lo=0.0, lo_open=True),
    Param("scene.seat.y", 0.0, "m, centre along y"),
    Param("scene.seat.gap", 0.0, "m, slot along x through the middle (0: one box)", lo=0.0),
    *_surface("scene.seat", "seat"),
    Param("scene.wall.enabled", True, "false: no wall"),
    Param("scene.wall.x", 0.63, "m, wall face (plane x = wall.x), in reach of the right hand"),
    Param("scene.wall.thickness", 0.1, "m, box size along x", lo=0.0, lo_open=True),
    Param("scene.wall.width", 1.5, "m, box size along y", lo=0.0, lo_open=True),
    Param("scene.wall.height", 1.5, "m, box size along z", lo=0.0, lo_open=True),
    Param("scene.wall.y", 0.0, "m, centre along y"),
    *_surface("scene.wall", "wall"),
    Param(
        "scene.robot.base_position",
        [0.0, 0.0, 0.4708],
        "m, initial pelvis link frame in the world (2 mm above the seat)",
        length=3,
    ),
    Param("scene.robot.base_rpy", [0.0, 0.0, 0.0], "rad, initial roll, pitch, yaw", length=3),
    Param(
        "scene.robot.posture.*",
        0.0,
        "rad, initial angle of this joint (joints not named are 0)",
        lo=-6.3,
        hi=6.3,
    ),
    *_surface("scene.robot.surface", "robot links"),
    # G1's rubber hand: Hertz contact of a rubber sphere, see config/sim_bridge.yaml
    *_surface("scene.robot.fingertip", "the hand's contact link (rubber)", 2.0e4, 150.0),
    Param(
        "scene.robot.hull_tolerance",
        0.001,
        "m: collide with reduced convex hulls at most this much inside the meshes' hulls "
        "(0: the original meshes)",
        lo=0.0,
        hi=0.05,
    ),
    Param(
        "scene.robot.collision_links",
        COLLISION_LINKS,
        "links that collide with the environment ([all]: every link)",
    ),
    Param("scene.contact_links", CONTACT_LINKS, "links whose contact wrench is published"),
    Param(
        "scene.extra_mass.*",
        0.0,
        "kg added to this link in the simulation only (model mismatch knob)",
        lo=0.0,
        hi=100.0,
    ),
]

SCHEMA = Schema(
    NODE_NAME,
    _PARAMS,
    maps={
        "scene.robot.posture": dict(robot.SEATED_POSTURE),
        "scene.extra_mass": {"torso_link": 0.0},
    },
)
