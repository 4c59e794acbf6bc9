"""Both cameras' perception: a capture of RGB-D frames in, the estimator's :class:`~harvestvs.estimation.frames.Frame`
of features ``(u [px], v [px], d [mm])`` per feature point out (the markers, or the apple's own points).

Each camera runs its own :class:`~harvestvs.perception.pipeline.FeaturePipeline`. Until a camera has its target, the
caller's hint (an image point [px]) picks it: the drive loop offers the eye-in-hand image's centre (or the operator's
point) and, for the fixed camera, that target's projection through the nominal calibration. A marker nearer than
``margin_px`` to the image border is lost (a NaN row: the frame then carries what was seen as ``y_partial``).
"""

from __future__ import annotations

import numpy as np

from harvestvs.camera import RGBDCamera, features_valid
from harvestvs.estimation.frames import Frame
from harvestvs.perception.apple import AppleExtractor
from harvestvs.perception.detection import Detector
from harvestvs.perception.frames import FramePair, RGBDFrame
from harvestvs.perception.pipeline import FeaturePipeline, PipelineResult
from harvestvs.robot.kinematics import flange_pose
from harvestvs.transforms import Array

MM_PER_M = 1000.0
HINT_RADIUS_PX = 150.0
"""How far [px] from a hint a target may be acquired: a hint is a projection through uncalibrated cameras (the fixed
camera's estimate in the eye-in-hand view, ~100 px off)."""


def feature_rows(res: PipelineResult, camera: RGBDCamera, margin_px: float) -> Array | None:
    """The target's markers as ``(u, v, d [mm])`` rows (9,), NaN rows for lost ones; None without a target."""
    if res.target is None:
        return None
    rows = res.markers.copy()
    rows[:, 2] *= MM_PER_M
    with np.errstate(invalid="ignore"):
        rows[~camera.in_image(rows, margin_px)] = np.nan
    return rows.ravel() if np.any(np.isfinite(rows[:, 0])) else None


def _split(y: Array | None) -> tuple[Array | None, Array | None]:
    """``(whole, partial)``: all three markers, or what was seen of them (NaN rows), or neither."""
    if y is None:
        return None, None
    return (y, None) if features_valid(y) else (None, y)


class PairPerception:
    """Detect, track and extract in both cameras (module docstring). ``detectors``: one per camera (eih, fixed);
    ``cameras``: the nominal eye-in-hand and fixed cameras (image size, the border check, and for the apple's
    features the believed hand-eye and fixed-camera rotations); ``features``: ``markers`` or ``apple``."""

    def __init__(
        self,
        detectors: tuple[Detector, Detector],
        cameras: tuple[RGBDCamera, RGBDCamera],
        margin_px: float = 2.0,
        features: str = "markers",
    ):
        if features not in ("markers", "apple"):
            raise ValueError(f"features must be markers or apple, got {features!r}")
        self.features = features
        ex = (AppleExtractor(cameras[0].K), AppleExtractor(cameras[1].K)) if features == "apple" else (None, None)
        self.pipelines = (FeaturePipeline(detectors[0], ex[0]), FeaturePipeline(detectors[1], ex[1]))
        self.cameras = cameras
        self.margin_px = margin_px
        self.results: list[PipelineResult | None] = [None, None]

    @property
    def acquired(self) -> tuple[bool, bool]:
        return self.pipelines[0].tracker.acquired, self.pipelines[1].tracker.acquired

    def rotations(self, q: Array | None) -> tuple[Array | None, Array | None]:
        """The base frame's axes in each camera as believed, at joints ``q`` [rad]: ``R_ce_hat R_be(q)^T`` (the arm's
        kinematics) and ``R_fb_hat`` (the apple's features need them; None without ``q`` or for the markers)."""
        if self.features != "apple" or q is None:
            return None, None
        R_be = flange_pose(np.asarray(q, float))[:3, :3]
        R_ce = np.asarray(self.cameras[0].T_parent_cam)[:3, :3].T
        return R_ce @ R_be.T, np.asarray(self.cameras[1].T_parent_cam)[:3, :3].T

    def _one(
        self, k: int, frame: RGBDFrame | None, hint: tuple[float, float] | None, R_cam_base: Array | None
    ) -> Array | None:
        if frame is None:
            self.results[k] = None
            return None
        p = self.pipelines[k]
        res = p.process(
            frame, hint if not p.tracker.acquired else None, HINT_RADIUS_PX if hint is not None else None, R_cam_base
        )
        self.results[k] = res
        return feature_rows(res, self.cameras[k], self.margin_px)

    def process(
        self,
        pair: FramePair,
        t_arrival: float,
        hints: tuple[tuple[float, float] | None, tuple[float, float] | None] = (None, None),
        q: Array | None = None,
    ) -> Frame:
        """The estimator's frame of ``pair``, delivered at ``t_arrival`` [s]; ``q`` [rad]: the arm's joints at the
        capture (the apple's features are expressed through the arm's kinematics)."""
        rots = self.rotations(q)
        y, y_part = _split(self._one(0, pair.eih, hints[0], rots[0]))
        yf, yf_part = _split(self._one(1, pair.fixed, hints[1], rots[1]))
        return Frame(pair.t_capture, t_arrival, y, yf, y_part, yf_part)
