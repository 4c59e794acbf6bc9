"""Ideal feature sensor: the three marker sites projected through the true camera models.

Frames arrive at ``rate_hz`` and are held (zero-order hold) between frames; ``latency_frames``
delays them; pixel noise is Gaussian (``pixel_noise`` [px]); depth noise grows with distance,
``sigma_d = depth_noise * z^2`` [mm, z in m] like a stereo camera; ``dropout`` is the chance
that a frame is lost. A feature that leaves the image or goes behind a camera makes the frame
invalid. ``dy_f`` is estimated from frame differences through a first-order low-pass
(``dyf_tau`` [s]); no ground-truth velocity reaches the controller. Depth is in millimetres.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.sim.scene import Orchard, camera_pose_world
from harvestvs.transforms import Array, inv_T

MM_PER_M = 1000.0


@dataclass(frozen=True)
class SensorConfig:
    rate_hz: float = 30.0
    latency_frames: int = 0
    pixel_noise: float = 0.0
    depth_noise: float = 0.0
    dropout: float = 0.0
    dyf_tau: float = 0.05
    margin_px: float = 2.0

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"SensorConfig.rate_hz must be positive, got {self.rate_hz}")
        if self.latency_frames < 0 or self.pixel_noise < 0 or self.depth_noise < 0 or self.dyf_tau < 0:
            raise ValueError("SensorConfig latency, noise and filter constants must be non-negative")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"SensorConfig.dropout must be in [0, 1), got {self.dropout}")


@dataclass(frozen=True)
class FeatureFrame:
    """One sensor output: features (9,) of both cameras [px, px, mm], ``dy_f`` (9,), validity, time [s]."""

    t: float
    y: Array
    y_f: Array
    dy_f: Array
    valid: bool


def _mm(cam: RGBDCamera) -> RGBDCamera:
    return RGBDCamera(cam.intrinsics, MM_PER_M, np.asarray(cam.T_parent_cam), cam.min_depth)


class FeatureSensor:
    """Samples the target apple's three markers in the eye-in-hand camera of ``arm`` and in the fixed camera."""

    def __init__(self, orchard: Orchard, arm: int, apple: int, cfg: SensorConfig, rng: np.random.Generator) -> None:
        self.orchard = orchard
        self.cfg = cfg
        self.rng = rng
        self.eih_name = f"{('left_', 'right_')[arm]}eih_cam"
        self.eih = _mm(orchard.camera(self.eih_name).model)
        self.fixed = _mm(orchard.camera("fixed_cam").model)
        self.site_ids = [orchard.model.site(s).id for s in orchard.apples[apple].features]
        self.period = 1.0 / cfg.rate_hz
        self._next = 0.0
        self._queue: deque[tuple[float, Array | None, Array | None]] = deque()
        self._prev_yf: tuple[float, Array] | None = None
        self._dyf = np.zeros(9)
        nan = np.full(9, np.nan)
        self.frame = FeatureFrame(-1.0, nan, nan, np.zeros(9), False)

    def true_features(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        """Noise-free (y, y_f) of the current physics state; None where a feature is not visible."""
        pts = data.site_xpos[self.site_ids]
        out: list[Array | None] = []
        for name, cam in ((self.eih_name, self.eih), ("fixed_cam", self.fixed)):
            T = inv_T(camera_pose_world(self.orchard, data, name))
            x = pts @ T[:3, :3].T + T[:3, 3]
            if np.any(x[:, 2] <= cam.min_depth):
                out.append(None)
                continue
            y = cam.project(x)
            out.append(y.ravel() if np.all(cam.in_image(y, self.cfg.margin_px)) else None)
        return out[0], out[1]

    def _noisy(self, y: Array) -> Array:
        cfg = self.cfg
        y = y.copy()
        if cfg.pixel_noise > 0:
            y[0::3] += self.rng.normal(0, cfg.pixel_noise, 3)
            y[1::3] += self.rng.normal(0, cfg.pixel_noise, 3)
        if cfg.depth_noise > 0:
            z = y[2::3] / MM_PER_M
            y[2::3] += self.rng.normal(0, 1, 3) * cfg.depth_noise * z**2
        return y

    def update(self, data: mujoco.MjData, t: float) -> FeatureFrame:
        """Advance to time ``t`` [s]; takes a frame when one is due. Returns the current (held) output."""
        if t + 1e-9 < self._next:
            return self.frame
        self._next += self.period
        y, yf = self.true_features(data)
        if self.cfg.dropout > 0 and self.rng.random() < self.cfg.dropout:
            y = yf = None
        if y is not None and yf is not None:
            y, yf = self._noisy(y), self._noisy(yf)
        self._queue.append((t, y, yf))
        if len(self._queue) <= self.cfg.latency_frames:
            return self.frame
        tf, y, yf = self._queue.popleft()
        if y is None or yf is None:
            self.frame = FeatureFrame(tf, np.full(9, np.nan), np.full(9, np.nan), self._dyf.copy(), False)
            return self.frame
        if self._prev_yf is not None and tf > self._prev_yf[0]:
            dt = tf - self._prev_yf[0]
            raw = (yf - self._prev_yf[1]) / dt
            alpha = dt / (self.cfg.dyf_tau + dt)
            self._dyf = self._dyf + alpha * (raw - self._dyf)
        self._prev_yf = (tf, yf)
        self.frame = FeatureFrame(tf, y, yf, self._dyf.copy(), True)
        return self.frame
