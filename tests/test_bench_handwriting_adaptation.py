"""Style adaptation (thesis 4.6, 4.7.3.1, Fig. 4.18): the trajectory style ensemble, the adaptive
writer, and the quick ``handwriting-adaptation`` benchmark."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from iocgym.agents.style_adaptation import StyleAdaptationPolicy, TrajectoryStyleEnsemble, leaky_transition


def _two_styles(n_per: int = 6, h: int = 41, seed: int = 0) -> np.ndarray:
    """Two styles sharing a prefix: right along y = 0 until phase 0.5, then up (A) or down (B)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, h)
    x = np.minimum(s, 0.5) * 0.1
    y = np.maximum(s - 0.5, 0.0) * 0.1
    out = []
    for sign in (1.0, -1.0):
        for _ in range(n_per):
            base = np.stack([x, sign * y], axis=1)
            out.append(base + rng.normal(0.0, 1e-3, size=base.shape))
    return np.array(out)


def test_leaky_transition_closed_form():
    w = np.array([1.0, 2.0, 7.0])
    T = leaky_transition(w, 0.1)
    wn = w / w.sum()
    for i in range(3):
        for j in range(3):
            assert T[i, j] == pytest.approx(0.9 * (i == j) + 0.1 * wn[j])
    assert np.allclose(leaky_transition(w, 0.0), np.eye(3))
    assert np.allclose(leaky_transition(w, 1.0), np.tile(wn, (3, 1)))
    with pytest.raises(ValueError, match="switch_prob"):
        leaky_transition(w, 1.5)


