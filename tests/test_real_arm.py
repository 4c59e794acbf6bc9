"""The controller side drives an arm without MuJoCo: no module of it imports MuJoCo, and
``examples/drive_your_arm.py`` (a rigid UR5 and pinhole cameras standing in for a lab's arm and detector) servos."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "drive_your_arm.py"
CONTROLLER_SIDE = (
    "harvestvs.camera", "harvestvs.transforms", "harvestvs.robot.kinematics", "harvestvs.robot.dynamics",
    "harvestvs.robot.fast", "harvestvs.servo.controller", "harvestvs.servo.estimates", "harvestvs.servo.trajectories",
    "harvestvs.estimation.estimator", "harvestvs.estimation.factory", "harvestvs.estimation.completion",
    "harvestvs.perception.pipeline", "harvestvs.harvest.agent", "harvestvs.harvest.planner",
    "harvestvs.perception.pair", "harvestvs.hardware.interfaces", "harvestvs.hardware.safety",
    "harvestvs.hardware.drive", "harvestvs.hardware.faults", "harvestvs.hardware.realsense", "harvestvs.hardware.ur",
)  # fmt: skip
"""The modules a real arm's process imports: the controller and the hardware edge (whose device libraries load only
when a device is opened)."""


def test_the_controller_side_never_imports_mujoco_nor_configures_opengl():
    """No MuJoCo, no plotting, no OpenGL set-up on import: a real arm's process gets the controller and nothing of the
    twin (``MUJOCO_GL`` and ``PYOPENGL_PLATFORM`` are set by :mod:`harvestvs.sim` only, when it is imported)."""
    import os

    code = (
        f"import os, sys\nfor m in {CONTROLLER_SIDE!r}: __import__(m)\n"
        "print(sorted(k for k in sys.modules if k.split('.')[0] in ('mujoco', 'matplotlib', 'OpenGL', 'pyrealsense2', "
        "'rtde_control', 'rtde_receive', 'rerun')))\n"
        "print(os.environ.get('MUJOCO_GL'), os.environ.get('PYOPENGL_PLATFORM'))\n"
        "import harvestvs.sim.scene\nprint(os.environ.get('MUJOCO_GL') is not None)"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True, env=env)
    lines = out.stdout.strip().splitlines()
    assert lines[0] == "[]", out.stdout
    assert lines[1] == "None None", out.stdout
    assert lines[2] == "True", out.stdout  # the twin picks its backend when it is imported


def _example():
    spec = importlib.util.spec_from_file_location("drive_your_arm", EXAMPLE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_example_servos_a_rigid_arm_and_beats_the_reference():
    ex = _example()
    hybrid, reference = (ex.run(8.0, seed=11, controller=c) for c in ("hybrid", "reference"))
    assert hybrid["steps"] == reference["steps"] == 8000  # nothing diverged
    assert hybrid["rms_px"] < 3.0 and hybrid["last_second_px"] < 3.0
    assert reference["rms_px"] > 2.0 * hybrid["rms_px"]
    assert hybrid["peak_torque_nm"] < 150.0  # the UR5's shoulder limit


def test_the_example_runs_as_a_script_without_mujoco():
    out = subprocess.run([sys.executable, str(EXAMPLE), "--duration", "4"], capture_output=True, text=True,
                         timeout=300, check=True)  # fmt: skip
    assert "hybrid: true image error" in out.stdout and "MuJoCo imported: no" in out.stdout
    bad = subprocess.run([sys.executable, str(EXAMPLE), "--duration", "1"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "at least 4 s" in bad.stderr


def test_the_servo_factory_checks_the_camera_and_follows_its_config():
    import dataclasses

    import numpy as np
    import pytest

    from harvestvs.camera import CameraSpec, Intrinsics, RGBDCamera
    from harvestvs.estimation.estimator import EstimatorConfig, PredictingEstimator
    from harvestvs.estimation.factory import build_servo, fruit_filter_for, make_estimator
    from harvestvs.estimation.fruit_filter import FruitFilter, ImmFruitFilter
    from harvestvs.servo.controller import ControllerConfig, HybridController, ReferenceController
    from harvestvs.servo.estimates import Calibration, pack_estimates

    fixed = RGBDCamera(Intrinsics(fu=600.0, fv=610.0), 1000.0)
    cal = Calibration(RGBDCamera(Intrinsics(), 1000.0), fixed)
    for bad in ((0.0, 0.2, 1.0), (30.0, -1.0, 1.0), (30.0, 0.2, float("nan")), (float("inf"), 0.2, 1.0)):
        with pytest.raises(ValueError, match="CameraSpec"):
            CameraSpec(*bad)
    cam = CameraSpec(30.0, 0.2, 1.0)
    assert isinstance(fruit_filter_for(EstimatorConfig(), fixed, cam), ImmFruitFilter)
    cv = fruit_filter_for(dataclasses.replace(EstimatorConfig(), fruit_model="cv"), fixed, CameraSpec(15.0, 0.2, 1.0))
    assert isinstance(cv, FruitFilter) and cv.frame_period == pytest.approx(1 / 15)
    est = make_estimator(EstimatorConfig(), cal, cam, 1e-3, needs_fixed=False)
    assert isinstance(est, PredictingEstimator) and not est.needs_fixed and est.dt == 1e-3
    with pytest.raises(ValueError, match="control period"):
        make_estimator(EstimatorConfig(), cal, cam, 0.0)
    # the filter's noise follows the camera given
    quiet, loud = (
        fruit_filter_for(EstimatorConfig(fruit_model="cv"), fixed, CameraSpec(30.0, p, 1.0)) for p in (0.1, 2.0)
    )
    z = np.tile([320.0, 240.0, 800.0], 3)
    for f in (quiet, loud):
        f.update(0.0, z)
    assert np.all(quiet.std[0][0::3] < loud.std[0][0::3])
    # one factory: the controller's identification and the estimator read the same camera
    packed = pack_estimates(cal.eih, cal.fixed, cal.params)
    ctrl, estimator = build_servo("hybrid", cal, packed, cam, ControllerConfig(dt=2e-3))
    assert isinstance(ctrl, HybridController) and ctrl.camera is cam and ctrl.identifier is not None
    assert (
        estimator.needs_fixed and estimator.dt == 2e-3 and estimator.fruit._model.frame_period == pytest.approx(1 / 30)
    )
    ref, ref_est = build_servo("reference", cal, packed, cam)
    assert isinstance(ref, ReferenceController) and ref.identifier is None and not ref_est.needs_fixed
    with pytest.raises(ValueError, match="unknown controller"):
        build_servo("pid", cal, packed, cam)  # type: ignore[arg-type]
