"""Where numba keeps its compiled kernels: a folder per version of the kernels' sources.

numba's on-disk cache (``cache=True``) is keyed on the *caller's* source file only: a
kernel compiled with another module's functions inlined (``advance_fleet`` calls the
estimator's kernels) keeps running the old code after that other module changed. So the
cache folder is chosen by a fingerprint of every source file of the packages that hold
compiled kernels (path, size and mtime, as numba itself stamps one file): any change to
any of them compiles afresh, into a new folder. Older folders are pruned: the newest
``KEEP`` stay (for switching between checkouts), and so does any folder written to within
``IN_USE_S`` (another checkout's process may be compiling into it right now: deleting it
under that process fails its cache writes).

``configure()`` runs when ``firmware_model`` is imported, before any kernel is compiled.
A user's ``NUMBA_CACHE_DIR`` is kept as the root (the fingerprint folder goes inside it).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from pathlib import Path

KERNEL_PACKAGES = ("firmware_model", "sitl")
"""The top-level packages whose modules define or call numba kernels."""
KEEP = 3
IN_USE_S = 3600.0
"""A cache folder modified this recently is never pruned."""


def sources_fingerprint(root: Path, packages: tuple[str, ...] = KERNEL_PACKAGES) -> str:
    """A short hash of (path, size, mtime) of every ``.py`` file of ``packages`` under root."""
    digest = hashlib.sha256()
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            stat = path.stat()
            digest.update(f"{path.relative_to(root)}:{stat.st_size}:{stat.st_mtime_ns};".encode())
    return digest.hexdigest()[:16]


def _default_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "formation-sitl" / "numba"


def cache_dir(root: Path | None = None) -> Path:
    """The folder for this version of the kernels (not created)."""
    source_root = Path(__file__).resolve().parents[1]
    user_root = os.environ.get("NUMBA_CACHE_DIR")
    base = root or (Path(user_root) if user_root else _default_root())
    return base / sources_fingerprint(source_root)


def _prune(folder: Path) -> None:
    siblings = [p for p in folder.parent.iterdir() if p.is_dir() and p != folder]
    siblings.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    in_use_after = time.time() - IN_USE_S
    for old in siblings[KEEP - 1 :]:
        if old.stat().st_mtime < in_use_after:
            shutil.rmtree(old, ignore_errors=True)


def configure() -> Path | None:
    """Point numba's cache at this version's folder; None if no folder can be written."""
    from numba.core import config

    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        _prune(folder)
    except OSError:
        return None  # read-only home: numba falls back to its own locations
    config.CACHE_DIR = str(folder)
    return folder
