"""Statistics of the 4.7.2.2 study: TOST, t-tests, Pearson, against scipy and the thesis's numbers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from iocgym.cli import main
from iocgym.studio.analysis import analyze_db, analyze_responses, figure_png, machine_observer, tost_one_sample
from iocgym.studio.db import StudioDB
from iocgym.studio.study import MODEL_NOTES, StudyConfig, build_stimuli, participant_plan


def _population(rng, n, K, p_detect, conf_fn, n_options=5):
    """Scripted participants: with probability ``p_detect`` pick the synthesized option, else guess."""
    rows = []
    for i in range(n):
        for k in range(K):
            synth = int(rng.integers(n_options))
            choice = synth if rng.random() < p_detect else int(rng.integers(n_options))
            correct = int(choice == synth)
            rows.append({"token": f"p{i:03d}", "position": k, "item": k, "character": "abcdefghijklmnopqrst"[k],
                         "model": "m", "correct": correct, "confidence": int(conf_fn(rng, correct))})
    return rows


def _per_participant(rows, key):
    out = {}
    for r in rows:
        out.setdefault(r["token"], []).append(r[key])
    return np.array([np.mean(v) for _, v in sorted(out.items())], dtype=np.float64)


def test_tost_reproduces_the_thesis_t_values():
    # 68 participants, c_hat = 0.226 +/- 0.086, c = 0.2, delta = 0.089: t1(67) = 6.04, t2(67) = 11.03
    z = np.random.default_rng(0).normal(size=68)
    z = (z - z.mean()) / z.std(ddof=1)
    x = 0.226 + 0.086 * z
    res = tost_one_sample(x, 0.2 - 0.089, 0.2 + 0.089)
    assert res.t_upper == pytest.approx(6.04, abs=0.01)
    assert res.t_lower == pytest.approx(11.03, abs=0.01)
    assert res.equivalent and max(res.p_upper, res.p_lower) < 0.01
    # H2: 2.71 +/- 0.70 against the neutral 3 (the thesis prints t(67) = 3.38 from unrounded numbers)
    conf = 2.71 + 0.70 * z
    t = stats.ttest_1samp(conf, 3.0, alternative="less")
    assert -t.statistic == pytest.approx((3 - 2.71) / (0.70 / np.sqrt(68)), rel=1e-12)


def test_default_delta_is_one_binomial_sd():
    rows = _population(np.random.default_rng(1), 10, 20, 0.0, lambda r, c: 3)
    rep = analyze_responses(rows, n_options=5)
    assert rep.delta == pytest.approx(np.sqrt(0.2 * 0.8 / 20))
    assert rep.delta == pytest.approx(0.0894, abs=1e-4)  # the thesis's 0.089


def test_chance_population_is_equivalent_to_random_guessing():
    rng = np.random.default_rng(2)
    rows = _population(rng, 68, 20, 0.0, lambda r, c: r.integers(1, 4))  # confidence 1..3
    rep = analyze_responses(rows, n_options=5)
    acc = _per_participant(rows, "correct")
    conf = _per_participant(rows, "confidence")
    se = acc.std(ddof=1) / np.sqrt(len(acc))
    up = stats.ttest_1samp(acc, 0.2 + rep.delta, alternative="less")
    lo = stats.ttest_1samp(acc, 0.2 - rep.delta, alternative="greater")
    assert rep.n_participants == 68
    assert rep.accuracy.mean == pytest.approx(acc.mean())
    assert rep.accuracy.t_upper == pytest.approx((0.2 + rep.delta - acc.mean()) / se)
    assert rep.accuracy.t_upper == pytest.approx(-up.statistic)
    assert rep.accuracy.p_upper == pytest.approx(up.pvalue)
    assert rep.accuracy.t_lower == pytest.approx(lo.statistic)
    assert rep.accuracy.p_lower == pytest.approx(lo.pvalue)
    assert rep.accuracy.equivalent
    assert rep.h1_verdict.startswith("supported")
    h2 = stats.ttest_1samp(conf, 3.0, alternative="less")
    assert rep.confidence_t == pytest.approx(-h2.statistic)
    assert rep.confidence_p == pytest.approx(h2.pvalue)
    assert rep.h2_verdict.startswith("supported")
    # Pearson per character, computed here from scratch
    chars = sorted({r["character"] for r in rows})
    ca = np.array([np.mean([r["correct"] for r in rows if r["character"] == c]) for c in chars])
    cc = np.array([np.mean([r["confidence"] for r in rows if r["character"] == c]) for c in chars])
    assert rep.pearson_characters[0] == pytest.approx(np.corrcoef(ca, cc)[0, 1])
    assert rep.pearson_participants[0] == pytest.approx(np.corrcoef(acc, conf)[0, 1])


def test_detecting_population_is_rejected_and_confident_population_fails_h2():
    rng = np.random.default_rng(3)
    rows = _population(rng, 30, 20, 0.9, lambda r, c: r.integers(4, 6))  # confident: 4..5
    rep = analyze_responses(rows, n_options=5)
    assert not rep.accuracy.equivalent
    assert rep.above_chance_p < 1e-6
    assert rep.h1_verdict.startswith("rejected")
    assert rep.h2_verdict.startswith("not supported")
    acc = _per_participant(rows, "correct")
    assert rep.above_chance_t == pytest.approx(stats.ttest_1samp(acc, 0.2, alternative="greater").statistic)


def test_always_synthetic_population_with_zero_variance():
    rows = _population(np.random.default_rng(4), 5, 20, 1.0, lambda r, c: 5)
    rep = analyze_responses(rows, n_options=5)
    assert rep.accuracy.mean == 1.0 and rep.accuracy.sd == 0.0
    assert rep.above_chance_p == 0.0 and not rep.accuracy.equivalent
    assert rep.h1_verdict.startswith("rejected")


def test_confidence_on_correct_answers_paired_tost():
    rng = np.random.default_rng(5)
    rows = _population(rng, 40, 20, 0.0, lambda r, c: r.integers(1, 6))
    rep = analyze_responses(rows, n_options=5, confidence_margin=0.5)
    tokens = sorted({r["token"] for r in rows})
    diffs = []
    for t in tokens:
        mine = [r for r in rows if r["token"] == t]
        good = [r["confidence"] for r in mine if r["correct"]]
        if good:
            diffs.append(np.mean(good) - np.mean([r["confidence"] for r in mine]))
    diffs = np.array(diffs)
    up = stats.ttest_1samp(diffs, 0.5, alternative="less")
    assert rep.confidence_correct_tost.t_upper == pytest.approx(-up.statistic)
    assert rep.confidence_correct_tost.n == len(diffs)


def _fixed_rates(rates, K=20, model="m", n_options=5):
    """Participants with exact accuracies ``rates`` (``round(rate * K)`` correct pages each)."""
    rows = []
    for i, rate in enumerate(rates):
        hits = int(round(rate * K))
        for k in range(K):
            rows.append({"token": f"q{i:03d}", "position": k, "item": k, "character": "abcdefghijklmnopqrst"[k % 20],
                         "model": model if isinstance(model, str) else model[k % len(model)],
                         "correct": int(k < hits), "confidence": 3})
    return rows


def test_below_chance_accuracy_rejects_h1_and_a_resolved_bias_is_named():
    """Accuracy far below chance had been "inconclusive"; equivalence beside a significant excess had read "supported"."""
    rng = np.random.default_rng(7)
    rows = _fixed_rates(rng.choice([0.0, 0.05, 0.1], size=30))  # consistently picking a human sample
    rep = analyze_responses(rows, n_options=5)
    acc = _per_participant(rows, "correct")
    assert rep.below_chance_p == pytest.approx(stats.ttest_1samp(acc, 0.2, alternative="less").pvalue)
    assert rep.below_chance_p < 1e-6 and not rep.accuracy.equivalent
    assert rep.h1_verdict.startswith("rejected: accuracy below chance")
    assert "| accuracy < chance (one-sided, at alpha/2) |" in rep.markdown()
    # 200 participants at 0.25: within 0.2 +/- 0.089, and above 0.2 beyond doubt
    rows = _fixed_rates(rng.choice([0.2, 0.25, 0.3], size=200))
    rep = analyze_responses(rows, n_options=5)
    assert rep.accuracy.equivalent and rep.above_chance_p < 1e-6
    assert rep.h1_verdict == "supported within +/-delta of chance, but detectably above chance"
    rep = analyze_responses(_fixed_rates(rng.choice([0.1, 0.15, 0.2], size=200)), n_options=5)
    assert rep.h1_verdict == "supported within +/-delta of chance, but detectably below chance"


def test_a_population_at_chance_is_called_different_in_alpha_of_the_studies():
    """With a below-chance test beside the above-chance one at alpha each, 9.7% of null studies had been 'different'."""
    rng = np.random.default_rng(11)
    different = 0
    n_studies = 1500
    for _ in range(n_studies):
        rows = _population(rng, 10, 20, 0.0, lambda r, c: 3)
        verdict = analyze_responses(rows, n_options=5, alpha=0.05).h1_verdict
        different += verdict.startswith("rejected") or "detectably" in verdict
    rate = different / n_studies
    assert 0.035 < rate < 0.068, rate  # 0.05 +- 2.5 binomial sd (0.0056)


def test_several_models_are_tested_one_by_one():
    """H1 had pooled the thesis's model with the fallback; each model now has its own per-participant TOST."""
    rng = np.random.default_rng(8)
    rows = _population(rng, 40, 20, 0.0, lambda r, c: 3)
    for r in rows:  # even pages: a model nobody detects; odd pages: one everybody detects
        r["model"] = "hidden" if r["position"] % 2 == 0 else "obvious"
        if r["model"] == "obvious":
            r["correct"] = 1
    rep = analyze_responses(rows, n_options=5)
    h1 = {row["model"]: row["h1"] for row in rep.per_model}
    assert h1["obvious"]["verdict"].startswith("rejected") and h1["obvious"]["pages"] == 10
    hidden = [r for r in rows if r["model"] == "hidden"]
    acc = _per_participant(hidden, "correct")
    d = np.sqrt(0.2 * 0.8 / 10)  # the default margin for 20 pages, scaled to the model's 10: its own default
    assert h1["hidden"]["delta"] == pytest.approx(d) and h1["hidden"]["n"] == 40
    assert h1["hidden"]["mean"] == pytest.approx(acc.mean())
    assert h1["hidden"]["p_upper"] == pytest.approx(stats.ttest_1samp(acc, 0.2 + d, alternative="less").pvalue)
    assert h1["hidden"]["p_lower"] == pytest.approx(stats.ttest_1samp(acc, 0.2 - d, alternative="greater").pvalue)
    assert any("pool the pages of every model" in n for n in rep.notes)
    # a margin given by the caller carries over, scaled the same way
    rep = analyze_responses(rows, n_options=5, delta=0.05)
    assert {row["model"]: row["h1"]["delta"] for row in rep.per_model}["hidden"] == pytest.approx(0.05 * np.sqrt(2))
    assert "H1 per participant" in rep.markdown()


