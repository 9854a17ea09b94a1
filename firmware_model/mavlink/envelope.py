"""Inbound envelopes: the range of every field the FC uses, one table per message.

A packet's fields are checked here, once, where they enter the FC (``check_message`` in the
endpoint, before dispatch; ``check_command`` in the command service, before the handler):
every numeric field the FC reads has a :class:`Range` (finite, within bounds, integral or
one of a few values where that is the field's meaning). A message outside its envelope is
dropped and counted by its cause (``"<MESSAGE>.<field>"``); a command outside its envelope
is DENIED. What needs the receiver's state (sequence and time windows, the slot against the
path in use) is judged by the consumer; docs/protocol.md section 8 lists both.

The bounds are the FC's models' own limits, not guesses about an attacker: the path model's
(``firmware_model.geometry``), the parameter table's, the mission model's altitude and the
MAVLink field types the FC answers in.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

from firmware_model.geometry import MAX_CENTRE_M, MAX_SEMI_AXIS_M, MIN_SEMI_AXIS_M
from firmware_model.mavlink import Message, dialect
from firmware_model.params import CONTROL_PARAM_BY_NAME, PREDICTOR_STRAIGHT, PREDICTOR_TURN
from firmware_model.ranges import Range

MAX_COORDINATE_M = 10_000.0
"""Largest |x|, |y|, |z| of a position the FC takes from the wire (vision fixes, neighbours)."""
MAX_SPEED_MPS = 1_000.0
"""Largest |v| of a neighbour's broadcast velocity (the control table's speeds are <= 100)."""
MAX_RATE_RPS = 1_000.0
"""Largest |turn rate| of a broadcast (a ground-course rate can exceed the turn limit)."""
MAX_ARC_M = 100_000.0
"""Largest |arc| of a broadcast: beyond the perimeter of the largest path (< 8 * 10 km)."""
MAX_ANGLE_RAD = 2.0 * math.pi
"""Largest |angle| (yaw, ellipse rotation) the FC takes: one turn either way."""
MAX_ALTITUDE_M = 500.0
"""Largest takeoff altitude (the mission model's and TKO_ALT's bound)."""


def _span(limit: float, *, nan_ok: bool = False) -> Range:
    return Range(-limit, limit, nan_ok=nan_ok)


def _choices(*values: float) -> Range:
    return Range(min(values), max(values), integer=True, choices=frozenset(values))


_POSITION = _span(MAX_COORDINATE_M)
_ANGLE = _span(MAX_ANGLE_RAD)
_QUATERNION = _span(1.0 + 1e-3)  # (float32 rounding of a unit quaternion)
_slot = CONTROL_PARAM_BY_NAME["FORM_SLOT"]

MESSAGE_ENVELOPES: Mapping[str, Mapping[str, Range]] = {
    "FORMATION_ELLIPSE": {
        "center_x": _span(MAX_CENTRE_M),
        "center_y": _span(MAX_CENTRE_M),
        "semi_major": Range(MIN_SEMI_AXIS_M, MAX_SEMI_AXIS_M),
        "semi_minor": Range(MIN_SEMI_AXIS_M, MAX_SEMI_AXIS_M),
        "rotation": _ANGLE,
    },
    "FORMATION_NEIGHBOUR_STATE": {
        "x": _POSITION,
        "y": _POSITION,
        "vx": _span(MAX_SPEED_MPS),
        "vy": _span(MAX_SPEED_MPS),
        "turn_rate": _span(MAX_RATE_RPS),
        "slot": Range(_slot.min, _slot.max),
        "predictor": _choices(PREDICTOR_STRAIGHT, PREDICTOR_TURN),
        "arc": _span(MAX_ARC_M, nan_ok=True),
        "reference_arc": _span(MAX_ARC_M, nan_ok=True),  # NaN from followers
    },
    "VISION_POSITION_ESTIMATE": {"x": _POSITION, "y": _POSITION, "z": _POSITION, "yaw": _ANGLE},
    "ODOMETRY": {
        "frame_id": _choices(dialect.MAV_FRAME_LOCAL_NED, dialect.MAV_FRAME_LOCAL_FRD),
        "x": _POSITION,
        "y": _POSITION,
        "z": _POSITION,
        "q": _QUATERNION,
    },
    "ATT_POS_MOCAP": {"x": _POSITION, "y": _POSITION, "z": _POSITION, "q": _QUATERNION},
    "REQUEST_DATA_STREAM": {"start_stop": _choices(0, 1)},
    "SETUP_SIGNING": {"initial_timestamp": Range(0, 2**48 - 1, integer=True)},  # 48 bits
}
"""Per message type the FC handles, the fields it reads (array fields: every element).
Message types not listed carry no number the FC uses unchecked: integer fields whose wire
type is their range, or services that validate themselves (parameters, missions)."""

_MESSAGE_ID = 2**24 - 1  # MAVLink 2 message ids are 24 bits

COMMAND_ENVELOPES: Mapping[int, Mapping[int, Range]] = {
    dialect.MAV_CMD_COMPONENT_ARM_DISARM: {1: _choices(0, 1)},
    dialect.MAV_CMD_NAV_TAKEOFF: {7: _span(MAX_ALTITUDE_M, nan_ok=True)},  # <= 0, NaN: TKO_ALT
    dialect.MAV_CMD_MISSION_START: {1: Range(0, 65535, integer=True, nan_ok=True)},
    dialect.MAV_CMD_DO_SET_MODE: {  # base mode, custom mode (full or PX4 main), PX4 sub mode
        1: Range(0, 255, integer=True),
        2: Range(0, 2**32 - 1, integer=True),
        3: Range(0, 255, integer=True, nan_ok=True),
    },
    dialect.MAV_CMD_DO_SET_STANDARD_MODE: {1: Range(0, 255, integer=True)},
    dialect.MAV_CMD_DO_PAUSE_CONTINUE: {1: _choices(0, 1)},
    dialect.MAV_CMD_DO_SET_MISSION_CURRENT: {1: Range(-1, 65535, integer=True)},
    dialect.MAV_CMD_REQUEST_MESSAGE: {1: Range(0, _MESSAGE_ID, integer=True)},
    dialect.MAV_CMD_SET_MESSAGE_INTERVAL: {
        1: Range(0, _MESSAGE_ID, integer=True),
        2: Range(-1, 2**31 - 1),  # MESSAGE_INTERVAL.interval_us is an int32
    },
    dialect.MAV_CMD_GET_MESSAGE_INTERVAL: {1: Range(0, 65535, integer=True)},  # a uint16 reply
}
"""Per command the FC executes, the parameters (1-7) it reads as numbers. DO_FORMATION_SLOT
is judged by the parameter table; commands not listed read no parameter, or only compare
one with a constant (reboot's 0/1, the force-disarm value)."""


class Violation(NamedTuple):
    """Why a message or command is outside its envelope."""

    cause: str
    """``"<MESSAGE>.<field>"`` or ``"<COMMAND>.param<i>"``: a bounded key for counters."""
    detail: str
    """The cause with the offending value and the range, for the log."""


def _field_violation(kind: str, name: str, value: object, rule: Range) -> Violation | None:
    values = value if isinstance(value, (list, tuple)) else (value,)
    for v in values:
        if not rule.admits(v):
            cause = f"{kind}.{name}"
            return Violation(cause, f"{cause} {v!r}: not {rule.describe()}")
    return None


_Rule = tuple[str, float, float, bool, Range]


def _compile(name: str, rules: Mapping[str, Range]) -> tuple[_Rule, ...]:
    """(field, lo, hi, plain, rule) per field; ``plain``: a scalar that only needs lo <= v <= hi."""
    msgtype = next(t for t in dialect.mavlink_map.values() if t.msgname == name)
    arrays = dict(zip(msgtype.ordered_fieldnames, msgtype.array_lengths, strict=True))
    return tuple(
        (field, rule.lo, rule.hi, not (arrays[field] or rule.integer or rule.choices), rule)
        for field, rule in rules.items()
    )


_COMPILED = {name: _compile(name, rules) for name, rules in MESSAGE_ENVELOPES.items()}


def check_message(msg: Message) -> Violation | None:
    """The first field of ``msg`` outside its envelope, or None."""
    rules = _COMPILED.get(msg.get_type())
    if rules is None:
        return None
    for name, lo, hi, plain, rule in rules:
        value = getattr(msg, name)
        if plain and lo <= value <= hi:  # (the common case, without a call)
            continue
        violation = _field_violation(msg.get_type(), name, value, rule)
        if violation is not None:
            return violation
    return None


def command_name(command: int) -> str:
    """``MAV_CMD_`` name without the prefix (the number when unknown)."""
    entry = dialect.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else str(command)


def check_command(command: int, params: tuple[float, ...]) -> Violation | None:
    """The first parameter (1-7) of ``command`` outside its envelope, or None."""
    for index, rule in COMMAND_ENVELOPES.get(command, {}).items():
        value = params[index - 1]
        if not rule.admits(value):
            cause = f"{command_name(command)}.param{index}"
            return Violation(cause, f"{cause} {value:g}: not {rule.describe()}")
    return None
