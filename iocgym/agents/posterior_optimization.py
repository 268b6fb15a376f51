"""Posterior trajectory optimization seeded by a learned prior (thesis 5.5, 5.6.6, Fig. 5.11-5.12).

The motion for a novel symbol image is refined by the cross-entropy method (eq. 3.14-3.16,
:class:`iocgym.core.cem.CrossEntropyMethod`) on the pixel error of the image the motion draws —
a black-box cost, no gradient of "motion -> drawn image" is needed. Two search spaces:

- the full coefficient space (``"AssocVAE full"``, and every other initializer): a Gaussian
  proposal over the 147 RBF coefficients, centred on the initial guess, with standard deviation
  ``init_std`` times either a per-coefficient scale (:func:`motion_scale`, the training motions'
  standard deviations) or a basis shaped by the training motions' covariance
  (:func:`motion_covariance_basis`; the thesis does not say which: the ``image-to-motion``
  benchmark uses the covariance, whose correlated samples stay letter-like, where 147 independent
  perturbations mostly scribble);
- a latent space (``"AssocVAE latent"``): an isotropic Gaussian over ``z`` centred on the image
  encoding, each sample decoded to a motion before it is drawn.

Initial guesses: a model's prediction from the image (AssocVAE, GMMs) or the naive straight line in
joint space (:func:`straight_line_motion`). Every initializer shares the CEM settings; the thesis
gives the latent search fewer samples (20 against 50).

Numpy only: the cost, the decoder and the initial guesses are callables and arrays handed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from iocgym.core.cem import CrossEntropyMethod

__all__ = ["DiagonalGaussianProposal", "PosteriorResult", "motion_covariance_basis", "motion_scale", "optimize_motion",
           "pixel_cost", "straight_line_motion"]


class DiagonalGaussianProposal:
    """A diagonal Gaussian CEM proposal (eq. 3.14, 3.16 with a diagonal covariance), without eigendecompositions.

    Same interface as :class:`iocgym.core.cem.GaussianProposal` (``dim``, ``sample``, ``refit``,
    ``mode``, ``entropy``); the weighted per-coordinate variances are clipped to ``[floor, ceiling]``.
    """

    def __init__(self, mean: np.ndarray, var: np.ndarray | float) -> None:
        self.mean = np.atleast_1d(np.asarray(mean, dtype=np.float64)).copy()
        self.var = np.broadcast_to(np.asarray(var, dtype=np.float64), self.mean.shape).copy()
        if np.any(self.var <= 0) or not np.all(np.isfinite(self.var)):
            raise ValueError("var must be positive and finite")

    @property
    def dim(self) -> int:
        return self.mean.size

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.mean + rng.standard_normal((int(n), self.dim)) * np.sqrt(self.var)

    def refit(self, samples: np.ndarray, weights: np.ndarray, floor: float, ceiling: float | None = None,
              smoothing: float = 0.0) -> None:
        mu = weights @ samples
        var = weights @ (samples - mu) ** 2
        if smoothing:
            mu = (1 - smoothing) * mu + smoothing * self.mean
            var = (1 - smoothing) * var + smoothing * self.var
        self.mean, self.var = mu, np.clip(var, floor, np.inf if ceiling is None else ceiling)

    def mode(self) -> np.ndarray:
        return self.mean.copy()

    def entropy(self) -> float:
        return float(0.5 * np.sum(np.log(2 * np.pi * np.e * self.var)))


@dataclass
class PosteriorResult:
    """One posterior optimization run.

    Attributes:
        motion: ``(147,)`` the best motion found (the final proposal mean or a better sample).
        cost: its cost.
        initial_cost: the cost of the initial guess.
        cost_samples: ``(n_iter, N)`` the costs of the sampled motions per iteration (Fig. 5.12).
        cost_at_mean: ``(n_iter + 1,)`` the cost of the proposal mean before each iteration and after the last.
        mean_motions: ``(n_iter + 1, 147)`` the proposal means as motions (Fig. 5.11's columns).
    """

    motion: np.ndarray
    cost: float
    initial_cost: float
    cost_samples: np.ndarray
    cost_at_mean: np.ndarray
    mean_motions: np.ndarray


def pixel_cost(draw: Callable[[np.ndarray], np.ndarray], target: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``motions (n, 147) -> (n,)`` sum of squared pixel errors between ``draw(motions)`` and ``target`` (5.6.6)."""
    target = np.asarray(target, dtype=np.float64)

    def cost(motions: np.ndarray) -> np.ndarray:
        imgs = np.asarray(draw(motions), dtype=np.float64).reshape(len(motions), -1)
        return np.sum((imgs - target.reshape(1, -1)) ** 2, axis=1)

    return cost


def motion_scale(motions: np.ndarray) -> np.ndarray:
    """``(d,)`` the per-coefficient standard deviations of training ``motions (n, d)``, floored at 1e-3 of the largest."""
    scale = np.asarray(motions, dtype=np.float64).std(axis=0)
    return np.maximum(scale, 1e-3 * scale.max())


def motion_covariance_basis(motions: np.ndarray, shrinkage: float = 0.01) -> np.ndarray:
    """``(d, d)`` a lower-triangular ``L`` with ``L L^T`` the training motions' covariance, shrunk to its diagonal.

    ``L L^T = (1 - shrinkage) * cov + shrinkage * diag(s**2)`` with ``s`` = :func:`motion_scale`, so
    that ``L`` has full rank even where coefficients are collinear. As the ``scale`` of
    :func:`optimize_motion`, a unit step in ``u`` is a motion change with the training set's
    correlations: the coefficients of neighbouring RBFs and of coupled joints move together, as they
    do between human letters, instead of independently.
    """
    X = np.asarray(motions, dtype=np.float64)
    if X.ndim != 2 or len(X) < 2:
        raise ValueError(f"motions must be (n >= 2, d), got {X.shape}")
    if not 0.0 < shrinkage <= 1.0:
        raise ValueError(f"shrinkage must be in (0, 1], got {shrinkage!r}")
    sd = motion_scale(X) if np.all(np.isfinite(X)) else np.zeros(1)
    if not sd.max() > 0:
        raise ValueError("motions must be finite and not all identical")
    cov = np.cov(X, rowvar=False)
    return np.linalg.cholesky((1.0 - shrinkage) * cov + shrinkage * np.diag(sd**2))  # positive definite: sd > 0


def straight_line_motion(start: np.ndarray, end: np.ndarray, n_basis: int = 20) -> np.ndarray:
    """The ``(n_dof * (n_basis + 1),)`` joint-major coefficients of the straight joint-space line start -> end.

    With normalized RBFs (they sum to one) plus the linear feature ``Phi_{M+1}(t) = t`` (eq. 3.9),
    ``q(t) = start + t (end - start)`` has coefficient ``start`` on every RBF and ``end - start``
    on the linear feature (:func:`iocgym.core.rbf.straight_line_coefficients`).
    """
    start = np.asarray(start, dtype=np.float64).reshape(-1)
    end = np.asarray(end, dtype=np.float64).reshape(-1)
    if start.shape != end.shape:
        raise ValueError(f"start {start.shape} and end {end.shape} must have the same shape")
    coef = np.empty((start.size, n_basis + 1))
    coef[:, :n_basis] = start[:, None]
    coef[:, n_basis] = end - start
    return coef.reshape(-1)


def optimize_motion(
    cost: Callable[[np.ndarray], np.ndarray],
    init: np.ndarray,
    scale: np.ndarray | float,
    decode: Callable[[np.ndarray], np.ndarray] | None = None,
    n_samples: int = 50,
    n_iter: int = 20,
    init_std: float = 0.3,
    eta: float = 10.0,
    random_state: int | np.random.Generator | None = 0,
) -> PosteriorResult:
    """CEM posterior trajectory optimization from an initial guess (5.5).

    Args:
        cost: ``(n, 147) -> (n,)`` motion cost (e.g. :func:`pixel_cost`).
        init: the initial guess: ``(147,)`` motion coefficients, or with ``decode`` a latent ``(k,)``.
        scale: the proposal's scale: ``(d,)`` per-coordinate standard deviations (the training
            motions' standard deviations; ``1`` for a latent space whose prior is ``N(0, I)``), or a
            ``(d, d)`` basis ``L`` (the search runs on ``u`` with ``x = init + L u``; a Cholesky
            factor of the training motions' covariance gives correlated, data-shaped proposals,
            :func:`motion_covariance_basis`).
        decode: ``(n, k) -> (n, 147)`` maps latent samples to motions (latent-space search), or None.
        n_samples: samples per iteration (50 full, 20 latent in Fig. 5.12).
        n_iter: iterations (20 in Fig. 5.11).
        init_std: initial proposal standard deviation in units of ``scale``.
        eta: soft elite temperature of eq. 3.15 (costs range-scaled per iteration).
        random_state: seed.
    """
    x0 = np.asarray(init, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(x0)):
        raise ValueError("init contains NaN or inf")
    scale = np.asarray(scale, dtype=np.float64)
    if scale.ndim == 2:
        if scale.shape != (x0.size, x0.size):
            raise ValueError(f"a scale basis must be ({x0.size}, {x0.size}), got {scale.shape}")
        if not np.all(np.isfinite(scale)) or np.linalg.matrix_rank(scale) < x0.size:
            raise ValueError("a scale basis must be finite and of full rank")
    else:
        scale = np.broadcast_to(scale, x0.shape)
        if np.any(scale <= 0) or not np.all(np.isfinite(scale)):
            raise ValueError("scale must be positive and finite")
    if not (init_std > 0 and np.isfinite(init_std)):
        raise ValueError(f"init_std must be positive, got {init_std!r}")

    def to_motion(U: np.ndarray) -> np.ndarray:
        X = x0 + (U @ scale.T if scale.ndim == 2 else U * scale)  # scaled coordinates centred on the guess
        return decode(X) if decode is not None else X

    def objective(U: np.ndarray) -> np.ndarray:
        return np.asarray(cost(to_motion(U)), dtype=np.float64)

    cem = CrossEntropyMethod(n_samples=int(n_samples), n_iter=int(n_iter), eta=float(eta), importance="soft",
                             eig_floor=1e-4 * init_std**2, random_state=random_state)
    proposal = DiagonalGaussianProposal(np.zeros_like(x0), float(init_std) ** 2)
    res = cem.minimize(objective, proposal=proposal)
    u = res.best_x if res.best_fun < res.fun else res.x
    means = res.history["mean"]
    return PosteriorResult(
        motion=to_motion(u[None])[0], cost=float(min(res.best_fun, res.fun)),
        initial_cost=float(res.history["cost_at_mean"][0]), cost_samples=res.history["cost_samples"],
        cost_at_mean=res.history["cost_at_mean"], mean_motions=to_motion(means))
