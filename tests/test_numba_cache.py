"""numba's kernel cache follows every kernel source file, not only the caller's."""

from __future__ import annotations

import os
import time
from pathlib import Path

from numba.core import config

import firmware_model
from firmware_model import numba_cache


def _tree(tmp_path: Path) -> Path:
    for package in numba_cache.KERNEL_PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "kernel.py").write_text("x = 1\n")
    return tmp_path


def test_any_kernel_source_change_gives_a_new_folder(tmp_path: Path) -> None:
    root = _tree(tmp_path)
    before = numba_cache.sources_fingerprint(root)
    assert numba_cache.sources_fingerprint(root) == before
    callee = root / "firmware_model" / "kernel.py"
    callee.write_text("x = 22\n")  # another size
    assert numba_cache.sources_fingerprint(root) != before
    changed = numba_cache.sources_fingerprint(root)
    stat = callee.stat()
    os.utime(callee, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))  # touched only
    assert numba_cache.sources_fingerprint(root) != changed


def test_importing_the_package_points_numba_at_the_fingerprint_folder() -> None:
    folder = Path(config.CACHE_DIR)
    assert firmware_model is not None
    assert folder.is_dir()
    root = Path(numba_cache.__file__).resolve().parents[1]
    assert folder.name == numba_cache.sources_fingerprint(root)


def test_old_folders_are_pruned(tmp_path: Path, monkeypatch) -> None:
    for k in range(5):
        old = tmp_path / f"old{k}"
        old.mkdir()
        os.utime(old, (k, k))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)  # restored after the test
    folder = numba_cache.configure()
    assert folder is not None and folder.parent == tmp_path
    left = sorted(p.name for p in tmp_path.iterdir())
    assert folder.name in left and len(left) == numba_cache.KEEP
    assert {"old4", "old3"} <= set(left)


def test_folders_in_use_by_other_checkouts_are_kept(tmp_path: Path, monkeypatch) -> None:
    for k in range(3):
        old = tmp_path / f"old{k}"
        old.mkdir()
        os.utime(old, (k, k))
    for k in range(1, 4):  # other checkouts' processes compiling into them just now
        busy = tmp_path / f"busy{k}"
        busy.mkdir()
        os.utime(busy, (0, time.time() - 60.0 * k))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(config, "CACHE_DIR", config.CACHE_DIR)
    folder = numba_cache.configure()
    assert folder is not None
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {folder.name, "busy1", "busy2", "busy3"}  # beyond KEEP, but in use
