"""UR5 forward kinematics and geometric Jacobian from the DH table (plain numpy).

This is what the controller knows of the arm: its kinematic structure, nothing else.
"""

from __future__ import annotations

import numpy as np

from harvestvs.robot.params import UR5, UR5Params
from harvestvs.transforms import Array


def _check_q(q: Array, n: int) -> Array:
    qa = np.asarray(q, dtype=float)
    if qa.shape != (n,):
        raise ValueError(f"joint vector must have shape ({n},), got {qa.shape}")
    if not np.all(np.isfinite(qa)):
        raise ValueError(f"joint vector has non-finite entries: {qa}")
    return qa


def link_frames(q: Array, params: UR5Params = UR5) -> list[Array]:
    """Poses ``T_b_i`` of DH frames 0..6 in the base frame (frame 6 is the flange)."""
    qa = _check_q(q, params.n_joints)
    T = np.eye(4)
    frames = [T]
    for i in range(params.n_joints):
        T = T @ params.dh_joint(i, qa[i])
        frames.append(T)
    return frames


def flange_pose(q: Array, params: UR5Params = UR5) -> Array:
    """``T_b_e(q)``: pose [m] of the flange in the arm base frame (DH frame 6)."""
    return link_frames(q, params)[-1]


def geometric_jacobian(q: Array, params: UR5Params = UR5) -> tuple[Array, Array]:
    """Flange pose and 6xN geometric Jacobian ``J_b = [v; w]`` of the flange origin in the base frame.

    Column i: ``[z_{i-1} x (t_e - t_{i-1}); z_{i-1}]`` with joint i rotating about ``z_{i-1}``.
    Returns ``(T_b_e, J_b)``; ``[v; w] = J_b q_dot`` in [m/s; rad/s].
    """
    frames = link_frames(q, params)
    t_e = frames[-1][:3, 3]
    J = np.empty((6, params.n_joints))
    for i in range(params.n_joints):
        z = frames[i][:3, 2]
        J[:3, i] = np.cross(z, t_e - frames[i][:3, 3])
        J[3:, i] = z
    return frames[-1], J
