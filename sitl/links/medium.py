"""The SITL's Wi-Fi medium: every vehicle's ESP32 bridge links, in simulated time.

One :class:`WifiMedium` holds, for each flight controller (FC) ``i``, three links of the
``sitl.links.link`` (one profile per vehicle, each link its own random stream)::

    uplink[i]     (FC_TO_NET)  FC -> UART -> bridge batching -> radio -> access point
    downlink[i]   (NET_TO_FC)  access point -> radio -> UART -> FC   (unicast to FC i)
    grouplink[i]  (NET_TO_FC)  access point -> radio -> UART -> FC   (broadcasts FC i hears)

and routes MAVLink bytes through them:

- **network -> FC** (:meth:`WifiMedium.to_fc`): a datagram from the UDP edge (the GCS, or a
  tool on the API port) enters ``downlink[i]`` and is delivered to FC ``i``
  (:attr:`DeliveryKind.TO_FC`).
- **FC -> network** (:meth:`WifiMedium.from_fc`): every packet the FC writes enters
  ``uplink[i]``; the datagrams the bridge makes of them (batches of whole messages) are
  delivered to the vehicle's UDP edge (:attr:`DeliveryKind.TO_EDGE`), exactly as the bridge
  sent them. The GCS is wired to the access point, so it hears everything that reached it,
  neighbour broadcasts included.
- **FC -> neighbours** (``from_fc(..., broadcast=True)``): a broadcast crosses the sender's
  uplink like any other packet (the same UART, batching, radio queue and loss state). When
  its datagram reaches the access point, the broadcast packets in it are re-sent, as one
  datagram, into ``grouplink[j]`` of every FC ``j`` that listens to the sender, each
  independently (its own loss, latency and UART), and delivered as
  :attr:`DeliveryKind.TO_LISTENER`. This is how an infrastructure BSS relays
  station-to-station traffic: to the AP, then from it as group-addressed frames, which the
  AP sends apart from its unicast queue (no ACK, no retry; after the DTIM beacon when
  stations doze). A duplicate of an uplink datagram reaches the edge again but is not
  relayed again. Keeping the group path apart from the unicast downlink also keeps the
  neighbour network independent of when the GCS's datagrams happen to arrive, so a
  scripted run (``--start-at``) gives the same formation at any speed factor.

Times are simulated seconds and must not decrease. :meth:`WifiMedium.poll` returns every
delivery due by ``now`` with its exact time; the SITL calls it every 5 ms tick, so a
datagram reaches its FC or socket at the first tick at or after its delivery time, while
the chain uplink -> group link keeps the exact sub-tick times. In bypass mode every link
is a :class:`PassThrough` (no delay, no loss, no batching; partitions still apply).

Shared airtime: every link (the stations' uplinks, the access point's unicast and relay
downlinks) transmits on one :class:`sitl.links.link.Channel`, so a frame waits for the
channel as well as for its own radio and the stations contend for airtime. See
docs/links.md for the model and figures.
"""

from __future__ import annotations

import heapq
import math
import operator
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from firmware_model.mavlink import dialect, encode, make_mav
from firmware_model.schedule import Periodic
from sitl.links.link import Channel, Direction, Link, LinkStats, duplex_links
from sitl.links.profile import LinkProfile

__all__ = [
    "BRIDGE_COMPONENT_ID",
    "BridgeReporter",
    "Delivery",
    "DeliveryKind",
    "PassThrough",
    "WifiMedium",
    "airtime_s",
    "split_frames",
]

BRIDGE_COMPONENT_ID = 240  # MAV_COMP_ID_UDP_BRIDGE
TAG_HORIZON_S = 10.0  # a broadcast still in flight this long after it was sent is forgotten


class DeliveryKind(IntEnum):
    """Where a :class:`Delivery` goes."""

    TO_FC = 0
    """A datagram from the network (the UDP edge) to FC ``index``."""
    TO_EDGE = 1
    """A datagram of FC ``index``'s bridge, to that vehicle's UDP edge (GCS, API peers)."""
    TO_LISTENER = 2
    """A broadcast of FC ``source``, relayed to the listening FC ``index``."""


