"""Free UDP port blocks that parallel test processes never share.

A fleet needs a block of consecutive ports (``FleetPorts``). :func:`reserve_ports` finds
one that (a) no other formation-sitl fixture on this machine holds and (b) nothing else has
bound:

* The search runs over ``PORT_RANGE`` (20000-32767: below Linux's ephemeral range
  32768-60999, so the ports the kernel hands to ``bind(port 0)`` - pymavlink's and MAVSDK's
  client sockets, the GCS's - never land in a block between its check and the SITL's bind).
  ``FORMATION_SITL_PORTS=LOW-HIGH`` sets another range.
* The range is cut into chunks of ``CHUNK_PORTS``; a block takes whole chunks and holds an
  exclusive ``flock`` on one lock file per chunk (in ``$TMPDIR/formation-sitl-ports-UID``)
  for as long as the block lives. The kernel drops the locks when the process dies, even
  by SIGKILL, so a crashed test run leaves nothing reserved.
* Each pytest-xdist worker (``PYTEST_XDIST_WORKER`` gwN of ``PYTEST_XDIST_WORKER_COUNT``)
  starts its search in its own slice of the range, so workers do not even contend for
  the same lock files; the locks make the choice safe whatever the start.
* Every port of a candidate block is then bound once (UDP, on 127.0.0.1) to prove it free.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

CHUNK_PORTS = 16
PORT_RANGE = (20000, 32768)  # [low, high)
RANGE_VARIABLE = "FORMATION_SITL_PORTS"


class NoFreePortsError(RuntimeError):
    """No block of free ports was found in the range."""


class PortsStillBoundError(AssertionError):
    """A teardown found a port of the fleet still bound."""


def port_range() -> tuple[int, int]:
    """The search range ``[low, high)``: ``$FORMATION_SITL_PORTS`` (``LOW-HIGH``) or the default."""
    text = os.environ.get(RANGE_VARIABLE, "").strip()
    if not text:
        return PORT_RANGE
    low_text, sep, high_text = text.partition("-")
    if not (sep and low_text.isdigit() and high_text.isdigit()):
        raise ValueError(f"{RANGE_VARIABLE}={text!r}: expected LOW-HIGH, e.g. 20000-32767")
    low, high = int(low_text), int(high_text)
    if not 1024 <= low < high <= 65535 or high - low + 1 < CHUNK_PORTS:
        raise ValueError(
            f"{RANGE_VARIABLE}={text!r}: need 1024 <= LOW < HIGH <= 65535 and at least "
            f"{CHUNK_PORTS} ports"
        )
    return low, high + 1


def worker_slot() -> tuple[int, int]:
    """(index, count) of this pytest-xdist worker; (0, 1) outside xdist."""
    name = os.environ.get("PYTEST_XDIST_WORKER", "")
    count_text = os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")
    index = int(name[2:]) if name.startswith("gw") and name[2:].isdigit() else 0
    count = int(count_text) if count_text.isdigit() and int(count_text) > 0 else 1
    return index % count, count


def udp_port_free(port: int, host: str = "127.0.0.1") -> bool:
    """True if ``host:port`` can be bound for UDP right now."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError:
        return False
    finally:
        sock.close()
    return True


def _lock_dir() -> Path:
    path = Path(tempfile.gettempdir()) / f"formation-sitl-ports-{os.getuid()}"
    path.mkdir(mode=0o700, exist_ok=True)
    return path


@dataclass
class PortBlock:
    """``count`` consecutive ports from ``base``, reserved until :meth:`release`."""

    base: int
    count: int
    _locks: list[int] = field(default_factory=list, repr=False)

    @property
    def ports(self) -> range:
        return range(self.base, self.base + self.count)

    def bound_ports(self) -> list[int]:
        """The ports of the block that something still has bound (UDP)."""
        return [port for port in self.ports if not udp_port_free(port)]

    def release(self) -> None:
        """Give the block back (idempotent)."""
        for fd in self._locks:
            with contextlib.suppress(OSError):
                os.close(fd)  # (closing drops the flock)
        self._locks = []


def _lock_chunks(first: int, chunks: int, low: int, lock_dir: Path) -> list[int] | None:
    fds: list[int] = []
    for k in range(chunks):
        base = low + (first + k) * CHUNK_PORTS
        fd = os.open(lock_dir / f"{base}.lock", os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            for held in fds:
                os.close(held)
            return None
        fds.append(fd)
    return fds


def reserve_ports(count: int) -> PortBlock:
    """A block of ``count`` consecutive free UDP ports, held for this process (module doc)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    low, high = port_range()
    total = (high - low) // CHUNK_PORTS
    chunks = -(-count // CHUNK_PORTS)
    if chunks > total:
        raise NoFreePortsError(f"{count} ports do not fit in {low}-{high - 1}")
    index, workers = worker_slot()
    start = index * total // workers + os.getpid() % max(1, total // workers)
    lock_dir = _lock_dir()
    for step in range(total):
        first = (start + step) % total
        if first + chunks > total:
            continue
        fds = _lock_chunks(first, chunks, low, lock_dir)
        if fds is None:
            continue
        block = PortBlock(low + first * CHUNK_PORTS, count, fds)
        if not block.bound_ports():
            return block
        block.release()
    raise NoFreePortsError(f"no {count} free consecutive UDP ports in {low}-{high - 1}")
