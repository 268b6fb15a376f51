"""Cross-entropy-like stochastic optimization with soft elite importance (thesis 3.5, eq. 3.14-3.16).

Each iteration draws ``N`` parameter samples from a proposal ``q``, scores them with a
vectorized objective ``L`` (``(N, p) -> (N,)``), weighs them with the soft elite importance of
eq. 3.15 and refits ``q`` to the weighted samples (eq. 3.14; for a Gaussian the weighted mean and
the biased weighted covariance of eq. 3.16). The covariance eigenvalues are truncated below a
floor (optionally decaying per iteration) and, if asked, above a ceiling, "to assure a stable
search and the chance of exploration in all dimensions" (3.5).

Proposals (3.5.1):

- :class:`GaussianProposal`: the standard multivariate Gaussian (full or diagonal covariance).
- :class:`DirichletProposal`: a Dirichlet over a probability simplex (convex-combination
  weights), refitted by weighted moment matching of its mean.
- :class:`DeterministicConditional`: no free parameters, a value computed from other factors.
- :class:`FactorizedProposal`: a product of named factors ``q(a) q(b) q(c | a) ...``. The flat
  parameter vector the optimizer sees is the concatenation of every factor's free coordinates
  (a Gaussian's vector, a Dirichlet's simplex weights); a conditional factor's value is computed
  from its parents by its map in :meth:`FactorizedProposal.unpack`. This realizes the thesis's
  ``q(theta) = q(omega_Lambda) q(omega_alpha | omega) q(omega)`` with ``q(omega_alpha | omega)``
  a deterministic mapping or a Dirichlet distribution (over the weights of a convex combination
  of anchors that depend on ``omega``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from scipy.special import gammaln, logsumexp

from iocgym.core.checks import finite_float, integer

__all__ = [
    "CEMResult",
    "CrossEntropyMethod",
    "DeterministicConditional",
    "DirichletProposal",
    "FactorizedProposal",
    "GaussianProposal",
    "check_symmetric_psd",
    "importance_weights",
    "truncate_eigenvalues",
]

IMPORTANCE = ("soft", "elite")
COST_SCALING = ("range", "none")


def importance_weights(
    costs: np.ndarray,
    eta: float = 10.0,
    importance: str = "soft",
    cost_scaling: str = "range",
    elite_fraction: float = 0.2,
) -> np.ndarray:
    """Normalized sample importance ``I(theta_i)`` (eq. 3.15), vectorized over samples.

    Args:
        costs: ``(N,)`` objective values ``L(theta_i)``; ``inf`` (infeasible) gets weight 0.
        eta: the Boltzmann temperature ``eta`` of ``exp(-eta L)``.
        importance: ``"soft"`` (eq. 3.15) or ``"elite"`` (the binary elite set of the standard
            cross-entropy method: equal weights on the ``ceil(elite_fraction N)`` best samples).
        cost_scaling: ``"range"`` rescales the finite costs to ``[0, 1]`` by their min and max
            before the exponential (as the path-integral methods the thesis cites do), so
            ``eta`` is scale-free; ``"none"`` uses ``exp(-eta L)`` on the raw costs (eq. 3.15
            as written).
        elite_fraction: the elite share for ``importance="elite"``.

    Returns:
        ``(N,)`` non-negative weights summing to one.

    Raises:
        ValueError: unknown options, NaN or -inf costs, or no finite cost.
    """
    costs = np.asarray(costs, dtype=np.float64)
    if costs.ndim != 1 or costs.size == 0:
        raise ValueError(f"costs must be a non-empty 1-D array, got shape {costs.shape}")
    if np.any(np.isnan(costs)):
        raise ValueError("costs contain NaN; return inf for infeasible samples instead")
    if np.any(costs == -np.inf):
        raise ValueError("costs contain -inf (no weight can rank it); only +inf marks an infeasible sample")
    if importance not in IMPORTANCE:
        raise ValueError(f"unknown importance {importance!r}; allowed: {IMPORTANCE}")
    if cost_scaling not in COST_SCALING:
        raise ValueError(f"unknown cost_scaling {cost_scaling!r}; allowed: {COST_SCALING}")
    finite = np.isfinite(costs)
    if not np.any(finite):
        raise ValueError("every sample has an infinite cost; no sample to refit the proposal on")
    if importance == "elite":
        if not 0 < elite_fraction <= 1:
            raise ValueError(f"elite_fraction must be in (0, 1], got {elite_fraction!r}")
        n_elite = max(1, int(np.ceil(elite_fraction * costs.size)))
        n_elite = min(n_elite, int(finite.sum()))
        order = np.argsort(np.where(finite, costs, np.inf), kind="stable")
        w = np.zeros_like(costs)
        w[order[:n_elite]] = 1.0 / n_elite
        return w
    finite_float("eta", eta, 0.0)
    c = np.where(finite, costs, 0.0)
    lo = c[finite].min()
    if cost_scaling == "range":
        # in halves (exact): costs spanning more than the float range (-1e308..1e308) do not overflow
        span = c[finite].max() / 2 - lo / 2
        c = (c / 2 - lo / 2) / span if span > 0 else np.zeros_like(c)
    else:
        with np.errstate(over="ignore"):  # a span past the float range: that sample's weight is 0
            c = c - lo
    with np.errstate(over="ignore"):
        logits = np.where(finite, -eta * c if eta > 0 else 0.0, -np.inf)
    return np.exp(logits - logsumexp(logits))


def truncate_eigenvalues(cov: np.ndarray, floor: float, ceiling: float | None = None) -> np.ndarray:
    """The symmetric matrix with ``cov``'s eigenvectors and eigenvalues clipped to ``[floor, ceiling]``."""
    cov = 0.5 * (cov + cov.T)
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, floor, np.inf if ceiling is None else ceiling)
    return (vecs * vals) @ vecs.T


