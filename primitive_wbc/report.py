"""Analysis of recorded runs: the paper's Table 1 and Fig. 6 from a bag.

A bag is read with the ``mcap`` package's reader and its ROS 2 decoder (independent of
the writer). The hand wrench is published in the hand contact frame; it is rotated to
the wall's frame with the hand orientation from forward kinematics of the recorded
joint and base states, and so is the wall's share of it (the simulator's force plate:
what the hand meets elsewhere, on its way, is the rest).

The wall's frame and the statistics are those of :mod:`primitive_wbc.contact_stats`. The
paper prints world-x components (its F̄x = -10.7 for a desired 10 is the same push with the
opposite sign).

Pure Python: no rclpy import.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from primitive_wbc import robot, topics
from primitive_wbc.contact_stats import (  # noqa: F401 (re-exported)
    R_WALL_WORLD,
    ContactWindow,
    contact_statistics,
    touch_onset,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunTrace:
    """Time series of one run, one sample per recorded ``/robot_state``, sim time order."""

    t: np.ndarray  # (K,) s
    force_wall: np.ndarray  # (K, 3) N, hand force in the wall's frame (normal first)
    joint_names: list[str]
    q: np.ndarray  # (K, 36) Pinocchio configuration: base pose (m, quaternion), joints (rad)
    hand_wall: np.ndarray | None = None  # (K, 3) m, the hand contact link's origin, wall axes
    #: (K, 3) N, the wall's share of the hand force (the simulator's force plate,
    #: ``contacts.plate_wrenches``), wall frame; None: the bag has none (recorded before)
    wall_share: np.ndarray | None = None


def _stamp_s(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def read_run(bag_dir: Path | str, hand_link: str = robot.HAND_CONTACT_LINK) -> RunTrace:
    """Read a recorded run: the hand force in the wall's frame and the joint trajectory.

    Raises
    ------
    FileNotFoundError
        When ``bag_dir`` holds no ``.mcap`` file.
    ValueError
        When the bag has no ``/robot_state`` or its contacts lack ``hand_link``.
    """
    import pinocchio as pin
    from mcap_ros2.reader import read_ros2_messages

    bag_dir = Path(bag_dir)
    files = sorted(bag_dir.glob("*.mcap")) if bag_dir.is_dir() else [bag_dir]
    if not files or not files[0].is_file():
        raise FileNotFoundError(f"no .mcap file in {bag_dir}")
    model = robot.load_pinocchio_model()
    data = model.createData()
    fid = model.getFrameId(hand_link)
    order = None
    t, qs, forces, hands, shares = [], [], [], [], []
    for m in read_ros2_messages(str(files[0]), topics=[topics.ROBOT_STATE]):
        msg = m.ros_msg
        if order is None:
            names = list(msg.joint_state.name)
            order = [names.index(n) for n in robot.joint_names(model)]
        contacts = list(msg.contacts.names)
        if hand_link not in contacts:
            raise ValueError(f"{topics.ROBOT_STATE} has no wrench for {hand_link!r}: {contacts}")
        p, o = msg.base.pose.pose.position, msg.base.pose.pose.orientation
        q = np.r_[p.x, p.y, p.z, o.x, o.y, o.z, o.w, np.asarray(msg.joint_state.position)[order]]
        i = contacts.index(hand_link)
        f = msg.contacts.wrenches[i].force
        pin.framesForwardKinematics(model, data, q)
        R = R_WALL_WORLD @ data.oMf[fid].rotation  # link -> wall axes
        t.append(_stamp_s(msg.header))
        qs.append(q)
        forces.append(R @ np.array([f.x, f.y, f.z]))
        hands.append(R_WALL_WORLD @ data.oMf[fid].translation)
        plate = getattr(msg.contacts, "plate_wrenches", None)  # absent in older bags
        if shares is not None and plate and getattr(msg.contacts, "force_plate", "") == "wall":
            p = plate[i].force
            shares.append(R @ np.array([p.x, p.y, p.z]))
        else:
            shares = None
    if not t:
        raise ValueError(f"{files[0]}: no {topics.ROBOT_STATE} messages")
    by_time = np.argsort(t, kind="stable")
    return RunTrace(
        t=np.asarray(t)[by_time],
        force_wall=np.asarray(forces)[by_time],
        joint_names=robot.joint_names(model),
        q=np.asarray(qs)[by_time],
        hand_wall=np.asarray(hands)[by_time],
        wall_share=None if shares is None else np.asarray(shares)[by_time],
    )


def last_diagnostics(bag_dir: Path | str):
    """The last ``/torque_controller/diagnostics`` of a recorded run (decoded by ``mcap``'s
    ROS 2 reader; its counts are totals since the controller started), or None."""
    from mcap_ros2.reader import read_ros2_messages

    bag_dir = Path(bag_dir)
    files = sorted(bag_dir.glob("*.mcap")) if bag_dir.is_dir() else [bag_dir]
    if not files or not files[0].is_file():
        raise FileNotFoundError(f"no .mcap file in {bag_dir}")
    last = None
    for m in read_ros2_messages(str(files[0]), topics=[topics.CONTROLLER_DIAGNOSTICS]):
        last = m.ros_msg
    return last


def plot_hand_force(traces: dict[str, RunTrace], desired_normal_n: float, path: Path) -> Path:
    """Fig. 6 on our runs: hand force components (wall frame) over time, one panel a run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(traces)
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n), sharex=True, squeeze=False)
    for ax, (label, tr) in zip(axes[:, 0], traces.items(), strict=True):
        ax.plot(tr.t, tr.force_wall[:, 0], "r", lw=1, label="normal $F_n$")
        ax.plot(tr.t, tr.force_wall[:, 1], "g", lw=1, label="tangential $F_{t1}$")
        ax.plot(tr.t, tr.force_wall[:, 2], "b", lw=1, label="tangential $F_{t2}$")
        ax.axhline(desired_normal_n, color="k", ls="--", lw=0.8, label="desired")
        ax.set_ylabel("N")
        ax.set_title(label, fontsize=9)
        top = max(3.0 * desired_normal_n, float(np.nanmax(tr.force_wall[:, 0], initial=0)) * 1.1)
        ax.set_ylim(-0.5 * desired_normal_n, top)
    axes[0, 0].legend(fontsize=7, ncol=4, loc="upper left")
    axes[-1, 0].set_xlabel("sim time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: Table 1 of the paper (its units printed as kN; world-x components, so F̄x < 0 is a push).
PAPER_TABLE_1 = {
    ("low", "PD position"): ([-29.9, 3.27, 0.39], [107.5, 20.4, 20.0]),
    ("low", "force (QP)"): ([-10.7, -1.12, 0.02], [14.1, 2.34, 1.62]),
    ("high", "PD position"): ([-32.2, 3.50, 0.44], [119.1, 20.8, 20.1]),
    ("high", "force (QP)"): ([-11.2, -1.15, 0.07], [14.1, 2.32, 1.69]),
}
