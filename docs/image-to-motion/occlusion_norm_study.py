"""Validation study of the eq. 5.14 data term (``AssocVAE.infer_occluded``): squared L2 (the
package's), unsquared L2 (the thesis as written), the decoder's Bernoulli likelihood.

Only the training split of the image-to-motion data is used: the AssocVAE (latent 16, lambda 1,
the benchmark's settings) early-stops on its group-wise validation split, the recognizer is trained
without those letters, and 600 of them get a random quadrant blanked. Prints the fraction of the
clean-correct letters whose completed image keeps its class. About 10 min on 2 cores (data
generation included, cached after the first run):

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/occlusion_norm_study.py [OUT_DIR]
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
from iocgym.agents import assoc_vae as av
from iocgym.agents import make
from iocgym.benchmarks.image_to_motion import LetterRecognizer, occlusion_masks, merge_same_shape
from iocgym.datasets.image_motion import load_image_motion
from iocgym.core.cem import CrossEntropyMethod, GaussianProposal

t0 = time.time()
out_dir = Path(sys.argv[1] if len(sys.argv) > 1 else "occlusion_norm_out")
out_dir.mkdir(parents=True, exist_ok=True)
data = load_image_motion(n_per_char=200, seed=0, progress=True, n_jobs=2)
print("data", len(data), time.time() - t0, flush=True)
train, test = data.split(test_fraction=0.2, seed=0)
vae = make("assoc-vae", latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=2, random_state=0,
           early_stopping="loss", motion_std=0.3, patience=30).fit(train.images, train.motions, groups=train.groups)
vae.save(out_dir / "assoc_vae.pt")
print("vae", vae.best_epoch_, vae.fit_time_s_, flush=True)
rng = np.random.default_rng(vae.random_state)
val_idx, tr_idx = av._split_indices(len(train), vae.validation_fraction, rng, train.groups)
rec = LetterRecognizer(n_epochs=30, n_threads=2, random_state=0).fit(train.images[tr_idx], train.labels[tr_idx])
print("rec", rec.fit_time_s_, flush=True)
r2 = np.random.default_rng([7, 1])
idx = np.sort(r2.choice(val_idx, size=min(600, len(val_idx)), replace=False))
masks, _ = occlusion_masks(len(idx), r2)
clean = train.images[idx]
truth = merge_same_shape(train.labels[idx])
ok = rec.predict(clean) == truth
print("clean-correct", ok.sum(), len(idx), flush=True)

def infer(img, obs, kind, eta, seed):
    observed = np.where(obs, img, 0.0).astype(np.float32)
    z0 = vae.encode_images(observed[None])[0][0]
    target = img[obs].astype(np.float64)
    def objective(Z):
        r = vae.decode_images(Z)[:, obs].astype(np.float64)
        prior = 0.5 * np.sum(Z**2, axis=1)
        if kind == "sq":
            d = np.sum((r - target) ** 2, axis=1)
        elif kind == "l2":
            d = np.sqrt(np.sum((r - target) ** 2, axis=1))
        else:  # bernoulli nll
            p = np.clip(r, 1e-6, 1 - 1e-6)
            d = -np.sum(target * np.log(p) + (1 - target) * np.log(1 - p), axis=1)
        return prior + eta * d
    cem = CrossEntropyMethod(n_samples=20, n_iter=20, eta=10.0, importance="soft", eig_floor=1e-4, random_state=seed)
    res = cem.minimize(objective, proposal=GaussianProposal(z0, 1.0, covariance_type="diag"))
    z = res.best_x if res.best_fun < res.fun else res.x
    recd = vae.decode_images(z[None])[0]
    return np.where(obs, img, recd)

variants = [("sq", 1.0), ("l2", 3.0), ("l2", 10.0), ("l2", 30.0), ("bce", 1.0), ("bce", 0.3)]
out = {}
for kind, eta in variants:
    t = time.time()
    comp = np.array([infer(clean[j], masks[j], kind, eta, j) for j in range(len(idx))])
    pred = rec.predict(comp)
    k = int(np.sum(pred[ok] == truth[ok]))
    out[f"{kind}_{eta}"] = (k, int(ok.sum()), k / ok.sum())
    print(kind, eta, k, ok.sum(), round(k / ok.sum(), 4), "all", round(float(np.mean(pred == truth)), 4), f"{time.time()-t:.0f}s", flush=True)
(out_dir / "occlusion_norm.json").write_text(json.dumps(out, indent=1))
