"""``iocgym bench handwriting-synthesis``: human-like handwriting from sigma-lognormal cost ensembles (4.7.2).

On UJI Pen Characters (v1; v2 with ``--set version=2`` when present), writers are split into
training and held-out writers. Every synthesizer (an agent with ``fit(characters)`` and
``synthesize(label, n, rng)``, by default ``lognormal-handwriting``) is fitted on the training
writers, then it is measured without a user study:

- **Extraction SNR** (4.5): the sigma-lognormal extraction of every real stroke (all strokes of
  the data set in the full run, a seeded subset in ``--quick``) under the model's time model;
  the share reaching 25 dB, in the notes and ``snr.csv``.
- **Classifier two-sample test** (in place of the Turing-like test of 4.7.2.2): a gradient-
  boosting classifier on kinematic, shape and image features
  (:mod:`iocgym.benchmarks._handwriting_features`) is trained to tell a generated set from the
  held-out writers' characters, label for label the same counts; its cross-validated accuracy
  (0.5 = indistinguishable; min(5, held-out writers) folds, 4 by default), folds by writer (a test writer's other characters never
  train the classifier), with a 95% bootstrap interval over writers, overall and per character
  (``per_character.csv``). Controls: *human vs human* (the training writers' real characters
  against the held-out writers) and a *naive generator* (training characters with i.i.d.
  Gaussian noise on the coordinates).
- **Recognizability**: an RBF-SVM recognizer trained on the training writers' real characters
  (35 UJI classes: case folded, "0" with "O") classifies each generated set and the held-out
  writers. Only the held-out writers are new to it: the naive set copies its training
  characters and the synthesizers are fitted to the same writers.

Both sets pass the same pipeline (normalize, Gaussian smoothing over 1 sample, constant-rate
time stamps) before the features. Plots: sample sheets (Fig. 4.15), deformities (Fig. 4.16),
ensemble heat maps (Fig. 4.14) and a GIF of synthesized writing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from iocgym.benchmarks import refuse_agent_problems
from iocgym.benchmarks.common import (
    BenchmarkConfig, BenchmarkResult, Timer, atomic_write_csv, finish, group_bootstrap_interval, machine_note, name_list,
    progress, typed_options, validate_agent, wilson_interval,
)

DESCRIPTION = "4.7.2: lognormal handwriting synthesis on UJI: extraction SNR, classifier two-sample test, recognizability"
PROTOCOL = None
DEFAULT_AGENTS = ["lognormal-handwriting"]
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
PARALLEL_UNITS = "label shares of each synthesizer fit, and chunks of the SNR strokes"


def agent_problem(name: str) -> str | None:
    """A synthesizer needs ``fit(characters, labels=...)`` and ``synthesize(label, n, rng)``."""
    from iocgym.agents import get_spec
    from iocgym.benchmarks import accepts_keywords

    factory = get_spec(name).resolve()
    if not isinstance(factory, type):
        return None  # a factory function: its object is checked when it is made
    if not callable(getattr(factory, "synthesize", None)) or not accepts_keywords(getattr(factory, "fit", None), "labels"):
        return (f"agent {name!r} is not a synthesizer: handwriting-synthesis needs fit(characters, labels=...) and "
                f"synthesize(label, n, rng) (as lognormal-handwriting)")
    return None


QUICK_LABELS = ("a", "d", "k", "s", "t", "y", "B", "E", "3")
SHEET_LABELS = ("a", "d", "g", "k", "s", "t", "y", "A", "B", "E", "M", "R", "3", "8")
HEATMAP_LABELS = ("a", "b", "s", "S", "y")
COLUMNS = ["generator", "compared with", "n", "two-sample accuracy", "95% CI low", "95% CI high",
           "labels with CI above 0.5", "recognizer accuracy", "fit (s)"]


def recognition_class(label: str) -> str:
    """UJI's 35 recognition classes: case folded, with "0" in [O]."""
    return "o" if label in ("0", "o", "O") else label.lower()


