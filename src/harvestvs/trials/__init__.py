"""One trial: a closed-loop tracking run or a harvest episode, its metrics, result object, figures and video."""

from harvestvs import _gl

_gl.configure()  # before anything here imports mujoco (MUJOCO_GL is read once, at its import)
