#!/usr/bin/env bash
# Reproduce the thesis's figures and tables from the iocgym benchmarks.
#
#   scripts/reproduce_thesis.sh                 # every benchmark, full size
#   QUICK=1 scripts/reproduce_thesis.sh         # the CI sizes (minutes, not hours)
#   scripts/reproduce_thesis.sh pendulum sb3    # only these benchmarks
#
# Environment: RESULTS (output root, default results/), JOBS (worker processes for benchmarks
# that parallelize, default 1), SEED (default 0), IOCGYM (the command, default: `iocgym` on PATH,
# else .venv/bin/iocgym). Each benchmark writes table.md, table.csv and its PNGs under
# $RESULTS/NAME/ and a log to $RESULTS/NAME/log.txt; one failing benchmark does not stop the
# others. At the end $RESULTS/SUMMARY.md links every table and figure to its thesis number.
set -uo pipefail
cd "$(dirname "$0")/.."

RESULTS="${RESULTS:-results}"
JOBS="${JOBS:-1}"
SEED="${SEED:-0}"
if [ -z "${IOCGYM:-}" ]; then
  if command -v iocgym >/dev/null 2>&1; then IOCGYM=iocgym; else IOCGYM=.venv/bin/iocgym; fi
fi
PYTHON="$(dirname "$(command -v "$IOCGYM")")/python"
[ -x "$PYTHON" ] || PYTHON=python3
export MUJOCO_GL="${MUJOCO_GL:-egl}"
QUICK_FLAG=()
[ "${QUICK:-0}" != "0" ] && QUICK_FLAG=(--quick)

