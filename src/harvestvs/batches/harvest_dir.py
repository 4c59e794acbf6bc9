"""Harvest run directories, with the conventions of ``run`` (config first, metrics last, atomic writes, a lock):

DIR/config.json      resolved HarvestConfig + seed, version, git revision (before the episode)
DIR/config.toml      replayable: ``harvestvs harvest DIR/config.toml --out DIR2``
DIR/trajectory.npz   logged series: ``t``, ``base_x``, ``q`` (n, 2, 6), ``tau`` (n, 2, 6), ``phase`` (n, 2),
                     ``image_error_px`` (n, 2), ``vacuum`` (n, 2), ``holding`` (n, 2)
DIR/events.csv       one row per fruit: arm, outcome, reason, attempts, times, time per phase, approach error,
                     estimated and eye-in-hand-seen centre, the simulated apple behind it and where it hung (truth)
DIR/timeline.csv     every event of every arm in time order (assigned, approach, grasp, sealed, ...)
DIR/collisions.csv   every new contact of an arm with the fruit wall's structure (and arm-arm contacts)
DIR/figures/         harvest_timeline.png
DIR/harvest.mp4      with ``--video``
DIR/metrics.json     last: its presence means the episode finished; a rerun with the same config skips it
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

import harvestvs
from harvestvs.batches.rundir import _jsonable, git_revision, write_json
from harvestvs.config import dump_toml, to_dict
from harvestvs.io import atomic_write_bytes
from harvestvs.trials.harvest import HarvestConfig, HarvestResult


def _csv(rows: list[dict[str, Any]], columns: list[str]) -> bytes:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue().encode()


def write_config(out: Path, cfg: HarvestConfig, source: str | None) -> None:
    meta = {"harvestvs_version": harvestvs.__version__, "git_revision": git_revision(), "seed": cfg.seed,
            "scene_seed": cfg.scene_seed, "source": source}  # fmt: skip
    write_json(out / "config.json", {"meta": meta, "harvest": cfg})
    header = f"# harvestvs {harvestvs.__version__}: replay with `harvestvs harvest {out / 'config.toml'} --out DIR`\n"
    atomic_write_bytes(out / "config.toml", (header + dump_toml(to_dict(cfg))).encode())


def finished_with(out: Path, cfg: HarvestConfig) -> bool:
    """Whether ``out`` holds a finished episode of exactly ``cfg`` (so a rerun can skip it)."""
    try:
        saved = json.loads((out / "config.json").read_text())["harvest"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return (out / "metrics.json").is_file() and saved == _jsonable(cfg)


def write_result(out: Path, res: HarvestResult) -> None:
    """Series, tables, then ``metrics.json`` last."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **res.series)  # type: ignore[arg-type]
    atomic_write_bytes(out / "trajectory.npz", buf.getvalue())
    cols = list(dict.fromkeys(k for r in res.records for k in r))
    atomic_write_bytes(out / "events.csv", _csv(res.records, cols))
    timeline = [{"t_s": t, "arm": a, "fruit": f, "event": e, "detail": d} for t, a, f, e, d in res.events]
    atomic_write_bytes(out / "timeline.csv", _csv(timeline, ["t_s", "arm", "fruit", "event", "detail"]))
    hits = [{"t_s": t, "arm": a, "kind": k, "geom": g} for t, a, k, g in res.collisions]
    atomic_write_bytes(out / "collisions.csv", _csv(hits, ["t_s", "arm", "kind", "geom"]))
    from harvestvs.trials.plots import harvest_timeline

    (out / "figures").mkdir(exist_ok=True)
    harvest_timeline(res.series, out / "figures" / "harvest_timeline.png")
    write_json(out / "metrics.json", res.metrics)
