"""A mission item's x and y by frame: MISSION_ITEM's floats <-> MISSION_ITEM_INT's integers.

MISSION_ITEM_INT carries x and y as int32: in the global frames latitude and longitude in
degrees * 1e7, in the local frames metres * 1e4 (common.xml), and in MAV_FRAME_MISSION
the raw PARAM5/PARAM6 (0 for the items that do not use them). File formats that hold the
floats of MISSION_ITEM (QGC .plan; a WPL's global-frame columns) convert here, so that one
rule says how. INT32_MAX is MAVLink's "not given" (the current position): it is kept as is.
"""

from __future__ import annotations

import math

from firmware_model.geodesy import DEG_E7
from firmware_model.mavlink import MISSION_LOCAL_SCALE, dialect

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
DEGREE_XY_FRAMES = frozenset(
    {
        dialect.MAV_FRAME_GLOBAL,
        dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        dialect.MAV_FRAME_GLOBAL_INT,
        dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
"""Frames whose x, y are latitude, longitude in a file (the terrain frames too, which the
FC refuses; ``firmware_model.mission.GLOBAL_FRAMES`` are the frames it flies)."""
TERRAIN_FRAMES = frozenset(
    {dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT, dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
)
MAV_FRAMES = frozenset(f for f in dialect.enums["MAV_FRAME"] if f != dialect.MAV_FRAME_ENUM_END)
"""Every frame common.xml defines (0-21)."""
_BOUND_DEG = (90.0, 180.0)
_AXIS = ("latitude", "longitude")


def location_scale(frame: int) -> float:
    """MISSION_ITEM_INT integer per MISSION_ITEM unit for ``frame`` (1e7, 1e4 or 1)."""
    if frame in DEGREE_XY_FRAMES:
        return DEG_E7
    if frame == dialect.MAV_FRAME_MISSION:
        return 1.0
    return MISSION_LOCAL_SCALE


def location_to_int(value: float, frame: int, axis: int) -> int:
    """MISSION_ITEM float ``value`` of x (``axis`` 0) or y (1) -> the MISSION_ITEM_INT
    integer; ValueError saying why it has none (not finite, a latitude beyond +-90 or
    longitude beyond +-180 degrees, beyond int32, a fraction in MAV_FRAME_MISSION)."""
    if not math.isfinite(value):
        raise ValueError(f"{value!r} is not finite")
    product = value * location_scale(frame)
    scaled = round(product) if math.isfinite(product) else None
    if scaled is None or not INT32_MIN <= scaled <= INT32_MAX:
        raise ValueError(
            f"{value!r} does not fit MISSION_ITEM_INT's int32 (* {location_scale(frame):g})"
        )
    if scaled == INT32_MAX:
        return scaled
    if frame in DEGREE_XY_FRAMES and abs(value) > _BOUND_DEG[axis]:
        raise ValueError(
            f"{_AXIS[axis]} {value!r} degrees is beyond +-{_BOUND_DEG[axis]:g} "
            f"(frame {frame} is global)"
        )
    if frame == dialect.MAV_FRAME_MISSION and value != scaled:
        raise ValueError(f"{value!r} must be a whole number in MAV_FRAME_MISSION (2)")
    return scaled


def int_to_location(raw: int, frame: int) -> float:
    """MISSION_ITEM_INT integer -> the MISSION_ITEM float (degrees, metres or raw)."""
    return raw / location_scale(frame)
