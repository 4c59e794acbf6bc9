"""A pinocchio model of the UR5 built from :mod:`harvestvs.robot.params` (no URDF).

Joint frame i coincides with DH frame i-1 rotated by q_i (revolute about its z axis), so the
placement of joint i in joint i-1 is the fixed DH part of link i-1, and link i's inertia sits
at the fixed DH part of link i. Pinocchio's RNEA and CRBA include ``model.armature``; viscous
damping is not part of them and :func:`inverse_dynamics` adds it.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from harvestvs.robot.params import UR5, UR5Params
from harvestvs.transforms import Array

FLANGE_FRAME = "flange"


def _se3(T: Array) -> pin.SE3:
    return pin.SE3(np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]))


def build_model(params: UR5Params = UR5, gravity: Array | None = None) -> pin.Model:
    """Pinocchio model of the arm with its base at the origin, z up; gravity [m/s^2] along -z by default."""
    model = pin.Model()
    model.name = "ur5"
    parent = 0
    placement = pin.SE3.Identity()
    for i, link in enumerate(params.links):
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        Tf = params.dh_fixed(i)
        R, t = Tf[:3, :3], Tf[:3, 3]
        com = R @ np.asarray(link.com) + t
        inertia = R @ link.inertia_matrix() @ R.T
        model.appendBodyToJoint(jid, pin.Inertia(link.mass, com, inertia), pin.SE3.Identity())
        model.addFrame(pin.Frame(f"link{i + 1}", jid, pin.SE3.Identity(), pin.FrameType.BODY))
        parent = jid
        placement = _se3(Tf)
    model.addFrame(pin.Frame(FLANGE_FRAME, parent, placement, pin.FrameType.OP_FRAME))
    model.armature = np.asarray(params.armature, dtype=float)
    model.damping = np.asarray(params.damping, dtype=float)
    lim = np.asarray(params.position_limit)
    model.lowerPositionLimit = -lim
    model.upperPositionLimit = lim
    model.effortLimit = np.asarray(params.torque_limit, dtype=float)
    model.velocityLimit = np.asarray(params.velocity_limit, dtype=float)
    if gravity is not None:
        model.gravity.linear = np.asarray(gravity, dtype=float)
    return model


def inverse_dynamics(
    model: pin.Model, data: pin.Data, q: Array, dq: Array, ddq: Array, params: UR5Params = UR5
) -> Array:
    """Joint torques [N m] of the simulated plant: ``RNEA(q, dq, ddq)`` (armature included) ``+ damping*dq``."""
    tau = pin.rnea(model, data, q, dq, ddq)
    return np.asarray(tau) + np.asarray(params.damping) * dq


def flange_pose(model: pin.Model, data: pin.Data, q: Array) -> Array:
    """``T_b_e`` [m] from pinocchio's forward kinematics."""
    pin.framesForwardKinematics(model, data, q)
    return np.asarray(data.oMf[model.getFrameId(FLANGE_FRAME)].homogeneous)


class PinocchioKinematics:
    """Flange pose and geometric Jacobian through pinocchio: the reference for
    :class:`harvestvs.robot.fast.FastKinematics` (what the control step uses).

    ``__call__(q)`` returns ``(T_be, J_b)`` with ``J_b = [v; w]`` of the flange origin in the base frame.
    """

    def __init__(self, params: UR5Params = UR5) -> None:
        self.model = build_model(params)
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(FLANGE_FRAME)

    def __call__(self, q: Array) -> tuple[Array, Array]:
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)
        pin.updateFramePlacement(m, d, self.frame)
        J = pin.getFrameJacobian(m, d, self.frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return np.asarray(d.oMf[self.frame].homogeneous), np.asarray(J)
