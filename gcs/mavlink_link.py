"""The GCS's MAVLink UDP socket: one bound port for the whole fleet, unicast replies.

Every vehicle sends its telemetry to the GCS port (14550 by default, QGroundControl's);
the GCS answers each vehicle at the address its packets come from (learnt by
:class:`gcs.vehicles.VehicleRegistry`). Outbound messages are encoded here, as system 255,
component 190 (MAV_COMP_ID_MISSIONPLANNER), with one sequence counter for the link.
Send errors are counted, never raised. An optional ``tap`` sees every datagram received and
every packet sent (e.g. :meth:`gcs.operator.tlog.TlogWriter.write_datagram`).

With a signing key (``ground_signing``) every packet is signed (link id 0: the GCS; the
operator uses 1 in ``formation gcs``/``demo`` and 2 + pid % 253 as a CLI process, so that
concurrent senders never share a stream) and signed packets are verified; unsigned ones
are accepted and counted, as MAVProxy's ``allow_unsigned`` does (docs/protocol.md,
"Signing"). The FCs are the ones that refuse unsigned input.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from firmware_model.mavlink import Message, dialect, encode, make_mav
from firmware_model.mavlink.signing import SigningKey, SigningState

Address = tuple[str, int]
Msg = Message

MAX_DATAGRAM = 65_507
GCS_LINK_ID = 0
VIEW_OPERATOR_LINK_ID = 1


def cli_link_id() -> int:
    """The signing link id of an operator CLI process: 2 + pid % 253 (2-254)."""
    return 2 + os.getpid() % 253


def ground_signing(key: SigningKey | None, link_id: int) -> SigningState | None:
    """The ground side's signing with ``key`` (None: none): the host clock, every unsigned
    packet accepted and counted."""
    if key is None:
        return None
    return SigningState(key, time.time, link_id=link_id, accept_unsigned=True)


RCVBUF_BYTES = 4 * 1024 * 1024


def bind_udp(name: str, host: str, port: int, rcvbuf_bytes: int = RCVBUF_BYTES) -> socket.socket:
    """A non-blocking UDP socket bound to ``host:port``; the error names the socket."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise OSError(exc.errno, f"{name}: cannot bind UDP {host}:{port}: {exc.strerror}") from None
    sock.setblocking(False)
    return sock


@dataclass
class LinkCounters:
    """Traffic of the MAVLink socket."""

    datagrams_in: int = 0
    bytes_in: int = 0
    datagrams_out: int = 0
    bytes_out: int = 0
    send_errors: int = 0


class MavlinkLink:
    """The bound MAVLink socket and the GCS's encoder."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 14550,
        sysid: int = 255,
        compid: int = dialect.MAV_COMP_ID_MISSIONPLANNER,
        tap: Callable[[bytes], None] | None = None,
        signing: SigningState | None = None,
    ) -> None:
        self.sock = bind_udp("GCS MAVLink", host, port)
        self.mav = make_mav(sysid, compid)
        self.signing = signing
        self.counters = LinkCounters()
        self.tap = tap

    @property
    def address(self) -> Address:
        """The bound (host, port)."""
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        """For selectors."""
        return self.sock.fileno()

    def receive(self, max_datagrams: int = 32) -> list[tuple[bytes, Address]]:
        """Up to ``max_datagrams`` waiting datagrams with their sources (non-blocking)."""
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionError:  # ICMP port unreachable from an earlier send
                continue
            self.counters.datagrams_in += 1
            self.counters.bytes_in += len(data)
            if self.tap is not None:
                self.tap(data)
            out.append((data, (str(addr[0]), int(addr[1]))))
        return out

    def encode(self, msg: Msg) -> bytes:
        """Pack one message as the GCS (advances the link's sequence number)."""
        packet = encode(msg, self.mav, self.signing)
        self.mav.seq = (self.mav.seq + 1) % 256
        return packet

    def send_bytes(self, packet: bytes, addr: Address) -> bool:
        """Send an encoded packet; False (and counted) on error."""
        try:
            self.sock.sendto(packet, addr)
        except OSError:
            self.counters.send_errors += 1
            return False
        self.counters.datagrams_out += 1
        self.counters.bytes_out += len(packet)
        if self.tap is not None:
            self.tap(packet)
        return True

    def send(self, msg: Msg, addr: Address) -> bool:
        """Encode and send one message to ``addr``."""
        return self.send_bytes(self.encode(msg), addr)

    def close(self) -> None:
        """Close the socket (the port is free again)."""
        self.sock.close()
