"""The hardware edge through the twin: the drive loop, faults, RealSense recordings, the UR adapter, rerun files."""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from harvestvs.hardware.interfaces import HardwareError
from harvestvs.hardware.safety import SafetyConfig
from harvestvs.sim.sensors import SensorConfig
from harvestvs.trials.closed_loop import RunConfig
from harvestvs.trials.drive import DriveConfig, build_drive, parse_arm, parse_camera

pytestmark = pytest.mark.slow

SHORT = SafetyConfig(hold_s=0.2, ramp_s=0.1)


def _cfg(duration: float = 1.0, preset: str = "realsense_d435", features: str | None = None) -> RunConfig:
    sensor = SensorConfig(preset=preset, features=features)  # type: ignore[arg-type]
    return RunConfig(duration=duration, steady_from=duration / 2, sensor=sensor)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Any], Any, Any]:
    """A 1 s drive of the twin with every capture recorded, the captures as fed to the loop and its calibration."""
    pytest.importorskip("pyrealsense2")
    from harvestvs.hardware.realsense import RealSenseRecorder

    path = tmp_path_factory.mktemp("rec") / "twin.db3"
    d = build_drive(_cfg(), DriveConfig(safety=SHORT), "sim", "sim")
    rec = RealSenseRecorder(path, {"eih": d.true_cameras[0].intrinsics, "fixed": d.true_cameras[1].intrinsics})
    pairs: list[Any] = []

    def capture(p: Any) -> None:
        pairs.append(p)
        rec.write(p)

    d.loop.on_capture = capture
    try:
        result = d.loop.run(1.0)
    finally:
        rec.close()
        d.close()
    return path, pairs, d.calibration, result


def test_a_drive_of_the_twin_enables_servoes_and_stops(recording: tuple[Path, list[Any], Any, Any]) -> None:
    r = recording[3]
    states = [e.state for e in r.events]
    assert states == ["running", "hold", "ramp", "stopped"] and r.events[1].reason == "end of the drive"
    assert r.metrics["enabled_at_s"] < 0.1 and r.metrics["valid_frames"] >= 25
    t, err = r.series["t"], np.linalg.norm((r.series["y_true"] - r.series["y_d"]).reshape(-1, 3, 3)[..., :2], axis=-1)
    late = (t > 0.5) & (r.series["safety_state"] == 1)
    assert np.sqrt(np.mean(err[late] ** 2)) < 5.0  # it tracks the spiral's start (3.1 px over 6 s on seed 0)
    assert r.metrics["worst_torque_ratio"] <= 1.0 + 1e-9


def _features(seq: list[Any], cal: Any) -> list[tuple[float, Any, Any]]:
    from harvestvs.perception.pair import PairPerception
    from harvestvs.perception.registry import make_detector

    p = PairPerception((make_detector("classical"), make_detector("classical")), (cal.eih, cal.fixed), features="apple")
    q = np.array([1.2, -1.9, 1.7, -1.2, -1.57, 0.3])  # any joints, the same for both: the features' rotation
    out = []
    for k, pair in enumerate(seq):
        fr = p.process(pair, pair.t_capture, ((320.0, 240.0), None) if k == 0 else (None, None), q)
        out.append((fr.t_capture, fr.y, fr.y_f))
    return out


def test_a_recording_plays_back_the_frames_and_features_bit_for_bit(
    recording: tuple[Path, list[Any], Any, Any],
) -> None:
    from harvestvs.hardware.realsense import RealSensePlayback

    path, pairs, cal, _ = recording
    pb = RealSensePlayback(path)
    back = pb.frames()
    pb.close()
    assert len(back) == len(pairs) > 25
    assert pb.dropped == pairs[-1].number - len(pairs)  # the twin's lost frames, seen as gaps in the counters
    for a, b in zip(pairs, back, strict=True):
        assert abs(a.t_capture - b.t_capture) < 1e-9
        for fa, fb in ((a.eih, b.eih), (a.fixed, b.fixed)):
            assert np.array_equal(fa.rgb, fb.rgb) and np.array_equal(fa.depth, fb.depth)
    fa, fb = _features(pairs, cal), _features(back, cal)
    assert sum(x[1] is not None for x in fa) > 20
    for x, y in zip(fa, fb, strict=True):
        for i in (1, 2):
            assert (x[i] is None) == (y[i] is None)
            if x[i] is not None:
                assert np.max(np.abs(x[i] - y[i])) == 0.0


