"""Left-to-right Gaussian hidden Markov model: the motion primitive of Takano & Nakamura 2017.

A motion primitive is an HMM ``lambda = {Pi, A, B}`` with ``m`` nodes (PAPER.md, section 1):
initial probabilities ``pi_i``, transitions ``a_ij`` and Gaussian outputs
``b_i(x) = N(x; mu_i, Sigma_i)`` over joint-angle vectors ``x in R^d`` (rad).

Structure
---------
- Left-to-right: the chain starts in node 0 (``startprob_ = e_0``) and node ``i`` can only
  go to ``i .. i + max_jump`` (an upper-triangular band of ``transmat_``). Zeros of the
  band stay zero under Baum-Welch, and the structure is re-imposed after every M-step.
- End constraint (``end_in_last=True``, the default): a demonstration is a *whole* motion,
  so every sequence is taken to end in the last node. Forward-backward then computes
  ``P(X, q_T = m-1 | lambda)`` instead of ``P(X | lambda)``: the backward pass starts from
  ``beta_T = e_{m-1}``. With ``max_jump = 1`` a sequence needs at least ``m`` frames to
  reach the last node; shorter ones have probability 0 (score ``-inf``). With
  ``end_in_last=False`` the model is hmmlearn's ``GaussianHMM`` with a fixed start and
  banded transitions, and its numbers match hmmlearn's.
- Covariances: ``"diag"`` (``covars_`` of shape ``(m, d)``, rad^2) or ``"full"``
  (``(m, d, d)``). A variance floor ``min_covar`` (rad^2) is applied after *every* M-step
  (hmmlearn applies its ``min_covar`` only at initialisation): diagonal variances are
  clamped, full covariances get their eigenvalues clamped. Both are the maximisers of the
  M-step objective under the constraint ``Sigma >= min_covar I``, so the log-likelihood
  still never decreases.

Learning is Baum-Welch with scaled forward-backward; a log-space pass takes over when the
scaled pass cannot certify that underflow dropped less than 1e-12 of the likelihood (very
unlikely sequences, see ``LeftToRightHMM._fb_scaled``). Initialisation is by uniform time
segmentation of every demonstration into ``m`` equal parts.

Pure numpy/scipy: no rclpy import.
"""

from __future__ import annotations

import logging
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import linalg

logger = logging.getLogger(__name__)

_LOG_2PI = float(np.log(2.0 * np.pi))
#: ln of the smallest positive double (2^-1074, subnormal): what an underflow drops at most.
_LOG_SMALLEST = float(np.log(np.finfo(float).smallest_subnormal))
#: ln(1e12): the scaled forward-backward answers only when what underflow can drop is
#: below 1e-12 of the likelihood (:meth:`LeftToRightHMM._fb_scaled`).
_LOG_CERT = float(np.log(1e12))


@dataclass
class ForwardBackward:
    """Result of forward-backward on one sequence.

    Attributes
    ----------
    log_likelihood : float
        ``ln P(X | lambda)`` (or ``ln P(X, q_T = m-1 | lambda)`` with the end constraint).
    gamma : ndarray, shape (T, m)
        Node posteriors ``gamma_t(i) = P(q_t = i | X, lambda)``.
    xi_sum : ndarray, shape (m, m) or None
        ``sum_t P(q_t = i, q_{t+1} = j | X, lambda)`` (only when asked for).
    """

    log_likelihood: float
    gamma: np.ndarray
    xi_sum: np.ndarray | None


def _split(X: np.ndarray, lengths: Any) -> list[np.ndarray]:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2:
        raise ValueError(f"X must be 2-D (n_frames, n_features), got shape {X.shape}")
    if lengths is None:
        return [X]
    lengths = np.asarray(lengths, dtype=int)
    if lengths.sum() != len(X) or np.any(lengths <= 0):
        raise ValueError(f"lengths {lengths.tolist()} do not split {len(X)} frames")
    return np.split(X, np.cumsum(lengths)[:-1])


