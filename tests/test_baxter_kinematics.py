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
