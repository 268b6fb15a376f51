"""Quick runs of the kuka-impedance and env-speed benchmarks (the CI sizes)."""

import numpy as np
import pytest

from iocgym.benchmarks.common import BenchmarkConfig


def test_kuka_impedance_quick(tmp_path, saved_figures):
    from iocgym.benchmarks import get_benchmark

    mod = get_benchmark("kuka-impedance")
    res = mod.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                                  options={"learner": "gaussian", "render": "false"}))
    rows = {(r["policy"], r["push"]): r for r in res.rows}
    assert len(res.rows) == 9  # 3 policies x (no push, agree-radial, vary-radial)
    # learned stiffness: stiffer than low where demos agree, more compliant than high where they vary
    assert rows[("impedance-learned", "agree-radial")]["peak dev (mm)"] < rows[("constant-low", "agree-radial")]["peak dev (mm)"]
    assert rows[("impedance-learned", "vary-radial")]["peak dev (mm)"] > rows[("constant-high", "vary-radial")]["peak dev (mm)"]
    assert rows[("constant-high", "none")]["rmse (mm)"] < rows[("constant-low", "none")]["rmse (mm)"]
    assert (tmp_path / "table.md").exists() and (tmp_path / "table.csv").exists()
    assert all(np.isfinite(r["contact"]) for r in res.rows)
    # Fig. 3.15 (no rendered frames here): the three board-plane panels, both axes labelled
    assert saved_figures["fig3_15_strip.png"]["axis_labels"] == [("u (mm)", "v (mm)")] * 3


def test_env_speed_quick(tmp_path):
    from iocgym.benchmarks import get_benchmark

    mod = get_benchmark("env-speed")
    res = mod.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                                  options={"steps": 50, "repeats": 1, "envs": "iocgym/KukaLetterWriting-v0"}))
    (row,) = res.rows
    assert row["frame_skip"] == 5 and row["steps/s"] > 0 and row["ratio"] > 0


def test_kuka_impedance_sb3_rows_are_the_saved_agents_tracking_error(tmp_path):
    """Opt-in SB3 rows (tiny quick budget): present, finite, and equal to a hand-written rollout of the saved agent."""
    import gymnasium as gym

    from iocgym.agents.baselines.sb3 import SB3Agent
    from iocgym.benchmarks import get_benchmark

    mod = get_benchmark("kuka-impedance")
    # sb3-ppo alone, so that its unpushed episode is the benchmark env's first one: KukaLetterWriting-v0
    # does not yet repeat an episode exactly after other episodes in the same instance (same seed)
    res = mod.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False, agents=["sb3-ppo"],
                                  options={"learner": "gaussian", "render": "false"}))
    rl = {r["push"]: r for r in res.rows if r["policy"] == "sb3-ppo"}
    assert set(rl) == {"none", "agree-radial", "vary-radial"}
    for r in rl.values():
        assert np.isfinite(r["rmse (mm)"]) and 0.0 <= r["contact"] <= 1.0 and np.isnan(r["k push (N/m)"])
    assert any("sb3-ppo (PPO" in n and "256 env steps" in n for n in res.notes)  # the stated sample budget
    # independent rollout of the saved policy from the documented reset (seed 0, letter G, no push)
    agent = SB3Agent.load(tmp_path / "sb3_agents" / "sb3-ppo_GShape")
    env = gym.make("iocgym/KukaLetterWriting-v0")
    obs, _ = env.reset(seed=0, options={"letter": "GShape", "scale": 0.12, "perturbation": []})
    err, done = [], False
    while not done:
        obs, _, term, trunc, info = env.step(agent.act(obs))
        err.append(np.linalg.norm(np.asarray(info["tip"]) - np.asarray(info["target"])))
        done = term or trunc
    env.close()
    assert rl["none"]["rmse (mm)"] == pytest.approx(np.sqrt(np.mean(np.square(err))) * 1e3, rel=1e-9)


def test_env_speed_names_no_frame_skip_for_an_env_without_one(tmp_path):
    from iocgym.benchmarks import get_benchmark

    mod = get_benchmark("env-speed")
    res = mod.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                                  options={"steps": 3, "repeats": 1, "envs": "iocgym/ImageToMotionWriting-v0"}))
    (row,) = res.rows
    assert row["frame_skip"] == "none (Pusher at 5)" and row["steps/s"] > 0


