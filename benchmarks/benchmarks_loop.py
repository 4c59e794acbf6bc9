"""Benchmark rows for the controllers and the closed loop: controller step median [us], loop real-time factor."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from run import median_time  # type: ignore[import-not-found]


def rows(quick: bool) -> Iterator[tuple[str, float, str, str]]:
    sys.path.insert(0, "tests")
    from harvestvs.servo.controller import HybridController, Observation, ReferenceController
    from harvestvs.servo.estimates import initial_estimates
    from harvestvs.servo.laws import KinematicLaw
    from harvestvs.servo.trajectories import TrajectorySample
    from harvestvs.trials.closed_loop import RunConfig, run_closed_loop
    from servo_fixtures import make_setup  # type: ignore[import-not-found]

    rng = np.random.default_rng(0)
    s = make_setup(rng)
    y, y_f = s.measure(s.q0, s.points(0.0, np.zeros(3)))
    est = initial_estimates(s.eih, s.fixed, rng)
    obs = Observation(0.0, s.q0, np.full(6, 0.1), y, y_f, np.full(9, 5.0))
    ref = TrajectorySample(y + 5.0, np.ones(9), np.zeros(9))
    predicted = Observation(0.0, s.q0, np.full(6, 0.1), y, y_f, np.full(9, 5.0), predicted=True)
    same = {"kinematic": type("Kinematic", (KinematicLaw,), {})}  # a user's law: the readable step
    for name, ctrl, o in (
        ("hybrid", HybridController(est), obs),
        ("hybrid, between frames", HybridController(est), predicted),
        ("reference", ReferenceController(est), obs),
        ("hybrid, readable step", HybridController(est, **same), obs),
    ):
        ctrl.step(o, ref)
        t = median_time(lambda c=ctrl, o=o: c.step(o, ref), 300 if quick else 2000)
        note = (
            "target <= 25 us (hybrid)" if ctrl.compiled else "a user's law: the readable step the compiled one equals"
        )
        yield (f"controller step ({name}, 3 points, 6 joints)", 1e6 * t, "us/step", note)
    yield from estimator_rows(quick)
    yield from identification_rows(quick)
    duration = 5.0 if quick else 20.0
    # compiled kernels loaded (the frame path's too: the image laws adapt after the estimator's settle_s = 1 s)
    run_closed_loop(RunConfig(duration=1.5, steady_from=0.01, log_every=1))
    t0 = time.perf_counter()
    res = run_closed_loop(RunConfig(duration=duration, steady_from=1.0))
    wall = time.perf_counter() - t0
    yield (
        "closed loop, ideal 30 Hz sensor, circle",
        duration / wall,
        "x realtime",
        f"{duration:g} s sim incl. scene build; target >= 12x",
    )
    del res
    yield from stage_rows(duration)


def stage_rows(duration: float) -> Iterator[tuple[str, float, str, str]]:
    """Where a closed-loop step's time goes (one run, timed per stage), then the loop without the per-stage clock
    against the physics alone on the same scene, each ``duration`` simulated seconds, back to back."""
    import mujoco

    from harvestvs.trials.closed_loop import RunConfig, StageTimes, build, simulate

    cfg = RunConfig(duration=duration, steady_from=1.0)
    n = round(duration / cfg.gains.dt)
    rig = build(cfg)
    clock = StageTimes()
    t0 = time.perf_counter()
    simulate(rig, cfg, clock=clock)
    wall = time.perf_counter() - t0
    for stage, total in clock.total.items():
        yield (f"closed loop stage: {stage}", 1e6 * total / n, "us/step", f"{100 * total / wall:.0f} % of the loop")
    rig = build(cfg)
    t0 = time.perf_counter()
    simulate(rig, cfg)
    loop = time.perf_counter() - t0
    rig = build(cfg)
    m, d = rig.orchard.model, rig.data
    t0 = time.perf_counter()
    for k in range(n):
        rig.motion.apply(d, k * cfg.gains.dt)
        rig.holder.apply(d)
        mujoco.mj_step(m, d)
    alone = time.perf_counter() - t0
    yield (
        "closed loop (no stage clock)",
        1e6 * loop / n,
        "us/step",
        f"{duration:g} s sim: {duration / loop:.1f}x realtime",
    )
    yield ("physics alone (same scene, fruit motion, arm holder)", 1e6 * alone / n, "us/step", "")
    yield ("closed loop / physics alone", loop / alone, "x", f"{duration:g} s sim each; target <= 2x")


def _estimator_times(fruit: Any, quick: bool) -> tuple[float, float]:
    """Median time [s] of one estimator step between frames and of one at a frame, with fruit filter ``fruit``."""
    from harvestvs.estimation.estimator import EstimatorConfig, PredictingEstimator
    from harvestvs.estimation.frames import Frame

    est = PredictingEstimator(EstimatorConfig(), fruit, 1e-3)
    y = np.tile([320.0, 240.0, 500.0], 3)
    q, dq, dy_hat = np.zeros(6), np.zeros(6), np.ones(9)
    est.update(0.0, q, dq, Frame(0.0, 0.0, y, y + 1.0), dy_hat)
    clock = {"t": 0.0}

    def between() -> None:
        clock["t"] += 1e-3
        est.update(clock["t"], q, dq, None, dy_hat)

    def at_frame() -> None:
        clock["t"] += 1e-3
        est.update(clock["t"], q, dq, Frame(clock["t"] - 0.033, clock["t"], y, y + 1.0), dy_hat)

    n = 500 if quick else 5000
    return median_time(between, n), median_time(at_frame, n // 10)


def estimator_rows(quick: bool) -> Iterator[tuple[str, float, str, str]]:
    """The estimator between camera and controller: per control step between frames, and at a frame, with the
    default fruit filter (``imm`` with its bank of harmonic models, ``estimator.swing_bank_hz``), with the calm and
    swinging models alone, and with the one-model one (``cv``)."""
    from harvestvs.camera import Intrinsics, RGBDCamera
    from harvestvs.estimation.estimator import SWING_BANK_HZ, EstimatorConfig
    from harvestvs.estimation.factory import fruit_filter_for
    from harvestvs.sim.sensors import MM_PER_M, SensorConfig

    # the filters of a RealSense-preset run (its noise, common velocity) on a nominal fixed camera
    sensor, camera = SensorConfig(preset="realsense_d435"), RGBDCamera(Intrinsics(), MM_PER_M)
    configs = {
        f"imm, {len(SWING_BANK_HZ)} harmonic": EstimatorConfig(common_velocity=True),
        "imm, no bank": EstimatorConfig(swing_bank_hz=(), common_velocity=True),
        "cv": EstimatorConfig(fruit_model="cv", common_velocity=True),
    }
    filters = {name: fruit_filter_for(est, camera, sensor.camera) for name, est in configs.items()}
    for name, fruit in filters.items():
        t_between, t_frame = _estimator_times(fruit, quick)
        yield (f"estimator step between frames (predict, {name})", 1e6 * t_between, "us/step", "")
        yield (f"estimator step at a frame ({name} update)", 1e6 * t_frame, "us/step", "30 of 1000 steps at 30 Hz")
        yield (f"estimator, mean per control step at 30 Hz ({name})", 1e6 * (0.97 * t_between + 0.03 * t_frame),
               "us/step", "target <= 10 us")  # fmt: skip


def identification_rows(quick: bool) -> Iterator[tuple[str, float, str, str]]:
    """The Kalman identification of the image laws' parameters (``gains.identify``), once per frame: its time at a
    frame (the hybrid's 198 parameters) and that spread over the control steps at 30 Hz."""
    from harvestvs.servo.controller import HybridController, Measurement
    from harvestvs.servo.estimates import initial_estimates
    from servo_fixtures import joint_path, make_setup  # type: ignore[import-not-found]

    s = make_setup(np.random.default_rng(0))
    est = initial_estimates(s.eih, s.fixed, np.random.default_rng(1))
    motion = np.array([0.03, -0.02, 0.02])
    frames = []
    for k in range(120 if quick else 600):
        t = k / 30
        q = joint_path(t, s.q0)
        y, y_f = s.measure(q, s.points(t, motion))
        frames.append(Measurement(t, q, np.zeros(6), y, y_f, np.zeros(9)))
    for name, make in (("hybrid, 198 parameters", HybridController),):
        best = np.inf
        for _ in range(3):
            ctrl = make(est)
            ctrl._identify(frames[0], True)  # compiled kernels loaded
            ctrl.identifier.reset()
            t0 = time.perf_counter()
            for m in frames:
                ctrl._identify(m, True)
            best = min(best, (time.perf_counter() - t0) / len(frames))
        yield (f"identification at a frame ({name})", 1e6 * best, "us/frame", "gains.identify = true")
        yield (f"identification, mean per control step at 30 Hz ({name})", 1e6 * best * 30 / 1000, "us/step", "")
