"""Goal-conditioned synthesis (Eq. 27, motion_primitive_pkg.synthesis) on a real primitive.

The primitive is learned from the six DeepMimic walking clips (real mocap joint angles,
see test_mp_hmm.py) with 15 nodes.
"""

import numpy as np
import pytest
from test_mp_hmm import WALK_CLIPS, deepmimic_joint_angles

from motion_primitive_pkg import synthesis as S
from motion_primitive_pkg.hmm import LeftToRightHMM


@pytest.fixture(scope="module")
def walks() -> list[np.ndarray]:
    return [deepmimic_joint_angles(c) for c in WALK_CLIPS]


@pytest.fixture(scope="module", params=["diag", "full"])
def primitive(request, walks) -> LeftToRightHMM:
    return LeftToRightHMM(n_states=15, covariance_type=request.param).fit(
        np.concatenate(walks), [len(w) for w in walks]
    )


def random_terms(hmm, n_frames, rng):
    gamma = rng.random((n_frames, hmm.n_states))
    gamma /= gamma.sum(axis=1, keepdims=True)
    mask = rng.random((n_frames, hmm.n_features)) < 0.1
    z_g = rng.standard_normal((n_frames, hmm.n_features))
    return S.system_terms(hmm, gamma, mask, z_g, w_g=1e3)


def test_banded_solve_equals_dense_solve(primitive):
    rng = np.random.default_rng(0)
    blocks, rhs = random_terms(primitive, 12, rng)
    for w_d in (0.0, 1e2, 1e5):
        banded = S.solve_banded(blocks, rhs, w_d)
        dense = S.solve_dense(blocks, rhs, w_d)
        np.testing.assert_allclose(banded, dense, rtol=0, atol=1e-8)
    # The system really is the one of Eq. 27: K z = rhs.
    K = S.dense_system(blocks, rhs, 1e2)
    np.testing.assert_allclose(K @ S.solve_banded(blocks, rhs, 1e2).ravel(), rhs.ravel(), atol=1e-6)
    assert np.all(np.linalg.eigvalsh(K) > 0)


def test_jerk_band_is_third_difference():
    z = np.random.default_rng(1).standard_normal(9)
    L = S.jerk_matrix(9)
    assert z @ L @ z == pytest.approx(np.sum(np.diff(z, 3) ** 2))
    band = S.jerk_band(9)
    for k in range(4):
        np.testing.assert_array_equal(band[3 - k, k:], np.diag(L, k))


@pytest.mark.parametrize("init", ["mean", "random"])
def test_psi_non_decreasing_with_goals(primitive, init):
    hmm = primitive
    n_frames = 60
    goals = [
        S.PostureGoal(-1, (25, 26), tuple(hmm.means_[-1, [25, 26]] + 0.2)),
        S.PostureGoal(30, (3,), (float(hmm.means_[7, 3] - 0.1),)),
    ]
    res = S.synthesize(hmm, n_frames, goals, init=init, random_state=4, max_iterations=30)
    # The raw EM iteration (Eq. 27), every iterate as computed: the synthesis drops a last
    # step that lowered Psi from res.psi, so only psi_iterates can show a decrease.
    psi = np.array(res.psi_iterates)
    assert len(psi) >= 3
    assert res.psi == res.psi_iterates[: len(res.psi)]
    assert np.all(np.diff(psi) >= -1e-12 * np.abs(psi[1:])), np.diff(psi)
    assert psi[-1] > psi[0]
    assert res.z.shape == (n_frames, hmm.n_features)
    assert np.isfinite(res.log_likelihood)


def test_goals_reached_and_other_joints_in_distribution(primitive):
    """A final-frame goal 2.5 sigma away on two joints (knee and elbow) is reached.

    Tolerance: the goal entry's equation gives z - z_g ~ p / (w_g + p) (mu - z_g), with p
    the node precision (<= 1 / min_covar = 1e4 rad^-2) plus the jerk coupling (~w_d
    = 1e4): with w_g = 1e6 that is ~2 % of the distance (~0.15 rad here) -> 5e-3 rad.
    """
    hmm = primitive
    n_frames = 60
    free = S.synthesize(hmm, n_frames)
    mean, sd = S.distribution_band(hmm, free.gamma)
    joints = [25, 26]
    target = mean[-1, joints] + 2.5 * sd[-1, joints]
    res = S.synthesize(hmm, n_frames, [S.PostureGoal(-1, tuple(joints), tuple(target))])
    assert res.goal_errors.shape == (2,)
    assert res.goal_error_max < 5e-3
    assert np.all(np.abs(free.z[-1, joints] - target) > 0.05)  # the goal did move it
    # Joints without goals: within 3 sigma of the gamma-weighted node means, every frame.
    mean_g, sd_g = S.distribution_band(hmm, res.gamma)
    others = np.setdiff1d(np.arange(hmm.n_features), joints)
    assert np.max(np.abs(res.z[:, others] - mean_g[:, others]) / sd_g[:, others]) < 3.0
    # The primitive's own motion is in its distribution too.
    assert np.max(np.abs(free.z - mean) / sd) < 3.0


