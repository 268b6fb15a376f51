"""The pendulum model's explicit-Euler branch (coverage audit: only the default semi-implicit one
was checked): its Jacobian equals central finite differences of its own passive dynamics, a step
is control-affine in ``B``, and ``implied_control`` recovers the torque that made a transition."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.core.pendulum import PendulumModel


@pytest.mark.parametrize("integrator", ["euler", "semi-implicit"])
def test_jacobian_affinity_and_implied_control(integrator):
    model = PendulumModel(dt=0.02, max_speed=None, integrator=integrator)
    rng = np.random.default_rng(3)
    X = np.stack([rng.uniform(0.5, 5.5, 40), rng.uniform(-4.0, 4.0, 40)], axis=1)
    U = rng.uniform(-4.0, 4.0, (40, 1))
    h = 1e-6
    J = model.passive_jacobian(X)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (model.passive(X + e) - model.passive(X - e)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], fd, atol=1e-7)
    nxt = model.step(X, U)
    np.testing.assert_allclose(nxt, model.passive(X) + U @ model.B.T, atol=1e-12)
    np.testing.assert_allclose(model.implied_control(X, nxt), U, atol=1e-9)
    if integrator == "euler":  # the angle moves with the old velocity: a torque acts one step later
        np.testing.assert_array_equal(model.B, [[0.0], [0.02 / 0.25]])
        np.testing.assert_allclose(nxt[:, 0], np.mod(X[:, 0] + 0.02 * X[:, 1], 2 * np.pi), atol=1e-12)