class Delivery(NamedTuple):
    """One datagram leaving the medium (a tuple: cheap to make)."""

    t_s: float
    """Exact simulated delivery time (<= the ``now`` of the poll that returned it)."""
    kind: DeliveryKind
    index: int  # type: ignore[assignment]  # (shadows tuple.index, which nothing calls)
    """The receiving FC (TO_FC, TO_LISTENER) or the vehicle whose edge sends it (TO_EDGE)."""
    data: bytes
    source: int = -1
    """TO_LISTENER: the broadcasting FC; -1 otherwise."""


def split_frames(data: bytes) -> list[bytes]:
    """Cut a datagram into MAVLink frames (v2 and v1); an unparseable rest is one chunk."""
    out = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == 0xFD and i + 3 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif magic == 0xFE and i + 2 <= n:
            size = 8 + data[i + 1]
        else:
            out.append(data[i:])
            break
        out.append(data[i : i + size])
        i += size
    return out


class PassThrough:
    """A lossless, zero-latency stand-in for a :class:`~sitl.links.link.Link` (bypass mode).

    Datagrams come out as they went in, at their send time, in order. Partitions and
    ``set_down`` still drop, so a partition test also runs without link emulation.
    """

    profile: LinkProfile | None = None

    def __init__(self, direction: Direction | str) -> None:
        self.direction = Direction(direction)
        self._pending: deque[tuple[float, bytes]] = deque()
        self._partitions: list[tuple[float, float]] = []
        self._down = False
        self._n_sent = 0
        self._n_bytes = 0
        self._n_down = 0
        self._n_deliv = 0
        self._n_bytes_deliv = 0

    def send(self, now_s: float, payload: bytes) -> None:
        self._n_sent += 1
        self._n_bytes += len(payload)
        if self._down or any(s <= now_s < e for s, e in self._partitions):
            self._n_down += 1
            return
        self._pending.append((now_s, payload))

    def poll(self, now_s: float) -> list[tuple[float, bytes]]:
        out = []
        pending = self._pending
        while pending and pending[0][0] <= now_s:
            item = pending.popleft()
            self._n_deliv += 1
            self._n_bytes_deliv += len(item[1])
            out.append(item)
        return out

    def next_event_s(self) -> float | None:
        return self._pending[0][0] if self._pending else None

    def set_down(self, down: bool) -> None:
        self._down = bool(down)

    def partition(self, start_s: float, end_s: float) -> None:
        if end_s < start_s:
            raise ValueError(f"partition end {end_s} before start {start_s}")
        self._partitions.append((float(start_s), float(end_s)))

    @property
    def in_flight(self) -> int:
        return len(self._pending)

    @property
    def stats(self) -> LinkStats:
        passed = self._n_sent - self._n_down
        return LinkStats(
            messages_sent=self._n_sent,
            bytes_sent=self._n_bytes,
            datagrams_sent=self._n_sent,
            transmitted=passed,
            lost=0,
            queue_drops=0,
            uart_drops=0,
            down_drops=self._n_down,
            datagrams_delivered=self._n_deliv,
            messages_delivered=self._n_deliv,
            bytes_delivered=self._n_bytes_deliv,
            duplicated=0,
            reordered=0,
            latency_p50_ms=0.0,
            latency_p95_ms=0.0,
            latency_p99_ms=0.0,
            latency_max_ms=0.0,
            loss_rate=0.0,
            mean_burst_len=0.0,
        )


AnyLink = Link | PassThrough


