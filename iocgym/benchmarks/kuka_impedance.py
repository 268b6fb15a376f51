"""``iocgym bench kuka-impedance``: learned variable impedance under pushes (thesis 3.6.3, Fig. 3.15-3.16).

A KUKA arm (``iocgym/KukaLetterWriting-v0``, iiwa 14 by default) writes LASA letters with
three policies of the ``Policy`` protocol:

- ``impedance-learned``: an :class:`~iocgym.agents.impedance_policy.ImpedancePolicy` whose
  reference and stiffness come from a cost learned on the 7 LASA demonstrations of "G"
  (``learner=structured``: ``StructuredCostIOC``, Alg. 1 / eq. 3.12; ``learner=gaussian``: the
  closed-form per-step Gaussian fit of 3.3, demonstration mean and inverse covariance), turned
  into gains by eq. 3.5 and mapped to ``[k_low, k_high]`` N/m
  (:func:`~iocgym.agents.impedance_policy.stiffness_from_gains`). For "N" and "W" the local
  (tangent/normal) stiffness of "G" is laid along their own paths (Fig. 3.16,
  :meth:`~iocgym.agents.impedance_policy.ImpedancePolicy.transfer`), reference = their
  demonstration mean.
- ``constant-low`` (``k_low`` = 150 N/m) and ``constant-high`` (``k_high`` = 2000 N/m) along the
  same reference.

Standardized pushes (a person pushing the arm, 3.6.3): a half-sine force of ``push_force``
(5 N) for ``push_duration`` (0.2 s) at the pen tip, radial (normal to the letter path, +90 deg
from the tangent) or tangential, at two phases picked from the learned schedule of each letter
inside [0.15, 0.85]: **agree** = where its radial stiffness is highest (the demonstrations agree),
**vary** = where it is lowest (they vary). Every push is a separate episode from the same seed.

Columns: ``rmse (mm)`` tracking RMSE to the letter (of the row's episode: unpushed rows without,
push rows with the push); ``peak dev (mm)``: the
largest distance between the pushed and the unpushed pen-tip path of the same policy after the
push onset; ``settle (s)``: time from the onset until that distance stays below ``settle_tol``
(1 mm) for the rest of the episode (n/a if it never does); ``contact``: fraction of steps with
the pen on the board; ``k push (N/m)``: the policy's stiffness along the push direction at the
push phase; ``ref rmse (mm)``: tracking RMSE to the policy's own reference (the learned
reference may differ from the demonstration mean). Files: ``table.md``, ``table.csv``, ``fig3_15_strip.png`` (rendered frames of the
learned policy under the "vary" push + traces of all policies, stiffness ellipses) and
``fig3_16_transfer.png`` (N, W with G's stiffness).

Options (``--set key=value``): ``robot`` (iiwa14 / lwr4), ``letters`` (comma list; default
G,N,W; quick: G), ``learner`` (structured / gaussian), ``k_low``, ``k_high``, ``push_force``,
``push_duration``, ``settle_tol``, ``duration`` (s per letter, 4), ``scale`` (0.12 m),
``n_iter`` (StructuredCostIOC iterations; 100), ``render`` (true/false).
``--quick`` runs "G" with radial pushes only. Third-party ``Policy`` agents are built by
``make(name, reference=..., encoder=..., phase_lead=...)``.

**RL rows (opt-in).** Stable-Baselines3 agents (``--agents impedance-learned,constant-low,
constant-high,sb3-ppo,sb3-sac``; any registered ``SB3Agent``) are trained on the environment's own
reward (``-(tracking + pen-lift + effort)``, default ``impedance`` actions: the policy chooses the
reference *and* the stiffness ellipse) for each letter, with the same robot, duration and scale,
then run through the same unpushed and pushed episodes as the other policies; ``k push`` is n/a
for them (no stiffness schedule to read). Sample budget: option ``sb3_timesteps`` (default the
``n_timesteps`` of ``sb3_hyperparams.toml``: PPO 30,000, SAC 8,000 steps of 10 ms; with
``--quick`` its ``quick_timesteps``), stated in the notes beside the IOC methods, which learn from
the 7 demonstrations and no environment steps. The training units (letter x SB3 agent) run on
``--jobs`` / ``--backend``.
"""

