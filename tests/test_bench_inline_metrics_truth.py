"""Truth tests of the per-episode metrics of ``handwriting-adaptation`` (4.7.3.1, Fig. 4.18) and
the two-sample table row of ``handwriting-synthesis`` (4.7.2.2): closed forms, hand-counted small
cases and exact enumeration of the bootstrap, on synthetic inputs (no data needed)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from iocgym.benchmarks.handwriting_adaptation import (_style_weights, episode_metrics, force_window, plan_at_steps,
                                                      recognize, spring_force, switch_count)
from iocgym.benchmarks.handwriting_synthesis import two_sample_row

Z95 = 1.959964


# ---------------------------------------------------------------------- handwriting-adaptation
def test_force_window_hand_computed():
    # 600 steps of 10 ms, push at phase 0.25 for 0.5 s, measured until 0.5 s after: steps 150..249
    assert force_window(0.25, 600, 600, 0.01, 0.5) == (150, 250)
    assert force_window(0.95, 600, 600, 0.01, 0.5) == (570, 600)  # clipped at the end
    assert force_window(0.25, 160, 600, 0.01, 0.5) == (150, 160)  # an episode that ended early
    assert force_window(0.25, 100, 600, 0.01, 0.5) == (150, 100)  # ended before the push: empty
    assert force_window(None, 437, 600, 0.01, 0.5) == (0, 437)
    assert force_window(0.5, 400, 400, 0.01, 0.2, tail=0.0) == (200, 220)


def test_plan_at_steps_linear_plan_closed_form():
    # a plan linear in the phase: after step i (phase (i + 1) / n_steps) it is a + (i + 1) / n_steps b
    a, b = np.array([0.01, -0.02]), np.array([0.3, 0.1])
    plan = a + np.linspace(0.0, 1.0, 13)[:, None] * b
    n_steps = 40
    want = a + (np.arange(1, n_steps + 1) / n_steps)[:, None] * b
    assert np.allclose(plan_at_steps(plan, n_steps, n_steps), want, atol=1e-15)
    assert np.allclose(plan_at_steps(plan, 7, n_steps), want[:7], atol=1e-15)  # an early end keeps the phase


def test_plan_at_steps_is_the_policys_reference_one_step_ahead():
    # a kinematic pen exactly on the unpushed policy's reference deviates 0 from the plan
    from iocgym.agents.style_adaptation import StyleAdaptationPolicy, TrajectoryStyleEnsemble

    rng = np.random.default_rng(0)
    s = np.linspace(0.0, 1.0, 21)
    curve = np.stack([np.sin(3 * s), s**2], axis=1) * 0.05
    X = curve + rng.normal(0.0, 1e-3, (9, 21, 2))
    ens = TrajectoryStyleEnsemble(n_estimators=2, min_samples_leaf=3, random_state=0).fit(X)
    n_steps = 57
    pol = StyleAdaptationPolicy(ens, transition="identity", phase_lead=1.0 / n_steps, encoder=lambda x, *a: x)
    pol.reset(0)
    obs = np.zeros(22)
    for t in range(n_steps):
        obs[21] = t / n_steps
        pol.act(obs)
    assert np.allclose(plan_at_steps(ens.means_[0], n_steps, n_steps), np.array(pol.reference_history_), atol=1e-15)


def test_spring_force_switches_and_style_weights_by_hand():
    tip = np.zeros((3, 2))
    ref = np.array([[0.003, 0.004], [0.0, 0.0], [-0.006, 0.008]])
    assert np.allclose(spring_force(ref, tip, 500.0), [2.5, 0.0, 5.0])  # 3-4-5 triangles
    assert switch_count(np.array([3, 3, 5, 5, 3, 7, 7])) == 3
    assert switch_count(np.array([2])) == 0
    rng = np.random.default_rng(1)
    belief = rng.dirichlet(np.ones(5), size=4)
    model_style = np.array([2, 0, 2, 1, 0])
    W = _style_weights(belief, model_style, 4)
    brute = np.array([[sum(belief[t, k] for k in range(5) if model_style[k] == s) for s in range(4)] for t in range(4)])
    assert np.allclose(W, brute) and np.allclose(W[:, 3], 0.0) and np.allclose(W.sum(axis=1), 1.0)


def _straight_plan(h: int = 11) -> np.ndarray:
    return np.stack([np.linspace(0.0, 0.1, h), np.zeros(h)], axis=1)


def test_episode_metrics_unpushed_closed_forms():
    n_steps, K = 40, 500.0
    plan = _straight_plan()
    tip = plan_at_steps(plan, n_steps, n_steps)  # x = 0.1 (i + 1) / n_steps, on the plan
    ref = tip + [0.003, -0.004]
    offsets = np.array([[0.0, 0.02], [0.005, 0.0], [-0.01, 0.01]])
    demos = tip[None] + offsets[:, None]  # translates: their distance is the offset's length
    mode = np.array([4] * 10 + [1] * 30)
    m = episode_metrics(tip, ref, mode, plan, demos, K, force_window(None, n_steps, n_steps, 0.01, 0.5), n_steps, False)
    assert m["nearest"] == 1 and m["d human"] == pytest.approx(0.005, abs=1e-12)
    # the pen path starts one step in: resampled, tip(g) - plan(g) = 0.1 (1 - g) / n_steps, mean 0.05 / n_steps
    assert m["d plan"] == pytest.approx(0.05 / n_steps, rel=1e-9)
    assert m["peak force"] == pytest.approx(K * 0.005) and m["mean force"] == pytest.approx(K * 0.005)
    assert np.isnan(m["peak dev"])
    assert (m["mode before"], m["mode after"], m["switches"]) == (4, 1, 1)


def test_episode_metrics_pushed_window_by_hand():
    n_steps, K, dt = 40, 400.0, 0.05
    plan = _straight_plan()
    on_plan = plan_at_steps(plan, n_steps, n_steps)
    window = force_window(0.25, n_steps, n_steps, dt, 0.2, tail=0.1)  # steps 10..15
    assert window == (10, 16)
    tip = on_plan.copy()
    tip[11:14, 1] = [0.004, 0.01, 0.006]  # pushed off the plan
    tip[30, 1] = 0.05  # outside the window: not counted
    ref = tip.copy()
    ref[10:12] += [0.006, 0.008]  # 0.01 m from the pen on two of the six window steps
    ref[20] += [1.0, 0.0]  # outside the window
    mode = np.array([0] * 10 + [3] * 2 + [2] * 28)  # the push starts at step 10: model 3 is followed then
    m = episode_metrics(tip, np.vstack([ref, ref[-1:]]), mode, plan, tip[None], K, window, n_steps, True)
    assert m["peak dev"] == pytest.approx(0.01, abs=1e-15)
    assert m["peak force"] == pytest.approx(K * 0.01) and m["mean force"] == pytest.approx(K * 0.01 * 2 / 6)
    assert (m["mode before"], m["mode after"], m["switches"]) == (3, 2, 2)
    assert m["nearest"] == 0 and m["d human"] == pytest.approx(0.0, abs=1e-15)


def test_episode_metrics_short_episode_reads_the_plan_at_its_true_phase():
    """An episode that ends early (30 of 40 steps, e.g. the pen lifted too long) with a push inside it:
    the plan is read at phase (i + 1) / n_steps, not stretched over the 30 steps it lasted. The pen
    on the straight plan at that phase (x = 0.1 (i + 1) / 40, closed form) deviates by 0 except where
    pushed; reading the plan over 30 steps would put it up to 0.1 / 4 m off."""
    n, n_steps = 30, 40
    plan = _straight_plan()
    tip = np.stack([0.1 * np.arange(1, n + 1) / n_steps, np.zeros(n)], axis=1)
    tip[12, 1] = 0.003  # the push moves the pen 3 mm off the plan
    window = force_window(0.25, n, n_steps, 0.05, 0.2, tail=0.1)
    assert window == (10, 16)
    m = episode_metrics(tip, tip, np.zeros(n, int), plan, tip[None], 500.0, window, n_steps, True)
    assert m["peak dev"] == pytest.approx(0.003, abs=1e-12)


def test_episode_metrics_episode_ended_before_the_push():
    n_steps = 40
    plan = _straight_plan()
    tip = plan_at_steps(plan, 8, n_steps)
    m = episode_metrics(tip, tip, np.zeros(8, int), plan, tip[None], 500.0,
                        force_window(0.5, 8, n_steps, 0.01, 0.1), n_steps, True)
    assert np.isnan(m["peak force"]) and np.isnan(m["mean force"]) and np.isnan(m["peak dev"])
    assert m["mode before"] == 0 and m["d human"] == pytest.approx(0.0, abs=1e-15)


def test_recognize_reads_the_most_probable_class_and_the_d_column():
    from iocgym.benchmarks.handwriting_adaptation import letter_features

    path = np.stack([np.linspace(0.0, 0.1, 30), np.sin(np.linspace(0.0, 3.0, 30)) * 0.05], axis=1)

    class Fixed:
        classes_ = np.array(["O", "D", "B"])

        def predict_proba(self, X):
            assert np.array_equal(X, letter_features(path)[None])
            return np.array([[0.5, 0.3, 0.2]])

    assert recognize(Fixed(), path) == ("O", 0.3)
    assert recognize(Fixed(), path, letter="B") == ("O", 0.2)


# ---------------------------------------------------------------------- handwriting-synthesis
def _wilson_by_roots(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson interval as the roots p of (k/n - p)^2 = z^2 p (1 - p) / n."""
    ph = k / n
    r = np.sort(np.roots([1 + z * z / n, -(2 * ph + z * z / n), ph * ph]).real)
    return float(r[0]), float(r[1])


