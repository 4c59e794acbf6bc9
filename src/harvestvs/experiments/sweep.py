"""Grid and Monte-Carlo studies over run parameters, on a local process pool or on Ray.

A sweep is a base :class:`RunConfig` plus a list of trials, each a set of dotted-key overrides
(``gains.lam``, ``seed``, ``uncertainty.intrinsics``, ``motion.frequency``, ``sensor.rate_hz`` ...):

- ``grid``: the Cartesian product of value lists;
- ``random``: ``n`` draws, each parameter uniform in ``[lo, hi]`` (integers for integer ranges), seeded.

Trial ``i`` runs in ``DIR/trials/<i>_<hash>/`` (a normal run directory). A trial whose
``metrics.json`` exists is finished and never run again, so an interrupted sweep resumes with no
lost or duplicated trials. Results aggregate into ``DIR/results.csv`` (and ``results.parquet``
when pyarrow is installed): one row per trial, the overrides then the metrics.
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from harvestvs.experiments.batch import Job, finished, run_jobs
from harvestvs.experiments.closed_loop import RunConfig
from harvestvs.experiments.config import ConfigError, apply_overrides, from_dict, to_dict
from harvestvs.io import atomic_write_bytes

METRIC_COLUMNS = (
    "steady_rms_px", "steady_max_px", "steady_rms_depth_mm", "convergence_time_s", "final_error_px",
    "final_error_mm", "saturation_fraction", "max_cond_Q", "stable", "wall_time_s",
)  # fmt: skip


@dataclass(frozen=True)
class Trial:
    index: int
    overrides: dict[str, Any]

    @property
    def name(self) -> str:
        digest = hashlib.sha1(json.dumps(self.overrides, sort_keys=True).encode()).hexdigest()[:8]
        return f"{self.index:04d}_{digest}"


@dataclass(frozen=True)
class SweepSpec:
    """``grid``: key -> values; ``random``: key -> (lo, hi) with ``n`` draws from ``seed``."""

    grid: dict[str, list[Any]] = field(default_factory=dict)
    random: dict[str, tuple[float, float]] = field(default_factory=dict)
    n: int = 0
    seed: int = 0

    def trials(self) -> list[Trial]:
        if self.grid and self.random:
            raise ConfigError("a sweep is either a grid or random, not both")
        if self.grid:
            keys = list(self.grid)
            combos = itertools.product(*(self.grid[k] for k in keys))
            return [Trial(i, dict(zip(keys, c, strict=True))) for i, c in enumerate(combos)]
        if self.random:
            if self.n < 1:
                raise ConfigError("a random sweep needs n >= 1 trials")
            rng = np.random.default_rng(self.seed)
            trials = []
            for i in range(self.n):
                ov: dict[str, Any] = {}
                for k, (lo, hi) in self.random.items():
                    if isinstance(lo, int) and isinstance(hi, int) and not isinstance(lo, bool):
                        ov[k] = int(rng.integers(lo, hi + 1))
                    else:
                        ov[k] = float(rng.uniform(lo, hi))
                trials.append(Trial(i, ov))
            return trials
        raise ConfigError("a sweep needs a grid or random parameters")


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``key=v1,v2,...`` (TOML values) into a grid."""
    from harvestvs.experiments.config import parse_value

    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, vals = item.partition("=")
        if not sep or not vals:
            raise ConfigError(f"--grid expects key=v1,v2,..., got {item!r}")
        grid[key.strip()] = [parse_value(v.strip()) for v in vals.split(",")]
    return grid


