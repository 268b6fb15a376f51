"""Tests of StructuredCostIOC (Alg. 1, eq. 3.12, 3.17) and the unstructured GaussianTrajectoryModel."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from iocgym.agents import TrajectoryLearner, make
from iocgym.agents.structured_cost_ioc import GaussianTrajectoryModel, StructuredCostIOC
from iocgym.core.lqr import impedance_gains

T = 40
SIG_TAN, SIG_NOR = 0.15, 0.5


def _synthetic(n=30, seed=0):
    """Demos around a half circle of radius 10 with a known Frenet-frame covariance."""
    t = np.linspace(0, 1, T)
    ref = 10 * np.stack([np.cos(np.pi * t), np.sin(np.pi * t)], axis=1)
    tan = np.stack([-np.sin(np.pi * t), np.cos(np.pi * t)], axis=1)
    nor = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((n, T, 2))
    X = ref + SIG_TAN * e[..., :1] * tan + SIG_NOR * e[..., 1:] * nor
    return X, ref, tan


@pytest.fixture(scope="module")
def fitted():
    X, ref, tan = _synthetic()
    return StructuredCostIOC(n_iter=120, random_state=0).fit(X), X, ref, tan


def test_recovers_reference_and_keeps_the_frame_on_the_tangent(fitted):
    """Alg. 1 as the thesis configures it (15 samples, eigen floor decaying 0.94 / iteration).

    Its reference converges; its eigenvalues do not reach the maximum-likelihood ones here: on this
    half circle (true precisions 44 along the tangent, 4 along the normal) they settle at 1-3
    after 120-300 iterations, and which axis ends the stiffer one changed with the BLAS kernels and
    threads (median ratio 1.5 vs 3.2 for this seed; 0.6-6.7 over seeds 0-7).
    The Frenet precisions are therefore checked on ``eigen_update="profile"``
    (:func:`test_profile_update_reaches_the_generating_parameters`), which gets them within 25 %.
    """
    model, X, ref, tan = fitted
    assert isinstance(model, TrajectoryLearner)
    # the reference converges to the true curve (radius 10; end points fixed at the demo means).
    # 15-sample CEM stops short of the exact likelihood optimum, so the bound is loose (0.20-0.54
    # over seeds 0-7).
    assert np.sqrt(np.mean(np.sum((model.reference_ - ref) ** 2, axis=1))) < 0.6
    assert model.n_iter_converged_ < 100
    # the frame angle is the reference tangent's (eq. 3.12, deterministic conditional)
    vel = model.reference_velocity_
    np.testing.assert_allclose(np.cos(model.frame_angles_ - np.arctan2(vel[:, 1], vel[:, 0])), 1.0, atol=1e-9)
    # the learning curve decreases overall
    assert model.nll_curve_[-1] < model.nll_curve_[0]
    assert model.history_["reference"].shape == (model.n_iter_ + 1, T, 2)
    assert model.history_["sample_references"].shape == (model.n_iter_, 15, T, 2)


def test_profile_update_reaches_the_generating_parameters():
    """eigen_update='profile' (CEM over the reference, exact conditional eigenvalues) is tight."""
    X, ref, tan = _synthetic()
    model = make("structured-cost-ioc-profile", random_state=1, keep_history=False).fit(X)
    assert np.sqrt(np.mean(np.sum((model.reference_ - ref) ** 2, axis=1))) < 0.25
    inner = slice(5, T - 5)
    lam = model.principal_precisions_[inner]
    np.testing.assert_allclose(np.median(lam[:, 0]), 1 / SIG_TAN**2, rtol=0.4)
    np.testing.assert_allclose(np.median(lam[:, 1]), 1 / SIG_NOR**2, rtol=0.25)
    assert model.n_iter_converged_ < 100
    # Lambda_t^-1 has its minor axis along the tangent of the true curve (the stiff direction)
    vals, vecs = np.linalg.eigh(model.covariances_)
    cos_minor = np.abs(np.sum(vecs[inner, :, 0] * tan[inner], axis=1))
    assert np.all(cos_minor > np.cos(np.radians(15)))


def test_end_points_fixed_in_every_sample(fitted):
    model, X, _, _ = fitted
    samples = model.history_["sample_references"]
    np.testing.assert_allclose(samples[:, :, 0], np.broadcast_to(X[:, 0].mean(axis=0), samples[:, :, 0].shape), atol=1e-9)
    np.testing.assert_allclose(samples[:, :, -1], np.broadcast_to(X[:, -1].mean(axis=0), samples[:, :, -1].shape), atol=1e-9)


def test_log_likelihood_and_sampling_are_the_gaussian_boltzmann_model(fitted):
    model, X, _, _ = fitted
    expected = np.array([sum(multivariate_normal(model.reference_[t], model.covariances_[t]).logpdf(x[t])
                             for t in range(T)) for x in X[:3]])
    np.testing.assert_allclose(model.log_likelihood(X[:3]), expected, rtol=1e-10)
    S = model.sample(4000, rng=1)
    emp = np.einsum("ntd,nte->tde", S - model.reference_, S - model.reference_) / len(S)
    scale = np.sqrt(np.einsum("tii->t", model.covariances_))[:, None, None] ** 2
    assert np.max(np.abs(emp - model.covariances_) / scale) < 0.1


def test_impedance_gains_use_next_step_precision(fitted):
    model = fitted[0]
    K, D = model.impedance_gains(0.05, R=1e-3)
    K2, D2 = impedance_gains(np.concatenate([model.precisions_[1:], model.precisions_[-1:]]), 0.05, R=1e-3)
    np.testing.assert_array_equal(K, K2)
    np.testing.assert_array_equal(D, D2)
    assert K.shape == D.shape == (T, 2, 2)


def test_importance_partition_agrees_with_exact():
    X, ref, _ = _synthetic(n=12, seed=3)
    a = StructuredCostIOC(n_iter=80, partition="exact", keep_history=False, random_state=1).fit(X)
    b = StructuredCostIOC(n_iter=80, partition="importance", keep_history=False, random_state=1).fit(X)
    nll_a, nll_b = -a.score(X), -b.score(X)
    assert abs(nll_a - nll_b) < 0.05 * abs(nll_a) + 5.0
    for m in (a, b):
        assert np.sqrt(np.mean(np.sum((m.reference_ - ref) ** 2, axis=1))) < 0.6


def test_variants_run_and_seed_is_deterministic():
    X, _, _ = _synthetic(n=8, seed=4)
    kw = dict(n_iter=15, keep_history=False, random_state=5)
    for extra in ({"frame": "dirichlet"}, {"eigen_param": "linear"}, {"partition": "importance-trajectory"},
                  {"fix_start": False, "fix_end": False}, {"eigen_update": "profile", "frame": "dirichlet"}):
        m = StructuredCostIOC(**kw, **extra).fit(X)
        assert np.all(np.isfinite(m.precisions_)) and np.all(np.isfinite(m.reference_))
    a = StructuredCostIOC(**kw).fit(X)
    b = StructuredCostIOC(**kw).fit(X)
    np.testing.assert_array_equal(a.precisions_, b.precisions_)


def test_gaussian_model_is_per_step_mle():
    X, _, _ = _synthetic(n=10, seed=2)
    g = GaussianTrajectoryModel(reg_covar=1e-3).fit(X)
    np.testing.assert_allclose(g.reference_, X.mean(axis=0))
    scale = 0.5 * np.max(np.ptp(X.reshape(-1, 2), axis=0))
    for t in (0, 17, T - 1):
        np.testing.assert_allclose(g.covariances_[t], np.cov(X[:, t].T, bias=True) + 1e-3 * scale**2 * np.eye(2), rtol=1e-9)
    smooth = make("gaussian-trajectory-rbf").fit(X)
    assert np.all(np.linalg.eigvalsh(smooth.precisions_) > 0)


def test_bad_input():
    X, _, _ = _synthetic(n=5)
    with pytest.raises(ValueError, match="2-D"):
        StructuredCostIOC().fit(np.zeros((3, 10, 3)))
    bad = X.copy()
    bad[0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        StructuredCostIOC().fit(bad)
    with pytest.raises(ValueError, match="frame"):
        StructuredCostIOC(frame="global").fit(X)
    with pytest.raises(ValueError, match="partition"):
        StructuredCostIOC(partition="laplace").fit(X)
    with pytest.raises(ValueError, match="profile"):
        StructuredCostIOC(eigen_update="profile", eigen_param="linear").fit(X)
    with pytest.raises(ValueError, match="at least 2"):
        StructuredCostIOC().fit(X[:1])
    with pytest.raises(ValueError, match="not fitted"):
        StructuredCostIOC().log_likelihood(X)
    with pytest.raises(ValueError, match="steps"):
        GaussianTrajectoryModel().fit(X).log_likelihood(X[:, :10])


@pytest.mark.parametrize("smoothing_basis", [None, 9])
def test_gaussian_model_without_ridge_on_coinciding_demos(smoothing_basis):
    X, _, _ = _synthetic(n=1)
    with pytest.raises(ValueError, match="use reg_covar > 0"):
        GaussianTrajectoryModel(reg_covar=0.0, smoothing_basis=smoothing_basis).fit(np.repeat(X, 4, axis=0))


def test_sample_count_must_be_a_non_negative_integer():
    X, _, _ = _synthetic(n=10, seed=3)
    g = GaussianTrajectoryModel().fit(X)
    for bad in (2.7, -1, True):
        with pytest.raises(ValueError, match="n must be a non-negative integer"):
            g.sample(bad)
    assert g.sample(0, rng=0).shape == (0, T, 2)


def test_settings_of_the_cem_are_checked_before_any_work():
    X, _, _ = _synthetic(n=5)
    for bad, match in (({"n_samples": 1}, "n_samples must be an integer >= 2"),
                       ({"n_iter": 0}, "n_iter must be an integer >= 1"),
                       ({"eta": None}, "eta must be a finite number >= 0"),
                       ({"importance": "top"}, "unknown importance"),
                       ({"covariance_type": "spherical"}, "unknown covariance_type"),
                       ({"n_trajectories": None}, "n_trajectories must be an integer >= 2")):
        model = StructuredCostIOC(**bad)
        with pytest.raises(ValueError, match=match):
            model.fit(X)
        assert not hasattr(model, "reference_") and not hasattr(model, "offset_"), bad
    with pytest.raises(ValueError, match="smoothing_basis must be an integer >= 1"):
        GaussianTrajectoryModel(smoothing_basis=2.7).fit(X)


def test_a_failed_refit_leaves_the_previous_fit_intact():
    import pickle

    X, _, _ = _synthetic(n=6, seed=1)
    model = StructuredCostIOC(n_iter=3, n_trajectories=20, random_state=0).fit(X)
    before = {k: v for k, v in vars(model).items() if k.endswith("_") and isinstance(v, np.ndarray)}
    scale = model.scale_
    with pytest.raises(ValueError, match="n_samples"):
        model.set_params(n_samples=1).fit(3 * X[:, ::2])
    assert model.scale_ == scale
    for k, v in before.items():
        np.testing.assert_array_equal(getattr(model, k), v)
    assert not any(k.startswith("_X") or k == "_proposal" for k in vars(model))
    pickle.loads(pickle.dumps(model))  # no working state (closures) left behind


# ---------------------------------------------------------------- partition functions against scipy

_S2 = 1.5**2  # proposal_scale^2 (the default)
_RELVAR = (_S2 / np.sqrt(2 * _S2 - 1)) ** 2 - 1  # Var_r[p / r] for r = N(0, s^2 Sigma), p = N(0, Sigma) in 2-D


def _partition_at_fixed_theta(partition, K, steps, seed=0):
    """log Z estimate of a model whose proposal r is centred at one fixed decoded theta (a half circle
    with log-linear, anisotropic eigenvalues), and the decoded theta itself."""
    from iocgym.core.cem import FactorizedProposal, GaussianProposal
    from iocgym.core.rbf import RBFBasis

    m = StructuredCostIOC(partition=partition, n_trajectories=K)
    phase = np.linspace(0, 1, steps)
    m.basis_ = RBFBasis(9)
    m._Phi, m._dPhi = m.basis_.features(phase), m.basis_.derivative(phase)
    m.constraints_ = None
    m._rng = np.random.default_rng(seed)
    W = m.basis_.fit(np.stack([np.cos(np.pi * phase), np.sin(np.pi * phase)], axis=1), phase)
    E = np.zeros((10, 2))
    E[:9] = np.log([40.0, 2.0])
    E[9] = [1.0, -0.5]
    prop = FactorizedProposal([("reference", GaussianProposal(W.ravel(), 1.0)), ("frame", GaussianProposal(W.ravel(), 1.0)),
                               ("eigen", GaussianProposal(E.ravel(), 1.0))])
    m._refresh_r(prop)
    dec = m._decode(prop.unpack(prop.mode()[None]))
    return m._log_partition(dec)[0], dec


def _scipy_log_partition(dec):
    """sum_t log int exp(-1/2 x^T Lambda_t x) dx = sum_t -log N(0; 0, Lambda_t^-1), Lambda_t = R diag(lam) R^T."""
    total = 0.0
    for a, lam in zip(dec["angles"][0], dec["lam"][0]):
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        total -= multivariate_normal(np.zeros(2), np.linalg.inv(R @ np.diag(lam) @ R.T)).logpdf(np.zeros(2))
    return total


def test_exact_log_partition_is_the_gaussian_normalizer():
    """partition="exact" (footnote 1) equals scipy's Gaussian normalizers to 1e-12."""
    est, dec = _partition_at_fixed_theta("exact", 2, 20)
    assert np.ptp(dec["lam"][0, :, 0]) > 1.0  # eigenvalues vary along the path
    assert est == pytest.approx(_scipy_log_partition(dec), rel=1e-12, abs=1e-12)