def test_ensemble_moments_and_weights_brute_force():
    X = _two_styles()
    n, h, d = X.shape
    ens = TrajectoryStyleEnsemble(n_estimators=7, min_samples_leaf=3, smooth=0, reg_covar=1e-7, random_state=1).fit(X)
    assert ens.n_models_ <= ens.n_leaves_total_ <= 7 * (n // 3)
    assert len({m.tobytes() for m in ens.members_}) == ens.n_models_  # identical leaves merged
    for k in range(ens.n_models_):
        D = X[ens.members_[k]]
        assert len(D) >= 3
        assert np.allclose(ens.means_[k], D.mean(axis=0))
        for t in (0, h // 2, h - 1):
            assert np.allclose(ens.covariances_[k, t], np.cov(D[:, t].T, bias=True) + 1e-7 * np.eye(d))
    # w_k = (trees containing leaf k) |D_k| / (N M): the multiplicities are integers summing to the leaves
    mult = ens.weights_ * n * 7 / ens.members_.sum(axis=1)
    assert np.allclose(mult, np.round(mult)) and int(np.round(mult).sum()) == ens.n_leaves_total_
    with pytest.raises(ValueError, match="max_models"):
        TrajectoryStyleEnsemble(n_estimators=100, min_samples_leaf=2, max_models=240).fit(X)


def test_local_costs_match_gaussian_log_density():
    X = _two_styles()
    ens = TrajectoryStyleEnsemble(n_estimators=3, min_samples_leaf=3, random_state=0).fit(X)
    rng = np.random.default_rng(3)
    x, t, se = rng.normal(0.0, 0.02, 2), 25, 4e-3
    J = ens.local_costs(x, t, evidence_noise=se)
    Jq = ens.local_costs(x, t, evidence_noise=se, evidence="quadratic")
    for k in range(ens.n_models_):
        S = ens.covariances_[k, t] + se**2 * np.eye(2)
        assert J[k] == pytest.approx(-multivariate_normal(ens.means_[k, t], S).logpdf(x), rel=1e-9)
        dlt = x - ens.means_[k, t]
        assert Jq[k] == pytest.approx(0.5 * dlt @ np.linalg.inv(S) @ dlt, rel=1e-9)
    # timing tolerance: soft minimum (uniform weights) over the window, by brute force
    Jw = ens.local_costs(x, t, evidence_noise=se, phase_window=2)
    each = np.stack([ens.local_costs(x, s, evidence_noise=se) for s in range(t - 2, t + 3)])
    assert np.allclose(Jw, -np.log(np.mean(np.exp(-each), axis=0)))
    with pytest.raises(ValueError, match="phase index"):
        ens.local_costs(x, ens.horizon_)


def _write(policy: StyleAdaptationPolicy, push_at: int | None = None, push: np.ndarray | None = None,
           steps: int = 8) -> np.ndarray:
    """A kinematic pen at the reference plus an offset: a push adds ``push`` to the offset for
    ``steps`` steps from phase index ``push_at``; afterwards the offset halves every step (the
    impedance pulls the pen back to whatever reference is followed)."""
    h = policy.ensemble.horizon_
    x = policy.ensemble.means_[policy.mode_, 0].copy()
    off = np.zeros(2)
    path = [x.copy()]
    for i in range(h - 1):
        obs = np.zeros(22)
        obs[14:16], obs[21] = x, i / (h - 1)
        ref = np.asarray(policy.act(obs), dtype=np.float64)
        if push_at is not None and push_at <= i < push_at + steps:
            off = off + push
        else:
            off = 0.5 * off
        x = ref + off
        path.append(x.copy())
    return np.array(path)


def test_policy_adapts_to_a_push_and_fixed_mode_never_switches():
    X = _two_styles()
    ens = TrajectoryStyleEnsemble(n_estimators=5, min_samples_leaf=3, random_state=0).fit(X)
    up = ens.means_[:, -1, 1] > 0  # models of style A end above the line
    assert up.any() and (~up).any()
    k0 = int(np.flatnonzero(up)[0])
    enc = lambda x_ref, K, fn, kn: np.asarray(x_ref)  # noqa: E731  (the "action" is the reference)
    adaptive = StyleAdaptationPolicy(ens, transition="leaky", switch_prob=1e-2, evidence_noise=2e-3,
                                     evidence="quadratic", encoder=enc)
    fixed = StyleAdaptationPolicy(ens, transition="identity", evidence_noise=2e-3, evidence="quadratic", encoder=enc)
    h = ens.horizon_
    for pol in (adaptive, fixed):  # unpushed: both keep the plan
        pol.reset(k0)
        path = _write(pol)
        assert set(pol.mode_history_) <= set(np.flatnonzero(up))
        assert path[-1, 1] > 0.03
    push = np.array([0.0, -4e-3])  # after the branching point, pushed towards style B
    adaptive.reset(k0)
    _write(adaptive, push_at=h // 2 + 2, push=push)
    assert not up[adaptive.mode_history_[-1]]  # follows style B
    fixed.reset(k0)
    _write(fixed, push_at=h // 2 + 2, push=push)
    assert set(fixed.mode_history_) == {k0}  # identity T never leaves its mode


def test_policy_belief_update_is_eq_4_16():
    X = _two_styles()
    ens = TrajectoryStyleEnsemble(n_estimators=4, min_samples_leaf=3, random_state=2).fit(X)
    pol = StyleAdaptationPolicy(ens, transition="leaky", switch_prob=0.05, evidence_scale=0.7, evidence_noise=3e-3,
                                evidence="density")
    z0 = np.random.default_rng(0).dirichlet(np.ones(ens.n_models_))
    pol.reset(belief=z0)
    x, phase = np.array([0.04, 0.01]), 0.6
    z = pol.observe(x, phase)
    T = leaky_transition(ens.weights_, 0.05)
    J = ens.local_costs(x, int(round(phase * (ens.horizon_ - 1))), 3e-3)
    ref = (T.T @ z0) * np.exp(-0.7 * J)
    assert np.allclose(z, ref / ref.sum())
    uni = StyleAdaptationPolicy(ens, transition="uniform", evidence_noise=3e-3, evidence="density").reset(belief=z0)
    zu = uni.observe(x, phase)
    assert np.allclose(zu, np.exp(-(J - J.min())) / np.exp(-(J - J.min())).sum())  # eq. 4.10: evidence only
    with pytest.raises(ValueError, match="transition"):
        StyleAdaptationPolicy(ens, transition="sticky").reset()  # checked by reset, not the constructor
    with pytest.raises(ValueError, match="encoder"):
        pol.act(np.zeros(22))


def test_board_demo_matches_env_target(uji_v1_dir):
    from iocgym.benchmarks.handwriting_adaptation import arc_resample, board_demo, path_distance
    from iocgym.datasets import load_uji
    from iocgym.envs.letters import letter_path

    first = sorted(load_uji(1, root=uji_v1_dir, labels=["D"]), key=lambda c: (c.writer, c.session))[0]
    assert np.allclose(board_demo(first.strokes, 0.12, 301), letter_path("D", "uji", 0.12, 301), atol=1e-12)
    a = np.stack([np.linspace(0, 1, 50), np.zeros(50)], axis=1)
    assert path_distance(a, a[::7]) == pytest.approx(0.0, abs=1e-12)  # same path, other sampling
    assert path_distance(a, a + [0.0, 0.01]) == pytest.approx(0.01)
    assert np.allclose(np.linalg.norm(np.diff(arc_resample(a ** [2, 1], 11), axis=0), axis=1), 0.1)


def test_handwriting_adaptation_quick(tmp_path, uji_v1_dir):
    from iocgym.benchmarks import get_benchmark
    from iocgym.benchmarks.common import BenchmarkConfig

    mod = get_benchmark("handwriting-adaptation")
    res = mod.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False))
    rows = {(r["push"], r["policy"]): r for r in res.rows}
    assert len(res.rows) == 6  # (no push, one push) x (adaptive, fixed, instantaneous)
    assert rows[("none", "adaptive")]["switches"] == 0 and rows[("none", "fixed")]["switches"] == 0
    assert rows[("toward", "fixed")]["switches"] == 0
    assert rows[("toward", "fixed")]["style after"] == rows[("toward", "fixed")]["style before"]
    assert rows[("none", "adaptive")]["d plan (mm)"] < 5.0  # it writes its plan when nobody pushes
    for r in res.rows:
        assert 0.0 <= r["P(D)"] <= 1.0 and r["peak force (N)"] >= r["mean force (N)"] >= 0.0
    assert any("leave-one-writer-out accuracy" in n for n in res.notes)
    for name in ("table.md", "table.csv", "fig_4_18_adaptation.png", "mode_weights.png", "letters.png"):
        assert (tmp_path / name).exists(), name
