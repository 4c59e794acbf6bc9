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

Safeguards (in :class:`ControllerConfig` and the module constants): normalized and box-projected adaptation, damped
pseudo-inverse, filtered ``q_ddot_r`` (dirty derivative, time constant ``ddq_r_tau``), joint
reference speed limits, torque saturation at the UR5 ratings, adaptation frozen while saturated
or while a feature is lost, a dead-zone on the kinematic adaptation. When a feature is lost
(NaN, non-positive depth, or flagged invalid) the controller **holds**: ``tau = g_hat(q) - K2
q_dot`` (estimated gravity plus damping), adaptation frozen, ``Diagnostics.features_ok = False``.

No MuJoCo here: a controller takes an :class:`Observation` and a desired sample and returns a
:class:`Command`, so the same object can drive a real arm.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from harvestvs.camera import CameraSpec, features_valid
from harvestvs.robot.dynamics import DynamicsRegressor
from harvestvs.robot.fast import ChainState, FastKinematics
from harvestvs.robot.params import UR5, UR5Params
from harvestvs.servo import _identify_kernels as identify_kernels
from harvestvs.servo import _kernels as kernels
from harvestvs.servo.adaptation import AdaptationConfig, AdaptiveParameter
from harvestvs.servo.estimates import Estimates
from harvestvs.servo.identification import FrameIdentifier
from harvestvs.servo.laws import DynamicLaw, EyeInHandLaw, KinematicLaw, MappingLaw
from harvestvs.servo.parameterization import ArmState
from harvestvs.servo.trajectories import TrajectorySample
from harvestvs.transforms import Array
from harvestvs.validation import FieldError, bounded, check_fields


