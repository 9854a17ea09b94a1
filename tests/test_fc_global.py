"""The FC's global-frame telemetry (GLOBAL_POSITION_INT, ATTITUDE_QUATERNION, VFR_HUD,
BATTERY_STATUS, ALTITUDE, GPS_GLOBAL_ORIGIN): every field and unit, each message's rate
control, and moving the geodetic origin (SET_GPS_GLOBAL_ORIGIN, MAV_CMD_DO_SET_GLOBAL_ORIGIN)."""

from __future__ import annotations

import math

import pytest

from firmware_model.fc import telemetry as tm
from firmware_model.fc.telemetry import BatteryMonitor, BatteryState, VehicleState
from firmware_model.geodesy import EARTH_RADIUS_M, GeodeticOrigin
from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram
from formation_sitl.testing.endpoint import FcStack, of_type, status_texts

D = dialect

ORIGIN = GeodeticOrigin()
NEW_MESSAGES = {
    tm.GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    tm.ATTITUDE_QUATERNION: "ATTITUDE_QUATERNION",
    tm.VFR_HUD: "VFR_HUD",
    tm.BATTERY_STATUS: "BATTERY_STATUS",
    tm.ALTITUDE: "ALTITUDE",
    tm.GPS_GLOBAL_ORIGIN: "GPS_GLOBAL_ORIGIN",
}


def _request(gcs, msg_id: int) -> list:
    return gcs.command(D.MAV_CMD_REQUEST_MESSAGE, msg_id)


def _one(gcs, msg_id: int):
    out = _request(gcs, msg_id)
    (ack,) = of_type(out, "COMMAND_ACK")
    assert ack.result == D.MAV_RESULT_ACCEPTED
    (msg,) = of_type(out, NEW_MESSAGES[msg_id])
    return msg


def test_global_position_int_fields_and_units(fc: FcStack) -> None:
    """Fake vehicle: world (3, 4, z) m, velocity (0.5 east, -0.25 north) m/s, heading east."""
    endpoint, vehicle, gcs = fc
    vehicle.z = 1.25
    msg = _one(gcs, tm.GLOBAL_POSITION_INT)
    lat, lon, alt = ORIGIN.to_geodetic_int(3.0, 4.0, 1.25)
    assert (msg.lat, msg.lon, msg.alt) == (lat, lon, alt)
    # 4 m north, 3 m east of the origin: small-distance check of the projection (2 cm)
    dlat_m = (msg.lat / 1e7 - ORIGIN.latitude_deg) * math.pi / 180 * EARTH_RADIUS_M
    dlon_m = (
        (msg.lon / 1e7 - ORIGIN.longitude_deg)
        * math.pi
        / 180
        * EARTH_RADIUS_M
        * math.cos(math.radians(ORIGIN.latitude_deg))
    )
    assert dlat_m == pytest.approx(4.0, abs=0.02) and dlon_m == pytest.approx(3.0, abs=0.02)
    assert msg.alt == 489_250  # mm AMSL: 488 m + 1.25 m
    assert endpoint.home_m[2] == 0.0 and msg.relative_alt == 1250  # mm above home
    assert (msg.vx, msg.vy, msg.vz) == (-25, 50, 0)  # cm/s NED
    assert msg.hdg == 9000  # cdeg: east
    assert msg.time_boot_ms == round((gcs.now - endpoint.boot_s) * 1000)


def test_global_position_int_heading_unknown_and_wraps() -> None:
    home = (0.0, 0.0, 0.0)
    unknown = tm.global_position_int(VehicleState(heading_rad=math.nan), home, ORIGIN, 0)
    assert unknown.hdg == 0xFFFF
    west_of_north = tm.global_position_int(
        VehicleState(heading_rad=math.pi / 2 + 0.001), home, ORIGIN, 0
    )
    assert west_of_north.hdg == 35994  # yaw -0.057 deg wraps to 359.94 deg
    just_below = tm.global_position_int(
        VehicleState(heading_rad=math.pi / 2 + 1e-6), home, ORIGIN, 0
    )
    assert just_below.hdg == 0  # 35999.99 rounds to 36000: wrapped, never 36000
    fast = tm.global_position_int(VehicleState(velocity_mps=(1e9, 0.0, 0.0)), home, ORIGIN, 0)
    assert fast.vy == 2**15 - 1  # saturated to int16


