"""MAVLink 2 signing end to end: a real SITL subprocess, real UDP, real bytes.

pymavlink clients (``MavClient``, whose MAVLink object signs with pymavlink's own signing
when given the key) talk to a keyed SITL; unsigned, wrong-key, tampered and replayed packets
get no answer and are counted in FORMATION_SIGNING_STATUS and in the SITL report; the key
survives a restart (flash); ``formation keys install`` installs one; MAVProxy 1.8.75 with
its signing module and a passphrase talks to a keyed vehicle, and moves it to a new key.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from mav_client import MavClient
from sitl_harness import running_sitl
from test_mavproxy import MavProxy, require_mavproxy

from firmware_model.fc.fc_params import all_params
from firmware_model.mavlink import dialect
from firmware_model.mavlink.signing import SigningKey, signing_timestamp
from formation_cli.signing_args import write_key_file

SYSID = 2
KEY = SigningKey.from_passphrase("lab signing test")
MAV_CMD_ARM = dialect.MAV_CMD_COMPONENT_ARM_DISARM


def _client(port: int, key: SigningKey | None, link_id: int, sysid: int = 250) -> MavClient:
    """A pymavlink client on ``port``; with ``key``, pymavlink signs and verifies."""
    client = MavClient(port, sysid=sysid)
    if key is not None:
        signing = client.mav.signing
        signing.secret_key = key.secret
        signing.sign_outgoing = True
        signing.link_id = link_id
        signing.timestamp = signing_timestamp(time.time())
    return client


def _key_file(tmp_path: Path, key: SigningKey, name: str = "lab.key") -> Path:
    path = tmp_path / name
    write_key_file(path, key)
    return path


def _param_set(name: str, value: float, target: int = SYSID):
    return dialect.MAVLink_param_set_message(
        target, 1, name.encode(), value, dialect.MAV_PARAM_TYPE_REAL32
    )


def _read_param(client: MavClient, name: str, target: int = SYSID) -> float:
    client.send(dialect.MAVLink_param_request_read_message(target, 1, name.encode(), -1))
    return client.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == name).param_value


def _drain(*clients: MavClient) -> None:
    """Forget what the clients received so far (an API port sends the FC's output to every
    client: answers to the others too)."""
    for client in clients:
        client.pump(0.1)
        client.inbox.clear()


def _silent(client: MavClient, kind: str, seconds: float, where=lambda m: True) -> bool:
    """No ``kind`` (matching ``where``) arrives within ``seconds`` (drain the client before
    sending what must stay unanswered)."""
    try:
        client.wait(kind, seconds, where)
    except TimeoutError:
        return True
    return False


def _tampered(packet: bytes) -> bytes:
    """A signed packet with one payload byte changed and the CRC made good again."""
    data = bytearray(packet)
    data[10] ^= 0x01
    body_end = 10 + data[1]
    msgtype = dialect.mavlink_map[data[7] | data[8] << 8 | data[9] << 16]
    crc = dialect.x25crc(bytes(data[1:body_end]) + bytes((msgtype.crc_extra,))).crc
    data[body_end : body_end + 2] = crc.to_bytes(2, "little")
    return bytes(data)


def test_a_keyed_vehicle_answers_only_packets_signed_with_its_key(tmp_path: Path) -> None:
    key_path = _key_file(tmp_path, KEY)
    with running_sitl(tmp_path, "--signing-key", str(key_path), "--links", "none") as sitl:
        port = sitl.api_port(SYSID)
        good = _client(port, KEY, link_id=7)
        unsigned = _client(port, None, 0, sysid=251)
        wrong = _client(port, SigningKey.from_passphrase("a guess"), 3, sysid=252)
        try:
            good.heartbeat()
            before = _read_param(good, "TKO_ALT")
            good.send(_param_set("FORM_K1", 0.05))
            echo = good.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == "FORM_K1")
            assert echo.param_value == pytest.approx(0.05) and echo.get_signed()
            assert good.mav.signing.badsig_count == 0  # pymavlink verified every packet

            # unsigned: a PARAM_SET and a COMMAND_LONG, never answered
            _drain(unsigned, wrong, good)
            unsigned.send(_param_set("TKO_ALT", before + 0.5))
            unsigned.send(dialect.MAVLink_command_long_message(SYSID, 1, 519, 0, *[0] * 7))
            assert _silent(unsigned, "PARAM_VALUE", 1.0, lambda m: m.param_id == "TKO_ALT")
            assert _silent(unsigned, "COMMAND_ACK", 0.2)
            # a wrong key, and a genuine packet tampered with (its CRC made good)
            wrong.send(_param_set("TKO_ALT", before + 0.5))
            assert _silent(wrong, "PARAM_VALUE", 1.0, lambda m: m.param_id == "TKO_ALT")
            good.send_bytes(_tampered(_param_set("TKO_ALT", before + 0.5).pack(good.mav)))
            assert _silent(good, "PARAM_VALUE", 1.0, lambda m: m.param_id == "TKO_ALT")
            assert _read_param(good, "TKO_ALT") == before

            # a captured signed command, sent again: answered once only
            captured = dialect.MAVLink_command_long_message(
                SYSID, 1, MAV_CMD_ARM, 0, 0, 0, 0, 0, 0, 0, 0
            ).pack(good.mav)  # (DISARM: harmless on the ground, acknowledged)
            good.send_bytes(captured)
            ack = good.wait("COMMAND_ACK", 3.0, lambda m: m.command == MAV_CMD_ARM)
            assert ack.get_signed()
            _drain(good)
            good.send_bytes(captured)
            assert _silent(good, "COMMAND_ACK", 1.5, lambda m: m.command == MAV_CMD_ARM)

            status = good.wait(
                "FORMATION_SIGNING_STATUS", 3.0, lambda m: m.replay >= 1 and m.bad_signature >= 2
            )
            assert status.key_id == KEY.key_id and status.unsigned >= 2
            assert status.flags & dialect.FORMATION_SIGNING_FLAGS_ON
        finally:
            for client in (good, unsigned, wrong):
                client.close()
    report = next(e for e in sitl.metrics()["endpoints"] if e["sysid"] == SYSID)["signing"]
    assert report["key_id"] == KEY.key_id_hex
    assert report["unsigned"] >= 2 and report["bad_signature"] >= 2 and report["replay"] >= 1
    assert report["accepted"] > 0


def _formation(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formation_cli.main", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_keys_install_and_the_key_survives_a_restart(tmp_path: Path) -> None:
    key_path = _key_file(tmp_path, KEY)
    other_path = _key_file(tmp_path, SigningKey.from_passphrase("other"), "other.key")
    flash = tmp_path / "flash"
    with running_sitl(tmp_path, "--links", "none", flash_dir=flash) as sitl:  # unsigned
        result = _formation(
            "keys", "install", "--new-key", str(key_path), "--unsigned",
            "--vehicle", str(SYSID), "--api-base", str(sitl.api_base),
        )  # fmt: skip
        assert result.returncode == 0, result.stdout + result.stderr
        assert f"vehicle {SYSID}: ok: signing key {KEY.key_id_hex} (confirmed)" in result.stdout
        probe = _client(sitl.api_port(SYSID), None, 0)
        try:
            _drain(probe)
            probe.send(_param_set("TKO_ALT", 2.5))
            assert _silent(probe, "PARAM_VALUE", 1.0, lambda m: m.param_id == "TKO_ALT")
        finally:
            probe.close()
    # the next boot on the same flash: provisioning another key leaves FC 2 its own
    with running_sitl(
        tmp_path, "--links", "none", "--signing-key", str(other_path), flash_dir=flash
    ) as sitl:
        assert any(f"FC {SYSID} keeps its stored signing key" in line for line in sitl.lines)
        good = _client(sitl.api_port(SYSID), KEY, link_id=9)
        unsigned = _client(sitl.api_port(SYSID), None, 0, sysid=251)
        try:
            good.heartbeat()
            assert _read_param(good, "TKO_ALT") != 2.5
            _drain(unsigned)
            unsigned.send(_param_set("TKO_ALT", 2.5))
            assert _silent(unsigned, "PARAM_VALUE", 1.0, lambda m: m.param_id == "TKO_ALT")
        finally:
            good.close()
            unsigned.close()


def test_mavproxy_with_a_passphrase_talks_to_a_keyed_vehicle(tmp_path: Path) -> None:
    require_mavproxy()
    passphrase, new_passphrase = "lab-pass-1", "lab-pass-2"
    key_path = _key_file(tmp_path, SigningKey.from_passphrase(passphrase))
    with running_sitl(tmp_path, "--signing-key", str(key_path), "--links", "none") as sitl:
        port = sitl.api_port(SYSID)
        (tmp_path / ".mavproxy").mkdir()
        (tmp_path / ".mavproxy" / "signing.keys").write_text(f"127.0.0.1:{port} {passphrase}\n")
        client = _client(port, SigningKey.from_passphrase(passphrase), link_id=5)
        proxy = MavProxy(port, tmp_path)  # HOME=tmp_path: reads ~/.mavproxy/signing.keys
        try:
            client.heartbeat()
            assert _read_param(client, "FORM_K1") != pytest.approx(0.05)
            proxy.expect(rf"Detected vehicle {SYSID}:1", 30.0)
            proxy.send("param fetch")  # (MAVProxy sets only parameters it has seen)
            proxy.expect(rf"Received {len(all_params())} parameters", 20.0)
            proxy.send("param set FORM_K1 0.05")
            deadline = time.monotonic() + 10.0
            while _read_param(client, "FORM_K1") != pytest.approx(0.05):
                assert time.monotonic() < deadline, "FORM_K1 not changed by MAVProxy"

            # MAVProxy moves the vehicle to a new key (SETUP_SIGNING signed with the old)
            proxy.send(f"signing setup {new_passphrase}")
            proxy.expect(r"Setup signing key")
            new = _client(port, SigningKey.from_passphrase(new_passphrase), link_id=6, sysid=249)
            try:
                deadline = time.monotonic() + 10.0
                while True:
                    try:
                        _read_param(new, "FORM_K1")
                        break
                    except TimeoutError:
                        assert time.monotonic() < deadline, "the new key is not in use"
                _drain(client)
                client.send(_param_set("FORM_K1", 0.07))  # the old key: refused now
                assert _silent(client, "PARAM_VALUE", 1.0, lambda m: m.param_id == "FORM_K1")
                proxy.send("param set FORM_K1 0.06")
                deadline = time.monotonic() + 10.0
                while _read_param(new, "FORM_K1") != pytest.approx(0.06):
                    assert time.monotonic() < deadline, "MAVProxy lost the vehicle"
            finally:
                new.close()
        finally:
            client.close()
            proxy.close()
