"""Helpers of the operator tests (no tests here): missions, link settings, timings."""

from __future__ import annotations

from dataclasses import fields, replace

from firmware_model.mission import MissionItem, land_item, orbit_item, slot_item, takeoff_item
from gcs.operator import CommandTiming, MissionTiming, ParamTiming

# degraded.toml has ge_p_good_to_bad 0.06 (20 % loss). Stationary loss of the
# Gilbert-Elliott chain: pi_bad * 0.9 + (1 - pi_bad) * 0.01 with pi_bad = p / (p + 0.22);
# p = 0.106 gives pi_bad = 0.325 and 29.9 % per link and direction, in bursts of ~4.5.
DEGRADED_30 = ("--links", "degraded", "--set", "links.overrides.ge_p_good_to_bad=0.106")


def big_mission(n: int = 100) -> list[MissionItem]:
    """A valid n-item mission: take-off, slot, n - 3 orbits (distinct centres), land."""
    items = [takeoff_item(0, 1.5), slot_item(1, 0.0, -0.5, -1, 1)]
    for k in range(n - 3):
        items.append(orbit_item(len(items), 0.01 * k, -0.02 * k, 3.0, 2.0, 0.001 * k, 0.5, 1.5))
    items.append(land_item(len(items)))
    return items


def scaled(timing, speed: float):
    """A timing dataclass with every ``*_s`` field divided by the SITL's speed factor, so
    that the client waits the same simulated time as at 1x."""
    return replace(
        timing,
        **{
            f.name: getattr(timing, f.name) / speed for f in fields(timing) if f.name.endswith("_s")
        },
    )


def timings(speed: float) -> dict:
    """Operator.connect keyword arguments for a SITL at ``speed``."""
    return {
        "mission_timing": scaled(MissionTiming(), speed),
        "param_timing": scaled(ParamTiming(), speed),
        "command_timing": scaled(CommandTiming(), speed),
    }
