"""Initial estimates from perturbed physical parameters (spec section 7).

Raw random ``theta_hat`` makes ``Q_hat`` sign-wrong; a lab instead starts from nominal values
with a stated uncertainty. Defaults: intrinsics and depth scale +-25 %, rotations +-8 deg about a
random axis, translations +-3 cm per axis, inertial parameters +-50 %.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.robot.dynamics import perturb_params, theta_d_from
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.servo import parameterization as par
from harvestvs.servo.geometry import HybridGeometry
from harvestvs.transforms import Array, make_T


@dataclass(frozen=True)
class Uncertainty:
    """Calibration uncertainty: relative for intrinsics/depth/inertia, absolute for poses."""

    intrinsics: float = 0.25
    rotation_deg: float = 8.0
    translation_m: float = 0.03
    inertial: float = 0.5


def _rotvec(w: Array) -> Array:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def perturb_camera(cam: RGBDCamera, rng: np.random.Generator, unc: Uncertainty = Uncertainty()) -> RGBDCamera:
    """A camera whose focal lengths, principal point, depth scale and pose are off by up to ``unc``."""

    def f() -> float:
        return float(1.0 + rng.uniform(-unc.intrinsics, unc.intrinsics))

    intr = cam.intrinsics
    new_intr = replace(intr, fu=intr.fu * f(), fv=intr.fv * f(), u0=intr.u0 * f(), v0=intr.v0 * f())
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    dR = _rotvec(axis * np.deg2rad(rng.uniform(-unc.rotation_deg, unc.rotation_deg)))
    T = np.asarray(cam.T_parent_cam, float)
    T_new = make_T(T[:3, :3] @ dR, T[:3, 3] + rng.uniform(-unc.translation_m, unc.translation_m, 3))
    return RGBDCamera(new_intr, cam.depth_scale * f(), T_new, cam.min_depth)


@dataclass(frozen=True)
class Estimates:
    """Parameter vectors: ``theta_k`` (117), ``theta_m`` (81), ``theta_e`` (45), ``theta_d`` (72)."""

    theta_k: Array
    theta_m: Array
    theta_e: Array
    theta_d: Array


def pack_estimates(eih: RGBDCamera, fixed: RGBDCamera, params: UR5Params = UR5) -> Estimates:
    """All parameter vectors from physical values (true ones for oracles and tests, perturbed ones otherwise)."""
    geom = HybridGeometry.from_cameras(eih, fixed)
    return Estimates(par.theta_k_from(geom), par.theta_m_from(geom), par.theta_eih_from(geom), theta_d_from(params))


def initial_estimates(
    eih: RGBDCamera,
    fixed: RGBDCamera,
    rng: np.random.Generator,
    params: UR5Params = UR5,
    unc: Uncertainty = Uncertainty(),
) -> Estimates:
    """Estimates packed from cameras and arm parameters perturbed by ``unc`` (seeded by ``rng``)."""
    return pack_estimates(
        perturb_camera(eih, rng, unc), perturb_camera(fixed, rng, unc), perturb_params(params, rng, unc.inertial)
    )