def test_goal_at_an_inner_frame(primitive):
    hmm = primitive
    res = S.synthesize(hmm, 50, [S.PostureGoal(20, (0, 1, 2), (0.1, -0.1, 0.05))])
    np.testing.assert_allclose(res.z[20, :3], [0.1, -0.1, 0.05], atol=5e-3)


def test_bad_requests_raise(primitive):
    hmm = primitive
    with pytest.raises(ValueError, match="out of range"):
        S.synthesize(hmm, 40, [S.PostureGoal(40, (0,), (0.0,))])
    with pytest.raises(ValueError, match="joint index"):
        S.synthesize(hmm, 40, [S.PostureGoal(-1, (99,), (0.0,))])
    with pytest.raises(ValueError, match="not finite"):
        S.synthesize(hmm, 40, [S.PostureGoal(-1, (0,), (float("nan"),))])
    with pytest.raises(ValueError, match="nodes"):
        S.synthesize(hmm, 10)
    with pytest.raises(ValueError, match="weights"):
        S.synthesize(hmm, 40, w_g=float("nan"))


# ---------------------------------------------------------------------- the touch primitive
@pytest.fixture(scope="module")
def touch():
    """The touch primitive learned here from the real seated-G1 reach demonstrations."""
    from motion_primitive_pkg.demonstrations import demonstration_set
    from motion_primitive_pkg.library import DEFAULT_HMM

    ds = demonstration_set("touch_right_hand")
    X = np.concatenate(ds.trajectories)
    hmm = LeftToRightHMM(**DEFAULT_HMM).fit(X, [len(x) for x in ds.trajectories])
    return hmm, ds.joint_names


@pytest.fixture(scope="module")
def high_goal(touch):
    from motion_primitive_pkg.figures import HIGH_Z, TARGET_X
    from motion_primitive_pkg.goals import ReachIK

    hmm, names = touch
    ik = ReachIK()
    final = hmm.means_[-1]
    target = np.array([TARGET_X, ik.frame_position(final)[1], HIGH_Z])
    sol = ik.solve(target, final)
    assert sol.reached
    return ik, target, sol


@pytest.mark.parametrize("init", ["mean", "random"])
def test_psi_non_decreasing_on_touch(touch, high_goal, init):
    hmm, names = touch
    _, _, sol = high_goal
    idx = tuple(names.index(j) for j in sol.joints)
    goals = [S.PostureGoal(-1, idx, tuple(sol.positions))]
    res = S.synthesize(hmm, 120, goals, init=init, rtol=0.0, max_iterations=25, random_state=5)
    psi = np.array(res.psi_iterates)  # the raw iteration, a dropped last step included
    assert len(psi) >= 10  # rtol = 0: runs until Psi stops increasing at all
    assert np.all(np.diff(psi) >= -1e-12 * np.abs(psi[1:])), np.diff(psi)


def test_touch_goal_reached_left_arm_and_others_in_distribution(touch, high_goal):
    """High wall target (IK goal on the right arm, final frame, ~0.37 rad from the
    primitive's final shoulder pitch).

    Tolerances: the goal entries' equation gives |z - z_g| ~ p_eff / (w_g + p_eff) |mu -
    z_g| with p_eff the node precision (<= 1 / min_covar = 1e3 rad^-2) plus the jerk
    coupling (<~ w_d = 1e6); w_g = 1e7 bounds it at ~0.1 |mu - z_g| in the worst case
    and in practice the jerk term does not pin the end, so 1e-3 rad (0.06 deg, below any
    tracking error of the controller) is asserted; the fingertip then lands within 5 mm.
    """
    hmm, names = touch
    ik, target, sol = high_goal
    idx = tuple(names.index(j) for j in sol.joints)
    n_frames = int(round(hmm.expected_duration_frames()))
    free = S.synthesize(hmm, n_frames)
    res = S.synthesize(hmm, n_frames, [S.PostureGoal(-1, idx, tuple(sol.positions))])
    assert res.goal_error_max < 1e-3
    assert np.linalg.norm(ik.frame_position(res.z[-1]) - target) < 5e-3
    rsp = names.index("right_shoulder_pitch_joint")
    assert abs(free.z[-1, rsp] - res.z[-1, rsp]) > 0.2  # the goal really moved the arm
    # Joints without goals stay within 3 sigma of the gamma-weighted node means.
    mean, sd = S.distribution_band(hmm, res.gamma)
    others = np.setdiff1d(np.arange(len(names)), idx)
    assert np.max(np.abs(res.z[:, others] - mean[:, others]) / sd[:, others]) < 3.0
    # The left shoulder pitch hardly changes (the paper: the same in all syntheses).
    lsp = names.index("left_shoulder_pitch_joint")
    assert np.max(np.abs(res.z[:, lsp] - free.z[:, lsp])) < 0.1
    # Smooth: no kink (third differences of every joint, rad per frame^3, small).
    assert np.max(np.abs(np.diff(res.z, n=3, axis=0))) < 5e-3


