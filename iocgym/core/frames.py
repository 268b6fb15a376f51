"""Task frames: the task-parameterized state and Gaussian products across frames (thesis 2.3.3).

A task frame m is a rigid pose ``(R_m, b_m)`` (orientation, origin) of a landmark in the world
(inertial) frame, stored as a homogeneous ``(4, 4)`` matrix ``[[R_m, b_m], [0, 1]]`` (e.g. the
pose of an AR tag, Fig. 4.20-4.21).

* :func:`to_frames` / :func:`task_parameterized_state` - eq. 2.23: a world point ``x^w`` seen
  from every frame, ``x^m = R_m^T (x^w - b_m)``, stacked (plus, optionally, the phase). The
  thesis writes ``T^T x^w - b``; the form used here is the exact inverse of
  ``x^w = R_m x^m + b_m``, which is what eq. 2.25 inverts.
* :func:`frame_affine` - the affine map ``(A_m, b_m)`` of a local block ``[lead dims, position]``
  to the world: ``A_m = blockdiag(I, R_m)``, ``b_m = [0, b_m]`` (lead dims such as the phase are
  shared by all frames and not rotated).
* :func:`transform_gaussians` - eq. 2.25: local Gaussians ``N(mu^m, Sigma^m)`` mapped to the
  world, ``mu^wm = A_m mu^m + b_m``, ``Sigma^wm = A_m Sigma^m A_m^T``.
* :func:`gaussian_product` - eq. 2.26: the product of the M world Gaussians (the fusion of the
  frames' estimates), ``Sigma^w = (sum_m Sigma^wm^-1)^-1``, ``mu^w = Sigma^w sum_m Sigma^wm^-1 mu^wm``.
  Under the block-diagonal covariance of eq. 2.24 the joint density of the augmented state
  factorizes over frames, which is why the product is the world density (eq. 2.25).

Everything is vectorized over leading batch dimensions; no gymnasium, no torch.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "pose_matrix",
    "yaw_frames",
    "to_frames",
    "from_frames",
    "task_parameterized_state",
    "frame_affine",
    "transform_gaussians",
    "gaussian_product",
]


def _finite(name: str, value: np.ndarray) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = _finite("frames", frames)
    if frames.ndim < 3 or frames.shape[-2:] != (4, 4):
        raise ValueError(f"frames must have shape (..., M, 4, 4), got {frames.shape}")
    R = frames[..., :3, :3]
    err = np.abs(np.einsum("...ji,...jk->...ik", R, R) - np.eye(3)).max() if R.size else 0.0
    if err > 1e-6:
        raise ValueError(f"frame rotations must be orthonormal (max |R^T R - I| = {err:.2e})")
    if R.size and np.any(np.linalg.det(R) < 0):
        raise ValueError("frame rotations must be proper (det R = +1): a reflection is no pose")
    return frames


def pose_matrix(position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Homogeneous poses ``(..., 4, 4)`` from positions ``(..., 3)`` and rotations ``(..., 3, 3)``."""
    position = _finite("position", position)
    rotation = _finite("rotation", rotation)
    if position.shape[-1] != 3 or rotation.shape[-2:] != (3, 3) or position.shape[:-1] != rotation.shape[:-2]:
        raise ValueError(f"position (..., 3) and rotation (..., 3, 3) must agree, got {position.shape}, {rotation.shape}")
    T = np.zeros(position.shape[:-1] + (4, 4))
    T[..., :3, :3] = rotation
    T[..., :3, 3] = position
    T[..., 3, 3] = 1.0
    return T


