"""Tests of the handwriting-synthesis benchmark: its statistics and one small quick run."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

from iocgym.benchmarks import get_benchmark
from iocgym.benchmarks.common import BenchmarkConfig
from iocgym.benchmarks.common import wilson_interval
from iocgym.benchmarks.handwriting_synthesis import recognition_class, two_sample_test, writer_bootstrap_interval

UJI = Path(os.environ.get("IOCGYM_DATA", "/work/shared/datasets")) / "uji" / "v1"


def test_wilson_interval_known_values():
    # reference values of the Wilson score interval (z = 1.96)
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.2775, abs=1e-4)


def test_recognition_classes():
    assert recognition_class("A") == recognition_class("a") == "a"
    assert recognition_class("0") == recognition_class("O") == "o"
    assert recognition_class("3") == "3"


def test_two_sample_test_is_at_chance_on_one_distribution_and_detects_a_shift():
    rng = np.random.default_rng(0)
    labs = np.repeat(["a", "b"], 150)
    X0, X1 = rng.standard_normal((300, 5)), rng.standard_normal((300, 5))
    _, correct, _, _ = two_sample_test(X0, X1, labs, labs, seed=0)
    assert abs(correct.mean() - 0.5) < 0.08
    _, correct, _, _ = two_sample_test(X0, X1 + 1.5, labs, labs, seed=0)
    assert correct.mean() > 0.85


def test_writer_grouped_folds_do_not_learn_the_test_writers_style():
    # real: 4 writers, each with its own style offset; "generated": 8 other writers of the same
    # population (the human control). Folds over characters learn each test writer's style from
    # their other characters; folds by writer cannot, and sit at chance.
    rng = np.random.default_rng(1)
    styles = rng.normal(0.0, 2.0, (12, 4))
    writer = np.repeat(np.arange(4), 60)
    X_real = styles[writer] + 0.3 * rng.standard_normal((240, 4))
    source = 4 + rng.integers(0, 8, 240)  # the writer a copied character comes from (the human control)
    X_gen = styles[source] + 0.3 * rng.standard_normal((240, 4))
    labs = np.array(["a", "b"] * 120)
    _, by_char, _, _ = two_sample_test(X_real, X_gen, labs, labs, seed=0)
    y, by_writer, _, fold = two_sample_test(X_real, X_gen, labs, labs, seed=0, groups_real=writer.astype(str),
                                            groups_gen=source.astype(str))
    assert by_char.mean() > 0.75 and abs(by_writer.mean() - 0.5) < 0.15
    assert len(set(fold)) == 4 and all(len(set(fold[:240][writer == w])) == 1 for w in range(4))


def test_writer_bootstrap_interval():
    rng = np.random.default_rng(2)
    # independent characters (one group each): close to the binomial interval
    correct = rng.random(2000) < 0.7
    y = np.r_[np.zeros(1000, int), np.ones(1000, int)]
    lo, hi = writer_bootstrap_interval(correct, y, np.arange(2000).astype(str), seed=0)
    half = 1.959964 * np.sqrt(correct.mean() * (1 - correct.mean()) / 2000)
    assert lo == pytest.approx(correct.mean() - half, abs=0.006) and hi == pytest.approx(correct.mean() + half, abs=0.006)
    # 4 writers, two read perfectly and two not at all: the binomial interval is narrow, the
    # writer bootstrap is not (its draws of 4 writers range over 0/4 to 4/4)
    correct = np.repeat([True, True, False, False], 100)
    y = np.zeros(400, int)
    groups = np.repeat(list("abcd"), 100)
    lo, hi = writer_bootstrap_interval(correct, y, groups, seed=0)
    wlo, whi = wilson_interval(200, 400)
    assert lo <= 0.25 and hi >= 0.75 and whi - wlo < 0.11


@pytest.mark.skipif(not UJI.is_dir(), reason="UJI v1 not available")
def test_quick_run(tmp_path, monkeypatch):
    monkeypatch.setenv("IOCGYM_DATA", str(UJI.parent.parent))
    bench = get_benchmark("handwriting-synthesis")
    cfg = BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False,
                          options={"labels": "a,s,t", "snr_strokes": 10, "agent.n_points": 25})
    res = bench.run(cfg)
    names = [r["generator"] for r in res.rows]
    assert names[0].startswith("human") and names[1].startswith("naive") and names[2] == "lognormal-handwriting"
    naive = res.rows[1]
    assert naive["two-sample accuracy"] > 0.8  # the naive generator is clearly detected
    for r in res.rows:
        assert 0.0 <= r["95% CI low"] <= r["two-sample accuracy"] <= r["95% CI high"] <= 1.0
    for f in ("table.md", "table.csv", "samples.png", "deformities.png", "heatmaps.png", "writing.gif", "snr.csv", "per_character.csv"):
        assert (tmp_path / f).is_file(), f
    with open(tmp_path / "per_character.csv") as fh:
        assert {row["label"] for row in csv.DictReader(fh)} == {"a", "s", "t"}
    with pytest.raises(ValueError, match="unknown handwriting-synthesis option"):
        bench.run(BenchmarkConfig(out=tmp_path, quick=True, options={"bogus": 1}))


def test_label_shares_need_combine_to_be_split():
    """With --jobs N the labels are fitted in N interleaved shares joined by combine(); a plug-in
    synthesizer without combine() had been fitted on the first share only."""
    from iocgym.agents.lognormal_handwriting import LognormalHandwritingModel
    from iocgym.benchmarks.handwriting_synthesis import label_shares

    labels = list("abcde")
    assert label_shares(LognormalHandwritingModel(), labels, 2) == [["a", "c", "e"], ["b", "d"]]
    assert label_shares(LognormalHandwritingModel(), labels, 9) == [[l] for l in labels]
    assert label_shares(object(), labels, 2) == [labels]
