"""The whole-body QPs of PAPER.md §3 (Eqs. 29–44) and a physically consistent one beyond it.

Both are sized once (buffers and ProxSuite dense QPs, warm-started from the previous tick's
result); every solve is gated on its status and on the finiteness of its result. The consistent QP
first tries an active-set step (see ``ConsistentQP._active_set_step``): the KKT system of the
last solution's active constraints, accepted only if it satisfies the QP's optimality
conditions to ProxSuite's tolerance — the same optimum, without the solver's iterations; on
the recorded wall contact it answers 99% of the ticks, ProxSuite the rest.

``PaperQP`` — exactly the paper: u = [tau; F_desired; F_other], the weighted cost of Eq. 29

    Gamma(u) = w_F(d) sum_{i in F(d)} |F_i - F_i^(d)|^2 + w_F sum_{i in F-bar} |F_i|^2
               + w_tau |tau|^2,

subject only to the equation of motion evaluated at the desired acceleration of Eq. 34,
``M a_d + h = S^T tau + J_c^T F`` (35 equalities).

It is solved in closed form (one Cholesky solve of its KKT system, ``qp.paper_closed_form``)
or, for comparison, by ProxSuite; see ``PaperQP``.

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
import math
import time

import numpy as np
import proxsuite
from scipy.linalg.lapack import dgesv, dgetrs, dposv, dpotrf, dpotrs

from wbc_controller_pkg.config import ControllerConfig
from wbc_controller_pkg.dynamics import NB, RobotDynamics

log = logging.getLogger(__name__)

_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
_SOLVED_INT = int(_SOLVED.value)
_WARM = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
# reductions without ndarray methods' Python-level wrappers
_max = np.maximum.reduce
_min = np.minimum.reduce
_sum = np.add.reduce


#: Largest distance (N, N m; m/s^2 for the base slack) between ProxSuite's optimum and its
#: polish by the KKT solve of its active set (:meth:`ConsistentQP._active_set_step`):
#: measured 1e-9 and below where both are the optimum, far above where the set is wrong.
_POLISH_TOL = 1e-5
#: ProxSuite's optimum where no polish applies is rounded to this grid (2^-30 ~ 1e-9 of its
#: units, far below its eps_abs): only a value within ~1e-13 of a grid point could still
#: round two ways between two runs.
_GRID = 2.0**-30
_GRID_INV = 2.0**30

#: Stand-in for an unbounded inequality side, N or N m.
BIG = 1e6
#: ``QPResult.status`` of a solve refused because its data are not finite.
STATUS_NON_FINITE = -2
#: ``QPResult.status`` of a closed-form solve whose system is singular (not positive definite)
#: or whose solution misses the equalities by more than ``qp.eps_abs``.
STATUS_SINGULAR = -3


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
    work: np.ndarray | None = None,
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
    work : ndarray, shape (nv,), optional
        Scratch buffer (the 1 kHz loop passes one: no temporaries).
    """
    work = np.empty_like(out) if work is None else work
    np.subtract(v_ref, v, out=out)
    out *= kd
    out += a_ref
    np.multiply(kp, dyn.difference(q, q_ref), out=work)
    out += work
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
    """A dense ProxSuite QP of these sizes (settings of ``cfg``; ``init`` on the first solve).

    ProxSuite's dense solve depends, in its last bits, on where its workspace lands in memory
    (the same QP solved by two objects of one process: two results 1e-13 apart), and ``init``
    (the first solve, and every cold restart) re-allocates it. Runs stay bit-reproducible
    because the consistent QP does not pass those bits on: see
    :meth:`ConsistentQP._solve` (polish by the KKT solve of the active set, or rounding).
    """
    qp = proxsuite.proxqp.dense.QP(n, n_eq, n_in)
    s = qp.settings
    s.eps_abs = cfg.qp_eps_abs
    s.eps_rel = 0.0
    s.eps_primal_inf = cfg.qp_eps_primal_inf
    s.max_iter = cfg.qp_max_iter
    s.max_iter_in = cfg.qp_max_iter  # a failing solve must stay cheap (default 1500 inner)
    s.verbose = False
    s.initial_guess = _WARM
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
        #: (mu_eq, mu_in) each warm-started solve restarts from; None keeps the last solve's.
        self._warm_mu: tuple[float, float] | None = None

    def _gate(self, x: np.ndarray, status) -> bool:
        r = self.result
        r.status = int(status.value) if hasattr(status, "value") else int(status)
        # a sum is finite only if every entry is (an overflow also fails, on the safe side)
        r.ok = status == _SOLVED and math.isfinite(x.sum())
        return r.ok

    def _finite_data(self, g: np.ndarray, b: np.ndarray, check=None) -> bool:
        """False (status -2) unless g, b (and ``check``) are finite: with M and J (finite when
        q is, checked by the caller) they carry every input of the QP."""
        total = float(_sum(g)) + float(_sum(b))
        if check is not None:
            total += float(_sum(check))
        if math.isfinite(total):
            return True
        self.result.ok = False
        self.result.status = STATUS_NON_FINITE
        return False

    def _run(self, H, g, A, b, C, l, u) -> np.ndarray | None:
        """Update + warm-started solve (the first, and after a failure: cold); None if the
        data are not finite or no solve succeeds."""
        t0 = time.perf_counter()
        if not self._finite_data(g, b):
            self.result.solve_us = (time.perf_counter() - t0) * 1e6
            return None
        qp = self.qp
        warm = self._initialized
        if not warm:
            x = self._cold(H, g, A, b, C, l, u)
            self._initialized = True
        else:
            if self._warm_mu is None:
                qp.update(H, g, A, b, C, l, u)
            else:
                qp.update(H, g, A, b, C, l, u, mu_eq=self._warm_mu[0], mu_in=self._warm_mu[1])
            qp.solve()
            x = qp.results.x
        ok = self._gate(x, qp.results.info.status)
        if not ok and warm:
            # A warm start far from the solution can end "primal infeasible" on a feasible
            # problem (FACTS.md): retry once from a cold start before falling back.
            self.cold_retries += 1
            x = self._cold(H, g, A, b, C, l, u)
            ok = self._gate(x, qp.results.info.status)
        self.result.iterations = qp.results.info.iter
        self.result.solve_us = (time.perf_counter() - t0) * 1e6
        if not ok:
            # Do not warm-start the next solve from a failed one.
            self._initialized = False
            return None
        return x

    def _cold(self, H, g, A, b, C, l, u) -> np.ndarray:
        """A solve from a fresh ``init`` (ProxSuite's cold start: its preconditioner, its
        default proximal parameters, no initial guess)."""
        qp = self.qp
        qp.init(H, g, A, b, C, l, u)
        qp.solve()
        return qp.results.x


