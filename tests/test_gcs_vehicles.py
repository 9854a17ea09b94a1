"""The vehicle registry (gcs.vehicles): discovery, state, per-peer parsing, bad input."""

from __future__ import annotations

import logging
import math

import pytest

from firmware_model.mavlink import dialect, make_mav
from gcs.vehicles import VehicleRegistry

A1 = ("127.0.0.1", 18570)
A2 = ("127.0.0.1", 18571)


def hb(
    custom_mode: int = dialect.FORMATION_CUSTOM_MODE_FORMATION,
    armed: bool = True,
    mav_type: int = dialect.MAV_TYPE_QUADROTOR,
):
    base = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    base |= dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    return dialect.MAVLink_heartbeat_message(mav_type, 0, base, custom_mode, 4, 3)


def lpn(x: float = 1.0, y: float = 2.0, z: float = -1.5):
    return dialect.MAVLink_local_position_ned_message(1000, x, y, z, 0.0, 0.0, 0.0)


def link_stats():
    return dialect.MAVLink_formation_link_stats_message(
        5, 0, 1, 255, 1, 10, 9, 1, 0, 0, 0, 2.0, math.nan, 4.0, 0.1
    )


def test_discovery_mode_armed_and_telemetry() -> None:
    reg = VehicleRegistry()
    fc1, fc2 = make_mav(1, 1), make_mav(2, 1)
    assert reg.handle_datagram(lpn().pack(fc1), A1, 0.0, 0.0) == []
    assert reg.stats.before_heartbeat == 1 and not reg.vehicles  # no heartbeat, no vehicle
    ground = hb(custom_mode=dialect.FORMATION_CUSTOM_MODE_HOLD, armed=False)
    reg.handle_datagram(ground.pack(fc1), A1, 1.0, 1.0)
    reg.handle_datagram(hb().pack(fc2), A2, 1.1, 1.1)
    v1, v2 = reg.vehicle(1), reg.vehicle(2)
    assert v1 is not None and v2 is not None
    assert (v1.mode_name, v1.armed) == ("HOLD", False)
    assert (v2.mode_name, v2.armed) == ("FORMATION", True)
    assert reg.address_of(1) == A1 and reg.address_of(2) == A2
    reg.handle_datagram(lpn(3.0, 4.0, -1.0).pack(fc1), A1, 1.2, 1.2)
    bridge = make_mav(1, dialect.MAV_COMP_ID_UDP_BRIDGE)
    reg.handle_datagram(link_stats().pack(bridge), A1, 1.3, 1.3)  # the bridge is the FC's link
    summary = {s["sysid"]: s for s in reg.summary(1.5)}
    assert summary[1]["position_world_m"] == [4.0, 3.0, 1.0]  # NED -> world (east, north, up)
    assert summary[1]["link_stats"][0]["sent"] == 10
    assert summary[1]["link_ok"] and summary[2]["heartbeats"] == 1
    assert summary[1]["counts"] == {
        "HEARTBEAT": 1,
        "LOCAL_POSITION_NED": 1,
        "FORMATION_LINK_STATS": 1,
    }
    assert not reg.vehicle(1).link_ok(10.0, 3.0)


def test_ground_stations_are_not_vehicles_and_own_echo_is_ignored() -> None:
    reg = VehicleRegistry()
    reg.handle_datagram(hb(mav_type=dialect.MAV_TYPE_GCS).pack(make_mav(200, 190)), A1, 0, 0)
    reg.handle_datagram(hb().pack(make_mav(255, 190)), A1, 0, 0)
    assert not reg.vehicles and reg.stats.other_gcs == 1 and reg.stats.own_echo == 1


def test_one_parser_per_peer_and_malformed_packets_counted() -> None:
    reg = VehicleRegistry()
    fc1, fc2 = make_mav(1, 1), make_mav(2, 1)
    p1, p2 = hb().pack(fc1), hb().pack(fc2)
    # A truncated packet from one peer must not corrupt the other peer's stream.
    reg.handle_datagram(p1[:-4], A1, 0.0, 0.0)
    reg.handle_datagram(p2, A2, 0.0, 0.0)
    assert reg.stats.truncated == 1 and reg.vehicle(2) is not None
    reg.handle_datagram(p1, A1, 0.1, 0.1)  # the peer's parser was reset: this one parses
    assert reg.vehicle(1) is not None
    bad_crc = bytearray(hb().pack(fc1))
    bad_crc[-1] ^= 0xFF
    reg.handle_datagram(bytes(bad_crc), A1, 0.2, 0.2)
    reg.handle_datagram(b"\x00garbage\xff" * 3, A1, 0.3, 0.3)
    assert reg.stats.crc_errors == 1
    assert reg.stats.bad_total >= 3
    assert reg.peer_bad["127.0.0.1:18570"] >= 3 and "127.0.0.1:18571" not in reg.peer_bad
    assert len(reg.parsers) == 2


