"""Letter images paired with Baxter joint motions: the two-modality dataset of thesis 5.6.1.

Every sample links a ``28 x 28`` image of a symbol (``x_v``, 784 values) and the 7-DOF Baxter
left-arm joint motion that writes it (``x_m``, 147 RBF coefficients), both from **one**
trajectory, with its label, writer, origin group and the Cartesian pen path kept alongside.

Pipeline (one sample; :func:`generate_pairs`, batched and parallel over processes):

1. **Letter.** A single-stroke UJI Pen Characters v1 sample (the thesis keeps only one-stroke
   letters and digits, 5.6.1; multi-stroke characters - all of ``x``, ``X``, ``7`` in v1 - are
   dropped, not joined), smoothed (``sigma = 1`` sample), scaled so its larger side is
   :data:`LETTER_SIZE` and centred (spatial alignment), and resampled at :data:`N_STEPS` equal
   time steps under the constant-rate pen model of :mod:`iocgym.agents.lognormal_handwriting`
   (temporal alignment: the pen slows at corners as the writer did) over :data:`DURATION` s,
   then projected on the motion basis itself (20 RBFs + linear term over the phase, least
   squares per coordinate): detail a 147-D motion cannot express is removed before the iLQR
   (median 0.08 mm, 99 % of the UJI samples below 0.6 mm RMS), so the tracking motion is
   representable by its RBF fit.
2. **Writing surface.** The letter lies on the flat board of robots.md 5.2 mirrored to the left
   arm: the plane ``z = -0.10`` m of the ``base`` frame, centred at :data:`SURFACE_CENTER`
   (the middle of the x 0.55-0.80, y 0.15-0.55 area, which damped-least-squares IK reaches with
   >= 28 deg joint margin). Surface coordinates ``(u, v)``: ``u`` (letter right) along base
   ``+y``, ``v`` (letter up) along base ``-x`` (upright for a person facing the robot); the normal
   is ``+z``. The pen (0.12 m beyond the
   ``hand`` frame, robots.md 5.1) points straight down; rotation about the pen is free.
3. **Joint motion by iLQR** (Li & Todorov 2004; the thesis's reference 220). State ``[q, qdot]``,
   control ``qddot``, the kinematic joint-space double integrator ``qdot' = qdot + dt u``,
   ``q' = q + dt qdot'``. Cost per step ``1/2 w_p^2 |p(q) - p*_t|^2 + 1/2 w_o^2 |z(q) + n|^2 +
   1/2 w_u^2 |M_c u|^2 + 1/2 w_q^2 |q - q_IK,t|^2`` (+ an optional terminal velocity term), i.e. tracking of the letter on the
   surface with the pen normal to it and **joint-torque effort** ``tau = M_c qddot`` with
   ``M_c`` the arm's joint-space inertia at the centre posture (:data:`INERTIA_CENTER`, computed
   from the MJCF model; gravity is compensated by the robot, and Coriolis terms are neglected at
   writing speeds). The effort term resolves the arm's 2-D redundancy (5 task dimensions, 7
   joints), with a weak prior towards the IK solution ``q_IK,t`` for the rotation about the pen,
   which nothing else fixes. Initialization: damped-least-squares IK of every target from the
   centre posture (:func:`iocgym.core.baxter_kinematics.dls_ik`); 10 iterations (the optimized
   cost is a few % below the IK trajectory's; tracking error ~0.01 mm). The solver
   (:func:`joint_ilqr`) is iLQR with analytic Gauss-Newton derivatives (the geometric Jacobian), vectorized over a batch of
   letters; ``tests/test_image_motion_data.py`` checks it against the generic finite-difference
   :func:`iocgym.core.lqr.ilqr`.
4. **Motion vector.** Each joint trajectory is fitted by 20 normalized RBFs + 1 linear term
   (eq. 3.9, :class:`iocgym.core.rbf.RBFBasis`), joint-major: ``motion[j*21:(j+1)*21]`` are
   the coefficients of joint ``j`` (``MOTION_DIM = 7 x 21 = 147``). The linear feature is nearly
   a combination of the normalized RBFs (the design's smallest singular value is 1.1e-4 of the
   largest, condition ~9,300), so exact least squares puts coefficients of up to ~10 rad along a
   direction that moves the trajectory by ~1e-3 rad, and learners see that as noise. The fit is
   therefore a small **ridge towards the trajectory's mean posture** (:data:`MOTION_RIDGE`,
   :func:`joints_to_motions`): the per-joint time mean ``m`` is removed, the rest fitted with
   ``min ||Phi w - (q - m)||^2 + ridge ||w||^2``, and ``m`` added back to the 20 RBF weights
   (exact, since they sum to one), so the shrinkage does not depend on where the arm is. On UJI
   letters the coefficients then stay near :data:`Q_CENTER` (median 0.23 rad, 99 % within 0.45 rad,
   at most about 1 rad on joint 4 over the 11,800 pairs; plain least squares: ~5 rad) and the fitted trajectory is within 1e-4 rad RMS of the iLQR one (max ~3.5e-3 rad, at
   the first time step, where the dropped direction lives).
5. **Image.** The pen path is the forward kinematics of the *fitted* motion, projected on the
   surface (:func:`motions_to_paths`), and the image is that path through
   :func:`iocgym.datasets.letters.render_image` (:func:`paths_to_images`). So both modalities
   come from the same trajectory and ``draw_images(motions[i:i+1])`` reproduces ``images[i]``.

**Augmentation** (to about 1,000 pairs per character, 5.6.1). The thesis resamples each
character category with the chapter-4 sigma-lognormal ensemble. The default here stays in the
sigma-lognormal space but works **per original sample**: :class:`LognormalPerturbation` extracts
the stroke's lognormal components (:func:`iocgym.core.lognormal.extract`, eq. 4.12-4.14) and
redraws them with the deformities of Fig. 4.16 (proportion ``D``, alignment = a common rotation
of the angles, curvature ``theta_e - theta_s``, continuity ``t0``). This keeps the randomness
in the kinematic feature space *and* gives every augmented sample a well defined origin
(``groups``), so :meth:`ImageMotionPairs.split` keeps each original and its copies on one side.
A population model such as :class:`iocgym.agents.lognormal_handwriting.LognormalHandwritingModel`
(anything with ``fit(characters)`` and ``synthesize(label, n, rng)``) can be passed as
``augmenter``: it is fitted per label on the originals, and each synthesized sample is assigned
to the group of its nearest original (the datasets layer cannot import agents, so the default
cannot be that class; its splits are then only approximately leak-free - split by writer).

**Cache.** :func:`load_image_motion` generates once and stores an ``.npz`` plus a JSON
manifest (generator version, seed, sizes, characters, time taken) under
``<cache home>/image_motion``; a manifest whose :data:`GENERATOR_VERSION` differs is stale and
the set is generated again.
"""

from __future__ import annotations

import hashlib
import json
import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from iocgym.core import lognormal as ln
from iocgym.core.baxter_kinematics import JOINT_RANGE, dh_forward_kinematics, dls_ik, tool_pose_jacobian
from iocgym.core.checks import integer
from iocgym.core.rbf import RBFBasis
from iocgym.datasets._home import cache_home, json_default, save_npz_atomic, write_bytes_atomic
from iocgym.datasets.letters import normalize_character, render_image, smooth_strokes
from iocgym.datasets.trajectories import Character

__all__ = [
    "GENERATOR_VERSION", "MOTION_RIDGE", "MOTION_DIM", "IMAGE_SHAPE", "N_RBF", "N_JOINTS", "N_STEPS", "DURATION", "LETTER_SIZE",
    "PEN_LENGTH", "SURFACE_CENTER", "SURFACE_U", "SURFACE_V", "SURFACE_NORMAL", "Q_CENTER", "INERTIA_CENTER",
    "NOVEL_SYMBOLS", "ImageMotionPairs", "ILQRWeights", "LognormalPerturbation", "rbf_basis", "letter_reference",
    "surface_to_base", "base_to_surface", "joint_ilqr", "joints_to_motions", "motions_to_joints",
    "motions_to_tip_positions", "motions_to_paths", "surface_deviation", "paths_to_images", "draw_images",
    "pen_down_strokes", "writing_paths", "writing_cost", "INK_THRESHOLD", "OFF_SURFACE_WEIGHT", "PENETRATION_WEIGHT",
    "quadrant_masks",
    "generate_pairs", "build_image_motion", "load_image_motion", "single_stroke_characters", "novel_symbols",
    "novel_symbol_paths", "cache_path",
]