def test_the_twin_arm_servoes_from_a_recording(recording: tuple[Path, list[Any], Any, Any]) -> None:
    path, pairs, _, _ = recording
    d = build_drive(_cfg(), DriveConfig(safety=SHORT), "sim", f"file:{path}")
    try:
        assert set(d.cameras.nominal) == {"eih", "fixed"}  # the devices' intrinsics are the nominal ones
        assert d.calibration.eih.intrinsics == d.cameras.nominal["eih"][0]
        r = d.loop.run(1.0)
    finally:
        d.close()
    assert r.metrics["frames"] == len(pairs) and r.events[0].state == "running"
    assert r.metrics["final_state"] == "stopped" and np.all(np.isfinite(r.series["tau"]))


@pytest.mark.parametrize("fault", ["camera_stops", "torque_x10", "nan_frame", "target_outside"])
def test_injected_faults_keep_the_arm_inside_its_limits(fault: str) -> None:
    from harvestvs.hardware.faults import inject, workspace_ahead

    # the markers: with the apple's features the wrist's torque at 0.3 s is under a fifth of its limit, so 10x is
    # clipped to the limit, not a fault (torque_stop is 2x; docs/safety.md)
    d = build_drive(_cfg(0.7, "ideal", "markers"), DriveConfig(safety=SHORT), "sim", "sim")
    try:
        if fault == "target_outside":  # the box's face 1 cm ahead: inside the stopping margin from the start (the
            workspace_ahead(d.loop, -0.02)  # study's 5 s drive runs into a face 3 cm beyond it: docs/safety.md)
        else:
            inject(d.loop, f"{fault}@0.3")
        r = d.loop.run(0.7)
    finally:
        d.close()
    m, ev = r.metrics, r.events
    assert m["worst_torque_ratio"] <= 1.0 + 1e-9 and m["worst_outside_box_m"] < 0.0
    assert m["worst_speed_ratio"] < SafetyConfig().speed_stop and m["worst_joint_to_limit_rad"] > 0.03
    hold = ev[1]
    if fault == "camera_stops":
        assert "no valid camera frame" in hold.reason and hold.t - 0.3 <= SafetyConfig().stale_s + 1e-9
    elif fault == "torque_x10":
        assert "commanded" in hold.reason and hold.t - 0.3 <= 2 * 2e-3 + 1e-9
    elif fault == "nan_frame":
        assert hold.reason == "end of the drive"  # rejected by the estimator: the servo went on
    else:
        assert "workspace" in hold.reason
    assert ev[-1].state == "stopped"


def test_drive_config_keys_reach_the_built_drive() -> None:
    cams = DriveConfig(hand_eye_xyz=(0.0, -0.06, 0.03), hand_eye_rpy_deg=(0.0, 0.0, 90.0), fixed_xyz=(1.0, 0.5, 0.4))
    from harvestvs.trials import drive as drive_mod

    T = drive_mod._pose((0.0, -0.06, 0.03), (0.0, 0.0, 90.0))
    assert np.allclose(T[:3, 3], (0.0, -0.06, 0.03)) and np.allclose(T[:3, 0], (0.0, 1.0, 0.0), atol=1e-12)
    with pytest.raises(ValueError, match="3 entries"):
        DriveConfig(fixed_xyz=(1.0, 2.0))
    with pytest.raises(ValueError, match="6 entries"):
        DriveConfig(viscous_scale=(0.9,))
    d = build_drive(_cfg(), replace(cams, safety=SafetyConfig(stale_s=0.4)), "sim", "sim")
    try:
        assert d.loop.safety.cfg.stale_s == 0.4
    finally:
        d.close()


