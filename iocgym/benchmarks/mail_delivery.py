"""Benchmark ``mail-delivery`` (thesis 4.7.3.2): demonstration clustering (Fig. 4.22), the
multi-mode cloner baseline of Table 4.1, and Tables 4.1-4.2 of the mode filter, on
``iocgym/BaxterMailDelivery-v0``.

The benchmark is organised in parts, chosen with ``--part NAME`` or a comma list such as
``--part clustering,cloner`` (default ``all``):

* ``clustering`` - Fig. 4.22: over ``n_sets`` independent demonstration sets (12 demonstrations,
  4 per mode, a new layout each; :func:`iocgym.datasets.mail_delivery.mail_delivery_demonstrations`)
  the task-parameterized trajectories (eq. 2.23, resampled to ``horizon`` phase steps) are grouped
  into 3 clusters by K-means (best of ``kmeans_init`` = 500 initializations) and by the random-trees
  embedding (``n_trees`` = 1,000 trees, shared-leaf affinity, spectral clustering; Algorithm 3
  entropy splits with ``N_D^min`` = 3 and 4, and scikit-learn's totally random trees). The table
  gives the adjusted Rand index against the true (latent) modes, mean +- sd over the sets, and the
  fraction of sets clustered perfectly. ``fig_4_22.png`` shows the first set in the box-1 frame.
* ``cloner`` - Table 4.1 "Baseline": the multi-mode behaviour cloner (K-means groups, a TP-GMM per
  group, the most likely mode followed at every step; :class:`~iocgym.agents.baselines.tpgmm.MultiModeCloner`)
  is trained on one demonstration set and run in the environment on ``trials`` = 5 random layouts
  per intended mode with robot motor noise ``motor_noise`` (fraction of the torque limits). A trial
  succeeds when the delivered box and the visited area realize the intended mode
  (``info["executed_mode"] == mode``). Rows: the cloner with K-means groups, the cloner on the true
  groups ("a TPGMM is trained over the perfectly clustered data", 4.7.3.2 C), the scripted
  demonstrator on the same layouts (a check that the layouts are solvable), an ablation that keeps the intended group's TP-GMM
  without switching (separating reproduction errors from mode-switching errors), and the thesis's row.
  K-means groups are matched to modes by the Hungarian assignment on the training labels (the
  labels are used for this evaluation mapping only). ``fig_4_24.png`` plots the mode followed over
  time (Fig. 4.24).

* ``tables`` - Tables 4.1 and 4.2 of the proposed approach against the multi-mode cloner, with
  the belief and cost figures (Fig. 4.24-4.25, 4.28), the GIFs and ``rollouts.csv``: the
  ``mail-delivery-tables`` benchmark (:mod:`iocgym.benchmarks.mail_delivery_tables`, where its
  protocol and options are documented) run with the same seed and merged into this table, so that
  ``iocgym bench mail-delivery`` gives every table of 4.7.3.2. Its ``--set`` options are passed
  on (``trials``, ``motor_noise``, ``n_trees``, ``kmeans_init``, ``train_horizon`` and
  ``n_per_mode`` set both parts when given; each part keeps its own defaults otherwise); it runs
  both of its methods whatever ``--agents`` names.

``--quick`` shrinks every size (stated in the notes).

**RL rows (opt-in).** Stable-Baselines3 agents named in ``--agents`` (``sb3-ppo``, ``sb3-sac``,
``sb3-td3`` or any registered ``SB3Agent``; e.g. ``--agents multimode-cloner,sb3-sac``) add rows
to the cloner part: each is trained on the environment's own reward, with the cloner trials'
motor noise, on ``iocgym/BaxterMailDelivery-v0`` (``base``: displacement actions, the intended
mode is *not* observed, so only "consistent delivery" - the env's own success - is comparable)
and on ``iocgym/BaxterMailDeliveryGoal-v0`` (``goal``: the intended mode's box and via area are
the desired goal; SAC there uses hindsight experience replay, SAC+HER), chosen by option
``sb3_env`` (``base``, ``goal`` or ``base,goal``, the default), then run on the same layouts,
intended modes and motor noise as the cloner. Sample budget: option ``sb3_timesteps`` (default
the ``n_timesteps`` of ``sb3_hyperparams.toml``: PPO 30,000, SAC 8,000 steps of 0.02 s; with
``--quick`` its ``quick_timesteps``), stated in each row, beside the cloner's 12
demonstrations. The training units run on ``--jobs`` / ``--backend``.
"""

