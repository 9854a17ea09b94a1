"""The SITL's simulated clock against an injected wall clock: pacing, misses, slip."""

from __future__ import annotations

import pytest

from sitl.runtime.clock import SimClock


class FakeWall:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_ticks_are_due_at_the_speed_factor() -> None:
    wall = FakeWall()
    clock = SimClock(0.005, speed=10.0, wall=wall)
    assert clock.due_ticks() == 0
    wall.t += 0.0051  # 51 ms of simulated time: 10 whole ticks
    assert clock.due_ticks() == 10
    for _ in range(10):
        clock.advance()
    for _ in range(11):
        wall.t += 0.0005
        assert clock.due_ticks() == 1
        clock.advance()
    assert clock.now_s == pytest.approx(0.105)
    assert clock.deadlines.missed == 0
    assert clock.achieved_speed == pytest.approx(0.105 / 0.0106)


def test_an_early_tick_is_recorded() -> None:
    wall = FakeWall()
    clock = SimClock(0.005, wall=wall)
    wall.t += 0.002  # tick 1 is due at +5 ms: it runs 3 ms early
    clock.advance()
    assert clock.deadlines.max_early_s == pytest.approx(0.003)
    assert clock.deadlines.max_late_s == 0.0 and clock.deadlines.missed == 0


def test_a_late_tick_is_a_missed_deadline() -> None:
    wall = FakeWall()
    clock = SimClock(0.005, wall=wall, miss_budget_s=0.010)
    wall.t += 0.005 + 0.011
    clock.advance()
    assert clock.deadlines.missed == 1
    assert clock.deadlines.max_late_s == pytest.approx(0.011)


def test_a_loop_that_cannot_keep_up_slips_instead_of_bursting() -> None:
    wall = FakeWall()
    clock = SimClock(0.005, speed=10.0, wall=wall, max_lag_s=0.1)
    wall.t += 1.0  # a 1 s stall: 10 s of simulated time would be due
    due = clock.due_ticks()
    assert due == pytest.approx(0.1 * 10 / 0.005, abs=1)  # only max_lag_s worth of ticks
    assert clock.deadlines.slipped_s == pytest.approx(0.9, abs=0.001)
    for _ in range(due):
        clock.advance()
    assert clock.achieved_speed == pytest.approx(1.0, abs=0.01)  # 1 s of sim in 1 s of wall
    assert clock.due_ticks() == 0


def test_precise_now_is_the_wall_instant_within_the_tick() -> None:
    wall = FakeWall()
    clock = SimClock(0.005, speed=2.0, wall=wall)
    wall.t += 0.0025  # one tick (5 ms simulated) due
    clock.advance()
    assert clock.precise_now_s() == pytest.approx(0.005)
    wall.t += 0.0005  # 1 ms simulated into the tick
    assert clock.precise_now_s() == pytest.approx(0.006)
    wall.t += 0.01  # far past the next deadline: clamped inside the current tick
    assert 0.005 <= clock.precise_now_s() < 0.010
    clock.hold()
    assert clock.precise_now_s() == clock.now_s
