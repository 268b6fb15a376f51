"""Stable-Baselines3 PPO / SAC / TD3 baselines on the environments' own rewards.

The thesis compares its imitation methods against hand-designed controllers; the RL rows of
the iocgym benchmarks (Design: "Stable-Baselines3 PPO/SAC on the env rewards") answer the
question a reader asks next: how far does model-free RL get at a stated sample budget on the
same task? The algorithms are SB3's own (Schulman et al. 2017, PPO; Haarnoja et al. 2018, SAC;
Fujimoto et al. 2018, TD3; Andrychowicz et al. 2017, HER via ``HerReplayBuffer``); this module
adds what a benchmark needs around them:

- per-environment hyperparameters read from the versioned ``sb3_hyperparams.toml`` beside this
  file (rl-zoo3 style: ``[ALGO."ENV_ID"]`` merged over ``[ALGO.default]``), overridable
  through ``hyperparams=...``;
- ``VecNormalize`` where the table asks for it, with the statistics frozen at evaluation;
- ``torch.set_num_threads`` set from ``n_threads`` for training and evaluation;
- evaluation with SB3's ``evaluate_policy`` over fixed seeds (episode ``i`` starts from
  ``reset(seed=eval_seed + i)``), reporting the raw return and the success rate where the
  environment puts ``is_success`` in ``info``;
- learning curves (training-episode returns and periodic fixed-seed evaluations);
- ``save`` / ``load`` of model, normalization statistics and settings;
- :class:`SB3Policy`, the adapter to iocgym's :class:`~iocgym.agents.protocols.Policy`.

The agent never imports :mod:`iocgym.envs`: it is handed an environment id (or a factory) and
builds environments with ``gymnasium.make``.
"""

from __future__ import annotations

import contextlib
import hashlib
import inspect
import io
import json
import os
import pickle
import sys
import time
import warnings
try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib
from collections.abc import Mapping
from copy import deepcopy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from iocgym.agents._params import ParamsMixin, keep_previous_fit, not_fitted
from iocgym.core.checks import integer
from iocgym.datasets._home import json_default, write_bytes_atomic

HYPERPARAMS_PATH = Path(__file__).with_name("sb3_hyperparams.toml")
ALGOS = ("ppo", "sac", "td3")
#: hyperparameter keys handled here, not passed to the SB3 constructor
META_KEYS = frozenset(
    {"n_timesteps", "quick_timesteps", "quick", "n_envs", "normalize", "policy", "noise_type", "noise_std", "env_kwargs",
     "env_wrapper"}
)
_ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu")
_NORMALIZE_KEYS = frozenset({"norm_obs", "norm_reward", "gamma", "clip_obs", "clip_reward", "norm_obs_keys"})


class MissingSaveFileError(FileNotFoundError, ValueError):
    """A folder given to :meth:`SB3Agent.load` lacks a file :meth:`SB3Agent.save` writes."""


def _as_int(name: str, value: Any, minimum: int | None = None) -> int:
    """``value`` as an int: integers and integral floats (``1e5``) pass; bools, strings, NaN, 2.5 do not."""
    return integer(name, value, minimum)


def _check_seed(seed: Any) -> int | None:
    return None if seed is None else _as_int("seed", seed)


def _check_path(path: Any, what: str) -> Path:
    if not isinstance(path, (str, os.PathLike)) or str(path) == "":
        raise ValueError(f"{what} must be a folder path (str or os.PathLike), got {path!r}")
    return Path(path)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _import_torch():
    import torch

    return torch


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """``torch.set_num_threads(n)`` inside the block, the previous count restored after it.

    Small MLP forward passes are ~20x slower with 2 intra-op threads on a loaded 2-core machine
    than with 1, so :meth:`SB3Agent.act` runs under the agent's ``n_threads`` too."""
    torch = _import_torch()
    previous = torch.get_num_threads()
    if previous == int(n):
        yield
        return
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@contextlib.contextmanager
def global_rng_preserved() -> Iterator[None]:
    """Save the global ``random``, ``numpy.random`` and torch (CPU, and CUDA where initialized) RNG
    states and restore them after the block.

    Stable-Baselines3 seeds all of them (``set_random_seed``) when a model is built or loaded, and
    its training draws from them (SAC / TD3 sample the replay buffer with ``numpy.random``);
    :meth:`SB3Agent.fit` and :meth:`SB3Agent.load` run inside this block, so a fitted agent is
    the same for a given seed and the caller's random streams are left as they were."""
    import random

    torch = _import_torch()
    py_state, np_state, torch_state = random.getstate(), np.random.get_state(), torch.random.get_rng_state()
    cuda_states = torch.cuda.get_rng_state_all() if torch.cuda.is_available() and torch.cuda.is_initialized() else None
    try:
        yield
    finally:
        random.setstate(py_state)
        np.random.set_state(np_state)
        torch.random.set_rng_state(torch_state)
        if cuda_states is not None:
            torch.cuda.set_rng_state_all(cuda_states)


