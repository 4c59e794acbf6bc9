"""Markerless features: three points from a plain apple's image, the same physical points in both cameras.

The image of a plain (near-spherical, untextured) apple fixes only its centre: ``(u_c, v_c, d_c)`` and its apparent
radius ``rho = f r / Z`` [px]. The three feature points are therefore

    p_1 = c,     p_2 = c + r a_2,     p_3 = c + r a_3          (a_2 = base z, up; a_3 = base x, along the row)

the apple's centre and two points on its surface along directions fixed in the arm's base frame, which every
camera expresses through the rotation it believes (``R_cam_base``: the fixed camera's believed ``R_fb^T``, the
eye-in-hand camera's believed ``R_ce`` times ``R_eb(q)`` from the arm's kinematics). In lifted coordinates
(``y_bar = mu K x``, spec section 1) with ``mu r = d rho / f``:

    y_bar_j = y_bar_c + (d_c rho / f) K a_j,    a_j = R_cam_base a_j^base                    (one camera, j = 2, 3)

Only the ratio ``K / f`` of the nominal intrinsics enters, and only through ``a_j``'s depth component: the focal
length and the depth scale cancel. What holds and what is approximated is in ``docs/features.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from harvestvs.perception._kernels import components, red_mask
from harvestvs.perception.detection import Detection
from harvestvs.perception.frames import RGBDFrame
from harvestvs.transforms import Array

APPLE_AXES = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
"""The directions of points 2 and 3 from the apple's centre, in the arm's base frame (up; along the row)."""


def apple_points(centre: Array, rho_px: float, R_cam_base: Array, K: Array) -> Array:
    """The three feature rows ``(u [px], v [px], d)`` (3, 3) of an apple seen at ``centre`` ``(u_c, v_c, d_c)`` with
    apparent radius ``rho_px`` [px] (module docstring); ``d`` in the unit of ``d_c``. ``R_cam_base`` (3, 3): the
    base frame's axes in the camera's optical frame as the camera believes them; ``K`` (3, 3) its nominal
    intrinsic matrix."""
    u, v, d = (float(x) for x in centre)
    f = 0.5 * (K[0, 0] + K[1, 1])
    base = np.array([u * d, v * d, d])
    out = np.empty((3, 3))
    out[0] = u, v, d
    for j, a in enumerate(APPLE_AXES, start=1):
        lifted = base + (d * rho_px / f) * (K @ (R_cam_base @ a))
        out[j] = lifted[0] / lifted[2], lifted[1] / lifted[2], lifted[2]
    return out


def belief_distortion(K_true: Array, K_nominal: Array) -> Array:
    """``(f / f_hat) K^-1 K_hat`` (3, 3): how a camera believed to have ``K_nominal`` bends the offsets
    :func:`apple_points` draws (the identity for a right belief; only its depth column matters when ``f`` cancels)."""
    f = 0.5 * (K_true[0, 0] + K_true[1, 1])
    f_hat = 0.5 * (K_nominal[0, 0] + K_nominal[1, 1])
    return (f / f_hat) * np.linalg.solve(K_true, K_nominal)


def denoted_points(x_centre: Array, radius_m: float, R_cam_base: Array, distortion: Array) -> Array:
    """The camera-frame points (3, 3) [m] whose true projection :func:`apple_points` reports when it is given the
    true centre and ``rho = f r / Z`` (``f`` the true camera's mean focal length):
    ``x_j = x_c + r D a_j^cam`` with ``D`` the :func:`belief_distortion` (``x_c + r a_j`` for a right belief)."""
    M = distortion @ R_cam_base
    out = np.empty((3, 3))
    out[0] = x_centre
    for j, a in enumerate(APPLE_AXES, start=1):
        out[j] = x_centre + radius_m * (M @ a)
    return out


@dataclass(frozen=True)
class AppleMeasurement:
    """One apple in one frame: centre ``(u, v)`` [px], centre depth ``d`` [m], apparent radius ``rho`` [px]
    (``f r / Z``), and how much of its disk was seen (``visible`` in [0, 1])."""

    u: float
    v: float
    d: float
    rho: float
    visible: float

    @property
    def centre(self) -> Array:
        return np.array([self.u, self.v, self.d])


class AppleExtractor:
    """The target apple's centre and apparent radius from its detection and the frame's pixels; :meth:`extract`
    gives the three feature rows of :func:`apple_points` ``(u, v, d [m])`` (NaN rows when the apple is lost).

    Inside the target's box (grown by ``margin_px``) the apple's pixels are the red ones within ``depth_gate_m`` of
    the depth most of the box's red pixels share (a nearer leaf or a neighbour behind is not the apple; the
    detection's own depth is not used: a box two apples merged into has a depth between them), grown into the red
    pixels next to them that have no depth (the stereo band along the outline) and by the pixels the outline crosses
    that are more than half the apple's (:func:`_half_covered`: a shaded rim mixed with the sky is no longer red,
    yet it is the apple's). Each edge of their extent is either the apple's rim or a cut (a leaf, a neighbour, the
    image border), told apart by depth: at the rim a sphere's surface has curved back to about its centre's depth,
    at a cut it is still near its front. The apparent radius is half the width when both side edges are rim, else
    half the height over ``height_ratio`` when both the top and the bottom are, else half the larger extent (a lower
    bound), corrected for perspective (``rho = rho_sil / sqrt(1 + (rho_sil / f)^2)``, the silhouette of a sphere
    being ``f r / sqrt(Z^2 - r^2)``). Along each axis the centre is the middle of two rim edges, or ``rho`` in from
    the one rim edge (vertically ``height_ratio rho``: seen from the side an apple is ~0.87 as tall as wide). The
    centre's depth is the median depth over the central disk of radius ``rho / 2`` plus ``r sqrt(7/8)`` (the median
    offset of a sphere's surface over that disk), ``r = rho Z / f``. Fewer than ``min_px`` apple pixels, less than
    ``min_visible`` of the disk, or a whole outline (every edge a rim) more than ``max_aspect`` times longer one way
    than the other (two apples the detector saw as one): lost. The apple's metric size ``rho d`` does not change as
    the camera moves: a frame whose size is more than ``size_jump`` off the median of the last ten accepted ones (a
    neighbour swung into the target's detection, a leaf cut it where the depth did not tell) is lost too. One
    extractor follows one apple (the pipelines are rebuilt on a retarget).
    """

    n_points = 3

    def __init__(
        self,
        K: Array,
        margin_px: float = 3.0,
        depth_gate_m: float = 0.06,
        red_ratio: float = 1.8,
        red_min: int = 40,
        min_px: int = 20,
        min_visible: float = 0.35,
        height_ratio: float = 0.87,
        rim_fraction: float = 0.25,
        max_aspect: float = 1.6,
        size_jump: float = 0.2,
    ) -> None:
        self.K = np.asarray(K, dtype=float)
        self.f = 0.5 * (self.K[0, 0] + self.K[1, 1])
        self.margin_px, self.depth_gate_m = margin_px, depth_gate_m
        self.red_ratio, self.red_min = red_ratio, red_min
        self.min_px, self.min_visible = min_px, min_visible
        self.height_ratio, self.rim_fraction, self.max_aspect = height_ratio, rim_fraction, max_aspect
        self.size_jump = size_jump
        self.sizes: list[float] = []
        """The apple's metric size ``rho d`` [px m] of the last accepted frames (it does not change with distance)."""
        self.rejected = 0
        """Frames rejected because the size jumped (another apple merged into the target, or one cut it)."""
        self.last: AppleMeasurement | None = None
        """The last measurement (diagnostics and tests)."""

    def measure(self, frame: RGBDFrame, target: Detection, others: Sequence[Detection] = ()) -> AppleMeasurement | None:
        """The apple's centre, depth and apparent radius (class docstring), or None when it is lost. ``others``: the
        frame's other detections; a pixel nearer (in box-size units) to another detection's centre than to the
        target's belongs to that apple (two apples touching in the image)."""
        w, h = frame.size
        m = self.margin_px
        x0, y0, x1, y1 = target.crop(m, w, h)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        rgb = np.ascontiguousarray(frame.rgb[y0:y1, x0:x1])
        dep = frame.depth[y0:y1, x0:x1]
        red = red_mask(rgb, self.red_ratio, self.red_min).astype(bool)
        theirs = _nearer_to_others(target, others, x0, y0, red.shape) if others else None
        if theirs is not None:
            red &= ~theirs
        z_front = _densest(dep[red & (dep > 0)], self.depth_gate_m)
        if not np.isfinite(z_front):
            return None
        near = (dep > 0) & (np.abs(dep - z_front) <= self.depth_gate_m)
        labels, stats = components((red & near).astype(np.uint8))
        if len(stats) == 0:
            return None
        mask = np.isin(labels, np.flatnonzero(stats[:, 0] >= 0.1 * stats[:, 0].max()) + 1)
        # the outline's pixels: a stereo camera has no depth in the band along a depth edge, and a pixel the rim
        # crosses mixes the apple's colour with the background's
        mask = _grow(mask, red & (dep <= 0), EDGE_BAND_PX)
        mask |= _half_covered(rgb, mask) & ((dep <= 0) | near)
        if theirs is not None:
            mask &= ~theirs
        n = int(mask.sum())
        if n < self.min_px:
            return None
        rows, cols = np.nonzero(mask)
        lo_u, hi_u, lo_v, hi_v = float(cols.min()), float(cols.max()) + 1.0, float(rows.min()), float(rows.max()) + 1.0
        long_, short = max(hi_u - lo_u, hi_v - lo_v), min(hi_u - lo_u, hi_v - lo_v)
        z_front = float(np.percentile(dep[mask], 10))
        # the rim test's scale [px]: the apple's radius as its width and height say, the smaller (a cut shortens one;
        # two apples seen as one lengthen one)
        scale = 0.5 * min(hi_u - lo_u, (hi_v - lo_v) / self.height_ratio)
        rim = _rims(dep, rows, cols, (lo_u, hi_u, lo_v, hi_v), z_front, self.rim_fraction * scale * z_front / self.f)
        if all(rim) and long_ > self.max_aspect * short:
            return None  # a whole outline that is not one apple's: two apples the detector saw as one
        if rim[0] and rim[1]:
            rho_sil = 0.5 * (hi_u - lo_u)
        elif rim[2] and rim[3]:  # the width is cut, the height is whole: the apple is wider than that
            rho_sil = max(0.5 * (hi_v - lo_v) / self.height_ratio, 0.5 * (hi_u - lo_u))
        else:
            rho_sil = 0.5 * long_  # a lower bound
        rho = rho_sil / np.sqrt(1.0 + (rho_sil / self.f) ** 2)
        visible = n / (np.pi * self.height_ratio * rho_sil**2)
        if visible < self.min_visible:
            return None
        u = _axis_centre(lo_u, hi_u, rim[0], rim[1], rho_sil) + x0
        v = _axis_centre(lo_v, hi_v, rim[2], rim[3], self.height_ratio * rho_sil) + y0
        vv, uu = np.mgrid[y0:y1, x0:x1] + 0.5
        core = mask & ((uu - u) ** 2 + (vv - v) ** 2 <= (0.5 * rho_sil) ** 2)
        whole_core = int(core.sum()) >= 4
        z_core = _median(dep[core]) if whole_core else _median(dep[mask])
        if not np.isfinite(z_core):
            return None
        offset = np.sqrt(7.0 / 8.0) if whole_core else 1.0 / np.sqrt(2.0)
        z = z_core + offset * rho * z_core / self.f
        size = float(rho * z)
        if self.sizes and abs(size / float(np.median(self.sizes)) - 1.0) > self.size_jump:
            self.rejected += 1
            return None
        self.sizes = [*self.sizes[-9:], size]
        self.last = AppleMeasurement(u, v, float(z), float(rho), float(min(visible, 1.0)))
        return self.last

    def extract(
        self,
        frame: RGBDFrame,
        target: Detection,
        R_cam_base: Array | None = None,
        others: Sequence[Detection] = (),
    ) -> Array:
        """(3, 3) feature rows ``(u, v, d [m])`` of :func:`apple_points`; NaN when lost or without ``R_cam_base``."""
        self.last = None
        meas = self.measure(frame, target, others)
        if meas is None or R_cam_base is None:
            return np.full((3, 3), np.nan)
        return apple_points(meas.centre, meas.rho, R_cam_base, self.K)


EDGE_BAND_PX = 2
"""How far [px] the apple's pixels grow into red pixels without depth (the stereo camera's band along a depth
edge, :mod:`harvestvs.sim.stereo`: one pixel; two for the rim's own slope)."""


def _half_covered(rgb: np.ndarray, mask: np.ndarray, contrast: float = 30.0) -> np.ndarray:
    """Pixels just outside ``mask`` that the outline covers more than half of: for a pixel ``P`` next to a mask pixel
    ``A`` (inside) with ``B`` beyond it (outside), the coverage ``alpha = (P - B).(A - B) / |A - B|^2`` of the colour
    mix ``P = alpha A + (1 - alpha) B`` is above 1/2 (and ``|A - B|`` above ``contrast`` levels: a real edge)."""
    c = rgb.astype(np.float32)
    h, w = mask.shape
    out = np.zeros_like(mask)
    for axis in (0, 1):
        n = (h, w)[axis]
        if n < 3:
            continue
        for step in (1, -1):
            # P at index i, A at i - step (inside the mask), B at i + step (outside it)
            sl = slice(1, n - 1)
            P = np.take(c, range(1, n - 1), axis=axis)
            A = np.take(c, range(1 - step, n - 1 - step), axis=axis)
            B = np.take(c, range(1 + step, n - 1 + step), axis=axis)
            m_p = np.take(mask, range(1, n - 1), axis=axis)
            m_a = np.take(mask, range(1 - step, n - 1 - step), axis=axis)
            m_b = np.take(mask, range(1 + step, n - 1 + step), axis=axis)
            d = A - B
            dd = np.sum(d * d, axis=-1)
            alpha = np.sum((P - B) * d, axis=-1) / np.maximum(dd, 1e-6)
            hit = m_a & ~m_p & ~m_b & (dd > contrast**2) & (alpha > 0.5)
            if axis == 0:
                out[sl] |= hit
            else:
                out[:, sl] |= hit
    return out


def _grow(mask: np.ndarray, into: np.ndarray, steps: int) -> np.ndarray:
    """``mask`` grown ``steps`` 4-neighbour steps into the pixels of ``into``."""
    out = mask.copy()
    for _ in range(steps):
        nb = out.copy()
        nb[1:] |= out[:-1]
        nb[:-1] |= out[1:]
        nb[:, 1:] |= out[:, :-1]
        nb[:, :-1] |= out[:, 1:]
        new = nb & into & ~out
        if not new.any():
            break
        out |= new
    return out


def _rims(
    dep: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    ext: tuple[float, float, float, float],
    z_front: float,
    behind_m: float,
) -> tuple[bool, bool, bool, bool]:
    """Whether the left, right, top and bottom edges of the apple's pixels (``rows``, ``cols``) are its rim: the
    median depth of its pixels within a band of that edge (a tenth of the extent across it) lies ``behind_m`` [m] or more behind its front
    (``z_front``). A leaf's edge or the image border cuts the apple where its surface is still near the front; a
    band without depth counts as rim (nothing says otherwise)."""
    lo_u, hi_u, lo_v, hi_v = ext
    bu, bv = max(2.0, 0.1 * (hi_u - lo_u)), max(2.0, 0.1 * (hi_v - lo_v))
    z = dep[rows, cols]
    out = []
    for sel in (cols < lo_u + bu, cols >= hi_u - bu, rows < lo_v + bv, rows >= hi_v - bv):
        zs = z[sel]
        zs = zs[zs > 0]
        out.append(bool(zs.size < 3 or float(np.median(zs)) - z_front >= behind_m))
    return out[0], out[1], out[2], out[3]


def _nearer_to_others(
    target: Detection, others: Sequence[Detection], x0: int, y0: int, shape: tuple[int, ...]
) -> np.ndarray:
    """The crop's pixels (``shape``, origin ``(x0, y0)``) nearer to another detection's box centre than to the
    target's, distances in units of each box's half size."""
    vv, uu = np.mgrid[y0 : y0 + shape[0], x0 : x0 + shape[1]] + 0.5

    def dist(d: Detection) -> np.ndarray:
        cx, cy = 0.5 * (d.box[0] + d.box[2]), 0.5 * (d.box[1] + d.box[3])
        return np.hypot(uu - cx, vv - cy) / max(0.5 * d.size, 1.0)

    mine = dist(target)
    out = np.zeros(shape, dtype=bool)
    for d in others:
        if d is not target and d.box != target.box:
            out |= dist(d) < mine
    return out


def _axis_centre(lo: float, hi: float, lo_rim: bool, hi_rim: bool, half: float) -> float:
    """The apple's centre along one axis [px]: the middle of two rim edges, ``half`` in from the one rim edge, or
    the middle when neither is (a guess a detector's box would make too)."""
    if lo_rim == hi_rim:
        return 0.5 * (lo + hi)
    return lo + half if lo_rim else hi - half


def _densest(z: np.ndarray, width: float) -> float:
    """The median of the values of ``z`` in the ``width`` window that holds most of them (NaN when empty): the red
    surface the box is mostly of. A detection's own depth may be its box's, and a box two apples merged into has
    both."""
    if z.size == 0:
        return float("nan")
    z = np.sort(z.ravel())
    counts = np.searchsorted(z, z + width, side="right") - np.arange(z.size)
    i = int(np.argmax(counts))
    return float(np.median(z[i : i + int(counts[i])]))


def _median(z: np.ndarray) -> float:
    return float(np.median(z)) if z.size else float("nan")
