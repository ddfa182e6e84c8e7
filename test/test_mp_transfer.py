"""The transfer from the current posture to a motion's start (motion_primitive_pkg.transfer)."""

import numpy as np
import pytest

from motion_primitive_pkg.transfer import MIN_JERK_PEAK, TransferConfig, transfer_frames


def test_transfer_is_a_rest_to_rest_move_within_the_speed_limit():
    cfg = TransferConfig(max_speed=1.5, min_duration=0.3)
    q0 = np.array([0.0, 0.3, -0.2])
    q1 = np.array([-1.2, 0.5, -0.2])  # 1.2 rad on the first joint
    frames = transfer_frames(q0, q1, cfg, 100.0)
    path = np.vstack([frames, q1])  # the motion's first frame follows
    np.testing.assert_array_equal(path[0], q0)
    assert len(frames) == int(np.ceil(MIN_JERK_PEAK * 1.2 / 1.5 * 100.0))  # 1.5 s
    v = np.diff(path, axis=0) * 100.0
    assert np.abs(v).max() <= 1.5  # rad/s
    assert np.abs(v).max() > 0.95 * 1.5  # not needlessly slow
    a = np.diff(v, axis=0) * 100.0
    assert np.abs(v[0]).max() < 0.01 and np.abs(v[-1]).max() < 0.01  # at rest at both ends
    assert np.abs(a[0]).max() < 1.0 and np.abs(a[-1]).max() < 1.0  # no acceleration step
    np.testing.assert_array_equal(path[:, 2], -0.2)  # a joint that need not move does not


def test_short_transfer_lasts_at_least_min_duration_and_none_when_there():
    cfg = TransferConfig(max_speed=1.5, min_duration=0.3)
    q0 = np.zeros(2)
    assert len(transfer_frames(q0, q0 + [0.01, 0.0], cfg, 100.0)) == 30
    assert transfer_frames(q0, q0, cfg, 100.0).shape == (0, 2)


@pytest.mark.parametrize(
    "args",
    [
        (np.zeros(2), np.zeros(3)),
        (np.zeros(2), np.array([np.nan, 0.0])),
    ],
)
def test_bad_postures_are_refused(args):
    with pytest.raises(ValueError):
        transfer_frames(*args, TransferConfig(1.5, 0.3), 100.0)
    with pytest.raises(ValueError):
        TransferConfig(max_speed=0.0, min_duration=0.3)


def bent_transfer():
    """A rest-to-rest minimum-jerk move of 1.2 rad over 1.5 s bent by a 4 cm-like correction:
    joint 1 jumps 0.06 rad within two frames after the pinned start (6 rad/s, as a hand
    lifted out of its rest contact at once) and keeps the offset; frames 0-2 and the last
    three are pinned (at rest)."""
    cfg = TransferConfig(max_speed=1.5, min_duration=0.3)
    q0, q1 = np.array([0.0, 0.3, -0.2]), np.array([-1.2, 0.5, -0.2])
    path = np.vstack([transfer_frames(q0, q1, cfg, 100.0), q1])
    bump = np.clip((np.arange(len(path)) - 2) / 2.0, 0.0, 1.0) * 0.06
    bump[-3:] = 0.0
    bump[-10:-3] *= np.linspace(1.0, 0.0, 7)
    path[:, 1] += bump
    path[-3:] = q1
    return path


def test_retime_bounds_the_speed_of_a_bent_path_and_keeps_its_postures():
    from motion_primitive_pkg.transfer import peak_acceleration, peak_speed, retime

    path = bent_transfer()
    assert peak_speed(path, 100.0) > 2 * 1.5  # the correction's jump
    assert peak_acceleration(path, 100.0) > 100.0
    step = np.abs(np.diff(path, axis=0)).max()
    uniform = (len(path) - 1) * peak_speed(path, 100.0) / 1.5
    for a_max in (np.inf, 15.0):
        out = retime(path, 1.5, 100.0, max_acceleration=a_max)
        v = np.diff(out, axis=0) * 100.0
        assert np.abs(v).max() <= 1.5  # rad/s
        assert peak_acceleration(out, 100.0) <= a_max  # rad/s^2
        np.testing.assert_array_equal(out[0], path[0])
        np.testing.assert_array_equal(out[-1], path[-1])
        assert np.abs(v[0]).max() < 0.05 and np.abs(v[-1]).max() < 0.05  # at rest at both ends
        # on the path: every new frame lies within one step of the path's frames
        gap = np.abs(out[:, None, :] - path[None, :, :]).max(axis=2).min(axis=1)
        assert gap.max() <= step
        if np.isinf(a_max):  # slowed where it must be, not all over (uniformly stretched)
            assert len(out) - 1 < 0.7 * uniform


def test_retime_leaves_a_path_within_the_bound_as_it_is():
    from motion_primitive_pkg.transfer import retime

    cfg = TransferConfig(max_speed=1.5, min_duration=0.3)
    q0, q1 = np.zeros(2), np.array([1.0, -0.5])
    path = np.vstack([transfer_frames(q0, q1, cfg, 100.0), q1])
    assert retime(path, 1.5, 100.0) is path
    with pytest.raises(ValueError):
        retime(path * np.nan, 1.5, 100.0)
