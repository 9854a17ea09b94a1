"""Vehicle side of the MAVLink command protocol (sans-IO): COMMAND_LONG and COMMAND_INT.

``CommandService`` is generic: a dispatch table command id -> handler, a COMMAND_ACK for
every command (MAV_RESULT_UNSUPPORTED when there is no handler, FAILED when a handler
raises), long-running commands (ACK IN_PROGRESS with a progress percentage, repeated every
``progress_period_s``, then the final ACK) and idempotent retransmissions: a COMMAND_LONG
with ``confirmation > 0`` identical to one from the same sender within
``retransmit_window_s`` is answered with the recorded ACK (and follow-up messages) without
executing it again. COMMAND_INT has no confirmation field, so only the long-running rule
de-duplicates it: while a command runs, the same command is answered with IN_PROGRESS
(different parameters: TEMPORARILY_REJECTED).

Before a handler runs, the command's parameters are checked against its envelope
(``firmware_model.mavlink.envelope.COMMAND_ENVELOPES``: the one range rule per command);
a command outside it is DENIED with a STATUSTEXT naming the parameter, logged once per
command and parameter, and never reaches its handler.

``FcCommands`` holds the flight controller's handlers; it drives the FC through the
:class:`FlightControl` protocol (implemented by the endpoint).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Protocol

from firmware_model import modes
from firmware_model.fc import vehicle_modes
from firmware_model.fc.interface import VehicleReply
from firmware_model.fc.statustext import statustext
from firmware_model.geodesy import GeodeticError
from firmware_model.mavlink import Message, dialect
from firmware_model.mavlink.envelope import check_command
from firmware_model.mission import (
    HERE,
    POSITION_FRAMES,
    FrameReference,
    MissionItem,
    check_change_speed,
    check_world_point,
    item_target_world,
    slot_failsafe_action,
    takeoff_altitude,
)
from firmware_model.modes import FlightMode, Phase
from firmware_model.warn_once import WarnOnce

log = logging.getLogger(__name__)

Msg = Message
R = dialect  # MAV_RESULT_* constants


@dataclass(frozen=True)
class CommandRequest:
    """A command, normalised from COMMAND_LONG or COMMAND_INT (x, y as raw numbers)."""

    command: int
    params: tuple[float, ...]
    """The seven parameters."""
    source: tuple[int, int]
    confirmation: int = 0
    frame: int | None = None
    """COMMAND_INT frame; None for COMMAND_LONG."""

    @classmethod
    def from_message(cls, msg: Msg) -> CommandRequest:
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "COMMAND_INT":
            fields = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
            return cls(int(msg.command), tuple(float(p) for p in fields), source, 0, msg.frame)
        params = tuple(float(getattr(msg, f"param{i}")) for i in range(1, 8))
        return cls(int(msg.command), params, source, int(msg.confirmation))

    def param(self, index: int) -> float:
        """Parameter ``index`` (1-7)."""
        return self.params[index - 1]


@dataclass(frozen=True)
class Progress:
    """What a long-running command's monitor reports."""

    finished: bool
    result: int = R.MAV_RESULT_ACCEPTED
    percent: int = 255
    """0-100, 255 unknown."""


Monitor = Callable[[float], Progress]


@dataclass(frozen=True)
class CommandOutcome:
    """A handler's answer."""

    result: int
    reason: str = ""
    follow_up: tuple[Msg, ...] = ()
    """Messages sent right after the ACK (e.g. the requested message)."""
    monitor: Monitor | None = None
    """Set for long-running commands: ACK IN_PROGRESS until the monitor reports finished."""
    percent: int = 0


Handler = Callable[[CommandRequest, float], CommandOutcome]


@dataclass
class _Record:
    params: tuple[float, ...]
    time_s: float
    messages: list[Msg]


@dataclass
class _LongOp:
    request: CommandRequest
    monitor: Monitor
    last_report_s: float
    percent: int = 0
    extra: list[Msg] = field(default_factory=list)


def _ack(request: CommandRequest, result: int, percent: int = 0) -> Msg:
    return dialect.MAVLink_command_ack_message(
        request.command, result, percent, 0, request.source[0], request.source[1]
    )


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


