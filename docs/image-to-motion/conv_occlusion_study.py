"""Study: the conv image encoder combined with the occlusion-trained encoder (``occlusion_weight=3``).

Part 1 (selection evidence): the protocol of ``conv_encoder_study.py`` (validation letters only,
four quadrants each) for ``AssocVAE(image_encoder="conv", occlusion_weight=3)``; compare with the
rows of ``conv_encoder.md`` (same protocol, same seeds). Part 2 (report only, nothing chosen on
it): the same setting fitted on the whole training split and scored on the benchmark's test
letters, occlusions and CEM seeds with the benchmark's recognizer (seed 0), as the
``image-to-motion`` benchmark scores its extra models. About 20 min on 2 cores once the data
set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/conv_occlusion_study.py

It writes ``conv_occlusion.md`` beside this file.
"""
import time
from pathlib import Path

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from iocgym.benchmarks.common import wilson_interval
from iocgym.benchmarks.image_to_motion import LetterRecognizer, merge_same_shape, occlusion_masks
from iocgym.datasets.image_motion import load_image_motion
from validation_cases import validation_cases, validation_scores

torch.set_num_threads(2)
OUT = Path(__file__).with_name("conv_occlusion.md")
SETTINGS = dict(latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, random_state=0, early_stopping="loss",
                motion_std=0.3, patience=30, image_encoder="conv", occlusion_weight=3.0)
t0 = time.time()
lines = ["# Conv image encoder + occlusion-trained encoder (weight 3)", "",
         "Written by `conv_occlusion_study.py`. Class kept = of the cases whose clean letter the recognizer reads, the "
         "fraction still read after eq. 5.14 (20 x 20 diagonal CEM, observed pixels kept); 'guess' = the encoder's guess "
         "pasted the same way.", ""]

# ---- part 1: validation letters (compare with conv_encoder.md)
V = validation_cases()
m = av.AssocVAE(**SETTINGS, n_threads=2).fit(V.train.images[V.tr_idx], V.train.motions[V.tr_idx],
                                              groups=V.train.groups[V.tr_idx])
err, kept, guess = validation_scores(m, V)
lines += ["## Validation letters", "", "| image encoder | occlusion weight | val motion error | class kept, completed | "
          "class kept, encoder guess | epochs | fit (s) |", "|---|---|---|---|---|---|---|",
          f"| conv | 3 | {err:.3f} | {100 * kept:.1f}% | {100 * guess:.1f}% | {m.n_epochs_} (best {m.best_epoch_ + 1}) | "
          f"{m.fit_time_s_:.0f} |", "", "(conv_encoder.md, same protocol: MLP 0.425 / 79.7%, conv 0.357 / 81.3%.)", ""]
print("\n".join(lines[-6:]), f"[{time.time() - t0:.0f} s]", flush=True)

# ---- part 2: the benchmark's test letters (report only)
data = load_image_motion(n_per_char=200, seed=0, progress=False, n_jobs=2)
train, test = data.split(test_fraction=0.2, seed=0)
rec = LetterRecognizer(n_epochs=30, n_threads=1, random_state=0).fit(train.images, train.labels)
rng = np.random.default_rng([0, 10])
idx = np.sort(rng.choice(len(test), size=len(test), replace=False))
masks, _ = occlusion_masks(len(idx), rng)
clean, truth = test.images[idx], merge_same_shape(test.labels[idx])
ok = rec.predict(clean) == truth
m = av.AssocVAE(**SETTINGS, n_threads=1).fit(train.images, train.motions, groups=train.groups)
err = np.linalg.norm(m.predict(test.images) - test.motions, axis=1)
res = [m.infer_occluded(clean[j], masks[j], n_iter=20, n_samples=20, random_state=j) for j in range(len(idx))]
k = int(np.sum(rec.predict(np.asarray([r.completed for r in res]))[ok] == truth[ok]))
lo, hi = wilson_interval(k, int(ok.sum()))
guess = np.mean(rec.predict(np.where(masks, clean, np.asarray([r.history_images[0] for r in res])))[ok] == truth[ok])
lines += ["## Test split (report only)", "",
          f"All {len(idx)} test letters, the benchmark's occlusions and CEM seeds, its recognizer (seed 0: "
          f"{100 * ok.mean():.1f}% of the clean letters read). Compare with `table.md`, the full benchmark run on the same machine: "
          "MLP 0.434 / 81.8%, MLP with weight 3 0.437 / 83.6%, conv 0.367 / 82.9%; GMM diag 0.563.", "",
          "| model | test motion error | ratio to GMM diag (0.563) | class kept [95% CI] | guess | fit (s) |",
          "|---|---|---|---|---|---|",
          f"| conv, occlusion weight 3 | {err.mean():.3f} | {err.mean() / 0.5633:.2f} | {100 * k / ok.sum():.1f}% "
          f"[{100 * lo:.1f}, {100 * hi:.1f}] | {100 * guess:.1f}% | {m.fit_time_s_:.0f} |", "",
          f"Total time {time.time() - t0:.0f} s on 2 cores."]
OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
