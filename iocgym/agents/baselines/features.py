"""State features for the linear-in-features IOC baselines (thesis Fig. 4.9, 4.10, 4.13).

The baselines of section 4.7.1 parameterize a state cost (MaxEnt IOC with the Laplace
approximation, Levine & Koltun 2012) or a cost-to-go (OptV, Dvijotham & Todorov 2010) as a
linear combination ``theta^T phi(x)`` of fixed state features. The thesis uses two feature sets:

- :class:`RBFFeatures`: Gaussian radial basis functions on a regular grid over the state box,
  ``phi_k(x) = exp(-1/2 sum_a ((x_a - c_ka) / sigma_a)^2)``; 5 x 5 = 25 of them over the
  (wrapped angle, angular velocity) pendulum state, as in Fig. 4.9a/d ("25 basis functions are
  used for all of the RBF-based approaches");
- :class:`QuadraticFeatures`: all monomials of degree one and two of ``z = x - c``, i.e.
  ``z_a`` and ``z_a z_b / (1 + [a == b])``; their span holds every quadratic cost up to a
  constant, in particular the pendulum's true cost ``1/2 (x - pi)^2`` (eq. 4.17) whatever the
  centre ``c`` (Fig. 4.9b, "the true quadratic feature").

Every feature map is a small scikit-learn-like object with ``fit(X)`` (sets the data-dependent
parameters, attributes ending in ``_``), ``transform(X) -> (n, K)``, ``gradient(X) -> (n, K, d)``
and ``hessian(X) -> (n, K, d, d)``; the IOC objectives need the state gradient and Hessian of
the cost (the Laplace approximation differentiates the reward twice). States are used as given:
for the pendulum the angle is wrapped to ``[0, 2 pi)`` and the Euclidean geometry of the wrapped
state is used, as the thesis does (4.7.1). :func:`make_features` builds one from a name.
"""

from __future__ import annotations

import copy
from typing import Any, Protocol, runtime_checkable

import numpy as np

from iocgym.agents._params import ParamsMixin, not_fitted

__all__ = ["FeatureMap", "RBFFeatures", "QuadraticFeatures", "make_features", "FEATURES"]


def _fitted_dim(features: Any) -> int:
    """The state dimension the feature map was fitted on; NotFittedError before ``fit``."""
    dim = getattr(features, "dim_", None)
    if dim is None:
        raise not_fitted(f"this {type(features).__name__} is not fitted yet; call fit(states) first")
    return dim


def _check_states(X: np.ndarray, dim: int | None = None, name: str = "X") -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (n_states, state_dim); got shape {X.shape}")
    if dim is not None and X.shape[1] != dim:
        raise ValueError(f"{name} has state dimension {X.shape[1]}; the features were fitted on dimension {dim}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} contains NaN or inf")
    return X


@runtime_checkable
class FeatureMap(Protocol):
    """What the IOC baselines need from a state feature map ``phi: R^d -> R^K``."""

    n_features_: int

    def fit(self, X: np.ndarray) -> "FeatureMap": ...

    def transform(self, X: np.ndarray) -> np.ndarray: ...

    def gradient(self, X: np.ndarray) -> np.ndarray: ...

    def hessian(self, X: np.ndarray) -> np.ndarray: ...


