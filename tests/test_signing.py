"""MAVLink 2 signing (firmware_model.mavlink.signing): bytes, keys and the verifier's rules."""

from __future__ import annotations

import hashlib

import pytest
from MAVProxy.modules.mavproxy_signing import SigningModule

from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram
from firmware_model.mavlink.signing import (
    NEW_STREAM_WINDOW,
    SIGNING_EPOCH_UNIX_S,
    BadKeyError,
    SigningKey,
    SigningState,
    signing_timestamp,
)

KEY = SigningKey.from_passphrase("formation")
OTHER = SigningKey.from_passphrase("not the key")
NOW_S = 1_800_000_000.0


class FakeRtc:
    def __init__(self, now_s: float = NOW_S) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def _state(key: SigningKey | None = KEY, link_id: int = 0, **kwargs) -> SigningState:
    return SigningState(key, FakeRtc(), link_id=link_id, **kwargs)


def _heartbeat():
    return dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)


def _command():
    return dialect.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def _verify(state: SigningState, packet: bytes) -> str:
    mav = make_mav(1, 1)
    messages, faults = parse_datagram(mav, packet, signing=state)
    if messages:
        return ""
    (cause,) = faults.rejected
    return cause


def test_signed_bytes_equal_pymavlinks_for_plain_and_other_layouts() -> None:
    for msg in (_heartbeat(), dialect.MAVLink_statustext_message(6, b"hello")):
        ours = make_mav(3, 1)
        state = _state(link_id=7)
        packet = encode(msg, ours, state)
        theirs = make_mav(3, 1)
        theirs.signing.secret_key = KEY.secret
        theirs.signing.link_id = 7
        theirs.signing.sign_outgoing = True
        theirs.signing.timestamp = state.timestamp  # pymavlink signs, then adds 1
        assert packet == msg.pack(theirs)
        assert packet[2] & dialect.MAVLINK_IFLAG_SIGNED and len(packet) == 12 + packet[1] + 13


def test_pymavlink_with_the_key_accepts_our_packets_and_we_accept_its() -> None:
    state = _state()
    packet = encode(_command(), make_mav(255, 190), state)
    receiver = make_mav(1, 1)
    receiver.signing.secret_key = KEY.secret
    (msg,) = receiver.parse_buffer(packet)
    assert msg.get_type() == "COMMAND_LONG" and msg.get_signed()

    sender = make_mav(255, 190)
    sender.signing.secret_key = KEY.secret
    sender.signing.sign_outgoing = True
    sender.signing.link_id = 3
    sender.signing.timestamp = signing_timestamp(NOW_S)
    fc = _state()
    messages, faults = parse_datagram(make_mav(1, 1), _command().pack(sender), signing=fc)
    assert [m.get_type() for m in messages] == ["COMMAND_LONG"] and faults.rejected == {}
    assert messages[0].get_signed() and messages[0]._link_id == 3
    assert fc.counts.accepted == 1 and fc.streams == 1


def test_each_cause_is_named_and_counted() -> None:
    sender = _state(link_id=1)
    fc = _state()
    good = encode(_command(), make_mav(255, 190), sender)
    assert _verify(fc, good) == ""
    assert _verify(fc, good) == "replay"  # byte-identical: the stream's timestamp is used
    assert _verify(fc, _command().pack(make_mav(255, 190))) == "unsigned"
    wrong = encode(_command(), make_mav(255, 190), _state(OTHER, link_id=1))
    assert _verify(fc, wrong) == "bad_signature"
    tampered = bytearray(encode(_command(), make_mav(255, 190), sender))
    tampered[14] ^= 0x01  # param1's bytes, then the CRC fixed: only the signature tells
    body_end = 10 + tampered[1]
    crc = dialect.x25crc(bytes(tampered[1:body_end]) + bytes((152,))).crc  # COMMAND_LONG
    tampered[body_end : body_end + 2] = crc.to_bytes(2, "little")
    assert _verify(fc, bytes(tampered)) == "bad_signature"
    counts = fc.counts
    assert (counts.accepted, counts.replay, counts.unsigned, counts.bad_signature) == (1, 1, 1, 2)


