"""The rendered feature source against the projection it replaces: one-pass depth, marker accuracy on
rendered frames (a seed the detector was never tuned on), lost markers, and a short closed loop."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from harvestvs.camera import CameraSpec
from harvestvs.config import from_dict
from harvestvs.sim.config import SceneConfig
from harvestvs.sim.holding import hold_arms
from harvestvs.sim.render import Renderer, SensorRenderer
from harvestvs.sim.rendered_sensor import RenderedFeatureSensor, make_sensor
from harvestvs.sim.scene import build_orchard
from harvestvs.sim.sensors import APPLE_PIXEL_SIGMA, FeatureSensor, SensorConfig
from harvestvs.trials.closed_loop import RunConfig, run_closed_loop
from harvestvs.validation import FieldError

MARKERS = SensorConfig(source="rendered", features="markers")
"""The marker pipeline's tests: the rendered source with the painted markers (the rendered default is the apple's
features, tests/test_apple_features.py)."""


@pytest.fixture(scope="module")
def scene():
    orchard = build_orchard(SceneConfig(apples_per_tree=2, seed=7))
    data = orchard.make_data()
    hold_arms(orchard, data, duration=0.2)
    return orchard, data


def test_one_pass_depth_matches_the_depth_pass(scene):
    orchard, data = scene
    with Renderer(orchard.model) as full, SensorRenderer(orchard.model, "right_eih_cam") as fast:
        a, b = full.render(data, "right_eih_cam"), fast.render(data)
    near = a.depth < 2.0
    assert b.rgb.shape == a.rgb.shape and b.depth.shape == a.depth.shape
    # away from edges (where multisampling mixes depths, as a real camera's flying pixels) they agree
    assert np.median(np.abs(a.depth - b.depth)[near]) < 1e-3
    assert np.mean(np.abs(a.depth - b.depth)[near] < 5e-3) > 0.95


def _errors(sensor: RenderedFeatureSensor, data: mujoco.MjData) -> list[np.ndarray]:
    y, yf = sensor.capture(data)
    ty, tyf, _ = sensor.true_projection(data)
    out = []
    for got, true in ((y, ty), (yf, tyf)):
        assert got is not None, "a camera lost the target's markers"
        d = (got - true).reshape(3, 3)
        out.append(np.c_[np.hypot(d[:, 0], d[:, 1]), d[:, 2]])
    return out


def test_rendered_markers_match_the_projection(scene):
    orchard, data = scene
    sensor = RenderedFeatureSensor(orchard, 1, 0, MARKERS, np.random.default_rng(0))
    try:
        errs = []
        mocap = orchard.model.body(orchard.apples[0].anchor).mocapid[0]
        p0 = data.mocap_pos[mocap].copy()
        for k in range(12):  # the twig sweeps 4 cm in 0.4 s, one frame every 1/30 s
            data.mocap_pos[mocap] = p0 + 0.04 * np.sin(np.pi * k / 11) * np.array([1.0, 0.0, 0.5])
            hold_arms(orchard, data, duration=1 / 30)
            errs += _errors(sensor, data)
        e = np.vstack(errs)
        assert np.median(e[:, 0]) < 0.5  # px (acceptance: <= 1.5 px median)
        assert np.max(e[:, 0]) < 1.5
        assert np.median(np.abs(e[:, 1])) < 1.0  # mm
    finally:
        data.mocap_pos[mocap] = p0
        sensor.close()


def test_a_hidden_marker_loses_that_cameras_features(scene):
    orchard, data = scene
    m = orchard.model
    geom = m.geom(f"{orchard.apples[0].features[1]}_marker").id
    rgba = m.geom_rgba[geom].copy()
    sensor = RenderedFeatureSensor(orchard, 1, 0, MARKERS, np.random.default_rng(0))
    try:
        y, yf = sensor.capture(data)
        assert y is not None and yf is not None
        m.geom_rgba[geom, 3] = 0.0  # the cyan marker fell off
        y, yf = sensor.capture(data)
        assert y is None and yf is None
        assert sensor.results["right_eih_cam"].lost == (False, True, False)
        assert sensor.results["right_eih_cam"].target is not None  # the apple is still tracked
        # what was seen is measured with the lost marker as a NaN row, and a frame carries it as partial
        for got, true in zip(sensor.measure(data), sensor.true_projection(data)[:2], strict=True):
            rows, true_rows = got.reshape(3, 3), true.reshape(3, 3)
            assert np.isnan(rows[1]).all() and np.isfinite(rows[[0, 2]]).all()
            assert np.abs(rows[[0, 2], :2] - true_rows[[0, 2], :2]).max() < 2.0
        t, frame = 0.0, None
        while frame is None:
            frame = sensor.update(data, t)
            t += 1e-3
        assert frame.y is None and frame.y_f is None
        assert frame.y_partial is not None and np.isnan(frame.y_partial[3:6]).all()
        assert frame.y_f_partial is not None and np.isfinite(frame.y_f_partial[[0, 1, 2, 6, 7, 8]]).all()
    finally:
        m.geom_rgba[geom] = rgba
        sensor.close()


def test_make_sensor_picks_the_source(scene):
    orchard, _ = scene
    s = make_sensor(orchard, 1, 0, SensorConfig(), np.random.default_rng(0))
    assert type(s) is FeatureSensor
    assert np.isnan(s.boxes()).all()  # no detector behind projected features
    r = make_sensor(orchard, 1, 0, MARKERS, np.random.default_rng(0))
    assert isinstance(r, RenderedFeatureSensor)
    r.close()
    r.close()  # idempotent


def test_rendered_source_rejects_pixel_noise_and_unknown_detectors():
    with pytest.raises(FieldError, match=r"pixel_noise.*rendered"):
        SensorConfig(source="rendered", pixel_noise=0.3)
    with pytest.raises(FieldError, match=r"image_noise.*rendered source only"):
        SensorConfig(image_noise=2.0)
    with pytest.raises(FieldError, match="detector"):
        SensorConfig(source="rendered", detector="sift")  # type: ignore[arg-type]
    rs = SensorConfig(source="rendered", preset="realsense_d435", features="markers").camera
    assert (rs.pixel_sigma, rs.depth_coeff) == (0.2, pytest.approx(4.18, abs=0.01))
    assert rs.latency_s == pytest.approx(1 / 30) and rs.rate_hz == 30.0  # the preset's frame of latency
    floor = SensorConfig(source="rendered", rate_hz=15.0, features="markers").camera
    assert (floor.pixel_sigma, floor.depth_coeff, floor.rate_hz) == (0.2, 1.0, 15.0)  # the perception floor
    # the apple's own features (the rendered default) move in whole pixels: the estimator is told their noise
    apple = SensorConfig(source="rendered", preset="realsense_d435").camera
    assert (apple.pixel_sigma, apple.depth_coeff) == (APPLE_PIXEL_SIGMA, rs.depth_coeff) and APPLE_PIXEL_SIGMA > 0.2
    assert SensorConfig(source="rendered", pixel_noise=None, features="apple").camera.pixel_sigma == APPLE_PIXEL_SIGMA
    assert SensorConfig().camera == CameraSpec(30.0, 0.0, 0.0, 0.0)


@pytest.mark.slow
def test_closed_loop_on_rendered_images_tracks():
    cfg = from_dict(
        RunConfig,
        {"duration": 3.0, "steady_from": 1.5, "sensor": {"source": "rendered", "preset": "realsense_d435"}},
    )
    res = run_closed_loop(cfg)
    assert res.metrics["stable"]
    assert res.metrics["steady_rms_px"] < 8.0
    assert np.mean(res.series["features_ok"]) > 0.95
    boxes = res.series["target_box"]
    assert boxes.shape[1] == 8 and np.mean(np.isfinite(boxes[:, 0])) > 0.95  # the target was detected
    assert np.all(boxes[:, 2] > boxes[:, 0], where=np.isfinite(boxes[:, 0]))


def test_a_sensor_nobody_reads_the_fixed_camera_of_renders_only_the_eye_in_hand(scene):
    orchard, data = scene
    both = make_sensor(orchard, 1, 0, MARKERS, np.random.default_rng(0))
    eih = make_sensor(orchard, 1, 0, MARKERS, np.random.default_rng(0), fixed=False)
    try:
        assert isinstance(eih, RenderedFeatureSensor) and set(eih.renderers) == {eih.eih_name}
        y, y_f = eih.measure(data)
        y2, y_f2 = both.measure(data)
        assert y_f is None and y_f2 is not None  # the fixed camera's features come only from a sensor that renders it
        np.testing.assert_allclose(y, y2, atol=1.0)  # the same eye-in-hand features (each its own noise draw)
        assert np.isnan(eih.boxes()[4:]).all()  # no fixed-camera box
    finally:
        both.close()
        eih.close()