def check_symmetric_psd(matrix: np.ndarray, p: int, what: str, tol: float = 1e-12) -> None:
    """Raise ValueError unless ``matrix`` is a finite, symmetric, positive semi-definite ``(p, p)``
    matrix (symmetry and eigenvalues up to ``tol`` times its largest entry); ``what`` names it."""
    if matrix.shape != (p, p) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{what} must be a finite ({p}, {p}) matrix, got shape {matrix.shape}")
    scale = tol * max(1.0, float(np.abs(matrix).max()))
    if not np.allclose(matrix, matrix.T, atol=scale):
        raise ValueError(f"{what} must be symmetric")
    if np.linalg.eigvalsh(matrix).min() < -scale:
        raise ValueError(f"{what} must be positive semi-definite")


class GaussianProposal:
    """The Gaussian proposal ``q(theta | mu, Sigma)`` of the cross-entropy method (eq. 3.14, 3.16).

    Args:
        mean: ``(p,)`` initial mean.
        cov: ``(p, p)`` covariance, a ``(p,)`` diagonal or a scalar variance.
        covariance_type: ``"full"`` or ``"diag"`` (the refit keeps only the diagonal).
    """

    def __init__(self, mean: np.ndarray, cov: np.ndarray | float, covariance_type: str = "full") -> None:
        mean = np.atleast_1d(np.asarray(mean, dtype=np.float64))
        if mean.ndim != 1 or not np.all(np.isfinite(mean)):
            raise ValueError(f"mean must be a finite 1-D vector, got shape {mean.shape}")
        if covariance_type not in ("full", "diag"):
            raise ValueError(f"unknown covariance_type {covariance_type!r}; allowed: ('full', 'diag')")
        p = mean.size
        cov = np.asarray(cov, dtype=np.float64)
        if cov.ndim == 0:
            cov = float(cov) * np.eye(p)
        elif cov.ndim == 1:
            if cov.shape != (p,):
                raise ValueError(f"a diagonal covariance must have shape ({p},), got {cov.shape}")
            cov = np.diag(cov)
        check_symmetric_psd(cov, p, "cov", tol=1e-12)
        self.mean = mean
        self.cov = np.diag(np.diag(cov)) if covariance_type == "diag" else 0.5 * (cov + cov.T)
        self.covariance_type = covariance_type

    @property
    def dim(self) -> int:
        return self.mean.size

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, p)`` samples (symmetric eigen square root, robust to a singular covariance)."""
        vals, vecs = np.linalg.eigh(self.cov)
        root = vecs * np.sqrt(np.clip(vals, 0.0, None))
        return self.mean + rng.standard_normal((int(n), self.dim)) @ root.T

    def refit(
        self, samples: np.ndarray, weights: np.ndarray, floor: float, ceiling: float | None = None,
        smoothing: float = 0.0,
    ) -> None:
        """Weighted Gaussian fit (eq. 3.16) with eigenvalue truncation, in place.

        ``smoothing`` in ``[0, 1)`` blends the old parameters in: ``new = (1 - s) fit + s old``.
        """
        mu = weights @ samples
        diff = samples - mu
        if self.covariance_type == "diag":
            cov = np.diag(weights @ diff**2)
        else:
            cov = (diff * weights[:, None]).T @ diff
        if smoothing:
            mu = (1 - smoothing) * mu + smoothing * self.mean
            cov = (1 - smoothing) * cov + smoothing * self.cov
        if self.covariance_type == "diag":
            cov = np.diag(np.clip(np.diag(cov), floor, np.inf if ceiling is None else ceiling))
        else:
            cov = truncate_eigenvalues(cov, floor, ceiling)
        self.mean, self.cov = mu, cov

    def mode(self) -> np.ndarray:
        return self.mean.copy()

    def entropy(self) -> float:
        """Differential entropy in nats."""
        sign, logdet = np.linalg.slogdet(self.cov)
        return 0.5 * (self.dim * (1.0 + np.log(2 * np.pi)) + logdet) if sign > 0 else -np.inf

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        """Log-density of ``(n, p)`` points."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        chol = np.linalg.cholesky(self.cov)
        z = np.linalg.solve(chol, (x - self.mean).T)
        return -0.5 * np.sum(z**2, axis=0) - np.sum(np.log(np.diag(chol))) - 0.5 * self.dim * np.log(2 * np.pi)


