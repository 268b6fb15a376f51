"""Gaussian helpers for chapter 4: entropies (eq. 4.8), densities, weighted fits (eq. A.3),
log-sum-exp (eq. 4.9), and the Gaussian algebra of a quadratic cost-to-go under Gaussian
passive dynamics (eq. 4.4, eq. 4.5).

All functions are vectorized over samples; covariances are ``(d, d)`` symmetric positive
definite unless stated otherwise.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp as _scipy_logsumexp

LOG_2PI = float(np.log(2.0 * np.pi))


def _spd_check(name: str, M: np.ndarray, d: int | None = None) -> np.ndarray:
    M = np.asarray(M, dtype=np.float64)
    if M.ndim != 2 or M.shape[0] != M.shape[1] or (d is not None and M.shape[0] != d):
        want = f"({d}, {d})" if d is not None else "(d, d)"
        raise ValueError(f"{name} must have shape {want}, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return M


def logsumexp(a: np.ndarray, axis: int | None = None, b: np.ndarray | None = None) -> np.ndarray:
    """``log sum_i b_i exp(a_i)`` computed stably (the soft minimum of eq. 4.9)."""
    if b is not None:
        return _scipy_logsumexp(a, axis=axis, b=b)
    a = np.asarray(a, dtype=np.float64)
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return np.squeeze(out, axis=axis) if axis is not None else out.reshape(())


def gaussian_entropy(cov: np.ndarray) -> np.ndarray:
    """Differential entropy ``1/2 log det(2 pi e Sigma)`` of ``(..., d, d)`` covariances (eq. 4.8)."""
    cov = np.asarray(cov, dtype=np.float64)
    d = cov.shape[-1]
    sign, logdet = np.linalg.slogdet(cov)
    if np.any(sign <= 0):
        raise ValueError("covariance is not positive definite; add regularization")
    return 0.5 * (d * (1.0 + LOG_2PI) + logdet)


def gaussian_log_density(X: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """``log N(x; mean, cov)`` for ``(n, d)`` samples; ``mean`` may be ``(d,)`` or ``(n, d)``.

    ``cov`` must be symmetric (up to ``1e-10`` of its largest entry) and positive definite.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"samples must have shape (n, d), got {X.shape}")
    d = X.shape[1]
    cov = _spd_check("cov", cov, d)
    if np.abs(cov - cov.T).max(initial=0.0) > 1e-10 * np.abs(cov).max(initial=0.0):
        raise ValueError("cov must be symmetric (the Cholesky factor would silently use only its lower triangle)")
    L = np.linalg.cholesky(cov)
    diff = X - np.asarray(mean, dtype=np.float64)
    z = np.linalg.solve(L, diff.T)
    return -0.5 * (np.sum(z**2, axis=0) + d * LOG_2PI) - np.sum(np.log(np.diag(L)))


