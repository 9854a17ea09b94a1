"""Issue 12, part 1, over real sockets: rows 6, 7, 10, 11 and 17 (the SITL runtime's and the
ground station's network side), and part 3's Vicon sender on loopback.

Rows 6 and 10 run against a real SITL subprocess (``sitl_harness``); rows 7, 11 and 17
against a real ``GroundStation`` in a thread with fake vehicles and a Vicon feeder on
loopback (``formation_sitl.testing.fake_fleet``). Every wait is on received packets or
counters, with a timeout.
"""

from __future__ import annotations

import asyncio
import json
import os
import select
import socket
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from mav_client import MavClient
from sitl_harness import free_port_block, running_sitl

from firmware_model.mavlink import dialect, make_mav
from formation_sitl.testing.fake_fleet import FakeFleet
from formation_sitl.testing.gcs_process import GcsRunner
from formation_sitl.testing.vicon_feed import feed_vicon
from gcs.app import GcsConfig
from sitl.mocap.vicon import encode_object_stream

# --------------------------------------------------------------------------- SITL: rows 6, 10


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("hardening")
    base = free_port_block(2)
    vicon_port, control_port = base, base + 1
    vicon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vicon.bind(("127.0.0.1", vicon_port))
    args = ["--scenario", "lab", "--vicon-port", str(vicon_port), "--control-port"]
    try:
        with running_sitl(tmp, *args, str(control_port)) as handle:
            yield handle, control_port, vicon
    finally:
        vicon.close()


def control_request(port: int, payload: bytes, timeout_s: float = 5.0) -> dict:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(timeout_s)
    try:
        sock.sendto(payload, ("127.0.0.1", port))
        return json.loads(sock.recvfrom(65535)[0])  # strict: the reply itself is valid JSON
    finally:
        sock.close()


def test_row6_control_request_with_nan_id_gets_an_error_reply(sitl) -> None:
    handle, port, _ = sitl
    reply = control_request(port, b'{"id": NaN, "cmd": "status"}')
    assert reply == {"id": None, "ok": False, "error": reply["error"]}
    assert "NaN" in reply["error"]
    assert handle.process.poll() is None
    assert control_request(port, b'{"id": 1, "cmd": "status"}')["ok"] is True


@pytest.mark.parametrize(
    ("payload", "expected"),
    [
        (b'{"id": Infinity, "cmd": "status"}', "Infinity is not a number"),
        (b'{"id": 2, "cmd": "wind", "scale": -Infinity}', "-Infinity is not a number"),
        (b'{"id": 1e400, "cmd": "status"}', "outside the float range"),
        (b'{"id": 3, "cmd": "wind", "scale": 3.4e38}', "scale must be a number in [0, 10]"),
        (b'{"id": 4, "cmd": "link_down", "vehicle": 9223372036854775808}', "vehicle must be"),
        (b'{"id": ' + b"9" * 5000 + b', "cmd": "status"}', "not a JSON request"),
        (b"[" * 3000 + b"]" * 3000, "not a JSON request"),
        (b'{"id": [1, 2], "cmd": "status"}', "id must be null"),
        (b'{"id": "' + b"x" * 200 + b'", "cmd": "status"}', "id must be null"),
        (b'{"id": 5, "cmd": ["status"]}', "unknown cmd"),
        (b'{"id": 6, "cmd": "camera", "name": {"a": 1}}', "name must be a camera name"),
        (b"\xff\xfe", "not a JSON request"),
    ],
)
def test_row6_absurd_control_requests_are_refused_and_the_sitl_keeps_serving(
    sitl, payload: bytes, expected: str
) -> None:
    handle, port, _ = sitl
    reply = control_request(port, payload)
    assert reply["ok"] is False and expected in reply["error"], reply
    assert handle.process.poll() is None
    status = control_request(port, b'{"id": "after", "cmd": "status"}')
    assert status["ok"] is True and status["id"] == "after"
    assert status["result"]["wind_scale"] == pytest.approx(0.025)  # nothing changed


