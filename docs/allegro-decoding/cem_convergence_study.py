"""Convergence study of the allegro-decoding CEM (issue 7; see convergence.md next to this file).

Rebuilds the benchmark's decoding problem (seed 0: UJI v1 "e", StructuredCostIOC 150 iterations,
12 tripod joints x 9 RBF nullspace coordinates = 108 dimensions, the same task, height, joint-limit
and smoothness terms) and runs stand-alone CEM variants on it. Research code, not part of the
package API; run from the repository root:

    IOCGYM_DATA=... nice -n 10 .venv/bin/python docs/allegro-decoding/cem_convergence_study.py

which prints the 1000-iteration comparison of convergence.md (a few minutes); ``--reference`` computes
the least-squares reference optimum instead, and ``--preconditioned`` runs the package's plain and
Gauss-Newton-preconditioned ``CEMTrajectoryOptimizer`` (section "Preconditioned CEM") for the decoder
seeds bench, 1 and 2. ``cem_pre`` is the stand-alone loop of that section's exploration tables;
``--csa`` runs ``cem_csa``, the same loop with CMA-ES's step-size adaptation (section "Step-size adaptation").
The grids at 300-400 iterations in convergence.md use the same functions (cem, cem2, cem3, cem7,
cem8, make, make2, make4, make5) with the keyword arguments listed in its tables.
"""
import os, sys
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("IOCGYM_DATA", "/work/shared/datasets")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
import numpy as np
from threadpoolctl import threadpool_limits
threadpool_limits(1)

def build(seed=0, encode_iters=150, scale=0.02, horizon=50, press_depth=0.0005):
    from iocgym.benchmarks.allegro_decoding import uji_letter_demos, _press_start
    from iocgym.agents.structured_cost_ioc import StructuredCostIOC
    from iocgym.envs import allegro_model as am
    from iocgym.envs.allegro_pen_writing import _TRIPOD_JOINTS, AllegroPenWritingEnv
    rng = np.random.default_rng(seed)
    demos = uji_letter_demos("e", scale, horizon)
    model = StructuredCostIOC(n_basis=9, n_samples=15, n_iter=encode_iters, random_state=rng.integers(2**31)).fit(demos)
    dec_seed = rng.integers(2**31)
    env = AllegroPenWritingEnv(horizon=200)
    start = _press_start(env, press_depth)
    tip0 = env.kappa_tripod(start)
    lo, hi = am.JOINT_RANGES[_TRIPOD_JOINTS, 0], am.JOINT_RANGES[_TRIPOD_JOINTS, 1]
    z_press = am.PEN_TIP_RADIUS - press_depth
    z_precision = 1.0 / 0.0005**2
    def kappa(Y):
        return env.kappa_tripod(Y) - tip0 * np.array([1.0, 1.0, 0.0])
    def task_cost(X):
        return model.trajectory_cost(X[..., :2]) + 0.5 * z_precision * np.sum((X[..., 2] - z_press) ** 2, axis=1)
    def joint_cost(Y):
        violation = np.maximum(lo - Y, 0.0) + np.maximum(Y - hi, 0.0)
        accel = np.diff(Y, n=2, axis=1)
        return 1e6 * np.sum(violation**2, axis=(1, 2)) + 1e2 * np.sum(accel**2, axis=(1, 2))
    return dict(model=model, env=env, start=start, kappa=kappa, task_cost=task_cost, joint_cost=joint_cost,
                horizon=horizon, dec_seed=int(dec_seed), lo=lo, hi=hi)

def iters_to_within(curve, fraction=0.05):
    final = curve[-1]
    band = np.abs(curve - final) <= fraction * abs(final)
    outside = np.flatnonzero(~band)
    return int(outside[-1] + 1) if outside.size else 0

from scipy.special import logsumexp
from iocgym.core.rbf import RBFBasis, ViaPointConstraints, straight_line_coefficients

def make(P, whiten=False):
    start = P["start"]; n = start.size; phase = np.linspace(0, 1, 50)
    basis = RBFBasis(9); cons = ViaPointConstraints.from_points(basis, phase[:1], start[None])
    k = cons.dim
    z0 = cons.coordinates(straight_line_coefficients(basis, start, start))
    A = basis.features(phase) @ cons.nullspace
    u, s, vt = np.linalg.svd(A, full_matrices=False)
    W = vt.T / s if whiten else np.eye(k)
    z0 = np.linalg.solve(W, z0).reshape(-1)
    def f(Z):
        C = cons.coefficients(np.einsum("ij,njd->nid", W, Z.reshape(-1, k, n))); Y = basis.evaluate(C, phase)
        c = P["task_cost"](P["kappa"](Y.reshape(-1, n)).reshape(Y.shape[0], 50, -1)) + P["joint_cost"](Y)
        return np.where(np.isnan(c), np.inf, c)
    return f, z0

