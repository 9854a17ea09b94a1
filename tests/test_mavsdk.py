"""MAVSDK 4.1 (the ``mavsdk`` wheel: its native binding, blocking API) against one
``formation sitl --scenario lab`` subprocess (real time): what a MAVSDK user does.

Each test takes its own vehicle of the fleet. MAVSDK runs as system 255, the vehicles'
ground station (``MAV_GCS_SYSID``): its 1 Hz heartbeat then keeps the GCS-loss failsafe quiet
(MAVSDK's own default, 245, would not: docs/connecting.md section 6). Missing MAVSDK is a
failure, not a skip.
"""

from __future__ import annotations

import math
import time

import pytest
from mav_client import MavClient
from mavsdk_session import MavsdkSession, wait_for
from sitl_harness import SitlHandle, running_sitl

from firmware_model.fc.flight import home_radius_m
from firmware_model.mavlink import dialect

FLIGHT_SYSID = 3
SIDE_SYSID = 250  # a watching pymavlink client
TAKEOFF_ALT_M = 2.0  # MAVSDK's takeoff() altitude (its local default; p7 of NAV_TAKEOFF)
HOLD_WINDOW_S = 3.0
HOLD_DRIFT_M = 0.05
"""HOLD: the vehicle stays within 5 cm of where it entered HOLD over 3 s (LOCAL_POSITION_NED
as MAVSDK reports it, 1 mm resolution)."""
LAB_UMIN_MPS, LAB_WMAX_RADPS = 0.1, 0.65  # the lab scenario's FORM_UMIN, FORM_WMAX
LANDED_ALT_M = 0.05


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    with running_sitl(tmp_path_factory.mktemp("mavsdk"), "--scenario", "lab") as handle:
        yield handle


def test_mavsdk_arms_takes_off_holds_returns_and_lands(sitl: SitlHandle) -> None:
    vehicle = MavsdkSession(sitl.api_port(FLIGHT_SYSID))
    try:
        vehicle.wait_mode("HOLD")  # named on the ground, never UNKNOWN
        assert vehicle.telemetry.armed() is False
        wait_for(lambda: vehicle.telemetry.health().is_armable, 30.0, "is_armable")
        wait_for(lambda: not math.isnan(vehicle.ned_m()[0]), 10.0, "a local position")
        home = vehicle.ned_m()

        vehicle.action.arm()
        wait_for(vehicle.telemetry.armed, 5.0, "armed")
        vehicle.action.takeoff()  # NAV_TAKEOFF at 2 m
        vehicle.wait_mode("TAKEOFF", 5.0)
        vehicle.wait_mode("HOLD", 30.0)  # at the take-off altitude
        assert -vehicle.ned_m()[2] == pytest.approx(TAKEOFF_ALT_M, abs=0.1)

        vehicle.action.hold()  # DO_SET_MODE (129, 4, 3): HOLD, here
        vehicle.wait_mode("HOLD", 5.0)
        held = vehicle.ned_m()
        start = time.monotonic()
        drift_m = 0.0
        while time.monotonic() - start < HOLD_WINDOW_S:  # the measurement window
            drift_m = max(drift_m, math.dist(vehicle.ned_m(), held))
            time.sleep(0.1)
        assert drift_m < HOLD_DRIFT_M, f"HOLD drifted {drift_m:.3f} m in {HOLD_WINDOW_S} s"
        assert vehicle.mode() == "HOLD" and vehicle.telemetry.armed()

        vehicle.action.return_to_launch()  # DO_SET_MODE (129, 4, 5)
        vehicle.wait_mode("RETURN_TO_LAUNCH", 5.0)
        wait_for(lambda: not vehicle.telemetry.armed(), 90.0, "RTL landed and disarmed")
        landed = vehicle.ned_m()
        radius_m = home_radius_m(LAB_UMIN_MPS, LAB_WMAX_RADPS)
        miss_m = math.dist(landed[:2], home[:2])
        assert miss_m <= radius_m + 0.05, f"RTL landed {miss_m:.3f} m off home"
        assert abs(landed[2] - home[2]) < LANDED_ALT_M
        vehicle.wait_mode("HOLD", 5.0)

        vehicle.action.arm()
        vehicle.action.takeoff()
        vehicle.wait_mode("HOLD", 30.0)
        assert -vehicle.ned_m()[2] == pytest.approx(TAKEOFF_ALT_M, abs=0.1)
        vehicle.action.land()  # NAV_LAND here
        vehicle.wait_mode("LAND", 5.0)
        wait_for(lambda: not vehicle.telemetry.armed(), 60.0, "landed and disarmed")
        assert abs(vehicle.ned_m()[2] - home[2]) < LANDED_ALT_M
        vehicle.wait_mode("HOLD", 5.0)
        seen = vehicle.seen_modes()
        assert seen == [
            "HOLD",
            "TAKEOFF",
            "HOLD",
            "RETURN_TO_LAUNCH",
            "HOLD",
            "TAKEOFF",
            "HOLD",
            "LAND",
            "HOLD",
        ], seen
    finally:
        vehicle.close()


