"""What a detector reports, the interface every detector implements, and box geometry."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from harvestvs.perception.frames import RGBDFrame
from harvestvs.transforms import Array


@dataclass(frozen=True)
class Detection:
    """One apple in one frame.

    ``box`` (x0, y0, x1, y1) [px] in continuous pixel coordinates (pixel ``(i, j)`` spans ``[i, i+1)``);
    ``score`` in [0, 1]; ``centroid`` (u, v) [px] of the apple's visible pixels; ``depth`` [m] of the apple's
    centre (visible surface corrected toward the centre), NaN without valid depth; ``radius_px`` [px]
    from the visible area; ``centre`` (3,) [m] in the optical frame of the camera when the detector knows
    (nominal) intrinsics, else None.
    """

    box: tuple[float, float, float, float]
    score: float
    centroid: tuple[float, float]
    depth: float
    radius_px: float
    centre: Array | None = None

    @property
    def size(self) -> float:
        """The box's larger side [px]."""
        return max(self.box[2] - self.box[0], self.box[3] - self.box[1])

    def crop(self, margin_px: float, width: int, height: int) -> tuple[int, int, int, int]:
        """The pixel window ``(x0, y0, x1, y1)`` of the box grown by ``margin_px``, clipped to the image."""
        x0, y0 = max(int(self.box[0] - margin_px), 0), max(int(self.box[1] - margin_px), 0)
        x1, y1 = min(int(np.ceil(self.box[2] + margin_px)), width), min(int(np.ceil(self.box[3] + margin_px)), height)
        return x0, y0, x1, y1


class Detector(Protocol):
    """Finds apples in an RGB-D frame."""

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """Every apple seen in ``frame``, best score first."""
        ...


def box_iou(a: Array, b: Array) -> Array:
    """Intersection over union of boxes ``a`` (N, 4) and ``b`` (M, 4), (x0, y0, x1, y1) -> (N, M)."""
    a = np.asarray(a, dtype=float).reshape(-1, 4)
    b = np.asarray(b, dtype=float).reshape(-1, 4)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def centre_from_surface(depth_median: float, radius_m: float) -> float:
    """Depth [m] of a sphere's centre from the median depth of its visible disk.

    Over the projected disk of a sphere of radius ``r`` the visible surface lies ``sqrt(r^2 - rho^2)``
    in front of the centre, and ``rho^2`` is uniform over the disk, so the median offset is ``r/sqrt(2)``:
    ``z_centre = median(z_surface) + r / sqrt(2)``.
    """
    return depth_median + radius_m / np.sqrt(2.0)
