"""The three models of the UR5 (DH formula, MuJoCo, pinocchio) agree."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from harvestvs.robot import kinematics as kin
from harvestvs.robot import pinocchio_model as pm
from harvestvs.robot.params import UR5
from harvestvs.sim.ur5 import build_arm_spec
from harvestvs.transforms import rotation_angle


@pytest.fixture(scope="module")
def mj():
    spec, names = build_arm_spec()
    model = spec.compile()
    return model, mujoco.MjData(model), names


@pytest.fixture(scope="module")
def pinm():
    model = pm.build_model()
    return model, model.createData()


def _mj_flange(model, data, names):
    sid = model.site(names.flange).id
    T = np.eye(4)
    T[:3, :3] = data.site_xmat[sid].reshape(3, 3)
    T[:3, 3] = data.site_xpos[sid]
    return T


def test_flange_pose_agrees(mj, pinm, rng):
    model, data, names = mj
    pmod, pdat = pinm
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 6)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        T_dh = kin.flange_pose(q)
        for T in (_mj_flange(model, data, names), pm.flange_pose(pmod, pdat, q)):
            assert np.linalg.norm(T[:3, 3] - T_dh[:3, 3]) <= 1e-9
            assert rotation_angle(T[:3, :3].T @ T_dh[:3, :3]) <= 1e-9


def test_dh_zero_pose_matches_published_ur5():
    # at q = 0 the UR5 is stretched along -x: x = a2 + a3, y = -(d4 + d6), z = d1 - d5
    T = kin.flange_pose(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [-0.425 - 0.39225, -(0.10915 + 0.0823), 0.089159 - 0.09465], atol=1e-12)


def test_geometric_jacobian_finite_difference(rng):
    q = rng.uniform(-2, 2, 6)
    T0, J = kin.geometric_jacobian(q)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        Tp, Tm = kin.flange_pose(q + dq), kin.flange_pose(q - dq)
        v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ T0[:3, :3].T
        w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        np.testing.assert_allclose(J[:3, i], v, atol=1e-8)
        np.testing.assert_allclose(J[3:, i], w, atol=1e-8)


def test_inverse_dynamics_agrees(mj, pinm, rng):
    model, data, _ = mj
    pmod, pdat = pinm
    assert np.all(model.dof_armature > 0) and np.all(model.dof_damping > 0)
    for _ in range(30):
        q, dq, ddq = rng.uniform(-np.pi, np.pi, 6), rng.normal(0, 1.5, 6), rng.normal(0, 3, 6)
        data.qpos[:], data.qvel[:], data.qacc[:] = q, dq, ddq
        mujoco.mj_inverse(model, data)
        tau_pin = pm.inverse_dynamics(pmod, pdat, q, dq, ddq)
        rel = np.linalg.norm(data.qfrc_inverse - tau_pin) / np.linalg.norm(tau_pin)
        assert rel <= 1e-6


def test_mass_matrix_agrees(mj, pinm, rng):
    model, data, _ = mj
    pmod, pdat = pinm
    q = rng.uniform(-np.pi, np.pi, 6)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    M = np.zeros((6, 6))
    mujoco.mj_fullM(model, data, M)
    np.testing.assert_allclose(M, pin.crba(pmod, pdat, q), atol=1e-10)


def test_actuators_have_ur5_limits(mj):
    model, _, names = mj
    lim = np.array([model.actuator(a).ctrlrange[1] for a in names.actuators])
    np.testing.assert_array_equal(lim, UR5.torque_limit)
    assert model.nu == 6 and all(model.actuator(a).gainprm[0] == 1.0 for a in names.actuators)


def test_bad_joint_vector_is_clear_error():
    with pytest.raises(ValueError, match="shape"):
        kin.flange_pose(np.zeros(5))
    with pytest.raises(ValueError, match="non-finite"):
        kin.flange_pose(np.array([0, 0, np.nan, 0, 0, 0]))


@pytest.mark.parametrize("impl", ["kernel", "pinocchio"])
def test_fast_kinematics_equals_dh(rng, impl):
    from harvestvs.robot.fast import FastKinematics

    fk = FastKinematics() if impl == "kernel" else pm.PinocchioKinematics()
    for _ in range(10):
        q = rng.uniform(-np.pi, np.pi, 6)
        T, J = fk(q)
        T_dh, J_dh = kin.geometric_jacobian(q)
        np.testing.assert_allclose(T, T_dh, atol=1e-12)
        np.testing.assert_allclose(J, J_dh, atol=1e-12)
