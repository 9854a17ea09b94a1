"""Mission items: the model, their MAVLink encoding, frames and validation.

Shared by the FC (mission store, executor) and the GCS (planner, files). Items travel as
MISSION_ITEM_INT. Commands (parameters as the MAVLink spec defines them; docs/protocol.md §5):

=====================================  ==================================================
command                                vehicle rule
=====================================  ==================================================
MAV_CMD_NAV_WAYPOINT (16)              p1 hold s >= 0, p2 acceptance radius m (0 = WPN_ACC_RAD),
                                       p3 pass radius 0 only, p4 yaw deg (NED; NaN keep)
MAV_CMD_NAV_LOITER_UNLIM (17)          p3 radius ignored (multicopter), p4 yaw as 16
MAV_CMD_NAV_LOITER_TIME (19)           p1 s >= 0, p3 radius ignored, p4 yaw as 16
MAV_CMD_NAV_RETURN_TO_LAUNCH (20)      no parameters (position fields ignored)
MAV_CMD_NAV_LAND (21)                  p2 precision mode 0 only, p4 yaw as 16; x/y or
                                       INT32_MAX (here); z ignored
MAV_CMD_NAV_TAKEOFF (22)               z altitude per frame; x/y, p1, p4 ignored
MAV_CMD_NAV_DELAY (93)                 p1 s >= 0; p2-p4 (time of day) -1 only
MAV_CMD_DO_CHANGE_SPEED (178)          p1 0/1 (air = ground speed); p2 > 0 (a valid FORM_U0),
                                       -1 no change, -2 default (WPN_SPEED); p3 -1/-2/NaN
MAV_CMD_NAV_FORMATION_ORBIT (42800)    p1 semi-major a, p2 semi-minor b in [0.1, 10000] m,
                                       p3 rotation rad (CCW from east), p4 speed m/s (0/NaN =
                                       FORM_U0), x/y centre, z altitude per frame
MAV_CMD_DO_FORMATION_SLOT (42801)      frame MISSION: p1 lane m, p2 arc slot m, p3 direction
                                       -1/+1, p4 failsafe action 0/1/2
=====================================  ==================================================

Frames (:func:`item_target_world`): LOCAL_NED (1) x north, y east (m * 1e4), z **down**
(altitude 1.5 m is z = -1.5); LOCAL_ENU (4) x east, y north (m * 1e4), z up; GLOBAL (0) and
GLOBAL_INT (5) x latitude, y longitude (degE7), z m AMSL; GLOBAL_RELATIVE_ALT (3, 6 _INT) the
same with z m above home. Local origin = world origin; global positions go through the
hall's geodetic origin. x = y = INT32_MAX means the vehicle's current position. Commands
without a position (RTL, DELAY, CHANGE_SPEED) accept MISSION and every position frame; the
slot item only MISSION. Any other frame is MAV_MISSION_UNSUPPORTED_FRAME.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from firmware_model.geodesy import DEG_E7, INT32_MAX, GeodeticError, GeodeticOrigin
from firmware_model.geometry import MAX_CENTRE_M, MAX_SEMI_AXIS_M, MIN_SEMI_AXIS_M
from firmware_model.mavlink import MISSION_LOCAL_SCALE, Message, dialect
from firmware_model.params import CONTROL_PARAM_BY_NAME

CMD_WAYPOINT = dialect.MAV_CMD_NAV_WAYPOINT
CMD_LOITER_UNLIM = dialect.MAV_CMD_NAV_LOITER_UNLIM
CMD_LOITER_TIME = dialect.MAV_CMD_NAV_LOITER_TIME
CMD_RTL = dialect.MAV_CMD_NAV_RETURN_TO_LAUNCH
CMD_TAKEOFF = dialect.MAV_CMD_NAV_TAKEOFF
CMD_LAND = dialect.MAV_CMD_NAV_LAND
CMD_DELAY = dialect.MAV_CMD_NAV_DELAY
CMD_CHANGE_SPEED = dialect.MAV_CMD_DO_CHANGE_SPEED
CMD_ORBIT = dialect.MAV_CMD_NAV_FORMATION_ORBIT
CMD_SLOT = dialect.MAV_CMD_DO_FORMATION_SLOT
SUPPORTED_COMMANDS = frozenset(
    {
        CMD_WAYPOINT,
        CMD_LOITER_UNLIM,
        CMD_LOITER_TIME,
        CMD_RTL,
        CMD_TAKEOFF,
        CMD_LAND,
        CMD_DELAY,
        CMD_CHANGE_SPEED,
        CMD_ORBIT,
        CMD_SLOT,
    }
)
DO_COMMANDS = frozenset({CMD_CHANGE_SPEED, CMD_SLOT})
"""Items that apply at once and do not stop the mission (no MISSION_ITEM_REACHED)."""

FRAME_GLOBAL = dialect.MAV_FRAME_GLOBAL
FRAME_LOCAL_NED = dialect.MAV_FRAME_LOCAL_NED
FRAME_MISSION = dialect.MAV_FRAME_MISSION
FRAME_GLOBAL_RELATIVE_ALT = dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT
FRAME_LOCAL_ENU = dialect.MAV_FRAME_LOCAL_ENU
FRAME_GLOBAL_INT = dialect.MAV_FRAME_GLOBAL_INT
FRAME_GLOBAL_RELATIVE_ALT_INT = dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
LOCAL_FRAMES = frozenset({FRAME_LOCAL_NED, FRAME_LOCAL_ENU})
GLOBAL_FRAMES = frozenset(
    {FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT}
)
RELATIVE_ALT_FRAMES = frozenset({FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT})
POSITION_FRAMES = LOCAL_FRAMES | GLOBAL_FRAMES
_POSITION_FREE = frozenset({CMD_RTL, CMD_DELAY, CMD_CHANGE_SPEED})
"""Commands without a position: any supported frame (x, y, z unused)."""

MAX_ALTITUDE_M = 500.0
HERE = INT32_MAX
"""x = y = INT32_MAX: the vehicle's current position."""

