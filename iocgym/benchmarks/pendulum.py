"""``iocgym bench pendulum``: the inverted pendulum experiment of thesis section 4.7.1.

On one set of value-iteration expert demonstrations (Fig. 4.7b), every agent is trained on the
same noisy transitions and evaluated on:

- **Fig. 4.10** cost-to-go error on the 51 x 51 = 2,601 test grid states against the optimal
  cost-to-go ``V*``, and training time. IOC identifies a cost-to-go only up to an additive
  constant and, where the learner's temperature is arbitrary, a positive scale, so the error
  is ``ctg_error = min_{a >= 0, b} mean |a V_hat + b - V*|`` (solved exactly as a linear
  program) and ``ctg_rel`` = that error divided by ``mean |V* - median V*|`` (the error of the
  best constant; 1 = no information), plus the Spearman rank correlation. Cost learners
  (``CostLearner``: MaxEnt IOC, GPIRL) get their cost-to-go from the same value iteration as
  the target, timed separately (``vi_s``), and are given the training trajectories too.
- **Fig. 4.8 / 4.9** heat maps of the learned cost-to-go (affinely fitted to ``V*``'s scale).
- **Fig. 4.12** error of 100-step trajectories predicted from the initial states of held-out
  test demonstrations: mean Euclidean distance (angle difference wrapped) per step.
  ``TrajectoryPredictor`` agents use their own ``predict_trajectory`` (Ensemble IOC: the MAP
  next state of eq. 4.3; SVR: feeding predictions back); cost / cost-to-go learners without
  one use the shared greedy rollout ``u_t = argmin_{|u| <= 5} V_hat(f(x_t) + B u)`` (41
  candidate torques) under the known, true dynamics. ``traj_greedy`` reports this greedy
  rollout for every agent that has a cost-to-go, so all can be compared under one policy
  extraction. The greedy rollout ignores the control penalty on purpose: it is then invariant
  to the scale and offset of ``V_hat``, like the error metric.
- **Fig. 4.13** accumulated true cost (eq. 4.17, ``sum_t dt C(x_t)``) of those predicted
  trajectories, beside the held-out demonstrations' own cost (row ``demonstrations``).

``train_ratio`` is ``train_s`` relative to ``ensemble-ioc`` with M = 50 in the same run. By
default every registered agent implementing ``CostToGoLearner``, ``CostLearner`` or
``TrajectoryPredictor`` is run; agents whose factory takes ``n_estimators`` are swept over the
ensemble sizes M; those taking ``random_state`` get the run's seed and those taking
``periods`` are told the angle is periodic, ``(2 pi, None)``. Options (``--set key=value``): see :data:`FULL` (``--quick`` uses
:data:`QUICK`; ``iocgym bench pendulum --describe`` lists both), and ``agent.KEY=VALUE``, a keyword
given to every agent of the run (an agent that does not take it is refused before any work;
``agent.n_estimators`` replaces the sweep over ``ensemble_sizes``).

Files: ``table.md``, ``table.csv``, ``fig4_8_ensemble_sizes.png`` (Ensemble IOC's cost-to-go per
ensemble size beside V*), ``fig4_9_agents.png`` (every agent's), ``fig4_12_trajectories.png``
(predicted against held-out trajectories).
"""

from __future__ import annotations

import sys
import traceback
from typing import Any, Callable

import numpy as np

from iocgym.benchmarks import accepts_keywords
from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, check_agent_options, distinct_numbers,
                                      finish, machine_note, number_list, progress, split_agent_options, typed_options)

DESCRIPTION = "inverted pendulum (4.7.1): cost-to-go error/time (Fig. 4.10), heat maps (4.8/4.9), trajectory prediction (4.12) and true cost (4.13)"
PROTOCOL = ("CostToGoLearner", "CostLearner", "TrajectoryPredictor")
DEFAULT_AGENTS = None  # every registered agent implementing one of PROTOCOL
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)

