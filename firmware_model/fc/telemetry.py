"""What the FC reports and when: vehicle snapshots, telemetry builders and the scheduler.

Frames: the vehicle works in the WORLD frame (x east, y north, z up, heading CCW from
east); MAVLink's local messages are NED, so LOCAL_POSITION_NED x = world y, y = world x,
z = -world z, and ATTITUDE yaw = wrap(pi/2 - heading), yawspeed = -heading rate. Roll and
pitch are given in the aviation convention (right wing down, nose up positive) and pass
through unchanged. FC timestamps (time_boot_ms, time_usec) count from the FC's boot.

Every number that comes from the vehicle's models is clamped to its wire type here
(``_f32``: finite values beyond float32 become +-FLT_MAX; integer fields saturate), so no
state, however absurd, makes a message the encoder cannot pack.

The scheduler streams each message at its own interval in simulated time (default rates in
``DEFAULT_RATES_HZ``, changed by SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM; each stream
a ``firmware_model.schedule.Periodic``), plus one-shot requests (REQUEST_MESSAGE). A
message is sent at most once per ``due`` call, so the tick rate caps the achievable rate.
"""

from __future__ import annotations

import math
import re
import struct
from collections.abc import Iterable, Mapping
from typing import NamedTuple

from firmware_model import modes
from firmware_model.geodesy import GeodeticOrigin
from firmware_model.mavlink import Message, dialect, heading_world_to_yaw_ned, world_to_ned
from firmware_model.schedule import TOLERANCE_S, Periodic

Msg = Message

# ---------------------------------------------------------------- message ids

HEARTBEAT = dialect.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = dialect.MAVLINK_MSG_ID_SYS_STATUS
EXTENDED_SYS_STATE = dialect.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
ATTITUDE = dialect.MAVLINK_MSG_ID_ATTITUDE
LOCAL_POSITION_NED = dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED
HOME_POSITION = dialect.MAVLINK_MSG_ID_HOME_POSITION
FORMATION_STATUS = dialect.MAVLINK_MSG_ID_FORMATION_STATUS
MISSION_CURRENT = dialect.MAVLINK_MSG_ID_MISSION_CURRENT
AUTOPILOT_VERSION = dialect.MAVLINK_MSG_ID_AUTOPILOT_VERSION
PROTOCOL_VERSION = 300  # not in pymavlink 2.4.50's common.xml; encoded by ProtocolVersionMessage
CURRENT_MODE = dialect.MAVLINK_MSG_ID_CURRENT_MODE
GLOBAL_POSITION_INT = dialect.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ATTITUDE_QUATERNION = dialect.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
VFR_HUD = dialect.MAVLINK_MSG_ID_VFR_HUD
BATTERY_STATUS = dialect.MAVLINK_MSG_ID_BATTERY_STATUS
ALTITUDE = dialect.MAVLINK_MSG_ID_ALTITUDE
GPS_GLOBAL_ORIGIN = dialect.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN
AVAILABLE_MODES_MONITOR = dialect.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR

DEFAULT_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 2.0,
    EXTENDED_SYS_STATE: 1.0,
    ATTITUDE: 10.0,
    LOCAL_POSITION_NED: 10.0,
    HOME_POSITION: 0.5,
    FORMATION_STATUS: 10.0,
    MISSION_CURRENT: 1.0,
    CURRENT_MODE: 0.5,  # the spec's nominal rate; also sent at once on every change
    # PX4's MAVLINK_MODE_NORMAL defaults (mavlink_main.cpp configure_streams_to_default)
    GLOBAL_POSITION_INT: 5.0,
    ATTITUDE_QUATERNION: 10.0,
    VFR_HUD: 5.0,  # PX4: 4 Hz, not a whole number of the endpoint's 50 Hz ticks
    BATTERY_STATUS: 0.5,
    ALTITUDE: 1.0,
    GPS_GLOBAL_ORIGIN: 1.0,  # also sent on every change and on request
}

