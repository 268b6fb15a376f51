"""``iocgym bench sb3``: Stable-Baselines3 PPO / SAC / TD3 on every iocgym environment's own reward.

For each registered environment (``iocgym.envs.ENV_SPECS``, so environments that land later
appear by themselves) and each agent, the benchmark trains for the budget of
``iocgym/agents/baselines/sb3_hyperparams.toml`` (``quick_timesteps`` with ``--quick``),
evaluates the deterministic policy over fixed seeds with SB3's ``evaluate_policy`` (episode
``i`` from ``reset(seed=10000 + i)``, disjoint from the training seeds), and prints an
rl-zoo3-style table: algorithm, environment, mean / std return, success rate where the
environment reports ``is_success``, timesteps, wall time. One learning-curve PNG per
environment shows the training-episode returns (moving average) and the periodic fixed-seed
evaluations.

Where a reference controller exists its return over the same seeds is in the table too:
``iocgym/InvertedPendulum-v0`` is compared with the value-iteration expert of section 4.7.1
(the greedy policy of the optimal cost-to-go, :mod:`iocgym.datasets.pendulum`), and the
``vs reference`` column is the agent's return gap relative to it (``(R - R*) / |R*|``; 0 means
as good as the expert, ``-0.1`` is 10 % worse).

Every environment also gets two rows that learn nothing, over the same seeds and on the env as
the agents were evaluated on it (their ``env_kwargs``): **zero action** (the action 0, clipped
into the action box, at every step; what 0 means is each env's own, with its default
``action_type``: no torque on the pendulum; on KukaLetterWriting the reference at the workspace
centre, the geometric middle of the stiffness range (300 N/m of 30-3000) and half the pressing
force (5 N); every tripod joint at mid-range on AllegroPenWriting; the scripted word on
KukaAllegroWriting; the end effector held, suction off, on BaxterMailDelivery; the arm held at the
centre of the writing area on ImageToMotionWriting)
and **random actions** (uniform over the box, the action space seeded with the episode's seed).
A learned agent below both has learned nothing useful; they are dash-dotted grey lines on the curves
(:func:`floor_returns`; one work unit per environment, in parallel under ``--jobs`` like the
training cells).

Options (``--set key=value``): ``envs`` (comma-separated ids; default all registered),
``timesteps`` (one budget for every run), ``scale`` (multiplies every table budget),
``scale_envs`` (a JSON object ``{env_id: factor}`` overriding ``scale`` per environment),
``n_eval`` (evaluation episodes, default 20; 5 with ``--quick``), ``eval_points`` (evaluations
on the learning curve over 3 seeds, default 5; 0 with ``--quick``), ``threads`` (``torch.set_num_threads``
per run, default 1), ``floors`` (false: no zero-action / random-action rows), ``resume`` (true:
reuse the cells of an earlier run in the same ``--out`` whose settings are identical; every
finished cell is written at once to ``OUT/cells/*.json``, so a long full run that is stopped
keeps what it finished). ``--jobs N`` trains the (environment,
agent) cells in N worker processes, ``--backend loky|ray [--address ...]`` chooses where
(:mod:`iocgym.benchmarks.parallel`); the numbers equal the serial run's for the same seed.

SB3 rows in task benchmarks: :func:`train_sb3_agents` trains registered SB3 agents as work
units of another benchmark (saved and loaded back, so every backend evaluates the same
weights); ``kuka-impedance`` and ``mail-delivery`` use it when ``--agents`` names SB3 agents.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from iocgym.benchmarks import refuse_agent_problems
from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, finish, machine_note, name_list,
                                      typed_options)
from iocgym.core.checks import finite_float, integer

DESCRIPTION = "Stable-Baselines3 PPO/SAC/TD3 on every iocgym environment's own reward (rl-zoo3-style table)"
PROTOCOL = "Policy"
DEFAULT_AGENTS = ["sb3-ppo", "sb3-sac"]
PARALLEL_UNITS = "(environment, agent) cells"
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
COLUMNS = ["algo", "env", "mean return", "std return", "success rate", "reference", "vs reference",
           "timesteps", "train time (s)", "eval episodes", "hyperparams"]
EVAL_SEED = 10_000
_OPTIONS = {"envs", "timesteps", "scale", "scale_envs", "n_eval", "eval_points", "threads", "resume", "floors"}
#: the policies of the rows that learn nothing (see :func:`floor_returns`), in row order
FLOORS = ("zero action", "random actions")


def _pendulum_expert_act(env_id: str) -> Callable[[Any], Callable[[np.ndarray], np.ndarray]]:
    """The value-iteration expert of 4.7.1 acting on the env's true state (``env.unwrapped``)."""
    from iocgym.datasets.pendulum import solve_pendulum

    expert_cache: dict[str, Any] = {}

    def make_act(env: Any) -> Callable[[np.ndarray], np.ndarray]:
        base = env.unwrapped
        if "expert" not in expert_cache:
            expert_cache["expert"] = solve_pendulum(model=getattr(base, "dynamics", None))
        expert = expert_cache["expert"]

        def act(_obs: np.ndarray) -> np.ndarray:
            x = np.asarray(base.state, dtype=np.float64).reshape(1, 2)
            return np.asarray(expert.mdp.greedy_actions(expert.solution.values, x), dtype=np.float32).reshape(1, -1)

        return act

    return make_act


