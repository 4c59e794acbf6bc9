"""Benchmark rows for perception: detector frames/s at 640x480 (one core), the rendered sensor's stages,
and the closed loop on rendered images (real-time factor at 640x480 and 424x240)."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Iterator

import numpy as np

from run import median_time  # type: ignore[import-not-found]


def rows(quick: bool) -> Iterator[tuple[str, float, str, str]]:
    from harvestvs.camera import Intrinsics
    from harvestvs.perception import ClassicalDetector
    from harvestvs.sim.config import SceneConfig
    from harvestvs.sim.holding import hold_arms
    from harvestvs.sim.render import SensorRenderer
    from harvestvs.sim.scene import build_orchard
    from harvestvs.sim.stereo import stereo_frame
    from harvestvs.trials.closed_loop import RunConfig, run_closed_loop

    orchard = build_orchard(SceneConfig())
    data = orchard.make_data()
    hold_arms(orchard, data, duration=0.2)
    rng = np.random.default_rng(0)
    n = 10 if quick else 40
    for cam in ("right_eih_cam", "fixed_cam"):
        with SensorRenderer(orchard.model, cam) as r:
            r.render(data)
            t = median_time(lambda r=r: r.render(data), n // 4, 3)
            yield (
                f"sensor render RGB+depth one pass, {cam} 640x480",
                1 / t,
                "frames/s",
                os.environ.get("MUJOCO_GL", "?"),
            )
            frame = r.render(data)
        t = median_time(lambda f=frame: stereo_frame(f, 4.18, 0.01, 2.0, rng), n)
        yield (f"stereo corruption (depth noise, holes, colour noise), {cam}", 1e3 * t, "ms/frame", "")
        noisy = stereo_frame(frame, 4.18, 0.01, 2.0, rng)
        det = ClassicalDetector()
        det.detect(noisy)
        t = median_time(lambda f=noisy, d=det: d.detect(f), n)
        yield (f"classical detector, {cam} 640x480", 1 / t, "frames/s", "one core; target >= 100")
        try:
            from harvestvs.perception.yolo import YoloDetector

            yolo = YoloDetector()
        except ValueError as err:
            yield ("YOLO detector (ONNX)", float("nan"), "frames/s", str(err)[:60])
        else:
            yolo.detect(noisy)
            t = median_time(lambda f=noisy, y=yolo: y.detect(f), n)
            yield (
                f"YOLO detector (ONNX, {yolo.size}x{yolo.size} input), {cam}",
                1 / t,
                "frames/s",
                "one thread; target >= 30",
            )
    duration = 2.0 if quick else 5.0
    for w, h in ((640, 480), (424, 240)):
        scene = dataclasses.replace(
            SceneConfig(apples_per_tree=2),
            eih_intrinsics=Intrinsics.d435i(w, h),
            fixed_intrinsics=Intrinsics.d435i(w, h),
        )
        cfg = RunConfig(duration=duration, steady_from=1.0, scene=scene)
        cfg = dataclasses.replace(
            cfg, sensor=dataclasses.replace(cfg.sensor, source="rendered", preset="realsense_d435")
        )
        t0 = time.perf_counter()
        run_closed_loop(cfg)
        wall = time.perf_counter() - t0
        yield (
            f"closed loop on rendered images, both cameras {w}x{h} at 30 Hz",
            duration / wall,
            "x realtime",
            f"{duration:g} s sim incl. build",
        )
