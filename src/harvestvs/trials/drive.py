"""``harvestvs drive``: build the drive loop from a run config, an arm and a camera source.

    --arm sim | ur:ADDRESS   [--mode torque|velocity]
    --camera sim | realsense[:EIH_SERIAL,FIXED_SERIAL] | file:RECORDING.db3

``sim`` is the twin (:mod:`harvestvs.sim.twin_io`) of the run config's scene: its arm, its rendered cameras. The
calibration the controller believes is the config's (``uncertainty`` about the twin's geometry, as ``harvestvs run``
draws it), except that a RealSense source's intrinsics replace the cameras' (what the devices report; depth then
in the device's unit, ``mu`` = 1000 per m). A UR arm is driven with the same controller, estimator and safety layer;
its nominal hand-eye and fixed-camera poses are the twin's (``[drive]`` sets a lab's own).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.estimation.factory import believed_calibration, build_servo, initial_estimates
from harvestvs.hardware.drive import DriveLoop, Servo
from harvestvs.hardware.interfaces import Arm, ArmMode, CameraSource
from harvestvs.hardware.safety import SafetyConfig, SafetyLayer
from harvestvs.perception.pair import PairPerception
from harvestvs.perception.registry import make_detector
from harvestvs.servo.estimates import Calibration
from harvestvs.transforms import Array, make_T, rot_x, rot_y, rot_z
from harvestvs.validation import FieldError, bounded, check_fields

MM_PER_M = 1000.0


@dataclass(frozen=True)
class DriveConfig:
    """``[drive]``: what a lab sets for its own arm and cameras (None: the twin's values)."""

    hand_eye_xyz: tuple[float, ...] | None = bounded(None, ge=-2, le=2, integer=False)
    """Nominal position of the eye-in-hand camera's optical frame in the flange frame [m]."""
    hand_eye_rpy_deg: tuple[float, ...] | None = bounded(None, ge=-360, le=360, integer=False)
    """Its orientation, ``R = Rz(yaw) Ry(pitch) Rx(roll)`` [deg]."""
    fixed_xyz: tuple[float, ...] | None = bounded(None, ge=-20, le=20, integer=False)
    """Nominal position of the fixed camera's optical frame in the arm's base frame [m]."""
    fixed_rpy_deg: tuple[float, ...] | None = bounded(None, ge=-360, le=360, integer=False)
    """Its orientation [deg]."""
    viscous_scale: tuple[float, ...] = bounded((0.9, 0.9, 0.8, 0.9, 0.9, 0.9), ge=0, le=1, integer=False)
    """UR torque mode: the robot's viscous friction compensation per joint (``directTorque``)."""
    coulomb_scale: tuple[float, ...] = bounded((0.8, 0.8, 0.7, 0.8, 0.8, 0.8), ge=0, le=1, integer=False)
    """UR torque mode: the robot's Coulomb friction compensation per joint."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("hand_eye_xyz", "hand_eye_rpy_deg", "fixed_xyz", "fixed_rpy_deg"):
            v = getattr(self, name)
            if v is not None and len(v) != 3:
                raise FieldError("DriveConfig", name, f"needs 3 entries, got {v}")
        for name in ("viscous_scale", "coulomb_scale"):
            if len(getattr(self, name)) != 6:
                raise FieldError("DriveConfig", name, f"needs 6 entries (one per joint), got {getattr(self, name)}")


def _pose(xyz: tuple[float, ...], rpy_deg: tuple[float, ...]) -> Array:
    r, p, y = np.deg2rad(rpy_deg)
    return make_T(rot_z(y) @ rot_y(p) @ rot_x(r), np.asarray(xyz, float))


def parse_arm(spec: str) -> tuple[Literal["sim", "ur"], str]:
    """``sim`` or ``ur:ADDRESS``."""
    if spec == "sim":
        return "sim", ""
    if spec.startswith("ur:") and len(spec) > 3:
        return "ur", spec[3:]
    raise ValueError(f"--arm must be sim or ur:ADDRESS (e.g. ur:192.168.1.10), got {spec!r}")


def parse_camera(spec: str) -> tuple[Literal["sim", "realsense", "file"], str]:
    """``sim``, ``realsense[:EIH,FIXED]`` or ``file:PATH``."""
    if spec == "sim":
        return "sim", ""
    if spec == "realsense" or spec.startswith("realsense:"):
        return "realsense", spec.partition(":")[2]
    if spec.startswith("file:") and len(spec) > 5:
        return "file", spec[5:]
    raise ValueError(f"--camera must be sim, realsense[:EIH_SERIAL,FIXED_SERIAL] or file:RECORDING.db3, got {spec!r}")


@dataclass
class Drive:
    """A built drive: the loop, and what to close after it."""

    loop: DriveLoop
    arm: Arm
    cameras: CameraSource
    calibration: Calibration
    closers: list[Callable[[], None]]
    true_cameras: tuple[RGBDCamera, RGBDCamera]
    """The twin's cameras (what a recording of the twin reports as its devices' calibration)."""

    def close(self) -> None:
        for c in reversed(self.closers):
            c()
        self.closers.clear()


def _with_device(cam: RGBDCamera, nominal: tuple[Any, float] | None) -> RGBDCamera:
    if nominal is None:
        return cam
    return RGBDCamera(nominal[0], MM_PER_M, np.asarray(cam.T_parent_cam), cam.min_depth)


def build_drive(
    cfg: Any, drive: DriveConfig, arm_spec: str, camera_spec: str, mode: ArmMode = "torque", log_every: int = 10
) -> Drive:
    """The drive of run config ``cfg`` (a :class:`~harvestvs.trials.closed_loop.RunConfig`) on ``arm_spec`` with
    ``camera_spec`` (module docstring)."""
    from harvestvs.sim.config import eih_cam
    from harvestvs.sim.motions import make_motion
    from harvestvs.sim.scene import TARGET_APPLE, build_orchard
    from harvestvs.sim.sensors import FeatureSensor
    from harvestvs.sim.twin_io import SimArm, TwinCameras
    from harvestvs.trials.closed_loop import desired_trajectory, true_cameras

    arm_kind, address = parse_arm(arm_spec)
    cam_kind, cam_arg = parse_camera(camera_spec)
    if arm_kind == "ur":  # first: an arm that does not answer is the one-line error, before anything is built
        from harvestvs.hardware.ur import check_reachable

        check_reachable(address)
        if mode == "torque" and abs(cfg.gains.dt - 2e-3) > 1e-12:
            raise ValueError(
                f"a UR's torque interface (directTorque) runs at 500 Hz: set --set gains.dt=0.002 (got {cfg.gains.dt:g} s)"
            )
    if cam_kind == "sim" and arm_kind != "sim":
        raise ValueError("--camera sim renders the twin, which only --arm sim has; give a real camera or a recording")
    if cfg.sensor.source != "rendered":  # the drive perceives images: the estimator is told a rendered source's noise
        if cfg.sensor.pixel_noise is not None:
            raise ValueError("sensor.pixel_noise does not apply to a drive (its features come from images)")
        cfg = replace(cfg, sensor=replace(cfg.sensor, source="rendered"))
    closers: list[Callable[[], None]] = []
    orchard = build_orchard(replace(cfg.scene, seed=cfg.scene_seed), markers=cfg.sensor.feature_kind == "markers")
    data = orchard.make_data()
    target_arm = cfg.scene.target_arm
    eih_true, fixed_true = true_cameras(orchard, data, target_arm)
    rng = np.random.default_rng(cfg.seed)
    cal = believed_calibration(cfg.controller, eih_true, fixed_true, cfg.uncertainty, rng)
    if arm_kind == "ur":  # a lab's arm: the CAD poses (the twin's, or [drive]'s), no perturbation drawn
        eih_T = (
            eih_true.T_parent_cam
            if drive.hand_eye_xyz is None
            else _pose(drive.hand_eye_xyz, drive.hand_eye_rpy_deg or (0, 0, 0))
        )
        fix_T = (
            fixed_true.T_parent_cam
            if drive.fixed_xyz is None
            else _pose(drive.fixed_xyz, drive.fixed_rpy_deg or (0, 0, 0))
        )
        cal = Calibration(replace(cal.eih, T_parent_cam=eih_T), replace(cal.fixed, T_parent_cam=fix_T), cal.params)
    arm: Any
    truth = None
    try:
        if cam_kind == "sim":
            cameras: Any = TwinCameras(
                orchard, data, eih_cam(target_arm), cfg.sensor, np.random.default_rng(cfg.seed + 10_000)
            )
        elif cam_kind == "file":
            from harvestvs.hardware.realsense import RealSensePlayback

            cameras = RealSensePlayback(cam_arg, latency_s=cfg.sensor.camera.latency_s)
        else:
            from harvestvs.hardware.realsense import RealSenseLive

            serials = tuple(cam_arg.split(",")) if cam_arg else None
            if serials is not None and len(serials) != 2:
                raise ValueError(f"--camera realsense:EIH_SERIAL,FIXED_SERIAL needs two serials, got {cam_arg!r}")
            cameras = RealSenseLive(serials)
        closers.append(cameras.close)
        cal = Calibration(
            _with_device(cal.eih, cameras.nominal.get("eih")),
            _with_device(cal.fixed, cameras.nominal.get("fixed")),
            cal.params,
        )
        safety = SafetyLayer(drive.safety, cfg.gains.dt, cal.params)
        if arm_kind == "sim":
            arm = SimArm(orchard, data, target_arm, make_motion(orchard, TARGET_APPLE, cfg.motion), mode)
            if abs(arm.dt - cfg.gains.dt) > 1e-12:
                raise ValueError(f"the twin steps {arm.dt:g} s, the controller gains.dt = {cfg.gains.dt:g} s")
            sensor = FeatureSensor(
                orchard, target_arm, TARGET_APPLE, cfg.sensor, np.random.default_rng(0), (cal.eih, cal.fixed)
            )

            def truth() -> Array:
                y, _, _ = sensor.true_projection(data)
                return y
        else:
            from harvestvs.hardware.ur import URArm

            arm = URArm(address, mode, cfg.gains.dt, safety.gravity, drive.viscous_scale, drive.coulomb_scale)
        closers.append(arm.close)
        kind: Literal["hybrid", "reference"] = "reference" if cfg.controller == "reference" else "hybrid"
        est, gains = initial_estimates(cfg.controller, cal, cfg.uncertainty, cfg.gains, rng)
        ctrl, estimator = build_servo(kind, cal, est, cfg.sensor.camera, gains, cfg.estimator)
        det = cfg.sensor.detector
        perception = PairPerception(
            (make_detector(det, cal.eih.intrinsics), make_detector(det, cal.fixed.intrinsics)),
            (cal.eih, cal.fixed), cfg.sensor.margin_px, cfg.sensor.feature_kind,
        )  # fmt: skip

        def desired(y0: Array) -> Any:
            return desired_trajectory(cfg, cal.eih, y0)[0]

        servo = Servo(cal, ctrl, estimator, perception, desired, needs_fixed=kind == "hybrid")
        loop = DriveLoop(arm, cameras, servo, safety, log_every=log_every, truth=truth)
    except BaseException:
        for c in reversed(closers):
            c()
        raise
    return Drive(loop, arm, cameras, cal, closers, (eih_true, fixed_true))


def dry_run(d: Drive, periods: int = 200) -> dict[str, Any]:
    """Read the arm and the cameras for up to ``periods`` control periods (holding the arm: the safety layer stays
    disabled) and say what the drive would servo on."""
    p = d.loop.servo.perception
    st = d.arm.read()
    found: dict[str, Any] = {"q_rad": np.round(st.q, 4).tolist(), "arm_ok": st.ok, "arm_status": st.why or "ok"}
    t0 = st.t
    frame = None
    for _ in range(periods):
        st = d.arm.read()
        pair = d.cameras.poll(st.t - t0)
        if pair is not None:
            frame = p.process(pair, st.t - t0, d.loop._hints(pair, st.q))
            if frame.y is not None and frame.y_f is not None:
                break
        safe = d.loop.safety.filter(st.t - t0, st.q, st.dq, np.zeros(6), None, np.inf)
        d.arm.send(safe.tau, safe.dq_r)
    found["nominal_intrinsics"] = {k: (v[0].fu, v[0].fv, v[0].u0, v[0].v0) for k, v in d.cameras.nominal.items()}
    for name, y in (
        ("eye_in_hand", None if frame is None else frame.y),
        ("fixed", None if frame is None else frame.y_f),
    ):
        found[name] = None if y is None else np.round(np.asarray(y).reshape(3, 3), 1).tolist()
    found["ready"] = bool(
        frame is not None and frame.y is not None and (frame.y_f is not None or not d.loop.servo.needs_fixed)
    )
    return found
