"""Study: the posterior search's cost against what the env writes, with and without the depth term.

The 5.5 search minimizes ``writing_cost`` (forward kinematics, no contact). A motion commanded into
the board is stopped by it in ``ImageToMotionWriting-v0`` and dragged by friction, so its ink is not
where forward kinematics puts it. This runs one CEM search (the benchmark's settings of the time,
with the diagonal proposal it used until 2026-12-25, run 0's seed for the straight line) per novel
symbol, from the straight line and from the AssocVAE's guess, with ``penetration_weight`` 0 (the
cost before 2026-12-24's change), 1e4 and 1e5 (the default), and executes each final motion in
the env.

    IOCGYM_DATA=... python docs/image-to-motion/penetration_study.py [MODEL.pt]

MODEL defaults to ``results/image-to-motion/assoc_vae.pt`` (``iocgym bench image-to-motion`` saves
it); ~6 min on 2 cores. Writes ``docs/image-to-motion/penetration.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from posterior_cases import posterior_setup  # torch before any GL context
from iocgym.agents.posterior_optimization import motion_scale, optimize_motion
from iocgym.benchmarks.common import markdown_table
from iocgym.datasets import image_motion as im
from iocgym.envs.image_to_motion_writing import ImageToMotionWritingEnv

WEIGHTS = (0.0, 1e4, 1e5)


def main() -> None:
    setup = posterior_setup()
    model, vae, train, line = setup.model, setup.vae, setup.train, setup.line
    scale = motion_scale(train.motions)
    env = ImageToMotionWritingEnv(symbols="novel")
    rows = []
    for k, (sym, target) in enumerate(im.novel_symbols().items()):
        for init_name, start in (("straight line", line), ("AssocVAE full", vae.predict(target[None])[0])):
            for weight in WEIGHTS:
                cost = im.writing_cost(target, penetration_weight=weight)
                res = optimize_motion(cost, start, scale=scale, n_samples=50, n_iter=20, init_std=0.5,
                                      random_state=[0, 11, k])
                heights = im.writing_paths(res.motion[None])[1][0]
                drawn = env.written_image(res.motion)[0].astype(np.float64)
                rows.append({"symbol": sym, "start": init_name, "penetration_weight": f"{weight:g}",
                             "searched cost": round(res.cost, 1),
                             "pixel SSE executed in the env": round(float(np.sum((drawn - target) ** 2)), 1),
                             "deepest commanded tip (mm)": round(float(-heights.min()) * 1e3, 1),
                             "path deeper than 1.5 mm": f"{np.mean(heights < -im.INK_THRESHOLD):.0%}"})
                print(rows[-1], flush=True)
    env.close()
    summary = []
    for weight in WEIGHTS:
        sel = [r for r in rows if r["penetration_weight"] == f"{weight:g}"]
        ratio = [r["pixel SSE executed in the env"] / r["searched cost"] for r in sel]
        wins = sum(a["pixel SSE executed in the env"] > b["pixel SSE executed in the env"]
                   for a, b in zip(sel[0::2], sel[1::2]))  # straight line, then AssocVAE, per symbol
        summary.append({"penetration_weight": f"{weight:g}",
                        "executed / searched, median [min, max]": f"{np.median(ratio):.2f} [{min(ratio):.2f}, {max(ratio):.2f}]",
                        "AssocVAE full below the straight line in the env": f"{wins} of {len(sel) // 2}"})
    out = Path(__file__).with_name("penetration.md")
    out.write_text(markdown_table(summary, list(summary[0])) + "\n\n" + markdown_table(rows, list(rows[0])) + "\n\n"
                   f"- model {model}; one CEM run per case (20 iterations x 50 samples, init sd 0.5 x training sd), "
                   "seed [0, 11, symbol index]; the env executes each final motion (servo, pen contact, friction).\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
