"""Headless OpenGL backend selection for MuJoCo rendering.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, so the choice is made
here, on ``import harvestvs``, before anything imports mujoco. An explicit ``MUJOCO_GL`` is
always respected. Otherwise: EGL when ``libEGL`` loads (GPU or Mesa), else OSMesa when
``libOSMesa`` loads, else nothing and rendering raises :class:`RenderBackendError` saying
what to install.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

INSTALL_HINT = (
    "no headless OpenGL backend works. On Debian/Ubuntu install one with "
    "`apt-get install -y libegl1 libgl1-mesa-dri` (EGL) or `apt-get install -y libosmesa6` (OSMesa), "
    "or set MUJOCO_GL=egl|osmesa|glfw explicitly."
)


class RenderBackendError(RuntimeError):
    """No OpenGL context could be created for offscreen rendering."""


def _loads(*names: str) -> bool:
    for name in names:
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def available_backends() -> list[str]:
    """Backends whose libraries load on this machine (a context may still fail to start)."""
    found = []
    if _loads("libEGL.so.1", ctypes.util.find_library("EGL") or "libEGL.so"):
        found.append("egl")
    if _loads("libOSMesa.so.8", "libOSMesa.so.6", ctypes.util.find_library("OSMesa") or "libOSMesa.so"):
        found.append("osmesa")
    return found


def configure() -> str | None:
    """Set ``MUJOCO_GL`` (and PyOpenGL's platform) if unset and mujoco is not yet imported."""
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    if "mujoco" in sys.modules or not sys.platform.startswith("linux"):
        return None
    backends = available_backends()
    if not backends:
        return None
    os.environ["MUJOCO_GL"] = backends[0]
    os.environ.setdefault("PYOPENGL_PLATFORM", backends[0])
    return backends[0]
