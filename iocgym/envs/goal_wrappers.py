"""Goal-conditioned variants of the letter-writing and mail-delivery environments.

``iocgym/KukaLetterWritingGoal-v0`` and ``iocgym/BaxterMailDeliveryGoal-v0`` follow
gymnasium-robotics' :class:`~gymnasium_robotics.core.GoalEnv` (they subclass it): the
observation is a ``Dict`` with ``observation`` (the base env's vector), ``achieved_goal`` and
``desired_goal``, and ``compute_reward(achieved_goal, desired_goal, info)`` is the reward
``step`` returns (vectorized over a batch, as hindsight experience replay needs: SB3's
``HerReplayBuffer`` relabels stored transitions with goals achieved later in the episode;
Andrychowicz et al. 2017). ``compute_terminated`` / ``compute_truncated`` reproduce ``step``'s
flags from ``info``.

The classes subclass the base environments (the base env files are not touched): physics,
actions, reset options and ``info`` are the base env's; only the observation layout and, where
a goal makes it natural, the reward change.
"""

from __future__ import annotations

import contextlib
import io
import sys
from typing import Any

import numpy as np
from gymnasium import spaces

from iocgym.datasets.mail_delivery import BOX_OPENING, MODE_BOX, MODE_VIA
from iocgym.envs._checks import is_finite_number
from iocgym.envs.baxter_mail_delivery import BaxterMailDeliveryEnv
from iocgym.envs.kuka_letter_writing import KukaLetterWritingEnv, lift_timed_out



def _import_goal_env() -> type:
    """gymnasium-robotics' ``GoalEnv``. Importing gymnasium-robotics 1.4.2 prints a notice about
    its AdroitHand envs' rewards to stderr, which concerns no iocgym env: that notice is dropped,
    anything else it prints is passed on."""
    captured = io.StringIO()
    with contextlib.redirect_stderr(captured):
        from gymnasium_robotics.core import GoalEnv
    rest = [line for line in captured.getvalue().splitlines() if "AdroitHand" not in line]
    if rest:
        print("\n".join(rest), file=sys.stderr)
    return GoalEnv


GoalEnv = _import_goal_env()
REWARD_TYPES = ("sparse", "dense")


def _info_values(info: Any, key: str, default: float) -> np.ndarray:
    """``info[key]`` for one info dict, or stacked over a batch (list/array of dicts).

    ``default`` stands in where a dict lacks the key (SB3's replay buffers pre-fill their info
    slots with empty dicts)."""
    if info is None:  # compute_reward(achieved, desired, None): no info, the defaults
        return np.asarray(default, dtype=np.float64)
    if isinstance(info, dict):
        return np.asarray(info.get(key, default), dtype=np.float64)
    batch = np.asarray(info, dtype=object)  # the batch's own shape: (n,) from HER, (n, k) elsewhere
    return np.array([i.get(key, default) for i in batch.reshape(-1)], dtype=np.float64).reshape(batch.shape)


