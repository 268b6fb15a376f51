"""``iocgym bench env-speed``: environment steps per second, iocgym vs Gymnasium's ``Pusher-v5``.

Every environment of :data:`iocgym.envs.ENV_SPECS` (so environments registered later appear by
themselves) is made with ``gymnasium.make`` (default wrappers, environment checker off), reset
with a fixed seed and stepped with a fixed pseudo-random action sequence from its own action
space (reset on termination/truncation; reset time is included). ``Pusher-v5`` is timed in the
same run with the same ``frame_skip`` as each MuJoCo environment that has one (a ``frame_skip``
attribute), so ``ratio = env steps/s / Pusher steps/s`` compares equal simulation work per
step; environments without ``frame_skip`` are compared with Pusher's default (5). Each of
``repeats`` rounds times the environment and Pusher back to back (alternating which goes first);
``steps/s`` and ``Pusher-v5 steps/s`` are the medians over rounds, ``ratio`` is the median of the
per-round ratios and ``ratio range`` their minimum and maximum: pairing the two timings of a round
damps the effect of other processes on a shared machine, whose load average is noted. BLAS runs
single-threaded (``threadpoolctl``), as for every benchmark.

Options (``--set key=value``): ``steps`` (per timing round; default 3000, quick 500),
``repeats`` (rounds; default 5, quick 2), ``envs`` (comma-separated ids; default all).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, finish, machine_note, name_list, progress,
                                      refuse_agents, typed_options)

DESCRIPTION = "steps per second of every iocgym environment and of Gymnasium's Pusher-v5 (same frame skip), as a ratio"
PROTOCOL = None
DEFAULT_AGENTS: list[str] = []
NO_AGENTS_REASON = "it times every registered environment"
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
COLUMNS = ["env", "frame_skip", "dt (s)", "steps/s", "Pusher-v5 steps/s", "ratio", "ratio range", "rounds"]
_OPTIONS = {"steps", "repeats", "envs"}
PUSHER = "Pusher-v5"


def _actions(env: Any, n: int, seed: int) -> list[Any]:
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(n)]


def steps_per_second(env: Any, actions: list[Any], seed: int) -> float:
    """Wall-clock steps/s of ``env`` over ``actions`` (resets on episode end are included)."""
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0)


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Time every registered environment against Pusher-v5 (see the module docstring).

    With ``config.dry_run``: the options checked (and that no agents are named), then ``None``
    before any environment is made.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _run(config)


def _run(config: BenchmarkConfig) -> BenchmarkResult | None:
    import os

    import gymnasium as gym

    import iocgym  # noqa: F401
    from iocgym.envs import ENV_SPECS

    unknown = sorted(set(config.options) - _OPTIONS)
    if unknown:
        raise ValueError(f"unknown env-speed option(s) {unknown}; allowed: {sorted(_OPTIONS)}")
    options = typed_options("env-speed", config.options, {"steps": int, "repeats": int, "envs": str})
    refuse_agents("env-speed", config, NO_AGENTS_REASON)
    steps = options.get("steps", 500 if config.quick else 3000)
    repeats = options.get("repeats", 2 if config.quick else 5)
    for key, value in (("steps", steps), ("repeats", repeats)):
        if value < 1:
            raise ValueError(f"env-speed option {key} must be >= 1, got {value}")
    ids = [s.id for s in ENV_SPECS]
    if "envs" in options:
        wanted = name_list("env-speed", "envs", options["envs"], "iocgym/InvertedPendulum-v0")
        bad = [e for e in wanted if e not in ids]
        if bad:
            raise ValueError(f"env-speed option envs names unknown env id(s) {bad}; registered: {ids}")
        ids = wanted
    if config.dry_run:
        return None
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    pushers: dict[int, Any] = {}
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    for env_id in progress(ids, config, desc="env-speed"):
        try:
            env = gym.make(env_id, disable_env_checker=True)
        except Exception as exc:  # an env that cannot be built here (missing optional data) is reported, not fatal
            notes.append(f"{env_id}: not timed ({type(exc).__name__}: {exc})")
            continue
        own_skip = getattr(env.unwrapped, "frame_skip", None)
        fs = int(own_skip) if own_skip is not None else 5
        if fs not in pushers:
            pushers[fs] = gym.make(PUSHER, frame_skip=fs, disable_env_checker=True)
        pusher = pushers[fs]
        acts = _actions(env, steps, config.seed)
        pacts = _actions(pusher, steps, config.seed)
        steps_per_second(env, acts[: max(1, steps // 10)], config.seed)  # warm-up (caches, first reset)
        steps_per_second(pusher, pacts[: max(1, steps // 10)], config.seed)
        mine, theirs = [], []
        for r in range(repeats):
            if r % 2 == 0:
                mine.append(steps_per_second(env, acts, config.seed + r))
                theirs.append(steps_per_second(pusher, pacts, config.seed + r))
            else:
                theirs.append(steps_per_second(pusher, pacts, config.seed + r))
                mine.append(steps_per_second(env, acts, config.seed + r))
        ratios = np.array(mine) / np.array(theirs)
        rows.append({"env": env_id, "frame_skip": fs if own_skip is not None else "none (Pusher at 5)", "dt (s)": float(getattr(env.unwrapped, "dt", float("nan"))),
                     "steps/s": float(np.median(mine)), "Pusher-v5 steps/s": float(np.median(theirs)),
                     "ratio": float(np.median(ratios)), "ratio range": f"{ratios.min():.4g}-{ratios.max():.4g}",
                     "rounds": repeats})
        env.close()
    for p in pushers.values():
        p.close()
    load1 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    notes.append(f"{steps} random actions per round, {repeats} rounds (env and Pusher-v5 back to back, alternating order); "
                 "gymnasium.make wrappers, env checker off; ratio = median over rounds of env / Pusher-v5 steps/s at the same frame_skip")
    notes.append(f"1-minute load average {load0:.1f} at the start, {load1:.1f} at the end (other processes share the cores)")
    notes.append(machine_note())
    return finish(BenchmarkResult("env-speed", rows, COLUMNS, notes), config.out)
