"""Inverted pendulum dynamics of section 4.7.1 (pure numpy), shared by the environment, the
value-iteration ground truth and the demonstration generator.

The state is ``x = (theta, omega)``: the angle ``theta`` in ``[0, 2 pi)`` measured from the
hanging position (upright at ``theta = pi``) and the angular velocity ``omega``. The input is
a torque ``u`` in ``[-max_torque, max_torque]``. Continuous dynamics::

    I omega_dot = u - b omega - m g l sin(theta),   I = m l^2.

Discretization (a documented choice; the thesis does not state one): **semi-implicit
(symplectic) Euler** with ``dt = 0.05`` s,

    omega' = omega + dt (u - b omega - m g l sin theta) / I,   theta' = wrap(theta + dt omega').

It is control-affine with a constant gain, ``x' = f(x) + B u`` (eq. 2.6 / 4.1), with
``B = (dt^2 / I, dt / I)^T``, which is what a linearly-solvable IOC learner is told. The
author's code used explicit Euler with ``dt = 0.01`` s; explicit Euler gains energy at every
step (a factor ``1 + (omega_n dt)^2``), and 100 steps of 0.01 s (1 s) are too short to swing
the pendulum up, so 100 steps of 0.05 s (5 s) are used here; ``integrator="euler"`` and
``dt=0.01`` restore the author's setting. The velocity is clipped to ``[-max_speed,
max_speed]`` (as gymnasium's ``Pendulum-v1`` does); the affine form holds away from the clip.

Costs: the state cost of eq. 4.17, ``C(x) = 1/2 (theta - pi)^2``, and the control penalty of
eq. 2.7, ``1/2 R u^2``. Following eq. 2.12 (``Sigma_0 = R^-1`` in the input space), the passive
noise covariance a learner is given is ``R^-1``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Sequence

import numpy as np

TWO_PI = 2.0 * np.pi


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """Wrap angles into ``[0, 2 pi)`` (the thesis truncates the angle so Euclidean distance is defined)."""
    out = np.mod(theta, TWO_PI)
    # np.mod can return 2 pi for tiny negative inputs through rounding.
    return np.where(out >= TWO_PI, 0.0, out)


def angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed shortest angular difference ``a - b`` in ``[-pi, pi)``."""
    return np.mod(np.asarray(a) - np.asarray(b) + np.pi, TWO_PI) - np.pi


def wrap_periodic(X: np.ndarray, periods: Sequence[float | None] | None) -> np.ndarray:
    """Wrap the columns of ``X`` that have a period into ``[0, period)``; ``None`` leaves ``X`` as is."""
    if periods is None:
        return X
    if len(periods) != X.shape[1]:
        raise ValueError(f"periods must name one period (or None) per state dimension ({X.shape[1]}), got {periods!r}")
    X = X.copy()
    for j, p in enumerate(periods):
        if p is not None:
            if not (np.isfinite(p) and p > 0):
                raise ValueError(f"a period must be a positive number or None, got {p!r}")
            X[:, j] = np.mod(X[:, j], p)
    return X


