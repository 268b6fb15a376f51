"""Tests of the trajectory-level lognormal ensemble and the handwriting model (4.4-4.5, 4.7.2)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from iocgym.agents.lognormal_handwriting import (
    DEFORMITIES,
    LognormalHandwritingModel,
    LognormalTrajectoryEnsemble,
    SyntheticCharacter,
    _block_entropy,
    prepare_character,
    random_partition,
    stroke_jacobian,
)
from iocgym.agents.protocols import TrajectoryLearner
from iocgym.core import lognormal as ln

T = 30


def _two_styles(n_per: int = 8, seed: int = 0):
    """Strokes from two lognormal styles (a left and a right hook) with small parameter noise."""
    rng = np.random.default_rng(seed)
    base = [
        np.array([[1.0, 0.0, -1.6, 0.25, 0.0, 1.5], [0.8, 0.3, -1.5, 0.25, 2.5, 3.0]]),
        np.array([[1.0, 0.0, -1.6, 0.25, 0.0, -1.5], [0.8, 0.3, -1.5, 0.25, -2.5, -3.0]]),
    ]
    t = np.linspace(0.0, 1.0, T)
    X, style = [], []
    for k, P in enumerate(base):
        for _ in range(n_per):
            Q = P.copy()
            Q[:, 0] *= np.exp(0.05 * rng.standard_normal(2))
            Q[:, 4:] += 0.05 * rng.standard_normal((2, 2))
            X.append(ln.position(t, Q, 0.02 * rng.standard_normal(2)))
            style.append(k)
    return np.stack(X), np.array(style), base, t


def test_block_entropy_matches_closed_form():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((50, 4, 2))
    H = _block_entropy(X, 1e-9)
    ref = 0.0
    for t in range(4):
        C = np.cov(X[:, t].T, bias=True)
        ref += 0.5 * np.log(np.linalg.det(2 * np.pi * np.e * C))
    assert H == pytest.approx(ref, rel=1e-6)


def test_random_partition_separates_styles_and_respects_min_leaf():
    X, style, _, _ = _two_styles()
    for seed in range(5):
        leaves = random_partition(X, np.random.default_rng(seed), n_candidates=8, min_samples_leaf=3, reg=1e-4)
        idx = np.sort(np.concatenate(leaves))
        np.testing.assert_array_equal(idx, np.arange(len(X)))  # a partition
        assert min(len(l) for l in leaves) >= 3
        assert all(len(set(style[l])) == 1 for l in leaves)  # no leaf mixes the two styles


def test_stroke_jacobian_matches_finite_differences():
    t = np.linspace(0.0, 1.0, 20)
    P = np.array([[1.0, 0.0, -1.6, 0.25, 0.0, 1.5], [0.8, 0.3, -1.5, 0.3, 2.5, 3.0]])
    theta = np.append(ln.to_internal(P).ravel(), [0.1, 0.2])

    def pos(th):
        p, _ = ln.to_params(th[:-2].reshape(-1, 6))
        return ln.position(t, p, th[-2:]).ravel()

    G = stroke_jacobian(t, theta)
    h = 1e-6
    G_fd = np.stack([(pos(theta + h * e) - pos(theta - h * e)) / (2 * h) for e in np.eye(len(theta))], axis=1)
    np.testing.assert_allclose(G, G_fd, atol=1e-6)


@pytest.mark.parametrize("covariance", ["full", "block"])
def test_leaf_covariance_is_eq_4_15(covariance):
    """chol chol^T equals (G^T Sigma^-1 G + prior)^-1 computed independently from the leaf's members."""
    X, style, _, t = _two_styles()
    ens = LognormalTrajectoryEnsemble(n_estimators=1, covariance=covariance, reg=1e-4, random_state=0).fit(X)
    leaf = ens.leaves_[0]
    D = X[leaf.members] - leaf.mean_traj
    n = len(D)
    tt = np.linspace(0.0, leaf.durations[0], T)
    G = stroke_jacobian(tt, leaf.theta[0])
    if covariance == "block":
        Sinv = np.zeros((2 * T, 2 * T))
        for k in range(T):
            Sinv[2 * k:2 * k + 2, 2 * k:2 * k + 2] = np.linalg.inv(D[:, k].T @ D[:, k] / n + 1e-4 * np.eye(2))
    else:
        F = D.reshape(n, -1)
        Sinv = np.linalg.inv(F.T @ F / n + 1e-4 * np.eye(2 * T))
    K = len(leaf.params[0])
    prior = np.concatenate([np.tile(ens.prior_std[:6], K), [ens.prior_std[6]] * 2])
    A = G.T @ Sinv @ G + np.diag(prior**-2.0)
    np.testing.assert_allclose(leaf.chol[0] @ leaf.chol[0].T, np.linalg.inv(A), rtol=1e-5, atol=1e-10)


