"""Desired image trajectories with exact first and second derivatives (spec sections 5, 7).

Nine numbers for six joints: a desired image is feasible only if it is the image of the three
feature points under some camera motion. Trajectories here are built that way: a nominal fruit
centre path ``p(t)`` [m] in the eye-in-hand optical frame, rigid feature offsets ``o_j`` [m] in
that frame (fixed camera orientation relative to the fruit), projected through a camera model:

    x_j(t) = p(t) + o_j,   y_j = (k1.x_j / z_j, k2.x_j / z_j, mu z_j)

The cylindrical spiral of the paper moves the centre's image on a circle of radius ``r`` [px]
(period ``T`` [s]) while its depth goes from ``d0`` to ``d1`` [depth unit] along a quintic
``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` over ``t_approach`` [s], then holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from harvestvs.camera import RGBDCamera
from harvestvs.transforms import Array


@dataclass(frozen=True)
class TrajectorySample:
    """``y_d``, ``dy_d``, ``ddy_d`` (9,) each at one instant [px, px, depth unit; per s; per s^2]."""

    y: Array
    dy: Array
    ddy: Array


class ImageTrajectory(Protocol):
    def __call__(self, t: float) -> TrajectorySample: ...


def project_with_derivatives(
    cam: RGBDCamera, x: Array, dx: Array, ddx: Array, K: Array | None = None
) -> TrajectorySample:
    """Exact ``y, dy, ddy`` of points ``x`` (N, 3) [m] moving with ``dx``, ``ddx`` in the optical frame.

    With ``a = K x`` (rows ``a1, a2, z``): ``u = a1/z``, ``du = (da1 - u dz)/z``,
    ``ddu = (dda1 - 2 du dz - u ddz)/z``; same for ``v``; ``d = mu z``.
    """
    K = cam.K if K is None else K
    a, da, dda = x @ K.T, dx @ K.T, ddx @ K.T
    z, dz, ddz = a[:, 2:3], da[:, 2:3], dda[:, 2:3]
    if z.min() <= cam.min_depth:
        raise ValueError("desired trajectory puts a feature behind the camera")
    uv = a[:, :2] / z
    duv = (da[:, :2] - uv * dz) / z
    dduv = (dda[:, :2] - 2 * duv * dz - uv * ddz) / z
    mu = cam.depth_scale
    out = np.empty((3, len(x), 3))
    out[0, :, :2], out[0, :, 2:] = uv, mu * z
    out[1, :, :2], out[1, :, 2:] = duv, mu * dz
    out[2, :, :2], out[2, :, 2:] = dduv, mu * ddz
    return TrajectorySample(out[0].ravel(), out[1].ravel(), out[2].ravel())


def quintic(tau: float) -> tuple[float, float, float]:
    """Smooth step ``s``, ``ds/dtau``, ``d2s/dtau2`` on [0, 1] (flat outside)."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    return (
        10 * tau**3 - 15 * tau**4 + 6 * tau**5,
        30 * tau**2 - 60 * tau**3 + 30 * tau**4,
        60 * tau - 180 * tau**2 + 120 * tau**3,
    )


