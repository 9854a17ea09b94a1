"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html), pure.

A signed MAVLink 2 packet has the incompat flag 0x01 and a 13-byte block after its CRC:
``link_id`` (1 byte), ``timestamp`` (6 bytes little-endian, units of 10 us since
2015-01-01 00:00 GMT) and ``signature``, the first 6 bytes of
``sha256(secret_key + header + payload + CRC + link_id + timestamp)``. The CRC covers the
incompat byte, so signing a packet recomputes it.

:class:`SigningState` is one node's (or one link's) signing: its key, its own timestamps
(from an injected real-time clock, ``rtc_s``: Unix seconds) and the timestamp of every
stream it has accepted, a stream being (system id, component id, link id). Its rule for an
inbound packet, in this order (:meth:`SigningState.verify`):

1. Not signed (MAVLink 1, or MAVLink 2 without the flag): accepted only if the message id is
   in the state's exceptions (or the state accepts every unsigned packet, as the ground
   side does), else ``unsigned``.
2. The signature does not match the key: ``bad_signature``. Nothing changes (so a forged
   packet with a huge timestamp can never block a genuine stream, unlike pymavlink, which
   records the timestamp before it checks the signature).
3. The timestamp is not newer than the stream's last one, or, on a new stream, more than
   60 s behind this node's clock or older than the node's boot (or key change): ``replay``.
4. Accepted: the stream's timestamp is stored (at most ``MAX_STREAMS`` streams, least
   recently used forgotten first), and the node's clock adopts a newer timestamp.

Without a key nothing is checked (a signed packet is decoded like an unsigned one) and
nothing is signed. Keys: :class:`SigningKey`, 32 bytes; a passphrase becomes
``sha256(passphrase)`` as MAVProxy (``signing setup``) and QGroundControl compute it.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Callable, Collection
from dataclasses import dataclass

SIGNATURE_BLOCK_LEN = 13
SIGNED_FLAG = 0x01  # MAVLINK_IFLAG_SIGNED
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 GMT
TICKS_PER_S = 100_000  # timestamp units of 10 us
NEW_STREAM_WINDOW = 60 * TICKS_PER_S  # a new stream may be at most 1 min behind our clock
MAX_TIMESTAMP = 2**48 - 1
MAX_STREAMS = 64
KEY_LEN = 32

CAUSES = ("unsigned", "bad_signature", "replay", "wrong_link")
"""Why a packet was dropped (``wrong_link`` is decided by the receiver, before ``verify``)."""


class BadKeyError(ValueError):
    """A key that is not 32 bytes / 64 hex digits, or a passphrase that cannot be hashed."""


@dataclass(frozen=True)
class SigningKey:
    """A 32-byte MAVLink 2 signing key (never printed: ``repr`` shows its id only)."""

    secret: bytes

    def __post_init__(self) -> None:
        if not isinstance(self.secret, bytes) or len(self.secret) != KEY_LEN:
            raise BadKeyError(f"a signing key is {KEY_LEN} bytes")

    @classmethod
    def from_passphrase(cls, passphrase: str) -> SigningKey:
        """``sha256(passphrase)``: MAVProxy's and QGroundControl's key for the same text.

        MAVProxy encodes the passphrase as ASCII, QGroundControl as UTF-8; for ASCII text
        they agree (so a non-ASCII passphrase is refused here).
        """
        if not passphrase:
            raise BadKeyError("the signing passphrase is empty")
        try:
            raw = passphrase.encode("ascii")
        except UnicodeEncodeError:
            raise BadKeyError("the signing passphrase must be ASCII (as MAVProxy needs)") from None
        return cls(hashlib.sha256(raw).digest())

    @classmethod
    def from_hex(cls, text: str) -> SigningKey:
        """A key written as 64 hex digits (surrounding white space ignored)."""
        text = text.strip()
        try:
            raw = bytes.fromhex(text)
        except ValueError:
            raise BadKeyError("a signing key is 64 hex digits") from None
        if len(raw) != KEY_LEN:
            raise BadKeyError(f"a signing key is 64 hex digits, got {len(text)} characters")
        return cls(raw)

    def hex(self) -> str:
        return self.secret.hex()

    @property
    def key_id(self) -> int:
        """First 4 bytes of sha256(key), big-endian: names the key without revealing it."""
        return int.from_bytes(hashlib.sha256(self.secret).digest()[:4], "big")

    @property
    def key_id_hex(self) -> str:
        return f"{self.key_id:08x}"

    @property
    def is_zero(self) -> bool:
        """The all-zero key: SETUP_SIGNING with it (and timestamp 0) turns signing off."""
        return not any(self.secret)

    def __repr__(self) -> str:
        return f"SigningKey(id {self.key_id_hex})"