def test_attitude_quaternion_matches_attitude(fc: FcStack) -> None:
    _, _, gcs = fc
    msg = _one(gcs, tm.ATTITUDE_QUATERNION)
    s = math.sqrt(0.5)  # yaw +90 deg (east): rotation about z by pi/2
    assert [msg.q1, msg.q2, msg.q3, msg.q4] == pytest.approx([s, 0.0, 0.0, s], abs=1e-7)
    assert (msg.rollspeed, msg.pitchspeed) == (0.0, 0.0)
    assert msg.yawspeed == pytest.approx(-0.1)  # NED: clockwise positive
    assert list(msg.repr_offset_q) == [0.0, 0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("roll", "pitch", "yaw"),
    [(0.3, 0.0, 0.0), (0.0, -0.2, 0.0), (0.1, 0.2, 2.5), (-0.4, 0.3, -1.0)],
)
def test_quaternion_is_the_zyx_rotation(roll: float, pitch: float, yaw: float) -> None:
    w, x, y, z = tm.euler_to_quaternion(roll, pitch, yaw)
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
    # back to Euler angles (the standard ZYX inversion)
    assert math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)) == pytest.approx(roll)
    assert math.asin(2 * (w * y - z * x)) == pytest.approx(pitch)
    assert math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(yaw)


def test_attitude_quaternion_unknown_heading_is_nan() -> None:
    msg = tm.attitude_quaternion(VehicleState(heading_rad=math.nan), 0)
    assert all(math.isnan(q) for q in (msg.q1, msg.q2, msg.q3, msg.q4))


def test_vfr_hud_fields(fc: FcStack) -> None:
    _, vehicle, gcs = fc
    vehicle.z = 2.0
    msg = _one(gcs, tm.VFR_HUD)
    speed = math.hypot(0.5, 0.25)
    assert msg.groundspeed == pytest.approx(speed) and msg.airspeed == pytest.approx(speed)
    assert msg.heading == 90 and msg.throttle == 0
    assert msg.alt == pytest.approx(490.0) and msg.climb == 0.0
    climbing = tm.vfr_hud(VehicleState(velocity_mps=(0.0, 0.0, 0.3), heading_rad=math.nan), ORIGIN)
    assert climbing.climb == pytest.approx(0.3) and climbing.heading == 0


def test_battery_status_fields(fc: FcStack) -> None:
    """Fake battery: 15.2 V, 4.5 A, 77 %."""
    endpoint, _, gcs = fc
    msg = _one(gcs, tm.BATTERY_STATUS)
    assert (msg.id, msg.battery_function, msg.type) == (
        0,
        D.MAV_BATTERY_FUNCTION_ALL,
        D.MAV_BATTERY_TYPE_LIPO,
    )
    assert msg.temperature == 2**15 - 1  # unknown
    assert list(msg.voltages) == [15200] + [0xFFFF] * 9
    assert msg.current_battery == 450  # cA
    assert msg.energy_consumed == -1 and msg.time_remaining == 0
    assert msg.battery_remaining == 77
    assert msg.charge_state == D.MAV_BATTERY_CHARGE_STATE_OK
    # charge drawn since boot: 4.5 A over the FC's battery reads (SYS_STATUS at 2 Hz)
    elapsed_s = gcs.now - endpoint.boot_s
    assert msg.current_consumed == round(endpoint.battery_monitor.consumed_mah)
    assert endpoint.battery_monitor.consumed_mah == pytest.approx(4.5 * elapsed_s / 3.6, abs=0.7)
    gcs.run(gcs.now + 7.2)
    later = _one(gcs, tm.BATTERY_STATUS)
    assert later.current_consumed - msg.current_consumed == pytest.approx(4.5 * 7.2 / 3.6, abs=1)


