"""Classical RGB-D apple detector: red-pixel mask, connected components, depth from the visible surface.

No learned weights and no extra dependencies; ~2-4 ms per 640x480 frame on one core. An apple is a
4-connected component of pixels with ``r >= ratio * max(g, b)``; leaves that split an apple are bridged
by merging components whose boxes touch (``merge_px``) at similar depth. Its centre depth is the
median visible depth plus ``r / sqrt(2)`` (:func:`centre_from_surface`), with the radius from the box and,
given nominal intrinsics, the 3-D centre in the optical frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.camera import Intrinsics
from harvestvs.perception._kernels import components, red_mask
from harvestvs.perception.detection import Detection, centre_from_surface
from harvestvs.perception.frames import RGBDFrame
from harvestvs.validation import bounded, check_fields


@dataclass(frozen=True)
class ClassicalConfig:
    """Thresholds of :class:`ClassicalDetector`."""

    red_ratio: float = bounded(1.8, gt=1, le=20)
    """A pixel is apple-red when ``r >= red_ratio * g`` and ``r >= red_ratio * b``."""
    red_min: int = bounded(40, ge=0, le=255, integer=True)
    """... and ``r >= red_min`` (dark pixels are left out)."""
    min_area_px: int = bounded(25, ge=1, le=1_000_000, integer=True)
    """Smallest detection [px^2] (an apple of 35 mm radius at 1.2 m covers ~1000 px at f = 615 px)."""
    merge_px: float = bounded(4.0, ge=0, le=100)
    """Components whose boxes come closer than this [px] at similar depth are one apple (a leaf across it)."""
    merge_depth_m: float = bounded(0.06, ge=0, le=10)
    """... similar depth: median depths within this [m]."""
    apple_radius_m: float = bounded(0.037, gt=0, le=0.5)
    """Radius [m] assumed for the depth correction when no intrinsics are given."""

    def __post_init__(self) -> None:
        check_fields(self)


class ClassicalDetector:
    """Colour + depth apple detector (:class:`~harvestvs.perception.detection.Detector`).

    ``intrinsics``: the camera's nominal intrinsics (datasheet values), used only for the apple's
    metric radius and 3-D centre; without them ``centre`` is None and the radius is ``apple_radius_m``.
    """

    def __init__(self, intrinsics: Intrinsics | None = None, cfg: ClassicalConfig | None = None) -> None:
        self.intrinsics = intrinsics
        self.cfg = cfg or ClassicalConfig()

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        c = self.cfg
        labels, stats = components(red_mask(frame.rgb, c.red_ratio, c.red_min))
        groups = self._merge(frame, labels, stats)
        found = (self._detection(frame, labels, stats, g) for g in groups)
        return sorted((d for d in found if d is not None), key=lambda d: -d.score)

    def _merge(self, frame: RGBDFrame, labels: np.ndarray, stats: np.ndarray) -> list[list[int]]:
        """Index groups of components that are one apple (boxes within ``merge_px``, depths within ``merge_depth_m``)."""
        c = self.cfg
        keep = [k for k in range(len(stats)) if stats[k, 0] >= 3]
        med = {k: _median_depth(frame, labels, stats, [k]) for k in keep}
        groups: list[list[int]] = []
        boxes: list[np.ndarray] = []
        for k in sorted(keep, key=lambda k: -stats[k, 0]):
            b = stats[k, 1:5]
            for gi, g in enumerate(groups):
                gb = boxes[gi]
                gap = max(gb[0] - b[2], b[0] - gb[2], gb[1] - b[3], b[1] - gb[3])
                dz = abs(med[k] - med[g[0]]) if np.isfinite(med[k]) and np.isfinite(med[g[0]]) else 0.0
                if gap <= c.merge_px and dz <= c.merge_depth_m:
                    g.append(k)
                    boxes[gi] = np.array([min(gb[0], b[0]), min(gb[1], b[1]), max(gb[2], b[2]), max(gb[3], b[3])])
                    break
            else:
                groups.append([k])
                boxes.append(b.copy())
        return groups

    def _detection(self, frame: RGBDFrame, labels: np.ndarray, stats: np.ndarray, group: list[int]) -> Detection | None:
        c = self.cfg
        s = stats[group]
        area = float(s[:, 0].sum())
        if area < c.min_area_px:
            return None
        x0, y0, x1, y1 = float(s[:, 1].min()), float(s[:, 2].min()), float(s[:, 3].max()), float(s[:, 4].max())
        u, v = float(s[:, 5].sum() / area), float(s[:, 6].sum() / area)
        w, h = x1 - x0, y1 - y0
        score = float(np.clip(area / (0.25 * np.pi * w * h), 0.0, 1.0))
        radius_px = 0.5 * max(w, h)
        z_surface = _median_depth(frame, labels, stats, group)
        if not np.isfinite(z_surface):
            return Detection((x0, y0, x1, y1), score, (u, v), float("nan"), radius_px)
        K = self.intrinsics
        radius_m = c.apple_radius_m if K is None else radius_px * z_surface / (0.5 * (K.fu + K.fv))
        z = centre_from_surface(z_surface, radius_m)
        centre = None if K is None else np.array([(u - K.u0) * z / K.fu, (v - K.v0) * z / K.fv, z])
        return Detection((x0, y0, x1, y1), score, (u, v), float(z), radius_px, centre)


def _median_depth(frame: RGBDFrame, labels: np.ndarray, stats: np.ndarray, group: list[int]) -> float:
    """Median valid depth [m] over the pixels of the components in ``group`` (NaN when none is valid)."""
    s = stats[group]
    x0, y0, x1, y1 = int(s[:, 1].min()), int(s[:, 2].min()), int(s[:, 3].max()), int(s[:, 4].max())
    lab = labels[y0:y1, x0:x1]
    dep = frame.depth[y0:y1, x0:x1]
    sel = np.isin(lab, np.asarray(group) + 1) & (dep > 0)
    return float(np.median(dep[sel])) if np.any(sel) else float("nan")
