"""Between the camera and the controller: frames in, an :class:`Observation` at the control rate out.

Spec section 8:

- fixed camera: :class:`~harvestvs.estimation.fruit_filter.FruitFilter`, updated at each frame's capture
  time and predicted to *now* (latency compensated): ``y_f``, ``y_f_dot``;
- eye-in-hand camera, inter-frame prediction from the controller's own estimates (no ground truth):

      y_hat(t) = y(t_c) + int_{t_c}^{t} y_dot_hat dtau,   y_dot_hat = Q_hat q_dot + J_hat y_f_dot_hat

  where ``y_dot_hat`` is what the controller reported at the previous step (``Diagnostics.dy_hat``) and
  ``t_c`` the capture time of the last frame, so a late frame is carried forward to now through the
  history of the arm's motion. At each frame ``y_hat`` is reset to that carried-forward measurement;
- a camera without a valid frame for ``coast_s`` is lost: the observation is invalid and the
  controller holds;
- each eye-in-hand frame is also handed to the controller as it was measured (``Observation.measurement``:
  the features, the joint state at the capture time from the history, the fruit filter's estimate then),
  for the image laws, and for ``settle_s`` after the observation becomes valid (start, re-acquisition)
  it is marked not ``settled``: the fruit filter's velocity is still converging and the controller does
  not adapt on it.

The reference controller uses the same estimator (its predicted rate has no fruit term). No MuJoCo here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from harvestvs.camera import features_valid
from harvestvs.estimation import _kernels as kernels
from harvestvs.estimation.completion import MarkerCompletion
from harvestvs.estimation.frames import Frame
from harvestvs.estimation.fruit_filter import FruitFilter, ImmFruitFilter
from harvestvs.servo.controller import Measurement, Observation
from harvestvs.transforms import Array
from harvestvs.validation import FieldError, bounded, check_fields

HISTORY_S = 0.5
"""History of predicted image rates and joint states kept for latency compensation [s] (longer than any latency)."""
SWING_AMPLITUDE_M = 0.05
"""The swing whose jerk scales the harmonic models' process noise [m] (``EstimatorConfig.swing_bank_noise``)."""
SWING_BANK_HZ = tuple(round(0.25 * 2 ** (k / 4), 3) for k in range(13))
"""Harmonic models from 0.25 to 2 Hz a quarter octave apart (``EstimatorConfig.swing_bank_hz``): a fruit driven or
swinging between a slow breeze and an apple's own pendulum frequency on its stem (1.6-2.2 Hz)."""


