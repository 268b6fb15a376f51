"""Convert between :class:`Trajectories` and the episode layouts of Minari and ``imitation``.

Neither library is imported (``imitation``'s only release pins gymnasium 0.29 and SB3 2.2, so it
cannot be installed beside gymnasium 1.x); the layouts are written as plain dicts of numpy
arrays, field for field:

- **Minari** (``minari.EpisodeData``): ``id``, ``observations`` ``(T, d)`` (the reset
  observation plus one per step), ``actions`` ``(T - 1, m)``, ``rewards`` ``(T - 1,)``,
  ``terminations`` / ``truncations`` ``(T - 1,)`` bool, ``infos`` a dict of arrays aligned
  with ``observations`` (leading dimension ``T``).
- **imitation** (``imitation.data.types.TrajectoryWithRew``): ``obs`` ``(T, d)``, ``acts``
  ``(T - 1, m)``, ``rews`` ``(T - 1,)`` (only with rewards), ``infos`` ``None`` or a list of
  ``T - 1`` dicts, ``terminal`` bool. ``imitation.data.types.TrajectoryWithRew(**ep)`` and
  ``minari``'s ``EpisodeData(**ep)`` accept these dicts as they are (minus the ``iocgym`` key).

Everything of a :class:`Trajectories` that neither layout has a field for (the phase, labels,
per-demonstration extras, a last action when ``actions`` has ``T`` rows, ``dt``, images, task
frames) travels under an extra key ``"iocgym"`` that the other libraries ignore, so
``from_episodes(to_episodes(t))`` gives ``t`` back exactly. Per-step extras (those with shape
``(N, T, ...)``) are also put in Minari's ``infos``, where other tools can read them.

Episodes of different lengths (any Minari dataset of a task with early termination) are not
aligned demonstrations: :func:`from_episodes` then needs ``horizon=`` and resamples every
episode over its own normalized time (the phase), linearly.
"""

from __future__ import annotations

from typing import Any, Iterable, Literal, Sequence

import numpy as np

from iocgym.core.checks import integer
from iocgym.datasets.trajectories import Trajectories

Layout = Literal["minari", "imitation"]
LAYOUTS = ("minari", "imitation")


def _check_layout(layout: str) -> str:
    if layout not in LAYOUTS:
        raise ValueError(f"unknown episode layout {layout!r}; allowed: {', '.join(LAYOUTS)}")
    return layout


