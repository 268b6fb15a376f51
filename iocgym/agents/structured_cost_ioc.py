"""Structured cost-to-go learning by cross-entropy inference (thesis ch. 3, Alg. 1, eq. 3.12, 3.17).

:class:`StructuredCostIOC` learns, from a few aligned 2-D demonstrations (letters), the
quadratic trajectory cost

    J(x_{1:T}, theta) = 1/2 sum_t (x_t - x^r_t)^T Lambda_t (x_t - x^r_t)

whose weight matrix ``Lambda_t`` has its principal axes in the local (Frenet) frame of the
reference (eq. 3.7, 3.12): ``Lambda_t = Rot(alpha_t) diag(lambda_tan, lambda_nor) Rot(alpha_t)^T``
with ``tan alpha_t = (omega_alpha_2^T Phi'(t)) / (omega_alpha_1^T Phi'(t))``. (The thesis prints
``Rot(alpha)^T diag Rot(alpha)``, whose first axis lies at ``-alpha``, the mirror image of the
tangent; the text asks for the local frame of the reference, so the tangent-aligned form is
used: for alpha = 0.3 and eigenvalues (5, 1) the stiff axis is (0.955, 0.296), the tangent, not
(0.955, -0.296).) All parameters are
RBF trajectories (eq. 3.9): ``theta = {omega, omega_alpha, omega_Lambda}``. The reference
coefficients ``omega`` are sampled in the nullspace of the end-point constraints (eq. 3.10-3.11),
the frame coefficients ``omega_alpha`` follow from ``omega`` through a deterministic or Dirichlet
conditional (3.5.1), and the demonstration negative log-likelihood of the Boltzmann model
``p(x | theta) = exp(-J) / Z(theta)`` (eq. 3.2 with a uniform prior, eq. 3.17) is minimized by
the cross-entropy method of :mod:`iocgym.core.cem` (Alg. 1). ``Z(theta)`` is estimated, as Alg. 1
does, from ``K`` locally perturbed trajectories of a Gaussian proposal ``r`` with importance
weights ``1 / r``. By default (``partition="importance"``) the same ``K`` samples estimate each
step's factor ``Z_t`` and ``Z = prod_t Z_t`` (exact, since ``J`` and ``r`` factor over steps):
Alg. 1's literal trajectory-level estimate (``"importance-trajectory"``) has a variance growing
exponentially in ``T`` (T = 50, K = 200, 30 seeds: log-Z error -16.9 +- 5.4 against -0.06 +-
0.35 per step-factorized). ``partition="exact"`` uses the closed form (footnote 1).

:class:`GaussianTrajectoryModel` is the unstructured alternative of 3.3 (uniform prior, no frame
coupling): the per-step Gaussian trajectory distribution whose mean is the reference and whose
inverse covariance is ``Lambda_t`` (the variance-based impedance heuristic).

Both expose the same fitted attributes, which the KUKA letter-writing environment and
:func:`iocgym.core.lqr.impedance_gains` consume:

- ``phase_`` ``(T,)``, ``reference_`` ``(T, 2)`` the reference ``x^r_t`` in data units,
- ``precisions_`` ``(T, 2, 2)`` ``Lambda_t`` (1 / data unit^2), ``covariances_`` their inverses,
- ``principal_precisions_`` ``(T, 2)`` eigenvalues (tangent, normal for the structured model;
  ascending for the Gaussian), ``frame_angles_`` ``(T,)`` the angle of the first principal axis,
- ``impedance_gains(dt, R, velocity_precisions)`` -> ``K_t, D_t`` ``(T, 2, 2)`` (eq. 3.5).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from iocgym.agents._params import ParamsMixin, keep_previous_fit, not_fitted
from iocgym.core.cem import (
    CrossEntropyMethod,
    DeterministicConditional,
    DirichletProposal,
    FactorizedProposal,
    GaussianProposal,
)
from iocgym.core.checks import integer
from iocgym.core.lqr import impedance_gains as _impedance_gains
from iocgym.core.rbf import RBFBasis, ViaPointConstraints, straight_line_coefficients

__all__ = ["StructuredCostIOC", "GaussianTrajectoryModel", "as_trajectories"]

LOG_2PI = float(np.log(2 * np.pi))


def as_trajectories(data: Any, dim: int | None = 2) -> tuple[np.ndarray, np.ndarray]:
    """``(states (N, T, d), phase (T,))`` from an array or an object with ``states``/``phase``.

    Raises:
        ValueError: wrong shape, fewer than 2 steps, non-finite values, or ``d != dim``.
    """
    states = getattr(data, "states", data)
    phase = getattr(data, "phase", None)
    X = np.asarray(states, dtype=np.float64)
    if X.ndim == 2:
        X = X[None]
    if X.ndim != 3 or X.shape[1] < 2:
        raise ValueError(f"trajectories must have shape (N, T, d) with T >= 2, got {X.shape}")
    if dim is not None and X.shape[2] != dim:
        raise ValueError(f"this model is defined for {dim}-D trajectories (eq. 3.12), got d={X.shape[2]}")
    if not np.all(np.isfinite(X)):
        raise ValueError("trajectories contain NaN or inf")
    phase = np.linspace(0.0, 1.0, X.shape[1]) if phase is None else np.asarray(phase, dtype=np.float64)
    if phase.shape != (X.shape[1],):
        raise ValueError(f"phase must have shape ({X.shape[1]},), got {phase.shape}")
    return X, phase


def _logmeanexp(a: np.ndarray) -> np.ndarray:
    """``log mean exp`` over the last axis (finite inputs)."""
    top = a.max(axis=-1, keepdims=True)
    return np.log(np.mean(np.exp(a - top), axis=-1)) + top[..., 0]


def _frame(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangent ``(cos a, sin a)`` and normal ``(-sin a, cos a)``, each ``(..., 2)``."""
    c, s = np.cos(angles), np.sin(angles)
    return np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)


