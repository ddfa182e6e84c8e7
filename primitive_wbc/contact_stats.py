"""Force statistics of a hand contact: the paper's Table 1 measures, one definition.

Used by the demo's report (:mod:`primitive_wbc.report`, traces read from bags) and by the
in-process wall-contact scenarios (:mod:`wbc_controller_pkg.scenarios`), so the published
numbers of both are taken the same way.

The wall's frame: normal ``n`` out of the wall towards the robot (-x of the world), then
``t1 = -y`` and ``t2 = z`` of the world (right-handed). A hand pressing on the wall feels a
positive normal force.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def wall_frame(normal) -> np.ndarray:
    """Rows: the wall's axes (n, t1, t2) in world coordinates, for the wall's outward unit
    normal ``n``: t2 = world z made orthogonal to n (up along the wall), t1 = t2 x n."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    up = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t2 = up - (up @ n) * n
    t2 /= np.linalg.norm(t2)
    return np.array([n, np.cross(t2, n), t2])


#: The paper's wall, normal -x of the world: rows (n, t1, t2) = (-x, -y, z).
R_WALL_WORLD = wall_frame((-1.0, 0.0, 0.0))


@dataclass(frozen=True)
class ContactWindow:
    """How contact statistics are taken from a force trace.

    The touch starts at the first sample of the first contact that lasts: the normal force
    above ``threshold_n`` for at least ``min_contact_s``, gaps shorter than ``gap_s``
    bridged (so a bouncing hand still counts as one contact, and a brush of the hand
    against something on its way does not). The first ``settle_s`` after the onset is the
    transition (its maximum is the first-contact peak); mean and standard deviation are
    taken over the rest of the run (the hold), every sample, in contact or not.
    """

    threshold_n: float = 1.0  # N
    settle_s: float = 0.5  # s
    min_contact_s: float = 0.2  # s
    gap_s: float = 0.05  # s


def contact_statistics(
    t: np.ndarray,
    force_wall: np.ndarray,
    desired_normal_n: float,
    window: ContactWindow = ContactWindow(),
) -> dict:
    """Table 1's statistics of a hand force trace, plus our error measures.

    Parameters
    ----------
    t : (K,) s
    force_wall : (K, 3) N, in the wall's frame, normal first.
    desired_normal_n : N, the desired normal force.

    Returns
    -------
    dict with ``mean`` and ``std`` (3 components, N, over the hold), ``force_mean_error_pct``
    and ``force_std_pct`` (of the normal component, % of the desired force),
    ``first_contact_peak_ratio`` (peak normal force in the transition over the desired),
    ``contact_time_s`` (onset) and ``hold_samples``. ``contact`` is False and the figures NaN
    when the hand never touched.
    """
    t = np.asarray(t, dtype=float)
    f = np.asarray(force_wall, dtype=float)
    if t.ndim != 1 or f.shape != (t.size, 3):
        raise ValueError(f"expected t (K,) and force (K, 3), got {t.shape} and {f.shape}")
    if desired_normal_n <= 0:
        raise ValueError(f"desired normal force must be > 0 N, got {desired_normal_n}")
    onset = touch_onset(t, f[:, 0], window)
    nan3 = [float("nan")] * 3
    if onset is None:
        return {
            "contact": False,
            "mean": nan3,
            "std": nan3,
            "force_mean_error_pct": float("nan"),
            "force_std_pct": float("nan"),
            "first_contact_peak_ratio": float("nan"),
            "contact_time_s": float("nan"),
            "hold_samples": 0,
        }
    t_c = t[onset]
    transition = (t >= t_c) & (t < t_c + window.settle_s)
    hold = t >= t_c + window.settle_s
    if not hold.any():
        hold = t >= t_c
    mean = f[hold].mean(axis=0)
    std = f[hold].std(axis=0)
    return {
        "contact": True,
        "mean": mean.tolist(),
        "std": std.tolist(),
        "force_mean_error_pct": float(100.0 * abs(mean[0] - desired_normal_n) / desired_normal_n),
        "force_std_pct": float(100.0 * std[0] / desired_normal_n),
        "first_contact_peak_ratio": float(f[transition, 0].max() / desired_normal_n),
        "contact_time_s": float(t_c),
        "hold_samples": int(hold.sum()),
    }


def touch_onset(t: np.ndarray, f_normal: np.ndarray, window: ContactWindow) -> int | None:
    """Index of the onset of the first lasting contact (see :class:`ContactWindow`), or None."""
    touching = f_normal > window.threshold_n
    idx = np.flatnonzero(touching)
    if idx.size == 0:
        return None
    # runs of contact, with gaps shorter than gap_s bridged
    breaks = np.flatnonzero(np.diff(t[idx]) > window.gap_s)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    for a, b in zip(starts, ends, strict=True):
        if t[b] - t[a] >= window.min_contact_s:
            return int(a)
    return None