def weights(c, eta=30.0, elite=None):
    if elite is not None:
        m = max(1, int(np.ceil(elite * c.size))); w = np.zeros_like(c); w[np.argsort(c)[:m]] = 1.0 / m
        return w
    lo, hi = c.min(), c.max(); s = (c - lo) / (hi - lo) if hi > lo else np.zeros_like(c)
    l = -eta * s; return np.exp(l - logsumexp(l))

def cem(f, z0, n_iter=1000, N=15, var0=0.002, eta=30.0, elite=None, floor0=1e-3, decay=0.99, floor_min=1e-8,
        sm_mean=0.0, sm_cov=0.0, centre="new", rng=0, floor_mode="abs", include_mean=False, record=False):
    rng = np.random.default_rng(rng); p = z0.size
    mu = z0.copy(); S = var0 * np.eye(p)
    curve = []; ent = []; evs = []
    for it in range(n_iter):
        vals, vecs = np.linalg.eigh(S); root = vecs * np.sqrt(np.clip(vals, 0, None))
        X = mu + rng.standard_normal((N, p)) @ root.T
        c = f(np.vstack([X, mu[None]])); cX, cm = c[:N], c[N]
        curve.append(cm)
        if include_mean:
            X = np.vstack([X, mu[None]]); cX = c
        w = weights(cX, eta, elite)
        new = w @ X
        ctr = new if centre == "new" else mu
        D = X - ctr; C = (D * w[:, None]).T @ D
        mu = (1 - sm_mean) * new + sm_mean * mu
        S = (1 - sm_cov) * C + sm_cov * S
        if floor_mode == "abs":
            fl = max(floor0 * decay**it, floor_min) * var0
        S = 0.5 * (S + S.T); v, V = np.linalg.eigh(S); v = np.clip(v, fl, None); S = (V * v) @ V.T
        if record: evs.append(v)
    curve.append(f(mu[None])[0])
    return np.array(curve), mu, (np.array(evs) if record else None)

def make2(P, time_basis="none", joint_basis="none"):
    """Objective over coordinates z' with z.reshape(k,n) = Wt @ z'.reshape(k,n) @ Vj^T."""
    start = P["start"]; n = start.size; phase = np.linspace(0, 1, 50)
    basis = RBFBasis(9); cons = ViaPointConstraints.from_points(basis, phase[:1], start[None]); k = cons.dim
    zc = cons.coordinates(straight_line_coefficients(basis, start, start))
    A = basis.features(phase) @ cons.nullspace
    u, s, vt = np.linalg.svd(A, full_matrices=False)
    Wt = {"none": np.eye(k), "orth": vt.T, "white": vt.T / s, "white_n": vt.T / s * np.sqrt(np.mean(s**2))}[time_basis]
    if joint_basis == "none":
        Vj = np.eye(n)
    else:
        x0 = P["kappa"](start[None])[0]
        J = np.stack([(P["kappa"]((start + 1e-6 * e)[None])[0] - x0) / 1e-6 for e in np.eye(n)], axis=1)
        _, sj, vjt = np.linalg.svd(J); Vj = vjt.T
    Wi = np.linalg.inv(Wt)
    zp0 = (Wi @ zc @ Vj).reshape(-1)
    def f(Z):
        Zc = np.einsum("ij,njd,ed->nie", Wt, Z.reshape(-1, k, n), Vj)
        Y = basis.evaluate(cons.coefficients(Zc), phase)
        c = P["task_cost"](P["kappa"](Y.reshape(-1, n)).reshape(Y.shape[0], 50, -1)) + P["joint_cost"](Y)
        return np.where(np.isnan(c), np.inf, c)
    return f, zp0

