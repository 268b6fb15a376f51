"""Tests of AdaptiveModePolicy (4.6, 4.7.3.2) against closed forms, brute-force optimization and
simple synthetic two-mode tasks (no simulator)."""

import numpy as np
import pytest
from scipy.optimize import minimize

from iocgym.agents.adaptive_mode_policy import AdaptiveModePolicy
from iocgym.core.frames import to_frames, yaw_frames


def _frames(rng, n):
    pos = np.column_stack([rng.uniform(-0.3, 0.3, size=(n * 2, 2)), np.zeros(n * 2)]).reshape(n, 2, 3)
    return yaw_frames(pos, rng.uniform(-0.5, 0.5, size=(n, 2)))


def _two_mode_demos(rng, n_per_mode=4, h=40):
    """Mode 0 goes from frame 0 to frame 1 along +y of frame 0 first; mode 1 along -y first."""
    frames = _frames(rng, 2 * n_per_mode)
    s = np.linspace(0, 1, h)
    pos, lab = [], []
    for i in range(2 * n_per_mode):
        mode = i // n_per_mode
        a, b = frames[i, 0, :3, 3], frames[i, 1, :3, 3]
        bump = (1 if mode == 0 else -1) * 0.3 * np.sin(np.pi * s)
        side = frames[i, 0, :3, 1]
        p = a[None] + s[:, None] * (b - a)[None] + bump[:, None] * side[None] + rng.normal(0, 0.003, size=(h, 3))
        pos.append(p)
        lab.append(mode)
    return np.array(pos), frames, np.array(lab)


def _fit(rng, **kw):
    pos, frames, lab = _two_mode_demos(rng)
    n = len(pos)
    params = dict(n_modes=2, n_models=1, time_window=0, reg_covar=1e-4, transition="uniform", random_state=0)
    params.update(kw)
    pol = AdaptiveModePolicy(**params).fit(pos, frames, np.full(n, 1.0), np.tile([0.2, 0.8], (n, 1)), labels=lab)
    return pol, pos, frames, lab


def test_estimates_are_per_frame_maxent():
    rng = np.random.default_rng(0)
    pol, pos, frames, lab = _fit(rng)
    local = to_frames(pos, frames)  # (N, H, F, 3)
    sel = lab == 1
    t = 17
    for f in range(2):
        x = local[sel, t, f]
        np.testing.assert_allclose(pol.means_[1, 0, t, f], x.mean(axis=0), atol=1e-12)
        cov = np.cov(x.T, bias=True) + 1e-4 * np.eye(3)
        np.testing.assert_allclose(np.linalg.inv(pol.precisions_[1, 0, t, f]), cov, atol=1e-12)


def test_command_is_one_step_lqr_minimizer():
    rng = np.random.default_rng(1)
    pol, pos, frames, lab = _fit(rng, control_cost=300.0, n_models=1)
    F = frames[0]
    p = pos[0, 10] + np.array([0.02, -0.03, 0.01])
    t = 0.5
    u = pol.command(0, p, F, t)
    h = pol.phase_index(t)[0]
    mu, L = pol.means_[0, 0, h], pol.precisions_[0, 0, h]

    def obj(v):
        x = to_frames((p + v)[None], F)[0]  # (F, 3)
        d = x - mu
        return 0.5 * 300.0 * v @ v + 0.5 * np.einsum("fa,fab,fb->", d, L, d)

    ref = minimize(obj, np.zeros(3), method="BFGS", options={"gtol": 1e-10}).x
    np.testing.assert_allclose(u, ref, atol=1e-6)


def test_product_evidence_differs_from_frame_cost_by_a_layout_constant():
    rng = np.random.default_rng(2)
    pos, frames, lab = _two_mode_demos(rng)
    n = len(pos)
    args = (pos, frames, np.full(n, 1.0), np.tile([0.2, 0.8], (n, 1)))
    kw = dict(n_modes=2, n_models=3, transition="uniform", random_state=0)
    a = AdaptiveModePolicy(evidence="product", **kw).fit(*args, labels=lab)
    b = AdaptiveModePolicy(evidence="frames", **kw).fit(*args, labels=lab)
    diffs = [b.local_costs(p, frames[0], 0.4) - a.local_costs(p, frames[0], 0.4) for p in rng.normal(0, 0.2, (4, 3))]
    for d in diffs[1:]:
        np.testing.assert_allclose(d, diffs[0], rtol=1e-8, atol=1e-8)
    # the product evidence is a normalized density in p: Monte Carlo of E_q[exp(-J) / q] = 1
    Lw = np.einsum("fab,fbc,fdc->ad", frames[0, :, :3, :3], a.evidence_precisions_[0, 0, a.phase_index(0.4)[0]],
                   frames[0, :, :3, :3])
    pstar = a.command(0, np.zeros(3), frames[0], 0.4)  # not the product mean in general; use it as a proposal centre
    cov = 4 * np.linalg.inv(Lw)
    xs = rng.multivariate_normal(pstar, cov, size=20000)
    J = np.array([a.local_costs(x, frames[0], 0.4)[0, 0] for x in xs[:4000]])
    d = xs[:4000] - pstar
    logq = -0.5 * np.einsum("na,ab,nb->n", d, np.linalg.inv(cov), d) - 0.5 * np.linalg.slogdet(2 * np.pi * cov)[1]
    assert abs(np.mean(np.exp(-J - logq)) - 1.0) < 0.1