GENERATOR_VERSION = "3"
"""Bump when anything changes what the generator produces: cached sets of another version are regenerated.
(3: ridge fit of the motion coefficients, :data:`MOTION_RIDGE`.)"""

MOTION_RIDGE = 1e-5
"""Ridge of the RBF fit in :func:`joints_to_motions` (towards each trajectory's mean posture)."""

MOTION_DIM = 147
"""7 Baxter joints x (20 RBF + 1 linear term), joint-major: ``coef[j*21:(j+1)*21]`` is joint ``j``."""
IMAGE_SHAPE = (28, 28)
N_RBF = 20
N_JOINTS = 7
N_STEPS = 100
"""Time steps of the letter reference, the joint trajectory and the pen path."""
DURATION = 3.0
"""Seconds the robot takes to write one symbol (the pen data is slowed down to this)."""
LETTER_SIZE = 0.10
"""The larger side (m) of a letter on the writing surface."""
PEN_LENGTH = 0.12
"""Pen tip beyond the ``hand`` frame along hand z (robots.md 5.1)."""
INK_THRESHOLD = 0.0015
"""Tip height (m) below which the pen inks (``ImageToMotionWriting-v0``'s default, :func:`pen_down_strokes`)."""
OFF_SURFACE_WEIGHT = 1000.0
"""Cost per metre of mean absolute tip height (``ImageToMotionWriting-v0``'s reward term)."""
PENETRATION_WEIGHT = 1e5
"""Cost per metre of mean commanded tip depth below the surface beyond :data:`INK_THRESHOLD`
(:func:`writing_cost` only): where forward kinematics stops describing what the env writes."""

SURFACE_CENTER = np.array([0.675, 0.35, -0.10])
"""Centre of the writing area on the flat board ``z = -0.10`` (robots.md 5.2, left arm = mirrored y)."""
SURFACE_U = np.array([0.0, 1.0, 0.0])
SURFACE_V = np.array([-1.0, 0.0, 0.0])
SURFACE_NORMAL = np.array([0.0, 0.0, 1.0])
"""Surface axes in ``base``: ``u`` = letter right (base +y), ``v`` = letter up (base -x, towards the robot),
normal +z: the letters read upright for a person facing the robot across the table."""

Q_CENTER = np.array([-0.60249, -0.62494, -0.05048, 1.56484, 0.06926, 0.63264, -0.00236])
"""Left-arm posture with the pen tip at :data:`SURFACE_CENTER`, pen pointing down (DLS IK from the
mirrored robots.md 5.2 solution ``(-0.60, -0.62, -0.05, 1.56, 0.07, 0.63, 0)``)."""

# Joint-space inertia M(q_c) (kg m^2) of the MJCF left arm with the pen (iocgym.envs.baxter_model,
# mujoco.mj_fullM at Q_CENTER, joint armature 0.01 included); tests/test_image_to_motion_env.py
# recomputes it from the model.
INERTIA_CENTER = np.array([
    [2.39008, -0.00430, 1.15867, -0.01686, 0.07732, 0.00663, 0.00113],
    [-0.00430, 2.02384, 0.03093, 0.65586, -0.01287, 0.04714, -0.00023],
    [1.15867, 0.03093, 0.85793, 0.00122, 0.07440, 0.00674, 0.00130],
    [-0.01686, 0.65586, 0.00122, 0.60709, -0.01223, 0.08097, -0.00031],
    [0.07732, -0.01287, 0.07440, -0.01223, 0.03094, -0.00075, 0.00079],
    [0.00663, 0.04714, 0.00674, 0.08097, -0.00075, 0.03711, -0.00007],
    [0.00113, -0.00023, 0.00130, -0.00031, 0.00079, -0.00007, 0.01057],
])
"""Joint-space inertia of the left arm at :data:`Q_CENTER`: the torque effort is ``|M_c qddot|^2``."""


def rbf_basis() -> RBFBasis:
    """The motion approximator of 5.6.1: 20 normalized RBFs + the linear feature (eq. 3.9)."""
    return RBFBasis(n_basis=N_RBF)


# --------------------------------------------------------------------------------------------
# Geometry of the writing surface
# --------------------------------------------------------------------------------------------


def surface_to_base(uv: np.ndarray, height: np.ndarray | float = 0.0) -> np.ndarray:
    """Surface coordinates ``(..., 2)`` (m) -> ``base`` positions ``(..., 3)``."""
    uv = np.asarray(uv, dtype=float)
    if uv.shape[-1] != 2:
        raise ValueError(f"surface coordinates need 2 values in the last axis, got {uv.shape}")
    h = np.asarray(height, dtype=float)[..., None]
    return SURFACE_CENTER + uv[..., :1] * SURFACE_U + uv[..., 1:] * SURFACE_V + h * SURFACE_NORMAL


