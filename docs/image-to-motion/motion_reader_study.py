"""Test-split study: how close can any learned image reader get to the issue's 0.5x motion error?

The AssocVAE's motion error is 0.77x the best GMM's (0.427 against 0.555 on the benchmark's
machine); 0.5x would be about 0.28. The benchmark's oracles regress the motion from the *exact*
pen path (0.26-0.29 from its shape). This study asks the same question of readers that only see
the 28 x 28 image, trained directly (supervised) on the training pairs to predict the motion
coefficients, with no latent bottleneck and no generative model:

- ridge regression on the pixels,
- RBF kernel ridge regression on the pixels,
- a CNN regressor (the recognizer's three conv layers, a 256-unit ReLU layer, 147 outputs; Adam
  lr 1e-3, batch 64, mean squared error on the centred coefficients, early stopping with
  patience 10 on the validation letters). Images are not augmented: a shifted or rotated image is
  drawn by another motion.

Hyperparameters (ridge and kernel grids, the CNN's epoch) are chosen on the AssocVAE's own
group-wise validation split of the training letters (10 %, seed 0); the chosen reader is then
refitted on the whole training split (the CNN keeps its early-stopped weights) and scored once on
the test split, with the AssocVAE and the diagonal GMM (K = 350, the best GMM of the benchmark)
fitted in the same run. About 7 min on 2 cores once the data set is cached:

    IOCGYM_DATA=../shared/datasets python docs/image-to-motion/motion_reader_study.py

It writes ``motion_reader.md`` beside this file.
"""
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
from iocgym.agents import assoc_vae as av
from iocgym.agents import make
from iocgym.datasets.image_motion import load_image_motion
from sklearn.kernel_ridge import KernelRidge
from sklearn.linear_model import Ridge

SEED = 0
OUT = Path(__file__).with_name("motion_reader.md")
torch.set_num_threads(2)


