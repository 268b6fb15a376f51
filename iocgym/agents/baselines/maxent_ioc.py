"""Continuous MaxEnt IOC with the Laplace approximation (Levine & Koltun, ICML 2012, "CIOC").

The thesis's "MaxEnt+Laplacian (126)" baseline of section 4.7.1 (Fig. 4.9a/b, 4.10, 4.13).
A demonstration is a state sequence ``x_0 .. x_h`` of the control-affine system of eq. 4.1,
``x_{t+1} = f(x_t) + B u_t``; its actions are recovered as ``u_t = B^+ (x_{t+1} - f(x_t))``
(least squares; with ``periods`` the difference of wrapped coordinates is taken modulo the
period). Its total reward as a function of the actions is

    r(u) = - sum_{t=1..h} c_theta(x_t) - theta_u sum_{t=0..h-1} 1/2 u_t^T R u_t,

with the state cost ``c_theta`` to learn, ``R = Sigma_0^-1`` (eq. 2.12) and a learned control
weight ``theta_u > 0`` (the ratio of state to control cost is what shapes the optimal
behaviour; the Laplace likelihood also fixes the overall scale). MaxEnt makes the demonstration
density ``p(u) = exp(r(u)) / int exp(r)``; Levine & Koltun approximate ``r`` by its second-order
expansion around the demonstration, which gives

    log p(u) ~= 1/2 g^T H^-1 g + 1/2 log|-H| - (h m / 2) log 2 pi,                     (CIOC eq. 4)

with ``g = dr/du`` and ``H = d^2 r / du^2`` chained through the dynamics Jacobians
``J = dx_{1..h} / du_{0..h-1}`` (block lower triangular, ``dx_{t+1}/du_s = A_t .. A_{s+1} B``,
``A_t = df/dx (x_t)``): ``g = g_u + J^T g_x`` and ``H = H_u + J^T H_x J``. As in the paper the
term with the second derivatives of the dynamics is dropped (exact for linear dynamics), which
makes the approximation the exact likelihood of the linearized system. Only local optimality of
the demonstrations is assumed. When ``-H`` is not positive definite at the starting point, the
paper's dummy regularizer ``H - theta_r I`` is added and ``theta_r`` is driven to zero by an
augmented Lagrangian (``theta_r`` doubled from ``reg_init`` until ``-H`` is positive definite;
penalty ``mu`` from ``mu_init``, times 10 when ``theta_r`` stalls; ``lambda <- lambda - mu
theta_r``). From the default start (no state cost, the control-only maximum-likelihood weight)
``-H`` is positive definite and the log-determinant keeps every accepted L-BFGS step feasible.

:class:`MaxEntIOC` uses a linear cost ``c_theta(x) = theta^T phi(x)`` (CIOC's "linear
variant") with the feature maps of :mod:`iocgym.agents.baselines.features`: 25 RBFs or the
quadratic features that contain the true pendulum cost (Fig. 4.9a/b). The Laplace core
(:func:`laplace_loglik`) returns the adjoints of the log-likelihood with respect to the cost's
state gradients and Hessians, so any differentiable cost model plugs in; GPIRL
(:mod:`iocgym.agents.baselines.gpirl`) reuses it.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
from scipy.optimize import minimize

from iocgym.agents._params import ParamsMixin, not_fitted
from iocgym.agents.baselines.features import FeatureMap, make_features
from iocgym.agents.protocols import PassiveDynamics

__all__ = [
    "MaxEntIOC",
    "LaplaceIOCBase",
    "Segments",
    "build_segments",
    "recover_actions",
    "laplace_loglik",
    "LaplaceTerms",
    "passive_jacobian",
    "wrap_difference",
]

_LOG_2PI = float(np.log(2.0 * np.pi))


# ----------------------------------------------------------------------------- data plumbing
def _check_periods(periods: Sequence[float | None] | None, d: int) -> np.ndarray | None:
    if periods is None:
        return None
    p = list(periods)
    if len(p) != d:
        raise ValueError(f"periods must have one entry (a period or None) per state dimension ({d}); got {periods!r}")
    out = np.array([np.nan if v is None else float(v) for v in p])
    if np.any(~np.isnan(out) & ~(out > 0)):
        raise ValueError(f"periods must be positive numbers or None; got {periods!r}")
    return out


def wrap_difference(a: np.ndarray, b: np.ndarray, periods: np.ndarray | None) -> np.ndarray:
    """``a - b``, taken in ``[-p/2, p/2)`` in the dimensions with a period ``p`` (wrapped angles)."""
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    if periods is None:
        return diff
    has = ~np.isnan(periods)
    if np.any(has):
        p = periods[has]
        diff[..., has] = np.mod(diff[..., has] + p / 2, p) - p / 2
    return diff


def _check_passive(passive: PassiveDynamics | None, d: int, who: str) -> tuple[np.ndarray, np.ndarray]:
    if passive is None:
        raise ValueError(f"{who} needs the passive dynamics (a PassiveDynamics with f, B, noise_cov)")
    B = np.asarray(passive.B, dtype=np.float64)
    if B.ndim != 2 or B.shape[0] != d:
        raise ValueError(f"passive.B must have shape ({d}, m); got {B.shape}")
    S0 = np.asarray(passive.noise_cov, dtype=np.float64)
    m = B.shape[1]
    if S0.shape != (m, m) or not np.all(np.isfinite(S0)):
        raise ValueError(f"passive.noise_cov must be a finite ({m}, {m}) matrix; got shape {S0.shape}")
    try:
        np.linalg.cholesky(0.5 * (S0 + S0.T))
    except np.linalg.LinAlgError:
        raise ValueError("passive.noise_cov must be symmetric positive definite") from None
    return B, 0.5 * (S0 + S0.T)


def _check_trajectories(trajectories: np.ndarray | None, who: str) -> np.ndarray:
    if trajectories is None:
        raise ValueError(
            f"{who} needs whole demonstrations: pass trajectories=(N, T, d) (the Laplace likelihood is a "
            "trajectory-level quantity; transitions alone do not determine it)"
        )
    Xs = np.asarray(getattr(trajectories, "states", trajectories), dtype=np.float64)
    if Xs.ndim != 3 or Xs.shape[1] < 2:
        raise ValueError(f"trajectories must have shape (N, T, d) with T >= 2; got {Xs.shape}")
    if Xs.shape[0] == 0:
        raise ValueError(f"{who} needs at least one demonstration; got 0 trajectories")
    if not np.all(np.isfinite(Xs)):
        raise ValueError("trajectories contain NaN or inf")
    return Xs


def passive_jacobian(passive: PassiveDynamics, X: np.ndarray, periods: np.ndarray | None = None, eps: float = 1e-6) -> np.ndarray:
    """``df/dx`` at ``(n, d)`` states: ``passive.f_jacobian`` if given, else central differences.

    The finite-difference fallback evaluates ``f`` once on all ``2 n d`` perturbed states and
    takes the differences modulo ``periods`` (so a wrapped ``f`` is differentiated correctly).
    """
    X = np.asarray(X, dtype=np.float64)
    n, d = X.shape
    if passive.f_jacobian is not None:
        A = np.asarray(passive.f_jacobian(X), dtype=np.float64)
        if A.shape != (n, d, d):
            raise ValueError(f"passive.f_jacobian must return shape ({n}, {d}, {d}); got {A.shape}")
        return A
    h = eps * np.maximum(1.0, np.abs(X))  # (n, d)
    E = np.eye(d)[None, :, :] * h[:, None, :]  # (n, d_pert, d)
    Xp = (X[:, None, :] + E).reshape(-1, d)
    Xm = (X[:, None, :] - E).reshape(-1, d)
    F = np.asarray(passive.f(np.concatenate([Xp, Xm])), dtype=np.float64)
    Fp, Fm = F[: n * d].reshape(n, d, d), F[n * d :].reshape(n, d, d)
    D = wrap_difference(Fp, Fm, periods)  # (n, pert, out)
    return np.transpose(D / (2.0 * h[:, :, None]), (0, 2, 1))


def recover_actions(
    states: np.ndarray, passive: PassiveDynamics, periods: np.ndarray | None = None
) -> np.ndarray:
    """``u_t = B^+ (x_{t+1} - f(x_t))`` for ``(N, T, d)`` state sequences -> ``(N, T - 1, m)``.

    The least-squares input that explains each transition under eq. 4.1; with ``periods`` the
    difference of wrapped coordinates is taken modulo the period.
    """
    N, T, d = states.shape
    X = states[:, :-1].reshape(-1, d)
    F = np.asarray(passive.f(X), dtype=np.float64)
    if F.shape != X.shape:
        raise ValueError(f"passive.f must map (n, {d}) states to (n, {d}); got {F.shape}")
    if not np.all(np.isfinite(F)):
        raise ValueError("passive.f returned NaN or inf on the demonstration states")
    delta = wrap_difference(states[:, 1:].reshape(-1, d), F, periods)
    U = delta @ np.linalg.pinv(np.asarray(passive.B, dtype=np.float64)).T
    return U.reshape(N, T - 1, -1)


@dataclass
class Segments:
    """Demonstration segments prepared for the Laplace likelihood.

    Attributes:
        X: ``(S, h, d)`` the reward-carrying states ``x_1 .. x_h`` of each segment.
        U: ``(S, h, m)`` the recovered actions ``u_0 .. u_{h-1}``.
        J: ``(S, h d, h m)`` the Jacobians ``d x_{1..h} / d u_{0..h-1}`` (block lower triangular).
    """

    X: np.ndarray
    U: np.ndarray
    J: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int, int]:
        S, h, d = self.X.shape
        return S, h, d, self.U.shape[2]


def build_segments(
    states: np.ndarray,
    passive: PassiveDynamics,
    segment_length: int | None = None,
    max_segments: int | None = None,
    rng: np.random.Generator | None = None,
    periods: np.ndarray | None = None,
) -> Segments:
    """Cut ``(N, T, d)`` demonstrations into segments of ``segment_length`` actions (all of
    ``T - 1`` when ``None``; a remainder shorter than that is dropped), optionally keep a random
    subset of ``max_segments``, recover their actions and chain the dynamics Jacobians
    (``J[t, s] = A_t J[t-1, s]``, ``J[t, t] = B``)."""
    N, T, d = states.shape
    h = T - 1 if segment_length is None else int(segment_length)
    if not 1 <= h <= T - 1:
        raise ValueError(f"segment_length must be in [1, T - 1] = [1, {T - 1}]; got {segment_length}")
    starts = np.arange((T - 1) // h) * h
    idx = starts[:, None] + np.arange(h + 1)[None, :]  # (n_per, h + 1)
    seg = states[:, idx].reshape(-1, h + 1, d)  # (N * n_per, h + 1, d)
    if max_segments is not None:
        if max_segments < 1:
            raise ValueError(f"max_segments must be >= 1 or None; got {max_segments}")
        if len(seg) > max_segments:
            rng = np.random.default_rng(rng)
            seg = seg[np.sort(rng.choice(len(seg), size=max_segments, replace=False))]
    S = len(seg)
    U = recover_actions(seg, passive, periods)  # (S, h, m)
    B = np.asarray(passive.B, dtype=np.float64)
    m = B.shape[1]
    J = np.zeros((S, h, d, h, m))
    J[:, 0, :, 0, :] = B
    if h > 1:
        A = passive_jacobian(passive, seg[:, 1:h].reshape(-1, d), periods).reshape(S, h - 1, d, d)
        for t in range(1, h):  # a recurrence over time (vectorized over segments and actions)
            J[:, t, :, :t, :] = np.einsum("sab,sbjm->sajm", A[:, t - 1], J[:, t - 1, :, :t, :])
            J[:, t, :, t, :] = B
    return Segments(X=seg[:, 1:], U=U, J=J.reshape(S, h * d, h * m))


# ----------------------------------------------------------------------------- Laplace core
@dataclass
class LaplaceTerms:
    """The CIOC log-likelihood summed over segments and its adjoints.

    Attributes:
        loglik: ``sum_s [1/2 g^T H^-1 g + 1/2 log|-H| - (h m / 2) log 2 pi]``.
        d_cx: ``(S, h, d)`` derivative with respect to the state cost gradients ``dc/dx(x_t)``.
        d_cxx: ``(S, h, d, d)`` derivative with respect to the state cost Hessians.
        d_theta_u: derivative with respect to the control weight.
        d_theta_r: derivative with respect to the dummy regularizer ``theta_r``.
    """

    loglik: float
    d_cx: np.ndarray
    d_cxx: np.ndarray
    d_theta_u: float
    d_theta_r: float


def laplace_loglik(
    cx: np.ndarray,
    cxx: np.ndarray,
    segments: Segments,
    R: np.ndarray,
    theta_u: float,
    theta_r: float = 0.0,
) -> LaplaceTerms | None:
    """The Laplace-approximated MaxEnt log-likelihood of CIOC (Levine & Koltun 2012, eq. 4).

    Reward ``r = -sum_t c(x_t) - theta_u sum_t 1/2 u_t^T R u_t`` with the state cost's gradients
    ``cx`` ``(S, h, d)`` and Hessians ``cxx`` ``(S, h, d, d)`` at the segment states;
    ``g = -theta_u R u - J^T cx``, ``H = -theta_u (I kron R) - J^T blockdiag(cxx) J - theta_r I``.
    Returns ``None`` when ``-H`` is not positive definite for some segment.

    Adjoints, with ``h = H^-1 g``, ``y = J h`` and ``P_t = J_t (-H)^-1 J_t^T``: ``dL/dg = h``,
    ``dL/dH = -1/2 h h^T + 1/2 H^-1``, hence ``dL/dcx_t = -y_t`` and
    ``dL/dcxx_t = 1/2 (y_t y_t^T + P_t)``.
    """
    S, h, d, m = segments.shape
    hm = h * m
    J = segments.J
    Jr = J.reshape(S, h, d, hm)
    Ru = segments.U @ R  # (S, h, m), R symmetric
    g = -theta_u * Ru.reshape(S, hm) - np.einsum("sij,si->sj", J, cx.reshape(S, h * d))
    WJ = np.einsum("stab,stbj->staj", cxx, Jr).reshape(S, h * d, hm)
    N = np.matmul(np.transpose(J, (0, 2, 1)), WJ)  # J^T C J = -(state part of H)
    N = N + theta_u * np.kron(np.eye(h), R)[None] + theta_r * np.eye(hm)[None]
    N = 0.5 * (N + np.transpose(N, (0, 2, 1)))
    try:
        L = np.linalg.cholesky(N)
    except np.linalg.LinAlgError:
        return None
    diag = np.diagonal(L, axis1=1, axis2=2)
    if not np.all(np.isfinite(diag)) or np.any(diag <= 0):
        return None
    logdet = 2.0 * np.sum(np.log(diag))
    Ninv = np.linalg.inv(N)
    Ninv = 0.5 * (Ninv + np.transpose(Ninv, (0, 2, 1)))
    hv = -np.einsum("sij,sj->si", Ninv, g)  # H^-1 g
    loglik = 0.5 * float(np.sum(g * hv)) + 0.5 * logdet - 0.5 * S * hm * _LOG_2PI
    y = np.einsum("sij,sj->si", J, hv).reshape(S, h, d)
    M = np.matmul(J, Ninv).reshape(S, h, d, hm)
    P = np.einsum("staj,stbj->stab", M, Jr)
    d_cx = -y
    d_cxx = 0.5 * (y[..., :, None] * y[..., None, :] + P)
    hr = hv.reshape(S, h, m)
    tr_NR = float(np.einsum("stmtn,nm->", Ninv.reshape(S, h, m, h, m), R))
    d_theta_u = -float(np.sum(hv * Ru.reshape(S, hm))) + 0.5 * float(np.einsum("stm,mn,stn->", hr, R, hr)) + 0.5 * tr_NR
    d_theta_r = 0.5 * float(np.sum(hv * hv)) + 0.5 * float(np.einsum("sii->", Ninv))
    return LaplaceTerms(loglik, d_cx, d_cxx, d_theta_u, d_theta_r)


def control_only_weight(segments: Segments, R: np.ndarray) -> float:
    """The maximum-likelihood control weight with no state cost: ``theta_u = h m S / sum u^T R u``."""
    S, h, d, m = segments.shape
    q = float(np.einsum("stm,mn,stn->", segments.U, R, segments.U))
    if not q > 0:
        raise ValueError("the recovered actions are all zero: the demonstrations follow the passive dynamics exactly")
    return S * h * m / q


# ----------------------------------------------------------------------------- optimizer
ObjectiveFn = Callable[[np.ndarray, float], "tuple[float, np.ndarray, float] | None"]


def single_blas_thread() -> contextlib.AbstractContextManager:
    """One BLAS thread while optimizing: L-BFGS-B makes many tiny BLAS calls, which a
    multi-threaded BLAS slows down by orders of magnitude on a busy machine (measured here:
    1.1 s vs 0.016 s for a 26-variable quadratic on 2 shared cores); the objective's matrices
    are small (segments of ~10 steps), so nothing is lost. Uses ``threadpoolctl`` (a
    scikit-learn dependency) when available."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _lbfgs(fun: Callable[[np.ndarray], "tuple[float, np.ndarray] | None"], z0: np.ndarray, bounds, max_iter: int, tol: float):
    """L-BFGS-B that treats infeasible points (``fun`` returns ``None``) as a large finite value
    (with the last feasible gradient), so that the line search backtracks into the feasible set
    (``-H`` positive definite); scipy's line search does not accept ``inf``."""
    last: dict[str, Any] = {}

    def wrapped(z: np.ndarray) -> tuple[float, np.ndarray]:
        out = fun(z)
        if out is None or not np.isfinite(out[0]):
            f = last.get("f", 0.0)
            return f + 1e3 * (1.0 + abs(f)), last.get("g", np.zeros_like(z))
        last["f"], last["g"] = out[0], out[1]
        return out

    with single_blas_thread():
        return minimize(
            wrapped, z0, jac=True, method="L-BFGS-B", bounds=bounds,
            options={"maxiter": int(max_iter), "ftol": tol, "gtol": tol * 1e-2, "maxcor": 20},
        )


