"""Compiled (numba) kernels of the per-step image-model work; formulas in :mod:`harvestvs.servo.parameterization`.

Each kernel is a loop form of the closed-form expression documented there, for three (or N)
points, with no temporaries: numpy's per-call overhead on 3x3 matrices dominated the control step.
Tests compare every kernel with the explicit 117/81/45-column regressors.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def joint_reference(Q, y_dot_r, pinv_damping, v_lim, dq_r_f, init, dt, tau_f):
    """Damped least squares ``q_dot_r = (Q^T Q + eps^2 I)^-1 Q^T y_dot_r`` (eps^2 = damping^2 trace),
    speed-limited by uniform scaling, and its dirty derivative; updates the filter ``dq_r_f`` in place.
    Returns ``(dq_r, ddq_r, Q^T Q)``."""
    A = Q.T @ Q
    tr = 0.0
    for j in range(A.shape[0]):
        tr += A[j, j]
    Ad = A.copy()
    for j in range(A.shape[0]):
        Ad[j, j] += pinv_damping * pinv_damping * tr
    dq_r = np.linalg.solve(Ad, Q.T @ y_dot_r)
    over = 0.0
    for j in range(dq_r.shape[0]):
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
    tau = Yd @ theta_d - Q_hat.T @ K1_e - K2 * s
    sat = False
    for j in range(tau.shape[0]):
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
