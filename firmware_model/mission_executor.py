"""The mission executor: which item is current, what the vehicle flies for it (pure).

``MissionExecutor(items, start_seq, pose, ref, config, now_s)`` walks a stored mission
from ``start_seq``; ``step(now_s, pose)`` returns an :class:`ExecutorStep`: the *leg* the
vehicle flies now, the items reached in this step (MISSION_ITEM_REACHED), the current item
and the mission state. Legs:

* :class:`GoTo` ``(xyz, speed, acceptance)``: fly to a point (waypoint guidance);
* :class:`HoldAt` ``(xyz, until_s, heading)``: hold position there (until a time, or None:
  for ever), turning in place to ``heading`` first when it is set (the item's yaw, p4);
* :class:`Formation` ``(seq)``: the formation flight of the orbit item ``seq``;
* :class:`LandAt` ``(xy)``: land there (None: where the vehicle is);
* :class:`ReturnHome`: the RTL mode (back over home, land).

Items (docs/protocol.md §5, docs/fc_services.md §5): NAV_WAYPOINT and NAV_LOITER_TIME fly
to their point, are reached on arrival (horizontal distance <= p2, or ``acceptance_m`` when
p2 = 0, and vertical <= ``altitude_radius_m``), turn in place to their yaw (p4, unless NaN)
and hold p1 s, then complete (the turn and the time both done); NAV_LOITER_UNLIM holds for
ever after arrival; NAV_TAKEOFF is reached at once when the vehicle is already within the
altitude radius of (or above) its altitude, else climbs there in place; NAV_DELAY holds
where it is, reached at once, complete after p1 s; NAV_LAND (over its point, turned to its
yaw) and NAV_RETURN_TO_LAUNCH end the mission, reached on touchdown; the orbit item starts
the formation and is reached when the formation first reports a path error within the
acceptance radius (it never completes: the operator moves on). DO items (DO_CHANGE_SPEED,
DO_FORMATION_SLOT) apply and are passed in the same step. An item with ``autocontinue = 0``
pauses the mission after it completes (state PAUSED, hold, current = the next item) until
:meth:`MissionExecutor.resume`. After the last item the mission is COMPLETE and the vehicle
holds at the last point. A target outside the envelope at execution (a relative altitude
against a moved home) stops the mission: state FAILED with the reason, hold where the
vehicle is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import Enum

from firmware_model import mission as mi
from firmware_model.mission import FrameReference, MissionItem
from firmware_model.waypoint_guidance import arrived

Point = tuple[float, float, float]


@dataclass(frozen=True)
class GoTo:
    target_m: Point
    speed_mps: float
    acceptance_m: float


@dataclass(frozen=True)
class HoldAt:
    target_m: Point
    until_s: float | None = None
    heading_rad: float | None = None
    """World heading (CCW from east) to turn to in place; None: keep the heading."""


@dataclass(frozen=True)
class Formation:
    seq: int


@dataclass(frozen=True)
class LandAt:
    xy_m: tuple[float, float] | None = None


@dataclass(frozen=True)
class ReturnHome:
    pass


Leg = GoTo | HoldAt | Formation | LandAt | ReturnHome


class MissionState(Enum):
    ACTIVE = "active"
    PAUSED = "paused"
    COMPLETE = "complete"
    FAILED = "failed"


@dataclass(frozen=True)
class Pose:
    """What the executor observes of the vehicle: its estimated position (world m) and
    whether it is on the ground."""

    x_m: float
    y_m: float
    z_m: float
    landed: bool = False
    heading_rad: float = math.nan

    @property
    def point(self) -> Point:
        return (self.x_m, self.y_m, self.z_m)


@dataclass(frozen=True)
class ExecutorConfig:
    """WPN_SPEED, WPN_ACC_RAD, WPN_ALT_RAD."""

    speed_mps: float = 0.5
    acceptance_m: float = 0.3
    altitude_radius_m: float = 0.2


@dataclass(frozen=True)
class ExecutorStep:
    leg: Leg
    reached: tuple[int, ...]
    current: int
    state: MissionState
    error: str = ""


@dataclass
class _Run:
    """The current item's progress."""

    leg: Leg
    arrived: bool = False
    waits_for_touchdown: bool = False
    land_after_turn: tuple[tuple[float, float] | None] | None = None
    """NAV_LAND with a yaw: land at this (xy,) once the turn is done."""


