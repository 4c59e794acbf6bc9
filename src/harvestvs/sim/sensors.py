"""Feature sensor: the target's three feature points projected through the true camera models, as a camera sees
them (the marker sites, or the plain apple's own points: ``features``, :mod:`harvestvs.sim.apple_truth`).

Frames are captured at ``rate_hz`` (capture times jittered by ``jitter_s``), delivered
``latency_frames`` frames later with their capture timestamp, lost with probability ``dropout``
(in bursts of mean length ``dropout_burst`` frames), and noisy: Gaussian pixel noise
(``pixel_noise`` [px]) and stereo depth noise ``sigma_d = depth_noise * z^2`` [mm, z in m]; a
marker's depth is missing (a depth hole, the camera's features lost for that frame) with probability
``depth_holes``. A feature that leaves the image or goes behind a camera is lost. The sensor only
emits frames; what the controller sees between them is the estimator's business
(:mod:`harvestvs.estimation`). Depth is in millimetres.

``preset`` names a real camera; each part stays settable and overrides it
(``--set sensor.preset="realsense_d435" --set sensor.latency_frames=2``).

``source`` picks where the features come from: ``projected`` (above; for controller studies) or
``rendered`` (:mod:`harvestvs.sim.rendered_sensor`: render both cameras, stereo noise and holes on the
depth *image*, sensor noise on the colour image, detect, track, extract the markers). With
``rendered`` the image is the noise source, so ``pixel_noise`` does not apply (setting it is an error)
and ``depth_holes`` is the fraction of depth-image blocks without depth.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Literal

import mujoco
import numpy as np
from numba import njit

from harvestvs.camera import CameraSpec, RGBDCamera, features_valid
from harvestvs.estimation.frames import Frame
from harvestvs.perception.registry import DETECTORS, DetectorName
from harvestvs.sim.apple_truth import AppleTruth
from harvestvs.sim.config import eih_cam
from harvestvs.sim.scene import R_MJ_CV, Orchard
from harvestvs.transforms import Array
from harvestvs.validation import FieldError, bounded, check_fields

MM_PER_M = 1000.0

SensorPreset = Literal["ideal", "realsense_d435"]


@dataclass(frozen=True)
class SensorModel:
    """Concrete sensor parameters (a preset with the config's overrides applied); units as in :class:`SensorConfig`."""

    latency_frames: int = 0
    pixel_noise: float = 0.0
    depth_noise: float = 0.0
    dropout: float = 0.0
    dropout_burst: float = 1.0
    jitter_s: float = 0.0
    depth_holes: float = 0.0
    image_noise: float = 0.0


D435_DEPTH_FX = 383.0
"""Focal length [px] of a D435 depth stream at 640x480 (typical factory calibration; 87 deg horizontal FOV)."""
D435_BASELINE_MM = 50.0
"""Stereo baseline [mm] (Intel RealSense D400 datasheet)."""
D435_SUBPIXEL = 0.08
"""Subpixel disparity RMS (Intel's "Tuning depth cameras for best performance", typical 0.05-0.1)."""

PRESETS: dict[str, SensorModel] = {
    "ideal": SensorModel(),
    "realsense_d435": SensorModel(
        latency_frames=1,
        # a marker centroid over ~50-100 px with 1-2 px edge noise: 0.1-0.3 px
        pixel_noise=0.2,
        # Intel's depth RMS error: z^2 * subpixel / (f * baseline), z in mm -> sigma [mm] = coeff * z[m]^2
        depth_noise=1e6 * D435_SUBPIXEL / (D435_DEPTH_FX * D435_BASELINE_MM),
        dropout=0.02,
        dropout_burst=2.0,
        # USB 3 frame-time jitter, about 1 ms
        jitter_s=1e-3,
        # invalid depth at a marker (edges of the apple, specular spots)
        depth_holes=0.01,
        # colour sensor read noise in good light, 8-bit levels (OV2740 class sensor; rendered source only)
        image_noise=2.0,
    ),
}
"""Sensor presets. ``realsense_d435``: 1 frame (33 ms at 30 Hz) latency, 0.2 px marker-centroid noise,
4.2 mm RMS depth noise at 1 m (2.7 mm at 0.8 m, 0.4 mm at 0.3 m), 2 % of frames lost in bursts of two,
1 ms frame-time jitter, 1 % depth holes per marker, 2 levels of colour noise (rendered source)."""

RENDERED_PIXEL_SIGMA = 0.2
"""Marker-centroid noise [px] the estimator assumes for the rendered source at least (measured on rendered
frames of seed 0 without added noise: error std 0.08-0.11 px, 95th percentile 0.36-0.50 px)."""
APPLE_PIXEL_SIGMA = 0.8
"""The apple's own features' pixel noise [px] the estimator assumes on rendered frames (held-out rendered frames,
RealSense noise: the centre's error 0.7 px per axis, the apparent radius's 0.5-1.1 px, which points 2-3 carry; the
outline moves in whole pixels, so no marker's sub-pixel centroid)."""
RENDERED_DEPTH_COEFF = 1.0
"""Depth noise coefficient [mm per m^2] the estimator assumes for the rendered source at least (marker depth
from the visible cap of a 3.5 mm sphere varies with the view by ~0.1-0.7 mm)."""

FeatureSource = Literal["projected", "rendered"]
FeatureKind = Literal["markers", "apple"]
Hint = tuple[float, float]
"""An image point (u, v) [px]."""


@dataclass(frozen=True)
class SensorConfig:
    """The feature sensor of both cameras (see the module docstring). ``None`` fields come from ``preset``."""

    preset: SensorPreset = "ideal"
    """A camera model to start from: ``ideal`` (no noise, latency or loss) or ``realsense_d435``."""
    rate_hz: float = bounded(30.0, gt=0, le=1000)
    """Frame rate [Hz] of both cameras (at most the control rate; a D435 runs at 15, 30 or 60)."""
    latency_frames: int | None = bounded(None, ge=0, le=100, integer=True)
    """Frames between capture and availability."""
    pixel_noise: float | None = bounded(None, ge=0, le=50)
    """Standard deviation of the pixel coordinates [px]."""
    depth_noise: float | None = bounded(None, ge=0, le=100)
    """Depth noise coefficient: ``sigma_d = depth_noise * z^2`` [mm, z in m]."""
    dropout: float | None = bounded(None, ge=0, lt=1)
    """Fraction of frames lost."""
    dropout_burst: float | None = bounded(None, ge=1, le=100)
    """Mean length of a run of lost frames [frames] (1: independent losses)."""
    jitter_s: float | None = bounded(None, ge=0, le=0.1)
    """Standard deviation of the capture times about their nominal schedule [s]."""
    depth_holes: float | None = bounded(None, ge=0, lt=1)
    """Probability that a marker's depth is missing in a frame (``rendered``: fraction of depth blocks lost)."""
    image_noise: float | None = bounded(None, ge=0, le=100)
    """Standard deviation of the colour image's noise [8-bit levels] (``rendered`` source only)."""
    source: FeatureSource = "projected"
    """``projected``: marker sites through the true cameras; ``rendered``: detected in rendered RGB-D images."""
    detector: DetectorName = "classical"
    """The apple detector of the ``rendered`` source: ``classical`` (colour + depth) or ``yolo`` (the ONNX model)."""
    margin_px: float = bounded(2.0, ge=0, le=200)
    """A feature closer than this to the image border [px] counts as lost."""
    features: FeatureKind | None = None
    """What the three feature points are: ``markers`` (three painted dots, the paper's set-up) or ``apple`` (the
    plain apple's centre and two points on it, :mod:`harvestvs.perception.apple`); None: ``apple`` for the
    rendered source, ``markers`` for the projected one."""

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise FieldError("SensorConfig", "preset", f"must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        check_fields(self)
        if self.features not in (None, "markers", "apple"):
            raise FieldError("SensorConfig", "features", f"must be markers or apple, got {self.features!r}")
        if self.source not in ("projected", "rendered"):
            raise FieldError("SensorConfig", "source", f"must be projected or rendered, got {self.source!r}")
        if self.detector not in DETECTORS:
            raise FieldError(
                "SensorConfig", "detector", f"must be one of {', '.join(DETECTORS)}, got {self.detector!r}"
            )
        if self.source == "rendered" and self.pixel_noise is not None:
            raise FieldError(
                "SensorConfig", "pixel_noise",
                "does not apply to the rendered source (its noise comes from the image: image_noise, depth_noise)",
            )  # fmt: skip
        if self.source == "projected" and self.image_noise is not None:
            raise FieldError(
                "SensorConfig", "image_noise", 'applies to the rendered source only (sensor.source = "rendered")'
            )
        if self.jitter_s is not None and self.jitter_s >= 0.25 / self.rate_hz:
            raise FieldError("SensorConfig", "jitter_s", f"must be below a quarter frame period, got {self.jitter_s}")

    @property
    def feature_kind(self) -> FeatureKind:
        """The features in use: ``features``, else ``apple`` when images are rendered and ``markers`` otherwise."""
        if self.features is not None:
            return self.features
        return "apple" if self.source == "rendered" else "markers"

    @property
    def camera(self) -> CameraSpec:
        """The description of the frames this sensor delivers (rate, the features' pixel and depth noise, latency),
        what the estimator and the identification are told (a rendered source's features are at least
        ``RENDERED_PIXEL_SIGMA`` / ``RENDERED_DEPTH_COEFF`` noisy, the apple's own ``APPLE_PIXEL_SIGMA``)."""
        m = self.model
        pixel, depth = m.pixel_noise, m.depth_noise
        if self.source == "rendered":
            floor = APPLE_PIXEL_SIGMA if self.feature_kind == "apple" else RENDERED_PIXEL_SIGMA
            pixel, depth = max(pixel, floor), max(depth, RENDERED_DEPTH_COEFF)
        return CameraSpec(self.rate_hz, pixel, depth, m.latency_frames / self.rate_hz)

    @property
    def model(self) -> SensorModel:
        """The preset with every field this config sets applied on top."""
        base = PRESETS[self.preset]
        return SensorModel(
            **{
                f.name: getattr(self, f.name) if getattr(self, f.name) is not None else getattr(base, f.name)
                for f in fields(SensorModel)
            }
        )


def _mm(cam: RGBDCamera) -> RGBDCamera:
    return RGBDCamera(cam.intrinsics, MM_PER_M, np.asarray(cam.T_parent_cam), cam.min_depth)


def _whole(y: Array | None) -> Array | None:
    """``y`` where every marker was measured, else None."""
    return y if features_valid(y) else None


def _part(y: Array | None) -> Array | None:
    """``y`` where some but not all markers were measured (NaN rows for the others), else None."""
    if y is None or features_valid(y):
        return None
    rows = np.asarray(y, float).reshape(3, 3)
    seen = np.all(np.isfinite(rows), axis=1) & (rows[:, 2] > 0)
    if not np.any(seen):
        return None
    out = rows.copy()
    out[~seen] = np.nan
    return out.ravel()


TRUTH_WIDTH = 2 * 9 + 2 * 12
"""Length of :meth:`FeatureSensor.truth`: each camera's three feature points in the world (the markers: the same
three sites twice), then the two camera poses (xmat, xpos)."""


def _marker_sites(orchard: Orchard, apple: int) -> np.ndarray:
    """The site ids of apple ``apple``'s three markers (the layout :data:`TRUTH_WIDTH` and the features assume)."""
    ids = np.array([orchard.model.site(s).id for s in orchard.apples[apple].features], dtype=np.int64)
    if ids.shape != (3,):
        raise ValueError(f"apple {apple} has {len(ids)} marker sites; the sensor needs exactly three")
    return ids


@njit(cache=True)
def _gather_truth(site_xpos, site_ids, cam_xmat, cam_xpos, cam_ids, out):
    """``out`` = the sites' positions (3 each), then per camera ``xmat`` (9) and ``xpos`` (3)."""
    k = 0
    for s in site_ids:
        for a in range(3):
            out[k] = site_xpos[s, a]
            k += 1
    for c in cam_ids:
        for a in range(9):
            out[k] = cam_xmat[c, a]
            k += 1
        for a in range(3):
            out[k] = cam_xpos[c, a]
            k += 1


@njit(cache=True)
def _project_markers(pts, xmat, xpos, R_mj_cv, K, depth_scale, min_depth, width, height, margin, y):
    """Project world points ``pts`` (N, 3) [m] into a MuJoCo camera (``xmat`` (9,), ``xpos`` (3,)): the optical
    frame is ``R_wc = xmat R_mj_cv^T`` at ``xpos``, ``x = R_wc^T (p - xpos)``, ``y = (K x / Z, depth_scale Z)``
    into ``y`` (3N,). Returns ``(all in front (Z > min_depth), all inside the image with margin [px])``."""
    R = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            R[a, b] = xmat[3 * a] * R_mj_cv[b, 0] + xmat[3 * a + 1] * R_mj_cv[b, 1] + xmat[3 * a + 2] * R_mj_cv[b, 2]
    inside = True
    for i in range(pts.shape[0]):
        d0, d1, d2 = pts[i, 0] - xpos[0], pts[i, 1] - xpos[1], pts[i, 2] - xpos[2]
        x0 = R[0, 0] * d0 + R[1, 0] * d1 + R[2, 0] * d2
        x1 = R[0, 1] * d0 + R[1, 1] * d1 + R[2, 1] * d2
        z = R[0, 2] * d0 + R[1, 2] * d1 + R[2, 2] * d2
        if z <= min_depth:
            return False, False
        u = (K[0, 0] * x0 + K[0, 1] * x1 + K[0, 2] * z) / z
        v = (K[1, 0] * x0 + K[1, 1] * x1 + K[1, 2] * z) / z
        y[3 * i], y[3 * i + 1], y[3 * i + 2] = u, v, depth_scale * z
        inside = inside and margin <= u <= width - margin and margin <= v <= height - margin
    return True, inside


class FeatureSensor:
    """Samples the target apple's three feature points in the eye-in-hand camera of ``arm`` and in the fixed camera.

    ``believed``: the eye-in-hand and fixed cameras as the controller believes them (its calibration); the apple's
    features (``cfg.feature_kind == "apple"``) are expressed through their rotations, the markers need none."""

    def __init__(
        self,
        orchard: Orchard,
        arm: int,
        apple: int,
        cfg: SensorConfig,
        rng: np.random.Generator,
        believed: tuple[RGBDCamera, RGBDCamera] | None = None,
    ) -> None:
        self.orchard = orchard
        self.kind = cfg.feature_kind
        if self.kind == "apple" and believed is None:
            raise ValueError("the apple's features need the believed cameras (the sensor's `believed` argument)")
        self.believed = believed
        self.arm = arm
        self.cfg = cfg
        self.model = cfg.model
        self.rng = rng
        self.eih_name = eih_cam(arm)
        self.eih = _mm(orchard.camera(self.eih_name).model)
        self.fixed = _mm(orchard.camera("fixed_cam").model)
        self.site_ids = _marker_sites(orchard, apple)
        self.apple = apple
        self._apple: AppleTruth | None = None
        self._cams: list[tuple[int, Array, RGBDCamera]] | None = None
        self._cam_ids = np.zeros(2, dtype=np.int64)
        self.period = 1.0 / cfg.rate_hz
        self._nominal = 0.0
        self._next = self._jittered(0.0)
        self._queue: deque[tuple[float, Array | None, Array | None]] = deque()
        self._losing = False
        self._hints: tuple[Hint | None, Hint | None] | None = None
        self._neighbours: tuple[Sequence[Hint], Sequence[Hint]] = ((), ())

    def retarget(
        self,
        apple: int,
        hints: tuple[Hint | None, Hint | None] | None = None,
        neighbours: tuple[Sequence[Hint], Sequence[Hint]] = ((), ()),
    ) -> None:
        """Follow ``apple`` from now on: frames in flight are dropped (they show the old target), the frame
        schedule goes on. ``hints`` (the rendered source): where the planner expects the new target in the
        eye-in-hand and fixed images [px] (None: the projection of its markers); ``neighbours``: where it expects
        the fruit around it, per camera (the acquisition's constellation, :meth:`TargetTracker.acquire`)."""
        self.site_ids = _marker_sites(self.orchard, apple)
        self.apple = apple
        if self._apple is not None:
            self._apple.retarget(apple)
        self._queue.clear()
        self._losing = False
        self._hints = hints
        self._neighbours = neighbours
        self._retargeted()

    def _retargeted(self) -> None:
        """What a subclass resets on a retarget (its perception state); nothing here."""

    def _cameras(self) -> list[tuple[int, Array, RGBDCamera]]:
        """Per camera (eye-in-hand, fixed): its MuJoCo id, intrinsic matrix and model (looked up once)."""
        if self._cams is None:
            m = self.orchard.model
            self._cams = [
                (m.camera(self.orchard.camera(name).name).id, np.ascontiguousarray(cam.K), cam)
                for name, cam in ((self.eih_name, self.eih), ("fixed_cam", self.fixed))
            ]
            self._cam_ids = np.array([c[0] for c in self._cams])
        return self._cams

    @property
    def apple_truth(self) -> AppleTruth:
        """The apple's true geometry as features (``features = "apple"`` only)."""
        if self._apple is None:
            if self.believed is None:
                raise ValueError("the apple's features need the believed cameras")
            cams = self._cameras()
            self._apple = AppleTruth(
                self.orchard, self.arm, self.apple, self.believed, (self.eih, self.fixed), (cams[0][0], cams[1][0])
            )
        return self._apple

    def truth(self, data: mujoco.MjData) -> Array:
        """What the noise-free projection is made of, now (:data:`TRUTH_WIDTH`,): each camera's three points in the
        world [m] (9, eye-in-hand then fixed), then per camera its ``xmat`` (9,) and ``xpos`` (3,) [m]. A cheap copy
        to log at the control rate; :meth:`true_projection_of` projects it later."""
        self._cameras()
        g = np.empty(9 + 24)
        _gather_truth(
            data.site_xpos, self.site_ids, data.cam_xmat, data.cam_xpos, self._cam_ids, g
        )  # fmt: skip
        out = np.empty(TRUTH_WIDTH)
        if self.kind == "apple":
            out[:18] = self.apple_truth.points(data).ravel()
        else:
            out[:9] = out[9:18] = g[:9]
        out[18:] = g[9:]
        return out

    def _project_truth(self, truth: Array) -> list[tuple[Array | None, bool]]:
        """Per camera (eye-in-hand, fixed): the true (9,) projection of :meth:`truth` (None behind the camera) and
        whether every feature lies inside the image (``margin_px`` from the border)."""
        out: list[tuple[Array | None, bool]] = []
        for i, (_, K, cam) in enumerate(self._cameras()):
            pts = np.ascontiguousarray(truth[9 * i : 9 * i + 9].reshape(3, 3))
            pose = truth[18 + 12 * i : 30 + 12 * i]
            y = np.empty(3 * len(pts))
            front, inside = _project_markers(
                pts, pose[:9], pose[9:], R_MJ_CV, K, cam.depth_scale, cam.min_depth,
                float(cam.intrinsics.width), float(cam.intrinsics.height), self.cfg.margin_px, y,
            )  # fmt: skip
            out.append((y, inside) if front else (None, False))
        return out

    def _project(self, data: mujoco.MjData) -> list[tuple[Array | None, bool]]:
        """:meth:`_project_truth` of the current state."""
        return self._project_truth(self.truth(data))

    def true_projection(self, data: mujoco.MjData) -> tuple[Array, Array, bool]:
        """Noise-free ``(y, y_f, in_image)``: the projection wherever the points are in front of the
        cameras (NaN behind one), also outside the image, and whether all of them are inside both images."""
        return self.true_projection_of(self.truth(data))

    def true_projection_of(self, truth: Array) -> tuple[Array, Array, bool]:
        """:meth:`true_projection` of a logged :meth:`truth` (the markers it was taken of)."""
        (y, a), (yf, b) = self._project_truth(truth)
        nan = np.full(9, np.nan)
        return (nan if y is None else y), (nan if yf is None else yf), a and b

    def true_features(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        """Noise-free (y, y_f) of the current physics state; None where a feature is not visible."""
        (y, a), (yf, b) = self._project(data)
        return (y if a else None), (yf if b else None)

    def _noisy(self, y: Array) -> Array | None:
        m = self.model
        y = y.copy()
        if m.pixel_noise > 0:
            y[0::3] += self.rng.normal(0, m.pixel_noise, 3)
            y[1::3] += self.rng.normal(0, m.pixel_noise, 3)
        if m.depth_noise > 0:
            z = y[2::3] / MM_PER_M
            y[2::3] += self.rng.normal(0, 1, 3) * m.depth_noise * z**2
        if m.depth_holes > 0 and np.any(self.rng.random(3) < m.depth_holes):
            return None  # a marker without depth: no 3-D feature in this frame
        return y

    def _jittered(self, nominal: float) -> float:
        j = self.model.jitter_s
        return (
            nominal
            if j <= 0
            else nominal + float(np.clip(self.rng.normal(0, j), -0.25 * self.period, 0.25 * self.period))
        )

    def _lost(self) -> bool:
        """Whether this frame is lost: independent losses, or a two-state (Gilbert) chain for bursts."""
        m = self.model
        if m.dropout <= 0:
            return False
        if m.dropout_burst <= 1:
            return bool(self.rng.random() < m.dropout)
        leave = 1.0 / m.dropout_burst  # P(lost -> delivered): mean burst length dropout_burst
        enter = m.dropout * leave / (1.0 - m.dropout)  # stationary loss fraction = dropout
        self._losing = bool(self.rng.random() < (1.0 - leave if self._losing else enter))
        return self._losing

    def measure(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        """What both cameras measure now: noisy ``(y, y_f)`` (9,) each, NaN rows where a camera lost one of the
        target's markers but saw others, None where it saw none (the projected source: all or None)."""
        if self.kind == "apple":
            return self._apple_measure(data)
        y, yf = self.true_features(data)
        return (None if y is None else self._noisy(y)), (None if yf is None else self._noisy(yf))

    def _apple_measure(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        """The apple's features: noise on what a detector measures (the centre's ``u, v`` and ``rho`` [px], its
        depth [mm]), then the three points of :func:`~harvestvs.perception.apple.apple_points`."""
        a, m = self.apple_truth, self.model
        rots = a.rotations(data)
        out: list[Array | None] = [None, None]
        for k, (view, cam) in enumerate(zip(a.centre_views(data), (self.eih, self.fixed), strict=True)):
            if view is None:
                continue
            c, rho = view
            c = c.copy()
            c[2] *= cam.depth_scale
            if m.pixel_noise > 0:
                c[:2] += self.rng.normal(0, m.pixel_noise, 2)
                rho += float(self.rng.normal(0, m.pixel_noise))
            if m.depth_noise > 0:
                c[2] += float(self.rng.normal(0, 1)) * m.depth_noise * (c[2] / MM_PER_M) ** 2
            if m.depth_holes > 0 and self.rng.random() < m.depth_holes:
                continue
            rows = a.rows(c, rho, k, rots[k])
            if np.all(rows[:, 2] > 0) and np.all(cam.in_image(rows, self.cfg.margin_px)):
                out[k] = rows.ravel()
        return out[0], out[1]

    def capture(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        """What both cameras measure now: noisy ``(y, y_f)``, None where a camera lost a feature."""
        y, yf = self.measure(data)
        return _whole(y), _whole(yf)

    def snapshot(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        """One noisy look now, outside the frame schedule (the first image a run starts from)."""
        return self.capture(data)

    def boxes(self) -> Array:
        """(8,) the target's box ``(x0, y0, x1, y1)`` [px] in the last eye-in-hand and fixed frame; NaN where no
        detector ran (the projected source) or the target was lost."""
        return np.full(8, np.nan)

    def close(self) -> None:
        """Release what the sensor holds (renderers); the projected sensor holds nothing."""

    def update(self, data: mujoco.MjData, t: float) -> Frame | None:
        """Advance to time ``t`` [s]: capture a frame when one is due; return the frame that arrives now, if any."""
        if t + 1e-9 < self._next:
            return None
        if t - self._nominal > 2.0 * self.period:  # nobody asked for a while (an idle arm): the camera ran free,
            self._nominal = t  # and those frames are gone; the schedule resumes from this capture
        self._nominal += self.period
        self._next = self._jittered(self._nominal)
        y, yf = (None, None) if self._lost() else self.measure(data)
        self._queue.append((t, y, yf))
        if len(self._queue) <= self.model.latency_frames:
            return None
        tc, y, yf = self._queue.popleft()
        return Frame(tc, t, _whole(y), _whole(yf), _part(y), _part(yf))
