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
    pol, pos, frames, lab = _fit(rng, shrinkage=0.0)
    local = to_frames(pos, frames)  # (N, H, F, 3)
    sel = lab == 1
    t = 17
    for f in range(2):
        x = local[sel, t, f]
        np.testing.assert_allclose(pol.means_[1, 0, t, f], x.mean(axis=0), atol=1e-12)
        cov = np.cov(x.T, bias=True) + 1e-4 * np.eye(3)
        np.testing.assert_allclose(np.linalg.inv(pol.precisions_[1, 0, t, f]), cov, atol=1e-12)


def test_shrinkage_keeps_trace_and_fixes_a_degenerate_frame():
    rng = np.random.default_rng(0)
    pos, frames, lab = _two_mode_demos(rng)
    n = len(pos)
    args = (pos, frames, np.full(n, 1.0), np.tile([0.2, 0.8], (n, 1)))
    kw = dict(n_modes=2, n_models=1, time_window=0, reg_covar=1e-4, transition="uniform", random_state=0)
    plain = AdaptiveModePolicy(shrinkage=0.0, **kw).fit(*args, labels=lab)
    shr = AdaptiveModePolicy(shrinkage=0.25, **kw).fit(*args, labels=lab)
    S = np.linalg.inv(plain.precisions_[1, 0, 17]) - 1e-4 * np.eye(3)  # (F, 3, 3) sample covariances
    expect = 0.75 * S + 0.25 * np.trace(S, axis1=-2, axis2=-1)[:, None, None] / 3 * np.eye(3) + 1e-4 * np.eye(3)
    np.testing.assert_allclose(np.linalg.inv(shr.precisions_[1, 0, 17]), expect, atol=1e-12)
    # the demonstrations are planar (z spread ~ 3 mm noise only): shrinkage lifts the smallest
    # eigenvalue to at least alpha tr / 3
    ev = np.linalg.eigvalsh(expect - 1e-4 * np.eye(3))
    assert np.all(ev >= 0.25 * np.trace(S, axis1=-2, axis2=-1)[:, None] / 3 - 1e-12)
    with pytest.raises(ValueError, match="shrinkage"):
        AdaptiveModePolicy(shrinkage=1.5, **kw).fit(*args, labels=lab)


def test_world_evidence_is_a_gaussian_log_density():
    # one frame: the observation model is N(b + R mu, R Sigma R^T + evidence_reg I) in the world
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(8)
    pos, frames, lab = _two_mode_demos(rng)
    frames = frames[:, :1]
    n = len(pos)
    pol = AdaptiveModePolicy(n_modes=2, n_models=2, transition="uniform", evidence="world", evidence_reg=2e-3,
                             random_state=0).fit(pos, frames, np.full(n, 1.0), np.tile([0.2, 0.8], (n, 1)), labels=lab)
    F = _frames(np.random.default_rng(97), 1)[0][:1]
    t = 0.37
    h = pol.phase_index(t)
    R, b = F[0, :3, :3], F[0, :3, 3]
    for p in rng.normal(0, 0.2, (3, 3)):
        J = pol.local_costs(p, F, t)
        for m in range(2):
            for k in range(2):
                cov = R @ np.linalg.inv(pol.precisions_[m, k, h[m], 0]) @ R.T + 2e-3 * np.eye(3)
                ref = -multivariate_normal(b + R @ pol.means_[m, k, h[m], 0], cov).logpdf(p)
                assert J[m, k] == pytest.approx(ref, rel=1e-9, abs=1e-9)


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
    # shove towards mode 1's side while following mode 0, past the midpoint between the two modes'
    # paths (they are 0.6 sin(pi t) apart; 0.35-0.6 m during the push)
    push = (8, 20, -0.4 * side)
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


