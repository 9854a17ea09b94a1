"""The flight controller's mode state machine: pure data and one transition function.

``transition(state, event, config, now_s)`` returns an :class:`Outcome` holding the next
:class:`ModeState`, whether the event was accepted and, if not, the reason. Nothing here
keeps time or talks to hardware: the caller passes simulated time and the vehicle's
observations (altitude, landed flag, estimator health) in the events.

The machine runs on internal *phases* (:class:`Phase`); what a client sees is the *flight
mode* (:class:`FlightMode`, HEARTBEAT.custom_mode, dialect enum FORMATION_CUSTOM_MODE) that
:func:`flight_mode` derives from the phase, plus base_mode's SAFETY_ARMED and
system_status. Booting, disarmed and armed on the ground are not modes: they show HOLD.
A failsafe is not a mode either: it is a cause (ellipse lost, GCS heartbeat lost,
navigation fault) whose action switches the flight mode (HOLD or LAND), or keeps it
(CONTINUE), and is reported as a reason (STATUSTEXT, system_status CRITICAL)::

    BOOT --boot time--> STANDBY --Arm (healthy)--> ARMED --Takeoff / StartMission--> TAKEOFF
    TAKEOFF --altitude reached--> HOLD (or MISSION / FORMATION when started for it)
    HOLD / TAKEOFF --StartMission / SetMode(MISSION or FORMATION)--> MISSION / FORMATION
    airborne --SetMode(RTL)--> RTL --home reached, landed + disarm delay--> STANDBY
    airborne --Land / SetMode(LAND)--> LAND --landed + disarm delay--> STANDBY (disarmed)
    airborne --ellipse or GCS heartbeat timeout--> FAILSAFE (action CONTINUE / HOLD / LAND)
    airborne but LAND --navigation fault--> FAILSAFE (action HOLD / LAND; CONTINUE lands)

MISSION flies the stored mission (``firmware_model.mission_executor``: waypoints, holds,
and the formation when its orbit item is current); it is what standard clients start
(MISSION_START, PX4's AUTO.MISSION). FORMATION is the formation's own mode (the mission's
orbit at once). The ellipse timeout applies in FORMATION, and in MISSION while the
executor's leg is the formation (``MissionLeg``; the timeout counts from the leg's start
too); no other phase uses the ellipse. The GCS heartbeat timeout applies in every airborne
phase except LAND and RTL (both already bring the vehicle down). A timeout <= 0 disables
that failsafe. Timeouts count from the later of the last packet and the phase entry, so
entering the formation gives the GCS one full timeout to deliver the first ellipse.

A navigation fault (``NavigationFault``: the estimator DIVERGED, dead-reckoning too long,
or a non-finite guidance output) is a cause like the timeouts, but the vehicle's state must
not be flown on: with CONTINUE in effect the machine lands instead (also when it was already
in a CONTINUE failsafe), and it refuses takeoff, RTL and (re)starting the formation until
the fault clears.

The FAILSAFE phase with CONTINUE shows the previous phase's mode and returns to it by
itself once every cause has cleared. HOLD and LAND show HOLD and LAND and stay until the
operator commands a mode (LAND is always allowed; MISSION, FORMATION and RTL need the
causes cleared; HOLD is the mode already shown). A FAILSAFE that lands ends in STANDBY like
LAND.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import NamedTuple

# MAVLink constants (common.xml); tests check them against the dialect.
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_BOOT = 1
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

FORCE_DISARM_MAGIC = 21196
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air."""


class FlightMode(IntEnum):
    """HEARTBEAT.custom_mode values (dialect enum FORMATION_CUSTOM_MODE): PX4's layout,
    main mode << 16 | sub mode << 24 (docs/protocol.md, the modes table)."""

    TAKEOFF = 0x02040000
    """PX4 AUTO.TAKEOFF."""
    HOLD = 0x03040000
    """PX4 AUTO.LOITER."""
    MISSION = 0x04040000
    """PX4 AUTO.MISSION."""
    RTL = 0x05040000
    """PX4 AUTO.RTL."""
    LAND = 0x06040000
    """PX4 AUTO.LAND."""
    FORMATION = 0x00800000
    """Main mode 128: no PX4 mode (a client never sends it by accident)."""


