"""The YOLO detector: letterbox and NMS identities, the committed ONNX model on a rendered frame, and the
offline training smoke run (skipped, with the reason, without the train extra)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys

import numpy as np
import pytest

from harvestvs.perception.yolo import DEFAULT_MODEL, ModelError, YoloDetector, letterbox, nms


def test_letterbox_scales_pads_and_maps_back():
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[100:140, 200:260] = 255  # a white block
    x, s, (px, py) = letterbox(rgb, 320)
    assert x.shape == (1, 3, 320, 320) and x.dtype == np.float32
    assert s == 0.5 and (px, py) == (0.0, 40.0)
    ys, xs = np.nonzero(x[0, 0] > 0.99)
    assert (xs.min() - px) / s == 200 and (xs.max() + 1 - px) / s == 260
    assert (ys.min() - py) / s == 100 and (ys.max() + 1 - py) / s == 140
    assert x[0, 0, 0, 0] == pytest.approx(114 / 255)  # grey padding
    odd, s2, _ = letterbox(np.zeros((240, 424, 3), np.uint8), 320)  # non-integer ratio: nearest
    assert odd.shape == (1, 3, 320, 320) and s2 == pytest.approx(320 / 424)


def test_nms_keeps_the_best_of_overlapping_boxes():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 20, 30, 30], [0, 0, 10, 10.5]], float)
    scores = np.array([0.8, 0.9, 0.5, 0.3])
    assert nms(boxes, scores, 0.5) == [1, 2]


def test_a_missing_or_broken_model_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="no such ONNX model"):
        YoloDetector(tmp_path / "none.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        YoloDetector(bad)


def test_the_committed_model_is_there():
    assert DEFAULT_MODEL.is_file(), f"{DEFAULT_MODEL} is missing (it ships with the package)"
    assert YoloDetector().size == 320


def test_committed_model_detects_the_target_in_a_rendered_frame():
    from harvestvs.perception import FeaturePipeline
    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.holding import hold_arms
    from harvestvs.sim.rendered_sensor import RenderedFeatureSensor
    from harvestvs.sim.scene import build_orchard
    from harvestvs.sim.sensors import SensorConfig

    orchard = build_orchard(SceneConfig(apples_per_tree=3, seed=11))
    data = orchard.make_data()
    hold_arms(orchard, data, duration=0.2)
    sensor = RenderedFeatureSensor(
        orchard, 1, 0, SensorConfig(source="rendered", detector="yolo", features="markers"), np.random.default_rng(0)
    )
    try:
        assert all(
            isinstance(p, FeaturePipeline) and isinstance(p.detector, YoloDetector) for p in sensor.pipelines.values()
        )
        y, yf = sensor.capture(data)
        ty, tyf, _ = sensor.true_projection(data)
        for got, true, name in ((y, ty, "right_eih_cam"), (yf, tyf, "fixed_cam")):
            res = sensor.results[name]
            assert res.target is not None, name
            u, v = np.mean(true[0::3]), np.mean(true[1::3])
            x0, y0, x1, y1 = res.target.box
            assert x0 < u < x1 and y0 < v < y1, name  # the box holds the markers' centroid
            assert got is not None, name
            assert np.max(np.hypot(*(got - true).reshape(3, 3)[:, :2].T)) < 1.5
    finally:
        sensor.close()


@pytest.mark.slow
@pytest.mark.skipif(
    importlib.util.find_spec("ultralytics") is None, reason="the train extra (ultralytics, torch) is not installed"
)
def test_training_smoke_run_is_offline(tmp_path):
    # separate processes: torch must not share a process with an OpenGL (Mesa) context (it crashes)
    env = dict(os.environ, YOLO_OFFLINE="1")
    cmd = [sys.executable, "-m", "harvestvs.cli"]
    data, run = tmp_path / "data", tmp_path / "run"
    subprocess.run(
        [*cmd, "dataset", "--scenes", "2", "--seed", "5", "--out", str(data), "--quiet"], check=True, env=env
    )
    # ultralytics needs a validation folder: the training images do for a smoke run
    yaml = data / "dataset.yaml"
    yaml.write_text(yaml.read_text().replace("val: images/val", "val: images/train"))
    subprocess.run(
        [
            *cmd,
            "train-detector",
            "--data",
            str(data),
            "--out",
            str(run),
            "--epochs",
            "1",
            "--imgsz",
            "64",
            "--batch",
            "2",
        ],
        check=True,
        env=env,
        timeout=600,
    )
    onnx = run / "apple_yolov8n.onnx"
    assert onnx.is_file()
    assert YoloDetector(onnx).size == 64
