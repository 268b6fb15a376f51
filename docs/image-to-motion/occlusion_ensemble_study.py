"""Validation study: averaging several occlusion-trained AssocVAEs (``AssocVAEEnsemble``) for eq. 5.14.

The class kept by one ``AssocVAE(occlusion_weight=3)`` varies with its seed. Measured here, on the
validation protocol of ``occlusion_encoder_study.py`` (829 group-wise validation letters of the
training split, each with each of its four quadrants blanked; the recognizer fitted without them):
five members that differ only in ``random_state``, each fitted on the training part alone (the
validation letters are never seen, not even for early stopping), then

- each member alone (eq. 5.14 by its 20 x 20 latent CEM, the completed image);
- the mean of the first 2-5 members' recovered images (``AssocVAEEnsemble.infer_occluded``; member
  ``k`` searches with CEM seed ``case + k``), and a majority vote of the recognizer over the
  members' completed images (ties: the first member's);
- the validation motion error (Fig. 5.9's metric) of each member and of the mean prediction.

Results: ``occlusion_encoder.md`` (section "Ensembles"). About 8 min on 2 cores once the data set is
cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/occlusion_ensemble_study.py
"""
import time

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from validation_cases import validation_cases

torch.set_num_threads(2)
SETTINGS = dict(latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=2, random_state=0,
                early_stopping="loss", motion_std=0.3, patience=30, occlusion_weight=3.0)
N_MEMBERS = 5

t0 = time.time()
V = validation_cases()
train, val_idx, tr_idx, rec, ok_letter = V.train, V.val_idx, V.tr_idx, V.rec, V.ok_letter
cases, masks, clean, truth, ok = V.cases, V.masks, V.clean, V.truth, V.ok

ensemble = av.AssocVAEEnsemble(av.AssocVAE(**SETTINGS), n_members=N_MEMBERS).fit(
    train.images[tr_idx], train.motions[tr_idx], groups=train.groups[tr_idx])
print(f"fitted {N_MEMBERS} members in {ensemble.fit_time_s_:.0f} s [{time.time() - t0:.0f} s]", flush=True)
truth_motion = train.motions[val_idx]
recovered, predicted = [], []  # per member
for k, m in enumerate(ensemble.members_):
    recovered.append(np.array([m.infer_occluded(clean[i], masks[i], random_state=i + k).image for i in range(len(cases))]))
    predicted.append(m.predict(train.images[val_idx]))


def kept(images):
    return float(np.mean(rec.predict(np.where(masks, clean, images))[ok] == truth[ok]))


def error(pred):
    return float(np.linalg.norm(pred - truth_motion, axis=1).mean())


for k in range(N_MEMBERS):
    print(f"member {k} (random_state {k}): kept {kept(recovered[k]):.4f}, val motion error {error(predicted[k]):.4f}", flush=True)
for n in range(2, N_MEMBERS + 1):
    votes = np.stack([rec.predict(np.where(masks, clean, recovered[k])) for k in range(n)])
    vote = np.array([max(dict.fromkeys(col), key=list(col).count) for col in votes.T])  # ties: the first member's
    print(f"mean of {n}: kept {kept(np.mean(recovered[:n], axis=0)):.4f}, vote {np.mean(vote[ok] == truth[ok]):.4f}, "
          f"val motion error {error(np.mean(predicted[:n], axis=0)):.4f} [{time.time() - t0:.0f} s]", flush=True)
# the package's own call gives the 5-member mean for one case (a check of the loop above)
res = ensemble.infer_occluded(clean[0], masks[0], random_state=0)
assert np.allclose(res.image, np.mean([r[0] for r in recovered], axis=0), atol=1e-6)