class DirichletProposal:
    """A Dirichlet proposal over the simplex of ``K`` convex-combination weights (3.5.1).

    The refit matches the weighted mean of the samples and keeps the total concentration
    ``sum(alpha)`` (the precision) fixed unless ``precision_growth > 1``, which multiplies it
    each refit so the proposal narrows as the search converges (an explicit choice: the thesis
    names the Dirichlet conditional but not its update).

    Args:
        concentration: ``(K,)`` positive initial ``alpha``.
        precision_growth: factor applied to ``sum(alpha)`` per refit (``>= 1``).
        min_concentration: lower bound of each ``alpha_k`` after a refit.
    """

    def __init__(
        self, concentration: np.ndarray, precision_growth: float = 1.0, min_concentration: float = 1e-2
    ) -> None:
        alpha = np.atleast_1d(np.asarray(concentration, dtype=np.float64))
        if alpha.ndim != 1 or alpha.size < 2 or np.any(~np.isfinite(alpha)) or np.any(alpha <= 0):
            raise ValueError(f"concentration must be >= 2 positive finite values, got {concentration!r}")
        if precision_growth < 1 or not np.isfinite(precision_growth):
            raise ValueError(f"precision_growth must be >= 1, got {precision_growth!r}")
        if min_concentration <= 0:
            raise ValueError(f"min_concentration must be positive, got {min_concentration!r}")
        self.concentration = alpha
        self.precision_growth = float(precision_growth)
        self.min_concentration = float(min_concentration)

    @property
    def dim(self) -> int:
        return self.concentration.size

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.dirichlet(self.concentration, size=int(n))

    def refit(self, samples: np.ndarray, weights: np.ndarray, floor: float, ceiling: float | None = None,
              smoothing: float = 0.0) -> None:
        m = weights @ samples
        m = m / m.sum()
        old_mean = self.concentration / self.concentration.sum()
        if smoothing:
            m = (1 - smoothing) * m + smoothing * old_mean
        precision = self.concentration.sum() * self.precision_growth
        self.concentration = np.maximum(precision * m, self.min_concentration)

    def mode(self) -> np.ndarray:
        """The mean ``alpha / sum(alpha)`` (defined for every ``alpha``, unlike the mode)."""
        return self.concentration / self.concentration.sum()

    def entropy(self) -> float:
        from scipy.special import digamma

        a = self.concentration
        a0 = a.sum()
        log_b = np.sum(gammaln(a)) - gammaln(a0)
        return float(log_b + (a0 - a.size) * digamma(a0) - np.sum((a - 1) * digamma(a)))