def _compose(angles: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """``Rot(a) diag(lam) Rot(a)^T`` for ``(..., )`` angles and ``(..., 2)`` eigenvalues."""
    tan, nor = _frame(angles)
    return (lam[..., 0, None, None] * tan[..., :, None] * tan[..., None, :]
            + lam[..., 1, None, None] * nor[..., :, None] * nor[..., None, :])


class _FittedTrajectoryModel(ParamsMixin):
    """Shared evaluation of a fitted per-step Gaussian / quadratic-cost trajectory model."""

    reference_: np.ndarray
    precisions_: np.ndarray
    phase_: np.ndarray

    def _check_fitted(self) -> None:
        if not hasattr(self, "precisions_"):
            raise not_fitted(f"this {type(self).__name__} is not fitted yet; call fit first")

    def _check_X(self, X: Any) -> np.ndarray:
        self._check_fitted()
        X, _ = as_trajectories(X)
        if X.shape[1] != self.reference_.shape[0]:
            raise ValueError(f"trajectories must have T={self.reference_.shape[0]} steps, got {X.shape[1]}")
        return X

    @property
    def covariances_(self) -> np.ndarray:
        """``Lambda_t^{-1}`` ``(T, 2, 2)``: the ellipses of Fig. 3.9."""
        self._check_fitted()
        return np.linalg.inv(self.precisions_)

    def trajectory_cost(self, X: Any) -> np.ndarray:
        """``J(x, theta) = 1/2 sum_t (x_t - x^r_t)^T Lambda_t (x_t - x^r_t)`` for ``(n, T, 2)`` -> ``(n,)``."""
        X = self._check_X(X)
        delta = X - self.reference_
        return 0.5 * np.einsum("ntd,tde,nte->n", delta, self.precisions_, delta)

    def log_partition(self) -> float:
        """The exact ``log Z = sum_t [log 2 pi - 1/2 log det Lambda_t]`` of the Gaussian Boltzmann model."""
        self._check_fitted()
        _, logdet = np.linalg.slogdet(self.precisions_)
        return float(np.sum(LOG_2PI - 0.5 * logdet))

    def log_likelihood(self, X: Any) -> np.ndarray:
        """``log p(x | theta) = -J(x, theta) - log Z`` per trajectory, ``(n,)`` (eq. 3.2), exact."""
        return -self.trajectory_cost(X) - self.log_partition()

    def score(self, X: Any) -> float:
        """Mean log-likelihood per trajectory (higher is better)."""
        return float(np.mean(self.log_likelihood(X)))

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """``(n, T, 2)`` trajectories from ``p(x | theta) = prod_t N(x^r_t, Lambda_t^{-1})``."""
        self._check_fitted()
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        rng = np.random.default_rng(rng)
        chol = np.linalg.cholesky(self.covariances_)
        eps = rng.standard_normal((int(n), *self.reference_.shape))
        return self.reference_ + np.einsum("tde,nte->ntd", chol, eps)

    def impedance_gains(
        self, dt: float, R: np.ndarray | float = 1.0, velocity_precisions: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Stiffness ``K_t`` and damping ``D_t`` ``(T, 2, 2)`` of eq. 3.5 for the learned ``Lambda_t``.

        ``K_t`` uses ``Lambda_{t+1}`` as eq. 3.5 does; the last step reuses ``Lambda_T``. Units:
        ``precisions_`` are in 1 / (data unit)^2, so pass data in the units the controller uses.
        See :func:`iocgym.core.lqr.impedance_gains`.
        """
        self._check_fitted()
        L = np.concatenate([self.precisions_[1:], self.precisions_[-1:]], axis=0)
        return _impedance_gains(L, dt, R, velocity_precisions)


class StructuredCostIOC(_FittedTrajectoryModel):
    """Structured cost-to-go IOC with cross-entropy inference (Alg. 1, eq. 3.12, 3.17; thesis 3.6.1).

    Args:
        n_basis: RBFs per parameter trajectory (9 in 3.6.1); each has ``n_basis + 1`` features.
        gamma: RBF width (see :class:`iocgym.core.rbf.RBFBasis`; default: sigma = centre spacing).
        n_samples: ``N`` parameter samples per CEM iteration (15 in 3.6.1).
        n_iter: CEM iterations.
        init_var: variance of the initial reference proposal, in coordinates normalized by the
            demonstrations' half extent (0.05 in 3.6.1).
        init_var_precision: variance of the initial proposal of the log-eigenvalue coefficients.
        init_precision: initial isotropic ``lambda`` (normalized units); default ``1 / s^2`` with
            ``s^2`` the mean squared per-axis deviation of the demonstrations from the straight line.
        fix_start, fix_end: constrain the reference through the mean start / end point of the
            demonstrations (both in 3.6.1), by nullspace sampling (eq. 3.10-3.11).
        frame: ``"deterministic"`` (``omega_alpha = omega``: the axes follow the reference tangent)
            or ``"dirichlet"`` (``omega_alpha = pi_0 omega + sum_j pi_j omega_j`` with
            ``pi ~ Dir`` over the reference and the demonstrations' RBF fits ``omega_j``).
        dirichlet_concentration: the initial total concentration of the Dirichlet (its mean puts
            half the weight on ``omega``).
        eigen_param: ``"log"`` (``lambda = exp(omega_Lambda^T Phi)``, always positive; default) or
            ``"linear"`` (``lambda = omega_Lambda^T Phi`` as eq. 3.12 writes it; samples with a
            non-positive eigenvalue get an infinite cost).
        eigen_update: ``"cem"`` (default: ``omega_Lambda`` is a Gaussian factor of the CEM
            proposal, as Alg. 1) or ``"profile"`` (a deterministic conditional
            ``q(omega_Lambda | omega, omega_alpha)``: for each sampled reference the exact
            conditional maximum-likelihood log-eigenvalue coefficients, by damped Newton steps on
            the convex NLL; the CEM then searches the reference alone). An explicit extension
            of the factorized proposal of 3.5.1, not the thesis's configuration. Measured on
            demonstrations with a known Frenet covariance (``tests/test_structured_cost_ioc.py``:
            a half circle of radius 10, standard deviations 0.15 along the tangent and 0.5 along
            the normal, 30 demonstrations): ``"profile"`` gets both precisions within 25 % and
            the stiff axis on the tangent on every seed, while ``"cem"`` with these defaults leaves
            them 15-30x below the maximum-likelihood values (1-3 against 44 and 4 after 120-300
            iterations: the eigenvalue floor has decayed before the reference is accurate enough
            to reward high precisions), and which axis ends the stiffer one varies with the seed.
            On the UJI letters, whose variability is far less anisotropic, both are close in
            held-out NLL (``iocgym bench letter-encoding``).
        profile_ridge: ridge toward the initial log-eigenvalues in the ``"profile"`` update.
        partition: ``"importance"`` (Alg. 1's ``K`` perturbed trajectories from ``r``, each
            step's factor ``Z_t`` estimated from them and multiplied), ``"importance-trajectory"``
            (Alg. 1's literal estimate over whole trajectories; its variance grows exponentially
            with ``T``) or ``"exact"`` (closed-form Gaussian partition function, footnote 1).
        n_trajectories: ``K``, the perturbed trajectories per iteration (common to all samples).
        proposal_scale: ``r`` is centred at each sample's reference with covariance
            ``proposal_scale^2 Lambda_bar_t^{-1}`` of the current proposal mean's cost.
        eta, importance, cost_scaling, covariance_type, eig_floor, eig_floor_decay: passed to
            :class:`iocgym.core.cem.CrossEntropyMethod` / :class:`GaussianProposal`.
        convergence_tol: ``n_iter_converged_`` is the first iteration after which the RMS
            distance of the reference to its final value stays below this (normalized units).
        keep_history: store per-iteration references and sampled references (Fig. 3.8).
        normalize: work in coordinates centred on the demonstrations and scaled by their half
            extent (results are reported in data units either way).
        random_state: seed or ``numpy.random.Generator``.

    Attributes:
        phase_, reference_, precisions_, covariances_, frame_angles_, principal_precisions_:
            the learned cost in data units (see the module docstring).
        reference_velocity_: ``(T, 2)`` ``d x^r / d phase``.
        coef_: ``{"reference", "frame", "eigen"}`` each ``(n_basis + 1, 2)`` RBF coefficients
            in normalized units (``eigen`` for ``log lambda`` or ``lambda``).
        basis_: the :class:`RBFBasis`; ``constraints_``: the :class:`ViaPointConstraints` or None.
        offset_, scale_: the normalization ``x_norm = (x - offset_) / scale_``.
        loss_curve_: ``(n_iter_ + 1,)`` the objective of eq. 3.17 at the proposal mean per
            iteration (normalized units, as optimized); ``nll_curve_`` the exact NLL of the
            training demonstrations at the mean.
        history_: ``reference`` ``(n_iter_ + 1, T, 2)``, ``sample_references``
            ``(n_iter_, N, T, 2)`` (data units), ``cost_samples`` ``(n_iter_, N)``, ``entropy``.
        n_iter_, n_iter_converged_: iterations run; iterations to convergence.
    """

    def __init__(
        self,
        n_basis: int = 9,
        gamma: float | None = None,
        n_samples: int = 15,
        n_iter: int = 150,
        init_var: float = 0.05,
        init_var_precision: float = 0.5,
        init_precision: float | None = None,
        fix_start: bool = True,
        fix_end: bool = True,
        frame: str = "deterministic",
        dirichlet_concentration: float = 20.0,
        eigen_param: str = "log",
        eigen_update: str = "cem",
        profile_ridge: float = 1e-3,
        partition: str = "importance",
        n_trajectories: int = 200,
        proposal_scale: float = 1.5,
        eta: float = 10.0,
        importance: str = "soft",
        cost_scaling: str = "range",
        covariance_type: str = "full",
        eig_floor: float = 0.05,
        eig_floor_decay: float | None = 0.94,
        convergence_tol: float = 0.02,
        keep_history: bool = True,
        normalize: bool = True,
        random_state: np.random.Generator | int | None = None,
    ) -> None:
        self.n_basis = n_basis
        self.gamma = gamma
        self.n_samples = n_samples
        self.n_iter = n_iter
        self.init_var = init_var
        self.init_var_precision = init_var_precision
        self.init_precision = init_precision
        self.fix_start = fix_start
        self.fix_end = fix_end
        self.frame = frame
        self.dirichlet_concentration = dirichlet_concentration
        self.eigen_param = eigen_param
        self.eigen_update = eigen_update
        self.profile_ridge = profile_ridge
        self.partition = partition
        self.n_trajectories = n_trajectories
        self.proposal_scale = proposal_scale
        self.eta = eta
        self.importance = importance
        self.cost_scaling = cost_scaling
        self.covariance_type = covariance_type
        self.eig_floor = eig_floor
        self.eig_floor_decay = eig_floor_decay
        self.convergence_tol = convergence_tol
        self.keep_history = keep_history
        self.normalize = normalize
        self.random_state = random_state

    # ------------------------------------------------------------------ validation
    def _validate_params(self) -> None:
        choices = {
            "frame": ("deterministic", "dirichlet"),
            "eigen_param": ("log", "linear"),
            "eigen_update": ("cem", "profile"),
            "partition": ("importance", "importance-trajectory", "exact"),
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"unknown {name} {getattr(self, name)!r}; allowed: {allowed}")
        for name in ("init_var", "init_var_precision", "proposal_scale", "convergence_tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if self.init_precision is not None and not (np.isfinite(self.init_precision) and self.init_precision > 0):
            raise ValueError(f"init_precision must be positive, got {self.init_precision!r}")
        integer("n_trajectories", self.n_trajectories, 2)
        self._cem(None)._validate()  # eta, n_samples, n_iter, importance, cost_scaling, eig_floor(_decay): before any work
        if self.eigen_update == "profile" and self.eigen_param != "log":
            raise ValueError("eigen_update='profile' needs eigen_param='log' (the conditional problem is convex in log lambda)")
        if not (np.isfinite(self.profile_ridge) and self.profile_ridge > 0):
            raise ValueError(f"profile_ridge must be positive, got {self.profile_ridge!r}")
        if self.dirichlet_concentration <= 0:
            raise ValueError(f"dirichlet_concentration must be positive, got {self.dirichlet_concentration!r}")

    def _cem(self, rng: np.random.Generator | None) -> CrossEntropyMethod:
        return CrossEntropyMethod(
            n_samples=self.n_samples, n_iter=self.n_iter, eta=self.eta, importance=self.importance,
            cost_scaling=self.cost_scaling, eig_floor=self.eig_floor, eig_floor_decay=self.eig_floor_decay,
            random_state=rng,
        )

    # ------------------------------------------------------------------ decoding theta
    def _decode(self, values: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Reference, frame angle and eigenvalues (normalized units) from unpacked parameters."""
        n = values["reference"].shape[0]
        F = self.basis_.n_features
        W = self._reference_coef(values["reference"])  # (n, F, 2)
        Wa = values["frame"].reshape(n, F, 2)
        We = values["eigen"].reshape(n, F, 2)
        ref = np.einsum("tf,nfd->ntd", self._Phi, W)
        vel = np.einsum("tf,nfd->ntd", self._dPhi, Wa)
        angles = np.arctan2(vel[..., 1], vel[..., 0])
        raw = np.einsum("tf,nfd->ntd", self._Phi, We)
        lam = np.exp(np.clip(raw, -50.0, 50.0)) if self.eigen_param == "log" else raw
        return {"W": W, "Wa": Wa, "We": We, "reference": ref, "angles": angles, "lam": lam}

    def _profile_eigen(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """Conditional MLE of the log-eigenvalue coefficients given reference and frame (convex)."""
        n = values["reference"].shape[0]
        F = self.basis_.n_features
        W = self._reference_coef(values["reference"])
        Wa = values["frame"].reshape(n, F, 2)
        ref = np.einsum("tf,nfd->ntd", self._Phi, W)
        vel = np.einsum("tf,nfd->ntd", self._dPhi, Wa)
        tan, nor = _frame(np.arctan2(vel[..., 1], vel[..., 0]))
        delta = self._X[None] - ref[:, None]  # (n, D, T, 2)
        sq = np.stack([np.sum(np.einsum("ndtk,ntk->ndt", delta, tan) ** 2, axis=1),
                       np.sum(np.einsum("ndtk,ntk->ndt", delta, nor) ** 2, axis=1)], axis=1)  # (n, 2, T)
        D = self._X.shape[0]
        e0 = self._e_start.T[None]  # (1, 2, F)
        E = np.broadcast_to(e0, (n, 2, F)).copy()
        Phi = self._Phi
        ridge = self.profile_ridge * np.eye(F)
        for _ in range(30):
            z = E @ Phi.T  # (n, 2, T): log lambda
            w = 0.5 * np.exp(np.clip(z, -50, 50)) * sq
            grad = (w - 0.5 * D) @ Phi + self.profile_ridge * (E - e0)
            hess = np.einsum("nkt,tf,tg->nkfg", w, Phi, Phi) + ridge
            step = np.linalg.solve(hess, grad[..., None])[..., 0]
            change = np.max(np.abs(step @ Phi.T), axis=-1, keepdims=True)  # damp: |d log lambda| <= 1
            E -= step * np.minimum(1.0, 1.0 / np.maximum(change, 1e-300))
            if np.max(change) < 1e-8:
                break
        return np.swapaxes(E, 1, 2).reshape(n, F * 2)

    def _reference_coef(self, z: np.ndarray) -> np.ndarray:
        n = z.shape[0]
        if self.constraints_ is None:
            return z.reshape(n, self.basis_.n_features, 2)
        return self.constraints_.coefficients(z.reshape(n, self.constraints_.dim, 2))

    # ------------------------------------------------------------------ objective (eq. 3.17)
    def _demo_cost(self, dec: dict[str, np.ndarray], X: np.ndarray) -> np.ndarray:
        """``sum_i J(x_i, theta_n)`` for every sample ``n`` (normalized units)."""
        tan, nor = _frame(dec["angles"])  # (n, T, 2)
        delta = X[None] - dec["reference"][:, None]  # (n, D, T, 2)
        dt_ = np.einsum("ndtk,ntk->ndt", delta, tan)
        dn_ = np.einsum("ndtk,ntk->ndt", delta, nor)
        lam = dec["lam"][:, None]
        return 0.5 * np.sum(lam[..., 0] * dt_**2 + lam[..., 1] * dn_**2, axis=(1, 2))

    def _log_partition(self, dec: dict[str, np.ndarray]) -> np.ndarray:
        lam = dec["lam"]
        if self.partition == "exact":
            return np.sum(LOG_2PI - 0.5 * np.log(lam).sum(-1), axis=1)
        # Alg. 1: log Z ~= log (1/K) sum_k exp(-J(x_k, theta)) / r(x_k), x_k ~ r (common numbers).
        L = _compose(dec["angles"], lam)  # (n, T, 2, 2)
        d2 = self._r_moments  # (3, T, K): delta_1^2, 2 delta_1 delta_2, delta_2^2
        if self.partition == "importance-trajectory":
            # The literal trajectory-level estimator: three (n, T) @ (T, K) products.
            J = 0.5 * (L[:, :, 0, 0] @ d2[0] + L[:, :, 0, 1] @ d2[1] + L[:, :, 1, 1] @ d2[2])  # (n, K)
            return _logmeanexp(-J - self._r_logpdf.sum(axis=0)[None])
        # J and r both factorize over steps, so Z = prod_t Z_t: the same K samples estimate each
        # 2-D factor Z_t, which removes the exponential-in-T variance of the joint estimator.
        J = 0.5 * (L[:, :, 0, 0, None] * d2[0] + L[:, :, 0, 1, None] * d2[1] + L[:, :, 1, 1, None] * d2[2])
        return np.sum(_logmeanexp(-J - self._r_logpdf[None]), axis=1)  # J: (n, T, K)

    def _objective(self, theta: np.ndarray) -> np.ndarray:
        dec = self._decode(self._proposal.unpack(theta))
        if self.eigen_param == "linear":
            bad = np.any(dec["lam"] <= 0, axis=(1, 2))
            dec["lam"] = np.where(dec["lam"] > 0, dec["lam"], 1.0)
        else:
            bad = np.zeros(theta.shape[0], dtype=bool)
        loss = self._demo_cost(dec, self._X) + self._X.shape[0] * self._log_partition(dec)
        return np.where(bad | ~np.isfinite(loss), np.inf, loss)

    def _exact_nll(self, dec: dict[str, np.ndarray]) -> np.ndarray:
        lam = np.where(dec["lam"] > 0, dec["lam"], np.nan)
        logz = np.sum(LOG_2PI - 0.5 * np.log(lam).sum(-1), axis=1)
        return self._demo_cost(dec, self._X) + self._X.shape[0] * logz

    def _refresh_r(self, proposal: FactorizedProposal) -> None:
        """Re-draw the ``K`` perturbations of ``r`` around the current proposal mean's cost."""
        if self.partition == "exact":
            return
        dec = self._decode(proposal.unpack(proposal.mode()[None]))
        lam = np.clip(dec["lam"][0], 1e-12, None)  # (T, 2)
        tan, nor = _frame(dec["angles"][0])
        s = self.proposal_scale
        eps = self._rng.standard_normal((int(self.n_trajectories), lam.shape[0], 2))
        sd = s / np.sqrt(lam)  # (T, 2)
        delta = eps[..., 0, None] * (sd[:, 0, None] * tan) + eps[..., 1, None] * (sd[:, 1, None] * nor)  # (K, T, 2)
        d1, d2 = delta[..., 0].T, delta[..., 1].T  # (T, K)
        self._r_moments = np.ascontiguousarray(np.stack([d1**2, 2 * d1 * d2, d2**2]))
        self._r_logpdf = (-0.5 * np.sum(eps**2, axis=-1) - LOG_2PI - np.log(sd[:, 0] * sd[:, 1])).T  # (T, K)

    # ------------------------------------------------------------------ fit (Alg. 1)
    def fit(self, trajectories: Any, y: Any = None) -> "StructuredCostIOC":
        """Learn the structured cost from ``(N, T, 2)`` aligned demonstrations (or ``Trajectories``).
        A fit that raises leaves the previous fit (or the unfitted estimator) as it was."""
        with keep_previous_fit(self):
            return self._fit(trajectories)

    def _fit(self, trajectories: Any) -> "StructuredCostIOC":
        self._validate_params()
        X, phase = as_trajectories(trajectories)
        if X.shape[0] < 2:
            raise ValueError(f"need at least 2 demonstrations to learn a variability, got {X.shape[0]}")
        rng = np.random.default_rng(self.random_state)
        self._rng = rng
        if self.normalize:
            offset = X.reshape(-1, 2).mean(axis=0)
            scale = 0.5 * float(np.max(np.ptp(X.reshape(-1, 2), axis=0)))
            scale = scale if scale > 0 else 1.0
        else:
            offset, scale = np.zeros(2), 1.0
        self.offset_, self.scale_ = offset, scale
        Xn = (X - offset) / scale
        self._X = Xn
        self.phase_ = phase
        self.basis_ = RBFBasis(self.n_basis, self.gamma)
        self._Phi = self.basis_.features(phase)
        self._dPhi = self.basis_.derivative(phase)
        F = self.basis_.n_features

        start, end = Xn[:, 0].mean(axis=0), Xn[:, -1].mean(axis=0)
        via_t, via_x = [], []
        if self.fix_start:
            via_t.append(phase[0]), via_x.append(start)
        if self.fix_end:
            via_t.append(phase[-1]), via_x.append(end)
        line = straight_line_coefficients(self.basis_, start, end)
        # The straight line between the end points, expressed on the phase grid actually used.
        line = self.basis_.fit(self.basis_.evaluate(line, phase), phase)
        self.constraints_ = ViaPointConstraints.from_points(self.basis_, np.array(via_t), np.array(via_x)) if via_t else None
        z0 = (self.constraints_.coordinates(line) if self.constraints_ is not None else line).reshape(-1)

        line_traj = self.basis_.evaluate(line, phase)
        p0 = self.init_precision
        if p0 is None:
            p0 = 1.0 / max(float(np.mean((Xn - line_traj) ** 2)), 1e-12)
        e0 = np.zeros((F, 2))
        const = np.log(p0) if self.eigen_param == "log" else p0
        e0[: self.basis_.n_basis] = const  # normalized RBFs sum to one: a constant
        var_e = self.init_var_precision if self.eigen_param == "log" else self.init_var_precision * p0**2

        self._e_start = e0
        factors: list[tuple] = [("reference", GaussianProposal(z0, self.init_var, self.covariance_type))]
        if self.eigen_update == "cem":
            factors.append(("eigen", GaussianProposal(e0.reshape(-1), var_e, self.covariance_type)))
        if self.frame == "deterministic":
            factors.append(("frame", DeterministicConditional(
                lambda v: self._reference_coef(v["reference"]).reshape(v["reference"].shape[0], -1), ("reference",))))
        else:
            anchors = self.basis_.fit(Xn, phase)  # (D, F, 2) the demonstrations' own coefficients
            D = anchors.shape[0]
            mean_pi = np.concatenate([[0.5], np.full(D, 0.5 / D)])

            def mix(pi: np.ndarray, v: dict[str, np.ndarray]) -> np.ndarray:
                W = self._reference_coef(v["reference"])
                Wa = pi[:, :1, None] * W + np.einsum("nj,jfd->nfd", pi[:, 1:], anchors)
                return Wa.reshape(pi.shape[0], -1)

            factors.append(("frame", DirichletProposal(self.dirichlet_concentration * mean_pi), mix, ("reference",)))
        if self.eigen_update == "profile":
            factors.append(("eigen", DeterministicConditional(self._profile_eigen, ("reference", "frame"))))
        self._proposal = FactorizedProposal(factors)
        self._refresh_r(self._proposal)

        hist_samples: list[np.ndarray] = []

        def callback(it: int, proposal: FactorizedProposal, samples: np.ndarray, costs: np.ndarray) -> bool:
            if self.keep_history:
                dec = self._decode(proposal.unpack(samples))
                hist_samples.append(dec["reference"] * scale + offset)
            self._refresh_r(proposal)
            return False

        result = self._cem(rng).minimize(self._objective, proposal=self._proposal, callback=callback)
        means = result.history["mean"]  # (n_iter + 1, p)
        dec_all = self._decode(self._proposal.unpack(means))
        refs = dec_all["reference"]
        final = self._decode(self._proposal.unpack(result.x[None]))

        self.n_iter_ = result.n_iter
        self.loss_curve_ = result.history["cost_at_mean"]
        self.nll_curve_ = self._exact_nll(dec_all)
        rms = np.sqrt(np.mean(np.sum((refs - refs[-1]) ** 2, axis=-1), axis=-1))
        above = np.nonzero(rms > self.convergence_tol)[0]
        self.n_iter_converged_ = int(above[-1] + 1) if above.size else 0
        self.history_ = {
            "reference": refs * scale + offset,
            "cost_samples": result.history["cost_samples"],
            "entropy": result.history["entropy"],
        }
        if self.keep_history:
            self.history_["sample_references"] = np.asarray(hist_samples)
        self.coef_ = {"reference": final["W"][0], "frame": final["Wa"][0], "eigen": final["We"][0]}
        lam = np.clip(final["lam"][0], 1e-300, None)
        self.frame_angles_ = final["angles"][0]
        self.principal_precisions_ = lam / scale**2
        self.precisions_ = _compose(self.frame_angles_, self.principal_precisions_)
        self.reference_ = final["reference"][0] * scale + offset
        self.reference_velocity_ = np.einsum("tf,fd->td", self._dPhi, final["W"][0]) * scale
        for name in ("_X", "_Phi", "_dPhi", "_r_moments", "_r_logpdf", "_rng", "_proposal", "_e_start"):
            self.__dict__.pop(name, None)  # working state of the fit (the proposal holds closures)
        return self


class GaussianTrajectoryModel(_FittedTrajectoryModel):
    """The unstructured alternative of 3.3: a per-step Gaussian trajectory distribution.

    With a uniform prior and no coupling between the reference and the weight matrices, the
    maximum-likelihood quadratic cost is ``x^r_t = mean_i x_t^i`` and ``Lambda_t = Sigma_t^{-1}``
    with ``Sigma_t`` the per-step sample covariance (the "stiffness inversely proportional to the
    trajectory covariance" heuristic). ``reg_covar`` (relative to the squared half extent of the
    demonstrations) is added to each ``Sigma_t``, as scikit-learn's GaussianMixture does, so
    steps where the demonstrations coincide (the aligned end point) stay invertible.

    Args:
        reg_covar: added to the diagonal of each ``Sigma_t``, in normalized units.
        smoothing_basis: if an int ``M``, the mean and the entries of ``Sigma_t`` are smoothed
            by an ``M``-RBF least-squares fit over the phase (eq. 3.9; negative eigenvalues of the
            smoothed covariances are clipped to zero before ``reg_covar`` is added); ``None``
            keeps the raw per-step statistics.

    Attributes:
        phase_, reference_, precisions_, covariances_, principal_precisions_ (ascending),
        frame_angles_ (angle of the eigenvector of the smallest precision, i.e. the major axis
        of the ellipse ``Lambda_t^{-1}``).
    """

    def __init__(self, reg_covar: float = 1e-4, smoothing_basis: int | None = None) -> None:
        self.reg_covar = reg_covar
        self.smoothing_basis = smoothing_basis

    def fit(self, trajectories: Any, y: Any = None) -> "GaussianTrajectoryModel":
        """Fit ``x^r_t`` and ``Sigma_t`` to ``(N, T, 2)`` demonstrations."""
        if not (np.isfinite(self.reg_covar) and self.reg_covar >= 0):
            raise ValueError(f"reg_covar must be non-negative and finite, got {self.reg_covar!r}")
        X, phase = as_trajectories(trajectories)
        if X.shape[0] < 2:
            raise ValueError(f"need at least 2 demonstrations for a covariance, got {X.shape[0]}")
        scale = 0.5 * float(np.max(np.ptp(X.reshape(-1, 2), axis=0))) or 1.0
        mean = X.mean(axis=0)
        diff = X - mean
        cov = np.einsum("ntd,nte->tde", diff, diff) / X.shape[0]
        if self.smoothing_basis is not None:
            basis = RBFBasis(integer("smoothing_basis", self.smoothing_basis, 1))
            mean = basis.evaluate(basis.fit(mean, phase), phase)
            flat = cov.reshape(-1, 4)
            cov = basis.evaluate(basis.fit(flat, phase), phase).reshape(-1, 2, 2)
            cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
            vals, vecs = np.linalg.eigh(cov)
            cov = np.einsum("tij,tj,tkj->tik", vecs, np.clip(vals, 0.0, None), vecs)
        cov = cov + self.reg_covar * scale**2 * np.eye(2)
        try:
            prec = np.linalg.inv(cov)
        except np.linalg.LinAlgError:
            raise ValueError(
                f"a per-step covariance is singular (the demonstrations coincide there) with reg_covar={self.reg_covar!r}: "
                "use reg_covar > 0"
            ) from None
        self.scale_ = scale
        self.phase_ = phase
        self.reference_ = mean
        self.precisions_ = 0.5 * (prec + np.swapaxes(prec, 1, 2))
        vals, vecs = np.linalg.eigh(self.precisions_)
        self.principal_precisions_ = vals
        self.frame_angles_ = np.arctan2(vecs[:, 1, 0], vecs[:, 0, 0])
        return self
