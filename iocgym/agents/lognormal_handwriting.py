"""Handwriting synthesis with a trajectory-level cost ensemble in sigma-lognormal space (thesis 4.4, 4.5, 4.7.2).

Pipeline (Fig. 4.14-4.16):

1. **Time model.** The pen data must carry time for a velocity profile. UJI Pen Characters has
   none (its ``.DT 100`` lines are artificial), but its points come from a Tablet PC digitizer
   that reports at a (nominally) constant rate: point spacing shrinks at corners and stroke ends,
   and consecutive repeats are ticks without a position update. The default time model is
   therefore ``"constant_rate"``: sample ``i`` is at ``t_i = i * dt`` (``dt = 0.01`` s), after
   Gaussian smoothing over ``smooth_sigma`` samples, which spreads the catch-up jumps after
   repeats. ``"dedup_constant_rate"`` drops consecutive repeats first; a callable
   ``(stroke (n, 2)) -> t (n,)`` supplies any other model (e.g. real time stamps).
2. **Alignment.** Characters are normalized (:func:`iocgym.datasets.letters.normalize_character`:
   centred, unit size, y up), grouped by label and stroke count, and every stroke is resampled
   in time to ``n_points`` samples (phase alignment), so a character with ``S`` strokes is one
   ``(n_points, 2 S)`` trajectory (stroke ``s`` in columns ``2s, 2s + 1``).
3. **Trajectory-level ensemble (4.4, Alg. 3).** ``n_estimators`` random partitions of the
   *whole trajectories*: each split picks the best of ``n_candidates`` random axis-aligned
   criteria ``phi = varsigma_{t,l} - eta`` by the information gain (eq. 4.8) of the MaxEnt
   Gaussian (block-diagonal, one 2x2 covariance per time step), and stops when a side would
   hold fewer than ``min_samples_leaf`` trajectories. Each leaf ``k`` of partition ``m`` gets
   the MaxEnt quadratic cost-to-go: the mean trajectory ``mu_k`` and a precision
   ``Sigma_varsigma^-1``, and the weight ``w = |D_k| / (|D| M)`` (eq. 4.9).
4. **Lognormal parameterization (4.5, eq. 4.15).** Each stroke of a leaf's mean is extracted
   into sigma-lognormal components (:func:`iocgym.core.lognormal.extract`); the leaf's precision
   is mapped into parameter space through the position Jacobian ``G`` at that point:
   ``Sigma_hat^-1 = G^T Sigma_varsigma^-1 G`` (+ a weak Gaussian prior on the parameters, which
   makes the directions the trajectory does not determine well-posed). The parameters are the
   solver's unconstrained coordinates ``[log D, t0, mu, logit sigma, theta_s, theta_e]`` plus the
   stroke's start ``x0``, so every sample is a valid lognormal stroke.
5. **Sampling (Fig. 4.15)** picks a leaf with probability ``w`` and draws every stroke's
   parameters from its Gaussian (strokes are conditionally independent given the leaf: "each
   stroke is learned independently", 4.7.2.1, while sharing the leaf keeps the strokes' styles
   consistent), then evaluates eq. 4.12-4.14 at any time grid. **Deformities (Fig. 4.16)**
   inflate the noise of chosen components: ``"proportion"`` (``log D``), ``"alignment"`` (both
   angles together: a rotation), ``"curvature"`` (``theta_e - theta_s``), ``"continuity"``
   (``t0``: the timing overlap with the neighbours, i.e. the smoothness of the transition).

Choices the thesis leaves open, explicit here: ``covariance="block"`` is eq. 4.15's
``diag(Lambda_0, ..., Lambda_T)``; ``covariance="full"`` (default) uses the leaf's full
empirical trajectory covariance (+ ``reg``), which keeps the correlations along a trajectory:
with independent per-step noise the projection onto the few lognormal parameters averages the
noise out and the samples come out far less varied than the writers (the benchmark reports
both). The split criterion always uses the block-diagonal entropy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.linalg import solve_triangular
from threadpoolctl import threadpool_limits

from iocgym.agents._params import ParamsMixin, keep_previous_fit, not_fitted
from iocgym.core import lognormal as ln
from iocgym.core.checks import finite_float, integer
from iocgym.core.checks import random_state as check_random_state
from iocgym.datasets import Character
from iocgym.datasets.letters import normalize_character, smooth_strokes

TimeModel = Callable[[np.ndarray], np.ndarray]

DEFORMITIES = ("proportion", "alignment", "curvature", "continuity")
"""Deformity kinds of Fig. 4.16, see :meth:`LognormalTrajectoryEnsemble.sample`."""

# Prior standard deviations on the internal coordinates [log D, t0 (s), mu, logit sigma,
# theta_s, theta_e] and on x0 (character heights); weak, they only regularize eq. 4.15.
DEFAULT_PRIOR_STD = (0.5, 0.1, 0.5, 1.0, 0.5, 0.5, 0.5)
DEFAULT_DEFORMITY_STD = {"proportion": 0.35, "alignment": 0.35, "curvature": 0.8, "continuity": 0.06}


def constant_rate_times(stroke: np.ndarray, dt: float = 0.01) -> np.ndarray:
    """Time model ``"constant_rate"``: sample ``i`` at ``i * dt`` seconds."""
    return np.arange(len(stroke), dtype=np.float64) * dt


def dedup_stroke(stroke: np.ndarray) -> np.ndarray:
    """Drop consecutive repeated points (keeps the first of each run)."""
    keep = np.concatenate([[True], np.any(np.diff(stroke, axis=0) != 0, axis=1)])
    return stroke[keep]


def prepare_character(
    strokes: Sequence[np.ndarray],
    time_model: str | TimeModel = "constant_rate",
    dt: float = 0.01,
    smooth_sigma: float = 1.0,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Normalize, smooth and time-stamp one character: returns ``(strokes, times)``.

    ``strokes`` are normalized as a whole (unit size, centred, y up); see the module docstring
    for the time models.
    """
    strokes = [np.asarray(s, dtype=np.float64) for s in strokes]
    if time_model == "dedup_constant_rate":
        strokes = [dedup_stroke(s) for s in strokes]
    elif time_model != "constant_rate" and not callable(time_model):
        raise ValueError(f"time_model must be 'constant_rate', 'dedup_constant_rate' or a callable, got {time_model!r}")
    strokes = normalize_character(strokes)
    strokes = smooth_strokes(strokes, smooth_sigma)
    if callable(time_model):
        times = [np.asarray(time_model(s), dtype=np.float64) for s in strokes]
        for s, t in zip(strokes, times):
            if t.shape != (len(s),) or np.any(np.diff(t) <= 0):
                raise ValueError("a time model must return strictly increasing times, one per point")
    else:
        times = [constant_rate_times(s, dt) for s in strokes]
    return strokes, times


