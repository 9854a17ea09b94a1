"""The one periodic scheduler (firmware_model/schedule.py) and the loops' rate checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.schedule import CLEAR_S, TOLERANCE_S, Anchor, Periodic, ticks_per_period
from sitl.runtime.loop import TICK_S, check_loop_rates


def ticks(task: Periodic, n: int, tick_s: float = 0.005) -> list[int]:
    return [k for k in range(n) if task.due(k * tick_s)]


def test_grid_fires_once_per_grid_point_of_float_tick_times() -> None:
    """On ticks k * 5 ms (products with rounding), a 100 Hz task fires every 2nd tick and
    a 40 Hz one every 5th, over an hour of ticks: the 1 ns tolerance absorbs the ulps."""
    assert ticks(Periodic(period_s=0.01), 720_000) == list(range(0, 720_000, 2))
    assert ticks(Periodic(rate_hz=40.0, start_s=0.0), 7200) == list(range(0, 7200, 5))
    tolerant = Periodic(period_s=0.02, anchor=Anchor.FIRING)
    assert ticks(tolerant, 7200) == list(range(0, 7200, 4))
    strict = Periodic(period_s=0.02, anchor=Anchor.FIRING, tolerance_s=0.0)
    assert len(ticks(strict, 7200)) < 1790  # (slots a strict float comparison loses)


def test_firing_counts_from_the_last_firing_and_restarts() -> None:
    task = Periodic(period_s=0.01, anchor=Anchor.FIRING)
    assert task.due(0.003) and not task.due(0.012) and task.due(0.013)
    assert task.next_s == pytest.approx(0.023)
    task.restart(0.015)  # e.g. the formation starts: due at once, then every period
    assert task.due(0.015) and not task.due(0.02) and task.due(0.025)
    assert task.stats.fired == 4


def test_grid_keeps_its_grid_skips_and_reanchors() -> None:
    task = Periodic(period_s=1.0, start_s=0.4)
    assert not task.due(0.3) and task.due(0.4) and not task.due(1.39)
    assert task.next_s == pytest.approx(1.4) and task.next_time_s(1.0) == pytest.approx(1.4)
    assert task.due(3.5) and task.stats.skipped == 2  # late: 1.4 and 2.4 skipped, 3.4 fired
    assert task.next_s == pytest.approx(4.4)
    assert task.due(2.0) and task.stats.reanchored == 1  # the clock went back
    assert not task.due(2.3) and task.due(2.4)
    task.reset()  # the next call fires, on the same grid
    assert task.next_time_s(2.5) == 2.5 and task.due(2.5) and not task.due(3.3)


def test_a_grid_without_start_starts_at_its_first_call() -> None:
    task = Periodic(period_s=0.1)
    assert task.next_s == float("-inf")
    assert task.due(7.03) and not task.due(7.1) and task.due(7.13)


def test_bad_periods_are_refused() -> None:
    for kwargs in ({"period_s": 0.0}, {"rate_hz": float("nan")}, {}, {"period_s": 1, "rate_hz": 1}):
        with pytest.raises(ValueError):
            Periodic(**kwargs)


def test_rates_must_divide_the_tick() -> None:
    assert ticks_per_period(0.025, TICK_S, "vision") == 5
    assert ticks_per_period(1.0, 1 / 120, "heartbeat") == 120
    with pytest.raises(ValueError, match=r"ellipse: 50 Hz is not an integer divisor of the 120"):
        ticks_per_period(1 / 50, 1 / 120, "ellipse")
    with pytest.raises(ValueError, match="fast: 400 Hz is not an integer divisor of the 200 Hz"):
        ticks_per_period(1 / 400, TICK_S, "fast")
    check_loop_rates()  # the SITL's own jobs all divide its ticks


def _grid_due_by_arithmetic(start_s: float, period_s: float, times: list[float]) -> list[bool]:
    """The GRID rule spelled out: due when the call's grid slot (with the 1 ns tolerance)
    differs from the last firing's, or the clock went backwards."""
    eps = TOLERANCE_S / period_s
    last, out = None, []
    for now in times:
        k = math.floor((now - start_s) / period_s + eps)
        if now + TOLERANCE_S < start_s and last is None:
            out.append(False)
            continue
        out.append(k != last)
        if k != last:
            last = k
    return out


def test_the_fast_path_agrees_with_the_grid_arithmetic() -> None:
    """``due`` answers most calls without the slot arithmetic (``CLEAR_S`` inside the slot);
    on random calls, calls a few ulps either side of grid points and clock jumps backwards
    it gives exactly the arithmetic's answers."""
    rng = np.random.default_rng(13)
    start, period = 0.25, 0.05
    times: list[float] = []
    t = 0.0
    for _ in range(20_000):
        kind = rng.integers(4)
        if kind == 0:  # at a grid point, a few ulps off
            k = math.ceil((t - start) / period)
            t = start + k * period + float(rng.integers(-4, 5)) * 1e-17 * max(1.0, t)
        elif kind == 1:
            t += float(rng.uniform(0.0, 0.3 * period))
        elif kind == 2:
            t += float(rng.uniform(0.0, 3.0 * period))
        elif rng.random() < 0.02:
            t -= float(rng.uniform(0.0, 10.0 * period))  # a restarted clock
        times.append(t)
    task = Periodic(period_s=period, start_s=start)
    assert [task.due(now) for now in times] == _grid_due_by_arithmetic(start, period, times)
    assert 0 < CLEAR_S < 1e-3 * period