class CommandService:
    """Dispatch, acknowledgement, long-running commands and retransmission handling."""

    def __init__(
        self,
        handlers: Mapping[int, Handler],
        *,
        retransmit_window_s: float = 3.0,
        progress_period_s: float = 0.5,
    ) -> None:
        self._handlers = dict(handlers)
        self.retransmit_window_s = retransmit_window_s
        self.progress_period_s = progress_period_s
        self._records: dict[tuple[tuple[int, int], int], _Record] = {}
        self._ops: dict[int, _LongOp] = {}
        self.executed = 0
        """Handler invocations (retransmissions answered from the record are not counted)."""
        self.out_of_envelope = WarnOnce(log)
        """Commands DENIED for a parameter outside the envelope, by ``COMMAND.param<i>``."""
        self.handler_errors = WarnOnce(log)
        """Handlers that raised (ACK FAILED), by command id."""

    @property
    def supported(self) -> frozenset[int]:
        return frozenset(self._handlers)

    def in_progress(self, command: int) -> bool:
        return command in self._ops

    def handle(self, msg: Msg, now_s: float) -> list[Msg]:
        """COMMAND_LONG / COMMAND_INT addressed to this FC -> ACK (+ follow-ups)."""
        request = CommandRequest.from_message(msg)
        self._prune(now_s)
        op = self._ops.get(request.command)
        if op is not None:
            if _same(op.request.params, request.params):
                return [_ack(request, R.MAV_RESULT_IN_PROGRESS, op.percent)]
            return [_ack(request, R.MAV_RESULT_TEMPORARILY_REJECTED)]
        key = (request.source, request.command)
        record = self._records.get(key)
        if request.confirmation > 0 and record and _same(record.params, request.params):
            log.debug("command %d retransmission: re-acknowledged", request.command)
            return list(record.messages)
        outcome = self._execute(request, now_s)
        if outcome.monitor is not None:
            self._ops[request.command] = _LongOp(request, outcome.monitor, now_s, outcome.percent)
            messages = [_ack(request, R.MAV_RESULT_IN_PROGRESS, outcome.percent)]
        else:
            messages = [_ack(request, outcome.result)]
        messages.extend(outcome.follow_up)
        self._records[key] = _Record(request.params, now_s, messages)
        return list(messages)

    def tick(self, now_s: float) -> list[Msg]:
        """Progress reports and final ACKs of long-running commands."""
        out: list[Msg] = []
        if not self._ops:
            return out
        for command, op in list(self._ops.items()):
            progress = op.monitor(now_s)
            if progress.finished:
                del self._ops[command]
                final = _ack(op.request, progress.result, 100 if progress.result == 0 else 0)
                self._records[(op.request.source, command)] = _Record(
                    op.request.params, now_s, [final]
                )
                out.append(final)
            elif now_s - op.last_report_s >= self.progress_period_s:
                op.percent = progress.percent
                op.last_report_s = now_s
                out.append(_ack(op.request, R.MAV_RESULT_IN_PROGRESS, progress.percent))
            else:
                op.percent = progress.percent
        return out

    def reset(self) -> None:
        """Forget records and running commands (reboot)."""
        self._records.clear()
        self._ops.clear()

    def _execute(self, request: CommandRequest, now_s: float) -> CommandOutcome:
        handler = self._handlers.get(request.command)
        if handler is None:
            reason = f"command {_command_name(request.command)} unsupported"
            log.info(reason)
            return CommandOutcome(
                R.MAV_RESULT_UNSUPPORTED, reason, follow_up=statustext(reason, INFO)
            )
        violation = check_command(request.command, request.params)
        if violation is not None:
            self.out_of_envelope.warn(violation.cause, "command denied: %s", violation.detail)
            return CommandOutcome(
                R.MAV_RESULT_DENIED, violation.detail, follow_up=statustext(violation.detail)
            )
        self.executed += 1
        try:
            return handler(request, now_s)
        except Exception as exc:  # logged once per command (the traceback at DEBUG)
            self.handler_errors.warn(request.command, "command %d failed: %r", request.command, exc)
            log.debug("command %d handler failed", request.command, exc_info=True)
            return CommandOutcome(R.MAV_RESULT_FAILED, "internal error")

    def _prune(self, now_s: float) -> None:
        stale = [k for k, r in self._records.items() if now_s - r.time_s > self.retransmit_window_s]
        for key in stale:
            del self._records[key]


# ---------------------------------------------------------------- FC handlers


