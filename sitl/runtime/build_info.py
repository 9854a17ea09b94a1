"""The running software's version and git commit, for the FCs' AUTOPILOT_VERSION (I/O here,
at the edge: the FC software only formats what it is given)."""

from __future__ import annotations

import functools
import importlib.metadata
import subprocess
from pathlib import Path

from firmware_model.fc.telemetry import BuildInfo

PACKAGE = "formation-sitl"


@functools.cache
def build_info() -> BuildInfo:
    """The installed package's version and the commit of the checkout this code runs from
    (``git rev-parse HEAD``; "" outside a git checkout or without git)."""
    try:
        version = importlib.metadata.version(PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        version = BuildInfo().version
    try:
        done = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5.0,
            check=False,
        )
        git_hash = done.stdout.strip() if done.returncode == 0 else ""
    except (OSError, subprocess.SubprocessError):
        git_hash = ""
    return BuildInfo(version, git_hash)
