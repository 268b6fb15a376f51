"""Study: is mailbox 0's place on the way the cause of the weak hold R2 H0?

The diagnosis in ``mail_delivery_tables.py`` and the README: a mode-2 delivery that the person
pulls to mailbox 0 and holds there looks like a slower mode 1, because mailbox 0 lies on the way
from the orange area to mailbox 1, so the robot switches to mode 1. ``held-out-seeds/geometry.md``
found no significant trend in the benchmark's own 30 R2 H0 rollouts (box 0 from the segment
orange - box 1: 7.4 cm on the successes, 5.2 cm on the misses, p = 0.17): too few layouts far off
the path. This study conditions on it instead: it runs the benchmark unchanged on layouts drawn by
the env's own sampler (:func:`~iocgym.datasets.mail_delivery.sample_layout`, its ranges unchanged)
and kept only when mailbox 0's centre lies within ``NEAR_MAX_CM`` (default 4) of the segment from
the orange area to mailbox 1 (``LAYOUT_STRATUM=near``), or at least ``FAR_MIN_CM`` (default 10)
from it (``far``; about 20 % of the sampler's layouts). Each stratum is a subset of the layouts
the benchmark draws; nothing else changes (the same demonstrations and fit, person, filter and
success rule: only the env's resets are patched, so Table 4.1, whose layouts the benchmark draws
itself, and the training demonstrations keep theirs). If
the diagnosis holds, R2 H0 succeeds more often on the far layouts, while the cells that do not
involve mailbox 0 as the person's goal stay where they are.

It patches the sampler for this process and runs the CLI (the fit and 90 Table 4.2 rollouts,
about 3 min on 2 cores)::

    LAYOUT_STRATUM=far python docs/mail-delivery/tables/layout_strata_study.py bench \\
        mail-delivery-tables --seed 0 --agents adaptive-mode-policy --set trials=1 --set trials_50=0 \\
        --set gif=false --set baseline_42=false --set trials_42=10 --out /tmp/strata_far_s0

``python docs/mail-delivery/tables/layout_strata_study.py summarize DIR [DIR ...]`` prints the
Table 4.2 cells of the runs with the strata's layout features (the folders are named
``*_near_*`` / ``*_far_*``); ``... yield-geometry DIR [DIR ...] ROLLOUTS.csv [...]`` relates the yield
R1 H2's outcome to the carry length over the strata runs and unpatched runs together (about 10 s).
Results: ``layout-strata/table.md``.
"""
import csv
import os
import sys
from pathlib import Path

import numpy as np

from iocgym.datasets import mail_delivery as md
from iocgym.envs import baxter_mail_delivery as env_module

sys.path.insert(0, str(Path(__file__).with_name("held-out-seeds")))
from geometry import segment_distance  # noqa: E402 (the held-out runs' layout analysis)

STRATUM = os.environ.get("LAYOUT_STRATUM", "far")
NEAR_MAX = float(os.environ.get("NEAR_MAX_CM", "4")) / 100
FAR_MIN = float(os.environ.get("FAR_MIN_CM", "10")) / 100
_sample_layout = md.sample_layout
NAMED = ((2, 0), (2, 1), (1, 2), (1, 0))
"""The cells reported one by one (R, H): the weak three and the other hold after the orange area."""


def box0_off_path(layout: md.Layout) -> float:
    """Mailbox 0's centre from the segment orange area - mailbox 1 (m)."""
    o, b0, b1 = layout.positions[[2, 3, 4], :2]
    return segment_distance(b0, o, b1)


def in_stratum(layout: md.Layout) -> bool:
    d = box0_off_path(layout)
    return d <= NEAR_MAX if STRATUM == "near" else d >= FAR_MIN


def stratified_sample_layout(rng=None, max_tries: int = 10_000) -> md.Layout:
    """:func:`~iocgym.datasets.mail_delivery.sample_layout` until the layout is in the stratum."""
    rng = np.random.default_rng(rng)
    for _ in range(max_tries):
        layout = _sample_layout(rng)
        if in_stratum(layout):
            return layout
    raise RuntimeError(f"no layout in stratum {STRATUM!r} after {max_tries} draws")


