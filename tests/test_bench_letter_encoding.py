"""Tests of the letter-encoding benchmark (thesis 3.6.1): the quick run and its metrics."""

import csv

import numpy as np
import pytest

from iocgym.benchmarks import get_benchmark
from iocgym.benchmarks.common import BenchmarkConfig
from iocgym.benchmarks.letter_encoding import axis_alignment


def test_axis_alignment_against_constructed_ellipses():
    t = np.linspace(0, 1, 60)
    mean = np.stack([np.cos(np.pi * t), np.sin(np.pi * t)], axis=1)
    demos = mean[None] + np.zeros((3, 1, 1))
    tangent = np.stack([-np.sin(np.pi * t), np.cos(np.pi * t)], axis=1)
    for deg, expect_angle, expect_normal in [(0.0, 0.0, 0.0), (30.0, 30.0, 0.0), (90.0, 0.0, 1.0), (70.0, 20.0, 1.0)]:
        a = np.arctan2(tangent[:, 1], tangent[:, 0]) + np.radians(deg)
        major = np.stack([np.cos(a), np.sin(a)], axis=1)
        minor = np.stack([-major[:, 1], major[:, 0]], axis=1)
        cov = 4.0 * major[:, :, None] * major[:, None] + 1.0 * minor[:, :, None] * minor[:, None]
        angle, normal_frac = axis_alignment(mean, cov, demos)
        assert angle == pytest.approx(expect_angle, abs=0.5)
        assert normal_frac == pytest.approx(expect_normal)


def test_quick_run(tmp_path):
    module = get_benchmark("letter-encoding")
    result = module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False))
    with open(tmp_path / "table.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 * len(module.DEFAULT_AGENTS)
    for name in ("fig3_8_reference_evolution.png", "fig3_9_precision_ellipses.png", "convergence.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    structured = [r for r in result.rows if r["method"] == "structured-cost-ioc"]
    for r in structured:
        assert np.isfinite(r["nll_heldout"]) and r["gains_stable"] == "yes"
        assert r["ref_rmse_mm"] < 5.0  # LASA letters span ~45 mm
        assert r["axis_angle_deg"] < 15.0
    for r in result.rows:
        assert np.isfinite(r["nll_heldout"]) and np.isfinite(r["nll_train"])


def test_bad_options(tmp_path):
    module = get_benchmark("letter-encoding")
    with pytest.raises(ValueError, match="unknown letter-encoding option"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"letter": "G"}))
    with pytest.raises(ValueError, match="unknown LASA letter"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"letters": "Q"}))
    with pytest.raises(ValueError, match="folds"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"folds": 9}))


class _PerStepGaussian:
    """A TrajectoryLearner: per-step mean and variance of the demonstrations (independent truth of
    the held-out NLL: the sum over steps of 2-D normal log-densities)."""

    def fit(self, X):
        self.reference_ = X.mean(axis=0)
        self.var_ = X.var(axis=0) + 1.0
        return self

    def sample(self, n, rng=None):
        rng = np.random.default_rng(rng)
        return self.reference_ + np.sqrt(self.var_) * rng.normal(size=(n, *self.reference_.shape))

    def log_likelihood(self, X):
        from scipy.stats import norm

        return norm.logpdf(X, self.reference_, np.sqrt(self.var_)).sum(axis=(1, 2))


class _ShortReference(_PerStepGaussian):
    def fit(self, X):
        super().fit(X)
        self.reference_ = self.reference_[1:]
        return self


class _PerStepLikelihood(_PerStepGaussian):
    def log_likelihood(self, X):
        return super().log_likelihood(X)[:, None].repeat(X.shape[1], axis=1)  # (n, T): not one per trajectory


def test_failing_agents_are_reported_and_the_others_scored(tmp_path, temp_agent):
    from iocgym.datasets import load_lasa

    agents = {"t-gauss": _PerStepGaussian, "t-short": _ShortReference, "t-per-step": _PerStepLikelihood}
    for name, cls in agents.items():
        temp_agent(name, cls, "TrajectoryLearner")
    result = get_benchmark("letter-encoding").run(BenchmarkConfig(
        out=tmp_path, quick=True, progress=False, agents=list(agents), options={"letters": "G", "folds": 2}))
    assert [r["method"] for r in result.rows] == ["t-gauss"]
    assert sorted(result.failed) == [
        "t-per-step on GShape: ValueError: log_likelihood of 1 trajectories returned shape (1, 50), expected (1,): one "
        "total log-likelihood per trajectory",
        "t-short on GShape: ValueError: reference_ has shape (49, 2), expected (50, 2) for demonstrations of shape "
        "(7, 50, 2) (N, T, d)"]
    X = load_lasa("GShape", align_end=True).resample(50).states
    held = [-_PerStepGaussian().fit(np.delete(X, f, axis=0)).log_likelihood(X[f:f + 1])[0] / 50 for f in range(2)]
    assert result.rows[0]["nll_heldout"] == pytest.approx(np.mean(held), rel=1e-12)


def test_letters_are_stripped_and_not_repeated(tmp_path):
    module = get_benchmark("letter-encoding")
    assert module.run(BenchmarkConfig(out=tmp_path, dry_run=True, options={"letters": "G, N"})) is None
    with pytest.raises(ValueError, match="letters repeats GShape"):
        module.run(BenchmarkConfig(out=tmp_path, dry_run=True, options={"letters": "G,GShape"}))


class _InflatedGaussian(_PerStepGaussian):
    """Per-step Gaussian with variance + ``extra`` (mm^2): a hyperparameter for agent.extra."""

    def __init__(self, extra=1.0):
        self.extra = extra

    def fit(self, X):
        super().fit(X)
        self.var_ = self.var_ - 1.0 + self.extra
        return self


def test_agent_options_set_the_agents_keywords(tmp_path, temp_agent):
    from scipy.stats import norm

    from iocgym.datasets import load_lasa

    temp_agent("t-inflated", _InflatedGaussian, "TrajectoryLearner")
    module = get_benchmark("letter-encoding")
    with pytest.raises(ValueError, match="got an unexpected keyword argument 'bogus'"):
        module.run(BenchmarkConfig(out=tmp_path, dry_run=True, agents=["t-inflated"], options={"agent.bogus": 1}))
    result = module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, agents=["t-inflated"],
                                        options={"letters": "G", "folds": 1, "agent.extra": 25.0}))
    X = load_lasa("GShape", align_end=True).resample(50).states
    train, test = X[1:], X[:1]
    sd = np.sqrt(train.var(axis=0) + 25.0)
    expected = -norm.logpdf(test, train.mean(axis=0), sd).sum() / 50  # held-out NLL per step, by hand
    assert result.rows[0]["nll_heldout"] == pytest.approx(expected, rel=1e-12)