def test_delta_must_be_a_margin_inside_the_unit_interval():
    rows = _population(np.random.default_rng(9), 5, 20, 0.0, lambda r, c: 3)
    for bad in (0.0, -0.1, 5.0, float("inf"), float("nan")):
        with pytest.raises(ValueError, match=r"delta must be a finite number in \(0, 0.8\)"):
            analyze_responses(rows, n_options=5, delta=bad)


def test_participants_who_never_answered_are_counted():
    rows = _population(np.random.default_rng(10), 4, 20, 0.0, lambda r, c: 3)
    rows = [r for r in rows if not (r["token"] == "p000" and r["position"] > 5)]
    rep = analyze_responses(rows, n_options=5, n_pages=20, n_joined=7)
    assert "7 participant(s) joined, 3 completed all 20 pages; left out: 1 with some answers, 3 with none" in rep.notes


def test_incomplete_participants_and_bad_input():
    rows = _population(np.random.default_rng(6), 4, 20, 0.0, lambda r, c: 3)
    rows = [r for r in rows if not (r["token"] == "p000" and r["position"] > 5)]
    rep = analyze_responses(rows, n_options=5, n_pages=20)
    assert rep.n_participants == 3 and "incomplete" in rep.notes[0]
    with pytest.raises(ValueError, match="no responses"):
        analyze_responses([], n_options=5)
    with pytest.raises(ValueError, match="n_options"):
        analyze_responses(rows, n_options=1)
    with pytest.raises(ValueError, match="two participants"):
        analyze_responses(rows[:20], n_options=5)


