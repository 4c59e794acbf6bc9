"""The loop of ``harvestvs drive``: arm and cameras in, the safety layer's torques out, one control period a turn.

    state  = arm.read()                                  joints [rad, rad/s] on the arm's clock
    pair   = cameras.poll(t)                             a capture of both cameras, or None
    frame  = perception.process(pair)                    features (u, v, d [mm]) per marker and camera
    obs    = estimator.update(t, q, dq, frame, dy_hat)   latency-compensated observation
    cmd    = controller.step(obs, desired(t - t0))       torques [N m] and the joint-velocity reference
    safe   = safety.filter(t, q, dq, cmd, frame age)     limits, watchdog, enable, hold / ramp / stop
    arm.send(safe.tau, safe.dq_r)                        returns at the end of the period

Before the first image with all three markers in both cameras (eye-in-hand only for the reference controller) the
safety layer is disabled and holds the arm; that image starts the desired spiral (``t0``) and enables it. The
eye-in-hand target is the detection nearest the image centre; the fixed camera's is the one nearest where the
nominal calibration projects it. A stop (Ctrl-C, :meth:`DriveLoop.request_stop`) holds, ramps down and brakes.
No MuJoCo here: the twin comes in through :class:`~harvestvs.hardware.interfaces.Arm` and
:class:`~harvestvs.hardware.interfaces.CameraSource`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvestvs.camera import features_valid
from harvestvs.estimation.estimator import Estimator
from harvestvs.estimation.frames import Frame
from harvestvs.hardware.interfaces import Arm, CameraSource
from harvestvs.hardware.safety import SafetyLayer
from harvestvs.perception.frames import FramePair
from harvestvs.perception.pair import PairPerception
from harvestvs.robot.kinematics import flange_pose
from harvestvs.servo.controller import HybridController, ReferenceController
from harvestvs.servo.estimates import Calibration
from harvestvs.servo.trajectories import ImageTrajectory, TabulatedTrajectory
from harvestvs.transforms import Array

STATES = ("disabled", "running", "hold", "ramp", "stopped")
"""The safety layer's states, as logged (``safety_state`` is the index)."""
LOGGED = ("t", "q", "dq", "tau_cmd", "tau", "y_hat", "y_d", "y_f_hat", "frame_age", "safety_state", "y_true")
"""The drive's time series (``trajectory.npz``): ``tau_cmd`` the controller's torques, ``tau`` what the safety
layer let through [N m]; ``y_true`` the true features where the twin knows them (NaN otherwise)."""


@dataclass
class Servo:
    """What the loop servoes with: the calibration it believes, the controller, the estimator, the perception, and
    a factory for the desired image from the first measured one (``desired(y0) -> trajectory``)."""

    calibration: Calibration
    ctrl: HybridController | ReferenceController
    estimator: Estimator
    perception: PairPerception
    desired: Callable[[Array], ImageTrajectory | TabulatedTrajectory]
    needs_fixed: bool = True


@dataclass
class DriveResult:
    """The logged series, the safety layer's events and worst values, and counters."""

    series: dict[str, Array]
    events: list[Any]
    metrics: dict[str, Any] = field(default_factory=dict)


def _fixed_hint(cal: Calibration, q: Array, y_eih: Array) -> tuple[float, float] | None:
    """Where the nominal calibration projects the eye-in-hand target's centroid into the fixed camera [px]."""
    rows = y_eih.reshape(3, 3)
    ok = np.all(np.isfinite(rows), axis=1) & (rows[:, 2] > 0)
    if not np.any(ok):
        return None
    x_c = cal.eih.back_project(rows[ok]).mean(axis=0)
    T_bc = flange_pose(q) @ np.asarray(cal.eih.T_parent_cam)
    x_b = T_bc[:3, :3] @ x_c + T_bc[:3, 3]
    try:
        y = cal.fixed.project_from_parent(x_b[None, :]).ravel()
    except ValueError:
        return None
    return float(y[0]), float(y[1])