class WifiMedium:
    """The bridge links of N vehicles and the routing among them (see the module doc).

    ``profiles[i]`` is vehicle ``i``'s link profile (all three links); ``listeners[i]`` the
    indices of the FCs that listen to vehicle ``i``'s broadcasts. Vehicle ``i``'s links draw
    from their own children of the ``i``-th child of ``rng`` (``rng.spawn``), so one
    vehicle's randomness depends neither on the fleet size nor on the others' traffic.
    With ``bypass`` every link is a :class:`PassThrough` and ``profiles``/``rng`` may be None.
    """

    def __init__(
        self,
        profiles: Sequence[LinkProfile] | None,
        listeners: Sequence[Sequence[int]],
        rng: np.random.Generator | None = None,
        *,
        bypass: bool = False,
    ) -> None:
        n = len(listeners)
        self.n = n
        self.bypass = bool(bypass)
        self.channel = Channel()
        """The WLAN's airtime, shared by every link."""
        if self.bypass:
            self.profiles: list[LinkProfile | None] = [None] * n
            self.uplinks: list[AnyLink] = [PassThrough(Direction.FC_TO_NET) for _ in range(n)]
            self.downlinks: list[AnyLink] = [PassThrough(Direction.NET_TO_FC) for _ in range(n)]
            self.grouplinks: list[AnyLink] = [PassThrough(Direction.NET_TO_FC) for _ in range(n)]
        else:
            if profiles is None or rng is None:
                raise ValueError("a WifiMedium needs profiles and a Generator (or bypass=True)")
            if len(profiles) != n:
                raise ValueError(f"{len(profiles)} profiles for {n} vehicles")
            self.profiles = list(profiles)
            self.uplinks, self.downlinks, self.grouplinks = [], [], []
            for profile, child in zip(profiles, rng.spawn(n), strict=True):
                up, down = duplex_links(profile, child, self.channel)
                self.uplinks.append(up)
                self.downlinks.append(down)
                group = Link(profile, Direction.NET_TO_FC, child.spawn(1)[0], channel=self.channel)
                self.grouplinks.append(group)
        for i, heard_by in enumerate(listeners):
            for j in heard_by:
                if not 0 <= j < n or j == i:
                    raise ValueError(f"vehicle index {i}: bad listener index {j}")
        self.listeners: list[tuple[int, ...]] = [tuple(h) for h in listeners]
        self.partitions: list[tuple[int, float, float]] = []
        self.delivers_at_once = self._some_link_delivers_at_once()
        """Some link can deliver a datagram at the time it was sent (bypass, or a profile
        such as ``ideal`` with no UART, airtime or latency): then what one FC sends in a
        tick can reach another FC within that tick."""
        self.down: set[int] = set()
        """Vehicles whose links are off the air (``set_down``)."""
        # Broadcast packets in flight on each uplink (packet -> send time), and relayed
        # datagrams in flight on each group link (datagram -> [source, frames, time, seen]).
        self._up_tags: list[dict[bytes, float]] = [{} for _ in range(n)]
        self._group_tags: list[dict[bytes, list]] = [{} for _ in range(n)]
        self._group_last = [-math.inf] * n
        # The links with something in flight, by kind (uplinks, downlinks, group links):
        # index -> the earliest time its poll can deliver or advance anything (-inf: sent to
        # since its last poll), and a heap of (time, kind, index) over them. An entry whose
        # time is no longer the link's (it was sent to or polled since) is stale, skipped.
        self._due_at: list[dict[int, float]] = [{}, {}, {}]
        self._heap: list[tuple[float, int, int]] = []
        self._last_poll_s = -math.inf
        self.broadcasts_sent = [0] * n
        """Broadcast packets each FC handed to the medium."""
        self.broadcasts_relayed = [0] * n
        """Broadcast packets of each FC that reached the access point (and were relayed)."""
        self.broadcasts_delivered = [[0] * n for _ in range(n)]
        """``[source][listener]``: broadcast packets of ``source`` delivered to ``listener``
        (original copies; duplicates are delivered but not counted)."""

    # ------------------------------------------------------------------ input

    def to_fc(self, index: int, now_s: float, datagram: bytes) -> None:
        """A datagram from the network (GCS, API peer) to FC ``index``, sent at ``now_s``."""
        self.downlinks[index].send(now_s, datagram)
        if self._due_at[_DOWN].get(index) != _NOW:
            self._mark(_DOWN, index, _NOW)

    def from_fc(self, index: int, now_s: float, packet: bytes, broadcast: bool = False) -> None:
        """One MAVLink packet written by FC ``index`` at ``now_s``.

        ``broadcast``: it is also a WLAN broadcast to the FCs that listen to ``index``.
        """
        if broadcast:
            _tag(self._up_tags[index], packet, now_s)
            self.broadcasts_sent[index] += 1
        self.uplinks[index].send(now_s, packet)
        if self._due_at[_UP].get(index) != _NOW:  # (most packets: already marked)
            self._mark(_UP, index, _NOW)

    def _mark(self, kind: int, index: int, t_s: float) -> None:
        """Link ``index`` of ``kind`` can next deliver or advance something at ``t_s``."""
        due_at = self._due_at[kind]
        if due_at.get(index) != t_s:
            due_at[index] = t_s
            heapq.heappush(self._heap, (t_s, kind, index))

    def _reschedule(self, kind: int, index: int, link: AnyLink) -> None:
        """After a poll: when ``link`` can next do something (unscheduled once it is empty)."""
        t = link.next_event_s()
        if t is None:
            del self._due_at[kind][index]
        else:
            self._mark(kind, index, t)

    def _some_link_delivers_at_once(self) -> bool:
        return self.bypass or not all(
            p is not None and p.delays_every_datagram for p in self.profiles
        )

    def partition(self, index: int, start_s: float, end_s: float) -> None:
        """Vehicle ``index`` off the air in ``[start_s, end_s)``: all its links drop."""
        for links in (self.uplinks, self.downlinks, self.grouplinks):
            links[index].partition(start_s, end_s)
        self.partitions.append((index, float(start_s), float(end_s)))

    def set_down(self, index: int, down: bool) -> None:
        """Vehicle ``index``'s three links drop everything sent from now on (``down``) or
        carry again (datagrams in flight still land)."""
        for links in (self.uplinks, self.downlinks, self.grouplinks):
            links[index].set_down(down)
        (self.down.add if down else self.down.discard)(index)

    def restart_links(
        self, index: int, profile: LinkProfile, rng: np.random.Generator, now_s: float
    ) -> LinkProfile | None:
        """Vehicle ``index``'s bridge restarts on ``profile``: three new links drawing from
        ``rng`` (what was in the old ones is dropped), keeping the partitions still ahead
        and the down state; returns the old profile."""
        if self.bypass:
            raise ValueError("the links are bypassed: no profile to change")
        up, down = duplex_links(profile, rng, self.channel)
        group = Link(profile, Direction.NET_TO_FC, rng.spawn(1)[0], channel=self.channel)
        old = self.profiles[index]
        self.uplinks[index], self.downlinks[index], self.grouplinks[index] = up, down, group
        self.profiles[index] = profile
        self.delivers_at_once = self._some_link_delivers_at_once()
        for _, start, end in [p for p in self.partitions if p[0] == index]:
            if end > now_s:
                for link in (up, down, group):
                    link.partition(start, end)
        if index in self.down:
            for link in (up, down, group):
                link.set_down(True)
        return old

    # ------------------------------------------------------------------ output

    def poll(self, now_s: float) -> list[Delivery]:
        """Every delivery due by ``now_s``, ordered by delivery time.

        Only the links with something due are visited (the heap of their next event
        times), uplinks, then downlinks, then group links, each kind in index order: a poll
        with nothing due costs O(1), one with k due links O(k log n), whatever the fleet.
        """
        out: list[Delivery] = []
        heap = self._heap
        if not heap or heap[0][0] > now_s:
            self._last_poll_s = now_s
            return out
        due: tuple[list[int], list[int], list[int]] = ([], [], [])
        due_at = self._due_at
        while heap and heap[0][0] <= now_s:
            t, kind, i = heapq.heappop(heap)
            if due_at[kind].get(i) == t:  # (not stale)
                due_at[kind][i] = math.inf  # (listed: a second entry of the same time is stale)
                due[kind].append(i)
        # A tag is forgotten TAG_HORIZON_S after it was made; the tags (oldest first) of a
        # link are only read when it delivers, so they are swept then, with the horizon of
        # the previous poll (a sweep at every poll would leave exactly the same tags).
        horizon = self._last_poll_s - TAG_HORIZON_S
        self._last_poll_s = now_s
        relays: list[tuple[float, int, bytes, int]] = []
        for i in sorted(due[_UP]):
            tags = self._up_tags[i]
            if tags:
                _forget_before(tags, horizon)
            link = self.uplinks[i]
            for t, data in link.poll(now_s):
                out.append(Delivery(t, DeliveryKind.TO_EDGE, i, data))
                if tags:
                    frames = [f for f in split_frames(data) if tags.pop(f, None) is not None]
                    if frames:
                        relays.append((t, i, b"".join(frames), len(frames)))
            self._reschedule(_UP, i, link)
        if relays:
            relays.sort(key=lambda r: r[0])
            group_due = due[_GROUP]
            for t, src, data, count in relays:
                self.broadcasts_relayed[src] += count
                for j in self.listeners[src]:
                    t_send = max(t, self._group_last[j])
                    self.grouplinks[j].send(t_send, data)
                    self._group_last[j] = t_send
                    _tag(self._group_tags[j], data, [src, count, t_send, False])
                    if due_at[_GROUP].get(j) != math.inf:
                        due_at[_GROUP][j] = math.inf
                        group_due.append(j)
        for j in sorted(due[_DOWN]):
            link = self.downlinks[j]
            for t, data in link.poll(now_s):
                out.append(Delivery(t, DeliveryKind.TO_FC, j, data))
            self._reschedule(_DOWN, j, link)
        for j in sorted(due[_GROUP]):
            relayed = self._group_tags[j]
            while relayed:  # forget relays old enough to be surely delivered or lost
                first = next(iter(relayed))
                if relayed[first][2] >= horizon:
                    break
                del relayed[first]
            link = self.grouplinks[j]
            for t, data in link.poll(now_s):
                hit = relayed.get(data)
                src = -1
                if hit is not None:
                    src = hit[0]
                    if not hit[3]:  # the original, not a duplicate
                        hit[3] = True
                        self.broadcasts_delivered[src][j] += hit[1]
                out.append(Delivery(t, DeliveryKind.TO_LISTENER, j, data, src))
            self._reschedule(_GROUP, j, link)
        if len(out) > 1:
            out.sort(key=_delivery_time)
        return out

    def _links(self, kind: int) -> list[AnyLink]:
        return (self.uplinks, self.downlinks, self.grouplinks)[kind]

    def next_event_s(self) -> float | None:
        """Earliest time at which :meth:`poll` can deliver or advance something, or None."""
        events = [
            self._links(kind)[i].next_event_s()
            for kind, scheduled in enumerate(self._due_at)
            for i in scheduled
        ]
        times = [t for t in events if t is not None]
        return min(times) if times else None

    @property
    def in_flight(self) -> int:
        """Messages and datagrams inside all links."""
        return sum(link.in_flight for link in (*self.uplinks, *self.downlinks, *self.grouplinks))

    # ------------------------------------------------------------------ statistics

    def stats(self, index: int) -> tuple[LinkStats, LinkStats, LinkStats]:
        """(uplink, downlink, group link) statistics of vehicle ``index``."""
        return (
            self.uplinks[index].stats,
            self.downlinks[index].stats,
            self.grouplinks[index].stats,
        )

    def broadcast_deliveries(self, source: int) -> int:
        """Broadcast packets of ``source`` delivered to its listeners, summed over listeners."""
        return sum(self.broadcasts_delivered[source])

    def report(self, sim_time_s: float) -> dict:
        """Per-vehicle link statistics and airtime, for the metrics JSON."""
        vehicles = []
        for i in range(self.n):
            up, down, group = self.stats(i)
            profile = self.profiles[i]
            air = sum(airtime_s(profile, st) for st in (up, down, group))
            vehicles.append(
                {
                    "sysid": i + 1,
                    "profile": profile.name if profile else "none",
                    "uplink": asdict(up),
                    "downlink": asdict(down),
                    "grouplink": asdict(group),
                    "airtime_s": air,
                    "listeners": [j + 1 for j in self.listeners[i]],
                    "broadcasts_sent": self.broadcasts_sent[i],
                    "broadcasts_relayed": self.broadcasts_relayed[i],
                    "broadcast_deliveries": self.broadcast_deliveries(i),
                }
            )
        return {
            "mode": "bypass" if self.bypass else "medium",
            "partitions": [[i + 1, s, e] for i, s, e in self.partitions],
            "airtime_utilisation": self.channel.busy_s / sim_time_s if sim_time_s > 0 else 0.0,
            "vehicles": vehicles,
        }


