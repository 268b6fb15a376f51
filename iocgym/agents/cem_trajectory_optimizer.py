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
The preconditioned variant below ends 50-90x lower on that problem (within 2x of the least-squares optimum),
but it too is still descending at iteration 300. Restricted to the metric's stiff directions
(``preconditioner_rank``) it converges there within ~240 iterations, to the best decode in that
24-dimensional subspace (6-13x below the plain decoder's final cost, ~8x above the full optimum).

Preconditioned variant (opt-in, ``preconditioner="gauss-newton"`` or a given metric): not the
thesis's plain Alg. 2 but Alg. 2 run in whitened coordinates. With a metric ``M = L L^T`` (by
default the Gauss-Newton matrix ``2 J^T J`` of the cost's residuals at the start, ``J`` their
finite-difference Jacobian through kappa — evaluations only — plus the plain search's prior
precision ``damping / init_var``) the coefficients are ``theta = theta_c + L^{-T} u`` and the CEM
(the same sampling, eq. 3.15 weights, eq. 3.16 refit and eigenvalue floor) runs on ``u`` from an
isotropic initial covariance scaled to the start's cost. The floor is then isotropic in the metric in which the cost is well conditioned
instead of in the raw coefficients. Optionally the metric is re-estimated at the proposal mean every
``preconditioner_refresh`` iterations (the proposal is carried over exactly) with the damping
shrunk each time (Levenberg-Marquardt style). The extra rollouts the metric costs (``p + 1`` per
Jacobian, through kappa and the residuals only) are counted in ``n_preconditioner_evals_``.
"""

from __future__ import annotations

from numbers import Real
from typing import Any, Callable

import numpy as np

from iocgym.agents._params import ParamsMixin, not_fitted
from iocgym.core.cem import CEMResult, CrossEntropyMethod, GaussianProposal, check_symmetric_psd
from iocgym.core.rbf import RBFBasis, ViaPointConstraints, as_phase, straight_line_coefficients

PRECONDITIONERS = ("gauss-newton",)

__all__ = ["CEMTrajectoryOptimizer", "check_preconditioner_rank", "rewhiten"]


def check_preconditioner_rank(rank: Any, name: str = "preconditioner_rank", allow_none: bool = True) -> None:
    """Raise a ValueError unless ``rank`` is a positive integer, a float tolerance in (0, 1) or (if allowed) None."""
    is_int = isinstance(rank, (int, np.integer)) and not isinstance(rank, bool)
    is_float = isinstance(rank, (float, np.floating))
    if not ((rank is None and allow_none) or (is_int and rank >= 1) or (is_float and 0 < rank < 1)):
        allowed = "None, a positive integer or a float tolerance in (0, 1)" if allow_none else \
            "a positive integer (dimensions) or a float tolerance in (0, 1)"
        raise ValueError(f"{name} must be {allowed}, got {rank!r}")


def _is_real(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, (bool, np.bool_)) and bool(np.isfinite(value))


def _check_positive(name: str, value: Any) -> None:
    if not (_is_real(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def check_gauss_newton_settings(damping: Any, refresh: Any, damping_shrink: Any, damping_min: Any,
                                prefix: str = "preconditioner_") -> None:
    """Raise a ValueError unless the Gauss-Newton preconditioner's settings are valid: ``damping`` a
    positive finite number, ``refresh`` None, a positive integer period or a list of positive
    iteration numbers, ``damping_shrink`` in (0, 1], ``damping_min`` a non-negative finite number.
    The messages name each setting as ``prefix + "damping"`` and so on (a benchmark passes its own
    option prefix, to check them even when the preconditioner is off)."""
    _check_positive(f"{prefix}damping", damping)
    if refresh is not None:
        try:
            ks = np.atleast_1d(np.asarray(refresh, dtype=np.float64))
        except (TypeError, ValueError):
            ks = np.array([np.nan])
        if isinstance(refresh, (bool, np.bool_)) or ks.ndim != 1 or ks.size == 0 or not np.all(np.isfinite(ks)) \
                or np.any(ks != np.round(ks)) or np.any(ks < 1):
            raise ValueError(f"{prefix}refresh must be None, a positive integer period or a list of "
                             f"positive iteration numbers, got {refresh!r}")
    if not (_is_real(damping_shrink) and 0 < damping_shrink <= 1):
        raise ValueError(f"{prefix}damping_shrink must be in (0, 1], got {damping_shrink!r}")
    if not (_is_real(damping_min) and damping_min >= 0):
        raise ValueError(f"{prefix}damping_min must be a non-negative finite number, got {damping_min!r}")


def rewhiten(
    mean: np.ndarray, cov: np.ndarray, centre: np.ndarray, W: np.ndarray, new_centre: np.ndarray, new_L: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The same Gaussian in new whitened coordinates.

    ``theta = centre + W u`` with ``u ~ N(mean, cov)`` is, in ``u' = L'^T (theta - centre')``,
    ``N(L'^T (centre + W mean - centre'), L'^T W cov W^T L')``. Returns ``(mean', cov')``.
    """
    mean_theta = centre + W @ mean
    A = new_L.T @ W
    cov_new = A @ cov @ A.T
    return new_L.T @ (mean_theta - new_centre), 0.5 * (cov_new + cov_new.T)