if [ $# -gt 0 ]; then
  NAMES=("$@")
else
  mapfile -t NAMES < <("$PYTHON" -c 'from iocgym.benchmarks import BENCHMARKS; print("\n".join(BENCHMARKS))')
fi
mkdir -p "$RESULTS"
STATUS_FILE="$RESULTS/.status.tsv"
: > "$STATUS_FILE"

# One step per benchmark: iocgym bench NAME --out RESULTS/NAME [--quick] --jobs JOBS --seed SEED
for name in "${NAMES[@]}"; do
  out="$RESULTS/$name"
  mkdir -p "$out"
  echo "== $name -> $out"
  start=$(date +%s)
  extra=()
  # mail-delivery's tables part is the mail-delivery-tables benchmark, which has its own step
  [ "$name" = "mail-delivery" ] && extra=(--part clustering,cloner)
  if "$IOCGYM" bench "$name" --out "$out" --seed "$SEED" --jobs "$JOBS" --quiet "${QUICK_FLAG[@]}" "${extra[@]}" \
      >"$out/log.txt" 2>&1; then
    rc=0
  else
    rc=$?
    echo "   FAILED (exit $rc), see $out/log.txt"
  fi
  printf '%s\t%s\t%s\n' "$name" "$rc" "$(( $(date +%s) - start ))" >> "$STATUS_FILE"
done

# The summary page: each benchmark's table and figures, linked to the thesis's numbers.
"$PYTHON" - "$RESULTS" "${QUICK:-0}" <<'PY'
import re
import sys
from importlib import import_module
from pathlib import Path

from iocgym.benchmarks import BENCHMARKS
from iocgym.benchmarks.common import machine_note

root, quick = Path(sys.argv[1]), sys.argv[2] != "0"
# Thesis numbers per benchmark (Design: names follow the thesis), used where a file name does
# not carry its own figure/table number (e.g. fig4_10_cost_to_go.png, table4_1.md).
THESIS = {
    "pendulum": "Fig. 4.7-4.13 (section 4.7.1)",
    "letter-encoding": "Fig. 3.8-3.9 (section 3.6.1)",
    "kuka-impedance": "Fig. 3.15-3.16 (section 3.6.3)",
    "allegro-decoding": "Fig. 3.12-3.14 (section 3.6.2)",
    "handwriting-synthesis": "Fig. 4.14-4.17 (section 4.7.2)",
    "handwriting-adaptation": "Fig. 4.18 (section 4.7.3.1)",
    "mail-delivery": "Fig. 4.22, Table 4.1 baseline (section 4.7.3.2)",
    "mail-delivery-tables": "Tables 4.1-4.2, Fig. 4.24-4.28 (sections 4.6, 4.7.3.2)",
    "image-motion-data": "the dataset of section 5.6.1 (generator throughput)",
    "image-to-motion": "Fig. 5.6-5.12 (sections 5.3-5.6)",
    "env-speed": "not in the thesis: environment throughput",
    "sb3": "not in the thesis: Stable-Baselines3 RL baselines at a stated budget",
}
# files whose names carry no number (a benchmark module may add its own as THESIS_FIGURES = {file: text})
FILES = {
    "handwriting-synthesis": {"samples.png": "Fig. 4.15", "deformities.png": "Fig. 4.16", "heatmaps.png": "Fig. 4.14",
                              "writing.gif": "Fig. 4.15 (the synthesized letters written at their lognormal speed)"},
    "handwriting-adaptation": {"letters.png": "Fig. 4.18 (every written letter)",
                               "mode_weights.png": "Fig. 4.18 (style weights over time, every pushed episode)"},
}
NUMBER = re.compile(r"(fig(?:ure)?|tab(?:le)?)[_\-.]?(\d+)[_\-.](\d+)", re.IGNORECASE)


def thesis_number(name: str, path: Path) -> str:
    m = NUMBER.search(path.stem)
    if m:
        kind = "Fig." if m.group(1).lower().startswith("fig") else "Table"
        return f"{kind} {m.group(2)}.{m.group(3)}"
    module = import_module(BENCHMARKS[name]) if name in BENCHMARKS else None
    per_file = {**FILES.get(name, {}), **(getattr(module, "THESIS_FIGURES", {}) if module else {})}
    return per_file.get(path.name, THESIS.get(name, "-"))


status = {}
status_file = root / ".status.tsv"
if status_file.is_file():
    for line in status_file.read_text().splitlines():
        n, rc, secs = line.split("\t")
        status[n] = (int(rc), int(secs))
lines = ["# iocgym: thesis figures and tables", "",
         f"{'Quick (CI) sizes' if quick else 'Full sizes'}; {machine_note()}.", "",
         "| benchmark | thesis | status | time (s) | table | figures |", "|---|---|---|---|---|---|"]
sections = []
for name, (rc, secs) in status.items():
    folder = root / name
    table = folder / "table.md"
    pngs = sorted([*folder.glob("*.png"), *folder.glob("*.gif")])  # figures and animations
    state = "ok" if rc == 0 else f"failed (exit {rc}, [log]({name}/log.txt))"
    lines.append(f"| {name} | {THESIS.get(name, '-')} | {state} | {secs} | "
                 + (f"[table.md]({name}/table.md)" if table.is_file() else "-") + " | "
                 + (", ".join(f"[{p.stem}]({name}/{p.name})" for p in pngs) or "-") + " |")
    if table.is_file() or pngs:
        body = [f"## {name}", "", f"Thesis: {THESIS.get(name, '-')}", ""]
        if table.is_file():
            body += [table.read_text().strip(), ""]
        for p in pngs:
            body += [f"**{thesis_number(name, p)}**: `{p.name}`", "", f"![{p.stem}]({name}/{p.name})", ""]
        sections.append("\n".join(body))
text = "\n".join(lines) + "\n\n" + "\n\n".join(sections) + "\n"
(root / "SUMMARY.md").write_text(text)
print(f"wrote {root / 'SUMMARY.md'}")
PY
failed=$(awk -F'\t' '$2 != 0' "$STATUS_FILE" | wc -l)
[ "$failed" -eq 0 ] || { echo "$failed benchmark(s) failed"; exit 1; }
