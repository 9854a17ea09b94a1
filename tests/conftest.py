"""Shared fixtures of the test suite, and a guard on the process's global state.

The test doubles are the installed package's public ones (``formation_sitl.testing``, so the
suite exercises what other projects use): ``endpoint`` (the one fake vehicle, under a real
FC endpoint, with a byte-level GCS), ``fake_fleet`` (fake vehicles on the wire),
``vicon_feed`` (a Vicon stream), ``gcs_process`` (a GCS in a thread or subprocess) and the
SITL fleet behind tests/sitl_harness.py (a thin shim with the suite's older names).
The fixtures below make them and always close them:

* ``fc`` -> ``(endpoint, vehicle, gcs)``: an FC past BOOT on the fake vehicle, its flash
  in ``tmp_path``; ``make_fc(**kwargs)`` the same for other arguments (not booted).
* ``fake_fleet(gcs_port, sysids, ack_commands=...)``: a ``FakeFleet``, closed afterwards.
* ``gcs_ports`` -> ``(mavlink_port, vicon_port)``, both free; ``gcs_runner(config)``: a
  ``GroundStation`` serving in a thread until the test ends.
* ``sitl_runner(*args, vehicles=5)``: a SITL subprocess, stopped (and checked to exit
  cleanly) when the test ends unless the test stopped it.

The suite never sees the user's configuration: ``XDG_CONFIG_HOME`` is a temporary
directory for the whole session (the signing key the lab creates on first use goes there)
and ``FORMATION_SIGNING_KEY`` is unset. A SITL from ``sitl_runner``/``running_sitl`` runs
``--unsigned`` unless the test passes a signing option.

``guard_global_state`` (autouse) fails a test that leaves the process changed for the tests
after it: the environment, the working directory, the SIGINT/SIGTERM handlers, the default
socket timeout, numpy's error handling, the root logger, the numba cache directory, the
websockets function the web view patches (python-control's conftest does the same for its
defaults).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import websockets.asyncio.server as ws_server
from sitl_harness import SitlHandle, running_sitl

from formation_sitl.testing.endpoint import FcStack, booted
from formation_sitl.testing.endpoint import make_fc as _make_fc
from formation_sitl.testing.fake_fleet import FakeFleet
from formation_sitl.testing.gcs_process import GcsRunner, running_gcs
from formation_sitl.testing.gcs_process import gcs_ports as _gcs_ports


def pytest_configure(config: pytest.Config) -> None:
    """The session's own config folder (before any test: the guard sees it as given)."""
    os.environ["XDG_CONFIG_HOME"] = tempfile.mkdtemp(prefix="formation-test-config-")
    os.environ.pop("FORMATION_SIGNING_KEY", None)


NOT_THE_TESTS = ("PYTEST_CURRENT_TEST", "MAVLINK20")
"""Variables other code sets: pytest per phase, and pymavlink's mavutil on the first
MAVLink 2 byte a connection receives (its process-wide switch to the v2 dialects)."""


def _global_state() -> dict[str, object]:
    from numba.core import config as numba_config

    root = logging.getLogger()
    return {
        "environment": {k: v for k, v in os.environ.items() if k not in NOT_THE_TESTS},
        "working directory": os.getcwd(),
        "SIGINT handler": signal.getsignal(signal.SIGINT),
        "SIGTERM handler": signal.getsignal(signal.SIGTERM),
        "default socket timeout": socket.getdefaulttimeout(),
        "numpy error handling": np.geterr(),
        "root logger": (root.level, list(root.handlers)),
        "numba cache directory": numba_config.CACHE_DIR,
        "websockets serve": ws_server.serve,
    }


@pytest.fixture(autouse=True)
def guard_global_state() -> Iterator[None]:
    """Fail the test that changes the process's global state (and restore it)."""
    before = _global_state()
    yield
    after = _global_state()
    changed = [key for key in before if after[key] != before[key]]
    if changed:
        kept = {k: os.environ[k] for k in NOT_THE_TESTS if k in os.environ}
        os.environ.clear()
        os.environ.update(before["environment"])  # type: ignore[arg-type]
        os.environ.update(kept)
        os.chdir(before["working directory"])  # type: ignore[arg-type]
        signal.signal(signal.SIGINT, before["SIGINT handler"])  # type: ignore[arg-type]
        signal.signal(signal.SIGTERM, before["SIGTERM handler"])  # type: ignore[arg-type]
        pytest.fail(f"the test changed the process's global state: {', '.join(changed)}")


# ---------------------------------------------------------------- the flight controller


@pytest.fixture
def fc(tmp_path: Path) -> FcStack:
    """An FC endpoint past BOOT on the fake vehicle (flash files in ``tmp_path``)."""
    return booted(tmp_path)


@pytest.fixture
def make_fc(
    tmp_path: Path,
) -> Callable[..., FcStack]:
    """``make_fc(flash=tmp_path, sysid=1, **endpoint_kwargs)``: a new, not booted FC."""

    def make(flash: object = None, sysid: int = 1, **kwargs: object) -> FcStack:
        return _make_fc(tmp_path if flash is None else flash, sysid, **kwargs)  # type: ignore[arg-type]

    return make


# ---------------------------------------------------------------- the ground station


@pytest.fixture
def gcs_ports() -> tuple[int, int]:
    """(MAVLink port, Vicon port) of a GCS, both free."""
    return _gcs_ports()


@pytest.fixture
def fake_fleet() -> Iterator[Callable[..., FakeFleet]]:
    """``fake_fleet(gcs_port, sysids=(1..5), ack_commands=False)``: closed at the end."""
    fleets: list[FakeFleet] = []

    def make(gcs_port: int | None, *args: object, **kwargs: object) -> FakeFleet:
        fleet = FakeFleet(gcs_port, *args, **kwargs)  # type: ignore[arg-type]
        fleets.append(fleet)
        return fleet

    yield make
    for fleet in fleets:
        fleet.close()


@pytest.fixture
def gcs_runner() -> Iterator[GcsRunner]:
    """``gcs_runner(config)``: a GroundStation serving in a thread until the test ends."""
    with contextlib.ExitStack() as stack:
        yield lambda config: stack.enter_context(running_gcs(config))


# ---------------------------------------------------------------- the SITL


@pytest.fixture
def sitl_runner(tmp_path: Path) -> Iterator[Callable[..., SitlHandle]]:
    """``sitl_runner(*args, vehicles=5, flash_dir=None)``: a SITL subprocess until the test
    ends (it must then exit with code 0); ``handle.stop()`` stops it earlier."""
    with contextlib.ExitStack() as stack:
        yield lambda *args, **kwargs: stack.enter_context(running_sitl(tmp_path, *args, **kwargs))
