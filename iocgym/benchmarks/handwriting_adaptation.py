"""``iocgym bench handwriting-adaptation``: a push switches the written "D" to another style (4.7.3.1, Fig. 4.18).

Training: every UJI Pen Characters v1 sample of "D" (11 writers x 2 sessions = 22; the thesis
used 120 samples of 60 writers from UJI v2, which is not in the data home), strokes joined in
writing order, traversed along the arc length with the minimum-jerk time law and scaled to a
``scale`` box exactly as ``iocgym/KukaLetterWriting-v0`` builds its UJI targets. A
:class:`~iocgym.agents.style_adaptation.TrajectoryStyleEnsemble` (4.4, Alg. 3) is learned on
them, every sample translated so that it starts where the env puts the pen down (the writer's
frame: a letter is written from where the pen is), with at most 238 local models (``n_estimators`` x floor(22 / ``min_samples_leaf``) = 34 x 7);
identical leaves are merged.

Execution: the KUKA iiwa writes on the flat board with a constant in-plane stiffness
(``stiffness``, N/m) towards the reference of the most probable local model
(:class:`~iocgym.agents.style_adaptation.StyleAdaptationPolicy`, Fig. 4.6), the belief over all
local models filtered every 10 ms step by eq. 4.16. Policies (the same ensemble, start, gains):

- ``adaptive``: the leaky prior ``T = (1 - eps) I + eps 1 w^T`` (``switch_prob`` = eps per step);
- ``fixed``: ``T = I`` (eq. 4.6): the robot keeps its plan and fights the push back;
- ``instantaneous``: uniform ``T`` (eq. 4.10): the mode is re-chosen from the current state alone.

The robot starts intending the local model of the style of an ``initial`` human sample (the
model that contains it, smallest first); by default ``w04-1`` — a stem drawn downwards, then the
bowl from the bottom, finishing at the top, the initial mode of Fig. 4.18 — and, in the full run,
``w01-1`` (stem down, back up, bowl from the top) and ``w11-1``.

Pushes (a person guiding the pen, 3.6.3 / 4.7.3.1): a constant in-plane force of ``push_force`` N
for ``push_duration`` s at ``phases`` of the episode, in the directions ``toward`` (the person wants another plausible style: among the local
models of other styles whose reference stayed within ``toward_history`` (8 mm, mean) of the plan
up to the push, the one farthest from the plan at the end of the push; the push points from the
plan to it there), ``normal+`` / ``normal-``
(the plan's path normal, +-90 deg from its tangent). Every push is its own episode from the same
seed.

Columns: ``style before`` / ``style after``: the style (a random-trees clustering of the 22 human
samples, :class:`~iocgym.agents.trajectory_clustering.RandomTreesClustering`; a local model's style
is the majority style of its members) of the model followed at the push onset and at the end;
``switches``: changes of the followed model; ``d human (mm)``: mean distance between the written
letter and the nearest human "D" (both resampled to 64 points along the arc length, board frame);
``nearest``: that sample; ``d plan (mm)``: the same distance to the initial model's reference;
``recognized`` and ``P(D)``: the recognizer's label for the written letter and its probability of
"D"; ``peak force (N)`` / ``mean force (N)``: the largest / mean spring force
``|K (x_ref - x)|`` the controller exerts against the pen from the push onset to 0.5 s after its
end (the force fought); ``peak dev (mm)``: the largest distance of the pen from the initial plan (read
at each step's phase, as the policy reads it) in that window.

Recognizer: a support-vector classifier (RBF kernel, ``gamma="scale"``, C = 10, on the features as
they are, not standardized) on the 26 upper-case UJI v1
letters (22 samples each), each written as one joined pen path like the robot's; features are the
path resampled by arc length (24 points) and its 14x14 image
(:mod:`iocgym.benchmarks._handwriting_features`). Its held-out accuracy is leave-one-writer-out
(11 folds); the robot's letters are classified by the model trained on all 11 writers.

Files: ``table.md``, ``table.csv``, ``fig_4_18_adaptation.png`` (the thesis scenario: letters
with and without the push, reference profiles shaded by their belief, the push marked; style
weights and force over time), ``mode_weights.png`` (style weights over time of every pushed
episode of the adaptive policy), ``letters.png`` (all written letters).

Options (``--set key=value``): ``scale`` (0.12 m), ``duration`` (6 s), ``horizon`` (201 phase
steps of the models), ``n_estimators`` (34), ``min_samples_leaf`` (3), ``n_candidates`` (split
candidates per node; default the square of the entropy dimension), ``n_styles`` (4),
``switch_prob`` (1e-3), ``evidence`` (quadratic / density), ``evidence_noise`` (0.005 m),
``evidence_scale`` (1), ``stiffness`` (500 N/m), ``push_force`` (10 N), ``push_duration`` (0.5 s),
``phases`` (comma list; 0.2,0.35,0.5,0.65), ``directions`` (toward,normal+,normal-), ``initial``
(comma list of UJI sample ids, e.g. w04-1), ``toward_history`` (m), ``policies``
(adaptive,fixed,instantaneous; they are configurations of one agent, not registry agents, so
``--agents`` does not apply).
``--quick``: initial w04-1, phase 0.25, direction toward.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from iocgym.benchmarks.common import (BenchmarkConfig, BenchmarkResult, Timer, distinct_numbers, finish, machine_note,
                                      name_list, number_list, progress, refuse_agents, typed_options)

DESCRIPTION = "Handwriting adaptation (4.7.3.1, Fig. 4.18): a push switches the written 'D' to another plausible style"
PROTOCOL = None
DEFAULT_AGENTS = ["adaptive", "fixed", "instantaneous"]
NO_AGENTS_REASON = "its policies are configurations of one agent: --set policies=..."
SUPPORTS_DRY_RUN = True  # run() honours config.dry_run (iocgym.benchmarks)
COLUMNS = ["initial", "push", "phase", "policy", "style before", "style after", "switches", "d human (mm)", "nearest",
           "d plan (mm)", "recognized", "P(D)", "peak force (N)", "mean force (N)", "peak dev (mm)"]
_FULL: dict[str, Any] = {"scale": 0.12, "duration": 6.0, "horizon": 201, "n_estimators": 34, "min_samples_leaf": 3,
                         "n_candidates": 0, "n_styles": 4, "switch_prob": 1e-3, "evidence": "quadratic",
                         "evidence_noise": 5e-3, "evidence_scale": 1.0, "stiffness": 500.0, "push_force": 10.0,
                         "push_duration": 0.5, "toward_history": 8e-3, "phases": "0.2,0.35,0.5,0.65", "directions": "toward,normal+,normal-",
                         "initial": "w04-1,w01-1,w11-1", "policies": "adaptive,fixed,instantaneous"}
_QUICK = {**_FULL, "phases": "0.25", "directions": "toward", "initial": "w04-1"}
TRANSITIONS = {"adaptive": "leaky", "fixed": "identity", "instantaneous": "uniform"}
LETTERS = tuple("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
N_COMPARE = 64
FORCE_TAIL = 0.5  # s after the push over which the force fought is measured


def _options(config: BenchmarkConfig) -> dict[str, Any]:
    o = dict(_QUICK if config.quick else _FULL)
    unknown = sorted(set(config.options) - set(o))
    if unknown:
        raise ValueError(f"unknown handwriting-adaptation option(s) {unknown}; allowed: {sorted(o)}")
    o.update(typed_options("handwriting-adaptation", config.options, _FULL))
    opt = "handwriting-adaptation option"
    if o["n_candidates"] < 0:
        raise ValueError(f"{opt} n_candidates must be >= 0, got {o['n_candidates']}")
    if not 0 <= o["switch_prob"] <= 1:
        raise ValueError(f"{opt} switch_prob must lie in [0, 1], got {o['switch_prob']}")
    if o["push_force"] <= 0:
        raise ValueError(f"{opt} push_force must be > 0 (N), got {o['push_force']}")
    for k in ("horizon", "n_estimators", "min_samples_leaf", "n_styles"):
        if int(o[k]) != o[k] or o[k] < 1:
            raise ValueError(f"{opt} {k} must be a positive integer, got {o[k]!r}")
    for k in ("scale", "duration", "evidence_noise", "evidence_scale", "stiffness", "push_duration", "toward_history"):
        if not (np.isfinite(o[k]) and o[k] > 0):
            raise ValueError(f"{opt} {k} must be positive, got {o[k]!r}")
    o["phases"] = distinct_numbers("handwriting-adaptation", "phases", number_list("handwriting-adaptation", "phases", o["phases"]))
    if not o["phases"] or any(not 0.0 < p < 1.0 for p in o["phases"]):
        raise ValueError(f"{opt} phases must be a comma list of numbers in (0, 1), got {config.options.get('phases')!r}")
    o["directions"] = name_list("handwriting-adaptation", "directions", o["directions"], "toward,normal+")
    bad = sorted(set(o["directions"]) - {"toward", "normal+", "normal-"})
    if bad or not o["directions"]:
        raise ValueError(f"{opt} directions: unknown direction(s) {bad}; allowed: toward, normal+, normal-")
    o["initial"] = name_list("handwriting-adaptation", "initial", o["initial"], "w04-1,w01-1")
    o["policies"] = name_list("handwriting-adaptation", "policies", o["policies"], "adaptive,fixed")
    bad = sorted(set(o["policies"]) - set(TRANSITIONS))
    if bad or not o["policies"]:
        raise ValueError(f"{opt} policies: unknown polic(ies) {bad}; allowed: {', '.join(TRANSITIONS)}")
    if o["evidence"] not in ("density", "quadratic"):
        raise ValueError(f"{opt} evidence must be 'density' or 'quadratic', got {o['evidence']!r}")
    return o


# ---------------------------------------------------------------------- letters as paths
def joined_path(strokes: list[np.ndarray]) -> np.ndarray:
    """A character's strokes normalized (unit box, y up) and joined in writing order, repeated
    points dropped: the path a pen that stays on the paper draws (as the env's UJI targets)."""
    from iocgym.datasets.letters import normalize_character

    pts = np.concatenate(normalize_character(strokes, size=1.0))
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
    return pts[keep]


def board_demo(strokes: list[np.ndarray], scale: float, n: int) -> np.ndarray:
    """``(n, 2)`` board path (m) of one character: arc length with the minimum-jerk time law,
    centred and scaled to ``scale`` (the construction of :func:`iocgym.envs.letters.letter_path`)."""
    from iocgym.datasets import resample_curve
    from iocgym.envs.letters import _board_transform, _minimum_jerk

    dense = resample_curve(joined_path(strokes), 2000)
    idx = _minimum_jerk(np.linspace(0.0, 1.0, n)) * (len(dense) - 1)
    path = np.stack([np.interp(idx, np.arange(len(dense)), dense[:, k]) for k in range(2)], axis=1)
    centre, factor = _board_transform(path, scale)
    return (path - centre) * factor


def arc_resample(path: np.ndarray, n: int = N_COMPARE) -> np.ndarray:
    """A path resampled to ``n`` points equally spaced along its arc length (linear)."""
    p = np.asarray(path, dtype=np.float64)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-12])
    p = p[keep]
    if len(p) < 2:
        return np.repeat(p[:1], n, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    g = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(g, s, p[:, k]) for k in range(p.shape[1])], axis=1)