def test_step_factorized_importance_log_partition_within_three_standard_errors():
    """partition="importance": K = 20000 draws of r, per-step estimates; SE = sqrt(T Var[p/r] / K) in closed form."""
    steps, K = 20, 20_000
    est, dec = _partition_at_fixed_theta("importance", K, steps)
    assert abs(est - _scipy_log_partition(dec)) < 3 * np.sqrt(steps * _RELVAR / K)


def test_trajectory_importance_log_partition_within_three_standard_errors():
    """partition="importance-trajectory" (Alg. 1 literally) on 8 curved, anisotropic steps (the cross term
    Lambda_12 matters): SE = sqrt(((1 + Var[p/r])^T - 1) / K)."""
    steps, K = 8, 20_000
    est, dec = _partition_at_fixed_theta("importance-trajectory", K, steps)
    assert np.ptp(np.sin(2 * dec["angles"][0])) > 1.0  # Lambda_t's off-diagonal changes sign along the path
    assert abs(est - _scipy_log_partition(dec)) < 3 * np.sqrt(((1 + _RELVAR) ** steps - 1) / K)


def test_sampled_objective_tracks_the_exact_nll_at_every_proposal_mean():
    """Alg. 1 with K = 10000 perturbed trajectories: at each iteration's proposal mean (r centred there), the
    importance objective minus the exact NLL is D (log Z_hat - log Z), within 4 closed-form standard errors."""
    X, _, _ = _synthetic(n=12, seed=3)
    K = 10_000
    m = StructuredCostIOC(n_iter=4, partition="importance", n_trajectories=K, keep_history=False, random_state=0).fit(X)
    se = X.shape[0] * np.sqrt(T * _RELVAR / K)
    assert np.max(np.abs(m.loss_curve_ - m.nll_curve_)) < 4 * se


