"""Baseline joint PD position controller, the paper's Eq. 45, with inertia-capped gains.

    tau = K_p (q_d - q) + K_d (q_dot_d - q_dot)          (+ g_j(q) if gravity_compensation)

Gains per joint come from its effective inertia m_j = 1 / (M^-1)_jj, the smaller over the
given postures (an extended arm's shoulder-yaw inertia drops several times, FACTS.md):

    K_p = min(kp_max, kp_cap m_j / dt^2),   K_d = min(kd_max, 2 sqrt(K_p m_j), kd_cap m_j / dt)

so that the explicit 1 ms discretisation stays stable at the light wrist and ankle joints.

Pure Python: no rclpy import.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wbc_controller_pkg.config import ControllerConfig
from wbc_controller_pkg.dynamics import RobotDynamics


def inertia_capped_gains(
    dyn: RobotDynamics, postures_q: Sequence[np.ndarray], cfg: ControllerConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Joint gains (K_p N m/rad, K_d N m s/rad), each shape (29,), for the Eq. 45 baseline."""
    m = np.min([dyn.effective_joint_inertia(q) for q in postures_q], axis=0)
    dt = cfg.dt
    kp = np.minimum(cfg.pd_kp_max, cfg.pd_kp_cap * m / dt**2)
    kd = np.minimum.reduce(
        [np.full_like(m, cfg.pd_kd_max), 2.0 * np.sqrt(kp * m), cfg.pd_kd_cap * m / dt]
    )
    return kp, kd


def pd_torque(
    q: np.ndarray,
    v: np.ndarray,
    q_d: np.ndarray,
    v_d: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """Eq. 45 on the 29 joints: q, q_d rad; v, v_d rad/s; writes tau (N m) into ``out``."""
    out[:] = kp * (q_d - q) + kd * (v_d - v)
    return out
