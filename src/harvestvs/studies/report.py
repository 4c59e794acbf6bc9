"""The measured tables of the docs, regenerated from run directories (``harvestvs report docs/results.toml``).

A manifest lists the studies, each one command of this CLI and the folder it writes::

    page = "docs/results.md"      # the page written
    readme = "README.md"          # its headline table (between the two markers) is rewritten
    runs = "runs/results"         # study NAME writes runs/results/NAME

    [[study]]
    name = "ideal"
    title = "Ideal sensor, 30 Hz"
    args = ["reproduce", "configs/reproduce.toml"]
    headline = "ideal sensor"     # its row in the headline table (omit: the page only)
    text = "What it shows."

``harvestvs report MANIFEST`` reads each study's ``summary.json`` and ``provenance.json`` (commit, date, machine,
wall time) and writes the page; with ``--run`` it first runs (or resumes) every study that has not finished. Nothing
here simulates: the numbers are those of the run directories, stamped with where they were made.
"""

from __future__ import annotations

import json
import shlex
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harvestvs.config import ConfigError
from harvestvs.io import atomic_write_bytes

HEADLINE_START = "<!-- headline table: written by `harvestvs report docs/results.toml` -->"
HEADLINE_END = "<!-- end of headline table -->"
HARVEST_START = "<!-- harvest headline: written by `harvestvs report docs/harvest_results.toml` -->"
HARVEST_END = "<!-- end of harvest headline -->"
HARVEST_ORDER = ("hybrid", "reference", "look_and_move", "oracle")
CONTROLLER_ORDER = ("hybrid", "paper", "reference", "oracle")
COLUMNS = (
    ("motion", "motion"),
    ("controller", "controller"),
    ("stable_runs", "stable"),
    ("steady_rms_px_mean", "RMS px, mean"),
    ("steady_rms_px_max", "RMS px, worst"),
    ("steady_rms_depth_mm_mean", "depth mm, mean"),
    ("converged_runs", "converged"),
    ("convergence_time_s_max", "converged by [s], worst"),
    ("saturation_fraction_max", "saturated, worst"),
)
"""The columns of a study's table: summary.json key, heading."""


@dataclass(frozen=True)
class Study:
    name: str
    title: str
    args: tuple[str, ...]
    headline: str | None = None
    text: str = ""


@dataclass(frozen=True)
class Manifest:
    path: Path
    page: Path
    readme: Path | None
    runs: Path
    studies: tuple[Study, ...]

    def out(self, study: Study) -> Path:
        return self.runs / study.name


def load_manifest(path: str | Path) -> Manifest:
    """The manifest at ``path``, every key checked (paths are relative to the working directory)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: manifest not found")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{p}: not valid TOML: {err}") from err
    unknown = set(data) - {"page", "readme", "runs", "study"}
    if unknown:
        raise ConfigError(f"{p}: unknown key '{sorted(unknown)[0]}' (valid: page, readme, runs, study)")
    studies = []
    for i, raw in enumerate(data.get("study", [])):
        bad = set(raw) - {"name", "title", "args", "headline", "text"}
        if bad:
            raise ConfigError(f"{p}: unknown key 'study[{i}].{sorted(bad)[0]}'")
        if not isinstance(raw.get("name"), str) or not isinstance(raw.get("args"), list) or not raw["args"]:
            raise ConfigError(f"{p}: study[{i}] needs a name and a non-empty args list")
        if raw["args"][0] not in ("reproduce", "sweep"):
            raise ConfigError(
                f"{p}: study '{raw['name']}': only reproduce and (harvest) sweep studies are reported, got {raw['args'][0]!r}"
            )
        studies.append(
            Study(
                raw["name"], raw.get("title", raw["name"]), tuple(raw["args"]), raw.get("headline"), raw.get("text", "")
            )
        )
    names = [s.name for s in studies]
    if len(set(names)) != len(names):
        raise ConfigError(f"{p}: a study name is used twice")
    return Manifest(
        p, Path(data.get("page", "docs/results.md")), Path(data["readme"]) if data.get("readme") else None,
        Path(data.get("runs", "runs/results")), tuple(studies),
    )  # fmt: skip


def _read(study_dir: Path) -> tuple[list[dict[str, Any]], dict[str, Any]] | None:
    try:
        rows = json.loads((study_dir / "summary.json").read_text())
        stamp = json.loads((study_dir / "provenance.json").read_text())
    except (OSError, ValueError):
        return None
    return rows, stamp


def finished(m: Manifest, study: Study) -> bool:
    """Whether the study's folder holds a complete summary."""
    got = _read(m.out(study))
    return got is not None and got[1].get("runs_finished") == got[1].get("runs_planned")


