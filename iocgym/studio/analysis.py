"""Statistics of the Turing-like human-likeness study (thesis 4.7.2.2 C, Fig. 4.17).

For ``n`` participants who each answered ``K`` pages of ``m`` options (one synthesized):

- **H1** (participants cannot tell synthesized from human motion): per-participant correct
  classification rates ``c_i``; their mean ``c_hat`` is tested for equivalence with the random
  guess ``c = 1 / m`` by two one-sided t-tests (TOST, eq. 4.18) with margin
  ``delta = sqrt(c (1 - c) / K)``, the standard deviation of a participant's rate under random
  guessing (binomial; 0.089 for ``c = 0.2``, ``K = 20`` as in the thesis). Null hypotheses
  ``c_hat >= c + delta`` and ``c_hat <= c - delta``, statistics reported with the thesis's
  signs: ``t_1 = (c + delta - c_hat) / se`` and ``t_2 = (c_hat - c + delta) / se``, df ``n - 1``.
  Equivalence is concluded when both p-values are below ``alpha``. A one-sided t-test of
  ``c_hat > c`` tells whether participants do better than chance.
- **H2** (participants are not confident): the per-participant mean confidence (1-5 Likert)
  is tested against neutral (3) with a one-sided t-test, ``t = (3 - mean) / se``.
- **Confidence on correct answers**: per participant, the mean confidence of the correctly
  answered pages; compared with the participant's overall mean confidence by a paired TOST
  with margin ``confidence_margin`` (0.2, the thesis's threshold). The thesis does not say how
  its t-values were formed; the paired per-participant difference is our documented choice.
- **Pearson correlation** of per-character accuracy and per-character mean confidence (and,
  as a second number, of the per-participant ones).
- **Fig. 4.17**: accuracy and confidence per character, sorted by accuracy, for the best and
  worst characters.

:func:`machine_observer` adds an automatic observer on the same stimuli: the two-sample
classifier (human vs synthesized) of the ``handwriting-synthesis`` benchmark, trained
leave-one-character-out, that picks on each page the option most likely synthesized.
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from scipy import stats

from iocgym.datasets._home import write_bytes_atomic
from iocgym.studio.db import StudioDB


def _jsonable(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to ``None``, tuples to lists."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    return obj


@dataclass
class TOST:
    """Two one-sided tests of ``lower < mean < upper``."""

    mean: float
    sd: float
    n: int
    lower: float
    upper: float
    t_upper: float
    p_upper: float
    t_lower: float
    p_lower: float
    equivalent: bool


def ttest_1samp(x: np.ndarray, popmean: float, alternative: str) -> tuple[float, float]:
    """scipy's one-sample t-test, with a sample of zero variance handled exactly.

    With all values equal, ``t`` is ``+/-inf`` (or 0 when equal to ``popmean``) and the
    p-value is the limit of the test as the variance goes to 0: one-sided 0 or 1, or 0.5 at
    ``popmean`` itself (where ``t`` is 0 for any variance); two-sided 0, or 1 at ``popmean``.
    """
    x = np.asarray(x, dtype=np.float64)
    if np.ptp(x) == 0:
        diff = float(x[0] - popmean)
        t = 0.0 if diff == 0 else float(np.sign(diff) * np.inf)
        if alternative in ("greater", "less") and diff == 0:
            return t, 0.5
        if alternative == "greater":
            return t, (0.0 if diff > 0 else 1.0)
        if alternative == "less":
            return t, (0.0 if diff < 0 else 1.0)
        return t, (0.0 if diff != 0 else 1.0)
    res = stats.ttest_1samp(x, popmean, alternative=alternative)
    return float(res.statistic), float(res.pvalue)


def tost_one_sample(x: np.ndarray, lower: float, upper: float, alpha: float = 0.05) -> TOST:
    """TOST for ``lower < E[x] < upper`` with one-sample t-tests (scipy), df ``n - 1``."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1 or len(x) < 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"need at least two finite values for a t-test, got {x.shape}")
    if not lower < upper:
        raise ValueError(f"need lower < upper, got {lower}, {upper}")
    t_up, p_up = ttest_1samp(x, upper, "less")
    t_lo, p_lo = ttest_1samp(x, lower, "greater")
    return TOST(
        mean=float(x.mean()), sd=float(x.std(ddof=1)), n=len(x), lower=lower, upper=upper,
        t_upper=-t_up, p_upper=p_up, t_lower=t_lo, p_lower=p_lo,
        equivalent=bool(max(p_up, p_lo) < alpha),
    )


