"""Damped least-squares inverse kinematics of the flange (plain numpy, for initial poses)."""

from __future__ import annotations

import numpy as np

from harvestvs.robot.kinematics import geometric_jacobian
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.transforms import Array


def solve_ik(
    T_b_target: Array,
    q_init: Array,
    params: UR5Params = UR5,
    T_e_tool: Array | None = None,
    iters: int = 300,
    damping: float = 1e-3,
    tol: float = 1e-9,
) -> tuple[Array, float]:
    """Joint angles [rad] placing the tool frame (``T_e_tool`` on the flange) at ``T_b_target``.

    Iterates ``dq = J^T (J J^T + damping^2 I)^-1 e`` on the 6D error ``e = [dp; dtheta]`` (base frame).
    Returns ``(q, residual)`` with the final error norm; the caller decides whether it is good enough.
    """
    q = np.asarray(q_init, dtype=float).copy()
    T_tool = np.eye(4) if T_e_tool is None else np.asarray(T_e_tool, float)
    err = np.inf
    for _ in range(iters):
        T_be, J = geometric_jacobian(q, params)
        T = T_be @ T_tool
        dp = T_b_target[:3, 3] - T[:3, 3]
        Rerr = T_b_target[:3, :3] @ T[:3, :3].T
        w = 0.5 * np.array([Rerr[2, 1] - Rerr[1, 2], Rerr[0, 2] - Rerr[2, 0], Rerr[1, 0] - Rerr[0, 1]])
        e = np.r_[dp, w]
        err = float(np.linalg.norm(e))
        if err < tol:
            break
        # Jacobian of the tool point: v_tool = v_e + w x (t_tool - t_e)
        r = T[:3, 3] - T_be[:3, 3]
        Jt = J.copy()
        Jt[:3] = J[:3] + np.cross(J[3:].T, r).T
        dq = Jt.T @ np.linalg.solve(Jt @ Jt.T + damping**2 * np.eye(6), e)
        step = np.linalg.norm(dq)
        if step > 0.3:
            dq *= 0.3 / step
        q = q + dq
    q = (q + np.pi) % (2 * np.pi) - np.pi
    return q, err
