"""Headless RGB, metric z-depth and segmentation rendering of the orchard's cameras.

Depth is z-depth [m] along the optical axis (what RealSense reports), not ray length: MuJoCo's
depth buffer is linearized against the near/far planes, which gives the distance to the
camera plane. Segmentation returns MuJoCo ``(objid, objtype)`` per pixel.

:class:`Renderer` is the full-quality path (shadows, one pass per buffer) for figures and videos;
:class:`SensorRenderer` is the camera-rate path of the rendered sensor: one pass reads colour and depth
together, without shadows or reflections (about 4x faster with OSMesa: 25-30 ms instead of 110 ms per
640x480 frame on this machine; ``benchmarks/``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from harvestvs._gl import INSTALL_HINT, RenderBackendError
from harvestvs.perception.frames import RGBDFrame

__all__ = ["RGBDFrame", "Renderer", "SensorRenderer"]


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
        w, h = (int(x) for x in self.model.cam_resolution[_camera_id(self.model, camera)])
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
        return RGBDFrame(rgb, dep, seg, float(data.time), camera)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _camera_id(model: mujoco.MjModel, camera: str) -> int:
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam_id < 0:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise KeyError(f"unknown camera {camera!r}; the model has {names}")
    return int(cam_id)


class SensorRenderer:
    """One camera at its own resolution, colour and z-depth [m] from a single pass, no shadows or reflections.

    Depth comes from the colour pass's (reverse-Z) depth buffer: ``z = d_coef / (buf + c_coef)`` with
    the near/far planes of the model, as :class:`mujoco.Renderer` computes it in its depth mode.
    """

    def __init__(self, model: mujoco.MjModel, camera: str) -> None:
        self.model = model
        self.camera = camera
        self.cam_id = _camera_id(model, camera)
        self.width, self.height = (int(x) for x in model.cam_resolution[self.cam_id])
        try:
            self._gl = mujoco.GLContext(self.width, self.height)
            self._gl.make_current()
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        except Exception as err:  # the GL backends raise a variety of errors
            raise RenderBackendError(f"cannot create an OpenGL context ({err}); {INSTALL_HINT}") from err
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._con.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = self.cam_id
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._buf = np.empty((self.height, self.width), np.float32)
        extent = model.stat.extent
        near, far = np.float32(model.vis.map.znear * extent), np.float32(model.vis.map.zfar * extent)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        self._c, self._d = float(np.float32(-0.5) * c - np.float32(0.5)), float(np.float32(-0.5) * d)

    def render(self, data: mujoco.MjData) -> RGBDFrame:
        """The camera's frame at the state in ``data`` (kinematics as of the last ``mj_step``/``mj_forward``)."""
        self._gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self._opt, None, self._cam, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, self._buf, self._rect, self._con)
        depth = (self._d / (self._buf.astype(np.float64) + self._c)).astype(np.float32)[::-1]
        return RGBDFrame(self._rgb[::-1].copy(), np.ascontiguousarray(depth), None, float(data.time), self.camera)

    def close(self) -> None:
        if getattr(self, "_con", None) is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
            self._gl.free()

    def __enter__(self) -> SensorRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