def path_distance(a: np.ndarray, b: np.ndarray, n: int = N_COMPARE) -> float:
    """Mean distance between two paths resampled to ``n`` points along their arc lengths."""
    return float(np.mean(np.linalg.norm(arc_resample(a, n) - arc_resample(b, n), axis=1)))


def letter_features(path: np.ndarray) -> np.ndarray:
    """Recognizer features of one joined path (unit box): its 14x14 image in [0, 1] and, weighted
    by 2, the path resampled to 24 points along the arc length (coordinates in [-0.5, 0.5])."""
    from iocgym.benchmarks._handwriting_features import image_features, shape_features
    from iocgym.datasets.letters import normalize_character

    strokes = normalize_character([np.asarray(path, dtype=np.float64)])
    return np.concatenate([image_features(strokes), 2.0 * shape_features(strokes)])


def train_recognizer(chars: list[Any], seed: int) -> tuple[Any, float, float, int, list[str]]:
    """RBF SVC on human letters; returns (the model fitted on all writers, leave-one-writer-out
    accuracy, its recall of "D", the number of samples, the held-out misreadings of "D")."""
    from sklearn.calibration import CalibratedClassifierCV
    from sklearn.model_selection import LeaveOneGroupOut, cross_val_predict
    from sklearn.svm import SVC

    X = np.stack([letter_features(joined_path(c.strokes)) for c in chars])
    y = np.array([c.label for c in chars])
    groups = np.array([c.writer for c in chars])

    def model() -> Any:  # Platt-calibrated probabilities (5-fold), one SVC refitted on all data
        return CalibratedClassifierCV(SVC(C=10.0, gamma="scale", random_state=seed), ensemble=False, cv=5)

    pred = cross_val_predict(SVC(C=10.0, gamma="scale"), X, y, groups=groups, cv=LeaveOneGroupOut())
    acc = float(np.mean(pred == y))
    is_d = y == "D"
    recall_d = float(np.mean(pred[is_d] == "D"))
    misread = [f"{c.writer}-{c.session} as {p}" for c, p, d in zip(chars, pred, is_d) if d and p != "D"]
    return model().fit(X, y), acc, recall_d, len(y), misread