class FlightControl(Protocol):
    """What the FC command handlers need from the endpoint."""

    @property
    def mode_state(self) -> modes.ModeState: ...

    def apply_mode_event(self, event: modes.ModeEvent, now_s: float) -> modes.Outcome:
        """Run the mode machine (and the vehicle request); commit only if accepted."""
        ...

    def estimator_healthy(self, now_s: float) -> bool: ...

    def altitude_m(self, now_s: float) -> float: ...

    def default_takeoff_alt_m(self) -> float: ...

    def mission_items(self) -> tuple[MissionItem, ...]: ...

    def frame_reference(self) -> FrameReference: ...

    def reposition(
        self, target_m: tuple[float, float, float], speed_mps: float, now_s: float
    ) -> VehicleReply:
        """Fly to ``target_m`` in HOLD, then hold there."""
        ...

    def change_speed(self, speed_mps: float) -> str:
        """DO_CHANGE_SPEED on the flying mission; "" if applied, else why not."""
        ...

    def waypoint_speed_mps(self) -> float:
        """WPN_SPEED."""
        ...

    def vehicle_position_m(self, now_s: float) -> tuple[float, float, float]:
        """The vehicle's estimated position, world frame."""
        ...

    def set_mission_current(self, seq: int, now_s: float) -> Msg | None:
        """Make ``seq`` current; the MISSION_CURRENT to send, or None if out of range."""
        ...

    def build_message(self, msg_id: int, now_s: float) -> Msg | None:
        """The message ``msg_id`` now, or None if this FC cannot produce it."""
        ...

    def set_message_interval(self, msg_id: int, interval_us: float, now_s: float) -> bool: ...

    def message_interval_us(self, msg_id: int) -> int: ...

    def set_params(self, values: Mapping[str, float]) -> tuple[str, list[Msg]]:
        """Validate all, then set all; ("", PARAM_VALUEs) or (reason, [])."""
        ...

    def request_reboot(self) -> None:
        """Reboot once the current replies are out."""
        ...

    def set_global_origin(
        self, latitude_deg: float, longitude_deg: float, altitude_m: float, now_s: float
    ) -> str:
        """Move the hall's geodetic origin (disarmed only); "" or why not. GPS_GLOBAL_ORIGIN
        is sent either way."""
        ...


INFO = dialect.MAV_SEVERITY_INFO


def _command_name(command: int) -> str:
    """``MAV_CMD_NAV_WAYPOINT (16)``, or the number alone for an id the dialect lacks."""
    entry = dialect.enums["MAV_CMD"].get(command)
    return f"{entry.name} ({command})" if entry is not None else str(command)


def _from_mode(outcome: modes.Outcome, what: str) -> CommandOutcome:
    if outcome.accepted:
        return CommandOutcome(R.MAV_RESULT_ACCEPTED)
    result = R.MAV_RESULT_TEMPORARILY_REJECTED if outcome.temporary else R.MAV_RESULT_DENIED
    return _rejected(result, f"{what}: {outcome.reason}")


def _rejected(result: int, reason: str) -> CommandOutcome:
    log.warning(reason)
    return CommandOutcome(result, reason, follow_up=statustext(reason))


def _valid_alt(value: float) -> bool:
    return math.isfinite(value) and value > 0


