"""Vehicle registry: discovery by HEARTBEAT, per-vehicle state, one parser per peer.

Inbound MAVLink is parsed with one pymavlink parser per peer address (the parser is
stateful; :class:`ParserTable`) and dispatched by a message-type -> handler table. A vehicle
is a (system id, component id) that has sent a HEARTBEAT that is not a ground station's; its
state holds the mode (``custom_mode``, a ``FORMATION_CUSTOM_MODE``), armed (``base_mode``), the
link (address, last heartbeat, packet counts, sequence gaps) and the last telemetry of each
type. FORMATION_LINK_STATS from the vehicle's ESP32 bridge (component 240) are filed under
the vehicle. Malformed packets (bad CRC, truncated, unparseable) and unknown message ids are
counted and dropped; nothing here raises on bad input. TIMESYNC requests are answered with
the GCS (formation) clock.

Bounds and the address rule (docs/protocol.md, section "Addresses"; docs/gcs.md):

* **Address pinning.** A vehicle's address is the source of its first HEARTBEAT. A packet
  in its name (its system and component id, or its bridge's LINK_STATS) from any other
  source is counted (``wrong_source``) and dropped, whatever it says. The address moves
  only (a) on an authenticated packet (``authenticated(msg)``, a hook for MAVLink 2 signing:
  "signed with the right key"; none is authenticated without it), (b) when the pinned
  address has been silent for ``move_after_silent_s`` (the link timeout) and one new source
  has sent ``MOVE_HEARTBEATS`` HEARTBEATs as the vehicle, or (c) by the operator
  (:meth:`VehicleRegistry.forget`, then the next HEARTBEAT pins afresh).
* **Bounded tables.** The ``expected`` vehicles (the GCS's configured ones) are always
  admitted; any other vehicle only while fewer than ``max_other_vehicles`` others are known
  (a new one is refused and counted when the table is full), and others silent for
  ``forget_after_s`` are forgotten (:meth:`VehicleRegistry.prune`). Parsers are kept for at
  most ``max_parsers`` addresses (least recently used dropped first, never a vehicle's);
  the bad-packet counts by peer for at most ``MAX_PEER_COUNTS`` peers (the rest as
  ``other``). Each kind of dropped input is logged once (:class:`WarnOnce`).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Collection
from dataclasses import dataclass, field

from firmware_model.mavlink import (
    DatagramFaults,
    Message,
    dialect,
    make_mav,
    ned_to_world,
    parse_datagram,
)
from firmware_model.mavlink.signing import SigningState
from firmware_model.warn_once import WarnOnce

log = logging.getLogger(__name__)

Address = tuple[str, int]
Msg = Message
Reply = tuple[Msg, Address]
Handler = Callable[[Msg, Address, float], list[Reply]]

Key = tuple[int, int]
"""(system id, component id) of a vehicle."""

AUTOPILOT_COMPID = dialect.MAV_COMP_ID_AUTOPILOT1
BRIDGE_COMPID = dialect.MAV_COMP_ID_UDP_BRIDGE
MODE_NAMES = {
    value: entry.name.removeprefix("FORMATION_CUSTOM_MODE_")
    for value, entry in dialect.enums["FORMATION_CUSTOM_MODE"].items()
    if not entry.name.endswith("ENUM_END")
}
"""The vehicles' flight modes by HEARTBEAT.custom_mode (docs/protocol.md, the modes table)."""
STORED_TELEMETRY = (
    "LOCAL_POSITION_NED",
    "FORMATION_STATUS",
    "SYS_STATUS",
    "ATTITUDE",
    "EXTENDED_SYS_STATE",
    "FORMATION_NEIGHBOUR_STATE",
    "COMMAND_ACK",
    "STATUSTEXT",
)
MAX_PARSERS = 256
MAX_OTHER_VEHICLES = 255
"""Vehicles outside ``expected`` a registry keeps by default (the GCS configures fewer)."""
FORGET_AFTER_S = 60.0
MOVE_HEARTBEATS = 3
MAX_PEER_COUNTS = 64