def weighted_mean_cov(
    X: np.ndarray, weights: np.ndarray | None = None, reg: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean and (biased, maximum-likelihood) covariance plus ``reg * I`` (eq. A.3).

    This is the MaxEnt estimate of a quadratic cost-to-go (Proposition 1): ``mu`` the mean and
    ``Lambda^-1`` the covariance of the successor states.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or len(X) == 0:
        raise ValueError(f"samples must have shape (n >= 1, d), got {X.shape}")
    if weights is None:
        w = np.full(len(X), 1.0 / len(X))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (len(X),) or np.any(w < 0) or not np.all(np.isfinite(w)):
            raise ValueError(f"weights must be {len(X)} finite non-negative numbers")
        total = w.sum()
        if total <= 0:
            raise ValueError("weights sum to zero")
        w = w / total
    mean = w @ X
    diff = X - mean
    cov = (diff * w[:, None]).T @ diff + reg * np.eye(X.shape[1])
    return mean, cov


def batched_weighted_mean_cov(X: np.ndarray, W: np.ndarray, reg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`weighted_mean_cov` for ``K`` weight vectors at once: ``W`` is ``(K, n)``.

    Returns ``(K, d)`` means and ``(K, d, d)`` covariances (each plus ``reg * I``). The second
    moments are taken about the samples' plain mean ``c`` ("shifted data", Chan, Golub & LeVeque
    1983): ``E_w[(x - c)(x - c)^T] - (m - c)(m - c)^T``. Without the shift, ``E_w[x x^T] - m m^T``
    loses every digit of the spread once the data sit far from the origin (negative variances
    at 1e6 with a spread of 0.01); with it, only a weighted mean ``m`` far from ``c`` compared
    with its own spread costs digits. One matrix product for all ``K``: an exact two-pass per
    weight vector was 6-9x slower on the random trees' split search.
    """
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or len(X) == 0:
        raise ValueError(f"samples must have shape (n >= 1, d), got {X.shape}")
    n, d = X.shape
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 2 or W.shape[1] != n:
        raise ValueError(f"weights must have shape (K, {n}) (one row per fit), got {W.shape}")
    if not np.all(np.isfinite(W)) or np.any(W < 0):
        raise ValueError("weights must be finite and non-negative")
    tot = W.sum(axis=1, keepdims=True)
    if np.any(tot <= 0):
        raise ValueError("a weight vector sums to zero")
    Wn = W / tot
    mean = Wn @ X
    Xc = X - X.mean(axis=0)
    mc = Wn @ Xc
    second = (Wn @ (Xc[:, :, None] * Xc[:, None, :]).reshape(n, d * d)).reshape(-1, d, d)
    cov = second - mc[:, :, None] * mc[:, None, :]
    cov = 0.5 * (cov + np.swapaxes(cov, 1, 2)) + reg * np.eye(d)
    return mean, cov


def quadratic_passive_integral(f: np.ndarray, noise_cov: np.ndarray, mu: np.ndarray, precision: np.ndarray) -> np.ndarray:
    """Eq. 4.5: ``int N(x'; f, Sigma_0) exp(-1/2 (x' - mu)^T Lambda (x' - mu)) dx'``.

    Closed form ``sqrt(|Lambda^-1| / |Lambda^-1 + Sigma_0|) exp(-1/2 (f - mu)^T (Lambda^-1 +
    Sigma_0)^-1 (f - mu))`` for ``(n, d)`` passive predictions ``f``; written through
    ``|I + Sigma_0 Lambda|`` so it also holds for a singular ``Lambda``. Returns ``(n,)``.
    """
    f = np.atleast_2d(np.asarray(f, dtype=np.float64))
    d = f.shape[1]
    S0 = _spd_check("noise_cov", noise_cov, d)
    Lam = _spd_check("precision", precision, d)
    M = np.eye(d) + S0 @ Lam
    sign, logdet = np.linalg.slogdet(M)
    if sign <= 0:
        raise ValueError("I + Sigma_0 Lambda must have a positive determinant")
    # (Lambda^-1 + Sigma_0)^-1 = Lambda (I + Sigma_0 Lambda)^-1
    G = Lam @ np.linalg.inv(M)
    G = 0.5 * (G + G.T)
    diff = f - np.asarray(mu, dtype=np.float64)
    quad = np.einsum("ni,ij,nj->n", diff, G, diff)
    return np.exp(-0.5 * logdet - 0.5 * quad)


def passive_posterior(
    f: np.ndarray, noise_cov: np.ndarray, mu: np.ndarray, precision: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 4.4: the controlled transition ``P(x' | x)`` for a quadratic cost-to-go.

    ``P(x'|x) prop. to N(x'; f(x), Sigma_0) exp(-1/2 (x' - mu)^T Lambda (x' - mu))`` is
    ``N(mu', Sigma)`` with ``Sigma = (Sigma_0^-1 + Lambda)^-1`` and ``mu' = Sigma (Sigma_0^-1
    f(x) + Lambda mu)``. Returns ``(n, d)`` means and the ``(d, d)`` covariance.
    """
    f = np.atleast_2d(np.asarray(f, dtype=np.float64))
    d = f.shape[1]
    S0inv = np.linalg.inv(_spd_check("noise_cov", noise_cov, d))
    Lam = _spd_check("precision", precision, d)
    P = S0inv + Lam
    Sigma = np.linalg.inv(P)
    Sigma = 0.5 * (Sigma + Sigma.T)
    h = f @ S0inv.T + Lam @ np.asarray(mu, dtype=np.float64)
    return h @ Sigma.T, Sigma


def _sym_function(M: np.ndarray, fn) -> np.ndarray:
    vals, vecs = np.linalg.eigh(0.5 * (M + np.swapaxes(M, -1, -2)))
    return (vecs * fn(vals)[..., None, :]) @ np.swapaxes(vecs, -1, -2)


def passive_mle(
    X_next: np.ndarray,
    F: np.ndarray,
    noise_cov: np.ndarray,
    weights: np.ndarray | None = None,
    min_precision: float = 1e-6,
    reg: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted maximum-likelihood ``(mu, Lambda)`` of eq. 4.4 in closed form.

    The thesis solves this by iterative optimization started from the MaxEnt estimate
    (Proposition 1). Eq. 4.4 is an exponential family in ``(eta = Lambda mu, Lambda)`` with a
    concave log-likelihood, whose stationarity conditions are moment matching::

        mean(x') = Sigma (Sigma_0^-1 mean(f) + eta),
        Sigma + Sigma A Sigma = C,   A = Sigma_0^-1 C_f Sigma_0^-1,

    with ``C`` and ``C_f`` the weighted covariances of the successors ``x'`` and of the passive
    predictions ``f(x)``. With ``E = C^1/2 A C^1/2`` the PD root is ``Sigma = C^1/2 Z C^1/2``,
    ``Z = 2 (I + (I + 4 E)^1/2)^-1``, then ``Lambda = Sigma^-1 - Sigma_0^-1``. When the
    demonstrations spread more than the passive noise allows, ``Lambda`` is not PSD: its
    eigenvalues are clipped at ``min_precision`` (a cost-to-go must be bounded below) and
    ``eta`` is re-solved from the mean condition for the clipped ``Lambda``.

    Args:
        X_next: ``(n, d)`` successor states ``x_{t+1}``.
        F: ``(n, d)`` passive predictions ``f(x_t)``.
        noise_cov: ``(d, d)`` state-space passive noise ``Sigma_0`` (positive definite).
        weights: ``(n,)`` non-negative data weights (the responsibilities of eq. 4.11), or
            ``(K, n)`` for ``K`` fits at once.
        min_precision: eigenvalue floor of ``Lambda``.
        reg: ridge added to ``C`` (numerical safety).

    Returns:
        ``mu`` ``(d,)`` and ``Lambda`` ``(d, d)`` (``(K, d)`` and ``(K, d, d)`` for batched weights).
    """
    X_next = np.asarray(X_next, dtype=np.float64)
    F = np.asarray(F, dtype=np.float64)
    if X_next.shape != F.shape or X_next.ndim != 2:
        raise ValueError(f"X_next and F must both be (n, d), got {X_next.shape} and {F.shape}")
    n, d = X_next.shape
    S0 = _spd_check("noise_cov", noise_cov, d)
    S0inv = np.linalg.inv(S0)
    W = np.ones((1, n)) if weights is None else np.asarray(weights, dtype=np.float64)
    single = W.ndim == 1
    W = np.atleast_2d(W)
    if W.shape[1] != n or np.any(W < 0) or not np.all(np.isfinite(W)):
        raise ValueError(f"weights must be finite, non-negative, with {n} entries per fit")
    ybar, C = batched_weighted_mean_cov(X_next, W, reg=reg)
    fbar, Cf = batched_weighted_mean_cov(F, W)
    A = S0inv @ Cf @ S0inv
    Ch = _sym_function(C, np.sqrt)
    E = Ch @ A @ Ch
    Z = _sym_function(E, lambda e: 2.0 / (1.0 + np.sqrt(1.0 + 4.0 * np.maximum(e, 0.0))))
    Sigma = Ch @ Z @ Ch
    Lam = np.linalg.inv(0.5 * (Sigma + np.swapaxes(Sigma, 1, 2))) - S0inv
    Lam = _sym_function(Lam, lambda v: np.maximum(v, min_precision))
    P = S0inv + Lam
    eta = np.einsum("kij,kj->ki", P, ybar) - fbar @ S0inv.T
    mu = np.linalg.solve(Lam, eta[:, :, None])[:, :, 0]
    if single or weights is None:
        return mu[0], Lam[0]
    return mu, Lam


def passive_log_likelihood(
    X_next: np.ndarray, F: np.ndarray, noise_cov: np.ndarray, mu: np.ndarray, precision: np.ndarray
) -> np.ndarray:
    """``log P(x' | x)`` of eq. 4.4 per sample, ``(n,)``."""
    means, Sigma = passive_posterior(F, noise_cov, mu, precision)
    X_next = np.asarray(X_next, dtype=np.float64)
    d = X_next.shape[1]
    L = np.linalg.cholesky(Sigma)
    z = np.linalg.solve(L, (X_next - means).T)
    return -0.5 * (np.sum(z**2, axis=0) + d * LOG_2PI) - np.sum(np.log(np.diag(L)))
