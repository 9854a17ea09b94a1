"""Telemetry logs (.tlog): every MAVLink packet with the wall time it was sent or received.

The format is MAVProxy's and QGroundControl's, as pymavlink's ``mavlogdump`` reads it: per
packet an 8-byte big-endian unsigned timestamp in microseconds since the Unix epoch, then
the raw packet (MAVLink 1 or 2, signature included). A UDP datagram from an ESP32 bridge can
carry several packets, so datagrams are split and every packet gets its own record.

:class:`TlogWriter` is the tap (the clock is an argument: wall time by default);
:func:`read_tlog` yields the records back and :func:`replay_tlog` feeds them into a
:class:`gcs.vehicles.VehicleRegistry` to rebuild the vehicle states that were recorded.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from gcs.vehicles import VehicleRegistry

STAMP = struct.Struct(">Q")
MAVLINK2_STX = 0xFD
MAVLINK1_STX = 0xFE
MAVLINK2_SIGNED = 0x01
REPLAY_ADDRESS = ("tlog", 0)
"""Peer address of every replayed packet (a .tlog does not record addresses)."""


def packet_length(data: bytes | bytearray, start: int) -> int:
    """Length of the MAVLink packet starting at ``start`` (0 if no packet starts there)."""
    if start >= len(data):
        return 0
    stx = data[start]
    if stx == MAVLINK2_STX and start + 3 <= len(data):
        signed = data[start + 2] & MAVLINK2_SIGNED
        return 12 + data[start + 1] + (13 if signed else 0)
    if stx == MAVLINK1_STX and start + 2 <= len(data):
        return 8 + data[start + 1]
    return 0


def split_packets(data: bytes | bytearray) -> list[bytes]:
    """The whole MAVLink packets of a datagram, in order; bytes between packets and a
    truncated last packet are dropped (the registry counts them when it parses)."""
    out = []
    i = 0
    while i < len(data):
        n = packet_length(data, i)
        if n == 0:
            i += 1
            continue
        if i + n > len(data):
            break
        out.append(bytes(data[i : i + n]))
        i += n
    return out


class TlogWriter:
    """Appends records to a .tlog file; ``write_datagram`` is the tap to hand to a link."""

    def __init__(self, path: Path | str, clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._clock = clock
        self.packets = 0

    def write_datagram(self, data: bytes | bytearray, t_s: float | None = None) -> None:
        """Record every packet of one datagram at ``t_s`` (default: the clock, now)."""
        if self._file is None:
            return
        stamp = STAMP.pack(max(0, round((self._clock() if t_s is None else t_s) * 1e6)))
        for packet in split_packets(data):
            self._file.write(stamp + packet)
            self.packets += 1

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None


@dataclass(frozen=True)
class TlogRecord:
    """One packet of a .tlog and its wall time (s since the epoch)."""

    t_s: float
    packet: bytes


def read_tlog(path: Path | str) -> Iterator[TlogRecord]:
    """The records of a .tlog in file order. A truncated last record ends the iteration;
    a record that is not a MAVLink packet raises ValueError naming the file offset."""
    data = Path(path).read_bytes()
    i = 0
    while i + STAMP.size < len(data):
        (stamp_us,) = STAMP.unpack_from(data, i)
        start = i + STAMP.size
        n = packet_length(data, start)
        if n == 0:
            raise ValueError(
                f"{path}: offset {start}: not a MAVLink packet (byte {data[start]:#x})"
            )
        if start + n > len(data):
            return
        yield TlogRecord(stamp_us * 1e-6, data[start : start + n])
        i = start + n


@dataclass
class ReplayResult:
    """What :func:`replay_tlog` rebuilt."""

    registry: VehicleRegistry
    packets: int = 0
    first_s: float | None = None
    last_s: float | None = None
    sources: dict[int, int] = field(default_factory=dict)
    """Packets per source system id (the GCS's own included)."""

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_s is None or self.last_s is None else self.last_s - self.first_s

    @property
    def now_s(self) -> float:
        """Registry time of the last replayed packet (0 = the first record)."""
        return self.duration_s


def replay_tlog(
    path: Path | str,
    registry: VehicleRegistry | None = None,
    until_s: float | None = None,
) -> ReplayResult:
    """Feed every packet of a .tlog (up to ``until_s`` s after its first record) into a
    registry, as if it had just arrived; registry time is seconds since the first record.
    Packets of the registry's own system id (what the GCS sent) are counted and skipped by
    the registry itself."""
    reg = registry if registry is not None else VehicleRegistry()
    result = ReplayResult(reg)
    for record in read_tlog(path):
        if result.first_s is None:
            result.first_s = record.t_s
        rel = record.t_s - result.first_s
        if until_s is not None and rel > until_s:
            break
        result.last_s = record.t_s
        result.packets += 1
        if len(record.packet) > 5:
            src = record.packet[5] if record.packet[0] == MAVLINK2_STX else record.packet[3]
            result.sources[src] = result.sources.get(src, 0) + 1
        reg.handle_datagram(record.packet, REPLAY_ADDRESS, rel, record.t_s)
    return result
