"""Run videos: the overview camera beside the eye-in-hand and fixed camera views, with the desired
(rings) and actual (dots) feature points drawn. Written with imageio-ffmpeg (ships ffmpeg; nothing
is downloaded), to a temporary file renamed into place when complete.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar

import mujoco
import numpy as np
from numpy.typing import NDArray

from harvestvs.sim.config import ARM_PREFIXES, eih_cam
from harvestvs.sim.render import Renderer
from harvestvs.sim.scene import CHASE_CAM, FIXED_CAM, Orchard
from harvestvs.transforms import Array

RGB = NDArray[np.uint8]
RING = (255, 255, 255)
DOT = ((255, 140, 0), (0, 200, 255), (200, 0, 200))


def draw_disk(img: RGB, u: float, v: float, r: float, color: tuple[int, int, int], ring: bool = False) -> None:
    """Draw a filled disk (or a 2-px ring) of radius ``r`` [px] centred at pixel coordinates (u, v)."""
    if not (np.isfinite(u) and np.isfinite(v)):
        return
    h, w = img.shape[:2]
    x0, x1 = max(int(u - r - 2), 0), min(int(u + r + 3), w)
    y0, y1 = max(int(v - r - 2), 0), min(int(v + r + 3), h)
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx + 0.5 - u, yy + 0.5 - v)
    mask = (np.abs(d - r) < 1.0) if ring else (d <= r)
    img[y0:y1, x0:x1][mask] = color


def draw_box(img: RGB, box: tuple[float, float, float, float], color: tuple[int, int, int], inset: int = 0) -> None:
    """Draw a 1-px rectangle ``(x0, y0, x1, y1)`` [px] (``inset`` px inside it)."""
    h, w = img.shape[:2]
    x0, y0 = int(np.clip(box[0] + inset, 0, w - 1)), int(np.clip(box[1] + inset, 0, h - 1))
    x1, y1 = int(np.clip(box[2] - 1 - inset, 0, w - 1)), int(np.clip(box[3] - 1 - inset, 0, h - 1))
    if x1 < x0 or y1 < y0:
        return
    img[y0, x0 : x1 + 1] = color
    img[y1, x0 : x1 + 1] = color
    img[y0 : y1 + 1, x0] = color
    img[y0 : y1 + 1, x1] = color


def _shrink(img: RGB, factor: int) -> RGB:
    return img[::factor, ::factor]


class _Mp4:
    """An mp4 written to a hidden partial file and renamed into place by :meth:`close` (kept only if complete)."""

    def __init__(self, orchard: Orchard, path: Path, fps: float) -> None:
        import imageio.v2 as imageio

        self.orchard = orchard
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self.renderer = Renderer(orchard.model)
        self.fps = fps
        self.writer: Any = imageio.get_writer(
            str(self.tmp), fps=fps, codec="libx264", quality=7, macro_block_size=16, ffmpeg_log_level="error"
        )
        self.frames = 0

    def _append(self, canvas: RGB) -> None:
        hh, ww = canvas.shape[0] // 16 * 16, canvas.shape[1] // 16 * 16
        self.writer.append_data(canvas[:hh, :ww])
        self.frames += 1

    def close(self, keep: bool = True) -> Path | None:
        self.writer.close()
        self.renderer.close()
        if keep and self.frames:
            os.replace(self.tmp, self.path)
            return self.path
        self.tmp.unlink(missing_ok=True)
        return None


class VideoRecorder(_Mp4):
    """Collects frames during a run; call :meth:`frame` at the video rate and :meth:`close` at the end."""

    def __init__(self, orchard: Orchard, path: Path, fps: float = 10.0, arm: int | None = None) -> None:
        super().__init__(orchard, path, fps)
        self.eih = eih_cam(orchard.config.target_arm if arm is None else arm)
        """The eye-in-hand camera shown: arm ``arm``'s (default: the scene's target arm)."""

    def frame(
        self, data: mujoco.MjData, y: Array | None, y_d: Array, y_f: Array | None, seen: Mapping[str, Any] | None = None
    ) -> None:
        """Add one video frame; ``seen`` (camera name -> :class:`~harvestvs.perception.PipelineResult`, the
        rendered source's last perception) draws every detection (grey), the target (cyan) and the markers
        it extracted (white crosses)."""
        over = self.renderer.render(data, "overview", depth=False).rgb
        eih = self.renderer.render(data, self.eih, depth=False).rgb
        fixed = self.renderer.render(data, "fixed_cam", depth=False).rgb
        for img, name in ((eih, self.eih), (fixed, "fixed_cam")):
            res = None if seen is None else seen.get(name)
            if res is None:
                continue
            for d in res.detections:
                draw_box(img, d.box, (0, 230, 255) if d is res.target else (150, 150, 150))
            for u, v, _ in res.markers:
                if np.isfinite(u):
                    img[int(np.clip(v, 0, img.shape[0] - 1)), max(int(u) - 3, 0) : int(u) + 4] = (255, 255, 255)
                    img[max(int(v) - 3, 0) : int(v) + 4, int(np.clip(u, 0, img.shape[1] - 1))] = (255, 255, 255)
        for j in range(3):
            draw_disk(eih, y_d[3 * j], y_d[3 * j + 1], 7.0, RING, ring=True)
            if y is not None:
                draw_disk(eih, y[3 * j], y[3 * j + 1], 4.0, DOT[j])
            if y_f is not None:
                draw_disk(fixed, y_f[3 * j], y_f[3 * j + 1], 4.0, DOT[j])
        right = np.vstack([eih, fixed])  # 640 x 960
        h = over.shape[0]
        if right.shape[0] != h:
            step = max(1, round(right.shape[0] / h))
            right = _shrink(right, step)
        hh = min(h, right.shape[0])
        canvas = np.zeros((hh, over.shape[1] + right.shape[1], 3), np.uint8)
        canvas[:, : over.shape[1]] = over[:hh]
        canvas[:, over.shape[1] :] = right[:hh]
        self._append(canvas)


class HarvestVideo(_Mp4):
    """Harvest episodes: the chase camera on the base beside both eye-in-hand views and the fixed camera,
    with each arm's phase written as a coloured bar (grey idle, blue view, orange approach, green grasp/pull,
    violet place/release)."""

    PHASE_RGB: ClassVar[dict[str, tuple[int, int, int]]] = {
        "idle": (90, 90, 90), "view": (40, 110, 230), "approach": (255, 140, 0), "grasp": (0, 200, 80),
        "pull": (0, 150, 60), "place": (170, 60, 200), "release": (120, 40, 160),
    }  # fmt: skip

    def frame(self, data: mujoco.MjData, episode: Any) -> None:
        """Add one frame of the episode's state (``episode``: the running HarvestEpisode, for the arms' phases)."""
        chase = self.renderer.render(data, CHASE_CAM, depth=False).rgb
        names = [eih_cam(k) for k in range(len(ARM_PREFIXES))] + [FIXED_CAM]
        side = [_shrink(self.renderer.render(data, name, depth=False).rgb, 2) for name in names]
        side[-1] = _shrink(side[-1], max(1, side[-1].shape[1] // side[0].shape[1]))  # the fixed camera may be larger
        for img, rig in zip(side[:2], episode.arms, strict=True):
            img[:8, :] = self.PHASE_RGB.get(rig.agent.phase.value, (0, 0, 0))
        right = np.vstack(side)
        h = chase.shape[0]
        if right.shape[0] > h:
            right = right[:h]
        canvas = np.zeros((h, chase.shape[1] + right.shape[1], 3), np.uint8)
        canvas[:, : chase.shape[1]] = chase
        canvas[: right.shape[0], chase.shape[1] :] = right
        self._append(canvas)