class _GoalMixin:
    """Wraps the base env's vector observation into the GoalEnv ``Dict`` and sets the reward."""

    def _setup_goal_spaces(self, goal_low: np.ndarray, goal_high: np.ndarray) -> None:
        base_space = self.observation_space
        goal = spaces.Box(goal_low, goal_high, dtype=np.float64)
        self.observation_space = spaces.Dict(
            {"observation": base_space, "achieved_goal": goal, "desired_goal": goal}
        )

    def _goal_obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {"observation": obs, "achieved_goal": self._achieved_goal(), "desired_goal": self._desired_goal()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return self._goal_obs(obs), info

    def step(self, action: np.ndarray):
        obs, base_reward, terminated, truncated, info = super().step(action)
        gobs = self._goal_obs(obs)
        info = dict(info)
        info["base_reward"] = float(base_reward)
        info["is_success"] = bool(self._goal_success(gobs["achieved_goal"], gobs["desired_goal"], info))
        reward = float(self.compute_reward(gobs["achieved_goal"], gobs["desired_goal"], info))
        return gobs, reward, terminated, truncated, info

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray | bool:
        """Never: the env itself does not truncate (a ``TimeLimit`` wrapper, where registered, does)."""
        if isinstance(info, dict):
            return False
        return np.zeros(np.asarray(info, dtype=object).shape, dtype=bool)


class KukaLetterWritingGoalEnv(_GoalMixin, KukaLetterWritingEnv, GoalEnv):
    """Letter writing with the target point as the goal (goal variant of ``KukaLetterWriting-v0``).

    **Goals** ``Box(3)`` in the board frame (m): ``achieved_goal`` = the pen tip ``(u, v, n)``
    after the step; ``desired_goal`` = the letter's target point ``(u, v, 0)`` of the current
    phase (the one the base env's tracking cost uses).

    **Reward** (``reward_type``):

    * ``"dense"`` (default): the base env's reward, written as a function of the goals:
      ``-(tracking_weight ||a_uv - d_uv||^2 + lift_weight [a_n - d_n >= contact_distance]) + info["reward_effort"]``
      (the effort term does not depend on the goal and is read from ``info``; ``info=None``
      counts it as 0), so ``step``'s reward, whose ``d_n`` is 0, equals ``KukaLetterWriting-v0``'s;
    * ``"sparse"``: ``0`` if the tip is within ``distance_threshold`` (5 mm) of the target in the
      board plane and less than ``contact_distance`` above the goal's height (on the board for the
      letter's targets), else ``-1`` (gymnasium-robotics Fetch style).

    The pen's height is measured from the desired goal's ``n``, so a goal relabelled by HER to
    a point the pen reached (``desired = achieved``) is a success, lifted or not, as in Fetch;
    the letter's own targets lie on the board (``n = 0``), where this is the base env's contact
    test. The desired goal moves with the phase (the target of the current step): HER's relabelled
    goal is one point of the path, while ``observation`` still previews the letter's target.

    ``info["is_success"]`` is the sparse criterion; ``info["base_reward"]`` the base env's reward.
    Termination as the base env (phase 1 or the pen lifted for ``lift_timeout``).

    Version history: v0 (2026-12-25) measures the pen's height from the desired goal (before: from
    the board, so a relabelled ``desired = achieved`` above the board was a failure with the lift
    penalty); step rewards are unchanged, HER's relabelled rewards are not.
    """

    def __init__(self, reward_type: str = "dense", distance_threshold: float = 0.005, **kwargs: Any):
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        if not (is_finite_number(distance_threshold) and distance_threshold > 0):
            raise ValueError(f"distance_threshold must be positive, got {distance_threshold!r}")
        super().__init__(**kwargs)
        from gymnasium import utils

        utils.EzPickle.__init__(self, reward_type=reward_type, distance_threshold=distance_threshold, **kwargs)
        self.reward_type = reward_type
        self.distance_threshold = float(distance_threshold)
        big = np.full(3, np.inf)
        self._setup_goal_spaces(-big, big)

    def _achieved_goal(self) -> np.ndarray:
        return np.asarray(self._tip_b, dtype=np.float64).copy()

    def _desired_goal(self) -> np.ndarray:
        t = min(self._t, len(self._target) - 1)
        return np.array([self._target[t][0], self._target[t][1], 0.0])

    def _goal_success(self, achieved: np.ndarray, desired: np.ndarray, info: Any) -> np.ndarray:
        a, d = np.asarray(achieved, dtype=np.float64), np.asarray(desired, dtype=np.float64)
        close = np.linalg.norm(a[..., :2] - d[..., :2], axis=-1) < self.distance_threshold
        return close & (a[..., 2] - d[..., 2] < self.contact_distance)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """The step reward for one goal pair or a batch ``(n, 3)`` (``info`` one dict or ``n``)."""
        a, d = np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64)
        if self.reward_type == "sparse":
            return self._goal_success(a, d, info).astype(np.float64) - 1.0
        err2 = np.sum((a[..., :2] - d[..., :2]) ** 2, axis=-1)
        lift = (a[..., 2] - d[..., 2] >= self.contact_distance).astype(np.float64)
        effort = _info_values(info, "reward_effort", 0.0)
        return -(self.tracking_weight * err2 + self.lift_weight * lift) + effort

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray | bool:
        """The base env's termination: the phase reached 1 or the pen was lifted too long."""
        phase = _info_values(info, "phase", 0.0)
        lifted = _info_values(info, "pen_lift_time", 0.0)
        done = (phase >= 1.0 - 1e-12) | lift_timed_out(lifted, self.lift_timeout)
        return bool(done) if np.ndim(done) == 0 else done