def to_episodes(
    trajectories: Trajectories,
    layout: Layout = "minari",
    rewards: np.ndarray | None = None,
    terminal: bool | np.ndarray = True,
) -> list[dict[str, Any]]:
    """Split aligned demonstrations into one episode dict per demonstration.

    Args:
        trajectories: ``N`` demonstrations of ``T >= 2`` steps. Without ``actions``, the
            episodes get ``(T - 1, 0)`` empty action arrays (state-only demonstrations, as
            ``imitation`` allows for state-only rewards); with ``(N, T, m)`` actions the last
            row is kept under ``iocgym["final_action"]``.
        layout: ``"minari"`` or ``"imitation"``.
        rewards: optional ``(N, T - 1)`` per-step rewards (Minari requires rewards, so they are
            zeros there when not given; the imitation layout has ``rews`` only when given).
        terminal: whether each episode ended in a terminal state (True) or was truncated
            (False); a bool or an ``(N,)`` array.

    Returns:
        A list of ``N`` dicts in the chosen layout.
    """
    _check_layout(layout)
    if not isinstance(trajectories, Trajectories):
        raise ValueError(f"trajectories must be a Trajectories, got {type(trajectories).__name__}")
    n, t, _ = trajectories.states.shape
    if t < 2:
        raise ValueError("episodes need at least two time steps (one transition)")
    if rewards is not None:
        rewards = np.asarray(rewards, dtype=np.float64)
        if rewards.shape != (n, t - 1):
            raise ValueError(f"rewards must have shape ({n}, {t - 1}), got {rewards.shape}")
        if not np.all(np.isfinite(rewards)):
            raise ValueError("rewards contain NaN or infinite values")
    terminal_arr = np.broadcast_to(np.asarray(terminal, dtype=bool), (n,)) if np.ndim(terminal) == 0 else np.asarray(terminal)
    if terminal_arr.shape != (n,):
        raise ValueError(f"terminal must be a bool or an ({n},) array, got shape {terminal_arr.shape}")
    terminal_arr = terminal_arr.astype(bool)

    acts = trajectories.actions
    final_action = None
    if acts is None:
        acts = np.zeros((n, t - 1, 0))
    elif acts.shape[1] == t:
        final_action = acts[:, -1]
        acts = acts[:, :-1]
    step_extras = {k: v for k, v in trajectories.extras.items() if v.ndim >= 2 and v.shape[1] == t}

    episodes: list[dict[str, Any]] = []
    for i in range(n):
        meta: dict[str, Any] = {
            "phase": trajectories.phase.copy(),
            "labels": {k: v[i] for k, v in trajectories.labels.items()},
            "label_dtypes": {k: v.dtype.str for k, v in trajectories.labels.items()},  # a scalar forgets its width
            "extras": {k: v[i].copy() for k, v in trajectories.extras.items()},
            "dt": trajectories.dt,
        }
        if final_action is not None:
            meta["final_action"] = final_action[i].copy()
        if trajectories.images is not None:
            meta["image"] = trajectories.images[i].copy()
        if trajectories.frames is not None:
            meta["frames"] = trajectories.frames[i].copy()
        obs = trajectories.states[i].copy()
        if layout == "minari":
            term = np.zeros(t - 1, dtype=bool)
            trunc = np.zeros(t - 1, dtype=bool)
            (term if terminal_arr[i] else trunc)[-1] = True
            infos = {"phase": trajectories.phase.copy(), **{k: v[i].copy() for k, v in step_extras.items()}}
            episodes.append({
                "id": i, "observations": obs, "actions": acts[i].copy(),
                "rewards": rewards[i].copy() if rewards is not None else np.zeros(t - 1),
                "terminations": term, "truncations": trunc, "infos": infos, "iocgym": meta,
            })
        else:
            ep = {"obs": obs, "acts": acts[i].copy(), "infos": None, "terminal": bool(terminal_arr[i]), "iocgym": meta}
            if rewards is not None:
                ep["rews"] = rewards[i].copy()
            episodes.append(ep)
    return episodes


def detect_layout(episode: dict[str, Any]) -> str:
    """``"minari"`` if the dict has ``observations``, ``"imitation"`` if it has ``obs``."""
    if not isinstance(episode, dict):
        raise ValueError(f"an episode must be a dict, got {type(episode).__name__}")
    if "observations" in episode:
        return "minari"
    if "obs" in episode:
        return "imitation"
    raise ValueError(f"cannot tell the layout of an episode with keys {sorted(episode)}: "
                     "expected 'observations' (Minari) or 'obs' (imitation)")


def _episode_arrays(ep: dict[str, Any], layout: str, obs_key: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, bool]:
    key = "observations" if layout == "minari" else "obs"
    if not isinstance(ep, dict) or key not in ep:
        keys = sorted(ep) if isinstance(ep, dict) else type(ep).__name__
        raise ValueError(f"a {layout!r} episode needs {key!r}, got {keys}: is it the other layout?")
    if layout == "minari":
        obs, acts, rews = ep["observations"], ep.get("actions"), ep.get("rewards")
        term = ep.get("terminations")
        terminal = bool(np.asarray(term)[-1]) if term is not None and np.size(term) else True
    else:
        obs, acts, rews = ep["obs"], ep.get("acts"), ep.get("rews")
        terminal = bool(ep.get("terminal", True))
    if isinstance(obs, dict):
        if obs_key is None or obs_key not in obs:
            raise ValueError(f"the observations are a dict with keys {sorted(obs)}: pass obs_key= one of them")
        obs = obs[obs_key]
    obs = np.asarray(obs, dtype=np.float64)
    if obs.ndim == 1:
        obs = obs[:, None]
    if obs.ndim != 2 or len(obs) < 2:
        raise ValueError(f"episode observations must have shape (T >= 2, d), got {obs.shape}")
    if acts is None:
        acts = np.zeros((len(obs) - 1, 0))
    acts = np.asarray(acts, dtype=np.float64)
    if acts.ndim == 1:
        acts = acts[:, None]
    if acts.shape[0] != len(obs) - 1:
        raise ValueError(f"an episode with {len(obs)} observations needs {len(obs) - 1} actions, got {acts.shape[0]}")
    if rews is not None:
        rews = np.asarray(rews, dtype=np.float64).reshape(-1)
        if rews.shape[0] != len(obs) - 1:
            raise ValueError(f"an episode with {len(obs)} observations needs {len(obs) - 1} rewards, got {rews.shape[0]}")
    return obs, acts, rews, terminal


