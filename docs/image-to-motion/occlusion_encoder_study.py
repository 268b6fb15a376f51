"""Validation study: an image encoder trained for occluded input, as the start (and prior) of eq. 5.14.

``AssocVAE.infer_occluded`` starts the latent CEM at the image encoder's guess for the occluded
image (unobserved pixels = background), an input the encoder never saw in training. Measured here:

- ``separate``: a second image encoder (the same MLP shape) trained after the AssocVAE, the model
  itself left unchanged, on randomly quadrant-occluded training images, to minimize
  ``KL[q(z | x) || q_occ(z | x_obs)]`` to the clean image's encoding (mass-covering, so its spread
  says how ambiguous the hidden part is); its input is the occluded image, or the occluded image and
  the mask (``+mask``), from scratch or started from the AssocVAE's image encoder (``init``).
  The CEM then starts at its guess, with the ``N(0, I)`` prior of eq. 5.14 or with ``q_occ`` itself
  as ``p_0`` (``prior q_occ``; also for the shared encoder at weight 3).
- ``shared``: the AssocVAE's own image encoder trained on occluded copies as well (an extra term of
  eq. 5.12, weight ``w``: ``KL[q(z | x) || q(z | x_obs)]`` with the clean side held fixed, the
  package's ``AssocVAE(occlusion_weight=w)``, or the symmetric KL of eq. 5.11 between the two
  views); this changes the motion prediction too, so the validation motion error (Fig. 5.9's
  metric) is printed.

Only the training split is used: the AssocVAE (latent 16, lambda 1, the benchmark's settings)
early-stops on its group-wise validation split, the recognizer and the occlusion encoders are fitted
without those letters, and each of the 829 validation letters is scored with each of its four
quadrants blanked (4 x 700 clean-correct cases). Prints the fraction of the clean-correct cases
whose completed image keeps its class (the results: ``occlusion_encoder.md``). About 12 min on 2
cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/occlusion_encoder_study.py
"""
import copy
import json
import time

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from iocgym.core.cem import CrossEntropyMethod, GaussianProposal
from torch import nn
from validation_cases import validation_cases

torch.set_num_threads(2)
QMASK = av.quadrant_keep_masks()  # the same as (4, 784) float rows
SETTINGS = dict(latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=2, random_state=0,
                early_stopping="loss", motion_std=0.3, patience=30)


class SymmetricOcclusionVAE(av.AssocVAE):
    """The AssocVAE with occluded copies tied to the clean encoding by eq. 5.11's symmetric KL (both
    sides trained); ``occlusion_weight`` of the package is the forward KL with the clean side fixed."""

    weight = 0.0

    def _loss_terms(self, net, xv, xm, gen, sample=True):
        terms = super()._loss_terms(net, xv, xm, gen, sample)
        mu_o, lv_o = net.encode_image(xv * QMASK[torch.randint(0, 4, (xv.shape[0],), generator=gen)])
        terms["total"] = terms["total"] + self.weight * av.symmetric_kl(mu_o, lv_o, *net.encode_image(xv))
        return terms


class OcclusionEncoder(nn.Module):
    def __init__(self, latent_dim, with_mask):
        super().__init__()
        self.with_mask = with_mask
        self.body = av._mlp([784 * (2 if with_mask else 1), 256, 128, 2 * latent_dim])

    def forward(self, x, m):
        mu, lv = self.body(torch.cat([x * m, m], -1) if self.with_mask else x * m).chunk(2, -1)
        return mu, lv.clamp(-12.0, 8.0)


def fit_occlusion_encoder(vae, images, tr, va, with_mask=False, init=False, lr=1e-3, patience=15, seed=0):
    torch.manual_seed(seed)
    gen, rng = torch.Generator().manual_seed(seed), np.random.default_rng(seed)
    X = torch.from_numpy(images.reshape(len(images), 784).astype(np.float32))
    with torch.no_grad():
        mu_c, lv_c = vae.net_.encode_image(X)
    enc = OcclusionEncoder(vae.latent_dim, with_mask)
    if init:
        enc.body.load_state_dict(vae.net_.image_encoder.state_dict())
    opt = torch.optim.Adam(enc.parameters(), lr=lr)
    m_va = QMASK[torch.randint(0, 4, (len(va),), generator=torch.Generator().manual_seed(seed + 1))]
    best, state, waited = np.inf, None, 0
    for _ in range(300):
        perm = torch.from_numpy(rng.permutation(tr))
        for s in range(0, len(perm), 64):
            b = perm[s:s + 64]
            mu, lv = enc(X[b], QMASK[torch.randint(0, 4, (len(b),), generator=gen)])
            loss = av.kl_divergence(mu_c[b], lv_c[b], mu, lv).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            v = float(av.kl_divergence(mu_c[va], lv_c[va], *enc(X[va], m_va)).mean())
        if not np.isfinite(best) or v < best:
            best, state, waited = v, copy.deepcopy(enc.state_dict()), 0
        else:
            waited += 1
            if waited >= patience:
                break
    enc.load_state_dict(state)
    return enc.eval()


