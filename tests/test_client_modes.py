"""Flight modes through real clients not written here: MAVSDK 4.1 and MAVProxy 1.8.75
against one SITL subprocess (``--scenario lab``, real time).

MAVSDK (its native binding, blocking API) on vehicle 3 names every mode it is in and its
actions do what they say: arm, mission start (TAKEOFF, then MISSION: the formation
mission), ``hold()`` (HOLD: the vehicle holds its position, measured), ``return_to_launch()``
(RETURN_TO_LAUNCH: it flies back over home, lands and disarms, measured), takeoff and
``land()`` (LAND). MAVProxy on vehicle 2 shows what docs/connecting.md says: ``Mode(N)``
without a mode map (its ArduCopter names never apply: the numbers are PX4's layout) and
its ArduCopter ``mode LOITER`` DENIED with the reason; with ``custom_mode_map.json`` the
names, and ``mode TAKEOFF`` / ``mode RTL`` fly. Missing MAVSDK or MAVProxy is a failure.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from mav_client import MavClient, param_number, param_set_message
from mavsdk_session import MavsdkSession, wait_for
from sitl_harness import SitlHandle, running_sitl
from test_mavproxy import MavProxy, require_mavproxy

from firmware_model import mission as fm
from firmware_model.fc.flight import home_radius_m
from firmware_model.mavlink import dialect

MAVSDK_SYSID = 3
MAVPROXY_SYSID = 2  # (test_mavproxy.MavProxy's target)
SIDE_SYSID = 250
MODE_MAP = (
    '{"2": {"50593792": "HOLD", "33816576": "TAKEOFF", "67371008": "MISSION", '
    '"84148224": "RTL", "100925440": "LAND", "8388608": "FORMATION"}}'
)
"""~/.pymavlink/custom_mode_map.json for MAVProxy (MAV_TYPE_QUADROTOR = 2): docs/connecting.md."""
LAB_UMIN_MPS, LAB_WMAX_RADPS = 0.1, 0.65  # the lab scenario's FORM_UMIN, FORM_WMAX


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    with running_sitl(tmp_path_factory.mktemp("modes"), "--scenario", "lab") as handle:
        yield handle


def upload(client: MavClient, sysid: int, items: list[fm.MissionItem]) -> None:
    """The mission upload protocol, MISSION_INT (the side client: MAVSDK's Mission plugin
    cannot upload the formation items yet)."""
    client.send(dialect.MAVLink_mission_count_message(sysid, 1, len(items), 0))
    for item in items:
        client.wait("MISSION_REQUEST_INT", 3.0, lambda m, s=item.seq: m.seq == s)
        client.send(item.to_message(sysid, 1))
    ack = client.wait("MISSION_ACK", 3.0)
    assert ack.type == dialect.MAV_MISSION_ACCEPTED


def set_param(client: MavClient, sysid: int, name: str, value: float) -> None:
    client.send(param_set_message(sysid, name, value, dialect.MAV_PARAM_TYPE_REAL32))
    echo = client.wait("PARAM_VALUE", 3.0, lambda m: m.param_id == name)
    assert param_number(echo) == value


def test_mavsdk_names_every_mode_and_hold_and_rtl_do_what_they_say(sitl: SitlHandle) -> None:
    side = MavClient(sitl.api_port(MAVSDK_SYSID), sysid=SIDE_SYSID)
    vehicle = MavsdkSession(sitl.api_port(MAVSDK_SYSID), system_id=None)
    try:
        side.heartbeat()
        set_param(side, MAVSDK_SYSID, "FS_ELL_TIMEOUT", 0.0)  # no GCS ellipse in this test
        items = [
            fm.takeoff_item(0, 1.5),
            fm.slot_item(1, 0.0, 0.0, -1, 1),
            fm.orbit_item(2, 0.0, 0.0, 3.0, 2.0, 0.0, 0.5, 1.5),
            fm.land_item(3),
        ]
        upload(side, MAVSDK_SYSID, items)
        vehicle.wait_mode("HOLD")  # on the ground: HOLD
        wait_for(lambda: vehicle.telemetry.health().is_armable, 30.0, "is_armable")
        home = vehicle.ned_m()

        vehicle.action.arm()
        vehicle.mission.start_mission()  # DO_SET_MODE (129, 4, 4)
        vehicle.wait_mode("TAKEOFF", 5.0)
        vehicle.wait_mode("MISSION", 20.0)
        wait_for(
            lambda: math.dist(vehicle.ned_m()[:2], home[:2]) > 1.0, 30.0, "flown away from home"
        )

        vehicle.action.hold()  # DO_SET_MODE (129, 4, 3): hold, never the formation
        vehicle.wait_mode("HOLD", 5.0)
        held = vehicle.ned_m()
        time.sleep(2.0)  # the measurement window
        drift_m = math.dist(vehicle.ned_m(), held)
        assert drift_m < 0.05, f"HOLD drifted {drift_m:.3f} m in 2 s"
        assert vehicle.mode() == "HOLD"

        away_m = math.dist(held[:2], home[:2])
        vehicle.action.return_to_launch()  # DO_SET_MODE (129, 4, 5)
        vehicle.wait_mode("RETURN_TO_LAUNCH", 5.0)
        wait_for(lambda: not vehicle.telemetry.armed(), 90.0, "RTL landed and disarmed")
        landed = vehicle.ned_m()
        miss_m = math.dist(landed[:2], home[:2])
        radius_m = home_radius_m(LAB_UMIN_MPS, LAB_WMAX_RADPS)
        assert miss_m <= radius_m + 0.05, f"RTL from {away_m:.2f} m landed {miss_m:.3f} m off home"
        assert abs(landed[2]) < 0.05
        vehicle.wait_mode("HOLD", 5.0)

        vehicle.action.arm()
        vehicle.action.takeoff()  # NAV_TAKEOFF (MAVSDK's 2 m)
        vehicle.wait_mode("TAKEOFF", 5.0)
        vehicle.wait_mode("HOLD", 20.0)
        vehicle.action.land()
        vehicle.wait_mode("LAND", 5.0)
        wait_for(lambda: not vehicle.telemetry.armed(), 30.0, "landed and disarmed")
        vehicle.wait_mode("HOLD", 5.0)
        with vehicle._lock:
            seen = list(vehicle.modes)
        assert "UNKNOWN" not in seen
        assert seen == [
            "HOLD",
            "TAKEOFF",
            "MISSION",
            "HOLD",
            "RETURN_TO_LAUNCH",
            "HOLD",
            "TAKEOFF",
            "HOLD",
            "LAND",
            "HOLD",
        ]
    finally:
        vehicle.close()
        side.close()


def test_mavproxy_shows_mode_numbers_and_its_arducopter_names_are_denied(
    sitl: SitlHandle, tmp_path: Path
) -> None:
    require_mavproxy()
    proxy = MavProxy(sitl.api_port(MAVPROXY_SYSID), tmp_path)  # HOME without a mode map
    try:
        proxy.expect(rf"Detected vehicle {MAVPROXY_SYSID}:1", 60.0)
        proxy.send("status HEARTBEAT")
        proxy.expect(r"custom_mode : 50593792")
        proxy.send("mode")
        proxy.expect(r"Mode\(50593792\)")  # HOLD: no ArduCopter name for a PX4-layout number
        proxy.send("mode LOITER")  # ArduCopter 5: (1, 5, 0)
        proxy.expect(r"DO_SET_MODE: DENIED")
        proxy.expect(r"Mode denied: 0x00050000 is not a mode")
        proxy.send("mode GUIDED")  # ArduCopter 4: (1, 4, 0), once an armed takeoff
        proxy.expect(r"DO_SET_MODE: DENIED")
        proxy.expect(r"Mode denied: 0x00040000 is not a mode")
    finally:
        proxy.close()


def test_mavproxy_with_the_mode_map_names_and_flies_the_modes(
    sitl: SitlHandle, tmp_path: Path
) -> None:
    require_mavproxy()
    (tmp_path / ".pymavlink").mkdir()
    (tmp_path / ".pymavlink" / "custom_mode_map.json").write_text(MODE_MAP)
    proxy = MavProxy(sitl.api_port(MAVPROXY_SYSID), tmp_path)
    side = MavClient(sitl.api_port(MAVPROXY_SYSID), sysid=SIDE_SYSID)
    try:
        proxy.expect(rf"Detected vehicle {MAVPROXY_SYSID}:1", 60.0)
        proxy.send("mode")
        proxy.expect(r"Mode HOLD")
        proxy.send("arm throttle")
        proxy.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 20.0)
        side.heartbeat()  # (a peer of the vehicle from now on: it hears every CURRENT_MODE)
        side.wait("HEARTBEAT", 5.0)
        proxy.send("mode TAKEOFF")  # (1, 33816576, 0)
        proxy.expect(r"DO_SET_MODE: ACCEPTED")
        # MAVProxy names a mode at most every 2 s (its last_mode_announce), so the short
        # take-off may pass unnamed: the vehicle's CURRENT_MODE on each change shows it
        for mode in (dialect.FORMATION_CUSTOM_MODE_TAKEOFF, dialect.FORMATION_CUSTOM_MODE_HOLD):
            side.wait(
                "CURRENT_MODE", 20.0, lambda m, mode=mode: m.custom_mode == mode, side.heartbeat
            )
        proxy.send("mode RTL")  # (1, 84148224, 0)
        proxy.expect(r"DO_SET_MODE: ACCEPTED")
        proxy.expect(r"Mode RTL")
        side.heartbeat()
        rtl = side.wait(
            "HEARTBEAT", 5.0, lambda m: m.custom_mode == dialect.FORMATION_CUSTOM_MODE_RTL
        )
        assert rtl.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED
        proxy.expect(r"DISARMED", 30.0)
        proxy.expect(r"Mode HOLD", 10.0)
    finally:
        proxy.close()
        side.close()