class Phase(IntEnum):
    """The machine's internal state (the client sees :func:`flight_mode` of it)."""

    BOOT = 0
    STANDBY = 1
    ARMED = 2
    TAKEOFF = 3
    FORMATION = 4
    LAND = 5
    FAILSAFE = 6
    HOLD = 7
    MISSION = 8
    RTL = 9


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
    RETURN = "return"  # fly back over home, then descend and touch down
    LAND = "land"  # descend and touch down


AIRBORNE_MODES = frozenset(
    {
        Phase.TAKEOFF,
        Phase.FORMATION,
        Phase.MISSION,
        Phase.RTL,
        Phase.LAND,
        Phase.FAILSAFE,
        Phase.HOLD,
    }
)
ARMED_MODES = AIRBORNE_MODES | {Phase.ARMED}
FORMATION_PHASES = frozenset({Phase.FORMATION, Phase.MISSION})
"""The phases that fly the formation (and need the ellipse)."""
LANDING_PHASES = frozenset({Phase.LAND, Phase.RTL})
"""The phases that end on the ground (no GCS-loss failsafe: they bring the vehicle down)."""


@dataclass(frozen=True)
class ModeConfig:
    """Tunables of the machine (FC parameters FS_*, LND_DISARM_S and constants)."""

    boot_time_s: float = 1.0
    """Time from power-on to STANDBY (estimator initialisation)."""
    ellipse_timeout_s: float = 1.0
    """FS_ELL_TIMEOUT: the formation without a FORMATION_ELLIPSE this long -> FAILSAFE;
    <= 0 off."""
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

    mode: Phase = Phase.BOOT
    entered_s: float = 0.0
    """Simulated time at which ``mode`` was entered."""
    boot_s: float = 0.0
    takeoff_alt_m: float = 0.0
    """Target altitude of the current or last takeoff (m, world z up)."""
    after_takeoff: Phase = Phase.HOLD
    """What TAKEOFF continues into: HOLD, or MISSION / FORMATION when started for them."""
    flight_failsafe_action: FailsafeAction | None = None
    """Per-flight override of ModeConfig.failsafe_action (from the mission's slot item)."""
    failsafe_action: FailsafeAction = FailsafeAction.HOLD
    """Action in effect while in FAILSAFE."""
    failsafe_reason: str = ""
    resume_mode: Phase = Phase.HOLD
    """Phase before FAILSAFE (CONTINUE returns to it; CURRENT_MODE shows it as intended)."""
    last_ellipse_s: float = -math.inf
    last_gcs_s: float = -math.inf
    landed_since_s: float | None = None
    """When LAND, RTL (or a landing FAILSAFE) first observed touchdown."""
    navigation_fault: str = ""
    """Why the vehicle's state must not be flown on ("" when it may), from NavigationFault;
    cleared at disarm."""
    waypoint_leg: bool = False
    """MISSION flies a leg other than the formation (a waypoint, a hold): no ellipse needed
    (MissionLeg)."""
    leg_since_s: float = -math.inf
    """When the MISSION's current leg began (the ellipse timeout counts from it)."""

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
    """MAV_CMD_MISSION_START (or SetMode(MISSION)): fly the mission, taking off first."""

    takeoff_alt_m: float
    failsafe_action: FailsafeAction | None = None
    phase: Phase = Phase.MISSION
    """MISSION, or FORMATION for SetMode(FORMATION)."""


@dataclass(frozen=True)
class SetMode:
    """MAV_CMD_DO_SET_MODE / SET_MODE / DO_SET_STANDARD_MODE to a flight mode."""

    mode: FlightMode
    takeoff_alt_m: float
    failsafe_action: FailsafeAction | None = None