#: env id -> (reference name, builder of an ``act`` bound to one env instance)
REFERENCES: dict[str, tuple[str, Callable[[str], Callable[[Any], Callable]]]] = {
    "iocgym/InvertedPendulum-v0": ("value-iteration expert (4.7.1)", _pendulum_expert_act),
}


def _run_episode(env: Any, act: Callable[[Any], np.ndarray], seed: int) -> tuple[float, int, dict[str, Any]]:
    """One episode of ``act(obs)`` from ``reset(seed=seed)``, the action space seeded alike:
    ``(return, length, last info)``."""
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    ret, length, done, info = 0.0, 0, False, {}
    while not done:
        obs, r, term, trunc, info = env.step(act(obs))
        ret += float(r)
        length += 1
        done = term or trunc
    return ret, length, info


def reference_return(env_id: str, n_episodes: int, seed: int = EVAL_SEED) -> tuple[str, float] | None:
    """Mean return of the env's reference controller over the evaluation seeds (None if none)."""
    if env_id not in REFERENCES:
        return None
    import gymnasium

    name, builder = REFERENCES[env_id]
    make_act = builder(env_id)
    total = []
    for i in range(n_episodes):
        env = gymnasium.make(env_id)
        act = make_act(env)
        total.append(_run_episode(env, lambda obs: act(obs)[0], seed + i)[0])
        env.close()
    return name, float(np.mean(total))


def zero_action(space: Any) -> np.ndarray:
    """The action 0 clipped into a ``Box`` (its nearest point to 0); ValueError for other spaces."""
    from gymnasium import spaces

    if not isinstance(space, spaces.Box):
        raise ValueError(f"zero action is defined for Box action spaces, got {space}")
    return np.clip(np.zeros(space.shape), space.low, space.high).astype(space.dtype)