@pytest.mark.parametrize(
    ("remaining", "state"),
    [
        (15, D.MAV_BATTERY_CHARGE_STATE_OK),
        (14, D.MAV_BATTERY_CHARGE_STATE_LOW),
        (7, D.MAV_BATTERY_CHARGE_STATE_LOW),
        (6, D.MAV_BATTERY_CHARGE_STATE_CRITICAL),
        (-1, D.MAV_BATTERY_CHARGE_STATE_UNDEFINED),
    ],
)
def test_battery_charge_state_thresholds(remaining: int, state: int) -> None:
    msg = tm.battery_status(BatteryState(15.0, 1.0, remaining), 0.0)
    assert msg.charge_state == state and msg.battery_remaining == remaining


def test_battery_unknown_readings() -> None:
    msg = tm.battery_status(BatteryState(), math.nan)
    assert list(msg.voltages) == [0xFFFF] * 10
    assert (msg.current_battery, msg.current_consumed, msg.battery_remaining) == (-1, -1, -1)


def test_battery_monitor_integrates_current() -> None:
    monitor = BatteryMonitor()
    for t, amps in ((0.0, 2.0), (1.0, 4.0), (1.0, 100.0), (3.0, 4.0), (4.0, math.nan)):
        monitor.sample(t, BatteryState(15.0, amps, 50))
    # trapezoids: 0-1 s 3 A, 1-3 s 4 A (a second read at the same time is not a new sample)
    assert monitor.consumed_mah == pytest.approx((3.0 * 1.0 + 4.0 * 2.0) / 3.6)


def test_altitude_fields(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    vehicle.z = 1.5
    msg = _one(gcs, tm.ALTITUDE)
    assert msg.altitude_monotonic == msg.altitude_local == pytest.approx(1.5)
    assert msg.altitude_amsl == pytest.approx(489.5)
    assert msg.altitude_relative == pytest.approx(1.5 - endpoint.home_m[2])
    assert msg.altitude_terrain == msg.bottom_clearance == pytest.approx(1.5)
    assert msg.time_usec == round((gcs.now - endpoint.boot_s) * 1e6)


def test_gps_global_origin_default(fc: FcStack) -> None:
    _, _, gcs = fc
    msg = _one(gcs, tm.GPS_GLOBAL_ORIGIN)
    assert (msg.latitude, msg.longitude, msg.altitude) == (473977420, 85455940, 488000)


@pytest.mark.parametrize("msg_id", list(NEW_MESSAGES))
def test_each_message_rate_is_controlled(fc: FcStack, msg_id: int) -> None:
    endpoint, _, gcs = fc
    name = NEW_MESSAGES[msg_id]

    def count(seconds: float) -> int:
        return len(of_type(gcs.run(gcs.now + seconds), name))

    default_hz = tm.DEFAULT_RATES_HZ[msg_id]
    assert count(10.0) == pytest.approx(10 * default_hz, abs=1)
    (ack,) = of_type(gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 500_000), "COMMAND_ACK")
    assert ack.result == D.MAV_RESULT_ACCEPTED
    assert endpoint.message_interval_us(msg_id) == 500_000
    assert count(10.0) == pytest.approx(20, abs=1)
    gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)
    assert count(5.0) == 0
    assert len(of_type(_request(gcs, msg_id), name)) == 1  # REQUEST_MESSAGE still answers
    gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 0)  # back to the default
    assert count(10.0) == pytest.approx(10 * default_hz, abs=1)