# ---------------------------------------------------------------------- execution
def rollout(env: Any, policy: Any, initial_model: int, pushes: list[dict], seed: int, scale: float) -> dict[str, np.ndarray]:
    """One episode; returns the pen path, references, followed models and beliefs."""
    policy.reset(initial_model)
    obs, _ = env.reset(seed=seed, options={"letter": "D", "source": "uji", "scale": scale, "perturbation": pushes})
    tips, done = [], False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        done = terminated or truncated
        tips.append(info["tip"])
    return {"tip": np.array(tips), "ref": np.array(policy.reference_history_),
            "mode": np.array(policy.mode_history_[: len(tips)]), "belief": np.array(policy.belief_history_[: len(tips)])}


def _initial_model(members: np.ndarray, weights: np.ndarray, j: int) -> int:
    """The local model containing demonstration ``j``: the smallest leaf, then the heaviest."""
    cand = np.flatnonzero(members[:, j])
    size = members[cand].sum(axis=1)
    best = cand[size == size.min()]
    return int(best[np.argmax(weights[best])])


def _toward_direction(means: np.ndarray, styles: np.ndarray, k0: int, i0: int, i1: int,
                      history_tol: float) -> tuple[np.ndarray, int]:
    """Where a person who wants another plausible style pushes: among the local models of other
    styles whose reference stayed within ``history_tol`` (mean distance, m) of the plan up to phase
    index ``i0`` (the deposited trajectory; the closest one if none did), the one farthest from
    the plan at ``i1`` (the end of the push); returns the unit direction plan -> it at ``i1``, and it."""
    other = np.flatnonzero(styles != styles[k0])
    if other.size == 0:
        other = np.setdiff1d(np.arange(len(means)), [k0])
    hist = np.mean(np.linalg.norm(means[other, : i0 + 1] - means[k0, : i0 + 1], axis=-1), axis=1)
    ok = other[hist <= max(history_tol, hist.min())]
    gap = np.linalg.norm(means[ok, i1] - means[k0, i1], axis=-1)
    j = int(ok[np.argmax(gap)])
    d = means[j, i1] - means[k0, i1]
    n = np.linalg.norm(d)
    return (d / n if n > 1e-9 else np.array([0.0, 1.0])), j


