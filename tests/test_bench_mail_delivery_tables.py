"""Tests of the mail delivery Tables 4.1 / 4.2 benchmark: helpers against closed forms and one
small run through the CLI config path."""

import csv

import numpy as np
import pytest

from iocgym.benchmarks.common import BenchmarkConfig
from iocgym.benchmarks import mail_delivery_tables as bench


def test_wilson_interval_closed_form():
    # k = 0: upper bound z^2 / (n + z^2); k = n: lower bound n / (n + z^2)
    z = 1.959964  # the 97.5 % normal quantile
    lo, hi = bench.wilson_interval(0, 5)
    assert lo == 0.0 and hi == pytest.approx(z * z / (5 + z * z))
    lo, hi = bench.wilson_interval(5, 5)
    assert lo == pytest.approx(5 / (5 + z * z)) and hi == pytest.approx(1.0)
    lo, hi = bench.wilson_interval(25, 50)
    assert lo == pytest.approx(1 - hi)


def test_moved_box_keeps_distance_and_separation():
    from iocgym.datasets.mail_delivery import sample_layout

    for s in range(20):
        lay = sample_layout(s)
        xy = bench._moved_box(lay, s % 3, 0.05, np.random.default_rng(s))
        P = lay.positions[3:, :2]
        if not np.allclose(xy, P[s % 3]):
            assert np.linalg.norm(xy - P[s % 3]) == pytest.approx(0.05)
            assert np.min(np.linalg.norm(np.delete(P, s % 3, axis=0) - xy, axis=1)) >= 0.12


def test_demonstration_events_find_the_dip():
    from iocgym.datasets.mail_delivery import demonstrate, sample_layout

    rng = np.random.default_rng(0)
    states, frames, events, truth = [], [], [], []
    h = 200
    phase = np.linspace(0, 1, h)
    for i in range(6):
        lay = sample_layout(rng)
        d = demonstrate(lay, i % 3, rng)
        tq = phase * d.duration
        states.append(np.column_stack([np.interp(tq, d.t, d.pos[:, k]) for k in range(3)]))
        frames.append(lay.frames())
        events.append([d.events[k] / d.duration for k in ("grasp", "lift", "release")])
        # truth: lowest point while over the mode's via area and carrying
        via = lay.positions[(1, 2, 2)[i % 3], :2]
        near = np.linalg.norm(states[-1][:, :2] - via, axis=1) < 0.04
        carry = (phase > events[-1][1]) & (phase < events[-1][2])
        truth.append(phase[np.argmin(np.where(near & carry, states[-1][:, 2], np.inf))])
    ev = bench.demonstration_events(np.array(states), np.array(frames), np.array(events))
    np.testing.assert_allclose(ev[:, 2], truth)
    assert np.all(np.diff(ev, axis=1) > 0)


