"""Pure-numpy kinematics of one Rethink Baxter arm (robots.md 3.1-3.3), vectorized over any batch.

This is the ``kappa(q)`` that the letter -> joint-motion generator of 5.6.1 (iLQR, Li & Todorov
2004) and the image-to-motion agents of chapter 5 need without a simulator:

* :func:`dh_forward_kinematics` - the standard-DH forward kinematics of robots.md 3.3
  (``T_i = Rz(theta_i + off_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``), preceded by ``base -> mount``
  (yaw +-pi/4) and ``mount -> S0`` (a translation); frame 7 is the ``hand`` frame and
  ``tool_offset`` moves the point along hand z (the 0.12 m pen of robots.md 5.1);
* :func:`tool_pose_jacobian` - the tool position, tool z axis and the geometric Jacobian
  ``J = [J_v; J_w]`` (``J_v,i = z_{i-1} x (p - p_{i-1})``, ``J_w,i = z_{i-1}``) in one pass;
* :func:`dls_ik` - damped-least-squares inverse kinematics of a tool point with a prescribed
  tool axis (rotation about the pen free), batched: every target of a trajectory is solved in
  parallel from one seed posture, joint limits enforced.

``iocgym.envs.baxter_model`` re-exports these names (its MJCF chain is tested against them).
"""

from __future__ import annotations

import numpy as np

from iocgym.core.checks import finite_float, integer

__all__ = [
    "ARM_JOINTS", "JOINT_RANGE", "TORQUE_LIMIT", "VELOCITY_LIMIT", "MOUNT_POS", "MOUNT_YAW", "S0_OFFSET",
    "DH_A", "DH_ALPHA", "DH_D", "DH_OFFSET", "dh_forward_kinematics", "tool_pose_jacobian", "dls_ik",
]

ARM_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
"""Joint suffixes of one arm, base to tip (joint names are ``{side}_{suffix}``)."""

JOINT_RANGE = np.array(
    [
        [-1.70168, 1.70168],
        [-2.147, 1.047],
        [-3.05418, 3.05418],
        [-0.05, 2.618],
        [-3.059, 3.059],
        [-1.5708, 2.094],
        [-3.059, 3.059],
    ]
)
"""Joint ranges (rad), robots.md 3.2."""

TORQUE_LIMIT = np.array([50.0, 100.0, 50.0, 50.0, 15.0, 15.0, 15.0])
"""Joint torque limits (N m), the "new" URDF of robots.md 3.2."""

VELOCITY_LIMIT = np.array([1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0])
"""Joint speed limits (rad/s), the "new" URDF of robots.md 3.2 (not enforced by the model)."""

MOUNT_POS = {"left": (0.024645, 0.219645, 0.118588), "right": (0.024645, -0.219645, 0.118588)}
MOUNT_YAW = {"left": np.pi / 4, "right": -np.pi / 4}
S0_OFFSET = (0.055695, 0.0, 0.011038)

DH_A = np.array([0.069, 0.0, 0.069, 0.0, 0.010, 0.0, 0.0])
DH_ALPHA = np.array([-1, 1, -1, 1, -1, 1, 0]) * (np.pi / 2)
DH_D = np.array([0.27035, 0.0, 0.36442, 0.0, 0.37429, 0.0, 0.229525])
DH_OFFSET = np.array([0.0, np.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0])
"""Standard DH table of robots.md 3.3 (frame 7 = ``hand``)."""


