"""YOLO apple detector from an ONNX file, run with onnxruntime (no torch at inference).

The model is the project's own (``harvestvs train-detector``: ultralytics YOLOv8n trained from scratch
on rendered images, exported to ONNX; shipped as ``harvestvs/perception/models/apple_yolov8n.onnx``). Pre-processing is ultralytics'
letterbox: scale the frame by ``s = S / max(W, H)`` (area average for an integer ratio, nearest
otherwise), pad to ``S x S`` with grey 114, RGB in [0, 1], NCHW. The output ``(1, 4 + C, N)`` holds
``(cx, cy, w, h)`` [input px] and the class scores per anchor; boxes above ``conf`` are kept after
greedy non-maximum suppression at ``iou`` and mapped back: ``x = (x' - pad) / s``. Depth and the 3-D
centre come from the frame's depth inside the box's central ellipse, as for the classical detector.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvestvs.camera import Intrinsics
from harvestvs.perception.detection import Detection, box_iou, centre_from_surface
from harvestvs.perception.frames import RGBDFrame
from harvestvs.transforms import Array

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "apple_yolov8n.onnx"
"""The committed model (package data; ``HARVESTVS_YOLO_MODEL`` or ``model=`` points elsewhere)."""


class ModelError(ValueError):
    """The ONNX model is missing or not a detector this class can run."""


def letterbox(rgb: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[float, float]]:
    """``(image (1, 3, size, size) float32 in [0, 1], scale s, (pad_x, pad_y) [px])`` (module docstring)."""
    h, w = rgb.shape[:2]
    s = size / max(w, h)
    nw, nh = round(w * s), round(h * s)
    k = round(1 / s)
    if abs(1 / s - k) < 1e-9 and h % k == 0 and w % k == 0:
        acc = np.zeros((h // k, w // k, 3), np.uint16)
        for i in range(k):
            for j in range(k):
                acc += rgb[i::k, j::k]
        small = acc.astype(np.float32) * np.float32(1.0 / (k * k))
    else:
        ys = np.minimum(((np.arange(nh) + 0.5) / s).astype(int), h - 1)
        xs = np.minimum(((np.arange(nw) + 0.5) / s).astype(int), w - 1)
        small = rgb[ys][:, xs].astype(np.float32)
    out = np.full((1, 3, size, size), np.float32(114 / 255), np.float32)
    py, px = (size - nh) // 2, (size - nw) // 2
    out[0, :, py : py + nh, px : px + nw] = small.transpose(2, 0, 1) * np.float32(1 / 255)
    return out, s, (float(px), float(py))


def nms(boxes: Array, scores: Array, iou: float) -> list[int]:
    """Indices kept by greedy non-maximum suppression, best score first."""
    order = list(np.argsort(-scores))
    keep: list[int] = []
    while order:
        i = order.pop(0)
        keep.append(int(i))
        if order:
            ious = box_iou(boxes[i][None], boxes[order])[0]
            order = [j for j, o in zip(order, ious, strict=True) if o < iou]
    return keep


class YoloDetector:
    """:class:`~harvestvs.perception.detection.Detector` running an ultralytics YOLO ONNX export."""

    def __init__(
        self,
        model: str | Path | None = None,
        intrinsics: Intrinsics | None = None,
        conf: float = 0.25,
        iou: float = 0.5,
        apple_radius_m: float = 0.037,
        threads: int = 1,
    ) -> None:
        import os

        try:
            import onnxruntime as ort
        except ImportError as err:  # pragma: no cover - a core dependency
            raise ModelError("the YOLO detector needs onnxruntime: pip install onnxruntime") from err
        path = Path(model or os.environ.get("HARVESTVS_YOLO_MODEL") or DEFAULT_MODEL)
        if not path.is_file():
            raise ModelError(f"{path}: no such ONNX model (train one with `harvestvs train-detector`)")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as err:
            raise ModelError(f"{path}: not a loadable ONNX model ({err})") from err
        inp = self.session.get_inputs()[0]
        shape = inp.shape
        if len(shape) != 4 or not isinstance(shape[2], int) or shape[2] != shape[3]:
            raise ModelError(f"{path}: expected a square fixed-size NCHW input, got {shape}")
        self.size = int(shape[2])
        self.input = inp.name
        self.path = path
        self.intrinsics, self.conf, self.iou, self.apple_radius_m = intrinsics, conf, iou, apple_radius_m

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        x, s, (px, py) = letterbox(frame.rgb, self.size)
        pred = self.session.run(None, {self.input: x})[0][0]  # (4 + C, N)
        scores = pred[4:].max(axis=0)
        sel = scores >= self.conf
        if not np.any(sel):
            return []
        cx, cy, bw, bh = pred[:4, sel]
        boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
        boxes = (boxes - [px, py, px, py]) / s
        w, h = frame.size
        boxes = np.clip(boxes, 0, [w, h, w, h])
        sc = scores[sel]
        return [self._detection(frame, boxes[i], float(sc[i])) for i in nms(boxes, sc, self.iou)]

    def _detection(self, frame: RGBDFrame, box: Array, score: float) -> Detection:
        x0, y0, x1, y1 = (float(v) for v in box)
        u, v = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        radius_px = 0.5 * max(x1 - x0, y1 - y0)
        z_surface = _central_depth(frame.depth, x0, y0, x1, y1)
        K = self.intrinsics
        if not np.isfinite(z_surface):
            return Detection((x0, y0, x1, y1), score, (u, v), float("nan"), radius_px)
        radius_m = self.apple_radius_m if K is None else radius_px * z_surface / (0.5 * (K.fu + K.fv))
        z = centre_from_surface(z_surface, radius_m)
        centre = None if K is None else np.array([(u - K.u0) * z / K.fu, (v - K.v0) * z / K.fv, z])
        return Detection((x0, y0, x1, y1), score, (u, v), float(z), radius_px, centre)


def _central_depth(depth: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> float:
    """Median valid depth [m] inside the ellipse inscribed in the box, shrunk to 70 % (off the apple's rim)."""
    i0, i1 = max(int(y0), 0), min(int(np.ceil(y1)), depth.shape[0])
    j0, j1 = max(int(x0), 0), min(int(np.ceil(x1)), depth.shape[1])
    if i1 <= i0 or j1 <= j0:
        return float("nan")
    vv, uu = np.mgrid[i0:i1, j0:j1] + 0.5
    a, b = 0.35 * max(x1 - x0, 1.0), 0.35 * max(y1 - y0, 1.0)
    inside = ((uu - 0.5 * (x0 + x1)) / a) ** 2 + ((vv - 0.5 * (y0 + y1)) / b) ** 2 <= 1.0
    z = depth[i0:i1, j0:j1][inside]
    z = z[z > 0]
    return float(np.median(z)) if z.size else float("nan")
