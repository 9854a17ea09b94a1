"""Pure, seeded, simulated-time model of one ESP32 Wi-Fi bridge link direction.

A :class:`Link` models ONE station and ONE direction of the path between a flight
controller (FC) and the network, as seen through an ESP32 UART<->UDP bridge
(mavesp8266 / DroneBridge class).  The stages, in order, are::

    FC -> network:  send -> UART (921600 baud) -> bridge batching -> radio -> poll
    network -> FC:  send -> radio -> UART -> poll

The radio stage is: link-down/partition check, bounded FIFO (tail drop), modem
power-save wait (DTIM wake-ups), serialisation (bytes*8/rate + per-frame airtime),
Gilbert-Elliott bursty loss, base latency plus heavy-tailed jitter, optional
reordering and duplication.

The batching stage is ``sitl.links.batching``, the randomness of the radio stage
``sitl.links.draws`` and the latency statistics ``sitl.links.latency``.  The model owns
no clock, socket or thread: every call passes the simulated time ``now_s``
(non-decreasing), and all randomness comes from the ``numpy`` Generator given to the
constructor, drawn in blocks.  Same profile + same seed + same call sequence gives
bit-identical results.  The parameters are a :class:`LinkProfile`
(``sitl.links.profile``).  See ``docs/links.md``.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from dataclasses import dataclass
from enum import Enum

import numpy as np

from sitl.links.batching import Batcher
from sitl.links.draws import LinkDraws
from sitl.links.latency import LatencyHistogram
from sitl.links.profile import LinkProfile

__all__ = [
    "Channel",
    "Direction",
    "Link",
    "LinkStats",
    "duplex_links",
]


class Direction(str, Enum):
    """Which way a :class:`Link` carries data."""

    FC_TO_NET = "fc_to_net"
    """Flight controller -> UART -> bridge (batching) -> radio -> network."""
    NET_TO_FC = "net_to_fc"
    """Network -> radio -> bridge -> UART -> flight controller."""


@dataclass(frozen=True)
class LinkStats:
    """Counters and latency percentiles of one :class:`Link` (a snapshot)."""

    messages_sent: int
    """Messages passed to :meth:`Link.send`."""
    bytes_sent: int
    """Payload bytes passed to :meth:`Link.send`."""
    datagrams_sent: int
    """Datagrams offered to the radio (after batching, before queue/loss)."""
    transmitted: int
    """Datagrams that got airtime (subject to Gilbert-Elliott loss)."""
    lost: int
    """Datagrams lost on the air (Gilbert-Elliott)."""
    queue_drops: int
    """Datagrams tail-dropped by the radio FIFO."""
    uart_drops: int
    """Messages (FC->net) or datagrams (net->FC) tail-dropped by the UART buffer."""
    down_drops: int
    """Messages sent while :meth:`Link.set_down` was on, plus datagrams that
    entered the radio inside a :meth:`Link.partition` window."""
    datagrams_delivered: int
    """Original datagrams delivered (duplicates not counted)."""
    messages_delivered: int
    """Messages delivered inside original datagrams."""
    bytes_delivered: int
    """Payload bytes of original datagrams delivered."""
    duplicated: int
    """Duplicate copies delivered."""
    reordered: int
    """Original datagrams delivered after a datagram transmitted later."""
    latency_p50_ms: float
    """Median message latency (send -> delivery), ms; from a 0.5 %-wide log histogram."""
    latency_p95_ms: float
    """95th-percentile message latency, ms."""
    latency_p99_ms: float
    """99th-percentile message latency, ms."""
    latency_max_ms: float
    """Largest message latency, ms (exact)."""
    loss_rate: float
    """``lost / transmitted`` (0 when nothing was transmitted)."""
    mean_burst_len: float
    """Mean length of runs of consecutive lost datagrams (0 when none lost)."""


@dataclass
class Channel:
    """The airtime of one Wi-Fi channel, shared by every radio on it (the stations' uplinks
    and the access point's downlinks): a frame starts when its own radio *and* the channel
    are free, so stations contend for airtime. A link without a shared channel gets its own.

    Frames are scheduled in the order the links are called, not by carrier sense: a frame
    handed to the radio a little later in simulated time but earlier in program order goes
    first (the same as a lost backoff race)."""

    free_s: float = -math.inf
    """When the current frame on the air ends."""
    busy_s: float = 0.0
    """Airtime used so far."""


class Link:
    """One station, one direction: see the module docstring for the stages.

    Call :meth:`send` and :meth:`poll` with non-decreasing simulated times.  A
    scheduler can call :meth:`poll` at :meth:`next_event_s` (and query again: an
    event may move a datagram to the next stage without delivering it yet).
    """

    def __init__(
        self,
        profile: LinkProfile,
        direction: Direction | str,
        rng: np.random.Generator,
        *,
        block_size: int = 1024,
        channel: Channel | None = None,
    ) -> None:
        """Create the link; ``rng`` should be this link's own Generator (see ``duplex_links``);
        ``channel``: the Wi-Fi channel whose airtime it shares (default: its own)."""
        self.profile = profile
        self.channel = channel if channel is not None else Channel()
        self.direction = Direction(direction)
        p = profile
        up = self.direction is Direction.FC_TO_NET
        self._up = up
        self._now = -math.inf
        self._down = False
        self._partitions: list[tuple[float, float]] = []

        # UART stage.
        self._uart_spb = p.uart_bits_per_byte / p.uart_baud if p.uart_baud > 0 else 0.0
        self._uart_limit_s = p.uart_buffer_bytes * self._uart_spb
        self._uart_free = -math.inf
        # Batching stage (FC->net only).
        self._batcher = Batcher(p, self._radio) if up and p.batch_max_messages > 1 else None
        # Radio stage.
        self._radio_spb = 8.0 / (p.radio_rate_mbps * 1e6) if p.radio_rate_mbps > 0 else 0.0
        self._overhead_s = p.airtime_overhead_us * 1e-6
        self._radio_free = -math.inf
        self._track_queue = p.queue_limit_bytes > 0 or p.queue_limit_packets > 0
        self._txq: deque[tuple[float, int]] = deque()
        self._txq_bytes = 0
        self._last_inorder = -math.inf
        self._dup_s = p.duplicate_delay_ms * 1e-3
        ps_dir = p.powersave_direction
        self._ps = p.powersave_dtim_interval_ms > 0 and (
            ps_dir == "both" or ps_dir == self.direction.value
        )
        self._ps_T = p.powersave_dtim_interval_ms * 1e-3
        self._ps_W = p.powersave_awake_window_ms * 1e-3
        # DTIM wakes happen at powersave_phase_s + k * interval (public for tests/tools).
        self.powersave_phase_s = float(rng.uniform(0.0, self._ps_T)) if self._ps else 0.0
        self._ps_wake = -math.inf  # the wake that ends the current doze
        self._draws = LinkDraws(p, rng, block_size, self._ps_T)
        """Pre-drawn per-datagram randomness (a row per transmitted datagram)."""

        # Outputs: heap of (deliver_s, order, payload, sent_times, seq, is_dup); for
        # net->FC with a UART, radio arrivals go through the UART into a FIFO.
        self._heap: list[tuple[float, int, bytes, list[float], int, bool]] = []
        self._order = 0
        self._seq = 0
        self._uart_after = (not up) and self._uart_spb > 0
        self._out: deque[tuple[float, bytes, list[float], int, bool]] = deque()

        # Counters.
        self._n_msgs = 0
        self._n_bytes = 0
        self._n_dgrams = 0
        self._n_tx = 0
        self._n_lost = 0
        self._n_bursts = 0
        self._prev_lost = False
        self._n_qdrop = 0
        self._n_udrop = 0
        self._n_down = 0
        self._n_deliv = 0
        self._n_msg_deliv = 0
        self._n_bytes_deliv = 0
        self._n_dup = 0
        self._n_reord = 0
        self._max_seq = -1
        self._latency = LatencyHistogram()

    # ----------------------------------------------------------------- public API
    def send(self, now_s: float, payload: bytes) -> None:
        """Offer one message (FC->net) or one datagram (net->FC) at time ``now_s``."""
        if now_s < self._now:
            raise ValueError(f"time went backwards: {now_s} < {self._now}")
        self._now = now_s
        self._n_msgs += 1
        size = len(payload)
        self._n_bytes += size
        if self._down:
            self._n_down += 1
            return
        if not self._up:
            self._radio(now_s, payload, [now_s])
            return
        t = now_s
        spb = self._uart_spb
        if spb:
            free = self._uart_free
            if free > t:
                if self._uart_limit_s and free - t + size * spb > self._uart_limit_s + 1e-12:
                    self._n_udrop += 1
                    return
                t = free
            t += size * spb
            self._uart_free = t
        if self._batcher is not None:
            self._batcher.add(t, payload, now_s)
        else:
            self._radio(t, payload, [now_s])

    def poll(self, now_s: float) -> list[tuple[float, bytes]]:
        """Return ``(delivery_time_s, datagram)`` for all deliveries due by ``now_s``, in order."""
        if now_s < self._now:
            raise ValueError(f"time went backwards: {now_s} < {self._now}")
        self._now = now_s
        batcher = self._batcher
        if batcher is not None and batcher.parts and batcher.deadline_s <= now_s:
            batcher.flush(batcher.deadline_s)
        heap = self._heap
        out: list[tuple[float, bytes]] = []
        if self._uart_after:
            fifo = self._out
            while heap and heap[0][0] <= now_s:
                d, _, payload, sent, seq, dup = heapq.heappop(heap)
                self._uart_in(d, payload, sent, seq, dup)
            while fifo and fifo[0][0] <= now_s:
                d, payload, sent, seq, dup = fifo.popleft()
                self._deliver(d, payload, sent, seq, dup, out)
        else:
            while heap and heap[0][0] <= now_s:
                d, _, payload, sent, seq, dup = heapq.heappop(heap)
                self._deliver(d, payload, sent, seq, dup, out)
        return out

    def next_event_s(self) -> float | None:
        """Earliest time at which :meth:`poll` can deliver or advance a stage, or None."""
        t = math.inf
        if self._heap:
            t = self._heap[0][0]
        batcher = self._batcher
        if batcher is not None and batcher.parts and batcher.deadline_s < t:
            t = batcher.deadline_s
        if self._out and self._out[0][0] < t:
            t = self._out[0][0]
        return None if t == math.inf else t

    def set_down(self, down: bool) -> None:
        """Drop every message sent from now on while ``down`` (datagrams in flight still land)."""
        self._down = bool(down)

    def partition(self, start_s: float, end_s: float) -> None:
        """Drop every datagram that reaches the radio in ``[start_s, end_s)``."""
        if end_s < start_s:
            raise ValueError(f"partition end {end_s} before start {start_s}")
        self._partitions.append((float(start_s), float(end_s)))
        self._partitions.sort()

    @property
    def in_flight(self) -> int:
        """Datagrams/messages inside the link (batch, air, UART) not yet delivered."""
        batched = len(self._batcher.parts) if self._batcher is not None else 0
        return batched + len(self._heap) + len(self._out)

    @property
    def stats(self) -> LinkStats:
        """A snapshot of the counters and latency percentiles."""
        p50, p95, p99 = self._latency.percentiles_ms((0.50, 0.95, 0.99))
        return LinkStats(
            messages_sent=self._n_msgs,
            bytes_sent=self._n_bytes,
            datagrams_sent=self._n_dgrams,
            transmitted=self._n_tx,
            lost=self._n_lost,
            queue_drops=self._n_qdrop,
            uart_drops=self._n_udrop,
            down_drops=self._n_down,
            datagrams_delivered=self._n_deliv,
            messages_delivered=self._n_msg_deliv,
            bytes_delivered=self._n_bytes_deliv,
            duplicated=self._n_dup,
            reordered=self._n_reord,
            latency_p50_ms=p50,
            latency_p95_ms=p95,
            latency_p99_ms=p99,
            latency_max_ms=self._latency.max_s * 1e3,
            loss_rate=self._n_lost / self._n_tx if self._n_tx else 0.0,
            mean_burst_len=self._n_lost / self._n_bursts if self._n_bursts else 0.0,
        )

    # ------------------------------------------------------------------- stages
    def _radio(self, t: float, payload: bytes, sent: list[float]) -> None:
        """Radio stage for a datagram reaching the radio at ``t`` (the hot path)."""
        self._n_dgrams += 1
        if self._partitions and self._partitioned(t):
            self._n_down += 1
            return
        size = len(payload)
        if self._track_queue:
            q = self._txq
            while q and q[0][0] <= t:
                self._txq_bytes -= q.popleft()[1]
            p = self.profile
            if (p.queue_limit_packets and len(q) >= p.queue_limit_packets) or (
                p.queue_limit_bytes and self._txq_bytes + size > p.queue_limit_bytes
            ):
                self._n_qdrop += 1
                return
        draws = self._draws
        i = draws.take()
        start = t
        if self._ps:
            if t < self._ps_wake:  # still dozing: wait for the wake already decided
                start = self._ps_wake
            else:
                phase = (t - self.powersave_phase_s) % self._ps_T
                if phase >= self._ps_W:  # dozing: next DTIM wake, maybe missed
                    start = t + (self._ps_T - phase) + draws.missed_wakes_s[i]
                    self._ps_wake = start
        if self._radio_free > start:
            start = self._radio_free
        channel = self.channel
        if channel.free_s > start:
            start = channel.free_s
        airtime = size * self._radio_spb + self._overhead_s
        done = start + airtime
        self._radio_free = done
        channel.free_s = done
        channel.busy_s += airtime
        if self._track_queue:
            self._txq.append((done, size))
            self._txq_bytes += size
        self._n_tx += 1
        if draws.lost[i]:
            self._n_lost += 1
            if not self._prev_lost:
                self._n_bursts += 1
            self._prev_lost = True
            return
        self._prev_lost = False
        d = done + draws.latency_s[i]
        if self.profile.in_order:
            if d < self._last_inorder:
                d = self._last_inorder
            self._last_inorder = d
        d += draws.reorder_s[i]
        seq = self._seq
        self._seq = seq + 1
        order = self._order
        heapq.heappush(self._heap, (d, order, payload, sent, seq, False))
        if draws.duplicate[i]:
            heapq.heappush(self._heap, (d + self._dup_s, order + 1, payload, sent, seq, True))
            self._order = order + 2
        else:
            self._order = order + 1

    def _uart_in(self, d: float, payload: bytes, sent: list[float], seq: int, dup: bool) -> None:
        """Net->FC: a datagram off the air at ``d`` is written to the FC UART."""
        spb = self._uart_spb
        size = len(payload)
        t = d
        free = self._uart_free
        if free > t:
            if self._uart_limit_s and free - t + size * spb > self._uart_limit_s + 1e-12:
                self._n_udrop += 1
                return
            t = free
        t += size * spb
        self._uart_free = t
        self._out.append((t, payload, sent, seq, dup))

    def _deliver(
        self,
        d: float,
        payload: bytes,
        sent: list[float],
        seq: int,
        dup: bool,
        out: list[tuple[float, bytes]],
    ) -> None:
        out.append((d, payload))
        if dup:
            self._n_dup += 1
            return
        self._n_deliv += 1
        self._n_msg_deliv += len(sent)
        self._n_bytes_deliv += len(payload)
        if seq < self._max_seq:
            self._n_reord += 1
        else:
            self._max_seq = seq
        self._latency.add(d, sent)

    # ------------------------------------------------------------------ helpers
    def _partitioned(self, t: float) -> bool:
        parts = self._partitions
        while parts and parts[0][1] <= t:  # radio entry times are non-decreasing
            parts.pop(0)
        return any(s <= t < e for s, e in parts)


def duplex_links(
    profile: LinkProfile, rng: np.random.Generator, channel: Channel | None = None
) -> tuple[Link, Link]:
    """Both directions of one station, each with its own child Generator of ``rng``, on
    ``channel`` (shared) or each on its own."""
    up_rng, down_rng = rng.spawn(2)
    return (
        Link(profile, Direction.FC_TO_NET, up_rng, channel=channel),
        Link(profile, Direction.NET_TO_FC, down_rng, channel=channel),
    )