def test_small_run(tmp_path):
    config = BenchmarkConfig(out=tmp_path, quick=True, seed=0, agents=["adaptive-mode-policy"], progress=False,
                             options={"n_trees": 50})
    res = bench.run(config)
    parts = {r["part"] for r in res.rows}
    assert {"Table 4.1", "Table 4.2"} <= parts
    own = [r for r in res.rows if r["method"] == "Proposed Approach" and r["part"] == "Table 4.2" and r["row"] != "all"]
    assert len(own) == 3
    for r in own:
        for k in range(3):
            won, n = (int(v) for v in r[f"col {k}"].split("/"))
            assert 0 <= won <= n == 1
    with open(tmp_path / "table.csv") as fh:
        assert len(list(csv.DictReader(fh))) == len(res.rows)
    # every rollout is recorded, and the recorded outcomes add up to the table's cells
    with open(tmp_path / "rollouts.csv") as fh:
        rollouts = list(csv.DictReader(fh))
    assert len(rollouts) == 3 + 9  # quick: one layout per Table 4.1 mode, one trial per Table 4.2 cell
    for x in rollouts:  # the time of the first switch is there exactly when the robot switched
        assert (x["first_switch_s"] == "") == (x["switches"] == "0")
        assert x["first_switch_s"] == "" or 0 < float(x["first_switch_s"]) <= 10.0
        # Table 4.1 has no person; in Table 4.2 the person lets go during their pull window or not at all
        assert x["person_let_go_s"] == "" or (x["part"] == "Table 4.2" and 0 < float(x["person_let_go_s"]) <= 10.0)
    for r in own:
        H = int(r["row"].split()[-1])
        for R in range(3):
            cell = [x for x in rollouts if x["part"] == "Table 4.2" and x["person_mode"] == str(H) and x["robot_mode"] == str(R)]
            assert len(cell) == 1 and int(cell[0]["success"]) == int(r[f"col {R}"].split("/")[0])
            assert int(cell[0]["success"]) == (cell[0]["executed"] == cell[0]["expected"])
            assert cell[0]["expected"] == str(H if (R == 0) == (H == 0) else R)  # modes 1 and 2 share a via area
    assert (tmp_path / "fig_4_25_belief.png").exists() and (tmp_path / "fig_4_28_cost.png").exists()
    # the default protocol: the giving-up person, the outlier evidence, the compliant Table 4.2 arm
    assert any("'gives-up' preset" in n and "lets go after 0.4 s" in n for n in res.notes)
    assert any("kappa = 4" in n and "Table 4.2 arm stiffness 900 N/m" in n for n in res.notes)
    with pytest.raises(ValueError, match="unknown mail-delivery-tables option"):
        bench.run(BenchmarkConfig(out=tmp_path, quick=True, options={"bogus": 1}))


def test_path_guided_person_pulls_along_the_intended_mode():
    import gymnasium

    import iocgym  # noqa: F401
    from iocgym.datasets.mail_delivery import MAIL_THICKNESS, RELEASE_HEIGHT, VIA_DIP, sample_layout

    lay = sample_layout(3)
    env = gymnasium.make("iocgym/BaxterMailDelivery-v0", action_type="target")
    env.reset(seed=0, options={"mode": 1, "layout": lay, "human": {"mode": 2, "guide": "path", "lookahead": 0.1}})
    u = env.unwrapped
    assert np.allclose(u._human_goal(), u._mail_pos + [0, 0, MAIL_THICKNESS])  # not holding: the mail
    u.holding = True
    P = lay.positions
    dip = P[2] + [0, 0, VIA_DIP + MAIL_THICKNESS]
    g0 = u._human_goal()  # no area visited: on the way to the orange dip, 0.1 m ahead of the hand's nearest point
    assert np.linalg.norm(g0 - dip) < np.linalg.norm(u.ee_pos - dip)
    u.visited[:] = [False, True]  # orange passed: towards box 2 along the path, never back to the dip
    u._human["progress"] = 0
    release = P[5] + [0, 0, RELEASE_HEIGHT]
    g1 = u._human_goal()
    assert np.linalg.norm(g1 - release) < np.linalg.norm(dip - release)
    assert np.linalg.norm(g1 - dip) > 0.05
    with pytest.raises(ValueError, match="guide"):
        env.reset(seed=0, options={"human": {"mode": 2, "guide": "bogus"}})
    env.close()


def test_robot_stiffness_42_option_is_validated():
    assert bench._options(BenchmarkConfig(out=".", quick=True))["robot_stiffness_42"] == 900.0  # the default
    for off in (None, "none", "None"):
        assert bench._options(BenchmarkConfig(out=".", quick=True, options={"robot_stiffness_42": off}))[
            "robot_stiffness_42"] is None
    assert bench._options(BenchmarkConfig(out=".", quick=True, options={"robot_stiffness_42": 600.0}))[
        "robot_stiffness_42"] == 600.0
    for bad in (0.0, -5.0, float("nan")):
        with pytest.raises(ValueError, match="robot_stiffness_42"):
            bench._options(BenchmarkConfig(out=".", quick=True, options={"robot_stiffness_42": bad}))


