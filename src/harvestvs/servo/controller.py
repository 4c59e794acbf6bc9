"""Adaptive visual-servoing tracking controllers (spec sections 5 and 6; the paper's eq15-eq20).

Hybrid controller (eye-in-hand + fixed camera), with the image error ``e = y - y_d`` (the paper's Delta y):

    y_dot_r = y_dot_d - lam e - W(q, y, y_f, y_f_dot) theta_m                           (9,)    eq15
    Q_hat   = [Y(q, y, y_f, e_1) theta_k ... Y(e_6) theta_k]                           (9x6)   eq15
    q_dot_r = (Q_hat^T Q_hat + eps^2 I)^-1 Q_hat^T y_dot_r,    eps = rel * ||Q_hat||_F          eq15
    s       = q_dot - q_dot_r                                                                  eq15
    tau     = Y_d(q, q_dot, q_dot_r, q_ddot_r) theta_d - Q_hat^T K1 e - K2 s                   eq16
    theta_d_dot = -Psi_d^-1 Y_d^T s                                                            eq17
    theta_k_dot = +Psi_k^-1 Y(q, y, y_f, q_dot)^T K1 e                                         eq18
    theta_m_dot = +Psi_m^-1 W(q, y, y_f, y_f_dot)^T K1 e                                       eq19

(spec section 5; the laws are objects in :mod:`harvestvs.servo.laws`, one per law).

The reference (eye-in-hand only) controller drops the fixed camera: ``y_dot_r = y_dot_d - lam dy``
and ``Q_hat`` from the 45-parameter eye-in-hand regressor. Units: pixels and millimetres in
``y``, SI for joints and torques.

Safeguards (all in :class:`ControllerConfig`): normalized and box-projected adaptation, damped
pseudo-inverse, filtered ``q_ddot_r`` (dirty derivative, time constant ``ddq_r_tau``), joint
reference speed limits, torque saturation at the UR5 ratings, adaptation frozen while saturated
or while a feature is lost, a dead-zone on the kinematic adaptation. When a feature is lost
(NaN, non-positive depth, or flagged invalid) the controller **holds**: ``tau = g_hat(q) - K2
q_dot`` (estimated gravity plus damping), adaptation frozen, ``Diagnostics.features_ok = False``.

No MuJoCo here: a controller takes an :class:`Observation` and a desired sample and returns a
:class:`Command`, so the same object can drive a real arm.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal, NamedTuple

import numpy as np

from harvestvs.camera import features_valid
from harvestvs.robot.dynamics import DynamicsRegressor
from harvestvs.robot.fast import ChainState, FastKinematics
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.servo import _identify_kernels as identify_kernels
from harvestvs.servo import _kernels as kernels
from harvestvs.servo.adaptation import AdaptationConfig
from harvestvs.servo.estimates import Estimates
from harvestvs.servo.identification import FrameIdentifier, IdentificationConfig, Regressor
from harvestvs.servo.laws import DynamicLaw, EyeInHandLaw, KinematicLaw, MappingLaw, is_stock
from harvestvs.servo.parameterization import ArmState
from harvestvs.servo.trajectories import TrajectorySample
from harvestvs.transforms import Array
from harvestvs.validation import FieldError, bounded, check_fields


class Measurement(NamedTuple):
    """One eye-in-hand frame as the image laws use it: features ``y`` (9,) [px, px, mm] measured at capture
    time ``t`` [s], the joint state ``q`` [rad], ``dq`` [rad/s] (6,) at that time, and the fixed camera's
    estimates ``y_f``, ``dy_f`` (9,) then (None for eye-in-hand-only use). ``innovation`` (9,): how far the
    estimator's prediction was off, the measurement carried forward to now minus the prediction of now
    (``~ y(t_c) - y_hat(t_c)``; None without a prediction to compare, e.g. the first frame after a loss)."""

    t: float
    q: Array
    dq: Array
    y: Array
    y_f: Array | None = None
    dy_f: Array | None = None
    innovation: Array | None = None


class Observation(NamedTuple):
    """What the controller sees at time ``t`` [s] (an immutable value: built at every control step, so a
    named tuple, ~4x cheaper to build than a frozen dataclass).

    ``q`` [rad], ``dq`` [rad/s] (6,); ``y`` eye-in-hand features (9,) [px, px, mm]; ``y_f`` fixed-camera
    features (9,) and ``dy_f`` their estimated rate (9,) [per s] (None for eye-in-hand-only use);
    ``valid`` False when the sensor reports a lost feature.

    An estimator between a camera and the controller sets ``predicted`` (``y`` is its estimate of now, not a
    measurement), attaches the frame that arrived at this step as ``measurement`` and clears ``settled``
    while it is still settling after (re)acquisition (the image laws then do not adapt).
    """

    t: float
    q: Array
    dq: Array
    y: Array
    y_f: Array | None = None
    dy_f: Array | None = None
    valid: bool = True
    predicted: bool = False
    measurement: Measurement | None = None
    settled: bool = True


class Diagnostics(NamedTuple):
    """Per-step diagnostics. ``V`` is the measurable part of the Lyapunov function,
    ``1/2 s^T H_hat s + 1/2 dy^T K1 dy`` (updated every ``diag_every`` steps, NaN before)."""

    t: float
    dy: Array
    dy_norm: float
    s: Array
    dq_r: Array
    cond_Q: float
    V: float
    saturated: bool
    features_ok: bool
    adapting: bool
    theta_norms: tuple[float, ...]
    dy_hat: Array
    """The controller's own estimate of the image rate ``Q_hat q_dot + J_hat y_f_dot`` (9,) [px/s, mm/s]
    (``Q_hat q_dot`` for the reference; zeros while holding): what inter-frame prediction integrates."""


class Command(NamedTuple):
    """Joint torques [N m] (6,) after saturation, and the diagnostics of the step."""

    tau: Array
    diag: Diagnostics


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and safeguards. Defaults are the spec's prototype gains (section 7) except the wrists' ``K2`` (8, not 4:
    docs/DECISIONS.md, "Wrist damping")."""

    lam: float = bounded(3.0, gt=0, le=100)
    """Image error feedback [1/s]."""
    K1: float | tuple[float, ...] = bounded(2e-4, gt=0, le=1e3)
    """Image-error stiffness (scalar or 9 diagonal entries, (u, v, depth) per feature) [N m per (px*px/rad)]; it
    also scales the image laws (eq18-19)."""
    K1_frame_rate_hz: float = bounded(0.0, ge=0, le=1000)
    """The camera frame rate [Hz] that ``K1`` is given for: a run with a slower camera uses ``K1 * rate /
    K1_frame_rate_hz`` (:func:`at_frame_rate`; the image loop's delay margin shrinks with the frame interval), a
    faster one ``K1`` as given; 0 (the default): ``K1`` at every rate. With ``K1 = [4e-4, 4e-4, 2e-4] * 3``, 30 and
    ``normalize_speed = 0.354`` it is an option as good as the defaults or better on every line measured
    (``configs/reproduce_stiff.toml``; docs/DECISIONS.md, "Converging from a start offset")."""
    K2: tuple[float, ...] = bounded((30.0, 30.0, 30.0, 8.0, 8.0, 8.0), gt=0, le=1e4, integer=False)
    """Sliding-vector gain [N m s/rad]. The spec's prototype has 4 on the wrists; at 15 Hz with the RealSense preset
    they chattered at ~50 Hz into saturation on 6 of 145 seeds (2 with 8)."""
    dt: float = bounded(1e-3, gt=0, le=0.01)
    """Control period [s]."""
    pinv_damping: float = bounded(1e-3, gt=0, lt=1)
    """``eps = pinv_damping * ||Q_hat||_F`` (a cheap upper bound of ``pinv_damping * sigma_max``) of the damped pseudo-inverse."""
    ddq_r_tau: float = bounded(0.01, gt=0, le=1)
    """Time constant [s] of the dirty derivative giving ``q_ddot_r``."""
    speed_limit: tuple[float, ...] = bounded(
        tuple(0.8 * v for v in UR5.velocity_limit), gt=0, le=10, allow_inf=True, integer=False
    )
    """Limit on ``|q_dot_r|`` [rad/s] (scaled uniformly to keep the direction; ``inf``: none)."""
    torque_limit: tuple[float, ...] = bounded(UR5.torque_limit, gt=0, le=1e3, allow_inf=True, integer=False)
    """Torque saturation per joint [N m] (``inf``: none)."""
    deadzone_px: float = bounded(0.5, ge=0, le=100)
    """No kinematic adaptation while the RMS pixel error is below this [px]."""
    freeze_when_saturated: bool = True
    adapt_on: Literal["frames", "steps"] = "frames"
    """What drives the image laws (kinematic and mapping; eye-in-hand for the reference) when the observation is
    an estimator's prediction: ``frames``: each measured frame, with its error ``y(t_c) - y_d(t_c)`` and the
    joint state at its capture time ``t_c``, stepped by the time between captures; ``steps``: the predicted
    image at every control step (the paper's continuous law; under sensor noise the prediction's errors
    correlate with the arm's own motion and drift the estimates, see docs/DECISIONS.md). A measured
    observation (``predicted`` False) drives them at every step either way."""
    image_error: Literal["tracking", "innovation", "both"] = "tracking"
    """The error that steps the image laws on a frame (``adapt_on = "frames"``): ``tracking`` the frame's
    ``y(t_c) - y_d(t_c)`` (the paper's law); ``innovation`` ``innovation_gain`` times the estimator's innovation
    (``Measurement.innovation``: measurement minus prediction at the same time, so the camera's latency does
    not bias it; a frame without one does not step the laws); ``both`` their sum (a frame without an innovation
    steps on the tracking error). The dead-zone reads the tracking error. Options, docs/DECISIONS.md "Fast fruit
    with latency": ``innovation`` keeps a fast swing seen with latency, ``both`` (gain 2) is better on slow fruit."""
    innovation_gain: float = bounded(1.0, gt=0, le=100)
    """Scale of the innovation when ``image_error`` is ``innovation`` or ``both`` (1: the innovation as measured)."""
    normalize_speed: float = bounded(0.5, gt=0, allow_inf=True)
    """Normalized gradient for the image laws: their step is divided by ``1 + (||q_dot|| / normalize_speed)^2``
    [rad/s], so a jolt of the arm (a large regressor) cannot throw the estimates (``inf``: the plain law)."""
    max_frame_gap_s: float = bounded(0.1, gt=0, le=10)
    """Frames further apart than this [s] (after a loss) do not step the image laws (``adapt_on="frames"``)."""
    desired_history_s: float = bounded(2.0, gt=0, le=60)
    """How long the desired image is remembered [s], to compare late frames with ``y_d`` at their capture time
    (longer than the latency; an older frame does not step the image laws)."""
    kinematic: AdaptationConfig = field(default_factory=AdaptationConfig)
    mapping: AdaptationConfig = field(default_factory=AdaptationConfig)
    dynamic: AdaptationConfig = field(default_factory=lambda: AdaptationConfig(gamma=0.5))
    identify: IdentificationConfig = field(default_factory=IdentificationConfig)
    """Kalman identification of the image laws' parameters from each frame's image motion
    (:mod:`harvestvs.servo.identification`; on by default, beside the paper's laws; ``kind = "off"``: the paper's
    laws alone)."""
    adapt: bool = True
    """False: fixed estimates (e.g. the calibrated oracle)."""
    square: bool = False
    """Rigorous square variant: servo ``z = L y`` (6 numbers for 6 joints) with ``L = Q_hat(0)^#`` and
    ``K1_z = Q_hat(0)^T K1 Q_hat(0)``, so ``(L Q_hat)(L Q_hat)^-1 = I`` and ``V_dot <= 0`` holds."""
    diag_every: int = bounded(10, ge=1, le=100_000)
    """Steps between updates of the logged ``cond(Q_hat)``, ``V`` and estimate norms."""

    def __post_init__(self) -> None:
        check_fields(self)
        if np.size(self.K1) not in (1, 9):
            raise FieldError("ControllerConfig", "K1", f"must be a scalar or 9 values, got {self.K1!r}")
        if self.adapt_on not in ("frames", "steps"):
            raise FieldError("ControllerConfig", "adapt_on", f"must be frames or steps, got {self.adapt_on!r}")
        if self.image_error not in ("tracking", "innovation", "both"):
            raise FieldError(
                "ControllerConfig", "image_error", f"must be tracking, innovation or both, got {self.image_error!r}"
            )
        if self.image_error != "tracking" and self.adapt_on != "frames":
            raise FieldError(
                "ControllerConfig",
                "image_error",
                f'{self.image_error} needs adapt_on = "frames" (an innovation comes with a frame)',
            )
        for name in ("K2", "speed_limit", "torque_limit"):
            if len(getattr(self, name)) != 6:
                raise FieldError(
                    "ControllerConfig", name, f"must have 6 entries (one per joint), got {getattr(self, name)!r}"
                )