def test_ensemble_samples_both_styles_seeded_and_near_data():
    X, style, base, t = _two_styles()
    ens = LognormalTrajectoryEnsemble(n_estimators=4, random_state=0).fit(X)
    assert isinstance(ens, TrajectoryLearner)
    S1, S2 = ens.sample(40, rng=3), ens.sample(40, rng=3)
    np.testing.assert_array_equal(S1, S2)
    assert not np.allclose(S1, ens.sample(40, rng=4))
    assert S1.shape == (40, T, 2)
    # every sample is near one of the styles' mean trajectories, and both styles appear
    means = [X[style == k].mean(0) for k in (0, 1)]
    d = np.stack([np.sqrt(np.mean(np.sum((S1 - m) ** 2, axis=2), axis=1)) for m in means], axis=1)
    spread = max(np.sqrt(np.mean(np.sum((X[style == k] - means[k]) ** 2, axis=2), axis=1)).max() for k in (0, 1))
    assert np.all(d.min(1) <= 3 * spread + 0.02)
    assert set(np.argmin(d, 1)) == {0, 1}
    # the samples vary (full covariance keeps the writers' variability), less than the styles differ
    assert 0.1 * spread < np.std(S1[np.argmin(d, 1) == 0], axis=0).mean()


def test_deformities_increase_deviation():
    X, _, _, _ = _two_styles()
    ens = LognormalTrajectoryEnsemble(n_estimators=2, random_state=0).fit(X)
    plain = ens.sample(30, rng=0, noise_scale=0.0)
    for kind in DEFORMITIES:
        bent = ens.sample(30, rng=0, noise_scale=0.0, deformity=kind, deformity_scale=2.0)
        assert np.mean(np.abs(bent - plain)) > 1e-3, kind
    with pytest.raises(ValueError, match="unknown deformity"):
        ens.sample(2, deformity="wobble")


def test_deformity_rng_keeps_the_base_draws_and_changes_only_the_deformed_coordinates():
    """With deformity_rng, one rng seed gives the same characters plain and deformed: every
    parameter equals the plain draw's except the deformed component's coordinates of its kind
    (proportion: log D, i.e. D scaled; continuity: t0), and a zero strength changes nothing."""
    from iocgym.core import lognormal as ln

    X, _, _, _ = _two_styles()
    ens = LognormalTrajectoryEnsemble(n_estimators=2, random_state=0).fit(X)
    plain = ens.sample_parameters(6, rng=5)
    for kind, column in (("proportion", 0), ("continuity", 1)):
        bent = ens.sample_parameters(6, rng=5, deformity=kind, deformity_scale=2.0, deformity_rng=9)
        assert [k for k, _, _ in bent] == [k for k, _, _ in plain]  # the same leaves
        for (_, p_plain, x_plain), (_, p_bent, x_bent) in zip(plain, bent):
            for a, b, xa, xb in zip(p_plain, p_bent, x_plain, x_bent):
                np.testing.assert_array_equal(xa, xb)
                changed = np.argwhere(~np.isclose(a.reshape(-1, ln.N_PARAMS), b.reshape(-1, ln.N_PARAMS),
                                                  rtol=1e-12, atol=0.0))
                assert len(changed) == 1, (kind, changed)  # one component, one parameter
                assert changed[0][1] == column, kind
        same = ens.sample_parameters(6, rng=5, deformity=kind, deformity_scale=0.0, deformity_rng=9)
        for (_, pa, _), (_, pb, _) in zip(plain, same):
            for a, b in zip(pa, pb):
                np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)
    # without deformity_rng the deformity draws from rng (the earlier stream, kept for reproducibility)
    shared = ens.sample_parameters(6, rng=5, deformity="proportion", deformity_scale=0.0)
    assert not all(np.allclose(a, b) for (_, pa, _), (_, pb, _) in zip(plain, shared) for a, b in zip(pa, pb))