def test_exact_nll_curve_ends_at_the_scipy_nll_of_the_final_cost():
    """nll_curve_[-1] (normalized units) = -sum_{i,t} log N(x_t^i; x^r_t, Lambda_t^-1) (scipy, data units)
    minus the change of variables D T log(scale^2)."""
    X, _, _ = _synthetic(n=6, seed=5)
    m = StructuredCostIOC(n_iter=5, partition="exact", keep_history=False, random_state=0).fit(X)
    nll = -sum(multivariate_normal(m.reference_[t], m.covariances_[t]).logpdf(X[:, t]).sum() for t in range(T))
    assert m.nll_curve_[-1] == pytest.approx(nll - X.shape[0] * T * np.log(m.scale_**2), rel=1e-10)
    np.testing.assert_allclose(m.loss_curve_, m.nll_curve_, rtol=1e-12)


def test_dirichlet_frame_is_a_convex_combination_of_the_reference_and_the_demonstrations():
    """3.5.1: omega_alpha = pi_0 omega + sum_j pi_j omega_j, pi on the simplex, omega_j the demonstrations'
    least-squares RBF fits (np.linalg.lstsq); found back by non-negative least squares with sum(pi) = 1."""
    from scipy.optimize import nnls

    X, _, _ = _synthetic(n=5, seed=6)
    m = StructuredCostIOC(n_iter=6, frame="dirichlet", keep_history=False, random_state=0).fit(X)
    Phi = m.basis_.features(m.phase_)
    anchors = [np.linalg.lstsq(Phi, (x - m.offset_) / m.scale_, rcond=None)[0] for x in X]
    A = np.stack([m.coef_["reference"].ravel()] + [a.ravel() for a in anchors], axis=1)
    big = 1e4
    pi, resid = nnls(np.vstack([A, big * np.ones((1, A.shape[1]))]), np.r_[m.coef_["frame"].ravel(), big])
    assert resid < 1e-8 * np.abs(A).max()
    assert pi.sum() == pytest.approx(1.0, abs=1e-9) and pi[0] > 0.05
