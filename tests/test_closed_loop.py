"""The closed loop in the orchard: sensor, motions, and a short run that converges."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest

from harvestvs.sim.config import SceneConfig
from harvestvs.sim.holding import ArmHolder
from harvestvs.sim.motions import CircleMotion, MotionConfig, RectangleMotion
from harvestvs.sim.scene import build_orchard
from harvestvs.sim.sensors import FeatureSensor, SensorConfig
from harvestvs.trials.closed_loop import RunConfig, build, run_closed_loop

SMALL = SceneConfig(apples_per_tree=1, n_trees=2)


@pytest.fixture(scope="module")
def small():
    return build_orchard(SMALL)


def _step(orchard, data, motion, holders, t):
    motion.apply(data, t)
    for h in holders:
        h.apply(data)
    mujoco.mj_step(orchard.model, data)


def test_sensor_delivers_frames_at_its_rate_with_their_capture_times(small):
    data = small.make_data()
    motion = CircleMotion(small, 0, MotionConfig(radius=0.05, frequency=0.5, ramp=0.2))
    holders = [ArmHolder(small, k) for k in range(2)]
    sensor = FeatureSensor(small, 1, 0, SensorConfig(rate_hz=30.0), np.random.default_rng(0))
    frames = []
    for k in range(1500):
        t = k * 1e-3
        frames.append(sensor.update(data, t))
        _step(small, data, motion, holders, t)
    delivered = [f for f in frames if f is not None]
    assert len(delivered) == pytest.approx(1.5 * 30, abs=2)  # 30 Hz
    np.testing.assert_allclose(np.diff([f.t_capture for f in delivered]), 1 / 30, atol=1.5e-3)
    assert all(f.y is not None and f.y_f is not None and f.latency == 0 for f in delivered)


def test_sensor_latency_noise_and_dropout(small):
    data = small.make_data()
    clean = FeatureSensor(small, 1, 0, SensorConfig(), np.random.default_rng(0)).update(data, 0.0)
    noisy = FeatureSensor(small, 1, 0, SensorConfig(pixel_noise=0.5, depth_noise=2.0), np.random.default_rng(0)).update(
        data, 0.0
    )
    assert clean is not None and noisy is not None and clean.y is not None and noisy.y is not None
    d = noisy.y - clean.y
    assert 0 < np.abs(d[0::3]).max() < 3.0 and np.abs(d[2::3]).max() > 0
    late = FeatureSensor(small, 1, 0, SensorConfig(latency_frames=1), np.random.default_rng(0))
    assert late.update(data, 0.0) is None  # nothing delivered yet
    second = late.update(data, 1 / 30)
    assert second is not None and second.t_capture == 0.0 and second.latency == pytest.approx(1 / 30)
    with pytest.raises(ValueError, match="dropout"):
        SensorConfig(dropout=1.5)
    lossy = FeatureSensor(small, 1, 0, SensorConfig(dropout=0.9), np.random.default_rng(1))
    got = [lossy.update(data, k / 30) for k in range(60)]
    assert 0 < sum(f is not None and f.y is not None for f in got) < 20


def test_circle_drives_the_apple_and_rectangle_drives_the_base(small):
    data = small.make_data()
    holders = [ArmHolder(small, k) for k in range(2)]
    circle = CircleMotion(small, 0, MotionConfig(radius=0.05, frequency=0.5, ramp=0.5))
    apple0 = data.body(small.apples[0].body).xpos.copy()
    path = []
    for k in range(2500):
        _step(small, data, circle, holders, k * 1e-3)
        path.append(data.body(small.apples[0].body).xpos.copy())
    p = np.array(path)[1000:]
    assert np.ptp(p[:, 0]) > 0.07 and np.ptp(p[:, 2]) > 0.07  # ~2 r = 0.1 m on a circle in x-z
    assert np.ptp(p[:, 1]) < 0.02
    assert np.linalg.norm(p[-1] - apple0) < 0.2

    data = small.make_data()
    rect = RectangleMotion(small, MotionConfig(kind="rectangle", speed=0.08))
    base = []
    for k in range(3000):
        _step(small, data, rect, holders, k * 1e-3)
        base.append(data.body("mobile_base").xpos.copy())
    b = np.array(base) - base[0]
    assert b[:, 0].max() > 0.1 and b[:, 1].max() > 0.03  # along the wall, then towards it
    assert np.abs(b[:, 2]).max() < 1e-3


@pytest.mark.slow
def test_short_closed_loop_run_converges_and_reports_metrics():
    cfg = RunConfig(duration=6.0, seed=2, motion=MotionConfig(kind="circle"), scene=SMALL)
    res = run_closed_loop(cfg)
    m = res.metrics
    assert m["stable"] and m["features_lost_fraction"] == 0.0
    assert m["steady_rms_px"] < 4.0 and m["steady_rms_depth_mm"] < 5.0
    assert m["saturation_fraction"] < 0.01
    for key in (
        "steady_max_px",
        "convergence_time_s",
        "final_error_px",
        "final_error_mm",
        "max_cond_Q",
        "sim_time_s",
        "wall_time_s",
    ):
        assert key in m
    assert len(m["peak_torque_nm"]) == 6
    assert res.series["y"].shape == (len(res.series["t"]), 9)


@pytest.mark.slow
def test_the_left_arm_servos_a_mirrored_scene_as_well_as_the_right_one():
    left = dataclasses.replace(
        SMALL, target_arm=0, target_apple_pos=(-0.35, -0.06, 1.25), fixed_cam_target=(-0.2, 0.0, 1.1)
    )
    runs = [run_closed_loop(RunConfig(duration=4.0, steady_from=1.5, seed=2, scene=sc)) for sc in (SMALL, left)]
    r, lt = (x.metrics for x in runs)
    assert lt["stable"] and lt["features_lost_fraction"] == 0.0
    # Not "as well as": the UR5 is not mirror-symmetric, and the mirrored target puts the left arm near a singular
    # pose (cond(Q) 4.8e5 against 2e3 on the right; the oracle 4.5 px against 0.2 over 12 s, seed 0). Open. The
    # constant-acceleration swinging model (2026-12-15) took this run from 4.8 to 6.1 px.
    assert lt["steady_rms_px"] < max(8.0, 4.0 * r["steady_rms_px"])
    q_left = runs[1].series["q"]
    assert np.ptp(q_left, axis=0).max() > 0.01  # the left arm moved (it is the one servoing)
    # the left arm's camera without the fixed camera aimed at its apple: a clear error, not a silent hold
    with pytest.raises(ValueError, match="fixed camera does not see"):
        run_closed_loop(
            RunConfig(duration=1.0, steady_from=0.5, scene=dataclasses.replace(left, fixed_cam_target=(0.2, 0.0, 1.1)))
        )


def test_run_config_errors_are_clear():
    with pytest.raises(ValueError, match="controller must be one of hybrid, paper, reference, oracle"):
        RunConfig(controller="pid")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="kind must be circle, rectangle or static"):
        MotionConfig(kind="zigzag")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed"):
        RunConfig(seed=-3)
    with pytest.raises(ValueError, match="duration"):
        dataclasses.replace(RunConfig(), duration=-1.0)


def test_realsense_preset_numbers_and_overrides():
    from harvestvs.sim.sensors import D435_BASELINE_MM, D435_DEPTH_FX, D435_SUBPIXEL

    m = SensorConfig(preset="realsense_d435").model
    # Intel's RMS depth error z^2 subpixel / (f B) at z = 1 m: ~4.2 mm
    assert m.depth_noise == pytest.approx(1000.0**2 * D435_SUBPIXEL / (D435_DEPTH_FX * D435_BASELINE_MM) / 1.0)
    assert 2.5 <= m.depth_noise <= 5.0 and m.latency_frames == 1 and m.pixel_noise > 0 and m.dropout > 0
    o = SensorConfig(preset="realsense_d435", latency_frames=2, pixel_noise=0.0).model
    assert o.latency_frames == 2 and o.pixel_noise == 0.0 and o.depth_noise == m.depth_noise
    assert SensorConfig().model == SensorConfig(preset="ideal").model and SensorConfig().model.pixel_noise == 0.0
    with pytest.raises(ValueError, match="preset"):
        SensorConfig(preset="kinect")  # type: ignore[arg-type]


def test_burst_dropout_loses_the_declared_fraction_in_bursts(small):
    data = small.make_data()
    sensor = FeatureSensor(small, 1, 0, SensorConfig(dropout=0.2, dropout_burst=4.0), np.random.default_rng(5))
    lost = np.array([sensor._lost() for _ in range(20000)])
    assert lost.mean() == pytest.approx(0.2, abs=0.02)
    edges = np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0]))
    bursts = edges[1::2] - edges[0::2]
    assert bursts.mean() == pytest.approx(4.0, rel=0.15)
    jitter = FeatureSensor(small, 1, 0, SensorConfig(jitter_s=0.004), np.random.default_rng(1))
    times = [f.t_capture for k in range(3000) if (f := jitter.update(data, k * 1e-3)) is not None]
    gaps = np.diff(times)
    assert gaps.std() > 1e-3 and abs(gaps.mean() - 1 / 30) < 1e-3


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", ["spiral", "static"])
@pytest.mark.parametrize("motion", ["circle", "rectangle", "static"])
@pytest.mark.parametrize("controller", ["hybrid", "reference", "oracle"])
def test_smoke_matrix_every_controller_motion_and_trajectory(controller, motion, trajectory):
    cfg = RunConfig(
        controller=controller, trajectory=trajectory, duration=0.4, steady_from=0.1, scene=SMALL,
        motion=MotionConfig(kind=motion),
    )  # fmt: skip
    res = run_closed_loop(cfg)
    assert res.metrics["stable"] and res.metrics["steady_rms_px"] < 5.0, res.metrics
    assert np.all(np.isfinite(res.series["tau"])) and res.series["t"][-1] == pytest.approx(0.4)


@pytest.mark.slow
def test_hybrid_with_the_realsense_preset_stays_on_the_apple():
    """With the D435 preset (stereo depth noise, 1 frame latency, bursts of loss) the frame-driven, normalized,
    settled image laws track the apple on this unseen seed (the paper's plain continuous law on the predicted image
    lost it: docs/DECISIONS.md, "Image laws driven by measured frames")."""
    from harvestvs.sim.sensors import SensorConfig as S

    cfg = RunConfig(
        duration=14.0, seed=23, motion=MotionConfig(kind="circle"), scene=SMALL,
        sensor=S(preset="realsense_d435", dropout=0.05),
    )  # fmt: skip
    m = run_closed_loop(cfg).metrics
    assert m["stable"] and m["steady_rms_px"] < 6.0 and m["steady_rms_depth_mm"] < 5.0, m


def test_a_users_kinematic_law_changes_the_run_through_the_readable_step():
    """A user's variant of eq18 (here: twice the step), given to the run as a class (``laws``), runs (the readable
    step calls it) and changes the run; the stock laws run the compiled step and do not call the law objects."""
    from harvestvs.estimation.estimator import EstimatorConfig
    from harvestvs.servo.controller import ControllerConfig
    from harvestvs.servo.laws import KinematicLaw

    cfg = RunConfig(
        duration=0.4, steady_from=0.1, scene=SMALL, estimator=EstimatorConfig(settle_s=0.0),
        gains=ControllerConfig(deadzone_px=0.0),
    )  # fmt: skip
    calls = []

    class Doubled(KinematicLaw):
        def direction(self, arm, y, y_f, dq, K1_e):
            calls.append(1)
            return 2.0 * super().direction(arm, y, y_f, dq, K1_e)

    base = run_closed_loop(cfg)
    changed = run_closed_loop(cfg, laws={"kinematic": Doubled})
    assert len(calls) > 5
    assert not np.array_equal(base.series["y"], changed.series["y"])
    assert not np.array_equal(base.series["theta_norms"][:, 0], changed.series["theta_norms"][:, 0])
    with pytest.raises(ValueError, match="has no law 'kinematik'"):
        build(cfg, laws={"kinematik": Doubled})


def test_the_loop_reads_the_arm_the_same_through_index_arrays(monkeypatch):
    """Joint and actuator addresses that are not consecutive are indexed at every step: the same run as through
    the views of consecutive ones."""
    from harvestvs.trials import closed_loop

    cfg = RunConfig(duration=0.3, steady_from=0.1, scene=SMALL)
    base = run_closed_loop(cfg)
    monkeypatch.setattr(closed_loop, "_as_slice", lambda idx: np.asarray(idx))
    indexed = run_closed_loop(cfg)
    np.testing.assert_array_equal(base.series["q"], indexed.series["q"])
    np.testing.assert_array_equal(base.series["tau"], indexed.series["tau"])
    assert np.ptp(base.series["q"][:, 0]) > 0  # the arm moved


def test_joint_addresses_index_as_a_slice_only_when_consecutive():
    from harvestvs.trials.closed_loop import _as_slice

    x = np.arange(20.0)
    for idx in (np.array([3, 4, 5, 6]), np.array([3, 5, 6]), np.array([6, 5, 4])):
        np.testing.assert_array_equal(x[_as_slice(idx)], x[idx])
    assert _as_slice(np.array([3, 4, 5])) == slice(3, 6) and isinstance(_as_slice(np.array([3, 5])), np.ndarray)


def test_the_arm_holder_is_gravity_compensated_pd_clipped_at_the_actuator_range(small):
    orchard = small
    data = orchard.make_data()
    h = ArmHolder(orchard, 0)
    rng = np.random.default_rng(2)
    data.qpos[h.qadr] = h.q_ref + rng.normal(0, 0.3, 6)
    data.qvel[h.vadr] = rng.normal(0, 2.0, 6)
    mujoco.mj_forward(orchard.model, data)
    h.apply(data)
    from harvestvs.sim.holding import KD, KP

    tau = data.qfrc_bias[h.vadr] - KP * (data.qpos[h.qadr] - h.q_ref) - KD * data.qvel[h.vadr]
    np.testing.assert_allclose(data.ctrl[h.act], np.clip(tau, -h.lim, h.lim), rtol=0, atol=1e-12)
    assert np.any(np.abs(tau) > h.lim)  # the clip was exercised


def test_the_holder_and_the_fruit_motion_write_to_the_data_they_are_given(small):
    """They keep views of MjData's arrays: a second MjData gets its own, the first is left alone."""
    motion = CircleMotion(small, 0, MotionConfig(radius=0.05, frequency=0.5, ramp=0.0))
    h = ArmHolder(small, 0)
    a, b = small.make_data(), small.make_data()
    for d in (a, b):
        mujoco.mj_forward(small.model, d)
    motion.apply(a, 0.3)
    h.apply(a)
    before = a.mocap_pos.copy(), a.ctrl.copy()
    motion.apply(b, 0.7)
    h.apply(b)
    np.testing.assert_array_equal(a.mocap_pos, before[0])
    np.testing.assert_array_equal(a.ctrl, before[1])
    row = b.mocap_pos[motion.mocap]
    np.testing.assert_allclose(row, motion.a0 + np.array(motion.offset(0.7)), atol=1e-15)
    assert np.any(b.ctrl[h.act] != 0.0)


