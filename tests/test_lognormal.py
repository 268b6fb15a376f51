"""Tests of iocgym.core.lognormal: eq. 4.12-4.14 against numerical integration, analytic Jacobians
against finite differences, and the RX0-style extraction on synthetic and real (UJI v1) strokes."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, quad
from threadpoolctl import threadpool_limits

from iocgym.core import lognormal as ln

P3 = np.array(
    [
        [1.0, 0.00, -1.6, 0.25, 0.3, 1.8],
        [0.8, 0.25, -1.4, 0.30, 2.5, 2.5],  # a straight component
        [1.2, 0.45, -1.5, 0.20, -2.0, -3.5],
    ]
)


def _fd(f, P, h=1e-6):
    th = P.ravel()
    cols = []
    for i in range(th.size):
        e = np.zeros_like(th)
        e[i] = h
        cols.append((f((th + e).reshape(P.shape)) - f((th - e).reshape(P.shape))) / (2 * h))
    return np.stack(cols, -1)


def test_speed_integrates_to_D_and_angle_is_path_fraction():
    """|v_j| has area D_j (quad), and phi_j moves in proportion to the path length travelled (eq. 4.14, sqrt(2) sigma)."""
    for D, t0, mu, sig, ts, te in P3:
        p = np.array([[D, t0, mu, sig, ts, te]])
        area, _ = quad(lambda x: ln.component_speeds(np.array([x]), p)[0, 0], t0, t0 + 50, limit=200, points=[t0 + np.exp(mu)])
        assert area == pytest.approx(D, rel=1e-6)
        t = np.linspace(t0 + 1e-4, t0 + 3 * np.exp(mu + 3 * sig), 20001)
        frac = cumulative_trapezoid(ln.component_speeds(t, p)[:, 0], t, initial=0.0) / D
        phi = ln.component_angles(t, p)[:, 0]
        np.testing.assert_allclose(phi, ts + (te - ts) * frac, atol=2e-4)
    # the erf argument without 1/sqrt(2) (the old code's bug) would be visibly different
    from scipy.stats import norm

    p = P3[:1]
    t = np.array([np.exp(p[0, 2] + p[0, 3])])  # ln(t - t0) one sigma above mu
    right = ln.component_angles(t, p)[0, 0]
    assert right == pytest.approx(p[0, 4] + (p[0, 5] - p[0, 4]) * norm.cdf(1.0), abs=1e-12)
    wrong = p[0, 4] + (p[0, 5] - p[0, 4]) / 2 * (1 + math.erf(1.0))
    assert abs(wrong - right) > 0.05


def test_position_is_integral_of_velocity():
    t = np.linspace(0.0, 1.6, 16001)
    x0 = np.array([0.1, -0.2])
    v = ln.velocity(t, P3)
    x = ln.position(t, P3, x0)
    np.testing.assert_allclose(x[0], x0, atol=1e-12)  # no component has started at t = 0
    xi = cumulative_trapezoid(v, t, axis=0, initial=0.0) + x[0]
    np.testing.assert_allclose(x, xi, atol=1e-5)
    # the total displacement of one arc: chord of length 2 D sin(dtheta / 2) / dtheta
    D, dth = P3[0, 0], P3[0, 5] - P3[0, 4]
    end = ln.position(np.array([100.0]), P3[:1])[0]
    assert np.linalg.norm(end) == pytest.approx(2 * D * np.sin(abs(dth) / 2) / abs(dth), rel=1e-9)


@pytest.mark.parametrize("straight", [False, True])
def test_jacobians_match_finite_differences(straight):
    P = P3.copy()
    if straight:
        P[0, 5] = P[0, 4] + 1e-9
    t = np.linspace(-0.05, 1.3, 60)
    Jv = ln.velocity_jacobian(t, P)
    Jv_fd = _fd(lambda p: ln.velocity(t, p), P)
    assert np.abs(Jv - Jv_fd).max() <= 1e-5 * max(1.0, np.abs(Jv_fd).max())
    Jx = ln.position_jacobian(t, P)
    Jx_fd = _fd(lambda p: ln.position(t, p), P)
    np.testing.assert_allclose(Jx, Jx_fd, atol=1e-7)


def test_snr_uses_log10():
    ref = np.ones((10, 2))
    assert ln.snr_db(ref, 0.9 * ref) == pytest.approx(20.0)
    assert ln.snr_db(ref, ref) == np.inf


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_extraction_recovers_known_parameters(seed):
    """Three well-separated components sampled at 100 Hz: parameters within the stated tolerances."""
    rng = np.random.default_rng(seed)
    P = np.array(
        [
            [rng.uniform(0.8, 1.5), 0.0, -1.6, rng.uniform(0.2, 0.35), rng.uniform(-np.pi, np.pi), 0.0],
            [rng.uniform(0.8, 1.5), 0.28, -1.5, rng.uniform(0.2, 0.35), 0.0, 0.0],
            [rng.uniform(0.8, 1.5), 0.55, -1.4, rng.uniform(0.2, 0.35), 0.0, 0.0],
        ]
    )
    for j in range(3):
        if j:
            P[j, 4] = P[j - 1, 5] + rng.choice([-1, 1]) * rng.uniform(1.5, 2.5)  # sharp direction changes
        P[j, 5] = P[j, 4] + rng.uniform(-1.0, 1.0)
    t = np.arange(0.0, 1.5, 0.01)
    x = ln.position(t, P, np.array([0.3, -0.1]))
    v = ln.velocity(t, P)  # exact velocity: the finite-difference error is not what is tested
    with threadpool_limits(1):
        fit = ln.extract(t, x, velocity_obs=v)
    assert fit.snr_db >= 40.0
    assert fit.n_components == 3
    Q = fit.params
    np.testing.assert_allclose(Q[:, 0], P[:, 0], rtol=0.03)  # D
    np.testing.assert_allclose(Q[:, 1], P[:, 1], atol=0.02)  # t0 (s)
    np.testing.assert_allclose(Q[:, 2], P[:, 2], atol=0.1)  # mu
    np.testing.assert_allclose(Q[:, 3], P[:, 3], atol=0.03)  # sigma
    dang = np.angle(np.exp(1j * (Q[:, 4:] - P[:, 4:])))
    assert np.abs(dang).max() < 0.05  # theta_s, theta_e (rad)
    np.testing.assert_allclose(fit.x0, [0.3, -0.1], atol=1e-2)


def test_extraction_adds_components_until_threshold():
    t = np.arange(0.0, 1.5, 0.01)
    x = ln.position(t, P3)
    with threadpool_limits(1):
        one = ln.extract(t, x, max_components=1)
        full = ln.extract(t, x, snr_threshold=35.0)
    assert one.n_components == 1 and one.snr_db < 25
    assert full.snr_db >= 35.0
    assert full.snr_position_db > 30.0


def test_bad_input_raises():
    with pytest.raises(ValueError, match="shape"):
        ln.velocity(np.linspace(0, 1, 5), np.ones((2, 5)))
    with pytest.raises(ValueError, match="sigma"):
        ln.velocity(np.linspace(0, 1, 5), np.array([[1, 0, 0, -0.1, 0, 0]]))
    with pytest.raises(ValueError, match="NaN"):
        ln.position(np.linspace(0, 1, 5), np.array([[np.nan, 0, 0, 0.1, 0, 0]]))
    with pytest.raises(ValueError, match="increasing"):
        ln.extract(np.zeros(5), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="not move"):
        ln.extract(np.arange(5.0), np.zeros((5, 2)))


UJI = Path(os.environ.get("IOCGYM_DATA", "/work/shared/datasets")) / "uji" / "v1"


@pytest.mark.skipif(not UJI.is_dir(), reason="UJI v1 not available")
def test_uji_v1_strokes_reach_25db(monkeypatch):
    """>= 80% of a seeded subset of real UJI v1 strokes reach 25 dB (all strokes: the benchmark)."""
    from iocgym.agents.lognormal_handwriting import prepare_character
    from iocgym.datasets import load_uji

    chars = load_uji(1, root=UJI)
    strokes = [(i, j) for i, c in enumerate(chars) for j in range(c.n_strokes)]
    pick = np.random.default_rng(0).choice(len(strokes), 40, replace=False)
    snr = []
    with threadpool_limits(1):
        for k in pick:
            i, j = strokes[k]
            ps, ts = prepare_character([chars[i].strokes[j]])
            if len(ps[0]) < 3:
                continue
            snr.append(ln.extract(ts[0], ps[0]).snr_db)
    assert np.mean(np.array(snr) >= 25.0) >= 0.8


@pytest.mark.parametrize("D", [0.0, -1.0])
def test_a_component_without_positive_path_length_is_refused(D):
    from iocgym.core.lognormal import check_params

    with pytest.raises(ValueError, match="D .* must be > 0"):
        check_params([D, 0.0, -1.5, 0.3, 0.0, 1.0])


def test_lognormal_pdf_refuses_a_non_positive_sigma():
    from iocgym.core.lognormal import lognormal_pdf

    with pytest.raises(ValueError, match="sigma must be finite and > 0"):
        lognormal_pdf(np.linspace(0, 1, 5), 0.0, -1.5, -0.3)


@pytest.mark.parametrize("kwargs, match", [
    ({"snr_threshold": float("nan")}, "snr_threshold must be a finite number"),
    ({"weight_position": -1.0}, "weight_position must be a finite number >= 0"),
    ({"max_components": 2.5}, "max_components must be an integer >= 1"),
    ({"velocity_obs": np.full((50, 2), np.nan)}, "velocity_obs must be a finite array"),
])
def test_extract_names_impossible_settings(kwargs, match):
    from iocgym.core.lognormal import extract

    t = np.linspace(0.0, 1.0, 50)
    xy = np.column_stack([t, t**2])
    with pytest.raises(ValueError, match=match):
        extract(t, xy, **kwargs)


@pytest.mark.parametrize("t0, mu, sigma", [(0.0, -1.5, 0.3), (0.2, -0.4, 1.0), (-0.1, 0.5, 2.0)])
def test_lognormal_pdf_is_scipys_shifted_lognormal(t0, mu, sigma):
    """Eq. 4.13 with D = 1 is scipy.stats.lognorm(s=sigma, loc=t0, scale=e^mu), zero for t <= t0."""
    from scipy.stats import lognorm

    t = np.concatenate([np.linspace(t0 - 1.0, t0, 5), np.linspace(t0 + 1e-3, t0 + 5.0, 300)])
    np.testing.assert_allclose(ln.lognormal_pdf(t, t0, mu, sigma), lognorm(s=sigma, loc=t0, scale=np.exp(mu)).pdf(t),
                               rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("sigma", [0.5, 1.0, 2.0])
def test_init_component_recovers_an_exact_single_lognormal(sigma):
    """Characteristic points of one sampled lognormal (peak at t0 + 0.3, dt = 0.5 ms) give D and sigma
    within 2 % and t0, mu within 0.02 of the generating values (the xzero closed forms)."""
    tau_p = 0.3
    true = np.array([1.5, 0.05, np.log(tau_p) + sigma**2, sigma, 0.3, 1.0])
    t = np.arange(0.0, 0.05 + 8 * tau_p, 5e-4)
    vel = ln.velocity(t, true[None])
    peak = int(np.argmax(np.linalg.norm(vel, axis=1)))
    p = ln.init_component(t, vel, peak, 0, len(t) - 1)
    np.testing.assert_allclose(p[[0, 3]], true[[0, 3]], rtol=0.02)
    np.testing.assert_allclose(p[[1, 2]], true[[1, 2]], atol=0.02)
    np.testing.assert_allclose(p[[4, 5]], true[[4, 5]], atol=0.02)
