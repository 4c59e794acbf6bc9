"""What one run produces, as objects a user can plot and tabulate: :data:`METRICS` (one definition of every
metric of ``metrics.json``, its unit and its meaning), :class:`RunResult` and :func:`load_run`.

    >>> import harvestvs
    >>> r = harvestvs.load_run("runs/circle")        # a directory written by `harvestvs run`
    >>> r.metrics["steady_rms_px"], r.metric_table()[:2]
    >>> fig = r.plot()                                 # overview figure (or r.plot("figs/") for the PNGs)
    >>> df = r.to_pandas()                             # one row per logged sample, one column per channel
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from harvestvs.transforms import Array

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from harvestvs.trials.closed_loop import RunConfig


@dataclass(frozen=True)
class Metric:
    """One entry of ``metrics.json``: its unit and what it means (``per_joint``: a list of 6 values)."""

    unit: str
    meaning: str
    per_joint: bool = False


METRICS: dict[str, Metric] = {
    "steady_rms_px": Metric("px", "RMS pixel error of the true image over features and samples with t >= steady_from"),
    "steady_max_px": Metric("px", "largest pixel error of a feature with t >= steady_from"),
    "steady_rms_depth_mm": Metric("mm", "RMS depth error with t >= steady_from"),
    "steady_undefined_samples": Metric("samples", "steady samples where a feature was behind a camera"),
    "convergence_time_s": Metric("s", "first time after which the 1 s moving RMS stays below converge_px"),
    "converged": Metric("bool", "whether the run converged (convergence_time_s is finite)"),
    "final_error_px": Metric("px", "RMS pixel error over the 0.2 s before the end of the approach"),
    "final_error_mm": Metric("mm", "RMS depth error over the 0.2 s before the end of the approach"),
    "peak_torque_nm": Metric("N m", "largest |torque| per joint", per_joint=True),
    "rms_torque_nm": Metric("N m", "RMS torque per joint", per_joint=True),
    "saturation_fraction": Metric("1", "share of control steps with a saturated torque"),
    "max_cond_Q": Metric("1", "largest logged condition number of Q_hat"),
    "features_lost_fraction": Metric("1", "share of samples at which the controller held (no valid features)"),
    "longest_loss_s": Metric("s", "longest stretch without valid features"),
    "out_of_image_fraction": Metric("1", "share of samples with a true feature outside an image"),
    "stable": Metric("bool", "finite, no loss > 0.5 s, steady RMS < 50 px, estimates inside their boxes"),
    "apple_detached": Metric("bool", "whether the target apple's stem broke"),
    "identification_frames": Metric("frames", "frame pairs that updated the Kalman identification (0 when it is off)"),
    "identification_rejected": Metric("frames", "frame pairs its chi^2 gate (or a non-positive S) rejected"),
    "identification_nis_mean": Metric(
        "1", "mean normalized innovation squared of its frame pairs (9 when consistent; NaN: none tested or off)"
    ),
    "sim_time_s": Metric("s", "simulated time reached (less than the duration if the physics diverged)"),
    "wall_time_s": Metric("s", "wall-clock time of the run"),
}
"""Every metric a run writes, in ``metrics.json`` order; ``tests/test_metrics.py`` checks the runs write exactly these."""

SCALAR_METRICS: tuple[str, ...] = tuple(k for k, m in METRICS.items() if not m.per_joint)
"""The columns a sweep's ``results.csv`` carries."""

HEADLINE_METRICS: tuple[str, ...] = (
    "steady_rms_px", "steady_rms_depth_mm", "convergence_time_s", "saturation_fraction", "stable", "wall_time_s",
)  # fmt: skip
"""What ``harvestvs run`` prints."""


SUMMARY: tuple[tuple[str, str], ...] = (
    ("steady_rms_px", "mean"), ("steady_rms_px", "max"), ("steady_rms_depth_mm", "mean"),
    ("convergence_time_s", "mean"), ("convergence_time_s", "max"), ("converged", "runs"), ("saturation_fraction", "max"),
    ("stable", "runs"),
)  # fmt: skip
"""A reproduction's summary over seeds: ``(metric, aggregate)`` -> column ``<metric>_<aggregate>``; ``mean`` and
``max`` skip undefined values, ``runs`` counts the runs where the flag is true."""


