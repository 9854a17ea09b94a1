"""Small FC services: PING echo, the NAK-only MAVLink FTP server, TIMESYNC's arrival clock,
AUTOPILOT_VERSION's fields."""

from __future__ import annotations

import struct

import pytest

from firmware_model.fc import ftp_service as ftp
from firmware_model.fc import telemetry as tm
from firmware_model.fc.fc_params import FC_PARAM_BY_NAME, all_params
from firmware_model.fc.flash import MemoryFlash
from firmware_model.mavlink import dialect
from firmware_model.params import CONTROL_PARAM_BY_NAME
from formation_sitl.testing.endpoint import FcStack, make_fc, of_type

D = dialect
GCS = (255, 190)  # the endpoint double's GCS sysid / compid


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
    ("opcode", "data", "kind", "error"),
    [
        (ftp.OPEN_FILE_RO, b"/etc/passwd\x00", ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
        (ftp.OPEN_FILE_RO, b"@PARAM/param.pck?start=3\x00", ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
        (ftp.LIST_DIRECTORY, b"@PARAM\x00", ftp.NAK, ftp.ERR_FILE_NOT_FOUND),
        (ftp.TERMINATE_SESSION, b"", ftp.ACK, None),
        (ftp.RESET_SESSIONS, b"", ftp.ACK, None),
        (ftp.READ_FILE, b"", ftp.NAK, ftp.ERR_INVALID_SESSION),  # no session open
        (ftp.BURST_READ_FILE, b"", ftp.NAK, ftp.ERR_INVALID_SESSION),
        (6, b"x\x00", ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # CreateFile
        (0, b"", ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # None
        (200, b"", ftp.NAK, ftp.ERR_UNKNOWN_COMMAND),  # not an opcode
    ],
)
def test_ftp_refusals(fc: FcStack, opcode: int, data: bytes, kind: int, error: int | None) -> None:
    _, _, gcs = fc
    (reply,) = _ftp(gcs, 0xFFFF if opcode == 0 else 41, 3, opcode, data)
    assert (reply.target_network, reply.target_system, reply.target_component) == (0, *GCS)
    (seq, session, got, size, req_opcode, burst, _, offset), body = _decoded(reply)
    assert seq == (0 if opcode == 0 else 42)  # request seq + 1 (wrapping)
    assert (session, got, req_opcode, burst, offset) == (3, kind, opcode, 0, 0)
    if error is None:
        assert size == 0
    else:
        assert size == 1 and body[0] == error


def _download(gcs, path: bytes, burst: bool = True, chunk: int = 80) -> bytes:
    (opened,) = _ftp(gcs, 10, 0, ftp.OPEN_FILE_RO, path + b"\x00")
    (_, session, kind, size, *_), body = _decoded(opened)
    assert (kind, size) == (ftp.ACK, 4)
    total = struct.unpack("<I", body[:4])[0]
    data, seq, offset = bytearray(), 11, 0
    while True:
        header = ftp.HEADER.pack(
            seq, session, ftp.BURST_READ_FILE if burst else ftp.READ_FILE, chunk, 0, 0, 0, offset
        )
        payload = list(header.ljust(ftp.PAYLOAD_BYTES, b"\x00"))
        out = of_type(
            gcs.send(D.MAVLink_file_transfer_protocol_message(0, 1, 1, payload)),
            "FILE_TRANSFER_PROTOCOL",
        )
        seq += 1
        (_, _, kind, size, req, complete, _, at), body = _decoded(out[-1])
        if kind == ftp.NAK:
            assert body[0] == ftp.ERR_EOF and req in (ftp.READ_FILE, ftp.BURST_READ_FILE)
            break
        for reply in out:
            (_, _, _, size, _, _, _, at), body = _decoded(reply)
            assert at == len(data)
            data += body[:size]
        assert complete == int(burst)
        offset = len(data)
    assert len(data) == total
    (closed,) = _ftp(gcs, seq, session, ftp.TERMINATE_SESSION)
    assert _decoded(closed)[0][2] == ftp.ACK
    return bytes(data)


@pytest.mark.parametrize("burst", [True, False])
def test_param_pck_download_decodes_with_mavproxys_decoder(fc: FcStack, burst: bool) -> None:
    from MAVProxy.modules.lib.param_ftp import ftp_param_decode

    endpoint, _, gcs = fc
    endpoint.params.set_value("FS_ACTION", 2)
    endpoint.params.set_value("FORM_DIR", 1)
    decoded = ftp_param_decode(_download(gcs, b"@PARAM/param.pck", burst))
    assert decoded is not None and decoded.defaults is None
    table = all_params()
    assert [n.decode() for n, _, _ in decoded.params] == [p.name for p in table]
    for (name, value, ptype), p in zip(decoded.params, table, strict=True):
        assert ptype == (3 if p.kind == "int" else 4), name
        assert value == pytest.approx(endpoint.params.get(p.name), rel=1e-7), name
    with_defaults = ftp_param_decode(_download(gcs, b"@PARAM/param.pck?withdefaults=1"))
    defaults = {n.decode(): v for n, v, _ in with_defaults.defaults}
    assert defaults["FS_ACTION"] == FC_PARAM_BY_NAME["FS_ACTION"].default
    assert defaults["FORM_DIR"] == CONTROL_PARAM_BY_NAME["FORM_DIR"].default
    values = {n.decode(): v for n, v, _ in with_defaults.params}
    assert (values["FS_ACTION"], values["FORM_DIR"]) == (2, 1)


def test_ftp_session_rules(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    (first,) = _ftp(gcs, 1, 0, ftp.OPEN_FILE_RO, b"@PARAM/param.pck\x00")
    (again,) = _ftp(gcs, 1, 0, ftp.OPEN_FILE_RO, b"@PARAM/param.pck\x00")  # a retry
    assert list(first.payload) == list(again.payload), "a repeated request: the same reply"
    session = _decoded(first)[0][1]
    assert session == 0, "the session is the client's number (MAVProxy routes replies by it)"
    (second,) = _ftp(gcs, 2, 7, ftp.OPEN_FILE_RO, b"@PARAM/param.pck\x00")  # a new open
    newer = _decoded(second)[0][1]
    assert newer == 7 and endpoint.ftp.session_open
    (stale,) = _ftp(gcs, 3, session, ftp.READ_FILE)  # the replaced session
    assert _decoded(stale)[1][0] == ftp.ERR_INVALID_SESSION
    (ok,) = _ftp(gcs, 4, newer, ftp.READ_FILE)
    assert _decoded(ok)[0][2] == ftp.ACK
    _ftp(gcs, 5, 0, ftp.RESET_SESSIONS)
    assert not endpoint.ftp.session_open
    assert _ftp(gcs, 8, 0, ftp.ACK) == [] and _ftp(gcs, 8, 0, ftp.NAK) == []
    assert _ftp(gcs, 9, 0, ftp.OPEN_FILE_RO, b"@PARAM/param.pck\x00", target=5) == []


def test_ftp_burst_is_bounded(fc: FcStack) -> None:
    _, _, gcs = fc
    (opened,) = _ftp(gcs, 1, 0, ftp.OPEN_FILE_RO, b"@PARAM/param.pck\x00")
    session = _decoded(opened)[0][1]
    whole = _ftp(gcs, 2, session, ftp.BURST_READ_FILE)  # size 0: 239-byte packets
    assert len(whole) < ftp.MAX_BURST_PACKETS and _decoded(whole[-1])[0][5] == 1
    burst = _ftp(gcs, 3, session, ftp.BURST_READ_FILE, b"x")  # size 1: one byte each
    assert len(burst) == ftp.MAX_BURST_PACKETS
    assert [_decoded(m)[0][5] for m in burst] == [0] * (ftp.MAX_BURST_PACKETS - 1) + [1]
    assert [_decoded(m)[0][7] for m in burst] == list(range(ftp.MAX_BURST_PACKETS))


def test_ftp_capability_is_claimed() -> None:
    assert tm.CAPABILITIES & D.MAV_PROTOCOL_CAPABILITY_FTP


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

    build_info.cache_clear()  # (read once per process: a commit since would be missed)
    info = build_info()
    head = subprocess.run(
        ["git", "rev-parse", "HEAD"],
        cwd=Path(__file__).parent,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert info.git_hash == head
