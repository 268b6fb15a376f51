"""Variable-impedance execution of a learned trajectory cost (thesis 3.3, 3.6.3, Fig. 3.15-3.16).

:class:`ImpedancePolicy` plays a reference trajectory ``x^r_t`` ``(T, 2)`` with a stiffness
``K_t`` ``(T, 2, 2)`` (eq. 3.1) in any environment whose action encodes a reference point and a
stiffness matrix, e.g. ``iocgym/KukaLetterWriting-v0`` (the benchmark passes the environment's
``encode_impedance_action`` as ``encoder``; agents never import environments). The schedule
comes from any source: a fitted ``StructuredCostIOC`` / ``GaussianTrajectoryModel``
(:meth:`ImpedancePolicy.from_cost_model`, eq. 3.5), constant baselines
(:meth:`ImpedancePolicy.constant`), or another letter's local stiffness profile
(:meth:`ImpedancePolicy.transfer`, Fig. 3.16).

Stiffness units. Eq. 3.5 gives ``K_t`` of a unit point mass in the data units of the
precisions; a real arm needs N/m. :func:`stiffness_from_gains` keeps the *shape* of the learned
profile and maps its scale to a physical range: ``K_phys = s K_t`` with ``s`` chosen so that the
``quantile`` (0.9) of all principal stiffnesses over time equals ``k_max``, then every
principal stiffness is clipped to ``[k_min, k_max]`` (a single global scale preserves the
ratios the cost encodes; the quantile keeps the aligned end point, whose precision diverges,
from flattening the rest). Both choices are arguments.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from iocgym.agents._params import ParamsMixin
from iocgym.core.checks import finite_float, integer

Encoder = Callable[..., np.ndarray]


def _check_schedule(reference: Any, stiffness: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated float64 copies (never views of the caller's arrays)."""
    ref = np.array(reference, dtype=np.float64)
    K = np.array(stiffness, dtype=np.float64)
    if ref.ndim != 2 or ref.shape[1] != 2 or ref.shape[0] < 2:
        raise ValueError(f"reference must have shape (T >= 2, 2), got {ref.shape}")
    if K.shape != (ref.shape[0], 2, 2):
        raise ValueError(f"stiffness must have shape (T, 2, 2) = ({ref.shape[0]}, 2, 2), got {K.shape}")
    if not (np.all(np.isfinite(ref)) and np.all(np.isfinite(K))):
        raise ValueError("reference and stiffness must be finite")
    if not np.allclose(K, np.swapaxes(K, 1, 2), atol=1e-9 * max(1.0, np.abs(K).max())):
        raise ValueError("stiffness matrices must be symmetric")
    if np.any(np.linalg.eigvalsh(K) < -1e-9 * max(1.0, np.abs(K).max())):
        raise ValueError("stiffness matrices must be positive semi-definite")
    return ref, K


def tangent_frames(reference: np.ndarray) -> np.ndarray:
    """Local (Frenet) frames ``F_t = [tangent, normal]`` ``(T, 2, 2)`` of a path (eq. 3.7).

    ``alpha_t = atan2(dx_2, dx_1)`` from central differences; the normal is the tangent turned by
    +90 deg. Where the path stands still (speed below 1e-9 of its largest), the nearest defined
    tangent is used.
    """
    ref = np.asarray(reference, dtype=np.float64)
    vel = np.gradient(ref, axis=0)
    speed = np.linalg.norm(vel, axis=1)
    ok = speed > 1e-9 * max(speed.max(), 1e-300)
    if not ok.any():
        raise ValueError("the reference does not move; its tangent frames are undefined")
    idx = np.arange(len(ref))
    valid = idx[ok]
    src = valid[np.abs(valid[None, :] - idx[:, None]).argmin(axis=1)]  # nearest moving sample
    tan = vel[src] / speed[src, None]
    nor = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
    return np.stack([tan, nor], axis=2)


def to_local(reference: np.ndarray, stiffness: np.ndarray) -> np.ndarray:
    """``F_t^T K_t F_t``: the stiffness in the path's tangent/normal frame (eq. 3.7)."""
    F = tangent_frames(reference)
    return np.einsum("tji,tjk,tkl->til", F, stiffness, F)


