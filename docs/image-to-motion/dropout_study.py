"""Validation study: dropout in the AssocVAE's image encoder (the thesis's MLP of Fig. 5.5).

The benchmark's grid (``grid.md``) early-stops the selected model at epoch 8-11 of about 40: on
unseen writers the validation error turns up early, a sign of overfitting to the ~13 human
originals per character that the training set augments. Weight decay and KL weights did not help
(``README.md``); dropout was not tried. Here ``nn.Dropout(p)`` follows every ReLU of the image
encoder (``hidden``), or also masks the input pixels (``input``: each pixel zeroed with probability
p in training, a random-pixel relative of the occluded-quadrant training of
``occlusion_weight``); the decoders, eq. 5.12 and eq. 5.14 are unchanged. Dropout acts only in
training (the model's ``eval()`` at inference).

Protocol of the occlusion studies (shared ``validation_cases``): fitted on the training split
without the validation letters, scored on the validation letters only (the test split is
untouched): the image -> motion error (Fig. 5.9's metric) and the class kept by the completed
image with each of the four quadrants blanked (20 x 20 CEM, seed per case). About 15 min on 2
cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/dropout_study.py

It writes ``dropout.md`` beside this file (``python dropout_study.py 5 6`` runs only those entries of
``CONFIGS`` and prints their rows).
"""
import sys
import time
from pathlib import Path

import torch
from torch import nn
from iocgym.agents import assoc_vae as av
from validation_cases import STUDY_SETTINGS, protocol_sentence, validation_cases, validation_scores

torch.set_num_threads(2)
OUT = Path(__file__).with_name("dropout.md")
CONFIGS = [("none", 0.0, 0.0), ("hidden", 0.2, 0.0), ("hidden", 0.5, 0.0), ("input", 0.1, 0.0), ("input", 0.3, 0.0),
           ("none", 0.0, 3.0), ("hidden", 0.2, 3.0), ("input", 0.3, 3.0)]
"""(where, p, occlusion_weight): no dropout (the benchmark's model), after the encoder's ReLUs, or also
on its input; without and with the occluded-letter training term of ``occlusion_weight``."""
_BaseNet = av._AssocNet


def _encoder_with_dropout(encoder: nn.Sequential, where: str, p: float) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Dropout(p)] if where == "input" else []
    for layer in encoder:
        layers.append(layer)
        if isinstance(layer, nn.ReLU):
            layers.append(nn.Dropout(p))
    return nn.Sequential(*layers)


def network_with_dropout(where: str, p: float) -> type:
    class _Net(_BaseNet):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            if p > 0:
                self.image_encoder = _encoder_with_dropout(self.image_encoder, where, p)
    return _Net


t0 = time.time()
V = validation_cases()
train = V.train
tr = V.tr_idx
lines = ["# Dropout in the AssocVAE's image encoder (validation letters)", "",
         protocol_sentence(V) + " MLP image encoder, latent 16, lambda 1 (the benchmark's selection); "
         "`occlusion_weight` 3 adds the occluded-letter training term (`occlusion_encoder_study.py`). Written by "
         "`dropout_study.py`.", "",
         "| dropout | p | occlusion_weight | val motion error | class kept, completed | class kept, encoder guess | "
         "epochs | fit (s) |", "|---|---|---|---|---|---|---|---|"]
chosen = [int(a) for a in sys.argv[1:]] or range(len(CONFIGS))  # indices of CONFIGS (default: all)
for where, p, occlusion in (CONFIGS[i] for i in chosen):
    av._AssocNet = network_with_dropout(where, p)
    try:
        m = av.AssocVAE(latent_dim=16, assoc_weight=1.0, occlusion_weight=occlusion, **STUDY_SETTINGS).fit(
            train.images[tr], train.motions[tr], groups=train.groups[tr])
        err, kept, kept_guess = validation_scores(m, V)
    finally:
        av._AssocNet = _BaseNet
    lines.append(f"| {where} | {p:g} | {occlusion:g} | {err:.3f} | {100 * kept:.1f}% | {100 * kept_guess:.1f}% | "
                 f"{m.n_epochs_} (best {m.best_epoch_ + 1}) | {m.fit_time_s_:.0f} |")
    print(lines[-1], f"[{time.time() - t0:.0f} s]", flush=True)
lines += ["", f"Total time {time.time() - t0:.0f} s on 2 cores."]
if not sys.argv[1:]:
    OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
