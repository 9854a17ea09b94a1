"""The FC's signing (firmware_model.fc.signing_service), sans-IO with a fake real-time clock.

The ground side is pymavlink's own signing (``mav.signing``), so these also show that a
pymavlink client with the key talks to a keyed FC.
"""

from __future__ import annotations

import json

from firmware_model.fc.flash import MemoryFlash, signing_document
from firmware_model.fc.signing_service import LinkPath
from firmware_model.mavlink import dialect, encode, make_mav
from firmware_model.mavlink.signing import SigningKey, SigningState, signing_timestamp
from formation_sitl.testing.endpoint import Gcs, booted, of_type

KEY = SigningKey.from_passphrase("lab key")
NEW_KEY = SigningKey.from_passphrase("next lab key")
RTC_S = 1_800_000_000.0


class FakeRtc:
    def __init__(self) -> None:
        self.now_s = RTC_S

    def __call__(self) -> float:
        return self.now_s


def _sign(gcs: Gcs, key: SigningKey | None, link_id: int = 0) -> None:
    """Make the fake GCS's pymavlink object sign with ``key`` (None: unsigned)."""
    signing = gcs.mav.signing
    signing.secret_key = None if key is None else key.secret
    signing.sign_outgoing = key is not None
    signing.link_id = link_id
    signing.timestamp = max(signing.timestamp, signing_timestamp(RTC_S) + 1)


def _setup(key: SigningKey, target: int = 1, timestamp: int = 0):
    return dialect.MAVLink_setup_signing_message(target, 1, list(key.secret), timestamp)


def _keyed(tmp_path, flash=None):
    rtc = FakeRtc()
    fc, vehicle, gcs = booted(flash if flash is not None else MemoryFlash(), rtc_s=rtc)
    replies = gcs.send(_setup(KEY))  # unkeyed: the first key is taken unsigned
    assert [m.text for m in of_type(replies, "STATUSTEXT")] == [f"Signing on, key {KEY.key_id_hex}"]
    _sign(gcs, KEY, link_id=2)
    return fc, vehicle, gcs, rtc


def _param_set(value: float):
    return dialect.MAVLink_param_set_message(1, 1, b"TKO_ALT", value, dialect.MAV_PARAM_TYPE_REAL32)


def _arm():
    return dialect.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def test_a_keyed_fc_signs_and_answers_signed_requests(tmp_path) -> None:
    fc, _, gcs, _ = _keyed(tmp_path)
    (echo,) = of_type(gcs.send(_param_set(2.0), gcs.now + 0.01), "PARAM_VALUE")
    assert echo.param_value == 2.0 and fc.params.values["TKO_ALT"] == 2.0
    packets = [p for k in range(1, 50) for p in fc.tick(gcs.now + 0.02 * k)]
    assert packets and all(p[2] & dialect.MAVLINK_IFLAG_SIGNED for p in packets)
    gcs.now += 1.0
    decoded = gcs.run(gcs.now + 1.5)  # pymavlink with the key verifies every packet
    assert decoded and all(m.get_signed() for m in decoded)
    assert gcs.mav.signing.badsig_count == 0
    status = of_type(decoded, "FORMATION_SIGNING_STATUS")[-1]
    assert status.key_id == KEY.key_id and status.flags & dialect.FORMATION_SIGNING_FLAGS_ON
    assert status.accepted >= 1


def test_unsigned_param_set_and_command_get_no_answer_and_are_counted(tmp_path) -> None:
    fc, _, gcs, _ = _keyed(tmp_path)
    _sign(gcs, None)
    assert gcs.send(_param_set(3.0), gcs.now + 0.01) == []
    assert gcs.send(_arm(), gcs.now + 0.01) == []
    assert fc.params.values["TKO_ALT"] != 3.0 and not fc.mode_state.armed
    assert fc.signing.state.counts.unsigned == 2


