"""The tripod grasp's scalar implementation against the plain matrix formulation it replaced.

The reference below is the straightforward numpy version (virtual frame by column stacking, tip
forces by ``np.linalg.solve`` of the 6x6 normal equations); the package's
:meth:`~iocgym.envs.allegro_pen_writing.TripodGrasp.apply` computes the same wrench with scalar
arithmetic and a closed-form block elimination. Also checked: the tip forces' resultant force and
moment equal the pen wrench's reaction (independent of either implementation).
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from iocgym.envs.allegro_pen_writing import AllegroPenWritingEnv, TripodGrasp, _rotvec, _tip_forces


def _clip_norm(v, limit):
    n = np.linalg.norm(v)
    return v * (limit / n) if n > limit else v


def _skew(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def reference_apply(g: TripodGrasp, prev, d):
    """The matrix formulation: returns (pen wrench (6,), tip forces (3, 3), new prev)."""
    tips = d.site_xpos[g.tip_sites].copy()
    a, b = tips[1] - tips[0], tips[2] - tips[0]
    normal = np.cross(a, b)
    origin = tips.mean(axis=0)
    if normal @ normal < 1e-14 and prev is not None:
        R_v = prev[1]
    else:
        x, z = a / np.linalg.norm(a), normal / np.linalg.norm(normal)
        R_v = np.column_stack([x, np.cross(z, x), z])
    inv_dt = 1.0 / g.model.opt.timestep
    if prev is None:
        v_frame = w_frame = np.zeros(3)
    else:
        v_frame = _clip_norm((origin - prev[0]) * inv_dt, g.MAX_FRAME_SPEED)
        w_frame = _clip_norm(_rotvec(R_v @ prev[1].T) * inv_dt, g.MAX_FRAME_SPIN)
    p, R_p = d.xpos[g.pen_body].copy(), d.xmat[g.pen_body].reshape(3, 3).copy()
    v_p, w_body = d.qvel[g.pen_dof:g.pen_dof + 3], d.qvel[g.pen_dof + 3:g.pen_dof + 6]
    force = _clip_norm(g.stiffness * (origin - p) + g._lin_d * (v_frame - v_p), g.MAX_FORCE)
    err = R_p.T @ _rotvec(R_v @ R_p.T)
    torque = _clip_norm(R_p @ (g._rot_k * err + g._rot_d * (R_p.T @ w_frame - w_body)), g.MAX_TORQUE)
    A = np.vstack([np.hstack([np.eye(3)] * 3), np.hstack([_skew(t - p) for t in tips])])
    f = -A.T @ np.linalg.solve(A @ A.T, np.concatenate([force, torque]))
    return np.concatenate([force, torque]), f.reshape(3, 3), (origin, R_v)


def _states(n_steps=60, seed=0):
    """Physics states along a rollout with random actions (contacts, moving fingers)."""
    env = AllegroPenWritingEnv()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_steps):
        env.step(rng.uniform(-1, 1, env.action_space.shape) * 0.3)
        out.append((copy.deepcopy(env.grasp._prev), copy.copy(env.data)))
    return env, out


def test_scalar_grasp_equals_the_matrix_formulation():
    env, states = _states()
    g, m = env.grasp, env.model
    worst_wrench = worst_force = 0.0
    for prev, d in states:
        d = copy.copy(d)
        mujoco.mj_kinematics(m, d)  # the grasp reads positions of the current qpos, as before mj_step
        ref_prev = None if prev is None else (np.array(prev[0]), np.array(prev[1]).reshape(3, 3))
        wrench, tip_f, _ = reference_apply(g, ref_prev, d)
        g._prev = prev
        g.apply(d)
        worst_wrench = max(worst_wrench, np.abs(d.xfrc_applied[g.pen_body] - wrench).max() / max(1.0, np.abs(wrench).max()))
        # the reaction on the fingers, rebuilt from the reference tip forces
        expect = np.zeros(m.nv)
        for i in range(3):
            mujoco.mj_applyFT(m, d, tip_f[i], np.zeros(3), d.site_xpos[g.tip_sites[i]].copy(), g.tip_bodies[i], expect)
        worst_force = max(worst_force, np.abs(d.qfrc_applied - expect).max() / max(1.0, np.abs(expect).max()))
    assert worst_wrench < 1e-12 and worst_force < 1e-9, (worst_wrench, worst_force)


def test_tip_forces_are_the_minimum_norm_solution():
    # independent truth: numpy's least-squares minimum-norm solution of A f = -[F; M]
    rng = np.random.default_rng(3)
    for _ in range(50):
        r = rng.normal(scale=0.03, size=(3, 3))
        F, M = rng.normal(size=3) * 5, rng.normal(size=3) * 0.1
        A = np.vstack([np.hstack([np.eye(3)] * 3), np.hstack([_skew(v) for v in r])])
        expect = np.linalg.lstsq(A, -np.concatenate([F, M]), rcond=None)[0].reshape(3, 3)
        got = np.array(_tip_forces(tuple(map(tuple, r)), tuple(F), tuple(M)))
        np.testing.assert_allclose(got, expect, atol=1e-9 * max(1.0, np.abs(expect).max()))
        np.testing.assert_allclose(got.sum(axis=0), -F, atol=1e-9)
        np.testing.assert_allclose(np.cross(r, got).sum(axis=0), -M, atol=1e-9)


def test_collinear_tips_without_a_previous_frame_are_a_clear_error():
    env = AllegroPenWritingEnv()
    env.reset(seed=0)
    d = copy.copy(env.data)
    d.site_xpos[env.grasp.tip_sites] = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0]])
    env.grasp.reset()
    with pytest.raises(ValueError, match="collinear"):
        env.grasp.apply(d)
