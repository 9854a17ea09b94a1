"""The flight controller's mode state machine: pure data and one transition function.

``transition(state, event, config, now_s)`` returns an :class:`Outcome` holding the next
:class:`ModeState`, whether the event was accepted and, if not, the reason. Nothing here
keeps time or talks to hardware: the caller passes simulated time and the vehicle's
observations (altitude, landed flag, estimator health) in the events.

Modes (HEARTBEAT.custom_mode, enum FORMATION_MODE of the dialect)::

    BOOT --boot time--> STANDBY --Arm (healthy)--> ARMED --Takeoff / StartMission--> TAKEOFF
    TAKEOFF --altitude reached--> HOLD (or FORMATION when started by StartMission)
    HOLD / TAKEOFF --StartMission / SetMode(FORMATION)--> FORMATION
    airborne --Land / SetMode(LAND)--> LAND --landed + disarm delay--> STANDBY (disarmed)
    airborne --ellipse or GCS heartbeat timeout--> FAILSAFE (action CONTINUE / HOLD / LAND)
    airborne but LAND --navigation fault--> FAILSAFE (action HOLD / LAND; CONTINUE lands)

The ellipse timeout applies in FORMATION only (no other mode uses the ellipse); the GCS
heartbeat timeout applies in every airborne mode except LAND. A timeout <= 0 disables that
failsafe. Timeouts count from the later of the last packet and the mode entry, so entering
FORMATION gives the GCS one full timeout to deliver the first ellipse.

A navigation fault (``NavigationFault``: the estimator DIVERGED, dead-reckoning too long,
or a non-finite guidance output) is a cause like the timeouts, but the vehicle's state must
not be flown on: with CONTINUE in effect the machine lands instead (also when it was already
in a CONTINUE failsafe), and it refuses takeoff and (re)starting the formation until the
fault clears.

FAILSAFE with CONTINUE keeps the previous behaviour and returns to the previous mode by
itself once every cause has cleared. HOLD and LAND stay in FAILSAFE until the operator
commands a mode (LAND is always allowed; HOLD, FORMATION and StartMission need the causes
cleared). A FAILSAFE that lands ends in STANDBY like LAND.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import NamedTuple

# MAVLink constants (common.xml); tests check them against the dialect.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_BOOT = 1
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

FORCE_DISARM_MAGIC = 21196
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air."""


class FormationMode(IntEnum):
    """HEARTBEAT.custom_mode values (dialect enum FORMATION_MODE)."""

    BOOT = 0
    STANDBY = 1
    ARMED = 2
    TAKEOFF = 3
    FORMATION = 4
    LAND = 5
    FAILSAFE = 6
    HOLD = 7


class FailsafeAction(IntEnum):
    """FS_ACTION / FORMATION_FAILSAFE_ACTION values."""

    CONTINUE = 0
    HOLD = 1
    LAND = 2


