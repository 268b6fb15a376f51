"""Tests of the shared operational-space impedance controllers (eq. 2.2 / 3.1)."""

import mujoco
import numpy as np
import pytest

from iocgym.envs.controllers import MujocoCartesianImpedance, OperationalSpaceImpedance, orientation_error
from iocgym.envs.kuka_model import IIWA14, LWR4, asset_path

Q_HOME = {"iiwa14": np.array(IIWA14.home), "lwr4": np.array(LWR4.home)}


def _model(robot="iiwa14", gravcomp=True):
    m = mujoco.MjModel.from_xml_path(str(asset_path(robot)))
    if not gravcomp:
        m.body_gravcomp[:] = 0.0
    d = mujoco.MjData(m)
    d.qpos[:7] = Q_HOME[robot]
    mujoco.mj_forward(m, d)
    d.mocap_pos[m.body_mocapid[m.body("board").id]] = (5.0, 5.0, -5.0)  # board out of reach: no contact
    mujoco.mj_forward(m, d)
    return m, d


def _rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_orientation_error_matches_small_rotation():
    rng = np.random.default_rng(0)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    w = np.array([1e-3, -2e-3, 0.5e-3])
    W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    R_ref = (np.eye(3) + W) @ R  # R_ref = exp([w]x) R to first order
    assert np.allclose(orientation_error(R, R_ref), w, atol=1e-8)


@pytest.mark.parametrize("gravcomp", [True, False])
def test_gravity_compensation_holds_arm_still_2s(gravcomp):
    """Zero stiffness, no posture task: the compensated arm stays where it is for 2 s."""
    m, d = _model(gravcomp=gravcomp)
    ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7), posture_stiffness=0.0, posture_damping=0.0)
    m.actuator_gainprm[7:, 0] = 0.0  # Cartesian actuators off (gain 0, bias 0 in the asset)
    q0 = d.qpos[:7].copy()
    for _ in range(1000):  # 2 s at 2 ms, torque recomputed every step
        d.ctrl[:7] = ctrl.torque(d, d.site_xpos[ctrl.site_id].copy(), np.zeros((3, 3)), np.zeros((3, 3)))
        mujoco.mj_step(m, d)
    assert np.max(np.abs(d.qpos[:7] - q0)) < 1e-6
    # without compensation the arm falls (sanity check of the test itself)
    if not gravcomp:
        d.qpos[:7], d.qvel[:] = q0, 0.0
        d.ctrl[:] = 0.0
        mujoco.mj_forward(m, d)
        for _ in range(250):
            mujoco.mj_step(m, d)
        assert np.max(np.abs(d.qpos[:7] - q0)) > 1e-2


def _static_stiffness(robot, use_mujoco, k, theta, force=3.0):
    """Displacement under a static tip force along each principal axis -> measured stiffness."""
    out = []
    for axis in range(2):
        m, d = _model(robot)
        E = _rot_z(theta)
        K = (E * k) @ E.T
        x_ref = d.site_xpos[m.site("pen_tip").id].copy()
        R_ref = d.site_xmat[m.site("pen_tip").id].reshape(3, 3).copy()
        if use_mujoco:
            ctrl = MujocoCartesianImpedance(m, "pen_tip", range(7), posture=Q_HOME[robot])
        else:
            ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7), posture=Q_HOME[robot], orientation_stiffness=30.0)
            m.actuator_gainprm[7:, 0] = 0.0
        f = force * E[:, axis]
        for _ in range(1500):  # 3 s
            d.qfrc_applied[:] = 0.0
            mujoco.mj_applyFT(m, d, f, np.zeros(3), d.site_xpos[ctrl.site_id], m.body("pen").id, d.qfrc_applied)
            if use_mujoco:
                ctrl.set(d, x_ref, k, E, R_ref=R_ref)
            else:
                d.ctrl[:7] = ctrl.torque(d, x_ref, K, R_ref=R_ref)
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        delta = d.site_xpos[ctrl.site_id] - x_ref
        assert np.linalg.norm(d.qvel) < 1e-3  # settled
        out.append(force / (delta @ E[:, axis]))
    return np.array(out)


@pytest.mark.parametrize("use_mujoco", [True, False])
@pytest.mark.parametrize("robot", ["iiwa14", "lwr4"])
def test_closed_loop_stiffness_equals_commanded(robot, use_mujoco):
    k = np.array([800.0, 300.0, 1500.0])
    measured = _static_stiffness(robot, use_mujoco, k, theta=0.5)
    assert np.allclose(measured, k[:2], rtol=0.10), measured


