"""Normalized-RBF trajectory approximator and via-point-constrained sampling (thesis 3.4).

A trajectory over the phase ``t in [0, 1]`` is a linear map of features (eq. 3.9)::

    x^r_t(omega) = omega^T Phi(t),
    Phi_i(t) = exp(-gamma (t - t_i)^2) / sum_j exp(-gamma (t - t_j)^2)   (i = 1..M),
    Phi_{M+1}(t) = t                                                    (the linear feature).

``omega`` is an ``(M + 1, d)`` coefficient matrix, one column per trajectory dimension. Because
the normalized RBFs sum to one, constants are represented exactly; the linear feature makes a
straight line sparse (Fig. 3.5). :meth:`RBFBasis.derivative` is the phase derivative
``Phi'(t)`` used for the frame angle of eq. 3.12.

Via-point constraints ``omega^T [Phi(t_1) .. Phi(t_c)] = [x_1 .. x_c]`` (eq. 3.10) are kept
exactly by moving only inside the nullspace of the constraint features (eq. 3.11):
``omega = omega_p + U z`` with ``U`` an orthonormal basis of that nullspace found by SVD.
:class:`ViaPointConstraints` holds ``omega_p`` and ``U`` and maps nullspace coordinates ``z``
(any batch shape) to coefficients, so sampled trajectories pass through the via points to
machine precision (Fig. 3.6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iocgym.core.checks import integer

__all__ = ["RBFBasis", "ViaPointConstraints", "as_phase", "straight_line_coefficients"]


def as_phase(phase: np.ndarray | int) -> np.ndarray:
    """A validated 1-D phase array; an int ``T`` means ``linspace(0, 1, T)``."""
    if isinstance(phase, (int, np.integer)):
        if phase < 2:
            raise ValueError(f"a phase grid needs at least 2 points, got T={phase}")
        return np.linspace(0.0, 1.0, int(phase))
    arr = np.asarray(phase, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"phase must be a non-empty 1-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("phase contains NaN or inf")
    return arr


class RBFBasis:
    """``M`` normalized Gaussian RBFs on the phase plus a linear feature (eq. 3.9, Fig. 3.5).

    Args:
        n_basis: ``M``, the number of Gaussian basis functions (the thesis uses 9 in 3.6.1).
        gamma: the width parameter ``gamma`` of ``exp(-gamma (t - t_i)^2)``. ``None`` (default)
            sets the Gaussian standard deviation equal to the spacing ``h`` of the centres,
            ``gamma = 1 / (2 h^2)``: neighbouring functions overlap enough for smooth curves
            (the thesis does not state its value).
        centers: the centres ``t_i``; default ``M`` points evenly spread over ``[0, 1]``.
        linear: include the linear feature ``Phi_{M+1}(t) = t`` (eq. 3.9); default True.

    Attributes:
        centers: ``(M,)`` centres.
        gamma: the width used.
        n_features: ``M + 1`` with the linear feature, else ``M``.
    """

    def __init__(
        self,
        n_basis: int = 9,
        gamma: float | None = None,
        centers: np.ndarray | None = None,
        linear: bool = True,
    ) -> None:
        n_basis = integer("n_basis", n_basis, 1)
        if centers is None:
            centers = np.linspace(0.0, 1.0, n_basis) if n_basis > 1 else np.array([0.5])
        centers = np.asarray(centers, dtype=np.float64)
        if centers.shape != (n_basis,) or not np.all(np.isfinite(centers)):
            raise ValueError(f"centers must be {n_basis} finite values, got shape {centers.shape}")
        if gamma is None:
            spacing = (centers.max() - centers.min()) / (n_basis - 1) if n_basis > 1 else 1.0
            if spacing <= 0:
                raise ValueError(f"the {n_basis} centers coincide (at {float(centers[0]):g}): the default width needs "
                                 "distinct centers; pass gamma")
            gamma = 1.0 / (2.0 * spacing**2)
        if not np.isfinite(gamma) or gamma <= 0:
            raise ValueError(f"gamma must be a positive finite number, got {gamma!r}")
        self.n_basis = n_basis
        self.centers = centers
        self.gamma = float(gamma)
        self.linear = bool(linear)

    @property
    def n_features(self) -> int:
        return self.n_basis + int(self.linear)

    def __repr__(self) -> str:
        return f"RBFBasis(n_basis={self.n_basis}, gamma={self.gamma:.4g}, linear={self.linear})"

    def _normalized(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        diff = t[:, None] - self.centers[None, :]
        logits = -self.gamma * diff**2
        logits -= logits.max(axis=1, keepdims=True)  # stable normalization far from the centres
        g = np.exp(logits)
        return g / g.sum(axis=1, keepdims=True), diff

    def features(self, phase: np.ndarray | int) -> np.ndarray:
        """``Phi(t)`` as a ``(T, n_features)`` matrix, one row per phase value (eq. 3.9)."""
        t = as_phase(phase)
        phi, _ = self._normalized(t)
        return np.concatenate([phi, t[:, None]], axis=1) if self.linear else phi

    def derivative(self, phase: np.ndarray | int) -> np.ndarray:
        """``dPhi/dt`` as a ``(T, n_features)`` matrix (the ``Phi'`` of eq. 3.12).

        With ``a_i = -2 gamma (t - t_i)`` and normalized ``phi_i``:
        ``phi_i' = phi_i (a_i - sum_j phi_j a_j)``; the linear feature has derivative 1.
        """
        t = as_phase(phase)
        phi, diff = self._normalized(t)
        a = -2.0 * self.gamma * diff
        dphi = phi * (a - np.sum(phi * a, axis=1, keepdims=True))
        return np.concatenate([dphi, np.ones((t.size, 1))], axis=1) if self.linear else dphi

    def evaluate(self, coef: np.ndarray, phase: np.ndarray | int) -> np.ndarray:
        """Trajectories ``coef^T Phi(t)``: ``(..., n_features, d) -> (..., T, d)``."""
        coef = self._check_coef(coef)
        return np.einsum("tf,...fd->...td", self.features(phase), coef)

    def evaluate_derivative(self, coef: np.ndarray, phase: np.ndarray | int) -> np.ndarray:
        """Phase derivatives ``coef^T Phi'(t)``: ``(..., n_features, d) -> (..., T, d)``."""
        coef = self._check_coef(coef)
        return np.einsum("tf,...fd->...td", self.derivative(phase), coef)

    def fit(self, trajectories: np.ndarray, phase: np.ndarray | int | None = None, ridge: float = 0.0) -> np.ndarray:
        """Least-squares coefficients of trajectories: ``(..., T, d) -> (..., n_features, d)``.

        Solves ``min ||Phi omega - x||^2 + ridge ||omega||^2`` for every leading index at once.
        ``phase`` defaults to ``linspace(0, 1, T)``.
        """
        x = np.asarray(trajectories, dtype=np.float64)
        if x.ndim < 2:
            raise ValueError(f"trajectories must have shape (..., T, d), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("trajectories contain NaN or inf")
        if ridge < 0 or not np.isfinite(ridge):
            raise ValueError(f"ridge must be a non-negative finite number, got {ridge!r}")
        phase = x.shape[-2] if phase is None else phase
        Phi = self.features(phase)
        if Phi.shape[0] != x.shape[-2]:
            raise ValueError(f"phase has {Phi.shape[0]} points but trajectories have T={x.shape[-2]}")
        if ridge > 0:
            gram = Phi.T @ Phi + ridge * np.eye(self.n_features)
            return np.einsum("fg,tg,...td->...fd", np.linalg.inv(gram), Phi, x)
        pinv = np.linalg.pinv(Phi)
        return np.einsum("ft,...td->...fd", pinv, x)

    def _check_coef(self, coef: np.ndarray) -> np.ndarray:
        coef = np.asarray(coef, dtype=np.float64)
        if coef.ndim < 2 or coef.shape[-2] != self.n_features:
            raise ValueError(
                f"coefficients must have shape (..., {self.n_features}, d) for this basis, got {coef.shape}"
            )
        return coef


def straight_line_coefficients(basis: RBFBasis, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Coefficients of the straight line ``start + t (end - start)`` (exact with the linear feature).

    Without the linear feature the line is fitted by least squares on a 200-point grid.
    """
    start = np.asarray(start, dtype=np.float64).reshape(-1)
    end = np.asarray(end, dtype=np.float64).reshape(-1)
    if start.shape != end.shape:
        raise ValueError(f"start {start.shape} and end {end.shape} must have the same shape")
    if basis.linear:
        coef = np.zeros((basis.n_features, start.size))
        coef[: basis.n_basis] = start  # normalized RBFs sum to one: a constant offset
        coef[basis.n_basis] = end - start
        return coef
    t = np.linspace(0.0, 1.0, 200)
    return basis.fit(start + t[:, None] * (end - start), t)


@dataclass(frozen=True)
class ViaPointConstraints:
    """Coefficients that pass through via points, sampled in the constraint nullspace (eq. 3.10-3.11).

    Build with :meth:`from_points`. Every coefficient matrix ``omega_p + U z`` satisfies
    ``omega^T Phi(t_j) = x_j`` for all via points ``j``, whatever ``z``.

    Attributes:
        basis: the :class:`RBFBasis`.
        phases: ``(c,)`` phases of the via points.
        points: ``(c, d)`` the via points.
        particular: ``(n_features, d)`` the minimum-norm coefficients through the points.
        nullspace: ``U``, ``(n_features, k)`` with orthonormal columns spanning the nullspace of
            the ``(c, n_features)`` constraint features (``k = n_features - rank``).
    """

    basis: RBFBasis
    phases: np.ndarray
    points: np.ndarray
    particular: np.ndarray
    nullspace: np.ndarray

    @classmethod
    def from_points(
        cls, basis: RBFBasis, phases: np.ndarray, points: np.ndarray, rcond: float = 1e-12
    ) -> "ViaPointConstraints":
        """Constraints ``omega^T Phi(phases[j]) = points[j]``.

        Args:
            basis: the approximator.
            phases: ``(c,)`` phase values in any order (e.g. ``[0, 1]`` fixes both end points).
            points: ``(c, d)`` the positions to pass through.
            rcond: singular values below ``rcond * s_max`` count as zero (duplicate via points).

        Raises:
            ValueError: shapes disagree, values are not finite, or there are more independent
                constraints than features (no freedom left).
        """
        phases = as_phase(np.atleast_1d(np.asarray(phases, dtype=np.float64)))
        points = np.asarray(points, dtype=np.float64)
        if points.ndim == 1:
            points = points[None, :]
        if points.ndim != 2 or points.shape[0] != phases.size:
            raise ValueError(f"points must have shape ({phases.size}, d), got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("via points contain NaN or inf")
        C = basis.features(phases)  # (c, F)
        _, s, vt = np.linalg.svd(C, full_matrices=True)
        rank = int(np.sum(s > rcond * s.max())) if s.size else 0
        if rank >= basis.n_features:
            raise ValueError(
                f"{rank} independent via-point constraints leave no freedom for {basis.n_features} features"
            )
        particular = np.linalg.pinv(C, rcond=rcond) @ points
        residual = C @ particular - points
        if np.max(np.abs(residual)) > 1e-8 * max(1.0, np.max(np.abs(points))):
            raise ValueError("via points are inconsistent (the same phase with different points)")
        nullspace = vt[rank:].T.copy()
        return cls(basis, phases, points, particular, nullspace)

    @property
    def dim(self) -> int:
        """``k``, the nullspace dimension per trajectory dimension."""
        return self.nullspace.shape[1]

    def coefficients(self, z: np.ndarray) -> np.ndarray:
        """``omega_p + U z`` for nullspace coordinates ``z`` of shape ``(..., k, d)`` (eq. 3.11)."""
        z = np.asarray(z, dtype=np.float64)
        if z.ndim < 2 or z.shape[-2:] != (self.dim, self.points.shape[1]):
            raise ValueError(f"z must have shape (..., {self.dim}, {self.points.shape[1]}), got {z.shape}")
        return self.particular + np.einsum("fk,...kd->...fd", self.nullspace, z)

    def coordinates(self, coef: np.ndarray) -> np.ndarray:
        """Nullspace coordinates ``U^T (omega - omega_p)`` of the projection of ``coef``."""
        coef = np.asarray(coef, dtype=np.float64)
        return np.einsum("fk,...fd->...kd", self.nullspace, coef - self.particular)

    def project(self, coef: np.ndarray) -> np.ndarray:
        """The nearest (Frobenius) coefficients to ``coef`` that satisfy the constraints."""
        return self.coefficients(self.coordinates(coef))

    def sample(
        self,
        n: int,
        mean: np.ndarray | None = None,
        var: float | np.ndarray = 1.0,
        rng: np.random.Generator | int | None = None,
    ) -> np.ndarray:
        """``n`` constrained coefficient samples ``mean + U dz``, ``dz ~ N(0, var I)`` (Fig. 3.6).

        ``mean`` (default ``particular``) is first projected onto the constraints, so every
        sample passes through the via points. Returns ``(n, n_features, d)``.
        """
        rng = np.random.default_rng(rng)
        mean = self.particular if mean is None else self.project(mean)
        var = np.asarray(var, dtype=np.float64)
        if np.any(var < 0) or not np.all(np.isfinite(var)):
            raise ValueError("var must be non-negative and finite")
        dz = rng.standard_normal((int(n), self.dim, self.points.shape[1])) * np.sqrt(var)
        return mean + np.einsum("fk,nkd->nfd", self.nullspace, dz)