@dataclass(frozen=True)
class SpiralTrajectory:
    """Cylindrical spiral of the fruit centre's image; features rigidly attached (feasible by construction).

    ``camera``: the model the image is generated with; ``offsets`` (3, 3) [m]: feature points
    relative to the fruit centre in the optical frame.
    """

    camera: RGBDCamera
    offsets: Array
    radius_px: float = 30.0
    period_s: float = 4.0
    depth_start: float = 550.0
    depth_end: float = 300.0
    approach_s: float = 12.0
    phase: float = 0.0
    centre_px: tuple[float, float] | None = None
    """Centre of the image circle [px]; None: chosen so the spiral starts at the principal point."""

    def __post_init__(self) -> None:
        if self.period_s <= 0 or self.approach_s <= 0:
            raise ValueError("spiral period and approach time must be positive")
        if self.depth_start <= 0 or self.depth_end <= 0:
            raise ValueError("spiral depths must be positive")
        if np.shape(self.offsets) != (3, 3):
            raise ValueError(f"offsets must be (3, 3) [m], got {np.shape(self.offsets)}")
        object.__setattr__(self, "_K", self.camera.K)
        object.__setattr__(self, "_Kinv", np.linalg.inv(self.camera.K))

    def centre_many(self, ts: Array) -> tuple[Array, Array, Array]:
        """Fruit centre ``p, dp, ddp`` (n, 3) [m] in the optical frame at times ``ts`` (n,) [s]."""
        ts = np.asarray(ts, dtype=float)
        intr = self.camera.intrinsics
        w = 2 * np.pi / self.period_s
        th = w * ts + self.phase
        r = self.radius_px
        if self.centre_px is None:
            cu, cv = intr.u0 - r * np.cos(self.phase), intr.v0 - r * np.sin(self.phase)
        else:
            cu, cv = self.centre_px
        ones, zeros = np.ones_like(ts), np.zeros_like(ts)
        c = np.stack([cu + r * np.cos(th), cv + r * np.sin(th), ones], axis=1)
        dc = np.stack([-r * w * np.sin(th), r * w * np.cos(th), zeros], axis=1)
        ddc = np.stack([-r * w * w * np.cos(th), -r * w * w * np.sin(th), zeros], axis=1)
        tau = np.clip(ts / self.approach_s, 0.0, 1.0)
        inside = (ts > 0) & (ts < self.approach_s)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = np.where(inside, 30 * tau**2 - 60 * tau**3 + 30 * tau**4, 0.0)
        dds = np.where(inside, 60 * tau - 180 * tau**2 + 120 * tau**3, 0.0)
        mu = self.camera.depth_scale
        span = self.depth_end - self.depth_start
        z = ((self.depth_start + span * s) / mu)[:, None]
        dz = (span * ds / self.approach_s / mu)[:, None]
        ddz = (span * dds / self.approach_s**2 / mu)[:, None]
        Kinv = self._Kinv  # type: ignore[attr-defined]
        n, dn, ddn = c @ Kinv.T, dc @ Kinv.T, ddc @ Kinv.T  # normalized rays (n_z = 1)
        return z * n, dz * n + z * dn, ddz * n + 2 * dz * dn + z * ddn

    def centre(self, t: float) -> tuple[Array, Array, Array]:
        """Fruit centre ``p, dp, ddp`` (3,) [m] in the optical frame at ``t`` [s]."""
        p, dp, ddp = self.centre_many(np.array([t]))
        return p[0], dp[0], ddp[0]

    def evaluate(self, ts: Array) -> tuple[Array, Array, Array]:
        """``y_d, dy_d, ddy_d`` (n, 9) at times ``ts`` (n,), vectorized."""
        p, dp, ddp = self.centre_many(ts)
        off = np.asarray(self.offsets)
        n = len(p)
        x = (p[:, None, :] + off[None]).reshape(-1, 3)
        dx = np.repeat(dp, 3, axis=0)
        ddx = np.repeat(ddp, 3, axis=0)
        out = project_with_derivatives(self.camera, x, dx, ddx, self._K)  # type: ignore[attr-defined]
        return out.y.reshape(n, 9), out.dy.reshape(n, 9), out.ddy.reshape(n, 9)

    def __call__(self, t: float) -> TrajectorySample:
        y, dy, ddy = self.evaluate(np.array([t]))
        return TrajectorySample(y[0], dy[0], ddy[0])


@dataclass(frozen=True)
class TabulatedTrajectory:
    """A trajectory sampled once on a uniform grid ``t_k = k dt`` and looked up by time (exact at the
    grid points, held between them): a control loop at a fixed rate pays one index per step."""

    dt: float
    y: Array
    dy: Array
    ddy: Array

    @classmethod
    def sample(cls, traj: ImageTrajectory, dt: float, duration: float) -> TabulatedTrajectory:
        """Tabulate ``traj`` on ``[0, duration]``; vectorized when it has ``evaluate(ts)``."""
        ts = np.arange(round(duration / dt) + 1) * dt
        evaluate = getattr(traj, "evaluate", None)
        if evaluate is not None:
            y, dy, ddy = evaluate(ts)
            return cls(dt, y, dy, ddy)
        samples = [traj(float(t)) for t in ts]
        return cls(
            dt, np.array([s.y for s in samples]), np.array([s.dy for s in samples]), np.array([s.ddy for s in samples])
        )

    def __call__(self, t: float) -> TrajectorySample:
        k = min(max(round(t / self.dt), 0), len(self.y) - 1)
        return TrajectorySample(self.y[k], self.dy[k], self.ddy[k])


@dataclass(frozen=True)
class StaticSetpoint:
    """A constant desired image ``y`` (9,)."""

    y: Array

    def __call__(self, t: float) -> TrajectorySample:
        z = np.zeros(9)
        return TrajectorySample(np.asarray(self.y, float), z, z)


