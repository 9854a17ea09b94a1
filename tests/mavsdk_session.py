"""MAVSDK 4.1 (the ``mavsdk`` wheel's native binding, blocking API) on one vehicle, for the
client suites: its plugins and the flight modes it reported, plus a polling wait."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

GCS_SYSID = 255  # MAV_GCS_SYSID's default: the vehicles' ground station
GCS_COMPID = 190


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Until ``condition()`` (what MAVSDK's getters report), failing after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"not within {timeout_s} s: {what}"
        time.sleep(0.05)


class MavsdkSession:
    """MAVSDK connected to one vehicle's API port: telemetry, action, mission and param
    plugins, and the flight modes it saw. ``system_id`` None: MAVSDK's own GROUND_STATION
    identity (system 245, which the vehicles do not take as their ground station)."""

    def __init__(self, port: int, system_id: int | None = GCS_SYSID) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mission import Mission
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        log_subscribe(lambda level, text, file, line: level < 2)  # hide Debug/Info lines
        config = (
            Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            if system_id is None
            else Configuration.create_manual(system_id, GCS_COMPID, True)
        )
        self.mavsdk = Mavsdk(config)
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
