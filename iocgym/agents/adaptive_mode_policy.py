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
   the demonstrations' timing variability), shrunk towards isotropy by ``shrinkage`` and
   ridge-regularized by ``reg_covar``. The ensemble
   (``n_models`` = 10 per mode) is a Bayesian bootstrap: model ``k`` weighs the mode's
   demonstrations by Dirichlet(1, ..., 1) weights (the thesis does not say how its 10 models differ;
   bagging is the ensemble's construction in 4.3). Mode ``i``'s cost is the soft minimum eq. 4.9,
   ``J_i = -log sum_k w_k exp(-J^i_k)``, ``w_k = 1 / n_models``.
3. **Evidence and belief.** ``evidence="world"`` (default) reads each local model as the
   observation model of the filter: the product over the frames of its Gaussians (eq. 2.26, the
   quadratic eq. 4.19 in the world), convolved with the execution noise ``evidence_reg``, as a
   normalized density, so modes of different spread compare fairly (see :meth:`local_costs` for
   the alternatives ``"product"``, ``"frames"``, ``"density"``). The
   belief is filtered every step by :class:`~iocgym.agents.mode_filter.ModeFilter` (eq. 4.16) with
   the user-designed ``transition`` (default the thesis's ``T`` of 4.7.3.2) from an initial belief
   ``initial_confidence`` on the intended mode and the rest spread evenly.
4. **Command** (LQR tracking, 3.3 / eq. 4.10). The end-effector is a kinematic point
   ``p_{t+1} = p_t + u`` (the impedance controller of the robot tracks the commanded position).
   For the most probable mode, each local model of the *next* step defines
   ``J_k(p) = 1/2 sum_f (p - c_f)^T W_f (p - c_f)`` in the world with ``W_f = R_f Lambda_f R_f^T``
   and ``c_f = b_f + R_f mu_f`` (eq. 2.25); the one-step LQR ``min 1/2 u^T R u + J_k(p_t + u)`` gives
   ``u_k = -(R + sum_f W_f)^-1 sum_f W_f (p_t - c_f)``, and the command is the
   responsibility-weighted ``u = sum_k r_k u_k`` (eq. 4.10-4.11), ``r_k`` proportional to
   ``exp(-J_k(p_t))`` (the models of a mode weigh alike). Eq. 4.10 takes the responsibilities at
   ``x_{t+1}``, an implicit equation; the command evaluates them at ``p_t``, its explicit first
   step, and does not iterate to the fixed point (on a 10-model fit the two commands differ by
   3-4 mm, 2-4 % of a step). ``R = control_cost * I``: where the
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

from iocgym.agents._params import ParamsMixin, keep_previous_fit, not_fitted
from iocgym.agents.mode_filter import ModeFilter, mode_costs
from iocgym.core.frames import task_parameterized_state, to_frames

__all__ = ["AdaptiveModePolicy"]

_LOG2PI = np.log(2.0 * np.pi)


class AdaptiveModePolicy(ParamsMixin):
    """Per-mode finite-horizon cost-to-go ensembles + the eq. 4.16 mode filter + LQR tracking.

    Args:
        n_modes: number of latent modes (3 in the mail task).
        n_models: local models per mode (10 in 4.7.3.2).
        transition: the filter's prior ``T`` (``"thesis"``, ``"uniform"``, ``"identity"`` or an
            ``(M, M)`` array, ``T[i, j]`` = P(j | i)), in the order of the fitted modes (see
            :meth:`relabel`).
        initial_confidence: belief on the intended mode at reset (the rest spread evenly).
        evidence: ``"world"`` (default), ``"product"``, ``"frames"`` or ``"density"`` (see
            :meth:`local_costs`).
        evidence_scale: ``beta`` of the filter (``exp(-beta J)``).
        reg_covar: ridge (m^2) added to every per-frame covariance (of the command).
        shrinkage: ``alpha`` of the shrinkage of every per-frame covariance towards the isotropic
            one of the same trace, ``(1 - alpha) S + alpha tr(S) / 3 I`` (before ``reg_covar``).
            With 4 demonstrations per mode, the sample covariance of a frame that does not matter
            at that moment (a mailbox during the grasp) can be near-singular in one direction and
            then pulls the product mean (eq. 2.26) away by centimetres (measured on the mail task:
            the grasp missed the mail in 5 of 20 tuning layouts of mode 1 without it, 0 of 20 with
            0.1); shrinkage keeps such a frame broad in every direction while a frame that matters
            (small trace) stays tight. 0 gives the plain MaxEnt estimates of Proposition 1.
        evidence_reg: variance (m^2) of the execution (tracking) error in the observation model of
            the filter, which the demonstrations' spread does not contain; without it the
            near-singular precisions at key points make the per-step evidence spiky. With
            ``"world"`` it is added once, isotropically, to the world covariance of the product of
            the frames' Gaussians (eq. 2.26); with the other evidences it is added to every frame's
            covariance before the product. ``None`` (default): 4e-4 for ``"world"`` (2 cm), 4e-3
            for the others (the earlier default).
        time_window: half-width (phase steps) of the pooling window of the estimates.
        control_cost: ``R`` (1/m^2) of the one-step LQR.
        max_step: optional bound (m) on the norm of one step's displacement command.
        align: ``"global"`` (default): every mode shares one time base, the mean duration and (with
            ``events``) the mean event phases of *all* demonstrations, so modes that coincide on a
            segment (modes 1 and 2 until the orange area) predict the same there and give no
            spurious evidence; ``"mode"``: each mode's own mean duration and events.
        phase_tolerance: with ``evidence="world"`` or ``"product"``, each model's evidence is the soft minimum over
            its phase index and up to ``phase_tolerance`` steps before it, so an execution that lags
            its own mode's schedule (impedance tracking lag) is not read as evidence for a slower mode.
        transition_steps: control steps per application of ``T`` (the filter's
            ``transition_steps``; 100 steps = 2 s at the env's 50 Hz).
        evidence_velocity_weight: ``w_v`` (s^2/m^2) of an optional velocity term of the evidence,
            the extension of the state with velocity that the footnote of 4.6 suggests: every
            step, mode ``i``'s cost gets ``1/2 w_v ||v - v_i||^2`` (see :meth:`velocity_costs`).
            0 (default) leaves the position-only evidence of eq. 4.19.
        evidence_velocity: what mode ``i`` predicts for the observed velocity
            ``v = (p_t - p_{t-k}) / (k dt)``: ``"command"`` (default): the velocity of mode ``i``'s own
            one-step LQR command from the previous state (``u_i(p_{t-1}) / dt``; ``k = 1``), so a
            hand pushed off its command towards another mode's way is evidence for that mode;
            ``"reference"``: the velocity of mode ``i``'s product mean (eq. 2.26) over the last
            ``k`` steps in the observed frames; ``"direction"``: not a Gaussian but the support of
            the observed-minus-commanded velocity ``r = (p_t - p_{t-1} - u_g) / dt`` (``g`` the mode
            commanded) for each mode: mode ``i``'s cost is ``-w_v max(r . d_i / max(|d_i|, 1 cm) -
            dz, 0)``, ``d_i = u_i - u_g`` (0 for ``g``), i.e. a hand pushed off its command towards
            where mode ``i`` would take it is evidence for ``i``, regardless of how far away mode
            ``i`` is (``w_v`` in s/m here). Measured on the mail task (tuning seeds): the one-step
            LQR command ``u_i`` is a fixed fraction of mode ``i``'s position error, so ``"command"``
            mostly re-weights the position evidence (like a larger ``evidence_scale``);
            ``"reference"`` sees the person only while the deflection builds up.
        evidence_velocity_steps: ``k`` of ``"reference"``; with ``"direction"``, the support is
            averaged over the last ``k`` steps (a person's push is sustained, tracking transients
            are not).
        evidence_velocity_deadzone: ``dz`` (m/s) of ``"direction"``: the support up to ``dz`` is
            ignored (tracking lag and motor noise; on the mail task they reach 0.3-0.8 m/s at the
            via area without any person, a 40 N pull gives 0.7-1.2 m/s).
        evidence_outlier: ``kappa`` (nats) of an optional outlier component of the ``"world"``
            observation model: every local model's density ``N(p; p*, S)`` becomes
            ``N(p; p*, S) + exp(-kappa) N_0`` (``N_0`` its peak density), i.e. its Mahalanobis cost
            ``1/2 d^T S^-1 d`` is soft-capped at ``kappa`` (``-log(exp(-q) + exp(-kappa))``): a
            state far from every mode (a person dragging the hand towards a mode the prior
            excludes) gives the modes about the same evidence instead of favouring the one that is
            merely less far. ``None`` (default): the plain Gaussian of eq. 4.19. Measured on the
            mail task (tuning seeds 1-2): with ``kappa = 4`` a person pulling towards mailbox 0
            after the orange area no longer makes the robot of mode 2 switch to mode 1 (R2 H0 of
            Table 4.2: 5-9/10 held instead of 3-5/10), Table 4.1 unchanged (119/120 either way);
            ``mail-delivery-tables`` takes it as the option ``evidence_outlier`` (4 there by
            default, with its default person).
        evidence_velocity_project: with ``"direction"``, drop the component of ``r`` along the
            commanded ``u_g`` first: the tracking lag (which is largest when the robot starts or
            turns) is mostly along the command, a person's push is not.

    Defaults (``reg_covar``, ``time_window``, ``control_cost``, ``evidence``, ``evidence_reg``,
    ``evidence_scale``, ``shrinkage``, ``transition_steps``) were chosen on the mail delivery task
    with demonstration and layout seeds disjoint from those of the benchmark's tables (benchmark
    seeds 1 and 2); the thesis gives none of them. ``evidence_scale`` (``beta``) trades robustness
    against responsiveness (4.6): consecutive states are strongly correlated and at 50 Hz the
    per-step evidence is counted 50 times a second. With the earlier per-frame-ridged
    ``"product"`` evidence, modes 1 and 2 drifted apart before the areas differ unless
    ``beta <= 0.01`` (tuning seeds: 6/20 kept with 0.3, 16/20 with 0.01); with the ``"world"``
    evidence and ``shrinkage = 0.1`` the two modes predict the same until the orange area and
    ``beta = 0.1`` keeps modes 1 and 2 in 40/40 tuning layouts (seed 2; 39/40 on seed 1, where the
    miss was not delivered) - as many as ``beta = 0.01``, with ten times the responsiveness.
        n_trees: trees of the random-trees clustering; cluster_horizon: phase steps of the
            trajectories it clusters; cluster_min_samples_leaf: its ``N_D^min`` (Algorithm 3, which
            leaves it open; 4 by default, 3 until 2026-12-24. On the mail task 4 clusters
            more sets perfectly: 16 of 20 against 12 of 20 in ``iocgym bench mail-delivery``'s
            clustering part, and every one of the 8 training sets of ``mail-delivery-tables``
            seeds 0-7 at 4 and at 8 demonstrations per mode, where 3 misses one set of 8 at 4 per
            mode and three at 8 per mode).
        random_state: seed (bootstrap weights, clustering).

    Attributes:
        labels_: ``(N,)`` mode of every training demonstration; means_: ``(M, K, H, F, 3)``;
        precisions_: ``(M, K, H, F, 3, 3)``; evidence_precisions_: the same with ``evidence_reg``; log_norm_: ``(M, K, H)`` Gaussian log-normalizers;
        durations_: ``(M,)`` mean duration (s); grasp_window_: ``(M, 2)`` mean suction on/off phase;
        filter_: the :class:`ModeFilter`; belief_history_: list of ``(M,)`` beliefs of the episode;
        mode_: the mode followed now.
    """

    def __init__(self, n_modes: int = 3, n_models: int = 10, transition: str | np.ndarray = "thesis",
                 initial_confidence: float = 1.0, evidence: str = "world", evidence_scale: float = 0.1,
                 reg_covar: float = 4e-6, time_window: int = 2, control_cost: float = 100.0,
                 evidence_reg: float | None = None, align: str = "global", max_step: float | None = None,
                 transition_steps: float = 100.0, phase_tolerance: int = 0, n_trees: int = 1000, cluster_horizon: int = 20,
                 cluster_min_samples_leaf: int = 4, random_state: int | None = None, shrinkage: float = 0.1, evidence_velocity_weight: float = 0.0,
                 evidence_velocity: str = "command", evidence_velocity_steps: int = 1,
                 evidence_velocity_deadzone: float = 0.0, evidence_velocity_project: bool = False,
                 evidence_outlier: float | None = None) -> None:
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
        self.cluster_min_samples_leaf = cluster_min_samples_leaf
        self.random_state = random_state
        self.shrinkage = shrinkage
        self.evidence_velocity_weight = evidence_velocity_weight
        self.evidence_velocity = evidence_velocity
        self.evidence_velocity_steps = evidence_velocity_steps
        self.evidence_velocity_deadzone = evidence_velocity_deadzone
        self.evidence_velocity_project = evidence_velocity_project
        self.evidence_outlier = evidence_outlier

    # ------------------------------------------------------------------ fitting
    def _validate(self, n: int) -> None:
        for name in ("n_modes", "n_models", "n_trees", "cluster_horizon", "cluster_min_samples_leaf"):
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
        if self.evidence not in ("world", "product", "frames", "density"):
            raise ValueError(f"evidence must be 'world', 'product', 'frames' or 'density', got {self.evidence!r}")
        for name in ("reg_covar", "control_cost", "evidence_scale", "evidence_reg"):
            v = self._evidence_reg() if name == "evidence_reg" else getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not (np.isfinite(self.shrinkage) and 0.0 <= self.shrinkage <= 1.0):
            raise ValueError(f"shrinkage must lie in [0, 1], got {self.shrinkage!r}")
        if not (np.isfinite(self.evidence_velocity_weight) and self.evidence_velocity_weight >= 0):
            raise ValueError(f"evidence_velocity_weight must be finite and >= 0, got {self.evidence_velocity_weight!r}")
        if not (np.isfinite(self.evidence_velocity_deadzone) and self.evidence_velocity_deadzone >= 0):
            raise ValueError(f"evidence_velocity_deadzone must be finite and >= 0, got {self.evidence_velocity_deadzone!r}")
        if self.evidence_velocity not in ("command", "reference", "direction"):
            raise ValueError(f"evidence_velocity must be 'command', 'reference' or 'direction', got {self.evidence_velocity!r}")
        if int(self.evidence_velocity_steps) != self.evidence_velocity_steps or self.evidence_velocity_steps < 1:
            raise ValueError(f"evidence_velocity_steps must be a positive integer, got {self.evidence_velocity_steps!r}")
        if self.evidence_outlier is not None and not (np.isfinite(self.evidence_outlier) and self.evidence_outlier > 0):
            raise ValueError(f"evidence_outlier must be None or a positive cost (nats), got {self.evidence_outlier!r}")
        if self.evidence_outlier is not None and self.evidence != "world":
            raise ValueError(f"evidence_outlier needs evidence='world', got evidence={self.evidence!r}")
        if self.max_step is not None and not (np.isfinite(self.max_step) and self.max_step > 0):
            raise ValueError(f"max_step must be None or positive, got {self.max_step!r}")
        # the filter's own settings (transition, transition_steps), checked before any work is done
        ModeFilter(self.transition, n_modes=int(self.n_modes), evidence_scale=self.evidence_scale,
                   transition_steps=self.transition_steps).reset()

    def _evidence_reg(self) -> float:
        if self.evidence_reg is None:
            return 4e-4 if self.evidence == "world" else 4e-3
        return float(self.evidence_reg)

    def _cluster(self, positions: np.ndarray, frames: np.ndarray, phase: np.ndarray, seed: int) -> np.ndarray:
        import warnings

        from iocgym.agents.trajectory_clustering import RandomTreesClustering

        idx = np.unique(np.round(np.linspace(0, positions.shape[1] - 1, int(self.cluster_horizon))).astype(int))
        X = task_parameterized_state(positions[:, idx], frames, phase[idx])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # disconnected affinity graphs are expected
            return RandomTreesClustering(int(self.n_modes), n_estimators=int(self.n_trees),
                                         min_samples_leaf=int(self.cluster_min_samples_leaf),
                                         random_state=seed).fit_predict(X)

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
        with keep_previous_fit(self):  # a fit that raises leaves the previous fit as it was
            return self._fit(positions, frames, durations, grasp_window, phase, labels, events)

    def _fit(self, positions, frames, durations, grasp_window, phase, labels, events) -> "AdaptiveModePolicy":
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
        if durations.shape != (n,) or not np.all(np.isfinite(durations) & (durations > 0)):
            raise ValueError(f"durations must be {n} positive finite values, got shape {durations.shape}")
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
            cov = 0.5 * (cov + np.swapaxes(cov, -1, -2))
            if self.shrinkage > 0:  # towards the isotropic covariance of the same total variance
                iso = np.trace(cov, axis1=-2, axis2=-1)[..., None, None] / 3.0 * eye
                cov = (1.0 - self.shrinkage) * cov + self.shrinkage * iso
            cov = cov + self.reg_covar * eye
            means[i] = mu
            precs[i] = np.linalg.inv(cov)
            cov_ev = cov + self._evidence_reg() * eye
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
            raise not_fitted("this AdaptiveModePolicy is not fitted yet; call fit first")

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
        self._check_fitted()
        if not np.isfinite(time):
            raise ValueError(f"time must be finite, got {time!r}")
        ph = np.clip(float(time) / self.durations_, 0.0, 1.0)
        return np.round(ph * (self.horizon_ - 1)).astype(int)

    def local_costs(self, ee_pos: np.ndarray, frames: np.ndarray, time: float) -> np.ndarray:
        """``(M, K)`` evidence costs of every local model at the state (see ``evidence``).

        ``"world"`` (default): the negative log density of the observation model
        ``N(p*, Lambda_w^-1 + evidence_reg I)``: the product Gaussian of eq. 2.26 of the command's
        own per-frame estimates (``Lambda_w = sum_f R_f Lambda_f R_f^T``), convolved with isotropic
        execution noise in the world. The robot tracks ``p*``, so while two modes predict the same
        ``p*`` (modes 1 and 2 until the orange area) they get the same evidence; ridging every
        frame first (``"product"``) instead gives the broad, few-sample frames weight in ``p*`` and
        shifts it by centimetres from where the robot actually is (measured on the mail task: the
        robot following mode 1 was 6 cm from mode 1's ``"product"`` mean and 2.7 cm from mode 2's,
        which made mode 1 drift to mode 2 before the areas differ);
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
        if self.evidence == "world":
            his = np.clip(hi[:, None] - np.arange(lag + 1)[None], 0, None)
            mu = self.means_[ar[:, None], :, his]  # (M, S, K, F, 3)
            L = self.precisions_[ar[:, None], :, his]  # the command's precisions
            R, b = F[:, :3, :3], F[:, :3, 3]
            W = np.einsum("fab,mskfbc,fdc->mskfad", R, L, R)
            c = b + np.einsum("fab,mskfb->mskfa", R, mu)
            Lw = W.sum(axis=3)
            pstar = np.linalg.solve(Lw, np.einsum("mskfab,mskfb->mska", W, c)[..., None])[..., 0]
            # observation model: the product Gaussian N(p*, Lambda_w^-1) of eq. 2.26 convolved with
            # isotropic execution noise N(0, evidence_reg I) in the world
            S = np.linalg.inv(Lw) + self._evidence_reg() * np.eye(3)
            S = 0.5 * (S + np.swapaxes(S, -1, -2))
            d = p - pstar
            q = 0.5 * np.einsum("mska,mskab,mskb->msk", d, np.linalg.inv(S), d)
            kappa = getattr(self, "evidence_outlier", None)
            if kappa is not None:
                # outlier mixture: exp(-J) + exp(-(J_0 + kappa)), i.e. the Mahalanobis part soft-capped
                # at kappa (a state no admissible mode explains is not evidence among them)
                q = -np.logaddexp(-q, -float(kappa))
            J = q + 0.5 * (np.linalg.slogdet(S)[1] + 3 * _LOG2PI)
            if lag == 0:
                return J[:, 0]
            mn = J.min(axis=1, keepdims=True)
            return mn[:, 0] - np.log(np.exp(-(J - mn)).mean(axis=1))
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

    def reference_position(self, frames: np.ndarray, time: float) -> np.ndarray:
        """``(M, 3)`` every mode's predicted position at ``time`` in the observed frames: the product
        mean ``p*`` of eq. 2.26 of each local model's per-frame estimates, averaged over the models."""
        self._check_fitted()
        F = np.asarray(frames, dtype=np.float64)
        if F.shape != (self.n_frames_, 4, 4) or not np.all(np.isfinite(F)):
            raise ValueError(f"frames must be finite with shape ({self.n_frames_}, 4, 4), got {F.shape}")
        hi = self.phase_index(time)
        ar = np.arange(int(self.n_modes))
        mu, L = self.means_[ar, :, hi], self.precisions_[ar, :, hi]  # (M, K, F, 3), (M, K, F, 3, 3)
        R, b = F[:, :3, :3], F[:, :3, 3]
        W = np.einsum("fab,mkfbc,fdc->mkfad", R, L, R)
        c = b + np.einsum("fab,mkfb->mkfa", R, mu)
        pstar = np.linalg.solve(W.sum(axis=2), np.einsum("mkfab,mkfb->mka", W, c)[..., None])[..., 0]
        return pstar.mean(axis=1)

    def velocity_costs(self, ee_pos: np.ndarray, prev_ee_pos: np.ndarray, prev_frames: np.ndarray,
                       prev_time: float, dt: float, frames: np.ndarray | None = None,
                       followed: int | None = None) -> np.ndarray:
        """``(M,)`` velocity evidence ``1/2 w_v ||v - v_i||^2`` (``evidence_velocity_weight``).

        ``v = (ee_pos - prev_ee_pos) / (time - prev_time)`` is the observed velocity, ``time =
        prev_time + k dt``. ``"command"``: ``v_i = u_i / dt`` with ``u_i`` mode ``i``'s one-step LQR
        command (:meth:`command`) from ``prev_ee_pos`` in ``prev_frames`` for ``prev_time + dt``
        (``k = 1``); ``"reference"``: ``v_i = (p*_i(time) - p*_i(prev_time)) / (k dt)`` with ``p*``
        :meth:`reference_position` in ``frames`` (default ``prev_frames``); ``"direction"``: see
        ``evidence_velocity`` in the class docstring (``followed``: the mode commanded at
        ``prev_time``, default :attr:`mode_`)."""
        p = np.asarray(ee_pos, dtype=np.float64)
        q = np.asarray(prev_ee_pos, dtype=np.float64)
        m = int(self.n_modes)
        if self.evidence_velocity == "direction":
            return self._direction_cost(self.direction_support(p, q, prev_frames, prev_time, dt, followed))
        if self.evidence_velocity == "command":
            span = float(dt)
            pred = np.stack([self.command(i, q, prev_frames, prev_time + dt) for i in range(m)]) / span
        else:
            span = float(dt) * int(self.evidence_velocity_steps)
            Fn = prev_frames if frames is None else frames
            pred = (self.reference_position(Fn, prev_time + span) - self.reference_position(Fn, prev_time)) / span
        v = (p - q) / span
        return 0.5 * float(self.evidence_velocity_weight) * np.sum((v[None] - pred) ** 2, axis=-1)

    def direction_support(self, ee_pos: np.ndarray, prev_ee_pos: np.ndarray, prev_frames: np.ndarray,
                          prev_time: float, dt: float, followed: int | None = None) -> np.ndarray:
        """``(M,)`` ``r . d_i / max(|d_i|, 1 cm)`` (m/s) of ``evidence_velocity="direction"``: the
        observed-minus-commanded velocity ``r`` (with ``evidence_velocity_project``: its part
        orthogonal to the command ``u_g``) along the direction from the commanded mode's command
        to mode ``i``'s (0 for the commanded mode)."""
        p = np.asarray(ee_pos, dtype=np.float64)
        q = np.asarray(prev_ee_pos, dtype=np.float64)
        u = np.stack([self.command(i, q, prev_frames, prev_time + dt) for i in range(int(self.n_modes))])
        g = int(self.mode_ if followed is None else followed)
        r = (p - q - u[g]) / float(dt)  # observed minus commanded velocity
        if getattr(self, "evidence_velocity_project", False):
            # drop the part along the command: the tracking lag (mostly along it), not a push
            n = np.linalg.norm(u[g])
            if n > 1e-9:
                e = u[g] / n
                r = r - (r @ e) * e
        d = u - u[g]
        return (d @ r) / np.maximum(np.linalg.norm(d, axis=-1), 0.01)

    def _direction_cost(self, support: np.ndarray) -> np.ndarray:
        dz = float(getattr(self, "evidence_velocity_deadzone", 0.0))
        return -float(self.evidence_velocity_weight) * np.maximum(support - dz, 0.0) if dz > 0 else \
            -float(self.evidence_velocity_weight) * support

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
        self._past: list[tuple[np.ndarray, np.ndarray, float]] = []  # (p, frames, time) of the last steps
        self._support: list[np.ndarray] = []  # the last direction supports

    def step(self, ee_pos: np.ndarray, frames: np.ndarray, time: float, dt: float) -> tuple[np.ndarray, bool, int]:
        """Update the belief with the state at ``time`` (eq. 4.16), then command the most probable
        mode: ``(reference position at time + dt, suction on, mode)``."""
        self._check_fitted()
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt!r}")
        if not np.isfinite(time):
            raise ValueError(f"time must be finite, got {time!r}")
        p, F = self._check_state(ee_pos, frames)
        if time > 0:
            c = self.mode_costs(p, F, time)
            wv = float(getattr(self, "evidence_velocity_weight", 0.0))
            kind = getattr(self, "evidence_velocity", "command")
            k = int(self.evidence_velocity_steps) if kind == "reference" else 1
            past = getattr(self, "_past", [])
            if wv > 0 and kind == "direction" and past:
                # the support averaged over the last evidence_velocity_steps steps (a sustained push)
                q, Fq, tq = past[-1]
                hist = getattr(self, "_support", []) + [self.direction_support(p, q, Fq, tq, dt)]
                self._support = hist[-int(self.evidence_velocity_steps):]
                c = c + self._direction_cost(np.mean(self._support, axis=0))
            elif wv > 0 and len(past) >= k:
                q, Fq, tq = past[-k]
                c = c + self.velocity_costs(p, q, Fq, tq, dt, frames=F)
            self.cost_history_.append(c)
            self.filter_.update(c)
            self.belief_history_.append(self.filter_.belief_.copy())
            self.mode_ = self.filter_.mode_
        if float(getattr(self, "evidence_velocity_weight", 0.0)) > 0:
            self._past = (getattr(self, "_past", []) + [(p.copy(), F.copy(), float(time))])[-int(self.evidence_velocity_steps) - 1:]
        g = self.mode_
        target = p + self.command(g, p, F, time + dt)
        ph = min((time + dt) / self.durations_[g], 1.0)
        on, off = self.grasp_window_[g]
        return target, bool(on <= ph < off), g