class PaperQP(_BaseQP):
    """Eqs. 29–44: u = [tau (29); F (nf)], cost Eq. 29, only the 35 EoM equalities.

    A contact that is not touching (the hand before contact) stays a variable, pinned to
    zero by a large weight (``w_inactive_force``) — the problem keeps its size, so the solver
    is built once. While the hand touches the controller pins it to its ramped desired force
    by the same weight (``hand.paper_pinned``), or blends its weight to w_F(d).

    Solved in closed form (``qp.paper_closed_form``, the default) or by ProxSuite. The QP

        min_u  (u - u_r)^T W (u - u_r)   s.t.  A u = b,
        W = diag(w_tau 1_29, w_F),  u_r = [0; F^(d)],  A = [S^T  J_c^T],  b = M a_d + h,

    has a diagonal Hessian 2W (Eq. 29 weighs each component on its own) and equalities only,
    so its optimum is one linear solve. Stationarity ``W (u - u_r) = A^T y`` gives
    ``u = u_r + W^-1 A^T y``; the EoM then ask

        (A W^-1 A^T) y = b - A u_r,   A W^-1 A^T = J_c^T W_F^-1 J_c + blockdiag(0_6, I_29 / w_tau),

    a 35 x 35 symmetric positive definite system (when the contacts' base rows J_b^T span the
    6 base wrenches) solved by Cholesky (LAPACK dposv), then ``F = F^(d) + W_F^-1 J_c y`` and
    ``tau = y_j / w_tau``. Stationarity holds by construction; the EoM residual
    ``|J_c^T F + S^T tau - b|_inf`` is checked against ``qp.eps_abs`` (ProxSuite's own stopping
    test for this QP, whose dual residual is then zero to rounding), after one step of
    iterative refinement if needed. A system that is not positive definite (the contacts
    cannot balance the base) or whose solution misses the tolerance fails with status
    :data:`STATUS_SINGULAR`, and non-finite data with :data:`STATUS_NON_FINITE`, as
    ProxSuite's failures do: the controller then applies its fallback torque.

    Measured on G1 (6 contacts, nf = 24), against ProxSuite's warm-started solve of the
    same data: the same optimum to ~1e-13 N, N m (ProxSuite at eps_abs 1e-12), at 1/5 (alone)
    to 1/2.5 (bench_controller, closed loop) of its cost. Of the three closed forms tried —
    this one; tau eliminated (``tau = (M a_d + h)_j - J_j^T F``) and a 24 x 24 Cholesky of
    ``W_F + w_tau J_j J_j^T`` (diagonal plus a full-rank product, not low rank) with a 6 x 6
    Schur complement for the base rows; tau eliminated and one 30 x 30 KKT LU — this one
    makes the fewest calls and was the fastest (24 / 29 / 28 us, best of 5000 interleaved).
    """

    def __init__(self, dyn: RobotDynamics, cfg: ControllerConfig) -> None:
        super().__init__(dyn, cfg)
        na, nf, nv = self.na, self.nf, self.nv
        self.n = na + nf
        self.closed_form = cfg.qp_paper_closed_form
        if not self.closed_form:
            self.qp = _make_qp(self.n, nv, 0, cfg)
        # the problem data of the docstring: H = 2W, g = -2 W u_r, A, b (dense, for ProxSuite;
        # in closed form filled only on request, see dense_data)
        self.H = np.zeros((self.n, self.n))
        self.g = np.zeros(self.n)
        self.A = np.zeros((nv, self.n))
        self.A[NB:, :na] = np.eye(na)  # S^T
        self.b = np.zeros(nv)  # M a_d + h, N / N m
        self._w = np.zeros(self.n)  # the weights of Eq. 29 per variable (W's diagonal)
        self._w[:na] = cfg.w_torque
        self._wF = self._w[na:]
        self._Fr = np.zeros(nf)  # F^(d), zero where pinned
        self._H_diag = self.H.reshape(-1)[:: self.n + 1]  # a view of H's diagonal
        assert np.shares_memory(self._H_diag, self.H)
        # closed form (preallocated; every tick writes them in place)
        self._winv = np.zeros(nf)  # W_F^-1
        self._winv_col = self._winv[:, None]
        # W_F^-1 spread over J's columns: a product with the column view itself would make
        # NumPy buffer its zero stride (an 8 kB temporary per call); copyto does not
        self._winv_rows = np.zeros((nf, nv))
        self._JW = np.zeros((nf, nv))  # W_F^-1 J_c
        self._S = np.zeros((nv, nv))  # A W^-1 A^T, then its Cholesky factor
        self._S_joint_diag = self._S.reshape(-1)[:: nv + 1][NB:]  # a view of its diagonal
        assert np.shares_memory(self._S_joint_diag, self._S)
        self._y = np.zeros(nv)  # multipliers of the EoM rows
        self._r = np.zeros(nv)  # EoM residual, N / N m
        self._abs_r = np.zeros(nv)
        self._inv_wt = 1.0 / cfg.w_torque
        self._eps = cfg.qp_eps_abs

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
            Weight per wrench component (w_F(d) or w_F), per N^2 or (N m)^2.
        active : ndarray of bool, shape (nf,)
            False rows are pinned to zero (contact not touching).

        Returns
        -------
        QPResult or None
            None if the solve failed (``result.status``, ``result.ok`` False).
        """
        dyn = self.dyn
        wF, Fr = self._wF, self._Fr
        if active.all():  # the controller's case: no temporaries
            wF[:] = w_F
            Fr[:] = F_ref
        else:
            wF[:] = np.where(active, w_F, self.cfg.w_inactive_force)
            Fr[:] = np.where(active, F_ref, 0.0)
        b = np.dot(dyn.M, a_d, out=self.b)
        b += dyn.h
        if self.closed_form:
            ok = self._closed_form()
        else:
            x = self._run(*self.dense_data(), None, None, None)
            ok = x is not None
            if ok:
                self.result.tau[:] = x[: self.na]
                self.result.F[:] = x[self.na :]
        if not ok:
            return None
        r = self.result
        r.a[:] = a_d
        return r

    def dense_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The QP of the last :meth:`solve` as ProxSuite takes it: H (n, n), g (n,), A (nv, n),
        b (nv,) of ``min 1/2 u^T H u + g^T u s.t. A u = b`` (internal buffers)."""
        na = self.na
        np.multiply(self._w, 2.0, out=self._H_diag)
        np.multiply(self._wF, self._Fr, out=self.g[na:])
        self.g[na:] *= -2.0
        self.A[:, na:] = self.dyn.J.T
        return self.H, self.g, self.A, self.b

    def _closed_form(self) -> bool:
        """The optimum of the class docstring into result.tau, result.F; False on failure."""
        t0 = time.perf_counter()
        r = self.result
        J, b, Fr, y = self.dyn.J, self.b, self._Fr, self._y
        # J (and M) are finite when q is (checked by the controller): the weights, targets
        # and b carry every other input
        if not self._finite_data(self._wF, b, Fr):
            r.solve_us = (time.perf_counter() - t0) * 1e6
            return False
        np.divide(1.0, self._wF, out=self._winv)
        np.copyto(self._winv_rows, self._winv_col)
        JW = np.multiply(J, self._winv_rows, out=self._JW)
        S = np.matmul(J.T, JW, out=self._S)  # J^T W_F^-1 J
        self._S_joint_diag += self._inv_wt  # + S S^T / w_tau
        np.dot(Fr, J, out=y)
        np.subtract(b, y, out=y)  # b - A u_r
        # S is symmetric and C-ordered: S.T is the same matrix, Fortran-ordered, so LAPACK
        # factors it in place (no copy); y is overwritten with the solution
        L, _, info = dposv(S.T, y, lower=1, overwrite_a=1, overwrite_b=1)
        ok = info == 0 and self._recover() <= self._eps  # (a NaN fails the test)
        refined = 0
        if info == 0 and not ok:
            # one step of iterative refinement: the EoM residual is that of S y = b - A u_r
            refined = 1
            y += dpotrs(L, self._r, lower=1)[0]
            ok = self._recover() <= self._eps
        r.ok = ok
        r.status = _SOLVED_INT if ok else STATUS_SINGULAR
        r.iterations = refined
        r.solve_us = (time.perf_counter() - t0) * 1e6
        return ok

    def _recover(self) -> float:
        """F and tau from the multipliers y (class docstring) into the result, the EoM
        residual ``b - J^T F - S^T tau`` into ``_r``; returns its largest magnitude, N / N m."""
        J, y, res = self.dyn.J, self._y, self._r
        tau, F = self.result.tau, self.result.F
        np.dot(self._JW, y, out=F)
        F += self._Fr
        np.multiply(y[NB:], self._inv_wt, out=tau)
        np.dot(F, J, out=res)
        res[NB:] += tau
        np.subtract(self.b, res, out=res)
        return float(_max(np.abs(res, out=self._abs_r)))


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

    Solved each tick by the active-set step when it certifies the optimum, else by ProxSuite
    (warm-started, restarting from the proximal parameters ``qp.warm_mu_eq / warm_mu_in``);
    the maths is the QP's either way: the step's solution meets the EoM base rows, the
    stationarity and the active rows to eps_abs, every inequality to eps_abs and has
    multipliers of the right signs (the KKT conditions, which for this convex QP define its
    optimum).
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
        self._lu = np.zeros((2, self.n_in))  # [l; u]: a bound is one flat index into it
        self.l, self.u = self._lu
        self._lu_flat = self._lu.reshape(-1)
        self.hand = None if hand is None else [c.link for c in contacts].index(hand)
        self.tau_min = -dyn.effort_limit
        self.tau_max = dyn.effort_limit.copy()
        mu = cfg.mu
        # Friction rows (world frame, constant: contact normals are fixed in the world).
        self._frames = []  # per contact: rows n, t1, t2 (world)
        for i, c in enumerate(contacts):
            s = dyn.slices[i]
            n = np.asarray(c.normal)
            t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            t1 /= np.linalg.norm(t1)
            t2 = np.cross(n, t1)
            self._frames.append(np.array([n, t1, t2]))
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
        nfeet = len(self.feet)
        # as (foot, row, force/torque, axis): a world row is the local one times R^T per block
        self._cop_local = np.array(self._cop_local).reshape(nfeet, 4, 2, 3)
        r0 = self.n_fric
        # the CoP block of each foot in C (rows r0 + 4k .. r0 + 4k + 3, its 6 columns), viewed
        # with the same (row, force/torque, axis) shape: written in place each tick
        self._cop_blocks = []
        for k, i in enumerate(self.feet):
            s = dyn.slices[i]
            block = self.C[r0 + 4 * k : r0 + 4 * k + 4, s.start : s.stop].reshape(4, 2, 3)
            assert np.shares_memory(block, self.C)
            self._cop_blocks.append(block)
        # with Pinocchio's own placements (dyn._alias), each foot's R^T is a live view
        self._foot_R = (
            [
                (self._cop_local[k], dyn.oMc[i].rotation.T, self._cop_blocks[k])
                for k, i in enumerate(self.feet)
            ]
            if dyn._alias
            else None
        )
        self.l[r0 : r0 + self.n_cop] = -BIG
        self.u[r0 : r0 + self.n_cop] = 0.0
        self._r_tau = rt = self.n_fric + self.n_cop
        self.G = self.C[rt:]  # tau = tau0 + G x: the torque-limit rows, a view
        self._G_F = self.G[:, :nf]
        self._G_delta = self.G[:, nf:]
        self._A_F = self.A[:, :nf]
        self._A_delta = self.A[:, nf:]
        self._l_tau = self.l[rt:]
        self._u_tau = self.u[rt:]
        self._w_src = None
        self._w2 = np.full(self.n, 2.0 * cfg.w_base_slack)  # 2 w per variable
        self._w2F = np.zeros(nf)
        self._b_full = np.zeros(nv)  # M a + h: the base rows are b (a view), tau0 the rest
        self.b = self._b_full[:NB]
        self._tau0 = self._b_full[NB:]
        self._H_diag = self.H.reshape(-1)[:: self.n + 1]  # a view of H's diagonal
        assert np.shares_memory(self._H_diag, self.H)
        self._hand_row = None if self.hand is None else 5 * self.hand
        self._wt = 2.0 * cfg.w_torque
        self._warm_mu = (cfg.qp_warm_mu_eq, cfg.qp_warm_mu_in)
        # Row sets of the consistency projection: supports (every contact but the hand, which
        # must be the last contact) and all.
        if self.hand is not None and self.hand != len(contacts) - 1:
            raise ValueError("the hand must be the last contact")
        ns = dyn.slices[self.hand].start if self.hand is not None else nf
        self.rows_sup = slice(0, ns)
        self.rows_all = slice(0, nf)
        self.slack = np.zeros(NB)
        self._av = np.zeros(nv)
        # The active-set step (see solve): the working set of the last solution and the KKT
        # buffers per working-set size.
        self._eps = cfg.qp_eps_abs
        self._ws: tuple[np.ndarray, ...] | None = None
        self._ws_new = False
        self._kkt: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # Point contacts whose force is at the apex of their pyramid (F_i = 0: the hand before
        # contact, a support that lifts): their 4-5 active rows are degenerate there. The step
        # states F_i = 0 instead (3 rows, multipliers lambda_i) and checks that lambda_i is in
        # the cone the rows' normals generate: |lambda.t1| + |lambda.t2| <= -lambda.n / mu, or
        # anything when the normal bounds are [0, 0] (the pinned hand: the cone is R^3).
        self._point_contacts = [
            (i, np.arange(5 * i, 5 * i + 5), np.arange(dyn.slices[i].start, dyn.slices[i].stop))
            for i, c in enumerate(contacts)
            if c.dim == 3
        ]
        self._pinned = False
        self._Cx = np.zeros(self.n_in)
        #: Solves done by the active-set step, and by ProxSuite.
        self.active_set_solves = 0
        self.proxsuite_solves = 0
        #: ProxSuite solves replaced by the (bit-reproducible) KKT solve of their active set
        self.polished_solves = 0
        self._x_grid = np.zeros(self.n)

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
        if info != 0 or not math.isfinite(_sum(MJt.reshape(-1))):
            out[:] = np.nan  # M not positive definite: let the QP gate fail safe
            return out
        G = J @ MJt
        k = G.shape[0]
        G_diag = G.reshape(-1)[:: k + 1]  # a view (G is a new contiguous array)
        G_diag += 1e-9 * (1.0 + _sum(G_diag) / k)
        av = np.multiply(v, kv, out=self._av)
        av += a_d
        err = J @ av
        err += dyn.dJv[rows]
        if not project_supports:
            x = dposv(G, err)[1]
            np.dot(MJt, x, out=out)  # a = a_d - s M^-1 J^T x
            out *= -hand_blend
            out += a_d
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

        Notes
        -----
        Every array below is preallocated; the constant rows of C (friction pyramids) are
        written once, the others in place: the torque rows G through views, the CoP rows of
        each foot as its local rows times R^T.
        """
        dyn, nf = self.dyn, self.nf
        J, M = dyn.J, dyn.M
        b_full, tau0, G = self._b_full, self._tau0, self.G
        np.dot(M, a, out=b_full)
        b_full += dyn.h  # b = b_full[:6], tau0 = b_full[6:]
        np.negative(J[:, NB:].T, out=self._G_F)
        self._G_delta[:] = M[NB:, :NB]
        if w_F is not self._w_src:
            np.multiply(w_F, 2.0, out=self._w2[:nf])
            self._w_src = w_F
        w2 = self._w2
        wt = self._wt
        H, g = self.H, self.g
        # H = 2 w_tau G^T G + diag(2 w), g = 2 w_tau G^T tau0 - 2 w F_ref
        np.matmul(G.T, G, out=H)
        H *= wt
        self._H_diag += w2
        np.dot(G.T, tau0, out=g)
        g *= wt
        w2F = np.multiply(w2[:nf], F_ref, out=self._w2F)
        g[:nf] -= w2F
        # base rows of the EoM: J_b^T F - M_bb delta = b
        self._A_F[:] = J[:, :NB].T
        np.negative(M[:NB, :NB], out=self._A_delta)
        # CoP rows in the world frame: per foot, its local rows times blockdiag(R^T, R^T)
        if self._foot_R is None:  # Pinocchio's placements are copies: fetch them
            for i, local, block in zip(self.feet, self._cop_local, self._cop_blocks, strict=True):
                np.matmul(local, dyn.oMc[i].rotation.T, out=block)
        else:
            for local, RT, block in self._foot_R:
                np.matmul(local, RT, out=block)
        np.subtract(self.tau_min, tau0, out=self._l_tau)
        np.subtract(self.tau_max, tau0, out=self._u_tau)
        if self._hand_row is not None:
            self.u[self._hand_row] = self.cfg.hand_force_max if hand_active else 0.0
            self._pinned = not hand_active
        x = self._solve(H, g, tau0)
        if x is None:
            return None
        r = self.result
        r.F[:] = x[:nf]
        slack = self.slack
        slack[:] = x[nf:]
        np.dot(G, x, out=r.tau)
        r.tau += tau0
        r.a[:] = a
        r.a[:NB] += slack
        return r

    def _solve(self, H: np.ndarray, g: np.ndarray, tau0: np.ndarray) -> np.ndarray | None:
        """The optimum x (n,), by the active-set step if it certifies one, else by ProxSuite
        warm-started from the last solution; None if neither gives one (status set)."""
        t0 = time.perf_counter()
        r = self.result
        # the step refuses non-finite data by itself (every test below fails on a NaN)
        use_step = self._ws is not None and self.cfg.qp_active_set_step
        x = self._active_set_step(H, g) if use_step else None
        if x is not None:
            self.active_set_solves += 1
            r.ok, r.status, r.iterations = True, _SOLVED_INT, 0
            r.solve_us = (time.perf_counter() - t0) * 1e6
            return x
        if not self._finite_data(g, self.b, tau0):
            r.solve_us = (time.perf_counter() - t0) * 1e6
            return None
        # ProxSuite warm-starts from its own last result: giving it the last active-set
        # solution instead saved nothing on the recorded wall contact and failed a far jump
        x = self._run(H, g, self.A, self.b, self.C, self.l, self.u)
        self.proxsuite_solves += 1
        if x is None:
            self._ws = None
            return None
        self._set_working_set(self.qp.results.z, x)
        # Polish: the optimum from the KKT system of ProxSuite's active set. It is the same
        # optimum (to eps_abs), but bit-reproducible: ProxSuite's dense solve depends on where
        # its buffers land in memory (measured: two results 1e-13 apart for the same QP in one
        # process), so a run would not be a function of its inputs; LAPACK's LU here is not.
        if self.cfg.qp_active_set_step:
            polished = self._active_set_step(H, g, near=x)
            if polished is not None:
                self.polished_solves += 1
                x = polished
            else:  # (rare: a wrong or ill-posed set) its last bits, well below eps_abs, go
                x = np.multiply(x, _GRID_INV, out=self._x_grid)
                np.round(x, out=x)
                x *= _GRID
        r.solve_us = (time.perf_counter() - t0) * 1e6
        return x

    def _set_working_set(self, z: np.ndarray, x: np.ndarray) -> None:
        """Working set of the solution (x, z): the rows with a non-zero multiplier (z > 0 on
        the upper bound), but the rows of point contacts at their apex, which become
        F_i = 0 (see ``_point_contacts``)."""
        active = np.abs(z) > 1e-9
        apex = []
        for i, rows5, cols in self._point_contacts:
            if np.abs(x[cols]).max() <= 1e-6:
                active[rows5] = False
                apex.append((i, cols))
        rows = np.flatnonzero(active)
        upper = z[rows] > 0.0
        take = rows + self.n_in * upper  # flat index of the active bound in [l; u]
        P = np.zeros((3 * len(apex), self.n))
        # lambda in the cone <=> (+-t1 +-t2 + n / mu) . lambda <= 0, the 4 rows per contact
        corners = np.array([[1.0 / self.cfg.mu, a, b] for a in (1.0, -1.0) for b in (1.0, -1.0)])
        cone = np.zeros((4 * len(apex), 3 * len(apex)))
        cone_pinned = cone.copy()  # the same without the hand (pinned: its cone is R^3)
        for j, (i, cols) in enumerate(apex):
            P[3 * j : 3 * j + 3, cols] = np.eye(3)
            rows4 = corners @ self._frames[i]  # frames: rows n, t1, t2
            cone[4 * j : 4 * j + 4, 3 * j : 3 * j + 3] = rows4
            if i != self.hand:
                cone_pinned[4 * j : 4 * j + 4, 3 * j : 3 * j + 3] = rows4
        self._ws = (
            rows,
            take,
            np.where(upper, 1.0, -1.0),
            P,
            cone if cone.any() else None,
            cone_pinned if cone_pinned.any() else None,
        )
        self._ws_new = True

    def _active_set_step(
        self, H: np.ndarray, g: np.ndarray, near: np.ndarray | None = None
    ) -> np.ndarray | None:
        """The optimum if the last working set W is still the optimal active set, else None.

        Solves the QP with W's rows as equalities, i.e. the KKT system

            [H    A^T  P^T  C_W^T] [x  ]   [-g ]
            [A    0    0    0    ] [y  ]   [ b ]
            [P    0    0    0    ] [lam] = [ 0 ]      (P x = 0: contacts at their apex)
            [C_W  0    0    0    ] [z_W]   [d_W]      (d_W: the active bounds),

        and accepts the solution only if it is the optimum of the full QP to the solver's
        tolerance eps_abs: the KKT residual (stationarity, the EoM base rows, the active rows)
        <= eps, every row of C within [l - eps, u + eps], the multipliers of the sign of
        their bound (z_i >= -eps at an upper bound, <= eps at a lower one) and each apex
        multiplier in its friction cone. These are the optimality conditions of the convex QP:
        the solution is the one ProxSuite converges to, without its iterations. Singular
        systems (degenerate working sets) are refused.

        With ``near`` (an optimum ProxSuite just certified, from whose multipliers W was
        taken), the multiplier tests are replaced by ``|x - near| <= polish_tol``: on a
        degenerate working set (more active rows than the forces they bound need: the
        multipliers are not unique, the LU's are arbitrary) x is still that optimum.
        """
        rows, take, sign, P, cone, cone_pinned = self._ws
        n, ne, k, npin = self.n, NB, len(rows), P.shape[0]
        m = ne + npin  # rows with multipliers of either sign: the EoM and the apex pins
        buf = self._kkt.get((k, npin))
        if buf is None:
            N = n + m + k
            buf = self._kkt[(k, npin)] = (np.zeros((N, N)), np.zeros(N))
            self._ws_new = True
        K, rhs = buf
        if self._ws_new:  # the pin rows are constant while the working set is
            K[n + ne : n + m, :n] = P
            K[:n, n + ne : n + m] = P.T
            self._ws_new = False
        K[:n, :n] = H
        K[n : n + ne, :n] = self.A
        K[:n, n : n + ne] = self.A.T
        CW = K[n + m :, :n]
        CW[:] = self.C[rows]
        K[:n, n + m :] = CW.T
        np.negative(g, out=rhs[:n])
        rhs[n : n + ne] = self.b
        rhs[n + m :] = self._lu_flat[take]
        lu, piv, sol, info = dgesv(K, rhs)
        if info != 0:
            return None
        eps = self._eps
        res = rhs - K @ sol
        if not _max(np.abs(res)) <= eps:  # also refuses NaN
            # one step of iterative refinement (the 1e7 slack weight makes K ill-conditioned)
            sol += dgetrs(lu, piv, res)[0]
            if not _max(np.abs(rhs - K @ sol)) <= eps:
                return None
        x = sol[:n]
        Cx = np.dot(self.C, x, out=self._Cx)
        # written so that a NaN fails each test
        if not (_max(Cx - self.u) <= eps and _max(self.l - Cx) <= eps):
            return None
        if near is not None:
            return x if _max(np.abs(x - near)) <= _POLISH_TOL else None
        if k and not _min(sol[n + m :] * sign) >= -eps:  # multiplier signs
            return None
        cone = cone_pinned if self._pinned else cone
        if cone is not None and not _max(cone @ sol[n + ne : n + m]) <= eps:  # friction cones
            return None
        return x
