"""Behaviour cloning on Stable-Baselines3 policies, from :class:`~iocgym.datasets.Trajectories`.

The ``imitation`` library's BC (Pomerleau 1991; the ``imitation.algorithms.bc`` loss) cannot be
installed beside gymnasium 1.x, so this is the same estimator written against SB3 directly:
maximum likelihood of the demonstrated actions under the policy's action distribution,

    L(theta) = -1/n sum_i log pi_theta(a_i | o_i)  -  w_ent H[pi_theta(. | o_i)]  +  w_l2 ||theta||^2,

minimized with Adam over shuffled minibatches. The policy is SB3's ``ActorCriticPolicy`` (the
network PPO/A2C train), so a cloned policy can be handed to PPO for fine-tuning
(:meth:`BehaviorCloning.as_ppo`). For a diagonal Gaussian policy the loss is the Gaussian
negative log-likelihood, so the learned mean is a regression of actions on observations and
``exp(log_std)`` converges to the demonstrations' residual standard deviation.

Observations are the demonstration states (``states[:, :A]`` where ``A`` is the number of
action rows); they are standardized with the training mean and standard deviation unless
``normalize=False``. The thesis's supervised baseline is SVR behaviour cloning
(section 4.7.3); this one is its deep-RL-library counterpart.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from iocgym.agents._params import ParamsMixin, not_fitted
from iocgym.agents.baselines.sb3 import _as_int
from iocgym.datasets import Trajectories


def _pairs(demos: Trajectories) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(demos, Trajectories):
        raise ValueError(f"demonstrations must be a Trajectories, got {type(demos).__name__}")
    if demos.actions is None:
        raise ValueError("behaviour cloning needs demonstrated actions: Trajectories.actions is None")
    # checked again here: a Trajectories' arrays may have been replaced after construction
    states = np.asarray(demos.states, dtype=np.float64)
    actions = np.asarray(demos.actions, dtype=np.float64)
    if states.ndim != 3 or actions.ndim != 3:
        raise ValueError(f"states must be (N, T, d) and actions (N, T or T - 1, m), got {states.shape} and {actions.shape}")
    n, t, d = states.shape
    if actions.shape[0] != n or actions.shape[1] not in (t, t - 1):
        raise ValueError(f"actions must have shape ({n}, {t} or {t - 1}, m) to match states {states.shape}, got {actions.shape}")
    if d < 1 or actions.shape[2] < 1:
        raise ValueError(f"states and actions need at least one dimension, got shapes {states.shape} and {actions.shape}")
    if actions.shape[1] < 1:
        raise ValueError(f"no (state, action) pairs to clone: states {states.shape}, actions {actions.shape} "
                         "(demonstrations of one state and no action)")
    if not (np.all(np.isfinite(states)) and np.all(np.isfinite(actions))):
        raise ValueError("demonstrated states and actions must be finite (no NaN or inf)")
    n_act = actions.shape[1]
    obs = states[:, :n_act].reshape(-1, d)
    act = actions.reshape(-1, actions.shape[2])
    return obs, act


def _check_box(name: str, space: Any) -> None:
    import gymnasium

    if not isinstance(space, gymnasium.spaces.Box):
        raise ValueError(f"{name} must be a gymnasium.spaces.Box (or None), got {space!r}")


class BehaviorCloning(ParamsMixin):
    """Behaviour cloning of an SB3 ``ActorCriticPolicy`` (Gaussian actions, NLL loss).

    Parameters:
        net_arch: hidden layer sizes of the policy network.
        activation: ``"tanh"`` (SB3's default) or ``"relu"``.
        n_epochs: passes over the demonstrations.
        batch_size: minibatch size.
        learning_rate: Adam step size.
        ent_weight: weight of the entropy bonus (``imitation``'s default 1e-3).
        l2_weight: weight of the squared-parameter penalty.
        log_std_init: initial log standard deviation of the Gaussian.
        normalize: standardize observations with the training statistics.
        seed: seeds the network initialization and the minibatch order.
        n_threads: ``torch.set_num_threads`` while fitting.

    Attributes (after :meth:`fit`): ``policy_`` (the SB3 policy), ``obs_mean_``, ``obs_std_``,
    ``losses_`` (mean loss per epoch), ``n_samples_``.
    """

    def __init__(
        self,
        net_arch: tuple[int, ...] | list[int] = (64, 64),
        activation: str = "tanh",
        n_epochs: int = 50,
        batch_size: int = 256,
        learning_rate: float = 1e-3,
        ent_weight: float = 1e-3,
        l2_weight: float = 0.0,
        log_std_init: float = 0.0,
        normalize: bool = True,
        seed: int = 0,
        n_threads: int = 1,
    ):
        self.net_arch = net_arch
        self.activation = activation
        self.n_epochs = n_epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.ent_weight = ent_weight
        self.l2_weight = l2_weight
        self.log_std_init = log_std_init
        self.normalize = normalize
        self.seed = seed
        self.n_threads = n_threads

    def _check(self) -> None:
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"activation must be 'tanh' or 'relu', got {self.activation!r}")
        for name in ("n_epochs", "batch_size", "n_threads"):
            _as_int(name, getattr(self, name), 1)
        _as_int("seed", self.seed)
        for name in ("learning_rate", "ent_weight", "l2_weight", "log_std_init"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not np.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")
        if self.ent_weight < 0 or self.l2_weight < 0:
            raise ValueError("ent_weight and l2_weight must be non-negative")
        if isinstance(self.net_arch, (str, bytes)) or not isinstance(self.net_arch, (tuple, list)):
            raise ValueError(f"net_arch must be a tuple or list of layer sizes, got {self.net_arch!r}")
        for h in self.net_arch:
            _as_int("each net_arch layer size", h, 1)

    def _policy_kwargs(self) -> dict[str, Any]:
        import torch

        act = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[self.activation]
        return {"net_arch": [int(h) for h in self.net_arch], "activation_fn": act, "log_std_init": float(self.log_std_init)}

    def fit(self, demos: Trajectories, observation_space: Any = None, action_space: Any = None) -> "BehaviorCloning":
        """Clone the demonstrated ``(state, action)`` pairs; returns ``self``.

        ``observation_space`` / ``action_space`` are the environment's gymnasium ``Box`` spaces
        (a benchmark hands them over); when omitted, unbounded boxes of the data's dimensions.
        """
        import gymnasium
        import torch
        from stable_baselines3.common.policies import ActorCriticPolicy

        self._check()
        obs, act = _pairs(demos)
        d, m = obs.shape[1], act.shape[1]
        if observation_space is None:
            observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (d,), np.float32)
        if action_space is None:
            action_space = gymnasium.spaces.Box(-np.inf, np.inf, (m,), np.float32)
        _check_box("observation_space", observation_space)
        _check_box("action_space", action_space)
        if tuple(observation_space.shape) != (d,):
            raise ValueError(f"observation_space has shape {observation_space.shape}, the states have dimension {d}")
        if tuple(action_space.shape) != (m,):
            raise ValueError(f"action_space has shape {action_space.shape}, the actions have dimension {m}")
        self.obs_mean_ = obs.mean(axis=0) if self.normalize else np.zeros(d)
        self.obs_std_ = np.maximum(obs.std(axis=0), 1e-8) if self.normalize else np.ones(d)
        self.observation_space_, self.action_space_ = observation_space, action_space

        previous = torch.get_num_threads()
        torch.set_num_threads(int(self.n_threads))
        try:
            # the network initialization draws from torch's global CPU generator: seeded here, inside
            # fork_rng, so the caller's global torch RNG state is restored afterwards (as in AssocVAE.fit);
            # only the CPU generator (what torch.manual_seed sets for CPU tensors), not CUDA's
            with torch.random.fork_rng(devices=[]):
                torch.random.default_generator.manual_seed(int(self.seed))
                policy = ActorCriticPolicy(observation_space, action_space, lambda _: float(self.learning_rate),
                                           **self._policy_kwargs())
                optimizer = torch.optim.Adam(policy.parameters(), lr=float(self.learning_rate))
                x = torch.as_tensor((obs - self.obs_mean_) / self.obs_std_, dtype=torch.float32)
                y = torch.as_tensor(act, dtype=torch.float32)
                gen = torch.Generator().manual_seed(int(self.seed))
                n, bs = len(x), int(self.batch_size)
                losses = []
                policy.train()
                for _ in range(int(self.n_epochs)):
                    order = torch.randperm(n, generator=gen)
                    total = 0.0
                    for start in range(0, n, bs):
                        idx = order[start:start + bs]
                        _, log_prob, entropy = policy.evaluate_actions(x[idx], y[idx])
                        loss = -log_prob.mean()
                        if self.ent_weight:
                            loss = loss - float(self.ent_weight) * entropy.mean()
                        if self.l2_weight:
                            loss = loss + float(self.l2_weight) * sum((p**2).sum() for p in policy.parameters())
                        optimizer.zero_grad()
                        loss.backward()
                        optimizer.step()
                        total += float(loss.detach()) * len(idx)
                    losses.append(total / n)
                policy.eval()
        finally:
            torch.set_num_threads(previous)
        self.policy_ = policy
        self.losses_ = np.asarray(losses)
        self.n_samples_ = n
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "policy_"):
            raise not_fitted("this BehaviorCloning is not fitted yet: call fit(demos)")

    def act(self, obs: np.ndarray) -> np.ndarray:
        """:class:`~iocgym.agents.protocols.Policy`: the mean action (clipped to a bounded box)."""
        return self._actions(obs, deterministic=True)

    def _actions(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        self._check_fitted()
        try:
            obs = np.asarray(obs, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"observations must be a numeric array of shape ({len(self.obs_mean_)},) or "
                             f"(n, {len(self.obs_mean_)}), got {obs!r:.80}") from None
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or batch.shape[1] != len(self.obs_mean_):
            raise ValueError(f"observations must have shape ({len(self.obs_mean_)},) or (n, {len(self.obs_mean_)}), got {obs.shape}")
        if not np.all(np.isfinite(batch)):
            raise ValueError("observations must be finite (no NaN or inf)")
        action, _ = self.policy_.predict((batch - self.obs_mean_) / self.obs_std_, deterministic=bool(deterministic))
        return action[0] if single else action

    def predict(self, obs, state=None, episode_start=None, deterministic: bool = True):
        """SB3's ``predict`` signature, so SB3's ``evaluate_policy`` accepts a cloned policy:
        ``deterministic=False`` draws from the learned Gaussian (torch's global generator, as SB3)."""
        return self._actions(obs, deterministic), None

    def action_std(self) -> np.ndarray:
        """The learned Gaussian standard deviation per action dimension, ``(m,)``."""
        self._check_fitted()
        return np.exp(self.policy_.log_std.detach().cpu().numpy().astype(np.float64))

    def as_ppo(self, env: Any, **ppo_kwargs: Any):
        """A PPO model on ``env`` whose policy starts from the cloned weights (BC pre-training).

        Needs ``normalize=False`` (PPO's policy sees raw observations; wrap the env in a
        ``VecNormalize`` whose statistics you set yourself otherwise).
        """
        self._check_fitted()
        if self.normalize:
            raise ValueError("as_ppo needs a BehaviorCloning fitted with normalize=False")
        from stable_baselines3 import PPO

        policy_kwargs = {**self._policy_kwargs(), **ppo_kwargs.pop("policy_kwargs", {})}
        model = PPO("MlpPolicy", env, policy_kwargs=policy_kwargs, seed=self.seed, **ppo_kwargs)
        model.policy.load_state_dict(self.policy_.state_dict())
        return model
