"""Every config leaf reaches what it configures: change it, and config.json and what it configures change.

Most leaves are checked on the built objects (``build``: the orchard's compiled model, the controller's gains,
boxes and identification, the estimator's filter, the sensor, the motion, the desired image): the state the run is
made of, with the config values themselves left out, must change. The few read only while the run goes (the
motion's speed, the estimator's coast and settle times, the duration, ...) are checked by a short simulation.
The leaves are walked from the dataclasses (``config_leaves.leaves``), so a knob added later is listed here
automatically and this test fails until someone says what it changes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import typing
from functools import cache
from typing import Any

import mujoco
import numpy as np
import pytest

from config_leaves import leaves
from harvestvs.batches.rundir import write_config
from harvestvs.camera import Intrinsics
from harvestvs.config import ConfigError, apply_overrides, from_dict
from harvestvs.estimation.frames import Frame
from harvestvs.sim.apples import StemBreaker
from harvestvs.sim.gripper import SuctionCup
from harvestvs.sim.scene import build_orchard
from harvestvs.trials.closed_loop import RunConfig, RunResult, build, run_closed_loop

pytestmark = pytest.mark.slow  # whole simulations; `pytest -m "not slow"` skips them

BASE = {
    "duration": 0.3,
    "steady_from": 0.1,
    "scene": {"apples_per_tree": 1, "n_trees": 1},
    "spiral": {"approach_s": 1.0},
    "estimator": {"settle_s": 0.02},  # the image laws adapt within these short runs
}
RECT = {"motion.kind": "rectangle", "motion.ramp": 0.05}
SATURATED = {"gains.torque_limit": [2.0] * 6}
LEFT_SCENE = {"scene.target_apple_pos": [-0.35, -0.06, 1.25], "scene.fixed_cam_target": [-0.2, 0.0, 1.1]}
Q0 = [2.54, -2.6, 1.85, 0.75, -0.6, 3.14]  # near the right arm's default aim (must see the apple)

# leaf -> (overrides that change it, overrides shared with the baseline it is compared to, what must change)
# what: "built" (the built objects' state), "series" (the simulated time series), "metrics", "orchard" (the compiled
# model), "breaker" (detachment), "cup", "estimator" (a partial frame's validity)
CHANGES: dict[str, tuple[dict[str, Any], dict[str, Any], str]] = {
    "controller": ({"controller": "paper"}, {}, "built"),
    "seed": ({"seed": 1}, {}, "built"),
    "duration": ({"duration": 0.25}, {}, "series"),
    "trajectory": ({"trajectory": "static"}, {}, "built"),
    "spiral.radius_px": ({"spiral.radius_px": 20.0}, {}, "built"),
    "spiral.period_s": ({"spiral.period_s": 2.0}, {}, "built"),
    "spiral.depth_start_mm": ({"spiral.depth_start_mm": 560.0}, {}, "built"),
    "spiral.depth_end_mm": ({"spiral.depth_end_mm": 350.0}, {}, "built"),
    "spiral.approach_s": ({"spiral.approach_s": 0.5}, {}, "built"),
    "spiral.start_offset_px": ({"spiral.start_offset_px": 20.0}, {}, "built"),
    "spiral.blend_s": ({"spiral.blend_s": 0.2}, {}, "built"),
    "motion.kind": ({"motion.kind": "rectangle"}, {}, "built"),
    "motion.radius": ({"motion.radius": 0.08}, {}, "series"),
    "motion.frequency": ({"motion.frequency": 0.5}, {}, "series"),
    "motion.width": ({"motion.width": 0.04}, RECT | {"motion.speed": 0.3}, "built"),
    "motion.height": ({"motion.height": 0.04}, RECT | {"motion.width": 0.04, "motion.speed": 0.3}, "built"),
    "motion.speed": ({"motion.speed": 0.2}, RECT, "series"),
    "motion.corner": ({"motion.corner": 0.0}, RECT | {"motion.width": 0.04, "motion.speed": 0.3}, "built"),
    "motion.ramp": ({"motion.ramp": 0.2}, {}, "series"),
    "sensor.rate_hz": ({"sensor.rate_hz": 60.0}, {}, "built"),
    "sensor.latency_frames": ({"sensor.latency_frames": 1}, {}, "built"),
    "sensor.pixel_noise": ({"sensor.pixel_noise": 0.5}, {}, "built"),
    "sensor.depth_noise": ({"sensor.depth_noise": 1.0}, {}, "built"),
    "sensor.dropout": ({"sensor.dropout": 0.5}, {}, "built"),
    "sensor.preset": ({"sensor.preset": "realsense_d435"}, {}, "built"),
    "sensor.dropout_burst": ({"sensor.dropout_burst": 4.0}, {"sensor.dropout": 0.3}, "built"),
    "sensor.jitter_s": ({"sensor.jitter_s": 0.005}, {}, "built"),
    "sensor.depth_holes": ({"sensor.depth_holes": 0.3}, {}, "built"),
    "sensor.source": ({"sensor.source": "rendered"}, {}, "built"),
    "sensor.image_noise": ({"sensor.image_noise": 20.0}, {"sensor.source": "rendered"}, "built"),
    "sensor.detector": ({"sensor.detector": "yolo"}, {"sensor.source": "rendered"}, "built"),
    "sensor.features": ({"sensor.features": "apple"}, {}, "built"),
    "estimator.fruit_accel": ({"estimator.fruit_accel": 10.0}, {}, "built"),
    "estimator.coast_s": ({"estimator.coast_s": 0.0}, {}, "series"),
    "estimator.fruit_model": ({"estimator.fruit_model": "cv"}, {"sensor.pixel_noise": 0.5}, "built"),
    "estimator.swing_accel": (
        {"estimator.swing_accel": 5.0},
        {"sensor.pixel_noise": 0.5},
        "series",
    ),
    "estimator.swing_hz": ({"estimator.swing_hz": 0.0}, {"sensor.pixel_noise": 0.5}, "built"),
    "estimator.swing_bank_hz": ({"estimator.swing_bank_hz": []}, {"sensor.pixel_noise": 0.5}, "built"),
    "estimator.swing_bank_noise": ({"estimator.swing_bank_noise": 5.0}, {"sensor.pixel_noise": 0.5}, "built"),
    "estimator.settle_s": ({"estimator.settle_s": 0.2}, {"gains.deadzone_px": 0.0}, "series"),
    "estimator.complete_markers": ({"estimator.complete_markers": True}, {}, "estimator"),
    "estimator.common_velocity": ({"estimator.common_velocity": False}, {"sensor.depth_noise": 4.0}, "built"),
    "sensor.margin_px": ({"sensor.margin_px": 200.0}, {}, "series"),
    "gains.lam": ({"gains.lam": 5.0}, {}, "built"),
    "gains.K1": ({"gains.K1": 4e-4}, {}, "built"),
    "gains.K2": ({"gains.K2": [40.0, 40.0, 40.0, 5.0, 5.0, 5.0]}, {}, "built"),
    "gains.dt": ({"gains.dt": 5e-4, "scene.timestep": 5e-4}, {}, "built"),
    "gains.pinv_damping": ({"gains.pinv_damping": 0.3}, {}, "built"),
    "gains.ddq_r_tau": ({"gains.ddq_r_tau": 0.05}, {}, "built"),
    "gains.speed_limit": ({"gains.speed_limit": [0.01] * 6}, {}, "built"),
    "gains.torque_limit": ({"gains.torque_limit": [5.0] * 6}, {}, "built"),
    "gains.deadzone_px": ({"gains.deadzone_px": 5.0}, {}, "built"),  # above these runs' errors: no image steps
    "gains.normalize_speed": ({"gains.normalize_speed": 0.01}, {"gains.deadzone_px": 0.0}, "built"),
    "gains.identify": ({"gains.identify": False}, {}, "built"),
    "gains.image_error": ({"gains.image_error": "tracking"}, {"gains.deadzone_px": 0.0}, "series"),
    "gains.null_gain": ({"gains.null_gain": 0.0}, {}, "built"),
    "gains.fruit_rate_error": ({"gains.fruit_rate_error": 0.5}, {}, "built"),
    "gains.freeze_when_saturated": ({"gains.freeze_when_saturated": False}, SATURATED, "built"),
    "gains.kinematic.gamma": ({"gains.kinematic.gamma": 50.0}, {"gains.deadzone_px": 0.0}, "built"),
    "gains.kinematic.box": ({"gains.kinematic.box": 0.0}, {"gains.deadzone_px": 0.0}, "built"),
    "gains.mapping.gamma": ({"gains.mapping.gamma": 50.0}, {"gains.deadzone_px": 0.0}, "built"),
    "gains.mapping.box": ({"gains.mapping.box": 0.0}, {"gains.deadzone_px": 0.0}, "built"),
    "gains.dynamic.gamma": ({"gains.dynamic.gamma": 5.0}, {}, "built"),
    "gains.dynamic.box": ({"gains.dynamic.box": 0.0}, {}, "built"),
    "gains.adapt": ({"gains.adapt": False}, {}, "built"),
    "uncertainty.intrinsics": ({"uncertainty.intrinsics": 0.1}, {}, "built"),
    "uncertainty.rotation_deg": ({"uncertainty.rotation_deg": 4.0}, {}, "built"),
    "uncertainty.translation_m": ({"uncertainty.translation_m": 0.01}, {}, "built"),
    "uncertainty.inertial": ({"uncertainty.inertial": 0.2}, {}, "built"),
    "scene.seed": ({"scene.seed": 5}, {}, "built"),
    "scene.n_trees": ({"scene.n_trees": 2}, {}, "orchard"),
    "scene.tree_spacing": ({"scene.tree_spacing": 1.1}, {}, "orchard"),
    "scene.tree_height": ({"scene.tree_height": 2.8}, {}, "orchard"),
    "scene.wire_heights": ({"scene.wire_heights": [0.7, 1.1]}, {}, "orchard"),
    "scene.branches_per_tree": ({"scene.branches_per_tree": 3}, {}, "orchard"),
    "scene.apples_per_tree": ({"scene.apples_per_tree": 3}, {}, "orchard"),
    "scene.apple_radius": ({"scene.apple_radius": 0.045}, {}, "built"),
    "scene.apple_radius_std": ({"scene.apple_radius_std": 0.0}, {}, "built"),
    "scene.apple_mass_per_volume": ({"scene.apple_mass_per_volume": 900.0}, {}, "built"),
    "scene.target_apple_pos": ({"scene.target_apple_pos": [0.36, -0.06, 1.25]}, {}, "built"),
    "scene.target_clearance": ({"scene.target_clearance": 0.25}, {}, "orchard"),
    "scene.stem_length": ({"scene.stem_length": 0.05}, {}, "built"),
    "scene.stem_stiffness": ({"scene.stem_stiffness": 0.05}, {}, "built"),
    "scene.stem_damping": ({"scene.stem_damping": 0.01}, {}, "built"),
    "scene.detach_force": ({"scene.detach_force": 5.0}, {}, "breaker"),
    "scene.base_xy": ({"scene.base_xy": [0.02, -1.0]}, {}, "built"),
    "scene.base_yaw": ({"scene.base_yaw": 0.03}, {}, "built"),
    "scene.arm_mount_height": ({"scene.arm_mount_height": 0.72}, {}, "built"),
    "scene.arm_spacing": ({"scene.arm_spacing": 0.75}, {}, "built"),
    "scene.arm_q0": ({"scene.arm_q0": Q0}, {}, "built"),
    "scene.approach_distance": ({"scene.approach_distance": 0.5}, {}, "built"),
    "scene.eih_intrinsics.fu": ({"scene.eih_intrinsics.fu": 600.0}, {}, "built"),
    "scene.eih_intrinsics.fv": ({"scene.eih_intrinsics.fv": 600.0}, {}, "built"),
    "scene.eih_intrinsics.u0": ({"scene.eih_intrinsics.u0": 330.0}, {}, "built"),
    "scene.eih_intrinsics.v0": ({"scene.eih_intrinsics.v0": 250.0}, {}, "built"),
    "scene.eih_intrinsics.width": ({"scene.eih_intrinsics.width": 800}, {}, "orchard"),
    "scene.eih_intrinsics.height": ({"scene.eih_intrinsics.height": 600}, {}, "orchard"),
    "scene.fixed_intrinsics.fu": ({"scene.fixed_intrinsics.fu": 600.0}, {}, "built"),
    "scene.fixed_intrinsics.fv": ({"scene.fixed_intrinsics.fv": 600.0}, {}, "built"),
    "scene.fixed_intrinsics.u0": ({"scene.fixed_intrinsics.u0": 330.0}, {}, "built"),
    "scene.fixed_intrinsics.v0": ({"scene.fixed_intrinsics.v0": 250.0}, {}, "built"),
    "scene.fixed_intrinsics.width": ({"scene.fixed_intrinsics.width": 800}, {}, "orchard"),
    "scene.fixed_intrinsics.height": ({"scene.fixed_intrinsics.height": 600}, {}, "orchard"),
    "scene.eih_offset": ({"scene.eih_offset": [0.0, -0.06, 0.025]}, {}, "built"),
    "scene.fixed_cam_height": ({"scene.fixed_cam_height": 1.6}, {}, "built"),
    "scene.fixed_cam_offset_y": ({"scene.fixed_cam_offset_y": 0.35}, {}, "built"),
    "scene.fixed_cam_target": ({"scene.fixed_cam_target": [0.25, 0.0, 1.1]}, {}, "built"),
    "scene.overview_resolution": ({"scene.overview_resolution": [640, 480]}, {}, "orchard"),
    "scene.timestep": ({"gains.dt": 5e-4, "scene.timestep": 5e-4}, {}, "built"),
    "scene.sleep": ({"scene.sleep": False}, {}, "orchard"),
    "scene.branch_heights": ({"scene.branch_heights": [0.8, 1.5]}, {}, "orchard"),
    "scene.end_effector": ({"scene.end_effector": "suction_cup"}, {}, "orchard"),
    "scene.bin": ({"scene.bin": True}, {}, "orchard"),
    "scene.suction_force": ({"scene.suction_force": 30.0}, {"scene.end_effector": "suction_cup"}, "cup"),
    "scene.eih_pitch_deg": ({"scene.eih_pitch_deg": 3.0}, {}, "built"),
    "scene.target_arm": ({"scene.target_arm": 0}, LEFT_SCENE, "built"),
    "log_every": ({"log_every": 5}, {}, "series"),
    "steady_from": ({"steady_from": 0.2}, {}, "metrics"),
    "converge_px": ({"converge_px": 0.01}, {}, "metrics"),
}
# A leaf that cannot change at all, with the reason (checked: any change is rejected).
FIXED = {
    "scene.eih_intrinsics.skew": "rendered cameras cannot have skew",
    "scene.fixed_intrinsics.skew": "rendered cameras cannot have skew",
}


def _config(overrides: dict[str, Any]) -> RunConfig:
    return from_dict(RunConfig, apply_overrides(BASE, [f"{k}={json.dumps(v)}" for k, v in overrides.items()]))


@cache
def _run(key: str) -> RunResult:
    return run_closed_loop(_config(json.loads(key)))


def run(overrides: dict[str, Any]) -> RunResult:
    return _run(json.dumps(overrides, sort_keys=True))


def _config_types(cls: type = RunConfig, found: set[type] | None = None) -> set[type]:
    """The config dataclasses a run is made from (left out of the built state: a value, not what was built of it);
    ``Intrinsics`` stays in, the true cameras' geometry is part of what is built."""
    found = set() if found is None else found
    found.add(cls)
    for f in dataclasses.fields(cls):
        tp = typing.get_type_hints(cls)[f.name]
        for t in (tp, *typing.get_args(tp)):
            if dataclasses.is_dataclass(t) and isinstance(t, type) and t is not Intrinsics and t not in found:
                _config_types(t, found)
    return found


