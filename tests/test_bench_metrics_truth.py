"""The benchmarks' metric and scoring functions against independent truth.

Every number a README table reports passes through one of these functions; each test builds a
small case whose answer is known without the function under test (a closed form, a brute-force
loop, a hand count, or a scipy reference), so that a slip in an iteration count, a comparison,
a denominator, an axis or a unit changes the asserted value. Where a metric lives inside a long
``run`` function, its heavy collaborators (environments, fits, figures) are replaced by small
fakes whose outcomes are scripted, and the counts the table prints are checked against the script.
"""

from __future__ import annotations

import csv
import inspect
import itertools
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

from iocgym.benchmarks.common import BenchmarkConfig


def _wilson(k: int, n: int) -> tuple[float, float]:
    """scipy's Wilson score interval (95 %) of k successes in n trials."""
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _ari(a, b) -> float:
    """Adjusted Rand index by pair counting (Hubert & Arabie 1985), written out."""
    a, b = list(a), list(b)
    n = len(a)
    pairs = lambda counts: sum(math.comb(c, 2) for c in counts)  # noqa: E731
    joint = pairs([sum(1 for x, y in zip(a, b) if (x, y) == key) for key in set(zip(a, b))])
    ra, rb = pairs([a.count(v) for v in set(a)]), pairs([b.count(v) for v in set(b)])
    expected = ra * rb / math.comb(n, 2)
    top = (ra + rb) / 2
    return 0.0 if top == expected else (joint - expected) / (top - expected)


# ============================================================================ image-to-motion


def test_motion_error_rows_are_the_euclidean_coefficient_error_and_the_joint_rms_per_letter():
    """Fig. 5.9: per-letter Euclidean distance over the 147 coefficients (mean over letters) and the
    joint-trajectory RMS of each letter over time and joints; straight joint-space lines have a
    closed-form trajectory, q(t) = a + t (b - a)."""
    from iocgym.agents.posterior_optimization import straight_line_motion
    from iocgym.benchmarks.image_to_motion import _motion_error_rows

    rng = np.random.default_rng(3)
    ends = rng.uniform(-1, 1, (3, 4, 7)) * np.array([0.2, 0.5, 1.0])[:, None, None]  # unequal errors
    motions = np.stack([straight_line_motion(a, b) for a, b, _, _ in ends])
    pred = np.stack([straight_line_motion(c, d) for _, _, c, d in ends])
    t = np.linspace(0.0, 1.0, 100)[:, None]
    joints = np.stack([a + t * (b - a) for a, b, _, _ in ends])  # the true trajectories, closed form
    err, rows = _motion_error_rows("m", "case", pred, motions, joints)
    brute = [math.sqrt(sum((float(p) - float(m)) ** 2 for p, m in zip(pr, mo))) for pr, mo in zip(pred, motions)]
    np.testing.assert_allclose(err, brute, rtol=1e-12)
    joint_rms = [math.sqrt(np.mean(((c + t * (d - c)) - (a + t * (b - a))) ** 2)) for a, b, c, d in ends]
    coef, joint = rows
    assert coef["metric"] == "test motion error" and coef["n"] == 3
    assert coef["value"] == pytest.approx(sum(brute) / 3, rel=1e-12)
    assert joint["metric"] == "test joint-trajectory RMS error (rad)"
    assert joint["value"] == pytest.approx(sum(joint_rms) / 3, rel=1e-9)
    assert np.median(brute) != pytest.approx(np.mean(brute), rel=1e-3)  # the case tells mean from median


def test_class_kept_counts_only_the_recognizer_correct_letters_and_resamples_origins():
    """Fig. 5.10 'class kept': of the letters recognized when clean, the fraction still recognized;
    the interval resamples whole origins (two origins, one kept and one lost: the four equally likely
    draws give rates 1, 1/2, 1/2, 0, so the 95 % percentile interval is [0, 1]), and the Wilson
    interval is over the clean-correct letters."""
    from iocgym.benchmarks.image_to_motion import _class_kept_row

    truth = np.array(list("aaaabbbbcc"))
    pred = np.array(list("aaaaxxxxcc"))  # the first origin kept, the second lost; the last two right
    ok_clean = np.array([True] * 8 + [False] * 2)  # ... but the last two were misread when clean
    groups = np.array(["g1"] * 4 + ["g2"] * 4 + ["g3"] * 2)
    row = _class_kept_row("m", "case", pred, truth, ok_clean, groups, seed=0)
    assert row["value"] == 4 / 8 and row["n"] == 8  # not 6/10 (all letters), not 4/10
    m = re.fullmatch(r"case \[95% CI (\S+), (\S+) over (\d+) origins; Wilson over letters (\S+), (\S+)\]", row["case"])
    assert m, row["case"]
    lo, hi, n_origins, wlo, whi = float(m[1]), float(m[2]), int(m[3]), float(m[4]), float(m[5])
    assert n_origins == 2 and (lo, hi) == (0.0, 1.0)
    assert (wlo, whi) == pytest.approx(_wilson(4, 8), abs=6e-4)


def test_posterior_win_rows_count_strict_wins_of_the_mean_and_welch_beyond_with_two_runs():
    """Fig. 5.12: a tie is no win, a symbol is won on the mean (not the median) of its runs, and with
    two runs per symbol the Welch rows are there; 'beyond the 95 % interval' is Welch's t-test at
    5 % (scipy), by the sign of the difference."""
    from iocgym.benchmarks.image_to_motion import _posterior_win_rows

    res = lambda costs: [SimpleNamespace(cost=c) for c in costs]  # noqa: E731
    runs = {"a": {"vae": res([1.0, 2.0]), "line": res([1.0, 5.0])},  # run 0 a tie
            "b": {"vae": res([3.0, 3.2]), "line": res([10.0, 10.4])}}
    rows = {r["metric"]: (r["value"], r["n"]) for r in _posterior_win_rows(runs, "vae", "line")}
    beyond = "symbols with {} final cost beyond the 95% interval (Welch t over the CEM runs)"
    welch = {s: stats.ttest_ind([r.cost for r in v["vae"]], [r.cost for r in v["line"]], equal_var=False)
             for s, v in runs.items()}
    lower = sum(w.pvalue < 0.05 and w.statistic < 0 for w in welch.values())
    higher = sum(w.pvalue < 0.05 and w.statistic > 0 for w in welch.values())
    assert (lower, higher) == (1, 0)
    assert rows == {"symbols with lower final cost": (2.0, 2), "index-paired runs with lower final cost": (3.0, 4),
                    beyond.format("lower"): (float(lower), 2), beyond.format("higher"): (float(higher), 2)}
    # mean 3.33 against 1: not won, though the median (0) is lower
    skewed = {"c": {"vae": res([0.0, 0.0, 10.0]), "line": res([1.0, 1.0, 1.0])}}
    rows = {r["metric"]: r["value"] for r in _posterior_win_rows(skewed, "vae", "line")}
    assert rows["symbols with lower final cost"] == 0.0 and rows["index-paired runs with lower final cost"] == 2.0


