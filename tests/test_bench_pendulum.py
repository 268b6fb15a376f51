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