def test_wrong_key_tampered_and_replayed_packets_are_dropped_and_counted(tmp_path) -> None:
    fc, _, gcs, _ = _keyed(tmp_path)
    _sign(gcs, SigningKey.from_passphrase("guess"))
    assert gcs.send(_param_set(3.0), gcs.now + 0.01) == []
    _sign(gcs, KEY, link_id=2)
    packet = bytearray(gcs.encode(_param_set(3.0)))
    packet[10] ^= 0x40  # the value's bytes; the CRC fixed, so only the signature tells
    body_end = 10 + packet[1]
    crc_extra = dialect.MAVLink_param_set_message.crc_extra
    crc = dialect.x25crc(bytes(packet[1:body_end]) + bytes((crc_extra,))).crc
    packet[body_end : body_end + 2] = crc.to_bytes(2, "little")
    assert gcs.send_raw(bytes(packet), gcs.now + 0.01) == []
    assert fc.params.values["TKO_ALT"] != 3.0
    arm = gcs.encode(_arm())
    (ack,) = of_type(gcs.send_raw(arm, gcs.now + 0.01), "COMMAND_ACK")
    assert ack.result == dialect.MAV_RESULT_ACCEPTED and fc.mode_state.armed
    gcs.send(
        dialect.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0), gcs.now + 0.01
    )
    assert not fc.mode_state.armed
    assert gcs.send_raw(arm, gcs.now + 0.01) == []  # the captured signed ARM, sent again
    assert not fc.mode_state.armed
    counts = fc.signing.state.counts
    assert (counts.bad_signature, counts.replay) == (2, 1)


def _disarm():
    return dialect.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)


def test_setup_signing_rules(tmp_path) -> None:
    fc, _, gcs, _ = _keyed(tmp_path)
    _sign(gcs, None)
    assert gcs.send(_setup(NEW_KEY), gcs.now + 0.01) == []  # unsigned once keyed: dropped
    _sign(gcs, NEW_KEY)
    assert gcs.send(_setup(NEW_KEY), gcs.now + 0.01) == []  # signed with the wrong key
    assert fc.signing.state.key == KEY
    _sign(gcs, KEY, link_id=2)
    (text,) = of_type(gcs.send(_setup(NEW_KEY, target=0), gcs.now + 0.01), "STATUSTEXT")
    assert text.text == "SETUP_SIGNING: not addressed to this FC"  # a broadcast key: no
    assert gcs.send(_setup(NEW_KEY, target=9), gcs.now + 0.01) == []  # another FC's
    gcs.send(_arm(), gcs.now + 0.01)
    assert fc.mode_state.armed
    (text,) = of_type(gcs.send(_setup(NEW_KEY), gcs.now + 0.01), "STATUSTEXT")
    assert text.text == "SETUP_SIGNING: refused while armed" and fc.signing.state.key == KEY
    gcs.send(_disarm(), gcs.now + 0.01)
    assert not fc.mode_state.armed
    replies = fc.handle_datagram(gcs.encode(_setup(NEW_KEY)), gcs.now + 0.01)
    _sign(gcs, NEW_KEY)  # as MAVProxy does: the new key right after sending it
    (text,) = of_type(gcs._decode(replies), "STATUSTEXT")
    assert text.text == f"Signing on, key {NEW_KEY.key_id_hex}" and text.get_signed()
    assert fc.signing.state.key == NEW_KEY
    _sign(gcs, KEY, link_id=2)
    assert gcs.send(_param_set(2.5), gcs.now + 0.01) == []  # the old key is refused now
    _sign(gcs, NEW_KEY)
    assert of_type(gcs.send(_param_set(2.5), gcs.now + 0.01), "PARAM_VALUE")
    assert fc.signing.state.counts.setup_refused == 2
    off = dialect.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)
    replies = fc.handle_datagram(gcs.encode(off), gcs.now + 0.01)
    _sign(gcs, None)
    (text,) = of_type(gcs._decode(replies), "STATUSTEXT")
    assert text.text == "Signing off" and not fc.signing.keyed
    assert of_type(gcs.send(_param_set(2.0), gcs.now + 0.01), "PARAM_VALUE")