def _doc_block(after: str) -> str:
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "plugins.md").read_text()
    m = re.search(re.escape(after) + r".*?```python\n(.*?)```", text, re.S)
    assert m, f"docs/plugins.md has no python block after {after!r}"
    return m.group(1)


class _WrongShapePolicy:
    def __init__(self, reference, encoder, phase_lead=0.0):
        self.reference = reference

    def act(self, obs):
        return np.zeros(3, dtype=np.float32)


def test_a_plugin_policy_runs_and_a_broken_one_fails_alone(tmp_path, temp_agent):
    """The documented plug-in policy (docs/plugins.md, CornerStiff) runs; a policy returning the
    wrong action shape is reported in result.failed with the others' rows kept; the constant
    baselines take k_low / k_high."""
    from iocgym.benchmarks import get_benchmark

    scope: dict = {}
    exec(_doc_block("A policy that\nstiffens where the path turns:"), scope)
    temp_agent("t-corner", scope["CornerStiff"], "Policy")
    temp_agent("t-wrong-shape", _WrongShapePolicy, "Policy")
    res = get_benchmark("kuka-impedance").run(BenchmarkConfig(
        out=tmp_path, quick=True, progress=False, agents=["t-corner", "t-wrong-shape", "constant-low"],
        options={"learner": "gaussian", "render": "false", "k_low": 300.0}))
    assert res.failed == ["t-wrong-shape on GShape: ValueError: action must have shape (7,), got (3,)"]
    policies = [r["policy"] for r in res.rows]
    assert policies.count("t-corner") == 3 and policies.count("constant-low") == 3 and "t-wrong-shape" not in policies
    corner = {r["push"]: r for r in res.rows if r["policy"] == "t-corner"}
    assert corner["none"]["rmse (mm)"] < 10 and np.isnan(corner["agree-radial"]["k push (N/m)"])
    low = [r for r in res.rows if r["policy"] == "constant-low" and r["push"] != "none"]
    assert all(r["k push (N/m)"] == pytest.approx(300.0) for r in low)  # k_low, not the registry's 150 N/m


def test_options_that_set_nothing_in_this_run_are_warned_about(tmp_path):
    """sb3_timesteps without SB3 agents, tables options without the tables part: accepted, but a
    warning says they do nothing (they had been ignored silently)."""
    from iocgym.benchmarks import get_benchmark

    with pytest.warns(UserWarning, match="sb3_timesteps sets the training budget of SB3 agents"):
        get_benchmark("kuka-impedance").run(BenchmarkConfig(out=tmp_path, dry_run=True, options={"sb3_timesteps": 10}))
    mail = get_benchmark("mail-delivery")
    with pytest.warns(UserWarning, match=r"\['sb3_env'\] set the SB3 rows of the cloner part"):
        mail.run(BenchmarkConfig(out=tmp_path, dry_run=True, options={"sb3_env": "base"}))
    with pytest.warns(UserWarning, match=r"\['human_force'\] only set the tables part"):
        mail.run(BenchmarkConfig(out=tmp_path, dry_run=True, options={"part": "clustering", "human_force": 50}))
    with pytest.raises(ValueError, match="option person must be one of"):  # checked even when the part does not run
        mail.run(BenchmarkConfig(out=tmp_path, dry_run=True, options={"part": "clustering", "person": "bogus"}))


def test_the_thesis_comparison_says_n_a_when_a_policy_failed(tmp_path, temp_agent):
    """With constant-high failing, the learned-vs-constant notes had read "learned x mm vs constant
    ... nan" as if the thesis's result did not reproduce."""
    from iocgym.benchmarks import get_benchmark

    temp_agent("constant-high", _WrongShapePolicy, "Policy")  # the built-in comes back after the test
    res = get_benchmark("kuka-impedance").run(BenchmarkConfig(
        out=tmp_path, quick=True, progress=False, options={"learner": "gaussian", "render": "false"}))
    assert [f.split(":")[0] for f in res.failed] == ["constant-high on GShape"]
    assert "GShape radial: comparison n/a (a policy failed, see above)" in res.notes
    assert not any("nan mm" in n for n in res.notes)
