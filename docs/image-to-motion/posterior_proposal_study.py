"""Study: the full-space posterior search's proposal, independent coefficients or the training covariance.

The 5.5 search in the full coefficient space (``"AssocVAE full"`` and every other initializer)
samples 147 RBF coefficients around its start. With a diagonal proposal (each coefficient
perturbed on its own, sd ``init_std`` x its training sd; the benchmark's default until
2026-12-25) and the board-respecting ``writing_cost``, the benchmark's full-space searches ended
near the cost of writing nothing. Here the same searches (20 iterations x 50 samples, 5 CEM runs
per symbol, the same seeds for both starts) run with that proposal and with one shaped by the
training motions' covariance (:func:`~iocgym.agents.posterior_optimization.motion_covariance_basis`,
shrunk 1% to its diagonal), at initial sd 0.3, 0.5 and 0.7 (0.5 is the benchmark's, chosen before
this study and kept), from the straight line and from the AssocVAE's guess; each final motion is
also executed in ``ImageToMotionWriting-v0``. Part 2 asks whether the AssocVAE's start beats the
straight line on a symbol beyond the noise of a CEM run: 20 more runs per symbol and start with
the benchmark's proposal (correlated, sd 0.5), the mean difference with a 95% t interval.

    IOCGYM_DATA=... python docs/image-to-motion/posterior_proposal_study.py [MODEL.pt]

MODEL defaults to ``results/image-to-motion/assoc_vae.pt`` (``iocgym bench image-to-motion``
saves it); ~12 min on 2 cores. Writes ``docs/image-to-motion/posterior_proposal.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from posterior_cases import posterior_setup  # torch before any GL context
from iocgym.agents.posterior_optimization import (
    motion_covariance_basis, motion_scale, optimize_motion,
)
from iocgym.benchmarks.common import markdown_table
from iocgym.datasets import image_motion as im
from iocgym.envs.image_to_motion_writing import ImageToMotionWritingEnv

INIT_STDS = (0.3, 0.5, 0.7)
N_RUNS = 5
N_RUNS_2 = 20  # part 2, seeds [1, 11, symbol index, run]


def main() -> None:
    t0 = time.time()
    setup = posterior_setup()
    model, vae, train, line = setup.model, setup.vae, setup.train, setup.line
    proposals = [("diagonal", 0.5, motion_scale(train.motions))]
    proposals += [("correlated", s, motion_covariance_basis(train.motions)) for s in INIT_STDS]
    env = ImageToMotionWritingEnv(symbols="novel")
    rows, finals = [], {}
    for k, (sym, target) in enumerate(im.novel_symbols().items()):
        cost = im.writing_cost(target)
        for start_name, start in (("straight line", line), ("AssocVAE full", vae.predict(target[None])[0])):
            for name, init_std, scale in proposals:
                res = [optimize_motion(cost, start, scale=scale, n_samples=50, n_iter=20, init_std=init_std,
                                       random_state=[0, 11, k, r]) for r in range(N_RUNS)]
                searched = np.array([r.cost for r in res])
                executed = np.array([np.sum((env.written_image(r.motion)[0].astype(np.float64) - target) ** 2)
                                     for r in res])
                finals[(sym, start_name, name, init_std)] = (searched, executed)
                rows.append({"symbol": sym, "blank image (writing nothing)": round(float(np.sum(target**2)), 1),
                             "start": start_name, "proposal": f"{name}, sd {init_std:g}",
                             "start cost": round(res[0].initial_cost, 1),
                             "searched cost, mean +- sd": f"{searched.mean():.1f} +- {searched.std(ddof=1):.1f}",
                             "executed in the env, mean +- sd": f"{executed.mean():.1f} +- {executed.std(ddof=1):.1f}"})
                print(rows[-1], flush=True)
    symbols = list(im.novel_symbols())
    basis = motion_covariance_basis(train.motions)
    part2 = []
    for k, (sym, target) in enumerate(im.novel_symbols().items()):
        cost = im.writing_cost(target)
        final = {name: np.array([optimize_motion(cost, start, scale=basis, n_samples=50, n_iter=20, init_std=0.5,
                                                 random_state=[1, 11, k, r]).cost for r in range(N_RUNS_2)])
                 for name, start in (("straight line", line), ("AssocVAE full", vae.predict(target[None])[0]))}
        diff = final["AssocVAE full"] - final["straight line"]  # independent runs: Welch's interval
        half = 1.96 * np.sqrt(final["AssocVAE full"].var(ddof=1) / N_RUNS_2 + final["straight line"].var(ddof=1) / N_RUNS_2)
        part2.append({"symbol": sym, "straight line": f"{final['straight line'].mean():.1f} +- {final['straight line'].std(ddof=1):.1f}",
                      "AssocVAE full": f"{final['AssocVAE full'].mean():.1f} +- {final['AssocVAE full'].std(ddof=1):.1f}",
                      "AssocVAE - straight line [95% CI]": f"{diff.mean():+.1f} [{diff.mean() - half:+.1f}, {diff.mean() + half:+.1f}]"})
        print(part2[-1], flush=True)
    env.close()
    summary = []
    for name, init_std, _ in proposals:
        def mean(sym: str, start: str, which: int) -> float:
            return float(finals[(sym, start, name, init_std)][which].mean())

        summary.append({
            "proposal": f"{name}, sd {init_std:g}",
            "straight line, mean searched cost over the symbols": round(np.mean([mean(s, "straight line", 0) for s in symbols]), 1),
            "AssocVAE full, mean searched cost": round(np.mean([mean(s, "AssocVAE full", 0) for s in symbols]), 1),
            "AssocVAE full below the straight line (searched)":
                f"{sum(mean(s, 'AssocVAE full', 0) < mean(s, 'straight line', 0) for s in symbols)} of {len(symbols)}",
            "(executed in the env)":
                f"{sum(mean(s, 'AssocVAE full', 1) < mean(s, 'straight line', 1) for s in symbols)} of {len(symbols)}"})
    out = Path(__file__).with_name("posterior_proposal.md")
    out.write_text(
        "# The full-space posterior search's proposal (5.5, Fig. 5.12)\n\n"
        "Written by `posterior_proposal_study.py`. Cost = `writing_cost` (the benchmark's); 20 iterations x 50 "
        f"samples, {N_RUNS} CEM runs per cell with seeds [0, 11, symbol index, run], the same for both starts and "
        "every proposal; 'executed in the env' = the final motions run in ImageToMotionWriting-v0.\n\n"
        + markdown_table(summary, list(summary[0])) + "\n\n" + markdown_table(rows, list(rows[0])) + "\n\n"
        f"## Part 2: {N_RUNS_2} runs per symbol and start (correlated, sd 0.5; seeds [1, 11, symbol index, run])\n\n"
        "Final searched cost, mean +- sd; the difference of the means with a 95% normal interval (Welch).\n\n"
        + markdown_table(part2, list(part2[0])) + "\n\n"
        f"- model {model}; {time.time() - t0:.0f} s on 2 cores.\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
