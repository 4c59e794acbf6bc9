"""The arm's models at control rate: flange pose, geometric Jacobian and the joint frames the dynamics
regressor reuses, from compiled kernels (:mod:`harvestvs.robot._kernels`) on the placements of the pinocchio
model (:mod:`harvestvs.robot.pinocchio_model`, the reference the tests compare with)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from harvestvs.robot import _kernels as kernels
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.robot.pinocchio_model import FLANGE_FRAME, build_model
from harvestvs.transforms import Array


class ChainState(NamedTuple):
    """The arm at one joint vector: joint frames in their parents (``R_rel`` (6,3,3)) and in the base (``R``,
    ``p``), the flange pose ``R_be`` (3x3), ``t_be`` (3,) [m] and its Jacobian halves ``Jv``, ``Jw`` (3x6)
    (``[v; w] = J dq``, flange origin, base frame)."""

    R_rel: Array
    R: Array
    p: Array
    R_be: Array
    t_be: Array
    Jv: Array
    Jw: Array


class Placements:
    """Fixed joint placements ``P_R`` (6,3,3), ``P_p`` (6,3) and the flange in the last joint frame."""

    def __init__(self, params: UR5Params = UR5) -> None:
        model = build_model(params)
        j = range(1, model.njoints)
        self.P_R = np.ascontiguousarray([np.asarray(model.jointPlacements[i].rotation) for i in j])
        self.P_p = np.ascontiguousarray([np.asarray(model.jointPlacements[i].translation) for i in j])
        flange = model.frames[model.getFrameId(FLANGE_FRAME)].placement
        self.F_R = np.ascontiguousarray(flange.rotation)
        self.F_p = np.ascontiguousarray(flange.translation)
        self.gravity = np.ascontiguousarray(model.gravity.linear, dtype=float)
        self.nq = model.nq
        self.packed = np.concatenate([self.P_R.ravel(), self.P_p.ravel(), self.F_R.ravel(), self.F_p, self.gravity])
        """All of the above in one vector (the compiled control step's layout, ``servo._kernels.N_PLACEMENTS``)."""


class FastKinematics:
    """Flange pose and geometric Jacobian (same DH model as pinocchio's, to 1e-15; ~1 us per call).

    ``__call__(q)`` returns ``(T_be, J_b)`` like :func:`harvestvs.robot.kinematics.geometric_jacobian`,
    with ``J_b = [v; w]`` of the flange origin in the base frame; :meth:`state` the whole :class:`ChainState`.
    """

    def __init__(self, params: UR5Params = UR5) -> None:
        self.placements = Placements(params)

    def state(self, q: Array) -> ChainState:
        pl = self.placements
        return ChainState(*kernels.arm_state(np.ascontiguousarray(q, dtype=float), pl.P_R, pl.P_p, pl.F_R, pl.F_p))

    def __call__(self, q: Array) -> tuple[Array, Array]:
        pl = self.placements
        T, J = kernels.flange_T_J(np.ascontiguousarray(q, dtype=float), pl.P_R, pl.P_p, pl.F_R, pl.F_p)
        return T, J