DATA_STREAMS: dict[int, tuple[int, ...]] = {
    dialect.MAV_DATA_STREAM_RAW_SENSORS: (),
    dialect.MAV_DATA_STREAM_EXTENDED_STATUS: (
        SYS_STATUS,
        EXTENDED_SYS_STATE,
        MISSION_CURRENT,
        CURRENT_MODE,
        BATTERY_STATUS,
    ),
    dialect.MAV_DATA_STREAM_RC_CHANNELS: (),
    dialect.MAV_DATA_STREAM_RAW_CONTROLLER: (),
    dialect.MAV_DATA_STREAM_POSITION: (LOCAL_POSITION_NED, GLOBAL_POSITION_INT),
    dialect.MAV_DATA_STREAM_EXTRA1: (ATTITUDE, ATTITUDE_QUATERNION),
    dialect.MAV_DATA_STREAM_EXTRA2: (FORMATION_STATUS, VFR_HUD, ALTITUDE),
    dialect.MAV_DATA_STREAM_EXTRA3: (HOME_POSITION, GPS_GLOBAL_ORIGIN),
}
"""Legacy REQUEST_DATA_STREAM groups; MAV_DATA_STREAM_ALL is their union."""

# ---------------------------------------------------------------- vehicle snapshots
# (immutable tuples: several times cheaper to make than frozen dataclasses, and the FC
# makes one or more for nearly every message it sends)


class VehicleState(NamedTuple):
    """Estimated state, world frame (x east, y north, z up)."""

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading_rad: float = 0.0
    """Yaw, counter-clockwise from east."""
    roll_rad: float = 0.0
    """Aviation convention: right wing down positive."""
    pitch_rad: float = 0.0
    """Aviation convention: nose up positive."""
    roll_rate_rps: float = 0.0
    pitch_rate_rps: float = 0.0
    heading_rate_rps: float = 0.0
    """Counter-clockwise positive."""
    landed: bool = True


class BatteryState(NamedTuple):
    """Battery readings."""

    voltage_v: float = math.nan
    current_a: float = math.nan
    remaining_pct: int = -1
    """0-100, -1 unknown."""


class SensorHealth(NamedTuple):
    """Health (and presence) of what the estimator uses."""

    imu: bool = True
    flow: bool = True
    vision: bool = True
    estimator_ok: bool = True
    """Position estimate usable (arming requires it)."""
    flow_present: bool = True
    vision_present: bool = True


class FormationStatusData(NamedTuple):
    """The formation controller's numbers (FORMATION_STATUS fields except time_boot_ms)."""

    path_error: float = math.nan
    heading_error: float = math.nan
    arc_error: float = math.nan
    usde_heading: float = math.nan
    usde_speed: float = math.nan
    speed_cmd: float = math.nan
    turn_rate_cmd: float = math.nan
    trigger_count: int = 0
    broadcasts_received: int = 0
    neighbour_est_error: float = math.nan
    estimator_health: int = 0
    formation_state: int = dialect.FORMATION_STATE_IDLE
    ellipse_age_ms: int = 0xFFFFFFFF
    ellipse_seq: int = 0


# ---------------------------------------------------------------- wire clamps

FLT_MAX = 3.4028234663852886e38
UINT32_MAX = 0xFFFFFFFF
INT32_MAX = 2**31 - 1


def _f32(value: float) -> float:
    """``value`` as a float32 field can hold it: NaN and inf pass, larger finite saturate."""
    if -FLT_MAX <= value <= FLT_MAX or value != value or math.isinf(value):
        return value
    return math.copysign(FLT_MAX, value)


def _f32s(values: tuple[float, ...]) -> tuple[float, ...]:
    """``_f32`` of each; the values themselves when all fit (the cheap common case: the
    max of the magnitudes is NaN or the largest one, so nothing too large slips by)."""
    if max(map(abs, values)) <= FLT_MAX:
        return values
    return tuple(_f32(v) for v in values)


def _clamp_int(value: float, lo: int, hi: int) -> int:
    """An integer field's value: rounded, saturated to [lo, hi]; NaN -> 0 (or the bound)."""
    if value != value:
        return max(lo, min(0, hi))
    if value <= lo:
        return lo
    return hi if value >= hi else round(value)


# ---------------------------------------------------------------- builders

_S = dialect
_IMU = _S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
_CONTROL = (
    _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)
