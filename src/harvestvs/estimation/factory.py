"""The configured estimator from what a lab has: its nominal calibration, its cameras' rate and noise.

No MuJoCo: the simulation (``experiments.closed_loop.estimator_for``) and a real arm build the estimator the
same way, from an :class:`~harvestvs.estimation.estimator.EstimatorConfig`, the (estimated, never true)
:class:`~harvestvs.servo.estimates.Calibration` and the camera's frame rate and noise:

- ``rate_hz`` [Hz]: frame rate (the fruit filter's prediction step is ``1 / rate_hz``);
- ``pixel_sigma`` [px]: standard deviation of a marker centroid;
- ``depth_coeff`` [mm per m^2]: stereo depth noise ``sigma_d = depth_coeff z^2`` (``z`` in m).

``EstimatorConfig.pixel_sigma`` and ``depth_coeff`` override the last two where set.
"""

from __future__ import annotations

import math

from harvestvs.camera import RGBDCamera
from harvestvs.estimation.completion import MarkerCompletion
from harvestvs.estimation.estimator import Estimator, EstimatorConfig, PredictingEstimator, ZohEstimator
from harvestvs.estimation.fruit_filter import FruitFilter, ImmFruitFilter
from harvestvs.servo.estimates import Calibration
from harvestvs.validation import FieldError


def _check_camera(rate_hz: float, pixel_sigma: float, depth_coeff: float) -> None:
    for key, v, lo in (
        ("rate_hz", rate_hz, "> 0"),
        ("pixel_sigma", pixel_sigma, ">= 0"),
        ("depth_coeff", depth_coeff, ">= 0"),
    ):
        if not math.isfinite(v) or v < 0 or (v == 0 and lo == "> 0"):
            raise FieldError("fruit_filter_for", key, f"must be finite and {lo}, got {v}")


def fruit_filter_for(
    est: EstimatorConfig, fixed: RGBDCamera, rate_hz: float, pixel_sigma: float, depth_coeff: float
) -> FruitFilter | ImmFruitFilter:
    """The fixed camera's fruit filter of ``est`` (``fruit_model``), tuned from the estimated fixed camera ``fixed``
    (focal length, principal point, depth scale) and the camera's frame rate and noise (module docstring)."""
    _check_camera(rate_hz, pixel_sigma, depth_coeff)
    intr = fixed.intrinsics
    focal, mu, period = 0.5 * (intr.fu + intr.fv), fixed.depth_scale, 1.0 / rate_hz
    camera = (intr.fu, intr.fv, intr.u0, intr.v0)
    pixel = pixel_sigma if est.pixel_sigma is None else est.pixel_sigma
    depth = depth_coeff if est.depth_coeff is None else est.depth_coeff
    if est.fruit_model == "imm":
        bank = len(est.swing_bank_hz)
        return ImmFruitFilter(
            focal, mu, (est.fruit_accel, *est.bank_levels, est.swing_level), period, pixel, depth, gate=est.gate,
            common_velocity=est.common_velocity, camera=camera, orders=(1, *(2,) * bank, est.swing_order),
            omegas=(0.0, *(2 * math.pi * f for f in est.swing_bank_hz), 0.0),
        )  # fmt: skip
    return FruitFilter(
        focal, mu, est.fruit_accel, period, pixel, depth, gate=est.gate, adapt_s=est.noise_adapt_s,
        common_velocity=est.common_velocity, camera=camera,
    )  # fmt: skip


def make_estimator(
    est: EstimatorConfig,
    cal: Calibration,
    dt: float,
    rate_hz: float,
    pixel_sigma: float,
    depth_coeff: float,
    needs_fixed: bool = True,
    dyf_tau: float = 0.05,
) -> Estimator:
    """The estimator of ``est`` for a controller stepping every ``dt`` [s]: ``predict`` (fruit filter from
    :func:`fruit_filter_for`, inter-frame prediction) or ``zoh`` (hold; ``y_f_dot`` low-passed with ``dyf_tau``
    [s]). ``needs_fixed``: the observation is invalid without the fixed camera (hybrid) or not (reference).
    Marker completion (``est.complete_markers``) uses the calibration's cameras and arm parameters."""
    completion = MarkerCompletion(cal.eih, cal.fixed, cal.params) if est.complete_markers else None
    if est.kind == "zoh":
        return ZohEstimator(dyf_tau, est.settle_s, dt, est.history_s, completion)
    fruit = fruit_filter_for(est, cal.fixed, rate_hz, pixel_sigma, depth_coeff)
    return PredictingEstimator(est, fruit, dt, needs_fixed=needs_fixed, completion=completion)