def test_row10_one_byte_datagrams_do_not_evict_a_client_of_a_running_sitl(sitl) -> None:
    handle, _, _ = sitl
    client = MavClient(handle.api_port(1))
    flooders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(32)]
    try:
        client.heartbeat()
        client.wait("HEARTBEAT", 10.0, lambda m: m.get_srcSystem() == 1)
        for s in flooders:  # 4x the peer table, the attack of row 10 many times over
            s.bind(("127.0.0.1", 0))
            s.sendto(b"\x00", ("127.0.0.1", handle.api_port(1)))
        client.inbox.clear()
        for _ in range(2):  # telemetry still comes (the FC's heartbeat is 1 Hz)
            client.wait("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1)
        readable, _, _ = select.select(flooders, [], [], 0.0)
        assert readable == []  # none of them became a peer
    finally:
        client.close()
        for s in flooders:
            s.close()


def _udp_sockets_of(pid: int) -> list[tuple[str, int]]:
    """(local address, port) of every IPv4 UDP socket the process holds (Linux /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        target = os.readlink(fd) if fd.is_symlink() else ""
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            hex_addr, hex_port = fields[1].split(":")
            addr = socket.inet_ntoa(bytes.fromhex(hex_addr)[::-1])
            out.append((addr, int(hex_port, 16)))
    return out


def test_every_sitl_socket_including_the_vicon_sender_binds_loopback(sitl) -> None:
    handle, control_port, vicon = sitl
    vicon.settimeout(10.0)
    _, sender = vicon.recvfrom(65535)  # the stream is on
    sockets = _udp_sockets_of(handle.process.pid)
    assert (("127.0.0.1", sender[1])) in sockets  # the Vicon sender, bound explicitly
    assert ("127.0.0.1", control_port) in sockets
    assert len(sockets) == 2 * handle.vehicles + 2
    assert {addr for addr, _ in sockets} == {"127.0.0.1"}


# --------------------------------------------------------------------------- GCS: rows 7, 11, 17


def test_row7_heartbeats_as_vehicle_3_from_another_socket_do_not_move_its_address(
    gcs_ports: tuple[int, int], fake_fleet: Callable[..., FakeFleet], gcs_runner: GcsRunner
) -> None:
    mav_port, vicon_port = gcs_ports
    fleet = fake_fleet(mav_port)
    attacker = fake_fleet(mav_port, sysids=(3,))  # another socket speaking as system 3
    gcs = gcs_runner(GcsConfig(port=mav_port, vicon_port=vicon_port))
    fleet.heartbeat_all()
    assert fleet.wait_for(lambda: len(gcs.registry.vehicles) == 5, 10.0)
    real = fleet.vehicles[3].address
    for _ in range(20):  # more than the 3 heartbeats a move would need
        attacker.heartbeat(3)
    assert fleet.wait_for(lambda: gcs.registry.stats.wrong_source >= 20, 10.0)
    seq = gcs.uplink.seq
    fleet.heartbeat_all()  # the real vehicle 3 is alive
    assert fleet.wait_for(
        lambda: any(m.seq > seq + 10 for m in fleet.messages(3, "FORMATION_ELLIPSE")), 10
    )
    assert gcs.registry.address_of(3) == real
    assert attacker.messages(3, "FORMATION_ELLIPSE") == []
    assert attacker.messages(3, "HEARTBEAT") == []
    v3 = next(v for v in gcs.status()["vehicles"] if v["sysid"] == 3)
    assert v3["address_changes"] == 0 and v3["wrong_source"] >= 20


def wait_until(predicate, timeout_s: float) -> bool:
    """Poll ``predicate`` (a counter of the GCS thread) every millisecond until it holds."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.001)
    return True


def _send_and_wait(gcs, datagrams: list[tuple[socket.socket, bytes]], port: int) -> None:
    """Send in chunks the GCS's socket buffer holds, waiting until each chunk is handled."""
    done = gcs.registry.stats.datagrams
    for start in range(0, len(datagrams), 100):
        for sock, data in datagrams[start : start + 100]:
            sock.sendto(data, ("127.0.0.1", port))
        done += len(datagrams[start : start + 100])
        assert wait_until(lambda n=done: gcs.registry.stats.datagrams >= n, 20.0)


def test_row11_30000_ports_and_5000_forged_heartbeats_leave_the_gcs_tables_bounded(
    gcs_ports: tuple[int, int], fake_fleet: Callable[..., FakeFleet], gcs_runner: GcsRunner
) -> None:
    mav_port, vicon_port = gcs_ports
    fleet = fake_fleet(mav_port)
    watchers = fake_fleet(mav_port, sysids=tuple(range(100, 110)))  # fakes that stay open:
    config = GcsConfig(port=mav_port, vicon_port=vicon_port)
    gcs = gcs_runner(config)
    fleet.heartbeat_all()
    assert fleet.wait_for(lambda: len(gcs.registry.vehicles) == 5, 10.0)
    watchers.heartbeat_all()  # (they are listed, as unconfigured vehicles)
    assert fleet.wait_for(lambda: len(gcs.registry.vehicles) == 15, 10.0)
    forged = [make_mav(6 + k % 249, k // 249) for k in range(5000)]
    hb = dialect.MAVLink_heartbeat_message(2, 0, 0, 4, 4, 3)
    for chunk in range(0, 30_000, 1000):  # 30,000 source ports, 1,000 open at a time
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(1000)]
        try:
            for s in socks:
                s.bind(("127.0.0.1", 0))
            batch = [
                (s, hb.pack(forged[(chunk + i) % 5000]) if i % 2 else b"\xfd\x09xx")
                for i, s in enumerate(socks)
            ]
            _send_and_wait(gcs, batch, mav_port)
        finally:
            for s in socks:
                s.close()
    reg = gcs.registry
    assert len(reg.vehicles) <= 5 + config.max_other_vehicles
    assert len(reg.parsers) <= 256 and len(reg.peer_bad) <= 64
    # every forged heartbeat was refused (table full) or dropped (a registered
    # identity from another port), but for the few that filled the free slots
    dropped = reg.stats.vehicles_refused + reg.stats.wrong_source
    assert dropped >= 15_000 - config.max_other_vehicles
    assert all(reg.vehicle(s) is not None for s in range(1, 6))
    # the GCS keeps heartbeating its fleet, and none of the fakes
    hb_before = len(fleet.messages(1, "HEARTBEAT"))
    assert fleet.wait_for(lambda: len(fleet.messages(1, "HEARTBEAT")) >= hb_before + 2)
    assert all(watchers.messages(s, "HEARTBEAT") == [] for s in watchers.vehicles)
    assert all(watchers.messages(s, "FORMATION_ELLIPSE") == [] for s in watchers.vehicles)
    status = gcs.status()["mavlink"]
    assert status["parsers"] <= 256 and status["vehicles_refused"] > 0


def test_row17_a_vicon_frame_numbered_2_31_minus_2_discards_no_genuine_frame(
    gcs_ports: tuple[int, int], fake_fleet: Callable[..., FakeFleet], gcs_runner: GcsRunner
) -> None:
    mav_port, vicon_port = gcs_ports
    fleet = fake_fleet(mav_port, sysids=(1,))
    gcs = gcs_runner(GcsConfig(port=mav_port, vicon_port=vicon_port))
    fleet.heartbeat(1)
    sent = feed_vicon(vicon_port, 0, 240, speed=4.0)
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        forger.sendto(encode_object_stream(2**31 - 2, []), ("127.0.0.1", vicon_port))
    finally:
        forger.close()
    sent += 1 + feed_vicon(vicon_port, 240, 480, speed=4.0)
    rx = gcs.vicon.receiver
    assert fleet.wait_for(lambda: rx.stats.datagrams >= sent, 20.0)
    vicon = gcs.status()["vicon"]
    assert vicon["frames"] == 480 and vicon["jumped_datagrams"] == 1
    assert vicon["stale_datagrams"] == 0 and vicon["resyncs"] == 0
    assert gcs.status()["clock"]["gcs_time_s"] == pytest.approx(479 / 120)


def test_the_operator_takes_a_vehicles_answers_only_from_its_address() -> None:
    from gcs.operator.connection import OperatorConnection

    vehicle, forger = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for s in (vehicle, forger):
        s.bind(("127.0.0.1", 0))
    arm = dialect.MAV_CMD_COMPONENT_ARM_DISARM
    forged_ack = dialect.MAVLink_command_ack_message(arm, dialect.MAV_RESULT_DENIED)
    real_ack = dialect.MAVLink_command_ack_message(arm, dialect.MAV_RESULT_ACCEPTED)

    async def body() -> tuple[object, int]:
        conn = await OperatorConnection({1: ("localhost", vehicle.getsockname()[1])}).open()
        try:
            with conn.subscribe(1, ["COMMAND_ACK"]) as sub:
                forger.sendto(forged_ack.pack(make_mav(1, 1)), conn.local_address)
                vehicle.sendto(real_ack.pack(make_mav(1, 1)), conn.local_address)  # after it
                first = await sub.get(5.0)
                return first, conn.stats.wrong_source
        finally:
            await conn.close()

    try:
        first, wrong = asyncio.run(body())
    finally:
        vehicle.close()
        forger.close()
    assert first is not None and first.result == dialect.MAV_RESULT_ACCEPTED and wrong == 1
