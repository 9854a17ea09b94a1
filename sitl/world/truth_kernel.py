"""The truth-metric sample of a follower, and of the whole fleet in one compiled call.

What ``Fleet.sample_truth`` measures of a follower, from the true positions of its group:
its path error, its cooperative arc error e_h (against the true arcs of its leader and
neighbours, with the slots it and they fly), the error of the prediction its neighbours
hold of it, and the largest along-path error of what it holds of its neighbours.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_model.geometry import (
    PATH_PERIMETER,
    arc_coordinate,
    gap_error,
    path_function,
    wrap_arc,
)
from firmware_model.slots import B_VALID, P_ETM_HORIZON, P_ETM_PRED, P_LANE, P_SLOT, P_U0
from firmware_model.trigger import predict, predict_arc
from sitl.world.dynamics import V_X, V_Y


@njit(cache=True)
def follower_truth_sample(
    path: np.ndarray,
    arcs: np.ndarray,
    k: int,
    x: float,
    y: float,
    now_s: float,
    params: np.ndarray,
    leader_weight: float,
    own: np.ndarray,
    nb_bc: np.ndarray,
    nb_pred: np.ndarray,
    nb_rows: np.ndarray,
    nb_members: np.ndarray,
    nb_weights: np.ndarray,
    slots: np.ndarray,
) -> tuple[float, float, float, float]:
    """(path error d, e_h, own prediction error, worst held neighbour arc error or -1).

    ``arcs`` and ``slots``: every group member's true arc on ``path`` and its slot (member 0
    the leader, member ``k`` this follower); neighbour ``n`` is stack row ``nb_rows[n]`` of
    ``nb_bc``/``nb_pred`` and group member ``nb_members[n]``, with weight ``nb_weights[n]``.
    """
    perimeter = path[PATH_PERIMETER]
    gamma, _, _, gnorm = path_function(path, x, y)
    d = (gamma - params[P_LANE]) / gnorm
    slot = params[P_SLOT]
    e_h = leader_weight * gap_error(arcs[k] - arcs[0], slot, perimeter)
    for n in range(len(nb_rows)):
        other = nb_members[n]
        e_h += nb_weights[n] * gap_error(arcs[k] - arcs[other], slot - slots[other], perimeter)
    own_error = 0.0
    if own[B_VALID]:
        xh, yh, _, _ = predict(own, now_s, int(params[P_ETM_PRED]))
        own_error = math.hypot(xh - x, yh - y)
    held_max = -1.0
    for n in range(len(nb_rows)):
        row = nb_rows[n]
        if nb_bc[row, B_VALID]:
            held_arc = predict_arc(
                path, nb_bc[row], now_s, int(nb_pred[row]), params[P_ETM_HORIZON], params[P_U0]
            )[0]
            held = abs(wrap_arc(held_arc - arcs[nb_members[n]], perimeter))
            held_max = max(held_max, held)
    return d, e_h, own_error, held_max


GROUP = 5
"""Vehicles per formation: a leader and four followers."""

# Columns of the fleet's follower accumulators (``fleet_truth_sample``).
A_SAMPLES = 0
A_MAX_PATH = 1
A_MAX_ARC = 2
A_MAX_NB_ERR = 3
A_MAX_NB_HELD = 4
A_PATH_SQ = 5
A_ARC_SQ = 6
A_SIZE = 7


@njit(cache=True)
def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(a.view(np.int64) == b.view(np.int64)))


@njit(cache=True)
def fleet_truth_sample(
    now_s: float,
    after_s: float,
    bodies: np.ndarray,
    in_formation: np.ndarray,
    unit: np.ndarray,
    first: np.ndarray,
    members: np.ndarray,
    nb_rows: np.ndarray,
    nb_members: np.ndarray,
    nb_weights: np.ndarray,
    nb_count: np.ndarray,
    leader_weight: np.ndarray,
    params: list,
    paths: list,
    own: list,
    nb_bc: list,
    nb_pred: list,
    start: np.ndarray,
    acc: np.ndarray,
    commanded: np.ndarray,
    first_sample: np.ndarray,
) -> int:
    """One truth sample of every follower whose whole group is in formation.

    Follower ``f`` is vehicle ``unit[f]``, member ``unit[f] - first[f]`` of the group of
    ``members[f]`` (at most ``GROUP``) vehicles from ``first[f]``; ``params`` holds every
    vehicle's parameter vector, ``paths``/``own``/``nb_bc``/``nb_pred`` each follower's path,
    own broadcast and neighbour stacks (its FC's arrays, not copies), ``nb_*[f, :nb_count[f]]``
    its neighbour layout. A follower's formation start (``start``, NaN until then) is the
    first sample of its group in formation; it is measured (its ``acc`` row; ``commanded``:
    the path) from that start + ``after_s``. ``first_sample[f]`` is set on its first
    measured sample; returns how many were. Per follower exactly the arithmetic of
    ``follower_truth_sample`` and of the accumulators it replaces (a maximum moves only on a
    strictly larger value).
    """
    new = 0
    arcs_by = np.empty((GROUP - 1, GROUP))  # the members' arcs on each distinct path of a
    path_of = np.empty(GROUP - 1, dtype=np.int64)  # group: the follower whose path it is
    group = -1
    cached = 0
    for f in range(len(unit)):
        g0 = first[f]
        size = members[f]
        ok = True
        for m in range(size):
            if not in_formation[g0 + m]:
                ok = False
                break
        if not ok:
            continue
        if np.isnan(start[f]):
            start[f] = now_s
        if now_s - start[f] < after_s:
            continue
        if g0 != group:
            group = g0
            cached = 0
        path = paths[f]
        row = -1
        for c in range(cached):
            if _same_bits(paths[path_of[c]], path):
                row = c
                break
        if row < 0:
            row = cached
            cached += 1
            path_of[row] = f
            for m in range(size):
                b = bodies[g0 + m]
                arcs_by[row, m] = arc_coordinate(path, b[V_X], b[V_Y])[0]
        arcs = arcs_by[row, :size]
        slots = np.empty(size)
        for m in range(size):
            slots[m] = params[g0 + m][P_SLOT]
        k = unit[f] - g0
        n = nb_count[f]
        me = bodies[unit[f]]
        d, e_h, own_error, held = follower_truth_sample(
            path, arcs, k, me[V_X], me[V_Y], now_s, params[unit[f]], leader_weight[f],
            own[f], nb_bc[f], nb_pred[f], nb_rows[f, :n], nb_members[f, :n],
            nb_weights[f, :n], slots,
        )  # fmt: skip
        a = acc[f]
        if a[A_SAMPLES] == 0.0:
            first_sample[f] = True
            new += 1
        a[A_ARC_SQ] += e_h * e_h
        if abs(d) > a[A_MAX_PATH]:
            a[A_MAX_PATH] = abs(d)
        if abs(e_h) > a[A_MAX_ARC]:
            a[A_MAX_ARC] = abs(e_h)
        if own_error > a[A_MAX_NB_ERR]:
            a[A_MAX_NB_ERR] = own_error
        if held > a[A_MAX_NB_HELD]:
            a[A_MAX_NB_HELD] = held
        commanded[f] = path
        a[A_SAMPLES] += 1.0
        a[A_PATH_SQ] += d * d
    return new