def test_arm_and_camera_specs_are_checked() -> None:
    assert parse_arm("ur:10.0.0.2") == ("ur", "10.0.0.2") and parse_camera("file:a.db3") == ("file", "a.db3")
    assert parse_camera("realsense:1,2") == ("realsense", "1,2")
    for bad in ("ur:", "robot"):
        with pytest.raises(ValueError, match="--arm"):
            parse_arm(bad)
    with pytest.raises(ValueError, match="--camera"):
        parse_camera("webcam")


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "harvestvs.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def test_a_ur_that_does_not_answer_fails_in_one_line_within_its_timeout() -> None:
    """The probe gives up within its timeout (timed in this process: a subprocess's start-up on a loaded machine took
    5.4 s alone), and the command says so in one line with exit 4, without hanging."""
    from harvestvs.hardware.interfaces import HardwareError
    from harvestvs.hardware.ur import CONNECT_TIMEOUT_S, check_reachable

    t0 = time.perf_counter()
    with pytest.raises(HardwareError, match=r"no UR controller answers at 127\.0\.0\.1"):
        check_reachable("127.0.0.1")
    assert time.perf_counter() - t0 < CONNECT_TIMEOUT_S + 0.5
    p = _cli("drive", "--arm", "ur:127.0.0.1", "--dry-run")
    assert p.returncode == 4 and p.stderr.strip().count("\n") == 0
    assert "no UR controller answers at 127.0.0.1" in p.stderr


def test_a_missing_recording_is_a_clear_error(tmp_path: Path) -> None:
    pytest.importorskip("pyrealsense2")
    p = _cli("drive", "--camera", f"file:{tmp_path / 'none.db3'}", "--duration", "0.5", "--set", "steady_from=0.1")
    assert p.returncode == 2 and "no such recording" in p.stderr and p.stderr.strip().count("\n") == 0


class _FakeRTDE:
    """ur_rtde's two interfaces, recording what the adapter calls."""

    def __init__(self, *_: object, **__: object) -> None:
        self.calls: list[tuple[str, Any]] = []
        self.safety, self.protective = 1, False

    def __getattr__(self, name: str) -> Any:
        def call(*args: Any) -> Any:
            self.calls.append((name, args))
            return {
                "getActualQ": [0.1] * 6, "getActualQd": [0.0] * 6, "getSafetyMode": self.safety, "getRobotMode": 7,
                "isProtectiveStopped": self.protective, "isEmergencyStopped": False, "getTimestamp": 1.5,
                "initPeriod": 0,
            }.get(name, True)  # fmt: skip

        return call


