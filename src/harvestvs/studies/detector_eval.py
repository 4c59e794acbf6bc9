"""Detector studies: export a labelled dataset (YOLO layout) and evaluate a detector on the held-out split.

``export_dataset`` writes ``DIR/images/{part}/*.png``, ``DIR/labels/{part}/*.txt`` (YOLO: class
cx cy w h, normalized), ``DIR/depth/{part}/*.npz`` (z-depth, uint16 mm) and ``DIR/truth/{part}/*.json``
(boxes, centres, occlusion, ignore flags), plus ``DIR/dataset.yaml`` for ultralytics. ``part`` is the
split, except that every tenth training scene goes to ``val`` (training's validation, same
distribution; the held-out ``test`` split is never seen in training).
``evaluate_detector`` renders the held-out scenes, runs the detector, and writes ``DIR/metrics.json`` (overall,
per distance band and occlusion level), ``DIR/pr_curve.png`` and ``DIR/examples.png``.
All data here is synthetic (rendered); see docs/perception.md for what changes on real images.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from harvestvs.camera import Intrinsics
from harvestvs.io import atomic_write_bytes, write_png
from harvestvs.perception.detection import Detector
from harvestvs.perception.evaluate import ImageResult, by_band, by_occlusion, evaluate
from harvestvs.perception.registry import make_detector
from harvestvs.sim.dataset import Sample, Split, samples


def _json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, allow_nan=True) + "\n").encode())


def export_dataset(
    out: Path,
    split: Split,
    n_scenes: int,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
    orchard_look: bool = False,
) -> int:
    """Write ``3 * n_scenes`` labelled views of ``split`` under ``out`` (module docstring); returns the count.
    ``orchard_look``: training views look like a real row too (``sim.dataset.orchard_look``)."""
    n = 0
    for k, s in enumerate(samples(split, n_scenes, seed, orchard_look_train=orchard_look)):
        name = f"{s.scene_seed:07d}_{s.frame.camera}"
        part = "val" if split == "train" and (k // 3) % 10 == 9 else split
        w, h = s.frame.size
        write_png(out / "images" / part / f"{name}.png", s.frame.rgb)
        lines = [
            f"0 {(g.box[0] + g.box[2]) / 2 / w:.6f} {(g.box[1] + g.box[3]) / 2 / h:.6f} "
            f"{(g.box[2] - g.box[0]) / w:.6f} {(g.box[3] - g.box[1]) / h:.6f}"
            for g in s.truths
            if not g.ignore
        ]
        atomic_write_bytes(out / "labels" / part / f"{name}.txt", ("\n".join(lines) + "\n" if lines else "").encode())
        path = out / "depth" / part / f"{name}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, depth_mm=np.clip(np.round(s.frame.depth * 1000), 0, 65535).astype(np.uint16))
        _json(
            out / "truth" / part / f"{name}.json",
            {
                "camera": s.frame.camera,
                "scene_seed": s.scene_seed,
                "intrinsics": asdict(s.intrinsics),
                "apples": [
                    {"box": list(g.box), "centre_m": g.centre.tolist(), "occlusion": g.occlusion, "ignore": g.ignore}
                    for g in s.truths
                ],
            },
        )
        n += 1
        if progress is not None:
            progress(k + 1)
    yaml = f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnames:\n  0: apple\n"
    atomic_write_bytes(out / "dataset.yaml", yaml.encode())
    return n


def _metrics_dict(m: Any) -> dict[str, Any]:
    d = asdict(m)
    d.pop("pr_curve")
    return d


def evaluate_detector(
    detector: str,
    out: Path,
    n_scenes: int,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
    split: Split = "test",
) -> dict[str, Any]:
    """Evaluate ``detector`` on ``3 * n_scenes`` held-out views of ``split`` (``test``, or ``orchard``: the same
    scenes with a real row's look); writes ``out/metrics.json`` and figures."""
    if split not in ("test", "orchard"):
        raise ValueError(f"evaluate on a held-out split (test or orchard), not {split!r}")
    images: list[ImageResult] = []
    examples: list[tuple[Sample, list[Any]]] = []
    seconds = 0.0
    detectors: dict[Intrinsics, Detector] = {}
    for k, s in enumerate(samples(split, n_scenes, seed)):
        det = detectors.get(s.intrinsics) or detectors.setdefault(s.intrinsics, make_detector(detector, s.intrinsics))
        t0 = time.perf_counter()
        found = det.detect(s.frame)
        seconds += time.perf_counter() - t0
        images.append(ImageResult(found, s.truths, s.frame.camera))
        if len(examples) < 6 and k % 3 != 1:
            examples.append((s, found))
        if progress is not None:
            progress(k + 1)
    overall = evaluate(images)
    w, h = examples[0][0].frame.size if examples else (0, 0)
    result = {
        "detector": detector,
        "data": "synthetic: rendered held-out scenes (seeds, light, exposure and branch density never used in training)"
        + (
            "; bicolour and green skins, wet highlights, blurred background, backlight and shade (sim.dataset.orchard_look)"
            if split == "orchard"
            else ""
        ),
        "split": split,
        "seed": seed,
        **_metrics_dict(overall),
        "fps": len(images) / seconds if seconds > 0 else float("nan"),
        "image_size": [w, h],
        "by_distance": {k: _metrics_dict(v) for k, v in by_band(images).items()},
        "by_occlusion": {k: _metrics_dict(v) for k, v in by_occlusion(images).items()},
        "paper_yolov5": {"map50": 0.91, "recall": 0.88, "accuracy": 0.913, "iou_mean": 0.873, "fps_jetson_tx2": 23},
    }
    out.mkdir(parents=True, exist_ok=True)
    _json(out / "metrics.json", result)
    _figures(out, overall.pr_curve, examples, detector)
    return result


def _figures(out: Path, curve: dict[str, list[float]], examples: list[tuple[Sample, list[Any]]], name: str) -> None:
    from harvestvs.trials.plots import pr_curve

    pr_curve(curve, out / "pr_curve.png", f"{name} detector, held-out set, IoU 0.5")
    if not examples:
        return
    from harvestvs.trials.video import draw_box

    tiles = []
    for s, found in examples:
        img = s.frame.rgb.copy()
        for g in s.truths:
            draw_box(img, g.box, (255, 255, 255) if not g.ignore else (128, 128, 128))
        for d in found:
            draw_box(img, d.box, (0, 230, 255), inset=2)
        tiles.append(img)
    rows = [np.hstack(tiles[i : i + 3]) for i in range(0, len(tiles) - 2, 3)] or [np.hstack(tiles)]
    write_png(out / "examples.png", np.vstack(rows)[::2, ::2])