from __future__ import annotations

import sys
import traceback
from typing import Any

import numpy as np

from iocgym.benchmarks import refuse_agent_problems
from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, finish, machine_note, name_list,
                                      progress, typed_options)

DESCRIPTION = "KUKA letter writing with learned vs constant stiffness under standardized pushes (3.6.3, Fig. 3.15-3.16)"
PROTOCOL = "Policy"
DEFAULT_AGENTS = ["impedance-learned", "constant-low", "constant-high"]
COLUMNS = ["letter", "policy", "push", "phase", "k push (N/m)", "rmse (mm)", "ref rmse (mm)", "peak dev (mm)", "settle (s)", "contact"]
_OPTION_TYPES = {"robot": str, "letters": str, "learner": str, "k_low": float, "k_high": float, "push_force": float,
                 "push_duration": float, "settle_tol": float, "duration": float, "scale": float, "n_iter": int,
                 "render": bool, "sb3_timesteps": int}
_OPTIONS = set(_OPTION_TYPES)
PARALLEL_UNITS = "SB3 training runs (letter x SB3 agent; only with SB3 agents)"
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
LEARNERS = ("structured", "gaussian")  # option ``learner`` (fit_cost)
SOURCE_LETTER = "GShape"


def agent_problem(name: str) -> str | None:
    """The benchmark builds each policy for the letter: ``make(name, reference=, encoder=, phase_lead=)``."""
    from iocgym.agents import get_spec
    from iocgym.benchmarks import accepts_keywords
    from iocgym.benchmarks.sb3 import is_sb3_agent

    if is_sb3_agent(name) or accepts_keywords(get_spec(name).resolve(), "reference", "encoder", "phase_lead"):
        return None  # an SB3 agent is trained on the env instead
    return (f"agent {name!r} cannot be built for a letter: kuka-impedance calls make({name!r}, reference=..., "
            f"encoder=..., phase_lead=...) (see the module docstring)")


def _letter_name(letter: str) -> str:
    from iocgym.envs.letters import _lasa_canonical

    return _lasa_canonical(letter)


def fit_cost(demos: np.ndarray, learner: str, n_iter: int, seed: int) -> Any:
    """Fit the cost of chapter 3 on ``(N, T, 2)`` demonstrations (board metres)."""
    from iocgym.agents.structured_cost_ioc import GaussianTrajectoryModel, StructuredCostIOC

    if learner == "structured":
        return StructuredCostIOC(n_iter=n_iter, random_state=seed, keep_history=False).fit(demos)
    if learner == "gaussian":
        return GaussianTrajectoryModel(smoothing_basis=9).fit(demos)
    raise ValueError(f"unknown learner {learner!r}; allowed: {', '.join(LEARNERS)}")


def rollout(env: Any, policy: Any, letter: str, scale: float, pushes: list[dict], seed: int, frames_at: tuple = ()) -> dict[str, Any]:
    """One episode; returns tip/target paths ``(n, 2)``, contact flags, forces and frames."""
    obs, info = env.reset(seed=seed, options={"letter": letter, "scale": scale, "perturbation": pushes})
    base = env.unwrapped
    tips, targets, contact, fn, frames = [], [], [], [], []
    want = sorted(int(round(p * base.n_steps)) for p in frames_at)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        done = terminated or truncated
        tips.append(info["tip"])
        targets.append(info["target"])
        contact.append(info["in_contact"])
        fn.append(info["normal_force"])
        if want and base._t in want:
            frames.append(env.render())
    return {"tip": np.array(tips), "target": np.array(targets), "contact": np.array(contact), "fn": np.array(fn), "frames": frames}


