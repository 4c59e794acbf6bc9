"""Compiled (numba) kernels of the per-step image-model work; formulas in :mod:`harvestvs.servo.parameterization`.

Each kernel is a loop form of the closed-form expression documented there, for three (or N)
points, with no temporaries: numpy's per-call overhead on 3x3 matrices dominated the control step.
Tests compare every kernel with the explicit 117/81/45-column regressors.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from harvestvs.camera import _finite_with_positive_depths
from harvestvs.robot import _kernels as robot_kernels


@njit(cache=True)
def _put_neg_dinv(Q, M, y, i):
    """Rows 3i..3i+2 of Q = -D(y_i)^-1 M, ``D^-1 = [[1/d, 0, -u/d], [0, 1/d, -v/d], [0, 0, 1]]``."""
    u, v, d = y[3 * i], y[3 * i + 1], y[3 * i + 2]
    for j in range(M.shape[1]):
        Q[3 * i, j] = -(M[0, j] - u * M[2, j]) / d
        Q[3 * i + 1, j] = -(M[1, j] - v * M[2, j]) / d
        Q[3 * i + 2, j] = -M[2, j]


@njit(cache=True)
def q_hybrid(R, t, Jv, Jw, y, y_f, th):
    """Q_hat (3N x 6) from theta_k (117)."""
    n = y.shape[0] // 3
    A = np.empty((3, 6))
    for j in range(6):
        c0 = Jv[0, j] + t[1] * Jw[2, j] - t[2] * Jw[1, j]
        c1 = Jv[1, j] + t[2] * Jw[0, j] - t[0] * Jw[2, j]
        c2 = Jv[2, j] + t[0] * Jw[1, j] - t[1] * Jw[0, j]
        for a in range(3):
            A[a, j] = R[0, a] * c0 + R[1, a] * c1 + R[2, a] * c2
    Q = np.empty((3 * n, 6))
    Ph = np.empty((3, 3))
    S = np.empty((3, 3))
    M = np.empty((3, 6))
    for i in range(n):
        df = y_f[3 * i + 2]
        h0, h1, h2, h3 = y_f[3 * i] * df, y_f[3 * i + 1] * df, df, 1.0
        for k in range(3):
            base = 39 * k
            for a in range(3):
                for b in range(3):
                    o = base + 3 + a * 12 + b * 4
                    Ph[a, b] = th[o] * h0 + th[o + 1] * h1 + th[o + 2] * h2 + th[o + 3] * h3
            for m in range(3):
                for b in range(3):
                    S[m, b] = R[m, 0] * Ph[0, b] + R[m, 1] * Ph[1, b] + R[m, 2] * Ph[2, b]
            s0, s1, s2 = S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]
            for j in range(6):
                M[k, j] = (
                    th[base] * A[0, j] + th[base + 1] * A[1, j] + th[base + 2] * A[2, j]
                    + s0 * Jw[0, j] + s1 * Jw[1, j] + s2 * Jw[2, j]
                )  # fmt: skip
        _put_neg_dinv(Q, M, y, i)
    return Q


@njit(cache=True)
def j_times(R, y, y_f, th, phi):
    """J_hat phi (3N,) from theta_m (81)."""
    n = y.shape[0] // 3
    C = np.zeros((3, 3))
    for k in range(3):
        for a in range(3):
            for b in range(3):
                o = 27 * k + 9 * a + 3 * b
                r = R[b, a]
                for c in range(3):
                    C[k, c] += th[o + c] * r
    out = np.empty(3 * n)
    for i in range(n):
        uf, vf, df = y_f[3 * i], y_f[3 * i + 1], y_f[3 * i + 2]
        p0, p1, p2 = phi[3 * i], phi[3 * i + 1], phi[3 * i + 2]
        w0, w1, w2 = df * p0 + uf * p2, df * p1 + vf * p2, p2
        m0 = C[0, 0] * w0 + C[0, 1] * w1 + C[0, 2] * w2
        m1 = C[1, 0] * w0 + C[1, 1] * w1 + C[1, 2] * w2
        m2 = C[2, 0] * w0 + C[2, 1] * w1 + C[2, 2] * w2
        u, v, d = y[3 * i], y[3 * i + 1], y[3 * i + 2]
        out[3 * i] = (m0 - u * m2) / d
        out[3 * i + 1] = (m1 - v * m2) / d
        out[3 * i + 2] = m2
    return out


@njit(cache=True)
def _DinvT_r(y, r, i):
    """D(y_i)^-T r_i."""
    u, v, d = y[3 * i], y[3 * i + 1], y[3 * i + 2]
    g0, g1 = r[3 * i] / d, r[3 * i + 1] / d
    return g0, g1, r[3 * i + 2] - u * g0 - v * g1


@njit(cache=True)
def kinematic_direction(R, t, Jv, Jw, y, y_f, dq, r):
    """Y(q, y, y_f, dq)^T r (117,)."""
    n = y.shape[0] // 3
    v = Jv @ dq
    w = Jw @ dq
    c = np.array([v[0] + t[1] * w[2] - t[2] * w[1], v[1] + t[2] * w[0] - t[0] * w[2], v[2] + t[0] * w[1] - t[1] * w[0]])
    a = R.T @ c
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    X = R.T @ W
    dk = np.zeros(117)
    for i in range(n):
        g = _DinvT_r(y, r, i)
        df = y_f[3 * i + 2]
        h = (y_f[3 * i] * df, y_f[3 * i + 1] * df, df, 1.0)
        for k in range(3):
            gk = g[k]
            base = 39 * k
            for aa in range(3):
                dk[base + aa] -= gk * a[aa]
                for b in range(3):
                    xab = X[aa, b]
                    o = base + 3 + aa * 12 + b * 4
                    for cc in range(4):
                        dk[o + cc] -= gk * xab * h[cc]
    return dk


@njit(cache=True)
def mapping_direction(R, y, y_f, dy_f, r):
    """W(q, y, y_f, dy_f)^T r (81,)."""
    n = y.shape[0] // 3
    dm = np.zeros(81)
    for i in range(n):
        g = _DinvT_r(y, r, i)
        df = y_f[3 * i + 2]
        p0, p1, p2 = dy_f[3 * i], dy_f[3 * i + 1], dy_f[3 * i + 2]
        wf = (df * p0 + y_f[3 * i] * p2, df * p1 + y_f[3 * i + 1] * p2, p2)
        for k in range(3):
            gk = g[k]
            for aa in range(3):
                for b in range(3):
                    rba = R[b, aa]
                    om = 27 * k + 9 * aa + 3 * b
                    for cc in range(3):
                        dm[om + cc] += gk * rba * wf[cc]
    return dm


@njit(cache=True)
def q_eih(R, Jv, Jw, y, th):
    """Eye-in-hand Q_hat (3N x 6) from theta_e (45)."""
    n = y.shape[0] // 3
    RJv = R.T @ Jv
    RJw = R.T @ Jw
    Q = np.empty((3 * n, 6))
    M = np.empty((3, 6))
    for i in range(n):
        u, v, d = y[3 * i], y[3 * i + 1], y[3 * i + 2]
        yb = (u * d, v * d, d)
        for k in range(3):
            base = 15 * k
            s = np.empty(3)
            for l in range(3):
                o = base + 3 + 3 * l
                s[l] = th[o] * yb[0] + th[o + 1] * yb[1] + th[o + 2] * yb[2] + th[base + 12 + l]
            for j in range(6):
                M[k, j] = (
                    th[base] * RJv[0, j] + th[base + 1] * RJv[1, j] + th[base + 2] * RJv[2, j]
                    + s[0] * RJw[0, j] + s[1] * RJw[1, j] + s[2] * RJw[2, j]
                )  # fmt: skip
        _put_neg_dinv(Q, M, y, i)
    return Q


@njit(cache=True)
def eih_direction(R, Jv, Jw, y, dq, r):
    """Y_eih(q, y, dq)^T r (45,)."""
    n = y.shape[0] // 3
    ve = R.T @ (Jv @ dq)
    we = R.T @ (Jw @ dq)
    de = np.zeros(45)
    for i in range(n):
        g = _DinvT_r(y, r, i)
        u, v, d = y[3 * i], y[3 * i + 1], y[3 * i + 2]
        yb = (u * d, v * d, d)
        for k in range(3):
            gk = g[k]
            base = 15 * k
            for l in range(3):
                de[base + l] -= gk * ve[l]
                de[base + 12 + l] -= gk * we[l]
                for c in range(3):
                    de[base + 3 + 3 * l + c] -= gk * we[l] * yb[c]
    return de


# ---------------------------------------------------------------- the rest of a control step


@njit(cache=True)
def all_finite(x):
    """Every entry of the vector ``x`` finite."""
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def nearest(ring_t, t):
    """Index of the entry of ``ring_t`` nearest to ``t`` (the first of equals; NaN entries never), 0 if none."""
    best, k = np.inf, 0
    for i in range(ring_t.shape[0]):
        d = abs(ring_t[i] - t)
        if d < best:
            best, k = d, i
    return k


@njit(cache=True)
def _cholesky_solve(A, b):
    """``(A^-1 b, True)`` for a symmetric positive definite ``A`` (n x n); ``(b, False)`` when a pivot is not
    positive."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return b.copy(), False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = A[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    x = np.empty(n)
    for i in range(n):  # L z = b
        v = b[i]
        for k in range(i):
            v -= L[i, k] * x[k]
        x[i] = v / L[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = z
        v = x[i]
        for k in range(i + 1, n):
            v -= L[k, i] * x[k]
        x[i] = v / L[i, i]
    return x, True


@njit(cache=True)
def joint_reference(Q, y_dot_r, pinv_damping, v_lim, dq_r_f, init, dt, tau_f, q, q_rest, null_gain, q_lim):
    """Damped least squares ``q_dot_r = (Q^T Q + eps^2 I)^-1 Q^T y_dot_r`` (eps^2 = damping^2 trace; Cholesky,
    LU if ``Q`` is degenerate) plus the secondary task in the image task's null space,

        q_dot_r += N z,   N = eps_n^2 (Q^T Q + eps_n^2 I)^-1  (eps_n^2 = NULL_DAMPING^2 trace: ~I where the image
                                                                does not see, ~0 where it does)
        z_i = -null_gain LIMIT_PULL max(0, |q_i| - LIMIT_FROM q_lim_i) sign q_i
        z_4 -= null_gain w,  z_6 += null_gain w,  w = ((q_4 - q_rest_4) - (q_6 - q_rest_6)) / 2 max(0, 1 - |sin q_5| / WRIST_NEAR)

    (a joint nearing its limit ``q_lim`` is pulled back, and the wrist's counter-rotation since the posture the task
    started in, ``q_rest``, set to ``q`` on ``init``, is undone: at the wrist singularity ``q5 ~ 0`` it is invisible
    to the image and winds up), and no joint within ``LIMIT_STOP`` of its limit is driven further out (all of it only
    with ``null_gain > 0``); then the speed is limited
    by uniform scaling, and its dirty derivative; updates the filter ``dq_r_f`` (and ``q_rest``) in place. Returns
    ``(dq_r, ddq_r, Q^T Q)``."""
    m, n = Q.shape
    A = np.empty((n, n))
    b = np.empty(n)
    tr = 0.0
    for i in range(n):
        for j in range(i, n):
            v = 0.0
            for k in range(m):
                v += Q[k, i] * Q[k, j]
            A[i, j] = A[j, i] = v
        tr += A[i, i]
        v = 0.0
        for k in range(m):
            v += Q[k, i] * y_dot_r[k]
        b[i] = v
    Ad = A.copy()
    for j in range(n):
        Ad[j, j] += pinv_damping * pinv_damping * tr
    dq_r, ok = _cholesky_solve(Ad, b)
    if not ok:
        dq_r = np.linalg.solve(Ad, b)
    if init:
        q_rest[:] = q
    if null_gain > 0.0:
        z = np.zeros(n)
        active = False
        for j in range(n):
            over = abs(q[j]) - LIMIT_FROM * q_lim[j]
            if over > 0.0:
                z[j] = -null_gain * LIMIT_PULL * over * np.sign(q[j])
                active = True
        near = 1.0 - abs(np.sin(q[4])) / WRIST_NEAR  # 1 at the wrist singularity, 0 from WRIST_NEAR on
        if near > 0.0:
            wind = 0.5 * ((q[3] - q_rest[3]) - (q[5] - q_rest[5])) * near  # its counter-rotation since the start
            z[3] -= null_gain * wind
            z[5] += null_gain * wind
            active = True
        if active:  # (most steps: nothing to do, no second solve)
            en2 = NULL_DAMPING * NULL_DAMPING * tr
            An = A.copy()
            for j in range(n):
                An[j, j] += en2
            w, ok = _cholesky_solve(An, z)
            if not ok:
                w = np.linalg.solve(An, z)
            for j in range(n):
                dq_r[j] += en2 * w[j]
        for j in range(n):
            if abs(q[j]) >= LIMIT_STOP * q_lim[j] and dq_r[j] * q[j] > 0.0:
                dq_r[j] = 0.0  # at the stop: never further out
    over = 0.0
    for j in range(n):
        r = abs(dq_r[j]) / v_lim[j]
        if r > over:
            over = r
    if over > 1.0:
        dq_r /= over
    if init:
        dq_r_f[:] = dq_r
    ddq_r = (dq_r - dq_r_f) / tau_f
    dq_r_f += (dt / tau_f) * (dq_r - dq_r_f)
    return dq_r, ddq_r, A


@njit(cache=True)
def torque(Yd, theta_d, Q_hat, K1_e, K2, s, tau_lim):
    """``tau = Y_d theta_d - Q_hat^T K1 e - K2 s`` clipped to the limits; returns ``(tau, saturated)``."""
    n = tau_lim.shape[0]
    tau = np.empty(n)
    sat = False
    for j in range(n):
        v = -K2[j] * s[j]
        for i in range(theta_d.shape[0]):
            v += Yd[j, i] * theta_d[i]
        for i in range(K1_e.shape[0]):
            v -= Q_hat[i, j] * K1_e[i]
        tau[j] = v
        if tau[j] > tau_lim[j]:
            tau[j] = tau_lim[j]
            sat = True
        elif tau[j] < -tau_lim[j]:
            tau[j] = -tau_lim[j]
            sat = True
    return tau, sat


@njit(cache=True)
def adapt(theta, gain, direction, dt, lo, hi):
    """In place: ``theta += dt * gain * direction``, then the box ``[lo, hi]``."""
    for j in range(theta.shape[0]):
        v = theta[j] + dt * gain[j] * direction[j]
        theta[j] = min(max(v, lo[j]), hi[j])


@njit(cache=True)
def pixel_sq(dy):
    """Sum of squared pixel errors (u, v of every point)."""
    acc = 0.0
    for i in range(0, dy.shape[0], 3):
        acc += dy[i] * dy[i] + dy[i + 1] * dy[i + 1]
    return acc


# ---------------------------------------------------------------- the compiled control step (controller.py)

HYBRID, REFERENCE = 0, 1
NULL_DAMPING = 0.02
"""Which directions the secondary task may use (:func:`joint_reference`): ``N = eps_n^2 (Q^T Q + eps_n^2 I)^-1``,
``eps_n = NULL_DAMPING ||Q||_F``, so those whose singular value is well below 2 % of the largest (0.05 and 0.02 both
leaked into the image task when the task acted everywhere; docs/DECISIONS.md, record 32)."""
LIMIT_FROM = 0.85
"""The null-space task pulls a joint back from beyond this fraction of its limit (:func:`joint_reference`)."""
LIMIT_PULL = 10.0
"""Gain of the pull back from a limit [per rad beyond ``LIMIT_FROM``, times ``null_gain``]."""
WRIST_NEAR = 0.26
"""``|sin q5|`` below which the wrist counts as near its singularity (15 deg): there, and only there, the null-space task
undoes the counter-rotation of ``q4`` and ``q6`` (elsewhere the image sees it and needs it)."""
LIMIT_STOP = 0.97
"""Within this fraction of its limit a joint's reference never moves further out."""
# layout of ``consts`` (the controller's gains, packed once)
C_LAM, C_DAMP, C_DT, C_TAU_F, C_FREEZE, C_DEADZONE, C_SPEED2, C_K1, C_K2, C_VLIM, C_TLIM, C_NGAIN, C_QLIM, N_CONSTS = (
    0, 1, 2, 3, 4, 5, 6, 7, 16, 22, 28, 34, 35, 41
)  # fmt: skip
# ``placements`` (the arm's fixed joint placements, packed once by robot.fast.Placements.packed): P_R (6,3,3) at 0,
# P_p (6,3) at 54, F_R (3,3) at 72, F_p at 81, gravity at 84
# layout of the step's output vector
O_TAU, O_E, O_K1E, O_S, O_DQR, O_DYHAT, O_ENORM, O_COND, O_V, O_NORMS, N_OUT = (
    0, 6, 15, 24, 30, 36, 45, 46, 47, 48, 51
)  # fmt: skip
# layout of the workspace: the chain (R_rel, R, p, R_be, t_be, J_v, J_w) and A = Q_hat^T Q_hat
W_RREL, W_R, W_P, W_RE, W_TE, W_JV, W_JW, W_A, N_WS = 0, 54, 108, 126, 135, 138, 156, 174, 210
F_SATURATED, F_ADAPTING, F_LOST, F_BAD_JOINTS = 1, 2, 8, 16


@njit(cache=True)
def normalized_norm(P):
    """``||(theta - theta0) / scale||`` from packed rows (:attr:`AdaptiveParameter.normalized`'s norm)."""
    acc = 0.0
    for j in range(P.shape[1]):
        z = (P[0, j] - P[4, j]) / P[5, j]
        acc += z * z
    return np.sqrt(acc)


@njit(cache=True)
def adapt_packed(P, direction, dt):
    """:meth:`harvestvs.servo.adaptation.AdaptiveParameter.step` on its packed rows ``P = [theta, gain, lo, hi,
    theta0, scale]``: ``theta += dt gain direction``, then the box (in place)."""
    adapt(P[0], P[1], direction, dt, P[2], P[3])


@njit(cache=True)
def _adapt_image(kind, Re, te, Jv, Jw, y, y_f, dy_f, dq, K1_e, dt, P_img, P_m):
    """The image laws' step by ``dt`` [s]: eq18 and eq19 (HYBRID) or spec 6 (REFERENCE), in place."""
    if kind == HYBRID:
        adapt_packed(P_img, kinematic_direction(Re, te, Jv, Jw, y, y_f, dq, K1_e), dt)  # eq18
        adapt_packed(P_m, mapping_direction(Re, y, y_f, dy_f, K1_e), dt)  # eq19
    else:
        adapt_packed(P_img, eih_direction(Re, Jv, Jw, y, dq, K1_e), dt)  # spec 6


@njit(cache=True)
def frame_step(kind, q, dq, y, y_f, dy_f, e, dt, P_img, P_m, consts, placements):
    """The image laws on one measured frame, in one call: the chain at the capture-time
    joints ``q``, ``dq``, ``K1 e`` of the frame's error ``e = y(t_c) - y_d(t_c)``, then :func:`_adapt_image` by
    ``dt`` [s] (already normalized by the joint speed). ``y_f``, ``dy_f``: the fixed camera's estimates at the
    capture (ignored by REFERENCE)."""
    _, R, p = robot_kernels.chain_poses(q, placements[0:54].reshape(6, 3, 3), placements[54:72].reshape(6, 3))
    Re, te, Jv, Jw = robot_kernels.flange_jacobian(R, p, placements[72:81].reshape(3, 3), placements[81:84])
    K1_e = consts[C_K1 : C_K1 + 9] * e
    _adapt_image(kind, Re, te, Jv, Jw, y, y_f, dy_f, dq, K1_e, dt, P_img, P_m)


@njit(cache=True)
def servo_step(kind, t, q, dq, y, y_f, dy_f, valid, y_d, dy_d, ring_t, ring_y, slot, P_img, P_m, P_d, dq_r_f,
               q_rest, init, may_adapt, image_now, diag_now, consts, placements, ws):  # fmt: skip
    """The control law of :meth:`harvestvs.servo.controller._ServoBase.step` in one call (the same
    kernels in the same order as the readable step, tested equal):

        eq15  e = y - y_d,  y_dot_r = y_dot_d - lam e - J_hat y_f_dot,  q_dot_r = Q_hat^# y_dot_r + N z,  s = dq - q_dot_r
        eq16  tau = Y_d theta_d - Q_hat^T K1 e - K2 s  (saturated)
        eq17  theta_d += dt Psi_d^-1 (-Y_d^T s)                       while adapting (not saturated, or not frozen)
        eq18/19 (or spec 6): the image laws on this observation, if ``image_now`` and above the dead-zone

    ``kind``: HYBRID (``P_img`` = theta_k's packed rows, ``P_m`` theta_m's) or REFERENCE (``P_img`` = theta_e's).
    First the checks: non-finite joints return ``F_BAD_JOINTS``, then
    ``(t, y_d)`` goes to the desired-image ring at ``slot``, then a lost feature (``valid`` False, a non-finite
    entry or a non-positive depth) returns ``F_LOST``, with nothing else changed. Otherwise updates ``dq_r_f``, the
    estimates and the workspace ``ws`` in place and returns ``(out, flags)``: ``out`` = (tau, e, K1 e, s, q_dot_r,
    Q_hat dq + J_hat y_f_dot, |e|, and with ``diag_now`` cond(Q_hat) and ``V = 1/2 s^T H_hat s + 1/2 e^T K1 e``)
    at ``O_*``; flags ``F_*``.
    """
    out = np.full(N_OUT, np.nan)
    if not (all_finite(q) and all_finite(dq)):
        return out, F_BAD_JOINTS
    ring_t[slot] = t
    ring_y[slot] = y_d
    if not valid or not _finite_with_positive_depths(y):
        return out, F_LOST
    if kind == HYBRID and not (_finite_with_positive_depths(y_f) and all_finite(dy_f)):
        return out, F_LOST
    P_R = placements[0:54].reshape(6, 3, 3)
    P_p = placements[54:72].reshape(6, 3)
    F_R = placements[72:81].reshape(3, 3)
    F_p = placements[81:84]
    gravity = placements[84:87]
    R_rel, R, p = robot_kernels.chain_poses(q, P_R, P_p)
    Re, te, Jv, Jw = robot_kernels.flange_jacobian(R, p, F_R, F_p)
    n9 = y.shape[0]
    e = y - y_d  # Delta y
    if kind == HYBRID:
        Q = q_hybrid(Re, te, Jv, Jw, y, y_f, P_img[0])
        J_dyf = j_times(Re, y, y_f, P_m[0], dy_f)
    else:
        Q = q_eih(Re, Jv, Jw, y, P_img[0])
        J_dyf = np.zeros(n9)
    y_dot_r = dy_d - consts[C_LAM] * e - J_dyf  # eq15
    v_lim = consts[C_VLIM : C_VLIM + 6]
    dq_r, ddq_r, A = joint_reference(
        Q, y_dot_r, consts[C_DAMP], v_lim, dq_r_f, init, consts[C_DT], consts[C_TAU_F], q, q_rest, consts[C_NGAIN],
        consts[C_QLIM : C_QLIM + 6],
    )  # fmt: skip
    s = dq - dq_r
    Yd = robot_kernels.slotine_li_regressor(R_rel, P_p, R, p, dq, dq_r, ddq_r, gravity)
    K1_e = consts[C_K1 : C_K1 + 9] * e
    tau, sat = torque(Yd, P_d[0], Q, K1_e, consts[C_K2 : C_K2 + 6], s, consts[C_TLIM : C_TLIM + 6])  # eq16
    adapting = may_adapt and not (sat and consts[C_FREEZE] > 0)
    dt = consts[C_DT]
    flags = (F_SATURATED if sat else 0) | (F_ADAPTING if adapting else 0)
    if adapting:
        adapt_packed(P_d, -(Yd.T @ s), dt)  # eq17
        if image_now and pixel_sq(e) > consts[C_DEADZONE]:
            dt_i = dt / (1.0 + np.dot(dq, dq) / consts[C_SPEED2])  # normalized by the joint speed
            _adapt_image(kind, Re, te, Jv, Jw, y, y_f, dy_f, dq, K1_e, dt_i, P_img, P_m)  # eq18, eq19
    out[O_TAU : O_TAU + 6] = tau
    out[O_E : O_E + 9] = e
    out[O_K1E : O_K1E + 9] = K1_e
    out[O_S : O_S + 6] = s
    out[O_DQR : O_DQR + 6] = dq_r
    out[O_DYHAT : O_DYHAT + 9] = Q @ dq + J_dyf
    out[O_ENORM] = np.sqrt(np.dot(e, e))
    if diag_now:
        ev = np.linalg.eigvalsh(A)
        out[O_COND] = np.sqrt(ev[-1] / max(ev[0], 1e-300))
        z6 = np.zeros(6)
        Hs = robot_kernels.slotine_li_regressor(R_rel, P_p, R, p, z6, z6, s, np.zeros(3)) @ P_d[0]  # H_hat s
        out[O_V] = 0.5 * np.dot(s, Hs) + 0.5 * np.dot(e, K1_e)
        out[O_NORMS] = normalized_norm(P_img)
        out[O_NORMS + 1] = normalized_norm(P_m) if kind == HYBRID else 0.0
        out[O_NORMS + 2] = normalized_norm(P_d)
    ws[W_RREL:W_R] = R_rel.ravel()
    ws[W_R:W_P] = R.ravel()
    ws[W_P:W_RE] = p.ravel()
    ws[W_RE:W_TE] = Re.ravel()
    ws[W_TE:W_JV] = te
    ws[W_JV:W_JW] = Jv.ravel()
    ws[W_JW:W_A] = Jw.ravel()
    ws[W_A:N_WS] = A.ravel()
    return out, flags
