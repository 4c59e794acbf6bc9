"""One camera's perception chain: detect -> track the target -> extract its three feature points (the markers, or
the apple's own points: :mod:`harvestvs.perception.apple`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from harvestvs.perception.apple import AppleExtractor
from harvestvs.perception.detection import Detection, Detector
from harvestvs.perception.frames import RGBDFrame
from harvestvs.perception.markers import MarkerExtractor
from harvestvs.perception.tracking import TargetTracker
from harvestvs.transforms import Array


@dataclass(frozen=True)
class PipelineResult:
    """What one frame gave: ``features`` (9,) ``(u [px], v [px], d [m])`` per marker, or None when the
    target or any marker is lost; ``markers`` (3, 3) with NaN rows for lost markers; the target and all
    detections."""

    features: Array | None
    markers: Array
    target: Detection | None
    detections: list[Detection] = field(default_factory=list)

    @property
    def lost(self) -> tuple[bool, ...]:
        """Per marker, whether it was lost."""
        return tuple(bool(np.any(np.isnan(r))) for r in self.markers)


class FeaturePipeline:
    """Detector + tracker + feature extractor of one camera (markers unless told). Call :meth:`process` once per
    frame."""

    def __init__(
        self,
        detector: Detector,
        extractor: MarkerExtractor | AppleExtractor | None = None,
        tracker: TargetTracker | None = None,
    ) -> None:
        self.detector = detector
        self.extractor = extractor or MarkerExtractor()
        self.tracker = tracker or TargetTracker()

    def process(
        self,
        frame: RGBDFrame,
        hint_uv: tuple[float, float] | None = None,
        hint_radius_px: float | None = None,
        R_cam_base: Array | None = None,
        neighbours: Sequence[tuple[float, float]] = (),
    ) -> PipelineResult:
        """Detect and extract; ``hint_uv`` [px] (re)acquires the target near that image point (within
        ``hint_radius_px`` when given, else the tracker's gate; ``neighbours``: the same prediction's image points
        of the fruit around it, :meth:`TargetTracker.acquire`). ``R_cam_base``: the base frame's axes in this
        camera as believed at the frame's capture (the apple's features need it, the markers do not)."""
        detections = self.detector.detect(frame)
        if hint_uv is not None:
            target = self.tracker.acquire(detections, hint_uv, frame.t, hint_radius_px, neighbours)
        else:
            target = self.tracker.update(detections, frame.t)
        n = self.extractor.n_points
        if target is None:
            return PipelineResult(None, np.full((n, 3), np.nan), None, detections)
        markers = self.extractor.extract(frame, target, R_cam_base, detections)
        features = None if np.any(np.isnan(markers)) else markers.ravel().copy()
        return PipelineResult(features, markers, target, detections)
