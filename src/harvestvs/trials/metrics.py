"""Run metrics from logged time series (what ``metrics.json`` holds).

Per sample and feature j: pixel error ``e_j = ||(u_j - u_d,j, v_j - v_d,j)||`` [px] and depth
error ``d_j - d_d,j`` [mm], of the *true* image: the noise-free projection of the physics state,
also where a feature has left the image (the projection is defined wherever the point is in front
of the camera), so a run that loses the apple reports its real error, not the error of the
samples that happened to stay visible.

- ``steady_rms_px`` / ``steady_max_px`` / ``steady_rms_depth_mm``: RMS / max over features and samples with
  ``t >= steady_from``, over every sample whose projection is defined; ``steady_undefined_samples``
  counts the others (a feature behind the camera), and any such sample makes the run unstable;
- ``convergence_time_s``: first time after which the 1 s moving RMS pixel error stays below 5 px (NaN if never;
  ``converged`` says which);
- ``final_error_px`` / ``final_error_mm``: RMS errors over the 0.2 s before the end of the approach;
- ``peak_torque_nm`` (6), ``rms_torque_nm`` (6), ``saturation_fraction``, ``max_cond_Q``;
- ``features_lost_fraction``: share of samples at which the controller had no valid features (it held);
  ``longest_loss_s``: the longest such stretch [s]; ``out_of_image_fraction``: share of samples at which a
  true feature was outside the image;
- ``stable``: joint state and torques finite throughout, no feature lost for more than ``max_loss_s`` (0.5 s),
  every steady sample defined, steady RMS below 50 px and estimates inside their boxes.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from harvestvs.transforms import Array

MAX_LOSS_S = 0.5
"""A feature loss longer than this [s] makes a run unstable."""
UNSTABLE_PX = 50.0
"""A steady RMS image error above this [px] makes a run unstable."""


def feature_errors(y: Array, y_d: Array) -> tuple[Array, Array]:
    """(T, 3) pixel errors [px] and (T, 3) depth errors [mm] from (T, 9) images."""
    d = y - y_d
    px = np.hypot(d[:, 0::3], d[:, 1::3])
    return px, d[:, 2::3]


def moving_rms(t: Array, e2: Array, window: float) -> Array:
    """Trailing moving RMS of per-sample mean squared error ``e2`` over ``window`` [s] (undefined samples count as huge)."""
    c = np.r_[0.0, np.cumsum(np.nan_to_num(e2, nan=1e6))]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(1, round(window / dt))
    idx = np.arange(len(t))
    lo = np.maximum(0, idx + 1 - n)
    return np.sqrt((c[idx + 1] - c[lo]) / (idx + 1 - lo))


def longest_run(flags: Array) -> int:
    """Length of the longest run of True in a boolean sequence."""
    f = np.r_[False, np.asarray(flags, bool), False].astype(np.int8)
    edges = np.flatnonzero(np.diff(f))
    return int(np.max(edges[1::2] - edges[0::2])) if edges.size else 0


def _rms(x: Array) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _max(x: Array) -> float:
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else float("nan")


def compute_metrics(
    t: Array,
    y: Array,
    y_d: Array,
    tau: Array,
    saturated: Array,
    cond_Q: Array,
    features_ok: Array,
    estimates_bounded: bool,
    steady_from: float = 5.0,
    approach_end: float | None = None,
    converge_px: float = 5.0,
    in_image: Array | None = None,
    q: Array | None = None,
) -> dict[str, Any]:
    """Metrics of one run (see the module docstring).

    ``t`` (T,) [s]; ``y``, ``y_d`` (T, 9) true and desired images (NaN where a feature is behind the
    camera); ``tau`` (T, 6); ``saturated``, ``features_ok``, ``in_image`` (T,) flags; ``cond_Q`` (T,);
    ``q`` (T, 6) joint angles (checked finite). Undefined quantities are NaN, never a number that hides them.
    """
    t = np.asarray(t, float)
    if t.ndim != 1 or len(t) == 0:
        raise ValueError("metrics need at least one logged sample")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        px, dmm = feature_errors(np.asarray(y, float), np.asarray(y_d, float))
    defined = np.all(np.isfinite(px), axis=1) & np.all(np.isfinite(dmm), axis=1)
    e2 = np.where(defined, np.mean(px**2, axis=1), np.nan)
    steady = t >= steady_from
    finite = bool(np.all(np.isfinite(tau)) and (q is None or np.all(np.isfinite(q))))
    mov = moving_rms(t, e2, 1.0)
    below = mov < converge_px
    conv = float("nan")
    if below.any() and below[-1]:
        last_bad = np.nonzero(~below)[0]
        conv = float(t[last_bad[-1] + 1]) if last_bad.size else float(t[0])
    t_end = float(approach_end) if approach_end is not None else float(t[-1])
    fin = (t >= t_end - 0.2) & (t <= t_end)
    if not fin.any():
        fin = t >= t[-1] - 0.2
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    lost = ~np.asarray(features_ok, bool)
    longest_s = longest_run(lost) * dt
    undefined = int(np.count_nonzero(steady & ~defined))
    steady_rms = _rms(px[steady & defined]) if steady.any() else float("nan")
    stable = bool(
        finite
        and longest_s <= MAX_LOSS_S
        and undefined == 0
        and np.isfinite(steady_rms)
        and steady_rms < UNSTABLE_PX
        and estimates_bounded
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN torque columns of a diverged run
        peak = np.nanmax(np.abs(tau), axis=0)
        rms_tau = np.sqrt(np.nanmean(tau**2, axis=0))
    return {
        "steady_rms_px": steady_rms,
        "steady_max_px": _max(px[steady & defined]),
        "steady_rms_depth_mm": _rms(dmm[steady & defined]),
        "steady_undefined_samples": undefined,
        "convergence_time_s": conv,
        "converged": bool(np.isfinite(conv)),
        "final_error_px": _rms(px[fin & defined]),
        "final_error_mm": _rms(dmm[fin & defined]),
        "peak_torque_nm": [float(v) for v in peak],
        "rms_torque_nm": [float(v) for v in rms_tau],
        "saturation_fraction": float(np.mean(saturated)),
        "max_cond_Q": _max(np.asarray(cond_Q, float)),
        "features_lost_fraction": float(np.mean(lost)),
        "longest_loss_s": float(longest_s),
        "out_of_image_fraction": float(np.mean(~np.asarray(in_image, bool))) if in_image is not None else float("nan"),
        "stable": stable,
    }
