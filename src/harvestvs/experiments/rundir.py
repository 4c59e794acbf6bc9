"""Run directories: the resolved config first, then the time series and the metrics, each written atomically.

DIR/config.json       resolved RunConfig + seed, package version, git revision (written before the run)
DIR/trajectory.npz    the logged time series (``t``, ``y``, ``y_d``, ``tau``, ...)
DIR/metrics.json      the run's metrics (written last: its presence means the run completed)
"""

from __future__ import annotations

import dataclasses
import io
import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

import harvestvs
from harvestvs.experiments.closed_loop import RunConfig, RunResult
from harvestvs.io import atomic_write_bytes


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None if np.isnan(x) else (1e308 if x > 0 else -1e308)
    return x


def git_revision() -> str | None:
    """The source checkout's revision, if the package runs from one."""
    try:
        root = Path(harvestvs.__file__).resolve().parents[2]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or None if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def write_json(path: Path, payload: Any) -> None:
    atomic_write_bytes(path, (json.dumps(_jsonable(payload), indent=2, allow_nan=False) + "\n").encode())


def write_config(out: Path, cfg: RunConfig, extra: dict[str, Any] | None = None) -> None:
    meta = {"harvestvs_version": harvestvs.__version__, "git_revision": git_revision(), "seed": cfg.seed}
    write_json(Path(out) / "config.json", {"meta": meta | (extra or {}), "run": cfg})


def write_result(out: Path, result: RunResult) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **result.series)  # type: ignore[arg-type]
    atomic_write_bytes(Path(out) / "trajectory.npz", buf.getvalue())
    write_json(Path(out) / "metrics.json", result.metrics)


def load_series(run_dir: Path) -> dict[str, np.ndarray]:
    path = Path(run_dir) / "trajectory.npz"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: is {run_dir} a finished run directory?")
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