FULL: dict[str, Any] = {
    "n_demos": 200,          # demonstrations generated (4.7.1)
    "n_train": 150,          # of which training; the rest held out
    "n_fit": 64,             # training demonstrations given to the learners (Fig. 4.10)
    "n_steps": 100,          # steps per demonstration and per predicted trajectory
    "sensor_noise": 0.02,    # additive noise on the training states
    "n_test_traj": 10,       # held-out initial states for Fig. 4.12/4.13
    "ensemble_sizes": [5, 10, 20, 30, 50, 75],
    "test_grid": 51,         # 51 x 51 = 2,601 test states
    "vi_angle": 102,         # value-iteration grid (contains the test grid)
    "vi_velocity": 101,
    "vi_actions": 11,
    "discount": 0.99,
    "greedy_actions": 41,
}
QUICK: dict[str, Any] = {
    **FULL,
    "n_demos": 60, "n_train": 40, "n_fit": 16, "n_test_traj": 5,
    "ensemble_sizes": [5, 50], "vi_angle": 51, "vi_velocity": 51,
}
REFERENCE = ("ensemble-ioc", 50)
COLUMNS = ["agent", "M", "ctg_error", "ctg_rel", "spearman", "train_s", "train_ratio", "vi_s", "traj_error",
           "traj_via", "traj_greedy", "true_cost", "predict_s"]


def fit_error(v_hat: np.ndarray, v_star: np.ndarray) -> tuple[float, float, float]:
    """``min_{a >= 0, b} mean |a v_hat + b - v_star|`` by linear programming, and the optimal ``(a, b)``."""
    import scipy.sparse as sp
    from scipy.optimize import linprog

    v_hat = np.asarray(v_hat, dtype=np.float64)
    v_star = np.asarray(v_star, dtype=np.float64)
    n = len(v_star)
    if v_hat.shape != (n,) or not np.all(np.isfinite(v_hat)):
        return float("nan"), float("nan"), float("nan")
    scale = max(float(np.std(v_hat)), 1e-12)
    h = (v_hat - v_hat.mean()) / scale
    col = sp.csr_matrix(h[:, None])
    ones = sp.csr_matrix(np.ones((n, 1)))
    eye = sp.identity(n, format="csr")
    A = sp.vstack([sp.hstack([col, ones, -eye]), sp.hstack([-col, -ones, -eye])], format="csr")
    b = np.concatenate([v_star, -v_star])
    c = np.concatenate([[0.0, 0.0], np.full(n, 1.0 / n)])
    res = linprog(c, A_ub=A, b_ub=b, bounds=[(0, None), (None, None)] + [(0, None)] * n, method="highs")
    if not res.success:
        return float("nan"), float("nan"), float("nan")
    a, off = res.x[0] / scale, res.x[1] - res.x[0] * v_hat.mean() / scale
    return float(res.fun), float(a), float(off)


def trajectory_error(pred: np.ndarray, truth: np.ndarray) -> float:
    """Mean per-step Euclidean distance of ``(n, T, 2)`` pendulum trajectories (angle difference wrapped)."""
    from iocgym.core.pendulum import angle_difference

    if pred.shape != truth.shape or not np.all(np.isfinite(pred)):
        return float("nan")
    d = np.stack([angle_difference(pred[..., 0], truth[..., 0]), pred[..., 1] - truth[..., 1]], axis=-1)
    return float(np.linalg.norm(d, axis=-1)[:, 1:].mean())


def greedy_rollout(model, value: Callable[[np.ndarray], np.ndarray], x0: np.ndarray, n_steps: int, n_candidates: int) -> np.ndarray:
    """``u_t = argmin_u V(step(x_t, u))`` over evenly spaced torques, under the true dynamics."""
    cand = np.linspace(-model.max_torque, model.max_torque, n_candidates)[:, None]
    out = np.empty((len(x0), n_steps + 1, 2))
    out[:, 0] = x0
    n, A = len(x0), len(cand)
    for t in range(n_steps):
        nxt = model.step(np.repeat(out[:, t], A, axis=0), np.tile(cand, (n, 1)))
        v = np.asarray(value(nxt), dtype=np.float64).reshape(n, A)
        v = np.where(np.isfinite(v), v, np.inf)
        u = cand[np.argmin(v, axis=1)]
        out[:, t + 1] = model.step(out[:, t], u)
    return out


def _agent_kwargs(factory: Any, M: int | None, seed: int) -> dict[str, Any]:
    """What the benchmark gives an agent's factory: the ensemble size M, the run's seed and the
    angle's period, each where the factory takes it (``agent.KEY`` options come on top)."""
    kwargs: dict[str, Any] = {}
    if M is not None:
        kwargs["n_estimators"] = M
    if accepts_keywords(factory, "random_state", unknown=False):
        kwargs["random_state"] = seed
    if accepts_keywords(factory, "periods", unknown=False):
        kwargs["periods"] = (2 * np.pi, None)
    return kwargs


