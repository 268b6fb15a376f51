"""Which layouts the weak Table 4.2 cells miss: the geometry of each rollout's layout, successes
against misses.

Reads the ``rollouts.csv`` files of ``mail-delivery-tables`` runs (their ``seed`` column is the
layout seed of ``env.reset``), rebuilds each layout without running the robot, and compares, for
the proposed approach in the cells R2 H0, R2 H1 and R1 H2, the layouts it succeeded on with those
it missed (means, and a two-sided Mann-Whitney U test: 12 tests, so p < 0.004 is the Bonferroni
0.05 level). It also prints the success rate by third of the carry length orange -> box 1.

    python docs/mail-delivery/tables/held-out-seeds/geometry.py docs/mail-delivery/tables/rollouts.csv \\
        docs/mail-delivery/tables/held-out-seeds/seed*_rollouts.csv > geometry.md

About 10 s (one env reset per rollout).
"""
import csv
import sys

import gymnasium as gym
import numpy as np
from scipy.stats import mannwhitneyu

import iocgym  # noqa: F401  (registers the environments)

CELLS = ((2, 0), (2, 1), (1, 2))
FEATURES = {
    "carry orange -> box 1 (cm)": lambda o, b0, b1, b2: np.linalg.norm(b1 - o),
    "carry orange -> box 2 (cm)": lambda o, b0, b1, b2: np.linalg.norm(b2 - o),
    "box 0 from the segment orange - box 1 (cm)": lambda o, b0, b1, b2: _segment_distance(b0, o, b1),
    "box 0 from the segment orange - box 2 (cm)": lambda o, b0, b1, b2: _segment_distance(b0, o, b2),
}


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def main(paths: list[str]) -> None:
    env = gym.make("iocgym/BaxterMailDelivery-v0").unwrapped
    cells: dict[tuple[int, int], list[tuple[np.ndarray, bool]]] = {c: [] for c in CELLS}
    for path in paths:
        with open(path) as fh:
            for row in csv.DictReader(fh):
                key = (int(row["robot_mode"]), int(row["person_mode"] or -1))
                if row["part"] != "Table 4.2" or row["method"] != "Proposed Approach" or key not in cells:
                    continue
                env.reset(seed=int(row["seed"]), options={"mode": key[0]})
                o, b0, b1, b2 = env.layout.positions[[2, 3, 4, 5], :2]
                values = np.array([100 * f(o, b0, b1, b2) for f in FEATURES.values()])
                cells[key].append((values, row["success"] == "1"))
    print(f"Layout geometry of the weak Table 4.2 cells, proposed approach, pooled over {len(paths)} run(s) "
          "(`geometry.py`). Mann-Whitney U, two-sided; 12 tests, Bonferroni 0.05 level p < 0.004.\n")
    print("| cell | layout feature | successes: mean | misses: mean | p |")
    print("|---|---|---|---|---|")
    for (R, H), items in cells.items():
        X = np.array([v for v, _ in items])
        ok = np.array([s for _, s in items])
        for k, name in enumerate(FEATURES):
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
