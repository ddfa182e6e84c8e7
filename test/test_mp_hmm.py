"""Left-to-right Gaussian HMM (motion_primitive_pkg.hmm): learning, structure, numbers.

Real data: the six one-cycle DeepMimic walking clips of pybullet_data (joint angles of
DeepMimic's humanoid, spherical joints as rotation vectors: 28 channels, 30 frames/s).
"""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from motion_primitive_pkg.hmm import LeftToRightHMM

WALK_CLIPS = (
    "humanoid3d_walk.txt",
    "walker/0walk_forward.txt",
    "walker/turn_left0.txt",
    "walker/turn_left1.txt",
    "walker/turn_right0.txt",
    "walker/turn_right1.txt",
)


def deepmimic_joint_angles(clip: str) -> np.ndarray:
    """DeepMimic clip -> (T, 28) joint channels, rad (8 spherical joints as rotation
    vectors, 4 revolute), root excluded."""
    import pybullet_data

    path = Path(pybullet_data.getDataPath()) / "data" / "motions" / clip
    frames = np.array(json.loads(path.read_text())["Frames"], dtype=float)
    cols = []
    for start in (8, 12, 16, 21, 25, 30, 35, 39):  # chest..left shoulder, w,x,y,z
        wxyz = frames[:, start : start + 4]
        cols.append(Rotation.from_quat(wxyz[:, [1, 2, 3, 0]]).as_rotvec())
    cols.append(frames[:, [20, 29, 34, 43]])  # knees and elbows
    return np.concatenate(cols, axis=1)


@pytest.fixture(scope="module")
def walks() -> list[np.ndarray]:
    return [deepmimic_joint_angles(c) for c in WALK_CLIPS]


def known_hmm(m: int = 5, d: int = 2) -> LeftToRightHMM:
    hmm = LeftToRightHMM(n_states=m, covariance_type="diag", min_covar=1e-6)
    hmm.startprob_ = np.eye(m)[0]
    A = np.diag(np.full(m, 0.9)) + np.diag(np.full(m - 1, 0.1), 1)
    A[-1, -1] = 1.0
    hmm.transmat_ = A
    rng = np.random.default_rng(1)
    hmm.means_ = np.cumsum(rng.uniform(0.5, 1.0, (m, d)), axis=0)
    hmm.covars_ = rng.uniform(0.005, 0.02, (m, d))
    return hmm


def test_known_parameters_recovered():
    """Whole motions drawn from a known left-to-right HMM: every node, the last included,
    stays a geometric number of frames (p = 0.1 of leaving), so a sequence ends as the
    chain would leave its last node."""
    truth = known_hmm()
    rng = np.random.default_rng(2)
    seqs, paths = [], []
    for _ in range(40):
        stays = rng.geometric(0.1, size=truth.n_states)
        states = np.repeat(np.arange(truth.n_states), stays)
        noise = rng.standard_normal((len(states), 2)) * np.sqrt(truth.covars_[states])
        seqs.append(truth.means_[states] + noise)
        paths.append(states)
    # Sign and scale of per-sequence log-likelihoods: ln P(X) >= ln P(X, q_true), and not
    # by much (the true path dominates when the nodes are well separated).
    from scipy.stats import norm

    for seq, st in zip(seqs[:5], paths[:5], strict=True):
        path_ll = np.sum(norm.logpdf(seq, truth.means_[st], np.sqrt(truth.covars_[st])))
        path_ll += np.sum(np.log(truth.transmat_[st[:-1], st[1:]]))
        ll = truth.score(seq)
        assert path_ll - 1e-9 * abs(path_ll) <= ll < path_ll + 0.1 * len(seq)
    X = np.concatenate(seqs)
    hmm = LeftToRightHMM(n_states=5, min_covar=1e-6, n_iter=100, tol=1e-6).fit(
        X, [len(s) for s in seqs]
    )
    np.testing.assert_allclose(hmm.means_, truth.means_, atol=0.03)
    np.testing.assert_allclose(hmm.covars_, truth.covars_, rtol=0.25)
    np.testing.assert_allclose(np.diag(hmm.transmat_)[:-1], 0.9, atol=0.03)
    assert hmm.transmat_[-1, -1] == 1.0
    assert hmm.score(X, [len(s) for s in seqs]) >= truth.score(X, [len(s) for s in seqs])


