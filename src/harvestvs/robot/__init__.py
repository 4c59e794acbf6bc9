"""The UR5 arm: parameters (one source of truth), kinematics, dynamics models."""

from harvestvs.robot.kinematics import flange_pose, geometric_jacobian, link_frames
from harvestvs.robot.params import UR5, LinkInertia, UR5Params

__all__ = ["UR5", "LinkInertia", "UR5Params", "flange_pose", "geometric_jacobian", "link_frames"]