def test_ensemble_bad_input():
    with pytest.raises(ValueError, match="shape"):
        LognormalTrajectoryEnsemble().fit(np.zeros((3, 10, 3)))
    with pytest.raises(ValueError, match="NaN"):
        LognormalTrajectoryEnsemble().fit(np.full((3, 10, 2), np.nan))
    with pytest.raises(ValueError, match="covariance"):
        LognormalTrajectoryEnsemble(covariance="diag").fit(np.zeros((3, 10, 2)))
    with pytest.raises(ValueError, match="not fitted"):
        LognormalTrajectoryEnsemble().sample(2)


def test_time_models():
    stroke = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 1.0], [2.0, 1.0], [3.0, 3.0]])
    s, t = prepare_character([stroke], smooth_sigma=0.0)
    np.testing.assert_allclose(t[0], np.arange(6) * 0.01)
    s, t = prepare_character([stroke], "dedup_constant_rate", smooth_sigma=0.0)
    assert len(s[0]) == 4
    s, t = prepare_character([stroke], lambda x: np.linspace(0, 2, len(x)), smooth_sigma=0.0)
    assert t[0][-1] == 2.0
    with pytest.raises(ValueError, match="time_model"):
        prepare_character([stroke], "wallclock")
    with pytest.raises(ValueError, match="increasing"):
        prepare_character([stroke], lambda x: np.zeros(len(x)))


UJI = Path(os.environ.get("IOCGYM_DATA", "/work/shared/datasets")) / "uji" / "v1"


SMALL = dict(n_estimators=2, n_points=25, random_state=0)


@pytest.fixture(scope="module")
def uji_model():
    if not UJI.is_dir():
        pytest.skip("UJI v1 not available")
    from iocgym.datasets import load_uji

    chars = [c for c in load_uji(1, root=UJI) if c.label in ("a", "t")]
    train = [c for c in chars if c.writer != "w11"]
    return LognormalHandwritingModel(**SMALL).fit(train), chars


def test_handwriting_model_synthesize(uji_model):
    model, chars = uji_model
    assert model.labels_ == ["a", "t"]
    a1 = model.synthesize("a", 6, rng=5)
    a2 = model.synthesize("a", 6, rng=5)
    assert len(a1) == 6 and all(isinstance(c, SyntheticCharacter) for c in a1)
    for c1, c2 in zip(a1, a2):
        for s1, s2 in zip(c1.strokes, c2.strokes):
            np.testing.assert_array_equal(s1, s2)
    ts = model.synthesize("t", 20, rng=1)
    assert {c.n_strokes if hasattr(c, "n_strokes") else len(c.strokes) for c in ts} <= {1, 2, 3}
    for c in ts:
        for s, t, v in zip(c.strokes, c.times, c.velocities()):
            assert s.shape == (len(t), 2) and v.shape == s.shape
            np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-12)  # the pen data's sampling period
            assert np.all(np.isfinite(s))
        ch = c.to_character()
        assert ch.label == "t" and ch.n_strokes == len(c.strokes)
    # synthesized letters sit in the normalized frame, like the prepared training data
    pts = np.concatenate([s for c in a1 for s in c.strokes])
    assert np.abs(pts).max() < 1.5
    two = model.synthesize("t", 4, rng=0, n_strokes=2)
    assert all(len(c.strokes) == 2 for c in two)


def test_handwriting_model_errors_and_protocol(uji_model):
    model, _ = uji_model
    with pytest.raises(ValueError, match="no model for label"):
        model.synthesize("Q", 2)
    with pytest.raises(ValueError, match="synthesize"):
        model.sample(2)
    X, _, _, _ = _two_styles()
    m = LognormalHandwritingModel(n_estimators=2, random_state=0).fit(X)
    assert isinstance(m, TrajectoryLearner)
    assert m.sample(5, rng=0).shape == (5, T, 2)
    with pytest.raises(ValueError, match="Character"):
        LognormalHandwritingModel().fit(["a"])


