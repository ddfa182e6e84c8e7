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