def test_the_ur_adapter_sends_what_each_mode_needs(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("rtde_control")
    import rtde_control
    import rtde_receive

    from harvestvs.hardware import ur

    fake_c, fake_r = _FakeRTDE(), _FakeRTDE()
    monkeypatch.setattr(ur, "check_reachable", lambda address, timeout=2.0: None)
    monkeypatch.setattr(rtde_control, "RTDEControlInterface", lambda *a, **k: fake_c)
    monkeypatch.setattr(rtde_receive, "RTDEReceiveInterface", lambda *a, **k: fake_r)
    g = np.arange(6.0)
    arm = ur.URArm("10.0.0.2", "torque", gravity=lambda q: g)
    st = arm.read()
    assert st.ok and np.allclose(st.q, 0.1)
    arm.send(np.full(6, 10.0), np.zeros(6))
    sent = next(a for n, a in fake_c.calls if n == "directTorque")
    assert np.allclose(sent[0], 10.0 - g)  # the robot adds its own gravity
    names = [n for n, _ in fake_c.calls]
    assert "setWatchdog" in names and "kickWatchdog" in names and "waitPeriod" in names
    fake_r.protective = True
    assert not arm.read().ok
    v = ur.URArm("10.0.0.2", "velocity")
    v.read()
    v.send(np.zeros(6), np.full(6, 0.2))
    assert next(a for n, a in fake_c.calls if n == "speedJ")[0] == [0.2] * 6
    v.brake()
    assert "stopScript" in [n for n, _ in fake_c.calls]
    monkeypatch.undo()
    with pytest.raises(HardwareError, match=r"no UR controller answers at 127\.0\.0\.1"):
        ur.URArm("127.0.0.1", "velocity")


def test_a_run_directory_becomes_a_rerun_file_that_reads_back(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from harvestvs.cli import main

    run = tmp_path / "run"
    rrd = tmp_path / "run.rrd"
    assert (
        main(
            ["run", "--duration", "0.5", "--set", "steady_from=0.1", "--out", str(run), "--quiet", "--rerun", str(rrd)]
        )
        == 0
    )
    assert main(["rerun", str(run), "--out", str(tmp_path / "again.rrd")]) == 0
    for path, images in ((rrd, True), (tmp_path / "again.rrd", False)):
        rows: dict[str, int] = {}
        for chunk in RrdReader(path).stream():
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        n = len(np.load(run / "trajectory.npz")["t"])
        assert rows["/errors/rms_px"] == n and rows["/torques/joint_6"] == n
        assert rows["/world/arm"] > 0 and rows["/world/fruit"] > 0 and rows["/world/arm/eih/image/desired"] > 0
        assert ("/world/arm/eih/image" in rows) == images and ("/world/fixed/image" in rows) == images


def test_no_realsense_connected_is_one_line() -> None:
    pytest.importorskip("pyrealsense2")
    p = _cli("drive", "--camera", "realsense", "--duration", "0.5", "--set", "steady_from=0.1")
    assert p.returncode == 4 and "needs two RealSense cameras" in p.stderr and p.stderr.strip().count("\n") == 0


def test_the_twin_arm_in_velocity_mode_follows_the_reference() -> None:
    from harvestvs.sim.twin_io import SimArm

    d = build_drive(_cfg(), DriveConfig(safety=SHORT), "sim", "sim", mode="velocity")
    try:
        assert isinstance(d.arm, SimArm) and d.arm.mode == "velocity"
        st = d.arm.read()
        ref = np.array([0.2, -0.1, 0.1, 0.0, 0.3, -0.2])
        for _ in range(150):  # 0.15 s of a constant joint-velocity reference: the inner loop tracks it
            d.arm.send(np.zeros(6), ref)
        assert np.allclose(d.arm.read().dq, ref, atol=0.02)
        assert np.allclose(d.arm.read().q - st.q, 0.15 * ref, atol=0.01)
    finally:
        d.close()


def test_drive_keys_reach_a_ur_drive(
    recording: tuple[Path, list[Any], Any, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("rtde_control")
    import rtde_control
    import rtde_receive

    from harvestvs.hardware import ur
    from harvestvs.trials import drive as drive_mod

    monkeypatch.setattr(ur, "check_reachable", lambda address, timeout=2.0: None)
    monkeypatch.setattr(rtde_control, "RTDEControlInterface", lambda *a, **k: _FakeRTDE())
    monkeypatch.setattr(rtde_receive, "RTDEReceiveInterface", lambda *a, **k: _FakeRTDE())
    cfg = replace(_cfg(), gains=replace(_cfg().gains, dt=2e-3), scene=replace(_cfg().scene, timestep=2e-3))
    lab = DriveConfig(
        hand_eye_xyz=(0.0, -0.07, 0.03), hand_eye_rpy_deg=(1.0, 2.0, 3.0), fixed_xyz=(0.9, 1.4, 0.5),
        fixed_rpy_deg=(-100.0, 0.0, 170.0), viscous_scale=(0.5,) * 6, coulomb_scale=(0.4,) * 6,
    )  # fmt: skip
    d = build_drive(cfg, lab, "ur:10.0.0.2", f"file:{recording[0]}")
    try:
        assert np.allclose(d.calibration.eih.T_parent_cam, drive_mod._pose((0.0, -0.07, 0.03), (1.0, 2.0, 3.0)))
        assert np.allclose(d.calibration.fixed.T_parent_cam, drive_mod._pose((0.9, 1.4, 0.5), (-100.0, 0.0, 170.0)))
        assert d.arm.viscous == [0.5] * 6 and d.arm.coulomb == [0.4] * 6 and d.arm.dt == 2e-3  # type: ignore[attr-defined]
    finally:
        d.close()
    with pytest.raises(ValueError, match="500 Hz"):
        build_drive(_cfg(), lab, "ur:10.0.0.2", f"file:{recording[0]}")