def test_machine_observer_finds_an_obvious_fake():
    def payload(duration, n=30):
        t = np.linspace(0, duration, n)
        return {"strokes": [np.column_stack([np.linspace(0, 1, n), np.sin(t), t]).tolist()], "duration": duration}

    rng = np.random.default_rng(7)
    stimuli = []
    for item in range(6):
        for slot in range(4):
            stimuli.append({"item": item, "slot": slot, "source": "human", "model": None, "payload": payload(1.0 + 0.1 * rng.random())})
        stimuli.append({"item": item, "slot": 4, "source": "synthetic", "model": "m", "payload": payload(5.0 + rng.random())})
    for method in ("kinematic", "auto"):
        res = machine_observer(stimuli, method=method)
        assert res["pages"] == 6 and res["accuracy"] == 1.0, method
        assert res["p_value"] == pytest.approx(0.2**6)  # exact binomial tail P(X >= 6)
    with pytest.raises(ValueError, match="method"):
        machine_observer(stimuli, method="oracle")


def _fill(db: StudioDB, n: int, behaviour: str, seed: int = 0) -> int:
    cfg = StudyConfig(characters=list("abcdefghkm"), seed=seed, models=["perturbation"])
    study_id = db.create_study(cfg.name, {**cfg.to_dict(), "resolved_models": ["perturbation"], "model_notes": {"perturbation": MODEL_NOTES["perturbation"]}}, build_stimuli(cfg))
    stimuli = db.stimuli(study_id)
    rng = np.random.default_rng(seed)
    for i in range(n):
        tok = f"participant-{i:04d}-xxxxxxxx"
        db.add_participant(tok, study_id, participant_plan(cfg, stimuli, rng))
        db.set_demographics(tok, {"age": 20 + i, "gender": "undisclosed", "handedness": "right", "robotics_experience": "none"})
        for pos, page in enumerate(db.participant(tok)["plan"]):
            if behaviour == "synthetic":
                choice, conf = page["slots"].index(page["synthetic_slot"]), 5
            else:
                choice, conf = int(rng.integers(5)), int(rng.integers(1, 4))
            assert db.record_answer(tok, pos, choice, conf)[0] == "stored"
    return study_id