# ============================================================================ mail-delivery


def test_match_groups_is_the_brute_force_best_assignment():
    """``group_of_mode[m]``: the group assignment that agrees with the most training labels (every
    permutation tried); a 3-cycle, so the assignment and its inverse differ."""
    from iocgym.benchmarks.mail_delivery import _match_groups

    labels = np.repeat([0, 1, 2], 4)
    groups = (labels + 1) % 3
    groups[[0, 5]] = [0, 0]  # two mistakes
    best = max(itertools.permutations(range(3)), key=lambda p: sum(groups[i] == p[m] for i, m in enumerate(labels)))
    assert tuple(_match_groups(groups, labels)) == best == (1, 2, 0)


class _FakeMailEnv:
    """reset/step of BaxterMailDelivery-v0 with a scripted outcome after ``n`` steps."""

    def __init__(self, executed: int, n: int = 3):
        from iocgym.envs.baxter_mail_delivery import OBS_DIM, OBS_INDEX

        self.executed, self.n = executed, n
        self.obs = np.zeros(OBS_DIM)
        self.obs[OBS_INDEX["tag_quat"]] = np.tile([1.0, 0.0, 0.0, 0.0], 6)
        self.unwrapped = SimpleNamespace(dt=0.02)

    def _info(self):
        return {"executed_mode": self.executed, "is_success": self.executed >= 0}

    def reset(self, seed=None, options=None):
        self.k = 0
        return self.obs.copy(), self._info()

    def step(self, action):
        self.k += 1
        return self.obs.copy(), 0.0, self.k >= self.n, False, self._info()


def test_delivery_success_criteria_of_the_rollouts():
    """A trial succeeds when the executed mode is the intended one; 'consistent delivery' is any
    delivery into the box of the visited area (executed mode >= 0, box 0 included); the cloner's
    followed modes are its groups mapped back to modes."""
    from iocgym.benchmarks import mail_delivery as md

    policy = SimpleNamespace(act=lambda obs: np.zeros(4))
    for executed, mode, expected in ((0, 0, (True, True)), (0, 1, (False, True)), (2, 2, (True, True)),
                                     (-1, 1, (False, False))):
        assert tuple(md._rollout_policy(_FakeMailEnv(executed), policy, mode, seed=0)) == expected
    group_of_mode = np.array([1, 2, 0])  # mode m is group (m + 1) % 3
    cloner = SimpleNamespace(reset=lambda g: None, step=lambda ee, frames, t, dt: (np.zeros(3), False, 2))
    ok, consistent, followed = md._rollout_cloner(_FakeMailEnv(0, n=4), cloner, group_of_mode, 1, seed=0)
    assert (ok, consistent) == (False, True)
    assert followed == [1, 1, 1, 1]  # group 2 is mode 1


def test_clustering_part_reports_mean_ari_and_the_perfectly_clustered_sets(monkeypatch, tmp_path):
    """Fig. 4.22 table: ARI per method averaged over the sets, and 'ARI = 1' counts the sets clustered
    perfectly (an ARI of 0.93 is not perfect). The clusterers are scripted fakes."""
    import iocgym.agents.trajectory_clustering as tc
    import iocgym.core.frames as frames
    import iocgym.datasets.mail_delivery as data
    from iocgym.benchmarks import mail_delivery as md

    y = np.repeat([0, 1, 2], 20)
    perfect = (y + 1) % 3
    one_off = perfect.copy()
    one_off[0] = perfect[20]
    junk = np.zeros_like(y)
    assert 0.9 < _ari(y, one_off) < 1.0
    script = {"km": [one_off, junk, perfect], "rt3": [perfect, perfect, one_off], "rt4": [perfect] * 3,
              "rtr": [junk, one_off, junk]}
    made = itertools.count()

    def demos(n_per_mode, seed, horizon):
        assert n_per_mode == 20 and horizon == 4
        return SimpleNamespace(states=np.full((60, 1, 1), float(next(made))), frames=None, phase=None,
                               labels={"mode": y})

    class Clusterer:
        def __init__(self, kind):
            self.kind = kind

        def fit_predict(self, X):
            return script[self.kind][int(X[0, 0, 0])]

    def random_trees(n, n_estimators, min_samples_leaf, random_state, splitter=None, max_depth=None):
        return Clusterer("rtr" if splitter == "random" else f"rt{min_samples_leaf}")

    monkeypatch.setattr(data, "mail_delivery_demonstrations", demos)
    monkeypatch.setattr(frames, "task_parameterized_state", lambda states, fr, phase: states)
    monkeypatch.setattr(tc, "KMeansClustering", lambda n, n_init, random_state: Clusterer("km"))
    monkeypatch.setattr(tc, "RandomTreesClustering", random_trees)
    monkeypatch.setattr(md, "_plot_clustering", lambda config, first: tmp_path / "fig.png")
    opts = {"n_sets": 3, "kmeans_init": 7, "n_trees": 5, "n_per_mode": 20, "horizon": 4}
    rows, _, _ = md.run_clustering(BenchmarkConfig(out=tmp_path, progress=False), opts)
    names = [r["method"] for r in rows]
    assert len(rows) == 4
    assert names[0].startswith("K-means") and "N_min=3" in names[1] and "N_min=4" in names[2] and "totally" in names[3]
    for r, key in zip(rows, ["km", "rt3", "rt4", "rtr"]):
        aris = [_ari(y, lab) for lab in script[key]]
        assert r["ARI mean"] == pytest.approx(sum(aris) / 3, abs=1e-12), key
        assert r["ARI = 1"] == f"{sum(a == 1.0 for a in aris)}/3", key
    assert [r["ARI = 1"] for r in rows] == ["1/3", "2/3", "3/3", "0/3"]


