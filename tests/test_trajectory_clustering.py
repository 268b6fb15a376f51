"""Tests of the random-trees trajectory clustering (4.4, Alg. 3) and the K-means baseline (Fig. 4.22)."""

import warnings

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from iocgym.agents.trajectory_clustering import KMeansClustering, RandomTreesClustering


def _modes_in_few_dims(rng, n_per=4, T=10, d=6):
    """3 modes that differ only in 2 quiet coordinates; the other coordinates are loud noise."""
    y = np.repeat(np.arange(3), n_per)
    X = rng.normal(0, 0.3, size=(len(y), T, d))
    X[:, :, :2] = rng.normal(0, 0.003, size=(len(y), T, 2)) + np.array([[0, 0], [0.05, 0], [0, 0.05]])[y][:, None]
    return X, y


def test_entropy_trees_find_the_quiet_dimensions():
    rng = np.random.default_rng(0)
    X, y = _modes_in_few_dims(rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rt = RandomTreesClustering(3, n_estimators=100, min_samples_leaf=3, random_state=0).fit(X)
    assert adjusted_rand_score(y, rt.labels_) == pytest.approx(1.0)
    km = KMeansClustering(3, n_init=50, random_state=0).fit(X)  # Euclidean: dominated by the loud coordinates
    assert adjusted_rand_score(y, km.labels_) < 0.5
    A = rt.affinity_
    np.testing.assert_allclose(A, A.T)
    np.testing.assert_allclose(np.diag(A), 1.0)
    assert A.min() >= 0 and A.max() <= 1
    # every leaf keeps at least N_D^min trajectories (Alg. 3)
    for leaves in rt.leaves_:
        assert np.bincount(leaves).min() >= 3


def test_root_split_is_the_brute_force_entropy_optimum():
    # with all coordinates as candidates and N_min = 3 on 8 trajectories only the root splits
    # (children of <= 5 cannot be split again), so the partition must be the argmax of eq. 4.8.
    rng = np.random.default_rng(1)
    F = rng.normal(size=(8, 5))
    floor = 1e-3

    def H(S):
        return 0.5 * len(S) * np.log(F[list(S)].var(axis=0) + floor).sum()

    best, best_gain = None, -np.inf
    for j in range(5):
        order = np.argsort(F[:, j])
        for k in range(3, 6):
            left = frozenset(order[:k].tolist())
            gain = H(range(8)) - H(left) - H(set(range(8)) - left)
            if gain > best_gain:
                best, best_gain = left, gain
    rt = RandomTreesClustering(2, n_estimators=3, n_candidates=5, min_samples_leaf=3, var_floor=floor, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rt.fit(F)
    for leaves in rt.leaves_:
        groups = {frozenset(np.flatnonzero(leaves == v).tolist()) for v in np.unique(leaves)}
        assert best in groups


def test_totally_random_variant_and_errors():
    rng = np.random.default_rng(2)
    X, _ = _modes_in_few_dims(rng)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        rt = RandomTreesClustering(3, n_estimators=50, splitter="random", random_state=0).fit(X)
    assert rt.leaves_.shape == (50, 12) and rt.labels_.shape == (12,)
    with pytest.raises(ValueError, match="n_clusters"):
        RandomTreesClustering(20).fit(X)
    with pytest.raises(ValueError, match="splitter"):
        RandomTreesClustering(splitter="gini").fit(X)
    with pytest.raises(ValueError, match="finite"):
        RandomTreesClustering().fit(np.full((4, 3), np.nan))
    # same seed, same clustering
    a = RandomTreesClustering(3, n_estimators=30, random_state=5).fit(X)
    b = RandomTreesClustering(3, n_estimators=30, random_state=5).fit(X)
    np.testing.assert_array_equal(a.affinity_, b.affinity_)
    np.testing.assert_array_equal(a.labels_, b.labels_)
