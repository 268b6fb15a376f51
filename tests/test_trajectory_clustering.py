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


# --- brute force: realizable splits with tied values, several data sets, the affinity, the baselines ------


def _gain(F, left, floor):
    """Eq. 4.8 with H(D) = |D|/2 sum_j log(var_j(D) + floor) (ML variances, numpy)."""
    def H(S):
        S = sorted(S)
        return 0.5 * len(S) * np.log(F[S].var(axis=0) + floor).sum()

    return H(range(len(F))) - H(left) - H(set(range(len(F))) - set(left))


def _root_splits(F, floor, n_min=3):
    """(best realizable split, best split ignoring ties) over all coordinates and admissible sizes:
    a split is realizable by a threshold varsigma >= eta only if it does not cut between tied values."""
    best_r, best_any = (-np.inf, None), (-np.inf, None)
    for j in range(F.shape[1]):
        order = np.argsort(F[:, j], kind="stable")
        vals = F[order, j]
        for k in range(n_min, len(F) - n_min + 1):
            left = frozenset(order[:k].tolist())
            g = _gain(F, left, floor)
            if g > best_any[0]:
                best_any = (g, left)
            if vals[k] > vals[k - 1] and g > best_r[0]:
                best_r = (g, left)
    return best_r, best_any


def _fit_quiet(F, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return RandomTreesClustering(**kw).fit(F)


def test_root_split_with_tied_values_is_the_best_realizable_threshold():
    # integer-valued coordinates: many ties; the best split overall would cut between equal values,
    # which no threshold realizes, so the tree must take the best realizable one
    F = np.random.default_rng(26).integers(0, 3, size=(8, 4)).astype(float)
    floor = 1e-2
    (g_r, best), (g_any, _) = _root_splits(F, floor)
    assert best is not None and g_any > g_r + 1.0  # the tie-cutting split would win by more than a nat
    rt = _fit_quiet(F, n_clusters=2, n_estimators=3, n_candidates=4, min_samples_leaf=3, var_floor=floor, random_state=0)
    for leaves in rt.leaves_:
        groups = {frozenset(np.flatnonzero(leaves == v).tolist()) for v in np.unique(leaves)}
        assert groups == {best, frozenset(range(8)) - best}
        for g in groups:  # every leaf is an interval of some coordinate: a threshold separates it
            rest = sorted(set(range(8)) - g)
            assert any(F[sorted(g), j].min() > F[rest, j].max() or F[sorted(g), j].max() < F[rest, j].min()
                       for j in range(4))


@pytest.mark.parametrize("seed", range(6))
def test_root_split_is_the_brute_force_optimum_on_several_data_sets(seed):
    rng = np.random.default_rng(100 + seed)
    F = rng.normal(size=(8, 6)) * rng.uniform(0.1, 3.0, 6)
    floor = 1e-2
    (_, best), _ = _root_splits(F, floor)
    rt = _fit_quiet(F, n_clusters=2, n_estimators=2, n_candidates=6, min_samples_leaf=3, var_floor=floor, random_state=seed)
    for leaves in rt.leaves_:
        assert best in {frozenset(np.flatnonzero(leaves == v).tolist()) for v in np.unique(leaves)}


@pytest.mark.parametrize("splitter", ["entropy", "random"])
def test_affinity_is_the_shared_leaf_fraction_and_leaves_keep_n_min(splitter):
    rng = np.random.default_rng(7)
    X, y = _modes_in_few_dims(rng)
    rt = _fit_quiet(X, n_clusters=3, n_estimators=40, splitter=splitter, min_samples_leaf=3, random_state=1)
    L = rt.leaves_
    n = L.shape[1]
    A = np.array([[np.mean([L[m, i] == L[m, j] for m in range(len(L))]) for j in range(n)] for i in range(n)])
    np.testing.assert_allclose(rt.affinity_, A, rtol=0, atol=1e-12)
    off = A[np.triu_indices(n, 1)]
    assert np.any((off > 0) & (off < 1))  # fractions, not a 0/1 pattern a power would leave unchanged
    for leaves in L:
        assert np.bincount(leaves)[np.unique(leaves)].min() >= 3


def test_kmeans_baseline_on_separated_clusters_and_its_inertia():
    rng = np.random.default_rng(8)
    y = np.repeat(np.arange(3), 5)
    X = rng.normal(0, 0.05, (15, 6, 2)) + rng.normal(0, 2.0, (3, 1, 2))[y]
    km = KMeansClustering(3, n_init=20, random_state=0).fit(X)
    assert adjusted_rand_score(y, km.labels_) == pytest.approx(1.0)
    F = X.reshape(15, -1)
    centres = np.stack([F[km.labels_ == k].mean(axis=0) for k in range(3)])
    np.testing.assert_allclose(km.cluster_centers_, centres, atol=1e-10)
    assert km.inertia_ == pytest.approx(sum(np.sum((F[i] - centres[km.labels_[i]]) ** 2) for i in range(15)), rel=1e-9)