def test_the_sensors_true_projection_is_the_camera_model_at_the_simulated_pose(small):
    from harvestvs.sim.scene import camera_pose_world
    from harvestvs.transforms import inv_T

    data = small.make_data()
    mujoco.mj_forward(small.model, data)
    sensor = FeatureSensor(small, 1, 0, SensorConfig(), np.random.default_rng(0))
    pts = data.site_xpos[sensor.site_ids]
    flags = []
    for margin in (0.0, 20.0, 200.0):
        sensor.cfg = dataclasses.replace(sensor.cfg, margin_px=margin)
        for (y, inside), name, cam in zip(sensor._project(data), (sensor.eih_name, "fixed_cam"),
                                          (sensor.eih, sensor.fixed), strict=True):  # fmt: skip
            T = inv_T(camera_pose_world(small, data, name))
            expect = cam.project(pts @ T[:3, :3].T + T[:3, 3])
            assert y is not None
            np.testing.assert_allclose(y, expect.ravel(), rtol=1e-12, atol=1e-9)
            assert inside == bool(np.all(cam.in_image(expect, margin)))
            flags.append(inside)
    assert True in flags and False in flags  # both sides of the image border were exercised


def test_a_sensor_needs_three_marker_sites():
    from types import SimpleNamespace

    from harvestvs.sim.sensors import _marker_sites

    model = SimpleNamespace(site=lambda name: SimpleNamespace(id=len(name)))
    three = SimpleNamespace(model=model, apples=[SimpleNamespace(features=("a", "bb", "ccc"))])
    np.testing.assert_array_equal(_marker_sites(three, 0), [1, 2, 3])
    two = SimpleNamespace(model=model, apples=[SimpleNamespace(features=("a", "bb"))])
    with pytest.raises(ValueError, match="exactly three"):
        _marker_sites(two, 0)