class BaxterMailDeliveryGoalEnv(_GoalMixin, BaxterMailDeliveryEnv, GoalEnv):
    """Mail delivery with the intended mode as the goal (goal variant of ``BaxterMailDelivery-v0``).

    **Goals** ``Box(5)``: ``achieved_goal = (mail x, mail y, in a box, visited cyan, visited
    orange)`` (base frame, m; flags 0/1) and ``desired_goal = (box x, box y, 1, want cyan, want
    orange)`` for the intended mode ``m`` (``info["mode"]``, set by ``reset(options={"mode": m})``
    or drawn): its mailbox's current position and the via area its path must (and the other it
    must not) pass, so the thesis's mode constraint (Fig. 4.19) is part of the goal and HER
    relabels it too.

    **Reward** (``reward_type``): ``"sparse"`` (default) ``0`` when the goal is met - the mail is
    in a box within ``BOX_OPENING * sqrt(2)`` of the desired box centre (the opening's
    circumscribed circle) and both via flags match - else ``-1``; ``"dense"``: minus the plane
    distance to the desired box minus 0.5 per unmet flag. ``info["is_success"]`` is the goal test
    (the intended mode was executed; the base env's ``is_success`` accepts any consistent mode);
    ``info["base_reward"]`` is the base env's shaped reward. Termination as the base env (the mail
    went into a box).
    """

    def __init__(self, reward_type: str = "sparse", **kwargs: Any):
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        super().__init__(**kwargs)
        self.reward_type = reward_type
        low = np.array([-np.inf, -np.inf, 0.0, 0.0, 0.0])
        high = np.array([np.inf, np.inf, 1.0, 1.0, 1.0])
        self._setup_goal_spaces(low, high)

    def _achieved_goal(self) -> np.ndarray:
        mail = np.asarray(self._mail_pos, dtype=np.float64)
        return np.array([mail[0], mail[1], float(self.delivered_box >= 0),
                         float(self.visited[0]), float(self.visited[1])])

    def _desired_goal(self) -> np.ndarray:
        m = int(self.mode)
        box = self.layout.positions[MODE_BOX[m]]
        want = np.zeros(2)
        want[MODE_VIA[m] - 1] = 1.0
        return np.array([box[0], box[1], 1.0, want[0], want[1]])

    def _goal_success(self, achieved: np.ndarray, desired: np.ndarray, info: Any) -> np.ndarray:
        a, d = np.asarray(achieved, dtype=np.float64), np.asarray(desired, dtype=np.float64)
        near = np.linalg.norm(a[..., :2] - d[..., :2], axis=-1) < BOX_OPENING * np.sqrt(2.0)
        flags = np.all(np.abs(a[..., 2:] - d[..., 2:]) < 0.5, axis=-1)
        return near & flags

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """The step reward for one goal pair or a batch ``(n, 5)``."""
        a, d = np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64)
        if self.reward_type == "sparse":
            return self._goal_success(a, d, info).astype(np.float64) - 1.0
        dist = np.linalg.norm(a[..., :2] - d[..., :2], axis=-1)
        return -dist - 0.5 * np.sum(np.abs(a[..., 2:] - d[..., 2:]) >= 0.5, axis=-1)

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray | bool:
        """The base env's termination: the mail is in a box (right or wrong)."""
        a = np.asarray(achieved_goal, dtype=np.float64)
        done = a[..., 2] > 0.5
        return bool(done) if np.ndim(done) == 0 else done