class DeterministicConditional:
    """A factor with no free parameters: ``value = fn(parents)`` (``q(omega_alpha | omega)`` = delta).

    Args:
        fn: maps ``{parent_name: (n, ...) array}`` to the ``(n, ...)`` value of this factor.
        parents: the names of the factors ``fn`` reads.
    """

    dim = 0

    def __init__(self, fn: Callable[[Mapping[str, np.ndarray]], np.ndarray], parents: Sequence[str]) -> None:
        if not callable(fn):
            raise ValueError("fn must be callable")
        self.fn = fn
        self.parents = tuple(parents)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return np.zeros((int(n), 0))

    def refit(self, *args: Any, **kwargs: Any) -> None:
        return None

    def mode(self) -> np.ndarray:
        return np.zeros(0)

    def entropy(self) -> float:
        return 0.0


@dataclass
class _Factor:
    name: str
    dist: Any
    transform: Callable[[np.ndarray, Mapping[str, np.ndarray]], np.ndarray] | None = None
    parents: tuple[str, ...] = ()


class FactorizedProposal:
    """A product proposal ``q(theta) = prod_j q_j`` over named factors (3.5.1).

    Args:
        factors: ``(name, dist)`` or ``(name, dist, transform, parents)`` tuples in sampling
            order. ``dist`` is a :class:`GaussianProposal`, :class:`DirichletProposal`,
            :class:`DeterministicConditional` or any object with ``dim``, ``sample(n, rng)``,
            ``refit(samples, weights, floor, ceiling, smoothing)`` and ``mode()``.
            ``transform(latent, values_so_far)`` turns the factor's free coordinates (``(n,
            dim)``) into its value given the values of earlier factors (its ``parents``), e.g. a
            Dirichlet weight vector into a convex combination of parent-dependent anchors.
            A :class:`DeterministicConditional` needs no transform.

    The flat parameter vector is the concatenation of every factor's free coordinates;
    :meth:`unpack` maps flat ``(n, p)`` samples to ``{name: value}``.
    """

    def __init__(self, factors: Sequence[tuple]) -> None:
        self.factors: list[_Factor] = []
        names: set[str] = set()
        for spec in factors:
            if len(spec) == 2:
                name, dist = spec
                transform, parents = None, ()
            elif len(spec) == 4:
                name, dist, transform, parents = spec
            else:
                raise ValueError("each factor is (name, dist) or (name, dist, transform, parents)")
            if name in names:
                raise ValueError(f"duplicate factor name {name!r}")
            if isinstance(dist, DeterministicConditional):
                parents = dist.parents
            missing = [p for p in parents if p not in names]
            if missing:
                raise ValueError(f"factor {name!r} depends on {missing}, which must come earlier")
            names.add(name)
            self.factors.append(_Factor(name, dist, transform, tuple(parents)))
        if not self.factors:
            raise ValueError("a FactorizedProposal needs at least one factor")
        sizes = [int(f.dist.dim) for f in self.factors]
        bounds = np.concatenate([[0], np.cumsum(sizes)])
        self.slices = {f.name: slice(int(bounds[i]), int(bounds[i + 1])) for i, f in enumerate(self.factors)}

    @property
    def dim(self) -> int:
        return sum(int(f.dist.dim) for f in self.factors)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        parts = [np.asarray(f.dist.sample(n, rng)).reshape(int(n), -1) for f in self.factors]
        return np.concatenate(parts, axis=1)

    def refit(self, samples: np.ndarray, weights: np.ndarray, floor: float, ceiling: float | None = None,
              smoothing: float = 0.0) -> None:
        for f in self.factors:
            if f.dist.dim:
                f.dist.refit(samples[:, self.slices[f.name]], weights, floor, ceiling, smoothing)

    def mode(self) -> np.ndarray:
        return np.concatenate([np.asarray(f.dist.mode()).reshape(-1) for f in self.factors])

    def entropy(self) -> float:
        return float(sum(f.dist.entropy() for f in self.factors))

    def unpack(self, theta: np.ndarray) -> dict[str, np.ndarray]:
        """``{factor name: value}`` for flat ``(n, p)`` (or ``(p,)``) parameters, conditionals applied."""
        theta = np.asarray(theta, dtype=np.float64)
        single = theta.ndim == 1
        theta = np.atleast_2d(theta)
        if theta.shape[1] != self.dim:
            raise ValueError(f"theta must have {self.dim} columns, got {theta.shape[1]}")
        values: dict[str, np.ndarray] = {}
        for f in self.factors:
            latent = theta[:, self.slices[f.name]]
            if isinstance(f.dist, DeterministicConditional):
                values[f.name] = f.dist.fn({p: values[p] for p in f.parents})
            elif f.transform is not None:
                values[f.name] = f.transform(latent, {p: values[p] for p in f.parents})
            else:
                values[f.name] = latent
        return {k: v[0] for k, v in values.items()} if single else values