@dataclass(frozen=True)
class MissionLeg:
    """The mission executor's leg changed: ``formation`` when it is the orbit item's
    formation flight (the ellipse-loss failsafe applies only then)."""

    formation: bool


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
    | MissionLeg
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
    return ModeState(mode=Phase.BOOT, entered_s=now_s, boot_s=now_s)


def _replace(state: ModeState, **changes: object) -> ModeState:
    """``dataclasses.replace`` for a ModeState, without its field-by-field ``__init__``
    (several times cheaper; the mode machine replaces a state on every ellipse)."""
    new = object.__new__(ModeState)
    vars(new).update(vars(state), **changes)
    return new


def _enter(state: ModeState, mode: Phase, now_s: float, **changes: object) -> ModeState:
    landed_since = changes.pop("landed_since_s", None)
    return _replace(state, mode=mode, entered_s=now_s, landed_since_s=landed_since, **changes)


def _reject(state: ModeState, reason: str, temporary: bool = False) -> Outcome:
    return Outcome(state, accepted=False, reason=reason, temporary=temporary)


def _timed_out(last_s: float, entered_s: float, timeout_s: float, now_s: float) -> bool:
    return timeout_s > 0 and now_s - max(last_s, entered_s) > timeout_s


def _failsafe_causes(state: ModeState, config: ModeConfig, now_s: float) -> list[str]:
    """Why ``state`` (judged as its resume mode when in FAILSAFE) needs a failsafe now."""
    mode = state.resume_mode if state.mode is Phase.FAILSAFE else state.mode
    # In FAILSAFE, count from the last packet only (the failsafe entry is not fresh data).
    since = -math.inf if state.mode is Phase.FAILSAFE else max(state.entered_s, state.leg_since_s)
    causes = []
    if _needs_ellipse(mode, state) and _timed_out(
        state.last_ellipse_s, since, config.ellipse_timeout_s, now_s
    ):
        causes.append("ellipse lost")
    if mode in AIRBORNE_MODES - LANDING_PHASES and _timed_out(
        state.last_gcs_s, since, config.gcs_timeout_s, now_s
    ):
        causes.append("GCS heartbeat lost")
    if state.navigation_fault and mode in AIRBORNE_MODES - {Phase.LAND}:
        causes.append(state.navigation_fault)
    return causes


def _needs_ellipse(mode: Phase, state: ModeState) -> bool:
    """FORMATION always flies the formation; MISSION only while its leg is the formation."""
    return mode is Phase.FORMATION or (mode is Phase.MISSION and not state.waypoint_leg)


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
    if mode is Phase.BOOT:
        return state.boot_s + config.boot_time_s - _QUIET_MARGIN_S
    landing = mode in LANDING_PHASES or (
        mode is Phase.FAILSAFE and state.failsafe_action is FailsafeAction.LAND
    )
    if mode is Phase.TAKEOFF or landing:
        return -math.inf
    if mode is Phase.FAILSAFE:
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
    if _needs_ellipse(mode, state) and config.ellipse_timeout_s > 0:
        since = max(state.last_ellipse_s, state.entered_s, state.leg_since_s)
        until = since + config.ellipse_timeout_s
    if mode in AIRBORNE_MODES - LANDING_PHASES and config.gcs_timeout_s > 0:
        gcs = max(state.last_gcs_s, state.entered_s) + config.gcs_timeout_s
        until = min(until, gcs)
    return until - _QUIET_MARGIN_S


def _ready_for(state: ModeState, target: Phase, config: ModeConfig, now_s: float) -> str:
    """Empty when leaving FAILSAFE for ``target`` is allowed, else the reason."""
    if state.mode is not Phase.FAILSAFE or target is Phase.LAND:
        return ""
    probe = _replace(state, resume_mode=target)
    causes = _failsafe_causes(probe, config, now_s)
    return f"failsafe cause still active: {', '.join(causes)}" if causes else ""


