"""Benchmark ``image-to-motion``: the associative VAE against GMM baselines (thesis 5.6, Fig. 5.6-5.12).

Data: :func:`iocgym.datasets.image_motion.load_image_motion` (UJI v1 single-stroke letters and
digits -> Baxter joint motion by iLQR -> 147 RBF coefficients, paired with the 28 x 28 image the
motion draws; sigma-lognormal augmentation), split by origin group (an augmented copy never sits
on the other side of its original; option ``split=writer`` holds out whole writers instead) into
train and a held-out test split.

1. **Model selection.** ``assoc-vae`` (:class:`iocgym.agents.assoc_vae.AssocVAE`) is fitted for every
   (latent size, lambda) of a small grid; every fit early-stops on the same group-wise validation
   split of the training data, and the pair with the lowest *validation* image -> motion reconstruction error
   (in the model's scaled coefficient units, through the shared latent) is kept (``grid.md``) and saved to
   ``assoc_vae.pt`` (:meth:`~iocgym.agents.assoc_vae.AssocVAE.load`; the studio's chapter 5 Draw
   backend: ``iocgym serve --assoc-vae <out>/assoc_vae.pt``). GMMs
   (``gmm-full``, ``gmm-diag``, ``gmm-full-pca``, ``gmm-diag-pca``) pick their number of components
   by BIC on the training data (Fig. 5.6, ``fig5_6_bic.png``).
2. **Fig. 5.9** motion prediction error on the test split: Euclidean distance in the 147-D
   coefficient space, mean and sd per method; training time and image -> motion latency per sample.
   Reference rows: the training mean motion, the class mean (oracle label), and regression from
   the *exact* pen path (oracle; :func:`_path_oracles`): ridge on the timed path and on the shape
   alone, and kernel ridge on the shape. The image shows at most the shape (not even the writing
   direction, which the oracles get), so the shape-only rows are what a perfect image reader with
   such a map would reach: the timing of the stroke is invisible.
3. **Fig. 5.7** images and Cartesian pen paths decoded along the first two latent axes in
   [-5, 5] (the other coordinates 0), and how far those paths leave the writing surface.
4. **Fig. 5.10** occluded input: one random quadrant of each held-out letter is blanked; the latent
   is searched by CEM (eq. 5.14, 20 iterations x 20 samples, diagonal proposal; the earlier
   full-covariance setting is reported next to it); a recognizer (:class:`LetterRecognizer`,
   a small CNN trained on the augmented *unoccluded training* images, same-shape characters merged,
   :data:`SAME_SHAPE_CLASSES`) classifies the clean, the occluded and the recovered test images;
   "class kept" is reported among the letters it recognizes when clean and over all of them, for
   the decoded image and for the *completed* image (the observed pixels kept as seen and only the
   blanked quadrant filled from the decoded one, :attr:`iocgym.agents.assoc_vae.OcclusionResult.completed`), next to the
   occluded image left as it is (no recovery). Two references: the quadrant filled from the model's
   reconstruction of the *clean* letter (a ceiling for the completed image: what the decoder gives
   when the hidden pixels are known) and from the training image nearest on the observed pixels
   (:func:`nearest_neighbour_fill`, no model). And the letter the robot would *write*: the class kept
   by the pen-down image that the motion of eq. 5.14's latent draws, next to that of the motion
   predicted from the clean letter (what the occlusion costs the written letter).
5. **Fig. 5.11-5.12** posterior trajectory optimization on the novel symbols: CEM on the cost of
   what the robot would write, :func:`~iocgym.datasets.image_motion.writing_cost` (the negative of
   ``ImageToMotionWriting-v0``'s reward by forward kinematics: the pixel error of the image the pen
   draws where its tip is within 1.5 mm of the surface, plus 1000 per m of mean tip height and
   1e5 per m of mean depth commanded into the board beyond 1.5 mm; until 2026-12-24 every point of
   the path inked, wherever the pen was, and the searches ended on motions that lift the pen by
   centimetres, then, without the depth term, on motions driven centimetres into the board, whose
   ink the env's pen, dragged by friction, does not put where forward kinematics says), seeded by each
   initializer: ``straight-line`` (joint-space line between the mean start and end poses of the
   training motions), ``assoc-vae full`` (50 samples over the coefficients), ``assoc-vae latent``
   (20 samples over the latent) and every GMM (50 samples over the coefficients; every
   coefficient-space search draws them from the same training-covariance-shaped proposal, option
   ``posterior_proposal``); with
   ``conv_encoder``, also ``assoc-vae conv full`` / ``latent``, the same two searches seeded by the
   conv-encoder model (beyond the thesis). Same CEM settings (iterations, initial spread,
   temperature) for all. Per initializer against the straight line: the symbols with a lower mean
   final cost, the runs compared run r against run r (index-paired, own seeds), and (with ``posterior_seeds`` >= 2) the symbols whose
   difference is beyond Welch's 95% t interval over the CEM runs, either way, by the searched
   cost and by the pixel error executed in the env.

**Coefficient conditioning.** The 20 normalized RBFs plus the linear feature are nearly collinear
(condition ~9,300); since generator version 3 the data set's coefficients are a small ridge fit
towards each trajectory's mean posture (:data:`iocgym.datasets.image_motion.MOTION_RIDGE`), so the
Euclidean coefficient error of Fig. 5.9 measures trajectory differences instead of swings along
the invisible direction. ``refit_ridge`` (default 0 = off) re-fits a set loaded with ``dataset``
that was made by an older generator the same way; the joint-trajectory RMS error, which does not
depend on the coefficient basis, is reported as well.

Options (``--set key=value``): ``dataset`` (path of a saved :class:`ImageMotionPairs` ``.npz`` to
use instead of :func:`load_image_motion`), ``redraw`` (only for such an old ``dataset``: re-draw every image and
pen path from its motion with the current :func:`draw_images` / :func:`motions_to_paths`, so that
it agrees with the drawing used as the posterior cost; fresh sets already do; default false),
``refit_ridge`` (see above; default 0 = keep the coefficients as generated), ``n_per_char`` (pairs per character; 200, quick 8; the first run generates the set, ~9 min on 2 cores), ``chars``
(default all single-stroke labels; quick ``aos2``), ``data_home`` (dataset cache folder),
``latent_grid`` (``8,16``; quick ``2,4``), ``lambda_grid`` (``1,10``; quick ``1``), ``lr`` (1e-3, quick 2e-3;
the thesis's 1e-4 needs ~10x the epochs), ``max_epochs`` (300; quick 25), ``n_occluded`` (held-out
letters in the occlusion test, drawn at random; ``all``, the whole test split, by default; quick 10), ``recognizer_epochs`` (30, quick 4),
``early_stopping`` (the AssocVAE validation score: ``loss`` = eq. 5.12, default;
``reconstruction`` = image BCE + motion NLL; ``reconstruction+cross`` = those + the image -> motion
NLL; on the n_per_char=40 set the three restore models with validation image BCE 203 / 235 / 207
and image -> motion MSE 0.479 / 0.513 / 0.491: training longer only overfits), ``patience`` (30;
quick the agent's 6), ``motion_std`` (sigma of the Gaussian motion decoder in scaled units, 0.3:
with latent 8 / 16, lambda 1, validation image BCE 203 / 197 at 0.1, 186 / 183 at 0.3, 173 (latent
8) at 1.0, and image -> motion MSE 0.479 / 0.453, 0.476 / 0.442, 0.523: 0.3 is best or close on both),
``occlusion_weight`` (3; 0 skips it: a second AssocVAE with the selected latent size and lambda and
:class:`~iocgym.agents.assoc_vae.AssocVAE`'s ``occlusion_weight`` - its image encoder also trained
on quadrant-occluded training images, beyond the thesis - is scored on the same test letters, the
same occlusions and the same CEM seeds: its Fig. 5.9 error and its Fig. 5.10 class kept, the
trade-off between the two; weight 3 was the best of 1 / 3 / 10 / 30 on the validation split of the
training letters, ``docs/image-to-motion/occlusion_encoder_study.py``), ``occlusion_members`` (1 = off, quick 2:
with ``occlusion_weight`` > 0, that model and ``occlusion_members - 1`` more that differ only in
``random_state`` (+1, +2, ...) are also scored as their mean, :class:`~iocgym.agents.assoc_vae.AssocVAEEnsemble`,
beyond the thesis: the mean motion for Fig. 5.9 and the mean recovered image for Fig. 5.10. 5 was the
best of 1-5 on the validation split (84.8 % against 83.3 % for one model on average,
``docs/image-to-motion/occlusion_ensemble_study.py``). It is off by default for its 4x fit time
(+4.7 min); that choice is not blind to the test split, where 5 had kept 81.6 % against 81.9 % for
its first member, at error 0.434 against 0.441 (on the data set generated before 2026-12-24; the
option adds rows and changes no other row);
``docs/image-to-motion/occlusion-ensemble/table.md`` is the run with 5),
``image_encoder`` (the grid's image encoder: ``mlp``, the thesis's Fig. 5.5, default; or ``conv``,
see :class:`~iocgym.agents.assoc_vae.AssocVAE`), ``conv_encoder`` (true; false skips it: with the
``mlp`` grid, a further AssocVAE with the selected latent size and lambda but
``image_encoder="conv"`` - beyond the thesis, a convolutional image encoder; validation image ->
motion error 0.357 against 0.425 with the MLP, ``docs/image-to-motion/conv_encoder_study.py`` -
is scored like the occlusion-trained one: its Fig. 5.9 error and ratio and its Fig. 5.10 class
kept, and it seeds the posterior search too (``assoc-vae conv full`` / ``latent``); with
``occlusion_weight`` > 0 a conv model trained with that weight too, the best setting on
the validation letters, 83.1 % kept at error 0.367, ``docs/image-to-motion/conv_occlusion_study.py``),
``posterior_iter`` (20; quick 6), ``posterior_seeds`` (CEM runs per symbol and initializer, each
with its own seed; 5, quick 1: one CEM run is a noisy score - in two full runs the same settings
gave the moon 36.9 and 95.6 from the AssocVAE's guess - so the final cost is reported as the mean
+- sd over the runs, an initializer "wins" a symbol when its mean is lower, and the runs are also
counted pairwise, run r of one initializer against run r of the other; run 0 has the seed of
the single-run protocol), ``posterior_proposal`` (the full-space searches' proposal, the same for
every initializer: ``correlated``, default, a Gaussian shaped by the training motions' covariance,
:func:`~iocgym.agents.posterior_optimization.motion_covariance_basis`, so a sample moves neighbouring
coefficients and coupled joints together as the human letters do; or ``diagonal``, independent
coefficients scaled by their training sd, the default before 2026-12-25: kept on the board by the
writing cost, its 147 independent perturbations rarely improved on the start, and its searches ended
near the cost of writing nothing; with ``correlated`` the same 20 x 50 budget ends at a third to a
half of that cost, from the straight line and from the AssocVAE alike), ``symbols``
(comma list of novel symbols; quick ``square``), ``posterior_gmms`` (also seed the posterior
optimization with every GMM; true, quick false), ``torch_threads`` (1), ``split`` (what the
train / test split keeps apart, :meth:`~iocgym.datasets.image_motion.ImageMotionPairs.split`:
``origin``, each human original with its augmented copies, default, so the test letters are new
samples of the training writers; ``writer``, about a fifth of the writers with all they wrote,
so the test letters are of unseen writers).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from iocgym.benchmarks import accepts_keywords
from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, finish, group_bootstrap_interval,
                                      machine_note, name_list, number_list, progress, typed_options, welch_interval,
                                      wilson_interval)

DESCRIPTION = "Ch. 5.6: associative VAE vs GMMs: image -> Baxter motion, occluded input, posterior CEM (Fig. 5.6-5.12)"
PROTOCOL = "ImageToMotion"
DEFAULT_AGENTS = ["assoc-vae", "gmm-full", "gmm-diag", "gmm-full-pca", "gmm-diag-pca"]
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
PARALLEL_UNITS = "the data set generation workers of a first run (the fits run in torch threads, option torch_threads)"
OPTIONS = ("dataset", "redraw", "refit_ridge", "n_per_char", "chars", "data_home", "latent_grid", "lambda_grid", "lr", "max_epochs", "n_occluded",
           "recognizer_epochs", "early_stopping", "patience", "motion_std", "occlusion_weight", "occlusion_members",
           "posterior_iter", "posterior_seeds", "posterior_proposal", "symbols", "posterior_gmms", "torch_threads", "image_encoder", "conv_encoder", "split")
COLUMNS = ["figure", "method", "case", "metric", "value", "sd", "n"]
QUICK_CHARS = "aos2"
CHECKPOINTS = (3, 8, 13, 18)
POSTERIOR_PROPOSALS = ("correlated", "diagonal")


def _limit_threads() -> Any:
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        return None
    return threadpool_limits(1)


def _flag(value: Any, name: str) -> bool:
    """A boolean option: a bool or one of true/false/yes/no/1/0."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes"):
        return True
    if text in ("0", "false", "no"):
        return False
    raise ValueError(f"{name} must be true or false, got {value!r}")