class Measurement(NamedTuple):
    """One eye-in-hand frame as the image laws use it: features ``y`` (9,) [px, px, mm] measured at capture
    time ``t`` [s], the joint state ``q`` [rad], ``dq`` [rad/s] (6,) at that time, and the fixed camera's
    estimates ``y_f``, ``dy_f`` (9,) then (None for eye-in-hand-only use). ``innovation`` (9,): the frame carried
    forward to now minus the estimator's prediction of now (None on a first frame or after a loss)."""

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
    ``1/2 s^T H_hat s + 1/2 dy^T K1 dy`` (updated every :data:`DIAG_EVERY` steps, NaN before)."""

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


MAX_FRAME_GAP_S = 0.1
"""Frames further apart than this [s] (after a loss) do not step the image laws nor pair in the identification."""
DESIRED_HISTORY_S = 2.0
"""How long the desired image is remembered [s], to compare a late frame with ``y_d`` at its capture time (longer
than any camera latency; an older frame does not step the image laws)."""
BLEND_SPEED = 0.15
"""``image_error = "blend"``: the joint speed [rad/s] at which the tracking error's weight is one half (0.3 gave the same
1 Hz rows: 3.06 px ideal, 5.86 with a frame of latency; docs/DECISIONS.md, record 30)."""
DIAG_EVERY = 10
"""Control steps between updates of the logged ``cond(Q_hat)``, ``V`` and estimate norms."""


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and safeguards. Defaults are the spec's prototype gains (section 7) except the wrists' ``K2`` (8, not 4:
    docs/DECISIONS.md, "Wrist damping"), with the Kalman identification on (``identify``)."""

    lam: float = bounded(3.0, gt=0, le=100)
    """Image error feedback [1/s]."""
    K1: float | tuple[float, ...] = bounded(2e-4, gt=0, le=1e3)
    """Image-error stiffness (scalar or 9 diagonal entries, (u, v, depth) per feature) [N m per (px*px/rad)]; it
    also scales the image laws (eq18-19)."""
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
    null_gain: float = bounded(1.0, ge=0, le=100)
    """The secondary task in the image task's null space [1/s]: ``q_dot_r += N z``; ``z`` pulls a joint back from
    beyond 85 % of its limit and undoes the wrist's counter-rotation ``((q4 - q4_0) - (q6 - q6_0)) / 2`` since the task
    started while the wrist is within 15 deg of its singularity ``q5 ~ 0`` (where the image does not see it, and it winds
    up); and within 97 % of its limit a joint's reference never moves further out. 0: none of it."""
    freeze_when_saturated: bool = True
    """Freeze every adaptive law while a torque saturates (spec 5)."""
    normalize_speed: float = bounded(0.5, gt=0, allow_inf=True)
    """Normalized gradient for the image laws: their step is divided by ``1 + (||q_dot|| / normalize_speed)^2``
    [rad/s], so a jolt of the arm (a large regressor) cannot throw the estimates (``inf``: the plain law)."""
    kinematic: AdaptationConfig = field(default_factory=AdaptationConfig)
    """The kinematic law (eq18; the eye-in-hand law of the reference, spec 6)."""
    mapping: AdaptationConfig = field(default_factory=AdaptationConfig)
    """The camera-to-camera mapping law (eq19)."""
    dynamic: AdaptationConfig = field(default_factory=lambda: AdaptationConfig(gamma=0.5))
    """The dynamics law (eq17)."""
    image_error: Literal["tracking", "blend"] = "blend"
    """The error the gradient image laws (eq18-19) step on, per frame: ``tracking`` the frame's ``y(t_c) - y_d(t_c)``
    (the paper's; ``controller = "paper"`` keeps it); ``blend`` ``w (y(t_c) - y_d(t_c)) + innovation`` with ``w = 1 /
    (1 + (||q_dot|| / BLEND_SPEED)^2)``, the innovation (``Measurement.innovation``: measurement minus prediction at the
    same time) being what the camera's latency does not bias: the tracking part fades as the arm moves fast. With
    ``tracking`` a 1 Hz swing seen a frame late diverged on 5 of 10 seeds (docs/DECISIONS.md, record 30)."""
    identify: bool = True
    """Kalman identification of the hybrid's image-law parameters from each frame's image motion, beside the paper's
    gradient laws (:mod:`harvestvs.servo.identification`); False: the paper's laws alone (``configs/paper.toml``)."""
    fruit_rate_error: float = bounded(0.0, ge=0, le=10)
    """Relative error of the fixed camera's fruit motion between two frames, in the identification's frame noise
    (:class:`~harvestvs.servo.identification.FrameIdentifier`): frames where the fruit moves fast weigh less. 0 in the
    tracking experiments (a 0.2 Hz fruit seen well: 0.5 took the ideal circle from 0.240 to 0.269 px); 0.5 in the
    harvest, where gusts swing the fruit (docs/DECISIONS.md, record 33)."""
    adapt: bool = True
    """False: fixed estimates (e.g. the calibrated oracle)."""

    def __post_init__(self) -> None:
        check_fields(self)
        if np.size(self.K1) not in (1, 9):
            raise FieldError("ControllerConfig", "K1", f"must be a scalar or 9 values, got {self.K1!r}")
        if self.image_error not in ("tracking", "blend"):
            raise FieldError("ControllerConfig", "image_error", f"must be tracking or blend, got {self.image_error!r}")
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


