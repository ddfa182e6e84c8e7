"""Goal-conditioned motion synthesis from a motion primitive (Takano & Nakamura 2017, Eq. 27).

Notation (PAPER.md, section 2): a trajectory of ``l`` frames of ``d`` joint angles is
``z = [x_1^T ... x_l^T]^T`` (here an array of shape (l, d), rad). The synthesis maximises

    Psi(z) = ln P(z | lambda) - (w_g / 2) (z - z_g)^T Delta_g (z - z_g) - (w_d / 2) z^T L z

with ``L = D^T D`` (D stacks the third differences ``x_t - 3 x_{t-1} + 3 x_{t-2} - x_{t-3}``)
by the EM iteration of Eq. 27:

    z^(k+1) = (sum_i V_i + w_d L + w_g Delta_g)^-1 (sum_i V_i mu~_i + w_g Delta_g z_g),
    V_i = blockdiag_t(gamma_t(i) Sigma_i^-1),

with ``gamma`` from forward-backward on ``z^(k)``. Each step does not decrease Psi.

Generalisation of the paper: ``Delta_g`` is a diagonal (l, d) mask, so goals can sit at any
frames and on any subset of joints (the paper's ``delta_t I_d`` is a full row of the mask).

Solving: the system matrix is symmetric positive definite and block-banded (block
bandwidth 3). With diagonal covariances every block is diagonal, so the system splits into
d independent l x l banded systems (bandwidth 3), one per joint channel, each solved by a
banded Cholesky (``scipy.linalg.solveh_banded``). With full covariances the whole system
is solved as one banded matrix of half-bandwidth ``4d - 1`` (banded Cholesky, O(l d^3)).
A dense ``dl x dl`` solve exists only as a reference (:func:`solve_dense`).

Units of the weights: ``w_g`` and ``w_d`` multiply squared angles (rad^-2), as do the
precisions ``gamma_t(i) / sigma_ij^2`` of the primitive. A goal entry is reached to within
a fraction ``~ p / (w_g + p)`` of its distance from the primitive, where ``p`` is the local
precision ``sum_i gamma_t(i) / sigma_ij^2`` plus the jerk stiffness (~ ``w_d``): ``w_g``
must be large against both. See :data:`DEFAULT_W_G`, :data:`DEFAULT_W_D`.

Pure numpy/scipy: no rclpy import.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy import linalg
from threadpoolctl import ThreadpoolController

from motion_primitive_pkg.hmm import LeftToRightHMM

logger = logging.getLogger(__name__)

#: Default goal weight, rad^-2. A goal entry's equation reads
#: (p + w_g) x = p mu + w_g x_g + (jerk coupling), p = sum_i gamma_t(i) / sigma_ij^2 the
#: node precision: p <= 1 / min_covar = 1e3 rad^-2 for the default library (variance floor
#: 1e-3 rad^2) and the jerk coupling is ~w_d. With w_g = 1e7, 10x w_d and 1e4x the largest
#: node precision, the touch primitive reaches final-frame goals 0.4 rad away from its
#: mean to < 1e-4 rad (results/primitives.json). The paper's w_g = 100 against these
#: precisions would move the goal joints only ~10 % of the way.
DEFAULT_W_G = 1.0e7
#: Default jerk weight, rad^-2, on third differences per frame (so it depends on the frame
#: rate: at 100 frames/s a jerk of 1 rad/s^3 is a third difference of 1e-6 rad). 1e6 makes a
#: final-frame goal spread over the last ~0.2 s of the touch motion instead of a jump in its
#: last 2-3 frames (as with 1e4), with the profile inside the primitive's +-2 sigma band.
DEFAULT_W_D = 1.0e6


#: Halvings of an M-step that lowered Psi with a clearance term (its linearization holds
#: only the pairs near their requirement at the current iterate). 4 (1/16 of the step) left
#: the high touch's synthesis from the paper QP's settled posture at its initial trajectory
#: (0 iterations, the free arm still at its rest posture: test_mp_clearance); 5 sufficed
#: there, 8 leaves room (a halving costs one pass of distance queries, only when needed).
CLEARANCE_HALVINGS = 8


@dataclass(frozen=True)
class PostureGoal:
    """A goal posture on a subset of joints at one frame (one row of z_g and Delta_g).

    Attributes
    ----------
    frame : int
        Frame index in the synthesized motion; negative counts from the end (-1 = last).
    joints : tuple of int
        Indices of the constrained joints in the primitive's joint order.
    positions : tuple of float
        Goal angles of those joints, rad.
    weight : float
        Its own goal weight, rad^-2 (pins: :func:`pin_weight`); 0 = the synthesis' w_g.
    """

    frame: int
    joints: tuple[int, ...]
    positions: tuple[float, ...]
    weight: float = 0.0  # rad^-2, this goal's own w_g (0: the synthesis' w_g)


@dataclass
class SynthesisResult:
    """Outcome of :func:`synthesize`.

    Attributes
    ----------
    z : ndarray, shape (l, d)
        Synthesized joint trajectory, rad.
    psi : list of float
        Psi of each kept iterate, the initial guess first (non-decreasing: a last step
        that lowered Psi is dropped).
    log_likelihood : float
        ``ln P(z | lambda)`` of the result, nats.
    iterations : int
        EM iterations done.
    goal_errors : ndarray, shape (n_goal_entries,)
        ``|z - z_g|`` at the goal entries (frame, joint), rad.
    gamma : ndarray, shape (l, m)
        Node posteriors of the result.
    converged : bool
        True when Psi stopped increasing (relative tolerance) before ``max_iterations``.
    solve_ms, forward_backward_ms : float
        Time spent in the linear solves and in forward-backward, ms.
    mask : ndarray of bool, shape (l, d)
        Delta_g: the goal entries.
    hmm : LeftToRightHMM or None
        The primitive (for :func:`distribution_band_of`).
    psi_iterates : list of float
        Psi of *every* EM iterate in the order computed, the initial guess first,
        including a last one that was dropped from ``psi``: the raw iteration, whose
        monotonicity (Eq. 27 never decreases Psi) tests check.
    w_g, w_d, w_s : float
        The goal, jerk and deformation weights used, rad^-2.
    reference : ndarray (l, d) or None
        The deformation term's reference (the goal-free motion), rad.
    """

    z: np.ndarray
    psi: list[float]
    log_likelihood: float
    iterations: int
    goal_errors: np.ndarray
    gamma: np.ndarray
    converged: bool
    solve_ms: float = 0.0
    forward_backward_ms: float = 0.0
    mask: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    hmm: LeftToRightHMM | None = None
    psi_iterates: list[float] = field(default_factory=list)
    w_g: float = 0.0
    w_d: float = 0.0
    w_s: float = 0.0
    reference: np.ndarray | None = None

    @property
    def goal_error_max(self) -> float:
        """Largest goal error, rad (0 without goals)."""
        return float(self.goal_errors.max()) if self.goal_errors.size else 0.0


_BLAS: ThreadpoolController | None = None


def blas_one_thread():
    """Context pinning BLAS/LAPACK to one thread (banded solves stall on 2 OpenBLAS threads
    here). The controller is built once: ``threadpool_limits()`` rescans every loaded
    library on each call, ~1 ms with rclpy and Pinocchio loaded."""
    global _BLAS
    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")


# ---------------------------------------------------------------------- system pieces
@lru_cache(maxsize=32)
def jerk_band(n_frames: int) -> np.ndarray:
    """Upper banded storage (4, l) of ``L = D^T D`` for one channel (third differences).

    ``band[3 + i - j, j] = L[i, j]`` for ``j - 3 <= i <= j`` (``scipy.linalg.solveh_banded``
    convention, ``lower=False``).
    """
    coeff = np.array([-1.0, 3.0, -3.0, 1.0])
    band = np.zeros((4, n_frames))
    # Each row r of D touches frames r..r+3 with coeff; accumulate coeff_a coeff_b at (r+a, r+b).
    for r in range(n_frames - 3):
        for a in range(4):
            for b in range(a, 4):
                i, j = r + a, r + b
                band[3 + i - j, j] += coeff[a] * coeff[b]
    band.setflags(write=False)
    return band


@lru_cache(maxsize=32)
def jerk_band_lower(n_frames: int) -> np.ndarray:
    """Lower banded storage (4, l) of L: ``band[k, j] = L[j + k, j]`` (zero past the end)."""
    up = jerk_band(n_frames)
    band = np.zeros((4, n_frames))
    for k in range(4):
        band[k, : n_frames - k] = up[3 - k, k:]
    band.setflags(write=False)
    return band


def jerk_matrix(n_frames: int) -> np.ndarray:
    """Dense ``L = D^T D`` (l, l) for one channel (reference and tests)."""
    D = np.zeros((max(n_frames - 3, 0), n_frames))
    for r in range(n_frames - 3):
        D[r, r : r + 4] = [-1.0, 3.0, -3.0, 1.0]
    return D.T @ D


def goal_arrays(
    goals: list[PostureGoal], n_frames: int, n_joints: int
) -> tuple[np.ndarray, np.ndarray]:
    """Delta_g as a boolean mask (l, d) and z_g (l, d) from a list of goals.

    Raises
    ------
    ValueError
        On a frame out of range, an unknown joint index, a non-finite position, or two
        different goals on the same (frame, joint).
    """
    mask = np.zeros((n_frames, n_joints), dtype=bool)
    z_g = np.zeros((n_frames, n_joints))
    for g in goals:
        t = g.frame + n_frames if g.frame < 0 else g.frame
        if not 0 <= t < n_frames:
            raise ValueError(f"goal frame {g.frame} out of range for {n_frames} frames")
        if len(g.joints) != len(g.positions):
            raise ValueError("a goal needs as many positions as joints")
        for j, p in zip(g.joints, g.positions, strict=True):
            if not 0 <= j < n_joints:
                raise ValueError(f"goal joint index {j} out of range 0..{n_joints - 1}")
            if not np.isfinite(p):
                raise ValueError(f"goal position of joint {j} at frame {g.frame} is not finite")
            if mask[t, j] and z_g[t, j] != p:
                raise ValueError(f"two different goals on joint {j} at frame {t}")
            mask[t, j] = True
            z_g[t, j] = p
    return mask, z_g


def _precisions(hmm: LeftToRightHMM) -> np.ndarray:
    if hmm.covariance_type == "diag":
        return 1.0 / hmm.covars_  # (m, d)
    return np.linalg.inv(hmm.covars_)  # (m, d, d)


def system_terms(
    hmm: LeftToRightHMM, gamma: np.ndarray, mask: np.ndarray, z_g: np.ndarray, w_g: float
) -> tuple[np.ndarray, np.ndarray]:
    """Block diagonal of ``sum_i V_i + w_g Delta_g`` and the right-hand side of Eq. 27.

    Returns
    -------
    blocks : ndarray, shape (l, d) for diagonal covariances or (l, d, d) for full
        Block t = ``sum_i gamma_t(i) Sigma_i^-1 + w_g diag(mask_t)``, rad^-2.
    rhs : ndarray, shape (l, d)
        ``sum_i V_i mu~_i + w_g Delta_g z_g``, per frame, rad^-1.
    """
    P = _precisions(hmm)
    if hmm.covariance_type == "diag":
        blocks = gamma @ P + w_g * mask
        rhs = gamma @ (P * hmm.means_) + w_g * mask * z_g
        return blocks, rhs
    Pmu = np.einsum("ijk,ik->ij", P, hmm.means_)
    blocks = np.einsum("ti,ijk->tjk", gamma, P)
    idx = np.arange(mask.shape[1])
    blocks[:, idx, idx] += w_g * mask
    rhs = gamma @ Pmu + w_g * mask * z_g
    return blocks, rhs


def solve_banded(
    blocks: np.ndarray, rhs: np.ndarray, w_d: float, pin_threads: bool = True
) -> np.ndarray:
    """Solve ``(blockdiag(blocks) + w_d L) z = rhs`` exploiting the banded structure.

    Parameters
    ----------
    blocks : ndarray, shape (l, d) (diagonal blocks) or (l, d, d) (full blocks)
    rhs : ndarray, shape (l, d)
    w_d : float
        Jerk weight, rad^-2.
    pin_threads : bool
        Pin BLAS to one thread for the solve (pass False when the caller already did).

    Returns
    -------
    ndarray, shape (l, d)
    """
    if pin_threads:
        with blas_one_thread():
            return solve_banded(blocks, rhs, w_d, pin_threads=False)
    n_frames, d = rhs.shape
    Lb = w_d * jerk_band(n_frames)
    if blocks.ndim == 2:
        # Channel-major ordering [x_1j .. x_lj for j = 1..d]: the d channel systems sit
        # on the diagonal of one matrix of half-bandwidth 3 (the couplings between the
        # last frame of channel j and the first of channel j + 1 are zero), so a single
        # banded Cholesky solves them all.
        # (Lower storage: LAPACK's dpbtrf is ~1.5x faster on it than on upper storage.)
        ab = np.tile(w_d * jerk_band_lower(n_frames), (1, d))
        ab[0] += blocks.T.reshape(-1)
        x = linalg.solveh_banded(
            ab,
            rhs.T.reshape(-1),
            overwrite_ab=True,
            overwrite_b=True,
            lower=True,
            check_finite=False,
        )
        return x.reshape(d, n_frames).T.copy()
    # Full blocks: one banded matrix over z = [x_1..x_l], half-bandwidth u = 4d - 1.
    u = 4 * d - 1
    n = n_frames * d
    ab = np.zeros((u + 1, n))
    # Blocks on the diagonal: entry (t d + a, t d + b), a <= b -> row u + a - b, col t d + b.
    for a in range(d):
        for b in range(a, d):
            ab[u + a - b, b::d] += blocks[:, a, b]
    # w_d (L kron I_d): entry (s d + a, t d + a) for |s - t| <= 3 -> offset (t - s) d.
    for k in range(4):
        off = k * d
        vals = Lb[3 - k, k:]  # L[s, s + k] at column s + k
        for a in range(d):
            ab[u - off, k * d + a :: d] += vals
    x = linalg.solveh_banded(ab, rhs.reshape(-1), check_finite=False)
    return x.reshape(n_frames, d)


def dense_system(blocks: np.ndarray, rhs: np.ndarray, w_d: float) -> np.ndarray:
    """The dense ``dl x dl`` matrix of Eq. 27 (reference only: tests and benchmark)."""
    n_frames, d = rhs.shape
    K = w_d * np.kron(jerk_matrix(n_frames), np.eye(d))
    for t in range(n_frames):
        sl = slice(t * d, (t + 1) * d)
        K[sl, sl] += np.diag(blocks[t]) if blocks.ndim == 2 else blocks[t]
    return K


def solve_dense(blocks: np.ndarray, rhs: np.ndarray, w_d: float) -> np.ndarray:
    """Reference dense solve of the Eq. 27 system (O((dl)^3); never used for synthesis)."""
    K = dense_system(blocks, rhs, w_d)
    return np.linalg.solve(K, rhs.reshape(-1)).reshape(rhs.shape)


# ---------------------------------------------------------------------- objective
def psi(
    log_likelihood: float,
    z: np.ndarray,
    mask: np.ndarray,
    z_g: np.ndarray,
    w_g: float,
    w_d: float,
    w_s: float = 0.0,
    reference: np.ndarray | None = None,
) -> float:
    """Psi(z) of Eq. 27 from ``ln P(z | lambda)`` (nats) and the trajectory (l, d), rad
    (with the deformation term ``-(w_s / 2) (z - z_ref)^T L (z - z_ref)`` when ``w_s > 0``)."""
    goal = 0.5 * float(np.sum(w_g * mask * (z - z_g) ** 2))
    jerk = np.diff(z, n=3, axis=0)
    out = log_likelihood - goal - 0.5 * w_d * float(np.sum(jerk * jerk))
    if w_s > 0.0 and reference is not None:
        dj = np.diff(z - reference, n=3, axis=0)
        out -= 0.5 * w_s * float(np.sum(dj * dj))
    return float(out)


def apply_jerk(z: np.ndarray) -> np.ndarray:
    """``L z`` = ``D^T D z`` per joint channel for a trajectory (l, d), rad (D: third
    differences)."""
    dz = np.diff(z, n=3, axis=0)  # rows r: -x_r + 3 x_{r+1} - 3 x_{r+2} + x_{r+3}
    out = np.zeros_like(z, dtype=float)
    for a, c in enumerate((-1.0, 3.0, -3.0, 1.0)):
        out[a : a + len(dz)] += c * dz
    return out


def mean_layout(hmm: LeftToRightHMM, n_frames: int) -> np.ndarray:
    """The primitive's node means laid out over ``n_frames`` (l, d), rad.

    Node i occupies a share of the frames proportional to its expected stay
    ``1 / (1 - a_ii)`` (the last node, absorbing, gets the share of an average node).
    """
    m = hmm.n_states
    stay = np.clip(np.diag(hmm.transmat_), 0.0, 1.0 - 1e-9)
    dur = 1.0 / (1.0 - stay)
    dur[-1] = np.mean(dur[:-1]) if m > 1 else 1.0
    edges = np.concatenate([[0.0], np.cumsum(dur)]) / dur.sum() * n_frames
    t = np.arange(n_frames) + 0.5
    nodes = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, m - 1)
    return hmm.means_[nodes].copy()


def random_layout(
    hmm: LeftToRightHMM, n_frames: int, rng: np.random.Generator | int | None
) -> np.ndarray:
    """A random initial guess (as the paper): every entry uniform between the smallest and
    largest node mean of its joint, (l, d), rad."""
    rng = np.random.default_rng(rng)
    lo = hmm.means_.min(axis=0)
    hi = hmm.means_.max(axis=0)
    return lo + (hi - lo) * rng.random((n_frames, hmm.n_features))


# ---------------------------------------------------------------------- synthesis
def synthesize(
    hmm: LeftToRightHMM,
    n_frames: int,
    goals: list[PostureGoal] | None = None,
    w_g: float = DEFAULT_W_G,
    w_d: float = DEFAULT_W_D,
    init: str | np.ndarray = "mean",
    max_iterations: int = 50,
    rtol: float = 1e-3,
    random_state: int | np.random.Generator | None = None,
    w_s: float = 0.0,
    reference: np.ndarray | None = None,
    clearance=None,
) -> SynthesisResult:
    """Synthesize a motion of ``n_frames`` frames from ``hmm`` meeting ``goals`` (Eq. 27).

    Parameters
    ----------
    hmm : LeftToRightHMM
        The motion primitive (learned).
    n_frames : int
        l = duration (s) x frame rate of the primitive (frames/s). With the end
        constraint and ``max_jump`` = 1 it must be at least the number of nodes.
    goals : list of PostureGoal
        Goal postures (any frames, any joint subsets); None or [] synthesizes the
        primitive's own motion.
    w_g, w_d : float
        Goal and jerk weights of Psi, rad^-2.
    init : {"mean", "random"} or ndarray (l, d)
        z^(0): the node means laid out over the duration (default), random (the paper),
        or a given trajectory.
    max_iterations : int
        EM iterations at most.
    rtol : float
        Stop when Psi increases by less than ``rtol * |Psi|`` in an iteration. The default
        1e-3 stops after the fast phase (4-6 iterations on the touch primitive at l = 89
        and 300): afterwards EM only creeps (gains ~1e-4 |Psi| per iteration for tens of
        iterations) by re-timing the motion toward the nodes of smallest variance, which
        moves z by up to ~0.8 rad without making it a better motion. 0 runs until Psi
        stops increasing at all (or ``max_iterations``).
    random_state : int or Generator, optional
        Seed of the random initial guess.
    w_s : float
        Weight of the deformation term (beyond the paper, :func:`natural_weights`),
        rad^-2: Psi gains ``-(w_s / 2) (z - z_ref)^T L (z - z_ref)``, the jerk of the
        deformation from ``reference``; the Eq. 27 system gains ``w_s L`` on its left and
        ``w_s L z_ref`` on its right (same banded structure, each step still does not
        decrease Psi).
    reference : ndarray (l, d), optional
        z_ref, rad: the goal-free motion (needed when ``w_s > 0``).
    clearance : motion_primitive_pkg.clearance.ClearanceTerm, optional
        A clearance term (beyond the paper): Psi loses ``clearance.penalty(z)``, and every
        M-step adds its Gauss-Newton model at the current iterate (``clearance.quadratic``:
        rank-one blocks ``w_c g g^T`` and ``w_c g (r - d + g^T x)`` on the right), the
        distances linearized through the link-point Jacobians like the touch goal through
        its IK. The system then has full d x d blocks (banded solve of half-bandwidth
        4d - 1). The penalty's linearization makes a step that lowers Psi possible: such a
        step is dropped, as any.

    Returns
    -------
    SynthesisResult
    """
    d = hmm.n_features
    if n_frames < 4:
        raise ValueError(f"need at least 4 frames, got {n_frames}")
    if hmm.end_in_last and hmm.max_jump == 1 and n_frames < hmm.n_states:
        raise ValueError(
            f"{n_frames} frames cannot pass through the primitive's {hmm.n_states} nodes"
        )
    if not (w_g >= 0.0 and w_d >= 0.0 and np.isfinite(w_g) and np.isfinite(w_d)):
        raise ValueError(f"weights must be finite and >= 0, got w_g={w_g}, w_d={w_d}")
    mask, z_g = goal_arrays(list(goals or []), n_frames, d)
    if any(g.weight > 0.0 for g in goals or []):
        # Delta_g with a weight per entry: w_g * mask becomes an (l, d) array
        weight = np.full((n_frames, d), float(w_g))
        for g in goals:
            if g.weight > 0.0:
                if not (np.isfinite(g.weight) and g.weight <= 1e12):
                    raise ValueError(f"goal weight must be finite and <= 1e12, got {g.weight}")
                weight[g.frame % n_frames, list(g.joints)] = g.weight
        w_g_entries = weight
    else:
        w_g_entries = w_g
    if not (w_s >= 0.0 and np.isfinite(w_s)):
        raise ValueError(f"w_s must be finite and >= 0, got {w_s}")
    if w_s > 0.0:
        if reference is None or np.shape(reference) != (n_frames, d):
            raise ValueError(f"w_s > 0 needs a reference trajectory of shape {(n_frames, d)}")
        reference = np.asarray(reference, dtype=float)
    else:
        reference = None
    if isinstance(init, np.ndarray):
        if init.shape != (n_frames, d):
            raise ValueError(f"init must have shape {(n_frames, d)}, got {init.shape}")
        z = np.array(init, dtype=float)
    elif init == "mean":
        z = mean_layout(hmm, n_frames)
    elif init == "random":
        z = random_layout(hmm, n_frames, random_state)
    else:
        raise ValueError(f"init must be 'mean', 'random' or an array, got {init!r}")

    with blas_one_thread():
        res = _em(
            hmm, z, mask, z_g, w_g_entries, w_d, max_iterations, rtol, w_s, reference, clearance
        )
    res.hmm = hmm
    res.w_g, res.w_d, res.w_s = float(w_g), float(w_d), float(w_s)
    res.reference = reference
    return res


def _em(
    hmm, z, mask, z_g, w_g, w_d, max_iterations, rtol, w_s=0.0, reference=None, clearance=None
) -> SynthesisResult:
    """The EM iteration of Eq. 27 from z^(0) = ``z`` (see :func:`synthesize`)."""
    t_fb = t_solve = 0.0
    t0 = time.perf_counter()
    fb = hmm.forward_backward(z)
    t_fb += time.perf_counter() - t0
    quad = clearance.quadratic(z) if clearance is not None else (0.0, None, None)
    psis = [psi(fb.log_likelihood, z, mask, z_g, w_g, w_d, w_s, reference) - quad[0]]
    idx = np.arange(z.shape[1])
    rhs_ref = w_s * apply_jerk(reference) if w_s > 0.0 else 0.0
    raw = list(psis)
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):
        t0 = time.perf_counter()
        blocks, rhs = system_terms(hmm, fb.gamma, mask, z_g, w_g)
        if quad[1] is not None:  # the clearance term's Gauss-Newton model at z
            if blocks.ndim == 2:
                full = np.zeros(blocks.shape + (blocks.shape[1],))
                full[:, idx, idx] = blocks
                blocks = full
            blocks = blocks + quad[1]
            rhs = rhs + quad[2]
        z_new = solve_banded(blocks, rhs + rhs_ref, w_d + w_s, pin_threads=False)
        t1 = time.perf_counter()
        fb_new = hmm.forward_backward(z_new)
        t2 = time.perf_counter()
        t_solve += t1 - t0
        t_fb += t2 - t1
        quad_new = clearance.quadratic(z_new) if clearance is not None else (0.0, None, None)
        p_new = psi(fb_new.log_likelihood, z_new, mask, z_g, w_g, w_d, w_s, reference)
        p_new -= quad_new[0]
        raw.append(p_new)
        gain = p_new - psis[-1]
        # With the clearance term the M-step is a Gauss-Newton step on a linearized penalty:
        # it may overshoot. Halve it (at most CLEARANCE_HALVINGS times) until Psi gains.
        for _ in range(CLEARANCE_HALVINGS if clearance is not None else 0):
            if np.isfinite(p_new) and gain >= 0.0:
                break
            z_new = 0.5 * (z + z_new)
            fb_new = hmm.forward_backward(z_new)
            quad_new = clearance.quadratic(z_new)
            p_new = psi(fb_new.log_likelihood, z_new, mask, z_g, w_g, w_d, w_s, reference)
            p_new -= quad_new[0]
            gain = p_new - psis[-1]
        if not np.isfinite(p_new) or gain < -1e-9 * max(1.0, abs(psis[-1])):
            # Numerically no better (EM cannot decrease Psi): keep the previous iterate.
            logger.debug("synthesis: Psi did not increase at iteration %d (%.3g)", it, gain)
            converged = True
            it -= 1
            break
        z, fb, quad = z_new, fb_new, quad_new
        psis.append(p_new)
        if gain <= rtol * abs(p_new):
            converged = True
            break
    errors = np.abs(z - z_g)[mask]
    return SynthesisResult(
        z=z,
        psi=psis,
        log_likelihood=fb.log_likelihood,
        iterations=it,
        goal_errors=errors,
        gamma=fb.gamma,
        converged=converged,
        solve_ms=1e3 * t_solve,
        forward_backward_ms=1e3 * t_fb,
        mask=mask,
        psi_iterates=raw,
    )


# ---------------------------------------------------------------------- weights
#: The paper's weights (section 2 of PAPER.md): w_g = w_d = 100, rad^-2.
PAPER_W_G = PAPER_W_D = 100.0
#: Weight presets of :class:`Weights`.
WEIGHT_PRESETS = ("precision", "paper", "fixed")


@dataclass(frozen=True)
class Weights:
    """How the goal, jerk and deformation weights of Psi are chosen.

    ``fixed``: ``w_g``, ``w_d`` as given (rad^-2), no deformation term. ``paper``: the
    paper's w_g = w_d = 100. ``precision`` (the default; :func:`natural_weights`): ``w_d``
    as given (the motion's own smoothness), the goal-free motion as the reference of a
    deformation term whose weight ``w_s`` makes the deformation spread over ``spread_s``
    before a goal frame, and ``w_g`` such that the goal's pull at its frame is ``pull``.
    """

    preset: str = "precision"
    w_g: float = DEFAULT_W_G  # rad^-2 (fixed)
    w_d: float = DEFAULT_W_D  # rad^-2 (fixed, precision)
    pull: float = 0.999  # fraction of the way to the goal at its frame (precision)
    spread_s: float = 0.2  # s, correlation length of the deformation (precision)

    def __post_init__(self) -> None:
        if self.preset not in WEIGHT_PRESETS:
            raise ValueError(f"weights must be one of {WEIGHT_PRESETS}, got {self.preset!r}")
        if not 0.0 < self.pull < 1.0:
            raise ValueError(f"goal pull must be in (0, 1), got {self.pull}")
        if not self.spread_s > 0.0:
            raise ValueError(f"spread must be > 0 s, got {self.spread_s}")


def pin_weight(w_g: float, w_d: float, w_s: float = 0.0) -> float:
    """Goal weight (rad^-2) of a pin (a frame held at a posture: a motion's start at rest,
    a guarded touch's end at rest): 1e3 times the stiffest of w_g and the jerk terms, at
    most 1e12, so that a pin holds to ~1e-3 of what the other terms pull."""
    return float(min(1.0e12, 1.0e3 * max(w_g, w_d + w_s)))


def effective_precision(precision: np.ndarray, w: float, frame: int) -> float:
    """Precision (rad^-2) of one joint channel at ``frame`` under the Eq. 27 system
    without goals: ``1 / [(diag(precision) + w L)^-1]_tt`` (``precision`` (l,) =
    ``sum_i gamma_t(i) / sigma_ij^2``, ``w`` the jerk weights on L). With ``w = 0`` it is
    the node precision ``sum_i gamma_t(i) / sigma_ij^2`` itself; the jerk coupling raises it.
    A goal weight w_g then moves that entry ``w_g / (w_g + K)`` of the way to its goal
    (the goal's pull, linearised at fixed gamma)."""
    n = len(precision)
    ab = w * jerk_band_lower(n)
    ab = ab.copy()
    ab[0] += precision
    e = np.zeros(n)
    e[frame] = 1.0
    x = linalg.solveh_banded(ab, e, lower=True, check_finite=False)
    return float(1.0 / x[frame])


def natural_weights(
    hmm: LeftToRightHMM,
    gamma: np.ndarray,
    mask: np.ndarray,
    w_d: float,
    frame_rate: float,
    pull: float = 0.999,
    spread_s: float = 0.2,
) -> tuple[float, float]:
    """Goal and deformation weights (w_g, w_s), rad^-2, from the primitive's precision.

    The deformation z - z_ref of the goal-free motion z_ref solves, linearised at fixed
    gamma, ``(P + (w_d + w_s) L + w_g Delta_g) delta = w_g Delta_g (z_g - z_ref)``
    (Eq. 27 with the deformation term), P = ``sum_i V_i``: it is the conditional mean of a
    Gaussian prior of precision ``P + (w_d + w_s) L`` given the goal, and it decays away
    from the goal frame over ~``(w_s / p)^(1/6)`` frames (the kernel of ``p + w_s D^6``).
    So ``w_s = p~ (spread_s * frame_rate)^6`` with p~ the median precision of the goal
    joints along the motion (where the primitive's variance is large, p small, the goal
    moves the motion more), and w_g puts the pull at the goal frame at ``pull``:
    ``w_g / (w_g + K) = pull`` for the largest effective precision K of a goal entry
    (:func:`effective_precision`; the issue's ``w_g / (w_g + sum gamma / sigma^2)`` when
    the jerk terms vanish). Both are capped at 1e12 (server_config.MAX_WEIGHT).

    Parameters
    ----------
    gamma : ndarray (l, m)
        Node posteriors of the goal-free motion.
    mask : ndarray of bool (l, d)
        Delta_g, the goal entries.
    """
    if hmm.covariance_type == "diag":
        P = gamma @ (1.0 / hmm.covars_)
    else:
        P = gamma @ np.array([np.diag(np.linalg.inv(c)) for c in hmm.covars_])
    cols = np.flatnonzero(mask.any(axis=0))
    if not len(cols):
        return 0.0, 0.0
    cap = 1.0e12
    p_med = float(np.median(P[:, cols]))
    w_s = min(cap, p_med * (spread_s * frame_rate) ** 6)
    K = max(
        effective_precision(P[:, j], w_d + w_s, int(t))
        for j in cols
        for t in np.flatnonzero(mask[:, j])
    )
    return min(cap, pull / (1.0 - pull) * K), w_s


def synthesize_weighted(
    hmm: LeftToRightHMM,
    n_frames: int,
    goals: list[PostureGoal] | None,
    weights: Weights,
    frame_rate: float,
    anchor_start: bool = True,
    **kwargs,
) -> SynthesisResult:
    """:func:`synthesize` with the weights of a :class:`Weights` preset.

    ``precision``: the goal-free motion is synthesized first (with ``w_d``) as the
    reference; with ``anchor_start`` its first three frames become goals on every joint
    (no goal of the request there), so a goal reshapes the motion's later part from the
    primitive's own start, as in the paper's Fig. 4; then w_g, w_s from
    :func:`natural_weights`. ``kwargs`` go to :func:`synthesize` (init, max_iterations,
    rtol, random_state).
    """
    goals = list(goals or [])
    if weights.preset == "paper":
        return synthesize(hmm, n_frames, goals, w_g=PAPER_W_G, w_d=PAPER_W_D, **kwargs)
    if weights.preset == "fixed" or not goals:
        w_g = weights.w_g
        return synthesize(hmm, n_frames, goals, w_g=w_g, w_d=weights.w_d, **kwargs)
    free = synthesize(hmm, n_frames, [], w_g=weights.w_g, w_d=weights.w_d, **kwargs)
    if not np.all(np.isfinite(free.z)):
        return free
    mask, _ = goal_arrays(goals, n_frames, hmm.n_features)
    w_g, w_s = natural_weights(
        hmm, free.gamma, mask, weights.w_d, frame_rate, weights.pull, weights.spread_s
    )
    if anchor_start:
        taken = {g.frame % n_frames for g in goals}
        every = tuple(range(hmm.n_features))
        pin = pin_weight(w_g, weights.w_d, w_s)
        goals += [
            PostureGoal(f, every, tuple(float(x) for x in free.z[f]), pin)
            for f in (0, 1, 2)
            if f not in taken
        ]
    init = kwargs.get("init", "mean")
    if isinstance(init, str) and init == "mean":  # start from the goal-free motion
        kwargs = {**kwargs, "init": free.z}
    return synthesize(
        hmm, n_frames, goals, w_g=w_g, w_d=weights.w_d, w_s=w_s, reference=free.z, **kwargs
    )


def distribution_band(hmm: LeftToRightHMM, gamma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The primitive's output distribution along a node-posterior path.

    Returns the gamma-weighted mixture mean (l, d), rad, and standard deviation (l, d), rad:
    ``mean_t = sum_i gamma_t(i) mu_i``, ``var_t = sum_i gamma_t(i) (sigma_i^2 + mu_i^2) -
    mean_t^2``.
    """
    var_i = hmm.variances()
    mean = gamma @ hmm.means_
    second = gamma @ (var_i + hmm.means_**2)
    return mean, np.sqrt(np.maximum(second - mean**2, 0.0))


def trajectory_derivatives(z: np.ndarray, frame_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint velocities (rad/s) and accelerations (rad/s^2) of a trajectory (l, d), rad.

    Second-order central differences inside, one-sided at both ends (``numpy.gradient``).
    """
    dt = 1.0 / float(frame_rate)
    v = np.gradient(z, dt, axis=0)
    a = np.gradient(v, dt, axis=0)
    return v, a


def distribution_band_of(result: SynthesisResult) -> tuple[np.ndarray, np.ndarray]:
    """:func:`distribution_band` along the node posteriors of a synthesis result (needs
    the HMM: kept on the result by :func:`synthesize`)."""
    return distribution_band(result.hmm, result.gamma)