# ---------------------------------------------------------------------- per-episode metrics
def force_window(phase: float | None, n: int, n_steps: int, dt: float, push_duration: float,
                 tail: float = FORCE_TAIL) -> tuple[int, int]:
    """Steps ``[s0, s1)`` of an ``n``-step episode over which the force fought is measured
    (4.7.3.1): from the push onset (the env's step ``round(phase n_steps)``) to ``tail`` s after
    the push ends, clipped to the episode; the whole episode without a push (``phase`` None)."""
    if phase is None:
        return 0, n
    s0 = int(round(phase * n_steps))
    return s0, min(n, s0 + int(round((push_duration + tail) / dt)))


def plan_at_steps(plan: np.ndarray, n: int, n_steps: int) -> np.ndarray:
    """``(n, 2)`` points of a reference ``(H, 2)`` where the pen should be after steps 0..n-1:
    phase ``(i + 1) / n_steps``, linearly interpolated, as the policy reads its reference one step
    ahead (Fig. 4.6)."""
    plan = np.asarray(plan, dtype=np.float64)
    s = np.minimum(np.arange(1, n + 1) / n_steps, 1.0) * (len(plan) - 1)
    knots = np.arange(len(plan))
    return np.stack([np.interp(s, knots, plan[:, k]) for k in range(plan.shape[1])], axis=1)


def spring_force(ref: np.ndarray, tip: np.ndarray, stiffness: float) -> np.ndarray:
    """``|K (x_ref - x)|`` per step (N): the in-plane force of the constant isotropic stiffness
    ``K`` (N/m) pulling the pen towards the reference (4.7.3.1)."""
    return stiffness * np.linalg.norm(np.asarray(ref, dtype=np.float64) - np.asarray(tip, dtype=np.float64), axis=1)


def switch_count(mode: np.ndarray) -> int:
    """How often the followed local model changes along an episode (Fig. 4.18)."""
    return int(np.count_nonzero(np.diff(np.asarray(mode))))


def _style_weights(belief: np.ndarray, model_style: np.ndarray, n_styles: int) -> np.ndarray:
    """``(T, S)`` weight of each style over time: the belief over the local models (eq. 4.16)
    summed over the models of that style (Fig. 4.18 d)."""
    return np.asarray(belief) @ np.eye(n_styles)[np.asarray(model_style)]


def recognize(recognizer: Any, path: np.ndarray, letter: str = "D") -> tuple[str, float]:
    """The recognizer's most probable label for a written path and its probability of ``letter``."""
    p = recognizer.predict_proba(letter_features(path)[None])[0]
    classes = list(recognizer.classes_)
    return str(classes[int(np.argmax(p))]), float(p[classes.index(letter)])


