"""Validation study: sharpening the filled quadrant of the completed image (eq. 5.14's output).

The completed image keeps the observed pixels and fills the hidden quadrant from the decoded image,
whose pixels are Bernoulli means: blurrier than the rendered strokes the recognizer was trained on
(80% of real pixels are exactly 0 and 5.5% exactly 1). Measured here: monotone maps applied to the
filled pixels only, before the recognizer reads the image:

- ``hist``: histogram matching, fitted on the training letters only: the map that sends the
  distribution of the model's reconstructions' pixels to that of the real images' pixels
  (``g = F_real^-1 o F_recon``), no free parameter;
- ``sigmoid k, t``: ``sigmoid(k (logit p - logit t))`` (k = 1, t = 0.5 is the identity);
- ``binary t``: 1 above ``t``, 0 below.

Protocol of ``occlusion_encoder_study.py``: only the training split; the AssocVAE (latent 16, lambda
1, the benchmark's settings; ``occlusion_weight`` 0 and 3) early-stops on its group-wise validation
split, the recognizer and the histogram map are fitted without those letters, and each of the 829
validation letters is scored with each of its four quadrants blanked (4 x 700 clean-correct cases).
The searches are the benchmark's calls (``infer_occluded``, 20 x 20, seed per case). About 8 min on
2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/occlusion_fill_study.py
"""
import time

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from validation_cases import validation_cases

torch.set_num_threads(2)
SETTINGS = dict(latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=2, random_state=0,
                early_stopping="loss", motion_std=0.3, patience=30)


def histogram_map(recon: np.ndarray, real: np.ndarray, n_knots: int = 2001):
    """Monotone g with g(recon pixel) distributed like the real pixels (quantile matching)."""
    q = np.linspace(0.0, 1.0, n_knots)
    src, dst = np.quantile(recon.ravel(), q), np.quantile(real.ravel(), q)
    src = np.maximum.accumulate(src + 1e-12 * np.arange(n_knots))  # strictly increasing knots
    return lambda p: np.interp(p, src, dst).astype(np.float32)


def sigmoid_map(k: float, t: float):
    def g(p):
        p = np.clip(p, 1e-6, 1 - 1e-6)
        return (1.0 / (1.0 + np.exp(-k * (np.log(p / (1 - p)) - np.log(t / (1 - t)))))).astype(np.float32)
    return g


t0 = time.time()
V = validation_cases()
train, val_idx, tr_idx, rec, ok_letter = V.train, V.val_idx, V.tr_idx, V.rec, V.ok_letter
cases, masks, clean, truth, ok = V.cases, V.masks, V.clean, V.truth, V.ok
print(f"validation set up, {time.time() - t0:.0f} s", flush=True)

for weight in (0.0, 3.0):
    vae = av.AssocVAE(**SETTINGS, occlusion_weight=weight).fit(train.images, train.motions, groups=train.groups)
    fit_rows = np.random.default_rng(1).choice(tr_idx, size=2000, replace=False)
    maps = {"raw": lambda p: p,
            "hist": histogram_map(vae.reconstruct_images(train.images[fit_rows]), train.images[fit_rows])}
    for k, t in ((2, 0.5), (4, 0.5), (2, 0.3), (4, 0.3), (8, 0.4)):
        maps[f"sigmoid {k}, {t}"] = sigmoid_map(k, t)
    for t in (0.3, 0.5):
        maps[f"binary {t}"] = lambda p, t=t: (p > t).astype(np.float32)
    results = [vae.infer_occluded(clean[i], masks[i], n_iter=20, n_samples=20, random_state=i) for i in range(len(cases))]
    fills = {"search": np.asarray([r.image for r in results]),
             "guess": vae.decode_images(np.asarray([r.z0 for r in results])).reshape(-1, 28, 28),
             "clean reconstruction (ceiling)": vae.reconstruct_images(clean)}
    print(f"occlusion_weight {weight:g}: fitted and searched, {time.time() - t0:.0f} s", flush=True)
    print("| fill | " + " | ".join(fills) + " |")
    for name, g in maps.items():
        cells = []
        for fill in fills.values():
            pred = rec.predict(np.where(masks, clean, g(fill)))
            cells.append(f"{100 * np.mean(pred[ok] == truth[ok]):.1f}%")
        print(f"| {name} | " + " | ".join(cells) + " |", flush=True)
print(f"done, {time.time() - t0:.0f} s")
