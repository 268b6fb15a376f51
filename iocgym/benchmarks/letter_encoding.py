"""Benchmark ``letter-encoding``: structured cost-to-go learning on LASA letters (thesis 3.6.1).

For each LASA letter (G, N, P, W, S by default), the 7 demonstrations are aligned relative to
their end point and resampled to one horizon ``T``. Each agent (a ``TrajectoryLearner``;
by default ``structured-cost-ioc`` (Alg. 1, eq. 3.12/3.17: 9 RBFs, 15 parameter samples,
straight-line initialization with variance 0.05, both end points fixed),
``structured-cost-ioc-profile`` (the same with the ``Lambda_t`` eigenvalues by their exact
conditional MLE), ``gaussian-trajectory`` (the unstructured uniform-prior alternative of 3.3) and
``gaussian-trajectory-rbf`` (that one smoothed by 9 RBFs)) is

- fitted on all 7 demonstrations: reference RMSE to the demonstration mean, iterations to
  converge, wall time, the angle between the major axis of ``Lambda_t^{-1}`` and the tangent
  of the demonstration mean, and the stability of the impedance gains of eq. 3.5;
- evaluated leave-one-demonstration-out: fitted on 6, the exact Gaussian log-likelihood of the
  held-out demonstration (nats per time step, positions in mm).

Plots: ``fig3_8_reference_evolution.png`` (the reference and the sampled references over the
iterations, Fig. 3.8), ``fig3_9_precision_ellipses.png`` (ellipses of ``Lambda_t^{-1}`` along
the letter, Fig. 3.9, structured beside unstructured) and ``convergence.png`` (the objective of
eq. 3.17 per iteration).

Options (``--set key=value``): ``letters`` (comma list of LASA names), ``horizon`` (T, default
100), ``folds`` (held-out demonstrations per letter, default all 7), ``n_iter`` (CEM iterations
of the structured agent), ``dt`` (control period for the gains, default LASA's period at T),
``agent.KEY=VALUE`` (a keyword given to every agent of the run; one that does not take it is
refused before any work). ``--quick``: letters G and N, T = 50, 3 held-out folds, 60 iterations.
"""

from __future__ import annotations

import inspect
import os
import sys
import traceback
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, finish, machine_note, name_list,
                                      progress, split_agent_options, typed_options, validate_agent)

DESCRIPTION = "Ch. 3.6.1: structured cost-to-go IOC (Alg. 1) vs unstructured Gaussian on LASA letters; Fig. 3.8, 3.9"
PROTOCOL = "TrajectoryLearner"
DEFAULT_AGENTS = ["structured-cost-ioc", "structured-cost-ioc-profile", "gaussian-trajectory", "gaussian-trajectory-rbf"]
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
PARALLEL_UNITS = "held-out folds of each (letter, agent) fit (its own process pool of --jobs workers)"
LETTERS = ("GShape", "NShape", "PShape", "WShape", "Sshape")
QUICK_LETTERS = ("GShape", "NShape")
OPTIONS = ("letters", "horizon", "folds", "n_iter", "dt")
COLUMNS = [
    "letter", "method", "nll_heldout", "nll_heldout_std", "nll_train", "ref_rmse_mm", "iters_to_converge",
    "fit_time_s", "axis_angle_deg", "major_axis_normal_frac", "gains_stable",
]