def episode_metrics(tip: np.ndarray, ref: np.ndarray, mode: np.ndarray, plan: np.ndarray, demos: np.ndarray,
                    stiffness: float, window: tuple[int, int], n_steps: int, pushed: bool) -> dict[str, Any]:
    """The numbers of one episode's table row (4.7.3.1), SI units, models and demonstrations by index.

    ``tip`` ``(n, 2)`` pen positions after each step, ``ref`` the references commanded (at least
    ``n``), ``mode`` the followed model at each step, ``plan`` ``(H, 2)`` the initial model's
    reference, ``demos`` ``(N, H', 2)`` the human letters, ``window`` from :func:`force_window`.
    Returns ``mode before`` (at the push onset, the start without a push) / ``mode after`` (the
    last step), ``switches``, ``nearest`` / ``d human`` (the closest demonstration and its mean
    distance, :func:`path_distance`), ``d plan``, ``peak force`` / ``mean force``
    (:func:`spring_force` in the window) and ``peak dev`` (largest distance from the plan in the
    window, :func:`plan_at_steps`; NaN without a push). Window values are NaN when the episode
    ended before the push onset.
    """
    tip = np.asarray(tip, dtype=np.float64)
    n = len(tip)
    s0, s1 = window
    force = spring_force(np.asarray(ref)[:n], tip, stiffness)[s0:s1]
    dev = np.linalg.norm(tip - plan_at_steps(plan, n, n_steps), axis=1)[s0:s1]
    d_h = np.array([path_distance(tip, d) for d in demos])
    empty = force.size == 0
    return {
        "mode before": int(mode[min(s0, n - 1)]), "mode after": int(mode[-1]), "switches": switch_count(mode),
        "nearest": int(np.argmin(d_h)), "d human": float(np.min(d_h)), "d plan": path_distance(tip, plan),
        "peak force": float("nan") if empty else float(force.max()),
        "mean force": float("nan") if empty else float(force.mean()),
        "peak dev": float(dev.max()) if pushed and not empty else float("nan"),
    }


