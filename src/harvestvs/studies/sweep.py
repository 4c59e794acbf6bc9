"""Grid and Monte-Carlo studies over run parameters, on a local process pool or on Ray.

A sweep is a base :class:`RunConfig` (or a harvest's :class:`HarvestConfig`: a base with a ``[pick]`` table
or ``stops``) plus a list of trials, each a set of dotted-key overrides
(``gains.lam``, ``seed``, ``uncertainty.intrinsics``, ``motion.frequency``, ``sensor.rate_hz`` ...):

- ``grid``: the Cartesian product of value lists;
- ``oat`` (one at a time): each key's values varied alone from the base config, crossed with the ``grid``
  (e.g. ``controller`` and ``seed``): a robustness study (``configs/robustness.toml``);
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

from harvestvs.batches.batch import BatchFailed, BatchInterrupted, Job, finished, record_outcome, run_jobs
from harvestvs.batches.rundir import locked
from harvestvs.config import ConfigError, apply_overrides, from_dict, toml_value
from harvestvs.io import atomic_write_bytes
from harvestvs.trials.closed_loop import RunConfig
from harvestvs.trials.harvest import HARVEST_METRICS, HarvestConfig, is_harvest
from harvestvs.trials.results import SCALAR_METRICS

METRIC_COLUMNS = SCALAR_METRICS


@dataclass(frozen=True)
class Trial:
    index: int
    overrides: dict[str, Any]

    @property
    def name(self) -> str:
        digest = hashlib.sha1(json.dumps(self.overrides, sort_keys=True).encode()).hexdigest()[:8]
        return f"{self.index:04d}_{digest}"


MAX_TRIALS = 20_000
"""Most trials one sweep may hold (each is validated up front and gets its own run directory)."""


@dataclass(frozen=True)
class SweepSpec:
    """``grid``: key -> values; ``random``: key -> (lo, hi) with ``n`` draws from ``seed``."""

    grid: dict[str, list[Any]] = field(default_factory=dict)
    random: dict[str, tuple[float, float]] = field(default_factory=dict)
    oat: dict[str, list[Any]] = field(default_factory=dict)
    """Keys varied one at a time (each crossed with ``grid``)."""
    n: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.grid and self.random:
            raise ConfigError("a sweep is either a grid or random, not both (drop --grid or --random / [sweep.random])")
        if self.oat and self.random:
            raise ConfigError("one-at-a-time axes go with a grid, not with random parameters")
        for kind, axes in (("grid", self.grid), ("oat", self.oat)):
            for key, values in axes.items():
                if not isinstance(values, list) or not values:
                    raise ConfigError(f"{kind} axis '{key}' must be a non-empty list of values, got {values!r}")
        overlap = set(self.grid) & set(self.oat)
        if overlap:
            raise ConfigError(f"keys both in the grid and one-at-a-time: {sorted(overlap)}")
        size = int(np.prod([len(v) for v in self.grid.values()], dtype=float)) if self.grid else 0
        if self.oat:
            size = max(size, 1) * sum(len(v) for v in self.oat.values())
        if size > MAX_TRIALS:
            raise ConfigError(f"the grid has {size} trials, more than the {MAX_TRIALS} a sweep may hold; split it")
        for key, rng in self.random.items():
            if (
                not isinstance(rng, (list, tuple))
                or len(rng) != 2
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) for v in rng)
            ):
                raise ConfigError(f"random range '{key}' must be two finite numbers [lo, hi], got {rng!r}")
            if rng[0] > rng[1]:
                raise ConfigError(f"random range '{key}' has lo > hi: {list(rng)}")
        if self.random:
            if isinstance(self.n, bool) or not isinstance(self.n, int) or not 1 <= self.n <= MAX_TRIALS:
                raise ConfigError(f"a random sweep needs n = 1 to {MAX_TRIALS} trials (an integer), got {self.n!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"the sweep seed must be a non-negative integer, got {self.seed!r}")

    def trials(self) -> list[Trial]:
        if self.oat:
            keys = list(self.grid)
            crossing = list(itertools.product(*(self.grid[k] for k in keys)))
            out: list[Trial] = []
            for key, values in self.oat.items():
                for v in values:
                    for c in crossing:
                        out.append(Trial(len(out), {key: v, **dict(zip(keys, c, strict=True))}))
            return out
        if self.grid:
            keys = list(self.grid)
            combos = itertools.product(*(self.grid[k] for k in keys))
            return [Trial(i, dict(zip(keys, c, strict=True))) for i, c in enumerate(combos)]
        if self.random:
            rng = np.random.default_rng(self.seed)
            trials = []
            for i in range(self.n):
                ov: dict[str, Any] = {}
                for k, (lo, hi) in self.random.items():
                    if isinstance(lo, int) and isinstance(hi, int):
                        ov[k] = int(rng.integers(lo, hi + 1))
                    else:
                        ov[k] = float(rng.uniform(lo, hi))
                trials.append(Trial(i, ov))
            return trials
        raise ConfigError(
            "a sweep needs a grid or random parameters ([sweep.grid] / [sweep.random], or --grid / --random)"
        )


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``key=v1,v2,...`` (TOML values) into a grid."""
    from harvestvs.config import parse_value

    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, vals = item.partition("=")
        if not sep or not key.strip() or not vals.strip():
            raise ConfigError(f"--grid expects key=v1,v2,..., got {item!r}")
        values = [v.strip() for v in vals.split(",")]
        if any(not v for v in values):
            raise ConfigError(f"--grid {item!r} has an empty value")
        grid[key.strip()] = [parse_value(v) for v in values]
    return grid


