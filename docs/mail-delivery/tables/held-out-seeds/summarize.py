"""Pool the Table 4.2 rollouts of several ``mail-delivery-tables`` runs and say what the robot did in each cell.

Reads the ``rollouts.csv`` files the benchmark writes (one row per rollout) and prints, for the
proposed approach, every (robot mode R, person mode H) cell: successes, the executed modes of the
rollouts and how many rollouts switched the followed mode at least once:

    python docs/mail-delivery/tables/held-out-seeds/summarize.py docs/mail-delivery/tables/rollouts.csv \\
        docs/mail-delivery/tables/held-out-seeds/seed*_rollouts.csv
"""
import csv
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