def floor_returns(env_id: str, n_episodes: int, seed: int = EVAL_SEED,
                  env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Returns of the two policies that learn nothing, episode ``i`` from ``reset(seed=seed + i)``.

    ``"zero action"``: :func:`zero_action` at every step; ``"random actions"``: a uniform sample of
    the action space, which is seeded with ``seed + i`` at the start of episode ``i`` (so episode
    ``i``'s actions do not depend on how many episodes ran before). The env is
    ``gymnasium.make(env_id, **env_kwargs)`` (the agents' ``env_kwargs``, e.g. a quick run's
    shorter episodes; observation wrappers do not matter to policies that ignore the
    observation). Maps each name of :data:`FLOORS` to an
    :class:`~iocgym.agents.baselines.sb3.EvalResult`; the zero-action entry is absent for an
    action space that is not a ``Box``.
    """
    import gymnasium
    from gymnasium import spaces

    from iocgym.agents.baselines.sb3 import EvalResult

    seeds = seed + np.arange(integer("n_episodes", n_episodes, 1, allow_float=False))

    def make() -> Any:
        return gymnasium.make(env_id, **(env_kwargs or {}))

    probe = make()
    space = probe.action_space
    probe.close()
    # policy name -> its constant action (None: sampled); no zero action outside a Box
    fixed: dict[str, np.ndarray | None] = {"zero action": zero_action(space)} if isinstance(space, spaces.Box) else {}
    fixed["random actions"] = None
    results: dict[str, Any] = {}
    for name, constant in fixed.items():
        returns, lengths, successes = np.zeros(seeds.size), np.zeros(seeds.size, dtype=int), []
        for i, s in enumerate(seeds):
            env = make()
            act = (lambda _obs: constant) if constant is not None else (lambda _obs: env.action_space.sample())
            returns[i], lengths[i], info = _run_episode(env, act, int(s))
            successes.append(info.get("is_success"))
            env.close()
        has_success = all(ok is not None for ok in successes)
        results[name] = EvalResult(returns, lengths, np.array(successes, dtype=bool) if has_success else None, seeds)
    return results


def _floor_tasks(env_id: str, env_cells: list[dict[str, Any]], n_eval: int) -> list[dict[str, Any]]:
    """One :func:`_floor_unit` per distinct ``env_kwargs`` the env's agents ran with."""
    import json

    kwarg_sets = {json.dumps(c.get("env_kwargs") or {}, sort_keys=True) for c in env_cells} or {"{}"}
    return [{"env_id": env_id, "n_eval": n_eval, "env_kwargs": json.loads(text)} for text in sorted(kwarg_sets)]


def _floor_unit(task: dict[str, Any]) -> list[dict[str, Any]]:
    """The :data:`FLOORS` rows of one (env, env_kwargs); runs in a worker process under ``--jobs``."""
    import json

    from iocgym._gl import default_mujoco_gl
    default_mujoco_gl()
    import iocgym  # noqa: F401  (registers the environments in a fresh worker)

    kwargs = task["env_kwargs"]
    rows = []
    for name, res in floor_returns(task["env_id"], task["n_eval"], EVAL_SEED, kwargs).items():
        rows.append({"algo": name, "env": task["env_id"], "mean return": res.mean, "std return": res.std,
                     "success rate": res.success_rate, "timesteps": 0, "train time (s)": 0.0,
                     "eval episodes": len(res.returns),
                     "hyperparams": f"env_kwargs {json.dumps(kwargs, sort_keys=True)}" if kwargs else "-",
                     "env_kwargs": kwargs})
    return rows


def _train_cell(task: dict[str, Any]) -> dict[str, Any]:
    """Train and evaluate one (env, agent) cell; runs in a worker process under ``--jobs``."""
    from iocgym._gl import default_mujoco_gl
    default_mujoco_gl()
    import iocgym  # noqa: F401  (registers the environments in a fresh worker)
    from iocgym.agents import make

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        agent = make(task["agent"], quick=task["quick"], env_id=task["env_id"], seed=task["seed"],
                     n_threads=task["threads"], n_eval_episodes=task["n_eval"], eval_seed=EVAL_SEED,
                     eval_points=task["eval_points"])
        budget = task.get("timesteps")
        if budget is None and task.get("scale") is not None:
            params, _ = agent.resolved_hyperparams(task["env_id"])
            base = params.get("quick_timesteps" if task["quick"] else "n_timesteps")
            budget = max(1, int(round(float(base) * float(task["scale"]))))
        with Timer() as t:
            agent.fit(task["env_id"], total_timesteps=budget)
        res = agent.evaluate()
    cell = {
        "algo": agent.algo.upper(), "env": task["env_id"], "agent": task["agent"],
        "mean return": res.mean, "std return": res.std, "success rate": res.success_rate,
        "timesteps": agent.timesteps_, "train time (s)": t.seconds, "eval episodes": len(res.returns),
        "hyperparams": f"v{agent.hyperparams_version_}", "env_kwargs": dict(agent.env_kwargs_),
        "curve": {"train_t": agent.curve_.train_timesteps, "train_r": agent.curve_.train_returns,
                  "eval_t": agent.curve_.eval_timesteps, "eval_m": agent.curve_.eval_means,
                  "eval_s": agent.curve_.eval_stds},
    }
    if task.get("cell_file"):
        _write_cell(Path(task["cell_file"]), task, cell)
    return cell


def _cell_key(task: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in task.items() if k != "cell_file"}


def _write_cell(path: Path, task: dict[str, Any], cell: dict[str, Any]) -> None:
    """One finished cell as JSON (atomic), with the settings that produced it."""
    import json

    from iocgym.benchmarks.common import atomic_write_text, json_default

    atomic_write_text(path, json.dumps({"task": _cell_key(task), "cell": cell}, default=json_default))


def _read_cell(path: Path, task: dict[str, Any]) -> dict[str, Any] | None:
    """The stored cell of ``task`` if ``path`` holds one for exactly these settings."""
    import json

    try:
        stored = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(stored, dict) or stored.get("task") != json.loads(json.dumps(_cell_key(task))) \
            or not isinstance(stored.get("cell"), dict):
        return None  # not a cell file of these settings: the cell is run again
    if "env_kwargs" not in stored["cell"]:
        return None  # written before cells kept their env_kwargs, which the floor rows need
    return stored["cell"]


def agent_problem(name: str) -> str | None:
    """The sb3 benchmark trains SB3Agent agents only."""
    return None if is_sb3_agent(name) else (f"agent {name!r} is not an SB3Agent; the sb3 benchmark trains SB3Agent agents "
                                            "(sb3-ppo, sb3-sac, sb3-td3 or a subclass registered by a plug-in)")


# ------------------------------------------------------------------ SB3 rows in task benchmarks
def is_sb3_agent(name: str) -> bool:
    """Whether the registered agent ``name`` is an :class:`~iocgym.agents.baselines.sb3.SB3Agent`."""
    from iocgym.agents import get_spec
    from iocgym.agents.baselines.sb3 import SB3Agent

    factory = get_spec(name).resolve()
    return isinstance(factory, type) and issubclass(factory, SB3Agent)


def _train_and_save(task: dict[str, Any]) -> dict[str, Any]:
    """One training unit (runs on the benchmark's backend): fit, save to ``task['path']``."""
    from iocgym._gl import default_mujoco_gl
    default_mujoco_gl()
    import iocgym  # noqa: F401  (registers the environments in a fresh worker)
    from iocgym.agents import make

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        agent = make(task["agent"], quick=task["quick"], env_id=task["env_id"], seed=task["seed"],
                     n_threads=1, hyperparams=task.get("hyperparams"))
        if task.get("env_kwargs"):  # merged over the table's env_kwargs (e.g. quick episode lengths)
            table, _ = agent.resolved_hyperparams(task["env_id"])
            agent.hyperparams = {**(agent.hyperparams or {}),
                                 "env_kwargs": {**table.get("env_kwargs", {}), **task["env_kwargs"]}}
        with Timer() as t:
            agent.fit(task["env_id"], total_timesteps=task.get("timesteps"))
        agent.save(task["path"])
    return {"path": task["path"], "timesteps": agent.timesteps_, "train time (s)": t.seconds,
            "version": agent.hyperparams_version_, "env_kwargs": dict(agent._env_kwargs)}


def train_sb3_agents(units: list[dict[str, Any]], config: BenchmarkConfig, desc: str = "sb3 training") -> list[tuple[Any, dict]]:
    """Train SB3 agents for a task benchmark's rows; returns ``[(loaded agent, info), ...]`` in order.

    Each unit is ``{"agent": name, "env_id": id, "path": folder, "timesteps": budget or None,
    "hyperparams": overrides or None, "env_kwargs": merged over the table's env_kwargs or None}``;
    ``quick`` and ``seed`` come from ``config``. Units run
    through :func:`iocgym.benchmarks.parallel.run_tasks` (``--jobs`` / ``--backend``), each agent
    is saved to its folder and loaded back here, so every backend evaluates the same weights.
    """
    from iocgym.agents.baselines.sb3 import SB3Agent
    from iocgym.benchmarks.parallel import run_tasks

    tasks = [{"quick": config.quick, "seed": config.seed, **u, "path": str(u["path"])} for u in units]
    infos = run_tasks(_train_and_save, tasks, n_jobs=config.n_jobs, progress=config.progress, desc=desc)
    return [(SB3Agent.load(i["path"]), i) for i in infos]


def _env_ids(option: Any) -> list[str]:
    from iocgym.envs import env_ids

    known = env_ids()
    if option is None:
        return known
    wanted = name_list("sb3", "envs", option, "iocgym/InvertedPendulum-v0")
    unknown = [e for e in wanted if e not in known]
    if unknown:
        raise ValueError(f"unknown environment(s) {unknown}; registered: {', '.join(known)}")
    return wanted


def _plot_curves(env_id: str, cells: list[dict[str, Any]], reference: tuple[str, float] | None, out,
                 floors: Sequence[dict[str, Any]] = ()) -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for cell in cells:
        c = cell["curve"]
        t, r = np.asarray(c["train_t"]), np.asarray(c["train_r"])
        if len(r):
            w = max(1, min(20, len(r) // 5))
            smooth = np.convolve(r, np.ones(w) / w, mode="valid")
            line, = ax.plot(t[w - 1:], smooth, label=f"{cell['algo']} train (avg {w})")
            if len(c["eval_t"]):
                ax.errorbar(c["eval_t"], c["eval_m"], yerr=c["eval_s"], fmt="o", color=line.get_color(),
                            capsize=3, label=f"{cell['algo']} eval")
        ax.axhline(cell["mean return"], ls=":", lw=1, color=ax.lines[-1].get_color() if ax.lines else "k",
                   label=f"{cell['algo']} final ({cell['eval episodes']} seeds)")
    if reference is not None:
        ax.axhline(reference[1], color="k", ls="--", label=reference[0])
    several = len({repr(row.get("env_kwargs")) for row in floors}) > 1  # name the env_kwargs only then
    for row in floors:
        grey = "0.45" if row["algo"] == "zero action" else "0.7"
        kwargs = f" {row['env_kwargs'] or '(no env_kwargs)'}" if several else ""
        ax.axhline(row["mean return"], color=grey, ls="-.", lw=1.2, label=f"{row['algo']}{kwargs}")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title(env_id)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / f"curve_{env_id.split('/')[-1]}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _positive_factor(f: Any) -> bool:
    """A positive finite number (not a bool or a string; an int beyond the float range is not finite)."""
    try:
        return isinstance(f, (int, float)) and finite_float("factor", f, 0.0, strict=True) > 0
    except ValueError:
        return False


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Train every agent on every environment, evaluate over fixed seeds, tabulate and plot.

    With ``config.dry_run``: the options and agents checked, then ``None`` before any cell is read
    (``resume``) or trained.
    """
    from iocgym.benchmarks.parallel import run_tasks

    unknown = sorted(set(config.options) - _OPTIONS)
    if unknown:
        raise ValueError(f"unknown sb3 option(s) {unknown}; allowed: {sorted(_OPTIONS)}")
    opts = typed_options("sb3", config.options, {"envs": str, "timesteps": int, "scale": float, "n_eval": int,
                                                  "eval_points": int, "threads": int, "resume": bool,
                                                  "floors": bool})
    if opts.get("threads", 1) < 1:
        raise ValueError(f"sb3 option threads must be >= 1, got {opts['threads']}")
    if opts.get("scale", 1.0) <= 0:
        raise ValueError(f"sb3 option scale must be > 0, got {opts['scale']}")
    if opts.get("timesteps", 1) < 1:
        raise ValueError(f"sb3 option timesteps must be a positive integer, got {opts['timesteps']}")
    agents = config.agents or DEFAULT_AGENTS
    refuse_agent_problems(agent_problem, agents)  # get_spec refuses an unknown name
    envs = _env_ids(opts.get("envs"))
    n_eval = int(opts.get("n_eval", 5 if config.quick else 20))
    eval_points = int(opts.get("eval_points", 0 if config.quick else 5))
    if n_eval < 1:
        raise ValueError(f"sb3 option n_eval must be >= 1, got {n_eval}")
    if eval_points < 0:
        raise ValueError(f"sb3 option eval_points must be >= 0, got {eval_points}")
    if "timesteps" in opts and ("scale" in opts or "scale_envs" in opts):
        raise ValueError("sb3 option timesteps sets one budget for every run; scale and scale_envs multiply the table's "
                         "budgets: give timesteps or the scale options, not both")
    scale_envs = opts.get("scale_envs") if opts.get("scale_envs") is not None else {}  # JSON null: none
    if not isinstance(scale_envs, dict):
        raise ValueError(f"sb3 option scale_envs must be a JSON object {{env_id: factor}}, got {scale_envs!r}")
    if scale_envs:
        _env_ids(",".join(scale_envs))  # a ValueError names unknown ids
        bad = {e: f for e, f in scale_envs.items() if not _positive_factor(f)}
        if bad:
            raise ValueError(f"sb3 option scale_envs needs a positive number per env, got {bad}")
    if config.dry_run:
        return None
    tasks = [
        {"agent": a, "env_id": e, "quick": config.quick, "seed": config.seed, "threads": int(opts.get("threads", 1)),
         "n_eval": n_eval, "eval_points": eval_points, "timesteps": opts.get("timesteps"),
         "scale": scale_envs.get(e, opts.get("scale"))}
        for e in envs for a in agents
    ]
    for t in tasks:
        t["cell_file"] = str(config.out / "cells" / f"{t['env_id'].split('/')[-1]}__{t['agent']}.json")
    resume = bool(opts.get("resume", False))
    cells: list[Any] = [_read_cell(Path(t["cell_file"]), t) if resume else None for t in tasks]
    # the long reference cells first, so that parallel workers finish together; rows keep their order
    order = sorted((i for i in range(len(tasks)) if cells[i] is None),
                   key=lambda i: (tasks[i]["env_id"] not in REFERENCES, i))
    with Timer() as wall:
        done = run_tasks(_train_cell, [tasks[i] for i in order], n_jobs=config.n_jobs, progress=config.progress,
                         desc="sb3")
    for i, cell in zip(order, done):
        cells[i] = cell
    reused = len(tasks) - len(order)
    references = {e: reference_return(e, n_eval) for e in envs}
    floor_tasks = [t for e in envs for t in _floor_tasks(e, [c for c in cells if c["env"] == e], n_eval)] \
        if opts.get("floors", True) else []
    with Timer() as floor_wall:
        floor_rows = [r for unit in run_tasks(_floor_unit, floor_tasks, n_jobs=config.n_jobs,
                                              progress=config.progress, desc="sb3 floors") for r in unit]
    config.out.mkdir(parents=True, exist_ok=True)
    files, rows = [], []
    for e in envs:
        ref = references[e]
        env_cells = [c for c in cells if c["env"] == e]
        floors = [r for r in floor_rows if r["env"] == e]
        for c in env_cells + floors:
            c["reference"] = ref[1] if ref else float("nan")
            c["vs reference"] = (c["mean return"] - ref[1]) / abs(ref[1]) if ref and ref[1] != 0 else float("nan")
        files.append(_plot_curves(e, env_cells, ref, config.out, floors))
        rows += [{k: v for k, v in c.items() if k != "curve"} for c in env_cells] + floors
    notes = [
        f"{'quick (CI) budgets' if config.quick else 'budgets'} from sb3_hyperparams.toml"
        + (f" x {opts['scale']}" if opts.get("scale") is not None else "")
        + (f" (per env: {scale_envs})" if scale_envs else "") + "; "
        f"evaluation: deterministic policy, {n_eval} episodes from reset(seed={EVAL_SEED} + i); seed {config.seed}.",
        "success rate: fraction of evaluation episodes whose last info had is_success (n/a: the env reports none).",
        "vs reference: (mean return - reference) / |reference|; the pendulum reference is the value-iteration expert "
        "of section 4.7.1 over the same seeds (0 = expert level, -0.1 = 10% worse).",
        f"total wall time {wall.seconds:.0f} s with --jobs {config.n_jobs}"
        + (f" ({reused} of {len(tasks)} cells reused from an earlier identical run, resume=true)" if reused else "")
        + f"; {machine_note()}.",
    ]
    for e, ref in references.items():
        if ref:
            notes.append(f"{e}: {ref[0]} mean return {ref[1]:.4g}.")
    if opts.get("floors", True):
        notes.append("zero action / random actions: policies that learn nothing, over the same seeds (the action 0 "
                     "clipped into the action box at every step; uniform actions, the action space seeded with the "
                     f"episode's seed); hyperparams shows the env_kwargs they ran with where the agents had any; "
                     f"{floor_wall.seconds:.0f} s with --jobs {config.n_jobs}.")
    result = BenchmarkResult("sb3", rows, COLUMNS, notes, files)
    return finish(result, config.out)
