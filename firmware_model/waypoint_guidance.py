"""Waypoint guidance: fly a unicycle to a point and decide when it has arrived (pure).

The vehicle's planar model is a unicycle (airspeed u along the heading psi, turn rate
omega; no minimum speed outside the formation). Towards a point ``d`` metres away at
bearing ``beta`` (world frame, CCW from east) with the bearing error
``e = wrap(beta - psi)``:

    omega = clamp(K_psi * e, -omega_max, +omega_max)
    u     = min(u_max, sqrt(2 * a * d), K_p * d) * max(0, cos e)

``sqrt(2 a d)`` is the speed from which a constant deceleration ``a`` stops exactly at the
point, ``K_p d`` makes the last centimetres converge exponentially (time constant 1/K_p)
instead of overshooting on the square root's infinite slope at d = 0, and ``cos e`` stops
the vehicle from flying away while it turns towards the point (a point behind it: turn in
place). Arrival (MAV_CMD_NAV_WAYPOINT's acceptance): horizontal distance <= the acceptance
radius and vertical distance <= the altitude radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class WaypointGains:
    """Tunables of :func:`steer_to_point`."""

    speed_max_mps: float = 0.5
    """u_max: the leg's speed (WPN_SPEED or DO_CHANGE_SPEED)."""
    accel_mps2: float = 0.5
    """a: the braking deceleration (WPN_ACCEL)."""
    turn_gain_per_s: float = 2.0
    """K_psi: turn rate per radian of bearing error."""
    turn_rate_max_radps: float = 0.65
    """omega_max: FORM_WMAX."""
    position_gain_per_s: float = 1.0
    """K_p: final-approach speed per metre of distance."""


def steer_to_point(
    dx_m: float, dy_m: float, heading_rad: float, gains: WaypointGains
) -> tuple[float, float]:
    """Airspeed (m/s) and turn rate (rad/s) towards a point ``(dx, dy)`` away (world)."""
    distance = math.hypot(dx_m, dy_m)
    if distance == 0.0:
        return 0.0, 0.0
    error = math.remainder(math.atan2(dy_m, dx_m) - heading_rad, math.tau)
    limit = gains.turn_rate_max_radps
    turn = max(-limit, min(limit, gains.turn_gain_per_s * error))
    speed = min(
        gains.speed_max_mps,
        math.sqrt(2.0 * gains.accel_mps2 * distance),
        gains.position_gain_per_s * distance,
    )
    return speed * max(0.0, math.cos(error)), turn


def arrived(
    dx_m: float, dy_m: float, dz_m: float, acceptance_m: float, altitude_radius_m: float
) -> bool:
    """Within the acceptance radius horizontally and the altitude radius vertically."""
    return math.hypot(dx_m, dy_m) <= acceptance_m and abs(dz_m) <= altitude_radius_m