from __future__ import annotations

import copy
import dataclasses
import warnings
from typing import Any

import numpy as np

from iocgym.benchmarks.common import BenchmarkConfig, BenchmarkResult, Timer, finish, machine_note, progress, typed_options

DESCRIPTION = ("Mail delivery (4.7.3.2): trajectory clustering ARI (Fig. 4.22), the multi-mode cloner baseline and "
               "Tables 4.1 / 4.2 of the mode filter")
PROTOCOL = None
DEFAULT_AGENTS = ["multimode-cloner"]
PARTS = ("clustering", "cloner", "tables")
PARALLEL_UNITS = "SB3 training runs (SB3 agent x env variant; only with SB3 agents)"
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
SB3_ENVS = {"base": "iocgym/BaxterMailDelivery-v0", "goal": "iocgym/BaxterMailDeliveryGoal-v0"}
THESIS_BASELINE = ("1/5", "0/5", "0/5")

_FULL = {"n_sets": 20, "n_trees": 1000, "kmeans_init": 500, "horizon": 20, "trials": 5, "motor_noise": 0.02,
         "train_horizon": 200, "n_per_mode": 4}
_QUICK = {"n_sets": 2, "n_trees": 100, "kmeans_init": 50, "horizon": 20, "trials": 1, "motor_noise": 0.02,
          "train_horizon": 100, "n_per_mode": 4}


def _options(config: BenchmarkConfig) -> dict[str, Any]:
    opts = dict(_QUICK if config.quick else _FULL)
    opts["part"] = "all"
    opts["sb3_env"] = "base,goal"
    opts["sb3_timesteps"] = None
    from iocgym.benchmarks import mail_delivery_tables

    unknown = set(config.options) - set(opts) - mail_delivery_tables.OPTION_NAMES
    if unknown:
        allowed = sorted(set(opts) | mail_delivery_tables.OPTION_NAMES)
        raise ValueError(f"unknown mail-delivery option(s) {sorted(unknown)}; allowed: {allowed}")
    opts.update(typed_options("mail-delivery", {k: v for k, v in config.options.items() if k in opts},
                              {**_FULL, "part": str, "sb3_env": str, "sb3_timesteps": int}))
    names = [n.strip() for n in str(opts["part"]).split(",")]
    if set(names) - set(PARTS + ("all",)):
        raise ValueError(f"mail-delivery option part must be one of {PARTS + ('all',)} or a comma list of parts, got {opts['part']!r}")
    opts["parts"] = PARTS if "all" in names else tuple(p for p in PARTS if p in names)
    for k in ("n_sets", "n_trees", "kmeans_init", "horizon", "trials", "train_horizon", "n_per_mode"):
        if int(opts[k]) != opts[k] or opts[k] < 1:
            raise ValueError(f"mail-delivery option {k} must be a positive integer, got {opts[k]!r}")
    if not (np.isfinite(opts["motor_noise"]) and opts["motor_noise"] >= 0):
        raise ValueError(f"mail-delivery option motor_noise must be >= 0, got {opts['motor_noise']!r}")
    variants = [v.strip() for v in str(opts["sb3_env"]).split(",") if v.strip()]
    if not variants or set(variants) - set(SB3_ENVS):
        raise ValueError(f"mail-delivery option sb3_env must be a comma list of {sorted(SB3_ENVS)}, got {opts['sb3_env']!r}")
    opts["sb3_env"] = variants
    t = opts["sb3_timesteps"]
    if t is not None and (int(t) != float(t) or int(t) < 1):
        raise ValueError(f"mail-delivery option sb3_timesteps must be a positive integer, got {t!r}")
    # a bad tables option fails before any part runs, and even when the tables part does not run
    mail_delivery_tables._options(_tables_config(config))
    unused = sorted(set(config.options) - set(opts) - {"part"}) if "tables" not in opts["parts"] else []
    if unused:
        import warnings

        warnings.warn(f"mail-delivery option(s) {unused} only set the tables part, which this run "
                      f"(part {','.join(opts['parts'])}) does not include", stacklevel=2)
    return opts