def base_to_surface(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``base`` positions ``(..., 3)`` -> surface coordinates ``(..., 2)`` and height above it ``(...)``."""
    p = np.asarray(p, dtype=float)
    d = p - SURFACE_CENTER
    return np.stack([d @ SURFACE_U, d @ SURFACE_V], axis=-1), d @ SURFACE_NORMAL


def letter_reference(strokes: Sequence[np.ndarray] | np.ndarray, n_steps: int = N_STEPS, size: float = LETTER_SIZE,
                     smooth_sigma: float = 1.0, rbf_filter: bool = True) -> np.ndarray:
    """Spatially and temporally aligned letter path ``(n_steps, 2)`` on the surface (m), 5.6.1.

    The single stroke is scaled so its larger side is ``size`` and centred on its bounding box,
    smoothed by ``smooth_sigma`` samples and resampled at equal *time* steps (the pen samples of
    UJI come at a constant rate, so the pen slows down at corners as the writer did). With
    ``rbf_filter`` (default) the path is then projected on the motion basis itself (20 RBFs +
    linear term over the phase, eq. 3.9, least squares per coordinate): detail finer than what a
    147-D motion can express is removed *before* the iLQR, so the joint motion that tracks the
    reference is representable by its RBF fit (without it, letters such as ``B`` or ``W`` lose
    up to ~1.6 mm in the fit).
    """
    if isinstance(strokes, np.ndarray) and strokes.ndim == 2:
        strokes = [strokes]
    strokes = list(strokes)
    if len(strokes) != 1:
        raise ValueError(f"the image-motion generator takes single-stroke symbols, got {len(strokes)} strokes")
    s = np.asarray(strokes[0], dtype=float)
    if s.ndim != 2 or s.shape[1] != 2 or len(s) < 2 or not np.all(np.isfinite(s)):
        raise ValueError(f"a stroke must be a finite (n >= 2, 2) array, got shape {s.shape}")
    if np.ptp(s, axis=0).max() <= 0:
        raise ValueError("the stroke does not move (a dot)")
    s = smooth_strokes(normalize_character([s], size=size), smooth_sigma)[0]
    # centre again after smoothing (smoothing shrinks the extreme points a little)
    s = s - (s.min(axis=0) + s.max(axis=0)) / 2.0
    grid = np.linspace(0.0, len(s) - 1.0, int(n_steps))
    idx = np.arange(len(s), dtype=float)
    ref = np.stack([np.interp(grid, idx, s[:, 0]), np.interp(grid, idx, s[:, 1])], axis=1)
    if rbf_filter:
        basis = rbf_basis()
        ref = basis.evaluate(basis.fit(ref), int(n_steps))
    return ref


# --------------------------------------------------------------------------------------------
# iLQR: letter -> joint motion (5.6.1)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ILQRWeights:
    """Weights of the 5.6.1 iLQR cost (see the module docstring).

    Attributes:
        position: ``w_p`` (1/m) on the pen-tip tracking error.
        orientation: ``w_o`` on the pen-axis error ``z(q) + n`` (unit vectors).
        effort: ``w_u`` on the joint torque ``M_c qddot`` (N m).
        terminal_velocity: weight on the final joint velocity (rad/s); 0 by default: a stop forced
            in the last step is a kink the 20 RBFs cannot follow (the light wrist W2 stops abruptly).
        posture: ``w_q`` on ``q - q_IK`` (rad) at every step, the deviation from the IK
            initialization: a weak prior on the rotation about the pen, which neither tracking
            nor effort determines (without it the wrist W2 drifts by up to 1.6 rad on a few
            letters; stronger, the effort optimum moves the light wrist joints faster than 20
            RBFs can follow).
    """

    position: float = 1000.0
    orientation: float = 300.0
    effort: float = 0.05
    terminal_velocity: float = 0.0
    posture: float = 0.03


def _track_residual(q: np.ndarray, targets: np.ndarray, w: ILQRWeights, jac: bool):
    """Tracking residual ``(..., 6)`` and its Jacobian ``(..., 6, 7)`` w.r.t. ``q``."""
    if not jac:
        T = dh_forward_kinematics(q, "left", PEN_LENGTH)
        return np.concatenate([w.position * (T[..., :3, 3] - targets), w.orientation * (T[..., :3, 2] + SURFACE_NORMAL)],
                              axis=-1), None
    p, z, J = tool_pose_jacobian(q, "left", PEN_LENGTH)
    r = np.concatenate([w.position * (p - targets), w.orientation * (z + SURFACE_NORMAL)], axis=-1)
    dz = np.cross(np.swapaxes(J[..., 3:, :], -1, -2), z[..., None, :])  # (..., 7, 3): d z / d q_i = w_i x z
    Jr = np.concatenate([w.position * J[..., :3, :], w.orientation * np.swapaxes(dz, -1, -2)], axis=-2)
    return r, Jr


def joint_ilqr(
    references: np.ndarray,
    weights: ILQRWeights = ILQRWeights(),
    duration: float = DURATION,
    max_iter: int = 10,
    tol: float = 1e-4,
    q0: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Joint motions ``(B, T, 7)`` that write the surface paths ``references (B, T, 2)`` (5.6.1, iLQR).

    iLQR (Li & Todorov 2004) on the double integrator ``x = [q, qdot]``, ``u = qddot`` with the
    Gauss-Newton cost of :class:`ILQRWeights`; analytic derivatives from the geometric Jacobian;
    every problem of the batch has its own Levenberg-Marquardt damping and line search. The
    first state is fixed at the IK solution of the first target, with the IK trajectory's initial
    velocity; the controls start at the IK trajectory's second differences (so the first rollout
    *is* the IK trajectory).

    Returns ``(Q, info)``; ``info`` has ``cost`` (B,), ``cost_ik`` (B,) (the IK initialization's
    cost), ``ik_error`` (B,) (max IK position error, m), ``n_iter``.
    """
    refs = np.asarray(references, dtype=float)
    if refs.ndim == 2:
        refs = refs[None]
    if refs.ndim != 3 or refs.shape[-1] != 2 or refs.shape[1] < 3 or not np.all(np.isfinite(refs)):
        raise ValueError(f"references must be finite (B, T >= 3, 2) surface paths, got {refs.shape}")
    Bn, T, _ = refs.shape
    dt = float(duration) / (T - 1)
    targets = surface_to_base(refs)
    seed = Q_CENTER if q0 is None else np.asarray(q0, dtype=float)
    q_ik, ik_err = dls_ik(targets, -SURFACE_NORMAL, seed, "left", PEN_LENGTH, iters=60)
    n, m = 14, 7
    I7 = np.eye(7)
    A = np.block([[I7, dt * I7], [np.zeros((7, 7)), I7]])
    Bm = np.vstack([dt * dt * I7, dt * I7])
    Wu = weights.effort * INERTIA_CENTER
    WuTWu = Wu.T @ Wu
    v_ik = np.diff(q_ik, axis=1) / dt  # (B, T-1, 7): v_{t+1}
    v0 = v_ik[:, 0]
    x0 = np.concatenate([q_ik[:, 0], v0], axis=-1)
    U = np.diff(np.concatenate([v0[:, None], v_ik], axis=1), axis=1) / dt  # (B, T-1, 7)

    def rollout(x_start, U_):
        X_ = np.empty((x_start.shape[0], T, n))
        X_[:, 0] = x_start
        for t in range(T - 1):
            X_[:, t + 1] = X_[:, t] @ A.T + U_[:, t] @ Bm.T
        return X_

    def cost_of(X_, U_, tg, q_ref):
        r, _ = _track_residual(X_[..., :7], tg, weights, jac=False)
        c = 0.5 * np.sum(r**2, axis=(-1, -2))
        c += 0.5 * np.sum((U_ @ Wu.T) ** 2, axis=(-1, -2))
        c += 0.5 * weights.terminal_velocity**2 * np.sum(X_[:, -1, 7:] ** 2, axis=-1)
        c += 0.5 * weights.posture**2 * np.sum((X_[..., :7] - q_ref) ** 2, axis=(-1, -2))
        return c

    X = rollout(x0, U)
    cost = cost_of(X, U, targets, q_ik)
    cost_ik = cost.copy()
    mu = np.full(Bn, 1e-6)
    active = np.ones(Bn, dtype=bool)
    alphas = np.array([1.0, 0.5, 0.2, 0.05])
    it = 0
    for it in range(int(max_iter)):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Xa, Ua, tg = X[idx], U[idx], targets[idx]
        r, Jr = _track_residual(Xa[..., :7], tg, weights, jac=True)  # (b, T, 6), (b, T, 6, 7)
        lq = np.einsum("btk,btkj->btj", r, Jr)
        lqq = np.einsum("btki,btkj->btij", Jr, Jr) + weights.posture**2 * I7
        lq = lq + weights.posture**2 * (Xa[..., :7] - q_ik[idx])
        lu = Ua @ WuTWu.T
        b = idx.size
        Vx = np.zeros((b, n))
        Vxx = np.zeros((b, n, n))
        Vx[:, :7] = lq[:, -1]
        Vxx[:, :7, :7] = lqq[:, -1]
        Vx[:, 7:] = weights.terminal_velocity**2 * Xa[:, -1, 7:]
        Vxx[:, 7:, 7:] += weights.terminal_velocity**2 * I7
        kff = np.empty((b, T - 1, m))
        Kfb = np.empty((b, T - 1, m, n))
        reg = mu[idx][:, None, None] * I7
        for t in range(T - 2, -1, -1):
            Qx = Vx @ A
            Qx[:, :7] += lq[:, t]
            Qu = Vx @ Bm + lu[:, t]
            VA = Vxx @ A
            Qxx = A.T @ VA
            Qxx[:, :7, :7] += lqq[:, t]
            Qux = Bm.T @ VA
            Quu = Bm.T @ Vxx @ Bm + WuTWu
            Quu_r = Quu + reg
            sol = np.linalg.solve(Quu_r, np.concatenate([Qu[..., None], Qux], axis=-1))
            k, K = -sol[..., 0], -sol[..., 1:]
            kff[:, t], Kfb[:, t] = k, K
            KT = np.swapaxes(K, -1, -2)
            Vx = Qx + (KT @ (Quu @ k[..., None]))[..., 0] + (KT @ Qu[..., None])[..., 0] + (np.swapaxes(Qux, -1, -2) @ k[..., None])[..., 0]
            Vxx = Qxx + KT @ Quu @ K + KT @ Qux + np.swapaxes(Qux, -1, -2) @ K
            Vxx = 0.5 * (Vxx + np.swapaxes(Vxx, -1, -2))
        # Line search. The dynamics and the feedback law are linear, so the rollout with step
        # alpha is exactly X + alpha dX, U + alpha dU: one rollout, then costs for every alpha.
        dX = np.zeros((b, T, n))
        dU = np.empty((b, T - 1, m))
        for t in range(T - 1):
            du = kff[:, t] + (Kfb[:, t] @ dX[:, t, :, None])[..., 0]
            dU[:, t] = du
            dX[:, t + 1] = dX[:, t] @ A.T + du @ Bm.T
        cn = np.stack([cost_of(Xa + a * dX, Ua + a * dU, tg, q_ik[idx]) for a in alphas], axis=1)
        best = np.argmin(cn, axis=1)
        cbest = cn[np.arange(b), best]
        ok = np.isfinite(cbest) & (cbest < cost[idx])
        acc = idx[ok]
        rel = (cost[acc] - cbest[ok]) / np.maximum(cost[acc], 1e-300)
        a_ok = alphas[best[ok]][:, None, None]
        X[acc], U[acc], cost[acc] = Xa[ok] + a_ok * dX[ok], Ua[ok] + a_ok * dU[ok], cbest[ok]
        mu[acc] = np.maximum(mu[acc] / 10.0, 1e-9)
        rej = idx[~ok]
        mu[rej] *= 10.0
        done = np.zeros(Bn, dtype=bool)
        done[acc[rel < tol]] = True
        done[rej[mu[rej] > 1e6]] = True
        active &= ~done
    return X[..., :7], {"cost": cost, "cost_ik": cost_ik, "ik_error": ik_err.max(axis=-1), "n_iter": it + 1}


# --------------------------------------------------------------------------------------------
# Motion vectors <-> joint trajectories <-> pen paths <-> images
# --------------------------------------------------------------------------------------------


def joints_to_motions(joints: np.ndarray, ridge: float = MOTION_RIDGE) -> np.ndarray:
    """RBF coefficients (eq. 3.9) of joint trajectories ``(N, T, 7)`` -> ``(N, 147)``.

    Ridge regression towards each trajectory's per-joint mean posture ``m`` (module docstring,
    step 4): ``w = argmin ||Phi w - (q - m)||^2 + ridge ||w||^2``, then ``m`` is added to the 20
    RBF weights (they sum to one, so this is exact). ``ridge=0`` is plain least squares.
    """
    joints = np.asarray(joints, dtype=float)
    if joints.ndim != 3 or joints.shape[-1] != N_JOINTS:
        raise ValueError(f"joint trajectories must have shape (N, T, 7), got {joints.shape}")
    if not np.isfinite(ridge) or ridge < 0:
        raise ValueError(f"ridge must be a non-negative finite number, got {ridge!r}")
    mean = joints.mean(axis=1, keepdims=True)  # (N, 1, 7)
    coef = rbf_basis().fit(joints - mean, ridge=float(ridge))  # (N, 21, 7)
    coef[:, :N_RBF, :] += mean
    return np.ascontiguousarray(np.swapaxes(coef, -1, -2).reshape(len(joints), MOTION_DIM))


def _check_motions(motions: np.ndarray) -> np.ndarray:
    motions = np.asarray(motions, dtype=float)
    if motions.ndim == 1:
        motions = motions[None]
    if motions.ndim != 2 or motions.shape[1] != MOTION_DIM:
        raise ValueError(f"motions must have shape (N, {MOTION_DIM}), got {motions.shape}")
    if not np.all(np.isfinite(motions)):
        raise ValueError("motions contain NaN or inf")
    return motions


def motions_to_joints(motions: np.ndarray, n_steps: int = N_STEPS) -> np.ndarray:
    """Joint trajectories ``(N, n_steps, 7)`` of motion vectors ``(N, 147)`` (eq. 3.9)."""
    motions = _check_motions(motions)
    coef = np.swapaxes(motions.reshape(len(motions), N_JOINTS, N_RBF + 1), -1, -2)
    return rbf_basis().evaluate(coef, int(n_steps))


def motions_to_tip_positions(motions: np.ndarray, n_steps: int = N_STEPS) -> np.ndarray:
    """Pen-tip positions ``(N, n_steps, 3)`` in ``base`` by forward kinematics (no physics)."""
    return dh_forward_kinematics(motions_to_joints(motions, n_steps), "left", PEN_LENGTH)[..., :3, 3]


def motions_to_paths(motions: np.ndarray, n_steps: int = N_STEPS) -> np.ndarray:
    """Pen paths ``(N, n_steps, 2)`` on the surface (m, surface frame), vectorized over N."""
    return base_to_surface(motions_to_tip_positions(motions, n_steps))[0]


def surface_deviation(motions: np.ndarray, n_steps: int = N_STEPS) -> np.ndarray:
    """Pen-tip height above the surface ``(N, n_steps)`` (m; the thesis reports ~1e-4 m)."""
    return base_to_surface(motions_to_tip_positions(motions, n_steps))[1]


def paths_to_images(paths: np.ndarray | Sequence[np.ndarray], **render_kwargs: Any) -> np.ndarray:
    """Images ``(N, 28, 28)`` float32 in [0, 1] of pen paths ``(N, T, 2)`` (the 5.6.1 pipeline).

    A path may also be a list of strokes (a list of ``(n_i, 2)`` arrays) for a pen that lifted;
    an empty list gives a blank image.
    """
    out = np.zeros((len(paths), *IMAGE_SHAPE), dtype=np.float32)
    for i, p in enumerate(paths):
        strokes = [p] if isinstance(p, np.ndarray) else list(p)
        strokes = [np.asarray(s, dtype=float) for s in strokes if len(s) > 0]
        if strokes:
            out[i] = render_image(strokes, size=IMAGE_SHAPE[0], **render_kwargs)
    return out


def pen_down_strokes(path: np.ndarray, height: np.ndarray, ink_threshold: float = INK_THRESHOLD) -> list[np.ndarray]:
    """The runs of a pen path ``(T, 2)`` whose tip height ``(T,)`` is below ``ink_threshold`` (m): the ink.

    A tip below the surface (negative height) draws too: the board stops a pen driven into it.
    """
    down = np.append(np.asarray(height) < ink_threshold, False)
    edges = np.flatnonzero(np.diff(np.concatenate([[False], down]).astype(np.int8)))  # alternating starts and ends
    return [np.asarray(path)[a:b] for a, b in zip(edges[::2], edges[1::2])]


def draw_images(motions: np.ndarray, n_steps: int = N_STEPS, ink_threshold: float | None = None) -> np.ndarray:
    """What motions draw, kinematically: ``paths_to_images(motions_to_paths(motions))``.

    Without ``ink_threshold`` every point of the path inks, as in the data set (whose motions stay
    within ~0.1 mm of the surface). With it, the path of the robot's writing is drawn as in
    ``ImageToMotionWriting-v0`` (:func:`writing_paths`: joints clipped to their range, and only the
    points whose tip height is below ``ink_threshold`` ink): a motion that lifts the pen draws
    nothing there.
    """
    if ink_threshold is None:
        return paths_to_images(motions_to_paths(motions, n_steps))
    return _pen_down_images(*writing_paths(motions, n_steps), ink_threshold)


def _pen_down_images(paths: np.ndarray, heights: np.ndarray, ink_threshold: float) -> np.ndarray:
    return paths_to_images([pen_down_strokes(p, h, ink_threshold) for p, h in zip(paths, heights)])


def writing_paths(motions: np.ndarray, n_steps: int = N_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Pen paths ``(N, n_steps, 2)`` and tip heights ``(N, n_steps)`` of the motions as the robot runs them,
    by forward kinematics: the joint trajectories clipped to the Baxter's joint range, as
    ``ImageToMotionWriting-v0`` clips its targets (the servo and the board's contact are not modelled)."""
    joints = np.clip(motions_to_joints(motions, n_steps), JOINT_RANGE[:, 0], JOINT_RANGE[:, 1])
    return base_to_surface(dh_forward_kinematics(joints, "left", PEN_LENGTH)[..., :3, 3])


def writing_cost(target: np.ndarray, ink_threshold: float = INK_THRESHOLD,
                 off_surface_weight: float = OFF_SURFACE_WEIGHT, n_steps: int = N_STEPS,
                 penetration_weight: float = PENETRATION_WEIGHT):
    """``motions (n, 147) -> (n,)``: the negative of ``ImageToMotionWriting-v0``'s reward, kinematically.

    The summed squared error between the pen-down image (:func:`draw_images` with
    ``ink_threshold``) and ``target`` (28 x 28 in [0, 1]), plus ``off_surface_weight`` times the
    mean height (m) of the tip *above* the surface, plus ``penetration_weight`` times the mean depth
    (m) that the motion commands the tip *into* the board beyond ``ink_threshold``.

    Forward kinematics stands in for the simulated servo: on or just under the board the env's
    path is typically within ~0.1-0.3 mm of it (median RMS 0.18 mm, at most ~1.3 mm on 20 data-set
    motions; its reward and this cost agree within 1 % on the motions
    checked in the tests). A motion driven deeper is stopped by the board in the env, where the
    friction of the pressed pen drags the tip off the commanded path, so the image it writes is
    not the kinematic one. Without the penetration term (part of 2026-12-24) the posterior search
    of 5.5 exploited this: its final motions went up to 22 mm into the board over 17-85% of the
    path, and their pixel error in the env was 0.99-9.9x the searched cost (median 1.63; the
    script d from the AssocVAE: 6.8 searched, 67.6 executed). With 1e5 per m (100 per mm of mean
    depth) the ratio is 0.68-1.27 (median 0.94); with 1e4, 0.91-3.18, the motions still 2-8 mm
    deep. The weight was chosen for that agreement, on one CEM run per novel symbol from the
    straight line and the AssocVAE (``docs/image-to-motion/penetration_study.py``).
    """
    target = np.asarray(target, dtype=np.float64).reshape(1, -1)

    def cost(motions: np.ndarray) -> np.ndarray:
        paths, heights = writing_paths(np.asarray(motions, dtype=np.float64), n_steps)
        images = _pen_down_images(paths, heights, ink_threshold)
        pixel = np.sum((images.reshape(len(images), -1).astype(np.float64) - target) ** 2, axis=1)
        depth = np.maximum(-heights - ink_threshold, 0.0)
        return (pixel + off_surface_weight * np.mean(np.maximum(heights, 0.0), axis=1)
                + penetration_weight * np.mean(depth, axis=1))

    return cost


def quadrant_masks() -> np.ndarray:
    """``(4, 28, 28)`` bool masks of the random-quartile occlusion of 5.6.5: True = observed, False on
    one quadrant (0-3 row-major: top-left, top-right, bottom-left, bottom-right)."""
    masks = np.ones((4, *IMAGE_SHAPE), dtype=bool)
    h, w = IMAGE_SHAPE[0] // 2, IMAGE_SHAPE[1] // 2
    for q in range(4):
        r, c = divmod(q, 2)
        masks[q, h * r:h * (r + 1), w * c:w * (c + 1)] = False
    return masks


# --------------------------------------------------------------------------------------------
# Augmentation in sigma-lognormal space (4.5, Fig. 4.16), per original sample
# --------------------------------------------------------------------------------------------


class LognormalPerturbation:
    """Per-sample sigma-lognormal augmentation (eq. 4.12-4.14, deformities of Fig. 4.16).

    :meth:`fit` extracts the lognormal components of one stroke (normalized to unit size,
    smoothed, constant-rate time stamps ``dt``); :meth:`sample` redraws them: per component
    ``log D += N(0, proportion)``, both angles ``+= N(0, alignment)`` (one rotation for the whole
    stroke), ``theta_e - theta_s`` scaled by ``exp(N(0, curvature))`` around its middle, and
    ``t0 += N(0, continuity)`` (s), and evaluates the stroke at its original times. Only components
    that act inside the stroke's time window (at least 30 % of their lognormal mass, angle span
    below 2 pi, ``D < 10``) get the component noise; the extractor sometimes adds huge components
    whose tails alone fit a detail, and perturbing those would be chaotic. A draw whose
    shape (both normalized to unit size and resampled by arc length) is farther than
    ``max_deviation`` (RMS, in letter heights) from the fitted stroke is rejected and redrawn, so
    a sensitive stroke (loops, where small angle changes add up) keeps its identity; every
    rejection shrinks the noise by 10 %, so the draw converges to the fitted stroke.

    Args:
        proportion, alignment, curvature, continuity: noise scales (see above).
        max_deviation: shape-deviation bound of an accepted draw (unit-size letter).
        snr_threshold, max_components: of :func:`iocgym.core.lognormal.extract`.
        dt: time step of the constant-rate pen model (s).
    """

    def __init__(self, proportion: float = 0.06, alignment: float = 0.04, curvature: float = 0.06,
                 continuity: float = 0.006, max_deviation: float = 0.035, snr_threshold: float = 25.0,
                 max_components: int = 10, dt: float = 0.01) -> None:
        self.proportion = proportion
        self.alignment = alignment
        self.curvature = curvature
        self.continuity = continuity
        self.max_deviation = max_deviation
        self.snr_threshold = snr_threshold
        self.max_components = max_components
        self.dt = dt

    def fit(self, stroke: np.ndarray) -> "LognormalPerturbation":
        """Extract the components of one stroke ``(n, 2)``; sets ``params_``, ``x0_``, ``t_``, ``snr_db_`` and
        ``shape_`` (the fitted stroke, unit size, 64 points by arc length)."""
        s = smooth_strokes(normalize_character([np.asarray(stroke, dtype=float)]), 1.0)[0]
        keep = np.concatenate([[True], np.any(np.abs(np.diff(s, axis=0)) > 1e-12, axis=1)])
        s = s[keep] if keep.sum() >= 3 else s
        t = np.arange(len(s), dtype=float) * self.dt
        fit = ln.extract(t, s, snr_threshold=self.snr_threshold, max_components=self.max_components)
        self.params_, self.x0_, self.t_, self.snr_db_ = fit.params, fit.x0, t, fit.snr_db
        self.shape_ = self._shape_of(ln.position(t, fit.params, fit.x0))
        return self

    @staticmethod
    def _shape_of(stroke: np.ndarray) -> np.ndarray:
        from iocgym.datasets.trajectories import resample_curve

        return resample_curve(normalize_character([stroke])[0], 64)

    def _effective(self) -> np.ndarray:
        """Components that act like strokes inside the data window (the extractor sometimes adds
        huge components whose tails alone fit a detail; perturbing those would be chaotic)."""
        from scipy.special import erf

        P, t_end = self.params_, self.t_[-1]

        def cdf(t):
            dt = np.maximum(t - P[:, 1], 1e-12)
            return 0.5 * (1.0 + erf((np.log(dt) - P[:, 2]) / (np.sqrt(2.0) * P[:, 3])))

        mass = cdf(t_end) - cdf(0.0)
        return (mass > 0.3) & (np.abs(P[:, 5] - P[:, 4]) < 2 * np.pi) & (P[:, 0] < 10.0)

    def _draw(self, rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
        P = self.params_.copy()
        K = len(P)
        eff = self._effective()
        P[:, 0] *= np.exp(rng.normal(0.0, scale * self.proportion, K) * eff)
        P[:, 1] += rng.normal(0.0, scale * self.continuity, K) * eff
        rot = rng.normal(0.0, scale * self.alignment)
        mid = 0.5 * (P[:, 4] + P[:, 5])
        half = 0.5 * (P[:, 5] - P[:, 4]) * np.exp(rng.normal(0.0, scale * self.curvature, K) * eff)
        P[:, 4], P[:, 5] = mid - half + rot, mid + half + rot
        return ln.position(self.t_, P, self.x0_)

    def sample(self, n: int, rng: np.random.Generator | int | None = None, max_tries: int = 30) -> list[np.ndarray]:
        """``n`` perturbed strokes ``(len(t_), 2)`` in the normalized frame (seeded)."""
        if not hasattr(self, "params_"):
            raise ValueError("LognormalPerturbation is not fitted; call fit(stroke) first")
        rng = np.random.default_rng(rng)
        out = []
        for _ in range(int(n)):
            best, best_d = None, np.inf
            for k in range(int(max_tries)):
                s = self._draw(rng, 0.9**k)
                if np.ptp(s, axis=0).max() <= 0:
                    continue
                d = float(np.sqrt(np.mean(np.sum((self._shape_of(s) - self.shape_) ** 2, axis=1))))
                if d < best_d:
                    best, best_d = s, d
                if d <= self.max_deviation:
                    break
            out.append(best)
        return out


# --------------------------------------------------------------------------------------------
# The data set
# --------------------------------------------------------------------------------------------


SPLITS = ("origin", "writer")
"""What :meth:`ImageMotionPairs.split` can keep apart: human originals, or writers."""


@dataclass
class ImageMotionPairs:
    """Image / joint-motion pairs (5.6.1).

    Attributes:
        images: ``(N, 28, 28)`` float32 in [0, 1], ink = 1 (:func:`render_image` pipeline).
        motions: ``(N, 147)`` float64 raw RBF coefficients (rad), joint-major.
        labels: ``(N,)`` str, the character.
        writers: ``(N,)`` str, the UJI writer of the original sample.
        groups: ``(N,)`` int, index of the original human sample (the split unit).
        paths: ``(N, T, 2)`` float64 pen path on the surface (m, surface frame): the forward
            kinematics of ``motions``.
        references: ``(N, T, 2)`` the letter path the iLQR tracked (m, surface frame).
        augmented: ``(N,)`` bool, True for synthesized samples.
        meta: generator settings (version, seed, ...).
    """

    images: np.ndarray
    motions: np.ndarray
    labels: np.ndarray
    writers: np.ndarray
    groups: np.ndarray
    paths: np.ndarray
    references: np.ndarray | None = None
    augmented: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # copies (np.array): the caller's arrays stay theirs, and a subset or split shares nothing
        self.images = np.array(self.images, dtype=np.float32)
        self.motions = np.array(self.motions, dtype=np.float64)
        self.labels = np.array(self.labels, dtype=str)
        self.writers = np.array(self.writers, dtype=str)
        self.groups = np.array(self.groups, dtype=np.int64)
        self.paths = np.array(self.paths, dtype=np.float64)
        N = len(self.images)
        if self.references is None:
            self.references = self.paths
        self.references = np.array(self.references, dtype=np.float64)
        if self.augmented is None:
            self.augmented = np.zeros(N, dtype=bool)
        self.augmented = np.array(self.augmented, dtype=bool)
        if self.images.shape[1:] != IMAGE_SHAPE or self.images.ndim != 3:
            raise ValueError(f"images must have shape (N, 28, 28), got {self.images.shape}")
        if self.motions.shape != (N, MOTION_DIM):
            raise ValueError(f"motions must have shape ({N}, {MOTION_DIM}), got {self.motions.shape}")
        for name in ("images", "motions", "paths", "references"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} contain NaN or inf; only finite values are allowed")
        for name in ("labels", "writers", "groups", "augmented"):
            if getattr(self, name).shape != (N,):
                raise ValueError(f"{name} must have shape ({N},), got {getattr(self, name).shape}")
        for name in ("paths", "references"):
            a = getattr(self, name)
            if a.ndim != 3 or a.shape[0] != N or a.shape[2] != 2:
                raise ValueError(f"{name} must have shape ({N}, T, 2), got {a.shape}")

    def __len__(self) -> int:
        return len(self.images)

    def subset(self, idx: np.ndarray | Sequence[int] | slice) -> "ImageMotionPairs":
        """The pairs at ``idx`` (indices, a boolean mask or a slice)."""
        if isinstance(idx, slice):
            idx = np.arange(len(self))[idx]
        idx = np.asarray(idx)
        if idx.dtype == bool:
            if idx.shape != (len(self),):
                raise ValueError(f"a boolean mask needs {len(self)} entries, got {idx.shape}")
            idx = np.flatnonzero(idx)
        if idx.size == 0:
            idx = idx.astype(int).reshape(0)  # [] is a float array to numpy
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"subset needs 1-D integer indices, a boolean mask or a slice, got {idx!r}")
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise ValueError(f"subset indices must lie in [{-len(self)}, {len(self)}), got {idx.min()}..{idx.max()}")
        return ImageMotionPairs(self.images[idx], self.motions[idx], self.labels[idx], self.writers[idx],
                                self.groups[idx], self.paths[idx], self.references[idx], self.augmented[idx],
                                dict(self.meta))

    def split(self, test_fraction: float = 0.2, seed: int = 0,
              by: str = "origin") -> tuple["ImageMotionPairs", "ImageMotionPairs"]:
        """Train / test split by whole groups: an original and all its augmented copies on one side.

        ``by="origin"`` (default): about ``test_fraction`` of the groups of every label go to the
        test side (at least one where a label has two or more groups; a label with a single group
        goes whole to one side, to training for ``test_fraction < 0.5``), so the test letters are new
        samples of the writers seen in training. A split that leaves a side empty is a ValueError. ``by="writer"``: about ``test_fraction`` of the
        writers (at least one, at most all but one) go to the test side with everything they
        wrote, so the test letters are of unseen writers; the copies of an original share its
        writer, so this split keeps groups whole too.
        """
        if (isinstance(test_fraction, (bool, np.bool_)) or not isinstance(test_fraction, numbers.Real)
                or not 0.0 < test_fraction < 1.0):
            raise ValueError(f"test_fraction must be a number in (0, 1), got {test_fraction!r}")
        if by not in SPLITS:
            raise ValueError(f"split by must be one of {', '.join(SPLITS)}, got {by!r}")
        rng = np.random.default_rng(seed)
        if by == "writer":
            writers = np.unique(self.writers)
            if len(writers) < 2 or "" in writers:
                raise ValueError(f"a split by writer needs every pair's writer and at least two writers, got "
                                 f"{len(writers)} writer(s){' (some pairs have none)' if '' in writers else ''}")
            k = min(max(int(round(test_fraction * len(writers))), 1), len(writers) - 1)
            mask = np.isin(self.writers, rng.permutation(writers)[:k])
            return self.subset(~mask), self.subset(mask)
        test_groups: list[int] = []
        for label in np.unique(self.labels):
            g = np.unique(self.groups[self.labels == label])
            k = int(round(test_fraction * len(g)))
            if len(g) >= 2:
                k = min(max(k, 1), len(g) - 1)
            test_groups.extend(rng.permutation(g)[:k].tolist())
        mask = np.isin(self.groups, test_groups)
        if mask.all() or not mask.any():
            raise ValueError(f"a split by origin with test_fraction={test_fraction} leaves the "
                             f"{'training' if mask.all() else 'test'} side empty: every label has a single "
                             "origin group here; use more originals per label or by='writer'")
        return self.subset(~mask), self.subset(mask)

    def save(self, path: str | Path) -> Path:
        """Write an ``.npz`` (atomic: a temporary file renamed into place); returns the path written.
        As :func:`numpy.savez`, ``.npz`` is appended to a name that does not end in ``.npz``."""
        path = Path(path)
        if not path.name.endswith(".npz"):
            path = path.with_name(path.name + ".npz")
        return save_npz_atomic(path, images=self.images, motions=self.motions, labels=self.labels,
                               writers=self.writers, groups=self.groups, paths=self.paths,
                               references=self.references, augmented=self.augmented,
                               meta=np.array(json.dumps(self.meta, default=json_default)))

    @classmethod
    def load(cls, path: str | Path) -> "ImageMotionPairs":
        """Read a file written by :meth:`save`; a corrupt or incomplete file raises a ValueError.
        As for :meth:`save`, ``"pairs"`` reads ``pairs.npz`` when no file ``pairs`` exists."""
        path = Path(path)
        if not path.name.endswith(".npz") and not path.exists() and path.with_name(path.name + ".npz").is_file():
            path = path.with_name(path.name + ".npz")
        try:
            with np.load(path, allow_pickle=False) as f:
                d = {k: f[k] for k in f.files}
        except FileNotFoundError:
            raise
        except Exception as exc:  # zipfile / pickle / OSError: a damaged file
            raise ValueError(f"{path}: not a readable image-motion .npz ({exc})") from exc
        missing = {"images", "motions", "labels", "writers", "groups", "paths"} - set(d)
        if missing:
            raise ValueError(f"{path}: missing arrays {sorted(missing)}")
        meta = json.loads(str(d["meta"])) if "meta" in d else {}
        return cls(d["images"], d["motions"], d["labels"], d["writers"], d["groups"], d["paths"],
                   d.get("references"), d.get("augmented"), meta)


def generate_pairs(
    strokes: Sequence[np.ndarray],
    labels: Sequence[str] | None = None,
    writers: Sequence[str] | None = None,
    groups: Sequence[int] | None = None,
    augmented: Sequence[bool] | None = None,
    weights: ILQRWeights = ILQRWeights(),
    batch_size: int = 64,
) -> ImageMotionPairs:
    """Image/motion pairs of single strokes (letter -> iLQR -> RBF -> FK path -> image), in batches."""
    strokes = list(strokes)
    N = len(strokes)
    if N == 0:
        raise ValueError("generate_pairs needs at least one stroke")
    refs = np.stack([letter_reference(s) for s in strokes])
    motions = np.empty((N, MOTION_DIM))
    for a in range(0, N, int(batch_size)):
        Q, _ = joint_ilqr(refs[a:a + batch_size], weights)
        motions[a:a + batch_size] = joints_to_motions(Q)
    paths = motions_to_paths(motions)
    images = paths_to_images(paths)
    return ImageMotionPairs(
        images, motions,
        np.asarray(labels if labels is not None else [""] * N, dtype=str),
        np.asarray(writers if writers is not None else [""] * N, dtype=str),
        np.asarray(groups if groups is not None else np.arange(N), dtype=np.int64),
        paths, refs,
        np.asarray(augmented if augmented is not None else np.zeros(N, bool), dtype=bool),
    )


def single_stroke_characters(characters: Sequence[Character], chars: str | None = None, min_points: int = 5
                             ) -> list[Character]:
    """The one-stroke samples of ``chars`` (default: every label) with at least ``min_points`` points."""
    out = [c for c in characters if c.n_strokes == 1 and len(c.strokes[0]) >= min_points
           and np.ptp(c.strokes[0], axis=0).max() > 0]
    if chars is not None:
        wanted = set(chars)
        have = {c.label for c in out}
        unknown = sorted(wanted - have)
        if unknown:
            raise ValueError(f"no single-stroke samples of {unknown}; available: {''.join(sorted(have))}")
        out = [c for c in out if c.label in wanted]
    return out


CHUNK_PAIRS = 48
"""Pairs per worker task: originals (with their augmentations) are packed into tasks of about this
many pairs, solved as one iLQR batch. The packing does not depend on ``n_jobs``, so neither do
the results."""


def _task(chunk: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Originals and their augmentations, as one batch (runs in a worker process)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        strokes: list[np.ndarray] = []
        flags: list[bool] = []
        counts, snrs = [], []
        for job in chunk:
            mine = [job["stroke"]]
            snr = np.nan
            if job["n_aug"] > 0:
                if job["population"] is not None:
                    mine.extend(job["population"])
                else:
                    pert = job["augmenter"] if job["augmenter"] is not None else LognormalPerturbation()
                    pert.fit(job["stroke"])
                    snr = float(pert.snr_db_)
                    mine.extend(pert.sample(job["n_aug"], np.random.default_rng(job["seed"])))
            strokes.extend(mine)
            flags.extend([False] + [True] * (len(mine) - 1))
            counts.append(len(mine))
            snrs.append(snr)
        pairs = generate_pairs(strokes, augmented=flags)
    out, start = [], 0
    for job, k, snr in zip(chunk, counts, snrs):
        out.append({"index": job["index"], "pairs": pairs.subset(np.arange(start, start + k)), "snr_db": snr})
        start += k
    return out


def _chunks(jobs: list[dict[str, Any]], target: int = CHUNK_PAIRS) -> list[list[dict[str, Any]]]:
    chunks: list[list[dict[str, Any]]] = [[]]
    size = 0
    for job in jobs:
        k = 1 + job["n_aug"]
        if chunks[-1] and size + k > target:
            chunks.append([])
            size = 0
        chunks[-1].append(job)
        size += k
    return chunks


def _concat(parts: list[ImageMotionPairs]) -> ImageMotionPairs:
    cat = lambda name: np.concatenate([getattr(p, name) for p in parts])  # noqa: E731
    return ImageMotionPairs(cat("images"), cat("motions"), cat("labels"), cat("writers"), cat("groups"),
                            cat("paths"), cat("references"), cat("augmented"))


def build_image_motion(
    characters: Sequence[Character],
    n_per_char: int = 1000,
    chars: str | None = None,
    seed: int = 0,
    n_jobs: int = 1,
    progress: bool = False,
    augmenter: Any = None,
    chunk_pairs: int = CHUNK_PAIRS,
) -> ImageMotionPairs:
    """Generate ``n_per_char`` pairs per character from single-stroke samples, augmented as needed.

    Per label: if there are at least ``n_per_char`` originals, a seeded selection of them is used
    as is; otherwise all originals are kept and the remainder is synthesized, spread evenly over
    the originals (``augmenter``: ``None`` = :class:`LognormalPerturbation` per original; an object
    with ``fit(stroke)`` and ``sample(n, rng)`` is used the same way; a population model with
    ``fit(characters)`` and ``synthesize(label, n, rng)`` is fitted per label, its samples going to
    the group of their nearest original, see the module docstring; a label with too few originals
    for it falls back to :class:`LognormalPerturbation`). Work is spread over
    ``n_jobs`` processes (joblib/loky) in tasks of about ``chunk_pairs`` pairs (whole
    originals with their augmentations, solved as one iLQR batch); results do not depend on
    ``n_jobs``.
    """
    if int(n_per_char) != n_per_char or n_per_char < 1:
        raise ValueError(f"n_per_char must be a positive integer, got {n_per_char!r}")
    if int(n_jobs) != n_jobs or n_jobs == 0 or n_jobs < -1:
        raise ValueError(f"n_jobs must be a positive integer or -1, got {n_jobs!r}")
    originals = single_stroke_characters(characters, chars)
    if not originals:
        raise ValueError("no single-stroke characters to build from")
    ss = np.random.SeedSequence(seed)
    rng = np.random.default_rng(ss.spawn(1)[0])
    population = augmenter is not None and hasattr(augmenter, "synthesize")
    jobs: list[dict[str, Any]] = []
    labels = sorted({c.label for c in originals})
    for label in labels:
        members = [c for c in originals if c.label == label]
        if len(members) >= n_per_char:
            pick = np.sort(rng.choice(len(members), size=n_per_char, replace=False))
            members, n_aug = [members[i] for i in pick], np.zeros(n_per_char, dtype=int)
        else:
            extra = n_per_char - len(members)
            n_aug = np.full(len(members), extra // len(members))
            n_aug[rng.permutation(len(members))[: extra % len(members)]] += 1
        pop_samples: list[list[np.ndarray]] = [[] for _ in members]
        use_pop = population and n_aug.sum() > 0
        if use_pop:
            try:
                synth = augmenter.fit(members).synthesize(label, int(n_aug.sum()), rng)
            except ValueError:  # too few originals for the population model: perturb each one
                use_pop = False
        if use_pop:
            refs = np.stack([letter_reference(c.strokes[0]) for c in members])
            for s in synth:
                st = list(getattr(s, "strokes", s))
                if len(st) != 1:
                    continue
                r = letter_reference(st[0])
                j = int(np.argmin(np.sum((refs - r) ** 2, axis=(1, 2))))
                pop_samples[j].append(st[0])
            n_aug = np.array([len(p) for p in pop_samples])
        for c, k, pop in zip(members, n_aug, pop_samples):
            jobs.append({"index": len(jobs), "stroke": c.strokes[0], "label": c.label, "writer": c.writer,
                         "keep_original": True, "n_aug": int(k), "population": pop if use_pop else None,
                         "augmenter": None if (augmenter is None or population) else augmenter,
                         "seed": int(rng.integers(2**63))})
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=sum(1 + j["n_aug"] for j in jobs), desc="image-motion pairs", unit="pair")
    chunks = _chunks(jobs, int(chunk_pairs))
    if n_jobs == 1 or len(chunks) == 1:
        it = map(_task, chunks)
    else:
        from joblib import Parallel, delayed

        it = Parallel(n_jobs=n_jobs, backend="loky", return_as="generator_unordered")(delayed(_task)(c) for c in chunks)
    for chunk_results in it:
        for res in chunk_results:
            results[res["index"]] = res
            if bar is not None:
                bar.update(len(res["pairs"]))
    if bar is not None:
        bar.close()
    parts = []
    for g, (job, res) in enumerate(zip(jobs, results)):
        p = res["pairs"]
        p.labels[:] = job["label"]
        p.writers = np.full(len(p), job["writer"])
        p.groups[:] = g
        parts.append(p)
    return _concat(parts)


# --------------------------------------------------------------------------------------------
# Cache
# --------------------------------------------------------------------------------------------


def cache_path(n_per_char: int, chars: str | None, seed: int, data_home: str | Path | None = None,
               source: str = "uji1", augmenter: str = "LognormalPerturbation",
               uji_root: str | Path | None = None) -> Path:
    """Where :func:`load_image_motion` keeps a set (``.npz``; the manifest sits beside it as ``.json``).

    ``augmenter`` is the augmenter's class name (part of the key, so sets made with different
    augmenters do not overwrite each other; its settings are not: use ``refresh``). The key also
    holds the SHA-256 of the UJI v1 files under ``uji_root`` (:func:`iocgym.datasets.uji.v1_digest`),
    so another copy of UJI with other contents gets its own set; a missing file is a
    FileNotFoundError.
    """
    from iocgym.datasets.uji import v1_digest

    # checked before the key is made: 3.7 pairs or seed True must not find the set of 3 or of seed 1
    n_per_char = integer("n_per_char", n_per_char, 1)
    seed = integer("seed", seed, 0)
    if chars is not None and (not isinstance(chars, str) or not chars.isalnum()):
        raise ValueError(f"chars must be a non-empty string of UJI v1 labels (letters and digits) or None "
                         f"(all of them), got {chars!r}")
    key = json.dumps({"n": n_per_char, "chars": "*" if chars is None else "".join(sorted(set(chars))),
                      "seed": seed, "source": source, "augmenter": augmenter,
                      "uji_sha256": v1_digest(uji_root)}, sort_keys=True)
    h = hashlib.sha1(key.encode()).hexdigest()[:12]
    home = Path(data_home) if data_home is not None else cache_home()
    return home / "image_motion" / f"pairs_{source}_n{int(n_per_char)}_s{int(seed)}_{h}.npz"


def load_image_motion(
    n_per_char: int = 1000,
    chars: str | None = None,
    seed: int = 0,
    n_jobs: int = 1,
    progress: bool = False,
    data_home: str | Path | None = None,
    refresh: bool = False,
    uji_root: str | Path | None = None,
    augmenter: Any = None,
) -> ImageMotionPairs:
    """The 5.6.1 data set: generated once from UJI v1 and cached (manifest with generator version).

    Args:
        n_per_char: pairs per character (the thesis: about 1,000; small values for tests).
        chars: the characters (default: every single-stroke label of UJI v1, 59 of them).
        seed: augmentation / selection seed.
        n_jobs: worker processes for generation.
        progress: show a progress bar while generating.
        data_home: where the cache goes (default :func:`iocgym.datasets.cache_home`). It moves
            only the cache: the UJI files are read from ``uji_root`` (default
            ``$IOCGYM_DATA/uji/v1``, :func:`iocgym.datasets.data_home`).
        refresh: generate again even if a valid cache exists.
        augmenter: see :func:`build_image_motion`; its class name is part of the cache key (its
            settings are not: pass ``refresh=True`` after changing them).

    ``pairs.meta`` holds the manifest plus ``from_cache`` (whether the cache was reused) and ``path``.
    """
    from iocgym.datasets.uji import load_uji, uji_dir, v1_digest

    aug_name = "LognormalPerturbation" if augmenter is None else type(augmenter).__name__
    path = cache_path(n_per_char, chars, seed, data_home, augmenter=aug_name, uji_root=uji_root)
    manifest_path = path.with_suffix(".json")
    if not refresh and path.is_file() and manifest_path.is_file():
        try:
            manifest = json.loads(manifest_path.read_text())
        except (OSError, ValueError):  # unreadable or not JSON (JSONDecodeError, UnicodeDecodeError)
            manifest = {}
        if not isinstance(manifest, dict):
            manifest = {}
        if manifest.get("generator_version") == GENERATOR_VERSION:
            try:
                pairs = ImageMotionPairs.load(path)
            except (OSError, ValueError):  # truncated / corrupt cache: like a missing one, generate again
                pairs = None
            if pairs is not None and len(pairs) == manifest.get("n_pairs"):
                pairs.meta = {**manifest, "from_cache": True, "path": str(path)}
                return pairs
    characters = load_uji(1, root=uji_root)
    t0 = time.perf_counter()
    pairs = build_image_motion(characters, n_per_char, chars, seed, n_jobs, progress, augmenter)
    elapsed = time.perf_counter() - t0
    manifest = {
        "generator_version": GENERATOR_VERSION, "seed": int(seed), "n_per_char": int(n_per_char),
        "chars": "".join(sorted(set(pairs.labels.tolist()))), "n_pairs": len(pairs),
        "n_originals": int((~pairs.augmented).sum()), "n_steps": N_STEPS, "motion_dim": MOTION_DIM,
        "image_shape": list(IMAGE_SHAPE), "source": "UJI Pen Characters v1, single-stroke samples",
        "uji_root": str(uji_dir(1, uji_root).resolve()), "uji_sha256": v1_digest(uji_root),
        "augmenter": aug_name, "n_jobs": int(n_jobs), "seconds": round(elapsed, 2), "pairs_per_second": round(len(pairs) / elapsed, 3),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    pairs.meta = dict(manifest)
    pairs.save(path)
    pairs.meta.update(from_cache=False, path=str(path))
    write_bytes_atomic(manifest_path, json.dumps(manifest, indent=1).encode())
    return pairs


# --------------------------------------------------------------------------------------------
# Novel symbols (5.6.6)
# --------------------------------------------------------------------------------------------

NOVEL_SYMBOLS = ("square", "triangle", "moon", "Sigma", "script_d", "six", "seven")
"""The out-of-sample symbols of 5.6.6: square, Delta, moon, Sigma, script "d", composed "6" and "7"."""


def _polyline(points: Sequence[Sequence[float]], n: int = 120) -> np.ndarray:
    from iocgym.datasets.trajectories import resample_curve

    pts = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    grid = np.linspace(0.0, s[-1], n)
    out = np.stack([np.interp(grid, s, pts[:, j]) for j in range(2)], axis=1)
    return out if len(pts) > 1 else resample_curve(pts, n)


def novel_symbol_paths() -> dict[str, list[np.ndarray]]:
    """Reference strokes (unit size, y up) of :data:`NOVEL_SYMBOLS`.

    Single strokes except ``six`` and ``seven``, which are *composed* of two strokes each
    (a "6" as an arc plus a loop, a "7" as a bar plus a slanted stem, neither a UJI sample).
    """
    th = np.linspace(0, 2 * np.pi, 160)
    moon_out = np.linspace(np.pi * 0.3, np.pi * 1.7, 80)
    moon_in = np.linspace(np.pi * 1.45, np.pi * 0.55, 80)
    outer = np.stack([np.cos(moon_out), np.sin(moon_out)], 1)
    inner = np.stack([0.45 + 0.75 * np.cos(moon_in), 0.8 * np.sin(moon_in)], 1)
    t = np.linspace(0, 1, 200)
    # script d: counter-clockwise bowl, then up the tall ascender with a loop back down to a tail
    bowl_a = np.linspace(0.2 * np.pi, 2.1 * np.pi, 120)
    bowl = np.stack([0.45 * np.cos(bowl_a) - 0.2, 0.42 * np.sin(bowl_a) - 0.4], 1)
    asc = np.stack([0.25 + 0.1 * np.sin(np.pi * t[:100]), -0.3 + 1.1 * t[:100]], 1)
    loop_a = np.linspace(0, np.pi, 40)
    top = np.stack([0.2 + 0.12 * np.cos(loop_a), 0.8 + 0.1 * np.sin(loop_a)], 1)
    down = np.stack([0.08 + 0.17 * t[:80], 0.8 - 1.3 * t[:80]], 1)
    tail = np.stack([0.25 + 0.15 * t[:30], -0.5 + 0.08 * np.sin(np.pi * t[:30])], 1)
    arc_a = np.linspace(0.35 * np.pi, 1.05 * np.pi, 60)
    six_arc = np.stack([0.15 + 0.55 * np.cos(arc_a), 0.1 + 0.8 * np.sin(arc_a)], 1)
    six_loop = np.stack([0.3 * np.cos(th) + 0.0, 0.3 * np.sin(th) - 0.4], 1)
    paths = {
        "square": [_polyline([[-1, 1], [-1, -1], [1, -1], [1, 1], [-1, 1]])],
        "triangle": [_polyline([[0, 1], [-1, -0.75], [1, -0.75], [0, 1]])],
        "moon": [np.concatenate([outer, inner])],
        "Sigma": [_polyline([[0.8, 1], [-0.8, 1], [0.3, 0], [-0.8, -1], [0.8, -1]])],
        "script_d": [np.concatenate([bowl, asc, top, down, tail])],
        "six": [six_arc, six_loop],
        "seven": [_polyline([[-0.7, 1], [0.7, 1]], 40), _polyline([[0.7, 1], [-0.1, -1]], 80)],
    }
    return {k: normalize_character(v) for k, v in paths.items()}


def novel_symbols() -> dict[str, np.ndarray]:
    """``name -> (28, 28)`` float32 images of :data:`NOVEL_SYMBOLS` (the 5.6.1 image pipeline)."""
    return {k: render_image(v).astype(np.float32) for k, v in novel_symbol_paths().items()}
