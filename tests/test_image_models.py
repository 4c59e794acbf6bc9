"""Hybrid image Jacobians and their linear parameterizations against finite differences of the projection."""

from __future__ import annotations

import numpy as np
import pytest

from harvestvs.robot.kinematics import geometric_jacobian
from harvestvs.servo import parameterization as par
from harvestvs.servo.geometry import hybrid_jacobians, project_eih
from servo_fixtures import joint_path, make_setup

MOTION = np.array([0.05, 0.04, 0.03])


def _arm(q):
    return par.ArmState.from_jacobian(*geometric_jacobian(q))


@pytest.fixture(params=[np.pi / 2, 1.47], ids=["no-skew", "skew"])
def setup(request, rng):
    return make_setup(rng, skew=request.param)


def test_eih_projection_through_the_fixed_camera_matches_direct(setup):
    pts = setup.points(0.3, MOTION)
    y, y_f = setup.measure(setup.q0, pts)
    np.testing.assert_allclose(project_eih(setup.geom, setup.q0, y_f), y, rtol=1e-12)


def test_Q_and_J_match_finite_difference_with_arm_and_fruit_moving(setup):
    h = 1e-6
    for t in (0.0, 0.7, 1.9):
        q = joint_path(t, setup.q0)
        dq = (joint_path(t + h, setup.q0) - joint_path(t - h, setup.q0)) / (2 * h)
        y, y_f = setup.measure(q, setup.points(t, MOTION))
        yp, yfp = setup.measure(joint_path(t + h, setup.q0), setup.points(t + h, MOTION))
        ym, yfm = setup.measure(joint_path(t - h, setup.q0), setup.points(t - h, MOTION))
        ydot, yfdot = (yp - ym) / (2 * h), (yfp - yfm) / (2 * h)
        Q, J = hybrid_jacobians(setup.geom, q, y, y_f)
        pred = Q @ dq + J @ yfdot
        assert np.linalg.norm(pred - ydot) / np.linalg.norm(ydot) <= 1e-6
        # and each part alone: arm-only and fruit-only motion
        assert np.linalg.norm(J @ yfdot) > 1e-3 * np.linalg.norm(ydot)


