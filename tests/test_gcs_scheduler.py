"""The GCS time base (gcs.scheduler): mocap frame clock, wall fallback, periodic grids."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.schedule import Periodic
from gcs.scheduler import ClockSource, MocapClock, TimeBase


def test_mocap_clock_is_frame_number_over_rate_and_unwraps() -> None:
    clock = MocapClock(120.0)
    assert clock.time_of(0) == 0.0
    assert clock.time_of(6) == pytest.approx(0.05)
    assert clock.time_of(6) == pytest.approx(0.05)  # the same frame again (split frame)
    clock = MocapClock(120.0)
    assert clock.time_of(2**32 - 1) == pytest.approx((2**32 - 1) / 120)
    assert clock.time_of(0) == pytest.approx(2**32 / 120)  # wrapped: one epoch further
    assert clock.time_of(5) == pytest.approx((2**32 + 5) / 120)
    clock.restart()
    assert clock.time_of(5) == pytest.approx(5 / 120)
    assert clock.restarts == 1
    with pytest.raises(ValueError, match="rate_hz"):
        MocapClock(0.0)


def test_periodic_fires_once_per_grid_point_on_frame_times() -> None:
    task = Periodic(rate_hz=20.0, start_s=0.0)
    fired = [k for k in range(0, 1201) if task.due(k / 120.0)]  # 10 s of 120 Hz frames
    assert fired == list(range(0, 1201, 6))  # exactly every 6th frame: 20 Hz of mocap time
    assert task.stats.skipped == 0
    pose = Periodic(
        rate_hz=50.0, start_s=0.0
    )  # 2.4 frames: fires on the first frame at or past each grid point
    hits = [k for k in range(0, 1200) if pose.due(k / 120.0)]
    assert len(hits) == 500 and set(np.diff(hits).tolist()) == {2, 3}


def test_periodic_skips_and_reanchors() -> None:
    task = Periodic(rate_hz=20.0, start_s=0.0)
    assert task.due(1.0)
    assert not task.due(1.02)
    assert task.due(1.2)  # jumped over 1.05, 1.10, 1.15
    assert task.stats.skipped == 3
    assert task.due(0.5)  # the clock went back (restart): fires and restarts the grid
    assert task.stats.reanchored == 1
    assert not task.due(0.52) and task.due(0.55)
    assert task.next_time_s(0.56) == pytest.approx(0.6)
    with pytest.raises(ValueError, match="rate"):
        Periodic(rate_hz=0.0, start_s=0.0)


def test_time_base_follows_frames_10x_faster_than_wall() -> None:
    """Frames arriving 10x faster than wall time: the GCS clock is the frame clock, so a
    20 Hz task fires 20 times per mocap second, i.e. 200 times per wall second."""
    tb = TimeBase(start_wall_s=100.0, mocap_timeout_wall_s=0.5)
    task = Periodic(rate_hz=20.0, start_s=0.0)
    fired_at_wall = []
    for k in range(0, 1200):  # 10 mocap seconds in 1 wall second
        wall = 100.0 + k / 1200.0
        now = tb.on_frame(k / 120.0, wall)
        assert tb.source(wall) is ClockSource.MOCAP and tb.now(wall) == now
        if task.due(now):
            fired_at_wall.append(wall)
    assert len(fired_at_wall) == 200
    assert fired_at_wall[-1] - fired_at_wall[0] == pytest.approx(0.995, abs=0.01)
    assert tb.speed_estimate() == pytest.approx(10.0, rel=0.01)
    # 1 ms of wall time after the newest frame is 10 ms of mocap time, capped at one frame
    assert tb.interpolated_now(100.0 + 1199 / 1200 + 0.0005, 0.0) == pytest.approx(
        1199 / 120 + 0.005, abs=1e-6
    )
    assert tb.interpolated_now(100.0 + 1199 / 1200 + 0.001, 0.0075) == pytest.approx(
        1199 / 120 + 0.0075 + 1 / 120, abs=1e-6
    )


def test_time_base_falls_back_to_wall_and_returns_to_mocap() -> None:
    tb = TimeBase(start_wall_s=10.0, mocap_timeout_wall_s=0.5)
    assert tb.source(10.0) is ClockSource.WALL and tb.now(10.3) == pytest.approx(0.3)
    tb.on_frame(5.0, 11.0)
    assert tb.now(11.2) == 5.0  # between frames the clock holds the newest frame time
    assert tb.wall_until_fallback(11.2) == pytest.approx(0.3)
    assert tb.now(11.6) == pytest.approx(5.6)  # no frame for 0.6 s: wall clock from 5.0
    assert tb.source(11.6) is ClockSource.WALL and tb.stats.to_wall == 1
    assert math.isinf(tb.wall_until_fallback(11.6))
    tb.on_frame(5.1, 11.7)  # mocap is back: its time wins even if it is behind
    assert tb.now(11.7) == 5.1 and tb.stats.backward_jumps == 0
    tb.on_frame(1.0, 11.8)  # a restarted Tracker or SITL
    assert tb.stats.backward_jumps == 1 and tb.now(11.8) == 1.0
    with pytest.raises(ValueError, match="mocap_timeout"):
        TimeBase(0.0, 0.0)