def _product_minimizer(mu, L, F):
    """argmin_p sum_f 1/2 (x^f(p) - mu_f)^T L_f (x^f(p) - mu_f) by BFGS (eq. 2.26 without the closed form)."""
    def obj(p):
        d = to_frames(p[None], F)[0] - mu
        return 0.5 * np.einsum("fa,fab,fb->", d, L, d)

    return minimize(obj, F[:, :3, 3].mean(axis=0), method="BFGS", options={"gtol": 1e-12}).x


def test_reference_position_is_the_product_mean():
    rng = np.random.default_rng(11)
    pol, pos, frames, lab = _fit(rng, n_models=2)
    F = _frames(np.random.default_rng(5), 1)[0]
    t = 0.43
    h = pol.phase_index(t)
    ref = np.array([np.mean([_product_minimizer(pol.means_[m, k, h[m]], pol.precisions_[m, k, h[m]], F)
                             for k in range(2)], axis=0) for m in range(2)])
    np.testing.assert_allclose(pol.reference_position(F, t), ref, atol=1e-6)


def test_velocity_evidence_against_brute_force():
    rng = np.random.default_rng(12)
    pol, pos, frames, lab = _fit(rng, n_models=1, control_cost=200.0, evidence_velocity_weight=50.0)
    F = frames[1]
    q = pos[1, 12] + np.array([0.01, 0.02, -0.01])
    p = q + np.array([0.004, -0.006, 0.002])
    t, dt = 0.3, 0.02
    # "command": mode i predicts the velocity of its one-step LQR minimizer from q
    v = (p - q) / dt
    ref, us = [], []
    for m in range(2):
        h = pol.phase_index(t + dt)[m]
        mu, L = pol.means_[m, 0, h], pol.precisions_[m, 0, h]

        def obj(u):
            d = to_frames((q + u)[None], F)[0] - mu
            return 0.5 * 200.0 * u @ u + 0.5 * np.einsum("fa,fab,fb->", d, L, d)

        u = minimize(obj, np.zeros(3), method="BFGS", options={"gtol": 1e-12}).x
        us.append(u)
        ref.append(0.5 * 50.0 * np.sum((v - u / dt) ** 2))
    np.testing.assert_allclose(pol.velocity_costs(p, q, F, t, dt), ref, rtol=1e-5)
    # "direction": minus w times the observed-minus-commanded velocity (mode 1 commanded) along
    # the unit direction from mode 1's command to mode i's (its length floored at 1 cm)
    pol.evidence_velocity = "direction"
    r = (p - q - us[1]) / dt
    d0 = us[0] - us[1]
    ref = [-50.0 * d0 @ r / max(np.linalg.norm(d0), 0.01), 0.0]
    np.testing.assert_allclose(pol.velocity_costs(p, q, F, t, dt, followed=1), ref, rtol=1e-5, atol=1e-9)
    pol.evidence_velocity_deadzone = 0.1
    along = d0 @ r / max(np.linalg.norm(d0), 0.01)
    assert along > 0.1  # the support exceeds the deadzone here, so the cost is not trivially 0
    ref = [-50.0 * max(along - 0.1, 0.0), 0.0]
    np.testing.assert_allclose(pol.velocity_costs(p, q, F, t, dt, followed=1), ref, rtol=1e-5, atol=1e-9)
    pol.evidence_velocity_deadzone = 0.0
    pol.evidence_velocity_project = True
    rp = r - (r @ us[1]) * us[1] / (us[1] @ us[1])
    ref = [-50.0 * d0 @ rp / max(np.linalg.norm(d0), 0.01), 0.0]
    np.testing.assert_allclose(pol.velocity_costs(p, q, F, t, dt, followed=1), ref, rtol=1e-5, atol=1e-9)
    pol.evidence_velocity_project = False
    pol.evidence_velocity = "reference"
    # "reference": mode i predicts the finite difference of its product mean over k steps
    pol.evidence_velocity_steps = 3
    span = 3 * dt
    v = (p - q) / span
    ref = []
    for m in range(2):
        a, b = (pol.phase_index(s)[m] for s in (t, t + span))
        pa = _product_minimizer(pol.means_[m, 0, a], pol.precisions_[m, 0, a], F)
        pb = _product_minimizer(pol.means_[m, 0, b], pol.precisions_[m, 0, b], F)
        ref.append(0.5 * 50.0 * np.sum((v - (pb - pa) / span) ** 2))
    np.testing.assert_allclose(pol.velocity_costs(p, q, F, t, dt), ref, rtol=1e-5)