TELEMETRY_SYSID, PARAM_SYSID, MISSION_SYSID = 4, 4, 5
EARTH_RADIUS_M = 6371000.0  # (PX4's MapProjection radius; at 1 m the difference is < 1 mm)
MISSION_ALT_M = 1.5
MISSION_OFFSETS_NE_M = ((1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (-0.5, 0.5), (1.0, 0.5))
"""The 5-waypoint mission: north/east of the vehicle's start, at MISSION_ALT_M above home."""
ACCEPTANCE_M = 0.2
"""Each waypoint's acceptance radius. With NaN the vehicle passed 0.67-0.99 m from these
1 m-spaced waypoints: MAVSDK then sends a radius of its own, about 1 m."""


def offset_m(lat0: float, lon0: float, lat: float, lon: float) -> tuple[float, float]:
    """North, east metres of (lat, lon) from (lat0, lon0): flat earth (< 1 mm at 2 m)."""
    north = math.radians(lat - lat0) * EARTH_RADIUS_M
    east = math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return north, east


def moved(lat0: float, lon0: float, north_m: float, east_m: float) -> tuple[float, float]:
    lat = lat0 + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon


def test_mavsdk_telemetry_yields_position_attitude_velocity_heading_battery_home(
    sitl: SitlHandle,
) -> None:
    vehicle = MavsdkSession(sitl.api_port(TELEMETRY_SYSID))
    t = vehicle.telemetry
    try:
        wait_for(lambda: not math.isnan(t.position().latitude_deg), 15.0, "position()")
        wait_for(lambda: not math.isnan(t.home().latitude_deg), 15.0, "home()")
        wait_for(lambda: not math.isnan(t.attitude_quaternion().w), 15.0, "attitude_quaternion()")
        wait_for(lambda: not math.isnan(t.heading().heading_deg), 15.0, "heading()")
        wait_for(lambda: t.battery().voltage_v > 0, 15.0, "battery()")
        position = t.position()
        assert abs(position.relative_altitude_m) < 0.05  # on the ground, at home's height
        ned = vehicle.ned_m()
        origin = t.get_gps_global_origin()
        north, east = offset_m(origin.latitude_deg, origin.longitude_deg, *_lat_lon(position))
        assert (north, east) == pytest.approx(ned[:2], abs=0.02), "global = local via the origin"
        q = t.attitude_quaternion()
        assert math.sqrt(q.w**2 + q.x**2 + q.y**2 + q.z**2) == pytest.approx(1.0, abs=1e-3)
        yaw_deg = math.degrees(math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2)))
        assert 0.0 <= t.heading().heading_deg < 360.0
        yaw_error_deg = (t.heading().heading_deg - yaw_deg + 180.0) % 360.0 - 180.0
        assert yaw_error_deg == pytest.approx(0.0, abs=1.0)
        v = t.velocity_ned()
        assert math.sqrt(v.north_m_s**2 + v.east_m_s**2 + v.down_m_s**2) < 0.05  # standing
        battery = t.battery()
        assert 0.0 < battery.remaining_percent <= 100.0 and battery.voltage_v > 5.0
        assert t.flight_mode().name == "HOLD" and t.armed() is False
        wait_for(lambda: t.health().is_armable, 30.0, "is_armable")
        vehicle.action.arm()  # home is where the vehicle is armed
        wait_for(lambda: t.armed(), 5.0, "armed")
        home = t.home()
        wait_for(
            lambda: math.hypot(*offset_m(*_lat_lon(t.home()), *_lat_lon(position))) < 0.05,
            10.0,
            f"home() at the armed vehicle (was {home})",
        )
        vehicle.action.disarm()
    finally:
        vehicle.close()