@pytest.mark.parametrize(
    ("stream", "msg_id"),
    [
        (D.MAV_DATA_STREAM_POSITION, tm.GLOBAL_POSITION_INT),
        (D.MAV_DATA_STREAM_EXTRA1, tm.ATTITUDE_QUATERNION),
        (D.MAV_DATA_STREAM_EXTRA2, tm.VFR_HUD),
        (D.MAV_DATA_STREAM_EXTRA2, tm.ALTITUDE),
        (D.MAV_DATA_STREAM_EXTENDED_STATUS, tm.BATTERY_STATUS),
        (D.MAV_DATA_STREAM_EXTRA3, tm.GPS_GLOBAL_ORIGIN),
    ],
)
def test_request_data_stream_groups(fc: FcStack, stream: int, msg_id: int) -> None:
    _, _, gcs = fc
    name = NEW_MESSAGES[msg_id]
    gcs.send(D.MAVLink_request_data_stream_message(1, 1, stream, 0, 0))  # stop
    assert not of_type(gcs.run(gcs.now + 3.0), name)
    gcs.send(D.MAVLink_request_data_stream_message(1, 1, stream, 2, 1))  # 2 Hz
    assert len(of_type(gcs.run(gcs.now + 5.0), name)) == pytest.approx(10, abs=1)


# ---------------------------------------------------------------- moving the origin


def _set_origin_message(lat_e7: int, lon_e7: int, alt_mm: int, target: int = 1):
    return D.MAVLink_set_gps_global_origin_message(target, lat_e7, lon_e7, alt_mm, 0)


def _origin_after(gcs) -> list:
    return of_type(gcs.run(gcs.now + 0.05), "GPS_GLOBAL_ORIGIN")


def test_set_gps_global_origin_disarmed_moves_origin_and_home(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    before = _one(gcs, tm.GLOBAL_POSITION_INT)
    gcs.send(_set_origin_message(-335_000_000, 1_512_000_000, -12_000))
    assert endpoint.geodetic_origin == GeodeticOrigin(-33.5, 151.2, -12.0)
    (origin,) = _origin_after(gcs)
    assert (origin.latitude, origin.longitude, origin.altitude) == (
        -335_000_000,
        1_512_000_000,
        -12_000,
    )
    after = _one(gcs, tm.GLOBAL_POSITION_INT)
    assert after.lat != before.lat and after.alt == -12_000 + round(endpoint.vehicle.z * 1000)
    home = of_type(
        gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_HOME_POSITION), "HOME_POSITION"
    )
    assert home[0].latitude == GeodeticOrigin(-33.5, 151.2, -12.0).to_geodetic_int(3, 4, 0)[0]


def test_set_gps_global_origin_refused_armed_or_invalid_or_not_addressed(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    out = gcs.send(_set_origin_message(910_000_000, 0, 0))  # latitude 91 deg
    assert endpoint.geodetic_origin == ORIGIN
    assert any("Origin not set" in t and "latitude" in t for t in status_texts(out))
    assert len(_origin_after(gcs)) == 1  # sent whether changed or not
    others = endpoint.stats.other_target
    gcs.send(_set_origin_message(480_000_000, 110_000_000, 0, target=7))  # another system's
    assert endpoint.stats.other_target == others + 1
    gcs.send(_set_origin_message(480_000_000, 110_000_000, 0, target=0))  # broadcast (PX4: no)
    assert endpoint.geodetic_origin == ORIGIN and not _origin_after(gcs)
    assert endpoint.stats.dropped["SET_GPS_GLOBAL_ORIGIN: not for this system"] == 1
    (ack,) = of_type(gcs.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1), "COMMAND_ACK")
    assert ack.result == D.MAV_RESULT_ACCEPTED
    out = gcs.send(_set_origin_message(480_000_000, 110_000_000, 0))
    assert endpoint.geodetic_origin == ORIGIN
    assert any("armed" in t for t in status_texts(out))
    (origin,) = _origin_after(gcs)
    assert origin.latitude == 473977420