def from_local(reference: np.ndarray, local_stiffness: np.ndarray) -> np.ndarray:
    """``F_t K_loc,t F_t^T``: a local stiffness profile laid along another path (Fig. 3.16)."""
    F = tangent_frames(reference)
    return np.einsum("tij,tjk,tlk->til", F, local_stiffness, F)


def _resample(values: np.ndarray, n: int) -> np.ndarray:
    src = np.linspace(0.0, 1.0, len(values))
    dst = np.linspace(0.0, 1.0, n)
    flat = values.reshape(len(values), -1)
    out = np.stack([np.interp(dst, src, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return out.reshape((n,) + values.shape[1:])


def stiffness_from_gains(
    gains: np.ndarray, k_min: float = 100.0, k_max: float = 2000.0, quantile: float = 0.9
) -> np.ndarray:
    """Map eq. 3.5 gains ``K_t`` ``(T, 2, 2)`` (unit mass, data units) to N/m (module docstring).

    Raises:
        ValueError: ``0 < k_min <= k_max`` violated, quantile outside (0, 1], or gains all zero.
    """
    G = np.asarray(gains, dtype=np.float64)
    if G.ndim != 3 or G.shape[1:] != (2, 2) or not np.all(np.isfinite(G)):
        raise ValueError(f"gains must be finite with shape (T, 2, 2), got {G.shape}")
    if not (0 < k_min <= k_max < np.inf) or not (0 < quantile <= 1):
        raise ValueError(f"need 0 < k_min <= k_max < inf and 0 < quantile <= 1, got {k_min}, {k_max}, {quantile}")
    vals, vecs = np.linalg.eigh(0.5 * (G + np.swapaxes(G, 1, 2)))
    ref_val = float(np.quantile(vals, quantile))
    if ref_val <= 0:
        raise ValueError("the gains have no positive stiffness to scale")
    vals = np.clip(vals * (k_max / ref_val), k_min, k_max)
    return np.einsum("tij,tj,tkj->tik", vecs, vals, vecs)


class ImpedancePolicy(ParamsMixin):
    """Plays ``x^r_t`` with stiffness ``K_t`` (eq. 3.1) through an impedance action encoder.

    scikit-learn conventions: the constructor stores its arguments unchanged; :meth:`fit` (which
    needs no data) validates them and copies the schedule into ``reference_`` / ``stiffness_``.
    :meth:`act`, :meth:`command` and the other methods fit on first use, and again after
    ``set_params`` or after a parameter attribute was replaced by another object, so a policy
    made by ``make(...)`` can be run directly; the schedule it plays is a copy taken then,
    unaffected by later in-place changes of the caller's arrays (call :meth:`fit` to take them).

    Args:
        reference: ``(T, 2)`` reference points (board coordinates, m), uniform in phase.
        stiffness: ``(T, 2, 2)`` symmetric PSD stiffness matrices (N/m) in the same axes.
        encoder: ``encoder(x_ref (2,), K (2, 2), f_n, k_n) -> action``, e.g.
            ``env.unwrapped.encode_impedance_action``; required by :meth:`act`.
        normal_force: pen pressing force ``f_n`` (N) passed to the encoder.
        normal_stiffness: normal stiffness ``k_n`` (N/m) passed to the encoder.
        phase_index: index of the task phase in the observation (21 in KukaLetterWriting).
        phase_lead: added to the observed phase before look-up (the environment compares the
            tip with the target one step later, so pass ``1 / n_steps``).
        name: label used by benchmarks.

    Attributes (after :meth:`fit` or the first use):
        reference_, stiffness_: the schedule (validated float64 copies).
    """

    def __init__(
        self,
        reference: np.ndarray,
        stiffness: np.ndarray,
        encoder: Encoder | None = None,
        normal_force: float = 3.0,
        normal_stiffness: float = 300.0,
        phase_index: int = 21,
        phase_lead: float = 0.0,
        name: str = "impedance",
    ) -> None:
        self.reference = reference
        self.stiffness = stiffness
        self.encoder = encoder
        self.normal_force = normal_force
        self.normal_stiffness = normal_stiffness
        self.phase_index = phase_index
        self.phase_lead = phase_lead
        self.name = name

    # -------------------------------------------------------------- fitting (validation)
    _SCHEDULE_PARAMS = ("reference", "stiffness", "normal_force", "normal_stiffness", "phase_index", "phase_lead")

    def _schedule(self) -> tuple[np.ndarray, np.ndarray]:
        """The validated ``(reference, stiffness)`` copies of the parameters."""
        return _check_schedule(self.reference, self.stiffness)

    def fit(self, X: Any = None, y: Any = None) -> "ImpedancePolicy":
        """Validate the parameters and copy the schedule (no data needed; ``X``, ``y`` are ignored).

        Raises:
            ValueError: a schedule of the wrong shape, not finite, not symmetric PSD, or a
                negative / non-finite ``normal_force``, ``normal_stiffness`` or ``phase_lead``.
        """
        ref, K = self._schedule()
        force, stiffness, lead = (finite_float(label, getattr(self, label), 0.0)
                                  for label in ("normal_force", "normal_stiffness", "phase_lead"))
        phase_index = integer("phase_index", self.phase_index)  # an index of obs: negative counts from the end
        self.reference_, self.stiffness_ = ref, K
        self._normal_force, self._normal_stiffness = force, stiffness
        self._phase_index, self._phase_lead = phase_index, lead
        self._T = len(ref)
        self._mark_resolved(self._SCHEDULE_PARAMS)
        return self

    def _ensure_fitted(self) -> None:
        """Fit unless already fitted for the current parameter objects (a cheap identity check)."""
        if not self._resolved_for_current(self._SCHEDULE_PARAMS):
            self.fit()

    def _label(self) -> str:
        return self.name

    # -------------------------------------------------------------- constructors
    @classmethod
    def constant(cls, reference: np.ndarray, stiffness: float | np.ndarray, **kwargs: Any) -> "ImpedancePolicy":
        """A constant-stiffness baseline: ``K_t = k I`` (scalar) or a fixed ``(2, 2)`` matrix (fitted)."""
        ref = np.asarray(reference, dtype=np.float64)
        k = np.asarray(stiffness, dtype=np.float64)
        K = k * np.eye(2) if k.ndim == 0 else k
        if K.shape != (2, 2):
            raise ValueError(f"stiffness must be a scalar or (2, 2), got shape {k.shape}")
        kwargs.setdefault("name", f"constant-{float(np.trace(K)) / 2:g}")
        return cls(ref, np.broadcast_to(K, (len(ref), 2, 2)).copy(), **kwargs).fit()

    @classmethod
    def from_cost_model(
        cls,
        model: Any,
        dt: float,
        k_min: float = 100.0,
        k_max: float = 2000.0,
        quantile: float = 0.9,
        R: float = 1.0,
        n_steps: int | None = None,
        **kwargs: Any,
    ) -> "ImpedancePolicy":
        """From a fitted cost model with ``reference_`` and ``impedance_gains(dt, R)`` (eq. 3.5); fitted.

        ``StructuredCostIOC`` and ``GaussianTrajectoryModel`` both qualify. The gains are
        computed with the execution period ``dt`` and mapped to N/m by
        :func:`stiffness_from_gains`; ``n_steps`` resamples the schedule to ``n_steps`` points.
        """
        if not hasattr(model, "reference_") or not hasattr(model, "impedance_gains"):
            raise ValueError("model must be fitted and provide reference_ and impedance_gains(dt, R)")
        gains, _ = model.impedance_gains(dt, R)
        K = stiffness_from_gains(gains, k_min, k_max, quantile)
        ref = np.asarray(model.reference_, dtype=np.float64)
        if n_steps is not None:
            ref, K = _resample(ref, int(n_steps)), _resample(K, int(n_steps))
        kwargs.setdefault("name", "learned")
        return cls(ref, K, **kwargs).fit()

    def transfer(self, reference: np.ndarray, **kwargs: Any) -> "ImpedancePolicy":
        """This policy's local stiffness (tangent/normal, eq. 3.7) laid along another path (fitted).

        Fig. 3.16: "N" and "W" written with the impedance of "G" — ``K_loc,t = F_t^T K_t F_t``
        from this reference, ``K'_t = F'_t K_loc,t F'_t^T`` along ``reference`` (resampled to
        its length by phase).
        """
        self._ensure_fitted()
        ref = np.asarray(reference, dtype=np.float64)
        local = _resample(to_local(self.reference_, self.stiffness_), len(ref))
        params = dict(encoder=self.encoder, normal_force=self.normal_force, normal_stiffness=self.normal_stiffness,
                      phase_index=self.phase_index, phase_lead=self.phase_lead, name=f"{self._label()}-transfer")
        params.update(kwargs)
        return ImpedancePolicy(ref, from_local(ref, local), **params).fit()

    # -------------------------------------------------------------- execution
    def command(self, phase: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference ``(2,)`` and stiffness ``(2, 2)`` at ``phase`` (linear interpolation)."""
        self._ensure_fitted()
        return self._command(phase)

    def _command(self, phase: float) -> tuple[np.ndarray, np.ndarray]:
        if not np.isfinite(phase):
            raise ValueError(f"phase must be finite, got {phase}")
        s = min(max(float(phase), 0.0), 1.0) * (self._T - 1)
        i = min(int(s), self._T - 2)
        w = s - i
        return (1 - w) * self.reference_[i] + w * self.reference_[i + 1], (1 - w) * self.stiffness_[i] + w * self.stiffness_[i + 1]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The encoded action for observation ``obs`` (uses ``obs[phase_index]``)."""
        if self.encoder is None:
            raise ValueError("this ImpedancePolicy has no encoder; pass encoder=env.unwrapped.encode_impedance_action")
        self._ensure_fitted()
        x_ref, K = self._command(float(obs[self._phase_index]) + self._phase_lead)
        return self.encoder(x_ref, K, self._normal_force, self._normal_stiffness)

    def predict(self, obs: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        """Stable-Baselines3-style ``predict`` (returns ``(action, None)``)."""
        return self.act(obs), None

    def radial_stiffness(self) -> np.ndarray:
        """``n_t^T K_t n_t`` ``(T,)`` along the reference's normal (the radial direction of 3.6.3)."""
        self._ensure_fitted()
        return to_local(self.reference_, self.stiffness_)[:, 1, 1]

    def tangential_stiffness(self) -> np.ndarray:
        """``t_t^T K_t t_t`` ``(T,)`` along the reference's tangent."""
        self._ensure_fitted()
        return to_local(self.reference_, self.stiffness_)[:, 0, 0]


class ConstantImpedancePolicy(ImpedancePolicy):
    """Constant stiffness ``k I`` along ``reference`` (the low/high baselines of 3.6.3).

    Args:
        reference: ``(T, 2)`` reference points.
        stiffness: the scalar ``k`` (N/m, finite and >= 0).
        name: label; ``None``: ``"constant-{k:g}"``.
        encoder, normal_force, normal_stiffness, phase_index, phase_lead: as :class:`ImpedancePolicy`.

    Attributes (after :meth:`fit` or the first use): reference_, stiffness_ ``(T, 2, 2)`` = ``k I``.
    """

    def __init__(
        self,
        reference: np.ndarray,
        stiffness: float = 100.0,
        encoder: Encoder | None = None,
        normal_force: float = 3.0,
        normal_stiffness: float = 300.0,
        phase_index: int = 21,
        phase_lead: float = 0.0,
        name: str | None = None,
    ) -> None:
        super().__init__(reference, stiffness, encoder=encoder, normal_force=normal_force,
                         normal_stiffness=normal_stiffness, phase_index=phase_index, phase_lead=phase_lead, name=name)

    def _schedule(self) -> tuple[np.ndarray, np.ndarray]:
        ref = np.asarray(self.reference, dtype=np.float64)
        k = self.stiffness
        if not np.isfinite(k) or k < 0:
            raise ValueError(f"stiffness must be finite and >= 0 N/m, got {k}")
        if ref.ndim != 2:
            raise ValueError(f"reference must have shape (T, 2), got {ref.shape}")
        return _check_schedule(ref, np.broadcast_to(float(k) * np.eye(2), (len(ref), 2, 2)).copy())

    def _label(self) -> str:
        return f"constant-{self.stiffness:g}" if self.name is None else self.name
