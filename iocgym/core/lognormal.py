"""The planar sigma-lognormal model of handwriting (thesis 4.5, eq. 4.12-4.14) and its extraction.

A stroke is the vector sum of ``K`` lognormal components (Plamondon's kinematic theory). Component
``j`` has parameters ``[D_j, t0_j, mu_j, sigma_j, theta_s_j, theta_e_j]`` (the thesis's
``A, t_0, mu, sigma, alpha_s, alpha_e``): its speed is a lognormal impulse response of amplitude
``D_j`` (eq. 4.13),

    |v_j(t)| = D_j / (sqrt(2 pi) sigma_j (t - t0_j)) exp(-(ln(t - t0_j) - mu_j)^2 / (2 sigma_j^2)),

and, under the constant-curvature assumption, its direction moves from ``theta_s`` to ``theta_e``
in proportion to the path length travelled, i.e. to the lognormal CDF (eq. 4.14, written
correctly):

    phi_j(t) = theta_s_j + (theta_e_j - theta_s_j) / 2 (1 + erf((ln(t - t0_j) - mu_j) / (sqrt(2) sigma_j))).

(The thesis prints ``2 sigma`` in the erf argument, and the author's old code dropped the
``1/sqrt 2``; the ``sqrt(2) sigma`` here is what the path-length integral gives, and the tests
check it against numerical integration of the speed profile.) The velocity is
``v(t) = sum_j |v_j(t)| [cos phi_j(t), sin phi_j(t)]`` (eq. 4.12) and the position has the closed
form ``x(t) = x0 + sum_j D_j F_j sinc(h_j) [cos(theta_s_j + h_j), sin(theta_s_j + h_j)]`` with
``F_j`` the lognormal CDF and ``h_j = (theta_e_j - theta_s_j) F_j / 2`` (the chord of a circular
arc; numerically stable for straight components).

:func:`velocity_jacobian` and :func:`position_jacobian` are analytic (checked against finite
differences in the tests). :func:`extract` is an RX0-style extractor (after Plamondon &
O'Reilly's robust xzero family): segmentation at speed minima, per-component initialization from
characteristic points of the speed profile (the peak and its two inflection points, whose
ratio fixes ``sigma``), local then global nonlinear least squares on velocity and position,
and components added at the largest residual (and pruned when negligible) until the velocity
SNR passes a threshold. SNR is ``10 log10`` of the signal over residual energy, in dB.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq, least_squares
from scipy.special import erf

from iocgym.core.checks import finite_float, integer

N_PARAMS = 6
"""Parameters per component: ``D, t0, mu, sigma, theta_s, theta_e``."""
PARAM_NAMES = ("D", "t0", "mu", "sigma", "theta_s", "theta_e")

_SQRT2 = np.sqrt(2.0)
_SQRT2PI = np.sqrt(2.0 * np.pi)


# --------------------------------------------------------------------------------------------
# The model (eq. 4.12-4.14)
# --------------------------------------------------------------------------------------------


def check_params(params: np.ndarray) -> np.ndarray:
    """Validate a ``(K, 6)`` parameter array (``D > 0``, ``sigma > 0``, finite); return float64."""
    p = np.asarray(params, dtype=np.float64)
    if p.ndim == 1 and p.size == N_PARAMS:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != N_PARAMS:
        raise ValueError(f"lognormal parameters must have shape (K, 6) [D, t0, mu, sigma, theta_s, theta_e], got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("lognormal parameters contain NaN or inf")
    if np.any(p[:, 3] <= 0):
        raise ValueError(f"sigma must be > 0, got {p[:, 3]}")
    if np.any(p[:, 0] <= 0):
        raise ValueError(f"D (each component's path length) must be > 0, got {p[:, 0]}")
    return p


def _check_t(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError(f"times must be a finite 1-D array, got shape {t.shape}")
    return t


def _basics(t: np.ndarray, p: np.ndarray):
    """Per-sample, per-component quantities: tau, mask, z, lognormal pdf Lambda, CDF F, angle phi."""
    tau = t[:, None] - p[None, :, 1]
    on = tau > 0
    tau_s = np.where(on, tau, 1.0)
    sig = p[None, :, 3]
    z = np.where(on, (np.log(tau_s) - p[None, :, 2]) / sig, -np.inf)
    zf = np.where(on, z, 0.0)
    lam = np.where(on, np.exp(-0.5 * zf**2) / (_SQRT2PI * sig * tau_s), 0.0)
    F = np.where(on, 0.5 * (1.0 + erf(zf / _SQRT2)), 0.0)
    dth = p[None, :, 5] - p[None, :, 4]
    phi = p[None, :, 4] + dth * F
    return tau_s, on, zf, lam, F, phi, dth


def lognormal_pdf(t: np.ndarray, t0: float | np.ndarray, mu: float | np.ndarray, sigma: float | np.ndarray) -> np.ndarray:
    """The unit-area lognormal impulse ``Lambda(t; t0, mu, sigma)`` (eq. 4.13 with ``D = 1``)."""
    t = np.asarray(t, dtype=np.float64)
    if not (np.all(np.isfinite(sigma)) and np.all(np.asarray(sigma) > 0)):
        raise ValueError(f"sigma must be finite and > 0, got {sigma!r}")
    tau = t - t0
    on = tau > 0
    tau_s = np.where(on, tau, 1.0)
    return np.where(on, np.exp(-((np.log(tau_s) - mu) ** 2) / (2 * sigma**2)) / (_SQRT2PI * sigma * tau_s), 0.0)


def component_speeds(t: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``(T, K)`` speed of each component, eq. 4.13."""
    t, p = _check_t(t), check_params(params)
    _, _, _, lam, _, _, _ = _basics(t, p)
    return p[None, :, 0] * lam