_ZERO9 = np.zeros(9)
_ZERO9.setflags(write=False)  # shared: the reference controller's (absent) fruit feed-forward


def _finite9(x: Array | None) -> bool:
    """A rate vector (9,) with every entry finite."""
    return x is not None and np.shape(x) == (9,) and bool(kernels.all_finite(np.asarray(x, dtype=float)))


def _spread(estimates: Estimates, name: str) -> Array | None:
    return None if estimates.spread is None else getattr(estimates.spread, name)


def _identifier(
    cfg: ControllerConfig,
    laws: tuple[KinematicLaw | MappingLaw | EyeInHandLaw, ...],
    spreads: tuple[Array | None, ...],
    prior: Array | None,
    regressor: Regressor,
) -> FrameIdentifier | None:
    """The Kalman identification of ``laws``' estimates (None when ``cfg.identify`` is off). Each entry's spread is
    the calibration uncertainty's (``Estimates.spread``), else the law's normalization scale; ``prior`` the
    uncertainty's second moment (``Estimates.covariance_*``), else the diagonal of the squared spreads."""
    if not cfg.identify.on:
        return None
    spread = np.concatenate([law.param.scale if s is None else s for law, s in zip(laws, spreads, strict=True)])
    return FrameIdentifier(tuple(law.param for law in laws), prior, spread, cfg.identify, regressor)