def load_hyperparams_file(path: str | os.PathLike | None = None) -> dict[str, Any]:
    """Read a hyperparameter TOML (default: the one shipped beside this module)."""
    path = Path(path) if path is not None else HYPERPARAMS_PATH
    if not path.is_file():
        raise FileNotFoundError(f"hyperparameter file {path} does not exist")
    with open(path, "rb") as fh:
        try:
            table = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path} is not valid TOML: {exc}") from exc
    if "version" not in table:
        raise ValueError(f"{path} has no top-level 'version' key")
    unknown = sorted(k for k in table if k not in ALGOS and k != "version")
    if unknown:
        raise ValueError(f"{path}: unknown top-level table(s) {unknown}; allowed: {list(ALGOS)} and 'version'")
    return table


def load_hyperparams(
    algo: str, env_id: str, path: str | os.PathLike | None = None
) -> tuple[dict[str, Any], str]:
    """The hyperparameters of ``algo`` on ``env_id``: ``[algo.default]`` updated by ``[algo."env_id"]``.

    Returns:
        ``(hyperparams, version)``: a fresh dict (safe to modify) and the file's version string.

    Raises:
        ValueError: unknown algorithm, or the file has no table for it.
    """
    algo = _check_algo(algo)
    table = load_hyperparams_file(path)
    per_algo = table.get(algo)
    if not per_algo:
        raise ValueError(f"the hyperparameter file has no [{algo}.*] tables")
    params = deepcopy(per_algo.get("default", {}))
    params.update(deepcopy(per_algo.get(env_id, {})))
    return params, str(table["version"])


def tuned_env_ids(algo: str, path: str | os.PathLike | None = None) -> list[str]:
    """Environment ids that have their own ``[algo."ENV_ID"]`` table."""
    algo = _check_algo(algo)
    return [k for k in load_hyperparams_file(path).get(algo, {}) if k != "default"]


def _check_algo(algo: str) -> str:
    key = str(algo).lower()
    if key not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; allowed: {', '.join(ALGOS)}")
    return key


def linear_schedule(initial: float) -> Callable[[float], float]:
    """rl-zoo3's ``lin_X``: the value decays linearly from ``initial`` to 0 over training."""

    def schedule(progress_remaining: float) -> float:
        return progress_remaining * initial

    return schedule


class PeriodicFeatures:
    """Observation wrapper replacing periodic coordinates ``q`` by ``(cos q, sin q)`` (built lazily).

    An angle wrapped into ``[0, 2 pi)`` jumps at the cut; the two features are continuous
    there, which a small policy network needs (the pendulum's cut is at the hanging position,
    where a swing-up passes repeatedly). Select it in the TOML with
    ``env_wrapper = { class = "iocgym.agents.baselines.sb3:PeriodicFeatures", kwargs = { indices = [0] } }``.
    """

    def __new__(cls, env: Any, indices: Sequence[int] = (0,)):
        import gymnasium

        idx = [int(i) for i in indices]
        space = env.observation_space
        if not isinstance(space, gymnasium.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"PeriodicFeatures needs a flat Box observation, got {space}")
        if not idx or any(i < 0 or i >= space.shape[0] for i in idx):
            raise ValueError(f"indices must lie in [0, {space.shape[0]}), got {idx}")
        keep = [i for i in range(space.shape[0]) if i not in idx]

        class _Periodic(gymnasium.ObservationWrapper):
            def __init__(self, inner):
                super().__init__(inner)
                low = np.concatenate([-np.ones(2 * len(idx)), space.low[keep]])
                high = np.concatenate([np.ones(2 * len(idx)), space.high[keep]])
                self.observation_space = gymnasium.spaces.Box(low, high, dtype=np.float64)

            def observation(self, obs):
                obs = np.asarray(obs, dtype=np.float64)
                q = obs[..., idx]
                return np.concatenate([np.cos(q), np.sin(q), obs[..., keep]], axis=-1)

        return _Periodic(env)


def _wrapper_from(spec: Any) -> Callable[[Any], Any] | None:
    """``env_wrapper`` of the TOML: ``"module:attr"`` or ``{class = "module:attr", kwargs = {...}}``."""
    if spec is None:
        return None
    from importlib import import_module

    path, kwargs = (spec, {}) if isinstance(spec, str) else (spec.get("class"), dict(spec.get("kwargs", {})))
    if not isinstance(path, str) or ":" not in path:
        raise ValueError(f"env_wrapper must be 'module:attr' or {{class = 'module:attr', kwargs = {{...}}}}, got {spec!r}")
    module, _, attr = path.partition(":")
    try:
        wrapper = getattr(import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"env_wrapper {path!r} cannot be imported: {type(exc).__name__}: {exc}") from exc
    if not callable(wrapper):
        raise ValueError(f"env_wrapper {path!r} is not a class or callable")
    return lambda env: wrapper(env, **kwargs)


def _algo_class(algo: str):
    import stable_baselines3 as sb3

    return {"ppo": sb3.PPO, "sac": sb3.SAC, "td3": sb3.TD3}[algo]


#: SB3 constructor arguments the agent sets itself
_OWN_ARGS = frozenset({"self", "policy", "env", "seed", "device", "verbose"})