def test_cloner_part_counts_intended_modes_and_consistent_deliveries(monkeypatch, tmp_path):
    """Table 4.1 baseline rows: 'mode m' = trials whose executed mode is m, 'consistent delivery' =
    trials delivered into the box of the visited area, each cloner variant and the demonstrator on
    scripted outcomes."""
    import gymnasium

    import iocgym.agents.baselines.tpgmm as tpgmm
    import iocgym.datasets.mail_delivery as data
    from iocgym.benchmarks import mail_delivery as md

    y = np.repeat([0, 1, 2], 4)
    script = {  # (kind, mode) -> [(intended mode executed, consistent delivery)] per trial
        ("km", 0): [(1, 1), (0, 1)], ("km", 1): [(0, 0), (0, 1)], ("km", 2): [(1, 1), (1, 1)],
        ("true", 0): [(1, 1), (1, 1)], ("true", 1): [(1, 1), (0, 0)], ("true", 2): [(0, 0), (0, 1)],
        ("fixed", 0): [(0, 1), (0, 1)], ("fixed", 1): [(0, 1), (1, 1)], ("fixed", 2): [(0, 1), (0, 0)],
        ("demo", 0): [(1, 1), (1, 1)], ("demo", 1): [(1, 1), (1, 1)], ("demo", 2): [(0, 1), (1, 1)],
    }
    seen = {k: 0 for k in script}

    class Cloner:
        def __init__(self, n, n_init=10, random_state=None):
            self.switching = True

        def fit(self, states, frames, duration, window, phase, labels=None):
            self.kind = "km" if labels is None else "true"
            self.group_labels_ = (y + 2) % 3 if labels is None else np.asarray(labels)
            return self

    def outcome(kind, m):
        j = seen[(kind, m)]
        seen[(kind, m)] += 1
        return tuple(bool(v) for v in script[(kind, m)][j])

    def rollout_cloner(env, cloner, g_of_m, m, seed):
        kind = cloner.kind if cloner.switching else "fixed"
        if kind == "km":
            assert tuple(g_of_m) == (2, 0, 1)  # the Hungarian match of the K-means groups
        return (*outcome(kind, m), [m])

    demos = SimpleNamespace(states=None, frames=None, phase=None, labels={"mode": y},
                            extras={"events": np.zeros((12, 3)), "duration": np.ones(12)})
    monkeypatch.setattr(data, "mail_delivery_demonstrations", lambda n_per_mode, seed, horizon: demos)
    monkeypatch.setattr(tpgmm, "MultiModeCloner", Cloner)
    monkeypatch.setattr(gymnasium, "make", lambda *a, **k: SimpleNamespace(close=lambda: None))
    monkeypatch.setattr(md, "_rollout_cloner", rollout_cloner)
    monkeypatch.setattr(md, "_rollout_demonstrator", lambda env, m, seed: outcome("demo", m))
    monkeypatch.setattr(md, "_plot_modes", lambda config, histories, env_dt: tmp_path / "fig.png")
    opts = {"n_per_mode": 4, "train_horizon": 10, "kmeans_init": 3, "motor_noise": 0.0, "trials": 2}
    rows, _, _ = md.run_cloner(BenchmarkConfig(out=tmp_path, progress=False), opts)
    assert all(v == 2 for v in seen.values())
    names = {"km": "multi-mode cloner (K-means groups)", "true": "multi-mode cloner (true groups)",
             "fixed": "ablation: true groups, no mode switching", "demo": "scripted demonstrator (same layouts)"}
    got = {r["method"]: r for r in rows}
    for kind, name in names.items():
        for m in range(3):
            assert got[name][f"mode {m}"] == f"{sum(ok for ok, _ in script[(kind, m)])}/2", (kind, m)
        assert got[name]["consistent delivery"] == f"{sum(c for m in range(3) for _, c in script[(kind, m)])}/6", kind


def test_rollout_record_counts_switches_and_times_the_first_one():
    """rollouts.csv: success = executed is the expected mode (not the robot's initial one); switches =
    changes of the followed mode; the first switch at the step where the new mode is first followed."""
    from iocgym.benchmarks.mail_delivery_tables import _record

    r = {"followed": [0, 0, 1, 1, 0, 2], "dt": 0.02, "executed": 2, "let_go_step": 7}
    rec = _record("Table 4.2", "m", 1, 2, 0, 5, 2, r)
    assert rec["success"] == 1 and rec["switches"] == 3  # 0->1, 1->0, 0->2 (3 modes, but 3 changes)
    assert rec["first_switch_s"] == "0.04" and rec["person_let_go_s"] == "0.14"
    assert (rec["followed_first"], rec["followed_last"]) == (0, 2)
    assert _record("Table 4.1", "m", 1, None, 0, 5, 1, r)["success"] == 0  # executed 2, intended 1
    still = _record("Table 4.1", "m", 0, None, 0, 5, 0, {**r, "followed": [0, 0, 0], "let_go_step": None})
    assert (still["switches"], still["first_switch_s"], still["person_let_go_s"]) == (0, "", "")


