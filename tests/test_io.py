"""Atomic writes: complete files with normal permissions, nothing half-written left behind."""

from __future__ import annotations

import os
import stat

import pytest

from harvestvs.io import atomic_write_bytes


def test_atomic_write_leaves_a_readable_file_and_no_temporaries(tmp_path):
    p = tmp_path / "sub" / "x.json"
    atomic_write_bytes(p, b"{}")
    assert p.read_bytes() == b"{}"
    assert stat.S_IMODE(p.stat().st_mode) & 0o044  # group/other may read (subject to umask)
    assert [f.name for f in p.parent.iterdir()] == ["x.json"]


def test_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch):
    p = tmp_path / "m.json"
    atomic_write_bytes(p, b"old")

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(p, b"new")
    assert p.read_bytes() == b"old"
    assert [f.name for f in tmp_path.iterdir()] == ["m.json"]
