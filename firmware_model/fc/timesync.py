"""The FC's own TIMESYNC requests and the offset it learns from the replies."""

from __future__ import annotations

from collections.abc import Callable

from firmware_model.mavlink import Message, dialect
from firmware_model.schedule import Periodic

Msg = Message


class TimeSync:
    """FC-initiated TIMESYNC: a request every ``period_s`` (0 = never), offset from replies.

    ``offset_ns`` is the peer's clock minus the FC's boot clock, from the latest reply
    whose round trip was below ``max_rtt_ns`` (NTP-style midpoint estimate).
    """

    def __init__(self, period_s: float, max_rtt_ns: int = 500_000_000) -> None:
        self.period_s = period_s
        self.max_rtt_ns = max_rtt_ns
        self.offset_ns: int | None = None
        self.rtt_ns: int | None = None
        self._requests = Periodic(period_s=period_s) if period_s > 0 else None
        """On the grid of the first tick (the FC's boot) + k * period_s."""
        self._pending: list[int] = []

    def tick(self, now_s: float, clock_ns: Callable[[float], int]) -> list[Msg]:
        """A request when one is due; ``clock_ns(now_s)`` is the FC's clock (read only then)."""
        if self._requests is None or not self._requests.due(now_s):
            return []
        own_ns = clock_ns(now_s)
        self._pending = [*self._pending[-4:], own_ns]
        return [dialect.MAVLink_timesync_message(0, own_ns)]

    def on_reply(self, tc1: int, ts1: int, own_ns: int) -> None:
        if ts1 not in self._pending:
            return  # a reply to somebody else's request
        self._pending.remove(ts1)
        rtt = own_ns - ts1
        if 0 <= rtt <= self.max_rtt_ns:
            self.rtt_ns = rtt
            self.offset_ns = tc1 - (ts1 + own_ns) // 2