def test_the_key_survives_a_reboot_and_a_new_boot(tmp_path) -> None:
    flash = MemoryFlash()
    fc, _, gcs, rtc = _keyed(tmp_path, flash)
    record = json.loads(flash.documents[signing_document(1)])
    assert record["key"] == KEY.hex() and record["format"] == "formation-fc-signing"
    fc.reboot(gcs.now)
    assert fc.signing.state.key == KEY
    _sign(gcs, None)
    assert gcs.send(_param_set(3.0), gcs.now + 0.01) == []
    again, _, gcs2 = booted(flash, rtc_s=rtc)  # a new process on the same flash
    assert again.signing.state.key == KEY
    assert gcs2.send(_param_set(3.0), gcs2.now + 0.01) == []
    assert again.params.values["TKO_ALT"] != 3.0 and again.signing.state.counts.unsigned >= 1


def test_a_packet_captured_before_a_reboot_cannot_be_replayed_after_it(tmp_path) -> None:
    flash = MemoryFlash()
    fc, _, gcs, rtc = _keyed(tmp_path, flash)
    arm = gcs.encode(_arm())  # captured, never delivered
    rtc.now_s += 5
    again, _, gcs2 = booted(flash, rtc_s=rtc)
    assert gcs2.send_raw(arm, gcs2.now + 0.01) == [] and not again.mode_state.armed
    assert again.signing.state.counts.replay == 1


def test_an_unreadable_record_locks_the_fc(tmp_path) -> None:
    flash = MemoryFlash({signing_document(1): b'{"format": "formation-fc-signing", "key": 7}'})
    fc, _, gcs = booted(flash, rtc_s=FakeRtc())
    assert fc.signing.locked and signing_document(1) + ".corrupt" in flash.documents
    assert gcs.send(_param_set(3.0), gcs.now + 0.01) == []
    assert of_type(gcs.send(_setup(KEY), gcs.now + 0.01), "STATUSTEXT")
    assert fc.signing.keyed and not fc.signing.locked


def test_wrong_link_is_decided_before_the_signature(tmp_path) -> None:
    fc, _, gcs, rtc = _keyed(tmp_path)
    neighbour = SigningState(KEY, rtc)
    mav = make_mav(2, 1)
    state = dialect.MAVLink_formation_neighbour_state_message(0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0)
    broadcast = encode(state, mav, neighbour)
    fc.handle_datagram(broadcast, gcs.now + 0.01, LinkPath.UNICAST)  # relayed to the API port
    assert fc.signing.state.counts.wrong_link == 1 and fc.signing.state.streams == 0
    fc.handle_datagram(broadcast, gcs.now + 0.02, LinkPath.NEIGHBOUR)  # the genuine copy
    assert fc.signing.state.counts.replay == 0 and fc.signing.state.streams == 1
    command = gcs.encode(_arm())
    assert fc.handle_datagram(command, gcs.now + 0.03, LinkPath.NEIGHBOUR) == []
    assert fc.signing.state.counts.wrong_link == 2 and not fc.mode_state.armed


def test_the_edge_spots_an_unsigned_setup_signing(tmp_path) -> None:
    """What a SITL bound beyond loopback drops from sources off the host."""
    from sitl.runtime.udp import holds_unsigned_setup_signing

    mav = make_mav(255, 190)
    setup = _setup(KEY).pack(mav)
    heartbeat = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    signed = encode(_setup(KEY), mav, SigningState(KEY, FakeRtc()))
    assert holds_unsigned_setup_signing(setup)
    assert holds_unsigned_setup_signing(heartbeat + setup)
    assert not holds_unsigned_setup_signing(heartbeat)
    assert not holds_unsigned_setup_signing(signed)  # (a key holder's: the FC judges it)
    assert not holds_unsigned_setup_signing(b"\xfd")