def test_fit_options_reach_the_policy_and_are_validated():
    from iocgym.agents.adaptive_mode_policy import AdaptiveModePolicy

    assert bench._options(BenchmarkConfig(out=".", quick=True))["cluster_min_samples_leaf"] == \
        AdaptiveModePolicy().cluster_min_samples_leaf == 4  # the benchmark's default is the policy's
    config = BenchmarkConfig(out=".", quick=True, options={"shrinkage": 0.3, "time_window": 1,
                                                           "cluster_min_samples_leaf": 3})
    _, prop, info = bench._fit(config, bench._options(config), ["Proposed Approach"])
    assert prop.shrinkage == 0.3 and prop.time_window == 1 and prop.cluster_min_samples_leaf == 3
    assert info["ari_proposed"] == 1.0  # N_D^min = 3 also finds the three modes of the quick demonstrations
    for bad in ({"shrinkage": 1.5}, {"shrinkage": -0.1}, {"time_window": -1}, {"time_window": 1.5},
                {"cluster_min_samples_leaf": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            bench._options(BenchmarkConfig(out=".", quick=True, options=bad))


def _tiny_policy(**kw):
    from iocgym.agents.adaptive_mode_policy import AdaptiveModePolicy
    from iocgym.core.frames import yaw_frames

    rng = np.random.default_rng(0)
    n, h = 8, 30
    fpos = np.column_stack([rng.uniform(-0.3, 0.3, size=(2 * n, 2)), np.zeros(2 * n)]).reshape(n, 2, 3)
    frames = yaw_frames(fpos, rng.uniform(-0.5, 0.5, size=(n, 2)))
    s = np.linspace(0, 1, h)
    pos = []
    for i in range(n):
        a, b = frames[i, 0, :3, 3], frames[i, 1, :3, 3]
        bump = (1 if i < n // 2 else -1) * 0.2 * np.sin(np.pi * s)
        pos.append(a + s[:, None] * (b - a) + bump[:, None] * frames[i, 0, :3, 1] + rng.normal(0, 0.003, (h, 3)))
    lab = (np.arange(n) >= n // 2).astype(int)
    pol = AdaptiveModePolicy(n_modes=2, n_models=2, time_window=0, transition="uniform", random_state=0, **kw)
    return pol.fit(np.array(pos), frames, np.full(n, 1.0), np.tile([0.2, 0.8], (n, 1)), labels=lab), frames


def test_evidence_outlier_is_a_gaussian_plus_outlier_mixture():
    # exp(-J_kappa) = exp(-J) + exp(-kappa) exp(-J_min): the outlier component has the height of
    # the model's peak density times exp(-kappa); J_min found by brute-force minimization over p
    from scipy.optimize import minimize

    kappa = 3.0
    plain, frames = _tiny_policy()
    robust, _ = _tiny_policy(evidence_outlier=kappa)
    F, t = frames[0], 0.45
    rng = np.random.default_rng(1)
    jmin = np.array([[minimize(lambda p: plain.local_costs(p, F, t)[m, k], F[0, :3, 3], method="Nelder-Mead",
                               options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 4000}).fun for k in range(2)]
                     for m in range(2)])
    for _ in range(5):
        p = F[0, :3, 3] + rng.normal(0, 0.1, 3)
        Jp, Jr = plain.local_costs(p, F, t), robust.local_costs(p, F, t)
        np.testing.assert_allclose(np.exp(-Jr), np.exp(-Jp) + np.exp(-kappa - jmin), rtol=1e-6)
        assert np.all(Jr <= Jp + 1e-12) and np.all(Jr <= jmin + kappa + 1e-9)
    with pytest.raises(ValueError, match="evidence_outlier"):
        _tiny_policy(evidence_outlier=-1.0)
    with pytest.raises(ValueError, match="evidence_outlier"):
        _tiny_policy(evidence_outlier=2.0, evidence="product")


def test_person_plan_keeps_the_mean_pace():
    from iocgym.datasets.mail_delivery import MODE_BOX, MODE_VIA, RELEASE_HEIGHT, VIA_RADIUS, demonstrate, sample_layout

    lay = sample_layout(4)
    dt, D = 0.02, 6.0
    ev = np.array([2.2, 2.4, 4.0, 5.6])
    for mode in range(3):
        plan = bench.person_plan(lay, mode, ev, D, dt)
        assert plan.shape == (int(np.ceil(D / dt)) + 1, 3)
        d = demonstrate(lay, mode, rng=0, jitter=0.0, height_jitter=0.0, reach_time=(2.0, 2.0), carry_time=(4.0, 4.0),
                        dwell_time=(0.3, 0.3), dt=0.01)
        # the demonstration's suction-off point (its box release) falls on ev[3], the lift on ev[1]
        np.testing.assert_allclose(plan[int(round(ev[3] / dt))], d.pos[int(round(d.events["release"] / 0.01))], atol=1e-9)
        np.testing.assert_allclose(plan[int(round(ev[1] / dt))], d.pos[int(round(d.events["lift"] / 0.01))], atol=1e-9)
        np.testing.assert_allclose(plan[-1], lay.positions[MODE_BOX[mode]] + [0, 0, RELEASE_HEIGHT], atol=1e-6)
        # the lowest point over the via area is at ev[2]
        via = lay.positions[MODE_VIA[mode]]
        near = np.linalg.norm(plan[:, :2] - via[:2], axis=1) < VIA_RADIUS
        near[: int(round(ev[1] / dt)) + 1] = False
        assert abs(np.argmin(np.where(near, plan[:, 2], np.inf)) * dt - ev[2]) <= dt + 1e-9
    with pytest.raises(ValueError, match="event_times"):
        bench.person_plan(lay, 0, ev[::-1], D, dt)


def test_person_options_are_validated():
    for bad in ({"human_give_up_force": -1.0}, {"human_give_up_time": float("nan")}, {"human_redirect": "box"},
                {"human_redirect": "approach", "human_guide": "path"}, {"human_after_visit": "maybe"},
                {"evidence_outlier": 0.0}, {"human_guide": "bogus"}, {"transition_steps": 0.0},
                {"transition_steps": float("inf")}):
        with pytest.raises(ValueError):
            bench._options(BenchmarkConfig(out=".", quick=True, options=bad))


def test_small_run_with_the_persistent_person(tmp_path):
    config = BenchmarkConfig(out=tmp_path, quick=True, seed=0, agents=["adaptive-mode-policy"], progress=False,
                             options={"n_trees": 50, "person": "persistent", "evidence_outlier": "none",
                                      "robot_stiffness_42": None})
    res = bench.run(config)
    own = [r for r in res.rows if r["method"] == "Proposed Approach" and r["part"] == "Table 4.2" and r["row"] != "all"]
    assert len(own) == 3
    assert any("'persistent' preset" in n and "lets go" not in n for n in res.notes)
    assert not any("kappa" in n or "arm stiffness" in n for n in res.notes)
    with pytest.raises(ValueError, match="person"):
        bench._options(BenchmarkConfig(out=".", quick=True, options={"person": "stubborn"}))


def test_table42_success_rule_by_hand():
    """Table 4.2 (4.7.3.2): mode 0 has its own via area, modes 1 and 2 share the orange one, so the
    robot should yield only between modes 1 and 2 and hold its mode in every other cell."""
    expected = {(0, 0): 0, (0, 1): 0, (0, 2): 0,  # (robot R, person H) -> the mode that counts as success
                (1, 0): 1, (1, 1): 1, (1, 2): 2,
                (2, 0): 2, (2, 1): 1, (2, 2): 2}
    assert {(R, H): bench.table42_expected_mode(R, H) for R in range(3) for H in range(3)} == expected


def test_person_options_follow_the_presets():
    """The env's ``human`` option of a Table 4.2 rollout from each person preset: the give-up person
    carries its give-up force and time and acts only after a visit; the persistent one has neither."""
    gives_up = bench.person_options({**bench.PERSONS["gives-up"], "human_lookahead": 0.05}, 2, 100, 250)
    assert gives_up == {"mode": 2, "start": 100, "stop": 250, "stiffness": 3000.0, "max_force": 100.0, "guide": "plan",
                        "lookahead": 0.05, "after_visit": True, "give_up_force": 50.0, "give_up_time": 0.4}
    persistent = bench.person_options({**bench.PERSONS["persistent"], "human_lookahead": 0.05}, 1, 10, 20)
    assert persistent == {"mode": 1, "start": 10, "stop": 20, "stiffness": 300.0, "max_force": 40.0, "guide": "path",
                          "lookahead": 0.05}