_FLOW = _S.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
_VISION = _S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
_AHRS = _S.MAV_SYS_STATUS_AHRS
_BATTERY = _S.MAV_SYS_STATUS_SENSOR_BATTERY
_PREARM = _S.MAV_SYS_STATUS_PREARM_CHECK

CAPABILITIES = (
    _S.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | _S.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | _S.MAV_PROTOCOL_CAPABILITY_FTP
)
"""AUTOPILOT_VERSION capabilities: only what the FC really does (FTP: the one file
@PARAM/param.pck). Not PARAM_FLOAT: it is deprecated and replaced by PARAM_ENCODE_C_CAST,
so it would contradict BYTEWISE."""

UID_BASE = 0x464F524D_00000000  # "FORM" << 32; the low bits are the system id

_VERSION = re.compile(r"^(\d+)(?:\.(\d+))?(?:\.(\d+))?(?:\.?(a|b|rc|dev|post)\d*)?")
_VERSION_TYPES = {
    None: _S.FIRMWARE_VERSION_TYPE_OFFICIAL,
    "post": _S.FIRMWARE_VERSION_TYPE_OFFICIAL,
    "rc": _S.FIRMWARE_VERSION_TYPE_RC,
    "b": _S.FIRMWARE_VERSION_TYPE_BETA,
    "a": _S.FIRMWARE_VERSION_TYPE_ALPHA,
    "dev": _S.FIRMWARE_VERSION_TYPE_DEV,
}


class BuildInfo(NamedTuple):
    """What AUTOPILOT_VERSION says of the software: the package version (PEP 440 text) and
    the git commit it runs from ("" if unknown)."""

    version: str = "0.0.0.dev0"
    git_hash: str = ""

    def flight_sw_version(self) -> int:
        """``major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE`` (PX4's layout;
        a, b, rc, dev suffixes give ALPHA, BETA, RC, DEV; unparsable: 0.0.0 DEV)."""
        match = _VERSION.match(self.version)
        if match is None:
            return _S.FIRMWARE_VERSION_TYPE_DEV
        major, minor, patch = (min(int(g or 0), 255) for g in match.groups()[:3])
        return major << 24 | minor << 16 | patch << 8 | _VERSION_TYPES[match.group(4)]

    def custom_version(self) -> list[int]:
        """``flight_custom_version``: the first 8 characters of the git hash (ASCII, as PX4
        sends its hash), zeros when unknown."""
        text = self.git_hash[:8] if self.git_hash.isascii() else ""
        return list(text.encode("ascii").ljust(8, b"\x00"))


def heartbeat(state: modes.ModeState) -> Msg:
    return _S.MAVLink_heartbeat_message(
        _S.MAV_TYPE_QUADROTOR,
        _S.MAV_AUTOPILOT_GENERIC,
        modes.base_mode(state),
        modes.custom_mode(state),
        modes.system_status(state),
        3,
    )


def sys_status(
    health: SensorHealth,
    battery: BatteryState,
    armed: bool,
    prearm_ok: bool,
    drop_rate_cpct: int,
    errors: int,
) -> Msg:
    """SYS_STATUS. The pre-arm check bit (MAV_SYS_STATUS_PREARM_CHECK) is present and
    enabled always, healthy when ``prearm_ok``: armed, or an ARM would be accepted now."""
    present = _IMU | _CONTROL | _AHRS | _BATTERY | _PREARM
    present |= _FLOW if health.flow_present else 0
    present |= _VISION if health.vision_present else 0
    enabled = present & ~(0 if armed else _CONTROL)
    healthy = _CONTROL | _BATTERY
    healthy |= _IMU if health.imu else 0
    healthy |= _FLOW if health.flow else 0
    healthy |= _VISION if health.vision else 0
    healthy |= _AHRS if health.estimator_ok else 0
    healthy |= _PREARM if prearm_ok else 0
    voltage = battery.voltage_v
    current = battery.current_a
    return _S.MAVLink_sys_status_message(
        present,
        enabled,
        healthy & present,
        0,
        round(voltage * 1000) if math.isfinite(voltage) else 0xFFFF,
        round(current * 100) if math.isfinite(current) else -1,
        int(battery.remaining_pct),
        max(0, min(10000, int(drop_rate_cpct))),
        min(0xFFFF, int(errors)),
        0,
        0,
        0,
        0,
    )


