#!/usr/bin/env bash
# Rerun every Table 4.2 run and generated table of this folder with the current defaults, e.g. after
# a default of the fit changes (see README.md, "The clustering's N_D^min").
#
#   bash docs/mail-delivery/tables/rerun_held_out.sh            # in place (about 40 min on 2 cores)
#   RAW=DIR ...   # where the full runs of seeds 0 and 3-7 and the logs go (default: a new temporary folder)
#   OUT=/tmp/rerun QUICK=1 bash docs/mail-delivery/tables/rerun_held_out.sh   # the CI sizes, elsewhere
#
# Runs, two at a time: seed 0 (the reported run) and the held-out seeds 3-7 with the committed
# runs' options; the layout-strata runs; the 8-demonstrations-per-mode runs; the
# time_window 0 / shrinkage 0.5 variant. Then the generated tables: held-out-seeds/summary.md,
# geometry.md, yield_evidence{,_8}.md, hold_evidence.md, the strata table's generated parts, and
# the two compare_runs.py tables (which compare against the runs committed here, also when OUT is
# elsewhere; yield_evidence.py and hold_evidence.py run only in place). The prose around the numbers (README.md here and the repository's
# README) is not rewritten: update it from the new tables by hand.
set -euo pipefail
cd "$(dirname "$0")/../../.."
HERE=docs/mail-delivery/tables
OUT="${OUT:-$HERE}"
# as scripts/reproduce_thesis.sh: `iocgym` on PATH, else the README's .venv
if [ -z "${IOCGYM:-}" ]; then
  if command -v iocgym >/dev/null 2>&1; then IOCGYM=iocgym; else IOCGYM=.venv/bin/iocgym; fi
fi
PYTHON="${PYTHON:-$(dirname "$(command -v "$IOCGYM")")/python}"
[ -x "$PYTHON" ] || PYTHON=python3
Q=()
[ "${QUICK:-0}" != "0" ] && Q=(--quick)
HELD=(3 4 5 6 7)
RAW="${RAW:-$(mktemp -d)}"  # the full-size runs whose files are copied into the committed layout below
mkdir -p "$OUT/held-out-seeds" "$OUT/layout-strata" "$OUT/more-demos" "$OUT/fit-window0-shrinkage05"

bench() {  # bench OUTDIR SEED [--set ...]: one mail-delivery-tables run, its log beside it
  local dir=$1 seed=$2
  shift 2
  mkdir -p "$dir"
  "$IOCGYM" bench mail-delivery-tables --seed "$seed" --quiet "${Q[@]}" --set gif=false "$@" --out "$dir" \
    > "$dir/log.txt" 2>&1
}
strata_bench() {  # strata_bench OUTDIR SEED STRATUM: one layout-strata run (the study patches the sampler)
  local dir=$1 seed=$2 stratum=$3
  mkdir -p "$dir"
  LAYOUT_STRATUM="$stratum" "$PYTHON" "$HERE/layout_strata_study.py" bench mail-delivery-tables --seed "$seed" \
    --quiet "${Q[@]}" --agents adaptive-mode-policy --set trials=1 --set trials_50=0 --set gif=false \
    --set baseline_42=false --set trials_42=10 --out "$dir" > "$dir/log.txt" 2>&1
}
held_out_options() {  # the committed held-out runs' options for SEED (seed 0 keeps its 50 more layouts)
  if [ "$1" = 0 ]; then echo ""; else echo "--set trials_50=0 --set baseline_42=false"; fi
}
pairwise() {  # run the queued commands two at a time; a failed one stops the script (its log says why)
  local n=0 pids=() cmds=()
  finish() {  # wait for every job of the pair, then stop if one failed
    local i failed=0
    for i in "${!pids[@]}"; do
      if ! wait "${pids[$i]}"; then echo "rerun_held_out.sh: failed: ${cmds[$i]} (see its log.txt)" >&2; failed=1; fi
    done
    pids=() cmds=()
    [ "$failed" = 0 ] || exit 1
  }
  while read -r cmd; do
    eval "$cmd" &
    pids+=($!) cmds+=("$cmd")
    n=$((n + 1))
    if [ $((n % 2)) = 0 ]; then finish; fi
  done
  finish
}