class _ServoBase:
    """Everything the hybrid and reference controllers share (dynamics, safety, filtering).

    Names: ``e = y - y_d`` the image error (the paper's Delta y), ``K1_e = K1 e``; ``Q_hat``, ``J_hat`` the
    estimated image Jacobians; ``y_dot_r``, ``q_dot_r`` the reference rates; ``s = q_dot - q_dot_r``.

    The step is chosen once, here, by the laws the controller is given: the stock classes of
    :mod:`harvestvs.servo.laws` run as one compiled kernel (``_kernels.servo_step``), any other law (a subclass a user
    writes, ``examples/custom_law.py``) runs the readable step, :meth:`readable_step`, which calls the law objects
    (the two forms are held equal by ``tests/test_controller.py``).
    """

    kind: Literal["hybrid", "reference"]
    _kind_id = kernels.HYBRID

    def __init__(
        self,
        estimates: Estimates,
        config: ControllerConfig,
        params: UR5Params,
        dynamic: type[DynamicLaw],
        camera: CameraSpec | None,
    ) -> None:
        self.cfg = config
        self.camera = camera
        """The camera whose frame noise the identification assumes (None: its model-error floor alone)."""
        self.fk = FastKinematics(params)
        self.Yd = DynamicsRegressor(params)
        self.K1 = np.broadcast_to(np.asarray(config.K1, float), (9,)).copy()
        self.K2 = np.asarray(config.K2, float)
        self.tau_lim = np.asarray(config.torque_limit, float)
        self.v_lim = np.asarray(config.speed_limit, float)
        self.q_lim = np.asarray(params.position_limit, float)
        """Joint limits [rad] the reference respects (:attr:`ControllerConfig.null_gain`)."""
        self._q_rest = np.zeros(6)
        """The posture the current task started in (set at the first step after a reset)."""
        self._dynamic = dynamic(estimates.theta_d, config.dynamic, _spread(estimates, "theta_d"))
        self._dq_r_f: Array | None = None
        self._steps = 0
        self._cond = float("nan")
        self._V = float("nan")
        self._norms: tuple[float, ...] = (0.0, 0.0, 0.0)
        n = max(2, int(np.ceil(DESIRED_HISTORY_S / config.dt)) + 1)
        self._yd_t = np.full(n, np.nan)
        self._yd = np.zeros((n, 9))
        self._last_frame_t: float | None = None
        self.frames_used = 0
        """Frames that stepped the image laws."""
        self.adapt = config.adapt
        """Whether the adaptive laws run (``ControllerConfig.adapt`` at first); a phase layer may freeze and resume
        them without rebuilding the controller (the estimates are kept)."""
        self.identifier: FrameIdentifier | None = None
        """The Kalman identification of the image laws' parameters (``ControllerConfig.identify``), or None."""
        self._init_compiled()

    def _choose_step(self, laws: tuple[object, ...], stock: tuple[type, ...]) -> None:
        """``step`` is the compiled step when every law is its stock class, else the readable one (once, here)."""
        compiled = all(type(law) is cls for law, cls in zip(laws, stock, strict=True))
        self.compiled = compiled
        """Whether :meth:`step` runs the compiled kernel (the stock laws) or :meth:`readable_step`."""
        self.step = self._step_compiled if compiled else self.readable_step  # type: ignore[method-assign]

    @property
    def dynamic(self) -> DynamicLaw:
        """The dynamics law (eq17); fixed when the controller is built."""
        return self._dynamic

    @property
    def theta_d(self) -> AdaptiveParameter:
        return self._dynamic.param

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

    def _image_packed(self) -> tuple[Array, Array]:
        """The image laws' packed estimates the compiled step updates: theta_k's and theta_m's, or theta_e's and a
        placeholder."""
        raise NotImplementedError

    # helpers --------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the filter state and the remembered desired images (call before a new run)."""
        self._dq_r_f = None
        self._steps = 0
        self._yd_t[:] = np.nan
        self._last_frame_t = None
        self.frames_used = 0
        if self.identifier is not None:
            self.identifier.reset()

    def restore(self) -> None:
        """Every estimate back to where it started (``theta0``) and the identification to its prior, then
        :meth:`reset`: what a phase layer does when the estimates have gone wrong (a harvest arm that keeps losing its
        fruit)."""
        for param in self._params():
            param.theta[:] = param.theta0
        if self.identifier is not None:
            self.identifier.restart()
        self.reset()

    def _params(self) -> tuple[AdaptiveParameter, ...]:
        laws = ("kinematic", "mapping", "dynamic") if self.kind == "hybrid" else ("eye_in_hand", "dynamic")
        return tuple(getattr(self, name).param for name in laws)

    def _desired_at(self, t: float) -> Array | None:
        """The desired image remembered nearest to time ``t`` [s] (None if older than the history)."""
        i = kernels.nearest(self._yd_t, t)
        return self._yd[i] if abs(self._yd_t[i] - t) <= 1.5 * self.cfg.dt else None

    def _norm(self, dq: Array) -> float:
        """``1 + (||q_dot|| / normalize_speed)^2``: the normalization of the image laws' step."""
        return 1.0 + float(np.dot(dq, dq)) / self.cfg.normalize_speed**2

    def _image_laws(self, obs: Observation, arm: ArmState, e: Array, K1_e: Array, adapt: bool) -> None:
        """When the image laws step (spec 5 safeguards, docs/DECISIONS.md): on a measured observation at every step,
        or, when the observation is an estimator's prediction, on the frame that arrived; above the dead-zone,
        normalized by the joint speed; ``adapt`` False only notes the frame's time (the next frame steps from it)."""
        m = obs.measurement
        if not obs.predicted:
            if adapt and kernels.pixel_sq(e) > 6.0 * self.cfg.deadzone_px**2:
                self._adapt_image_laws(arm, obs.y, obs.y_f, obs.dy_f, obs.dq, K1_e, self.cfg.dt / self._norm(obs.dq))
        if m is not None:
            self._identify(m, adapt)  # every frame that arrived
        if not obs.predicted:
            return
        gated = None if m is None else self._frame_gate(m, adapt)
        if m is None or gated is None:
            return  # no frame, or one that does not step the laws
        e_c, dt_c = gated
        arm_c = _arm(self.fk.state(m.q))
        self._adapt_image_laws(arm_c, m.y, m.y_f, m.dy_f, np.asarray(m.dq, float), self.K1 * e_c, dt_c)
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
        cam = self.camera
        ident.update(
            m.t, np.asarray(m.q, float), np.asarray(m.y, float), np.asarray(m.y_f, float), MAX_FRAME_GAP_S, adapt,
            0.0 if cam is None else cam.pixel_sigma, 0.0 if cam is None else cam.depth_coeff,
        )  # fmt: skip

    def _frame_gate(self, m: Measurement, adapt: bool) -> tuple[Array, float] | None:
        """Whether a frame steps the image laws: valid, its desired image remembered, ``adapt``, within
        :data:`MAX_FRAME_GAP_S` of the previous frame (whose time it notes) and above the dead-zone. Returns its error
        ``e_c = y(t_c) - y_d(t_c)`` and the step [s] (time since the previous frame over the speed normalization)."""
        if not self._measurement_ok(m):
            return None
        prev, self._last_frame_t = self._last_frame_t, m.t
        y_d = self._desired_at(m.t)
        if not adapt or prev is None or y_d is None or not 0 < m.t - prev <= MAX_FRAME_GAP_S:
            return None
        e_c = np.asarray(m.y, float) - y_d  # the frame's measured error at its capture time
        if kernels.pixel_sq(e_c) <= 6.0 * self.cfg.deadzone_px**2:
            return None
        dq = np.asarray(m.dq, float)
        if self.cfg.image_error == "blend":  # plus the innovation: measurement minus prediction at the same time
            if m.innovation is None or not _finite9(m.innovation):
                return None  # no innovation on this frame (the first, or after a loss)
            e_c = e_c / (1.0 + float(dq @ dq) / BLEND_SPEED**2) + np.asarray(m.innovation, float)
        return e_c, (m.t - prev) / self._norm(dq)

    # the control law (paper eq15-eq20, spec 5) ------------------------------------------------
    def step(self, obs: Observation, ref: TrajectorySample) -> Command:
        """One control step: torque command and diagnostics for observation ``obs`` and desired ``ref`` (set when the
        controller is built: the compiled step or :meth:`readable_step`)."""
        raise NotImplementedError

    def readable_step(self, obs: Observation, ref: TrajectorySample) -> Command:
        """The control law line by line (eq15-eq19), calling the law objects: what runs for a law a user writes, and
        the reference the compiled step is tested against."""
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
        K1_e = np.ascontiguousarray(self.K1 * e)
        init = self._dq_r_f is None
        if self._dq_r_f is None:
            self._dq_r_f = np.zeros(6)
        dq_r, ddq_r, A = kernels.joint_reference(
            np.ascontiguousarray(Q_hat), np.ascontiguousarray(y_dot_r, dtype=float), cfg.pinv_damping, self.v_lim,
            self._dq_r_f, init, cfg.dt, cfg.ddq_r_tau, q, self._q_rest, cfg.null_gain, self.q_lim,
        )  # eq15: q_dot_r = Q_hat^# y_dot_r + N z (damped, limits, speed-limited); q_ddot_r by dirty derivative  # fmt: skip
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

    def _step_compiled(self, obs: Observation, ref: TrajectorySample) -> Command:
        """:meth:`readable_step` with the checks and eq15-eq19 in one compiled call (``_kernels.servo_step``); a frame
        that arrived with a predicted observation steps the image laws here, as in the readable form."""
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
        diag_now = steps % DIAG_EVERY == 0  # the 1st, (n+1)th, ... step, as in _diagnose
        image_now = obs.settled and not obs.predicted
        P_img, P_m = self._image_packed()
        out, flags = k.servo_step(
            self._kind_id, obs.t, q, dq, y, y_f, dy_f, valid, c(ref.y, dtype=float), c(ref.dy, dtype=float),
            self._yd_t, self._yd, steps % len(self._yd_t), P_img, P_m, self.dynamic.param.packed,
            self._dq_r_f, self._q_rest, init, self.adapt, image_now, diag_now, self._consts, self.fk.placements.packed,
            self._ws,
        )  # fmt: skip
        if flags & k.F_BAD_JOINTS:
            self._steps -= 1
            raise ValueError(f"joint state must be finite with shape (6,), got q={obs.q}, dq={obs.dq}")
        if flags & k.F_LOST:
            return self._hold(obs, q, dq)  # spec 5: lost feature -> hold, adaptation frozen
        adapting = bool(flags & k.F_ADAPTING)
        e = out[k.O_E : k.O_K1E]
        m = obs.measurement
        if m is not None:  # the Kalman identification on every frame that arrived (gains.identify)
            self._identify(m, adapting and obs.settled)
        framed = m is not None and obs.predicted
        if m is not None and framed:  # eq18, eq19 on the frame that arrived
            self._frame_compiled(m, adapting and obs.settled)
        if diag_now:
            self._cond, self._V = float(out[k.O_COND]), float(out[k.O_V])
            stepped = framed or (m is not None and self.identifier is not None)  # estimates moved after the kernel
            self._norms = self.theta_norms() if stepped else (out[k.O_NORMS], out[k.O_NORMS + 1], out[k.O_NORMS + 2])
        diag = Diagnostics(
            obs.t, e, out[k.O_ENORM], out[k.O_S : k.O_DQR], out[k.O_DQR : k.O_DYHAT], self._cond, self._V,
            bool(flags & k.F_SATURATED), True, adapting, self._norms, out[k.O_DYHAT : k.O_ENORM],
        )  # fmt: skip
        return Command(out[k.O_TAU : k.O_E], diag)

    def _frame_compiled(self, m: Measurement, adapt: bool) -> None:
        """The frame branch of :meth:`_image_laws` with the laws' step in one compiled call (``_kernels.frame_step``)."""
        gated = self._frame_gate(m, adapt)
        if gated is None:
            return
        e_c, dt_c = gated
        c, hybrid = np.ascontiguousarray, self.kind == "hybrid"
        y_f, dy_f = (c(m.y_f, dtype=float), c(m.dy_f, dtype=float)) if hybrid else (_ZERO9, _ZERO9)
        P_img, P_m = self._image_packed()
        kernels.frame_step(
            self._kind_id, c(m.q, dtype=float), c(m.dq, dtype=float), c(m.y, dtype=float), y_f, dy_f, e_c, dt_c,
            P_img, P_m, self._consts, self.fk.placements.packed,
        )  # fmt: skip
        self.frames_used += 1

    def _init_compiled(self) -> None:
        """The packed gains and workspace (with its chain and arm views) of the compiled step."""
        cfg, k = self.cfg, kernels
        consts = np.zeros(k.N_CONSTS)
        consts[[k.C_LAM, k.C_DAMP, k.C_DT, k.C_TAU_F]] = cfg.lam, cfg.pinv_damping, cfg.dt, cfg.ddq_r_tau
        consts[k.C_FREEZE] = float(cfg.freeze_when_saturated)
        consts[k.C_DEADZONE] = 6.0 * cfg.deadzone_px**2  # dead-zone on the RMS over the 6 pixel coordinates
        consts[k.C_SPEED2] = cfg.normalize_speed**2
        consts[k.C_K1 : k.C_K1 + 9], consts[k.C_K2 : k.C_K2 + 6] = self.K1, self.K2
        consts[k.C_VLIM : k.C_VLIM + 6], consts[k.C_TLIM : k.C_TLIM + 6] = self.v_lim, self.tau_lim
        consts[k.C_NGAIN] = cfg.null_gain
        consts[k.C_QLIM : k.C_QLIM + 6] = self.q_lim
        self._consts = consts
        self._ws = np.zeros(k.N_WS)

    def _diagnose(self, chain: ChainState, A: Array, e: Array, K1_e: Array, s: Array) -> None:
        """Every :data:`DIAG_EVERY` steps: ``cond(Q_hat)`` from ``A = Q_hat^T Q_hat``, ``V``, the estimate norms."""
        if self._steps % DIAG_EVERY == 1:
            ev = np.linalg.eigvalsh(A)
            self._cond = float(np.sqrt(ev[-1] / max(ev[0], 1e-300)))
            zero = np.zeros(6)
            at = self.Yd.at
            Hs = (at(chain.R_rel, chain.R, chain.p, zero, zero, s) - at(chain.R_rel, chain.R, chain.p, zero, zero, zero)) @ self.dynamic.theta  # fmt: skip
            self._V = float(0.5 * s @ Hs + 0.5 * e @ K1_e)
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
    """The paper's hybrid (eye-in-hand + fixed camera) adaptive tracking controller.

    ``camera``: the eye-in-hand camera's frame noise, for the identification (``config.identify``); the law classes
    default to the stock ones (the compiled step); pass subclasses to try another law (the readable step)."""

    kind = "hybrid"

    def __init__(
        self,
        estimates: Estimates,
        config: ControllerConfig | None = None,
        params: UR5Params = UR5,
        camera: CameraSpec | None = None,
        *,
        kinematic: type[KinematicLaw] = KinematicLaw,
        mapping: type[MappingLaw] = MappingLaw,
        dynamic: type[DynamicLaw] = DynamicLaw,
    ) -> None:
        cfg = config or ControllerConfig()
        super().__init__(estimates, cfg, params, dynamic, camera)
        sk, sm = _spread(estimates, "theta_k"), _spread(estimates, "theta_m")
        self._kinematic = kinematic(estimates.theta_k, cfg.kinematic, sk)
        self._mapping = mapping(estimates.theta_m, cfg.mapping, sm)
        if cfg.identify:
            laws = (self._kinematic, self._mapping)
            spread = np.concatenate(
                [law.param.scale if sp is None else sp for law, sp in zip(laws, (sk, sm), strict=True)]
            )
            self.identifier = FrameIdentifier(
                (self._kinematic.param, self._mapping.param),
                estimates.covariance_km,
                spread,
                self._frame_regressor,
                fruit_rate_error=cfg.fruit_rate_error,
            )
        self._choose_step((self._kinematic, self._mapping, self._dynamic), (KinematicLaw, MappingLaw, DynamicLaw))

    @property
    def kinematic(self) -> KinematicLaw:
        """The kinematic law (eq18); fixed when the controller is built."""
        return self._kinematic

    @property
    def mapping(self) -> MappingLaw:
        """The camera-to-camera mapping law (eq19); fixed when the controller is built."""
        return self._mapping

    @property
    def theta_k(self) -> AdaptiveParameter:
        return self._kinematic.param

    @property
    def theta_m(self) -> AdaptiveParameter:
        return self._mapping.param

    def _frame_regressor(self, q: Array, y: Array, y_f: Array, dq: Array, dy_f: Array) -> Array:
        """``[Y(q, y, y_f, dq) W(q, y, y_f, dy_f)]`` (9x198): a frame pair's image motion is this times
        ``(theta_k, theta_m)`` (:mod:`harvestvs.servo.identification`)."""
        a, c = _arm(self.fk.state(q)), np.ascontiguousarray
        return identify_kernels.frame_regressor_hybrid(a.R, a.t, a.Jv, a.Jw, c(y), c(y_f), c(dq), c(dy_f))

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
    """Eye-in-hand-only adaptive controller (the paper's comparison), same gains and safeguards. It does not identify
    (its frames carry the fruit's own motion, which its model cannot tell from the camera's: with the identification
    it was at 3.81 | 1.60 px against 2.50 | 1.72, docs/DECISIONS.md), whatever ``config.identify`` says."""

    kind = "reference"
    _kind_id = kernels.REFERENCE
    _no_mapping = np.ones((6, 81))

    def __init__(
        self,
        estimates: Estimates,
        config: ControllerConfig | None = None,
        params: UR5Params = UR5,
        camera: CameraSpec | None = None,
        *,
        eye_in_hand: type[EyeInHandLaw] = EyeInHandLaw,
        dynamic: type[DynamicLaw] = DynamicLaw,
    ) -> None:
        cfg = config or ControllerConfig()
        super().__init__(estimates, cfg, params, dynamic, camera)
        self._eye_in_hand = eye_in_hand(estimates.theta_e, cfg.kinematic, _spread(estimates, "theta_e"))
        self._choose_step((self._eye_in_hand, self._dynamic), (EyeInHandLaw, DynamicLaw))

    @property
    def eye_in_hand(self) -> EyeInHandLaw:
        """The eye-in-hand law (spec 6); fixed when the controller is built."""
        return self._eye_in_hand

    @property
    def theta_e(self) -> AdaptiveParameter:
        return self._eye_in_hand.param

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