def _run_policy_cell(env: Any, make: Any, agent: str, letter: str, schedule: Any, rl_policies: dict, encoder: Any,
                     lead: float, scale: float, directions: list[str], push_force: float, push_duration: float,
                     settle_tol: float, n_steps: int, dt: float, seed: int, k_low: float, k_high: float,
                     rows: list[dict[str, Any]], traces: dict[tuple, dict]) -> None:
    """The unpushed and pushed episodes of one policy on one letter, appended to ``rows`` / ``traces``."""
    reference = schedule.reference_
    if agent == "impedance-learned":
        policy = make(agent, reference=reference, stiffness=schedule.stiffness_, encoder=encoder, phase_lead=lead)
    elif (letter, agent) in rl_policies:
        policy = rl_policies[(letter, agent)]
    elif agent in _CONSTANT_STIFFNESS:  # the baselines sit at the ends of the learned range
        policy = make(agent, reference=reference, encoder=encoder, phase_lead=lead,
                      stiffness=k_low if _CONSTANT_STIFFNESS[agent] == "k_low" else k_high)
    else:
        policy = make(agent, reference=reference, encoder=encoder, phase_lead=lead)
    phases = _push_phases(schedule.radial_stiffness())
    free = rollout(env, policy, letter, scale, [], seed)
    traces[(letter, agent, "none")] = free
    err = np.linalg.norm(free["tip"] - free["target"], axis=1)
    own = reference[1 : len(free["tip"]) + 1]
    ref_err = np.linalg.norm(free["tip"] - own, axis=1)
    rows.append({"letter": letter, "policy": agent, "push": "none", "phase": float("nan"), "k push (N/m)": float("nan"),
                 "rmse (mm)": float(np.sqrt(np.mean(err**2)) * 1e3),
                 "ref rmse (mm)": float(np.sqrt(np.mean(ref_err**2)) * 1e3), "peak dev (mm)": float("nan"),
                 "settle (s)": float("nan"), "contact": float(free["contact"].mean())})
    for where in ("agree", "vary"):
        for direction in directions:
            ph = phases[where]
            push = [{"phase": ph, "duration": push_duration, "force": push_force, "direction": direction}]
            pushed = rollout(env, policy, letter, scale, push, seed)
            traces[(letter, agent, f"{where}-{direction}")] = pushed
            start = int(round(ph * n_steps))
            peak, settle = _deviation_metrics(pushed["tip"], free["tip"], start, dt, settle_tol)
            rows.append({"letter": letter, "policy": agent, "push": f"{where}-{direction}", "phase": ph,
                         "k push (N/m)": _stiffness_along(policy, ph, direction),
                         "rmse (mm)": float(np.sqrt(np.mean(np.sum((pushed["tip"] - pushed["target"]) ** 2, axis=1))) * 1e3),
                         "ref rmse (mm)": float("nan"),
                         "peak dev (mm)": peak * 1e3, "settle (s)": settle, "contact": float(pushed["contact"].mean())})


_CONSTANT_STIFFNESS = {"constant-low": "k_low", "constant-high": "k_high"}  # the option each baseline takes


def _deviation_metrics(pushed: np.ndarray, free: np.ndarray, start: int, dt: float, tol: float) -> tuple[float, float]:
    n = min(len(pushed), len(free))
    d = np.linalg.norm(pushed[:n] - free[:n], axis=1)[start:]
    if d.size == 0:
        return float("nan"), float("nan")
    above = np.nonzero(d > tol)[0]
    settle = 0.0 if above.size == 0 else (float("nan") if above[-1] == d.size - 1 else (above[-1] + 1) * dt)
    return float(d.max()), settle


