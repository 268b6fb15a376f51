"""Study: what the robot's evidence does during the hold R2 H0, fitted on 4 and on 8 demonstrations
per mode.

The hold R2 H0 (the robot on mode 2, past the orange area; the person pulls toward mailbox 0) is
the weakest Table 4.2 cell: 16/30 held over the held-out seeds, and 13 of the 14 misses switch to
mode 1 (``summary.md``). Fitted on 8 demonstrations per mode instead of 4 (``../more-demos``) the
yields rise but this hold falls to 9/30. This study traces why: it reruns both fits
unchanged on the held-out seeds 0 and 3-7 (the committed runs' options, so the same fits and
layouts; each traced outcome is checked against the committed ``rollouts.csv``) and traces the
filter's per-step mode costs (eq. 4.16, ``cost_history_``) in every R2 H0 rollout, from the start of
the pull to the robot's first switch or the person letting go, whichever comes first:

* **gap J_2 - J_1**: the mean per step of the evidence for leaving mode 2 for mode 1 (the mode the
  misses switch to), and its sum over the window; likewise **J_2 - J_0** for the person's mode 0,
  which the transition prior T forbids;
* **hand from mode m's reference** (cm): the hand's distance from the model's predicted position of
  mode m (:meth:`~iocgym.agents.adaptive_mode_policy.AdaptiveModePolicy.reference_position`);
* **mode 1's reference from mode 2's** (cm): how far apart the model's two admissible predictions
  are over the window, against the **demonstrator's plans of modes 1 and 2** in that layout (the
  person's timed plans, ``person_plan``, of the two modes), and each prediction's distance from its
  own mode's plan;
* **box 0 from the path orange -> box 1** (cm): the layout-strata study's variable.

Held and missed rollouts are compared with a two-sided Mann-Whitney U test within each fit; the two
fits are compared rollout by rollout on the same layouts with a two-sided Wilcoxon signed-rank test.

    python docs/mail-delivery/tables/held-out-seeds/hold_evidence.py > docs/mail-delivery/tables/held-out-seeds/hold_evidence.md

It also draws ``hold_evidence.png`` beside itself: the evidence for mode 1 summed from the start of
the pull, every R2 H0 rollout of both fits. About 9 min on 2 cores (twelve fits and their Table 4.1
and 4.2 rollouts).
"""
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu, wilcoxon

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
import yield_evidence as ye  # noqa: E402 (the traced rollout of the sibling study)
from geometry import _plan_timing  # noqa: E402
from layout_strata_study import box0_off_path  # noqa: E402

from iocgym.benchmarks.mail_delivery_tables import person_plan  # noqa: E402

ROBOT, PERSON, RIVAL = 2, 0, 1
PLOT_S = 1.5
"""Seconds of the pull shown in ``hold_evidence.png``."""
ye.CELLS = ((ROBOT, PERSON),)


def window_features(tr: dict, event_times: np.ndarray, duration: float) -> dict[str, float]:
    """The evidence features of one traced R2 H0 rollout (see the module docstring); the person's
    event times and duration (s) time the demonstrator's plans of modes 1 and 2."""
    r = tr["r"]
    steps = ye.pull_window(tr)
    c = tr["costs"][steps - 1]  # cost_history_ starts at step 1
    policy = tr["policy"]
    ref = np.array([policy.reference_position(tr["states"][k][1], tr["states"][k][2]) for k in steps])
    hand = np.array([tr["states"][k][0] for k in steps])
    plan1, plan2 = (person_plan(tr["layout"], m, event_times, duration, r["dt"]) for m in (RIVAL, ROBOT))
    plan1, plan2 = (p[np.minimum(steps, len(p) - 1)] for p in (plan1, plan2))

    def hand_from(m: int) -> float:
        return 100 * float(np.mean(np.linalg.norm(hand - ref[:, m], axis=1)))

    return {
        "window (s)": len(steps) * r["dt"],
        "gap J_2 - J_1, mean per step": float(np.mean(c[:, ROBOT] - c[:, RIVAL])),
        "gap J_2 - J_1, summed": float(np.sum(c[:, ROBOT] - c[:, RIVAL])),
        "gap J_2 - J_0, mean per step": float(np.mean(c[:, ROBOT] - c[:, PERSON])),
        "hand from mode 1's reference (cm)": hand_from(RIVAL),
        "hand from mode 2's reference (cm)": hand_from(ROBOT),
        "hand from mode 0's reference (cm)": hand_from(PERSON),
        "mode 1's reference from mode 2's (cm)": 100 * float(np.mean(np.linalg.norm(ref[:, RIVAL] - ref[:, ROBOT], axis=1))),
        "demonstrator's plans of modes 1 and 2 apart (cm)": 100 * float(np.mean(np.linalg.norm(plan1 - plan2, axis=1))),
        "mode 1's reference from its plan (cm)": 100 * float(np.mean(np.linalg.norm(ref[:, RIVAL] - plan1, axis=1))),
        "mode 2's reference from its plan (cm)": 100 * float(np.mean(np.linalg.norm(ref[:, ROBOT] - plan2, axis=1))),
        "box 0 from the path orange -> box 1 (cm)": 100 * float(box0_off_path(tr["layout"])),
    }


def _gap_series(tr: dict) -> np.ndarray:
    """``J_2 - J_1`` summed from the start of the pull, per step over the first ``PLOT_S`` seconds."""
    k = int(round(PLOT_S / tr["r"]["dt"]))
    c = tr["costs"][tr["start"] - 1: tr["start"] - 1 + k]
    return np.cumsum(c[:, ROBOT] - c[:, RIVAL])


