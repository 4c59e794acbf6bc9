"""Linear parameterizations of the hybrid image Jacobians (spec section 3; the paper's Properties 1, 2).

With ``w = J_b(q) phi = (v, w_)``, ``a = R^T (v - w_ x t)``, ``X = R^T [w_]x``, ``h_i = (y_bar_f,i, 1)``,
``N = [G | t_bf]``:

    Q_i phi = -D(y_i)^-1 (B a + B X N h_i) = Y_i theta_k,    Y_i = -D(y_i)^-1 (I3 kron psi_i^T)
    psi_i   = [a; vec_abc(X_ab h_ic)]                          (39)
    theta_k = per image row k: [B_k0, B_k1, B_k2, (B_ka N_bc) for a, b, c]     (3 x 39 = 117)

    J_i phi_i = D(y_i)^-1 B R^T G D(y_f,i) phi_i = W_i theta_m,   W_i = D(y_i)^-1 (I3 kron vec_abc(R^T_ab w_ic)^T)
    w_i = D(y_f,i) phi_i;   theta_m = per row k: (B_ka G_bc) for a, b, c             (3 x 27 = 81)

Eye-in-hand only (spec section 6, the reference controller), with ``(v_e, w_e) = (R^T v, R^T w_)``:

    Q_i phi = -D_i^-1 [B v_e + B [w_e]x B^-1 y_bar_i + B [w_e]x t_ec]

The spec counts 117 products (``B``, ``B_ka Binv_bc``, ``B_ka t_ec,b``) but ``[w_e]x`` only sees
their skew part in (a, b): 36 of the 117 columns are identically zero and the rest pair up, so the
117-column regressor has rank 45. We use those 45 identifiable combinations (decision recorded
in docs/DECISIONS.md), so ``Y_eih`` has full column rank like ``Y`` and ``W``:

    psi_i   = [v_e; vec_lc(w_e,l y_bar_ic); w_e]                                     (15)
    theta_e = per row k: [B_k:, tau_l(B_k. Binv_.c) for l, c, tau_l(B_k. t_ec) for l]  (3 x 15 = 45)

Vectors ``phi`` for ``Q`` are joint-space (6,); for ``J`` they are stacked image velocities (9,).
The ``*_matrix`` functions assemble ``Q_hat`` (9x6) and ``J_hat`` (9x9) straight from an estimate
(what a control step needs, no 117-column regressor); ``*_T_dot`` compute ``Y^T r`` for the
adaptive laws without forming ``Y``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.camera import lift
from harvestvs.servo import _kernels as _k
from harvestvs.servo.geometry import HybridGeometry
from harvestvs.transforms import Array, skew


def _f(x: Array) -> Array:
    """A contiguous float64 array (what the kernels are compiled for)."""
    return np.ascontiguousarray(x, dtype=np.float64)


P_K = 117
P_M = 81
P_EIH = 45
_EPS = np.zeros((3, 3, 3))
for _i, _j, _l in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _EPS[_i, _j, _l], _EPS[_i, _l, _j] = 1.0, -1.0
_SKEW_BASIS = -_EPS  # [w]x_ab = sum_l _SKEW_BASIS[a, b, l] w_l


@dataclass(frozen=True)
class ArmState:
    """What the image models need from the arm at one instant (base frame, SI units).

    ``R``, ``t``: flange pose ``T_be``; ``Jv``, ``Jw``: the 3x6 halves of its geometric Jacobian.
    """

    R: Array
    t: Array
    Jv: Array
    Jw: Array

    @classmethod
    def from_jacobian(cls, T_be: Array, Jb: Array) -> ArmState:
        c = np.ascontiguousarray
        return cls(
            c(T_be[:3, :3], dtype=float), c(T_be[:3, 3], dtype=float), c(Jb[:3], dtype=float), c(Jb[3:], dtype=float)
        )


def _Dinv(y: Array) -> Array:
    """``D(y_i)^-1 = [[1/d, 0, -u/d], [0, 1/d, -v/d], [0, 0, 1]]`` for stacked points -> (N, 3, 3)."""
    yy = y.reshape(-1, 3)
    inv_d = 1.0 / yy[:, 2]
    out = np.zeros((len(yy), 9))
    out[:, 0] = out[:, 4] = inv_d
    out[:, 2] = -yy[:, 0] * inv_d
    out[:, 5] = -yy[:, 1] * inv_d
    out[:, 8] = 1.0
    return out.reshape(-1, 3, 3)


def _apply_neg_Dinv(y: Array, M: Array, sign: float = -1.0) -> Array:
    """``sign * D(y_i)^-1 M_i`` for stacked points: ``y`` (3N,), ``M`` (N, 3, n) -> (3N, n)."""
    out = _Dinv(y) @ M
    if sign != 1.0:
        out *= sign
    return out.reshape(-1, M.shape[-1])


def _neg_DinvT(y: Array, r: Array, sign: float = -1.0) -> Array:
    """``sign * D(y_i)^-T r_i`` for stacked points -> (N, 3)."""
    yy = y.reshape(-1, 3)
    rr = r.reshape(-1, 3)
    u, v, d = yy[:, 0], yy[:, 1], yy[:, 2]
    g = np.empty_like(rr)
    g[:, 0] = rr[:, 0] / d
    g[:, 1] = rr[:, 1] / d
    g[:, 2] = rr[:, 2] - (u * rr[:, 0] + v * rr[:, 1]) / d
    return sign * g


def _h(y_f: Array) -> Array:
    """Homogeneous lifted fixed-camera coordinates ``h_i = (u_f d_f, v_f d_f, d_f, 1)``, (N, 4)."""
    yy = np.asarray(y_f, float).reshape(-1, 3)
    H = np.ones((len(yy), 4))
    H[:, :3] = yy
    H[:, :2] *= yy[:, 2:3]
    return H


# ---------------------------------------------------------------- hybrid Q: theta_k (117)


def psi_hybrid(arm: ArmState, y_f: Array, phi: Array) -> Array:
    """``psi_i`` (N, 39) for joint vector ``phi`` (6,)."""
    v, w = arm.Jv @ phi, arm.Jw @ phi
    a = arm.R.T @ (v + skew(arm.t) @ w)  # v - w x t
    X = arm.R.T @ skew(w)
    H = _h(y_f)
    XH = np.einsum("ab,ic->iabc", X, H).reshape(len(H), 36)
    return np.hstack([np.broadcast_to(a, (len(H), 3)), XH])


def Y_hybrid(arm: ArmState, y: Array, y_f: Array, phi: Array) -> Array:
    """Regressor ``Y(q, y, y_f, phi)`` (9x117) with ``Y theta_k = Q phi``."""
    psi = psi_hybrid(arm, y_f, phi)
    n = len(psi)
    M = np.zeros((n, 3, P_K))
    for k in range(3):
        M[:, k, 39 * k : 39 * (k + 1)] = psi
    return _apply_neg_Dinv(np.asarray(y, float), M)


def Y_hybrid_T_dot(arm: ArmState, y: Array, y_f: Array, phi: Array, r: Array) -> Array:
    """``Y(q, y, y_f, phi)^T r`` (117,) without forming ``Y``."""
    psi = psi_hybrid(arm, y_f, phi)
    g = _neg_DinvT(np.asarray(y, float), np.asarray(r, float))
    return np.einsum("ik,ij->kj", g, psi).ravel()


def theta_k_from(geom: HybridGeometry) -> Array:
    """Pack ``theta_k`` (117) from the physical constants."""
    P = np.einsum("ka,bc->kabc", geom.B, geom.N).reshape(3, 36)
    return np.hstack([geom.B, P]).ravel()


def Q_matrix(arm: ArmState, y: Array, y_f: Array, theta_k: Array) -> Array:
    """``Q_hat = [Y(e_1) theta_k ... Y(e_6) theta_k]`` (9x6), assembled in closed form (compiled kernel)."""
    return _k.q_hybrid(arm.R, arm.t, arm.Jv, arm.Jw, _f(y), _f(y_f), _f(theta_k))


# ---------------------------------------------------------------- hybrid J: theta_m (81)


def omega_m(arm: ArmState, y_f: Array, phi: Array) -> Array:
    """``vec_abc(R^T_ab w_ic)`` (N, 27) with ``w_i = D(y_f,i) phi_i``."""
    yf = np.asarray(y_f, float).reshape(-1, 3)
    ph = np.asarray(phi, float).reshape(-1, 3)
    w = np.empty_like(ph)
    w[:, 0] = yf[:, 2] * ph[:, 0] + yf[:, 0] * ph[:, 2]
    w[:, 1] = yf[:, 2] * ph[:, 1] + yf[:, 1] * ph[:, 2]
    w[:, 2] = ph[:, 2]
    return np.einsum("ba,ic->iabc", arm.R, w).reshape(len(w), 27)


def W_hybrid(arm: ArmState, y: Array, y_f: Array, phi: Array) -> Array:
    """Regressor ``W(q, y, y_f, phi)`` (9x81) with ``W theta_m = J phi`` for ``phi`` (9,)."""
    om = omega_m(arm, y_f, phi)
    M = np.zeros((len(om), 3, P_M))
    for k in range(3):
        M[:, k, 27 * k : 27 * (k + 1)] = om
    return _apply_neg_Dinv(np.asarray(y, float), M, sign=1.0)


def W_hybrid_T_dot(arm: ArmState, y: Array, y_f: Array, phi: Array, r: Array) -> Array:
    """``W(q, y, y_f, phi)^T r`` (81,) without forming ``W``."""
    om = omega_m(arm, y_f, phi)
    g = _neg_DinvT(np.asarray(y, float), np.asarray(r, float), sign=1.0)
    return np.einsum("ik,ij->kj", g, om).ravel()


def hybrid_adaptation_directions(
    arm: ArmState, y: Array, y_f: Array, dq: Array, dy_f: Array, r: Array
) -> tuple[Array, Array]:
    """``(Y(q, y, y_f, dq)^T r, W(q, y, y_f, dy_f)^T r)`` (compiled kernels)."""
    return Y_hybrid_T_dot_fast(arm, y, y_f, dq, r), W_hybrid_T_dot_fast(arm, y, y_f, dy_f, r)


def Y_hybrid_T_dot_fast(arm: ArmState, y: Array, y_f: Array, dq: Array, r: Array) -> Array:
    """``Y(q, y, y_f, dq)^T r`` (117,) (compiled kernel; equals :func:`Y_hybrid_T_dot`, tested)."""
    return _k.kinematic_direction(arm.R, arm.t, arm.Jv, arm.Jw, _f(y), _f(y_f), _f(dq), _f(r))


def W_hybrid_T_dot_fast(arm: ArmState, y: Array, y_f: Array, dy_f: Array, r: Array) -> Array:
    """``W(q, y, y_f, dy_f)^T r`` (81,) (compiled kernel; equals :func:`W_hybrid_T_dot`, tested)."""
    return _k.mapping_direction(arm.R, _f(y), _f(y_f), _f(dy_f), _f(r))


def theta_m_from(geom: HybridGeometry) -> Array:
    """Pack ``theta_m`` (81) from the physical constants: ``B_ka G_bc``."""
    return np.einsum("ka,bc->kabc", geom.B, geom.G).ravel()


def _C_hat(arm: ArmState, theta_m: Array) -> Array:
    """``C_hat_kc = sum_ab theta_m[k,a,b,c] R_ba`` (3x3; true value ``B R^T G``)."""
    return theta_m.reshape(3, 9, 3).transpose(0, 2, 1) @ arm.R.T.ravel()


def J_times(arm: ArmState, y: Array, y_f: Array, theta_m: Array, phi: Array) -> Array:
    """``J_hat phi = W(q, y, y_f, phi) theta_m`` (9,) for ``phi`` (9,), without forming ``J_hat`` (compiled kernel)."""
    return _k.j_times(arm.R, _f(y), _f(y_f), _f(theta_m), _f(phi))


def J_matrix(arm: ArmState, y: Array, y_f: Array, theta_m: Array) -> Array:
    """``J_hat`` (9x9, block-diagonal) with ``J_hat phi = W(phi) theta_m``: ``J_i = D_i^-1 C_hat D(y_f,i)``,
    ``C_hat_kc = sum_ab theta_m[k,a,b,c] R_ba`` (true: ``B R^T G``)."""
    C = _C_hat(arm, theta_m)
    yf = np.asarray(y_f, float).reshape(-1, 3)
    n = len(yf)
    Df = np.zeros((n, 3, 3))
    Df[:, 0, 0] = Df[:, 1, 1] = yf[:, 2]
    Df[:, 0, 2], Df[:, 1, 2], Df[:, 2, 2] = yf[:, 0], yf[:, 1], 1.0
    blocks = _apply_neg_Dinv(np.asarray(y, float), C[None] @ Df, sign=1.0).reshape(n, 3, 3)
    J = np.zeros((3 * n, 3 * n))
    for i in range(n):
        J[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = blocks[i]
    return J


# ---------------------------------------------------------------- eye-in-hand only: theta_e (45)


def psi_eih(arm: ArmState, y: Array, phi: Array) -> Array:
    """``psi_i`` (N, 15) of the eye-in-hand parameterization: ``[v_e; vec_lc(w_e,l y_bar_ic); w_e]``."""
    ve = arm.R.T @ (arm.Jv @ phi)
    we = arm.R.T @ (arm.Jw @ phi)
    yb = lift(np.asarray(y, float).reshape(-1, 3))
    n = len(yb)
    WY = np.einsum("l,ic->ilc", we, yb).reshape(n, 9)
    return np.hstack([np.broadcast_to(ve, (n, 3)), WY, np.broadcast_to(we, (n, 3))])


def Y_eih(arm: ArmState, y: Array, phi: Array) -> Array:
    """Eye-in-hand regressor (9x45) with ``Y_eih theta_e = Q phi`` for a static target."""
    psi = psi_eih(arm, y, phi)
    M = np.zeros((len(psi), 3, P_EIH))
    for k in range(3):
        M[:, k, 15 * k : 15 * (k + 1)] = psi
    return _apply_neg_Dinv(np.asarray(y, float), M)


def Y_eih_T_dot(arm: ArmState, y: Array, phi: Array, r: Array) -> Array:
    """``Y_eih(q, y, phi)^T r`` (45,) (compiled kernel)."""
    return _k.eih_direction(arm.R, arm.Jv, arm.Jw, _f(y), _f(phi), _f(r))


def theta_eih_from(geom: HybridGeometry) -> Array:
    """Pack ``theta_e`` (45) per row k: ``B_k:``, ``tau_l(B_k. Binv_.c)`` (l, c), ``tau_l(B_k. t_ec)``.

    ``tau_l(T) = sum_ab E_abl T_ab`` with ``[w]x_ab = sum_l E_abl w_l``: the skew part of each
    product matrix, the only part ``[w_e]x`` can see.
    """
    Binv = np.linalg.inv(geom.B)
    t_ec = -Binv @ geom.b  # camera origin in the flange frame
    P2 = np.einsum("ka,bc->kabc", geom.B, Binv)
    P3 = np.einsum("ka,b->kab", geom.B, t_ec)
    tau2 = np.einsum("kabc,abl->klc", P2, _SKEW_BASIS).reshape(3, 9)
    tau3 = np.einsum("kab,abl->kl", P3, _SKEW_BASIS)
    return np.hstack([geom.B, tau2, tau3]).ravel()


def Q_eih_matrix(arm: ArmState, y: Array, theta_e: Array) -> Array:
    """Eye-in-hand ``Q_hat`` (9x6) from ``theta_e`` (compiled kernel; equals ``[Y_eih(e_1) theta_e ... Y_eih(e_6) theta_e]``, tested)."""
    return _k.q_eih(arm.R, arm.Jv, arm.Jw, _f(y), _f(theta_e))
