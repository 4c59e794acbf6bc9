"""Run directories: the resolved config first, then the time series, the figures and the metrics, each
written atomically, under a lock so two runs never write into one directory.

DIR/config.json       resolved RunConfig + seed, package version, git revision (written before the run)
DIR/config.toml       the same run as a config file: ``harvestvs run DIR/config.toml`` replays it bit for bit
DIR/trajectory.npz    the logged time series (``t``, ``y``, ``y_d``, ``tau``, ...)
DIR/figures/          figures drawn from the time series
DIR/metrics.json      the run's metrics (written last: its presence means the run completed)
DIR/.lock             held (``flock``) while a process writes the directory
"""

from __future__ import annotations

import dataclasses
import errno
import fcntl
import io
import json
import os
import subprocess
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

import harvestvs
from harvestvs.config import dump_toml, to_dict
from harvestvs.io import atomic_write_bytes
from harvestvs.trials.closed_loop import RunConfig, RunResult

RUN_FILES = ("config.json", "config.toml", "trajectory.npz", "metrics.json", "run.mp4")
SERIES_SHAPES: dict[str, tuple[int, ...]] = {
    "t": (),
    "y": (9,),
    "y_d": (9,),
    "tau": (6,),
    "cond_Q": (),
    "theta_norms": (3,),
}
"""Arrays ``trajectory.npz`` must hold, with their per-sample shape (what ``plot`` needs)."""


class RunDirError(ValueError):
    """A run directory that cannot be used or read, with the path in the message."""


class RunDirBusy(RunDirError):
    """Another process holds the run directory's lock."""


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return _jsonable(x.item())
    if isinstance(x, float) and not np.isfinite(x):
        return None  # JSON has no NaN or inf; metrics say undefined with null (and a flag beside it)
    return x


def git_revision() -> str | None:
    """The source checkout's revision, if the package runs from one (``+dirty`` when tracked files under ``src/``
    differ from it)."""
    try:
        root = Path(harvestvs.__file__).resolve().parents[2]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        rev = out.stdout.strip() or None if out.returncode == 0 else None
        if rev is not None:
            st = subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--", "src"],
                capture_output=True, text=True, timeout=5,
            )  # fmt: skip
            if st.returncode == 0 and st.stdout.strip():
                rev += "+dirty"
        return rev
    except (OSError, subprocess.SubprocessError):
        return None


def provenance() -> dict[str, Any]:
    """Where and when a result was made: the package version, the source revision (None outside a checkout), the UTC
    date, and the machine (CPU, cores, Python, numpy and MuJoCo versions)."""
    import datetime
    import os
    import platform

    import numpy as np

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import mujoco

        mj = mujoco.__version__
    except ImportError:  # pragma: no cover - a base dependency
        mj = None
    return {
        "harvestvs_version": harvestvs.__version__,
        "git_revision": git_revision(),
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}",
        "python": platform.python_version(),
        "numpy": np.__version__,
        "mujoco": mj,
    }


def write_json(path: Path, payload: Any) -> None:
    atomic_write_bytes(path, (json.dumps(_jsonable(payload), indent=2, allow_nan=False) + "\n").encode())


