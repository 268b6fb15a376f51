"""Tests of ImpedancePolicy and the local-frame stiffness transfer (eq. 3.1, 3.5, 3.7, Fig. 3.16)."""

import numpy as np
import pytest

from iocgym.agents.impedance_policy import (
    ConstantImpedancePolicy,
    ImpedancePolicy,
    from_local,
    stiffness_from_gains,
    tangent_frames,
    to_local,
)
from iocgym.agents.registry import make
from iocgym.agents.structured_cost_ioc import GaussianTrajectoryModel


def _circle(T=101, r=0.05):
    a = np.linspace(0, 1.5 * np.pi, T)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1), a


def test_tangent_frames_of_a_circle():
    ref, a = _circle()
    F = tangent_frames(ref)
    assert np.allclose(F[5:-5, :, 0], np.stack([-np.sin(a), np.cos(a)], 1)[5:-5], atol=1e-3)
    # normal = tangent turned +90 deg: points to the centre of a counter-clockwise circle
    assert np.allclose(F[5:-5, :, 1], -ref[5:-5] / 0.05, atol=1e-3)


def test_local_roundtrip_and_transfer_keeps_local_stiffness():
    ref, _ = _circle()
    rng = np.random.default_rng(0)
    local = np.zeros((len(ref), 2, 2))
    local[:, 0, 0] = rng.uniform(100, 1000, len(ref))
    local[:, 1, 1] = rng.uniform(100, 1000, len(ref))
    K = from_local(ref, local)
    assert np.allclose(to_local(ref, K), local)
    pol = ImpedancePolicy(ref, K)
    line = np.stack([np.linspace(0, 0.1, len(ref)), np.zeros(len(ref))], 1)
    moved = pol.transfer(line)
    # along a line in +x the tangent is x, the normal y: K' = diag(local tangent, local normal)
    assert np.allclose(moved.stiffness_[:, 0, 0], local[:, 0, 0])
    assert np.allclose(moved.stiffness_[:, 1, 1], local[:, 1, 1])
    assert np.allclose(moved.radial_stiffness(), local[:, 1, 1])


def test_stiffness_from_gains_scale_and_clip():
    g = np.zeros((10, 2, 2))
    g[:, 0, 0] = np.arange(1, 11)
    g[:, 1, 1] = 0.01
    K = stiffness_from_gains(g, k_min=100, k_max=2000, quantile=1.0)
    assert np.isclose(K[-1, 0, 0], 2000) and np.isclose(K[4, 0, 0], 1000)
    assert np.allclose(K[:, 1, 1], 100)  # clipped to k_min
    with pytest.raises(ValueError):
        stiffness_from_gains(g, k_min=0)


def test_command_interpolates_and_act_encodes():
    ref = np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 0.0]])
    K = np.stack([np.eye(2) * k for k in (100.0, 300.0, 500.0)])
    calls = []
    pol = ImpedancePolicy(ref, K, encoder=lambda x, k, f, kn: calls.append((x, k, f, kn)) or np.zeros(7), phase_index=0)
    x, k = pol.command(0.25)
    assert np.allclose(x, [0.5, 1.0]) and np.allclose(k, 200 * np.eye(2))
    pol.act(np.array([0.75]))
    assert np.allclose(calls[0][0], [1.5, 1.0]) and calls[0][2] == 3.0
    with pytest.raises(ValueError, match="encoder"):
        ImpedancePolicy(ref, K).act(np.zeros(22))
    last = ImpedancePolicy(ref, K, encoder=lambda x, k, f, kn: calls.append((x, k, f, kn)) or np.zeros(7), phase_index=-1)
    last.act(np.array([9.0, 0.75]))  # a negative index counts from the end of the observation
    assert np.allclose(calls[-1][0], [1.5, 1.0])
    with pytest.raises(ValueError, match="phase_index must be an integer"):
        ImpedancePolicy(ref, K, phase_index=1.5).fit()


def test_learned_stiffness_is_low_where_demos_vary():
    """Gaussian fit (3.3): precision = inverse covariance -> eq. 3.5 -> compliant where demos vary."""
    rng = np.random.default_rng(0)
    T = 60
    t = np.linspace(0, 1, T)
    mean = np.stack([t, np.zeros(T)], 1)
    spread = np.where(t < 0.5, 0.02, 0.002)  # vary in the first half, agree in the second
    X = mean + rng.normal(size=(7, T, 2)) * spread[None, :, None]
    model = GaussianTrajectoryModel().fit(X)
    pol = ImpedancePolicy.from_cost_model(model, dt=0.01, k_min=50, k_max=2000)
    rad = pol.radial_stiffness()
    assert rad[int(0.75 * T)] > 5 * rad[int(0.25 * T)]
    assert rad.min() >= 50 - 1e-9 and rad.max() <= 2000 + 1e-9