@dataclass(frozen=True)
class EstimatorConfig:
    """How frames become observations (see the module docstring)."""

    fruit_model: Literal["cv", "imm"] = "imm"
    """Fruit filter: ``imm`` a calm constant-velocity model (``fruit_accel``), harmonic ones (``swing_bank_hz``) and a
    swinging constant-acceleration one (``swing_accel``, ``swing_hz``) mixed by how well each predicts, with one mode for the whole fruit
    (:class:`ImmFruitFilter`): follows a swing at 1 Hz and keeps the stereo depth noise out of a calm fruit's rate;
    ``cv`` the calm model alone (docs/DECISIONS.md, "One fruit filter for fast swings and stereo noise")."""
    fruit_accel: float = bounded(0.1, gt=0, le=100)
    """Typical acceleration of the fruit [m/s^2] (process noise of the fruit filter; a 5 cm swing at 1 Hz
    peaks at 2 m/s^2)."""
    swing_accel: float = bounded(3.0, gt=0, le=100)
    """Typical acceleration of a swinging fruit [m/s^2] (the second model of ``fruit_model = "imm"``)."""
    swing_hz: float = bounded(2.0, ge=0, le=20)
    """Typical frequency of that swing [Hz]: the swinging model is a constant-acceleration one with a typical jerk
    ``2 pi swing_hz swing_accel`` [m/s^3] (default 38 m/s^3). 2 Hz is an apple's own pendulum frequency on a 5-10 cm
    stem, ``sqrt(g / L) / 2 pi`` = 1.6-2.2 Hz, which it rings at when its stem is shaken, whatever moves the stem;
    1 Hz lost 1 of 70 seeds of a 1 Hz circle, 0.7 Hz was worse (docs/DECISIONS.md). 0: a constant-velocity
    swinging model with a typical acceleration ``swing_accel`` (the default until 2026-12-15)."""
    swing_bank_hz: tuple[float, ...] = bounded(SWING_BANK_HZ, gt=0, le=20, integer=False)
    """Harmonic models added to ``imm``, one per frequency [Hz]: a fruit swinging or driven round a circle about
    a centre, ``p = c + a cos(2 pi f t) + b sin(2 pi f t)`` (:func:`~harvestvs.estimation._kernels.harmonic_fq`),
    each with a typical jerk ``swing_bank_noise (2 pi f)^3 0.05 m``. A model that knows the swing predicts the
    acceleration from the position, so the fixed camera's stereo depth noise stays out of ``y_f_dot`` where a
    constant-acceleration model passes it (docs/DECISIONS.md, "A fruit that swings is an oscillator"). Default
    :data:`SWING_BANK_HZ` (0.25-2 Hz); empty: the calm and swinging models alone (the default until 2026-12-15).
    ``imm`` only (``cv`` is one model), like ``swing_hz``."""
    swing_bank_noise: float = bounded(0.3, gt=0, le=100)
    """Typical jerk of each harmonic model as a fraction of a 5 cm swing's at its frequency (0.1 left the RealSense
    preset at 15 Hz at 4.8 px, 0.3 at 3.5; docs/DECISIONS.md)."""
    coast_s: float = bounded(0.2, ge=0, le=5)
    """How long a camera may go without a valid frame before the controller holds [s]."""
    settle_s: float = bounded(1.0, ge=0, le=60)
    """After the observation becomes valid (start, re-acquisition) it is not ``settled`` for this long [s]: the
    controller does not adapt its image laws while the fruit filter's velocity converges."""
    common_velocity: bool = True
    """Give the fixed camera's three points one rate, their mean per coordinate (u, v, d): the markers are on one
    rigid apple, and their stereo depth noise is independent (:mod:`~harvestvs.estimation.fruit_filter`). With
    ``imm`` it is the calm model's rate; the harmonic models' rates are shrunk toward it by how far they stand out of
    their noise, and the swinging model keeps each point's (a swinging apple turns). With the
    RealSense preset it takes the hybrid's error from 3.2 to 2.4 px (circle) and keeps every 15 Hz run (docs/measurements-2026-12.md,
    "Robustness")."""
    complete_markers: bool = False
    """Fill a marker one camera lost but the other saw, through the estimated calibration
    (:class:`~harvestvs.estimation.completion.MarkerCompletion`; only rendered frames lose single markers).
    Off by default (the tracking results are without it); a harvest turns it on."""

    @property
    def swing_order(self) -> int:
        """The swinging model's order: 2 (constant acceleration) or 1 (constant velocity, ``swing_hz = 0``)."""
        return 2 if self.swing_hz > 0 else 1

    @property
    def swing_level(self) -> float:
        """The swinging model's typical jerk [m/s^3] (order 2) or acceleration [m/s^2] (order 1)."""
        return 2 * math.pi * self.swing_hz * self.swing_accel if self.swing_hz > 0 else self.swing_accel

    def __post_init__(self) -> None:
        if self.fruit_model not in ("cv", "imm"):
            raise FieldError("EstimatorConfig", "fruit_model", f"must be cv or imm, got {self.fruit_model!r}")
        check_fields(self)

    @property
    def bank_levels(self) -> tuple[float, ...]:
        """Typical jerk of each harmonic model [m/s^3] (``swing_bank_noise (2 pi f)^3 0.05 m``)."""
        return tuple(self.swing_bank_noise * (2 * math.pi * f) ** 3 * SWING_AMPLITUDE_M for f in self.swing_bank_hz)


class Estimator(Protocol):
    def update(self, t: float, q: Array, dq: Array, frame: Frame | None, dy_hat: Array | None) -> Observation:
        """The observation at control time ``t`` [s] from the joint state, the frame arriving now (if any)
        and the controller's predicted image rate of the previous step (if any)."""
        ...


_NAN9 = np.full(9, np.nan)
_ZERO9 = np.zeros(9)
_NAN9.setflags(write=False)
_ZERO9.setflags(write=False)


class _Settling:
    """When an observation stream became valid, and whether ``settle_s`` [s] has passed since."""

    def __init__(self, settle_s: float) -> None:
        self.settle_s = settle_s
        self._since: float | None = None

    def __call__(self, t: float, valid: bool) -> bool:
        if not valid:
            self._since = None
            return False
        if self._since is None:
            self._since = t
        return t - self._since >= self.settle_s