@dataclass
class StudyReport:
    """Everything ``iocgym study analyze`` prints, as numbers."""

    n_participants: int
    n_pages: int
    n_options: int
    chance: float
    delta: float
    alpha: float
    accuracy: TOST
    above_chance_t: float
    above_chance_p: float
    h1_verdict: str
    confidence_mean: float
    confidence_sd: float
    confidence_t: float
    confidence_p: float
    h2_verdict: str
    confidence_correct_mean: float
    confidence_correct_sd: float
    confidence_correct_tost: TOST | None
    pearson_characters: tuple[float, float]
    pearson_participants: tuple[float, float]
    per_character: list[dict[str, Any]]
    per_model: list[dict[str, Any]]
    demographics: dict[str, Any]
    machine: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    below_chance_t: float = float("nan")
    below_chance_p: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        return _jsonable(asdict(self))

    def markdown(self) -> str:
        a = self.accuracy
        lines = [
            f"# Human-likeness study: {self.n_participants} participants x {self.n_pages} pages, {self.n_options} options",
            "",
            "| test | value | statistic | p | verdict |",
            "| --- | --- | --- | --- | --- |",
            f"| H1 accuracy vs chance c={self.chance:.3f}, delta={self.delta:.3f} (TOST) | {a.mean:.3f} +/- {a.sd:.3f} | "
            f"t1({a.n - 1})={a.t_upper:.2f}, t2({a.n - 1})={a.t_lower:.2f} | {a.p_upper:.2g}, {a.p_lower:.2g} | {self.h1_verdict} |",
            f"| accuracy > chance (one-sided, at alpha/2) | {a.mean:.3f} | t({a.n - 1})={self.above_chance_t:.2f} | "
            f"{self.above_chance_p:.2g} | "
            f"{'better than chance' if self.above_chance_p < self.alpha / 2 else 'not better than chance'} |",
            f"| accuracy < chance (one-sided, at alpha/2) | {a.mean:.3f} | t({a.n - 1})={self.below_chance_t:.2f} | "
            f"{self.below_chance_p:.2g} | "
            f"{'below chance: the samples are told apart' if self.below_chance_p < self.alpha / 2 else 'not below chance'} |",
            f"| H2 confidence < 3 (one-sided) | {self.confidence_mean:.2f} +/- {self.confidence_sd:.2f} | "
            f"t({a.n - 1})={self.confidence_t:.2f} | {self.confidence_p:.2g} | {self.h2_verdict} |",
        ]
        ct = self.confidence_correct_tost
        if ct is not None:
            lines.append(
                f"| confidence on correct answers vs overall (paired TOST, +/-{ct.upper:.2f}) | {self.confidence_correct_mean:.2f} +/- {self.confidence_correct_sd:.2f} | "
                f"t1={ct.t_upper:.2f}, t2={ct.t_lower:.2f} | {ct.p_upper:.2g}, {ct.p_lower:.2g} | {'equivalent' if ct.equivalent else 'not shown equivalent'} |"
            )
        r, p = self.pearson_characters
        r2, p2 = self.pearson_participants
        lines.append(f"| Pearson r, per-character accuracy vs confidence | {r:.3f} | | {p:.2g} | |")
        lines.append(f"| Pearson r, per-participant accuracy vs confidence | {r2:.3f} | | {p2:.2g} | |")
        if self.machine is not None:
            m = self.machine
            lines.append(
                f"| machine observer ({m['method']}) | {m['accuracy']:.3f} on {m['pages']} pages | | {m['p_value']:.2g} (binomial, > chance) | "
                f"{'distinguishes' if m['p_value'] < self.alpha else 'does not distinguish'} |"
            )
        lines += ["", "| character | n | accuracy | confidence |", "| --- | --- | --- | --- |"]
        for row in self.per_character:
            lines.append(f"| {row['character']} | {row['n']} | {row['accuracy']:.3f} | {row['confidence']:.2f} +/- {row['confidence_sd']:.2f} |")
        if len(self.per_model) > 1:
            lines += ["", "| model | pages | accuracy | confidence | H1 per participant (TOST on its pages) |",
                      "| --- | --- | --- | --- | --- |"]
            for row in self.per_model:
                h1 = row.get("h1")
                h1_text = "n/a (fewer than two participants saw it)" if h1 is None else (
                    f"{h1['verdict']}: {h1['mean']:.3f} +/- {h1['sd']:.3f} over {h1['n']} participants, "
                    f"delta {h1['delta']:.3f} (median {h1['pages']:g} pages each), p {h1['p_upper']:.2g}, {h1['p_lower']:.2g}")
                lines.append(f"| {row['model']} | {row['n']} | {row['accuracy']:.3f} | {row['confidence']:.2f} | {h1_text} |")
        lines += [""] + [f"- {n}" for n in self.notes]
        return "\n".join(lines) + "\n"


