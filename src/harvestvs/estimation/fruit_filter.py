"""Fruit motion in the fixed camera: a Kalman filter on the three features (spec section 8).

Each of the nine image coordinates ``c`` (u, v, d of three points) is a white-noise-acceleration
(constant-velocity) process, independent of the others:

    x_c = (p_c, p_dot_c),   x_c(t + h) = F x_c(t) + w,   F = [[1, h], [0, 1]],
    Q(h) = S_c [[h^3/3, h^2/2], [h^2/2, h]],   S_c = a_c^2 T

with ``a_c`` the fruit's acceleration in image units (``a f / z`` [px/s^2] for u, v; ``a mu`` [mm/s^2]
for d, ``a`` [m/s^2] the fruit's typical acceleration, ``z`` its depth) and ``T`` the nominal frame
period. Measurements ``z_c = p_c + n``, ``n ~ N(0, sigma_c^2)`` with ``sigma_u = sigma_v`` the pixel noise
and ``sigma_d = k z^2`` the stereo depth noise. Innovations are gated per point on the normalized
innovation squared ``NIS_i = sum_c nu_c^2 / S_c`` (chi^2 with 3 dof); a point rejected
``reacquire_after`` times in a row is re-initialized at the measurement (the fruit really moved).

**Adaptive process noise.** How hard the fruit accelerates is not known in advance (a twig swinging at
0.2 Hz or at 1 Hz differ by 25x), and too much process noise passes measurement noise into ``y_f_dot``
while too little lags. Each coordinate's density is scaled by ``q_c``, adapted from its innovations
(covariance matching): ``r_c <- r_c + beta (nu_c^2 / S_c - r_c)`` (``beta = T / adapt_s``) and
``q_c <- clip(q_c r_c^(beta), q_min, q_max)`` so ``q`` rises while the innovations are larger than the filter
predicts and falls while they are smaller; ``adapt_s = 0`` keeps ``q_c = 1``.

The filter runs at capture times; :meth:`FruitFilter.output` predicts it to any later time, which
compensates the frame latency.

**One velocity for the fruit** (``common_velocity``): the three markers sit on one rigid apple a few cm apart at
~0.8 m, so a translating apple moves them at the same image rate (to the perspective of the ~3 cm spread) while
their depth noise is independent. The output then gives every point the mean of the three points' rates per
coordinate (u, v, d), with 1/sqrt(3) of the noise, and predicts the positions with it; the filter itself stays
per point. A swinging apple also turns, which moves the markers apart by its rotation rate times ~3 cm.
No MuJoCo here.
"""

from __future__ import annotations

import numpy as np

from harvestvs.estimation import _kernels as kernels
from harvestvs.transforms import Array

CHI2_3DOF_999 = 16.266
"""99.9 % quantile of chi^2 with 3 degrees of freedom."""