def test_velocity_evidence_enters_the_filter_and_is_off_by_default():
    F = _frames(np.random.default_rng(98), 1)[0]
    push = (8, 20, -0.05 * F[0, :3, 1])
    n = 39
    dt = 1.0 / n
    for w, kind in ((0.0, "command"), (1e-3, "command"), (0.5, "direction")):
        pol, *_ = _fit(np.random.default_rng(13), n_models=2, control_cost=1.0, evidence_scale=1.0,
                       evidence_velocity_weight=w, evidence_velocity=kind, evidence_velocity_steps=3,
                       evidence_velocity_deadzone=0.01 if kind == "direction" else 0.0)
        # the recorded costs of the step at time k dt are the position costs plus (w > 0) the
        # velocity term of the displacement from the previous step's state ("direction": of the
        # support averaged over the last 3 steps, less the deadzone)
        pol.reset(0)
        p, prev, sup, followed, active = F[0, :3, 3].copy(), None, [], 0, 0
        for k in range(n + 1):
            t = k * dt
            c_pos = pol.mode_costs(p, F, t) if k > 0 else None
            if k > 0 and kind == "direction":
                sup.append(pol.direction_support(p, prev, F, t - dt, dt, followed=followed))
            target, _, followed = pol.step(p, F, t, dt)
            if k > 0:
                if kind == "direction":
                    c_vel = -w * np.maximum(np.mean(sup[-3:], axis=0) - 0.01, 0.0)
                else:
                    c_vel = pol.velocity_costs(p, prev, F, t - dt, dt) if w > 0 else 0.0
                np.testing.assert_allclose(pol.cost_history_[-1], c_pos + c_vel, rtol=1e-10)
                if w > 0 and kind == "command":
                    assert np.all(c_vel > 0)
                active += bool(np.any(np.asarray(c_vel) != 0))
            prev = p.copy()
            p = target + (push[2] if push[0] <= k < push[1] else 0.0)
        assert (active > 0) == (w > 0)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="evidence_velocity"):
        _fit(rng, evidence_velocity="acceleration")
    with pytest.raises(ValueError, match="evidence_velocity_weight"):
        _fit(rng, evidence_velocity_weight=-1.0)
    with pytest.raises(ValueError, match="evidence_velocity_deadzone"):
        _fit(rng, evidence_velocity_deadzone=-0.1)
    with pytest.raises(ValueError, match="evidence_velocity_steps"):
        _fit(rng, evidence_velocity="reference", evidence_velocity_steps=0)


def test_step_before_fit_and_non_finite_time():
    with pytest.raises(ValueError, match="not fitted yet; call fit first"):
        AdaptiveModePolicy().step(np.zeros(3), np.broadcast_to(np.eye(4), (2, 4, 4)), 0.0, 0.02)
    with pytest.raises(ValueError, match="not fitted yet; call fit first"):
        AdaptiveModePolicy().phase_index(0.5)
    pol, pos, frames, _ = _fit(np.random.default_rng(8))
    for t in (np.nan, np.inf):
        with pytest.raises(ValueError, match="time must be finite"):
            pol.step(pos[0, 0], frames[0], t, 0.02)
        with pytest.raises(ValueError, match="time must be finite"):
            pol.command(0, pos[0, 0], frames[0], t)