{
  echo "bench $RAW/seed0-run 0"
  for s in "${HELD[@]}"; do echo "bench $RAW/run-seed$s $s $(held_out_options "$s")"; done
  for s in 0 "${HELD[@]}"; do
    for stratum in near far; do echo "strata_bench $OUT/layout-strata/s${s}_${stratum}_10 $s $stratum"; done
    echo "bench $OUT/more-demos/seed$s $s --agents adaptive-mode-policy --set n_per_mode=8 --set baseline_42=false" \
         "$( [ "$s" = 0 ] || echo --set trials_50=0 )"
    echo "bench $OUT/fit-window0-shrinkage05/seed$s $s --set time_window=0 --set shrinkage=0.5 $(held_out_options "$s")"
  done
} | pairwise

# The committed layout: seed 0's run at the top of the folder, the held-out runs as seedS.md + seedS_rollouts.csv.
for f in table.md table.csv rollouts.csv fig_4_25_belief.png fig_4_28_cost.png; do
  cp "$RAW/seed0-run/$f" "$OUT/$f"
done
for s in "${HELD[@]}"; do
  cp "$RAW/run-seed$s/table.md" "$OUT/held-out-seeds/seed$s.md"
  cp "$RAW/run-seed$s/rollouts.csv" "$OUT/held-out-seeds/seed${s}_rollouts.csv"
done
# The other runs keep only what is committed of them: table.md and rollouts.csv.
for d in "$OUT"/layout-strata/s*_10 "$OUT"/more-demos/seed* "$OUT"/fit-window0-shrinkage05/seed*; do
  mv "$d/log.txt" "$RAW/$(basename "$(dirname "$d")")_$(basename "$d").log"
  rm -f "$d"/*.png "$d/table.csv"
done
ROLLOUTS=("$OUT/rollouts.csv" "$OUT"/held-out-seeds/seed*_rollouts.csv)
"$PYTHON" "$HERE/held-out-seeds/summarize.py" "${ROLLOUTS[@]}" > "$OUT/held-out-seeds/summary.md"
"$PYTHON" "$HERE/held-out-seeds/geometry.py" "${ROLLOUTS[@]}" > "$OUT/held-out-seeds/geometry.md"
"$PYTHON" "$HERE/layout_strata_study.py" summarize "$OUT"/layout-strata/s*_near_10 "$OUT"/layout-strata/s*_far_10 \
  > "$OUT/layout-strata/summary.generated.md"
"$PYTHON" "$HERE/layout_strata_study.py" yield-geometry "$OUT"/layout-strata/s*_10 "${ROLLOUTS[@]}" \
  >> "$OUT/layout-strata/summary.generated.md"
if [ "$OUT" = "$HERE" ]; then  # these three read the committed runs in place
  "$PYTHON" "$HERE/held-out-seeds/yield_evidence.py" > "$HERE/held-out-seeds/yield_evidence.md"
  N_PER_MODE=8 "$PYTHON" "$HERE/held-out-seeds/yield_evidence.py" > "$HERE/held-out-seeds/yield_evidence_8.md"
  "$PYTHON" "$HERE/held-out-seeds/hold_evidence.py" > "$HERE/held-out-seeds/hold_evidence.md"
fi
"$PYTHON" "$HERE/compare_runs.py" "$OUT/more-demos" "8 demonstrations per mode" > "$OUT/more-demos/table.md"
"$PYTHON" "$HERE/compare_runs.py" "$OUT/fit-window0-shrinkage05" "time_window 0, shrinkage 0.5" \
  > "$OUT/fit-window0-shrinkage05/table.md"
echo "done (logs and the full runs of seed 0 and 3-7 in $RAW): update README.md here," \
  "layout-strata/table.md (from summary.generated.md) and the repository README"