class RBFFeatures(ParamsMixin):
    """Gaussian RBFs on a grid over the state box (thesis Fig. 4.9: 25 RBFs over the state).

    ``phi_k(x) = exp(-1/2 sum_a ((x_a - c_ka) / sigma_a)^2)``.

    Args:
        n_per_dim: grid points per state dimension (an int, or one per dimension); the grid has
            ``prod(n_per_dim)`` centres (5 -> 25 in 2-D, the thesis's choice).
        bounds: ``(low, high)`` arrays of the state box, or ``None`` to take the box of the
            states given to :meth:`fit` (for the pendulum: the wrapped angle and velocity range).
        width_scale: ``sigma_a = width_scale * (high_a - low_a) / (n_a - 1)``, the grid spacing
            times this factor (``1`` overlaps neighbours at ``exp(-1/2)``).
        centers: explicit ``(K, d)`` centres instead of a grid (then ``n_per_dim`` is unused and
            ``sigma`` is the mean nearest-neighbour distance per dimension times ``width_scale``
            unless ``widths`` is given).
        widths: explicit ``(d,)`` widths ``sigma``, overriding the rule above.

    Attributes:
        centers_: ``(K, d)`` centres. widths_: ``(d,)``. n_features_: ``K``.
    """

    def __init__(
        self,
        n_per_dim: int | tuple[int, ...] = 5,
        bounds: tuple[np.ndarray, np.ndarray] | None = None,
        width_scale: float = 1.0,
        centers: np.ndarray | None = None,
        widths: np.ndarray | None = None,
    ) -> None:
        self.n_per_dim = n_per_dim
        self.bounds = bounds
        self.width_scale = width_scale
        self.centers = centers
        self.widths = widths

    def fit(self, X: np.ndarray) -> "RBFFeatures":
        """Place the centres (grid over ``bounds`` or the box of ``X``) and set the widths."""
        X = _check_states(X)
        d = X.shape[1]
        if not (np.isfinite(self.width_scale) and self.width_scale > 0):
            raise ValueError(f"width_scale must be a positive number; got {self.width_scale}")
        if self.centers is not None:
            C = _check_states(self.centers, d, "centers")
            if self.widths is None:
                if len(C) < 2:
                    raise ValueError("a single explicit centre needs explicit widths")
                diff = np.abs(C[:, None, :] - C[None, :, :])
                diff[diff == 0] = np.inf
                nn = np.min(diff, axis=1)  # nearest distinct coordinate per centre and dimension
                nn = np.where(np.isfinite(nn), nn, np.nan)
                with np.errstate(all="ignore"):
                    w = np.nanmean(nn, axis=0) if np.any(np.isfinite(nn)) else np.ones(d)
                w = np.where(np.isfinite(w), w, 1.0) * self.width_scale
        else:
            n = np.broadcast_to(np.asarray(self.n_per_dim), (d,)).astype(int)
            if np.any(n < 1):
                raise ValueError(f"n_per_dim must be >= 1 per dimension; got {self.n_per_dim}")
            if self.bounds is None:
                lo, hi = X.min(axis=0), X.max(axis=0)
            else:
                lo = np.broadcast_to(np.asarray(self.bounds[0], dtype=np.float64), (d,))
                hi = np.broadcast_to(np.asarray(self.bounds[1], dtype=np.float64), (d,))
                if np.any(hi <= lo):
                    raise ValueError(f"bounds need high > low per dimension; got low={lo}, high={hi}")
            span = np.where(hi > lo, hi - lo, 1.0)
            axes = [np.linspace(lo[a], hi[a], n[a]) if n[a] > 1 else np.array([(lo[a] + hi[a]) / 2]) for a in range(d)]
            C = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
            w = span / np.maximum(n - 1, 1) * self.width_scale
        if self.widths is not None:
            w = np.asarray(self.widths, dtype=np.float64)
        w = np.broadcast_to(w, (d,)).astype(np.float64)
        if np.any(~np.isfinite(w)) or np.any(w <= 0):
            raise ValueError(f"RBF widths must be positive and finite; got {w}")
        self.centers_ = C.copy()  # never a view of the centers parameter
        self.widths_ = w.copy()
        self.n_features_ = len(C)
        self.dim_ = d
        return self

    def _delta(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = _check_states(X, _fitted_dim(self))
        D = (X[:, None, :] - self.centers_[None, :, :]) / self.widths_**2  # (n, K, d): delta / sigma^2
        phi = np.exp(-0.5 * np.sum(D * (X[:, None, :] - self.centers_[None, :, :]), axis=-1))
        return phi, D

    def transform(self, X: np.ndarray) -> np.ndarray:
        """``(n, K)`` feature values."""
        return self._delta(X)[0]

    def gradient(self, X: np.ndarray) -> np.ndarray:
        """``(n, K, d)``: ``d phi_k / d x_a = -phi_k (x_a - c_ka) / sigma_a^2``."""
        phi, D = self._delta(X)
        return -phi[..., None] * D

    def hessian(self, X: np.ndarray) -> np.ndarray:
        """``(n, K, d, d)``: ``phi_k (D_a D_b - [a == b] / sigma_a^2)`` with ``D = (x - c) / sigma^2``."""
        phi, D = self._delta(X)
        H = D[..., :, None] * D[..., None, :] - np.diag(1.0 / self.widths_**2)
        return phi[..., None, None] * H


class QuadraticFeatures(ParamsMixin):
    """Linear and quadratic monomials of ``z = x - c`` (thesis Fig. 4.9b, the true-cost features).

    Features, in order: ``z_a`` for ``a < d`` (if ``linear``), then ``z_a^2 / 2`` and ``z_a z_b``
    (``a < b``) in row-major upper-triangular order, so that the cost ``theta^T phi(x)`` equals
    ``b^T z + 1/2 z^T Q z`` with ``(Q, b) = quadratic_form(theta)``. The span contains every
    quadratic function of ``x`` up to a constant whatever the centre (with ``linear=True``); the
    centre only conditions the problem. For the pendulum, centre ``(pi, 0)`` (the upright state)
    makes the true cost ``1/2 (x - pi)^2`` (eq. 4.17) the single feature ``z_0^2 / 2``.

    Args:
        center: ``"mean"`` (the mean of the states given to :meth:`fit`), ``"zero"``, or a
            ``(d,)`` array.
        linear: include the degree-one monomials.

    Attributes:
        center_: ``(d,)``. n_features_: ``d (linear) + d (d + 1) / 2``.
    """

    def __init__(self, center: str | np.ndarray = "mean", linear: bool = True) -> None:
        self.center = center
        self.linear = linear

    def fit(self, X: np.ndarray) -> "QuadraticFeatures":
        """Set the centre (``"mean"`` uses the states ``X``) and the monomial index tables."""
        X = _check_states(X)
        d = X.shape[1]
        if isinstance(self.center, str):
            if self.center == "mean":
                c = X.mean(axis=0)
            elif self.center == "zero":
                c = np.zeros(d)
            else:
                raise ValueError(f"center must be 'mean', 'zero' or a ({d},) array; got {self.center!r}")
        else:
            c = np.array(self.center, dtype=np.float64).reshape(-1)  # a copy, not a view of the parameter
            if c.shape != (d,) or not np.all(np.isfinite(c)):
                raise ValueError(f"center must be a finite ({d},) array; got {self.center!r}")
        self.center_ = c
        self.dim_ = d
        iu = np.triu_indices(d)
        self._pairs = (iu[0], iu[1])
        self.n_features_ = (d if self.linear else 0) + len(iu[0])
        return self

    def transform(self, X: np.ndarray) -> np.ndarray:
        """``(n, K)`` feature values."""
        Z = _check_states(X, _fitted_dim(self)) - self.center_
        a, b = self._pairs
        quad = Z[:, a] * Z[:, b] * np.where(a == b, 0.5, 1.0)
        return np.concatenate([Z, quad], axis=1) if self.linear else quad

    def gradient(self, X: np.ndarray) -> np.ndarray:
        """``(n, K, d)`` gradients of the monomials."""
        Z = _check_states(X, _fitted_dim(self)) - self.center_
        n, d = Z.shape
        a, b = self._pairs
        G = np.zeros((n, len(a), d))
        k = np.arange(len(a))
        # d(z_a z_b)/dz = z_b e_a + z_a e_b ; d(z_a^2/2)/dz = z_a e_a (the same formula halved)
        half = np.where(a == b, 0.5, 1.0)
        np.add.at(G, (slice(None), k, a), Z[:, b] * half)
        np.add.at(G, (slice(None), k, b), Z[:, a] * half)
        if self.linear:
            G = np.concatenate([np.broadcast_to(np.eye(d), (n, d, d)), G], axis=1)
        return G

    def hessian(self, X: np.ndarray) -> np.ndarray:
        """``(n, K, d, d)`` (constant) Hessians of the monomials."""
        Z = _check_states(X, _fitted_dim(self))
        d = self.dim_
        a, b = self._pairs
        Hq = np.zeros((len(a), d, d))
        k = np.arange(len(a))
        half = np.where(a == b, 0.5, 1.0)
        np.add.at(Hq, (k, a, b), half)
        np.add.at(Hq, (k, b, a), half)
        if self.linear:
            Hq = np.concatenate([np.zeros((d, d, d)), Hq], axis=0)
        return np.broadcast_to(Hq, (len(Z),) + Hq.shape).copy()

    def quadratic_form(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Q, b)`` with ``theta^T phi(x) = b^T (x - c) + 1/2 (x - c)^T Q (x - c)``."""
        theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        if theta.shape != (self.n_features_,):
            raise ValueError(f"theta must have {self.n_features_} entries; got {theta.shape}")
        d = self.dim_
        lin = theta[:d] if self.linear else np.zeros(d)
        q = theta[d:] if self.linear else theta
        Q = np.zeros((d, d))
        a, b = self._pairs
        Q[a, b] = q
        Q[b, a] = q
        return Q, lin.copy()


FEATURES: dict[str, type] = {"rbf": RBFFeatures, "quadratic": QuadraticFeatures}
"""Feature maps by name, for :func:`make_features` and the agents' ``features`` argument."""


def make_features(features: str | FeatureMap, params: dict[str, Any] | None = None) -> FeatureMap:
    """A fresh (unfitted) feature map from a name in :data:`FEATURES` or a feature-map instance.

    Args:
        features: ``"rbf"``, ``"quadratic"``, or an object with ``fit/transform/gradient/hessian``:
            a copy is returned (``sklearn.base.clone`` when it has ``get_params``, else a deep
            copy), so fitting it leaves the caller's object alone and two estimators given the
            same object do not share (and refit) one feature map.
        params: constructor keyword arguments for a named feature map.
    """
    params = dict(params or {})
    if isinstance(features, str):
        if features not in FEATURES:
            raise ValueError(f"unknown features {features!r}; allowed: {sorted(FEATURES)} or a feature-map object")
        return FEATURES[features](**params)
    for attr in ("fit", "transform", "gradient", "hessian"):
        if not callable(getattr(features, attr, None)):
            raise ValueError(f"features object {features!r} lacks a callable {attr}(X)")
    if params:
        raise ValueError("feature_params are only used with a named feature map")
    if hasattr(features, "get_params") and not isinstance(features, type):
        from sklearn.base import clone

        return clone(features)
    try:
        return copy.deepcopy(features)
    except Exception as exc:
        raise ValueError(f"features object {features!r} cannot be copied ({type(exc).__name__}: {exc}); give it "
                         "get_params (scikit-learn convention) or make it deep-copyable") from exc
