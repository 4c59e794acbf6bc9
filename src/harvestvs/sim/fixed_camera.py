"""The fixed camera's look at the row: apple detections ``(u, v, depth [mm])`` for the harvest planner.

``projected``: every attached apple whose centre is in front of the camera, closer than ``search_depth_m``, inside
the image and not hidden (the first geom on the line of sight is the apple), with the sensor model's pixel and
stereo depth noise (``sigma_d = depth_noise z^2``). ``rendered``: the camera's frame rendered, stereo-corrupted and
run through the configured detector (each box's centroid and depth). Truth is used to simulate the camera only;
what the planner gets is what a camera would report.
"""

from __future__ import annotations

import mujoco
import numpy as np

from harvestvs.sim.scene import BULK_GROUP, FIXED_CAM, Orchard, camera_pose_world
from harvestvs.sim.sensors import MM_PER_M, SensorConfig
from harvestvs.transforms import inv_T

SIGHT_GROUPS = np.array([g != BULK_GROUP for g in range(mujoco.mjNGROUP)], dtype=np.uint8)
"""Geom groups a line of sight meets (the apples' bulk ellipsoids are contact proxies, not surfaces)."""

Detection = tuple[float, float, float]
"""An apple seen by the fixed camera: ``(u [px], v [px], depth [mm])``."""


class FixedCameraLook:
    """Apple detections of the fixed camera (module docstring); ``rng`` draws the projected source's noise and the
    rendered source's image noise."""

    def __init__(self, orchard: Orchard, sensor: SensorConfig, search_depth_m: float, rng: np.random.Generator) -> None:
        self.orchard, self.sensor, self.search_depth_m, self.rng = orchard, sensor, search_depth_m, rng

    def detect(self, data: mujoco.MjData, attached: np.ndarray) -> list[Detection]:
        """Detections now; ``attached`` (per apple) says which apples still hang (projected source)."""
        if self.sensor.source == "rendered":
            return self._rendered(data)
        return self._projected(data, attached)

    def _projected(self, d: mujoco.MjData, attached: np.ndarray) -> list[Detection]:
        o = self.orchard
        cam = o.camera(FIXED_CAM).model
        T_w_c = camera_pose_world(o, d, FIXED_CAM)
        T_c_w = inv_T(T_w_c)
        model = self.sensor.model
        base_body = o.model.body(o.base_body).id
        out = []
        geomid = np.zeros(1, np.int32)
        for i, a in enumerate(o.apples):
            if not attached[i]:
                continue
            p_w = d.body(a.body).xpos
            x = T_c_w[:3, :3] @ p_w + T_c_w[:3, 3]
            if x[2] <= 0.05 or x[2] > self.search_depth_m:
                continue
            u, v, _ = cam.project(x)
            if not cam.in_image(np.array([[u, v, 1.0]]), 10.0)[0]:
                continue
            ray = p_w - T_w_c[:3, 3]
            dist = float(np.linalg.norm(ray))
            hit = mujoco.mj_ray(o.model, d, T_w_c[:3, 3], ray / dist, SIGHT_GROUPS, 1, base_body, geomid)
            if hit < 0 or o.model.geom_bodyid[geomid[0]] != o.model.body(a.body).id:
                continue  # occluded: the first thing on the line of sight is not this apple
            z = x[2]
            u += self.rng.normal(0, model.pixel_noise) if model.pixel_noise > 0 else 0.0
            v += self.rng.normal(0, model.pixel_noise) if model.pixel_noise > 0 else 0.0
            dz = self.rng.normal(0, 1) * model.depth_noise * z**2 if model.depth_noise > 0 else 0.0
            out.append((float(u), float(v), float(z * MM_PER_M + dz)))
        return out

    def _rendered(self, data: mujoco.MjData) -> list[Detection]:
        from harvestvs.perception import make_detector
        from harvestvs.sim.render import SensorRenderer
        from harvestvs.sim.stereo import stereo_frame

        m = self.sensor.model
        r = SensorRenderer(self.orchard.model, FIXED_CAM)
        try:
            frame = stereo_frame(r.render(data), m.depth_noise, m.depth_holes, m.image_noise, self.rng)
        finally:
            r.close()
        dets = make_detector(self.sensor.detector).detect(frame)
        return [
            (float(dd.centroid[0]), float(dd.centroid[1]), float(dd.depth * MM_PER_M))
            for dd in dets
            if np.isfinite(dd.depth) and dd.depth <= self.search_depth_m
        ]
