"""RGB-D camera model: y = (u, v, d) with unknown intrinsics and depth scale (paper eq1-2, spec section 1).

A point ``x = (X, Y, Z)`` [m] in the optical camera frame (x right, y down, z forward) is seen as

    u = k1 . x / Z,   v = k2 . x / Z,   d = mu * Z          K = [k1; k2; k3],  k3 = (0, 0, 1)
    K = [[f k_u,  f k_u cot(theta),      u0],
         [0,      f k_v / sin(theta),    v0],
         [0,      0,                      1]]

with the skew angle ``theta`` between the pixel axes (pi/2: no skew; the paper's sign of the
skew entry), the principal point ``(u0, v0)`` [px] and the depth scale ``mu`` (1 for a perfect
sensor). ``d`` is z-depth as RealSense reports it. Pixel coordinates are continuous with the
centre of pixel ``(i, j)`` at ``(i + 0.5, j + 0.5)``.

Lifted coordinates ``y_bar = (u d, v d, d) = mu K x`` are linear in ``x``, and
``d/dt y_bar = D(y) y_dot`` with ``D(y) = [[d, 0, u], [0, d, v], [0, 0, 1]]``.

Units: this module works in the unit the caller gives depth in. The controller uses
millimetres for ``d`` (``mu`` then includes the factor 1000 from metres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import NDArray

from harvestvs.transforms import Array, inv_T
from harvestvs.validation import bounded, check_fields


@njit(cache=True)
def _finite_with_positive_depths(y: Array) -> bool:
    for i in range(y.shape[0]):
        if not np.isfinite(y[i]):
            return False
    for i in range(2, y.shape[0], 3):
        if y[i] <= 0.0:
            return False
    return True


def features_valid(y: Array | None, n: int = 9) -> bool:
    """Whether a stacked feature vector ``(u, v, d)`` per point can be used: shape ``(n,)``, every entry finite,
    every depth positive. The one validity check of the project (sensor output, estimator, controller)."""
    if y is None:
        return False
    a = np.asarray(y, dtype=float)
    return a.shape == (n,) and bool(_finite_with_positive_depths(a))


HALF_PI = float(np.pi / 2)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics: ``fu = f k_u``, ``fv = f k_v`` [px], principal point [px], skew angle [rad]."""

    fu: float = bounded(615.0, gt=0, le=1e5)
    """Horizontal focal length ``f k_u`` [px]."""
    fv: float = bounded(615.0, gt=0, le=1e5)
    """Vertical focal length ``f k_v`` [px]."""
    u0: float = bounded(320.0, ge=-1e5, le=1e5)
    """Principal point, u [px]."""
    v0: float = bounded(240.0, ge=-1e5, le=1e5)
    """Principal point, v [px]."""
    skew: float = bounded(HALF_PI, gt=0, lt=float(np.pi))
    """Angle between the pixel axes [rad] (pi/2: no skew)."""
    width: int = bounded(640, ge=16, le=8192)
    """Image width [px]."""
    height: int = bounded(480, ge=16, le=8192)
    """Image height [px]."""

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def K(self) -> Array:
        """3x3 intrinsic matrix."""
        st = np.sin(self.skew)
        ct = np.cos(self.skew)
        return np.array([[self.fu, self.fu * ct / st, self.u0], [0.0, self.fv / st, self.v0], [0.0, 0.0, 1.0]])

    @property
    def fovy(self) -> float:
        """Vertical field of view [rad] (skew-free cameras)."""
        return float(2.0 * np.arctan(0.5 * self.height / self.fv))

    @classmethod
    def d435i(cls, width: int = 640, height: int = 480) -> Intrinsics:
        """RealSense D435i-like colour intrinsics at 640x480 (f ~ 615 px) or scaled to another resolution."""
        s = width / 640.0
        return cls(fu=615.0 * s, fv=615.0 * s, u0=width / 2.0, v0=height / 2.0, width=width, height=height)


def D_matrix(y: Array) -> Array:
    """``D(y) = [[d, 0, u], [0, d, v], [0, 0, 1]]`` with ``d/dt y_bar = D(y) y_dot``."""
    u, v, d = y
    return np.array([[d, 0.0, u], [0.0, d, v], [0.0, 0.0, 1.0]])


def lift(y: Array) -> Array:
    """Lifted coordinates ``y_bar = (u d, v d, d)`` of one (3,) or several (N, 3) measurements."""
    ya = np.asarray(y, dtype=float)
    out = ya.copy()
    out[..., 0] = ya[..., 0] * ya[..., 2]
    out[..., 1] = ya[..., 1] * ya[..., 2]
    return out


