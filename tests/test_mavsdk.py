"""MAVSDK 4.1 (the ``mavsdk`` wheel: its native binding, blocking API) against one
``formation sitl --scenario lab`` subprocess (real time): what a MAVSDK user does.

Each test takes its own vehicle of the fleet. MAVSDK runs as system 255, the vehicles'
ground station (``MAV_GCS_SYSID``): its 1 Hz heartbeat then keeps the GCS-loss failsafe quiet
(MAVSDK's own default, 245, would not: docs/connecting.md section 6). Missing MAVSDK is a
failure, not a skip.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import pytest
from sitl_harness import SitlHandle, running_sitl

from firmware_model.fc.flight import home_radius_m

FLIGHT_SYSID = 3
GCS_SYSID = 255  # MAV_GCS_SYSID's default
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


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.05)


class Mavsdk:
    """MAVSDK connected to one vehicle's API port, its plugins, and the modes it saw."""

    def __init__(self, port: int) -> None:
        from mavsdk import Configuration, Mavsdk, log_subscribe
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mission import Mission
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        log_subscribe(lambda level, text, file, line: level < 2)  # hide Debug/Info lines
        self.mavsdk = Mavsdk(Configuration.create_manual(GCS_SYSID, 190, True))
        self.mavsdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = self.mavsdk.first_autopilot(30.0)
        assert system is not None and system.is_connected(), "MAVSDK found no vehicle"
        self.telemetry, self.action = Telemetry(system), Action(system)
        self.mission, self.param = Mission(system), Param(system)
        self.modes: list[str] = []
        self._lock = threading.Lock()
        self.telemetry.subscribe_flight_mode(self._on_mode)

    def _on_mode(self, mode, _user_data) -> None:
        with self._lock:
            if not self.modes or self.modes[-1] != mode.name:
                self.modes.append(mode.name)

    def mode(self) -> str:
        with self._lock:
            return self.modes[-1] if self.modes else ""

    def seen_modes(self) -> list[str]:
        with self._lock:
            return list(self.modes)

    def wait_mode(self, name: str, timeout_s: float = 20.0) -> None:
        wait_for(lambda: self.mode() == name, timeout_s, f"flight mode {name} ({self.modes})")

    def ned_m(self) -> tuple[float, float, float]:
        p = self.telemetry.position_velocity_ned().position
        return p.north_m, p.east_m, p.down_m

    def close(self) -> None:
        self.mavsdk.destroy()


def test_mavsdk_arms_takes_off_holds_returns_and_lands(sitl: SitlHandle) -> None:
    vehicle = Mavsdk(sitl.api_port(FLIGHT_SYSID))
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