class CEMTrajectoryOptimizer(ParamsMixin):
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
        preconditioner: ``None`` (default: the plain Alg. 2), ``"gauss-newton"`` (the metric
            ``2 J^T J`` of the ``residuals`` passed to :meth:`optimize`, by forward differences
            through kappa at the start, ``p + 1`` rollouts for ``p`` coordinates) or a
            symmetric positive semi-definite ``(p, p)`` metric over the stacked nullspace
            coordinates (row-major ``(k, n_dof)``). The sampling metric is
            ``M = G + damping * diag(1 / init_var)`` and the CEM runs in ``u = L^T (theta -
            theta_c)``, ``M = L L^T``, from the isotropic covariance ``s0 I``, ``s0 =
            preconditioner_scale * 2 J(theta_0) / d`` with ``d`` the searched dimensions (samples
            then raise the quadratic model's cost by about the start's cost; with ``s0 = 1`` the
            initial proposal would be the Laplace posterior of the plain prior ``N(theta_0,
            init_var)``), and ``eig_floor`` is relative to ``s0``.
        preconditioner_damping: the ``damping`` above (``> 0``): multiplies the plain search's
            prior precision ``1 / init_var``; directions the metric does not see keep the plain
            variance ``init_var / damping``.
        preconditioner_refresh: re-estimate the Gauss-Newton metric at the proposal mean every
            this many iterations, or after the listed iterations (e.g. ``[50, 100, 150]``;
            ``None``: keep the first); the proposal's distribution is carried over exactly into
            the new coordinates (:func:`rewhiten`).
        preconditioner_damping_shrink: factor in ``(0, 1]`` applied to the damping at each
            refresh (Levenberg-Marquardt style: the prior precision hides the directions the
            start's metric does not see; as the metric is re-estimated closer to the optimum,
            less damping lets the search whiten the softer directions too).
        preconditioner_damping_min: the shrinking damping stops here (``>= 0``). Without it the
            directions no residual constrains get the variance ``floor * init_var / damping``,
            which grows without bound as the damping shrinks.
        preconditioner_scale: the factor of ``s0`` above (``> 0``).
        preconditioner_step: forward-difference step of the Gauss-Newton Jacobian, in
            coefficient units.
        preconditioner_rank: ``None`` (default: whiten all ``p`` coordinates), an integer
            ``d < p`` or a float ``tol`` in ``(0, 1)`` (like scikit-learn PCA's ``n_components``:
            ``d`` is the number of eigenvalues of the Gauss-Newton part ``G`` (or of the given
            metric) above ``tol`` times the largest, counted at the start). Subspace search:
            the CEM then runs in ``d`` dimensions, ``theta = theta_c + V_d Lambda_d^{-1/2} u``
            with ``V_d, Lambda_d`` the top-``d`` eigenpairs of ``M`` (the directions the cost
            sees most); the other ``p - d`` directions stay at the centre (until a refresh
            re-estimates the top-``d`` directions there). ``s0`` is then ``2 J(theta_0) / d``.
            On the Allegro "e" the residuals' ``G`` has 24 eigenvalues from 3e5 down to 22 and
            then a cliff to 0.36 (the smoothness term alone): with ``tol`` in ``[1.1e-6,
            6.6e-5]`` the search keeps those 24 and converges within ~250 iterations to the
            best decode in that subspace, 6-13x below the plain decoder's 1000-iteration cost but
            ~8x above the least-squares optimum (docs/allegro-decoding/convergence.md).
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
        n_iter_: iterations run; result_: the :class:`iocgym.core.cem.CEMResult` (with a
            preconditioner its proposal and ``mean`` history are in the whitened coordinates).
        metric_: ``(p, p)`` the last sampling metric ``M`` (None without a preconditioner).
        whitening_: ``(p, p)`` ``L^{-T}`` of the last metric (``(p, d)`` with
            ``preconditioner_rank=d``) and ``whitening_centre_`` ``(p,)`` ``theta_c``:
            ``theta = theta_c + u @ whitening_.T``.
        sampling_covariance_: ``(p, p)`` the final proposal's covariance in the nullspace
            coordinates (``L^{-T} Sigma_u L^{-1}`` when preconditioned).
        n_preconditioner_evals_: rollouts spent on the metric (0 without a preconditioner);
            divide by ``n_samples + 1`` for the equivalent number of CEM iterations.
        preconditioner_refreshes_: the iterations after which the metric was re-estimated.
        preconditioner_rank_: the searched dimension ``d`` (``p`` without ``preconditioner_rank``).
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
        preconditioner: str | np.ndarray | None = None,
        preconditioner_damping: float = 1.0,
        preconditioner_refresh: int | list[int] | tuple[int, ...] | None = None,
        preconditioner_damping_shrink: float = 1.0,
        preconditioner_damping_min: float = 0.0,
        preconditioner_scale: float = 1.0,
        preconditioner_step: float = 1e-6,
        preconditioner_rank: int | float | None = None,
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
        self.preconditioner = preconditioner
        self.preconditioner_damping = preconditioner_damping
        self.preconditioner_refresh = preconditioner_refresh
        self.preconditioner_damping_shrink = preconditioner_damping_shrink
        self.preconditioner_damping_min = preconditioner_damping_min
        self.preconditioner_scale = preconditioner_scale
        self.preconditioner_step = preconditioner_step
        self.preconditioner_rank = preconditioner_rank
        self.random_state = random_state

    def rollout(self, coef: np.ndarray, kappa: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Actuated ``(..., T, n_dof)`` and task ``(..., T, dx)`` trajectories of coefficients ``(..., F, n_dof)``."""
        if not hasattr(self, "basis_"):
            raise not_fitted("call optimize first (the basis and phase are set there)")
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
        residuals: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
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
            callback: passed to :meth:`iocgym.core.cem.CrossEntropyMethod.minimize` (with a
                preconditioner it sees the proposal in the whitened coordinates).
            residuals: for ``preconditioner="gauss-newton"``: ``(X, Y) -> (n, m)`` residual
                vectors of task ``(n, T, dx)`` and actuated ``(n, T, n_dof)`` trajectories with
                ``cost(X) + joint_cost(Y) = sum r^2`` (up to a constant); only evaluated.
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
        self._check_preconditioner(residuals)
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

        self.metric_ = self.whitening_ = None
        self.n_preconditioner_evals_ = 0
        self.preconditioner_refreshes_: list[int] = []
        theta0 = z0.reshape(-1)
        if self.preconditioner is None:
            floor_scale = float(np.mean(var))
            self.preconditioner_rank_ = theta0.size
            proposal = GaussianProposal(theta0, cov0, self.covariance_type)
            run_objective, run_callback = objective, callback
        else:
            prior = 1.0 / cov0
            p = theta0.size
            rank_spec = self.preconditioner_rank
            if isinstance(rank_spec, (int, np.integer)) and rank_spec > p:
                raise ValueError(f"preconditioner_rank must be at most the {p} searched coordinates, got {rank_spec}")
            rank: int | None = int(rank_spec) if isinstance(rank_spec, (int, np.integer)) else None
            state: dict[str, Any] = {"damping": float(self.preconditioner_damping), "refreshed": []}

            def metric(theta_c: np.ndarray) -> np.ndarray:
                if isinstance(self.preconditioner, str):
                    G = self._gauss_newton(theta_c, to_coef, kappa, residuals, phase)
                else:
                    G = self._given_metric(p)
                return G + np.diag(state["damping"] * prior)

            def set_metric(theta_c: np.ndarray) -> None:
                nonlocal rank
                M = metric(theta_c)
                M_sym = 0.5 * (M + M.T)
                if rank is None and isinstance(rank_spec, (float, np.floating)):  # counted once, on the start's G
                    g = np.linalg.eigvalsh(M_sym - np.diag(state["damping"] * prior))
                    rank = max(1, int(np.sum(g > rank_spec * g.max())))
                if rank is None:
                    L = np.linalg.cholesky(M_sym)
                    W = np.linalg.inv(L).T
                else:  # the top-d eigendirections: L = V_d Lambda_d^{1/2} (p, d), W = V_d Lambda_d^{-1/2}
                    lam, V = np.linalg.eigh(M_sym)
                    lam, V = lam[::-1][:rank], V[:, ::-1][:, :rank]
                    L, W = V * np.sqrt(lam), V / np.sqrt(lam)
                state["centre"], state["W"], state["L"], state["M"] = theta_c, W, L, M

            set_metric(theta0)
            d = p if rank is None else rank
            self.preconditioner_rank_ = d
            # initial whitened variance: samples raise the quadratic model's cost by about the
            # start's cost (p * s0 / 2 = J0), so the search scale follows the problem's
            j0 = float(objective(theta0[None])[0])
            self.n_preconditioner_evals_ += 1
            floor_scale = float(self.preconditioner_scale) * (2.0 * j0 / d if np.isfinite(j0) and j0 > 0 else 1.0)
            proposal = GaussianProposal(np.zeros(d), np.full(d, floor_scale), self.covariance_type)

            def run_objective(U: np.ndarray) -> np.ndarray:
                return objective(state["centre"] + U @ state["W"].T)

            refresh_at = self._refresh_iterations()

            def run_callback(it: int, prop: GaussianProposal, samples: np.ndarray, costs: np.ndarray) -> bool | None:
                stop = callback(it, prop, samples, costs) if callback is not None else None
                if (it + 1) in refresh_at and it + 1 < self.n_iter and not stop:
                    state["damping"] = max(state["damping"] * self.preconditioner_damping_shrink,
                                           float(self.preconditioner_damping_min))
                    state["refreshed"].append(it + 1)
                    W_old, c_old = state["W"], state["centre"]
                    set_metric(c_old + W_old @ prop.mean)  # re-estimated at the proposal mean
                    mean_u, cov_u = rewhiten(prop.mean, prop.cov, c_old, W_old, state["centre"], state["L"])
                    prop.mean = mean_u
                    prop.cov = np.diag(np.diag(cov_u)) if prop.covariance_type == "diag" else cov_u
                return stop

        cem = CrossEntropyMethod(
            n_samples=self.n_samples, n_iter=self.n_iter, eta=self.eta, importance=self.importance,
            cost_scaling=self.cost_scaling, eig_floor=self.eig_floor * floor_scale,
            eig_floor_decay=self.eig_floor_decay, eig_floor_min=self.eig_floor_min * floor_scale,
            eig_ceiling=None if self.eig_ceiling is None else self.eig_ceiling * floor_scale,
            smoothing=self.smoothing, record_samples=self.record_samples, random_state=self.random_state,
        )
        result: CEMResult = cem.minimize(run_objective, proposal=proposal, callback=run_callback)
        self.result_ = result
        self.n_iter_ = result.n_iter
        if self.preconditioner is None:
            theta = result.x
            self.sampling_covariance_ = result.proposal.cov.copy()
        else:
            W = state["W"]
            theta = state["centre"] + W @ result.x
            self.metric_, self.whitening_, self.whitening_centre_ = state["M"], W, state["centre"]
            self.preconditioner_refreshes_ = list(state["refreshed"])
            self.sampling_covariance_ = W @ result.proposal.cov @ W.T
        self.coef_ = to_coef(theta[None])[0]
        self.trajectory_ = basis.evaluate(self.coef_, phase)
        self.task_trajectory_ = self._apply_kappa(self.trajectory_[None], kappa)[0]
        self.cost_ = float(result.fun)
        self.history_ = {key: result.history[key] for key in ("cost_samples", "cost_mean", "cost_min",
                                                               "cost_at_mean", "entropy")}
        return self

    def _refresh_iterations(self) -> set[int]:
        K = self.preconditioner_refresh
        if K is None:
            return set()
        if np.ndim(K) == 0:
            return set(range(int(K), int(self.n_iter), int(K)))
        return {int(k) for k in K}

    def _check_preconditioner(self, residuals: Callable | None) -> None:
        pre = self.preconditioner
        if pre is None:
            if self.preconditioner_rank is not None:
                raise ValueError("preconditioner_rank needs a preconditioner ('gauss-newton' or a metric)")
            return
        if isinstance(pre, str):
            if pre not in PRECONDITIONERS:
                raise ValueError(f"unknown preconditioner {pre!r}; allowed: None, {PRECONDITIONERS} or a (p, p) metric")
            if not callable(residuals):
                raise ValueError("preconditioner='gauss-newton' needs residuals=(X, Y) -> (n, m) in optimize")
        elif self.preconditioner_refresh is not None:
            raise ValueError("preconditioner_refresh needs preconditioner='gauss-newton' (a given metric is fixed)")
        check_preconditioner_rank(self.preconditioner_rank)
        for name in ("preconditioner_scale", "preconditioner_step"):
            _check_positive(name, getattr(self, name))
        check_gauss_newton_settings(self.preconditioner_damping, self.preconditioner_refresh,
                                    self.preconditioner_damping_shrink, self.preconditioner_damping_min)

    def _given_metric(self, p: int) -> np.ndarray:
        G = np.asarray(self.preconditioner, dtype=np.float64)
        check_symmetric_psd(G, p, "a preconditioner metric", tol=1e-10)
        return 0.5 * (G + G.T)

    def _gauss_newton(self, theta: np.ndarray, to_coef: Callable, kappa: Callable | None,
                      residuals: Callable, phase: np.ndarray) -> np.ndarray:
        """``2 J^T J`` of the residuals at ``theta`` by forward differences (``p + 1`` rollouts)."""
        h = float(self.preconditioner_step)
        T = np.vstack([theta[None], theta + h * np.eye(theta.size)])
        Y = self.basis_.evaluate(to_coef(T), phase)
        R = np.asarray(residuals(self._apply_kappa(Y, kappa), Y), dtype=np.float64)
        if R.ndim != 2 or R.shape[0] != T.shape[0] or not np.all(np.isfinite(R)):
            raise ValueError(f"residuals must return finite (n, m) vectors, one row per trajectory; got {R.shape}")
        self.n_preconditioner_evals_ += T.shape[0]
        J = (R[1:] - R[0]).T / h
        return 2.0 * J.T @ J
