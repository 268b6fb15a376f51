"""Validation study: fill the hidden quadrant from the letter the inferred *motion* draws.

The images of the data set are drawn kinematically from their motions (``draw_images`` reproduces
them exactly), so the motion that eq. 5.14 recovers with the latent can be drawn too: a sharp
stroke image of the letter the robot would write, instead of the decoder's Bernoulli means. Here
the hidden quadrant of the occluded image is filled with (a) the decoded image (the package),
(b) the drawn motion, (c) their mean, (d) their maximum, and, as a ceiling, (e) the drawn motion
predicted from the clean letter. "whole" scores the fill image alone, "pasted" the completed image.

Protocol of ``occlusion_fill_study.py`` (shared ``validation_cases``): validation letters of the
training split only, each with each of its four quadrants blanked, 2,900 clean-correct cases, the
benchmark's ``infer_occluded`` calls (20 x 20, seed per case), ``occlusion_weight=0``. About 11 min
on 2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/occlusion_drawn_fill_study.py
"""
import time

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from iocgym.datasets.image_motion import draw_images
from validation_cases import validation_cases

torch.set_num_threads(2)
SETTINGS = dict(latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=2, random_state=0,
                early_stopping="loss", motion_std=0.3, patience=30)

t0 = time.time()
V = validation_cases()
train, rec, cases, masks, clean, truth, ok = V.train, V.rec, V.cases, V.masks, V.clean, V.truth, V.ok
print("drawn motion vs data-set image, max abs difference:",
      float(np.abs(draw_images(train.motions[:200]) - train.images[:200]).max()), flush=True)


def kept(images: np.ndarray) -> str:
    return f"{100 * np.mean(rec.predict(images)[ok] == truth[ok]):.1f}%"


vae = av.AssocVAE(**SETTINGS, occlusion_weight=0.0).fit(train.images, train.motions, groups=train.groups)
results = [vae.infer_occluded(clean[i], masks[i], n_iter=20, n_samples=20, random_state=i) for i in range(len(cases))]
decoded = np.asarray([r.image for r in results])
drawn = draw_images(np.asarray([r.motion for r in results]))
fills = {"decoded image (the package)": decoded, "drawn motion": drawn, "mean of both": 0.5 * (decoded + drawn),
         "maximum of both": np.maximum(decoded, drawn), "drawn motion of the clean letter (ceiling)":
         draw_images(vae.predict(clean))}
print(f"fitted and searched, {time.time() - t0:.0f} s\n| fill of the hidden quadrant | completed image | fill image alone |")
for name, fill in fills.items():
    print(f"| {name} | {kept(np.where(masks, clean, fill))} | {kept(fill)} |", flush=True)
print(f"done, {time.time() - t0:.0f} s")