def _resample_time(values: np.ndarray, horizon: int) -> np.ndarray:
    """Linear interpolation of ``(T, ...)`` over normalized time onto ``horizon`` points."""
    t_old = np.linspace(0.0, 1.0, len(values))
    t_new = np.linspace(0.0, 1.0, horizon)
    if len(values) == 1:  # one value (the single action of a 2-state episode): held over the horizon
        return np.repeat(values, horizon, axis=0)
    flat = values.reshape(len(values), -1)
    # searchsorted once, then one vectorized lerp over all columns
    idx = np.clip(np.searchsorted(t_old, t_new, side="right") - 1, 0, len(values) - 2)
    w = ((t_new - t_old[idx]) / (t_old[idx + 1] - t_old[idx]))[:, None]
    out = flat[idx] * (1.0 - w) + flat[idx + 1] * w
    return out.reshape((horizon,) + values.shape[1:])


def _label_dtype(metas: Sequence[dict[str, Any]], key: str) -> np.dtype | None:
    """The dtype that holds label ``key`` of every episode: the common type of the widths saved by
    :func:`to_episodes` (episodes of several calls: the widest string, int and float as float);
    None (numpy's guess) when an episode saved none."""
    saved = [m.get("label_dtypes", {}).get(key) for m in metas]
    if any(d is None for d in saved):
        return None
    return np.result_type(*[np.dtype(d) for d in saved])