def _check_hyperparam_keys(algo: str, params: dict[str, Any]) -> None:
    """Unknown keys would reach the SB3 constructor as a TypeError: name them and what is allowed."""
    own = set(inspect.signature(_algo_class(algo).__init__).parameters)
    allowed = {k for k in own - _OWN_ARGS if not k.startswith("_")} | META_KEYS
    unknown = sorted(k for k in params if k not in allowed)
    if unknown:
        own = sorted(k for k in unknown if k in _OWN_ARGS)
        hint = f" ({', '.join(own)}: set on SB3Agent itself)" if own else ""
        raise ValueError(f"unknown {algo} hyperparameter(s) {unknown}{hint}; allowed: {sorted(allowed)}")


def _build_kwargs(algo: str, params: dict[str, Any], action_space) -> dict[str, Any]:
    """Turn the TOML's plain values into SB3 constructor arguments (schedules, classes, noise)."""
    kwargs = {k: v for k, v in params.items() if k not in META_KEYS}
    for key in ("learning_rate", "clip_range"):
        value = kwargs.get(key)
        if isinstance(value, str):
            try:
                initial = float(value[4:]) if value.startswith("lin_") else None
            except ValueError:
                initial = None
            if initial is None:
                raise ValueError(f"{key} must be a number or 'lin_X' (X a number, e.g. 'lin_3e-4'), got {value!r}")
            kwargs[key] = linear_schedule(initial)
    policy_kwargs = dict(kwargs.get("policy_kwargs", {}))
    if "activation_fn" in policy_kwargs:
        name = policy_kwargs["activation_fn"]
        if name not in _ACTIVATIONS:
            raise ValueError(f"activation_fn must be one of {_ACTIVATIONS}, got {name!r}")
        nn = _import_torch().nn
        policy_kwargs["activation_fn"] = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}[name]
    if policy_kwargs:
        kwargs["policy_kwargs"] = policy_kwargs
    if kwargs.get("replay_buffer_class") is not None:
        name = kwargs["replay_buffer_class"]
        if name != "HerReplayBuffer":
            raise ValueError(f"replay_buffer_class must be 'HerReplayBuffer', got {name!r}")
        from stable_baselines3 import HerReplayBuffer

        kwargs["replay_buffer_class"] = HerReplayBuffer
    noise_type = params.get("noise_type")
    if noise_type is not None:
        if algo == "ppo":
            raise ValueError("noise_type applies to off-policy algorithms (sac, td3), not ppo")
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        half_range = (action_space.high - action_space.low) / 2.0
        sigma = float(params.get("noise_std", 0.1)) * half_range
        mean = np.zeros(action_space.shape)
        if noise_type == "normal":
            kwargs["action_noise"] = NormalActionNoise(mean, sigma)
        elif noise_type == "ornstein-uhlenbeck":
            kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(mean, sigma)
        else:
            raise ValueError(f"noise_type must be 'normal' or 'ornstein-uhlenbeck', got {noise_type!r}")
    return kwargs


def _normalize_kwargs(value: Any, gamma: float) -> dict[str, Any] | None:
    if value is False or value is None:
        return None
    if value is True:
        return {"gamma": gamma}
    if isinstance(value, dict):
        unknown = sorted(set(value) - _NORMALIZE_KEYS)
        if unknown:
            raise ValueError(f"unknown normalize option(s) {unknown}; allowed: {sorted(_NORMALIZE_KEYS)}")
        return {"gamma": gamma, **value}
    raise ValueError(f"normalize must be true, false or a table of VecNormalize options, got {value!r}")


def _quiet_logger(verbose: int):
    """SB3's logger without its log folder.

    SB3's default logger creates an empty ``SB3-<date>`` folder in the temporary directory on
    every ``learn`` (``configure(folder=None)``), even at ``verbose=0``; this one writes only to
    stdout, and only when ``verbose >= 1``, as SB3's default does.
    """
    from stable_baselines3.common.logger import HumanOutputFormat, Logger

    return Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)] if verbose >= 1 else [])


@dataclass
class LearningCurve:
    """What was recorded during training.

    Attributes:
        train_timesteps / train_returns: the timestep at which each training episode ended and
            its raw return (from SB3's ``Monitor``).
        eval_timesteps / eval_means / eval_stds: periodic fixed-seed evaluations.
    """

    train_timesteps: list[int] = field(default_factory=list)
    train_returns: list[float] = field(default_factory=list)
    eval_timesteps: list[int] = field(default_factory=list)
    eval_means: list[float] = field(default_factory=list)
    eval_stds: list[float] = field(default_factory=list)


@dataclass
class EvalResult:
    """Fixed-seed evaluation: per-episode returns/lengths (episode ``i`` from seed ``seeds[i]``)."""

    returns: np.ndarray
    lengths: np.ndarray
    successes: np.ndarray | None
    seeds: np.ndarray

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    @property
    def success_rate(self) -> float:
        """Fraction of episodes whose last ``info`` had ``is_success`` true (NaN if never reported)."""
        return float("nan") if self.successes is None else float(np.mean(self.successes))