def _tables_config(config: BenchmarkConfig) -> BenchmarkConfig:
    """The ``mail-delivery-tables`` configuration of the ``tables`` part: this run's seed, sizes and
    output folder, its own default methods, and the options it takes."""
    from iocgym.benchmarks.mail_delivery_tables import OPTION_NAMES

    options = {k: v for k, v in config.options.items() if k in OPTION_NAMES}
    return dataclasses.replace(config, agents=None, options=options)


# ---------------------------------------------------------------------------------------------
def run_clustering(config: BenchmarkConfig, opts: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str], list]:
    """The clustering part: rows, notes and written files."""
    from sklearn.metrics import adjusted_rand_score

    from iocgym.agents.trajectory_clustering import KMeansClustering, RandomTreesClustering
    from iocgym.core.frames import task_parameterized_state
    from iocgym.datasets.mail_delivery import mail_delivery_demonstrations

    seeds = np.random.SeedSequence([config.seed, 422]).spawn(int(opts["n_sets"]))
    methods = {
        f"K-means (best of {opts['kmeans_init']} inits)":
            lambda s: KMeansClustering(3, n_init=int(opts["kmeans_init"]), random_state=s),
        f"random trees, entropy splits (Alg. 3), N_min=3, {opts['n_trees']} trees":
            lambda s: RandomTreesClustering(3, n_estimators=int(opts["n_trees"]), min_samples_leaf=3, random_state=s),
        f"random trees, entropy splits (Alg. 3), N_min=4, {opts['n_trees']} trees":
            lambda s: RandomTreesClustering(3, n_estimators=int(opts["n_trees"]), min_samples_leaf=4, random_state=s),
        f"random trees, totally random (depth 3), {opts['n_trees']} trees":
            lambda s: RandomTreesClustering(3, n_estimators=int(opts["n_trees"]), splitter="random", max_depth=3,
                                            min_samples_leaf=2, random_state=s),
    }
    scores: dict[str, list[float]] = {m: [] for m in methods}
    times: dict[str, float] = {m: 0.0 for m in methods}
    first: dict[str, Any] = {}
    for i, ss in enumerate(progress(seeds, config, "clustering sets")):
        rng = np.random.default_rng(ss)
        demos = mail_delivery_demonstrations(n_per_mode=int(opts["n_per_mode"]), seed=rng, horizon=int(opts["horizon"]))
        X = task_parameterized_state(demos.states, demos.frames, demos.phase)
        y = demos.labels["mode"]
        seed = int(rng.integers(2**31))
        for name, make in methods.items():
            with Timer() as t, warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # disconnected affinity graphs are expected
                labels = make(seed).fit_predict(X)
            times[name] += t.seconds
            scores[name].append(float(adjusted_rand_score(y, labels)))
            if i == 0:
                first[name] = labels
        if i == 0:
            first["_demos"] = demos
    rows = []
    for name in methods:
        s = np.array(scores[name])
        rows.append({"part": "clustering", "method": name, "ARI mean": float(s.mean()), "ARI sd": float(s.std(ddof=0)),
                     "ARI = 1": f"{int(np.sum(s > 1 - 1e-12))}/{len(s)}", "s / set": times[name] / len(s)})
    notes = [
        f"clustering: {opts['n_sets']} demonstration sets of {3 * opts['n_per_mode']} (new layout each), "
        f"task-parameterized trajectories (6 AR-tag frames x 3 + phase = 19 dims) at {opts['horizon']} phase steps; "
        "ARI against the true modes (mean +- sd over sets). Thesis (Fig. 4.22): K-means poor, random trees better.",
    ]
    files = [_plot_clustering(config, first)]
    return rows, notes, files