ACCEPTED = dialect.MAV_MISSION_ACCEPTED


@dataclass(frozen=True)
class FrameReference:
    """What positions resolve against: the hall's geodetic origin, home (world m) and the
    horizontal envelope (|x|, |y| of every target, m)."""

    origin: GeodeticOrigin = field(default_factory=GeodeticOrigin)
    home_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_horizontal_m: float = MAX_CENTRE_M


@dataclass(frozen=True)
class ItemTarget:
    """An item's position in the world frame: ``xy_m`` (east, north) or None for the
    vehicle's current position, and ``z_m`` up (NaN when the command ignores z)."""

    xy_m: tuple[float, float] | None
    z_m: float


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as stored (x, y are the raw int32 fields: metres * 1e4)."""

    seq: int
    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: int = 1
    mission_type: int = dialect.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_message(cls, msg: Message) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float local x/y in metres)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = DEG_E7 if msg.frame in GLOBAL_FRAMES else MISSION_LOCAL_SCALE
            here = not (math.isfinite(x) and math.isfinite(y))  # NaN: the default (here)
            x, y = (HERE, HERE) if here else (_to_int32(x * scale), _to_int32(y * scale))
        return cls(
            seq=int(msg.seq),
            command=int(msg.command),
            frame=int(msg.frame),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=int(x),
            y=int(y),
            z=float(msg.z),
            autocontinue=int(msg.autocontinue),
            mission_type=int(getattr(msg, "mission_type", 0)),
        )

    def to_message(
        self, target_system: int, target_component: int, current: bool = False
    ) -> dialect.MAVLink_mission_item_int_message:
        """As MISSION_ITEM_INT addressed to ``target_system``/``target_component``."""
        return dialect.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            int(current),
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    def to_dict(self) -> dict[str, float | int | None]:
        """JSON-friendly mapping (NaN is kept as None)."""
        return {
            k: (None if isinstance(v, float) and math.isnan(v) else v)
            for k, v in asdict(self).items()
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> MissionItem:
        """Inverse of :meth:`to_dict`; raises KeyError/TypeError/ValueError on bad input."""
        fields: dict[str, Any] = {}
        for name in cls.__dataclass_fields__:
            if name not in data:
                if name in ("autocontinue", "mission_type"):
                    continue
                raise KeyError(f"mission item field {name!r} missing")
            value = data[name]
            if name in ("seq", "command", "frame", "x", "y", "autocontinue", "mission_type"):
                if isinstance(value, bool) or not isinstance(value, int):
                    raise TypeError(f"mission item field {name!r} must be an integer")
                fields[name] = value
            else:
                fields[name] = math.nan if value is None else float(value)  # type: ignore[arg-type]  # (TypeError)
        return cls(**fields)

    def with_seq(self, seq: int) -> MissionItem:
        """A copy renumbered to ``seq``."""
        return MissionItem(**{**asdict(self), "seq": seq})

    def world_xy(self) -> tuple[float, float]:
        """x, y as world (x east, y north) metres, for LOCAL_NED or LOCAL_ENU items."""
        a, b = self.x / MISSION_LOCAL_SCALE, self.y / MISSION_LOCAL_SCALE
        return (b, a) if self.frame == FRAME_LOCAL_NED else (a, b)

    @property
    def is_here(self) -> bool:
        """x = y = INT32_MAX: the vehicle's current position."""
        return self.x == HERE and self.y == HERE