def _rollout(pol, frames, mode, push=None, n_steps=40):
    pol.reset(mode)
    p = to_frames(np.zeros((1, 3)), frames)[0, 0] * 0 + frames[0, :3, 3]
    modes = []
    for k in range(n_steps):
        t = k / (n_steps - 1)
        target, _, g = pol.step(p, frames, t, 1.0 / (n_steps - 1))
        modes.append(g)
        p = target
        if push is not None and push[0] <= k < push[1]:
            p = p + push[2]
    return np.array(modes), p


def test_tracks_own_mode_and_reaches_goal():
    rng = np.random.default_rng(3)
    pol, pos, frames, lab = _fit(rng, transition=np.array([[0.9, 0.1], [0.1, 0.9]]),
                                 control_cost=1.0, initial_confidence=0.9, n_models=5, time_window=1)
    F = _frames(np.random.default_rng(99), 1)[0]
    for mode in (0, 1):
        modes, p = _rollout(pol, F, mode)
        assert np.all(modes == mode)
        assert np.linalg.norm(p - F[1, :3, 3]) < 0.03


def test_identity_never_switches_uniform_follows_push():
    rng = np.random.default_rng(4)
    F = _frames(np.random.default_rng(98), 1)[0]
    side = F[0, :3, 1]
    push = (8, 20, -0.06 * side)  # shove towards mode 1's side while following mode 0
    ident, *_ = _fit(rng, transition="identity", initial_confidence=1.0, control_cost=1.0, n_models=3, evidence_scale=1.0)
    modes, _ = _rollout(ident, F, 0, push=push)
    assert np.all(modes == 0)
    rng = np.random.default_rng(4)
    unif, *_ = _fit(rng, transition="uniform", control_cost=1.0, n_models=3, evidence_scale=1.0)
    modes, _ = _rollout(unif, F, 0, push=push)
    assert modes[0] == 0 and modes[-1] == 1


def test_relabel_and_clustering():
    rng = np.random.default_rng(5)
    pos, frames, lab = _two_mode_demos(rng)
    n = len(pos)
    pol = AdaptiveModePolicy(n_modes=2, n_models=2, n_trees=50, transition="uniform", random_state=0).fit(
        pos, frames, np.full(n, 1.0), np.tile([0.2, 0.8], (n, 1)))
    # the clusters are the true modes up to a permutation
    assert len(set(zip(pol.labels_, lab))) == 2
    m0 = pol.means_.copy()
    pol.relabel([1, 0])
    np.testing.assert_array_equal(pol.means_[0], m0[1])


def test_event_alignment_sharpens_a_key_moment():
    # a dip at a demonstration-specific phase: aligned on it, the mean reaches the dip depth
    rng = np.random.default_rng(6)
    h, n = 101, 6
    s = np.linspace(0, 1, h)
    frames = np.tile(yaw_frames(np.zeros((2, 3)), np.zeros(2)), (n, 1, 1, 1))
    when = rng.uniform(0.35, 0.65, size=n)
    pos = np.zeros((n, h, 3))
    pos[:, :, 0] = s
    pos[:, :, 2] = -0.1 * np.exp(-0.5 * ((s[None] - when[:, None]) / 0.02) ** 2)
    ev = np.column_stack([when])
    args = (pos, frames, np.ones(n), np.tile([0.1, 0.9], (n, 1)))
    kw = dict(n_modes=1, n_models=1, time_window=0, reg_covar=1e-6, transition="uniform")
    plain = AdaptiveModePolicy(**kw).fit(*args, labels=np.zeros(n))
    aligned = AdaptiveModePolicy(**kw).fit(*args, labels=np.zeros(n), events=ev)
    assert plain.means_[0, 0, :, 0, 2].min() > -0.05
    assert aligned.means_[0, 0, :, 0, 2].min() < -0.095


def test_bad_input():
    rng = np.random.default_rng(7)
    pos, frames, lab = _two_mode_demos(rng)
    n = len(pos)
    args = (pos, frames, np.ones(n), np.tile([0.2, 0.8], (n, 1)))
    with pytest.raises(ValueError, match="evidence"):
        AdaptiveModePolicy(n_modes=2, transition="uniform", evidence="bogus").fit(*args, labels=lab)
    with pytest.raises(ValueError, match="positions"):
        AdaptiveModePolicy(n_modes=2).fit(pos[:, :, :2], *args[1:], labels=lab)
    with pytest.raises(ValueError, match="labels have"):
        AdaptiveModePolicy(n_modes=3).fit(*args, labels=lab)
    with pytest.raises(ValueError, match="not fitted"):
        AdaptiveModePolicy().reset(0)
    pol = AdaptiveModePolicy(n_modes=2, n_models=1, transition="uniform").fit(*args, labels=lab)
    with pytest.raises(ValueError, match="frames must be"):
        pol.step(np.zeros(3), frames[0, :1], 0.1, 0.1)
    with pytest.raises(ValueError, match="mode must be"):
        pol.reset(2)
    with pytest.raises(ValueError, match="increasing"):
        AdaptiveModePolicy(n_modes=2, transition="uniform").fit(*args, labels=lab, events=np.tile([0.5, 0.4], (n, 1)))
