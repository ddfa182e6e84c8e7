"""Frozen configuration of the whole-body torque controller, built from
``config/torque_controller.yaml`` (ROS 2 parameter format, see :mod:`primitive_wbc.params`).

Pure Python: no rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

MODES = ("paper", "consistent", "pd")
CONTACT_KINDS = ("foot", "point")


def _vec(value: Any, n: int, name: str) -> tuple[float, ...]:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {n} finite numbers, got {value!r}")
    return tuple(float(x) for x in arr)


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
    kind: str = "point"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    desired: bool = True
    wrench: tuple[float, ...] = (0.0,) * 6
    sole_z: float = 0.0
    sole_x: tuple[float, float] = (-0.05, 0.12)
    sole_y: tuple[float, float] = (-0.025, 0.025)

    @property
    def dim(self) -> int:
        """Number of wrench components in the QP: 6 for a foot, 3 for a point contact."""
        return 6 if self.kind == "foot" else 3


@dataclass(frozen=True)
class ControllerConfig:
    """Every parameter of :class:`wbc_controller_pkg.controller.WholeBodyController`.

    See ``config/torque_controller.yaml`` for the meaning and units of each field.
    """

    mode: str = "consistent"
    dt: float = 0.001
    joint_kp: float = 400.0
    joint_kd: float = 40.0
    base_kp: float = 100.0
    base_kd: float = 20.0
    pd_kp_max: float = 300.0
    pd_kd_max: float = 10.0
    pd_kp_cap: float = 0.25
    pd_kd_cap: float = 0.5
    pd_gravity_compensation: bool = False
    w_desired_force: float = 10.0
    w_other_force: float = 1.0
    w_torque: float = 1e-3
    w_hand_force: float = 1e3
    w_inactive_force: float = 1e6
    w_base_slack: float = 1e7
    moment_length: float = 0.05
    qp_eps_abs: float = 1e-7
    qp_eps_primal_inf: float = 1e-8
    qp_max_iter: int = 100
    qp_warm_mu_eq: float = 1e-5
    qp_warm_mu_in: float = 1e-4
    qp_active_set_step: bool = True
    qp_paper_closed_form: bool = True
    safe_reuse_ticks: int = 2
    safe_reanchor_ticks: int = 5
    safe_brake_acceleration: float = 30.0
    contacts: tuple[ContactConfig, ...] = field(default_factory=tuple)
    hand: str = "right_hand_contact"
    mu: float = 0.7
    support_weight_share: float = 0.25
    consistency_kv: float = 20.0
    project_supports: bool = False
    hand_on_threshold: float = 0.5
    hand_off_threshold: float = 0.1
    hand_off_ticks: int = 30
    hand_ramp_time: float = 0.1
    hand_force_max: float = 40.0
    force_loop_enabled: bool = True
    force_loop_ki: float = 30.0
    force_loop_limit: float = 8.0
    trajectory_max_points: int = 20000
    trajectory_limit_tolerance: float = 0.02
    trajectory_max_join_error: float = 0.1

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
    def from_params(cls, p: dict[str, Any]) -> ControllerConfig:
        """Build from the nested ``ros__parameters`` mapping of ``torque_controller``."""
        g = p.get("gains", {})
        pd = p.get("pd", {})
        w = p.get("weights", {})
        qp = p.get("qp", {})
        c = p.get("contacts", {})
        h = p.get("hand", {})
        fl = p.get("force_loop", {})
        tr = p.get("trajectory", {})
        contacts = []
        for name in c.get("names", []):
            d = c.get(name, {})
            normal = np.asarray(_vec(d.get("normal", (0, 0, 1)), 3, f"{name}.normal"))
            if np.linalg.norm(normal) < 1e-9:
                raise ValueError(f"{name}.normal must be non-zero")
            normal = normal / np.linalg.norm(normal)
            wrench = _vec(d.get("force", (0, 0, 0)), 3, f"{name}.force") + _vec(
                d.get("torque", (0, 0, 0)), 3, f"{name}.torque"
            )
            contacts.append(
                ContactConfig(
                    link=name,
                    kind=str(d.get("kind", "point")),
                    offset=_vec(d.get("offset", (0, 0, 0)), 3, f"{name}.offset"),
                    normal=tuple(float(x) for x in normal),
                    desired=bool(d.get("desired", True)),
                    wrench=wrench,
                    sole_z=float(d.get("sole_z", 0.0)),
                    sole_x=_vec(d.get("sole_x", (-0.05, 0.12)), 2, f"{name}.sole_x"),
                    sole_y=_vec(d.get("sole_y", (-0.025, 0.025)), 2, f"{name}.sole_y"),
                )
            )
        return cls(
            mode=str(p.get("mode", "consistent")),
            dt=float(p.get("dt", 0.001)),
            joint_kp=float(g.get("joint_kp", 400.0)),
            joint_kd=float(g.get("joint_kd", 40.0)),
            base_kp=float(g.get("base_kp", 100.0)),
            base_kd=float(g.get("base_kd", 20.0)),
            pd_kp_max=float(pd.get("kp_max", 300.0)),
            pd_kd_max=float(pd.get("kd_max", 10.0)),
            pd_kp_cap=float(pd.get("kp_cap", 0.25)),
            pd_kd_cap=float(pd.get("kd_cap", 0.5)),
            pd_gravity_compensation=bool(pd.get("gravity_compensation", False)),
            w_desired_force=float(w.get("desired_force", 10.0)),
            w_other_force=float(w.get("other_force", 1.0)),
            w_torque=float(w.get("torque", 1e-3)),
            w_hand_force=float(w.get("hand_force", 1e3)),
            w_inactive_force=float(w.get("inactive_force", 1e6)),
            w_base_slack=float(w.get("base_slack", 1e7)),
            moment_length=float(w.get("moment_length", 0.05)),
            qp_eps_abs=float(qp.get("eps_abs", 1e-7)),
            qp_eps_primal_inf=float(qp.get("eps_primal_inf", 1e-8)),
            qp_max_iter=int(qp.get("max_iter", 100)),
            qp_warm_mu_eq=float(qp.get("warm_mu_eq", 1e-5)),
            qp_warm_mu_in=float(qp.get("warm_mu_in", 1e-4)),
            qp_active_set_step=bool(qp.get("active_set_step", True)),
            qp_paper_closed_form=bool(qp.get("paper_closed_form", True)),
            safe_reuse_ticks=int(p.get("safe", {}).get("reuse_ticks", 2)),
            safe_reanchor_ticks=int(p.get("safe", {}).get("reanchor_ticks", 5)),
            safe_brake_acceleration=float(p.get("safe", {}).get("brake_acceleration", 30.0)),
            contacts=tuple(contacts),
            hand=str(c.get("hand", "")),
            mu=float(c.get("mu", 0.7)),
            support_weight_share=float(c.get("support_weight_share", 0.25)),
            consistency_kv=float(c.get("consistency_kv", 20.0)),
            project_supports=bool(c.get("project_supports", False)),
            hand_on_threshold=float(h.get("on_threshold", 0.5)),
            hand_off_threshold=float(h.get("off_threshold", 0.1)),
            hand_off_ticks=int(h.get("off_ticks", 30)),
            hand_ramp_time=float(h.get("ramp_time", 0.1)),
            hand_force_max=float(h.get("force_max", 40.0)),
            force_loop_enabled=bool(fl.get("enabled", True)),
            force_loop_ki=float(fl.get("ki", 30.0)),
            force_loop_limit=float(fl.get("limit", 8.0)),
            trajectory_max_points=int(tr.get("max_points", 20000)),
            trajectory_limit_tolerance=float(tr.get("limit_tolerance", 0.02)),
            trajectory_max_join_error=float(tr.get("max_join_error", 0.1)),
        )


def load_controller_config(path: Path | str | None = None, **overrides: Any) -> ControllerConfig:
    """Load ``config/torque_controller.yaml`` (or ``path``); keyword overrides replace fields."""
    from primitive_wbc.params import load_params

    cfg = ControllerConfig.from_params(load_params("torque_controller", path))
    return replace(cfg, **overrides) if overrides else cfg
