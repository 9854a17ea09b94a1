"""The operator's MAVLink link to the fleet: one UDP socket, asyncio, one parser per peer.

The operator client talks to each vehicle's API port (PX4-style: the vehicle answers
whoever sends to it), not to the ground station's 14550, so it runs beside ``formation gcs``
and beside QGroundControl or MAVProxy. Its socket is its own (an ephemeral port by
default). Vehicle ``k`` is at ``vehicles[k]``; by default ``127.0.0.1:14540 + k - 1`` (the
SITL); against real ESP32 bridges pass their addresses.

* Outbound messages are encoded as system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER)
  with one sequence counter; a GCS HEARTBEAT goes to every vehicle at 1 Hz while connected
  (it also keeps the FCs' GCS-loss failsafe quiet).
* Inbound datagrams are parsed with the sending address's own pymavlink parser (at most
  256 addresses, :class:`gcs.vehicles.ParserTable`); every message from system ``k`` *that
  comes from vehicle k's address* (``vehicles[k]``, its host resolved when the socket
  opens) is offered to the subscriptions on ``k`` (:meth:`OperatorConnection.subscribe`),
  which the protocol clients await with timeouts. Packets in a mapped vehicle's name from
  any other source are counted (``wrong_source``), logged once and dropped: a forged
  COMMAND_ACK or PARAM_VALUE from another socket never answers a request.
  Every datagram also updates a :class:`gcs.vehicles.VehicleRegistry` (modes, armed state,
  telemetry), the same state the ground station keeps.
* An optional tap (a :class:`gcs.operator.tlog.TlogWriter`) records every packet sent and
  received.
* With a ``signing_key`` every packet is signed (``link_id``; gcs.mavlink_link explains the
  ids) and signed answers are verified before they answer a request (a bad signature or a
  replay is dropped and counted in ``signing.counts``); unsigned ones are accepted.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass

from firmware_model.mavlink import Message, dialect, encode, make_mav
from firmware_model.mavlink.signing import SigningKey
from firmware_model.warn_once import WarnOnce
from gcs.mavlink_link import cli_link_id, ground_signing
from gcs.operator.tlog import TlogWriter
from gcs.vehicles import ParserTable, VehicleRegistry

log = logging.getLogger(__name__)

Address = tuple[str, int]
Msg = Message

GCS_SYSID = 255
GCS_COMPID = dialect.MAV_COMP_ID_MISSIONPLANNER
VEHICLE_COMPID = dialect.MAV_COMP_ID_AUTOPILOT1
DEFAULT_API_HOST = "127.0.0.1"
DEFAULT_API_BASE = 14540
HEARTBEAT_PERIOD_S = 1.0


def default_vehicles(
    api_host: str = DEFAULT_API_HOST, api_base: int = DEFAULT_API_BASE, count: int = 5
) -> dict[int, Address]:
    """The SITL's address map: system id k at ``api_host:api_base + k - 1``."""
    if not 1 <= count <= 254:
        raise ValueError(f"count must be 1..254 (system ids), got {count}")
    if not 1 <= api_base <= 65535 - count + 1:
        raise ValueError(f"api_base {api_base}: ports {api_base}..{api_base + count - 1} invalid")
    return {k: (api_host, api_base + k - 1) for k in range(1, count + 1)}