def test_tables_count_intended_and_compatible_modes_and_the_50_layout_wilson(monkeypatch, tmp_path):
    """Tables 4.1 / 4.2 on scripted rollouts: 4.1 cells = layouts whose executed mode is the intended
    one (the first ``trials`` layouts; the ``trials_50`` more with their rate and Wilson interval);
    4.2 cells = trials whose executed mode is H if H shares R's via area (modes 1 and 2 do), else R
    (thesis 4.7.3.2 D). The fit, the env and the figures are fakes."""
    import gymnasium

    from iocgym.benchmarks import mail_delivery_tables as bench

    n41, n50, n42 = 2, 4, 2
    script41 = {"Proposed Approach": [[1, 1, 1, 0, 1, 1], [1, 0, 0, 0, 1, 1], [0, 1, 1, 1, 1, 1]],
                "Baseline": [[0, 1, 0, 0, 0, 1], [0, 0, 1, 0, 0, 0], [1, 1, 0, 1, 1, 0]]}
    # Table 4.2: what each trial executes ("H", "R" or "-": no box), [R][H] -> per trial
    script42 = {"Proposed Approach": [[["H", "H"], ["R", "H"], ["R", "-"]], [["R", "H"], ["H", "R"], ["H", "H"]],
                                      [["R", "R"], ["R", "H"], ["H", "-"]]],
                "Baseline": [[["R", "R"], ["H", "H"], ["-", "R"]], [["H", "R"], ["R", "R"], ["R", "H"]],
                             [["R", "H"], ["H", "H"], ["H", "H"]]]}
    counters: dict = {}

    class Controller:
        def __init__(self, name, mode_of_group):
            self.name, self.mode_of_group = name, np.asarray(mode_of_group)

        def rollout(self, env, options, seed, initial_group, record=False):
            R = int(options["mode"])
            assert self.mode_of_group[initial_group] == R
            if "human" in options:
                H = int(options["human"]["mode"])
                j = counters.setdefault((self.name, R, H), itertools.count())
                what = script42[self.name][R][H][next(j)]
                executed = {"H": H, "R": R, "-": -1}[what]
            else:
                j = next(counters.setdefault((self.name, R), itertools.count()))
                executed = R if script41[self.name][R][j] else (R + 1) % 3
            return {"executed": executed, "followed": [R, R, executed if executed >= 0 else R], "frames": [],
                    "layout": None, "dt": 0.02, "let_go_step": None}

    ctrl = {"Proposed Approach": (Controller("Proposed Approach", [0, 1, 2]), np.arange(3)),
            "Baseline": (Controller("Baseline", [2, 0, 1]), np.array([1, 2, 0]))}
    prop = SimpleNamespace(durations_=np.array([10.0, 10.0]), transition_steps=100.0, initial_confidence=0.9,
                           evidence="quadratic", evidence_scale=1.0, _evidence_reg=lambda: 1e-3, shrinkage=0.1,
                           control_cost=1.0, evidence_velocity_weight=0.0, evidence_outlier=None)
    finfo = {"events": np.tile([0.1, 0.2, 0.5, 0.8], (12, 1)), "demos": SimpleNamespace(labels={"mode": np.zeros(12)}),
             "ari_proposed": 1.0, "ari_cloner": 0.5, "fit_proposed": 0.0, "fit_cloner": 0.0}
    monkeypatch.setattr(bench, "_fit", lambda config, opts, methods: (ctrl, prop, finfo))
    fake_env = SimpleNamespace(unwrapped=SimpleNamespace(dt=0.02), close=lambda: None)
    monkeypatch.setattr(gymnasium, "make", lambda *a, **k: fake_env)
    for name in ("_plot_beliefs", "_plot_cost"):
        monkeypatch.setattr(bench, name, lambda *a, **k: tmp_path / "fig.png")
    monkeypatch.setattr(bench, "filter_timing", lambda: {"grouped": 1.0, "per-model": 2.0})
    options = {"trials": n41, "trials_50": n50, "trials_42": n42, "baseline_42": True, "person": "persistent",
               "evidence_outlier": None, "robot_stiffness_42": None}
    res = bench.run_tables(BenchmarkConfig(out=tmp_path, quick=True, progress=False, options=options))

    def compatible(R, H):  # the thesis: modes 1 and 2 pass the same (orange) area, mode 0 the cyan one
        return R == H or {R, H} == {1, 2}

    rows = res.rows
    for name in ctrl:
        t41 = next(r for r in rows if r["part"] == "Table 4.1" and r["method"] == name)
        wins = [sum(script41[name][k][:n41]) for k in range(3)]
        assert [t41[f"col {k}"] for k in range(3)] == [f"{w}/{n41}" for w in wins] and t41["total"] == f"{sum(wins)}/6"
        t50 = next(r for r in rows if r["part"] == f"Table 4.1, {n50} more layouts" and r["method"] == name)
        for k, cell in [(k, t50[f"col {k}"]) for k in range(3)] + [(None, t50["total"])]:
            hits = sum(script41[name][k][n41:]) if k is not None else sum(sum(s[n41:]) for s in script41[name])
            n = n50 if k is not None else 3 * n50
            lo, hi = _wilson(hits, n)
            assert cell == f"{hits / n:.2f} [{lo:.2f}, {hi:.2f}]", (name, k)
        t42 = {r["row"]: r for r in rows if r["part"] == "Table 4.2" and r["method"] == name}
        grid = np.zeros((3, 3), int)
        for R, H in itertools.product(range(3), range(3)):
            expected = H if compatible(R, H) else R
            grid[H, R] = sum({"H": H, "R": R, "-": -1}[w] == expected for w in script42[name][R][H])
        for H in range(3):
            assert [t42[f"H mode {H}"][f"col {R}"] for R in range(3)] == [f"{grid[H, R]}/{n42}" for R in range(3)]
        assert t42["all"]["total"] == f"{grid.sum()}/{9 * n42}"
    with open(tmp_path / "rollouts.csv") as fh:
        recs = list(csv.DictReader(fh))
    assert len(recs) == 2 * 3 * (n41 + n50) + 2 * 9 * n42
    for x in recs:
        if x["part"] == "Table 4.2":
            R, H = int(x["robot_mode"]), int(x["person_mode"])
            assert int(x["expected"]) == (H if compatible(R, H) else R)
        assert int(x["success"]) == (x["executed"] == x["expected"])


# ============================================================================ allegro-decoding


def test_iteration_counts_of_the_decoding_curve_by_hand():
    """iters_to_5pct: the first index after which the curve stays within 5 % of its final value;
    iters_to_95pct_drop: after which it stays below c0 - 0.95 (c0 - c_final) - the last excursion
    counts, not the first crossing."""
    from iocgym.benchmarks.allegro_decoding import _iters_to_drop, _iters_to_within

    curve = np.array([100.0, 50.0, 12.0, 10.4, 10.0])  # band 0.5 around 10
    assert _iters_to_within(curve) == 3
    drop = np.array([10.0, 4.0, 6.0, 1.2, 0.9, 1.0])  # level 10 - 0.95 * 9 = 1.45; back above at index 2
    assert _iters_to_drop(drop) == 3
    assert _iters_to_drop(np.array([5.0, 5.0, 5.0])) == 0 and _iters_to_within(np.array([5.0, 5.0])) == 0


def test_precond_counts_add_the_metric_rollouts_and_read_the_cost_after_300_iterations():
    """curve[i] is the proposal-mean cost after i iterations (n_iter + 1 entries), so cost_at_300 is
    curve[300] and n/a for a shorter decode; the metric's rollouts (start cost + one Jacobian of
    p + 1 rollouts, again after each refresh at or before the iteration) are counted in units of
    one CEM iteration (n_samples + 1 rollouts)."""
    from iocgym.benchmarks.allegro_decoding import _precond_counts

    head = [10.0, 8.0, 5.0, 3.0, 2.2, 2.05]
    tail = list(2.0 + 1e-4 * np.arange(296, 0, -1) / 301)  # indices 6..301, slowly down to 2.0
    curve = np.array(head + tail + [2.0])
    assert len(curve) == 303
    opt = SimpleNamespace(whitening_=np.zeros((4, 4)), preconditioner_refreshes_=[5], n_preconditioner_evals_=11)
    out = _precond_counts(opt, curve, plain_final=3.0, p={"n_samples": 4})
    per_iter, jac = 5, 5
    # within 5 % of 2.0 from index 5 on (2.2 at index 4 is outside); the refresh after 5 iterations counts
    assert out["iters_to_5pct_incl_precond"] == pytest.approx(5 + (1 + jac * 2) / per_iter)  # 7.2
    # above the plain decoder's final cost 3.0 last at index 2 (index 3 is 3.0 itself)
    assert out["iters_to_plain_final_incl_precond"] == pytest.approx(3 + (1 + jac * 1) / per_iter)  # 4.2
    assert out["cost_at_300"] == curve[300] and out["precond_rollouts"] == 11
    assert np.isnan(_precond_counts(opt, curve[:300], 3.0, {"n_samples": 4})["cost_at_300"])  # 299 iterations
    assert _precond_counts(opt, curve[:301], 3.0, {"n_samples": 4})["cost_at_300"] == curve[300]


