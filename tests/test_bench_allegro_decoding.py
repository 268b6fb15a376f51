"""The allegro-decoding benchmark at its quick size: encode 'e', decode into finger motion, write it."""

import csv

import numpy as np
import pytest

from iocgym.benchmarks.allegro_decoding import _iters_to_within, decoding_costs, run, uji_letter_demos
from iocgym.benchmarks.common import BenchmarkConfig


def test_uji_demos_are_aligned_at_the_pen_start(uji_v1_dir):
    demos = uji_letter_demos("e", scale=0.02, horizon=40)
    assert demos.shape[1:] == (40, 2) and demos.shape[0] >= 15
    np.testing.assert_array_equal(demos[:, 0], 0.0)
    extent = np.ptp(demos, axis=1).max(axis=1)
    np.testing.assert_allclose(extent, 0.02, rtol=0.1)  # each larger side is the scale (less the smoothing)


def test_decoding_residuals_square_to_the_decoding_cost():
    """The Gauss-Newton metric's residuals: sum r^2 = task cost + joint cost (eq. 3.6 cost written as
    1/2 delta^T Lambda delta, the height term, the limit and acceleration penalties), with joints
    inside and outside their limits; kappa is relative to the start tip in x-y only."""
    from types import SimpleNamespace

    rng = np.random.default_rng(3)
    T = 6
    A = rng.normal(size=(T, 2, 2))
    precisions = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(2)
    reference = rng.normal(size=(T, 2))

    def trajectory_cost(X):
        d = X - reference
        return 0.5 * np.einsum("ntd,tde,nte->n", d, precisions, d)

    model = SimpleNamespace(reference_=reference, precisions_=precisions, trajectory_cost=trajectory_cost)
    lo, hi = -np.ones(12), np.ones(12)
    tip0 = np.array([0.1, -0.2, 0.3])
    kappa, task_cost, joint_cost, residuals = decoding_costs(lambda Y: Y[..., :3], model, tip0, lo, hi, 0.002)
    Y = rng.uniform(-1.5, 1.5, (4, T, 12))  # some joints beyond their limits
    X = kappa(Y)
    np.testing.assert_allclose(X[..., :2], Y[..., :2] - tip0[:2])
    np.testing.assert_allclose(X[..., 2], Y[..., 2])  # height stays absolute
    r = residuals(X, Y)
    np.testing.assert_allclose(np.sum(r**2, axis=1), task_cost(X) + joint_cost(Y), rtol=1e-10)
    # hand values of each term (weights of 3.6.2's decoding problem: 1/2 (0.5 mm)^-2 on the pen
    # height, 1e6 on the limits, 1e2 on the accelerations)
    from iocgym.envs.allegro_model import PEN_TIP_RADIUS

    z_press = PEN_TIP_RADIUS - 0.002
    on_ref = np.concatenate([reference[None], np.full((1, T, 1), z_press)], axis=2)
    assert task_cost(on_ref)[0] == pytest.approx(0.0, abs=1e-12)
    assert task_cost(on_ref + [0.0, 0.0, 0.0005])[0] == pytest.approx(0.5 * T)
    still = np.zeros((1, T, 12))
    assert joint_cost(still)[0] == 0.0
    past = still.copy()
    past[..., 4] = 1.1  # 0.1 rad beyond the upper limit at every step, no acceleration
    assert joint_cost(past)[0] == pytest.approx(1e6 * 0.01 * T)
    bump = still.copy()
    bump[0, 3, 7] = 0.2  # second differences 0.2, -0.4, 0.2
    assert joint_cost(bump)[0] == pytest.approx(1e2 * 6 * 0.2**2)


def test_iters_to_within_counts_the_last_excursion():
    curve = np.array([10.0, 5.0, 2.2, 2.0, 2.05, 2.0])
    assert _iters_to_within(curve, 0.05) == 3