def errors(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(pred - truth, axis=1)


def fit_cnn(x: np.ndarray, y: np.ndarray, xv: np.ndarray, yv: np.ndarray, max_epochs: int = 200,
            patience: int = 10) -> tuple[nn.Module, int, list[float]]:
    """Early-stopped on the validation error (the metric of Fig. 5.9); returns the best weights."""
    torch.manual_seed(SEED)
    gen = torch.Generator().manual_seed(SEED + 1)
    net = av._ConvImageEncoder(256, y.shape[1])  # the AssocVAE's conv trunk, here a regressor
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    X, Y = torch.from_numpy(x[:, None].astype(np.float32)), torch.from_numpy(y.astype(np.float32))
    Xv = torch.from_numpy(xv[:, None].astype(np.float32))
    best, best_epoch, best_state, curve = np.inf, -1, None, []
    for epoch in range(max_epochs):
        net.train()
        perm = torch.randperm(len(X), generator=gen)
        for b in range(0, len(X), 64):
            i = perm[b:b + 64]
            loss = ((net(X[i]) - Y[i]) ** 2).sum(1).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        net.eval()
        with torch.no_grad():
            err = float(errors(net(Xv).numpy(), yv).mean())
        curve.append(err)
        if err < best:
            best, best_epoch, best_state = err, epoch, {k: v.clone() for k, v in net.state_dict().items()}
        elif epoch - best_epoch >= patience:
            break
    net.load_state_dict(best_state)
    return net, best_epoch, curve


t0 = time.time()
data = load_image_motion(n_per_char=200, seed=SEED, progress=True, n_jobs=2)
train, test = data.split(test_fraction=0.2, seed=SEED)
val_idx, tr_idx = av._split_indices(len(train), 0.1, np.random.default_rng(SEED), train.groups)
mean_motion = train.motions[tr_idx].mean(axis=0)
flat = train.images.reshape(len(train), -1).astype(np.float64)
flat_test = test.images.reshape(len(test), -1).astype(np.float64)
rows, notes = [], []

# ---- references fitted in this run: the package's AssocVAE and the best GMM of the benchmark
vae = make("assoc-vae", latent_dim=16, assoc_weight=1.0, lr=1e-3, max_epochs=300, n_threads=1, random_state=SEED,
           early_stopping="loss", motion_std=0.3, patience=30, progress=False).fit(
    train.images, train.motions, groups=train.groups)
rows.append(("AssocVAE (the package, latent 16, lambda 1)", errors(vae.predict(test.images), test.motions),
             vae.fit_time_s_))
tg = time.perf_counter()
gmm = make("gmm-diag", random_state=SEED).fit(train.images, train.motions, groups=train.groups)
rows.append((f"GMM diag (K = {gmm.n_components_})", errors(gmm.predict(test.images), test.motions),
             time.perf_counter() - tg))
print(f"references done at {time.time() - t0:.0f} s", flush=True)

# ---- ridge on the pixels
val_err = {}
for alpha in (1.0, 10.0, 100.0, 1e3, 1e4, 1e5):
    r = Ridge(alpha=alpha).fit(flat[tr_idx], train.motions[tr_idx])
    val_err[alpha] = float(errors(r.predict(flat[val_idx]), train.motions[val_idx]).mean())
alpha = min(val_err, key=val_err.get)
tr = time.perf_counter()
pred = Ridge(alpha=alpha).fit(flat, train.motions).predict(flat_test)
rows.append((f"ridge on the pixels (alpha {alpha:g})", errors(pred, test.motions), time.perf_counter() - tr))
notes.append("ridge validation error: " + ", ".join(f"alpha {a:g}: {e:.3f}" for a, e in val_err.items()))
print(notes[-1], flush=True)

# ---- RBF kernel ridge on the pixels (gamma relative to the mean squared distance scale 1 / dim)
dim = flat.shape[1]
val_err = {}
for g in (3.0, 10.0, 30.0, 100.0):
    for a in (1e-3, 1e-2, 1e-1):
        k = KernelRidge(alpha=a, kernel="rbf", gamma=g / dim).fit(flat[tr_idx], train.motions[tr_idx] - mean_motion)
        val_err[(g, a)] = float(errors(k.predict(flat[val_idx]) + mean_motion, train.motions[val_idx]).mean())
        print(f"  kernel ridge gamma {g:g}/dim alpha {a:g}: {val_err[(g, a)]:.3f}", flush=True)
g, a = min(val_err, key=val_err.get)
tk = time.perf_counter()
full_mean = train.motions.mean(axis=0)
pred = KernelRidge(alpha=a, kernel="rbf", gamma=g / dim).fit(flat, train.motions - full_mean).predict(flat_test) + full_mean
rows.append((f"kernel ridge on the pixels (RBF, gamma {g:g}/dim, alpha {a:g})", errors(pred, test.motions),
             time.perf_counter() - tk))
notes.append("kernel ridge validation error: " + ", ".join(f"gamma {g_:g}/dim alpha {a_:g}: {e:.3f}"
                                                            for (g_, a_), e in val_err.items()))
print(f"kernel ridge done at {time.time() - t0:.0f} s", flush=True)

# ---- CNN regressor, early-stopped on the validation letters
tc = time.perf_counter()
net, best_epoch, curve = fit_cnn(train.images[tr_idx], train.motions[tr_idx] - mean_motion, train.images[val_idx],
                                 train.motions[val_idx] - mean_motion)
with torch.no_grad():
    pred = net(torch.from_numpy(test.images[:, None].astype(np.float32))).numpy() + mean_motion
rows.append((f"CNN regressor (epoch {best_epoch + 1} of {len(curve)}, early-stopped)", errors(pred, test.motions),
             time.perf_counter() - tc))
notes.append(f"CNN validation error by epoch: best {min(curve):.3f} at epoch {best_epoch + 1}; first {curve[0]:.3f}")
print(notes[-1], flush=True)

gmm_err = rows[1][1].mean()
lines = ["# Fig. 5.9: supervised image readers against the AssocVAE (test split)", "",
         f"{len(train)} training / {len(test)} test pairs (200 per character, seed 0, split by origin). Every reader sees "
         "only the 28 x 28 image; hyperparameters chosen on the AssocVAE's group-wise validation split of the training "
         "letters. Error = Euclidean distance in motion-coefficient space per test letter (Fig. 5.9's metric); ratio = "
         "mean error / the diagonal GMM's mean error in this run. Written by `motion_reader_study.py`.", "",
         "| reader | test motion error (mean +- sd) | ratio to GMM diag | fit (s) |", "|---|---|---|---|"]
for name, err, fit_s in rows:
    lines.append(f"| {name} | {err.mean():.3f} +- {err.std():.3f} | {err.mean() / gmm_err:.2f} | {fit_s:.0f} |")
lines += [""] + [f"- {n}" for n in notes] + ["", f"Total time {time.time() - t0:.0f} s on 2 cores."]
OUT.write_text("\n".join(lines) + "\n")
print("\n".join(lines))
