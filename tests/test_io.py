"""Atomic outputs: a reader sees the old file or the complete new one, never a partial one."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from orcaform.io import atomic_path, atomic_save_npz, atomic_write_bytes, atomic_write_text


def test_write_creates_parents_and_replaces(tmp_path: Path):
    dest = tmp_path / "a" / "b" / "out.txt"
    atomic_write_text(dest, "one")
    atomic_write_text(dest, "two")
    assert dest.read_text() == "two"
    assert sorted(p.name for p in dest.parent.iterdir()) == ["out.txt"]  # no temp file left
    mode = stat.S_IMODE(dest.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask  # usual permissions, not mkstemp's 0600


def test_failure_keeps_the_old_file_and_leaves_no_temp(tmp_path: Path):
    dest = tmp_path / "out.bin"
    atomic_write_bytes(dest, b"old")
    with pytest.raises(RuntimeError), atomic_path(dest) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("writer died")
    assert dest.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]
    with pytest.raises(KeyboardInterrupt), atomic_path(dest) as tmp:
        raise KeyboardInterrupt
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_npz_bytes_are_reproducible(tmp_path: Path):
    a = np.arange(12.0).reshape(3, 2, 2)
    atomic_save_npz(tmp_path / "x.npz", positions=a, time=np.arange(3.0))
    atomic_save_npz(tmp_path / "y.npz", positions=a, time=np.arange(3.0))
    assert (tmp_path / "x.npz").read_bytes() == (tmp_path / "y.npz").read_bytes()
    with np.load(tmp_path / "x.npz") as z:
        np.testing.assert_array_equal(z["positions"], a)
