"""Test-split study: is the Fig. 5.10 "class kept" number a property of the model or of the recognizer?

The benchmark's 80.0 % (the completed test letters whose class the recognizer still reads, among
the letters it reads correctly when clean) depends on one recognizer: a small CNN, seed 0, which
reads 85.9 % of the clean test letters. Here the *same* completed images (the benchmark's model,
occlusions and CEM seeds: latent 16, lambda 1, ``occlusion_weight=0``, 20 x 20 diagonal CEM,
``random_state = seed + j``) are scored by several recognizers, all trained on the unoccluded
training images only:

- the benchmark's ``LetterRecognizer`` with seeds 0-4 (seed 0 is the benchmark's own),
- the mean of their five softmax outputs,
- an RBF support vector machine on the raw pixels (no convolution, no augmentation),
- a 3-nearest-neighbour vote on the raw pixels (no training at all).

Nothing is tuned here: every recognizer uses its default settings, and the model is the one the
benchmark selects. For each recognizer the table gives its clean test accuracy and, among the
letters it reads correctly clean, the fraction it still reads after eq. 5.14 (``completed``), from
the quadrant left blank, and from the quadrant filled with the model's reconstruction of the
clean letter (the benchmark's ceiling). About 20 min on 2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/occlusion_recognizer_study.py

It writes ``occlusion_recognizer.md`` beside this file. With ``MODEL=conv-occlusion`` in the
environment it scores ``AssocVAE(image_encoder="conv", occlusion_weight=3)`` instead (the row of
``conv_occlusion_study.py``) and writes ``occlusion_recognizer_conv_occlusion.md``.
"""
import os
import time
from pathlib import Path

import numpy as np
import torch
from iocgym.agents import make
from iocgym.benchmarks.common import wilson_interval
from iocgym.benchmarks.image_to_motion import LetterRecognizer, merge_same_shape, occlusion_masks
from iocgym.datasets.image_motion import load_image_motion
from sklearn.neighbors import KNeighborsClassifier
from sklearn.svm import SVC

SEED = 0
MODEL = os.environ.get("MODEL", "mlp")
if MODEL not in ("mlp", "conv-occlusion"):
    raise SystemExit(f"MODEL must be mlp or conv-occlusion, got {MODEL!r}")
EXTRA = {} if MODEL == "mlp" else {"image_encoder": "conv", "occlusion_weight": 3.0}
OUT = Path(__file__).with_name("occlusion_recognizer.md" if MODEL == "mlp" else "occlusion_recognizer_conv_occlusion.md")


def cnn_probabilities(rec: LetterRecognizer, images: np.ndarray) -> np.ndarray:
    x = torch.from_numpy(np.asarray(images, dtype=np.float32).reshape(-1, 1, 28, 28))
    with torch.no_grad():
        return torch.softmax(rec.net_(x), dim=1).numpy()


t0 = time.time()
data = load_image_motion(n_per_char=200, seed=SEED, progress=True, n_jobs=2)
train, test = data.split(test_fraction=0.2, seed=SEED)
vae = make("assoc-vae", latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=1, random_state=SEED,
           early_stopping="loss", motion_std=0.3, patience=30, **{"occlusion_weight": 0.0, **EXTRA},
           progress=False).fit(train.images, train.motions, groups=train.groups)
print(f"AssocVAE fitted in {vae.fit_time_s_:.0f} s", flush=True)

# the benchmark's occlusions (all test letters, one random quadrant each) and CEM seeds
rng = np.random.default_rng([SEED, 10])
idx = np.sort(rng.choice(len(test), size=len(test), replace=False))
masks, _ = occlusion_masks(len(idx), rng)
clean = test.images[idx]
truth = merge_same_shape(test.labels[idx])
blank = np.where(masks, clean, 0.0).astype(np.float32)
completed = np.asarray([vae.infer_occluded(clean[j], masks[j], n_iter=20, n_samples=20, random_state=SEED + j).completed
                        for j in range(len(idx))])
ceiling = np.where(masks, clean, vae.reconstruct_images(clean)).astype(np.float32)
print(f"occluded inference done at {time.time() - t0:.0f} s", flush=True)

