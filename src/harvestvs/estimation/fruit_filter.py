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
        self.p = kernels.kf_predict(self.p, self.v, self.P, S, h)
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
        self.p, self.v, accept, self.last_nis = kernels.kf_update(
            z, self.p, self.v, self.P, R, self.gate, self.rejected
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
    stereo depth noise into ``y_f_dot``. The IMM runs one model per kind of motion and weighs them by how well each
    predicted the last frames (Bar-Shalom's IMM: mixing with the Markov matrix ``stay`` on the diagonal,
    model-conditioned Kalman updates, mode probabilities from the innovation likelihoods, the estimate their
    mixture; :func:`kernels.imm_update`). Model ``j`` is of ``orders[j]``: 1 a constant-velocity model with
    ``levels[j]`` its typical acceleration [m/s^2], 2 a constant-acceleration model with ``levels[j]`` its typical
    jerk [m/s^3] (a 5 cm swing at 1 Hz: 2 m/s^2, 12 m/s^3); the first model is the calm one. Default: a calm
    constant-velocity model and a swinging constant-acceleration one — a constant-velocity model of a swing lags
    its rate by about half a frame and its acceleration by a whole swing, which a 1 kHz controller between 30 Hz
    frames feels as a rate that jumps at every frame.

    **Harmonic models** (``omegas[j] > 0``, order 2): the fruit swings about a centre at ``omegas[j]`` [rad/s],
    ``d^3p/dt^3 = -w^2 dp/dt`` + white jerk of typical size ``levels[j]`` (:func:`kernels.harmonic_fq`). Knowing
    the swing, such a model predicts the acceleration from the position instead of learning it from frame
    differences, so far less measurement noise reaches ``y_f_dot``; a bank of them over the frequencies a fruit
    swings at (``EstimatorConfig.swing_bank_hz``) lets the mode probabilities pick the frequency. With
    ``common_velocity`` their points' rates are shrunk toward the rigid translation's by how far they stand out of
    their noise (:func:`kernels.imm_output`): one translation where the points differ by noise (the stereo depth
    noise is independent per point), each point's own where the apple turns (which the eye-in-hand camera sees
    close up).

    **One mode for the fruit.** Whether the fruit swings is a property of the apple, not of a coordinate: the mode
    probabilities ``mu`` (M,) are shared by the nine coordinates and their likelihood is the product over all
    accepted coordinates. The pixel coordinates (0.2 px noise) then tell a calm fruit from a swinging one even
    where the stereo depth noise (several mm at 1 m) cannot, and the depth rate follows their verdict.
    ``common_velocity``: the calm model gives the three points the rates of one rigid translation (as in
    :class:`FruitFilter`, through ``camera``); the swinging model keeps each point's rate (a swinging apple turns).

    **Output** at ``t = t_k + tau``: the mixture's ``y + tau y_dot + tau^2/2 y_ddot`` and ``y_dot + tau y_ddot``,
    the acceleration held for at most two frame periods (a dropped frame does not extrapolate a parabola).
    Gating: chi^2 per point, a point accepted if any model predicted it within the gate (a fruit that has just
    started to swing is the swinging model's before the mixture knows it; ``last_nis`` is the mixture's);
    re-acquisition as in :class:`FruitFilter`.
    """

    def __init__(
        self,
        focal_px: float,
        depth_scale: float,
        levels: tuple[float, ...],
        frame_period: float,
        pixel_sigma: float,
        depth_coeff: float,
        gate: float = CHI2_3DOF_999,
        reacquire_after: int = 3,
        init_speed: float = 300.0,
        stay: float = 0.999,
        common_velocity: bool = False,
        camera: tuple[float, float, float, float] | None = None,
        orders: tuple[int, ...] | None = None,
        omegas: tuple[float, ...] | None = None,
    ) -> None:
        m = len(levels)
        order = (1,) + (2,) * (m - 1) if orders is None else tuple(int(o) for o in orders)
        if m < 2 or not 0.0 < stay < 1.0:
            raise ValueError(f"an IMM needs at least two models and 0 < stay < 1, got {levels}, {stay}")
        if len(order) != m or any(o not in (1, 2) for o in order):
            raise ValueError(
                f"orders must give 1 (constant velocity) or 2 (constant acceleration) per model, got {orders}"
            )
        self.common_velocity = bool(common_velocity)
        self._model = FruitFilter(
            focal_px, depth_scale, 1.0, frame_period, pixel_sigma, depth_coeff, init_speed=init_speed,
            camera=camera,
        )  # fmt: skip
        """Noise model (at 1 m/s^2 or m/s^3) and camera; its own state is unused."""
        omega = np.zeros(m) if omegas is None else np.asarray(omegas, dtype=float)
        if omega.shape != (m,) or not np.all(np.isfinite(omega)) or np.any(omega < 0):
            raise ValueError(f"omegas must give a finite frequency >= 0 [rad/s] per model, got {omegas}")
        if np.any((omega > 0) & (np.asarray(order) != 2)):
            raise ValueError(f"a harmonic model (omega > 0) is of order 2, got orders {order} and omegas {omegas}")
        self.omega = omega
        """Per model [rad/s]: 0 a constant-velocity / -acceleration model, > 0 a harmonic one (class docstring)."""
        self.order = np.asarray(order, dtype=np.int64)
        self._common = np.zeros(m, dtype=np.int64)
        if self.common_velocity:
            self._common[0] = 1
            self._common[omega > 0] = 2
        """How each model's rates are output (:func:`kernels.imm_output`): 1 the rigid translation's (the calm model),
        2 shrunk toward the translation's (harmonic models), 0 each point's own (``common_velocity`` False)."""
        self.level2 = np.asarray(levels, dtype=float) ** 2
        self.Pi = np.full((m, m), (1.0 - stay) / (m - 1))
        np.fill_diagonal(self.Pi, stay)
        self.mu = np.full(m, 1.0 / m)
        """Mode probabilities of the fruit (M,): calm first."""
        self.x, self.P = np.zeros((m, 9, 3)), np.zeros((m, 9, 3, 3))
        """Each model's ``(p, p_dot, p_ddot)`` per coordinate (M, 9, 3) and their covariances (M, 9, 3, 3)."""
        self.gate = float(gate)
        self.reacquire_after = int(reacquire_after)
        self.hold_accel_s = 2.0 * float(frame_period)
        """The output's acceleration is held for at most this long after a frame [s]."""
        self.rejected = np.zeros(3, dtype=int)
        self.last_nis = np.full(3, np.nan)
        self.initialized = False
        self.t = float("nan")
        self._y, self._dy, self._ddy = np.zeros(9), np.zeros(9), np.zeros(9)

    def _init(self, z: Array, idx: np.ndarray) -> None:
        """Every model starts the coordinates ``idx`` afresh at the measurement ``z``: at rest, the position's
        variance the measurement's, the velocity's ``init_speed^2``, no acceleration (a constant-acceleration
        model's acceleration learns from the next frames: its variance is the one a second of its jerk gives)."""
        R, S1 = self._model._noise(z)
        self.x[:, idx] = 0.0
        self.x[:, idx, 0] = z[idx]
        self.P[:, idx] = 0.0
        self.P[:, idx, 0, 0] = R[idx]
        self.P[:, idx, 1, 1] = self._model.init_speed**2
        period = self._model.frame_period
        for j in np.flatnonzero(self.order == 2):
            self.P[j, idx, 2, 2] = self.level2[j] * S1[idx] / period

    def update(self, t: float, z: Array) -> Array:
        """Fuse the measurement ``z`` (9,) captured at ``t`` [s]; returns the per-point accept flags (3,)."""
        z = np.ascontiguousarray(z, dtype=float)
        if not self.initialized:
            self._init(z, np.arange(9))
            self.t, self.initialized = t, True
            self._y, self._dy, self._ddy = self._output()
            return np.ones(3, dtype=bool)
        h = max(t - self.t, 0.0)  # a frame captured out of order is fused as if now
        R, _ = self._model._noise(z)
        _, S1 = self._model._noise(self._y)
        accept, self.last_nis = kernels.imm_update(
            z, self.x, self.P, self.mu, self.Pi, S1, self.level2, self.order, self.omega, R, h, self.gate,
            self.rejected,
        )  # fmt: skip
        lost = self.rejected >= self.reacquire_after
        if lost.any():  # the fruit is somewhere else: every model starts that point afresh
            self._init(z, np.flatnonzero(np.repeat(lost, 3)))
            self.rejected[lost] = 0
        self.t = max(t, self.t)
        self._y, self._dy, self._ddy = self._output()
        return accept

    def _output(self) -> tuple[Array, Array, Array]:
        f = self._model
        return kernels.imm_output(self.x, self.P, self.mu, self._common, f.camera, f.depth_scale)

    def output(self, t: float) -> tuple[Array, Array]:
        """``(y_f, y_f_dot)`` (9,): the mixture predicted to time ``t`` [s] (class docstring, "Output")."""
        return kernels.ca_position(self._y, self._dy, self._ddy, t - self.t, self.hold_accel_s)

    @property
    def std(self) -> tuple[Array, Array]:
        """Standard deviations of position and velocity (9,) each, of the mixture at the filter's time."""
        w = self.mu[:, None]
        dp, dv = self.x[:, :, 0] - self._y, self.x[:, :, 1] - np.sum(w * self.x[:, :, 1], axis=0)
        var_p = np.sum(w * (self.P[:, :, 0, 0] + dp * dp), axis=0)
        var_v = np.sum(w * (self.P[:, :, 1, 1] + dv * dv), axis=0)
        return np.sqrt(var_p), np.sqrt(var_v)
