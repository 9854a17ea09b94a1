"""The messages an FC builds on demand: its telemetry streams and REQUEST_MESSAGE answers.

:class:`FcMessages` builds each message the FC can send by id from the FC's live state
(its mode, home, mission, the vehicle's snapshots, its link counters; the builders are in
``firmware_model.fc.telemetry``). A builder that raises never takes the FC's loop down:
the message is counted as ``"build <MESSAGE>"`` in ``stats.dropped`` and left out.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from firmware_model.fc import telemetry as tm
from firmware_model.fc import vehicle_modes
from firmware_model.mavlink import Message, dialect
from firmware_model.modes import Phase

if TYPE_CHECKING:
    from firmware_model.fc.endpoint import FlightControllerEndpoint

Msg = Message


class FcMessages:
    """The builders of one FC's messages, by message id."""

    def __init__(self, fc: FlightControllerEndpoint) -> None:
        self.fc = fc
        vehicle = fc.vehicle
        self.builders: dict[int, Callable[[float], Msg | None]] = {
            tm.HEARTBEAT: lambda t: tm.heartbeat(fc.modes.state),
            tm.SYS_STATUS: self._sys_status,
            tm.EXTENDED_SYS_STATE: lambda t: tm.extended_sys_state(fc.modes.state),
            tm.ATTITUDE: lambda t: tm.attitude(vehicle.state(t), self.boot_ms(t)),
            tm.LOCAL_POSITION_NED: lambda t: tm.local_position_ned(
                vehicle.state(t), self.boot_ms(t)
            ),
            tm.HOME_POSITION: lambda t: tm.home_position(
                fc.home_m, self.boot_us(t), fc.geodetic_origin
            ),
            tm.FORMATION_STATUS: self._formation_status,
            tm.GPS_GLOBAL_ORIGIN: lambda t: tm.gps_global_origin(
                fc.geodetic_origin, self.boot_us(t)
            ),
            tm.GLOBAL_POSITION_INT: lambda t: tm.global_position_int(
                vehicle.state(t), fc.home_m, fc.geodetic_origin, self.boot_ms(t)
            ),
            tm.ATTITUDE_QUATERNION: lambda t: tm.attitude_quaternion(
                vehicle.state(t), self.boot_ms(t)
            ),
            tm.VFR_HUD: lambda t: tm.vfr_hud(vehicle.state(t), fc.geodetic_origin),
            tm.BATTERY_STATUS: self._battery_status,
            tm.ALTITUDE: lambda t: tm.altitude(
                vehicle.state(t), fc.home_m, fc.geodetic_origin, self.boot_us(t)
            ),
            tm.MISSION_CURRENT: lambda t: fc.missions.mission_current(),
            tm.AUTOPILOT_VERSION: lambda t: tm.autopilot_version(fc.sysid, fc.build),
            tm.PROTOCOL_VERSION: lambda t: tm.ProtocolVersionMessage(),
            tm.CURRENT_MODE: lambda t: vehicle_modes.current_mode(fc.modes.state),
            tm.AVAILABLE_MODES_MONITOR: lambda t: vehicle_modes.available_modes_monitor(),
            dialect.MAVLINK_MSG_ID_FORMATION_SIGNING_STATUS: lambda t: fc.signing.status_message(
                self.boot_ms(t)
            ),
        }

    def build(self, msg_id: int, now_s: float) -> Msg | None:
        """The message ``msg_id`` now; None if the FC has none (or it could not be built,
        which is counted: a builder must never take the FC's loop down)."""
        builder = self.builders.get(msg_id)
        if builder is None:
            return None
        try:
            return builder(now_s)
        except Exception as exc:
            msgtype = dialect.mavlink_map.get(msg_id)
            name = msgtype.msgname if msgtype is not None else str(msg_id)
            self.fc.port.drop(f"build {name}", f"{name}, not built: {exc!r}")
            return None

    def boot_ms(self, now_s: float) -> int:
        """``time_boot_ms``: since the FC's boot, wrapping at 2^32."""
        return max(0, int((now_s - self.fc.boot_s) * 1000)) & 0xFFFFFFFF

    def boot_us(self, now_s: float) -> int:
        return max(0, int((now_s - self.fc.boot_s) * 1e6))

    def _sys_status(self, now_s: float) -> Msg:
        fc = self.fc
        s = fc.stats
        total = s.messages + s.errors
        drop = round(s.errors * 10000 / total) if total else 0
        return tm.sys_status(
            fc.vehicle.sensor_health(now_s),
            fc.battery_monitor.sample(now_s, fc.vehicle.battery(now_s)),
            fc.modes.state.armed,
            fc.modes.arm_would_be_accepted(now_s),
            drop,
            s.errors,
        )

    def _battery_status(self, now_s: float) -> Msg:
        monitor = self.fc.battery_monitor
        battery = monitor.sample(now_s, self.fc.vehicle.battery(now_s))
        return tm.battery_status(battery, monitor.consumed_mah)

    def _formation_status(self, now_s: float) -> Msg | None:
        data = self.fc.vehicle.formation_status(now_s)
        if data is None:
            return None
        if self.fc.modes.state.mode is Phase.FAILSAFE:  # whatever the vehicle flies
            data = data._replace(formation_state=dialect.FORMATION_STATE_FAILSAFE)
        return tm.formation_status(data, self.boot_ms(now_s))
