"""Study: does the AssocVAE's start still matter with a longer search, or with a proposal from the model?

The benchmark's posterior search (5.5, Fig. 5.11-5.12) runs 20 CEM iterations x 50 samples in the
full coefficient space with the training motions' covariance as the proposal (sd 0.5), and the
AssocVAE-seeded search ends below the straight line's on 6 of the 7 novel symbols (the triangle
ties). Two questions, on new CEM seeds ``[2, 11, symbol index, run]``, 10 runs per symbol and start:

- **Part 1, the budget**: the same searches run 60 iterations; the best cost found after 10, 20,
  40 and 60 (a 60-iteration run's first 20 iterations are exactly the 20-iteration run with the
  same seed). Is the AssocVAE's lead a head start that the straight line makes up, or a better
  basin?
- **Part 2, a proposal from the model** (beyond the thesis, which gives every initializer the same
  CEM settings): the AssocVAE-seeded search with the covariance
  ``0.5 * C_data + 0.5 * J J^T``, ``J`` the motion decoder's Jacobian at the image's encoding
  (central differences, step 1e-3 in z): one latent prior sd along each latent axis, so the
  samples move more where the model says letters like this one vary. One setting, declared before
  the run; 20 iterations.

    IOCGYM_DATA=... python docs/image-to-motion/posterior_budget_study.py [MODEL.pt]

MODEL defaults to ``results/image-to-motion/assoc_vae.pt`` (``iocgym bench image-to-motion``
saves it); ~7 min on 2 cores. Writes ``docs/image-to-motion/posterior_budget.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from posterior_cases import posterior_setup  # torch before any GL context
from iocgym.agents.assoc_vae import AssocVAE
from iocgym.agents.posterior_optimization import (
    PosteriorResult, motion_covariance_basis, optimize_motion,
)
from iocgym.benchmarks.common import markdown_table, welch_interval
from iocgym.datasets import image_motion as im

N_RUNS = 10
N_ITER = 60
CHECKPOINTS = (10, 20, 40, 60)
MODEL_WEIGHT = 0.5  # share of J J^T in the part-2 covariance


def best_after(res: PosteriorResult, n: int) -> float:
    """The best cost a run with ``n`` iterations would have returned (same seed)."""
    return float(min(res.cost_samples[:n].min(), res.cost_at_mean[: n + 1].min()))


def decoder_jacobian(vae: AssocVAE, z: np.ndarray, step: float = 1e-3) -> np.ndarray:
    """``(147, k)`` d motion / d z at ``z (k,)`` by central differences."""
    E = np.eye(z.size) * step
    plus, minus = vae.decode_motions(z[None] + E), vae.decode_motions(z[None] - E)
    return ((plus - minus) / (2 * step)).T


def interval(a: np.ndarray, b: np.ndarray) -> str:
    """mean(a) - mean(b) with Welch's 95% t interval (the runs are independent)."""
    d, lo, hi = welch_interval(a, b)
    return f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}]"


def beyond(pairs: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, str]:
    """On how many symbols the first start's mean is below / above the second's beyond the 95% interval."""
    bounds = np.array([welch_interval(a, b)[1:] for a, b in pairs])
    return {"lower beyond the 95% interval": f"{np.sum(bounds[:, 1] < 0)} of {len(pairs)}",
            "higher beyond it": f"{np.sum(bounds[:, 0] > 0)} of {len(pairs)}"}


