"""One emulated flight controller's MAVLink endpoint (sans-IO, clock-free).

``FlightControllerEndpoint(sysid, vehicle, flash_dir, boot_s=...)`` owns one pymavlink
MAVLink object (parser and encoder), the mode machine and the parameter, mission, command
and telemetry services. Drive it with bytes and simulated time only::

    fc = FlightControllerEndpoint(2, vehicle, flash_dir, boot_s=0.0)
    replies = fc.handle_datagram(datagram, now_s)   # -> list of encoded MAVLink packets
    packets = fc.tick(now_s)                        # telemetry, retries, mode updates

Parsing never raises: CRC errors, malformed and truncated packets (a partial packet at the
end of a datagram: the bridge writes whole datagrams, so the rest never comes) and unknown
message ids are counted in ``stats`` and dropped. Messages whose ``target_system`` /
``target_component`` is neither 0 (broadcast) nor this FC's are ignored, as are echoes of
this FC's own packets. A message with a field outside its envelope
(``firmware_model.mavlink.envelope``), or one the vehicle finds implausible (a stale
neighbour broadcast, a reordered ellipse), is dropped and counted by cause in
``stats.dropped``, with one warning per cause. Nothing the FC sends can raise: a message
that cannot be built or encoded is counted there too and left out.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

from firmware_model import modes
from firmware_model.mavlink import dialect, encode, make_mav, parse_datagram
from firmware_model.mavlink.envelope import check_message
from firmware_model.mission import MissionItem
from firmware_model.modes import Behaviour, FailsafeAction, FormationMode
from firmware_model.warn_once import WarnOnce
from sitl.fc import telemetry as tm
from sitl.fc.command_service import CommandRequest, CommandService, FcCommands, statustext
from sitl.fc.fc_params import all_params
from sitl.fc.flash import MissionFlash, ParamFlash, mission_file, param_file
from sitl.fc.mission_service import MissionService
from sitl.fc.param_service import ParamService
from sitl.fc.telemetry import BatteryState, FormationStatusData, SensorHealth, VehicleState

__all__ = [
    "BatteryState",
    "EndpointStats",
    "FlightControllerEndpoint",
    "FormationStatusData",
    "SensorHealth",
    "VehicleInterface",
    "VehicleReply",
    "VehicleState",
]

log = logging.getLogger(__name__)

Msg = dialect.MAVLink_message

MODE_CHECK_PERIOD_S = 0.02
"""The mode machine's own checks (altitude reached, landed, timeouts) run at 50 Hz."""
NAVIGATION_CHECK_PERIOD_S = 0.1
"""The vehicle's navigation fault is asked for at 10 Hz while armed (it costs an estimator
health evaluation; the vehicle itself stops steering at once on a non-finite state)."""


@dataclass(frozen=True)
class VehicleReply:
    """The vehicle's answer to a request: accepted, or refused with a reason."""

    accepted: bool = True
    reason: str = ""


