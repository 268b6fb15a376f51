"""Tests of the associative VAE (thesis 5.4, eq. 5.11-5.14).

Truth is independent of the model: the KL closed form of two Gaussians written with full
matrices and a Monte Carlo estimate; the per-pixel mean image as the reconstruction baseline;
a synthetic image/motion data set (rendered curves, motions a fixed nonlinear map of the pen
path fitted by RBFs) so these tests do not depend on the dataset generator.
"""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits
import torch
from scipy.stats import multivariate_normal, norm

from iocgym.agents import ImageToMotion, make
from iocgym.agents.assoc_vae import IMAGE_DIM, MOTION_DIM, AssocVAE, AssocVAEEnsemble, _AssocNet, kl_divergence, kl_to_standard_normal, quadrant_keep_masks, symmetric_kl
from iocgym.core.rbf import RBFBasis
from iocgym.datasets.letters import render_image


@pytest.fixture(autouse=True, scope="module")
def _one_blas_thread():
    """Small matrices: a single BLAS thread avoids oversubscribing a shared machine."""
    with threadpool_limits(1):
        yield


def _kl_full(m1, S1, m2, S2):
    """KL[N(m1, S1) || N(m2, S2)] with full matrices (the textbook closed form)."""
    k = m1.size
    S2i = np.linalg.inv(S2)
    d = m2 - m1
    return 0.5 * (np.trace(S2i @ S1) + d @ S2i @ d - k + np.log(np.linalg.det(S2) / np.linalg.det(S1)))


def test_symmetric_kl_closed_form_and_monte_carlo():
    rng = np.random.default_rng(0)
    k = 3
    mu1, mu2 = rng.normal(size=(2, 4, k))
    lv1, lv2 = rng.normal(scale=0.7, size=(2, 4, k))
    got = symmetric_kl(*(torch.tensor(a) for a in (mu1, lv1, mu2, lv2))).numpy()
    closed = [
        _kl_full(mu1[i], np.diag(np.exp(lv1[i])), mu2[i], np.diag(np.exp(lv2[i])))
        + _kl_full(mu2[i], np.diag(np.exp(lv2[i])), mu1[i], np.diag(np.exp(lv1[i])))
        for i in range(4)
    ]
    np.testing.assert_allclose(got, closed, rtol=1e-10)
    # Monte Carlo: E_p[log p - log q] + E_q[log q - log p]
    n = 200_000
    for i in range(2):
        p = multivariate_normal(mu1[i], np.diag(np.exp(lv1[i])))
        q = multivariate_normal(mu2[i], np.diag(np.exp(lv2[i])))
        xp = p.rvs(n, random_state=rng)
        xq = q.rvs(n, random_state=rng)
        a, b = p.logpdf(xp) - q.logpdf(xp), q.logpdf(xq) - p.logpdf(xq)
        est = a.mean() + b.mean()
        se = np.sqrt(a.var() / n + b.var() / n)
        assert abs(est - got[i]) < 4 * se, (est, got[i], se)
    # zero for identical encodings, symmetric in its arguments
    t = torch.tensor(mu1), torch.tensor(lv1)
    assert torch.allclose(symmetric_kl(*t, *t), torch.zeros(4, dtype=torch.float64))
    swapped = symmetric_kl(torch.tensor(mu2), torch.tensor(lv2), torch.tensor(mu1), torch.tensor(lv1)).numpy()
    np.testing.assert_allclose(swapped, got)
    # the one-way KL (occlusion_weight's term) against the same closed form; its two directions sum to the symmetric one
    one_way = kl_divergence(*(torch.tensor(a) for a in (mu1, lv1, mu2, lv2))).numpy()
    np.testing.assert_allclose(one_way, [_kl_full(mu1[i], np.diag(np.exp(lv1[i])), mu2[i], np.diag(np.exp(lv2[i])))
                                         for i in range(4)], rtol=1e-10)
    other_way = kl_divergence(*(torch.tensor(a) for a in (mu2, lv2, mu1, lv1))).numpy()
    np.testing.assert_allclose(one_way + other_way, got, rtol=1e-10)
    # KL to N(0, I) against the full-matrix closed form
    kl0 = kl_to_standard_normal(torch.tensor(mu1), torch.tensor(lv1)).numpy()
    np.testing.assert_allclose(kl0, [_kl_full(mu1[i], np.diag(np.exp(lv1[i])), np.zeros(k), np.eye(k))
                                     for i in range(4)], rtol=1e-10)