def test_sequence_gaps() -> None:
    reg = VehicleRegistry()
    fc1 = make_mav(1, 1)
    packets = []
    for _ in range(10):
        packets.append(hb().pack(fc1))
        fc1.seq = (fc1.seq + 1) % 256
    for i in (0, 1, 2, 6, 7):  # 3, 4, 5 lost
        reg.handle_datagram(packets[i], A1, i * 0.1, i * 0.1)
    v = reg.vehicle(1)
    assert v is not None and v.link.seq_lost == 3 and v.link.address_changes == 0


def test_timesync_requests_are_answered_with_the_gcs_clock() -> None:
    reg = VehicleRegistry(clock_ns=lambda: 12_345_000_000)
    fc1 = make_mav(1, 1)
    replies = reg.handle_datagram(dialect.MAVLink_timesync_message(0, 777).pack(fc1), A1, 0.0, 0.0)
    assert len(replies) == 1
    msg, addr = replies[0]
    assert (msg.tc1, msg.ts1, addr) == (12_345_000_000, 777, A1)
    assert reg.handle_datagram(dialect.MAVLink_timesync_message(5, 7).pack(fc1), A1, 0, 0) == []


def test_unhandled_types_are_counted_per_type() -> None:
    reg = VehicleRegistry()
    fc1 = make_mav(1, 1)
    reg.handle_datagram(hb().pack(fc1), A1, 0.0, 0.0)
    msg = dialect.MAVLink_param_value_message(b"FORM_U0", 0.5, 9, 10, 0)
    reg.handle_datagram(msg.pack(fc1), A1, 0.0, 0.0)
    assert reg.stats.unhandled == {"PARAM_VALUE": 1}


@pytest.mark.parametrize("data", [b"", b"\xfd", b"\xfe\x09" + bytes(20), bytes(range(256))])
def test_never_raises_on_junk(data: bytes) -> None:
    reg = VehicleRegistry()
    reg.handle_datagram(data, A1, 0.0, 0.0)
    assert reg.stats.datagrams == 1


# ------------------------------------------------------------------ address rule and bounds

ATTACKER = ("127.0.0.1", 40000)