def test_critical_damping_scalar_closed_form():
    m, d = _model()
    ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7))
    lam = np.diag([2.0, 3.0, 4.0])
    K = np.diag([100.0, 400.0, 900.0])
    D = ctrl.critical_damping(lam, K)
    assert np.allclose(np.diag(D), 2 * np.sqrt(np.diag(K) * np.diag(lam)))


def test_task_inertia_matches_numerical_inverse():
    m, d = _model()
    ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7), orientation_stiffness=30.0)
    jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
    mujoco.mj_jacSite(m, d, jp, jr, ctrl.site_id)
    M = np.zeros((7, 7))
    for j in range(7):  # M e_j column by column (independent of MuJoCo's sparse storage)
        e = np.zeros(7)
        e[j] = 1.0
        col = np.zeros(7)
        mujoco.mj_mulM(m, d, col, e)
        M[:, j] = col
    J = np.vstack([jp, jr])
    lam = np.linalg.inv(J @ np.linalg.solve(M, J.T))
    assert np.allclose(ctrl.task_inertia_pos(d), lam[:3, :3], rtol=1e-8)


def test_bad_input():
    m, d = _model()
    with pytest.raises(ValueError, match="unknown site"):
        OperationalSpaceImpedance(m, "nope")
    with pytest.raises(ValueError, match="posture"):
        OperationalSpaceImpedance(m, "pen_tip", range(7), posture=np.zeros(3))
    ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7))
    with pytest.raises(ValueError, match="finite"):
        ctrl.torque(d, np.array([np.nan, 0, 0]), np.eye(3))
    with pytest.raises(ValueError, match="shape"):
        ctrl.torque(d, np.zeros(2), np.eye(3))


def _rand_rotation(rng):
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return R * np.sign(np.linalg.det(R))


@pytest.mark.parametrize("refresh_every,damping", [(1, False), (3, True)])
def test_set_planar_equals_general_set(refresh_every, damping):
    """The scalar fast path writes what ``set`` writes for axes ``frame Rz(theta)`` (vectors in frame coordinates)."""
    rng = np.random.default_rng(1)
    m1, d1 = _model()
    m2, d2 = _model()
    c1, c2 = (MujocoCartesianImpedance(m, "pen_tip", range(7), posture=Q_HOME["iiwa14"], refresh_every=refresh_every,
                                       compensate_joint_damping=damping) for m in (m1, m2))
    frame = _rand_rotation(rng)
    R_ref = d1.site_xmat[c1.site_id].reshape(3, 3).copy()
    for i in range(7):
        if i == 4:
            frame = _rand_rotation(rng)  # a new frame object (a tilting board)
        x_ref = d1.site_xpos[c1.site_id] + rng.normal(scale=0.01, size=3)
        k = rng.uniform(30.0, 3000.0, 3)
        theta = rng.uniform(-np.pi / 2, np.pi / 2)
        v, a, f = rng.normal(size=3) * 0.1, rng.normal(size=3), rng.normal(size=3)
        E = frame @ _rot_z(theta)
        c1.set(d1, x_ref, k, E, xd_ref=frame @ v, xdd_ref=frame @ a, force=frame @ f, R_ref=R_ref, compensate_coriolis=True)
        c2.set_planar(d2, tuple(x_ref), tuple(k), frame, theta, xd_ref=tuple(v), xdd_ref=tuple(a), force=tuple(f),
                      R_ref=R_ref, compensate_coriolis=True)
        assert np.allclose(m2.actuator_biasprm, m1.actuator_biasprm, rtol=1e-10, atol=1e-12)
        assert np.allclose(d2.ctrl, d1.ctrl, rtol=1e-9, atol=1e-10)
        assert np.allclose(c2.last_damping, c1.last_damping, rtol=1e-10)
        assert np.allclose(c2.last_masses, c1.last_masses, rtol=1e-10)
        for dd in (d1, d2):
            mujoco.mj_kinematics(m1 if dd is d1 else m2, dd)
        b = m1.body("impedance_frame").id
        assert np.allclose(d2.xpos[b], d1.xpos[b], atol=1e-12)
        assert np.allclose(d2.xmat[b], d1.xmat[b], atol=1e-12)  # same frame (quaternion sign is irrelevant)
        for m, d in ((m1, d1), (m2, d2)):  # move on identically
            d.qvel[:7] += 0.01
            mujoco.mj_step(m, d)
            mujoco.mj_forward(m, d)


