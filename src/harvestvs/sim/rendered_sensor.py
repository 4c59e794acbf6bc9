"""The rendered feature source: render both cameras, corrupt them like a stereo camera, perceive the markers.

Per frame and camera: :class:`~harvestvs.sim.render.SensorRenderer` (colour + z-depth in one pass) ->
:func:`~harvestvs.sim.stereo.stereo_frame` (depth noise and holes on the image, colour noise) ->
:class:`~harvestvs.perception.FeaturePipeline` (detect, track, extract) -> ``(u, v, d [mm])`` per marker
(a marker it lost is a NaN row: the frame then carries what was seen as ``Frame.y_partial``).
Frame timing, latency and dropout are :class:`~harvestvs.sim.sensors.FeatureSensor`'s. The only
ground truth used is the target's choice: the first frame acquires the apple nearest to the projection of
its markers' centroid (what an operator's click gives); from then on the tracker keeps it or reports it lost.
A harvest's planner instead hands each camera a hint (``retarget(apple, hints)``, no truth): the nearest
detection within ``HINT_RADIUS_PX`` is acquired (the one whose shift from the hint puts the most of the planner's
neighbours on detections, then the nearest), tried at every frame until one is.
"""

from __future__ import annotations

import mujoco
import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.perception import FeaturePipeline, PipelineResult, make_detector
from harvestvs.perception.apple import AppleExtractor
from harvestvs.perception.frames import RGBDFrame
from harvestvs.perception.pair import HINT_RADIUS_PX, feature_rows
from harvestvs.sim.render import SensorRenderer
from harvestvs.sim.scene import Orchard
from harvestvs.sim.sensors import FeatureSensor, Hint, SensorConfig
from harvestvs.sim.stereo import stereo_frame
from harvestvs.transforms import Array


class RenderedFeatureSensor(FeatureSensor):
    """:class:`FeatureSensor` whose features are perceived in rendered RGB-D frames (module docstring)."""

    def __init__(
        self,
        orchard: Orchard,
        arm: int,
        apple: int,
        cfg: SensorConfig,
        rng: np.random.Generator,
        fixed: bool = True,
        believed: tuple[RGBDCamera, RGBDCamera] | None = None,
    ) -> None:
        super().__init__(orchard, arm, apple, cfg, rng, believed)
        self.cameras = (self.eih_name, "fixed_cam") if fixed else (self.eih_name,)
        """The cameras it renders: the fixed one only for a reader of its frames (``fixed``; the eye-in-hand-only
        reference controller reads none, and a fixed frame costs ~2x an eye-in-hand one on software OpenGL)."""
        self.renderers: dict[str, SensorRenderer] = {}
        try:
            for name in self.cameras:
                self.renderers[name] = SensorRenderer(orchard.model, name)
        except Exception:
            self.close()
            raise
        self.pipelines = self._pipelines()
        self.frames: dict[str, RGBDFrame] = {}
        """The last corrupted frame of each camera (for videos and diagnostics)."""
        self.results: dict[str, PipelineResult] = {}
        """The last perception result of each camera."""
        self._acquired = False

    def _retargeted(self) -> None:
        """A new target: fresh pipelines (their trackers and the apple extractor's size history are the old one's)."""
        self.pipelines = self._pipelines()
        self.results.clear()
        self._acquired = False

    def _pipelines(self) -> dict[str, FeaturePipeline]:
        """One pipeline per rendered camera: the markers' extractor, or the apple's with the believed intrinsics."""
        out = {}
        for k, name in enumerate(self.cameras):
            ex = None
            if self.kind == "apple":
                assert self.believed is not None  # checked by FeatureSensor
                ex = AppleExtractor(self.believed[k].K)
            out[name] = FeaturePipeline(make_detector(self.cfg.detector), ex)
        return out

    def measure(self, data: mujoco.MjData) -> tuple[Array | None, Array | None]:
        hints: list[Hint | None] = [None, None]
        radius = None
        if self._hints is not None:  # a planner's prediction: offered to each camera until it acquires
            hints = [
                h if name in self.pipelines and not self.pipelines[name].tracker.acquired else None
                for h, name in zip(self._hints, (self.eih_name, "fixed_cam"), strict=True)
            ]
            radius = HINT_RADIUS_PX
        elif not self._acquired:
            for i, p in enumerate(self.true_projection(data)[:2]):
                at = (p[0], p[1]) if self.kind == "apple" else (np.mean(p[0::3]), np.mean(p[1::3]))  # the centre
                hints[i] = (float(at[0]), float(at[1])) if np.all(np.isfinite(p)) else None
            self._acquired = True
        out: list[Array | None] = [None, None]
        m = self.model
        rots = self.apple_truth.rotations(data) if self.kind == "apple" else (None, None)
        for k, (name, cam, hint) in enumerate(zip(self.cameras, (self.eih, self.fixed), hints, strict=False)):
            frame = stereo_frame(
                self.renderers[name].render(data), m.depth_noise, m.depth_holes, m.image_noise, self.rng
            )
            res = self.pipelines[name].process(frame, hint, radius, rots[k], self._neighbours[k] if hint else ())
            self.frames[name], self.results[name] = frame, res
            out[k] = feature_rows(res, cam, self.cfg.margin_px)  # NaN rows: lost, or too near the border
        return out[0], out[1]

    def boxes(self) -> Array:
        out = np.full(8, np.nan)
        for i, name in enumerate(self.cameras):
            res = self.results.get(name)
            if res is not None and res.target is not None:
                out[4 * i : 4 * i + 4] = res.target.box
        return out

    def close(self) -> None:
        for r in self.renderers.values():
            r.close()
        self.renderers.clear()


def make_sensor(
    orchard: Orchard,
    arm: int,
    apple: int,
    cfg: SensorConfig,
    rng: np.random.Generator,
    fixed: bool = True,
    believed: tuple[RGBDCamera, RGBDCamera] | None = None,
) -> FeatureSensor:
    """The configured feature sensor: ``projected`` or ``rendered`` (``cfg.source``); ``fixed=False``: nobody reads
    the fixed camera's frames, so a rendered sensor renders none (the projected one still projects: it is free).
    ``believed``: the controller's eye-in-hand and fixed cameras (the apple's features are expressed through them)."""
    if cfg.source == "rendered":
        return RenderedFeatureSensor(orchard, arm, apple, cfg, rng, fixed, believed)
    return FeatureSensor(orchard, arm, apple, cfg, rng, believed)