class VehicleInterface(Protocol):
    """What the endpoint needs from the vehicle model / formation controller.

    Poses are in the world frame (x east, y north, z up). The ``request_*`` methods are
    called after the mode machine accepted a change; a refusal cancels a commanded change
    (the command is DENIED with the reason) and is logged for automatic ones.
    """

    def state(self, now_s: float) -> VehicleState: ...

    def battery(self, now_s: float) -> BatteryState: ...

    def sensor_health(self, now_s: float) -> SensorHealth: ...

    def formation_status(self, now_s: float) -> FormationStatusData | None: ...

    def request_arm(self, arm: bool, now_s: float) -> VehicleReply: ...

    def request_takeoff(self, altitude_m: float, now_s: float) -> VehicleReply: ...

    def request_land(self, now_s: float) -> VehicleReply: ...

    def request_hold(self, now_s: float) -> VehicleReply: ...

    def request_formation(
        self, mission: Sequence[MissionItem], start_seq: int, now_s: float
    ) -> VehicleReply: ...

    def take_reached_items(self) -> Sequence[int]:
        """Mission items reached since the last call (the executor's MISSION_ITEM_REACHED)."""
        ...

    def take_outbound(self, now_s: float) -> Sequence[Msg]:
        """Messages the vehicle sends itself (e.g. FORMATION_NEIGHBOUR_STATE broadcasts)."""
        ...

    def on_ellipse(self, msg: Msg, now_s: float) -> str:
        """Use a FORMATION_ELLIPSE (inside its envelope); "" if used, else why not (e.g.
        reordered). Only a used one refreshes the ellipse-loss timer."""
        ...

    def on_vision_pose(self, msg: Msg, now_s: float) -> str:
        """A vision fix (inside its envelope) to the estimator; "" unless it is unusable."""
        ...

    def on_neighbour_state(self, msg: Msg, now_s: float) -> str:
        """A neighbour's broadcast (inside its envelope); "" if stored, else why not (not a
        neighbour, stale, outside the receiver's time window, slot beyond the path)."""
        ...

    def navigation_fault(self, now_s: float) -> str:
        """Why the vehicle's state must not be flown on now ("" if it may): the estimator
        diverged, not initialised or dead-reckoning too long, or the guidance output is
        not finite. The FC fails safe on it while armed."""
        ...

    def on_param_change(self, name: str, value: float) -> None:
        """Called for every parameter at boot and for each accepted change."""
        ...

    def on_reboot(self, now_s: float) -> None: ...


class TimeSync:
    """FC-initiated TIMESYNC: a request every ``period_s`` (0 = never), offset from replies.

    ``offset_ns`` is the peer's clock minus the FC's boot clock, from the latest reply
    whose round trip was below ``max_rtt_ns`` (NTP-style midpoint estimate).
    """

    def __init__(self, period_s: float, max_rtt_ns: int = 500_000_000) -> None:
        self.period_s = period_s
        self.max_rtt_ns = max_rtt_ns
        self.offset_ns: int | None = None
        self.rtt_ns: int | None = None
        self._next_s: float | None = None
        self._pending: list[int] = []

    def tick(self, now_s: float, clock_ns: Callable[[float], int]) -> list[Msg]:
        """A request when one is due; ``clock_ns(now_s)`` is the FC's clock (read only then)."""
        if self.period_s <= 0:
            return []
        if self._next_s is None:
            self._next_s = now_s
        if now_s + 1e-9 < self._next_s:
            return []
        self._next_s = max(self._next_s + self.period_s, now_s)
        own_ns = clock_ns(now_s)
        self._pending = [*self._pending[-4:], own_ns]
        return [dialect.MAVLink_timesync_message(0, own_ns)]

    def on_reply(self, tc1: int, ts1: int, own_ns: int) -> None:
        if ts1 not in self._pending:
            return  # a reply to somebody else's request
        self._pending.remove(ts1)
        rtt = own_ns - ts1
        if 0 <= rtt <= self.max_rtt_ns:
            self.rtt_ns = rtt
            self.offset_ns = tc1 - (ts1 + own_ns) // 2


@dataclass
class EndpointStats:
    """Receive/transmit counters."""

    datagrams: int = 0
    bytes_in: int = 0
    messages: int = 0
    crc_errors: int = 0
    malformed: int = 0
    truncated: int = 0
    unknown_ids: int = 0
    other_target: int = 0
    own_echo: int = 0
    unhandled: int = 0
    handler_errors: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    """Messages dropped after parsing, by cause: ``"<MESSAGE>.<field>"`` outside its
    envelope, ``"<MESSAGE>: <reason>"`` refused by the vehicle, ``"encode <MESSAGE>"`` /
    ``"build <MESSAGE>"`` for output that could not be made (bounded: a cause per rule)."""
    messages_out: int = 0
    ellipses: int = 0
    """FORMATION_ELLIPSE packets received, first and last at these simulated times."""
    ellipse_first_s: float | None = None
    ellipse_last_s: float | None = None

    @property
    def ellipse_rate_hz(self) -> float | None:
        """Mean rate of the ellipse packets in simulated time."""
        first, last = self.ellipse_first_s, self.ellipse_last_s
        if first is None or last is None or last <= first:
            return None
        return (self.ellipses - 1) / (last - first)

    @property
    def errors(self) -> int:
        return self.crc_errors + self.malformed + self.truncated

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