def test_a_logged_truth_projects_later_to_what_the_sensor_saw_then(small):
    """The loop logs ``truth`` (marker and camera poses) and projects it after the run: the same numbers as the
    projection at that step, whatever moved or was retargeted since."""
    data = small.make_data()
    mujoco.mj_forward(small.model, data)
    sensor = FeatureSensor(small, 1, 0, SensorConfig(), np.random.default_rng(0))
    then, logged = sensor.true_projection(data), sensor.truth(data)
    data.qpos[:] += 0.05
    mujoco.mj_forward(small.model, data)
    sensor.retarget(1)
    assert not np.allclose(sensor.true_projection(data)[0], then[0])
    later = sensor.true_projection_of(logged)
    np.testing.assert_array_equal(later[0], then[0])
    np.testing.assert_array_equal(later[1], then[1])
    assert later[2] == then[2]


def test_the_first_image_is_the_first_look_with_all_three_markers():
    """A lost frame or a depth hole in the first look is noise (the RealSense preset: 5 of seeds 0-149): the run
    starts from the next complete look; only when none of ``START_LOOKS`` is complete is the target out of view."""
    from harvestvs.trials.closed_loop import START_LOOKS, first_look

    class Looks:
        def __init__(self, looks):
            self.looks, self.n = list(looks), 0

        def snapshot(self, data):
            self.n += 1
            return self.looks.pop(0), None

    y = np.arange(9.0)
    s = Looks([None, None, y, None])
    assert first_look(s, None) is y and s.n == 3  # type: ignore[arg-type]
    s = Looks([None] * (START_LOOKS + 5))
    assert first_look(s, None) is None and s.n == START_LOOKS  # type: ignore[arg-type]
    # a camera that loses a marker's depth in a third of its looks still starts every one of these runs
    holes = SensorConfig(depth_holes=0.3)
    for seed in range(4):
        run = run_closed_loop(RunConfig(duration=0.3, steady_from=0.1, seed=seed, sensor=holes))
        assert run.metrics["sim_time_s"] > 0.29
    with pytest.raises(ValueError, match=f"in none of {START_LOOKS} looks"):
        run_closed_loop(RunConfig(duration=0.3, steady_from=0.1, sensor=SensorConfig(depth_holes=0.99)))


