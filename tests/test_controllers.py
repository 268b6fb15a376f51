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