def extended_sys_state(state: modes.ModeState) -> Msg:
    return _S.MAVLink_extended_sys_state_message(
        _S.MAV_VTOL_STATE_UNDEFINED, int(modes.landed_state(state))
    )


def attitude(vehicle: VehicleState, time_boot_ms: int) -> Msg:
    heading = vehicle.heading_rad
    return _S.MAVLink_attitude_message(
        time_boot_ms,
        *_f32s(
            (
                vehicle.roll_rad,
                vehicle.pitch_rad,
                heading_world_to_yaw_ned(heading) if math.isfinite(heading) else math.nan,
                vehicle.roll_rate_rps,
                vehicle.pitch_rate_rps,
                -vehicle.heading_rate_rps,
            )
        ),
    )


def local_position_ned(vehicle: VehicleState, time_boot_ms: int) -> Msg:
    north, east, down = world_to_ned(*vehicle.position_m)
    vn, ve, vd = world_to_ned(*vehicle.velocity_mps)
    return _S.MAVLink_local_position_ned_message(
        time_boot_ms, *_f32s((north, east, down, vn, ve, vd))
    )


def home_position(
    home_world: tuple[float, float, float], time_usec: int, origin: GeodeticOrigin
) -> Msg:
    """HOME_POSITION: local NED x/y/z, and lat/lon/alt projected from the hall's geodetic origin."""
    north, east, down = _f32s(world_to_ned(*home_world))
    lat, lon, alt = origin.to_geodetic_int(*home_world)
    return _S.MAVLink_home_position_message(
        lat, lon, alt, north, east, down, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, time_usec
    )


def gps_global_origin(origin: GeodeticOrigin, time_usec: int) -> Msg:
    """GPS_GLOBAL_ORIGIN: the hall origin (the local frame's (0, 0, 0))."""
    lat, lon, alt = origin.to_geodetic_int(0.0, 0.0, 0.0)
    return _S.MAVLink_gps_global_origin_message(lat, lon, alt, time_usec)


INT16_MAX = 2**15 - 1
UINT16_MAX = 0xFFFF


def _yaw_ned(vehicle: VehicleState) -> float:
    heading = vehicle.heading_rad
    return heading_world_to_yaw_ned(heading) if math.isfinite(heading) else math.nan


def global_position_int(
    vehicle: VehicleState,
    home_world: tuple[float, float, float],
    origin: GeodeticOrigin,
    time_boot_ms: int,
) -> Msg | None:
    """GLOBAL_POSITION_INT: the estimate projected from the hall's geodetic origin (degE7,
    mm AMSL), height above home (mm), NED velocity (cm/s), heading (cdeg, 0-35999;
    UINT16_MAX when unknown). None (not sent) while the position is not finite: there is
    no global position to report."""
    x, y, z = vehicle.position_m
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return None
    lat, lon, alt = origin.to_geodetic_int(x, y, z)
    vn, ve, vd = world_to_ned(*vehicle.velocity_mps)
    yaw = _yaw_ned(vehicle)
    hdg = round(math.degrees(yaw) * 100.0) % 36000 if math.isfinite(yaw) else UINT16_MAX
    return _S.MAVLink_global_position_int_message(
        time_boot_ms,
        lat,
        lon,
        alt,
        _clamp_int((z - home_world[2]) * 1000.0, -INT32_MAX - 1, INT32_MAX),
        _clamp_int(vn * 100.0, -INT16_MAX - 1, INT16_MAX),
        _clamp_int(ve * 100.0, -INT16_MAX - 1, INT16_MAX),
        _clamp_int(vd * 100.0, -INT16_MAX - 1, INT16_MAX),
        hdg,
    )


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    """[w, x, y, z] of the ZYX (yaw, pitch, roll) rotation body -> NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def attitude_quaternion(vehicle: VehicleState, time_boot_ms: int) -> Msg:
    """ATTITUDE_QUATERNION: ATTITUDE's angles as a quaternion (NaN when one is not finite),
    the same body rates, no representation offset ([0, 0, 0, 0]: not supported)."""
    angles = (vehicle.roll_rad, vehicle.pitch_rad, _yaw_ned(vehicle))
    finite = all(math.isfinite(a) for a in angles)
    q = euler_to_quaternion(*angles) if finite else [math.nan] * 4
    roll_rate, pitch_rate, yaw_rate = _f32s(
        (vehicle.roll_rate_rps, vehicle.pitch_rate_rps, -vehicle.heading_rate_rps)
    )
    q1, q2, q3, q4 = q
    return _S.MAVLink_attitude_quaternion_message(
        time_boot_ms, q1, q2, q3, q4, roll_rate, pitch_rate, yaw_rate, [0.0] * 4
    )


def vfr_hud(vehicle: VehicleState, origin: GeodeticOrigin) -> Msg:
    """VFR_HUD: ground speed as airspeed too (no airspeed sensor), heading in whole degrees
    (0-359, 0 when unknown), throttle 0 (not modelled), altitude AMSL, climb rate up."""
    vx, vy, vz = vehicle.velocity_mps
    speed = _f32(math.hypot(vx, vy))
    yaw = _yaw_ned(vehicle)
    heading = round(math.degrees(yaw)) % 360 if math.isfinite(yaw) else 0
    alt = _f32(origin.altitude_m + vehicle.position_m[2])
    return _S.MAVLink_vfr_hud_message(speed, speed, heading, 0, alt, _f32(vz))


BATTERY_LOW_PCT = 15
"""PX4's BAT_LOW_THR (15 %): charge_state LOW below it."""
BATTERY_CRITICAL_PCT = 7
"""PX4's BAT_CRIT_THR (7 %): charge_state CRITICAL below it."""


