"""Operational-space impedance control shared by every arm environment of iocgym.

Implements the impedance law of eq. 2.2 / 3.1,

    u = G(q) - K (x - x_r) - D (dx/dt - dx_r/dt),

mapped to joint torques through the site Jacobian (the Jacobian-transpose form of operational
space control), with

- gravity and bias compensation: ``G`` is MuJoCo's ``qfrc_bias`` (gravity + Coriolis/centrifugal
  terms), i.e. eq. 2.3's ``C(q, dq) dq + G(q)`` is cancelled;
- critical damping from the stiffness (2.3.1: "the damping matrix is determined according to K
  and the critical damping ratio"): for each principal direction ``e_i`` of ``K`` with stiffness
  ``k_i`` the apparent mass is ``m_i = e_i^T Lambda_p e_i`` with ``Lambda_p`` the translational
  block of the operational-space inertia ``Lambda = (J M^{-1} J^T)^{-1}`` at the current
  configuration (of the 6-D task when the orientation task is on: the pen cannot translate
  without the wrist, so the arm is heavier than the 3-D block alone says), and
  ``D = sum_i 2 zeta sqrt(k_i m_i) e_i e_i^T``;
- an optional orientation task (scalar rotational stiffness/damping about the error axis);
- a nullspace posture task ``-k_p (q - q_0) - k_d dq`` projected through the dynamically
  consistent nullspace ``I - J^T Jbar^T``, ``Jbar = M^{-1} J^T (J M^{-1} J^T)^{-1}`` (Khatib
  1987), so it never disturbs the Cartesian task.

Two implementations share this law and its damping design:

- :class:`OperationalSpaceImpedance` computes the torques in Python (``torque(data, x_ref, K,
  D=None, ...)``) for any model, site and dof subset; the caller writes them to its motors and
  holds them over the physics sub-steps of one control period (fine up to a few ms);
- :class:`MujocoCartesianImpedance` writes gains and references into MuJoCo Cartesian
  site-transmission actuators (MJCF from :func:`iocgym.envs.kuka_model.impedance_actuators_xml`)
  so MuJoCo evaluates the spring-damper at every physics step (``set(data, x_ref, k, E, ...)``;
  ``set_planar`` is the same for a stiffness ellipse in a plane, e.g. a writing board, written as
  scalar code for an environment step); this is what the KUKA writing environment uses at 10 ms
  control periods.

The Python controller only reads an ``MjData`` whose position-dependent quantities are current
(``mj_forward``, or ``mj_step`` when a sub-step of staleness is acceptable) and returns
torques; it never writes to ``data``. Units are SI (N/m, N s/m, N m/rad).

Example::

    ctrl = OperationalSpaceImpedance(model, "pen_tip", dofs=range(7), posture=q_home)
    tau = ctrl.torque(data, x_ref, K=np.diag([800.0, 800.0, 300.0]))
    data.ctrl[:] = np.clip(tau, lo, hi)
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import mujoco
import numpy as np

from iocgym.core.checks import integer
from iocgym.envs._checks import is_finite_number


try:  # numpy.linalg.inv's LAPACK kernel without its Python wrapper (a third of a 6x6 inverse's cost)
    from numpy.linalg import _umath_linalg as _ul

    _ul.inv(np.eye(2), signature="d->d")
except Exception:  # pragma: no cover - another numpy layout
    _ul = None


def _inv(a: np.ndarray) -> np.ndarray:
    """``np.linalg.inv`` of a float64 matrix (same LAPACK routine, same result; singular -> LinAlgError)."""
    if _ul is not None:
        try:
            out = _ul.inv(a, signature="d->d")
        except RuntimeWarning:  # warnings turned into errors: singular
            return np.linalg.inv(a)
        if out[0, 0] == out[0, 0]:  # a singular matrix comes back as NaN: let numpy raise its error
            return out
    return np.linalg.inv(a)


def orientation_error(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Rotation-vector-like error ``e`` (3,) with ``R_ref ~ exp([e]x) R`` for small errors.

    ``e = 1/2 sum_i R[:, i] x R_ref[:, i]`` (Siciliano et al., Robotics, eq. 3.85).
    """
    # sum_i a_i x b_i = vee(B A^T - A B^T) with A = R, B = R_ref (written out: np.cross is slow).
    M = R_ref @ R.T
    return 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])


