"""The closed loop in the orchard: scene -> sensor -> estimator -> controller -> torques -> physics.

One arm (``right_``) servos on the target apple while the other holds its pose under
gravity-compensated PD. Control at ``1/dt`` (1 kHz), physics at the same step; the sensor delivers
frames at its own rate, and the estimator turns them into an observation at every control step.
Initial estimates come from perturbed physical parameters (spec section 7), seeded by ``seed``; the
desired image is built from the first measured image and those estimates (no ground truth).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.estimation.estimator import Estimator, EstimatorConfig
from harvestvs.estimation.factory import believed_calibration, build_servo, initial_estimates
from harvestvs.servo._kernels import all_finite
from harvestvs.servo.controller import ControllerConfig, HybridController, ReferenceController
from harvestvs.servo.estimates import (
    Calibration,
    Uncertainty,
)
from harvestvs.servo.trajectories import (
    BlendedStart,
    StaticSetpoint,
    TabulatedTrajectory,
    offset_vector,
    spiral_from_image,
)
from harvestvs.sim.apples import StemBreaker
from harvestvs.sim.config import SceneConfig, eih_cam
from harvestvs.sim.holding import ArmHolder
from harvestvs.sim.motions import FruitMotion, MotionConfig, make_motion
from harvestvs.sim.rendered_sensor import make_sensor
from harvestvs.sim.scene import TARGET_APPLE, Orchard, build_orchard, camera_pose_world
from harvestvs.sim.sensors import MM_PER_M, FeatureSensor, SensorConfig
from harvestvs.transforms import Array, inv_T
from harvestvs.trials.metrics import compute_metrics
from harvestvs.trials.results import RunResult
from harvestvs.validation import FieldError, bounded, check_fields

ControllerName = Literal["hybrid", "paper", "reference", "oracle"]
CONTROLLERS: tuple[ControllerName, ...] = ("hybrid", "paper", "reference", "oracle")
"""What a run's ``controller`` may be (:class:`RunConfig`)."""


