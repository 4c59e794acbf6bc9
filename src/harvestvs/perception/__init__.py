"""Perception: RGB-D frames in, apple detections and the target's three marker features out.

Never imports the simulator: the digital twin renders :class:`RGBDFrame` s, and a real camera
(pyrealsense2) can fill the same type. Pipeline per camera: detector -> target tracker -> marker
extraction -> ``(u, v, d)`` features (:class:`FeaturePipeline`).
"""

from harvestvs.perception.classical import ClassicalDetector
from harvestvs.perception.detection import Detection, Detector
from harvestvs.perception.frames import RGBDFrame
from harvestvs.perception.markers import MARKERS, MarkerExtractor, MarkerSpec
from harvestvs.perception.pipeline import FeaturePipeline, PipelineResult
from harvestvs.perception.registry import DETECTORS, make_detector
from harvestvs.perception.tracking import TargetTracker

__all__ = [
    "DETECTORS",
    "MARKERS",
    "ClassicalDetector",
    "Detection",
    "Detector",
    "FeaturePipeline",
    "MarkerExtractor",
    "MarkerSpec",
    "PipelineResult",
    "RGBDFrame",
    "TargetTracker",
    "make_detector",
]