@dataclass(frozen=True)
class PendulumModel:
    """The inverted pendulum of section 4.7.1 and its costs (eq. 4.17, eq. 2.7).

    Attributes:
        mass: ``m`` in kg (1.0).
        length: ``l`` in m (0.5); point mass at the tip, ``I = m l^2``.
        damping: ``b`` in N m s / rad (0.1).
        gravity: ``g`` in m / s^2 (9.81).
        dt: time step in s (0.05).
        max_torque: torque bound (5.0); inputs are clipped to it by :meth:`step`.
        max_speed: velocity clip in rad / s (10.0); ``None`` disables it.
        control_weight: ``R`` of the control penalty ``1/2 R u^2`` (0.1).
        integrator: ``"semi-implicit"`` (default) or ``"euler"`` (explicit, the author's).
    """

    mass: float = 1.0
    length: float = 0.5
    damping: float = 0.1
    gravity: float = 9.81
    dt: float = 0.05
    max_torque: float = 5.0
    max_speed: float | None = 10.0
    control_weight: float = 0.1
    integrator: str = "semi-implicit"

    def __post_init__(self) -> None:
        for name in ("mass", "length", "gravity", "dt", "max_torque", "control_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        if not (np.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"damping must be a non-negative finite number, got {self.damping}")
        if self.max_speed is not None and not (np.isfinite(self.max_speed) and self.max_speed > 0):
            raise ValueError(f"max_speed must be positive or None, got {self.max_speed}")
        if self.integrator not in ("semi-implicit", "euler"):
            raise ValueError(f"integrator must be 'semi-implicit' or 'euler', got {self.integrator!r}")

    # ------------------------------------------------------------------ structure
    state_dim: ClassVar[int] = 2
    action_dim: ClassVar[int] = 1

    @property
    def inertia(self) -> float:
        """``I = m l^2``."""
        return self.mass * self.length**2

    @property
    def goal(self) -> np.ndarray:
        """The upright state ``(pi, 0)``."""
        return np.array([np.pi, 0.0])

    @property
    def B(self) -> np.ndarray:
        """The constant control gain of ``x' = f(x) + B u`` (eq. 2.6), shape ``(2, 1)``."""
        k = self.dt / self.inertia
        if self.integrator == "euler":
            return np.array([[0.0], [k]])
        return np.array([[self.dt * k], [k]])

    @property
    def noise_cov(self) -> np.ndarray:
        """The passive noise covariance in the input space, ``Sigma_0 = R^-1`` (eq. 2.12), ``(1, 1)``."""
        return np.array([[1.0 / self.control_weight]])

    # ------------------------------------------------------------------ dynamics
    def _check_states(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 2:
            raise ValueError(f"states must have shape (n, 2) (angle, velocity), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("states contain NaN or infinite values")
        return X

    def _check_actions(self, U: np.ndarray, n: int) -> np.ndarray:
        U = np.asarray(U, dtype=np.float64)
        if U.ndim == 1:
            U = U[:, None]
        if U.ndim != 2 or U.shape[1] != 1 or U.shape[0] not in (1, n):
            raise ValueError(f"actions must have shape ({n}, 1) or ({n},), got {U.shape}")
        if not np.all(np.isfinite(U)):
            raise ValueError("actions contain NaN or infinite values")
        return np.broadcast_to(U, (n, 1))

    def acceleration(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``omega_dot = (u - b omega - m g l sin theta) / I`` for ``(n, 2)`` states, ``(n, 1)`` torques."""
        X = self._check_states(X)
        U = self._check_actions(U, len(X))
        gravity_torque = self.mass * self.gravity * self.length * np.sin(X[:, 0])
        return (U[:, 0] - self.damping * X[:, 1] - gravity_torque) / self.inertia

    def step(self, X: np.ndarray, U: np.ndarray, clip_action: bool = True) -> np.ndarray:
        """One time step for ``(n, 2)`` states and ``(n, 1)`` torques -> ``(n, 2)`` next states."""
        X = self._check_states(X)
        U = self._check_actions(U, len(X))
        if clip_action:
            U = np.clip(U, -self.max_torque, self.max_torque)
        omega_dot = self.acceleration(X, U)
        omega_next = X[:, 1] + self.dt * omega_dot
        if self.max_speed is not None:
            omega_next = np.clip(omega_next, -self.max_speed, self.max_speed)
        if self.integrator == "euler":
            theta_next = X[:, 0] + self.dt * X[:, 1]
        else:
            theta_next = X[:, 0] + self.dt * omega_next
        return np.stack([wrap_angle(theta_next), omega_next], axis=1)

    def passive(self, X: np.ndarray) -> np.ndarray:
        """The passive dynamics ``f(x)`` (``u = 0``) of eq. 4.1, ``(n, 2) -> (n, 2)``."""
        X = self._check_states(X)
        return self.step(X, np.zeros((len(X), 1)))

    def passive_jacobian(self, X: np.ndarray) -> np.ndarray:
        """``df/dx`` of the passive dynamics (away from the velocity clip), ``(n, 2, 2)``."""
        X = self._check_states(X)
        k = self.dt / self.inertia
        dw_dtheta = -k * self.mass * self.gravity * self.length * np.cos(X[:, 0])
        dw_domega = np.full(len(X), 1.0 - k * self.damping)
        J = np.zeros((len(X), 2, 2))
        J[:, 1, 0] = dw_dtheta
        J[:, 1, 1] = dw_domega
        if self.integrator == "euler":
            J[:, 0, 0] = 1.0
            J[:, 0, 1] = self.dt
        else:
            J[:, 0, 0] = 1.0 + self.dt * dw_dtheta
            J[:, 0, 1] = self.dt * dw_domega
        return J

    # ------------------------------------------------------------------ costs
    def state_cost(self, X: np.ndarray) -> np.ndarray:
        """Eq. 4.17: ``C(x) = 1/2 (theta - pi)^2`` with ``theta`` in ``[0, 2 pi)``, ``(n, 2) -> (n,)``."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 2:
            raise ValueError(f"states must have shape (n, 2), got {X.shape}")
        return 0.5 * (wrap_angle(X[:, 0]) - np.pi) ** 2

    def control_cost(self, U: np.ndarray) -> np.ndarray:
        """The control penalty of eq. 2.7, ``1/2 R u^2``, ``(n, 1) or (n,) -> (n,)``."""
        U = np.asarray(U, dtype=np.float64)
        if U.ndim == 2:
            U = U[:, 0]
        return 0.5 * self.control_weight * U**2

    def trajectory_cost(self, states: np.ndarray) -> np.ndarray:
        """Accumulated state cost (eq. 4.17) of ``(N, T, 2)`` trajectories, ``sum_t dt C(x_t)``, ``(N,)``."""
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 3 or states.shape[2] != 2:
            raise ValueError(f"trajectories must have shape (N, T, 2), got {states.shape}")
        return self.dt * self.state_cost(states.reshape(-1, 2)).reshape(states.shape[:2]).sum(axis=1)

    def implied_control(self, X: np.ndarray, X_next: np.ndarray) -> np.ndarray:
        """The least-squares input ``u = B^+ (x' - f(x))`` explaining a transition, ``(n, 1)``."""
        X = self._check_states(X)
        X_next = self._check_states(X_next)
        delta = X_next - self.passive(X)
        delta[:, 0] = angle_difference(X_next[:, 0], self.passive(X)[:, 0])
        return delta @ np.linalg.pinv(self.B).T


def pendulum_mdp(
    model: PendulumModel,
    n_angle: int = 102,
    n_velocity: int = 101,
    n_actions: int = 11,
    discount: float = 0.99,
):
    """The discretized pendulum of Fig. 4.7b for :class:`iocgym.core.value_iteration.GridMDP`.

    Angle axis periodic over ``[0, 2 pi)`` (``n_angle`` nodes), velocity axis over
    ``[-max_speed, max_speed]`` (``n_velocity`` nodes; 10 rad/s when ``max_speed`` is None),
    ``n_actions`` torques evenly spaced in ``[-max_torque, max_torque]`` with cost
    ``1/2 R u^2``, stage cost ``dt [C(x) + 1/2 R u^2]`` and discount ``gamma`` per step. The
    defaults (102 x 101) contain the 51 x 51 test grid of Fig. 4.10 as every other node.
    """
    from iocgym.core.value_iteration import Grid, GridAxis, GridMDP

    if n_actions < 2:
        raise ValueError(f"n_actions must be at least 2, got {n_actions}")
    vmax = model.max_speed if model.max_speed is not None else 10.0
    grid = Grid([GridAxis(0.0, TWO_PI, n_angle, periodic=True), GridAxis(-vmax, vmax, n_velocity)])
    actions = np.linspace(-model.max_torque, model.max_torque, n_actions)[:, None]
    return GridMDP(grid, model.step, actions, model.control_cost(actions), dt=model.dt, discount=discount)