def summarize(dirs: list[str]) -> None:
    global STRATUM
    print("| stratum | run | R2 H0 | R2 H1 | R1 H2 | R1 H0 | other 5 cells | all | box 0 off path (cm), median "
          "| carry orange -> box 1 (cm), median |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    import gymnasium as gym

    import iocgym  # noqa: F401 (registers the environments)

    env = gym.make("iocgym/BaxterMailDelivery-v0").unwrapped
    pooled: dict[str, np.ndarray] = {}
    for d in dirs:
        stratum = "near" if "_near_" in Path(d).name else "far"
        STRATUM = stratum  # the layouts the run drew, rebuilt by the same patched sampler
        with open(Path(d) / "rollouts.csv") as fh:
            rows = [r for r in csv.DictReader(fh) if r["part"] == "Table 4.2" and r["method"] == "Proposed Approach"]
        grid = np.zeros((3, 3, 2), dtype=int)  # [R, H, (successes, rollouts)]
        off, carry = [], []
        for r in rows:
            R, H = int(r["robot_mode"]), int(r["person_mode"])
            grid[R, H] += [int(r["success"]), 1]
            env.reset(seed=int(r["seed"]), options={"mode": R})
            off.append(100 * box0_off_path(env.layout))
            carry.append(100 * float(np.linalg.norm(env.layout.positions[4, :2] - env.layout.positions[2, :2])))
        pooled[stratum] = pooled.get(stratum, 0) + grid
        print(_row(stratum, Path(d).name, grid, off, carry))
    for stratum, grid in pooled.items():
        print(_row(stratum, "pooled", grid, [], []))
    if {"near", "far"} <= set(pooled):
        from scipy.stats import fisher_exact

        print("\nNear against far, pooled (Fisher's exact test, two-sided):\n")
        print("| cell | near | far | p |")
        print("|---|---|---|---|")
        for R, H in NAMED:
            n, f = pooled["near"][R, H], pooled["far"][R, H]
            p = fisher_exact([[n[0], n[1] - n[0]], [f[0], f[1] - f[0]]]).pvalue
            print(f"| R{R} H{H} | {n[0]}/{n[1]} | {f[0]}/{f[1]} | {p:.2g} |")


def yield_geometry(paths: list[str]) -> None:
    """The R1 H2 layouts of strata runs (folders) and of unpatched runs (``rollouts.csv`` files):
    does the carry length orange -> box 1 or the ratio of the carries (box 2 / box 1) go with the
    misses? Mann-Whitney U per feature, and nested logistic fits (likelihood-ratio tests)."""
    global STRATUM
    import gymnasium as gym
    from scipy.optimize import minimize
    from scipy.stats import chi2, mannwhitneyu

    import iocgym  # noqa: F401 (registers the environments)

    env = gym.make("iocgym/BaxterMailDelivery-v0").unwrapped
    X, ok = [], []
    for path in paths:
        folder = Path(path).is_dir()
        if folder:
            STRATUM = "near" if "_near_" in Path(path).name else "far"
        env_module.sample_layout = stratified_sample_layout if folder else _sample_layout
        with open(Path(path) / "rollouts.csv" if folder else path) as fh:
            for r in csv.DictReader(fh):
                if (r["part"], r["method"], r["robot_mode"], r["person_mode"]) != ("Table 4.2", "Proposed Approach", "1", "2"):
                    continue
                env.reset(seed=int(r["seed"]), options={"mode": 1})
                o, b1, b2 = env.layout.positions[[2, 4, 5], :2]
                X.append([100 * np.linalg.norm(b1 - o), np.linalg.norm(b2 - o) / np.linalg.norm(b1 - o)])
                ok.append(r["success"] == "1")
    X, y = np.array(X), np.array(ok, dtype=float)
    print(f"\nR1 H2 over {len(y)} layouts ({int(y.sum())} successes; {len(paths)} runs):\n")
    print("| feature | successes: mean | misses: mean | Mann-Whitney p |")
    print("|---|---|---|---|")
    for j, name in enumerate(["carry orange -> box 1 (cm)", "carry ratio box 2 / box 1"]):
        p = mannwhitneyu(X[y == 1, j], X[y == 0, j]).pvalue
        print(f"| {name} | {X[y == 1, j].mean():.2f} | {X[y == 0, j].mean():.2f} | {p:.2g} |")

    def loglik(cols: list[int]) -> float:
        A = np.column_stack([np.ones(len(y))] + [(X[:, c] - X[:, c].mean()) / X[:, c].std() for c in cols])
        return -minimize(lambda w: np.sum(np.logaddexp(0, A @ w) - y * (A @ w)), np.zeros(A.shape[1])).fun

    both, carry, ratio = loglik([0, 1]), loglik([0]), loglik([1])
    print(f"\nLogistic fits of success (likelihood-ratio tests, 1 df; correlation of the two features "
          f"{np.corrcoef(X.T)[0, 1]:.2f}): the ratio beyond the carry p = {chi2.sf(2 * (both - carry), 1):.2g}, "
          f"the carry beyond the ratio p = {chi2.sf(2 * (both - ratio), 1):.2g}.")


def _row(stratum: str, name: str, grid: np.ndarray, off: list[float], carry: list[float]) -> str:
    def cell(R: int, H: int) -> str:
        return f"{grid[R, H, 0]}/{grid[R, H, 1]}"

    rest = sum(grid[R, H] for R in range(3) for H in range(3) if (R, H) not in NAMED)
    stats = f"{np.median(off):.1f} | {np.median(carry):.1f}" if off else " | "
    return (f"| {stratum} | {name} | " + " | ".join(cell(R, H) for R, H in NAMED)
            + f" | {rest[0]}/{rest[1]} | {grid[..., 0].sum()}/{grid[..., 1].sum()} | {stats} |")


if STRATUM not in ("near", "far"):
    raise SystemExit(f"LAYOUT_STRATUM must be 'near' or 'far', got {STRATUM!r}")
if __name__ == "__main__":
    # the env's resets only: the demonstrations keep theirs (patched here, not on import, so that
    # other studies can import this module's helpers without drawing strata layouts)
    env_module.sample_layout = stratified_sample_layout
    if sys.argv[1:2] == ["summarize"]:
        summarize(sys.argv[2:])
    elif sys.argv[1:2] == ["yield-geometry"]:
        yield_geometry(sys.argv[2:])
    else:
        from iocgym.cli import main

        sys.exit(main(sys.argv[1:]))
