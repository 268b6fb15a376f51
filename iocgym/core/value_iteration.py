"""Vectorized value iteration on a regular grid with interpolated transitions.

This gives the ground-truth optimal cost-to-go of the inverted pendulum (Fig. 4.7b, section
4.7.1: "derived through system discretization and standard value iteration"), greedy expert
rollouts from it, and the cost-to-go of any *learned* state cost ``c(x)`` on the same grid (how
the benchmark turns MaxEnt IOC / GPIRL costs into cost-to-go maps, Fig. 4.9).

The discretization is semi-Lagrangian: every grid state ``s`` and discrete action ``a`` is
propagated through the (deterministic) dynamics, and the successor's value is read by
multilinear interpolation between the ``2^d`` surrounding grid nodes. The transitions are
therefore a sparse ``(S A, S)`` matrix with ``2^d`` entries per row (never a dense ``S x S``
one), and one Bellman backup is a sparse mat-vec plus a min over actions::

    V(s) <- min_a  dt [c(s) + q(a)] + gamma sum_s' P(s' | s, a) V(s').

Axes may be periodic (an angle) or bounded (clamped at the edges). The stage cost is separable
into a state part ``c`` and an action part ``q`` (eq. 2.7: ``C(x) + 1/2 u^T R u``), both scaled
by ``dt`` so the value approximates a time integral.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class GridAxis:
    """One uniformly spaced grid axis.

    A periodic axis holds ``n`` nodes ``low + i (high - low) / n`` (``high`` is the same point
    as ``low``); a bounded one ``n`` nodes from ``low`` to ``high`` inclusive, and values
    outside are clamped to the edge.
    """

    low: float
    high: float
    n: int
    periodic: bool = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.high > self.low):
            raise ValueError(f"a grid axis needs finite low < high, got [{self.low}, {self.high}]")
        n = self.n
        if isinstance(n, (bool, np.bool_)) or np.asarray(n).ndim != 0 or np.asarray(n).dtype.kind not in "iuf" \
                or not np.isfinite(n) or int(n) != n:
            raise ValueError(f"a grid axis needs an integer number of nodes, got {n!r}")
        if n < 2:
            raise ValueError(f"a grid axis needs at least 2 nodes, got {n}")
        if type(n) is not int:
            object.__setattr__(self, "n", int(n))  # 5.0 or np.int64(5) -> 5, as linspace/arange need

    @property
    def nodes(self) -> np.ndarray:
        if self.periodic:
            return self.low + (self.high - self.low) * np.arange(self.n) / self.n
        return np.linspace(self.low, self.high, self.n)

    @property
    def spacing(self) -> float:
        return (self.high - self.low) / (self.n if self.periodic else self.n - 1)

    def locate(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lower node index, upper node index and the fraction towards the upper node."""
        u = (np.asarray(values, dtype=np.float64) - self.low) / self.spacing
        if self.periodic:
            u = np.mod(u, self.n)
            i0 = np.floor(u).astype(np.int64)
            frac = u - i0
            i0 = np.mod(i0, self.n)
            return i0, np.mod(i0 + 1, self.n), frac
        u = np.clip(u, 0.0, self.n - 1)
        i0 = np.minimum(np.floor(u).astype(np.int64), self.n - 2)
        return i0, i0 + 1, u - i0