def _command_int(frame: int, x: int, y: int, z: float):
    return D.MAVLink_command_int_message(
        1, 1, frame, D.MAV_CMD_DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0, x, y, z
    )


def test_do_set_global_origin_command(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    # COMMAND_LONG: degrees (the spec's assumed frame GLOBAL)
    out = gcs.command(D.MAV_CMD_DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 48.0, 11.5, 520.0)
    assert of_type(out, "COMMAND_ACK")[0].result == D.MAV_RESULT_ACCEPTED
    assert endpoint.geodetic_origin == GeodeticOrigin(48.0, 11.5, 520.0)
    assert _origin_after(gcs)[0].latitude == 480_000_000
    # COMMAND_INT frame GLOBAL_INT: degE7
    out = gcs.send(_command_int(D.MAV_FRAME_GLOBAL_INT, 473_977_420, 85_455_940, 488.0))
    assert of_type(out, "COMMAND_ACK")[0].result == D.MAV_RESULT_ACCEPTED
    assert endpoint.geodetic_origin == GeodeticOrigin(47.397742, 8.545594, 488.0)
    # refused: a local frame, an impossible latitude, NaN, and armed
    for msg in (
        _command_int(D.MAV_FRAME_LOCAL_NED, 0, 0, 0.0),
        _command_int(D.MAV_FRAME_GLOBAL, 950_000_000, 0, 0.0),
    ):
        out = gcs.send(msg)
        assert of_type(out, "COMMAND_ACK")[0].result == D.MAV_RESULT_DENIED
        assert any(t.startswith("origin not set") for t in status_texts(out))
    out = gcs.command(D.MAV_CMD_DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, math.nan, 11.5, 520.0)
    assert of_type(out, "COMMAND_ACK")[0].result == D.MAV_RESULT_DENIED
    gcs.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    out = gcs.command(D.MAV_CMD_DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 48.0, 11.5, 520.0)
    (ack,) = of_type(out, "COMMAND_ACK")
    assert ack.result == D.MAV_RESULT_DENIED and any("armed" in t for t in status_texts(out))
    assert endpoint.geodetic_origin == GeodeticOrigin(47.397742, 8.545594, 488.0)
    assert len(_origin_after(gcs)) == 1


def test_origin_is_not_persisted_a_reboot_restores_the_configured_one(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    gcs.command(D.MAV_CMD_DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 48.0, 11.5, 520.0)
    assert endpoint.geodetic_origin == GeodeticOrigin(48.0, 11.5, 520.0)
    endpoint.reboot(gcs.now)
    assert endpoint.geodetic_origin == ORIGIN


@pytest.mark.parametrize("value", [1e39, -1e300, math.inf, -math.inf, math.nan, 1e12])
def test_absurd_states_still_encode(value: float) -> None:
    """Every global builder clamps to its wire types: an absurd estimate is reported (or
    NaN where a float field allows it), never unencodable."""
    state = VehicleState(
        position_m=(value, -value, value),
        velocity_mps=(value, value, -value),
        heading_rad=value,
        roll_rad=value,
        heading_rate_rps=value,
    )
    battery = BatteryState(value, value, 50)
    home = (value, value, value)
    messages = [
        tm.global_position_int(state, home, ORIGIN, 0),
        tm.attitude_quaternion(state, 0),
        tm.vfr_hud(state, ORIGIN),
        tm.battery_status(battery, value),
        tm.altitude(state, home, ORIGIN, 0),
    ]
    position = messages[0]
    if math.isfinite(value):
        assert abs(position.lat) <= 900_000_000 and abs(position.lon) <= 1_800_000_000
    else:
        assert position is None  # no global position without a finite estimate
        messages = messages[1:]
    mav, parser = make_mav(1, 1), make_mav(2, 2)
    for msg in messages:
        (back,) = parse_datagram(parser, encode(msg, mav))[0]
        assert back.get_type() == msg.get_type()