def component_angles(t: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``(T, K)`` direction of each component, eq. 4.14 (``sqrt(2) sigma`` in the erf)."""
    t, p = _check_t(t), check_params(params)
    return _basics(t, p)[5]


def velocity(t: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``(T, 2)`` velocity, the vector sum of the components (eq. 4.12)."""
    t, p = _check_t(t), check_params(params)
    _, _, _, lam, _, phi, _ = _basics(t, p)
    s = p[None, :, 0] * lam
    return np.stack([(s * np.cos(phi)).sum(1), (s * np.sin(phi)).sum(1)], axis=1)


def speed(t: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``(T,)`` norm of :func:`velocity`."""
    return np.linalg.norm(velocity(t, params), axis=1)


def _sinc(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sin(h)/h`` and its derivative, stable near 0."""
    small = np.abs(h) < 1e-4
    hs = np.where(small, 1.0, np.clip(h, -1e100, 1e100))
    hc = np.where(small, h, 0.0)
    g = np.where(small, 1.0 - hc**2 / 6.0, np.sin(hs) / hs)
    dg = np.where(small, -hc / 3.0 + hc**3 / 30.0, (hs * np.cos(hs) - np.sin(hs)) / hs**2)
    return g, dg


def position(t: np.ndarray, params: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
    """``(T, 2)`` pen position: ``x0`` plus the closed-form integral of each component's velocity.

    Component ``j`` travels a circular arc of length ``D_j F_j(t)`` turning by
    ``(theta_e - theta_s) F_j(t)``; its displacement is the chord
    ``D_j F_j sinc(h_j) [cos(theta_s + h_j), sin(theta_s + h_j)]``, ``h_j = (theta_e - theta_s) F_j / 2``.
    """
    t, p = _check_t(t), check_params(params)
    x0 = np.zeros(2) if x0 is None else np.asarray(x0, dtype=np.float64).reshape(2)
    _, _, _, _, F, _, dth = _basics(t, p)
    h = 0.5 * dth * F
    g, _ = _sinc(h)
    m = p[None, :, 4] + h
    r = p[None, :, 0] * F * g
    return x0 + np.stack([(r * np.cos(m)).sum(1), (r * np.sin(m)).sum(1)], axis=1)


def velocity_jacobian(t: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``(T, 2, 6K)`` analytic Jacobian of :func:`velocity` w.r.t. the flattened ``(K, 6)`` parameters."""
    t, p = _check_t(t), check_params(params)
    return _velocity_jacobian(p, _basics(t, p))


def _velocity_jacobian(p: np.ndarray, basics) -> np.ndarray:
    tau, on, z, lam, F, phi, dth = basics
    D, sig = p[None, :, 0], p[None, :, 3]
    s = D * lam
    c, sn = np.cos(phi), np.sin(phi)
    # derivatives of the speed s = D Lambda
    ds = np.stack(
        [
            lam,
            s * (1.0 + z / sig) / tau,  # d/dt0
            s * z / sig,  # d/dmu
            s * (z**2 - 1.0) / sig,  # d/dsigma
            np.zeros_like(s),
            np.zeros_like(s),
        ],
        axis=-1,
    )
    # derivatives of F (the lognormal CDF) and then of phi = theta_s + dth F
    dF_t0 = -lam
    dF_mu = -tau * lam
    dF_sig = -tau * lam * z
    dphi = np.stack(
        [np.zeros_like(F), dth * dF_t0, dth * dF_mu, dth * dF_sig, 1.0 - F, F],
        axis=-1,
    )
    ds = np.where(on[..., None], ds, 0.0)
    dphi = np.where(on[..., None], dphi, 0.0)
    jx = ds * c[..., None] - (s * sn)[..., None] * dphi
    jy = ds * sn[..., None] + (s * c)[..., None] * dphi
    T, K = s.shape
    return np.stack([jx.reshape(T, K * N_PARAMS), jy.reshape(T, K * N_PARAMS)], axis=1)


def position_jacobian(t: np.ndarray, params: np.ndarray) -> np.ndarray:
    """``(T, 2, 6K)`` analytic Jacobian of :func:`position` w.r.t. the flattened parameters (``x0`` excluded: its block is the identity)."""
    t, p = _check_t(t), check_params(params)
    return _position_jacobian(p, _basics(t, p))


def _position_jacobian(p: np.ndarray, basics) -> np.ndarray:
    tau, on, z, lam, F, phi, dth = basics
    D = p[None, :, 0]
    h = 0.5 * dth * F
    g, dg = _sinc(h)
    m = p[None, :, 4] + h
    u = np.stack([np.cos(m), np.sin(m)], axis=-1)  # (T, K, 2)
    up = np.stack([-np.sin(m), np.cos(m)], axis=-1)
    # p = D F g(h) u(m), h = dth F / 2, m = theta_s + h
    dp_dF = D[..., None] * (g[..., None] * u + (F * dg * dth / 2)[..., None] * u + (F * g * dth / 2)[..., None] * up)
    dp_dD = (F * g)[..., None] * u
    dp_dts = (D * F)[..., None] * ((dg * (-F / 2))[..., None] * u + (g * (1 - F / 2))[..., None] * up)
    dp_dte = (D * F)[..., None] * ((dg * (F / 2))[..., None] * u + (g * (F / 2))[..., None] * up)
    dF = [-lam, -tau * lam, -tau * lam * z]  # t0, mu, sigma
    J = np.stack(
        [dp_dD, dp_dF * dF[0][..., None], dp_dF * dF[1][..., None], dp_dF * dF[2][..., None], dp_dts, dp_dte],
        axis=2,
    )  # (T, K, 6, 2)
    J = np.where(on[..., None, None], J, 0.0)
    T, K = F.shape
    return np.moveaxis(J, -1, 1).reshape(T, 2, K * N_PARAMS)


def _vel_pos(p: np.ndarray, basics) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and displacement (position minus x0) from one set of basics."""
    _, _, _, lam, F, phi, dth = basics
    s = p[None, :, 0] * lam
    v = np.stack([(s * np.cos(phi)).sum(1), (s * np.sin(phi)).sum(1)], axis=1)
    h = 0.5 * dth * F
    g, _ = _sinc(h)
    m = p[None, :, 4] + h
    r = p[None, :, 0] * F * g
    return v, np.stack([(r * np.cos(m)).sum(1), (r * np.sin(m)).sum(1)], axis=1)


def snr_db(reference: np.ndarray, estimate: np.ndarray) -> float:
    """Signal-to-noise ratio in dB: ``10 log10(sum |ref|^2 / sum |ref - est|^2)`` (log10, not ln)."""
    reference, estimate = np.asarray(reference, dtype=np.float64), np.asarray(estimate, dtype=np.float64)
    if reference.shape != estimate.shape:
        raise ValueError(f"shapes differ: {reference.shape} vs {estimate.shape}")
    sig = float(np.sum(reference**2))
    err = float(np.sum((reference - estimate) ** 2))
    if err == 0:
        return float("inf")
    if sig == 0:
        return float("-inf")
    return 10.0 * np.log10(sig / err)


# --------------------------------------------------------------------------------------------
# Extraction (RX0-style)
# --------------------------------------------------------------------------------------------


@dataclass
class LognormalFit:
    """The result of :func:`extract`.

    Attributes:
        params: ``(K, 6)`` components ``[D, t0, mu, sigma, theta_s, theta_e]``, sorted by ``t0 + exp(mu)``.
        x0: ``(2,)`` start position (the position before the first component starts).
        snr_db: velocity reconstruction SNR in dB (the stopping criterion).
        snr_position_db: position SNR in dB, with the positions taken relative to their mean.
        t: the sample times the fit was made on.
        n_evaluations: model evaluations used by the least-squares solver.
        history: ``(K, SNR dB)`` after each global fit (components added one by one).
    """

    params: np.ndarray
    x0: np.ndarray
    snr_db: float
    snr_position_db: float
    t: np.ndarray
    n_evaluations: int = 0
    history: list[tuple[int, float]] = field(default_factory=list)

    @property
    def n_components(self) -> int:
        return len(self.params)

    def velocity(self, t: np.ndarray | None = None) -> np.ndarray:
        return velocity(self.t if t is None else t, self.params)

    def position(self, t: np.ndarray | None = None) -> np.ndarray:
        return position(self.t if t is None else t, self.params, self.x0)


def _sigma_from_ratio(r: float) -> float:
    """``sigma`` whose (peak - inflection1) / (inflection2 - peak) ratio of times equals ``r``.

    With ``x = ln(t - t0)`` the speed peaks at ``mu - sigma^2`` and inflects at
    ``mu - 1.5 sigma^2 -+ sigma sqrt(sigma^2 + 4) / 2``; the ratio depends on ``sigma`` only and
    falls from 1 (sigma -> 0) to 1 / (e - 1) (sigma -> inf).
    """

    def ratio(s: float) -> float:
        q = 0.5 * s * np.sqrt(s * s + 4.0)
        a, b = 0.5 * s * s + q, -0.5 * s * s + q
        return (1.0 - np.exp(-a)) / np.expm1(b)

    lo, hi = 0.02, 3.0
    r = float(np.clip(r, ratio(hi) + 1e-9, ratio(lo) - 1e-9))
    return brentq(lambda s: ratio(s) - r, lo, hi)


def _vertex(t: np.ndarray, y: np.ndarray, i: int) -> tuple[float, float]:
    """Time and value of the parabola's vertex through samples ``i - 1, i, i + 1`` (sub-sample refinement)."""
    if i <= 0 or i >= len(t) - 1:
        return float(t[i]), float(y[i])
    y0, y1, y2 = y[i - 1], y[i], y[i + 1]
    den = y0 - 2 * y1 + y2
    if den >= 0:  # not a strict maximum
        return float(t[i]), float(y1)
    d = float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
    h = (t[i + 1] - t[i - 1]) / 2
    return float(t[i] + d * h), float(y1 - 0.25 * (y0 - y2) * d)


# the ratio (peak - first inflection) / (second inflection - peak): 0.998 at sigma 0.3, 0.995 at
# sigma ~0.40, 0.73 at 2.3 and 0.68 at 3 (the largest sigma allowed)
_RATIO_LO = 0.995  # above this (sigma below ~0.4) the ratio no longer determines sigma
_RATIO_HI = 0.60  # below the ratio at sigma 3: ratios in (0.60, 0.68) start at the bound 3 (the fit refines it)


def init_component(
    t: np.ndarray, vel: np.ndarray, i_peak: int, i_lo: int, i_hi: int, default_sigma: float = 0.3
) -> np.ndarray:
    """Initial ``[D, t0, mu, sigma, theta_s, theta_e]`` of the component peaking at sample ``i_peak``.

    Characteristic points (xzero family): the speed peak ``t3`` and the inflection points
    ``t2 < t3 < t4`` (extrema of the speed derivative within ``[i_lo, i_hi]``) give ``sigma``
    from their ratio (:func:`_sigma_from_ratio`), ``mu`` from their spread and ``t0`` from the
    peak; ``D`` from the peak speed; ``theta_s, theta_e`` from the direction and the curvature
    at the peak (``dphi/ds = (theta_e - theta_s) / D`` under constant curvature). Where an
    inflection point is missing (a peak at a segment border) ``default_sigma`` is used with the
    available half-width.
    """
    sp = np.linalg.norm(vel, axis=1)
    dsp = np.gradient(sp, t) if len(t) > 2 else np.zeros_like(sp)
    tp, vp = _vertex(t, sp, i_peak)
    vp = max(vp, sp[i_peak], 1e-12)
    left = np.arange(i_lo, i_peak)
    right = np.arange(i_peak + 1, i_hi + 1)
    t2 = _vertex(t, dsp, left[np.argmax(dsp[left])])[0] if len(left) and dsp[left].max() > 0 else None
    t4 = _vertex(t, -dsp, right[np.argmin(dsp[right])])[0] if len(right) and dsp[right].min() < 0 else None
    t2 = t2 if t2 is not None and t2 < tp else None
    t4 = t4 if t4 is not None and t4 > tp else None

    def spread(s: float) -> tuple[float, float]:
        q = 0.5 * s * np.sqrt(s * s + 4.0)
        return 0.5 * s * s + q, -0.5 * s * s + q  # x_p - x_1, x_2 - x_p

    sigma = default_sigma
    if t2 is not None and t4 is not None:
        r = (tp - t2) / (t4 - tp)
        if _RATIO_HI < r < _RATIO_LO:  # informative asymmetry: sigma from the ratio
            sigma = _sigma_from_ratio(r)
        a, b = spread(sigma)
        tau_p = (t4 - t2) / (np.exp(b) - np.exp(-a))
    else:
        a, b = spread(sigma)
        if t2 is not None:
            tau_p = (tp - t2) / (1 - np.exp(-a))
        elif t4 is not None:
            tau_p = (t4 - tp) / np.expm1(b)
        else:
            half = max(t[min(i_hi, len(t) - 1)] - t[max(i_lo, 0)], t[1] - t[0] if len(t) > 1 else 1.0) / 2
            tau_p = half / np.expm1(b)
    if not np.isfinite(tau_p) or tau_p <= 0:
        tau_p = max(float(t[-1] - t[0]), 1e-3) / 4
    tau_p = max(tau_p, 1e-6)
    mu = np.log(tau_p) + sigma**2
    t0 = tp - tau_p
    D = vp * _SQRT2PI * sigma * tau_p * np.exp(0.5 * sigma**2)
    # direction and curvature at the peak
    ang = np.arctan2(vel[:, 1], vel[:, 0])
    phi_p = ang[i_peak]
    lo, hi = max(i_peak - 1, 0), min(i_peak + 1, len(t) - 1)
    if hi > lo:
        dphi = np.angle(np.exp(1j * (ang[hi] - ang[lo])))
        ds = np.sum(sp[lo:hi + 1]) / (hi - lo + 1) * (t[hi] - t[lo])
        kappa = dphi / ds if ds > 0 else 0.0
    else:
        kappa = 0.0
    dth = float(np.clip(kappa * D, -np.pi, np.pi)) if np.isfinite(kappa * D) else 0.0
    phi_p = phi_p if np.isfinite(phi_p) else 0.0
    Fp = 0.5 * (1 + erf(-sigma / _SQRT2))
    ts = phi_p - dth * Fp
    return np.array([D, t0, mu, sigma, ts, ts + dth])


def _segments(sp: np.ndarray, min_peak: float) -> list[tuple[int, int, int]]:
    """``(lo, peak, hi)`` sample indices of each speed peak between consecutive local minima."""
    n = len(sp)
    if n < 3:
        return [(0, int(np.argmax(sp)), n - 1)]
    interior = np.arange(1, n - 1)
    minima = interior[(sp[interior] <= sp[interior - 1]) & (sp[interior] < sp[interior + 1])]
    bounds = np.concatenate([[0], minima, [n - 1]])
    segs = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        pk = lo + int(np.argmax(sp[lo:hi + 1]))
        if sp[pk] >= min_peak:
            segs.append((int(lo), pk, int(hi)))
    return segs or [(0, int(np.argmax(sp)), n - 1)]


class _Problem:
    """Least-squares residuals ``[w_v (v_model - v) / v_scale, w_p (x_model - x) / x_scale]`` and their Jacobian."""

    def __init__(self, t, vel, pos, weight_position, fixed_v=None, window=None, with_x0=True):
        self.t, self.vel, self.pos = t, vel, pos
        self.vs = max(float(np.sqrt(np.mean(np.sum(vel**2, 1)))), 1e-12)
        self.xs = max(float(np.sqrt(np.mean(np.sum((pos - pos.mean(0)) ** 2, 1)))), 1e-12)
        self.wp = weight_position
        self.fixed_v = np.zeros_like(vel) if fixed_v is None else fixed_v
        self.w = np.ones(len(t)) if window is None else window
        self.with_x0 = with_x0
        self.nfev = 0

    # Internal coordinates: [log D, t0, mu, log sigma, theta_s, theta_e] per component (+ x0), so
    # that D > 0 and sigma > 0 hold without bounds and MINPACK's Levenberg-Marquardt applies.
    def split(self, theta):
        if self.with_x0:
            q, x0 = theta[:-2].reshape(-1, N_PARAMS), theta[-2:]
        else:
            q, x0 = theta.reshape(-1, N_PARAMS), None
        return to_params(q)[0], x0

    def _chain(self, theta):
        q = theta[:-2] if self.with_x0 else theta
        return to_params(q.reshape(-1, N_PARAMS))[1].ravel()

    def fun(self, theta):
        self.nfev += 1
        p, x0 = self.split(theta)
        v, x = _vel_pos(p, _basics(self.t, p))
        rv = (v + self.fixed_v - self.vel) / self.vs * self.w[:, None]
        parts = [rv.ravel()]
        if self.with_x0 and self.wp > 0:
            rx = (x + x0 - self.pos) / self.xs * self.wp
            parts.append(rx.ravel())
        return np.concatenate(parts)

    def jac(self, theta):
        p, x0 = self.split(theta)
        chain = self._chain(theta)
        b = _basics(self.t, p)
        Jv = _velocity_jacobian(p, b) * (chain / self.vs) * self.w[:, None, None]
        Jv = Jv.reshape(-1, Jv.shape[-1])
        if not self.with_x0:
            return Jv
        Jv = np.hstack([Jv, np.zeros((Jv.shape[0], 2))])
        if self.wp <= 0:
            return Jv
        Jx = _position_jacobian(p, b) * (chain * (self.wp / self.xs))
        T = len(self.t)
        eye = np.broadcast_to(np.eye(2) * (self.wp / self.xs), (T, 2, 2))
        Jx = np.concatenate([Jx, eye], axis=2).reshape(2 * T, -1)
        return np.vstack([Jv, Jx])


_SIGMA_RANGE = (0.02, 3.0)
_MU_RANGE = (-30.0, 15.0)


def to_internal(params: np.ndarray) -> np.ndarray:
    """``(K, 6)`` parameters to the solver's unconstrained ``[log D, t0, mu, s, theta_s, theta_e]``.

    ``sigma = lo + (hi - lo) / (1 + exp(-s))`` keeps ``sigma`` in ``(0.02, 3)`` and ``D = exp(log D) > 0``.
    """
    q = np.array(params, dtype=np.float64)
    lo, hi = _SIGMA_RANGE
    q[:, 0] = np.log(np.maximum(q[:, 0], 1e-300))
    u = np.clip((q[:, 3] - lo) / (hi - lo), 1e-9, 1 - 1e-9)
    q[:, 3] = np.log(u / (1 - u))
    return q


def to_params(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`to_internal`, and the ``(K, 6)`` derivative of each parameter w.r.t. its internal coordinate."""
    lo, hi = _SIGMA_RANGE
    q = np.nan_to_num(np.asarray(q, dtype=np.float64), nan=0.0, posinf=1e6, neginf=-1e6)
    p = np.array(q, dtype=np.float64)
    p[:, 0] = np.exp(np.clip(q[:, 0], -200, 200))
    p[:, 1] = np.clip(q[:, 1], -1e6, 1e6)
    p[:, 4:] = np.clip(q[:, 4:], -1e6, 1e6)
    p[:, 2] = np.clip(q[:, 2], *_MU_RANGE)
    p[:, 3] = lo + (hi - lo) / (1 + np.exp(-np.clip(q[:, 3], -50, 50)))
    chain = np.ones_like(p)
    chain[:, 0] = p[:, 0]
    chain[:, 3] = (p[:, 3] - lo) * (hi - p[:, 3]) / (hi - lo)
    return p, chain


def _solve(prob: _Problem, params0: np.ndarray, x0: np.ndarray | None, max_nfev: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Levenberg-Marquardt (MINPACK) in internal coordinates; returns ``(params, x0)``."""
    theta0 = to_internal(params0).ravel()
    if prob.with_x0:
        theta0 = np.append(theta0, x0)
    m = len(prob.fun(theta0))
    method = "lm" if m >= len(theta0) else "trf"
    res = least_squares(prob.fun, theta0, jac=prob.jac, method=method, x_scale="jac", max_nfev=max_nfev, ftol=1e-6, xtol=1e-6)
    return prob.split(res.x)


def _x0_for(t, params, pos):
    """Least-squares start position given the components."""
    return np.mean(pos - position(t, params, np.zeros(2)), axis=0)


def extract(
    t: np.ndarray,
    xy: np.ndarray,
    *,
    snr_threshold: float = 25.0,
    max_components: int = 12,
    weight_position: float = 0.5,
    min_peak_fraction: float = 0.05,
    prune_fraction: float = 0.005,
    max_nfev: int = 100,
    velocity_obs: np.ndarray | None = None,
    init: np.ndarray | None = None,
) -> LognormalFit:
    """RX0-style sigma-lognormal extraction of one planar stroke (thesis 4.5; Plamondon's xzero family).

    Args:
        t: ``(n,)`` strictly increasing sample times (seconds; see the time models of
            :mod:`iocgym.agents.lognormal_handwriting` for data without timing, such as UJI).
        xy: ``(n, 2)`` pen positions (smooth them first: the velocity is their central difference).
        snr_threshold: components are added until the velocity SNR (dB) reaches this (``inf``: up
            to ``max_components``).
        max_components: upper bound on ``K``.
        weight_position: weight of the position residual relative to the velocity residual (both
            normalized by their RMS); 0 fits the velocity only.
        min_peak_fraction: speed peaks below this fraction of the maximum are not segmented.
        prune_fraction: components with ``D`` below this fraction of the total are removed.
        max_nfev: evaluation budget of each least-squares solve.
        velocity_obs: an optional ``(n, 2)`` velocity to fit instead of ``np.gradient(xy, t)``.
        init: optional ``(K, 6)`` starting components (a warm start, e.g. the fit of a similar
            stroke): steps (1)-(2) are skipped and the global fit starts from them.

    Steps: (1) segment at speed minima; (2) initialize each peak from its characteristic points
    (:func:`init_component`) and fit it locally, in its window, to what the earlier components
    leave; (3) fit all components and ``x0`` globally on velocity and position; (4) while the
    SNR is below ``snr_threshold``, add a component at the largest residual speed and refit; keep
    the best fit seen, prune negligible components.
    """
    t = _check_t(t)
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape != (len(t), 2) or not np.all(np.isfinite(xy)):
        raise ValueError(f"xy must be a finite (n, 2) array matching t ({len(t)} samples), got {xy.shape}")
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise ValueError("need at least 2 samples with strictly increasing times")
    max_components = integer("max_components", max_components, 1)
    max_nfev = integer("max_nfev", max_nfev, 1)
    if snr_threshold != np.inf:  # inf: add components up to max_components
        finite_float("snr_threshold", snr_threshold)
    for name, value in (("weight_position", weight_position), ("min_peak_fraction", min_peak_fraction),
                        ("prune_fraction", prune_fraction)):
        finite_float(name, value, 0.0)
    vel = np.gradient(xy, t, axis=0) if velocity_obs is None else np.asarray(velocity_obs, dtype=np.float64)
    if vel.shape != xy.shape or not np.all(np.isfinite(vel)):
        raise ValueError(f"velocity_obs must be a finite array of shape {xy.shape}, got shape {vel.shape}")
    sp = np.linalg.norm(vel, axis=1)
    if sp.max() <= 0:
        raise ValueError("the stroke does not move (zero speed everywhere)")
    nfev = 0

    # (1)-(2): segmentation and local fits
    comps: list[np.ndarray] = []
    fixed = np.zeros_like(vel)
    segments = [] if init is not None else _segments(sp, min_peak_fraction * sp.max())
    for lo, pk, hi in segments:
        resid = vel - fixed
        p0 = init_component(t, resid, pk, lo, hi)
        win = np.zeros(len(t))
        a, b = max(lo - 1, 0), min(hi + 1, len(t) - 1)
        win[a:b + 1] = 1.0
        prob = _Problem(t, vel, xy, 0.0, fixed_v=fixed, window=win, with_x0=False)
        p, _ = _solve(prob, p0[None, :], None, max_nfev=20)
        nfev += prob.nfev
        comps.append(p[0])
        fixed = fixed + velocity(t, p)
        if len(comps) >= max_components:
            break
    if init is not None:
        comps = list(check_params(init)[:max_components])

    def global_fit(P: np.ndarray):
        nonlocal nfev
        x0 = _x0_for(t, P, xy)
        prob = _Problem(t, vel, xy, weight_position)
        P, x0 = _solve(prob, P, x0, max_nfev)
        nfev += prob.nfev
        return P, x0, snr_db(vel, velocity(t, P))

    P, x0, snr = global_fit(np.array(comps))
    best = (P, x0, snr)
    history = [(len(P), snr)]
    # (4): add components at the largest residual, prune negligible ones
    failures = 0
    while best[2] < snr_threshold and len(best[0]) < max_components and failures < 2:
        P = best[0]
        resid = vel - velocity(t, P)
        rs = np.linalg.norm(resid, axis=1)
        segs = sorted(_segments(rs, 0.0), key=lambda s: -rs[s[1]])
        lo, pk, hi = segs[min(failures, len(segs) - 1)]
        p_new = init_component(t, resid, pk, lo, hi)
        win = np.zeros(len(t))
        win[max(lo - 1, 0):min(hi + 1, len(t) - 1) + 1] = 1.0
        prob = _Problem(t, vel, xy, 0.0, fixed_v=velocity(t, P), window=win, with_x0=False)
        p_new, _ = _solve(prob, p_new[None, :], None, max_nfev=20)
        nfev += prob.nfev
        P2, x02, snr2 = global_fit(np.vstack([P, p_new]))
        history.append((len(P2), snr2))
        if snr2 <= best[2] + 0.1:
            failures += 1
            continue
        failures = 0
        best = (P2, x02, snr2)
    P, x0, snr = best
    keep = P[:, 0] >= prune_fraction * P[:, 0].sum()
    if not keep.all() and keep.any():
        P2, x02, snr2 = global_fit(P[keep])
        if snr2 >= min(snr, snr_threshold) - 0.5:
            P, x0, snr = P2, x02, snr2
    order = np.argsort(P[:, 1] + np.exp(P[:, 2]))
    P = P[order]
    pos_c = xy - xy.mean(0)
    snr_x = snr_db(pos_c, position(t, P, x0) - xy.mean(0))
    return LognormalFit(params=P, x0=np.asarray(x0), snr_db=float(snr), snr_position_db=float(snr_x), t=t, n_evaluations=nfev, history=history)