def test_mavlink1_packets_are_unsigned() -> None:
    mav = dialect.MAVLink(None, 255, 190, use_native=False)
    mav.WIRE_PROTOCOL_VERSION = "1.0"
    packet = _command().pack(mav, force_mavlink1=True)
    assert packet[0] == 0xFE
    assert _verify(_state(), packet) == "unsigned"


def test_a_forged_future_timestamp_never_blocks_the_genuine_stream() -> None:
    """pymavlink stores a stream's timestamp before it checks the signature: one forged
    packet stamped 2^48-1 would then block the genuine sender for good. Here it changes
    nothing."""
    sender = _state(link_id=0)
    fc = _state()
    forged = bytearray(encode(_command(), make_mav(255, 190), sender))
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")
    assert _verify(fc, bytes(forged)) == "bad_signature"
    assert fc.streams == 0
    assert _verify(fc, encode(_command(), make_mav(255, 190), sender)) == ""


def test_a_new_stream_may_be_at_most_a_minute_behind_and_not_before_the_boot() -> None:
    rtc = FakeRtc()
    sender = SigningState(KEY, rtc)
    old = encode(_command(), make_mav(255, 190), sender)  # stamped NOW_S
    rtc.now_s = NOW_S + 61
    fc = SigningState(KEY, rtc)  # booted a minute later
    assert _verify(fc, old) == "replay"
    rtc.now_s = NOW_S + 1
    fc = SigningState(KEY, rtc)  # booted 1 s after the packet was captured
    assert fc.floor > signing_timestamp(NOW_S)
    assert _verify(fc, old) == "replay"
    assert _verify(fc, encode(_command(), make_mav(255, 190), sender)) == ""
    assert NEW_STREAM_WINDOW == 6_000_000


def test_the_stream_table_is_bounded() -> None:
    fc = _state(max_streams=4)
    for link in range(6):
        assert _verify(fc, encode(_command(), make_mav(255, 190), _state(link_id=link))) == ""
    assert fc.streams == 4 and fc.counts.streams_evicted == 2


def test_exceptions_pass_unsigned_and_no_key_checks_nothing() -> None:
    radio = dialect.MAVLink_radio_status_message(1, 2, 3, 4, 5, 6, 7).pack(make_mav(3, 68))
    state = _state(allow_unsigned={dialect.MAVLINK_MSG_ID_RADIO_STATUS})
    assert _verify(state, radio) == "" and state.counts.allowed_unsigned == 1
    unkeyed = _state(None)
    signed = encode(_command(), make_mav(255, 190), _state())
    assert (
        _verify(unkeyed, signed) == "" and _verify(unkeyed, _command().pack(make_mav(1, 1))) == ""
    )
    assert encode(_heartbeat(), make_mav(1, 1), unkeyed) == _heartbeat().pack(make_mav(1, 1))


def test_own_timestamps_follow_the_clock_and_always_grow() -> None:
    rtc = FakeRtc()
    state = SigningState(KEY, rtc)
    first = state.next_timestamp()
    assert first == signing_timestamp(NOW_S) + 1  # (the key was set at NOW_S)
    assert state.next_timestamp() == first + 1
    rtc.now_s = NOW_S - 100  # the clock stepped back: still later than anything signed
    assert state.next_timestamp() == first + 2
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.5) == 150_000


def test_a_passphrase_key_is_mavproxys_and_qgcs_sha256() -> None:
    assert KEY.secret == hashlib.sha256(b"formation").digest()
    assert KEY.secret == SigningModule.passphrase_to_key(None, "formation")
    assert SigningKey.from_hex(KEY.hex()) == KEY
    assert "id" in repr(KEY) and KEY.hex() not in repr(KEY)
    for bad in ("", "caf\u00e9"):
        with pytest.raises(BadKeyError):
            SigningKey.from_passphrase(bad)
    with pytest.raises(BadKeyError, match="64 hex digits"):
        SigningKey.from_hex("abc")