def test_joint_damping_compensation_cancels_passive_damping():
    """With the compensation the bias torque makes the damped arm accelerate like an undamped one."""
    rng = np.random.default_rng(2)
    m, d = _model()
    d.qvel[:7] = rng.normal(scale=0.5, size=7)
    mujoco.mj_forward(m, d)
    ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7), compensate_joint_damping=True)
    m.actuator_gainprm[7:, 0] = 0.0  # Cartesian actuators off
    d.ctrl[:7] = ctrl.bias(d)
    mujoco.mj_forward(m, d)
    qacc = d.qacc[:7].copy()
    m0, d0 = _model()
    m0.dof_damping[:] = 0.0
    m0.actuator_gainprm[7:, 0] = 0.0
    d0.qvel[:] = d.qvel
    mujoco.mj_forward(m0, d0)
    d0.ctrl[:7] = OperationalSpaceImpedance(m0, "pen_tip", range(7)).bias(d0)
    mujoco.mj_forward(m0, d0)
    assert np.max(m.dof_damping[:7]) > 0
    assert np.allclose(qacc, d0.qacc[:7], rtol=1e-9, atol=1e-9)


def test_fast_inverse_equals_numpy_and_raises_on_singular():
    from iocgym.envs.controllers import _inv

    A = np.random.default_rng(3).normal(size=(6, 6))
    A = A @ A.T + np.eye(6)
    assert np.allclose(_inv(A) @ A, np.eye(6), atol=1e-10)
    with pytest.raises(np.linalg.LinAlgError), np.errstate(invalid="ignore"):
        _inv(np.zeros((6, 6)))


# ---------------------------------------------------------------- mutation-audit additions
# Independent truth: the impedance law of eq. 2.2 / 3.1 as the module docstring states it, rebuilt
# here from mj_jacSite, the mass matrix (mj_mulM column by column), qfrc_bias / qfrc_gravcomp and
# plain numpy linear algebra (no controller method is used to build the expectation).


def _moving_state(seed=0, robot="iiwa14"):
    m, d = _model(robot)
    rng = np.random.default_rng(seed)
    d.qpos[:7] = Q_HOME[robot] + rng.uniform(-0.2, 0.2, 7)
    d.qvel[:7] = rng.normal(scale=0.4, size=7)
    mujoco.mj_forward(m, d)
    return m, d, rng


def _truth_terms(m, d, site_id):
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, site_id)
    M = np.zeros((m.nv, m.nv))
    for j in range(m.nv):
        e = np.zeros(m.nv)
        e[j] = 1.0
        col = np.zeros(m.nv)
        mujoco.mj_mulM(m, d, col, e)
        M[:, j] = col
    return jp[:, :7], jr[:, :7], M[:7, :7]


def _rand_spd(rng):
    E = _rand_rotation(rng)
    k = rng.uniform(100.0, 2000.0, 3)
    return (E * k) @ E.T, k, E