def _on_tick(state: ModeState, tick: Tick, config: ModeConfig, now_s: float) -> Outcome:
    mode = state.mode
    if mode is Phase.BOOT:
        if now_s - state.boot_s >= config.boot_time_s:
            return Outcome(_enter(state, Phase.STANDBY, now_s))
        return Outcome(state)
    reached = tick.altitude_m >= state.takeoff_alt_m - config.takeoff_tolerance_m
    if mode is Phase.TAKEOFF and reached:
        return Outcome(_enter(state, state.after_takeoff, now_s, after_takeoff=Phase.HOLD))
    landing = mode in LANDING_PHASES or (
        mode is Phase.FAILSAFE and state.failsafe_action is FailsafeAction.LAND
    )
    if landing:
        if not tick.landed:
            return Outcome(_replace(state, landed_since_s=None))
        if state.landed_since_s is None:
            return Outcome(_replace(state, landed_since_s=now_s))
        if now_s - state.landed_since_s >= config.disarm_delay_s:
            return Outcome(_standby(state, now_s))
        return Outcome(state)
    if mode is Phase.FAILSAFE:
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
                Phase.FAILSAFE,
                now_s,
                failsafe_action=_failsafe_action(state, config),
                failsafe_reason=", ".join(causes),
                resume_mode=mode,
            )
        )
    return Outcome(state)


def _on_start(state: ModeState, event: StartMission, config: ModeConfig, now_s: float) -> Outcome:
    mode, target = state.mode, event.phase
    takeoff_alt_m, action = event.takeoff_alt_m, event.failsafe_action
    if mode is Phase.BOOT:
        return _reject(state, "still booting", temporary=True)
    if mode is Phase.STANDBY:
        return _reject(state, "not armed")
    if mode is Phase.LAND:
        return _reject(state, "landing")
    if mode is target:
        return Outcome(state)
    if state.navigation_fault:
        return _reject(state, f"navigation fault: {state.navigation_fault}", temporary=True)
    if action is not None:
        state = _replace(state, flight_failsafe_action=action)
    if mode is Phase.ARMED:
        if not takeoff_alt_m > 0:
            return _reject(state, "takeoff altitude must be positive")
        return Outcome(
            _enter(state, Phase.TAKEOFF, now_s, takeoff_alt_m=takeoff_alt_m, after_takeoff=target)
        )
    if mode is Phase.TAKEOFF:
        return Outcome(_replace(state, after_takeoff=target))
    reason = _ready_for(state, target, config, now_s)
    if reason:
        return _reject(state, reason, temporary=True)
    return Outcome(_enter(state, target, now_s, failsafe_reason=""))


def _on_takeoff(state: ModeState, altitude_m: float, now_s: float) -> Outcome:
    if state.mode is Phase.BOOT:
        return _reject(state, "still booting", temporary=True)
    if state.mode is Phase.STANDBY:
        return _reject(state, "not armed")
    if state.mode is not Phase.ARMED:
        return _reject(state, "already airborne")
    if state.navigation_fault:
        return _reject(state, f"navigation fault: {state.navigation_fault}", temporary=True)
    if not altitude_m > 0:
        return _reject(state, "takeoff altitude must be positive")
    return Outcome(
        _enter(state, Phase.TAKEOFF, now_s, takeoff_alt_m=altitude_m, after_takeoff=Phase.HOLD)
    )


def _on_land(state: ModeState, now_s: float) -> Outcome:
    if state.mode is Phase.LAND:
        return Outcome(state)
    if not state.airborne:
        return _reject(state, "not airborne")
    if state.mode is Phase.FAILSAFE and state.failsafe_action is FailsafeAction.LAND:
        return Outcome(state)
    return Outcome(_enter(state, Phase.LAND, now_s, failsafe_reason=""))


