"""The FC's MAVLink port: bytes in, handled messages, bytes out, and their counters.

:class:`MavlinkPort` owns the FC's pymavlink MAVLink object (parser and encoder). Parsing
never raises: CRC errors, malformed and truncated packets (a partial packet at the end of a
datagram: the bridge writes whole datagrams, so the rest never comes) and unknown message
ids are counted in ``stats`` and dropped. Messages whose ``target_system`` /
``target_component`` is neither 0 (broadcast) nor this FC's are ignored, as are echoes of
this FC's own packets. A message with a field outside its envelope
(``firmware_model.mavlink.envelope``) is dropped and counted by cause in
``stats.dropped``, with one warning per cause; a handler that raises is counted and warned
once per message type. Nothing the FC sends can raise: a message that cannot be encoded is
counted there too and left out.

Signing (``firmware_model.fc.signing_service``): before any of that, each packet passes the
FC's link rule (``admit``) and its signature check (``signing``); a refused packet is
counted in the signing counters by cause, warned about once per cause, and gets no answer.
Once the FC has a key, everything it sends is signed.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from firmware_model.mavlink import Message, encode, make_mav, parse_datagram
from firmware_model.mavlink.envelope import check_message
from firmware_model.mavlink.signing import SigningState
from firmware_model.warn_once import WarnOnce

log = logging.getLogger(__name__)

Msg = Message
Handler = Callable[[Msg, float], list[Msg]]
Admit = Callable[[Msg], str]

_NO_TARGET_CHECK = frozenset({"HEARTBEAT"})


@dataclass
class EndpointStats:
    """Receive/transmit counters."""

    datagrams: int = 0
    bytes_in: int = 0
    messages: int = 0
    crc_errors: int = 0
    malformed: int = 0
    truncated: int = 0
    unknown_ids: int = 0
    other_target: int = 0
    own_echo: int = 0
    unhandled: int = 0
    handler_errors: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    """Messages dropped after parsing, by cause: ``"<MESSAGE>.<field>"`` outside its
    envelope, ``"<MESSAGE>: <reason>"`` refused by the vehicle, ``"encode <MESSAGE>"`` /
    ``"build <MESSAGE>"`` for output that could not be made (bounded: a cause per rule)."""
    messages_out: int = 0
    ellipses: int = 0
    """FORMATION_ELLIPSE packets received, first and last at these simulated times."""
    ellipse_first_s: float | None = None
    ellipse_last_s: float | None = None

    @property
    def ellipse_rate_hz(self) -> float | None:
        """Mean rate of the ellipse packets in simulated time."""
        first, last = self.ellipse_first_s, self.ellipse_last_s
        if first is None or last is None or last <= first:
            return None
        return (self.ellipses - 1) / (last - first)

    @property
    def errors(self) -> int:
        return self.crc_errors + self.malformed + self.truncated

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


class MavlinkPort:
    """Parse, filter, check and dispatch inbound messages; encode outbound ones."""

    def __init__(self, sysid: int, compid: int, dispatch: Mapping[str, Handler]) -> None:
        self.sysid = sysid
        self.compid = compid
        self.stats = EndpointStats()
        self._dispatch = dispatch
        self._warn = WarnOnce(log)
        self._mav = make_mav(sysid, compid)
        self.signing: SigningState | None = None
        """Signs what the port sends and judges what it receives (None: no signing)."""

    @property
    def handled(self) -> frozenset[str]:
        """The message types this port dispatches to a handler."""
        return frozenset(self._dispatch)

    def restart(self) -> None:
        """A new parser and sequence counter (the FC rebooted)."""
        self._mav = make_mav(self.sysid, self.compid)

    def receive(self, data: bytes, now_s: float, admit: Admit | None = None) -> list[Msg]:
        """Handle every message of one datagram (``admit``: the link rule, "" admits a
        message, else its cause); the handlers' replies."""
        self.stats.datagrams += 1
        self.stats.bytes_in += len(data)
        out: list[Msg] = []
        for msg in self._parse(data, admit):
            out.extend(self._handle(msg, now_s))
        return out

    def _parse(self, data: bytes, admit: Admit | None) -> list[Msg]:
        messages, faults = parse_datagram(self._mav, data, self.signing, admit)
        stats = self.stats
        stats.crc_errors += faults.crc_errors
        stats.malformed += faults.malformed
        stats.truncated += faults.truncated
        stats.unknown_ids += faults.unknown_ids
        for cause in faults.rejected:
            self._warn.warn(
                ("signing", cause),
                "FC %d: dropped packets (signing: %s%s)",
                self.sysid,
                cause,
                ": a link's duplicate or reordered packet, or a replay"
                if cause == "replay"
                else "",
            )
        return messages

    def _addressed_to_me(self, msg: Msg) -> bool:
        if msg.get_type() in _NO_TARGET_CHECK:
            return True
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.sysid) and component in (0, self.compid)

    def _handle(self, msg: Msg, now_s: float) -> list[Msg]:
        self.stats.messages += 1
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (self.sysid, self.compid):
            self.stats.own_echo += 1
            return []
        if not self._addressed_to_me(msg):
            self.stats.other_target += 1
            return []
        kind = msg.get_type()
        handler = self._dispatch.get(kind)
        if handler is None:
            self.stats.unhandled += 1
            self._warn.warn(("unhandled", kind), "FC %d: no handler for %s", self.sysid, kind)
            return []
        violation = check_message(msg)
        if violation is not None:
            self.drop(violation.cause, violation.detail)
            return []
        try:
            return handler(msg, now_s)
        except Exception as exc:
            self.stats.handler_errors += 1
            self._warn.warn(
                ("handler", kind), "FC %d: handler for %s failed: %r", self.sysid, kind, exc
            )
            log.debug("FC %d: handler for %s failed", self.sysid, kind, exc_info=True)
            return []

    def drop(self, cause: str, detail: str, *, warn: bool = True) -> None:
        """Count a dropped message (or output) by cause; warn once per cause (``warn``:
        not for what a lossy link does by itself, duplicates and reordering)."""
        self.stats.dropped[cause] += 1
        if warn:
            self._warn.warn(cause, "FC %d: dropped %s", self.sysid, detail)
        else:
            log.debug("FC %d: dropped %s", self.sysid, detail)

    def encode(self, messages: Sequence[Msg]) -> list[bytes]:
        """The packets of ``messages``; one that cannot be encoded is counted and left out."""
        packets = []
        for msg in messages:
            try:
                packet = encode(msg, self._mav, self.signing)
            except Exception as exc:  # a value its field cannot hold: never out of the loop
                self.drop(f"encode {msg.get_type()}", f"{msg.get_type()}, unencodable: {exc}")
                continue
            packets.append(packet)
            self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.messages_out += len(packets)
        return packets