def run_missing(m: Manifest, cli_main: Callable[[list[str]], int], only: str | None = None) -> list[str]:
    """Run (or resume) every study that has not finished (``only``: that one); returns the names that failed."""
    failed = []
    for study in m.studies:
        if (only is not None and study.name != only) or finished(m, study):
            continue
        if cli_main([*study.args, "--out", str(m.out(study)), "--quiet"]) != 0:
            failed.append(study.name)
    return failed


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def study_table(rows: list[dict[str, Any]]) -> str:
    head = "| " + " | ".join(h for _, h in COLUMNS) + " |"
    lines = [head, "|" + "---|" * len(COLUMNS)]
    for r in rows:
        cells = []
        for key, _ in COLUMNS:
            v = r.get(key)
            if key in ("stable_runs", "converged_runs"):
                v = f"{v}/{r.get('seeds')}"
            cells.append(_fmt(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _stamp(stamp: dict[str, Any]) -> str:
    rev = (stamp.get("git_revision") or "no checkout")[:10]
    wall = stamp.get("wall_time_s")
    wall_text = f", {wall / 60:.1f} min of wall" if isinstance(wall, (int, float)) else ""
    part = "" if stamp.get("runs_finished") == stamp.get("runs_planned") else " (partial)"
    return (
        f"commit `{rev}`, {stamp.get('date')}, {stamp.get('machine')}, Python {stamp.get('python')}, MuJoCo "
        f"{stamp.get('mujoco')}; {stamp.get('runs_finished')} of {stamp.get('runs_planned')} runs{part}{wall_text}"
    )


def headline_rows(m: Manifest) -> list[tuple[str, dict[str, str], str]]:
    """Per headline study: its label, per controller the ``circle | rectangle`` mean RMS [px], and the stable count."""
    out = []
    for study in m.studies:
        got = _read(m.out(study)) if study.headline else None
        if got is None or study.headline is None:
            continue
        rows, _ = got
        cells: dict[str, str] = {}
        for ctrl in CONTROLLER_ORDER:
            by_motion = {r["motion"]: r for r in rows if r["controller"] == ctrl}
            if by_motion:
                cells[ctrl] = " \\| ".join(_fmt(by_motion[k]["steady_rms_px_mean"]) for k in sorted(by_motion))
        hyb = [r for r in rows if r["controller"] in ("hybrid", "paper")]
        stable = " · ".join(
            f"{c} {sum(r['stable_runs'] for r in hyb if r['controller'] == c)}/{sum(r['seeds'] for r in hyb if r['controller'] == c)}"
            for c in ("hybrid", "paper")
            if any(r["controller"] == c for r in hyb)
        )
        out.append((study.headline, cells, stable))
    return out


def headline_table(m: Manifest) -> str:
    rows = headline_rows(m)
    head = "| condition | hybrid (default) | paper's method | reference (eye-in-hand) | oracle | stable runs |"
    lines = [head, "|---|---|---|---|---|---|"]
    for label, cells, stable in rows:
        lines.append(f"| {label} | " + " | ".join(cells.get(c, "–") for c in CONTROLLER_ORDER) + f" | {stable} |")
    return "\n".join(lines) + "\n"


def write_page(m: Manifest) -> tuple[Path, int]:
    """Write the page (and the README's headline table); returns the page and how many studies it reports."""
    harvest = bool(m.studies) and all(st.args[0] == "sweep" for st in m.studies)
    if harvest:
        parts = [
            "# Harvest results\n",
            f"Written by `harvestvs report {m.path}` from the run directories under `{m.runs}/` (run the missing ones "
            "with `--run`). Per condition, pooled over its episodes (seeds). *Success of attempted*: apples in the bin "
            "over the apples an arm tried; *of in reach*: over every apple the machine could have picked. Cycle time: "
            "per fruit per arm, the mean over the episodes' means. Each study is stamped with the commit, date and "
            "machine that made it.\n",
        ]
    else:
        parts = [
            "# Results\n",
            f"Written by `harvestvs report {m.path}` from the run directories under `{m.runs}/` (run the missing ones "
            "with `--run`). Steady RMS: the true image error of the three features after `steady_from`, mean and worst "
            "over the seeds, circle and rectangle rows apart; *stable*: the run stayed on the apple. Each study is "
            "stamped with the commit, date and machine that made it.\n",
            "## Headline\n",
            "Mean steady RMS image error [px], circle \\| rectangle, over the seeds of each study.\n",
            headline_table(m),
        ]
    reported = 0
    for study in m.studies:
        parts.append(f"## {study.title}\n")
        if study.text:
            parts.append(study.text.strip() + "\n")
        parts.append(f"```bash\nharvestvs {shlex.join(study.args)} --out {m.out(study)}\n```\n")
        got = _read(m.out(study))
        if got is None:
            parts.append("*Not run yet* (`harvestvs report " + f"{m.path} --run`).\n")
            continue
        rows, stamp = got
        parts.append(f"Measured: {_stamp(stamp)}.\n")
        if rows and "apples_in_row" in rows[0]:  # a harvest study: its own table, and its figures under docs/
            from harvestvs.studies import harvest_summary

            parts.append(harvest_summary.markdown(rows))
            for fig in sorted((m.out(study) / "figures").glob("*.png")):
                dest = m.page.parent / "figures" / f"{study.name}_{fig.name}"
                dest.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(dest, fig.read_bytes())
                parts.append(f"![{fig.stem}](figures/{dest.name})\n")
        else:
            parts.append(study_table(rows))
        reported += 1
    atomic_write_bytes(m.page, "\n".join(parts).encode())
    if m.readme is not None and m.readme.is_file():
        text = m.readme.read_text()
        start, end, table = (
            (HARVEST_START, HARVEST_END, harvest_headline(m))
            if harvest
            else (HEADLINE_START, HEADLINE_END, headline_table(m))
        )
        if start in text and end in text:
            a, b = text.index(start) + len(start), text.index(end)
            atomic_write_bytes(m.readme, (text[:a] + "\n" + table + text[b:]).encode())
    return m.page, reported


def _matches(parts: dict[str, str], want: dict[str, str]) -> bool:
    return all(parts.get(k) == v for k, v in want.items())


def harvest_headline(m: Manifest) -> str:
    """One row per harvest study with a ``headline`` (a condition, e.g. ``wind.preset=breeze``): per controller the
    success of attempted · of in reach and the cycle time per fruit per arm."""
    from harvestvs.studies.harvest_summary import condition_parts

    lines = [
        "| harvest | " + " | ".join(c.replace("_", " ") for c in HARVEST_ORDER) + " |",
        "|---|" + "---|" * len(HARVEST_ORDER),
    ]
    for study in m.studies:
        got = _read(m.out(study)) if study.headline else None
        if got is None or study.headline is None:
            continue
        key, _, value = study.headline.partition("=")
        cells = []
        for ctrl in HARVEST_ORDER:
            match = [r for r in got[0] if _matches(condition_parts(r["condition"]), {key: value, "controller": ctrl})]
            if not match:
                cells.append("–")
                continue
            r = match[0]
            pct = [
                f"{100 * r[k]:.0f} %" if r.get(k) is not None else "–"
                for k in ("success_of_attempted", "success_of_in_reach")
            ]
            cycle = f"{r['cycle_time_s_mean']:.1f} s" if r.get("cycle_time_s_mean") is not None else "–"
            cells.append(f"{pct[0]} · {pct[1]} · {cycle}")
        episodes = max((r["episodes"] for r in got[0]), default=0)
        lines.append(f"| {value} ({key}), {episodes} seeds | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
