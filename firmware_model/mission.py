"""Formation mission items: the model, their MAVLink encoding and validation.

Shared by the FC (mission store, executor) and the GCS (planner, files). Items travel as
MISSION_ITEM_INT; four commands are supported:

================================  =========================  ======================================
command                           frame                      parameters
================================  =========================  ======================================
MAV_CMD_NAV_TAKEOFF (22)          LOCAL_NED or LOCAL_ENU     z = altitude, m above the hall origin,
                                                             positive up (x, y ignored)
MAV_CMD_NAV_FORMATION_ORBIT       LOCAL_NED or LOCAL_ENU     p1 semi-major a, p2 semi-minor b in
(42800)                                                      [0.1, 10000] m, p3 rotation rad (CCW
                                                             from east), p4 speed m/s (0/NaN =
                                                             FORM_U0), x/y centre (m * 1e4, within
                                                             10 km), z altitude m up
MAV_CMD_DO_FORMATION_SLOT         MISSION                    p1 lane m, p2 arc slot m, p3 direction
(42801)                                                      -1/+1, p4 failsafe action 0/1/2
MAV_CMD_NAV_LAND (21)             LOCAL_NED or LOCAL_ENU     lands where the vehicle is (x, y, z
                                                             ignored)
================================  =========================  ======================================

In MAV_FRAME_LOCAL_NED, x = north (world y) and y = east (world x); in MAV_FRAME_LOCAL_ENU,
x = east and y = north. In both, z is the altitude positive up (the dialect's convention for
these commands, not the NED down axis).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

from firmware_model.geometry import MAX_CENTRE_M, MAX_SEMI_AXIS_M, MIN_SEMI_AXIS_M
from firmware_model.mavlink import MISSION_LOCAL_SCALE, dialect
from firmware_model.params import CONTROL_PARAM_BY_NAME

CMD_TAKEOFF = dialect.MAV_CMD_NAV_TAKEOFF
CMD_LAND = dialect.MAV_CMD_NAV_LAND
CMD_ORBIT = dialect.MAV_CMD_NAV_FORMATION_ORBIT
CMD_SLOT = dialect.MAV_CMD_DO_FORMATION_SLOT
SUPPORTED_COMMANDS = frozenset({CMD_TAKEOFF, CMD_LAND, CMD_ORBIT, CMD_SLOT})

FRAME_MISSION = dialect.MAV_FRAME_MISSION
FRAME_LOCAL_NED = dialect.MAV_FRAME_LOCAL_NED
FRAME_LOCAL_ENU = dialect.MAV_FRAME_LOCAL_ENU
LOCAL_FRAMES = frozenset({FRAME_LOCAL_NED, FRAME_LOCAL_ENU})

MAX_ALTITUDE_M = 500.0

ACCEPTED = dialect.MAV_MISSION_ACCEPTED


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
    def from_message(cls, msg: dialect.MAVLink_message) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float local x/y in metres)."""
        x, y = msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            scale = MISSION_LOCAL_SCALE if msg.frame in LOCAL_FRAMES else 1.0
            x, y = _to_int32(x * scale), _to_int32(y * scale)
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
        fields = {}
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
                fields[name] = math.nan if value is None else float(value)  # type: ignore[arg-type]
        return cls(**fields)

    def with_seq(self, seq: int) -> MissionItem:
        """A copy renumbered to ``seq``."""
        return MissionItem(**{**asdict(self), "seq": seq})

    # ---- decoded views

    def world_xy(self) -> tuple[float, float]:
        """x, y as world (x east, y north) metres, for LOCAL_NED or LOCAL_ENU items."""
        a, b = self.x / MISSION_LOCAL_SCALE, self.y / MISSION_LOCAL_SCALE
        return (b, a) if self.frame == FRAME_LOCAL_NED else (a, b)

    @property
    def altitude_m(self) -> float:
        """z: altitude above the hall origin, m, positive up (NAV items)."""
        return self.z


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


# ---------------------------------------------------------------- constructors


def takeoff_item(seq: int, altitude_m: float, frame: int = FRAME_LOCAL_NED) -> MissionItem:
    """MAV_CMD_NAV_TAKEOFF to ``altitude_m`` (m above the hall origin)."""
    return MissionItem(seq, CMD_TAKEOFF, frame, z=float(altitude_m))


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
        float(altitude_m),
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
    """MAV_CMD_NAV_LAND at the current position."""
    return MissionItem(seq, CMD_LAND, frame)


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


def _check_altitude(item: MissionItem) -> ItemCheck:
    if not (math.isfinite(item.z) and 0.0 < item.z <= MAX_ALTITUDE_M):
        return _bad(
            dialect.MAV_MISSION_INVALID_PARAM7,
            f"altitude z={item.z} m must be in (0, {MAX_ALTITUDE_M:g}] (positive up)",
        )
    return ItemCheck()


