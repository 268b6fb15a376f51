"""``iocgym/InvertedPendulum-v0``: the inverted pendulum of thesis section 4.7.1 (Fig. 4.7a)."""

from __future__ import annotations

import dataclasses
from numbers import Real

from iocgym._gl import default_mujoco_gl
default_mujoco_gl()

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from iocgym.core.pendulum import TWO_PI, PendulumModel, wrap_angle
from iocgym.envs._checks import check_action, check_render_args, finite_float, reset_options
from iocgym.envs._rendering import state_without_renderer

ASSET = Path(__file__).parent / "assets" / "inverted_pendulum.xml"


class InvertedPendulumEnv(gym.Env):
    """Swing up and balance a torque-limited pendulum (section 4.7.1, eq. 4.17).

    ## Description
    :class:`iocgym.core.pendulum.PendulumModel` (m = 1 kg, l = 0.5 m, b = 0.1 N m s/rad,
    g = 9.81 m/s^2, semi-implicit Euler with dt = 0.05 s by default; any model field can be
    overridden by keyword, e.g. ``gym.make(..., dt=0.01, integrator="euler")``).

    ## Action space
    ``Box(-max_torque, max_torque, (1,), float64)``: the torque ``u`` (N m, ``max_torque`` = 5;
    out-of-range torques are clipped, NaN or infinite ones raise a ``ValueError``).

    ## Observation space
    ``Box([0, -max_speed], [2 pi, max_speed], (2,), float64)``:

    | index | observation | unit |
    | --- | --- | --- |
    | 0 | angle theta from the hanging position (upright at pi), in [0, 2 pi) | rad |
    | 1 | angular velocity omega, in [-max_speed, max_speed] (``max_speed`` = 10) | rad/s |

    ## Rewards
    ``-(C(x) + 1/2 R u^2)`` with ``C(x) = 1/2 (theta - pi)^2`` (eq. 4.17) and the control
    penalty of eq. 2.7 (``R = control_weight``, 0.1), evaluated at the state before the step.

    ## Noise
    ``control_noise`` (default 0, deterministic) scales torque noise drawn from
    ``N(0, Sigma_0)``, ``Sigma_0 = R^-1`` (eq. 2.12 / 4.1), from the env's ``np_random``.

    ## Episode end
    Never terminates; the registration truncates at 100 steps (the demonstrations' length in 4.7.1).

    ## Starting state and reset options
    Uniform over ``[0, 2 pi) x [-init_speed, init_speed]``; ``options={"state": (theta, omega)}``
    sets the initial state (``|omega| <= max_speed``).

    ## Info
    After ``reset``: ``state_cost`` (``C(x_0)``). After ``step``: ``state_cost`` and
    ``control_cost`` (the reward's two terms, of the state and torque before the step: the
    reward is minus their sum) and ``torque`` (the clipped torque, N m).

    ## What an IOC learner may know (eq. 4.1)
    :meth:`passive_f` (``f(x)``, ``u = 0``), :attr:`B` and :attr:`noise_cov` (``Sigma_0``, in the
    input space), :attr:`dt`; a benchmark wraps them in :class:`iocgym.agents.PassiveDynamics`.

    ## Arguments
    | Parameter | Default | Meaning |
    | --- | --- | --- |
    | ``render_mode``, ``width``, ``height`` | None, 240, 240 | ``"rgb_array"``: a MuJoCo model posed from the state, offscreen; ``render_fps`` = 1 / dt |
    | ``init_speed`` | 1.0 | half-width of the initial velocity range (rad/s, at most ``max_speed``) |
    | ``control_noise`` | 0.0 | see Noise |
    | ``**model_kwargs`` | | :class:`~iocgym.core.pendulum.PendulumModel` fields (``dt``, ``max_torque``, ``max_speed``, ``control_weight``, ``integrator``, ...) |

    ## Version history
    - v0: initial version (iocgym 0.1). Stricter argument checks since (valid input behaves as
      before): ``init_speed`` above ``max_speed`` is refused (its reset states lay outside the
      observation space).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        render_mode: str | None = None,
        width: int = 240,
        height: int = 240,
        init_speed: float = 1.0,
        control_noise: float = 0.0,
        **model_kwargs: Any,
    ):
        check_render_args(render_mode, self.metadata["render_modes"], width, height)
        finite_float("init_speed", init_speed, minimum=0.0)
        finite_float("control_noise", control_noise, minimum=0.0)
        allowed = sorted(f.name for f in dataclasses.fields(PendulumModel))
        unknown = sorted(set(model_kwargs) - set(allowed))
        if unknown:
            raise ValueError(f"unknown pendulum option(s) {unknown}; allowed: {allowed}")
        for name, value in model_kwargs.items():
            if name == "integrator" or (name == "max_speed" and value is None):
                continue
            if isinstance(value, bool) or not isinstance(value, Real):
                raise ValueError(f"pendulum option {name} must be a number, got {value!r}")
        self.dynamics = PendulumModel(**model_kwargs)
        vmax = self.dynamics.max_speed
        if vmax is not None and init_speed > vmax:
            raise ValueError(f"init_speed must be at most max_speed ({vmax:g} rad/s), got {init_speed!r}")
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)
        self.init_speed = float(init_speed)
        self.control_noise = float(control_noise)
        self.metadata = {**self.metadata, "render_fps": max(1, int(round(1.0 / self.dynamics.dt)))}
        vmax = self.dynamics.max_speed if self.dynamics.max_speed is not None else np.inf
        self.observation_space = spaces.Box(
            low=np.array([0.0, -vmax]), high=np.array([TWO_PI, vmax]), dtype=np.float64
        )
        mt = self.dynamics.max_torque
        self.action_space = spaces.Box(low=-mt, high=mt, shape=(1,), dtype=np.float64)
        self._state = np.array([0.0, 0.0])
        self._mj_model = None
        self._mj_data = None
        self._renderer = None

    # ------------------------------------------------------------------ IOC interface
    @property
    def dt(self) -> float:
        return self.dynamics.dt

    @property
    def B(self) -> np.ndarray:
        """Control gain of ``x' = f(x) + B u`` (eq. 4.1), ``(2, 1)``."""
        return self.dynamics.B

    @property
    def noise_cov(self) -> np.ndarray:
        """Passive noise covariance ``Sigma_0 = R^-1`` in the input space (eq. 2.12), ``(1, 1)``."""
        return self.dynamics.noise_cov

    def passive_f(self, X: np.ndarray) -> np.ndarray:
        """Passive dynamics ``f(x)`` for ``(n, 2)`` states."""
        return self.dynamics.passive(X)

    @property
    def state(self) -> np.ndarray:
        return self._state.copy()

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = reset_options(options)
        super().reset(seed=seed)
        unknown = set(options) - {"state"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; allowed: ['state']")
        if "state" in options:
            s = np.asarray(options["state"], dtype=np.float64)
            if s.shape != (2,) or not np.all(np.isfinite(s)):
                raise ValueError(f"options['state'] must be a finite (angle, velocity) pair, got {options['state']!r}")
            vmax = self.dynamics.max_speed
            if vmax is not None and abs(s[1]) > vmax:
                raise ValueError(f"initial velocity must lie in [-{vmax}, {vmax}], got {s[1]}")
            self._state = np.array([wrap_angle(s[0]), s[1]])
        else:
            self._state = np.array(
                [self.np_random.uniform(0.0, TWO_PI), self.np_random.uniform(-self.init_speed, self.init_speed)]
            )
        return self._obs(), {"state_cost": float(self.dynamics.state_cost(self._state[None])[0])}

    def _obs(self) -> np.ndarray:
        obs = self._state.copy()
        obs[0] = min(obs[0], np.nextafter(TWO_PI, 0.0))
        return obs

    def step(self, action: np.ndarray):
        a = check_action(action, (1,))  # one torque, shape (1,) as the action space (a scalar is refused)
        u = np.clip(a, -self.dynamics.max_torque, self.dynamics.max_torque)
        state_cost = float(self.dynamics.state_cost(self._state[None])[0])
        control_cost = float(self.dynamics.control_cost(u[None])[0])
        applied = u.copy()
        if self.control_noise > 0:
            applied = applied + self.control_noise * np.sqrt(self.dynamics.noise_cov[0, 0]) * self.np_random.standard_normal(1)
        self._state = self.dynamics.step(self._state[None], applied[None], clip_action=False)[0]
        reward = -(state_cost + control_cost)
        info = {"state_cost": state_cost, "control_cost": control_cost, "torque": float(u[0])}
        return self._obs(), reward, False, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            gym.logger.warn("render() called without a render_mode (pass render_mode='rgb_array')")
            return None
        import mujoco

        if self._renderer is None:
            self._mj_model = mujoco.MjModel.from_xml_path(str(ASSET))
            vis = self._mj_model.vis.global_  # the offscreen framebuffer must hold the frame
            vis.offwidth, vis.offheight = max(vis.offwidth, self.width), max(vis.offheight, self.height)
            self._mj_data = mujoco.MjData(self._mj_model)
            self._renderer = mujoco.Renderer(self._mj_model, height=self.height, width=self.width)
        self._mj_data.qpos[0] = self._state[0]
        self._mj_data.qvel[0] = self._state[1]
        mujoco.mj_forward(self._mj_model, self._mj_data)
        self._renderer.update_scene(self._mj_data, camera="front")
        return self._renderer.render().copy()

    def __getstate__(self) -> dict:
        return state_without_renderer(self)  # a copy continues the episode, rendering with a new context

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
