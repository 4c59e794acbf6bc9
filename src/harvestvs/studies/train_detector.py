"""Train the YOLO apple detector from scratch on a rendered dataset, or a lab's own labelled photos, and export it
to ONNX (offline).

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


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


class DatasetError(ValueError):
    """A dataset folder that is not in the YOLO layout, or a label line that is not an apple box."""


def _check_labels(labels: Path, images: Path) -> tuple[int, int]:
    """Every ``labels/*.txt`` line is ``0 cx cy w h`` (the one class, apple), normalized to [0, 1], and names an
    image; returns (images, boxes)."""
    stems = {p.stem for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
    if not stems:
        raise DatasetError(f"{images}: no images ({', '.join(IMAGE_SUFFIXES)})")
    boxes = 0
    for txt in sorted(labels.glob("*.txt")) if labels.is_dir() else []:
        if txt.stem not in stems:
            raise DatasetError(f"{txt}: a label without an image {txt.stem}.* in {images}")
        for n, line in enumerate(txt.read_text().splitlines(), start=1):
            parts = line.split()
            if not parts:
                continue
            try:
                cls, *vals = int(parts[0]), *(float(v) for v in parts[1:])
            except ValueError:
                raise DatasetError(f"{txt}:{n}: not numbers: {line!r}") from None
            if len(vals) != 4:
                raise DatasetError(f"{txt}:{n}: a box is 'class cx cy w h' (5 numbers), got {len(parts)}: {line!r}")
            if cls != 0:
                raise DatasetError(f"{txt}:{n}: class {cls}; the detector has one class, 0 (apple)")
            if not all(0.0 <= v <= 1.0 for v in vals) or vals[2] <= 0 or vals[3] <= 0:
                raise DatasetError(f"{txt}:{n}: box values must be normalized to [0, 1] with w, h > 0: {line!r}")
            boxes += 1
    return len(stems), boxes


def prepare_dataset(data: Path, out: Path) -> Path:
    """The ``dataset.yaml`` to train on: ``data/dataset.yaml`` when the folder has one (``harvestvs dataset``), else
    one written to ``out`` for a lab's own labelled photos in the YOLO layout::

        data/images/train/*.jpg   data/labels/train/*.txt   (one line per apple: 0 cx cy w h, normalized)
        data/images/val/*.jpg     data/labels/val/*.txt     (optional: without it, training validates on train)

    An image without a label file has no apples (a background image). Every label is checked first
    (:class:`DatasetError` names the file and line)."""
    data = Path(data)
    yaml = data / "dataset.yaml"
    if yaml.is_file():
        return yaml
    if not data.is_dir():
        raise FileNotFoundError(f"{data}: no such folder (make one with `harvestvs dataset --out {data}`)")
    parts = {}
    for part in ("train", "val"):
        images = data / "images" / part
        if images.is_dir():
            parts[part] = _check_labels(data / "labels" / part, images)
    if "train" not in parts:
        raise DatasetError(
            f"{data}: neither a dataset.yaml nor the YOLO layout (images/train/ and labels/train/; see "
            "`harvestvs train-detector --help`)"
        )
    if parts["train"][1] == 0:
        raise DatasetError(f"{data / 'labels' / 'train'}: no apple boxes to learn from")
    val = "images/val" if "val" in parts else "images/train"
    out.mkdir(parents=True, exist_ok=True)
    target = out / "dataset.yaml"
    target.write_text(f"path: {data.resolve()}\ntrain: images/train\nval: {val}\nnames:\n  0: apple\n")
    return target


def train_detector(
    data: Path, out: Path, epochs: int = 60, imgsz: int = 320, batch: int = 16, seed: int = 0, workers: int = 2
) -> Path:
    """Train YOLOv8n from scratch on ``data`` (a ``harvestvs dataset`` folder, or a lab's labelled photos in the YOLO
    layout: :func:`prepare_dataset`); returns the exported ONNX path ``out/apple_yolov8n.onnx``."""
    out = Path(out).resolve()
    yaml = prepare_dataset(Path(data), out)
    YOLO = _ultralytics().YOLO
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
