"""Study: what the robot's evidence does during the missed yields R1 H2 and R2 H1.

``geometry.md`` and ``../layout-strata/table.md`` found that the missed yields R1 H2 go with a long
carry from the orange area to mailbox 1, not with how far apart the demonstrator's plans of modes
1 and 2 are, and left the why unmeasured. This study reruns the benchmark unchanged on the held-out
seeds (the committed runs' options, so the same fits and layouts; each traced rollout is checked
against the committed ``rollouts.csv``) and traces, in every Table 4.2 rollout of the yield cells,
the per-step mode costs of eq. 4.16 that the filter used (``cost_history_``), from the start of the
person's pull to the robot's first switch or the person letting go, whichever comes first:

* **gap**: the mean of ``J_R - J_H`` over that window (the evidence for yielding per step; the
  filter needs its sum to beat the prior of ``T``), and the sum itself;
* **gap without the outlier cap**: the same costs recomputed on the same states with
  ``evidence_outlier = None`` (eq. 4.16's Gaussian evidence without the kappa = 4 soft cap);
* **hand from H's and R's reference** (cm): the hand's distance from each mode's predicted
  position (:meth:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy.reference_position`);
* **the person's target from H's and R's reference** (cm): where the person pulls (their own
  timed plan of mode H, ``person_plan``) against the two modes' predicted positions;
* **normalizer gap**: ``J_R - J_H`` evaluated at each mode's own reference position (where its
  Mahalanobis part is about zero), i.e. how much tighter mode H's observation model is than R's.

Successes and misses are compared with a two-sided Mann-Whitney U test, and every feature is
correlated (Spearman) with the carry length orange -> mailbox 1 over the yield rollouts. A second
table gives per seed the fit's clustering ARI, the yields and the person's target's distance
from the prediction of H.

    python docs/mail-delivery/tables/held-out-seeds/yield_evidence.py > yield_evidence.md
    N_PER_MODE=8 python docs/mail-delivery/tables/held-out-seeds/yield_evidence.py > yield_evidence_8.md

(``N_PER_MODE=8``: the fits from 8 demonstrations per mode of ``../more-demos``, the same
layouts.)

About 6 min on 2 cores (six fits, the 60 Table 4.1 and 4.2 rollouts of each seed and 150 more
for seed 0, whose committed run had ``trials_50 = 50``: its Table 4.2 layouts depend on it).
"""
import csv
import os
import re
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu, spearmanr

from iocgym.benchmarks import mail_delivery_tables as bench
from iocgym.benchmarks.common import BenchmarkConfig

HERE = Path(__file__).parent
N_PER_MODE = int(os.environ.get("N_PER_MODE", "4"))
"""Demonstrations per mode of the fit (4, the benchmark's, checks against the committed held-out
runs; 8 against the ``../more-demos`` runs)."""


def runs(n_per_mode: int) -> dict[int, tuple[Path, dict]]:
    """Per held-out seed, the committed ``rollouts.csv`` and the options that reproduce it: the
    benchmark's runs for 4 demonstrations per mode, ``../more-demos`` for 8. Seed 0's committed run
    had ``trials_50 = 50``, which its Table 4.2 layouts depend on."""
    opts = {"trials_50": 0, "gif": False, "baseline_42": False, "n_per_mode": n_per_mode}
    if n_per_mode == 4:
        return {0: (HERE.parent / "rollouts.csv", {**opts, "trials_50": 50}),
                **{s: (HERE / f"seed{s}_rollouts.csv", opts) for s in (3, 4, 5, 6, 7)}}
    if n_per_mode == 8:
        return {s: (HERE.parent / "more-demos" / f"seed{s}" / "rollouts.csv", {**opts, "trials_50": 50 if s == 0 else 0})
                for s in (0, 3, 4, 5, 6, 7)}
    raise ValueError(f"no committed runs for {n_per_mode} demonstrations per mode; 4 or 8 are")


CELLS = ((1, 2), (2, 1))
TRACES: list[dict] = []

_rollout = bench._Controller.rollout