class _ServoBase:
    """Everything the hybrid and reference controllers share (dynamics, safety, filtering).

    Names: ``e = y - y_d`` the image error (the paper's Delta y), ``K1_e = K1 e``; ``Q_hat``, ``J_hat`` the
    estimated image Jacobians; ``y_dot_r``, ``q_dot_r`` the reference rates; ``s = q_dot - q_dot_r``.
    """

    kind: Literal["hybrid", "reference"]

    def __init__(self, estimates: Estimates, config: ControllerConfig, params: UR5Params = UR5) -> None:
        self.cfg = config
        self.fk = FastKinematics(params)
        self.Yd = DynamicsRegressor(params)
        self.K1 = np.broadcast_to(np.asarray(config.K1, float), (9,)).copy()
        self.K2 = np.asarray(config.K2, float)
        self.tau_lim = np.asarray(config.torque_limit, float)
        self.v_lim = np.asarray(config.speed_limit, float)
        self.dynamic = DynamicLaw(estimates.theta_d, config.dynamic, _spread(estimates, "theta_d"))
        self.theta_d = self.dynamic.param
        self._dq_r_f: Array | None = None
        self._steps = 0
        self._cond = float("nan")
        self._V = float("nan")
        self._norms: tuple[float, ...] = (0.0, 0.0, 0.0)
        self.L: Array | None = None
        self.K1z: Array | None = None
        n = max(2, int(np.ceil(config.desired_history_s / config.dt)) + 1)
        self._yd_t = np.full(n, np.nan)
        self._yd = np.zeros((n, 9))
        self._last_frame_t: float | None = None
        self.frames_used = 0
        """Frames that stepped the image laws (``adapt_on="frames"``)."""
        self.adapt = config.adapt
        """Whether the adaptive laws run (``ControllerConfig.adapt`` at first); a phase layer may freeze and resume
        them without rebuilding the controller (the estimates are kept)."""
        self.fused = not config.square
        """Whether :meth:`step` may run the control law as one compiled kernel (``_kernels.servo_step``, equal to
        the step-by-step form, tested): not in the square variant, and only while every law is the stock class of
        :mod:`harvestvs.servo.laws` with its methods as defined there (a subclassed law, or a patched method, runs step
        by step). Set False to force the step-by-step form (e.g. after editing a law's method in ``laws.py``)."""
        self._patched: bool | None = None
        self._adapt_steps = config.adapt_on == "steps"
        self.identifier: FrameIdentifier | None = None
        """The Kalman identification of the image laws' parameters (``ControllerConfig.identify``), or None."""
        self._init_fused()

    # subclass hooks -------------------------------------------------------------------------
    def _reference(
        self, obs: Observation, arm: ArmState, ref: TrajectorySample, e: Array
    ) -> tuple[Array, Array, Array]:
        """``(y_dot_r, Q_hat, J_hat y_f_dot)`` (the last is zeros without a fixed camera)."""
        raise NotImplementedError

    def _adapt_image_laws(
        self, arm: ArmState, y: Array, y_f: Array | None, dy_f: Array | None, dq: Array, K1_e: Array, dt: float
    ) -> None:
        """Step the image laws by ``dt`` [s] with their regressors at ``(arm, y, y_f, dq, dy_f)`` and ``K1_e``."""
        raise NotImplementedError

    def _features_ok(self, obs: Observation) -> bool:
        return obs.valid and features_valid(obs.y)

    def _measurement_ok(self, m: Measurement) -> bool:
        return features_valid(m.y)

    def theta_norms(self) -> tuple[float, ...]:
        raise NotImplementedError

    # helpers --------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the filter state and the square variant's ``L`` (call before a new run)."""
        self._dq_r_f = None
        self._steps = 0
        self.L = self.K1z = None
        self._yd_t[:] = np.nan
        self._last_frame_t = None
        self.frames_used = 0
        self._patched = None
        if self.identifier is not None:
            self.identifier.reset()

    def _weighted(self, e: Array) -> Array:
        """``K1 e``, or ``L^T K1_z L e`` in the square variant (enters the torque and the laws alike)."""
        if self.cfg.square and self.L is not None and self.K1z is not None:
            return np.ascontiguousarray(self.L.T @ (self.K1z @ (self.L @ e)))
        return np.ascontiguousarray(self.K1 * e)

    def _desired_at(self, t: float) -> Array | None:
        """The desired image remembered nearest to time ``t`` [s] (None if older than the history)."""
        i = kernels.nearest(self._yd_t, t)
        return self._yd[i] if abs(self._yd_t[i] - t) <= 1.5 * self.cfg.dt else None

    def _norm(self, dq: Array) -> float:
        """``1 + (||q_dot|| / normalize_speed)^2``: the normalization of the image laws' step."""
        return 1.0 + float(np.dot(dq, dq)) / self.cfg.normalize_speed**2

    def _image_laws(self, obs: Observation, arm: ArmState, e: Array, K1_e: Array, adapt: bool) -> None:
        """When the image laws step (spec 5 safeguards, docs/DECISIONS.md): on the observation at every step, or on
        the frame that arrived (``adapt_on``), above the dead-zone, normalized by the joint speed; ``adapt``
        False only notes the frame's time (the next frame steps from it)."""
        cfg = self.cfg
        dz = 6.0 * cfg.deadzone_px**2  # dead-zone on the RMS over the 6 pixel coordinates
        m = obs.measurement
        if not obs.predicted or cfg.adapt_on == "steps":
            if adapt and kernels.pixel_sq(e) > dz:
                self._adapt_image_laws(arm, obs.y, obs.y_f, obs.dy_f, obs.dq, K1_e, cfg.dt / self._norm(obs.dq))
            if m is not None:
                self._identify(m, adapt)  # every frame that arrived, whatever drives the gradient laws
            return
        if m is not None:
            self._identify(m, adapt)
        gated = None if m is None else self._frame_gate(m, adapt)
        if m is None or gated is None or not cfg.identify.gradient:
            return  # no frame, or one that does not step the laws
        e_c, dt_c = gated
        arm_c = _arm(self.fk.state(m.q))
        self._adapt_image_laws(arm_c, m.y, m.y_f, m.dy_f, np.asarray(m.dq, float), self._weighted(e_c), dt_c)
        self.frames_used += 1

    def _identify(self, m: Measurement, adapt: bool) -> None:
        """Hand the frame to the Kalman identification (``ControllerConfig.identify``): a valid frame pairs with the
        previous one and, with ``adapt``, updates the image laws' estimates; an invalid one ends the pair."""
        ident = self.identifier
        if ident is None:
            return
        if not self._measurement_ok(m):
            ident.reset()
            return
        y_f = _ZERO9 if m.y_f is None or self.kind == "reference" else np.asarray(m.y_f, float)
        idc = self.cfg.identify
        ident.update(
            m.t, np.asarray(m.q, float), np.asarray(m.y, float), y_f, self.cfg.max_frame_gap_s, adapt,
            idc.pixel_sigma or 0.0, idc.depth_coeff or 0.0,
        )  # fmt: skip

    def _frame_gate(self, m: Measurement, adapt: bool) -> tuple[Array, float] | None:
        """Whether a frame steps the image laws: valid, its desired image remembered, ``adapt``, within
        ``max_frame_gap_s`` of the previous frame (whose time it notes) and above the dead-zone. Returns its error
        ``e_c = y(t_c) - y_d(t_c)`` (with ``image_error``: the innovation instead, or added) and the step [s] (time
        since the previous frame over the speed normalization)."""
        cfg = self.cfg
        if not self._measurement_ok(m):
            return None
        prev, self._last_frame_t = self._last_frame_t, m.t
        y_d = self._desired_at(m.t)
        if not adapt or prev is None or y_d is None or not 0 < m.t - prev <= cfg.max_frame_gap_s:
            return None
        e_c = np.asarray(m.y, float) - y_d  # the frame's measured error at its capture time
        if kernels.pixel_sq(e_c) <= 6.0 * cfg.deadzone_px**2:
            return None
        if cfg.image_error != "tracking":  # measurement minus prediction, both at the same time
            if m.innovation is not None and _finite9(m.innovation):
                inn = cfg.innovation_gain * np.asarray(m.innovation, float)
                e_c = inn if cfg.image_error == "innovation" else e_c + inn
            elif cfg.image_error == "innovation":
                return None
        return e_c, (m.t - prev) / self._norm(np.asarray(m.dq, float))

    # the control law (paper eq15-eq20, spec 5) ------------------------------------------------
    def step(self, obs: Observation, ref: TrajectorySample) -> Command:
        """One control step: torque command and diagnostics for observation ``obs`` and desired ``ref``."""
        if self.fused and self._stock_laws():
            if self._patched is None:  # once: a stock class whose methods were patched runs step by step
                self._patched = not all(is_stock(law) for law in self._laws())
            if not self._patched:
                return self._step_fused(obs, ref)
        q = np.asarray(obs.q, dtype=float)
        dq = np.asarray(obs.dq, dtype=float)
        if q.shape != (6,) or dq.shape != (6,) or not (kernels.all_finite(q) and kernels.all_finite(dq)):
            raise ValueError(f"joint state must be finite with shape (6,), got q={obs.q}, dq={obs.dq}")
        cfg = self.cfg
        slot = self._steps % len(self._yd_t)
        self._yd_t[slot] = obs.t
        self._yd[slot] = ref.y
        self._steps += 1
        if not self._features_ok(obs):
            return self._hold(obs, q, dq)  # spec 5: lost feature -> hold, adaptation frozen
        chain = self.fk.state(q)
        arm = _arm(chain)
        e = np.asarray(obs.y, dtype=float) - ref.y  # Delta y = y - y_d                         (spec 5)
        y_dot_r, Q_hat, J_dyf = self._reference(obs, arm, ref, e)  # eq15: y_dot_r = y_dot_d - lam e - J_hat y_f_dot
        if cfg.square:  # spec 5, square variant: z = L y, L = Q_hat(0)^#
            if self.L is None or self.K1z is None:
                self.L = np.asarray(np.linalg.pinv(Q_hat), dtype=float)
                self.K1z = Q_hat.T @ (self.K1[:, None] * Q_hat)
            Q_z, y_dot_r_z = self.L @ Q_hat, self.L @ y_dot_r
        else:
            Q_z, y_dot_r_z = Q_hat, y_dot_r
        K1_e = self._weighted(e)
        init = self._dq_r_f is None
        if self._dq_r_f is None:
            self._dq_r_f = np.zeros(6)
        dq_r, ddq_r, A = kernels.joint_reference(
            np.ascontiguousarray(Q_z), np.ascontiguousarray(y_dot_r_z, dtype=float), cfg.pinv_damping, self.v_lim,
            self._dq_r_f, init, cfg.dt, cfg.ddq_r_tau,
        )  # eq15: q_dot_r = Q_hat^# y_dot_r (damped, speed-limited); q_ddot_r by dirty derivative (spec 4)  # fmt: skip
        s = dq - dq_r  # eq15: sliding vector s = q_dot - q_dot_r
        Yd = self.Yd.at(chain.R_rel, chain.R, chain.p, dq, dq_r, ddq_r)  # spec 4: Y_d(q, q_dot, q_dot_r, q_ddot_r)
        tau, saturated = kernels.torque(
            Yd, self.dynamic.theta, np.ascontiguousarray(Q_hat), K1_e, self.K2, s, self.tau_lim
        )
        # eq16: tau = Y_d theta_d - Q_hat^T K1 e - K2 s, saturated at the UR5 limits (spec 5)
        adapting = self.adapt and not (saturated and cfg.freeze_when_saturated)  # spec 5: frozen while saturated
        if adapting:
            self.dynamic.update(self.dynamic.direction(Yd, s), cfg.dt)  # eq17
        self._image_laws(obs, arm, e, K1_e, adapting and obs.settled)  # eq18, eq19 (spec 6 for the reference)
        self._diagnose(chain, A, e, K1_e, s)
        diag = Diagnostics(
            obs.t, e, float(np.sqrt(e @ e)), s, dq_r, self._cond, self._V, saturated, True, adapting, self._norms,
            Q_hat @ dq + J_dyf,
        )  # fmt: skip
        return Command(tau, diag)

    def _step_fused(self, obs: Observation, ref: TrajectorySample) -> Command:
        """:meth:`step` with the checks and eq15-eq19 in one compiled call (``_kernels.servo_step``); a frame that
        arrived with a predicted observation steps the image laws here, as in the step-by-step form."""
        c, k = np.ascontiguousarray, kernels
        q, dq = c(obs.q, dtype=float), c(obs.dq, dtype=float)
        if q.shape != (6,) or dq.shape != (6,):
            raise ValueError(f"joint state must be finite with shape (6,), got q={obs.q}, dq={obs.dq}")
        y = obs.y
        y_f, dy_f = (_ZERO9, _ZERO9) if self._kind_id == k.REFERENCE else (obs.y_f, obs.dy_f)
        valid = obs.valid and y is not None and y_f is not None and dy_f is not None
        if valid:
            y, y_f, dy_f = c(y, dtype=float), c(y_f, dtype=float), c(dy_f, dtype=float)
            valid = y.shape == y_f.shape == dy_f.shape == (9,)
        if not valid:
            y = y_f = dy_f = _ZERO9
        init = self._dq_r_f is None
        if init:
            self._dq_r_f = np.zeros(6)
        steps = self._steps
        self._steps = steps + 1
        diag_now = steps % self.cfg.diag_every == 0  # the 1st, (n+1)th, ... step, as in _diagnose
        image_now = obs.settled and (self._adapt_steps or not obs.predicted)
        P_img, P_m = self._image_packed()
        out, flags = k.servo_step(
            self._kind_id, obs.t, q, dq, y, y_f, dy_f, valid, c(ref.y, dtype=float), c(ref.dy, dtype=float),
            self._yd_t, self._yd, steps % len(self._yd_t), P_img, P_m, self.dynamic.param.packed, self._leaks,
            self._dq_r_f, init, self.adapt, image_now, diag_now, self._consts, self.fk.placements.packed, self._ws,
        )  # fmt: skip
        if flags & k.F_BAD_JOINTS:
            self._steps -= 1
            raise ValueError(f"joint state must be finite with shape (6,), got q={obs.q}, dq={obs.dq}")
        if flags & k.F_LOST:
            return self._hold(obs, q, dq)  # spec 5: lost feature -> hold, adaptation frozen
        adapting = bool(flags & k.F_ADAPTING)
        e = out[k.O_E : k.O_K1E]
        m = obs.measurement
        framed = m is not None and obs.predicted and not self._adapt_steps
        if m is not None:  # the Kalman identification on every frame that arrived (gains.identify)
            self._identify(m, adapting and obs.settled)
        if m is not None and framed:  # eq18, eq19 on the frame that arrived
            self._frame_fused(m, adapting and obs.settled)
        if diag_now:
            self._cond, self._V = float(out[k.O_COND]), float(out[k.O_V])
            stepped = framed or (m is not None and self.identifier is not None)  # estimates moved after the kernel
            self._norms = self.theta_norms() if stepped else (out[k.O_NORMS], out[k.O_NORMS + 1], out[k.O_NORMS + 2])
        diag = Diagnostics(
            obs.t, e, out[k.O_ENORM], out[k.O_S : k.O_DQR], out[k.O_DQR : k.O_DYHAT], self._cond, self._V,
            bool(flags & k.F_SATURATED), True, adapting, self._norms, out[k.O_DYHAT : k.O_ENORM],
        )  # fmt: skip
        return Command(out[k.O_TAU : k.O_E], diag)

    def _frame_fused(self, m: Measurement, adapt: bool) -> None:
        """The frame branch of :meth:`_image_laws` with the laws' step in one compiled call (``_kernels.frame_step``)."""
        gated = self._frame_gate(m, adapt)
        if gated is None or not self.cfg.identify.gradient:
            return
        e_c, dt_c = gated
        c, hybrid = np.ascontiguousarray, self.kind == "hybrid"
        y_f, dy_f = (c(m.y_f, dtype=float), c(m.dy_f, dtype=float)) if hybrid else (_ZERO9, _ZERO9)
        P_img, P_m = self._image_packed()
        kernels.frame_step(
            self._kind_id, c(m.q, dtype=float), c(m.dq, dtype=float), c(m.y, dtype=float), y_f, dy_f, e_c, dt_c,
            P_img, P_m, self._leaks, self._consts, self.fk.placements.packed,
        )  # fmt: skip
        self.frames_used += 1

    def _init_fused(self) -> None:
        """The packed gains, leaks and workspace (with its chain and arm views) of the fused step."""
        cfg, k = self.cfg, kernels
        consts = np.zeros(k.N_CONSTS)
        consts[[k.C_LAM, k.C_DAMP, k.C_DT, k.C_TAU_F]] = cfg.lam, cfg.pinv_damping, cfg.dt, cfg.ddq_r_tau
        consts[k.C_FREEZE] = float(cfg.freeze_when_saturated)
        consts[k.C_DEADZONE] = 6.0 * cfg.deadzone_px**2  # dead-zone on the RMS over the 6 pixel coordinates
        consts[k.C_SPEED2] = cfg.normalize_speed**2
        consts[k.C_K1 : k.C_K1 + 9], consts[k.C_K2 : k.C_K2 + 6] = self.K1, self.K2
        consts[k.C_VLIM : k.C_VLIM + 6], consts[k.C_TLIM : k.C_TLIM + 6] = self.v_lim, self.tau_lim
        self._consts = consts
        self._leaks = np.array([cfg.kinematic.leak, cfg.mapping.leak, cfg.dynamic.leak])
        ws = self._ws = np.zeros(k.N_WS)
        self._chain_ws = ChainState(
            ws[k.W_RREL : k.W_R].reshape(6, 3, 3), ws[k.W_R : k.W_P].reshape(6, 3, 3), ws[k.W_P : k.W_RE].reshape(6, 3),
            ws[k.W_RE : k.W_TE].reshape(3, 3), ws[k.W_TE : k.W_JV], ws[k.W_JV : k.W_JW].reshape(3, 6),
            ws[k.W_JW : k.W_A].reshape(3, 6),
        )  # fmt: skip
        self._arm_ws = _arm(self._chain_ws)
        self._A_ws = ws[k.W_A : k.N_WS].reshape(6, 6)

    def _stock_laws(self) -> bool:
        """Whether every law is the stock class (the fused step hard-codes their equations; checked at every step,
        cheaply: whether the classes' methods were patched is checked once, at the first step, by ``is_stock``)."""
        raise NotImplementedError

    def _laws(self) -> tuple[object, ...]:
        """The law objects."""
        raise NotImplementedError

    def _image_packed(self) -> tuple[Array, Array]:
        """The image laws' packed estimates the fused step updates: theta_k's and theta_m's, or theta_e's and a
        placeholder."""
        raise NotImplementedError

    _kind_id = kernels.HYBRID

    def _diagnose(self, chain: ChainState, A: Array, e: Array, K1_e: Array, s: Array) -> None:
        """Every ``diag_every`` steps: ``cond(Q_hat)`` from ``A = Q_hat^T Q_hat``, ``V``, the estimate norms."""
        if self._steps % self.cfg.diag_every == 1 or self.cfg.diag_every == 1:
            ev = np.linalg.eigvalsh(A)
            self._cond = float(np.sqrt(ev[-1] / max(ev[0], 1e-300)))
            zero = np.zeros(6)
            at = self.Yd.at
            Hs = (at(chain.R_rel, chain.R, chain.p, zero, zero, s) - at(chain.R_rel, chain.R, chain.p, zero, zero, zero)) @ self.dynamic.theta  # fmt: skip
            self._V = float(0.5 * s @ Hs + 0.5 * e @ K1_e)  # = 1/2 dz^T K1_z dz in the square variant
            self._norms = self.theta_norms()

    def _hold(self, obs: Observation, q: Array, dq: Array) -> Command:
        zero = np.zeros(6)
        tau = self.dynamic.feedforward(self.Yd(q, zero, zero, zero)) - self.K2 * dq  # g_hat(q) - K2 q_dot
        saturated = bool(np.any(np.abs(tau) > self.tau_lim))
        tau = np.clip(tau, -self.tau_lim, self.tau_lim)
        self._dq_r_f = zero.copy()
        nan9 = np.full(9, np.nan)
        diag = Diagnostics(
            obs.t, nan9, float("nan"), dq.copy(), zero, self._cond, float("nan"), saturated, False, False,
            self.theta_norms(), np.zeros(9),
        )  # fmt: skip
        return Command(tau, diag)


