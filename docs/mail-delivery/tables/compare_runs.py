"""Table 4.2 of a variant of the benchmark's fit against the benchmark itself, on the same layouts.

Reads the ``DIR/seedS/`` runs of a variant (``table.md`` and ``rollouts.csv`` of ``iocgym bench
mail-delivery-tables --seed S ...``, the held-out seeds' options) and the committed runs of the same
seeds (``rollouts.csv`` for seed 0, ``held-out-seeds/seedS_rollouts.csv``), and prints per seed
the clustering ARI of the fit, Table 4.1, Table 4.2 and its weak cells, then the totals over all
seeds and over the seeds whose variant fit clustered the modes perfectly.

    python docs/mail-delivery/tables/compare_runs.py docs/mail-delivery/tables/more-demos \
        "8 demonstrations per mode" > docs/mail-delivery/tables/more-demos/table.md
    python docs/mail-delivery/tables/compare_runs.py docs/mail-delivery/tables/fit-window0-shrinkage05 \
        "time_window 0, shrinkage 0.5" > docs/mail-delivery/tables/fit-window0-shrinkage05/table.md
"""
import csv
import re
import sys
from pathlib import Path

HERE = Path(__file__).parent
SEEDS = (0, 3, 4, 5, 6, 7)
CELLS = {"yields R1 H2 + R2 H1": ((1, 2), (2, 1)), "hold R2 H0": ((2, 0),)}


def committed(seed: int) -> tuple[Path, Path]:
    """(rollouts.csv, table.md) of the benchmark's committed run of ``seed``."""
    if seed == 0:
        return HERE / "rollouts.csv", HERE / "table.md"
    return HERE / "held-out-seeds" / f"seed{seed}_rollouts.csv", HERE / "held-out-seeds" / f"seed{seed}.md"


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


def main(variant: Path, label: str) -> None:
    runs = {s: (scores(*committed(s)), scores(variant / f"seed{s}" / "rollouts.csv", variant / f"seed{s}" / "table.md"))
            for s in SEEDS}
    keys = ["Table 4.1", "Table 4.2", *CELLS]
    print(f"The proposed approach as the benchmark fits it and with {label} (`{variant.name}/`), the same layouts; "
          "held-out seeds 0 and 3-7 (`compare_runs.py`). Cells: benchmark -> variant.\n")
    print("| seed | clustering ARI | " + " | ".join(keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for s, (a, b) in runs.items():
        print(f"| {s} | {a['ARI']:.2f} -> {b['ARI']:.2f} | "
              + " | ".join(f"{a[k][0]}/{a[k][1]} -> {b[k][0]}/{b[k][1]}" for k in keys) + " |")
    for label, seeds in (("all seeds", SEEDS), ("seeds whose variant fit has ARI 1.00",
                                                tuple(s for s in SEEDS if runs[s][1]["ARI"] == 1.0))):
        tot = {k: [sum(runs[s][i][k][j] for s in seeds) for i in (0, 1) for j in (0, 1)] for k in keys}
        print(f"| {label} ({', '.join(map(str, seeds))}) | | "
              + " | ".join(f"{v[0]}/{v[1]} -> {v[2]}/{v[3]}" for v in tot.values()) + " |")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: compare_runs.py VARIANT_DIR LABEL")
    main(Path(sys.argv[1]), sys.argv[2])