def _push_phases(stiff_radial: np.ndarray) -> dict[str, float]:
    T = len(stiff_radial)
    phase = np.linspace(0.0, 1.0, T)
    window = (phase >= 0.15) & (phase <= 0.85)
    idx = np.nonzero(window)[0]
    return {"agree": float(phase[idx[np.argmax(stiff_radial[idx])]]), "vary": float(phase[idx[np.argmin(stiff_radial[idx])]])}


def _stiffness_along(policy: Any, phase: float, direction: str) -> float:
    from iocgym.agents.impedance_policy import tangent_frames

    if not (hasattr(policy, "stiffness_") and callable(getattr(policy, "command", None))
            and hasattr(policy, "reference_")):
        return float("nan")  # no stiffness schedule to read (an SB3 agent, a plug-in policy)
    _, K = policy.command(phase)
    F = tangent_frames(policy.reference_)
    i = int(round(phase * (len(F) - 1)))
    e = F[i][:, 0] if direction == "tangential" else F[i][:, 1]
    return float(e @ K @ e)


def _import_torch_first() -> None:
    """torch (SB3) before any MuJoCo GL renderer exists in the process."""
    import torch  # noqa: F401


def _train_rl(config: BenchmarkConfig, rl_agents: list[str], letters: list[str], robot: str, duration: float,
              scale: float, timesteps: Any, dt: float) -> tuple[dict[tuple[str, str], Any], list[str]]:
    """Train each SB3 agent on ``KukaLetterWriting-v0`` for each letter; ``{(letter, agent): agent}``, notes."""
    if not rl_agents:
        return {}, []
    from iocgym.benchmarks.sb3 import train_sb3_agents

    if timesteps is not None and (int(timesteps) != float(timesteps) or int(timesteps) < 1):
        raise ValueError(f"sb3_timesteps must be a positive integer, got {timesteps!r}")
    env_id = "iocgym/KukaLetterWriting-v0"
    units = [{"agent": a, "env_id": env_id, "timesteps": None if timesteps is None else int(timesteps),
              "env_kwargs": {"robot": robot, "duration": duration, "scale": scale, "letter": letter},
              "path": config.out / "sb3_agents" / f"{a}_{letter}"}
             for letter in letters for a in rl_agents]
    trained = train_sb3_agents(units, config, desc="kuka-impedance sb3")
    policies, notes = {}, []
    for u, (agent, info) in zip(units, trained):
        policies[(u["env_kwargs"]["letter"], u["agent"])] = agent
        notes.append(f"{u['agent']} ({agent.algo.upper()}, hyperparams v{info['version']}"
                     f"{', quick' if config.quick else ''}) on {u['env_kwargs']['letter']}: trained on {env_id}'s own reward "
                     f"for {info['timesteps']} env steps ({info['timesteps'] * dt:.0f} s "
                     f"of writing, {info['train time (s)']:.0f} s wall), impedance actions, deterministic policy; "
                     "the IOC policies use the 7 demonstrations and no environment steps")
    return policies, notes