def test_Y_theta_k_equals_Q_phi_and_W_theta_m_equals_J_phi(setup, rng):
    th_k, th_m = par.theta_k_from(setup.geom), par.theta_m_from(setup.geom)
    assert th_k.shape == (par.P_K,) and th_m.shape == (par.P_M,)
    for _ in range(10):
        q = setup.q0 + rng.normal(0, 0.1, 6)
        pts = setup.points(rng.uniform(0, 5), MOTION)
        y, y_f = setup.measure(q, pts)
        arm = _arm(q)
        Q, J = hybrid_jacobians(setup.geom, q, y, y_f)
        phi, phi9 = rng.normal(size=6), rng.normal(size=9)
        np.testing.assert_allclose(par.Y_hybrid(arm, y, y_f, phi) @ th_k, Q @ phi, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(par.W_hybrid(arm, y, y_f, phi9) @ th_m, J @ phi9, rtol=1e-10, atol=1e-10)
        # the closed-form assemblies agree with the regressors
        np.testing.assert_allclose(par.Q_matrix(arm, y, y_f, th_k), Q, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(par.J_matrix(arm, y, y_f, th_m), J, rtol=1e-10, atol=1e-10)


def test_closed_forms_agree_with_regressors_for_any_estimate(setup, rng):
    """Q_matrix(theta) = [Y(e_j) theta] and the transposed products for arbitrary (non-physical) theta."""
    q = setup.q0 + rng.normal(0, 0.1, 6)
    y, y_f = setup.measure(q, setup.points(1.0, MOTION))
    arm = _arm(q)
    th_k, th_m, th_e = rng.normal(size=par.P_K), rng.normal(size=par.P_M), rng.normal(size=par.P_EIH)
    Qy = np.column_stack([par.Y_hybrid(arm, y, y_f, e) @ th_k for e in np.eye(6)])
    np.testing.assert_allclose(par.Q_matrix(arm, y, y_f, th_k), Qy, rtol=1e-10, atol=1e-9)
    Jw = np.column_stack([par.W_hybrid(arm, y, y_f, e) @ th_m for e in np.eye(9)])
    np.testing.assert_allclose(par.J_matrix(arm, y, y_f, th_m), Jw, rtol=1e-10, atol=1e-9)
    Qe = np.column_stack([par.Y_eih(arm, y, e) @ th_e for e in np.eye(6)])
    np.testing.assert_allclose(par.Q_eih_matrix(arm, y, th_e), Qe, rtol=1e-10, atol=1e-9)
    r, phi, phi9 = rng.normal(size=9), rng.normal(size=6), rng.normal(size=9)
    np.testing.assert_allclose(
        par.Y_hybrid_T_dot(arm, y, y_f, phi, r), par.Y_hybrid(arm, y, y_f, phi).T @ r, rtol=1e-10
    )
    np.testing.assert_allclose(
        par.W_hybrid_T_dot(arm, y, y_f, phi9, r), par.W_hybrid(arm, y, y_f, phi9).T @ r, rtol=1e-10
    )
    np.testing.assert_allclose(par.Y_eih_T_dot(arm, y, phi, r), par.Y_eih(arm, y, phi).T @ r, rtol=1e-10)


def test_eye_in_hand_parameterization_matches_finite_difference(setup):
    """Static fruit: Y_eih(q, y, q_dot) theta_e = y_dot measured by finite differences."""
    th_e = par.theta_eih_from(setup.geom)
    h = 1e-6
    pts = setup.points(0.0, MOTION)
    for t in (0.2, 1.4):
        q = joint_path(t, setup.q0)
        dq = (joint_path(t + h, setup.q0) - joint_path(t - h, setup.q0)) / (2 * h)
        y, _ = setup.measure(q, pts)
        ydot = (
            setup.measure(joint_path(t + h, setup.q0), pts)[0] - setup.measure(joint_path(t - h, setup.q0), pts)[0]
        ) / (2 * h)
        pred = par.Y_eih(_arm(q), y, dq) @ th_e
        assert np.linalg.norm(pred - ydot) / np.linalg.norm(ydot) <= 1e-6
        Q, _ = hybrid_jacobians(setup.geom, q, y, setup.measure(q, pts)[1])
        np.testing.assert_allclose(par.Q_eih_matrix(_arm(q), y, th_e), Q, rtol=1e-9, atol=1e-9)


def test_stacked_regressors_have_full_column_rank_and_Q_rank_6(setup, rng):
    """Over random excitations Y and W are full column rank; Q has rank 6 away from singularities.

    The estimates only need to act on the span the data excite, but a rank-deficient stack would
    mean a parameter the laws can never see, i.e. a packing bug.
    """
    Ys, Ws, Es = [], [], []
    for _ in range(40):
        q = setup.q0 + rng.normal(0, 0.3, 6)
        offs = setup.offsets * rng.uniform(0.5, 1.5)
        pts = setup.centre + rng.normal(0, 0.05, 3) + offs
        try:
            y, y_f = setup.measure(q, pts)
        except ValueError:
            continue
        arm = _arm(q)
        Ys.append(par.Y_hybrid(arm, y, y_f, rng.normal(size=6)))
        Ws.append(par.W_hybrid(arm, y, y_f, rng.normal(size=9)))
        Es.append(par.Y_eih(arm, y, rng.normal(size=6)))
        Q, _ = hybrid_jacobians(setup.geom, q, y, y_f)
        assert np.linalg.matrix_rank(Q) == 6
    for stack, p in ((Ys, par.P_K), (Ws, par.P_M), (Es, par.P_EIH)):
        A = np.vstack(stack)
        A = A / np.linalg.norm(A, axis=0)  # columns span ~10 orders of magnitude (pixels, mm, mm^2)
        assert np.linalg.matrix_rank(A) == p


def test_bad_input_is_clear_error(setup):
    y, y_f = setup.measure(setup.q0, setup.points(0.0, MOTION))
    with pytest.raises(ValueError, match="shape"):
        hybrid_jacobians(setup.geom, setup.q0, y[:6], y_f)
    bad = y.copy()
    bad[2] = 0.0
    with pytest.raises(ValueError, match="depth"):
        hybrid_jacobians(setup.geom, setup.q0, bad, y_f)
    bad[2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        hybrid_jacobians(setup.geom, setup.q0, bad, y_f)
    behind = setup.points(0.0, MOTION) - 2.0 * (setup.points(0.0, MOTION) - setup.fixed.T_parent_cam[:3, 3])
    with pytest.raises(ValueError, match="behind"):
        setup.measure(setup.q0, behind)


def test_J_times_equals_W_theta(setup, rng):
    q = setup.q0 + rng.normal(0, 0.1, 6)
    y, y_f = setup.measure(q, setup.points(0.4, MOTION))
    arm = _arm(q)
    th_m, phi = rng.normal(size=par.P_M), rng.normal(size=9)
    np.testing.assert_allclose(par.J_times(arm, y, y_f, th_m, phi), par.W_hybrid(arm, y, y_f, phi) @ th_m, rtol=1e-10)


def test_combined_adaptation_directions_equal_the_separate_ones(setup, rng):
    q = setup.q0 + rng.normal(0, 0.1, 6)
    y, y_f = setup.measure(q, setup.points(0.4, MOTION))
    arm = _arm(q)
    dq, dyf, r = rng.normal(size=6), rng.normal(size=9), rng.normal(size=9)
    dk, dm = par.hybrid_adaptation_directions(arm, y, y_f, dq, dyf, r)
    np.testing.assert_allclose(dk, par.Y_hybrid(arm, y, y_f, dq).T @ r, rtol=1e-10)
    np.testing.assert_allclose(dm, par.W_hybrid(arm, y, y_f, dyf).T @ r, rtol=1e-10)