def battery_status(battery: BatteryState, consumed_mah: float) -> Msg:
    """BATTERY_STATUS of the one pack: its voltage in cell 0 (the others UINT16_MAX), current
    (cA), charge drawn since boot (mAh, integrated by :class:`BatteryMonitor`), remaining %,
    charge state from PX4's default thresholds; unknown readings as the spec's "unknown"."""
    voltage, current, remaining = battery.voltage_v, battery.current_a, battery.remaining_pct
    cells = [UINT16_MAX] * 10
    if math.isfinite(voltage):
        cells[0] = _clamp_int(voltage * 1000.0, 0, UINT16_MAX - 1)
    if not 0 <= remaining <= 100:
        state, remaining = _S.MAV_BATTERY_CHARGE_STATE_UNDEFINED, -1
    elif remaining < BATTERY_CRITICAL_PCT:
        state = _S.MAV_BATTERY_CHARGE_STATE_CRITICAL
    elif remaining < BATTERY_LOW_PCT:
        state = _S.MAV_BATTERY_CHARGE_STATE_LOW
    else:
        state = _S.MAV_BATTERY_CHARGE_STATE_OK
    return _S.MAVLink_battery_status_message(
        0,
        _S.MAV_BATTERY_FUNCTION_ALL,
        _S.MAV_BATTERY_TYPE_LIPO,
        INT16_MAX,
        cells,
        _clamp_int(current * 100.0, -1, INT16_MAX) if math.isfinite(current) else -1,
        _clamp_int(consumed_mah, -1, INT32_MAX) if math.isfinite(consumed_mah) else -1,
        -1,
        int(remaining),
        0,
        state,
        [0, 0, 0, 0],
        0,
        0,
    )


class BatteryMonitor:
    """Charge drawn since boot: the battery's current integrated over the FC's reads of it
    (trapezoidal rule between reads; the model reports current, not charge)."""

    def __init__(self) -> None:
        self.consumed_mah = 0.0
        self._last: tuple[float, float] | None = None

    def sample(self, now_s: float, battery: BatteryState) -> BatteryState:
        """Take one reading (returned unchanged); non-finite currents are skipped."""
        current = battery.current_a
        if not math.isfinite(current):
            return battery
        if self._last is not None and now_s > self._last[0]:
            last_s, last_a = self._last
            self.consumed_mah += (last_a + current) / 2.0 * (now_s - last_s) / 3.6
        if self._last is None or now_s > self._last[0]:
            self._last = (now_s, current)
        return battery