def yaw_frames(position: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Poses ``(..., 4, 4)`` of landmarks lying flat (z up) at ``position`` turned by ``yaw`` about z."""
    yaw = _finite("yaw", yaw)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return pose_matrix(position, R)


def to_frames(x_world: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Eq. 2.23 per frame: ``x^m = R_m^T (x^w - b_m)``.

    Args:
        x_world: ``(..., 3)`` world points.
        frames: ``(M, 4, 4)`` (one configuration for all points) or ``(B, M, 4, 4)`` with
            ``x_world`` of shape ``(B, ..., 3)`` (one configuration per leading index).

    Returns:
        ``(..., M, 3)`` local coordinates.
    """
    x = _finite("x_world", x_world)
    frames = _check_frames(frames)
    if x.shape[-1] != 3:
        raise ValueError(f"x_world must end in 3 coordinates, got shape {x.shape}")
    R, b = frames[..., :3, :3], frames[..., :3, 3]
    if frames.ndim == 3:
        return np.einsum("mji,...mj->...mi", R, x[..., None, :] - b)
    if frames.ndim == 4:
        if x.shape[0] != frames.shape[0]:
            raise ValueError(f"x_world has {x.shape[0]} configurations but frames has {frames.shape[0]}")
        extra = x.ndim - 2  # dims between the batch and the coordinate axis
        Rb = R.reshape((R.shape[0],) + (1,) * extra + R.shape[1:])
        bb = b.reshape((b.shape[0],) + (1,) * extra + b.shape[1:])
        return np.einsum("...mji,...mj->...mi", Rb, x[..., None, :] - bb)
    raise ValueError(f"frames must have shape (M, 4, 4) or (B, M, 4, 4), got {frames.shape}")


def from_frames(x_local: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_frames` for one configuration: ``(..., M, 3)`` -> ``(..., M, 3)`` world."""
    x = _finite("x_local", x_local)
    frames = _check_frames(frames)
    if frames.ndim != 3 or x.shape[-2:] != (frames.shape[0], 3):
        raise ValueError(f"x_local must end in ({frames.shape[0]}, 3) for frames {frames.shape}, got {x.shape}")
    return np.einsum("mij,...mj->...mi", frames[:, :3, :3], x) + frames[:, :3, 3]


def task_parameterized_state(positions: np.ndarray, frames: np.ndarray, phase: np.ndarray | None = None) -> np.ndarray:
    """The task-parameterized state of eq. 2.23 (Fig. 4.21): positions seen from every frame.

    Args:
        positions: ``(N, T, 3)`` world trajectories (or ``(T, 3)`` for one).
        frames: ``(N, M, 4, 4)`` task frames per trajectory (or ``(M, 4, 4)``).
        phase: optional ``(T,)`` phase/time index appended as the last coordinate.

    Returns:
        ``(N, T, 3 M [+ 1])``: ``[x^1, ..., x^M, phase]`` (frame-major blocks of 3).
    """
    positions = _finite("positions", positions)
    single = positions.ndim == 2
    if single:
        positions = positions[None]
        frames = np.asarray(frames)[None] if np.asarray(frames).ndim == 3 else frames
    if positions.ndim != 3 or positions.shape[-1] != 3:
        raise ValueError(f"positions must have shape (N, T, 3) or (T, 3), got {positions.shape}")
    frames = _check_frames(frames)
    if frames.ndim != 4 or frames.shape[0] != positions.shape[0]:
        raise ValueError(f"frames must have shape ({positions.shape[0]}, M, 4, 4), got {frames.shape}")
    local = to_frames(positions, frames)  # (N, T, M, 3)
    n, t, m, _ = local.shape
    out = local.reshape(n, t, 3 * m)
    if phase is not None:
        phase = _finite("phase", phase)
        if phase.shape != (t,):
            raise ValueError(f"phase must have shape ({t},), got {phase.shape}")
        out = np.concatenate([out, np.broadcast_to(phase[None, :, None], (n, t, 1))], axis=-1)
    return out[0] if single else out


def frame_affine(frames: np.ndarray, n_lead: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` of shapes ``(..., M, D, D)``, ``(..., M, D)`` with ``D = n_lead + 3``.

    ``A_m = blockdiag(I_{n_lead}, R_m)`` and ``b_m = [0, ..., 0, b_m]``: the lead dimensions (e.g.
    the phase of a TP-GMM) are the same in every frame.
    """
    if int(n_lead) != n_lead or n_lead < 0:
        raise ValueError(f"n_lead must be a non-negative integer, got {n_lead}")
    frames = _check_frames(frames)
    d = n_lead + 3
    A = np.zeros(frames.shape[:-2] + (d, d))
    A[..., range(n_lead), range(n_lead)] = 1.0
    A[..., n_lead:, n_lead:] = frames[..., :3, :3]
    b = np.zeros(frames.shape[:-2] + (d,))
    b[..., n_lead:] = frames[..., :3, 3]
    return A, b


def transform_gaussians(means: np.ndarray, covs: np.ndarray, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2.25: ``mu^wm = A_m mu^m + b_m``, ``Sigma^wm = A_m Sigma^m A_m^T``.

    Args:
        means: ``(..., M, D)`` local means; covs: ``(..., M, D, D)`` local covariances.
        A, b: ``(M, D, D)``, ``(M, D)`` from :func:`frame_affine` (broadcast over ``...``).
    """
    means, covs, A, b = (_finite(n, v) for n, v in (("means", means), ("covs", covs), ("A", A), ("b", b)))
    if covs.shape != means.shape + means.shape[-1:] or A.shape[-2:] != covs.shape[-2:] or b.shape[-1] != means.shape[-1]:
        raise ValueError(f"inconsistent shapes: means {means.shape}, covs {covs.shape}, A {A.shape}, b {b.shape}")
    mu = np.einsum("...ij,...j->...i", A, means) + b
    cov = np.einsum("...ij,...jk,...lk->...il", A, covs, A)
    return mu, cov


def gaussian_product(means: np.ndarray, covs: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2.26: the (unnormalized) product of Gaussians over the frame axis.

    Args:
        means: ``(..., M, D)``; covs: ``(..., M, D, D)`` symmetric positive definite.
        axis: kept for clarity: the frame axis is the one just before D (only -1 is allowed).

    Returns:
        ``(mean (..., D), cov (..., D, D))`` with ``cov = (sum_m Sigma_m^-1)^-1`` and
        ``mean = cov sum_m Sigma_m^-1 mu_m``.
    """
    if axis != -1:
        raise ValueError("the frame axis must be the one before the state axis (axis=-1)")
    means = _finite("means", means)
    covs = _finite("covs", covs)
    if means.ndim < 2 or covs.shape != means.shape + means.shape[-1:]:
        raise ValueError(f"means (..., M, D) and covs (..., M, D, D) must agree, got {means.shape}, {covs.shape}")
    scale = max(1.0, float(np.abs(covs).max(initial=0.0)))
    if np.abs(covs - np.swapaxes(covs, -1, -2)).max(initial=0.0) > 1e-8 * scale:
        raise ValueError("covariances must be symmetric")
    try:
        np.linalg.cholesky(covs)  # a negative-definite one inverts too, and gave a negative product
        prec = np.linalg.inv(covs)
        cov = np.linalg.inv(prec.sum(axis=-3))
    except np.linalg.LinAlgError as exc:
        raise ValueError("covariances must be positive definite") from exc
    mean = np.einsum("...ij,...j->...i", cov, np.einsum("...mij,...mj->...i", prec, means))
    cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
    return mean, cov
