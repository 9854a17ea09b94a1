"""The ground station's time base: the mocap frame clock, with the wall clock as fallback.

* :class:`MocapClock` turns Vicon frame numbers into seconds: ``unwrapped_frame / rate_hz``
  (uint32 wrap handled). With the SITL's emulator (frame 0 at simulated t = 0) this *is* the
  simulated time; against a real Tracker it is Tracker's frame count in seconds.
* :class:`TimeBase` is the GCS clock every schedule and every ``time_usec`` uses. While
  frames arrive it is the capture time of the newest frame, so it advances in 1/120 s steps
  at whatever pace the frames come (1x, 10x, a real Vicon). When no frame has arrived for
  ``mocap_timeout_wall_s`` of wall time it falls back to the wall clock, continuing from the
  last frame time; the next frame snaps it back to the mocap clock.
* The tasks on this clock (the ellipse cycle, the pose forwarding, the heartbeat) are
  ``firmware_model.schedule.Periodic`` on the grid ``k * period_s`` of the GCS clock: due
  at the first clock value at or past each grid point, once, skipping (and counting) grid
  points the clock jumped over and re-anchoring when the clock goes backwards (a
  restarted Tracker or SITL).

Nothing here reads a clock: wall times are passed in.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

FRAME_WRAP = 2**32
_HISTORY_EVERY_WALL_S = 0.1
_HISTORY_SAMPLES = 21


class MocapClock:
    """Vicon frame numbers -> seconds on the mocap clock (uint32 wrap-around aware)."""

    def __init__(self, rate_hz: float = 120.0) -> None:
        if not rate_hz > 0:
            raise ValueError(f"mocap rate_hz must be > 0, got {rate_hz}")
        self.rate_hz = rate_hz
        self._epoch = 0
        self._last_raw: int | None = None
        self.restarts = 0

    def time_of(self, frame_number: int) -> float:
        """Capture time of ``frame_number`` (newer or equal to the last one), in seconds."""
        frame = int(frame_number) % FRAME_WRAP
        if self._last_raw is not None:
            diff = (frame - self._last_raw) % FRAME_WRAP
            if diff < FRAME_WRAP // 2 and frame < self._last_raw:
                self._epoch += 1  # wrapped
            elif diff >= FRAME_WRAP // 2:  # older: not stored, computed in the current epoch
                return (self._epoch * FRAME_WRAP + frame) / self.rate_hz
        self._last_raw = frame
        return (self._epoch * FRAME_WRAP + frame) / self.rate_hz

    def restart(self) -> None:
        """The frame numbering restarted (Tracker or SITL restart): forget the epoch."""
        self._epoch = 0
        self._last_raw = None
        self.restarts += 1


class ClockSource(str, enum.Enum):
    """Where :class:`TimeBase` takes its time from."""

    MOCAP = "mocap"
    WALL = "wall"


@dataclass
class TimeBaseStats:
    """Clock-source changes."""

    frames: int = 0
    to_wall: int = 0
    to_mocap: int = 0
    backward_jumps: int = 0


class TimeBase:
    """The GCS clock: the newest mocap frame time, else the wall clock (module docstring)."""

    def __init__(
        self,
        start_wall_s: float,
        mocap_timeout_wall_s: float = 0.5,
        frame_period_s: float = 1.0 / 120.0,
    ) -> None:
        if not mocap_timeout_wall_s > 0:
            raise ValueError(f"mocap_timeout_wall_s must be > 0, got {mocap_timeout_wall_s}")
        self.mocap_timeout_wall_s = mocap_timeout_wall_s
        self.frame_period_s = frame_period_s
        self._anchor_t_s = 0.0
        self._anchor_wall_s = start_wall_s
        self._mocap_seen = False
        self._last_frame_t_s = 0.0
        self._last_frame_wall_s = -math.inf
        self._history: deque[tuple[float, float]] = deque(maxlen=_HISTORY_SAMPLES)
        self._source = ClockSource.WALL
        self.stats = TimeBaseStats()

    def on_frame(self, frame_time_s: float, wall_s: float) -> float:
        """A new mocap frame captured at ``frame_time_s`` arrived at ``wall_s``; returns now."""
        if self._source is ClockSource.WALL:
            self.stats.to_mocap += 1
            self._source = ClockSource.MOCAP
        if self._mocap_seen and frame_time_s < self._last_frame_t_s:
            self.stats.backward_jumps += 1
            self._history.clear()
        self._mocap_seen = True
        self._last_frame_t_s = frame_time_s
        self._last_frame_wall_s = wall_s
        self._anchor_t_s, self._anchor_wall_s = frame_time_s, wall_s
        self.stats.frames += 1
        if not self._history or wall_s - self._history[-1][1] >= _HISTORY_EVERY_WALL_S:
            self._history.append((frame_time_s, wall_s))
        return frame_time_s

    def source(self, wall_s: float) -> ClockSource:
        """The current source; switches to the wall clock once mocap is overdue."""
        if (
            self._source is ClockSource.MOCAP
            and wall_s - self._last_frame_wall_s > self.mocap_timeout_wall_s
        ):
            self._source = ClockSource.WALL
            self.stats.to_wall += 1
        return self._source

    def now(self, wall_s: float) -> float:
        """GCS time in seconds: the newest frame time, or the wall clock from the anchor."""
        if self.source(wall_s) is ClockSource.MOCAP:
            return self._last_frame_t_s
        return self._anchor_t_s + (wall_s - self._anchor_wall_s)

    def wall_until_fallback(self, wall_s: float) -> float:
        """Wall seconds until mocap counts as lost (inf while already on the wall clock)."""
        if self.source(wall_s) is ClockSource.WALL:
            return math.inf
        return self._last_frame_wall_s + self.mocap_timeout_wall_s - wall_s

    def speed_estimate(self) -> float:
        """Mocap seconds per wall second over the last ~2 s of frames (1 when unknown)."""
        if len(self._history) < 2:
            return 1.0
        (t0, w0), (t1, w1) = self._history[0], self._history[-1]
        if w1 - w0 <= 1e-3 or t1 <= t0:
            return 1.0
        return (t1 - t0) / (w1 - w0)

    def interpolated_now(self, wall_s: float, latency_s: float = 0.0) -> float:
        """Best estimate of the mocap clock *now*, for replies such as TIMESYNC (not for
        scheduling): the newest frame + the latency + the wall time since it arrived scaled by
        the measured speed, at most one frame period (a later frame would have come)."""
        if self.source(wall_s) is ClockSource.WALL:
            return self.now(wall_s)
        elapsed = max(0.0, wall_s - self._last_frame_wall_s) * self.speed_estimate()
        return self._last_frame_t_s + latency_s + min(elapsed, self.frame_period_s)
