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
~0.8 m, so a translating apple gives them one 3D velocity while their depth noise is independent. The output
back-projects each point's rate to a 3D velocity through the (estimated) camera, takes the mean and projects it
back at each point (:func:`kernels.common_velocity`: exact for a translation whatever the camera's errors, 1/sqrt(3)
of the noise), and predicts the positions with it; the filter itself stays per point. A swinging apple also turns,
which moves the markers apart by its rotation rate times ~3 cm.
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
    deviation of the velocity at initialization [px/s or mm/s]; ``common_velocity``: output the three points' rates
    of one rigid translation (module docstring), through ``camera = (f_u, f_v, c_u, c_v)`` [px] (the estimated
    fixed camera; default ``focal_px`` and the principal point at the origin: still exact for a translation).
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
        camera: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.common_velocity = bool(common_velocity)
        self.camera = np.array(camera if camera is not None else (focal_px, focal_px, 0.0, 0.0), dtype=float)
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
        self._rate: Array | None = None
        """The rigid translation's rates of the current state (``common_velocity``), computed on first use."""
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
        self._rate = None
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
        self.t, self._rate = t, None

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
        self._rate = None
        lost = self.rejected >= self.reacquire_after
        if lost.any():  # the fruit is somewhere else: start that point afresh at the measurement
            self._init(z, np.flatnonzero(np.repeat(lost, 3)))
            self.rejected[lost] = 0
        return accept

    def output(self, t: float) -> tuple[Array, Array]:
        """``(y_f, y_f_dot)`` (9,) predicted to time ``t`` [s] (constant velocity from the last capture; the
        rigid translation's rates with ``common_velocity``)."""
        if not self.common_velocity:
            return kernels.kf_position(self.p, self.v, t - self.t), self.v
        if self._rate is None:  # once per state, not at every control step
            self._rate = kernels.common_velocity(self.p, self.v, self.camera, self.depth_scale)
        return kernels.kf_position(self.p, self._rate, t - self.t), self._rate

    @property
    def std(self) -> tuple[Array, Array]:
        """Standard deviations of position and velocity (9,) each, at the filter's time."""
        return np.sqrt(self.P[:, 0, 0]), np.sqrt(self.P[:, 1, 1])


class ImmFruitFilter:
    """Interacting multiple models (IMM) of the fixed camera's features: a calm fruit and a swinging one.

    A fruit on its stem is still, drifts with the base, or swings at 0.2-2 Hz: accelerations from ~0.05 to
    ~2 m/s^2. One constant-velocity model tuned for the calm case lags a swing; one tuned for the swing passes
    stereo depth noise into ``y_f_dot``. The IMM runs one constant-velocity model per typical acceleration
    (``accels`` [m/s^2], the first the calm one) and weighs them by how well each predicted the last frames
    (Bar-Shalom's IMM: mixing with the Markov matrix ``stay`` on the diagonal, model-conditioned Kalman updates,
    mode probabilities from the innovation likelihoods, the estimate their mixture; :func:`kernels.imm_update`).

    **One mode for the fruit.** Whether the fruit swings is a property of the apple, not of a coordinate: the mode
    probabilities ``mu`` (M,) are shared by the nine coordinates and their likelihood is the product over all
    accepted coordinates. The pixel coordinates (0.2 px noise) then tell a calm fruit from a swinging one even
    where the stereo depth noise (several mm at 1 m) cannot, and the depth rate follows their verdict.
    ``common_velocity``: the calm model gives the three points the rates of one rigid translation (as in
    :class:`FruitFilter`, through ``camera``); the swinging model keeps each point's rate (a swinging apple turns).

    Gating (chi^2 per point on the mixture's prediction) and re-acquisition as in :class:`FruitFilter`.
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
        camera: tuple[float, float, float, float] | None = None,
    ) -> None:
        if len(accels) < 2 or not 0.0 < stay < 1.0:
            raise ValueError(f"an IMM needs at least two models and 0 < stay < 1, got {accels}, {stay}")
        self.common_velocity = bool(common_velocity)
        self._model = FruitFilter(
            focal_px, depth_scale, 1.0, frame_period, pixel_sigma, depth_coeff, init_speed=init_speed
        )
        """Noise model (at 1 m/s^2) and initialization of one point; its own state is unused."""
        m = len(accels)
        self.acc2 = np.asarray(accels, dtype=float) ** 2
        self.Pi = np.full((m, m), (1.0 - stay) / (m - 1))
        np.fill_diagonal(self.Pi, stay)
        self.mu = np.full(m, 1.0 / m)
        """Mode probabilities of the fruit (M,): calm first."""
        self.p, self.v, self.P = np.zeros((m, 9)), np.zeros((m, 9)), np.zeros((m, 9, 2, 2))
        self.gate = float(gate)
        self.reacquire_after = int(reacquire_after)
        self.rejected = np.zeros(3, dtype=int)
        self.last_nis = np.full(3, np.nan)
        self.initialized = False
        self.t = float("nan")
        self._y, self._dy = np.zeros(9), np.zeros(9)

    def _init(self, z: Array, idx: np.ndarray) -> None:
        """Every model starts the coordinates ``idx`` afresh at the measurement ``z``."""
        f = self._model
        f.P[:] = 0.0
        f._init(z, idx)
        self.p[:, idx], self.v[:, idx], self.P[:, idx] = z[idx], 0.0, f.P[idx]

    def update(self, t: float, z: Array) -> Array:
        """Fuse the measurement ``z`` (9,) captured at ``t`` [s]; returns the per-point accept flags (3,)."""
        z = np.ascontiguousarray(z, dtype=float)
        if not self.initialized:
            self._init(z, np.arange(9))
            self.t, self.initialized = t, True
            self._y, self._dy = self._output()
            return np.ones(3, dtype=bool)
        h = max(t - self.t, 0.0)  # a frame captured out of order is fused as if now
        R, _ = self._model._noise(z)
        _, S1 = self._model._noise(self._y)
        accept, self.last_nis = kernels.imm_update(
            z, self.p, self.v, self.P, self.mu, self.Pi, S1, self.acc2, R, h, self.gate, self.rejected
        )
        lost = self.rejected >= self.reacquire_after
        if lost.any():  # the fruit is somewhere else: every model starts that point afresh
            self._init(z, np.flatnonzero(np.repeat(lost, 3)))
            self.rejected[lost] = 0
        self.t = max(t, self.t)
        self._y, self._dy = self._output()
        return accept

    def _output(self) -> tuple[Array, Array]:
        f = self._model
        return kernels.imm_output(self.p, self.v, self.mu, self.common_velocity, f.camera, f.depth_scale)

    def output(self, t: float) -> tuple[Array, Array]:
        """``(y_f, y_f_dot)`` (9,): the mixture predicted to time ``t`` [s] at its rate."""
        return kernels.kf_position(self._y, self._dy, t - self.t), self._dy

    @property
    def std(self) -> tuple[Array, Array]:
        """Standard deviations of position and velocity (9,) each, of the mixture at the filter's time."""
        w = self.mu[:, None]
        dp, dv = self.p - self._y, self.v - np.sum(w * self.v, axis=0)
        var_p = np.sum(w * (self.P[:, :, 0, 0] + dp * dp), axis=0)
        var_v = np.sum(w * (self.P[:, :, 1, 1] + dv * dv), axis=0)
        return np.sqrt(var_p), np.sqrt(var_v)