# ---------------------------------------------------------------------- natural weights
@pytest.mark.parametrize("height", ["low", "high"])
def test_precision_weights_bend_the_later_motion_smoothly(touch, height):
    """Issue 11: with the ``precision`` preset a final-frame goal reshapes the motion well
    before its last frames (the fixed 1e7 / 1e6 turns it in the last ~0.05 s), the peak
    joint speed / jerk of the goal-conditioned motion stay <= 1.5x / 2x the goal-free
    one's, and the goal is met to (1 - pull) of its distance plus the linearisation."""
    from motion_primitive_pkg.figures import HIGH_Z, LOW_Z, TARGET_X
    from motion_primitive_pkg.goals import ReachIK

    hmm, names = touch
    ik = ReachIK()
    final = hmm.means_[-1]
    z_t = {"low": LOW_Z, "high": HIGH_Z}[height]
    sol = ik.solve(np.array([TARGET_X, ik.frame_position(final)[1], z_t]), final)
    idx = tuple(names.index(j) for j in sol.joints)
    goals = [S.PostureGoal(-1, idx, tuple(sol.positions))]
    n = int(round(hmm.expected_duration_frames()))
    bent = {}
    for preset in ("precision", "fixed"):
        w = S.Weights(preset=preset)
        free = S.synthesize_weighted(hmm, n, [], w, 100.0)
        res = S.synthesize_weighted(hmm, n, goals, w, 100.0)
        dev = np.abs(res.z - free.z)[:, list(idx)].max(axis=1)  # rad, per frame
        bent[preset] = dev[n - 1 - 20] / dev[-1]  # 0.2 s before the goal frame
        if preset == "precision":
            assert res.w_s > 0.0 and res.w_g < 1e12
            assert np.abs(res.z[:3] - free.z[:3]).max() < 1e-6  # the primitive's own start
            distance = np.abs(free.z[-1, list(idx)] - sol.positions).max()
            assert res.goal_error_max <= 2.0 * (1.0 - w.pull) * distance + 1e-4

            def peaks(z):
                zz = z[:, list(idx)]
                return np.abs(np.diff(zz, axis=0)).max(), np.abs(np.diff(zz, 3, axis=0)).max()

            (v, j), (v0, j0) = peaks(res.z), peaks(free.z)
            assert v / v0 <= 1.5 and j / j0 <= 2.0, (v / v0, j / j0)
            psi = np.array(res.psi_iterates)  # the raw iteration with the deformation term
            assert np.all(np.diff(psi) >= -1e-12 * np.abs(psi[1:])), np.diff(psi)
    assert bent["precision"] > 0.2 > bent["fixed"], bent


def test_effective_precision_is_the_goal_pull():
    """w_g / (w_g + K) is the fraction of the way a goal moves its entry (fixed gamma)."""
    rng = np.random.default_rng(3)
    n, w = 40, 1e4
    p = rng.uniform(10.0, 1e3, n)
    K = S.effective_precision(p, w, n - 1)
    w_g = 3.0 * K
    # one channel: (diag(p) + w L + w_g e e^T) z = w_g e z_g with mu = 0, z_g = 1
    A = np.diag(p) + w * S.jerk_matrix(n)
    A[-1, -1] += w_g
    b = np.zeros(n)
    b[-1] = w_g
    assert np.linalg.solve(A, b)[-1] == pytest.approx(w_g / (w_g + K), rel=1e-9)
    assert K > p[-1]  # the jerk coupling stiffens the entry
    assert S.effective_precision(p, 0.0, n - 1) == pytest.approx(p[-1], rel=1e-12)