def _traced_rollout(self, env, reset_options, seed, initial_group, record=False):
    """The benchmark's rollout, keeping the states the policy saw and the costs it used."""
    policy, states = self.policy, []
    step = policy.step

    def logged(ee_pos, frames, time, dt):
        states.append((np.array(ee_pos, dtype=float), np.array(frames, dtype=float), float(time)))
        return step(ee_pos, frames, time, dt)

    policy.step = logged
    try:
        r = _rollout(self, env, reset_options, seed, initial_group, record)
    finally:
        del policy.step
    human = reset_options.get("human")
    if human is not None and (reset_options["mode"], human["mode"]) in CELLS:
        TRACES.append({"R": reset_options["mode"], "H": human["mode"], "seed": seed, "r": r, "policy": policy,
                       "states": states, "costs": np.array(policy.cost_history_), "start": human["start"],
                       "layout": reset_options["layout"], "plan": np.asarray(human["plan"])})
    return r


def pull_window(tr: dict) -> np.ndarray:
    """The control steps of a traced rollout from the start of the person's pull to the robot's first
    switch away from its mode R or the person letting go, whichever comes first (at least one)."""
    r = tr["r"]
    followed = np.asarray(r["followed"])
    switched = np.flatnonzero(followed != tr["R"])
    end = min([len(followed)] + ([int(switched[0])] if switched.size else [])
              + ([int(r["let_go_step"])] if r["let_go_step"] is not None else []))
    return np.arange(tr["start"], max(end, tr["start"] + 1))


def window_features(tr: dict) -> dict[str, float]:
    """The evidence features of one traced yield rollout (see the module docstring)."""
    R, H, policy, r = tr["R"], tr["H"], tr["policy"], tr["r"]
    steps = pull_window(tr)
    # cost_history_ starts at the first step with time > 0 (step 1)
    c = tr["costs"][steps - 1]
    kappa = policy.evidence_outlier
    policy.evidence_outlier = None
    try:
        uncapped = np.array([policy.mode_costs(*tr["states"][k]) for k in steps])
    finally:
        policy.evidence_outlier = kappa
    ref = np.array([policy.reference_position(tr["states"][k][1], tr["states"][k][2]) for k in steps])
    hand = np.array([tr["states"][k][0] for k in steps])
    at_ref = np.array([[policy.mode_costs(ref[i, m], tr["states"][k][1], tr["states"][k][2])[m] for m in (R, H)]
                       for i, k in enumerate(steps)])
    plan = tr["plan"][np.minimum(steps, len(tr["plan"]) - 1)]
    o, b1 = tr["layout"].positions[[2, 4], :2]
    return {
        "window (s)": len(steps) * r["dt"],
        "gap J_R - J_H, mean per step": float(np.mean(c[:, R] - c[:, H])),
        "gap, summed over the window": float(np.sum(c[:, R] - c[:, H])),
        "gap without the outlier cap, mean per step": float(np.mean(uncapped[:, R] - uncapped[:, H])),
        "hand from H's reference (cm)": 100 * float(np.mean(np.linalg.norm(hand - ref[:, H], axis=1))),
        "hand from R's reference (cm)": 100 * float(np.mean(np.linalg.norm(hand - ref[:, R], axis=1))),
        "person's target from H's reference (cm)": 100 * float(np.mean(np.linalg.norm(plan - ref[:, H], axis=1))),
        "person's target from R's reference (cm)": 100 * float(np.mean(np.linalg.norm(plan - ref[:, R], axis=1))),
        "normalizer gap J_R(ref_R) - J_H(ref_H)": float(np.mean(at_ref[:, 0] - at_ref[:, 1])),
        "carry orange -> box 1 (cm)": 100 * float(np.linalg.norm(b1 - o)),
    }


def _committed(path: Path) -> dict[tuple[int, int, int], int]:
    with open(path) as fh:
        return {(int(row["robot_mode"]), int(row["person_mode"]), int(row["seed"])): int(row["executed"])
                for row in csv.DictReader(fh) if row["part"] == "Table 4.2" and row["method"] == "Proposed Approach"}


