"""Fault injection for the safety layer (``harvestvs drive --inject FAULT@T``, docs/safety.md).

- ``camera_stops``: no capture arrives after ``T`` (a camera unplugged);
- ``nan_frame``: the first frame after ``T`` has every feature NaN (a corrupt frame);
- ``torque_x10``: the controller's torques are multiplied by 10 from ``T`` on (a gain error);
- ``target_outside``: the workspace box is moved so its face lies 3 cm beyond the stopping margin in front of the
  tool, along the eye-in-hand camera's axis: the servo's approach heads out of the workspace.

No MuJoCo here: the injectors wrap the loop's camera source, its frame and command filters and its safety layer.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from harvestvs.hardware.safety import SafetyLayer
from harvestvs.robot.kinematics import flange_pose

FAULTS = ("camera_stops", "nan_frame", "torque_x10", "target_outside")
"""What the safety layer is tested against."""


def parse(spec: str) -> tuple[str, float]:
    """``FAULT@T`` -> (fault, T [s]; 2 s without ``@T``), or a one-line error."""
    name, _, at = spec.partition("@")
    if name not in FAULTS:
        raise ValueError(f"--inject must be one of {', '.join(FAULTS)} with @SECONDS, got {spec!r}")
    try:
        t_at = float(at) if at else 2.0
    except ValueError:
        raise ValueError(f"--inject {spec}: the time after @ must be a number of seconds") from None
    if not t_at >= 0:
        raise ValueError(f"--inject {spec}: the time after @ must be >= 0 s")
    return name, t_at


def inject(loop: Any, spec: str) -> str:
    """Arm a fault injector on ``loop`` from ``FAULT@T`` (T [s] after the start)."""
    name, t_at = parse(spec)
    if name == "camera_stops":
        poll = loop.cameras.poll
        loop.cameras.poll = lambda t: None if t >= t_at else poll(t)
    elif name == "nan_frame":
        done = [False]

        def nan_frame(t: float, frame: Any) -> Any:  # the first frame after t_at: every feature NaN
            if t >= t_at and not done[0]:
                done[0] = True
                return replace(frame, y=np.full(9, np.nan), y_f=np.full(9, np.nan))
            return frame

        loop.frame_filter = nan_frame
    elif name == "torque_x10":
        loop.cmd_filter = lambda t, tau: tau * 10.0 if t >= t_at else tau
    else:
        return workspace_ahead(loop)
    return f"{name} at {t_at:g} s"


def workspace_ahead(loop: Any, room: float = 0.03) -> str:
    """Move the workspace box's face to ``room`` [m] beyond the stopping margin in front of the tool, along the
    eye-in-hand camera's axis (toward the fruit): the servo's target then lies outside the workspace."""
    layer = loop.safety
    st = loop.arm.read()
    p, _ = layer.tool_point(st.q)
    axis = (flange_pose(st.q) @ loop.servo.calibration.eih.T_parent_cam)[:3, 2]
    lo, hi = np.array(layer.cfg.workspace_lo), np.array(layer.cfg.workspace_hi)
    k = int(np.argmax(np.abs(axis)))
    face = p[k] + np.sign(axis[k]) * (layer.cfg.workspace_margin + room)
    if axis[k] > 0:
        hi[k] = face
    else:
        lo[k] = face
    loop.safety = SafetyLayer(
        replace(layer.cfg, workspace_lo=tuple(lo), workspace_hi=tuple(hi)), layer.dt, layer.params
    )
    return f"workspace box face at {face:.3f} m on {'xyz'[k]}, {room * 100:g} cm beyond the stopping margin, toward the fruit"