def prepare(out: Path) -> Path:
    """Make ``out`` a usable run directory before anything runs: a directory (created if missing), with
    no entry of the wrong kind where the run will write (``figures`` a file, ``metrics.json`` a folder).
    A stale ``metrics.json`` is removed so an unfinished run never looks complete."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except FileExistsError as err:
        raise RunDirError(f"{out}: a part of the path is a file, not a directory") from err
    except NotADirectoryError as err:
        raise RunDirError(f"{out}: a part of the path is a file, not a directory") from err
    if not os.access(out, os.W_OK | os.X_OK):
        raise RunDirError(f"{out}: not writable")
    for name in RUN_FILES:
        p = out / name
        if p.exists() and not p.is_file():
            raise RunDirError(f"{p}: exists and is not a file")
    if (out / "figures").exists() and not (out / "figures").is_dir():
        raise RunDirError(f"{out / 'figures'}: exists and is not a directory")
    (out / "metrics.json").unlink(missing_ok=True)
    return out


@contextmanager
def locked(out: Path) -> Iterator[Path]:
    """Hold an exclusive lock on run directory ``out`` (created if missing) for the duration of the block.

    A second process that tries meanwhile gets :class:`RunDirBusy` at once. The lock is an ``flock``
    on ``out/.lock``, so it goes away with the process, also after ``kill -9``.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as err:
        raise RunDirError(f"{out}: a part of the path is a file, not a directory") from err
    path = out / ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise RunDirBusy(
                f"{out}: in use by another harvestvs process (pid {holder}); wait for it to finish or use another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield out
    finally:
        os.close(fd)  # closing releases the lock


def write_config(out: Path, cfg: RunConfig, extra: dict[str, Any] | None = None) -> None:
    """``config.json`` (resolved config and provenance) and ``config.toml`` (replayable), before the run."""
    meta = {
        "harvestvs_version": harvestvs.__version__,
        "git_revision": git_revision(),
        "seed": cfg.seed,
        "scene_seed": cfg.scene_seed,
    }
    write_json(Path(out) / "config.json", {"meta": meta | (extra or {}), "run": cfg})
    header = f"# harvestvs {harvestvs.__version__}: replay with `harvestvs run {Path(out) / 'config.toml'} --out DIR`\n"
    atomic_write_bytes(Path(out) / "config.toml", (header + dump_toml(to_dict(cfg))).encode())


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``arrays`` as a compressed ``.npz`` at ``path``, written atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    atomic_write_bytes(Path(path), buf.getvalue())


def write_series(out: Path, result: RunResult) -> None:
    write_npz(Path(out) / "trajectory.npz", result.series)


def write_metrics(out: Path, result: RunResult) -> None:
    """``metrics.json``: the last file of a run; call it after everything else is safely written."""
    write_json(Path(out) / "metrics.json", result.metrics)


def write_result(out: Path, result: RunResult) -> None:
    """Time series, then metrics (metrics last)."""
    write_series(out, result)
    write_metrics(out, result)


def load_series(run_dir: Path) -> dict[str, np.ndarray]:
    """The time series of a run directory, checked: every array ``plot`` needs, with consistent shapes."""
    path = Path(run_dir) / "trajectory.npz"
    if not path.is_file():
        raise RunDirError(f"{path}: not found (is {run_dir} a finished run directory?)")
    try:
        with np.load(path, allow_pickle=False) as z:
            series = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise RunDirError(f"{path}: not a readable trajectory file ({type(err).__name__}: {err})") from err
    missing = [k for k in SERIES_SHAPES if k not in series]
    if missing:
        raise RunDirError(f"{path}: missing arrays {missing} (not a harvestvs trajectory file?)")
    n = len(series["t"]) if series["t"].ndim == 1 else -1
    if n < 1:
        raise RunDirError(f"{path}: 't' must be a non-empty 1-D array, got shape {series['t'].shape}")
    for k, shape in SERIES_SHAPES.items():
        a = series[k]
        if a.shape != (n, *shape) or not np.issubdtype(a.dtype, np.number):
            raise RunDirError(f"{path}: '{k}' has shape {a.shape} ({a.dtype}), expected {(n, *shape)} numbers")
    return series


def load_config(run_dir: Path) -> dict[str, Any]:
    """The ``config.json`` of a run directory (``{}`` if there is none), with a clear error when corrupt."""
    path = Path(run_dir) / "config.json"
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RunDirError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(data, dict) or not isinstance(data.get("run", {}), dict):
        raise RunDirError(f"{path}: not a harvestvs run config (no 'run' table)")
    return data


def load_run(run_dir: str | Path) -> RunResult:
    """The :class:`RunResult` of a finished run directory (``config.json``, ``trajectory.npz``, ``metrics.json``),
    with a clear :class:`~harvestvs.batches.rundir.RunDirError` when one is missing or corrupt."""
    from harvestvs.config import ConfigError, from_dict
    from harvestvs.trials.results import RunResult

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir}: not a directory")
    path = run_dir / "metrics.json"
    if not path.is_file():
        raise RunDirError(f"{path}: not found (the run did not finish, or {run_dir} is not a run directory)")
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise RunDirError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(metrics, dict):
        raise RunDirError(f"{path}: not a metrics table")
    data = load_config(run_dir)
    if "run" not in data:
        raise RunDirError(f"{run_dir / 'config.json'}: not found or without a 'run' table")
    try:
        cfg = from_dict(RunConfig, data["run"], where=str(run_dir / "config.json"))
    except ConfigError as err:
        raise RunDirError(str(err)) from err
    return RunResult(cfg, load_series(run_dir), metrics)