# ------------------------------------------------------------------------------ workers


def _snr_task(task: tuple[list[np.ndarray], dict]) -> list[tuple[float, int, int]]:
    """Extraction SNR of every stroke of some characters: ``(snr dB, components, points)``."""
    from threadpoolctl import threadpool_limits

    from iocgym.agents.lognormal_handwriting import prepare_character
    from iocgym.core.lognormal import extract

    chars, kw = task
    out = []
    with threadpool_limits(1):
        for strokes in chars:
            ps, ts = prepare_character(strokes, kw["time_model"], kw["dt"], kw["smooth_sigma"])
            for s, t in zip(ps, ts):
                if len(s) < 3 or np.ptp(s, axis=0).max() == 0:
                    continue
                f = extract(t, s, snr_threshold=kw["snr_threshold"], max_components=kw["max_components"])
                out.append((f.snr_db, f.n_components, len(s)))
    return out


def label_shares(agent: Any, labels: Sequence[str], n_jobs: int) -> list[list[str]]:
    """The labels each parallel fit of ``agent`` takes: ``n_jobs`` interleaved shares, joined again
    by ``agent.combine``; one share of every label for a synthesizer without ``combine``."""
    n = max(1, int(n_jobs)) if callable(getattr(agent, "combine", None)) else 1
    return [list(labels[i::n]) for i in range(n) if labels[i::n]]


def _fit_task(task: tuple[str, dict, list, list[str], int]) -> Any:
    """Fit agent ``name`` on the training characters for ``labels`` (one worker's share)."""
    from iocgym.agents import make

    name, kwargs, chars, labels, quick = task
    return make(name, quick=bool(quick), **kwargs).fit(chars, labels=labels)


# ------------------------------------------------------------------------------ tests


def _prep(model_like: dict, strokes: Sequence[np.ndarray]):
    from iocgym.agents.lognormal_handwriting import prepare_character

    return prepare_character(strokes, model_like["time_model"], model_like["dt"], model_like["smooth_sigma"])


def _fold_ids(groups: np.ndarray | None, n: int, n_splits: int, rng: np.random.Generator) -> np.ndarray:
    """Fold of each sample: whole groups (writers) round-robin in sorted order, or, without groups,
    a seeded balanced random assignment."""
    if groups is None:
        return rng.permutation(np.arange(n) % n_splits)
    uniq = np.unique(groups)
    order = {g: i % n_splits for i, g in enumerate(uniq)}
    return np.array([order[g] for g in groups])


