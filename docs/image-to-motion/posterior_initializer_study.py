"""Study: does a better image reader give a better start for the posterior search (Fig. 5.11-5.12)?

The ``image-to-motion`` benchmark seeds the CEM of 5.5 with the thesis's AssocVAE (MLP image
encoder). Its guess for the moon draws no closer to the target than the straight line does. Here
the conv-encoder AssocVAE (``image_encoder="conv"``, 0.65x the GMM's motion error against 0.77x)
seeds the same search, next to the benchmark's own initializers: the same training split, the
same model settings (both fits reproduce the benchmark's rows), the same CEM settings, 5 CEM runs
per symbol and initializer. The straight-line and MLP rows use the benchmark's seeds; the conv
rows use other seeds than the benchmark's own ``assoc-vae conv`` rows (added after this study),
so the two are independent measurements. Nothing is chosen on it.
About 30 min on 2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/posterior_initializer_study.py

Part 2 asks whether the result depends on the model's own seed: the MLP and the conv AssocVAE
refitted with ``random_state`` 1 and 2 (everything else the same) seed the same searches, with the
same CEM seeds as the benchmark's MLP rows.

It writes ``posterior_initializer.md`` beside this file.
"""
import time
from pathlib import Path

import numpy as np
import torch
from iocgym.agents import assoc_vae as av
from iocgym.agents.posterior_optimization import optimize_motion, pixel_cost, straight_line_motion
from iocgym.datasets.image_motion import draw_images, load_image_motion, motions_to_joints, novel_symbols

torch.set_num_threads(2)
OUT = Path(__file__).with_name("posterior_initializer.md")
SETTINGS = dict(latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, random_state=0, early_stopping="loss",
                motion_std=0.3, patience=30, n_threads=1)
N_SEEDS, N_ITER = 5, 20
BENCH_METHODS = 7  # the benchmark's initializers per symbol (line, full, latent, 4 GMMs): its task index k
t0 = time.time()

data = load_image_motion(n_per_char=200, seed=0, progress=False, n_jobs=2)
train, test = data.split(test_fraction=0.2, seed=0)
models = {enc: av.AssocVAE(**SETTINGS, image_encoder=enc).fit(train.images, train.motions, groups=train.groups)
          for enc in ("mlp", "conv")}
for enc in ("mlp", "conv"):  # part 2: the same models with other seeds
    for model_seed in (1, 2):
        models[f"{enc}-seed{model_seed}"] = av.AssocVAE(**{**SETTINGS, "random_state": model_seed}, image_encoder=enc).fit(
            train.images, train.motions, groups=train.groups)
joints = motions_to_joints(train.motions)
line = straight_line_motion(joints[:, 0].mean(axis=0), joints[:, -1].mean(axis=0))
scale = train.motions.std(axis=0)
scale = np.maximum(scale, 1e-3 * scale.max())
symbols = novel_symbols()
methods = ["straight-line", "mlp full", "mlp latent", "conv full", "conv latent"]
seed_methods = [f"{enc}-seed{s} {space}" for enc in ("mlp", "conv") for s in (1, 2) for space in ("full", "latent")]
bench_offset = {"straight-line": 0, "mlp full": 1, "mlp latent": 2}  # the benchmark's seeds for its rows
bench_offset.update({m: 1 if m.endswith("full") else 2 for m in seed_methods})  # the MLP rows' CEM seeds

initial, final = {}, {}
for i, (sym, target) in enumerate(symbols.items()):
    cost = pixel_cost(draw_images, target)
    for j, method in enumerate(methods + seed_methods):
        k = i * BENCH_METHODS + bench_offset[method] if method in bench_offset else 1000 + i * len(methods) + j
        enc, _, space = method.partition(" ")
        runs = []
        for r in range(N_SEEDS):
            common = dict(n_iter=N_ITER, init_std=0.5, random_state=[0, 11, k] + ([r] if r else []))
            if space == "latent":
                z0 = models[enc].encode_images(target[None])[0][0]
                res = optimize_motion(cost, z0, 1.0, decode=models[enc].decode_motions, n_samples=20, **common)
            else:
                init = line if method == "straight-line" else models[enc].predict(target[None])[0]
                res = optimize_motion(cost, init, scale, n_samples=50, **common)
            runs.append(res)
        initial[sym, method] = runs[0].initial_cost
        final[sym, method] = np.array([res.cost for res in runs])
    print(sym, {m: round(float(final[sym, m].mean()), 1) for m in methods + seed_methods}, f"[{time.time() - t0:.0f} s]",
          flush=True)


def win_line(m: str) -> str:
    """How often ``m`` ends below the straight line: by the mean per symbol, and seed-paired."""
    wins = sum(final[s, m].mean() < final[s, "straight-line"].mean() for s in symbols)
    paired = sum(int(np.sum(final[s, m] < final[s, "straight-line"])) for s in symbols)
    return (f"- {m}: lower mean final cost than the straight line on {wins} of {len(symbols)} symbols, "
            f"{paired} of {len(symbols) * N_SEEDS} seed-paired runs.")


lines = ["# Posterior search (Fig. 5.12) seeded by the conv-encoder AssocVAE", "",
         "Written by `posterior_initializer_study.py`. Cost = pixel SSE of the drawn image; CEM 20 iterations, "
         "initial sd 0.5 (x training sd per coefficient, 50 samples; or around the latent encoding, 20 samples); "
         f"{N_SEEDS} runs per cell: final cost mean +- sd (initial guess's cost in brackets). The straight line and "
         "the MLP rows use the benchmark's seeds and reproduce its table.", "",
         "| symbol | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
for sym in symbols:
    lines.append(f"| {sym} | " + " | ".join(f"{final[sym, m].mean():.1f} +- {final[sym, m].std(ddof=1):.1f} "
                                            f"({initial[sym, m]:.1f})" for m in methods) + " |")
lines += [""] + [win_line(m) for m in methods[1:]]
lines += ["", "## The models with other seeds", "",
          "The MLP and conv AssocVAEs refitted with `random_state` 1 and 2; the same CEM seeds as the benchmark's MLP "
          "rows (seed 0 is the table above).", "",
          "| symbol | straight-line | " + " | ".join(seed_methods) + " |", "|---|" + "---|" * (1 + len(seed_methods))]
for sym in symbols:
    lines.append(f"| {sym} | {final[sym, 'straight-line'].mean():.1f} | " + " | ".join(
        f"{final[sym, m].mean():.1f} +- {final[sym, m].std(ddof=1):.1f} ({initial[sym, m]:.1f})" for m in seed_methods) + " |")
lines += [""] + [win_line(m) for m in seed_methods]
test_err = {name: float(np.linalg.norm(m.predict(test.images) - test.motions, axis=1).mean()) for name, m in models.items()}
lines += ["", "Test motion error of the models: " + ", ".join(f"{k} {v:.3f}" for k, v in test_err.items())
          + " (benchmark table: MLP 0.434, conv 0.367).", "",
          f"Fits {models['mlp'].fit_time_s_:.0f} s and {models['conv'].fit_time_s_:.0f} s; total {time.time() - t0:.0f} s "
          "on 2 cores."]
OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
