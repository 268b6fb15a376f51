"""Tests of TPGMM (eq. 2.21-2.26) and the multi-mode cloner baseline (4.7.3.2)."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal as mvn

from iocgym.agents.baselines.tpgmm import TPGMM, MultiModeCloner
from iocgym.core.frames import yaw_frames


def test_single_component_single_frame_is_the_sample_gaussian():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 30, 3)) * [0.1, 0.2, 0.05] + [1.0, 2.0, 3.0]
    frames = np.broadcast_to(np.eye(4), (6, 1, 4, 4))
    g = TPGMM(n_components=1, reg_covar=1e-9).fit(x, frames)
    phase = np.linspace(0, 1, 30)
    data = np.column_stack([np.tile(phase, 6), x.reshape(-1, 3)])
    np.testing.assert_allclose(g.means_[0, 0], data.mean(0), atol=1e-10)
    np.testing.assert_allclose(g.covariances_[0, 0], np.cov(data.T, bias=True), atol=1e-8)
    w, mu, cov = g.world_gaussians(np.eye(4)[None])
    # GMR score = the exact Gaussian conditional of x given phase (independent: scipy on the Schur complement)
    t = 0.3
    m = mu[0, 1:] + cov[0, 1:, 0] / cov[0, 0, 0] * (t - mu[0, 0])
    S = cov[0, 1:, 1:] - np.outer(cov[0, 1:, 0], cov[0, 1:, 0]) / cov[0, 0, 0]
    xq = np.array([[1.05, 2.1, 2.98]])
    assert g.score_samples(xq, [t], np.eye(4)[None])[0] == pytest.approx(mvn(m, S).logpdf(xq[0]))


def test_generalizes_to_new_frames():
    # ground truth: during the first half of the phase the hand draws a fixed local curve in frame A,
    # during the second half another one in frame B (each frame's local description is invariant,
    # small noise). The frame that is consistent dominates the product (eq. 2.26), so TP-GMM must
    # reproduce the motion for frame poses it has never seen.
    rng = np.random.default_rng(1)
    phase = np.linspace(0, 1, 80)
    first = phase < 0.5
    c1 = np.column_stack([0.2 * phase, 0.1 * np.sin(2 * np.pi * phase), 0.05 + 0 * phase])
    c2 = np.column_stack([0.1 * np.cos(2 * np.pi * phase), -0.2 * (1 - phase), 0.1 * phase])

    def demo(fa, fb):
        wa = fa[:3, 3] + c1 @ fa[:3, :3].T
        wb = fb[:3, 3] + c2 @ fb[:3, :3].T
        return np.where(first[:, None], wa, wb)

    frames, pos = [], []
    for _ in range(10):
        F = yaw_frames(np.column_stack([rng.uniform(-1, 1, (2, 2)), np.zeros(2)]), rng.uniform(-np.pi, np.pi, 2))
        frames.append(F)
        pos.append(demo(*F) + rng.normal(0, 0.001, (80, 3)))
    g = TPGMM(n_components=10).fit(np.array(pos), np.array(frames), phase)
    F_new = yaw_frames(np.array([[0.3, -0.2, 0.0], [-0.35, 0.25, 0.0]]), np.array([0.6, -2.5]))
    pred = g.predict(F_new, phase)
    truth = demo(*F_new)
    inner = (np.abs(phase - 0.5) > 0.08)  # away from the switch between frames
    assert np.abs(pred - truth)[inner].max() < 0.02
    mean, cov = g.predict_cov(F_new, phase)
    np.testing.assert_allclose(mean, pred)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # a point on the path is more likely than one 5 cm beside it
    assert g.score_samples(truth[20:21], [phase[20]], F_new)[0] > g.score_samples(truth[20:21] + 0.05, [phase[20]], F_new)[0]


def test_em_increases_likelihood_and_errors():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(4, 40, 3))
    F = np.broadcast_to(np.eye(4), (4, 2, 4, 4))
    lls = [TPGMM(n_components=3, max_iter=it, tol=0).fit(x, F).lower_bound_ for it in (1, 5, 30)]
    assert lls[0] <= lls[1] + 1e-9 <= lls[2] + 2e-9
    with pytest.raises(ValueError, match="not fitted"):
        TPGMM().predict(np.eye(4)[None], [0.5])
    with pytest.raises(ValueError, match="frames"):
        TPGMM().fit(x, np.eye(4)[None])
    with pytest.raises(ValueError, match="n_components"):
        TPGMM(n_components=0).fit(x, F)


def test_multimode_cloner_groups_and_follows():
    # two groups of demos that go to frame 0 or frame 1; K-means on TP features must separate them
    rng = np.random.default_rng(3)
    phase = np.linspace(0, 1, 40)
    pos, frames, labels = [], [], []
    for k in range(8):
        F = yaw_frames(np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]) + rng.normal(0, 0.05, (2, 3)) * [1, 1, 0], np.zeros(2))
        goal = F[k % 2, :3, 3]
        pos.append(phase[:, None] * goal[None] + rng.normal(0, 0.003, (40, 3)))
        frames.append(F)
        labels.append(k % 2)
    pos, frames, labels = np.array(pos), np.array(frames), np.array(labels)
    dur, win = np.full(8, 2.0), np.tile([0.1, 0.9], (8, 1))
    c = MultiModeCloner(2, n_init=20, n_components=3, random_state=0).fit(pos, frames, dur, win, phase)
    assert len(set(zip(c.group_labels_, labels))) == 2  # perfect grouping (up to names)
    groups = c.group_labels_.copy()
    with pytest.raises(ValueError, match="too few"):  # a refit that fails keeps this fit
        c.set_params(n_components=100).fit(pos, frames, dur, win, phase)
    np.testing.assert_array_equal(c.group_labels_, groups)
    assert len(c.models_) == 2
    c.set_params(n_components=3.0)  # an integral float is an integer
    assert TPGMM(n_components=3.0).fit(pos[:4], frames[:4], phase).means_.shape[0] == 3
    with pytest.raises(ValueError, match="n_components must be an integer >= 1"):
        TPGMM(n_components=2.5).fit(pos, frames, phase)
    g0 = c.group_labels_[0]  # the group going to frame 0
    c.reset(int(g0))
    target, grasp, g = c.step(np.zeros(3), frames[0], 0.0, 0.02)
    assert g == g0 and grasp is False
    # the hand is already most of the way to frame 1: the cloner switches to that group
    target, grasp, g = c.step(0.8 * frames[0, 1, :3, 3], frames[0], 1.6, 0.02)
    assert g != g0 and grasp is True
    assert np.linalg.norm(target - frames[0, 1, :3, 3] * 0.81) < 0.05
    with pytest.raises(ValueError, match="labels"):
        MultiModeCloner(2).fit(pos, frames, dur, win, phase, labels=np.zeros(8))


def test_tpgmm_rejects_bad_em_settings_and_non_finite_phase():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(3, 20, 3))
    F = np.broadcast_to(np.eye(4), (3, 1, 4, 4))
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="max_iter must be a positive integer"):
            TPGMM(n_components=2, max_iter=bad).fit(x, F)
    for bad in (-1.0, np.nan):
        with pytest.raises(ValueError, match="tol must be"):
            TPGMM(n_components=2, tol=bad).fit(x, F)
    g = TPGMM(n_components=2, max_iter=5).fit(x, F)
    with pytest.raises(ValueError, match="phase must be finite"):
        g.predict(np.eye(4)[None], [np.nan])
    with pytest.raises(ValueError, match="phase must be finite"):
        g.score_samples(np.zeros((1, 3)), [np.inf], np.eye(4)[None])


def test_multimode_cloner_checks_fit_state_and_finite_inputs():
    rng = np.random.default_rng(5)
    phase = np.linspace(0, 1, 20)
    frames = np.stack([yaw_frames(np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]), np.zeros(2)) for _ in range(4)])
    pos = np.stack([phase[:, None] * frames[k, k % 2, :3, 3] + rng.normal(0, 0.003, (20, 3)) for k in range(4)])
    dur, win = np.full(4, 2.0), np.tile([0.1, 0.9], (4, 1))
    with pytest.raises(ValueError, match="not fitted yet; call fit first"):
        MultiModeCloner(2).step(np.zeros(3), frames[0], 0.0, 0.02)
    with pytest.raises(ValueError, match="not fitted yet; call fit first"):
        MultiModeCloner(2).reset(0)
    with pytest.raises(ValueError, match="grasp_window must be finite"):
        MultiModeCloner(2, n_init=2, n_components=2).fit(pos, frames, dur, np.full((4, 2), np.nan), phase)
    c = MultiModeCloner(2, n_init=2, n_components=2, random_state=0).fit(pos, frames, dur, win, phase)
    with pytest.raises(ValueError, match="ee_pos must be a finite 3-vector"):
        c.step(np.array([np.nan, 0.0, 0.0]), frames[0], 0.5, 0.02)
    with pytest.raises(ValueError, match="time and dt must be finite"):
        c.step(np.zeros(3), frames[0], np.nan, 0.02)
    with pytest.raises(ValueError, match="ee_pos must be finite"):
        c.mode_log_likelihood(np.full(3, np.inf), frames[0], 0.5)


# --- independent truth for the product of eq. 2.26, GMR (eq. 2.21-2.22) and EM -----------------------


def _random_pose(rng):
    """A random rigid pose (4, 4): proper rotation from a QR decomposition, random translation."""
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    F = np.eye(4)
    F[:3, :3], F[:3, 3] = Q, rng.normal(size=3)
    return F


def _spd(rng, d, scale=1.0):
    A = rng.normal(size=(d, d))
    return scale * (A @ A.T + 0.3 * np.eye(d))


def _hand_set_tpgmm(rng, K=3, M=2):
    """A TPGMM with arbitrary (not fitted) per-frame parameters: distinct weights and phase spreads."""
    g = TPGMM(n_components=K)
    g.weights_ = np.array([0.6, 0.3, 0.1])[:K]
    g.means_ = rng.normal(size=(K, M, 4))
    g.covariances_ = np.stack([np.stack([_spd(rng, 4, 0.2 * (k + 1)) for _ in range(M)]) for k in range(K)])
    g.n_frames_ = M
    return g


def test_world_gaussians_are_the_product_of_the_frame_gaussians_brute_force():
    """Eq. 2.25 (A_m = blockdiag(1, R_m), b_m = [0, p_m]) then eq. 2.26, against (i) per-frame loops with
    explicit inverses and (ii) the density itself: log prod_m N(x; mu_m, S_m) - log N(x; mean, cov) is
    the same for every x."""
    rng = np.random.default_rng(10)
    g = _hand_set_tpgmm(rng)
    frames = np.stack([_random_pose(rng) for _ in range(2)])
    w, mean, cov = g.world_gaussians(frames)
    np.testing.assert_array_equal(w, g.weights_)
    for k in range(3):
        P, h = np.zeros((4, 4)), np.zeros(4)
        mus, covs = [], []
        for m in range(2):
            A = np.eye(4)
            A[1:, 1:] = frames[m, :3, :3]
            b = np.concatenate([[0.0], frames[m, :3, 3]])
            mu_w, S_w = A @ g.means_[k, m] + b, A @ g.covariances_[k, m] @ A.T
            mus.append(mu_w), covs.append(S_w)
            P += np.linalg.inv(S_w)
            h += np.linalg.inv(S_w) @ mu_w
        np.testing.assert_allclose(cov[k], np.linalg.inv(P), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(mean[k], np.linalg.solve(P, h), rtol=1e-9, atol=1e-12)
        xs = rng.normal(size=(5, 4))
        diff = [sum(mvn(mus[m], covs[m]).logpdf(x) for m in range(2)) - mvn(mean[k], cov[k]).logpdf(x) for x in xs]
        np.testing.assert_allclose(diff, diff[0], rtol=0, atol=1e-8)


def test_gmr_mean_covariance_and_score_against_the_precision_form_and_scipy():
    """E[x | t], Cov[x | t] and log p(x | t) of the world mixture, computed independently: responsibilities
    h_k(t) ∝ w_k N(t; mu_t, S_tt) with scipy, the per-component conditional from the precision matrix
    (E = mu_x - Lam_xx^-1 Lam_xt (t - mu_t), Cov = Lam_xx^-1), the law of total covariance, and the
    mixture density with scipy's multivariate normal."""
    from scipy.special import logsumexp as lse
    from scipy.stats import norm

    rng = np.random.default_rng(11)
    g = _hand_set_tpgmm(rng)
    frames = np.stack([_random_pose(rng) for _ in range(2)])
    w, mu, S = g.world_gaussians(frames)
    t = np.array([-1.0, -0.2, 0.3, 0.9, 2.0])
    x = rng.normal(size=(len(t), 3))
    mean, cov = g.predict_cov(frames, t)
    np.testing.assert_allclose(g.predict(frames, t), mean, rtol=1e-12, atol=1e-12)
    score = g.score_samples(x, t, frames)
    for i, ti in enumerate(t):
        log_h = np.array([np.log(w[k]) + norm(mu[k, 0], np.sqrt(S[k, 0, 0])).logpdf(ti) for k in range(3)])
        h = np.exp(log_h - lse(log_h))
        ms, Cs = [], []
        for k in range(3):
            Lam = np.linalg.inv(S[k])
            C = np.linalg.inv(Lam[1:, 1:])
            ms.append(mu[k, 1:] - C @ Lam[1:, 0] * (ti - mu[k, 0]))
            Cs.append(C)
        m = sum(h[k] * ms[k] for k in range(3))
        total = sum(h[k] * (Cs[k] + np.outer(ms[k] - m, ms[k] - m)) for k in range(3))
        np.testing.assert_allclose(mean[i], m, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(cov[i], total, rtol=1e-9, atol=1e-10)
        ref = lse([np.log(h[k]) + mvn(ms[k], Cs[k]).logpdf(x[i]) for k in range(3)])
        assert score[i] == pytest.approx(ref, rel=1e-9, abs=1e-9)


def test_em_converges_to_a_fixed_point_of_an_independent_em_step():
    """After convergence the parameters reproduce themselves under one E + M step written here with
    scipy: r_pk ∝ w_k prod_m N(xi^m_p; mu_km, S_km) (eq. 2.24), then the weighted moments + reg_covar I;
    lower_bound_ is the mean log-likelihood of the data."""
    from scipy.special import logsumexp as lse

    rng = np.random.default_rng(12)
    phase = np.linspace(0, 1, 25)
    frames = np.stack([np.stack([_random_pose(rng) for _ in range(2)]) for _ in range(5)])
    path = np.column_stack([np.sin(3 * phase), phase**2, 0.5 * phase])
    pos = np.stack([F[0, :3, 3] + path @ F[0, :3, :3].T + rng.normal(0, 0.02, (25, 3)) for F in frames])
    reg = 1e-3
    g = TPGMM(n_components=3, reg_covar=reg, max_iter=2000, tol=1e-13).fit(pos, frames, phase)
    assert g.converged_
    Z = TPGMM.local_data(pos, frames, phase)  # (P, M, 4): [phase, R^T (x - b)] per frame
    np.testing.assert_allclose(Z[:25, 1, 1:], np.einsum("ji,tj->ti", frames[0, 1, :3, :3], pos[0] - frames[0, 1, :3, 3]))
    logp = np.stack([np.log(g.weights_[k]) + sum(mvn(g.means_[k, m], g.covariances_[k, m]).logpdf(Z[:, m])
                                                  for m in range(2)) for k in range(3)], axis=1)
    assert g.lower_bound_ == pytest.approx(lse(logp, axis=1).mean(), rel=1e-6)
    r = np.exp(logp - lse(logp, axis=1, keepdims=True))
    nk = r.sum(0)
    np.testing.assert_allclose(g.weights_, nk / nk.sum(), atol=1e-6)
    for k in range(3):
        for m in range(2):
            mk = r[:, k] @ Z[:, m] / nk[k]
            d = Z[:, m] - mk
            Sk = (r[:, k, None] * d).T @ d / nk[k] + reg * np.eye(4)
            np.testing.assert_allclose(g.means_[k, m], mk, atol=1e-5)
            np.testing.assert_allclose(g.covariances_[k, m], Sk, atol=1e-5)


def test_cloner_tracks_its_group_one_step_ahead_with_the_group_means():
    """Without switching, the reference for time + dt is the group's TP-GMM GMR mean at phase
    (time + dt) / D_g, D_g the group's mean demonstration duration, and suction follows the group's
    mean grasp window."""
    rng = np.random.default_rng(13)
    phase = np.linspace(0, 1, 30)
    pos, frames = [], []
    for k in range(6):
        F = yaw_frames(np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]) + rng.normal(0, 0.05, (2, 3)) * [1, 1, 0], np.zeros(2))
        pos.append(phase[:, None] * F[k % 2, :3, 3][None] + rng.normal(0, 0.003, (30, 3)))
        frames.append(F)
    pos, frames, lab = np.array(pos), np.array(frames), np.arange(6) % 2
    dur = np.array([2.0, 4.0, 3.0, 5.0, 1.0, 3.0])
    win = rng.uniform(0.1, 0.9, (6, 2))
    win.sort(axis=1)
    c = MultiModeCloner(2, n_components=3, switching=False).fit(pos, frames, dur, win, phase, labels=lab)
    for g in (0, 1):
        D = dur[lab == g].mean()
        on, off = win[lab == g].mean(axis=0)
        np.testing.assert_allclose(c.durations_[g], D)
        c.reset(g)
        for time in (0.0, 0.3, 0.9 * D, 1.5 * D):
            target, grasp, followed = c.step(np.zeros(3), frames[0], time, 0.1)
            ph = min((time + 0.1) / D, 1.0)
            assert followed == g and grasp == bool(on <= ph < off)
            np.testing.assert_allclose(target, c.models_[g].predict(frames[0], [ph])[0], rtol=1e-12, atol=1e-12)