def _finite(v: Any) -> bool:
    return v is not None and bool(np.isfinite(float(v)))


def summary_columns() -> tuple[str, ...]:
    """The aggregate columns of ``summary.md`` / ``summary.json``, in order."""
    return tuple(f"{m}_{agg}" for m, agg in SUMMARY)


def aggregate(metric: str, how: str, runs: list[dict[str, Any]]) -> float | int:
    """One summary cell: ``how`` in ``mean`` / ``max`` (skipping undefined values) / ``runs`` (count of true flags)."""
    if metric not in METRICS:
        raise KeyError(f"unknown metric {metric!r}")
    if how == "runs":
        if metric == "converged":  # runs written before the flag existed: converged <=> a finite convergence time
            return int(
                sum(bool(r["converged"]) if "converged" in r else _finite(r.get("convergence_time_s")) for r in runs)
            )
        return int(sum(bool(r.get(metric)) for r in runs))
    vals = np.asarray([np.nan if r.get(metric) is None else float(r[metric]) for r in runs], dtype=float)
    if not np.any(np.isfinite(vals)):
        return float("nan")
    if how == "mean":
        return float(np.nanmean(vals))
    if how == "max":
        return float(np.nanmax(vals))
    raise ValueError(f"unknown aggregate {how!r}")


def _channel_names(key: str, width: int) -> list[str]:
    if width == 9:
        return [f"{key}.{c}{j + 1}" for j in range(3) for c in "uvd"]
    if key == "theta_norms" and width == 3:
        return [f"{key}.{n}" for n in ("kinematic", "mapping", "dynamic")]
    if key == "target_box" and width == 8:
        return [f"{key}.{cam}.{c}" for cam in ("eih", "fixed") for c in ("x0", "y0", "x1", "y1")]
    return [f"{key}.{j + 1}" for j in range(width)]


@dataclass
class RunResult:
    """One run: its configuration, its time series (one row per logged sample; see
    ``closed_loop.LOGGED``) and its metrics (the keys of :data:`METRICS`)."""

    config: RunConfig
    series: dict[str, Array]
    metrics: dict[str, Any]

    def metric_table(self) -> list[tuple[str, Any, str, str]]:
        """``(name, value, unit, meaning)`` for every metric, in :data:`METRICS` order."""
        return [(k, self.metrics.get(k), m.unit, m.meaning) for k, m in METRICS.items() if k in self.metrics]

    def columns(self) -> dict[str, Array]:
        """The series flattened to named 1-D columns (``y.u1``, ``tau.3``, ``theta_norms.mapping`` ...)."""
        out: dict[str, Array] = {}
        for key, a in self.series.items():
            a = np.asarray(a)
            if a.ndim == 1:
                out[key] = a
            else:
                flat = a.reshape(len(a), -1)
                for name, col in zip(_channel_names(key, flat.shape[1]), flat.T, strict=True):
                    out[name] = col
        return out

    def to_pandas(self) -> Any:
        """A ``pandas.DataFrame`` indexed by time ``t`` [s] (``pip install pandas``)."""
        try:
            import pandas as pd
        except ImportError as err:  # pragma: no cover - depends on the environment
            raise ImportError("RunResult.to_pandas needs pandas: pip install 'harvestvs[tables]'") from err
        cols = self.columns()
        return pd.DataFrame(cols).set_index("t")

    def to_polars(self) -> Any:
        """A ``polars.DataFrame`` with a ``t`` column (``pip install polars``)."""
        try:
            import polars as pl
        except ImportError as err:
            raise ImportError("RunResult.to_polars needs polars: pip install polars") from err
        return pl.DataFrame(self.columns())

    def plot(self, out: str | Path | None = None, label: str = "") -> Figure | list[Path]:
        """An overview figure (image trajectories, feature-1 error, torques) to show or save; with ``out``,
        the run's figures as PNGs in that folder (as ``harvestvs run`` writes them) and their paths."""
        from harvestvs.trials import plots

        label = label or f"{self.config.controller}, {self.config.motion.kind}"
        if out is not None:
            return plots.run_figures(self.series, Path(out), label)
        return plots.overview(self.series, label)
