"""Validation study (negative): does averaging the motion decoder over the image posterior lower
the image -> motion error?

:meth:`~iocgym.agents.assoc_vae.AssocVAE.predict` decodes the image encoder's mean by default
(``n_samples=0``). Under the model, the prediction that minimizes the expected squared error is
the posterior mean of the motion, ``E_{q(z | x_v)}[mu^d(z)]`` (eq. 5.13 integrated by Monte Carlo,
``n_samples > 0``), which differs from ``mu^d(E[z])`` where the decoder bends. Fig. 5.9's metric is
the Euclidean error, so this is the principled candidate. Fitted on the training split without
the validation letters (the shared protocol of this folder, seed 0, the benchmark's settings,
latent 16, lambda 1), scored on the validation letters only; two sampling seeds per size. About
6 min on 2 cores (the conv model's fit dominates)::

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/predict_samples_study.py

It writes ``predict_samples.md`` beside this file.
"""
import time
from pathlib import Path

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from validation_cases import STUDY_SETTINGS, training_split

torch.set_num_threads(2)
OUT = Path(__file__).with_name("predict_samples.md")
SIZES = (0, 1, 10, 50, 200)

t0 = time.time()
train, val, tr = training_split()
lines = ["# Motion prediction: encoder mean against the posterior average (validation letters)", "",
         f"Fitted on the training split without its {len(val)} validation letters (group-wise, seed 0); scored on "
         "the validation letters only. Error = Euclidean distance in coefficient space (Fig. 5.9's metric), mean over "
         "the letters. `n_samples` = 0 decodes the encoder mean; > 0 averages the motion decoder over that many "
         "draws of z ~ q(z | image), sampling seeds 0 / 1. Written by `predict_samples_study.py`.", "",
         "| image encoder | " + " | ".join(f"n_samples {n}" for n in SIZES) + " | posterior sd (median) | fit (s) |",
         "|---|" + "---|" * (len(SIZES) + 2)]
for kind in ("mlp", "conv"):
    m = av.AssocVAE(latent_dim=16, assoc_weight=1.0, image_encoder=kind, **STUDY_SETTINGS).fit(
        train.images[tr], train.motions[tr], groups=train.groups[tr])
    Y = train.motions[val]
    cells = []
    for n in SIZES:
        errs = [np.linalg.norm(m.predict(train.images[val], n_samples=n, random_state=s) - Y, axis=1).mean()
                for s in ((0,) if n == 0 else (0, 1))]
        cells.append(" / ".join(f"{e:.4f}" for e in errs))
    sd = np.median(np.exp(0.5 * m.encode_images(train.images[val])[1]))
    lines.append(f"| {kind} | " + " | ".join(cells) + f" | {sd:.2f} | {m.fit_time_s_:.0f} |")
    print(lines[-1], f"[{time.time() - t0:.0f} s]", flush=True)
lines += ["", f"Total time {time.time() - t0:.0f} s on 2 cores."]
OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