def _base_frame(side: str) -> np.ndarray:
    if side not in MOUNT_POS:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    yaw = MOUNT_YAW[side]
    base = np.eye(4)
    base[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    base[:3, 3] = MOUNT_POS[side]
    s0 = np.eye(4)
    s0[:3, 3] = S0_OFFSET
    return base @ s0


def _check_q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != 7:
        raise ValueError(f"q must have 7 joint angles in its last axis, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("q contains NaN or inf")
    return q


def _chain(q: np.ndarray, side: str, tool_offset: float) -> tuple[list[tuple[np.ndarray, ...]], list[np.ndarray]]:
    """Axes ``(x, y, z)`` and origins of frames 0..7, each a ``(3, n)`` array (component first).

    ``q`` is ``(n, 7)``. Frame 0 is the S0 frame; frame ``i`` follows joint ``i``. Written out
    column by column (``alpha_i`` is 0 or +-pi/2) on component-first arrays instead of generic
    batched 4x4 products: this is the hot loop of the generator.
    """
    n = q.shape[0]
    d = DH_D.copy()
    d[6] += tool_offset
    T0 = _base_frame(side)
    r0, r1, r2, p = (np.repeat(T0[:3, k:k + 1], n, axis=1) for k in range(4))
    axes, origins = [(r0, r1, r2)], [p]
    ca, sa = np.round(np.cos(DH_ALPHA)), np.round(np.sin(DH_ALPHA))
    th = (q + DH_OFFSET).T
    C, S = np.cos(th), np.sin(th)
    for i in range(7):
        ct, st = C[i], S[i]
        x = ct * r0 + st * r1
        y = ct * r1 - st * r0
        p = p + DH_A[i] * x + d[i] * r2 if DH_A[i] != 0 else p + d[i] * r2
        if ca[i] != 0:  # alpha = 0
            r0, r1 = x, y
        else:
            r0, r1, r2 = x, sa[i] * r2, -sa[i] * y
        axes.append((r0, r1, r2))
        origins.append(p)
    return axes, origins


def dh_forward_kinematics(q: np.ndarray, side: str = "left", tool_offset: float = 0.0) -> np.ndarray:
    """Homogeneous pose (4, 4) of the ``hand`` frame (+ ``tool_offset`` along its z) in ``base``.

    Standard DH of robots.md 3.3: ``T_i = Rz(theta_i + off_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``,
    preceded by ``base -> mount`` (yaw +-pi/4) and ``mount -> S0`` (translation). ``q`` may be
    ``(7,)`` or ``(..., 7)``; the result is then ``(4, 4)`` or ``(..., 4, 4)``.
    """
    q = _check_q(q)
    batch = q.shape[:-1]
    axes, origins = _chain(q.reshape(-1, 7), side, float(tool_offset))
    T = np.zeros((int(np.prod(batch, dtype=int)), 4, 4))
    for k, col in enumerate((*axes[-1], origins[-1])):
        T[:, :3, k] = col.T
    T[:, 3, 3] = 1.0
    return T.reshape(*batch, 4, 4)


def tool_pose_jacobian(q: np.ndarray, side: str = "left", tool_offset: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tool point ``p (..., 3)``, tool z axis ``z (..., 3)`` and geometric Jacobian ``J (..., 6, 7)``.

    ``J[..., :3, :]`` maps joint velocities to the tool point's linear velocity and
    ``J[..., 3:, :]`` to the angular velocity (joint ``i`` turns about ``z_{i-1}`` through
    ``p_{i-1}``, standard DH). The tool axis moves as ``dz/dt = w x z``.
    """
    q = _check_q(q)
    batch = q.shape[:-1]
    axes, origins = _chain(q.reshape(-1, 7), side, float(tool_offset))
    p = origins[-1]
    J = np.empty((6, 7, p.shape[1]))
    for i in range(7):
        z, d = axes[i][2], p - origins[i]
        J[0, i] = z[1] * d[2] - z[2] * d[1]
        J[1, i] = z[2] * d[0] - z[0] * d[2]
        J[2, i] = z[0] * d[1] - z[1] * d[0]
        J[3:, i] = z
    J = np.moveaxis(J, -1, 0).reshape(*batch, 6, 7)
    return p.T.reshape(*batch, 3), axes[-1][2].T.reshape(*batch, 3), J


def dls_ik(
    targets: np.ndarray,
    axis: np.ndarray,
    q0: np.ndarray,
    side: str = "left",
    tool_offset: float = 0.0,
    iters: int = 100,
    damping: float = 1e-4,
    tol: float = 1e-9,
    posture_gain: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Damped-least-squares IK: tool point at ``targets (..., 3)`` with tool z along ``axis (3,)``.

    The task is 5-D (position + pen direction; the rotation about the pen is not asked for).
    Each iteration solves ``dq = J^T (J J^T + damping I)^-1 e`` with the full 6-row geometric
    Jacobian ``J`` and the stacked error ``e = [p* - p, z x axis]`` (the rotation that turns
    ``z`` onto ``axis``; its component along ``z`` is 0, so this step also holds the rotation
    about the pen still and leaves the 7-DOF arm one redundant direction). ``posture_gain > 0``
    adds ``posture_gain (I - J_5^+ J_5)(q0 - q)``, with ``J_5`` the 5-D task's Jacobian (the
    angular rows projected off ``z``) and its exact pseudo-inverse: the pull towards ``q0``
    moves only in the task's 2-D null space (rotation about the pen included), so it does not
    disturb the tool point (a damped projector of the 6-row ``J`` did, by ~3e-5 m). All targets are
    solved in parallel from the seed ``q0 (7,)`` (or ``(..., 7)``). Joint limits are enforced by
    clipping.

    Returns ``(q (..., 7), error (...))`` with the final position error norm (m).
    """
    iters = integer("iters", iters, 0)
    damping, tol, posture_gain = (finite_float(n, v, 0.0) for n, v in (("damping", damping), ("tol", tol),
                                                                        ("posture_gain", posture_gain)))
    tool_offset = finite_float("tool_offset", tool_offset)
    targets = np.asarray(targets, dtype=float)
    if targets.shape[-1] != 3 or not np.all(np.isfinite(targets)):
        raise ValueError(f"targets must be finite with 3 coordinates in the last axis, got {targets.shape}")
    axis = np.asarray(axis, dtype=float)
    if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) == 0:
        raise ValueError(f"axis must be a non-zero 3-vector, got {axis!r}")
    axis = axis / np.linalg.norm(axis)
    batch = targets.shape[:-1]
    seed = np.broadcast_to(_check_q(q0), (*batch, 7))
    q = seed.copy()
    lo, hi = JOINT_RANGE[:, 0], JOINT_RANGE[:, 1]
    eye6 = np.eye(6)
    err_pos = np.full(batch, np.inf)
    for _ in range(int(iters)):
        p, z, J = tool_pose_jacobian(q, side, tool_offset)
        e = np.concatenate([targets - p, np.cross(z, axis)], axis=-1)
        err_pos = np.linalg.norm(targets - p, axis=-1)
        if np.all(err_pos < tol) and np.all(np.linalg.norm(e[..., 3:], axis=-1) < tol):
            break
        JJt = J @ np.swapaxes(J, -1, -2) + damping * eye6
        y = np.linalg.solve(JJt, e[..., None])
        dq = (np.swapaxes(J, -1, -2) @ y)[..., 0]
        if posture_gain > 0:
            Jw = J[..., 3:, :]
            J5 = np.concatenate([J[..., :3, :], Jw - z[..., :, None] * (z[..., None, :] @ Jw)], axis=-2)
            null = np.eye(7) - np.linalg.pinv(J5, rcond=1e-8) @ J5
            dq = dq + posture_gain * (null @ (seed - q)[..., None])[..., 0]
        q = np.clip(q + dq, lo, hi)
    p, _, _ = tool_pose_jacobian(q, side, tool_offset)
    return q, np.linalg.norm(targets - p, axis=-1)
