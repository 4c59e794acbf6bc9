"""A run you can scrub through: one ``.rrd`` file (the ``viz`` extra, rerun-sdk) with everything on one timeline.

Entities, in the target arm's base frame (metres, z up):

- ``world/arm``: the arm's joint origins as a line strip, from the logged joints through the nominal kinematics;
- ``world/arm/eih``: the eye-in-hand camera (its pose at each sample and a pinhole), ``world/fixed``: the fixed one;
- ``world/fruit``: the target's three markers, back-projected from their true image through the true camera
  (what the twin knows; absent for a drive on hardware);
- ``world/arm/eih/image``, ``world/fixed/image``: the cameras' frames where the run has them (JPEG), the detected
  target's box, the features seen (``y`` true, ``y_hat`` estimated), the desired features ``y_d`` and the path the
  desired centre takes;
- ``errors/*``, ``torques/joint_k``, ``theta/*``: time series (per-feature image error [px], RMS [px], joint
  torques [N m], the norms of the adaptive estimates).

Time series go in as columns (``send_columns``: one call per entity); poses, points and images per logged sample,
decimated to ``max_hz``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.robot.kinematics import link_frames
from harvestvs.transforms import Array


def _rr() -> Any:
    try:
        import rerun as rr
    except ImportError as err:
        raise ImportError(f"--rerun needs rerun-sdk ({err}): pip install 'harvestvs[viz]'") from None
    return rr


def _pinhole(rr: Any, cam: RGBDCamera) -> Any:
    i = cam.intrinsics
    return rr.Pinhole(
        focal_length=[i.fu, i.fv],
        principal_point=[i.u0, i.v0],
        resolution=[i.width, i.height],
        image_plane_distance=0.1,
    )


def _uv(y: Array) -> Array:
    return np.asarray(y, float).reshape(3, 3)[:, :2]


def _back_project(cam: RGBDCamera, T_b_c: Array, y: Array) -> Array:
    """The markers of ``y`` (9,) [m] in the base frame, through ``cam`` at pose ``T_b_c``."""
    return cam.back_project(np.asarray(y, float).reshape(3, 3)) @ T_b_c[:3, :3].T + T_b_c[:3, 3]


class RerunLog:
    """Writes one ``.rrd`` (module docstring): :meth:`series` for a run's time series, :meth:`image` per frame."""

    def __init__(self, path: str | Path, eih: RGBDCamera, fixed: RGBDCamera, app: str = "harvestvs") -> None:
        rr = _rr()
        self.rr, self.path, self.eih, self.fixed = rr, Path(path), eih, fixed
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(app)
        self.rec.save(str(self.path))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(
            "world/fixed",
            rr.Transform3D(translation=fixed.T_parent_cam[:3, 3], mat3x3=fixed.T_parent_cam[:3, :3]),
            static=True,
        )
        self.rec.log("world/fixed", _pinhole(rr, fixed), static=True)
        self.rec.log("world/arm/eih", _pinhole(rr, eih), static=True)
        self.images = 0

    def _at(self, t: float) -> None:
        self.rec.set_time("sim_time", duration=float(t))

    def image(self, t: float, camera: str, rgb: np.ndarray, box: Array | None = None) -> None:
        """A camera's frame at ``t`` [s] (``camera``: ``eih`` or ``fixed``) with the detected target's box [px]."""
        rr = self.rr
        self._at(t)
        path = "world/arm/eih/image" if camera == "eih" else "world/fixed/image"
        self.rec.log(path, rr.Image(rgb).compress(jpeg_quality=80))
        if box is not None and np.all(np.isfinite(box)):
            x0, y0, x1, y1 = (float(v) for v in box)
            self.rec.log(
                f"{path}/target", rr.Boxes2D(array=[x0, y0, x1 - x0, y1 - y0], array_format=rr.Box2DFormat.XYWH)
            )
        self.images += 1

    def series(self, s: dict[str, Array], max_hz: float = 25.0) -> None:
        """A run's (or a drive's) logged series: ``t``, ``q``, ``tau``, ``y_d``, ``y_hat`` and where present ``y``
        (true), ``y_f``, ``y_f_hat``, ``theta_norms``, ``target_box``."""
        rr = self.rr
        t = np.asarray(s["t"], float)
        n = len(t)
        times = rr.TimeColumn("sim_time", duration=t)
        y_true = s.get("y", s.get("y_true"))
        y_ref = s["y_d"]
        measured = y_true if y_true is not None and np.any(np.isfinite(y_true)) else s["y_hat"]
        err = np.linalg.norm(_uv_all(measured) - _uv_all(y_ref), axis=-1)  # (n, 3) [px]
        for k in range(3):
            self.rec.send_columns(
                f"errors/feature_{k + 1}", indexes=[times], columns=rr.Scalars.columns(scalars=err[:, k])
            )
        rms = np.sqrt(np.mean(err**2, axis=1))
        self.rec.send_columns("errors/rms_px", indexes=[times], columns=rr.Scalars.columns(scalars=rms))
        tau = np.asarray(s["tau"], float)
        for j in range(tau.shape[1]):
            self.rec.send_columns(
                f"torques/joint_{j + 1}", indexes=[times], columns=rr.Scalars.columns(scalars=tau[:, j])
            )
        if "theta_norms" in s:
            th = np.asarray(s["theta_norms"], float)
            for j, name in enumerate(("kinematic", "mapping", "dynamics")[: th.shape[1]]):
                self.rec.send_columns(f"theta/{name}", indexes=[times], columns=rr.Scalars.columns(scalars=th[:, j]))
        every = max(1, round(1.0 / (max_hz * (t[1] - t[0])))) if n > 1 else 1
        centre_path: list[Array] = []
        for i in range(0, n, every):
            self._at(t[i])
            q = np.asarray(s["q"][i], float)
            if not np.all(np.isfinite(q)):
                continue
            frames = link_frames(q)
            self.rec.log("world/arm", rr.LineStrips3D([np.array([T[:3, 3] for T in frames])], radii=0.02))
            T_b_c = frames[-1] @ np.asarray(self.eih.T_parent_cam)
            self.rec.log("world/arm/eih", rr.Transform3D(translation=T_b_c[:3, 3], mat3x3=T_b_c[:3, :3]))
            img = "world/arm/eih/image"
            centre_path.append(_uv(y_ref[i]).mean(axis=0))
            self.rec.log(f"{img}/desired", rr.Points2D(_uv(y_ref[i]), colors=[0, 200, 0], radii=3))
            self.rec.log(f"{img}/desired_path", rr.LineStrips2D([np.array(centre_path)], colors=[0, 160, 0]))
            self.rec.log(f"{img}/estimated", rr.Points2D(_uv(s["y_hat"][i]), colors=[0, 120, 255], radii=3))
            if y_true is not None and np.all(np.isfinite(y_true[i])):
                self.rec.log(f"{img}/true", rr.Points2D(_uv(y_true[i]), colors=[255, 40, 40], radii=3))
                self.rec.log(
                    "world/fruit",
                    rr.Points3D(_back_project(self.eih, T_b_c, y_true[i]), colors=[220, 30, 30], radii=0.01),
                )
            for key, colour in (("y_f", [255, 40, 40]), ("y_f_hat", [0, 120, 255])):
                if key in s and np.all(np.isfinite(s[key][i])):
                    self.rec.log(f"world/fixed/image/{key}", rr.Points2D(_uv(s[key][i]), colors=colour, radii=3))

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.rec = None


def _uv_all(y: Array) -> Array:
    return np.asarray(y, float).reshape(len(y), 3, 3)[..., :2]
