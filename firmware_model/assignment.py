"""Slot assignment on join: which follower takes which place of the formation.

A place is a lane s_d and an arc slot p (``FORM_LANE``, ``FORM_SLOT``). Fixed places make a
follower that starts far from its own chase it around the ellipse while another one flies
past it. ``assign_places`` gives the followers the places that minimise the total arc
travel to them, from where they are when they join: along the path to the place's arc (the
leader's arc plus the slot, wrapped the short way round). Lateral travel to a lane takes
seconds whatever the assignment (the heading law closes it at any arc), so it only breaks
ties. The assignment is a linear sum assignment (Hungarian method,
``scipy.optimize.linear_sum_assignment``). Ties are common (followers level with each other
have the same arc travel in any order), so among the minimum-travel assignments the most
even one wins (a 1e-6 1/m quadratic term in the arc and the lateral gap: the slowest
follower sets the time the formation takes to form), and among those the given order (a
1e-9 m cost for a changed place).

The ground station runs it when it uploads a formation mission with ``assign_slots`` (it
sees every vehicle), the batch simulator when a scenario sets ``assign_slots``; the FCs
need nothing new: a place is the two parameters the mission sets.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from firmware_model.geometry import PATH_PERIMETER, arc_coordinate, path_function, wrap_arc

TIE_BREAK_PER_M = 1e-6
CHANGE_COST_M = 1e-9


def travel_costs(
    path: np.ndarray,
    leader_xy: tuple[float, float],
    followers_xy: Sequence[tuple[float, float]],
    places: Sequence[tuple[float, float]],
) -> np.ndarray:
    """Cost [m] of follower k taking place r: |arc gap| (+ the tie-breaks)."""
    perimeter = path[PATH_PERIMETER]
    leader_arc = arc_coordinate(path, *leader_xy)[0]
    costs = np.empty((len(followers_xy), len(places)))
    for k, (x, y) in enumerate(followers_xy):
        arc = arc_coordinate(path, x, y)[0]
        gamma, _, _, gnorm = path_function(path, x, y)
        for r, (lane_m, slot_m) in enumerate(places):
            along = wrap_arc(arc - (leader_arc + slot_m), perimeter)
            across = (gamma - lane_m) / gnorm
            even = TIE_BREAK_PER_M * (along * along + across * across)
            costs[k, r] = abs(along) + even + (CHANGE_COST_M if r != k else 0.0)
    return costs


def assign_places(
    path: np.ndarray,
    leader_xy: tuple[float, float],
    followers_xy: Sequence[tuple[float, float]],
    places: Sequence[tuple[float, float]],
) -> list[int]:
    """The place index for each follower (a permutation of ``range(len(places))``)."""
    if len(followers_xy) != len(places):
        raise ValueError(f"{len(followers_xy)} followers for {len(places)} places")
    rows, cols = linear_sum_assignment(travel_costs(path, leader_xy, followers_xy, places))
    order = [0] * len(places)
    for k, r in zip(rows, cols, strict=True):
        order[int(k)] = int(r)
    return order
