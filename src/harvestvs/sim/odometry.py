"""Wheel odometry of the mobile base: the pose along the row the robot believes, drifting with the distance driven.

The base drives straight along the row (+x of the row frame, which is the world at the start). Odometry reads the
distance ``d`` with a scale error ``s`` and integrates a heading that drifts by ``w`` per metre, so after ``d``::

    yaw_odo = yaw_0 + w d,      p_odo = p_0 + R(yaw_0) (1 + s) (d, w d^2 / 2, 0)

``s`` and ``w`` have the configured sizes and a sign drawn per episode (a wheel a little larger than nominal, a
caster that pulls to one side). What the robot derives from the base pose (the fruit's row positions from the
fixed camera, an arm's target in its base frame) goes through this pose; the truth stays with the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvestvs.transforms import Array, make_T, rot_z
from harvestvs.validation import bounded, check_fields


@dataclass(frozen=True)
class OdometryConfig:
    """The base's odometry drift (module docstring)."""

    scale_drift: float = bounded(0.01, ge=0, le=0.2)
    """Size of the odometry's scale error, a fraction of the distance driven (1 %: wheel radius and slip); the
    sign is drawn per episode. 0: exact."""
    yaw_drift_deg_per_m: float = bounded(0.5, ge=0, le=10)
    """Size of the heading drift [deg per metre driven]; the sign is drawn per episode. 0: exact."""

    def __post_init__(self) -> None:
        check_fields(self)


class Odometry:
    """The believed pose of the mobile base from its true pose (module docstring): ``T_start`` is the true pose at
    the start [4x4, world = row frame], ``rng`` draws the signs of the drift."""

    def __init__(self, cfg: OdometryConfig, T_start: Array, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.T_start = np.asarray(T_start, float).copy()
        sign_s, sign_w = rng.choice([-1.0, 1.0], size=2)
        self.scale = float(sign_s * cfg.scale_drift)
        """The episode's scale error ``s`` (signed)."""
        self.yaw_rate = float(sign_w * np.deg2rad(cfg.yaw_drift_deg_per_m))
        """The episode's heading drift ``w`` [rad/m] (signed)."""

    def distance(self, T_true: Array) -> float:
        """Distance [m] driven from the start to the true pose ``T_true`` along the start's heading."""
        d = np.asarray(T_true, float)[:3, 3] - self.T_start[:3, 3]
        return float(self.T_start[:3, 0] @ d)

    def believed(self, T_true: Array) -> Array:
        """The pose [4x4, row frame] odometry reports for the true pose ``T_true``."""
        d = self.distance(T_true)
        R0, p0 = self.T_start[:3, :3], self.T_start[:3, 3]
        R_rel = R0.T @ np.asarray(T_true, float)[:3, :3]  # the true turn since the start (none on a straight row)
        step = (1.0 + self.scale) * np.array([d, 0.5 * self.yaw_rate * d * d, 0.0])
        return make_T(R0 @ rot_z(self.yaw_rate * d) @ R_rel, p0 + R0 @ step)


__all__ = ["Odometry", "OdometryConfig"]