@dataclass(frozen=True)
class SpiralConfig:
    """The paper's cylindrical spiral of the apple centre's image (spec section 7)."""

    radius_px: float = bounded(30.0, ge=0, le=300)
    """Radius of the image circle [px]."""
    period_s: float = bounded(4.0, gt=0, le=3600)
    """Time per turn [s]."""
    depth_start_mm: float = bounded(550.0, gt=50, le=5000)
    """Desired depth of the apple centre at t = 0 [mm]."""
    depth_end_mm: float = bounded(300.0, gt=50, le=5000)
    """Desired depth at the end of the approach [mm]."""
    approach_s: float = bounded(12.0, gt=0, le=3600)
    """Duration of the quintic depth approach [s]."""
    start_offset_px: float = bounded(0.0, ge=-200, le=200)
    """The desired image starts this far [px] along u from where the apple is seen (0: on it)."""
    blend_s: float = bounded(1.0, ge=0, le=60)
    """Time [s] over which the start offset (and any mismatch between the first image and the spiral) fades out."""

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class RunConfig:
    """Everything one closed-loop run needs; a pure value (the run directory stores it)."""

    controller: ControllerName = "hybrid"
    """Which controller servoes: ``hybrid`` (the default: the paper's control law and gradient laws with the Kalman identification), ``paper``
    (the paper's method as published: the same without the identification), ``reference`` (eye-in-hand only, the
    paper's comparison) or ``oracle`` (the hybrid with the true parameters, not adapting: an upper bound)."""
    seed: int = bounded(0, ge=0, le=2**31 - 1)
    """Seed of the initial estimates and the sensor noise; also of the scene layout unless ``scene.seed`` is set."""
    duration: float = bounded(20.0, ge=0.01, le=3600)
    """Simulated time [s]."""
    trajectory: Literal["spiral", "static"] = "spiral"
    """The desired image: ``spiral`` (the paper's cylindrical spiral onto the apple) or ``static`` (the first image)."""
    spiral: SpiralConfig = field(default_factory=SpiralConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    gains: ControllerConfig = field(default_factory=ControllerConfig)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    scene: SceneConfig = field(default_factory=lambda: SceneConfig(apples_per_tree=2))
    log_every: int = bounded(10, ge=1, le=100_000)
    """Log one sample every this many control steps."""
    steady_from: float = bounded(5.0, ge=0, le=3600)
    """Steady-state metrics use samples with ``t >= steady_from`` [s] (must be before ``duration``)."""
    converge_px: float = bounded(5.0, gt=0, le=1000)
    """``convergence_time_s``: the first time after which the 1 s moving RMS image error stays below this [px]."""

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise FieldError(
                "RunConfig", "controller", f"must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}"
            )
        if self.trajectory not in ("spiral", "static"):
            raise FieldError("RunConfig", "trajectory", f"must be spiral or static, got {self.trajectory!r}")
        check_fields(self)
        if self.steady_from >= self.duration:
            raise FieldError(
                "RunConfig",
                "steady_from",
                f"must be before the end of the run (duration {self.duration:g} s), got {self.steady_from:g}; "
                "set it too (e.g. --set steady_from=0.5)",
            )
        if self.log_every * self.gains.dt > self.duration:
            raise FieldError(
                "RunConfig", "log_every", f"logs less than one sample in {self.duration:g} s, got {self.log_every}"
            )
        if self.sensor.rate_hz * self.gains.dt > 1.0 + 1e-9:
            raise FieldError(
                "RunConfig",
                "sensor.rate_hz",
                f"must be at most the control rate {1 / self.gains.dt:g} Hz, got {self.sensor.rate_hz:g}",
            )
        if abs(self.scene.timestep - self.gains.dt) > 1e-12:
            raise FieldError(
                "RunConfig",
                "scene.timestep",
                f"must equal the control period gains.dt = {self.gains.dt:g} s, got {self.scene.timestep:g}",
            )

    @property
    def scene_seed(self) -> int:
        """The scene layout seed actually used: ``scene.seed`` if set, else ``seed``."""
        return self.seed if self.scene.seed is None else self.scene.seed


def true_cameras(orchard: Orchard, data: mujoco.MjData, arm: int) -> tuple[RGBDCamera, RGBDCamera]:
    """Arm ``arm``'s eye-in-hand camera (T_e_c) and the fixed camera in that arm's base frame (T_b_f), depth in mm."""
    eih = orchard.camera(eih_cam(arm)).model
    T_w_b = orchard.T_world_base(data, arm)
    T_b_f = inv_T(T_w_b) @ camera_pose_world(orchard, data, "fixed_cam")
    fixed = orchard.camera("fixed_cam").model
    return (
        RGBDCamera(eih.intrinsics, MM_PER_M, np.asarray(eih.T_parent_cam)),
        RGBDCamera(fixed.intrinsics, MM_PER_M, T_b_f),
    )


@dataclass
class Rig:
    """Everything one run wires together: scene -> sensor -> estimator -> controller -> torques -> physics."""

    orchard: Orchard
    data: mujoco.MjData
    calibration: Calibration
    """What the controller believes about the cameras and the arm (the truth for the oracle)."""
    ctrl: HybridController | ReferenceController
    sensor: FeatureSensor
    estimator: Estimator
    motion: FruitMotion
    holder: ArmHolder
    breaker: StemBreaker
    traj: TabulatedTrajectory
    approach_end: float | None
    qadr: Array
    vadr: Array
    act: Array


def desired_trajectory(cfg: RunConfig, camera: RGBDCamera, y0: Array) -> tuple[TabulatedTrajectory, float | None]:
    """The desired image from the first measured image ``y0`` and the controller's *estimated* eye-in-hand
    camera (no ground truth), tabulated at the control rate; and the end of the approach [s]."""
    sp = cfg.spiral
    traj: Any
    if cfg.trajectory == "spiral":
        traj = spiral_from_image(
            camera, y0, sp.radius_px, sp.period_s, sp.depth_start_mm, sp.depth_end_mm, sp.approach_s,
            sp.start_offset_px, sp.blend_s,
        )  # fmt: skip
        approach_end: float | None = sp.approach_s
    else:
        traj = BlendedStart(StaticSetpoint(y0), offset_vector(sp.start_offset_px), sp.blend_s)
        approach_end = None
    return TabulatedTrajectory.sample(traj, cfg.gains.dt, cfg.duration), approach_end


START_LOOKS = 10
"""Looks the eye-in-hand camera takes at the start, while the arm holds, for a first image of all three markers:
a real camera's frame may be lost or have a depth hole on a marker (the RealSense preset: 5 of seeds 0-149 in the
first look), a lab takes the next frame; in none of 10 the markers are not in view."""


def first_look(sensor: FeatureSensor, data: mujoco.MjData, looks: int = START_LOOKS) -> Array | None:
    """The first of up to ``looks`` noisy eye-in-hand images with all three markers (9,), or None."""
    for _ in range(looks):
        y0, _ = sensor.snapshot(data)
        if y0 is not None:
            return y0
    return None


def build(cfg: RunConfig, laws: Mapping[str, type] | None = None) -> Rig:
    """Build the orchard, the controller from perturbed estimates, the sensor, the estimator and the desired image.
    ``laws``: a user's adaptive-law classes for the controller (``{"kinematic": MyLaw}``, ``examples/custom_law.py``)."""
    orchard = build_orchard(replace(cfg.scene, seed=cfg.scene_seed), markers=cfg.sensor.feature_kind == "markers")
    m = orchard.model
    data = orchard.make_data()
    rng = np.random.default_rng(cfg.seed)
    arm = cfg.scene.target_arm  # it servos on the scene's target apple; the other arm is held where it is
    eih_true, fixed_true = true_cameras(orchard, data, arm)
    kind: Literal["hybrid", "reference"] = "reference" if cfg.controller == "reference" else "hybrid"
    cal = believed_calibration(cfg.controller, eih_true, fixed_true, cfg.uncertainty, rng)
    est, gains = initial_estimates(cfg.controller, cal, cfg.uncertainty, cfg.gains, rng)
    ctrl, estimator = build_servo(kind, cal, est, cfg.sensor.camera, gains, cfg.estimator, laws)
    sensor = make_sensor(
        orchard, arm, TARGET_APPLE, cfg.sensor, np.random.default_rng(cfg.seed + 10_000), believed=(cal.eih, cal.fixed)
    )
    y0 = first_look(sensor, data)
    if y0 is None:
        sensor.close()
        raise ValueError(
            f"the eye-in-hand camera does not see the target's three markers at the start (in none of {START_LOOKS} "
            "looks: out of view or hidden behind leaves; set scene.arm_q0 or scene.approach_distance, or pick another scene seed)"
        )
    _, yf_true, _ = sensor.true_projection(data)  # a set-up check of the scene's geometry (not the robot's loop)
    if kind == "hybrid" and not np.all(sensor.fixed.in_image(yf_true.reshape(3, 3))):
        sensor.close()
        raise ValueError(
            "the fixed camera does not see the target's three markers at the start (aim it with "
            "scene.fixed_cam_target; a left-arm run, scene.target_arm = 0, mirrors it to x < 0)"
        )
    traj, approach_end = desired_trajectory(cfg, cal.eih, y0)
    names = orchard.arms[arm]
    return Rig(
        orchard, data, cal, ctrl, sensor, estimator,
        make_motion(orchard, TARGET_APPLE, cfg.motion), ArmHolder(orchard, 1 - arm), StemBreaker(orchard), traj,
        approach_end,
        np.array([m.joint(j).qposadr[0] for j in names.joints]),
        np.array([m.joint(j).dofadr[0] for j in names.joints]),
        np.array([m.actuator(a).id for a in names.actuators]),
    )  # fmt: skip


LOGGED = (
    "t", "y", "y_d", "y_hat", "y_f", "y_f_hat", "tau", "q", "dq", "saturated", "cond_Q", "V", "features_ok",
    "in_image", "theta_norms", "adapting", "target_box",
)  # fmt: skip
"""Time series of a run (``trajectory.npz``): true images ``y``, ``y_f``; what the controller saw ``y_hat``,
``y_f_hat``; desired ``y_d``; torques, joints and the controller's diagnostics; ``target_box`` (8,) the
detected target's box in the last eye-in-hand and fixed frame (NaN without a detector)."""


class StageTimes:
    """Wall time [s] per stage of the loop, accumulated by :func:`simulate` when given one (``benchmarks/``); a subclass
    names other stages (``STAGES``)."""

    STAGES: tuple[str, ...] = ("scene", "sensor+estimator", "controller", "physics", "breaker", "logging")

    def __init__(self) -> None:
        self.total = dict.fromkeys(self.STAGES, 0.0)
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.total[stage] += now - self._t
        self._t = now


def _as_slice(idx: Array) -> slice | Array:
    """Consecutive indices as a slice (cheaper to index with than the index array)."""
    i = np.asarray(idx)
    return slice(int(i[0]), int(i[-1]) + 1) if len(i) and np.array_equal(i, np.arange(i[0], i[0] + len(i))) else i


def simulate(
    rig: Rig,
    cfg: RunConfig,
    progress: Callable[[float], None] | None = None,
    recorder: Any = None,
    video_every: int = 1,
    hook: Callable[[Orchard, mujoco.MjData, float, Array], bool | None] | None = None,
    clock: StageTimes | None = None,
) -> tuple[dict[str, Array], int, int]:
    """Step the rig for ``cfg.duration``; returns the logged series, the saturated steps and the steps taken.
    ``clock`` (optional) accumulates the wall time of each stage."""
    data, m = rig.data, rig.orchard.model
    dt = cfg.gains.dt
    n_steps = round(cfg.duration / dt)
    log: dict[str, list[Any]] = {k: [] for k in (*LOGGED, "truth") if k not in ("y", "y_f", "in_image")}
    sat_count = 0
    dy_hat = None
    # views of the arm's joints and actuators in MjData where their addresses are consecutive (its buffers never
    # move); otherwise indexed at every step
    qs, vs, act, qpos = _as_slice(rig.qadr), _as_slice(rig.vadr), _as_slice(rig.act), data.qpos
    views = isinstance(qs, slice) and isinstance(vs, slice)
    q_arm, dq_arm = data.qpos[qs], data.qvel[vs]
    tau_arm = data.ctrl[act] if isinstance(act, slice) else None
    motion, sensor, estimator, traj, ctrl, holder, breaker = (
        rig.motion, rig.sensor, rig.estimator, rig.traj, rig.ctrl, rig.holder, rig.breaker
    )  # fmt: skip
    for k in range(n_steps + 1):
        t = k * dt
        motion.apply(data, t)
        if clock is not None:
            clock.lap("scene")
        frame = sensor.update(data, t)
        if views:
            obs = estimator.update(t, q_arm.copy(), dq_arm.copy(), frame, dy_hat)
        else:
            obs = estimator.update(t, data.qpos[qs], data.qvel[vs], frame, dy_hat)
        ref = traj(t)
        if clock is not None:
            clock.lap("sensor+estimator")
        cmd = ctrl.step(obs, ref)
        dy_hat = cmd.diag.dy_hat
        if tau_arm is not None:
            tau_arm[:] = cmd.tau
        else:
            data.ctrl[rig.act] = cmd.tau
        if clock is not None:
            clock.lap("controller")
        holder.apply(data)
        sat_count += cmd.diag.saturated
        if clock is not None:
            clock.lap("scene")
        if k % cfg.log_every == 0:
            for key, value in (
                ("t", t), ("truth", sensor.truth(data)), ("y_d", ref.y), ("y_hat", obs.y), ("y_f_hat", obs.y_f),
                ("tau", cmd.tau), ("q", obs.q), ("dq", obs.dq),
                ("saturated", cmd.diag.saturated), ("cond_Q", cmd.diag.cond_Q), ("V", cmd.diag.V),
                ("features_ok", cmd.diag.features_ok), ("theta_norms", cmd.diag.theta_norms),
                ("adapting", cmd.diag.adapting), ("target_box", sensor.boxes()),
            ):  # fmt: skip
                log[key].append(value)
            if progress is not None:
                progress(k / n_steps)
            if hook is not None and hook(rig.orchard, data, t, ref.y):
                break
        if recorder is not None and k % video_every == 0:
            y_v, yf_v = rig.sensor.true_features(data)
            recorder.frame(data, y_v, ref.y, yf_v, getattr(rig.sensor, "results", None))
        if clock is not None:
            clock.lap("logging")
        if k == n_steps:
            break
        mujoco.mj_step(m, data)
        if clock is not None:
            clock.lap("physics")
        breaker.update(data)
        if clock is not None:
            clock.lap("breaker")
        if not all_finite(qpos):
            break  # diverged: stop, keep what was logged
    # the true images of the logged states, projected now (the same projection as at the step, off the loop)
    projected = [sensor.true_projection_of(x) for x in log.pop("truth")]
    for i, key in enumerate(("y", "y_f", "in_image")):
        log[key] = [p[i] for p in projected]
    return {key: np.asarray(log[key], dtype=float) for key in LOGGED}, sat_count, k + 1


def summarize(rig: Rig, cfg: RunConfig, series: dict[str, Array], sat_count: int, steps: int) -> dict[str, Any]:
    """The run's metrics from its series and the controller's final estimates."""
    params = [
        p for p in (getattr(rig.ctrl, n, None) for n in ("theta_k", "theta_m", "theta_e", "theta_d")) if p is not None
    ]
    bounded = all(
        np.all(np.isfinite(p.theta)) and np.all(p.theta >= p.lo - 1e-9) and np.all(p.theta <= p.hi + 1e-9)
        for p in params
    )
    metrics = compute_metrics(
        series["t"], series["y"], series["y_d"], series["tau"], series["saturated"], series["cond_Q"], series["features_ok"],
        bounded, cfg.steady_from, rig.approach_end, cfg.converge_px, in_image=series["in_image"], q=series["q"],
    )  # fmt: skip
    metrics["saturation_fraction"] = sat_count / max(steps, 1)
    metrics["apple_detached"] = bool(not rig.breaker.attached(rig.data)[TARGET_APPLE])
    metrics["sim_time_s"] = float(series["t"][-1])
    ident = rig.ctrl.identifier  # the Kalman identification (gains.identify): how much it saw, how consistent it was
    metrics["identification_frames"] = 0 if ident is None else ident.frames
    metrics["identification_rejected"] = 0 if ident is None else ident.rejected
    metrics["identification_nis_mean"] = float("nan") if ident is None else ident.nis_mean
    return metrics


def run_closed_loop(
    cfg: RunConfig,
    progress: Callable[[float], None] | None = None,
    video: Path | None = None,
    video_fps: float = 10.0,
    hook: Callable[[Orchard, mujoco.MjData, float, Array], bool | None] | None = None,
    laws: Mapping[str, type] | None = None,
) -> RunResult:
    """Simulate one run: :func:`build`, :func:`simulate`, :func:`summarize`.

    ``progress`` (optional) is called with the fraction done; ``video`` writes an mp4; ``hook`` is
    called at every logged sample with ``(orchard, data, t, y_d)`` (e.g. a live viewer) and stops
    the run early by returning True; ``laws``: a user's adaptive-law classes (:func:`build`).
    """
    wall0 = time.perf_counter()
    rig = build(cfg, laws)
    recorder = None
    if video is not None:
        from harvestvs.trials.video import VideoRecorder

        recorder = VideoRecorder(rig.orchard, Path(video), fps=video_fps)
    try:
        series, sat_count, steps = simulate(
            rig, cfg, progress, recorder, max(1, round(1.0 / (video_fps * cfg.gains.dt))), hook
        )
    finally:
        rig.sensor.close()
        if recorder is not None:
            recorder.close()
    metrics = summarize(rig, cfg, series, sat_count, steps)
    metrics["wall_time_s"] = time.perf_counter() - wall0
    return RunResult(cfg, series, metrics)