@dataclass(frozen=True)
class RGBDCamera:
    """An RGB-D camera: intrinsics, depth scale ``mu`` [depth unit per m] and the optical frame's pose.

    ``T_parent_cam`` is the pose of the optical frame in whatever frame the camera is mounted on
    (the flange for the eye-in-hand camera, the arm base or world for a fixed one).
    """

    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    depth_scale: float = 1.0
    T_parent_cam: Array = field(default_factory=lambda: np.eye(4))
    min_depth: float = 1e-6
    """Smallest camera-frame Z [m] that counts as in front of the camera."""

    def __post_init__(self) -> None:
        if not np.isfinite(self.depth_scale) or self.depth_scale <= 0:
            raise ValueError(f"depth_scale must be positive and finite, got {self.depth_scale}")
        T = np.asarray(self.T_parent_cam, dtype=float)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError("T_parent_cam must be a finite 4x4 transform")
        if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-8):
            raise ValueError("T_parent_cam rotation is not orthonormal")

    @property
    def K(self) -> Array:
        return self.intrinsics.K

    def project(self, x_cam: Array) -> Array:
        """``y = (u, v, d)`` of points ``x_cam`` (3,) or (N, 3) [m] in the optical frame.

        Raises ``ValueError`` for points on or behind the image plane (``Z <= min_depth``).
        """
        x = np.asarray(x_cam, dtype=float)
        if x.shape[-1] != 3:
            raise ValueError(f"points must have a last dimension of 3, got shape {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("points contain non-finite coordinates")
        Z = x[..., 2]
        if np.any(Z <= self.min_depth):
            raise ValueError(f"point behind or on the camera plane (Z = {np.min(Z):.4g} m)")
        p = x @ self.K.T
        out = np.empty_like(x)
        out[..., 0] = p[..., 0] / Z
        out[..., 1] = p[..., 1] / Z
        out[..., 2] = self.depth_scale * Z
        return out

    def back_project(self, y: Array) -> Array:
        """Camera-frame point(s) [m] of measurement(s) ``y = (u, v, d)``: ``x = (mu K)^-1 y_bar``."""
        ya = np.asarray(y, dtype=float)
        if ya.shape[-1] != 3:
            raise ValueError(f"measurements must have a last dimension of 3, got shape {ya.shape}")
        if not np.all(np.isfinite(ya)):
            raise ValueError("measurement contains non-finite values")
        if np.any(ya[..., 2] <= self.depth_scale * self.min_depth):
            raise ValueError(f"measured depth must be positive, got {np.min(ya[..., 2]):.4g}")
        Kinv = np.linalg.inv(self.depth_scale * self.K)
        return lift(ya) @ Kinv.T

    def project_from_parent(self, p_parent: Array) -> Array:
        """Project point(s) given in the parent frame: ``y = project(T_cam_parent p)``."""
        T = inv_T(np.asarray(self.T_parent_cam, dtype=float))
        p = np.asarray(p_parent, dtype=float)
        return self.project(p @ T[:3, :3].T + T[:3, 3])

    def in_image(self, y: Array, margin: float = 0.0) -> NDArray[np.bool_]:
        """True where ``(u, v)`` lies inside the image with ``margin`` [px]."""
        ya = np.asarray(y, dtype=float)
        w, h = self.intrinsics.width, self.intrinsics.height
        return (ya[..., 0] >= margin) & (ya[..., 0] <= w - margin) & (ya[..., 1] >= margin) & (ya[..., 1] <= h - margin)


@dataclass(frozen=True)
class CameraSpec:
    """What the loop must know of a camera's frames, beyond its (unknown) geometry: one description that the sensor
    (twin), the estimator (fruit filter) and the identification (frame noise) all read.

    ``rate_hz`` [Hz] frame rate; ``pixel_sigma`` [px] standard deviation of a feature's pixel coordinates;
    ``depth_coeff`` [mm per m^2] stereo depth noise ``sigma_d = depth_coeff z^2`` (``z`` in m); ``latency_s`` [s]
    from capture to arrival (nominal: the estimator uses each frame's own capture time). A lab fills it from its
    camera's datasheet; the twin from its sensor model (``SensorConfig.camera``)."""

    rate_hz: float
    pixel_sigma: float = 0.0
    depth_coeff: float = 0.0
    latency_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "pixel_sigma", "depth_coeff", "latency_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"CameraSpec.{name} must be a finite, non-negative number, got {v!r}")
        if self.rate_hz == 0:
            raise ValueError("CameraSpec.rate_hz must be positive, got 0")
