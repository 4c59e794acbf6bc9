"""The closed loop in the orchard: scene -> sensor -> controller -> torques -> physics.

One arm (``right_``) servos on the target apple while the other holds its pose under
gravity-compensated PD. Control at ``1/dt`` (1 kHz), physics at the same step; the sensor runs at
its own rate with zero-order hold. Initial estimates come from perturbed physical parameters
(spec section 7), seeded by ``seed``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import mujoco
import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.experiments.metrics import compute_metrics
from harvestvs.servo.controller import ControllerConfig, Observation, make_controller
from harvestvs.servo.estimates import Uncertainty, initial_estimates, pack_estimates
from harvestvs.servo.trajectories import SpiralTrajectory, StaticSetpoint, TabulatedTrajectory
from harvestvs.sim.apples import StemBreaker
from harvestvs.sim.config import SceneConfig
from harvestvs.sim.holding import ArmHolder
from harvestvs.sim.motions import MotionConfig, make_motion
from harvestvs.sim.scene import Orchard, build_orchard, camera_pose_world
from harvestvs.sim.sensors import MM_PER_M, FeatureSensor, SensorConfig
from harvestvs.transforms import Array, inv_T
from harvestvs.validation import FieldError, bounded, check_fields

ARM = 1  # the right arm servos
TARGET = 0  # apple 0 is the target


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

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class RunConfig:
    """Everything one closed-loop run needs; a pure value (the run directory stores it)."""

    controller: Literal["hybrid", "reference", "oracle"] = "hybrid"
    seed: int = bounded(0, ge=0, le=2**31 - 1)
    """Seed of the initial estimates and the sensor noise; also of the scene layout unless ``scene.seed`` is set."""
    duration: float = bounded(20.0, ge=0.01, le=3600)
    """Simulated time [s]."""
    trajectory: Literal["spiral", "static"] = "spiral"
    spiral: SpiralConfig = field(default_factory=SpiralConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    gains: ControllerConfig = field(default_factory=ControllerConfig)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    scene: SceneConfig = field(default_factory=lambda: SceneConfig(apples_per_tree=2))
    log_every: int = bounded(10, ge=1, le=100_000)
    """Log one sample every this many control steps."""
    steady_from: float = bounded(5.0, ge=0, le=3600)
    """Steady-state metrics use samples with ``t >= steady_from`` [s] (must be before ``duration``)."""

    def __post_init__(self) -> None:
        if self.controller not in ("hybrid", "reference", "oracle"):
            raise FieldError("RunConfig", "controller", f"must be hybrid, reference or oracle, got {self.controller!r}")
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


@dataclass
class RunResult:
    """Time series (one row per logged sample) and metrics of one run."""

    config: RunConfig
    series: dict[str, Array]
    metrics: dict[str, Any]


def true_cameras(orchard: Orchard, data: mujoco.MjData) -> tuple[RGBDCamera, RGBDCamera]:
    """The servoing arm's eye-in-hand camera (T_e_c) and the fixed camera in that arm's base frame (T_b_f), depth in mm."""
    eih = orchard.camera("right_eih_cam").model
    T_w_b = orchard.T_world_base(data, ARM)
    T_b_f = inv_T(T_w_b) @ camera_pose_world(orchard, data, "fixed_cam")
    fixed = orchard.camera("fixed_cam").model
    return (
        RGBDCamera(eih.intrinsics, MM_PER_M, np.asarray(eih.T_parent_cam)),
        RGBDCamera(fixed.intrinsics, MM_PER_M, T_b_f),
    )


def _offsets_in_camera(orchard: Orchard, data: mujoco.MjData) -> Array:
    """Feature points relative to the apple centre in the eye-in-hand optical frame [m] (teach-by-showing)."""
    T = inv_T(camera_pose_world(orchard, data, "right_eih_cam"))
    apple = orchard.apples[TARGET]
    pts = data.site_xpos[[orchard.model.site(s).id for s in apple.features]]
    centre = data.body(apple.body).xpos
    return (pts - centre) @ T[:3, :3].T


def run_closed_loop(
    cfg: RunConfig,
    progress: Any = None,
    video: Path | None = None,
    video_fps: float = 10.0,
    hook: Callable[[Orchard, mujoco.MjData, float, Array], bool | None] | None = None,
) -> RunResult:
    """Simulate one run.

    ``progress`` (optional) is called with the fraction done; ``video`` writes an mp4; ``hook`` is
    called at every logged sample with ``(orchard, data, t, y_d)`` (e.g. a live viewer) and stops
    the run early by returning True.
    """
    wall0 = time.perf_counter()
    scene = replace(cfg.scene, seed=cfg.scene_seed)
    orchard = build_orchard(scene)
    m = orchard.model
    data = orchard.make_data()
    rng = np.random.default_rng(cfg.seed)
    eih_true, fixed_true = true_cameras(orchard, data)
    if cfg.controller == "oracle":
        est = pack_estimates(eih_true, fixed_true)
        gains = replace(cfg.gains, adapt=False)
        ctrl = make_controller("hybrid", est, gains)
    else:
        est = initial_estimates(eih_true, fixed_true, rng, unc=cfg.uncertainty)
        ctrl = make_controller(cfg.controller, est, cfg.gains)
    sensor = FeatureSensor(orchard, ARM, TARGET, cfg.sensor, np.random.default_rng(cfg.seed + 10_000))
    motion = make_motion(orchard, TARGET, cfg.motion)
    holder = ArmHolder(orchard, 0)
    breaker = StemBreaker(orchard)
    names = orchard.arms[ARM]
    qadr = np.array([m.joint(j).qposadr[0] for j in names.joints])
    vadr = np.array([m.joint(j).dofadr[0] for j in names.joints])
    act = np.array([m.actuator(a).id for a in names.actuators])

    if cfg.trajectory == "spiral":
        sp = cfg.spiral
        traj: Any = SpiralTrajectory(
            eih_true,
            _offsets_in_camera(orchard, data),
            sp.radius_px,
            sp.period_s,
            sp.depth_start_mm,
            sp.depth_end_mm,
            sp.approach_s,
        )
        approach_end = sp.approach_s
    else:
        y0, _ = sensor.true_features(data)
        if y0 is None:
            raise ValueError("the target's features are not visible at the start")
        traj = StaticSetpoint(y0)
        approach_end = None

    recorder = None
    if video is not None:
        from harvestvs.experiments.video import VideoRecorder

        recorder = VideoRecorder(orchard, Path(video), fps=video_fps)
    dt = cfg.gains.dt
    traj = TabulatedTrajectory.sample(traj, dt, cfg.duration)
    video_every = max(1, round(1.0 / (video_fps * dt)))
    if abs(m.opt.timestep - dt) > 1e-12:
        raise ValueError(f"physics step {m.opt.timestep} s must equal the control period {dt} s")
    n_steps = round(cfg.duration / dt)
    log: dict[str, list[Any]] = {
        k: []
        for k in (
            "t",
            "y",
            "y_d",
            "y_meas",
            "y_f",
            "tau",
            "q",
            "dq",
            "saturated",
            "cond_Q",
            "V",
            "features_ok",
            "in_image",
            "theta_norms",
            "adapting",
        )
    }
    sat_count = 0
    for k in range(n_steps + 1):
        t = k * dt
        motion.apply(data, t)
        frame = sensor.update(data, t)
        obs = Observation(
            t, data.qpos[qadr].copy(), data.qvel[vadr].copy(), frame.y, frame.y_f, frame.dy_f, frame.valid
        )
        ref = traj(t)
        cmd = ctrl.step(obs, ref)
        data.ctrl[act] = cmd.tau
        holder.apply(data)
        sat_count += cmd.diag.saturated
        if k % cfg.log_every == 0:
            y_true, yf_true, in_image = sensor.true_projection(data)
            log["t"].append(t)
            log["y"].append(y_true)
            log["y_d"].append(ref.y)
            log["y_meas"].append(frame.y)
            log["y_f"].append(yf_true)
            log["in_image"].append(in_image)
            log["tau"].append(cmd.tau)
            log["q"].append(obs.q)
            log["dq"].append(obs.dq)
            log["saturated"].append(cmd.diag.saturated)
            log["cond_Q"].append(cmd.diag.cond_Q)
            log["V"].append(cmd.diag.V)
            log["features_ok"].append(cmd.diag.features_ok)
            log["theta_norms"].append(cmd.diag.theta_norms)
            log["adapting"].append(cmd.diag.adapting)
            if progress is not None:
                progress(k / n_steps)
        if hook is not None and k % cfg.log_every == 0 and hook(orchard, data, t, ref.y):
            break
        if recorder is not None and k % video_every == 0:
            y_v, yf_v = sensor.true_features(data)
            recorder.frame(data, y_v, ref.y, yf_v)
        if k == n_steps:
            break
        mujoco.mj_step(m, data)
        breaker.update(data)
        if not np.all(np.isfinite(data.qpos)):
            break  # diverged: stop, keep what was logged
    if recorder is not None:
        recorder.close()
    series = {key: np.asarray(v, dtype=float) for key, v in log.items()}
    params = [
        p for p in (getattr(ctrl, n, None) for n in ("theta_k", "theta_m", "theta_e", "theta_d")) if p is not None
    ]
    bounded = all(
        np.all(np.isfinite(p.theta)) and np.all(p.theta >= p.lo - 1e-9) and np.all(p.theta <= p.hi + 1e-9)
        for p in params
    )
    metrics = compute_metrics(
        series["t"], series["y"], series["y_d"], series["tau"], series["saturated"], series["cond_Q"], series["features_ok"],
        bounded, cfg.steady_from, approach_end, in_image=series["in_image"], q=series["q"],
    )  # fmt: skip
    metrics["saturation_fraction"] = sat_count / (n_steps + 1)
    metrics["apple_detached"] = bool(not breaker.attached(data)[TARGET])
    metrics["sim_time_s"] = float(series["t"][-1])
    metrics["wall_time_s"] = time.perf_counter() - wall0
    return RunResult(cfg, series, metrics)