def test_a_fit_that_fails_late_leaves_the_policy_as_it_was():
    rng = np.random.default_rng(7)
    pos, frames, lab = _two_mode_demos(rng)
    n = len(pos)
    args = (pos, frames, np.ones(n), np.tile([0.2, 0.8], (n, 1)))
    pol = AdaptiveModePolicy(n_modes=2, transition="thesis")
    with pytest.raises(ValueError, match="transition='thesis' is the 3-mode"):
        pol.fit(*args, labels=lab)
    assert not hasattr(pol, "means_") and not hasattr(pol, "filter_")
    with pytest.raises(ValueError, match="not fitted"):
        pol.reset(0)
    pol.set_params(transition="uniform", n_models=1).fit(*args, labels=lab)
    means = pol.means_.copy()
    with pytest.raises(ValueError, match="transition_steps"):
        pol.set_params(transition_steps=0).fit(pos[:, ::2], *args[1:], labels=lab)
    np.testing.assert_array_equal(pol.means_, means)
    with pytest.raises(ValueError, match="durations must be 8 positive finite values"):
        AdaptiveModePolicy(n_modes=2, transition="uniform").fit(pos, frames, np.full(n, np.inf), args[3], labels=lab)


# --- independent truth for the estimates, the time base, the evidences and the command ------------------


def test_ensemble_members_are_dirichlet_weighted_windowed_maxent_estimates():
    """Every local model is the MaxEnt estimate of its mode's demonstrations under one weight vector on
    the simplex, pooled over the +-time_window steps (truncated at the ends). The weights are recovered
    from the means by least squares (a linear system with many more equations than demonstrations); the
    covariances must then be the weighted pooled second moments - mu mu^T + reg I with the same weights,
    and the bootstrap gives every model its own weights."""
    rng = np.random.default_rng(21)
    w, reg = 2, 1e-4
    pol, pos, frames, lab = _fit(rng, n_models=3, time_window=w, shrinkage=0.0, reg_covar=reg)
    local = to_frames(pos, frames)  # (N, H, F, 3)
    H = local.shape[1]
    for mode in range(2):
        X = local[lab == mode]  # (n, H, F, 3)
        n = len(X)
        windows = [range(max(0, t - w), min(H, t + w + 1)) for t in range(H)]
        pooled = np.stack([X[:, list(win)].mean(axis=1) for win in windows], axis=1)  # (n, H, F, 3)
        weights = []
        for k in range(3):
            a, *_ = np.linalg.lstsq(pooled.reshape(n, -1).T, pol.means_[mode, k].reshape(-1), rcond=None)
            np.testing.assert_allclose(pooled.reshape(n, -1).T @ a, pol.means_[mode, k].reshape(-1), atol=1e-10)
            assert np.all(a > -1e-10) and a.sum() == pytest.approx(1.0, abs=1e-10)
            weights.append(a)
            for t in (0, 1, 17, H - 1):
                win = list(windows[t])
                for f in range(2):
                    x = X[:, win, f].reshape(-1, 3)  # (n * |win|, 3)
                    aw = np.repeat(a, len(win)) / len(win)
                    mu = aw @ x
                    cov = (aw[:, None] * x).T @ x - np.outer(mu, mu) + reg * np.eye(3)
                    np.testing.assert_allclose(np.linalg.inv(pol.precisions_[mode, k, t, f]), cov, atol=1e-10)
        weights = np.array(weights)
        assert np.abs(weights - 1.0 / n).max() > 0.05  # not the plain average
        assert np.abs(weights[0] - weights[1]).max() > 0.05 and np.abs(weights[1] - weights[2]).max() > 0.05


