"""Compiled (numba) arithmetic of the estimators: the history rings and the prediction's integral at every control
step, and the fruit filter's noise model, prediction and update at every frame (equations in
:mod:`~harvestvs.estimation.fruit_filter`).

At 1 kHz a dozen numpy calls on 9-vectors cost more than the arithmetic; one call does them all.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from harvestvs.servo._kernels import nearest

__all__ = [
    "advance",
    "ca_position",
    "ca_predict",
    "common_velocity",
    "fq_predict",
    "harmonic_fq",
    "imm_output",
    "imm_update",
    "kf_noise",
    "kf_position",
    "kf_predict",
    "kf_update",
    "nearest",
]


_GL_X = np.array([-0.9061798459386640, -0.5384693101056831, 0.0, 0.5384693101056831, 0.9061798459386640])
_GL_W = np.array([0.2369268850561891, 0.4786286704993665, 0.5688888888888889, 0.4786286704993665, 0.2369268850561891])
"""5-point Gauss-Legendre nodes and weights on [-1, 1] (:func:`harmonic_fq`)."""


@njit(cache=True)
def advance(t, q, dq, rate, dt, integral, y_hat, ring_t, ring_i, ring_q, ring_dq, slot):
    """One control step of the history: ``integral += dt rate`` (in place, skipped if ``rate`` is empty), the ring
    rows at ``slot`` set to ``(t, integral, q, dq)``; returns ``y_hat + dt rate`` as a new array (9,)."""
    y_new = y_hat.copy()
    if rate.shape[0] == integral.shape[0]:
        for i in range(integral.shape[0]):
            step = rate[i] * dt
            integral[i] += step
            y_new[i] += step
    ring_t[slot] = t
    ring_i[slot, :] = integral
    ring_q[slot, :] = q
    ring_dq[slot, :] = dq
    return y_new


# ---------------------------------------------------------------- the fruit filter (fruit_filter.py)


@njit(cache=True)
def kf_noise(z, depth_scale, pixel_sigma, depth_coeff, accel, focal, period):
    """Measurement variances ``R`` (9,) and process spectral densities ``S`` (9,) at features ``z`` (9,):
    ``R = sigma_px^2`` (u, v), ``(k z^2)^2`` (d); ``S = (a f / z)^2 T`` (u, v), ``(a mu)^2 T`` (d)."""
    R = np.empty(9)
    S = np.empty(9)
    for i in range(3):
        depth_m = z[3 * i + 2] / depth_scale
        if depth_m < 1e-3:
            depth_m = 1e-3
        R[3 * i] = R[3 * i + 1] = pixel_sigma**2
        R[3 * i + 2] = (depth_coeff * depth_m**2) ** 2
        a = accel * focal / depth_m
        S[3 * i] = S[3 * i + 1] = a**2 * period
        S[3 * i + 2] = (accel * depth_scale) ** 2 * period
    return R, S


@njit(cache=True)
def kf_position(p, v, h):
    """The constant-velocity position ``p + h v`` (new array)."""
    out = np.empty_like(p)
    for c in range(p.shape[0]):
        out[c] = p[c] + h * v[c]
    return out


@njit(cache=True)
def common_velocity(p, v, cam, mu):
    """The three points' rates (9,) of the rigid translation that fits them best: each point's rate back-projected
    through the camera ``cam = (f_u, f_v, c_u, c_v)`` and depth scale ``mu`` to a 3D velocity,

        V_z = d_dot / mu,   V_x = (u_dot Z + (u - c_u) V_z) / f_u,   V_y = (v_dot Z + (v - c_v) V_z) / f_v,   Z = d / mu,

    the mean of the three, projected back at each point: ``u_dot = (f_u V_x - (u - c_u) V_z) / Z`` etc. Exact for a
    translating rigid body whatever the errors of ``cam`` and ``mu`` (they cancel between the two projections), with
    1/sqrt(3) of the points' independent noise. ``p``, ``v``: the points' (u, v, d) positions and rates (9,)."""
    fu, fv, cu, cv = cam[0], cam[1], cam[2], cam[3]
    V = np.zeros(3)
    Z = np.empty(3)
    for i in range(3):
        Z[i] = max(p[3 * i + 2] / mu, 1e-6)
        vz = v[3 * i + 2] / mu
        V[0] += (v[3 * i] * Z[i] + (p[3 * i] - cu) * vz) / fu / 3.0
        V[1] += (v[3 * i + 1] * Z[i] + (p[3 * i + 1] - cv) * vz) / fv / 3.0
        V[2] += vz / 3.0
    out = np.empty(9)
    for i in range(3):
        out[3 * i] = (fu * V[0] - (p[3 * i] - cu) * V[2]) / Z[i]
        out[3 * i + 1] = (fv * V[1] - (p[3 * i + 1] - cv) * V[2]) / Z[i]
        out[3 * i + 2] = mu * V[2]
    return out


@njit(cache=True)
def kf_predict(p, v, P, S, h):
    """Constant-velocity prediction by ``h`` [s]: ``P <- F P F^T + Q(h)`` in place; returns ``p + h v`` (new)."""
    p_new = np.empty_like(p)
    for c in range(p.shape[0]):
        p00, p01, p11 = P[c, 0, 0], P[c, 0, 1], P[c, 1, 1]
        P[c, 0, 0] = p00 + 2 * h * p01 + h * h * p11 + S[c] * h**3 / 3
        P[c, 0, 1] = P[c, 1, 0] = p01 + h * p11 + S[c] * h * h / 2
        P[c, 1, 1] = p11 + S[c] * h
        p_new[c] = p[c] + h * v[c]
    return p_new


@njit(cache=True)
def kf_update(z, p, v, P, R, gate, rejected):
    """Kalman update of the nine coordinates with per-point chi^2 gating (3 coordinates a point): ``P`` and the
    rejection counts in place. Returns the new ``(p, v)``, the per-point accept flags (3,) and the NIS (3,)."""
    n = p.shape[0] // 3
    nis = np.zeros(n)
    nu = np.empty(3 * n)
    Sv = np.empty(3 * n)
    for c in range(3 * n):
        nu[c] = z[c] - p[c]
        Sv[c] = P[c, 0, 0] + R[c]
        nis[c // 3] += nu[c] * nu[c] / Sv[c]
    accept = nis <= gate
    p_new, v_new = p.copy(), v.copy()
    for i in range(n):
        rejected[i] = 0 if accept[i] else rejected[i] + 1
        if not accept[i]:
            continue
        for c in range(3 * i, 3 * i + 3):
            k0, k1 = P[c, 0, 0] / Sv[c], P[c, 1, 0] / Sv[c]
            p_new[c] = p[c] + k0 * nu[c]
            v_new[c] = v[c] + k1 * nu[c]
            p00, p01, p11 = P[c, 0, 0], P[c, 0, 1], P[c, 1, 1]
            P[c, 0, 0] = (1 - k0) * p00
            P[c, 0, 1] = P[c, 1, 0] = (1 - k0) * p01
            P[c, 1, 1] = p11 - k1 * p01
    return p_new, v_new, accept, nis


# ---------------------------------------------------------------- the two-model fruit filter (ImmFruitFilter)


@njit(cache=True)
def ca_predict(x, P, S, h, order):
    """One coordinate's prediction by ``h`` [s], state ``x = (p, p_dot, p_ddot)`` (3,) and ``P`` (3, 3) in place.
    ``order`` 1: constant velocity (white-noise acceleration of density ``S``; the acceleration is held at 0),
    ``F = [[1, h, 0], [0, 1, 0], [0, 0, 0]]``, ``Q = S [[h^3/3, h^2/2, 0], [h^2/2, h, 0], [0, 0, 0]]``;
    ``order`` 2: constant acceleration (white-noise jerk of density ``S``), ``F = [[1, h, h^2/2], [0, 1, h],
    [0, 0, 1]]``, ``Q = S [[h^5/20, h^4/8, h^3/6], [h^4/8, h^3/3, h^2/2], [h^3/6, h^2/2, h]]``."""
    if order == 2:
        f02, f12, f22 = 0.5 * h * h, h, 1.0
        q00, q01, q02, q11, q12, q22 = h**5 / 20, h**4 / 8, h**3 / 6, h**3 / 3, h * h / 2, h
    else:
        f02 = f12 = f22 = 0.0
        q00, q01, q02, q11, q12, q22 = h**3 / 3, h * h / 2, 0.0, h, 0.0, 0.0
    # A = F P (the rows of A's upper triangle that F P F^T needs), then P <- A F^T + S Q (symmetric)
    a00 = P[0, 0] + h * P[1, 0] + f02 * P[2, 0]
    a01 = P[0, 1] + h * P[1, 1] + f02 * P[2, 1]
    a02 = P[0, 2] + h * P[1, 2] + f02 * P[2, 2]
    a11 = P[1, 1] + f12 * P[2, 1]
    a12 = P[1, 2] + f12 * P[2, 2]
    a22 = f22 * P[2, 2]
    p00 = a00 + h * a01 + f02 * a02 + S * q00
    p01 = a01 + f12 * a02 + S * q01
    p02 = f22 * a02 + S * q02
    p11 = a11 + f12 * a12 + S * q11
    p12 = f22 * a12 + S * q12
    p22 = f22 * a22 + S * q22
    P[0, 0], P[0, 1], P[0, 2] = p00, p01, p02
    P[1, 0], P[1, 1], P[1, 2] = p01, p11, p12
    P[2, 0], P[2, 1], P[2, 2] = p02, p12, p22
    x0, x1, x2 = x[0], x[1], x[2]
    x[0] = x0 + h * x1 + f02 * x2
    x[1] = x1 + f12 * x2
    x[2] = f22 * x2


@njit(cache=True)
def harmonic_fq(h, w):
    """Transition ``F`` (3, 3) and unit-density process noise ``Q`` (3, 3) of the harmonic (swinging) model over ``h``
    [s]: ``d^3p/dt^3 = -w^2 dp/dt + j``, ``j`` white jerk, i.e. ``p = c + a cos(w t) + b sin(w t)`` about a fixed
    centre ``c`` (``w`` [rad/s] > 0; ``w -> 0`` is the constant-acceleration model).
    ``F = [[1, s/w, (1 - c)/w^2], [0, c, s/w], [0, -w s, c]]`` (``c, s = cos, sin(w h)``) and
    ``Q = int_0^h g g^T`` with ``g(t) = ((1 - cos w t)/w^2, sin(w t)/w, cos w t)``, by 5-point Gauss-Legendre on
    panels of ``w t <= 0.5`` (relative error below 1e-10)."""
    c, s = np.cos(w * h), np.sin(w * h)
    F = np.zeros((3, 3))
    F[0, 0], F[0, 1], F[0, 2] = 1.0, s / w, (1.0 - c) / (w * w)
    F[1, 1], F[1, 2] = c, s / w
    F[2, 1], F[2, 2] = -w * s, c
    Q = np.zeros((3, 3))
    if h <= 0.0:
        return F, Q
    panels = int(np.ceil(w * h / 0.5))
    width = h / panels
    for i in range(panels):
        for k in range(5):
            t = (i + 0.5 + 0.5 * _GL_X[k]) * width
            ct, st = np.cos(w * t), np.sin(w * t)
            g0, g1, g2 = (1.0 - ct) / (w * w), st / w, ct
            wk = 0.5 * width * _GL_W[k]
            Q[0, 0] += wk * g0 * g0
            Q[0, 1] += wk * g0 * g1
            Q[0, 2] += wk * g0 * g2
            Q[1, 1] += wk * g1 * g1
            Q[1, 2] += wk * g1 * g2
            Q[2, 2] += wk * g2 * g2
    Q[1, 0], Q[2, 0], Q[2, 1] = Q[0, 1], Q[0, 2], Q[1, 2]
    return F, Q


@njit(cache=True)
def fq_predict(x, P, F, Q, S):
    """One coordinate's prediction with a general transition, in place: ``x <- F x``, ``P <- F P F^T + S Q``."""
    A = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            A[a, b] = F[a, 0] * P[0, b] + F[a, 1] * P[1, b] + F[a, 2] * P[2, b]
    for a in range(3):
        for b in range(a, 3):
            v = A[a, 0] * F[b, 0] + A[a, 1] * F[b, 1] + A[a, 2] * F[b, 2] + S * Q[a, b]
            P[a, b] = v
            P[b, a] = v
    x0, x1, x2 = x[0], x[1], x[2]
    for a in range(3):
        x[a] = F[a, 0] * x0 + F[a, 1] * x1 + F[a, 2] * x2


