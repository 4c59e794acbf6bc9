"""A numba cache locator that files harvestvs' kernels by their path inside the package, not on disk.

numba's own locator for ``NUMBA_CACHE_DIR`` names each cache folder by a hash of the source file's absolute folder,
so a fresh clone, a wheel in another venv or a CI checkout never finds the machine code an earlier install of the
same sources compiled. The kernel sources are already checked by content (numba stamps each entry with the file's
sha256, and :mod:`harvestvs._numba_cache` names the whole cache by a hash of every kernel source), so the folder
can be the module's path in the package: the same sources compile once per machine. Functions outside the package
fall through to numba's locators. Imported by numba itself (``NUMBA_CACHE_LOCATOR_CLASSES``), when it first caches.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from numba.core import config
from numba.core.caching import UserProvidedCacheLocator

PACKAGE = Path(__file__).resolve().parent


class PackageCacheLocator(UserProvidedCacheLocator):
    """``NUMBA_CACHE_DIR/<folder of the module inside harvestvs>`` for a kernel of this package."""

    def __init__(self, py_func: Any, py_file: str) -> None:
        super().__init__(py_func, py_file)
        rel = Path(py_file).resolve().parent.relative_to(PACKAGE)
        self._cache_path = os.path.join(getattr(config, "CACHE_DIR"), "harvestvs", *rel.parts)  # noqa: B009

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> PackageCacheLocator | None:
        try:
            Path(py_file).resolve().relative_to(PACKAGE)
        except ValueError:
            return None  # not ours: numba's own locators decide
        return super().from_function(py_func, py_file)