@pytest.mark.parametrize("align", ["global", "mode"])
def test_time_base_and_grasp_window_of_every_mode(align):
    """durations_: the mean demonstration duration of all demonstrations (``align="global"``) or of the
    mode's own; phase_index(t) = round(min(t / D, 1) (H - 1)); grasp_window_: the mode's mean window; the
    step's suction is on for on <= (t + dt) / D < off."""
    rng = np.random.default_rng(22)
    pos, frames, lab = _two_mode_demos(rng)
    n, H = len(pos), pos.shape[1]
    dur = np.where(lab == 0, 1.0, 3.0) + rng.uniform(-0.1, 0.1, n)
    win = np.where(lab[:, None] == 0, [0.2, 0.6], [0.4, 0.9]) + rng.uniform(-0.05, 0.05, (n, 2))
    pol = AdaptiveModePolicy(n_modes=2, n_models=1, transition="identity", align=align, random_state=0).fit(
        pos, frames, dur, win, labels=lab)
    D = np.array([dur.mean()] * 2) if align == "global" else np.array([dur[lab == 0].mean(), dur[lab == 1].mean()])
    np.testing.assert_allclose(pol.durations_, D, rtol=1e-12)
    np.testing.assert_allclose(pol.grasp_window_, [win[lab == 0].mean(0), win[lab == 1].mean(0)], rtol=1e-12)
    for t in (0.0, 0.29, 0.61, 1.33, 2.2, 9.0):
        expect = [int(np.floor(min(t / d, 1.0) * (H - 1) + 0.5)) for d in D]
        np.testing.assert_array_equal(pol.phase_index(t), expect)
    for mode in (0, 1):
        pol.reset(mode)
        on, off = pol.grasp_window_[mode]
        for t in (0.1, 0.5 * D[mode], 0.75 * D[mode], 0.95 * D[mode]):
            _, grasp, g = pol.step(pos[0, 0], frames[0], t, 0.02)
            assert g == mode and grasp == bool(on <= min((t + 0.02) / D[mode], 1.0) < off)


def test_density_and_frames_evidence_are_per_frame_gaussian_log_densities():
    """"density": -sum_f log N(x^f; mu_f, Sigma_f + evidence_reg I) with x^f = R_f^T (p - b_f) (eq. 2.23,
    scipy); "frames": its Mahalanobis part sum_f 1/2 d^T (Sigma_f + evidence_reg I)^-1 d."""
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(23)
    pos, frames, lab = _two_mode_demos(rng)
    n = len(pos)
    args = (pos, frames, np.ones(n), np.tile([0.2, 0.8], (n, 1)))
    kw = dict(n_modes=2, n_models=2, transition="uniform", evidence_reg=3e-3, random_state=0)
    dens = AdaptiveModePolicy(evidence="density", **kw).fit(*args, labels=lab)
    fr = AdaptiveModePolicy(evidence="frames", **kw).fit(*args, labels=lab)
    F = _frames(np.random.default_rng(96), 1)[0]
    t = 0.52
    h = dens.phase_index(t)
    for p in rng.normal(0, 0.2, (3, 3)):
        Jd, Jf = dens.local_costs(p, F, t), fr.local_costs(p, F, t)
        for m in range(2):
            for k in range(2):
                logp, maha = 0.0, 0.0
                for f in range(2):
                    x = F[f, :3, :3].T @ (p - F[f, :3, 3])
                    S = np.linalg.inv(dens.precisions_[m, k, h[m], f]) + 3e-3 * np.eye(3)
                    mu = dens.means_[m, k, h[m], f]
                    logp += multivariate_normal(mu, S).logpdf(x)
                    maha += 0.5 * (x - mu) @ np.linalg.solve(S, x - mu)
                assert Jd[m, k] == pytest.approx(-logp, rel=1e-9, abs=1e-9)
                assert Jf[m, k] == pytest.approx(maha, rel=1e-9, abs=1e-9)