def test_fitting_labels_apart_equals_joint_fit(uji_model):
    """Groups are seeded by label: a model fitted on "t" alone samples what the joint model samples."""
    model, chars = uji_model
    train = [c for c in chars if c.writer != "w11"]
    t_only = LognormalHandwritingModel(**SMALL).fit(train, labels=["t"])
    for c1, c2 in zip(t_only.synthesize("t", 3, rng=2), model.synthesize("t", 3, rng=2)):
        np.testing.assert_allclose(np.concatenate(c1.strokes), np.concatenate(c2.strokes), atol=1e-7)
    with pytest.raises(ValueError, match="both models"):
        t_only.combine(model)
    a_part = LognormalHandwritingModel(**SMALL)
    a_part.models_ = {k: v for k, v in model.models_.items() if k[0] == "a"}
    a_part.group_counts_ = {k: model.group_counts_[k] for k in a_part.models_}
    assert a_part.combine(t_only).labels_ == ["a", "t"]


def test_time_model_is_validated_for_array_fits():
    X, _, _, _ = _two_styles(n_per=3)
    with pytest.raises(ValueError, match="time_model must be 'constant_rate', 'dedup_constant_rate' or a callable"):
        LognormalHandwritingModel(n_estimators=1, time_model="foo").fit(X)


@pytest.mark.parametrize("bad, match", [
    ({"reg": float("nan")}, "reg must be a finite number > 0"),
    ({"n_estimators": 2.5}, "n_estimators must be an integer >= 1"),
    ({"min_samples_leaf": None}, "min_samples_leaf must be an integer >= 1"),
    ({"n_candidates": -1}, "n_candidates must be an integer >= 1"),
    ({"prior_std": [1.0] * 6 + [float("nan")]}, "prior_std needs 7 positive finite values"),
])
def test_ensemble_settings_give_clear_errors(bad, match):
    X, _, _, _ = _two_styles()
    with pytest.raises(ValueError, match=match):
        LognormalTrajectoryEnsemble(**bad).fit(X)


def test_a_failed_refit_keeps_the_previous_model():
    X, _, _, _ = _two_styles()
    model = LognormalHandwritingModel(n_estimators=1, random_state=0).fit(X)
    models = dict(model.models_)
    with pytest.raises(ValueError, match="non-empty sequence"):
        model.fit([])
    assert model.models_ == models
    assert model.sample(2, rng=0).shape[0] == 2


def test_an_infinite_snr_threshold_means_up_to_max_components():
    X, _, _, _ = _two_styles()
    ens = LognormalTrajectoryEnsemble(n_estimators=1, snr_threshold=float("inf"), max_components=2,
                                      random_state=0).fit(X)
    assert ens.sample(2, rng=0).shape[0] == 2


@pytest.mark.parametrize("bad, match", [
    ({"n_points": "abc"}, "n_points must be an integer >= 3, got 'abc'"),
    ({"n_points": 2}, "n_points must be an integer >= 3"),
    ({"dt": "abc"}, "dt must be a finite number > 0"),
    ({"smooth_sigma": -1.0}, "smooth_sigma must be a finite number >= 0"),
    ({"min_group_size": 0}, "min_group_size must be an integer >= 1"),
    ({"random_state": "abc"}, "random_state must be None, an integer >= 0"),
    ({"n_estimators": "abc"}, "n_estimators must be an integer >= 1"),  # an ensemble setting, checked up front
])
def test_model_settings_are_checked_before_any_work(bad, match):
    """Strings from `--set agent.KEY=...` had surfaced as TypeErrors deep in a fit; a failed fit
    keeps the previous one."""
    X, _, _, _ = _two_styles(n_per=3)
    model = LognormalHandwritingModel(n_estimators=1).fit(X)
    before = model.models_
    model.set_params(**bad)
    with pytest.raises(ValueError, match=match):
        model.fit(X)
    assert model.models_ is before
    LognormalHandwritingModel(n_estimators=1, n_points=40.0).fit(X)  # an integral float is an integer