@pytest.mark.parametrize("orientation, zeta", [(30.0, 1.0), (None, 1.0), (30.0, 0.7)])
def test_python_torque_is_the_documented_impedance_law(orientation, zeta):
    """tau = J_p^T (K (x_r - x) + D (xd_r - xd) + Lambda_p xdd_r + f) + J_r^T (k_r e_R - d_r w)
    + N^T (-k_p (q - q_0) - k_d dq) + qfrc_bias - qfrc_gravcomp, with D = sum 2 zeta sqrt(k_i m_i) e_i e_i^T,
    m_i = e_i^T Lambda_p e_i, Lambda = (J M^-1 J^T)^-1 of the 6-D (or 3-D) task, N^T = I - J^T Lambda J M^-1,
    the default gains k_d = 2 sqrt(k_p 0.1) and d_r = 2 zeta sqrt(k_r 0.01)."""
    m, d, rng = _moving_state()
    posture = Q_HOME["iiwa14"] + rng.uniform(-0.1, 0.1, 7)
    ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7), posture=posture, damping_ratio=zeta,
                                     posture_stiffness=10.0, orientation_stiffness=orientation)
    Jp, Jr, M = _truth_terms(m, d, ctrl.site_id)
    J = np.vstack([Jp, Jr]) if orientation is not None else Jp
    Minv = np.linalg.inv(M)
    lam = np.linalg.inv(J @ Minv @ J.T)
    lam_p = lam[:3, :3]
    K, k, E = _rand_spd(rng)
    D = sum(2 * zeta * np.sqrt(k[i] * (E[:, i] @ lam_p @ E[:, i])) * np.outer(E[:, i], E[:, i]) for i in range(3))
    x = d.site_xpos[ctrl.site_id].copy()
    R = d.site_xmat[ctrl.site_id].reshape(3, 3).copy()
    x_ref = x + rng.normal(scale=0.01, size=3)
    xd_ref, xdd_ref, f = rng.normal(scale=0.1, size=3), rng.normal(size=3), rng.normal(size=3)
    R_ref = _rot_z(0.05) @ R
    qd = d.qvel[:7]
    F = K @ (x_ref - x) + D @ (xd_ref - Jp @ qd) + lam_p @ xdd_ref + f
    tau = Jp.T @ F
    if orientation is not None:
        e_R = 0.5 * sum(np.cross(R[:, i], R_ref[:, i]) for i in range(3))
        tau += Jr.T @ (orientation * e_R - 2 * zeta * np.sqrt(orientation * 0.01) * (Jr @ qd))
    tau0 = -10.0 * (d.qpos[:7] - posture) - 2 * np.sqrt(10.0 * 0.1) * qd
    tau += tau0 - J.T @ (lam @ (J @ Minv @ tau0))
    tau += d.qfrc_bias[:7] - d.qfrc_gravcomp[:7]
    got = ctrl.torque(d, x_ref, K, xd_ref=xd_ref, xdd_ref=xdd_ref, force=f, R_ref=R_ref)
    np.testing.assert_allclose(got, tau, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(ctrl.last_D, D, rtol=1e-8, atol=1e-10)


def test_nullspace_posture_torque_does_not_accelerate_the_task():
    """Dynamically consistent nullspace (Khatib): with K = D = 0, no bias, the posture torque alone
    gives the site zero operational acceleration, J M^-1 tau = 0, while it does move the joints."""
    m, d, rng = _moving_state(seed=1)
    ctrl = OperationalSpaceImpedance(m, "pen_tip", range(7), posture=Q_HOME["iiwa14"] + 0.3, orientation_stiffness=0.0,
                                     orientation_damping=0.0, compensate_bias=False)
    Jp, Jr, M = _truth_terms(m, d, ctrl.site_id)
    tau = ctrl.torque(d, d.site_xpos[ctrl.site_id].copy(), np.zeros((3, 3)), np.zeros((3, 3)))
    acc = np.vstack([Jp, Jr]) @ np.linalg.solve(M, tau)
    assert np.abs(tau).max() > 0.5
    np.testing.assert_allclose(acc, 0.0, atol=1e-9 * np.abs(np.linalg.solve(M, tau)).max())


def test_mujoco_actuators_realize_the_documented_spring_damper():
    """After ``set``, MuJoCo's Cartesian actuator forces are k_i e_i^T (x_r - x) + d_i e_i^T (v_r - v)
    + e_i^T (f + Lambda_p a_r) with d_i = 2 zeta sqrt(k_i e_i^T Lambda_p e_i) (Lambda from J and M
    here), and the joint motors get the nullspace posture torque (+ qfrc_bias - qfrc_gravcomp)."""
    for zeta in (1.0, 0.6):
        m, d, rng = _moving_state(seed=2)
        ctrl = MujocoCartesianImpedance(m, "pen_tip", range(7), posture=Q_HOME["iiwa14"], damping_ratio=zeta)
        Jp, Jr, M = _truth_terms(m, d, ctrl.site_id)
        J = np.vstack([Jp, Jr])
        Minv = np.linalg.inv(M)
        lam = np.linalg.inv(J @ Minv @ J.T)
        lam_p = lam[:3, :3]
        E = _rand_rotation(rng)
        k = rng.uniform(100.0, 2000.0, 3)
        x = d.site_xpos[ctrl.site_id].copy()
        x_ref = x + rng.normal(scale=0.01, size=3)
        v_ref, a_ref, f = rng.normal(scale=0.1, size=3), rng.normal(size=3), rng.normal(size=3)
        motors = ctrl.set(d, x_ref, k, E, xd_ref=v_ref, xdd_ref=a_ref, force=f, compensate_coriolis=True)
        dd = 2 * zeta * np.sqrt(k * np.einsum("ji,jk,ki->i", E, lam_p, E))
        np.testing.assert_allclose(ctrl.last_damping, dd, rtol=1e-9)
        mujoco.mj_forward(m, d)
        v = Jp @ d.qvel[:7]
        expect = k * (E.T @ (x_ref - x)) + dd * (E.T @ (v_ref - v)) + E.T @ (f + lam_p @ a_ref)
        trans = [m.actuator(f"imp_{c}").id for c in "xyz"]
        np.testing.assert_allclose(d.actuator_force[trans], expect, rtol=1e-7, atol=1e-8)
        tau0 = -10.0 * (d.qpos[:7] - Q_HOME["iiwa14"]) - 2 * np.sqrt(10.0 * 0.1) * d.qvel[:7]
        posture = tau0 - J.T @ (lam @ (J @ Minv @ tau0))
        np.testing.assert_allclose(motors, posture + d.qfrc_bias[:7] - d.qfrc_gravcomp[:7], rtol=1e-8, atol=1e-9)
