"""Inference of the associative VAE (thesis 5.4, eq. 5.13-5.14) against independent truth, on small
untrained networks (no fitting): the encoder/decoder maps against direct forward passes, the Monte Carlo
integral of eq. 5.13 against its closed form for a decoder quadratic in z, and eq. 5.14's objective
-log p0(z) + eta ||x_obs(z) - x~_obs||^2 evaluated here at the returned latent, at the encoder's guess and
at random prior latents."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_limits
from torch import nn

from iocgym.agents.assoc_vae import MOTION_DIM, AssocVAE, _AssocNet


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    with threadpool_limits(1):
        yield


class _Square(nn.Module):
    def forward(self, x):
        return x**2


def _model(latent=3, seed=0, decoder_gain=8.0, logvar_bias=None):
    """An AssocVAE with fixed random weights; the image decoder's last layer is amplified so that the
    decoded image depends strongly on z."""
    m = AssocVAE(latent_dim=latent, image_hidden=(32, 16), motion_hidden=(16, 8), n_threads=1)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = _AssocNet(latent, (32, 16), (16, 8)).eval()
    with torch.no_grad():
        net.image_decoder[-1].weight.mul_(decoder_gain)
        if logvar_bias is not None:
            net.image_encoder[-1].bias[latent:] = logvar_bias
    rng = np.random.default_rng(seed)
    m.net_ = net
    m.motion_mean_ = rng.normal(size=MOTION_DIM)
    m.motion_scale_ = rng.uniform(0.5, 2.0, MOTION_DIM)
    return m


def _decode(m, z):
    """sigmoid(image decoder) in float64 numpy, (n, 784)."""
    with torch.no_grad():
        return torch.sigmoid(m.net_.image_decoder(torch.as_tensor(np.atleast_2d(z), dtype=torch.float32))).double().numpy()


def _objective(m, z, img, mask, eta):
    rec = _decode(m, z)[:, mask.reshape(-1)]
    return 0.5 * np.sum(np.atleast_2d(z) ** 2, axis=1) + eta * np.sum((rec - img.reshape(-1)[mask.reshape(-1)]) ** 2, axis=1)


def _images(m, n, seed):
    z = np.random.default_rng(seed).normal(size=(n, m.latent_dim))
    return _decode(m, z).reshape(n, 28, 28).astype(np.float32), z


def test_encode_decode_and_predict_are_the_networks_of_eq_5_13():
    m = _model()
    k = m.latent_dim
    X, _ = _images(m, 5, 1)
    M = np.random.default_rng(2).normal(size=(5, MOTION_DIM)) * 3
    with torch.no_grad():
        h = m.net_.image_encoder(torch.from_numpy(X.reshape(5, -1)))
        mu_v, lv_v = h[:, :k].double().numpy(), h[:, k:].clamp(-12, 8).double().numpy()
        g = m.net_.motion_encoder(torch.from_numpy(((M - m.motion_mean_) / m.motion_scale_).astype(np.float32)))
        mu_m = g[:, :k].double().numpy()
        motion = m.net_.motion_decoder(torch.from_numpy(mu_v.astype(np.float32))).double().numpy()
    mu, lv = m.encode_images(X)
    np.testing.assert_allclose(mu, mu_v, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(lv, lv_v, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(m.encode_motions(M)[0], mu_m, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(m.decode_images(mu).reshape(5, -1), _decode(m, mu), rtol=1e-6, atol=1e-7)
    expected = motion * m.motion_scale_ + m.motion_mean_  # the raw coefficients
    np.testing.assert_allclose(m.predict(X), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(m.decode_motions(mu), expected, rtol=1e-5, atol=1e-5)


def test_monte_carlo_prediction_is_the_expectation_over_the_image_posterior():
    """With a motion decoder W z^2 + b, E_{z ~ N(mu, diag sigma^2)}[decoder] = W (mu^2 + sigma^2) + b:
    predict(n_samples=N) must match it within 5 Monte Carlo standard errors (Var z_j^2 = 2 s^4 + 4 mu^2 s^2),
    and n_samples=0 decodes the mean."""
    m = _model(latent=3, logvar_bias=1.0)  # sigma^2 ~ e, far from both 1 and sigma
    lin = nn.Linear(3, MOTION_DIM)
    with torch.no_grad():
        lin.weight.copy_(torch.from_numpy(np.random.default_rng(3).normal(0, 0.5, (MOTION_DIM, 3)).astype(np.float32)))
        lin.bias.zero_()
    m.net_.motion_decoder = nn.Sequential(_Square(), lin)
    W = lin.weight.detach().double().numpy()
    X, _ = _images(m, 3, 4)
    with torch.no_grad():  # the encoder's raw output: mean and log-variance halves
        h = m.net_.image_encoder(torch.from_numpy(X.reshape(3, -1))).double().numpy()
    mu, lv = h[:, :3], h[:, 3:]
    assert np.all(np.abs(lv - 1.0) < 0.8)  # inside any sane clamp of the log-variance
    np.testing.assert_allclose(np.column_stack(m.encode_images(X)), h, rtol=1e-6, atol=1e-6)
    s2 = np.exp(lv)
    np.testing.assert_allclose(m.predict(X), (mu**2 @ W.T) * m.motion_scale_ + m.motion_mean_, rtol=1e-5, atol=1e-5)
    N = 20000
    got = m.predict(X, n_samples=N, random_state=0)
    expect = ((mu**2 + s2) @ W.T) * m.motion_scale_ + m.motion_mean_
    se = np.sqrt((2 * s2**2 + 4 * mu**2 * s2) @ (W.T**2) / N) * m.motion_scale_
    assert np.all(np.abs(got - expect) < 5 * se + 1e-5), np.max(np.abs(got - expect) / se)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_occluded_inference_returns_the_latent_whose_eq_5_14_cost_it_reports(seed):
    """The returned cost is -log p0(z) + eta sum_obs (x(z) - x~)^2 (up to the constant of log p0) at the
    returned z, computed here; it is no worse than the encoder's guess (the search's start, whose cost
    history_cost[0] is) and than any of 500 random prior latents; the guess is the encoder mean of the
    input with the unobserved pixels set to 0."""
    m = _model(seed=seed)
    X, z_true = _images(m, 1, 10 + seed)
    img = X[0]
    mask = np.ones((28, 28), bool)
    r, c = divmod(seed % 4, 2)
    mask[14 * r:14 * (r + 1), 14 * c:14 * (c + 1)] = False
    eta = 3.0
    res = m.infer_occluded(img, mask, n_iter=8, n_samples=16, eta=eta, random_state=seed)
    assert res.cost == pytest.approx(_objective(m, res.z, img, mask, eta)[0], rel=1e-5, abs=1e-5)
    with torch.no_grad():
        h = m.net_.image_encoder(torch.from_numpy(np.where(mask, img, 0.0).reshape(1, -1).astype(np.float32)))
    np.testing.assert_allclose(res.z0, h[0, :m.latent_dim].double().numpy(), rtol=1e-6, atol=1e-6)
    j0 = _objective(m, res.z0, img, mask, eta)[0]
    assert res.history_cost[0] == pytest.approx(j0, rel=1e-5, abs=1e-5)
    assert res.cost <= j0 + 1e-9
    assert res.cost <= res.history_cost.min() + 1e-9
    Z = np.random.default_rng(seed).normal(size=(500, m.latent_dim))
    assert res.cost <= _objective(m, Z, img, mask, eta).min()
    np.testing.assert_allclose(res.image.reshape(-1), _decode(m, res.z)[0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(res.motion, m.decode_motions(res.z[None])[0], rtol=1e-6)


def test_only_the_observed_pixels_enter_the_occluded_inference():
    """Eq. 5.14 sees x~ on the observed pixels only: changing the hidden ones changes nothing."""
    m = _model(seed=4)
    X, _ = _images(m, 1, 20)
    mask = np.ones((28, 28), bool)
    mask[:, 14:] = False
    other = X[0].copy()
    other[~mask] = np.random.default_rng(0).uniform(0, 1, (~mask).sum())
    a = m.infer_occluded(X[0], mask, n_iter=5, n_samples=12, eta=2.0, random_state=3)
    b = m.infer_occluded(other, mask, n_iter=5, n_samples=12, eta=2.0, random_state=3)
    np.testing.assert_array_equal(a.z0, b.z0)
    np.testing.assert_array_equal(a.z, b.z)
    assert a.cost == b.cost
    np.testing.assert_array_equal(b.completed[mask], other[mask])
