"""Time series the view keeps from its snapshots: trails, plot data, trigger and loss rates.

Owned by the view thread; fed one :class:`gcs.web.state.Snapshot` per frame. Samples are on
the GCS clock (simulated time in the SITL). Rates are differences of the cumulative
counters (FORMATION_STATUS.trigger_count, the bridge's sent/lost) over ``rate_window_s``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from firmware_model.schedule import Periodic
from gcs.web.state import Snapshot


class Trail:
    """A ring buffer of positions sampled every ``period_s`` of GCS time."""

    def __init__(self, capacity: int, period_s: float) -> None:
        self.points = np.zeros((capacity, 3))
        self.period_s = period_s
        self.size = 0
        self.head = 0
        self.sampling = Periodic(period_s=period_s)

    def add(self, t: float, pos: tuple[float, float, float]) -> None:
        if not self.sampling.due(t):
            return
        self.points[self.head] = pos
        self.head = (self.head + 1) % len(self.points)
        self.size = min(self.size + 1, len(self.points))

    def ordered(self) -> np.ndarray:
        """(size, 3), oldest first."""
        if self.size < len(self.points):
            return self.points[: self.size]
        return np.concatenate([self.points[self.head :], self.points[: self.head]])


@dataclass
class VehicleSeries:
    """One vehicle's recent history."""

    trail: Trail
    counters: deque = field(default_factory=deque)
    """(t, trigger_count, link_sent, link_lost)"""
    plot: deque = field(default_factory=deque)
    """(t, path_error, arc_error, trigger_rate, link_loss_pct)"""
    last_broadcast_seq: int | None = None
    trigger_rate_hz: float | None = None
    link_loss_pct: float | None = None


class History:
    """Trails (``trail_s`` at ``trail_hz``) and plot samples (every ``plot_period_s``,
    over ``plot_window_s``)."""

    def __init__(
        self,
        trail_s: float = 20.0,
        trail_hz: float = 10.0,
        plot_window_s: float = 60.0,
        plot_period_s: float = 0.25,
        rate_window_s: float = 5.0,
    ) -> None:
        self.trail_capacity = max(2, int(round(trail_s * trail_hz)))
        self.trail_period_s = 1.0 / trail_hz
        self.plot_window_s = plot_window_s
        self.plot_period_s = plot_period_s
        self.rate_window_s = rate_window_s
        self.series: dict[int, VehicleSeries] = {}
        self._plot_sampling = Periodic(period_s=plot_period_s)
        self._last_t: float | None = None

    def reset(self) -> None:
        """Forget everything (the clock went backwards: a restart or a replay seek)."""
        self.series.clear()
        self._plot_sampling.reset()
        self._last_t = None

    def update(self, snap: Snapshot) -> list[int]:
        """Take one snapshot; returns the sysids whose broadcast seq changed (new triggers)."""
        t = snap.gcs_time_s
        if self._last_t is not None and t < self._last_t - 1.0:
            self.reset()
        self._last_t = t
        plot_due = self._plot_sampling.due(t)
        fired = []
        for v in snap.vehicles:
            s = self.series.get(v.sysid)
            if s is None:
                trail = Trail(self.trail_capacity, self.trail_period_s)
                s = self.series[v.sysid] = VehicleSeries(trail)
            if v.broadcast_seq is not None:
                if s.last_broadcast_seq is not None and v.broadcast_seq != s.last_broadcast_seq:
                    fired.append(v.sysid)
                s.last_broadcast_seq = v.broadcast_seq
            if v.position_m is not None:
                s.trail.add(t, v.position_m)
            if plot_due:
                self._add_counters(s, t, v)
                s.plot.append(
                    (
                        t,
                        _nan(v.path_error_m),
                        _nan(v.arc_error_m),
                        _nan(s.trigger_rate_hz),
                        _nan(s.link_loss_pct),
                    )
                )
                while s.plot and s.plot[0][0] < t - self.plot_window_s:
                    s.plot.popleft()
        return fired

    def _add_counters(self, s: VehicleSeries, t: float, v) -> None:
        c = s.counters
        c.append((t, v.trigger_count, v.link_sent, v.link_lost))
        while len(c) > 2 and c[1][0] <= t - self.rate_window_s:
            c.popleft()
        t0, trig0, sent0, lost0 = c[0]
        dt = t - t0
        if dt > 0 and v.trigger_count is not None and trig0 is not None:
            s.trigger_rate_hz = max(0.0, (v.trigger_count - trig0) / dt)
        sent = v.link_sent - sent0
        s.link_loss_pct = 100.0 * (v.link_lost - lost0) / sent if sent > 0 else None

    def trail_points(self, sysid: int) -> np.ndarray:
        """(K, 3) trail of one vehicle (oldest first)."""
        s = self.series.get(sysid)
        if s is None:
            return np.zeros((0, 3))
        return s.trail.ordered()

    def plot_arrays(self, sysids: list[int], column: int) -> tuple[np.ndarray, list[np.ndarray]]:
        """A shared time axis and one array per vehicle of plot column ``column`` (1-4).

        Vehicles are aligned on the time grid of the first one that has samples. Every value
        is finite: uPlot has no NaN (a single NaN makes its auto-ranged y scale NaN and the
        whole chart blank), so a missing sample holds the vehicle's previous value, leading
        gaps take its first value, and a vehicle with no value yet is drawn at 0."""
        grid: list[float] = []
        for sysid in sysids:
            s = self.series.get(sysid)
            if s is not None and s.plot:
                grid = [p[0] for p in s.plot]
                break
        t = np.array(grid, dtype=float)
        out = []
        for sysid in sysids:
            s = self.series.get(sysid)
            values = np.full(len(t), np.nan)
            if s is not None and s.plot and len(t):
                ts = np.array([p[0] for p in s.plot])
                ys = np.array([p[column] for p in s.plot])
                idx = np.searchsorted(ts, t)
                ok = (idx < len(ts)) & (np.abs(ts[np.minimum(idx, len(ts) - 1)] - t) < 1e-6)
                values[ok] = ys[idx[ok]]
            out.append(_fill_gaps(values))
        return t, out


def _fill_gaps(values: np.ndarray) -> np.ndarray:
    """NaN -> the previous finite value (leading NaN: the first finite one; none: 0)."""
    valid = np.isfinite(values)
    if valid.all():
        return values
    if not valid.any():
        return np.zeros_like(values)
    last_valid = np.maximum.accumulate(np.where(valid, np.arange(len(values)), -1))
    first = int(np.argmax(valid))
    return values[np.where(last_valid < 0, first, last_valid)]


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)
