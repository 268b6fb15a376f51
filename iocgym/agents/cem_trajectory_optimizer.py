"""Model-free trajectory optimization by the cross-entropy method (thesis Alg. 2, 3.5.2).

Decodes a learned (or any) cost over task-space trajectories into an actuated trajectory:
every DOF follows an RBF trajectory ``y_t = omega_y^T Psi(t)`` (eq. 3.9), the task state is
measured through a state map ``x_t = kappa(y_t)`` (forward kinematics of an arm, the virtual
pen frame of a hand, ... — only evaluated, never differentiated), and the coefficients are
optimized by the cross-entropy method with soft elite importance (eq. 3.15-3.16). Samples are
drawn in the nullspace of the start (and optionally end) configuration constraint
(eq. 3.10-3.11), so every rollout starts exactly at the given configuration.

Used for the Allegro pen writing (3.6.2), the KUKA writing and the chapter 5 posterior
trajectory optimization.

Convergence: with ``N`` samples in ``p > N`` dimensions (the Allegro "e": 15 samples, 108
coordinates) the refitted covariance has rank ``< N``, so after the first iterations most of its
eigenvalues sit on the floor and the search behaves like an isotropic random search whose step is
the floor. On an ill-conditioned cost the tail is then as slow as the floor schedule allows: a
faster decay converges earlier but stalls higher. docs/allegro-decoding/convergence.md measures
this and the variants that were tried (smoothing, elite sets, diagonal and whitened bases,
success-adapted floors, mirrored samples); none of them reliably beats the defaults used there.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from iocgym.core.cem import CEMResult, CrossEntropyMethod, GaussianProposal
from iocgym.core.rbf import RBFBasis, ViaPointConstraints, as_phase, straight_line_coefficients

__all__ = ["CEMTrajectoryOptimizer"]


class CEMTrajectoryOptimizer:
    """Cross-entropy decoding of a trajectory cost through a state map ``kappa`` (Alg. 2).

    Args:
        n_basis: RBFs ``Psi`` per DOF (plus the linear feature).
        gamma: RBF width (default: sigma = centre spacing; see :class:`iocgym.core.rbf.RBFBasis`).
        n_samples: ``N`` rollouts per iteration (15 in 3.6.2).
        n_iter: iterations (the Allegro "e" of Fig. 3.12 runs 1000).
        init_var: initial variance of the coefficients (scalar or one per DOF), in the units of
            ``y`` squared.
        eta, importance, cost_scaling, eig_floor, eig_floor_decay, eig_floor_min, eig_ceiling,
        smoothing: see :class:`iocgym.core.cem.CrossEntropyMethod`. The floor is relative to
            ``init_var`` (``floor = eig_floor * mean(init_var)``), so it is scale-free. With
            ``N`` samples in more than ``N`` dimensions the weighted covariance of eq. 3.16 is
            rank-deficient, so the floor is what keeps every direction explored. The default
            (1e-3, decaying by 0.97 per iteration) is kept for the callers tuned on it; on the
            tests' 2-link-arm and via-point problems ``eig_floor=0.1`` ends ~1.5x and ~15x closer to the
            optimum in the same budget.
        covariance_type: ``"full"`` or ``"diag"`` (the proposal over the stacked coefficients).
        fix_start: keep ``y_0 = start`` exactly (nullspace sampling); default True.
        fix_end: keep ``y_T = end`` exactly as well.
        record_samples: keep every sampled coefficient set in ``result_.history``.
        random_state: seed or ``numpy.random.Generator``.

    Attributes (after :meth:`optimize`):
        phase_: ``(T,)``; basis_: the RBF basis; constraints_: the via points or None.
        coef_: ``(n_basis + 1, n_dof)`` coefficients of the final proposal mean.
        trajectory_: ``(T, n_dof)`` the optimized actuated trajectory ``{y_t}``.
        task_trajectory_: ``(T, dx)`` ``kappa(y_t)``.
        cost_: the cost of ``trajectory_``.
        history_: ``cost_samples`` ``(n_iter_, N)`` (the rollouts' costs, Fig. 3.12),
            ``cost_mean`` (importance-weighted), ``cost_min``, ``cost_at_mean``
            ``(n_iter_ + 1,)``, ``entropy``.
        n_iter_: iterations run; result_: the :class:`iocgym.core.cem.CEMResult`.
    """

    def __init__(
        self,
        n_basis: int = 9,
        gamma: float | None = None,
        n_samples: int = 15,
        n_iter: int = 200,
        init_var: float | np.ndarray = 0.05,
        eta: float = 10.0,
        importance: str = "soft",
        cost_scaling: str = "range",
        covariance_type: str = "full",
        eig_floor: float = 1e-3,
        eig_floor_decay: float | None = 0.97,
        eig_floor_min: float = 1e-8,
        eig_ceiling: float | None = None,
        smoothing: float = 0.0,
        fix_start: bool = True,
        fix_end: bool = False,
        record_samples: bool = False,
        random_state: np.random.Generator | int | None = None,
    ) -> None:
        self.n_basis = n_basis
        self.gamma = gamma
        self.n_samples = n_samples
        self.n_iter = n_iter
        self.init_var = init_var
        self.eta = eta
        self.importance = importance
        self.cost_scaling = cost_scaling
        self.covariance_type = covariance_type
        self.eig_floor = eig_floor
        self.eig_floor_decay = eig_floor_decay
        self.eig_floor_min = eig_floor_min
        self.eig_ceiling = eig_ceiling
        self.smoothing = smoothing
        self.fix_start = fix_start
        self.fix_end = fix_end
        self.record_samples = record_samples
        self.random_state = random_state

    def rollout(self, coef: np.ndarray, kappa: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Actuated ``(..., T, n_dof)`` and task ``(..., T, dx)`` trajectories of coefficients ``(..., F, n_dof)``."""
        if not hasattr(self, "basis_"):
            raise ValueError("call optimize first (the basis and phase are set there)")
        Y = self.basis_.evaluate(coef, self.phase_)
        return Y, self._apply_kappa(Y, kappa)

    @staticmethod
    def _apply_kappa(Y: np.ndarray, kappa: Callable[[np.ndarray], np.ndarray] | None) -> np.ndarray:
        if kappa is None:
            return Y
        flat = Y.reshape(-1, Y.shape[-1])
        X = np.asarray(kappa(flat), dtype=np.float64)
        if X.ndim != 2 or X.shape[0] != flat.shape[0]:
            raise ValueError(
                f"kappa must map (m, n_dof) configurations to (m, dx) task states; got {X.shape} for {flat.shape}"
            )
        return X.reshape(*Y.shape[:-1], X.shape[1])

    def optimize(
        self,
        cost: Callable[[np.ndarray], np.ndarray],
        start: np.ndarray,
        end: np.ndarray | None = None,
        kappa: Callable[[np.ndarray], np.ndarray] | None = None,
        init: np.ndarray | None = None,
        horizon: int | np.ndarray = 100,
        joint_cost: Callable[[np.ndarray], np.ndarray] | None = None,
        callback: Callable[[int, GaussianProposal, np.ndarray, np.ndarray], bool | None] | None = None,
    ) -> "CEMTrajectoryOptimizer":
        """Run Alg. 2 and return ``self``.

        Args:
            cost: ``C``: task trajectories ``(n, T, dx) -> (n,)`` total costs
                (``sum_t C(x_t, t)``); return ``inf`` for infeasible rollouts.
            start: ``(n_dof,)`` the start configuration ``y_0`` (fixed if ``fix_start``).
            end: ``(n_dof,)`` the end configuration: fixed if ``fix_end``, and the end of the
                straight-line initialization otherwise (default ``start``: a constant).
            kappa: the state map ``x = kappa(y)``, called on ``(m, n_dof)`` arrays and returning
                ``(m, dx)``; default identity.
            init: ``(T, n_dof)`` initial trajectory (least-squares fitted to the basis, then
                projected onto the constraints) instead of the straight line.
            horizon: ``T`` or a phase array in ``[0, 1]``.
            joint_cost: optional extra cost on actuated trajectories ``(n, T, n_dof) -> (n,)``
                (joint limits, effort).
            callback: passed to :meth:`iocgym.core.cem.CrossEntropyMethod.minimize`.
        """
        start = np.asarray(start, dtype=np.float64).reshape(-1)
        if start.size == 0 or not np.all(np.isfinite(start)):
            raise ValueError("start must be a non-empty finite configuration vector")
        n_dof = start.size
        end_ = start if end is None else np.asarray(end, dtype=np.float64).reshape(-1)
        if end_.shape != start.shape or not np.all(np.isfinite(end_)):
            raise ValueError(f"end must be a finite vector of {n_dof} values like start")
        if self.fix_end and end is None:
            raise ValueError("fix_end=True needs an end configuration")
        if not callable(cost):
            raise ValueError("cost must be callable: (n, T, dx) -> (n,)")
        var = np.broadcast_to(np.asarray(self.init_var, dtype=np.float64), (n_dof,)).copy() \
            if np.ndim(self.init_var) <= 1 and np.size(self.init_var) in (1, n_dof) else None
        if var is None or np.any(var <= 0) or not np.all(np.isfinite(var)):
            raise ValueError(f"init_var must be a positive scalar or {n_dof} positive values, got {self.init_var!r}")

        phase = as_phase(horizon)
        basis = RBFBasis(self.n_basis, self.gamma)
        F = basis.n_features
        if init is not None:
            init = np.asarray(init, dtype=np.float64)
            if init.shape != (phase.size, n_dof) or not np.all(np.isfinite(init)):
                raise ValueError(f"init must be a finite ({phase.size}, {n_dof}) trajectory, got {init.shape}")
            coef0 = basis.fit(init, phase)
        else:
            coef0 = straight_line_coefficients(basis, start, end_)
        via_t, via_x = [], []
        if self.fix_start:
            via_t.append(phase[0]), via_x.append(start)
        if self.fix_end:
            via_t.append(phase[-1]), via_x.append(end_)
        cons = ViaPointConstraints.from_points(basis, np.array(via_t), np.array(via_x)) if via_t else None
        k = cons.dim if cons is not None else F
        z0 = cons.coordinates(coef0) if cons is not None else coef0  # (k, n_dof)
        cov0 = np.tile(var, k)  # row-major (k, n_dof) flattening: DOF-specific variances
        self.phase_, self.basis_, self.constraints_ = phase, basis, cons

        def to_coef(theta: np.ndarray) -> np.ndarray:
            z = theta.reshape(theta.shape[0], k, n_dof)
            return cons.coefficients(z) if cons is not None else z

        def objective(theta: np.ndarray) -> np.ndarray:
            Y = basis.evaluate(to_coef(theta), phase)
            X = self._apply_kappa(Y, kappa)
            c = np.asarray(cost(X), dtype=np.float64).reshape(-1)
            if c.shape != (theta.shape[0],):
                raise ValueError(f"cost must return one value per trajectory ({theta.shape[0]}), got {c.shape}")
            if joint_cost is not None:
                c = c + np.asarray(joint_cost(Y), dtype=np.float64).reshape(-1)
            return np.where(np.isnan(c), np.inf, c)

        floor_scale = float(np.mean(var))
        cem = CrossEntropyMethod(
            n_samples=self.n_samples, n_iter=self.n_iter, eta=self.eta, importance=self.importance,
            cost_scaling=self.cost_scaling, eig_floor=self.eig_floor * floor_scale,
            eig_floor_decay=self.eig_floor_decay, eig_floor_min=self.eig_floor_min * floor_scale,
            eig_ceiling=None if self.eig_ceiling is None else self.eig_ceiling * floor_scale,
            smoothing=self.smoothing, record_samples=self.record_samples, random_state=self.random_state,
        )
        proposal = GaussianProposal(z0.reshape(-1), cov0, self.covariance_type)
        result: CEMResult = cem.minimize(objective, proposal=proposal, callback=callback)
        self.result_ = result
        self.n_iter_ = result.n_iter
        self.coef_ = to_coef(result.x[None])[0]
        self.trajectory_ = basis.evaluate(self.coef_, phase)
        self.task_trajectory_ = self._apply_kappa(self.trajectory_[None], kappa)[0]
        self.cost_ = float(result.fun)
        self.history_ = {key: result.history[key] for key in ("cost_samples", "cost_mean", "cost_min",
                                                               "cost_at_mean", "entropy")}
        return self