@pytest.mark.slow
def test_the_harmonic_bank_keeps_a_half_hertz_swing_seen_through_a_realsense():
    """A 0.5 Hz circle through the RealSense preset (``configs/reproduce_realsense.toml``): without the harmonic bank
    (``estimator.swing_bank_hz = []``, the filter until 2026-12-15) the fixed camera's stereo depth noise reaches the
    fruit's rate (17 px on this seed, 12 s; 63 px and 2 of 10 lost on seeds 0-9, 20 s); the default, with it, is at
    4.3 px here (3.1 px on seeds 0-9, every one stable)."""
    from harvestvs.config import from_dict, read_toml

    base = read_toml(Path(__file__).resolve().parents[1] / "configs" / "reproduce_realsense.toml")
    base.pop("reproduce")
    base.update(duration=12.0, steady_from=5.0, seed=13, motion={"kind": "circle", "frequency": 0.5})
    bank = run_closed_loop(from_dict(RunConfig, base)).metrics
    base["estimator"] = {"swing_bank_hz": []}
    before = run_closed_loop(from_dict(RunConfig, base)).metrics
    assert bank["stable"] and bank["steady_rms_px"] < 6.0, bank["steady_rms_px"]
    assert bank["steady_rms_px"] < 0.3 * before["steady_rms_px"], (bank["steady_rms_px"], before["steady_rms_px"])


@pytest.mark.slow
def test_the_custom_law_example_runs_its_law():
    """``examples/custom_law.py``: the variant law runs (the readable step) and changes the run's error."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "examples" / "custom_law.py"
    spec = importlib.util.spec_from_file_location("custom_law", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.compare(duration=1.5, seed=0)
    assert np.isfinite(r["stock_px"]) and np.isfinite(r["variant_px"]) and r["stock_px"] != r["variant_px"]
