"""Detectors by name (``sensor.detector``, ``eval-detector --detector``)."""

from __future__ import annotations

from typing import Literal

from harvestvs.camera import Intrinsics
from harvestvs.perception.classical import ClassicalDetector
from harvestvs.perception.detection import Detector

DetectorName = Literal["classical", "yolo"]
DETECTORS: tuple[str, ...] = ("classical", "yolo")


def make_detector(name: str, intrinsics: Intrinsics | None = None) -> Detector:
    """The named detector; ``intrinsics`` (the camera's nominal ones) give its detections a 3-D centre."""
    if name == "classical":
        return ClassicalDetector(intrinsics)
    if name == "yolo":
        from harvestvs.perception.yolo import YoloDetector

        return YoloDetector(intrinsics=intrinsics)
    raise ValueError(f"unknown detector {name!r}; available: {', '.join(DETECTORS)}")
