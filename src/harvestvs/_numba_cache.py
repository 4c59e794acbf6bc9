"""Numba's on-disk cache, keyed by the source of every compiled kernel.

numba's ``cache=True`` drops a function's cached machine code when *its own* file changes, not when a kernel it
calls from another file does: ``servo/_kernels.py`` compiles in ``robot/_kernels.py`` and ``camera.py``, so after
an edit of those the control step would go on running the old code. :func:`configure` points numba at a cache
directory named by a hash of every source file that defines kernels, so any edit starts a fresh cache (the first
run after it compiles, ~1 min). Set ``NUMBA_CACHE_DIR`` yourself to choose the directory (then this is off).
Inside it, :class:`harvestvs._numba_locator.PackageCacheLocator` files each kernel by its module's path in the package,
so another checkout or install of the same sources (a CI clone, the wheel in a fresh venv) reuses the machine code.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time
from pathlib import Path
from typing import TextIO

PACKAGE = Path(__file__).resolve().parent
LOCATORS = ",".join(
    ("harvestvs._numba_locator.PackageCacheLocator", "UserProvidedCacheLocator", "InTreeCacheLocator",
     "UserWideCacheLocator", "IPythonCacheLocator", "ZipCacheLocator")
)  # fmt: skip
"""numba's cache locators, this package's first (``NUMBA_CACHE_LOCATOR_CLASSES``; numba's order after it)."""
STALE_DAYS = 7.0
"""Cache directories of other kernel sources unused this long are removed."""


def kernel_digest(root: Path = PACKAGE) -> str:
    """A hash of every ``.py`` file under ``root`` that uses numba (their paths and contents)."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:
            h.update(path.relative_to(root).as_posix().encode() + b"\0" + text)
    return h.hexdigest()[:16]


def cache_root() -> Path:
    """Where harvestvs keeps its numba caches (``$XDG_CACHE_HOME/harvestvs``, else ``~/.cache/harvestvs``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "harvestvs"


def configure() -> Path | None:
    """Use ``cache_root()/numba-<kernel_digest()>`` as numba's cache (before any kernel module is imported) and this
    package's cache locator first (unless ``NUMBA_CACHE_LOCATOR_CLASSES`` is set); returns the cache, or None where
    ``NUMBA_CACHE_DIR`` was already set (the user's directory is used as it is)."""
    locators = os.environ.setdefault("NUMBA_CACHE_LOCATOR_CLASSES", LOCATORS)
    user_dir = bool(os.environ.get("NUMBA_CACHE_DIR"))
    path = cache_root() / f"numba-{kernel_digest()}"
    if not user_dir:
        os.environ["NUMBA_CACHE_DIR"] = str(path)
    if "numba" in sys.modules:  # imported before harvestvs: its config was read already
        from numba.core import config

        config.CACHE_LOCATOR_CLASSES = locators  # type: ignore[attr-defined]
        if not user_dir:
            config.CACHE_DIR = str(path)  # type: ignore[attr-defined]
    if user_dir:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
        os.utime(path)  # in use: not stale for another source's prune
    except OSError:
        pass  # numba falls back to no cache, with a warning
    _prune(path)
    return path


def is_cold(path: Path | None = None) -> bool:
    """Whether numba's cache (``path``, else ``NUMBA_CACHE_DIR``) holds no compiled kernel yet: the next run compiles
    them (about a minute on 2 cores), which :func:`announce` says in one line."""
    where = path or (Path(os.environ["NUMBA_CACHE_DIR"]) if os.environ.get("NUMBA_CACHE_DIR") else None)
    if where is None:
        return False
    try:
        return next(where.rglob("*.nbi"), None) is None
    except OSError:
        return True


def announce(stream: TextIO | None = None) -> bool:
    """One line on ``stream`` (stderr) when the kernels are about to be compiled; returns whether it said so."""
    if not is_cold():
        return False
    print(
        "harvestvs: compiling the numerical kernels once for this install (about a minute; "
        f"cached in {os.environ.get('NUMBA_CACHE_DIR')})",
        file=stream or sys.stderr,
        flush=True,
    )
    return True


def _prune(keep: Path) -> None:
    """Remove the caches of other kernel sources that were not used for ``STALE_DAYS``."""
    try:
        old = time.time() - STALE_DAYS * 86400
        for d in keep.parent.glob("numba-*"):
            if d != keep and d.is_dir() and d.stat().st_mtime < old:
                shutil.rmtree(d, ignore_errors=True)
    except OSError:
        pass
