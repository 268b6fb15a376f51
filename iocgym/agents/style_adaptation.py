"""Handwriting style adaptation by mode inference (thesis 4.4, 4.6, 4.7.3.1, Fig. 4.4-4.6, Fig. 4.18).

Two pieces:

* :class:`TrajectoryStyleEnsemble` — the trajectory-level ensemble of 4.4 learned on letter
  demonstrations ``(N, H, d)`` that share one phase grid: ``n_estimators`` random-subspace
  partitions (Alg. 3, :func:`~iocgym.agents.ensemble_ioc.random_subspace_partition`, split by the
  entropy reduction of eq. 4.8 over a few subsampled trajectory coordinates) of the
  demonstrations; every leaf is a local model with a time-varying Gaussian per phase step —
  mean ``mu_{k,t}`` and precision ``Lambda_{k,t}`` (the MaxEnt estimate of eq. A.3, one block of
  the block-diagonal ``Lambda`` of eq. 4.19) — and weight ``w_k = |D_k| / (N M)``. At most
  ``n_estimators * floor(N / min_samples_leaf)`` local models exist (the thesis allows 240);
  identical leaves found by different trees are merged (weights added), so ``n_models_`` may be
  smaller than the number of leaves (``n_leaves_total_``).
* :class:`StyleAdaptationPolicy` — executes the ensemble on an impedance-controlled writer: the
  latent mode is *the local model* (a reference letter profile); the belief ``z_t`` over all
  local models is filtered by :class:`~iocgym.agents.mode_filter.ModeFilter` (eq. 4.16) with the
  evidence ``J_k(x_t)`` of every model at the observed pen position and phase, and the
  reference of the next step comes from the most probable model (Fig. 4.6). The transition
  prior is ``T = (1 - eps) I + eps 1 w^T`` (``transition="leaky"``, leave a model for another
  with probability ``eps`` per step, in proportion to the model weights), ``"identity"`` (the
  fixed mode of eq. 4.6: the robot never changes its plan and fights a push back) or
  ``"uniform"`` (the instantaneous multi-mode choice of eq. 4.10, which ignores the deposited
  trajectory, Fig. 4.5), or any row-stochastic array.

Evidence (a documented choice). The per-phase local cost-to-go of model ``k`` at the pen
position ``x`` is the quadratic of eq. 4.19 with an evidence noise ``sigma_e`` added to the
model's covariance, ``J_k(x, t) = 1/2 (x - mu_{k,t})^T S^-1 (x - mu_{k,t})``,
``S = Lambda_{k,t}^-1 + sigma_e^2 I`` (``evidence="quadratic"``, the policy's default); ``sigma_e``
(the execution's tracking error) keeps a narrow model from being rejected by a millimetre of
controller lag. ``evidence="density"`` adds the Gaussian normalizer ``1/2 log det(2 pi S)``, the
negative log density; on the UJI "D" ensemble that makes narrow local models take the belief
over while the pen is exactly on the plan (in a development run of the benchmark with
``sigma_e`` = 3 mm the unpushed KUKA letter switched model 3 times and ended in another style),
so the benchmark uses the quadratic. ``phase_window`` > 0 takes the soft minimum of ``J_k`` over the
phases ``t - phase_window .. t + phase_window`` (a writer's timing varies).

Agents never import environments: :class:`StyleAdaptationPolicy` gets an ``encoder``
(``env.unwrapped.encode_impedance_action`` of ``iocgym/KukaLetterWriting-v0``) and the indices of
the pen position and phase in the observation.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from iocgym.agents._params import ParamsMixin, not_fitted
from iocgym.agents.ensemble_ioc import random_subspace_partition
from iocgym.agents.mode_filter import ModeFilter

__all__ = ["TrajectoryStyleEnsemble", "StyleAdaptationPolicy", "leaky_transition"]

_LOG2PI = float(np.log(2.0 * np.pi))


def leaky_transition(weights: np.ndarray, switch_prob: float) -> np.ndarray:
    """``T = (1 - eps) I + eps 1 w^T``: stay with probability ``1 - eps``, else jump to model ``j``
    with probability proportional to its weight ``w_j`` (rows sum to one)."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or len(w) < 1 or np.any(~np.isfinite(w)) or np.any(w <= 0):
        raise ValueError("weights must be a non-empty vector of positive finite numbers")
    eps = float(switch_prob)
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"switch_prob must lie in [0, 1], got {switch_prob!r}")
    w = w / w.sum()
    return (1.0 - eps) * np.eye(len(w)) + eps * np.broadcast_to(w, (len(w), len(w)))


