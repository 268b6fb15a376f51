"""Tests of the handwriting-synthesis benchmark: its statistics and one small quick run."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

from iocgym.benchmarks import get_benchmark
from iocgym.benchmarks.common import BenchmarkConfig
from iocgym.benchmarks.handwriting_synthesis import recognition_class, two_sample_test, wilson_interval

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
    _, correct, _ = two_sample_test(X0, X1, labs, labs, seed=0)
    assert abs(correct.mean() - 0.5) < 0.08
    _, correct, _ = two_sample_test(X0, X1 + 1.5, labs, labs, seed=0)
    assert correct.mean() > 0.85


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