def _lat_lon(position) -> tuple[float, float]:
    return position.latitude_deg, position.longitude_deg


def test_mavsdk_gets_and_sets_an_int_and_a_float_parameter(sitl: SitlHandle) -> None:
    from mavsdk.plugins.param import ParamError

    vehicle = MavsdkSession(sitl.api_port(PARAM_SYSID))
    p = vehicle.param
    try:
        assert p.get_param_int("FS_ACTION") == 1  # (byte-wise INT32: 1, not 1065353216)
        p.set_param_int("FS_ACTION", 2)
        assert p.get_param_int("FS_ACTION") == 2
        assert p.get_param_float("TKO_ALT") == pytest.approx(1.5)
        p.set_param_float("TKO_ALT", 1.75)
        assert p.get_param_float("TKO_ALT") == pytest.approx(1.75)
        with pytest.raises(ParamError):
            p.set_param_int("FS_ACTION", 7)  # out of range: refused, the old value kept
        assert p.get_param_int("FS_ACTION") == 2
        with pytest.raises(ParamError):
            p.get_param_float("FS_ACTION")  # an INT32 is no float (MAVSDK: WrongType)
        every = p.get_all_params()
        ints = {i.name: i.value for i in every.int_params}
        floats = {f.name: f.value for f in every.float_params}
        assert ints["FS_ACTION"] == 2 and floats["TKO_ALT"] == pytest.approx(1.75)
        p.set_param_int("FS_ACTION", 1)
        p.set_param_float("TKO_ALT", 1.5)
    finally:
        vehicle.close()


def mission_item(lat: float, lon: float):
    from mavsdk.plugins.mission import MissionItem

    nan = float("nan")
    return MissionItem(
        latitude_deg=lat,
        longitude_deg=lon,
        relative_altitude_m=MISSION_ALT_M,
        speed_m_s=nan,
        is_fly_through=False,
        gimbal_pitch_deg=nan,
        gimbal_yaw_deg=nan,
        camera_action=MissionItem.CameraAction.NONE,
        loiter_time_s=nan,
        camera_photo_interval_s=nan,
        acceptance_radius_m=ACCEPTANCE_M,
        yaw_deg=nan,
        camera_photo_distance_m=nan,
        vehicle_action=MissionItem.VehicleAction.NONE,
    )


