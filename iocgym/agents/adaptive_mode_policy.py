"""Adaptive multi-mode execution of learned cost-to-go ensembles (thesis 4.6, 4.7.3.2, Fig. 4.6, 4.25-4.28).

:class:`AdaptiveModePolicy` is the proposed approach of the mail delivery task (Table 4.1, 4.2):

1. **Modes.** The demonstrations are grouped into latent modes by the random-trees clustering of
   4.4 (:class:`~iocgym.agents.trajectory_clustering.RandomTreesClustering`, 1,000 trees) on their
   task-parameterized trajectories (eq. 2.23, Fig. 4.21), unless labels are given.
2. **Per-mode ensembles of time-varying quadratic cost-to-go** (eq. 4.19). Over the
   task-parameterized state ``x_t = [x^1_t, ..., x^F_t]`` (the end-effector seen from each of the F
   AR-tag frames; the time index is the model index ``t`` of the finite-horizon formulation), model
   ``k`` of mode ``i`` has ``J^i_{k,t}(x) = 1/2 (x - mu_t)^T Lambda_t (x - mu_t)`` with
   ``Lambda_t`` block diagonal over the frames ("to factorize the cost with respect to landmark
   reference frames and impose a model sparsity"). The estimates are the MaxEnt ones of
   Proposition 1 (``mu`` = mean, ``Lambda^-1`` = covariance of the demonstrated states), per frame,
   pooled over a time window of ``+-time_window`` phase steps (the along-path spread this adds is
   the demonstrations' timing variability) and ridge-regularized by ``reg_covar``. The ensemble
   (``n_models`` = 10 per mode) is a Bayesian bootstrap: model ``k`` weighs the mode's
   demonstrations by Dirichlet(1, ..., 1) weights (the thesis does not say how its 10 models differ;
   bagging is the ensemble's construction in 4.3). Mode ``i``'s cost is the soft minimum eq. 4.9,
   ``J_i = -log sum_k w_k exp(-J^i_k)``, ``w_k = 1 / n_models``.
3. **Evidence and belief.** ``evidence="density"`` (default) adds each local Gaussian's
   log-normalizer ``1/2 log det(2 pi Lambda^-1)`` to its quadratic cost, so ``exp(-J)`` is a
   density and modes of different spread compare fairly; ``"quadratic"`` uses eq. 4.19 alone. The
   belief is filtered every step by :class:`~iocgym.agents.mode_filter.ModeFilter` (eq. 4.16) with
   the user-designed ``transition`` (default the thesis's ``T`` of 4.7.3.2) from an initial belief
   ``initial_confidence`` on the intended mode and the rest spread evenly.
4. **Command** (LQR tracking, 3.3 / eq. 4.10). The end-effector is a kinematic point
   ``p_{t+1} = p_t + u`` (the impedance controller of the robot tracks the commanded position).
   For the most probable mode, each local model of the *next* step defines
   ``J_k(p) = 1/2 sum_f (p - c_f)^T W_f (p - c_f)`` in the world with ``W_f = R_f Lambda_f R_f^T``
   and ``c_f = b_f + R_f mu_f`` (eq. 2.25); the one-step LQR ``min 1/2 u^T R u + J_k(p_t + u)`` gives
   ``u_k = -(R + sum_f W_f)^-1 sum_f W_f (p_t - c_f)``, and the command is the
   responsibility-weighted ``u = sum_k r_k u_k`` (eq. 4.10-4.11). ``R = control_cost * I``: where the
   demonstrations vary (small ``Lambda``) the robot is compliant, where they agree it is stiff.
   The suction command follows the mode's mean demonstrated grasp window (phase).

Use: :meth:`fit`; per episode :meth:`reset` with the intended mode; every step :meth:`step` with the
end-effector position, the observed frames ``(F, 4, 4)`` and the time; it returns the reference
position for the next step, the suction command and the mode followed. :attr:`belief_history_`
holds the beliefs (Fig. 4.25). The step signature matches
:class:`~iocgym.agents.baselines.tpgmm.MultiModeCloner` so benchmarks drive both alike.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from iocgym.agents.mode_filter import ModeFilter, mode_costs
from iocgym.core.frames import task_parameterized_state, to_frames

__all__ = ["AdaptiveModePolicy"]

_LOG2PI = np.log(2.0 * np.pi)


class AdaptiveModePolicy:
    """Per-mode finite-horizon cost-to-go ensembles + the eq. 4.16 mode filter + LQR tracking.

    Args:
        n_modes: number of latent modes (3 in the mail task).
        n_models: local models per mode (10 in 4.7.3.2).
        transition: the filter's prior ``T`` (``"thesis"``, ``"uniform"``, ``"identity"`` or an
            ``(M, M)`` array, ``T[i, j]`` = P(j | i)), in the order of the fitted modes (see
            :meth:`relabel`).
        initial_confidence: belief on the intended mode at reset (the rest spread evenly).
        evidence: ``"density"`` or ``"quadratic"`` (see the module docstring).
        evidence_scale: ``beta`` of the filter (``exp(-beta J)``).
        reg_covar: ridge (m^2) added to every per-frame covariance (of the command).
        evidence_reg: further ridge (m^2) on the covariances of the evidence model only: the
            observation model of the filter accounts for execution (tracking) errors of about
            ``sqrt(evidence_reg)``, which the demonstrations' spread does not contain; without it,
            the near-singular precisions at key points make the per-step evidence spiky.
        time_window: half-width (phase steps) of the pooling window of the estimates.
        control_cost: ``R`` (1/m^2) of the one-step LQR.
        max_step: optional bound (m) on the norm of one step's displacement command.
        align: ``"global"`` (default): every mode shares one time base, the mean duration and (with
            ``events``) the mean event phases of *all* demonstrations, so modes that coincide on a
            segment (modes 1 and 2 until the orange area) predict the same there and give no
            spurious evidence; ``"mode"``: each mode's own mean duration and events.
        phase_tolerance: with ``evidence="product"``, each model's evidence is the soft minimum over
            its phase index and up to ``phase_tolerance`` steps before it, so an execution that lags
            its own mode's schedule (impedance tracking lag) is not read as evidence for a slower mode.
        transition_steps: control steps per application of ``T`` (the filter's
            ``transition_steps``; 100 steps = 2 s at the env's 50 Hz).

    Defaults (``reg_covar``, ``time_window``, ``control_cost``, ``evidence_reg``, ``evidence_scale``,
    ``transition_steps``) were chosen on the mail delivery task with demonstration and layout
    seeds disjoint from those of the benchmark's tables; the thesis gives none of them. The small
    ``evidence_scale = 0.01`` is the robustness end of the trade-off of 4.6: consecutive states are
    strongly correlated, and at 50 Hz the per-step evidence of the estimation noise of 4
    demonstrations per mode (modes 1 and 2 coincide until the orange area) otherwise decides
    between modes 1 and 2 before they differ (measured on the tuning seeds: modes 1/2 kept 6/20
    times with 0.3, 16/20 with 0.01, 19/20 with 0.003); the price is responsiveness to a person.
        n_trees: trees of the random-trees clustering; cluster_horizon: phase steps of the
            trajectories it clusters.
        random_state: seed (bootstrap weights, clustering).

    Attributes:
        labels_: ``(N,)`` mode of every training demonstration; means_: ``(M, K, H, F, 3)``;
        precisions_: ``(M, K, H, F, 3, 3)``; evidence_precisions_: the same with ``evidence_reg``; log_norm_: ``(M, K, H)`` Gaussian log-normalizers;
        durations_: ``(M,)`` mean duration (s); grasp_window_: ``(M, 2)`` mean suction on/off phase;
        filter_: the :class:`ModeFilter`; belief_history_: list of ``(M,)`` beliefs of the episode;
        mode_: the mode followed now.
    """

    def __init__(self, n_modes: int = 3, n_models: int = 10, transition: str | np.ndarray = "thesis",
                 initial_confidence: float = 1.0, evidence: str = "product", evidence_scale: float = 0.01,
                 reg_covar: float = 4e-6, time_window: int = 2, control_cost: float = 100.0,
                 evidence_reg: float = 4e-3, align: str = "global", max_step: float | None = None,
                 transition_steps: float = 100.0, phase_tolerance: int = 0, n_trees: int = 1000, cluster_horizon: int = 20,
                 random_state: int | None = None) -> None:
        self.n_modes = n_modes
        self.n_models = n_models
        self.transition = transition
        self.initial_confidence = initial_confidence
        self.evidence = evidence
        self.evidence_scale = evidence_scale
        self.reg_covar = reg_covar
        self.time_window = time_window
        self.control_cost = control_cost
        self.max_step = max_step
        self.evidence_reg = evidence_reg
        self.align = align
        self.transition_steps = transition_steps
        self.phase_tolerance = phase_tolerance
        self.n_trees = n_trees
        self.cluster_horizon = cluster_horizon
        self.random_state = random_state

    # ------------------------------------------------------------------ fitting
    def _validate(self, n: int) -> None:
        for name in ("n_modes", "n_models", "n_trees", "cluster_horizon"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.n_modes > n:
            raise ValueError(f"n_modes = {self.n_modes} exceeds the {n} demonstrations")
        if int(self.time_window) != self.time_window or self.time_window < 0:
            raise ValueError(f"time_window must be a non-negative integer, got {self.time_window!r}")
        if not 0.0 < self.initial_confidence <= 1.0:
            raise ValueError(f"initial_confidence must lie in (0, 1], got {self.initial_confidence!r}")
        if int(self.phase_tolerance) != self.phase_tolerance or self.phase_tolerance < 0:
            raise ValueError(f"phase_tolerance must be a non-negative integer, got {self.phase_tolerance!r}")
        if self.align not in ("global", "mode"):
            raise ValueError(f"align must be 'global' or 'mode', got {self.align!r}")
        if self.evidence not in ("product", "frames", "density"):
            raise ValueError(f"evidence must be 'product', 'frames' or 'density', got {self.evidence!r}")
        for name in ("reg_covar", "control_cost", "evidence_scale", "evidence_reg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if self.max_step is not None and not (np.isfinite(self.max_step) and self.max_step > 0):
            raise ValueError(f"max_step must be None or positive, got {self.max_step!r}")

    def _cluster(self, positions: np.ndarray, frames: np.ndarray, phase: np.ndarray, seed: int) -> np.ndarray:
        import warnings

        from iocgym.agents.trajectory_clustering import RandomTreesClustering

        idx = np.unique(np.round(np.linspace(0, positions.shape[1] - 1, int(self.cluster_horizon))).astype(int))
        X = task_parameterized_state(positions[:, idx], frames, phase[idx])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # disconnected affinity graphs are expected
            return RandomTreesClustering(int(self.n_modes), n_estimators=int(self.n_trees), random_state=seed).fit_predict(X)

    def fit(self, positions: np.ndarray, frames: np.ndarray, durations: np.ndarray, grasp_window: np.ndarray,
            phase: np.ndarray | None = None, labels: np.ndarray | None = None,
            events: np.ndarray | None = None) -> "AdaptiveModePolicy":
        """Find the modes and fit the per-mode ensembles.

        Args:
            positions: ``(N, H, 3)`` end-effector demonstrations on a common phase grid.
            frames: ``(N, F, 4, 4)`` task frames of every demonstration.
            durations: ``(N,)`` durations (s); grasp_window: ``(N, 2)`` suction on/off phases.
            phase: ``(H,)`` the phase grid (default ``linspace(0, 1, H)``).
            labels: optional modes (skips the clustering).
            events: optional ``(N, E)`` increasing phases of events observed in every
                demonstration (e.g. suction on, lift, lowest point, suction off). Each mode's
                demonstrations are then time-aligned before the estimates: demonstration ``n`` is
                resampled by the piecewise-linear phase warp through ``(0, events[n], 1)`` onto the
                mode's mean event phases, so that short key moments (the via dip) are not smeared by
                timing variability. Without events the phase is time / duration.
        """
        positions = np.asarray(positions, dtype=np.float64)
        frames = np.asarray(frames, dtype=np.float64)
        if positions.ndim != 3 or positions.shape[-1] != 3 or positions.shape[1] < 2:
            raise ValueError(f"positions must have shape (N, H >= 2, 3), got {positions.shape}")
        n, h, _ = positions.shape
        if frames.ndim != 4 or frames.shape[0] != n or frames.shape[2:] != (4, 4):
            raise ValueError(f"frames must have shape ({n}, F, 4, 4), got {frames.shape}")
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(frames))):
            raise ValueError("positions and frames must be finite")
        durations = np.asarray(durations, dtype=np.float64)
        grasp_window = np.asarray(grasp_window, dtype=np.float64)
        if durations.shape != (n,) or not np.all(durations > 0):
            raise ValueError(f"durations must be {n} positive values, got shape {durations.shape}")
        if grasp_window.shape != (n, 2) or not np.all(np.isfinite(grasp_window)):
            raise ValueError(f"grasp_window must be finite with shape ({n}, 2), got {grasp_window.shape}")
        phase = np.linspace(0.0, 1.0, h) if phase is None else np.asarray(phase, dtype=np.float64)
        if phase.shape != (h,):
            raise ValueError(f"phase must have shape ({h},), got {phase.shape}")
        self._validate(n)
        rng = np.random.default_rng(self.random_state)
        m = int(self.n_modes)
        if labels is None:
            lab = self._cluster(positions, frames, phase, int(rng.integers(2**31)))
        else:
            lab = np.asarray(labels)
            if lab.shape != (n,):
                raise ValueError(f"labels must have shape ({n},), got {lab.shape}")
            uniq = np.unique(lab)
            if len(uniq) != m:
                raise ValueError(f"labels have {len(uniq)} distinct values but n_modes = {m}")
            lab = np.searchsorted(uniq, lab)
        if events is not None:
            ev = np.asarray(events, dtype=np.float64)
            if ev.ndim != 2 or ev.shape[0] != n or not np.all(np.isfinite(ev)):
                raise ValueError(f"events must be finite with shape ({n}, E), got {ev.shape}")
            knots = np.concatenate([np.zeros((n, 1)), ev, np.ones((n, 1))], axis=1)
            if np.any(np.diff(knots, axis=1) <= 0):
                raise ValueError("events must be strictly increasing phases inside (0, 1)")
            positions, grasp_window = positions.copy(), grasp_window.copy()
            for i in range(m):
                sel = np.flatnonzero(lab == i)
                canon = knots.mean(axis=0) if self.align == "global" else knots[sel].mean(axis=0)
                for j in sel:  # warp: canonical phase -> this demonstration's phase
                    src = np.interp(phase, canon, knots[j])
                    positions[j] = np.column_stack([np.interp(src, phase, positions[j, :, a]) for a in range(3)])
                    grasp_window[j] = np.interp(grasp_window[j], knots[j], canon)
        local = to_frames(positions, frames)  # (N, H, F, 3)
        nf = local.shape[2]
        K, w = int(self.n_models), int(self.time_window)
        means = np.empty((m, K, h, nf, 3))
        precs = np.empty((m, K, h, nf, 3, 3))
        ev_precs = np.empty((m, K, h, nf, 3, 3))
        lognorm = np.empty((m, K, h))
        durs, win = np.empty(m), np.empty((m, 2))
        outer = np.einsum("nhfa,nhfb->nhfab", local, local)
        eye = np.eye(3)
        for i in range(m):
            sel = np.flatnonzero(lab == i)
            if len(sel) == 0:
                raise ValueError(f"mode {i} has no demonstrations")
            a = rng.dirichlet(np.ones(len(sel)), size=K) if K > 1 else np.full((1, len(sel)), 1.0 / len(sel))
            s1 = np.einsum("kn,nhfa->khfa", a, local[sel])
            s2 = np.einsum("kn,nhfab->khfab", a, outer[sel])
            # box filter over time (+-w steps, truncated at the ends) by cumulative sums
            c1 = np.concatenate([np.zeros_like(s1[:, :1]), np.cumsum(s1, axis=1)], axis=1)
            c2 = np.concatenate([np.zeros_like(s2[:, :1]), np.cumsum(s2, axis=1)], axis=1)
            lo = np.clip(np.arange(h) - w, 0, h)
            hi = np.clip(np.arange(h) + w + 1, 0, h)
            cnt = (hi - lo).astype(float)
            mu = (c1[:, hi] - c1[:, lo]) / cnt[None, :, None, None]
            cov = (c2[:, hi] - c2[:, lo]) / cnt[None, :, None, None, None] - np.einsum("khfa,khfb->khfab", mu, mu)
            cov = 0.5 * (cov + np.swapaxes(cov, -1, -2)) + self.reg_covar * eye
            means[i] = mu
            precs[i] = np.linalg.inv(cov)
            cov_ev = cov + self.evidence_reg * eye
            ev_precs[i] = np.linalg.inv(cov_ev)
            lognorm[i] = 0.5 * (np.linalg.slogdet(cov_ev)[1] + 3 * _LOG2PI).sum(axis=-1)
            durs[i] = durations.mean() if self.align == "global" else durations[sel].mean()
            win[i] = grasp_window[sel].mean(axis=0)
        self.labels_ = lab
        self.means_, self.precisions_, self.log_norm_ = means, precs, lognorm
        self.evidence_precisions_ = ev_precs
        self.durations_, self.grasp_window_ = durs, win
        self.horizon_, self.n_frames_ = h, nf
        self.filter_ = ModeFilter(self.transition, n_modes=m, evidence_scale=self.evidence_scale,
                                  transition_steps=self.transition_steps)
        self.reset(0)
        return self

    def relabel(self, order: Sequence[int]) -> "AdaptiveModePolicy":
        """Reorder the fitted modes: new mode ``j`` is old mode ``order[j]`` (a user names the
        clusters so that the designed ``transition`` refers to the right ones)."""
        self._check_fitted()
        order = np.asarray(order, dtype=int)
        if sorted(order.tolist()) != list(range(int(self.n_modes))):
            raise ValueError(f"order must be a permutation of range({self.n_modes}), got {order!r}")
        inv = np.argsort(order)
        self.means_, self.precisions_, self.log_norm_ = self.means_[order], self.precisions_[order], self.log_norm_[order]
        self.evidence_precisions_ = self.evidence_precisions_[order]
        self.durations_, self.grasp_window_ = self.durations_[order], self.grasp_window_[order]
        self.labels_ = inv[self.labels_]
        self.reset(0)
        return self

    # ------------------------------------------------------------------ evaluation
    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise ValueError("this AdaptiveModePolicy is not fitted yet; call fit first")

    def _check_state(self, ee_pos: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(ee_pos, dtype=np.float64)
        F = np.asarray(frames, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"ee_pos must be a finite 3-vector, got {p!r}")
        if F.shape != (self.n_frames_, 4, 4) or not np.all(np.isfinite(F)):
            raise ValueError(f"frames must be finite with shape ({self.n_frames_}, 4, 4), got {F.shape}")
        return p, F

    def phase_index(self, time: float) -> np.ndarray:
        """``(M,)`` model index of every mode at ``time`` (s): ``round(min(time / D_i, 1) (H - 1))``."""
        ph = np.clip(float(time) / self.durations_, 0.0, 1.0)
        return np.round(ph * (self.horizon_ - 1)).astype(int)

    def local_costs(self, ee_pos: np.ndarray, frames: np.ndarray, time: float) -> np.ndarray:
        """``(M, K)`` evidence costs of every local model at the state (see ``evidence``).

        ``"product"``: the state-dependent part of eq. 4.19 in the world as a normalized density,
        ``1/2 (p - p*)^T Lambda_w (p - p*) - 1/2 log det(Lambda_w / 2 pi)`` with ``Lambda_w = sum_f R_f Lambda_f R_f^T`` and ``p*`` the
        product mean of eq. 2.26 for the observed frames; ``"frames"``: eq. 4.19 itself,
        ``sum_f 1/2 (x^f - mu_f)^T Lambda_f (x^f - mu_f)``, which also contains a term that depends
        on the layout only (how well the frames' predictions agree); ``"density"``: ``"frames"``
        plus the Gaussian log-normalizers.
        """
        self._check_fitted()
        p, F = self._check_state(ee_pos, frames)
        hi = self.phase_index(time)
        ar = np.arange(int(self.n_modes))
        lag = int(self.phase_tolerance)
        if self.evidence == "product":
            his = np.clip(hi[:, None] - np.arange(lag + 1)[None], 0, None)  # (M, S): now and up to `lag` steps back
            mu = self.means_[ar[:, None], :, his]  # (M, S, K, F, 3)
            L = self.evidence_precisions_[ar[:, None], :, his]
            R, b = F[:, :3, :3], F[:, :3, 3]
            W = np.einsum("fab,mskfbc,fdc->mskfad", R, L, R)
            c = b + np.einsum("fab,mskfb->mskfa", R, mu)
            Lw = W.sum(axis=3)
            pstar = np.linalg.solve(Lw, np.einsum("mskfab,mskfb->mska", W, c)[..., None])[..., 0]
            d = p - pstar
            # the negative log density of the product Gaussian N(p*, Lambda_w^-1) (eq. 2.26):
            # without the normalizer a broader mode would always explain a state better
            J = 0.5 * (np.einsum("mska,mskab,mskb->msk", d, Lw, d) - np.linalg.slogdet(Lw)[1] + 3 * _LOG2PI)
            if lag == 0:
                return J[:, 0]
            mn = J.min(axis=1, keepdims=True)  # soft minimum over the tolerated lags (uniform weights)
            return mn[:, 0] - np.log(np.exp(-(J - mn)).mean(axis=1))
        mu = self.means_[ar, :, hi]  # (M, K, F, 3)
        L = self.evidence_precisions_[ar, :, hi]
        x = np.einsum("fji,fj->fi", F[:, :3, :3], p[None] - F[:, :3, 3])  # (F, 3), eq. 2.23
        d = x[None, None] - mu
        J = 0.5 * np.einsum("mkfa,mkfab,mkfb->mk", d, L, d)
        if self.evidence == "density":
            J = J + self.log_norm_[ar, :, hi]
        return J

    def mode_costs(self, ee_pos: np.ndarray, frames: np.ndarray, time: float) -> np.ndarray:
        """``(M,)`` per-mode costs (eq. 4.9 soft minimum over each mode's models)."""
        J = self.local_costs(ee_pos, frames, time)
        groups = np.repeat(np.arange(int(self.n_modes)), int(self.n_models))
        return mode_costs(J.ravel(), groups, n_modes=int(self.n_modes))

    def command(self, mode: int, ee_pos: np.ndarray, frames: np.ndarray, time: float) -> np.ndarray:
        """The one-step LQR displacement ``u`` ``(3,)`` towards mode ``mode``'s models at ``time``."""
        self._check_fitted()
        p, F = self._check_state(ee_pos, frames)
        hi = self.phase_index(time)[mode]
        R, b = F[:, :3, :3], F[:, :3, 3]
        mu = self.means_[mode, :, hi]  # (K, F, 3)
        L = self.precisions_[mode, :, hi]  # (K, F, 3, 3)
        W = np.einsum("fab,kfbc,fdc->kfad", R, L, R)  # R_f Lambda R_f^T
        c = b[None] + np.einsum("fab,kfb->kfa", R, mu)
        grad = np.einsum("kfab,kfb->ka", W, p[None, None] - c)
        J = 0.5 * np.einsum("kfa,kfab,kfb->k", p[None, None] - c, W, p[None, None] - c)
        r = np.exp(-(J - J.min()))
        r /= r.sum()
        S = float(self.control_cost) * np.eye(3) + W.sum(axis=1)
        u = -np.linalg.solve(S, grad[..., None])[..., 0]
        u = r @ u
        if self.max_step is not None:
            norm = np.linalg.norm(u)
            if norm > self.max_step:
                u *= self.max_step / norm
        return u

    # ------------------------------------------------------------------ execution
    def reset(self, mode: int) -> None:
        """Start an episode intending ``mode``: belief ``initial_confidence`` on it."""
        self._check_fitted()
        m = int(self.n_modes)
        if int(mode) != mode or not 0 <= mode < m:
            raise ValueError(f"mode must be an integer in [0, {m}), got {mode!r}")
        z = np.full(m, (1.0 - self.initial_confidence) / max(m - 1, 1))
        z[int(mode)] = self.initial_confidence if m > 1 else 1.0
        self.filter_.reset(z)
        self.mode_ = int(mode)
        self.belief_history_: list[np.ndarray] = [self.filter_.belief_.copy()]
        self.cost_history_: list[np.ndarray] = []

    def step(self, ee_pos: np.ndarray, frames: np.ndarray, time: float, dt: float) -> tuple[np.ndarray, bool, int]:
        """Update the belief with the state at ``time`` (eq. 4.16), then command the most probable
        mode: ``(reference position at time + dt, suction on, mode)``."""
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt!r}")
        p, F = self._check_state(ee_pos, frames)
        if time > 0:
            c = self.mode_costs(p, F, time)
            self.cost_history_.append(c)
            self.filter_.update(c)
            self.belief_history_.append(self.filter_.belief_.copy())
            self.mode_ = self.filter_.mode_
        g = self.mode_
        target = p + self.command(g, p, F, time + dt)
        ph = min((time + dt) / self.durations_[g], 1.0)
        on, off = self.grasp_window_[g]
        return target, bool(on <= ph < off), g
