"""UDP edges of the SITL: one MAVLink link per socket, with its remote peers.

A ``UdpLink`` is a non-blocking socket bound to a local port. ``fixed_peer`` links (the
GCS link) always send to one address; ``learn`` links (the API ports) answer the peers that
talk MAVLink to them, as PX4's SITL answers whoever sends to it, so any tool can connect to
14540 + i.

Peer table of a ``learn`` link (docs/sitl.md, "API-port peers"): a source becomes a peer
only with a datagram that holds a valid MAVLink packet (a known message id with a good CRC,
:func:`carries_mavlink`); every such datagram refreshes its ``last valid`` time. At most
``max_peers`` (8) peers: a new one replaces the peer whose last valid packet is the oldest;
a peer without a valid packet for ``peer_idle_s`` (30 s of wall time) is dropped. Datagrams
that are not MAVLink still go on to the FC (which counts and drops them) but never make or
keep a peer, so one-byte datagrams from other ports cannot push a client out.

Signing (docs/protocol.md section 9): a datagram from a source off this host (not
127.0.0.0/8) that holds an *unsigned* SETUP_SIGNING is dropped here and counted
(``remote_setup_refused``): an FC takes its first key over loopback only (a SITL bound
beyond loopback with ``--host``); a later key must be signed with the current one anyway.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware_model.mavlink import dialect
from sitl.links.medium import split_frames

Address = tuple[str, int]

MAX_DATAGRAM = 65_507
MAX_PEERS = 8
PEER_IDLE_S = 30.0
MAX_MAGIC_PROBES = 64
"""Start bytes :func:`carries_mavlink` tries per datagram (a datagram of 0xFD is cheap)."""
_V1_MAGIC, _V2_MAGIC = 0xFE, 0xFD
_SIGNATURE_LEN = 13
_SETUP_SIGNING = dialect.MAVLINK_MSG_ID_SETUP_SIGNING


def holds_unsigned_setup_signing(data: bytes) -> bool:
    """A MAVLink 2 frame of the datagram is an unsigned SETUP_SIGNING (MAVLink 1 cannot
    carry it: its ids end at 255)."""
    return any(
        len(frame) >= 10
        and frame[0] == _V2_MAGIC
        and not frame[2] & dialect.MAVLINK_IFLAG_SIGNED
        and frame[7] | frame[8] << 8 | frame[9] << 16 == _SETUP_SIGNING
        for frame in split_frames(data)
    )


def _loopback(addr: Address) -> bool:
    return str(addr[0]).startswith("127.")


def _frame_ok(data: bytes, pos: int) -> bool:
    """A whole MAVLink 1 or 2 packet with a known id and a good CRC starts at ``pos``."""
    end = len(data)
    if data[pos] == _V2_MAGIC:
        if pos + 12 > end:
            return False
        length, incompat = data[pos + 1], data[pos + 2]
        msg_id = data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16
        body_end = pos + 10 + length
        signed = _SIGNATURE_LEN if incompat & dialect.MAVLINK_IFLAG_SIGNED else 0
    else:
        if pos + 8 > end:
            return False
        length, msg_id = data[pos + 1], data[pos + 5]
        body_end = pos + 6 + length
        signed = 0
    msgtype = dialect.mavlink_map.get(msg_id)
    if msgtype is None or body_end + 2 + signed > end:
        return False
    crc = dialect.x25crc(data[pos + 1 : body_end])
    crc.accumulate(bytes((msgtype.crc_extra,)))
    return crc.crc == data[body_end] | data[body_end + 1] << 8


def carries_mavlink(data: bytes) -> bool:
    """True if the datagram holds at least one valid MAVLink packet (known id, good CRC)."""
    pos = 0
    for _ in range(MAX_MAGIC_PROBES):
        v2, v1 = data.find(_V2_MAGIC, pos), data.find(_V1_MAGIC, pos)
        starts = [p for p in (v1, v2) if p >= 0]
        if not starts:
            return False
        pos = min(starts)
        if _frame_ok(data, pos):
            return True
        pos += 1
    return False


@dataclass
class LinkCounters:
    """Traffic of one UDP link."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    send_errors: int = 0
    not_mavlink: int = 0
    remote_setup_refused: int = 0
    """Unsigned SETUP_SIGNING from a source off this host: dropped (module docstring)."""
    """Datagrams (on a ``learn`` link) without a valid MAVLink packet: no peer learnt."""
    peers_replaced: int = 0
    peers_expired: int = 0


@dataclass
class UdpLink:
    """A bound non-blocking UDP socket and where its outbound datagrams go."""

    name: str
    sock: socket.socket
    fixed_peer: Address | None = None
    counters: LinkCounters = field(default_factory=LinkCounters)
    max_peers: int = MAX_PEERS
    peer_idle_s: float = PEER_IDLE_S
    clock: Callable[[], float] = time.monotonic
    """Wall clock of the peers' idle times (the clients live in wall time)."""
    last_valid_s: dict[Address, float] = field(default_factory=dict)
    """Learnt peers -> wall time of their newest valid MAVLink datagram (oldest first)."""

    @classmethod
    def bind(cls, name: str, host: str, port: int, fixed_peer: Address | None = None) -> UdpLink:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise OSError(
                exc.errno, f"{name}: cannot bind UDP {host}:{port}: {exc.strerror}"
            ) from None
        sock.setblocking(False)
        return cls(name, sock, fixed_peer)

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    @property
    def peers(self) -> list[Address]:
        """The learnt peers, least recently valid first."""
        return list(self.last_valid_s)

    def receive(self) -> list[bytes]:
        """Every datagram waiting on the socket; learns the senders of ``learn`` links."""
        out: list[bytes] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return out
            except ConnectionError:  # an ICMP port-unreachable from an earlier send
                continue
            self.counters.datagrams_in += 1
            self.counters.bytes_in += len(data)
            if not _loopback(addr) and holds_unsigned_setup_signing(data):
                self.counters.remote_setup_refused += 1
                continue
            if self.fixed_peer is None:
                self._learn(addr, data)
            out.append(data)

    def _learn(self, addr: Address, data: bytes) -> None:
        """The peer-table rule (module docstring) for one datagram from ``addr``."""
        if not carries_mavlink(data):
            self.counters.not_mavlink += 1
            return
        table = self.last_valid_s
        table.pop(addr, None)
        if len(table) >= self.max_peers:
            del table[next(iter(table))]  # the least recently valid
            self.counters.peers_replaced += 1
        table[addr] = self.clock()

    def _expire(self) -> None:
        limit = self.clock() - self.peer_idle_s
        table = self.last_valid_s
        while table:
            addr, last = next(iter(table.items()))
            if last > limit:
                return
            del table[addr]
            self.counters.peers_expired += 1

    def send(self, data: bytes) -> None:
        """Send to the fixed peer or to every learnt peer; errors are counted, not raised."""
        if self.fixed_peer is not None:
            targets = [self.fixed_peer]
        else:
            self._expire()
            targets = list(self.last_valid_s)
        for addr in targets:
            try:
                self.sock.sendto(data, addr)
                self.counters.datagrams_out += 1
                self.counters.bytes_out += len(data)
            except OSError:
                self.counters.send_errors += 1

    def close(self) -> None:
        self.sock.close()