class SB3Policy:
    """Adapter from an SB3 model (and its frozen ``VecNormalize`` statistics) to :class:`Policy`.

    ``act(obs)`` takes one observation of the *base* environment (array, or dict for goal envs)
    or a batch, applies the training-time observation wrapper (``obs_transform``, e.g.
    :class:`PeriodicFeatures`) and normalization, and returns the deterministic action in the
    environment's action space (unnormalized, clipped to its box).
    """

    def __init__(self, model: Any, normalizer: Any | None = None, deterministic: bool = True,
                 obs_transform: Callable[[Any], Any] | None = None, observation_space: Any | None = None):
        self.model = model
        self.normalizer = normalizer
        self.deterministic = deterministic
        self.obs_transform = obs_transform
        #: the base environment's observation space; a ``Box`` is checked (shape, finite values)
        self.observation_space = observation_space

    def _check_obs(self, obs):
        space = self.observation_space
        if space is None or type(space).__name__ != "Box":
            return
        shape = tuple(space.shape)
        try:
            arr = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is None or (arr.shape != shape and arr.shape[1:] != shape) or arr.ndim not in (len(shape), len(shape) + 1):
            got = arr.shape if arr is not None else repr(obs)[:80]
            raise ValueError(f"observations must have shape {shape} or (n, {', '.join(map(str, shape))}), got {got}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("observations must be finite (no NaN or inf)")

    def _prepare(self, obs):
        self._check_obs(obs)
        if self.obs_transform is not None:
            obs = self.obs_transform(obs)
        if self.normalizer is not None:
            obs = self.normalizer.normalize_obs(obs)
        return obs

    def act(self, obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        action, _ = self.model.predict(self._prepare(obs), deterministic=self.deterministic)
        return action

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3's ``predict`` signature, on base-environment observations."""
        return self.model.predict(self._prepare(obs), state=state, episode_start=episode_start,
                                  deterministic=deterministic)


class _CurveCallback:
    """Builds the SB3 callback that fills a :class:`LearningCurve` (created lazily: SB3 import)."""

    @staticmethod
    def make(agent: "SB3Agent", curve: LearningCurve, eval_every: int | None, n_eval: int):
        from stable_baselines3.common.callbacks import BaseCallback

        class Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self._next_eval = eval_every

            def _on_step(self) -> bool:
                for info in self.locals.get("infos", []):
                    ep = info.get("episode")
                    if ep is not None:
                        curve.train_timesteps.append(int(self.num_timesteps))
                        curve.train_returns.append(float(ep["r"]))
                if self._next_eval is not None and self.num_timesteps >= self._next_eval:
                    self._next_eval += eval_every
                    res = agent.evaluate(n_episodes=n_eval)
                    curve.eval_timesteps.append(int(self.num_timesteps))
                    curve.eval_means.append(res.mean)
                    curve.eval_stds.append(res.std)
                return True

        return Callback()


class SB3Agent(ParamsMixin):
    """A Stable-Baselines3 PPO / SAC / TD3 agent with iocgym's per-env hyperparameters.

    Parameters:
        algo: ``"ppo"``, ``"sac"`` or ``"td3"``.
        env_id: the gymnasium id to train on (may also be given to :meth:`fit`).
        total_timesteps: training budget; default the table's ``n_timesteps`` (``quick_timesteps``
            when ``quick``).
        hyperparams: overrides merged over the table's values (same keys as the TOML).
        hyperparams_path: another TOML file in the same format.
        quick: use the table's ``quick_timesteps`` budget (CI size).
        seed: seeds SB3 (network init, exploration) and the training environments.
        n_threads: ``torch.set_num_threads`` during training and evaluation.
        n_eval_episodes / eval_seed: evaluation episodes start from ``reset(seed=eval_seed + i)``.
        eval_points: periodic evaluations recorded on the learning curve (0: none), each over the
            first ``min(3, n_eval_episodes)`` evaluation seeds.
        device: torch device (``"cpu"`` by default: the MLPs are small).
        env_factory: optional ``callable(**env_kwargs) -> gymnasium.Env`` used instead of
            ``gymnasium.make(env_id)`` (``env_id`` then only names the hyperparameter table).
        verbose: SB3 verbosity.

    Attributes (after :meth:`fit`):
        model_: the SB3 model; ``normalizer_``: the ``VecNormalize`` (or None);
        curve_: the :class:`LearningCurve`; ``hyperparams_`` / ``hyperparams_version_``: what was
        used; ``timesteps_``: steps trained; ``train_seconds_``: training wall time;
        ``env_id_``, ``env_kwargs_``, ``env_wrapper_``: the environment trained on (also set by
        :meth:`load`).

    SB3 seeds the global ``random`` / ``numpy.random`` / torch generators; :meth:`fit` and
    :meth:`load` restore the caller's states afterwards (:func:`global_rng_preserved`).
    """

    def __init__(
        self,
        algo: str = "ppo",
        env_id: str | None = None,
        total_timesteps: int | None = None,
        hyperparams: dict[str, Any] | None = None,
        hyperparams_path: str | os.PathLike | None = None,
        quick: bool = False,
        seed: int = 0,
        n_threads: int = 1,
        n_eval_episodes: int = 10,
        eval_seed: int = 10_000,
        eval_points: int = 0,
        device: str = "cpu",
        env_factory: Callable[..., Any] | None = None,
        verbose: int = 0,
    ):
        self.algo = algo
        self.env_id = env_id
        self.total_timesteps = total_timesteps
        self.hyperparams = hyperparams
        self.hyperparams_path = hyperparams_path
        self.quick = quick
        self.seed = seed
        self.n_threads = n_threads
        self.n_eval_episodes = n_eval_episodes
        self.eval_seed = eval_seed
        self.eval_points = eval_points
        self.device = device
        self.env_factory = env_factory
        self.verbose = verbose

    # ------------------------------------------------------------------ settings
    def resolved_hyperparams(self, env_id: str | None = None) -> tuple[dict[str, Any], str]:
        """The table's values for (algo, env id) with ``hyperparams`` merged over them."""
        env_id = env_id or self.env_id
        if env_id is None:
            raise ValueError("no environment id: pass env_id to SB3Agent(...) or fit(...)")
        if not isinstance(env_id, str):
            raise ValueError(f"env_id must be a gymnasium id string, got {env_id!r}")
        if self.hyperparams is not None and not isinstance(self.hyperparams, Mapping):
            raise ValueError(f"hyperparams must be a dict of overrides (the TOML's keys) or None, got {self.hyperparams!r}")
        params, version = load_hyperparams(self.algo, env_id, self.hyperparams_path)
        quick_overrides = params.pop("quick", {})
        if self.quick:
            params.update(quick_overrides)
        params.update(deepcopy(self.hyperparams or {}))
        return params, version

    def _check(self) -> None:
        _check_algo(self.algo)
        _as_int("n_threads", self.n_threads, 1)
        _as_int("n_eval_episodes", self.n_eval_episodes, 1)
        _as_int("eval_points", self.eval_points, 0)
        _as_int("eval_seed", self.eval_seed)
        _check_seed(self.seed)
        if self.total_timesteps is not None:
            _as_int("total_timesteps", self.total_timesteps, 1)

    def _env_fn(self, env_kwargs: dict[str, Any]) -> Callable[[], Any]:
        import gymnasium

        factory, env_id = self.env_factory, self.env_id_
        wrap = _wrapper_from(getattr(self, "env_wrapper_", None))

        def make():
            if factory is not None:
                env = factory(**env_kwargs)
            else:
                try:
                    env = gymnasium.make(env_id, **env_kwargs)
                except (gymnasium.error.UnregisteredEnv, gymnasium.error.DeprecatedEnv) as exc:
                    raise ValueError(f"unknown environment id {env_id!r} (import the package that registers it, "
                                     f"or pass env_factory): {exc}") from None
            return wrap(env) if wrap is not None else env

        return make

    def _make_vec(self, n_envs: int, seed: int, env_kwargs: dict[str, Any]):
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv

        make = self._env_fn(env_kwargs)
        vec = DummyVecEnv([lambda: Monitor(make()) for _ in range(n_envs)])
        vec.seed(seed)
        vec.action_space.seed(seed)
        return vec

    # ------------------------------------------------------------------ training
    def fit(self, env_id: str | None = None, total_timesteps: int | None = None, callback: Any = None) -> "SB3Agent":
        """Train on ``env_id`` (default: the constructor's) for the budget; returns ``self``.

        A fit that raises (an unknown env id, a bad hyperparameter) or is interrupted (Ctrl-C)
        leaves the previous fit as it was (a partly trained model lacks its budget and
        hyperparameter records, so it is not kept)."""
        with keep_previous_fit(self):
            return self._fit(env_id, total_timesteps, callback)

    def _fit(self, env_id: str | None, total_timesteps: int | None, callback: Any) -> "SB3Agent":
        self._check()
        torch = _import_torch()
        from stable_baselines3.common.vec_env import VecNormalize

        algo = _check_algo(self.algo)
        self.env_id_ = env_id or self.env_id
        params, version = self.resolved_hyperparams(self.env_id_)
        _check_hyperparam_keys(algo, params)
        if total_timesteps is not None:
            budget = _as_int("total_timesteps", total_timesteps, 1)
        elif self.total_timesteps is not None:
            budget = _as_int("total_timesteps", self.total_timesteps, 1)
        else:
            key = "quick_timesteps" if self.quick else "n_timesteps"
            if params.get(key) is None:
                raise ValueError(f"no training budget for {algo} on {self.env_id_}: set total_timesteps "
                                 f"(the hyperparameter table has no {key})")
            budget = _as_int(f"the table's {key}", params[key], 1)
        n_envs = _as_int("n_envs", params.get("n_envs", 1), 1)
        env_kwargs = params.get("env_kwargs", {})
        if not isinstance(env_kwargs, Mapping):
            raise ValueError(f"env_kwargs must be a table of keyword arguments, got {env_kwargs!r}")
        self.env_kwargs_ = dict(params.get("env_kwargs", {}))
        self.env_wrapper_ = params.get("env_wrapper")
        previous_threads = torch.get_num_threads()
        torch.set_num_threads(int(self.n_threads))
        try:
            # SB3 seeds the global random / numpy / torch generators (and SAC / TD3 draw from numpy's
            # while training): the caller's states are restored afterwards
            with global_rng_preserved():
                venv = self._make_vec(n_envs, self.seed, self.env_kwargs_)
                norm = _normalize_kwargs(params.get("normalize", False), float(params.get("gamma", 0.99)))
                if norm is not None:
                    venv = VecNormalize(venv, **norm)
                kwargs = _build_kwargs(algo, params, venv.action_space)
                policy = params.get("policy", "MlpPolicy")
                if policy == "MlpPolicy" and type(venv.observation_space).__name__ == "Dict":
                    policy = "MultiInputPolicy"  # Dict observations (goal envs) need SB3's multi-input policy
                model = _algo_class(algo)(
                    policy, venv, seed=self.seed, device=self.device,
                    verbose=self.verbose, **kwargs,
                )
                if model.tensorboard_log is None:
                    model.set_logger(_quiet_logger(self.verbose))
                self.model_ = model
                self._policy = None
                self.normalizer_ = venv if norm is not None else None
                self.curve_ = LearningCurve()
                eval_every = max(1, budget // self.eval_points) if self.eval_points else None
                callbacks = [_CurveCallback.make(self, self.curve_, eval_every, min(3, int(self.n_eval_episodes)))]
                if callback is not None:
                    callbacks.append(callback)
                start = time.perf_counter()
                model.learn(total_timesteps=budget, callback=callbacks, progress_bar=False)
                self.train_seconds_ = time.perf_counter() - start
        finally:
            torch.set_num_threads(previous_threads)
        self.timesteps_ = int(model.num_timesteps)
        self.hyperparams_ = params
        self.hyperparams_version_ = version
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise not_fitted("this SB3Agent is not fitted yet: call fit(env_id) or SB3Agent.load(path)")

    # the fit state's former private names (read-only aliases, for code written against them)
    _env_id = property(lambda self: self.env_id_, doc="Alias of ``env_id_``.")
    _env_kwargs = property(lambda self: self.env_kwargs_, doc="Alias of ``env_kwargs_``.")
    _env_wrapper = property(lambda self: self.env_wrapper_, doc="Alias of ``env_wrapper_``.")

    def __setstate__(self, state: dict[str, Any]) -> None:
        # an agent pickled before the fit state was public kept it as _env_id / _env_kwargs / _env_wrapper
        for old in ("_env_id", "_env_kwargs", "_env_wrapper"):
            if old in state:
                state.setdefault(old[1:] + "_", state.pop(old))
        self.__dict__.update(state)

    # ------------------------------------------------------------------ using it
    @property
    def policy(self) -> SB3Policy:
        """The :class:`Policy` adapter (frozen normalization, deterministic actions)."""
        self._check_fitted()
        if getattr(self, "_policy", None) is None:
            transform = None
            if getattr(self, "env_wrapper_", None) is not None:
                probe = self._env_fn(self.env_kwargs_)()
                transform = getattr(probe, "observation", None)
                if transform is None:
                    raise ValueError(f"env_wrapper {self.env_wrapper_!r} is no ObservationWrapper: "
                                     "act() cannot map base-env observations through it")
            space = self.model_.observation_space
            if transform is not None:  # the wrapper's own space is the transformed one
                space = getattr(getattr(probe, "env", None), "observation_space", None)
            self._policy = SB3Policy(self.model_, self.normalizer_, obs_transform=transform, observation_space=space)
        return self._policy

    def act(self, obs: np.ndarray | dict[str, np.ndarray]) -> np.ndarray:
        """:class:`Policy` protocol: the deterministic action for ``obs`` (one or a batch), computed
        with ``n_threads`` torch threads."""
        with torch_threads(self.n_threads):
            return self.policy.act(obs)

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3's ``predict``, with the training observation normalization applied (``n_threads`` torch threads)."""
        with torch_threads(self.n_threads):
            return self.policy.predict(obs, state, episode_start, deterministic)

    def evaluate(self, n_episodes: int | None = None, seed: int | None = None, deterministic: bool = True) -> EvalResult:
        """Evaluate with SB3's ``evaluate_policy``: episode ``i`` starts from ``reset(seed=seed + i)``.

        Returns raw (unnormalized) returns; success is read from the last ``info['is_success']``.
        Episodes are run in batches of at most 10 environments (each env runs exactly one episode).
        """
        self._check_fitted()
        torch = _import_torch()
        from stable_baselines3.common.vec_env import VecNormalize

        n = _as_int("n_episodes", n_episodes if n_episodes is not None else self.n_eval_episodes, 1)
        base = _as_int("seed" if seed is not None else "eval_seed", self.eval_seed if seed is None else seed)

        def make_venv(k: int, first_seed: int):
            venv = self._make_vec(k, first_seed, self.env_kwargs_)
            if self.normalizer_ is not None:
                norm = VecNormalize(venv, training=False, norm_reward=False, **_norm_opts(self.normalizer_))
                if hasattr(self.normalizer_, "obs_rms"):  # absent when norm_obs=False
                    norm.obs_rms = deepcopy(self.normalizer_.obs_rms)
                venv = norm
            return venv

        previous_threads = torch.get_num_threads()
        torch.set_num_threads(int(self.n_threads))
        try:
            return _fixed_seed_evaluation(self.model_, make_venv, base + np.arange(n), deterministic)
        finally:
            torch.set_num_threads(previous_threads)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write ``model.zip``, ``vecnormalize.pkl`` (if any) and ``agent.json`` into folder ``path``.

        Each file is written atomically (a temporary file, then ``os.replace``), ``agent.json``
        last with the SHA-256 of the others, so :meth:`load` detects a folder left half-written
        or mixed from two saves. Other files in the folder are left alone; a ``vecnormalize.pkl``
        of an earlier save is removed when this agent has no normalization.
        """
        self._check_fitted()
        folder = _check_path(path, "path")
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"cannot save into {folder}: it is a file, not a folder (SB3Agent.save writes a folder)")
        folder.mkdir(parents=True, exist_ok=True)
        files: dict[str, str] = {}
        buffer = io.BytesIO()
        self.model_.save(buffer)
        data = buffer.getvalue()
        write_bytes_atomic(folder / "model.zip", data)
        files["model.zip"] = _sha256(data)
        if self.normalizer_ is not None:
            data = pickle.dumps(self.normalizer_)  # what VecNormalize.save writes
            write_bytes_atomic(folder / "vecnormalize.pkl", data)
            files["vecnormalize.pkl"] = _sha256(data)
        meta = {
            "algo": _check_algo(self.algo), "env_id": self.env_id_, "seed": self.seed,
            "hyperparams_version": self.hyperparams_version_, "timesteps": self.timesteps_,
            "hyperparams": _jsonable(self.hyperparams_), "env_kwargs": self.env_kwargs_,
            "env_wrapper": self.env_wrapper_,
            "n_threads": self.n_threads, "n_eval_episodes": self.n_eval_episodes, "eval_seed": self.eval_seed,
            # the other constructor arguments, so that a clone of the loaded agent trains as this one did
            "params": {"total_timesteps": self.total_timesteps,
                       "hyperparams": self.hyperparams if _is_json(self.hyperparams) else "<not JSON>",
                       "hyperparams_path": None if self.hyperparams_path is None else str(self.hyperparams_path),
                       "quick": bool(self.quick), "eval_points": self.eval_points, "verbose": self.verbose},
            "files": files,
        }
        write_bytes_atomic(folder / "agent.json", json.dumps(meta, indent=2, default=json_default).encode("utf-8"))
        if self.normalizer_ is None:
            with contextlib.suppress(FileNotFoundError):
                (folder / "vecnormalize.pkl").unlink()
        return folder

    @classmethod
    def load(cls, path: str | os.PathLike, env_factory: Callable[..., Any] | None = None, device: str = "cpu") -> "SB3Agent":
        """Read a folder written by :meth:`save` (the environment is rebuilt from its id or ``env_factory``)."""
        folder = _check_path(path, "path")
        meta_path = folder / "agent.json"
        if not meta_path.is_file():
            raise MissingSaveFileError(f"{folder} holds no agent.json: not a folder written by SB3Agent.save")
        meta = _read_meta(meta_path)
        files = meta.get("files")
        for name in ("model.zip", *(files or {})):
            if not (folder / name).is_file():
                raise MissingSaveFileError(f"{folder} holds agent.json but no {name}: the folder is incomplete")
        for name, digest in (files or {}).items():
            if _sha256((folder / name).read_bytes()) != digest:
                raise ValueError(f"{folder / name} does not match agent.json (its SHA-256 differs): the folder "
                                 "was changed after SB3Agent.save, or mixes files of two saves")
        params = dict(meta["params"]) if isinstance(meta.get("params"), dict) else {}  # absent in older saves
        if params.get("hyperparams") == "<not JSON>":
            warnings.warn(f"{folder}: the saved agent's hyperparams held values JSON cannot store (classes, "
                          "functions); the loaded agent has hyperparams=None, so pass them again before a refit")
            params["hyperparams"] = None
        known = {"total_timesteps", "hyperparams", "hyperparams_path", "quick", "eval_points", "verbose"}
        agent = cls(
            algo=meta["algo"], env_id=meta["env_id"], seed=meta["seed"], n_threads=meta["n_threads"],
            n_eval_episodes=meta["n_eval_episodes"], eval_seed=meta["eval_seed"], device=device,
            env_factory=env_factory, **{k: v for k, v in params.items() if k in known},
        )
        agent.env_id_ = meta["env_id"]
        agent.env_kwargs_ = dict(meta.get("env_kwargs", {}))
        agent.env_wrapper_ = meta.get("env_wrapper")
        venv = agent._make_vec(1, 0, agent.env_kwargs_)
        norm_path = folder / "vecnormalize.pkl"
        if ("vecnormalize.pkl" in files) if files is not None else norm_path.is_file():
            from stable_baselines3.common.vec_env import VecNormalize

            try:
                venv = VecNormalize.load(str(norm_path), venv)
            except Exception as exc:
                raise ValueError(f"{norm_path} is not a VecNormalize pickle written by SB3Agent.save: "
                                 f"{type(exc).__name__}: {exc}") from None
            venv.training = False
            agent.normalizer_ = venv
        else:
            agent.normalizer_ = None
        try:
            with global_rng_preserved():  # SB3's load seeds the global generators with the saved seed
                agent.model_ = _algo_class(meta["algo"]).load(folder / "model.zip", env=venv, device=device)
        except Exception as exc:
            raise ValueError(f"{folder / 'model.zip'} cannot be loaded as the {meta['algo'].upper()} model agent.json "
                             f"names (corrupt, or saved by another algorithm): {type(exc).__name__}: {exc}") from None
        agent._policy = None
        agent.timesteps_ = int(meta["timesteps"])
        agent.hyperparams_ = meta["hyperparams"]
        agent.hyperparams_version_ = meta["hyperparams_version"]
        agent.curve_ = LearningCurve()
        return agent


#: agent.json keys and their types (None allowed where listed)
_META_TYPES: dict[str, tuple[type, ...]] = {
    "algo": (str,), "env_id": (str,), "seed": (int, type(None)), "n_threads": (int,), "n_eval_episodes": (int,),
    "eval_seed": (int,), "timesteps": (int,), "hyperparams": (dict,), "hyperparams_version": (str,),
}


def _read_meta(meta_path: Path) -> dict[str, Any]:
    """Parse and check an ``agent.json``: a clear ValueError for a corrupt or foreign file."""
    try:
        meta = json.loads(meta_path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{meta_path} is not valid JSON ({exc}): not an agent.json written by SB3Agent.save") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_path} holds a JSON {type(meta).__name__}, not the object SB3Agent.save writes")
    missing = [k for k in _META_TYPES if k not in meta]
    if missing:
        raise ValueError(f"{meta_path} lacks key(s) {missing}: not an agent.json written by SB3Agent.save")
    for key, types in _META_TYPES.items():
        if not isinstance(meta[key], types) or isinstance(meta[key], bool):
            raise ValueError(f"{meta_path}: {key!r} has the wrong type ({type(meta[key]).__name__}: {meta[key]!r})")
    if meta["algo"] not in ALGOS:
        raise ValueError(f"{meta_path}: unknown algorithm {meta['algo']!r}; allowed: {', '.join(ALGOS)}")
    if not isinstance(meta.get("env_kwargs", {}), dict):
        raise ValueError(f"{meta_path}: 'env_kwargs' must be an object, got {meta['env_kwargs']!r}")
    files = meta.get("files")
    if files is not None and (not isinstance(files, dict) or "model.zip" not in files
                              or not all(isinstance(k, str) and k in ("model.zip", "vecnormalize.pkl")
                                         and isinstance(v, str) for k, v in files.items())):
        raise ValueError(f"{meta_path}: 'files' must map model.zip (and vecnormalize.pkl) to SHA-256 digests, got {files!r}")
    return meta


def _norm_opts(normalizer: Any) -> dict[str, Any]:
    opts: dict[str, Any] = {"clip_obs": normalizer.clip_obs, "epsilon": normalizer.epsilon, "norm_obs": normalizer.norm_obs}
    if getattr(normalizer, "norm_obs_keys", None) is not None:
        opts["norm_obs_keys"] = normalizer.norm_obs_keys
    return opts


def _is_json(value: Any) -> bool:
    """Whether ``value`` survives a JSON round trip unchanged (tuples become lists: not unchanged)."""
    try:
        return json.loads(json.dumps(value)) == value
    except (TypeError, ValueError):
        return False


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return repr(value)


def evaluate_callable_policy(
    act: Callable[[np.ndarray], np.ndarray],
    env_fn: Callable[[], Any],
    seeds: Sequence[int],
) -> EvalResult:
    """Evaluate any ``act(obs) -> action`` (e.g. a value-iteration expert, a BC policy) with
    SB3's ``evaluate_policy`` over the same fixed seeds as :meth:`SB3Agent.evaluate`."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    seeds = np.asarray(list(seeds), dtype=int)
    if seeds.size == 0:
        raise ValueError("seeds must not be empty")
    if np.any(np.diff(seeds) != 1):
        raise ValueError("seeds must be consecutive integers (episode i starts from seeds[0] + i)")

    class _Predictor:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.asarray(act(obs)), None

    def make_venv(k: int, first_seed: int):
        venv = DummyVecEnv([lambda: Monitor(env_fn()) for _ in range(k)])
        venv.seed(first_seed)
        return venv

    return _fixed_seed_evaluation(_Predictor(), make_venv, seeds, True)


def _fixed_seed_evaluation(predictor: Any, make_venv: Callable[[int, int], Any], seeds: np.ndarray,
                           deterministic: bool) -> EvalResult:
    """Run SB3's ``evaluate_policy`` with one episode per sub-environment, in batches of <= 10
    environments, so that episode ``i`` starts from ``reset(seed=seeds[i])`` whatever the batch."""
    from stable_baselines3.common.evaluation import evaluate_policy

    n = seeds.size
    returns, lengths, successes = np.zeros(n), np.zeros(n, dtype=int), np.full(n, np.nan)
    for start in range(0, n, 10):
        k = min(10, n - start)
        venv = make_venv(k, int(seeds[start]))
        done_by_env: dict[int, tuple[float, int, float]] = {}

        def record(local: dict[str, Any], _globals: dict[str, Any]) -> None:
            if local["done"] and "episode" in local["info"]:
                info = local["info"]
                ok = info.get("is_success")
                done_by_env[local["i"]] = (float(info["episode"]["r"]), int(info["episode"]["l"]),
                                           float("nan") if ok is None else float(bool(ok)))

        evaluate_policy(predictor, venv, n_eval_episodes=k, deterministic=deterministic, callback=record, warn=False)
        venv.close()
        if len(done_by_env) != k:
            raise RuntimeError(f"evaluation finished {len(done_by_env)} of {k} episodes")
        for i, (r, length, ok) in done_by_env.items():
            returns[start + i], lengths[start + i], successes[start + i] = r, length, ok
    has_success = bool(np.all(np.isfinite(successes)))
    return EvalResult(returns, lengths, successes.astype(bool) if has_success else None, seeds)