class Subscription:
    """Messages from one vehicle, of some types, queued until awaited."""

    def __init__(
        self,
        conn: OperatorConnection,
        sysid: int,
        types: Collection[str],
        where: Callable[[Msg], bool] | None,
    ) -> None:
        self._conn = conn
        self.sysid = sysid
        self.types = frozenset(types)
        self._where = where
        self._queue: asyncio.Queue[Msg] = asyncio.Queue()

    def offer(self, msg: Msg) -> None:
        if msg.get_type() in self.types and (self._where is None or self._where(msg)):
            self._queue.put_nowait(msg)

    def empty(self) -> bool:
        """Nothing queued."""
        return self._queue.empty()

    async def get(self, timeout_s: float) -> Msg | None:
        """The next message, or None after ``timeout_s``."""
        if not self._queue.empty():
            return self._queue.get_nowait()
        try:
            return await asyncio.wait_for(self._queue.get(), max(0.0, timeout_s))
        except asyncio.TimeoutError:
            return None

    def close(self) -> None:
        self._conn._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class ConnectionStats:
    """Traffic counters."""

    datagrams_in: int = 0
    datagrams_out: int = 0
    messages_in: int = 0
    bad_packets: int = 0
    send_errors: int = 0
    unknown_sources: int = 0
    """Messages from a system id outside the vehicle map (kept in the registry only)."""
    wrong_source: int = 0
    """Messages in a mapped vehicle's name from another address (dropped)."""


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, conn: OperatorConnection) -> None:
        self._conn = conn

    def datagram_received(self, data: bytes, addr: tuple) -> None:
        self._conn._on_datagram(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable: vehicle not up
        log.debug("UDP error: %s", exc)


def _is_loopback(host: str) -> bool:
    return host == "localhost" or host.startswith("127.")


class OperatorConnection:
    """The operator's socket, encoder, parsers, subscriptions, heartbeat and tap."""

    def __init__(
        self,
        vehicles: Mapping[int, Address],
        *,
        sysid: int = GCS_SYSID,
        compid: int = GCS_COMPID,
        tlog: TlogWriter | None = None,
        heartbeat_period_s: float = HEARTBEAT_PERIOD_S,
        signing_key: SigningKey | None = None,
        link_id: int | None = None,
    ) -> None:
        for k, addr in vehicles.items():
            if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 254:
                raise ValueError(f"vehicle {k!r}: system id must be 1-254")
            if not (isinstance(addr, tuple) and len(addr) == 2 and 1 <= int(addr[1]) <= 65535):
                raise ValueError(f"vehicle {k}: address {addr!r} is not (host, port)")
        self.vehicles: dict[int, Address] = {k: (str(h), int(p)) for k, (h, p) in vehicles.items()}
        self.sysid = sysid
        self.compid = compid
        self.tlog = tlog
        self.heartbeat_period_s = heartbeat_period_s
        self.mav = make_mav(sysid, compid)
        self.registry = VehicleRegistry(
            sysid, expected=[(k, VEHICLE_COMPID) for k in self.vehicles]
        )
        self.stats = ConnectionStats()
        self._parsers = ParserTable(sysid, keep=lambda: frozenset(self._sources.values()))
        link = cli_link_id() if link_id is None else link_id
        self.signing = ground_signing(signing_key, link)
        """Signs what the operator sends, verifies what answers its requests."""
        self._parsers.signing = self.signing
        self.registry.parsers.signing = ground_signing(signing_key, link)  # (its own streams)
        self._subs: dict[int, list[Subscription]] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._heartbeat_task: asyncio.Task | None = None
        self._t0 = time.monotonic()
        self._sources: dict[int, Address] = dict(self.vehicles)
        """Where each vehicle's packets must come from (``vehicles`` with hosts resolved)."""
        self._dropped = WarnOnce(log)

    # ------------------------------------------------------------------ life cycle

    async def open(self, bind: Address | None = None) -> OperatorConnection:
        """Bind the socket (default: loopback if every vehicle is local, else 0.0.0.0,
        ephemeral port) and start the heartbeat."""
        if bind is None:
            local = all(_is_loopback(h) for h, _ in self.vehicles.values())
            bind = ("127.0.0.1" if local else "0.0.0.0", 0)
        loop = asyncio.get_running_loop()
        for k, (host, port) in self.vehicles.items():
            try:
                infos = await loop.getaddrinfo(host, port, family=socket.AF_INET)
            except OSError as exc:
                raise OSError(f"operator: vehicle {k}: cannot resolve {host}: {exc}") from None
            self._sources[k] = (str(infos[0][4][0]), int(port))
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _Protocol(self), local_addr=(bind[0], int(bind[1]))
            )
        except OSError as exc:
            raise OSError(
                exc.errno, f"operator: cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror}"
            ) from None
        self._transport = transport
        self._heartbeat_task = loop.create_task(self._heartbeats())
        return self

    @property
    def local_address(self) -> Address:
        if self._transport is None:
            raise RuntimeError("connection not open")
        host, port = self._transport.get_extra_info("sockname")[:2]
        return str(host), int(port)

    async def close(self) -> None:
        """Stop the heartbeat, close the socket and the tap (idempotent)."""
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat_task
            self._heartbeat_task = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self.tlog is not None:
            self.tlog.close()

    @property
    def is_open(self) -> bool:
        return self._transport is not None

    def now_s(self) -> float:
        """Seconds since the connection was made (the registry's clock)."""
        return time.monotonic() - self._t0

    # ------------------------------------------------------------------ sending

    def address_of(self, sysid: int) -> Address:
        try:
            return self.vehicles[sysid]
        except KeyError:
            raise ValueError(f"vehicle {sysid} is not in the address map") from None

    def encode(self, msg: Msg) -> bytes:
        packet = bytes(encode(msg, self.mav, self.signing))
        self.mav.seq = (self.mav.seq + 1) % 256
        return packet

    def send(self, sysid: int, msg: Msg) -> None:
        """Encode ``msg`` and send it to vehicle ``sysid`` (errors are counted)."""
        self.send_bytes(self.encode(msg), self.address_of(sysid))

    def send_bytes(self, packet: bytes, addr: Address) -> None:
        if self._transport is None:
            raise RuntimeError("operator connection is closed")
        try:
            self._transport.sendto(packet, addr)
        except OSError:
            self.stats.send_errors += 1
            return
        self.stats.datagrams_out += 1
        if self.tlog is not None:
            self.tlog.write_datagram(packet)

    def send_heartbeat(self) -> None:
        """One GCS HEARTBEAT to every vehicle (one encoding, one sequence number)."""
        packet = self.encode(
            dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_GCS,
                dialect.MAV_AUTOPILOT_INVALID,
                0,
                0,
                dialect.MAV_STATE_ACTIVE,
                3,
            )
        )
        for addr in dict.fromkeys(self.vehicles.values()):
            self.send_bytes(packet, addr)

    async def _heartbeats(self) -> None:
        while True:
            self.send_heartbeat()
            await asyncio.sleep(self.heartbeat_period_s)

    # ------------------------------------------------------------------ receiving

    def subscribe(
        self, sysid: int, types: Collection[str], where: Callable[[Msg], bool] | None = None
    ) -> Subscription:
        """Queue every message of ``types`` from system ``sysid`` (matching ``where``) from
        now on; subscribe before sending the request the answer belongs to."""
        sub = Subscription(self, sysid, types, where)
        self._subs.setdefault(sysid, []).append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        subs = self._subs.get(sub.sysid, [])
        with contextlib.suppress(ValueError):
            subs.remove(sub)

    def for_us(self, msg: Msg) -> bool:
        """Addressed to this client (or broadcast), if the message has target fields."""
        target = getattr(msg, "target_system", 0)
        comp = getattr(msg, "target_component", 0)
        return target in (0, self.sysid) and comp in (0, self.compid)

    def _on_datagram(self, data: bytes, addr: Address) -> None:
        self.stats.datagrams_in += 1
        if self.tlog is not None:
            self.tlog.write_datagram(data)
        now = self.now_s()
        self.registry.handle_datagram(data, addr, now, time.time())
        messages, faults = self._parsers.parse(data, addr)
        self.stats.bad_packets += faults.bad
        for msg in messages:
            self.stats.messages_in += 1
            src = msg.get_srcSystem()
            if src not in self.vehicles:
                self.stats.unknown_sources += 1
            elif addr != self._sources[src]:
                self.stats.wrong_source += 1
                self._dropped.warn(
                    ("wrong_source", src),
                    "vehicle %d is at %s:%d: dropped its packets from %s:%d",
                    src,
                    *self._sources[src],
                    *addr,
                )
                continue
            for sub in list(self._subs.get(src, ())):
                sub.offer(msg)
