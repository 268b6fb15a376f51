"""SVR behaviour cloning, the baseline of Fig. 4.12.

One RBF-kernel support vector regressor (scikit-learn ``SVR``) per state dimension maps
``x_t`` to ``x_{t+1}`` (``target="next"``, as the thesis describes the baseline) or to the
increment ``x_{t+1} - x_t`` (``target="increment"``, the default: the easier regression and
hence the stronger baseline). Inputs are standardized; ``C``, ``gamma`` and ``epsilon`` are
chosen by K-fold cross-validation on (a subsample of) the training transitions only
(``GridSearchCV``), then the model is refit on up to ``max_fit_samples`` transitions. The folds
keep each demonstration whole (``cv_groups="chains"``): neighbouring transitions of one
trajectory, a time step apart, are near-duplicates, and with them on both sides of a fold the
search can reward memorizing. (On the pendulum benchmark's 64 demonstrations, 92 chains since
dropping the transitions across the angle cut splits some, both kinds of fold choose the same
``C`` and ``gamma``, so its table did not change.)
A trajectory is predicted by feeding predictions back (which is where errors cascade).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from iocgym.agents._params import ParamsMixin, keep_previous_fit, not_fitted
from iocgym.agents.baselines.maxent_ioc import _check_periods, wrap_difference
from iocgym.agents.protocols import PassiveDynamics, check_transitions, transition_chains
from iocgym.core.pendulum import wrap_periodic


class SVRCloner(ParamsMixin):
    """Behaviour cloning of ``x_t -> x_{t+1}`` with RBF SVRs (Fig. 4.12's baseline).

    Args:
        target: ``"increment"`` (regress ``x_{t+1} - x_t``) or ``"next"`` (regress ``x_{t+1}``).
        C_grid, gamma_grid, epsilon_grid: hyperparameter grids of the cross-validation
            (``gamma`` in units of the standardized inputs).
        cv: number of folds.
        cv_groups: ``"chains"`` (default): folds by trajectory, a trajectory being a run of
            consecutive transitions each starting where the previous one ended (``x_{i+1} ==
            y_i``, as ``Trajectories.transitions()`` stacks them; shuffled input has no runs and
            gives transition-wise folds); ``"none"``: transition-wise shuffled K-fold. With
            fewer trajectories than folds the folds are transition-wise.
        max_cv_samples: transitions used for the search (random subsample; ``None`` = all).
        max_fit_samples: transitions used for the final fit (random subsample; ``None`` = all).
        periods: optional period per state dimension (``None`` = not periodic); predicted
            coordinates with a period are wrapped into ``[0, period)``, as the demonstrations'
            angles are (a benchmark passes e.g. ``(2 pi, None)`` for the pendulum), and with
            ``target="increment"`` their increments are taken modulo the period, in ``[-p/2, p/2)``.
        random_state: seed or ``numpy.random.Generator`` of the subsampling.

    Attributes (after ``fit``): ``models_`` (one fitted SVR pipeline per dimension),
    ``best_params_`` (per dimension), ``n_features_in_``.
    """

    def __init__(
        self,
        target: str = "increment",
        C_grid: Sequence[float] = (1.0, 10.0, 100.0),
        gamma_grid: Sequence[float] = (0.3, 1.0, 3.0),
        epsilon_grid: Sequence[float] = (0.01,),
        cv: int = 3,
        cv_groups: str = "chains",
        max_cv_samples: int | None = 1500,
        max_fit_samples: int | None = 4000,
        periods: Sequence[float | None] | None = None,
        random_state: int | np.random.Generator | None = None,
    ):
        self.target = target
        self.C_grid = C_grid
        self.gamma_grid = gamma_grid
        self.epsilon_grid = epsilon_grid
        self.cv = cv
        self.cv_groups = cv_groups
        self.max_cv_samples = max_cv_samples
        self.max_fit_samples = max_fit_samples
        self.periods = periods
        self.random_state = random_state

    def fit(self, transitions: tuple[np.ndarray, np.ndarray], passive: PassiveDynamics | None = None) -> "SVRCloner":
        """Fit one SVR per state dimension; ``passive`` is ignored (behaviour cloning needs none).
        A fit that raises leaves the previous fit as it was."""
        with keep_previous_fit(self):
            return self._fit(transitions)

    def _fit(self, transitions: tuple[np.ndarray, np.ndarray]) -> "SVRCloner":
        from sklearn.model_selection import GridSearchCV, GroupKFold, KFold
        from sklearn.pipeline import make_pipeline
        from sklearn.preprocessing import StandardScaler
        from sklearn.svm import SVR

        if self.target not in ("increment", "next"):
            raise ValueError(f"target must be 'increment' or 'next', got {self.target!r}")
        for name in ("C_grid", "gamma_grid", "epsilon_grid"):
            grid = np.asarray(getattr(self, name), dtype=np.float64)
            bad = np.any(grid < 0) if name == "epsilon_grid" else np.any(grid <= 0)
            if grid.ndim != 1 or len(grid) == 0 or bad or not np.all(np.isfinite(grid)):
                kind = "non-negative" if name == "epsilon_grid" else "positive"
                raise ValueError(f"{name} must be a non-empty list of {kind} numbers, got {getattr(self, name)}")
        if int(self.cv) != self.cv or self.cv < 2:
            raise ValueError(f"cv must be an integer >= 2, got {self.cv}")
        if self.cv_groups not in ("chains", "none"):
            raise ValueError(f"cv_groups must be 'chains' or 'none', got {self.cv_groups!r}")
        for name in ("max_cv_samples", "max_fit_samples"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or int(v) != v or v < 1):
                raise ValueError(f"{name} must be a positive integer or None, got {v!r}")
        X, Y = check_transitions(transitions)
        wrap_periodic(X[:1], self.periods)  # a wrong periods fails here, not after the search
        n_cv = len(X) if self.max_cv_samples is None else min(len(X), int(self.max_cv_samples))
        if n_cv < 2 * self.cv:
            raise ValueError(f"need at least {2 * self.cv} transitions for {self.cv}-fold cross-validation, got {n_cv}"
                             + ("" if n_cv == len(X) else f" (max_cv_samples={self.max_cv_samples} of {len(X)})"))
        rng = np.random.default_rng(self.random_state)
        T = Y - X if self.target == "increment" else Y
        if self.target == "increment" and self.periods is not None:
            # the increment of a wrapped coordinate is taken across the cut (+0.2 rad, not -2 pi + 0.2);
            # only where it is more than half a period, so other increments keep their exact values
            periods = _check_periods(self.periods, X.shape[1])
            half = np.where(np.isnan(periods), np.inf, periods / 2)
            T = np.where(np.abs(T) > half, wrap_difference(Y, X, periods), T)
        cv_idx = rng.permutation(len(X))[:n_cv]
        fit_idx = rng.permutation(len(X))[: None if self.max_fit_samples is None else int(self.max_fit_samples)]
        grid = {"svr__C": list(self.C_grid), "svr__gamma": list(self.gamma_grid), "svr__epsilon": list(self.epsilon_grid)}
        folds = KFold(n_splits=int(self.cv), shuffle=True, random_state=int(rng.integers(2**31)))
        groups = transition_chains(X, Y)[cv_idx] if self.cv_groups == "chains" else None
        if groups is not None and len(np.unique(groups)) >= int(self.cv):
            folds = GroupKFold(n_splits=int(self.cv))  # sizes balanced; the subsample is already random
        else:
            groups = None
        self.models_: list[Any] = []
        self.best_params_: list[dict[str, float]] = []
        for j in range(X.shape[1]):
            search = GridSearchCV(make_pipeline(StandardScaler(), SVR(kernel="rbf")), grid, cv=folds,
                                  scoring="neg_mean_squared_error")
            search.fit(X[cv_idx], T[cv_idx, j], groups=groups)
            model = make_pipeline(StandardScaler(), SVR(kernel="rbf")).set_params(**search.best_params_)
            model.fit(X[fit_idx], T[fit_idx, j])
            self.models_.append(model)
            self.best_params_.append({k.split("__")[1]: float(v) for k, v in search.best_params_.items()})
        self.n_features_in_ = X.shape[1]
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "models_"):
            raise not_fitted("this SVRCloner is not fitted yet; call fit first")

    def predict_next(self, X: np.ndarray) -> np.ndarray:
        """Predicted ``x_{t+1}`` for ``(n, d)`` states."""
        self._check_fitted()
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"X must have shape (n, {self.n_features_in_}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("X contains NaN or infinite values")
        if len(X) == 0:
            return X.copy()
        out = np.stack([m.predict(X) for m in self.models_], axis=1)
        out = X + out if self.target == "increment" else out
        return wrap_periodic(out, self.periods)

    def predict_trajectory(self, x0: np.ndarray, n_steps: int) -> np.ndarray:
        """Recursive prediction ``(n, n_steps + 1, d)`` from ``(n, d)`` initial states."""
        self._check_fitted()
        if int(n_steps) != n_steps or n_steps < 1:
            raise ValueError(f"n_steps must be a positive integer, got {n_steps}")
        x = np.asarray(x0, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_features_in_:
            raise ValueError(f"x0 must have shape (n, {self.n_features_in_}), got {x.shape}")
        out = np.empty((len(x), int(n_steps) + 1, x.shape[1]))
        out[:, 0] = x
        for t in range(int(n_steps)):
            out[:, t + 1] = self.predict_next(out[:, t])
        return out