def make_controller(
    kind: Literal["hybrid", "reference"],
    estimates: Estimates,
    config: ControllerConfig | None = None,
    camera: CameraSpec | None = None,
    params: UR5Params = UR5,
    laws: Mapping[str, type] | None = None,
) -> HybridController | ReferenceController:
    """Controller by name, with a clear error for unknown names. ``camera``: the frames' noise, for the
    identification (:func:`harvestvs.estimation.factory.build_servo` passes it; without it the identification assumes
    noiseless frames and learns their noise from the innovations). ``laws``: law classes by the constructor's name
    for them (``{"kinematic": MyLaw}``), to try another law (``examples/custom_law.py``)."""
    laws = dict(laws or {})
    allowed = ("kinematic", "mapping", "dynamic") if kind == "hybrid" else ("eye_in_hand", "dynamic")
    unknown = sorted(set(laws) - set(allowed))
    if kind in ("hybrid", "reference") and unknown:
        raise ValueError(f"the {kind} controller has no law {unknown[0]!r}; its laws: {', '.join(allowed)}")
    if kind == "hybrid":
        return HybridController(estimates, config, params, camera, **laws)
    if kind == "reference":
        return ReferenceController(estimates, config, params, camera, **laws)
    raise ValueError(f"unknown controller {kind!r}; choose 'hybrid' or 'reference'")
