"""stiffness_from_gains (the N/m mapping of the eq. 3.5 gains, thesis 3.3 / 3.6.3) against gains built
from known principal stiffnesses and directions: K_t = V_t diag(clip(s lambda_t, k_min, k_max)) V_t^T with
s = k_max / quantile(all lambda, q)."""

from __future__ import annotations

import numpy as np
import pytest

from iocgym.agents.impedance_policy import stiffness_from_gains


def _rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def _known_gains(rng, T=40, low=0.01):
    angles = rng.uniform(-np.pi, np.pi, T)
    lam = np.column_stack([rng.uniform(0.5, 20.0, T), rng.uniform(low, 2.0, T)])
    V = np.stack([_rot(a) for a in angles])
    G = np.einsum("tij,tj,tkj->tik", V, lam, V)
    return G, V, lam


@pytest.mark.parametrize("quantile, low", [(0.9, 0.01), (0.5, 0.01), (1.0, 0.01), (0.9, -25.0)])
def test_principal_stiffnesses_are_scaled_by_the_quantile_and_clipped_along_the_gain_axes(quantile, low):
    """low < 0: indefinite gains, some with a negative trace (a negative principal gain is clipped to
    k_min like any small one). For these eigh's eigenvector matrix is not always symmetric, so
    V diag V^T and V^T diag V differ; for positive-trace 2 x 2 gains LAPACK returns a symmetric one."""
    rng = np.random.default_rng(0)
    G, V, lam = _known_gains(rng, low=low)
    k_min, k_max = 150.0, 1800.0
    K = stiffness_from_gains(G, k_min=k_min, k_max=k_max, quantile=quantile)
    s = k_max / np.quantile(lam.ravel(), quantile)
    for t in range(len(G)):
        k = np.clip(s * lam[t], k_min, k_max)
        np.testing.assert_allclose(K[t], V[t] @ np.diag(k) @ V[t].T, rtol=1e-10, atol=1e-8)
        # each gain axis is an eigenvector of the stiffness, with that axis' scaled principal value
        for j in range(2):
            np.testing.assert_allclose(K[t] @ V[t][:, j], k[j] * V[t][:, j], rtol=1e-10, atol=1e-8)
    assert np.all(np.linalg.eigvalsh(K) >= k_min - 1e-9) and np.all(np.linalg.eigvalsh(K) <= k_max + 1e-9)
    if quantile < 1.0:
        assert np.any(np.isclose(np.linalg.eigvalsh(K), k_max)) and np.any(np.linalg.eigvalsh(K) < k_max - 1.0)


def test_the_skew_part_of_a_gain_carries_no_stiffness():
    """Only the symmetric part of a gain is a stiffness: adding a skew-symmetric part changes nothing."""
    rng = np.random.default_rng(1)
    G, _, _ = _known_gains(rng, T=25)
    skew = rng.normal(0, 3.0, 25)[:, None, None] * np.array([[0.0, 1.0], [-1.0, 0.0]])
    np.testing.assert_allclose(stiffness_from_gains(G + skew), stiffness_from_gains(G), rtol=1e-10, atol=1e-8)


def test_a_global_rescaling_of_the_gains_does_not_change_the_stiffness():
    """The mapping keeps only the shape of the learned profile: c K_t gives the same N/m for any c > 0."""
    rng = np.random.default_rng(2)
    G, _, _ = _known_gains(rng, T=30)
    np.testing.assert_allclose(stiffness_from_gains(37.0 * G), stiffness_from_gains(G), rtol=1e-10, atol=1e-8)