class OperationalSpaceImpedance:
    """Cartesian impedance controller of a MuJoCo site (eq. 2.2 / 3.1) for any serial arm.

    Args:
        model: the ``MjModel``.
        site: name of the controlled site (e.g. the pen tip).
        dofs: indices of the velocity dofs the controller actuates (default: all ``model.nv``).
            Returned torques are ordered like ``dofs``; columns of the Jacobian outside ``dofs``
            are ignored (e.g. other arms or free objects).
        posture: nullspace target joint positions, one per dof in ``dofs`` (default: the
            model's ``qpos0``). Only hinge/slide dofs are supported in ``dofs``.
        damping_ratio: ``zeta`` of the critical damping design (1 = critically damped).
        posture_stiffness: ``k_p`` of the nullspace task in N m/rad (0 disables it).
        posture_damping: ``k_d`` in N m s/rad (default ``2 sqrt(k_p * 0.1)``, critical for a
            0.1 kg m^2 joint inertia).
        orientation_stiffness: rotational stiffness in N m/rad; ``None`` disables the
            orientation task (the nullspace is then that of the 3-D position Jacobian).
        orientation_damping: rotational damping in N m s/rad (default
            ``2 zeta sqrt(k_r * 0.01)``).
        compensate_bias: add ``qfrc_bias`` (gravity + Coriolis) of ``dofs`` to the torque.
        compensate_joint_damping: also cancel the model's viscous joint damping, i.e. add
            ``dof_damping * dq`` to the compensated bias (:meth:`bias`): the friction compensation
            of a torque-controlled arm's joint controllers (the KUKA LWR's own Cartesian impedance
            mode does this), without which a compliant ``K`` yields to the arm's own drag.

    Raises:
        ValueError: unknown site, a dof out of range or on a ball/free joint, a posture of the
            wrong length, negative gains.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str,
        dofs: Iterable[int] | None = None,
        posture: Sequence[float] | np.ndarray | None = None,
        *,
        damping_ratio: float = 1.0,
        posture_stiffness: float = 10.0,
        posture_damping: float | None = None,
        orientation_stiffness: float | None = None,
        orientation_damping: float | None = None,
        compensate_bias: bool = True,
        compensate_joint_damping: bool = False,
    ) -> None:
        site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if site_id < 0:
            names = [model.site(i).name for i in range(model.nsite)]
            raise ValueError(f"unknown site {site!r}; the model has sites {names}")
        dofs_arr = np.arange(model.nv) if dofs is None else np.asarray(list(dofs), dtype=np.int64)
        if dofs_arr.ndim != 1 or dofs_arr.size == 0 or dofs_arr.min() < 0 or dofs_arr.max() >= model.nv:
            raise ValueError(f"dofs must be a non-empty list of indices in [0, {model.nv}), got {dofs_arr}")
        jnt = model.dof_jntid[dofs_arr]
        if np.any(model.jnt_type[jnt] < int(mujoco.mjtJoint.mjJNT_SLIDE)):
            raise ValueError("dofs must belong to hinge or slide joints (ball/free joints are not supported)")
        self._qadr = model.jnt_qposadr[jnt]
        if posture is None:
            posture_arr = model.qpos0[self._qadr].copy()
        else:
            posture_arr = np.asarray(posture, dtype=np.float64)
            if posture_arr.shape != dofs_arr.shape:
                raise ValueError(f"posture must have one value per dof ({dofs_arr.size}), got shape {posture_arr.shape}")
        for name, value in (("damping_ratio", damping_ratio), ("posture_stiffness", posture_stiffness)):
            if not is_finite_number(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if orientation_stiffness is not None and (not is_finite_number(orientation_stiffness) or orientation_stiffness < 0):
            raise ValueError(f"orientation_stiffness must be None or finite >= 0, got {orientation_stiffness}")
        for name, value in (("posture_damping", posture_damping), ("orientation_damping", orientation_damping)):
            if value is not None and (not is_finite_number(value) or value < 0):  # negative damping injects energy
                raise ValueError(f"{name} must be None or finite >= 0, got {value}")
        self.model = model
        self.site = site
        self.site_id = site_id
        self.dofs = dofs_arr
        self.posture = posture_arr
        self.damping_ratio = float(damping_ratio)
        self.posture_stiffness = float(posture_stiffness)
        self.posture_damping = float(2.0 * np.sqrt(posture_stiffness * 0.1) if posture_damping is None else posture_damping)
        self.orientation_stiffness = None if orientation_stiffness is None else float(orientation_stiffness)
        if self.orientation_stiffness is None:
            self.orientation_damping = 0.0
        else:
            self.orientation_damping = float(
                2.0 * damping_ratio * np.sqrt(self.orientation_stiffness * 0.01)
                if orientation_damping is None
                else orientation_damping
            )
        self.compensate_bias = bool(compensate_bias)
        self.compensate_joint_damping = bool(compensate_joint_damping)
        self._all_dofs = dofs_arr.size == model.nv and np.array_equal(dofs_arr, np.arange(model.nv))
        self._other_dofs = np.setdiff1d(np.arange(model.nv), dofs_arr)
        # contiguous dofs / qpos addresses allow cheap slicing in the per-step paths
        self._contiguous = bool(np.all(np.diff(dofs_arr) == 1) and np.all(np.diff(self._qadr) == 1))
        self._qslice = (int(self._qadr[0]), int(self._qadr[-1]) + 1)
        self._vslice = (int(dofs_arr[0]), int(dofs_arr[-1]) + 1)
        self._jac = np.zeros((6, model.nv))
        self._minv_jt = np.zeros((6, model.nv))
        self._eye = np.eye(dofs_arr.size)
        self.last_D: np.ndarray | None = None

    # ------------------------------------------------------------------------------------
    def site_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and rotation matrix (3, 3) of the controlled site (views into data)."""
        return data.site_xpos[self.site_id], data.site_xmat[self.site_id].reshape(3, 3)

    def jacobian(self, data: mujoco.MjData) -> np.ndarray:
        """The (6, len(dofs)) site Jacobian (translation rows first) at the current state."""
        mujoco.mj_jacSite(self.model, data, self._jac[:3], self._jac[3:], self.site_id)
        if self._all_dofs:
            return self._jac
        self._jac[:, self._other_dofs] = 0.0  # dofs outside ``dofs`` are not actuated by this task
        return self._jac[:, self.dofs]

    def inverse_task_inertia(self, data: mujoco.MjData) -> np.ndarray:
        """``Lambda^{-1} = J M^{-1} J^T`` (6, 6) of the site, restricted to ``dofs``."""
        self.jacobian(data)
        return self._inv_lambda(data)

    def _inv_lambda(self, data: mujoco.MjData) -> np.ndarray:
        # self._jac has zero columns outside ``dofs`` (see :meth:`jacobian`), so this is the
        # inverse task inertia seen through the actuated dofs, the others free (M^{-1} couples them).
        mujoco.mj_solveM(self.model, data, self._minv_jt, self._jac)
        return self._jac @ self._minv_jt.T

    @staticmethod
    def _principal(K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k, E = np.linalg.eigh(0.5 * (K + K.T))
        return np.maximum(k, 0.0), E

    def critical_damping(
        self, task_inertia_pos: np.ndarray, K: np.ndarray, principal: tuple[np.ndarray, np.ndarray] | None = None
    ) -> np.ndarray:
        """``D = sum_i 2 zeta sqrt(k_i m_i) e_i e_i^T`` (3, 3) for stiffness ``K`` (3, 3).

        ``m_i = e_i^T Lambda_p e_i`` with ``task_inertia_pos`` = ``Lambda_p`` (3, 3), the
        translational block of the task inertia (:meth:`task_inertia_pos`); ``principal`` may
        pass a known eigendecomposition ``(k (3,), E (3, 3) columns)`` of ``K`` to skip ``eigh``.
        """
        k, E = self._principal(K) if principal is None else principal
        m = (E * (task_inertia_pos @ E)).sum(axis=0)
        return (E * (2.0 * self.damping_ratio * np.sqrt(k * m))) @ E.T

    def task_inertia_pos(self, data: mujoco.MjData) -> np.ndarray:
        """``Lambda_p`` (3, 3): translational block of ``(J M^{-1} J^T)^{-1}`` (6-D task if the
        orientation task is on, else the 3-D position task)."""
        inv_l = self.inverse_task_inertia(data)
        return self._lambda_pos(inv_l if self.orientation_stiffness is not None else np.ascontiguousarray(inv_l[:3, :3]))

    @staticmethod
    def _lambda_pos(inv_l: np.ndarray) -> np.ndarray:
        """Factor ``inv_l`` in place (Cholesky) and return the translational block of its inverse."""
        mujoco.mju_cholFactor(inv_l, 1e-10)
        n = inv_l.shape[0]
        out = np.empty((3, 3))
        col, e = np.empty(n), np.zeros(n)
        for j in range(3):
            e[:] = 0.0
            e[j] = 1.0
            mujoco.mju_cholSolve(col, inv_l, e)
            out[:, j] = col[:3]
        return out

    def torque(
        self,
        data: mujoco.MjData,
        x_ref: np.ndarray,
        K: np.ndarray,
        D: np.ndarray | None = None,
        *,
        xd_ref: np.ndarray | None = None,
        xdd_ref: np.ndarray | None = None,
        force: np.ndarray | None = None,
        R_ref: np.ndarray | None = None,
        principal: tuple[np.ndarray, np.ndarray] | None = None,
        check: bool = True,
    ) -> np.ndarray:
        """Joint torques (len(dofs),) of the impedance law eq. 2.2 / 3.1 at the current state.

        ``tau = J_p^T (K (x_r - x) + D (xd_r - xd) + Lambda_p xdd_r + f) + J_r^T (k_r e_R - d_r w)
        + N^T tau_0 + bias``.

        Args:
            data: the ``MjData`` (kinematics current).
            x_ref: reference position (3,) in world coordinates.
            K: translational stiffness (3, 3) symmetric PSD, or (3,) for a diagonal, N/m.
            D: translational damping (3, 3); ``None`` designs it critically from ``K``
                (:meth:`critical_damping`). The matrix used is kept in :attr:`last_D`.
            xd_ref: reference velocity (3,) (default 0, eq. 3.5 "fixing the velocity reference
                to zero").
            xdd_ref: reference acceleration (3,), world: the inertial feed-forward
                ``Lambda_p xdd_ref``, as in :meth:`MujocoCartesianImpedance.set` (default none).
            force: feed-forward force (3,) in world coordinates (e.g. a desired contact force).
            R_ref: reference orientation (3, 3), used when the orientation task is enabled
                (default: keep the current orientation, i.e. only rotational damping).
            principal: optional ``(k, E)`` eigendecomposition of ``K`` (see
                :meth:`critical_damping`); not checked.
            check: validate shapes and finiteness (callers that validated their inputs
                already, e.g. an environment step, pass ``False`` for speed).

        Raises:
            ValueError: ``x_ref``/``K``/``D`` of the wrong shape or not finite.
        """
        x_ref = np.asarray(x_ref, dtype=np.float64)
        K = np.asarray(K, dtype=np.float64)
        if K.shape == (3,):
            if principal is None:
                principal = (np.maximum(K, 0.0), np.eye(3))
            K = np.diag(K)
        if check:
            if x_ref.shape != (3,) or K.shape != (3, 3):
                raise ValueError(f"x_ref must have shape (3,) and K (3, 3) or (3,), got {x_ref.shape} and {K.shape}")
            if not (np.all(np.isfinite(x_ref)) and np.all(np.isfinite(K))):
                raise ValueError("x_ref and K must be finite")
        J = self.jacobian(data)
        inv_lambda = self._inv_lambda(data)
        qvel = data.qvel if self._all_dofs else data.qvel[self.dofs]
        x, R = self.site_pose(data)
        xd = J[:3] @ qvel
        inv_l = inv_lambda if self.orientation_stiffness is not None else np.ascontiguousarray(inv_lambda[:3, :3])
        lam_p = self._lambda_pos(inv_l)  # also leaves the Cholesky factor of inv_l for the nullspace
        if D is None:
            D = self.critical_damping(lam_p, K, principal)
        else:
            D = np.asarray(D, dtype=np.float64)
            if check and (D.shape != (3, 3) or not np.all(np.isfinite(D))):
                raise ValueError(f"D must be a finite (3, 3) matrix, got shape {D.shape}")
        self.last_D = D
        vel_err = -xd if xd_ref is None else np.asarray(xd_ref, dtype=np.float64) - xd
        F = K @ (x_ref - x) + D @ vel_err
        if force is not None:
            F = F + force
        if xdd_ref is not None:
            F = F + lam_p @ np.asarray(xdd_ref, dtype=np.float64)
        tau = J[:3].T @ F
        if self.orientation_stiffness is not None:
            torque_r = -self.orientation_damping * (J[3:] @ qvel)
            if R_ref is not None:
                torque_r += self.orientation_stiffness * orientation_error(R, R_ref)
            tau += J[3:].T @ torque_r
            Jt = J
        else:
            Jt = J[:3]
        tau += self._nullspace_torque(data, Jt, inv_l, qvel, factored=True)
        if self.compensate_bias:
            tau += self.bias(data)
        return tau

    def bias(self, data: mujoco.MjData) -> np.ndarray:
        """The bias torques of ``dofs`` still to compensate: ``qfrc_bias - qfrc_gravcomp``
        (``+ dof_damping * dq`` with ``compensate_joint_damping``).

        ``qfrc_bias`` is gravity + Coriolis/centrifugal (eq. 2.3's ``C dq + G``); bodies with
        MuJoCo's ``gravcomp`` attribute already receive ``qfrc_gravcomp`` as a passive force,
        which is subtracted so gravity is never compensated twice.
        """
        b = data.qfrc_bias - data.qfrc_gravcomp
        if self.compensate_joint_damping:
            b += self.model.dof_damping * data.qvel  # cancels the passive -dof_damping * dq
        return b if self._all_dofs else b[self.dofs]

    def _nullspace_torque(
        self, data: mujoco.MjData, Jt: np.ndarray, inv_l: np.ndarray, qvel: np.ndarray, factored: bool = False
    ) -> np.ndarray:
        """``N^T tau_0`` with ``tau_0 = -k_p (q - q_0) - k_d dq`` (dynamically consistent).

        ``N^T tau_0 = tau_0 - J^T Lambda J M^{-1} tau_0`` (``Jbar^T = Lambda J M^{-1}``); needs
        ``self._minv_jt`` from :meth:`_inv_lambda` at this state. ``inv_l`` is overwritten by its
        Cholesky factor (or is that factor already when ``factored``).
        """
        if self.posture_stiffness == 0.0 and self.posture_damping == 0.0:
            return np.zeros(self.dofs.size)
        q = data.qpos[self._qadr]
        tau0 = -self.posture_stiffness * (q - self.posture) - self.posture_damping * qvel
        rows = Jt.shape[0]
        minv_jt = self._minv_jt[:rows] if self._all_dofs else self._minv_jt[:rows, self.dofs]
        rhs = minv_jt @ tau0
        y = np.empty_like(rhs)
        # MuJoCo's dense Cholesky: numpy.linalg's per-call overhead dominates at 6 x 6.
        if not factored:
            mujoco.mju_cholFactor(inv_l, 1e-10)
        mujoco.mju_cholSolve(y, inv_l, rhs)
        return tau0 - Jt.T @ y


class MujocoCartesianImpedance(OperationalSpaceImpedance):
    """The impedance law of eq. 2.2 / 3.1 evaluated by MuJoCo itself at every physics sub-step.

    Same law and damping design as :class:`OperationalSpaceImpedance`, but the Cartesian
    spring-damper is realised by MuJoCo ``general`` actuators with a Cartesian site
    transmission (``site`` relative to a mocap ``refsite``; MJCF from
    :func:`iocgym.envs.kuka_model.impedance_actuators_xml`) and gravity by MuJoCo's body
    ``gravcomp``. An environment step then only writes gains and references, and the law is
    not held constant over the ``frame_skip`` sub-steps (a zero-order hold of the Python
    controller over 6-10 ms is unstable for stiff gains on light arms). Per step, in Python:

    - the translational actuators get ``gainprm = 1``, ``biasprm = (0, -k_i, -d_i)`` and
      ``ctrl_i = f_i + d_i v_ref,i`` along the principal axes ``e_i`` (the columns of
      ``axes``), the mocap frame sits at ``x_ref`` with orientation ``axes``; hence the force
      ``sum_i e_i (k_i e_i^T (x_ref - x) + d_i e_i^T (v_ref - v) + f_i)``;
    - ``d_i = 2 zeta sqrt(k_i m_i)`` with the apparent mass ``m_i`` along ``e_i`` (critical
      damping, see :meth:`OperationalSpaceImpedance.critical_damping`), unless given;
    - the rotational actuators hold the site orientation at the orientation mocap frame
      (stiffness ``orientation_stiffness``, damping ``orientation_damping``);
    - the dynamically consistent nullspace posture torque (held over the sub-steps; it is
      weak) plus any extra joint torque goes to the joint motors.

    Coriolis/centrifugal terms are not compensated (they are below 0.1 N m at writing speeds;
    :class:`OperationalSpaceImpedance` compensates them).

    Args:
        model, site, dofs, posture, damping_ratio, posture_stiffness, posture_damping,
        orientation_stiffness, orientation_damping, compensate_joint_damping: as
            :class:`OperationalSpaceImpedance` (the joint damping is compensated with the bias of
            ``set(..., compensate_coriolis=True)``).
        prefix: actuator name prefix (``{prefix}_x`` ... ``{prefix}_rz``).
        frame_body: the mocap body holding ``refsite`` of the translational actuators.
        orientation_body: the mocap body holding the rotational actuators' refsite.
        motors: names of the joint motors that receive the posture torques, one per dof
            (default: the actuators whose joint transmission drives ``dofs``).
        refresh_every: recompute the Jacobian, the task inertia ``Lambda`` (apparent masses,
            inertial feed-forward) and the nullspace projector every this many calls of
            :meth:`set` (1 = every call); in between the cached ones are used (they change
            little over a few control periods, and the spring-damper itself is evaluated by
            MuJoCo with the current Jacobian at every sub-step).

    Raises:
        ValueError: missing actuators or mocap bodies, or no motor for a dof.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        site: str,
        dofs: Iterable[int] | None = None,
        posture: Sequence[float] | np.ndarray | None = None,
        *,
        prefix: str = "imp",
        frame_body: str = "impedance_frame",
        orientation_body: str | None = "orientation_frame",
        motors: Sequence[str] | None = None,
        damping_ratio: float = 1.0,
        posture_stiffness: float = 10.0,
        posture_damping: float | None = None,
        orientation_stiffness: float | None = 30.0,
        orientation_damping: float | None = None,
        refresh_every: int = 1,
        compensate_joint_damping: bool = False,
    ) -> None:
        super().__init__(
            model, site, dofs, posture, damping_ratio=damping_ratio, posture_stiffness=posture_stiffness,
            posture_damping=posture_damping, orientation_stiffness=orientation_stiffness,
            orientation_damping=orientation_damping, compensate_bias=False,
            compensate_joint_damping=compensate_joint_damping,
        )

        def actuator(name: str) -> int:
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if i < 0:
                raise ValueError(f"the model has no actuator {name!r} (see kuka_model.impedance_actuators_xml)")
            return i

        def mocap(name: str) -> int:
            b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if b < 0 or model.body_mocapid[b] < 0:
                raise ValueError(f"{name!r} must be a mocap body of the model")
            return int(model.body_mocapid[b])

        self._trans = np.array([actuator(f"{prefix}_{a}") for a in "xyz"])
        self._frame = mocap(frame_body)
        if orientation_stiffness is not None:
            if orientation_body is None:
                raise ValueError("orientation_stiffness needs an orientation_body")
            self._rot = np.array([actuator(f"{prefix}_r{a}") for a in "xyz"])
            self._oframe = mocap(orientation_body)
            model.actuator_gainprm[self._rot, 0] = 1.0
            model.actuator_biasprm[self._rot, 1] = -self.orientation_stiffness
            model.actuator_biasprm[self._rot, 2] = -self.orientation_damping
        else:
            self._rot = None
        model.actuator_gainprm[self._trans, 0] = 1.0
        if motors is None:
            motor_ids = []
            for dof in self.dofs:
                jid = model.dof_jntid[dof]
                hits = [a for a in range(model.nu) if model.actuator_trntype[a] == int(mujoco.mjtTrn.mjTRN_JOINT) and model.actuator_trnid[a, 0] == jid]
                if not hits:
                    raise ValueError(f"no joint motor drives dof {dof}; pass motors=[...]")
                motor_ids.append(hits[0])
        else:
            if len(motors) != self.dofs.size:
                raise ValueError(f"motors must name one actuator per dof ({self.dofs.size}), got {len(motors)}")
            motor_ids = [actuator(n) for n in motors]
        self.motors = np.array(motor_ids)
        self._quat = np.empty(4)
        self._last_planar = None
        self.last_damping = None
        self.last_masses = None
        integer("refresh_every", refresh_every, 1, noun="a positive integer")
        self.refresh_every = int(refresh_every)
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._calls = 0
        self._generation = 0  # bumped at every task-inertia refresh (keys the set_planar constants)
        self._planar_views: tuple | None = None
        self._planar_posture: tuple = (-1, None, None, None, None)
        self._planar_quat: tuple = (None,)
        self._planar_inertia: tuple | None = None
        n = self.dofs.size
        self._planar_P = np.zeros((n, 2 * n))
        self._planar_P_left, self._planar_P_right = self._planar_P[:, :n], self._planar_P[:, n:]
        self._planar_P_diag = self._planar_P.reshape(-1)[n :: 2 * n + 1]  # the diagonal of the right block
        self._last_planar: tuple[float, ...] | None = None
        self._last_R_ref: np.ndarray | None = None
        if not np.array_equal(self._trans, np.arange(self._trans[0], self._trans[0] + 3)):
            raise ValueError(f"the actuators {prefix}_x, {prefix}_y, {prefix}_z must be consecutive")
        self._trans_slice = (int(self._trans[0]), int(self._trans[0]) + 3)

    def apparent_masses(self, data: mujoco.MjData, axes: np.ndarray) -> np.ndarray:
        """``m_i = e_i^T Lambda_p e_i`` (3,) along the columns of ``axes`` (3, 3)."""
        lam_p = self.task_inertia_pos(data)
        return (axes * (lam_p @ axes)).sum(axis=0)

    def set(
        self,
        data: mujoco.MjData,
        x_ref: np.ndarray,
        stiffness: np.ndarray,
        axes: np.ndarray,
        damping: np.ndarray | None = None,
        *,
        xd_ref: np.ndarray | None = None,
        xdd_ref: np.ndarray | None = None,
        force: np.ndarray | None = None,
        R_ref: np.ndarray | None = None,
        extra_torque: np.ndarray | None = None,
        compensate_coriolis: bool = False,
    ) -> np.ndarray:
        """Write the impedance ``K = E diag(k) E^T`` about ``x_ref`` into the model and data.

        Args:
            data: the ``MjData`` (kinematics current).
            x_ref: reference position (3,), world.
            stiffness: principal stiffnesses ``k`` (3,) >= 0, N/m.
            axes: orthonormal principal axes ``E`` (3, 3), columns, world; right-handed.
            damping: per-axis damping (3,) N s/m; ``None`` = critical (kept in
                :attr:`last_damping`).
            xd_ref: reference velocity (3,), world (default 0).
            xdd_ref: reference acceleration (3,), world: adds the inertial feed-forward
                ``Lambda_p xdd_ref`` (eq. 2.1 with the desired inertia equal to the arm's
                translational task inertia), so the reference is
                tracked without a stiffness-dependent lag while disturbances still meet ``K``.
            force: feed-forward force (3,), world.
            R_ref: reference orientation (3, 3) of the site (needs the orientation task); it is
                converted only when a different array object is passed (do not modify a passed
                array in place).
            extra_torque: joint torques (len(dofs),) added to the posture torque on the motors.
            compensate_coriolis: add :meth:`bias` (Coriolis/centrifugal torques beyond
                ``gravcomp``; held over the sub-steps) to the motors.

        Returns:
            The torques written to the joint motors (len(dofs),).
        """
        m = self.model
        k = np.asarray(stiffness, dtype=np.float64)
        self._calls += 1
        if self._cache is None or self._calls % self.refresh_every == 0:
            self._refresh(data)
        Jt, lam, minv_jt = self._cache
        lam_p = lam[:3, :3]
        mass = (axes * (lam_p @ axes)).sum(axis=0)  # e_i^T Lambda_p e_i
        self.last_masses = mass
        if damping is None:
            damping = (2.0 * self.damping_ratio) * np.sqrt(k * mass)
        self.last_damping = damping
        mujoco.mju_mat2Quat(self._quat, axes.ravel())
        data.mocap_pos[self._frame] = x_ref
        data.mocap_quat[self._frame] = self._quat
        t0, t1 = self._trans_slice
        bp = m.actuator_biasprm
        bp[t0:t1, 1] = -k
        bp[t0:t1, 2] = -damping
        f = force
        if xdd_ref is not None:
            f = lam_p @ xdd_ref if f is None else f + lam_p @ xdd_ref  # Lambda_p a_ref
        ctrl = 0.0 if f is None else f @ axes  # e_i^T f
        if xd_ref is not None:
            ctrl = ctrl + damping * (xd_ref @ axes)  # d_i e_i^T v_ref
        data.ctrl[t0:t1] = ctrl
        if self._rot is not None and R_ref is not None and R_ref is not self._last_R_ref:
            mujoco.mju_mat2Quat(self._quat, np.ascontiguousarray(R_ref).ravel())
            data.mocap_quat[self._oframe] = self._quat
            self._last_R_ref = R_ref
        tau = self._posture_torque(data, Jt, lam, minv_jt)
        if extra_torque is not None:
            tau = tau + extra_torque
        if compensate_coriolis:
            tau = tau + self.bias(data)
        data.ctrl[self.motors] = tau
        return tau

    def _refresh(self, data: mujoco.MjData) -> None:
        """Recompute the cached Jacobian, task inertia ``Lambda`` and ``J M^{-1}`` at this state."""
        J = self.jacobian(data)
        Jt = J if self._rot is not None else J[:3]
        inv_l = self._inv_lambda(data)[: Jt.shape[0], : Jt.shape[0]]
        lam = _inv(inv_l)  # task inertia Lambda (6x6 or 3x3)
        minv_jt = self._minv_jt[: Jt.shape[0]] if self._all_dofs else self._minv_jt[: Jt.shape[0], self.dofs]
        self._cache = (Jt.copy(), lam, minv_jt.copy())
        self._generation += 1

    def set_planar(
        self,
        data: mujoco.MjData,
        x_ref: Sequence[float],
        stiffness: Sequence[float],
        frame: np.ndarray,
        theta: float,
        *,
        xd_ref: Sequence[float] | None = None,
        xdd_ref: Sequence[float] | None = None,
        force: Sequence[float] | None = None,
        R_ref: np.ndarray | None = None,
        compensate_coriolis: bool = False,
    ) -> None:
        """:meth:`set` for principal axes ``E = frame Rz(theta)`` with critical damping, in scalar code.

        Equivalent (to rounding) to ``set(data, x_ref, stiffness, frame @ Rz(theta), xd_ref=frame @
        xd_ref, xdd_ref=frame @ xdd_ref, force=frame @ force, R_ref=R_ref, compensate_coriolis=...)``:
        a stiffness ellipse at angle ``theta`` in the plane of the first two columns of ``frame``
        (a writing board; its normal, the third column, is the third principal axis). The
        per-call work is float arithmetic on 3-vectors (the apparent masses ``e_i^T Lambda_p e_i``
        come from ``frame^T Lambda_p frame``, cached with the task inertia) and one product for the
        nullspace posture torque (``N^T`` cached with the task inertia), which removes the
        small-array overhead of :meth:`set` from an environment step.

        Args:
            data: the ``MjData`` (kinematics current).
            x_ref: reference position, 3 floats, **world**.
            stiffness: principal stiffnesses ``(k_1, k_2, k_n)``, 3 floats >= 0, N/m.
            frame: rotation matrix (3, 3), columns ``(u, v, n)`` in the world; cached by identity,
                so pass a new array when it changes (do not modify a passed array in place).
            theta: ellipse angle from ``u`` towards ``v``, rad.
            xd_ref, xdd_ref, force: reference velocity, acceleration (inertial feed-forward
                ``Lambda_p xdd_ref``) and feed-forward force as in :meth:`set`, but 3 floats each in
                **frame** coordinates ``(u, v, n)`` (``None`` = zero).
            R_ref, compensate_coriolis: as :meth:`set`.

        The damping used is readable as :attr:`last_damping`, the masses as :attr:`last_masses`.
        """
        self._calls += 1
        if self._cache is None or self._calls % self.refresh_every == 0:
            self._refresh(data)
        views = self._planar_views
        if views is None or views[0] is not data:
            views = self._planar_views = self._planar_data_views(data)
        inert = self._planar_inertia
        if inert is None or inert[0] != self._generation or inert[1] is not frame:
            inert = self._planar_inertia = self._planar_frame_inertia(frame)
        _, _, L00, L01, L02, L11, L12, L22, qw, qx, qy, qz = inert
        post = self._planar_posture
        damp = compensate_coriolis and self.compensate_joint_damping
        if views[-1] is not None and (post[0] != self._generation or post[1] != self.posture_stiffness
                                      or post[2] != self.posture_damping or post[3] != damp):
            post = self._planar_posture = self._planar_posture_matrix(damp)
        P = post[4]
        _, mpos, mquat, bp, ctrl3, posture_views = views
        c, s = math.cos(theta), math.sin(theta)
        cc, ss, cs2 = c * c, s * s, 2.0 * c * s
        m1 = cc * L00 + cs2 * L01 + ss * L11  # e_1^T Lambda_p e_1, e_1 = frame (c, s, 0)
        m2 = ss * L00 - cs2 * L01 + cc * L11  # e_2 = frame (-s, c, 0)
        m3 = L22
        k1, k2, k3 = stiffness
        z2 = 2.0 * self.damping_ratio
        d1, d2, d3 = z2 * math.sqrt(k1 * m1), z2 * math.sqrt(k2 * m2), z2 * math.sqrt(k3 * m3)
        self._last_planar = (m1, m2, m3, d1, d2, d3)
        # mocap frame at x_ref with orientation frame Rz(theta): q_frame (x) (cos theta/2, 0, 0, sin theta/2)
        ch, sh = math.cos(0.5 * theta), math.sin(0.5 * theta)
        mpos[0], mpos[1], mpos[2] = x_ref
        mquat[0], mquat[1], mquat[2], mquat[3] = qw * ch - qz * sh, qx * ch + qy * sh, qy * ch - qx * sh, qw * sh + qz * ch
        bp[0, 0], bp[1, 0], bp[2, 0], bp[0, 1], bp[1, 1], bp[2, 1] = -k1, -k2, -k3, -d1, -d2, -d3
        # ctrl_i = e_i^T (force + Lambda_p xdd_ref) + d_i e_i^T xd_ref, everything in frame coordinates
        f0, f1, f2 = (0.0, 0.0, 0.0) if force is None else force
        if xdd_ref is not None:
            a0, a1, a2 = xdd_ref
            f0 += L00 * a0 + L01 * a1 + L02 * a2
            f1 += L01 * a0 + L11 * a1 + L12 * a2
            f2 += L02 * a0 + L12 * a1 + L22 * a2
        c1, c2, c3 = c * f0 + s * f1, c * f1 - s * f0, f2
        if xd_ref is not None:
            v0, v1, v2 = xd_ref
            c1 += d1 * (c * v0 + s * v1)
            c2 += d2 * (c * v1 - s * v0)
            c3 += d3 * v2
        ctrl3[0], ctrl3[1], ctrl3[2] = c1, c2, c3
        if self._rot is not None and R_ref is not None and R_ref is not self._last_R_ref:
            mujoco.mju_mat2Quat(self._quat, np.ascontiguousarray(R_ref).ravel())
            data.mocap_quat[self._oframe] = self._quat
            self._last_R_ref = R_ref
        if posture_views is not None:
            q, qd, z, z_q, z_qd, bias, gravcomp, out = posture_views
            np.subtract(q, self.posture, out=z_q)
            z_qd[:] = qd
            np.dot(P, z, out=out)  # N^T tau_0 straight into the motors' ctrl
            if compensate_coriolis:
                out += bias  # + qfrc_bias - qfrc_gravcomp (:meth:`bias`; its dof_damping * dq is in P)
                out -= gravcomp
        else:
            tau = self._posture_torque(data, *self._cache)
            if compensate_coriolis:
                tau = tau + self.bias(data)
            data.ctrl[self.motors] = tau

    def _planar_frame_inertia(self, frame: np.ndarray) -> tuple:
        """``frame^T Lambda_p frame`` and the quaternion of ``frame`` for :meth:`set_planar`."""
        lam = self._cache[1]
        Lb = (frame.T @ lam[:3, :3] @ frame).tolist()  # Lambda_p in frame coordinates
        quat = self._planar_quat
        if quat[0] is not frame:
            q4 = np.empty(4)
            mujoco.mju_mat2Quat(q4, np.ascontiguousarray(frame, dtype=np.float64).ravel())
            quat = self._planar_quat = (frame, *q4.tolist())
        return (self._generation, frame, Lb[0][0], Lb[0][1], Lb[0][2], Lb[1][1], Lb[1][2], Lb[2][2], *quat[1:])

    def _planar_posture_matrix(self, damping: bool) -> tuple:
        """``[-k_p N^T, -k_d N^T (+ diag(dof_damping))]`` (n, 2n) for :meth:`set_planar`: with
        ``N^T = I - J^T Lambda J M^{-1}`` and ``tau_0 = -k_p (q - q_0) - k_d dq`` the posture torque
        ``N^T tau_0`` (plus the joint-damping compensation ``dof_damping * dq`` when ``damping``) is one
        product with ``(q - q_0; dq)``. Gains and ``dof_damping`` are read here, at each refresh."""
        Jt, lam, minv_jt = self._cache
        NT = self._eye - Jt.T @ (lam @ minv_jt)
        P = self._planar_P
        np.multiply(NT, -self.posture_stiffness, out=self._planar_P_left)
        np.multiply(NT, -self.posture_damping, out=self._planar_P_right)
        if damping:
            self._planar_P_diag += self.model.dof_damping[self._vslice[0] : self._vslice[1]]  # P[i, n + i]
        return (self._generation, self.posture_stiffness, self.posture_damping, damping, P)

    def _planar_data_views(self, data: mujoco.MjData) -> tuple:
        """Views into ``data`` (and the model's bias parameters) written by :meth:`set_planar`."""
        t0, t1 = self._trans_slice
        n = self.dofs.size
        m0 = int(self.motors[0])
        posture = None
        if self._contiguous and np.array_equal(self.motors, np.arange(m0, m0 + n)):
            a, b = self._qslice
            va, vb = self._vslice
            z = np.empty(2 * n)
            posture = (data.qpos[a:b], data.qvel[va:vb], z, z[:n], z[n:],
                       data.qfrc_bias[va:vb], data.qfrc_gravcomp[va:vb], data.ctrl[m0 : m0 + n])
        return (data, data.mocap_pos[self._frame], data.mocap_quat[self._frame],
                self.model.actuator_biasprm[t0:t1, 1:3], data.ctrl[t0:t1], posture)

    @property
    def last_damping(self) -> np.ndarray | None:
        """Per-axis damping (3,) N s/m of the last :meth:`set` / :meth:`set_planar` call."""
        if self._last_planar is not None:
            return np.array(self._last_planar[3:])
        return self._last_damping

    @last_damping.setter
    def last_damping(self, value: np.ndarray | None) -> None:
        self._last_planar = None
        self._last_damping = value

    @property
    def last_masses(self) -> np.ndarray | None:
        """Apparent masses ``e_i^T Lambda_p e_i`` (3,) kg of the last :meth:`set` / :meth:`set_planar` call."""
        if self._last_planar is not None:
            return np.array(self._last_planar[:3])
        return self._last_masses

    @last_masses.setter
    def last_masses(self, value: np.ndarray | None) -> None:
        self._last_planar = None
        self._last_masses = value

    def _posture_torque(self, data: mujoco.MjData, Jt: np.ndarray, lam: np.ndarray, minv_jt: np.ndarray) -> np.ndarray:
        """``N^T tau_0 = tau_0 - J^T Lambda J M^{-1} tau_0`` with cached ``J``, ``Lambda``, ``J M^{-1}``."""
        if self.posture_stiffness == 0.0 and self.posture_damping == 0.0:
            return np.zeros(self.dofs.size)
        if self._contiguous:
            a, b = self._qslice
            tau0 = -self.posture_stiffness * (data.qpos[a:b] - self.posture) - self.posture_damping * data.qvel[self._vslice[0]:self._vslice[1]]
        else:
            tau0 = -self.posture_stiffness * (data.qpos[self._qadr] - self.posture) - self.posture_damping * data.qvel[self.dofs]
        return tau0 - Jt.T @ (lam @ (minv_jt @ tau0))

    def reset_cache(self) -> None:
        """Forget the cached Jacobian and task inertia (call after teleporting the state)."""
        self._cache = None
        self._calls = 0

    def disable(self, data: mujoco.MjData) -> None:
        """Zero the Cartesian actuators (translation and rotation), e.g. for raw torque control."""
        self.model.actuator_biasprm[self._trans, 1:3] = 0.0
        data.ctrl[self._trans] = 0.0
        if self._rot is not None:
            self.model.actuator_biasprm[self._rot, 1:3] = 0.0
            data.ctrl[self._rot] = 0.0

    def enable_orientation(self) -> None:
        """Restore the rotational gains after :meth:`disable`."""
        if self._rot is not None:
            self.model.actuator_biasprm[self._rot, 1] = -self.orientation_stiffness
            self.model.actuator_biasprm[self._rot, 2] = -self.orientation_damping
