"""Recognition (motion_primitive_pkg.recognition) on held-out real demonstrations."""

import numpy as np
import pytest

from motion_primitive_pkg.hmm import LeftToRightHMM
from motion_primitive_pkg.recognition import rank_primitives, resample_times, resample_trajectory


@pytest.fixture(scope="module")
def sets():
    from motion_primitive_pkg.demonstrations import demonstrations

    return {n: demonstrations(n) for n in ("touch_right_hand", "walk")}


def learn(demos):
    return LeftToRightHMM(n_states=30, min_covar=1e-3).fit(
        np.concatenate(demos), [len(d) for d in demos]
    )


def test_resampling_keeps_duration_and_lines():
    t = np.arange(31) / 30.0
    X = np.stack([2.0 * t, 1.0 - t], axis=1)
    Y = resample_trajectory(X, 30.0, 100.0)
    assert len(Y) == 101
    np.testing.assert_allclose(Y[:, 0], 2.0 * np.arange(101) / 100.0, atol=1e-12)
    Z = resample_times(t, X, 100.0)
    np.testing.assert_allclose(Z, Y, atol=1e-12)
    with pytest.raises(ValueError):
        resample_times(t[::-1], X, 100.0)


def test_held_out_demonstrations_recognised_at_any_frame_rate(sets):
    touch, walk = sets["touch_right_hand"], sets["walk"]
    library = {
        "touch_right_hand": (learn(touch[1:]), 100.0),
        "walk": (learn(walk[1:]), 100.0),
    }
    for name, held_out in (("touch_right_hand", touch[0]), ("walk", walk[0])):
        full = rank_primitives(held_out, 100.0, library)
        assert full[0].name == name
        assert full[0].log_likelihood_per_frame > full[1].log_likelihood_per_frame
        # Observed at 50 frames/s: resampled to the primitives' 100 frames/s first.
        half = rank_primitives(held_out[::2], 50.0, library)
        assert half[0].name == name
        assert half[0].n_frames == pytest.approx(len(held_out), abs=2)


def test_too_short_observation_ranks_last(sets):
    touch, walk = sets["touch_right_hand"], sets["walk"]
    library = {"touch_right_hand": (learn(touch), 100.0), "walk": (learn(walk), 100.0)}
    scores = rank_primitives(walk[0][:20], 100.0, library)  # 20 frames < 30 nodes
    assert all(s.log_likelihood == -np.inf for s in scores)
    with pytest.raises(ValueError, match="finite"):
        rank_primitives(np.full((40, 29), np.nan), 100.0, library)