_NO_TARGET_CHECK = frozenset({"HEARTBEAT"})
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
        flash_dir: Path | str,
        *,
        boot_s: float = 0.0,
        compid: int = dialect.MAV_COMP_ID_AUTOPILOT1,
        boot_time_s: float = 1.0,
        mission_capacity: int = 500,
        mission_item_timeout_s: float = 0.25,
        mission_retries: int = 5,
        send_param_error: bool = False,
        geodetic_origin: tm.GeodeticOrigin | None = None,
        timesync_period_s: float = 1.0,
        param_defaults: Mapping[str, float] | None = None,
    ) -> None:
        if not 1 <= sysid <= 254:
            raise ValueError(f"system id {sysid} must be 1-254")
        self.sysid = sysid
        self.compid = compid
        self.vehicle = vehicle
        self.flash_dir = Path(flash_dir)
        self.stats = EndpointStats()
        self._warn = WarnOnce(log)
        self.geodetic_origin = geodetic_origin or tm.GeodeticOrigin()
        self._param_table = all_params(param_defaults)
        self.timesync = TimeSync(timesync_period_s)
        self._boot_time_s = boot_time_s
        self._mission_capacity = mission_capacity
        self._mission_item_timeout_s = mission_item_timeout_s
        self._mission_retries = mission_retries
        self._send_param_error = send_param_error
        self._mav = make_mav(sysid, compid)
        self._dispatch: dict[str, Callable[[Msg, float], list[Msg]]] = {
            "HEARTBEAT": self._on_heartbeat,
            "TIMESYNC": self._on_timesync,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "REQUEST_DATA_STREAM": self._on_data_stream,
            "SET_MODE": self._on_set_mode,
            "FORMATION_ELLIPSE": self._on_ellipse,
            "FORMATION_NEIGHBOUR_STATE": self._on_neighbour,
            **dict.fromkeys(_VISION, self._on_vision),
            **dict.fromkeys(_PARAM, self._on_param),
            **dict.fromkeys(_MISSION, self._on_mission),
        }
        self._builders: dict[int, Callable[[float], Msg | None]] = {
            tm.HEARTBEAT: lambda t: tm.heartbeat(self._mode),
            tm.SYS_STATUS: self._sys_status,
            tm.EXTENDED_SYS_STATE: lambda t: tm.extended_sys_state(self._mode),
            tm.ATTITUDE: lambda t: tm.attitude(self.vehicle.state(t), self._boot_ms(t)),
            tm.LOCAL_POSITION_NED: lambda t: tm.local_position_ned(
                self.vehicle.state(t), self._boot_ms(t)
            ),
            tm.HOME_POSITION: lambda t: tm.home_position(
                self._home, self._boot_us(t), self.geodetic_origin
            ),
            tm.FORMATION_STATUS: self._formation_status,
            tm.MISSION_CURRENT: lambda t: self.missions.mission_current(),
            tm.AUTOPILOT_VERSION: lambda t: tm.autopilot_version(self.sysid),
            tm.PROTOCOL_VERSION: lambda t: tm.ProtocolVersionMessage(),
        }
        self.boot_count = 0
        self._boot(boot_s)

    # ---------------------------------------------------------------- boot

    def _boot(self, now_s: float) -> None:
        """Power-on: services from flash, mode machine in BOOT, default telemetry."""
        self.boot_count += 1
        self.boot_s = now_s
        self._reboot_pending = False
        self.timesync = TimeSync(self.timesync.period_s)
        self._mode_config = modes.ModeConfig(boot_time_s=self._boot_time_s)
        self._default_takeoff_alt = 1.5
        self.telemetry = tm.TelemetryScheduler(self._builders, tm.DEFAULT_RATES_HZ)
        self.telemetry.phase = (self.sysid * 0.618034) % 1.0  # FCs do not boot in lockstep
        self.params = ParamService(
            self._param_table,
            ParamFlash(param_file(self.flash_dir, self.sysid), self._param_table),
            self._on_param_change,
            send_param_error=self._send_param_error,
        )
        self.missions = MissionService(
            MissionFlash(mission_file(self.flash_dir, self.sysid), self._mission_capacity),
            capacity=self._mission_capacity,
            item_timeout_s=self._mission_item_timeout_s,
            max_retries=self._mission_retries,
            on_changed=self._on_mission_changed,
        )
        self._fc_commands = FcCommands(self)
        self.commands = CommandService(self._fc_commands.table())
        self._mode = modes.initial_state(now_s)
        self._quiet_for: tuple[modes.ModeState | None, modes.ModeConfig | None] = (None, None)
        self._quiet_until_s = 0.0  # ticks before this cannot change _quiet_for's state
        self._next_mode_check_s = now_s
        self._next_navigation_check_s = now_s
        self._now_s = now_s
        self._home = self.vehicle.state(now_s).position_m
        for name, value in self.params.values.items():
            self._on_param_change(name, value)

    def reboot(self, now_s: float) -> None:
        """Reboot the FC: the vehicle resets, parameters and mission reload from flash."""
        log.info("FC %d rebooting", self.sysid)
        self.vehicle.on_reboot(now_s)
        self._mav = make_mav(self.sysid, self.compid)
        self._boot(now_s)

    def request_reboot(self) -> None:
        self._reboot_pending = True

    # ---------------------------------------------------------------- public I/O

    def handle_datagram(self, data: bytes, now_s: float) -> list[bytes]:
        """Parse one datagram, handle its messages, return the encoded replies."""
        self._now_s = now_s
        self.stats.datagrams += 1
        self.stats.bytes_in += len(data)
        out: list[Msg] = []
        for msg in self._parse(data):
            out.extend(self._handle(msg, now_s))
        packets = self._encode(out) if out else []
        if self._reboot_pending:
            self.reboot(now_s)
        return packets

    def tick(self, now_s: float) -> list[bytes]:
        """Advance to ``now_s``: mode machine, retries, streams, vehicle outbound."""
        self._now_s = now_s
        out: list[Msg] = self._update_mode(now_s)  # (a new list)
        out += self.timesync.tick(now_s, self._own_ns)
        for seq in self.vehicle.take_reached_items():
            out += self.missions.item_reached(int(seq))
        out += self.params.tick(now_s)
        out += self.missions.tick(now_s)
        out += self.commands.tick(now_s)
        for msg_id in self.telemetry.due(now_s):
            msg = self.build_message(msg_id, now_s)
            if msg is not None:
                out.append(msg)
        out += self.vehicle.take_outbound(now_s)
        return self._encode(out) if out else out

    @property
    def mode_state(self) -> modes.ModeState:
        return self._mode

    @property
    def mode_config(self) -> modes.ModeConfig:
        return self._mode_config

    # ---------------------------------------------------------------- parsing

    def _parse(self, data: bytes) -> list[Msg]:
        messages, faults = parse_datagram(self._mav, data)
        stats = self.stats
        stats.crc_errors += faults.crc_errors
        stats.malformed += faults.malformed
        stats.truncated += faults.truncated
        stats.unknown_ids += faults.unknown_ids
        return messages

    def _addressed_to_me(self, msg: Msg) -> bool:
        if msg.get_type() in _NO_TARGET_CHECK:
            return True
        system = getattr(msg, "target_system", 0)
        component = getattr(msg, "target_component", 0)
        return system in (0, self.sysid) and component in (0, self.compid)

    def _handle(self, msg: Msg, now_s: float) -> list[Msg]:
        self.stats.messages += 1
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (self.sysid, self.compid):
            self.stats.own_echo += 1
            return []
        if not self._addressed_to_me(msg):
            self.stats.other_target += 1
            return []
        kind = msg.get_type()
        handler = self._dispatch.get(kind)
        if handler is None:
            self.stats.unhandled += 1
            self._warn.warn(("unhandled", kind), "FC %d: no handler for %s", self.sysid, kind)
            return []
        violation = check_message(msg)
        if violation is not None:
            self._drop(violation.cause, violation.detail)
            return []
        try:
            return handler(msg, now_s)
        except Exception as exc:
            self.stats.handler_errors += 1
            self._warn.warn(
                ("handler", kind), "FC %d: handler for %s failed: %r", self.sysid, kind, exc
            )
            log.debug("FC %d: handler for %s failed", self.sysid, kind, exc_info=True)
            return []

    def _drop(self, cause: str, detail: str, *, warn: bool = True) -> None:
        """Count a dropped message (or output) by cause; warn once per cause (``warn``:
        not for what a lossy link does by itself, duplicates and reordering)."""
        self.stats.dropped[cause] += 1
        if warn:
            self._warn.warn(cause, "FC %d: dropped %s", self.sysid, detail)
        else:
            log.debug("FC %d: dropped %s", self.sysid, detail)

    def _encode(self, messages: Sequence[Msg]) -> list[bytes]:
        """The packets of ``messages``; one that cannot be encoded is counted and left out."""
        packets = []
        for msg in messages:
            try:
                packet = encode(msg, self._mav)
            except Exception as exc:  # a value its field cannot hold: never out of the loop
                self._drop(f"encode {msg.get_type()}", f"{msg.get_type()}, unencodable: {exc}")
                continue
            packets.append(packet)
            self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.messages_out += len(packets)
        return packets

    # ---------------------------------------------------------------- handlers

    def _on_heartbeat(self, msg: Msg, now_s: float) -> list[Msg]:
        if msg.type == dialect.MAV_TYPE_GCS:
            self._mode = modes.transition(
                self._mode, modes.GcsHeartbeat(), self._mode_config, now_s
            ).state
        return []

    def _own_ns(self, now_s: float) -> int:
        """The FC's clock for TIMESYNC: time since boot, ns (the clock of time_boot_ms)."""
        return round((now_s - self.boot_s) * 1e9)

    def _on_timesync(self, msg: Msg, now_s: float) -> list[Msg]:
        if msg.tc1 == 0:  # a request: answer with our clock, echo theirs
            return [dialect.MAVLink_timesync_message(self._own_ns(now_s), msg.ts1)]
        self.timesync.on_reply(msg.tc1, msg.ts1, self._own_ns(now_s))
        return []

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
        stats = self.stats
        stats.ellipses += 1
        if stats.ellipse_first_s is None:
            stats.ellipse_first_s = now_s
        stats.ellipse_last_s = now_s
        reason = self.vehicle.on_ellipse(msg, now_s)
        if reason:  # only an ellipse in use refreshes the loss timer
            detail = f"FORMATION_ELLIPSE seq {msg.seq}: {reason}"
            self._drop(f"FORMATION_ELLIPSE: {reason}", detail, warn=reason not in _BENIGN)
            return []
        self._mode = modes.transition(
            self._mode, modes.EllipseReceived(), self._mode_config, now_s
        ).state
        return []

    def _on_vision(self, msg: Msg, now_s: float) -> list[Msg]:
        reason = self.vehicle.on_vision_pose(msg, now_s)
        if reason:
            cause = f"{msg.get_type()}: {reason}"
            self._drop(cause, cause, warn=reason not in _BENIGN)
        return []

    def _on_neighbour(self, msg: Msg, now_s: float) -> list[Msg]:
        if msg.get_srcSystem() != self.sysid:
            reason = self.vehicle.on_neighbour_state(msg, now_s)
            if reason:
                self._drop(
                    f"FORMATION_NEIGHBOUR_STATE: {reason}",
                    f"FORMATION_NEIGHBOUR_STATE from {msg.get_srcSystem()}: {reason}",
                    warn=reason not in _BENIGN,
                )
        return []

    # ---------------------------------------------------------------- parameters

    def _on_param_change(self, name: str, value: float) -> None:
        cfg = self._mode_config
        if name == "FS_ACTION":
            cfg = replace(cfg, failsafe_action=FailsafeAction(int(value)))
        elif name == "FS_ELL_TIMEOUT":
            cfg = replace(cfg, ellipse_timeout_s=value)
        elif name == "FS_GCS_TIMEOUT":
            cfg = replace(cfg, gcs_timeout_s=value)
        elif name == "LND_DISARM_S":
            cfg = replace(cfg, disarm_delay_s=value)
        elif name == "TKO_ALT":
            self._default_takeoff_alt = value
        elif name == "SR_STATUS_HZ":
            self.telemetry.set_default_rate(tm.FORMATION_STATUS, value)
        elif name == "SR_POS_HZ":
            self.telemetry.set_default_rate(tm.ATTITUDE, value)
            self.telemetry.set_default_rate(tm.LOCAL_POSITION_NED, value)
        self._mode_config = cfg
        self.vehicle.on_param_change(name, value)

    def set_params(self, values: Mapping[str, float]) -> tuple[str, list[Msg]]:
        """Set several parameters all-or-nothing; echo PARAM_VALUE for each."""
        definitions = {p.name: p for p in self._param_table}
        for name, value in values.items():
            try:
                definitions[name].validate(value)
            except (KeyError, ValueError) as exc:
                return str(exc), []
        echoes = []
        for name, value in values.items():
            reason = self.params.set_value(name, value)
            if reason:
                return reason, echoes
            echoes.append(self.params.value_message(self.params.index_of(name)))
        return "", echoes

    # ---------------------------------------------------------------- mode machine

    def _enact(self, old: modes.ModeState, new: modes.ModeState, now_s: float) -> VehicleReply:
        """Ask the vehicle to do what ``new`` requires (nothing if the behaviour is kept)."""
        before, after = modes.behaviour(old), modes.behaviour(new)
        if before is after:
            return VehicleReply()
        v = self.vehicle
        if after is Behaviour.IDLE:
            return v.request_arm(False, now_s)
        if after is Behaviour.GROUND:
            return v.request_arm(True, now_s)
        if after is Behaviour.CLIMB:
            return v.request_takeoff(new.takeoff_alt_m, now_s)
        if after is Behaviour.FORMATION:
            self.missions.restart()
            return v.request_formation(self.missions.items, self.missions.current_seq, now_s)
        if after is Behaviour.HOLD:
            return v.request_hold(now_s)
        return v.request_land(now_s)

    def _commit(self, new: modes.ModeState, now_s: float) -> None:
        old = self._mode
        self._mode = new
        if new.armed and not old.armed:
            self._home = self.vehicle.state(now_s).position_m
            self.telemetry.request_once(tm.HOME_POSITION)
        self.missions.executing = bool(self.missions.items) and (
            modes.behaviour(new) is Behaviour.FORMATION
        )
        if new.mode is not old.mode:
            log.info("FC %d: %s -> %s", self.sysid, old.mode.name, new.mode.name)

    def apply_mode_event(self, event: modes.ModeEvent, now_s: float) -> modes.Outcome:
        """Commanded change: commit only if the mode machine and the vehicle accept it."""
        outcome = modes.transition(self._mode, event, self._mode_config, now_s)
        if not outcome.accepted:
            return outcome
        reply = self._enact(self._mode, outcome.state, now_s)
        if not reply.accepted:
            return modes.Outcome(self._mode, accepted=False, reason=reply.reason)
        self._commit(outcome.state, now_s)
        return outcome

    def _update_mode(self, now_s: float) -> list[Msg]:
        if now_s < self._next_mode_check_s:
            return []
        self._next_mode_check_s = now_s + MODE_CHECK_PERIOD_S
        out = self._check_navigation(now_s)
        state, config = self._mode, self._mode_config
        judged_state, judged_config = self._quiet_for
        if state is not judged_state or config is not judged_config:  # changed: ask again
            self._quiet_for = (state, config)
            self._quiet_until_s = modes.quiet_until_s(state, config, now_s)
        if now_s < self._quiet_until_s:
            return out  # no Tick can change the mode yet (time-driven transitions only)
        vehicle = self.vehicle.state(now_s)
        event = modes.Tick(altitude_m=vehicle.position_m[2], landed=vehicle.landed)
        old = self._mode
        new = modes.transition(old, event, self._mode_config, now_s).state
        if new == old:
            return out
        reply = self._enact(old, new, now_s)
        if not reply.accepted:
            log.warning("FC %d: vehicle refused %s: %s", self.sysid, new.mode.name, reply.reason)
        self._commit(new, now_s)
        if new.mode is FormationMode.FAILSAFE and (
            old.mode is not FormationMode.FAILSAFE or new.failsafe_action is not old.failsafe_action
        ):
            text = f"Failsafe: {new.failsafe_reason} -> {new.failsafe_action.name}"
            log.warning("FC %d: %s", self.sysid, text)
            out.append(statustext(text, dialect.MAV_SEVERITY_CRITICAL))
        return out

    def _check_navigation(self, now_s: float) -> list[Msg]:
        """While armed, hand a change of the vehicle's navigation fault to the mode machine
        (a failsafe cause, modes.NavigationFault) and announce it; [] or one STATUSTEXT."""
        if not self._mode.armed or now_s + 1e-9 < self._next_navigation_check_s:
            return []
        self._next_navigation_check_s = now_s + NAVIGATION_CHECK_PERIOD_S
        fault = self.vehicle.navigation_fault(now_s)
        previous = self._mode.navigation_fault
        if fault == previous:
            return []
        event = modes.NavigationFault(fault)
        self._mode = modes.transition(self._mode, event, self._mode_config, now_s).state
        if fault:
            log.warning("FC %d: navigation fault: %s", self.sysid, fault)
            return [statustext(f"Navigation: {fault}", dialect.MAV_SEVERITY_CRITICAL)]
        log.info("FC %d: navigation fault cleared (%s)", self.sysid, previous)
        return [statustext(f"Navigation OK: {previous} cleared", dialect.MAV_SEVERITY_NOTICE)]

    def _on_mission_changed(self) -> None:
        if modes.behaviour(self._mode) is Behaviour.FORMATION and self.missions.items:
            self.vehicle.request_formation(
                self.missions.items, self.missions.current_seq, self._now_s
            )
        self.missions.executing = bool(self.missions.items) and (
            modes.behaviour(self._mode) is Behaviour.FORMATION
        )

    # ---------------------------------------------------------------- FlightControl

    def estimator_healthy(self, now_s: float) -> bool:
        return self.vehicle.sensor_health(now_s).estimator_ok

    def altitude_m(self, now_s: float) -> float:
        return self.vehicle.state(now_s).position_m[2]

    def default_takeoff_alt_m(self) -> float:
        return self._default_takeoff_alt

    def mission_items(self) -> tuple[MissionItem, ...]:
        return self.missions.items

    def set_mission_current(self, seq: int, now_s: float) -> Msg | None:
        if not self.missions.set_current(seq):
            return None
        self._now_s = now_s
        self._on_mission_changed()
        return self.missions.mission_current()

    def build_message(self, msg_id: int, now_s: float) -> Msg | None:
        """The message ``msg_id`` now; None if the FC has none (or it could not be built,
        which is counted: a builder must never take the FC's loop down)."""
        builder = self._builders.get(msg_id)
        if builder is None:
            return None
        try:
            return builder(now_s)
        except Exception as exc:
            msgtype = dialect.mavlink_map.get(msg_id)
            name = msgtype.msgname if msgtype is not None else str(msg_id)
            self._drop(f"build {name}", f"{name}, not built: {exc!r}")
            return None

    def set_message_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool:
        return self.telemetry.set_message_interval(msg_id, interval_us, now_s)

    def message_interval_us(self, msg_id: int) -> int:
        return self.telemetry.message_interval_us(msg_id)

    # ---------------------------------------------------------------- builders

    def _boot_ms(self, now_s: float) -> int:
        return max(0, int((now_s - self.boot_s) * 1000)) & 0xFFFFFFFF

    def _boot_us(self, now_s: float) -> int:
        return max(0, int((now_s - self.boot_s) * 1e6))

    def _sys_status(self, now_s: float) -> Msg:
        s = self.stats
        total = s.messages + s.errors
        drop = round(s.errors * 10000 / total) if total else 0
        return tm.sys_status(
            self.vehicle.sensor_health(now_s),
            self.vehicle.battery(now_s),
            self._mode.armed,
            drop,
            s.errors,
        )

    def _formation_status(self, now_s: float) -> Msg | None:
        data = self.vehicle.formation_status(now_s)
        if data is None:
            return None
        if self._mode.mode is FormationMode.FAILSAFE:  # whatever the vehicle is flying
            data = data._replace(formation_state=dialect.FORMATION_STATE_FAILSAFE)
        return tm.formation_status(data, self._boot_ms(now_s))
