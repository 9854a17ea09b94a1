"""Small FC services: PING echo, the NAK-only MAVLink FTP server, TIMESYNC's arrival clock,
AUTOPILOT_VERSION's fields."""

from __future__ import annotations

import pytest
from fc_harness import FcStack, make_fc, of_type

from firmware_model.fc import ftp_service as ftp
from firmware_model.fc import telemetry as tm
from firmware_model.fc.flash import MemoryFlash
from firmware_model.mavlink import dialect

D = dialect
GCS = (255, 190)  # fc_harness's GCS sysid / compid


def test_ping_request_is_echoed_to_its_sender(fc: FcStack) -> None:
    _, _, gcs = fc
    (reply,) = of_type(gcs.send(D.MAVLink_ping_message(123_456_789, 42, 0, 0)), "PING")
    assert (reply.time_usec, reply.seq) == (123_456_789, 42)
    assert (reply.target_system, reply.target_component) == GCS


def test_ping_response_is_not_answered(fc: FcStack) -> None:
    _, _, gcs = fc
    assert not of_type(gcs.send(D.MAVLink_ping_message(1, 2, 1, 1)), "PING")  # to us: a reply
    assert not of_type(gcs.send(D.MAVLink_ping_message(1, 2, 9, 1)), "PING")  # somebody else's


def _ftp(gcs, seq: int, session: int, opcode: int, data: bytes = b"", target: int = 1):
    header = ftp.HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0)
    payload = list((header + data).ljust(ftp.PAYLOAD_BYTES, b"\x00"))
    out = gcs.send(D.MAVLink_file_transfer_protocol_message(0, target, 1, payload))
    return of_type(out, "FILE_TRANSFER_PROTOCOL")


def _decoded(reply) -> tuple:
    payload = bytes(reply.payload)
    return ftp.HEADER.unpack_from(payload), payload[ftp.HEADER.size :]