def altitude(
    vehicle: VehicleState,
    home_world: tuple[float, float, float],
    origin: GeodeticOrigin,
    time_usec: int,
) -> Msg:
    """ALTITUDE: monotonic = local = height above the hall origin, AMSL, relative to home;
    terrain and bottom clearance = the height too (the hall floor is flat, at the origin)."""
    z = vehicle.position_m[2]
    up, amsl, relative = _f32s((z, origin.altitude_m + z, z - home_world[2]))
    return _S.MAVLink_altitude_message(time_usec, up, amsl, up, relative, up, up)


def formation_status(data: FormationStatusData, time_boot_ms: int) -> Msg:
    path, heading, arc, usde_heading, usde_speed, speed, turn_rate = _f32s(
        (  # (NaN and inf pack as they are)
            data.path_error,
            data.heading_error,
            data.arc_error,
            data.usde_heading,
            data.usde_speed,
            data.speed_cmd,
            data.turn_rate_cmd,
        )
    )
    return _S.MAVLink_formation_status_message(
        time_boot_ms,
        path,
        heading,
        arc,
        usde_heading,
        usde_speed,
        speed,
        turn_rate,
        min(data.trigger_count, UINT32_MAX),  # (counters: the rest are enums and uint32s)
        min(data.broadcasts_received, UINT32_MAX),
        _f32(data.neighbour_est_error),
        data.estimator_health,
        data.formation_state,
        data.ellipse_age_ms,
        data.ellipse_seq,
    )


def autopilot_version(sysid: int, build: BuildInfo) -> Msg:
    """AUTOPILOT_VERSION: capabilities, the software version and commit, no middleware, OS,
    board, vendor or product ids (0: there is no such hardware), a uid (and uid2) unique per
    system id."""
    uid2 = list(b"FORMATION-FC" + bytes([sysid, 0, 0, 0, 0, 0]))
    return _S.MAVLink_autopilot_version_message(
        CAPABILITIES,
        build.flight_sw_version(),
        0,
        0,
        0,
        build.custom_version(),
        [0] * 8,
        [0] * 8,
        0,
        0,
        UID_BASE | sysid,
        uid2,
    )