def _on_rtl(state: ModeState, config: ModeConfig, now_s: float) -> Outcome:
    if state.mode is Phase.RTL:
        return Outcome(state)
    if not state.airborne:
        return _reject(state, "not airborne")
    if state.mode is Phase.TAKEOFF:
        return _reject(state, "taking off: wait for HOLD (or LAND)", temporary=True)
    if state.navigation_fault:
        return _reject(state, f"navigation fault: {state.navigation_fault}", temporary=True)
    reason = _ready_for(state, Phase.RTL, config, now_s)
    if reason:
        return _reject(state, reason, temporary=True)
    return Outcome(_enter(state, Phase.RTL, now_s, failsafe_reason=""))


def _on_hold(state: ModeState, config: ModeConfig, now_s: float) -> Outcome:
    if not state.airborne:
        return Outcome(state)  # on the ground the mode is HOLD already
    if state.mode is Phase.TAKEOFF:
        return _reject(state, "taking off: it holds at the takeoff altitude", temporary=True)
    reason = _ready_for(state, Phase.HOLD, config, now_s)
    if reason:
        return _reject(state, reason, temporary=True)
    return Outcome(_enter(state, Phase.HOLD, now_s, failsafe_reason=""))


def _on_set_mode(state: ModeState, event: SetMode, config: ModeConfig, now_s: float) -> Outcome:
    target = event.mode
    if state.mode is Phase.BOOT:
        return _reject(state, "still booting", temporary=True)
    if target is flight_mode(state):
        return Outcome(state)  # the mode already shown: nothing to change
    if target in (FlightMode.MISSION, FlightMode.FORMATION):
        phase = Phase.MISSION if target is FlightMode.MISSION else Phase.FORMATION
        start = StartMission(event.takeoff_alt_m, event.failsafe_action, phase)
        return _on_start(state, start, config, now_s)
    if target is FlightMode.TAKEOFF:
        return _on_takeoff(state, event.takeoff_alt_m, now_s)
    if target is FlightMode.LAND:
        return _on_land(state, now_s)
    if target is FlightMode.RTL:
        return _on_rtl(state, config, now_s)
    return _on_hold(state, config, now_s)


def _on_disarm(state: ModeState, event: Disarm, now_s: float) -> Outcome:
    if state.mode in (Phase.BOOT, Phase.STANDBY):
        return Outcome(state)
    if state.airborne and not event.force:
        return _reject(state, "airborne: land first (or force with param2 = 21196)")
    return Outcome(_standby(state, now_s))


def _standby(state: ModeState, now_s: float) -> ModeState:
    """Disarmed: the flight's failsafe override and the navigation fault are forgotten."""
    return _enter(state, Phase.STANDBY, now_s, flight_failsafe_action=None, navigation_fault="")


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
    if isinstance(event, MissionLeg):
        if state.waypoint_leg is not event.formation:
            return Outcome(state)
        return Outcome(_replace(state, waypoint_leg=not event.formation, leg_since_s=now_s))
    if isinstance(event, Arm):
        if state.mode is Phase.BOOT:
            return _reject(state, "still booting", temporary=True)
        if state.armed:
            return Outcome(state)
        if not event.estimator_healthy:
            return _reject(state, "estimator not healthy")
        return Outcome(_enter(state, Phase.ARMED, now_s))
    if isinstance(event, Disarm):
        return _on_disarm(state, event, now_s)
    if isinstance(event, Takeoff):
        return _on_takeoff(state, event.altitude_m, now_s)
    if isinstance(event, Land):
        return _on_land(state, now_s)
    if isinstance(event, StartMission):
        return _on_start(state, event, config, now_s)
    if isinstance(event, SetMode):
        return _on_set_mode(state, event, config, now_s)
    raise TypeError(f"unknown mode event {event!r}")


# ---------------------------------------------------------------- reporting


def behaviour(state: ModeState) -> Behaviour:
    """What the vehicle must be doing in ``state``."""
    mode = state.mode
    if mode is Phase.FAILSAFE:
        if state.failsafe_action is FailsafeAction.LAND:
            return Behaviour.LAND
        if state.failsafe_action is FailsafeAction.HOLD:
            return Behaviour.HOLD
        mode = state.resume_mode
    return _BEHAVIOUR[mode]