def _limit_threads() -> Any:
    """Single-threaded BLAS: the matrices are tiny and the machine may be shared."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
        return None
    return threadpool_limits(1)


def _make(name: str, quick: bool, seed: int, overrides: dict[str, Any], agent_kw: dict[str, Any] | None = None) -> Any:
    """Agent ``name`` with the benchmark's ``overrides`` where its factory takes them (``n_iter``,
    ``keep_history``), the run's seed as ``random_state`` where it takes one, and the user's
    ``agent.KEY`` keywords ``agent_kw`` (a keyword it does not take is the registry's ValueError)."""
    from iocgym.agents import get_spec, make

    spec = get_spec(name)
    factory = spec.resolve()
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        params = {}
    kwargs = {k: v for k, v in overrides.items() if k in params}
    if "random_state" in params:
        kwargs["random_state"] = seed
    return make(name, quick=quick, **{**kwargs, **(agent_kw or {})})


def _heldout(args: tuple) -> tuple[float, float]:
    """Fit on all but one demonstration; (held-out NLL per step, train NLL per step)."""
    name, quick, seed, overrides, agent_kw, train, test = args
    limiter = _limit_threads()
    try:
        agent = _make(name, quick, seed, {**overrides, "keep_history": False}, agent_kw).fit(train)
        if not hasattr(agent, "log_likelihood"):
            return float("nan"), float("nan")
        T = train.shape[1]
        held, own = (np.asarray(agent.log_likelihood(x), dtype=float) for x in (test, train))
        for x, ll in ((test, held), (train, own)):
            if ll.shape != (len(x),):
                raise ValueError(f"log_likelihood of {len(x)} trajectories returned shape {ll.shape}, expected "
                                 f"({len(x)},): one total log-likelihood per trajectory")
        return float(-held[0] / T), float(-np.mean(own) / T)
    finally:
        if limiter is not None:
            limiter.unregister()


def axis_alignment(reference: np.ndarray, covariances: np.ndarray, demos: np.ndarray,
                   min_anisotropy: float = 1.2) -> tuple[float, float]:
    """Median angle (deg, in [0, 45]) between the ellipse axes of ``Lambda_t^{-1}`` and the Frenet
    frame of the demonstration mean, and the fraction of steps whose major axis is nearer the normal.

    Steps with a nearly circular ellipse (axis ratio below ``min_anisotropy``) or a near-zero
    speed of the demonstration mean (below 2 % of its maximum: undefined tangent) are skipped.
    """
    mean = demos.mean(axis=0)
    tangent = np.gradient(mean, axis=0)
    speed = np.linalg.norm(tangent, axis=1)
    vals, vecs = np.linalg.eigh(covariances)
    major = vecs[:, :, 1]  # eigenvector of the largest variance
    ratio = np.sqrt(vals[:, 1] / np.maximum(vals[:, 0], 1e-300))
    keep = (speed > 0.02 * speed.max()) & (ratio > min_anisotropy)
    if not np.any(keep):
        return float("nan"), float("nan")
    cos = np.abs(np.sum(major[keep] * tangent[keep], axis=1)) / speed[keep]
    angle = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))  # 0 = along the tangent, 90 = along the normal
    to_frame = np.minimum(angle, 90.0 - angle)
    return float(np.median(to_frame)), float(np.mean(angle > 45.0))


