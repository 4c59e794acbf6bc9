"""Compiled (numba) kinematics and dynamics regressor of a 6-joint revolute-z chain (the UR5 of
:mod:`harvestvs.robot.pinocchio_model`), for the control step; pinocchio stays the reference (tests compare).

Joint ``i`` sits at the fixed placement ``(P_R[i], P_p[i])`` in its parent's frame and turns about its own z:
``parent_T_i = (P_R[i] Rz(q_i), P_p[i])``. Spatial quantities are pinocchio's, ``[linear; angular]`` in each
joint frame (Featherstone's recursions):

    v_i = X_i(v_p) + S dq_i,     a_i = X_i(a_p) + S ddq_i + v_i x S dq_i,     a_0 = -g     (S = e_z angular)
    f_i = Y_body(v_i, a_i) pi_i = I_i a_i + v_i x* I_i v_i
    tau_i = S^T sum_{j >= i} iX*_j f_j

with ``pi = (m, m c, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)`` about the joint frame origin, so the joint torque
regressor ``R(q, v, a)`` (6 x 60) gives ``tau = R pi`` like ``pinocchio.computeJointTorqueRegressor``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def chain_poses(q, P_R, P_p):
    """Joint frames in their parents ``(R_rel (6,3,3), p_rel (6,3))`` and in the base ``(R (6,3,3), p (6,3))``."""
    n = q.shape[0]
    R_rel = np.empty((n, 3, 3))
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    for i in range(n):
        c, s = np.cos(q[i]), np.sin(q[i])
        for r in range(3):  # P_R Rz(q)
            R_rel[i, r, 0] = P_R[i, r, 0] * c + P_R[i, r, 1] * s
            R_rel[i, r, 1] = -P_R[i, r, 0] * s + P_R[i, r, 1] * c
            R_rel[i, r, 2] = P_R[i, r, 2]
        if i == 0:
            R[0] = R_rel[0]
            p[0] = P_p[0]
        else:
            for r in range(3):
                p[i, r] = p[i - 1, r]
                for k in range(3):
                    p[i, r] += R[i - 1, r, k] * P_p[i, k]
                for m in range(3):
                    acc = 0.0
                    for k in range(3):
                        acc += R[i - 1, r, k] * R_rel[i, k, m]
                    R[i, r, m] = acc
    return R_rel, R, p


@njit(cache=True)
def flange_jacobian(R, p, F_R, F_p):
    """Flange rotation ``R_be`` (3x3), position ``t_be`` (3,) and the halves ``J_v``, ``J_w`` (3x6) of its
    geometric Jacobian (flange-origin velocity and angular velocity, base frame)."""
    n = R.shape[0]
    Re = np.empty((3, 3))
    te = np.empty(3)
    for r in range(3):
        te[r] = p[n - 1, r]
        for k in range(3):
            te[r] += R[n - 1, r, k] * F_p[k]
        for m in range(3):
            acc = 0.0
            for k in range(3):
                acc += R[n - 1, r, k] * F_R[k, m]
            Re[r, m] = acc
    Jv = np.empty((3, n))
    Jw = np.empty((3, n))
    for i in range(n):
        z0, z1, z2 = R[i, 0, 2], R[i, 1, 2], R[i, 2, 2]
        d0, d1, d2 = te[0] - p[i, 0], te[1] - p[i, 1], te[2] - p[i, 2]
        Jv[0, i] = z1 * d2 - z2 * d1
        Jv[1, i] = z2 * d0 - z0 * d2
        Jv[2, i] = z0 * d1 - z1 * d0
        Jw[0, i], Jw[1, i], Jw[2, i] = z0, z1, z2
    return Re, te, Jv, Jw


@njit(cache=True)
def flange_T_J(q, P_R, P_p, F_R, F_p):
    """``(T_be (4x4), J (6x6) = [J_v; J_w])`` of :func:`flange_jacobian` at ``q`` in one call."""
    _, R, p = chain_poses(q, P_R, P_p)
    Re, te, Jv, Jw = flange_jacobian(R, p, F_R, F_p)
    T = np.eye(4)
    T[:3, :3] = Re
    T[:3, 3] = te
    J = np.empty((6, q.shape[0]))
    J[:3] = Jv
    J[3:] = Jw
    return T, J


@njit(cache=True)
def arm_state(q, P_R, P_p, F_R, F_p):
    """:func:`chain_poses` and :func:`flange_jacobian` in one call: ``(R_rel, R, p, R_be, t_be, J_v, J_w)``."""
    R_rel, R, p = chain_poses(q, P_R, P_p)
    Re, te, Jv, Jw = flange_jacobian(R, p, F_R, F_p)
    return R_rel, R, p, Re, te, Jv, Jw


@njit(cache=True)
def _body_regressor(vl, va, al, aa, Y):
    """``Y`` (6x10) with ``Y pi = I a + v x* I v`` (derivation in the module docstring)."""
    w0, w1, w2 = va[0], va[1], va[2]
    v0, v1, v2 = vl[0], vl[1], vl[2]
    b0, b1, b2 = aa[0], aa[1], aa[2]
    # linear: m (a_l + w x v_l) + ([a_a]x + [w]x[w]x) h,   [w]x[w]x = w w^T - |w|^2 I
    Y[0, 0] = al[0] + w1 * v2 - w2 * v1
    Y[1, 0] = al[1] + w2 * v0 - w0 * v2
    Y[2, 0] = al[2] + w0 * v1 - w1 * v0
    Y[0, 1] = -w1 * w1 - w2 * w2
    Y[0, 2] = w0 * w1 - b2
    Y[0, 3] = w0 * w2 + b1
    Y[1, 1] = w1 * w0 + b2
    Y[1, 2] = -w0 * w0 - w2 * w2
    Y[1, 3] = w1 * w2 - b0
    Y[2, 1] = w2 * w0 - b1
    Y[2, 2] = w2 * w1 + b0
    Y[2, 3] = -w0 * w0 - w1 * w1
    for r in range(3):
        for c in range(4, 10):
            Y[r, c] = 0.0
    # angular: (v_l x w - a_l) x h + L(a_a) + w x L(w), L(x) with columns (Ixx, Ixy, Iyy, Ixz, Iyz, Izz):
    # rows [x0 x1 0 x2 0 0], [0 x0 x1 0 x2 0], [0 0 0 x0 x1 x2]
    g0 = v1 * w2 - v2 * w1 - al[0]
    g1 = v2 * w0 - v0 * w2 - al[1]
    g2 = v0 * w1 - v1 * w0 - al[2]
    Y[3, 0], Y[4, 0], Y[5, 0] = 0.0, 0.0, 0.0
    Y[3, 1], Y[3, 2], Y[3, 3] = 0.0, -g2, g1
    Y[4, 1], Y[4, 2], Y[4, 3] = g2, 0.0, -g0
    Y[5, 1], Y[5, 2], Y[5, 3] = -g1, g0, 0.0
    # w x L(w): rows (w1 L2 - w2 L1, w2 L0 - w0 L2, w0 L1 - w1 L0), L0 = (w0, w1, 0, w2, 0, 0) etc.
    Y[3, 4] = b0
    Y[3, 5] = b1 - w2 * w0
    Y[3, 6] = -w2 * w1
    Y[3, 7] = b2 + w1 * w0
    Y[3, 8] = w1 * w1 - w2 * w2
    Y[3, 9] = w1 * w2
    Y[4, 4] = w2 * w0
    Y[4, 5] = b0 + w2 * w1
    Y[4, 6] = b1
    Y[4, 7] = w2 * w2 - w0 * w0
    Y[4, 8] = b2 - w0 * w1
    Y[4, 9] = -w0 * w2
    Y[5, 4] = -w1 * w0
    Y[5, 5] = w0 * w0 - w1 * w1
    Y[5, 6] = w0 * w1
    Y[5, 7] = b0 - w1 * w2
    Y[5, 8] = b1 + w0 * w2
    Y[5, 9] = b2


@njit(cache=True)
def _forward(R_rel, P_p, dq, ddq, g_base, v, a):
    """Forward pass: spatial velocities ``v`` and accelerations ``a`` (n x 6, ``[linear, angular]``) in the joint
    frames, in place, with the base accelerating at ``-g_base``."""
    n = dq.shape[0]
    for i in range(n):
        if i == 0:
            pv0, pv1, pv2, pw0, pw1, pw2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            pa0, pa1, pa2, pb0, pb1, pb2 = -g_base[0], -g_base[1], -g_base[2], 0.0, 0.0, 0.0
        else:
            pv0, pv1, pv2, pw0, pw1, pw2 = v[i - 1, 0], v[i - 1, 1], v[i - 1, 2], v[i - 1, 3], v[i - 1, 4], v[i - 1, 5]
            pa0, pa1, pa2, pb0, pb1, pb2 = a[i - 1, 0], a[i - 1, 1], a[i - 1, 2], a[i - 1, 3], a[i - 1, 4], a[i - 1, 5]
        x, y_, z = P_p[i, 0], P_p[i, 1], P_p[i, 2]
        # X_i(m) = (R^T (m_l + m_a x p), R^T m_a)
        l0, l1, l2 = pv0 + pw1 * z - pw2 * y_, pv1 + pw2 * x - pw0 * z, pv2 + pw0 * y_ - pw1 * x
        k0, k1, k2 = pa0 + pb1 * z - pb2 * y_, pa1 + pb2 * x - pb0 * z, pa2 + pb0 * y_ - pb1 * x
        for r in range(3):
            c0, c1, c2 = R_rel[i, 0, r], R_rel[i, 1, r], R_rel[i, 2, r]
            v[i, r] = c0 * l0 + c1 * l1 + c2 * l2
            v[i, 3 + r] = c0 * pw0 + c1 * pw1 + c2 * pw2
            a[i, r] = c0 * k0 + c1 * k1 + c2 * k2
            a[i, 3 + r] = c0 * pb0 + c1 * pb1 + c2 * pb2
        v[i, 5] += dq[i]
        a[i, 5] += ddq[i]
        # + v_i x (S dq_i): linear v_l x (0, 0, dq), angular w x (0, 0, dq)
        a[i, 0] += v[i, 1] * dq[i]
        a[i, 1] -= v[i, 0] * dq[i]
        a[i, 3] += v[i, 4] * dq[i]
        a[i, 4] -= v[i, 3] * dq[i]


@njit(cache=True)
def _backward_link(R, p, j, Y, Fw, out, sign):
    """Link ``j``'s body regressor ``Y`` (6x10, its joint frame) onto joints ``i <= j``: ``out[i, 10 j:10 j+10] +=
    sign (z_i . R_j Y_a + (z_i x (p_j - p_i)) . R_j Y_l)``; ``Fw`` (6x10) is scratch."""
    for c in range(10):
        for r in range(3):
            Fw[r, c] = R[j, r, 0] * Y[0, c] + R[j, r, 1] * Y[1, c] + R[j, r, 2] * Y[2, c]
            Fw[3 + r, c] = R[j, r, 0] * Y[3, c] + R[j, r, 1] * Y[4, c] + R[j, r, 2] * Y[5, c]
    for i in range(j + 1):
        z0, z1, z2 = R[i, 0, 2], R[i, 1, 2], R[i, 2, 2]
        d0, d1, d2 = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
        m0, m1, m2 = z1 * d2 - z2 * d1, z2 * d0 - z0 * d2, z0 * d1 - z1 * d0
        for c in range(10):
            out[i, 10 * j + c] += sign * (
                z0 * Fw[3, c] + z1 * Fw[4, c] + z2 * Fw[5, c] + m0 * Fw[0, c] + m1 * Fw[1, c] + m2 * Fw[2, c]
            )


@njit(cache=True)
def torque_regressor(R_rel, P_p, R, p, dq, ddq, g_base, out, sign):
    """``out[:, :60] += sign * R(q, dq, ddq)`` for gravity ``g_base`` (3,) [m/s^2, base frame]; ``R_rel``, ``R``,
    ``p`` from :func:`chain_poses` at ``q``.

    Forward: velocities and accelerations in the joint frames. Backward, in the base frame: link ``j``'s
    wrench ``(R_j f_l, R_j f_a)`` about its origin acts on joint ``i <= j`` as
    ``z_i . R_j f_a + (z_i x (p_j - p_i)) . R_j f_l``.
    """
    n = dq.shape[0]
    v = np.zeros((n, 6))
    a = np.zeros((n, 6))
    _forward(R_rel, P_p, dq, ddq, g_base, v, a)
    Y = np.empty((6, 10))
    Fw = np.empty((6, 10))
    for j in range(n):
        _body_regressor(v[j, :3], v[j, 3:], a[j, :3], a[j, 3:], Y)
        _backward_link(R, p, j, Y, Fw, out, sign)


@njit(cache=True)
def slotine_li_regressor(R_rel, P_p, R, p, dq, dq_r, ddq_r, g_base):
    """``Y_d`` (6x72) of :mod:`harvestvs.robot.dynamics`: ``R(q, (dq+dq_r)/2, ddq_r) - R_0(q, (dq-dq_r)/2, 0)``
    (``R_0`` without gravity), then the armature ``diag(ddq_r)`` and viscous ``diag(dq_r)`` blocks. The backward
    pass is linear in the body regressors, so it runs once on their difference."""
    n = dq.shape[0]
    out = np.zeros((n, 12 * n))
    v1, a1, v2, a2 = np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6)), np.empty((n, 6))
    _forward(R_rel, P_p, 0.5 * (dq + dq_r), ddq_r, g_base, v1, a1)
    _forward(R_rel, P_p, 0.5 * (dq - dq_r), np.zeros(n), np.zeros(3), v2, a2)
    Y1, Y2, Fw = np.empty((6, 10)), np.empty((6, 10)), np.empty((6, 10))
    for j in range(n):
        _body_regressor(v1[j, :3], v1[j, 3:], a1[j, :3], a1[j, 3:], Y1)
        _body_regressor(v2[j, :3], v2[j, 3:], a2[j, :3], a2[j, 3:], Y2)
        for r in range(6):
            for c in range(10):
                Y1[r, c] -= Y2[r, c]
        _backward_link(R, p, j, Y1, Fw, out, 1.0)
    for i in range(n):
        out[i, 10 * n + i] = ddq_r[i]
        out[i, 11 * n + i] = dq_r[i]
    return out


@njit(cache=True)
def joint_tracking_torque(q, dq, q_i, slope, u, ds, dds, lam, K, theta_d, tau_lim, P_R, P_p, g_base):
    """Slotine-Li joint-space tracking torque (``harvestvs.harvest.motion.JointTracker``) in one call, on the path
    point ``q_d = q_i + u slope``, ``q_dot_d = slope ds``, ``q_ddot_d = slope dds`` (``JointPath.segment``)::

        q_dot_r = q_dot_d - lam (q - q_d),   q_ddot_r = q_ddot_d - lam (q_dot - q_dot_d)
        tau = clip(Y_d(q, q_dot, q_dot_r, q_ddot_r) theta_d - K (q_dot - q_dot_r), -tau_lim, tau_lim)   [N m]
    """
    q_d = q_i + u * slope
    dq_d = slope * ds
    ddq_d = slope * dds
    dq_r = dq_d - lam * (q - q_d)
    ddq_r = ddq_d - lam * (dq - dq_d)
    R_rel, R, p = chain_poses(q, P_R, P_p)
    Y = slotine_li_regressor(R_rel, P_p, R, p, dq, dq_r, ddq_r, g_base)
    tau = Y @ theta_d - K * (dq - dq_r)
    return np.minimum(np.maximum(tau, -tau_lim), tau_lim)


@njit(cache=True)
def tool_ik(T_target, q0, T_e_tool, iters, damping2, tol, P_R, P_p, F_R, F_p):
    """Damped least squares on the pose of a tool frame ``T_e_tool`` on the flange: ``(q, residual)``.

    ``dq = J_t^T (J_t J_t^T + damping2 I)^-1 e`` with ``e = [dp; dtheta]`` (base frame), ``J_t`` the flange
    Jacobian moved to the tool point (``v_t = v_e + w x r``), steps clipped to 0.3 rad; stops when
    ``|e| < tol``. The residual is ``|e|`` at the last evaluated ``q`` before its update (the numpy loop it
    replaced is kept as the reference in ``tests/test_harvest_layer.py``).
    """
    q = q0.copy()
    err = np.inf
    e = np.empty(6)
    Jt = np.empty((6, 6))
    A = np.empty((6, 6))
    for _ in range(iters):
        T_be, J = flange_T_J(q, P_R, P_p, F_R, F_p)
        T = T_be @ T_e_tool
        R = np.zeros((3, 3))  # R_target R_tool^T
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    R[i, j] += T_target[i, k] * T[j, k]
        for i in range(3):
            e[i] = T_target[i, 3] - T[i, 3]
        e[3] = 0.5 * (R[2, 1] - R[1, 2])
        e[4] = 0.5 * (R[0, 2] - R[2, 0])
        e[5] = 0.5 * (R[1, 0] - R[0, 1])
        err = np.sqrt(np.sum(e * e))
        if err < tol:
            break
        r0, r1, r2 = T[0, 3] - T_be[0, 3], T[1, 3] - T_be[1, 3], T[2, 3] - T_be[2, 3]
        for j in range(6):
            w0, w1, w2 = J[3, j], J[4, j], J[5, j]
            Jt[0, j] = J[0, j] + w1 * r2 - w2 * r1
            Jt[1, j] = J[1, j] + w2 * r0 - w0 * r2
            Jt[2, j] = J[2, j] + w0 * r1 - w1 * r0
            Jt[3, j], Jt[4, j], Jt[5, j] = w0, w1, w2
        A[:, :] = Jt @ Jt.T
        for i in range(6):
            A[i, i] += damping2
        dq = Jt.T @ np.linalg.solve(A, e)
        n = np.sqrt(np.sum(dq * dq))
        if n > 0.3:
            dq = dq * (0.3 / n)
        q = q + dq
    return q, err