def _to_int32(value: float) -> int:
    if not math.isfinite(value):
        return 0
    return max(-(2**31), min(2**31 - 1, round(value)))


def _local_xy(x_east: float, y_north: float, frame: int) -> tuple[int, int]:
    if frame == FRAME_LOCAL_NED:
        a, b = y_north, x_east
    elif frame == FRAME_LOCAL_ENU:
        a, b = x_east, y_north
    else:
        raise ValueError(f"frame {frame} is not a local frame")
    return _to_int32(a * MISSION_LOCAL_SCALE), _to_int32(b * MISSION_LOCAL_SCALE)


def _local_z(altitude_m: float, frame: int) -> float:
    """An altitude (m above the hall origin, up) as a local frame's z (NED: down)."""
    return -float(altitude_m) if frame == FRAME_LOCAL_NED else float(altitude_m)


# ---------------------------------------------------------------- frames


def item_target_world(item: MissionItem, ref: FrameReference) -> ItemTarget:
    """Where ``item`` is, in the world frame (x east, y north, z up), by its frame.

    Raises GeodeticError for a global position outside the projection (latitude beyond
    +-90, longitude beyond +-180) and ValueError for a frame without positions.
    """
    frame = item.frame
    if frame == FRAME_LOCAL_NED:
        z = -item.z
    elif frame == FRAME_LOCAL_ENU:
        z = item.z
    elif frame in RELATIVE_ALT_FRAMES:
        z = ref.home_m[2] + item.z
    elif frame in GLOBAL_FRAMES:
        z = item.z - ref.origin.altitude_m
    else:
        raise ValueError(f"frame {frame} has no position")
    if item.is_here:
        return ItemTarget(None, z)
    if frame in LOCAL_FRAMES:
        a, b = item.x / MISSION_LOCAL_SCALE, item.y / MISSION_LOCAL_SCALE
        return ItemTarget((b, a) if frame == FRAME_LOCAL_NED else (a, b), z)
    east, north, _ = ref.origin.geodetic_to_world(item.x / DEG_E7, item.y / DEG_E7, 0.0)
    return ItemTarget((east, north), z)