def analyze_responses(responses: Sequence[dict[str, Any]], n_options: int, n_pages: int | None = None, alpha: float = 0.05,
                      delta: float | None = None, confidence_margin: float = 0.2, only_complete: bool = True,
                      demographics: dict[str, dict[str, Any]] | None = None,
                      n_joined: int | None = None) -> StudyReport:
    """The 4.7.2.2 statistics from response rows (``token, item, character, model, correct, confidence``).

    ``n_pages`` is the number of pages per participant (``K``; default the largest count
    observed); with ``only_complete`` (default) participants with fewer answers are left out.
    ``delta`` defaults to ``sqrt(c (1 - c) / K)``. ``n_joined``, the number of participants who
    joined (answers or not), lets the notes count those who left before their first answer too.
    """
    if n_options < 2:
        raise ValueError(f"n_options must be >= 2, got {n_options}")
    if not 0 < alpha < 0.5:
        raise ValueError(f"alpha must be in (0, 0.5), got {alpha}")
    if not responses:
        raise ValueError("no responses to analyze")
    tokens = np.array([r["token"] for r in responses])
    correct = np.array([int(r["correct"]) for r in responses], dtype=np.float64)
    conf = np.array([int(r["confidence"]) for r in responses], dtype=np.float64)
    chars = np.array([str(r["character"]) for r in responses])
    models = np.array([str(r["model"]) for r in responses])
    uniq, inv, counts = np.unique(tokens, return_inverse=True, return_counts=True)
    K = int(counts.max()) if n_pages is None else int(n_pages)
    notes = []
    if only_complete:
        keep_p = counts >= K
        dropped = int((~keep_p).sum())
        if n_joined is not None and n_joined > int(keep_p.sum()):
            silent = n_joined - len(uniq)
            notes.append(f"{n_joined} participant(s) joined, {int(keep_p.sum())} completed all {K} pages; left out: "
                         f"{dropped} with some answers, {silent} with none")
        elif dropped:
            notes.append(f"{dropped} incomplete participant(s) left out")
        keep = keep_p[inv]
        tokens, correct, conf, chars, models = tokens[keep], correct[keep], conf[keep], chars[keep], models[keep]
        uniq, inv = np.unique(tokens, return_inverse=True)
    n = len(uniq)
    if n < 2:
        raise ValueError(f"need at least two participants with {K} answers, got {n}")
    per_n = np.bincount(inv)
    acc_i = np.bincount(inv, weights=correct) / per_n
    conf_i = np.bincount(inv, weights=conf) / per_n
    c = 1.0 / n_options
    d = float(np.sqrt(c * (1 - c) / K)) if delta is None else float(delta)
    if not (np.isfinite(d) and 0 < d < max(c, 1 - c)):
        raise ValueError(f"delta must be a finite number in (0, {max(c, 1 - c):.3g}) (the equivalence margin around "
                         f"chance {c:.3g}; default sqrt(c (1 - c) / K)), got {d}")
    tost, (above_t, above_p), (below_t, below_p), h1 = _h1_tests(acc_i, c, d, alpha)
    h2_t, h2_p = ttest_1samp(conf_i, 3.0, "less")
    h2 = "supported: confidence below neutral" if h2_p < alpha else "not supported: confidence not below neutral"
    # confidence on correct answers, paired with each participant's overall confidence
    n_corr = np.bincount(inv, weights=correct, minlength=n)
    has = n_corr > 0
    conf_corr_i = np.bincount(inv, weights=conf * correct, minlength=n)[has] / n_corr[has]
    ctost = None
    if has.sum() >= 2:
        ctost = tost_one_sample(conf_corr_i - conf_i[has], -confidence_margin, confidence_margin, alpha)
    else:
        notes.append("fewer than two participants with a correct answer: no test of confidence on correct answers")
    # per character
    labels, cinv = np.unique(chars, return_inverse=True)
    cn = np.bincount(cinv)
    cacc = np.bincount(cinv, weights=correct) / cn
    cconf = np.bincount(cinv, weights=conf) / cn
    cconf2 = np.bincount(cinv, weights=conf**2) / cn
    csd = np.sqrt(np.maximum(cconf2 - cconf**2, 0.0) * cn / np.maximum(cn - 1, 1))
    order = np.lexsort((labels, -cacc))
    per_char = [{"character": str(labels[i]), "n": int(cn[i]), "accuracy": float(cacc[i]), "confidence": float(cconf[i]), "confidence_sd": float(csd[i])} for i in order]

    def pearson(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
        if len(x) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
            return float("nan"), float("nan")
        r = stats.pearsonr(x, y)
        return float(r.statistic), float(r.pvalue)

    mlabels, minv = np.unique(models, return_inverse=True)
    mn = np.bincount(minv)
    per_model = [{"model": str(m), "n": int(mn[j]), "accuracy": float(np.bincount(minv, weights=correct)[j] / mn[j]),
                  "confidence": float(np.bincount(minv, weights=conf)[j] / mn[j])} for j, m in enumerate(mlabels)]
    if len(mlabels) > 1:
        notes.append("H1 and H2 above pool the pages of every model; the model table tests H1 per model on each "
                     "participant's pages of that model")
        for j, row in enumerate(per_model):
            row["h1"] = _model_h1(inv[minv == j], correct[minv == j], n, c, alpha, d, K)
    demo_summary: dict[str, Any] = {}
    if demographics:
        ages = np.array([demographics[t]["age"] for t in uniq if t in demographics and isinstance(demographics[t].get("age"), int)], dtype=np.float64)
        if len(ages):
            demo_summary["age_mean"] = float(ages.mean())
            demo_summary["age_sd"] = float(ages.std(ddof=1)) if len(ages) > 1 else 0.0
            demo_summary["age_range"] = [float(ages.min()), float(ages.max())]
        for key in ("gender", "handedness", "robotics_experience"):
            vals = [demographics[t].get(key) for t in uniq if t in demographics]
            demo_summary[key] = {str(v): vals.count(v) for v in sorted(set(map(str, vals)))}
    return StudyReport(
        n_participants=n, n_pages=K, n_options=n_options, chance=c, delta=d, alpha=alpha, accuracy=tost,
        above_chance_t=above_t, above_chance_p=above_p, below_chance_t=below_t, below_chance_p=below_p, h1_verdict=h1,
        confidence_mean=float(conf_i.mean()), confidence_sd=float(conf_i.std(ddof=1)), confidence_t=-h2_t,
        confidence_p=h2_p, h2_verdict=h2,
        confidence_correct_mean=float(conf_corr_i.mean()) if len(conf_corr_i) else float("nan"),
        confidence_correct_sd=float(conf_corr_i.std(ddof=1)) if len(conf_corr_i) > 1 else float("nan"),
        confidence_correct_tost=ctost,
        pearson_characters=pearson(cacc, cconf), pearson_participants=pearson(acc_i, conf_i),
        per_character=per_char, per_model=per_model, demographics=demo_summary, notes=notes,
    )


def h1_verdict(equivalent: bool, above: bool, below: bool) -> str:
    """H1 of 4.7.2.2 in words, from the TOST and the two one-sided tests against chance (each at
    ``alpha / 2``: together a two-sided test at ``alpha``, so a population at chance is called
    different in ``alpha`` of the studies).

    Equivalence within +/-delta and a significant difference can both hold (a large study
    resolves a small bias): the verdict says so. Accuracy below chance means the participants
    consistently pick a *human* sample, so they do tell the two apart: H1 is not supported.
    """
    if equivalent and above:
        return "supported within +/-delta of chance, but detectably above chance"
    if equivalent and below:
        return "supported within +/-delta of chance, but detectably below chance"
    if equivalent:
        return "supported: equivalent to random guessing"
    if above:
        return "rejected: participants detect the synthesized motion better than chance"
    if below:
        return "rejected: accuracy below chance, participants tell the samples apart (they pick a human one)"
    return "inconclusive: neither equivalence nor a difference shown"


def _model_h1(participant: np.ndarray, correct: np.ndarray, n: int, c: float, alpha: float, delta: float,
              K: int) -> dict[str, Any] | None:
    """H1 on one model's pages: per-participant accuracy over them, with the study's margin ``delta`` for
    ``K`` pages scaled to the median number ``k`` of this model's pages, ``delta sqrt(K / k)`` (the
    default margin's rule, one binomial sd, for ``k`` pages)."""
    pages = np.bincount(participant, minlength=n)
    seen = pages > 0
    if seen.sum() < 2:
        return None
    acc = np.bincount(participant, weights=correct, minlength=n)[seen] / pages[seen]
    k = float(np.median(pages[seen]))
    d = min(float(delta * np.sqrt(K / k)), 0.999 * max(c, 1 - c))
    tost, _, _, verdict = _h1_tests(acc, c, d, alpha)
    return {"n": int(seen.sum()), "pages": k, "delta": d, "mean": float(acc.mean()), "sd": float(acc.std(ddof=1)),
            "p_upper": tost.p_upper, "p_lower": tost.p_lower, "verdict": verdict}


def _h1_tests(acc: np.ndarray, c: float, delta: float, alpha: float) -> tuple[TOST, tuple[float, float], tuple[float, float], str]:
    """H1 on per-participant accuracies: the TOST within ``c +/- delta``, the one-sided tests above and
    below chance ``(t, p)`` (each judged at ``alpha / 2``: two directions), and :func:`h1_verdict`."""
    tost = tost_one_sample(acc, c - delta, c + delta, alpha)
    above = ttest_1samp(acc, c, "greater")
    below = ttest_1samp(acc, c, "less")
    return tost, above, below, h1_verdict(tost.equivalent, above[1] < alpha / 2, below[1] < alpha / 2)


def analyze_db(db: StudioDB | str | Path, study_id: int | None = None, alpha: float = 0.05, delta: float | None = None,
               machine: bool = False, confidence_margin: float = 0.2) -> StudyReport:
    """:func:`analyze_responses` on a studio database (default: its active study); a path is
    opened read-only and closed afterwards. The database's contents are not changed; for a
    WAL-mode database (as the studio writes) SQLite still needs to create the ``-wal``/``-shm``
    files beside it, and leaves them there."""
    if isinstance(db, StudioDB):
        return _analyze(db, study_id, alpha, delta, machine, confidence_margin)
    path = Path(db)
    if not path.is_file():
        raise FileNotFoundError(f"no studio database at {path}")
    opened = StudioDB(path, read_only=True)
    try:
        return _analyze(opened, study_id, alpha, delta, machine, confidence_margin)
    finally:
        opened.close()


def _analyze(db: StudioDB, study_id: int | None, alpha: float, delta: float | None, machine: bool,
             confidence_margin: float) -> StudyReport:
    if study_id is None:
        study = db.active_study()
        if study is None:
            raise ValueError(f"{db.path} holds no study")
    else:
        study = db.study(study_id)
    cfg = study["config"]
    rows = db.responses(study["id"])
    participants = db.participants(study["id"])
    demo = {p["token"]: p["demographics"] for p in participants if p["demographics"]}
    report = analyze_responses(rows, int(cfg["n_options"]), n_pages=len(cfg["characters"]), alpha=alpha, delta=delta,
                               confidence_margin=confidence_margin, demographics=demo, n_joined=len(participants))
    models = cfg.get("resolved_models", [])
    for m in models:
        note = cfg.get("model_notes", {}).get(m)
        if note:
            report.notes.append(f"model {m}: {note}")
    if machine:
        report.machine = machine_observer(db.stimuli(study["id"]), alpha=alpha)
    return report


# --------------------------------------------------------------------------------------------
# Machine observer
# --------------------------------------------------------------------------------------------


def kinematic_features(payload: dict[str, Any]) -> np.ndarray:
    """Features of one animated stimulus: duration, points, pen-up count, speed statistics
    (mean, coefficient of variation, fraction of stationary samples), log dimensionless jerk,
    mean absolute turning per sample and path length."""
    strokes = [np.asarray(s, dtype=np.float64) for s in payload["strokes"]]
    feats_speed, jerks, turns, still, length = [], [], [], [], 0.0
    for s in strokes:
        if len(s) < 2:
            continue
        dxy = np.diff(s[:, :2], axis=0)
        dt = np.maximum(np.diff(s[:, 2]), 1e-6)
        v = np.linalg.norm(dxy, axis=1) / dt
        feats_speed.append(v)
        still.append(np.mean(np.linalg.norm(dxy, axis=1) < 1e-9))
        length += float(np.linalg.norm(dxy, axis=1).sum())
        if len(s) >= 4:
            vel = dxy / dt[:, None]
            acc = np.diff(vel, axis=0) / dt[1:, None]
            jerk = np.diff(acc, axis=0) / dt[2:, None]
            T = s[-1, 2] - s[0, 2]
            vpk = max(float(v.max()), 1e-9)
            jerks.append(np.log(max(float(np.sum(np.linalg.norm(jerk, axis=1) ** 2 * dt[2:])) * T**3 / vpk**2, 1e-12)))
        ang = np.arctan2(dxy[:, 1], dxy[:, 0])
        moving = np.linalg.norm(dxy, axis=1) > 1e-9
        if moving.sum() > 2:
            dang = np.diff(np.unwrap(ang[moving]))
            turns.append(np.mean(np.abs(dang)))
    v = np.concatenate(feats_speed) if feats_speed else np.zeros(1)
    return np.array([
        float(payload.get("duration", 0.0)), float(sum(len(s) for s in strokes)), float(len(strokes)),
        float(v.mean()), float(v.std() / max(v.mean(), 1e-9)), float(np.mean(still)) if still else 0.0,
        float(np.mean(jerks)) if jerks else 0.0, float(np.mean(turns)) if turns else 0.0, length,
    ])


def _payload_strokes_times(payload: dict[str, Any]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A stimulus as strokes (y up) and per-stroke times, the input of the handwriting features."""
    strokes, times = [], []
    for st in payload["strokes"]:
        a = np.asarray(st, dtype=np.float64)
        strokes.append(np.column_stack([a[:, 0], 1.0 - a[:, 1]]))
        times.append(a[:, 2])
    return strokes, times


def machine_observer(stimuli: Sequence[dict[str, Any]], alpha: float = 0.05, method: str = "auto",
                     C: float = 0.1) -> dict[str, Any]:
    """An automatic observer of the same pages: a two-sample classifier (human vs synthesized).

    ``method="handwriting"`` uses the features of the ``handwriting-synthesis`` benchmark's
    two-sample test (:func:`iocgym.benchmarks._handwriting_features.features`: kinematics,
    shape, image); ``method="kinematic"`` the smaller :func:`kinematic_features` (no extra
    module); ``"auto"`` takes the first that is installed. The classifier is an L2-regularized
    logistic regression (``C``) on standardized features, not the benchmark's gradient boosting:
    a study has ~100 stimuli (20 synthesized), too few for boosting with leaves of >= 20
    samples, which then cannot split at all.

    The classifier is trained leave-one-character-out on every other character's human and
    synthesized stimuli; on the held-out character's page (its human options plus each model's
    synthesized one) it picks the option with the highest probability of being synthesized, as
    a participant would. Accuracy over pages is compared with chance ``1 / options`` by a
    one-sided exact binomial test.
    """
    if method not in ("auto", "handwriting", "kinematic"):
        raise ValueError(f"method must be auto, handwriting or kinematic, got {method!r}")
    items = sorted({int(s["item"]) for s in stimuli})
    if len(items) < 3:
        raise ValueError("the machine observer needs at least three characters (leave-one-character-out)")
    hw = None
    if method in ("auto", "handwriting"):
        try:
            from iocgym.benchmarks import _handwriting_features as hw
        except ImportError:
            if method == "handwriting":
                raise ValueError("method 'handwriting' needs iocgym.benchmarks._handwriting_features, which is not installed") from None
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    if hw is not None:
        X = hw.features([_payload_strokes_times(s["payload"]) for s in stimuli])
        name = "handwriting-synthesis features (kinematic, shape, image) + logistic regression, leave-one-character-out"
    else:
        X = np.stack([kinematic_features(s["payload"]) for s in stimuli])
        name = "kinematic features + logistic regression, leave-one-character-out"

    def make():
        return make_pipeline(StandardScaler(), LogisticRegression(C=C, max_iter=2000))

    y = np.array([s["source"] == "synthetic" for s in stimuli], dtype=int)
    item = np.array([int(s["item"]) for s in stimuli])
    model = np.array([s["model"] or "" for s in stimuli])
    from threadpoolctl import threadpool_limits

    hits, pages, n_opt = 0, 0, None
    with threadpool_limits(1):  # tiny problems: BLAS threads only add overhead (20x here)
        for it in items:
            train = item != it
            clf = make().fit(X[train], y[train])
            test = np.flatnonzero(~train)
            humans = test[y[test] == 0]
            for j in test[y[test] == 1]:
                page = np.concatenate([humans, [j]])
                p = clf.predict_proba(X[page])[:, 1]
                hits += int(page[int(np.argmax(p))] == j)
                pages += 1
                n_opt = len(page)
    chance = 1.0 / n_opt
    pval = float(stats.binomtest(hits, pages, chance, alternative="greater").pvalue)
    return {"method": name, "accuracy": hits / pages, "pages": pages, "hits": hits, "chance": chance, "p_value": pval,
            "models": sorted({str(m) for m in model[y == 1]})}


# --------------------------------------------------------------------------------------------
# Fig. 4.17
# --------------------------------------------------------------------------------------------


def figure_png(report: StudyReport, n_each: int = 5, path: str | Path | None = None) -> bytes:
    """Fig. 4.17: accuracy (bars) and confidence (points, right axis) of the best and worst
    ``n_each`` characters sorted by accuracy, with the chance level and the overall rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = report.per_character
    if len(rows) > 2 * n_each:
        rows = rows[:n_each] + rows[-n_each:]
    labels = [r["character"] for r in rows]
    acc = np.array([r["accuracy"] for r in rows])
    conf = np.array([r["confidence"] for r in rows])
    csd = np.array([r["confidence_sd"] for r in rows])
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(max(5.0, 0.55 * len(rows) + 2), 3.8), dpi=110)
    ax.bar(x, acc, color="#4c72b0", width=0.6, label="correct classification rate")
    ax.axhline(report.chance, color="#c44e52", ls="--", lw=1, label=f"random guess {report.chance:.2f}")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("correct classification rate")
    ax.set_xticks(x, labels)
    ax2 = ax.twinx()
    ax2.errorbar(x, conf, yerr=csd, fmt="o", color="#dd8452", capsize=3, label="confidence (1-5)")
    ax2.set_ylim(1, 5)
    ax2.set_ylabel("confidence")
    a = report.accuracy
    ax.set_title(f"performance {a.mean:.3f} +/- {a.sd:.3f} (n = {report.n_participants}); best and worst characters", fontsize=9)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    data = buf.getvalue()
    if path is not None:
        write_bytes_atomic(Path(path), data)
    return data