def parse_ranges(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``key=lo:hi`` into ranges."""
    from harvestvs.experiments.config import parse_value

    out: dict[str, tuple[float, float]] = {}
    for item in items:
        key, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        if not sep or not sep2:
            raise ConfigError(f"--param expects key=lo:hi, got {item!r}")
        out[key.strip()] = (parse_value(lo), parse_value(hi))
    return out


def trial_config(base: dict[str, Any], trial: Trial, where: str) -> RunConfig:
    sets = [f"{k}={json.dumps(v)}" for k, v in trial.overrides.items()]
    return from_dict(RunConfig, apply_overrides(base, sets), f"{where} (trial {trial.index}: {trial.overrides})")


def _rows(trials: list[Trial], results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for tr in trials:
        m = results.get(tr.name)
        if m is None:
            continue
        row: dict[str, Any] = {"trial": tr.index, "name": tr.name}
        row.update(tr.overrides)
        row.update({k: m.get(k) for k in METRIC_COLUMNS})
        rows.append(row)
    return rows


def write_table(rows: list[dict[str, Any]], out: Path) -> Path:
    """Write ``results.csv`` (always) and ``results.parquet`` (with pyarrow)."""
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow(r)
    path = Path(out) / "results.csv"
    atomic_write_bytes(path, buf.getvalue().encode())
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist(rows)
        sink = io.BytesIO()
        pq.write_table(table, sink)
        atomic_write_bytes(Path(out) / "results.parquet", sink.getvalue())
    except ImportError:
        pass
    return path


def _run_ray(
    jobs: list[Job], root: Path, address: str | None, on_done: Callable[[str, dict[str, Any]], None] | None
) -> dict[str, dict[str, Any]]:
    try:
        import ray
    except ImportError as err:
        raise ConfigError("the Ray backend needs ray: pip install 'harvestvs[ray]'") from err
    from harvestvs.experiments.batch import _run_one

    started = False
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
        started = True
    try:
        remote = ray.remote(_run_one)
        pending = {remote.remote(job, str(root)): job.name for job in jobs}
        results: dict[str, dict[str, Any]] = {}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                name, metrics = ray.get(ref)
                pending.pop(ref)
                results[name] = metrics
                if on_done:
                    on_done(name, metrics)
        return results
    finally:
        if started:
            ray.shutdown()


def run_sweep(
    base: dict[str, Any],
    spec: SweepSpec,
    out: Path,
    where: str = "<sweep>",
    backend: Literal["local", "ray"] = "local",
    address: str | None = None,
    workers: int | None = None,
    on_done: Callable[[str, dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every unfinished trial, then aggregate all finished ones into the results table."""
    out = Path(out)
    trials = spec.trials()
    jobs = [Job(tr.name, trial_config(base, tr, where)) for tr in trials]  # validates every trial up front
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(
        out / "sweep.json",
        json.dumps({"base": base, "trials": [t.overrides for t in trials]}, indent=1, default=str).encode(),
    )
    root = out / "trials"
    if backend == "local":
        results = run_jobs(jobs, root, workers=workers, on_done=on_done)
    elif backend == "ray":
        results = {}
        todo = []
        for job in jobs:
            done = finished(root, job.name)
            if done is not None:
                results[job.name] = done
            else:
                todo.append(job)
        root.mkdir(parents=True, exist_ok=True)
        results.update(_run_ray(todo, root, address, on_done))
    else:
        raise ConfigError(f"unknown backend {backend!r}; choose local or ray")
    rows = _rows(trials, results)
    write_table(rows, out)
    return rows


def base_from_file(data: dict[str, Any]) -> tuple[dict[str, Any], SweepSpec]:
    """Split a sweep TOML into the base run (every table but ``[sweep]``) and the sweep spec."""
    data = dict(data)
    sw = data.pop("sweep", {})
    unknown = set(sw) - {"grid", "random", "n", "seed"}
    if unknown:
        raise ConfigError(f"unknown key(s) in [sweep]: {sorted(unknown)} (valid: grid, random, n, seed)")
    rnd = {k: (v[0], v[1]) for k, v in sw.get("random", {}).items()}
    return data, SweepSpec(
        grid=dict(sw.get("grid", {})), random=rnd, n=int(sw.get("n", 0)), seed=int(sw.get("seed", 0))
    )


__all__ = ["SweepSpec", "Trial", "base_from_file", "parse_grid", "parse_ranges", "run_sweep", "to_dict", "write_table"]
