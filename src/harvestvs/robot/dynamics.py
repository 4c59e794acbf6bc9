"""Slotine-Li dynamics regressor of the UR5 (spec section 4, the paper's Property 3).

Model ``H(q) q_dd + C(q, q_d) q_d + g(q) + F q_d = tau`` with the Christoffel ``C`` (so that
``H_dot - 2C`` is skew), rotor armature inside ``H`` and viscous friction ``F``. The regressor

    Y_d(q, q_d, q_d_r, q_dd_r) theta_d = H q_dd_r + C(q, q_d) q_d_r + g + F q_d_r

is built from the standard torque regressor ``R(q, v, a)`` (``tau = R pi``, 10 inertial
parameters per link, pinocchio's ``computeJointTorqueRegressor``). The Coriolis term is the
symmetric bilinear form of ``c(v) = C(q, v) v``; polarizing with ``v +- w`` cancels gravity:

    C(q, q_d) q_d_r = 1/4 [R(q, q_d + q_d_r, 0) - R(q, q_d - q_d_r, 0)] pi
    Y_d = [ R(q, 0, q_dd_r) + 1/4 (R(q, q_d + q_d_r, 0) - R(q, q_d - q_d_r, 0)) | diag(q_dd_r) | diag(q_d_r) ]

``theta_d`` (72) = 10 inertial parameters per link in pinocchio's order
``(m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz)`` (inertia about the joint frame
origin), then 6 armatures [kg m^2], then 6 viscous coefficients [N m s/rad].
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin

from harvestvs.robot import _kernels as kernels
from harvestvs.robot.fast import Placements
from harvestvs.robot.params import UR5, LinkInertia, UR5Params
from harvestvs.robot.pinocchio_model import build_model
from harvestvs.transforms import Array

N_INERTIAL = 10
P_DYN = 72


class DynamicsRegressor:
    """``Y_d(q, q_d, q_d_r, q_dd_r)`` for a 6-joint arm, from compiled kernels on the kinematic structure only
    (:mod:`harvestvs.robot._kernels`; equal to the polarized pinocchio ``computeJointTorqueRegressor`` form
    above to 1e-14, tested).

    The arm's inertias do not enter the regressor (only the kinematics does), so the controller knows
    nothing it should not.
    """

    def __init__(self, params: UR5Params = UR5) -> None:
        self.placements = Placements(params)
        self.n = self.placements.nq
        self._zero = np.zeros(self.n)

    def __call__(self, q: Array, dq: Array, dq_r: Array, ddq_r: Array) -> Array:
        """6x72 regressor; inputs [rad, rad/s, rad/s, rad/s^2], each of shape (6,)."""
        n = self.n
        if q.shape != (n,) or dq.shape != (n,) or dq_r.shape != (n,) or ddq_r.shape != (n,):
            shapes = [np.shape(x) for x in (q, dq, dq_r, ddq_r)]
            raise ValueError(f"q, dq, dq_r, ddq_r must each have shape ({n},), got {shapes}")
        pl = self.placements
        R_rel, R, p = kernels.chain_poses(np.ascontiguousarray(q, dtype=float), pl.P_R, pl.P_p)
        return self.at(R_rel, R, p, dq, dq_r, ddq_r)

    def at(self, R_rel: Array, R: Array, p: Array, dq: Array, dq_r: Array, ddq_r: Array) -> Array:
        """:meth:`__call__` with the joint frames of ``q`` given (``ChainState.R_rel``, ``.R``, ``.p``)."""
        f = np.ascontiguousarray
        return kernels.slotine_li_regressor(
            R_rel, self.placements.P_p, R, p, f(dq, dtype=float), f(dq_r, dtype=float), f(ddq_r, dtype=float),
            self.placements.gravity,
        )  # fmt: skip


def pinocchio_regressor(
    models: tuple[pin.Model, pin.Data, pin.Model, pin.Data], q: Array, dq: Array, dq_r: Array, ddq_r: Array
) -> Array:
    """The same ``Y_d`` from pinocchio's ``computeJointTorqueRegressor``: the reference :class:`DynamicsRegressor`
    is tested against. ``models``: the arm with gravity and without (``model0``), both with zero armature, and
    their data."""
    model, data, model0, data0 = models
    n = model.nv
    out = np.zeros((n, (N_INERTIAL + 2) * n))
    ni = N_INERTIAL * n
    r = pin.computeJointTorqueRegressor(model, data, q, 0.5 * (dq + dq_r), ddq_r)
    r = r - pin.computeJointTorqueRegressor(model0, data0, q, 0.5 * (dq - dq_r), np.zeros(n))
    out[:, :ni] = r
    out[:, ni : ni + n] = np.diag(ddq_r)
    out[:, ni + n :] = np.diag(dq_r)
    return out


def pinocchio_models(params: UR5Params = UR5) -> tuple[pin.Model, pin.Data, pin.Model, pin.Data]:
    """The ``models`` argument of :func:`pinocchio_regressor` for ``params``."""
    model, model0 = build_model(params), build_model(params, gravity=np.zeros(3))
    model.armature[:] = model0.armature[:] = 0.0
    return model, model.createData(), model0, model0.createData()


def theta_d_from(params: UR5Params = UR5) -> Array:
    """Pack ``theta_d`` (72) from the arm's physical parameters."""
    model = build_model(params)
    inertial = np.concatenate([model.inertias[j].toDynamicParameters() for j in range(1, model.njoints)])
    return np.concatenate([inertial, np.asarray(params.armature, float), np.asarray(params.damping, float)])


MIN_FACTOR = 0.02
"""Smallest scale factor :func:`perturb_params` applies (a link never loses all its mass)."""


def perturb_params(
    params: UR5Params, rng: np.random.Generator, fraction: float = 0.5, inverse: bool = False
) -> UR5Params:
    """Inertial parameters scaled by independent factors in ``[1 - fraction, 1 + fraction]``
    (divided by them with ``inverse=True``: where the truth lies, seen from such an estimate).

    Masses, each centre-of-mass coordinate (as an offset of the link size), inertia diagonals,
    armatures and damping; the result stays physically consistent (positive definite inertia):
    factors are kept at or above ``MIN_FACTOR`` (``fraction = 1`` is "anything from ~0 to 2x").
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"perturbation fraction must be in [0, 1], got {fraction}")

    def f(shape: int | tuple[int, ...] = ()) -> Array:
        g = np.maximum(1.0 + rng.uniform(-fraction, fraction, shape), MIN_FACTOR)
        return 1.0 / g if inverse else g

    links = []
    for link in params.links:
        inertia = np.diag(np.diag(link.inertia_matrix()) * f(3))
        com = np.asarray(link.com) + fraction * 0.05 * rng.uniform(-1, 1, 3)
        links.append(
            LinkInertia(
                float(link.mass * f()), tuple(float(c) for c in com), tuple(tuple(map(float, r)) for r in inertia)
            )
        )
    return replace(
        params,
        links=tuple(links),
        armature=tuple(float(a) for a in np.asarray(params.armature) * f(6)),
        damping=tuple(float(b) for b in np.asarray(params.damping) * f(6)),
    )