def _count_or_all(value: Any, name: str, allow_all: bool = True) -> int | None:
    """A positive integer option, or ``None`` for ``"all"`` (when ``allow_all``)."""
    if allow_all and value == "all":
        return None
    try:
        n = int(value)
        ok = not isinstance(value, bool) and n == float(value) and n >= 1
    except (TypeError, ValueError):
        ok = False
    if not ok:
        allowed = "a positive integer or 'all'" if allow_all else "a positive integer"
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return n


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _suptitle(fig: Any, text: str, fontsize: float) -> None:
    """``fig.suptitle`` wrapped to the figure's width (a quick run's narrow figure clipped it)."""
    import textwrap

    per_line = max(20, int(fig.get_figwidth() * 130 / fontsize))  # ~0.55 em per character
    fig.suptitle(textwrap.fill(text, per_line), fontsize=fontsize)


SAME_SHAPE_CLASSES = ("cC", "kK", "oO0", "pP", "sS", "uU", "vV", "wW", "xX", "zZ", "lIi", "jJ")
"""Characters whose single-stroke glyphs are the same shape once the image pipeline has normalized
size and position (so no image recognizer can tell them apart): the case pairs c/C, k/K, o/O (and
the digit 0), p/P, s/S, u/U, v/V, w/W, x/X, z/Z, the vertical bars l/I/dotless i (a single-stroke
``i`` has no dot) and the dotless j/J. Each group is one class of the Fig. 5.10 recognizer, named
after its first member."""


def merge_same_shape(labels: np.ndarray) -> np.ndarray:
    """Map every label to its :data:`SAME_SHAPE_CLASSES` representative (others unchanged)."""
    table = {c: group[0] for group in SAME_SHAPE_CLASSES for c in group}
    return np.asarray([table.get(str(lab), str(lab)) for lab in np.asarray(labels)], dtype=str)


