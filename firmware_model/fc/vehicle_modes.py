"""The FC's flight modes as clients see them: the table, DO_SET_MODE decoding, and the
standard modes microservice (AVAILABLE_MODES, CURRENT_MODE).

The numbers (``modes.FlightMode``, dialect enum FORMATION_CUSTOM_MODE) use PX4's
custom_mode layout, ``main << 16 | sub << 24``, because MAVSDK (and pymavlink's
``set_mode_px4``) decode and send that layout for every non-ArduPilot autopilot. A
DO_SET_MODE / SET_MODE custom mode arrives in one of two encodings (docs/protocol.md, the
modes table):

* full: param2 = the 32-bit custom_mode, param3 = 0 (QGroundControl, MAVProxy, SET_MODE);
* PX4 split: param2 = main mode (1-255), param3 = sub mode (MAVSDK, ``set_mode_px4``).

Every mode has bits 0-15 clear, so the two cannot be confused: a param2 below 65536 is a
main mode. Anything else (no CUSTOM_MODE_ENABLED flag, a number that is not one of the
vehicle's modes, e.g. MAVProxy's ArduCopter numbers) is refused with the reason; it is
never reinterpreted.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_model.mavlink import Message, dialect
from firmware_model.modes import FlightMode, ModeState, flight_mode, intended_mode

Msg = Message

MAV_MODE_PROPERTY_AUTO_MODE = 4
"""Upstream MAVLink's MAV_MODE_PROPERTY_AUTO_MODE (the mode needs no user input); absent
from pymavlink 2.4.50's development.xml, so defined here with its upstream value."""


@dataclass(frozen=True)
class ModeInfo:
    """One row of the mode table (AVAILABLE_MODES)."""

    mode: FlightMode
    standard_mode: int
    """MAV_STANDARD_MODE: what a generic client may call it."""
    name: str
    """AVAILABLE_MODES.mode_name: empty for a standard mode (the spec: clients name those)."""


MODE_TABLE: tuple[ModeInfo, ...] = (
    ModeInfo(FlightMode.HOLD, dialect.MAV_STANDARD_MODE_POSITION_HOLD, ""),
    ModeInfo(FlightMode.TAKEOFF, dialect.MAV_STANDARD_MODE_TAKEOFF, ""),
    ModeInfo(FlightMode.MISSION, dialect.MAV_STANDARD_MODE_MISSION, ""),
    ModeInfo(FlightMode.RTL, dialect.MAV_STANDARD_MODE_SAFE_RECOVERY, ""),
    ModeInfo(FlightMode.LAND, dialect.MAV_STANDARD_MODE_LAND, ""),
    ModeInfo(FlightMode.FORMATION, dialect.MAV_STANDARD_MODE_NON_STANDARD, "FORMATION"),
)
"""AVAILABLE_MODES in mode_index order (1-based)."""

_BY_STANDARD = {m.standard_mode: m.mode for m in MODE_TABLE if m.standard_mode}
_MODE_NAMES = " ".join(m.mode.name for m in MODE_TABLE)


def mode_name(custom_mode: int) -> str:
    """The name of a custom mode (``0x...`` for a number that is not a mode)."""
    try:
        return FlightMode(custom_mode).name
    except ValueError:
        return f"0x{custom_mode:08x}"


def decode_custom_mode(base_mode: int, custom: int, sub_mode: int = 0) -> FlightMode | str:
    """The flight mode of DO_SET_MODE (param1, param2, param3) or SET_MODE (base_mode,
    custom_mode, 0): a :class:`FlightMode`, or why the request is not one (integers in
    their envelope: base 0-255, custom 0-2^32-1, sub 0-255)."""
    if not base_mode & dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"base_mode {base_mode} lacks CUSTOM_MODE_ENABLED"
    if 1 <= custom <= 0xFF:  # PX4 split form: main mode, sub mode
        custom = custom << 16 | sub_mode << 24
    elif sub_mode:
        return f"custom mode {custom} with sub mode {sub_mode}: not a mode encoding"
    try:
        return FlightMode(custom)
    except ValueError:
        return f"0x{custom:08x} is not a mode ({_MODE_NAMES})"


def decode_standard_mode(standard_mode: int) -> FlightMode | str:
    """The flight mode of MAV_CMD_DO_SET_STANDARD_MODE param1, or why it is not one."""
    mode = _BY_STANDARD.get(standard_mode)
    if mode is not None:
        return mode
    entry = dialect.enums["MAV_STANDARD_MODE"].get(standard_mode)
    name = entry.name.removeprefix("MAV_STANDARD_MODE_") if entry else "unknown"
    return f"standard mode {standard_mode} ({name}) not supported"


def available_modes(index: int) -> Msg:
    """AVAILABLE_MODES for ``mode_index`` ``index`` (1-based, within the table)."""
    info = MODE_TABLE[index - 1]
    return dialect.MAVLink_available_modes_message(
        number_modes=len(MODE_TABLE),
        mode_index=index,
        standard_mode=info.standard_mode,
        custom_mode=int(info.mode),
        properties=MAV_MODE_PROPERTY_AUTO_MODE,
        mode_name=info.name.encode("ascii"),
    )


def standard_mode(mode: FlightMode) -> int:
    """The MAV_STANDARD_MODE of a flight mode (NON_STANDARD for FORMATION)."""
    return next(m.standard_mode for m in MODE_TABLE if m.mode is mode)


def current_mode(state: ModeState) -> Msg:
    """CURRENT_MODE: the mode shown, its standard mode, and the mode last commanded."""
    shown = flight_mode(state)
    return dialect.MAVLink_current_mode_message(
        standard_mode=standard_mode(shown),
        custom_mode=int(shown),
        intended_custom_mode=int(intended_mode(state)),
    )


def available_modes_monitor() -> Msg:
    """AVAILABLE_MODES_MONITOR: the set of modes never changes, so its sequence stays 0
    (sent only on request or at a rate set by SET_MESSAGE_INTERVAL: the spec emits it
    unprompted only after a change)."""
    return dialect.MAVLink_available_modes_monitor_message(seq=0)
