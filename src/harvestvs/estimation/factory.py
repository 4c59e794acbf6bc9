"""The servo loop's two objects from what a lab has: its nominal calibration, its camera, its config.

No MuJoCo: the simulated run, the harvest and a real arm (``examples/drive_your_arm.py``) all build the controller
and the estimator here, from

- a :class:`~harvestvs.servo.estimates.Calibration` (estimated, never true) and the initial
  :class:`~harvestvs.servo.estimates.Estimates` drawn around it;
- one :class:`~harvestvs.camera.CameraSpec` (frame rate [Hz], pixel noise [px], stereo depth noise ``sigma_d =
  depth_coeff z^2`` [mm, z in m], latency [s]): the fruit filter's prediction step and measurement noise, and the
  identification's frame noise, both come from it;
- the :class:`~harvestvs.servo.controller.ControllerConfig` and
  :class:`~harvestvs.estimation.estimator.EstimatorConfig`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import replace
from typing import Literal, NamedTuple

import numpy as np

from harvestvs.camera import CameraSpec, RGBDCamera
from harvestvs.estimation.completion import MarkerCompletion
from harvestvs.estimation.estimator import EstimatorConfig, PredictingEstimator
from harvestvs.estimation.fruit_filter import FruitFilter, ImmFruitFilter
from harvestvs.servo.controller import ControllerConfig, HybridController, ReferenceController, make_controller
from harvestvs.servo.estimates import (
    Calibration,
    Estimates,
    Uncertainty,
    estimates_for,
    pack_estimates,
    perturbed_calibration,
)


def fruit_filter_for(est: EstimatorConfig, fixed: RGBDCamera, camera: CameraSpec) -> FruitFilter | ImmFruitFilter:
    """The fixed camera's fruit filter of ``est`` (``fruit_model``), tuned from the estimated fixed camera ``fixed``
    (focal length, principal point, depth scale) and the camera's frame rate and noise."""
    intr = fixed.intrinsics
    focal, mu, period = 0.5 * (intr.fu + intr.fv), fixed.depth_scale, 1.0 / camera.rate_hz
    cam = (intr.fu, intr.fv, intr.u0, intr.v0)
    pixel, depth = camera.pixel_sigma, camera.depth_coeff
    if est.fruit_model == "imm":
        bank = len(est.swing_bank_hz)
        return ImmFruitFilter(
            focal, mu, (est.fruit_accel, *est.bank_levels, est.swing_level), period, pixel, depth,
            common_velocity=est.common_velocity, camera=cam, orders=(1, *(2,) * bank, est.swing_order),
            omegas=(0.0, *(2 * math.pi * f for f in est.swing_bank_hz), 0.0),
        )  # fmt: skip
    return FruitFilter(
        focal, mu, est.fruit_accel, period, pixel, depth, common_velocity=est.common_velocity, camera=cam
    )


def make_estimator(
    est: EstimatorConfig, cal: Calibration, camera: CameraSpec, dt: float, needs_fixed: bool = True
) -> PredictingEstimator:
    """The estimator of ``est`` for a controller stepping every ``dt`` [s]: the fruit filter of
    :func:`fruit_filter_for` and the eye-in-hand camera's inter-frame prediction. ``needs_fixed``: the observation is
    invalid without the fixed camera (hybrid) or not (reference). Marker completion (``est.complete_markers``) uses
    the calibration's cameras and arm parameters."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"the control period dt must be a positive number of seconds, got {dt!r}")
    completion = MarkerCompletion(cal.eih, cal.fixed, cal.params) if est.complete_markers else None
    fruit = fruit_filter_for(est, cal.fixed, camera)
    return PredictingEstimator(est, fruit, dt, needs_fixed=needs_fixed, completion=completion)


class Servo(NamedTuple):
    """The controller and the estimator that feeds it, built together."""

    controller: HybridController | ReferenceController
    estimator: PredictingEstimator


def build_servo(
    kind: Literal["hybrid", "reference"],
    cal: Calibration,
    estimates: Estimates,
    camera: CameraSpec,
    gains: ControllerConfig | None = None,
    est: EstimatorConfig | None = None,
    laws: Mapping[str, type] | None = None,
) -> Servo:
    """The controller ``kind`` from ``estimates`` and ``gains`` (its identification told the camera's noise) and its
    estimator (``est``) for ``camera``, at the control period ``gains.dt``. ``cal`` is what the estimator believes
    about the cameras (the marker completion and the fruit filter's camera); for the oracle pass the true one with
    ``gains.adapt`` False. ``laws``: a user's law classes (:func:`~harvestvs.servo.controller.make_controller`)."""
    gains = gains or ControllerConfig()
    est = est or EstimatorConfig()
    if kind not in ("hybrid", "reference"):
        raise ValueError(f"unknown controller {kind!r}; choose 'hybrid' or 'reference'")
    ctrl = make_controller(kind, estimates, gains, camera, cal.params, laws)
    return Servo(ctrl, make_estimator(est, cal, camera, gains.dt, needs_fixed=kind == "hybrid"))


def believed_calibration(
    controller: str, eih_true: RGBDCamera, fixed_true: RGBDCamera, unc: Uncertainty, rng: np.random.Generator
) -> Calibration:
    """What a controller believes: the truth for ``oracle``, else a calibration off by up to ``unc`` (drawn from
    ``rng``; a simulation's stand-in for a lab's datasheets and CAD)."""
    if controller == "oracle":
        return Calibration(eih_true, fixed_true)
    return perturbed_calibration(eih_true, fixed_true, rng, unc=unc)


def initial_estimates(
    controller: str, cal: Calibration, unc: Uncertainty, gains: ControllerConfig, rng: np.random.Generator
) -> tuple[Estimates, ControllerConfig]:
    """The controller's starting estimates and gains: ``oracle`` packs ``cal`` (the truth) and does not adapt;
    otherwise the estimates are drawn around ``cal`` within ``unc``, and ``paper`` runs as published: without the
    identification, with the tracking error in its image laws (``image_error = "tracking"``) and without the secondary
    task (``null_gain = 0``)."""
    if controller == "oracle":
        return pack_estimates(cal.eih, cal.fixed, cal.params), replace(gains, adapt=False)
    est = estimates_for(cal, unc, rng)
    paper = replace(gains, identify=False, image_error="tracking", null_gain=0.0)
    return est, paper if controller == "paper" else gains
