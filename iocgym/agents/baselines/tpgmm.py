"""Task-parameterized GMM (thesis 2.3.3, eq. 2.21-2.26; Calinon 2016, ref. 23/29) and the
multi-mode behaviour-cloning baseline of the mail delivery task (4.7.3.2 C, Fig. 4.23-4.24,
Table 4.1 "Baseline").

:class:`TPGMM` models a set of demonstrations seen from M task frames. Every sample is the
block vector ``[xi^1, ..., xi^M]`` with ``xi^m = [phase, R_m^T (x - b_m)]`` (eq. 2.23 with the
phase as the shared lead dimension), and each of the K components has the block-diagonal
covariance of eq. 2.24, so its density is the product over frames of per-frame Gaussians. EM
fits the per-frame means and covariances. For a new configuration of frames, eq. 2.25 maps every
local Gaussian to the world and eq. 2.26 multiplies them into one world Gaussian per component;
Gaussian mixture regression (eq. 2.21-2.22) on the phase then gives the reproduced trajectory and
its covariance.

:class:`MultiModeCloner` is the baseline of 4.7.3.2: K-means (best of ``n_init=500`` centroid
initializations) groups the demonstrations on their task-parameterized trajectories (or given
labels: "a TPGMM is trained over the perfectly clustered data"), a TP-GMM is fit per group, and at
run time the robot always follows the mode whose GMR density ``p(x_t | phase_t)`` of the current
end-effector position is largest (Fig. 4.24: "the robot agent always follows the most likely mode
given its observation at each time step"), tracking that mode's GMR mean one step ahead.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp
from sklearn.cluster import KMeans

from iocgym.agents._params import ParamsMixin, keep_previous_fit, not_fitted
from iocgym.core.checks import integer
from iocgym.core.frames import frame_affine, gaussian_product, task_parameterized_state, to_frames, transform_gaussians

__all__ = ["TPGMM", "MultiModeCloner"]

_LOG2PI = np.log(2.0 * np.pi)


def _gauss_logpdf(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(x | mean, cov) with broadcasting: x (..., D), mean (..., D), cov (..., D, D)."""
    L = np.linalg.cholesky(cov)
    L_inv = np.linalg.inv(L)  # inverted once per covariance, then broadcast over the samples
    diff = x - mean
    z = np.einsum("...ij,...j->...i", L_inv, diff)
    logdet = 2.0 * np.log(np.diagonal(L, axis1=-2, axis2=-1)).sum(axis=-1)
    return -0.5 * (np.sum(z * z, axis=-1) + logdet + x.shape[-1] * _LOG2PI)


def _check_inputs(positions: np.ndarray, frames: np.ndarray, phase: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    positions = np.asarray(positions, dtype=float)
    frames = np.asarray(frames, dtype=float)
    if positions.ndim != 3 or positions.shape[-1] != 3:
        raise ValueError(f"positions must have shape (N, T, 3), got {positions.shape}")
    if frames.ndim != 4 or frames.shape[0] != positions.shape[0] or frames.shape[2:] != (4, 4):
        raise ValueError(f"frames must have shape ({positions.shape[0]}, M, 4, 4), got {frames.shape}")
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(frames))):
        raise ValueError("positions and frames must be finite")
    t = positions.shape[1]
    phase = np.linspace(0.0, 1.0, t) if phase is None else np.asarray(phase, dtype=float)
    if phase.shape != (t,) or not np.all(np.isfinite(phase)):
        raise ValueError(f"phase must be a finite array of shape ({t},), got {phase.shape}")
    return positions, frames, phase


