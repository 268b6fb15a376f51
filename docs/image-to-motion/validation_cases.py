"""The validation protocol shared by the occlusion studies of this folder (imported by them).

Only the training split of the image-to-motion data (200 per character, seed 0) is used: the
validation letters are the AssocVAE's own group-wise early-stopping split (10 %, seed 0), the
recognizer is trained without them, and every validation letter is scored with each of its four
quadrants blanked. ``ok`` marks the cases whose clean letter the recognizer reads correctly.
"""
from types import SimpleNamespace

import numpy as np
from iocgym.agents import assoc_vae as av
from iocgym.benchmarks.image_to_motion import LetterRecognizer, merge_same_shape
from iocgym.datasets.image_motion import load_image_motion, quadrant_masks


STUDY_SETTINGS = dict(lr=1e-3, max_epochs=300, n_threads=2, random_state=0, early_stopping="loss", motion_std=0.3,
                      patience=30)
"""The benchmark's AssocVAE training settings, as the studies fit it."""


def training_split():
    """``(train, val_idx, tr_idx)``: the training split of the data set and its validation letters."""
    data = load_image_motion(n_per_char=200, seed=0, progress=True, n_jobs=2)
    train, _ = data.split(test_fraction=0.2, seed=0)
    val_idx, tr_idx = av._split_indices(len(train), 0.1, np.random.default_rng(0), train.groups)
    return train, val_idx, tr_idx


def validation_cases() -> SimpleNamespace:
    """train, val_idx, tr_idx, rec, ok_letter, cases, masks, clean, truth, ok (one case per letter and quadrant)."""
    train, val_idx, tr_idx = training_split()
    rec = LetterRecognizer(n_epochs=30, n_threads=2, random_state=0).fit(train.images[tr_idx], train.labels[tr_idx])
    ok_letter = rec.predict(train.images[val_idx]) == merge_same_shape(train.labels[val_idx])
    cases = np.repeat(val_idx, 4)
    masks = quadrant_masks()[np.tile(np.arange(4), len(val_idx))]
    clean, truth, ok = train.images[cases], merge_same_shape(train.labels[cases]), np.repeat(ok_letter, 4)
    print(f"validation letters {len(val_idx)}, clean-correct {int(ok_letter.sum())}, cases {int(ok.sum())}", flush=True)
    return SimpleNamespace(train=train, val_idx=val_idx, tr_idx=tr_idx, rec=rec, ok_letter=ok_letter, cases=cases,
                           masks=masks, clean=clean, truth=truth, ok=ok)


def validation_scores(model: av.AssocVAE, V: SimpleNamespace) -> tuple[float, float, float]:
    """(motion error on the validation letters, class kept by the completed image, class kept by
    the encoder's guess pasted the same way) of a model fitted on ``V.tr_idx``; eq. 5.14 with the
    benchmark's 20 x 20 CEM, seed = case index among the clean-correct cases."""
    err = np.linalg.norm(model.predict(V.train.images[V.val_idx]) - V.train.motions[V.val_idx], axis=1).mean()
    res = [model.infer_occluded(V.clean[j], V.masks[j], n_iter=20, n_samples=20, random_state=j)
           for j in np.flatnonzero(V.ok)]
    truth = V.truth[V.ok]
    kept = np.mean(V.rec.predict(np.asarray([r.completed for r in res])) == truth)
    guess = np.where(V.masks[V.ok], V.clean[V.ok], np.asarray([r.history_images[0] for r in res]))
    return float(err), float(kept), float(np.mean(V.rec.predict(guess) == truth))


def protocol_sentence(V: SimpleNamespace) -> str:
    """The protocol line of the validation-study tables: what was fitted on what and what is scored."""
    return (f"Fitted on the training split without its {len(V.val_idx)} validation letters (group-wise, seed 0); scored "
            "on the validation letters only. Motion error = Euclidean distance in coefficient space (Fig. 5.9's metric). "
            f"Class kept = of the {int(V.ok.sum())} (letter, quadrant) cases whose clean letter the recognizer reads, the "
            "fraction still read after eq. 5.14 (20 x 20 diagonal CEM, observed pixels kept).")
