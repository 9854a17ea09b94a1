"""The project's MAVLink 2 dialect and small helpers around it.

``dialect`` is the pymavlink module generated from ``formation.xml`` (common.xml plus the
formation messages and commands) by ``scripts/gen_dialect.py``; never edit it by hand.
docs/protocol.md describes every message, command and convention.

Frames: the project's WORLD frame is x east, y north, z up, with headings counter-clockwise
from +x (east). Standard MAVLink local messages are NED: north = world y, east = world x,
down = -world z. The helpers below convert positions and velocities (the map is linear, so
the same functions apply to both) and headings. They accept floats or numpy arrays.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeAlias

import numpy as np

from . import formation_dialect as dialect
from .signing import SIGNATURE_BLOCK_LEN, SIGNED_FLAG, SigningState

Message: TypeAlias = Any
"""A MAVLink message in annotations: pymavlink's message classes get their fields as
attributes at run time (``msg.seq``, ``msg.x``), which a type checker cannot see, so a
message is typed as Any (``dialect.MAVLink_message`` at run time)."""

__all__ = [
    "MISSION_LOCAL_SCALE",
    "Message",
    "DatagramFaults",
    "parse_datagram",
    "reset_parser",
    "whole_v2_frames",
    "dialect",
    "encode",
    "heading_world_to_yaw_ned",
    "make_mav",
    "mission_local_to_world",
    "ned_to_world",
    "world_to_mission_local",
    "world_to_ned",
    "yaw_ned_to_heading_world",
]

MISSION_LOCAL_SCALE = 1e4
"""MISSION_ITEM_INT / COMMAND_INT x, y in local frames are metres * 1e4 (MAVLink spec)."""


class _NullFile:
    """File stand-in for a MAVLink object that only encodes and parses: writes go nowhere."""

    def write(self, data: bytes) -> int:
        return len(data)

    def flush(self) -> None:
        pass


def make_mav(srcSystem: int, srcComponent: int, *, robust_parsing: bool = True) -> dialect.MAVLink:
    """A MAVLink 2 encoder/parser for one endpoint (or one peer), with a no-op file.

    Use it to ``msg.pack(mav)`` outbound messages (the sender fills in sequence numbers and
    system/component ids) and to ``mav.parse_buffer(datagram)`` inbound bytes. Keep one object
    per peer: the parser is stateful. With ``robust_parsing`` (the default) a corrupted
    packet comes back as a ``BAD_DATA`` message instead of raising.
    """
    mav = dialect.MAVLink(_NullFile(), srcSystem=srcSystem, srcComponent=srcComponent)
    mav.robust_parsing = robust_parsing
    return mav


_SCALARS = (float, int, np.floating, np.integer)  # the telemetry path's fast case


def _wrap(angle):
    """Wrap to (-pi, pi]: ``atan2(sin a, cos a)``."""
    if isinstance(angle, _SCALARS):
        return math.atan2(math.sin(angle), math.cos(angle))
    result = np.arctan2(np.sin(angle), np.cos(angle))
    return float(result) if np.ndim(result) == 0 else result


def _out(value):
    if isinstance(value, _SCALARS):
        return float(value)
    return float(value) if np.ndim(value) == 0 else np.asarray(value)


def _negated(value):
    return -float(value) if isinstance(value, _SCALARS) else _out(-np.asarray(value))


def world_to_ned(x_east, y_north, z_up):
    """World (x east, y north, z up) -> MAVLink local NED ``(north, east, down)``.

    Positions and velocities alike (e.g. LOCAL_POSITION_NED x, y, z and vx, vy, vz).
    """
    return _out(y_north), _out(x_east), _negated(z_up)


def ned_to_world(north, east, down):
    """MAVLink local NED ``(north, east, down)`` -> world ``(x_east, y_north, z_up)``."""
    return _out(east), _out(north), _negated(down)


def heading_world_to_yaw_ned(theta):
    """World heading (CCW from east) -> NED yaw (clockwise from north): ``wrap(pi/2 - theta)``.

    Rates convert with a sign flip only: ``yawspeed_ned = -theta_dot``.
    """
    if isinstance(theta, _SCALARS):
        return _wrap(math.pi / 2 - float(theta))
    return _wrap(np.pi / 2 - np.asarray(theta, dtype=float))


def yaw_ned_to_heading_world(yaw):
    """NED yaw (clockwise from north) -> world heading (CCW from east): ``wrap(pi/2 - yaw)``."""
    if isinstance(yaw, _SCALARS):
        return _wrap(math.pi / 2 - float(yaw))
    return _wrap(np.pi / 2 - np.asarray(yaw, dtype=float))


def world_to_mission_local(x_east: float, y_north: float) -> tuple[int, int]:
    """World x/y -> MISSION_ITEM_INT ``(x, y)`` in MAV_FRAME_LOCAL_NED: (north, east) * 1e4.

    Used for MAV_CMD_NAV_FORMATION_ORBIT's centre. Rounds to the nearest 0.1 mm.
    """
    return round(float(y_north) * MISSION_LOCAL_SCALE), round(float(x_east) * MISSION_LOCAL_SCALE)


def mission_local_to_world(x: int, y: int) -> tuple[float, float]:
    """MISSION_ITEM_INT ``(x, y)`` in MAV_FRAME_LOCAL_NED -> world ``(x_east, y_north)`` in m."""
    return y / MISSION_LOCAL_SCALE, x / MISSION_LOCAL_SCALE


@dataclass
class DatagramFaults:
    """What was wrong in one datagram (all zero for a clean one)."""

    crc_errors: int = 0
    malformed: int = 0  # BAD_DATA other than a CRC error, or a datagram the parser refused
    truncated: int = 0  # the datagram ended inside a packet
    unknown_ids: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    """Good packets refused by the receiver's ``admit`` rule or by signing, by cause
    (``unsigned``, ``bad_signature``, ``replay``, or the admit rule's cause)."""

    @property
    def bad(self) -> int:
        return self.crc_errors + self.malformed + self.truncated


def reset_parser(mav: dialect.MAVLink) -> None:
    """Forget a partial packet (a UDP datagram carries whole packets, so the rest never comes)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = dialect.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def parse_datagram(
    mav: dialect.MAVLink,
    data: bytes,
    signing: SigningState | None = None,
    admit: Callable[[Message], str] | None = None,
) -> tuple[list[Message], DatagramFaults]:
    """Decode one datagram with a peer's parser; bad and unknown packets are counted, not kept.

    Never raises: a datagram pymavlink refuses counts as malformed and resets the parser.
    A datagram of whole MAVLink 2 packets (what every MAVLink tool sends over UDP), signed
    or not, takes a fast path with the same result; anything else goes through pymavlink's
    parser (which never holds a key here: signatures are judged by ``signing``).

    Each good packet is then offered to ``admit`` (the receiver's rule from the header, e.g.
    "wrong link"; "" admits) and to ``signing.verify`` (firmware_model.mavlink.signing),
    in that order, so a packet the receiver refuses never advances a signed stream. Refused
    packets are counted in ``faults.rejected`` by cause; accepted signed packets come back
    with ``msg.get_signed()`` True and their ``msg._link_id``.
    """
    frames = whole_v2_frames(data) if mav.signing.secret_key is None else None
    if frames is not None:  # (a parser given a pymavlink key judges packets itself)
        good, faults = _decode_v2_frames(mav, frames)
    else:
        good, faults = _parse_slowly(mav, data)
    if admit is None and (signing is None or not signing.keyed):
        return good, faults
    kept = []
    for msg in good:
        cause = admit(msg) if admit is not None else ""
        if not cause and signing is not None and signing.keyed:
            frame = msg.get_msgbuf()
            cause = signing.verify(
                frame, msg.get_msgId(), msg.get_srcSystem(), msg.get_srcComponent()
            )
            if not cause and frame[0] == 0xFD and frame[2] & SIGNED_FLAG:
                msg._signed = True
                msg._link_id = frame[-SIGNATURE_BLOCK_LEN]
        if cause:
            faults.rejected[cause] = faults.rejected.get(cause, 0) + 1
        else:
            kept.append(msg)
    return kept, faults


def _parse_slowly(mav: dialect.MAVLink, data: bytes) -> tuple[list[Message], DatagramFaults]:
    """pymavlink's byte-wise parser on one datagram (counted faults, never raises)."""
    faults = DatagramFaults()
    try:
        parsed = mav.parse_buffer(bytes(data)) or []
    except Exception:  # a few non-robust pymavlink paths raise
        faults.malformed += 1
        reset_parser(mav)
        return [], faults
    if mav.buf_len() > 0:
        faults.truncated += 1
        reset_parser(mav)
    good = []
    for msg in parsed:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if "CRC" in str(getattr(msg, "reason", "")):
                faults.crc_errors += 1
            else:
                faults.malformed += 1
        elif kind.startswith("UNKNOWN_"):
            faults.unknown_ids += 1
        else:
            good.append(msg)
    return good, faults


_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id
_V2_OVERHEAD = 12  # 10 header bytes + 2 CRC bytes (unsigned)
_crc16 = dialect.mcrf4xx  # fastcrc's CRC-16/MCRF4XX (pymavlink's x25crc), or None


def whole_v2_frames(data: bytes) -> list[bytes] | None:
    """The packets of a datagram made only of whole MAVLink 2 packets (signed or not), else
    None."""
    if _crc16 is None:
        return None
    frames = []
    pos, end = 0, len(data)
    while pos < end:
        if data[pos] != 0xFD or pos + _V2_OVERHEAD > end or data[pos + 2] & ~SIGNED_FLAG:
            return None  # MAVLink 1, garbage, unknown flags, a truncated header
        stop = pos + _V2_OVERHEAD + data[pos + 1]
        if data[pos + 2]:
            stop += SIGNATURE_BLOCK_LEN
        if stop > end:
            return None  # truncated
        frames.append(data[pos:stop])
        pos = stop
    return frames


def _plain_layout(msgtype: Any) -> bool:
    """No arrays and no char fields: the payload unpacks straight into the fields."""
    return all(n == 1 for n in msgtype.lengths) and not set(msgtype.native_format) & set(b"cs")


_PLAIN = {msg_id: _plain_layout(t) for msg_id, t in dialect.mavlink_map.items()}
_CRC_EXTRA = {msg_id: bytes((t.crc_extra,)) for msg_id, t in dialect.mavlink_map.items()}


def _getter(get: Callable[..., Callable], keys: list) -> Callable[[object], tuple]:
    """``get(*keys)`` (``operator.itemgetter`` or ``attrgetter``), a tuple even for one key."""
    if len(keys) == 1:
        one = get(keys[0])
        return lambda obj: (one(obj),)
    return get(*keys)


# For the plain layouts: the constructor's arguments from the unpacked wire-order values,
# and the wire-order values of a message's fields (cheaper than a comprehension per call).
_IN_ORDER = {
    msg_id: _getter(operator.itemgetter, t.orders)
    for msg_id, t in dialect.mavlink_map.items()
    if _PLAIN[msg_id]
}
_WIRE_VALUES = {
    msg_id: _getter(operator.attrgetter, t.ordered_fieldnames)
    for msg_id, t in dialect.mavlink_map.items()
    if _PLAIN[msg_id]
}


def _decode_v2_frames(
    mav: dialect.MAVLink, frames: list[bytes]
) -> tuple[list[Message], DatagramFaults]:
    """pymavlink's decode of whole MAVLink 2 packets, without its byte-wise parser (a signed
    packet is decoded as one: its signature is for ``SigningState.verify``)."""
    faults = DatagramFaults()
    good = []
    for frame in frames:
        _, length, incompat, compat, seq, system, component, id_low, id_high = (
            _V2_HEADER.unpack_from(frame)
        )
        msg_id = id_low | id_high << 16
        mav.total_packets_received += 1
        msgtype = dialect.mavlink_map.get(msg_id)
        if msgtype is None:
            faults.unknown_ids += 1
            continue
        body_end = 10 + length
        crc = frame[body_end] | frame[body_end + 1] << 8
        if _crc16(bytes(frame[1:body_end]) + _CRC_EXTRA[msg_id], 0xFFFF) != crc:
            faults.crc_errors += 1
            mav.total_receive_errors += 1
            continue
        if not _PLAIN[msg_id]:
            try:
                good.append(mav.decode(bytearray(frame)))
            except dialect.MAVError:
                faults.malformed += 1
            continue
        payload = frame[10:body_end]
        size = msgtype.unpacker.size
        if length < size:
            payload = payload + bytes(size - length)  # MAVLink 2 trims trailing zeros
        msg = msgtype(*_IN_ORDER[msg_id](msgtype.unpacker.unpack(payload[:size])))
        msg._msgbuf = bytearray(frame)
        msg._payload = frame[6:body_end]
        msg._crc = crc
        msg._header = dialect.MAVLink_header(
            msg_id, incompat, compat, length, seq, system, component
        )
        good.append(msg)
    return good, faults


def encode(msg: Message, mav: dialect.MAVLink, signing: SigningState | None = None) -> bytes:
    """``msg.pack(mav)`` (MAVLink 2, as ``mav``'s sender and sequence), the same bytes faster;
    signed by ``signing`` if it has a key.

    Messages without arrays or char fields are packed here; any other message goes through
    pymavlink's own ``pack`` (``mav`` never signs itself: ``signing`` does, with the same
    bytes as pymavlink's ``sign_packet`` for the same link id and timestamp). Like ``pack``,
    this does not advance ``mav.seq``; unlike it, it leaves the message's cached header and
    buffer as they were (``get_msgbuf`` of a message is for messages that were parsed or
    ``pack``-ed).
    """
    msg_id = msg.get_msgId()  # (not msg.id: some messages have a field of that name)
    signer = signing if signing is not None and signing.keyed else None
    keyed = signer is not None
    if _crc16 is None or not _PLAIN.get(msg_id, False) or mav.signing.sign_outgoing:
        packet = msg.pack(mav)
        if signer is not None and msg_id in _CRC_EXTRA:
            return signer.sign_frame(packet, _CRC_EXTRA[msg_id][0], _crc_from_start)
        return packet
    full = msg.unpacker.pack(*_WIRE_VALUES[msg_id](msg))
    payload = full.rstrip(b"\0") or full[:1]  # MAVLink 2 trims trailing zeros (keeps one)
    header = _V2_HEADER.pack(
        0xFD, len(payload), SIGNED_FLAG if keyed else 0, 0, mav.seq, mav.srcSystem,
        mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16,
    )  # fmt: skip
    body = header + payload
    crc = _crc16(body[1:] + _CRC_EXTRA[msg_id], 0xFFFF)
    packet = body + crc.to_bytes(2, "little")
    if signer is not None:
        return packet + signer.signature_block(packet)
    return packet


def _crc_from_start(data: bytes) -> int:
    return _crc16(data, 0xFFFF) if _crc16 is not None else dialect.x25crc(data).crc
