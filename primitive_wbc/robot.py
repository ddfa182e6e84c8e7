"""The robot every node shares: Unitree G1 (29 joints) from example-robot-data.

One URDF serves PyBullet (simulation), Pinocchio (control, retargeting, IK) and
``/robot_description``. It is the package's G1 URDF with two changes, written once to a
cache directory:

- mesh paths made absolute (PyBullet cannot resolve ``package://``), and
- a fingertip contact link ``right_hand_contact``: G1's ``right_rubber_hand`` has no
  collision geometry, so the hand could never touch the wall. The new link is fixed to
  ``right_rubber_hand`` at ``HAND_CONTACT_OFFSET`` (m, in that link's frame) and carries a
  collision sphere of radius ``HAND_CONTACT_RADIUS`` (m) centred on its origin. Its frame
  origin is the hand's contact reference point in the simulator and in the controller.

Pure Python: no rclpy import.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Contact frame added to G1 for the right hand (see module docstring).
HAND_CONTACT_LINK = "right_hand_contact"
#: Sphere centre in ``right_rubber_hand``, m (the palm's front, past the fingers).
HAND_CONTACT_OFFSET = (0.11, 0.01, 0.0)
#: Fingertip sphere radius, m.
HAND_CONTACT_RADIUS = 0.02
#: Mass of the added contact link, kg (tiny, and the same in PyBullet and Pinocchio).
HAND_CONTACT_MASS = 1e-3

#: The seated lap: the links of G1's seated body below the torso that a reaching arm must
#: not pass through (URDF link names; their collision meshes).
LAP_LINKS = (
    "pelvis_contour_link",
    "left_hip_pitch_link",
    "left_hip_roll_link",
    "left_hip_yaw_link",
    "left_knee_link",
    "right_hip_pitch_link",
    "right_hip_roll_link",
    "right_hip_yaw_link",
    "right_knee_link",
)

_G1_RELATIVE = "example-robot-data/robots/g1_description/urdf/g1_29dof_rev_1_0.urdf"


@dataclass(frozen=True)
class RobotFiles:
    """Paths of the robot model on disk."""

    #: URDF with absolute mesh paths and the hand contact link.
    urdf: Path
    #: The package's original URDF.
    original_urdf: Path
    #: Directory that ``package://`` URIs resolve against (for Pinocchio's meshes).
    package_dir: Path


def example_robot_data_share() -> Path:
    """Return ``share/`` of the installed example-robot-data (it ships no Python module)."""
    dist = importlib.metadata.distribution("example-robot-data")
    return Path(str(dist.locate_file("cmeel.prefix/share")))


def cache_dir() -> Path:
    """Directory for generated files (URDF copies, primitive libraries)."""
    root = os.environ.get("PRIMITIVE_WBC_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "primitive_wbc"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _hand_contact_xml() -> str:
    x, y, z = HAND_CONTACT_OFFSET
    r = HAND_CONTACT_RADIUS
    m = HAND_CONTACT_MASS
    inertia = 2.0 / 5.0 * m * r * r
    return f"""
  <joint name="{HAND_CONTACT_LINK}_joint" type="fixed" dont_collapse="true">
    <origin xyz="{x} {y} {z}" rpy="0 0 0"/>
    <parent link="right_rubber_hand"/>
    <child link="{HAND_CONTACT_LINK}"/>
  </joint>
  <link name="{HAND_CONTACT_LINK}">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="{m}"/>
      <inertia ixx="{inertia}" ixy="0" ixz="0" iyy="{inertia}" iyz="0" izz="{inertia}"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry>
        <sphere radius="{r}"/>
      </geometry>
    </collision>
  </link>
"""


def g1_files() -> RobotFiles:
    """Write (once) and return G1's URDF with absolute meshes and the hand contact link."""
    share = example_robot_data_share()
    original = share / _G1_RELATIVE
    if not original.is_file():
        raise FileNotFoundError(
            f"G1 URDF not found at {original}: is example-robot-data installed?"
        )
    text = original.read_text()
    text = text.replace("package://", str(share) + "/")
    if HAND_CONTACT_LINK not in text:
        text = re.sub(r"</robot>\s*$", _hand_contact_xml() + "</robot>\n", text)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    out = cache_dir() / f"g1_29dof_contact_{digest}.urdf"
    if not out.is_file():
        tmp = out.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(text)
        tmp.replace(out)
    return RobotFiles(urdf=out, original_urdf=original, package_dir=share)


def load_pinocchio_model(urdf: Path | None = None):
    """Pinocchio model of G1 with a free-flyer root (nq = 36, nv = 35).

    q = [x, y, z (m), qx, qy, qz, qw, 29 joint angles (rad)] in Pinocchio's joint order;
    v = [base linear (m/s), base angular (rad/s), both in the base frame, 29 joint rates].
    """
    import pinocchio as pin

    path = urdf if urdf is not None else g1_files().urdf
    return pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())


def joint_names(model) -> list[str]:
    """Names of the actuated (1-dof) joints in Pinocchio's order, universe and root excluded."""
    return [model.names[j] for j in range(2, model.njoints)]


def joint_limits(model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower and upper position limits (rad) and effort limits (N m) of the actuated joints."""
    lower = np.array(model.lowerPositionLimit[7:])
    upper = np.array(model.upperPositionLimit[7:])
    effort = np.array(model.effortLimit[6:])
    return lower, upper, effort


#: The seated posture of the paper's scene (rad; joints not named are 0): hips flexed,
#: feet flat, leaning forward so the right hand can reach a wall in front of the toes. The
#: legs close the seated contacts at zero joint error (``config/sim_bridge.yaml``, seat top
#: 0.3175 m, pelvis frame at z = 0.4708 m): the thighs touch the seat's front edge, the soles
#: lie flat on the ground (hip + knee + ankle pitch = 0).
SEATED_POSTURE: dict[str, float] = {
    "left_hip_pitch_joint": -1.5013,
    "right_hip_pitch_joint": -1.5013,
    "left_knee_joint": 1.2721,
    "right_knee_joint": 1.2721,
    "left_ankle_pitch_joint": 0.2292,
    "right_ankle_pitch_joint": 0.2292,
    "waist_pitch_joint": 0.25,
    "left_shoulder_roll_joint": 0.1,
    "right_shoulder_roll_joint": -0.1,
    "left_elbow_joint": 0.3,
    "right_elbow_joint": 0.3,
}

#: Right-arm posture that puts the hand on the wall of the default scene (rad).
REACH_POSTURE: dict[str, float] = {
    "right_shoulder_pitch_joint": -1.4,
    "right_shoulder_roll_joint": -0.35,
    "right_elbow_joint": 1.2,
}


def posture_vector(names: list[str], posture: dict[str, float]) -> np.ndarray:
    """Joint angles (rad) in the order of ``names`` from a name -> angle mapping (default 0)."""
    unknown = set(posture) - set(names)
    if unknown:
        raise ValueError(f"unknown joints in posture: {sorted(unknown)}")
    return np.array([posture.get(n, 0.0) for n in names])