def parse_ranges(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``key=lo:hi`` into ranges."""
    from harvestvs.config import parse_value

    out: dict[str, tuple[float, float]] = {}
    for item in items:
        key, sep, rng = item.partition("=")
        parts = rng.split(":")
        if not sep or not key.strip() or len(parts) != 2:
            raise ConfigError(f"--param expects key=lo:hi, got {item!r}")
        out[key.strip()] = (parse_value(parts[0].strip()), parse_value(parts[1].strip()))
    return out


def trial_config(base: dict[str, Any], trial: Trial, where: str) -> RunConfig | HarvestConfig:
    sets = [f"{k}={toml_value(v)}" for k, v in trial.overrides.items()]
    cls: type[RunConfig] | type[HarvestConfig] = HarvestConfig if is_harvest(base) else RunConfig
    return from_dict(cls, apply_overrides(base, sets), f"{where} (trial {trial.index}: {trial.overrides})")


def _rows(
    trials: list[Trial], results: dict[str, dict[str, Any]], failures: dict[str, str] | None = None
) -> list[dict[str, Any]]:
    """One row per finished trial (its overrides and metrics) and per failed one (its overrides and ``error``,
    the one-line reason; no metrics), in trial order; unfinished trials have none."""
    rows = []
    failures = failures or {}
    for tr in trials:
        m = results.get(tr.name)
        if m is None and tr.name not in failures:
            continue
        row: dict[str, Any] = {"trial": tr.index, "name": tr.name}
        row.update(tr.overrides)
        if m is None:
            row["error"] = failures[tr.name]
        else:
            row.update({k: m.get(k) for k in (HARVEST_METRICS if "apples_harvested" in m else METRIC_COLUMNS)})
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


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail within ``timeout`` [s] with a clear line when a Ray ``host:port`` address does not answer
    (Ray itself retries for minutes). ``auto`` and ``local`` are left to Ray."""
    import socket

    if address in ("auto", "local"):
        return
    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"--address {address!r}: expected host:port (or ray://host:port, auto)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as err:
        raise ConfigError(f"--address {address!r}: no Ray cluster answers there ({err.strerror or err})") from err


def _run_ray(
    jobs: list[Job],
    root: Path,
    address: str | None,
    on_done: Callable[[str, dict[str, Any]], None] | None,
    earlier: dict[str, dict[str, Any]] | None = None,
    on_failed: Callable[[str, str], None] | None = None,
) -> dict[str, dict[str, Any]]:
    try:
        import ray
    except ImportError as err:
        raise ConfigError("the Ray backend needs ray: pip install 'harvestvs[ray]'") from err
    from harvestvs.batches.batch import _run_one

    started = False
    if not ray.is_initialized():
        if address:
            check_reachable(address)
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
        started = True
    try:
        remote = ray.remote(_run_one)
        pending = {remote.remote(job, str(root)): job.name for job in jobs}
        results: dict[str, dict[str, Any]] = {}
        failures: dict[str, str] = {}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    name, outcome = ray.get(ref)
                    pending.pop(ref)
                    record_outcome(name, outcome, root, results, failures, on_done, on_failed)
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise BatchInterrupted({**(earlier or {}), **results}) from None
        if failures:
            raise BatchFailed({**(earlier or {}), **results}, failures, root)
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
    on_failed: Callable[[str, str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every unfinished trial, then aggregate all finished ones into the results table.

    On Ctrl-C the table of the finished trials is written before :class:`BatchInterrupted` propagates; when
    trials failed, the table (their rows with ``error``) is written before :class:`BatchFailed` propagates.
    """
    out = Path(out)
    if backend not in ("local", "ray"):
        raise ConfigError(f"unknown backend {backend!r}; choose local or ray")
    trials = spec.trials()
    jobs = [Job(tr.name, trial_config(base, tr, where)) for tr in trials]  # validates every trial up front
    with locked(out):
        atomic_write_bytes(
            out / "sweep.json",
            json.dumps(
                {"base": base, "grid": spec.grid, "oat": spec.oat, "trials": [t.overrides for t in trials]},
                indent=1,
                default=str,
            ).encode(),
        )
        root = out / "trials"
        try:
            if backend == "local":
                results = run_jobs(jobs, root, workers=workers, on_done=on_done, on_failed=on_failed)
            else:
                results = {}
                todo = []
                for job in jobs:
                    done = finished(root, job.name)
                    if done is not None:
                        results[job.name] = done
                    else:
                        todo.append(job)
                root.mkdir(parents=True, exist_ok=True)
                results.update(_run_ray(todo, root, address, on_done, results, on_failed))
        except BatchInterrupted as stop:
            write_table(_rows(trials, stop.results), out)
            _summary(base, trials, stop.results, out)
            raise
        except BatchFailed as failed:
            write_table(_rows(trials, failed.results, failed.failures), out)
            _summary(base, trials, failed.results, out)
            raise
        rows = _rows(trials, results)
        write_table(rows, out)
        _summary(base, trials, results, out)
        return rows


def _summary(base: dict[str, Any], trials: list[Trial], results: dict[str, dict[str, Any]], out: Path) -> None:
    """A harvest study's per-condition summary (:mod:`harvestvs.studies.harvest_summary`); nothing for a run sweep."""
    if is_harvest(base):
        from harvestvs.studies import harvest_summary

        done = [(tr.overrides, results[tr.name]) for tr in trials if tr.name in results]
        harvest_summary.write(out, done, len(trials))


def spec_from_table(sw: Any, where: str = "<sweep>") -> SweepSpec:
    """A :class:`SweepSpec` from a ``[sweep]`` table, every key checked."""
    if not isinstance(sw, dict):
        raise ConfigError(f"{where}: 'sweep' must be a table, got {sw!r}")
    unknown = set(sw) - {"grid", "random", "oat", "n", "seed"}
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) in [sweep]: {sorted(unknown)} (valid: grid, oat, random, n, seed)")
    for name in ("grid", "random", "oat"):
        if not isinstance(sw.get(name, {}), dict):
            raise ConfigError(f"{where}: 'sweep.{name}' must be a table of key = [values], got {sw[name]!r}")
    try:
        return SweepSpec(
            grid=dict(sw.get("grid", {})),
            random=dict(sw.get("random", {})),
            oat=dict(sw.get("oat", {})),
            n=sw.get("n", 0),
            seed=sw.get("seed", 0),
        )
    except ConfigError as err:
        raise ConfigError(f"{where}: [sweep]: {err}") from err


def base_from_file(data: dict[str, Any], where: str = "<sweep>") -> tuple[dict[str, Any], SweepSpec | None]:
    """Split a sweep TOML into the base run (every table but ``[sweep]``) and the sweep spec (None without one)."""
    data = dict(data)
    if "sweep" not in data:
        return data, None
    return data, spec_from_table(data.pop("sweep"), where)


__all__ = [
    "SweepSpec",
    "Trial",
    "base_from_file",
    "parse_grid",
    "parse_ranges",
    "run_sweep",
    "spec_from_table",
    "write_table",
]