def complete(vae, enc, img, obs, seed, prior):
    """Eq. 5.14 by the package's 20 x 20 diagonal CEM (eta 1) from a guess; returns (guess, z*)."""
    seen = np.where(obs, img, 0.0).astype(np.float32)
    if enc is None:
        z0 = vae.encode_images(seen[None])[0][0].astype(np.float64)
        var0 = np.ones_like(z0)
    else:
        with torch.no_grad():
            mu, lv = enc(torch.from_numpy(seen.reshape(1, 784)), torch.from_numpy(obs.reshape(1, 784).astype(np.float32)))
        z0, var0 = mu[0].double().numpy(), lv[0].double().exp().numpy()
    target = img[obs].astype(np.float64)

    def objective(Z):
        p0 = 0.5 * np.sum(Z**2, 1) if prior == "normal" else 0.5 * np.sum((Z - z0) ** 2 / var0, 1)
        return p0 + np.sum((vae.decode_images(Z)[:, obs].astype(np.float64) - target) ** 2, 1)

    cem = CrossEntropyMethod(n_samples=20, n_iter=20, eta=10.0, importance="soft", eig_floor=1e-4, random_state=seed)
    res = cem.minimize(objective, proposal=GaussianProposal(z0, 1.0 if prior == "normal" else var0, "diag"))
    return z0, (res.best_x if res.best_fun < res.fun else res.x)


t0 = time.time()
V = validation_cases()
train, val_idx, tr_idx, rec, ok_letter = V.train, V.val_idx, V.tr_idx, V.rec, V.ok_letter
cases, masks, clean, truth, ok = V.cases, V.masks, V.clean, V.truth, V.ok
sub_va, sub_tr = av._split_indices(len(tr_idx), 0.1, np.random.default_rng(5), train.groups[tr_idx])
enc_tr, enc_va = tr_idx[sub_tr], tr_idx[sub_va]  # the occlusion encoders early-stop inside the training part


def kept(vae, Z):
    filled = np.where(masks, clean, vae.decode_images(np.asarray(Z)).reshape(-1, 28, 28))
    return round(float(np.mean(rec.predict(filled)[ok] == truth[ok])), 4)


def score(name, vae, enc=None, priors=("normal",)):
    row = {}
    for prior in priors:
        pairs = [complete(vae, enc, clean[i], masks[i], i, prior) for i in range(len(cases))]
        row["guess"] = kept(vae, [p[0] for p in pairs])
        row[f"cem prior {'N(0,I)' if prior == 'normal' else 'q_occ'}"] = kept(vae, [p[1] for p in pairs])
    err = np.linalg.norm(vae.predict(train.images[val_idx]) - train.motions[val_idx], axis=1)
    row["val motion error"] = round(float(err.mean()), 4)
    print(name, json.dumps(row), f"[{time.time() - t0:.0f} s]", flush=True)


vae = av.AssocVAE(**SETTINGS).fit(train.images, train.motions, groups=train.groups)
score("AssocVAE (package: its own encoder, N(0,I))", vae)
for label, kw in [("separate", {}), ("separate +mask", {"with_mask": True}), ("separate, seed 1", {"seed": 1}),
                  ("separate init, lr 3e-4", {"init": True, "lr": 3e-4, "patience": 30})]:
    score(label, vae, fit_occlusion_encoder(vae, train.images, enc_tr, enc_va, **kw), ("normal", "q_occ"))
for w in (1.0, 3.0, 10.0, 30.0):  # the package's option
    shared = av.AssocVAE(**SETTINGS, occlusion_weight=w).fit(train.images, train.motions, groups=train.groups)
    own_encoder = (lambda model: lambda x, m: model.net_.encode_image(x * m))(shared)  # q(z | x_obs) as p_0 too
    score(f"shared forward w {w:g} (AssocVAE(occlusion_weight={w:g}))", shared, own_encoder if w == 3.0 else None,
          ("normal", "q_occ") if w == 3.0 else ("normal",))
shared = SymmetricOcclusionVAE(**SETTINGS)
shared.weight = 1.0
score("shared symmetric w 1", shared.fit(train.images, train.motions, groups=train.groups))
