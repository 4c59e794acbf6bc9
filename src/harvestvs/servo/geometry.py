"""True hybrid differential model of three feature points (spec section 2): the ground truth for tests.

Frames: ``b`` arm base, ``e`` flange, ``c`` eye-in-hand optical frame, ``f`` fixed optical frame.
With ``B = mu_e K_e R_ce``, ``G = R_bf (mu_f K_f)^-1``, ``p_i = G y_bar_f,i + t_bf`` (point i in b):

    y_bar_i = M_e T_eb(q) N_f [y_bar_f,i; 1],     M_e = mu_e K_e [R_ce | t_ce],  N_f = [[G, t_bf], [0, 1]]
    y_dot_i = Q_i q_dot + J_i y_dot_f,i
    Q_i = -D(y_i)^-1 B R^T [I3, -[p_i - t]x] J_b(q)          (3x6)
    J_i =  D(y_i)^-1 B R^T G D(y_f,i)                         (3x3)

``(R, t) = T_be(q)``; ``J_b`` is the flange's geometric Jacobian in the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.camera import D_matrix, RGBDCamera, lift
from harvestvs.robot.kinematics import geometric_jacobian
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.transforms import Array, inv_T, skew

N_POINTS = 3


@dataclass(frozen=True)
class HybridGeometry:
    """The unknown constants of the hybrid system in the form the model uses.

    ``B`` (3x3) = mu_e K_e R_ce; ``b`` (3,) = mu_e K_e t_ce; ``G`` (3x3) = R_bf (mu_f K_f)^-1;
    ``t_bf`` (3,) [m] the fixed camera's position in the arm base frame.
    """

    B: Array
    b: Array
    G: Array
    t_bf: Array

    @classmethod
    def from_cameras(cls, eih: RGBDCamera, fixed: RGBDCamera) -> HybridGeometry:
        """From the eye-in-hand camera (``T_parent_cam`` = T_e_c) and the fixed one (``T_parent_cam`` = T_b_f)."""
        T_c_e = inv_T(np.asarray(eih.T_parent_cam, float))
        muK_e = eih.depth_scale * eih.K
        T_b_f = np.asarray(fixed.T_parent_cam, float)
        G = T_b_f[:3, :3] @ np.linalg.inv(fixed.depth_scale * fixed.K)
        return cls(B=muK_e @ T_c_e[:3, :3], b=muK_e @ T_c_e[:3, 3], G=G, t_bf=T_b_f[:3, 3].copy())

    @property
    def N(self) -> Array:
        """``N = [G | t_bf]`` (3x4): base-frame point of lifted fixed-camera coordinates ``(y_bar_f, 1)``."""
        return np.column_stack([self.G, self.t_bf])


def check_features(y: Array, name: str, n: int = N_POINTS) -> Array:
    """Validate a stacked feature vector (3n,) of ``(u, v, d)``: finite, positive depth."""
    ya = np.asarray(y, dtype=float)
    if ya.shape != (3 * n,):
        raise ValueError(f"{name} must have shape ({3 * n},) (u, v, d per point), got {ya.shape}")
    if not np.all(np.isfinite(ya)):
        raise ValueError(f"{name} has non-finite entries: {ya}")
    if np.any(ya[2::3] <= 0):
        raise ValueError(f"{name} has a non-positive depth (point behind the camera or lost): {ya[2::3]}")
    return ya


def base_points(geom: HybridGeometry, y_f: Array) -> Array:
    """Feature points (N, 3) [m] in the arm base frame from fixed-camera measurements (3N,)."""
    yb = lift(np.asarray(y_f, float).reshape(-1, 3))
    return yb @ geom.G.T + geom.t_bf


def project_eih(geom: HybridGeometry, q: Array, y_f: Array, params: UR5Params = UR5) -> Array:
    """Eye-in-hand measurements ``y`` (3N,) of the points seen by the fixed camera as ``y_f``."""
    from harvestvs.robot.kinematics import flange_pose

    T_eb = inv_T(flange_pose(q, params))
    p = base_points(geom, y_f)
    x_e = p @ T_eb[:3, :3].T + T_eb[:3, 3]
    yb = x_e @ geom.B.T + geom.b
    if np.any(yb[:, 2] <= 0):
        raise ValueError("a feature point is behind the eye-in-hand camera")
    out = yb.copy()
    out[:, 0] /= yb[:, 2]
    out[:, 1] /= yb[:, 2]
    return out.ravel()


def hybrid_jacobians(
    geom: HybridGeometry, q: Array, y: Array, y_f: Array, params: UR5Params = UR5
) -> tuple[Array, Array]:
    """True ``Q`` (9x6) and block-diagonal ``J`` (9x9) with ``y_dot = Q q_dot + J y_f_dot``."""
    ya, yfa = check_features(y, "y"), check_features(y_f, "y_f")
    T_be, Jb = geometric_jacobian(q, params)
    R, t = T_be[:3, :3], T_be[:3, 3]
    p = base_points(geom, yfa)
    BRt = geom.B @ R.T
    Q = np.empty((3 * N_POINTS, 6))
    J = np.zeros((3 * N_POINTS, 3 * N_POINTS))
    for i in range(N_POINTS):
        Dinv = np.linalg.inv(D_matrix(ya[3 * i : 3 * i + 3]))
        L = np.hstack([np.eye(3), -skew(p[i] - t)])
        Q[3 * i : 3 * i + 3] = -Dinv @ BRt @ L @ Jb
        J[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = Dinv @ BRt @ geom.G @ D_matrix(yfa[3 * i : 3 * i + 3])
    return Q, J
