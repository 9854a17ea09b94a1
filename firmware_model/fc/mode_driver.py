"""The FC's mode machine at work: events in, the vehicle asked, failsafes announced.

``firmware_model.modes`` is the pure state machine; :class:`ModeDriver` holds the FC's
state and configuration and drives the vehicle (``VehicleInterface``) through it:

* a commanded change (:meth:`ModeDriver.apply`) commits only if the mode machine and then
  the vehicle accept it (a refusal is the command's DENIED reason);
* the mode machine's own checks (altitude reached, landed, timeouts) run at 50 Hz in
  :meth:`ModeDriver.update`, skipped while no Tick can change the state
  (``modes.quiet_until_s``); a vehicle that refuses an automatic change is logged;
* while armed, a change of the vehicle's navigation fault is handed to the mode machine
  at 10 Hz (a failsafe cause) and announced in a STATUSTEXT, as is every new failsafe.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace

from firmware_model import modes
from firmware_model.fc.interface import VehicleInterface, VehicleReply
from firmware_model.fc.mission_runner import MissionRunner
from firmware_model.fc.mission_service import MissionService
from firmware_model.fc.statustext import statustext
from firmware_model.mavlink import Message, dialect
from firmware_model.modes import Behaviour, FailsafeAction, Phase
from firmware_model.schedule import Anchor, Periodic

log = logging.getLogger(__name__)

Msg = Message

MODE_CHECK_PERIOD_S = 0.02
"""The mode machine's own checks (altitude reached, landed, timeouts) run at 50 Hz."""
NAVIGATION_CHECK_PERIOD_S = 0.1
"""The vehicle's navigation fault is asked for at 10 Hz while armed (it costs an estimator
health evaluation; the vehicle itself stops steering at once on a non-finite state)."""
MODE_PARAMS = frozenset({"FS_ACTION", "FS_ELL_TIMEOUT", "FS_GCS_TIMEOUT", "LND_DISARM_S"})
"""The FC parameters that configure the mode machine."""


