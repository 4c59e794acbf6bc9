"""A hybrid setup without MuJoCo: a UR5, an eye-in-hand camera on its flange, a fixed camera, a moving fruit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.camera import Intrinsics, RGBDCamera
from harvestvs.robot.kinematics import flange_pose
from harvestvs.servo.geometry import HybridGeometry
from harvestvs.transforms import Array, inv_T, look_at, make_T, rot_x, rot_y, rot_z

Q0 = np.array([1.2, -1.9, 1.7, -1.2, -1.57, 0.3])


@dataclass
class Setup:
    eih: RGBDCamera
    fixed: RGBDCamera
    geom: HybridGeometry
    q0: Array
    centre: Array  # fruit centre in the base frame at t = 0 [m]
    offsets: Array  # (3, 3) feature points relative to the centre [m]

    def points(self, t: float, motion: Array) -> Array:
        """Feature points (3, 3) [m, base frame] at time t: centre + motion(t) + offsets."""
        return self.centre + motion_at(t, motion) + self.offsets

    def measure(self, q: Array, pts: Array) -> tuple[Array, Array]:
        """(y, y_f) stacked (9,) each."""
        T_cb = inv_T(flange_pose(q) @ self.eih.T_parent_cam)
        y = self.eih.project(pts @ T_cb[:3, :3].T + T_cb[:3, 3]).ravel()
        y_f = self.fixed.project_from_parent(pts).ravel()
        return y, y_f


def motion_at(t: float, motion: Array) -> Array:
    """A smooth fruit displacement [m]: amplitude ``motion`` (3,) times sines of different rates."""
    return motion * np.array([np.sin(1.3 * t), np.cos(0.9 * t) - 1.0, np.sin(0.7 * t + 0.2)])


def joint_path(t: float, q0: Array) -> Array:
    return q0 + 0.15 * np.sin(np.array([0.8, 1.1, 0.6, 1.5, 1.3, 0.9]) * t + np.arange(6))


def make_setup(rng: np.random.Generator, skew: float = np.pi / 2, mu_e: float = 1000.0, mu_f: float = 1000.0) -> Setup:
    """Cameras with a generic hand-eye rotation and a fixed camera ~0.8 m from the fruit; depth in mm."""
    R_ec = rot_x(0.05) @ rot_y(-0.04) @ rot_z(0.1)
    T_ec = make_T(R_ec, np.array([0.0, -0.065, 0.025]))
    eih = RGBDCamera(Intrinsics(fu=612.0, fv=618.0, u0=318.0, v0=243.0, skew=skew), mu_e, T_ec)
    T_bc = flange_pose(Q0) @ T_ec
    centre = T_bc[:3, :3] @ np.array([0.01, -0.02, 0.5]) + T_bc[:3, 3]
    eye = centre + np.array([0.3, -0.7, 0.25])
    T_bf = make_T(look_at(eye, centre), eye)
    fixed = RGBDCamera(Intrinsics(fu=605.0, fv=607.0, u0=322.0, v0=238.0, skew=skew), mu_f, T_bf)
    # three points on a 40 mm apple, 45 deg off the axis towards the eye-in-hand camera
    n = T_bc[:3, 3] - centre
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    az = np.deg2rad([90.0, 210.0, 330.0]) + rng.uniform(-0.2, 0.2)
    offs = np.array(
        [0.04 * (np.cos(np.pi / 4) * n + np.sin(np.pi / 4) * (np.cos(a) * e1 + np.sin(a) * e2)) for a in az]
    )
    return Setup(eih, fixed, HybridGeometry.from_cameras(eih, fixed), Q0.copy(), centre, offs)


class RigidArm:
    """A MuJoCo-free UR5 plant for controller tests: pinocchio ABA (armature included) plus viscous
    damping, semi-implicit Euler at ``dt`` [s]."""

    def __init__(self, q0: Array, dt: float = 1e-3) -> None:
        import pinocchio as pin

        from harvestvs.robot.params import UR5
        from harvestvs.robot.pinocchio_model import build_model

        self._pin = pin
        self.model = build_model()
        self.data = self.model.createData()
        self.damping = np.asarray(UR5.damping)
        self.q = np.asarray(q0, float).copy()
        self.dq = np.zeros(6)
        self.dt = dt

    def step(self, tau: Array) -> None:
        ddq = self._pin.aba(self.model, self.data, self.q, self.dq, np.asarray(tau) - self.damping * self.dq)
        self.dq = self.dq + self.dt * ddq
        self.q = self.q + self.dt * self.dq

    def H(self) -> Array:
        M = self._pin.crba(self.model, self.data, self.q)
        return np.triu(M) + np.triu(M, 1).T