def hb_packets(mav, n: int) -> list[bytes]:
    out = []
    for _ in range(n):
        out.append(hb().pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_row7_a_vehicle_address_is_pinned_to_its_first_source(caplog) -> None:
    reg = VehicleRegistry()
    fc3, forger = make_mav(3, 1), make_mav(3, 1)
    reg.handle_datagram(hb().pack(fc3), A1, 0.0, 0.0)
    with caplog.at_level(logging.WARNING, logger="gcs.vehicles"):
        for i, packet in enumerate(hb_packets(forger, 50)):  # the real FC keeps talking
            reg.handle_datagram(packet, ATTACKER, 0.1 * i, 0.1 * i)
            reg.handle_datagram(lpn().pack(forger), ATTACKER, 0.1 * i, 0.1 * i)
            reg.handle_datagram(hb().pack(fc3), A1, 0.1 * i, 0.1 * i)
    v = reg.vehicle(3)
    assert v is not None and v.link.address == A1 and v.link.address_changes == 0
    assert v.link.wrong_source == 100 and reg.stats.wrong_source == 100
    assert "LOCAL_POSITION_NED" not in v.last  # nothing the forger said was taken
    assert v.link.heartbeats == 51
    assert len([r for r in caplog.records if "dropped its packets" in r.getMessage()]) == 1


def test_the_address_moves_after_silence_and_three_heartbeats_from_one_source() -> None:
    reg = VehicleRegistry(link_timeout_s=3.0)
    fc1 = make_mav(1, 1)
    reg.handle_datagram(hb().pack(fc1), A1, 0.0, 0.0)
    packets = hb_packets(fc1, 6)
    for i, packet in enumerate(packets[:3]):  # too early: the old address spoke at t = 0
        reg.handle_datagram(packet, A2, 1.0 + i * 0.5, 0.0)
    assert reg.address_of(1) == A1
    reg.handle_datagram(packets[3], ATTACKER, 3.5, 0.0)  # another source restarts the count
    reg.handle_datagram(packets[4], A2, 3.6, 0.0)
    reg.handle_datagram(packets[5], A2, 3.7, 0.0)
    assert reg.address_of(1) == A1  # 2 heartbeats from A2 since the other source
    reg.handle_datagram(hb().pack(fc1), A2, 3.8, 0.0)
    v = reg.vehicle(1)
    assert v.link.address == A2 and v.link.address_changes == 1
    reg.handle_datagram(lpn().pack(fc1), A2, 3.9, 0.0)
    assert "LOCAL_POSITION_NED" in v.last
    reg.handle_datagram(hb().pack(fc1), A1, 4.0, 0.0)  # the old address is now the wrong one
    assert v.link.wrong_source == 3 + 1 + 2 + 1


def test_an_authenticated_packet_moves_the_address_at_once() -> None:
    reg = VehicleRegistry(authenticated=lambda msg: msg.get_type() == "LOCAL_POSITION_NED")
    fc1 = make_mav(1, 1)
    reg.handle_datagram(hb().pack(fc1), A1, 0.0, 0.0)
    reg.handle_datagram(hb().pack(fc1), A2, 0.1, 0.0)  # not authenticated: dropped
    assert reg.address_of(1) == A1
    reg.handle_datagram(lpn().pack(fc1), A2, 0.2, 0.0)
    assert reg.address_of(1) == A2 and reg.vehicle(1).last["LOCAL_POSITION_NED"].x == 1.0


def test_forget_lets_the_next_heartbeat_pin_a_new_address() -> None:
    reg = VehicleRegistry()
    fc1 = make_mav(1, 1)
    reg.handle_datagram(hb().pack(fc1), A1, 0.0, 0.0)
    assert reg.forget(1) and not reg.forget(1)
    reg.handle_datagram(hb().pack(fc1), A2, 0.1, 0.0)
    assert reg.address_of(1) == A2


def test_row11_forged_heartbeats_from_many_ports_leave_the_tables_bounded() -> None:
    expected = [(s, 1) for s in range(1, 6)]
    reg = VehicleRegistry(expected=expected, max_other_vehicles=16)
    fleet = {s: make_mav(s, 1) for s in range(1, 6)}
    for s, mav in fleet.items():
        reg.handle_datagram(hb().pack(mav), ("127.0.0.1", 18570 + s), 0.0, 0.0)
    forged = [make_mav(6 + k % 249, k // 249) for k in range(5000)]  # 5,000 (sysid, compid)
    for port in range(30_000):  # 30,000 source ports, each forged identity from 6 of them
        addr = ("127.0.0.1", 20000 + port)
        reg.handle_datagram(hb().pack(forged[port % 5000]), addr, 1.0, 1.0)
        if port % 3 == 0:
            reg.handle_datagram(b"\xfd\x09garbage", addr, 1.0, 1.0)
    assert len(reg.vehicles) == 5 + 16
    assert reg.stats.vehicles_refused == 30_000 - 6 * 16
    assert reg.stats.wrong_source == 5 * 16  # an admitted identity from its other 5 ports
    assert len(reg.parsers) <= 256 and reg.parsers.evicted >= 30_000 - 256
    assert len(reg.peer_bad) <= 64 and reg.peer_bad["other"] == 10_000 - 63
    assert sorted(reg.addresses(expected_only=True)) == [("127.0.0.1", 18570 + s) for s in fleet]
    # the fleet's own parsers were never dropped
    assert all(("127.0.0.1", 18570 + s) in reg.parsers for s in fleet)


def test_silent_unconfigured_vehicles_are_forgotten_configured_ones_never() -> None:
    reg = VehicleRegistry(expected=[(1, 1)], max_other_vehicles=2, forget_after_s=60.0)
    reg.handle_datagram(hb().pack(make_mav(1, 1)), A1, 0.0, 0.0)
    reg.handle_datagram(hb().pack(make_mav(7, 1)), A2, 0.0, 0.0)
    reg.handle_datagram(hb().pack(make_mav(8, 1)), ATTACKER, 30.0, 0.0)
    reg.handle_datagram(hb().pack(make_mav(9, 1)), ("127.0.0.1", 40001), 59.0, 0.0)
    assert reg.vehicle(9) is None and reg.stats.vehicles_refused == 1  # full
    reg.handle_datagram(hb().pack(make_mav(9, 1)), ("127.0.0.1", 40001), 60.0, 0.0)
    assert reg.vehicle(9) is not None and reg.vehicle(7) is None  # 7 was silent 60 s
    assert reg.prune(120.0) == 2 and set(reg.vehicles) == {(1, 1)}
    assert reg.stats.vehicles_forgotten == 3
