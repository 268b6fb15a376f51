"""Rerun benchmarks at full size and compare their tables with the committed ones under docs/.

The README's numbers are copied from ``docs/<benchmark>/table.csv``. Several of those tables had
silently gone stale (older code, or another machine's floating point: CEM fits and contact-rich
rollouts are chaotic), so before quoting one, rerun it here:

    IOCGYM_DATA=../shared/datasets python scripts/check_committed_tables.py            # the fast ones
    IOCGYM_DATA=../shared/datasets python scripts/check_committed_tables.py pendulum kuka-impedance

Each check prints ``identical`` or the cells that differ; timing cells (``is_timing_cell``) are
ignored. Exit status 1 when any table differs or a run fails. The outputs stay in a temporary
folder (printed) to be copied into docs/ where they replace a stale table.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from iocgym.benchmarks.parallel import is_timing_cell  # noqa: E402

# name -> (docs folder, the arguments of `iocgym bench`, minutes on 2 idle cores)
CHECKS: dict[str, tuple[str, list[str], float]] = {
    "pendulum": ("pendulum", ["pendulum"], 1.2),
    "kuka-impedance": ("kuka-impedance", ["kuka-impedance"], 0.1),
    "handwriting-adaptation": ("handwriting-adaptation", ["handwriting-adaptation"], 0.4),
    "letter-encoding": ("letter-encoding", ["letter-encoding"], 3.2),
    "allegro-decoding": ("allegro-decoding", ["allegro-decoding"], 2.0),
    "mail-delivery-clustering": ("mail-delivery/clustering", ["mail-delivery", "--part", "clustering"], 0.3),
    "mail-delivery-cloner": ("mail-delivery/cloner", ["mail-delivery", "--part", "cloner"], 0.5),
    "mail-delivery-tables": ("mail-delivery/tables", ["mail-delivery-tables"], 7.0),
    "handwriting-synthesis": ("handwriting-synthesis", ["handwriting-synthesis", "--jobs", "2", "--set",
                                                        "agent.n_estimators=5"], 3.5),
    "image-to-motion": ("image-to-motion", ["image-to-motion", "--jobs", "2"], 30.0),
    "sb3-pendulum": ("sb3", ["sb3", "--jobs", "2", "--set", "envs=iocgym/InvertedPendulum-v0"], 2.3),
}
DEFAULT = [n for n, (_, _, minutes) in CHECKS.items() if minutes <= 5]


def differing_cells(committed: Path, rerun: Path) -> list[str]:
    """The non-timing cells that differ between two table.csv files (row index, column, both values)."""
    old, new = list(csv.DictReader(committed.open())), list(csv.DictReader(rerun.open()))
    if len(old) != len(new):
        return [f"{len(old)} rows committed, {len(new)} rerun"]
    out = []
    for i, (a, b) in enumerate(zip(old, new)):
        if list(a) != list(b):
            out.append(f"row {i}: columns {list(a)} -> {list(b)}")
            continue
        out += [f"row {i} {k}: {a[k]} -> {b[k]}" for k in a if a[k] != b[k] and not is_timing_cell(a, k)]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help=f"checks to run (default: {', '.join(DEFAULT)}); all: {', '.join(CHECKS)}")
    parser.add_argument("--iocgym", default=str(Path(sys.executable).with_name("iocgym")), help="the iocgym command")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in CHECKS]
    if unknown:
        parser.error(f"unknown check(s) {unknown}; available: {', '.join(CHECKS)}")
    out_root = Path(tempfile.mkdtemp(prefix="iocgym-check-"))
    print(f"outputs under {out_root}")
    status = 0
    for name in args.names or DEFAULT:
        folder, bench, minutes = CHECKS[name]
        out = out_root / name
        cmd = [args.iocgym, "bench", *bench, "--out", str(out), "--quiet"]
        print(f"== {name} (about {minutes:g} min): {' '.join(cmd[1:])}", flush=True)
        run = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
        if run.returncode != 0:
            print(f"   failed (exit {run.returncode}): {run.stderr.strip().splitlines()[-1:]}")
            status = 1
            continue
        diffs = differing_cells(ROOT / "docs" / folder / "table.csv", out / "table.csv")
        print("   identical" if not diffs else f"   {len(diffs)} cell(s) differ:\n     " + "\n     ".join(diffs[:20]))
        status |= bool(diffs)
    return status


if __name__ == "__main__":
    sys.exit(main())