def _plot_clustering(config: BenchmarkConfig, first: dict[str, Any]):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from iocgym.core.frames import to_frames

    demos = first.pop("_demos")
    local = to_frames(demos.states, demos.frames[:, 4][:, None])[:, :, 0]  # in the box-1 frame
    short = {"K-means": "K-means", "N_min=3": "random trees (Alg. 3), N_min=3",
             "N_min=4": "random trees (Alg. 3), N_min=4", "totally": "totally random trees"}
    panels = [("true modes", demos.labels["mode"])] + [
        (next(v for k, v in short.items() if k in n), lab) for n, lab in first.items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(2.6 * len(panels), 3.4), sharex=True, sharey=True)
    colors = np.array(["tab:cyan", "tab:orange", "tab:red"])
    truth = demos.labels["mode"]
    for ax, (title, lab) in zip(axes, panels):
        # clusters are coloured as the mode they are matched to (Hungarian assignment; display only)
        mode_of_cluster = np.argsort(_match_groups(np.asarray(lab), truth))
        for traj, c in zip(local, mode_of_cluster[np.asarray(lab)]):
            ax.plot(traj[:, 0], traj[:, 1], ":", color=colors[int(c) % 3], lw=1.5)
            ax.plot(traj[-1, 0], traj[-1, 1], "o", color=colors[int(c) % 3], ms=4)
        ax.plot(0, 0, "ks", ms=6)
        ax.set_title(title, fontsize=8)
        ax.set_aspect("equal")
    axes[0].set_xlabel("x in box-1 frame (m)")
    axes[0].set_ylabel("y (m)")
    fig.suptitle("Fig. 4.22: demonstrations clustered into three modes (box-1 frame, XY; colour = matched mode, "
                 "cyan 0 / orange 1 / red 2)", fontsize=9)
    fig.tight_layout()
    path = config.out / "fig_4_22.png"
    config.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
