"""Which layouts the weak Table 4.2 cells miss: the geometry of each rollout's layout, successes
against misses.

Reads the ``rollouts.csv`` files of ``mail-delivery-tables`` runs (their ``seed`` column is the
layout seed of ``env.reset``), rebuilds each layout without running the robot, and compares, for
the proposed approach in the cells R2 H0, R2 H1 and R1 H2, the layouts it succeeded on with those
it missed (means, and a two-sided Mann-Whitney U test: 18 tests, so p < 0.0028 is the Bonferroni
0.05 level). It also prints the success rate by third of the carry length orange -> box 1.

The features: the carry lengths, mailbox 0's distance from the straight paths, the ratio of the
two carries (mode 2's speed over mode 1's: both modes take the same time), and how far apart the
demonstrator's own timed plans of modes 1 and 2 are 0.5 s into the person's pull
(:func:`~iocgym.benchmarks.mail_delivery_tables.person_plan`, the Table 4.2 person's plan; its
event times come from the demonstrations of the run's seed, read from the file name
``seedS_rollouts.csv``, else 0).

    python docs/mail-delivery/tables/held-out-seeds/geometry.py docs/mail-delivery/tables/rollouts.csv \\
        docs/mail-delivery/tables/held-out-seeds/seed*_rollouts.csv > geometry.md

About 15 s (one env reset and two plans per rollout).
"""
import csv
import re
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from scipy.stats import mannwhitneyu

import iocgym  # noqa: F401  (registers the environments)
from iocgym.benchmarks.mail_delivery_tables import PERSONS, demonstration_events, person_plan, training_demonstrations

CELLS = ((2, 0), (2, 1), (1, 2))
FEATURES = {
    "carry orange -> box 1 (cm)": lambda o, b0, b1, b2: np.linalg.norm(b1 - o),
    "carry orange -> box 2 (cm)": lambda o, b0, b1, b2: np.linalg.norm(b2 - o),
    "box 0 from the segment orange - box 1 (cm)": lambda o, b0, b1, b2: segment_distance(b0, o, b1),
    "box 0 from the segment orange - box 2 (cm)": lambda o, b0, b1, b2: segment_distance(b0, o, b2),
    "carry ratio box 2 / box 1 (x 100)": lambda o, b0, b1, b2: np.linalg.norm(b2 - o) / np.linalg.norm(b1 - o),
}
PLAN_GAP = "plans of modes 1 and 2 apart, 0.5 s into the pull (cm)"


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Planar distance of ``p`` from the segment ``a``-``b``."""
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def _plan_timing(seed: int, n_per_mode: int = 4) -> tuple[np.ndarray, float]:
    """The Table 4.2 person's event times (s) and duration for the fit of ``seed`` (as the benchmark's ``_fit``)."""
    demos = training_demonstrations(seed, n_per_mode)
    ev = demonstration_events(demos.states, demos.frames, demos.extras["events"]).mean(axis=0)
    D = float(demos.extras["duration"].mean())  # the policy's shared time base (align="global")
    return ev * D, D


def _plan_gap(layout, event_times: np.ndarray, D: float, dt: float) -> float:
    """Distance (m) of the timed plans of modes 1 and 2, 0.5 s after the person's pull starts."""
    k = int(round((event_times[2] + PERSONS["gives-up"]["human_delay"] + 0.5) / dt))
    p1, p2 = (person_plan(layout, m, event_times, D, dt) for m in (1, 2))
    return float(np.linalg.norm(p1[k] - p2[k]))


def main(paths: list[str]) -> None:
    env = gym.make("iocgym/BaxterMailDelivery-v0").unwrapped
    cells: dict[tuple[int, int], list[tuple[np.ndarray, bool]]] = {c: [] for c in CELLS}
    for path in paths:
        m = re.match(r"seed(\d+)_", Path(path).name)
        event_times, D = _plan_timing(int(m.group(1)) if m else 0)
        with open(path) as fh:
            for row in csv.DictReader(fh):
                key = (int(row["robot_mode"]), int(row["person_mode"] or -1))
                if row["part"] != "Table 4.2" or row["method"] != "Proposed Approach" or key not in cells:
                    continue
                env.reset(seed=int(row["seed"]), options={"mode": key[0]})
                o, b0, b1, b2 = env.layout.positions[[2, 3, 4, 5], :2]
                values = np.array([100 * f(o, b0, b1, b2) for f in FEATURES.values()]
                                  + [100 * _plan_gap(env.layout, event_times, D, env.dt)])
                cells[key].append((values, row["success"] == "1"))
    print(f"Layout geometry of the weak Table 4.2 cells, proposed approach, pooled over {len(paths)} run(s) "
          "(`geometry.py`). Mann-Whitney U, two-sided; 18 tests, Bonferroni 0.05 level p < 0.0028.\n")
    print("| cell | layout feature | successes: mean | misses: mean | p |")
    print("|---|---|---|---|---|")
    for (R, H), items in cells.items():
        X = np.array([v for v, _ in items])
        ok = np.array([s for _, s in items])
        for k, name in enumerate([*FEATURES, PLAN_GAP]):
            p = mannwhitneyu(X[ok, k], X[~ok, k]).pvalue if ok.any() and (~ok).any() else float("nan")
            print(f"| R{R} H{H} ({ok.sum()}/{ok.size}) | {name} | {X[ok, k].mean():.1f} | "
                  f"{X[~ok, k].mean() if (~ok).any() else float('nan'):.1f} | {p:.3f} |")
    print("\nSuccess by third of the carry orange -> box 1 (cut at the pooled terciles of the three cells):\n")
    carry = np.concatenate([[v[0] for v, _ in items] for items in cells.values()])
    cuts = np.quantile(carry, [1 / 3, 2 / 3])
    print(f"| cell | short (< {cuts[0]:.1f} cm) | middle | long (> {cuts[1]:.1f} cm) |")
    print("|---|---|---|---|")
    for (R, H), items in cells.items():
        third = np.digitize([v[0] for v, _ in items], cuts)
        ok = np.array([s for _, s in items])
        print(f"| R{R} H{H} | " + " | ".join(f"{ok[third == k].sum()}/{(third == k).sum()}" for k in range(3)) + " |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: geometry.py ROLLOUTS.csv [ROLLOUTS.csv ...]")
    main(sys.argv[1:])
