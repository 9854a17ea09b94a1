"""The FC mode state machine (firmware_model.modes): transitions, rejections, failsafes."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model import modes
from firmware_model.mavlink import dialect
from firmware_model.modes import (
    Arm,
    Behaviour,
    Disarm,
    EllipseReceived,
    FailsafeAction,
    FlightMode,
    GcsHeartbeat,
    Land,
    LandedState,
    ModeConfig,
    NavigationFault,
    Phase,
    SetMode,
    StartMission,
    Takeoff,
    Tick,
    transition,
)

CFG = ModeConfig(boot_time_s=1.0, ellipse_timeout_s=1.0, gcs_timeout_s=5.0)
GROUND = Tick(altitude_m=0.0, landed=True)


def run(state: modes.ModeState, event: modes.ModeEvent, now: float, cfg: ModeConfig = CFG):
    outcome = transition(state, event, cfg, now)
    return outcome.state, outcome


def standby(now: float = 1.0) -> modes.ModeState:
    state, _ = run(modes.initial_state(0.0), GROUND, now)
    assert state.mode is Phase.STANDBY
    return state


def airborne_hold(now: float = 3.0, cfg: ModeConfig = CFG) -> modes.ModeState:
    state = standby()
    state, _ = run(state, GcsHeartbeat(), 1.0, cfg)
    state, _ = run(state, Arm(estimator_healthy=True), 1.0, cfg)
    state, _ = run(state, Takeoff(1.5), 1.0, cfg)
    state, _ = run(state, GcsHeartbeat(), now, cfg)
    state, _ = run(state, Tick(1.5, False), now, cfg)
    assert state.mode is Phase.HOLD
    return state


def test_constants_match_the_dialect() -> None:
    assert modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert modes.MAV_MODE_FLAG_SAFETY_ARMED == dialect.MAV_MODE_FLAG_SAFETY_ARMED
    assert modes.MAV_MODE_FLAG_AUTO_ENABLED == dialect.MAV_MODE_FLAG_AUTO_ENABLED
    assert modes.MAV_STATE_CRITICAL == dialect.MAV_STATE_CRITICAL
    for mode in FlightMode:
        assert getattr(dialect, f"FORMATION_CUSTOM_MODE_{mode.name}") == mode.value
    for action in FailsafeAction:
        assert getattr(dialect, f"FORMATION_FAILSAFE_ACTION_{action.name}") == action.value
    for landed in LandedState:
        assert getattr(dialect, f"MAV_LANDED_STATE_{landed.name}") == landed.value


def test_boot_then_standby_after_boot_time() -> None:
    state = modes.initial_state(0.0)
    assert modes.system_status(state) == dialect.MAV_STATE_BOOT
    state, _ = run(state, GROUND, 0.5)
    assert state.mode is Phase.BOOT
    state, _ = run(state, GROUND, 1.0)
    assert state.mode is Phase.STANDBY
    assert modes.system_status(state) == dialect.MAV_STATE_STANDBY
    assert modes.base_mode(state) == dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_arming_rules() -> None:
    state, outcome = run(modes.initial_state(0.0), Arm(True), 0.1)
    assert not outcome.accepted and outcome.temporary and "boot" in outcome.reason
    state = standby()
    _, outcome = run(state, Arm(estimator_healthy=False), 1.1)
    assert not outcome.accepted and "estimator" in outcome.reason and not outcome.temporary
    state, outcome = run(state, Arm(estimator_healthy=True), 1.1)
    assert outcome.accepted and state.mode is Phase.ARMED and state.armed
    assert modes.base_mode(state) & dialect.MAV_MODE_FLAG_SAFETY_ARMED
    assert modes.system_status(state) == dialect.MAV_STATE_STANDBY  # armed, on the ground
    same, outcome = run(state, Arm(True), 1.2)
    assert outcome.accepted and same == state
    state, outcome = run(state, Disarm(), 1.3)
    assert outcome.accepted and state.mode is Phase.STANDBY


def test_takeoff_climbs_then_holds_and_reports_landed_state() -> None:
    state = standby()
    _, outcome = run(state, Takeoff(1.5), 1.1)
    assert not outcome.accepted and outcome.reason == "not armed"
    state, _ = run(state, Arm(True), 1.1)
    _, outcome = run(state, Takeoff(-1.0), 1.2)
    assert not outcome.accepted
    state, outcome = run(state, Takeoff(1.5), 1.2)
    assert state.mode is Phase.TAKEOFF and state.takeoff_alt_m == 1.5
    assert modes.landed_state(state) is LandedState.TAKEOFF
    assert modes.behaviour(state) is Behaviour.CLIMB
    assert modes.system_status(state) == dialect.MAV_STATE_ACTIVE
    state, _ = run(state, Tick(1.0, False), 2.0)
    assert state.mode is Phase.TAKEOFF
    state, _ = run(state, Tick(1.45, False), 2.5)
    assert state.mode is Phase.HOLD
    assert modes.landed_state(state) is LandedState.IN_AIR
    assert modes.base_mode(state) & dialect.MAV_MODE_FLAG_AUTO_ENABLED
    _, outcome = run(state, Takeoff(2.0), 2.6)
    assert not outcome.accepted and outcome.reason == "already airborne"
    _, outcome = run(state, Disarm(), 2.6)
    assert not outcome.accepted and "land first" in outcome.reason
    forced, outcome = run(state, Disarm(force=True), 2.6)
    assert outcome.accepted and forced.mode is Phase.STANDBY


def test_mission_start_takes_off_into_formation() -> None:
    state = standby()
    state, _ = run(state, Arm(True), 1.1)
    state, _ = run(state, StartMission(2.0, FailsafeAction.LAND), 1.2)
    assert state.mode is Phase.TAKEOFF and state.after_takeoff is Phase.MISSION
    assert modes.flight_mode(state) is FlightMode.TAKEOFF
    assert modes.intended_mode(state) is FlightMode.MISSION
    assert state.flight_failsafe_action is FailsafeAction.LAND
    state, _ = run(state, Tick(2.0, False), 3.0)
    assert state.mode is Phase.MISSION
    assert modes.behaviour(state) is Behaviour.FORMATION
    assert modes.custom_mode(state) == dialect.FORMATION_CUSTOM_MODE_MISSION


def test_set_mode_formation_from_hold_and_land_cycle() -> None:
    state = airborne_hold()
    state, outcome = run(state, SetMode(FlightMode.FORMATION, 1.5), 3.1)
    assert outcome.accepted and state.mode is Phase.FORMATION
    state, outcome = run(state, SetMode(FlightMode.HOLD, 1.5), 3.2)
    assert state.mode is Phase.HOLD
    state, outcome = run(state, Land(), 3.3)
    assert state.mode is Phase.LAND
    assert modes.landed_state(state) is LandedState.LANDING
    state, _ = run(state, Tick(0.0, True), 4.0)
    assert state.mode is Phase.LAND
    assert modes.landed_state(state) is LandedState.ON_GROUND
    state, _ = run(state, Tick(0.0, True), 4.5)
    assert state.mode is Phase.LAND
    state, _ = run(state, Tick(0.0, True), 5.0)
    assert state.mode is Phase.STANDBY and not state.armed
    _, outcome = run(state, Land(), 5.1)
    assert not outcome.accepted and outcome.reason == "not airborne"


def test_ellipse_timeout_failsafe_hold_needs_operator() -> None:
    state = airborne_hold()
    state, _ = run(state, EllipseReceived(), 3.0)
    state, _ = run(state, SetMode(FlightMode.FORMATION, 1.5), 3.0)
    state, _ = run(state, GcsHeartbeat(), 3.5)
    state, _ = run(state, Tick(1.5, False), 3.9)
    assert state.mode is Phase.FORMATION
    state, _ = run(state, Tick(1.5, False), 4.1)
    assert state.mode is Phase.FAILSAFE
    assert state.failsafe_action is FailsafeAction.HOLD
    assert "ellipse" in state.failsafe_reason
    assert modes.system_status(state) == dialect.MAV_STATE_CRITICAL
    assert modes.behaviour(state) is Behaviour.HOLD
    # the cause clearing does not end a HOLD failsafe by itself
    state, _ = run(state, EllipseReceived(), 4.2)
    state, _ = run(state, Tick(1.5, False), 4.3)
    assert state.mode is Phase.FAILSAFE
    state, outcome = run(state, StartMission(1.5), 4.3)
    assert outcome.accepted and state.mode is Phase.MISSION


def test_failsafe_exit_denied_while_cause_active() -> None:
    state = airborne_hold()
    state, _ = run(state, SetMode(FlightMode.FORMATION, 1.5), 3.0)
    state, _ = run(state, GcsHeartbeat(), 4.0)
    state, _ = run(state, Tick(1.5, False), 4.5)
    assert state.mode is Phase.FAILSAFE
    _, outcome = run(state, SetMode(FlightMode.FORMATION, 1.5), 4.6)
    assert not outcome.accepted and outcome.temporary and "ellipse" in outcome.reason
    # HOLD is the mode the failsafe shows already: accepted, nothing changes
    held, outcome = run(state, SetMode(FlightMode.HOLD, 1.5), 4.6)
    assert outcome.accepted and held == state
    assert modes.flight_mode(state) is FlightMode.HOLD
    assert modes.intended_mode(state) is FlightMode.FORMATION
    state, outcome = run(state, SetMode(FlightMode.LAND, 1.5), 4.6)  # always allowed
    assert outcome.accepted and state.mode is Phase.LAND and modes.system_status(state) == 4


def test_continue_failsafe_keeps_flying_and_recovers_by_itself() -> None:
    cfg = ModeConfig(failsafe_action=FailsafeAction.CONTINUE)
    state = airborne_hold(cfg=cfg)
    state, _ = run(state, EllipseReceived(), 3.0, cfg)
    state, _ = run(state, SetMode(FlightMode.FORMATION, 1.5), 3.0, cfg)
    state, _ = run(state, GcsHeartbeat(), 4.0, cfg)
    state, _ = run(state, Tick(1.5, False), 4.5, cfg)
    assert state.mode is Phase.FAILSAFE
    assert modes.behaviour(state) is Behaviour.FORMATION
    assert modes.landed_state(state) is LandedState.IN_AIR
    state, _ = run(state, EllipseReceived(), 4.6, cfg)
    state, _ = run(state, Tick(1.5, False), 4.7, cfg)
    assert state.mode is Phase.FORMATION and state.failsafe_reason == ""


def test_gcs_loss_failsafe_land_ends_disarmed() -> None:
    cfg = ModeConfig(failsafe_action=FailsafeAction.LAND, gcs_timeout_s=2.0, disarm_delay_s=0.5)
    state = airborne_hold(cfg=cfg)
    state, _ = run(state, Tick(1.5, False), 4.9, cfg)
    assert state.mode is Phase.HOLD
    state, _ = run(state, Tick(1.5, False), 5.1, cfg)
    assert state.mode is Phase.FAILSAFE and "GCS" in state.failsafe_reason
    assert modes.behaviour(state) is Behaviour.LAND
    assert modes.landed_state(state) is LandedState.LANDING
    state, _ = run(state, Tick(0.0, True), 7.0, cfg)
    state, _ = run(state, Tick(0.0, True), 7.6, cfg)
    assert state.mode is Phase.STANDBY and not state.armed


def test_flight_failsafe_override_from_mission() -> None:
    state = standby()
    state, _ = run(state, GcsHeartbeat(), 1.0)
    state, _ = run(state, Arm(True), 1.0)
    state, _ = run(state, StartMission(1.0, FailsafeAction.LAND), 1.0)
    state, _ = run(state, Tick(1.0, False), 1.5)
    assert state.mode is Phase.MISSION
    state, _ = run(state, Tick(1.0, False), 2.6)
    assert state.mode is Phase.FAILSAFE
    assert state.failsafe_action is FailsafeAction.LAND


def test_timeouts_zero_disable_failsafes() -> None:
    cfg = ModeConfig(ellipse_timeout_s=0.0, gcs_timeout_s=0.0)
    state = airborne_hold(cfg=cfg)
    state, _ = run(state, SetMode(FlightMode.FORMATION, 1.5), 3.0, cfg)
    state, _ = run(state, Tick(1.5, False), 1000.0, cfg)
    assert state.mode is Phase.FORMATION


def test_no_ellipse_failsafe_outside_formation() -> None:
    state = airborne_hold()
    state, _ = run(state, GcsHeartbeat(), 4.0)
    state, _ = run(state, Tick(1.5, False), 6.0)
    assert state.mode is Phase.HOLD


def test_land_mode_ignores_gcs_loss() -> None:
    state = airborne_hold()
    state, _ = run(state, Land(), 3.1)
    state, _ = run(state, Tick(1.0, False), 30.0)
    assert state.mode is Phase.LAND


def test_unknown_event_type_raises() -> None:
    with pytest.raises(TypeError):
        transition(standby(), object(), CFG, 1.0)  # type: ignore[arg-type]


EVENTS = st.one_of(
    st.builds(Tick, st.floats(0, 3), st.booleans()),
    st.builds(Arm, st.booleans()),
    st.builds(Disarm, st.booleans()),
    st.builds(Takeoff, st.floats(-1, 3)),
    st.just(Land()),
    st.builds(StartMission, st.floats(0.1, 3), st.sampled_from([None, *FailsafeAction])),
    st.builds(SetMode, st.sampled_from(list(FlightMode)), st.floats(0.1, 3)),
    st.just(EllipseReceived()),
    st.just(GcsHeartbeat()),
    st.builds(NavigationFault, st.sampled_from(["", "estimator diverged"])),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(EVENTS, st.floats(0.0, 2.0)), max_size=40))
def test_invariants_under_random_event_sequences(steps) -> None:
    state = modes.initial_state(0.0)
    now = 0.0
    for event, dt in steps:
        now += dt
        outcome = transition(state, event, CFG, now)
        if not outcome.accepted:
            assert outcome.state == state and outcome.reason
        state = outcome.state
        armed_flag = bool(modes.base_mode(state) & dialect.MAV_MODE_FLAG_SAFETY_ARMED)
        assert armed_flag == state.armed
        shown = FlightMode(modes.custom_mode(state))  # always one of the six
        if not state.airborne:
            assert shown is FlightMode.HOLD, "on the ground the mode is HOLD"
        if isinstance(event, SetMode) and outcome.accepted:
            assert shown is event.mode or state.mode is Phase.TAKEOFF or not state.airborne
        assert (modes.system_status(state) == dialect.MAV_STATE_CRITICAL) == (
            state.mode is Phase.FAILSAFE
        )
        assert (modes.behaviour(state) is Behaviour.IDLE) == (not state.armed)
        if not state.airborne:
            assert modes.landed_state(state) is LandedState.ON_GROUND
        assert math.isfinite(state.entered_s)
        if isinstance(event, Tick) and state.navigation_fault:  # never flown on
            assert modes.behaviour(state) not in (Behaviour.FORMATION, Behaviour.CLIMB)


# ---------------------------------------------------------------- quiet_until_s

stamps = st.one_of(st.just(-math.inf), st.floats(min_value=0.0, max_value=100.0))


@st.composite
def any_state(draw) -> modes.ModeState:
    return modes.ModeState(
        mode=draw(st.sampled_from(list(Phase))),
        entered_s=draw(st.floats(min_value=0.0, max_value=100.0)),
        boot_s=draw(st.floats(min_value=0.0, max_value=10.0)),
        takeoff_alt_m=draw(st.floats(min_value=0.5, max_value=3.0)),
        failsafe_action=draw(st.sampled_from(list(FailsafeAction))),
        resume_mode=draw(st.sampled_from([Phase.FORMATION, Phase.HOLD])),
        last_ellipse_s=draw(stamps),
        last_gcs_s=draw(stamps),
        landed_since_s=draw(st.one_of(st.none(), st.floats(min_value=0.0, max_value=100.0))),
        navigation_fault=draw(st.sampled_from(["", "estimator diverged"])),
    )


@given(
    state=any_state(),
    ellipse_timeout=st.sampled_from([0.0, 0.3, 1.0, 2.5]),
    gcs_timeout=st.sampled_from([0.0, 1.0, 5.0]),
    now=st.floats(min_value=0.0, max_value=120.0),
    later=st.floats(min_value=0.0, max_value=30.0),
    altitude=st.floats(min_value=-0.1, max_value=4.0),
    landed=st.booleans(),
)
@settings(max_examples=600, deadline=None)
def test_no_tick_before_quiet_until_changes_the_state(
    state, ellipse_timeout, gcs_timeout, now, later, altitude, landed
) -> None:
    """The FC skips mode Ticks before quiet_until_s: any Tick then must be a no-op."""
    config = ModeConfig(ellipse_timeout_s=ellipse_timeout, gcs_timeout_s=gcs_timeout)
    quiet = modes.quiet_until_s(state, config, now)
    tick = Tick(altitude_m=altitude, landed=landed)
    near_the_end = quiet - later / 10.0  # just before the promised end, where errors show
    for t in (now + later, near_the_end) if math.isfinite(quiet) else (now + later,):
        if now <= t < quiet:
            assert transition(state, tick, config, t).state == state


def test_quiet_until_is_the_failsafe_timeout_in_formation() -> None:
    config = ModeConfig(ellipse_timeout_s=1.0, gcs_timeout_s=5.0)
    state = modes.ModeState(
        mode=Phase.FORMATION, entered_s=10.0, last_ellipse_s=20.0, last_gcs_s=19.0
    )
    quiet = modes.quiet_until_s(state, config, 20.0)
    assert quiet == pytest.approx(21.0, abs=1e-5)  # the ellipse timeout comes first
    tick = Tick(altitude_m=1.5, landed=False)
    assert transition(state, tick, config, 21.01).state.mode is Phase.FAILSAFE
    assert modes.quiet_until_s(state, replace(config, ellipse_timeout_s=0.0), 20.0) == (
        pytest.approx(24.0, abs=1e-5)  # only the GCS heartbeat timeout is left
    )
    for mode in (Phase.TAKEOFF, Phase.LAND):  # altitude decides: every Tick
        assert modes.quiet_until_s(replace(state, mode=mode), config, 20.0) == -math.inf
    assert modes.quiet_until_s(replace(state, mode=Phase.STANDBY), config, 20.0) == (math.inf)


# ---------------------------------------------------------------- navigation faults


def formation(cfg: ModeConfig = CFG, now: float = 3.0) -> modes.ModeState:
    state, outcome = run(airborne_hold(now, cfg), StartMission(1.5), now, cfg)
    assert outcome.accepted and state.mode is Phase.MISSION
    state, _ = run(state, EllipseReceived(), now, cfg)
    return state


@pytest.mark.parametrize(
    ("action", "expected"),
    [
        (FailsafeAction.HOLD, FailsafeAction.HOLD),
        (FailsafeAction.LAND, FailsafeAction.LAND),
        (FailsafeAction.CONTINUE, FailsafeAction.LAND),  # never flown on: land
    ],
)
def test_navigation_fault_fails_safe_and_never_continues(action, expected) -> None:
    cfg = replace(CFG, failsafe_action=action)
    state = formation(cfg)
    state, _ = run(state, NavigationFault("no vision fix (dead reckoning)"), 3.1, cfg)
    assert modes.quiet_until_s(state, cfg, 3.1) == -math.inf  # the next Tick must act
    state, _ = run(state, Tick(1.5, False), 3.1, cfg)
    assert state.mode is Phase.FAILSAFE and state.failsafe_action is expected
    assert "dead reckoning" in state.failsafe_reason
    assert modes.behaviour(state) is not Behaviour.FORMATION


def test_navigation_fault_in_a_continue_failsafe_turns_it_into_landing() -> None:
    """The ground station is gone: the ellipse is lost (CONTINUE flies on), then the
    estimator has dead-reckoned too long: the vehicle must land."""
    cfg = replace(CFG, failsafe_action=FailsafeAction.CONTINUE)
    state = formation(cfg)
    state, _ = run(state, Tick(1.5, False), 4.5, cfg)  # 1.5 s without an ellipse
    assert state.mode is Phase.FAILSAFE
    assert state.failsafe_action is FailsafeAction.CONTINUE
    assert modes.behaviour(state) is Behaviour.FORMATION
    state, _ = run(state, NavigationFault("no vision fix (dead reckoning)"), 5.0, cfg)
    assert modes.quiet_until_s(state, cfg, 5.0) == -math.inf
    state, _ = run(state, Tick(1.5, False), 5.0, cfg)
    assert state.failsafe_action is FailsafeAction.LAND
    assert modes.behaviour(state) is Behaviour.LAND
    assert state.failsafe_reason == "ellipse lost, no vision fix (dead reckoning)"
    state, _ = run(state, EllipseReceived(), 5.1, cfg)  # the cause clearing does not resume
    state, _ = run(state, NavigationFault(""), 5.1, cfg)
    state, _ = run(state, Tick(1.0, False), 5.2, cfg)
    assert modes.behaviour(state) is Behaviour.LAND
    state, _ = run(state, Tick(0.0, True), 6.0, cfg)
    state, _ = run(state, Tick(0.0, True), 7.1, cfg)
    assert state.mode is Phase.STANDBY


def test_navigation_fault_refuses_takeoff_and_formation_until_cleared() -> None:
    state = standby()
    state, _ = run(state, GcsHeartbeat(), 1.0)
    state, _ = run(state, Arm(estimator_healthy=True), 1.0)
    state, _ = run(state, NavigationFault("estimator not initialised"), 1.1)
    for event in (Takeoff(1.5), StartMission(1.5), SetMode(FlightMode.FORMATION, 1.5)):
        _, outcome = run(state, event, 1.2)
        assert not outcome.accepted and outcome.temporary and "navigation" in outcome.reason
    state, _ = run(state, Disarm(), 1.3)  # disarming forgets it
    assert state.mode is Phase.STANDBY and state.navigation_fault == ""
    hold = airborne_hold()
    hold, _ = run(hold, NavigationFault("guidance command not finite"), 3.0)
    _, outcome = run(hold, StartMission(1.5), 3.0)
    assert not outcome.accepted
    cleared, _ = run(hold, NavigationFault(""), 3.1)
    assert run(cleared, StartMission(1.5), 3.1)[1].accepted


def test_land_goes_on_landing_through_a_navigation_fault() -> None:
    state, _ = run(airborne_hold(), Land(), 3.0)
    state, _ = run(state, NavigationFault("estimate not finite"), 3.1)
    state, _ = run(state, Tick(1.0, False), 3.2)
    assert state.mode is Phase.LAND