def _arm(c: ChainState) -> ArmState:
    """What the image models need from the arm (:class:`ArmState`) out of the kernels' :class:`ChainState`."""
    return ArmState(c.R_be, c.t_be, c.Jv, c.Jw)


def _norm_of(law: DynamicLaw | KinematicLaw | MappingLaw | EyeInHandLaw) -> float:
    return float(np.linalg.norm(law.param.normalized))


class HybridController(_ServoBase):
    """The paper's hybrid (eye-in-hand + fixed camera) adaptive tracking controller."""

    kind = "hybrid"

    def __init__(self, estimates: Estimates, config: ControllerConfig | None = None, params: UR5Params = UR5) -> None:
        cfg = config or ControllerConfig()
        super().__init__(estimates, cfg, params)
        self.kinematic = KinematicLaw(estimates.theta_k, cfg.kinematic, _spread(estimates, "theta_k"))
        self.mapping = MappingLaw(estimates.theta_m, cfg.mapping, _spread(estimates, "theta_m"))
        self.theta_k = self.kinematic.param
        self.theta_m = self.mapping.param
        self.identifier = _identifier(
            cfg, (self.kinematic, self.mapping), (_spread(estimates, "theta_k"), _spread(estimates, "theta_m")),
            estimates.covariance_km, self._frame_regressor,
        )  # fmt: skip

    def _frame_regressor(self, q: Array, y: Array, y_f: Array, dq: Array, dy_f: Array) -> Array:
        """``[Y(q, y, y_f, dq) W(q, y, y_f, dy_f)]`` (9x198): a frame pair's image motion is this times
        ``(theta_k, theta_m)`` (:mod:`harvestvs.servo.identification`)."""
        a, c = _arm(self.fk.state(q)), np.ascontiguousarray
        return identify_kernels.frame_regressor_hybrid(a.R, a.t, a.Jv, a.Jw, c(y), c(y_f), c(dq), c(dy_f))

    def _stock_laws(self) -> bool:
        return (
            type(self.kinematic) is KinematicLaw
            and type(self.mapping) is MappingLaw
            and type(self.dynamic) is DynamicLaw
        )

    def _laws(self) -> tuple[object, ...]:
        return self.kinematic, self.mapping, self.dynamic

    def _image_packed(self) -> tuple[Array, Array]:
        return self.kinematic.param.packed, self.mapping.param.packed

    def _features_ok(self, obs: Observation) -> bool:
        return obs.valid and features_valid(obs.y) and features_valid(obs.y_f) and _finite9(obs.dy_f)

    def _measurement_ok(self, m: Measurement) -> bool:
        return features_valid(m.y) and features_valid(m.y_f) and _finite9(m.dy_f)

    def _reference(
        self, obs: Observation, arm: ArmState, ref: TrajectorySample, e: Array
    ) -> tuple[Array, Array, Array]:
        assert obs.y_f is not None and obs.dy_f is not None
        Q_hat = self.kinematic.Q_hat(arm, obs.y, obs.y_f)  # eq15 (spec 3, Property 1)
        J_dyf = self.mapping.J_hat_times(arm, obs.y, obs.y_f, obs.dy_f)  # eq15 (spec 3, Property 2)
        return ref.dy - self.cfg.lam * e - J_dyf, Q_hat, J_dyf  # eq15: y_dot_r = y_dot_d - lam e - J_hat y_f_dot

    def _adapt_image_laws(
        self, arm: ArmState, y: Array, y_f: Array | None, dy_f: Array | None, dq: Array, K1_e: Array, dt: float
    ) -> None:
        assert y_f is not None and dy_f is not None
        self.kinematic.update(self.kinematic.direction(arm, y, y_f, dq, K1_e), dt)  # eq18
        self.mapping.update(self.mapping.direction(arm, y, y_f, dy_f, K1_e), dt)  # eq19

    def theta_norms(self) -> tuple[float, ...]:
        return (_norm_of(self.kinematic), _norm_of(self.mapping), _norm_of(self.dynamic))


