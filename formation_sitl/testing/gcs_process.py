"""The project's ground station inside a test: in a thread, or as a ``formation gcs``
subprocess, on ports reserved for the test."""

from __future__ import annotations

import collections
import contextlib
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator

from formation_sitl.testing.ports import PortBlock, reserve_ports
from gcs.app import GcsConfig, GroundStation

HELD_BLOCKS = 64
_held: collections.deque[PortBlock] = collections.deque()  # the last blocks stay reserved


GcsRunner = Callable[[GcsConfig], GroundStation]
"""The ``gcs_runner`` fixture: a GroundStation serving in a thread until the test ends."""


def gcs_ports() -> tuple[int, int]:
    """(MAVLink port, Vicon port), both free and reserved for this process."""
    block = reserve_ports(2)
    _held.append(block)
    if len(_held) > HELD_BLOCKS:
        _held.popleft().release()
    return block.base, block.base + 1


@contextlib.contextmanager
def running_gcs(config: GcsConfig) -> Iterator[GroundStation]:
    """A GroundStation serving in a thread for the duration of the block."""
    gcs = GroundStation(config)
    stop = threading.Event()
    thread = threading.Thread(target=gcs.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield gcs
    finally:
        stop.set()
        thread.join(10.0)
        gcs.close()
        assert not thread.is_alive(), "the GCS loop did not stop"


GCS_COMMAND = [sys.executable, "-m", "formation_cli.main", "gcs"]
GCS_READY_TIMEOUT_S = 60.0


def start_gcs_process(*args: str) -> tuple[subprocess.Popen, list[str]]:
    """``formation gcs ARGS`` as a subprocess, returned once it printed its ready line; its
    output lines keep arriving in the returned list."""
    proc = subprocess.Popen(
        [*GCS_COMMAND, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line.rstrip())
            if line.startswith("GCS ready"):
                ready.set()
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(GCS_READY_TIMEOUT_S) or proc.poll() is not None:
        proc.kill()
        raise AssertionError("GCS did not start:\n" + "\n".join(lines))
    return proc, lines
