"""The image types perception consumes: an RGB-D frame of one camera, and a capture of both cameras."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class RGBDFrame:
    """One camera frame, as a RealSense delivers it (depth aligned to colour).

    ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32 z-depth [m] along the optical axis, 0 where the
    camera has no depth (a hole); ``t`` capture time [s]; ``camera`` its name; ``seg`` (H, W, 2) int32
    ``(object id, object type)`` per pixel where the source knows it (the simulator's labels), else None.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    seg: NDArray[np.int32] | None = None
    t: float = 0.0
    camera: str = ""

    def __post_init__(self) -> None:
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError(f"RGBDFrame.rgb must be (H, W, 3) uint8, got {self.rgb.shape} {self.rgb.dtype}")
        if self.depth.shape != self.rgb.shape[:2]:
            raise ValueError(f"RGBDFrame.depth must be {self.rgb.shape[:2]}, got {self.depth.shape}")

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) [px]."""
        return self.rgb.shape[1], self.rgb.shape[0]


@dataclass(frozen=True)
class FramePair:
    """One capture of both cameras: the eye-in-hand and the fixed frame (either may be None: dropped), their
    capture time [s] on the loop's clock and the cameras' frame counter (gaps: frames they dropped)."""

    t_capture: float
    eih: RGBDFrame | None
    fixed: RGBDFrame | None
    number: int = 0