class FcCommands:
    """The FC's command handlers, as a table for :class:`CommandService`."""

    def __init__(self, fc: FlightControl) -> None:
        self._fc = fc

    def table(self) -> dict[int, Handler]:
        return {
            dialect.MAV_CMD_COMPONENT_ARM_DISARM: self.arm_disarm,
            dialect.MAV_CMD_NAV_TAKEOFF: self.takeoff,
            dialect.MAV_CMD_NAV_LAND: self.land,
            dialect.MAV_CMD_NAV_RETURN_TO_LAUNCH: self.return_to_launch,
            dialect.MAV_CMD_NAV_LOITER_UNLIM: self.loiter_unlimited,
            dialect.MAV_CMD_DO_PAUSE_CONTINUE: self.pause_continue,
            dialect.MAV_CMD_MISSION_START: self.mission_start,
            dialect.MAV_CMD_DO_SET_MODE: self.set_mode,
            dialect.MAV_CMD_DO_SET_STANDARD_MODE: self.set_standard_mode,
            dialect.MAV_CMD_DO_SET_MISSION_CURRENT: self.set_mission_current,
            dialect.MAV_CMD_DO_FORMATION_SLOT: self.formation_slot,
            dialect.MAV_CMD_DO_CHANGE_SPEED: self.change_speed,
            dialect.MAV_CMD_DO_REPOSITION: self.reposition,
            dialect.MAV_CMD_REQUEST_MESSAGE: self.request_message,
            dialect.MAV_CMD_SET_MESSAGE_INTERVAL: self.set_message_interval,
            dialect.MAV_CMD_GET_MESSAGE_INTERVAL: self.get_message_interval,
            dialect.MAV_CMD_GET_HOME_POSITION: self._send(dialect.MAVLINK_MSG_ID_HOME_POSITION),
            dialect.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._send(
                dialect.MAVLINK_MSG_ID_AUTOPILOT_VERSION
            ),
            dialect.MAV_CMD_REQUEST_PROTOCOL_VERSION: self._send(300),
            dialect.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: self.reboot,
            dialect.MAV_CMD_DO_SET_GLOBAL_ORIGIN: self.set_global_origin,
        }

    # ---- flight

    def _mission_alt(self) -> float:
        alt = takeoff_altitude(self._fc.mission_items(), self._fc.frame_reference())
        return alt if alt is not None and _valid_alt(alt) else self._fc.default_takeoff_alt_m()

    def _mission_action(self) -> modes.FailsafeAction | None:
        action = slot_failsafe_action(self._fc.mission_items())
        return None if action is None else modes.FailsafeAction(action)

    def arm_disarm(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        if req.param(1) == 1.0:  # (the envelope: 0 or 1)
            event: modes.ModeEvent = modes.Arm(self._fc.estimator_healthy(now_s))
            what = "arming denied"
        else:
            event = modes.Disarm(force=req.param(2) == modes.FORCE_DISARM_MAGIC)
            what = "disarming denied"
        return _from_mode(self._fc.apply_mode_event(event, now_s), what)

    def takeoff(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        target = req.param(7)
        if not target > 0:  # (the envelope: NaN or finite up to 500 m)
            target = self._fc.default_takeoff_alt_m()
        outcome = self._fc.apply_mode_event(modes.Takeoff(target), now_s)
        if not outcome.accepted:
            return _from_mode(outcome, "takeoff denied")
        start = self._fc.altitude_m(now_s)
        fc = self._fc

        def monitor(t: float) -> Progress:
            state = fc.mode_state
            climbing = state.mode is Phase.TAKEOFF or (
                state.mode is Phase.FAILSAFE and modes.behaviour(state) is modes.Behaviour.CLIMB
            )
            if climbing:
                span = max(target - start, 1e-6)
                percent = (fc.altitude_m(t) - start) / span * 100
                return Progress(False, percent=int(min(99, max(0, percent))))
            if state.mode in (Phase.HOLD, Phase.FORMATION, Phase.MISSION):
                return Progress(True, R.MAV_RESULT_ACCEPTED)
            return Progress(True, R.MAV_RESULT_FAILED)

        return CommandOutcome(R.MAV_RESULT_IN_PROGRESS, monitor=monitor)

    def land(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        outcome = self._fc.apply_mode_event(modes.Land(), now_s)
        if not outcome.accepted:
            return _from_mode(outcome, "land denied")
        start = max(self._fc.altitude_m(now_s), 1e-6)
        fc = self._fc

        def monitor(t: float) -> Progress:
            state = fc.mode_state
            if state.mode is Phase.STANDBY:
                return Progress(True, R.MAV_RESULT_ACCEPTED)
            if modes.behaviour(state) is modes.Behaviour.LAND:
                percent = (1.0 - fc.altitude_m(t) / start) * 100
                return Progress(False, percent=int(min(99, max(0, percent))))
            return Progress(True, R.MAV_RESULT_FAILED)

        return CommandOutcome(R.MAV_RESULT_IN_PROGRESS, monitor=monitor)

    def mission_start(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        items = self._fc.mission_items()
        first = req.param(1)  # (the envelope: NaN or an item number)
        if items and first > 0:
            if self._fc.set_mission_current(int(first), now_s) is None:
                return _rejected(R.MAV_RESULT_DENIED, f"mission start: no item {int(first)}")
        elif items:
            self._fc.set_mission_current(0, now_s)
        event = modes.StartMission(self._mission_alt(), self._mission_action())
        return _from_mode(self._fc.apply_mode_event(event, now_s), "mission start denied")

    def set_mode(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """DO_SET_MODE (and legacy SET_MODE): the custom mode in its full or PX4 split
        encoding (``vehicle_modes.decode_custom_mode``); anything else DENIED."""
        sub = req.param(3)  # (the envelope: integers; NaN sub mode = none)
        mode = vehicle_modes.decode_custom_mode(
            int(req.param(1)), int(req.param(2)), 0 if math.isnan(sub) else int(sub)
        )
        if isinstance(mode, str):
            return _rejected(R.MAV_RESULT_DENIED, f"Mode denied: {mode}")
        return self._set_flight_mode(mode, now_s)

    def set_standard_mode(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """DO_SET_STANDARD_MODE: a standard mode the vehicle has; else FAILED (the spec)."""
        mode = vehicle_modes.decode_standard_mode(int(req.param(1)))
        if isinstance(mode, str):
            return _rejected(R.MAV_RESULT_FAILED, f"Mode denied: {mode}")
        return self._set_flight_mode(mode, now_s)

    def _set_flight_mode(self, mode: FlightMode, now_s: float) -> CommandOutcome:
        if mode is FlightMode.TAKEOFF:
            altitude = self._fc.default_takeoff_alt_m()
        else:
            altitude = self._mission_alt()
        event = modes.SetMode(mode, altitude, self._mission_action())
        return _from_mode(self._fc.apply_mode_event(event, now_s), f"Mode {mode.name} denied")

    def return_to_launch(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """NAV_RETURN_TO_LAUNCH: RTL mode (no parameters)."""
        event = modes.SetMode(FlightMode.RTL, 0.0)
        return _from_mode(self._fc.apply_mode_event(event, now_s), "RTL denied")

    def loiter_unlimited(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """NAV_LOITER_UNLIM at the current position (params 5-7 zero or NaN): HOLD. A loiter
        elsewhere needs a flight to the point, which HOLD does not do: DENIED."""
        if any(v == v and v != 0 for v in req.params[4:7]):
            return _rejected(R.MAV_RESULT_DENIED, "loiter denied: only here (x, y, z 0 or NaN)")
        if not self._fc.mode_state.airborne:
            return _rejected(R.MAV_RESULT_DENIED, "loiter denied: not airborne")
        event = modes.SetMode(FlightMode.HOLD, 0.0)
        return _from_mode(self._fc.apply_mode_event(event, now_s), "loiter denied")

    def pause_continue(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """DO_PAUSE_CONTINUE: 0 pauses a flying mission or formation (HOLD), 1 continues
        it (MISSION from HOLD, as PX4)."""
        shown = modes.flight_mode(self._fc.mode_state)
        if req.param(1) == 0:  # (the envelope: 0 or 1)
            if shown not in (FlightMode.MISSION, FlightMode.FORMATION):
                return _rejected(R.MAV_RESULT_DENIED, f"pause denied: {shown.name}, no mission")
            return self._set_flight_mode(FlightMode.HOLD, now_s)
        state = self._fc.mode_state
        if shown is not FlightMode.MISSION and not (shown is FlightMode.HOLD and state.airborne):
            return _rejected(R.MAV_RESULT_DENIED, f"continue denied: {shown.name}, not paused")
        return self._set_flight_mode(FlightMode.MISSION, now_s)

    def change_speed(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """DO_CHANGE_SPEED: the speed of a flying mission's waypoint legs (p1 0/1 alike, p2
        m/s, -1 no change, -2 WPN_SPEED; p3 -1/-2/NaN); denied elsewhere."""
        invalid = (R.MAV_RESULT_DENIED,) * 3
        check = check_change_speed(req.param(1), req.param(2), req.param(3), invalid)
        if not check.ok:
            return _rejected(R.MAV_RESULT_DENIED, f"change speed denied: {check.reason}")
        if req.param(2) == -1.0:
            return CommandOutcome(R.MAV_RESULT_ACCEPTED)  # no change
        reason = self._fc.change_speed(req.param(2))
        if reason:
            return _rejected(R.MAV_RESULT_DENIED, f"change speed denied: {reason}")
        return CommandOutcome(R.MAV_RESULT_ACCEPTED)

    def reposition(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """DO_REPOSITION: fly to a point and hold there (mode HOLD). p1 speed (-1/NaN:
        WPN_SPEED), p2 bit CHANGE_MODE (else only in HOLD), p4 yaw NaN only; COMMAND_INT:
        x, y, z by its frame (INT32_MAX: keep), COMMAND_LONG: p5/p6 latitude/longitude
        degrees (NaN, or both 0: keep), p7 m AMSL (NaN: keep)."""
        state = self._fc.mode_state
        if not state.airborne:
            return _rejected(R.MAV_RESULT_DENIED, "reposition denied: not airborne")
        speed = req.param(1)
        if math.isnan(speed) or speed == -1.0:
            speed = self._fc.waypoint_speed_mps()
        check = check_change_speed(1.0, speed, -1.0, (R.MAV_RESULT_DENIED,) * 3)
        if not check.ok:
            return _rejected(R.MAV_RESULT_DENIED, f"reposition denied: {check.reason}")
        if not math.isnan(req.param(4)):
            reason = f"reposition denied: yaw {req.param(4):g}: only NaN (no yaw in place)"
            return _rejected(R.MAV_RESULT_DENIED, reason)
        change_mode = int(req.param(2)) & dialect.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if not change_mode and modes.flight_mode(state) is not FlightMode.HOLD:
            reason = "reposition denied: not in HOLD (set MAV_DO_REPOSITION_FLAGS_CHANGE_MODE)"
            return _rejected(R.MAV_RESULT_DENIED, reason)
        target = self._reposition_target(req, now_s)
        if isinstance(target, str):
            return _rejected(R.MAV_RESULT_DENIED, f"reposition denied: {target}")
        if modes.flight_mode(state) is not FlightMode.HOLD:
            outcome = self._fc.apply_mode_event(modes.SetMode(FlightMode.HOLD, 0.0), now_s)
            if not outcome.accepted:
                return _from_mode(outcome, "reposition denied")
        reply = self._fc.reposition(target, speed, now_s)
        if not reply.accepted:
            return _rejected(R.MAV_RESULT_DENIED, f"reposition denied: {reply.reason}")
        return CommandOutcome(R.MAV_RESULT_ACCEPTED)

    def _reposition_target(
        self, req: CommandRequest, now_s: float
    ) -> tuple[float, float, float] | str:
        """The world target of a DO_REPOSITION, or why it cannot be flown."""
        x, y, z = req.param(5), req.param(6), req.param(7)
        if req.frame is None:  # COMMAND_LONG: degrees, m AMSL
            keep_xy = math.isnan(x) or math.isnan(y) or (x == 0.0 and y == 0.0)
            if not keep_xy and not (abs(x) <= 90.0 and abs(y) <= 180.0):
                return f"latitude {x:g} / longitude {y:g} outside the globe"
            frame = dialect.MAV_FRAME_GLOBAL
            xi, yi = (HERE, HERE) if keep_xy else (round(x * 1e7), round(y * 1e7))
        elif req.frame in POSITION_FRAMES:
            frame, xi, yi = req.frame, int(x), int(y)
        else:
            return f"frame {req.frame} not supported"
        ref = self._fc.frame_reference()
        item = MissionItem(0, dialect.MAV_CMD_NAV_WAYPOINT, frame, x=xi, y=yi, z=0.0)
        if not math.isnan(z):
            item = replace(item, z=z)
        try:
            target = item_target_world(item, ref)
        except GeodeticError as exc:
            return str(exc)
        here = self._fc.vehicle_position_m(now_s)
        east, north = target.xy_m if target.xy_m is not None else here[:2]
        altitude = here[2] if math.isnan(z) else target.z_m
        check = check_world_point(east, north, altitude, ref)
        return (east, north, altitude) if check.ok else check.reason

    def set_mission_current(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        seq = int(req.param(1))  # (the envelope: -1 or an item number)
        if seq == -1:
            return CommandOutcome(R.MAV_RESULT_ACCEPTED)
        current = self._fc.set_mission_current(seq, now_s)
        if current is None:
            return _rejected(R.MAV_RESULT_DENIED, f"set mission current: no item {seq}")
        return CommandOutcome(R.MAV_RESULT_ACCEPTED, follow_up=(current,))

    def formation_slot(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        names = ("FORM_LANE", "FORM_SLOT", "FORM_DIR", "FS_ACTION")
        values = {
            n: req.param(i + 1) for i, n in enumerate(names) if not math.isnan(req.param(i + 1))
        }
        reason, echoes = self._fc.set_params(values)
        if reason:
            return _rejected(R.MAV_RESULT_DENIED, f"formation slot: {reason}")
        return CommandOutcome(R.MAV_RESULT_ACCEPTED, follow_up=tuple(echoes))

    # ---- messages

    def _send(self, msg_id: int) -> Handler:
        def handler(req: CommandRequest, now_s: float) -> CommandOutcome:
            msg = self._fc.build_message(msg_id, now_s)
            if msg is None:
                return CommandOutcome(R.MAV_RESULT_FAILED, f"message {msg_id} unavailable")
            return CommandOutcome(R.MAV_RESULT_ACCEPTED, follow_up=(msg,))

        return handler

    def request_message(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        msg_id = int(req.param(1))  # (the envelope: a message id)
        if msg_id == dialect.MAVLINK_MSG_ID_AVAILABLE_MODES:
            return self._available_modes(req.param(2))
        msg = self._fc.build_message(msg_id, now_s)
        if msg is None:
            return CommandOutcome(R.MAV_RESULT_DENIED, f"message {msg_id} not available")
        return CommandOutcome(R.MAV_RESULT_ACCEPTED, follow_up=(msg,))

    def _available_modes(self, index: float) -> CommandOutcome:
        """REQUEST_MESSAGE(AVAILABLE_MODES): param2 0 = all, k = the k-th (1-based)."""
        count = len(vehicle_modes.MODE_TABLE)
        if index == 0:
            every = tuple(vehicle_modes.available_modes(k) for k in range(1, count + 1))
            return CommandOutcome(R.MAV_RESULT_ACCEPTED, follow_up=every)
        if not (1 <= index <= count and index == int(index)):  # (False for NaN, inf)
            reason = f"AVAILABLE_MODES: no mode index {index:g} (1-{count})"
            return _rejected(R.MAV_RESULT_DENIED, reason)
        message = vehicle_modes.available_modes(int(index))
        return CommandOutcome(R.MAV_RESULT_ACCEPTED, follow_up=(message,))

    def set_message_interval(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        msg_id = int(req.param(1))  # (the envelope: a message id, an int32 interval)
        if not self._fc.set_message_interval(msg_id, req.param(2), now_s):
            return CommandOutcome(R.MAV_RESULT_DENIED, f"cannot stream message {msg_id}")
        return CommandOutcome(R.MAV_RESULT_ACCEPTED)

    def get_message_interval(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        msg_id = int(req.param(1))  # (the envelope: a uint16 message id, as in the reply)
        reply = dialect.MAVLink_message_interval_message(
            msg_id, self._fc.message_interval_us(msg_id)
        )
        return CommandOutcome(R.MAV_RESULT_ACCEPTED, follow_up=(reply,))

    def set_global_origin(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        """MAV_CMD_DO_SET_GLOBAL_ORIGIN: p5/p6 latitude/longitude (COMMAND_INT frame GLOBAL or
        GLOBAL_INT: degE7; COMMAND_LONG: degrees, the spec's assumed frame GLOBAL), p7 m AMSL."""
        lat, lon, alt = req.param(5), req.param(6), req.param(7)
        if req.frame is not None:
            if req.frame not in (dialect.MAV_FRAME_GLOBAL, dialect.MAV_FRAME_GLOBAL_INT):
                reason = f"origin not set: frame {req.frame} is not GLOBAL (0) or GLOBAL_INT (5)"
                return _rejected(R.MAV_RESULT_DENIED, reason)
            lat, lon = lat / 1e7, lon / 1e7
        reason = self._fc.set_global_origin(lat, lon, alt, now_s)
        if reason:
            return _rejected(R.MAV_RESULT_DENIED, f"origin not set: {reason}")
        return CommandOutcome(R.MAV_RESULT_ACCEPTED)

    def reboot(self, req: CommandRequest, now_s: float) -> CommandOutcome:
        action = req.param(1)
        if action == 0:
            return CommandOutcome(R.MAV_RESULT_ACCEPTED)
        if action != 1:
            return _rejected(R.MAV_RESULT_DENIED, f"reboot: param1 {action} not supported")
        if self._fc.mode_state.armed:
            return _rejected(R.MAV_RESULT_DENIED, "reboot denied: disarm first")
        self._fc.request_reboot()
        return CommandOutcome(R.MAV_RESULT_ACCEPTED)