class ModeDriver:
    """One FC's mode state, its configuration, and the vehicle it drives."""

    def __init__(
        self,
        sysid: int,
        vehicle: VehicleInterface,
        missions: MissionService,
        runner: MissionRunner,
        on_armed: Callable[[float], None],
        home_m: Callable[[], tuple[float, float, float]],
        *,
        boot_time_s: float,
        now_s: float,
    ) -> None:
        self.sysid = sysid
        self.vehicle = vehicle
        self.missions = missions
        self.runner = runner
        self._on_armed = on_armed
        self._home_m = home_m
        self.state = modes.initial_state(now_s)
        self.config = modes.ModeConfig(boot_time_s=boot_time_s)
        self._quiet_for: tuple[modes.ModeState | None, modes.ModeConfig | None] = (None, None)
        self._quiet_until_s = 0.0  # ticks before this cannot change _quiet_for's state
        self._checks = Periodic(period_s=MODE_CHECK_PERIOD_S, anchor=Anchor.FIRING, start_s=now_s)
        self._navigation_checks = Periodic(
            period_s=NAVIGATION_CHECK_PERIOD_S, anchor=Anchor.FIRING, start_s=now_s
        )

    # ------------------------------------------------------------------ configuration

    def set_param(self, name: str, value: float) -> None:
        """A mode parameter (:data:`MODE_PARAMS`) into the configuration."""
        cfg = self.config
        if name == "FS_ACTION":
            cfg = replace(cfg, failsafe_action=FailsafeAction(int(value)))
        elif name == "FS_ELL_TIMEOUT":
            cfg = replace(cfg, ellipse_timeout_s=value)
        elif name == "FS_GCS_TIMEOUT":
            cfg = replace(cfg, gcs_timeout_s=value)
        elif name == "LND_DISARM_S":
            cfg = replace(cfg, disarm_delay_s=value)
        self.config = cfg

    # ------------------------------------------------------------------ events

    def note(self, event: modes.ModeEvent, now_s: float) -> None:
        """An event that changes only the mode state (GCS heartbeat, ellipse received)."""
        self.state = modes.transition(self.state, event, self.config, now_s).state

    def apply(self, event: modes.ModeEvent, now_s: float) -> modes.Outcome:
        """Commanded change: commit only if the mode machine and the vehicle accept it."""
        outcome = modes.transition(self.state, event, self.config, now_s)
        if not outcome.accepted:
            return outcome
        if outcome.state is self.state and isinstance(event, modes.StartMission | modes.SetMode):
            self.runner.resume(now_s)  # MISSION_START in MISSION: a paused mission goes on
        reply = self._enact(self.state, outcome.state, now_s)
        if not reply.accepted:
            return modes.Outcome(self.state, accepted=False, reason=reply.reason)
        self._commit(outcome.state, now_s)
        return outcome

    def arm_would_be_accepted(self, now_s: float) -> bool:
        """SYS_STATUS's pre-arm check: armed, or an Arm now would be accepted (booted and
        the estimator healthy: the same judgement as MAV_CMD_COMPONENT_ARM_DISARM)."""
        if self.state.armed:
            return True
        healthy = self.vehicle.sensor_health(now_s).estimator_ok
        return modes.transition(self.state, modes.Arm(healthy), self.config, now_s).accepted

    def mission_changed(self, now_s: float) -> None:
        """The stored mission or its current item changed: a flying vehicle takes it (MISSION
        restarts its executor there, FORMATION flies the new mission's orbit)."""
        flying = modes.behaviour(self.state) is Behaviour.FORMATION
        if self._runs_mission(self.state):
            self._start_mission(now_s)
            return
        self.runner.stop()
        if flying and self.missions.items:
            self.vehicle.request_formation(
                self.runner.formation_items(), self.missions.current_seq, now_s
            )
        self.missions.executing = bool(self.missions.items) and flying

    def _runs_mission(self, state: modes.ModeState) -> bool:
        """MISSION flies the stored mission through the executor; without one (and in
        FORMATION) the vehicle flies the formation on the FORMATION_ELLIPSE stream."""
        flying = modes.behaviour(state) is Behaviour.FORMATION
        return flying and _flown_phase(state) is Phase.MISSION and bool(self.missions.items)

    def _start_mission(self, now_s: float) -> None:
        reply = self.runner.start(now_s)
        if not reply.accepted:
            log.warning("FC %d: mission not started: %s", self.sysid, reply.reason)

    # ------------------------------------------------------------------ 50 Hz

    def update(self, now_s: float) -> list[Msg]:
        """The mode machine's own checks when due; [] or the STATUSTEXTs they announce."""
        if not self._checks.due(now_s):
            return []
        out = self._check_navigation(now_s)
        out += self._mission_tick(now_s)
        state, config = self.state, self.config
        judged_state, judged_config = self._quiet_for
        if state is not judged_state or config is not judged_config:  # changed: ask again
            self._quiet_for = (state, config)
            self._quiet_until_s = modes.quiet_until_s(state, config, now_s)
        if now_s < self._quiet_until_s:
            return out  # no Tick can change the mode yet (time-driven transitions only)
        vehicle = self.vehicle.state(now_s)
        event = modes.Tick(altitude_m=vehicle.position_m[2], landed=vehicle.landed)
        old = self.state
        new = modes.transition(old, event, self.config, now_s).state
        if new == old:
            return out
        reply = self._enact(old, new, now_s)
        if not reply.accepted:
            log.warning("FC %d: vehicle refused %s: %s", self.sysid, new.mode.name, reply.reason)
        self._commit(new, now_s)
        if new.mode is Phase.FAILSAFE and (
            old.mode is not Phase.FAILSAFE or new.failsafe_action is not old.failsafe_action
        ):
            shown = modes.flight_mode(new).name
            if new.failsafe_action is FailsafeAction.CONTINUE:
                text = f"Failsafe: {new.failsafe_reason} -> continue {shown}"
            else:
                text = f"Failsafe: {new.failsafe_reason} -> {shown}"
            log.warning("FC %d: %s", self.sysid, text)
            out.extend(statustext(text, dialect.MAV_SEVERITY_CRITICAL))
        return out

    def _mission_tick(self, now_s: float) -> list[Msg]:
        """The mission executor's step (MISSION mode); its mode event applied, its leg kind
        told to the mode machine (``modes.MissionLeg``)."""
        out, event = self.runner.tick(now_s)
        if event is not None:
            outcome = self.apply(event, now_s)
            if not outcome.accepted:
                log.warning("FC %d: mission's %s refused: %s", self.sysid, event, outcome.reason)
        if self.runner.running:
            self.note(modes.MissionLeg(self.runner.formation_leg), now_s)
        return out

    def _check_navigation(self, now_s: float) -> list[Msg]:
        """While armed, hand a change of the vehicle's navigation fault to the mode machine
        (a failsafe cause, modes.NavigationFault) and announce it; [] or one STATUSTEXT."""
        if not self.state.armed or not self._navigation_checks.due(now_s):
            return []
        fault = self.vehicle.navigation_fault(now_s)
        previous = self.state.navigation_fault
        if fault == previous:
            return []
        self.note(modes.NavigationFault(fault), now_s)
        if fault:
            log.warning("FC %d: navigation fault: %s", self.sysid, fault)
            return [*statustext(f"Navigation: {fault}", dialect.MAV_SEVERITY_CRITICAL)]
        log.info("FC %d: navigation fault cleared (%s)", self.sysid, previous)
        return [*statustext(f"Navigation OK: {previous} cleared", dialect.MAV_SEVERITY_NOTICE)]

    # ------------------------------------------------------------------ the vehicle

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
        if after is Behaviour.FORMATION and self._runs_mission(new):
            return self.runner.start(now_s)
        if after is Behaviour.FORMATION:
            self.missions.restart()
            return v.request_formation(
                self.runner.formation_items(), self.missions.current_seq, now_s
            )
        if after is Behaviour.HOLD:
            return v.request_hold(now_s)
        if after is Behaviour.RETURN:
            return v.request_return(self._home_m(), now_s)
        return v.request_land(now_s)

    def _commit(self, new: modes.ModeState, now_s: float) -> None:
        old = self.state
        self.state = new
        if new.armed and not old.armed:
            self._on_armed(now_s)
        self._follow_mission(old, new, now_s)
        if new.mode is not old.mode:
            log.info(
                "FC %d: %s -> %s (mode %s)",
                self.sysid,
                old.mode.name,
                new.mode.name,
                modes.flight_mode(new).name,
            )

    def _follow_mission(self, old: modes.ModeState, new: modes.ModeState, now_s: float) -> None:
        """Keep the mission runner in step with the committed mode: running while MISSION is
        flown (and while its LAND / RTL item's mode lands), stopped otherwise."""
        runner = self.runner
        flying = modes.behaviour(new) is Behaviour.FORMATION
        mission = self._runs_mission(new)
        if mission and not runner.running:
            self._start_mission(now_s)  # (FORMATION -> MISSION: the same behaviour)
        elif not mission:
            landing_item = runner.handed_over and modes.behaviour(new) in (
                Behaviour.LAND,
                Behaviour.RETURN,
            )
            if not landing_item:
                runner.stop()
            if flying and self._runs_mission(old):
                # MISSION -> FORMATION: the same behaviour, the formation flight at once
                self.vehicle.request_formation(
                    self.runner.formation_items(), self.missions.current_seq, now_s
                )
            if not landing_item:
                self.missions.executing = bool(self.missions.items) and flying


def _flown_phase(state: modes.ModeState) -> Phase:
    """The phase whose flight the vehicle flies (FAILSAFE CONTINUE: the resumed one)."""
    return state.resume_mode if state.mode is Phase.FAILSAFE else state.mode
