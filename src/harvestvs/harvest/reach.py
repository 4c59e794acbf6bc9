"""Where the arm must be: IK for the phases of a pick, in the arm's base frame, on the nominal UR5 model.

The camera and tool poses come from what a lab knows (the estimated eye-in-hand mounting, the tool
drawing); no MuJoCo, no ground truth. Every solver returns None when the pose cannot be reached
(residual above ``IK_TOL``), so callers can skip a fruit with a reason instead of failing deep inside.
"""

from __future__ import annotations

import numpy as np

from harvestvs.robot import _kernels
from harvestvs.robot.fast import FastKinematics
from harvestvs.robot.params import UR5
from harvestvs.transforms import Array, look_at, make_T

IK_TOL = 1e-5
"""Largest IK residual [m, rad] accepted as reached."""
ELBOW_UP_SEEDS = ((-1.2, 1.8), (-0.8, 1.4), (-1.6, 2.3), (-0.5, 1.0), (-2.0, 2.6))
"""(shoulder, elbow) seeds tried in turn: elbow-up solutions, arm in front of its base."""
Z_UP = np.array([0.0, 0.0, 1.0])
VIEW_POSTURE = np.array([-2.0, -0.8, 2.4, -4.8, -1.2, 0.0])
"""The posture views are solved near: eye-in-hand camera level and looking along the base +y (at the wall), the
arm folded to the side (a UR5 cannot look straight ahead this close to its base). Using one posture for every
view keeps the wrist on one branch, so moves between fruit stay short."""
JOINT_WEIGHTS = np.array([1.0, 1.0, 1.0, 0.6, 0.6, 0.6])
"""How much a joint's change counts when choosing among IK solutions (the wrists move faster, lighter)."""


_FK: FastKinematics | None = None


def _fk() -> FastKinematics:
    global _FK
    if _FK is None:
        _FK = FastKinematics(UR5)
    return _FK


def flange_pose(q: Array) -> Array:
    """``T_b_e`` of the nominal UR5 (pinocchio)."""
    return _fk()(np.asarray(q, float))[0]


def solve_ik(T_b_target: Array, q_init: Array, T_e_tool: Array, iters: int = 100) -> tuple[Array, float]:
    """Damped least squares on the tool pose (as :func:`harvestvs.robot.ik.solve_ik`, on pinocchio's kinematics,
    compiled: :func:`harvestvs.robot._kernels.tool_ik`, damping 1e-6, stop at a residual of 1e-9)."""
    pl = _fk().placements
    return _kernels.tool_ik(
        np.ascontiguousarray(T_b_target, dtype=float),
        np.ascontiguousarray(q_init, dtype=float),
        np.ascontiguousarray(T_e_tool, dtype=float),
        int(iters), 1e-6, 1e-9, pl.P_R, pl.P_p, pl.F_R, pl.F_p,
    )  # fmt: skip


def _nearest_branch(q: Array, seed: Array) -> Array:
    """``q`` with every joint moved by multiples of 2 pi to lie nearest ``seed`` and inside the UR5 limits."""
    q = seed + (q - seed + np.pi) % (2 * np.pi) - np.pi
    lim = np.asarray(UR5.position_limit)
    return np.where(np.abs(q) > lim, q - np.sign(q) * 2 * np.pi, q)


def _solve(T_b_tool: Array, seed: Array, T_e_tool: Array) -> Array | None:
    """The IK solution nearest ``seed`` (largest joint change smallest) among those reached from a set of
    elbow-up starts facing the target, or None."""
    seed = np.asarray(seed, float)
    p = T_b_tool[:3, 3]
    facing = float(np.arctan2(p[1], p[0]) - np.pi)  # base angle that turns the arm toward p (UR5 DH)
    starts = [seed]
    for sh, el in ELBOW_UP_SEEDS:
        for q1 in (seed[0], facing):
            for w1 in (seed[3], -0.5 * np.pi - sh - el):
                starts.append(np.array([q1, sh, el, w1, seed[4], seed[5]]))
    best: tuple[Array | None, float] = (None, np.inf)
    for start in starts:
        q, err = solve_ik(T_b_tool, start, T_e_tool=T_e_tool, iters=150)
        if err >= IK_TOL:
            continue
        q = _nearest_branch(q, seed)
        if q[2] < 0.05 or not -np.pi <= q[1] <= -0.2:  # elbow up, upper arm rising from the shoulder
            continue
        cost = float(np.max(np.abs(q - seed) * JOINT_WEIGHTS))
        if cost < best[1]:
            best = (q, cost)
        if cost < 0.3:
            break
    return best[0]


def aim_camera(p_b: Array, distance: float, T_e_c: Array, seed: Array, view_dir: Array | None = None) -> Array | None:
    """Joint angles that put the eye-in-hand camera (the frame ``T_e_c`` on the flange; any tool frame works)
    ``distance`` [m] from ``p_b`` (base frame), looking at it along ``view_dir`` (default: base +y, straight at
    the fruit wall), image "up" toward +z."""
    d = np.array([0.0, 1.0, 0.0]) if view_dir is None else np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    eye = np.asarray(p_b, float) - distance * d
    R = look_at(eye - d, eye, up=Z_UP)  # the orientation only depends on the direction (distance may be 0)
    return _solve(make_T(R, eye), seed, T_e_c)


def along_tool(
    q: Array, length: float, T_e_tool: Array, step: float = 0.01, min_length: float | None = None
) -> Array | None:
    """Waypoints (n, 6) moving the tool ``length`` [m] along its own z (negative: back), orientation kept.

    Where the line leaves the arm's reach the path ends there; it is None if that leaves less than
    ``min_length`` [m] (default: all of ``length``)."""
    q = np.asarray(q, float)
    T0 = flange_pose(q) @ T_e_tool
    n = max(2, int(np.ceil(abs(length) / step)) + 1)
    need = abs(length) if min_length is None else abs(min_length)
    out = [q]
    for s in np.linspace(0.0, 1.0, n)[1:]:
        T = T0.copy()
        T[:3, 3] = T0[:3, 3] + s * length * T0[:3, 2]
        qi, err = solve_ik(T, out[-1], T_e_tool=T_e_tool)
        if err >= IK_TOL:
            if (s - 1.0 / (n - 1)) * abs(length) + 1e-9 < need:
                return None
            break
        out.append(_nearest_branch(qi, out[-1]))
    return np.array(out) if len(out) > 1 else None


def cup_down(p_b: Array, seed: Array, T_e_tool: Array) -> Array | None:
    """Joint angles with the tool frame at ``p_b`` and the tool pointing straight down (placing in the bin),
    turned about the vertical to the heading nearest ``seed`` (every 30 deg is tried)."""
    best: tuple[Array | None, float] = (None, np.inf)
    for yaw in np.deg2rad(np.arange(0.0, 360.0, 30.0)):
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])  # z down, x at heading yaw
        q = _solve(make_T(R, np.asarray(p_b, float)), seed, T_e_tool)
        if q is not None:
            cost = float(np.max(np.abs(q - seed) * JOINT_WEIGHTS))
            if cost < best[1]:
                best = (q, cost)
    return best[0]
