"""The digital twin in MuJoCo: the orchard, the arms, rendering, sensors, apples, suction cups."""

from harvestvs import _gl

_gl.configure()  # before anything here imports mujoco (MUJOCO_GL is read once, at its import)