def test_quick_run_decodes_and_writes(uji_v1_dir, tmp_path, saved_figures):
    result = run(BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False,
                                 options={"decode_iters": 60, "encode_iters": 20, "exec_steps": 80, "word_steps": 150,
                                          "decode_preconditioner": "gauss-newton", "decode_pre_refresh": 20}))
    row, pre, sub, seeds = result.rows[:4]
    words = result.rows[4:]
    assert [w["task"] for w in words] == ["KUKA + Allegro, board fixed", "KUKA + Allegro, board tilted"]
    assert all(w["contact_ratio"] > 0.8 for w in words)
    assert row["decode_iters"] == 60 and row["n_demos"] >= 15
    assert np.isfinite(row["final_cost"]) and row["final_cost"] > 0
    assert row["contact_ratio"] > 0.5  # the pen stays on the paper while writing
    assert row["exec_rmse_mm"] < 10.0
    # the opt-in preconditioned decoder: its own row, same start cost, metric rollouts counted
    assert pre["task"].endswith("(Gauss-Newton-preconditioned CEM)") and pre["decode_iters"] == 60
    assert np.isfinite(pre["final_cost"]) and pre["exec_rmse_mm"] < 10.0 and pre["contact_ratio"] > 0.5
    p_dim = 12 * 9  # tripod joints x nullspace RBF coordinates
    assert pre["precond_rollouts"] == 1 + 3 * (p_dim + 1)  # start cost + Jacobians at 0, 20, 40
    assert pre["iters_to_5pct_incl_precond"] > pre["iters_to_5pct"]
    # the subspace decoder (on by default): the stiff directions only, one Jacobian, never refreshed
    assert sub["task"].endswith("(Gauss-Newton subspace CEM)") and 0 < sub["search_dims"] < p_dim
    assert row["search_dims"] == pre["search_dims"] == p_dim
    assert sub["precond_rollouts"] == 1 + (p_dim + 1)
    assert np.isfinite(sub["final_cost"]) and sub["exec_rmse_mm"] < 10.0 and sub["contact_ratio"] > 0.5
    # quick size: the executed decode and one more decoder seed; the row holds their medians
    assert seeds["task"] == "Allegro hand, decoded: median of 2 decoder seeds"
    other = next(n for n in result.notes if n.startswith("decoder seeds"))
    costs = [float(x) for x in other.split("final_cost ")[1].split(";")[0].split(" / ")]
    assert len(costs) == 2 and costs[0] == pytest.approx(row["final_cost"], rel=1e-3) and costs[1] != costs[0]
    assert seeds["final_cost"] == pytest.approx(np.median(costs), rel=1e-3)
    with open(tmp_path / "table.csv") as fh:
        assert next(csv.DictReader(fh))["letter"].startswith("e")
    # a 60-iteration decode has no iteration 300: n/a, not the final cost under that name
    assert np.isnan(pre["cost_at_300"]) and np.isnan(sub["cost_at_300"])
    with open(tmp_path / "table.md") as fh:
        lines = fh.read().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    sub_line = next(ln for ln in lines if ln.startswith("| " + sub["task"] + " |"))
    assert [c.strip() for c in sub_line.strip("|").split("|")][header.index("cost_at_300")] == "n/a"
    # the convergence note names the iterations actually run
    convergence = next(n for n in result.notes if "least-squares reference optimum" in n)
    assert "60 iterations" in convergence and "1000" not in convergence
    # Fig. 3.12: one legend entry for the thin per-sample curves, singular for one other seed
    assert saved_figures["fig3_12_decoding_cost.png"]["legends"] == [
        "sample costs (plain Alg. 2, one curve each)", "proposal mean, 1 other decoder seed", "proposal mean (plain Alg. 2)",
        "best sample (Gauss-Newton-preconditioned)", "proposal mean (Gauss-Newton-preconditioned)",
        "best sample (Gauss-Newton subspace)", "proposal mean (Gauss-Newton subspace)"]
    assert saved_figures["allegro_e_trace.png"]["legends"][:4] == [
        "UJI v1 demonstrations", "learned reference", "decoded kappa(y), plain Alg. 2", "written (simulated), plain Alg. 2"]
    for name in ("fig3_12_decoding_cost.png", "fig3_13_joint_motion.png", "allegro_e_trace.png", "fig3_14_word.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_decoder_options_reach_the_optimizer(uji_v1_dir, tmp_path):
    # the decoder settings are benchmark options; a bad covariance type is refused by the optimizer
    with pytest.raises(ValueError, match="covariance_type"):
        run(BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False,
                            options={"decode_iters": 2, "encode_iters": 2, "decode_covariance": "banded"}))
    with pytest.raises(ValueError, match="decode_preconditioner"):
        run(BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False,
                            options={"decode_iters": 2, "encode_iters": 2, "decode_preconditioner": "newton"}))
    for bad in ({"decode_sub_rank": 0}, {"decode_sub_rank": 1.5}, {"decode_subspace": "maybe"}):
        with pytest.raises(ValueError, match="decode_sub"):
            run(BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False,
                                options={"decode_iters": 2, "encode_iters": 2, **bad}))
    # the preconditioner's settings are checked with the preconditioner off too (the default)
    for bad in ({"decode_pre_damping": -1.0}, {"decode_pre_refresh": -3}, {"decode_pre_refresh": [0, 5]},
                {"decode_pre_damping_shrink": 1.5}, {"decode_pre_damping_min": -0.1},
                {"decode_pre_eig_floor": 0.0}, {"decode_pre_eig_floor_decay": 2.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            run(BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False,
                                options={"decode_iters": 2, "encode_iters": 2, **bad}))
    with pytest.raises(ValueError, match="decoder_seeds"):
        run(BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False,
                            options={"decode_iters": 2, "encode_iters": 2, "decoder_seeds": 0}))
    with pytest.raises(ValueError, match="unknown allegro-decoding option"):
        run(BenchmarkConfig(out=tmp_path, quick=True, seed=0, progress=False, options={"decode_sigma": 1.0}))
