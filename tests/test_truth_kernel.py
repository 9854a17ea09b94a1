"""The SITL's per-follower truth sample (sitl/world/truth_kernel.py) against the definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.geometry import (
    PATH_PERIMETER,
    arc_coordinate,
    make_path,
    path_function,
    point_at_anomaly,
    wrap_arc,
)
from firmware_model.slots import (
    B_SIZE,
    B_T,
    B_VALID,
    B_VX,
    B_VY,
    B_X,
    B_Y,
    P_ETM_HORIZON,
    P_LANE,
    P_SLOT,
    P_U0,
    param_vector,
)
from firmware_model.trigger import predict, predict_arc
from sitl.world.truth_kernel import follower_truth_sample

PATH = make_path(0.0, 0.0, 3.0, 2.0, 0.3)


def _broadcast(x: float, y: float, vx: float, vy: float, t_s: float) -> np.ndarray:
    b = np.zeros(B_SIZE)
    b[[B_X, B_Y, B_VX, B_VY, B_T, B_VALID]] = (x, y, vx, vy, t_s, 1.0)
    return b


def test_sample_matches_the_definitions() -> None:
    """Leader (member 0), the follower (member 1) 4 cm off its lane, two neighbours (members
    2 and 3), one of them never heard from; the follower's own broadcast is 0.2 s old."""
    points = [
        point_at_anomaly(PATH, e, s) for e, s in ((0.0, 1.0), (0.4, 1.02), (0.8, 1.0), (1.2, 1.0))
    ]
    arcs = np.array([arc_coordinate(PATH, x, y)[0] for x, y in points])
    slots = np.array([0.0, 1.1, 2.0, 3.2])
    params = param_vector()
    params[P_SLOT] = slots[1]
    params[P_LANE] = 0.01
    now = 10.0
    x, y = points[1]
    own = _broadcast(x - 0.05, y + 0.02, 0.3, -0.1, now - 0.2)
    nb_bc = np.zeros((2, B_SIZE))
    nb_bc[0] = _broadcast(*points[2], 0.2, 0.4, now - 0.3)  # row 0: member 2
    nb_pred = np.zeros(2)
    rows = np.array([0, 1])
    members = np.array([2, 3])  # row 1 (member 3) stays invalid
    weights = np.array([0.7, 0.5])
    d, e_h, own_error, held = follower_truth_sample(
        PATH, arcs, 1, x, y, now, params, 0.9, own, nb_bc, nb_pred, rows, members, weights, slots
    )
    perimeter = PATH[PATH_PERIMETER]
    gamma, _, _, gnorm = path_function(PATH, x, y)
    assert d == pytest.approx((gamma - 0.01) / gnorm)
    expected = 0.9 * (wrap_arc(arcs[1] - arcs[0], perimeter) - slots[1])
    for w, m in zip(weights, members, strict=True):
        expected += w * (wrap_arc(arcs[1] - arcs[m], perimeter) - (slots[1] - slots[m]))
    assert e_h == pytest.approx(expected)
    xh, yh, _, _ = predict(own, now, 0)
    assert own_error == pytest.approx(math.hypot(xh - x, yh - y))
    held_arc = predict_arc(PATH, nb_bc[0], now, 0, params[P_ETM_HORIZON], params[P_U0])[0]
    assert held == pytest.approx(abs(wrap_arc(held_arc - arcs[2], perimeter)))
    assert held > 0.01  # the neighbour moved off its broadcast's prediction


def test_nothing_heard_and_nothing_sent() -> None:
    arcs = np.array([0.5, 1.5])
    slots = np.array([0.0, 1.0])
    params = param_vector()
    params[P_SLOT] = 1.0
    x, y = point_at_anomaly(PATH, 0.0, 1.0)
    empty = np.zeros((0, B_SIZE))
    no_rows = np.zeros(0, dtype=np.int64)
    _, e_h, own_error, held = follower_truth_sample(
        PATH, arcs, 1, x, y, 1.0, params, 1.0, np.zeros(B_SIZE), empty, np.zeros(0),
        no_rows, no_rows, np.zeros(0), slots,
    )  # fmt: skip
    assert e_h == pytest.approx(0.0, abs=1e-12)  # 1 m of arc from the leader: its slot
    assert own_error == 0.0 and held == -1.0