def fit_with_regularizer(
    objective: ObjectiveFn,
    z0: np.ndarray,
    bounds: list[tuple[float | None, float | None]],
    reg_init: float = 0.01,
    mu_init: float = 10.0,
    max_outer: int = 8,
    max_iter: int = 500,
    tol: float = 1e-9,
    reg_tol: float = 1e-8,
) -> tuple[np.ndarray, float, dict[str, Any]]:
    """Minimize ``objective(z, theta_r)`` (the negative log-likelihood plus priors), driving the
    CIOC dummy regularizer ``theta_r`` to zero by an augmented Lagrangian when the start is
    infeasible (Levine & Koltun 2012, sec. 5). Returns ``(z, theta_r, info)``.

    ``objective`` returns ``(f, df/dz, df/dtheta_r)`` or ``None`` where ``-H`` is not positive
    definite. With a feasible start, ``theta_r`` stays 0 and one L-BFGS run is made.
    """
    z0 = np.asarray(z0, dtype=np.float64)
    info: dict[str, Any] = {"n_outer": 0, "n_iter": 0, "evaluations": 0}

    def unregularized(z: np.ndarray) -> tuple[float, np.ndarray] | None:
        o = objective(z, 0.0)
        return None if o is None else (o[0], o[1])

    if objective(z0, 0.0) is not None:
        res = _lbfgs(unregularized, z0, bounds, max_iter, tol)
        info.update(n_iter=int(res.nit), evaluations=int(res.nfev), message=str(res.message), fun=float(res.fun))
        return res.x, 0.0, info
    r = float(reg_init)
    for _ in range(200):
        if objective(z0, r) is not None:
            break
        r *= 2.0
    else:
        raise ValueError("could not make -H positive definite with the dummy regularizer")
    lam, mu = 0.0, float(mu_init)
    w = np.append(z0, r)
    for outer in range(max_outer):
        lam_k, mu_k = lam, mu

        def al(wv: np.ndarray) -> tuple[float, np.ndarray] | None:
            o = objective(wv[:-1], wv[-1])
            if o is None:
                return None
            f, gz, gr = o
            rr = wv[-1]
            return f - lam_k * rr + 0.5 * mu_k * rr**2, np.append(gz, gr - lam_k + mu_k * rr)

        res = _lbfgs(al, w, list(bounds) + [(0.0, None)], max_iter, tol)
        info["n_outer"] = outer + 1
        info["n_iter"] += int(res.nit)
        info["evaluations"] += int(res.nfev)
        r_new = float(res.x[-1])
        w = res.x
        lam -= mu * r_new
        if r_new > 0.25 * r:
            mu *= 10.0
        r = r_new
        if r <= reg_tol:
            break
    z = w[:-1]
    if objective(z, 0.0) is not None:
        # the constraint is met: polish without the regularizer
        res = _lbfgs(unregularized, z, bounds, max_iter, tol)
        info["n_iter"] += int(res.nit)
        info["evaluations"] += int(res.nfev)
        info["message"] = str(res.message)
        return res.x, 0.0, info
    info["message"] = f"theta_r stayed at {r:.3g} (-H not positive definite without it)"
    return z, r, info