def main() -> None:
    t0 = time.time()
    setup = posterior_setup()
    model, vae, train, line = setup.model, setup.vae, setup.train, setup.line
    L_data = motion_covariance_basis(train.motions)
    C_data = L_data @ L_data.T
    part1, part2, finals, shaped_finals = [], [], {}, {}
    for k, (sym, target) in enumerate(im.novel_symbols().items()):
        cost = im.writing_cost(target)
        blank = float(np.sum(target**2))
        z = vae.encode_images(target[None])[0][0]
        guess = vae.decode_motions(z[None])[0]
        J = decoder_jacobian(vae, z)
        L_model = np.linalg.cholesky((1 - MODEL_WEIGHT) * C_data + MODEL_WEIGHT * J @ J.T)
        runs = {name: [optimize_motion(cost, start, scale=L_data, n_samples=50, n_iter=N_ITER, init_std=0.5,
                                       random_state=[2, 11, k, r]) for r in range(N_RUNS)]
                for name, start in (("straight line", line), ("AssocVAE full", guess))}
        best = {name: {n: np.array([best_after(r, n) for r in res]) for n in CHECKPOINTS} for name, res in runs.items()}
        finals[sym] = best
        for n in CHECKPOINTS:
            a, b = best["AssocVAE full"][n], best["straight line"][n]
            part1.append({"symbol": sym, "iterations": n,
                          "straight line": f"{b.mean():.1f} +- {b.std(ddof=1):.1f}",
                          "AssocVAE full": f"{a.mean():.1f} +- {a.std(ddof=1):.1f}",
                          "AssocVAE - straight line [95% CI]": interval(a, b),
                          "as a fraction of writing nothing (line, AssocVAE)": f"{b.mean() / blank:.2f}, {a.mean() / blank:.2f}"})
            print(part1[-1], flush=True)
        shaped = np.array([optimize_motion(cost, guess, scale=L_model, n_samples=50, n_iter=20, init_std=0.5,
                                           random_state=[2, 11, k, r]).cost for r in range(N_RUNS)])
        shaped_finals[sym] = shaped
        a20, b20 = best["AssocVAE full"][20], best["straight line"][20]
        part2.append({"symbol": sym, "trace J J^T / trace C_data": f"{np.trace(J @ J.T) / np.trace(C_data):.2f}",
                      "straight line (data proposal)": f"{b20.mean():.1f} +- {b20.std(ddof=1):.1f}",
                      "AssocVAE full (data proposal)": f"{a20.mean():.1f} +- {a20.std(ddof=1):.1f}",
                      "AssocVAE full (model proposal)": f"{shaped.mean():.1f} +- {shaped.std(ddof=1):.1f}",
                      "model proposal - straight line [95% CI]": interval(shaped, b20),
                      "model - data proposal [95% CI]": interval(shaped, a20)})
        print(part2[-1], flush=True)
    symbols = list(finals)
    blanks = [float(np.sum(t**2)) for t in im.novel_symbols().values()]
    summary = []
    for n in CHECKPOINTS:
        a = [finals[s]["AssocVAE full"][n].mean() for s in symbols]
        b = [finals[s]["straight line"][n].mean() for s in symbols]
        summary.append({"iterations": n,
                        "straight line, mean fraction of writing nothing": round(float(np.mean(np.divide(b, blanks))), 3),
                        "AssocVAE full": round(float(np.mean(np.divide(a, blanks))), 3),
                        "AssocVAE full lower (symbols)": f"{sum(x < y for x, y in zip(a, b))} of {len(symbols)}",
                        **beyond([(finals[s]["AssocVAE full"][n], finals[s]["straight line"][n]) for s in symbols])})
    m = [shaped_finals[s].mean() for s in symbols]
    b20 = [finals[s]["straight line"][20].mean() for s in symbols]
    summary.append({"iterations": "20, model proposal",
                    "straight line, mean fraction of writing nothing": summary[1]["straight line, mean fraction of writing nothing"],
                    "AssocVAE full": round(float(np.mean(np.divide(m, blanks))), 3),
                    "AssocVAE full lower (symbols)": f"{sum(x < y for x, y in zip(m, b20))} of {len(symbols)}",
                    **beyond([(shaped_finals[s], finals[s]["straight line"][20]) for s in symbols])})
    out = Path(__file__).with_name("posterior_budget.md")
    out.write_text(
        "# The posterior search's budget, and a proposal from the model (5.5, Fig. 5.12)\n\n"
        "Written by `posterior_budget_study.py`. Cost = `writing_cost` (the benchmark's); 50 samples per iteration, "
        f"{N_RUNS} CEM runs per symbol and start with seeds [2, 11, symbol index, run], the same for every start; "
        "the training motions' covariance as the proposal (sd 0.5) unless marked. Cost after n iterations = the "
        "best a run of n iterations returns; intervals: Welch's t over the runs.\n\n"
        + markdown_table(summary, list(summary[0])) + "\n\n## Part 1: the best cost after 10-60 iterations\n\n"
        + markdown_table(part1, list(part1[0])) + "\n\n"
        f"## Part 2: the AssocVAE-seeded search with {1 - MODEL_WEIGHT:g} C_data + {MODEL_WEIGHT:g} J J^T (20 iterations)\n\n"
        + markdown_table(part2, list(part2[0])) + "\n\n"
        f"- model {model}; {time.time() - t0:.0f} s on 2 cores.\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
