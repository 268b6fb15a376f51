"""Ensemble IOC with a random subspace embedding (thesis 4.3-4.4, Alg. 3, Alg. 4) and its
MaxEnt special case MEIOC.

A cost-to-go ``J(x)`` is learned from state transitions ``(x_t, x_{t+1})`` as a soft minimum
(weighted log-sum-exp, eq. 4.9) of local quadratic cost-to-go functions
``J_k^m(x) = 1/2 (x - mu_k^m)^T Lambda_k^m (x - mu_k^m)``:

1. **Partitioning** (Alg. 3, eq. 4.8): each of ``M`` random subspace trees recursively splits
   the transitions with an axis-aligned rule ``x_{t,l} >= eta`` chosen among ``N_x`` random
   (dimension, threshold) candidates by the largest Gaussian entropy reduction of the
   successors (``split="entropy"``, the thesis), or the first admissible random candidate
   (``split="random"``, totally random trees as in the author's code). A split must leave
   ``N_D^min`` samples on each side.
2. **Local estimates**: MaxEnt start per leaf (Proposition 1, eq. A.3: ``mu`` = mean of the
   successors, ``Lambda^-1`` = their covariance), weight ``w_k^m = card(D_k^m) / (card(D) M)``.
3. **Responsibilities** of every transition to the leaves of its tree under eq. 4.4 (eq. 4.11),
   and the weighted re-estimate (Alg. 4): by default the closed-form weighted
   maximum-likelihood estimate of eq. 4.4 under the known passive dynamics
   (:func:`iocgym.core.gaussian.passive_mle`, ``reestimate="passive"``), or the weighted
   MaxEnt estimate that Alg. 4 writes (``reestimate="maxent"``).
4. **Prediction**: ``J`` (eq. 4.9) and its gradient, the control of eq. 4.10
   ``u = -R^-1 B^T dJ/dx'`` with ``R^-1 = Sigma_0``, and the maximum-a-posteriori next state of
   eq. 4.3, ``argmax_x' P_0(x' | x) exp(-J(x'))`` over the successors ``f(x) + B u`` the
   passive dynamics can reach (or, ``map_space="state"``, over all states with regularized
   noise), started (as the thesis does) from the posterior mode (eq. 4.4) of the most probable
   local model and refined by the fixed-point iteration of its stationarity condition.

Without passive dynamics (or with ``use_passive=False``) the method is MEIOC: responsibilities
and re-estimates under the MaxEnt Gaussian, i.e. a bagged GMM over the successor states read
as a cost-to-go (the thesis remarks GMMs are this special case).

The pendulum's ``B`` is rank-deficient (one torque for two states), so the state-space
passive noise ``B Sigma_0 B^T`` is singular; ``noise_reg * I`` is added to it (a documented
choice; it also absorbs the demonstrations' sensor noise).
"""

from __future__ import annotations

from numbers import Integral
from typing import Sequence

import numpy as np

from iocgym.agents._params import ParamsMixin, not_fitted
from iocgym.agents.protocols import PassiveDynamics, check_transitions
from iocgym.core.gaussian import LOG_2PI, batched_weighted_mean_cov, logsumexp, passive_mle
from iocgym.core.pendulum import wrap_periodic




def _is_integer(v: object) -> bool:
    return isinstance(v, Integral) and not isinstance(v, bool)


def _gaussian_entropy_batch(cov: np.ndarray) -> np.ndarray:
    d = cov.shape[-1]
    sign, logdet = np.linalg.slogdet(cov)
    return np.where(sign > 0, 0.5 * (d * (1.0 + LOG_2PI) + logdet), np.inf)


