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
    hold_band: float = 0.02  # time to hold: until the normal force stays within this fraction
    approach_s: float = 0.02  # s before the onset over which the approach speed is taken


def contact_statistics(
    t: np.ndarray,
    force_wall: np.ndarray,
    desired_normal_n: float,
    window: ContactWindow = ContactWindow(),
    hand_position_wall: np.ndarray | None = None,
    wall_share: np.ndarray | None = None,
) -> dict:
    """Table 1's statistics of a hand force trace, plus our error measures.

    Parameters
    ----------
    t : (K,) s
    force_wall : (K, 3) N, in the wall's frame, normal first: the hand's total force.
    desired_normal_n : N, the desired normal force.
    hand_position_wall : (K, 3) m, optional
        The hand contact point in the wall's axes (normal first), for the approach speed.
    wall_share : (K, 3) N, optional
        The part of ``force_wall`` that the wall exerts (the simulator's force plate,
        ``contacts.plate_wrenches``), the same axes. With it the touch and its statistics
        are the wall's force, and ``force_wall - wall_share`` is what the hand met
        elsewhere; without it the hand's total force is taken for both.

    Returns
    -------
    dict with ``mean`` and ``std`` (3 components, N, over the hold), ``force_mean_error_pct``
    and ``force_std_pct`` (of the normal component, % of the desired force),
    ``first_contact_peak_ratio`` (peak normal force over the desired, from the first wall
    contact, the first sample above ``threshold_n``, to the end of the transition: contacts
    that bounce before the lasting one count here), ``first_contact_s`` (that first
    contact), ``contact_time_s`` (onset), ``hold_samples``, ``pre_touch_max_force_n`` (the
    largest magnitude of what the hand met on its way before the onset, N: with
    ``wall_share`` all but the wall's force, without it the whole hand force, wall bounces
    included), ``other_contact_max_force_n`` (the same over the whole trace; NaN without
    ``wall_share``), ``time_to_hold_s`` (from the onset until the normal force stays
    within ``hold_band`` of the desired to the end of the trace; NaN if it never does) and
    ``approach_speed_mps`` (the hand's speed into the wall over the ``approach_s`` before
    the onset; NaN without ``hand_position_wall``). ``contact`` is False and the figures NaN
    when the hand never touched (``pre_touch_max_force_n`` then covers the whole trace).
    """
    t = np.asarray(t, dtype=float)
    f = np.asarray(force_wall, dtype=float)
    if t.ndim != 1 or f.shape != (t.size, 3):
        raise ValueError(f"expected t (K,) and force (K, 3), got {t.shape} and {f.shape}")
    if hand_position_wall is not None and np.shape(hand_position_wall) != (t.size, 3):
        raise ValueError(f"hand_position_wall must be (K, 3), got {np.shape(hand_position_wall)}")
    if wall_share is not None and np.shape(wall_share) != (t.size, 3):
        raise ValueError(f"wall_share must be (K, 3), got {np.shape(wall_share)}")
    if desired_normal_n <= 0:
        raise ValueError(f"desired normal force must be > 0 N, got {desired_normal_n}")
    if wall_share is None:
        other = f
        other_max = float("nan")
    else:
        other = f - np.asarray(wall_share, dtype=float)
        f = np.asarray(wall_share, dtype=float)
        other_max = float(np.linalg.norm(other, axis=1).max()) if t.size else 0.0
    onset = touch_onset(t, f[:, 0], window)
    nan3 = [float("nan")] * 3
    magnitude = np.linalg.norm(other, axis=1)
    if onset is None:
        return {
            "contact": False,
            "mean": nan3,
            "std": nan3,
            "force_mean_error_pct": float("nan"),
            "force_std_pct": float("nan"),
            "first_contact_peak_ratio": float("nan"),
            "first_contact_s": float("nan"),
            "contact_time_s": float("nan"),
            "hold_samples": 0,
            "pre_touch_max_force_n": float(magnitude.max()) if t.size else 0.0,
            "other_contact_max_force_n": other_max,
            "time_to_hold_s": float("nan"),
            "approach_speed_mps": float("nan"),
        }
    t_c = t[onset]
    t_first = float(t[np.flatnonzero(f[:, 0] > window.threshold_n)[0]])  # <= t_c
    outside = np.flatnonzero(
        np.abs(f[onset:, 0] - desired_normal_n) > window.hold_band * desired_normal_n
    )
    if outside.size == 0:
        time_to_hold = 0.0
    elif onset + outside[-1] + 1 < t.size:
        time_to_hold = float(t[onset + outside[-1] + 1] - t_c)
    else:
        time_to_hold = float("nan")  # still outside the band at the end
    speed = float("nan")
    if hand_position_wall is not None:
        k = int(np.searchsorted(t, t_c - window.approach_s))
        if k < onset:  # the normal coordinate decreases towards the wall
            p_n = np.asarray(hand_position_wall, dtype=float)[:, 0]
            speed = float(-(p_n[onset] - p_n[k]) / (t[onset] - t[k]))
    # the first contact's transition: from the first touch of the wall (bounces before the
    # lasting contact included) to settle_s after the onset
    transition = (t >= t_first) & (t < t_c + window.settle_s)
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
        # settle_s 0 (statistics from the onset, the first contact included): the peak from
        # the first contact to the end
        "first_contact_peak_ratio": float(
            f[transition if window.settle_s > 0.0 else t >= t_first, 0].max() / desired_normal_n
        ),
        "first_contact_s": t_first,
        "contact_time_s": float(t_c),
        "hold_samples": int(hold.sum()),
        "pre_touch_max_force_n": float(magnitude[:onset].max()) if onset else 0.0,
        "other_contact_max_force_n": other_max,
        "time_to_hold_s": time_to_hold,
        "approach_speed_mps": speed,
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