class ReferenceController(_ServoBase):
    """Eye-in-hand-only adaptive controller (the paper's comparison), same gains and safeguards."""

    kind = "reference"

    def __init__(self, estimates: Estimates, config: ControllerConfig | None = None, params: UR5Params = UR5) -> None:
        cfg = config or ControllerConfig()
        super().__init__(estimates, cfg, params)
        self.eye_in_hand = EyeInHandLaw(estimates.theta_e, cfg.kinematic, _spread(estimates, "theta_e"))
        self.theta_e = self.eye_in_hand.param
        if cfg.identify.reference:  # off by default: see IdentificationConfig.reference
            self.identifier = _identifier(
                cfg,
                (self.eye_in_hand,),
                (_spread(estimates, "theta_e"),),
                estimates.covariance_e,
                self._frame_regressor,
            )

    def _frame_regressor(self, q: Array, y: Array, y_f: Array, dq: Array, dy_f: Array) -> Array:
        """``Y_eih(q, y, dq)`` (9x45): a frame pair's image motion for a static target (the fruit's own motion is
        not in the eye-in-hand model; it is the reference's blind spot, here as in its gradient law)."""
        a = _arm(self.fk.state(q))
        return identify_kernels.frame_regressor_eih(a.R, a.Jv, a.Jw, np.ascontiguousarray(y), np.ascontiguousarray(dq))

    def _stock_laws(self) -> bool:
        return type(self.eye_in_hand) is EyeInHandLaw and type(self.dynamic) is DynamicLaw

    def _laws(self) -> tuple[object, ...]:
        return self.eye_in_hand, self.dynamic

    _kind_id = kernels.REFERENCE
    _no_mapping = np.ones((6, 81))

    def _image_packed(self) -> tuple[Array, Array]:
        return self.eye_in_hand.param.packed, self._no_mapping

    def _reference(
        self, obs: Observation, arm: ArmState, ref: TrajectorySample, e: Array
    ) -> tuple[Array, Array, Array]:
        return ref.dy - self.cfg.lam * e, self.eye_in_hand.Q_hat(arm, obs.y), _ZERO9  # spec 6: y_dot_d - lam e

    def _adapt_image_laws(
        self, arm: ArmState, y: Array, y_f: Array | None, dy_f: Array | None, dq: Array, K1_e: Array, dt: float
    ) -> None:
        self.eye_in_hand.update(self.eye_in_hand.direction(arm, y, dq, K1_e), dt)  # spec 6

    def theta_norms(self) -> tuple[float, ...]:
        return (_norm_of(self.eye_in_hand), 0.0, _norm_of(self.dynamic))