def random_subspace_partition(
    features: np.ndarray,
    targets: np.ndarray,
    n_candidates: int,
    min_samples: int,
    rng: np.random.Generator,
    split: str = "entropy",
    max_depth: int | None = None,
    reg: float = 1e-3,
) -> np.ndarray:
    """Alg. 3 (RandomSubSpace): recursive axis-aligned partitioning; returns ``(n,)`` leaf labels.

    At a node, ``n_candidates`` random (feature column, threshold) pairs are drawn, the
    threshold uniformly between the column's minimum and maximum in the node. With
    ``split="entropy"`` the admissible candidate (``min_samples`` on both sides) of largest
    entropy reduction ``H(D) - [n_+ H(D_+) + n_- H(D_-)] / n`` (eq. 4.8, the Gaussian entropy of
    the ``targets``, plus ``reg * I``) is taken; eq. 4.8 sums the two entropies unweighted, which
    is not comparable across splits of different balance, so the usual size weighting is used.
    With ``split="random"`` the first admissible candidate is taken. A node with no admissible
    candidate, or at ``max_depth``, is a leaf: candidates are not redrawn, so with few candidates
    (``d^2 = 4`` for a 2-D state) and ``min_samples`` a sizeable share of the node, even the
    root can stay one leaf (4 of 20 seeds for 400 Gaussian points at ``min_samples`` 40; as
    extremely randomized trees do). The ensemble's other partitionings usually split. For trajectories, a feature column is one
    ``(time, dimension)`` of the flattened trajectory.
    """
    F = np.asarray(features, dtype=np.float64)
    Y = np.asarray(targets, dtype=np.float64)
    n, p = F.shape
    labels = np.zeros(n, dtype=np.int64)
    stack: list[tuple[np.ndarray, int]] = [(np.arange(n), 0)]
    n_leaves = 0
    while stack:
        idx, depth = stack.pop()
        split_mask = None
        if len(idx) >= 2 * min_samples and (max_depth is None or depth < max_depth):
            cols = rng.integers(0, p, size=n_candidates)
            Fn = F[idx][:, cols]  # (n_node, C)
            lo, hi = Fn.min(axis=0), Fn.max(axis=0)
            thr = lo + rng.random(n_candidates) * (hi - lo)
            masks = (Fn >= thr).T  # (C, n_node)
            n_pos = masks.sum(axis=1)
            valid = (n_pos >= min_samples) & (len(idx) - n_pos >= min_samples)
            if np.any(valid):
                if split == "random":
                    best = int(np.flatnonzero(valid)[0])
                else:
                    Yn = Y[idx]
                    mv = masks[valid].astype(np.float64)
                    _, cov_pos = batched_weighted_mean_cov(Yn, mv, reg=reg)
                    _, cov_neg = batched_weighted_mean_cov(Yn, 1.0 - mv, reg=reg)
                    frac = n_pos[valid] / len(idx)
                    children = frac * _gaussian_entropy_batch(cov_pos) + (1 - frac) * _gaussian_entropy_batch(cov_neg)
                    best = int(np.flatnonzero(valid)[np.argmin(children)])
                split_mask = masks[best]
        if split_mask is None:
            labels[idx] = n_leaves
            n_leaves += 1
        else:
            stack.append((idx[~split_mask], depth + 1))
            stack.append((idx[split_mask], depth + 1))
    return labels