def cem2(f, z0, n_iter=1000, N=15, var0=0.002, eta=30.0, elite=None, floor0=1e-3, decay=0.99, floor_min=1e-8,
         sm_mean=0.0, sm_cov=0.0, centre="new", rng=0, diag=False, include_mean=False, weights_kind="soft"):
    rng = np.random.default_rng(rng); p = z0.size
    mu = z0.copy(); S = var0 * np.ones(p) if diag else var0 * np.eye(p)
    curve = []
    for it in range(n_iter):
        if diag:
            X = mu + rng.standard_normal((N, p)) * np.sqrt(S)
        else:
            vals, vecs = np.linalg.eigh(S); root = vecs * np.sqrt(np.clip(vals, 0, None))
            X = mu + rng.standard_normal((N, p)) @ root.T
        c = f(np.vstack([X, mu[None]])); cX, cm = c[:N], c[N]
        curve.append(cm)
        if include_mean:
            X = np.vstack([X, mu[None]]); cX = c
        if weights_kind == "rank":
            m = int(np.ceil(elite * len(cX))); w = np.zeros(len(cX)); o = np.argsort(cX)[:m]
            ww = np.log(m + 0.5) - np.log(np.arange(1, m + 1)); w[o] = ww / ww.sum()
        else:
            w = weights(cX, eta, elite)
        new = w @ X
        ctr = new if centre == "new" else mu
        D = X - ctr
        fl = max(floor0 * decay**it, floor_min) * var0
        if diag:
            C = w @ D**2
            S = np.maximum((1 - sm_cov) * C + sm_cov * S, fl)
        else:
            C = (D * w[:, None]).T @ D
            S = (1 - sm_cov) * C + sm_cov * S
            S = 0.5 * (S + S.T); v, V = np.linalg.eigh(S); v = np.clip(v, fl, None); S = (V * v) @ V.T
        mu = (1 - sm_mean) * new + sm_mean * mu
    curve.append(f(mu[None])[0])
    return np.array(curve), mu

def cem3(f, z0, n_iter=1000, N=15, var0=0.002, eta=30.0, floor0=1e-3, floor_min=1e-8, up=1.5, down=None,
         p_target=0.2, rng=0, plus=False, floor_max=1.0, decay=None):
    """Full-cov CEM (eq. 3.15-3.16) with the eigenvalue floor adapted by the success rule."""
    rng = np.random.default_rng(rng); p = z0.size
    mu = z0.copy(); S = var0 * np.eye(p); fl = floor0
    curve = []; fls = []
    for it in range(n_iter):
        vals, vecs = np.linalg.eigh(S); root = vecs * np.sqrt(np.clip(vals, 0, None))
        X = mu + rng.standard_normal((N, p)) @ root.T
        c = f(np.vstack([X, mu[None]])); cX, cm = c[:N], c[N]
        curve.append(cm); fls.append(fl)
        success = cX.min() < cm
        if decay is None:
            fl = fl * (up if success else up ** (-p_target / (1 - p_target)))
        else:
            fl = fl * decay
        fl = float(np.clip(fl, floor_min, floor_max))
        if plus:
            X = np.vstack([X, mu[None]]); cX = c
        w = weights(cX, eta)
        new = w @ X; D = X - new; C = (D * w[:, None]).T @ D
        mu = new
        S = 0.5 * (C + C.T); v, V = np.linalg.eigh(S); v = np.clip(v, fl * var0, None); S = (V * v) @ V.T
    curve.append(f(mu[None])[0])
    return np.array(curve), mu, np.array(fls)

def make4(P, n_basis=9, end=None, time_basis="none"):
    start = P["start"]; n = start.size; phase = np.linspace(0, 1, 50)
    basis = RBFBasis(n_basis); cons = ViaPointConstraints.from_points(basis, phase[:1], start[None]); k = cons.dim
    zc = cons.coordinates(straight_line_coefficients(basis, start, start if end is None else end))
    A = basis.features(phase) @ cons.nullspace
    u, s, vt = np.linalg.svd(A, full_matrices=False)
    Wt = {"none": np.eye(k), "orth": vt.T}[time_basis]
    z0 = (Wt.T @ zc).reshape(-1) if time_basis == "orth" else zc.reshape(-1)
    def f(Z):
        Zc = np.einsum("ij,njd->nid", Wt, Z.reshape(-1, k, n))
        Y = basis.evaluate(cons.coefficients(Zc), phase)
        c = P["task_cost"](P["kappa"](Y.reshape(-1, n)).reshape(Y.shape[0], 50, -1)) + P["joint_cost"](Y)
        return np.where(np.isnan(c), np.inf, c)
    return f, z0

