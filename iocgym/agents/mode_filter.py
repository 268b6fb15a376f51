"""The latent Markov mode filter of thesis 4.6 (eq. 4.16, Fig. 4.6).

The belief ``z_t`` over ``M`` latent task modes is propagated by a transition prior ``T`` and
reweighted by the evidence of the learned cost-to-go of every mode at the new state:

    z_{t+1}  proportional to  (T^T z_t)  (elementwise)  exp(-beta J_i(x_{t+1}))          (eq. 4.16)

Conventions (explicit where the thesis is loose):

* ``T[i, j]`` is the prior probability of switching *from* mode ``i`` *to* mode ``j`` (the thesis's
  wording, "T_ij characterizes a prior possibility of switching from mode i to mode j"), so rows
  sum to one and the prediction is ``T^T z``. The thesis writes ``T z``; the two agree for the
  symmetric ``T`` it uses (4.7.3.2).
* Everything is computed in log space: ``log z' = log(T^T exp(log z - max)) + max - beta J`` then
  normalized by log-sum-exp, so costs up to ``1e4`` (``exp(-1e4)`` underflows to 0 in float64)
  leave a finite, correctly normalized belief. ``+inf`` costs mark impossible modes; NaN and
  ``-inf`` are rejected.
* ``beta`` (``evidence_scale``) scales the evidence, ``exp(-beta J)``; the thesis uses ``beta = 1``.
  A smaller value counts the (strongly correlated) per-step evidence less.
* Special cases (4.6): ``transition="uniform"`` gives ``z_{t+1}`` proportional to
  ``exp(-J(x_{t+1}))``, the instantaneous multi-mode choice of eq. 4.10; ``"identity"`` never
  moves probability between modes (the fixed mode of eq. 4.6 when started one-hot).
* "``T`` can be estimated by counting the occurrences of mode transition given the observation
  model and data" (4.6): :meth:`ModeFilter.fit` counts transitions between the most likely modes
  of consecutive steps (``counting="hard"``) or the expected transitions of the
  forward-backward pairwise posteriors (``counting="soft"``, one Baum-Welch E-step under the
  given ``T``, uniform if none), plus a Dirichlet pseudo-count.

:func:`mode_costs` turns local-model costs ``J_k`` of an ensemble grouped by mode into per-mode
costs by the weighted soft minimum of eq. 4.9, ``J_i = -log sum_{k in i} w_k exp(-J_k)``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from iocgym.agents._params import ParamsMixin, not_fitted

__all__ = ["ModeFilter", "mode_costs", "THESIS_MAIL_TRANSITION"]

THESIS_MAIL_TRANSITION = np.array([[1.0, 0.0, 0.0], [0.0, 0.8, 0.2], [0.0, 0.2, 0.8]])
"""The latent dynamics used throughout the mail delivery experiments (4.7.3.2 A)."""


def _log(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.log(x)


def _logsumexp(a: np.ndarray, axis: int = -1) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(m, axis=axis) + np.log(np.sum(np.exp(a - m), axis=axis))


def _check_costs(costs: np.ndarray, n_modes: int, name: str = "costs") -> np.ndarray:
    c = np.asarray(costs, dtype=np.float64)
    if c.shape[-1:] != (n_modes,):
        raise ValueError(f"{name} must end in the {n_modes} modes, got shape {c.shape}")
    if np.any(np.isnan(c)) or np.any(c == -np.inf):
        raise ValueError(f"{name} must not contain NaN or -inf (+inf marks an impossible mode)")
    return c


def mode_costs(local_costs: np.ndarray, groups: np.ndarray, weights: np.ndarray | None = None,
               n_modes: int | None = None) -> np.ndarray:
    """Per-mode cost-to-go from an ensemble of local models (eq. 4.9 soft minimum per mode).

    Args:
        local_costs: ``(..., K)`` costs ``J_k`` of the K local models.
        groups: ``(K,)`` mode index of every local model (integers in ``[0, n_modes)``).
        weights: ``(K,)`` positive model weights ``w_k`` (default uniform within each mode); they
            are normalized within each mode.
        n_modes: number of modes (default ``groups.max() + 1``).

    Returns:
        ``(..., n_modes)`` with ``J_i = -log sum_{k in mode i} w_k exp(-J_k)``; ``+inf`` for a mode
        without models.
    """
    J = np.asarray(local_costs, dtype=np.float64)
    g = np.asarray(groups)
    if g.ndim != 1 or J.shape[-1:] != g.shape or not np.issubdtype(g.dtype, np.integer) or np.any(g < 0):
        raise ValueError(f"groups must be (K,) non-negative integers matching local_costs (..., K); got {g.shape}, {J.shape}")
    m = int(g.max()) + 1 if n_modes is None else int(n_modes)
    if np.any(g >= m):
        raise ValueError(f"groups must lie in [0, {m})")
    w = np.ones(len(g)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != g.shape or np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise ValueError("weights must be (K,) finite and positive")
    if np.any(np.isnan(J)):
        raise ValueError("local_costs must not contain NaN")
    if J.ndim == 1:  # the real-time path: one state, bincount over the groups
        tot = np.bincount(g, weights=w, minlength=m)
        a = np.log(w / tot[g]) - J
        starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
        if len(starts) == m and np.all(g[starts] == np.arange(m)):  # sorted groups: segment reductions
            mx = np.maximum.reduceat(a, starts)
        else:
            mx = np.full(m, -np.inf)
            np.maximum.at(mx, g, a)
        mx = np.where(np.isfinite(mx), mx, 0.0)
        with np.errstate(divide="ignore"):
            return -(mx + np.log(np.bincount(g, weights=np.exp(a - mx[g]), minlength=m)))
    onehot = g[None, :] == np.arange(m)[:, None]  # (M, K)
    tot = onehot @ w
    logw = np.where(onehot, _log(w)[None] - _log(np.where(tot > 0, tot, 1.0))[:, None], -np.inf)  # (M, K)
    return -_logsumexp(logw + (-J)[..., None, :], axis=-1)


class ModeFilter(ParamsMixin):
    """Recursive Bayesian mode inference with a Markov prior (eq. 4.16, Fig. 4.6).

    Args:
        transition: ``"uniform"``, ``"identity"``, ``"thesis"`` (the 3-mode mail delivery ``T`` of
            4.7.3.2) or an ``(M, M)`` row-stochastic array (``T[i, j]`` = P(mode j next | mode i)).
        n_modes: required for ``"uniform"`` / ``"identity"`` unless :meth:`fit` estimates ``T``.
        initial_belief: ``(M,)`` prior ``z_0`` (normalized; default uniform).
        evidence_scale: ``beta`` in ``exp(-beta J)`` (1 in the thesis).
        counting: ``"hard"`` or ``"soft"``, how :meth:`fit` counts transitions.
        transition_steps: number of updates over which ``T`` applies once; every update uses the
            matrix power ``T^(1 / transition_steps)`` (1 = the literal eq. 4.16; a larger value
            states the prior per unit of time rather than per control step, so a fast control loop
            does not multiply the switching probability). Fractional powers of a non-embeddable
            ``T`` are clipped at 0 and renormalized.
        pseudo_count: Dirichlet pseudo-count added to every entry of the count matrix in :meth:`fit`.

    scikit-learn conventions: the constructor only stores its arguments. :meth:`reset`,
    :meth:`filter` and :meth:`fit` validate them and build the learned attributes from them, and
    :meth:`update` does so on its first call and after ``set_params`` or after a parameter
    attribute was replaced by another object (an identity check, so the real-time update stays
    cheap; an array changed in place is taken by the next :meth:`reset`). ``T`` is the
    ``transition`` parameter until :meth:`fit` estimates it; after a fit, the estimate is used
    (``transition`` is then only the starting point of the next soft-counting fit).

    Attributes (after :meth:`reset`, :meth:`update`, :meth:`filter` or :meth:`fit`):
        transition_: ``(M, M)`` the row-stochastic ``T``; step_transition_: the per-update
        ``T^(1 / transition_steps)``; log_belief_: ``(M,)`` current
        ``log z_t``; belief_ (property): ``z_t``; n_modes_.
    """

    #: the parameters the learned attributes depend on (checked by identity in update)
    _RESOLVE_PARAMS = ("transition", "n_modes", "evidence_scale", "transition_steps")

    def __init__(self, transition: str | np.ndarray = "uniform", n_modes: int | None = None,
                 initial_belief: np.ndarray | Sequence[float] | None = None, evidence_scale: float = 1.0,
                 counting: str = "hard", pseudo_count: float = 1.0, transition_steps: float = 1.0) -> None:
        self.transition = transition
        self.n_modes = n_modes
        self.initial_belief = initial_belief
        self.evidence_scale = evidence_scale
        self.counting = counting
        self.pseudo_count = pseudo_count
        self.transition_steps = transition_steps

    # ------------------------------------------------------------------ set-up
    def _validate_params(self) -> None:
        tr = self.transition
        if isinstance(tr, str) and tr not in ("uniform", "identity", "thesis"):
            raise ValueError(f"transition must be 'uniform', 'identity', 'thesis' or an (M, M) array, got {tr!r}")
        m = self.n_modes
        if m is not None and (isinstance(m, bool) or int(m) != m or m < 1):
            raise ValueError(f"n_modes must be None or a positive integer, got {m!r}")
        if not (np.isfinite(self.evidence_scale) and self.evidence_scale > 0):
            raise ValueError(f"evidence_scale must be positive, got {self.evidence_scale!r}")
        ts = self.transition_steps
        if not (np.isfinite(ts) and ts >= 1):
            raise ValueError(f"transition_steps must be >= 1, got {ts!r}")
        if self.counting not in ("hard", "soft"):
            raise ValueError(f"counting must be 'hard' or 'soft', got {self.counting!r}")
        if not (np.isfinite(self.pseudo_count) and self.pseudo_count >= 0):
            raise ValueError(f"pseudo_count must be >= 0, got {self.pseudo_count!r}")

    def _resolve_transition(self) -> np.ndarray:
        tr = self.transition
        if isinstance(tr, str):
            if tr == "thesis":
                if self.n_modes not in (None, 3):
                    raise ValueError("transition='thesis' is the 3-mode mail delivery T; n_modes must be 3")
                return THESIS_MAIL_TRANSITION.copy()
            if tr not in ("uniform", "identity"):
                raise ValueError(f"transition must be 'uniform', 'identity', 'thesis' or an (M, M) array, got {tr!r}")
            m = self.n_modes
            if m is None or int(m) != m or m < 1:
                raise ValueError(f"n_modes must be a positive integer for transition={tr!r}, got {m!r}")
            m = int(m)
            return np.full((m, m), 1.0 / m) if tr == "uniform" else np.eye(m)
        T = np.asarray(tr, dtype=np.float64)
        if T.ndim != 2 or T.shape[0] != T.shape[1] or T.shape[0] < 1:
            raise ValueError(f"transition must be a square (M, M) array, got shape {T.shape}")
        if self.n_modes is not None and T.shape[0] != self.n_modes:
            raise ValueError(f"transition is {T.shape} but n_modes = {self.n_modes}")
        if not np.all(np.isfinite(T)) or np.any(T < 0) or not np.allclose(T.sum(axis=1), 1.0, atol=1e-8):
            raise ValueError("transition must be finite, non-negative and row-stochastic (rows sum to 1)")
        return T

    def _matrices(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(T normalized, T^(1 / transition_steps))`` (the latter clipped and renormalized)."""
        ts = self.transition_steps
        T = T / T.sum(axis=1, keepdims=True)
        if ts == 1:
            return T, T
        from scipy.linalg import fractional_matrix_power

        P = np.real(fractional_matrix_power(T, 1.0 / float(ts)))
        P = np.clip(P, 0.0, None)
        P[T == 0] = 0.0  # keep impossible switches impossible
        return T, P / P.sum(axis=1, keepdims=True)

    def _resolve(self) -> None:
        """Validate the parameters and build ``transition_`` & co. from them (or from the fitted ``T``)."""
        self._validate_params()
        T = self.__dict__.get("_fitted_transition")
        if T is None:
            if isinstance(self.transition, str) and self.transition in ("uniform", "identity") and self.n_modes is None:
                raise not_fitted("the transition matrix is not set: pass n_modes (or an array) or call fit first")
            T = self._resolve_transition()
        elif self.n_modes is not None and int(self.n_modes) != T.shape[0]:
            raise ValueError(f"the fitted transition has {T.shape[0]} modes but n_modes = {self.n_modes}")
        T, step = self._matrices(T)
        m = T.shape[0]
        lb = self.__dict__.get("log_belief_")
        if lb is None or lb.shape != (m,):  # none yet, or for another number of modes
            lb = self._initial_log_belief(m, None)
        # everything checked: set the learned state together
        self.transition_, self.step_transition_, self.n_modes_, self.log_belief_ = T, step, m, lb
        self._logT = _log(step)
        self._is_uniform = bool(np.allclose(step, 1.0 / m))
        self._mark_resolved(self._RESOLVE_PARAMS)

    def _ready(self) -> None:
        """Resolve unless already resolved for the current parameter objects (identity checks only)."""
        if not self._resolved_for_current(self._RESOLVE_PARAMS):
            self._resolve()

    def _initial_log_belief(self, m: int, belief: np.ndarray | Sequence[float] | None) -> np.ndarray:
        b = self.initial_belief if belief is None else belief
        if b is None:
            return np.full(m, -np.log(m))
        b = np.asarray(b, dtype=np.float64)
        if b.shape != (m,) or not np.all(np.isfinite(b)) or np.any(b < 0) or b.sum() <= 0:
            raise ValueError(f"a belief must be ({m},) finite, non-negative, with a positive sum, got {b!r}")
        return _log(b / b.sum())

    def _reset_belief(self, belief: np.ndarray | Sequence[float] | None) -> None:
        self.log_belief_ = self._initial_log_belief(self.n_modes_, belief)

    def reset(self, belief: np.ndarray | Sequence[float] | None = None) -> "ModeFilter":
        """Restart from ``belief`` (default ``initial_belief``, else uniform); returns ``self``.

        Validates the parameters and rebuilds ``transition_`` & co. from them."""
        self._resolve()
        self._reset_belief(belief)
        return self

    @property
    def belief_(self) -> np.ndarray:
        """The current belief ``z_t`` (sums to 1)."""
        return np.exp(self.log_belief_)

    @property
    def mode_(self) -> int:
        """The most probable mode ``argmax z_t``."""
        return int(np.argmax(self.log_belief_))

    # ------------------------------------------------------------------ filtering
    def predict_log(self, log_belief: np.ndarray) -> np.ndarray:
        """``log(T^T z)`` for ``log z`` of shape ``(..., M)`` (the prediction of eq. 4.16)."""
        self._ready()
        return self._predict_log(log_belief)

    def _predict_log(self, log_belief: np.ndarray) -> np.ndarray:
        lb = np.asarray(log_belief, dtype=np.float64)
        if self._is_uniform:
            return np.full(lb.shape, -np.log(self.n_modes_))
        mx = np.max(lb, axis=-1, keepdims=True)
        with np.errstate(divide="ignore"):
            return np.log(np.exp(lb - mx) @ self.step_transition_) + mx

    def update(self, costs: np.ndarray) -> np.ndarray:
        """One step of eq. 4.16 with the per-mode costs ``J_i(x_{t+1})`` ``(M,)``; returns ``z_{t+1}``."""
        self._ready()  # the real-time per-step call: a full re-check only when a parameter was replaced
        c = _check_costs(costs, self.n_modes_)
        if c.ndim != 1:
            raise ValueError(f"update takes one (M,) cost vector, got shape {c.shape}; use filter for sequences")
        la = self._predict_log(self.log_belief_) - self.evidence_scale * c
        norm = _logsumexp(la)
        if not np.isfinite(norm):
            raise ValueError("every mode has zero posterior probability (all reachable modes have infinite cost)")
        self.log_belief_ = la - norm
        return np.exp(self.log_belief_)

    def filter(self, costs: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        """Beliefs ``(n, M)`` after each of ``n`` cost vectors ``(n, M)``, from ``belief`` (default the
        initial belief); leaves the filter at the last belief."""
        self._resolve()
        c = _check_costs(costs, self.n_modes_)
        if c.ndim != 2:
            raise ValueError(f"costs must have shape (n, {self.n_modes_}), got {c.shape}")
        self._reset_belief(belief)
        out = np.empty_like(c)
        for t in range(len(c)):  # a recursion: each step needs the previous belief
            out[t] = self.update(c[t])
        return out

    # ------------------------------------------------------------------ estimation of T
    def _forward_backward(self, c: np.ndarray, logT: np.ndarray, log_z0: np.ndarray) -> np.ndarray:
        """Expected transition counts ``(M, M)`` of one sequence (pairwise posteriors) under the
        per-update ``log T`` and the initial ``log z_0``. Here ``costs[0]`` is the evidence of
        the first state itself (``z_0`` is its prior, no transition before it), while
        :meth:`filter` predicts before its first update; the counts are over the ``n - 1``
        transitions between the given costs either way."""
        n, m = c.shape
        le = -self.evidence_scale * c
        la = np.empty((n, m))
        la[0] = log_z0 + le[0]
        la[0] -= _logsumexp(la[0])
        for t in range(1, n):
            la[t] = _logsumexp(la[t - 1][:, None] + logT, axis=0) + le[t]
            la[t] -= _logsumexp(la[t])
        lb = np.zeros((n, m))
        for t in range(n - 2, -1, -1):
            lb[t] = _logsumexp(logT + (le[t + 1] + lb[t + 1])[None], axis=1)
            lb[t] -= _logsumexp(lb[t])
        xi = la[:-1, :, None] + logT[None] + (le[1:] + lb[1:])[:, None, :]  # (n-1, M, M)
        xi -= _logsumexp(xi.reshape(n - 1, -1), axis=1)[:, None, None]
        return np.exp(xi).sum(axis=0)

    def _prior_transition(self, m: int) -> np.ndarray:
        """The ``T`` soft counting starts from: the ``transition`` parameter, uniform when it needs an
        ``n_modes`` that is not given (never a previous fit's estimate)."""
        if isinstance(self.transition, str) and self.transition in ("uniform", "identity") and self.n_modes is None:
            return np.full((m, m), 1.0 / m)
        T = self._resolve_transition()
        if T.shape != (m, m):
            raise ValueError(f"transition is {T.shape} but cost_sequences have {m} modes")
        return T

    def fit(self, cost_sequences: Sequence[np.ndarray] | np.ndarray) -> "ModeFilter":
        """Estimate ``T`` by counting mode transitions in sequences of per-mode costs (4.6).

        Args:
            cost_sequences: a list of ``(n_s, M)`` arrays (or one ``(S, n, M)`` array), the costs
                ``J_i(x_t)`` of every mode along demonstrations.

        ``counting="hard"`` counts ``argmin_i J_i(x_t) -> argmin_i J_i(x_{t+1})``; ``"soft"`` sums the
        forward-backward pairwise posteriors under the ``transition`` parameter (uniform if it
        needs an ``n_modes`` that is not given) from ``initial_belief``, so a refit on the same
        data gives the same ``T``. Each count row gets ``pseudo_count`` per entry and is
        normalized. Resets the belief.
        """
        self._validate_params()
        seqs = [np.asarray(s, dtype=np.float64) for s in cost_sequences]
        if not seqs or any(s.ndim != 2 or len(s) < 2 for s in seqs):
            raise ValueError("cost_sequences must be a non-empty list of (n, M) arrays with n >= 2")
        m = seqs[0].shape[1]
        seqs = [_check_costs(s, m, "cost_sequences") for s in seqs]
        if self.n_modes is not None and int(self.n_modes) != m:
            raise ValueError(f"cost_sequences have {m} modes but n_modes = {self.n_modes}")
        log_z0 = self._initial_log_belief(m, None)  # refuses a wrong initial_belief before anything is counted
        counts = np.full((m, m), float(self.pseudo_count))
        if self.counting == "hard":
            for s in seqs:
                z = np.argmin(s, axis=1)
                np.add.at(counts, (z[:-1], z[1:]), 1.0)
        else:
            logT = _log(self._matrices(self._prior_transition(m))[1])
            for s in seqs:
                counts += self._forward_backward(s, logT, log_z0)
        rows = counts.sum(axis=1, keepdims=True)
        if np.any(rows <= 0):
            raise ValueError("a mode never occurs and pseudo_count is 0: its row of T is undefined")
        self._fitted_transition = counts / rows
        self.reset()
        return self