_delivery_time = operator.itemgetter(0)
_UP, _DOWN, _GROUP = 0, 1, 2  # the link kinds of the medium's schedule
_NOW = -math.inf  # a link's due time once it was sent to: its next poll


def _tag(tags: dict, key: bytes, value: object) -> None:
    """Tag ``key`` with ``value`` as the newest entry: the tags stay in time order even
    when the same bytes are sent again (a sweep from the oldest then finds every old one)."""
    tags.pop(key, None)
    tags[key] = value


def _forget_before(tags: dict[bytes, float], horizon_s: float) -> None:
    """Drop tags (insertion-ordered by time) older than ``horizon_s``: lost in flight."""
    while tags:
        first = next(iter(tags))
        if tags[first] >= horizon_s:
            return
        del tags[first]


def airtime_s(profile: LinkProfile | None, stats: LinkStats) -> float:
    """Air time the link's transmitted datagrams occupied (payload bytes estimated from the
    offered bytes scaled to the transmitted datagrams)."""
    if profile is None or not stats.transmitted:
        return 0.0
    rate = profile.radio_rate_mbps * 1e6
    per_frame = profile.airtime_overhead_us * 1e-6
    share = stats.transmitted / stats.datagrams_sent if stats.datagrams_sent else 1.0
    payload_s = stats.bytes_sent * share * 8.0 / rate if rate > 0 else 0.0
    return stats.transmitted * per_frame + payload_s


