"""Train the YOLO apple detector from scratch on a rendered dataset and export it to ONNX (offline).

Needs the ``train`` extra (ultralytics, torch; ``pip install -e .[train]``); inference does not
(:class:`harvestvs.perception.yolo.YoloDetector` runs the ONNX file with onnxruntime).
Kept offline: ``YOLO_OFFLINE=1``, the architecture from ultralytics' bundled ``yolov8n.yaml`` (no
``*.pt`` name, so no weights are fetched), ``pretrained=False``, ``plots=False`` (no font download),
``amp=False`` (its check fetches a model), ONNX export with ``simplify=False`` (no onnxslim install).
Run it in a process that has not rendered: torch crashes (segfault) in a process holding a Mesa OpenGL
context (seen with torch 2.14.1 and Mesa's EGL/OSMesa); the ``train-detector`` command never renders.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

OFFLINE_ENV = {"YOLO_OFFLINE": "1", "ULTRALYTICS_OFFLINE": "1", "HF_HUB_OFFLINE": "1"}


class TrainingUnavailable(ImportError):
    """The ``train`` extra is not installed."""


def _ultralytics() -> Any:
    os.environ.update(OFFLINE_ENV)
    try:
        import ultralytics
    except ImportError as err:
        raise TrainingUnavailable(
            "training needs the train extra (ultralytics + torch, several GB): pip install -e '.[train]'"
        ) from err
    ultralytics.settings.update({"sync": False})  # no analytics calls home
    return ultralytics


def train_detector(
    data: Path, out: Path, epochs: int = 60, imgsz: int = 320, batch: int = 16, seed: int = 0, workers: int = 2
) -> Path:
    """Train YOLOv8n from scratch on ``data/dataset.yaml``; returns the exported ONNX path ``out/apple_yolov8n.onnx``."""
    yaml = Path(data) / "dataset.yaml"
    if not yaml.is_file():
        raise FileNotFoundError(f"{yaml}: no dataset (make one with `harvestvs dataset --out {data}`)")
    YOLO = _ultralytics().YOLO
    out = Path(out).resolve()
    model = YOLO("yolov8n.yaml")
    model.train(
        data=str(yaml.resolve()), epochs=epochs, imgsz=imgsz, batch=batch, device="cpu", workers=workers,
        seed=seed, deterministic=True, pretrained=False, amp=False, plots=False, project=str(out), name="train",
        exist_ok=True, verbose=False, patience=max(epochs, 10), fliplr=0.5, mosaic=1.0, close_mosaic=5,
    )  # fmt: skip
    best = out / "train" / "weights" / "best.pt"
    onnx = Path(YOLO(str(best)).export(format="onnx", imgsz=imgsz, simplify=False, dynamic=False, opset=17))
    target = out / "apple_yolov8n.onnx"
    shutil.copyfile(onnx, target)
    return target
