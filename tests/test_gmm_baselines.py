"""Tests of the GMM image -> motion baselines (thesis 5.6.2): Gaussian mixture regression against
the conditional of a single Gaussian written with its precision matrix, brute-force numerical
integration on tiny mixtures, and ridge regression (a one-component full GMM is exactly ridge)."""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits
from scipy.stats import multivariate_normal

from iocgym.agents import ImageToMotion, make
from iocgym.agents.baselines.gmm import GMMImageToMotion, gmr_predict


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Small matrices: a single BLAS thread avoids oversubscribing a shared machine."""
    with threadpool_limits(1):
        yield


def _random_cov(rng, d):
    A = rng.normal(size=(d, d))
    return A @ A.T + 0.5 * np.eye(d)


def test_gmr_single_gaussian_is_the_closed_form_conditional():
    rng = np.random.default_rng(0)
    p, q = 4, 3
    mu = rng.normal(size=p + q)
    S = _random_cov(rng, p + q)
    X = rng.normal(size=(6, p))
    got = gmr_predict(np.ones(1), mu[None], S[None], X, p)
    # E[y | x] = mu_y - Lambda_yy^{-1} Lambda_yx (x - mu_x), Lambda = S^{-1}
    L = np.linalg.inv(S)
    expect = mu[p:] - (np.linalg.solve(L[p:, p:], L[p:, :p]) @ (X - mu[:p]).T).T
    np.testing.assert_allclose(got, expect, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("covariance_type", ["full", "diag"])
def test_gmr_tiny_mixture_brute_force(covariance_type):
    rng = np.random.default_rng(1)
    K, p = 3, 2
    w = np.array([0.5, 0.3, 0.2])
    mus = rng.normal(scale=1.5, size=(K, p + 1))
    if covariance_type == "full":
        covs = np.stack([_random_cov(rng, p + 1) * 0.5 for _ in range(K)])
        full = covs
    else:
        covs = rng.uniform(0.3, 1.5, size=(K, p + 1))
        full = np.stack([np.diag(c) for c in covs])
    X = rng.normal(size=(5, p))
    got = gmr_predict(w, mus, covs, X, p, covariance_type)
    # E[y | x] = int y p(x, y) dy / int p(x, y) dy on a fine grid
    y = np.linspace(-15, 15, 30001)
    for i, x in enumerate(X):
        pts = np.column_stack([np.tile(x, (y.size, 1)), y])
        dens = sum(w[k] * multivariate_normal(mus[k], full[k]).pdf(pts) for k in range(K))
        expect = np.trapezoid(y * dens, y) / np.trapezoid(dens, y)
        assert got[i, 0] == pytest.approx(expect, abs=1e-6)


def test_one_component_full_gmm_is_ridge_regression():
    from sklearn.linear_model import Ridge

    rng = np.random.default_rng(2)
    n = 120
    Xv = rng.uniform(0, 1, size=(n, 784))
    W = rng.normal(scale=0.05, size=(784, 147))
    Xm = Xv @ W + rng.normal(scale=0.01, size=(n, 147))
    reg = 1e-2
    model = GMMImageToMotion("full", n_components_grid=(1,), n_init=1, reg_covar=reg, random_state=0).fit(Xv, Xm)
    assert isinstance(model, ImageToMotion)
    Xt = rng.uniform(0, 1, size=(7, 784))
    # the ML covariance (divide by n) + reg I gives ridge with alpha = n reg
    expect = Ridge(alpha=n * reg).fit(Xv, Xm).predict(Xt)
    np.testing.assert_allclose(model.predict(Xt), expect, rtol=1e-6, atol=1e-8)


def test_bic_selection_pca_and_registry():
    rng = np.random.default_rng(3)
    n = 150
    lab = rng.integers(0, 3, n)
    centres_v = rng.uniform(0, 1, size=(3, 784))
    centres_m = rng.normal(size=(3, 147))
    Xv = np.clip(centres_v[lab] + rng.normal(scale=0.05, size=(n, 784)), 0, 1)
    Xm = centres_m[lab] + rng.normal(scale=0.05, size=(n, 147))
    m = GMMImageToMotion("diag", n_components_grid=(1, 3, 6), n_init=1, random_state=0).fit(Xv, Xm)
    assert set(m.bic_) == {1, 3, 6} and m.n_components_ == min(m.bic_, key=m.bic_.get)
    assert m.n_components_ >= 3
    test_lab = rng.integers(0, 3, 20)
    Xt = np.clip(centres_v[test_lab] + rng.normal(scale=0.05, size=(20, 784)), 0, 1)
    np.testing.assert_allclose(m.predict(Xt), centres_m[test_lab], atol=0.05)
    p = make("gmm-diag-pca", quick=True).fit(Xv.reshape(n, 28, 28), Xm)
    assert p.n_image_features_ < 784 and p.n_motion_features_ < 147
    assert p.predict(Xt).shape == (20, 147)
    with pytest.raises(ValueError, match="covariance_type"):
        GMMImageToMotion("spherical").fit(Xv, Xm)
    with pytest.raises(ValueError, match="motions"):
        GMMImageToMotion().fit(Xv, Xm[:, :10])


def test_set_params_and_parameter_validation():
    m = GMMImageToMotion("diag")
    assert m.set_params(n_init=3, random_state=5) is m
    assert m.get_params()["n_init"] == 3 and m.random_state == 5
    with pytest.raises(ValueError, match="unknown parameter 'bogus'"):
        m.set_params(bogus=1)
    rng = np.random.default_rng(4)
    Xv, Xm = rng.uniform(0, 1, size=(12, 784)), rng.normal(size=(12, 147))
    for bad in ((1.7,), (0,), (2, -1), (True,)):
        with pytest.raises(ValueError, match="n_components_grid must hold positive integers"):
            GMMImageToMotion("diag", n_components_grid=bad).fit(Xv, Xm)
    for bad in (0, -1, 2.5):
        with pytest.raises(ValueError, match="max_fit_samples must be a positive integer or None"):
            GMMImageToMotion("diag", n_components_grid=(1,), max_fit_samples=bad).fit(Xv, Xm)


@pytest.mark.parametrize("pca_variance", [None, 0.9])
def test_predict_on_an_empty_batch(pca_variance):
    rng = np.random.default_rng(5)
    Xv, Xm = rng.uniform(0, 1, size=(20, 784)), rng.normal(size=(20, 147))
    m = GMMImageToMotion("diag", pca_variance=pca_variance, n_components_grid=(1,), n_init=1).fit(Xv, Xm)
    assert m.predict(np.zeros((0, 784))).shape == (0, 147)
    assert m.predict(np.zeros((0, 28, 28))).shape == (0, 147)


def test_a_failed_refit_leaves_the_fit_intact():
    rng = np.random.default_rng(0)
    images, motions = rng.random((40, 28, 28)), rng.normal(size=(40, 147))
    m = GMMImageToMotion(covariance_type="diag", n_components_grid=(1, 2), pca_variance=0.9, random_state=0)
    m.fit(images, motions)
    before = m.predict(images[:3])
    pca, bic = m.image_pca_, dict(m.bic_)
    with pytest.raises(ValueError, match="no grid value fits 5 samples"):
        m.set_params(n_components_grid=(10, 20)).fit(images[:5], motions[:5])
    assert m.image_pca_ is pca and m.bic_ == bic
    np.testing.assert_array_equal(m.predict(images[:3]), before)


def test_predict_is_sklearn_pca_and_mixture_with_the_gaussian_conditional_written_out():
    """The fitted pipeline against its parts rebuilt here: scikit-learn PCAs (99 % -> here 90 % of each
    modality's variance) fitted on the same data, the selected sklearn mixture's parameters, and per
    component the conditional mu_m + S_mv S_vv^-1 (f_v - mu_v) weighted by pi_k N(f_v; mu_v, S_vv)
    (scipy), mapped back through the motion PCA."""
    from scipy.special import logsumexp
    from sklearn.decomposition import PCA

    rng = np.random.default_rng(6)
    n = 120
    lab = rng.integers(0, 2, n)
    Xv = np.clip(rng.uniform(0, 1, (2, 784))[lab] + rng.normal(0, 0.05, (n, 784)), 0, 1)
    latent = rng.normal(size=(n, 3))
    Xm = rng.normal(size=(2, 147))[lab] + latent @ rng.normal(size=(3, 147)) + 0.3 * Xv[:, :3] @ rng.normal(size=(3, 147))
    m = GMMImageToMotion("full", pca_variance=0.9, n_components_grid=(2,), n_init=1, reg_covar=1e-2,
                         random_state=0).fit(Xv, Xm)
    pv, pm = PCA(0.9, svd_solver="full").fit(Xv), PCA(0.9, svd_solver="full").fit(Xm)
    assert m.n_image_features_ == pv.n_components_ and m.n_motion_features_ == pm.n_components_
    g = m.gmm_
    p = pv.n_components_
    Xt = np.clip(rng.uniform(0, 1, (2, 784))[[0, 1, 1]] + rng.normal(0, 0.05, (3, 784)), 0, 1)
    F = pv.transform(Xt)
    expect = []
    for f in F:
        logr, cond = [], []
        for k in range(2):
            mu, S = g.means_[k], g.covariances_[k]
            logr.append(np.log(g.weights_[k]) + multivariate_normal(mu[:p], S[:p, :p]).logpdf(f))
            cond.append(mu[p:] + S[p:, :p] @ np.linalg.solve(S[:p, :p], f - mu[:p]))
        r = np.exp(np.array(logr) - logsumexp(logr))
        expect.append(r @ np.array(cond))
    np.testing.assert_allclose(m.predict(Xt), pm.inverse_transform(np.array(expect)), rtol=1e-6, atol=1e-6)


def test_one_component_mixture_is_the_ml_gaussian_of_the_concatenated_pca_scores():
    """The mixture is fitted on [PCA_v(x_v), PCA_m(x_m)] (scikit-learn PCAs, refitted here): with one
    component its mean and covariance are the scores' sample mean and ML covariance + reg_covar I."""
    from sklearn.decomposition import PCA

    rng = np.random.default_rng(7)
    n = 80
    Xv = rng.uniform(0, 1, (n, 784)) ** 3
    Xm = Xv[:, :5] @ rng.normal(size=(5, 147)) + rng.normal(0, 0.1, (n, 147))
    m = GMMImageToMotion("full", pca_variance=0.8, n_components_grid=(1,), n_init=1, reg_covar=1e-3).fit(Xv, Xm)
    F = np.concatenate([PCA(0.8, svd_solver="full").fit_transform(Xv), PCA(0.8, svd_solver="full").fit_transform(Xm)], axis=1)
    np.testing.assert_allclose(m.gmm_.means_[0], F.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(m.gmm_.covariances_[0], np.cov(F.T, bias=True) + 1e-3 * np.eye(F.shape[1]),
                               rtol=1e-7, atol=1e-9)