class LandedState(IntEnum):
    """EXTENDED_SYS_STATE.landed_state values (MAV_LANDED_STATE)."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Behaviour(Enum):
    """What the vehicle must be doing in a state (the endpoint maps it to vehicle requests)."""

    IDLE = "idle"  # disarmed on the ground
    GROUND = "ground"  # armed, motors idle, on the ground
    CLIMB = "climb"  # climbing to the takeoff altitude
    FORMATION = "formation"  # cooperative path following
    HOLD = "hold"  # hover in place
    LAND = "land"  # descend and touch down


AIRBORNE_MODES = frozenset(
    {
        FormationMode.TAKEOFF,
        FormationMode.FORMATION,
        FormationMode.LAND,
        FormationMode.FAILSAFE,
        FormationMode.HOLD,
    }
)
ARMED_MODES = AIRBORNE_MODES | {FormationMode.ARMED}


@dataclass(frozen=True)
class ModeConfig:
    """Tunables of the machine (FC parameters FS_*, LND_DISARM_S and constants)."""

    boot_time_s: float = 1.0
    """Time from power-on to STANDBY (estimator initialisation)."""
    ellipse_timeout_s: float = 1.0
    """FS_ELL_TIMEOUT: FORMATION without a FORMATION_ELLIPSE this long -> FAILSAFE; <= 0 off."""
    gcs_timeout_s: float = 5.0
    """FS_GCS_TIMEOUT: airborne without a GCS HEARTBEAT this long -> FAILSAFE; <= 0 off."""
    failsafe_action: FailsafeAction = FailsafeAction.HOLD
    """FS_ACTION: what FAILSAFE does (a mission's DO_FORMATION_SLOT item overrides it)."""
    takeoff_tolerance_m: float = 0.1
    """Takeoff is complete within this distance below the target altitude."""
    disarm_delay_s: float = 1.0
    """LND_DISARM_S: time on the ground after landing before the automatic disarm."""


@dataclass(frozen=True)
class ModeState:
    """Everything the machine remembers. Immutable; ``transition`` returns a new one."""

    mode: FormationMode = FormationMode.BOOT
    entered_s: float = 0.0
    """Simulated time at which ``mode`` was entered."""
    boot_s: float = 0.0
    takeoff_alt_m: float = 0.0
    """Target altitude of the current or last takeoff (m, world z up)."""
    formation_after_takeoff: bool = False
    """TAKEOFF continues into FORMATION (mission start) instead of HOLD."""
    flight_failsafe_action: FailsafeAction | None = None
    """Per-flight override of ModeConfig.failsafe_action (from the mission's slot item)."""
    failsafe_action: FailsafeAction = FailsafeAction.HOLD
    """Action in effect while in FAILSAFE."""
    failsafe_reason: str = ""
    resume_mode: FormationMode = FormationMode.HOLD
    """Mode before FAILSAFE (CONTINUE returns to it)."""
    last_ellipse_s: float = -math.inf
    last_gcs_s: float = -math.inf
    landed_since_s: float | None = None
    """When LAND (or a landing FAILSAFE) first observed touchdown."""
    navigation_fault: str = ""
    """Why the vehicle's state must not be flown on ("" when it may), from NavigationFault;
    cleared at disarm."""

    @property
    def armed(self) -> bool:
        return self.mode in ARMED_MODES

    @property
    def airborne(self) -> bool:
        return self.mode in AIRBORNE_MODES


# ---------------------------------------------------------------- events


@dataclass(frozen=True)
class Tick:
    """Periodic update with the vehicle's observations."""

    altitude_m: float
    landed: bool


@dataclass(frozen=True)
class Arm:
    estimator_healthy: bool


@dataclass(frozen=True)
class Disarm:
    force: bool = False


@dataclass(frozen=True)
class Takeoff:
    altitude_m: float


@dataclass(frozen=True)
class Land:
    pass


@dataclass(frozen=True)
class StartMission:
    """MAV_CMD_MISSION_START (or SetMode(FORMATION)): fly the formation, taking off first."""

    takeoff_alt_m: float
    failsafe_action: FailsafeAction | None = None


@dataclass(frozen=True)
class SetMode:
    """MAV_CMD_DO_SET_MODE with a FORMATION_MODE custom mode."""

    mode: FormationMode
    takeoff_alt_m: float
    failsafe_action: FailsafeAction | None = None


@dataclass(frozen=True)
class EllipseReceived:
    pass


@dataclass(frozen=True)
class GcsHeartbeat:
    pass


@dataclass(frozen=True)
class NavigationFault:
    """The vehicle's navigation fault changed: ``reason`` ("" = cleared) is why its state
    must not be flown on (estimator DIVERGED, dead reckoning too long, guidance not finite)."""

    reason: str


ModeEvent = (
    Tick
    | Arm
    | Disarm
    | Takeoff
    | Land
    | StartMission
    | SetMode
    | EllipseReceived
    | GcsHeartbeat
    | NavigationFault
)


class Outcome(NamedTuple):
    """Result of one transition: the next state, acceptance and a reason when rejected (a
    tuple: cheap to make; the FC makes one per ellipse)."""

    state: ModeState
    accepted: bool = True
    reason: str = ""
    temporary: bool = False
    """The rejection may succeed later without operator action (e.g. still booting)."""


def initial_state(now_s: float) -> ModeState:
    """The state at power-on."""
    return ModeState(mode=FormationMode.BOOT, entered_s=now_s, boot_s=now_s)


def _replace(state: ModeState, **changes: object) -> ModeState:
    """``dataclasses.replace`` for a ModeState, without its field-by-field ``__init__``
    (several times cheaper; the mode machine replaces a state on every ellipse)."""
    new = object.__new__(ModeState)
    vars(new).update(vars(state), **changes)
    return new


def _enter(state: ModeState, mode: FormationMode, now_s: float, **changes: object) -> ModeState:
    landed_since = changes.pop("landed_since_s", None)
    return _replace(state, mode=mode, entered_s=now_s, landed_since_s=landed_since, **changes)


def _reject(state: ModeState, reason: str, temporary: bool = False) -> Outcome:
    return Outcome(state, accepted=False, reason=reason, temporary=temporary)


def _timed_out(last_s: float, entered_s: float, timeout_s: float, now_s: float) -> bool:
    return timeout_s > 0 and now_s - max(last_s, entered_s) > timeout_s


def _failsafe_causes(state: ModeState, config: ModeConfig, now_s: float) -> list[str]:
    """Why ``state`` (judged as its resume mode when in FAILSAFE) needs a failsafe now."""
    mode = state.resume_mode if state.mode is FormationMode.FAILSAFE else state.mode
    # In FAILSAFE, count from the last packet only (the failsafe entry is not fresh data).
    since = -math.inf if state.mode is FormationMode.FAILSAFE else state.entered_s
    causes = []
    if mode is FormationMode.FORMATION and _timed_out(
        state.last_ellipse_s, since, config.ellipse_timeout_s, now_s
    ):
        causes.append("ellipse lost")
    if mode in AIRBORNE_MODES - {FormationMode.LAND} and _timed_out(
        state.last_gcs_s, since, config.gcs_timeout_s, now_s
    ):
        causes.append("GCS heartbeat lost")
    if state.navigation_fault and mode in AIRBORNE_MODES - {FormationMode.LAND}:
        causes.append(state.navigation_fault)
    return causes


def _failsafe_action(state: ModeState, config: ModeConfig) -> FailsafeAction:
    """The action for a failsafe now: the flight's, else FS_ACTION; never CONTINUE on a
    navigation fault (the state must not be flown on: land)."""
    action = state.flight_failsafe_action
    action = config.failsafe_action if action is None else action
    if action is FailsafeAction.CONTINUE and state.navigation_fault:
        return FailsafeAction.LAND
    return action


_QUIET_MARGIN_S = 1e-6  # quiet_until_s stays this far clear of a timeout's rounding


def quiet_until_s(state: ModeState, config: ModeConfig, now_s: float) -> float:
    """A time before which a Tick leaves ``state`` unchanged, whatever it observes.

    Lets a caller skip Ticks (valid while the state and the config stay the same objects).
    Only the time-driven transitions can be foreseen: the end of BOOT and the failsafe
    timeouts; the altitude- and touchdown-driven ones (TAKEOFF, LAND, a landing FAILSAFE)
    need every Tick, so those give -inf. inf: no Tick can change the state.
    """
    mode = state.mode
    if mode is FormationMode.BOOT:
        return state.boot_s + config.boot_time_s - _QUIET_MARGIN_S
    landing = mode is FormationMode.LAND or (
        mode is FormationMode.FAILSAFE and state.failsafe_action is FailsafeAction.LAND
    )
    if mode is FormationMode.TAKEOFF or landing:
        return -math.inf
    if mode is FormationMode.FAILSAFE:
        if state.failsafe_action is not FailsafeAction.CONTINUE:
            return math.inf
        if state.navigation_fault:
            return -math.inf  # the next Tick turns CONTINUE into LAND
        # CONTINUE resumes once no cause holds; a cause that holds keeps holding until an
        # event (a new state) refreshes its time stamp.
        return math.inf if _failsafe_causes(state, config, now_s) else -math.inf
    if state.navigation_fault and mode in AIRBORNE_MODES:
        return -math.inf  # the next Tick fails safe
    until = math.inf
    if mode is FormationMode.FORMATION and config.ellipse_timeout_s > 0:
        until = max(state.last_ellipse_s, state.entered_s) + config.ellipse_timeout_s
    if mode in AIRBORNE_MODES and config.gcs_timeout_s > 0:
        gcs = max(state.last_gcs_s, state.entered_s) + config.gcs_timeout_s
        until = min(until, gcs)
    return until - _QUIET_MARGIN_S


def _ready_for(state: ModeState, target: FormationMode, config: ModeConfig, now_s: float) -> str:
    """Empty when leaving FAILSAFE for ``target`` is allowed, else the reason."""
    if state.mode is not FormationMode.FAILSAFE or target is FormationMode.LAND:
        return ""
    probe = _replace(state, resume_mode=target)
    causes = _failsafe_causes(probe, config, now_s)
    return f"failsafe cause still active: {', '.join(causes)}" if causes else ""


def _on_tick(state: ModeState, tick: Tick, config: ModeConfig, now_s: float) -> Outcome:
    mode = state.mode
    if mode is FormationMode.BOOT:
        if now_s - state.boot_s >= config.boot_time_s:
            return Outcome(_enter(state, FormationMode.STANDBY, now_s))
        return Outcome(state)
    reached = tick.altitude_m >= state.takeoff_alt_m - config.takeoff_tolerance_m
    if mode is FormationMode.TAKEOFF and reached:
        nxt = FormationMode.FORMATION if state.formation_after_takeoff else FormationMode.HOLD
        return Outcome(_enter(state, nxt, now_s, formation_after_takeoff=False))
    landing = mode is FormationMode.LAND or (
        mode is FormationMode.FAILSAFE and state.failsafe_action is FailsafeAction.LAND
    )
    if landing:
        if not tick.landed:
            return Outcome(_replace(state, landed_since_s=None))
        if state.landed_since_s is None:
            return Outcome(_replace(state, landed_since_s=now_s))
        if now_s - state.landed_since_s >= config.disarm_delay_s:
            return Outcome(_standby(state, now_s))
        return Outcome(state)
    if mode is FormationMode.FAILSAFE:
        if state.failsafe_action is FailsafeAction.CONTINUE:
            if state.navigation_fault:  # flying on is no longer an option: land
                reason = f"{state.failsafe_reason}, {state.navigation_fault}"
                return Outcome(
                    _replace(state, failsafe_action=FailsafeAction.LAND, failsafe_reason=reason)
                )
            if not _failsafe_causes(state, config, now_s):
                return Outcome(_enter(state, state.resume_mode, now_s, failsafe_reason=""))
        return Outcome(state)
    causes = _failsafe_causes(state, config, now_s)
    if causes:
        return Outcome(
            _enter(
                state,
                FormationMode.FAILSAFE,
                now_s,
                failsafe_action=_failsafe_action(state, config),
                failsafe_reason=", ".join(causes),
                resume_mode=mode,
            )
        )
    return Outcome(state)


def _on_start(
    state: ModeState,
    takeoff_alt_m: float,
    action: FailsafeAction | None,
    config: ModeConfig,
    now_s: float,
) -> Outcome:
    mode = state.mode
    if mode is FormationMode.BOOT:
        return _reject(state, "still booting", temporary=True)
    if mode is FormationMode.STANDBY:
        return _reject(state, "not armed")
    if mode is FormationMode.LAND:
        return _reject(state, "landing")
    if mode is FormationMode.FORMATION:
        return Outcome(state)
    if state.navigation_fault:
        return _reject(state, f"navigation fault: {state.navigation_fault}", temporary=True)
    if action is not None:
        state = _replace(state, flight_failsafe_action=action)
    if mode is FormationMode.ARMED:
        if not takeoff_alt_m > 0:
            return _reject(state, "takeoff altitude must be positive")
        return Outcome(
            _enter(
                state,
                FormationMode.TAKEOFF,
                now_s,
                takeoff_alt_m=takeoff_alt_m,
                formation_after_takeoff=True,
            )
        )
    if mode is FormationMode.TAKEOFF:
        return Outcome(_replace(state, formation_after_takeoff=True))
    reason = _ready_for(state, FormationMode.FORMATION, config, now_s)
    if reason:
        return _reject(state, reason, temporary=True)
    return Outcome(_enter(state, FormationMode.FORMATION, now_s, failsafe_reason=""))


def _on_takeoff(state: ModeState, altitude_m: float, now_s: float) -> Outcome:
    if state.mode is FormationMode.BOOT:
        return _reject(state, "still booting", temporary=True)
    if state.mode is FormationMode.STANDBY:
        return _reject(state, "not armed")
    if state.mode is not FormationMode.ARMED:
        return _reject(state, "already airborne")
    if state.navigation_fault:
        return _reject(state, f"navigation fault: {state.navigation_fault}", temporary=True)
    if not altitude_m > 0:
        return _reject(state, "takeoff altitude must be positive")
    return Outcome(
        _enter(
            state,
            FormationMode.TAKEOFF,
            now_s,
            takeoff_alt_m=altitude_m,
            formation_after_takeoff=False,
        )
    )


def _on_land(state: ModeState, now_s: float) -> Outcome:
    if state.mode is FormationMode.LAND:
        return Outcome(state)
    if not state.airborne:
        return _reject(state, "not airborne")
    if state.mode is FormationMode.FAILSAFE and state.failsafe_action is FailsafeAction.LAND:
        return Outcome(state)
    return Outcome(_enter(state, FormationMode.LAND, now_s, failsafe_reason=""))


def _on_set_mode(state: ModeState, event: SetMode, config: ModeConfig, now_s: float) -> Outcome:
    target = event.mode
    if target is state.mode:
        return Outcome(state)
    if target is FormationMode.FORMATION:
        return _on_start(state, event.takeoff_alt_m, event.failsafe_action, config, now_s)
    if target is FormationMode.TAKEOFF:
        return _on_takeoff(state, event.takeoff_alt_m, now_s)
    if target is FormationMode.LAND:
        return _on_land(state, now_s)
    if target is FormationMode.ARMED:
        return _reject(state, "use MAV_CMD_COMPONENT_ARM_DISARM to arm")
    if target is FormationMode.STANDBY:
        if state.airborne:
            return _reject(state, "cannot disarm in the air (use LAND)")
        return _on_disarm(state, Disarm(), now_s)
    if target is FormationMode.HOLD:
        if not state.airborne:
            return _reject(state, "not airborne")
        reason = _ready_for(state, FormationMode.HOLD, config, now_s)
        if reason:
            return _reject(state, reason, temporary=True)
        return Outcome(_enter(state, FormationMode.HOLD, now_s, failsafe_reason=""))
    return _reject(state, f"mode {target.name} cannot be commanded")


def _on_disarm(state: ModeState, event: Disarm, now_s: float) -> Outcome:
    if state.mode in (FormationMode.BOOT, FormationMode.STANDBY):
        return Outcome(state)
    if state.airborne and not event.force:
        return _reject(state, "airborne: land first (or force with param2 = 21196)")
    return Outcome(_standby(state, now_s))


def _standby(state: ModeState, now_s: float) -> ModeState:
    """Disarmed: the flight's failsafe override and the navigation fault are forgotten."""
    return _enter(
        state, FormationMode.STANDBY, now_s, flight_failsafe_action=None, navigation_fault=""
    )


def transition(state: ModeState, event: ModeEvent, config: ModeConfig, now_s: float) -> Outcome:
    """Apply ``event`` at simulated time ``now_s``; never raises for a legal event type."""
    if isinstance(event, Tick):
        return _on_tick(state, event, config, now_s)
    if isinstance(event, EllipseReceived):
        return Outcome(_replace(state, last_ellipse_s=now_s))
    if isinstance(event, GcsHeartbeat):
        return Outcome(_replace(state, last_gcs_s=now_s))
    if isinstance(event, NavigationFault):
        return Outcome(_replace(state, navigation_fault=event.reason))
    if isinstance(event, Arm):
        if state.mode is FormationMode.BOOT:
            return _reject(state, "still booting", temporary=True)
        if state.armed:
            return Outcome(state)
        if not event.estimator_healthy:
            return _reject(state, "estimator not healthy")
        return Outcome(_enter(state, FormationMode.ARMED, now_s))
    if isinstance(event, Disarm):
        return _on_disarm(state, event, now_s)
    if isinstance(event, Takeoff):
        return _on_takeoff(state, event.altitude_m, now_s)
    if isinstance(event, Land):
        return _on_land(state, now_s)
    if isinstance(event, StartMission):
        return _on_start(state, event.takeoff_alt_m, event.failsafe_action, config, now_s)
    if isinstance(event, SetMode):
        return _on_set_mode(state, event, config, now_s)
    raise TypeError(f"unknown mode event {event!r}")


# ---------------------------------------------------------------- reporting


def behaviour(state: ModeState) -> Behaviour:
    """What the vehicle must be doing in ``state``."""
    mode = state.mode
    if mode is FormationMode.FAILSAFE:
        if state.failsafe_action is FailsafeAction.LAND:
            return Behaviour.LAND
        if state.failsafe_action is FailsafeAction.HOLD:
            return Behaviour.HOLD
        mode = state.resume_mode
    return _BEHAVIOUR[mode]


_BEHAVIOUR = {
    FormationMode.BOOT: Behaviour.IDLE,
    FormationMode.STANDBY: Behaviour.IDLE,
    FormationMode.ARMED: Behaviour.GROUND,
    FormationMode.TAKEOFF: Behaviour.CLIMB,
    FormationMode.FORMATION: Behaviour.FORMATION,
    FormationMode.LAND: Behaviour.LAND,
    FormationMode.HOLD: Behaviour.HOLD,
}


def base_mode(state: ModeState) -> int:
    """HEARTBEAT.base_mode: CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed, AUTO when airborne."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if state.armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    if state.airborne:
        flags |= MAV_MODE_FLAG_AUTO_ENABLED
    return flags


def custom_mode(state: ModeState) -> int:
    """HEARTBEAT.custom_mode: the FORMATION_MODE value."""
    return int(state.mode)


def system_status(state: ModeState) -> int:
    """HEARTBEAT.system_status: BOOT, STANDBY (on the ground, armed or not), ACTIVE
    (airborne) or CRITICAL (failsafe), as docs/protocol.md section 6.1 specifies."""
    if state.mode is FormationMode.BOOT:
        return MAV_STATE_BOOT
    if state.mode is FormationMode.FAILSAFE:
        return MAV_STATE_CRITICAL
    return MAV_STATE_ACTIVE if state.airborne else MAV_STATE_STANDBY


def landed_state(state: ModeState) -> LandedState:
    """EXTENDED_SYS_STATE.landed_state."""
    if not state.airborne:
        return LandedState.ON_GROUND
    if state.landed_since_s is not None:
        return LandedState.ON_GROUND
    if state.mode is FormationMode.TAKEOFF:
        return LandedState.TAKEOFF
    if behaviour(state) is Behaviour.LAND:
        return LandedState.LANDING
    return LandedState.IN_AIR
