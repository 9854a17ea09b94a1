"""The fast MAVLink paths against pymavlink's own: parse_datagram and encode.

Every message type of the dialect is packed with random field values, alone and batched
several to a datagram; the fast parse must give exactly what pymavlink's byte-wise parser
gives (the same types, field values, headers, payload and CRC, and the same fault counts),
and ``encode`` exactly the bytes of ``msg.pack``.
"""

from __future__ import annotations

import random

import pytest

from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram, whole_v2_frames

_FORMAT_RANGES = {
    "b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535),
    "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1), "q": (-(2**63), 2**63 - 1),
    "Q": (0, 2**64 - 1),
}  # fmt: skip


def _random_value(fmt: str, count: int, rng: random.Random):
    def one():
        if fmt in "fd":
            return rng.uniform(-1e3, 1e3) if rng.random() > 0.2 else 0.0
        if fmt in "cs":
            return bytes(rng.choice(b"abcxyz") for _ in range(rng.randint(0, count)))
        lo, hi = _FORMAT_RANGES[fmt]
        return rng.randint(lo, hi) if rng.random() > 0.2 else 0  # zeros: trailing trim

    if fmt in "cs":
        return one()
    return one() if count == 1 else [one() for _ in range(count)]


def _random_message(msgtype: type, rng: random.Random):
    fmt = msgtype.native_format.decode()
    values = []
    for name in msgtype.fieldnames:
        i = msgtype.ordered_fieldnames.index(name)  # the wire position gives the format
        values.append(_random_value(fmt[1 + i], msgtype.array_lengths[i] or 1, rng))
    return msgtype(*values)


def _slow(data: bytes):
    """pymavlink's own parser (the general path), on a fresh peer parser."""
    mav = make_mav(1, 1)
    parsed = mav.parse_buffer(bytes(data)) or []
    return parsed, mav


def _same(fast, slow) -> None:
    assert [m.get_type() for m in fast] == [m.get_type() for m in slow]
    for a, b in zip(fast, slow, strict=True):
        assert a.to_dict() == b.to_dict()
        assert vars(a.get_header()) == vars(b.get_header())
        assert (a.get_msgbuf(), bytes(a.get_payload()), a.get_crc()) == (
            b.get_msgbuf(),
            bytes(b.get_payload()),
            b.get_crc(),
        )


MESSAGE_TYPES = sorted(dialect.mavlink_map.items())


@pytest.mark.parametrize("msg_id,msgtype", MESSAGE_TYPES, ids=[t.msgname for _, t in MESSAGE_TYPES])
def test_fast_path_decodes_every_message_like_pymavlink(msg_id: int, msgtype: type) -> None:
    rng = random.Random(msg_id)
    sender = make_mav(7, 42)
    for _ in range(3):
        data = _random_message(msgtype, rng).pack(sender)
        assert whole_v2_frames(data) is not None  # the fast path is taken
        fast, faults = parse_datagram(make_mav(1, 1), data)
        slow, _ = _slow(data)
        assert faults.bad == 0 and faults.unknown_ids == 0
        _same(fast, slow)


@pytest.mark.parametrize("msg_id,msgtype", MESSAGE_TYPES, ids=[t.msgname for _, t in MESSAGE_TYPES])
def test_encode_gives_the_bytes_of_pack(msg_id: int, msgtype: type) -> None:
    rng = random.Random(msg_id + 1)
    for seq in (0, 77, 255):
        sender = make_mav(rng.randint(1, 255), rng.randint(0, 255))
        sender.seq = seq
        msg = _random_message(msgtype, rng)
        assert encode(msg, sender) == msg.pack(sender)
        assert sender.seq == seq  # like pack, encode leaves the sequence to the caller


def test_encode_falls_back_to_pack_when_signing() -> None:
    sender = make_mav(1, 1)
    sender.signing.secret_key = bytes(32)
    sender.signing.sign_outgoing = True
    msg = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    packet = encode(msg, sender)
    assert packet[2] & dialect.MAVLINK_IFLAG_SIGNED and len(packet) == 12 + packet[1] + 13


def test_a_parser_with_a_signing_key_keeps_pymavlinks_judgement() -> None:
    packet = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(make_mav(255, 190))
    receiver = make_mav(1, 1)
    receiver.signing.secret_key = bytes(32)  # unsigned packets are refused without a callback
    good, faults = parse_datagram(receiver, packet)
    assert good == [] and faults.malformed == 1


def test_batched_datagram_and_faults_match_the_general_parser() -> None:
    rng = random.Random(5)
    sender = make_mav(3, 1)
    kinds = [t for _, t in MESSAGE_TYPES[:40]]
    packets = [_random_message(rng.choice(kinds), rng).pack(sender) for _ in range(12)]
    data = b"".join(packets)
    fast, faults = parse_datagram(make_mav(1, 1), data)
    slow, _ = _slow(data)
    _same(fast, slow)
    assert len(fast) == 12 and faults.bad == 0

    broken = bytearray(data)
    broken[len(packets[0]) + 12] ^= 0x5A  # the second packet's payload: a CRC error
    unknown = bytearray(packets[1])
    unknown[7:10] = (0xFF, 0xFF, 0xFF)  # a message id nobody defines
    fast, faults = parse_datagram(make_mav(1, 1), bytes(broken) + bytes(unknown))
    assert [m.get_type() for m in fast] == [m.get_type() for m in slow if m is not slow[1]]
    assert (faults.crc_errors, faults.unknown_ids, faults.malformed) == (1, 1, 0)


@pytest.mark.parametrize(
    "mangle,types,faults",
    [
        (lambda p: p[:-3], [], (0, 0, 1)),  # truncated
        (lambda p: b"\x00\x01" + p, ["HEARTBEAT"], (0, 1, 0)),  # garbage before the packet
        (lambda p: bytes([0xFD, p[1], 0x01]) + p[3:], [], (0, 0, 1)),  # signed, no signature
    ],
    ids=["truncated", "garbage", "signed-flag"],
)
def test_irregular_datagrams_take_the_general_parser(mangle, types, faults) -> None:
    packet = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(make_mav(255, 190))
    data = mangle(packet)
    assert whole_v2_frames(data) is None
    good, found = parse_datagram(make_mav(1, 1), data)
    assert [m.get_type() for m in good] == types
    assert (found.crc_errors, found.malformed, found.truncated) == faults