class FruitFilter:
    """Kalman filter of the fixed camera's nine feature coordinates (see the module docstring).

    ``focal_px``: the (estimated) focal length [px]; ``depth_scale`` [mm per m]; ``fruit_accel`` [m/s^2];
    ``frame_period`` [s]; ``pixel_sigma`` [px]; ``depth_coeff`` [mm per m^2]; ``init_speed``: prior standard
    deviation of the velocity at initialization [px/s or mm/s]; ``common_velocity``: output the three points' mean
    rate (module docstring).
    """

    def __init__(
        self,
        focal_px: float,
        depth_scale: float,
        fruit_accel: float,
        frame_period: float,
        pixel_sigma: float,
        depth_coeff: float,
        gate: float = CHI2_3DOF_999,
        reacquire_after: int = 3,
        init_speed: float = 300.0,
        adapt_s: float = 1.0,
        q_range: tuple[float, float] = (1e-2, 1e3),
        common_velocity: bool = False,
    ) -> None:
        self.common_velocity = bool(common_velocity)
        self.focal_px = float(focal_px)
        self.depth_scale = float(depth_scale)
        self.fruit_accel = float(fruit_accel)
        self.frame_period = float(frame_period)
        self.pixel_sigma = max(float(pixel_sigma), 0.02)
        self.depth_coeff = max(float(depth_coeff), 0.02)
        self.gate = float(gate)
        self.reacquire_after = int(reacquire_after)
        self.init_speed = float(init_speed)
        self.adapt_s = float(adapt_s)
        self.q_range = q_range
        self.q_scale = np.ones(9)
        """Per-coordinate scale of the process noise (adapted from the innovations)."""
        self._ratio = np.ones(9)
        self.p = np.zeros(9)
        self.v = np.zeros(9)
        self.P = np.zeros((9, 2, 2))
        self.t = float("nan")
        """Time [s] the state refers to (the last capture time)."""
        self.initialized = False
        self.rejected = np.zeros(3, dtype=int)
        self.last_nis = np.full(3, np.nan)
        """NIS of each point at the last update (NaN before the first)."""

    # model --------------------------------------------------------------------------------------
    def _noise(self, z: Array) -> tuple[Array, Array]:
        """Measurement variances ``R`` (9,) and process spectral densities ``S`` (9,) at measurement ``z``."""
        return kernels.kf_noise(
            z, self.depth_scale, self.pixel_sigma, self.depth_coeff, self.fruit_accel, self.focal_px,
            self.frame_period,
        )  # fmt: skip

    def _init(self, z: Array, idx: np.ndarray) -> None:
        R, _ = self._noise(z)
        self.p[idx] = z[idx]
        self.v[idx] = 0.0
        self.P[idx] = 0.0
        self.P[idx, 0, 0] = R[idx]
        self.P[idx, 1, 1] = self.init_speed**2

    def predict(self, t: float) -> None:
        """Move the state to time ``t`` [s] (>= the current time)."""
        h = t - self.t
        if h <= 0:
            return
        _, S = self._noise(self.p)
        self.p = kernels.kf_predict(self.p, self.v, self.P, S * self.q_scale, h)
        self.t = t

    def update(self, t: float, z: Array) -> Array:
        """Fuse the measurement ``z`` (9,) captured at ``t`` [s]; returns the per-point accept flags (3,)."""
        z = np.ascontiguousarray(z, dtype=float)
        if not self.initialized:
            self._init(z, np.arange(9))
            self.t, self.initialized = t, True
            self.last_nis[:] = np.nan
            return np.ones(3, dtype=bool)
        self.predict(t)
        R, _ = self._noise(z)
        beta = min(1.0, self.frame_period / self.adapt_s) if self.adapt_s > 0 else 0.0
        self.p, self.v, accept, self.last_nis = kernels.kf_update(
            z, self.p, self.v, self.P, R, self.gate, self.rejected, self._ratio, self.q_scale, beta, *self.q_range
        )
        lost = self.rejected >= self.reacquire_after
        if lost.any():  # the fruit is somewhere else: start that point afresh at the measurement
            self._init(z, np.flatnonzero(np.repeat(lost, 3)))
            self.rejected[lost] = 0
        return accept

    def output(self, t: float) -> tuple[Array, Array]:
        """``(y_f, y_f_dot)`` (9,) predicted to time ``t`` [s] (constant velocity from the last capture; the
        points' mean rate with ``common_velocity``)."""
        v = kernels.common_velocity(self.v) if self.common_velocity else self.v
        return kernels.kf_position(self.p, v, t - self.t), v

    @property
    def std(self) -> tuple[Array, Array]:
        """Standard deviations of position and velocity (9,) each, at the filter's time."""
        return np.sqrt(self.P[:, 0, 0]), np.sqrt(self.P[:, 1, 1])


