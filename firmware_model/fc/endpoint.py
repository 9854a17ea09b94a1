"""One flight controller's MAVLink endpoint (sans-IO, clock-free).

``FlightControllerEndpoint(sysid, vehicle, flash, boot_s=...)`` is the FC's application
above its flight software (``vehicle``, a :class:`VehicleInterface`): the MAVLink port
(``firmware_model.fc.mavlink_port``: parsing, filtering, envelopes, encoding, counters),
the mode machine's driver (``firmware_model.fc.mode_driver``) and the parameter, mission,
command, TIMESYNC and telemetry services; parameters and mission persist in ``flash``
(``firmware_model.fc.flash.Flash``). Drive it with bytes and simulated time only::

    fc = FlightControllerEndpoint(2, vehicle, MemoryFlash(), boot_s=0.0)
    replies = fc.handle_datagram(datagram, now_s)   # -> list of encoded MAVLink packets
    packets = fc.tick(now_s)                        # telemetry, retries, mode updates

Nothing a packet holds can raise out of it (the port's rules); a message the vehicle finds
implausible (a stale neighbour broadcast, a reordered ellipse) is dropped and counted by
cause in ``stats.dropped``, with one warning per cause (none for what a lossy link does by
itself); a message that cannot be built is counted there too and left out.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping

from firmware_model import modes
from firmware_model.fc import telemetry as tm
from firmware_model.fc.command_service import CommandRequest, CommandService, FcCommands
from firmware_model.fc.fc_params import all_params
from firmware_model.fc.flash import Flash, MissionFlash, ParamFlash, SigningFlash
from firmware_model.fc.ftp_service import FtpServer
from firmware_model.fc.interface import VehicleInterface, VehicleReply
from firmware_model.fc.mavlink_port import EndpointStats, MavlinkPort
from firmware_model.fc.messages import FcMessages
from firmware_model.fc.mission_runner import RUNNER_PARAMS, MissionRunner
from firmware_model.fc.mission_service import MissionService
from firmware_model.fc.mode_driver import (
    MODE_CHECK_PERIOD_S,
    MODE_PARAMS,
    NAVIGATION_CHECK_PERIOD_S,
    ModeDriver,
)
from firmware_model.fc.param_pack import pack_params
from firmware_model.fc.param_service import ParamService
from firmware_model.fc.signing_service import SIGNING_STATUS, LinkPath, SigningService
from firmware_model.fc.statustext import statustext
from firmware_model.fc.telemetry import (
    BatteryState,
    FormationStatusData,
    SensorHealth,
    VehicleState,
)
from firmware_model.fc.timesync import TimeSync
from firmware_model.geodesy import GeodeticError, GeodeticOrigin
from firmware_model.mavlink import Message, dialect
from firmware_model.mission import FrameReference, MissionItem

__all__ = [
    "MODE_CHECK_PERIOD_S",
    "NAVIGATION_CHECK_PERIOD_S",
    "TIMESYNC_PERIOD_S",
    "BatteryState",
    "EndpointStats",
    "FlightControllerEndpoint",
    "FormationStatusData",
    "LinkPath",
    "SensorHealth",
    "VehicleInterface",
    "VehicleReply",
    "VehicleState",
]

log = logging.getLogger(__name__)

Msg = Message

TIMESYNC_PERIOD_S = 1.0
"""The FC's TIMESYNC requests: one a second."""
_VISION = frozenset({"VISION_POSITION_ESTIMATE", "ODOMETRY", "ATT_POS_MOCAP"})
_MISSION = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_CLEAR_ALL",
        "MISSION_SET_CURRENT",
    }
)
_PARAM = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
_BENIGN = frozenset({"duplicate or reordered", "stale", "no IMU sample yet"})
"""Vehicle refusals a lossy link (or a start-up race) causes by itself: counted, not warned."""


