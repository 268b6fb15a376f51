"""Expert demonstrations of the inverted pendulum (section 4.7.1).

The expert is the greedy policy of the optimal cost-to-go from value iteration on the
discretized state and action space (Fig. 4.7b); rollouts use the continuous-state dynamics of
:class:`iocgym.core.pendulum.PendulumModel`. Defaults follow 4.7.1: 200 trajectories of 100
steps, 150 for training and 50 held out, additive sensor noise of standard deviation 0.02 on
the training states only.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from iocgym.core.pendulum import TWO_PI, PendulumModel, pendulum_mdp, wrap_angle
from iocgym.core.value_iteration import GridMDP, ValueIterationResult
from iocgym.datasets.trajectories import Trajectories


@dataclass
class PendulumExpert:
    """The value-iteration expert: the grid problem and its solution."""

    model: PendulumModel
    mdp: GridMDP
    solution: ValueIterationResult

    def cost_to_go(self, X: np.ndarray) -> np.ndarray:
        """The optimal cost-to-go ``V*`` interpolated at ``(n, 2)`` states (Fig. 4.7b)."""
        return self.mdp.grid.interpolate(self.solution.values, X)

    def rollout(self, X0: np.ndarray, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Greedy expert rollouts: ``(n, n_steps + 1, 2)`` states and ``(n, n_steps, 1)`` torques."""
        return self.mdp.rollout(self.solution.values, X0, n_steps)


def solve_pendulum(
    model: PendulumModel | None = None,
    n_angle: int = 102,
    n_velocity: int = 101,
    n_actions: int = 11,
    discount: float = 0.99,
    tol: float = 1e-7,
) -> PendulumExpert:
    """Value iteration for the pendulum (Fig. 4.7b); see :func:`iocgym.core.pendulum.pendulum_mdp`."""
    model = model or PendulumModel()
    mdp = pendulum_mdp(model, n_angle=n_angle, n_velocity=n_velocity, n_actions=n_actions, discount=discount)
    solution = mdp.solve(model.state_cost, tol=tol)
    if not solution.converged:
        raise ValueError(f"value iteration did not converge (residual {solution.residual:.3g})")
    return PendulumExpert(model=model, mdp=mdp, solution=solution)


def pendulum_demonstrations(
    n_demos: int = 200,
    n_steps: int = 100,
    n_train: int = 150,
    sensor_noise: float = 0.02,
    velocity_range: float | None = None,
    expert: PendulumExpert | None = None,
    rng: np.random.Generator | int | None = None,
) -> tuple[Trajectories, Trajectories]:
    """Generate ``(train, test)`` expert demonstrations of the pendulum (section 4.7.1).

    Initial states are uniform over ``[0, 2 pi) x [-velocity_range, velocity_range]``
    (default: the model's ``max_speed``, the whole state space of Fig. 4.7b). Each
    demonstration has ``n_steps + 1`` states (``n_steps`` transitions); angles are wrapped into
    ``[0, 2 pi)``. The first ``n_train`` demonstrations get additive Gaussian sensor noise of
    standard deviation ``sensor_noise`` on both coordinates (the angle is then wrapped again);
    the held-out ones are noise-free. ``extras["clean_states"]`` keeps the noise-free states of
    the training set; ``actions`` holds the expert torques.
    """
    n_demos = _whole("n_demos", n_demos)
    if n_demos < 2:
        raise ValueError(f"n_demos must be an integer >= 2, got {n_demos}")
    n_train = _whole("n_train", n_train)
    if not 1 <= n_train < n_demos:
        raise ValueError(f"n_train must be between 1 and n_demos - 1 = {n_demos - 1}, got {n_train}")
    n_steps = _whole("n_steps", n_steps)
    if n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps}")
    if not (_is_real(sensor_noise) and np.isfinite(sensor_noise) and sensor_noise >= 0):
        raise ValueError(f"sensor_noise must be a non-negative number, got {sensor_noise!r}")
    if velocity_range is not None and not (_is_real(velocity_range) and np.isfinite(velocity_range)
                                           and velocity_range >= 0):
        raise ValueError(f"velocity_range must be a non-negative number, got {velocity_range!r}")
    rng = np.random.default_rng(rng)
    expert = expert or solve_pendulum()
    model = expert.model
    vmax = velocity_range if velocity_range is not None else (model.max_speed or 10.0)
    if not (np.isfinite(vmax) and vmax >= 0):
        raise ValueError(f"velocity_range must be a non-negative number, got {vmax}")
    X0 = np.stack([rng.uniform(0.0, TWO_PI, n_demos), rng.uniform(-vmax, vmax, n_demos)], axis=1)
    states, actions = expert.rollout(X0, int(n_steps))
    train_idx, test_idx = np.arange(n_train), np.arange(n_train, n_demos)
    clean = states[train_idx]
    noisy = clean + sensor_noise * rng.standard_normal(clean.shape)
    noisy[..., 0] = wrap_angle(noisy[..., 0])
    common = dict(dt=model.dt)
    train = Trajectories(states=noisy, actions=actions[train_idx], extras={"clean_states": clean}, **common)
    test = Trajectories(states=states[test_idx], actions=actions[test_idx], **common)
    return train, test


def _is_real(value) -> bool:
    """A real number (Python, numpy scalar or 0-d array), not a bool, string or None."""
    if value is None or isinstance(value, (str, bytes, bool, np.bool_)):
        return False
    arr = np.asarray(value)
    return arr.ndim == 0 and arr.dtype.kind in "iuf"


def _whole(name: str, value) -> int:
    """An integer count, also given as a whole-number float (``6.0``); else a ValueError."""
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
        return int(value)
    if _is_real(value) and np.isfinite(value) and float(value).is_integer():
        return int(value)
    raise ValueError(f"{name} must be an integer, got {value!r}")


def wrapped_transitions(traj: Trajectories, max_jump: float = np.pi) -> tuple[np.ndarray, np.ndarray]:
    """``(x_t, x_{t+1})`` pairs of pendulum demonstrations, without those crossing the angle cut.

    The angle is wrapped into ``[0, 2 pi)`` (as the thesis truncates it) so Euclidean distance
    is meaningful; a transition whose angle jumps by more than ``max_jump`` crosses the cut at
    ``0 = 2 pi`` and is dropped.
    """
    X, Y = traj.transitions()
    keep = np.abs(Y[:, 0] - X[:, 0]) <= max_jump
    return X[keep], Y[keep]
