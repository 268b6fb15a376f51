"""The pendulum benchmark (iocgym bench pendulum) end to end on a tiny size, with oracle agents."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from iocgym.agents import registry
from iocgym.benchmarks import get_benchmark
from iocgym.benchmarks.common import BenchmarkConfig
from iocgym.benchmarks.pendulum import fit_error, trajectory_error
from iocgym.core.pendulum import PendulumModel


class OracleCost:
    """A CostLearner that returns the true state cost (eq. 4.17)."""

    def fit(self, transitions, passive=None, trajectories=None):
        assert trajectories is not None and trajectories.ndim == 3
        return self

    def cost(self, X):
        return PendulumModel().state_cost(X)


class OracleCostToGo:
    """A CostToGoLearner returning an affine image 3 V* + 7 of the true cost-to-go."""

    def fit(self, transitions, passive=None):
        from iocgym.datasets.pendulum import solve_pendulum

        self.expert_ = solve_pendulum(n_angle=51, n_velocity=51)
        return self

    def cost_to_go(self, X):
        return 3.0 * self.expert_.cost_to_go(X) + 7.0


def test_fit_error_against_brute_force():
    rng = np.random.default_rng(0)
    v_star = rng.random(300)
    v_hat = 2.0 * v_star + 0.3 * rng.normal(size=300) - 1.0
    err, a, b = fit_error(v_hat, v_star)
    best = np.inf
    for aa in np.linspace(0.0, 1.0, 2001):
        r = v_star - aa * v_hat
        best = min(best, np.mean(np.abs(r - np.median(r))))
    assert err == pytest.approx(best, rel=1e-3)
    assert np.mean(np.abs(a * v_hat + b - v_star)) == pytest.approx(err, rel=1e-6)
    assert fit_error(-v_star, v_star)[0] == pytest.approx(np.mean(np.abs(v_star - np.median(v_star))), rel=1e-6)
    assert np.isnan(fit_error(np.full(300, np.nan), v_star)[0])


def test_trajectory_error_wraps_angles():
    a = np.zeros((1, 3, 2))
    b = np.zeros((1, 3, 2))
    a[0, :, 0] = 0.1
    b[0, :, 0] = 2 * np.pi - 0.1
    assert trajectory_error(a, b) == pytest.approx(0.2)


def test_benchmark_tiny_run(tmp_path, saved_figures):
    registry.register("oracle-cost", OracleCost, protocols=("CostLearner",), overwrite=True, source="tests")
    registry.register("oracle-ctg", OracleCostToGo, protocols=("CostToGoLearner",), overwrite=True, source="tests")
    try:
        module = get_benchmark("pendulum")
        assert "CostToGoLearner" in module.PROTOCOL and "CostLearner" in module.PROTOCOL
        config = BenchmarkConfig(
            out=tmp_path, quick=True, seed=0, agents=["oracle-cost", "oracle-ctg", "ensemble-ioc", "svr"], progress=False,
            options={"n_demos": 24, "n_train": 16, "n_fit": 6, "n_test_traj": 3, "n_steps": 40,
                     "ensemble_sizes": [2, 50]},
        )
        result = module.run(config)
    finally:
        registry._REGISTRY.pop("oracle-cost", None)
        registry._REGISTRY.pop("oracle-ctg", None)
    rows = {(r["agent"], r["M"]): r for r in result.rows}
    # the oracles recover V* exactly (same value iteration; V* is invariant to 3 V* + 7)
    assert rows[("oracle-cost", "")]["ctg_error"] < 1e-4
    assert rows[("oracle-cost", "")]["spearman"] > 0.9999
    assert rows[("oracle-cost", "")]["vi_s"] > 0
    assert rows[("oracle-ctg", "")]["ctg_error"] < 1e-6
    assert rows[("oracle-ctg", "")]["traj_via"] == "greedy"
    for key in [("ensemble-ioc", 2), ("ensemble-ioc", 50)]:
        r = rows[key]
        assert 0 < r["ctg_rel"] < 1.2 and np.isfinite(r["traj_error"]) and r["traj_via"] == "own"
    assert rows[("ensemble-ioc", 50)]["train_ratio"] == pytest.approx(1.0)
    assert np.isnan(rows[("svr", "")]["ctg_error"]) and np.isfinite(rows[("svr", "")]["traj_error"])
    assert rows[("demonstrations", "")]["true_cost"] > 0
    for name in ("table.md", "table.csv", "fig4_8_ensemble_sizes.png", "fig4_9_agents.png", "fig4_12_trajectories.png"):
        assert (tmp_path / name).is_file()
    panels = saved_figures["fig4_12_trajectories.png"]["axis_labels"]
    assert len(panels) == 1 + 4  # the demonstrations + one panel per agent with a trajectory
    assert set(panels) == {("angle x (rad)", "velocity (rad/s)")}
    with open(tmp_path / "table.csv") as fh:
        header = next(csv.reader(fh))
    for col in ("agent", "M", "ctg_error", "spearman", "train_s", "vi_s", "traj_error", "true_cost", "train_ratio"):
        assert col in header


def test_bad_options(tmp_path):
    module = get_benchmark("pendulum")
    with pytest.raises(ValueError, match="unknown pendulum option"):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"bogus": 1}))
    with pytest.raises(ValueError):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options={"n_fit": 100}))
    with pytest.raises(ValueError):
        module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, agents=["sb3-ppo"]))


class _ConstantCtg:
    """A CostToGoLearner whose cost-to-go is 1 + |x|^2 (a smooth, finite stand-in)."""

    def fit(self, transitions, passive=None):
        return self

    def cost_to_go(self, X):
        return 1.0 + np.sum(np.asarray(X) ** 2, axis=-1)


class _RaisingFit(_ConstantCtg):
    def fit(self, transitions, passive=None):
        raise RuntimeError("my fit blew up")


class _NaNCtg(_ConstantCtg):
    def cost_to_go(self, X):
        return np.full(len(X), np.nan)


class _PlainCostLearner:
    """A CostLearner written to the protocol's fit((X, Y), passive=None): no trajectories keyword."""

    def fit(self, transitions, passive=None):
        return self

    def cost(self, X):
        return PendulumModel().state_cost(X)


