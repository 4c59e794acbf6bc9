"""Joint-space moves between the visual phases, and the torque law that follows them (no MuJoCo).

A :class:`JointPath` runs through joint waypoints (piecewise linear in the path parameter ``s``, segments in
proportion to their largest joint change) with the quintic time scaling ``s(t / T)``; ``T`` keeps every
joint's peak speed at most ``joint_speed``.
:class:`JointTracker` follows it with the Slotine-Li law on the arm's *estimated* dynamics (the same
``Y_d theta_d_hat`` the visual servo uses, spec section 4)::

    q_dot_r = q_dot_d - Lam (q - q_d),   q_ddot_r = q_ddot_d - Lam (q_dot - q_dot_d)
    s = q_dot - q_dot_r,                 tau = Y_d(q, q_dot, q_dot_r, q_ddot_r) theta_d_hat - K s
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from harvestvs.robot import _kernels as kernels
from harvestvs.robot.fast import Placements
from harvestvs.robot.params import UR5
from harvestvs.transforms import Array

_ZERO6 = np.zeros(6)
QUINTIC_PEAK = 1.875
"""Peak of ``ds/dtau`` for the quintic smooth step."""


@dataclass(frozen=True)
class JointPath:
    """Waypoints ``q`` (n, 6) [rad] from ``t0`` [s] over ``duration`` [s] (see the module docstring).

    The path parameter ``s`` runs through the waypoints in proportion to the largest joint change of each
    segment (``knots``), so a short first leg does not take as long as a long second one.
    """

    waypoints: Array
    t0: float
    duration: float

    @classmethod
    def plan(cls, waypoints: Array, t0: float, joint_speed: float, min_duration: float = 0.3) -> JointPath:
        """A path through ``waypoints`` (n, 6) timed so no joint exceeds ``joint_speed`` [rad/s]."""
        w = np.atleast_2d(np.asarray(waypoints, float))
        if w.shape[1] != 6 or not np.all(np.isfinite(w)):
            raise ValueError(f"waypoints must be finite (n, 6) joint angles, got shape {w.shape}")
        if len(w) == 1:
            w = np.vstack([w, w])
        total = float(np.sum(np.max(np.abs(np.diff(w, axis=0)), axis=1)))  # max |dq/ds| is this
        return cls(w, t0, max(min_duration, QUINTIC_PEAK * total / joint_speed))

    @cached_property
    def knots(self) -> Array:
        """Path parameter at each waypoint (0 ... 1); computed once per path (it is read at every control step)."""
        seg = np.max(np.abs(np.diff(self.waypoints, axis=0)), axis=1)
        total = float(np.sum(seg))
        if total <= 0:
            return np.linspace(0.0, 1.0, len(self.waypoints))
        return np.r_[0.0, np.cumsum(seg) / total]

    @property
    def end(self) -> Array:
        return self.waypoints[-1]

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def done(self, t: float) -> bool:
        return t >= self.t_end - 1e-9

    @cached_property
    def _segments(self) -> tuple[list[float], Array]:
        """The knots as a list (for ``bisect``) and each segment's ``dq/ds`` (n-1, 6) (NaN where a segment is empty)."""
        k = self.knots
        span = np.diff(k)
        with np.errstate(divide="ignore", invalid="ignore"):
            slopes = np.diff(self.waypoints, axis=0) / span[:, None]
        return k.tolist(), np.where(span[:, None] > 0, slopes, np.nan)

    def segment(self, t: float) -> tuple[Array, Array, float, float, float]:
        """The path at ``t`` [s] as ``(q_i, slope, u, ds, dds)``: ``q_d = q_i + u slope``, ``q_dot_d = slope ds``,
        ``q_ddot_d = slope dds`` (what :meth:`__call__` returns, and the compiled tracker computes)."""
        T = self.duration
        tau = min(max((t - self.t0) / T, 0.0), 1.0)
        inside = 0.0 < tau < 1.0
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / T if inside else 0.0
        dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / T**2 if inside else 0.0
        k, slopes = self._segments
        i = min(max(bisect.bisect_right(k, s) - 1, 0), len(k) - 2)
        if k[i + 1] - k[i] <= 0:
            return self.waypoints[i + 1], _ZERO6, 0.0, 0.0, 0.0
        return self.waypoints[i], slopes[i], s - k[i], ds, dds

    def __call__(self, t: float) -> tuple[Array, Array, Array]:
        """``q_d, q_dot_d, q_ddot_d`` (6,) at time ``t`` [s]."""
        q_i, slope, u, ds, dds = self.segment(t)
        return q_i + u * slope, slope * ds, slope * dds


def hold_at(q: Array, t: float) -> JointPath:
    """A path that stays at ``q``."""
    return JointPath(np.vstack([q, q]), t, 1e-3)


class JointTracker:
    """Torques that follow a :class:`JointPath` on the estimated dynamics ``theta_d`` (module docstring).

    ``theta_d`` is read at every call (the visual servo's dynamic estimate, shared); ``Lam`` [1/s] and
    ``K`` [N m s/rad] the gains; torques saturate at the UR5 ratings. The law runs in one compiled call
    (``robot._kernels.joint_tracking_torque``).
    """

    def __init__(self, theta_d: Array, lam: float = 10.0, K: tuple[float, ...] = (80, 80, 60, 10, 10, 6)) -> None:
        self.placements = Placements(UR5)
        self.theta_d = theta_d
        self.lam = lam
        self.K = np.asarray(K, float)
        self.lim = np.asarray(UR5.torque_limit, float)

    def __call__(self, path: JointPath, t: float, q: Array, dq: Array) -> Array:
        q_i, slope, u, ds, dds = path.segment(t)
        c, pl = np.ascontiguousarray, self.placements
        return kernels.joint_tracking_torque(
            c(q, dtype=float), c(dq, dtype=float), q_i, slope, u, ds, dds, float(self.lam), self.K, c(self.theta_d),
            self.lim, pl.P_R, pl.P_p, pl.gravity,
        )  # fmt: skip
