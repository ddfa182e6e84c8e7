"""Rigid-body dynamics of G1 for the 1 kHz controller (Pinocchio, free-flyer root).

The model and its data are built once; :meth:`RobotDynamics.update` computes, per tick and
into preallocated arrays, the terms of the floating-base equation of motion (PAPER.md §3)

    M(q) a + h(q, v) = S^T tau + J_c(q)^T F,      h = C(q, v) v + g(q),

with q (nq = 36): pelvis position (m), quaternion x, y, z, w, 29 joint angles (rad); v (nv = 35):
pelvis linear and angular velocity in the pelvis frame, 29 joint rates, all in Pinocchio's
joint order (map other orders by name with :meth:`RobotDynamics.joint_index`).

Contact Jacobians are in ``LOCAL_WORLD_ALIGNED``: the velocity of the contact point (the
link origin plus the contact's offset) and the angular velocity of the link, both in world
axes. So ``J_c^T F`` is the generalized force of a wrench F = [force (N), torque (N m)] with
world axes about the contact point — the wrench the environment exerts on the robot. A foot
contributes 6 rows (force and torque), a point contact 3 (force only).

Pure Python: no rclpy import.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from primitive_wbc import robot
from wbc_controller_pkg.config import ContactConfig

log = logging.getLogger(__name__)

#: Number of base coordinates in v.
NB = 6


class RobotDynamics:
    """Pinocchio model and per-tick terms of the equation of motion with contacts.

    Parameters
    ----------
    contacts : sequence of ContactConfig
        The contacts whose Jacobians are computed, in the order of the stacked wrench F.
    model : pinocchio.Model, optional
        Free-flyer G1 model; by default :func:`primitive_wbc.robot.load_pinocchio_model`.

    Attributes
    ----------
    M : ndarray, shape (nv, nv)
        Joint-space inertia matrix, kg m^2 (symmetric).
    h : ndarray, shape (nv,)
        Nonlinear effects C(q, v) v + g(q), N / N m.
    J : ndarray, shape (nf, nv)
        Stacked contact Jacobians (LOCAL_WORLD_ALIGNED), rows per contact ``slices[i]``.
    dJv : ndarray, shape (nf,)
        Drift J_dot v of the contact points (classical acceleration at a = 0), m/s^2, rad/s^2.
    oMc : list of pinocchio.SE3
        World placement of each contact frame.
    """

    def __init__(self, contacts: Sequence[ContactConfig], model=None) -> None:
        self.model = model if model is not None else robot.load_pinocchio_model()
        self.contacts = tuple(contacts)
        self.frame_ids: list[int] = []
        for c in self.contacts:
            if not self.model.existFrame(c.link):
                raise ValueError(f"no frame {c.link!r} in the model")
            fid = self.model.getFrameId(c.link)
            if np.any(np.asarray(c.offset) != 0.0):
                parent = self.model.frames[fid]
                placement = parent.placement * pin.SE3(np.eye(3), np.asarray(c.offset))
                frame = pin.Frame(
                    f"{c.link}__contact",
                    parent.parentJoint,
                    fid,
                    placement,
                    pin.FrameType.OP_FRAME,
                )
                fid = self.model.addFrame(frame)
            self.frame_ids.append(fid)
        self.data = self.model.createData()
        self.nq, self.nv = self.model.nq, self.model.nv
        self.na = self.nv - NB
        self.joint_names = robot.joint_names(self.model)
        self.lower, self.upper, self.effort_limit = robot.joint_limits(self.model)
        self.mass = float(pin.computeTotalMass(self.model))
        self.gravity_norm = float(np.linalg.norm(self.model.gravity.linear))
        dims = [c.dim for c in self.contacts]
        starts = np.concatenate([[0], np.cumsum(dims)]).astype(int)
        self.slices = [slice(int(starts[i]), int(starts[i + 1])) for i in range(len(dims))]
        self.nf = int(starts[-1])
        d = self.data
        self._lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._zero_v = np.zeros(self.nv)
        self._iu = np.triu_indices(self.nv, 1)
        self._il = np.tril_indices(self.nv, -1)
        # Pinocchio 3's crba in the WORLD convention computes the joint Jacobians data.J on its
        # way (the same ones computeJointJacobians does, which each tick then skips); checked
        # here at a configuration away from neutral, else the separate call is kept.
        self._crba_args = ()
        self._crba_jacobians = False
        if hasattr(pin, "Convention"):
            q0 = pin.neutral(self.model)
            q0[7:] = np.linspace(-0.5, 0.5, self.model.nq - 7)
            q0[3:7] = pin.Quaternion(pin.exp3(np.array([0.1, -0.2, 0.3]))).coeffs()
            ref = self.model.createData()
            pin.computeJointJacobians(self.model, ref, q0)
            d.J[:] = 0.0
            pin.crba(self.model, d, q0, pin.Convention.WORLD)
            self._crba_args = (pin.Convention.WORLD,)
            self._crba_jacobians = bool(np.array_equal(d.J, ref.J)) and bool(np.any(ref.J))
        # Pinocchio 4's crba fills both triangles; older ones only the upper one.
        M0 = pin.crba(self.model, d, pin.neutral(self.model), *self._crba_args)
        self._mirror_M = not np.allclose(M0, M0.T)
        # eigenpy hands out Data's members (M, nle, oMf[i]) as views of Pinocchio's own
        # storage, which the algorithms overwrite in place: M, h and oMc then need no copy per
        # tick. Checked here (two reads of a member share memory), else copied each tick.
        self._alias = (
            not self._mirror_M
            and np.shares_memory(d.M, d.M)
            and np.shares_memory(d.nle, d.nle)
            and np.shares_memory(d.oMf[0].rotation, d.oMf[0].rotation)
        )
        if self._alias:
            self.M = d.M
            self.h = d.nle
            self.oMc: list[pin.SE3] = [d.oMf[fid] for fid in self.frame_ids]
        else:
            self.M = np.zeros((self.nv, self.nv))
            self.h = np.zeros(self.nv)
            self.oMc = [pin.SE3.Identity() for _ in self.contacts]
        self.J = np.zeros((self.nf, self.nv))
        self.dJv = np.zeros(self.nf)
        # per contact: frame, its rows of J and of dJv (views), 6-D or not
        self._rows = [
            (fid, self.J[s], self.dJv[s], s.stop - s.start == 6)
            for fid, s in zip(self.frame_ids, self.slices, strict=True)
        ]
        self._Minv = np.zeros((self.nv, self.nv))
        self._drift_rows: dict[tuple[int, ...], list] = {}

    def joint_index(self, names: Sequence[str]) -> np.ndarray:
        """Indices into the 29 actuated joints (Pinocchio order) of ``names``."""
        lookup = {n: i for i, n in enumerate(self.joint_names)}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise ValueError(f"unknown joints: {missing}")
        return np.array([lookup[n] for n in names], dtype=int)

    def update(self, q: np.ndarray, v: np.ndarray, drift: bool = True, drift_contacts=None) -> None:
        """Compute M, h, the contact placements and Jacobians at (q, v), and the drifts
        J_dot v if ``drift`` (else dJv keeps its last value: callers that do not use it skip
        a kinematics pass) of every contact, or of the indices ``drift_contacts`` only."""
        m, d, lwa = self.model, self.data, self._lwa
        pin.crba(m, d, q, *self._crba_args)  # WORLD convention: also data.J (see __init__)
        pin.nonLinearEffects(m, d, q, v)  # into d.nle
        if not self._alias:
            self.M[:] = d.M
            if self._mirror_M:
                iu = self._iu
                self.M[iu[1], iu[0]] = self.M[iu]
            self.h[:] = d.nle
        if not self._crba_jacobians:
            pin.computeJointJacobians(m, d, q)
        if drift:
            pin.forwardKinematics(m, d, q, v, self._zero_v)
        pin.updateFramePlacements(m, d)
        for fid, J_rows, _, six in self._rows:
            jac = pin.getFrameJacobian(m, d, fid, lwa)
            J_rows[:] = jac if six else jac[:3]
        if drift:
            rows = self._rows
            if drift_contacts is not None:
                rows = self._drift_rows.get(drift_contacts)
                if rows is None:
                    rows = self._drift_rows[drift_contacts] = [
                        self._rows[i] for i in drift_contacts
                    ]
            for fid, _, dJv_rows, six in rows:
                acc = pin.getFrameClassicalAcceleration(m, d, fid, lwa)
                dJv_rows[:] = acc.vector if six else acc.linear
        if not self._alias:
            self._copy_placements()

    def _copy_placements(self) -> None:
        for i, fid in enumerate(self.frame_ids):
            self.oMc[i] = self.data.oMf[fid].copy()

    def update_kinematics(self, q: np.ndarray) -> None:
        """Frame placements only (oMf, oMc) at q: what the PD baseline needs."""
        pin.framesForwardKinematics(self.model, self.data, q)
        if not self._alias:
            self._copy_placements()

    def minverse(self, q: np.ndarray) -> np.ndarray:
        """M(q)^-1, shape (nv, nv) (symmetric; an internal buffer), by Pinocchio's ABA-based
        algorithm (it fills the upper triangle only: mirrored here)."""
        Minv = self._Minv
        Minv[:] = pin.computeMinverse(self.model, self.data, q)
        il = self._il
        Minv[il] = Minv.T[il]
        return Minv

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalized gravity g(q), shape (nv,), N / N m."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Inverse dynamics M a + h, shape (nv,)."""
        return pin.rnea(self.model, self.data, q, v, a).copy()

    def effective_joint_inertia(self, q: np.ndarray) -> np.ndarray:
        """Effective inertia 1 / (M^-1)_jj of each actuated joint at q, shape (29,), kg m^2."""
        return 1.0 / np.diag(self.minverse(q))[NB:]

    def neutral_q(self, joint_positions: np.ndarray, base_xyz=(0.0, 0.0, 0.0)) -> np.ndarray:
        """q with an upright base at ``base_xyz`` (m) and the given 29 joint angles (rad)."""
        q = pin.neutral(self.model)
        q[:3] = base_xyz
        q[7:] = joint_positions
        return q

    def difference(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """Tangent vector from q0 to q1 (``pin.difference``), shape (nv,)."""
        return pin.difference(self.model, q0, q1)
