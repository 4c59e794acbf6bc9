"""Headless RGB, metric z-depth and segmentation rendering of the orchard's cameras.

Depth is z-depth [m] along the optical axis (what RealSense reports), not ray length: MuJoCo's
depth buffer is linearized against the near/far planes, which gives the distance to the
camera plane. Segmentation returns MuJoCo ``(objid, objtype)`` per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from harvestvs._gl import INSTALL_HINT, RenderBackendError


@dataclass(frozen=True)
class RGBDFrame:
    """One camera frame: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 [m], ``seg`` (H, W, 2) int32."""

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    seg: NDArray[np.int32] | None = None


class Renderer:
    """Offscreen renderer for named cameras; one GL context per image size, created lazily.

    Each camera renders at its own resolution (``model.cam_resolution``).
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    def _get(self, width: int, height: int) -> mujoco.Renderer:
        key = (width, height)
        if key not in self._renderers:
            try:
                self._renderers[key] = mujoco.Renderer(self.model, height=height, width=width)
            except Exception as err:  # the GL backends raise a variety of errors
                raise RenderBackendError(f"cannot create an OpenGL context ({err}); {INSTALL_HINT}") from err
        return self._renderers[key]

    def camera_size(self, camera: str) -> tuple[int, int]:
        """(width, height) [px] of a named camera, with a clear error for unknown names."""
        cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            names = [self.model.camera(i).name for i in range(self.model.ncam)]
            raise KeyError(f"unknown camera {camera!r}; the model has {names}")
        w, h = (int(x) for x in self.model.cam_resolution[cam_id])
        return w, h

    def render(self, data: mujoco.MjData, camera: str, depth: bool = True, segmentation: bool = False) -> RGBDFrame:
        """Render ``camera`` at the state in ``data`` (call ``mj_forward`` first if it changed)."""
        w, h = self.camera_size(camera)
        r = self._get(w, h)
        r.update_scene(data, camera)
        rgb = r.render().copy()
        dep = np.zeros((h, w), np.float32)
        if depth:
            r.enable_depth_rendering()
            r.update_scene(data, camera)
            dep = r.render().astype(np.float32)
            r.disable_depth_rendering()
        seg = None
        if segmentation:
            r.enable_segmentation_rendering()
            r.update_scene(data, camera)
            seg = r.render().astype(np.int32)
            r.disable_segmentation_rendering()
        return RGBDFrame(rgb, dep, seg)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
