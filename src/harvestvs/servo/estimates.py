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
from harvestvs.servo import parameterization as image_models
from harvestvs.servo.geometry import HybridGeometry
from harvestvs.transforms import Array, make_T
from harvestvs.validation import bounded, check_fields


@dataclass(frozen=True)
class Uncertainty:
    """Calibration uncertainty of the initial estimates (uniform, symmetric).

    Relative for intrinsics, depth scale and inertial parameters, absolute for poses.
    """

    intrinsics: float = bounded(0.25, ge=0, le=0.9)
    """Focal lengths, principal point and depth scale: ``x (1 + U(-a, a))``."""
    rotation_deg: float = bounded(8.0, ge=0, le=90)
    """Hand-eye and base-to-fixed-camera rotation error about a random axis [deg]."""
    translation_m: float = bounded(0.03, ge=0, le=0.5)
    """Hand-eye and base-to-fixed-camera translation error per axis [m]."""
    inertial: float = bounded(0.5, ge=0, le=1.0)
    """Link masses, first moments and inertias: ``x (1 + U(-a, a))``."""

    def __post_init__(self) -> None:
        check_fields(self)


def _rotvec(w: Array) -> Array:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def perturb_camera(
    cam: RGBDCamera, rng: np.random.Generator, unc: Uncertainty = Uncertainty(), inverse: bool = False
) -> RGBDCamera:
    """A camera whose focal lengths, principal point, depth scale and pose are off by up to ``unc``.

    Relative errors multiply by ``1 + U(-a, a)``; ``inverse=True`` divides instead: that is where the
    true camera lies, seen from an estimate made with ``inverse=False``.
    """

    def f() -> float:
        g = float(1.0 + rng.uniform(-unc.intrinsics, unc.intrinsics))
        return 1.0 / g if inverse else g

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
    """Parameter vectors: ``theta_k`` (117), ``theta_m`` (81), ``theta_e`` (45), ``theta_d`` (72).

    ``spread`` (optional): per entry, how far the truth may lie from this estimate under the declared
    uncertainty (absolute half-widths, same layout); it sizes the adaptation boxes. ``covariance_km`` (198x198,
    ``theta_k`` then ``theta_m``), optional: the second moment of the truth about this estimate over the same draws,
    the prior of the Kalman identification (:mod:`harvestvs.servo.identification`).
    """

    theta_k: Array
    theta_m: Array
    theta_e: Array
    theta_d: Array
    spread: Estimates | None = None
    covariance_km: Array | None = None


@dataclass(frozen=True)
class Calibration:
    """The physical values a lab believes in: both cameras (depth in mm) and the arm's inertial parameters."""

    eih: RGBDCamera
    fixed: RGBDCamera
    params: UR5Params = UR5


def pack_estimates(eih: RGBDCamera, fixed: RGBDCamera, params: UR5Params = UR5) -> Estimates:
    """All parameter vectors from physical values (true ones for oracles and tests, perturbed ones otherwise)."""
    geom = HybridGeometry.from_cameras(eih, fixed)
    return Estimates(
        image_models.theta_k_from(geom),
        image_models.theta_m_from(geom),
        image_models.theta_eih_from(geom),
        theta_d_from(params),
    )


def perturbed_calibration(
    eih: RGBDCamera,
    fixed: RGBDCamera,
    rng: np.random.Generator,
    params: UR5Params = UR5,
    unc: Uncertainty = Uncertainty(),
) -> Calibration:
    """A nominal calibration off the true one by up to ``unc`` (seeded by ``rng``)."""
    return Calibration(
        perturb_camera(eih, rng, unc), perturb_camera(fixed, rng, unc), perturb_params(params, rng, unc.inertial)
    )


def uncertainty_spread(cal: Calibration, unc: Uncertainty, rng: np.random.Generator, samples: int = 128) -> Estimates:
    """Per entry, the largest ``|theta - theta_hat|`` over ``samples`` draws of where the truth may lie, with the
    second moment ``E[(theta - theta_hat)(theta - theta_hat)^T]`` of ``(theta_k, theta_m)`` over the same draws
    (``covariance_km``).

    The truth, seen from an estimate made with ``unc``, is the estimate perturbed the inverse way
    (relative errors divide, poses rotate and shift back by up to the same amount); the entries of
    theta are products of the physical values, so the spread is sampled rather than bounded in closed form.
    """
    nominal = pack_estimates(cal.eih, cal.fixed, cal.params)
    top = [np.zeros_like(v) for v in (nominal.theta_k, nominal.theta_m, nominal.theta_e, nominal.theta_d)]
    n_k, n_m = nominal.theta_k.size, nominal.theta_m.size
    M_km = np.zeros((n_k + n_m, n_k + n_m))
    for _ in range(samples):
        draw = pack_estimates(
            perturb_camera(cal.eih, rng, unc, inverse=True),
            perturb_camera(cal.fixed, rng, unc, inverse=True),
            perturb_params(cal.params, rng, unc.inertial, inverse=True),
        )
        for acc, a, b in zip(
            top,
            (draw.theta_k, draw.theta_m, draw.theta_e, draw.theta_d),
            (nominal.theta_k, nominal.theta_m, nominal.theta_e, nominal.theta_d),
            strict=True,
        ):
            np.maximum(acc, np.abs(a - b), out=acc)
        d_km = np.concatenate([draw.theta_k - nominal.theta_k, draw.theta_m - nominal.theta_m])
        M_km += np.outer(d_km, d_km)
    n = max(samples, 1)
    return Estimates(top[0], top[1], top[2], top[3], covariance_km=M_km / n)


def estimates_for(cal: Calibration, unc: Uncertainty, rng: np.random.Generator, spread_samples: int = 128) -> Estimates:
    """The parameter vectors of calibration ``cal`` with the spread of the truth around them under ``unc``
    (:func:`uncertainty_spread`, from a generator spawned off ``rng``; ``spread_samples = 0``: no spread)."""
    est = pack_estimates(cal.eih, cal.fixed, cal.params)
    if spread_samples <= 0:
        return est
    spread = uncertainty_spread(cal, unc, np.random.default_rng(rng.integers(2**63)), spread_samples)
    return Estimates(est.theta_k, est.theta_m, est.theta_e, est.theta_d, spread, spread.covariance_km)


def initial_estimates(
    eih: RGBDCamera,
    fixed: RGBDCamera,
    rng: np.random.Generator,
    params: UR5Params = UR5,
    unc: Uncertainty = Uncertainty(),
    spread_samples: int = 128,
) -> Estimates:
    """Estimates packed from cameras and arm parameters perturbed by ``unc`` (seeded by ``rng``), with the
    spread of the truth around them (:func:`estimates_for`)."""
    return estimates_for(perturbed_calibration(eih, fixed, rng, params, unc), unc, rng, spread_samples)