def local_items(items: Sequence[MissionItem], ref: FrameReference) -> tuple[MissionItem, ...]:
    """``items`` with every orbit item in a global frame resolved to LOCAL_ENU (the
    formation flight reads local orbits only)."""
    out = []
    for item in items:
        if item.command == CMD_ORBIT and item.frame in GLOBAL_FRAMES:
            target = item_target_world(item, ref)
            x_east, y_north = target.xy_m or (0.0, 0.0)
            x, y = _local_xy(x_east, y_north, FRAME_LOCAL_ENU)
            item = MissionItem(
                **{**asdict(item), "frame": FRAME_LOCAL_ENU, "x": x, "y": y, "z": target.z_m}
            )
        out.append(item)
    return tuple(out)


# ---------------------------------------------------------------- constructors


def takeoff_item(seq: int, altitude_m: float, frame: int = FRAME_LOCAL_NED) -> MissionItem:
    """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` (m above the hall origin; a local frame; x, y
    are ignored: the vehicle climbs in place)."""
    return MissionItem(seq, CMD_TAKEOFF, frame, z=_local_z(altitude_m, frame))


def waypoint_item(
    seq: int,
    x_east_m: float,
    y_north_m: float,
    altitude_m: float,
    *,
    hold_s: float = 0.0,
    acceptance_m: float = 0.0,
    frame: int = FRAME_LOCAL_NED,
) -> MissionItem:
    """MAV_CMD_NAV_WAYPOINT at a world point (a local frame)."""
    x, y = _local_xy(x_east_m, y_north_m, frame)
    z = _local_z(altitude_m, frame)
    return MissionItem(seq, CMD_WAYPOINT, frame, hold_s, acceptance_m, 0.0, math.nan, x, y, z)


def orbit_item(
    seq: int,
    center_x_m: float,
    center_y_m: float,
    semi_major_m: float,
    semi_minor_m: float,
    rotation_rad: float,
    speed_mps: float,
    altitude_m: float,
    frame: int = FRAME_LOCAL_NED,
) -> MissionItem:
    """MAV_CMD_NAV_FORMATION_ORBIT; centre in world x east / y north metres."""
    x, y = _local_xy(center_x_m, center_y_m, frame)
    return MissionItem(
        seq,
        CMD_ORBIT,
        frame,
        float(semi_major_m),
        float(semi_minor_m),
        float(rotation_rad),
        float(speed_mps),
        x,
        y,
        _local_z(altitude_m, frame),
    )


def slot_item(
    seq: int, lane_m: float, slot_m: float, direction: int, failsafe_action: int
) -> MissionItem:
    """MAV_CMD_DO_FORMATION_SLOT (frame MAV_FRAME_MISSION)."""
    return MissionItem(
        seq,
        CMD_SLOT,
        FRAME_MISSION,
        float(lane_m),
        float(slot_m),
        float(direction),
        float(failsafe_action),
        z=math.nan,
    )


def land_item(seq: int, frame: int = FRAME_LOCAL_NED) -> MissionItem:
    """MAV_CMD_NAV_LAND at the current position (x = y = INT32_MAX)."""
    return MissionItem(seq, CMD_LAND, frame, param4=math.nan, x=HERE, y=HERE)


# ---------------------------------------------------------------- validation


@dataclass(frozen=True)
class ItemCheck:
    """Validation verdict: a MAV_MISSION_RESULT code (ACCEPTED = 0) and a reason."""

    result: int = ACCEPTED
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == ACCEPTED


def _bad(code: int, reason: str) -> ItemCheck:
    return ItemCheck(code, reason)


_P1 = dialect.MAV_MISSION_INVALID_PARAM1
_P2 = dialect.MAV_MISSION_INVALID_PARAM2
_P3 = dialect.MAV_MISSION_INVALID_PARAM3
_P4 = dialect.MAV_MISSION_INVALID_PARAM4
_P5 = dialect.MAV_MISSION_INVALID_PARAM5_X
_P6 = dialect.MAV_MISSION_INVALID_PARAM6_Y
_P7 = dialect.MAV_MISSION_INVALID_PARAM7


