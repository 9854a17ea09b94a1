"""The SITL's UDP edge (sitl/udp.py): which sources become API-port peers, on real sockets.

Each test binds a ``learn`` UdpLink on loopback, sends to it from client sockets, calls
``receive`` (what the SITL loop does when the socket is readable) and ``send`` (telemetry
out), and looks at who got the telemetry. The link's peer clock is injected.
"""

from __future__ import annotations

import select
import socket

import pytest

from firmware_model.mavlink import dialect, make_mav
from sitl.udp import MAX_PEERS, UdpLink, carries_mavlink

TELEMETRY = b"telemetry"


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def heartbeat_packet() -> bytes:
    hb = dialect.MAVLink_heartbeat_message(
        dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
    )
    return hb.pack(make_mav(255, 190))


@pytest.fixture
def link():
    clock = FakeClock()
    udp = UdpLink.bind("test API", "127.0.0.1", 0)
    udp.clock = clock
    yield udp, clock
    udp.close()


@pytest.fixture
def clients():
    socks: list[socket.socket] = []

    def make() -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        return s

    yield make
    for s in socks:
        s.close()


def deliver(udp: UdpLink, sender: socket.socket, data: bytes) -> None:
    """Send ``data`` to the link and let it receive it (waits on the socket, not a sleep)."""
    sender.sendto(data, ("127.0.0.1", udp.port))
    assert select.select([udp.sock], [], [], 2.0)[0], "datagram did not arrive"
    assert udp.receive() == [data]


def got_telemetry(sock: socket.socket, timeout_s: float) -> bool:
    if not select.select([sock], [], [], timeout_s)[0]:
        return False
    return sock.recv(100) == TELEMETRY


def address(sock: socket.socket) -> tuple[str, int]:
    return sock.getsockname()


def test_valid_mavlink_is_recognised_whatever_the_framing() -> None:
    packet = heartbeat_packet()
    assert carries_mavlink(packet) and carries_mavlink(b"junk" + packet)
    corrupt = bytearray(packet)
    corrupt[-1] ^= 0xFF
    for data in (b"", b"x", b"\xfd", b"\xfd" * 5000, packet[:-1], bytes(corrupt)):
        assert not carries_mavlink(data)


def test_row10_one_byte_datagrams_from_other_ports_do_not_evict_a_client(link, clients) -> None:
    udp, _ = link
    client = clients()
    deliver(udp, client, heartbeat_packet())
    for _ in range(4 * MAX_PEERS):  # far more sources than the table holds
        deliver(udp, clients(), b"\x00")
    assert udp.peers == [address(client)]
    assert udp.counters.not_mavlink == 4 * MAX_PEERS
    udp.send(TELEMETRY)
    assert got_telemetry(client, 2.0)


def test_the_least_recently_valid_peer_is_replaced_when_the_table_is_full(link, clients) -> None:
    udp, clock = link
    peers = [clients() for _ in range(MAX_PEERS)]
    for sock in peers:
        clock.t += 1.0
        deliver(udp, sock, heartbeat_packet())
    clock.t += 1.0
    deliver(udp, peers[0], heartbeat_packet())  # peers[0] is now the most recently valid
    newcomer = clients()
    deliver(udp, newcomer, heartbeat_packet())
    assert address(peers[1]) not in udp.peers  # the oldest valid one went
    assert address(peers[0]) in udp.peers and address(newcomer) in udp.peers
    assert len(udp.peers) == MAX_PEERS and udp.counters.peers_replaced == 1


def test_a_silent_peer_expires_and_gets_nothing(link, clients) -> None:
    udp, clock = link
    quiet, active = clients(), clients()
    deliver(udp, quiet, heartbeat_packet())
    clock.t += udp.peer_idle_s - 1.0
    deliver(udp, active, heartbeat_packet())
    udp.send(TELEMETRY)
    assert got_telemetry(quiet, 2.0) and got_telemetry(active, 2.0)
    clock.t += 1.0  # quiet: peer_idle_s without a valid packet
    deliver(udp, quiet, b"not mavlink")  # does not keep it
    udp.send(TELEMETRY)
    assert got_telemetry(active, 2.0)
    assert udp.peers == [address(active)] and udp.counters.peers_expired == 1
    assert not got_telemetry(quiet, 0.0)


def test_a_fixed_peer_link_learns_nobody(clients) -> None:
    gcs = clients()
    udp = UdpLink.bind("test GCS link", "127.0.0.1", 0, fixed_peer=address(gcs))
    try:
        deliver(udp, clients(), heartbeat_packet())
        assert udp.peers == []
        udp.send(TELEMETRY)
        assert got_telemetry(gcs, 2.0)
    finally:
        udp.close()
