"""Pool the Table 4.2 rollouts of several ``mail-delivery-tables`` runs and say what the robot did in each cell.

Reads the ``rollouts.csv`` files the benchmark writes (one row per rollout) and prints, for the
proposed approach, every (robot mode R, person mode H) cell: successes, the executed modes of the
rollouts and how many rollouts switched the followed mode at least once; for runs that record
them (the columns ``first_switch_s`` and ``person_let_go_s``, 2026-12-24 on), also when the robot
first switched and when the person let go:

    python docs/mail-delivery/tables/held-out-seeds/summarize.py docs/mail-delivery/tables/rollouts.csv \\
        docs/mail-delivery/tables/held-out-seeds/seed*_rollouts.csv
"""
import csv
import statistics
import sys
from collections import Counter, defaultdict

cells = defaultdict(list)
for path in sys.argv[1:]:
    with open(path) as fh:
        for row in csv.DictReader(fh):
            if row["part"] == "Table 4.2" and row["method"] == "Proposed Approach":
                cells[int(row["robot_mode"]), int(row["person_mode"])].append(row)
print(f"Table 4.2 of the proposed approach pooled over {len(sys.argv) - 1} run(s) (R = the robot's initial mode, "
      "H = the person's; executed -1 = the mail in no consistent box), from `summarize.py`.\n")
print("| R | H | expected | success | executed modes | rollouts that switched mode |")
print("|---|---|---|---|---|---|")
total = wins = 0
for (R, H), rows in sorted(cells.items()):
    ok = sum(int(r["success"]) for r in rows)
    total, wins = total + len(rows), wins + ok
    executed = Counter(int(r["executed"]) for r in rows)
    shown = ", ".join(f"{m}: {n}" if m >= 0 else f"none: {n}" for m, n in sorted(executed.items()))
    switched = sum(int(r["switches"]) > 0 for r in rows)
    print(f"| {R} | {H} | {rows[0]['expected']} | {ok}/{len(rows)} | {shown} | {switched}/{len(rows)} |")
print(f"\nall: {wins}/{total} from {len(sys.argv) - 1} file(s)")

# Runs from 2026-12-24 on also record when the robot first switched and when the person let go.
timed = {k: [r for r in rows if r.get("person_let_go_s") is not None] for k, rows in cells.items()}
if any(timed.values()):
    def median(values):
        return f"{statistics.median(values):.2f}" if values else "-"

    print("\nWhen the robot switched and when the person let go (rollouts with these columns; s from the "
          "start of the episode, medians; 'before' = the first switch came before the person let go or "
          "the person never did):\n")
    print("| R | H | outcome | rollouts | person let go | let go at | robot switched | first switch at | switched before |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (R, H), rows in sorted(timed.items()):
        for outcome, group in (("success", [r for r in rows if r["success"] == "1"]),
                               ("miss", [r for r in rows if r["success"] != "1"])):
            if not group:
                continue
            let_go = [float(r["person_let_go_s"]) for r in group if r["person_let_go_s"]]
            switch = [float(r["first_switch_s"]) for r in group if r["first_switch_s"]]
            before = sum(1 for r in group if r["first_switch_s"] and (
                not r["person_let_go_s"] or float(r["first_switch_s"]) < float(r["person_let_go_s"])))
            print(f"| {R} | {H} | {outcome} | {len(group)} | {len(let_go)} | {median(let_go)} | {len(switch)} | "
                  f"{median(switch)} | {before} |")