class TPGMM(ParamsMixin):
    """Task-parameterized Gaussian mixture model with GMR on the phase (eq. 2.21-2.26).

    Args:
        n_components: K.
        reg_covar: added to the diagonal of every per-frame covariance (phase units^2 and m^2).
        max_iter, tol: EM stopping (relative change of the mean log-likelihood).
        init: ``"time"`` (K equal phase bins, the usual TP-GMM initialization) or ``"kmeans"`` (on
            the stacked local data, seeded by ``random_state``).
        random_state: seed for ``init="kmeans"``.

    Attributes:
        weights_: ``(K,)``; means_: ``(K, M, 4)``; covariances_: ``(K, M, 4, 4)`` (per-frame blocks
        ``[phase, x, y, z]``); lower_bound_: final mean log-likelihood per sample; n_iter_;
        converged_.
    """

    def __init__(self, n_components: int = 16, reg_covar: float = 1e-5, max_iter: int = 200, tol: float = 1e-6,
                 init: str = "time", random_state: int | None = None) -> None:
        self.n_components = n_components
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol
        self.init = init
        self.random_state = random_state

    # -------------------------------------------------------------------------------------
    @staticmethod
    def local_data(positions: np.ndarray, frames: np.ndarray, phase: np.ndarray | None = None) -> np.ndarray:
        """``(N T, M, 4)`` per-frame samples ``[phase, R_m^T (x - b_m)]`` (eq. 2.23)."""
        positions, frames, phase = _check_inputs(positions, frames, phase)
        n, t, _ = positions.shape
        local = to_frames(positions, frames)  # (N, T, M, 3)
        m = local.shape[2]
        ph = np.broadcast_to(phase[None, :, None, None], (n, t, m, 1))
        return np.concatenate([ph, local], axis=-1).reshape(n * t, m, 4)

    def _log_resp(self, Z: np.ndarray) -> tuple[np.ndarray, float]:
        # (P, K): sum over frames of per-frame log densities (eq. 2.24 block-diagonal covariance)
        lp = _gauss_logpdf(Z[:, None], self.means_[None], self.covariances_[None]).sum(axis=-1)
        lp = lp + np.log(self.weights_)[None]
        norm = logsumexp(lp, axis=1)
        return lp - norm[:, None], float(norm.mean())

    def _m_step(self, Z: np.ndarray, resp: np.ndarray) -> None:
        nk = resp.sum(axis=0) + 1e-12
        self.weights_ = nk / nk.sum()
        means = np.einsum("pk,pmd->kmd", resp, Z) / nk[:, None, None]
        diff = Z[:, None] - means[None]  # (P, K, M, D)
        covs = np.einsum("pk,pkmi,pkmj->kmij", resp, diff, diff) / nk[:, None, None, None]
        covs += self.reg_covar * np.eye(Z.shape[-1])
        self.means_, self.covariances_ = means, covs

    def fit(self, positions: np.ndarray, frames: np.ndarray, phase: np.ndarray | None = None) -> "TPGMM":
        """EM on demonstrations ``positions (N, T, 3)`` seen from ``frames (N, M, 4, 4)``."""
        k = integer("n_components", self.n_components, 1)
        if not (np.isfinite(self.reg_covar) and self.reg_covar > 0):
            raise ValueError(f"reg_covar must be positive, got {self.reg_covar!r}")
        if self.init not in ("time", "kmeans"):
            raise ValueError(f"init must be 'time' or 'kmeans', got {self.init!r}")
        if isinstance(self.max_iter, bool) or int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol must be a finite number >= 0, got {self.tol!r}")
        Z = self.local_data(positions, frames, phase)
        if len(Z) < 2 * k:
            raise ValueError(f"{len(Z)} samples are too few for {k} components")
        if self.init == "time":
            edges = np.quantile(Z[:, 0, 0], np.linspace(0, 1, k + 1))
            lab = np.clip(np.searchsorted(edges, Z[:, 0, 0], side="right") - 1, 0, k - 1)
        else:
            lab = KMeans(n_clusters=k, n_init=10, random_state=self.random_state).fit_predict(Z.reshape(len(Z), -1))
        resp = np.eye(k)[lab]
        self._m_step(Z, resp)
        prev = -np.inf
        self.converged_ = False
        for it in range(1, int(self.max_iter) + 1):
            log_resp, ll = self._log_resp(Z)
            self._m_step(Z, np.exp(log_resp))
            self.n_iter_ = it
            if abs(ll - prev) <= self.tol * max(1.0, abs(ll)):
                self.converged_ = True
                break
            prev = ll
        self.lower_bound_ = ll
        self.n_frames_ = Z.shape[1]
        return self

    # -------------------------------------------------------------------------------------
    def _check_frames(self, frames: np.ndarray) -> np.ndarray:
        if not hasattr(self, "means_"):
            raise not_fitted("this TPGMM is not fitted yet; call fit first")
        frames = np.asarray(frames, dtype=float)
        if frames.shape != (self.n_frames_, 4, 4):
            raise ValueError(f"frames must have shape ({self.n_frames_}, 4, 4), got {frames.shape}")
        return frames

    def world_gaussians(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(weights (K,), means (K, 4), covs (K, 4, 4))`` in the world for new ``frames (M, 4, 4)``:
        eq. 2.25 per frame, then the product of eq. 2.26."""
        frames = self._check_frames(frames)
        A, b = frame_affine(frames, n_lead=1)
        mu, cov = transform_gaussians(self.means_, self.covariances_, A[None], b[None])
        mean, c = gaussian_product(mu, cov)
        return self.weights_.copy(), mean, c

    def _conditional(self, frames: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w, mu, cov = self.world_gaussians(frames)
        t = np.asarray(phase, dtype=float).reshape(-1)
        if not np.all(np.isfinite(t)):
            raise ValueError("phase must be finite")
        stt = cov[:, 0, 0]  # (K,)
        sxt = cov[:, 1:, 0]  # (K, 3)
        log_h = np.log(w)[None] - 0.5 * ((t[:, None] - mu[None, :, 0]) ** 2 / stt[None] + np.log(2 * np.pi * stt)[None])
        log_h -= logsumexp(log_h, axis=1, keepdims=True)  # (n, K)
        mean = mu[None, :, 1:] + (sxt / stt[:, None])[None] * (t[:, None, None] - mu[None, :, 0:1])  # (n, K, 3)
        ccov = cov[:, 1:, 1:] - np.einsum("ki,kj->kij", sxt, sxt) / stt[:, None, None]  # (K, 3, 3)
        return log_h, mean, ccov

    def predict(self, frames: np.ndarray, phase: np.ndarray) -> np.ndarray:
        """GMR mean ``E[x | phase]`` ``(n, 3)`` for a new configuration (eq. 2.21-2.22)."""
        log_h, mean, _ = self._conditional(frames, phase)
        return np.einsum("nk,nkd->nd", np.exp(log_h), mean)

    def predict_cov(self, frames: np.ndarray, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """GMR mean ``(n, 3)`` and covariance ``(n, 3, 3)`` (law of total covariance)."""
        log_h, mean, ccov = self._conditional(frames, phase)
        h = np.exp(log_h)
        m = np.einsum("nk,nkd->nd", h, mean)
        d = mean - m[:, None]
        cov = np.einsum("nk,kij->nij", h, ccov) + np.einsum("nk,nki,nkj->nij", h, d, d)
        return m, cov

    def score_samples(self, x: np.ndarray, phase: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """``log p(x | phase)`` ``(n,)`` of world positions ``x (n, 3)`` under the GMR mixture
        ``sum_k h_k(phase) N(x | mu_k^{x|t}, Sigma_k^{x|t})`` (eq. 2.21) for ``frames``."""
        x = np.asarray(x, dtype=float).reshape(-1, 3)
        log_h, mean, ccov = self._conditional(frames, phase)
        if len(log_h) != len(x):
            raise ValueError(f"x has {len(x)} rows but phase {len(log_h)}")
        lp = _gauss_logpdf(x[:, None], mean, ccov[None])
        return logsumexp(log_h + lp, axis=1)


class MultiModeCloner(ParamsMixin):
    """Multi-mode behaviour cloner, the baseline of 4.7.3.2 C (Fig. 4.23-4.24, Table 4.1).

    Args:
        n_modes: number of groups (3 modes in the mail task).
        n_init: K-means initializations (best inertia of 500, Fig. 4.22).
        n_components, reg_covar: of each group's :class:`TPGMM` (16 components: the fewest with which
            the open-loop reproduction on new layouts passes the right via area in most cases,
            10/15 vs 2/15 with 8, measured on the mail demonstrations; the thesis gives no K).
        switching: follow the most likely group at every step (the baseline); ``False`` keeps the
            intended group throughout (an ablation that isolates the TP-GMM reproduction from the
            mode switching).
        random_state: seed of K-means.

    Attributes:
        group_labels_: ``(N,)`` group of each training demonstration; models_: one TPGMM per group;
        durations_: mean demonstration duration (s) per group; grasp_window_: ``(n_modes, 2)`` mean
        phase of suction on / off per group.

    Use: :meth:`fit`, then per episode :meth:`reset` with the intended group and, every step,
    :meth:`step` with the current end-effector position, the observed frames and the time; it
    returns the reference position for the next step, the suction command and the followed group.
    """

    def __init__(self, n_modes: int = 3, n_init: int = 500, n_components: int = 16, reg_covar: float = 1e-5,
                 switching: bool = True, random_state: int | None = None) -> None:
        self.n_modes = n_modes
        self.switching = switching
        self.n_init = n_init
        self.n_components = n_components
        self.reg_covar = reg_covar
        self.random_state = random_state

    @staticmethod
    def features(positions: np.ndarray, frames: np.ndarray) -> np.ndarray:
        """Flattened task-parameterized trajectories ``(N, T 3 M)`` (eq. 2.23) used for K-means."""
        X = task_parameterized_state(positions, frames)
        return X.reshape(len(X), -1)

    def fit(self, positions: np.ndarray, frames: np.ndarray, durations: np.ndarray, grasp_window: np.ndarray,
            phase: np.ndarray | None = None, labels: np.ndarray | None = None) -> "MultiModeCloner":
        """Group the demonstrations and fit a TP-GMM per group.

        Args:
            positions: ``(N, T, 3)`` end-effector demonstrations on a common phase grid.
            frames: ``(N, M, 4, 4)`` task frames of each demonstration.
            durations: ``(N,)`` demonstration durations (s), for the phase of a reproduction.
            grasp_window: ``(N, 2)`` phases at which suction was switched on and off.
            phase: ``(T,)`` phase grid (default linspace).
            labels: if given, the groups (perfect clustering) instead of K-means.
        """
        with keep_previous_fit(self):  # a fit that raises leaves the previous fit as it was
            return self._fit(positions, frames, durations, grasp_window, phase, labels)

    def _fit(self, positions, frames, durations, grasp_window, phase, labels) -> "MultiModeCloner":
        positions, frames, phase = _check_inputs(positions, frames, phase)
        n = len(positions)
        durations = np.asarray(durations, dtype=float)
        grasp_window = np.asarray(grasp_window, dtype=float)
        if durations.shape != (n,) or not np.all(np.isfinite(durations) & (durations > 0)):
            raise ValueError(f"durations must be {n} positive finite values, got shape {durations.shape}")
        if grasp_window.shape != (n, 2) or not np.all(np.isfinite(grasp_window)):
            raise ValueError(f"grasp_window must be finite with shape ({n}, 2), got {grasp_window.shape}")
        if int(self.n_modes) != self.n_modes or not 1 <= self.n_modes <= n:
            raise ValueError(f"n_modes must be an integer in [1, {n}], got {self.n_modes!r}")
        if labels is None:
            km = KMeans(n_clusters=int(self.n_modes), n_init=int(self.n_init), random_state=self.random_state)
            groups = km.fit_predict(self.features(positions, frames))
        else:
            labels = np.asarray(labels)
            if labels.shape != (n,):
                raise ValueError(f"labels must have shape ({n},), got {labels.shape}")
            uniq = np.unique(labels)
            if len(uniq) != self.n_modes:
                raise ValueError(f"labels have {len(uniq)} distinct values, n_modes is {self.n_modes}")
            groups = np.searchsorted(uniq, labels)
        self.group_labels_ = groups
        self.models_, durs, win = [], [], []
        for g in range(int(self.n_modes)):
            sel = groups == g
            if sel.sum() < 1:
                raise ValueError(f"group {g} is empty")
            self.models_.append(TPGMM(n_components=self.n_components, reg_covar=self.reg_covar)
                                .fit(positions[sel], frames[sel], phase))
            durs.append(durations[sel].mean())
            win.append(grasp_window[sel].mean(axis=0))
        self.durations_ = np.array(durs)
        self.grasp_window_ = np.array(win)
        self.reset(0)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "models_"):
            raise not_fitted("this MultiModeCloner is not fitted yet; call fit first")

    def reset(self, mode: int) -> None:
        """Start an episode intending group ``mode``."""
        self._check_fitted()
        if int(mode) != mode or not 0 <= mode < self.n_modes:
            raise ValueError(f"mode must be an integer in [0, {self.n_modes}), got {mode!r}")
        self.mode_ = int(mode)
        self.history_: list[np.ndarray] = []

    def mode_log_likelihood(self, ee_pos: np.ndarray, frames: np.ndarray, time: float) -> np.ndarray:
        """``log p(x_t | phase_t, group)`` for every group ``(n_modes,)``."""
        self._check_fitted()
        x = np.asarray(ee_pos, dtype=float).reshape(1, 3)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"ee_pos must be finite, got {ee_pos!r}")
        return np.array([m.score_samples(x, [min(time / d, 1.0)], frames)[0]
                         for m, d in zip(self.models_, self.durations_)])

    def step(self, ee_pos: np.ndarray, frames: np.ndarray, time: float, dt: float) -> tuple[np.ndarray, bool, int]:
        """Follow the most likely group: ``(reference position at time + dt, suction on, group)``."""
        self._check_fitted()
        p = np.asarray(ee_pos, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"ee_pos must be a finite 3-vector, got {p!r}")
        if not (np.isfinite(time) and np.isfinite(dt)):
            raise ValueError(f"time and dt must be finite, got time={time!r}, dt={dt!r}")
        if time > 0 and self.switching:
            ll = self.mode_log_likelihood(ee_pos, frames, time)
            self.history_.append(ll)
            self.mode_ = int(np.argmax(ll))
        g = self.mode_
        ph = min((time + dt) / self.durations_[g], 1.0)
        target = self.models_[g].predict(frames, [ph])[0]
        on, off = self.grasp_window_[g]
        return target, bool(on <= ph < off), g
