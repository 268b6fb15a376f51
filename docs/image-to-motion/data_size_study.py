"""Learning curve of the chapter-5 shortfalls over the number of human originals (issue 12).

The benchmark trains on about 15 UJI v1 originals per character (11 writers x 2 sessions, 80 %
of them), the thesis on UJI v2 (60 writers). This study trains on nested subsets of 25 / 50 /
75 / 100 % of the training originals of every character (all their augmented copies kept) and
scores each model on the *whole, fixed* test split of the benchmark (seed 0, 200 copies per
original):

* the motion prediction error of the AssocVAE (latent 16, lambda 1, the benchmark's settings)
  and of the best GMM baseline (``gmm-diag``, K by BIC), and their ratio (issue: <= 0.5);
* the occluded-quadrant class kept (eq. 5.14, latent CEM 20 x 20, the benchmark's protocol: one
  random quadrant per test letter, the recognizer trained once on all unoccluded training
  images; issue: >= 85 %).

At 100 % it is the benchmark's own run. Writes ``data_size.json`` and ``data_size.md`` in
OUT_DIR. About 20 min on 2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/data_size_study.py [OUT_DIR]
"""
import json
import sys
import time
from pathlib import Path

import numpy as np

from iocgym.agents import assoc_vae as _assoc_vae  # noqa: F401  (torch first)
from iocgym.agents import make
from iocgym.benchmarks.common import wilson_interval
from iocgym.benchmarks.image_to_motion import LetterRecognizer, merge_same_shape, occlusion_masks
from iocgym.datasets.image_motion import load_image_motion

FRACTIONS = (0.25, 0.5, 0.75, 1.0)
SEED = 0


def nested_groups(train, rng):
    """For each character, its training originals in one random order (prefixes = nested subsets)."""
    return {lab: rng.permutation(np.unique(train.groups[train.labels == lab])) for lab in np.unique(train.labels)}


def main(out_dir: Path) -> None:
    t0 = time.time()
    out_dir.mkdir(parents=True, exist_ok=True)
    data = load_image_motion(n_per_char=200, seed=SEED, progress=True, n_jobs=2)
    train, test = data.split(test_fraction=0.2, seed=SEED)
    print(f"data {len(train)} train / {len(test)} test, {time.time() - t0:.0f} s", flush=True)
    recognizer = LetterRecognizer(n_epochs=30, n_threads=1, random_state=SEED).fit(train.images, train.labels)
    truth = merge_same_shape(test.labels)
    ok_clean = recognizer.predict(test.images) == truth
    rng = np.random.default_rng([SEED, 10])  # the benchmark's occlusion draw (all test letters)
    idx = np.sort(rng.choice(len(test), size=len(test), replace=False))
    masks, _ = occlusion_masks(len(idx), rng)
    print(f"recognizer {recognizer.fit_time_s_:.0f} s, clean-correct {ok_clean.sum()}/{len(test)}", flush=True)

    order = nested_groups(train, np.random.default_rng([SEED, 12]))
    results = []
    for frac in FRACTIONS:
        keep = np.concatenate([g[:max(1, int(round(frac * len(g))))] for g in order.values()])
        sub = train.subset(np.isin(train.groups, keep))
        n_orig = len(np.unique(sub.groups))
        vae = make("assoc-vae", latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=1,
                   random_state=SEED, early_stopping="loss", motion_std=0.3, patience=30).fit(
            sub.images, sub.motions, groups=sub.groups)
        vae_err = np.linalg.norm(vae.predict(test.images) - test.motions, axis=1).mean()
        gmm = make("gmm-diag", random_state=SEED).fit(sub.images, sub.motions, groups=sub.groups)
        gmm_err = np.linalg.norm(gmm.predict(test.images) - test.motions, axis=1).mean()
        completed = np.asarray([vae.infer_occluded(test.images[i], masks[j], n_iter=20, n_samples=20,
                                                   random_state=SEED + j).completed for j, i in enumerate(idx)])
        pred = recognizer.predict(completed)
        ok = ok_clean[idx]
        kept = int(np.sum(pred[ok] == truth[idx][ok]))
        lo, hi = wilson_interval(kept, int(ok.sum()))
        row = {"fraction": frac, "originals": n_orig, "originals_per_char": n_orig / len(order), "pairs": len(sub),
               "assoc_vae_error": float(vae_err), "gmm_diag_error": float(gmm_err), "gmm_diag_K": int(gmm.n_components_),
               "ratio": float(vae_err / gmm_err), "class_kept": kept / int(ok.sum()), "class_kept_ci": [lo, hi],
               "clean_correct": int(ok.sum()), "vae_best_epoch": int(vae.best_epoch_), "elapsed_s": time.time() - t0}
        results.append(row)
        print(json.dumps(row), flush=True)
        (out_dir / "data_size.json").write_text(json.dumps(results, indent=1))

    lines = ["| originals used | per character | AssocVAE error | GMM diag error (K) | ratio | class kept [95% CI] |",
             "|---|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['fraction']:.0%} ({r['originals']}) | {r['originals_per_char']:.1f} | {r['assoc_vae_error']:.3f} "
                     f"| {r['gmm_diag_error']:.3f} ({r['gmm_diag_K']}) | {r['ratio']:.2f} "
                     f"| {r['class_kept']:.1%} [{r['class_kept_ci'][0]:.1%}, {r['class_kept_ci'][1]:.1%}] |")
    lines += ["", f"- `docs/image-to-motion/data_size_study.py`: nested subsets of the training originals of every "
              f"character (all their augmented copies), scored on the whole test split ({len(test)} letters; "
              f"{int(ok_clean.sum())} read correctly when clean by the recognizer trained once on all training images); "
              "motion error = mean Euclidean distance in the 147-D coefficient space; the 100% row is the "
              "`image-to-motion` benchmark's own run."]
    (out_dir / "data_size.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines), flush=True)


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "data_size_out"))