def check_target(item: MissionItem, ref: FrameReference, *, needs_xy: bool) -> ItemCheck:
    """The item's resolved position inside the envelope: |x|, |y| <= ``max_horizontal_m``
    and altitude in (0, MAX_ALTITUDE_M] m above the hall origin. ``needs_xy``: the item
    needs a real position (INT32_MAX, "here", refused)."""
    try:
        target = item_target_world(item, ref)
    except GeodeticError as exc:
        return _bad(_P5, f"position: {exc}")
    if target.xy_m is None:
        if needs_xy:
            return _bad(_P5, "x, y INT32_MAX (current position) not allowed for this command")
    else:
        east, north = target.xy_m
        east_code, north_code = (_P5, _P6) if item.frame == FRAME_LOCAL_ENU else (_P6, _P5)
        for code, name, value in ((east_code, "east", east), (north_code, "north", north)):
            if not abs(value) <= ref.max_horizontal_m:
                limit = ref.max_horizontal_m
                return _bad(code, f"{name} {value:.6g} m is outside the {limit:g} m envelope")
    if not _altitude_ok(target.z_m):
        hint = ""
        if item.frame == FRAME_LOCAL_NED:
            hint = " (LOCAL_NED z is down: altitude 1.5 m is z = -1.5)"
        return _bad(
            _P7,
            f"z={item.z:g} in frame {item.frame} is altitude {target.z_m:.6g} m, "
            f"must be in (0, {MAX_ALTITUDE_M:g}]{hint}",
        )
    return ItemCheck()


def _altitude_ok(altitude_m: float) -> bool:
    return math.isfinite(altitude_m) and 0.0 < altitude_m <= MAX_ALTITUDE_M


def check_world_point(
    east_m: float, north_m: float, altitude_m: float, ref: FrameReference
) -> ItemCheck:
    """A world point inside the envelope (the rule of :func:`check_target`)."""
    limit = ref.max_horizontal_m
    for code, name, value in ((_P5, "east", east_m), (_P6, "north", north_m)):
        if not abs(value) <= limit:
            return _bad(code, f"{name} {value:.6g} m is outside the {limit:g} m envelope")
    if not _altitude_ok(altitude_m):
        return _bad(_P7, f"altitude {altitude_m:.6g} m must be in (0, {MAX_ALTITUDE_M:g}]")
    return ItemCheck()


def _check_non_negative(code: int, name: str, value: float) -> ItemCheck:
    if not (math.isfinite(value) and value >= 0.0):
        return _bad(code, f"{name} {value} must be finite and >= 0")
    return ItemCheck()


def _check_yaw(item: MissionItem) -> ItemCheck:
    if math.isinf(item.param4):
        return _bad(_P4, f"yaw {item.param4} deg must be finite (or NaN: keep the heading)")
    return ItemCheck()


def _first_failure(*checks: ItemCheck) -> ItemCheck:
    return next((c for c in checks if not c.ok), ItemCheck())


def _check_waypoint(item: MissionItem, ref: FrameReference) -> ItemCheck:
    pass_radius = ItemCheck()
    if item.param3 != 0.0:
        pass_radius = _bad(_P3, f"pass radius {item.param3} m: only 0 (stop at the waypoint)")
    return _first_failure(
        _check_non_negative(_P1, "hold time s", item.param1),
        _check_non_negative(_P2, "acceptance radius m", item.param2),
        pass_radius,
        _check_yaw(item),
        check_target(item, ref, needs_xy=False),
    )


def _check_loiter(item: MissionItem, ref: FrameReference) -> ItemCheck:
    timed = item.command == CMD_LOITER_TIME
    return _first_failure(
        _check_non_negative(_P1, "loiter time s", item.param1) if timed else ItemCheck(),
        _check_yaw(item),
        check_target(item, ref, needs_xy=False),
    )