class DriveLoop:
    """One drive (module docstring). ``truth(t)``: the true eye-in-hand features where a twin knows them;
    ``on_capture(pair)``: every capture as it arrives (a recorder)."""

    def __init__(
        self,
        arm: Arm,
        cameras: CameraSource,
        servo: Servo,
        safety: SafetyLayer,
        log_every: int = 10,
        truth: Callable[[], Array] | None = None,
        on_capture: Callable[[FramePair], None] | None = None,
    ) -> None:
        self.arm, self.cameras, self.servo, self.safety = arm, cameras, servo, safety
        self.log_every, self.truth, self.on_capture = log_every, truth, on_capture
        self.cmd_filter: Callable[[float, Array], Array] | None = None
        """Changes the controller's torques before the safety layer (fault injection)."""
        self.frame_filter: Callable[[float, Frame], Frame] | None = None
        """Changes a perceived frame before the estimator (fault injection)."""
        self._stop_asked = False
        self.t0: float | None = None
        self.frames = 0
        self.valid_frames = 0

    def request_stop(self) -> None:
        """Ask for the safety layer's stop (hold, ramp down, brake) at the next period; safe from a signal handler."""
        self._stop_asked = True

    def _hints(self, pair: FramePair, q: Array) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
        p = self.servo.perception
        eih_ok, fixed_ok = p.acquired
        h_eih = None
        if not eih_ok and pair.eih is not None:
            w, h = pair.eih.size
            h_eih = (w / 2.0, h / 2.0)
        h_fix = None
        res = p.results[0]
        if not fixed_ok and eih_ok and res is not None and res.target is not None:
            rows = res.markers.copy()
            rows[:, 2] *= 1000.0
            h_fix = _fixed_hint(self.servo.calibration, q, rows.ravel())
        return h_eih, h_fix

    def run(self, duration: float, progress: Callable[[float], None] | None = None) -> DriveResult:
        """Drive for ``duration`` [s] of the arm's clock (from its first read), or until the layer has stopped."""
        arm, sv, safety = self.arm, self.servo, self.safety
        log: dict[str, list[Any]] = {k: [] for k in LOGGED}
        dy_hat: Array | None = None
        last_valid = -math.inf
        traj: Any = None
        nan9 = np.full(9, np.nan)
        start = arm.read().t
        wall0 = time.perf_counter()
        n_steps = max(1, round(duration / arm.dt))
        extra = round((safety.cfg.hold_s + safety.cfg.ramp_s + 0.1) / arm.dt)  # room to stop after the end
        k = 0
        for k in range(n_steps + extra):
            st = arm.read()
            t = st.t - start
            if (k >= n_steps or self._stop_asked) and safety.state in ("disabled", "running"):
                safety.stop(t, "operator stop" if self._stop_asked else "end of the drive")
            if not st.ok:
                safety.fault(t, st.why or "the arm reports a stop")
            pair = self.cameras.poll(t)
            frame: Frame | None = None
            if pair is not None:
                if self.on_capture is not None:
                    self.on_capture(pair)
                self.frames += 1
                frame = sv.perception.process(pair, t, self._hints(pair, st.q), st.q)
                if self.frame_filter is not None:
                    frame = self.frame_filter(t, frame)
                if features_valid(frame.y) and (features_valid(frame.y_f) or not sv.needs_fixed):
                    last_valid = t
                    self.valid_frames += 1
                    if traj is None:  # the first whole image starts the spiral and enables the arm
                        traj, self.t0 = sv.desired(np.asarray(frame.y)), t
                        safety.enable(t)
            obs = sv.estimator.update(t, st.q, st.dq, frame, dy_hat)
            if traj is not None:
                ref = traj(t - (self.t0 or 0.0))
                cmd = sv.ctrl.step(obs, ref)
                dy_hat = cmd.diag.dy_hat
                tau_cmd, dq_r, y_d = cmd.tau, cmd.diag.dq_r, ref.y
            else:
                tau_cmd, dq_r, y_d = np.zeros(6), np.zeros(6), nan9
            if self.cmd_filter is not None:
                tau_cmd = self.cmd_filter(t, tau_cmd)
            safe = safety.filter(t, st.q, st.dq, tau_cmd, dq_r, t - last_valid)
            if safe.brake:
                arm.brake()
            arm.send(safe.tau, safe.dq_r)
            if k % self.log_every == 0:
                y_true = self.truth() if self.truth is not None else nan9
                for key, value in (
                    ("t", t), ("q", st.q), ("dq", st.dq), ("tau_cmd", tau_cmd), ("tau", safe.tau), ("y_hat", obs.y),
                    ("y_d", y_d), ("y_f_hat", obs.y_f if obs.y_f is not None else nan9),
                    ("frame_age", min(t - last_valid, 1e9)), ("safety_state", STATES.index(safe.state)),
                    ("y_true", y_true),
                ):  # fmt: skip
                    log[key].append(value)
                if progress is not None:
                    progress(min(1.0, k / n_steps))
            if safety.done:
                break
        wall = time.perf_counter() - wall0
        series = {key: np.asarray(v, dtype=float) for key, v in log.items()}
        return DriveResult(series, list(safety.events), self._metrics(series, k + 1, wall))

    def _metrics(self, s: dict[str, Array], steps: int, wall: float) -> dict[str, Any]:
        w = self.safety.worst
        running = s["safety_state"] == STATES.index("running")
        err = np.linalg.norm((s["y_hat"] - s["y_d"]).reshape(len(s["t"]), 3, 3)[..., :2], axis=-1)
        true_err = np.linalg.norm((s["y_true"] - s["y_d"]).reshape(len(s["t"]), 3, 3)[..., :2], axis=-1)
        sel = running & np.all(np.isfinite(true_err), axis=1)
        return {
            "steps": steps,
            "duration_s": float(s["t"][-1]) if len(s["t"]) else 0.0,
            "wall_time_s": wall,
            "real_time_factor": (steps * self.arm.dt) / wall if wall > 0 else float("nan"),
            "frames": self.frames,
            "valid_frames": self.valid_frames,
            "frames_dropped": int(self.cameras.dropped),
            "enabled_at_s": self.t0,
            "running_fraction": float(np.mean(running)) if len(running) else 0.0,
            "estimated_rms_px": float(np.sqrt(np.nanmean(err[running] ** 2))) if np.any(running) else float("nan"),
            "true_rms_px": float(np.sqrt(np.mean(true_err[sel] ** 2))) if np.any(sel) else float("nan"),
            "final_state": self.safety.state,
            "safety_events": len(self.safety.events),
            "worst_joint_to_limit_rad": w.joint_to_limit,
            "worst_speed_ratio": w.speed_ratio,
            "worst_torque_ratio": w.torque_ratio,
            "worst_torque_rate_ratio": w.torque_rate_ratio,
            "worst_outside_box_m": w.outside_box,
            "clipped_steps": w.clipped_steps,
            "overruns": int(getattr(self.arm, "overruns", 0)),
        }