def resample_in_time(stroke: np.ndarray, t: np.ndarray, n: int) -> np.ndarray:
    """Linear interpolation of a stroke onto ``n`` equally spaced times over its duration."""
    if len(stroke) == 1:
        return np.repeat(stroke, n, axis=0)
    grid = np.linspace(t[0], t[-1], n)
    return np.stack([np.interp(grid, t, stroke[:, j]) for j in range(2)], axis=1)


# --------------------------------------------------------------------------------------------
# Random partitions of whole trajectories (Alg. 3, eq. 4.8)
# --------------------------------------------------------------------------------------------


def _block_entropy(X: np.ndarray, reg: float) -> float:
    """Entropy of the MaxEnt Gaussian with one 2x2 covariance per time step and stroke.

    ``X`` is ``(n, T, d)``; blocks are the ``(x, y)`` pairs, so ``H = sum 1/2 log det(2 pi e C)``.
    """
    n, T, d = X.shape
    P = X.reshape(n, T, d // 2, 2)
    C = np.einsum("ntsi,ntsj->tsij", P - P.mean(0), P - P.mean(0)) / n + reg * np.eye(2)
    return float(0.5 * np.sum(np.linalg.slogdet(2 * np.pi * np.e * C)[1]))


def random_partition(
    X: np.ndarray, rng: np.random.Generator, n_candidates: int, min_samples_leaf: int, reg: float
) -> list[np.ndarray]:
    """Alg. 3 (RandomSubSpace) on whole trajectories: recursive axis-aligned splits ``varsigma_{t,l} >= eta``.

    At each node ``n_candidates`` random features ``(t, l)`` are drawn; for each, every threshold
    between consecutive sorted values that leaves ``min_samples_leaf`` on both sides is scored
    by the size-weighted information gain ``H(D) - sum_side |D_side|/|D| H(D_side)`` (eq. 4.8
    with the usual weighting) and the best is taken; a node without a positive-gain admissible
    split is a leaf. Returns the leaves as index arrays.
    """
    N, T, d = X.shape
    flat = X.reshape(N, T * d)
    leaves: list[np.ndarray] = []
    stack = [np.arange(N)]
    while stack:
        idx = stack.pop()
        if len(idx) < 2 * min_samples_leaf:
            leaves.append(idx)
            continue
        H = _block_entropy(X[idx], reg)
        best = (0.0, None)
        feats = rng.choice(T * d, size=min(n_candidates, T * d), replace=False)
        for f in feats:
            order = idx[np.argsort(flat[idx, f], kind="stable")]
            vals = flat[order, f]
            for c in range(min_samples_leaf, len(idx) - min_samples_leaf + 1):
                if vals[c] == vals[c - 1]:
                    continue
                L, R = order[:c], order[c:]
                gain = H - (len(L) * _block_entropy(X[L], reg) + len(R) * _block_entropy(X[R], reg)) / len(idx)
                if gain > best[0]:
                    best = (gain, (L, R))
        if best[1] is None:
            leaves.append(idx)
        else:
            stack.extend(best[1])
    return leaves


# --------------------------------------------------------------------------------------------
# One leaf: MaxEnt Gaussian over trajectories mapped into lognormal space (eq. 4.15)
# --------------------------------------------------------------------------------------------


@dataclass
class LognormalLeaf:
    """One local model: per stroke, lognormal parameters ``mean`` (internal coordinates + x0) and covariance factor.

    Attributes:
        members: training indices in the leaf.
        weight: ``|D_k| / (|D| M)``.
        durations: ``(S,)`` stroke durations (seconds), the mean over the members.
        mean_traj: ``(T, 2 S)`` the leaf's mean trajectory (the MaxEnt ``mu``).
        params: per stroke the extracted ``(K_s, 6)`` components of ``mean_traj``.
        theta: per stroke the mean internal coordinates ``(6 K_s + 2,)``.
        chol: per stroke a factor ``L`` with ``L L^T = Sigma_hat`` (eq. 4.15).
        snr_db: per stroke the extraction SNR of the mean.
        spread: per stroke the largest RMS distance of a member from ``mean_traj``.
    """

    members: np.ndarray
    weight: float
    durations: np.ndarray
    mean_traj: np.ndarray
    params: list[np.ndarray] = field(default_factory=list)
    theta: list[np.ndarray] = field(default_factory=list)
    chol: list[np.ndarray] = field(default_factory=list)
    snr_db: list[float] = field(default_factory=list)
    spread: list[float] = field(default_factory=list)


def _theta_of(params: np.ndarray, x0: np.ndarray) -> np.ndarray:
    return np.append(ln.to_internal(params).ravel(), x0)


def _params_of(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, _ = ln.to_params(theta[:-2].reshape(-1, ln.N_PARAMS))
    return p, theta[-2:]


def stroke_jacobian(t: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``(2T, 6K + 2)`` Jacobian ``G`` of the flattened positions w.r.t. the internal coordinates and ``x0``."""
    p, _ = ln.to_params(theta[:-2].reshape(-1, ln.N_PARAMS))
    chain = ln.to_params(theta[:-2].reshape(-1, ln.N_PARAMS))[1].ravel()
    J = ln.position_jacobian(t, p) * chain  # (T, 2, 6K)
    T = len(t)
    J = np.concatenate([J, np.broadcast_to(np.eye(2), (T, 2, 2))], axis=2)
    return J.reshape(2 * T, -1)


class LognormalTrajectoryEnsemble(ParamsMixin):
    """Trajectory-level random-partition ensemble with leaf costs in sigma-lognormal space (4.4-4.5).

    A :class:`~iocgym.agents.protocols.TrajectoryLearner` on ``(N, T, 2 S)`` aligned
    trajectories of ``S`` planar strokes (see the module docstring for the whole pipeline).

    Args:
        n_estimators: ``M``, the number of random partitions.
        n_candidates: random features tried per split (``N_varsigma``); ``None`` = ``sqrt(T d)``.
        min_samples_leaf: ``N_D^min``.
        reg: ridge added to the trajectory covariances (squared character heights).
        covariance: ``"full"`` (leaf's empirical trajectory covariance) or ``"block"`` (eq. 4.15's
            ``diag(Lambda_0..Lambda_T)``).
        prior_std: prior standard deviations of ``[log D, t0, mu, logit sigma, theta_s, theta_e, x0]``.
        snr_threshold, max_components: passed to :func:`iocgym.core.lognormal.extract`.
        max_deviation: eq. 4.15 is a linearization around the leaf's mean, valid near it; a draw
            whose stroke lies farther (RMS) from the leaf's mean stroke than ``max_deviation``
            times the farthest member (at least 0.02 character heights) is redrawn, up to
            ``max_redraws`` times (then the leaf's mean parameters are used). ``None`` disables.
        max_redraws: see ``max_deviation``.
        random_state: seed or Generator.

    Attributes (after ``fit``): ``leaves_`` (list of :class:`LognormalLeaf`), ``weights_``,
    ``n_strokes_``, ``n_points_``, ``partitions_`` (leaf index lists per estimator).
    """

    def __init__(
        self,
        n_estimators: int = 10,
        n_candidates: int | None = None,
        min_samples_leaf: int = 3,
        reg: float = 1e-4,
        covariance: str = "full",
        prior_std: Sequence[float] = DEFAULT_PRIOR_STD,
        snr_threshold: float = 25.0,
        max_components: int = 8,
        max_deviation: float | None = 2.0,
        max_redraws: int = 20,
        random_state: int | np.random.Generator | None = None,
    ) -> None:
        self.n_estimators = n_estimators
        self.n_candidates = n_candidates
        self.max_deviation = max_deviation
        self.max_redraws = max_redraws
        self.min_samples_leaf = min_samples_leaf
        self.reg = reg
        self.covariance = covariance
        self.prior_std = prior_std
        self.snr_threshold = snr_threshold
        self.max_components = max_components
        self.random_state = random_state

    def _check(self) -> None:
        integer("n_estimators", self.n_estimators, 1)
        integer("min_samples_leaf", self.min_samples_leaf, 1)
        integer("max_components", self.max_components, 1)
        integer("max_redraws", self.max_redraws, 0)
        if self.n_candidates is not None:
            integer("n_candidates", self.n_candidates, 1)
        if self.covariance not in ("full", "block"):
            raise ValueError(f"covariance must be 'full' or 'block', got {self.covariance!r}")
        finite_float("reg", self.reg, 0.0, strict=True)
        if self.snr_threshold != np.inf:  # inf: ln.extract adds components up to max_components
            finite_float("snr_threshold", self.snr_threshold)
        if self.max_deviation is not None:
            finite_float("max_deviation", self.max_deviation, 0.0, strict=True)
        try:
            std = np.asarray(self.prior_std, dtype=np.float64)
        except (TypeError, ValueError):
            std = np.zeros(0)
        if std.shape != (7,) or not np.all(np.isfinite(std) & (std > 0)):
            raise ValueError("prior_std needs 7 positive finite values [log D, t0, mu, logit sigma, theta_s, theta_e, x0], "
                             f"got {self.prior_std!r}")

    def fit(self, trajectories: np.ndarray, durations: np.ndarray | None = None) -> "LognormalTrajectoryEnsemble":
        """Fit on ``(N, T, 2 S)`` trajectories; ``durations`` ``(N, S)`` seconds per stroke (default 1 s).
        A fit that raises leaves the previous fit as it was."""
        with keep_previous_fit(self):
            return self._fit(trajectories, durations)

    def _fit(self, trajectories: np.ndarray, durations: np.ndarray | None) -> "LognormalTrajectoryEnsemble":
        self._check()
        X = np.asarray(trajectories, dtype=np.float64)
        if X.ndim != 3 or X.shape[2] % 2 or X.shape[2] == 0 or X.shape[1] < 3:
            raise ValueError(f"trajectories must have shape (N, T >= 3, 2 S), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("trajectories contain NaN or inf")
        N, T, d = X.shape
        S = d // 2
        if N < 1:
            raise ValueError("need at least one trajectory")
        dur = np.ones((N, S)) if durations is None else np.asarray(durations, dtype=np.float64)
        if dur.shape != (N, S) or np.any(~np.isfinite(dur)) or np.any(dur <= 0):
            raise ValueError(f"durations must be positive, shape {(N, S)}, got {dur.shape}")
        rng = np.random.default_rng(self.random_state)
        n_cand = self.n_candidates or max(1, int(round(np.sqrt(T * d))))
        self.n_strokes_, self.n_points_ = S, T
        self.partitions_ = [random_partition(X, rng, n_cand, self.min_samples_leaf, self.reg) for _ in range(self.n_estimators)]
        cache: dict[tuple[int, ...], LognormalLeaf] = {}
        self.leaves_: list[LognormalLeaf] = []
        warm: list[np.ndarray | None] = [None] * S
        with threadpool_limits(1):  # small dense algebra: BLAS threads only add overhead
            for leaves in self.partitions_:
                for idx in leaves:
                    key = tuple(sorted(idx.tolist()))
                    if key not in cache:
                        cache[key] = self._fit_leaf(X, dur, np.array(key), warm)
                    leaf = cache[key]
                    self.leaves_.append(
                        LognormalLeaf(leaf.members, len(idx) / (N * self.n_estimators), leaf.durations, leaf.mean_traj,
                                      leaf.params, leaf.theta, leaf.chol, leaf.snr_db, leaf.spread)
                    )
        self.weights_ = np.array([lf.weight for lf in self.leaves_])
        return self

    def _fit_leaf(self, X: np.ndarray, dur: np.ndarray, idx: np.ndarray, warm: list) -> LognormalLeaf:
        Xl = X[idx]
        n, T, d = Xl.shape
        mu = Xl.mean(0)
        durations = dur[idx].mean(0)
        leaf = LognormalLeaf(idx, 0.0, durations, mu)
        for s in range(d // 2):
            t = np.linspace(0.0, durations[s], T)
            m_s = mu[:, 2 * s:2 * s + 2]
            init = warm[s] if warm[s] is not None else None
            if np.ptp(m_s, axis=0).max() <= 1e-9:  # a dot: one negligible component at the point
                fit = ln.LognormalFit(np.array([[1e-9, -0.01, np.log(max(durations[s], 1e-2) / 2), 0.3, 0.0, 0.0]]),
                                      m_s.mean(0), float("inf"), float("inf"), t)
            else:
                fit = ln.extract(t, m_s, snr_threshold=self.snr_threshold, max_components=self.max_components)
            if init is not None and fit.snr_db < self.snr_threshold:
                alt = ln.extract(t, m_s, snr_threshold=self.snr_threshold, max_components=self.max_components, init=init)
                if alt.snr_db > fit.snr_db:
                    fit = alt
            warm[s] = fit.params
            theta = _theta_of(fit.params, fit.x0)
            G = stroke_jacobian(t, theta)
            D = Xl[:, :, 2 * s:2 * s + 2] - m_s  # (n, T, 2)
            if self.covariance == "block":
                C = np.einsum("nti,ntj->tij", D, D) / n + self.reg * np.eye(2)
                Pb = np.linalg.inv(C)  # (T, 2, 2) the Lambda_t of eq. 4.15
                Gr = G.reshape(T, 2, -1)
                A = np.einsum("tai,tab,tbj->ij", Gr, Pb, Gr)
            else:
                F = D.reshape(n, 2 * T) / np.sqrt(n)  # Sigma = F^T F + reg I (Woodbury inverse)
                core = np.linalg.inv(np.eye(n) * self.reg + F @ F.T)
                GF = F @ G
                A = (G.T @ G - GF.T @ core @ GF) / self.reg
            K = len(fit.params)
            prior = np.concatenate([np.tile(self.prior_std[:6], K), [self.prior_std[6]] * 2])
            A = 0.5 * (A + A.T) + np.diag(1.0 / prior**2)
            # Sigma_hat = A^-1; a factor L with L L^T = A^-1 from the Cholesky factor of A
            Lc = np.linalg.cholesky(A)
            Linv = solve_triangular(Lc, np.eye(len(A)), lower=True)
            leaf.params.append(fit.params)
            leaf.theta.append(theta)
            leaf.chol.append(Linv.T)
            leaf.snr_db.append(fit.snr_db)
            leaf.spread.append(float(np.sqrt(np.mean(np.sum(D**2, axis=2), axis=1)).max()))
        return leaf

    # ------------------------------------------------------------------ sampling

    def _check_fitted(self) -> None:
        if not hasattr(self, "leaves_"):
            raise not_fitted("this ensemble is not fitted yet; call fit(trajectories) first")

    def sample_parameters(
        self,
        n: int,
        rng: np.random.Generator | int | None = None,
        deformity: str | Sequence[str] | None = None,
        deformity_scale: float = 1.0,
        components: Sequence[int] | None = None,
        noise_scale: float = 1.0,
        deformity_rng: np.random.Generator | int | None = None,
    ) -> list[tuple[int, list[np.ndarray], list[np.ndarray]]]:
        """Draw ``n`` characters' lognormal parameters: a list of ``(leaf index, [params_s], [x0_s])``.

        ``noise_scale`` multiplies the learned standard deviations (1 = the model). ``deformity``
        (one or several of :data:`DEFORMITIES`) adds independent noise of standard deviation
        ``deformity_scale * DEFAULT_DEFORMITY_STD[kind]`` to ``components`` (indices into each
        stroke's components; default one random component per stroke): the controlled
        deformities of Fig. 4.16. The deformity's draws (its components and noise) come from
        ``rng`` after each stroke's own draw, unless ``deformity_rng`` is given: then ``rng``
        draws exactly what it draws without a deformity, so one ``rng`` seed gives the same
        characters plain and deformed (a side-by-side comparison, as in Fig. 4.16).
        """
        self._check_fitted()
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        kinds = [] if deformity is None else ([deformity] if isinstance(deformity, str) else list(deformity))
        bad = [k for k in kinds if k not in DEFORMITIES]
        if bad:
            raise ValueError(f"unknown deformity {bad}; allowed: {DEFORMITIES}")
        if noise_scale < 0 or deformity_scale < 0:
            raise ValueError("noise_scale and deformity_scale must be >= 0")
        rng = np.random.default_rng(rng)
        deform_rng = rng if deformity_rng is None else np.random.default_rng(deformity_rng)
        which = rng.choice(len(self.leaves_), size=n, p=self.weights_ / self.weights_.sum())
        out = []
        for k in which:
            leaf = self.leaves_[k]
            plist, xlist = [], []
            for s in range(self.n_strokes_):
                th = self._draw(leaf, s, rng, noise_scale)
                q = th[:-2].reshape(-1, ln.N_PARAMS)
                if kinds:
                    K = len(q)
                    if components is None:
                        comps = [int(deform_rng.integers(K))]
                    else:
                        comps = [c for c in components if 0 <= c < K]
                    for kind in kinds:
                        sd = deformity_scale * DEFAULT_DEFORMITY_STD[kind]
                        for c in comps:
                            e = deform_rng.standard_normal() * sd
                            if kind == "proportion":
                                q[c, 0] += e
                            elif kind == "alignment":
                                q[c, 4:6] += e
                            elif kind == "curvature":
                                q[c, 4] -= e / 2
                                q[c, 5] += e / 2
                            else:  # continuity
                                q[c, 1] += e
                p, x0 = _params_of(th)
                plist.append(p)
                xlist.append(x0)
            out.append((int(k), plist, xlist))
        return out

    def _draw(self, leaf: LognormalLeaf, s: int, rng: np.random.Generator, noise_scale: float) -> np.ndarray:
        """One draw of stroke ``s``'s internal coordinates from the leaf's Gaussian (with redraws, see ``max_deviation``)."""
        mean = leaf.theta[s]
        if noise_scale == 0:
            return mean.copy()
        T = len(leaf.mean_traj)
        t = np.linspace(0.0, leaf.durations[s], T)
        target = leaf.mean_traj[:, 2 * s:2 * s + 2]
        limit = None if self.max_deviation is None else self.max_deviation * max(leaf.spread[s], 0.02)
        for _ in range(max(self.max_redraws, 1)):
            th = mean + noise_scale * (leaf.chol[s] @ rng.standard_normal(len(mean)))
            if limit is None:
                return th
            p, x0 = _params_of(th)
            if np.sqrt(np.mean(np.sum((ln.position(t, p, x0) - target) ** 2, axis=1))) <= limit:
                return th
        return mean.copy()

    def sample(self, n: int, rng: np.random.Generator | int | None = None, **kwargs) -> np.ndarray:
        """``(n, T, 2 S)`` sampled trajectories on each leaf's time grid (Fig. 4.15); kwargs as :meth:`sample_parameters`."""
        draws = self.sample_parameters(n, rng, **kwargs)
        T = self.n_points_
        out = np.empty((n, T, 2 * self.n_strokes_))
        for i, (k, plist, xlist) in enumerate(draws):
            for s in range(self.n_strokes_):
                t = np.linspace(0.0, self.leaves_[k].durations[s], T)
                out[i, :, 2 * s:2 * s + 2] = ln.position(t, plist[s], xlist[s])
        return out


# --------------------------------------------------------------------------------------------
# The handwriting model over characters
# --------------------------------------------------------------------------------------------


@dataclass
class SyntheticCharacter:
    """A synthesized character: strokes in the normalized frame (unit size, y up) and their times.

    Attributes:
        label: the character.
        strokes: ``(n_i, 2)`` pen positions per stroke.
        times: ``(n_i,)`` sample times (seconds) per stroke.
        params: ``(K_i, 6)`` lognormal components per stroke.
        x0: ``(2,)`` start position per stroke.
        leaf: index of the ensemble leaf it came from (its writing style).
    """

    label: str
    strokes: list[np.ndarray]
    times: list[np.ndarray]
    params: list[np.ndarray]
    x0: list[np.ndarray]
    leaf: int

    def velocities(self) -> list[np.ndarray]:
        """The analytic velocity of every stroke (eq. 4.12) at its times."""
        return [ln.velocity(t, p) for t, p in zip(self.times, self.params)]

    def to_character(self, writer: str = "synthetic", session: int = 0) -> Character:
        """As an :class:`iocgym.datasets.Character` (for loaders and renderers that take one)."""
        return Character(self.label, writer, session, [s.copy() for s in self.strokes])


class LognormalHandwritingModel(ParamsMixin):
    """Sigma-lognormal handwriting synthesis from a trajectory-level cost ensemble (4.5, 4.7.2, Fig. 4.14-4.16).

    Per character label and stroke count, a :class:`LognormalTrajectoryEnsemble` over the
    phase-aligned strokes. ``fit`` takes :class:`iocgym.datasets.Character` samples (any
    labels; a group needs at least ``min_group_size`` samples) or, as a
    :class:`~iocgym.agents.protocols.TrajectoryLearner`, an ``(N, T, 2 S)`` array of aligned
    trajectories (one group, 1 s per stroke). :meth:`synthesize` is the data-augmentation API
    (chapter 5): ``n`` new characters of a label with their trajectories and times.

    Args:
        n_estimators, min_samples_leaf, reg, covariance, prior_std, snr_threshold, max_components, max_deviation:
            of each :class:`LognormalTrajectoryEnsemble`.
        n_points: samples per stroke after phase alignment.
        time_model: ``"constant_rate"``, ``"dedup_constant_rate"`` or a callable (module docstring).
        dt: sampling period of the constant-rate time models and of the synthesized output.
        smooth_sigma: Gaussian smoothing of the raw strokes, in samples.
        min_group_size: smallest (label, stroke count) group that gets a model.
        random_state: seed or Generator.

    Attributes (after ``fit``): ``models_`` ``{(label, n_strokes): ensemble}``, ``group_counts_``
    ``{(label, n_strokes): count}``, ``labels_``.
    """

    def __init__(
        self,
        n_estimators: int = 10,
        min_samples_leaf: int = 3,
        n_points: int = 40,
        reg: float = 1e-4,
        covariance: str = "full",
        prior_std: Sequence[float] = DEFAULT_PRIOR_STD,
        snr_threshold: float = 25.0,
        max_components: int = 8,
        max_deviation: float | None = 2.0,
        time_model: str | TimeModel = "constant_rate",
        dt: float = 0.01,
        smooth_sigma: float = 1.0,
        min_group_size: int = 2,
        random_state: int | np.random.Generator | None = None,
    ) -> None:
        self.n_estimators = n_estimators
        self.min_samples_leaf = min_samples_leaf
        self.n_points = n_points
        self.reg = reg
        self.covariance = covariance
        self.prior_std = prior_std
        self.snr_threshold = snr_threshold
        self.max_components = max_components
        self.max_deviation = max_deviation
        self.time_model = time_model
        self.dt = dt
        self.smooth_sigma = smooth_sigma
        self.min_group_size = min_group_size
        self.random_state = random_state

    def _ensemble(self, rng: np.random.Generator) -> LognormalTrajectoryEnsemble:
        return LognormalTrajectoryEnsemble(
            n_estimators=self.n_estimators, min_samples_leaf=self.min_samples_leaf, reg=self.reg,
            covariance=self.covariance, prior_std=self.prior_std, snr_threshold=self.snr_threshold,
            max_components=self.max_components, max_deviation=self.max_deviation, random_state=rng,
        )

    def prepare(self, character: Character | Sequence[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Normalized, smoothed strokes and their times under this model's time model."""
        strokes = character.strokes if isinstance(character, Character) else character
        return prepare_character(strokes, self.time_model, self.dt, self.smooth_sigma)

    def fit(self, data: Sequence[Character] | np.ndarray, labels: Sequence[str] | None = None) -> "LognormalHandwritingModel":
        """Fit one ensemble per (label, stroke count); ``labels`` optionally restricts the labels.
        A fit that raises leaves the previous fit as it was."""
        with keep_previous_fit(self):
            return self._fit(data, labels)

    def _validate_params(self) -> None:
        """Every hyperparameter checked (a ValueError names the first bad one), before any work;
        those of the per-group ensembles too."""
        integer("n_points", self.n_points, 3)
        finite_float("dt", self.dt, 0.0, strict=True)
        finite_float("smooth_sigma", self.smooth_sigma, 0.0)
        integer("min_group_size", self.min_group_size, 1)
        if not callable(self.time_model) and self.time_model not in ("constant_rate", "dedup_constant_rate"):
            raise ValueError(f"time_model must be 'constant_rate', 'dedup_constant_rate' or a callable, got {self.time_model!r}")
        check_random_state("random_state", self.random_state)
        self._ensemble(np.random.default_rng(0))._check()

    def _fit(self, data: Sequence[Character] | np.ndarray, labels: Sequence[str] | None) -> "LognormalHandwritingModel":
        self._validate_params()
        rng = np.random.default_rng(self.random_state)
        base = int(rng.integers(2**62))  # each group gets its own stream: fitting labels apart gives the same models
        self.models_: dict[tuple[str, int], LognormalTrajectoryEnsemble] = {}
        self.group_counts_: dict[tuple[str, int], int] = {}
        self._array_fit = isinstance(data, np.ndarray)
        if self._array_fit:
            self.models_[("_", data.shape[2] // 2 if data.ndim == 3 else 0)] = self._ensemble(rng).fit(data)
            self.group_counts_ = {k: len(data) for k in self.models_}
            self.labels_ = ["_"]
            return self
        chars = list(data)
        if not chars or not all(isinstance(c, Character) for c in chars):
            raise ValueError("fit needs a non-empty sequence of iocgym.datasets.Character or an (N, T, 2S) array")
        wanted = None if labels is None else set(labels)
        groups: dict[tuple[str, int], list[Character]] = {}
        for c in chars:
            if wanted is None or c.label in wanted:
                groups.setdefault((c.label, c.n_strokes), []).append(c)
        for key in sorted(groups):
            members = groups[key]
            if len(members) < self.min_group_size:
                continue
            X, dur = [], []
            for c in members:
                strokes, times = self.prepare(c)
                X.append(np.concatenate([resample_in_time(s, t, int(self.n_points)) for s, t in zip(strokes, times)], axis=1))
                dur.append([max(t[-1] - t[0], self.dt) for t in times])
            grng = np.random.default_rng([base, key[1], *map(ord, key[0])])
            self.models_[key] = self._ensemble(grng).fit(np.stack(X), np.array(dur))
            self.group_counts_[key] = len(members)
        if not self.models_:
            raise ValueError(f"no (label, stroke count) group has >= {self.min_group_size} samples")
        self.labels_ = sorted({k[0] for k in self.models_})
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "models_"):
            raise not_fitted("this model is not fitted yet; call fit(characters) first")

    def combine(self, other: "LognormalHandwritingModel") -> "LognormalHandwritingModel":
        """Add the groups of ``other`` (fitted on other labels, e.g. in another process); returns ``self``.

        Groups are seeded by label, so fitting labels apart and combining gives the same models
        as one fit on all labels with the same ``random_state``.
        """
        self._check_fitted()
        other._check_fitted()
        clash = set(self.models_) & set(other.models_)
        if clash:
            raise ValueError(f"both models have groups {sorted(clash)}")
        self.models_.update(other.models_)
        self.group_counts_.update(other.group_counts_)
        self.labels_ = sorted({k[0] for k in self.models_})
        return self

    def sample(self, n: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """TrajectoryLearner API for an array fit: ``(n, T, 2 S)`` trajectories."""
        self._check_fitted()
        if not self._array_fit:
            raise ValueError("sample(n) is for a model fitted on an array; use synthesize(label, n) for characters")
        return next(iter(self.models_.values())).sample(n, rng)

    def synthesize(
        self,
        label: str,
        n: int,
        rng: np.random.Generator | int | None = None,
        *,
        n_strokes: int | None = None,
        dt: float | None = None,
        deformity: str | Sequence[str] | None = None,
        deformity_scale: float = 1.0,
        components: Sequence[int] | None = None,
        noise_scale: float = 1.0,
        deformity_rng: np.random.Generator | int | None = None,
    ) -> list[SyntheticCharacter]:
        """``n`` synthesized characters ``label`` with their trajectories (the data-augmentation API).

        Args:
            label: a fitted label (``labels_``).
            n: how many.
            rng: seed or Generator (same seed, same characters).
            n_strokes: restrict to that stroke count; default: stroke counts drawn in proportion
                to the training data.
            dt: output sampling period (default the model's ``dt``); strokes are evaluated at
                ``0, dt, 2 dt, ...`` over their duration, like the pen data.
            deformity, deformity_scale, components, noise_scale, deformity_rng: see
                :meth:`LognormalTrajectoryEnsemble.sample_parameters` (Fig. 4.16; with
                ``deformity_rng`` the same ``rng`` gives the same characters plain and deformed).
        """
        self._check_fitted()
        keys = [k for k in self.models_ if k[0] == label and (n_strokes is None or k[1] == n_strokes)]
        if not keys:
            have = sorted(k for k in self.models_ if k[0] == label)
            raise ValueError(f"no model for label {label!r} with n_strokes={n_strokes}; fitted: {have or self.labels_}")
        dt = self.dt if dt is None else float(dt)
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        rng = np.random.default_rng(rng)
        deform_rng = None if deformity_rng is None else np.random.default_rng(deformity_rng)
        counts = np.array([self.group_counts_[k] for k in keys], dtype=float)
        which = rng.choice(len(keys), size=n, p=counts / counts.sum())
        out: list[SyntheticCharacter] = []
        for g in range(len(keys)):
            m = int(np.sum(which == g))
            if m == 0:
                continue
            ens = self.models_[keys[g]]
            for k, plist, xlist in ens.sample_parameters(m, rng, deformity, deformity_scale, components, noise_scale,
                                                          deform_rng):
                times = [np.arange(0.0, ens.leaves_[k].durations[s] + 0.5 * dt, dt) for s in range(ens.n_strokes_)]
                times = [t if len(t) >= 2 else np.array([0.0, dt]) for t in times]
                strokes = [ln.position(t, p, x0) for t, p, x0 in zip(times, plist, xlist)]
                out.append(SyntheticCharacter(label, strokes, times, plist, xlist, k))
        order = rng.permutation(len(out))
        return [out[i] for i in order]

    def heatmap(
        self, label: str, n_samples: int = 200, bins: int = 64, extent: float = 0.8, rng: np.random.Generator | int | None = None,
        n_strokes: int | None = None,
    ) -> np.ndarray:
        """Fig. 4.14: occupancy of sampled trajectories on a ``bins x bins`` grid over ``[-extent, extent]^2``.

        The learned ensemble is folded along time by counting the sampled pen positions per cell
        (normalized to a maximum of 1; row 0 is the top).
        """
        chars = self.synthesize(label, n_samples, rng, n_strokes=n_strokes, dt=self.dt / 4)
        pts = np.concatenate([s for c in chars for s in c.strokes])
        H, _, _ = np.histogram2d(pts[:, 1], pts[:, 0], bins=bins, range=[[-extent, extent], [-extent, extent]])
        H = H[::-1]
        return H / max(H.max(), 1.0)
