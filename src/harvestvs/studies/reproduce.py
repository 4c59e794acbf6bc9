"""The paper reproduction: both motions x both controllers x N seeds, figures and a summary table.

DIR/runs/<motion>_<controller>_s<seed>/   one run directory each (resumable)
DIR/figures/                               the paper's figure pairs per motion (seed of the first run)
DIR/summary.json, DIR/summary.md           one row per (motion, controller)
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harvestvs.batches.batch import ERROR_FILE, BatchFailed, BatchInterrupted, Job, run_jobs
from harvestvs.batches.rundir import load_series, locked, provenance, write_json
from harvestvs.io import atomic_write_bytes
from harvestvs.sim.motions import MotionKind
from harvestvs.trials.closed_loop import ControllerName, RunConfig
from harvestvs.trials.plots import comparison_figures
from harvestvs.trials.results import SUMMARY, aggregate, summary_columns
from harvestvs.validation import FieldError, bounded, check_fields

SUMMARY_KEYS = ("motion", "controller", "seeds", *summary_columns())
"""Columns of ``summary.md`` (the aggregates are :data:`~harvestvs.trials.results.SUMMARY`).
``convergence_time_s_mean`` and ``_max`` (the worst run) are over the ``converged_runs`` only; a run that never
converged shows as ``converged_runs < seeds``."""


@dataclass(frozen=True)
class ReproduceConfig:
    """What ``harvestvs reproduce`` runs; ``run`` is the template every run starts from."""

    seeds: int = bounded(10, ge=1, le=10_000)
    """Seeds per (motion, controller)."""
    first_seed: int = bounded(0, ge=0, le=2**31 - 1)
    motions: tuple[MotionKind, ...] = ("circle", "rectangle")
    controllers: tuple[ControllerName, ...] = ("hybrid", "paper", "reference", "oracle")
    workers: int = bounded(0, ge=0, le=1024)
    """Processes; 0 uses every core."""
    run: RunConfig = field(default_factory=RunConfig)

    def __post_init__(self) -> None:
        check_fields(self)
        for name in ("motions", "controllers"):
            if not getattr(self, name):
                raise FieldError("ReproduceConfig", name, "must not be empty")
            if len(set(getattr(self, name))) != len(getattr(self, name)):
                raise FieldError("ReproduceConfig", name, f"lists an entry twice: {getattr(self, name)!r}")

    def jobs(self) -> list[Job]:
        out = []
        for motion in self.motions:
            for seed in range(self.first_seed, self.first_seed + self.seeds):
                for ctrl in self.controllers:
                    cfg = dataclasses.replace(
                        self.run, controller=ctrl, seed=seed, motion=dataclasses.replace(self.run.motion, kind=motion)
                    )
                    out.append(Job(f"{motion}_{ctrl}_s{seed}", cfg))
        return out


def summarize(cfg: ReproduceConfig, results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (motion, controller) over the seeds that finished (``seeds``; ``seeds_planned`` were asked).

    Means and maxima skip undefined values (a run whose features went behind the camera), but
    ``stable_runs`` and ``converged_runs`` count every finished run, so a row never looks better
    than its worst seed without saying so.
    """
    rows = []
    for motion in cfg.motions:
        for ctrl in cfg.controllers:
            names = [f"{motion}_{ctrl}_s{s}" for s in range(cfg.first_seed, cfg.first_seed + cfg.seeds)]
            ms = [results[n] for n in names if n in results]
            row: dict[str, Any] = {"motion": motion, "controller": ctrl, "seeds": len(ms), "seeds_planned": len(names)}
            for metric, how in SUMMARY:
                row[f"{metric}_{how}"] = aggregate(metric, how, ms)
            rows.append(row)
    return rows


def markdown_table(rows: list[dict[str, Any]]) -> str:
    head = "| " + " | ".join(SUMMARY_KEYS) + " |"
    sep = "|" + "---|" * len(SUMMARY_KEYS)
    lines = [head, sep]
    for r in rows:
        cells = []
        for k in SUMMARY_KEYS:
            v = r[k]
            cells.append(f"{v:.3g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(
    cfg: ReproduceConfig,
    out: Path,
    results: dict[str, dict[str, Any]],
    failures: dict[str, str] | None = None,
    wall_s: float | None = None,
) -> list[dict[str, Any]]:
    """``summary.json`` and ``summary.md`` of what finished (partial when runs are missing; ``failures``, the reason
    of each run that raised by name, listed in ``summary.md``), and ``provenance.json`` (commit, date, machine, and
    ``wall_s`` [s], this invocation's wall time)."""
    rows = summarize(cfg, results)
    write_json(out / "summary.json", rows)
    stamp = provenance() | {"runs_finished": len(results), "runs_planned": len(cfg.jobs()), "wall_time_s": wall_s}
    write_json(out / "provenance.json", stamp)
    done, planned = sum(r["seeds"] for r in rows), sum(r["seeds_planned"] for r in rows)
    note = (
        "" if done == planned else f"\nPartial: {done} of {planned} runs finished; rerun the same command to resume.\n"
    )
    if failures:
        note += f"\nFailed ({len(failures)}; reasons and tracebacks in runs/NAME/{ERROR_FILE}):\n\n"
        note += "".join(f"- {name}: {why}\n" for name, why in sorted(failures.items()))
    atomic_write_bytes(out / "summary.md", (markdown_table(rows) + note).encode())
    return rows


def reproduce(
    cfg: ReproduceConfig,
    out: Path,
    on_done: Callable[[str, dict[str, Any]], None] | None = None,
    on_failed: Callable[[str, str], None] | None = None,
) -> list[dict[str, Any]]:
    """Run (or resume) every job, then write figures, ``summary.json`` and ``summary.md``.

    On Ctrl-C the summary of the finished runs is written before :class:`BatchInterrupted` propagates; when runs
    failed, figures and summary of the others are written before :class:`BatchFailed` propagates.
    """
    out = Path(out)
    t0 = time.perf_counter()
    with locked(out):
        failed: BatchFailed | None = None
        try:
            results = run_jobs(
                cfg.jobs(), out / "runs", workers=cfg.workers or None, on_done=on_done, on_failed=on_failed
            )
        except BatchInterrupted as stop:
            write_summary(cfg, out, stop.results, wall_s=time.perf_counter() - t0)
            raise
        except BatchFailed as err:
            results, failed = err.results, err
        s0 = cfg.first_seed
        for motion in cfg.motions:
            names = (f"{motion}_hybrid_s{s0}", f"{motion}_reference_s{s0}")
            if all(n in results for n in names):  # both controllers asked for and finished
                prop, ref = (load_series(out / "runs" / n) for n in names)
                comparison_figures(prop, ref, motion, out / "figures")
        rows = write_summary(cfg, out, results, failed.failures if failed else None, time.perf_counter() - t0)
        if failed is not None:
            raise failed
        return rows