def traced_runs(n_per_mode: int, out_root: Path):
    """Rerun the committed held-out runs of ``n_per_mode`` (:func:`runs`) with the rollouts of
    ``CELLS`` traced; yield per seed ``(seed, traces, mismatches, ari)``: the traced rollouts, how many
    of their outcomes differ from the committed ``rollouts.csv``, and the fit's clustering ARI."""
    bench._Controller.rollout = _traced_rollout
    for seed, (path, options) in runs(n_per_mode).items():
        TRACES.clear()
        config = BenchmarkConfig(out=out_root / f"n{n_per_mode}_seed{seed}", seed=seed,
                                 agents=["adaptive-mode-policy"], progress=False, options=options)
        notes = " ".join(bench.run_tables(config).notes)
        committed = _committed(path)
        mismatch = sum(committed[(tr["R"], tr["H"], tr["seed"])] != tr["r"]["executed"] for tr in TRACES)
        yield seed, list(TRACES), mismatch, float(re.search(r"random trees ([0-9.]+)", notes).group(1))


def main(out_root: Path) -> None:
    feats, ok, mismatch, per_seed = [], [], 0, []
    for seed, traces, wrong, ari in traced_runs(N_PER_MODE, out_root):
        mismatch += wrong
        for tr in traces:
            feats.append({"cell": f"R{tr['R']} H{tr['H']}", "seed": seed, **window_features(tr)})
            ok.append(tr["r"]["executed"] == tr["H"])
        per_seed.append((seed, ari))
        print(f"seed {seed}: {len(traces)} yield rollouts traced", file=sys.stderr, flush=True)
    ok = np.array(ok)
    names = [k for k in feats[0] if k not in ("cell", "seed")]
    print(f"Evidence during the yields R1 H2 and R2 H1, proposed approach fitted on {N_PER_MODE} demonstrations per "
          f"mode, held-out seeds 0 and 3-7 (`yield_evidence.py`): {len(ok)} rollouts, {int(ok.sum())} yielded; {mismatch} traced outcomes differ "
          "from the committed `rollouts.csv`. Window: from the start of the pull to the first switch or the "
          "person letting go. Mann-Whitney U, two-sided; Spearman rho with the carry length over all the "
          "rollouts of the cell.\n")
    print("| cell | feature | yielded: mean | missed: mean | p | rho with carry to box 1 | p (rho) |")
    print("|---|---|---|---|---|---|---|")
    for cell in ("R1 H2", "R2 H1"):
        sel = np.array([f["cell"] == cell for f in feats])
        X = np.array([[f[n] for n in names] for f, s in zip(feats, sel) if s])
        y = ok[sel]
        for j, n in enumerate(names):
            p = mannwhitneyu(X[y, j], X[~y, j]).pvalue if y.any() and (~y).any() else float("nan")
            rho, prho = spearmanr(X[:, j], X[:, -1]) if j != len(names) - 1 else (float("nan"), float("nan"))
            miss = f"{X[~y, j].mean():.2f}" if (~y).any() else "n/a"
            print(f"| {cell} ({int(y.sum())}/{y.size}) | {n} | {X[y, j].mean():.2f} | {miss} | {p:.3f} | "
                  f"{rho:.2f} | {prho:.3f} |")
    target = "person's target from H's reference (cm)"
    print("\nPer seed (each cell's 5 rollouts): the clustering ARI of the fit, the yields, and the mean distance of "
          "the person's target from the model's prediction of H over the window (how far the fit's prediction of "
          "the person's mode is from the demonstrator's own plan in that layout).\n")
    print("| seed | ARI | R1 H2 yielded | R1 H2 target from H's reference (cm) | R2 H1 yielded | "
          "R2 H1 target from H's reference (cm) |")
    print("|---|---|---|---|---|---|")
    for seed, ari in per_seed:
        cols = []
        for cell in ("R1 H2", "R2 H1"):
            k = [i for i, f in enumerate(feats) if f["seed"] == seed and f["cell"] == cell]
            cols += [f"{int(ok[k].sum())}/{len(k)}", f"{np.mean([feats[i][target] for i in k]):.1f}"]
        print(f"| {seed} | {ari:.2f} | " + " | ".join(cols) + " |")


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        main(Path(tmp))
