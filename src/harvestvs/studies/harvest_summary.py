"""The summary a harvest study needs: per condition (a sweep's trial overrides without ``seed``), the episodes, the
apples in the row, in reach (truth: what the machine could pick if it knew where they hang), attempted and in the bin,
the success of attempted apples and of all apples in reach, the cycle time per fruit per arm (mean over episodes and
its spread), failures by reason, collisions and apples dropped outside the bin.

``summary.json``, ``summary.md`` and ``figures/harvest_summary.png`` (both successes per condition, each episode a
dot) beside the sweep's ``results.csv``; written from the trials' ``metrics.json`` (also for a partial
sweep: the table says how many episodes each condition has).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from harvestvs.io import atomic_write_bytes

COLUMNS = (
    ("condition", "condition"),
    ("episodes", "episodes"),
    ("apples_in_row", "apples in row"),
    ("apples_in_reach", "in reach"),
    ("apples_attempted", "attempted"),
    ("apples_harvested", "in the bin"),
    ("success_of_attempted", "success of attempted"),
    ("success_min", "worst episode"),
    ("success_of_in_reach", "success of in reach"),
    ("cycle_time_s_mean", "cycle time / fruit / arm [s]"),
    ("cycle_time_s_std", "spread [s]"),
    ("failures", "failures by reason"),
    ("collisions_total", "collisions"),
    ("dropped_outside_bin", "dropped"),
)


def condition_of(overrides: dict[str, Any]) -> str:
    """A condition's label: its overrides but the seed (``k=v, ...``; ``base`` when only the seed varies)."""
    items = [f"{k}={v}" for k, v in sorted(overrides.items()) if k != "seed"]
    return ", ".join(items) or "base"


