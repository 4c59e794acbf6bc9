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
from harvestvs.validation import bounded, check_fields

MM_PER_M = 1000.0


@dataclass(frozen=True)
class SensorConfig:
    """The feature sensor of both cameras (see the module docstring)."""

    rate_hz: float = bounded(30.0, gt=0, le=1000)
    """Frame rate [Hz] of both cameras (at most the control rate)."""
    latency_frames: int = bounded(0, ge=0, le=100)
    """Frames between capture and availability."""
    pixel_noise: float = bounded(0.0, ge=0, le=50)
    """Standard deviation of the pixel coordinates [px]."""
    depth_noise: float = bounded(0.0, ge=0, le=100)
    """Depth noise coefficient: ``sigma_d = depth_noise * z^2`` [mm, z in m]."""
    dropout: float = bounded(0.0, ge=0, lt=1)
    """Probability that a frame is lost."""
    dyf_tau: float = bounded(0.05, ge=0, le=10)
    """Time constant [s] of the low-pass on the fixed camera's frame differences (``dy_f``)."""
    margin_px: float = bounded(2.0, ge=0, le=200)
    """A feature closer than this to the image border [px] counts as lost."""

    def __post_init__(self) -> None:
        check_fields(self)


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

    def _project(self, data: mujoco.MjData) -> list[tuple[Array | None, bool]]:
        """Per camera (eye-in-hand, fixed): the true (9,) projection (None behind the camera) and whether
        every feature lies inside the image (``margin_px`` from the border)."""
        pts = data.site_xpos[self.site_ids]
        out: list[tuple[Array | None, bool]] = []
        for name, cam in ((self.eih_name, self.eih), ("fixed_cam", self.fixed)):
            T = inv_T(camera_pose_world(self.orchard, data, name))
            x = pts @ T[:3, :3].T + T[:3, 3]
            if np.any(x[:, 2] <= cam.min_depth):
                out.append((None, False))
                continue
            y = cam.project(x)
            out.append((y.ravel(), bool(np.all(cam.in_image(y, self.cfg.margin_px)))))
        return out

    def true_projection(self, data: mujoco.MjData) -> tuple[Array, Array, bool]:
        """Noise-free ``(y, y_f, in_image)``: the projection wherever the points are in front of the
        cameras (NaN behind one), also outside the image, and whether all of them are inside both images."""
        (y, a), (yf, b) = self._project(data)
        nan = np.full(9, np.nan)
        return (nan if y is None else y), (nan if yf is None else yf), a and b

    def true_features(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        """Noise-free (y, y_f) of the current physics state; None where a feature is not visible."""
        (y, a), (yf, b) = self._project(data)
        return (y if a else None), (yf if b else None)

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