@dataclass(frozen=True)
class BlendedStart:
    """``base`` with a start offset that fades out: ``y_d(t) = base(t) + (1 - s(t / blend_s)) delta``.

    ``s`` is the quintic smooth step, so ``y_d(0) = base(0) + delta`` and ``y_d = base`` after ``blend_s`` [s];
    derivatives are exact. Used to start the desired image where the camera sees the apple (plus an optional
    offset), whatever the nominal trajectory's first sample is.
    """

    base: SpiralTrajectory | StaticSetpoint
    delta: Array
    blend_s: float

    def evaluate(self, ts: Array) -> tuple[Array, Array, Array]:
        ts = np.asarray(ts, dtype=float)
        if isinstance(self.base, SpiralTrajectory):
            y, dy, ddy = self.base.evaluate(ts)
        else:
            y = np.tile(np.asarray(self.base.y, float), (len(ts), 1))
            dy, ddy = np.zeros_like(y), np.zeros_like(y)
        if self.blend_s <= 0:
            w, dw, ddw = (ts <= 0).astype(float), np.zeros_like(ts), np.zeros_like(ts)
        else:
            tau = np.clip(ts / self.blend_s, 0.0, 1.0)
            inside = (ts > 0) & (ts < self.blend_s)
            w = 1.0 - (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
            dw = -np.where(inside, 30 * tau**2 - 60 * tau**3 + 30 * tau**4, 0.0) / self.blend_s
            ddw = -np.where(inside, 60 * tau - 180 * tau**2 + 120 * tau**3, 0.0) / self.blend_s**2
        d = np.asarray(self.delta, float)[None, :]
        return y + w[:, None] * d, dy + dw[:, None] * d, ddy + ddw[:, None] * d

    def __call__(self, t: float) -> TrajectorySample:
        y, dy, ddy = self.evaluate(np.array([t]))
        return TrajectorySample(y[0], dy[0], ddy[0])


@dataclass(frozen=True)
class ApproachSpiral:
    """A spiral that narrows onto a goal: the harvest approach (the paper's spiral, converging).

    The fruit centre's image ``c(t) = a(t) + r(t) [cos wt, sin wt]`` with ``a`` moving from ``start_px - (r0, 0)``
    to ``goal_px`` and the radius ``r`` from ``radius_px`` to 0, both along the quintic ``s(t / duration_s)``,
    so ``c(0) = start_px`` and ``c = goal_px`` from ``duration_s`` [s] on; depth [camera units] goes
    ``depth_start -> depth_end`` along the same ``s``. Feature points ride rigidly at ``offsets`` (3, 3) [m]
    from the centre (optical frame). Derivatives are exact; after ``duration_s`` the image is at rest.
    """

    camera: RGBDCamera
    offsets: Array
    start_px: tuple[float, float]
    goal_px: tuple[float, float]
    depth_start: float
    depth_end: float
    duration_s: float
    radius_px: float = 15.0
    period_s: float = 2.0

    def __post_init__(self) -> None:
        if self.duration_s <= 0 or self.period_s <= 0:
            raise ValueError("approach duration and spiral period must be positive")
        if self.depth_start <= 0 or self.depth_end <= 0:
            raise ValueError("approach depths must be positive")
        if np.shape(self.offsets) != (3, 3):
            raise ValueError(f"offsets must be (3, 3) [m], got {np.shape(self.offsets)}")

    def evaluate(self, ts: Array) -> tuple[Array, Array, Array]:
        """``y_d, dy_d, ddy_d`` (n, 9) at times ``ts`` (n,) [s]."""
        ts = np.asarray(ts, dtype=float)
        T = self.duration_s
        tau = np.clip(ts / T, 0.0, 1.0)
        inside = (ts > 0) & (ts < T)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        ds = np.where(inside, 30 * tau**2 - 60 * tau**3 + 30 * tau**4, 0.0) / T
        dds = np.where(inside, 60 * tau - 180 * tau**2 + 120 * tau**3, 0.0) / T**2
        r0 = self.radius_px
        a0 = np.array([self.start_px[0] - r0, self.start_px[1]])
        a1 = np.asarray(self.goal_px, float)
        a, da, dda = a0 + s[:, None] * (a1 - a0), ds[:, None] * (a1 - a0), dds[:, None] * (a1 - a0)
        r, dr, ddr = r0 * (1 - s), -r0 * ds, -r0 * dds
        w = 2 * np.pi / self.period_s
        cs, sn = np.cos(w * ts), np.sin(w * ts)
        e, de, dde = np.stack([cs, sn], 1), w * np.stack([-sn, cs], 1), -(w**2) * np.stack([cs, sn], 1)
        c = a + r[:, None] * e
        dc = da + dr[:, None] * e + r[:, None] * de
        ddc = dda + ddr[:, None] * e + 2 * dr[:, None] * de + r[:, None] * dde
        n = len(ts)
        ones, zeros = np.ones((n, 1)), np.zeros((n, 1))
        Kinv = np.linalg.inv(self.camera.K)
        hom, dhom, ddhom = (
            np.hstack([c, ones]) @ Kinv.T,
            np.hstack([dc, zeros]) @ Kinv.T,
            np.hstack([ddc, zeros]) @ Kinv.T,
        )
        mu = self.camera.depth_scale
        span = self.depth_end - self.depth_start
        z, dz, ddz = (
            ((self.depth_start + span * s) / mu)[:, None],
            (span * ds / mu)[:, None],
            (span * dds / mu)[:, None],
        )
        p, dp, ddp = z * hom, dz * hom + z * dhom, ddz * hom + 2 * dz * dhom + z * ddhom
        x = (p[:, None, :] + np.asarray(self.offsets)[None]).reshape(-1, 3)
        out = project_with_derivatives(self.camera, x, np.repeat(dp, 3, axis=0), np.repeat(ddp, 3, axis=0))
        return out.y.reshape(n, 9), out.dy.reshape(n, 9), out.ddy.reshape(n, 9)

    def __call__(self, t: float) -> TrajectorySample:
        y, dy, ddy = self.evaluate(np.array([t]))
        return TrajectorySample(y[0], dy[0], ddy[0])

    @classmethod
    def to_image(
        cls,
        camera: RGBDCamera,
        y0: Array,
        goal: Array,
        duration_s: float,
        radius_px: float,
        period_s: float,
        anchor: int | None = None,
    ) -> ApproachSpiral:
        """From the first measured image ``y0`` (9,) through the controller's *estimated* camera (``y_d(0)`` reproduces
        it: its three points are back-projected and kept rigid) to the goal image ``(u, v, depth)`` (3,) [px, px,
        camera units] of the point brought there: the three points' centroid, or point ``anchor`` (the apple's
        features: 0, its centre). A grasp image taught by showing has no calibration in it."""
        x = camera.back_project(np.asarray(y0, float).reshape(3, 3))
        c = x.mean(axis=0) if anchor is None else x[anchor]
        cu, cv, cd = camera.project(c)
        gu, gv, gd = (float(g) for g in np.asarray(goal, float))
        return cls(camera, x - c, (float(cu), float(cv)), (gu, gv), float(cd), gd, duration_s, radius_px, period_s)


def offset_vector(start_offset_px: float) -> Array:
    """An image offset of ``start_offset_px`` [px] along +u for each of the three features (9,)."""
    o = np.zeros(9)
    o[0::3] = start_offset_px
    return o


def spiral_from_image(
    camera: RGBDCamera,
    y0: Array,
    radius_px: float,
    period_s: float,
    depth_start: float,
    depth_end: float,
    approach_s: float,
    start_offset_px: float = 0.0,
    blend_s: float = 1.0,
) -> BlendedStart:
    """The paper's spiral built from what a lab has: the first measured image ``y0`` (9,) and the *estimated*
    eye-in-hand camera.

    The three features are back-projected through ``camera`` and kept rigid about their centroid (the
    point the spiral moves: its image circles with ``radius_px``, its depth goes ``depth_start`` ->
    ``depth_end``); the circle starts where the centroid is seen. Where ``y0`` and the spiral's first
    image differ (the depth of the centroid, an estimate's error) and by ``start_offset_px`` along u, the
    difference fades out over ``blend_s`` [s]: ``y_d(0) = y0 + offset``.
    """
    y0 = np.asarray(y0, dtype=float)
    x = camera.back_project(y0.reshape(3, 3))
    c = x.mean(axis=0)
    cu, cv = camera.project(c)[:2]
    spiral = SpiralTrajectory(
        camera, x - c, radius_px, period_s, depth_start, depth_end, approach_s, centre_px=(cu - radius_px, cv)
    )
    return BlendedStart(spiral, y0 + offset_vector(start_offset_px) - spiral(0.0).y, blend_s)
