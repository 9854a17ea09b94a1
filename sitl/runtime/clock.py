"""The SITL's simulated clock: simulated time advancing at a speed factor of wall time.

``SimClock`` maps a wall clock (``time.monotonic`` by default, injectable for tests) to
simulated seconds; ``speed`` 1 is real time, 10 runs ten times faster. Simulated time is
advanced in fixed ticks by the owner; the clock only says when a tick is due on the wall
and how late the loop is, which is how missed deadlines are counted: a tick that runs
more than ``miss_budget_s`` (10 ms, one guidance period at 1x) of wall time after its
deadline is a missed deadline.

A loop that cannot keep up does not run a long backlog of ticks in one burst (simulated
time would then jump past its inputs, and every FC would see its ellipse stream stop):
once it is more than ``max_lag_s`` of wall time behind, the clock *slips*, i.e. it moves
its wall origin forward so the simulation runs slower than ``speed`` (like a physics
simulator's real-time factor below 1). ``slipped_s`` counts the wall time given up and
``achieved_speed`` says how fast simulated time really ran.

The clock can be *held* (the SITL control channel's ``freeze``): while held no tick is due
and simulated time stands still; :meth:`SimClock.release` moves the wall origin forward by
the held wall time, so the ticks after it are neither late nor counted as slipped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class DeadlineStats:
    """Lateness of ticks against their wall-clock deadlines."""

    ticks: int = 0
    missed: int = 0
    max_late_s: float = 0.0
    slipped_s: float = 0.0
    """Wall seconds the clock gave up because the loop was more than max_lag_s behind."""
    max_early_s: float = 0.0
    """The most wall time a tick ran before its deadline (the loop runs ticks ahead)."""


class SimClock:
    """Fixed-tick simulated time paced against a wall clock."""

    def __init__(
        self,
        tick_s: float,
        speed: float = 1.0,
        wall: Callable[[], float] = time.monotonic,
        miss_budget_s: float = 0.010,
        max_lag_s: float = 0.100,
    ) -> None:
        if tick_s <= 0:
            raise ValueError(f"tick must be positive, got {tick_s}")
        if speed <= 0:
            raise ValueError(f"speed factor must be positive, got {speed}")
        self.tick_s = tick_s
        self.speed = speed
        self.miss_budget_s = miss_budget_s
        self.max_lag_s = max_lag_s
        self._wall = wall
        self._wall_start = wall()
        self.ticks = 0
        self.deadlines = DeadlineStats()
        self._held_at: float | None = None

    @property
    def held(self) -> bool:
        """True while simulated time stands still (:meth:`hold`)."""
        return self._held_at is not None

    def hold(self) -> None:
        """Stop simulated time: no tick is due until :meth:`release` (no-op if held)."""
        if self._held_at is None:
            self._held_at = self._wall()

    def release(self) -> None:
        """Let simulated time run again from where it stood (no-op if not held)."""
        if self._held_at is not None:
            self._wall_start += self._wall() - self._held_at
            self._held_at = None

    @property
    def now_s(self) -> float:
        """Simulated time of the current tick."""
        return self.ticks * self.tick_s

    def precise_now_s(self) -> float:
        """Simulated time of this wall instant, within the current tick: ``now_s`` plus the
        wall time since its start (scaled by ``speed``), clamped to [now_s, now_s + tick_s)
        (``now_s`` while held). For timestamps finer than the tick (TIMESYNC arrivals)."""
        if self._held_at is not None:
            return self.now_s
        within = (self._wall() - self.wall_deadline(self.ticks)) * self.speed
        return self.now_s + min(max(within, 0.0), math.nextafter(self.tick_s, 0.0))

    def wall_deadline(self, ticks: int) -> float:
        """Wall time at which tick number ``ticks`` is due."""
        return self._wall_start + ticks * self.tick_s / self.speed

    def due_ticks(self) -> int:
        """How many ticks are due now (0 when the loop is ahead of the wall clock); slips
        the clock first if the loop is more than ``max_lag_s`` behind."""
        if self._held_at is not None:
            return 0
        now = self._wall()
        lag = now - self.wall_deadline(self.ticks + 1)
        if lag > self.max_lag_s:
            slip = lag - self.max_lag_s
            self._wall_start += slip
            self.deadlines.slipped_s += slip
        elapsed = (now - self._wall_start) * self.speed
        return max(0, int(elapsed / self.tick_s) - self.ticks)

    @property
    def achieved_speed(self) -> float:
        """Simulated seconds per wall second since the start (``speed`` unless it slipped)."""
        wall = self._wall() - (self._wall_start - self.deadlines.slipped_s)
        return self.now_s / wall if wall > 0 else self.speed

    def advance(self) -> float:
        """Advance one tick, recording how late it ran; returns the new simulated time."""
        late = self._wall() - self.wall_deadline(self.ticks + 1)
        self.ticks += 1
        stats = self.deadlines
        stats.ticks += 1
        if late > stats.max_late_s:
            stats.max_late_s = late
        elif -late > stats.max_early_s:
            stats.max_early_s = -late
        if late > self.miss_budget_s:
            stats.missed += 1
        return self.now_s

    def seconds_until_next(self) -> float:
        """Wall seconds until the next tick is due (<= 0 when it is already due; inf while
        held)."""
        if self._held_at is not None:
            return math.inf
        return self.wall_deadline(self.ticks + 1) - self._wall()
