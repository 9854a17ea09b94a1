"""What a mission must be before the operator sends it: not empty, within the vehicle's
capacity, every item valid and every value representable in its MISSION_ITEM_INT field.

One rule for every way a mission enters (a QGC WPL file, a formation mission, the Python
API): :func:`mission_problem` says what is wrong, or None. An empty mission is never
uploaded: on the vehicle an upload of 0 items clears the stored mission, and that only
happens when the operator asks for a clear (``formation mission clear``,
``Operator.clear_mission``).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence

from firmware_model.mission import MissionItem, validate_item

MISSION_CAPACITY = 500
"""Items this project's FCs store (sitl/fc/endpoint.py, ``mission_capacity``). The client
refuses a larger mission before sending anything; a real vehicle with more room can be
given its own capacity (``--capacity``, ``Operator.connect(mission_capacity=...)``)."""
MAX_CAPACITY = 0xFFFF
"""MISSION_COUNT is a uint16: no vehicle can take more."""

_UNSIGNED = {"seq": 16, "command": 16, "frame": 8, "autocontinue": 8, "mission_type": 8}
_INT32 = ("x", "y")
_FLOATS = ("param1", "param2", "param3", "param4", "z")


def check_capacity(capacity: int) -> int:
    """``capacity`` if it is an item count 1..65535 (ValueError otherwise)."""
    if isinstance(capacity, bool) or not isinstance(capacity, int):
        raise ValueError(f"mission capacity {capacity!r} is not an integer")
    if not 1 <= capacity <= MAX_CAPACITY:
        raise ValueError(f"mission capacity {capacity} must be 1..{MAX_CAPACITY}")
    return capacity


def wire_problem(item: MissionItem) -> str | None:
    """Why ``item`` cannot travel as MISSION_ITEM_INT (a field outside its C type:
    integers out of range, a float beyond float32 or infinite), or None."""
    for name, bits in _UNSIGNED.items():
        value = getattr(item, name)
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2**bits:
            return f"{name} {value!r} is not a uint{bits}"
    for name in _INT32:
        value = getattr(item, name)
        if isinstance(value, bool) or not isinstance(value, int) or not -(2**31) <= value < 2**31:
            return f"{name} {value!r} is not an int32"
    for name in _FLOATS:
        value = getattr(item, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"{name} {value!r} is not a number"
        try:
            if math.isinf(value):
                return f"{name} {value!r} must be a finite float32 or NaN"
            struct.pack("<f", float(value))
        except OverflowError:
            return f"{name} {value!r} is beyond the float32 range (+-3.4028235e38)"
    return None


def item_problem(item: MissionItem) -> str | None:
    """Why one item cannot be uploaded (the FC's own validation, then the wire), or None."""
    wire = wire_problem(item)
    if wire is not None:
        return wire
    check = validate_item(item)
    return None if check.ok else check.reason


def mission_problem(items: Sequence[MissionItem], capacity: int = MISSION_CAPACITY) -> str | None:
    """Why ``items`` (numbered 0..n-1) must not be uploaded, or None."""
    if not items:
        return "the mission is empty (an empty upload would clear the vehicle's mission; use clear)"
    if len(items) > capacity:
        return f"{len(items)} items exceed the vehicle's capacity of {capacity}"
    for index, item in enumerate(items):
        if item.seq != index:
            return f"item {index} has seq {item.seq}"
        problem = item_problem(item)
        if problem is not None:
            return f"item {index}: {problem}"
    return None