def test_seed_stats_per_decoder_seed():
    from iocgym.benchmarks.allegro_decoding import _seed_stats

    a = SimpleNamespace(history_={"cost_at_mean": [10.0, 4.0, 6.0, 1.2, 0.9, 1.0]}, cost_=0.9, n_iter_=5)
    b = SimpleNamespace(history_={"cost_at_mean": [100.0, 50.0, 12.0, 10.4, 10.0]}, cost_=10.0, n_iter_=4)
    out = _seed_stats([(a, 0.5), (b, 2.0)])
    # a: within 5 % of 1.0 only from index 5 (0.9 is 10 % off), below 1.45 from index 3;
    # b: within 0.5 of 10 from index 3, below 100 - 0.95 * 90 = 14.5 from index 2
    assert out == {"final_cost": [0.9, 10.0], "iters_to_5pct": [5.0, 3.0], "iters_to_95pct_drop": [3.0, 2.0],
                   "ms_per_iter": [100.0, 500.0]}


def test_executed_trace_rmse_is_the_euclidean_rms_of_the_pen_offset():
    """exec_rmse: RMS over the executed steps of the Euclidean distance between the pen trace (from
    where the settled start is) and the decoded path; a pen that lands 3 mm right and 4 mm up of
    every target is 5 mm off."""
    from iocgym.benchmarks.allegro_decoding import _execute

    T, n_exec = 11, 25
    phase = np.linspace(0.0, 1.0, T)
    joints = np.stack([0.01 * np.sin(3 * phase + j) for j in range(12)], axis=1)
    decoded = np.column_stack([joints[:, 0], joints[:, 1], np.zeros(T)])  # kappa = the first two joints
    opt = SimpleNamespace(task_trajectory_=decoded, trajectory_=joints, phase_=phase)

    class Hand:
        def reset(self, seed=None, options=None):
            self.k, self.q = 0, None

        def joints_to_action(self, q):
            return np.array(q, dtype=float)

        def step(self, action):
            self.k += 1
            self.q = action
            return None, 0.0, False, False, {"contact": self.k % 5 != 0}

        def pen_tip_position(self):
            off = np.array([0.003, 0.004]) if self.k > 30 else np.zeros(2)  # after the 30 settling steps
            return np.array([self.q[0] + off[0], self.q[1] + off[1], 0.0])

        def render(self):
            return "frame"

    am = SimpleNamespace(reference_qpos=lambda: np.zeros(16))
    trace, contact, frames, rmse = _execute(Hand(), am, np.arange(12), joints[0], opt, n_exec, seed=0)
    assert trace.shape == (n_exec, 2) and len(contact) == n_exec
    assert rmse == pytest.approx(0.005, rel=1e-9)
    assert np.mean(contact) == pytest.approx(sum((31 + k) % 5 != 0 for k in range(n_exec)) / n_exec)


# ============================================================================ handwriting-adaptation


def test_path_distance_is_the_mean_pointwise_distance_after_arc_resampling():
    """From the origin to (1, 0) and to (1, 1), each sampled unevenly (one point repeated): at arc
    fraction u the points are (u, 0) and (u, u), u apart, so the mean over 64 equally spaced u in
    [0, 1] is 1/2 (their RMS distance would be 0.58)."""
    from iocgym.benchmarks.handwriting_adaptation import path_distance

    a = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.0], [0.15, 0.0], [1.0, 0.0]])
    b = np.array([[0.0, 0.0], [0.7, 0.7], [1.0, 1.0]])
    assert path_distance(a, b) == pytest.approx(0.5, rel=1e-12)
    assert path_distance(b, a) == path_distance(a, b) and path_distance(a, a[::-1][::-1]) == 0.0


def test_initial_model_is_the_smallest_then_heaviest_leaf_holding_the_sample():
    from iocgym.benchmarks.handwriting_adaptation import _initial_model

    members = np.zeros((4, 6), bool)
    members[0, [0, 1, 2, 3]] = True  # size 4
    members[1, [2, 3]] = True  # size 2, weight 0.3
    members[2, [2, 5]] = True  # size 2, weight 0.6
    members[3, [1]] = True  # does not hold sample 2
    weights = np.array([0.9, 0.3, 0.6, 1.0])
    assert _initial_model(members, weights, 2) == 2
    assert _initial_model(members, weights, 1) == 3


def test_toward_direction_picks_the_farthest_other_style_that_followed_the_plan():
    """Among models of other styles that stayed within the history tolerance of the plan, the one
    farthest from it at the push's end; the unit direction points from the plan to it there. With
    none within the tolerance, the closest one's history decides."""
    from iocgym.benchmarks.handwriting_adaptation import _toward_direction

    H = 6
    plan = np.column_stack([np.linspace(0, 1, H), np.zeros(H)])
    means = np.repeat(plan[None], 5, axis=0)
    means[1, 4] += [0.0, 0.9]  # same style as the plan: never chosen
    means[2, 4] += [0.0, 0.3]  # other style, followed the plan, 0.3 away at i1
    means[3, 4] += [0.3, -0.4]  # other style, followed the plan, 0.5 away at i1
    means[4, :3] += [0.0, 0.5]  # other style, left the plan before the push (history 0.5)
    means[4, 4] += [0.0, 2.0]
    styles = np.array([0, 0, 1, 1, 2])
    u, j = _toward_direction(means, styles, 0, 2, 4, history_tol=0.01)
    assert j == 3
    np.testing.assert_allclose(u, [0.6, -0.8], atol=1e-12)
    # no other-style model within the tolerance: the one closest to the plan's history is the only choice
    means[2:4, :3] += [0.0, 0.05]
    means[4, :3] = plan[:3] + [0.0, 0.02]
    u, j = _toward_direction(means, styles, 0, 2, 4, history_tol=1e-3)
    assert j == 4
    np.testing.assert_allclose(u, [0.0, 1.0], atol=1e-12)


def test_style_weights_sum_the_belief_of_each_style():
    from iocgym.benchmarks.handwriting_adaptation import _style_weights

    belief = np.array([[0.5, 0.2, 0.3, 0.0], [0.1, 0.1, 0.1, 0.7]])
    np.testing.assert_allclose(_style_weights(belief, np.array([1, 0, 1, 2]), 3), [[0.2, 0.8, 0.0], [0.1, 0.2, 0.7]])


# ============================================================================ handwriting-synthesis


def test_two_sample_test_scores_every_sample_out_of_fold_with_writers_round_robin():
    """Every sample gets an out-of-fold prediction (a perfectly separable pair of sets is told apart
    everywhere: accuracy exactly 1), and the real writers go to the folds whole, round-robin in
    sorted order (k = min(n_splits, writers) folds)."""
    from iocgym.benchmarks.handwriting_synthesis import two_sample_test

    rng = np.random.default_rng(0)
    writers = np.repeat(["w0", "w1", "w2", "w3"], 10)
    X_real = rng.normal(size=(40, 3))
    X_gen = rng.normal(size=(40, 3)) + 50.0
    labels = np.array(["a", "b"] * 20)
    y, correct, _, fold = two_sample_test(X_real, X_gen, labels, labels, seed=0, n_splits=3, groups_real=writers)
    assert correct.all() and np.array_equal(y, np.r_[np.zeros(40), np.ones(40)])
    np.testing.assert_array_equal(fold[:40], np.repeat([0, 1, 2, 0], 10))
    assert set(fold[40:]) == {0, 1, 2}


