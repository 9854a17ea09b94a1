"""The one periodic scheduler: a task due every ``period_s`` of its owner's clock.

Every periodic job of the project asks a :class:`Periodic` whether it is due at the time
its owner passes in (simulated time in the SITL and the FC, the mocap clock in the ground
station); nothing here reads a clock. Two anchors:

* ``Anchor.GRID``: due on the grid ``start + k * period``, once per grid point, at the first
  call at or past it. A late call keeps the grid: the grid points it jumped over are
  skipped (``stats.skipped``); a clock that goes backwards (a restarted SITL or Tracker)
  fires and re-anchors (``stats.reanchored``). ``start`` is the first call's time unless
  given (then nothing is due before it). Telemetry streams, TIMESYNC, the bridges' link
  reports, the ground station's uplink and the web view's samplers run on it.
* ``Anchor.FIRING``: due one period after the last firing (a late firing delays the rest;
  ``restart`` makes it due at once). The FC's guidance, mode and navigation checks, the
  emulated vision fixes and the truth-metrics samplers run on it (their phase follows the
  events that start them, e.g. the formation start).

A call is "at or past" a time ``t`` when ``now + tolerance_s >= t`` (1 ns by default:
simulated times are products and sums of float ticks, and a comparison without it would
skip a due slot whenever rounding puts ``now`` a few ulps early).

:func:`ticks_per_period` checks that a rate is an integer divisor of a loop's tick, once,
where the loop starts (a 30 Hz task on a 200 Hz tick would fire at 5- and 10-ms steps).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

TOLERANCE_S = 1e-9
CLEAR_S = 1e-6
"""GRID: a call this far inside its grid slot is not due without the slot's arithmetic
(the float rounding of ``(now - start) / period`` is far smaller)."""


class Anchor(enum.Enum):
    """What the next due time is counted from (module docstring)."""

    GRID = "grid"
    FIRING = "firing"


@dataclass
class PeriodicStats:
    """How a periodic task fired."""

    fired: int = 0
    skipped: int = 0
    """GRID: grid points the clock jumped over (no firing for them)."""
    reanchored: int = 0
    """GRID: the clock went backwards and the grid was restarted."""


class Periodic:
    """A task due every ``period_s`` (or ``rate_hz``) of its owner's clock."""

    def __init__(
        self,
        *,
        period_s: float | None = None,
        rate_hz: float | None = None,
        anchor: Anchor = Anchor.GRID,
        start_s: float | None = None,
        tolerance_s: float = TOLERANCE_S,
    ) -> None:
        if (period_s is None) == (rate_hz is None):
            raise ValueError("a periodic task needs either period_s or rate_hz")
        if rate_hz is not None:
            if not (rate_hz > 0 and math.isfinite(rate_hz)):
                raise ValueError(f"rate must be a positive finite number of Hz, got {rate_hz}")
            period_s = 1.0 / rate_hz
        assert period_s is not None
        if not (period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"period must be a positive finite number of s, got {period_s}")
        self.period_s = period_s
        self.anchor = anchor
        self.tolerance_s = tolerance_s
        self.stats = PeriodicStats()
        self._eps = tolerance_s / period_s  # (GRID: the tolerance in periods)
        self._start = start_s
        self._fixed_start = start_s is not None
        self._last_k: int | None = None
        self._next_s = -math.inf if start_s is None else start_s
        self._quiet_from_s = -math.inf
        """Calls in [quiet_from, next - tolerance - CLEAR_S) are not due (the fast path)."""

    # ------------------------------------------------------------------ queries

    @property
    def next_s(self) -> float:
        """The next due time (-inf: the next call): a call is due when ``now_s +
        tolerance_s >= next_s`` (GRID: unless the clock went backwards, which fires too)."""
        return self._next_s

    def _k(self, now_s: float) -> int:
        assert self._start is not None
        return math.floor((now_s - self._start) / self.period_s + self._eps)

    def next_time_s(self, now_s: float) -> float:
        """When the task is next due: ``now_s`` itself if a call now would fire."""
        if self.anchor is Anchor.FIRING or self._start is None:
            return max(now_s, self._next_s)
        if now_s + self.tolerance_s < self._start:
            return self._start
        k = self._k(now_s)
        if self._last_k is None or k != self._last_k:
            return now_s
        return self._start + (k + 1) * self.period_s

    # ------------------------------------------------------------------ firing

    def due(self, now_s: float) -> bool:
        """True (once) if the task is due at ``now_s``; the next due time moves on."""
        if self._quiet_from_s <= now_s < self._next_s - self.tolerance_s - CLEAR_S:
            return False  # (most calls: inside the current period)
        if self.anchor is Anchor.FIRING:
            if now_s + self.tolerance_s < self._next_s:
                return False
            self._next_s = now_s + self.period_s
            self.stats.fired += 1
            return True
        if self._start is None:
            self._start = now_s
        elif now_s + self.tolerance_s < self._start and self._last_k is None:
            return False  # before the first grid point
        k = self._k(now_s)
        last = self._last_k
        if last is not None:
            if k == last:
                return False
            if k < last:
                self.stats.reanchored += 1
            else:
                self.stats.skipped += k - last - 1
        self._last_k = k
        self._next_s = self._start + (k + 1) * self.period_s
        self._quiet_from_s = self._start + k * self.period_s + CLEAR_S
        self.stats.fired += 1
        return True

    def restart(self, now_s: float) -> None:
        """Due at ``now_s`` (FIRING), or the grid starts again at ``now_s`` (GRID)."""
        self._next_s = now_s
        self._last_k = None
        self._quiet_from_s = -math.inf
        if self.anchor is Anchor.GRID:
            self._start = now_s

    def reset(self) -> None:
        """Forget the grid position: the next call fires (e.g. the clock changed source;
        a GRID with a given start keeps it)."""
        self._last_k = None
        self._quiet_from_s = -math.inf
        if self.anchor is Anchor.GRID and not self._fixed_start:
            self._start = None
        grid_start = self.anchor is Anchor.GRID and self._start is not None
        self._next_s = self._start if grid_start else -math.inf  # type: ignore[assignment]


def ticks_per_period(period_s: float, tick_s: float, what: str) -> int:
    """``period_s`` in whole ticks of ``tick_s``; ValueError naming ``what`` otherwise."""
    ticks = period_s / tick_s
    whole = round(ticks)
    if whole < 1 or abs(ticks - whole) > 1e-9 * max(1.0, ticks):
        rate, tick_rate = 1.0 / period_s, 1.0 / tick_s
        divisors = [tick_rate / n for n in range(1, 9)]
        raise ValueError(
            f"{what}: {rate:g} Hz is not an integer divisor of the {tick_rate:g} Hz tick "
            f"(a whole number of ticks: {', '.join(f'{d:g}' for d in divisors)}, ... Hz)"
        )
    return whole