class Grid:
    """A regular tensor grid over ``d`` axes, with vectorized multilinear interpolation."""

    def __init__(self, axes: Sequence[GridAxis]):
        if not axes:
            raise ValueError("a grid needs at least one axis")
        self.axes = tuple(axes)
        self.shape = tuple(a.n for a in self.axes)
        self.size = int(np.prod(self.shape))
        self.dim = len(self.axes)

    @property
    def points(self) -> np.ndarray:
        """All grid nodes, ``(size, d)``, in C order over the axes."""
        mesh = np.meshgrid(*[a.nodes for a in self.axes], indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def interpolation_weights(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat node indices ``(n, 2^d)`` and multilinear weights ``(n, 2^d)`` for states ``(n, d)``."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f"states must have shape (n, {self.dim}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("states contain NaN or infinite values")
        n = len(X)
        idx = np.zeros((n, 1), dtype=np.int64)
        w = np.ones((n, 1))
        strides = np.cumprod((1,) + self.shape[:0:-1])[::-1]
        for k, axis in enumerate(self.axes):
            lo, hi, frac = axis.locate(X[:, k])
            corner_idx = np.stack([lo, hi], axis=1) * strides[k]  # (n, 2)
            corner_w = np.stack([1.0 - frac, frac], axis=1)
            idx = (idx[:, :, None] + corner_idx[:, None, :]).reshape(n, -1)
            w = (w[:, :, None] * corner_w[:, None, :]).reshape(n, -1)
        return idx, w

    def interpolate(self, values: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Multilinear interpolation of grid ``values`` (``(size,)`` or the grid shape) at ``X``."""
        values = np.asarray(values, dtype=np.float64).ravel()
        if values.shape != (self.size,):
            raise ValueError(f"values must have {self.size} entries, got {values.size}")
        idx, w = self.interpolation_weights(X)
        return np.sum(values[idx] * w, axis=1)


@dataclass
class ValueIterationResult:
    """The fixed point of the Bellman backup on a grid.

    Attributes:
        values: ``(size,)`` cost-to-go at the grid nodes.
        n_iter: number of backups performed.
        residual: the last sup-norm change.
        converged: whether ``residual < tol`` was reached.
    """

    values: np.ndarray
    n_iter: int
    residual: float
    converged: bool


class GridMDP:
    """A deterministic control problem discretized on a grid (semi-Lagrangian value iteration).

    Args:
        grid: the state grid.
        step: vectorized dynamics ``(n, d), (n, m) -> (n, d)``.
        actions: ``(A, m)`` discrete action set (the thesis discretizes the action space too).
        action_cost: ``(A,)`` cost of each action per unit time (eq. 2.7: ``1/2 u^T R u``).
        dt: time step multiplying the stage cost.
        discount: ``gamma`` in ``(0, 1]``; ``< 1`` guarantees convergence.
    """

    def __init__(
        self,
        grid: Grid,
        step: Callable[[np.ndarray, np.ndarray], np.ndarray],
        actions: np.ndarray,
        action_cost: np.ndarray,
        dt: float = 1.0,
        discount: float = 0.99,
    ):
        actions = np.asarray(actions, dtype=np.float64)
        if actions.ndim == 1:
            actions = actions[:, None]
        if actions.ndim != 2 or len(actions) < 1:
            raise ValueError(f"actions must have shape (A, m), got {actions.shape}")
        action_cost = np.asarray(action_cost, dtype=np.float64).ravel()
        if action_cost.shape != (len(actions),):
            raise ValueError(f"action_cost must have shape ({len(actions)},), got {action_cost.shape}")
        if not np.all(np.isfinite(action_cost)):
            raise ValueError(f"action_cost must be finite, got {action_cost!r}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("actions must be finite")
        if not (0.0 < discount <= 1.0):
            raise ValueError(f"discount must lie in (0, 1], got {discount}")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt}")
        self.grid = grid
        self.step = step
        self.actions = actions
        self.action_cost = action_cost
        self.dt = float(dt)
        self.discount = float(discount)
        states = grid.points
        S, A = grid.size, len(actions)
        nxt = step(np.repeat(states, A, axis=0), np.tile(actions, (S, 1)))
        idx, w = grid.interpolation_weights(nxt)
        rows = np.repeat(np.arange(S * A), idx.shape[1])
        #: sparse ``(S A, S)`` transition matrix, row ``s A + a``.
        self.transitions = sp.csr_matrix((w.ravel(), (rows, idx.ravel())), shape=(S * A, S))

    @property
    def states(self) -> np.ndarray:
        """The grid nodes, ``(S, d)``."""
        return self.grid.points

    def _state_cost_values(self, state_cost: np.ndarray | Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        c = state_cost(self.grid.points) if callable(state_cost) else state_cost
        c = np.asarray(c, dtype=np.float64).ravel()
        if c.shape != (self.grid.size,):
            raise ValueError(f"the state cost must give {self.grid.size} grid values, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("the state cost is NaN or infinite at some grid states")
        return c

    def q_values(self, values: np.ndarray, state_cost: np.ndarray) -> np.ndarray:
        """``Q(s, a) = dt [c(s) + q(a)] + gamma E[V(s')]``, shape ``(S, A)``."""
        S, A = self.grid.size, len(self.actions)
        stage = self.dt * (state_cost[:, None] + self.action_cost[None, :])
        return stage + self.discount * (self.transitions @ values).reshape(S, A)

    def solve(
        self,
        state_cost: np.ndarray | Callable[[np.ndarray], np.ndarray],
        tol: float = 1e-6,
        max_iter: int = 20000,
        initial: np.ndarray | None = None,
    ) -> ValueIterationResult:
        """Value iteration to a sup-norm change below ``tol`` (relative to the value range)."""
        c = self._state_cost_values(state_cost)
        V = np.zeros(self.grid.size) if initial is None else np.asarray(initial, dtype=np.float64).ravel().copy()
        residual = np.inf
        n = 0
        for n in range(1, max_iter + 1):
            V_new = self.q_values(V, c).min(axis=1)
            residual = float(np.max(np.abs(V_new - V)))
            V = V_new
            scale = max(1.0, float(np.ptp(V)))
            if residual < tol * scale:
                break
        return ValueIterationResult(values=V, n_iter=n, residual=residual, converged=residual < tol * max(1.0, float(np.ptp(V))))

    def greedy_actions(self, values: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Greedy one-step lookahead on the interpolated values, ``argmin_a dt q(a) + gamma V(step(x, a))``.

        The state part of the stage cost does not depend on the action and is omitted.
        Returns ``(n, m)`` actions from the discrete set.
        """
        X = np.asarray(X, dtype=np.float64)
        n, A = len(X), len(self.actions)
        nxt = self.step(np.repeat(X, A, axis=0), np.tile(self.actions, (n, 1)))
        q = self.dt * self.action_cost[None, :] + self.discount * self.grid.interpolate(values, nxt).reshape(n, A)
        return self.actions[np.argmin(q, axis=1)]

    def rollout(self, values: np.ndarray, X0: np.ndarray, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Greedy rollouts from ``(n, d)`` initial states: ``(n, n_steps + 1, d)`` states, ``(n, n_steps, m)`` actions."""
        X0 = np.asarray(X0, dtype=np.float64)
        if X0.ndim != 2 or X0.shape[1] != self.grid.dim:
            raise ValueError(f"initial states must have shape (n, {self.grid.dim}), got {X0.shape}")
        if n_steps < 1:
            raise ValueError(f"n_steps must be at least 1, got {n_steps}")
        states = np.empty((len(X0), n_steps + 1, X0.shape[1]))
        acts = np.empty((len(X0), n_steps, self.actions.shape[1]))
        states[:, 0] = X0
        for t in range(n_steps):
            acts[:, t] = self.greedy_actions(values, states[:, t])
            states[:, t + 1] = self.step(states[:, t], acts[:, t])
        return states, acts


def cost_to_go_from_cost(
    mdp: GridMDP,
    cost: Callable[[np.ndarray], np.ndarray] | np.ndarray,
    tol: float = 1e-6,
    max_iter: int = 20000,
) -> ValueIterationResult:
    """The cost-to-go of a learned state cost ``c(x)`` on the grid of ``mdp`` (Fig. 4.9).

    ``cost`` is a callable ``(n, d) -> (n,)`` (e.g. a ``CostLearner``'s ``cost``) evaluated at
    the grid nodes, or those values. The action cost, dynamics, discount and discretization are
    those of ``mdp``, i.e. the same value iteration that gives the ground truth. A learned cost
    is only identified up to an additive constant, which shifts the cost-to-go by a constant
    (``c / (1 - gamma)`` for ``gamma < 1``) and changes no greedy decision.
    """
    return mdp.solve(cost, tol=tol, max_iter=max_iter)


def discounted_lqr_value(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, discount: float = 1.0,
                         tol: float = 1e-12, max_iter: int = 100000) -> np.ndarray:
    """The matrix ``P`` of ``V(x) = 1/2 x^T P x`` for ``x' = A x + B u``, stage ``1/2 (x^T Q x + u^T R u)``.

    Discounted Riccati iteration (2.3.2, footnote 6, with ``gamma``)::

        P <- Q + g A^T P A - g^2 A^T P B (R + g B^T P B)^-1 B^T P A.

    Stops when no entry of ``P`` changes by more than ``tol`` relative to ``max(1, max |P|)``.
    Raises a ValueError when the iteration diverges (``sqrt(g) A`` not stabilizable by ``B``)
    or has not converged after ``max_iter`` sweeps.
    """
    A, B, Q, R = (np.atleast_2d(np.asarray(M, dtype=np.float64)) for M in (A, B, Q, R))
    P = Q.copy()
    g = float(discount)
    for _ in range(max_iter):
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging P is reported below
            K = np.linalg.solve(R + g * B.T @ P @ B, g * B.T @ P @ A)
            P_new = Q + g * A.T @ P @ A - g * A.T @ P @ B @ K
        if not np.all(np.isfinite(P_new)):
            raise ValueError("the discounted Riccati iteration diverged: sqrt(discount) A is not stabilizable by B")
        if np.max(np.abs(P_new - P)) < tol * max(1.0, float(np.abs(P_new).max())):
            return P_new
        P = P_new
    raise ValueError(f"the discounted Riccati iteration did not converge in {max_iter} sweeps (tol {tol:g}); "
                     "raise max_iter, or check that sqrt(discount) A is stabilizable by B")