class _TransposedPredictor(_ConstantCtg):
    """A TrajectoryPredictor returning (n_steps + 1, n, 2) instead of (n, n_steps + 1, 2)."""

    def predict_trajectory(self, x0, n_steps):
        return np.repeat(np.asarray(x0)[None], n_steps + 1, axis=0)


_TINY = {"n_demos": 24, "n_train": 16, "n_fit": 6, "n_test_traj": 3, "n_steps": 40, "test_grid": 11,
         "vi_angle": 21, "vi_velocity": 21}


def test_failing_agents_are_reported_and_the_others_kept(tmp_path, temp_agent):
    """A raising fit and a wrong predict_trajectory shape are failures (result.failed, exit 1 in
    the CLI); a NaN cost-to-go is no failure but gets no greedy rollout; a CostLearner without the
    trajectories keyword runs."""
    agents = {"t-ok": (_ConstantCtg, ("CostToGoLearner",)), "t-raise": (_RaisingFit, ("CostToGoLearner",)),
              "t-nan": (_NaNCtg, ("CostToGoLearner",)), "t-plain-cost": (_PlainCostLearner, ("CostLearner",)),
              "t-transposed": (_TransposedPredictor, ("TrajectoryPredictor",))}
    for name, (cls, protocols) in agents.items():
        temp_agent(name, cls, *protocols)
    config = BenchmarkConfig(out=tmp_path, quick=True, agents=list(agents), progress=False, options=_TINY)
    result = get_benchmark("pendulum").run(config)
    rows = {r["agent"]: r for r in result.rows}
    assert sorted(f.split(":")[0] for f in result.failed) == ["t-raise", "t-transposed"]
    assert rows["t-raise"]["traj_via"] == "failed" and rows["t-transposed"]["traj_via"] == "failed"
    assert any("expected (n, n_steps + 1, d) = (3, 41, 2)" in f for f in result.failed)
    assert np.isfinite(rows["t-ok"]["traj_greedy"]) and np.isfinite(rows["t-plain-cost"]["ctg_error"])
    assert np.isnan(rows["t-nan"]["traj_greedy"]) and np.isnan(rows["t-nan"]["traj_error"])
    assert np.isnan(rows["t-nan"]["true_cost"])
    assert any(n.startswith("t-nan: cost_to_go is NaN") for n in result.notes)


def test_cli_exits_1_when_an_agent_failed(tmp_path, capsys, temp_agent):
    from iocgym import cli

    temp_agent("t-raise", _RaisingFit, "CostToGoLearner")
    args = ["bench", "pendulum", "--quick", "--quiet", "--agents", "t-raise", "--out", str(tmp_path)]
    args += [a for k, v in _TINY.items() for a in ("--set", f"{k}={v}")]
    rc = cli.main(args)
    err = capsys.readouterr().err
    assert rc == 1 and "1 agent run(s) of pendulum failed" in err and "my fit blew up" in err
    assert (tmp_path / "table.md").is_file()


