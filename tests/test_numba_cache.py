"""numba's cache is keyed by every kernel source (a kernel compiled into another file's never runs stale)."""

from __future__ import annotations

import os
import time

from numba.core import config

from harvestvs import _numba_cache as nc


def _tree(root, kernel="def f():\n    pass\n", other="x = 1\n"):
    (root / "pkg").mkdir(parents=True, exist_ok=True)
    (root / "pkg" / "_kernels.py").write_text("from numba import njit\n\n@njit(cache=True)\n" + kernel)
    (root / "pkg" / "plain.py").write_text(other)


def test_the_digest_follows_every_kernel_source_and_nothing_else(tmp_path):
    _tree(tmp_path)
    d0 = nc.kernel_digest(tmp_path)
    _tree(tmp_path, other="x = 2\n")
    assert nc.kernel_digest(tmp_path) == d0  # a file without kernels: same cache
    _tree(tmp_path, kernel="def f():\n    return 1\n")
    assert nc.kernel_digest(tmp_path) != d0  # a kernel edited: a fresh cache


def test_configure_keys_the_cache_dir_and_respects_a_users_choice(tmp_path, monkeypatch):
    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)  # restored after the test
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    stale, recent = tmp_path / "harvestvs" / "numba-old", tmp_path / "harvestvs" / "numba-recent"
    stale.mkdir(parents=True)
    recent.mkdir()
    old = time.time() - (nc.STALE_DAYS + 1) * 86400
    os.utime(stale, (old, old))
    path = nc.configure()
    assert path == tmp_path / "harvestvs" / f"numba-{nc.kernel_digest()}" and path.is_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == str(path) and config.CACHE_DIR == str(path)
    assert not stale.exists() and recent.exists()  # another source's cache, unused for a week, is removed
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert nc.configure() is None and os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")


def test_a_cold_cache_is_announced_in_one_line_and_a_warm_one_is_not(tmp_path, monkeypatch):
    import io

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    out = io.StringIO()
    assert nc.is_cold() and nc.announce(out)
    assert out.getvalue().count("\n") == 1 and "compiling" in out.getvalue() and str(tmp_path) in out.getvalue()
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "k.f-1.py311.nbi").write_bytes(b"")
    out = io.StringIO()
    assert not nc.is_cold() and not nc.announce(out) and out.getvalue() == ""


def test_the_package_locator_files_kernels_by_their_path_in_the_package(tmp_path, monkeypatch):
    """The cache folder of a harvestvs kernel is its module's folder inside the package (the same for a clone or a
    wheel elsewhere); a function outside the package is left to numba's locators; the locators are configured."""
    from harvestvs import _numba_locator
    from harvestvs.servo import _kernels

    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path))
    py_func = _kernels.adapt_packed.py_func
    loc = _numba_locator.PackageCacheLocator.from_function(py_func, py_func.__code__.co_filename)
    assert loc is not None and loc.get_cache_path() == str(tmp_path / "harvestvs" / "servo")
    outside = tmp_path / "mod.py"
    outside.write_text("def f():\n    pass\n")
    ns: dict = {}
    exec(compile(outside.read_text(), str(outside), "exec"), ns)
    assert _numba_locator.PackageCacheLocator.from_function(ns["f"], str(outside)) is None
    assert os.environ["NUMBA_CACHE_LOCATOR_CLASSES"].startswith("harvestvs._numba_locator.PackageCacheLocator")


def test_a_bad_key_stays_one_line_on_a_cold_cache(tmp_path, monkeypatch, capsys):
    """The compile is announced once the input is good: a mistyped key on a fresh install is still one line."""
    from harvestvs.cli import main

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # empty: cold
    assert main(["run", "--set", "gains.lamda=2", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown key 'gains.lamda'" in err and "compiling" not in err
