"""The target's three marker features from an RGB-D frame: one coloured dot each, ``(u, v, d)``.

The markers are what a lab glues on a test apple (the paper's three feature points): spheres of
``radius_m`` in saturated yellow, cyan and magenta, colours no apple, leaf, bark or sky has. Each is
the largest blob of its colour inside the target's box (grown by ``margin_px``); its image point is the
blob centroid [px] and its depth the blob's median depth plus ``radius_m / sqrt(2)`` (the centre of the
sphere). A pixel has a marker's colour when its channels that the colour has are at least ``hi`` of its
brightest channel and the others below ``lo`` of it (saturated colours only: olive grass or pale sky
do not pass). A blob farther than ``depth_gate_m`` in depth from the target is something behind it. A
marker with fewer than ``min_px`` pixels, or no valid depth, is lost (NaN), never guessed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from harvestvs.perception._kernels import colour_mask, components
from harvestvs.perception.detection import Detection, centre_from_surface
from harvestvs.perception.frames import RGBDFrame
from harvestvs.transforms import Array


@dataclass(frozen=True)
class MarkerSpec:
    """One marker: its name, colour ``rgb`` in [0, 1] and radius [m]."""

    name: str
    rgb: tuple[float, float, float]
    radius_m: float = 0.0035


MARKERS: tuple[MarkerSpec, MarkerSpec, MarkerSpec] = (
    MarkerSpec("yellow", (1.0, 0.85, 0.0)),
    MarkerSpec("cyan", (0.0, 0.85, 1.0)),
    MarkerSpec("magenta", (0.9, 0.0, 0.9)),
)
"""The feature markers on the target apple, in feature order (the scene paints these)."""


class MarkerExtractor:
    """Finds each of ``markers`` near a detection; :meth:`extract` returns (3, 3) rows ``(u [px], v [px], d [m])``."""

    def __init__(
        self,
        markers: tuple[MarkerSpec, ...] = MARKERS,
        margin_px: float = 6.0,
        min_px: int = 2,
        v_min: float = 50.0,
        hi: float = 0.7,
        lo: float = 0.3,
        depth_gate_m: float = 0.08,
    ) -> None:
        self.markers = markers
        self.margin_px = margin_px
        self.min_px = min_px
        self.v_min, self.hi, self.lo = v_min, hi, lo
        self.depth_gate_m = depth_gate_m
        self._high = [np.array([c > 0.5 for c in m.rgb]) for m in markers]

    @property
    def n_points(self) -> int:
        return len(self.markers)

    def extract(
        self,
        frame: RGBDFrame,
        target: Detection,
        R_cam_base: Array | None = None,
        others: Sequence[Detection] = (),
    ) -> Array:
        """(n_markers, 3) ``(u, v, d)`` of each marker in ``target``'s box; a lost marker's row is NaN (``R_cam_base``
        and the other detections are not needed: the markers are physical points, told apart by colour)."""
        w, h = frame.size
        m = self.margin_px + 0.15 * target.size
        x0, y0, x1, y1 = target.crop(m, w, h)
        out = np.full((len(self.markers), 3), np.nan)
        if x1 <= x0 or y1 <= y0:
            return out
        rgb = np.ascontiguousarray(frame.rgb[y0:y1, x0:x1])
        dep = frame.depth[y0:y1, x0:x1]
        for k, spec in enumerate(self.markers):
            labels, stats = components(colour_mask(rgb, self._high[k], self.v_min, self.hi, self.lo))
            for best in np.argsort(-stats[:, 0]):
                area = stats[best, 0]
                if area < self.min_px:
                    break
                z = dep[labels == best + 1]
                z = z[z > 0]
                if z.size == 0:
                    continue
                zc = centre_from_surface(float(np.median(z)), spec.radius_m)
                if np.isfinite(target.depth) and abs(zc - target.depth) > self.depth_gate_m:
                    continue
                out[k] = (x0 + stats[best, 5] / area, y0 + stats[best, 6] / area, zc)
                break
        return out