def _row(y, correct, labs, groups, labels, seed=0):
    return two_sample_row("gen", "held-out", np.asarray(y), np.asarray(correct, bool), np.asarray(labs),
                          np.asarray(groups), labels, seed, 0.75, 12.5)


def test_two_sample_row_counts_and_wilson_interval():
    y = np.r_[np.zeros(6, int), np.ones(5, int)]
    correct = np.array([1, 0, 1, 1, 0, 1, 1, 1, 0, 1, 1], bool)
    labs = np.array(list("aabbaa") + list("ababa"))
    groups = np.array(["w1", "w1", "w2", "w2", "w3", "w3", "0", "1", "2", "3", "4"])
    row, per_char, (wlo, whi) = _row(y, correct, labs, groups, ["a", "b"])
    assert row["n"] == 11 and row["two-sample accuracy"] == pytest.approx(8 / 11)
    assert (wlo, whi) == pytest.approx(_wilson_by_roots(8, 11), abs=1e-12)
    assert row["recognizer accuracy"] == 0.75 and row["fit (s)"] == 12.5
    assert (row["generator"], row["compared with"]) == ("gen", "held-out")
    by = {r["label"]: r for r in per_char}
    assert (by["a"]["n"], by["a"]["accuracy"]) == (7, pytest.approx(4 / 7))  # a: 1,0,0,1 | 1,0,1
    assert (by["b"]["n"], by["b"]["accuracy"]) == (4, 1.0)  # b: 1,1 | 1,1