def ik_end(P, target_xy):
    from iocgym.envs import allegro_model as am
    q = P["start"].copy(); kap = P["kappa"]
    target = np.array([target_xy[0], target_xy[1], am.PEN_TIP_RADIUS - 0.0005])
    for _ in range(50):
        x = kap(q[None])[0]; err = target - x
        if np.linalg.norm(err) < 1e-8: break
        J = np.stack([(kap((q + 1e-6 * e)[None])[0] - x) / 1e-6 for e in np.eye(len(q))], axis=1)
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(3), err)
    return q

def make5(P, a=0.0, task_scale=False, b=1.0, n_basis=9):
    """z.reshape(k,n) = Wt @ z'.reshape(k,n) @ Mj^T with Wt = V_t diag((s_max/s)^a), Mj = V_j diag(scale)."""
    start = P["start"]; n = start.size; phase = np.linspace(0, 1, 50)
    basis = RBFBasis(n_basis); cons = ViaPointConstraints.from_points(basis, phase[:1], start[None]); k = cons.dim
    zc = cons.coordinates(straight_line_coefficients(basis, start, start))
    A = basis.features(phase) @ cons.nullspace
    u, s, vt = np.linalg.svd(A, full_matrices=False)
    Wt = vt.T * (s.max() / s) ** a
    x0 = P["kappa"](start[None])[0]
    J = np.stack([(P["kappa"]((start + 1e-6 * e)[None])[0] - x0) / 1e-6 for e in np.eye(n)], axis=1)
    _, sj, vjt = np.linalg.svd(J); Vj = vjt.T
    sc = np.ones(n)
    if task_scale: sc[:3] = sj.max() / sj
    sc[3:] = b
    Mj = Vj * sc
    z0 = (np.linalg.solve(Wt, zc) @ np.linalg.inv(Mj).T).reshape(-1)
    def f(Z):
        Zc = np.einsum("ij,njd,ed->nie", Wt, Z.reshape(-1, k, n), Mj)
        Y = basis.evaluate(cons.coefficients(Zc), phase)
        c = P["task_cost"](P["kappa"](Y.reshape(-1, n)).reshape(Y.shape[0], 50, -1)) + P["joint_cost"](Y)
        return np.where(np.isnan(c), np.inf, c)
    return f, z0, (s, sj)

def cem7(f, z0, n_iter=300, N=15, var0=0.002, eta=10.0, floor0=1e-3, decay=0.99, floor_min=1e-8, c_shape=0.1,
         rng=0, centre="old", weights_kind="soft", elite=None):
    """CEM whose eigenvalue floor is shaped by a running (trace-normalized) elite covariance K."""
    rng = np.random.default_rng(rng); p = z0.size
    mu = z0.copy(); S = var0 * np.eye(p); K = np.eye(p)
    curve = []
    for it in range(n_iter):
        vals, vecs = np.linalg.eigh(S); root = vecs * np.sqrt(np.clip(vals, 0, None))
        X = mu + rng.standard_normal((N, p)) @ root.T
        c = f(np.vstack([X, mu[None]])); cX, cm = c[:N], c[N]
        curve.append(cm)
        if weights_kind == "rank":
            m = int(np.ceil(elite * N)); w = np.zeros(N); o = np.argsort(cX)[:m]
            ww = np.log(m + 0.5) - np.log(np.arange(1, m + 1)); w[o] = ww / ww.sum()
        else:
            w = weights(cX, eta)
        new = w @ X
        D = X - new; C = (D * w[:, None]).T @ D
        Do = X - (mu if centre == "old" else new); Co = (Do * w[:, None]).T @ Do
        Sc = S  # shape of elite steps relative to the sampling covariance
        K = (1 - c_shape) * K + c_shape * Co / (np.trace(Co) / p)
        K = 0.5 * (K + K.T)
        fl = max(floor0 * decay**it, floor_min) * var0
        # truncate C's eigenvalues in the K metric: C' = K^1/2 clip(K^-1/2 C K^-1/2, fl) K^1/2
        kv, kV = np.linalg.eigh(K); kv = np.clip(kv, 1e-6, None)
        R = kV * np.sqrt(kv); Ri = (kV / np.sqrt(kv)).T
        M = Ri @ C @ Ri.T; M = 0.5 * (M + M.T); v, V = np.linalg.eigh(M); v = np.clip(v, fl, None)
        S = R @ ((V * v) @ V.T) @ R.T
        mu = new
    curve.append(f(mu[None])[0])
    return np.array(curve), mu