def test_analyze_a_database_filled_by_scripted_participants(tmp_path, capsys, uji_v1_dir):
    db = StudioDB(tmp_path / "synthetic.sqlite")
    _fill(db, 5, "synthetic")
    rep = analyze_db(db)
    assert rep.accuracy.mean == 1.0 and rep.h1_verdict.startswith("rejected")
    assert rep.demographics["age_mean"] == pytest.approx(np.mean(np.arange(20, 25)))
    db2 = StudioDB(tmp_path / "chance.sqlite")
    _fill(db2, 24, "chance", seed=1)
    rep2 = analyze_db(db2, machine=True)
    acc = _per_participant(db2.responses(), "correct")
    assert rep2.accuracy.mean == pytest.approx(acc.mean())
    assert rep2.accuracy.p_upper == pytest.approx(stats.ttest_1samp(acc, 0.2 + np.sqrt(0.016), alternative="less").pvalue)
    assert rep2.machine is not None and rep2.machine["pages"] == 10
    png = figure_png(rep2, path=tmp_path / "fig.png")
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "fig.png").stat().st_size == len(png)
    # the CLI
    assert main(["study", "analyze", str(tmp_path / "chance.sqlite"), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "H1 accuracy vs chance" in out and "machine observer" in out and "perturbation" in out
    assert (tmp_path / "out" / "fig4_17.png").is_file() and (tmp_path / "out" / "study.json").is_file()
    assert main(["study", "analyze", str(tmp_path / "missing.sqlite")]) == 2
    assert "no studio database" in capsys.readouterr().err
    assert main(["study", "analyze", str(tmp_path / "chance.sqlite"), "--study", "99"]) == 2


def test_a_file_that_is_no_studio_database_is_refused_and_left_alone(tmp_path, capsys):
    import sqlite3

    corrupt = tmp_path / "corrupt.sqlite"
    corrupt.write_bytes(b"not a database at all")
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE notes (body TEXT)")
    con.commit()
    con.close()
    before = {p: p.read_bytes() for p in (corrupt, other)}
    with pytest.raises(ValueError, match="is not an SQLite database"):
        StudioDB(corrupt)
    with pytest.raises(ValueError, match=r"of something else \(tables \['notes'\]\)"):
        StudioDB(other)
    assert main(["study", "analyze", str(corrupt)]) == 2
    assert "is not an SQLite database" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in (corrupt, other)} == before  # no WAL switch, no studio tables
    assert sorted(q.name for q in tmp_path.iterdir()) == ["corrupt.sqlite", "other.sqlite"]


def test_analyze_leaves_the_database_file_as_it_was(tmp_path, capsys, uji_v1_dir):
    import hashlib
    import sqlite3

    db = StudioDB(tmp_path / "chance.sqlite")
    _fill(db, 6, "chance", seed=2)
    db.close()
    path = tmp_path / "chance.sqlite"
    con = sqlite3.connect(path)
    con.execute("PRAGMA journal_mode = DELETE")  # a copy a researcher made, say; the studio writes WAL
    con.close()
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    assert main(["study", "analyze", str(path), "--out", str(tmp_path / "out")]) == 0
    capsys.readouterr()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chance.sqlite", "out"]  # no -wal / -shm / -journal
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["fig4_17.png", "study.json", "study.md"]


def test_descriptive_numbers_equal_a_hand_tally():
    """Per-participant, per-character and per-model means and sample sds, counted by hand from the rows."""
    import statistics

    rng = np.random.default_rng(12)
    rows = []
    for i in range(5):
        for k in range(6):
            rows.append({"token": f"t{i}", "position": k, "item": k, "character": "xyz"[k % 3],
                         "model": "AB"[k % 2], "correct": int(rng.random() < 0.3 + 0.1 * i),
                         "confidence": int(rng.integers(1, 6))})
    rows[0]["correct"], rows[1]["correct"] = 1, 0  # t0 has a correct answer and a miss whatever the draw
    demo = {f"t{i}": {"age": a, "gender": g} for i, (a, g) in enumerate([(21, "f"), (34, "m"), (29, "f"), (40, "x"), (25, "f")])}
    rep = analyze_responses(rows, n_options=5, demographics=demo)

    def by(key):
        out = {}
        for r in rows:
            out.setdefault(r[key], []).append(r)
        return out

    conf_i = [statistics.mean(r["confidence"] for r in rs) for _, rs in sorted(by("token").items())]
    assert rep.confidence_mean == pytest.approx(statistics.mean(conf_i))
    assert rep.confidence_sd == pytest.approx(statistics.stdev(conf_i))
    on_correct = [statistics.mean(r["confidence"] for r in rs if r["correct"])
                  for _, rs in sorted(by("token").items()) if any(r["correct"] for r in rs)]
    assert rep.confidence_correct_mean == pytest.approx(statistics.mean(on_correct))
    assert rep.confidence_correct_sd == pytest.approx(statistics.stdev(on_correct))
    chars = []
    for c, rs in by("character").items():
        chars.append({"character": c, "n": len(rs), "accuracy": statistics.mean(r["correct"] for r in rs),
                      "confidence": statistics.mean(r["confidence"] for r in rs),
                      "confidence_sd": statistics.stdev(r["confidence"] for r in rs)})
    chars.sort(key=lambda d: (-d["accuracy"], d["character"]))  # by accuracy, best first
    assert [d["character"] for d in rep.per_character] == [d["character"] for d in chars]
    for got, want in zip(rep.per_character, chars):
        assert got == {k: pytest.approx(v) if isinstance(v, float) else v for k, v in want.items()}
    for row in rep.per_model:
        rs = by("model")[row["model"]]
        assert row["n"] == len(rs) == 15
        assert row["accuracy"] == pytest.approx(statistics.mean(r["correct"] for r in rs))
        assert row["confidence"] == pytest.approx(statistics.mean(r["confidence"] for r in rs))
    ages = [21, 34, 29, 40, 25]
    assert rep.demographics["age_mean"] == pytest.approx(statistics.mean(ages))
    assert rep.demographics["age_sd"] == pytest.approx(statistics.stdev(ages))
    assert rep.demographics["age_range"] == [21.0, 40.0] and rep.demographics["gender"] == {"f": 3, "m": 1, "x": 1}


def test_zero_variance_t_tests_take_the_limit_of_small_variance():
    """All answers equal: the p-value of a sample with a tiny spread around that value (scipy)."""
    from iocgym.studio.analysis import ttest_1samp as exact

    tiny = 0.2 + 1e-9 * np.array([-1.0, 1.0, -1.0, 1.0, 0.0])
    for popmean in (0.1, 0.2, 0.3):
        for alternative in ("greater", "less", "two-sided"):
            t, p = exact(np.full(5, 0.2), popmean, alternative)
            ref = stats.ttest_1samp(tiny, popmean, alternative=alternative).pvalue
            assert p == pytest.approx(ref, abs=1e-6), (popmean, alternative)