def _check_orbit(item: MissionItem) -> ItemCheck:
    for code, name, value in (
        (dialect.MAV_MISSION_INVALID_PARAM1, "semi-major", item.param1),
        (dialect.MAV_MISSION_INVALID_PARAM2, "semi-minor", item.param2),
    ):
        if not (math.isfinite(value) and MIN_SEMI_AXIS_M <= value <= MAX_SEMI_AXIS_M):
            return _bad(
                code,
                f"{name} axis {value} m must be in [{MIN_SEMI_AXIS_M:g}, {MAX_SEMI_AXIS_M:g}]",
            )
    if not math.isfinite(item.param3):
        return _bad(dialect.MAV_MISSION_INVALID_PARAM3, "rotation must be finite")
    for code, name, raw in (
        (dialect.MAV_MISSION_INVALID_PARAM5_X, "x", item.x),
        (dialect.MAV_MISSION_INVALID_PARAM6_Y, "y", item.y),
    ):
        if abs(raw) > MAX_CENTRE_M * MISSION_LOCAL_SCALE:
            return _bad(
                code, f"centre {name} {raw / MISSION_LOCAL_SCALE:g} m beyond {MAX_CENTRE_M:g} m"
            )
    speed = item.param4
    if not (math.isnan(speed) or speed == 0.0):
        try:
            CONTROL_PARAM_BY_NAME["FORM_U0"].validate(speed)
        except ValueError as exc:
            return _bad(dialect.MAV_MISSION_INVALID_PARAM4, f"speed: {exc}")
    return _check_altitude(item)


def _check_slot(item: MissionItem) -> ItemCheck:
    for code, param, value in (
        (dialect.MAV_MISSION_INVALID_PARAM1, "FORM_LANE", item.param1),
        (dialect.MAV_MISSION_INVALID_PARAM2, "FORM_SLOT", item.param2),
    ):
        try:
            CONTROL_PARAM_BY_NAME[param].validate(value)
        except ValueError as exc:
            return _bad(code, str(exc))
    if item.param3 not in (-1.0, 1.0):
        return _bad(dialect.MAV_MISSION_INVALID_PARAM3, f"direction {item.param3} must be -1 or +1")
    if item.param4 not in (0.0, 1.0, 2.0):
        return _bad(
            dialect.MAV_MISSION_INVALID_PARAM4,
            f"failsafe action {item.param4} must be 0 (continue), 1 (hold) or 2 (land)",
        )
    return ItemCheck()


def validate_item(item: MissionItem) -> ItemCheck:
    """Check one item's mission type, command, frame and parameters."""
    if item.mission_type != dialect.MAV_MISSION_TYPE_MISSION:
        return _bad(dialect.MAV_MISSION_UNSUPPORTED, f"mission type {item.mission_type}")
    if item.command not in SUPPORTED_COMMANDS:
        return _bad(dialect.MAV_MISSION_UNSUPPORTED, f"command {item.command} not supported")
    wanted = {FRAME_MISSION} if item.command == CMD_SLOT else LOCAL_FRAMES
    if item.frame not in wanted:
        return _bad(
            dialect.MAV_MISSION_UNSUPPORTED_FRAME,
            f"frame {item.frame} not supported for command {item.command} "
            f"(use {', '.join(str(f) for f in sorted(wanted))})",
        )
    if item.command == CMD_TAKEOFF:
        return _check_altitude(item)
    if item.command == CMD_ORBIT:
        return _check_orbit(item)
    if item.command == CMD_SLOT:
        return _check_slot(item)
    return ItemCheck()


def validate_mission(items: Sequence[MissionItem], capacity: int) -> ItemCheck:
    """Check a whole mission: size, contiguous sequence numbers and every item."""
    if len(items) > capacity:
        return _bad(dialect.MAV_MISSION_NO_SPACE, f"{len(items)} items > capacity {capacity}")
    for index, item in enumerate(items):
        if item.seq != index:
            return _bad(dialect.MAV_MISSION_INVALID_SEQUENCE, f"item {index} has seq {item.seq}")
        check = validate_item(item)
        if not check.ok:
            return ItemCheck(check.result, f"item {index}: {check.reason}")
    return ItemCheck()


# ---------------------------------------------------------------- mission-level views


def takeoff_altitude(items: Sequence[MissionItem]) -> float | None:
    """Altitude of the first NAV_TAKEOFF item, if any."""
    return next((i.z for i in items if i.command == CMD_TAKEOFF), None)


def slot_failsafe_action(items: Sequence[MissionItem]) -> int | None:
    """Failsafe action (param4) of the first DO_FORMATION_SLOT item, if any."""
    return next((int(i.param4) for i in items if i.command == CMD_SLOT), None)