def test_two_sample_row_interval_is_a_point_when_every_draw_has_one_rate():
    # every real writer half right (equal sizes), every generated sample right: each bootstrap draw
    # pools 10 real samples, 5 right, and 6 generated, all right: rate 11/16
    y = np.r_[np.zeros(10, int), np.ones(6, int)]
    correct = np.r_[np.tile([True, False], 5), np.ones(6, bool)]
    groups = np.r_[np.repeat(["w1", "w2", "w3", "w4", "w5"], 2), np.arange(6).astype(str)]
    row, _, _ = _row(y, correct, np.full(16, "a"), groups, ["a"])
    assert row["95% CI low"] == pytest.approx(11 / 16, abs=1e-15) and row["95% CI high"] == pytest.approx(11 / 16, abs=1e-15)


def test_two_sample_row_bootstrap_interval_against_exact_enumeration():
    # real: 3 writers of 2, 3 and 5 characters; generated: 4 characters, one group each. All
    # 3^3 4^4 draws of the grouped bootstrap are equally likely: the exact rate distribution.
    sizes, right = [2, 3, 5], [2, 1, 1]
    g_right = [1, 1, 0, 1]
    correct = np.r_[np.concatenate([np.arange(s) < r for s, r in zip(sizes, right)]), np.array(g_right, bool)]
    y = np.r_[np.zeros(10, int), np.ones(4, int)]
    groups = np.r_[np.repeat(["wa", "wb", "wc"], sizes), np.arange(4).astype(str)]
    rates = np.array([(sum(right[i] for i in rd) + sum(g_right[j] for j in gd)) / (sum(sizes[i] for i in rd) + 4)
                      for rd in itertools.product(range(3), repeat=3) for gd in itertools.product(range(4), repeat=4)])
    row, _, _ = _row(y, correct, np.full(14, "a"), groups, ["a"])
    lo, hi = row["95% CI low"], row["95% CI high"]
    tol = 0.012  # > 3 standard errors of a 2.5% tail from 2000 draws
    assert np.mean(rates < lo) <= 0.025 + tol and np.mean(rates <= lo) >= 0.025 - tol
    assert np.mean(rates < hi) <= 0.975 + tol and np.mean(rates <= hi) >= 0.975 - tol


