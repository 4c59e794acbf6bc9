"""The apple's markerless features from the twin's true geometry (the projected source's ``features = "apple"``).

What a perfect detector would measure of apple ``apple`` in both cameras of arm ``arm``: the projection of its
centre (the middle of its extent, :meth:`~harvestvs.sim.apple_mesh.AppleShape.extent_centre`, the centre of the
sphere its outline fits) and its apparent radius ``rho = f r / Z`` (``r`` its equatorial radius, ``f``
the true camera's mean focal length), turned into three points by
:func:`~harvestvs.perception.apple.apple_points` through the rotations and intrinsics the controller *believes*
(the same call the rendered source makes). :meth:`AppleTruth.points` gives each camera's three points in the world
whose true projection is exactly that (:func:`~harvestvs.perception.apple.denoted_points`): the noise-free
features, logged like the markers' sites.
"""

from __future__ import annotations

import mujoco
import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.perception.apple import apple_points, belief_distortion, denoted_points
from harvestvs.sim.scene import R_MJ_CV, Orchard
from harvestvs.transforms import Array


class AppleTruth:
    """Apple ``apple``'s features in arm ``arm``'s eye-in-hand camera and the fixed camera (module docstring).

    ``believed``: the eye-in-hand camera (``T_parent_cam`` = the believed ``T_ec``) and the fixed camera
    (``T_parent_cam`` = the believed ``T_bf``) as the controller has them; ``cams``: the true ones (intrinsics
    only are read), in the same order."""

    def __init__(
        self,
        orchard: Orchard,
        arm: int,
        apple: int,
        believed: tuple[RGBDCamera, RGBDCamera],
        cams: tuple[RGBDCamera, RGBDCamera],
        cam_ids: tuple[int, int],
    ) -> None:
        m = orchard.model
        self.orchard, self.arm = orchard, arm
        self.base_id = m.body(orchard.arms[arm].base).id
        self.flange_id = m.site(orchard.arms[arm].flange).id
        self.R_ce_hat = np.asarray(believed[0].T_parent_cam)[:3, :3].T
        self.R_fb_hat = np.asarray(believed[1].T_parent_cam)[:3, :3].T
        self.K_hat = (believed[0].K, believed[1].K)
        self.K_true = (cams[0].K, cams[1].K)
        self.distortion = tuple(belief_distortion(k, kh) for k, kh in zip(self.K_true, self.K_hat, strict=True))
        self.cam_ids = cam_ids
        self.retarget(apple)

    def retarget(self, apple: int) -> None:
        """Follow ``apple`` from now on."""
        info = self.orchard.apples[apple]
        self.body_id = self.orchard.model.body(info.body).id
        self.radius = float(info.shape.radius)
        self.offset = info.shape.extent_centre()

    def centre(self, data: mujoco.MjData) -> Array:
        """The apple's centre in the world [m] (the middle of its extent)."""
        return data.xpos[self.body_id] + data.xmat[self.body_id].reshape(3, 3) @ self.offset

    def rotations(self, data: mujoco.MjData) -> tuple[Array, Array]:
        """The believed ``R_cam_base`` of the eye-in-hand camera (``R_ce_hat R_eb(q)``) and of the fixed camera."""
        R_wb = data.xmat[self.base_id].reshape(3, 3)
        R_we = data.site_xmat[self.flange_id].reshape(3, 3)
        return self.R_ce_hat @ (R_we.T @ R_wb), self.R_fb_hat

    def _pose(self, data: mujoco.MjData, k: int) -> tuple[Array, Array]:
        c = self.cam_ids[k]
        return data.cam_xmat[c].reshape(3, 3) @ R_MJ_CV.T, data.cam_xpos[c]

    def centre_views(self, data: mujoco.MjData) -> list[tuple[Array, float] | None]:
        """Per camera: the apple centre's true ``(u, v, z [m])`` and ``rho`` [px], or None behind the camera."""
        c = self.centre(data)
        out: list[tuple[Array, float] | None] = []
        for k in range(2):
            R_wc, t_wc = self._pose(data, k)
            x = R_wc.T @ (c - t_wc)
            if x[2] <= self.radius:
                out.append(None)
                continue
            K = self.K_true[k]
            a = K @ x
            rho = 0.5 * (K[0, 0] + K[1, 1]) * self.radius / x[2]
            out.append((np.array([a[0] / x[2], a[1] / x[2], x[2]]), float(rho)))
        return out

    def rows(self, centre: Array, rho: float, k: int, R_cam_base: Array) -> Array:
        """Camera ``k``'s three feature rows from a (noisy) centre ``(u, v, d)`` and radius: the perception's call."""
        return apple_points(centre, rho, R_cam_base, self.K_hat[k])

    def points(self, data: mujoco.MjData) -> Array:
        """(2, 3, 3) each camera's three points in the world [m] whose true projection is the noise-free feature
        (behind a camera: its centre repeated, which its projection rejects)."""
        c = self.centre(data)
        Rs = self.rotations(data)
        out = np.empty((2, 3, 3))
        for k in range(2):
            R_wc, t_wc = self._pose(data, k)
            x = R_wc.T @ (c - t_wc)
            if x[2] <= self.radius:
                out[k] = c
                continue
            pts = denoted_points(x, self.radius, Rs[k], self.distortion[k])
            out[k] = pts @ R_wc.T + t_wc
        return out
