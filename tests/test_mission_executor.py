"""The pure mission executor: legs, reached items, holds, DO items, pauses, end states."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from firmware_model import mission as fm
from firmware_model.mission import FrameReference, MissionItem
from firmware_model.mission_executor import (
    ExecutorConfig,
    Formation,
    GoTo,
    HoldAt,
    LandAt,
    MissionExecutor,
    MissionState,
    Pose,
    ReturnHome,
)

REF = FrameReference(home_m=(0.0, 0.0, 0.0))
CONFIG = ExecutorConfig(speed_mps=0.5, acceptance_m=0.3, altitude_radius_m=0.2)
AIR = Pose(0.0, 0.0, 1.5)


def at(x: float, y: float, z: float = 1.5, landed: bool = False) -> Pose:
    return Pose(x, y, z, landed)


def run(items: list[MissionItem], pose: Pose = AIR, seq: int = 0) -> MissionExecutor:
    return MissionExecutor(items, seq, pose, REF, CONFIG, 0.0)


def test_waypoints_are_reached_at_the_acceptance_radius_then_the_next_starts() -> None:
    items = [fm.waypoint_item(0, 2.0, 0.0, 1.5), fm.waypoint_item(1, 2.0, 2.0, 1.5)]
    ex = run(items)
    step = ex.step(0.0, AIR)
    assert step.leg == GoTo((2.0, 0.0, 1.5), 0.5, 0.3)
    assert step.reached == () and step.current == 0 and step.state is MissionState.ACTIVE
    assert ex.step(1.0, at(1.69, 0.0)).reached == ()  # 0.31 m away: not yet
    step = ex.step(2.0, at(1.71, 0.0))
    assert step.reached == (0,) and step.current == 1
    assert step.leg == GoTo((2.0, 2.0, 1.5), 0.5, 0.3)
    assert ex.step(3.0, at(2.0, 1.9, 1.75)).reached == (), "0.25 m too high (WPN_ALT_RAD 0.2)"
    step = ex.step(4.0, at(2.0, 1.9, 1.6))
    assert step.reached == (1,) and step.state is MissionState.COMPLETE
    assert step.leg == HoldAt((2.0, 2.0, 1.5)), "the end: hold at the last point"
    assert step.current == 1


def test_item_acceptance_radius_and_hold_time() -> None:
    items = [fm.waypoint_item(0, 2.0, 0.0, 1.5, hold_s=3.0, acceptance_m=1.0)]
    items.append(fm.waypoint_item(1, 0.0, 0.0, 1.5))
    ex = run(items)
    step = ex.step(5.0, at(1.05, 0.0))
    assert step.reached == (0,) and step.leg == HoldAt((2.0, 0.0, 1.5), 8.0)
    assert ex.step(7.99, at(1.05, 0.0)).current == 0
    step = ex.step(8.0, at(1.05, 0.0))
    assert step.current == 1 and isinstance(step.leg, GoTo)


def test_takeoff_airborne_is_reached_at_once_and_low_climbs_in_place() -> None:
    items = [fm.takeoff_item(0, 1.5), fm.waypoint_item(1, 1.0, 0.0, 1.5)]
    step = run(items, at(0.0, 0.0, 1.4)).step(0.0, at(0.0, 0.0, 1.4))
    assert step.reached == (0,) and step.current == 1
    ex = run([fm.takeoff_item(0, 3.0)], at(0.5, 0.5, 1.5))
    step = ex.step(0.0, at(0.5, 0.5, 1.5))
    assert step.leg == GoTo((0.5, 0.5, 3.0), 0.5, 0.3) and step.reached == ()
    assert ex.step(1.0, at(0.5, 0.5, 2.85)).reached == (0,)


def test_do_change_speed_applies_to_the_next_legs_and_minus_two_restores() -> None:
    speed = MissionItem(1, fm.CMD_CHANGE_SPEED, fm.FRAME_MISSION, 1.0, 1.25, -1.0)
    default = MissionItem(3, fm.CMD_CHANGE_SPEED, fm.FRAME_MISSION, 1.0, -2.0, -1.0)
    items = [
        fm.waypoint_item(0, 1.0, 0.0, 1.5),
        speed,
        fm.waypoint_item(2, 2.0, 0.0, 1.5),
        default,
        fm.waypoint_item(4, 3.0, 0.0, 1.5),
    ]
    ex = run(items)
    step = ex.step(0.0, at(1.0, 0.0))
    assert step.reached == (0,), "no MISSION_ITEM_REACHED for a DO item"
    assert step.current == 2 and step.leg.speed_mps == 1.25
    step = ex.step(1.0, at(2.0, 0.0))
    assert step.reached == (2,) and step.current == 4 and step.leg.speed_mps == 0.5


def test_autocontinue_zero_pauses_until_resumed() -> None:
    first = replace(fm.waypoint_item(0, 1.0, 0.0, 1.5), autocontinue=0)
    ex = run([first, fm.waypoint_item(1, 2.0, 0.0, 1.5)])
    step = ex.step(0.0, at(1.0, 0.0))
    assert step.reached == (0,) and step.state is MissionState.PAUSED
    assert step.current == 1 and step.leg == HoldAt((1.0, 0.0, 1.5))
    assert ex.step(10.0, at(1.0, 0.0)).state is MissionState.PAUSED
    assert ex.resume(11.0, at(1.0, 0.0))
    step = ex.step(11.0, at(1.0, 0.0))
    assert step.state is MissionState.ACTIVE and step.leg == GoTo((2.0, 0.0, 1.5), 0.5, 0.3)
    assert not ex.resume(12.0, at(1.0, 0.0)), "not paused"


def test_loiter_time_holds_and_loiter_unlimited_never_completes() -> None:
    timed = MissionItem(0, fm.CMD_LOITER_TIME, fm.FRAME_LOCAL_ENU, 2.0, param4=math.nan, z=1.5)
    unlim = MissionItem(
        1, fm.CMD_LOITER_UNLIM, fm.FRAME_LOCAL_ENU, param4=math.nan, x=10000, y=0, z=1.5
    )
    ex = run([timed, unlim, fm.land_item(2)])
    step = ex.step(1.0, AIR)
    assert step.reached == (0,) and step.leg == HoldAt((0.0, 0.0, 1.5), 3.0)
    step = ex.step(3.0, AIR)
    assert step.current == 1 and step.leg == GoTo((1.0, 0.0, 1.5), 0.5, 0.3)
    step = ex.step(4.0, at(1.0, 0.0))
    assert step.reached == (1,) and step.leg == HoldAt((1.0, 0.0, 1.5))
    assert ex.step(1e6, at(1.0, 0.0)).current == 1, "only the operator moves on"


def test_delay_holds_where_the_vehicle_is() -> None:
    delay = MissionItem(0, fm.CMD_DELAY, fm.FRAME_MISSION, 1.5, -1.0, -1.0, -1.0)
    ex = run([delay, fm.waypoint_item(1, 1.0, 0.0, 1.5)], at(0.2, 0.1), 0)
    step = ex.step(0.0, at(0.2, 0.1))
    assert step.reached == (0,) and step.leg == HoldAt((0.2, 0.1, 1.5), 1.5)
    assert ex.step(1.5, at(0.2, 0.1)).current == 1


def test_land_item_here_lands_and_is_reached_on_touchdown() -> None:
    ex = run([fm.waypoint_item(0, 1.0, 0.0, 1.5), fm.land_item(1)])
    step = ex.step(0.0, at(1.0, 0.0))
    assert step.reached == (0,) and step.leg == LandAt(None)
    assert ex.step(1.0, at(1.0, 0.0, 0.5)).reached == ()
    step = ex.step(2.0, at(1.0, 0.0, 0.0, landed=True))
    assert step.reached == (1,) and step.state is MissionState.COMPLETE


def test_land_item_with_a_position_flies_there_first() -> None:
    land = MissionItem(0, fm.CMD_LAND, fm.FRAME_LOCAL_NED, param4=math.nan, x=20000, y=10000)
    ex = run([land])
    step = ex.step(0.0, AIR)
    assert step.leg == GoTo((1.0, 2.0, 1.5), 0.5, 0.3) and step.reached == ()
    step = ex.step(1.0, at(1.0, 2.0))
    assert step.leg == LandAt((1.0, 2.0)) and step.reached == ()


def test_rtl_item_hands_over_to_return_and_is_reached_on_touchdown() -> None:
    rtl = MissionItem(1, fm.CMD_RTL, fm.FRAME_MISSION)
    ex = run([fm.waypoint_item(0, 1.0, 0.0, 1.5), rtl])
    step = ex.step(0.0, at(1.0, 0.0))
    assert step.leg == ReturnHome() and step.current == 1
    step = ex.step(9.0, at(0.0, 0.0, 0.0, landed=True))
    assert step.reached == (1,) and step.state is MissionState.COMPLETE


def test_orbit_is_reached_when_the_formation_is_on_its_lane() -> None:
    items = [
        fm.takeoff_item(0, 1.5),
        fm.slot_item(1, 0.0, 0.0, 1, 1),
        fm.orbit_item(2, 0, 0, 3, 2, 0, 0, 1.5),
        fm.land_item(3),
    ]
    ex = run(items)
    step = ex.step(0.0, AIR)
    assert step.reached == (0,) and step.leg == Formation(2) and step.current == 2
    assert ex.step(1.0, AIR, path_error_m=0.8).reached == ()
    assert ex.step(2.0, AIR, path_error_m=-0.2).reached == (2,)
    assert ex.step(3.0, AIR, path_error_m=0.0).reached == (), "once"
    assert ex.step(1e5, AIR).current == 2, "the formation runs until the operator moves on"


def test_start_at_a_later_item() -> None:
    items = [fm.waypoint_item(n, float(n), 0.0, 1.5) for n in range(3)]
    step = run(items, seq=2).step(0.0, AIR)
    assert step.current == 2 and step.leg == GoTo((2.0, 0.0, 1.5), 0.5, 0.3)


def test_relative_altitude_resolves_against_home_at_execution() -> None:
    origin = REF.origin
    lat, lon, _ = origin.world_to_geodetic(1.0, 2.0, 0.0)
    item = MissionItem(
        0,
        fm.CMD_WAYPOINT,
        fm.FRAME_GLOBAL_RELATIVE_ALT_INT,
        param4=math.nan,
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=1.0,
    )
    ex = MissionExecutor([item], 0, AIR, replace(REF, home_m=(0.0, 0.0, 0.5)), CONFIG, 0.0)
    (x, y, z) = ex.step(0.0, AIR).leg.target_m
    assert (x, y, z) == (pytest.approx(1.0, abs=0.01), pytest.approx(2.0, abs=0.01), 1.5)
    high = MissionExecutor([item], 0, AIR, replace(REF, home_m=(0.0, 0.0, 499.5)), CONFIG, 0.0)
    step = high.step(0.0, AIR)
    assert step.state is MissionState.FAILED and "altitude 500.5" in step.error
    assert step.leg == HoldAt(AIR.point)


def test_yaw_turns_in_place_before_the_item_completes() -> None:
    north_west = replace(fm.waypoint_item(0, 1.0, 0.0, 1.5), param4=-45.0)
    ex = run([north_west, fm.waypoint_item(1, 2.0, 0.0, 1.5)])
    step = ex.step(0.0, at(1.0, 0.0))
    heading = math.radians(135.0)  # NED yaw -45 deg = world heading 135 deg
    assert step.reached == (0,) and step.leg == HoldAt((1.0, 0.0, 1.5), 0.0, pytest.approx(heading))
    assert ex.step(1.0, Pose(1.0, 0.0, 1.5, heading_rad=0.0)).current == 0, "still turning"
    assert ex.step(2.0, Pose(1.0, 0.0, 1.5, heading_rad=heading - 0.04)).current == 1


def test_land_with_yaw_turns_then_lands() -> None:
    land = replace(fm.land_item(0), param4=0.0)  # north
    ex = run([land])
    step = ex.step(0.0, AIR)
    assert step.leg == HoldAt(AIR.point, None, pytest.approx(math.pi / 2))
    step = ex.step(1.0, Pose(0.0, 0.0, 1.5, heading_rad=math.pi / 2))
    assert step.leg == LandAt(None)
