"""Independent truth for the trajectory-level lognormal ensemble (thesis 4.4-4.5, eq. 4.8-4.9, 4.15) and
the handwriting model's sampling: a brute-force root split of Alg. 3 by eq. 4.8 with the entropy written
from numpy's covariance, the leaf weights of eq. 4.9, the sampler's distribution against the leaf's
Gaussian (whitened draws ~ N(0, I)), the structure of the Fig. 4.16 deformities in parameter space, and
the stroke-count / leaf frequencies of the samples (binomial tolerances)."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.agents.lognormal_handwriting import (
    DEFAULT_DEFORMITY_STD,
    LognormalHandwritingModel,
    LognormalTrajectoryEnsemble,
    random_partition,
)
from iocgym.core import lognormal as ln
from iocgym.datasets import Character

T = 30
HOOKS = [
    np.array([[1.0, 0.0, -1.6, 0.25, 0.0, 1.5], [0.8, 0.3, -1.5, 0.25, 2.5, 3.0]]),
    np.array([[1.0, 0.0, -1.6, 0.25, 0.0, -1.5], [0.8, 0.3, -1.5, 0.25, -2.5, -3.0]]),
]


def _styles(counts, seed=0, t=None):
    """Strokes of the lognormal styles HOOKS[k] (counts[k] each) with small parameter noise."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T) if t is None else t
    X, style = [], []
    for k, n in enumerate(counts):
        for _ in range(n):
            Q = HOOKS[k].copy()
            Q[:, 0] *= np.exp(0.05 * rng.standard_normal(2))
            Q[:, 4:] += 0.05 * rng.standard_normal((2, 2))
            X.append(ln.position(t, Q, 0.02 * rng.standard_normal(2)))
            style.append(k)
    return np.stack(X), np.array(style)


def _internal(params, x0):
    """The sampler's coordinates [log D, t0, mu, logit sigma, theta_s, theta_e] per component, then x0."""
    return np.append(ln.to_internal(params).ravel(), x0)


def _entropy(X, reg):
    """Eq. 4.8's H: sum over time of 1/2 log det(2 pi e C_t), C_t the ML 2x2 covariance (+ reg I)."""
    return sum(0.5 * np.log(np.linalg.det(2 * np.pi * np.e * (np.cov(X[:, t].T, bias=True) + reg * np.eye(2))))
               for t in range(X.shape[1]))