_BEHAVIOUR = {
    Phase.BOOT: Behaviour.IDLE,
    Phase.STANDBY: Behaviour.IDLE,
    Phase.ARMED: Behaviour.GROUND,
    Phase.TAKEOFF: Behaviour.CLIMB,
    Phase.FORMATION: Behaviour.FORMATION,
    Phase.MISSION: Behaviour.FORMATION,
    Phase.RTL: Behaviour.RETURN,
    Phase.LAND: Behaviour.LAND,
    Phase.HOLD: Behaviour.HOLD,
}

_FLIGHT_MODE = {
    Phase.BOOT: FlightMode.HOLD,
    Phase.STANDBY: FlightMode.HOLD,
    Phase.ARMED: FlightMode.HOLD,
    Phase.HOLD: FlightMode.HOLD,
    Phase.TAKEOFF: FlightMode.TAKEOFF,
    Phase.FORMATION: FlightMode.FORMATION,
    Phase.MISSION: FlightMode.MISSION,
    Phase.RTL: FlightMode.RTL,
    Phase.LAND: FlightMode.LAND,
}
_FAILSAFE_MODE = {FailsafeAction.HOLD: FlightMode.HOLD, FailsafeAction.LAND: FlightMode.LAND}


def flight_mode(state: ModeState) -> FlightMode:
    """The flight mode a client sees (HEARTBEAT.custom_mode): a failsafe shows the mode its
    action switched to (CONTINUE: the mode it continues)."""
    if state.mode is Phase.FAILSAFE:
        mode = _FAILSAFE_MODE.get(state.failsafe_action)
        return _FLIGHT_MODE[state.resume_mode] if mode is None else mode
    return _FLIGHT_MODE[state.mode]


def intended_mode(state: ModeState) -> FlightMode:
    """CURRENT_MODE.intended_custom_mode: the mode last commanded, which differs from the
    shown one while a failsafe overrides it (the mode it left) or while TAKEOFF climbs for
    a mission or the formation."""
    if state.mode is Phase.FAILSAFE:
        return _FLIGHT_MODE[state.resume_mode]
    if state.mode is Phase.TAKEOFF:
        return _FLIGHT_MODE[state.after_takeoff]
    return _FLIGHT_MODE[state.mode]


def base_mode(state: ModeState) -> int:
    """HEARTBEAT.base_mode: CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed, and AUTO, GUIDED
    and STABILIZE when airborne (every airborne mode is autonomous, as PX4 reports its
    AUTO modes)."""
    flags = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if state.armed:
        flags |= MAV_MODE_FLAG_SAFETY_ARMED
    if state.airborne:
        flags |= (
            MAV_MODE_FLAG_AUTO_ENABLED
            | MAV_MODE_FLAG_GUIDED_ENABLED
            | MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    return flags


def custom_mode(state: ModeState) -> int:
    """HEARTBEAT.custom_mode: the FORMATION_CUSTOM_MODE value of :func:`flight_mode`."""
    return int(flight_mode(state))


def system_status(state: ModeState) -> int:
    """HEARTBEAT.system_status: BOOT, STANDBY (on the ground, armed or not), ACTIVE
    (airborne) or CRITICAL (failsafe), as docs/protocol.md section 6.1 specifies."""
    if state.mode is Phase.BOOT:
        return MAV_STATE_BOOT
    if state.mode is Phase.FAILSAFE:
        return MAV_STATE_CRITICAL
    return MAV_STATE_ACTIVE if state.airborne else MAV_STATE_STANDBY


def landed_state(state: ModeState) -> LandedState:
    """EXTENDED_SYS_STATE.landed_state."""
    if not state.airborne:
        return LandedState.ON_GROUND
    if state.landed_since_s is not None:
        return LandedState.ON_GROUND
    if state.mode is Phase.TAKEOFF:
        return LandedState.TAKEOFF
    if behaviour(state) is Behaviour.LAND:
        return LandedState.LANDING
    return LandedState.IN_AIR