class ProtocolVersionMessage(_S.MAVLink_message):
    """PROTOCOL_VERSION (id 300), missing from pymavlink 2.4.50's common.xml.

    Wire layout and CRC extra (217) as in the MAVLink C headers. Receivers that use the
    2.4.50 dialect see it as an unknown message, which is harmless.
    """

    id = PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version: int = 200, min_version: int = 100, max_version: int = 200) -> None:
        _S.MAVLink_message.__init__(self, PROTOCOL_VERSION, "PROTOCOL_VERSION")
        self._fieldnames = self.fieldnames
        self.version = version
        self.min_version = min_version
        self.max_version = max_version
        self.spec_version_hash = bytes(8)
        self.library_version_hash = bytes(8)

    def pack(self, mav: _S.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(
            self.version,
            self.min_version,
            self.max_version,
            self.spec_version_hash,
            self.library_version_hash,
        )
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


# ---------------------------------------------------------------- scheduler


class TelemetryScheduler:
    """Per-message intervals in simulated time, plus one-shot requests.

    Each streamed message is a ``firmware_model.schedule.Periodic`` on its own grid (a late
    tick keeps it): the first one ``phase`` (a fraction of 0.1 s, or of the interval when
    shorter) after the stream starts, so FCs that boot together do not send in lockstep; a
    new interval (SET_MESSAGE_INTERVAL) restarts the stream at once.
    """

    def __init__(self, available: Iterable[int], defaults_hz: Mapping[int, float]) -> None:
        self._available = frozenset(available)
        self._defaults = {m: float(hz) for m, hz in defaults_hz.items() if m in self._available}
        self._override: dict[int, float] = {}  # msg id -> interval s (inf = disabled)
        self._streams: dict[int, Periodic] = {}
        self._restart: dict[int, float] = {}  # msg id -> when its stream (re)started at once
        self._once: list[int] = []
        self._order = sorted(self._available)
        self.phase = 0.0  # start offset of this FC's streams, as a fraction of 0.1 s
        self._earliest = -math.inf  # no stream is due before this (cache; -inf = recompute)
        self._intervals: list[tuple[int, float]] | None = None  # (id, interval_s) (cache)

    def reset(self) -> None:
        """Back to the default rates (reboot)."""
        self._override.clear()
        self._streams.clear()
        self._restart.clear()
        self._once.clear()
        self._earliest = -math.inf
        self._intervals = None

    def available(self, msg_id: int) -> bool:
        return msg_id in self._available

    def set_default_rate(self, msg_id: int, rate_hz: float) -> None:
        """Change a default rate (FC parameters SR_*); 0 = off by default."""
        self._defaults[msg_id] = max(0.0, float(rate_hz))
        self._streams.pop(msg_id, None)
        self._restart.pop(msg_id, None)
        self._earliest = -math.inf
        self._intervals = None

    def interval_s(self, msg_id: int) -> float:
        """Current interval (inf when not streamed)."""
        if msg_id in self._override:
            return self._override[msg_id]
        rate = self._defaults.get(msg_id, 0.0)
        return 1.0 / rate if rate > 0 else math.inf

    def set_message_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        """SET_MESSAGE_INTERVAL semantics: -1 disable, 0 default, > 0 interval. False if
        the message is not available or the interval is invalid."""
        if msg_id not in self._available or not math.isfinite(interval_us):
            return False
        if interval_us == -1:
            self._override[msg_id] = math.inf
        elif interval_us == 0:
            self._override.pop(msg_id, None)
        elif interval_us > 0:
            self._override[msg_id] = interval_us * 1e-6
        else:
            return False
        self._streams.pop(msg_id, None)
        self._restart[msg_id] = now_s  # (the new stream starts at once)
        self._earliest = -math.inf
        self._intervals = None
        return True

    def message_interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: 0 not available, -1 not streamed, else interval."""
        if msg_id not in self._available:
            return 0
        interval = self.interval_s(msg_id)
        return -1 if math.isinf(interval) else _clamp_int(interval * 1e6, 1, INT32_MAX)

    def request_once(self, msg_id: int) -> bool:
        """REQUEST_MESSAGE: send ``msg_id`` once at the next ``due``."""
        if msg_id not in self._available:
            return False
        self._once.append(msg_id)
        return True

    def request_data_stream(
        self, stream_id: int, rate_hz: float, start: bool, now_s: float
    ) -> bool:
        """Legacy REQUEST_DATA_STREAM: start (rate > 0: that rate, 0: default) or stop a group."""
        if stream_id == dialect.MAV_DATA_STREAM_ALL:
            ids = tuple(m for group in DATA_STREAMS.values() for m in group)
        elif stream_id in DATA_STREAMS:
            ids = DATA_STREAMS[stream_id]
        else:
            return False
        for msg_id in ids:
            if not start:
                interval_us = -1.0
            elif rate_hz > 0:
                interval_us = 1e6 / rate_hz
            else:
                interval_us = 0.0
            self.set_message_interval(msg_id, interval_us, now_s)
        return True

    def due(self, now_s: float) -> list[int]:
        """Ids to send now: pending one-shots first, then streams whose time has come."""
        if not self._once and now_s + TOLERANCE_S < self._earliest:
            return []
        out = list(dict.fromkeys(self._once))
        self._once.clear()
        if self._intervals is None:
            self._intervals = [(msg_id, self.interval_s(msg_id)) for msg_id in self._order]
        streams = self._streams
        earliest = math.inf  # (every stream is one of the intervals' ids)
        for msg_id, interval in self._intervals:
            if math.isinf(interval):
                streams.pop(msg_id, None)
                self._restart.pop(msg_id, None)
                continue
            stream = streams.get(msg_id)
            if stream is None:
                start = self._restart.pop(msg_id, None)
                if start is None:
                    start = now_s + self.phase * min(interval, 0.1)
                stream = streams[msg_id] = Periodic(period_s=interval, start_s=start)
            if stream.due(now_s) and msg_id not in out:
                out.append(msg_id)
            if stream.next_s < earliest:
                earliest = stream.next_s
        self._earliest = earliest
        return out
