"""Validation study (negative): does the posterior search of 5.5 on the letter's own image bring
the predicted motion closer to the true one?

The Fig. 5.9 shortfall (0.77x / 0.65x the best GMM's error, 0.5x asked) was put down to what an
image cannot show: the oracle regressions of ``motion_reader_study.py`` find most of the remaining
error in the stroke's timing. A direct check: start from the AssocVAE's guess for a validation
letter and run the posterior trajectory optimization of 5.5 (:func:`~iocgym.agents.
posterior_optimization.optimize_motion`, the benchmark's CEM settings: 20 iterations, latent
space 20 samples, full space 50 samples, initial sd 0.5) on the pixel error between the image
the motion draws and the letter's image (which the true motion draws exactly). If the image
held the motion, matching it would find it. Fitted on the training split without the
validation letters (the shared protocol of this folder, seed 0, latent 16, lambda 1); 100
validation letters drawn at random (seed 5), CEM seed = letter index. About 13 min on 2 cores::

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/posterior_refine_study.py

It writes ``posterior_refine.md`` beside this file.
"""
import time
from pathlib import Path

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from iocgym.agents.posterior_optimization import optimize_motion, pixel_cost
from iocgym.datasets.image_motion import draw_images
from validation_cases import STUDY_SETTINGS, training_split

torch.set_num_threads(2)
OUT = Path(__file__).with_name("posterior_refine.md")
N_LETTERS = 100

t0 = time.time()
train, val, tr = training_split()
sel = np.random.default_rng(5).choice(val, N_LETTERS, replace=False)
images, motions = train.images[sel], train.motions[sel]
scale = train.motions[tr].std(axis=0)
scale = np.maximum(scale, 1e-3 * scale.max())
lines = ["# Posterior search on the letter's own image: pixel fit against motion error (validation letters)", "",
         f"{N_LETTERS} validation letters (the training split without them fits the model; seed 0). Motion error = "
         "Euclidean distance in coefficient space (Fig. 5.9's metric), mean over the letters; pixel SSE = the 5.5 "
         "cost, between the image the motion draws and the letter's image (the true motion's drawing has SSE "
         f"{float(np.abs(draw_images(motions) - images).sum()):.1f} in total). Written by `posterior_refine_study.py`.",
         "", "| image encoder | search | pixel SSE, start -> end | motion error, start -> end | letters whose "
         "error fell | s |", "|---|---|---|---|---|---|"]
for kind in ("mlp", "conv"):
    m = av.AssocVAE(latent_dim=16, assoc_weight=1.0, image_encoder=kind, **STUDY_SETTINGS).fit(
        train.images[tr], train.motions[tr], groups=train.groups[tr])
    guess, mu = m.predict(images), m.encode_images(images)[0]
    err0 = np.linalg.norm(guess - motions, axis=1)
    for space in ("latent", "full"):
        t = time.time()
        res = []
        for i in range(N_LETTERS):
            cost = pixel_cost(draw_images, images[i])
            if space == "latent":
                res.append(optimize_motion(cost, mu[i], scale=1.0, decode=m.decode_motions, n_samples=20, n_iter=20,
                                           init_std=0.5, random_state=i))
            else:
                res.append(optimize_motion(cost, guess[i], scale=scale, n_samples=50, n_iter=20, init_std=0.5,
                                           random_state=i))
        err1 = np.linalg.norm(np.array([r.motion for r in res]) - motions, axis=1)
        lines.append(f"| {kind} | {space} | {np.mean([r.initial_cost for r in res]):.1f} -> "
                     f"{np.mean([r.cost for r in res]):.1f} | {err0.mean():.3f} -> {err1.mean():.3f} | "
                     f"{int((err1 < err0).sum())}/{N_LETTERS} | {time.time() - t:.0f} |")
        print(lines[-1], f"[{time.time() - t0:.0f} s]", flush=True)
lines += ["", f"Total time {time.time() - t0:.0f} s on 2 cores."]
OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
