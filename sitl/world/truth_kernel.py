"""One follower's truth-metric sample in one compiled call (the SITL's 100 Hz metrics).

What ``Fleet.sample_truth`` measures of a follower, from the true positions of its group:
its path error, its cooperative arc error e_h (against the true arcs of its leader and
neighbours, with the slots it and they fly), the error of the prediction its neighbours
hold of it, and the largest along-path error of what it holds of its neighbours.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_model.geometry import PATH_PERIMETER, gap_error, path_function, wrap_arc
from firmware_model.slots import B_VALID, P_ETM_HORIZON, P_ETM_PRED, P_LANE, P_SLOT, P_U0
from firmware_model.trigger import predict, predict_arc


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