class FlightControllerEndpoint:
    """The MAVLink face of one FC: parse, dispatch, services, telemetry, encode."""

    def __init__(
        self,
        sysid: int,
        vehicle: VehicleInterface,
        flash: Flash,
        *,
        boot_s: float = 0.0,
        compid: int = dialect.MAV_COMP_ID_AUTOPILOT1,
        boot_time_s: float = 1.0,
        mission_capacity: int = 500,
        mission_item_timeout_s: float = 0.25,
        mission_retries: int = 5,
        send_param_error: bool = False,
        geodetic_origin: GeodeticOrigin | None = None,
        timesync_period_s: float = TIMESYNC_PERIOD_S,
        param_defaults: Mapping[str, float] | None = None,
        rtc_s: Callable[[], float] | None = None,
        build: tm.BuildInfo | None = None,
    ) -> None:
        if not 1 <= sysid <= 254:
            raise ValueError(f"system id {sysid} must be 1-254")
        self.sysid = sysid
        self.compid = compid
        self.vehicle = vehicle
        self.flash = flash
        self.build = build or tm.BuildInfo()
        self._configured_origin = geodetic_origin or GeodeticOrigin()
        self.geodetic_origin = self._configured_origin
        self._param_table = all_params(param_defaults)
        self.timesync = TimeSync(timesync_period_s)
        self._boot_time_s = boot_time_s
        self._mission_capacity = mission_capacity
        self._mission_item_timeout_s = mission_item_timeout_s
        self._mission_retries = mission_retries
        self._send_param_error = send_param_error
        dispatch: dict[str, Callable[[Msg, float], list[Msg]]] = {
            "HEARTBEAT": self._on_heartbeat,
            "TIMESYNC": self._on_timesync,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "REQUEST_DATA_STREAM": self._on_data_stream,
            "SET_MODE": self._on_set_mode,
            "FORMATION_ELLIPSE": self._on_ellipse,
            "FORMATION_NEIGHBOUR_STATE": self._on_neighbour,
            "SETUP_SIGNING": self._on_setup_signing,
            "SET_GPS_GLOBAL_ORIGIN": self._on_set_gps_global_origin,
            "PING": self._on_ping,
            "FILE_TRANSFER_PROTOCOL": lambda msg, now_s: self.ftp.handle(msg),
            **dict.fromkeys(_VISION, self._on_vision),
            **dict.fromkeys(_PARAM, self._on_param),
            **dict.fromkeys(_MISSION, self._on_mission),
        }
        self.port = MavlinkPort(sysid, compid, dispatch)
        self.signing = SigningService(sysid, compid, SigningFlash(flash, sysid), rtc_s)
        self.stats = self.port.stats
        self.messages = FcMessages(self)
        self.boot_count = 0
        self._boot(boot_s)

    # ---------------------------------------------------------------- boot

    def _boot(self, now_s: float) -> None:
        """Power-on: services from flash, mode machine in BOOT, default telemetry."""
        self.boot_count += 1
        self.boot_s = now_s
        self._reboot_pending = False
        self.timesync = TimeSync(self.timesync.period_s)
        self._default_takeoff_alt = 1.5
        self._gcs_sysid = 255
        self.battery_monitor = tm.BatteryMonitor()  # charge drawn since this boot
        self.geodetic_origin = self._configured_origin  # a set origin is not persisted
        self.telemetry = tm.TelemetryScheduler(self.messages.builders, tm.DEFAULT_RATES_HZ)
        self.telemetry.phase = (self.sysid * 0.618034) % 1.0  # FCs do not boot in lockstep
        self.signing.boot()
        self.port.signing = self.signing.state
        self._signing_stream()
        self.params = ParamService(
            self._param_table,
            ParamFlash(self.flash, self.sysid, self._param_table),
            self._on_param_change,
            send_param_error=self._send_param_error,
        )
        self.ftp = FtpServer(  # @PARAM/param.pck: the parameters when opened
            lambda defaults: pack_params(self._param_table, self.params.values, defaults)
        )
        self.missions = MissionService(
            MissionFlash(self.flash, self.sysid, self._mission_capacity),
            capacity=self._mission_capacity,
            item_timeout_s=self._mission_item_timeout_s,
            max_retries=self._mission_retries,
            on_changed=lambda: self.modes.mission_changed(self._now_s),
            frame_reference=self.frame_reference,
        )
        self.mission_runner = MissionRunner(self.vehicle, self.missions, self.frame_reference)
        self._fc_commands = FcCommands(self)
        self.commands = CommandService(self._fc_commands.table())
        self.modes = ModeDriver(
            self.sysid,
            self.vehicle,
            self.missions,
            self.mission_runner,
            self._on_armed,
            lambda: self.home_m,
            boot_time_s=self._boot_time_s,
            now_s=now_s,
        )
        self._now_s = now_s
        self._arrival_s = now_s
        self._shown_modes = self._mode_pair()
        self.home_m = self.vehicle.state(now_s).position_m
        for name, value in self.params.values.items():
            self._on_param_change(name, value)

    def reboot(self, now_s: float) -> None:
        """Reboot the FC: the vehicle resets, parameters and mission reload from flash."""
        log.info("FC %d rebooting", self.sysid)
        self.signing.persist()
        self.vehicle.on_reboot(now_s)
        self.port.restart()
        self._boot(now_s)

    def request_reboot(self) -> None:
        self._reboot_pending = True

    # ---------------------------------------------------------------- public I/O

    def handle_datagram(
        self,
        data: bytes,
        now_s: float,
        path: LinkPath = LinkPath.UNICAST,
        arrival_s: float | None = None,
    ) -> list[bytes]:
        """Parse one datagram that came by ``path``, handle its messages, return the encoded
        replies. ``arrival_s``: when it arrived (finer than the tick ``now_s``; the runtime
        knows it), used only by TIMESYNC's clock readings."""
        self._now_s = now_s
        self._arrival_s = now_s if arrival_s is None else arrival_s
        signing = self.signing
        admit = (lambda msg: signing.admit(msg, path)) if signing.keyed or signing.locked else None
        out = self.port.receive(data, now_s, admit)
        packets = self.port.encode(out) if out else []
        if self._reboot_pending:
            self.reboot(now_s)
        return packets

    def tick(self, now_s: float) -> list[bytes]:
        """Advance to ``now_s``: mode machine, retries, streams, vehicle outbound."""
        self._now_s = now_s
        out: list[Msg] = self.modes.update(now_s)  # (a new list)
        shown = self._mode_pair()
        if shown != self._shown_modes:  # a mode change: CURRENT_MODE at once
            self._shown_modes = shown
            self.telemetry.request_once(tm.CURRENT_MODE)
        out += self.timesync.tick(now_s, self._own_ns)
        out += self.params.tick(now_s)
        out += self.missions.tick(now_s)
        out += self.commands.tick(now_s)
        for msg_id in self.telemetry.due(now_s):
            msg = self.build_message(msg_id, now_s)
            if msg is not None:
                out.append(msg)
        out += self.vehicle.take_outbound(now_s)
        return self.port.encode(out) if out else out

    @property
    def mode_state(self) -> modes.ModeState:
        return self.modes.state

    @property
    def mode_config(self) -> modes.ModeConfig:
        return self.modes.config

    def apply_mode_event(self, event: modes.ModeEvent, now_s: float) -> modes.Outcome:
        """Commanded change: commit only if the mode machine and the vehicle accept it."""
        return self.modes.apply(event, now_s)

    def _mode_pair(self) -> tuple[modes.FlightMode, modes.FlightMode]:
        """The mode shown and the mode intended (CURRENT_MODE's custom modes)."""
        state = self.modes.state
        return modes.flight_mode(state), modes.intended_mode(state)

    def _on_armed(self, now_s: float) -> None:
        self.home_m = self.vehicle.state(now_s).position_m
        self.telemetry.request_once(tm.HOME_POSITION)

    # ---------------------------------------------------------------- handlers

    def _not_from_gcs(self, msg: Msg) -> bool:
        """True (and the packet counted as dropped) unless ``msg`` comes from the system id
        MAV_GCS_SYSID names (ArduPilot's rule; 0 = any sender)."""
        if self._gcs_sysid in (0, msg.get_srcSystem()):
            return False
        kind = msg.get_type()
        self.port.drop(
            f"{kind}: not from the ground station",
            f"{kind} from system {msg.get_srcSystem()}: MAV_GCS_SYSID is {self._gcs_sysid}",
        )
        return True

    def _on_heartbeat(self, msg: Msg, now_s: float) -> list[Msg]:
        if msg.type == dialect.MAV_TYPE_GCS and not self._not_from_gcs(msg):
            self.modes.note(modes.GcsHeartbeat(), now_s)
        return []

    def _own_ns(self, now_s: float) -> int:
        """The FC's clock for TIMESYNC: time since boot, ns (the clock of time_boot_ms)."""
        return max(0, round((now_s - self.boot_s) * 1e9))

    def _on_timesync(self, msg: Msg, now_s: float) -> list[Msg]:
        """tc1 is the FC's clock when the request arrived (not the tick's time)."""
        arrival_ns = self._own_ns(self._arrival_s)
        if msg.tc1 == 0:  # a request: answer with our clock, echo theirs
            return [dialect.MAVLink_timesync_message(arrival_ns, msg.ts1)]
        self.timesync.on_reply(msg.tc1, msg.ts1, arrival_ns)
        return []

    def _on_ping(self, msg: Msg, now_s: float) -> list[Msg]:
        """PING: a request (targets 0, 0) is echoed (time_usec, seq) to its sender; one with
        targets is a response to somebody's ping (this FC sends none): ignored."""
        if msg.target_system or msg.target_component:
            return []
        return [
            dialect.MAVLink_ping_message(
                msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
            )
        ]

    def _on_command(self, msg: Msg, now_s: float) -> list[Msg]:
        return self.commands.handle(msg, now_s)

    def _on_param(self, msg: Msg, now_s: float) -> list[Msg]:
        return self.params.handle(msg, now_s)

    def _on_mission(self, msg: Msg, now_s: float) -> list[Msg]:
        return self.missions.handle(msg, now_s)

    def _on_data_stream(self, msg: Msg, now_s: float) -> list[Msg]:
        self.telemetry.request_data_stream(
            msg.req_stream_id, float(msg.req_message_rate), msg.start_stop == 1, now_s
        )
        return []

    def _on_set_mode(self, msg: Msg, now_s: float) -> list[Msg]:
        """Legacy SET_MODE: handled like MAV_CMD_DO_SET_MODE, but without an ACK."""
        request = CommandRequest(
            dialect.MAV_CMD_DO_SET_MODE,
            (float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0),
            (msg.get_srcSystem(), msg.get_srcComponent()),
        )
        outcome = self._fc_commands.set_mode(request, now_s)
        return [] if outcome.result == dialect.MAV_RESULT_ACCEPTED else list(outcome.follow_up)

    def _on_ellipse(self, msg: Msg, now_s: float) -> list[Msg]:
        if self._not_from_gcs(msg):
            return []
        stats = self.stats
        stats.ellipses += 1
        if stats.ellipse_first_s is None:
            stats.ellipse_first_s = now_s
        stats.ellipse_last_s = now_s
        reason = self.vehicle.on_ellipse(msg, now_s)
        if reason:  # only an ellipse in use refreshes the loss timer
            detail = f"FORMATION_ELLIPSE seq {msg.seq}: {reason}"
            self.port.drop(f"FORMATION_ELLIPSE: {reason}", detail, warn=reason not in _BENIGN)
            return []
        self.modes.note(modes.EllipseReceived(), now_s)
        return []

    def _on_vision(self, msg: Msg, now_s: float) -> list[Msg]:
        if self._not_from_gcs(msg):
            return []
        reason = self.vehicle.on_vision_pose(msg, now_s)
        if reason:
            cause = f"{msg.get_type()}: {reason}"
            self.port.drop(cause, cause, warn=reason not in _BENIGN)
        return []

    def _on_neighbour(self, msg: Msg, now_s: float) -> list[Msg]:
        if msg.get_srcSystem() != self.sysid:
            reason = self.vehicle.on_neighbour_state(msg, now_s)
            if reason:
                self.port.drop(
                    f"FORMATION_NEIGHBOUR_STATE: {reason}",
                    f"FORMATION_NEIGHBOUR_STATE from {msg.get_srcSystem()}: {reason}",
                    warn=reason not in _BENIGN,
                )
        return []

    def _on_setup_signing(self, msg: Msg, now_s: float) -> list[Msg]:
        out = self.signing.on_setup(msg, self.modes.state.armed)
        self.port.signing = self.signing.state
        self._signing_stream()
        return out

    def _signing_stream(self) -> None:
        """FORMATION_SIGNING_STATUS at 1 Hz while the FC has a key (or is locked)."""
        on = self.signing.keyed or self.signing.locked
        self.telemetry.set_default_rate(SIGNING_STATUS, 1.0 if on else 0.0)

    # ---------------------------------------------------------------- geodetic origin

    def set_global_origin(
        self, latitude_deg: float, longitude_deg: float, altitude_m: float, now_s: float
    ) -> str:
        """Move the hall's geodetic origin: "" if set, else why not (armed: the position
        would jump in flight; or a value outside the projection's range). GPS_GLOBAL_ORIGIN
        goes out either way (the spec: "irrespective of whether the origin is changed"), and
        HOME_POSITION too when it moved. Not persisted (as PX4's EKF origin)."""
        self.telemetry.request_once(tm.GPS_GLOBAL_ORIGIN)
        if self.modes.state.armed:
            return "armed (the origin is set on the ground, disarmed)"
        try:
            origin = GeodeticOrigin(latitude_deg, longitude_deg, altitude_m)
        except GeodeticError as exc:
            return str(exc)
        if origin != self.geodetic_origin:
            self.geodetic_origin = origin
            self.telemetry.request_once(tm.HOME_POSITION)
            log.info("FC %d: geodetic origin now %s", self.sysid, origin)
        return ""

    def _on_set_gps_global_origin(self, msg: Msg, now_s: float) -> list[Msg]:
        """SET_GPS_GLOBAL_ORIGIN (legacy; no ACK exists): degE7 and mm, for this system only
        (as PX4); a refusal is a STATUSTEXT."""
        if msg.target_system != self.sysid:
            self.port.drop(
                "SET_GPS_GLOBAL_ORIGIN: not for this system",
                f"SET_GPS_GLOBAL_ORIGIN for system {msg.target_system}",
                warn=False,
            )
            return []
        reason = self.set_global_origin(
            msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0, now_s
        )
        if reason:
            log.warning("SET_GPS_GLOBAL_ORIGIN refused: %s", reason)
            return list(statustext(f"Origin not set: {reason}"))
        return []

    # ---------------------------------------------------------------- parameters

    def _on_param_change(self, name: str, value: float) -> None:
        if name in MODE_PARAMS:
            self.modes.set_param(name, value)
        elif name in RUNNER_PARAMS:
            self.mission_runner.set_param(name, value)
        elif name == "TKO_ALT":
            self._default_takeoff_alt = value
        elif name == "MAV_GCS_SYSID":
            self._gcs_sysid = int(value)
        elif name == "SR_STATUS_HZ":
            self.telemetry.set_default_rate(tm.FORMATION_STATUS, value)
        elif name == "SR_POS_HZ":
            self.telemetry.set_default_rate(tm.ATTITUDE, value)
            self.telemetry.set_default_rate(tm.LOCAL_POSITION_NED, value)
        self.vehicle.on_param_change(name, value)

    def set_params(self, values: Mapping[str, float]) -> tuple[str, list[Msg]]:
        """Set several parameters all-or-nothing; echo PARAM_VALUE for each."""
        definitions = {p.name: p for p in self._param_table}
        for name, value in values.items():
            try:
                definitions[name].validate(value)
            except (KeyError, ValueError) as exc:
                return str(exc), []
        echoes: list[Msg] = []
        for name, value in values.items():
            reason = self.params.set_value(name, value)
            if reason:
                return reason, echoes
            echoes.append(self.params.value_message(self.params.index_of(name)))
        return "", echoes

    # ---------------------------------------------------------------- FlightControl

    def estimator_healthy(self, now_s: float) -> bool:
        return self.vehicle.sensor_health(now_s).estimator_ok

    def altitude_m(self, now_s: float) -> float:
        return self.vehicle.state(now_s).position_m[2]

    def default_takeoff_alt_m(self) -> float:
        return self._default_takeoff_alt

    def mission_items(self) -> tuple[MissionItem, ...]:
        return self.missions.items

    def reposition(
        self, target_m: tuple[float, float, float], speed_mps: float, now_s: float
    ) -> VehicleReply:
        """DO_REPOSITION in HOLD: fly there, then hold (the mission runner)."""
        return self.mission_runner.reposition(target_m, speed_mps, now_s)

    def change_speed(self, speed_mps: float) -> str:
        """DO_CHANGE_SPEED on the flying mission; "" if applied, else why not."""
        return self.mission_runner.change_speed(speed_mps)

    def waypoint_speed_mps(self) -> float:
        return self.mission_runner.config.speed_mps

    def vehicle_position_m(self, now_s: float) -> tuple[float, float, float]:
        return self.vehicle.state(now_s).position_m

    def frame_reference(self) -> FrameReference:
        """What mission positions resolve against: the geodetic origin and home."""
        return FrameReference(self.geodetic_origin, self.home_m)

    def set_mission_current(self, seq: int, now_s: float) -> Msg | None:
        if not self.missions.set_current(seq):
            return None
        self._now_s = now_s
        self.modes.mission_changed(now_s)
        return self.missions.mission_current()

    def build_message(self, msg_id: int, now_s: float) -> Msg | None:
        """The message ``msg_id`` now, or None (``FcMessages.build``)."""
        return self.messages.build(msg_id, now_s)

    def set_message_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        return self.telemetry.set_message_interval(msg_id, interval_us, now_s)

    def message_interval_us(self, msg_id: int) -> int:
        return self.telemetry.message_interval_us(msg_id)
