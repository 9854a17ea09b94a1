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


class _PerFollowerTruth:
    """The truth metrics as sampled before the fleet kernel (issue 18): one
    ``follower_truth_sample`` call per follower, accumulated in Python (the oracle)."""

    def __init__(self, units, after_s: float, truth_path: np.ndarray) -> None:
        self.units, self.after_s, self.truth_path = units, after_s, truth_path
        self.acc: dict[int, list[float]] = {}
        self.start: dict[int, float] = {}
        self.commanded: dict[int, np.ndarray] = {}

    def sample(self, now_s: float) -> None:
        from firmware_model.modes import Behaviour
        from sitl.world.dynamics import V_X, V_Y

        for g0 in range(0, len(self.units), 5):
            group = [u.flight for u in self.units[g0 : g0 + 5]]
            if any(v.phase is not Behaviour.FORMATION for v in group):
                continue
            bodies = [u.body.state for u in self.units[g0 : g0 + 5]]
            slots = np.array([v.guidance.params[P_SLOT] for v in group])
            for k, v in enumerate(group[1:], start=1):
                start = self.start.setdefault(v.sysid, now_s)
                if now_s - start < self.after_s:
                    continue
                g = v.guidance
                path = g.path if g.path is not None else self.truth_path
                arcs = np.array([arc_coordinate(path, b[V_X], b[V_Y])[0] for b in bodies])
                tracks = list(g.neighbours.items())
                d, e_h, own_error, held = follower_truth_sample(
                    path, arcs, k, bodies[k][V_X], bodies[k][V_Y], now_s, g.params,
                    g.leader_weight, g.own, g.neighbour_broadcasts, g.neighbour_predictors,
                    np.array([t.index for _, t in tracks], dtype=np.int64),
                    np.array([j - group[0].sysid for j, _ in tracks], dtype=np.int64),
                    np.array([t.weight for _, t in tracks]), slots,
                )  # fmt: skip
                a = self.acc.setdefault(v.sysid, [0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
                a[0] += 1
                a[1] = max(a[1], abs(d))
                a[2] = max(a[2], abs(e_h))
                a[3] = max(a[3], own_error)
                a[4] = max(a[4], held)
                a[5] += d * d
                a[6] += e_h * e_h
                self.commanded[v.sysid] = path


def test_fleet_kernel_samples_exactly_as_one_call_per_follower(tmp_path) -> None:
    """A flying 10-FC SITL (esp32 links, broadcasts lost and held), a new ellipse for some
    followers mid-run: the fleet-wide kernel's accumulators equal, bit for bit, the
    per-follower calls accumulated in Python."""
    from seeded_sitl import SeededRun
    from sitl_harness import free_port_block

    from firmware_model.ellipse import Ellipse
    from sitl.runtime.truth_metrics import TruthMetrics

    run = SeededRun(
        tmp_path, free_port_block(21), 10, ['links.profile="degraded"'], truth_metrics=False
    )
    sitl = run.sitl
    try:
        fleet = sitl.fleet
        new = TruthMetrics(fleet.units, fleet.physics, fleet.truth_path, 0.5)
        old = _PerFollowerTruth(fleet.units, 0.5, fleet.truth_path)
        for k in range(2400):
            run.step()
            now = sitl.clock.now_s
            if k == 1600:  # followers 2 and 8 take another ellipse
                shifted = make_path(0.1, 0.0, 3.1, 2.0, 0.3)
                for i in (1, 7):
                    fleet.units[i].flight.guidance.set_path(shifted)
            if k % 2 == 0:
                new.sample_truth(now)
                old.sample(now)
        rows = {r["id"]: r for r in new.follower_rows()}
        assert sum(1 for r in rows.values() if r["samples"] > 500) == 8
        for sysid, a in old.acc.items():
            r = rows[sysid]
            assert r["samples"] == a[0]
            assert (r["max_path_error_m"], r["max_arc_error_m"]) == (a[1], a[2])
            assert r["neighbour_estimate_error_max_m"] == a[3]
            assert r["neighbour_held_arc_error_max_m"] == a[4]
            assert r["rms_path_error_m"] == math.sqrt(a[5] / a[0])
            assert r["rms_arc_error_m"] == math.sqrt(a[6] / a[0])
            path = Ellipse.from_path(old.commanded[sysid]).to_dict()
            del path["center_z_m"]
            assert r["commanded_ellipse"] == path
        assert rows[2]["commanded_ellipse"] != rows[3]["commanded_ellipse"]
    finally:
        run.close()