inputs = {"clean": clean, "completed": completed, "blank": blank, "ceiling": ceiling}
predictions: dict[str, dict[str, np.ndarray]] = {}
fit_s: dict[str, float] = {}
probs: dict[str, list[np.ndarray]] = {k: [] for k in inputs}
classes = None
for s in range(5):
    rec = LetterRecognizer(n_epochs=30, n_threads=1 if s == 0 else 2, random_state=s).fit(train.images, train.labels)
    classes = rec.classes_
    name = f"CNN seed {s}" + (" (the benchmark's)" if s == 0 else "")
    predictions[name] = {k: rec.predict(v) for k, v in inputs.items()}
    fit_s[name] = rec.fit_time_s_
    for k, v in inputs.items():
        probs[k].append(cnn_probabilities(rec, v))
    print(f"{name}: fitted in {rec.fit_time_s_:.0f} s", flush=True)
predictions["mean of the 5 CNNs"] = {k: classes[np.mean(p, axis=0).argmax(1)] for k, p in probs.items()}
fit_s["mean of the 5 CNNs"] = sum(fit_s[n] for n in predictions if n.startswith("CNN"))

flat_train, y_train = train.images.reshape(len(train), -1), merge_same_shape(train.labels)
for name, clf in (("RBF SVM on pixels", SVC(kernel="rbf", C=10.0, gamma="scale")),
                  ("3-NN on pixels", KNeighborsClassifier(n_neighbors=3))):
    t = time.perf_counter()
    clf.fit(flat_train, y_train)
    fit_s[name] = time.perf_counter() - t
    predictions[name] = {k: clf.predict(v.reshape(len(v), -1)) for k, v in inputs.items()}
    print(f"{name}: fitted in {fit_s[name]:.0f} s", flush=True)

lines = ["# Fig. 5.10 class kept, scored by other recognizers (test split)", "",
         f"All {len(idx)} test letters, one random quadrant blanked each; the benchmark's "
         + ("model (AssocVAE, latent 16, lambda 1, `occlusion_weight=0`" if MODEL == "mlp" else
            "conv + occlusion-trained model (AssocVAE, latent 16, lambda 1, `image_encoder='conv'`, `occlusion_weight=3`")
         + f", fitted in {vae.fit_time_s_:.0f} s), occlusions and 20 x 20 CEM seeds. "
         "'kept' = among the letters a recognizer reads correctly clean, the fraction it still reads; 'completed' = "
         "eq. 5.14's fill (the benchmark's number), 'blank' = the quadrant left empty, 'ceiling' = filled from the "
         "model's reconstruction of the clean letter. Every recognizer is trained on the unoccluded training images "
         "only, with its default settings. Written by `occlusion_recognizer_study.py`.", "",
         "| recognizer | clean test letters read | kept, completed [95% CI] | kept, blank | kept, ceiling | fit (s) |",
         "|---|---|---|---|---|---|"]
for name, pred in predictions.items():
    ok = pred["clean"] == truth
    k = int(np.sum(pred["completed"][ok] == truth[ok]))
    lo, hi = wilson_interval(k, int(ok.sum()))
    lines.append(f"| {name} | {100 * ok.mean():.1f}% | {100 * k / ok.sum():.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] | "
                 f"{100 * np.mean(pred['blank'][ok] == truth[ok]):.1f}% | "
                 f"{100 * np.mean(pred['ceiling'][ok] == truth[ok]):.1f}% | {fit_s[name]:.0f} |")
cnn = [p for n, p in predictions.items() if n.startswith("CNN")]
all_cnn_ok = np.all([p["clean"] == truth for p in cnn], axis=0)
kept_all = np.all([p["completed"] == truth for p in cnn], axis=0)
kept_any = np.any([p["completed"] == truth for p in cnn], axis=0)
lines += ["", f"Letters all five CNNs read clean: {int(all_cnn_ok.sum())}; of them, the completed image is read by all five "
          f"in {100 * kept_all[all_cnn_ok].mean():.1f}% and by at least one in {100 * kept_any[all_cnn_ok].mean():.1f}%.",
          "", f"Total time {time.time() - t0:.0f} s on 2 cores."]
OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
