"""Fruit motions relative to the arm (spec section 7): circle, rectangle, static.

*circle*: the target apple's twig (a mocap anchor) is driven around a circle in the wall plane
(x-z); the apple hangs from it physically, so it swings and lags like a real one.
*rectangle*: the mobile base drives a rectangle in the ground plane (along the wall and
towards it), so the fruit moves relative to the arm base while the fixed camera rides along.
Corners are rounded with radius ``corner`` [m]; speed ramps in smoothly over ``ramp`` [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import mujoco
import numpy as np

from harvestvs.servo.trajectories import quintic
from harvestvs.sim.scene import Orchard
from harvestvs.transforms import Array
from harvestvs.validation import FieldError, bounded, check_fields

MotionKind = Literal["circle", "rectangle", "static"]


class FruitMotion(Protocol):
    def apply(self, data: mujoco.MjData, t: float) -> None: ...


@dataclass(frozen=True)
class MotionConfig:
    kind: MotionKind = "circle"
    """How the target apple's twig moves: ``circle`` (the paper's first experiment), ``rectangle`` (the base driving
    along the wall, the second) or ``static``."""
    radius: float = bounded(0.05, ge=0, le=0.5)
    """Circle radius [m]."""
    frequency: float = bounded(0.2, ge=0, le=10)
    """Circle frequency [Hz]."""
    width: float = bounded(0.16, ge=0, le=2)
    """Rectangle side along the wall [m]."""
    height: float = bounded(0.08, ge=0, le=1)
    """Rectangle side towards the wall [m]."""
    speed: float = bounded(0.04, ge=0, le=2)
    """Rectangle path speed [m/s]."""
    corner: float = bounded(0.015, ge=0, le=0.5)
    """Rectangle corner radius [m] (at most half the shorter side)."""
    ramp: float = bounded(1.0, ge=0, le=60)
    """Smooth start [s]."""

    def __post_init__(self) -> None:
        if self.kind not in ("circle", "rectangle", "static"):
            raise FieldError("MotionConfig", "kind", f"must be circle, rectangle or static, got {self.kind!r}")
        check_fields(self)
        if self.corner > 0.5 * min(self.width, self.height):
            raise FieldError(
                "MotionConfig", "corner", f"must be at most half the shorter rectangle side, got {self.corner!r}"
            )
        if self.kind == "rectangle" and min(self.width, self.height) <= 0:
            raise FieldError("MotionConfig", "width", "and height must be positive for a rectangle")


class StaticMotion:
    def apply(self, data: mujoco.MjData, t: float) -> None:
        return None


class CircleMotion:
    """Anchor of the apple at ``a0 + A(t) r (cos(w t) - 1, 0, sin(w t))``, ``A`` a quintic ramp 0 -> 1."""

    def __init__(self, orchard: Orchard, apple: int, cfg: MotionConfig) -> None:
        body = orchard.model.body(orchard.apples[apple].anchor)
        self.mocap = int(orchard.model.body_mocapid[body.id])
        self.a0 = orchard.model.body_pos[body.id].copy()
        self.cfg = cfg
        self._data: mujoco.MjData | None = None
        self._row = self.a0

    def offset(self, t: float) -> tuple[float, float, float]:
        """The anchor's offset from ``a0`` at time ``t`` [s] [m]."""
        c = self.cfg
        w = 2 * math.pi * c.frequency
        amp = quintic(t / c.ramp)[0] if c.ramp > 0 else 1.0
        r = amp * c.radius
        return r * (math.cos(w * t) - 1.0), 0.0, r * math.sin(w * t)

    def apply(self, data: mujoco.MjData, t: float) -> None:
        row = self._anchor(data)
        off = self.offset(t)
        row[0], row[2] = self.a0[0] + off[0], self.a0[2] + off[2]  # y stays (the offset's y is 0)

    def _anchor(self, data: mujoco.MjData) -> Array:
        """The anchor's row of ``data.mocap_pos`` (a view, kept per ``data``: its buffer never moves)."""
        if data is not self._data:
            self._data, self._row = data, data.mocap_pos[self.mocap]
            self._row[:] = self.a0
        return self._row


class RectangleMotion:
    """Base position targets along a rounded rectangle (arc-length parameterized)."""

    def __init__(self, orchard: Orchard, cfg: MotionConfig) -> None:
        m = orchard.model
        self.act = [m.actuator(f"{j}_servo").id for j in ("base_x", "base_y")]
        self.x0 = np.array([m.joint("base_x").qpos0[0], m.joint("base_y").qpos0[0]])
        self.cfg = cfg
        self.path, self.s = self._build()

    def _build(self) -> tuple[Array, Array]:
        c = self.cfg
        W, H, r = c.width, c.height, c.corner
        pts: list[Array] = []
        # counter-clockwise from the start corner (0, 0), rounded corners
        corners = [(W, 0.0, 0.0), (W, H, 0.5 * np.pi), (0.0, H, np.pi), (0.0, 0.0, 1.5 * np.pi)]
        start = np.array([r, 0.0]) if r > 0 else np.zeros(2)
        pts.append(start)
        for cx, cy, a0 in corners:
            # centre of the fillet: inset by r from the corner along both sides
            inset = {0.0: (-1, 1), 0.5 * np.pi: (-1, -1), np.pi: (1, -1), 1.5 * np.pi: (1, 1)}[a0]
            ctr = np.array([cx + inset[0] * r, cy + inset[1] * r])
            for a in np.linspace(a0 - 0.5 * np.pi, a0, 24):
                pts.append(ctr + r * np.array([np.cos(a), np.sin(a)]))
        pts.append(start)
        P = np.array(pts)
        seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
        keep = np.r_[True, seg > 1e-12]
        P = P[keep]
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))]
        return P - P[0], s

    def arclength(self, t: float) -> float:
        c = self.cfg
        if t <= 0:
            return 0.0
        if c.ramp <= 0:
            return c.speed * t
        # integral of the quintic speed ramp over [0, ramp]: v * ramp / 2, then constant speed
        if t < c.ramp:
            tau = t / c.ramp
            return c.speed * c.ramp * (2.5 * tau**4 - 3 * tau**5 + tau**6)
        return c.speed * (t - 0.5 * c.ramp)

    def offset(self, t: float) -> Array:
        s = self.arclength(t) % self.s[-1]
        return np.array([np.interp(s, self.s, self.path[:, 0]), np.interp(s, self.s, self.path[:, 1])])

    def apply(self, data: mujoco.MjData, t: float) -> None:
        data.ctrl[self.act] = self.x0 + self.offset(t)


def make_motion(orchard: Orchard, apple: int, cfg: MotionConfig) -> FruitMotion:
    if cfg.kind == "circle":
        return CircleMotion(orchard, apple, cfg)
    if cfg.kind == "rectangle":
        return RectangleMotion(orchard, cfg)
    return StaticMotion()
