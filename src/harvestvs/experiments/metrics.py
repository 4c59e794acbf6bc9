"""Run metrics from logged time series (what ``metrics.json`` holds).

Per sample and feature j: pixel error ``e_j = ||(u_j - u_d,j, v_j - v_d,j)||`` [px] and depth
error ``d_j - d_d,j`` [mm], of the *true* image (noise-free projection of the physics state).

- ``steady_rms_px`` / ``steady_max_px`` / ``steady_rms_depth_mm``: RMS / max over features and samples with
  ``t >= steady_from`` (5 s);
- ``convergence_time_s``: first time after which the 1 s moving RMS pixel error stays below 5 px (NaN if never);
- ``final_error_px`` / ``final_error_mm``: RMS errors over the 0.2 s before the end of the approach;
- ``peak_torque_nm`` (6), ``saturation_fraction``, ``max_cond_Q``;
- ``stable``: finite throughout, features never lost for more than 0.5 s, steady RMS below 50 px and
  estimates inside their boxes.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from harvestvs.transforms import Array


def feature_errors(y: Array, y_d: Array) -> tuple[Array, Array]:
    """(T, 3) pixel errors [px] and (T, 3) depth errors [mm] from (T, 9) images."""
    d = y - y_d
    px = np.hypot(d[:, 0::3], d[:, 1::3])
    return px, d[:, 2::3]


def moving_rms(t: Array, e2: Array, window: float) -> Array:
    """Trailing moving RMS of per-sample mean squared error ``e2`` over ``window`` [s]."""
    c = np.r_[0.0, np.cumsum(np.nan_to_num(e2, nan=1e6))]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(1, round(window / dt))
    idx = np.arange(len(t))
    lo = np.maximum(0, idx + 1 - n)
    return np.sqrt((c[idx + 1] - c[lo]) / (idx + 1 - lo))


def compute_metrics(*args: Any, **kwargs: Any) -> dict[str, Any]:
    """Metrics of one run (see the module docstring); NaN where a quantity is undefined (e.g. all features lost)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows give NaN metrics, not warnings
        return _compute_metrics(*args, **kwargs)


def _compute_metrics(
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
) -> dict[str, Any]:
    px, dmm = feature_errors(y, y_d)
    e2 = np.mean(px**2, axis=1)
    steady = t >= steady_from
    finite = bool(np.all(np.isfinite(y)) and np.all(np.isfinite(tau)))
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
    lost = ~features_ok.astype(bool)
    longest = 0
    run = 0
    for lo in lost:
        run = run + 1 if lo else 0
        longest = max(longest, run)
    steady_rms = float(np.sqrt(np.nanmean(px[steady] ** 2))) if steady.any() else float("nan")
    stable = bool(
        finite and longest * dt <= 0.5 and np.isfinite(steady_rms) and steady_rms < 50.0 and estimates_bounded
    )
    return {
        "steady_rms_px": steady_rms,
        "steady_max_px": float(np.nanmax(px[steady])) if steady.any() else float("nan"),
        "steady_rms_depth_mm": float(np.sqrt(np.nanmean(dmm[steady] ** 2))) if steady.any() else float("nan"),
        "convergence_time_s": conv,
        "final_error_px": float(np.sqrt(np.nanmean(px[fin] ** 2))),
        "final_error_mm": float(np.sqrt(np.nanmean(dmm[fin] ** 2))),
        "peak_torque_nm": [float(v) for v in np.nanmax(np.abs(tau), axis=0)],
        "rms_torque_nm": [float(v) for v in np.sqrt(np.nanmean(tau**2, axis=0))],
        "saturation_fraction": float(np.mean(saturated)),
        "max_cond_Q": float(np.nanmax(cond_Q)) if np.any(np.isfinite(cond_Q)) else float("nan"),
        "features_lost_fraction": float(np.mean(lost)),
        "stable": stable,
    }