class MissionExecutor:
    """One run of a stored mission (restart it for a new current item or a new mission)."""

    def __init__(
        self,
        items: Sequence[MissionItem],
        start_seq: int,
        pose: Pose,
        ref: FrameReference,
        config: ExecutorConfig,
        now_s: float,
    ) -> None:
        self.items = tuple(items)
        self.ref = ref
        self.config = config
        self.speed_mps = config.speed_mps
        """The speed of GoTo legs: WPN_SPEED until a DO_CHANGE_SPEED."""
        self.current = max(0, start_seq)
        self.state = MissionState.ACTIVE
        self.error = ""
        self._run = _Run(HoldAt(pose.point))
        self._pending: list[int] = []
        self._advance(now_s, pose)

    # ------------------------------------------------------------------ public

    def step(self, now_s: float, pose: Pose, path_error_m: float | None = None) -> ExecutorStep:
        """Progress at ``now_s`` with the vehicle at ``pose`` (``path_error_m``: the
        formation's, while the orbit item is current)."""
        run = self._run
        if self.state is MissionState.ACTIVE:
            leg = run.leg
            if run.waits_for_touchdown:
                if pose.landed:
                    self._reach()
                    self._finish(MissionState.COMPLETE, HoldAt(pose.point))
            elif isinstance(leg, GoTo):
                if self._arrived(leg, pose):
                    self._arrive(now_s, pose)
            elif isinstance(leg, HoldAt) and _aligned(leg, pose):
                if run.land_after_turn is not None:
                    self._run = _Run(LandAt(run.land_after_turn[0]), waits_for_touchdown=True)
                elif leg.until_s is not None and now_s >= leg.until_s:
                    self._complete_item(now_s, pose)
            elif isinstance(leg, Formation) and not run.arrived:
                close = path_error_m is not None and abs(path_error_m) <= self.config.acceptance_m
                if close:
                    run.arrived = True
                    self._reach()
        reached, self._pending = tuple(self._pending), []
        return ExecutorStep(self._run.leg, reached, self.current, self.state, self.error)

    def set_speed(self, speed_mps: float) -> None:
        """DO_CHANGE_SPEED as a command: the speed of this and the next GoTo legs."""
        self.speed_mps = speed_mps
        leg = self._run.leg
        if isinstance(leg, GoTo):
            self._run.leg = replace(leg, speed_mps=speed_mps)

    def resume(self, now_s: float, pose: Pose) -> bool:
        """Continue a PAUSED mission at its current item; False if it is not paused."""
        if self.state is not MissionState.PAUSED:
            return False
        self.state = MissionState.ACTIVE
        self._advance(now_s, pose)
        return True

    # ------------------------------------------------------------------ items

    def _reach(self) -> None:
        self._pending.append(self.current)

    def _finish(self, state: MissionState, leg: Leg, error: str = "") -> None:
        self.state = state
        self.error = error
        self._run = _Run(leg)

    def _arrived(self, leg: GoTo, pose: Pose) -> bool:
        x, y, z = leg.target_m
        return arrived(
            x - pose.x_m,
            y - pose.y_m,
            z - pose.z_m,
            leg.acceptance_m,
            self.config.altitude_radius_m,
        )

    def _arrive(self, now_s: float, pose: Pose) -> None:
        """The GoTo of the current item arrived: reached, then its hold."""
        item = self.items[self.current]
        target = self._run.leg.target_m  # type: ignore[union-attr]  # (a GoTo)
        heading = _item_heading(item)
        if item.command == mi.CMD_LAND:  # over the landing point: (turn,) down
            self._land(target, heading)
            return
        self._reach()
        if item.command == mi.CMD_LOITER_UNLIM:
            self._run = _Run(HoldAt(target, None, heading), arrived=True)
        elif item.command in (mi.CMD_WAYPOINT, mi.CMD_LOITER_TIME) and item.param1 > 0.0:
            self._run = _Run(HoldAt(target, now_s + item.param1, heading), arrived=True)
        elif heading is not None:  # done once turned
            self._run = _Run(HoldAt(target, now_s, heading), arrived=True)
        else:
            self._run = _Run(HoldAt(target), arrived=True)
            self._complete_item(now_s, pose)

    def _land(self, point: Point, heading: float | None) -> None:
        """LAND over ``point``: at once, or after turning to the item's yaw."""
        if heading is None:
            self._run = _Run(LandAt(point[:2]), waits_for_touchdown=True)
        else:
            self._run = _Run(HoldAt(point, None, heading), land_after_turn=(point[:2],))

    def _complete_item(self, now_s: float, pose: Pose) -> None:
        """The current NAV item is done: the next, or a pause (autocontinue 0)."""
        item = self.items[self.current]
        hold = self._run.leg if isinstance(self._run.leg, HoldAt) else HoldAt(pose.point)
        self.current += 1
        if item.autocontinue == 0:
            if self.current >= len(self.items):
                self.current = len(self.items) - 1
                self._finish(MissionState.COMPLETE, HoldAt(hold.target_m))
            else:
                self._finish(MissionState.PAUSED, HoldAt(hold.target_m))
            return
        self._run = _Run(HoldAt(hold.target_m))
        self._advance(now_s, pose)

    def _advance(self, now_s: float, pose: Pose) -> None:
        """Start the current item, passing DO items and items done at once."""
        while True:
            items = self.items
            while self.current < len(items) and items[self.current].command in mi.DO_COMMANDS:
                self._apply_do(items[self.current])
                self.current += 1
            if self.current >= len(items):
                self.current = max(0, len(items) - 1)
                last = self._run.leg
                point = last.target_m if isinstance(last, HoldAt | GoTo) else pose.point
                self._finish(MissionState.COMPLETE, HoldAt(point))
                return
            if not self._start(items[self.current], now_s, pose):
                return
            # done at once: next item (or a pause)
            item = items[self.current]
            if item.autocontinue == 0:
                self._complete_item(now_s, pose)
                return
            self.current += 1

    def _apply_do(self, item: MissionItem) -> None:
        if item.command == mi.CMD_CHANGE_SPEED:
            if item.param2 == -2.0:
                self.speed_mps = self.config.speed_mps
            elif item.param2 > 0.0:
                self.speed_mps = item.param2
        # DO_FORMATION_SLOT: read by the formation flight from the stored mission

    def _start(self, item: MissionItem, now_s: float, pose: Pose) -> bool:
        """Set the current item's leg; True when it is done at once (reached)."""
        command = item.command
        if command == mi.CMD_RTL:
            self._run = _Run(ReturnHome(), waits_for_touchdown=True)
            return False
        if command == mi.CMD_DELAY:
            self._reach()
            self._run = _Run(HoldAt(pose.point, now_s + item.param1), arrived=True)
            return False
        if command == mi.CMD_ORBIT:
            self._run = _Run(Formation(item.seq))
            return False
        target = mi.item_target_world(item, self.ref)
        if command == mi.CMD_LAND:
            xy = target.xy_m
            far = xy is not None and math.hypot(xy[0] - pose.x_m, xy[1] - pose.y_m) > (
                self.config.acceptance_m
            )
            if xy is not None and far:  # fly over the landing point first, then land
                point = (xy[0], xy[1], pose.z_m)
                self._run = _Run(GoTo(point, self.speed_mps, self.config.acceptance_m))
            elif xy is None and _item_heading(item) is None:
                self._run = _Run(LandAt(None), waits_for_touchdown=True)
            else:
                x, y = xy if xy is not None else (pose.x_m, pose.y_m)
                self._land((x, y, pose.z_m), _item_heading(item))
                if xy is None and isinstance(self._run.leg, HoldAt):
                    self._run.land_after_turn = (None,)
            return False
        error = self._envelope_error(item)
        if error:
            self._finish(MissionState.FAILED, HoldAt(pose.point), error)
            return False
        if command == mi.CMD_TAKEOFF:
            if pose.z_m >= target.z_m - self.config.altitude_radius_m:
                self._reach()
                return True
            point = (pose.x_m, pose.y_m, target.z_m)
        else:
            x, y = target.xy_m if target.xy_m is not None else (pose.x_m, pose.y_m)
            point = (x, y, target.z_m)
        acceptance = item.param2 if command == mi.CMD_WAYPOINT and item.param2 > 0 else 0.0
        self._run = _Run(GoTo(point, self.speed_mps, acceptance or self.config.acceptance_m))
        return False

    def _envelope_error(self, item: MissionItem) -> str:
        """Why the item's target is outside the envelope now ("" if it is inside)."""
        if item.command == mi.CMD_TAKEOFF:
            item = replace(item, x=mi.HERE, y=mi.HERE)
        check = mi.check_target(item, self.ref, needs_xy=False)
        return "" if check.ok else f"item {item.seq}: {check.reason}"


YAW_TOLERANCE_RAD = 0.05
"""A turn in place to an item's yaw is done within this heading error (about 3 deg)."""


def _item_heading(item: MissionItem) -> float | None:
    """The item's yaw (p4, degrees clockwise from north: NED) as a world heading (rad, CCW
    from east), or None for NaN (keep the heading)."""
    if math.isnan(item.param4):
        return None
    return math.remainder(math.pi / 2.0 - math.radians(item.param4), math.tau)


def _aligned(leg: HoldAt, pose: Pose) -> bool:
    """The hold's turn is done (or it has none)."""
    if leg.heading_rad is None:
        return True
    error = math.remainder(leg.heading_rad - pose.heading_rad, math.tau)
    return abs(error) <= YAW_TOLERANCE_RAD  # (False on a NaN heading)