def at_frame_rate(config: ControllerConfig, rate_hz: float) -> ControllerConfig:
    """``config`` for a camera at ``rate_hz`` [Hz]: below ``K1_frame_rate_hz``, ``K1 <- K1 * rate_hz /
    K1_frame_rate_hz`` (and ``K1_frame_rate_hz <- rate_hz``, so applying it twice changes nothing); ``config``
    itself at or above that rate, or when ``K1_frame_rate_hz`` is 0. The image stiffness, and the image laws' gain
    it carries (eq16, eq18-19), scale down with a slower camera because a frame's hold and latency lag the loop by
    a fixed number of frame intervals; a faster camera does not make it stiffer (at 60 Hz with the RealSense preset
    twice the 30 Hz ``K1`` saturated the torques and lost a seed)."""
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"the camera frame rate must be a positive number of Hz, got {rate_hz!r}")
    if config.K1_frame_rate_hz == 0 or rate_hz >= config.K1_frame_rate_hz:
        return config
    f = rate_hz / config.K1_frame_rate_hz
    K1 = config.K1 * f if isinstance(config.K1, (int, float)) else tuple(float(k) * f for k in config.K1)
    return replace(config, K1=K1, K1_frame_rate_hz=float(rate_hz))


def with_camera_noise(config: ControllerConfig, pixel_sigma: float, depth_coeff: float) -> ControllerConfig:
    """``config`` with the camera's feature noise (``pixel_sigma`` [px], ``depth_coeff`` [mm per m^2]) filled in where
    the identification (``config.identify``) leaves it None; ``config`` itself when the identification is off."""
    idc = config.identify
    if not idc.on or (idc.pixel_sigma is not None and idc.depth_coeff is not None):
        return config
    for name, v in (("pixel_sigma", pixel_sigma), ("depth_coeff", depth_coeff)):
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"the camera's {name} must be a finite, non-negative number, got {v!r}")
    filled = replace(
        idc,
        pixel_sigma=float(pixel_sigma) if idc.pixel_sigma is None else idc.pixel_sigma,
        depth_coeff=float(depth_coeff) if idc.depth_coeff is None else idc.depth_coeff,
    )
    return replace(config, identify=filled)


def make_controller(
    kind: Literal["hybrid", "reference"], estimates: Estimates, config: ControllerConfig | None = None
) -> HybridController | ReferenceController:
    """Controller by name, with a clear error for unknown names."""
    if kind == "hybrid":
        return HybridController(estimates, config)
    if kind == "reference":
        return ReferenceController(estimates, config)
    raise ValueError(f"unknown controller {kind!r}; choose 'hybrid' or 'reference'")
