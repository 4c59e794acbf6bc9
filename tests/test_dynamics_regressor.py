"""Slotine-Li regressor: identities against MuJoCo and pinocchio, Christoffel structure, packing."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from harvestvs.robot import pinocchio_model as pm
from harvestvs.robot.dynamics import P_DYN, DynamicsRegressor, perturb_params, theta_d_from
from harvestvs.robot.params import UR5
from harvestvs.sim.ur5 import build_arm_spec


@pytest.fixture(scope="module")
def Yd():
    return DynamicsRegressor()


@pytest.fixture(scope="module")
def theta():
    return theta_d_from(UR5)


def test_regressor_equals_simulated_inverse_dynamics(Yd, theta, rng):
    spec, _ = build_arm_spec()
    model = spec.compile()
    data = mujoco.MjData(model)
    assert theta.shape == (P_DYN,)
    for _ in range(30):
        q, dq, ddq = rng.uniform(-np.pi, np.pi, 6), rng.normal(0, 1.5, 6), rng.normal(0, 3, 6)
        data.qpos[:], data.qvel[:], data.qacc[:] = q, dq, ddq
        mujoco.mj_inverse(model, data)
        tau = Yd(q, dq, dq, ddq) @ theta
        assert np.linalg.norm(tau - data.qfrc_inverse) / np.linalg.norm(data.qfrc_inverse) <= 1e-8


def test_regressor_with_reference_velocity_uses_independent_christoffel_C(Yd, theta, rng):
    model = pm.build_model()
    data = model.createData()
    damping = np.asarray(UR5.damping)
    for _ in range(20):
        q, dq, dqr, ddqr = rng.uniform(-np.pi, np.pi, 6), rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
        H = pin.crba(model, data, q)  # armature included
        H = np.triu(H) + np.triu(H, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, dq)
        g = pin.computeGeneralizedGravity(model, data, q)
        expected = H @ ddqr + C @ dqr + g + damping * dqr
        np.testing.assert_allclose(Yd(q, dq, dqr, ddqr) @ theta, expected, rtol=1e-9, atol=1e-9)


def test_Hdot_minus_2C_is_skew_with_the_regressors_C(Yd, theta, rng):
    model = pm.build_model()
    data = model.createData()
    q, dq = rng.uniform(-np.pi, np.pi, 6), rng.normal(size=6)
    z = np.zeros(6)
    g = Yd(q, dq, z, z) @ theta
    C = np.column_stack([Yd(q, dq, e, z) @ theta - g - UR5.damping * e for e in np.eye(6)])
    h = 1e-6

    def H(qq):
        M = pin.crba(model, data, qq)
        return np.triu(M) + np.triu(M, 1).T

    Hdot = (H(q + h * dq) - H(q - h * dq)) / (2 * h)
    S = Hdot - 2 * C
    np.testing.assert_allclose(S, -S.T, atol=1e-7)
    x = rng.normal(size=6)
    assert abs(x @ S @ x) < 1e-7


def test_regressor_is_linear_in_parameters_and_perturbation_changes_them(Yd, rng):
    q, dq, dqr, ddqr = rng.normal(size=(4, 6))
    Y = Yd(q, dq, dqr, ddqr)
    a, b = theta_d_from(UR5), theta_d_from(perturb_params(UR5, rng, 0.5))
    assert np.linalg.norm(a - b) > 0.05 * np.linalg.norm(a)
    np.testing.assert_allclose(Y @ (2 * a - b), 2 * Y @ a - Y @ b, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="fraction"):
        perturb_params(UR5, rng, 1.5)


def test_compiled_regressor_equals_pinocchios_torque_regressor(Yd, rng):
    from harvestvs.robot import _kernels
    from harvestvs.robot.dynamics import pinocchio_models, pinocchio_regressor
    from harvestvs.robot.fast import FastKinematics

    models = pinocchio_models()
    model = models[0]
    pl, fk = Yd.placements, FastKinematics()
    for _ in range(20):
        q, dq, dq_r, ddq_r = rng.uniform(-np.pi, np.pi, 6), *rng.normal(0, 2, (3, 6))
        np.testing.assert_allclose(Yd(q, dq, dq_r, ddq_r), pinocchio_regressor(models, q, dq, dq_r, ddq_r),
                                   rtol=0, atol=1e-12)  # fmt: skip
        # the plain torque regressor R(q, v, a), the building block
        out = np.zeros((6, 72))
        st = fk.state(q)
        _kernels.torque_regressor(st.R_rel, pl.P_p, st.R, st.p, dq, ddq_r, pl.gravity, out, 1.0)
        ref = pin.computeJointTorqueRegressor(model, model.createData(), q, dq, ddq_r)
        np.testing.assert_allclose(out[:, :60], ref, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(Yd.at(st.R_rel, st.R, st.p, dq, dq_r, ddq_r), Yd(q, dq, dq_r, ddq_r))