class EnsembleIOC(ParamsMixin):
    """Ensemble IOC (Alg. 3-4, eq. 4.4, 4.9-4.11) for a time-invariant cost-to-go.

    Args:
        n_estimators: ``M``, the number of random partitionings (Fig. 4.8: 5 to 75).
        min_samples_leaf: ``N_D^min``, the minimum number of transitions in a subset.
        n_candidates: ``N_x``, random split candidates per node; ``None`` = ``d^2`` (the
            thesis: "the square of the feature dimension"; the trajectory clustering of
            :mod:`iocgym.agents.trajectory_clustering` uses ref. 62's square root instead).
        max_depth: optional depth limit of each partitioning.
        split: ``"entropy"`` (eq. 4.8, the thesis) or ``"random"`` (totally random trees).
        reestimate: ``"passive"`` (closed-form eq. 4.4 MLE under the passive dynamics) or
            ``"maxent"`` (weighted MaxEnt as Alg. 4 writes it); MEIOC always uses MaxEnt.
        n_em_iter: rounds of responsibilities (eq. 4.11) + re-estimate (Alg. 4 does one).
        reg_covar: ridge on every MaxEnt covariance ``Lambda^-1`` (squared state units).
        noise_reg: ridge added to the state-space passive noise ``B Sigma_0 B^T`` (squared
            state units).
        min_precision: eigenvalue floor of re-estimated ``Lambda`` (eq. 4.4 MLE; inverse squared
            state units). These three are absolute, not relative to the data's spread: for
            states far from unit scale (a cost J correlated 0.88 with the unit-scale fit's on
            data scaled by 1e6) scale them with the data, or standardize the states first.
        use_passive: ``False`` gives MEIOC even when passive dynamics are passed.
        rollout: ``"map"`` (next state of eq. 4.3) or ``"control"`` (eq. 4.10 evaluated at the
            passive successor ``f(x)``, then ``x' = f(x) + B u``) for :meth:`predict_trajectory`.
        map_iter: the most fixed-point iterations of the eq. 4.3 MAP (:meth:`next_state`). A cap,
            not a convergence test: where the responsibilities change a lot along the way, 10 can
            stop short (in ``tests/test_ensemble_ioc.py``'s case, 300 transitions and 3 trees,
            one of 12 query states ends 1.5e-3 from the global minimizer). The pendulum
            benchmarks use 10.
        map_tol: stop the iteration once no state moved by more than this (max-abs, state units)
            in an iteration; ``0`` (default) always runs ``map_iter``. ``map_iter=100,
            map_tol=1e-10`` gives the converged MAP at the cost of the iterations it needs.
        map_space: ``"control"`` (MAP over the reachable successors ``f(x) + B u``, the
            default) or ``"state"`` (over all successors, regularized noise); see :meth:`next_state`.
        periods: optional period per state dimension; predicted trajectory states are wrapped
            into ``[0, period)`` along those (the pendulum angle, as the demonstrations are).
        random_state: seed or ``numpy.random.Generator``.

    Attributes (after ``fit``):
        means_: ``(K, d)`` all local ``mu_k^m``; precisions_: ``(K, d, d)`` the ``Lambda_k^m``;
        weights_: ``(K,)`` the ``w_k^m`` (sum to 1); estimator_: ``(K,)`` the tree ``m`` of each;
        n_leaves_: ``(M,)`` leaves per tree; leaf_labels_: ``(M, n)`` the partitions;
        passive_: the :class:`PassiveDynamics` used (``None`` for MEIOC);
        noise_cov_: ``(d, d)`` regularized state-space passive noise.
    """

    def __init__(
        self,
        n_estimators: int = 50,
        min_samples_leaf: int = 20,
        n_candidates: int | None = None,
        max_depth: int | None = None,
        split: str = "entropy",
        reestimate: str = "passive",
        n_em_iter: int = 1,
        reg_covar: float = 1e-3,
        noise_reg: float = 1e-3,
        min_precision: float = 1e-3,
        use_passive: bool = True,
        rollout: str = "map",
        map_iter: int = 10,
        map_tol: float = 0.0,
        map_space: str = "control",
        periods: Sequence[float | None] | None = None,
        random_state: int | np.random.Generator | None = None,
    ):
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.n_candidates = n_candidates
        self.max_depth = max_depth
        self.split = split
        self.reestimate = reestimate
        self.n_em_iter = n_em_iter
        self.reg_covar = reg_covar
        self.noise_reg = noise_reg
        self.min_precision = min_precision
        self.use_passive = use_passive
        self.rollout = rollout
        self.map_iter = map_iter
        self.map_tol = map_tol
        self.map_space = map_space
        self.periods = periods
        self.random_state = random_state

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        if not _is_integer(self.n_estimators) or self.n_estimators < 1:
            raise ValueError(f"n_estimators must be a positive integer, got {self.n_estimators!r}")
        if not _is_integer(self.min_samples_leaf) or self.min_samples_leaf < 2:
            raise ValueError(f"min_samples_leaf must be an integer >= 2, got {self.min_samples_leaf!r}")
        if self.n_candidates is not None and (not _is_integer(self.n_candidates) or self.n_candidates < 1):
            raise ValueError(f"n_candidates must be a positive integer or None, got {self.n_candidates!r}")
        if self.max_depth is not None and (not _is_integer(self.max_depth) or self.max_depth < 0):
            raise ValueError(f"max_depth must be a non-negative integer or None, got {self.max_depth}")
        if self.split not in ("entropy", "random"):
            raise ValueError(f"split must be 'entropy' or 'random', got {self.split!r}")
        if self.reestimate not in ("passive", "maxent"):
            raise ValueError(f"reestimate must be 'passive' or 'maxent', got {self.reestimate!r}")
        if self.map_space not in ("control", "state"):
            raise ValueError(f"map_space must be 'control' or 'state', got {self.map_space!r}")
        if self.rollout not in ("map", "control"):
            raise ValueError(f"rollout must be 'map' or 'control', got {self.rollout!r}")
        if not _is_integer(self.n_em_iter) or self.n_em_iter < 0:
            raise ValueError(f"n_em_iter must be a non-negative integer, got {self.n_em_iter}")
        if not _is_integer(self.map_iter) or self.map_iter < 0:
            raise ValueError(f"map_iter must be a non-negative integer, got {self.map_iter!r}")
        for name in ("reg_covar", "noise_reg", "min_precision", "map_tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative number, got {v}")

    # ------------------------------------------------------------------ fitting
    def fit(
        self, transitions: tuple[np.ndarray, np.ndarray], passive: PassiveDynamics | None = None
    ) -> "EnsembleIOC":
        """Learn the ensemble from ``(x_t, x_{t+1})`` pairs (Alg. 4) and optional passive dynamics."""
        self._validate()
        X, Y = check_transitions(transitions)
        wrap_periodic(X[:1], self.periods)  # a wrong periods fails here, not after the fit
        n, d = X.shape
        if n < self.min_samples_leaf:
            raise ValueError(f"need at least min_samples_leaf={self.min_samples_leaf} transitions, got {n}")
        rng = np.random.default_rng(self.random_state)
        use_passive = bool(self.use_passive) and passive is not None
        # the learned attributes are set together at the end: a refit that fails leaves the previous fit intact
        if use_passive:
            B = np.asarray(passive.B, dtype=np.float64)
            if B.ndim != 2 or B.shape[0] != d:
                raise ValueError(f"passive.B must have shape ({d}, m), got {B.shape}")
            m = B.shape[1]
            S0 = np.asarray(passive.noise_cov, dtype=np.float64)
            if S0.shape != (m, m) or not np.all(np.isfinite(S0)):
                raise ValueError(f"passive.noise_cov must be a finite ({m}, {m}) matrix, got shape {S0.shape}")
            F = np.asarray(passive.f(X), dtype=np.float64)
            if F.shape != X.shape:
                raise ValueError(f"passive.f must map (n, {d}) to (n, {d}), got {F.shape}")
            if not np.all(np.isfinite(F)):
                raise ValueError("passive.f must be finite on the transitions, got NaN or infinite values")
            noise_cov = passive.state_noise_cov + self.noise_reg * np.eye(d)
        else:
            F = None
            noise_cov = None
        n_cand = self.n_candidates or max(1, d * d)
        means, precs, weights, owner, n_leaves, all_labels = [], [], [], [], [], []
        for m in range(self.n_estimators):
            labels = random_subspace_partition(
                X, Y, n_cand, self.min_samples_leaf, rng, split=self.split, max_depth=self.max_depth, reg=self.reg_covar
            )
            K = int(labels.max()) + 1
            onehot = np.zeros((K, n))
            onehot[labels, np.arange(n)] = 1.0
            w = onehot.sum(axis=1) / n
            mu, cov = batched_weighted_mean_cov(Y, onehot, reg=self.reg_covar)  # MaxEnt start (eq. A.3)
            lam = np.linalg.inv(cov)
            for _ in range(int(self.n_em_iter)):
                resp = self._responsibilities(X, Y, F, mu, lam, w, noise_cov)  # eq. 4.11, (K, n)
                ok = resp.sum(axis=1) > 1e-8
                if use_passive and self.reestimate == "passive":
                    mu_new, lam_new = passive_mle(Y, F, noise_cov, resp[ok], min_precision=self.min_precision)
                else:
                    mu_new, cov_new = batched_weighted_mean_cov(Y, resp[ok], reg=self.reg_covar)
                    lam_new = np.linalg.inv(cov_new)
                mu[ok], lam[ok] = mu_new, lam_new
            means.append(mu)
            precs.append(lam)
            weights.append(w / self.n_estimators)
            owner.append(np.full(K, m))
            n_leaves.append(K)
            all_labels.append(labels)
        self.passive_ = passive if use_passive else None
        self.noise_cov_ = noise_cov
        self.means_ = np.concatenate(means)
        precisions = np.concatenate(precs)
        self.precisions_ = 0.5 * (precisions + np.swapaxes(precisions, 1, 2))
        self.weights_ = np.concatenate(weights)
        self.estimator_ = np.concatenate(owner)
        self.n_leaves_ = np.asarray(n_leaves)
        self.leaf_labels_ = np.stack(all_labels)
        self.n_features_in_ = d
        return self

    def _responsibilities(self, X, Y, F, mu, lam, w, noise_cov=None) -> np.ndarray:
        """Eq. 4.11 for one tree: ``(K, n)`` memberships of each transition to each leaf."""
        d = X.shape[1]
        # Under eq. 4.4 the mean of leaf k is Sigma_k (S0^-1 f_n + Lambda_k mu_k), affine in f_n;
        # under MaxEnt it is mu_k. So y_n - mean = D_k z_n - c_k with z_n = (y_n, f_n), and the
        # (K, n) Mahalanobis distances come from two GEMMs.
        n = len(Y)
        if F is not None:
            S0inv = self._noise_precision(noise_cov)
            prec = S0inv[None] + lam  # (K, d, d) posterior precisions, eq. 4.4
            Sigma = np.linalg.inv(prec)
            Z = np.concatenate([Y, F], axis=1)
            Dk = np.concatenate([np.broadcast_to(np.eye(d), Sigma.shape), -Sigma @ S0inv[None]], axis=2)  # (K, d, 2d)
            ck = np.einsum("kij,kj->ki", Sigma, np.einsum("kij,kj->ki", lam, mu))
        else:
            prec = lam
            Z = Y
            Dk = np.broadcast_to(np.eye(d), prec.shape)
            ck = mu
        q = Z.shape[1]
        Q = np.swapaxes(Dk, 1, 2) @ prec @ Dk  # (K, q, q)
        lin = np.einsum("kji,kj->ki", Dk, np.einsum("kij,kj->ki", prec, ck))  # D^T P c, (K, q)
        const = np.einsum("ki,kij,kj->k", ck, prec, ck)
        outer = (Z[:, :, None] * Z[:, None, :]).reshape(n, q * q)
        maha = np.maximum((outer @ Q.reshape(len(Q), q * q).T - 2.0 * Z @ lin.T + const[None]).T, 0.0)  # (K, n)
        _, logdet = np.linalg.slogdet(prec)
        logr = np.log(np.maximum(w, 1e-300))[:, None] - 0.5 * (maha + d * LOG_2PI) + 0.5 * logdet[:, None]
        logr -= logsumexp(logr, axis=0)[None]
        return np.exp(logr)

    def _noise_precision(self, noise_cov: np.ndarray | None = None) -> np.ndarray:
        """``noise_cov^-1`` (default ``noise_cov_``)."""
        try:
            return np.linalg.inv(self.noise_cov_ if noise_cov is None else noise_cov)
        except np.linalg.LinAlgError:
            raise ValueError(
                f"the state-space passive noise B Sigma_0 B^T + noise_reg I is singular (noise_reg={self.noise_reg!r}): "
                "noise_reg must be > 0 when B Sigma_0 B^T is singular (e.g. a rank-deficient B)"
            ) from None

    # ------------------------------------------------------------------ prediction
    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise not_fitted("this EnsembleIOC is not fitted yet; call fit first")

    def _check_X(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"X must have shape (n, {self.n_features_in_}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("X contains NaN or infinite values")
        return X

    def _local_costs(self, X: np.ndarray) -> np.ndarray:
        """``J_k(x)`` for every local model, ``(n, K)``."""
        # 1/2 (x - mu)^T L (x - mu) = 1/2 <x x^T, L> - x^T L mu + 1/2 mu^T L mu: two GEMMs
        n, d = X.shape
        K = len(self.means_)
        lam_mu = np.einsum("kij,kj->ki", self.precisions_, self.means_)
        const = 0.5 * np.sum(lam_mu * self.means_, axis=1)
        outer = (X[:, :, None] * X[:, None, :]).reshape(n, d * d)
        out = 0.5 * outer @ self.precisions_.reshape(K, d * d).T - X @ lam_mu.T + const[None]
        return np.maximum(out, 0.0)

    def cost_to_go(self, X: np.ndarray) -> np.ndarray:
        """Eq. 4.9: ``J(x) = -log sum_{m,k} w_k^m exp(-J_k^m(x))`` for ``(n, d)`` states, ``(n,)``."""
        self._check_fitted()
        X = self._check_X(X)
        return -logsumexp(np.log(self.weights_)[None] - self._local_costs(X), axis=1)

    def model_responsibilities(self, X: np.ndarray) -> np.ndarray:
        """The soft-min weights ``w_k e^{-J_k(x)} / sum w e^{-J}`` of eq. 4.10, ``(n, K)``."""
        self._check_fitted()
        X = self._check_X(X)
        logr = np.log(self.weights_)[None] - self._local_costs(X)
        logr -= logsumexp(logr, axis=1)[:, None]
        return np.exp(logr)

    def cost_to_go_gradient(self, X: np.ndarray) -> np.ndarray:
        """``dJ/dx = sum_k r_k(x) Lambda_k (x - mu_k)`` (the bracket of eq. 4.10), ``(n, d)``."""
        self._check_fitted()
        X = self._check_X(X)
        r = self.model_responsibilities(X)
        diff = X[:, None, :] - self.means_[None]
        return np.einsum("nk,kij,nkj->ni", r, self.precisions_, diff)

    def _require_passive(self) -> PassiveDynamics:
        self._check_fitted()
        if self.passive_ is None:
            raise ValueError("this needs the passive dynamics: fit with passive=PassiveDynamics(...) and use_passive=True")
        return self.passive_

    def control(self, X_next: np.ndarray) -> np.ndarray:
        """Eq. 4.10: ``u = -R^-1 B^T dJ/dx'`` at the successor states, with ``R^-1 = Sigma_0``; ``(n, m)``."""
        passive = self._require_passive()
        g = self.cost_to_go_gradient(X_next)
        return -g @ (np.asarray(passive.noise_cov) @ np.asarray(passive.B).T).T

    def next_state(self, X: np.ndarray) -> np.ndarray:
        """The MAP successor of eq. 4.3 under the passive dynamics, ``(n, d)``.

        ``map_space="control"`` (default): the maximization runs over the successors the
        passive dynamics can reach, ``x' = f(x) + B u`` with ``u ~ N(0, Sigma_0)``, i.e.
        ``min_u 1/2 u^T Sigma_0^-1 u + J(f + B u)``; this is eq. 4.3 exactly when ``B Sigma_0
        B^T`` is singular (an under-actuated ``B``, as the pendulum's). ``map_space="state"``:
        over all ``x'`` with the regularized state noise ``S = B Sigma_0 B^T + noise_reg I``,
        ``min 1/2 |x' - f|^2_{S^-1} + J(x')``.

        Start: the posterior mode of the single local model of largest evidence (``w_k`` times
        eq. 4.5), as the thesis starts from the local estimate. Refinement: the stationarity
        condition iterated as a fixed point with the responsibilities ``r_k(x')`` of eq. 4.10,
        e.g. in state space ``x' <- (S^-1 + sum r Lambda)^-1 (S^-1 f + sum r Lambda mu)``.
        """
        passive = self._require_passive()
        X = self._check_X(X)
        F = np.asarray(passive.f(X), dtype=np.float64)
        lam, mu, logw = self.precisions_, self.means_, np.log(self.weights_)
        lam_mu = np.einsum("kij,kj->ki", lam, mu)
        diff = F[:, None, :] - mu[None]  # (n, K, d)
        if self.map_space == "state":
            S0inv = self._noise_precision()
            M = np.eye(X.shape[1])[None] + self.noise_cov_[None] @ lam
            _, logdetM = np.linalg.slogdet(M)
            G = lam @ np.linalg.inv(M)
            log_ev = logw[None] - 0.5 * logdetM[None] - 0.5 * np.einsum("nki,kij,nkj->nk", diff, G, diff)
            best = np.argmax(log_ev, axis=1)
            x = np.linalg.solve(S0inv[None] + lam[best], (F @ S0inv.T + lam_mu[best])[:, :, None])[:, :, 0]
            for _ in range(int(self.map_iter)):
                r = self.model_responsibilities(x)
                P = S0inv[None] + np.einsum("nk,kij->nij", r, lam)
                x, previous = np.linalg.solve(P, (F @ S0inv.T + r @ lam_mu)[:, :, None])[:, :, 0], x
                if self._map_converged(x, previous):
                    break
            return x
        B = np.asarray(passive.B, dtype=np.float64)
        Sinv = np.linalg.inv(np.asarray(passive.noise_cov, dtype=np.float64))
        m = B.shape[1]
        BtL = np.swapaxes(B.T[None] @ lam, 0, 0)  # (K, m, d)
        Pk = Sinv[None] + BtL @ B[None]  # (K, m, m)
        _, logdetP = np.linalg.slogdet(Pk)
        _, logdetS = np.linalg.slogdet(Sinv)
        Pk_inv = np.linalg.inv(Pk)
        # evidence int N(u; 0, Sigma_0) exp(-J_k(f + B u)) du
        G = lam - np.swapaxes(BtL, 1, 2) @ Pk_inv @ BtL  # (K, d, d)
        log_ev = logw[None] - 0.5 * (logdetP - logdetS)[None] - 0.5 * np.einsum("nki,kij,nkj->nk", diff, G, diff)
        best = np.argmax(log_ev, axis=1)
        u = -np.einsum("nij,nj->ni", Pk_inv[best] @ BtL[best], F - mu[best])
        x = F + u @ B.T
        for _ in range(int(self.map_iter)):
            r = self.model_responsibilities(x)
            Lbar = np.einsum("nk,kij->nij", r, lam)
            hbar = r @ lam_mu
            P = Sinv[None] + B.T[None] @ Lbar @ B[None]
            rhs = -(B.T[None] @ (np.einsum("nij,nj->ni", Lbar, F) - hbar)[:, :, None])
            u = np.linalg.solve(P, rhs)[:, :, 0].reshape(-1, m)
            x, previous = F + u @ B.T, x
            if self._map_converged(x, previous):
                break
        return x

    def _map_converged(self, x: np.ndarray, previous: np.ndarray) -> bool:
        return self.map_tol > 0 and float(np.max(np.abs(x - previous), initial=0.0)) <= self.map_tol

    def predict_trajectory(self, x0: np.ndarray, n_steps: int) -> np.ndarray:
        """Recursive prediction from ``(n, d)`` initial states, ``(n, n_steps + 1, d)`` (Fig. 4.11-4.12).

        ``rollout="map"``: ``x_{t+1}`` = the MAP of eq. 4.3 (:meth:`next_state`).
        ``rollout="control"``: ``x_{t+1} = f(x_t) + B u_t`` with ``u_t`` of eq. 4.10 at ``f(x_t)``.
        """
        passive = self._require_passive()
        x0 = self._check_X(x0)
        if int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"n_steps must be a positive integer, got {n_steps}")
        out = np.empty((len(x0), int(n_steps) + 1, x0.shape[1]))
        out[:, 0] = x0
        B = np.asarray(passive.B, dtype=np.float64)
        for t in range(int(n_steps)):
            if self.rollout == "map":
                out[:, t + 1] = self.next_state(out[:, t])
            else:
                f = np.asarray(passive.f(out[:, t]), dtype=np.float64)
                out[:, t + 1] = f + self.control(f) @ B.T
            out[:, t + 1] = wrap_periodic(out[:, t + 1], self.periods)
        return out


class MEIOC(EnsembleIOC):
    """MEIOC: Ensemble IOC without passive dynamics (the MaxEnt / bagged-GMM special case, Fig. 4.10).

    Same hyperparameters as :class:`EnsembleIOC`; ``passive`` is ignored in ``fit``, so
    responsibilities and re-estimates use the MaxEnt Gaussian (eq. A.4).
    """

    def __init__(
        self,
        n_estimators: int = 50,
        min_samples_leaf: int = 20,
        n_candidates: int | None = None,
        max_depth: int | None = None,
        split: str = "entropy",
        n_em_iter: int = 1,
        reg_covar: float = 1e-3,
        random_state: int | np.random.Generator | None = None,
    ):
        super().__init__(
            n_estimators=n_estimators, min_samples_leaf=min_samples_leaf, n_candidates=n_candidates,
            max_depth=max_depth, split=split, reestimate="maxent", n_em_iter=n_em_iter, reg_covar=reg_covar,
            use_passive=False, random_state=random_state,
        )