def summarize(trials: list[tuple[dict[str, Any], dict[str, Any]]]) -> list[dict[str, Any]]:
    """One row per condition from ``(overrides, metrics)`` of each finished episode, in the order first seen."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for overrides, m in trials:
        groups.setdefault(condition_of(overrides), []).append(m)
    rows = []
    for label, ms in groups.items():
        attempted = int(sum(m.get("apples_attempted") or 0 for m in ms))
        in_reach = int(sum(m.get("apples_in_reach") or 0 for m in ms))
        harvested = int(sum(m.get("apples_harvested") or 0 for m in ms))
        cycles = [m["cycle_time_s_mean"] for m in ms if m.get("cycle_time_s_mean") is not None]
        per_episode = [
            (m.get("apples_harvested") or 0) / m["apples_attempted"] if m.get("apples_attempted") else None for m in ms
        ]  # an episode that attempted nothing has no success rate
        per_episode_reach = [
            (m.get("apples_harvested") or 0) / m["apples_in_reach"] if m.get("apples_in_reach") else None for m in ms
        ]
        failures: Counter[str] = Counter()
        for m in ms:
            failures.update(m.get("failures") or {})
        rows.append(
            {
                "condition": label,
                "episodes": len(ms),
                "apples_in_row": int(sum(m.get("apples_in_row") or 0 for m in ms)),
                "apples_in_reach": in_reach,
                "apples_attempted": attempted,
                "apples_harvested": harvested,
                "success_of_attempted": harvested / attempted if attempted else None,
                "success_min": min((x for x in per_episode if x is not None), default=None),
                "episode_success": per_episode,
                "success_of_in_reach": harvested / in_reach if in_reach else None,
                "episode_success_of_in_reach": per_episode_reach,
                "cycle_time_s_mean": float(np.mean(cycles)) if cycles else None,
                "cycle_time_s_std": float(np.std(cycles)) if len(cycles) > 1 else None,
                "failures": dict(sorted(failures.items())),
                "collisions_total": int(sum(m.get("collisions_total") or 0 for m in ms)),
                "dropped_outside_bin": int(sum(m.get("dropped_outside_bin") or 0 for m in ms)),
            }
        )
    return rows


def _cell(key: str, v: Any) -> str:
    if v is None:
        return "–"
    if key == "failures":
        return ", ".join(f"{k} {n}" for k, n in v.items()) or "–"
    if key.startswith("success"):
        return f"{100 * v:.0f} %"
    if isinstance(v, float):
        return f"{v:.2f}"
    return str(v)


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| " + " | ".join(h for _, h in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(k, r[k]) for k, _ in COLUMNS) + " |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict[str, Any]], path: Path) -> Path:
    """Success of attempted apples and of all apples in reach per condition: the pooled values as bars, each episode
    as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(rows) + 2), 3.6))
    x = np.arange(len(rows))
    for dx, key, per, colour, label in (
        (-0.18, "success_of_attempted", "episode_success", "#7aa6c2", "of attempted"),
        (0.18, "success_of_in_reach", "episode_success_of_in_reach", "#c29a7a", "of in reach"),
    ):
        ax.bar(x + dx, [100 * (r.get(key) or 0.0) for r in rows], color=colour, width=0.34, label=label)
        for i, r in enumerate(rows):
            ys = [100 * s for s in r.get(per, []) if s is not None]
            ax.plot(np.full(len(ys), i + dx), ys, "k.", ms=5)
    ax.set_xticks(x, [r["condition"] for r in rows], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success [%]")
    ax.set_ylim(0, 105)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write(out: Path, trials: list[tuple[dict[str, Any], dict[str, Any]]], planned: int) -> list[dict[str, Any]]:
    """``summary.json``, ``summary.md`` and the figure in ``out`` from the finished episodes (``planned``: how many the
    sweep holds; a partial summary says so)."""
    rows = summarize(trials)
    atomic_write_bytes(out / "summary.json", (json.dumps(rows, indent=1) + "\n").encode())
    note = (
        "" if len(trials) == planned else f"\nPartial: {len(trials)} of {planned} episodes finished; rerun to resume.\n"
    )
    atomic_write_bytes(out / "summary.md", (markdown(rows) + note).encode())
    from harvestvs.batches.rundir import provenance, write_json

    wall = sum(float(m.get("wall_time_s") or 0.0) for _, m in trials)
    write_json(
        out / "provenance.json",
        provenance() | {"runs_finished": len(trials), "runs_planned": planned, "episode_wall_s": wall},
    )
    if rows:
        figure(rows, out / "figures" / "harvest_summary.png")
        wind_figure(rows, out / "figures" / "success_vs_wind.png")
    return rows


def condition_parts(condition: str) -> dict[str, str]:
    """A condition label's overrides: ``"controller=hybrid, wind.preset=gusty"`` -> ``{"controller": "hybrid", ...}``."""
    return dict(item.split("=", 1) for item in condition.split(", ") if "=" in item)


def wind_figure(rows: list[dict[str, Any]], path: Path) -> Path | None:
    """Success (of attempted, of in reach) against the wind, one line per controller, where the conditions are a
    grid of ``wind.preset`` (and ``controller``); None (nothing drawn) otherwise."""
    order = ["calm", "breeze", "gusty"]
    lines: dict[str, dict[str, dict[str, Any]]] = {}
    for r in rows:
        parts = condition_parts(r["condition"])
        wind = parts.get("wind.preset", "calm")
        if wind not in order:
            return None
        lines.setdefault(parts.get("controller", "hybrid"), {})[wind] = r
    winds = [w for w in order if any(w in by for by in lines.values())]
    if len(winds) < 2:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8.5, 3.4), sharey=True)
    for ax, key, title in (
        (axes[0], "success_of_attempted", "of attempted"),
        (axes[1], "success_of_in_reach", "of in reach"),
    ):
        for ctrl, by in lines.items():
            xs = [i for i, w in enumerate(winds) if w in by and by[w].get(key) is not None]
            ax.plot(xs, [100 * by[winds[i]][key] for i in xs], "o-", label=ctrl)
        ax.set_xticks(range(len(winds)), winds)
        ax.set_title(f"success {title}", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("apples in the bin [%]")
    axes[1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