def plot(fits: dict[int, tuple[list[dict], int]], path: Path) -> None:
    """The summed evidence for mode 1 over the pull, every R2 H0 rollout, one panel per fit."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(fits), figsize=(5 * len(fits), 3.6), sharey=True)
    for ax, (n, (rows, _)) in zip(np.atleast_1d(axes), fits.items()):
        for r in rows:
            t = np.arange(1, len(r["_gap"]) + 1) * r["_dt"]
            ax.plot(t, r["_gap"], color="tab:blue" if r["held"] else "tab:red", alpha=0.5, lw=1)
        held = sum(r["held"] for r in rows)
        ax.plot([], [], color="tab:blue", label=f"held ({held})")
        ax.plot([], [], color="tab:red", label=f"missed ({len(rows) - held})")
        ax.axhline(0, color="k", lw=0.5)
        ax.set(title=f"{n} demonstrations per mode", xlabel="time since the pull started (s)")
        ax.legend(loc="upper left", fontsize=8)
    np.atleast_1d(axes)[0].set_ylabel("summed $J_2 - J_1$ (evidence for mode 1)")
    fig.suptitle("Hold R2 H0, held-out seeds 0 and 3-7: the person pulls toward mailbox 0", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trace(n_per_mode: int, out_root: Path) -> tuple[list[dict], int]:
    """Every R2 H0 rollout of the six held-out runs fitted on ``n_per_mode`` with its features, and how
    many traced outcomes differ from the committed runs."""
    rows, mismatch = [], 0
    for seed, traces, wrong, ari in ye.traced_runs(n_per_mode, out_root):
        mismatch += wrong
        event_times, duration = _plan_timing(seed, n_per_mode)
        for tr in traces:
            rows.append({"seed": seed, "rollout": tr["seed"], "held": tr["r"]["executed"] == ROBOT,
                         "to mode 1": tr["r"]["executed"] == RIVAL, **window_features(tr, event_times, duration),
                         "_gap": _gap_series(tr), "_dt": tr["r"]["dt"]})
        print(f"{n_per_mode} per mode, seed {seed} (ARI {ari:.2f}): {len(traces)} R2 H0 rollouts traced",
              file=sys.stderr, flush=True)
    if mismatch:
        print(f"WARNING: {mismatch} traced outcomes differ from the committed rollouts.csv", file=sys.stderr)
    return rows, mismatch


def main(out_root: Path) -> None:
    fits = {n: trace(n, out_root) for n in (4, 8)}
    plot(fits, HERE / "hold_evidence.png")
    names = [k for k in fits[4][0][0] if k not in ("seed", "rollout", "held", "to mode 1") and not k.startswith("_")]
    print("Evidence during the hold R2 H0 (robot on mode 2, the person pulling toward mailbox 0), the proposed "
          "approach fitted on 4 and on 8 demonstrations per mode, held-out seeds 0 and 3-7 "
          "(`hold_evidence.py`). "
          + " ".join(f"{n} per mode: {sum(r['held'] for r in rows)}/{len(rows)} held, "
                     f"{sum(r['to mode 1'] for r in rows)} delivered to mailbox 1, {mm} traced outcomes differ "
                     "from the committed `rollouts.csv`." for n, (rows, mm) in fits.items())
          + " Window: from the start of the pull to the first switch or the person letting go.\n")
    print("## Held against missed, within each fit (Mann-Whitney U, two-sided)\n")
    print("| fit | feature | held: mean | missed: mean | p |")
    print("|---|---|---|---|---|")
    for n, (rows, _) in fits.items():
        held = np.array([r["held"] for r in rows])
        for name in names:
            x = np.array([r[name] for r in rows])
            p = mannwhitneyu(x[held], x[~held]).pvalue if held.any() and (~held).any() else float("nan")
            print(f"| {n} per mode ({int(held.sum())}/{held.size}) | {name} | {x[held].mean():.2f} | "
                  f"{x[~held].mean():.2f} | {p:.3f} |")
    a = {(r["seed"], r["rollout"]): r for r in fits[4][0]}
    b = {(r["seed"], r["rollout"]): r for r in fits[8][0]}
    keys = sorted(a.keys() & b.keys())
    same = all(a[k]["box 0 from the path orange -> box 1 (cm)"] == b[k]["box 0 from the path orange -> box 1 (cm)"]
               for k in keys)
    print(f"\n## 4 against 8 per mode, rollout by rollout ({len(keys)} shared layouts, "
          f"{'all' if same else 'NOT all'} identical; Wilcoxon signed-rank, two-sided)\n")
    print("| feature | 4 per mode: mean | 8 per mode: mean | p |")
    print("|---|---|---|---|")
    for name in names[:-1]:
        x, y = np.array([a[k][name] for k in keys]), np.array([b[k][name] for k in keys])
        p = wilcoxon(x, y).pvalue if np.any(x != y) else float("nan")
        print(f"| {name} | {x.mean():.2f} | {y.mean():.2f} | {p:.3f} |")
    flips = [(a[k]["held"], b[k]["held"]) for k in keys]
    print(f"\nOutcomes: held with both {flips.count((True, True))}, with 4 only {flips.count((True, False))}, "
          f"with 8 only {flips.count((False, True))}, with neither {flips.count((False, False))}.")


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        main(Path(tmp))