def signing_timestamp(unix_s: float) -> int:
    """A Unix time in signing timestamp units (10 us since 2015-01-01), clamped to 48 bits."""
    ticks = int((unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)
    return min(max(ticks, 0), MAX_TIMESTAMP)


def is_signed(frame: bytes) -> bool:
    """A MAVLink 2 frame with the signed flag."""
    return len(frame) > 2 and frame[0] == 0xFD and bool(frame[2] & SIGNED_FLAG)


@dataclass
class SigningCounts:
    """Packets a :class:`SigningState` judged, by outcome (cumulative)."""

    accepted: int = 0
    allowed_unsigned: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replay: int = 0
    wrong_link: int = 0
    setup_refused: int = 0
    streams_evicted: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class SigningState:
    """One node's signing: key, own timestamps, stream timestamps, counters."""

    def __init__(
        self,
        key: SigningKey | None,
        rtc_s: Callable[[], float],
        *,
        link_id: int = 0,
        allow_unsigned: Collection[int] = (),
        accept_unsigned: bool = False,
        timestamp: int = 0,
        max_streams: int = MAX_STREAMS,
    ) -> None:
        if not 0 <= link_id <= 255:
            raise ValueError(f"link_id {link_id} must be 0-255")
        self.rtc_s = rtc_s
        self.link_id = link_id
        self.allow_unsigned = frozenset(allow_unsigned)
        """Message ids accepted unsigned even with a key (the receiver's documented exceptions)."""
        self.accept_unsigned = accept_unsigned
        """Every unsigned packet is accepted (and counted as ``allowed_unsigned``): MAVProxy's
        ``allow_unsigned`` (the ground side; an FC never does this)."""
        self.max_streams = max_streams
        self.counts = SigningCounts()
        self.timestamp = min(max(int(timestamp), 0), MAX_TIMESTAMP)
        """The last timestamp this node signed with (or adopted)."""
        self.key: SigningKey | None = None
        self._streams: dict[tuple[int, int, int], int] = {}
        self.floor = 0
        self.set_key(key)

    # ------------------------------------------------------------------ key and clock

    def set_key(self, key: SigningKey | None, timestamp: int = 0) -> None:
        """Use ``key`` (None or the zero key: signing off) from now; streams start afresh,
        and no new stream may be older than now (a packet captured before cannot return)."""
        self.key = None if key is None or key.is_zero else key
        self._prefix = hashlib.sha256(self.key.secret) if self.key is not None else None
        self._streams.clear()
        self.floor = self.rtc_timestamp()
        self.timestamp = max(self.timestamp, min(int(timestamp), MAX_TIMESTAMP), self.floor)

    @property
    def keyed(self) -> bool:
        return self.key is not None

    @property
    def streams(self) -> int:
        return len(self._streams)

    def rtc_timestamp(self) -> int:
        return signing_timestamp(self.rtc_s())

    def next_timestamp(self) -> int:
        """The timestamp of the next packet: the clock, and always 1 more than the last."""
        self.timestamp = min(max(self.rtc_timestamp(), self.timestamp + 1), MAX_TIMESTAMP)
        return self.timestamp

    # ------------------------------------------------------------------ sending

    def signature_block(self, signed_body: bytes) -> bytes:
        """The 13 bytes to append to ``signed_body`` (a frame with the flag set, to its CRC)."""
        assert self._prefix is not None
        head = bytes((self.link_id,)) + self.next_timestamp().to_bytes(6, "little")
        digest = self._prefix.copy()
        digest.update(signed_body)
        digest.update(head)
        return head + digest.digest()[:6]

    def sign_frame(self, frame: bytes, crc_extra: int, crc16: Callable[[bytes], int]) -> bytes:
        """An unsigned MAVLink 2 frame, signed: flag set, CRC recomputed, block appended.

        Without a key, the frame unchanged. ``crc16(data)`` is CRC-16/MCRF4XX from 0xFFFF.
        """
        if self._prefix is None or frame[0] != 0xFD:
            return frame
        body = bytearray(frame[:-2])
        body[2] |= SIGNED_FLAG
        crc = crc16(bytes(body[1:]) + bytes((crc_extra,)))
        body += crc.to_bytes(2, "little")
        return bytes(body) + self.signature_block(bytes(body))

    # ------------------------------------------------------------------ receiving

    def verify(self, frame: bytes, msg_id: int, sysid: int, compid: int) -> str:
        """Judge one inbound frame (whose CRC was good): "" to accept it, else the cause.

        Without a key every packet is accepted and nothing is counted.
        """
        if self._prefix is None:
            return ""
        counts = self.counts
        if not is_signed(frame):
            if self.accept_unsigned or msg_id in self.allow_unsigned:
                counts.allowed_unsigned += 1
                return ""
            counts.unsigned += 1
            return "unsigned"
        if len(frame) < 12 + SIGNATURE_BLOCK_LEN + frame[1]:
            counts.bad_signature += 1
            return "bad_signature"
        digest = self._prefix.copy()
        digest.update(frame[:-6])
        if not hmac.compare_digest(digest.digest()[:6], bytes(frame[-6:])):
            counts.bad_signature += 1
            return "bad_signature"
        link_id = frame[-13]
        stamp = int.from_bytes(frame[-12:-6], "little")
        stream = (sysid, compid, link_id)
        last = self._streams.get(stream)
        if last is not None:
            if stamp <= last:
                counts.replay += 1
                return "replay"
        elif stamp < self.floor or stamp + NEW_STREAM_WINDOW < self.timestamp:
            counts.replay += 1
            return "replay"
        self._commit(stream, stamp)
        counts.accepted += 1
        return ""

    def _commit(self, stream: tuple[int, int, int], stamp: int) -> None:
        streams = self._streams
        streams.pop(stream, None)
        if len(streams) >= self.max_streams:
            del streams[next(iter(streams))]  # the least recently used
            self.counts.streams_evicted += 1
        streams[stream] = stamp
        if stamp > self.timestamp:
            self.timestamp = stamp