@dataclass
class CEMResult:
    """What :meth:`CrossEntropyMethod.minimize` returns.

    Attributes:
        x: the final proposal mean (for a :class:`FactorizedProposal`, its ``mode()``).
        fun: the objective at ``x``.
        best_x, best_fun: the best sample seen in any iteration.
        n_iter: iterations run.
        converged: whether the ``tol`` test stopped the run early.
        proposal: the final proposal object.
        history: per-iteration arrays: ``cost_samples`` (n_iter, N), ``cost_mean`` (the
            importance-weighted mean cost), ``cost_min``, ``cost_at_mean`` (the objective at the
            proposal mean before each refit, and after the last), ``mean`` (n_iter + 1, p),
            ``entropy``, ``floor`` and, if recorded, ``samples`` (n_iter, N, p) and ``weights``.
    """

    x: np.ndarray
    fun: float
    best_x: np.ndarray
    best_fun: float
    n_iter: int
    converged: bool
    proposal: Any
    history: dict[str, np.ndarray] = field(default_factory=dict)


class CrossEntropyMethod:
    """Cross-entropy-like minimizer with soft elite importance (eq. 3.14-3.16, Alg. 1-2's loop).

    Args:
        n_samples: ``N`` parameter samples per iteration (15 in the thesis experiments).
        n_iter: maximum iterations.
        eta: temperature of eq. 3.15.
        importance: ``"soft"`` (eq. 3.15) or ``"elite"`` (standard binary elite set).
        cost_scaling: ``"range"`` (costs rescaled to [0, 1] per iteration; default) or ``"none"``.
        elite_fraction: elite share when ``importance="elite"``.
        eig_floor: the covariance eigenvalue floor (truncation of 3.5), in the parameters'
            squared units. With ``N`` samples in ``p >= N`` dimensions the refitted covariance is
            rank-deficient, so the floor sets the exploration of the missing directions: choose
            it on the scale of the problem (the default 1e-8 only guards positive definiteness)
            and let ``eig_floor_decay`` shrink it.
        eig_floor_decay: if set, the floor is multiplied by this factor each iteration
            (``0 < decay <= 1``), down to ``eig_floor_min``.
        eig_floor_min: the smallest floor a decay reaches (at most ``eig_floor``: a decay never
            raises the floor).
        eig_ceiling: optional upper bound on the covariance eigenvalues.
        smoothing: blend of the old proposal into each refit, in ``[0, 1)``.
        tol: stop when the proposal mean moves less than ``tol`` (max-abs) for ``patience``
            consecutive iterations; ``None`` runs all ``n_iter``.
        patience: see ``tol``.
        record_samples: keep all samples and weights in the history.
        random_state: seed or ``numpy.random.Generator``.
    """

    def __init__(
        self,
        n_samples: int = 15,
        n_iter: int = 100,
        eta: float = 10.0,
        importance: str = "soft",
        cost_scaling: str = "range",
        elite_fraction: float = 0.2,
        eig_floor: float = 1e-8,
        eig_floor_decay: float | None = None,
        eig_floor_min: float = 1e-12,
        eig_ceiling: float | None = None,
        smoothing: float = 0.0,
        tol: float | None = None,
        patience: int = 5,
        record_samples: bool = False,
        random_state: np.random.Generator | int | None = None,
    ) -> None:
        self.n_samples = n_samples
        self.n_iter = n_iter
        self.eta = eta
        self.importance = importance
        self.cost_scaling = cost_scaling
        self.elite_fraction = elite_fraction
        self.eig_floor = eig_floor
        self.eig_floor_decay = eig_floor_decay
        self.eig_floor_min = eig_floor_min
        self.eig_ceiling = eig_ceiling
        self.smoothing = smoothing
        self.tol = tol
        self.patience = patience
        self.record_samples = record_samples
        self.random_state = random_state

    def _validate(self) -> None:
        if self.importance == "soft":  # the elite weighting has no temperature
            finite_float("eta", self.eta, 0.0)
        integer("n_samples", self.n_samples, 2)
        integer("n_iter", self.n_iter, 1)
        integer("patience", self.patience, 1)
        if self.importance not in IMPORTANCE:
            raise ValueError(f"unknown importance {self.importance!r}; allowed: {IMPORTANCE}")
        if self.cost_scaling not in COST_SCALING:
            raise ValueError(f"unknown cost_scaling {self.cost_scaling!r}; allowed: {COST_SCALING}")
        if not (self.eig_floor > 0 and np.isfinite(self.eig_floor)):
            raise ValueError(f"eig_floor must be positive and finite, got {self.eig_floor!r}")
        if self.eig_floor_decay is not None:
            if not 0 < self.eig_floor_decay <= 1:
                raise ValueError(f"eig_floor_decay must be in (0, 1], got {self.eig_floor_decay!r}")
            if not (self.eig_floor_min > 0 and np.isfinite(self.eig_floor_min)):
                raise ValueError(f"eig_floor_min must be positive and finite, got {self.eig_floor_min!r}")
        if self.eig_ceiling is not None and not (np.isfinite(self.eig_ceiling) and self.eig_ceiling >= self.eig_floor):
            raise ValueError(f"eig_ceiling must be finite and >= eig_floor, got {self.eig_ceiling!r}")
        if not 0 <= self.smoothing < 1:
            raise ValueError(f"smoothing must be in [0, 1), got {self.smoothing!r}")
        if self.tol is not None and not (self.tol >= 0 and np.isfinite(self.tol)):
            raise ValueError(f"tol must be a non-negative finite number or None, got {self.tol!r}")

    def floor_at(self, iteration: int) -> float:
        """The eigenvalue floor used for the refit after ``iteration`` (0-based)."""
        if self.eig_floor_decay is None:
            return float(self.eig_floor)
        # a decay only lowers the floor: an eig_floor_min above eig_floor (a small eig_floor with
        # the default minimum) leaves it at eig_floor instead of raising it
        lowest = min(self.eig_floor_min, self.eig_floor)
        return float(max(self.eig_floor * self.eig_floor_decay**iteration, lowest))

    def minimize(
        self,
        fun: Callable[[np.ndarray], np.ndarray],
        x0: np.ndarray | None = None,
        cov0: np.ndarray | float | None = None,
        proposal: Any | None = None,
        callback: Callable[[int, Any, np.ndarray, np.ndarray], bool | None] | None = None,
    ) -> CEMResult:
        """Minimize ``fun`` (vectorized: ``(N, p) -> (N,)``; ``inf`` marks infeasible samples).

        Either give ``x0`` and ``cov0`` (a :class:`GaussianProposal` is built) or a ``proposal``.
        ``callback(iteration, proposal, samples, costs)`` runs after each refit; returning True
        stops the run. The mean of the proposal is scored with each batch (one extra row).
        """
        self._validate()
        if proposal is None:
            if x0 is None:
                raise ValueError("give either x0 (and cov0) or a proposal")
            proposal = GaussianProposal(x0, 1.0 if cov0 is None else cov0)
        elif x0 is not None:
            raise ValueError("give either x0/cov0 or a proposal, not both")
        rng = np.random.default_rng(self.random_state)
        n = int(self.n_samples)
        hist: dict[str, list] = {k: [] for k in ("cost_samples", "cost_mean", "cost_min", "cost_at_mean",
                                                 "mean", "entropy", "floor", "samples", "weights")}
        best_x, best_fun = proposal.mode(), np.inf
        still = 0
        converged = False
        it = 0
        for it in range(int(self.n_iter)):
            mean = proposal.mode()
            samples = proposal.sample(n, rng)
            costs = np.asarray(fun(np.vstack([samples, mean[None]])), dtype=np.float64).reshape(-1)
            if costs.shape != (n + 1,):
                raise ValueError(f"fun must return {n + 1} costs for {n + 1} samples, got shape {costs.shape}")
            costs, mean_cost = costs[:n], costs[n]
            weights = importance_weights(costs, self.eta, self.importance, self.cost_scaling, self.elite_fraction)
            i_best = int(np.argmin(np.where(np.isnan(costs), np.inf, costs)))
            if costs[i_best] < best_fun:
                best_fun, best_x = float(costs[i_best]), samples[i_best].copy()
            if mean_cost < best_fun:
                best_fun, best_x = float(mean_cost), mean.copy()
            floor = self.floor_at(it)
            proposal.refit(samples, weights, floor, self.eig_ceiling, self.smoothing)
            hist["cost_samples"].append(costs)
            hist["cost_mean"].append(float(weights @ np.where(np.isfinite(costs), costs, 0.0)))
            hist["cost_min"].append(float(costs[i_best]))
            hist["cost_at_mean"].append(float(mean_cost))
            hist["mean"].append(mean)
            hist["entropy"].append(proposal.entropy())
            hist["floor"].append(floor)
            if self.record_samples:
                hist["samples"].append(samples)
                hist["weights"].append(weights)
            if callback is not None and callback(it, proposal, samples, costs):
                break
            if self.tol is not None:
                step = float(np.max(np.abs(proposal.mode() - mean))) if mean.size else 0.0
                still = still + 1 if step < self.tol else 0
                if still >= self.patience:
                    converged = True
                    break
        x = proposal.mode()
        fx = float(np.asarray(fun(x[None])).reshape(-1)[0])
        hist["mean"].append(x)
        hist["cost_at_mean"].append(fx)
        if fx < best_fun:
            best_fun, best_x = fx, x.copy()
        history = {k: np.asarray(v) for k, v in hist.items() if v}
        return CEMResult(x, fx, best_x, best_fun, it + 1, converged, proposal, history)
