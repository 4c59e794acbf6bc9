"""``harvestvs view``: a run live in MuJoCo's interactive viewer, desired features drawn as rings.

The desired image points are back-projected through the true eye-in-hand camera at its current
pose and shown as small white spheres next to the apple's coloured markers.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from harvestvs.sim.config import eih_cam
from harvestvs.sim.scene import camera_pose_world
from harvestvs.trials.closed_loop import RunConfig, run_closed_loop


class NoDisplayError(RuntimeError):
    """The viewer needs a desktop session."""


def check_display() -> None:
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise NoDisplayError(
            "harvestvs view needs a display (no DISPLAY or WAYLAND_DISPLAY is set). On a headless machine use "
            "`harvestvs run CONFIG --video` for an mp4 of the run instead, or forward X11 (ssh -X)."
        )
    if os.environ.get("MUJOCO_GL", "glfw") in ("egl", "osmesa"):
        raise NoDisplayError(
            "harvestvs view needs an on-screen OpenGL context, but MUJOCO_GL is set to a headless backend; "
            "run it with MUJOCO_GL=glfw."
        )


def view(cfg: RunConfig, realtime: bool = True) -> None:
    """Run ``cfg`` with the passive viewer open; closes when the run ends or the window is closed."""
    check_display()
    import mujoco
    import mujoco.viewer

    state: dict[str, object] = {}

    def hook(orchard, data, t, y_d):
        viewer = state.get("viewer")
        if viewer is None:
            viewer = mujoco.viewer.launch_passive(orchard.model, data)
            state["viewer"], state["t0"] = viewer, time.perf_counter()
        if not viewer.is_running():  # type: ignore[attr-defined]
            return True
        name = eih_cam(orchard.config.target_arm)
        cam = orchard.camera(name).model
        T = camera_pose_world(orchard, data, name)
        scn = viewer.user_scn  # type: ignore[attr-defined]
        scn.ngeom = 0
        for j in range(3):
            y = np.array([y_d[3 * j], y_d[3 * j + 1], y_d[3 * j + 2] / 1000.0])
            x = cam.back_project(y)
            p = T[:3, :3] @ x + T[:3, 3]
            mujoco.mjv_initGeom(
                scn.geoms[scn.ngeom],
                mujoco.mjtGeom.mjGEOM_SPHERE,
                np.array([0.004, 0, 0]),
                p,
                np.eye(3).ravel(),
                np.array([1, 1, 1, 0.8], np.float32),
            )
            scn.ngeom += 1
        viewer.sync()  # type: ignore[attr-defined]
        if realtime:
            lag = t - (time.perf_counter() - float(state["t0"]))  # type: ignore[arg-type]
            if lag > 0:
                time.sleep(lag)
        return None

    run_closed_loop(cfg, hook=hook)
    viewer = state.get("viewer")
    if viewer is not None:
        viewer.close()  # type: ignore[attr-defined]
