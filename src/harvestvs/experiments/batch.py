"""Many closed-loop runs at once: a local process pool, one run directory per run, resumable.

A run whose ``metrics.json`` exists is finished and is not run again; ``metrics.json`` is
written last and atomically, so an interrupted run simply runs again.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harvestvs.experiments.closed_loop import RunConfig, run_closed_loop
from harvestvs.experiments.rundir import write_config, write_result


@dataclass(frozen=True)
class Job:
    name: str
    config: RunConfig


def _run_one(job: Job, root: str) -> tuple[str, dict[str, Any]]:
    import harvestvs  # noqa: F401  (GL backend choice in the worker)

    out = Path(root) / job.name
    out.mkdir(parents=True, exist_ok=True)
    write_config(out, job.config)
    result = run_closed_loop(job.config)
    write_result(out, result)
    return job.name, result.metrics


def finished(root: Path, name: str) -> dict[str, Any] | None:
    path = Path(root) / name / "metrics.json"
    if not path.is_file():
        return None
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError):
        return None


def run_jobs(
    jobs: Iterable[Job],
    root: Path,
    workers: int | None = None,
    on_done: Callable[[str, dict[str, Any]], None] | None = None,
) -> dict[str, dict[str, Any]]:
    """Run every job not finished yet under ``root``; returns metrics by job name (finished ones included)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    todo = []
    for job in jobs:
        done = finished(root, job.name)
        if done is not None:
            results[job.name] = done
            if on_done:
                on_done(job.name, done)
        else:
            todo.append(job)
    n = workers or min(len(todo), os.cpu_count() or 1) or 1
    if n <= 1:
        for job in todo:
            name, metrics = _run_one(job, str(root))
            results[name] = metrics
            if on_done:
                on_done(name, metrics)
        return results
    with ProcessPoolExecutor(max_workers=n) as pool:
        futures = [pool.submit(_run_one, job, str(root)) for job in todo]
        for fut in as_completed(futures):
            name, metrics = fut.result()
            results[name] = metrics
            if on_done:
                on_done(name, metrics)
    return results