def test_constant_and_registry():
    ref, _ = _circle(11)
    pol = ConstantImpedancePolicy(ref, 250.0).fit()
    assert np.allclose(pol.stiffness_, 250 * np.eye(2))
    low = make("constant-low", reference=ref)
    high = make("constant-high", reference=ref)
    assert low.stiffness == 150 and high.stiffness == 2000
    learned = make("impedance-learned", reference=ref, stiffness=pol.stiffness_)
    assert isinstance(learned, ImpedancePolicy)


def test_bad_schedules():
    # refused by fit (or the first command / act), not by the constructor (scikit-learn convention)
    ref, _ = _circle(11)
    with pytest.raises(ValueError, match="shape"):
        ImpedancePolicy(ref, np.zeros((5, 2, 2))).fit()
    with pytest.raises(ValueError, match="finite"):
        ImpedancePolicy(ref * np.nan, np.zeros((11, 2, 2))).command(0.5)
    bad = np.zeros((11, 2, 2))
    bad[:, 0, 0] = -1
    with pytest.raises(ValueError, match="semi-definite"):
        ImpedancePolicy(ref, bad).fit()
    with pytest.raises(ValueError, match="normal_force must be a finite number >= 0"):
        ImpedancePolicy(ref, np.zeros((11, 2, 2)), normal_force=-1.0).fit()
    with pytest.raises(ValueError, match="stiffness must be finite and >= 0 N/m"):
        ConstantImpedancePolicy(ref, -5.0).fit()


def _frenet_stiffness(a, k_t, k_n):
    """k_t t t^T + k_n n n^T on the counter-clockwise circle: t = (-sin a, cos a), n = t turned +90 deg = -(cos a, sin a)."""
    t = np.stack([-np.sin(a), np.cos(a)], axis=1)
    n = -np.stack([np.cos(a), np.sin(a)], axis=1)
    return (k_t[:, None, None] * t[:, :, None] * t[:, None, :] + k_n[:, None, None] * n[:, :, None] * n[:, None, :])


def test_from_local_on_a_circle_is_the_analytic_tangent_normal_stiffness():
    """Eq. 3.7: from_local(ref, diag(k_t, k_n)) = k_t t t^T + k_n n n^T and to_local inverts it
    (interior samples, where the central difference is exactly tangent to the circle)."""
    ref, a = _circle()
    k_t, k_n = np.linspace(100.0, 400.0, len(a)), np.linspace(900.0, 200.0, len(a))
    local = np.stack([np.diag([kt, kn]) for kt, kn in zip(k_t, k_n)])
    world = _frenet_stiffness(a, k_t, k_n)
    np.testing.assert_allclose(from_local(ref, local)[1:-1], world[1:-1], atol=1e-9)
    np.testing.assert_allclose(to_local(ref, world)[1:-1], local[1:-1], atol=1e-9)


def test_radial_and_tangential_stiffness_of_an_analytic_circle_schedule():
    """3.6.3: n^T K n and t^T K t of K = k_t t t^T + k_n n n^T are k_n and k_t."""
    ref, a = _circle()
    k_t, k_n = np.full(len(a), 150.0), 600.0 + 300.0 * np.sin(a)
    pol = ImpedancePolicy(ref, _frenet_stiffness(a, k_t, k_n)).fit()
    np.testing.assert_allclose(pol.radial_stiffness()[1:-1], k_n[1:-1], rtol=1e-12)
    np.testing.assert_allclose(pol.tangential_stiffness()[1:-1], k_t[1:-1], rtol=1e-12)


def test_transfer_from_a_circle_onto_a_vertical_line_is_diag_kn_kt():
    """Fig. 3.16: along a +y line t = (0, 1), n = (-1, 0), so the local diag(k_t, k_n) becomes diag(k_n, k_t)."""
    ref, a = _circle()
    k_t, k_n = np.linspace(100.0, 400.0, len(a)), np.linspace(900.0, 200.0, len(a))
    pol = ImpedancePolicy(ref, _frenet_stiffness(a, k_t, k_n)).fit()
    line = np.stack([np.full(len(a), 0.3), np.linspace(0.0, 0.2, len(a))], axis=1)
    K = pol.transfer(line).stiffness_
    expected = np.stack([np.diag([kn, kt]) for kt, kn in zip(k_t, k_n)])
    np.testing.assert_allclose(K[1:-1], expected[1:-1], atol=1e-9)