def _plot_evolution(path: os.PathLike, fits: dict[str, Any], demos: dict[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    letters = list(fits)
    n_it = min(len(f.history_["reference"]) for f in fits.values())
    cols = sorted({0, 3, 10, 25, 50, n_it - 1} & set(range(n_it)))
    fig, axes = plt.subplots(len(letters), len(cols), figsize=(2.3 * len(cols), 2.3 * len(letters)), squeeze=False)
    for r, letter in enumerate(letters):
        fit, X = fits[letter], demos[letter]
        samples = fit.history_.get("sample_references")
        for c, it in enumerate(cols):
            ax = axes[r, c]
            for x in X:
                ax.plot(x[:, 0], x[:, 1], color="0.7", lw=0.8)
            if samples is not None and it < len(samples):
                for s in samples[it]:
                    ax.plot(s[:, 0], s[:, 1], color="tab:blue", lw=0.5, alpha=0.35)
            ref = fit.history_["reference"][it]
            ax.plot(ref[:, 0], ref[:, 1], color="tab:red", lw=1.8)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"iteration {it}", fontsize=9)
            if c == 0:
                ax.set_ylabel(letter, fontsize=9)
    fig.suptitle("Fig. 3.8: reference (red) and sampled references (blue) over CEM iterations; demos grey", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _ellipses(ax: Any, model: Any, n: int = 14, nsd: float = 1.0) -> Any:
    from matplotlib.patches import Ellipse

    T = model.reference_.shape[0]
    idx = np.linspace(0, T - 1, n).round().astype(int)
    cov = model.covariances_
    cmap = __import__("matplotlib").colormaps["plasma"]
    for j, t in enumerate(idx):
        vals, vecs = np.linalg.eigh(cov[t])
        ang = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
        w, h = 2 * nsd * np.sqrt(vals[1]), 2 * nsd * np.sqrt(vals[0])
        ax.add_patch(Ellipse(model.reference_[t], w, h, angle=ang, facecolor=cmap(j / max(n - 1, 1)),
                             edgecolor="k", lw=0.4, alpha=0.55))
    return cmap


def _plot_ellipses(path: os.PathLike, models: dict[str, dict[str, Any]], demos: dict[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    letters = list(models)
    methods = sorted({m for d in models.values() for m in d}, key=lambda m: (m != "structured-cost-ioc", m))
    fig, axes = plt.subplots(len(letters), len(methods), figsize=(3.2 * len(methods), 3.0 * len(letters)), squeeze=False)
    for r, letter in enumerate(letters):
        # one scale per letter (row): the demonstrations' box with a margin, so ellipses compare across methods
        pts = np.concatenate(demos[letter])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 0.15 * float(np.max(hi - lo))
        for c, method in enumerate(methods):
            ax = axes[r, c]
            model = models[letter].get(method)
            for x in demos[letter]:
                ax.plot(x[:, 0], x[:, 1], color="0.75", lw=0.7)
            if model is not None and hasattr(model, "covariances_"):
                _ellipses(ax, model)
                ax.plot(model.reference_[:, 0], model.reference_[:, 1], "k--", lw=1.0)
            ax.set_xlim(lo[0] - pad, hi[0] + pad)
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(method, fontsize=9)
            if c == 0:
                ax.set_ylabel(letter, fontsize=9)
                x0, y0 = lo[0] - 0.6 * pad, lo[1] - 0.6 * pad
                ax.plot([x0, x0 + 10.0], [y0, y0], color="k", lw=2)
                ax.text(x0, y0 + 0.15 * pad, "10 mm", fontsize=6)
    fig.suptitle("Fig. 3.9 (every letter and method; the thesis shows one letter by phase): 1-sd ellipses of "
                 "Lambda_t^-1 along the reference, one scale per row", fontsize=10)
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    fig.tight_layout(rect=(0, 0, 0.92, 0.97))
    cax = fig.add_axes((0.935, 0.25, 0.012, 0.5))
    fig.colorbar(ScalarMappable(Normalize(0.0, 1.0), matplotlib.colormaps["plasma"]), cax=cax,
                 label="phase")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_convergence(path: os.PathLike, fits: dict[str, Any], demos: dict[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for letter, fit in fits.items():
        per = demos[letter].shape[0] * demos[letter].shape[1]  # demonstrations x steps
        curve = fit.nll_curve_ / per
        line, = axes[0].plot(np.arange(len(curve)), curve, label=letter)
        if getattr(fit, "n_iter_converged_", None) is not None:
            axes[0].axvline(fit.n_iter_converged_, color=line.get_color(), lw=0.8, ls=":")
        costs = fit.history_["cost_samples"] / per
        it = np.arange(len(costs))
        axes[1].plot(it, np.median(costs, axis=1), color=line.get_color(), label=letter)
        axes[1].fill_between(it, costs.min(axis=1), np.quantile(costs, 0.9, axis=1), color=line.get_color(), alpha=0.2)
    axes[0].set_title("exact training NLL at the proposal mean (dotted: converged)", fontsize=9)
    axes[1].set_title("eq. 3.17 loss of the sampled parameters (median, min-q90 band)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("CEM iteration")
        ax.set_ylabel("nats / (demo step), normalized units")
        ax.legend(fontsize=8)
    lo = min(np.min(f.nll_curve_) / (demos[k].shape[0] * demos[k].shape[1]) for k, f in fits.items())
    axes[1].set_ylim(lo - 1.0, lo + 15.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _parse_letters(value: Any) -> list[str]:
    from iocgym.datasets import lasa_names

    items = name_list("letter-encoding", "letters", value, "G,N")
    names = {n.lower(): n for n in lasa_names()}
    out = []
    for item in items:
        key = str(item).strip().lower()
        key = key if key in names else f"{key}shape"
        if key not in names:
            raise ValueError(f"letter-encoding option letters: unknown LASA letter {item!r}; available: {', '.join(sorted(names.values()))}")
        out.append(names[key])
    return name_list("letter-encoding", "letters", out, "G,N")  # "G" and "GShape" are one letter


def _fit_and_score(agent: str, letter: str, X: np.ndarray, seeds: np.ndarray, n_folds: int,
                   overrides: dict[str, Any], agent_kw: dict[str, Any], opts: dict[str, Any], dt_default: float,
                   config: BenchmarkConfig) -> tuple[dict[str, Any], Any]:
    """One agent on one letter: its table row and the model fitted on all 7 demonstrations.
    What the agent returns is checked against the shapes the columns need (a ValueError says which)."""
    from iocgym.core.lqr import impedance_stability

    T, d = X.shape[1:]
    with Timer() as timer:
        model = _make(agent, config.quick, int(seeds[0]), overrides, agent_kw).fit(X)
    for attr, shape in (("reference_", (T, d)), ("covariances_", (T, d, d)), ("precisions_", (T, d, d))):
        if hasattr(model, attr) and np.shape(getattr(model, attr)) != shape:
            raise ValueError(f"{attr} has shape {np.shape(getattr(model, attr))}, expected {shape} for demonstrations "
                             f"of shape {X.shape} (N, T, d)")
    row: dict[str, Any] = {"letter": letter, "method": agent, "fit_time_s": timer.seconds}
    if hasattr(model, "reference_"):
        row["ref_rmse_mm"] = float(np.sqrt(np.mean(np.sum((model.reference_ - X.mean(axis=0)) ** 2, axis=-1))))
    row["iters_to_converge"] = getattr(model, "n_iter_converged_", float("nan"))
    if hasattr(model, "covariances_"):
        row["axis_angle_deg"], row["major_axis_normal_frac"] = axis_alignment(model.reference_, model.covariances_, X)
    if hasattr(model, "precisions_"):
        dt = float(opts.get("dt", dt_default))
        K, D = _gains_in_metres(model, dt)  # eq. 3.5, positions in metres (LASA is in mm), R = 1
        st = impedance_stability(K, D, dt)
        row["gains_stable"] = "yes" if (np.all(st["spectral_radius"] < 1.0) and np.all(st["max_real_part"] < 0)
                                        and np.all(st["min_stiffness_eig"] > 0)) else "no"
    jobs = [(agent, config.quick, int(seeds[1 + f]), overrides, agent_kw, np.delete(X, f, axis=0), X[f:f + 1])
            for f in range(n_folds)]
    if config.n_jobs > 1:
        with ProcessPoolExecutor(max_workers=config.n_jobs) as pool:
            scores = list(pool.map(_heldout, jobs))
    else:
        scores = [_heldout(j) for j in jobs]
    held = np.array([s[0] for s in scores])
    row["nll_heldout"] = float(np.mean(held))
    row["nll_heldout_std"] = float(np.std(held))
    row["nll_train"] = float(np.mean([s[1] for s in scores]))
    return row, model


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the benchmark (see the module docstring) and write table.md/csv and the PNGs.

    With ``config.dry_run``: the options and agents checked, then ``None`` before any letter is
    loaded.
    """
    from iocgym.agents import get_spec
    from iocgym.datasets import load_lasa

    own, agent_kw = split_agent_options(config.options)
    unknown = sorted(set(own) - set(OPTIONS))
    if unknown:
        raise ValueError(f"unknown letter-encoding option(s) {unknown}; allowed: {', '.join(OPTIONS)} and agent.KEY")
    opts = typed_options("letter-encoding", own,
                         {"letters": str, "horizon": int, "folds": int, "n_iter": int, "dt": float})
    letters = _parse_letters(opts.get("letters", QUICK_LETTERS if config.quick else LETTERS))
    T = int(opts.get("horizon", 50 if config.quick else 100))
    if T < 10:
        raise ValueError(f"letter-encoding option horizon must be an integer >= 10, got {T}")
    n_folds = int(opts.get("folds", 3 if config.quick else 7))
    if not 1 <= n_folds <= 7:
        raise ValueError(f"letter-encoding option folds must be in 1..7 (LASA has 7 demonstrations), got {n_folds}")
    overrides: dict[str, Any] = {}
    if "n_iter" in opts:
        if opts["n_iter"] < 1:
            raise ValueError(f"letter-encoding option n_iter must be a positive integer, got {opts['n_iter']}")
        overrides["n_iter"] = opts["n_iter"]
    elif config.quick:
        overrides["n_iter"] = 60
    if "dt" in opts and opts["dt"] <= 0:  # used for the gains of the models that have precisions
        raise ValueError(f"letter-encoding option dt must be positive (s), got {opts['dt']}")
    agents = config.agents or list(DEFAULT_AGENTS)
    for agent in agents:  # get_spec: a ValueError names an unknown agent
        if PROTOCOL not in get_spec(agent).protocols:
            raise ValueError(f"agent {agent!r} does not implement {PROTOCOL}, which letter-encoding fits")
        if agent_kw:  # a keyword the agent does not take, or a bad value, fails before any work
            validate_agent(_make(agent, config.quick, config.seed, overrides, agent_kw))
    if config.dry_run:
        return None
    limiter = _limit_threads()
    rows: list[dict[str, Any]] = []
    demos: dict[str, np.ndarray] = {}
    history_fits: dict[str, Any] = {}
    models: dict[str, dict[str, Any]] = {}
    failed: list[str] = []
    tracebacks: list[str] = []
    try:
        tasks = [(li, letter, ai, agent) for li, letter in enumerate(letters) for ai, agent in enumerate(agents)]
        for li, letter, ai, agent in progress(tasks, config, "letter-encoding"):
            if letter not in demos:
                traj = load_lasa(letter, align_end=True).resample(T)
                demos[letter] = traj.states
                dt_default = traj.dt
            X = demos[letter]
            seeds = np.random.SeedSequence([config.seed, li, ai]).generate_state(n_folds + 1)
            try:  # one failing (third-party) agent must not hide the others' rows
                row, model = _fit_and_score(agent, letter, X, seeds, n_folds, overrides, agent_kw, opts, dt_default,
                                            config)
            except Exception as exc:
                traceback.print_exc(file=sys.stderr)
                failed.append(f"{agent} on {letter}: {type(exc).__name__}: {exc}")
                tracebacks.append(traceback.format_exc())
                continue
            models.setdefault(letter, {})[agent] = model
            if hasattr(model, "history_") and hasattr(model, "nll_curve_") and letter not in history_fits:
                history_fits[letter] = model
            rows.append(row)
    finally:
        if limiter is not None:
            limiter.unregister()

    columns_of = {"log_likelihood(X)": "nll_heldout, nll_train", "reference_": "ref_rmse_mm",
                  "covariances_": "axis_angle_deg, major_axis_normal_frac", "precisions_": "gains_stable"}
    missing_notes = []
    for agent in agents:
        model = next((fits[agent] for fits in models.values() if agent in fits), None)
        missing = [a for a in columns_of if model is not None and not hasattr(model, a.split("(")[0])]
        if missing:
            missing_notes.append(f"{agent} has no {', '.join(missing)}: its {'; '.join(columns_of[a] for a in missing)} "
                                 f"are n/a (a TrajectoryLearner needs only fit and sample)")
    notes = missing_notes + [f"{f.split(':')[0]} failed: {f.split(': ', 1)[1]}" for f in failed] + [
        f"LASA letters, 7 demos each aligned to their end point and resampled to T={T}; "
        f"held-out NLL: leave-one-demo-out over {n_folds} of the 7 demos (fit on the other 6), exact Gaussian "
        "log-likelihood of the held-out demo, nats per time step, positions in mm (lower is better); "
        "nll_train: the same models on their own 6 training demos.",
        "ref_rmse_mm: RMS distance of the reference (fit on all 7) to the demo mean; iters_to_converge: first CEM "
        "iteration after which the reference stays within 2 % of the letter half-extent (RMS) of its final value.",
        "axis_angle_deg: median angle between the axes of Lambda_t^-1 and the demo-mean tangent/normal (0 = the "
        "ellipse follows the Frenet frame; anisotropic steps only); major_axis_normal_frac: share of those steps "
        "whose major (compliant) axis is closer to the normal. gains_stable: eq. 3.5 gains (metres, R = 1) give a "
        "stable closed loop at every step (discrete spectral radius < 1, continuous eigenvalues < 0, K > 0).",
        f"structured-cost-ioc: {overrides.get('n_iter', 150)} CEM iterations, 15 samples, 9 RBFs, initial variance 0.05, "
        "both end points fixed, partition function from 200 perturbed trajectories (Alg. 1, per-step importance "
        "weights); structured-cost-ioc-profile: the same, with the CEM over the reference only and the "
        "log-eigenvalue coefficients of Lambda_t set to their exact conditional MLE for each sample "
        "(eigen_update='profile', a deterministic conditional of the factorized proposal); gaussian-trajectory: per-step mean and covariance + 1e-4 (normalized units) ridge (3.3); "
        "gaussian-trajectory-rbf: the same with mean and covariance entries smoothed by 9 RBFs (eq. 3.9), i.e. "
        "the smoothness prior of the structured model without its Frenet-frame coupling.",
        machine_note() + "; BLAS limited to 1 thread.",
    ]
    if config.quick:
        notes.append("--quick: letters G, N; T=50; 3 held-out folds; 60 CEM iterations.")
    result = BenchmarkResult("letter-encoding", rows, COLUMNS, notes, failed=failed, tracebacks=tracebacks)
    config.out.mkdir(parents=True, exist_ok=True)
    if history_fits:
        p = config.out / "fig3_8_reference_evolution.png"
        _plot_evolution(p, history_fits, demos)
        result.files.append(p)
        p = config.out / "convergence.png"
        _plot_convergence(p, history_fits, demos)
        result.files.append(p)
    if models:
        p = config.out / "fig3_9_precision_ellipses.png"
        _plot_ellipses(p, models, demos)
        result.files.append(p)
    return finish(result, config.out)


def _gains_in_metres(model: Any, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3.5 gains with ``Lambda`` converted from 1/mm^2 (LASA) to 1/m^2, ``R = 1``."""
    from iocgym.core.lqr import impedance_gains

    L = model.precisions_ * 1e6
    L = np.concatenate([L[1:], L[-1:]], axis=0)
    return impedance_gains(L, dt, R=1.0)