def from_episodes(
    episodes: Iterable[dict[str, Any]],
    layout: Layout | None = None,
    horizon: int | None = None,
    obs_key: str | None = None,
    dt: float | None = None,
) -> tuple[Trajectories, dict[str, np.ndarray]]:
    """Stack episodes (Minari or imitation layout) into aligned :class:`Trajectories`.

    Args:
        episodes: episode dicts, e.g. from :func:`to_episodes`, ``minari`` (``vars(ep)`` of an
            ``EpisodeData``) or ``imitation`` (``dataclasses.asdict(traj)``).
        layout: ``"minari"`` / ``"imitation"``; detected from the first episode when None.
        horizon: resample every episode to this many states (needed when lengths differ).
            Resampling is linear in normalized time and drops rewards, per-step infos, per-step
            extras and the recorded ``dt`` (the step changes); per-demonstration labels, images,
            frames and extras are kept, as :meth:`Trajectories.resample` keeps them.
        obs_key: for Dict observations (goal envs), which entry to use as the state
            (e.g. ``"observation"`` or ``"achieved_goal"``).
        dt: the time step to record, unless the episodes carry one under ``"iocgym"``.

    Returns:
        ``(trajectories, extra)`` where ``extra`` has ``"rewards"`` ``(N, T - 1)`` when every
        episode has rewards (and no resampling happened) and ``"terminal"`` ``(N,)``.
    """
    episodes = list(episodes)
    if not episodes:
        raise ValueError("no episodes given")
    layout = _check_layout(layout) if layout is not None else detect_layout(episodes[0])
    if horizon is not None:
        horizon = integer("horizon", horizon, 2, allow_float=False)
    parsed = [_episode_arrays(ep, layout, obs_key) for ep in episodes]
    lengths = {len(p[0]) for p in parsed}
    dims = {p[0].shape[1] for p in parsed}
    act_dims = {p[1].shape[1] for p in parsed}
    if len(dims) != 1 or len(act_dims) != 1:
        raise ValueError(f"episodes disagree on observation dims {sorted(dims)} or action dims {sorted(act_dims)}")
    resample = horizon is not None and lengths != {int(horizon)}
    if len(lengths) != 1 and horizon is None:
        raise ValueError(f"episodes have different lengths {sorted(lengths)[:5]}...: pass horizon= to resample them")
    if resample:
        states = np.stack([_resample_time(p[0], int(horizon)) for p in parsed])
        actions = None
        if next(iter(act_dims)) > 0:
            # actions live on the T - 1 transitions: resample them over their own time axis
            actions = np.stack([_resample_time(p[1], int(horizon) - 1) for p in parsed])
    else:
        states = np.stack([p[0] for p in parsed])
        actions = np.stack([p[1] for p in parsed]) if next(iter(act_dims)) > 0 else None
    extra: dict[str, np.ndarray] = {"terminal": np.array([p[3] for p in parsed])}
    if not resample and all(p[2] is not None for p in parsed):
        extra["rewards"] = np.stack([p[2] for p in parsed])

    metas = [ep.get("iocgym") for ep in episodes]
    phase, labels, extras, images, frames = None, {}, {}, None, None
    if all(isinstance(m, dict) for m in metas):
        label_keys = set(metas[0].get("labels", {}))
        extra_keys = set(metas[0].get("extras", {}))
        for i, m in enumerate(metas):
            if "phase" not in m or set(m.get("labels", {})) != label_keys or set(m.get("extras", {})) != extra_keys:
                raise ValueError(f"episode {i}'s 'iocgym' entry disagrees with episode 0's: every episode needs "
                                 f"a phase and the labels {sorted(label_keys)} and extras {sorted(extra_keys)}")
        labels = {k: np.array([m["labels"][k] for m in metas], dtype=_label_dtype(metas, k)) for k in label_keys}
        if resample:  # the per-step extras (leading dimension the episode's length) do not fit the new grid
            lengths_i = [len(p[0]) for p in parsed]
            extra_keys = {k for k in extra_keys
                          if all(np.ndim(m["extras"][k]) == 0 or np.shape(m["extras"][k])[0] != t
                                 for m, t in zip(metas, lengths_i))}
        extras = {k: np.stack([np.asarray(m["extras"][k]) for m in metas]) for k in extra_keys}
        if all("image" in m for m in metas):
            images = np.stack([m["image"] for m in metas])
        if all("frames" in m for m in metas):
            frames = np.stack([m["frames"] for m in metas])
        if not resample:
            phase = np.asarray(metas[0]["phase"])
            if actions is not None and all("final_action" in m for m in metas):
                actions = np.concatenate([actions, np.stack([m["final_action"] for m in metas])[:, None]], axis=1)
            if dt is None and metas[0].get("dt") is not None:
                dt = float(metas[0]["dt"])
    traj = Trajectories(states=states, phase=phase, actions=actions, images=images, frames=frames,
                        labels=labels, extras=extras, dt=dt)
    return traj, extra


def episodes_from_rollouts(
    observations: Sequence[np.ndarray],
    actions: Sequence[np.ndarray],
    rewards: Sequence[np.ndarray],
    terminated: Sequence[bool],
    layout: Layout = "minari",
) -> list[dict[str, Any]]:
    """Episode dicts from ragged rollouts (e.g. collected from an env), without aligning them."""
    _check_layout(layout)
    if not (len(observations) == len(actions) == len(rewards) == len(terminated)):
        raise ValueError("observations, actions, rewards and terminated need one entry per episode")
    out = []
    for i, (o, a, r, term) in enumerate(zip(observations, actions, rewards, terminated)):
        o, a, r = np.asarray(o, float), np.asarray(a, float), np.asarray(r, float)
        if len(a) != len(o) - 1 or len(r) != len(o) - 1:
            raise ValueError(f"episode {i}: {len(o)} observations need {len(o) - 1} actions and rewards, "
                             f"got {len(a)} and {len(r)}")
        if layout == "minari":
            tm, tr = np.zeros(len(r), bool), np.zeros(len(r), bool)
            if len(r):
                (tm if term else tr)[-1] = True
            out.append({"id": i, "observations": o, "actions": a, "rewards": r, "terminations": tm,
                        "truncations": tr, "infos": {}})
        else:
            out.append({"obs": o, "acts": a, "rews": r, "infos": None, "terminal": bool(term)})
    return out
