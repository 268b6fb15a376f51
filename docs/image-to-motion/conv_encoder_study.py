"""Validation study: the AssocVAE with a convolutional image encoder (``image_encoder="conv"``).

``motion_reader_study.py`` found that a CNN regressor reads the motion from the image better than
the AssocVAE does (0.64x the GMM's test error against 0.77x), so the thesis's MLP image encoder
(Fig. 5.5) is part of the gap. Here the AssocVAE's image encoder is swapped for the recognizer's
conv trunk (three 3x3 conv layers, 32 / 64 / 64 channels, 2x2 max pooling, then ``image_hidden[0]``
ReLU units); the decoders, the loss (eq. 5.12) and eq. 5.14 are unchanged.

Protocol of the occlusion studies (shared ``validation_cases``): the models are fitted on the
training split without the validation letters, and scored on the validation letters only (the
test split is untouched): the image -> motion error (Fig. 5.9's metric) and the class kept by
the completed image with each of the four quadrants blanked (the benchmark's ``infer_occluded``
calls, 20 x 20, seed per case). About 12 min on 2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/conv_encoder_study.py

It writes ``conv_encoder.md`` beside this file.
"""
import time
from pathlib import Path

import torch
from iocgym.agents import assoc_vae as av
from validation_cases import protocol_sentence, validation_cases, validation_scores

torch.set_num_threads(2)
OUT = Path(__file__).with_name("conv_encoder.md")
SETTINGS = dict(lr=1e-3, max_epochs=300, n_threads=2, random_state=0, early_stopping="loss", motion_std=0.3,
                patience=30)
CONFIGS = [("mlp", 16, 1.0), ("conv", 16, 1.0)]  # the selected latent 16, lambda 1 of the benchmark grid

t0 = time.time()
V = validation_cases()
train = V.train
tr = V.tr_idx
lines = ["# AssocVAE with a convolutional image encoder (validation letters)", "",
         protocol_sentence(V) + " Written by `conv_encoder_study.py`.", "",
         "| image encoder | latent | lambda | val motion error | class kept, completed | class kept, encoder guess | "
         "epochs | fit (s) |", "|---|---|---|---|---|---|---|---|"]
for kind, latent, lam in CONFIGS:
    m = av.AssocVAE(latent_dim=latent, assoc_weight=lam, image_encoder=kind, **SETTINGS).fit(
        train.images[tr], train.motions[tr], groups=train.groups[tr])
    err, kept, kept_guess = validation_scores(m, V)
    lines.append(f"| {kind} | {latent} | {lam:g} | {err:.3f} | {100 * kept:.1f}% | {100 * kept_guess:.1f}% | "
                 f"{m.n_epochs_} (best {m.best_epoch_ + 1}) | {m.fit_time_s_:.0f} |")
    print(lines[-1], f"[{time.time() - t0:.0f} s]", flush=True)
lines += ["", f"Total time {time.time() - t0:.0f} s on 2 cores."]
OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