def test_writer_bootstrap_resamples_each_side_apart():
    """Real side: two writers, one read perfectly and one never (50 characters each); generated side:
    100 single characters, all read. Resampling each side apart, the real side's draws give 100, 50
    or 0 hits (probabilities 1/4, 1/2, 1/4) next to a constant 100 of 100: pooled rates 1, 0.75, 0.5,
    so the 95 % percentile interval is exactly [0.5, 1]."""
    from iocgym.benchmarks.handwriting_synthesis import writer_bootstrap_interval

    correct = np.r_[np.ones(50), np.zeros(50), np.ones(100)].astype(bool)
    y = np.r_[np.zeros(100, int), np.ones(100, int)]
    groups = np.r_[np.repeat(["a", "b"], 50), np.arange(100).astype(str)]
    assert writer_bootstrap_interval(correct, y, groups, seed=0) == (0.5, 1.0)


def test_kinematic_features_of_closed_form_strokes():
    """Stroke 1: s(t) = (2, 1) x(t) with x = t - sin(2 pi t) / (2 pi) on t in [0, 2] (speed
    sqrt(5) (1 - cos 2 pi t): two speed peaks, extents 2:1, normalized speed with quantiles
    1 - cos(pi p)); stroke 2 a bell-shaped unit move (one speed peak) over 1 s. Feature layout:
    counts, duration, extents, their ratio, peaks per second, turning, then mean / sd / max / q10 /
    q50 / q90 of speed, acceleration, log jerk and turning, then 7 numbers per stroke."""
    from iocgym.benchmarks._handwriting_features import kinematic_features

    t = np.linspace(0.0, 2.0, 201)
    x = t - np.sin(2 * np.pi * t) / (2 * np.pi)
    s1 = np.column_stack([2 * x, x])
    t2 = np.linspace(0.0, 1.0, 51)
    s2 = np.column_stack([(1 - np.cos(np.pi * t2)) / 2, np.full(51, 3.0)])
    f = kinematic_features([s1, s2], [t, t2])
    assert f[0] == 2 and f[1] == 252 and f[2] == pytest.approx(3.0)
    ext = np.ptp(np.vstack([s1, s2]), axis=0)
    assert f[3] == pytest.approx(ext[0]) and f[4] == pytest.approx(ext[1]) and f[5] == pytest.approx(ext[0] / ext[1])
    assert f[6] == pytest.approx(3 / 3.0)  # three speed peaks (two in stroke 1, one in stroke 2) in 3 s
    per_stroke = f[32:].reshape(3, 7)
    np.testing.assert_allclose(per_stroke[0], [0, 0, 4, 2, np.hypot(4, 2), 2.0, 201], atol=1e-9)
    np.testing.assert_allclose(per_stroke[1], [0, 3, 1, 3, 1.0, 1.0, 51], atol=1e-9)
    np.testing.assert_array_equal(per_stroke[2], 0.0)
    # one stroke alone: its normalized speed 1 - cos(2 pi t) (mean 1) over the samples
    f1 = kinematic_features([s1], [t])
    speed = 1 - np.cos(2 * np.pi * t)
    q = [1 - np.cos(np.pi * p) for p in (0.1, 0.5, 0.9)]
    np.testing.assert_allclose(f1[8:14], [1.0, np.sqrt(0.5), 2.0, *q], atol=0.01)
    assert f1[8 + 5] == pytest.approx(np.quantile(speed / speed.mean(), 0.9), abs=0.01)


def test_a_constant_speed_stroke_has_no_speed_peaks():
    """A straight stroke at constant speed had counted 12 peaks per second (floating-point ripples
    of the speed); a stroke with two humps of speed has exactly 2."""
    from iocgym.benchmarks._handwriting_features import kinematic_features

    t = np.linspace(0.0, 1.0, 51)
    line = np.column_stack([np.linspace(0.0, 1.0, 51), np.zeros(51)])
    assert kinematic_features([line], [t])[6] == 0.0
    x = t - np.sin(4 * np.pi * t) / (4 * np.pi)  # speed 1 - cos(4 pi t): maxima at t = 1/4 and 3/4
    assert kinematic_features([np.column_stack([x, np.zeros(51)])], [t])[6] == 2.0


def test_kinematic_acceleration_uses_the_sample_times():
    """Constant acceleration sampled at uneven times: |a| / mean speed = 1 / mean(t) at every
    interior sample (x = t^2 along (2, 1)), whatever the spacing."""
    from iocgym.benchmarks._handwriting_features import kinematic_features

    t = 2.0 * np.linspace(0.0, 1.0, 101) ** 1.5
    s = np.column_stack([2 * t**2, t**2])
    f = kinematic_features([s], [t])
    v = np.hypot(2, 1) * 2 * t
    v[0], v[-1] = np.hypot(2, 1) * t[1], np.hypot(2, 1) * (t[-1] + t[-2])  # one-sided at the ends
    assert f[14 + 4] == pytest.approx(np.hypot(2, 1) * 2 / v.mean(), rel=0.02)  # the median of |a| / mean speed


# ============================================================================ kuka-impedance


def test_deviation_metrics_peak_and_settle_time():
    """Peak distance from the unpushed run from the push onset on, and the time from the onset until
    it stays within the tolerance (n/a when it is still outside at the end, 0 when never outside)."""
    from iocgym.benchmarks.kuka_impedance import _deviation_metrics

    free = np.zeros((10, 2))
    pushed = free.copy()
    pushed[4:9, 1] = [2.0, 4.0, 3.0, 1.0, 0.5]
    assert _deviation_metrics(pushed, free, 4, 0.1, 1.5) == (4.0, pytest.approx(0.3))  # last outside: onset + 2
    pushed[9, 1] = 2.0
    peak, settle = _deviation_metrics(pushed, free, 4, 0.1, 1.5)
    assert peak == 4.0 and np.isnan(settle)
    assert _deviation_metrics(free, free, 4, 0.1, 1.5) == (0.0, 0.0)
    assert _deviation_metrics(pushed[:8], free, 4, 0.1, 1.5) == (4.0, pytest.approx(0.3))  # the shorter run


