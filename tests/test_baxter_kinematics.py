"""iocgym.core.baxter_kinematics: the damped-least-squares IK's posture term and its input checks."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.core.baxter_kinematics import dls_ik, tool_pose_jacobian

Q0 = np.array([0.0, -0.5, 0.0, 1.2, 0.0, 0.8, 0.0])


def _targets():
    p, z, _ = tool_pose_jacobian(Q0, "left", 0.1)
    return p + np.array([[0.02, -0.01, 0.01], [0.0, 0.03, -0.02]]), z


def test_the_posture_pull_stays_in_the_null_space_of_the_task():
    """With a damped projector of the 6-row Jacobian the pull leaked into the tool point (~3e-5 m)."""
    targets, z = _targets()
    q_free, err_free = dls_ik(targets, z, Q0, "left", 0.1, iters=300)
    q_pull, err_pull = dls_ik(targets, z, Q0, "left", 0.1, iters=300, posture_gain=0.2)
    assert np.all(err_free < 1e-9) and np.all(err_pull < 1e-9)
    _, z_pull, _ = tool_pose_jacobian(q_pull, "left", 0.1)
    np.testing.assert_allclose(z_pull, np.broadcast_to(z, z_pull.shape), atol=1e-8)  # pen direction kept
    assert np.all(np.linalg.norm(q_pull - Q0, axis=-1) < np.linalg.norm(q_free - Q0, axis=-1))


@pytest.mark.parametrize("kwargs, match", [
    ({"iters": -1}, "iters must be an integer >= 0"),
    ({"damping": -1.0}, "damping must be a finite number >= 0"),
    ({"posture_gain": float("nan")}, "posture_gain must be a finite number"),
    ({"tool_offset": float("nan")}, "tool_offset must be a finite number"),
])
def test_impossible_settings_are_named(kwargs, match):
    targets, z = _targets()
    with pytest.raises(ValueError, match=match):
        dls_ik(targets, z, Q0, "left", **{"tool_offset": 0.1, **kwargs})


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: the URDF joint chain of robots.md 3.1-3.2 (xyz / rpy per joint, typed in here;
# the DH table is meant to reproduce it exactly) and central finite differences of the kinematics.
from iocgym.core.baxter_kinematics import JOINT_RANGE, dh_forward_kinematics  # noqa: E402

_URDF_CHAIN = [  # joint origin in the parent frame: xyz, rpy (robots.md 3.2)
    ((0.055695, 0.0, 0.011038), (0.0, 0.0, 0.0)),
    ((0.069, 0.0, 0.27035), (-np.pi / 2, 0.0, 0.0)),
    ((0.102, 0.0, 0.0), (np.pi / 2, 0.0, np.pi / 2)),
    ((0.069, 0.0, 0.26242), (-np.pi / 2, -np.pi / 2, 0.0)),
    ((0.10359, 0.0, 0.0), (np.pi / 2, 0.0, np.pi / 2)),
    ((0.01, 0.0, 0.2707), (-np.pi / 2, -np.pi / 2, 0.0)),
    ((0.115975, 0.0, 0.0), (np.pi / 2, 0.0, np.pi / 2)),
]
_MOUNT = {"left": ((0.024645, 0.219645, 0.118588), np.pi / 4), "right": ((0.024645, -0.219645, 0.118588), -np.pi / 4)}


def _T(xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)):
    r, p, y = rpy
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rz @ Ry @ Rx, xyz
    return T


def _urdf_hand(q, side):
    xyz, yaw = _MOUNT[side]
    T = _T(xyz, (0.0, 0.0, yaw))
    for (o, rpy), qi in zip(_URDF_CHAIN, q):
        T = T @ _T(o, rpy) @ _T(rpy=(0.0, 0.0, qi))
    return T @ _T((0.0, 0.0, 0.11355))


@pytest.mark.parametrize("side", ["left", "right"])
def test_dh_forward_kinematics_equals_the_urdf_chain(side):
    rng = np.random.default_rng(4)
    for q in [np.zeros(7), *rng.uniform(JOINT_RANGE[:, 0], JOINT_RANGE[:, 1], size=(20, 7))]:
        np.testing.assert_allclose(dh_forward_kinematics(q, side), _urdf_hand(q, side), atol=1e-9)
    # robots.md 3.2: at zero the right hand origin is at (0.797, -0.992, 0.321); the left mirrors it
    y = 0.992 if side == "left" else -0.992
    np.testing.assert_allclose(dh_forward_kinematics(np.zeros(7), side)[:3, 3], [0.797, y, 0.321], atol=1e-3)
    # a tool offset moves the point along hand z
    q = rng.uniform(JOINT_RANGE[:, 0], JOINT_RANGE[:, 1])
    T = _urdf_hand(q, side)
    np.testing.assert_allclose(dh_forward_kinematics(q, side, tool_offset=0.12)[:3, 3], T[:3, 3] + 0.12 * T[:3, 2], atol=1e-9)


@pytest.mark.parametrize("side", ["left", "right"])
def test_tool_jacobian_equals_finite_differences(side):
    """J_v = dp/dq and J_w = vee(dR/dq R^T) by central differences; z = the hand's z axis."""
    rng = np.random.default_rng(5)
    h = 1e-6
    for q in rng.uniform(JOINT_RANGE[:, 0] + 0.01, JOINT_RANGE[:, 1] - 0.01, size=(5, 7)):
        p, z, J = tool_pose_jacobian(q, side, 0.1)
        T = dh_forward_kinematics(q, side, tool_offset=0.1)
        np.testing.assert_allclose(p, T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(z, T[:3, 2], atol=1e-12)
        for i in range(7):
            e = np.zeros(7)
            e[i] = h
            Tp, Tm = dh_forward_kinematics(q + e, side, 0.1), dh_forward_kinematics(q - e, side, 0.1)
            np.testing.assert_allclose(J[:3, i], (Tp[:3, 3] - Tm[:3, 3]) / (2 * h), atol=1e-7)
            W = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ T[:3, :3].T
            np.testing.assert_allclose(J[3:, i], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-7)
