"""The FC's mission tick: the executor run in MISSION mode, its legs handed to the vehicle.

:class:`MissionRunner` starts a :class:`~firmware_model.mission_executor.MissionExecutor`
on the stored mission when MISSION mode begins (or the mission / its current item changes
while flying it), steps it at the mode-check rate (50 Hz) on the vehicle's estimate, and:

* hands each new leg to the vehicle: GoTo -> ``request_goto``, HoldAt -> ``request_hold``
  (``request_turn`` when it has a heading), Formation -> ``request_formation`` (the orbit
  item's formation flight), and LandAt / ReturnHome as mode events (LAND, RTL) the mode
  driver applies, so landing and the automatic disarm are the mode machine's; the runner
  keeps watching for the touchdown that reaches those items;
* sends MISSION_ITEM_REACHED for each reached item and MISSION_CURRENT whenever the current
  item or the mission state changes (the MissionService's 1 Hz stream does the rest);
* tells the mode machine whether the leg is the formation (``modes.MissionLeg``: the
  ellipse-loss failsafe applies only then);
* a target outside the envelope at execution: STATUSTEXT and mode HOLD.

It also flies DO_REPOSITION in HOLD (:meth:`MissionRunner.reposition`: a GoTo, then the
hold there once arrived, no mission reports) and applies DO_CHANGE_SPEED commands to a
flying mission (:meth:`MissionRunner.change_speed`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import replace

from firmware_model import modes
from firmware_model.fc.interface import VehicleInterface, VehicleReply
from firmware_model.fc.mission_service import MissionService
from firmware_model.fc.statustext import statustext
from firmware_model.mavlink import Message, dialect
from firmware_model.mission import FrameReference, MissionItem, local_items
from firmware_model.mission_executor import (
    ExecutorConfig,
    ExecutorStep,
    Formation,
    GoTo,
    HoldAt,
    LandAt,
    Leg,
    MissionExecutor,
    MissionState,
    Pose,
    ReturnHome,
)
from firmware_model.waypoint_guidance import arrived

log = logging.getLogger(__name__)

Msg = Message

RUNNER_PARAMS = frozenset({"WPN_SPEED", "WPN_ACC_RAD", "WPN_ALT_RAD"})
"""The FC parameters of the mission executor."""


class MissionRunner:
    """One FC's mission execution (idle outside MISSION mode)."""

    def __init__(
        self,
        vehicle: VehicleInterface,
        missions: MissionService,
        frame_reference: Callable[[], FrameReference],
    ) -> None:
        self.vehicle = vehicle
        self.missions = missions
        self._frame_reference = frame_reference
        self.config = ExecutorConfig()
        self.executor: MissionExecutor | None = None
        self._leg: Leg | None = None
        self._shown: tuple[int, MissionState] | None = None
        self._outbox: list[Msg] = []
        self._pending_event: modes.ModeEvent | None = None
        self._reposition: GoTo | None = None
        """A DO_REPOSITION being flown (in HOLD), until it arrives."""

    @property
    def running(self) -> bool:
        return self.executor is not None

    @property
    def formation_leg(self) -> bool:
        """The leg flown now is the formation (the ellipse is needed)."""
        return isinstance(self._leg, Formation)

    @property
    def handed_over(self) -> bool:
        """The leg is a mode of its own (LAND, RTL): the runner only waits for touchdown."""
        return isinstance(self._leg, LandAt | ReturnHome)

    def set_param(self, name: str, value: float) -> None:
        """A :data:`RUNNER_PARAMS` parameter (applies from the next start)."""
        field = {
            "WPN_SPEED": "speed_mps",
            "WPN_ACC_RAD": "acceptance_m",
            "WPN_ALT_RAD": "altitude_radius_m",
        }[name]
        self.config = replace(self.config, **{field: value})

    # ------------------------------------------------------------------ start / stop

    def start(self, now_s: float) -> VehicleReply:
        """MISSION begins (or restarts) at the stored current item: the first leg to the
        vehicle (its reports and mode event come with the next :meth:`tick`). Refused
        (nothing flown) when there is no mission or the vehicle refuses the leg."""
        items = self.missions.items
        if not items:
            return VehicleReply(False, "no mission stored")
        self.missions.restart()
        pose = self._pose(now_s)
        self.executor = MissionExecutor(
            items, self.missions.current_seq, pose, self._frame_reference(), self.config, now_s
        )
        self._leg = None
        self._shown = None
        step = self.executor.step(now_s, pose)
        reply, event = self._hand(step.leg, now_s)
        if not reply.accepted:
            self.stop()
            return reply
        self._outbox = self._report(step)
        self._pending_event = event
        return reply

    def stop(self) -> None:
        """MISSION left (another mode): the executor stops, the stored current item stays."""
        if self.executor is not None:
            self.missions.executing = False
        self.executor = None
        self._leg = None
        self._outbox = []
        self._pending_event = None
        self._reposition = None

    def reposition(
        self, target_m: tuple[float, float, float], speed_mps: float, now_s: float
    ) -> VehicleReply:
        """DO_REPOSITION (the mode is HOLD): fly to ``target_m``, then hold there."""
        self.stop()
        reply = self.vehicle.request_goto(target_m, speed_mps, now_s)
        if reply.accepted:
            self._reposition = GoTo(target_m, speed_mps, self.config.acceptance_m)
        return reply

    def change_speed(self, speed_mps: float) -> str:
        """DO_CHANGE_SPEED as a command (``speed_mps`` > 0, or -2: WPN_SPEED); "" if applied,
        else why not."""
        executor = self.executor
        if executor is None or self.handed_over:
            return "no mission waypoint leg is flown (MISSION mode only)"
        if isinstance(self._leg, Formation):
            return "the formation's speed is the orbit's u0 (FORM_U0)"
        executor.set_speed(self.config.speed_mps if speed_mps == -2.0 else speed_mps)
        return ""

    def resume(self, now_s: float) -> bool:
        """Continue a PAUSED mission (autocontinue 0) at its current item."""
        executor = self.executor
        return executor is not None and executor.resume(now_s, self._pose(now_s))

    def formation_items(self) -> tuple[MissionItem, ...]:
        """The stored mission as the formation flight reads it (orbits in a local frame)."""
        return local_items(self.missions.items, self._frame_reference())

    @property
    def paused(self) -> bool:
        return self.executor is not None and self.executor.state is MissionState.PAUSED

    # ------------------------------------------------------------------ 50 Hz

    def tick(self, now_s: float) -> tuple[list[Msg], modes.ModeEvent | None]:
        """Step the executor: reports, and a mode event for the mode driver (or None)."""
        if self._reposition is not None:
            self._reposition_tick(now_s)
        executor = self.executor
        if executor is None:
            return [], None
        out, event = self._outbox, self._pending_event
        self._outbox, self._pending_event = [], None
        pose = self._pose(now_s)
        if not math.isfinite(pose.x_m + pose.y_m + pose.z_m):
            return out, event  # the FC fails safe on the navigation fault: nothing to steer on
        path_error = None
        if isinstance(self._leg, Formation):
            status = self.vehicle.formation_status(now_s)
            path_error = None if status is None else status.path_error
        step = executor.step(now_s, pose, path_error)
        out += self._report(step)
        if step.leg != self._leg:
            reply, event = self._hand(step.leg, now_s)
            if not reply.accepted:
                log.warning("mission leg %s refused: %s", type(step.leg).__name__, reply.reason)
                out += statustext(f"Mission: {reply.reason}")
                event = modes.SetMode(modes.FlightMode.HOLD, 0.0)
        if step.state is MissionState.FAILED and step.error:
            out += statustext(f"Mission stopped: {step.error}", dialect.MAV_SEVERITY_ERROR)
            executor.error = ""  # announced once
            event = modes.SetMode(modes.FlightMode.HOLD, 0.0)
        return out, event

    def _reposition_tick(self, now_s: float) -> None:
        leg = self._reposition
        assert leg is not None  # (the caller checked)
        pose = self._pose(now_s)
        x, y, z = leg.target_m
        dx, dy, dz = x - pose.x_m, y - pose.y_m, z - pose.z_m
        if arrived(dx, dy, dz, leg.acceptance_m, self.config.altitude_radius_m):
            self._reposition = None
            self.vehicle.request_hold(now_s)

    # ------------------------------------------------------------------ helpers

    def _pose(self, now_s: float) -> Pose:
        state = self.vehicle.state(now_s)
        x, y, z = state.position_m
        return Pose(x, y, z, state.landed, state.heading_rad)

    def _hand(self, leg: Leg, now_s: float) -> tuple[VehicleReply, modes.ModeEvent | None]:
        """Ask the vehicle to fly ``leg`` (or name the mode that flies it). A hold at the
        point the vehicle is flying to is left to the GoTo, which ends in the position hold
        at the point itself (not where the acceptance radius was crossed)."""
        previous, self._leg = self._leg, leg
        v = self.vehicle
        settles = isinstance(previous, GoTo) and previous.target_m == getattr(leg, "target_m", None)
        if isinstance(leg, HoldAt) and leg.heading_rad is None and settles:
            return VehicleReply(), None
        if isinstance(leg, GoTo):
            return v.request_goto(leg.target_m, leg.speed_mps, now_s), None
        if isinstance(leg, HoldAt) and leg.heading_rad is not None:
            return v.request_turn(leg.heading_rad, now_s), None
        if isinstance(leg, HoldAt):
            return v.request_hold(now_s), None
        if isinstance(leg, Formation):
            return v.request_formation(self.formation_items(), leg.seq, now_s), None
        if isinstance(leg, LandAt):
            return VehicleReply(), modes.Land()
        return VehicleReply(), modes.SetMode(modes.FlightMode.RTL, 0.0)

    def _report(self, step: ExecutorStep) -> list[Msg]:
        """MISSION_ITEM_REACHED for each reached item; MISSION_CURRENT on a change."""
        missions = self.missions
        out: list[Msg] = []
        for seq in step.reached:
            missions.reached_seq = seq
            out.append(dialect.MAVLink_mission_item_reached_message(seq))
        missions.current_seq = step.current
        missions.executing = step.state is MissionState.ACTIVE
        missions.complete = step.state is MissionState.COMPLETE
        shown = (step.current, step.state)
        if shown != self._shown:
            self._shown = shown
            out.append(missions.mission_current())
        return out