class _History:
    """A ring of ``(t, I, q, dq)`` at the control rate: the integral ``I = int y_dot_hat`` of the predicted image
    rate and the joint state, looked up at a frame's capture time (latency compensation)."""

    def __init__(self, n: int) -> None:
        self.t = np.full(n, -np.inf)
        self.I = np.zeros((n, 9))
        self.q = np.zeros((n, 6))
        self.dq = np.zeros((n, 6))
        self._k = 0

    def advance(self, t: float, q: Array, dq: Array, rate: Array, dt: float, integral: Array, y_hat: Array) -> Array:
        """Log step ``t``: ``integral += dt rate`` (in place; ``rate`` empty: no change), then ``(t, integral, q,
        dq)``; returns ``y_hat + dt rate`` (a new array)."""
        slot = self._k % len(self.t)
        self._k += 1
        return kernels.advance(t, q, dq, rate, dt, integral, y_hat, self.t, self.I, self.q, self.dq, slot)

    def nearest(self, t: float) -> int:
        """The row logged nearest to ``t`` (the oldest kept if ``t`` is older)."""
        return int(kernels.nearest(self.t, t))

    def joints(self, i: int) -> tuple[Array, Array]:
        """The joint state of row ``i`` (copies)."""
        return self.q[i].copy(), self.dq[i].copy()

    def joints_at(self, t: float) -> tuple[Array, Array]:
        """The joint state logged nearest to ``t``."""
        return self.joints(self.nearest(t))


_NO_RATE = np.zeros(0)


class PredictingEstimator:
    """Fruit filter + inter-frame prediction with latency compensation (see the module docstring).

    ``fruit``: the fixed camera's filter; ``dt``: control period [s]; ``needs_fixed``: whether the
    observation is invalid without the fixed camera (hybrid) or not (reference).
    """

    def __init__(
        self,
        cfg: EstimatorConfig,
        fruit: FruitFilter | ImmFruitFilter,
        dt: float,
        needs_fixed: bool = True,
        completion: MarkerCompletion | None = None,
    ) -> None:
        self.cfg = cfg
        self.completion = completion
        self.fruit = fruit
        self.dt = dt
        self.needs_fixed = needs_fixed
        self._hist = _History(max(2, int(np.ceil(HISTORY_S / dt)) + 2))
        self._settling = _Settling(cfg.settle_s)
        self._I = np.zeros(9)
        self.y_hat = np.full(9, np.nan)
        self._eih_seen = -np.inf
        self._fixed_seen = -np.inf

    def update(self, t: float, q: Array, dq: Array, frame: Frame | None, dy_hat: Array | None) -> Observation:
        # y_hat += dt dy_hat, int y_dot_hat += dt dy_hat, logged with (q, dq); a new y_hat array: observations
        # handed out are never changed later. A non-finite rate makes y_hat non-finite: the controller holds
        # until a frame.
        rate = _NO_RATE if dy_hat is None else np.asarray(dy_hat, dtype=float)
        self.y_hat = self._hist.advance(t, q, dq, rate, self.dt, self._I, self.y_hat)
        measurement = None if frame is None else self._take(t, frame)
        coast = self.cfg.coast_s  # fixed_seen is only ever set after the fruit filter took a frame
        valid = t - self._eih_seen <= coast and (not self.needs_fixed or t - self._fixed_seen <= coast)
        y_f, dy_f = self.fruit.output(t) if self.fruit.initialized else (_NAN9, _ZERO9)
        return Observation(t, q, dq, self.y_hat, y_f, dy_f, valid, True, measurement, self._settling(t, valid))

    def _take(self, t: float, frame: Frame) -> Measurement | None:
        """Fuse a frame arriving at ``t`` [s]: the fruit filter, the eye-in-hand correction; returns the measurement
        handed to the controller (None without a valid eye-in-hand frame)."""
        measurement = None
        if self.completion is not None:
            frame = self.completion.complete(frame, self._hist.joints_at(frame.t_capture)[0])
        if features_valid(frame.y_f):
            assert frame.y_f is not None
            self.fruit.update(frame.t_capture, frame.y_f)
            self._fixed_seen = t
        if features_valid(frame.y):
            assert frame.y is not None
            i_c = self._hist.nearest(frame.t_capture)  # the step logged nearest to the capture
            carried = frame.y + (self._I - self._hist.I[i_c])
            innovation = None  # measurement minus prediction of now, only while the prediction ran on
            if t - self._eih_seen <= self.cfg.coast_s and bool(np.all(np.isfinite(self.y_hat))):
                innovation = carried - self.y_hat
            self.y_hat = carried  # the prediction is reset to the frame, carried forward to now
            self._eih_seen = t
            if self.fruit.initialized:
                yf_c, dyf_c = self.fruit.output(frame.t_capture)
            else:
                yf_c, dyf_c = None, None
            measurement = Measurement(frame.t_capture, *self._hist.joints(i_c), frame.y, yf_c, dyf_c, innovation)
        return measurement
