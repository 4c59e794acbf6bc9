"""Compiled (numba) kernels of the Kalman identification (:mod:`harvestvs.servo.identification`).

The frame regressors are the loop forms of ``[Y W]`` and ``Y_eih`` of :mod:`harvestvs.servo.parameterization`
(tested equal); the update is the filter's covariance step without temporaries of ``n x n``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _dinv_rows(out, M, y, i, sign):
    """Rows 3i..3i+2 of ``out = sign D(y_i)^-1 M``, ``D^-1 = [[1/d, 0, -u/d], [0, 1/d, -v/d], [0, 0, 1]]``."""
    u, v, d = y[3 * i], y[3 * i + 1], y[3 * i + 2]
    for j in range(M.shape[1]):
        out[3 * i, j] = sign * (M[0, j] - u * M[2, j]) / d
        out[3 * i + 1, j] = sign * (M[1, j] - v * M[2, j]) / d
        out[3 * i + 2, j] = sign * M[2, j]


@njit(cache=True)
def frame_regressor_hybrid(R, t, Jv, Jw, y, y_f, dq, dy_f):
    """``[Y(q, y, y_f, dq)  W(q, y, y_f, dy_f)]`` (9 x 198) for three points."""
    v = Jv @ dq
    w = Jw @ dq
    c = np.array([v[0] + t[1] * w[2] - t[2] * w[1], v[1] + t[2] * w[0] - t[0] * w[2], v[2] + t[0] * w[1] - t[1] * w[0]])
    a = R.T @ c  # R^T (v - w x t)
    Wx = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    X = R.T @ Wx
    out = np.empty((9, 198))
    My = np.zeros((3, 117))
    Mw = np.zeros((3, 81))
    for i in range(3):
        df = y_f[3 * i + 2]
        h = (y_f[3 * i] * df, y_f[3 * i + 1] * df, df, 1.0)
        p0, p1, p2 = dy_f[3 * i], dy_f[3 * i + 1], dy_f[3 * i + 2]
        wf = (df * p0 + y_f[3 * i] * p2, df * p1 + y_f[3 * i + 1] * p2, p2)
        for k in range(3):
            base = 39 * k
            for aa in range(3):
                My[k, base + aa] = a[aa]
                for b in range(3):
                    o = base + 3 + aa * 12 + b * 4
                    for cc in range(4):
                        My[k, o + cc] = X[aa, b] * h[cc]
                    om = 27 * k + 9 * aa + 3 * b
                    for cc in range(3):
                        Mw[k, om + cc] = R[b, aa] * wf[cc]
        _dinv_rows(out[:, :117], My, y, i, -1.0)
        _dinv_rows(out[:, 117:], Mw, y, i, 1.0)
        My[:] = 0.0
        Mw[:] = 0.0
    return out


@njit(cache=True)
def innovation_factor(Phi, PH, var, nu):
    """With ``S = Phi PH + diag(var)`` (9 x 9) and its Cholesky factor ``L``: ``(G, w, nis, ok)`` where
    ``G = L^-1 PH^T`` (9 x n), ``w = L^-1 nu`` and ``nis = w^T w = nu^T S^-1 nu``; so the gain times the innovation is
    ``G^T w`` and the covariance step ``P - G^T G``. ``ok`` False when ``S`` is not positive definite."""
    m, n = Phi.shape
    S = np.empty((m, m))
    for r in range(m):
        for c in range(r + 1):
            acc = 0.0
            for j in range(n):
                acc += Phi[r, j] * PH[j, c]
            S[r, c] = acc
        S[r, r] += var[r]
    L = np.zeros((m, m))
    for r in range(m):
        for c in range(r + 1):
            acc = S[r, c]
            for k in range(c):
                acc -= L[r, k] * L[c, k]
            if r == c:
                if not acc > 0.0:
                    return np.zeros((m, n)), np.zeros(m), np.inf, False
                L[r, r] = np.sqrt(acc)
            else:
                L[r, c] = acc / L[c, c]
    G = np.empty((m, n))
    w = np.empty(m)
    for r in range(m):
        acc = nu[r]
        for k in range(r):
            acc -= L[r, k] * w[k]
        w[r] = acc / L[r, r]
        for j in range(n):
            g = PH[j, r]
            for k in range(r):
                g -= L[r, k] * G[k, j]
            G[r, j] = g / L[r, r]
    nis = 0.0
    for r in range(m):
        nis += w[r] * w[r]
    return G, w, nis, True
