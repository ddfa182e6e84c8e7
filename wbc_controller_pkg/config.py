"""Frozen configuration of the whole-body torque controller and its parameter schema.

:data:`SCHEMA` declares every parameter of ``torque_controller`` once (type, default, unit,
range, read-only; ``config/torque_controller.yaml`` agrees with it, see
:mod:`primitive_wbc.params`); :class:`ControllerConfig` is built from it. At run time
``mode``, ``diagnostics_period``, the Eq. 34 ``gains.*`` and ``contacts.<link>.force`` /
``.torque`` apply; the rest is read-only (the QP is sized and built once).

Pure Python: no rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from primitive_wbc.params import Param, ParameterError, Schema, flatten

MODES = ("paper", "consistent", "pd")
CONTACT_KINDS = ("foot", "point")


def _vec(value: Any, n: int, name: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {n} finite numbers, got {value!r}")
    return tuple(float(x) for x in arr)


def _contact(kind: str, offset, desired: bool, force=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0)):
    entry = {
        "kind": kind,
        "offset": list(offset),
        "normal": list(normal),
        "desired": desired,
        "force": list(force),
        "torque": [0.0, 0.0, 0.0],
    }
    if kind == "foot":  # the sole spans [-0.05, 0.12] x [-0.03, 0.03]: the CoP kept inside
        entry.update(sole_z=-0.035, sole_x=[-0.02, 0.09], sole_y=[-0.015, 0.015])
    return entry


#: The paper's "both feet and both hips" (the seat meets the pelvis and both thighs, see
#: config/sim_bridge.yaml) and the hand, which pushes the wall with 10 N along +x.
CONTACTS = {
    "left_ankle_roll_link": _contact("foot", (0.0, 0.0, 0.0), True),
    "right_ankle_roll_link": _contact("foot", (0.0, 0.0, 0.0), True),
    "left_hip_yaw_link": _contact("point", (-0.0974, -0.0109, -0.0984), True),
    "right_hip_yaw_link": _contact("point", (-0.0974, 0.0109, -0.0984), True),
    "pelvis_contour_link": _contact("point", (0.003, 0.0, -0.153), False),
    "right_hand_contact": _contact(
        "point", (0.0, 0.0, 0.0), True, force=(-10.0, 0.0, 0.0), normal=(-1.0, 0.0, 0.0)
    ),
}

_W = dict(lo=0.0, hi=1.0e12)  # a cost weight
_RT = dict(read_only=False)  # applied at run time

#: Every parameter of torque_controller (config/torque_controller.yaml agrees with it).
SCHEMA = Schema(
    "torque_controller",
    [
        Param(
            "mode",
            "consistent",
            "paper: Eqs. 29-44 exactly | consistent: + unilateral, friction, CoP, torque "
            "limits, contact-consistent accelerations, closed force loop | pd: Eq. 45",
            choices=MODES,
            **_RT,
        ),
        Param("dt", 0.001, "s, control period", lo=0.0, lo_open=True, hi=0.01),
        Param(
            "diagnostics_period",
            0.05,
            "s of sim time between diagnostics messages",
            lo=0.0,
            lo_open=True,
            hi=3600.0,
            **_RT,
        ),
        Param("gains.joint_kp", 400.0, "1/s^2, Eq. 34 joint stiffness", lo=0.0, hi=1e5, **_RT),
        Param("gains.joint_kd", 40.0, "1/s, Eq. 34 joint damping", lo=0.0, hi=1e4, **_RT),
        Param("gains.base_kp", 100.0, "1/s^2, Eq. 34 base stiffness", lo=0.0, hi=1e5, **_RT),
        Param("gains.base_kd", 20.0, "1/s, Eq. 34 base damping", lo=0.0, hi=1e4, **_RT),
        Param("pd.kp_max", 300.0, "N m/rad, Eq. 45 stiffness at most", lo=0.0, hi=1e4),
        Param("pd.kd_max", 10.0, "N m s/rad, Eq. 45 damping at most", lo=0.0, hi=1e3),
        Param("pd.kp_cap", 0.25, "Eq. 45: Kp <= kp_cap * m / dt^2 (FACTS.md)", lo=0.0, hi=0.25),
        Param("pd.kd_cap", 0.5, "Eq. 45: Kd <= kd_cap * m / dt", lo=0.0, hi=1.0),
        Param("pd.gravity_compensation", False, "Eq. 45 + g(q) (Eq. 45 has none)"),
        Param("weights.desired_force", 10.0, "w_F(d) of Eq. 29, per N^2", **_W),
        Param("weights.other_force", 1.0, "w_F of Eq. 29, per N^2", **_W),
        Param("weights.torque", 0.001, "w_tau of Eq. 29, per (N m)^2", **_W),
        Param("weights.hand_force", 1000.0, "consistent: hand force target weight", **_W),
        Param("weights.inactive_force", 1.0e6, "paper: pins a contact not touching", **_W),
        Param(
            "weights.moment_length",
            0.05,
            "m: a 6-D wrench's moment counts as (moment / length)^2 in |F|^2",
            lo=0.0,
            lo_open=True,
            hi=10.0,
        ),
        Param(
            "weights.support_tangential",
            100.0,
            "per N^2: the supports' tangential forces (both QP modes; 0: Eq. 29's w_F(d), w_F)",
            **_W,
        ),
        Param("weights.base_slack", 1.0e7, "consistent: per (m/s^2)^2 of base slack", **_W),
        Param("qp.eps_abs", 1.0e-7, "N, N m: residual of the equalities", lo=0.0, lo_open=True),
        Param("qp.eps_primal_inf", 1.0e-8, "ProxSuite's infeasibility threshold", lo=0.0),
        Param("qp.max_iter", 100, "outer and inner iterations at most", lo=1, hi=100000),
        Param("qp.warm_mu_eq", 1.0e-5, "consistent: warm-start mu_eq", lo=0.0, lo_open=True),
        Param("qp.warm_mu_in", 1.0e-4, "consistent: warm-start mu_in", lo=0.0, lo_open=True),
        Param("qp.active_set_step", True, "consistent: re-solve the last active set first"),
        Param("qp.paper_closed_form", True, "paper: solve Eqs. 29-44 by one KKT solve"),
        Param("safe.reuse_ticks", 2, "failed ticks that reuse the last solved torque", lo=0),
        Param(
            "safe.reanchor_ticks",
            5,
            "consecutive failed ticks before the reference is re-anchored",
            lo=1,
        ),
        Param(
            "safe.brake_acceleration",
            30.0,
            "rad/s^2, about the largest deceleration of the braking",
            lo=0.0,
            lo_open=True,
            hi=1e4,
        ),
        Param("contacts.names", list(CONTACTS), "contact links, in QP order"),
        Param("contacts.hand", "right_hand_contact", "the hand contact (one of names)"),
        Param("contacts.mu", 0.7, "friction coefficient in the QP", lo=0.0, lo_open=True, hi=10.0),
        Param(
            "contacts.support_weight_share",
            0.25,
            "desired vertical force of each support = share * m g",
            lo=0.0,
            hi=1.0,
        ),
        Param(
            "contacts.consistency_kv",
            20.0,
            "1/s, contact-point velocity damping (consistent)",
            lo=0.0,
            hi=1e4,
        ),
        Param("contacts.project_supports", False, "consistent: project a_d on the supports"),
        Param("contacts.*.kind", "point", "foot (6-D, CoP) or point (3-D)", choices=CONTACT_KINDS),
        Param("contacts.*.offset", [0.0, 0.0, 0.0], "m, contact point in the link", length=3),
        Param("contacts.*.normal", [0.0, 0.0, 1.0], "environment's normal force, world", length=3),
        Param("contacts.*.desired", True, "in F(d) of Eq. 29 (else in F-bar)"),
        Param("contacts.*.force", [0.0, 0.0, 0.0], "N, desired force, world", length=3, **_RT),
        Param("contacts.*.torque", [0.0, 0.0, 0.0], "N m, desired torque, world", length=3, **_RT),
        Param("contacts.*.sole_z", 0.0, "m, foot: sole plane in the link frame"),
        Param("contacts.*.sole_x", [-0.05, 0.12], "m, foot: CoP range along x", length=2),
        Param("contacts.*.sole_y", [-0.025, 0.025], "m, foot: CoP range along y", length=2),
        Param("hand.on_threshold", 0.5, "N, hand contact detected above", lo=0.0, hi=1e4),
        Param("hand.off_threshold", 0.1, "N, hand contact lost below", lo=0.0, hi=1e4),
        Param("hand.off_ticks", 30, "ticks below off_threshold before it is dropped", lo=0),
        Param("hand.ramp_time", 0.1, "s, desired force ramp after contact", lo=0.0, hi=60.0),
        Param(
            "hand.paper_pinned",
            True,
            "paper: the hand's force pinned to s F_d by weights.inactive_force while it "
            "touches (false: w_F(d), Eq. 29's weight, with which the QP leans on the wall)",
        ),
        Param("hand.force_max", 40.0, "N, hand normal force bound in the QP", lo=0.0, lo_open=True),
        Param("force_loop.enabled", True, "consistent: integral of the hand force error"),
        Param("force_loop.ki", 30.0, "1/s, integral gain", lo=0.0, hi=1e4),
        Param("force_loop.limit", 8.0, "N, |xi| per axis (anti-windup)", lo=0.0, hi=1e3),
        Param(
            "trajectory.max_points",
            20000,
            "most points of a /reference_trajectory (refused from the count)",
            lo=1,
            hi=10_000_000,
        ),
        Param(
            "trajectory.limit_tolerance",
            0.02,
            "rad a point may lie beyond the URDF joint limits",
            lo=0.0,
            hi=1.0,
        ),
        Param(
            "trajectory.max_join_error",
            0.1,
            "rad: a trajectory under way is joined only within this of its reference",
            lo=0.0,
            hi=6.3,
        ),
    ],
    maps={"contacts": CONTACTS},
)


@dataclass(frozen=True)
class ContactConfig:
    """One contact of the robot with the environment.

    Attributes
    ----------
    link : str
        Link (Pinocchio frame) name; the measured wrench is about its origin.
    kind : str
        ``"foot"``: 6-D wrench with a centre-of-pressure rectangle; ``"point"``: 3-D force.
    offset : tuple of 3 float
        Contact point in the link frame, m (the controller's wrench reference point).
    normal : tuple of 3 float
        Unit direction, world frame, of the normal force the environment exerts on the robot.
    desired : bool
        True: in F^(d) of Eq. 29 (a desired wrench); False: in F-bar (pulled to zero).
    wrench : tuple of 6 float
        Desired wrench [force N, torque N m], world axes, about the contact point.
    sole_z : float
        Foot only: sole plane height in the link frame, m.
    sole_x, sole_y : tuple of 2 float
        Foot only: CoP rectangle on the sole, link frame, m.
    """

    link: str
    kind: str
    offset: tuple[float, float, float]
    normal: tuple[float, float, float]
    desired: bool
    wrench: tuple[float, ...]
    sole_z: float
    sole_x: tuple[float, float]
    sole_y: tuple[float, float]

    @property
    def dim(self) -> int:
        """Number of wrench components in the QP: 6 for a foot, 3 for a point contact."""
        return 6 if self.kind == "foot" else 3


@dataclass(frozen=True)
class ControllerConfig:
    """Every parameter of :class:`wbc_controller_pkg.controller.WholeBodyController`.

    See ``config/torque_controller.yaml`` for the meaning and units of each field.
    """

    mode: str
    dt: float
    joint_kp: float
    joint_kd: float
    base_kp: float
    base_kd: float
    pd_kp_max: float
    pd_kd_max: float
    pd_kp_cap: float
    pd_kd_cap: float
    pd_gravity_compensation: bool
    w_desired_force: float
    w_other_force: float
    w_torque: float
    w_hand_force: float
    w_inactive_force: float
    w_base_slack: float
    w_support_tangential: float
    moment_length: float
    qp_eps_abs: float
    qp_eps_primal_inf: float
    qp_max_iter: int
    qp_warm_mu_eq: float
    qp_warm_mu_in: float
    qp_active_set_step: bool
    qp_paper_closed_form: bool
    safe_reuse_ticks: int
    safe_reanchor_ticks: int
    safe_brake_acceleration: float
    contacts: tuple[ContactConfig, ...]
    hand: str
    mu: float
    support_weight_share: float
    consistency_kv: float
    project_supports: bool
    hand_on_threshold: float
    hand_off_threshold: float
    hand_off_ticks: int
    hand_ramp_time: float
    hand_paper_pinned: bool
    hand_force_max: float
    force_loop_enabled: bool
    force_loop_ki: float
    force_loop_limit: float
    trajectory_max_points: int
    trajectory_limit_tolerance: float
    trajectory_max_join_error: float

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not self.dt > 0:
            raise ValueError("dt must be > 0")
        names = [c.link for c in self.contacts]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate contacts: {names}")
        for c in self.contacts:
            if c.kind not in CONTACT_KINDS:
                raise ValueError(f"{c.link}: kind must be one of {CONTACT_KINDS}")
        if self.contacts and self.hand and self.hand not in names:
            raise ValueError(f"hand contact {self.hand!r} is not in contacts {names}")
        if not 0 <= self.hand_off_threshold <= self.hand_on_threshold:
            raise ValueError("need 0 <= hand.off_threshold <= hand.on_threshold")
        if self.moment_length <= 0:
            raise ValueError("weights.moment_length must be > 0")
        if self.w_support_tangential > 0:
            for c in self.contacts:
                n = np.abs(np.asarray(c.normal, dtype=float))
                if c.link != self.hand and not (np.sum(n > 1e-12) == 1 and n.max() > 0):
                    raise ValueError(
                        f"{c.link}: weights.support_tangential needs a support normal along a "
                        f"world axis, got {c.normal}"
                    )
        if not (self.qp_warm_mu_eq > 0 and self.qp_warm_mu_in > 0):
            raise ValueError("qp.warm_mu_eq and qp.warm_mu_in must be > 0")
        if self.mu <= 0 or self.force_loop_limit < 0 or self.hand_ramp_time < 0:
            raise ValueError("mu > 0, force_loop.limit >= 0, hand.ramp_time >= 0 required")
        if self.trajectory_max_points < 1:
            raise ValueError("trajectory.max_points must be >= 1")
        if not (self.trajectory_limit_tolerance >= 0 and self.trajectory_max_join_error >= 0):
            raise ValueError("trajectory.limit_tolerance and .max_join_error must be >= 0")

    def contact(self, link: str) -> ContactConfig:
        """The contact named ``link``."""
        for c in self.contacts:
            if c.link == link:
                return c
        raise KeyError(link)

    def with_mode(self, mode: str) -> ControllerConfig:
        """A copy in another mode."""
        return replace(self, mode=mode)

    @classmethod
    def from_params(cls, p: dict[str, Any] | None = None) -> ControllerConfig:
        """Build from a nested ``torque_controller`` parameter mapping; what it leaves out
        takes the schema's default (:data:`SCHEMA`, the one source of defaults).
        :class:`primitive_wbc.params.ParameterError` names a bad value."""
        return cls.from_flat(SCHEMA.resolve(flatten(dict(p or {}))))

    @classmethod
    def from_flat(cls, f: dict[str, Any]) -> ControllerConfig:
        """Build from the resolved flat parameters (:meth:`Schema.resolve` of :data:`SCHEMA`)."""
        contacts = []
        for name in f["contacts.names"]:

            def get(field: str, name=name):
                key = f"contacts.{name}.{field}"
                return f[key] if key in f else SCHEMA[f"contacts.*.{field}"].default

            normal = np.asarray(get("normal"), dtype=float)
            if np.linalg.norm(normal) < 1e-9:
                raise ParameterError(f"parameter contacts.{name}.normal must be non-zero")
            contacts.append(
                ContactConfig(
                    link=name,
                    kind=get("kind"),
                    offset=_vec(get("offset"), 3, f"{name}.offset"),
                    normal=tuple(float(x) for x in normal / np.linalg.norm(normal)),
                    desired=get("desired"),
                    wrench=_vec(get("force"), 3, f"{name}.force")
                    + _vec(get("torque"), 3, f"{name}.torque"),
                    sole_z=get("sole_z"),
                    sole_x=_vec(get("sole_x"), 2, f"{name}.sole_x"),
                    sole_y=_vec(get("sole_y"), 2, f"{name}.sole_y"),
                )
            )
        return cls(
            mode=f["mode"],
            dt=f["dt"],
            joint_kp=f["gains.joint_kp"],
            joint_kd=f["gains.joint_kd"],
            base_kp=f["gains.base_kp"],
            base_kd=f["gains.base_kd"],
            pd_kp_max=f["pd.kp_max"],
            pd_kd_max=f["pd.kd_max"],
            pd_kp_cap=f["pd.kp_cap"],
            pd_kd_cap=f["pd.kd_cap"],
            pd_gravity_compensation=f["pd.gravity_compensation"],
            w_desired_force=f["weights.desired_force"],
            w_other_force=f["weights.other_force"],
            w_torque=f["weights.torque"],
            w_hand_force=f["weights.hand_force"],
            w_inactive_force=f["weights.inactive_force"],
            w_base_slack=f["weights.base_slack"],
            w_support_tangential=f["weights.support_tangential"],
            moment_length=f["weights.moment_length"],
            qp_eps_abs=f["qp.eps_abs"],
            qp_eps_primal_inf=f["qp.eps_primal_inf"],
            qp_max_iter=f["qp.max_iter"],
            qp_warm_mu_eq=f["qp.warm_mu_eq"],
            qp_warm_mu_in=f["qp.warm_mu_in"],
            qp_active_set_step=f["qp.active_set_step"],
            qp_paper_closed_form=f["qp.paper_closed_form"],
            safe_reuse_ticks=f["safe.reuse_ticks"],
            safe_reanchor_ticks=f["safe.reanchor_ticks"],
            safe_brake_acceleration=f["safe.brake_acceleration"],
            contacts=tuple(contacts),
            hand=f["contacts.hand"],
            mu=f["contacts.mu"],
            support_weight_share=f["contacts.support_weight_share"],
            consistency_kv=f["contacts.consistency_kv"],
            project_supports=f["contacts.project_supports"],
            hand_on_threshold=f["hand.on_threshold"],
            hand_off_threshold=f["hand.off_threshold"],
            hand_off_ticks=f["hand.off_ticks"],
            hand_ramp_time=f["hand.ramp_time"],
            hand_paper_pinned=f["hand.paper_pinned"],
            hand_force_max=f["hand.force_max"],
            force_loop_enabled=f["force_loop.enabled"],
            force_loop_ki=f["force_loop.ki"],
            force_loop_limit=f["force_loop.limit"],
            trajectory_max_points=f["trajectory.max_points"],
            trajectory_limit_tolerance=f["trajectory.limit_tolerance"],
            trajectory_max_join_error=f["trajectory.max_join_error"],
        )


def load_controller_config(path: Path | str | None = None, **overrides: Any) -> ControllerConfig:
    """Load ``config/torque_controller.yaml`` (or ``path``); keyword overrides replace fields."""
    from primitive_wbc.params import load_params

    cfg = ControllerConfig.from_params(load_params("torque_controller", path))
    return replace(cfg, **overrides) if overrides else cfg