def test_ensemble_sizes_may_not_repeat():
    config = BenchmarkConfig(out="unused", dry_run=True, options={"ensemble_sizes": "5,5"})
    with pytest.raises(ValueError, match="ensemble_sizes repeats 5"):
        get_benchmark("pendulum").run(config)


class _ScaledCtg(_ConstantCtg):
    """cost_to_go = scale * (1 + |x|^2): a hyperparameter the run can set with agent.scale."""

    def __init__(self, scale=1.0):
        self.scale = scale

    def cost_to_go(self, X):
        return self.scale * super().cost_to_go(X)


def test_agent_options_reach_every_agent_and_unknown_keywords_are_refused(tmp_path, monkeypatch, temp_agent):
    import iocgym.agents

    temp_agent("t-scaled", _ScaledCtg, "CostToGoLearner")
    module = get_benchmark("pendulum")
    with pytest.raises(ValueError, match="cannot make agent 't-scaled': got an unexpected keyword argument 'gain'"):
        module.run(BenchmarkConfig(out=tmp_path, dry_run=True, agents=["t-scaled"], options={"agent.gain": 2}))
    with pytest.raises(ValueError, match="n_estimators must be a positive integer, got 'abc'"):
        module.run(BenchmarkConfig(out=tmp_path, dry_run=True, agents=["ensemble-ioc"],
                                   options={"agent.n_estimators": "abc"}))
    made = []
    real_make = registry.make

    def spy(name, quick=False, **kwargs):
        made.append((name, kwargs.get("scale"), kwargs.get("n_estimators")))
        return real_make(name, quick=quick, **kwargs)

    monkeypatch.setattr(iocgym.agents, "make", spy)
    result = module.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, agents=["t-scaled"],
                                        options={**_TINY, "agent.scale": 3.0}))
    monkeypatch.undo()
    assert ("t-scaled", 3.0, None) in made and not result.failed  # the run made the agent with scale=3
    with pytest.raises(ValueError, match=r"unknown pendulum option\(s\) \['bogus'\]; allowed: .* and agent.KEY"):
        module.run(BenchmarkConfig(out=tmp_path, dry_run=True, options={"bogus": 1}))


def test_reserved_agent_keywords_and_sklearn_plugins(temp_agent):
    """agent.quick / agent.name are refused in one line (they had been a TypeError); a plug-in
    built on sklearn's BaseEstimator (as docs/plugins.md suggests) takes agent.KEY without its
    unrelated _validate_params being called."""
    from sklearn.base import BaseEstimator

    class Sk(BaseEstimator, _ConstantCtg):
        def __init__(self, bandwidth=0.3):
            self.bandwidth = bandwidth

    module = get_benchmark("pendulum")
    for key in ("quick", "name"):
        with pytest.raises(ValueError, match=f"agent.{key} is not an agent keyword the run can set"):
            module.run(BenchmarkConfig(out="unused", dry_run=True, options={f"agent.{key}": 1}))
    temp_agent("t-sk", Sk, "CostToGoLearner")
    assert module.run(BenchmarkConfig(out="unused", dry_run=True, agents=["t-sk"],
                                      options={"agent.bandwidth": 0.1})) is None


def test_a_failed_agent_leaves_no_half_scored_row_and_its_traceback_reaches_the_sweep(tmp_path, temp_agent):
    from iocgym.benchmarks import parallel

    temp_agent("t-transposed", _TransposedPredictor, "TrajectoryPredictor")
    result = get_benchmark("pendulum").run(BenchmarkConfig(out=tmp_path / "b", quick=True, progress=False,
                                                           agents=["t-transposed"], options=_TINY))
    row = next(r for r in result.rows if r["agent"] == "t-transposed")
    assert row["traj_via"] == "failed" and np.isnan(row["traj_greedy"]) and np.isnan(row["ctg_error"])
    assert len(result.tracebacks) == 1 and "predict_trajectory" in result.tracebacks[0]
    with pytest.raises(parallel.SweepCellsFailed):
        parallel.run_sweep("pendulum", ["t-transposed"], [0], quick=True, options=_TINY, out=tmp_path / "s",
                           progress_bar=False, echo=False)
    error = (tmp_path / "s" / "cells" / "t-transposed_seed0_default" / "error.txt").read_text()
    assert "Traceback" in error and "expected (n, n_steps + 1, d)" in error  # the agent's own traceback
