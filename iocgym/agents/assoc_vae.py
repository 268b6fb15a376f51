"""Associative variational auto-encoder linking letter images and arm motion (thesis 5.4, eq. 5.11-5.14).

Two VAEs, one per modality, share one latent space:

- the image VAE ``q_{phi_v}(z | x_v)`` / ``p_{theta_v}(x_v | z)``: 784 pixels -> two ReLU layers ->
  ``(mu, log sigma^2)`` of a diagonal Gaussian ``z``; the decoder mirrors it and ends in a sigmoid
  (a Bernoulli likelihood per pixel, 5.6.2);
- the motion VAE ``q_{phi_m}(z | x_m)`` / ``p_{theta_m}(x_m | z)``: the 147 RBF coefficients of the
  7-DOF Baxter joint trajectory (inside the model centred per coefficient and divided by one
  global scale, ``motion_scaling="global"``) -> two ReLU layers -> ``z``; a Gaussian decoder
  ``N(mu^d(z), sigma_m^2 I)`` in those scaled units (eq. 5.9 with
  ``sigma_m = motion_std``; the thesis's ``N(mu^d(z), I)`` is ``motion_std=1``).

They are joined by the symmetric KL association of eq. 5.11 weighted by ``lambda`` (eq. 5.12)::

    L = KL[q_v || p_0] - E_{q_v} log p(x_v | z) + KL[q_m || p_0] - E_{q_m} log p(x_m | z)
        + lambda (KL[q_v || q_m] + KL[q_m || q_v]).

Note: eq. 5.11 as printed omits the constant ``-k`` (``k`` the latent size) of the true symmetric
KL divergence; :func:`symmetric_kl` returns the true divergence (zero for identical encodings),
which has the same gradients.

Beyond the thesis, ``occlusion_weight > 0`` also trains the image encoder on quadrant-occluded
copies of the training images (``KL[q(z | x_v) || q(z | x_v^{obs})]``, the clean encoding held
fixed), the starting guess of eq. 5.14.

Inference (eq. 5.13): ``image -> mu_v(image) -> motion decoder``, batched (:meth:`AssocVAE.predict`).
Occluded input (5.4.2, eq. 5.14): :meth:`AssocVAE.infer_occluded` searches the latent by the
cross-entropy method for ``argmin -log p_0(z) + eta ||x_v^{obs}(z) - x~_v^{obs}||^2`` starting from
the encoder's guess. Posterior trajectory optimization in the latent space (5.5) uses
:meth:`decode_motions` (see :mod:`iocgym.agents.posterior_optimization`).

Beyond the thesis, :class:`AssocVAEEnsemble` averages several such models that differ only in
their seed: their motions, and for occluded input their recovered images.

torch is imported only by this module (float32, CPU).
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from iocgym.agents._params import ParamsMixin, not_fitted
from iocgym.datasets.image_motion import quadrant_masks

__all__ = ["AssocVAE", "AssocVAEEnsemble", "OcclusionResult", "symmetric_kl", "kl_divergence", "kl_to_standard_normal"]

IMAGE_SIDE = 28
IMAGE_DIM = IMAGE_SIDE * IMAGE_SIDE
MOTION_DIM = 147


def kl_to_standard_normal(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """``KL[N(mu, diag e^logvar) || N(0, I)]`` per row (eq. 5.9's regularizer), summed over the latent."""
    return 0.5 * torch.sum(mu.pow(2) + logvar.exp() - 1.0 - logvar, dim=-1)


def kl_divergence(mu1: torch.Tensor, logvar1: torch.Tensor, mu2: torch.Tensor, logvar2: torch.Tensor) -> torch.Tensor:
    """``KL[N(mu1, diag e^logvar1) || N(mu2, diag e^logvar2)]`` per row, summed over the latent."""
    return 0.5 * torch.sum(logvar2 - logvar1 + (logvar1.exp() + (mu1 - mu2).pow(2)) / logvar2.exp() - 1.0, dim=-1)


def quadrant_keep_masks() -> torch.Tensor:
    """``(4, 784)`` float masks, 0 on one 14 x 14 quadrant and 1 elsewhere: the random-quartile
    occlusion of 5.6.5 (:func:`iocgym.datasets.image_motion.quadrant_masks` as float rows)."""
    return torch.from_numpy(quadrant_masks().reshape(4, IMAGE_DIM).astype(np.float32))


def symmetric_kl(mu1: torch.Tensor, logvar1: torch.Tensor, mu2: torch.Tensor, logvar2: torch.Tensor) -> torch.Tensor:
    """``KL[q1 || q2] + KL[q2 || q1]`` of two diagonal Gaussians per row (the association of eq. 5.11).

    ``0.5 sum_i [(s1^2 + d^2) / s2^2 + (s2^2 + d^2) / s1^2 - 2]`` with ``d = mu1 - mu2``: the log-det
    terms of the two directions cancel. Eq. 5.11 prints the same expression without the ``-2`` per
    dimension (a constant).
    """
    d2 = (mu1 - mu2).pow(2)
    v1, v2 = logvar1.exp(), logvar2.exp()
    return 0.5 * torch.sum((v1 + d2) / v2 + (v2 + d2) / v1 - 2.0, dim=-1)


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


_QUADRANT_KEEP = quadrant_keep_masks()


class _ConvImageEncoder(nn.Module):
    """Flat ``(n, 784)`` images -> three 3x3 conv layers (32, 64, 64 channels, ReLU, 2x2 max
    pooling: 28 -> 14 -> 7 -> 3) -> ``hidden`` ReLU -> ``out`` (the recognizer's trunk)."""

    def __init__(self, hidden: int, out: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(1, 32, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(32, 64, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(64, 64, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
            nn.Flatten(), nn.Linear(64 * 3 * 3, hidden), nn.ReLU(), nn.Linear(hidden, out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.reshape(-1, 1, IMAGE_SIDE, IMAGE_SIDE))


class _AssocNet(nn.Module):
    """The four networks of Fig. 5.5: two encoders to ``(mu, logvar)``, two decoders."""

    def __init__(self, latent_dim: int, image_hidden: tuple[int, int], motion_hidden: tuple[int, int],
                 image_encoder: str = "mlp") -> None:
        super().__init__()
        h1, h2 = image_hidden
        g1, g2 = motion_hidden
        self.image_encoder = (_mlp([IMAGE_DIM, h1, h2, 2 * latent_dim]) if image_encoder == "mlp"
                              else _ConvImageEncoder(h1, 2 * latent_dim))
        self.image_decoder = _mlp([latent_dim, h2, h1, IMAGE_DIM])  # logits; sigmoid = Bernoulli mean
        self.motion_encoder = _mlp([MOTION_DIM, g1, g2, 2 * latent_dim])
        self.motion_decoder = _mlp([latent_dim, g2, g1, MOTION_DIM])
        self.latent_dim = latent_dim

    def encode_image(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.image_encoder(x).chunk(2, dim=-1)
        return mu, logvar.clamp(-12.0, 8.0)

    def encode_motion(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.motion_encoder(x).chunk(2, dim=-1)
        return mu, logvar.clamp(-12.0, 8.0)


@dataclass
class OcclusionResult:
    """What :meth:`AssocVAE.infer_occluded` returns (5.4.2, Fig. 5.10).

    Attributes:
        image: ``(28, 28)`` the recovered full image (decoded from ``z``).
        completed: ``(28, 28)`` the input with only its unobserved pixels filled in from ``image``
            (inpainting: what was seen is kept as seen).
        motion: ``(147,)`` the motion decoded from ``z`` (raw coefficients, eq. 5.13).
        z: ``(k,)`` the latent found by CEM (the final proposal mean, or the best sample if better);
            ``(n_members, k)`` from :meth:`AssocVAEEnsemble.infer_occluded`, each member's own.
        z0: ``(k,)`` the encoder's guess from the occluded image (``(n_members, k)`` likewise).
        cost: the objective of eq. 5.14 at ``z``.
        history_images: ``(n_iter + 1, 28, 28)`` decoded proposal means, ``[0]`` = the encoder's
            guess, ``[i]`` = after iteration ``i``.
        history_cost: ``(n_iter + 1,)`` the objective at those means.
    """

    image: np.ndarray
    completed: np.ndarray
    motion: np.ndarray
    z: np.ndarray
    z0: np.ndarray
    cost: float
    history_images: np.ndarray
    history_cost: np.ndarray


EARLY_STOPPING = ("loss", "reconstruction", "reconstruction+cross")
"""Validation scores :class:`AssocVAE` can early-stop on."""
IMAGE_ENCODERS = ("mlp", "conv")
"""Image encoders of :class:`AssocVAE` (``"mlp"``: the thesis's Fig. 5.5)."""


class AssocVAE(ParamsMixin):
    """Associative VAE (thesis 5.4, eq. 5.11-5.13, Fig. 5.5): image <-> motion through one latent.

    scikit-learn style: hyperparameters here, :meth:`fit` learns and returns ``self``, learned
    attributes end in ``_``. Implements the ``ImageToMotion`` protocol (:meth:`predict`).

    Args:
        latent_dim: size of ``z`` (4 in Fig. 5.7).
        assoc_weight: ``lambda`` of eq. 5.12.
        image_hidden: widths of the two ReLU layers of the image encoder (mirrored in its decoder).
        image_encoder: ``"mlp"`` (default, Fig. 5.5: 784 -> ``image_hidden`` -> ``z``) or, beyond
            the thesis, ``"conv"``: three 3x3 conv layers (32, 64, 64 channels, 2x2 max pooling)
            -> ``image_hidden[0]`` ReLU -> ``z``; the decoders are unchanged. A conv trunk reads
            strokes wherever they lie: on the group-wise validation split of the UJI training
            letters (latent 16, lambda 1) the image -> motion error fell from 0.425 to 0.357 and
            the class kept by eq. 5.14 rose from 79.7 % to 81.3 %
            (``docs/image-to-motion/conv_encoder_study.py``), for about 8x the fit time; with
            ``occlusion_weight=3`` as well, 83.1 % at error 0.367, and 85.7 % of the
            ``image-to-motion`` test letters with the benchmark's recognizer, 83.1-85.7 % over
            five recognizer seeds (``docs/image-to-motion/conv_occlusion_study.py``; on the data
            set generated before 2026-12-24: the regenerated one gives several points less, see
            the README).
        motion_hidden: widths of the two ReLU layers of the motion encoder (mirrored in its decoder).
        motion_std: ``sigma_m`` of the Gaussian motion decoder, in scaled coefficient units.
        motion_scaling: how motions are normalized inside the model (the scaler is stored):
            ``"global"`` centres each coefficient and divides all by one scale, the RMS training
            standard deviation (the decoder's isotropic Gaussian then matches the Euclidean
            coefficient metric of Fig. 5.9); ``"standard"`` divides each coefficient by its own
            standard deviation.
        lr: Adam learning rate (the thesis uses 1e-4, 5.6.2).
        batch_size: minibatch size (64 in the thesis).
        max_epochs: upper bound on training epochs.
        patience: early stopping: stop after this many epochs without a better validation score;
            the best weights are restored.
        early_stopping: the validation score: ``"loss"`` (the objective of eq. 5.12),
            ``"reconstruction"`` (the two reconstruction terms only, image BCE + motion NLL, without
            the KL and association terms, which grow on held-out data as the encoders sharpen) or
            ``"reconstruction+cross"`` (those plus the Gaussian NLL of the image -> motion
            prediction through the shared latent, eq. 5.13: what the model is used for).
        validation_fraction: share of the training data held out for early stopping (whole
            ``groups`` when :meth:`fit` gets them).
        weight_decay: Adam weight decay.
        occlusion_weight: beyond the thesis (0 = eq. 5.12 exactly): every minibatch image is also
            encoded with a random quadrant blanked (the occlusion of 5.6.5), and
            ``occlusion_weight * KL[q(z | x_v) || q(z | x_v^{obs})]`` is added to the loss, the clean
            encoding held fixed (no gradient), so that the encoder's guess for an occluded image,
            where :meth:`infer_occluded` starts eq. 5.14, is trained rather than extrapolated. On
            the group-wise validation split of the UJI training letters (829 letters x 4 quadrants,
            latent 16, lambda 1) weight 3 raised the class kept by the completed image from 81.4 %
            to 84.4 % and the validation motion error from 0.428 to 0.457: the one image encoder
            serves both inputs (``docs/image-to-motion/occlusion_encoder_study.py``); on the
            ``image-to-motion`` test split 83.6 % against 81.8 %, at error 0.437 against 0.434 (on
            the data set generated before 2026-12-24). The term is part of the ``"loss"``
            early-stopping score.
        n_threads: torch intra-op threads during fit/predict (``None``: leave torch's setting).
        progress: show a tqdm bar over epochs with the losses.
        random_state: seed of the initialization, the validation split, the minibatches and
            the reparameterization noise.

    Attributes (after :meth:`fit`):
        net_: the torch module; motion_mean_, motion_scale_: ``(147,)`` the motion scaler;
        history_: per-epoch ``train_loss``, ``val_loss``, ``val_image_bce``, ``val_motion_mse``
            (in the model's scaled units), ``val_cross_motion_mse`` (image -> motion through the latent, eq. 5.13),
            ``val_assoc``; best_epoch_; n_epochs_; fit_time_s_; n_train_, n_val_.
    """

    def __init__(
        self,
        latent_dim: int = 4,
        assoc_weight: float = 1.0,
        image_hidden: tuple[int, int] = (256, 128),
        motion_hidden: tuple[int, int] = (128, 64),
        image_encoder: str = "mlp",
        motion_std: float = 0.1,
        motion_scaling: str = "global",
        lr: float = 1e-4,
        batch_size: int = 64,
        max_epochs: int = 300,
        patience: int = 20,
        early_stopping: str = "loss",
        validation_fraction: float = 0.1,
        weight_decay: float = 0.0,
        occlusion_weight: float = 0.0,
        n_threads: int | None = None,
        progress: bool = False,
        random_state: int | None = 0,
    ) -> None:
        self.latent_dim = latent_dim
        self.assoc_weight = assoc_weight
        self.image_hidden = image_hidden
        self.image_encoder = image_encoder
        self.motion_hidden = motion_hidden
        self.motion_std = motion_std
        self.motion_scaling = motion_scaling
        self.lr = lr
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.early_stopping = early_stopping
        self.validation_fraction = validation_fraction
        self.weight_decay = weight_decay
        self.occlusion_weight = occlusion_weight
        self.n_threads = n_threads
        self.progress = progress
        self.random_state = random_state

    # ------------------------------------------------------------------ parameters
    # get_params / set_params: ParamsMixin, from the __init__ signature

    def _validate_params(self) -> None:
        if int(self.latent_dim) != self.latent_dim or self.latent_dim < 1:
            raise ValueError(f"latent_dim must be a positive integer, got {self.latent_dim!r}")
        if not (np.isfinite(self.assoc_weight) and self.assoc_weight >= 0):
            raise ValueError(f"assoc_weight (lambda) must be >= 0 and finite, got {self.assoc_weight!r}")
        for name in ("image_hidden", "motion_hidden"):
            h = tuple(getattr(self, name))
            if len(h) != 2 or any(int(x) != x or x < 1 for x in h):
                raise ValueError(f"{name} must be two positive layer widths, got {h!r}")
        if self.image_encoder not in IMAGE_ENCODERS:
            raise ValueError(f"image_encoder must be one of {IMAGE_ENCODERS}, got {self.image_encoder!r}")
        if not (self.motion_std > 0 and np.isfinite(self.motion_std)):
            raise ValueError(f"motion_std must be positive, got {self.motion_std!r}")
        if self.motion_scaling not in ("global", "standard"):
            raise ValueError(f"motion_scaling must be 'global' or 'standard', got {self.motion_scaling!r}")
        if not (self.lr > 0 and np.isfinite(self.lr)):
            raise ValueError(f"lr must be positive, got {self.lr!r}")
        if int(self.batch_size) != self.batch_size or self.batch_size < 1:
            raise ValueError(f"batch_size must be a positive integer, got {self.batch_size!r}")
        if int(self.max_epochs) != self.max_epochs or self.max_epochs < 1:
            raise ValueError(f"max_epochs must be a positive integer, got {self.max_epochs!r}")
        if int(self.patience) != self.patience or self.patience < 1:
            raise ValueError(f"patience must be a positive integer, got {self.patience!r}")
        if self.early_stopping not in EARLY_STOPPING:
            raise ValueError(f"early_stopping must be one of {EARLY_STOPPING}, got {self.early_stopping!r}")
        if not (np.isfinite(self.occlusion_weight) and self.occlusion_weight >= 0):
            raise ValueError(f"occlusion_weight must be >= 0 and finite, got {self.occlusion_weight!r}")
        if not 0 < self.validation_fraction < 1:
            raise ValueError(f"validation_fraction must be in (0, 1), got {self.validation_fraction!r}")

    # ------------------------------------------------------------------ input checks
    @staticmethod
    def _check_images(images: Any, name: str = "images") -> np.ndarray:
        x = np.asarray(images, dtype=np.float32)
        if x.ndim == 2 and x.shape == (IMAGE_SIDE, IMAGE_SIDE):
            raise ValueError(f"{name} must be a batch (n, 28, 28) or (n, 784); got one image {x.shape}: use x[None]")
        if x.ndim == 3 and x.shape[1:] == (IMAGE_SIDE, IMAGE_SIDE):
            x = x.reshape(x.shape[0], IMAGE_DIM)
        if x.ndim != 2 or x.shape[1] != IMAGE_DIM:
            raise ValueError(f"{name} must have shape (n, 28, 28) or (n, 784), got {np.shape(images)}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name} contain NaN or inf")
        if x.size and (x.min() < -1e-6 or x.max() > 1 + 1e-6):
            raise ValueError(f"{name} must be grey levels in [0, 1] (ink = 1), got range [{x.min()}, {x.max()}]")
        return np.clip(x, 0.0, 1.0)

    @staticmethod
    def _check_motions(motions: Any) -> np.ndarray:
        m = np.asarray(motions, dtype=np.float64)
        if m.ndim != 2 or m.shape[1] != MOTION_DIM:
            raise ValueError(f"motions must have shape (n, {MOTION_DIM}), got {np.shape(motions)}")
        if not np.all(np.isfinite(m)):
            raise ValueError("motions contain NaN or inf")
        return m

    def _check_fitted(self) -> None:
        if not hasattr(self, "net_"):
            raise not_fitted("this AssocVAE is not fitted yet; call fit(images, motions) first", runtime=True)

    def _threads(self) -> "_Threads":
        return _Threads(self.n_threads)

    # ------------------------------------------------------------------ loss
    def _loss_terms(self, net: _AssocNet, xv: torch.Tensor, xm: torch.Tensor,
                    gen: torch.Generator | None, sample: bool = True) -> dict[str, torch.Tensor]:
        """Per-row terms of eq. 5.12 (one reparameterized sample per modality)."""
        mu_v, lv_v = net.encode_image(xv)
        mu_m, lv_m = net.encode_motion(xm)
        if sample:
            zv = mu_v + torch.randn(mu_v.shape, generator=gen) * (0.5 * lv_v).exp()
            zm = mu_m + torch.randn(mu_m.shape, generator=gen) * (0.5 * lv_m).exp()
        else:
            zv, zm = mu_v, mu_m
        logits = net.image_decoder(zv)
        bce = nn.functional.binary_cross_entropy_with_logits(logits, xv, reduction="none").sum(-1)
        m_hat = net.motion_decoder(zm)
        sq = (m_hat - xm).pow(2).sum(-1)
        s2 = float(self.motion_std) ** 2
        nll_m = 0.5 * sq / s2 + 0.5 * MOTION_DIM * math.log(2 * math.pi * s2)
        kl_v = kl_to_standard_normal(mu_v, lv_v)
        kl_m = kl_to_standard_normal(mu_m, lv_m)
        assoc = symmetric_kl(mu_v, lv_v, mu_m, lv_m)
        total = kl_v + bce + kl_m + nll_m + float(self.assoc_weight) * assoc
        terms = {"bce": bce, "motion_sq": sq, "kl_v": kl_v, "kl_m": kl_m, "assoc": assoc, "mu_v": mu_v}
        if self.occlusion_weight:
            quadrant = torch.randint(0, 4, (xv.shape[0],), generator=gen)
            mu_o, lv_o = net.encode_image(xv * _QUADRANT_KEEP[quadrant])
            terms["occlusion"] = kl_divergence(mu_v.detach(), lv_v.detach(), mu_o, lv_o)
            total = total + float(self.occlusion_weight) * terms["occlusion"]
        terms["total"] = total
        return terms

    def loss(self, images: np.ndarray, motions: np.ndarray, sample: bool = True) -> torch.Tensor:
        """The mean objective of eq. 5.12 on a batch (plus the occlusion term when ``occlusion_weight > 0``),
        as a differentiable torch scalar (fitted model)."""
        self._check_fitted()
        xv = torch.from_numpy(self._check_images(images))
        xm = torch.from_numpy(self._scale(self._check_motions(motions)))
        gen = torch.Generator().manual_seed(0)
        return self._loss_terms(self.net_, xv, xm, gen, sample)["total"].mean()

    # ------------------------------------------------------------------ fit
    def fit(self, images: np.ndarray, motions: np.ndarray, groups: np.ndarray | None = None) -> "AssocVAE":
        """Train on paired ``(n, 28, 28)`` images in [0, 1] and ``(n, 147)`` motion coefficients.

        ``groups`` (optional, ``(n,)``): samples of one group (the augmented copies of one human
        sample) stay on the same side of the early-stopping validation split.
        """
        import time

        from tqdm.auto import tqdm

        self._validate_params()
        xv_all = self._check_images(images)
        m_all = self._check_motions(motions)
        n = xv_all.shape[0]
        if m_all.shape[0] != n:
            raise ValueError(f"images ({n}) and motions ({m_all.shape[0]}) must have the same length")
        if n < 4:
            raise ValueError(f"need at least 4 training pairs, got {n}")
        rng = np.random.default_rng(self.random_state)
        val_idx, tr_idx = _split_indices(n, self.validation_fraction, rng, groups)
        self.motion_mean_ = m_all[tr_idx].mean(axis=0)
        scale = m_all[tr_idx].std(axis=0)
        if self.motion_scaling == "global":  # one scale: the Euclidean geometry of the coefficients is kept
            scale = np.full(MOTION_DIM, float(np.sqrt(np.mean(scale**2))))
        self.motion_scale_ = np.maximum(scale, 1e-3 * max(float(scale.max()), 1e-12))
        xm_all = self._scale(m_all)
        seed = int(rng.integers(2**31 - 1))
        t0 = time.perf_counter()
        with self._threads(), torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            net = _AssocNet(int(self.latent_dim), tuple(int(h) for h in self.image_hidden),
                            tuple(int(h) for h in self.motion_hidden), self.image_encoder)
            gen = torch.Generator().manual_seed(seed + 1)
            opt = torch.optim.Adam(net.parameters(), lr=float(self.lr), weight_decay=float(self.weight_decay))
            Xv, Xm = torch.from_numpy(xv_all), torch.from_numpy(xm_all)
            Xv_tr, Xm_tr = Xv[tr_idx], Xm[tr_idx]
            Xv_va, Xm_va = Xv[val_idx], Xm[val_idx]
            keys = ("train_loss", "val_loss", "val_image_bce", "val_motion_mse", "val_cross_motion_mse", "val_assoc")
            hist: dict[str, list[float]] = {k: [] for k in keys}
            best, best_state, best_epoch, waited = np.inf, None, 0, 0
            bar = tqdm(range(int(self.max_epochs)), desc="AssocVAE", disable=not self.progress, leave=False)
            bs = int(self.batch_size)
            n_tr = len(tr_idx)
            for epoch in bar:
                net.train()
                perm = torch.from_numpy(rng.permutation(n_tr))
                total, count = 0.0, 0
                for start in range(0, n_tr, bs):
                    b = perm[start:start + bs]
                    terms = self._loss_terms(net, Xv_tr[b], Xm_tr[b], gen)
                    loss = terms["total"].mean()
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    opt.step()
                    total += float(loss.detach()) * len(b)
                    count += len(b)
                net.eval()
                with torch.no_grad():
                    vt = self._loss_terms(net, Xv_va, Xm_va, torch.Generator().manual_seed(seed + 2))
                    cross = net.motion_decoder(vt["mu_v"])
                    cross_sq = (cross - Xm_va).pow(2).sum(-1)
                    cross_mse = float(cross_sq.mean()) / MOTION_DIM
                val = float(vt["total"].mean())
                s2 = float(self.motion_std) ** 2
                if self.early_stopping == "loss":
                    score = val
                else:
                    rec = vt["bce"] + 0.5 * vt["motion_sq"] / s2
                    if self.early_stopping == "reconstruction+cross":
                        rec = rec + 0.5 * cross_sq / s2
                    score = float(rec.mean())
                hist["train_loss"].append(total / max(count, 1))
                hist["val_loss"].append(val)
                hist["val_image_bce"].append(float(vt["bce"].mean()))
                hist["val_motion_mse"].append(float(vt["motion_sq"].mean()) / MOTION_DIM)
                hist["val_cross_motion_mse"].append(cross_mse)
                hist["val_assoc"].append(float(vt["assoc"].mean()))
                bar.set_postfix(train=f"{hist['train_loss'][-1]:.1f}", val=f"{val:.1f}",
                                bce=f"{hist['val_image_bce'][-1]:.1f}", x_mse=f"{cross_mse:.3f}")
                if not np.isfinite(best) or score < best - 1e-6 * abs(best):
                    best, best_epoch, waited = score, epoch, 0
                    best_state = copy.deepcopy(net.state_dict())
                else:
                    waited += 1
                    if waited >= int(self.patience):
                        break
            bar.close()
            if best_state is not None:
                net.load_state_dict(best_state)
            net.eval()
        self.net_ = net
        self.history_ = {k: np.asarray(v) for k, v in hist.items()}
        self.best_epoch_ = int(best_epoch)
        self.n_epochs_ = len(hist["train_loss"])
        self.fit_time_s_ = time.perf_counter() - t0
        self.n_train_, self.n_val_ = int(len(tr_idx)), int(len(val_idx))
        return self

    # ------------------------------------------------------------------ encode / decode
    def _scale(self, motions: np.ndarray) -> np.ndarray:
        return ((motions - self.motion_mean_) / self.motion_scale_).astype(np.float32)

    def _unscale(self, scaled: np.ndarray) -> np.ndarray:
        return scaled.astype(np.float64) * self.motion_scale_ + self.motion_mean_

    def _batched(self, fn: Any, x: np.ndarray, batch: int = 2048) -> list[np.ndarray]:
        outs = []
        with torch.no_grad(), self._threads():
            for s in range(0, max(x.shape[0], 1), batch):
                out = fn(torch.from_numpy(np.ascontiguousarray(x[s:s + batch])))
                outs.append(out if isinstance(out, tuple) else (out,))
        return [np.concatenate([o[i].numpy() for o in outs]) for i in range(len(outs[0]))]

    def encode_images(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mu, logvar)`` of ``q_{phi_v}(z | x_v)`` for ``(n, 28, 28)`` images."""
        self._check_fitted()
        mu, lv = self._batched(self.net_.encode_image, self._check_images(images))
        return mu.astype(np.float64), lv.astype(np.float64)

    def encode_motions(self, motions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(mu, logvar)`` of ``q_{phi_m}(z | x_m)`` for ``(n, 147)`` raw motions."""
        self._check_fitted()
        mu, lv = self._batched(self.net_.encode_motion, self._scale(self._check_motions(motions)))
        return mu.astype(np.float64), lv.astype(np.float64)

    def _check_latent(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=np.float32)
        if z.ndim != 2 or z.shape[1] != self.net_.latent_dim:
            raise ValueError(f"z must have shape (n, {self.net_.latent_dim}), got {np.shape(z)}")
        if not np.all(np.isfinite(z)):
            raise ValueError("z contains NaN or inf")
        return z

    def decode_images(self, z: np.ndarray) -> np.ndarray:
        """Bernoulli means (``(n, 28, 28)`` in [0, 1]) of ``p_{theta_v}(x_v | z)``."""
        self._check_fitted()
        (out,) = self._batched(lambda t: torch.sigmoid(self.net_.image_decoder(t)), self._check_latent(z))
        return out.reshape(-1, IMAGE_SIDE, IMAGE_SIDE)

    def decode_motions(self, z: np.ndarray) -> np.ndarray:
        """Raw ``(n, 147)`` motion coefficients, the mean of ``p_{theta_m}(x_m | z)``."""
        self._check_fitted()
        (out,) = self._batched(self.net_.motion_decoder, self._check_latent(z))
        return self._unscale(out)

    def reconstruct_images(self, images: np.ndarray) -> np.ndarray:
        """Image -> ``mu_v`` -> image decoder (``(n, 28, 28)``)."""
        return self.decode_images(self.encode_images(images)[0])

    def predict(self, images: np.ndarray, n_samples: int = 0, random_state: int | None = 0) -> np.ndarray:
        """Motion coefficients ``(n, 147)`` for ``(n, 28, 28)`` images through the shared latent (eq. 5.13).

        ``n_samples = 0`` decodes the encoder mean ``mu_v(x_v)``; ``n_samples > 0`` averages the motion
        decoder over that many draws of ``z ~ q_{phi_v}(z | x_v)`` (the Monte Carlo integral of eq. 5.13).
        """
        mu, lv = self.encode_images(images)
        if int(n_samples) != n_samples or n_samples < 0:
            raise ValueError(f"n_samples must be a non-negative integer, got {n_samples!r}")
        if n_samples == 0:
            return self.decode_motions(mu)
        rng = np.random.default_rng(random_state)
        eps = rng.standard_normal((int(n_samples),) + mu.shape)
        z = (mu[None] + eps * np.exp(0.5 * lv)[None]).reshape(-1, mu.shape[1])
        return self.decode_motions(z).reshape(int(n_samples), mu.shape[0], MOTION_DIM).mean(axis=0)

    # ------------------------------------------------------------------ occluded input (eq. 5.14)
    def infer_occluded(
        self,
        image: np.ndarray,
        mask: np.ndarray,
        n_iter: int = 20,
        n_samples: int = 20,
        eta: float = 1.0,
        init_std: float = 1.0,
        covariance: str = "diag",
        random_state: int | None = 0,
    ) -> OcclusionResult:
        """Recover a full image and its motion from a partly observed image (5.4.2, eq. 5.14, Fig. 5.10).

        Solves ``z* = argmin_z -log p_0(z) + eta ||x_v^{obs}(z) - x~_v^{obs}||^2`` (``p_0 = N(0, I)``,
        the squared Euclidean norm over the observed pixels of the decoded image) by the
        cross-entropy method (eq. 3.14-3.16, :class:`iocgym.core.cem.CrossEntropyMethod`, soft elite
        importance) with ``n_samples`` latent samples for ``n_iter`` iterations, starting at the
        encoder's guess ``mu_v`` of the occluded image (unobserved pixels set to 0 = background)
        with isotropic standard deviation ``init_std`` (default 1, the scale of the prior ``p_0``).

        The proposal is a diagonal Gaussian by default (``covariance="diag"``): 20 samples cannot
        estimate the 136 parameters of a full 16-D covariance, whose eq. 3.16 refit from so few
        weighted samples collapses onto a few directions within a few iterations. Measured on a
        group-wise validation split of the UJI training letters (600 letters, 20 x 20 samples,
        latent 16; the test split untouched): the completed image kept the recognizer's class in
        84.0 % of the clean-correct letters with ``"diag"`` / ``init_std=1``, 80.3 % with
        ``"full"`` / ``0.5`` (the earlier default), and 84.0-84.6 % at the exact minimum of
        eq. 5.14 found by gradient descent with restarts, i.e. the diagonal search reaches the
        objective's own optimum within the 20 iterations. ``covariance="full"`` gives eq. 3.16's
        full refit. The decoder is not what limits it: on the ``image-to-motion`` test split the
        quadrant filled from the reconstruction of the *clean* letter keeps 89.6 % against 81.8 %
        for this search (data set generated before 2026-12-24); the observed three quarters leave the hidden one ambiguous. Priors fitted
        to the training encodings instead of ``N(0, I)`` did worse on validation
        (``docs/image-to-motion/occlusion_prior_study.py``). The start matters more than the prior:
        the plain encoder has never seen a blanked quadrant, and a model fitted with
        ``occlusion_weight > 0`` (its encoder also trained on occluded copies) starts from a guess
        that alone keeps about as much as the search from the plain guess, and the search then
        adds about a point (validation: 83.8 % guess, 84.4 % search at weight 3, against 75.7 % and 81.4 %;
        ``docs/image-to-motion/occlusion_encoder_study.py``).

        The thesis writes the observed-pixel term as an unsquared norm. The squared one is kept
        (a Gaussian observation model, smooth at a perfect match) because the choice was measured
        to make no difference: on another draw of 600 validation letters (recognizer trained
        without them; 508 clean-correct) the completed image kept the class in 78.9 % with the
        squared norm (eta 1), 80.5 / 79.3 / 78.7 % with the unsquared norm (eta 3 / 10 / 30) and
        78.7 / 80.1 % with the decoder's own Bernoulli likelihood (eta 1 / 0.3), all within the
        +-1.8 % binomial error (``docs/image-to-motion/occlusion_norm_study.py``).

        Args:
            image: ``(28, 28)`` grey levels in [0, 1]; never modified.
            mask: ``(28, 28)`` bool, True where the pixel is observed.
            n_iter, n_samples: CEM iterations and latent samples per iteration (20 x 20 in 5.6.5).
            eta: weight of the observed-pixel error in eq. 5.14.
            init_std: initial proposal standard deviation around the encoder's guess.
            covariance: ``"diag"`` (default) or ``"full"`` proposal covariance.
            random_state: seed of the CEM samples.

        Returns:
            an :class:`OcclusionResult` (recovered image, motion, latent, per-iteration images).
        """
        from iocgym.core.cem import CrossEntropyMethod, GaussianProposal

        self._check_fitted()
        img = np.array(image, dtype=np.float32, copy=True)
        if img.shape != (IMAGE_SIDE, IMAGE_SIDE):
            raise ValueError(f"image must have shape (28, 28), got {img.shape}")
        obs = np.asarray(mask)
        if obs.shape != (IMAGE_SIDE, IMAGE_SIDE) or obs.dtype != bool:
            raise ValueError(f"mask must be a (28, 28) bool array (True = observed), got {obs.dtype} {obs.shape}")
        if not obs.any():
            raise ValueError("mask observes no pixel")
        if not (eta >= 0 and np.isfinite(eta)):
            raise ValueError(f"eta must be >= 0 and finite, got {eta!r}")
        if not (init_std > 0 and np.isfinite(init_std)):
            raise ValueError(f"init_std must be positive, got {init_std!r}")
        if covariance not in ("diag", "full"):
            raise ValueError(f"covariance must be 'diag' or 'full', got {covariance!r}")
        img = self._check_images(img[None], "image")[0].reshape(IMAGE_SIDE, IMAGE_SIDE)
        observed = np.where(obs, img, 0.0).astype(np.float32)
        z0 = self.encode_images(observed[None])[0][0]
        target = img[obs].astype(np.float64)

        def objective(Z: np.ndarray) -> np.ndarray:
            rec = self.decode_images(Z)[:, obs].astype(np.float64)
            return 0.5 * np.sum(Z**2, axis=1) + eta * np.sum((rec - target) ** 2, axis=1)

        cem = CrossEntropyMethod(n_samples=int(n_samples), n_iter=int(n_iter), eta=10.0, importance="soft",
                                 eig_floor=1e-4, random_state=random_state)
        res = cem.minimize(objective, proposal=GaussianProposal(z0, float(init_std) ** 2, covariance_type=covariance))
        z = res.best_x if res.best_fun < res.fun else res.x
        means = res.history["mean"]  # (n_iter + 1, k): before each refit, and the final one
        hist_images = self.decode_images(means)
        recovered = self.decode_images(z[None])[0]
        return OcclusionResult(
            image=recovered, completed=np.where(obs, img, recovered).astype(np.float32), motion=self.decode_motions(z[None])[0], z=np.asarray(z, float),
            z0=z0, cost=float(min(res.best_fun, res.fun)), history_images=hist_images,
            history_cost=np.asarray(res.history["cost_at_mean"], dtype=np.float64))

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write a checkpoint (hyperparameters, weights, motion scaler, history) atomically."""
        self._check_fitted()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {
            "format": "iocgym.AssocVAE/1",
            "params": self.get_params(),
            "state_dict": self.net_.state_dict(),
            "motion_mean": self.motion_mean_,
            "motion_scale": self.motion_scale_,
            "history": self.history_,
            "meta": {"best_epoch": self.best_epoch_, "n_epochs": self.n_epochs_, "fit_time_s": self.fit_time_s_,
                     "n_train": self.n_train_, "n_val": self.n_val_},
        }
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        torch.save(state, tmp)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "AssocVAE":
        """Rebuild a fitted model from :meth:`save`'s checkpoint."""
        try:
            state = torch.load(Path(path), map_location="cpu", weights_only=False)
        except Exception as exc:  # noqa: BLE001 - report any unreadable file the same way
            raise ValueError(f"cannot read AssocVAE checkpoint {path}: {exc}") from exc
        if not isinstance(state, dict) or state.get("format") != "iocgym.AssocVAE/1":
            raise ValueError(f"{path} is not an iocgym AssocVAE checkpoint")
        model = cls(**state["params"])
        net = _AssocNet(int(model.latent_dim), tuple(model.image_hidden), tuple(model.motion_hidden), model.image_encoder)
        net.load_state_dict(state["state_dict"])
        net.eval()
        model.net_ = net
        model.motion_mean_ = np.asarray(state["motion_mean"], dtype=np.float64)
        model.motion_scale_ = np.asarray(state["motion_scale"], dtype=np.float64)
        model.history_ = state["history"]
        meta = state["meta"]
        model.best_epoch_, model.n_epochs_ = meta["best_epoch"], meta["n_epochs"]
        model.fit_time_s_, model.n_train_, model.n_val_ = meta["fit_time_s"], meta["n_train"], meta["n_val"]
        return model


class AssocVAEEnsemble(ParamsMixin):
    """The mean of ``n_members`` :class:`AssocVAE` models that differ only in ``random_state``
    (beyond the thesis).

    Each member is ``estimator``'s hyperparameters with ``random_state = base + k`` for
    ``k = 0 .. n_members - 1`` (``base`` = the estimator's seed, 0 if ``None``), so every member has
    its own initialization, minibatches and early-stopping split. :meth:`predict` averages the
    members' motions. :meth:`infer_occluded` runs eq. 5.14 in every member's own latent space
    (member ``k`` with CEM seed ``random_state + k``) and averages the recovered images and motions.
    A latent is not shared across members, so there is no ensemble latent.

    Why: the occlusion result of a single model varies with its seed by more than the search
    changes it. On the group-wise validation split of the UJI training letters (829 letters x 4
    quadrants, 2,800 clean-correct cases; latent 16, lambda 1, ``occlusion_weight=3``; members
    fitted without the validation letters), five seeds kept the class in 82.4-84.0 % of the cases
    (mean 83.3 %). The mean of 3 / 5 members' recovered images kept it in 84.4 / 84.8 %, and a
    majority vote of the recognizer over the members in 84.0 / 84.6 %. The validation motion
    error went from 0.454-0.474 (mean 0.463) to 0.445 / 0.441
    (``docs/image-to-motion/occlusion_ensemble_study.py``). On the ``image-to-motion`` test split
    (``--set occlusion_members=5``, on the data set generated before 2026-12-24) the gain did not
    carry over: the mean of 5 kept 81.6 % against 81.9 % for its first member alone, at motion
    error 0.434 against 0.441.

    Args:
        estimator: the hyperparameters of the members (an unfitted or fitted :class:`AssocVAE`;
            only :meth:`AssocVAE.get_params` is used). ``None``: ``AssocVAE()``.
        n_members: how many models (>= 1).

    Attributes (after :meth:`fit` or :meth:`from_members`):
        members_: the fitted :class:`AssocVAE` models; fit_time_s_: their total fit time (s).
    """

    def __init__(self, estimator: AssocVAE | None = None, n_members: int = 5) -> None:
        self.estimator = estimator
        self.n_members = n_members

    def _member_params(self) -> list[dict[str, Any]]:
        n = self.n_members
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n_members must be an integer >= 1, got {n!r}")
        est = AssocVAE() if self.estimator is None else self.estimator
        if not isinstance(est, AssocVAE):
            raise ValueError(f"estimator must be an AssocVAE or None, got {type(est).__name__}")
        params = est.get_params()
        base = 0 if params["random_state"] is None else int(params["random_state"])
        return [{**params, "random_state": base + k} for k in range(int(n))]

    def fit(self, images: np.ndarray, motions: np.ndarray, groups: np.ndarray | None = None) -> "AssocVAEEnsemble":
        """Fit every member on the same data (see :meth:`AssocVAE.fit`); returns ``self``."""
        members = [AssocVAE(**params).fit(images, motions, groups=groups) for params in self._member_params()]
        return self._set_members(members)

    @classmethod
    def from_members(cls, members: list[AssocVAE]) -> "AssocVAEEnsemble":
        """An ensemble of already fitted models (e.g. one fitted before, plus more seeds)."""
        members = list(members)
        if not members or not all(isinstance(m, AssocVAE) and hasattr(m, "net_") for m in members):
            raise ValueError("members must be a non-empty list of fitted AssocVAE models")
        return cls(members[0], len(members))._set_members(members)

    def _set_members(self, members: list[AssocVAE]) -> "AssocVAEEnsemble":
        self.members_ = members
        self.fit_time_s_ = float(sum(m.fit_time_s_ for m in members))
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "members_"):
            raise not_fitted("AssocVAEEnsemble is not fitted; call fit() or from_members() first", runtime=True)

    def predict(self, images: np.ndarray) -> np.ndarray:
        """``(n, 147)`` the mean of the members' :meth:`AssocVAE.predict` (eq. 5.13)."""
        self._check_fitted()
        return np.mean([m.predict(images) for m in self.members_], axis=0)

    def infer_occluded(self, image: np.ndarray, mask: np.ndarray, random_state: int | None = 0,
                       **kwargs: Any) -> OcclusionResult:
        """Eq. 5.14 in every member (:meth:`AssocVAE.infer_occluded`, the same keyword arguments; member
        ``k`` with seed ``random_state + k``), averaged: ``image``, ``motion``, ``cost``,
        ``history_images`` (``[0]``: the mean of the members' guesses) and ``history_cost`` are the
        members' means, ``completed`` is the input with its unobserved pixels taken from the mean
        ``image``, and ``z`` / ``z0`` are ``(n_members, k)``: the members' own latents."""
        self._check_fitted()
        results = [m.infer_occluded(image, mask, random_state=None if random_state is None else int(random_state) + k,
                                    **kwargs) for k, m in enumerate(self.members_)]
        recovered = np.mean([r.image for r in results], axis=0).astype(np.float32)
        obs = np.asarray(mask)
        return OcclusionResult(
            image=recovered, completed=np.where(obs, results[0].completed, recovered).astype(np.float32),  # checked input
            motion=np.mean([r.motion for r in results], axis=0), z=np.stack([r.z for r in results]),
            z0=np.stack([r.z0 for r in results]), cost=float(np.mean([r.cost for r in results])),
            history_images=np.mean([r.history_images for r in results], axis=0),
            history_cost=np.mean([r.history_cost for r in results], axis=0))


class _Threads:
    """Temporarily set torch's intra-op thread count."""

    def __init__(self, n: int | None) -> None:
        self.n = n

    def __enter__(self) -> None:
        self.old = torch.get_num_threads()
        if self.n is not None:
            torch.set_num_threads(int(self.n))

    def __exit__(self, *exc: object) -> None:
        if self.n is not None:
            torch.set_num_threads(self.old)


def _split_indices(n: int, fraction: float, rng: np.random.Generator,
                   groups: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(validation, train) indices; whole groups go to one side when ``groups`` is given."""
    if groups is None:
        perm = rng.permutation(n)
        n_val = min(max(1, int(round(fraction * n))), n - 1)
        return np.sort(perm[:n_val]), np.sort(perm[n_val:])
    groups = np.asarray(groups)
    if groups.shape != (n,):
        raise ValueError(f"groups must have shape ({n},), got {groups.shape}")
    uniq = np.unique(groups)
    if uniq.size < 2:
        raise ValueError("groups must contain at least 2 distinct groups for the validation split")
    perm = rng.permutation(uniq)
    n_val = min(max(1, int(round(fraction * uniq.size))), uniq.size - 1)
    is_val = np.isin(groups, perm[:n_val])
    return np.flatnonzero(is_val), np.flatnonzero(~is_val)