class ParserTable:
    """One pymavlink parser per peer address, for at most ``max_parsers`` addresses.

    ``get`` returns the address's parser (made on first use) and marks it most recently
    used; past the bound the least recently used parser is dropped, skipping the addresses
    ``keep()`` names (the vehicles' pinned addresses). A dropped peer's next datagram gets a
    fresh parser: a UDP datagram holds whole packets, so nothing is lost but a partial one.
    """

    def __init__(
        self,
        own_sysid: int,
        max_parsers: int = MAX_PARSERS,
        keep: Callable[[], Collection[Address]] = frozenset,
    ) -> None:
        self.own_sysid = own_sysid
        self.max_parsers = max_parsers
        self._keep = keep
        self._parsers: dict[Address, dialect.MAVLink] = {}
        self.evicted = 0
        self.signing: SigningState | None = None
        """Judges signed packets (one stream table for every address: a replay from a new
        port is still a replay); None: no signing."""

    def __len__(self) -> int:
        return len(self._parsers)

    def __contains__(self, addr: object) -> bool:
        return addr in self._parsers

    def get(self, addr: Address) -> dialect.MAVLink:
        mav = self._parsers.pop(addr, None)
        if mav is None:
            mav = make_mav(self.own_sysid, 0)
            if len(self._parsers) >= self.max_parsers:
                self._evict_one()
        self._parsers[addr] = mav  # (re)inserted last: the most recently used
        return mav

    def parse(self, data: bytes, addr: Address) -> tuple[list[Msg], DatagramFaults]:
        """``parse_datagram`` with the address's parser (and the table's signing)."""
        return parse_datagram(self.get(addr), data, self.signing)

    def _evict_one(self) -> None:
        keep = self._keep()
        for addr in self._parsers:  # oldest first; at most len(keep) skipped
            if addr not in keep:
                del self._parsers[addr]
                self.evicted += 1
                return


@dataclass
class LinkState:
    """What the GCS knows of the link to one vehicle."""

    address: Address
    first_seen_s: float
    last_packet_s: float
    last_heartbeat_s: float
    last_heartbeat_wall_s: float
    heartbeats: int = 0
    messages: int = 0
    seq_lost: int = 0
    """Messages missing from the MAVLink sequence numbers (lost or still in flight)."""
    address_changes: int = 0
    last_seq: int | None = None
    wrong_source: int = 0
    """Packets in the vehicle's name from another address (dropped)."""
    candidate: Address | None = None
    """A new source heartbeating as the vehicle (it may take over, module docstring)."""
    candidate_heartbeats: int = 0


