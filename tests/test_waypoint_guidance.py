"""Waypoint guidance: the steering law's terms, and a unicycle flown with it arrives."""

from __future__ import annotations

import math

import pytest

from firmware_model.waypoint_guidance import WaypointGains, arrived, steer_to_point

GAINS = WaypointGains(
    speed_max_mps=0.5,
    accel_mps2=0.5,
    turn_gain_per_s=2.0,
    turn_rate_max_radps=0.65,
    position_gain_per_s=1.0,
)


def test_far_ahead_flies_at_the_leg_speed_straight() -> None:
    assert steer_to_point(10.0, 0.0, 0.0, GAINS) == (0.5, 0.0)


def test_turn_rate_is_proportional_then_saturated() -> None:
    e = 0.1
    speed, turn = steer_to_point(10.0 * math.cos(e), 10.0 * math.sin(e), 0.0, GAINS)
    assert turn == pytest.approx(2.0 * e)
    assert speed == pytest.approx(0.5 * math.cos(e))
    assert steer_to_point(0.0, 10.0, 0.0, GAINS)[1] == 0.65  # +90 deg: saturated left
    assert steer_to_point(0.0, -10.0, 0.0, GAINS)[1] == -0.65


def test_a_point_behind_turns_in_place() -> None:
    speed, turn = steer_to_point(-5.0, 0.1, 0.0, GAINS)
    assert speed == 0.0 and turn == 0.65


def test_braking_and_final_approach_limits() -> None:
    d = 0.2  # sqrt(2 a d) = 0.447 > K_p d = 0.2
    assert steer_to_point(d, 0.0, 0.0, GAINS)[0] == pytest.approx(0.2)
    fast = WaypointGains(speed_max_mps=5.0, accel_mps2=0.5, position_gain_per_s=10.0)
    d = 1.0  # sqrt(2 * 0.5 * 1) = 1.0: the braking curve limits
    assert steer_to_point(d, 0.0, 0.0, fast)[0] == pytest.approx(1.0)
    assert steer_to_point(0.0, 0.0, 1.0, GAINS) == (0.0, 0.0)


def test_heading_wraps() -> None:
    _, turn = steer_to_point(-10.0, -0.1, math.pi - 0.05, GAINS)
    assert 0 < turn < 0.65, "the short way round through +-pi"


def test_arrival_needs_both_radii() -> None:
    assert arrived(0.3, 0.0, 0.2, 0.3, 0.2)
    assert not arrived(0.3, 0.01, 0.0, 0.3, 0.2)
    assert not arrived(0.0, 0.0, -0.21, 0.3, 0.2)


@pytest.mark.parametrize("start_heading", [0.0, 1.5, math.pi, -2.5])
def test_a_unicycle_flown_with_it_arrives_without_overshoot(start_heading: float) -> None:
    x, y, psi, dt = 0.0, 0.0, start_heading, 0.01
    target = (2.0, 1.0)
    distances = []
    for _ in range(6000):
        dx, dy = target[0] - x, target[1] - y
        distances.append(math.hypot(dx, dy))
        if arrived(dx, dy, 0.0, 0.05, 0.2):
            break
        speed, turn = steer_to_point(dx, dy, psi, GAINS)
        x += speed * math.cos(psi) * dt
        y += speed * math.sin(psi) * dt
        psi += turn * dt
    assert distances[-1] <= 0.05, f"not arrived: {distances[-1]:.3f} m left"
    # once pointed at the target the distance only shrinks (no orbit around it)
    settled = distances[300:]
    assert all(b <= a + 1e-9 for a, b in zip(settled, settled[1:], strict=False))