# ----------------------------------------------------------------------------- the estimators
class LaplaceIOCBase(ABC, ParamsMixin):
    """What the Laplace-likelihood cost learners share (:class:`MaxEntIOC`, GPIRL): checking the
    inputs, cutting the demonstrations into segments, recovering the actions, and expressing
    the learned cost in control units. Subclasses define ``fit`` and ``raw_cost``."""

    control_weight_: float
    cost_units: str

    def _check_optimizer(self) -> None:
        for name in ("max_iter", "max_outer"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be a positive integer; got {v!r}")
        for name in ("tol", "reg_init"):
            v = getattr(self, name)
            if not (np.isscalar(v) and np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0; got {v!r}")
        if not (np.isscalar(self.mu_init) and np.isfinite(self.mu_init) and self.mu_init > 0):
            raise ValueError(f"mu_init must be a finite number > 0; got {self.mu_init!r}")

    def _prepare(self, transitions, passive, trajectories, who: str):
        self._check_optimizer()
        states = _check_trajectories(trajectories, who)
        d = states.shape[2]
        if transitions is not None:
            Xt, Xt1 = (np.asarray(a, dtype=np.float64) for a in transitions)
            if Xt.ndim != 2 or Xt.shape != Xt1.shape or Xt.shape[1] != d:
                raise ValueError(
                    f"transitions must be two (n, {d}) arrays matching the trajectories' state dimension; "
                    f"got {Xt.shape} and {Xt1.shape}"
                )
        if self.cost_units not in ("control", "raw"):
            raise ValueError(f"cost_units must be 'control' or 'raw'; got {self.cost_units!r}")
        B, S0 = _check_passive(passive, d, who)
        periods = _check_periods(self.periods, d)
        if self.control_cost is None:
            R = np.linalg.inv(S0)
        else:
            R = np.asarray(self.control_cost, dtype=np.float64)
            if R.shape != S0.shape or not np.all(np.isfinite(R)):
                raise ValueError(f"control_cost must be a finite {S0.shape} matrix; got {R.shape}")
            try:
                np.linalg.cholesky(0.5 * (R + R.T))
            except np.linalg.LinAlgError:
                raise ValueError("control_cost must be symmetric positive definite") from None
        R = 0.5 * (R + R.T)
        rng = np.random.default_rng(self.random_state)
        seg = build_segments(states, passive, self.segment_length, self.max_segments, rng, periods)
        if isinstance(self.control_weight, str):
            if self.control_weight != "learn":
                raise ValueError(f"control_weight must be 'learn' or a positive number; got {self.control_weight!r}")
            learn_u = True
        else:
            if not (np.isfinite(self.control_weight) and self.control_weight > 0):
                raise ValueError(f"control_weight must be 'learn' or a positive number; got {self.control_weight!r}")
            learn_u = False
        theta_u0 = control_only_weight(seg, R) if learn_u else float(self.control_weight)
        return states, seg, R, learn_u, theta_u0, rng

    @abstractmethod
    def raw_cost(self, X: np.ndarray) -> np.ndarray:
        """The learned state cost in the likelihood's own units (``theta_u`` times control units)."""

    def cost(self, X: np.ndarray) -> np.ndarray:
        """The learned state cost at ``(n, d)`` states -> ``(n,)``, in the units of ``cost_units``.

        With ``cost_units="control"`` (default) it is :meth:`raw_cost` divided by the learned
        control weight ``theta_u``: the cost whose control penalty is ``1/2 u^T R u`` with
        ``R = control_cost_`` (``Sigma_0^-1`` by eq. 2.12), so that a planner using that control
        penalty (the benchmark's value iteration) sees the learned ratio of state to control
        cost. ``"raw"`` gives :meth:`raw_cost`.
        """
        c = self.raw_cost(X)
        return c / self.control_weight_ if self.cost_units == "control" else c


class MaxEntIOC(LaplaceIOCBase):
    """MaxEnt IOC with the Laplace approximation, linear cost (Levine & Koltun 2012; thesis Fig. 4.9a/b).

    Learns ``c(x) = theta^T phi(x)`` by maximizing the summed CIOC log-likelihood (module
    docstring) of the demonstrations with L-BFGS, plus a Gaussian prior ``l2/2 ||theta_s||^2`` on
    the weights of the internally standardized features (``phi_k / std(phi_k)`` over the
    demonstration states; the prior is scaled per action so its strength does not depend on the
    amount of data). Implements :class:`iocgym.agents.protocols.CostLearner`.

    Args:
        features: ``"rbf"`` (25 RBFs on a 5 x 5 grid over the demonstrated state box, Fig. 4.9a),
            ``"quadratic"`` (linear + quadratic monomials, which contain the true pendulum cost,
            Fig. 4.9b), or a feature-map object (see :mod:`~iocgym.agents.baselines.features`).
        feature_params: constructor arguments of a named feature map (e.g. ``{"n_per_dim": 5}``
            or ``{"center": [np.pi, 0.0]}``).
        control_weight: ``"learn"`` (default; initialized at the control-only maximum-likelihood
            value) or a fixed positive ``theta_u`` multiplying ``1/2 u^T R u``.
        control_cost: ``R``: ``None`` for ``Sigma_0^-1`` (eq. 2.12), or an ``(m, m)`` SPD matrix.
        l2: prior strength on the standardized weights.
        segment_length: cut demonstrations into segments of this many actions (``None``: whole
            demonstrations). The cost of one likelihood evaluation grows with the square of it,
            and with unstable dynamics the Jacobians ``A_t .. A_{s+1} B`` grow exponentially
            with it (the inverted pendulum's upright equilibrium diverges at ``sqrt(g / l) =
            4.4`` per second: 100 steps of 0.05 s multiply them by ``e^22``), which makes ``H``
            numerically singular; the registered pendulum agents use 10 steps (0.5 s).
        max_segments: use a random subset of at most this many segments (``None``: all).
        periods: per-state-dimension period (or ``None``) of wrapped coordinates, e.g.
            ``(2 pi, None)`` for the pendulum's angle; used when recovering actions and in the
            finite-difference Jacobian fallback.
        max_iter, tol: L-BFGS-B iteration limit and relative function tolerance.
        reg_init, mu_init, max_outer: the dummy regularizer schedule (module docstring).
        theta_init: optional starting cost weights (original feature units); ``None`` = zeros.
        cost_units: ``"control"`` (:meth:`cost` divides by the learned control weight, so the
            control penalty of the returned cost is ``1/2 u^T R u``) or ``"raw"``.
        random_state: seed or Generator for ``max_segments`` subsampling.

    Attributes:
        features_: the fitted feature map. theta_: ``(K,)`` cost weights.
        control_weight_: the (learned) ``theta_u``. control_cost_: ``R``.
        theta_r_: the final dummy regularizer (0 unless ``-H`` could not be made definite).
        loglik_: the CIOC log-likelihood at the solution. n_segments_, segment_length_.
        optimizer_info_: iterations, evaluations, message.
    """

    def __init__(
        self,
        features: str | FeatureMap = "rbf",
        feature_params: dict[str, Any] | None = None,
        control_weight: str | float = "learn",
        control_cost: np.ndarray | None = None,
        l2: float = 1e-4,
        segment_length: int | None = None,
        max_segments: int | None = None,
        periods: Sequence[float | None] | None = None,
        max_iter: int = 500,
        tol: float = 1e-9,
        reg_init: float = 0.01,
        mu_init: float = 10.0,
        max_outer: int = 8,
        theta_init: np.ndarray | None = None,
        cost_units: str = "control",
        random_state: int | np.random.Generator | None = None,
    ) -> None:
        self.features = features
        self.feature_params = feature_params
        self.control_weight = control_weight
        self.control_cost = control_cost
        self.l2 = l2
        self.segment_length = segment_length
        self.max_segments = max_segments
        self.periods = periods
        self.max_iter = max_iter
        self.tol = tol
        self.reg_init = reg_init
        self.mu_init = mu_init
        self.max_outer = max_outer
        self.theta_init = theta_init
        self.cost_units = cost_units
        self.random_state = random_state

    def _setup(self, transitions, passive, trajectories) -> dict[str, Any]:
        """Prepare the data and return the objective ``(z, theta_r) -> (f, df/dz, df/dtheta_r)``
        (``f`` the negative log posterior per action) with its start, bounds and scalings."""
        if not (np.isfinite(self.l2) and self.l2 >= 0):
            raise ValueError(f"l2 must be a non-negative number; got {self.l2}")
        states, seg, R, learn_u, theta_u0, _ = self._prepare(transitions, passive, trajectories, "MaxEntIOC")
        S, h, d, m = seg.shape
        fm = make_features(self.features, self.feature_params).fit(states.reshape(-1, d))
        Xf = seg.X.reshape(-1, d)
        Phi = fm.transform(Xf)
        scale = Phi.std(axis=0)
        scale = np.where(scale > 1e-12, scale, 1.0)
        G = fm.gradient(Xf).reshape(S, h, -1, d) / scale[:, None]
        Hs = fm.hessian(Xf).reshape(S, h, -1, d, d) / scale[:, None, None]
        K = G.shape[2]
        n_act = S * h * m
        l2 = float(self.l2)

        def objective(z: np.ndarray, theta_r: float):
            ts = z[:K]
            tu = z[K] if learn_u else theta_u0
            cx = np.einsum("stkd,k->std", G, ts)
            cxx = np.einsum("stkab,k->stab", Hs, ts)
            out = laplace_loglik(cx, cxx, seg, R, tu, theta_r)
            if out is None:
                return None
            f = -out.loglik / n_act + 0.5 * l2 * float(ts @ ts)
            gt = -(np.einsum("std,stkd->k", out.d_cx, G) + np.einsum("stab,stkab->k", out.d_cxx, Hs)) / n_act + l2 * ts
            grad = np.append(gt, -out.d_theta_u / n_act) if learn_u else gt
            return f, grad, -out.d_theta_r / n_act

        if self.theta_init is None:
            t0 = np.zeros(K)
        else:
            t0 = np.asarray(self.theta_init, dtype=np.float64).reshape(-1)
            if t0.shape != (K,) or not np.all(np.isfinite(t0)):
                raise ValueError(f"theta_init must be a finite ({K},) array; got shape {t0.shape}")
            t0 = t0 * scale
        z0 = np.append(t0, theta_u0) if learn_u else t0
        bounds = [(None, None)] * K + ([(0.0, None)] if learn_u else [])
        return dict(objective=objective, z0=z0, bounds=bounds, fm=fm, scale=scale, K=K, learn_u=learn_u,
                    theta_u0=theta_u0, R=R, n_act=n_act, seg=seg)

    def fit(
        self,
        transitions: tuple[np.ndarray, np.ndarray] | None = None,
        passive: PassiveDynamics | None = None,
        trajectories: np.ndarray | None = None,
    ) -> "MaxEntIOC":
        """Fit the cost weights to whole demonstrations.

        Args:
            transitions: ``(X_t, X_t1)`` (only checked for consistency: the demonstrations in
                ``trajectories`` carry the same states, and the likelihood needs them whole).
            passive: the :class:`PassiveDynamics` (required: ``f``, ``B``, ``noise_cov``, and
                ``f_jacobian`` if available, else central differences are used).
            trajectories: ``(N, T, d)`` demonstrations (required), or a ``Trajectories``.
        """
        p = self._setup(transitions, passive, trajectories)
        objective, z0, bounds, scale, K = p["objective"], p["z0"], p["bounds"], p["scale"], p["K"]
        learn_u, theta_u0, n_act, l2 = p["learn_u"], p["theta_u0"], p["n_act"], float(self.l2)
        S, h, d, m = p["seg"].shape
        fm, R = p["fm"], p["R"]
        z, theta_r, info = fit_with_regularizer(
            objective, z0, bounds, self.reg_init, self.mu_init, self.max_outer, self.max_iter, self.tol
        )
        self.features_ = fm
        self.theta_ = z[:K] / scale
        self.control_weight_ = float(z[K]) if learn_u else theta_u0
        self.control_cost_ = R
        self.theta_r_ = float(theta_r)
        o = objective(z, theta_r)
        self.loglik_ = float("nan") if o is None else float(-(o[0] - 0.5 * l2 * float(z[:K] @ z[:K])) * n_act)
        self.n_segments_, self.segment_length_ = S, h
        self.optimizer_info_ = info
        self.state_dim_ = d
        return self

    def raw_cost(self, X: np.ndarray) -> np.ndarray:
        """The learned state cost ``theta^T phi(x)`` in the likelihood's own units -> ``(n,)``."""
        if not hasattr(self, "theta_"):
            raise not_fitted(f"{type(self).__name__} is not fitted; call fit(...) first")
        return self.features_.transform(X) @ self.theta_