@pytest.mark.parametrize("covariance_type", ["diag", "full"])
def test_log_likelihood_never_decreases_and_structure_survives(walks, covariance_type):
    hmm = LeftToRightHMM(n_states=10, covariance_type=covariance_type, n_iter=30, tol=1e-6)
    hmm.fit(np.concatenate(walks), [len(w) for w in walks])
    hist = np.array(hmm.history_)
    assert len(hist) >= 5
    assert np.all(np.diff(hist) >= -1e-7 * np.abs(hist[1:])), np.diff(hist)
    assert hist[-1] > hist[0] + 1.0  # learning did something
    mask = hmm.transition_mask()
    assert np.all(hmm.transmat_[~mask] == 0.0)
    np.testing.assert_allclose(hmm.transmat_.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(hmm.startprob_, np.eye(10)[0])
    # Per-sequence log-likelihoods: finite, and a demonstration is more likely than the
    # same frames in reverse order.
    for w in walks:
        assert np.isfinite(hmm.score(w))
        assert hmm.score(w) > hmm.score(w[::-1]) + 10.0


def test_covariances_positive_definite_with_one_demonstration(walks):
    """One demonstration collapses the variances: the floor must keep them PD."""
    floor = 1e-3
    for ct in ("diag", "full"):
        hmm = LeftToRightHMM(n_states=10, covariance_type=ct, min_covar=floor, n_iter=20)
        hmm.fit(walks[0])
        var = hmm.covars_ if ct == "diag" else np.linalg.eigvalsh(hmm.covars_)
        assert var.min() >= floor * (1 - 1e-9)
        assert np.isclose(var.min(), floor)  # the floor was needed, not decorative


@pytest.mark.parametrize("covariance_type", ["diag", "full"])
def test_matches_hmmlearn(walks, covariance_type):
    """Same data, same initial parameters: score and one EM step equal hmmlearn's."""
    from hmmlearn.hmm import GaussianHMM

    # Full covariances: 6 channels and 4 nodes keep every covariance well conditioned
    # (hmmlearn has no floor; near-singular ones would make the comparison meaningless).
    walks = walks if covariance_type == "diag" else [w[:, :6] for w in walks]
    X = np.concatenate(walks)
    lengths = [len(w) for w in walks]
    m = 8 if covariance_type == "diag" else 4
    ours = LeftToRightHMM(
        n_states=m, covariance_type=covariance_type, min_covar=1e-12, end_in_last=False
    )
    ours._init_from_segments(walks)
    ref = GaussianHMM(
        n_components=m,
        covariance_type=covariance_type,
        init_params="",
        params="stmc",
        covars_prior=0.0,
        n_iter=1,
        implementation="log",
    )
    ref.startprob_ = ours.startprob_.copy()
    ref.transmat_ = ours.transmat_.copy()
    ref.means_ = ours.means_.copy()
    ref.covars_ = ours.covars_.copy()
    assert ours.score(X, lengths) == pytest.approx(ref.score(X, lengths), rel=1e-10)
    for w in walks:
        np.testing.assert_allclose(ours.predict_proba(w), ref.predict_proba(w), atol=1e-8)
    ours.em_step(X, lengths)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref.fit(X, lengths)
    np.testing.assert_allclose(ours.means_, ref.means_, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(ours.covars_, ref._covars_, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(ours.transmat_, ref.transmat_, atol=1e-10)
    assert ours.score(X, lengths) == pytest.approx(ref.score(X, lengths), rel=1e-10)


def test_scaled_and_log_space_forward_backward_agree(walks):
    hmm = LeftToRightHMM(n_states=10).fit(np.concatenate(walks), [len(w) for w in walks])
    x = walks[2]
    log_b = hmm._log_emission(x)
    fast = hmm._fb_scaled(log_b, want_xi=True)
    slow = hmm._fb_log(log_b, want_xi=True)
    assert fast is not None
    assert fast.log_likelihood == pytest.approx(slow.log_likelihood, rel=1e-12)
    np.testing.assert_allclose(fast.gamma, slow.gamma, atol=1e-9)
    np.testing.assert_allclose(fast.xi_sum, slow.xi_sum, atol=1e-8)


def log_space_forward(hmm: LeftToRightHMM, X: np.ndarray) -> float:
    """ln P(X (, q_T = last) | lambda) by a plain log-space forward pass (scipy's
    logsumexp), independent of the model's own forward-backward."""
    from scipy.special import logsumexp

    log_b = np.stack(
        [norm_logpdf_diag(X, hmm.means_[i], hmm.covars_[i]) for i in range(hmm.n_states)],
        axis=1,
    )
    with np.errstate(divide="ignore"):
        log_a, log_pi = np.log(hmm.transmat_), np.log(hmm.startprob_)
        log_end = np.log(hmm._end_vector())
    la = log_pi + log_b[0]
    for t in range(1, len(X)):
        la = log_b[t] + logsumexp(la[:, None] + log_a, axis=0)
    return float(logsumexp(la + log_end))


def norm_logpdf_diag(X: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
    from scipy.stats import norm

    return np.sum(norm.logpdf(X, mean, np.sqrt(var)), axis=1)


def test_very_unlikely_sequence_scores_as_in_log_space():
    """Issue 11: a frame far from every node's mean (x = -177 against means 10..29, unit
    variances). There node 0's density is the best and node 1's is 788 nats below it, so
    its scaled density underflows to 0 and the paths through node 1 vanish although they
    carry a share of P comparable to the survivors'; every per-step row check passes. The
    scaled pass must notice (its certificate) and the answer equal the log-space one."""
    stay = np.array([0.36, 0.42, 0.87, 1.0])
    hmm = LeftToRightHMM(n_states=4, min_covar=1e-6)
    hmm.startprob_ = np.eye(4)[0]
    hmm.transmat_ = np.diag(stay) + np.diag(1.0 - stay[:-1], 1)
    hmm.means_ = np.array([[9.86], [14.03], [21.95], [29.14]])
    hmm.covars_ = np.ones((4, 1))
    x = np.array(
        [28.03, 21.56, 4.87, 8.52, 24.88, 33.16, 18.04, 6.37, 24.45, -177.06]
        + [16.17, 14.96, 11.21, 17.5]
    )[:, None]
    ref = log_space_forward(hmm, x)
    assert hmm.score(x) == pytest.approx(ref, rel=1e-12, abs=0.0)
    fb = hmm.forward_backward(x, want_xi=True)
    slow = hmm._fb_log(hmm._log_emission(x), want_xi=True)
    np.testing.assert_allclose(fb.gamma, slow.gamma, atol=1e-9)
    np.testing.assert_allclose(fb.xi_sum, slow.xi_sum, atol=1e-8)


def test_real_clip_far_from_the_means_scores_as_in_log_space(walks):
    """The walking primitive scoring walks shifted far from its means (every joint +1 rad,
    and a 3x exaggerated clip): ln P of 1e5..1e6 nats below the clip's own, as in log space;
    the clip itself is scored by the scaled pass (it certifies itself)."""
    hmm = LeftToRightHMM(n_states=10).fit(np.concatenate(walks), [len(w) for w in walks])
    x = walks[2]
    assert hmm._fb_scaled(hmm._log_emission(x), want_xi=False) is not None
    for y in (x, x + 1.0, 3.0 * x):
        assert hmm.score(y) == pytest.approx(log_space_forward(hmm, y), rel=1e-10)
    assert hmm.score(x + 1.0) < hmm.score(x) - 1e5


def test_end_constraint(walks):
    hmm = LeftToRightHMM(n_states=10).fit(np.concatenate(walks), [len(w) for w in walks])
    gamma = hmm.predict_proba(walks[0])
    assert gamma[-1, -1] == pytest.approx(1.0)
    assert gamma[0, 0] == pytest.approx(1.0)
    assert hmm.score(walks[0][:9]) == -np.inf  # 9 frames cannot pass 10 nodes
    free = LeftToRightHMM.from_dict({**hmm.to_dict(), "end_in_last": False})
    assert free.score(walks[0]) >= hmm.score(walks[0])  # P(X) >= P(X, q_T = last)


def test_round_trip_and_sample(walks):
    hmm = LeftToRightHMM(n_states=10, covariance_type="full").fit(
        np.concatenate(walks), [len(w) for w in walks]
    )
    copy = LeftToRightHMM.from_dict(hmm.to_dict())
    assert copy.score(walks[1]) == hmm.score(walks[1])
    X, states = copy.sample(200, random_state=3)
    assert X.shape == (200, 28)
    assert np.all(np.diff(states) >= 0) and np.all(np.diff(states) <= 1)
