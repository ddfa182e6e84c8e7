"""The whole-body QPs of PAPER.md §3 (Eqs. 29–44) and a physically consistent one beyond it.

Both are ProxSuite dense QPs sized once and warm-started from the previous tick's result;
every solve is gated on its status and on the finiteness of its result.

``PaperQP`` — exactly the paper: u = [tau; F_desired; F_other], the weighted cost of Eq. 29

    Gamma(u) = w_F(d) sum_{i in F(d)} |F_i - F_i^(d)|^2 + w_F sum_{i in F-bar} |F_i|^2
               + w_tau |tau|^2,

subject only to the equation of motion evaluated at the desired acceleration of Eq. 34,
``M a_d + h = S^T tau + J_c^T F`` (35 equalities).

``ConsistentQP`` — what the paper leaves out:

- the desired acceleration is first made consistent with the contacts: the M-weighted
  projection of a_d onto ``J_c a + J_dot_c v = -k_v J_c v`` for the hand while it
  touches (blended in with the contact's ramp; the supports optionally), so the joint PD of
  Eq. 34 never pushes the hand into the wall — the wall force is the QP's, not a side
  effect of a posture error — and the hand's velocity at the wall is damped;
- a slack on the base acceleration keeps the QP feasible when the contacts cannot produce
  the desired base acceleration;
- tau is eliminated (tau = (M a + h)_j - J_j^T F), leaving the wrenches F as the only
  variables and the 6 base rows of the equation of motion as equalities;
- unilateral normal forces and friction pyramids on every contact, the centre of pressure
  inside each foot's sole rectangle, and the URDF torque limits as inequalities;
- the hand's wrench target comes from the closed force loop of the controller.

Pure Python: no rclpy import.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import proxsuite
from scipy.linalg.lapack import dposv, dpotrf, dpotrs

from wbc_controller_pkg.config import ControllerConfig
from wbc_controller_pkg.dynamics import NB, RobotDynamics

log = logging.getLogger(__name__)

_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
#: Stand-in for an unbounded inequality side, N or N m.
BIG = 1e6


def desired_acceleration(
    dyn: RobotDynamics,
    q: np.ndarray,
    v: np.ndarray,
    q_ref: np.ndarray,
    v_ref: np.ndarray,
    a_ref: np.ndarray,
    kp: np.ndarray,
    kd: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """Eq. 34: ``a_d = a_s + K_D (v_s - v) + K_P (q_s (-) q)`` for base and joints.

    Parameters
    ----------
    q, q_ref : ndarray, shape (nq,)
        Measured and reference configuration; the base error is ``pin.difference(q, q_s)``
        (pelvis frame, m and rad).
    v, v_ref, a_ref : ndarray, shape (nv,)
        Measured velocity, reference velocity (m/s, rad/s) and acceleration (m/s^2, rad/s^2).
    kp, kd : ndarray, shape (nv,)
        Gains, 1/s^2 and 1/s.
    out : ndarray, shape (nv,)
        Written with a_d and returned.
    """
    out[:] = a_ref + kd * (v_ref - v) + kp * dyn.difference(q, q_ref)
    return out


class QPResult:
    """Outcome of one solve: tau (29,), F (nf,), the acceleration used (nv,), status."""

    __slots__ = ("tau", "F", "a", "ok", "status", "iterations", "solve_us")

    def __init__(self, na: int, nf: int, nv: int) -> None:
        self.tau = np.zeros(na)
        self.F = np.zeros(nf)
        self.a = np.zeros(nv)
        self.ok = False
        self.status = -1
        self.iterations = 0
        self.solve_us = 0.0


def _make_qp(n: int, n_eq: int, n_in: int, cfg: ControllerConfig):
    qp = proxsuite.proxqp.dense.QP(n, n_eq, n_in)
    s = qp.settings
    s.eps_abs = cfg.qp_eps_abs
    s.eps_rel = 0.0
    s.eps_primal_inf = cfg.qp_eps_primal_inf
    s.max_iter = cfg.qp_max_iter
    s.max_iter_in = cfg.qp_max_iter  # a failing solve must stay cheap (default 1500 inner)
    s.verbose = False
    s.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
    return qp


class _BaseQP:
    """Shared bookkeeping: weights and references per contact, activity, result gating."""

    def __init__(self, dyn: RobotDynamics, cfg: ControllerConfig) -> None:
        self.dyn = dyn
        self.cfg = cfg
        self.na, self.nv, self.nf = dyn.na, dyn.nv, dyn.nf
        self.result = QPResult(self.na, self.nf, self.nv)
        self._initialized = False
        self.qp = None
        #: Solves that failed warm-started and were retried cold.
        self.cold_retries = 0

    def _gate(self, x: np.ndarray, status) -> bool:
        r = self.result
        r.status = int(status.value) if hasattr(status, "value") else int(status)
        r.ok = bool(status == _SOLVED) and bool(np.all(np.isfinite(x)))
        return r.ok

    def _run(self, H, g, A, b, C, l, u) -> np.ndarray | None:
        """Init once, then update + warm-started solve; None if the data are not finite."""
        t0 = time.perf_counter()
        # H, A, C derive from M and J, finite when q is (checked by the caller); g and b carry
        # every other input.
        if not (np.isfinite(g).all() and np.isfinite(b).all()):
            self.result.ok = False
            self.result.status = -2
            self.result.solve_us = (time.perf_counter() - t0) * 1e6
            return None
        warm = self._initialized
        if not warm:
            self.qp.init(H, g, A, b, C, l, u)
            self._initialized = True
        else:
            self.qp.update(H, g, A, b, C, l, u)
        self.qp.solve()
        x = self.qp.results.x
        ok = self._gate(x, self.qp.results.info.status)
        if not ok and warm:
            # A warm start far from the solution can end "primal infeasible" on a feasible
            # problem (FACTS.md): retry once from a cold start before falling back.
            self.cold_retries += 1
            self.qp.init(H, g, A, b, C, l, u)
            self.qp.solve()
            x = self.qp.results.x
            ok = self._gate(x, self.qp.results.info.status)
        self.result.solve_us = (time.perf_counter() - t0) * 1e6
        self.result.iterations = int(self.qp.results.info.iter)
        if not ok:
            # Do not warm-start the next solve from a failed one.
            self._initialized = False
            return None
        return x


class PaperQP(_BaseQP):
    """Eqs. 29–44: u = [tau (29); F (nf)], cost Eq. 29, only the 35 EoM equalities.

    A contact that is not touching (the hand before contact) stays a variable, pinned to
    zero by a large weight (``w_inactive_force``, blended in by the controller) — the problem
    keeps its size, so the solver is built once.
    """

    def __init__(self, dyn: RobotDynamics, cfg: ControllerConfig) -> None:
        super().__init__(dyn, cfg)
        na, nf, nv = self.na, self.nf, self.nv
        self.n = na + nf
        self.qp = _make_qp(self.n, nv, 0, cfg)
        self.H = np.zeros((self.n, self.n))
        self.g = np.zeros(self.n)
        self.A = np.zeros((nv, self.n))
        self.A[NB:, :na] = np.eye(na)  # S^T
        self.b = np.zeros(nv)
        self._w = np.zeros(self.n)
        self._w[:na] = cfg.w_torque
        self._diag = np.arange(self.n)

    def solve(
        self,
        a_d: np.ndarray,
        F_ref: np.ndarray,
        w_F: np.ndarray,
        active: np.ndarray,
    ) -> QPResult | None:
        """Solve for tau and F at the desired acceleration ``a_d`` (nv,).

        Parameters
        ----------
        F_ref : ndarray, shape (nf,)
            Desired wrenches F^(d) (zero for F-bar), world axes, N and N m.
        w_F : ndarray, shape (nf,)
            Weight per wrench component (w_F(d) or w_F).
        active : ndarray of bool, shape (nf,)
            False rows are pinned to zero (contact not touching).
        """
        dyn, na = self.dyn, self.na
        self._w[na:] = np.where(active, w_F, self.cfg.w_inactive_force)
        self.H[self._diag, self._diag] = 2.0 * self._w
        self.g[:na] = 0.0
        self.g[na:] = -2.0 * self._w[na:] * np.where(active, F_ref, 0.0)
        self.A[:, na:] = dyn.J.T
        self.b[:] = dyn.M @ a_d + dyn.h
        x = self._run(self.H, self.g, self.A, self.b, None, None, None)
        if x is None:
            return None
        r = self.result
        r.tau[:] = x[:na]
        r.F[:] = x[na:]
        r.a[:] = a_d
        return r


class ConsistentQP(_BaseQP):
    """Contact-consistent acceleration, tau eliminated, wrench variables with inequalities.

    Variables x = [F (nf); delta (6)], delta a slack on the base acceleration (weight
    ``w_base_slack``) that keeps the QP feasible when the contacts' friction or CoP cannot
    produce the desired base acceleration. With ``a' = a + [delta; 0]``:

    - equalities, the 6 base rows: ``J_b^T F - M_bb delta = (M a + h)_b``;
    - tau = (M a' + h)_j - J_j^T F = tau0 + G x with ``G = [-J_j^T, M_jb]``;
    - inequalities per contact (5 rows: normal bounds and a 4-sided friction pyramid on the
      force), per foot 4 centre-of-pressure rows, and 29 torque-limit rows on tau;
    - cost ``sum w_i |F_i - F_i^ref|^2 + w_tau |tau|^2 + w_delta |delta|^2``.
    """

    def __init__(self, dyn: RobotDynamics, cfg: ControllerConfig, hand: str | None) -> None:
        super().__init__(dyn, cfg)
        na, nf, nv = self.na, self.nf, self.nv
        contacts = dyn.contacts
        self.n = nf + NB
        self.n_fric = 5 * len(contacts)
        self.feet = [i for i, c in enumerate(contacts) if c.kind == "foot"]
        self.n_cop = 4 * len(self.feet)
        self.n_in = self.n_fric + self.n_cop + na
        self.qp = _make_qp(self.n, NB, self.n_in, cfg)
        self.H = np.zeros((self.n, self.n))
        self.g = np.zeros(self.n)
        self.A = np.zeros((NB, self.n))
        self.b = np.zeros(NB)
        self.C = np.zeros((self.n_in, self.n))
        self.l = np.zeros(self.n_in)
        self.u = np.zeros(self.n_in)
        self.hand = None if hand is None else [c.link for c in contacts].index(hand)
        self.tau_min = -dyn.effort_limit
        self.tau_max = dyn.effort_limit.copy()
        mu = cfg.mu
        # Friction rows (world frame, constant: contact normals are fixed in the world).
        for i, c in enumerate(contacts):
            s = dyn.slices[i]
            n = np.asarray(c.normal)
            t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            t1 /= np.linalg.norm(t1)
            t2 = np.cross(n, t1)
            r = 5 * i
            self.C[r, s.start : s.start + 3] = n
            self.l[r], self.u[r] = 0.0, BIG
            for k, t in enumerate((t1, -t1, t2, -t2)):
                self.C[r + 1 + k, s.start : s.start + 3] = t - mu * n
                self.l[r + 1 + k], self.u[r + 1 + k] = -BIG, 0.0
        self._cop_local = []
        for i in self.feet:
            c = contacts[i]
            sz = c.sole_z
            (x0, x1), (y0, y1) = c.sole_x, c.sole_y
            # Rows on [f_l; tau_l] (link axes, about the link origin): -tau_sy and tau_sx at the
            # sole point below the origin, against the normal force f_lz.
            rows = np.zeros((4, 6))
            rows[0] = [sz, 0, -x1, 0, -1, 0]  # -tau_sy - x_max f_z <= 0
            rows[1] = [-sz, 0, x0, 0, 1, 0]  # x_min f_z + tau_sy <= 0
            rows[2] = [0, sz, -y1, 1, 0, 0]  # tau_sx - y_max f_z <= 0
            rows[3] = [0, -sz, y0, -1, 0, 0]  # y_min f_z - tau_sx <= 0
            self._cop_local.append(rows)
        self._cop_local = np.array(self._cop_local).reshape(len(self.feet), 4, 6)
        self._cop_world = np.zeros_like(self._cop_local)
        self._RT = np.zeros((len(self.feet), 6, 6))
        # index arrays of the CoP block of each foot in C (rows r0 + 4k.., its 6 columns)
        r0 = self.n_fric
        rows = np.array([[r0 + 4 * k + j for j in range(4)] for k in range(len(self.feet))])
        cols = np.array([np.arange(dyn.slices[i].start, dyn.slices[i].stop) for i in self.feet])
        self._cop_rows = rows.reshape(len(self.feet), 4, 1)
        self._cop_cols = cols.reshape(len(self.feet), 1, 6)
        self.l[r0 : r0 + self.n_cop] = -BIG
        self.u[r0 : r0 + self.n_cop] = 0.0
        self._r_tau = self.n_fric + self.n_cop
        self.G = self.C[self._r_tau :]  # tau = tau0 + G x: the torque-limit rows, a view
        self._w_src = None
        self._w = np.zeros(self.n)
        self._w[nf:] = cfg.w_base_slack
        self._F_ref = np.zeros(self.n)
        self._b_full = np.zeros(nv)
        # Row sets of the consistency projection: supports (every contact but the hand, which
        # must be the last contact) and all.
        if self.hand is not None and self.hand != len(contacts) - 1:
            raise ValueError("the hand must be the last contact")
        ns = dyn.slices[self.hand].start if self.hand is not None else nf
        self.rows_sup = slice(0, ns)
        self.rows_all = slice(0, nf)
        self._diag = np.diag_indices(self.n)
        self.slack = np.zeros(NB)

    def project(
        self,
        a_d: np.ndarray,
        v: np.ndarray,
        M: np.ndarray,
        hand_blend: float,
        project_supports: bool = True,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Contact-consistent acceleration closest to a_d in the metric M.

        ``a = a_d - M^-1 J^T (J M^-1 J^T)^-1 (J a_d + J_dot v + k_v J v)`` over the support
        rows (if ``project_supports``), and over support and hand rows; the two are blended
        by ``hand_blend`` s in [0, 1]: ``a = (1 - s) a_sup + s a_all``, linear in s, so the
        hand's entry does not make the acceleration jump. ``J M^-1 J^T`` is regularised by
        1e-9 of its mean diagonal (the support rows are redundant when the seat and the feet
        over-constrain the legs).
        """
        dyn, kv = self.dyn, self.cfg.consistency_kv
        out = np.empty(self.nv) if out is None else out
        hand = self.hand
        use_hand = hand is not None and hand_blend > 0.0
        if not project_supports and not use_hand:
            out[:] = a_d
            return out
        if project_supports:
            rows = self.rows_all if use_hand else self.rows_sup
        else:
            rows = dyn.slices[hand]
        J = dyn.J[rows]
        L, info = dpotrf(M, lower=1, clean=0)
        MJt = dpotrs(L, J.T, lower=1)[0]  # M^-1 J^T
        if info != 0 or not np.isfinite(MJt).all():
            out[:] = np.nan  # M not positive definite: let the QP gate fail safe
            return out
        G = J @ MJt
        G[np.diag_indices_from(G)] += 1e-9 * (1.0 + np.trace(G) / G.shape[0])
        err = J @ (a_d + kv * v) + dyn.dJv[rows]
        if not project_supports:
            x = dposv(G, err)[1]
            out[:] = a_d - hand_blend * (MJt @ x)
            return out
        if not use_hand:
            out[:] = a_d - MJt @ dposv(G, err)[1]
            return out
        ns = self.rows_sup.stop
        x_sup = dposv(G[:ns, :ns], err[:ns])[1]
        x_all = dposv(G, err)[1]
        # (1 - s)(a_d - MJt_s x_sup) + s (a_d - MJt x_all)
        out[:] = a_d - (1.0 - hand_blend) * (MJt[:, :ns] @ x_sup) - hand_blend * (MJt @ x_all)
        return out

    def solve(
        self,
        a: np.ndarray,
        F_ref: np.ndarray,
        w_F: np.ndarray,
        hand_active: bool,
    ) -> QPResult | None:
        """Solve for F at the (consistent) acceleration ``a`` (nv,); tau recovered after.

        Parameters
        ----------
        F_ref : ndarray, shape (nf,)
            Wrench targets, world axes, N and N m (the hand's: the closed-loop command).
        w_F : ndarray, shape (nf,)
            Weight per wrench component.
        hand_active : bool
            False pins the hand's force to zero (its normal bounds become [0, 0]).
        """
        dyn, nf, cfg = self.dyn, self.nf, self.cfg
        J, M = dyn.J, dyn.M
        b = self._b_full
        np.dot(M, a, out=b)
        b += dyn.h
        tau0 = b[NB:]
        G = self.G  # a view of the torque rows of C
        np.negative(J[:, NB:].T, out=G[:, :nf])
        G[:, nf:] = M[NB:, :NB]
        if w_F is not self._w_src:
            self._w[:nf] = w_F
            self._w_src = w_F
        self._F_ref[:nf] = F_ref
        wt = 2.0 * cfg.w_torque
        np.matmul(G.T, G, out=self.H)
        self.H *= wt
        self.H[self._diag] += 2.0 * self._w
        np.multiply(self._w, self._F_ref, out=self.g)
        self.g *= -2.0
        self.g += wt * (G.T @ tau0)
        self.A[:, :nf] = J[:, :NB].T
        self.A[:, nf:] = M[:NB, :NB]
        self.A[:, nf:] *= -1.0
        self.b[:] = b[:NB]
        # CoP rows in the world frame: local rows times blockdiag(R^T, R^T), all feet at once.
        if self.feet:
            RT6 = self._RT
            for k, i in enumerate(self.feet):
                RT = dyn.oMc[i].rotation.T
                RT6[k, :3, :3] = RT
                RT6[k, 3:, 3:] = RT
            np.matmul(self._cop_local, RT6, out=self._cop_world)
            self.C[self._cop_rows, self._cop_cols] = self._cop_world
        rt = self._r_tau
        np.subtract(self.tau_min, tau0, out=self.l[rt:])
        np.subtract(self.tau_max, tau0, out=self.u[rt:])
        if self.hand is not None:
            self.u[5 * self.hand] = cfg.hand_force_max if hand_active else 0.0
        x = self._run(self.H, self.g, self.A, self.b, self.C, self.l, self.u)
        if x is None:
            return None
        r = self.result
        r.F[:] = x[:nf]
        self.slack[:] = x[nf:]
        r.tau[:] = tau0 + G @ x
        r.a[:] = a
        r.a[:NB] += x[nf:]
        return r