def test_root_split_is_the_brute_force_information_gain_optimum():
    """8 trajectories, N_min = 3, every feature a candidate: only the root can split (children of <= 5
    < 2 N_min), so the partition must be the admissible split maximizing H(D) - sum |D_s| / |D| H(D_s)."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 6)
    X = np.stack([ln.position(t, HOOKS[0], np.zeros(2)) for _ in range(8)]) + rng.normal(0, 0.05, (8, 6, 2))
    X[:, :, 0] *= rng.uniform(0.5, 1.5, (8, 1))
    reg = 1e-4
    flat = X.reshape(8, -1)
    H = _entropy(X, reg)
    best, best_gain = None, 0.0
    for f in range(flat.shape[1]):
        order = np.argsort(flat[:, f], kind="stable")
        for c in range(3, 6):
            L, R = order[:c], order[c:]
            gain = H - (len(L) * _entropy(X[L], reg) + len(R) * _entropy(X[R], reg)) / 8
            if gain > best_gain:
                best, best_gain = {frozenset(L.tolist()), frozenset(R.tolist())}, gain
    assert best is not None  # a positive-gain split exists
    for seed in range(3):
        leaves = random_partition(X, np.random.default_rng(seed), n_candidates=flat.shape[1], min_samples_leaf=3, reg=reg)
        assert {frozenset(l.tolist()) for l in leaves} == best


def test_leaf_weights_are_eq_4_9_and_leaves_are_drawn_by_weight():
    """w = |D_k| / (|D| M) over all leaves of the M partitions (sums to 1), and a sample's leaf is drawn
    with probability w (frequencies within 4 binomial standard errors)."""
    X, _ = _styles((9, 5))
    ens = LognormalTrajectoryEnsemble(n_estimators=3, min_samples_leaf=3, random_state=0).fit(X)
    sizes = np.array([len(leaf.members) for leaf in ens.leaves_])
    assert sum(len(p) for p in ens.partitions_) == len(ens.leaves_)
    for part in ens.partitions_:
        np.testing.assert_array_equal(np.sort(np.concatenate(part)), np.arange(14))
    w = sizes / (14 * 3)
    np.testing.assert_allclose(ens.weights_, w, rtol=1e-12)
    assert ens.weights_.sum() == pytest.approx(1.0)
    assert len(set(sizes.tolist())) > 1  # unequal leaves, so uniform drawing would differ
    n = 4000
    k = np.array([d[0] for d in ens.sample_parameters(n, rng=1, noise_scale=0.0)])
    freq = np.bincount(k, minlength=len(w)) / n
    assert np.all(np.abs(freq - w) < 4 * np.sqrt(w * (1 - w) / n) + 1e-12)


def test_draws_follow_the_leafs_gaussian_scaled_by_noise_scale():
    """One leaf (8 trajectories, N_min = 5): the internal coordinates of the draws are
    theta + s L eps with L L^T = Sigma_hat (eq. 4.15): whitened by L and s they are N(0, I)."""
    X, _ = _styles((8,))
    ens = LognormalTrajectoryEnsemble(n_estimators=1, min_samples_leaf=5, max_deviation=None, random_state=0).fit(X)
    assert len(ens.leaves_) == 1
    leaf = ens.leaves_[0]
    s, n = 0.5, 3000
    th = np.stack([_internal(p[0], x0[0]) for _, p, x0 in ens.sample_parameters(n, rng=2, noise_scale=s)])
    U = np.linalg.solve(leaf.chol[0], (th - leaf.theta[0]).T).T / s
    assert np.abs(U.mean(axis=0)).max() < 5 / np.sqrt(n)
    C = np.cov(U.T)
    assert np.abs(C - np.eye(len(C))).max() < 0.15, np.abs(C - np.eye(len(C))).max()


@pytest.mark.parametrize("kind", ["proportion", "alignment", "curvature", "continuity"])
def test_deformities_move_only_their_parameters(kind):
    """Fig. 4.16 in parameter space, on the leaf's mean (noise_scale = 0), component 0: "proportion" adds
    e to log D; "alignment" the same e to both angles (a rotation: theta_e - theta_s kept); "curvature"
    -e/2, +e/2 to theta_s, theta_e (theta_s + theta_e kept, theta_e - theta_s changed by e); "continuity"
    e to t0. e ~ N(0, (scale * DEFAULT_DEFORMITY_STD[kind])^2)."""
    X, _ = _styles((8,))
    ens = LognormalTrajectoryEnsemble(n_estimators=1, min_samples_leaf=5, random_state=0).fit(X)
    leaf = ens.leaves_[0]
    K = len(leaf.params[0])
    base = leaf.theta[0][:-2].reshape(K, 6)
    n, scale = 400, 1.5
    draws = ens.sample_parameters(n, rng=3, deformity=kind, components=[0], deformity_scale=scale, noise_scale=0.0)
    D = np.stack([ln.to_internal(p[0]) - base for _, p, _ in draws])  # (n, K, 6)
    for _, _, x0 in draws:
        np.testing.assert_allclose(x0[0], leaf.theta[0][-2:], atol=1e-12)
    moved = {"proportion": [0], "alignment": [4, 5], "curvature": [4, 5], "continuity": [1]}[kind]
    rest = np.ones((K, 6), bool)
    rest[0, moved] = False
    assert np.abs(D[:, rest]).max() < 1e-9
    if kind == "alignment":
        np.testing.assert_allclose(D[:, 0, 4], D[:, 0, 5], atol=1e-9)
        e = D[:, 0, 4]
    elif kind == "curvature":
        np.testing.assert_allclose(D[:, 0, 4], -D[:, 0, 5], atol=1e-9)
        e = D[:, 0, 5] - D[:, 0, 4]
    else:
        e = D[:, 0, moved[0]]
    sd = scale * DEFAULT_DEFORMITY_STD[kind]
    assert abs(e.std() / sd - 1) < 0.15 and abs(e.mean()) < 4 * sd / np.sqrt(n)


def test_draws_stay_within_max_deviation_or_fall_back_to_the_mean():
    """A draw's stroke is at most max_deviation x max(spread, 0.02) (RMS) from the leaf's mean stroke,
    spread the farthest member's RMS distance (computed here from the members), else it is the mean."""
    X, _ = _styles((8,))
    ens = LognormalTrajectoryEnsemble(n_estimators=1, min_samples_leaf=5, max_deviation=0.7, max_redraws=3,
                                      random_state=0).fit(X)
    leaf = ens.leaves_[0]
    spread = np.sqrt(np.mean(np.sum((X[leaf.members] - leaf.mean_traj) ** 2, axis=2), axis=1)).max()
    limit = 0.7 * max(spread, 0.02)
    t = np.linspace(0.0, leaf.durations[0], T)
    n_mean = 0
    for _, p, x0 in ens.sample_parameters(200, rng=4, noise_scale=3.0):
        if np.allclose(_internal(p[0], x0[0]), leaf.theta[0], rtol=0, atol=1e-9):
            n_mean += 1
            continue
        rms = np.sqrt(np.mean(np.sum((ln.position(t, p[0], x0[0]) - leaf.mean_traj) ** 2, axis=1)))
        assert rms <= limit + 1e-12
    assert n_mean < 200  # some draws were accepted, so the limit was exercised


def test_synthesize_draws_stroke_counts_in_proportion_to_the_training_groups():
    """A label written with 1 stroke 6 times and with 2 strokes 3 times: 2/3 of the synthesized
    characters have one stroke (within 4 binomial standard errors)."""
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 1.0, 40)
    chars = []
    for i in range(9):
        Q = HOOKS[0].copy()
        Q[:, 0] *= np.exp(0.05 * rng.standard_normal(2))
        s1 = ln.position(t, Q, np.zeros(2))
        strokes = [s1] if i < 6 else [s1, ln.position(t, HOOKS[1], np.array([1.0, 0.0]))]
        chars.append(Character("x", f"w{i}", 1, strokes))
    model = LognormalHandwritingModel(n_estimators=1, n_points=20, min_samples_leaf=2, random_state=0).fit(chars)
    assert model.group_counts_ == {("x", 1): 6, ("x", 2): 3}
    n = 900
    one = np.mean([len(c.strokes) == 1 for c in model.synthesize("x", n, rng=6, noise_scale=0.0)])
    assert abs(one - 2 / 3) < 4 * np.sqrt(2 / 9 / n)