def two_sample_test(
    X_real: np.ndarray, X_gen: np.ndarray, lab_real: np.ndarray, lab_gen: np.ndarray, seed: int,
    n_splits: int = 5, groups_real: np.ndarray | None = None, groups_gen: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Out-of-fold predictions of a gradient-boosting classifier telling generated (1) from real (0).

    The character label is a categorical feature (one classifier for all labels). With
    ``groups_real`` (the held-out writers) each fold tests on whole writers, so the classifier
    cannot learn a test writer's style from that writer's other characters; there are then
    ``min(n_splits, writers)`` folds. The generated side is split by ``groups_gen`` (e.g. the
    writer a copied character came from) or at random. Without groups the folds are stratified
    by class and label. Returns ``(y, correct, labels, fold)`` per sample.
    """
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.model_selection import StratifiedKFold

    X = np.vstack([X_real, X_gen])
    y = np.r_[np.zeros(len(X_real), int), np.ones(len(X_gen), int)]
    labels = np.r_[lab_real, lab_gen]
    codes = {l: i for i, l in enumerate(sorted(set(labels)))}
    code = np.array([codes[l] for l in labels], dtype=float)[:, None]
    X = np.hstack([code, X])
    if groups_real is not None:
        k = min(n_splits, len(np.unique(groups_real)))
        if k < 2:
            raise ValueError("a writer-grouped two-sample test needs at least 2 real writers")
        rng = np.random.default_rng([seed, 7])
        fold = np.r_[_fold_ids(np.asarray(groups_real), len(X_real), k, rng),
                     _fold_ids(None if groups_gen is None else np.asarray(groups_gen), len(X_gen), k, rng)]
        splits = [(np.flatnonzero(fold != f), np.flatnonzero(fold == f)) for f in range(k)]
    else:
        strata = np.array([f"{a}|{b}" for a, b in zip(y, labels)])
        # strata with too few members fall back to the class only
        uniq, cnt = np.unique(strata, return_counts=True)
        small = set(uniq[cnt < n_splits])
        strata = np.array([str(a) if s in small else s for a, s in zip(y, strata)])
        splits = list(StratifiedKFold(n_splits=n_splits, shuffle=True, random_state=seed).split(X, strata))
        fold = np.zeros(len(y), int)
        for f, (_, te) in enumerate(splits):
            fold[te] = f
    correct = np.zeros(len(y), bool)
    for tr, te in splits:
        clf = HistGradientBoostingClassifier(  # min_samples_leaf: sklearn's 20, smaller for small (test) sets
            max_iter=300, learning_rate=0.05, max_leaf_nodes=15, l2_regularization=1.0, min_samples_leaf=min(20, max(2, len(tr) // 25)),
            categorical_features=[0] if len(codes) <= 255 else None, random_state=seed,
        )
        clf.fit(X[tr], y[tr])
        correct[te] = clf.predict(X[te]) == y[te]
    return y, correct, labels, fold


def writer_bootstrap_interval(correct: np.ndarray, y: np.ndarray, groups: np.ndarray, seed: int,
                              n_boot: int = 2000, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the two-sample accuracy under a bootstrap that resamples whole groups
    (:func:`~iocgym.benchmarks.common.group_bootstrap_interval`), each side (``y``) apart.

    ``groups`` labels every sample (real ones by writer, generated ones one group each), so
    characters of one writer move together: the interval reflects that hundreds of characters
    come from a few writers, which a binomial (Wilson) interval over characters ignores. With 4
    held-out writers it is itself rough.
    """
    return group_bootstrap_interval(correct, groups, strata=y, seed=seed, n_boot=n_boot, level=level)


def two_sample_row(generator: str, compared: str, y: np.ndarray, correct: np.ndarray, labs: np.ndarray,
                   groups: np.ndarray, labels: Sequence[str], seed: int, recognizer_accuracy: float,
                   fit_s: float) -> tuple[dict[str, Any], list[dict[str, Any]], tuple[float, float]]:
    """One table row of the classifier two-sample test (4.7.2.2) from the out-of-fold correctness
    of every sample (:func:`two_sample_test`: side ``y``, ``correct``, label ``labs``).

    ``groups`` labels every sample for :func:`writer_bootstrap_interval` (real: writer; generated:
    one each). Returns the row (``k / n``, the 95% writer-bootstrap interval, ``labels with CI above
    0.5`` as ``"m/len(labels)"``, the recognizer accuracy and fit time given), one per-character row
    for each of ``labels`` (accuracy and a 500-draw bootstrap interval; NaN for a label without
    samples) and the Wilson 95% interval over characters.
    """
    correct, y, labs, groups = np.asarray(correct, dtype=bool), np.asarray(y), np.asarray(labs), np.asarray(groups)
    k, n = int(correct.sum()), len(correct)
    lo, hi = writer_bootstrap_interval(correct, y, groups, seed)
    above = 0
    per_char: list[dict[str, Any]] = []
    for l in labels:
        m = labs == l
        kl, nl = int(correct[m].sum()), int(m.sum())
        acc, llo, lhi = float("nan"), float("nan"), float("nan")
        if nl:
            acc = kl / nl
            llo, lhi = writer_bootstrap_interval(correct[m], y[m], groups[m], seed, n_boot=500)
        above += llo > 0.5
        per_char.append({"generator": generator, "label": l, "n": nl, "accuracy": acc, "ci_low": llo, "ci_high": lhi})
    row = {"generator": generator, "compared with": compared, "n": n, "two-sample accuracy": k / n,
           "95% CI low": lo, "95% CI high": hi, "labels with CI above 0.5": f"{above}/{len(labels)}",
           "recognizer accuracy": recognizer_accuracy, "fit (s)": fit_s}
    return row, per_char, wilson_interval(k, n)


# ------------------------------------------------------------------------------ plots


def _plot_strokes(ax, strokes, color=None, lw=1.5) -> None:
    for s in strokes:
        ax.plot(s[:, 0], s[:, 1], color=color, lw=lw)
    ax.set_aspect("equal")
    ax.axis("off")


def _sample_sheet(model, human: dict, labels: Sequence[str], path: Path, seed: int, n_cols: int = 8) -> Path:
    import matplotlib.pyplot as plt

    labels = [l for l in labels if l in model.labels_]
    fig, axes = plt.subplots(len(labels), n_cols + 3, figsize=(1.1 * (n_cols + 3), 1.1 * len(labels)), squeeze=False)
    for r, lab in enumerate(labels):
        for j in range(3):
            ax = axes[r, j]
            ax.axis("off")
            if j < len(human.get(lab, [])):
                _plot_strokes(ax, human[lab][j], color="0.35")
        for j, c in enumerate(model.synthesize(lab, n_cols, np.random.default_rng([seed, r]))):
            _plot_strokes(axes[r, 3 + j], c.strokes, color="C0")
    fig.suptitle("grey: training writers; blue: synthesized (Fig. 4.15)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _deformity_sheet(model, labels: Sequence[str], path: Path, seed: int, n_cols: int = 6) -> Path:
    import matplotlib.pyplot as plt

    from iocgym.agents.lognormal_handwriting import DEFORMITIES

    labels = [l for l in labels if l in model.labels_]
    rows = [(i, lab, kind) for i, lab in enumerate(labels) for kind in (None, *DEFORMITIES)]
    fig, axes = plt.subplots(len(rows), n_cols, figsize=(1.1 * n_cols + 1.2, 1.1 * len(rows)), squeeze=False)
    plain = {}  # label index -> its plain characters, drawn in the label's first row
    for r, (i, lab, kind) in enumerate(rows):
        # one base draw per label (rng [seed, i]); each deformity row deforms those same characters
        chars = model.synthesize(lab, n_cols, np.random.default_rng([seed, i]), deformity=kind, deformity_scale=1.5,
                                 deformity_rng=np.random.default_rng([seed, i, r]))
        plain.setdefault(i, chars)
        for j, c in enumerate(chars):
            if kind:
                _plot_strokes(axes[r, j], plain[i][j].strokes, color="0.8")
            _plot_strokes(axes[r, j], c.strokes, color="C3" if kind else "C0")
        axes[r, 0].text(-0.1, 0.5, kind or "model", transform=axes[r, 0].transAxes, ha="right", va="center", fontsize=8)
    fig.suptitle("controlled deformities (Fig. 4.16), 1.5x the default strength: each column's character\n"
                 "(blue) with one deformity (red; the plain character in grey behind it)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _heatmaps(model, labels: Sequence[str], path: Path, seed: int) -> Path:
    import matplotlib.pyplot as plt

    labels = [l for l in labels if l in model.labels_]
    fig, axes = plt.subplots(1, len(labels), figsize=(2.2 * len(labels), 2.4), squeeze=False)
    for j, lab in enumerate(labels):
        H = model.heatmap(lab, n_samples=300, rng=np.random.default_rng([seed, j]))
        axes[0, j].imshow(np.sqrt(H), cmap="hot", extent=[-0.8, 0.8, -0.8, 0.8])
        axes[0, j].set_title(lab)
        axes[0, j].axis("off")
    fig.suptitle("learned ensembles folded along time (Fig. 4.14)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _writing_gif(model, labels: Sequence[str], path: Path, seed: int, fps: int = 25) -> Path:
    """Pen-tip animation of synthesized letters written at their lognormal speed (real time)."""
    import imageio.v2 as imageio
    import matplotlib.pyplot as plt

    labels = [l for l in labels if l in model.labels_][:6]
    chars = [model.synthesize(lab, 1, np.random.default_rng([seed, i]))[0] for i, lab in enumerate(labels)]
    # each letter after the previous one, strokes in order, at the model's time stamps
    timeline = []
    t_off = 0.0
    for ci, c in enumerate(chars):
        for si, (s, t) in enumerate(zip(c.strokes, c.times)):
            timeline.append((ci, si, t - t[0] + t_off))
            t_off += t[-1] - t[0] + 0.15
        t_off += 0.2
    frames = []
    fig, axes = plt.subplots(1, len(chars), figsize=(1.4 * len(chars), 1.6))
    axes = np.atleast_1d(axes)
    for ax in axes:
        ax.set_xlim(-0.7, 0.7)
        ax.set_ylim(-0.7, 0.7)
        ax.set_aspect("equal")
        ax.axis("off")
    ink = [axes[ci].plot([], [], color="C0", lw=2)[0] for ci, _, _ in timeline]
    pens = [axes[ci].plot([], [], "o", color="C3", ms=4)[0] for ci, _, _ in timeline]
    for k in range(int(np.ceil(t_off * fps)) + 1):
        now = k / fps
        for (ci, si, tt), line, pen in zip(timeline, ink, pens):
            s = chars[ci].strokes[si]
            m = int(np.searchsorted(tt, now, side="right"))
            line.set_data(s[:m, 0], s[:m, 1])
            pen.set_data(s[m - 1:m, 0], s[m - 1:m, 1]) if 0 < m < len(s) else pen.set_data([], [])
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    plt.close(fig)
    imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    return path


# ------------------------------------------------------------------------------ run


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the benchmark (see the module docstring); ``--set`` options:

    ``version`` (1), ``n_test_writers`` (4: the last writers are held out), ``labels``
    (comma-separated; quick: 9 labels), ``snr_strokes`` (``"all"``; quick 60), ``naive_sd``
    (0.03 character heights), ``block_variant`` (also run ``covariance="block"``, eq. 4.15 as
    printed; default on in the full run), and any agent keyword via ``agent.<name>=value``.

    With ``config.dry_run``: the options checked (the writers and labels against the UJI files,
    which are read for that) and every synthesizer made with its keywords (not fitted), then
    ``None`` before the extraction.
    """
    from sklearn.svm import SVC

    from iocgym.agents.registry import get_spec, make
    from iocgym.benchmarks import accepts_keywords
    from iocgym.benchmarks._handwriting_features import features, shape_features
    from iocgym.benchmarks.parallel import run_tasks
    from iocgym.datasets import load_uji
    from iocgym.datasets.letters import normalize_character, render_image

    strokes = config.options.get("snr_strokes")
    opts = typed_options("handwriting-synthesis", config.options,
                         {"version": int, "n_test_writers": int, "labels": str, "naive_sd": float, "block_variant": bool,
                          **({} if str(strokes).lower() == "all" else {"snr_strokes": int})})
    quick = config.quick
    version = opts.pop("version", 1)
    if version not in (1, 2):
        raise ValueError(f"handwriting-synthesis option version must be 1 or 2 (UJI Pen Characters), got {version}")
    n_test = opts.pop("n_test_writers", 4)
    labels_opt = opts.pop("labels", None)
    snr_strokes = opts.pop("snr_strokes", 60 if quick else "all")
    snr_strokes = "all" if str(snr_strokes).lower() == "all" else snr_strokes
    if snr_strokes != "all" and snr_strokes < 1:
        raise ValueError(f"handwriting-synthesis option snr_strokes must be 'all' or a positive integer, got {snr_strokes}")
    naive_sd = opts.pop("naive_sd", 0.03)
    if naive_sd <= 0:
        raise ValueError(f"handwriting-synthesis option naive_sd must be positive (character heights), got {naive_sd}")
    block_variant = opts.pop("block_variant", not quick)
    agent_kw = {k.split(".", 1)[1]: v for k, v in opts.items() if k.startswith("agent.")}
    unknown = [k for k in opts if not k.startswith("agent.")]
    if unknown:
        raise ValueError(f"unknown handwriting-synthesis option(s) {unknown}; allowed: version, n_test_writers, labels, snr_strokes, naive_sd, block_variant, agent.<kw>")
    if labels_opt is not None:  # before the data are read
        labels_opt = name_list("handwriting-synthesis", "labels", labels_opt, "a,b,c")
    seed = config.seed
    chars = load_uji(version)
    writers = sorted({c.writer for c in chars})
    if not 2 <= n_test < len(writers):  # the two-sample test's folds hold out whole writers
        raise ValueError(f"handwriting-synthesis option n_test_writers must be in [2, {len(writers) - 1}], got {n_test}")
    test_writers = set(writers[-n_test:])
    if labels_opt is not None:
        labels = labels_opt
    elif quick:
        labels = list(QUICK_LABELS)
    else:
        labels = sorted({c.label for c in chars})
    bad = sorted(set(labels) - {c.label for c in chars})
    if bad:
        raise ValueError(f"handwriting-synthesis option labels: unknown label(s) {bad} for UJI v{version}")
    # the synthesizers: registered agents, made (not fitted) here so that an unknown name or keyword
    # fails before any work; the fits build their own
    agents = list(config.agents or DEFAULT_AGENTS)
    runs: list[tuple[str, str, dict]] = [(a, a, dict(agent_kw)) for a in agents]
    if block_variant and "lognormal-handwriting" in agents:
        runs.append(("lognormal-handwriting", "lognormal-handwriting [covariance=block, eq. 4.15 as printed]", {**agent_kw, "covariance": "block"}))
    refuse_agent_problems(agent_problem, agents)  # get_spec refuses an unknown name
    for i, (name, shown, kw) in enumerate(runs):
        if accepts_keywords(get_spec(name).resolve(), "random_state", unknown=False):
            runs[i] = (name, shown, kw := {"random_state": seed, **kw})  # the run's seed, unless agent.random_state
        validate_agent(make(name, quick=bool(quick), **kw))  # a bad agent.<kw> value fails now, not after the SNR
    if config.dry_run:
        return None
    train = [c for c in chars if c.writer not in test_writers and c.label in labels]
    test = [c for c in chars if c.writer in test_writers and c.label in labels]
    n_jobs = max(1, int(config.n_jobs))
    notes = [
        f"UJI v{version}: train writers {sorted({c.writer for c in train})}, held out {sorted(test_writers)}; "
        f"{len(labels)} labels, {len(train)} training and {len(test)} held-out characters",
        f"{'quick (CI) run: ' + str(len(labels)) + ' labels, small ensembles, a stroke subset for the SNR' if quick else 'full run'}; seed {seed}; {machine_note()}; {n_jobs} worker process(es)",
    ]
    pipeline = {"time_model": "constant_rate", "dt": 0.01, "smooth_sigma": 1.0, "snr_threshold": 25.0, "max_components": 8}

    # --- extraction SNR on real strokes
    rng = np.random.default_rng(seed)
    all_chars = [c.strokes for c in chars]
    if snr_strokes != "all":
        flat = [(i, j) for i, c in enumerate(chars) for j in range(c.n_strokes)]
        pick = rng.choice(len(flat), size=min(int(snr_strokes), len(flat)), replace=False)
        all_chars = [[chars[flat[p][0]].strokes[flat[p][1]]] for p in sorted(pick)]
    chunks = [all_chars[i::max(n_jobs * 4, 1)] for i in range(max(n_jobs * 4, 1))]
    with Timer() as t_snr:
        snr_rows = [r for part in run_tasks(_snr_task, [(ch, pipeline) for ch in chunks if ch], n_jobs=n_jobs,
                                                     progress=config.progress, desc="extraction SNR") for r in part]
    snr = np.array([r[0] for r in snr_rows])
    comps = np.array([r[1] for r in snr_rows])
    share = float(np.mean(snr >= 25.0))
    notes.append(
        f"lognormal extraction (time model constant_rate, dt 0.01 s, smoothing 1 sample): {share:.1%} of {len(snr)} real UJI v{version} strokes "
        f"reach >= 25 dB velocity SNR (median {np.median(snr):.1f} dB, 10th percentile {np.percentile(snr, 10):.1f} dB; "
        f"{comps.mean():.2f} components per stroke; {t_snr.seconds:.0f} s)"
    )
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    np.savetxt(out / "snr.csv", np.array(snr_rows), delimiter=",", header="snr_db,n_components,n_points", comments="", fmt=["%.3f", "%d", "%d"])

    # --- held-out human features
    test_prep = [_prep(pipeline, c.strokes) for c in test]
    X_test = features(test_prep)
    lab_test = np.array([c.label for c in test])
    writer_test = np.array([c.writer for c in test])
    counts = {l: int(np.sum(lab_test == l)) for l in labels}
    train_prep = [_prep(pipeline, c.strokes) for c in train]
    lab_train = np.array([c.label for c in train])

    # --- recognizer on human training characters
    def rec_feats(prepped) -> np.ndarray:
        return np.stack([np.concatenate([render_image(normalize_character(s), 28).ravel(), shape_features(normalize_character(s))]) for s, _ in prepped])

    recog = SVC(C=10.0, gamma="scale").fit(rec_feats(train_prep), [recognition_class(l) for l in lab_train])

    def recog_acc(prepped, labs) -> float:
        pred = recog.predict(rec_feats(prepped))
        return float(np.mean(pred == np.array([recognition_class(l) for l in labs])))

    rows: list[dict[str, Any]] = []
    per_char: list[dict[str, Any]] = []
    binomial: list[str] = []  # Wilson intervals over characters, for comparison with the writer bootstrap

    def add_row(name: str, gen_prep, lab_gen, fit_s: float, recog_value: float, compared: str) -> None:
        # the same protocol for every row: the real side in folds of whole held-out writers, the
        # generated side (a control's copies too) at random, since a synthesizer's samples have no writer
        X_gen = features(gen_prep)
        y, correct, labs, _ = two_sample_test(X_test, X_gen, lab_test, np.asarray(lab_gen), seed, groups_real=writer_test)
        boot_groups = np.r_[writer_test, np.arange(len(X_gen)).astype(str)]
        row, chars_rows, (wlo, whi) = two_sample_row(name, compared, y, correct, labs, boot_groups, labels, seed, recog_value, fit_s)
        rows.append(row)
        per_char.extend(chars_rows)
        binomial.append(f"{name} [{wlo:.3f}, {whi:.3f}]")

    # controls: human (training writers) vs held-out, and the naive generator
    g = np.random.default_rng([seed, 1])
    human_gen, human_lab, naive_gen = [], [], []
    for l in labels:
        pool = [i for i in range(len(train)) if lab_train[i] == l]
        for i in g.choice(pool, size=counts[l], replace=len(pool) < counts[l]):
            human_gen.append(train_prep[i])
            human_lab.append(l)
            s, t = train_prep[i]
            naive_gen.append(([x + g.normal(0.0, naive_sd, x.shape) for x in s], t))
    add_row("human (training writers)", human_gen, human_lab, float("nan"), recog_acc(test_prep, lab_test),
            "held-out writers (recognizer: the held-out writers)")
    add_row(f"naive: training characters + N(0, {naive_sd:g}^2) noise", naive_gen, human_lab, float("nan"),
            recog_acc(naive_gen, human_lab),
            "held-out writers (recognizer: its own training characters with noise, in-sample)")

    # synthesizers (``runs``: checked above)
    sheet_model = None
    for name, shown, kw in runs:
        shares = label_shares(make(name, quick=bool(quick), **kw), labels, n_jobs)
        with Timer() as t_fit:
            parts = run_tasks(_fit_task, [(name, kw, [c for c in train if c.label in set(sh)], sh, quick) for sh in shares if sh],
                              n_jobs=n_jobs, progress=config.progress, desc=f"fit {shown} (label shares)")
        model = parts[0]
        for p in parts[1:]:
            model = model.combine(p)
        gen, gen_lab = [], []
        for j, l in enumerate(progress(labels, config, desc=f"synthesize {shown}")):
            if l not in getattr(model, "labels_", labels):
                continue
            for c in model.synthesize(l, counts[l], np.random.default_rng([seed, 2, j])):
                gen.append(_prep(pipeline, c.strokes))
                gen_lab.append(l)
        add_row(shown, gen, gen_lab, t_fit.seconds, recog_acc(gen, gen_lab),
                "held-out writers (recognizer: generated from its own training writers)")
        notes.append(f"{shown}: make({name!r}, quick={quick}, **{kw}); fit on {n_jobs} process(es) by label")
        if sheet_model is None:
            sheet_model = model

    # --- figures
    files: list[Path] = []
    if sheet_model is not None and hasattr(sheet_model, "heatmap"):
        human_examples = {}
        for c, (s, _) in zip(train, train_prep):
            human_examples.setdefault(c.label, []).append(s)
        sheet_labels = [l for l in SHEET_LABELS if l in labels] or labels[:8]
        files.append(_sample_sheet(sheet_model, human_examples, sheet_labels, out / "samples.png", seed))
        files.append(_deformity_sheet(sheet_model, sheet_labels[:3], out / "deformities.png", seed))
        files.append(_heatmaps(sheet_model, [l for l in HEATMAP_LABELS if l in labels] or labels[:5], out / "heatmaps.png", seed))
        files.append(_writing_gif(sheet_model, sheet_labels, out / "writing.gif", seed))
    atomic_write_csv(out / "per_character.csv", per_char, ["generator", "label", "n", "accuracy", "ci_low", "ci_high"])
    files += [out / "snr.csv", out / "per_character.csv"]
    notes.append(
        f"two-sample accuracy: cross-validated accuracy of a gradient-boosting classifier (kinematic, shape and 14x14 image "
        f"features, label as a categorical feature) telling the generated set from the held-out writers (same count per label); 0.5 = "
        f"indistinguishable. {min(5, len(test_writers))} folds, each testing on whole held-out writers (their other characters never "
        f"train the classifier), the generated side of every row split at random; 95% interval: bootstrap over the "
        f"{len(test_writers)} held-out writers and the generated characters, so the real side counts writers, not characters, "
        f"as independent; 'labels with CI above 0.5' counts labels whose own interval excludes chance (per_character.csv; "
        f"not corrected for the many labels: each is tested at 2.5% one-sided, so about 1 in 40 is counted by chance alone)"
    )
    notes.append("binomial (Wilson) 95% intervals of the two-sample accuracy, treating the characters as independent "
                 "(too narrow: they come from a few writers): " + "; ".join(binomial))
    notes.append("recognizer: RBF-SVM on 28x28 images + arc-length path, trained on the training writers' real characters, 35 UJI "
                 "classes; only the human row is read by it on writers it has not seen (the naive row copies its training characters, "
                 "the synthesizers are fitted to the same writers)")
    result = BenchmarkResult("handwriting-synthesis", rows, COLUMNS, notes, files)
    return finish(result, out)