CONFIG_TYPES = tuple(_config_types())


def _state(obj: Any, path: str, out: dict[str, str], seen: set[int], depth: int = 0) -> None:
    """Digests of every array and scalar reachable from ``obj`` through harvestvs objects (configs left out)."""
    if depth > 7:
        return
    if isinstance(obj, np.ndarray):
        out[path] = hashlib.sha1(np.ascontiguousarray(obj).tobytes()).hexdigest() + str(obj.shape)
        return
    if isinstance(obj, (bool, int, float, str, type(None), np.generic)):
        out[path] = repr(obj)
        return
    if id(obj) in seen or isinstance(obj, CONFIG_TYPES):
        return
    seen.add(id(obj))
    if isinstance(obj, np.random.Generator):
        out[path] = repr(obj.bit_generator.state)
    elif isinstance(obj, mujoco.MjModel):
        buf = np.empty(mujoco.mj_sizeModel(obj), dtype=np.uint8)
        mujoco.mj_saveModel(obj, None, buf)
        out[path] = hashlib.sha1(buf.tobytes()).hexdigest()
    elif isinstance(obj, mujoco.MjData):
        for f in ("qpos", "qvel", "ctrl", "xpos", "xquat"):
            _state(getattr(obj, f), f"{path}.{f}", out, seen, depth + 1)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj[:64]):
            _state(v, f"{path}[{i}]", out, seen, depth + 1)
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str)[:64]:
            _state(obj[k], f"{path}[{k!r}]", out, seen, depth + 1)
    elif type(obj).__module__.startswith("harvestvs"):
        for k, v in sorted(vars(obj).items()) if hasattr(obj, "__dict__") else ():
            if not inspect.isroutine(v):
                _state(v, f"{path}.{k}", out, seen, depth + 1)


