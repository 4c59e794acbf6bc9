"""Many closed-loop runs (or harvest episodes) at once: a local process pool, one run directory per run,
resumable.

A run whose ``metrics.json`` exists is finished and is not run again; ``metrics.json`` is
written last and atomically, so an interrupted run simply runs again.

A run that raises (a scene whose target starts out of view, a bug) does not stop the others: its directory gets
``error.txt`` (the reason, then the traceback), the batch goes on, and at the end :class:`BatchFailed` carries
the finished results and the reasons, so the caller writes its summary of what finished and says which failed.
A rerun retries the failed runs (they have no ``metrics.json``).

Interruption: Ctrl-C (SIGINT to the process group) reaches only the parent; workers ignore it. The
parent terminates the workers (in-flight runs are discarded, queued ones never start) and raises
:class:`BatchInterrupted` with what finished, so the caller can write a partial summary. Workers
also exit by themselves when the parent dies (``kill -9``): no orphan keeps running trials.
"""

from __future__ import annotations

import ctypes
import json
import logging
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harvestvs.batches.rundir import locked, prepare, write_config, write_result
from harvestvs.io import atomic_write_bytes
from harvestvs.trials.closed_loop import RunConfig, run_closed_loop
from harvestvs.trials.harvest import HarvestConfig

log = logging.getLogger(__name__)

OnDone = Callable[[str, dict[str, Any]], None]
OnFailed = Callable[[str, str], None]
ERROR_FILE = "error.txt"
"""Written into a run directory whose run raised: the one-line reason, a blank line, the traceback."""


@dataclass(frozen=True)
class Job:
    name: str
    config: RunConfig | HarvestConfig


@dataclass(frozen=True)
class RunFailure:
    """What a worker returns for a job that raised: the one-line reason (the traceback is in ``error.txt``)."""

    error: str


class BatchFailed(RuntimeError):
    """Every job ran but some raised: ``results`` holds the metrics of the finished ones, ``failures`` the
    one-line reason of each failed one by job name, ``root`` where their run directories (with ``error.txt``) are."""

    def __init__(self, results: dict[str, dict[str, Any]], failures: dict[str, str], root: Path) -> None:
        first = next(iter(failures))
        more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
        super().__init__(
            f"{len(failures)} of {len(results) + len(failures)} runs failed; {first}: {failures[first]}{more}; "
            f"see {Path(root) / first / ERROR_FILE}. The others finished and are summarized; a rerun retries the failed"
        )
        self.results = results
        self.failures = failures
        self.root = Path(root)


def one_line(err: BaseException) -> str:
    """``Type: message`` on one line."""
    return " ".join(f"{type(err).__name__}: {err}".split())


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C during a batch: ``results`` holds the metrics of the runs that finished."""

    def __init__(self, results: dict[str, dict[str, Any]]) -> None:
        super().__init__(f"interrupted after {len(results)} finished runs")
        self.results = results


def _run_one(job: Job, root: str) -> tuple[str, dict[str, Any] | RunFailure]:
    """Run ``job`` in ``root/<name>``: its metrics, or a :class:`RunFailure` (and ``error.txt``) if it raised."""
    import harvestvs  # noqa: F401  (GL backend choice in the worker)

    with locked(Path(root) / job.name) as out:
        prepare(out)
        (out / ERROR_FILE).unlink(missing_ok=True)
        try:
            return job.name, _execute(job, out)
        except Exception as err:  # one failed run must not take the batch with it
            reason = one_line(err)
            atomic_write_bytes(out / ERROR_FILE, f"{reason}\n\n{traceback.format_exc()}".encode())
            return job.name, RunFailure(reason)


def _execute(job: Job, out: Path) -> dict[str, Any]:
    if isinstance(job.config, HarvestConfig):  # a harvest episode's run directory (harvest_dir.py)
        from harvestvs.batches import harvest_dir
        from harvestvs.trials.harvest import run_harvest

        harvest_dir.write_config(out, job.config, None)
        episode = run_harvest(job.config)
        harvest_dir.write_result(out, episode)
        return episode.metrics
    write_config(out, job.config)
    result = run_closed_loop(job.config)
    write_result(out, result)
    return result.metrics


def _run_star(args: tuple[Job, str]) -> tuple[str, dict[str, Any] | RunFailure]:
    return _run_one(*args)


def _die_with_parent(parent: int) -> None:
    """Make this worker exit when process ``parent`` goes away (prctl on Linux, a watchdog everywhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="harvestvs-parent-watch", daemon=True).start()


def _init_worker(parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _die_with_parent(parent)


def finished(root: Path, name: str) -> dict[str, Any] | None:
    path = Path(root) / name / "metrics.json"
    if not path.is_file():
        return None
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, json.JSONDecodeError, TypeError, ValueError):
        return None


def record_outcome(
    name: str,
    outcome: dict[str, Any] | RunFailure,
    root: Path,
    results: dict[str, dict[str, Any]],
    failures: dict[str, str],
    on_done: Callable[[str, dict[str, Any]], None] | None,
    on_failed: Callable[[str, str], None] | None,
) -> None:
    """File one finished job's outcome: its metrics in ``results`` (and ``on_done``), or its one-line reason in
    ``failures`` (logged, and ``on_failed``); the process pool and the Ray backend share it."""
    if isinstance(outcome, RunFailure):
        failures[name] = outcome.error
        log.warning("run %s failed: %s (%s)", name, outcome.error, root / name / ERROR_FILE)
        if on_failed:
            on_failed(name, outcome.error)
        return
    results[name] = outcome
    if on_done:
        on_done(name, outcome)


def run_jobs(
    jobs: Iterable[Job],
    root: Path,
    workers: int | None = None,
    on_done: OnDone | None = None,
    on_failed: OnFailed | None = None,
) -> dict[str, dict[str, Any]]:
    """Run every job not finished yet under ``root``; returns metrics by job name (finished ones included).

    ``on_done(name, metrics)`` after each finished run, ``on_failed(name, reason)`` after each failed one.
    Raises :class:`BatchInterrupted` (with the finished results) on Ctrl-C, and :class:`BatchFailed` after the
    last job when some raised.
    """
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

    failures: dict[str, str] = {}

    def record(name: str, outcome: dict[str, Any] | RunFailure) -> None:
        record_outcome(name, outcome, root, results, failures, on_done, on_failed)

    if n <= 1 or len(todo) <= 1:
        try:
            for job in todo:
                record(*_run_one(job, str(root)))
        except KeyboardInterrupt:
            raise BatchInterrupted(results) from None
        return _outcome(results, failures, root)
    pool = mp.get_context().Pool(processes=min(n, len(todo)), initializer=_init_worker, initargs=(os.getpid(),))
    try:
        for name, metrics in pool.imap_unordered(_run_star, [(job, str(root)) for job in todo]):
            record(name, metrics)
        pool.close()
    except KeyboardInterrupt:
        pool.terminate()  # in-flight runs are discarded; their directories have no metrics.json
        pool.join()
        # a run that wrote its metrics.json just before Ctrl-C, whose result had not reached us yet
        for job in todo:
            if job.name not in results and (done := finished(root, job.name)) is not None:
                record(job.name, done)
        raise BatchInterrupted(results) from None
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return _outcome(results, failures, root)


def _outcome(results: dict[str, dict[str, Any]], failures: dict[str, str], root: Path) -> dict[str, dict[str, Any]]:
    if failures:
        raise BatchFailed(results, failures, root)
    return results