def test_phase_tolerance_is_the_uniform_soft_minimum_over_the_lagging_models():
    """With phase_tolerance = L the "world" evidence of a model is -log (1/(L+1) sum_{s=0..L}
    exp(-J(h - s))), J(i) the negative log density of the observation model at phase index i (one frame:
    N(b + R mu_i, R Sigma_i R^T + evidence_reg I), scipy), indices clipped at 0."""
    from scipy.special import logsumexp
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(24)
    pos, frames, lab = _two_mode_demos(rng)
    frames = frames[:, :1]
    n = len(pos)
    pol = AdaptiveModePolicy(n_modes=2, n_models=2, transition="uniform", evidence="world", evidence_reg=2e-3,
                             phase_tolerance=2, random_state=0).fit(pos, frames, np.ones(n),
                                                                    np.tile([0.2, 0.8], (n, 1)), labels=lab)
    F = _frames(np.random.default_rng(95), 1)[0][:1]
    R, b = F[0, :3, :3], F[0, :3, 3]

    def J_at(m, k, i, p):
        cov = R @ np.linalg.inv(pol.precisions_[m, k, i, 0]) @ R.T + 2e-3 * np.eye(3)
        return -multivariate_normal(b + R @ pol.means_[m, k, i, 0], cov).logpdf(p)

    for t in (0.0, 0.03, 0.4):
        h = pol.phase_index(t)
        for p in rng.normal(0, 0.2, (2, 3)):
            J = pol.local_costs(p, F, t)
            for m in range(2):
                for k in range(2):
                    Js = np.array([J_at(m, k, max(h[m] - s, 0), p) for s in range(3)])
                    assert J[m, k] == pytest.approx(np.log(3) - logsumexp(-Js), rel=1e-9, abs=1e-9)


def test_reset_puts_initial_confidence_on_the_intended_mode():
    rng = np.random.default_rng(25)
    pos, frames, _ = _two_mode_demos(rng)
    n = len(pos)
    lab = np.array([0, 0, 0, 1, 1, 1, 2, 2])
    pol = AdaptiveModePolicy(n_modes=3, n_models=1, transition="uniform", initial_confidence=0.7,
                             random_state=0).fit(pos, frames, np.ones(n), np.tile([0.2, 0.8], (n, 1)), labels=lab)
    for mode in range(3):
        pol.reset(mode)
        expect = np.full(3, 0.15)
        expect[mode] = 0.7
        np.testing.assert_allclose(pol.belief_history_[0], expect, rtol=1e-12)
        assert pol.mode_ == mode


def test_command_of_an_ensemble_is_the_responsibility_weighted_one_step_lqr():
    """n_models > 1: u = sum_k r_k u_k with u_k = argmin 1/2 c |u|^2 + J_k(p + u) (BFGS through the frame
    transform) and r_k ∝ exp(-J_k(p)) at the current state, J_k(p) = sum_f 1/2 (x^f - mu_f)^T Lambda_f
    (x^f - mu_f) (eq. 4.19 per model). The target of step is p + u for the next time step."""
    rng = np.random.default_rng(26)
    c = 50.0
    pol, pos, frames, lab = _fit(rng, control_cost=c, n_models=3, transition="identity")
    F = frames[5]
    p = pos[5, 14] + np.array([0.03, -0.02, 0.01])
    t = 0.37
    h = pol.phase_index(t)[1]

    def J(k, x_world):
        d = to_frames(x_world[None], F)[0] - pol.means_[1, k, h]
        return 0.5 * np.einsum("fa,fab,fb->", d, pol.precisions_[1, k, h], d)

    us = np.array([minimize(lambda v: 0.5 * c * v @ v + J(k, p + v), np.zeros(3), method="BFGS",
                            options={"gtol": 1e-11}).x for k in range(3)])
    Jp = np.array([J(k, p) for k in range(3)])
    r = np.exp(-(Jp - Jp.min()))
    r /= r.sum()
    assert r.max() < 0.999  # the models disagree enough for the weighting to matter
    np.testing.assert_allclose(pol.command(1, p, F, t), r @ us, atol=1e-7)
    pol.reset(1)
    target, _, g = pol.step(p, F, t - 0.02, 0.02)
    assert g == 1
    np.testing.assert_allclose(target, p + r @ us, atol=1e-7)