@cache
def _built_state(key: str) -> dict[str, str]:
    rig = build(_config(json.loads(key)))
    try:
        out: dict[str, str] = {}
        _state(rig, "rig", out, set())
        return out
    finally:
        rig.sensor.close()


def built_state(overrides: dict[str, Any]) -> dict[str, str]:
    return _built_state(json.dumps(overrides, sort_keys=True))


def _differs(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() != b.keys() or any(not np.array_equal(a[k], b[k], equal_nan=True) for k in a)


def test_every_leaf_is_listed():
    keys = {leaf.key for leaf in leaves()}
    assert keys == set(CHANGES) | set(FIXED), "say in CHANGES what a new config key changes"


@pytest.mark.parametrize("key", sorted(CHANGES))
def test_changing_a_leaf_changes_config_json_and_the_run(key, tmp_path):
    change, shared, what = CHANGES[key]
    assert key in change
    before, after = _config(shared), _config(shared | change)
    write_config(tmp_path / "a", before)
    write_config(tmp_path / "b", after)
    ja = json.loads((tmp_path / "a" / "config.json").read_text())["run"]
    jb = json.loads((tmp_path / "b" / "config.json").read_text())["run"]
    node_a, node_b = ja, jb
    for part in key.split("."):
        node_a, node_b = node_a[part], node_b[part]
    assert node_a != node_b, f"config.json does not record {key}"
    if what == "built":
        a, b = built_state(shared), built_state(shared | change)
        assert any(a.get(k) != b.get(k) for k in set(a) | set(b)), f"{key} does not change the built objects"
    elif what == "series":
        assert _differs(run(shared).series, run(shared | change).series), f"{key} does not change the run"
    elif what == "metrics":
        assert run(shared).metrics != run(shared | change).metrics
    elif what == "orchard":
        a, b = build_orchard(before.scene), build_orchard(after.scene)
        assert a.spec.to_xml() != b.spec.to_xml(), f"{key} does not reach the compiled orchard"
    elif what == "cup":
        assert (
            SuctionCup(build_orchard(before.scene), 1).threshold != SuctionCup(build_orchard(after.scene), 1).threshold
        )
    elif what == "estimator":  # a frame whose fixed camera lost one marker (only rendered frames do)
        assert _partial_frame_valid(before) != _partial_frame_valid(after), f"{key} does not reach the estimator"
    elif what == "breaker":
        assert StemBreaker(build_orchard(before.scene)).threshold != StemBreaker(build_orchard(after.scene)).threshold
    else:
        raise AssertionError(what)


def _partial_frame_valid(cfg: RunConfig) -> bool:
    rig = build(cfg)
    y, y_f, _ = rig.sensor.true_projection(rig.data)
    y_f = y_f.copy()
    y_f[:3] = np.nan
    q, dq = rig.data.qpos[rig.qadr].copy(), rig.data.qvel[rig.vadr].copy()
    return bool(rig.estimator.update(0.0, q, dq, Frame(0.0, 0.0, y, None, None, y_f), None).valid)


@pytest.mark.parametrize("key", sorted(FIXED))
def test_fixed_leaves_reject_any_change(key):
    with pytest.raises(ConfigError, match=FIXED[key]):
        _config({key: 1.2})


def test_zero_and_default_uncertainty_give_different_runs():
    zero = {"uncertainty": {"intrinsics": 0.0, "rotation_deg": 0.0, "translation_m": 0.0, "inertial": 0.0}}
    a = run({})
    b = run({f"uncertainty.{k}": v for k, v in zero["uncertainty"].items()})
    assert _differs(a.series, b.series)


def test_scene_seed_is_honoured_and_separate_from_the_estimate_seed():
    a, b, c = run({"seed": 2}), run({"seed": 2, "scene.seed": 2}), run({"seed": 3, "scene.seed": 2})
    assert not _differs(a.series, b.series)  # scene.seed unset = the run's seed
    assert _differs(b.series, c.series)  # same orchard, other estimates
    assert _config({"seed": 3, "scene.seed": 2}).scene_seed == 2