@dataclass
class VehicleState:
    """One discovered vehicle."""

    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    link: LinkState
    last: dict[str, Msg] = field(default_factory=dict)
    """The newest message of each stored telemetry type."""
    link_stats: dict[tuple[int, int], Msg] = field(default_factory=dict)
    """FORMATION_LINK_STATS by (link_id, direction)."""
    counts: Counter[str] = field(default_factory=Counter)

    @property
    def armed(self) -> bool:
        """MAV_MODE_FLAG_SAFETY_ARMED in the last heartbeat."""
        return bool(self.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode_name(self) -> str:
        """The FORMATION_CUSTOM_MODE name of ``custom_mode`` (or ``CUSTOM_<n>``)."""
        return MODE_NAMES.get(self.custom_mode, f"CUSTOM_{self.custom_mode}")

    def link_ok(self, now_s: float, timeout_s: float) -> bool:
        """A heartbeat within ``timeout_s`` of GCS time."""
        return now_s - self.link.last_heartbeat_s <= timeout_s

    def summary(self, now_s: float, timeout_s: float) -> dict:
        """JSON-ready state."""
        out: dict = {
            "sysid": self.sysid,
            "compid": self.compid,
            "address": f"{self.link.address[0]}:{self.link.address[1]}",
            "mode": self.mode_name,
            "custom_mode": self.custom_mode,
            "armed": self.armed,
            "system_status": self.system_status,
            "link_ok": self.link_ok(now_s, timeout_s),
            "heartbeat_age_s": now_s - self.link.last_heartbeat_s,
            "heartbeats": self.link.heartbeats,
            "messages": self.link.messages,
            "seq_lost": self.link.seq_lost,
            "address_changes": self.link.address_changes,
            "wrong_source": self.link.wrong_source,
            "counts": dict(self.counts),
        }
        lpn = self.last.get("LOCAL_POSITION_NED")
        if lpn is not None:
            out["position_world_m"] = [float(v) for v in ned_to_world(lpn.x, lpn.y, lpn.z)]
        status = self.last.get("FORMATION_STATUS")
        if status is not None:
            out["formation_status"] = {
                k: getattr(status, k)
                for k in (
                    "path_error",
                    "arc_error",
                    "formation_state",
                    "estimator_health",
                    "trigger_count",
                    "ellipse_seq",
                    "ellipse_age_ms",
                )
            }
        if self.link_stats:
            out["link_stats"] = [
                {
                    "link_id": m.link_id,
                    "direction": m.direction,
                    "sent": m.sent,
                    "delivered": m.delivered,
                    "lost": m.lost,
                    "latency_p99_ms": m.latency_p99,
                }
                for m in self.link_stats.values()
            ]
        return out


@dataclass
class RxStats:
    """Inbound MAVLink counters over all peers."""

    datagrams: int = 0
    bytes: int = 0
    messages: int = 0
    crc_errors: int = 0
    malformed: int = 0
    """BAD_DATA other than a CRC error, or a datagram the parser refused."""
    truncated: int = 0
    """Datagrams that ended inside a packet."""
    unknown_ids: int = 0
    unhandled: Counter[str] = field(default_factory=Counter)
    own_echo: int = 0
    other_gcs: int = 0
    before_heartbeat: int = 0
    """Messages from a component that has not sent a heartbeat yet (dropped)."""
    handler_errors: int = 0
    wrong_source: int = 0
    """Messages in a known vehicle's name from another address (dropped)."""
    vehicles_refused: int = 0
    """HEARTBEATs of a new vehicle outside ``expected`` while the table was full."""
    vehicles_forgotten: int = 0

    @property
    def bad_total(self) -> int:
        """Every malformed datagram or packet."""
        return self.crc_errors + self.malformed + self.truncated


class VehicleRegistry:
    """Discovered vehicles and the inbound MAVLink path (module docstring)."""

    def __init__(
        self,
        own_sysid: int = 255,
        clock_ns: Callable[[], int] | None = None,
        link_timeout_s: float = 3.0,
        *,
        expected: Collection[Key] = (),
        max_other_vehicles: int = MAX_OTHER_VEHICLES,
        forget_after_s: float = FORGET_AFTER_S,
        max_parsers: int = MAX_PARSERS,
        authenticated: Callable[[Msg], bool] | None = None,
    ) -> None:
        self.own_sysid = own_sysid
        self.clock_ns = clock_ns
        self.link_timeout_s = link_timeout_s
        self.expected = frozenset(expected)
        """Vehicles always admitted (the configured ones)."""
        self.max_other_vehicles = max_other_vehicles
        self.forget_after_s = forget_after_s
        self.move_after_silent_s = link_timeout_s
        self.authenticated = authenticated
        """Whether a packet is authenticated (MAVLink 2 signing, when it lands); None: none is."""
        self.parsers = ParserTable(own_sysid, max_parsers, keep=self._pinned)
        self.vehicles: dict[Key, VehicleState] = {}
        self.stats = RxStats()
        self.peer_bad: Counter[str] = Counter()
        self.dropped = WarnOnce(log)
        self._wall_s = 0.0
        self._shared: set[Address] | None = None
        self._pinned_cache: frozenset[Address] | None = None
        self.handlers: dict[str, Handler] = {
            "HEARTBEAT": self._on_heartbeat,
            "FORMATION_LINK_STATS": self._on_link_stats,
            "TIMESYNC": self._on_timesync,
            **dict.fromkeys(STORED_TELEMETRY, self._on_telemetry),
        }
        self.on_discovered: Callable[[VehicleState], None] | None = None

    # ------------------------------------------------------------------ lookup

    def vehicle(self, sysid: int, compid: int = AUTOPILOT_COMPID) -> VehicleState | None:
        """The vehicle (sysid, compid), if discovered."""
        return self.vehicles.get((sysid, compid))

    def address_of(self, sysid: int, compid: int = AUTOPILOT_COMPID) -> Address | None:
        """Where the vehicle's packets come from (None if not discovered)."""
        v = self.vehicles.get((sysid, compid))
        return None if v is None else v.link.address

    def addresses(self, expected_only: bool = False) -> list[Address]:
        """Every distinct vehicle address (``expected_only``: of the expected vehicles)."""
        return list(
            dict.fromkeys(
                v.link.address
                for key, v in self.vehicles.items()
                if not expected_only or key in self.expected
            )
        )

    def shared_addresses(self) -> set[Address]:
        """Addresses used by more than one vehicle (behind a router); cached."""
        if self._shared is None:
            seen = Counter(v.link.address for v in self.vehicles.values())
            self._shared = {a for a, n in seen.items() if n > 1}
        return self._shared

    def _pinned(self) -> frozenset[Address]:
        if self._pinned_cache is None:
            self._pinned_cache = frozenset(v.link.address for v in self.vehicles.values())
        return self._pinned_cache

    def _addresses_changed(self) -> None:
        self._shared = None
        self._pinned_cache = None

    # ------------------------------------------------------------------ table upkeep

    def forget(self, sysid: int, compid: int = AUTOPILOT_COMPID) -> bool:
        """Drop a vehicle (an operator's action: its next HEARTBEAT pins a new address)."""
        if self.vehicles.pop((sysid, compid), None) is None:
            return False
        self._addresses_changed()
        log.info("forgot vehicle %d/%d", sysid, compid)
        return True

    def prune(self, now_s: float) -> int:
        """Forget the vehicles outside ``expected`` silent for ``forget_after_s``."""
        stale = [
            key
            for key, v in self.vehicles.items()
            if key not in self.expected and now_s - v.link.last_packet_s >= self.forget_after_s
        ]
        for key in stale:
            del self.vehicles[key]
        if stale:
            self.stats.vehicles_forgotten += len(stale)
            self._addresses_changed()
        return len(stale)

    def _admit(self, key: Key, now_s: float) -> bool:
        """Whether a new vehicle ``key`` may be registered (module docstring)."""
        if key in self.expected:
            return True
        others = sum(1 for k in self.vehicles if k not in self.expected)
        if others >= self.max_other_vehicles:
            others -= self.prune(now_s)
        if others < self.max_other_vehicles:
            return True
        self.stats.vehicles_refused += 1
        self.dropped.warn(
            "registry_full",
            "vehicle %d/%d not registered: %d vehicles outside the configured ones already",
            *key,
            others,
        )
        return False

    # ------------------------------------------------------------------ inbound

    def parse(self, data: bytes, addr: Address) -> list[Msg]:
        """Decode one datagram with the peer's parser; bad packets are counted and dropped."""
        self.stats.datagrams += 1
        self.stats.bytes += len(data)
        messages, faults = self.parsers.parse(data, addr)
        stats = self.stats
        stats.crc_errors += faults.crc_errors
        stats.malformed += faults.malformed
        stats.truncated += faults.truncated
        stats.unknown_ids += faults.unknown_ids
        if faults.bad:
            peer = f"{addr[0]}:{addr[1]}"
            if peer not in self.peer_bad and len(self.peer_bad) >= MAX_PEER_COUNTS - 1:
                peer = "other"
            self.peer_bad[peer] += faults.bad
        return messages

    def handle_datagram(
        self, data: bytes, addr: Address, now_s: float, wall_s: float
    ) -> list[Reply]:
        """Parse and dispatch one datagram from ``addr`` at GCS time ``now_s``."""
        self._wall_s = wall_s
        replies: list[Reply] = []
        for msg in self.parse(data, addr):
            self.stats.messages += 1
            if msg.get_srcSystem() == self.own_sysid:
                self.stats.own_echo += 1
                continue
            if not self._from_its_address(msg, addr, now_s):
                continue
            self._account(msg, now_s)
            kind = msg.get_type()
            handler = self.handlers.get(kind)
            if handler is None:
                self.stats.unhandled[kind] += 1
                continue
            try:
                replies.extend(handler(msg, addr, now_s))
            except Exception as exc:
                self.stats.handler_errors += 1
                self.dropped.warn(
                    ("handler", kind, type(exc).__name__), "handler for %s failed: %r", kind, exc
                )
        return replies

    def _owner(self, msg: Msg) -> VehicleState | None:
        """The registered vehicle a message speaks for (the bridge's LINK_STATS: its FC's)."""
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if compid == BRIDGE_COMPID and msg.get_type() == "FORMATION_LINK_STATS":
            compid = AUTOPILOT_COMPID
        return self.vehicles.get((sysid, compid))

    def _from_its_address(self, msg: Msg, addr: Address, now_s: float) -> bool:
        """The address rule (module docstring): False drops the message."""
        v = self._owner(msg)
        if v is None or addr == v.link.address:
            return True
        link = v.link
        if self.authenticated is not None and self.authenticated(msg):
            self._move(v, addr, "an authenticated packet")
            return True
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == v.compid:
            if link.candidate != addr:
                link.candidate, link.candidate_heartbeats = addr, 0
            link.candidate_heartbeats += 1
            silent_s = now_s - link.last_packet_s
            if (
                link.candidate_heartbeats >= MOVE_HEARTBEATS
                and silent_s >= self.move_after_silent_s
            ):
                self._move(v, addr, f"{silent_s:.1f} s of silence from {link.address}")
                return True
        link.wrong_source += 1
        self.stats.wrong_source += 1
        self.dropped.warn(
            ("wrong_source", v.sysid, v.compid),
            "vehicle %d/%d is at %s:%d: dropped its packets from %s:%d",
            v.sysid,
            v.compid,
            *link.address,
            *addr,
        )
        return False

    def _move(self, v: VehicleState, addr: Address, why: str) -> None:
        link = v.link
        log.warning("vehicle %d/%d moved from %s:%d to %s:%d (%s)", v.sysid, v.compid,
                    *link.address, *addr, why)  # fmt: skip
        link.address = addr
        link.address_changes += 1
        link.candidate, link.candidate_heartbeats = None, 0
        link.last_seq = None
        self._addresses_changed()

    def _account(self, msg: Msg, now_s: float) -> None:
        """Link bookkeeping for a message from a discovered vehicle (at its address)."""
        v = self.vehicles.get((msg.get_srcSystem(), msg.get_srcComponent()))
        if v is None:
            return
        link = v.link
        link.messages += 1
        link.last_packet_s = now_s
        v.counts[msg.get_type()] += 1
        seq = msg.get_seq()
        if link.last_seq is not None:
            gap = (seq - link.last_seq - 1) % 256
            if gap < 128:
                link.seq_lost += gap
        link.last_seq = seq

    # ------------------------------------------------------------------ handlers

    def _on_heartbeat(self, msg: Msg, addr: Address, now_s: float) -> list[Reply]:
        if msg.type == dialect.MAV_TYPE_GCS:
            self.stats.other_gcs += 1
            return []
        key = (msg.get_srcSystem(), msg.get_srcComponent())
        v = self.vehicles.get(key)
        if v is None:
            if not self._admit(key, now_s):
                return []
            link = LinkState(addr, now_s, now_s, now_s, self._wall_s, messages=1)
            link.last_seq = msg.get_seq()
            v = VehicleState(
                key[0],
                key[1],
                msg.type,
                msg.autopilot,
                msg.base_mode,
                msg.custom_mode,
                msg.system_status,
                link,
            )
            v.counts["HEARTBEAT"] += 1
            self.vehicles[key] = v
            self._addresses_changed()
            log.info("discovered vehicle %d/%d at %s:%d", key[0], key[1], *addr)
            if self.on_discovered is not None:
                self.on_discovered(v)
        v.mav_type, v.autopilot = msg.type, msg.autopilot
        v.base_mode, v.custom_mode = msg.base_mode, msg.custom_mode
        v.system_status = msg.system_status
        v.link.heartbeats += 1
        v.link.last_heartbeat_s = now_s
        v.link.last_heartbeat_wall_s = self._wall_s
        return []

    def _on_telemetry(self, msg: Msg, addr: Address, now_s: float) -> list[Reply]:
        v = self.vehicles.get((msg.get_srcSystem(), msg.get_srcComponent()))
        if v is None:
            self.stats.before_heartbeat += 1
            return []
        v.last[msg.get_type()] = msg
        return []

    def _on_link_stats(self, msg: Msg, addr: Address, now_s: float) -> list[Reply]:
        v = self._owner(msg)
        if v is None:
            self.stats.before_heartbeat += 1
            return []
        v.link_stats[(msg.link_id, msg.direction)] = msg
        v.counts["FORMATION_LINK_STATS"] += 1
        return []

    def _on_timesync(self, msg: Msg, addr: Address, now_s: float) -> list[Reply]:
        if msg.tc1 != 0 or self.clock_ns is None:
            return []  # a reply to somebody else's request
        return [(dialect.MAVLink_timesync_message(self.clock_ns(), msg.ts1), addr)]

    # ------------------------------------------------------------------ report

    def summary(self, now_s: float) -> list[dict]:
        """Every vehicle, JSON-ready, by system id."""
        return [
            v.summary(now_s, self.link_timeout_s)
            for _, v in sorted(self.vehicles.items(), key=lambda kv: kv[0])
        ]