def test_two_sample_row_per_character_and_labels_above_chance():
    # a: read perfectly (interval [1, 1]); b: never; c: no samples; d: each writer half right
    labs = np.array(["a"] * 4 + ["b"] * 4 + ["d"] * 4 + ["a"] * 2 + ["b"] * 2 + ["d"] * 2)
    y = np.r_[np.zeros(12, int), np.ones(6, int)]
    correct = np.r_[np.ones(4, bool), np.zeros(4, bool), [True, False, True, False], [True, True, False, False, True, False]]
    groups = np.r_[np.tile(["w1", "w1", "w2", "w2"], 3), np.arange(6).astype(str)]
    row, per_char, _ = _row(y, correct, labs, groups, ["a", "b", "c", "d"])
    assert row["labels with CI above 0.5"] == "1/4"
    by = {r["label"]: r for r in per_char}
    assert [r["label"] for r in per_char] == ["a", "b", "c", "d"] and all(r["generator"] == "gen" for r in per_char)
    assert (by["a"]["accuracy"], by["a"]["ci_low"], by["a"]["ci_high"]) == (1.0, 1.0, 1.0)
    assert (by["b"]["accuracy"], by["b"]["ci_low"], by["b"]["ci_high"]) == (0.0, 0.0, 0.0)
    assert by["c"]["n"] == 0 and np.isnan(by["c"]["accuracy"]) and np.isnan(by["c"]["ci_low"]) and np.isnan(by["c"]["ci_high"])
    assert by["d"]["n"] == 6 and by["d"]["accuracy"] == pytest.approx(3 / 6) and by["d"]["ci_low"] <= 0.5
    assert row["two-sample accuracy"] == pytest.approx(9 / 18)


def test_two_sample_row_does_not_depend_on_the_sample_order():
    rng = np.random.default_rng(4)
    y = np.r_[np.zeros(40, int), np.ones(40, int)]
    correct = rng.random(80) < 0.6
    labs = rng.choice(list("xyz"), 80)
    groups = np.r_[rng.choice(["w1", "w2", "w3", "w4"], 40), np.arange(40).astype(str)]
    row, per_char, w = _row(y, correct, labs, groups, ["x", "y", "z"], seed=3)
    p = rng.permutation(80)
    row_p, per_char_p, w_p = _row(y[p], correct[p], labs[p], groups[p], ["x", "y", "z"], seed=3)
    assert row_p == row and per_char_p == per_char and w_p == w