class TrajectoryStyleEnsemble(ParamsMixin):
    """Trajectory-level Ensemble IOC of letter styles (4.4, Alg. 3, eq. 4.19 block-diagonal).

    Args:
        n_estimators: ``M``, random partitionings of the demonstrations.
        min_samples_leaf: ``N_D^min`` demonstrations per leaf (local model).
        n_candidates: random (coordinate, threshold) split candidates per node (default: the
            square of the entropy dimension, the thesis's ``N_x``).
        entropy_points: phase samples whose coordinates make the split coordinates and the
            Gaussian entropy of eq. 4.8 (a full ``H d``-dimensional covariance from a few
            demonstrations is singular).
        reg_covar: ridge added to every per-phase covariance (squared data units).
        smooth: half-width ``w`` (phase steps) of a box filter of the per-phase moments. Only the
            covariance is pooled: it is the second moment over the ``+-w`` window about the
            window's mean (so it also holds the path's own motion across the window, widest along
            the direction of travel); ``means_`` stay the per-phase means, the reference keeps
            its detail. ``0`` gives the plain per-phase estimates of eq. A.3.
        max_models: raise if ``n_estimators * floor(N / min_samples_leaf)`` could exceed it.
        split: ``"entropy"`` (eq. 4.8) or ``"random"``.
        random_state: seed or Generator.

    Attributes (after ``fit``):
        means_ ``(K, H, d)``, covariances_ ``(K, H, d, d)``, precisions_, weights_ ``(K,)``
        (sum 1), members_ ``(K, N)`` bool leaf membership, n_models_, n_leaves_total_, horizon_.
    """

    def __init__(self, n_estimators: int = 48, min_samples_leaf: int = 4, n_candidates: int | None = None,
                 entropy_points: int = 8, reg_covar: float = 1e-6, smooth: int = 2, max_models: int | None = 240,
                 split: str = "entropy", random_state: int | np.random.Generator | None = None) -> None:
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.n_candidates = n_candidates
        self.entropy_points = entropy_points
        self.reg_covar = reg_covar
        self.smooth = smooth
        self.max_models = max_models
        self.split = split
        self.random_state = random_state

    def fit(self, trajectories: np.ndarray) -> "TrajectoryStyleEnsemble":
        """Fit on ``(N, H, d)`` demonstrations sharing one phase grid."""
        X = np.asarray(trajectories, dtype=np.float64)
        if X.ndim != 3 or X.shape[0] < 2 or X.shape[1] < 2:
            raise ValueError(f"trajectories must have shape (N >= 2, H >= 2, d), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("trajectories must be finite")
        n, h, d = X.shape
        for name in ("n_estimators", "min_samples_leaf", "entropy_points"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not (1 <= self.min_samples_leaf <= n):
            raise ValueError(f"min_samples_leaf must lie in [1, {n}], got {self.min_samples_leaf}")
        if self.split not in ("entropy", "random"):
            raise ValueError(f"split must be 'entropy' or 'random', got {self.split!r}")
        if not (np.isfinite(self.reg_covar) and self.reg_covar > 0):
            raise ValueError(f"reg_covar must be positive, got {self.reg_covar!r}")
        if int(self.smooth) != self.smooth or self.smooth < 0:
            raise ValueError(f"smooth must be a non-negative integer, got {self.smooth!r}")
        bound = int(self.n_estimators) * (n // int(self.min_samples_leaf))
        if self.max_models is not None and bound > int(self.max_models):
            raise ValueError(f"n_estimators * floor(N / min_samples_leaf) = {bound} local models could exceed "
                             f"max_models = {self.max_models}; use fewer trees or larger leaves")
        rng = np.random.default_rng(self.random_state)
        idx = np.unique(np.round(np.linspace(0, h - 1, int(self.entropy_points))).astype(int))
        F = X[:, idx].reshape(n, -1)
        n_cand = int(self.n_candidates) if self.n_candidates is not None else F.shape[1] ** 2
        sets: dict[bytes, int] = {}
        members: list[np.ndarray] = []
        counts: list[float] = []
        n_leaves = 0
        for _ in range(int(self.n_estimators)):
            lab = random_subspace_partition(F, F, n_cand, int(self.min_samples_leaf), rng, split=self.split,
                                            reg=float(self.reg_covar))
            for leaf in range(int(lab.max()) + 1):
                m = lab == leaf
                n_leaves += 1
                key = np.packbits(m).tobytes()
                if key in sets:
                    counts[sets[key]] += m.sum()
                else:
                    sets[key] = len(members)
                    members.append(m)
                    counts.append(float(m.sum()))
        M = np.array(members)  # (K, N)
        W = M / M.sum(axis=1, keepdims=True)
        mu = np.einsum("kn,nhd->khd", W, X)
        second = np.einsum("kn,nha,nhb->khab", W, X, X)
        w = int(self.smooth)
        if w > 0:  # box filter of the moments over +-w phase steps (truncated at the ends)
            lo, hi = np.clip(np.arange(h) - w, 0, h), np.clip(np.arange(h) + w + 1, 0, h)
            c1 = np.concatenate([np.zeros_like(mu[:, :1]), np.cumsum(mu, axis=1)], axis=1)
            c2 = np.concatenate([np.zeros_like(second[:, :1]), np.cumsum(second, axis=1)], axis=1)
            cnt = (hi - lo).astype(float)
            mean_s = (c1[:, hi] - c1[:, lo]) / cnt[None, :, None]
            second = (c2[:, hi] - c2[:, lo]) / cnt[None, :, None, None]
            cov = second - np.einsum("kha,khb->khab", mean_s, mean_s)
        else:
            cov = second - np.einsum("kha,khb->khab", mu, mu)
        cov = 0.5 * (cov + np.swapaxes(cov, -1, -2)) + float(self.reg_covar) * np.eye(d)
        self.means_ = mu
        self.covariances_ = cov
        self.precisions_ = np.linalg.inv(cov)
        wts = np.asarray(counts) / (n * int(self.n_estimators))
        self.weights_ = wts / wts.sum()
        self.members_ = M
        self.n_models_ = len(M)
        self.n_leaves_total_ = n_leaves
        self.horizon_ = h
        self.n_features_in_ = d
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise not_fitted("this TrajectoryStyleEnsemble is not fitted yet; call fit first")

    def _evidence_terms(self, noise: float) -> tuple[np.ndarray, np.ndarray]:
        """``S^-1`` ``(K, H, d, d)`` and ``log det S`` ``(K, H)`` for ``S = Sigma + noise^2 I``
        (cached per noise level, so one evidence evaluation is a few array products)."""
        cache = getattr(self, "_ev_cache", None)
        if cache is None or cache[0] != noise or cache[1] is not self.covariances_:
            S = self.covariances_ + noise**2 * np.eye(self.n_features_in_)
            cache = (noise, self.covariances_, np.linalg.inv(S), np.linalg.slogdet(S)[1])
            self._ev_cache = cache
        return cache[2], cache[3]

    def local_costs(self, x: np.ndarray, t: int, evidence_noise: float = 0.0, phase_window: int = 0,
                    evidence: str = "density") -> np.ndarray:
        """``(K,)`` evidence costs ``J_k(x, t)`` (module docstring) of every local model at phase index ``t``.

        ``evidence="density"``: the negative log density; ``"quadratic"``: the quadratic form only
        (eq. 4.19 without the normalizer)."""
        if evidence not in ("density", "quadratic"):
            raise ValueError(f"evidence must be 'density' or 'quadratic', got {evidence!r}")
        self._check_fitted()
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.n_features_in_,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x must be a finite ({self.n_features_in_},) vector, got {x!r}")
        if int(t) != t or not 0 <= t < self.horizon_:
            raise ValueError(f"t must be a phase index in [0, {self.horizon_}), got {t!r}")
        if not (np.isfinite(evidence_noise) and evidence_noise >= 0):
            raise ValueError(f"evidence_noise must be >= 0, got {evidence_noise!r}")
        lag = int(phase_window)
        ts = np.clip(np.arange(int(t) - lag, int(t) + lag + 1), 0, self.horizon_ - 1)
        Sinv, logdet = self._evidence_terms(float(evidence_noise))
        diff = x - self.means_[:, ts]  # (K, S, d)
        J = 0.5 * np.einsum("ksa,ksab,ksb->ks", diff, Sinv[:, ts], diff)
        if evidence == "density":
            J = J + 0.5 * (logdet[:, ts] + self.n_features_in_ * _LOG2PI)
        if J.shape[1] == 1:
            return J[:, 0]
        mn = J.min(axis=1, keepdims=True)
        return mn[:, 0] - np.log(np.exp(-(J - mn)).mean(axis=1))


class StyleAdaptationPolicy(ParamsMixin):
    """Write with the most probable style, re-inferred every step (eq. 4.16, Fig. 4.6, 4.18).

    Args:
        ensemble: a fitted :class:`TrajectoryStyleEnsemble` in board coordinates (m), whose phase
            grid spans the episode.
        transition: ``"leaky"`` (default, :func:`leaky_transition` with ``switch_prob``),
            ``"identity"``, ``"uniform"`` or an ``(K, K)`` row-stochastic array.
        switch_prob: ``eps`` of the leaky prior, per control step.
        evidence_scale: ``beta`` of eq. 4.16.
        evidence_noise: ``sigma_e`` (m) of the evidence (module docstring).
        phase_window: phase steps of the evidence's timing tolerance.
        evidence: ``"density"`` or ``"quadratic"`` (see :meth:`TrajectoryStyleEnsemble.local_costs`).
        stiffness: in-plane stiffness (N/m): a scalar or a ``(2, 2)`` matrix.
        encoder: ``encoder(x_ref, K, f_n, k_n) -> action`` (the env's ``encode_impedance_action``).
        normal_force, normal_stiffness: pen pressing force (N) and normal stiffness (N/m).
        tip_index, phase_index: where the pen position ``(u, v)`` and the phase sit in the
            observation (14 and 21 in ``KukaLetterWriting-v0``).
        phase_lead: added to the observed phase to pick the reference (the env compares with the
            next step's target; pass ``1 / n_steps``).
        name: label for benchmarks.

    The constructor stores its arguments unchanged (scikit-learn convention); :meth:`reset`
    validates them and builds the filter (the first :meth:`act` resets when :meth:`reset` was never
    called). ``sklearn.base.clone`` keeps the fitted ``ensemble``.

    Attributes after :meth:`reset`: ``filter_`` (the :class:`ModeFilter`), ``stiffness_`` (the
    symmetric ``(2, 2)`` stiffness), ``mode_`` (the local model followed), ``belief_history_``
    ``list[(K,)]``, ``mode_history_``, ``reference_history_``.
    """

    def __init__(self, ensemble: TrajectoryStyleEnsemble, transition: str | np.ndarray = "leaky",
                 switch_prob: float = 1e-3, evidence_scale: float = 1.0, evidence_noise: float = 5e-3,
                 phase_window: int = 0, evidence: str = "quadratic", stiffness: float | np.ndarray = 500.0,
                 encoder: Callable[..., np.ndarray] | None = None, normal_force: float = 3.0,
                 normal_stiffness: float = 300.0, tip_index: int = 14, phase_index: int = 21,
                 phase_lead: float = 0.0, name: str = "style-adaptation") -> None:
        self.ensemble = ensemble
        self.transition = transition
        self.switch_prob = switch_prob
        self.evidence_scale = evidence_scale
        self.evidence_noise = evidence_noise
        self.phase_window = phase_window
        self.evidence = evidence
        self.stiffness = stiffness
        self.encoder = encoder
        self.normal_force = normal_force
        self.normal_stiffness = normal_stiffness
        self.tip_index = tip_index
        self.phase_index = phase_index
        self.phase_lead = phase_lead
        self.name = name

    def __sklearn_clone__(self) -> "StyleAdaptationPolicy":
        """``sklearn.base.clone``: the other parameters cloned as usual, the fitted ``ensemble``
        shared (the policy only reads it; a clone of it would be unfitted)."""
        from sklearn.base import clone

        params = {k: (v if k == "ensemble" else clone(v, safe=False)) for k, v in self.get_params(deep=False).items()}
        return type(self)(**params)

    def _setup(self) -> tuple[ModeFilter, np.ndarray]:
        """Validate the parameters; the (unreset) mode filter and the symmetric stiffness they give."""
        ensemble = self.ensemble
        ensemble._check_fitted()
        if self.evidence not in ("density", "quadratic"):
            raise ValueError(f"evidence must be 'density' or 'quadratic', got {self.evidence!r}")
        k = np.asarray(self.stiffness, dtype=np.float64)
        K = k * np.eye(2) if k.ndim == 0 else k
        if K.shape != (2, 2) or not np.all(np.isfinite(K)) or np.any(np.linalg.eigvalsh(0.5 * (K + K.T)) < 0):
            raise ValueError(f"stiffness must be a non-negative scalar or a symmetric PSD (2, 2) matrix, got {self.stiffness!r}")
        phase_window = self.phase_window
        if int(phase_window) != phase_window or phase_window < 0:
            raise ValueError(f"phase_window must be a non-negative integer, got {phase_window!r}")
        transition = self.transition
        if isinstance(transition, str):
            if transition == "leaky":
                T: Any = leaky_transition(ensemble.weights_, self.switch_prob)
            elif transition in ("identity", "uniform"):
                T = transition
            else:
                raise ValueError(f"transition must be 'leaky', 'identity', 'uniform' or a (K, K) array, got {transition!r}")
        else:
            T = np.asarray(transition, dtype=np.float64)
        return ModeFilter(T, n_modes=ensemble.n_models_, evidence_scale=self.evidence_scale), 0.5 * (K + K.T)

    # ------------------------------------------------------------------ episode
    def reset(self, mode: int | None = None, confidence: float = 1.0, belief: np.ndarray | None = None) -> "StyleAdaptationPolicy":
        """Start an episode intending local model ``mode`` with belief ``confidence`` on it (the
        rest spread by the model weights), or from an explicit ``belief``; default: the weights.

        Validates the parameters and builds ``filter_`` from them (the policy's "fit"); :meth:`act`
        and :meth:`observe` reset first when this was never called."""
        filter_, stiffness = self._setup()
        w = self.ensemble.weights_
        if belief is not None:
            z = np.asarray(belief, dtype=np.float64)
        elif mode is None:
            z = w.copy()
        else:
            if int(mode) != mode or not 0 <= mode < len(w):
                raise ValueError(f"mode must be an integer in [0, {len(w)}), got {mode!r}")
            if not 0.0 < confidence <= 1.0:
                raise ValueError(f"confidence must lie in (0, 1], got {confidence!r}")
            rest = w.copy()
            rest[int(mode)] = 0.0
            z = (1.0 - confidence) * rest / max(rest.sum(), 1e-300)
            z[int(mode)] = confidence
        filter_.reset(z)  # validates the transition and evidence_scale, and the belief
        self.filter_, self.stiffness_ = filter_, stiffness
        self._normal_force, self._normal_stiffness = float(self.normal_force), float(self.normal_stiffness)
        self._tip_index, self._phase_index = int(self.tip_index), int(self.phase_index)
        self._phase_lead = float(self.phase_lead)
        self.mode_ = int(np.argmax(z))
        self.belief_history_: list[np.ndarray] = [self.filter_.belief_.copy()]
        self.mode_history_: list[int] = [self.mode_]
        self.reference_history_: list[np.ndarray] = []
        self._started = False
        return self

    def _ensure_reset(self) -> None:
        if "_started" not in self.__dict__:
            self.reset()

    def _index(self, phase: float) -> int:
        h = self.ensemble.horizon_
        return int(round(min(max(float(phase), 0.0), 1.0) * (h - 1)))

    def observe(self, tip: np.ndarray, phase: float) -> np.ndarray:
        """Update the belief with the pen position ``tip`` (2,) at ``phase`` (eq. 4.16); returns ``z``."""
        self._ensure_reset()
        J = self.ensemble.local_costs(np.asarray(tip, dtype=np.float64)[:2], self._index(phase),
                                      self.evidence_noise, int(self.phase_window), self.evidence)
        z = self.filter_.update(J)
        self.mode_ = self.filter_.mode_
        self.belief_history_.append(z.copy())
        self.mode_history_.append(self.mode_)
        return z

    def reference(self, phase: float) -> np.ndarray:
        """The followed model's reference point (2,) at ``phase`` (linear interpolation)."""
        self._ensure_reset()
        mu = self.ensemble.means_[self.mode_]
        s = min(max(float(phase), 0.0), 1.0) * (len(mu) - 1)
        i = min(int(s), len(mu) - 2)
        a = s - i
        return (1 - a) * mu[i] + a * mu[i + 1]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Belief update from the observed pen position (after the first step), then the encoded
        impedance action towards the most probable model's next reference point."""
        if self.encoder is None:
            raise ValueError("this StyleAdaptationPolicy has no encoder; pass encoder=env.unwrapped.encode_impedance_action")
        self._ensure_reset()
        obs = np.asarray(obs, dtype=np.float64)
        phase = float(obs[self._phase_index])
        if self._started:
            self.observe(obs[self._tip_index:self._tip_index + 2], phase)
        self._started = True
        x_ref = self.reference(phase + self._phase_lead)
        self.reference_history_.append(x_ref)
        return self.encoder(x_ref, self.stiffness_, self._normal_force, self._normal_stiffness)

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        """Stable-Baselines3-style ``predict`` (returns ``(action, None)``)."""
        return self.act(obs), None