@njit(cache=True)
def imm_update(z, x, P, mu, Pi, S1, level2, order, omega, R, h, gate, rejected):
    """One frame of the interacting multiple models with one mode probability for the fruit, in place: mixing
    ``mu_{i|j} = Pi_ij mu_i / c_j`` (``c_j = sum_i Pi_ij mu_i``), each model predicted by ``h`` [s]
    (:func:`ca_predict` of its ``order``, process density ``level2_j S1``; ``S1``: :func:`kf_noise` at 1 m/s^2),
    gating of each point (accepted if any model's NIS is within ``gate``), the Kalman update of the accepted points and
    ``mu_j ∝ c_j N(nu_j; 0, S_j)`` over all accepted coordinates.

    ``x`` (M, 9, 3) each model's ``(p, p_dot, p_ddot)`` per coordinate; ``P`` (M, 9, 3, 3); ``mu`` (M,); ``order``
    (M,) 1 or 2; ``omega`` (M,) [rad/s]: > 0 makes model ``j`` the harmonic one of :func:`harmonic_fq` (order 2);
    ``rejected`` (3,) counts. Returns the accept flags (3,) and the NIS (3,) of the mixture's
    prediction."""
    m, n = x.shape[0], x.shape[1]
    c = np.zeros(m)
    for j in range(m):
        for i in range(m):
            c[j] += Pi[i, j] * mu[i]
    # mixing: moment-matched initial condition of each model, then its prediction
    x0, P0 = np.zeros((m, n, 3)), np.zeros((m, n, 3, 3))
    for j in range(m):
        for k in range(n):
            for i in range(m):
                w = Pi[i, j] * mu[i] / c[j]
                for a in range(3):
                    x0[j, k, a] += w * x[i, k, a]
            for i in range(m):
                w = Pi[i, j] * mu[i] / c[j]
                for a in range(3):
                    da = x[i, k, a] - x0[j, k, a]
                    for b in range(3):
                        P0[j, k, a, b] += w * (P[i, k, a, b] + da * (x[i, k, b] - x0[j, k, b]))
    for j in range(m):
        if omega[j] > 0.0:  # a harmonic model: one transition for the nine coordinates
            F, Q = harmonic_fq(h, omega[j])
            for k in range(n):
                fq_predict(x0[j, k], P0[j, k], F, Q, level2[j] * S1[k])
        else:
            for k in range(n):
                ca_predict(x0[j, k], P0[j, k], level2[j] * S1[k], h, order[j])
    x[:] = x0
    P[:] = P0
    # gating: a point is accepted if any model predicted it within the gate (the fruit may have just changed mode);
    # the NIS reported is the mixture's
    nis = np.zeros(n // 3)
    nis_j = np.zeros((m, n // 3))
    for k in range(n):
        pm = 0.0
        for j in range(m):
            pm += c[j] * x[j, k, 0]
            nu_j = z[k] - x[j, k, 0]
            nis_j[j, k // 3] += nu_j * nu_j / (P[j, k, 0, 0] + R[k])
        var = R[k]
        for j in range(m):
            d = x[j, k, 0] - pm
            var += c[j] * (P[j, k, 0, 0] + d * d)
        nu = z[k] - pm
        nis[k // 3] += nu * nu / var
    accept = np.zeros(n // 3, dtype=np.bool_)
    for i in range(n // 3):
        for j in range(m):
            if nis_j[j, i] <= gate:
                accept[i] = True
    loglik = np.zeros(m)
    used = False
    for i in range(n // 3):
        rejected[i] = 0 if accept[i] else rejected[i] + 1
        if not accept[i]:
            continue
        used = True
        for k in range(3 * i, 3 * i + 3):
            for j in range(m):
                S = P[j, k, 0, 0] + R[k]
                nu = z[k] - x[j, k, 0]
                loglik[j] += -0.5 * (nu * nu / S + np.log(S))
                g0, g1, g2 = P[j, k, 0, 0] / S, P[j, k, 1, 0] / S, P[j, k, 2, 0] / S  # K = P H^T / S, H = (1, 0, 0)
                x[j, k, 0] += g0 * nu
                x[j, k, 1] += g1 * nu
                x[j, k, 2] += g2 * nu
                r0, r1, r2 = P[j, k, 0, 0], P[j, k, 0, 1], P[j, k, 0, 2]  # P <- (I - K H) P = P - K P[0, :]
                P[j, k, 0, 0] -= g0 * r0
                P[j, k, 0, 1] -= g0 * r1
                P[j, k, 0, 2] -= g0 * r2
                P[j, k, 1, 0] -= g1 * r0
                P[j, k, 1, 1] -= g1 * r1
                P[j, k, 1, 2] -= g1 * r2
                P[j, k, 2, 0] -= g2 * r0
                P[j, k, 2, 1] -= g2 * r1
                P[j, k, 2, 2] -= g2 * r2
    if used:
        top = loglik.max()
        total = 0.0
        for j in range(m):
            mu[j] = c[j] * np.exp(loglik[j] - top)
            total += mu[j]
        for j in range(m):
            mu[j] /= total
    else:
        mu[:] = c
    return accept, nis


@njit(cache=True)
def imm_output(x, P, mu, common, cam, depth_scale):
    """The mixture's position, rate and acceleration (9,) each: ``sum_j mu_j x_j``, with model ``j``'s rates replaced
    by its rigid translation's ``v_t`` (:func:`common_velocity`) where ``common[j] == 1``, and shrunk toward them by
    how far they stand out of their noise where ``common[j] == 2`` (positive-part James-Stein in the whitened rates,
    6 degrees of freedom left by the translation's 3): ``v <- v_t + max(0, 1 - 6 / chi2) (v - v_t)``,
    ``chi2 = sum_k (v_k - v_t,k)^2 / P_k,11`` — one translation where the points differ by noise, each point's own
    rate where they really differ (a turning apple)."""
    m, n = x.shape[0], x.shape[1]
    y, dy, ddy = np.zeros(n), np.zeros(n), np.zeros(n)
    for j in range(m):
        vj = x[j, :, 1].copy()
        if common[j] == 1:
            vj = common_velocity(x[j, :, 0].copy(), vj, cam, depth_scale)
        elif common[j] == 2:
            vt = common_velocity(x[j, :, 0].copy(), vj, cam, depth_scale)
            chi2 = 0.0
            for k in range(n):
                chi2 += (vj[k] - vt[k]) ** 2 / max(P[j, k, 1, 1], 1e-12)
            w = max(0.0, 1.0 - 6.0 / chi2) if chi2 > 0.0 else 0.0
            for k in range(n):
                vj[k] = vt[k] + w * (vj[k] - vt[k])
        for k in range(n):
            y[k] += mu[j] * x[j, k, 0]
            dy[k] += mu[j] * vj[k]
            ddy[k] += mu[j] * x[j, k, 2]
    return y, dy, ddy


@njit(cache=True)
def ca_position(y, dy, ddy, tau, tau_max):
    """``(y + tau dy + ddy (s tau - s^2 / 2), dy + s ddy)`` with ``s = min(tau, tau_max)``: the constant-acceleration
    prediction by ``tau`` [s], its acceleration held for at most ``tau_max`` (continuous in ``tau``)."""
    s = min(tau, tau_max)
    if s < 0.0:
        s = 0.0
    n = y.shape[0]
    p, v = np.empty(n), np.empty(n)
    for k in range(n):
        p[k] = y[k] + tau * dy[k] + ddy[k] * (s * tau - 0.5 * s * s)
        v[k] = dy[k] + s * ddy[k]
    return p, v