def test_mavsdk_mission_plugin_uploads_downloads_and_flies_five_waypoints(
    sitl: SitlHandle,
) -> None:
    from mavsdk.plugins.mission import MissionPlan

    vehicle = MavsdkSession(sitl.api_port(MISSION_SYSID))
    t = vehicle.telemetry
    try:
        wait_for(lambda: not math.isnan(t.position().latitude_deg), 15.0, "position()")
        wait_for(lambda: t.health().is_armable, 30.0, "is_armable")
        lat0, lon0 = _lat_lon(t.position())
        targets = [moved(lat0, lon0, n, e) for n, e in MISSION_OFFSETS_NE_M]
        vehicle.mission.upload_mission(MissionPlan([mission_item(*ll) for ll in targets]))
        back = vehicle.mission.download_mission().mission_items
        assert len(back) == len(targets)
        for item, (lat, lon) in zip(back, targets, strict=True):
            assert (item.latitude_deg, item.longitude_deg) == pytest.approx((lat, lon), abs=2e-7)
            assert item.relative_altitude_m == pytest.approx(MISSION_ALT_M, abs=1e-3)
            assert item.acceptance_radius_m == pytest.approx(ACCEPTANCE_M)

        closest_m = [math.inf] * len(targets)
        progress: list[tuple[int, int]] = []
        vehicle.mission.subscribe_mission_progress(
            lambda p, _u: progress.append((p.current, p.total))
        )
        vehicle.action.arm()
        vehicle.mission.start_mission()  # DO_SET_MODE (129, 4, 4)
        vehicle.wait_mode("MISSION", 10.0)
        deadline = time.monotonic() + 120.0
        while not vehicle.mission.is_mission_finished():
            assert time.monotonic() < deadline, f"mission not finished: progress {progress[-3:]}"
            position = t.position()
            for k, (lat, lon) in enumerate(targets):
                north, east = offset_m(lat, lon, *_lat_lon(position))
                up_err = position.relative_altitude_m - MISSION_ALT_M
                closest_m[k] = min(closest_m[k], math.sqrt(north**2 + east**2 + up_err**2))
            time.sleep(0.05)
        assert max(closest_m) <= ACCEPTANCE_M + 0.05, f"closest approaches {closest_m}"
        assert progress[-1] == (len(targets), len(targets)), progress[-3:]
        assert t.armed() and t.position().relative_altitude_m > 1.0  # holds after the last

        home = t.home()
        vehicle.action.return_to_launch()
        vehicle.wait_mode("RETURN_TO_LAUNCH", 5.0)
        wait_for(lambda: not t.armed(), 90.0, "RTL landed and disarmed")
        north, east = offset_m(home.latitude_deg, home.longitude_deg, *_lat_lon(t.position()))
        radius_m = home_radius_m(LAB_UMIN_MPS, LAB_WMAX_RADPS)
        assert math.hypot(north, east) <= radius_m + 0.05, f"RTL landed {north:.2f} N {east:.2f} E"
        assert abs(t.position().relative_altitude_m) < LANDED_ALT_M
    finally:
        vehicle.close()


DEFAULT_ID_SYSID = 2
FS_GCS_TIMEOUT_S = 5.0  # the FC's default


def test_mavsdk_with_its_default_system_id_is_no_ground_station_to_the_failsafe(
    sitl: SitlHandle,
) -> None:
    """MAVSDK's GROUND_STATION configuration is system 245; the FC takes the failsafe's GCS
    heartbeat only from MAV_GCS_SYSID (255): airborne, the GCS-loss failsafe fires."""
    side = MavClient(sitl.api_port(DEFAULT_ID_SYSID), sysid=SIDE_SYSID)
    vehicle = MavsdkSession(sitl.api_port(DEFAULT_ID_SYSID), system_id=None)
    try:
        telemetry, action = vehicle.telemetry, vehicle.action
        wait_for(lambda: telemetry.health().is_armable, 30.0, "is_armable")
        side.heartbeat()
        action.arm()
        action.takeoff()
        took_off_s = time.monotonic()
        text = side.wait(
            "STATUSTEXT", 30.0, lambda m: "GCS heartbeat lost" in m.text, side.heartbeat
        )
        after_s = time.monotonic() - took_off_s
        assert after_s >= FS_GCS_TIMEOUT_S - 0.5, f"failsafe {after_s:.1f} s after takeoff"
        assert text.severity <= dialect.MAV_SEVERITY_CRITICAL
        action.land()
        wait_for(lambda: not telemetry.armed(), 60.0, "landed and disarmed")
    finally:
        vehicle.close()
        side.close()