def _curve(kind: int, p: np.ndarray, T: int = 60) -> np.ndarray:
    t = np.linspace(0.0, 1.0, T)
    if kind == 0:
        a = 2 * np.pi * t
        xy = np.stack([np.cos(a) * (1 + 0.3 * p[0]), np.sin(a) * (1 - 0.3 * p[0])], 1)
    elif kind == 1:
        xy = np.stack([t, np.abs(((t * (3 + p[1])) % 1) - 0.5)], 1)
    elif kind == 2:
        xy = np.where(t[:, None] < 0.5, np.stack([np.zeros_like(t), 1 - 2 * t], 1), np.stack([2 * t - 1, np.zeros_like(t)], 1))
    else:
        a = 4 * np.pi * t
        xy = np.stack([t * np.cos(a), t * np.sin(a)], 1)
    th = 0.4 * p[2]
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    return xy @ R.T


def synthetic_pairs(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rendered curves (4 shape families) and 7-'joint' RBF motions (20 RBFs + linear term, joint-major)."""
    rng = np.random.default_rng(seed)
    A = np.random.default_rng(123).standard_normal((2, 7)) * 0.3  # the same "kinematics" for every split
    basis = RBFBasis(20)
    labels = rng.integers(0, 4, n)
    images, motions = [], []
    for kind in labels:
        xy = _curve(int(kind), rng.uniform(-1, 1, 3))
        images.append(render_image([xy]))
        q = np.tanh((xy / np.abs(xy).max()) @ A) + 0.2
        motions.append(basis.fit(q, ridge=1e-3).T.reshape(-1))
    return np.asarray(images, np.float32), np.asarray(motions), labels


@pytest.fixture(scope="module")
def data():
    return synthetic_pairs(500, 0), synthetic_pairs(150, 1)


@pytest.fixture(scope="module")
def model(data):
    (X, M, _), _ = data
    return AssocVAE(latent_dim=4, assoc_weight=1.0, image_hidden=(128, 64), motion_hidden=(64, 32), lr=2e-3,
                    max_epochs=40, patience=8, n_threads=1, random_state=0).fit(X, M)


def test_elbo_gradient_flows_through_both_encoders(data):
    (X, M, _), _ = data
    vae = AssocVAE(latent_dim=3, image_hidden=(32, 16), motion_hidden=(32, 16), max_epochs=1, n_threads=1).fit(X[:64], M[:64])
    net = vae.net_
    xv = torch.from_numpy(X[:16].reshape(16, -1))
    xm = torch.from_numpy(vae._scale(M[:16]))
    # the association term alone reaches both encoders and neither decoder
    net.zero_grad()
    assoc = symmetric_kl(*net.encode_image(xv), *net.encode_motion(xm)).mean()
    assoc.backward()
    for enc in (net.image_encoder, net.motion_encoder):
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in enc.parameters())
    for dec in (net.image_decoder, net.motion_decoder):
        assert all(p.grad is None or p.grad.abs().sum() == 0 for p in dec.parameters())
    # the whole objective of eq. 5.12 reaches all four networks
    net.zero_grad()
    vae.loss(X[:16], M[:16]).backward()
    for part in (net.image_encoder, net.motion_encoder, net.image_decoder, net.motion_decoder):
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())


def test_trained_model_beats_mean_image_and_mean_motion(model, data):
    (X, M, _), (Xt, Mt, _) = data
    assert isinstance(model, ImageToMotion)
    rec = model.reconstruct_images(Xt)
    mse_model = float(np.mean((rec - Xt) ** 2))
    mse_mean = float(np.mean((X.mean(axis=0) - Xt) ** 2))
    assert mse_model < 0.5 * mse_mean, (mse_model, mse_mean)
    pred = model.predict(Xt)
    assert pred.shape == (len(Xt), 147)
    err = np.linalg.norm(pred - Mt, axis=1).mean()
    err_mean = np.linalg.norm(M.mean(axis=0) - Mt, axis=1).mean()
    assert err < 0.7 * err_mean, (err, err_mean)
    assert model.history_["val_loss"].size == model.n_epochs_ and 0 <= model.best_epoch_ < model.n_epochs_
    # batching does not change the result; Monte Carlo eq. 5.13 stays near the mean decode
    np.testing.assert_allclose(np.concatenate([model.predict(Xt[:7]), model.predict(Xt[7:])]), pred, rtol=1e-5, atol=1e-5)
    mc = model.predict(Xt[:10], n_samples=30)
    assert np.linalg.norm(mc - Mt[:10], axis=1).mean() < err_mean


def test_occluded_inference_leaves_input_unchanged(model, data):
    _, (Xt, _, _) = data
    img = Xt[3].copy()
    ref = img.copy()
    mask = np.ones((28, 28), bool)
    mask[:14, 14:] = False
    mask_ref = mask.copy()
    res = model.infer_occluded(img, mask, n_iter=6, n_samples=10)
    assert np.array_equal(img, ref) and np.array_equal(mask, mask_ref)
    ro = ref.copy()
    ro.setflags(write=False)
    model.infer_occluded(ro, mask, n_iter=2, n_samples=5)
    assert res.image.shape == (28, 28) and res.motion.shape == (147,)
    assert res.history_images.shape == (7, 28, 28) and res.history_cost.shape == (7,)
    # the completed image is the input where observed and the decoded image where blanked
    np.testing.assert_array_equal(res.completed[mask], ref[mask].astype(np.float32))
    np.testing.assert_array_equal(res.completed[~mask], res.image[~mask])
    # CEM keeps the best: never worse than the encoder's guess under eq. 5.14
    assert res.cost <= res.history_cost[0] + 1e-9
    with pytest.raises(ValueError, match="mask"):
        model.infer_occluded(img, mask.astype(float))


def _eq_5_14_minimum(model, img, mask, eta=1.0, starts=8, steps=300):
    """The minimum of eq. 5.14 by gradient descent (Adam on the latent through the decoder), multi-start."""
    gen = torch.Generator().manual_seed(0)
    z = torch.randn(starts, model.latent_dim, generator=gen, requires_grad=True)
    x = torch.from_numpy(img.reshape(-1)[mask.reshape(-1)].astype(np.float32))
    obs = torch.from_numpy(mask.reshape(-1))
    dec = model.net_.image_decoder
    opt = torch.optim.Adam([z], lr=0.05)
    for _ in range(steps):
        cost = 0.5 * (z**2).sum(1) + eta * ((torch.sigmoid(dec(z))[:, obs] - x) ** 2).sum(1)
        opt.zero_grad()
        cost.sum().backward()
        opt.step()
    with torch.no_grad():
        return float((0.5 * (z**2).sum(1) + eta * ((torch.sigmoid(dec(z))[:, obs] - x) ** 2).sum(1)).min())


def test_occluded_inference_reaches_the_gradient_minimum(model, data):
    """20 x 20 CEM (diagonal proposal) ends near the minimum of eq. 5.14 found independently by
    multi-start gradient descent, and much closer than the full-covariance proposal of eq. 3.16."""
    _, (Xt, _, _) = data
    gaps = {"diag": [], "full": []}
    for i in range(6):
        mask = np.ones((28, 28), bool)
        r, c = divmod(i % 4, 2)
        mask[14 * r:14 * (r + 1), 14 * c:14 * (c + 1)] = False
        best = _eq_5_14_minimum(model, Xt[i], mask)
        for cov in gaps:
            res = model.infer_occluded(Xt[i], mask, covariance=cov, init_std=1.0 if cov == "diag" else 0.5,
                                       random_state=i)
            assert res.cost >= best - 1e-3 * abs(best)  # the gradient minimum is a true lower bound here
            gaps[cov].append((res.cost - best) / (res.history_cost[0] - best + 1e-9))
    assert np.median(gaps["diag"]) < 0.05, gaps
    assert np.mean(gaps["diag"]) < 0.5 * np.mean(gaps["full"]), gaps  # measured: ~0.03 vs ~0.31
    with pytest.raises(ValueError, match="covariance"):
        model.infer_occluded(Xt[0], mask, covariance="spherical")


def test_save_load_roundtrip_and_seed(model, data, tmp_path):
    _, (Xt, _, _) = data
    path = model.save(tmp_path / "vae.pt")
    back = AssocVAE.load(path)
    np.testing.assert_array_equal(back.predict(Xt[:5]), model.predict(Xt[:5]))
    np.testing.assert_array_equal(back.motion_scale_, model.motion_scale_)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="checkpoint"):
        AssocVAE.load(tmp_path / "bad.pt")
    (X, M, _), _ = data
    kw = dict(latent_dim=2, image_hidden=(16, 8), motion_hidden=(16, 8), max_epochs=2, n_threads=1, random_state=5)
    a = AssocVAE(**kw).fit(X[:100], M[:100]).predict(Xt[:3])
    b = AssocVAE(**kw).fit(X[:100], M[:100]).predict(Xt[:3])
    np.testing.assert_array_equal(a, b)


def test_conv_image_encoder_learns_saves_and_loads(data, tmp_path):
    (X, M, _), (Xt, Mt, _) = data
    vae = AssocVAE(latent_dim=4, image_encoder="conv", image_hidden=(64, 32), motion_hidden=(64, 32), lr=2e-3,
                   max_epochs=25, patience=8, n_threads=1, random_state=0).fit(X, M)
    assert any(isinstance(m, torch.nn.Conv2d) for m in vae.net_.image_encoder.modules())
    # the association term reaches every conv weight; it learns the held-out motions well beyond their mean
    net = vae.net_
    net.zero_grad()
    symmetric_kl(*net.encode_image(torch.from_numpy(X[:16].reshape(16, -1))),
                 *net.encode_motion(torch.from_numpy(vae._scale(M[:16])))).mean().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.image_encoder.parameters())
    err = np.linalg.norm(vae.predict(Xt) - Mt, axis=1).mean()
    err_mean = np.linalg.norm(M.mean(axis=0) - Mt, axis=1).mean()
    assert err < 0.7 * err_mean, (err, err_mean)
    back = AssocVAE.load(vae.save(tmp_path / "conv.pt"))
    assert back.image_encoder == "conv"
    np.testing.assert_array_equal(back.predict(Xt[:5]), vae.predict(Xt[:5]))
    res = back.infer_occluded(Xt[0], np.arange(784).reshape(28, 28) % 28 < 14, n_iter=3, n_samples=8)
    assert res.completed.shape == (28, 28) and np.isfinite(res.cost)
    with pytest.raises(ValueError, match="image_encoder must be one of"):
        AssocVAE(image_encoder="resnet", max_epochs=1).fit(X[:10], M[:10])


def test_checkpoint_without_image_encoder_loads_as_mlp(model, data, tmp_path):
    # checkpoints written before the image_encoder option have no such parameter: they are MLPs
    _, (Xt, _, _) = data
    state = torch.load(model.save(tmp_path / "vae.pt"), weights_only=False)
    del state["params"]["image_encoder"]
    torch.save(state, tmp_path / "old.pt")
    old = AssocVAE.load(tmp_path / "old.pt")
    assert old.image_encoder == "mlp"
    np.testing.assert_array_equal(old.predict(Xt[:3]), model.predict(Xt[:3]))


def test_registry_and_bad_input(data):
    (X, M, _), _ = data
    vae = make("assoc-vae", latent_dim=2)
    assert isinstance(vae, AssocVAE) and vae.latent_dim == 2
    with pytest.raises(ValueError, match="motions"):
        AssocVAE(max_epochs=1).fit(X[:10], M[:10, :100])
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        AssocVAE(max_epochs=1).fit(X[:10] * 255, M[:10])
    with pytest.raises(ValueError, match="latent_dim"):
        AssocVAE(latent_dim=0).fit(X[:10], M[:10])
    with pytest.raises(RuntimeError, match="not fitted"):
        AssocVAE().predict(X[:2])


def test_early_stopping_on_reconstruction_and_cross_prediction(data):
    (X, M, _), _ = data
    with pytest.raises(ValueError, match="early_stopping"):
        AssocVAE(early_stopping="bce").fit(X[:10], M[:10])
    m = AssocVAE(latent_dim=2, image_hidden=(32, 16), motion_hidden=(16, 8), lr=3e-3, max_epochs=8, patience=20,
                 early_stopping="reconstruction+cross", n_threads=1, random_state=0).fit(X[:200], M[:200])
    h = m.history_
    # the restored epoch minimizes image BCE + motion NLL + image -> motion NLL (eq. 5.13) on validation
    score = h["val_image_bce"] + 0.5 * 147 * (h["val_motion_mse"] + h["val_cross_motion_mse"]) / m.motion_std**2
    assert m.n_epochs_ == 8 and m.best_epoch_ == int(np.argmin(score))


def test_quadrant_masks_blank_each_quarter_once():
    keep = quadrant_keep_masks().numpy().reshape(4, 28, 28)
    assert set(np.unique(keep)) == {0.0, 1.0}
    np.testing.assert_array_equal((1 - keep).sum(axis=0), np.ones((28, 28)))  # the four hidden parts tile the image
    for q, (rows, cols) in enumerate([(slice(0, 14), slice(0, 14)), (slice(0, 14), slice(14, 28)),
                                      (slice(14, 28), slice(0, 14)), (slice(14, 28), slice(14, 28))]):
        assert keep[q][rows, cols].sum() == 0 and keep[q].sum() == 784 - 196


def test_occlusion_weight_trains_the_encoder_for_occluded_input(data):
    """The term is KL[q(z|x) || q(z|x_obs)] with the clean side fixed, and it does what it is for: the
    encoding of an occluded held-out image moves towards the encoding of the same image unoccluded."""
    (X, M, _), (Xt, _, _) = data
    with pytest.raises(ValueError, match="occlusion_weight"):
        AssocVAE(occlusion_weight=-1.0).fit(X[:10], M[:10])
    kw = dict(latent_dim=4, image_hidden=(128, 64), motion_hidden=(64, 32), lr=2e-3, max_epochs=40, patience=8,
              n_threads=1, random_state=0)
    plain, trained = AssocVAE(**kw).fit(X, M), AssocVAE(**kw, occlusion_weight=3.0).fit(X, M)
    # the extra term, evaluated by hand for a fixed draw of quadrants, and where its gradient goes
    net = trained.net_
    xv = torch.from_numpy(Xt[:16].reshape(16, -1))
    gen = torch.Generator().manual_seed(5)
    terms = trained._loss_terms(net, xv, torch.from_numpy(trained._scale(M[:16])), gen)
    gen = torch.Generator().manual_seed(5)
    torch.randn((16, 4), generator=gen), torch.randn((16, 4), generator=gen)  # the reparameterization draws
    quadrant = torch.randint(0, 4, (16,), generator=gen)
    (mu, lv), (mu_o, lv_o) = net.encode_image(xv), net.encode_image(xv * quadrant_keep_masks()[quadrant])
    expected = [_kl_full(*(t[i].detach().double().numpy() for t in (mu,)), np.diag(np.exp(lv[i].detach().double().numpy())),
                         mu_o[i].detach().double().numpy(), np.diag(np.exp(lv_o[i].detach().double().numpy())))
                for i in range(16)]
    np.testing.assert_allclose(terms["occlusion"].detach().numpy(), expected, rtol=1e-4, atol=1e-4)
    net.zero_grad()
    terms["occlusion"].sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.image_encoder.parameters())
    for part in (net.image_decoder, net.motion_encoder, net.motion_decoder):
        assert all(p.grad is None or p.grad.abs().sum() == 0 for p in part.parameters())
    # held-out images, every quadrant: the occluded encoding is closer to the clean one after training for it
    occluded = (Xt.reshape(len(Xt), 1, -1) * quadrant_keep_masks().numpy()[None]).reshape(-1, 28, 28)
    gaps = {}
    for name, m in (("plain", plain), ("trained", trained)):
        mu_c, lv_c = m.encode_images(np.repeat(Xt, 4, axis=0))
        mu_q, lv_q = m.encode_images(occluded)
        gaps[name] = float(kl_divergence(*(torch.from_numpy(a) for a in (mu_c, lv_c, mu_q, lv_q))).mean())
    assert gaps["trained"] < 0.5 * gaps["plain"], gaps
    assert trained.get_params()["occlusion_weight"] == 3.0 and plain.occlusion_weight == 0.0


def test_ensemble_averages_its_seeds_and_leaves_input_unchanged(model, data):
    """AssocVAEEnsemble: member k is the estimator with random_state + k (so the first member is the
    estimator itself, refitted), predict is the members' mean, and occluded inference is each member's
    eq. 5.14 search (CEM seed + k) averaged in image space."""
    (X, M, _), (Xt, _, _) = data
    ens = AssocVAEEnsemble(model, n_members=2).fit(X, M)
    assert [m.random_state for m in ens.members_] == [0, 1] and ens.get_params()["n_members"] == 2
    np.testing.assert_allclose(ens.members_[0].predict(Xt[:5]), model.predict(Xt[:5]), atol=1e-6)  # seeded: the same fit
    np.testing.assert_allclose(ens.predict(Xt[:5]), 0.5 * (model.predict(Xt[:5]) + ens.members_[1].predict(Xt[:5])),
                               atol=1e-6)
    img, mask = Xt[4].copy(), np.ones((28, 28), bool)
    mask[14:, :14] = False
    ref = img.copy()
    res = ens.infer_occluded(img, mask, n_iter=4, n_samples=8, random_state=3)
    assert np.array_equal(img, ref)
    own = [m.infer_occluded(ref, mask, n_iter=4, n_samples=8, random_state=3 + k) for k, m in enumerate(ens.members_)]
    np.testing.assert_allclose(res.image, 0.5 * (own[0].image + own[1].image), atol=1e-6)
    np.testing.assert_allclose(res.motion, 0.5 * (own[0].motion + own[1].motion), atol=1e-9)
    np.testing.assert_array_equal(res.completed[mask], ref[mask])
    np.testing.assert_array_equal(res.completed[~mask], res.image[~mask])
    assert res.z.shape == res.z0.shape == (2, model.latent_dim) and res.history_images.shape == (5, 28, 28)
    np.testing.assert_allclose(res.history_images[0], 0.5 * (own[0].history_images[0] + own[1].history_images[0]), atol=1e-6)
    assert AssocVAEEnsemble.from_members([model]).predict(Xt[:2]).shape == (2, 147)


def test_ensemble_bad_input(model):
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="n_members"):
            AssocVAEEnsemble(model, n_members=bad).fit(np.zeros((8, 28, 28), np.float32), np.zeros((8, 147)))
    with pytest.raises(ValueError, match="estimator"):
        AssocVAEEnsemble("vae", 2).fit(np.zeros((8, 28, 28), np.float32), np.zeros((8, 147)))
    with pytest.raises(ValueError, match="fitted AssocVAE"):
        AssocVAEEnsemble.from_members([AssocVAE()])
    with pytest.raises(ValueError, match="fitted AssocVAE"):
        AssocVAEEnsemble.from_members([])
    with pytest.raises(RuntimeError, match="not fitted"):
        AssocVAEEnsemble(model).predict(np.zeros((1, 28, 28), np.float32))


def test_assoc_vae_loss_is_eq_5_12_closed_form():
    torch.manual_seed(0)
    model = AssocVAE(motion_std=0.3, assoc_weight=0.7)
    net = _AssocNet(4, (16, 8), (16, 8)).double()
    xv = torch.rand(5, IMAGE_DIM, dtype=torch.float64)
    xm = torch.randn(5, MOTION_DIM, dtype=torch.float64)
    with torch.no_grad():
        t = model._loss_terms(net, xv, xm, None, sample=False)
        mu_v, lv_v = net.encode_image(xv)
        mu_m, lv_m = net.encode_motion(xm)
        m_hat = net.motion_decoder(mu_m).numpy()
    nll = -norm(m_hat, 0.3).logpdf(xm.numpy()).sum(-1)  # Gaussian decoder NLL, scipy
    expected = (t["bce"] + kl_to_standard_normal(mu_v, lv_v) + kl_to_standard_normal(mu_m, lv_m)
                + 0.7 * symmetric_kl(mu_v, lv_v, mu_m, lv_m)).numpy() + nll
    np.testing.assert_allclose(t["total"].numpy(), expected, rtol=1e-10)


def test_assoc_vae_loss_terms_are_eq_5_12_from_independent_formulas():
    """Eq. 5.12 at the encoder means, every term computed outside the code under test: Bernoulli NLL
    of the pixels under expit(image_decoder(mu_v)), scipy Gaussian NLL of the motion under
    motion_decoder(mu_m), and the full-matrix KL closed forms (to N(0, I) and both directions)."""
    from scipy.special import expit

    torch.manual_seed(1)
    model = AssocVAE(motion_std=0.4, assoc_weight=0.6)
    net = _AssocNet(3, (16, 8), (16, 8)).double()
    xv = torch.rand(4, IMAGE_DIM, dtype=torch.float64)
    xm = torch.randn(4, MOTION_DIM, dtype=torch.float64)
    with torch.no_grad():
        t = model._loss_terms(net, xv, xm, None, sample=False)
        mu_v, lv_v = (a.numpy() for a in net.encode_image(xv))
        mu_m, lv_m = (a.numpy() for a in net.encode_motion(xm))
        p = expit(net.image_decoder(torch.from_numpy(mu_v)).numpy())
        m_hat = net.motion_decoder(torch.from_numpy(mu_m)).numpy()
    x = xv.numpy()
    bce = -np.sum(x * np.log(p) + (1 - x) * np.log1p(-p), axis=1)
    nll = -norm(m_hat, 0.4).logpdf(xm.numpy()).sum(-1)
    expected = []
    for i in range(4):
        Sv, Sm, I, z = np.diag(np.exp(lv_v[i])), np.diag(np.exp(lv_m[i])), np.eye(3), np.zeros(3)
        kl = _kl_full(mu_v[i], Sv, z, I) + _kl_full(mu_m[i], Sm, z, I)
        assoc = _kl_full(mu_v[i], Sv, mu_m[i], Sm) + _kl_full(mu_m[i], Sm, mu_v[i], Sv)
        expected.append(bce[i] + nll[i] + kl + 0.6 * assoc)
    np.testing.assert_allclose(t["bce"].numpy(), bce, rtol=1e-10)
    np.testing.assert_allclose(t["total"].numpy(), expected, rtol=1e-10)