def _check_land(item: MissionItem, ref: FrameReference) -> ItemCheck:
    if item.param2 not in (0.0,) and not math.isnan(item.param2):
        return _bad(_P2, f"precision land mode {item.param2}: only 0 (no precision landing)")
    check = _check_yaw(item)
    if not check.ok or item.is_here:
        return check
    probe = MissionItem(**{**asdict(item), "z": -1.0 if item.frame == FRAME_LOCAL_NED else 1.0})
    if item.frame in GLOBAL_FRAMES:  # z is ignored: check x, y only
        probe = MissionItem(**{**asdict(probe), "frame": FRAME_GLOBAL_RELATIVE_ALT_INT})
    return check_target(probe, ref, needs_xy=False)


def _check_takeoff(item: MissionItem, ref: FrameReference) -> ItemCheck:
    here = MissionItem(**{**asdict(item), "x": HERE, "y": HERE})  # x, y ignored: climbs in place
    return check_target(here, ref, needs_xy=False)


def _check_delay(item: MissionItem) -> ItemCheck:
    check = _check_non_negative(_P1, "delay s", item.param1)
    if not check.ok:
        return check
    for code, name, value in (
        (_P2, "hour", item.param2),
        (_P3, "minute", item.param3),
        (_P4, "second", item.param4),
    ):
        if value != -1.0:
            return _bad(code, f"{name} {value}: only -1 (no time-of-day clock)")
    return ItemCheck()


def check_change_speed(
    param1: float, param2: float, param3: float, invalid: Sequence[int]
) -> ItemCheck:
    """DO_CHANGE_SPEED's parameters (item and command); ``invalid`` the codes for p1-p3."""
    if param1 not in (0.0, 1.0):
        return _bad(invalid[0], f"speed type {param1}: only 0 (air) or 1 (ground)")
    if param2 not in (-1.0, -2.0):
        try:
            CONTROL_PARAM_BY_NAME["FORM_UMAX"].validate(param2)
        except ValueError as exc:
            return _bad(invalid[1], f"speed {param2} m/s (or -1 no change, -2 default): {exc}")
        if not param2 > 0.0:
            return _bad(invalid[1], f"speed {param2} m/s must be > 0 (or -1, -2)")
    if not (math.isnan(param3) or param3 in (-1.0, -2.0)):
        return _bad(invalid[2], f"throttle {param3}: only -1, -2 or NaN (no throttle control)")
    return ItemCheck()


def _check_orbit(item: MissionItem, ref: FrameReference) -> ItemCheck:
    for code, name, value in ((_P1, "semi-major", item.param1), (_P2, "semi-minor", item.param2)):
        if not (math.isfinite(value) and MIN_SEMI_AXIS_M <= value <= MAX_SEMI_AXIS_M):
            return _bad(
                code,
                f"{name} axis {value} m must be in [{MIN_SEMI_AXIS_M:g}, {MAX_SEMI_AXIS_M:g}]",
            )
    if not math.isfinite(item.param3):
        return _bad(_P3, "rotation must be finite")
    speed = item.param4
    if not (math.isnan(speed) or speed == 0.0):
        try:
            CONTROL_PARAM_BY_NAME["FORM_U0"].validate(speed)
        except ValueError as exc:
            return _bad(_P4, f"speed: {exc}")
    return check_target(item, ref, needs_xy=True)


def _check_slot(item: MissionItem) -> ItemCheck:
    for code, param, value in ((_P1, "FORM_LANE", item.param1), (_P2, "FORM_SLOT", item.param2)):
        try:
            CONTROL_PARAM_BY_NAME[param].validate(value)
        except ValueError as exc:
            return _bad(code, str(exc))
    if item.param3 not in (-1.0, 1.0):
        return _bad(_P3, f"direction {item.param3} must be -1 or +1")
    if item.param4 not in (0.0, 1.0, 2.0):
        return _bad(
            _P4, f"failsafe action {item.param4} must be 0 (continue), 1 (hold) or 2 (land)"
        )
    return ItemCheck()