class LetterRecognizer:
    """The Fig. 5.10 recognizer: a small CNN on 28 x 28 images, trained with shift/scale/rotation augmentation.

    Three 3x3 conv layers (32, 64, 64 channels, ReLU, 2x2 max pooling) -> 128 ReLU (dropout 0.3) ->
    one logit per class; Adam (lr 1e-3, batch 64) for ``n_epochs`` epochs on random affine
    copies of the training images (scale 0.85-1.15, aspect 0.85-1.15, rotation +-0.2 rad, shift
    +-6 % of the side), as the thesis's recognizer is trained on unoccluded images only. Labels
    are merged by :func:`merge_same_shape` (set ``merge=False`` to keep every character).
    """

    def __init__(self, n_epochs: int = 30, merge: bool = True, n_threads: int = 1, random_state: int = 0) -> None:
        self.n_epochs = n_epochs
        self.merge = merge
        self.n_threads = n_threads
        self.random_state = random_state

    def _labels(self, labels: np.ndarray) -> np.ndarray:
        return merge_same_shape(labels) if self.merge else np.asarray(labels, dtype=str)

    @staticmethod
    def _net(n_classes: int) -> Any:
        import torch.nn as nn

        return nn.Sequential(
            nn.Conv2d(1, 32, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(32, 64, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(64, 64, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Flatten(), nn.Linear(64 * 3 * 3, 128), nn.ReLU(), nn.Dropout(0.3), nn.Linear(128, n_classes))

    @staticmethod
    def _augment(x: Any, gen: Any) -> Any:
        import torch
        import torch.nn.functional as F

        n = x.shape[0]
        sc = torch.empty(n).uniform_(0.85, 1.15, generator=gen)
        asp = torch.empty(n).uniform_(0.85, 1.15, generator=gen)
        rot = torch.empty(n).uniform_(-0.2, 0.2, generator=gen)
        theta = torch.zeros(n, 2, 3)
        theta[:, 0, 0], theta[:, 0, 1] = sc * asp * torch.cos(rot), -sc * torch.sin(rot)
        theta[:, 1, 0], theta[:, 1, 1] = sc * asp * torch.sin(rot), sc * torch.cos(rot)
        theta[:, :, 2] = torch.empty(n, 2).uniform_(-0.12, 0.12, generator=gen)
        grid = F.affine_grid(theta, list(x.shape), align_corners=False)
        return F.grid_sample(x, grid, align_corners=False)

    def fit(self, images: np.ndarray, labels: np.ndarray) -> "LetterRecognizer":
        """Train on ``(n, 28, 28)`` images in [0, 1] and their character labels; returns self."""
        import time as _time

        import torch
        import torch.nn.functional as F

        images = np.asarray(images, dtype=np.float32)
        if images.ndim != 3 or images.shape[1:] != (28, 28):
            raise ValueError(f"images must have shape (n, 28, 28), got {images.shape}")
        y = self._labels(labels)
        if len(y) != len(images):
            raise ValueError(f"{len(images)} images but {len(y)} labels")
        self.classes_ = np.unique(y)
        t0 = _time.perf_counter()
        old = torch.get_num_threads()
        torch.set_num_threads(int(self.n_threads))
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(self.random_state))
                gen = torch.Generator().manual_seed(int(self.random_state) + 1)
                net = self._net(len(self.classes_))
                opt = torch.optim.Adam(net.parameters(), lr=1e-3)
                X = torch.from_numpy(images[:, None])
                Y = torch.from_numpy(np.searchsorted(self.classes_, y))
                for _ in range(int(self.n_epochs)):
                    net.train()
                    perm = torch.randperm(len(X), generator=gen)
                    for b in range(0, len(X), 64):
                        idx = perm[b:b + 64]
                        loss = F.cross_entropy(net(self._augment(X[idx], gen)), Y[idx])
                        opt.zero_grad(set_to_none=True)
                        loss.backward()
                        opt.step()
                net.eval()
        finally:
            torch.set_num_threads(old)
        self.net_ = net
        self.fit_time_s_ = _time.perf_counter() - t0
        return self

    def predict(self, images: np.ndarray) -> np.ndarray:
        """The (merged) class of each ``(n, 28, 28)`` image."""
        import torch

        x = torch.from_numpy(np.asarray(images, dtype=np.float32).reshape(-1, 1, 28, 28))
        with torch.no_grad():
            return self.classes_[self.net_(x).argmax(1).numpy()]

    def score(self, images: np.ndarray, labels: np.ndarray) -> float:
        """Fraction of images whose (merged) class is predicted correctly."""
        return float(np.mean(self.predict(images) == self._labels(labels)))


def occlusion_masks(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random quadrant occlusions: ``(n, 28, 28)`` bool masks (True = observed) and the quadrants 0-3."""
    from iocgym.datasets.image_motion import quadrant_masks

    quad = rng.integers(0, 4, n)
    return quadrant_masks()[quad], quad


def nearest_neighbour_fill(images: np.ndarray, masks: np.ndarray, library: np.ndarray) -> np.ndarray:
    """Fill each image's unobserved pixels from the ``library`` image nearest on its observed pixels.

    A non-parametric reference for Fig. 5.10: ``images`` and ``masks`` are ``(n, 28, 28)`` (True =
    observed), ``library`` ``(m, 28, 28)``; the distance is the squared Euclidean one over the
    observed pixels of each image, and the observed pixels are kept as seen. Images that share a
    mask are searched together as one matrix product. Returns a new ``(n, 28, 28)`` array.
    """
    images, masks, library = np.asarray(images, np.float32), np.asarray(masks, bool), np.asarray(library, np.float32)
    if images.shape != masks.shape or images.shape[1:] != (28, 28) or library.ndim != 3 or library.shape[1:] != (28, 28):
        raise ValueError(f"need images and masks of one shape (n, 28, 28) and a (m, 28, 28) library, got "
                         f"{images.shape}, {masks.shape}, {library.shape}")
    flat_images, flat_lib = images.reshape(len(images), -1), library.reshape(len(library), -1)
    filled = images.copy()
    patterns, which = np.unique(masks.reshape(len(masks), -1), axis=0, return_inverse=True)
    for k, observed in enumerate(patterns):
        rows = np.flatnonzero(which.ravel() == k)  # ravel: the inverse's shape differs across numpy 2.x
        seen = flat_images[rows][:, observed]
        lib = flat_lib[:, observed]
        dist = (lib**2).sum(1)[None] - 2.0 * seen @ lib.T  # + |seen|^2, the same for every candidate
        nearest = library[np.argmin(dist, axis=1)]
        filled[rows] = np.where(masks[rows], images[rows], nearest)
    return filled


def _fit_vae_grid(train: Any, latents: list[int], lambdas: list[float], lr: float, max_epochs: int,
                  threads: int, seed: int, quick: bool, config: BenchmarkConfig, early_stopping: str = "loss",
                  patience: int | None = None, motion_std: float = 0.3,
                  image_encoder: str = "mlp") -> tuple[Any, list[dict]]:
    from iocgym.agents import make

    grid_rows, best, best_score = [], None, np.inf
    combos = [(k, lam) for k in latents for lam in lambdas]
    for i, (k, lam) in enumerate(progress(combos, config, "AssocVAE grid")):
        model = make("assoc-vae", quick=quick, latent_dim=int(k), assoc_weight=float(lam), lr=lr,
                     max_epochs=max_epochs, n_threads=threads, random_state=seed, early_stopping=early_stopping,
                     motion_std=float(motion_std), image_encoder=image_encoder,
                     **({} if patience is None else {"patience": int(patience)}),
                     progress=config.progress).fit(train.images, train.motions, groups=train.groups)
        h, b = model.history_, model.best_epoch_
        score = float(h["val_cross_motion_mse"][b])
        grid_rows.append({"latent_dim": int(k), "lambda": float(lam), "val_image_to_motion_mse": score,
                          "val_motion_mse": float(h["val_motion_mse"][b]), "val_image_bce": float(h["val_image_bce"][b]),
                          "val_assoc": float(h["val_assoc"][b]), "epochs": model.n_epochs_, "best_epoch": b,
                          "fit_time_s": model.fit_time_s_})
        if score < best_score:
            best, best_score = model, score
    return best, grid_rows


def arc_length_resample(paths: np.ndarray, n: int = 100) -> np.ndarray:
    """``(N, T, 2)`` pen paths resampled at ``n`` points equally spaced in arc length: the shape
    of each path with its timing removed (what an image of it can show, up to resolution and the
    writing direction)."""
    paths = np.asarray(paths, dtype=float)
    seg = np.linalg.norm(np.diff(paths, axis=1), axis=2)
    arc = np.concatenate([np.zeros((len(paths), 1)), np.cumsum(seg, axis=1)], axis=1)
    out = np.empty((len(paths), n, 2))
    for i, (p, s) in enumerate(zip(paths, arc)):
        u = np.linspace(0.0, s[-1], n)
        out[i, :, 0], out[i, :, 1] = np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])
    return out


def _path_oracles(train: Any, test: Any, alphas: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1),
                  kernel_grid: tuple[tuple[float, float], ...] = ((0.3, 1e-2), (0.3, 1e-1), (1.0, 1e-2), (1.0, 1e-1)),
                  ) -> dict[str, tuple[np.ndarray, str]]:
    """Reference bounds for Fig. 5.9: regression to the motion from the **exact** pen path instead
    of its image. Ridge once with the path's timing (``timed path``) and once on pure shape
    (``shape only``: arc-length resampled, see :func:`arc_length_resample`); and kernel ridge
    regression (RBF kernel on the standardized shape, ``gamma = g / dim``) on the shape, a
    nonlinear reader. An image holds at most the shape (without the writing direction, which
    these oracles are given), so the shape-only errors are what a perfect image reader with such a
    map would reach. Hyperparameters are chosen by 3-fold group-wise cross-validation on the
    training split; returns ``{case: (per-letter test errors, chosen hyperparameters)}``."""
    from sklearn.kernel_ridge import KernelRidge
    from sklearn.linear_model import Ridge
    from sklearn.model_selection import GroupKFold, cross_val_score

    def chosen(make: Any, grid: list[Any], X: np.ndarray) -> Any:
        score = [cross_val_score(make(v), X, train.motions, groups=train.groups, cv=GroupKFold(n_splits=3),
                                 scoring="neg_mean_squared_error").mean() for v in grid]
        return grid[int(np.argmax(score))]

    out = {}
    for case, fn in (("timed path", lambda p: np.asarray(p, float)), ("shape only", arc_length_resample)):
        X, Xt = fn(train.paths).reshape(len(train.paths), -1), fn(test.paths).reshape(len(test.paths), -1)
        alpha = chosen(lambda a: Ridge(alpha=a), list(alphas), X)
        pred = Ridge(alpha=alpha).fit(X, train.motions).predict(Xt)
        out[case] = (np.linalg.norm(pred - test.motions, axis=1), f"alpha {alpha:g}")
    X = arc_length_resample(train.paths).reshape(len(train.paths), -1)
    Xt = arc_length_resample(test.paths).reshape(len(test.paths), -1)
    mu, sd = X.mean(axis=0), X.std(axis=0) + 1e-9
    X, Xt = (X - mu) / sd, (Xt - mu) / sd
    dim = X.shape[1]
    krr = lambda v: KernelRidge(alpha=v[1], kernel="rbf", gamma=v[0] / dim)  # noqa: E731
    g, a = chosen(krr, list(kernel_grid), X)
    pred = krr((g, a)).fit(X, train.motions).predict(Xt)
    out["shape only, kernel ridge"] = (np.linalg.norm(pred - test.motions, axis=1), f"gamma {g:g}/dim, alpha {a:g}")
    return out


def _latency(model: Any, images: np.ndarray, repeats: int = 10) -> tuple[float, float]:
    """(batched ms per sample over ``images``, ms for a single image)."""
    t0 = time.perf_counter()
    model.predict(images)
    batched = (time.perf_counter() - t0) / len(images) * 1e3
    t0 = time.perf_counter()
    for i in range(repeats):
        model.predict(images[i % len(images)][None])
    single = (time.perf_counter() - t0) / repeats * 1e3
    return batched, single


def _plot_latent_walk(path: Any, vae: Any, paths_fn: Any, n: int = 7) -> float:
    """Fig. 5.7: decoded images and pen paths on a grid of (z1, z2) in [-5, 5]^2; returns the max surface deviation."""
    from iocgym.datasets.image_motion import surface_deviation

    plt = _plt()
    k = vae.net_.latent_dim
    g = np.linspace(-5, 5, n)
    Z = np.zeros((n * n, k))
    Z[:, 0] = np.repeat(g, n)
    if k > 1:
        Z[:, 1] = np.tile(g, n)
    imgs = vae.decode_images(Z)
    motions = vae.decode_motions(Z)
    paths = paths_fn(motions)
    dev = float(np.max(np.abs(surface_deviation(motions))))
    fig, axes = plt.subplots(n, 2 * n, figsize=(2 * n * 1.0, n * 1.0))
    for idx in range(n * n):
        r, c = divmod(idx, n)
        ax = axes[n - 1 - c, r]  # z1 along columns, z2 up the rows
        ax.imshow(imgs[idx], cmap="gray", vmin=0, vmax=1)
        ax = axes[n - 1 - c, n + r]
        p = paths[idx] * 100
        ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.0)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_facecolor("#f4f4f4")
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    _suptitle(fig, f"Fig. 5.7: decoded images (left) and pen paths on the surface (right, cm) for z1 (columns), z2 (rows) "
                 f"in [-5, 5]; latent {k}-D; max |height above surface| {dev * 1e3:.2f} mm", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return dev


def _plot_bic(path: Any, gmms: dict[str, Any]) -> None:
    plt = _plt()
    from matplotlib.ticker import NullLocator

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    grids: list[set[int]] = [set(), set()]
    for name, m in gmms.items():
        side = 1 if name.endswith("pca") else 0
        ks = sorted(m.bic_)
        grids[side].update(ks)
        axes[side].plot(ks, [m.bic_[k] for k in ks], "o-", label=f"{name} (K={m.n_components_})")
    for ax, grid, title in zip(axes, grids, ("(a) complete features", "(b) per-modality PCA, 99 % variance")):
        ax.set_xscale("log")
        ax.xaxis.set_minor_locator(NullLocator())
        ax.set_xticks(sorted(grid), [str(k) for k in sorted(grid)])  # the grid's K, not 2x10^0
        ax.set_xlabel("components K")
        ax.set_ylabel("BIC (train)")
        ax.set_title(f"Fig. 5.6 {title}", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_errors(path: Any, errors: dict[str, np.ndarray]) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    names = list(errors)
    ax.bar(range(len(names)), [errors[n].mean() for n in names], yerr=[errors[n].std() for n in names], capsize=4,
           color=["tab:red" if n == "assoc-vae" else "tab:gray" for n in names])
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, fontsize=8)
    ax.set_ylabel("|motion - truth| (coefficients, rad)")
    ax.set_title("Fig. 5.9: image -> motion error on the held-out test split (mean +- sd)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _plot_occlusion(path: Any, cases: list[dict], paths_fn: Any) -> None:
    plt = _plt()
    n = len(cases)
    cols = 2 + len(CHECKPOINTS) + 2
    fig, axes = plt.subplots(n, cols, figsize=(cols * 1.4, n * 1.4), squeeze=False)
    for r, case in enumerate(cases):
        axes[r, 0].imshow(case["clean"], cmap="gray", vmin=0, vmax=1)
        axes[r, 1].imshow(np.where(case["mask"], case["clean"], 0.35), cmap="gray", vmin=0, vmax=1)
        hist = case["result"].history_images
        for j, it in enumerate(CHECKPOINTS):
            axes[r, 2 + j].imshow(hist[min(it, len(hist) - 1)], cmap="gray", vmin=0, vmax=1)
        axes[r, -2].imshow(case["result"].completed, cmap="gray", vmin=0, vmax=1)
        p = paths_fn(case["result"].motion[None])[0] * 100
        ax = axes[r, -1]
        ax.plot(p[:, 0], p[:, 1], lw=1.0)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_facecolor("#f4f4f4")
        kept = case["pred"] == merge_same_shape(np.array([case["label"]]))[0]  # same-shape classes merged
        axes[r, 0].set_ylabel(f"{case['label']} -> {case['pred']}\n({'kept' if kept else 'lost'})", fontsize=8)
    titles = ["clean", "input"] + [f"iter {i}" for i in CHECKPOINTS] + ["completed", "pen path"]
    for j, t in enumerate(titles):
        axes[0, j].set_title(t, fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    _suptitle(fig, "Fig. 5.10: occluded quadrant (grey) recovered by latent CEM (eq. 5.14); row label: true -> recognized "
                 "(completed image; same-shape classes such as 0/o/O count as kept)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _posterior_win_rows(runs: dict[str, dict[str, list[Any]]], method: str, reference: str,
                        executed: dict[str, dict[str, np.ndarray]] | None = None) -> list[dict[str, Any]]:
    """Fig. 5.12 summary rows: on how many symbols ``method`` ends below ``reference`` (mean final
    cost over the CEM seeds), and in how many runs compared run r against run r (index-paired: each
    run has its own seed, so this is not a common-random-numbers pairing). With
    ``executed`` (:func:`_executed_pixel_errors`) the same counts on the env's pixel error of the
    final motions instead of the searched cost."""
    symbols = list(runs)
    if executed is None:
        final = {m: np.array([[res.cost for res in runs[s][m]] for s in symbols]) for m in (method, reference)}
        what = "final cost"
    else:
        final = {m: np.array([executed[s][m] for s in symbols]) for m in (method, reference)}
        what = "env pixel SSE"
    def row(metric: str, value: Any, n: int) -> dict[str, Any]:
        return {"figure": "5.12", "method": method, "case": f"vs {reference}", "metric": metric,
                "value": float(value), "sd": "", "n": n}

    lower = final[method] < final[reference]  # (symbols, seeds)
    wins = np.sum(final[method].mean(axis=1) < final[reference].mean(axis=1))
    rows = [row(f"symbols with lower {what}", wins, len(symbols)),
            row(f"index-paired runs with lower {what}", lower.sum(), lower.size)]
    if lower.shape[1] >= 2:  # how many of those differences are beyond the noise of a CEM run
        bounds = np.array([welch_interval(m, r)[1:] for m, r in zip(final[method], final[reference])])
        for side, count in (("lower", np.sum(bounds[:, 1] < 0)), ("higher", np.sum(bounds[:, 0] > 0))):
            rows.append(row(f"symbols with {side} {what} beyond the 95% interval (Welch t over the CEM runs)",
                            count, len(symbols)))
    return rows


def _executed_pixel_errors(runs: dict[str, dict[str, list[Any]]],
                           targets: dict[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """``{symbol: {method: (seeds,)}}`` the pixel SSE of each final motion executed in
    ``ImageToMotionWriting-v0`` (simulated servo, pen contact, ink where the tip touches)."""
    from iocgym.envs.image_to_motion_writing import ImageToMotionWritingEnv

    env = ImageToMotionWritingEnv(symbols="novel")
    try:
        out: dict[str, dict[str, np.ndarray]] = {}
        for sym, methods in runs.items():
            target = np.asarray(targets[sym], dtype=np.float64)
            for method, results in methods.items():
                sse = []
                for res in results:
                    drawn = env.written_image(res.motion)[0]
                    sse.append(float(np.sum((drawn.astype(np.float64) - target) ** 2)))
                out.setdefault(sym, {})[method] = np.array(sse)
        return out
    finally:
        env.close()


def best_cost_so_far(result: Any) -> np.ndarray:
    """``(n_iter + 1,)`` the lowest writing cost a CEM run has seen after each iteration (0: its start,
    the proposal mean), over the samples and the proposal means; its last value is the run's
    ``cost`` (:func:`~iocgym.agents.posterior_optimization.optimize_motion` returns the best of both)."""
    at_mean = np.asarray(result.cost_at_mean, dtype=np.float64)
    samples = np.asarray(result.cost_samples, dtype=np.float64)
    seen = np.r_[at_mean[0], np.minimum(np.nanmin(np.where(np.isfinite(samples), samples, np.nan), axis=1),
                                        at_mean[1:len(samples) + 1])]
    return np.minimum.accumulate(seen)


def _plot_posterior(path_curves: Any, path_images: Any, runs: dict[str, dict[str, list[Any]]], targets: dict[str, np.ndarray],
                    draw: Any, paths_fn: Any) -> None:
    plt = _plt()
    symbols = list(runs)
    cols = min(4, len(symbols))
    rows = int(np.ceil(len(symbols) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.0 * rows), squeeze=False)
    main = ("straight-line", "assoc-vae full")  # the comparison of the text; the other initializers thinner
    for i, sym in enumerate(symbols):
        ax = axes.ravel()[i]
        for method, results in runs[sym].items():
            best = np.array([best_cost_so_far(res) for res in results])  # (runs, iterations + 1)
            it = np.arange(best.shape[1])
            mean, sd = best.mean(axis=0), best.std(axis=0, ddof=1) if len(best) > 1 else np.zeros(best.shape[1])
            line, = ax.plot(it, mean, label=method, lw=2.0 if method in main else 0.9,
                            alpha=1.0 if method in main else 0.7)
            if method in main:
                ax.fill_between(it, mean - sd, mean + sd, color=line.get_color(), alpha=0.15)
        ax.set_title(sym, fontsize=9)
        ax.set_xlabel("CEM iteration")
        ax.set_ylabel("best writing cost so far")
    spare = axes.ravel()[len(symbols):]
    for ax in spare:
        ax.axis("off")
    handles, labels = axes.ravel()[0].get_legend_handles_labels()
    if len(spare):
        spare[0].legend(handles, labels, fontsize=8, loc="center")
    else:
        axes.ravel()[0].legend(fontsize=7)
    _suptitle(fig, "Fig. 5.12: best writing cost found so far by the posterior trajectory optimization per initializer "
                 "(mean +- sd over the CEM runs; the last value is the table's final cost)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path_curves, dpi=100)
    plt.close(fig)

    methods = [m for m in ("assoc-vae full", "assoc-vae latent", "straight-line") if m in runs[symbols[0]]]
    cols = 1 + len(CHECKPOINTS) + 1
    nrow = len(symbols) * len(methods)
    fig, axes = plt.subplots(nrow, cols, figsize=(cols * 1.4, nrow * 1.4), squeeze=False)
    r = 0
    for sym in symbols:
        for method in methods:
            res = runs[sym][method][0]  # the first CEM seed's run
            axes[r, 0].imshow(targets[sym], cmap="gray", vmin=0, vmax=1)
            axes[r, 0].set_ylabel(f"{sym}\n{method}", fontsize=6)
            imgs = draw(res.mean_motions[[min(i, len(res.mean_motions) - 1) for i in CHECKPOINTS]])
            for j in range(len(CHECKPOINTS)):
                axes[r, 1 + j].imshow(imgs[j], cmap="gray", vmin=0, vmax=1)
            p = paths_fn(res.motion[None])[0] * 100
            axes[r, -1].plot(p[:, 0], p[:, 1], lw=1.0)
            axes[r, -1].set_aspect("equal", adjustable="datalim")
            axes[r, -1].set_facecolor("#f4f4f4")
            r += 1
    for j, t in enumerate(["target"] + [f"iter {i}" for i in CHECKPOINTS] + ["final path"]):
        axes[0, j].set_title(t, fontsize=8)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    _suptitle(fig, "Fig. 5.11: images drawn by the proposal mean over CEM iterations, and the final pen path "
                 "(the first CEM seed)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path_images, dpi=90)
    plt.close(fig)


@dataclass(frozen=True)
class _Settings:
    """The checked options of one run (see the module docstring for each)."""

    quick: bool
    n_per_char: int
    chars: str | None
    dataset: str | None
    data_home: str | None
    latents: list[int]
    lambdas: list[float]
    lr: float
    max_epochs: int
    n_occluded: int | None
    rec_epochs: int
    stop_on: str
    motion_std: float
    occ_weight: float
    n_members: int
    patience: int | None
    image_encoder: str
    conv_row: bool
    post_iter: int
    post_seeds: int
    threads: int
    post_proposal: str
    post_gmms: bool
    redraw: bool
    ridge: float
    split_by: str
    symbols: list[str]
    agents: list[str]


def _settings(config: BenchmarkConfig) -> _Settings:
    """Every option and agent checked (a ValueError naming what is allowed) before any work."""
    from iocgym.agents import assoc_vae as _assoc_vae  # torch first, before anything that may render
    from iocgym.agents import get_spec
    from iocgym.datasets.image_motion import SPLITS, novel_symbols

    unknown = sorted(set(config.options) - set(OPTIONS))
    if unknown:
        raise ValueError(f"unknown image-to-motion option(s) {unknown}; allowed: {', '.join(OPTIONS)}")
    o = typed_options("image-to-motion", config.options,
                      {"n_per_char": int, "lr": float, "max_epochs": int, "recognizer_epochs": int, "motion_std": float,
                       "patience": int, "torch_threads": int, "early_stopping": str, "image_encoder": str,
                       "refit_ridge": float, "dataset": str, "chars": str, "data_home": str, "split": str})
    quick = config.quick
    opt = "image-to-motion option"
    n_per_char = int(o.get("n_per_char", 8 if quick else 200))
    if "dataset" not in o and n_per_char < 1:  # else the generator refuses it
        raise ValueError(f"{opt} n_per_char must be a positive integer, got {n_per_char}")
    chars = o.get("chars", QUICK_CHARS if quick else None)
    if chars is not None and not (chars.isalnum()):  # the data set's own check, before the dry run returns
        raise ValueError(f"{opt} chars must be UJI v1 labels (letters and digits, e.g. aeo2; leave it out for all of "
                         f"them), got {chars!r}")
    if "dataset" in o and not (Path(o["dataset"]).is_file() or Path(f"{o['dataset']}.npz").is_file()):
        raise ValueError(f"{opt} dataset: no file {o['dataset']!r} (a .npz written by ImageMotionPairs.save or "
                         "`iocgym data generate image-motion --out`)")
    if "data_home" in o and Path(o["data_home"]).exists() and not Path(o["data_home"]).is_dir():
        raise ValueError(f"{opt} data_home {o['data_home']!r} is a file, not a folder")
    latents = number_list("image-to-motion", "latent_grid", o.get("latent_grid", "2,4" if quick else "8,16"), integer=True)
    lambdas = number_list("image-to-motion", "lambda_grid", o.get("lambda_grid", "1" if quick else "1,10"))
    if not latents or min(latents) < 1:
        raise ValueError(f"{opt} latent_grid must be a list of positive integers, got {latents}")
    if not lambdas or min(lambdas) < 0:
        raise ValueError(f"{opt} lambda_grid must be a list of numbers >= 0, got {lambdas}")
    lr = float(o.get("lr", 2e-3 if quick else 1e-3))
    if lr <= 0:  # AssocVAE's own check, which comes after the data
        raise ValueError(f"{opt} lr must be positive, got {lr}")
    max_epochs = int(o.get("max_epochs", 25 if quick else 300))
    n_occ = _count_or_all(o.get("n_occluded", 10 if quick else "all"), f"{opt} n_occluded")
    rec_epochs = int(o.get("recognizer_epochs", 4 if quick else 30))
    for key, value in (("max_epochs", max_epochs), ("recognizer_epochs", rec_epochs)):
        if value < 1:
            raise ValueError(f"{opt} {key} must be a positive integer, got {value}")
    stop_on = str(o.get("early_stopping", "loss"))
    if stop_on not in _assoc_vae.EARLY_STOPPING:
        raise ValueError(f"{opt} early_stopping must be one of {', '.join(_assoc_vae.EARLY_STOPPING)}, got {stop_on!r}")
    motion_std = float(o.get("motion_std", 0.3))
    if motion_std <= 0:
        raise ValueError(f"{opt} motion_std must be positive, got {motion_std}")
    try:
        occ_weight = float(o.get("occlusion_weight", 3.0))
    except (TypeError, ValueError):
        occ_weight = float("nan")
    if not (np.isfinite(occ_weight) and occ_weight >= 0):
        raise ValueError(f"{opt} occlusion_weight must be a number >= 0 (0 skips the occlusion-trained model), "
                         f"got {o['occlusion_weight']!r}")
    n_members = o.get("occlusion_members", 2 if quick else 1)
    if isinstance(n_members, str) and n_members.strip().isdigit():
        n_members = int(n_members)
    if isinstance(n_members, bool) or not isinstance(n_members, (int, np.integer)) or n_members < 1:
        raise ValueError(f"{opt} occlusion_members must be an integer >= 1 (1 = no ensemble), got {n_members!r}")
    patience = int(o["patience"]) if "patience" in o else (None if quick else 30)
    if patience is not None and patience < 1:
        raise ValueError(f"{opt} patience must be a positive integer, got {patience}")
    image_encoder = str(o.get("image_encoder", "mlp"))
    if image_encoder not in _assoc_vae.IMAGE_ENCODERS:
        raise ValueError(f"{opt} image_encoder must be one of {', '.join(_assoc_vae.IMAGE_ENCODERS)}, got {image_encoder!r}")
    conv_row = _flag(o.get("conv_encoder", True), f"{opt} conv_encoder") and image_encoder != "conv"
    post_iter = _count_or_all(o.get("posterior_iter", 6 if quick else 20), f"{opt} posterior_iter", allow_all=False)
    post_seeds = _count_or_all(o.get("posterior_seeds", 1 if quick else 5), f"{opt} posterior_seeds", allow_all=False)
    threads = int(o.get("torch_threads", 1))
    if threads < 1:
        raise ValueError(f"{opt} torch_threads must be a positive integer, got {threads}")
    post_proposal = str(o.get("posterior_proposal", "correlated"))
    if post_proposal not in POSTERIOR_PROPOSALS:
        raise ValueError(f"{opt} posterior_proposal must be one of {', '.join(POSTERIOR_PROPOSALS)}, got {post_proposal!r}")
    post_gmms = _flag(o.get("posterior_gmms", not quick), f"{opt} posterior_gmms")
    redraw = _flag(o.get("redraw", False), f"{opt} redraw")
    ridge = float(o.get("refit_ridge", 0.0))
    if ridge < 0:
        raise ValueError(f"{opt} refit_ridge must be >= 0, got {ridge}")
    split_by = str(o.get("split", "origin"))
    if split_by not in SPLITS:
        raise ValueError(f"{opt} split must be one of {', '.join(SPLITS)}, got {split_by!r}")
    all_symbols = novel_symbols()
    symbols = name_list("image-to-motion", "symbols", o.get("symbols", "square" if quick else ",".join(all_symbols)),
                        "square,moon")
    bad = [s for s in symbols if s not in all_symbols]
    if bad:
        raise ValueError(f"{opt} symbols: unknown novel symbol(s) {bad}; available: {', '.join(all_symbols)}")
    agents = config.agents or list(DEFAULT_AGENTS)
    for a in agents:
        if "ImageToMotion" not in get_spec(a).protocols:
            raise ValueError(f"agent {a!r} does not implement ImageToMotion")
    if "assoc-vae" not in agents:
        raise ValueError("the image-to-motion benchmark needs the assoc-vae agent (figures 5.7, 5.10, 5.11)")
    return _Settings(
        quick=quick, n_per_char=n_per_char, chars=chars, dataset=o.get("dataset"), data_home=o.get("data_home"),
        latents=latents, lambdas=lambdas, lr=lr, max_epochs=max_epochs, n_occluded=n_occ, rec_epochs=rec_epochs,
        stop_on=stop_on, motion_std=motion_std, occ_weight=occ_weight, n_members=int(n_members), patience=patience,
        image_encoder=image_encoder, conv_row=conv_row, post_iter=post_iter, post_seeds=post_seeds, threads=threads,
        post_proposal=post_proposal, post_gmms=post_gmms, redraw=redraw, ridge=ridge, split_by=split_by,
        symbols=symbols, agents=agents)


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the benchmark (see the module docstring); writes table.md/csv, grid.md, the PNGs and assoc_vae.pt.

    With ``config.dry_run``: the options and agents checked, then ``None`` before the data set is
    loaded or generated.
    """
    s = _settings(config)  # imports torch (the AssocVAE) before anything that may render
    from iocgym.datasets.image_motion import motions_to_joints

    if config.dry_run:
        return None
    rows: list[dict[str, Any]] = []
    files: list[Any] = []
    config.out.mkdir(parents=True, exist_ok=True)
    limiter = _limit_threads()
    try:
        data, n_per_char, refit_rms, data_seconds = _load_pairs(s, config)
        train, test = data.split(test_fraction=0.2, seed=int(config.seed), by=s.split_by)
        test_joints = motions_to_joints(test.motions)
        vae, models, fit_time = _fit_models(s, train, config, files)
        errors, best_gmm, motion_rows = _motion_prediction_rows(models, fit_time, vae, train, test, test_joints)
        rows += motion_rows
        _plot_errors(config.out / "fig5_9_motion_error.png", errors)
        files.append(config.out / "fig5_9_motion_error.png")
        gmms = {n: m for n, m in models.items() if hasattr(m, "bic_")}
        if gmms:
            _plot_bic(config.out / "fig5_6_bic.png", gmms)
            files.append(config.out / "fig5_6_bic.png")
        rows.append(_latent_walk_row(vae, config.out / "fig5_7_latent_walk.png"))
        files.append(config.out / "fig5_7_latent_walk.png")
        best_error = errors[best_gmm].mean() if best_gmm is not None else None
        occlusion = _occlusion_stage(s, config, vae, train, test, test_joints, best_error)
        rows += occlusion.rows
        files.append(occlusion.figure)
        post_rows, post_files, post_seconds = _posterior_stage(s, config, models, occlusion.posterior_models, train,
                                                               best_gmm)
        rows += post_rows
        files += post_files
    finally:
        if limiter is not None:
            limiter.unregister()
    notes = _notes(s, data, n_per_char, refit_rms, train, test, data_seconds, vae, gmms, occlusion, post_seconds)
    return finish(BenchmarkResult("image-to-motion", rows, COLUMNS, notes, files), config.out)


def _load_pairs(s: _Settings, config: BenchmarkConfig) -> tuple[Any, int, float, float]:
    """The image-motion pairs (loaded from ``dataset`` or generated / read from the cache), re-drawn and
    re-fitted as the options ask; the pairs per character, the RMS joint change of a re-fit and the
    seconds the load (or generation) alone took."""
    from iocgym.datasets.image_motion import (ImageMotionPairs, draw_images, load_image_motion, motions_to_joints,
                                              motions_to_paths, rbf_basis)

    n_per_char = s.n_per_char
    with Timer() as t_load:
        if s.dataset is not None:
            data = ImageMotionPairs.load(s.dataset)
            n_per_char = int(np.median(np.unique(data.labels, return_counts=True)[1]))
        else:
            data = load_image_motion(n_per_char=n_per_char, chars=s.chars, seed=int(config.seed), data_home=s.data_home,
                                     progress=config.progress, n_jobs=max(1, config.n_jobs))
    if s.redraw:
        data.paths = motions_to_paths(data.motions)
        data.images = draw_images(data.motions)
    refit_rms = 0.0
    if s.ridge > 0:
        joints_raw = motions_to_joints(data.motions)
        data.motions = np.ascontiguousarray(np.swapaxes(rbf_basis().fit(joints_raw, ridge=s.ridge), -1, -2)
                                            .reshape(len(data), -1))
        refit_rms = float(np.sqrt(np.mean((motions_to_joints(data.motions) - joints_raw) ** 2)))
    return data, n_per_char, refit_rms, t_load.seconds


def _fit_models(s: _Settings, train: Any, config: BenchmarkConfig, files: list[Any]) -> tuple[Any, dict[str, Any], dict[str, float]]:
    """The AssocVAE selected on the latent x lambda grid (grid.md, assoc_vae.pt added to ``files``) and
    every other agent fitted on the training split; their fit times (s)."""
    from iocgym.agents import get_spec, make
    from iocgym.benchmarks.common import markdown_table

    seed = int(config.seed)
    vae, grid_rows = _fit_vae_grid(train, s.latents, s.lambdas, s.lr, s.max_epochs, s.threads, seed, s.quick, config,
                                   early_stopping=s.stop_on, patience=s.patience, motion_std=s.motion_std,
                                   image_encoder=s.image_encoder)
    grid_md = markdown_table(grid_rows, list(grid_rows[0]), [
        "every fit early-stops on the same group-wise 10 % validation split of the training data; selection: lowest "
        "val_image_to_motion_mse (image -> latent mean -> motion decoder; mean squared error per coefficient in the model's scaled units: centred, one global scale)"])
    (config.out / "grid.md").write_text(grid_md)
    files.append(config.out / "grid.md")
    files.append(vae.save(config.out / "assoc_vae.pt"))  # the selected model: `iocgym serve --assoc-vae`
    models: dict[str, Any] = {"assoc-vae": vae}
    fit_time = {"assoc-vae": vae.fit_time_s_}
    for name in progress([a for a in s.agents if a != "assoc-vae"], config, "baselines"):
        kwargs = {"random_state": seed} if "random_state" in _params(get_spec(name).resolve()) else {}
        model = make(name, quick=s.quick, **kwargs)
        # groups (each pair's origin) for learners that use them; ImageToMotion needs only (images, motions)
        extra = {"groups": train.groups} if accepts_keywords(model.fit, "groups", unknown=False) else {}
        with Timer() as t:
            models[name] = model.fit(train.images, train.motions, **extra)
        fit_time[name] = t.seconds
    return vae, models, fit_time


def reference_motion_errors(train_motions: np.ndarray, train_labels: np.ndarray, test_motions: np.ndarray,
                            test_labels: np.ndarray) -> dict[str, np.ndarray]:
    """Fig. 5.9's two references: the per-letter coefficient error (Euclidean, as the methods') of
    predicting every test motion by the mean training motion (``"mean motion"``), and by the mean
    training motion of its own, true label (``"class-mean motion"``, an oracle: the label is not an
    input of the task; only the test letters whose label is in the training split)."""
    train_motions, test_motions = np.asarray(train_motions, float), np.asarray(test_motions, float)
    train_labels, test_labels = np.asarray(train_labels), np.asarray(test_labels)
    out = {"mean motion": np.linalg.norm(train_motions.mean(axis=0) - test_motions, axis=1)}
    class_mean = {lab: train_motions[train_labels == lab].mean(axis=0) for lab in set(train_labels.tolist())}
    known = np.array([lab in class_mean for lab in test_labels.tolist()], dtype=bool)
    if known.any():
        out["class-mean motion"] = np.linalg.norm(
            np.array([class_mean[lab] for lab in test_labels[known].tolist()]) - test_motions[known], axis=1)
    return out


def _motion_prediction_rows(models: dict[str, Any], fit_time: dict[str, float], vae: Any, train: Any, test: Any,
                            test_joints: np.ndarray) -> tuple[dict[str, np.ndarray], str | None, list[dict[str, Any]]]:
    """Fig. 5.9 on the test split (``test_joints``: its joint trajectories): every model's per-letter
    errors, the best baseline (None without one) and the rows (errors, fit times, latencies, the
    references, the AssocVAE's error ratio)."""
    rows: list[dict[str, Any]] = []
    errors: dict[str, np.ndarray] = {}
    for name, m in models.items():
        batched, single = _latency(m, test.images)
        sel = (f"latent {vae.latent_dim}, lambda {vae.assoc_weight:g}" if name == "assoc-vae"
               else f"K={m.n_components_}" if hasattr(m, "n_components_") else "")
        errors[name], error_rows = _motion_error_rows(name, sel, m.predict(test.images), test.motions, test_joints)
        rows += error_rows
        rows.append({"figure": "5.9", "method": name, "case": "", "metric": "fit time (s)", "value": fit_time[name],
                     "sd": "", "n": len(train)})
        rows.append({"figure": "5.9", "method": name, "case": "batched", "metric": "latency (ms/sample)",
                     "value": batched, "sd": "", "n": len(test)})
        rows.append({"figure": "5.9", "method": name, "case": "one image per call", "metric": "latency (ms/sample)",
                     "value": single, "sd": "", "n": len(test)})
    references = reference_motion_errors(train.motions, train.labels, test.motions, test.labels)
    for method, key in (("mean motion", "mean motion"), ("class-mean motion (oracle label)", "class-mean motion")):
        if key in references:
            err = references[key]
            rows.append({"figure": "5.9", "method": method, "case": "reference", "metric": "test motion error",
                         "value": float(err.mean()), "sd": float(err.std()), "n": len(err)})
    for case, (oracle_err, hyper) in _path_oracles(train, test).items():
        rows.append({"figure": "5.9", "method": "regression from the exact pen path (oracle)", "case": f"{case}, {hyper}",
                     "metric": "test motion error", "value": float(oracle_err.mean()), "sd": float(oracle_err.std()),
                     "n": len(test)})
    baselines = [n for n in models if n != "assoc-vae"]
    best = min(baselines, key=lambda n: errors[n].mean()) if baselines else None
    if best is not None:
        kind = "GMM" if best.startswith("gmm") else "baseline"
        rows.append({"figure": "5.9", "method": "assoc-vae", "case": f"vs best {kind} ({best})",
                     "metric": "error ratio", "value": float(errors["assoc-vae"].mean() / errors[best].mean()),
                     "sd": "", "n": len(test)})
    return errors, best, rows


def _latent_walk_row(vae: Any, path: Path) -> dict[str, Any]:
    """Fig. 5.7: the latent walk plotted to ``path``, and its row (how far the decoded pen leaves the surface)."""
    from iocgym.datasets.image_motion import motions_to_paths

    dev = _plot_latent_walk(path, vae, motions_to_paths)
    return {"figure": "5.7", "method": "assoc-vae", "case": "z1, z2 in [-5, 5]",
            "metric": "max |pen height above surface| (mm)", "value": dev * 1e3, "sd": "", "n": 49}


@dataclass
class _Occlusion:
    """What the Fig. 5.10 stage gives the rest of the run."""

    rows: list[dict[str, Any]]
    figure: Path
    posterior_models: dict[str, Any]  # the AssocVAEs that seed the posterior search
    recognizer: Any
    n_letters: int


def _occlusion_stage(s: _Settings, config: BenchmarkConfig, vae: Any, train: Any, test: Any, test_joints: np.ndarray,
                     best_gmm_error: float | None) -> _Occlusion:
    """Fig. 5.10: occluded test letters recovered by eq. 5.14, scored by a recognizer of clean letters;
    also the occlusion-trained and conv-encoder variants (beyond the thesis) on the same letters."""
    from sklearn.linear_model import LogisticRegression

    from iocgym.datasets.image_motion import motions_to_paths

    seed = int(config.seed)
    rows: list[dict[str, Any]] = []
    recognizer = LetterRecognizer(n_epochs=s.rec_epochs, n_threads=s.threads, random_state=seed).fit(train.images, train.labels)
    test_truth = merge_same_shape(test.labels)
    rows.append({"figure": "5.10", "method": "recognizer", "case": f"all clean test images ({len(recognizer.classes_)} classes)",
                 "metric": "recognized correctly (fraction)", "value": recognizer.score(test.images, test.labels),
                 "sd": "", "n": len(test)})
    rows.append({"figure": "5.10", "method": "recognizer", "case": "CNN on unoccluded training images",
                 "metric": "fit time (s)", "value": recognizer.fit_time_s_, "sd": "", "n": len(train)})
    rng = np.random.default_rng([seed, 10])
    n_occ = len(test) if s.n_occluded is None else min(s.n_occluded, len(test))
    idx = np.sort(rng.choice(len(test), size=n_occ, replace=False))
    masks, _ = occlusion_masks(len(idx), rng)
    clean = test.images[idx]
    truth = test_truth[idx]
    letter_groups = test.groups[idx]  # the human original each letter was augmented from
    occluded = np.where(masks, clean, 0.0).astype(np.float32)
    # the figure's six rows: six different characters spread over the alphabet (the sorted test split
    # starts with many copies of one character)
    fig_labels = np.unique(test.labels[idx])
    fig_labels = fig_labels[np.linspace(0, len(fig_labels) - 1, min(6, len(fig_labels))).astype(int)]
    fig_js = {int(np.flatnonzero(test.labels[idx] == lab)[0]) for lab in fig_labels}
    recovered, completed, z_star, z_guess, cases, occ_motions = [], [], [], [], [], []
    with Timer() as t_occ:
        for j, i in enumerate(progress(range(len(idx)), config, "occluded inference")):
            res = vae.infer_occluded(clean[j], masks[j], n_iter=20, n_samples=20, random_state=seed + j)
            recovered.append(res.image)
            completed.append(res.completed)
            z_star.append(res.z)
            z_guess.append(res.z0)
            occ_motions.append(res.motion)
            if j in fig_js:
                cases.append({"j": j, "clean": clean[j], "mask": masks[j], "result": res, "label": test.labels[idx][j]})
    recovered = np.asarray(recovered)
    completed = np.asarray(completed)
    # the earlier setting (eq. 3.16's full covariance refit from 20 samples, initial spread 0.5), for comparison
    completed_full = np.asarray([vae.infer_occluded(clean[j], masks[j], n_iter=20, n_samples=20, init_std=0.5,
                                                    covariance="full", random_state=seed + j).completed
                                 for j in range(len(idx))])
    enc_rec = vae.reconstruct_images(occluded)
    pred_clean = recognizer.predict(clean)
    pred_occ = recognizer.predict(occluded)
    pred_rec = recognizer.predict(recovered)
    pred_enc = recognizer.predict(enc_rec)
    pred_cmp = recognizer.predict(completed)
    pred_cmp_full = recognizer.predict(completed_full)
    pred_enc_cmp = recognizer.predict(np.where(masks, clean, enc_rec))
    clean_rec = vae.reconstruct_images(clean)
    pred_ceiling = recognizer.predict(clean_rec)
    # references for the completed image: the quadrant filled from the model's reconstruction of the
    # *clean* letter (what the decoder could give if inference knew the hidden pixels), and from the
    # training image nearest on the observed pixels (no model at all)
    pred_fill_ceiling = recognizer.predict(np.where(masks, clean, clean_rec))
    pred_nn = recognizer.predict(nearest_neighbour_fill(clean, masks, train.images))
    ok_clean = pred_clean == truth
    for case in cases:
        case["pred"] = pred_cmp[case.pop("j")]
    for case_name, pred in (("clean test image", pred_clean), ("occluded, no recovery", pred_occ),
                            ("encoder guess only (iteration 0)", pred_enc), ("recovered by latent CEM", pred_rec),
                            ("encoder guess, observed pixels kept", pred_enc_cmp),
                            ("recovered by latent CEM, observed pixels kept", pred_cmp),
                            ("model reconstruction of the clean image (ceiling)", pred_ceiling)):
        rows.append({"figure": "5.10", "method": "recognizer" if case_name.startswith(("clean", "occluded")) else "assoc-vae",
                     "case": case_name, "metric": "recognized correctly (fraction)",
                     "value": float(np.mean(pred == truth)), "sd": "", "n": len(idx)})
    if ok_clean.any():
        for case_name, pred in (("occluded, no recovery, among clean-correct", pred_occ),
                                ("recovered by latent CEM, among clean-correct", pred_rec),
                                ("encoder guess, observed pixels kept, among clean-correct", pred_enc_cmp),
                                ("recovered by latent CEM, observed pixels kept, among clean-correct", pred_cmp),
                                ("as above, full-covariance CEM (init_std 0.5), among clean-correct", pred_cmp_full),
                                ("nearest training image on the observed pixels fills the quadrant (reference), "
                                 "among clean-correct", pred_nn),
                                ("reconstruction of the clean image fills the quadrant (ceiling), among clean-correct",
                                 pred_fill_ceiling)):
            method = ("recognizer" if "no recovery" in case_name else
                      "nearest neighbour" if case_name.startswith("nearest") else "assoc-vae")
            rows.append(_class_kept_row(method, case_name, pred, truth, ok_clean, letter_groups, seed))
        rows += _written_letter_rows("assoc-vae", np.asarray(occ_motions), vae.predict(clean), recognizer, truth,
                                     ok_clean, letter_groups, seed)
    if s.occ_weight > 0:
        rows += _occlusion_trained_rows(vae, s.occ_weight, s.n_members, train, test, test_joints, clean, masks, truth,
                                        ok_clean, recognizer, seed, best_gmm_error, config, letter_groups)
    posterior_models = {"assoc-vae": vae}
    if s.conv_row:
        variants = [({}, "assoc-vae, conv image encoder")]
        if s.occ_weight > 0:
            variants.append(({"occlusion_weight": s.occ_weight},
                             f"assoc-vae, conv image encoder, occlusion-trained (weight {s.occ_weight:g})"))
        for extra, method in variants:
            conv = type(vae)(**{**vae.get_params(), "image_encoder": "conv", "progress": config.progress,
                                **extra}).fit(train.images, train.motions, groups=train.groups)
            if not extra:
                posterior_models["assoc-vae conv"] = conv
            rows += _scored_occlusion_model(conv, method, train, test, test_joints, clean, masks, truth, ok_clean,
                                            recognizer, seed, best_gmm_error, config, letter_groups)
    ok_ceiling = pred_ceiling == truth
    if ok_ceiling.any():
        rows.append({"figure": "5.10", "method": "assoc-vae", "case": "recovered, among clean-reconstruction-correct",
                     "metric": "class kept (fraction)",
                     "value": float(np.mean(pred_rec[ok_ceiling] == truth[ok_ceiling])), "sd": "", "n": int(ok_ceiling.sum())})
    # the same question asked in the latent space: a recognizer on the encodings of unoccluded training images
    latent_rec = LogisticRegression(C=1.0, max_iter=1000).fit(vae.encode_images(train.images)[0],
                                                              merge_same_shape(train.labels))
    for case_name, Z in (("latent of the clean image", vae.encode_images(clean)[0]),
                         ("latent of the occluded image (encoder guess)", np.asarray(z_guess)),
                         ("latent found by CEM (eq. 5.14)", np.asarray(z_star))):
        rows.append({"figure": "5.10", "method": "assoc-vae", "case": case_name,
                     "metric": "recognized correctly in the latent (fraction)",
                     "value": float(np.mean(latent_rec.predict(Z) == truth)), "sd": "", "n": len(idx)})
    rows.append({"figure": "5.10", "method": "assoc-vae", "case": "20 iterations x 20 samples",
                 "metric": "latency (ms/image)", "value": t_occ.seconds / max(len(idx), 1) * 1e3, "sd": "", "n": len(idx)})
    figure = config.out / "fig5_10_occlusion.png"
    _plot_occlusion(figure, cases, motions_to_paths)
    return _Occlusion(rows, figure, posterior_models, recognizer, len(idx))


def _posterior_stage(s: _Settings, config: BenchmarkConfig, models: dict[str, Any], posterior_models: dict[str, Any],
                     train: Any, best_gmm: str | None) -> tuple[list[dict[str, Any]], list[Path], float]:
    """Fig. 5.11-5.12: CEM posterior trajectory optimization of every novel symbol from every initializer
    (the rows, the two figures, and the seconds the CEM searches took)."""
    from iocgym.agents.posterior_optimization import (
        motion_covariance_basis, motion_scale, optimize_motion, straight_line_motion,
    )
    from iocgym.datasets.image_motion import (
        INK_THRESHOLD, draw_images, motions_to_joints, motions_to_paths, novel_symbols, writing_cost,
    )

    seed = int(config.seed)
    rows: list[dict[str, Any]] = []
    gmm_names = [n for n in models if n != "assoc-vae"]
    joints = motions_to_joints(train.motions)
    line = straight_line_motion(joints[:, 0].mean(axis=0), joints[:, -1].mean(axis=0))
    scale = motion_covariance_basis(train.motions) if s.post_proposal == "correlated" else motion_scale(train.motions)
    runs: dict[str, dict[str, list[Any]]] = {}  # symbol -> initializer -> one result per CEM seed
    all_symbols = novel_symbols()
    targets = {sym: all_symbols[sym] for sym in s.symbols}
    tasks = [(sym, m) for sym in s.symbols for m in ["straight-line", "assoc-vae full", "assoc-vae latent"]
             + (gmm_names if s.post_gmms else [])]
    # the conv model's searches come last, so that the other tasks keep their seeds (task index k)
    tasks += [(sym, f"assoc-vae conv {space}") for sym in s.symbols for space in ("full", "latent")
              if "assoc-vae conv" in posterior_models]
    with Timer() as t_search:
        for k, (sym, method) in enumerate(progress(tasks, config, "posterior optimization")):
            cost = writing_cost(targets[sym])
            model_name, _, space = method.rpartition(" ")
            prior = posterior_models.get(model_name)
            latent = prior is not None and space == "latent"
            # the start, once per task: a latent encoding (latent search) or a motion (full-space search)
            if latent:
                start, search = prior.encode_images(targets[sym][None])[0][0], dict(
                    scale=1.0, decode=prior.decode_motions, n_samples=20)
            else:
                start = line if method == "straight-line" else (prior if prior is not None else models[method]).predict(
                    targets[sym][None])[0]
                search = dict(scale=scale, n_samples=50)
            for r in range(s.post_seeds):
                # run 0 keeps the seed of the single-run protocol
                res = optimize_motion(cost, start, n_iter=s.post_iter, init_std=0.5,
                                      random_state=[seed, 11, k] + ([r] if r else []), **search)
                runs.setdefault(sym, {}).setdefault(method, []).append(res)
            finals = np.array([res.cost for res in runs[sym][method]])
            rows.append({"figure": "5.12", "method": method, "case": sym, "metric": "writing cost of the initial guess",
                         "value": runs[sym][method][0].initial_cost, "sd": "", "n": 1})
            rows.append({"figure": "5.12", "method": method, "case": sym, "metric": "writing cost after CEM (final)",
                         "value": float(finals.mean()), "sd": float(finals.std(ddof=1)) if s.post_seeds > 1 else "",
                         "n": s.post_seeds})
    env_sse = _executed_pixel_errors(runs, targets)  # the final motions run in ImageToMotionWriting-v0
    for sym in s.symbols:
        for method, sse in env_sse[sym].items():
            rows.append({"figure": "5.12", "method": method, "case": sym,
                         "metric": "pixel SSE executed in the env (final motion)", "value": float(sse.mean()),
                         "sd": float(sse.std(ddof=1)) if s.post_seeds > 1 else "", "n": s.post_seeds})
    p1, p2 = config.out / "fig5_12_posterior_costs.png", config.out / "fig5_11_posterior_images.png"
    _plot_posterior(p1, p2, runs, targets, partial(draw_images, ink_threshold=INK_THRESHOLD), motions_to_paths)
    for method in ("assoc-vae full", "assoc-vae latent", "assoc-vae conv full", "assoc-vae conv latent"):
        if method in runs[s.symbols[0]]:
            rows += _posterior_win_rows(runs, method, "straight-line")
            rows += _posterior_win_rows(runs, method, "straight-line", env_sse)
    return rows, [p1, p2], t_search.seconds


def _notes(s: _Settings, data: Any, n_per_char: int, refit_rms: float, train: Any, test: Any, data_seconds: float,
           vae: Any, gmms: dict[str, Any], occlusion: _Occlusion, post_seconds: float) -> list[str]:
    """The table's notes: data, models, protocols and timings of the run."""
    labels = sorted(set(data.labels.tolist()))
    recognizer, occ_weight, n_members = occlusion.recognizer, s.occ_weight, s.n_members
    notes = [
        f"data: {len(data)} pairs ({n_per_char} per character, {len(labels)} characters: {''.join(labels)}), "
        f"train {len(train)} / test {len(test)} split by "
        + ("origin group (the test letters are new samples of the training writers)" if s.split_by == "origin" else
           f"writer (test writers {', '.join(sorted(set(test.writers.tolist())))}, unseen in training)")
        + f"; data load/generation {data_seconds:.1f} s; "
        + (f"coefficients re-fitted with ridge {s.ridge:g} (joint trajectories moved by {refit_rms:.2e} rad RMS)" if s.ridge > 0
           else f"generator version {data.meta.get('generator_version', '?')}, coefficients as generated")
        + ("; images and paths re-drawn from the motions with the current draw_images." if s.redraw else "."),
        f"AssocVAE: Adam lr {s.lr:g} (thesis 1e-4), batch 64, image "
        f"{'784-256-128-z' if s.image_encoder == 'mlp' else 'conv 32-64-64 (3x3, 2x2 max pooling)-256-z (beyond the thesis)'}, "
        "motion 147-128-64-z, motion decoder "
        f"sigma {s.motion_std:g} (coefficients centred and divided by one global scale), early stopping on the validation '{s.stop_on}' (patience {vae.patience}, max {s.max_epochs} epochs); grid latent "
        f"{s.latents} x lambda {s.lambdas} -> latent {vae.latent_dim}, lambda {vae.assoc_weight:g} (grid.md); "
        f"{s.threads} torch thread(s).",
        "GMMs: sklearn GaussianMixture, K-means init, reg_covar 1e-3, K by training BIC over the grid of the agent "
        "(" + ", ".join(f"{n} {sorted(m.bic_)}->{m.n_components_}" for n, m in gmms.items()) + "); restarts x EM "
        "iterations (most) per K: " + ", ".join(f"{n} {m.n_init} x {m.max_iter}" for n, m in gmms.items())
        + " (the thesis: 15 restarts; docs/image-to-motion/gmm_restarts_study.py); EM short of its tolerance: "
        + (", ".join(f"{n} K = {k}" for n, m in gmms.items() for k, c in sorted(getattr(m, "converged_", {}).items()) if not c)
           or "none") + "; motion by GMR.",
        "Fig. 5.9 rows: test motion error = Euclidean distance in the 147-D coefficient space (rad), value = mean, "
        "sd = standard deviation; latency rows: the whole test split in one call (batched) and one image per call.",
        f"Fig. 5.10: {occlusion.n_letters} held-out test letters, one random quadrant blanked each; recognizer = a small CNN "
        f"(LetterRecognizer: 3 conv layers, {s.rec_epochs} epochs of shift/scale/rotation-augmented unoccluded training images, "
        f"{recognizer.fit_time_s_:.3g} s) over {len(recognizer.classes_)} classes: same-shape characters merged "
        f"({' '.join('/'.join(g) for g in SAME_SHAPE_CLASSES)}); 'class kept among clean-correct' = of the letters the "
        "recognizer gets right unoccluded, the fraction whose recovered image it still gets right; CEM eq. 5.14 with "
        "eta 1 on the squared error of the observed pixels, 20 iterations x 20 samples, diagonal Gaussian proposal "
        "with initial sd 1 around the encoder's guess (row 'full-covariance CEM': eq. 3.16's full refit with initial "
        "sd 0.5, the earlier setting, same seeds); "
        "'ceiling' = the recognizer on the model's reconstruction of the unoccluded image ('fills the quadrant "
        "(ceiling)': only its hidden quadrant pasted into the occluded image; 'nearest training image': the training "
        "image closest on the observed pixels pasted the same way); latent rows: a logistic "
        "regression on the image-encoder means of the unoccluded training images, applied to the latents."
        + (f" 'occlusion-trained encoder' rows (beyond the thesis): a second AssocVAE with the selected latent size "
           f"and lambda and AssocVAE(occlusion_weight={occ_weight:g}), its image encoder also trained on training "
           "images with a random quadrant blanked, scored on the same letters, occlusions and CEM seeds"
           + (f"; 'mean of {n_members} seeds' rows: that model and {n_members - 1} more differing only in random_state, "
              "averaged (AssocVAEEnsemble: mean motion; for Fig. 5.10 eq. 5.14 in each member's latent, mean recovered "
              "image; fit time = all members)" if n_members > 1 else "") + "."
           if occ_weight > 0 else "")
        + (" 'conv image encoder' rows (beyond the thesis): an AssocVAE with the selected latent size and lambda and "
           "image_encoder='conv' (3x3 conv layers of 32, 64, 64 channels with 2x2 max pooling, then 256 ReLU units, in "
           "place of the 784-256-128 MLP), scored on the same letters, occlusions and CEM seeds"
           + (f", once as it is and once also with occlusion_weight={occ_weight:g}" if occ_weight > 0 else "") + "."
           if s.conv_row else ""),
        f"Fig. 5.11-5.12: CEM {s.post_iter} iterations, soft elite (eta 10, range-scaled), for every full-space initializer "
        + ("a Gaussian proposal shaped by the training motions' covariance (shrunk 1% to its diagonal), initial sd 0.5 x that "
           "covariance's square root, refitted diagonally in its whitened coordinates" if s.post_proposal == "correlated" else
           "a diagonal Gaussian proposal with initial sd 0.5 x (training sd per coefficient)")
        + " (50 samples), and sd 0.5 around the "
        "latent encoding for 'assoc-vae latent' (20 samples); cost = writing cost, the negative of ImageToMotionWriting-v0's "
        "reward by forward kinematics (summed squared pixel error of the image the pen draws where its tip is within 1.5 mm "
        "of the surface, plus 1000 per m of mean tip height above it and 1e5 per m of mean depth "
        "commanded into it beyond 1.5 mm, where forward kinematics stops describing the env); "
        f"{s.post_seeds} CEM run(s) per symbol and initializer, each with its own seed: 'after CEM (final)' value = "
        "mean over the runs of the best cost found, sd = their standard deviation, n = runs; 'pixel SSE executed in the "
        "env' = the final motions run in the simulated env (servo, pen contact); 'symbols with lower final cost' / 'env "
        "pixel SSE' compare those means, 'index-paired runs' run r against run r (each its own seed), 'beyond the 95% interval' = Welch's t "
        "interval of the difference of the two means over the runs excludes 0; "
        f"{post_seconds:.1f} s in all.",
        machine_note() + "; BLAS limited to 1 thread.",
    ]
    if s.quick:
        notes.append(f"--quick: {n_per_char} pairs per character of '{s.chars}', latent grid {s.latents}, lambda {s.lambdas}, "
                     f"{s.max_epochs} epochs max, {occlusion.n_letters} occluded letters, {s.post_iter} posterior iterations on {s.symbols}.")
    return notes


def _motion_error_rows(method: str, case: str, pred: np.ndarray, motions: np.ndarray,
                       joints: np.ndarray) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Fig. 5.9: per-letter coefficient errors of ``pred``, and its error and joint-trajectory RMS rows."""
    from iocgym.datasets.image_motion import motions_to_joints

    err = np.linalg.norm(pred - motions, axis=1)
    jerr = np.sqrt(np.mean((motions_to_joints(pred) - joints) ** 2, axis=(1, 2)))
    return err, [{"figure": "5.9", "method": method, "case": case, "metric": "test motion error",
                  "value": float(err.mean()), "sd": float(err.std()), "n": len(pred)},
                 {"figure": "5.9", "method": method, "case": "", "metric": "test joint-trajectory RMS error (rad)",
                  "value": float(jerr.mean()), "sd": float(jerr.std()), "n": len(pred)}]


def _class_kept_row(method: str, case: str, pred: np.ndarray, truth: np.ndarray, ok_clean: np.ndarray,
                    groups: np.ndarray, seed: int) -> dict[str, Any]:
    """Fig. 5.10: the fraction of the clean-correct letters whose prediction is still right.

    Its 95% interval is a bootstrap over the letters' origins (``groups``: the augmented copies of
    one human original move together), since the copies of an original are far from independent;
    the binomial (Wilson) interval over letters, which treats them as independent and is narrower,
    is given beside it.
    """
    n_ok = int(ok_clean.sum())
    hit = pred[ok_clean] == truth[ok_clean]
    kept = int(hit.sum())
    lo, hi = group_bootstrap_interval(hit, groups[ok_clean], seed=seed)
    wlo, whi = wilson_interval(kept, n_ok)
    return {"figure": "5.10", "method": method,
            "case": f"{case} [95% CI {lo:.3f}, {hi:.3f} over {len(np.unique(groups[ok_clean]))} origins; "
                    f"Wilson over letters {wlo:.3f}, {whi:.3f}]",
            "metric": "class kept (fraction)", "value": kept / n_ok, "sd": "", "n": n_ok}


def _written_letter_rows(method: str, recovered_motions: np.ndarray, clean_motions: np.ndarray, recognizer: Any,
                         truth: np.ndarray, ok_clean: np.ndarray, groups: np.ndarray, seed: int) -> list[dict[str, Any]]:
    """Fig. 5.10 class kept by the letter the robot would *write*: the pen-down image drawn by the motion
    eq. 5.14's latent gives, and (reference) by the motion predicted from the clean letter."""
    from iocgym.datasets.image_motion import INK_THRESHOLD, draw_images

    return [_class_kept_row(method, case, recognizer.predict(draw_images(motions, ink_threshold=INK_THRESHOLD)), truth,
                            ok_clean, groups, seed)
            for case, motions in (("the letter the recovered motion writes (drawn), among clean-correct", recovered_motions),
                                  ("the letter the motion predicted from the clean image writes (drawn; reference), "
                                   "among clean-correct", clean_motions))]


def _occlusion_trained_rows(vae: Any, weight: float, n_members: int, train: Any, test: Any, test_joints: np.ndarray,
                            clean: np.ndarray, masks: np.ndarray, truth: np.ndarray, ok_clean: np.ndarray,
                            recognizer: Any, seed: int, best_gmm_error: float | None,
                            config: BenchmarkConfig, letter_groups: np.ndarray) -> list[dict[str, Any]]:
    """Fig. 5.9 / 5.10 rows of an AssocVAE like ``vae`` but trained with ``occlusion_weight=weight``, and
    (``n_members`` > 1) of the mean of it and ``n_members - 1`` more seeds (:class:`AssocVAEEnsemble`)."""
    from iocgym.agents.assoc_vae import AssocVAEEnsemble

    estimator = type(vae)(**{**vae.get_params(), "occlusion_weight": weight})
    ensemble = AssocVAEEnsemble(estimator, n_members).fit(train.images, train.motions, groups=train.groups)
    method = f"assoc-vae, occlusion-trained encoder (weight {weight:g})"
    rows = _scored_occlusion_model(ensemble.members_[0], method, train, test, test_joints, clean, masks, truth, ok_clean,
                                   recognizer, seed, best_gmm_error, config, letter_groups)
    if n_members > 1:
        rows += _scored_occlusion_model(ensemble, f"{method}, mean of {n_members} seeds", train, test, test_joints,
                                        clean, masks, truth, ok_clean, recognizer, seed, best_gmm_error, config,
                                        letter_groups)
    return rows


def _scored_occlusion_model(model: Any, method: str, train: Any, test: Any, test_joints: np.ndarray, clean: np.ndarray,
                            masks: np.ndarray, truth: np.ndarray, ok_clean: np.ndarray, recognizer: Any, seed: int,
                            best_gmm_error: float | None, config: BenchmarkConfig,
                            letter_groups: np.ndarray) -> list[dict[str, Any]]:
    """Fig. 5.9 error (and ratio, fit time) and Fig. 5.10 class kept (from the guess, after the CEM) of a
    fitted AssocVAE or AssocVAEEnsemble, on the same letters, occlusions and CEM seeds as the main rows."""
    members = getattr(model, "members_", [model])
    latent = f"latent {members[0].latent_dim}, lambda {members[0].assoc_weight:g}"
    err, rows = _motion_error_rows(method, latent if len(members) == 1 else f"{latent}, {len(members)} seeds",
                                   model.predict(test.images), test.motions, test_joints)
    rows.append({"figure": "5.9", "method": method, "case": "" if len(members) == 1 else "all members",
                 "metric": "fit time (s)", "value": model.fit_time_s_, "sd": "", "n": len(train)})
    if best_gmm_error is not None:
        rows.append({"figure": "5.9", "method": method, "case": "vs best GMM", "metric": "error ratio",
                     "value": float(err.mean() / best_gmm_error), "sd": "", "n": len(test)})
    if not ok_clean.any():
        return rows
    with Timer() as t_occ:
        results = [model.infer_occluded(clean[j], masks[j], n_iter=20, n_samples=20, random_state=seed + j)
                   for j in progress(range(len(clean)), config, f"occluded inference ({len(members)} model(s))")]
    guess_fill = np.where(masks, clean, np.asarray([r.history_images[0] for r in results]))
    for case, images in (("encoder guess, observed pixels kept, among clean-correct", guess_fill),
                         ("recovered by latent CEM, observed pixels kept, among clean-correct",
                          np.asarray([r.completed for r in results]))):
        rows.append(_class_kept_row(method, case, recognizer.predict(images), truth, ok_clean, letter_groups, seed))
    rows += _written_letter_rows(method, np.asarray([r.motion for r in results]), model.predict(clean), recognizer, truth,
                                 ok_clean, letter_groups, seed)
    rows.append({"figure": "5.10", "method": method, "case": "20 x 20 latent CEM per model",
                 "metric": "latency (ms/image)", "value": t_occ.seconds / max(len(clean), 1) * 1e3, "sd": "",
                 "n": len(clean)})
    return rows


def _params(factory: Any) -> Any:
    import inspect

    try:
        return inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return {}
