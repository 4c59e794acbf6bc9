"""The safety layer between the controller and the arm: the same object drives the twin and a real UR.

Every control period the layer takes the controller's command (joint torques ``tau`` [N m], and the joint-velocity
reference ``dq_r`` [rad/s] for a velocity-streaming arm) with the measured state, and returns what the arm may get:

- **enable step**: until :meth:`SafetyLayer.enable`, it holds the arm where it was found (nothing the controller
  says reaches the arm);
- **joint margins**: within ``position_margin`` of a joint limit a spring-damper wall pushes the joint back and the
  controller's push outward is dropped; at ``position_stop`` from the limit it is a fault;
- **joint speed**: above ``speed_limit`` the controller's torque that would speed the joint up is replaced by
  damping toward the limit; above ``speed_stop`` x the limit, a fault;
- **torque and torque rate**: a command above ``torque_stop`` x the limit is a fault; otherwise clipped to ``torque_limit``, and the rise of the effort above gravity to
  ``torque_rate`` (per joint; effort is shed at once);
- **workspace**: when the tool point ``p + lookahead v`` leaves the box shrunk by ``workspace_margin``, a fault;
- **stale frames**: no valid camera frame for ``stale_s`` -> hold; a valid frame within ``hold_s`` resumes,
  otherwise the torque ramps down;
- **non-finite** command -> fault; non-finite state -> stop at once (brakes: the state cannot be trusted).

A fault latches: *hold* (joint PD about where the arm was, on the nominal gravity model) for ``hold_s``, then *ramp*
(the PD scaled to zero over ``ramp_s``, leaving gravity compensation, which a UR's torque interface does itself),
then *stopped* (the arm's brakes or protective stop). Hold torque ``tau = g(q) + Kp (q_h - q) - Kd dq``.
No MuJoCo here: the layer knows the arm through its nominal model only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import pinocchio as pin

from harvestvs.robot.fast import FastKinematics
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.robot.pinocchio_model import build_model
from harvestvs.transforms import Array
from harvestvs.validation import FieldError, bounded, check_fields

JOINT_TUPLES = (
    "wall_stiffness", "wall_damping", "speed_limit", "speed_damping", "torque_limit", "torque_rate", "hold_kp", "hold_kd",
)  # fmt: skip
State = Literal["disabled", "running", "hold", "ramp", "stopped"]


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety layer (module docstring); per-joint tuples are base to wrist 3."""

    position_margin: float = bounded(0.15, gt=0, le=1.0)
    """Width of the wall inside each joint limit [rad]."""
    position_stop: float = bounded(0.03, gt=0, le=1.0)
    """A joint closer than this to its limit is a fault [rad] (smaller than ``position_margin``)."""
    wall_stiffness: tuple[float, ...] = bounded((300.0, 300.0, 300.0, 30.0, 30.0, 30.0), gt=0, le=1e5, integer=False)
    """Stiffness of the joint wall [N m/rad]."""
    wall_damping: tuple[float, ...] = bounded((40.0, 40.0, 30.0, 4.0, 4.0, 2.0), ge=0, le=1e4, integer=False)
    """Damping of the joint wall [N m s/rad]."""
    speed_limit: tuple[float, ...] = bounded((2.0, 2.0, 2.0, 2.5, 2.5, 2.5), gt=0, le=10, integer=False)
    """Joint speed the layer holds the arm to [rad/s] (a UR5 can do pi; the servo peaks at ~1.8 on joint 1 and 5)."""
    speed_stop: float = bounded(1.4, gt=1, le=10)
    """A joint faster than this times its ``speed_limit`` is a fault."""
    speed_damping: tuple[float, ...] = bounded((60.0, 60.0, 60.0, 6.0, 6.0, 6.0), gt=0, le=1e4, integer=False)
    """Damping toward the speed limit once over it [N m s/rad]."""
    torque_limit: tuple[float, ...] = bounded(UR5.torque_limit, gt=0, le=1e3, integer=False)
    """Largest torque sent [N m] (UR5: 150 on the shoulder and elbow, 28 on the wrists)."""
    torque_stop: float = bounded(2.0, gt=1, le=100)
    """A command above this times ``torque_limit`` on any joint is a fault (the controller saturates at 1x itself:
    more is a controller or gain error)."""
    torque_rate: tuple[float, ...] = bounded(
        (30_000.0, 30_000.0, 30_000.0, 5600.0, 5600.0, 5600.0), gt=0, le=1e7, integer=False
    )
    """Largest change of the torque sent [N m/s] (the torque limit in 5 ms: a step from rest to full torque is
    spread over 5 ms; the servo's frame-to-frame steps stay below it on the wrists)."""
    workspace_lo: tuple[float, ...] = bounded((-1.0, -1.0, -0.2), ge=-10, le=10, integer=False)
    """Lower corner of the tool's box in the arm's base frame [m]."""
    workspace_hi: tuple[float, ...] = bounded((1.0, 1.0, 1.2), ge=-10, le=10, integer=False)
    """Upper corner of the tool's box [m]."""
    workspace_margin: float = bounded(0.03, ge=0, le=1.0)
    """The box is shrunk by this much [m] for the check, so the stop ends inside it."""
    lookahead_s: float = bounded(0.15, ge=0, le=2.0)
    """The check uses ``p + lookahead v`` [s]: the hold's stopping time at the tool's speed."""
    tool_offset: float = bounded(0.15, ge=0, le=1.0)
    """The tool point, this far [m] along the flange's z axis (the gripper's cups)."""
    stale_s: float = bounded(0.25, gt=0, le=10)
    """No valid camera frame for this long [s] -> hold."""
    hold_s: float = bounded(1.0, ge=0, le=60)
    """How long a hold lasts [s] before the torque ramps down (a stale hold resumes if frames return)."""
    ramp_s: float = bounded(0.5, gt=0, le=60)
    """Time to ramp the hold torque down to gravity compensation [s]."""
    hold_kp: tuple[float, ...] = bounded((400.0, 400.0, 300.0, 60.0, 60.0, 30.0), ge=0, le=1e5, integer=False)
    """Hold stiffness [N m/rad]."""
    hold_kd: tuple[float, ...] = bounded((40.0, 40.0, 30.0, 4.0, 4.0, 2.0), ge=0, le=1e4, integer=False)
    """Hold damping [N m s/rad]."""
    velocity_gain: float = bounded(5.0, gt=0, le=100)
    """Velocity-streaming arms: the hold's joint velocity ``velocity_gain (q_h - q)`` [1/s]."""

    def __post_init__(self) -> None:
        check_fields(self)
        for name in JOINT_TUPLES:
            if len(getattr(self, name)) != 6:
                raise FieldError("SafetyConfig", name, f"needs 6 entries (one per joint), got {getattr(self, name)}")
        for name in ("workspace_lo", "workspace_hi"):
            if len(getattr(self, name)) != 3:
                raise FieldError("SafetyConfig", name, f"needs 3 entries (x, y, z), got {getattr(self, name)}")
        lo, hi = np.asarray(self.workspace_lo), np.asarray(self.workspace_hi)
        if np.any(hi - lo <= 2 * self.workspace_margin):
            raise FieldError("SafetyConfig", "workspace_hi", "must exceed workspace_lo by more than twice the margin")
        if self.position_stop >= self.position_margin:
            raise FieldError("SafetyConfig", "position_stop", "must be smaller than position_margin")


