"""Recognition: rank motion primitives for an observed joint trajectory (PAPER.md, section 1).

The score of primitive ``lambda`` for an observation ``X`` is the log-likelihood from the
forward algorithm normalised per frame,

    score(lambda) = ln P(X' | lambda) / T',

where ``X'`` is ``X`` resampled (linear interpolation, same duration) to the primitive's own
frame rate and ``T'`` its number of frames. Normalising by the frame count makes scores of
observations of different lengths comparable; resampling matters because ``ln P`` sums one
output density per frame *and* one transition per frame, so the same motion sampled at
twice the rate has about twice ``ln P`` and a different dwell-time fit. Primitives learned
at different frame rates are thus each scored at their own rate. With the primitives'
end constraint (``end_in_last``) the score is ``ln P(X', q_T = last | lambda) / T'``: an
observation must be a whole motion, and one too short to pass through all nodes scores
``-inf``.

Pure numpy: no rclpy import.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from motion_primitive_pkg.hmm import LeftToRightHMM

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecognitionScore:
    """Score of one primitive for an observation.

    Attributes
    ----------
    name : str
        Primitive name.
    log_likelihood : float
        ``ln P(X' | lambda)`` at the primitive's frame rate, nats.
    log_likelihood_per_frame : float
        ``ln P / T'``, nats per frame (the ranking key).
    n_frames : int
        ``T'``, frames of the resampled observation.
    """

    name: str
    log_likelihood: float
    log_likelihood_per_frame: float
    n_frames: int


def resample_trajectory(X: np.ndarray, from_rate: float, to_rate: float) -> np.ndarray:
    """Resample a trajectory (T, d) from ``from_rate`` to ``to_rate`` frames/s.

    The duration ``(T - 1) / from_rate`` is kept; every joint is interpolated linearly.
    """
    X = np.asarray(X, dtype=float)
    if not (from_rate > 0 and to_rate > 0):
        raise ValueError("frame rates must be > 0")
    if abs(from_rate - to_rate) < 1e-9 * to_rate or len(X) < 2:
        return X.copy()
    duration = (len(X) - 1) / from_rate
    n = int(round(duration * to_rate)) + 1
    t_old = np.arange(len(X)) / from_rate
    t_new = np.linspace(0.0, duration, max(n, 2))
    return np.stack([np.interp(t_new, t_old, X[:, j]) for j in range(X.shape[1])], axis=1)


def resample_times(t: np.ndarray, X: np.ndarray, rate: float) -> np.ndarray:
    """Resample samples ``X`` (T, d) taken at times ``t`` (T,), s, to a uniform ``rate``
    (frames/s) from ``t[0]`` to ``t[-1]`` (linear interpolation)."""
    t = np.asarray(t, dtype=float)
    X = np.asarray(X, dtype=float)
    if len(t) != len(X) or len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("times must increase strictly, one per sample (at least 2)")
    n = int(round((t[-1] - t[0]) * rate)) + 1
    t_new = t[0] + np.arange(max(n, 2)) / rate
    t_new = np.minimum(t_new, t[-1])
    return np.stack([np.interp(t_new, t, X[:, j]) for j in range(X.shape[1])], axis=1)


def _hmm_and_rate(entry: Any) -> tuple[LeftToRightHMM, float]:
    if isinstance(entry, tuple):
        return entry[0], float(entry[1])
    return entry.hmm, float(entry.frame_rate)


def ranking_key(score: RecognitionScore) -> float:
    """Sort key of a score, best first (``-inf`` log-likelihoods last)."""
    return -score.log_likelihood_per_frame if score.log_likelihood > -np.inf else np.inf


def rank_primitives(
    X: np.ndarray, frame_rate: float, primitives: Mapping[str, Any]
) -> list[RecognitionScore]:
    """Rank ``primitives`` for the observation ``X``, best first.

    Parameters
    ----------
    X : ndarray, shape (T, d)
        Observed joint angles, rad, in the primitives' joint order.
    frame_rate : float
        Frame rate of ``X``, frames/s.
    primitives : mapping name -> (LeftToRightHMM, frame_rate) or object with ``.hmm`` and
        ``.frame_rate``
        The library.

    Returns
    -------
    list of RecognitionScore
        Sorted by ``log_likelihood_per_frame``, highest first (``-inf`` last).
    """
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or not np.all(np.isfinite(X)):
        raise ValueError("the observation must be a finite (T, d) array")
    scores = []
    for name, entry in primitives.items():
        hmm, rate = _hmm_and_rate(entry)
        if hmm.n_features != X.shape[1]:
            raise ValueError(
                f"primitive {name!r} has {hmm.n_features} joints, the observation {X.shape[1]}"
            )
        Xr = resample_trajectory(X, frame_rate, rate)
        ll = hmm.score(Xr)
        scores.append(RecognitionScore(name, ll, ll / len(Xr), len(Xr)))
    scores.sort(
        key=lambda s: -s.log_likelihood_per_frame if np.isfinite(s.log_likelihood) else np.inf
    )
    return scores
