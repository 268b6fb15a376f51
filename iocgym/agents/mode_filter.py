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
  current ``T``), plus a Dirichlet pseudo-count.

:func:`mode_costs` turns local-model costs ``J_k`` of an ensemble grouped by mode into per-mode
costs by the weighted soft minimum of eq. 4.9, ``J_i = -log sum_{k in i} w_k exp(-J_k)``.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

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


class ModeFilter:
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

    Attributes:
        transition_: ``(M, M)`` the row-stochastic ``T``; step_transition_: the per-update
        ``T^(1 / transition_steps)``; log_belief_: ``(M,)`` current
        ``log z_t``; belief_ (property): ``z_t``; n_modes_.
    """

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
        if not isinstance(transition, str) or transition == "thesis" or n_modes is not None:
            self._set_transition(self._resolve_transition())
            self.reset()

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

    def _set_transition(self, T: np.ndarray) -> None:
        self._validate_params()
        ts = self.transition_steps
        self.transition_ = T / T.sum(axis=1, keepdims=True)
        self.n_modes_ = T.shape[0]
        if ts == 1:
            self.step_transition_ = self.transition_
        else:
            from scipy.linalg import fractional_matrix_power

            P = np.real(fractional_matrix_power(self.transition_, 1.0 / float(ts)))
            P = np.clip(P, 0.0, None)
            P[self.transition_ == 0] = 0.0  # keep impossible switches impossible
            self.step_transition_ = P / P.sum(axis=1, keepdims=True)
        self._logT = _log(self.step_transition_)
        self._is_uniform = bool(np.allclose(self.step_transition_, 1.0 / self.n_modes_))

    def _check_ready(self) -> None:
        if not hasattr(self, "transition_"):
            raise ValueError("the transition matrix is not set: pass n_modes (or an array) or call fit first")

    def reset(self, belief: np.ndarray | Sequence[float] | None = None) -> "ModeFilter":
        """Restart from ``belief`` (default ``initial_belief``, else uniform); returns ``self``."""
        self._check_ready()
        m = self.n_modes_
        b = self.initial_belief if belief is None else belief
        if b is None:
            self.log_belief_ = np.full(m, -np.log(m))
            return self
        b = np.asarray(b, dtype=np.float64)
        if b.shape != (m,) or not np.all(np.isfinite(b)) or np.any(b < 0) or b.sum() <= 0:
            raise ValueError(f"a belief must be ({m},) finite, non-negative, with a positive sum, got {b!r}")
        self.log_belief_ = _log(b / b.sum())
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
        lb = np.asarray(log_belief, dtype=np.float64)
        if self._is_uniform:
            return np.full(lb.shape, -np.log(self.n_modes_))
        mx = np.max(lb, axis=-1, keepdims=True)
        with np.errstate(divide="ignore"):
            return np.log(np.exp(lb - mx) @ self.step_transition_) + mx

    def update(self, costs: np.ndarray) -> np.ndarray:
        """One step of eq. 4.16 with the per-mode costs ``J_i(x_{t+1})`` ``(M,)``; returns ``z_{t+1}``."""
        self._check_ready()  # no parameter re-check here: this is the real-time per-step call
        c = _check_costs(costs, self.n_modes_)
        if c.ndim != 1:
            raise ValueError(f"update takes one (M,) cost vector, got shape {c.shape}; use filter for sequences")
        la = self.predict_log(self.log_belief_) - self.evidence_scale * c
        norm = _logsumexp(la)
        if not np.isfinite(norm):
            raise ValueError("every mode has zero posterior probability (all reachable modes have infinite cost)")
        self.log_belief_ = la - norm
        return np.exp(self.log_belief_)

    def filter(self, costs: np.ndarray, belief: np.ndarray | None = None) -> np.ndarray:
        """Beliefs ``(n, M)`` after each of ``n`` cost vectors ``(n, M)``, from ``belief`` (default the
        initial belief); leaves the filter at the last belief."""
        self._check_ready()
        self._validate_params()
        c = _check_costs(costs, self.n_modes_)
        if c.ndim != 2:
            raise ValueError(f"costs must have shape (n, {self.n_modes_}), got {c.shape}")
        self.reset(belief)
        out = np.empty_like(c)
        for t in range(len(c)):  # a recursion: each step needs the previous belief
            out[t] = self.update(c[t])
        return out

    # ------------------------------------------------------------------ estimation of T
    def _forward_backward(self, c: np.ndarray) -> np.ndarray:
        """Expected transition counts ``(M, M)`` of one sequence (pairwise posteriors)."""
        n, m = c.shape
        logT = self._logT
        le = -self.evidence_scale * c
        la = np.empty((n, m))
        la[0] = self.log_belief_ + le[0]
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

    def fit(self, cost_sequences: Sequence[np.ndarray] | np.ndarray) -> "ModeFilter":
        """Estimate ``T`` by counting mode transitions in sequences of per-mode costs (4.6).

        Args:
            cost_sequences: a list of ``(n_s, M)`` arrays (or one ``(S, n, M)`` array), the costs
                ``J_i(x_t)`` of every mode along demonstrations.

        ``counting="hard"`` counts ``argmin_i J_i(x_t) -> argmin_i J_i(x_{t+1})``; ``"soft"`` sums the
        forward-backward pairwise posteriors under the current ``T`` (uniform if none was given).
        Each count row gets ``pseudo_count`` per entry and is normalized.
        """
        self._validate_params()
        seqs = [np.asarray(s, dtype=np.float64) for s in cost_sequences]
        if not seqs or any(s.ndim != 2 or len(s) < 2 for s in seqs):
            raise ValueError("cost_sequences must be a non-empty list of (n, M) arrays with n >= 2")
        m = seqs[0].shape[1]
        seqs = [_check_costs(s, m, "cost_sequences") for s in seqs]
        if self.n_modes is not None and int(self.n_modes) != m:
            raise ValueError(f"cost_sequences have {m} modes but n_modes = {self.n_modes}")
        counts = np.full((m, m), float(self.pseudo_count))
        if self.counting == "hard":
            for s in seqs:
                z = np.argmin(s, axis=1)
                np.add.at(counts, (z[:-1], z[1:]), 1.0)
        else:
            if not hasattr(self, "transition_") or self.n_modes_ != m:
                self._set_transition(np.full((m, m), 1.0 / m))
            self.reset()
            for s in seqs:
                counts += self._forward_backward(s)
        rows = counts.sum(axis=1, keepdims=True)
        if np.any(rows <= 0):
            raise ValueError("a mode never occurs and pseudo_count is 0: its row of T is undefined")
        self._set_transition(counts / rows)
        self.reset()
        return self