class SafeCommand(NamedTuple):
    """What the arm gets this period: torques [N m], joint-velocity reference [rad/s], and whether to brake."""

    tau: Array
    dq_r: Array
    state: State
    brake: bool


@dataclass
class SafetyEvent:
    """A change of the layer's state: time [s], the new state and why."""

    t: float
    state: State
    reason: str


@dataclass
class Worst:
    """The worst values the layer saw (the fault table's numbers)."""

    joint_to_limit: float = math.inf
    """Closest any joint came to its limit [rad]."""
    speed_ratio: float = 0.0
    """Largest ``|dq| / speed_limit``."""
    torque_ratio: float = 0.0
    """Largest ``|tau sent| / torque_limit``."""
    torque_rate_ratio: float = 0.0
    """Largest rise of the effort sent in one period over ``torque_rate dt``."""
    outside_box: float = -math.inf
    """Largest distance of the tool point outside the box [m] (negative: it stayed that far inside)."""
    clipped_steps: int = 0
    """Periods in which a torque or its rate was clipped."""


@dataclass
class SafetyLayer:
    """The layer (module docstring). Call :meth:`filter` once per control period."""

    cfg: SafetyConfig = field(default_factory=SafetyConfig)
    dt: float = 2e-3
    params: UR5Params = UR5
    gravity: Callable[[Array], Array] | None = None
    """``g(q)`` [N m] of the nominal model (default: pinocchio on ``params``)."""

    def __post_init__(self) -> None:
        c = self.cfg
        self.state: State = "disabled"
        self.events: list[SafetyEvent] = []
        self.worst = Worst()
        self._kin = FastKinematics(self.params)
        self._qlim = np.asarray(self.params.position_limit, float)
        self._k_wall = np.asarray(c.wall_stiffness, float)
        self._d_wall = np.asarray(c.wall_damping, float)
        self._vlim = np.asarray(c.speed_limit, float)
        self._dv = np.asarray(c.speed_damping, float)
        self._tlim = np.asarray(c.torque_limit, float)
        self._rate = np.asarray(c.torque_rate, float) * self.dt
        self._lo = np.asarray(c.workspace_lo, float)
        self._hi = np.asarray(c.workspace_hi, float)
        self._kp, self._kd = np.asarray(c.hold_kp, float), np.asarray(c.hold_kd, float)
        if self.gravity is None:
            model = build_model(self.params)
            data = model.createData()
            self.gravity = lambda q: np.asarray(pin.computeGeneralizedGravity(model, data, q))
        self._q_hold: Array | None = None
        self._since = 0.0
        self._tau_prev: Array | None = None
        self._stale = False

    # -- state changes ------------------------------------------------------------------------------------------
    def _to(self, t: float, state: State, reason: str) -> None:
        if state != self.state:
            self.state, self._since = state, t
            self.events.append(SafetyEvent(t, state, reason))

    def enable(self, t: float) -> None:
        """The operator's go: from the next period the controller's command reaches the arm."""
        if self.state == "disabled":
            self._to(t, "running", "enabled")

    def fault(self, t: float, reason: str) -> None:
        """Hold where the arm is, then ramp down and stop (latched: a new layer restarts)."""
        if self.state in ("disabled", "running") or (self.state == "hold" and self._stale):
            self._stale = False
            self._to(t, "hold", reason)

    def stop(self, t: float, reason: str = "operator stop") -> None:
        """A stop asked for (Ctrl-C): the same hold, ramp and brake as a fault."""
        self.fault(t, reason)

    @property
    def done(self) -> bool:
        """Whether the arm is stopped (brakes on): nothing more will move it."""
        return self.state == "stopped"

    # -- the filter ---------------------------------------------------------------------------------------------
    def tool_point(self, q: Array) -> tuple[Array, Array]:
        """The tool point [m] and its Jacobian (3x6) in the base frame."""
        T, J = self._kin(q)
        z = T[:3, 2]
        p = T[:3, 3] + self.cfg.tool_offset * z
        Jv = J[:3] - self.cfg.tool_offset * np.cross(z, J[3:].T).T
        return p, Jv

    def filter(self, t: float, q: Array, dq: Array, tau: Array, dq_r: Array | None, frame_age: float) -> SafeCommand:
        """What the arm may get at ``t`` [s] from the controller's ``tau`` [N m] and ``dq_r`` [rad/s] at state ``q``,
        ``dq``; ``frame_age``: time since the last valid camera frame [s] (inf: none yet)."""
        c = self.cfg
        q, dq = np.asarray(q, float), np.asarray(dq, float)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            self._to(t, "stopped", "non-finite joint state")
            zero = np.zeros(6)
            return SafeCommand(zero, zero, self.state, True)
        if self._q_hold is None:
            self._q_hold = q.copy()
        g = self.gravity(q)  # type: ignore[misc]
        tau = np.asarray(tau, float)
        dq_r = np.zeros(6) if dq_r is None else np.asarray(dq_r, float)
        p, Jv = self.tool_point(q)
        if self.state == "running":
            self._checks(t, q, dq, tau, dq_r, frame_age, p, Jv @ dq)
        elif self.state == "hold" and self._stale and frame_age < c.stale_s:
            self._stale = False
            self._to(t, "running", "valid frames again")
        if self.state in ("hold", "ramp") and t - self._since >= (c.hold_s if self.state == "hold" else c.ramp_s):
            self._to(
                t,
                "ramp" if self.state == "hold" else "stopped",
                "hold ended" if self.state == "hold" else "ramped down",
            )
        if self.state == "running":
            out_tau, out_v = self._shape(q, dq, tau, dq_r, g)
            self._q_hold = q.copy()
        elif self.state == "stopped":
            out_tau, out_v = g.copy(), np.zeros(6)
        else:  # disabled, hold, ramp: PD about the hold pose on gravity
            scale = 1.0 if self.state != "ramp" else max(0.0, 1.0 - (t - self._since) / c.ramp_s)
            err = self._q_hold - q
            out_tau = g + scale * (self._kp * err - self._kd * dq)
            out_v = scale * np.clip(c.velocity_gain * err, -self._vlim, self._vlim)
        out_tau = self._limit_torque(out_tau, g)
        self._account(q, dq, out_tau, g, p)
        return SafeCommand(out_tau, out_v, self.state, self.state == "stopped")

    def _checks(
        self, t: float, q: Array, dq: Array, tau: Array, dq_r: Array, frame_age: float, p: Array, v: Array
    ) -> None:
        c = self.cfg
        if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(dq_r))):
            return self.fault(t, "non-finite command")
        if np.any(np.abs(tau) > c.torque_stop * self._tlim):
            j = int(np.argmax(np.abs(tau) / self._tlim))
            return self.fault(
                t, f"joint {j + 1} commanded {abs(tau[j]):.0f} N m ({abs(tau[j]) / self._tlim[j]:.1f}x its limit)"
            )
        room = self._qlim - np.abs(q)
        if np.any(room < c.position_stop):
            j = int(np.argmin(room))
            return self.fault(t, f"joint {j + 1} within {c.position_stop:g} rad of its limit")
        if np.any(np.abs(dq) > c.speed_stop * self._vlim):
            j = int(np.argmax(np.abs(dq) / self._vlim))
            return self.fault(t, f"joint {j + 1} at {abs(dq[j]):.2f} rad/s (limit {self._vlim[j]:g})")
        ahead = p + c.lookahead_s * v
        if np.any(ahead < self._lo + c.workspace_margin) or np.any(ahead > self._hi - c.workspace_margin):
            return self.fault(t, f"tool at {np.round(p, 3).tolist()} m heading out of the workspace box")
        if frame_age > c.stale_s:
            self._stale = True
            self._to(t, "hold", f"no valid camera frame for {frame_age:.2f} s")
        return None

    def _shape(self, q: Array, dq: Array, tau: Array, dq_r: Array, g: Array) -> tuple[Array, Array]:
        """The running command: joint walls, then the speed limit (torque and velocity reference)."""
        c = self.cfg
        u = tau - g  # what the controller adds to gravity
        v = dq_r.copy()
        edge = self._qlim - c.position_margin
        over = np.abs(q) - edge  # > 0: inside the wall
        wall = over > 0
        if np.any(wall):
            s = np.sign(q)
            out = wall & (s * u > 0)
            u[out] = 0.0
            u[wall] -= s[wall] * self._k_wall[wall] * over[wall] + self._d_wall[wall] * dq[wall]
            v[wall & (s * v > 0)] = 0.0
        fast = np.abs(dq) > self._vlim
        if np.any(fast):
            s = np.sign(dq)
            up = fast & (s * u > 0)
            u[up] = 0.0
            u[fast] -= self._dv[fast] * (dq[fast] - s[fast] * self._vlim[fast])
        return g + u, np.clip(v, -self._vlim, self._vlim)

    def _limit_torque(self, tau: Array, g: Array) -> Array:
        """Clip to the torque limits, and the rise of the effort above gravity ``|tau - g|`` to the torque rate
        (shedding effort is never slowed: the layer's own holds and stops act at once)."""
        out = np.clip(tau, -self._tlim, self._tlim)
        if self._tau_prev is not None:
            stepped = np.clip(out, self._tau_prev - self._rate, self._tau_prev + self._rate)
            rising = np.abs(out - g) > np.abs(self._tau_prev - g)
            out = np.where(rising, stepped, out)
        if np.any(out != tau):
            self.worst.clipped_steps += 1
        return out

    def _account(self, q: Array, dq: Array, tau: Array, g: Array, p: Array) -> None:
        w = self.worst
        w.joint_to_limit = min(w.joint_to_limit, float(np.min(self._qlim - np.abs(q))))
        w.speed_ratio = max(w.speed_ratio, float(np.max(np.abs(dq) / self._vlim)))
        w.torque_ratio = max(w.torque_ratio, float(np.max(np.abs(tau) / self._tlim)))
        if self._tau_prev is not None:
            rise = np.abs(tau - g) - np.abs(self._tau_prev - g)
            w.torque_rate_ratio = max(w.torque_rate_ratio, float(np.max(rise / self._rate)))
        w.outside_box = max(w.outside_box, float(np.max(np.concatenate([self._lo - p, p - self._hi]))))
        self._tau_prev = tau