def test_push_phases_are_the_stiffest_and_softest_radial_points_inside_the_window():
    from iocgym.benchmarks.kuka_impedance import _push_phases

    k = np.full(101, 500.0)
    k[5], k[95] = 5000.0, 1.0  # extremes outside [0.15, 0.85] do not count
    k[40], k[70] = 900.0, 100.0
    assert _push_phases(k) == {"agree": pytest.approx(0.4), "vary": pytest.approx(0.7)}


class _FakeKukaEnv:
    """KukaLetterWriting-v0's rollout interface: the pen lands ``tip_off`` from the reference the
    policy leads to (the step's reference sample), the env's target is ``target_off`` from it, and
    a push moves the pen by a scripted distance (mm) along the path normal from its onset."""

    profiles = {"radial": [2.0, 4.0, 3.0, 1.0, 0.5], "tangential": [3.0] * 100}

    def __init__(self, reference, n_steps):
        self.reference, self.n_steps, self.unwrapped = reference, n_steps, self
        self.tip_off, self.target_off = np.array([0.001, 0.0]), np.array([0.0, 0.002])

    def reset(self, seed=None, options=None):
        self._t, self.pushes = 0, options["perturbation"]
        return np.zeros(3), {}

    def step(self, action):
        k = self._t
        self._t += 1
        tip = self.reference[k + 1] + self.tip_off
        if self.pushes:
            p = self.pushes[0]
            start = int(round(p["phase"] * self.n_steps))
            prof = self.profiles[p["direction"]]
            if 0 <= k - start < len(prof):
                tip = tip + 1e-3 * prof[k - start] * np.array([0.0, 1.0])
        info = {"tip": tip, "target": self.reference[k + 1] + self.target_off, "in_contact": k % 4 != 0,
                "normal_force": 1.0}
        return np.zeros(3), 0.0, self._t >= self.n_steps, False, info

    def render(self):
        return None


def test_policy_cell_rows_tracking_peak_settle_contact_and_stiffness_along_the_push(monkeypatch):
    """One policy on one letter: unpushed RMSE to the env's target and to the policy's own reference
    (the sample it leads to), contact fraction, and for each push the peak deviation (mm) and settle
    time against the unpushed run and the stiffness along the push (normal for radial pushes,
    tangent for tangential ones) read from the policy's K."""
    from iocgym.benchmarks.kuka_impedance import _run_policy_cell

    n_steps, dt, theta = 20, 0.05, np.radians(30.0)
    tangent = np.array([np.cos(theta), np.sin(theta)])
    reference = np.arange(n_steps + 1)[:, None] * 1e-3 * tangent
    Rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    K = Rot @ np.diag([800.0, 200.0]) @ Rot.T  # 800 N/m along the path, 200 across it
    policy = SimpleNamespace(act=lambda obs: np.zeros(2), stiffness_=None, reference_=reference,
                             command=lambda phase: (None, K))
    made = []

    def make(agent, **kw):
        made.append((agent, kw.get("stiffness")))
        return policy

    radial = np.full(101, 500.0)
    radial[40], radial[70] = 900.0, 100.0  # agree at phase 0.4 (step 8), vary at 0.7 (step 14)
    schedule = SimpleNamespace(reference_=reference, radial_stiffness=lambda: radial)
    rows, traces = [], {}
    _run_policy_cell(_FakeKukaEnv(reference, n_steps), make, "constant-low", "G", schedule, {}, None, 1 / n_steps, 0.1,
                     ["radial", "tangential"], 10.0, 0.2, 1.5e-3, n_steps, dt, 0, 100.0, 1000.0, rows, traces)
    assert made == [("constant-low", 100.0)]
    by = {r["push"]: r for r in rows}
    assert set(by) == {"none", "agree-radial", "agree-tangential", "vary-radial", "vary-tangential"}
    assert by["none"]["rmse (mm)"] == pytest.approx(np.hypot(1.0, 2.0))
    assert by["none"]["ref rmse (mm)"] == pytest.approx(1.0)
    assert by["none"]["contact"] == pytest.approx(15 / 20)
    for where, start in (("agree", 8), ("vary", 14)):
        r = by[f"{where}-radial"]
        assert r["phase"] == pytest.approx(start / n_steps)
        assert r["peak dev (mm)"] == pytest.approx(4.0) and r["settle (s)"] == pytest.approx(3 * dt)
        assert r["k push (N/m)"] == pytest.approx(200.0)
        err = np.hypot(1.0, np.array([2.0] * n_steps) - np.r_[np.zeros(start), _FakeKukaEnv.profiles["radial"],
                                                                 np.zeros(n_steps - start - 5)])
        assert r["rmse (mm)"] == pytest.approx(np.sqrt(np.mean(err**2)))
        t = by[f"{where}-tangential"]
        assert t["peak dev (mm)"] == pytest.approx(3.0) and np.isnan(t["settle (s)"])
        assert t["k push (N/m)"] == pytest.approx(800.0)


# ============================================================================ letter-encoding


def test_axis_alignment_median_angle_over_anisotropic_steps():
    """Ellipse major axes at 5, 10 and 70 deg to a path along x: angles to the Frenet frame 5, 10
    and 20 (median 10, not the mean 11.7), one of three nearer the normal; a circular step is left out."""
    from iocgym.benchmarks.letter_encoding import axis_alignment

    demos = np.stack([np.column_stack([np.arange(4.0), np.full(4, off)]) for off in (-1.0, 0.0, 1.0)])
    covs = []
    for deg in (5.0, 10.0, 70.0):
        a = np.radians(deg)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        covs.append(R @ np.diag([4.0, 1.0]) @ R.T)
    covs.append(np.eye(2))  # ratio 1: no axis
    angle, normal = axis_alignment(demos.mean(axis=0), np.array(covs), demos)
    assert angle == pytest.approx(10.0) and normal == pytest.approx(1 / 3)


class _MeanModel:
    """A trajectory model with log-likelihood -sum (x - mean of the fitted demos)^2."""

    def fit(self, X):
        self.mean_ = X.mean(axis=0)
        self.reference_ = self.mean_ + np.array([3.0, 4.0])
        self.n_fit_ = len(X)
        return self

    def log_likelihood(self, X):
        return -np.sum((np.asarray(X) - self.mean_) ** 2, axis=(1, 2))