def _logsumexp_cols(M: np.ndarray) -> np.ndarray:
    """``log(sum(exp(M), axis=0))`` with ``-inf`` handled."""
    mx = M.max(axis=0)
    safe = np.where(np.isfinite(mx), mx, 0.0)
    with np.errstate(divide="ignore"):
        return safe + np.log(np.exp(M - safe).sum(axis=0))


class LeftToRightHMM:
    """Left-to-right Gaussian HMM (sklearn-like contract, after hmmlearn's ``GaussianHMM``).

    Parameters
    ----------
    n_states : int
        Number of nodes m (the paper uses 30).
    covariance_type : {"diag", "full"}
        Output covariance structure.
    min_covar : float
        Variance floor, rad^2, applied at initialisation and after every M-step.
    n_iter : int
        Maximum number of Baum-Welch iterations.
    tol : float
        Stop when the total log-likelihood gains less than ``tol`` (nats) in an iteration.
    max_jump : int
        Node i may go to nodes ``i .. i + max_jump``.
    end_in_last : bool
        Constrain every sequence to end in the last node (see the module docstring).
    random_state : int or None
        Seed of :meth:`sample` when none is given there.

    Attributes
    ----------
    startprob_ : ndarray, shape (m,)
    transmat_ : ndarray, shape (m, m)
    means_ : ndarray, shape (m, d), rad
    covars_ : ndarray, shape (m, d) for "diag" or (m, d, d) for "full", rad^2
    history_ : list of float
        Total log-likelihood of the training data before each EM update (non-decreasing).
    """

    def __init__(
        self,
        n_states: int = 30,
        covariance_type: str = "diag",
        min_covar: float = 1e-4,
        n_iter: int = 50,
        tol: float = 1e-2,
        max_jump: int = 1,
        end_in_last: bool = True,
        random_state: int | None = None,
    ) -> None:
        if covariance_type not in ("diag", "full"):
            raise ValueError(f"covariance_type must be 'diag' or 'full', got {covariance_type!r}")
        if n_states < 1 or max_jump < 1:
            raise ValueError("n_states and max_jump must be >= 1")
        if not min_covar > 0.0:
            raise ValueError("min_covar must be > 0 (covariances must stay positive definite)")
        self.n_states = int(n_states)
        self.covariance_type = covariance_type
        self.min_covar = float(min_covar)
        self.n_iter = int(n_iter)
        self.tol = float(tol)
        self.max_jump = int(max_jump)
        self.end_in_last = bool(end_in_last)
        self.random_state = random_state
        self.history_: list[float] = []

    # ------------------------------------------------------------------ structure
    @property
    def n_features(self) -> int:
        """Dimension d of the output vectors."""
        return int(self.means_.shape[1])

    def transition_mask(self) -> np.ndarray:
        """Boolean (m, m) mask of the allowed transitions (the left-to-right band)."""
        m = self.n_states
        i, j = np.indices((m, m))
        return (j >= i) & (j <= i + self.max_jump)

    def _end_vector(self) -> np.ndarray:
        if self.end_in_last:
            e = np.zeros(self.n_states)
            e[-1] = 1.0
            return e
        return np.ones(self.n_states)

    # ------------------------------------------------------------------ emissions
    def _log_emission(self, X: np.ndarray) -> np.ndarray:
        """``ln b_i(x_t)``, shape (T, m)."""
        if self.covariance_type == "diag":
            prec = 1.0 / self.covars_  # (m, d)
            quad = (X * X) @ prec.T - 2.0 * X @ (self.means_ * prec).T
            quad += np.sum(self.means_**2 * prec, axis=1)
            logdet = np.sum(np.log(self.covars_), axis=1)
            return -0.5 * (X.shape[1] * _LOG_2PI + logdet + quad)
        out = np.empty((len(X), self.n_states))
        for i in range(self.n_states):
            chol = linalg.cholesky(self.covars_[i], lower=True)
            y = linalg.solve_triangular(chol, (X - self.means_[i]).T, lower=True)
            logdet = 2.0 * np.sum(np.log(np.diag(chol)))
            out[:, i] = -0.5 * (X.shape[1] * _LOG_2PI + logdet + np.sum(y * y, axis=0))
        return out

    # ------------------------------------------------------------------ forward-backward
    def forward_backward(
        self, X: np.ndarray, want_xi: bool = False, log_b: np.ndarray | None = None
    ) -> ForwardBackward:
        """Forward-backward on one sequence ``X`` of shape (T, d).

        ``log_b`` (T, m) may be given to skip recomputing the output log-densities.
        The scaled pass answers when it can certify its own accuracy (see
        :meth:`_fb_scaled`); otherwise the log-space pass does.
        """
        if log_b is None:
            log_b = self._log_emission(np.asarray(X, dtype=float))
        res = self._fb_scaled(log_b, want_xi)
        if res is None:
            res = self._fb_log(log_b, want_xi)
        return res

    def _fb_scaled(
        self, log_b: np.ndarray, want_xi: bool, every: int = 8
    ) -> ForwardBackward | None:
        """Scaled forward-backward; None when it cannot certify its result.

        The output densities are scaled per frame by their largest node density,
        ``B_t(i) = b_i(x_t) / max_j b_j(x_t) <= 1``, and alpha, beta are renormalised every
        ``every`` frames (not every frame: half the numpy calls per step; neither can
        grow since A is stochastic and B <= 1). Gamma and xi are normalised per frame.

        Certificate. With ``B <= 1`` the scaled quantities never exceed 1, so each
        floating-point underflow (a node density more than ~745 nats below the frame's
        best, or a path that far behind the others) drops less than
        ``2^-1074`` (the smallest double) of ``L~ = P / prod_t max_j b_j(x_t)``, and at
        most ``T m (m + 1)`` such terms exist. The per-step row checks cannot see this: a
        row survives on the paths that did not underflow, which need not be the ones that
        dominate ``P`` (issue 11). The pass therefore answers only when ``L~``, from the
        forward and from the backward recursion, exceeds ``2^-1074 T m (m + 1) / 1e-12``:
        the dropped mass is then below 1e-12 of ``P`` and of every gamma row. Plausible
        sequences pass with hundreds of nats to spare; very unlikely ones go to log space.
        """
        T, m = log_b.shape
        A = self.transmat_
        c = log_b.max(axis=1)
        if not np.all(np.isfinite(c)):
            return None
        # ln of the smallest L~ the pass may answer for (see the docstring).
        log_floor = _LOG_SMALLEST + np.log(T * m * (m + 1.0)) + _LOG_CERT
        B = np.exp(log_b - c[:, None])
        alpha = np.empty((T, m))
        log_scale = 0.0
        # Row views made once: indexing a 2-D array per step costs as much as the step.
        a_rows, b_rows = list(alpha), list(B)
        matmul, multiply = np.matmul, np.multiply
        multiply(self.startprob_, b_rows[0], out=a_rows[0])
        for t in range(1, T):
            row = a_rows[t]
            matmul(a_rows[t - 1], A, out=row)
            row *= b_rows[t]
            if t % every == 0:
                st = row.sum()
                if not st > 0.0:
                    return None
                row /= st
                log_scale += np.log(st)
        end = self._end_vector()
        norm = float(alpha[-1] @ end)
        if not norm > 0.0 or log_scale + np.log(norm) < log_floor:
            return None
        beta = np.empty((T, m))
        beta[-1] = end
        Bb = np.empty((T, m))
        beta_rows, bb_rows = list(beta), list(Bb)
        log_rscale = 0.0
        for t in range(T - 1, 0, -1):
            multiply(b_rows[t], beta_rows[t], out=bb_rows[t])
            row = beta_rows[t - 1]
            matmul(A, bb_rows[t], out=row)
            if t % every == 0:
                r = row.max()
                if not r > 0.0:
                    return None
                row /= r
                log_rscale += np.log(r)
        norm_b = float((self.startprob_ * B[0]) @ beta[0])
        if not norm_b > 0.0 or log_rscale + np.log(norm_b) < log_floor:
            return None
        loglik = float(log_scale + np.sum(c) + np.log(norm))
        gamma = alpha * beta
        g_sum = gamma.sum(axis=1, keepdims=True)
        if not np.all(g_sum > 1e-280):
            return None  # alpha and beta underflow on disjoint nodes
        gamma /= g_sum
        xi_sum = None
        if want_xi and T > 1:
            pred = alpha[:-1] @ A  # (T-1, m)
            n_t = np.sum(pred * Bb[1:], axis=1)
            if not np.all(n_t > 1e-280):
                return None
            xi_sum = A * ((alpha[:-1] / n_t[:, None]).T @ Bb[1:])
        elif want_xi:
            xi_sum = np.zeros((m, m))
        return ForwardBackward(loglik, gamma, xi_sum)

    def _fb_log(self, log_b: np.ndarray, want_xi: bool) -> ForwardBackward:
        """Log-space forward-backward (slow, robust): used when scaling underflows."""
        T, m = log_b.shape
        with np.errstate(divide="ignore"):
            logA = np.log(self.transmat_)
            logpi = np.log(self.startprob_)
            logend = np.log(self._end_vector())
        la = np.empty((T, m))
        la[0] = logpi + log_b[0]
        for t in range(1, T):
            la[t] = log_b[t] + _logsumexp_cols(la[t - 1][:, None] + logA)
        lb = np.empty((T, m))
        lb[-1] = logend
        for t in range(T - 1, 0, -1):
            lb[t - 1] = _logsumexp_cols((logA + (log_b[t] + lb[t])[None, :]).T)
        loglik = float(_logsumexp_cols((la[-1] + logend)[:, None])[0])
        if not np.isfinite(loglik):
            gamma = np.full((T, m), np.nan)
            return ForwardBackward(loglik, gamma, np.zeros((m, m)) if want_xi else None)
        gamma = np.exp(la + lb - loglik)
        xi_sum = None
        if want_xi:
            xi_sum = np.zeros((m, m))
            for t in range(T - 1):
                xi_sum += np.exp(
                    la[t][:, None] + logA + (log_b[t + 1] + lb[t + 1])[None, :] - loglik
                )
        return ForwardBackward(loglik, gamma, xi_sum)

    # ------------------------------------------------------------------ public scoring
    def score(self, X: np.ndarray, lengths: Any = None) -> float:
        """Total log-likelihood ``sum_k ln P(X_k | lambda)`` of the sequences in ``X``, nats."""
        return float(sum(self.forward_backward(x).log_likelihood for x in _split(X, lengths)))

    def score_samples(self, X: np.ndarray, lengths: Any = None) -> tuple[float, np.ndarray]:
        """Total log-likelihood and node posteriors ``gamma`` of shape (n_frames, m)."""
        results = [self.forward_backward(x) for x in _split(X, lengths)]
        return (
            float(sum(r.log_likelihood for r in results)),
            np.concatenate([r.gamma for r in results]),
        )

    def predict_proba(self, X: np.ndarray, lengths: Any = None) -> np.ndarray:
        """Node posteriors ``gamma`` of shape (n_frames, m)."""
        return self.score_samples(X, lengths)[1]

    # ------------------------------------------------------------------ learning
    def _init_from_segments(self, seqs: list[np.ndarray]) -> None:
        """Uniform time segmentation of every sequence into m parts (means, covariances, A)."""
        m = self.n_states
        d = seqs[0].shape[1]
        labels = [np.minimum((np.arange(len(x)) * m) // len(x), m - 1) for x in seqs]
        Xall = np.concatenate(seqs)
        lab = np.concatenate(labels)
        counts = np.bincount(lab, minlength=m).astype(float)
        if np.any(counts == 0):
            raise ValueError(f"every demonstration needs at least {m} frames for {m} nodes")
        means = np.zeros((m, d))
        np.add.at(means, lab, Xall)
        means /= counts[:, None]
        resid = Xall - means[lab]
        if self.covariance_type == "diag":
            covars = np.zeros((m, d))
            np.add.at(covars, lab, resid**2)
            covars /= counts[:, None]
        else:
            covars = np.einsum("ti,tj->tij", resid, resid)
            cv = np.zeros((m, d, d))
            np.add.at(cv, lab, covars)
            covars = cv / counts[:, None, None]
        self.means_ = means
        self.covars_ = self._floor(covars)
        self.startprob_ = np.zeros(m)
        self.startprob_[0] = 1.0
        # a_ii = 1 - 1/(mean frames per node); the rest of the band shares 1/(frames per node).
        stay = 1.0 - float(len(seqs)) / counts
        A = np.zeros((m, m))
        mask = self.transition_mask()
        for i in range(m):
            allowed = np.flatnonzero(mask[i])
            if len(allowed) == 1:
                A[i, i] = 1.0
                continue
            A[i, i] = np.clip(stay[i], 0.05, 0.99)
            A[i, allowed[1:]] = (1.0 - A[i, i]) / (len(allowed) - 1)
        self.transmat_ = A

    def _floor(self, covars: np.ndarray) -> np.ndarray:
        if self.covariance_type == "diag":
            return np.maximum(covars, self.min_covar)
        w, V = np.linalg.eigh(0.5 * (covars + np.swapaxes(covars, 1, 2)))
        w = np.maximum(w, self.min_covar)
        return np.einsum("kij,kj,klj->kil", V, w, V)

    def em_step(self, X: np.ndarray, lengths: Any = None) -> float:
        """One Baum-Welch iteration from the current parameters.

        Returns
        -------
        float
            Total log-likelihood of the data under the parameters *before* the update.
        """
        seqs = _split(X, lengths)
        m = self.n_states
        d = seqs[0].shape[1]
        n = np.zeros(m)
        s1 = np.zeros((m, d))
        s2 = np.zeros((m, d)) if self.covariance_type == "diag" else np.zeros((m, d, d))
        xi = np.zeros((m, m))
        g0 = np.zeros(m)
        total = 0.0
        for x in seqs:
            fb = self.forward_backward(x, want_xi=True)
            if not np.isfinite(fb.log_likelihood):
                raise ValueError(
                    "a sequence has zero probability under the model (too short for the "
                    "left-to-right chain with the end constraint?)"
                )
            total += fb.log_likelihood
            g = fb.gamma
            n += g.sum(axis=0)
            s1 += g.T @ x
            if self.covariance_type == "diag":
                s2 += g.T @ (x * x)
            else:
                s2 += np.einsum("ti,tj,tk->ijk", g, x, x)
            xi += fb.xi_sum
            g0 += g[0]
        denom = np.maximum(n, 1e-10)
        means = s1 / denom[:, None]
        if self.covariance_type == "diag":
            covars = s2 / denom[:, None] - means**2
        else:
            covars = s2 / denom[:, None, None] - np.einsum("ij,ik->ijk", means, means)
        # Nodes no frame visits keep their previous parameters.
        unused = n < 1e-10
        means[unused] = self.means_[unused]
        covars[unused] = self.covars_[unused]
        self.means_ = means
        self.covars_ = self._floor(covars)
        A = np.where(self.transition_mask(), xi, 0.0)
        rows = A.sum(axis=1)
        empty = rows <= 0
        A[~empty] /= rows[~empty, None]
        A[empty] = self.transmat_[empty]
        self.transmat_ = A
        self.startprob_ = g0 / g0.sum()
        return total

    def fit(self, X: np.ndarray, lengths: Any = None) -> LeftToRightHMM:
        """Learn the parameters from several demonstrations by Baum-Welch.

        Parameters
        ----------
        X : ndarray, shape (n_frames_total, d)
            The demonstrations concatenated, rad.
        lengths : sequence of int or None
            Frames of each demonstration (sum = n_frames_total); None for one sequence.
        """
        seqs = _split(X, lengths)
        self._init_from_segments(seqs)
        self.history_ = []
        for it in range(self.n_iter):
            ll = self.em_step(X, lengths)
            self.history_.append(ll)
            if it > 0 and ll - self.history_[-2] < self.tol:
                break
        logger.debug(
            "HMM fit: %d iterations, log-likelihood %.3f", len(self.history_), self.history_[-1]
        )
        return self

    # ------------------------------------------------------------------ generation
    def sample(
        self, n_samples: int = 1, random_state: int | np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw a sequence from the model (the end constraint is not imposed on samples).

        Returns
        -------
        X : ndarray, shape (n_samples, d)
        states : ndarray of int, shape (n_samples,)
        """
        rng = np.random.default_rng(self.random_state if random_state is None else random_state)
        d = self.n_features
        states = np.empty(n_samples, dtype=int)
        X = np.empty((n_samples, d))
        q = int(rng.choice(self.n_states, p=self.startprob_))
        for t in range(n_samples):
            if t > 0:
                q = int(rng.choice(self.n_states, p=self.transmat_[q]))
            states[t] = q
            if self.covariance_type == "diag":
                X[t] = self.means_[q] + np.sqrt(self.covars_[q]) * rng.standard_normal(d)
            else:
                X[t] = rng.multivariate_normal(self.means_[q], self.covars_[q])
        return X, states

    # ------------------------------------------------------------------ helpers
    def precisions_diag(self) -> np.ndarray:
        """Per-node diagonal of ``Sigma_i^-1`` (m, d), rad^-2 (for diag covariances)."""
        if self.covariance_type == "diag":
            return 1.0 / self.covars_
        return np.array([np.diag(np.linalg.inv(c)) for c in self.covars_])

    def variances(self) -> np.ndarray:
        """Per-node variances (m, d), rad^2 (the diagonal of ``covars_``)."""
        if self.covariance_type == "diag":
            return self.covars_
        return np.array([np.diag(c) for c in self.covars_])

    def expected_duration_frames(self) -> float:
        """Expected number of frames to go from node 0 through the last node's entry."""
        stay = np.clip(np.diag(self.transmat_)[:-1], 0.0, 1.0 - 1e-12)
        return float(np.sum(1.0 / (1.0 - stay)) + 1.0)

    def to_dict(self) -> dict[str, Any]:
        """Hyper-parameters and learned arrays (for saving in a primitive library)."""
        return {
            "n_states": self.n_states,
            "covariance_type": self.covariance_type,
            "min_covar": self.min_covar,
            "n_iter": self.n_iter,
            "tol": self.tol,
            "max_jump": self.max_jump,
            "end_in_last": self.end_in_last,
            "startprob": np.asarray(self.startprob_),
            "transmat": np.asarray(self.transmat_),
            "means": np.asarray(self.means_),
            "covars": np.asarray(self.covars_),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LeftToRightHMM:
        """Inverse of :meth:`to_dict`.

        Raises
        ------
        KeyError
            A required field (``n_states``, ``covariance_type``, ``min_covar``, the arrays)
            is missing.
        ValueError
            A field has the wrong type or range (the message names it).
        """

        kinds = {
            "an integer": numbers.Integral,
            "a number": numbers.Real,
            "a string": str,
            "true or false": bool,
        }

        def get(key: str, kind: str, default: Any = None) -> Any:
            value = data[key] if default is None else data.get(key, default)
            wrong_bool = isinstance(value, bool) and kind != "true or false"
            if wrong_bool or not isinstance(value, kinds[kind]):
                raise ValueError(f"{key} must be {kind}, got {value!r}")
            return value

        hmm = cls(
            n_states=int(get("n_states", "an integer")),
            covariance_type=get("covariance_type", "a string"),
            min_covar=float(get("min_covar", "a number")),
            n_iter=int(get("n_iter", "an integer", 50)),
            tol=float(get("tol", "a number", 1e-2)),
            max_jump=int(get("max_jump", "an integer", 1)),
            end_in_last=bool(get("end_in_last", "true or false", True)),
        )
        hmm.startprob_ = np.asarray(data["startprob"], dtype=float)
        hmm.transmat_ = np.asarray(data["transmat"], dtype=float)
        hmm.means_ = np.asarray(data["means"], dtype=float)
        hmm.covars_ = np.asarray(data["covars"], dtype=float)
        return hmm
