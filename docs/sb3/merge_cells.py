"""Merge new sb3 cells (OUT/cells/*.json) into docs/sb3/full/table.{md,csv}, keeping the other rows.

usage: python docs/sb3/merge_cells.py LABEL OUT_DIR [LABEL OUT_DIR ...]
A row of the same (algo, env) is replaced, others are appended; curve PNGs are copied. The
zero-action / random-action rows of the run's own OUT/table.csv replace those of the same (algo,
env, hyperparams), after the env's other rows. The notes are those of IOCGYM_SB3_NOTES (a JSON
list of strings) if set, else the current table.md notes.
"""
import csv, json, os, shutil, sys
from pathlib import Path
from iocgym.benchmarks.common import BenchmarkResult, finish
from iocgym.benchmarks.sb3 import COLUMNS, FLOORS

DOC = Path(__file__).resolve().parent / "full"
cols = COLUMNS + ["budget"]

def num(v):
    try:
        return int(v)
    except ValueError:
        try:
            return float(v)
        except ValueError:
            return v

rows = [{k: num(v) for k, v in r.items()} for r in csv.DictReader(open(DOC / "table.csv"))]
old_notes = [l[2:].rstrip("\n") for l in open(DOC / "table.md") if l.startswith("- ")]
args = sys.argv[1:]
for label, out in zip(args[::2], args[1::2]):
    out = Path(out)
    for f in sorted((out / "cells").glob("*.json")):
        cell = json.loads(f.read_text())["cell"]
        new = {c: cell.get(c, float("nan")) for c in COLUMNS}
        new["budget"] = label
        for c in ("reference", "vs reference"):
            if new[c] is None:
                new[c] = float("nan")
        key = (new["algo"], new["env"])
        idx = [i for i, r in enumerate(rows) if (r["algo"], r["env"]) == key]
        if idx:
            rows[idx[0]] = new
        else:
            rows.append(new)
        print("row", key, new["mean return"], new["timesteps"], label)
    run_table = out / "table.csv"
    floors = [{**{k: num(v) for k, v in r.items()}, "budget": "no training"}
              for r in (csv.DictReader(run_table.open()) if run_table.is_file() else []) if r["algo"] in FLOORS]
    for new in floors:
        key = (new["algo"], new["env"], new["hyperparams"])
        rows = [r for r in rows if (r["algo"], r["env"], r["hyperparams"]) != key]
        last = max((i for i, r in enumerate(rows) if r["env"] == new["env"]), default=len(rows) - 1)
        rows.insert(last + 1, new)
        print("floor", key, new["mean return"])
    for png in out.glob("curve_*.png"):
        shutil.copy(png, DOC / png.name)
        print("copied", png.name)
notes = json.loads(Path(os.environ["IOCGYM_SB3_NOTES"]).read_text()) if os.environ.get("IOCGYM_SB3_NOTES") else old_notes
finish(BenchmarkResult("sb3", rows, cols, notes, []), DOC, echo=True)
