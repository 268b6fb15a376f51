"""Validation study of the latent prior ``p_0`` of eq. 5.14 (``AssocVAE.infer_occluded``).

The package uses the VAE's own prior ``N(0, I)``. Measured here against priors fitted to where the
training images actually encode (a full-covariance GMM on the encoder means with 20 / 60 / 150
components, and the aggregate posterior: the mixture of ``q(z | x_n)`` over 2,000 training
images), with the same 20 x 20 diagonal CEM from the encoder's guess and eta 1; then the
``N(0, I)`` completion with cycle-consistency terms (the latent's decoded motion or image,
encoded again, should return to it), and re-encoded and decoded again 1-30 times (a fixed-point
iteration). Only the training
split is used: the AssocVAE (latent 16, lambda 1) early-stops on its group-wise validation split,
the recognizer and the priors are fitted without those letters, and every validation letter gets a
random quadrant blanked. Prints the fraction of the clean-correct letters whose completed image
keeps its class. About 8 min on 2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/occlusion_prior_study.py [CHECKPOINT]

CHECKPOINT: an ``assoc_vae.pt`` trained on the training split with these settings (for example
the one ``occlusion_norm_study.py`` writes); without it the model is trained first.
"""
import sys
import time

import numpy as np
from iocgym.agents import assoc_vae as av
from iocgym.agents import make
from iocgym.benchmarks.image_to_motion import LetterRecognizer, merge_same_shape, occlusion_masks
from iocgym.core.cem import CrossEntropyMethod, GaussianProposal
from iocgym.datasets.image_motion import load_image_motion
from scipy.special import logsumexp
from sklearn.mixture import GaussianMixture

data = load_image_motion(n_per_char=200, seed=0, progress=True, n_jobs=2)
train, _ = data.split(test_fraction=0.2, seed=0)
if len(sys.argv) > 1:
    vae = av.AssocVAE.load(sys.argv[1])
else:
    vae = make("assoc-vae", latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=2, random_state=0,
               early_stopping="loss", motion_std=0.3, patience=30).fit(train.images, train.motions, groups=train.groups)
val_idx, tr_idx = av._split_indices(len(train), vae.validation_fraction, np.random.default_rng(vae.random_state),
                                    train.groups)
rec = LetterRecognizer(n_epochs=30, n_threads=2, random_state=0).fit(train.images[tr_idx], train.labels[tr_idx])
idx = np.sort(val_idx)
masks, _ = occlusion_masks(len(idx), np.random.default_rng([7, 2]))
clean, truth = train.images[idx], merge_same_shape(train.labels[idx])
ok = rec.predict(clean) == truth
print("validation letters", len(idx), "clean-correct", int(ok.sum()), flush=True)
mu_tr, logvar_tr = vae.encode_images(train.images[tr_idx])


def make_prior(kind):
    """-log p_0(z) up to a constant, for a batch of latents."""
    if kind == "normal":
        return lambda Z: 0.5 * np.sum(Z**2, axis=1)
    if kind.startswith("gmm"):
        gmm = GaussianMixture(int(kind[3:]), covariance_type="full", random_state=0, reg_covar=1e-3).fit(mu_tr)
        return lambda Z: -gmm.score_samples(Z)
    sub = np.random.default_rng(0).choice(len(mu_tr), 2000, replace=False)  # aggregate posterior
    M, V = mu_tr[sub], np.exp(logvar_tr[sub])

    def aggregate(Z):
        d = ((Z[:, None, :] - M[None]) ** 2 / V[None]).sum(-1) + np.log(V).sum(-1)[None]
        return -logsumexp(-0.5 * d, axis=1)
    return aggregate


def complete(prior, img, obs, seed, eta=1.0, w_motion=0.0, w_image=0.0):
    z0 = vae.encode_images(np.where(obs, img, 0.0).astype(np.float32)[None])[0][0]
    target = img[obs].astype(np.float64)

    def objective(Z):
        decoded = vae.decode_images(Z)
        cost = prior(Z) + eta * np.sum((decoded[:, obs].astype(np.float64) - target) ** 2, axis=1)
        if w_motion:  # the decoded motion, encoded again, should land on z
            cost += w_motion * np.sum((vae.encode_motions(vae.decode_motions(Z))[0] - Z) ** 2, axis=1)
        if w_image:  # the same through the decoded image
            cost += w_image * np.sum((vae.encode_images(decoded)[0] - Z) ** 2, axis=1)
        return cost
    cem = CrossEntropyMethod(n_samples=20, n_iter=20, eta=10.0, importance="soft", eig_floor=1e-4, random_state=seed)
    res = cem.minimize(objective, proposal=GaussianProposal(z0, 1.0, covariance_type="diag"))
    z = res.best_x if res.best_fun < res.fun else res.x
    return np.where(obs, img, vae.decode_images(z[None])[0])


def kept(completed):
    pred = rec.predict(completed)
    return round(float(np.mean(pred[ok] == truth[ok])), 4)


completed = {}
for kind in ("normal", "gmm20", "gmm60", "gmm150", "aggregate"):
    t = time.time()
    prior = make_prior(kind)
    completed[kind] = np.asarray([complete(prior, clean[j], masks[j], j) for j in range(len(idx))])
    print(kind, "class kept", kept(completed[kind]), f"{time.time() - t:.0f} s", flush=True)

# cycle-consistency terms added to eq. 5.14 (N(0, I) prior)
for w_motion, w_image in ((0.5, 0.0), (2.0, 0.0), (0.0, 0.5), (0.0, 2.0)):
    t = time.time()
    done = np.asarray([complete(make_prior("normal"), clean[j], masks[j], j, w_motion=w_motion, w_image=w_image)
                       for j in range(len(idx))])
    print(f"normal + motion cycle {w_motion:g} + image cycle {w_image:g} class kept", kept(done),
          f"{time.time() - t:.0f} s", flush=True)

# re-encoding the completed image: x_hidden <- decoder(encoder mean(x completed)), repeated
x = completed["normal"]
for step in range(1, 31):
    x = np.where(masks, clean, vae.decode_images(vae.encode_images(x)[0])).astype(np.float32)
    if step in (1, 2, 3, 5, 10, 30):
        print("normal + re-encoding steps", step, "class kept", kept(x), flush=True)
print("ceiling: the clean letter's reconstruction fills the quadrant", kept(np.where(masks, clean, vae.reconstruct_images(clean))))
