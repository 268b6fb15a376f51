"""Quick run of ``iocgym bench mail-delivery`` (all parts) and its option checks."""

import csv

import pytest

from iocgym.benchmarks.common import BenchmarkConfig


def test_quick_run(tmp_path):
    from iocgym.cli import main

    # with the opt-in SB3 row (tiny quick budget, goal variant) beside the default methods
    assert main(["bench", "mail-delivery", "--quick", "--quiet", "--out", str(tmp_path),
                 "--agents", "multimode-cloner,sb3-ppo", "--set", "sb3_env=goal"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "table.csv")))
    clus = [r for r in rows if r["part"] == "clustering"]
    clon = [r for r in rows if r["part"] == "cloner"]
    assert len(clus) == 4 and len(clon) == 6
    for r in clus:
        assert -1.0 <= float(r["ARI mean"]) <= 1.0 and float(r["ARI sd"]) >= 0
    demo = next(r for r in clon if r["method"].startswith("scripted demonstrator"))
    assert [demo[f"mode {m}"] for m in range(3)] == ["1/1", "1/1", "1/1"]  # the layouts are solvable
    thesis = next(r for r in clon if "thesis" in r["method"])
    assert [thesis[f"mode {m}"] for m in range(3)] == ["1/5", "0/5", "0/5"]
    for r in clon:
        for m in range(3):
            won, total = r[f"mode {m}"].split("/")
            assert 0 <= int(won) <= int(total)
    assert (tmp_path / "fig_4_22.png").stat().st_size > 0 and (tmp_path / "fig_4_24.png").stat().st_size > 0
    _check_sb3_row(tmp_path, clon[-1])
    # the tables part: Tables 4.1 and 4.2 of mail-delivery-tables in the same table.csv
    proposed_42 = [r for r in rows if r["part"] == "Table 4.2" and r["method"] == "Proposed Approach"]
    assert [r["row"] for r in proposed_42] == ["H mode 0", "H mode 1", "H mode 2", "all"]
    assert any(r["part"] == "Table 4.1" and r["method"] == "Baseline" for r in rows)
    assert (tmp_path / "rollouts.csv").stat().st_size > 0 and (tmp_path / "fig_4_25_belief.png").stat().st_size > 0


def test_tables_part_is_mail_delivery_tables(tmp_path):
    """``--part tables`` gives the rows and rollouts of ``mail-delivery-tables`` itself for the same
    seed and options (the options of that benchmark are passed on)."""
    from iocgym.benchmarks import mail_delivery, mail_delivery_tables

    options = {"trials_42": 1, "person": "persistent", "evidence_outlier": None, "part": "tables"}
    merged = mail_delivery.run(BenchmarkConfig(out=tmp_path / "a", quick=True, seed=3, progress=False,
                                               agents=["multimode-cloner"], options=options))
    own = mail_delivery_tables.run(BenchmarkConfig(out=tmp_path / "b", quick=True, seed=3, progress=False,
                                                   options={k: v for k, v in options.items() if k != "part"}))

    def untimed(rows):
        return [{k: v for k, v in r.items() if k != "s / rollout"} for r in rows]

    assert untimed(merged.rows) == untimed(own.rows)
    assert (tmp_path / "a" / "rollouts.csv").read_text() == (tmp_path / "b" / "rollouts.csv").read_text()
    assert "Table 4.2 person ('persistent' preset)" in " ".join(merged.notes)


def _check_sb3_row(out, row):
    """The SB3 row states its budget and agrees with a hand-written rollout of the saved agent on the
    benchmark's documented layouts (eval seeds: SeedSequence([seed, 424]), second child)."""
    import gymnasium
    import numpy as np

    from iocgym.agents.baselines.sb3 import SB3Agent

    assert row["method"] == "sb3-ppo: PPO on BaxterMailDeliveryGoal-v0, 256 env steps"  # the stated sample budget
    assert np.isfinite(float(row["s / trial"]))
    seeds = np.random.default_rng(np.random.SeedSequence([0, 424]).spawn(2)[1]).integers(2**31, size=(3, 1))
    agent = SB3Agent.load(out / "sb3_agents" / "sb3-ppo_goal")
    env = gymnasium.make("iocgym/BaxterMailDeliveryGoal-v0", motor_noise=0.02)
    obs, _ = env.reset(seed=int(seeds[0, 0]), options={"mode": 0})  # intended mode 0 (one episode: CI time)
    done = False
    while not done:
        obs, _, term, trunc, info = env.step(agent.act(obs))
        done = term or trunc
    env.close()
    assert row["mode 0"] == f"{int(info['executed_mode'] == 0)}/1"
    won = sum(int(row[f"mode {m}"].split("/")[0]) for m in range(3))
    assert won <= int(row["consistent delivery"].split("/")[0]) <= 3  # executing the intended mode is consistent


def test_options_are_checked(tmp_path):
    from iocgym.benchmarks import mail_delivery

    with pytest.raises(ValueError, match="unknown mail-delivery option"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"trees": 3}))
    with pytest.raises(ValueError, match="part"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"part": "table"}))
    with pytest.raises(ValueError, match="part"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"part": "cloner,,"}))
    assert mail_delivery._options(BenchmarkConfig(out=tmp_path, quick=True, options={"part": "tables, clustering"}))[
        "parts"] == ("clustering", "tables")
    with pytest.raises(ValueError, match="person"):  # a tables option, checked before any part runs
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"person": "stubborn"}))
    assert not (tmp_path / "table.csv").exists()
    with pytest.raises(ValueError, match="sb3_env"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"sb3_env": "both"}))
    with pytest.raises(ValueError, match="sb3_timesteps"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, options={"sb3_timesteps": 0}))

    # an agent the benchmark does not run is refused, not silently ignored
    with pytest.raises(ValueError, match=r"runs the multimode-cloner and SB3 agents .*not \['svr'\]"):
        mail_delivery.run(BenchmarkConfig(out=tmp_path, quick=True, agents=["multimode-cloner", "svr"], dry_run=True))
    assert mail_delivery.run(BenchmarkConfig(out=tmp_path / "ok", quick=True, agents=["multimode-cloner", "sb3-sac"],
                                             dry_run=True)) is None
