"""Table 4.2 fitted on 8 demonstrations per mode against the benchmark's 4, on the same layouts.

Reads this folder's ``seedS/`` runs (``--set n_per_mode=8``) and the committed 4-per-mode runs of
the same seeds (``../rollouts.csv`` for seed 0, ``../held-out-seeds/seedS_rollouts.csv``), and
prints per seed the clustering ARI of the fit, Table 4.1, Table 4.2 and its weak cells, then the
totals over all seeds and over the seeds whose 8-per-mode fit clustered the modes perfectly.

    python docs/mail-delivery/tables/more-demos/compare.py > docs/mail-delivery/tables/more-demos/table.md
"""
import csv
import re
from pathlib import Path

HERE = Path(__file__).parent
SEEDS = (0, 3, 4, 5, 6, 7)
CELLS = {"yields R1 H2 + R2 H1": ((1, 2), (2, 1)), "hold R2 H0": ((2, 0),)}


def committed(seed: int) -> tuple[Path, Path]:
    """(rollouts.csv, table.md) of the benchmark's 4-per-mode run of ``seed``."""
    if seed == 0:
        return HERE.parent / "rollouts.csv", HERE.parent / "table.md"
    return HERE.parent / "held-out-seeds" / f"seed{seed}_rollouts.csv", HERE.parent / "held-out-seeds" / f"seed{seed}.md"


def scores(rollouts: Path, table: Path) -> dict[str, tuple[int, int] | float]:
    """ARI, Table 4.1 (5 layouts per mode), Table 4.2 and the weak cells of one run."""
    ari = float(re.search(r"random trees ([0-9.]+)", table.read_text()).group(1))
    out: dict[str, tuple[int, int] | float] = {"ARI": ari}
    rows = [r for r in csv.DictReader(open(rollouts)) if r["method"] == "Proposed Approach"]
    t41 = [int(r["success"]) for r in rows if r["part"] == "Table 4.1"]
    t42 = [r for r in rows if r["part"] == "Table 4.2"]
    out["Table 4.1"] = (sum(t41), len(t41))
    out["Table 4.2"] = (sum(int(r["success"]) for r in t42), len(t42))
    for name, cells in CELLS.items():
        sel = [int(r["success"]) for r in t42 if (int(r["robot_mode"]), int(r["person_mode"])) in cells]
        out[name] = (sum(sel), len(sel))
    return out


def main() -> None:
    runs = {s: (scores(*committed(s)), scores(HERE / f"seed{s}" / "rollouts.csv", HERE / f"seed{s}" / "table.md"))
            for s in SEEDS}
    keys = ["Table 4.1", "Table 4.2", *CELLS]
    print("Table 4.2 of the proposed approach fitted on 4 (the benchmark, the thesis's 12 demonstrations) and on 8 "
          "demonstrations per mode, the same layouts; held-out seeds 0 and 3-7 (`compare.py`). Cells: 4 per mode -> "
          "8 per mode.\n")
    print("| seed | clustering ARI | " + " | ".join(keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for s, (a, b) in runs.items():
        print(f"| {s} | {a['ARI']:.2f} -> {b['ARI']:.2f} | "
              + " | ".join(f"{a[k][0]}/{a[k][1]} -> {b[k][0]}/{b[k][1]}" for k in keys) + " |")
    for label, seeds in (("all seeds", SEEDS), ("seeds with ARI 1.00 at 8 per mode",
                                                tuple(s for s in SEEDS if runs[s][1]["ARI"] == 1.0))):
        tot = {k: [sum(runs[s][i][k][j] for s in seeds) for i in (0, 1) for j in (0, 1)] for k in keys}
        print(f"| {label} ({', '.join(map(str, seeds))}) | | "
              + " | ".join(f"{v[0]}/{v[1]} -> {v[2]}/{v[3]}" for v in tot.values()) + " |")


if __name__ == "__main__":
    main()