def run(config: BenchmarkConfig) -> BenchmarkResult | None:
    """Run the benchmark (see the module docstring).

    With ``config.dry_run``: the options checked (``initial`` against the UJI v1 "D" samples,
    which are read for that), then ``None`` before any fit.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _run(config)


def _run(config: BenchmarkConfig) -> BenchmarkResult | None:
    import gymnasium as gym

    import iocgym  # noqa: F401  (registers the environments)
    from iocgym.agents.style_adaptation import StyleAdaptationPolicy, TrajectoryStyleEnsemble
    from iocgym.agents.trajectory_clustering import RandomTreesClustering
    from iocgym.datasets import load_uji

    o = _options(config)
    refuse_agents("handwriting-adaptation", config, NO_AGENTS_REASON)
    notes: list[str] = []
    # a dry run reads only the "D" samples, which the check of ``initial`` needs
    chars = sorted(load_uji(1, labels=["D"] if config.dry_run else list(LETTERS)),
                   key=lambda c: (c.label, c.writer, c.session))
    d_chars = [c for c in chars if c.label == "D"]
    names = [f"{c.writer}-{c.session}" for c in d_chars]
    for s in o["initial"]:
        if s not in names:
            raise ValueError(f"handwriting-adaptation option initial: unknown sample {s!r}; available: {', '.join(names)}")
    if config.dry_run:
        return None
    scale, H = float(o["scale"]), int(o["horizon"])
    demos = np.stack([board_demo(c.strokes, scale, H) for c in d_chars])  # (22, H, 2)
    # the writer's frame: every letter starts where the pen is put down (the env's start point)
    env = gym.make("iocgym/KukaLetterWriting-v0", duration=float(o["duration"]), scale=scale)
    _, info0 = env.reset(seed=config.seed, options={"letter": "D", "source": "uji", "scale": scale})
    start = np.asarray(info0["target_path"][0], dtype=np.float64)
    demos = demos - demos[:, :1] + start

    # ---- the ensemble (4.4) and the styles used for reporting
    with Timer() as t_fit:
        ens = TrajectoryStyleEnsemble(n_estimators=int(o["n_estimators"]), min_samples_leaf=int(o["min_samples_leaf"]),
                                      n_candidates=int(o["n_candidates"]) or None, random_state=config.seed).fit(demos)
    rtc = RandomTreesClustering(n_clusters=int(o["n_styles"]), n_estimators=300, random_state=config.seed)
    demo_style = rtc.fit_predict(demos[:, :: max(1, H // 20)])
    counts = ens.members_.astype(float) @ np.eye(int(o["n_styles"]))[demo_style]  # (K, S)
    model_style = np.argmax(counts, axis=1)
    purity = float(np.sum(counts.max(axis=1)) / counts.sum())
    style_names = [f"S{s}" for s in range(int(o["n_styles"]))]
    notes.append(f"ensemble: {ens.n_leaves_total_} leaves from {o['n_estimators']} random-subspace partitions of the "
                 f"{len(d_chars)} UJI v1 'D' samples (at most {int(o['n_estimators']) * (len(d_chars) // int(o['min_samples_leaf']))}), "
                 f"{ens.n_models_} distinct local models after merging identical leaves; fitted in {t_fit.seconds:.2f} s")
    for s in range(int(o["n_styles"])):
        notes.append(f"style {style_names[s]} (random-trees clustering of the human samples): "
                     + ", ".join(n for n, st in zip(names, demo_style) if st == s))
    notes.append(f"local models' style purity (members in their model's majority style): {purity:.2f}")

    # ---- the recognizer
    with Timer() as t_rec:
        recognizer, acc, recall_d, n_rec, misread = train_recognizer(chars, config.seed)
    notes.append(f"recognizer: RBF SVC on {n_rec} human UJI v1 letters of the {len(LETTERS)} upper-case classes (joined pen path: "
                 f"14x14 image + arc-length shape); leave-one-writer-out accuracy {acc:.3f} (chance {1 / len(LETTERS):.3f}), "
                 f"recall of 'D' {recall_d:.3f} (held-out 'D' misread: {', '.join(misread) or 'none'}); {t_rec.seconds:.1f} s")

    # ---- the robot
    base = env.unwrapped
    n_steps, dt = base.n_steps, base.dt
    K = float(o["stiffness"])

    def make_policy(name: str) -> StyleAdaptationPolicy:
        pol = StyleAdaptationPolicy(ens, transition=TRANSITIONS[name], switch_prob=float(o["switch_prob"]),
                                    evidence_scale=float(o["evidence_scale"]), evidence_noise=float(o["evidence_noise"]),
                                    evidence=str(o["evidence"]), stiffness=K, encoder=base.encode_impedance_action,
                                    phase_lead=1.0 / n_steps, name=name)
        return pol

    policies = {name: make_policy(name) for name in o["policies"]}
    # real-time check of eq. 4.16 with all local models (a benchmark, not a timed test)
    pol0 = next(iter(policies.values()))
    with Timer() as t_upd:
        for i in range(200):
            pol0.observe(demos[0, i % H], (i % H) / (H - 1))
    notes.append(f"one belief update (evidence of {ens.n_models_} local models + eq. 4.16): {t_upd.seconds / 200 * 1e6:.0f} us")

    cells = []
    for init in o["initial"]:
        cells.append((init, "none", float("nan")))
        cells += [(init, d, p) for p in o["phases"] for d in o["directions"]]
    rows: list[dict[str, Any]] = []
    traces: dict[tuple, dict] = {}
    total = len(cells) * len(policies)
    bar = progress(((c, n) for c in cells for n in policies), config, desc="handwriting-adaptation", total=total)
    for (init, direction, phase), pname in bar:
        k0 = _initial_model(ens.members_, ens.weights_, names.index(init))
        plan = ens.means_[k0]
        pushes: list[dict] = []
        alt = -1
        if direction != "none":
            i0 = int(round(phase * (H - 1)))
            i1 = int(round(min(phase + float(o["push_duration"]) / float(o["duration"]), 1.0) * (H - 1)))
            if direction == "toward":
                u, alt = _toward_direction(ens.means_, model_style, k0, i0, i1, float(o["toward_history"]))
            else:
                tan = plan[min(i0 + 1, H - 1)] - plan[max(i0 - 1, 0)]
                tan = tan / max(np.linalg.norm(tan), 1e-12)
                u = np.array([-tan[1], tan[0]]) * (1.0 if direction == "normal+" else -1.0)
            pushes = [{"phase": phase, "duration": float(o["push_duration"]), "force": (float(o["push_force"]) * u).tolist(),
                       "profile": "constant"}]
        tr = rollout(env, policies[pname], k0, pushes, config.seed, scale)
        traces[(init, direction, phase if direction != "none" else -1.0, pname)] = {**tr, "k0": k0, "alt": alt, "pushes": pushes}
        pushed = direction != "none"
        window = force_window(phase if pushed else None, len(tr["tip"]), n_steps, dt, float(o["push_duration"]))
        m = episode_metrics(tr["tip"], tr["ref"], tr["mode"], plan, demos, K, window, n_steps, pushed)
        label, p_d = recognize(recognizer, tr["tip"])
        rows.append({
            "initial": init, "push": direction, "phase": phase, "policy": pname,
            "style before": style_names[model_style[m["mode before"]]], "style after": style_names[model_style[m["mode after"]]],
            "switches": m["switches"], "d human (mm)": m["d human"] * 1e3, "nearest": names[m["nearest"]],
            "d plan (mm)": m["d plan"] * 1e3, "recognized": label, "P(D)": p_d,
            "peak force (N)": m["peak force"], "mean force (N)": m["mean force"], "peak dev (mm)": m["peak dev"] * 1e3,
        })
    env.close()

    # ---- summary checks
    def sel(policy: str, pushed: bool = True) -> list[dict]:
        return [r for r in rows if r["policy"] == policy and ((r["push"] != "none") == pushed)]

    kinds = [("toward another style", lambda r: r["push"] == "toward"), ("normal (no style intended)", lambda r: r["push"] != "toward")]
    for pname in policies:
        for kind, keep in kinds:
            pr = [r for r in sel(pname) if keep(r)]
            if pr:
                n_d = sum(r["recognized"] == "D" for r in pr)
                n_sw = sum(r["style after"] != r["style before"] for r in pr)
                notes.append(f"{pname}, pushes {kind}: {n_d}/{len(pr)} letters recognized as 'D', style changed in {n_sw}/{len(pr)}; "
                             f"median mean / peak force fought {np.median([r['mean force (N)'] for r in pr]):.1f} / "
                             f"{np.median([r['peak force (N)'] for r in pr]):.1f} N, median d human "
                             f"{np.median([r['d human (mm)'] for r in pr]):.1f} mm, median d plan {np.median([r['d plan (mm)'] for r in pr]):.1f} mm")
        for r in sel(pname, pushed=False):
            notes.append(f"{pname}, no push from {r['initial']}: {r['switches']} switches, recognized '{r['recognized']}' "
                         f"(P(D) {r['P(D)']:.2f}), {r['d plan (mm)']:.1f} mm from its plan")
    if {"adaptive", "fixed"} <= set(policies):
        for kind, keep in kinds:
            ratios = {"mean force (N)": [], "peak force (N)": []}
            for r in sel("adaptive"):
                f = [q for q in sel("fixed") if (q["initial"], q["push"], q["phase"]) == (r["initial"], r["push"], r["phase"])]
                if keep(r) and f:
                    for c in ratios:
                        if f[0][c] > 0:
                            ratios[c].append(r[c] / f[0][c])
            if ratios["mean force (N)"]:
                notes.append(f"force fought, adaptive / fixed, same push ({kind}, {len(ratios['mean force (N)'])} pushes): mean force "
                             f"median {np.median(ratios['mean force (N)']):.2f} (range {np.min(ratios['mean force (N)']):.2f}-"
                             f"{np.max(ratios['mean force (N)']):.2f}), peak force median {np.median(ratios['peak force (N)']):.2f}")
    notes.append(f"KUKA iiwa 14, flat board, {float(o['duration']):g} s letters ({n_steps} steps of {dt * 1e3:.0f} ms), "
                 f"{scale * 100:.0f} cm box, stiffness {K:g} N/m; pushes {float(o['push_force']):g} N constant for "
                 f"{float(o['push_duration']):g} s; eps {float(o['switch_prob']):g}/step; evidence {o['evidence']}, "
                 f"sigma_e {float(o['evidence_noise']) * 1e3:g} mm; seed {config.seed}")
    if config.quick:
        notes.append("--quick: initial w04-1, one push (phase 0.25, toward another style)")
    notes.append(machine_note())

    files = []
    try:
        files += _figures(config.out, traces, ens, demos, model_style, style_names, o, n_steps, dt)
    except Exception as exc:  # the table stands alone
        notes.append(f"figures not written: {type(exc).__name__}: {exc}")
    result = BenchmarkResult("handwriting-adaptation", rows, COLUMNS, notes, files)
    return finish(result, config.out, echo=True)


def _figures(out, traces, ens, demos, model_style, style_names, o, n_steps, dt) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    files = []
    S = len(style_names)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    pushed = [k for k in traces if k[1] != "none"]
    if not pushed:
        return files
    # the thesis scenario: first initial, a "toward" push at the first phase (else the first push)
    key = next((k for k in pushed if k[1] == "toward" and k[3] == "adaptive"), pushed[0])
    init, direction, phase = key[:3]
    adaptive = traces.get((init, direction, phase, "adaptive"))
    fixed = traces.get((init, direction, phase, "fixed"))
    free = traces.get((init, "none", -1.0, "adaptive")) or next(
        (v for k, v in traces.items() if k[0] == init and k[1] == "none"), None)
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.4))
    s0 = int(round(phase * n_steps))
    s1 = s0 + int(round(float(o["push_duration"]) / dt))
    for ax, tr, title in ((axes[0], free, "(a) no push"), (axes[1], adaptive, "(b) adaptive, pushed"),
                          (axes[2], fixed, "(c) fixed mode (T = I), pushed")):
        if tr is None:
            ax.set_axis_off()
            continue
        z = tr["belief"][-1]
        for k in np.argsort(z):
            ax.plot(ens.means_[k, :, 0] * 1e3, ens.means_[k, :, 1] * 1e3, color=str(0.92 - 0.9 * min(1.0, z[k] / max(z.max(), 1e-12))),
                    lw=0.8 + 1.5 * z[k] / max(z.max(), 1e-12), zorder=1)
        ax.plot(ens.means_[tr["k0"], :, 0] * 1e3, ens.means_[tr["k0"], :, 1] * 1e3, "k--", lw=1, label="initial plan", zorder=2)
        tip = tr["tip"] * 1e3
        ax.plot(tip[:, 0], tip[:, 1], color="tab:red", lw=1.8, label="written", zorder=3)
        if tr["pushes"]:
            a, b = min(s0, len(tip) - 1), min(s1, len(tip) - 1)
            ax.plot(tip[a:b, 0], tip[a:b, 1], color="tab:orange", lw=3.5, label="during push", zorder=4)
            f = np.asarray(tr["pushes"][0]["force"])
            ax.annotate("", xy=tip[a] + 20 * f / np.linalg.norm(f), xytext=tip[a], zorder=6,
                        arrowprops={"arrowstyle": "-|>", "color": "tab:purple", "lw": 2.2})
            ax.plot([], [], color="tab:purple", lw=2.2, label="push direction")
            ax.plot(*tip[a], "*", color="k", ms=12, zorder=5, label="push onset")
        ax.set_aspect("equal")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("u (mm)", fontsize=8)
        ax.set_ylabel("v (mm)", fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
    ax = axes[3]
    t = np.arange(n_steps) * dt
    if adaptive is not None:
        W = _style_weights(adaptive["belief"], model_style, S)
        for s in range(S):
            ax.plot(t[: len(W)], W[:, s], color=colors[s % len(colors)], label=f"{style_names[s]} (adaptive)")
    if fixed is not None:
        Wf = _style_weights(fixed["belief"], model_style, S)
        for s in range(S):
            ax.plot(t[: len(Wf)], Wf[:, s], color=colors[s % len(colors)], ls=":", lw=1)
    ax.axvspan(s0 * dt, s1 * dt, color="tab:orange", alpha=0.25, label="push")
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel("style weight", fontsize=8)
    push_words = {"toward": "toward another style", "normal+": "across the path (+)", "normal-": "across the path (-)"}
    ax.set_title(f"(d) style weights (dotted: fixed)\npush {push_words.get(direction, direction)} at phase {phase:g}",
                 fontsize=9)
    ax.legend(fontsize=6)
    start = adaptive or fixed or free
    start_style = f", style {style_names[model_style[start['k0']]]}" if start is not None else ""
    fig.suptitle(f"Fig. 4.18: writing 'D' from the demonstration {init}{start_style}; belief over {ens.n_models_} "
                 "local models (reference lightness = final weight)", fontsize=10)
    fig.tight_layout()
    path = out / "fig_4_18_adaptation.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)

    # style weights over time of every pushed adaptive episode
    ad = [k for k in pushed if k[3] == "adaptive"]
    if ad:
        ncol = min(4, len(ad))
        nrow = int(np.ceil(len(ad) / ncol))
        fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 2.4 * nrow), squeeze=False)
        for ax, k in zip(axes.flat, ad):
            W = _style_weights(traces[k]["belief"], model_style, S)
            for s in range(S):
                ax.plot(t[: len(W)], W[:, s], color=colors[s % len(colors)], label=style_names[s])
            a = int(round(k[2] * n_steps)) * dt
            ax.axvspan(a, a + float(o["push_duration"]), color="tab:orange", alpha=0.25)
            ax.set_title(f"{k[0]}, {k[1]} at {k[2]:g}", fontsize=8)
            ax.tick_params(labelsize=6)
        for ax in axes.flat[len(ad):]:
            ax.set_axis_off()
        axes.flat[0].legend(fontsize=6)
        fig.tight_layout()
        path = out / "mode_weights.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)

    # all written letters: rows = (initial, policy), columns = the pushes (and none)
    pols = sorted({k[3] for k in traces}, key=list(TRANSITIONS).index)
    inits = list(dict.fromkeys(k[0] for k in traces))
    pushes = sorted({k[1:3] for k in traces}, key=lambda c: (c[0] != "none", c[1], c[0]))
    fig, axes = plt.subplots(len(inits) * len(pols), len(pushes), figsize=(1.45 * len(pushes), 1.55 * len(inits) * len(pols)),
                             squeeze=False)
    for a, init in enumerate(inits):
        for i, pn in enumerate(pols):
            row = a * len(pols) + i
            for j, c in enumerate(pushes):
                ax = axes[row, j]
                ax.set_xticks([])
                ax.set_yticks([])
                if j == 0:
                    ax.set_ylabel(f"{init}\n{pn}", fontsize=7)
                tr = traces.get((init, *c, pn))
                if tr is None:
                    continue
                ax.plot(ens.means_[tr["k0"], :, 0], ens.means_[tr["k0"], :, 1], color="0.8", lw=0.8)
                ax.plot(tr["tip"][:, 0], tr["tip"][:, 1], color="tab:red", lw=1)
                if tr["pushes"]:
                    s0 = min(int(round(c[1] * n_steps)), len(tr["tip"]) - 1)
                    s1 = min(s0 + int(round(float(o["push_duration"]) / dt)), len(tr["tip"]) - 1)
                    ax.plot(tr["tip"][s0:s1, 0], tr["tip"][s0:s1, 1], color="tab:orange", lw=2)
                ax.set_aspect("equal")
                if row == 0:
                    ax.set_title(c[0] + ("" if c[0] == "none" else f" {c[1]:g}"), fontsize=7)
    fig.tight_layout()
    path = out / "letters.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    files.append(path)
    return files