def _match_groups(groups: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """``group_of_mode[m]``: the Hungarian assignment of K-means groups to true modes."""
    from scipy.optimize import linear_sum_assignment

    k = int(max(groups.max(), labels.max())) + 1
    C = np.zeros((k, k))
    np.add.at(C, (labels, groups), 1)
    rows, cols = linear_sum_assignment(-C)
    out = np.zeros(k, dtype=int)
    out[rows] = cols
    return out


def _rollout_cloner(env, cloner, group_of_mode, mode: int, seed: int) -> tuple[bool, bool, list[int]]:
    from iocgym.envs.baxter_mail_delivery import OBS_INDEX, frames_from_observation

    obs, info = env.reset(seed=seed, options={"mode": mode})
    cloner.reset(int(group_of_mode[mode]))
    mode_of_group = np.argsort(group_of_mode)
    followed = []
    dt = env.unwrapped.dt
    done = False
    while not done:
        frames = frames_from_observation(obs)
        target, grasp, g = cloner.step(obs[OBS_INDEX["ee_pos"]], frames, float(obs[OBS_INDEX["time"]][0]), dt)
        followed.append(int(mode_of_group[g]))
        obs, _, term, trunc, info = env.step(np.append(target, 1.0 if grasp else -1.0).astype(np.float32))
        done = term or trunc
    return info["executed_mode"] == mode, bool(info["is_success"]), followed


def _rollout_demonstrator(env, mode: int, seed: int) -> tuple[bool, bool]:
    from iocgym.envs.baxter_mail_delivery import MailDeliveryDemonstrator

    obs, info = env.reset(seed=seed, options={"mode": mode})
    pol = MailDeliveryDemonstrator(env, seed=seed)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(pol.act(obs))
        done = term or trunc
    return info["executed_mode"] == mode, bool(info["is_success"])


def _rollout_policy(env, policy, mode: int, seed: int) -> tuple[bool, bool]:
    """One episode of a :class:`Policy` (e.g. an SB3 agent): (intended mode executed, consistent delivery)."""
    obs, info = env.reset(seed=seed, options={"mode": mode})
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(policy.act(obs))
        done = term or trunc
    return info["executed_mode"] == mode, info["executed_mode"] >= 0


def _train_rl(config: BenchmarkConfig, opts: dict[str, Any], rl_agents: list[str]) -> list[tuple[str, str, Any, dict]]:
    """Train each SB3 agent on each env variant (with the trials' motor noise): [(agent, variant, model, info)]."""
    from iocgym.benchmarks.sb3 import train_sb3_agents

    t = opts["sb3_timesteps"]
    units = [{"agent": a, "env_id": SB3_ENVS[v], "timesteps": None if t is None else int(t),
              "env_kwargs": {"motor_noise": float(opts["motor_noise"])},
              "path": config.out / "sb3_agents" / f"{a}_{v}"}
             for v in opts["sb3_env"] for a in rl_agents]
    trained = train_sb3_agents(units, config, desc="mail-delivery sb3")
    return [(u["agent"], v, agent, info) for u, v, (agent, info) in
            zip(units, [v for v in opts["sb3_env"] for _ in rl_agents], trained)]


def run_cloner(config: BenchmarkConfig, opts: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str], list]:
    """The cloner part (Table 4.1 baseline row): rows, notes and written files."""
    import gymnasium

    import iocgym  # noqa: F401 - registers the environments
    from iocgym.agents.baselines.tpgmm import MultiModeCloner
    from iocgym.datasets.mail_delivery import mail_delivery_demonstrations

    ss = np.random.SeedSequence([config.seed, 424])
    train_ss, eval_ss = ss.spawn(2)
    demos = mail_delivery_demonstrations(n_per_mode=int(opts["n_per_mode"]), seed=np.random.default_rng(train_ss),
                                         horizon=int(opts["train_horizon"]))
    window = demos.extras["events"][:, [0, 2]]
    labels = demos.labels["mode"]
    cloners = {}
    with Timer() as t_km:
        km = MultiModeCloner(3, n_init=int(opts["kmeans_init"]), random_state=config.seed).fit(
            demos.states, demos.frames, demos.extras["duration"], window, demos.phase)
    cloners["multi-mode cloner (K-means groups)"] = (km, _match_groups(km.group_labels_, labels))
    true = MultiModeCloner(3, random_state=config.seed).fit(demos.states, demos.frames, demos.extras["duration"], window,
                                                           demos.phase, labels=labels)
    cloners["multi-mode cloner (true groups)"] = (true, np.arange(3))
    fixed = copy.copy(true)  # the same fitted TP-GMMs
    fixed.switching = False
    cloners["ablation: true groups, no mode switching"] = (fixed, np.arange(3))
    from sklearn.metrics import adjusted_rand_score

    km_ari = adjusted_rand_score(labels, km.group_labels_)
    rl_agents = _rl_agents(config)
    rl_trained = _train_rl(config, opts, rl_agents) if rl_agents else []
    env = gymnasium.make("iocgym/BaxterMailDelivery-v0", action_type="target", motor_noise=float(opts["motor_noise"]))
    trials = int(opts["trials"])
    eval_seeds = np.random.default_rng(eval_ss).integers(2**31, size=(3, trials))
    rows = []
    histories: dict[str, list[list[int]]] = {}
    total = 3 * trials * (len(cloners) + 1)
    bar = iter(progress(range(total), config, "cloner rollouts", total=total))
    for name, (cloner, g_of_m) in cloners.items():
        wins, consistent = np.zeros(3, dtype=int), 0
        if cloner.switching:
            histories[name] = []
        with Timer() as t:
            for m in range(3):
                for j in range(trials):
                    ok, cons, followed = _rollout_cloner(env, cloner, g_of_m, m, int(eval_seeds[m, j]))
                    wins[m] += ok
                    consistent += cons
                    if j == 0 and cloner.switching:
                        histories[name].append(followed)
                    next(bar, None)
        rows.append({"part": "cloner", "method": name, **{f"mode {m}": f"{wins[m]}/{trials}" for m in range(3)},
                     "consistent delivery": f"{consistent}/{3 * trials}", "s / trial": t.seconds / (3 * trials)})
    wins, consistent = np.zeros(3, dtype=int), 0
    with Timer() as t:
        for m in range(3):
            for j in range(trials):
                ok, cons = _rollout_demonstrator(env, m, int(eval_seeds[m, j]))
                wins[m] += ok
                consistent += cons
                next(bar, None)
    rows.append({"part": "cloner", "method": "scripted demonstrator (same layouts)",
                 **{f"mode {m}": f"{wins[m]}/{trials}" for m in range(3)},
                 "consistent delivery": f"{consistent}/{3 * trials}", "s / trial": t.seconds / (3 * trials)})
    rows.append({"part": "cloner", "method": "Baseline, thesis Table 4.1", "mode 0": THESIS_BASELINE[0],
                 "mode 1": THESIS_BASELINE[1], "mode 2": THESIS_BASELINE[2], "consistent delivery": "n/a"})
    env.close()
    rl_notes = []
    for name, variant, agent, info in rl_trained:
        her = agent.hyperparams_.get("replay_buffer_class") == "HerReplayBuffer"
        label = f"{agent.algo.upper()}{'+HER' if her else ''}"
        kwargs = {k: v for k, v in info["env_kwargs"].items() if k != "max_episode_steps"}  # full episodes
        rl_env = gymnasium.make(SB3_ENVS[variant], **kwargs)
        wins, consistent = np.zeros(3, dtype=int), 0
        with Timer() as t:
            for m in range(3):
                for j in range(trials):
                    ok, cons = _rollout_policy(rl_env, agent, m, int(eval_seeds[m, j]))
                    wins[m] += ok
                    consistent += cons
        rl_env.close()
        rows.append({"part": "cloner", "method": f"{name}: {label} on {SB3_ENVS[variant].split('/')[-1]}, "
                                                 f"{info['timesteps']} env steps",
                     **{f"mode {m}": f"{wins[m]}/{trials}" for m in range(3)},
                     "consistent delivery": f"{consistent}/{3 * trials}", "s / trial": t.seconds / (3 * trials)})
        rl_notes.append(f"{name} ({label}, hyperparams v{info['version']}{', quick' if config.quick else ''}) on "
                        f"{SB3_ENVS[variant]}: {info['timesteps']} env steps of 0.02 s on the env's own reward "
                        f"({'sparse goal reward, the intended mode is the desired goal' if variant == 'goal' else 'shaped reward; the intended mode is not observed'}), "
                        f"motor noise {opts['motor_noise']}, trained in {info['train time (s)']:.0f} s; deterministic policy "
                        "on the cloner's layouts")
    notes = [
        f"cloner part: trained on its own {len(labels)} demonstrations ({opts['n_per_mode']} per mode), K-means grouping "
        f"ARI = {km_ari:.2f} "
        f"(fit {t_km.seconds:.1f} s incl. {opts['kmeans_init']} K-means inits); {trials} random layouts per intended mode, "
        f"motor noise {opts['motor_noise']} x torque limit per step; success = executed mode == intended mode; "
        "'consistent delivery' = delivered into the box matching the visited area, whatever the mode.",
    ] + rl_notes
    files = [_plot_modes(config, histories, env_dt=0.02)]
    return rows, notes, files