def _nan_if_empty(value: float, delivered: int) -> float:
    return value if delivered else math.nan


class BridgeReporter:
    """The ESP32 bridge of one vehicle reporting its link statistics to the GCS.

    Every ``period_s`` (first at ``phase_s``) it makes three FORMATION_LINK_STATS packets,
    with the vehicle's system id and component 240 (MAV_COMP_ID_UDP_BRIDGE): the uplink
    (FROM_VEHICLE, src = the vehicle, dst 0: GCS and neighbours), the unicast downlink
    (TO_VEHICLE, src 255) and the group link of the broadcasts it hears (TO_VEHICLE, src 0:
    several senders). The counters are cumulative, so a lost report loses nothing.
    """

    def __init__(self, index: int, sysid: int, period_s: float = 1.0, phase_s: float = 0.0):
        self.index = index
        self.sysid = sysid
        self.schedule = Periodic(period_s=period_s, start_s=phase_s)
        """On the grid ``phase_s + k * period_s`` (a late report keeps it)."""
        self._mav = make_mav(sysid, BRIDGE_COMPONENT_ID)

    def due(self, now_s: float) -> bool:
        """True (once per grid point) when the reports are due."""
        return self.schedule.due(now_s)

    def packets(
        self, now_s: float, up: LinkStats, down: LinkStats, group: LinkStats
    ) -> list[bytes]:
        """The three reports at ``now_s``."""
        to_vehicle = dialect.FORMATION_LINK_DIRECTION_TO_VEHICLE
        halves = (
            (up, dialect.FORMATION_LINK_DIRECTION_FROM_VEHICLE, self.sysid, 0),
            (down, to_vehicle, 255, self.sysid),
            (group, to_vehicle, 0, self.sysid),
        )
        out = []
        for st, direction, src, dst in halves:
            delivered = st.datagrams_delivered
            msg = dialect.MAVLink_formation_link_stats_message(
                int(now_s * 1e6),
                self.index & 0xFF,
                src,
                dst,
                direction,
                st.datagrams_sent & 0xFFFFFFFF,
                delivered & 0xFFFFFFFF,
                st.lost & 0xFFFFFFFF,
                st.duplicated & 0xFFFFFFFF,
                st.reordered & 0xFFFFFFFF,
                (st.queue_drops + st.uart_drops) & 0xFFFFFFFF,
                _nan_if_empty(st.latency_p50_ms, delivered),
                _nan_if_empty(st.latency_p95_ms, delivered),
                _nan_if_empty(st.latency_p99_ms, delivered),
                st.loss_rate,
            )
            out.append(encode(msg, self._mav))
            self._mav.seq = (self._mav.seq + 1) % 256
        return out