class ImmFruitFilter:
    """Interacting multiple models (IMM) of the fixed camera's features: a calm fruit and a swinging one.

    A fruit on its stem is still, drifts with the base, or swings at 0.2-2 Hz: accelerations from ~0.05 to
    ~2 m/s^2. One constant-velocity model tuned for the calm case lags a swing; one tuned for the swing passes
    stereo depth noise into ``y_f_dot``. The IMM runs one :class:`FruitFilter` per typical acceleration
    (``accels`` [m/s^2]) and weighs them per coordinate by how well each predicted the last frames
    (Bar-Shalom's IMM: mixing with the Markov matrix ``stay`` on the diagonal, model-conditioned Kalman
    updates, mode probabilities from the innovation likelihoods, the estimate their mixture). Gating (chi^2 per
    point on the mixture's prediction) and re-acquisition as in :class:`FruitFilter`.
    """

    def __init__(
        self,
        focal_px: float,
        depth_scale: float,
        accels: tuple[float, ...],
        frame_period: float,
        pixel_sigma: float,
        depth_coeff: float,
        gate: float = CHI2_3DOF_999,
        reacquire_after: int = 3,
        init_speed: float = 300.0,
        stay: float = 0.98,
        common_velocity: bool = False,
    ) -> None:
        self.common_velocity = bool(common_velocity)
        if len(accels) < 2 or not 0.0 < stay < 1.0:
            raise ValueError(f"an IMM needs at least two models and 0 < stay < 1, got {accels}, {stay}")
        self.models = [
            FruitFilter(
                focal_px, depth_scale, a, frame_period, pixel_sigma, depth_coeff, gate=np.inf,
                reacquire_after=2**31, init_speed=init_speed, adapt_s=0.0,
            )
            for a in accels
        ]  # fmt: skip
        m = len(accels)
        self.Pi = np.full((m, m), (1.0 - stay) / (m - 1))
        np.fill_diagonal(self.Pi, stay)
        self.mu = np.full((m, 9), 1.0 / m)
        """Mode probabilities per model and coordinate."""
        self.gate = float(gate)
        self.reacquire_after = int(reacquire_after)
        self.rejected = np.zeros(3, dtype=int)
        self.last_nis = np.full(3, np.nan)
        self.initialized = False
        self.t = float("nan")

    def _stack(self) -> tuple[Array, Array, Array]:
        return (
            np.array([f.p for f in self.models]),
            np.array([f.v for f in self.models]),
            np.array([f.P for f in self.models]),
        )

    def _mixture(self, w: Array, p: Array, v: Array, P: Array) -> tuple[Array, Array, Array]:
        """Moment-matched mixture with weights ``w`` (M, 9) of states ``p, v`` (M, 9) and covariances (M, 9, 2, 2)."""
        pm = np.sum(w * p, axis=0)
        vm = np.sum(w * v, axis=0)
        dp, dv = p - pm, v - vm
        Pm = np.empty((9, 2, 2))
        Pm[:, 0, 0] = np.sum(w * (P[:, :, 0, 0] + dp * dp), axis=0)
        Pm[:, 0, 1] = Pm[:, 1, 0] = np.sum(w * (P[:, :, 0, 1] + dp * dv), axis=0)
        Pm[:, 1, 1] = np.sum(w * (P[:, :, 1, 1] + dv * dv), axis=0)
        return pm, vm, Pm

    def update(self, t: float, z: Array) -> Array:
        """Fuse the measurement ``z`` (9,) captured at ``t`` [s]; returns the per-point accept flags (3,)."""
        z = np.asarray(z, dtype=float)
        if not self.initialized:
            for f in self.models:
                f.update(t, z)
            self.t, self.initialized = t, True
            return np.ones(3, dtype=bool)
        # mixing: c_j = sum_i Pi_ij mu_i, mu_{i|j} = Pi_ij mu_i / c_j
        c = self.Pi.T @ self.mu
        p, v, P = self._stack()
        for j, f in enumerate(self.models):
            w = self.Pi[:, j][:, None] * self.mu / c[j]
            f.p, f.v, f.P = self._mixture(w, p, v, P)
        for f in self.models:
            f.predict(t)
        p, v, P = self._stack()
        R, _ = self.models[0]._noise(z)
        pm, _, Pm = self._mixture(c, p, v, P)
        nu = z - pm
        nis = (nu * nu / (Pm[:, 0, 0] + R)).reshape(3, 3).sum(axis=1)
        self.last_nis = nis
        accept = nis <= self.gate
        self.rejected = np.where(accept, 0, self.rejected + 1)
        use = np.repeat(accept, 3)
        S = P[:, :, 0, 0] + R
        nu_j = z - p
        loglik = -0.5 * (nu_j * nu_j / S + np.log(S))
        for f, p0, v0, P0 in zip(self.models, p, v, P, strict=True):
            f.update(t, z)
            f.p = np.where(use, f.p, p0)
            f.v = np.where(use, f.v, v0)
            f.P = np.where(use[:, None, None], f.P, P0)
        post = c * np.exp(loglik - loglik.max(axis=0))
        post /= post.sum(axis=0)
        self.mu = np.where(use, post, c)
        lost = self.rejected >= self.reacquire_after
        if lost.any():  # the fruit is somewhere else: every model starts that point afresh
            idx = np.flatnonzero(np.repeat(lost, 3))
            for f in self.models:
                f._init(z, idx)
            self.mu[:, idx] = 1.0 / len(self.models)
            self.rejected[lost] = 0
        self.t = t
        return accept

    def output(self, t: float) -> tuple[Array, Array]:
        """``(y_f, y_f_dot)`` (9,): the mixture predicted to time ``t`` [s]."""
        p, v, _ = self._stack()
        h = t - self.t
        y, dy = np.sum(self.mu * (p + h * v), axis=0), np.sum(self.mu * v, axis=0)
        if self.common_velocity:  # the mixture's position at the capture, moved on at the points' mean rate
            common = kernels.common_velocity(dy)
            return y + h * (common - dy), common
        return y, dy

    @property
    def std(self) -> tuple[Array, Array]:
        """Standard deviations of position and velocity (9,) each, of the mixture at the filter's time."""
        _, _, Pm = self._mixture(self.mu, *self._stack())
        return np.sqrt(Pm[:, 0, 0]), np.sqrt(Pm[:, 1, 1])
