r"""Kalman identification of the image laws' parameters from the image motion between frames (the default).

The image laws' parameters enter the image motion linearly (spec 3, Properties 1 and 2): between two frames
captured at ``t_0`` and ``t_1`` the features move by

    z = y_1 - y_0 = int (Q q_dot + J y_f_dot) dt ~ Y(q_m, y_m, y_f,m, dq) theta_k + W(q_m, y_m, y_f,m, dy_f) theta_m

with ``q_m, y_m, y_f,m`` the midpoints and ``dq = q_1 - q_0``, ``dy_f = y_f,1 - y_f,0`` the changes (``Y`` and ``W``
are linear in their last argument; the midpoint rule errs by O(frame interval^3)). So each frame is a linear
measurement ``z = Phi theta + noise`` of the constant ``theta`` (``theta_k`` and ``theta_m`` for the hybrid,
``theta_e`` and ``Y_eih`` for the eye-in-hand-only reference), and a Kalman filter on ``theta`` identifies it:

    S = Phi P Phi^T + R,    K = P Phi^T S^-1,    theta <- box(theta + K (z - Phi theta)),    P <- P - K S K^T + Q_theta

- the prior ``N(theta(0), P_0)``: the second moment of ``theta`` over draws of where the truth may lie under the
  declared calibration uncertainty (:class:`~harvestvs.servo.estimates.Estimates`' ``covariance``, from the same
  draws as the adaptation boxes), plus :data:`PRIOR_FLOOR` times the squared spread on the diagonal. The draws span the ~24 physical parameters' directions, so a frame moves the 117 products together, as
  the physics does;
- ``R``: twice the features' noise variance (a difference of two frames: ``pixel_sigma`` [px], stereo depth
  ``depth_coeff z^2`` [mm, z in m], from the :class:`~harvestvs.camera.CameraSpec`) plus the squares of
  :data:`FLOOR_PX` / :data:`FLOOR_MM` for what the model leaves out (the midpoint
  rule, the fruit filter's error in ``dy_f``);
- with ``fruit_rate_error`` ``rho`` (``gains.fruit_rate_error``), ``R`` also holds ``(rho W(dy_f) theta_m)^2``: the
  fixed camera's estimate of the fruit's motion lags and jitters with the fruit's speed, so a gust's frames weigh less;
- ``R`` is scaled by ``r >= 1``, learnt from the normalized innovations squared ``NIS = nu^T S^-1 nu`` (chi^2, 9
  dof when the model is right) over :data:`NOISE_ADAPT_FRAMES` frames, and a frame whose NIS exceeds the 99.9 %
  chi^2 quantile is rejected.

It runs on each frame the estimator hands the hybrid controller (``Observation.measurement``), beside the paper's
gradient laws (eq18-19), which step on the same frames (``gains.identify``; the eye-in-hand-only reference does not
identify: its frames carry the fruit's own motion, which its model cannot tell from the camera's). Not a Lyapunov law: the box projection keeps the estimates where the
gradient laws' analysis holds. docs/DECISIONS.md, "Identifying the cameras from the image motion".
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np

from harvestvs.servo import _identify_kernels as kernels
from harvestvs.servo.adaptation import AdaptiveParameter
from harvestvs.transforms import Array

CHI2_9DOF_999 = 27.877
"""The 99.9 % quantile of chi^2 with 9 degrees of freedom (one frame's three (u, v, d) points)."""
NIS_CAP = 100.0
"""One frame's normalized innovation squared counts at most this much in the noise adaptation (an outlier does not
blow ``R`` up)."""


PRIOR_FLOOR = 1e-4
"""Diagonal added to the prior, as a fraction of each entry's squared spread: lets the estimate leave the span of the
draws (the linearized physical directions)."""
FLOOR_PX = 0.1
"""Model error of a frame's image motion on the pixel rows [px] (midpoint rule, the fruit filter's error)."""
FLOOR_MM = 0.1
"""Model error of a frame's image motion on the depth rows [mm]."""
NOISE_ADAPT_FRAMES = 30.0
"""Frames over which ``R`` is scaled to what the innovations show: ``log r += (min(NIS, NIS_CAP) / 9 - 1) / 30`` per
tested frame, ``r >= 1`` (never below the declared noise). What the noise model leaves out (the fruit filter's error
in ``dy_f`` through ``J``, a slow camera's larger midpoint error) then widens ``R`` instead of throwing the estimate:
with the RealSense preset the mean NIS was 16 at 30 Hz and 30-78 at 15 Hz with ``R`` as declared."""
MIN_PAIR_S = 0.03
"""Pair each frame with the newest earlier frame at least this long before it [s]: a 60 Hz camera's frames two apart
(through the RealSense preset 2.05 | 1.91 px against 2.24 | 1.98 with consecutive pairs), a 30 or 15 Hz camera's
consecutive ones."""


Regressor = Callable[[Array, Array, Array, Array, Array], Array]
"""``(q_m, y_m, y_f_m, dq, dy_f) -> Phi`` (9 x n): a frame pair's regressor at the midpoint."""


class FrameIdentifier:
    """Kalman filter on the concatenated estimates of ``params`` (views: it updates them in place).

    ``prior_cov`` (n x n) and ``spread`` (n,) are the calibration uncertainty's second moment and per-entry
    spread (``prior_cov`` None: the diagonal ``spread^2`` alone); ``regressor`` builds a frame pair's ``Phi``.
    """

    def __init__(
        self,
        params: tuple[AdaptiveParameter, ...],
        prior_cov: Array | None,
        spread: Array,
        regressor: Regressor,
        *,
        gate: float = CHI2_9DOF_999,
        noise_adapt: float = NOISE_ADAPT_FRAMES,
        min_pair_s: float = MIN_PAIR_S,
        fruit_rate_error: float = 0.0,
    ) -> None:
        self.params = params
        self.sizes = [p.theta.size for p in params]
        n = sum(self.sizes)
        spread = np.asarray(spread, float)
        if spread.shape != (n,) or not np.all(np.isfinite(spread)):
            raise ValueError(f"the identification needs a finite spread of {n} entries, got shape {spread.shape}")
        base = np.diag(spread**2) if prior_cov is None else np.asarray(prior_cov, float)
        if base.shape != (n, n) or not np.all(np.isfinite(base)):
            raise ValueError(f"the identification's prior covariance must be finite and {n}x{n}, got {base.shape}")
        self.gate, self.noise_adapt, self.min_pair_s = gate, noise_adapt, min_pair_s
        """The chi^2 gate on a frame pair's NIS, the frames of the noise adaptation (0: ``R`` as declared) and the
        shortest pairing interval [s] (module constants by default)."""
        self.regressor = regressor
        if not (math.isfinite(fruit_rate_error) and fruit_rate_error >= 0):
            raise ValueError(f"fruit_rate_error must be finite and >= 0, got {fruit_rate_error}")
        self.fruit_rate_error = float(fruit_rate_error)
        """``rho``: the relative error of the fixed camera's fruit motion ``dy_f`` between two frames (its filter's lag
        and noise); the part of a pair's image motion it explains, ``W(dy_f) theta_m`` (the second parameter's
        columns), adds ``(rho W theta_m)^2`` to ``R``, so frames of a fast-moving fruit weigh less."""
        self.P = base + np.diag(PRIOR_FLOOR * spread**2)
        self._P0 = self.P.copy()
        self._recent: deque[tuple[float, Array, Array, Array]] = deque(maxlen=16)
        self.frames = 0
        """Frame pairs that updated the estimate."""
        self.rejected = 0
        """Frame pairs the gate rejected."""
        self.noise_scale = 1.0
        """``r``: the factor on ``R`` learnt from the innovations (:data:`NOISE_ADAPT_FRAMES`)."""
        self.nis_sum = 0.0
        """Sum of the normalized innovations squared of the frame pairs tested (9 dof each when consistent)."""
        self.tested = 0
        """Frame pairs whose innovation was tested against the gate."""

    def reset(self) -> None:
        """Forget the earlier frames (after a loss the next frame starts a new pair); the estimate and P stay."""
        self._recent.clear()

    def restart(self) -> None:
        """Back to the prior: ``P`` as built, no frames, the noise factor 1 (the estimates are the laws' to restore)."""
        self._recent.clear()
        self.P = self._P0.copy()
        self.noise_scale = 1.0

    def noise(self, y: Array, pixel_sigma: float, depth_coeff: float) -> Array:
        """``R`` (9,), the variance of a frame pair's image motion: ``2 sigma^2 + floor^2`` per coordinate."""
        var = np.empty(9)
        var[0::3] = var[1::3] = 2 * pixel_sigma**2 + FLOOR_PX**2
        var[2::3] = 2 * (depth_coeff * (np.asarray(y, float)[2::3] * 1e-3) ** 2) ** 2 + FLOOR_MM**2
        return var

    def update(
        self,
        t: float,
        q: Array,
        y: Array,
        y_f: Array,
        max_gap: float,
        adapt: bool = True,
        pixel_sigma: float = 0.0,
        depth_coeff: float = 0.0,
    ) -> bool:
        """One valid frame captured at ``t`` [s] with joints ``q`` [rad], features ``y`` and the fixed camera's
        ``y_f`` (9,) (zeros without one): with the previous frame, within ``max_gap`` [s] and with ``adapt``, update
        ``theta`` and ``P``. Returns whether the estimate changed."""
        prev = next((f for f in reversed(self._recent) if t - f[0] >= self.min_pair_s), None)
        self._recent.append((t, q.copy(), y.copy(), y_f.copy()))
        if prev is None or not adapt or not 0 < t - prev[0] <= max_gap:
            return False
        _, q0, y0, yf0 = prev
        Phi = self.regressor(0.5 * (q + q0), 0.5 * (y + y0), 0.5 * (y_f + yf0), q - q0, y_f - yf0)
        theta = np.concatenate([p.theta for p in self.params])
        nu = (y - y0) - Phi @ theta
        PH = self.P @ Phi.T
        var = self.noise_scale * self.noise(0.5 * (y + y0), pixel_sigma, depth_coeff)
        if self.fruit_rate_error > 0 and len(self.sizes) == 2:  # the fruit's part, through the fixed camera's rate
            n_k = self.sizes[0]
            var = var + (self.fruit_rate_error * (Phi[:, n_k:] @ theta[n_k:])) ** 2
        G, w, nis, ok = kernels.innovation_factor(np.ascontiguousarray(Phi), np.ascontiguousarray(PH), var, nu)
        if not ok:
            self.rejected += 1
            return False
        self.nis_sum += nis
        self.tested += 1
        if self.noise_adapt > 0 and math.isfinite(nis):
            self.noise_scale = max(1.0, self.noise_scale * math.exp((min(nis, NIS_CAP) / 9.0 - 1.0) / self.noise_adapt))
        if not math.isfinite(nis) or nis > self.gate:
            self.rejected += 1
            return False
        theta += G.T @ w  # + P Phi^T S^-1 nu
        self.P -= G.T @ G  # - P Phi^T S^-1 Phi P
        self.frames += 1
        if self.frames % 64 == 0:  # keep P symmetric against rounding
            self.P += self.P.T
            self.P *= 0.5
        i = 0
        for p, n in zip(self.params, self.sizes, strict=True):
            np.clip(theta[i : i + n], p.lo, p.hi, out=p.theta)
            i += n
        return True

    @property
    def nis_mean(self) -> float:
        """Mean normalized innovation squared per frame pair (9 when ``R`` and ``P`` are right; NaN before one)."""
        return self.nis_sum / self.tested if self.tested else float("nan")