def test_held_out_nll_is_leave_one_out_per_time_step(monkeypatch, tmp_path):
    """letter-encoding's nll_heldout: fold f fits on the other demonstrations and scores demo f, in
    nats per time step, averaged over the folds; nll_train scores the fold's own training demos."""
    from iocgym.benchmarks import letter_encoding as le

    monkeypatch.setattr(le, "_make", lambda name, quick, seed, overrides, agent_kw=None: _MeanModel())
    T = 5
    offsets = [0.0, 1.0, 7.0, 2.0, 3.0, 4.0, 10.0]
    X = np.stack([np.column_stack([np.arange(T) + o, np.full(T, o * o / 10)]) for o in offsets])
    n_folds = 3
    held, train = [], []
    for f in range(n_folds):
        rest = [X[i] for i in range(7) if i != f]
        mean = sum(rest) / 6
        held.append(float(np.sum((X[f] - mean) ** 2)) / T)
        train.append(sum(float(np.sum((x - mean) ** 2)) for x in rest) / 6 / T)
    assert np.median(held) != pytest.approx(np.mean(held))
    kwargs = {"agent": "fake", "letter": "G", "X": X, "seeds": np.arange(n_folds + 1), "n_folds": n_folds,
              "overrides": {}, "agent_kw": {}, "opts": {}, "dt_default": 0.01,
              "config": BenchmarkConfig(out=tmp_path, progress=False)}
    params = inspect.signature(le._fit_and_score).parameters  # agent_kw: newer versions only
    row, model = le._fit_and_score(**{k: v for k, v in kwargs.items() if k in params})
    assert model.n_fit_ == 7
    assert row["nll_heldout"] == pytest.approx(np.mean(held), rel=1e-12)
    assert row["nll_heldout_std"] == pytest.approx(np.std(held), rel=1e-12)
    assert row["nll_train"] == pytest.approx(np.mean(train), rel=1e-12)
    assert row["ref_rmse_mm"] == pytest.approx(5.0)  # the reference 3 mm x 4 mm off the demo mean


# ============================================================================ pendulum


def test_trajectory_error_averages_the_predicted_steps_not_the_shared_start():
    """Both trajectories start at the same x0 (step 0 is given, not predicted): the error is the mean
    over the n_steps predicted states of the wrapped distance."""
    from iocgym.benchmarks.pendulum import trajectory_error

    truth = np.zeros((2, 3, 2))
    pred = np.zeros((2, 3, 2))
    truth[:, :, 0] = 0.1
    pred[:, 0, 0] = 0.1  # the shared start
    pred[0, 1:, 0] = 2 * np.pi - 0.1  # 0.2 apart across the angle cut
    pred[1, 1:, 0] = 0.4
    pred[1, 1:, 1] = 0.4  # (0.3, 0.4): 0.5 apart
    assert trajectory_error(pred, truth) == pytest.approx((0.2 + 0.2 + 0.5 + 0.5) / 4)


def test_greedy_rollout_against_brute_force():
    """u_t = argmin over the evenly spaced torques in [-max, max] of V(step(x_t, u)); a NaN value is
    never chosen."""
    from iocgym.benchmarks.pendulum import greedy_rollout

    def step(X, U):
        return np.asarray(X, float) + np.column_stack([np.zeros(len(X)), np.asarray(U, float).reshape(-1)])

    def value(X):
        v = (X[:, 1] - 1.3) ** 2
        return np.where(X[:, 1] < -0.5, np.nan, v)

    model = SimpleNamespace(max_torque=2.0, step=step)
    x0 = np.array([[0.0, 0.0], [0.0, 3.0]])
    out = greedy_rollout(model, value, x0, n_steps=3, n_candidates=5)
    torques = [-2.0, -1.0, 0.0, 1.0, 2.0]
    for i, x in enumerate(x0):
        path = [x]
        for _ in range(3):
            scores = [value(step(path[-1][None], np.array([[u]])))[0] for u in torques]
            scores = [math.inf if math.isnan(s) else s for s in scores]
            u = torques[scores.index(min(scores))]
            path.append(step(path[-1][None], np.array([[u]]))[0])
        np.testing.assert_allclose(out[i], path)
    np.testing.assert_allclose(out[:, -1, 1], [1.0, 1.0])


# ============================================================================ env-speed


def test_env_speed_ratio_is_the_median_of_the_per_round_ratios(monkeypatch, tmp_path):
    """env / Pusher-v5 steps per second, round by round, the median over the rounds (not the ratio
    of medians, not the mean); warm-up rounds are not counted; Pusher runs at the env's frame_skip."""
    import gymnasium

    from iocgym.benchmarks import env_speed

    class Env:
        def __init__(self, rates, frame_skip):
            self.rates, self.unwrapped = list(rates), SimpleNamespace(frame_skip=frame_skip, dt=0.01)
            self.action_space = SimpleNamespace(seed=lambda s: None, sample=lambda: 0.0)

        def close(self):
            """Nothing to release: the fake holds no simulation."""

    made = {}

    def make(env_id, disable_env_checker=True, frame_skip=None):
        if env_id == env_speed.PUSHER:
            made["pusher_skip"] = frame_skip
            return Env([1e6, 50.0, 200.0, 400.0], frame_skip)
        return Env([1e6, 100.0, 300.0, 200.0], 5)

    monkeypatch.setattr(gymnasium, "make", make)
    monkeypatch.setattr(env_speed, "steps_per_second", lambda env, actions, seed: env.rates.pop(0))
    res = env_speed.run(BenchmarkConfig(out=tmp_path, quick=True, progress=False,
                                        options={"steps": 4, "repeats": 3, "envs": "iocgym/InvertedPendulum-v0"}))
    (row,) = res.rows
    assert made["pusher_skip"] == 5
    assert row["ratio"] == pytest.approx(1.5)  # rounds 100/50, 300/200, 200/400
    assert row["steps/s"] == 200.0 and row["Pusher-v5 steps/s"] == 200.0 and row["ratio range"] == "0.5-2"


def test_an_execution_whose_pen_goes_through_the_paper_is_scored_up_to_there():
    """The Allegro env now refuses steps after termination: the execution stops at it and scores
    the steps written (it had stepped on)."""
    from iocgym.benchmarks.allegro_decoding import _execute

    T, n_exec = 11, 25
    phase = np.linspace(0.0, 1.0, T)
    joints = np.stack([0.01 * np.sin(3 * phase + j) for j in range(12)], axis=1)
    opt = SimpleNamespace(task_trajectory_=np.column_stack([joints[:, 0], joints[:, 1], np.zeros(T)]),
                          trajectory_=joints, phase_=phase)

    class Hand:  # ends its episode at the 10th executed step (after 30 settling steps)
        def reset(self, seed=None, options=None):
            self.k, self.q = 0, None

        def joints_to_action(self, q):
            return np.array(q, dtype=float)

        def step(self, action):
            assert self.k < 40, "stepped after termination"
            self.k += 1
            self.q = action
            return None, 0.0, self.k == 40, False, {"contact": True}

        def pen_tip_position(self):
            return np.array([self.q[0], self.q[1], 0.0])

        render = staticmethod(lambda: "frame")

    am = SimpleNamespace(reference_qpos=lambda: np.zeros(16))
    trace, contact, frames, rmse = _execute(Hand(), am, np.arange(12), joints[0], opt, n_exec, seed=0)
    assert trace.shape == (10, 2) and len(contact) == 10 and rmse == pytest.approx(0.0, abs=1e-12)