def _settings(cfg: dict[str, Any], config: BenchmarkConfig) -> dict[str, Any]:
    options, _ = split_agent_options(config.options)
    unknown = set(options) - set(FULL)
    if unknown:
        raise ValueError(f"unknown pendulum option(s) {sorted(unknown)}; allowed: {sorted(FULL)} and agent.KEY")
    out = {**cfg, **typed_options("pendulum", options, FULL)}
    for key in ("n_demos", "n_train", "n_fit", "n_steps", "n_test_traj", "test_grid", "vi_angle", "vi_velocity",
                "vi_actions", "greedy_actions"):
        least = 2 if key in ("test_grid", "vi_angle", "vi_velocity") else 1  # a grid axis needs two nodes
        if int(out[key]) != out[key] or out[key] < least:
            raise ValueError(f"pendulum option {key} must be an integer >= {least}, got {out[key]!r}")
        out[key] = int(out[key])
    if not out["n_fit"] <= out["n_train"] < out["n_demos"]:
        raise ValueError(f"pendulum option n_fit must satisfy n_fit <= n_train < n_demos, got n_fit={out['n_fit']}, "
                         f"n_train={out['n_train']}, n_demos={out['n_demos']}")
    if out["n_test_traj"] > out["n_demos"] - out["n_train"]:
        raise ValueError(f"pendulum option n_test_traj must be at most the {out['n_demos'] - out['n_train']} held-out "
                         f"demonstrations (n_demos - n_train), got {out['n_test_traj']}")
    if not 0 < out["discount"] < 1:
        raise ValueError(f"pendulum option discount must lie in (0, 1), got {out['discount']!r}")
    if out["sensor_noise"] < 0:
        raise ValueError(f"pendulum option sensor_noise must be >= 0, got {out['sensor_noise']!r}")
    sizes = distinct_numbers("pendulum", "ensemble_sizes", number_list("pendulum", "ensemble_sizes", out["ensemble_sizes"],
                                                                         integer=True))
    if not sizes or min(sizes) < 1:
        raise ValueError(f"pendulum option ensemble_sizes must be a list of positive integers, got {out['ensemble_sizes']!r}")
    out["ensemble_sizes"] = sizes
    return out


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the benchmark and write ``table.md``, ``table.csv`` and the PNGs to ``config.out``.

    With ``config.dry_run``: the options and agents checked (and the agents' factories
    imported), then ``None``, before the value iteration.
    """
    from iocgym.agents import PassiveDynamics, agent_specs, get_spec, make
    from iocgym.core.pendulum import PendulumModel
    from iocgym.core.value_iteration import Grid, GridAxis, cost_to_go_from_cost
    from iocgym.datasets.pendulum import pendulum_demonstrations, solve_pendulum, wrapped_transitions

    s = _settings(QUICK if config.quick else FULL, config)
    if config.agents:
        specs = [get_spec(a) for a in config.agents]
    else:
        specs = [sp for sp in agent_specs() if set(PROTOCOL) & set(sp.protocols)]
    bad = [sp.name for sp in specs if not set(PROTOCOL) & set(sp.protocols)]
    if bad:
        raise ValueError(f"agent(s) {bad} implement none of {', '.join(PROTOCOL)}")
    _, agent_kw = split_agent_options(config.options)
    jobs: list[tuple[Any, int | None]] = []  # resolving a factory imports it: a broken plug-in fails here
    for sp in specs:
        factory = sp.resolve()
        if "n_estimators" in agent_kw:  # one size given: no sweep over ensemble_sizes
            jobs.append((sp, agent_kw["n_estimators"]))
        elif accepts_keywords(factory, "n_estimators", unknown=False):
            jobs.extend((sp, m) for m in s["ensemble_sizes"])
        else:
            jobs.append((sp, None))
    for sp, M in jobs:
        if agent_kw:  # a keyword an agent does not take, or a bad value, fails before any work
            check_agent_options(sp.name, config.quick, agent_kw, **_agent_kwargs(sp.resolve(), M, config.seed))
    if config.dry_run:
        return None

    model = PendulumModel()
    with Timer() as t_vi:
        expert = solve_pendulum(model, n_angle=s["vi_angle"], n_velocity=s["vi_velocity"],
                                n_actions=s["vi_actions"], discount=s["discount"])
    train, test = pendulum_demonstrations(n_demos=s["n_demos"], n_steps=s["n_steps"], n_train=s["n_train"],
                                          sensor_noise=s["sensor_noise"], expert=expert, rng=config.seed)
    fit_set = train.subset(np.arange(s["n_fit"]))
    transitions = wrapped_transitions(fit_set)
    train_states = fit_set.states
    passive = PassiveDynamics(f=model.passive, B=model.B, noise_cov=model.noise_cov, dt=model.dt,
                              f_jacobian=model.passive_jacobian)
    vmax = model.max_speed
    grid = Grid([GridAxis(0.0, 2 * np.pi, s["test_grid"], periodic=True), GridAxis(-vmax, vmax, s["test_grid"])])
    G = grid.points
    v_star = expert.cost_to_go(G)
    base = float(np.mean(np.abs(v_star - np.median(v_star))))
    held = test.subset(np.arange(s["n_test_traj"]))
    x0, truth = held.states[:, 0], held.states

    rows: list[dict[str, Any]] = [{
        "agent": "demonstrations", "M": "", "traj_error": 0.0, "traj_via": "held-out",
        "true_cost": float(model.trajectory_cost(truth).mean()),
    }]
    maps: dict[tuple[str, int | None], np.ndarray] = {}
    preds: dict[tuple[str, int | None], np.ndarray] = {}
    notes: list[str] = []
    failed: list[str] = []
    tracebacks: list[str] = []
    for sp, M in progress(jobs, config, desc="pendulum agents"):
        label = sp.name if M is None else f"{sp.name} M={M}"
        row: dict[str, Any] = {"agent": sp.name, "M": "" if M is None else M}
        try:
            agent = make(sp.name, quick=config.quick, **{**_agent_kwargs(sp.resolve(), M, config.seed), **agent_kw})
            protos = set(sp.protocols)
            value: Callable[[np.ndarray], np.ndarray] | None = None
            with Timer() as t_fit:
                if ("CostLearner" in protos and "CostToGoLearner" not in protos
                        and accepts_keywords(agent.fit, "trajectories", unknown=False)):
                    agent.fit(transitions, passive=passive, trajectories=train_states)
                else:
                    agent.fit(transitions, passive=passive)
            row["train_s"] = t_fit.seconds
            if "CostToGoLearner" in protos:
                value = agent.cost_to_go
            elif "CostLearner" in protos:
                with Timer() as t_v:
                    sol = cost_to_go_from_cost(expert.mdp, agent.cost)
                row["vi_s"] = t_v.seconds
                value = lambda X, _v=sol.values: expert.mdp.grid.interpolate(_v, X)  # noqa: E731
            if value is not None:
                v_hat = np.asarray(value(G), dtype=np.float64)
                what = "cost_to_go" if "CostToGoLearner" in protos else "the value iteration of cost"
                if v_hat.shape != (len(G),):
                    raise ValueError(f"{what} returned shape {v_hat.shape} for {len(G)} states, expected ({len(G)},)")
                finite = bool(np.all(np.isfinite(v_hat)))
                if not finite:
                    notes.append(f"{label}: {what} is NaN or infinite at {int(np.sum(~np.isfinite(v_hat)))} of "
                                 f"{len(G)} test states, so ctg_error, ctg_rel, spearman and its greedy rollout "
                                 "(traj_greedy, and traj_error / true_cost without predict_trajectory) are n/a")
                err, a, b = fit_error(v_hat, v_star)
                row["ctg_error"], row["ctg_rel"] = err, err / base
                if finite and np.ptp(v_hat) > 0:
                    from scipy.stats import spearmanr

                    row["spearman"] = float(spearmanr(v_hat, v_star).statistic)
                    maps[(sp.name, M)] = a * v_hat + b
                if finite:  # a cost-to-go that is NaN somewhere steers the greedy rollout arbitrarily
                    greedy = greedy_rollout(model, value, x0, s["n_steps"], s["greedy_actions"])
                    row["traj_greedy"] = trajectory_error(greedy, truth)
                else:
                    greedy = np.full_like(truth, np.nan)
            with Timer() as t_pred:
                if "TrajectoryPredictor" in protos:
                    pred = np.asarray(agent.predict_trajectory(x0, s["n_steps"]), dtype=np.float64)
                    row["traj_via"] = "own"
                    if pred.shape != truth.shape:
                        raise ValueError(f"predict_trajectory(x0 of shape {x0.shape}, n_steps={s['n_steps']}) returned "
                                         f"shape {pred.shape}, expected (n, n_steps + 1, d) = {truth.shape}")
                    if not np.all(np.isfinite(pred)):
                        notes.append(f"{label}: predict_trajectory is NaN or infinite at "
                                     f"{int(np.sum(~np.all(np.isfinite(pred), axis=(1, 2))))} of {len(pred)} "
                                     "trajectories, so traj_error and true_cost are n/a")
                else:
                    pred = greedy
                    row["traj_via"] = "greedy"
            row["predict_s"] = t_pred.seconds if "TrajectoryPredictor" in protos else float("nan")
            row["traj_error"] = trajectory_error(pred, truth)
            if np.all(np.isfinite(pred)):
                row["true_cost"] = float(model.trajectory_cost(pred).mean())
                preds[(sp.name, M)] = pred
        except Exception as exc:  # one failing (third-party) agent must not hide the others' results
            traceback.print_exc(file=sys.stderr)
            notes.append(f"{label} failed: {type(exc).__name__}: {exc}")
            failed.append(f"{label}: {type(exc).__name__}: {exc}")
            tracebacks.append(traceback.format_exc())
            row = {"agent": sp.name, "M": "" if M is None else M, "traj_via": "failed"}  # no half-scored row
            maps.pop((sp.name, M), None)  # nor its heat map or trajectories in the figures
            preds.pop((sp.name, M), None)
        rows.append(row)

    ref = next((r for r in rows if r["agent"] == REFERENCE[0] and r["M"] == REFERENCE[1] and "train_s" in r), None)
    for r in rows:
        if ref is not None and "train_s" in r:
            r["train_ratio"] = r["train_s"] / ref["train_s"]
        for c in COLUMNS:
            r.setdefault(c, float("nan") if c not in ("agent", "M", "traj_via") else "")

    n_pairs = len(transitions[0])
    notes[:0] = [
        f"ctg_error = min over a >= 0, b of mean |a V_hat + b - V*| on the {len(G)} test grid states "
        f"({s['test_grid']} x {s['test_grid']}, angle [0, 2 pi), velocity [-{vmax:g}, {vmax:g}]); ctg_rel = ctg_error / "
        f"mean |V* - median V*| ({base:.4g}); spearman = rank correlation with V*.",
        f"V*: value iteration on {s['vi_angle']} x {s['vi_velocity']} states x {s['vi_actions']} torques, "
        f"gamma = {s['discount']}, dt = {model.dt} s ({t_vi.seconds:.2f} s); cost learners' cost-to-go by the same "
        f"value iteration (vi_s, not in train_s).",
        f"training data: {s['n_fit']} of {s['n_train']} training demonstrations ({n_pairs} transitions, those "
        f"crossing the angle cut dropped), sensor noise {s['sensor_noise']}; {s['n_test_traj']} held-out initial "
        f"states for {s['n_steps']}-step trajectories (traj_error: mean per-step distance, angle wrapped; "
        f"true_cost: mean sum_t dt 1/2 (x_t - pi)^2, eq. 4.17).",
        "traj_via: own = the agent's predict_trajectory (Ensemble IOC: MAP next state of eq. 4.3), greedy = "
        f"u = argmin over {s['greedy_actions']} torques of V_hat(f(x) + B u) under the true dynamics; traj_greedy = "
        "that greedy rollout for every agent with a cost-to-go.",
        f"train_ratio = train_s / train_s of {REFERENCE[0]} M={REFERENCE[1]} in this run; seed {config.seed}; "
        f"{'quick (CI) size' if config.quick else 'full size'}; {machine_note()}.",
    ]
    result = BenchmarkResult(name="pendulum", rows=rows, columns=COLUMNS, notes=notes, failed=failed, tracebacks=tracebacks)
    config.out.mkdir(parents=True, exist_ok=True)
    result.files.extend(_plots(config, expert, grid, v_star, maps, preds, truth, s))
    return finish(result, config.out)


def _plots(config, expert, grid, v_star, maps, preds, truth, s) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = s["test_grid"]
    vmax = expert.model.max_speed
    extent = [0.0, 2 * np.pi, -vmax, vmax]
    lo, hi = float(v_star.min()), float(v_star.max())
    files = []

    def panel(ax, values, title):
        im = ax.imshow(values.reshape(n, n).T, origin="lower", extent=extent, aspect="auto", vmin=lo, vmax=hi,
                       cmap="viridis")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("angle x (rad)", fontsize=8)
        ax.set_ylabel("velocity (rad/s)", fontsize=8)
        ax.tick_params(labelsize=7)
        return im

    def colorbar(fig, axes, im):
        fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.8, extend="both",
                     label="cost-to-go (affine fit to V*; arrows: beyond V*'s range)")

    # Fig. 4.8: ensemble sizes beside the target
    ens = sorted((m for (name, m) in maps if name == "ensemble-ioc"), key=lambda m: m)
    if ens:
        k = len(ens) + 1
        cols = min(4, k)
        rows_ = int(np.ceil(k / cols))
        fig, axes = plt.subplots(rows_, cols, figsize=(3.4 * cols, 3.0 * rows_), squeeze=False, layout="constrained")
        im = panel(axes.flat[0], v_star, "target V* (value iteration)")
        for ax, m in zip(axes.flat[1:], ens):
            panel(ax, maps[("ensemble-ioc", m)], f"ensemble-ioc M={m}")
        for ax in list(axes.flat)[k:]:
            ax.axis("off")
        colorbar(fig, axes, im)
        fig.suptitle("Fig. 4.8: learned cost-to-go (affinely fitted to V*) vs ensemble size", fontsize=10)
        path = config.out / "fig4_8_ensemble_sizes.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)

    # Fig. 4.9: every agent (largest M of swept agents) beside the target
    chosen: dict[str, int | None] = {}
    for name, m in maps:
        if name not in chosen or (m is not None and (chosen[name] is None or m > chosen[name])):
            chosen[name] = m
    if chosen:
        k = len(chosen) + 1
        cols = min(4, k)
        rows_ = int(np.ceil(k / cols))
        fig, axes = plt.subplots(rows_, cols, figsize=(3.4 * cols, 3.0 * rows_), squeeze=False, layout="constrained")
        im = panel(axes.flat[0], v_star, "target V* (value iteration)")
        for ax, (name, m) in zip(axes.flat[1:], sorted(chosen.items())):
            panel(ax, maps[(name, m)], name if m is None else f"{name} M={m}")
        for ax in list(axes.flat)[k:]:
            ax.axis("off")
        colorbar(fig, axes, im)
        fig.suptitle("Fig. 4.9: learned cost-to-go of every agent (affinely fitted to V*)", fontsize=10)
        path = config.out / "fig4_9_agents.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)

    # Fig. 4.11/4.12: predicted trajectories over the target cost-to-go
    shown = [(name, m) for (name, m) in preds if m is None or m == max(mm for (nn, mm) in preds if nn == name)]
    if shown:
        k = len(shown) + 1
        cols = min(4, k)
        rows_ = int(np.ceil(k / cols))
        fig, axes = plt.subplots(rows_, cols, figsize=(3.4 * cols, 3.0 * rows_), squeeze=False, layout="constrained")
        for ax, (title, P) in zip(axes.flat, [("held-out demonstrations", truth)] +
                                  [((n_ if m is None else f"{n_} M={m}"), preds[(n_, m)]) for n_, m in sorted(shown, key=str)]):
            ax.contour(*np.meshgrid(grid.axes[0].nodes, grid.axes[1].nodes, indexing="ij"),
                       v_star.reshape(n, n), levels=12, linewidths=0.5, cmap="viridis")
            for p in P:
                theta = np.mod(p[:, 0], 2 * np.pi)
                cut = np.abs(np.diff(theta)) > np.pi
                theta = theta.copy()
                th = np.insert(theta, np.flatnonzero(cut) + 1, np.nan)
                om = np.insert(p[:, 1], np.flatnonzero(cut) + 1, np.nan)
                ax.plot(th, om, lw=0.9)
                ax.plot(theta[-1], p[-1, 1], "k*", ms=5)
            ax.set_xlim(0, 2 * np.pi)
            ax.set_ylim(-vmax, vmax)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("angle x (rad)", fontsize=8)
            ax.set_ylabel("velocity (rad/s)", fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[k:]:
            ax.axis("off")
        fig.suptitle("Fig. 4.11/4.12: trajectories from held-out initial states (stars: final states)", fontsize=10)
        path = config.out / "fig4_12_trajectories.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files