def _is_sb3(name: str) -> bool:
    from iocgym.benchmarks.sb3 import is_sb3_agent

    return is_sb3_agent(name)


def agent_problem(name: str) -> str | None:
    """The cloner part runs the multi-mode cloner and SB3 agents only."""
    if name == "multimode-cloner" or _is_sb3(name):
        return None
    return f"mail-delivery runs the multimode-cloner and SB3 agents (e.g. sb3-ppo, sb3-sac), not {name!r}"


def _rl_agents(config: BenchmarkConfig) -> list[str]:
    """The SB3 agents of ``config.agents`` (rows of the cloner part); a ValueError names an unknown
    agent, or one the benchmark does not run (the cloner part always runs the multi-mode cloner)."""
    agents = list(config.agents or [])
    rl = [a for a in agents if _is_sb3(a)]  # is_sb3_agent: get_spec refuses an unknown name
    other = [a for a in agents if agent_problem(a)]
    if other:
        raise ValueError(f"mail-delivery runs the multimode-cloner and SB3 agents (e.g. sb3-ppo, sb3-sac), "
                         f"not {other}")
    return rl


def _plot_modes(config: BenchmarkConfig, histories: dict[str, list[list[int]]], env_dt: float):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(histories)
    fig, axes = plt.subplots(len(names), 3, figsize=(10, 2.2 * len(names)), sharey=True, squeeze=False)
    for r, name in enumerate(names):
        for m, followed in enumerate(histories[name]):
            ax = axes[r, m]
            t = np.arange(len(followed)) * env_dt
            ax.step(t, followed, where="post")
            ax.set_yticks([0, 1, 2])
            ax.set_title(f"{name}: intended mode {m}", fontsize=8)
            ax.set_xlabel("time (s)")
        axes[r, 0].set_ylabel("followed mode")
    fig.suptitle("Fig. 4.24: mode followed by the multi-mode cloner (most likely mode at each step)", fontsize=9)
    fig.tight_layout()
    path = config.out / "fig_4_24.png"
    config.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the selected part(s) and write ``table.md`` / ``table.csv`` and the figures.

    With ``config.dry_run``: the options (the tables part's too) and, for the cloner part, the
    agents checked, then ``None`` before any part runs.
    """
    opts = _options(config)
    parts = opts["parts"]
    rl = _rl_agents(config) if "cloner" in parts else []  # an unknown agent fails here, not after the clustering part
    unused = sorted({"sb3_env", "sb3_timesteps"} & set(config.options)) if not rl else []
    if unused:
        import warnings

        warnings.warn(f"mail-delivery option(s) {unused} set the SB3 rows of the cloner part, which this run has none "
                      "of (name SB3 agents with --agents, e.g. sb3-ppo, and include the cloner part)", stacklevel=2)
    if config.dry_run:
        return None
    rows: list[dict[str, Any]] = []
    notes: list[str] = []
    files: list = []
    columns = ["part", "method"]
    if "clustering" in parts:
        r, n, f = run_clustering(config, opts)
        rows += r
        notes += n
        files += f
        columns += ["ARI mean", "ARI sd", "ARI = 1", "s / set"]
    if "cloner" in parts:
        r, n, f = run_cloner(config, opts)
        rows += r
        notes += n
        files += f
        columns += ["mode 0", "mode 1", "mode 2", "consistent delivery", "s / trial"]
    if "tables" in parts:
        from iocgym.benchmarks.mail_delivery_tables import run_tables

        tables = run_tables(_tables_config(config))
        rows += tables.rows
        # the tables part fits on its own demonstrations: its notes say so
        notes += [f"tables part, {n[0].lower() + n[1:]}" if n.startswith(("--quick", "training:")) else n
                  for n in tables.notes if n != machine_note()]
        files += tables.files
        columns += [c for c in tables.columns if c not in columns]
    if config.quick and {"clustering", "cloner"} & set(parts):
        notes.append(f"--quick (clustering and cloner parts): n_sets={opts['n_sets']}, n_trees={opts['n_trees']}, kmeans_init={opts['kmeans_init']}, "
                     f"trials={opts['trials']}, train_horizon={opts['train_horizon']} (full: 20, 1000, 500, 5, 200)")
    notes.append(machine_note())
    result = BenchmarkResult(name="mail-delivery", rows=rows, columns=columns, notes=notes, files=files)
    return finish(result, config.out)
