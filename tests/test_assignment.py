"""Slot assignment on join (firmware_model.assignment)."""

from __future__ import annotations

import math

import pytest

from firmware_model.assignment import assign_places, travel_costs
from firmware_model.geometry import arc_coordinate, make_path, point_at_anomaly

PATH = make_path(0.0, 0.0, 120.0, 80.0, 0.0, -1)  # clockwise
LEADER = point_at_anomaly(PATH, math.pi / 2, 1.0)  # the top vertex


def _behind(metres: float) -> tuple[float, float]:
    """The point ``metres`` of arc behind the leader (clockwise travel: anomaly grows)."""
    lead = arc_coordinate(PATH, *LEADER)[0]
    ecc = math.pi / 2
    while (lead - arc_coordinate(PATH, *point_at_anomaly(PATH, ecc, 1.0))[0]) % PATH[9] < metres:
        ecc += 1e-4
    return point_at_anomaly(PATH, ecc, 1.0)


def test_each_follower_takes_the_place_it_stands_on() -> None:
    places = [(0.0, -20.0), (0.0, -100.0), (0.0, -200.0)]
    starts = [_behind(200.0), _behind(20.0), _behind(100.0)]
    assert assign_places(PATH, LEADER, starts, places) == [2, 0, 1]
    costs = travel_costs(PATH, LEADER, starts, places)
    assert costs[0, 2] == pytest.approx(0.0, abs=0.05)  # on its place: no travel
    assert costs[0, 0] == pytest.approx(180.0, abs=0.1)


def test_the_short_way_round_counts() -> None:
    """A place 40 m behind the leader is 40 m from a follower 40 m ahead of it the other
    way round the closed path, not P - 40."""
    perimeter = PATH[9]
    ahead = _behind(perimeter - 40.0)  # 40 m ahead of the leader
    cost = travel_costs(PATH, LEADER, [ahead], [(0.0, -40.0)])[0, 0]
    assert cost == pytest.approx(80.0, abs=0.1)


def test_ties_keep_the_given_order_and_lanes_break_them() -> None:
    """Two followers level with each other and two places level with each other (two
    lanes, one slot): the arc travel ties; the lane each is nearer wins, else the order."""
    here = _behind(20.0)
    outside = point_at_anomaly(PATH, math.atan2(here[1] / 80.0, here[0] / 120.0), 1.2)
    places = [(0.0, -20.0), (20.0, -20.0)]
    assert assign_places(PATH, LEADER, [here, here], places) == [0, 1]
    assert assign_places(PATH, LEADER, [outside, here], places) == [1, 0]


def test_a_count_mismatch_is_an_error() -> None:
    with pytest.raises(ValueError, match="2 followers for 1 places"):
        assign_places(PATH, LEADER, [LEADER, LEADER], [(0.0, -20.0)])