def _ellipses(ax: Any, reference: np.ndarray, K: np.ndarray, k_high: float, every: int, color: str) -> None:
    from matplotlib.patches import Ellipse

    for t in range(0, len(reference), every):
        vals, vecs = np.linalg.eigh(K[t])
        w, h = 2 * 6.0 * np.sqrt(vals / k_high)  # mm-scale glyph: diameter ~ 12 mm at k_high
        ang = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
        ax.add_patch(Ellipse(reference[t] * 1e3, h, w, angle=ang, fill=False, color=color, lw=0.7, alpha=0.7))


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the benchmark (see the module docstring).

    With ``config.dry_run``: the options and agents checked, then ``None`` before the environment
    is made.
    """
    import gymnasium as gym

    import iocgym  # noqa: F401  (registers the environments)
    from iocgym.agents.impedance_policy import ImpedancePolicy
    from iocgym.agents.registry import get_spec, make
    from iocgym.envs.kuka_model import ROBOTS
    from iocgym.envs.letters import lasa_board_demos

    unknown = sorted(set(config.options) - _OPTIONS)
    if unknown:
        raise ValueError(f"unknown kuka-impedance option(s) {unknown}; allowed: {sorted(_OPTIONS)}")
    o = typed_options("kuka-impedance", config.options, _OPTION_TYPES)
    opt = "kuka-impedance option"
    quick = config.quick
    robot = str(o.get("robot", "iiwa14"))
    if robot not in ROBOTS:  # else refused by the environment
        raise ValueError(f"{opt} robot must be one of {', '.join(sorted(ROBOTS))}, got {robot!r}")
    letters = name_list("kuka-impedance", "letters",
                        [_letter_name(s) for s in name_list("kuka-impedance", "letters", o.get("letters", "G" if quick else "G,N,W"), "G,N,W")],
                        "G,N,W")  # twice: "G" and "GShape" are one letter
    learner = str(o.get("learner", "structured"))
    if learner not in LEARNERS:  # else refused by fit_cost
        raise ValueError(f"{opt} learner must be one of {', '.join(LEARNERS)}, got {learner!r}")
    k_low, k_high = float(o.get("k_low", 150.0)), float(o.get("k_high", 2000.0))
    if not 0 < k_low <= k_high:  # the stiffness range of the learned schedule (stiffness_from_gains)
        raise ValueError(f"{opt} k_low must satisfy 0 < k_low <= k_high (N/m), got k_low={k_low:g}, k_high={k_high:g}")
    push_force, push_duration = float(o.get("push_force", 5.0)), float(o.get("push_duration", 0.2))
    settle_tol = float(o.get("settle_tol", 1e-3))
    if o.get("sb3_timesteps", 1) < 1:
        raise ValueError(f"{opt} sb3_timesteps must be a positive integer, got {o['sb3_timesteps']}")
    for key, value, unit in (("push_force", push_force, "N"), ("push_duration", push_duration, "s"),
                             ("settle_tol", settle_tol, "m")):
        if value <= 0:
            raise ValueError(f"{opt} {key} must be positive ({unit}), got {value}")
    duration, scale = float(o.get("duration", 4.0)), float(o.get("scale", 0.12))
    for key, value, unit in (("duration", duration, "s"), ("scale", scale, "m")):
        if value <= 0:  # else refused by the environment
            raise ValueError(f"{opt} {key} must be positive ({unit}), got {value}")
    n_iter = int(o.get("n_iter", 100))
    if learner == "structured" and n_iter < 1:  # else refused by StructuredCostIOC's CEM
        raise ValueError(f"{opt} n_iter must be a positive integer, got {n_iter}")
    render = bool(o.get("render", True))
    agents = config.agents or DEFAULT_AGENTS
    bad = [a for a in agents if PROTOCOL not in get_spec(a).protocols]  # get_spec: a ValueError names unknown ones
    if bad:
        raise ValueError(f"agent(s) {bad} do not implement {PROTOCOL}, which kuka-impedance runs")
    refuse_agent_problems(agent_problem, agents)
    directions = ["radial"] if quick else ["radial", "tangential"]
    from iocgym.benchmarks.sb3 import is_sb3_agent

    rl_agents = [a for a in agents if is_sb3_agent(a)]
    if "sb3_timesteps" in config.options and not rl_agents:
        import warnings

        warnings.warn("kuka-impedance option sb3_timesteps sets the training budget of SB3 agents, and this run has "
                      "none (name them with --agents, e.g. sb3-ppo)", stacklevel=2)
    if config.dry_run:
        return None
    if rl_agents:
        _import_torch_first()

    env = gym.make("iocgym/KukaLetterWriting-v0", robot=robot, duration=duration, scale=scale,
                   render_mode="rgb_array" if render else None, width=320, height=320, camera_name="writing_cam")
    base = env.unwrapped
    n_steps, dt = base.n_steps, base.dt
    lead = 1.0 / n_steps
    encoder = base.encode_impedance_action
    notes: list[str] = []

    # ---- learn the cost of G (3.6.1) and its impedance (eq. 3.5)
    T_fit = 101
    demos_g = lasa_board_demos(SOURCE_LETTER, scale, T_fit)
    with Timer() as t_fit:
        model = fit_cost(demos_g, learner, n_iter, config.seed)
    ref_err = float(np.sqrt(np.mean(np.sum((model.reference_ - demos_g.mean(axis=0)) ** 2, axis=1))))
    notes.append(f"learner: {type(model).__name__} ({learner}) fitted on the 7 LASA 'G' demos (T={T_fit}) in {t_fit.seconds:.1f} s; "
                 f"its reference is {ref_err * 1e3:.2f} mm RMS from the demonstration mean")
    learned_g = ImpedancePolicy.from_cost_model(model, dt=dt, k_min=k_low, k_max=k_high, n_steps=n_steps + 1,
                                                encoder=encoder, phase_lead=lead, name="impedance-learned")

    rl_policies, rl_notes = _train_rl(config, rl_agents, letters, robot, duration, scale, o.get("sb3_timesteps"), dt)
    notes += rl_notes

    rows: list[dict[str, Any]] = []
    traces: dict[tuple, dict] = {}
    checks: list[str] = []
    cells = [(letter, agent) for letter in letters for agent in agents]
    failed: list[str] = []
    tracebacks: list[str] = []
    for letter, agent in progress(cells, config, desc="kuka-impedance"):
        target = lasa_board_demos(letter, scale, n_steps + 1).mean(axis=0)
        schedule = learned_g if letter == SOURCE_LETTER else learned_g.transfer(target, name="impedance-learned")
        cell_rows: list[dict[str, Any]] = []
        cell_traces: dict[tuple, dict] = {}
        try:  # one failing (third-party) policy must not hide the others' rows
            _run_policy_cell(env, make, agent, letter, schedule, rl_policies, encoder, lead, scale, directions,
                             push_force, push_duration, settle_tol, n_steps, dt, config.seed, k_low, k_high,
                             cell_rows, cell_traces)
        except Exception as exc:
            traceback.print_exc(file=sys.stderr)
            notes.append(f"{agent} on {letter} failed: {type(exc).__name__}: {exc}")
            failed.append(f"{agent} on {letter}: {type(exc).__name__}: {exc}")
            tracebacks.append(traceback.format_exc())
            continue
        rows += cell_rows
        traces.update(cell_traces)

    def peak(letter: str, agent: str, push: str) -> float:
        for r in rows:
            if (r["letter"], r["policy"], r["push"]) == (letter, agent, push):
                return r["peak dev (mm)"]
        return float("nan")

    if {"impedance-learned", "constant-low", "constant-high"} <= set(agents):
        for letter in letters:
            for direction in directions:
                a_l, a_lo = peak(letter, "impedance-learned", f"agree-{direction}"), peak(letter, "constant-low", f"agree-{direction}")
                v_l, v_hi = peak(letter, "impedance-learned", f"vary-{direction}"), peak(letter, "constant-high", f"vary-{direction}")
                if not np.all(np.isfinite([a_l, a_lo, v_l, v_hi])):  # a policy failed on this letter
                    checks.append(f"{letter} {direction}: comparison n/a (a policy failed, see above)")
                    continue
                checks.append(f"{letter} {direction}: where demos agree learned {a_l:.2f} mm vs constant-low {a_lo:.2f} mm "
                              f"({'less' if a_l < a_lo else 'NOT less'}); where they vary learned {v_l:.2f} mm vs constant-high "
                              f"{v_hi:.2f} mm ({'yields more' if v_l > v_hi else 'does NOT yield more'})")
        for r in rows:
            if r["policy"] == "impedance-learned" and r["push"] == "none":
                checks.append(f"{r['letter']} learned, no push: tracking RMSE {r['rmse (mm)']:.2f} mm to the letter (demonstration mean), "
                              f"{r['ref rmse (mm)']:.2f} mm to the policy's own reference, on a {scale * 100:.0f} cm letter "
                              f"({'< 5 mm' if r['rmse (mm)'] < 5 else '>= 5 mm'} to the letter)")
    notes += checks
    notes.append(f"robot {robot}, dt {dt * 1e3:.0f} ms ({base.frame_skip} x {base.model.opt.timestep * 1e3:.0f} ms MuJoCo steps), "
                 f"{n_steps} steps per letter; pushes {push_force:g} N half-sine for {push_duration:g} s at the pen tip; "
                 f"stiffness range [{k_low:g}, {k_high:g}] N/m; seed {config.seed}")
    if quick:
        notes.append("--quick: letter G only, radial pushes only")
    notes.append(machine_note())

    files = []
    try:
        files += _figures(config, env, base, learned_g, traces, letters, agents, scale, k_high, render, push_force,
                          push_duration, demos_g)
    except Exception as exc:  # rendering back-ends differ between machines; the table stands alone
        notes.append(f"figures not written: {type(exc).__name__}: {exc}")
    env.close()
    result = BenchmarkResult("kuka-impedance", rows, COLUMNS, notes, files, failed=failed, tracebacks=tracebacks)
    return finish(result, config.out, echo=True)


def _figures(config, env, base, learned_g, traces, letters, agents, scale, k_high, render, push_force, push_duration, demos_g):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    files = []
    colors = {"impedance-learned": "tab:red", "constant-low": "tab:blue", "constant-high": "tab:green"}
    letter = SOURCE_LETTER if SOURCE_LETTER in letters else letters[0]
    phases = _push_phases(learned_g.radial_stiffness())
    frames = []
    if render and "impedance-learned" in agents:
        ph = phases["vary"]
        push = [{"phase": ph, "duration": push_duration, "force": push_force, "direction": "radial"}]
        at = tuple(np.clip([0.1, ph, ph + 0.05, ph + 0.15, 0.95], 0, 1))
        frames = rollout(env, learned_g, letter, scale, push, config.seed, frames_at=at)["frames"]
    n_top = len(frames)
    fig = plt.figure(figsize=(3.0 * max(n_top, 3), 6.4 if n_top else 3.4))
    gs = fig.add_gridspec(2 if n_top else 1, max(n_top, 3))
    for i, fr in enumerate(frames):
        ax = fig.add_subplot(gs[0, i])
        ax.imshow(fr)
        ax.set_axis_off()
        ax.set_title(f"learned, phase {at[i]:.2f}" + (" (push starts)" if i == 1 else ""), fontsize=8)
    row = 1 if n_top else 0
    ncol = max(n_top, 3)
    spans = [slice(0, ncol // 3), slice(ncol // 3, 2 * ncol // 3), slice(2 * ncol // 3, ncol)]
    ax0 = fig.add_subplot(gs[row, spans[0]])
    for d in demos_g:
        ax0.plot(d[:, 0] * 1e3, d[:, 1] * 1e3, color="0.75", lw=0.8)
    ax0.plot(learned_g.reference_[:, 0] * 1e3, learned_g.reference_[:, 1] * 1e3, "k--", lw=1)
    _ellipses(ax0, learned_g.reference_, learned_g.stiffness_, k_high, max(1, len(learned_g.reference_) // 25), "tab:red")
    from matplotlib.patches import Circle

    lo = np.min(learned_g.reference_, axis=0) * 1e3
    ax0.add_patch(Circle((lo[0], lo[1] - 12.0), 6.0, fill=False, color="tab:red", lw=0.9))
    ax0.annotate(f"{k_high:g} N/m", (lo[0] + 8.0, lo[1] - 12.0), fontsize=6, va="center")
    ax0.set_title("(a) demos, reference, learned stiffness\n(glyph diameter ~ sqrt(stiffness): bigger = stiffer)",
                  fontsize=8)
    for j, where in enumerate(("vary", "agree")):
        ax = fig.add_subplot(gs[row, spans[j + 1]])
        key0 = (letter, agents[0], "none")
        if key0 in traces:
            tgt = traces[key0]["target"]
            ax.plot(tgt[:, 0] * 1e3, tgt[:, 1] * 1e3, "k--", lw=1, label="target")
        # the learned policy last, so the baselines it coincides with in places do not hide it
        order = sorted(agents, key=lambda a: a == "impedance-learned")
        inset = ax.inset_axes([0.62, 0.62, 0.36, 0.36])
        k = int(round(phases[where] * base.n_steps))
        p = traces[key0]["target"][k] * 1e3 if key0 in traces and k < len(traces[key0]["target"]) else None
        for agent in order:
            tr = traces.get((letter, agent, f"{where}-radial"))
            if tr is not None:
                learned = agent == "impedance-learned"
                style = dict(color=colors.get(agent, None), lw=1.8 if learned else 1.1, ls=(0, (4, 2)) if learned else "-")
                ax.plot(tr["tip"][:, 0] * 1e3, tr["tip"][:, 1] * 1e3, label=agent, **style)
                inset.plot(tr["tip"][:, 0] * 1e3, tr["tip"][:, 1] * 1e3, **style)
        if key0 in traces:
            inset.plot(tgt[:, 0] * 1e3, tgt[:, 1] * 1e3, "k--", lw=1)
        if p is not None:
            ax.plot(*p, "o", color="k", ms=4, label="push point")
            inset.plot(*p, "o", color="k", ms=3)
            inset.set_xlim(p[0] - 10.0, p[0] + 10.0)
            inset.set_ylim(p[1] - 10.0, p[1] + 10.0)
        inset.set_aspect("equal")
        inset.tick_params(labelsize=5)
        inset.text(0.04, 0.88, "zoom: +-10 mm", transform=inset.transAxes, fontsize=5)
        ax.set_title(f"({'b' if j == 0 else 'c'}) radial push where demos {where} (phase {phases[where]:.2f})", fontsize=8)
        ax.legend(fontsize=6, loc="lower left")
    for ax in fig.axes[n_top:]:
        ax.set_aspect("equal")
        ax.set_xlabel("u (mm)", fontsize=7)
        ax.set_ylabel("v (mm)", fontsize=7)
        ax.tick_params(labelsize=6)
    fig.tight_layout()
    path = out / "fig3_15_strip.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)

    others = [lt for lt in letters if lt != SOURCE_LETTER]
    if others and "impedance-learned" in agents:
        from iocgym.envs.letters import lasa_board_demos

        fig, axes = plt.subplots(1, len(others), figsize=(4 * len(others), 4), squeeze=False)
        for ax, lt in zip(axes[0], others):
            target = lasa_board_demos(lt, scale, base.n_steps + 1).mean(axis=0)
            pol = learned_g.transfer(target)
            ax.plot(target[:, 0] * 1e3, target[:, 1] * 1e3, "k--", lw=1, label="target")
            _ellipses(ax, pol.reference_, pol.stiffness_, k_high, max(1, len(target) // 25), "tab:red")
            tr = traces.get((lt, "impedance-learned", "none"))
            if tr is not None:
                ax.plot(tr["tip"][:, 0] * 1e3, tr["tip"][:, 1] * 1e3, color="tab:red", lw=1, label="written (G's stiffness)")
            ax.set_aspect("equal")
            ax.set_title(f"{lt} with the local stiffness of G (Fig. 3.16)", fontsize=8)
            ax.legend(fontsize=6)
        fig.tight_layout()
        path = out / "fig3_16_transfer.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files
