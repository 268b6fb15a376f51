"""Tests of the eq. 4.16 mode filter against a brute-force HMM forward pass and closed forms."""

import itertools

import numpy as np
import pytest

from iocgym.agents.mode_filter import THESIS_MAIL_TRANSITION, ModeFilter, mode_costs


def _brute_force_posterior(T, z0, costs):
    """p(z_n | x_1..n) by enumerating every mode path z_0..z_n (no recursion)."""
    n, m = costs.shape
    post = np.zeros(m)
    for path in itertools.product(range(m), repeat=n + 1):
        p = z0[path[0]]
        for t in range(n):
            p *= T[path[t], path[t + 1]] * np.exp(-costs[t, path[t + 1]])
        post[path[-1]] += p
    return post / post.sum()


def _random_stochastic(rng, m):
    T = rng.random((m, m)) ** 2
    return T / T.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("seed", range(6))
def test_equals_brute_force_hmm_forward_pass(seed):
    rng = np.random.default_rng(seed)
    m, n = int(rng.integers(2, 4)), int(rng.integers(2, 6))
    T = _random_stochastic(rng, m)
    z0 = rng.dirichlet(np.ones(m))
    costs = rng.uniform(0, 3, size=(n, m))
    f = ModeFilter(T, initial_belief=z0)
    beliefs = f.filter(costs)
    for k in range(1, n + 1):
        np.testing.assert_allclose(beliefs[k - 1], _brute_force_posterior(T, z0, costs[:k]), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(f.belief_, beliefs[-1])


def test_asymmetric_transition_convention():
    # T[i, j] = P(j | i): from mode 0 we surely go to mode 1
    T = np.array([[0.0, 1.0], [0.5, 0.5]])
    f = ModeFilter(T, initial_belief=[1.0, 0.0])
    np.testing.assert_allclose(f.update(np.zeros(2)), [0.0, 1.0], atol=1e-15)


def test_log_space_finite_for_large_costs():
    f = ModeFilter("thesis", initial_belief=[0.2, 0.5, 0.3])
    rng = np.random.default_rng(0)
    for _ in range(200):
        b = f.update(rng.uniform(9e3, 1e4, size=3))
        assert np.all(np.isfinite(b)) and abs(b.sum() - 1) < 1e-12
    # closed form: uniform T, costs 1e4 and 1e4 + 1 -> belief (e, 1) / (1 + e)
    u = ModeFilter("uniform", n_modes=2)
    np.testing.assert_allclose(u.update([1e4, 1e4 + 1.0]), [np.e / (1 + np.e), 1 / (1 + np.e)], rtol=1e-12)
    # a naive exp(-J) would give 0/0 here
    with np.errstate(all="ignore"):
        assert np.isnan(np.exp(-np.array([1e4, 1e4])) / np.exp(-np.array([1e4, 1e4])).sum()).all()


def test_uniform_is_instantaneous_evidence():
    rng = np.random.default_rng(1)
    f = ModeFilter("uniform", n_modes=4, initial_belief=[0.97, 0.01, 0.01, 0.01])
    for _ in range(20):
        c = rng.normal(0, 5, size=4)
        b = f.update(c)
        np.testing.assert_allclose(b, np.exp(-c) / np.exp(-c).sum(), rtol=1e-10)
        assert f.mode_ == int(np.argmin(c))


def test_identity_never_switches():
    rng = np.random.default_rng(2)
    f = ModeFilter("identity", n_modes=3, initial_belief=[0.0, 1.0, 0.0])
    for _ in range(100):
        c = rng.uniform(0, 1e4, size=3)
        c[1] += 5e3  # strong evidence against the current mode
        f.update(c)
        assert f.mode_ == 1
    np.testing.assert_allclose(f.belief_, [0.0, 1.0, 0.0])


def test_thesis_transition_blocks_mode_zero():
    f = ModeFilter("thesis", initial_belief=[0.0, 1.0, 0.0])
    f.update([0.0, 50.0, 50.0])  # mode 0 unreachable from mode 1 under T
    assert f.belief_[0] == 0.0
    np.testing.assert_allclose(THESIS_MAIL_TRANSITION.sum(axis=1), 1.0)


def test_mode_costs_soft_min():
    J = np.array([[1.0, 2.0, 5.0, 1e4]])
    groups = np.array([0, 0, 1, 1])
    out = mode_costs(J, groups)
    np.testing.assert_allclose(out[0, 0], -np.log(0.5 * np.exp(-1.0) + 0.5 * np.exp(-2.0)))
    np.testing.assert_allclose(out[0, 1], 5.0 + np.log(2.0) - np.log1p(np.exp(-(1e4 - 5.0))))
    w = np.array([1.0, 3.0, 1.0, 1.0])
    np.testing.assert_allclose(mode_costs(J, groups, w)[0, 0], -np.log(0.25 * np.exp(-1.0) + 0.75 * np.exp(-2.0)))


def test_fit_hard_counts():
    # two sequences whose instantaneous modes are known: 0 0 1 1 and 1 1 1 0
    def seq(modes):
        c = np.full((len(modes), 2), 5.0)
        c[np.arange(len(modes)), modes] = 0.0
        return c

    f = ModeFilter(counting="hard", pseudo_count=0.0).fit([seq([0, 0, 1, 1]), seq([1, 1, 1, 0])])
    # transitions: 0->0, 0->1, 1->1 | 1->1, 1->1, 1->0  => rows [1, 1] / 2 and [1, 3] / 4
    np.testing.assert_allclose(f.transition_, [[0.5, 0.5], [0.25, 0.75]])


def test_fit_soft_counts_match_brute_force():
    rng = np.random.default_rng(3)
    T = _random_stochastic(rng, 2)
    costs = rng.uniform(0, 2, size=(4, 2))
    f = ModeFilter(T, counting="soft", pseudo_count=0.0)
    # brute-force expected counts: sum over paths of p(path | x) * #(i -> j)
    n, m = costs.shape
    z0 = np.full(m, 0.5)
    counts, total = np.zeros((m, m)), 0.0
    for path in itertools.product(range(m), repeat=n):
        p = z0[path[0]] * np.exp(-costs[0, path[0]])
        for t in range(1, n):
            p *= T[path[t - 1], path[t]] * np.exp(-costs[t, path[t]])
        total += p
        for t in range(1, n):
            counts[path[t - 1], path[t]] += p
    counts /= total
    f.fit([costs])
    np.testing.assert_allclose(f.transition_, counts / counts.sum(axis=1, keepdims=True), rtol=1e-10)


def test_bad_input():
    # the parameters are checked when first used (reset / update / filter / fit), not by the constructor
    with pytest.raises(ValueError, match="row-stochastic"):
        ModeFilter(np.array([[0.5, 0.4], [0.5, 0.5]])).reset()
    with pytest.raises(ValueError, match="n_modes"):
        ModeFilter("uniform", n_modes=0).update([0.0])
    with pytest.raises(ValueError, match="transition must be"):
        ModeFilter("bogus", n_modes=2).filter(np.zeros((1, 2)))
    f = ModeFilter("uniform", n_modes=2)
    with pytest.raises(ValueError, match="NaN"):
        f.update([np.nan, 0.0])
    with pytest.raises(ValueError, match="end in the 2 modes"):
        f.update([0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="zero posterior"):
        f.update([np.inf, np.inf])
    with pytest.raises(ValueError, match="not set"):
        ModeFilter("uniform").update([0.0, 1.0])


def test_parameters_are_revalidated_when_used():
    # filter and fit re-check (update, the real-time per-step call, does not)
    c = np.array([[0.0, 1.0], [1.0, 0.0]])
    f = ModeFilter("uniform", n_modes=2)
    f.evidence_scale = -5.0
    with pytest.raises(ValueError, match="evidence_scale must be positive"):
        f.filter(c)
    f = ModeFilter("uniform", n_modes=2)
    f.transition = "foo"
    with pytest.raises(ValueError, match="transition must be 'uniform', 'identity', 'thesis'"):
        f.filter(c)
    seqs = [np.array([[0.0, 1.0], [0.0, 1.0], [1.0, 0.0]])]
    with pytest.raises(ValueError, match="transition must be 'uniform', 'identity', 'thesis'"):
        ModeFilter("foo").fit(seqs)
    with pytest.raises(ValueError, match="counting must be"):
        ModeFilter(counting="x").fit(seqs)
    with pytest.raises(ValueError, match="cost_sequences have 2 modes but n_modes = 3"):
        ModeFilter(n_modes=3).fit(seqs)
    assert ModeFilter(n_modes=2).fit(seqs).n_modes_ == 2


@pytest.mark.parametrize("k", [2, 5])
def test_transition_steps_is_the_k_th_root_of_the_thesis_transition(k):
    """transition_steps=k: the per-update matrix S satisfies S^k = T (numpy matrix_power)."""
    f = ModeFilter("thesis", transition_steps=k).reset()
    np.testing.assert_allclose(np.linalg.matrix_power(f.step_transition_, k), THESIS_MAIL_TRANSITION, atol=1e-10)
    np.testing.assert_allclose(f.transition_, THESIS_MAIL_TRANSITION)


def test_transition_steps_of_an_embeddable_chain_is_expm_of_q_over_k():
    """T = expm(Q) for a generator Q: the per-update matrix is expm(Q / k) (scipy), and k updates
    (k - 1 without evidence, then the costs) equal one brute-force HMM step with T."""
    from scipy.linalg import expm

    Q = np.array([[-0.6, 0.4, 0.2], [0.1, -0.3, 0.2], [0.5, 0.25, -0.75]])
    T, k = expm(Q), 4
    f = ModeFilter(T, transition_steps=k, initial_belief=[0.2, 0.5, 0.3])
    f.reset()
    np.testing.assert_allclose(f.step_transition_, expm(Q / k), atol=1e-10)
    costs = np.array([0.7, 0.1, 1.3])
    for _ in range(k - 1):
        f.update(np.zeros(3))
    got = f.update(costs)
    np.testing.assert_allclose(got, _brute_force_posterior(T, np.array([0.2, 0.5, 0.3]), costs[None]), atol=1e-10)


def test_mode_costs_one_state_is_the_per_mode_weighted_soft_min():
    """Eq. 4.9 per mode, J_i = -log sum_{k in i} (w_k / sum_{k in i} w_k) e^{-J_k}, +inf for an empty
    mode, with unsorted groups of unequal sizes; the 1-D path equals the batched one (1e-12)."""
    rng = np.random.default_rng(0)
    groups = np.array([3, 0, 3, 1, 0, 3, 0, 3])  # mode 2 and mode 4 have no models
    w = rng.uniform(0.2, 3.0, groups.size)
    J = rng.uniform(-1.0, 4.0, groups.size)
    expected = np.full(5, np.inf)
    for i in (0, 1, 3):
        k = groups == i
        expected[i] = -np.log(np.sum(w[k] / w[k].sum() * np.exp(-J[k])))
    got = mode_costs(J, groups, w, n_modes=5)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    np.testing.assert_allclose(got, mode_costs(J[None], groups, w, n_modes=5)[0], rtol=1e-12)
    order = np.argsort(groups, kind="stable")  # sorted groups (the segment-reduction branch), every mode present
    g, ws, Js = groups[order], w[order], J[order]
    g = np.searchsorted(np.unique(g), g)
    np.testing.assert_allclose(mode_costs(Js, g, ws), expected[[0, 1, 3]], rtol=1e-12)
    np.testing.assert_allclose(mode_costs(Js, g, ws), mode_costs(Js[None], g, ws)[0], rtol=1e-12)


def test_mode_costs_one_state_stay_finite_for_costs_far_apart():
    """Costs 1e3 apart within a mode (e^{-1000} underflows): the soft min of each mode equals scipy's
    logsumexp(-J, b=w / sum w), for sorted and unsorted groups."""
    from scipy.special import logsumexp

    J = np.array([0.5, 1000.0, 3.0, 900.0, 2.0, 1200.0])
    w = np.array([1.0, 2.0, 0.5, 1.5, 3.0, 1.0])
    for groups in (np.array([0, 0, 1, 1, 2, 2]), np.array([2, 0, 1, 0, 2, 1])):
        expected = [-logsumexp(-J[groups == i], b=w[groups == i] / w[groups == i].sum()) for i in range(3)]
        np.testing.assert_allclose(mode_costs(J, groups, w), expected, rtol=1e-12)