_COMMAND_NAMES = {
    getattr(dialect, name): name.removeprefix("MAV_CMD_")
    for name in dir(dialect)
    if name.startswith("MAV_CMD_") and isinstance(getattr(dialect, name), int)
}


def command_name(command: int) -> str:
    """``NAV_WAYPOINT (16)``, or the bare number for an unknown command."""
    name = _COMMAND_NAMES.get(command)
    return f"{name} ({command})" if name else str(command)


def _check_frame(item: MissionItem) -> ItemCheck:
    if item.command == CMD_SLOT:
        wanted = frozenset({FRAME_MISSION})
    elif item.command in _POSITION_FREE:
        wanted = POSITION_FRAMES | {FRAME_MISSION}
    else:
        wanted = POSITION_FRAMES
    if item.frame not in wanted:
        return _bad(
            dialect.MAV_MISSION_UNSUPPORTED_FRAME,
            f"frame {item.frame} not supported for {command_name(item.command)} "
            f"(use {', '.join(str(f) for f in sorted(wanted))})",
        )
    return ItemCheck()


def validate_item(item: MissionItem, ref: FrameReference | None = None) -> ItemCheck:
    """Check one item's mission type, command, frame and parameters; positions resolve
    against ``ref`` (default: the default origin, home at the world origin)."""
    ref = ref or FrameReference()
    if item.mission_type != dialect.MAV_MISSION_TYPE_MISSION:
        return _bad(dialect.MAV_MISSION_UNSUPPORTED, f"mission type {item.mission_type}")
    if item.command not in SUPPORTED_COMMANDS:
        return _bad(
            dialect.MAV_MISSION_UNSUPPORTED, f"command {command_name(item.command)} not supported"
        )
    frame = _check_frame(item)
    if not frame.ok:
        return frame
    command = item.command
    if command == CMD_WAYPOINT:
        return _check_waypoint(item, ref)
    if command in (CMD_LOITER_UNLIM, CMD_LOITER_TIME):
        return _check_loiter(item, ref)
    if command == CMD_LAND:
        return _check_land(item, ref)
    if command == CMD_TAKEOFF:
        return _check_takeoff(item, ref)
    if command == CMD_DELAY:
        return _check_delay(item)
    if command == CMD_CHANGE_SPEED:
        return check_change_speed(item.param1, item.param2, item.param3, (_P1, _P2, _P3))
    if command == CMD_ORBIT:
        return _check_orbit(item, ref)
    if command == CMD_SLOT:
        return _check_slot(item)
    return ItemCheck()  # RTL: nothing to check


def validate_mission(
    items: Sequence[MissionItem], capacity: int, ref: FrameReference | None = None
) -> ItemCheck:
    """Check a whole mission: size, contiguous sequence numbers and every item."""
    if len(items) > capacity:
        return _bad(dialect.MAV_MISSION_NO_SPACE, f"{len(items)} items > capacity {capacity}")
    for index, item in enumerate(items):
        if item.seq != index:
            return _bad(dialect.MAV_MISSION_INVALID_SEQUENCE, f"item {index} has seq {item.seq}")
        check = validate_item(item, ref)
        if not check.ok:
            return ItemCheck(check.result, f"item {index}: {check.reason}")
    return ItemCheck()


# ---------------------------------------------------------------- mission-level views


def takeoff_altitude(items: Sequence[MissionItem], ref: FrameReference) -> float | None:
    """Altitude (m above the hall origin) of the first NAV_TAKEOFF item, if any."""
    item = next((i for i in items if i.command == CMD_TAKEOFF), None)
    return None if item is None else item_target_world(item, ref).z_m


def slot_failsafe_action(items: Sequence[MissionItem]) -> int | None:
    """Failsafe action (param4) of the first DO_FORMATION_SLOT item, if any."""
    return next((int(i.param4) for i in items if i.command == CMD_SLOT), None)