@pytest.mark.parametrize(
    ("opcode", "kind", "error"),
    [
        (ftp.OPEN_FILE_RO, ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
        (ftp.LIST_DIRECTORY, ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
        (ftp.TERMINATE_SESSION, ftp.ACK, None),
        (ftp.RESET_SESSIONS, ftp.ACK, None),
        (5, ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # ReadFile
        (15, ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # BurstReadFile
        (6, ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # CreateFile
        (0, ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # None
        (200, ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # not an opcode
    ],
)
def test_ftp_replies(fc: FcStack, opcode: int, kind: int, error: int | None) -> None:
    _, _, gcs = fc
    (reply,) = _ftp(gcs, 0xFFFF if opcode == 0 else 41, 3, opcode, b"@PARAM/param.pck\x00")
    assert (reply.target_network, reply.target_system, reply.target_component) == (0, *GCS)
    (seq, session, got, size, req_opcode, burst, _, offset), data = _decoded(reply)
    assert seq == (0 if opcode == 0 else 42)  # request seq + 1 (wrapping)
    assert (session, got, req_opcode, burst, offset) == (3, kind, opcode, 0, 0)
    if error is None:
        assert size == 0
    else:
        assert size == 1 and data[0] == error


def test_ftp_repeated_request_gets_the_same_reply_and_replies_are_ignored(fc: FcStack) -> None:
    _, _, gcs = fc
    first = _ftp(gcs, 7, 0, ftp.OPEN_FILE_RO, b"@PARAM/param.pck?withdefaults=1\x00")
    again = _ftp(gcs, 7, 0, ftp.OPEN_FILE_RO, b"@PARAM/param.pck?withdefaults=1\x00")
    assert list(first[0].payload) == list(again[0].payload)
    assert _ftp(gcs, 8, 0, ftp.ACK) == [] and _ftp(gcs, 8, 0, ftp.NAK) == []
    assert _ftp(gcs, 9, 0, ftp.OPEN_FILE_RO, target=5) == []  # another system's


def test_ftp_capability_is_not_claimed() -> None:
    assert not tm.CAPABILITIES & D.MAV_PROTOCOL_CAPABILITY_FTP


def test_timesync_tc1_is_the_arrival_time_not_the_tick(tmp_path) -> None:
    endpoint, _, gcs = make_fc(MemoryFlash(), boot_s=0.0)
    tick = 10.0  # both requests arrive within one 20 ms endpoint tick, 1 ms apart
    replies = []
    for k, arrival in enumerate((10.0032, 10.0042)):
        packet = gcs.encode(D.MAVLink_timesync_message(0, 1000 + k))
        (reply,) = of_type(
            gcs._decode(endpoint.handle_datagram(packet, tick, arrival_s=arrival)), "TIMESYNC"
        )
        replies.append(reply)
    assert replies[0].tc1 == 10_003_200_000 and [r.ts1 for r in replies] == [1000, 1001]
    assert replies[1].tc1 - replies[0].tc1 == 1_000_000  # 1 ms apart, in ns
    packet = gcs.encode(D.MAVLink_timesync_message(0, 5))
    (plain,) = of_type(gcs._decode(endpoint.handle_datagram(packet, tick)), "TIMESYNC")
    assert plain.tc1 == 10_000_000_000  # no arrival time given: the tick's


@pytest.mark.parametrize(
    ("version", "word"),
    [
        ("0.1.0", 0x00010000 | D.FIRMWARE_VERSION_TYPE_OFFICIAL),
        ("1.2.3", 0x01020300 | D.FIRMWARE_VERSION_TYPE_OFFICIAL),
        ("2.0", 0x02000000 | D.FIRMWARE_VERSION_TYPE_OFFICIAL),
        ("0.2.0.dev4", 0x00020000 | D.FIRMWARE_VERSION_TYPE_DEV),
        ("1.0.0rc1", 0x01000000 | D.FIRMWARE_VERSION_TYPE_RC),
        ("1.0.0b2", 0x01000000 | D.FIRMWARE_VERSION_TYPE_BETA),
        ("1.0.0a1", 0x01000000 | D.FIRMWARE_VERSION_TYPE_ALPHA),
        ("300.1.1", 0xFF010100 | D.FIRMWARE_VERSION_TYPE_OFFICIAL),  # saturated byte
        ("garbage", D.FIRMWARE_VERSION_TYPE_DEV),
    ],
)
def test_flight_sw_version_layout(version: str, word: int) -> None:
    assert tm.BuildInfo(version).flight_sw_version() == word


def test_autopilot_version_fields(tmp_path) -> None:
    build = tm.BuildInfo("0.1.0", "31d9ef94c0ffee00112233445566778899aabbcc")
    endpoint, _, gcs = make_fc(MemoryFlash(), sysid=7, build=build)
    out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    (msg,) = of_type(out, "AUTOPILOT_VERSION")
    assert msg.flight_sw_version == 0x00010000 | D.FIRMWARE_VERSION_TYPE_OFFICIAL
    assert bytes(msg.flight_custom_version) == b"31d9ef94"
    assert (msg.middleware_sw_version, msg.os_sw_version, msg.board_version) == (0, 0, 0)
    assert list(msg.middleware_custom_version) == list(msg.os_custom_version) == [0] * 8
    assert (msg.vendor_id, msg.product_id) == (0, 0)
    assert msg.uid == 0x464F524D_00000007
    assert bytes(msg.uid2[:14]) == b"FORMATION-FC\x07\x00"
    assert msg.capabilities == tm.CAPABILITIES
    unknown = tm.autopilot_version(7, tm.BuildInfo("0.1.0", ""))
    assert list(unknown.flight_custom_version) == [0] * 8


def test_sitl_build_info_is_this_checkout() -> None:
    import subprocess
    from pathlib import Path

    from sitl.runtime.build_info import build_info

    info = build_info()
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"],
        cwd=Path(__file__).parent,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert info.git_hash == head