def cem8(f, z0, n_iter=300, N=15, var0=0.002, eta=30.0, floor0=1e-3, decay=0.99, floor_min=1e-8, rng=0, mirror=True):
    rng = np.random.default_rng(rng); p = z0.size
    mu = z0.copy(); S = var0 * np.eye(p); curve = []
    for it in range(n_iter):
        vals, vecs = np.linalg.eigh(S); root = vecs * np.sqrt(np.clip(vals, 0, None))
        if mirror:
            E = rng.standard_normal(((N + 1) // 2, p)) @ root.T; E = np.vstack([E, -E])[:N]
        else:
            E = rng.standard_normal((N, p)) @ root.T
        X = mu + E
        c = f(np.vstack([X, mu[None]])); cX, cm = c[:N], c[N]; curve.append(cm)
        w = weights(cX, eta); new = w @ X; D = X - new; C = (D * w[:, None]).T @ D
        fl = max(floor0 * decay**it, floor_min) * var0
        S = 0.5 * (C + C.T); v, V = np.linalg.eigh(S); v = np.clip(v, fl, None); S = (V * v) @ V.T
        mu = new
    curve.append(f(mu[None])[0])
    return np.array(curve), mu


def reference_optimum(P, max_nfev=300):
    """Least-squares reference of the same objective (it is a sum of squares): trust-region
    Gauss-Newton with central finite-difference Jacobians (kappa evaluated only). Returns (J, z)."""
    from scipy.optimize import least_squares
    from iocgym.envs import allegro_model as am
    start = P["start"]; n = start.size; phase = np.linspace(0, 1, 50)
    basis = RBFBasis(9); cons = ViaPointConstraints.from_points(basis, phase[:1], start[None]); k = cons.dim
    z0 = cons.coordinates(straight_line_coefficients(basis, start, start)).reshape(-1)
    m = P["model"]; Lc = np.linalg.cholesky(m.precisions_)
    z_press = am.PEN_TIP_RADIUS - 0.0005; zp = 1 / 0.0005**2; lo, hi = P["lo"], P["hi"]
    def res_batch(Z):
        Y = basis.evaluate(cons.coefficients(Z.reshape(-1, k, n)), phase)
        X = P["kappa"](Y.reshape(-1, n)).reshape(Y.shape[0], 50, -1)
        r1 = np.sqrt(0.5) * np.einsum("tde,ntd->nte", Lc, X[..., :2] - m.reference_).reshape(len(Z), -1)
        r2 = np.sqrt(0.5 * zp) * (X[..., 2] - z_press)
        r3 = 1e3 * (np.maximum(lo - Y, 0) + np.maximum(Y - hi, 0)).reshape(len(Z), -1)
        r4 = 10 * np.diff(Y, n=2, axis=1).reshape(len(Z), -1)
        return np.concatenate([r1, r2, r3, r4], axis=1)
    def jac(z):
        E = np.eye(z.size) * 1e-7; R = res_batch(np.vstack([z + E, z - E]))
        return ((R[:z.size] - R[z.size:]) / 2e-7).T
    r = least_squares(lambda z: res_batch(z[None])[0], z0, jac=jac, method="trf", xtol=1e-15, ftol=1e-15,
                      gtol=1e-15, max_nfev=max_nfev)
    return float(np.sum(r.fun**2)), r.x


def residuals_fn(P):
    """Residuals (X, Y) -> (n, m) with task_cost + joint_cost = sum r^2 (the benchmark's ``residuals``)."""
    from iocgym.envs import allegro_model as am
    m = P["model"]; chol = np.linalg.cholesky(m.precisions_)
    z_press = am.PEN_TIP_RADIUS - 0.0005; zp = 1 / 0.0005**2; lo, hi = P["lo"], P["hi"]
    def residuals(X, Y):
        n = X.shape[0]
        return np.concatenate([np.sqrt(0.5) * np.einsum("tde,ntd->nte", chol, X[..., :2] - m.reference_).reshape(n, -1),
                               np.sqrt(0.5 * zp) * (X[..., 2] - z_press),
                               1e3 * (np.maximum(lo - Y, 0) + np.maximum(Y - hi, 0)).reshape(n, -1),
                               10 * np.diff(Y, n=2, axis=1).reshape(n, -1)], axis=1)
    return residuals


def cem_pre(P, n_iter=1000, N=15, mu=1e4, floor0=0.1, decay=0.97, eta=30.0, refresh=50, shrink=0.3, mu_min=0.0,
            rng=0, floor_min=1e-8, h=1e-6):
    """Stand-alone CEM in the whitened coordinates of M = 2 J^T J + mu I (J: forward differences of the
    residuals at the centre), unit initial covariance, floor floor0 * decay^it; every ``refresh``
    iterations M is re-estimated at the mean with mu <- max(mu * shrink, mu_min) and the proposal carried
    over exactly. Returns the cost curve at the mean."""
    start = P["start"]; n = start.size; phase = np.linspace(0, 1, 50)
    basis = RBFBasis(9); cons = ViaPointConstraints.from_points(basis, phase[:1], start[None]); k = cons.dim
    f, z0 = make(P); res = residuals_fn(P)
    def R(Z):
        Y = basis.evaluate(cons.coefficients(Z.reshape(-1, k, n)), phase)
        return res(P["kappa"](Y.reshape(-1, n)).reshape(Y.shape[0], 50, -1), Y)
    def whiten(z, mu_):
        r = R(np.vstack([z[None], z + h * np.eye(z.size)])); J = ((r[1:] - r[0]) / h).T
        L = np.linalg.cholesky(2 * J.T @ J + mu_ * np.eye(z.size)); return L, np.linalg.inv(L).T
    rng = np.random.default_rng(rng); p = z0.size
    c0 = z0.copy(); L, W = whiten(c0, mu); m_u = np.zeros(p); S = np.eye(p); curve = []
    for it in range(n_iter):
        v, V = np.linalg.eigh(S); U = m_u + rng.standard_normal((N, p)) @ (V * np.sqrt(np.clip(v, 0, None))).T
        c = f(c0 + np.vstack([U, m_u[None]]) @ W.T); curve.append(c[N])
        w = weights(c[:N], eta); new = w @ U; D = U - new
        S = (D * w[:, None]).T @ D; S = 0.5 * (S + S.T); v, V = np.linalg.eigh(S)
        S = (V * np.clip(v, max(floor0 * decay**it, floor_min), None)) @ V.T; m_u = new
        if refresh and (it + 1) % refresh == 0 and it + 1 < n_iter:
            zc = c0 + W @ m_u; Sz = W @ S @ W.T; mu = max(mu * shrink, mu_min)
            L, W = whiten(zc, mu); c0 = zc; m_u = np.zeros(p); S = L.T @ Sz @ L
    curve.append(f((c0 + W @ m_u)[None])[0])
    return np.array(curve)


def preconditioned_runs(P, seeds):
    """The package's plain and preconditioned decoders (the benchmark's settings) on the study problem."""
    from iocgym.agents.cem_trajectory_optimizer import CEMTrajectoryOptimizer
    from iocgym.benchmarks.allegro_decoding import FULL as F
    res = residuals_fn(P)
    for seed in seeds:
        for name, kw in [("plain", dict(eig_floor=F["decode_eig_floor"], eig_floor_decay=F["decode_eig_floor_decay"])),
                         ("gauss-newton", dict(eig_floor=F["decode_pre_eig_floor"], eig_floor_decay=F["decode_pre_eig_floor_decay"],
                                               preconditioner="gauss-newton", preconditioner_damping=F["decode_pre_damping"],
                                               preconditioner_refresh=F["decode_pre_refresh"],
                                               preconditioner_damping_shrink=F["decode_pre_damping_shrink"],
                                               preconditioner_damping_min=F["decode_pre_damping_min"]))]:
            opt = CEMTrajectoryOptimizer(n_basis=9, n_samples=15, n_iter=1000, init_var=F["decode_init_var"],
                                         eta=F["decode_eta"], random_state=seed, **kw)
            opt.optimize(P["task_cost"], start=P["start"], kappa=P["kappa"], horizon=50, joint_cost=P["joint_cost"],
                         **({"residuals": res} if "preconditioner" in kw else {}))
            c = opt.history_["cost_at_mean"]
            print(f"seed {seed} {name}: c100 {c[100]:.3g} c200 {c[200]:.3g} c300 {c[300]:.3g} final {c[-1]:.4g} "
                  f"it5 {iters_to_within(c)} it95drop {_drop(c)} metric rollouts {opt.n_preconditioner_evals_}", flush=True)


def cem_csa(P, n_iter=1000, N=15, mu=1e4, refresh=25, shrink=0.2, mu_min=1.0, rng=0, h=1e-6, damp_fac=0.5):
    """``cem_pre`` with the step size of CMA-ES instead of the decaying floor: an isotropic proposal
    ``N(m, sigma^2 I)`` in the whitened coordinates of M = 2 J^T J + mu I, the mean moved by the
    log-rank weights of the best N // 2 samples, and ``sigma`` set by cumulative step-size adaptation
    (CSA: Hansen's default constants, the damping d_sigma scaled by ``damp_fac``). Every ``refresh``
    iterations M is re-estimated at the mean with mu <- max(mu * shrink, mu_min); sigma is rescaled by
    the geometric mean of the singular values of the change of coordinates and the evolution path reset.
    Returns (cost curve at the mean, sigma per iteration, metric rollouts)."""
    start = P["start"]; n = start.size; phase = np.linspace(0, 1, 50)
    basis = RBFBasis(9); cons = ViaPointConstraints.from_points(basis, phase[:1], start[None]); k = cons.dim
    f, z0 = make(P); res = residuals_fn(P); nev = [0]
    def R(Z):
        Y = basis.evaluate(cons.coefficients(Z.reshape(-1, k, n)), phase)
        return res(P["kappa"](Y.reshape(-1, n)).reshape(Y.shape[0], 50, -1), Y)
    def whiten(z, mu_):
        r = R(np.vstack([z[None], z + h * np.eye(z.size)])); nev[0] += z.size + 1; J = ((r[1:] - r[0]) / h).T
        L = np.linalg.cholesky(2 * J.T @ J + mu_ * np.eye(z.size)); return L, np.linalg.inv(L).T
    rng = np.random.default_rng(rng); p = z0.size
    c0 = z0.copy(); L, W = whiten(c0, mu); m_u = np.zeros(p)
    sigma = np.sqrt(2 * f(c0[None])[0] / p)
    ms = N // 2; w = np.log(ms + 0.5) - np.log(np.arange(1, ms + 1)); w /= w.sum(); mueff = 1 / np.sum(w**2)
    cs = (mueff + 2) / (p + mueff + 5); ds = damp_fac * (1 + 2 * max(0, np.sqrt((mueff - 1) / (p + 1)) - 1) + cs)
    chi = np.sqrt(p) * (1 - 1 / (4 * p) + 1 / (21 * p * p)); ps = np.zeros(p); curve = []; sig = []
    for it in range(n_iter):
        E = rng.standard_normal((N, p)); U = m_u + sigma * E
        c = f(c0 + np.vstack([U, m_u[None]]) @ W.T); curve.append(c[N]); sig.append(sigma)
        step = w @ E[np.argsort(c[:N])[:ms]]; m_u = m_u + sigma * step
        ps = (1 - cs) * ps + np.sqrt(cs * (2 - cs) * mueff) * step
        sigma *= np.exp((cs / ds) * (np.linalg.norm(ps) / chi - 1))
        if refresh and (it + 1) % refresh == 0 and it + 1 < n_iter:
            zc = c0 + W @ m_u; mu = max(mu * shrink, mu_min); L_old = L; L, W = whiten(zc, mu)
            c0 = zc; m_u = np.zeros(p); ps = np.zeros(p)
            sigma *= np.exp(np.mean(np.log(np.linalg.svd(L.T @ np.linalg.inv(L_old.T), compute_uv=False))))
    curve.append(f((c0 + W @ m_u)[None])[0])
    return np.array(curve), np.array(sig), nev[0]


def csa_runs(P, seeds):
    """The rows of convergence.md's section "Step-size adaptation"."""
    for name, kw in [("refresh 50, shrink 0.3, mu_min 10, damp 1", dict(refresh=50, shrink=0.3, mu_min=10.0, damp_fac=1.0)),
                     ("refresh 25, shrink 0.2, mu_min 10", dict(mu_min=10.0)),
                     ("refresh 25, shrink 0.2, mu_min 1", dict(mu_min=1.0)),
                     ("refresh 25, shrink 0.2, mu_min 0.1", dict(mu_min=0.1))]:
        cells = []
        for seed in seeds:
            c, sig, nev = cem_csa(P, rng=seed, **kw)
            cells.append(f"c300 {c[300]:.3g} final {c[-1]:.3g} it5 {iters_to_within(c)}")
        print(name, "|", " | ".join(cells), f"| metric rollouts {nev}", flush=True)


def subspace_runs(P, seeds, grid=False):
    """The rows of convergence.md's section "Subspace search": the spectrum of the residuals'
    Gauss-Newton matrix at the start, then the package's subspace decoder (the benchmark's settings,
    ``decode_sub_*``) per decoder seed; with ``grid`` the tuning grid on seeds 1 and 2."""
    from iocgym.agents.cem_trajectory_optimizer import CEMTrajectoryOptimizer
    from iocgym.benchmarks.allegro_decoding import FULL as F
    res = residuals_fn(P)
    probe = CEMTrajectoryOptimizer(n_basis=9, n_iter=1, init_var=F["decode_init_var"], preconditioner="gauss-newton",
                                   preconditioner_damping=1e-12)
    probe.optimize(P["task_cost"], start=P["start"], kappa=P["kappa"], horizon=50, joint_cost=P["joint_cost"], residuals=res)
    g = np.linalg.eigvalsh(probe.metric_)[::-1]
    print("eigenvalues of 2 J^T J at the start, 1-30:", " ".join(f"{x:.3g}" for x in g[:30]), flush=True)
    base = dict(n_basis=9, n_samples=15, n_iter=1000, init_var=F["decode_init_var"], preconditioner="gauss-newton",
                eig_floor=F["decode_sub_eig_floor"])
    settings = [dict(preconditioner_rank=F["decode_sub_rank"], preconditioner_damping=F["decode_sub_damping"],
                     eig_floor_decay=F["decode_sub_eig_floor_decay"], eta=F["decode_eta"])]
    if grid:
        seeds = (1, 2)
        settings = [dict(preconditioner_rank=r, preconditioner_damping=dm, eig_floor_decay=dec, eta=F["decode_eta"])
                    for r in (20, 23, 24, 25, 27, 30) for dm in (0.02, 0.2, 2.0) for dec in (0.96, 0.965, 0.97, 0.975)]
    for kw in settings:
        cells = []
        for seed in seeds:
            opt = CEMTrajectoryOptimizer(**base, **kw, random_state=seed)
            opt.optimize(P["task_cost"], start=P["start"], kappa=P["kappa"], horizon=50, joint_cost=P["joint_cost"],
                         residuals=res)
            c = opt.history_["cost_at_mean"]
            cells.append(f"d {opt.preconditioner_rank_} c300 {c[300]:.4g} final {c[-1]:.4g} it5 {iters_to_within(c)}")
        print(kw, "|", " | ".join(cells), flush=True)


def _drop(c, fr=0.95):
    lvl = c[0] - fr * (c[0] - c[-1]); o = np.flatnonzero(c > lvl); return int(o[-1] + 1) if o.size else 0


if __name__ == "__main__":
    P = build(); f, z0 = make(P)
    if "--reference" in sys.argv:  # ~8 minutes on a loaded 2-core machine
        J, z = reference_optimum(P)
        print("least-squares reference J =", J, "(objective re-evaluated: %.6g)" % f(z[None])[0])
        sys.exit(0)
    if "--preconditioned" in sys.argv:
        preconditioned_runs(P, (P["dec_seed"], 1, 2))
        sys.exit(0)
    if "--subspace" in sys.argv:  # ~20 s; with --grid (the tuning grid, seeds 1 and 2) ~8 minutes
        subspace_runs(P, (P["dec_seed"], 1, 2, 3, 4), grid="--grid" in sys.argv)
        sys.exit(0)
    if "--csa" in sys.argv:  # ~1 minute
        csa_runs(P, (P["dec_seed"], 1, 2, 3, 4))
        sys.exit(0)
    f5, z05, _ = make5(P, a=0.5, b=3.0)
    runs = {
        "base (bench: eta30, floor1e-3, decay.99)": lambda s: cem2(f, z0, n_iter=1000, rng=s),
        "diag covariance": lambda s: cem2(f, z0, n_iter=1000, rng=s, diag=True),
        "floor 1e-2, decay .98": lambda s: cem2(f, z0, n_iter=1000, rng=s, floor0=1e-2, decay=0.98),
        "mean kept in elite set": lambda s: cem(f, z0, n_iter=1000, rng=s, include_mean=True)[:2],
        "rank weights top 30%, floor 3e-3": lambda s: cem2(f, z0, n_iter=1000, rng=s, elite=0.3, weights_kind="rank", floor0=3e-3),
        "half-whitened time basis, null x3": lambda s: cem2(f5, z05, n_iter=1000, rng=s),
    }
    for name, fn in runs.items():
        res = []
        for seed in (P["dec_seed"], 1, 2):
            c, mu = fn(seed)[:2]
            res.append((float(c[300]), float(c[-1]), iters_to_within(c), _drop(c)))
        print(name, "|", " | ".join("c300 %.3g final %.3g it5 %d it95drop %d" % r for r in res), flush=True)
