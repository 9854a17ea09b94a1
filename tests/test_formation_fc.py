"""One FormationGuidance object per FC reproduces the batch kernel to round-off."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_model.formation import LEADER_SYSID, FormationGuidance
from firmware_model.geometry import arc_coordinate, make_path
from firmware_model.params import CONTROL_PARAM_BY_NAME, PAPER_LAW
from firmware_model.slots import P_U0
from sitl.batch import kernel as k
from sitl.batch.run import prepare, run_batch
from sitl.scenario import load_scenario
from sitl.world.dynamics import V_THETA, V_X, V_Y, ground_velocity, mean_wind, step_vehicle


def _fleet(scenario, path):
    topo = scenario.topology.build(len(scenario.followers))
    fleet = []
    for i in range(topo.size):
        weights = {j + 2: float(topo.adjacency[i, j]) for j in topo.neighbours(i)}
        g = FormationGuidance(
            i + 2, weights, float(topo.leader_weights[i]), scenario.control_values(i)
        )
        g.set_path(path)
        fleet.append(g)
    return fleet


PAPER_LAW_SET = [f"{name}={value:g}" for name, value in PAPER_LAW.items()]


@pytest.mark.parametrize(
    "overrides",
    [[], PAPER_LAW_SET, ["wind.scale=2", "vehicle.speed_lag_s=0.2", "FORM_U_LAG=0.2"]],
    ids=["project-law", "paper-law", "wind-and-lag"],
)
def test_per_fc_guidance_matches_the_batch_kernel(overrides: list[str]) -> None:
    scenario = load_scenario("paper", ["duration_s=30", *overrides])
    batch = run_batch(scenario)
    inputs = prepare(scenario, 1, np.random.default_rng(0))
    path = inputs.path
    vehicles = inputs.vehicles[0].copy()
    leader_arc0 = arc_coordinate(path, scenario.leader.x_m, scenario.leader.y_m)[0]
    fleet = _fleet(scenario, path)
    # the t = 0 estimates every FC starts from (as the kernel's initial_broadcasts)
    for g in fleet:
        g.set_virtual_leader(leader_arc0, 0.0)
        g.start(0.0, 0.0, 0.0)
        for i, v in enumerate(vehicles):
            vgx, vgy = ground_velocity(v, *mean_wind(inputs.wind, i, 0.0))
            slot = scenario.followers[i].slot_m
            g.on_neighbour_state(i + 2, v[V_X], v[V_Y], vgx, vgy, 0.0, 0.0, -1, slot, 0, now_s=0.0)
    dt = scenario.control_dt_s
    steps = int(round(scenario.duration_s / dt))
    every = int(round(1 / (20 * dt)))
    positions = []
    for step in range(steps):
        t = step * dt
        winds = [mean_wind(inputs.wind, i, t) for i in range(len(fleet))]
        outputs = []
        for i, (g, v) in enumerate(zip(fleet, vehicles, strict=True)):
            vgx, vgy = ground_velocity(v, *winds[i])
            outputs.append(g.step(t, dt, v[V_X], v[V_Y], v[V_THETA], vgx, vgy))
        for i, out in enumerate(outputs):
            if out.broadcast is not None:
                b = out.broadcast
                for g in fleet:
                    g.on_neighbour_state(
                        i + 2,
                        b.x,
                        b.y,
                        b.vx,
                        b.vy,
                        b.turn_rate,
                        b.t_s,
                        b.seq,
                        b.slot_m,
                        b.predictor,
                        now_s=t,
                    )
        if step % every == 0:
            positions.append(vehicles[:, [V_X, V_Y]].copy())
        for i, v in enumerate(vehicles):
            step_vehicle(
                v,
                inputs.limits,
                inputs.wind,
                dt,
                outputs[i].airspeed_mps,
                outputs[i].turn_rate_radps,
                winds[i],
                mean_wind(inputs.wind, i, t + 0.5 * dt),
                mean_wind(inputs.wind, i, (step + 1) * dt),
                0.0,
                0.0,
            )
    recorded = batch.record[:, :, [k.R_X, k.R_Y]]
    np.testing.assert_allclose(np.array(positions), recorded, rtol=0, atol=1e-8)
    triggers = [g.triggers for g in fleet]
    assert triggers == [int(t) for t in batch.accumulators[0, :, k.A_TRIGGERS]]


def test_leader_fc_tracks_its_reference_and_broadcasts() -> None:
    path = make_path(0.0, 0.0, 3.0, 2.0, 0.0, -1)
    leader = FormationGuidance(
        LEADER_SYSID,
        {},
        0.0,
        {
            "FORM_U0": 0.5,
            "FORM_K1": 1.2,
            "FORM_K3": 2.4,
            "FORM_UMIN": 0.1,
            "FORM_UMAX": 1.0,
            "ETM_MU": 4e-4,
        },
    )
    leader.set_path(path)
    leader.start(0.0, 0.0, 2.0)
    x, y, th = 0.0, 2.0, 0.0
    dt = 0.01
    sent = 0
    for step in range(3000):
        out = leader.step(step * dt, dt, x, y, th, 0.5 * np.cos(th), 0.5 * np.sin(th))
        sent += out.broadcast is not None
        th += out.turn_rate_radps * dt
        x += out.airspeed_mps * dt * np.cos(th)
        y += out.airspeed_mps * dt * np.sin(th)
    arc = arc_coordinate(path, x, y)[0]
    expected = (arc_coordinate(path, 0.0, 2.0)[0] + leader.params[P_U0] * 30.0) % path[9]
    assert abs((arc - expected + path[9] / 2) % path[9] - path[9] / 2) < 0.05
    assert 10 < sent < 300


def test_neighbour_table_rejects_stale_and_foreign_broadcasts() -> None:
    g = FormationGuidance(3, {2: 2.0}, 1.0)
    assert g.on_neighbour_state(2, 1, 2, 3, 4, 0, 1.0, 5, now_s=1.0) == ""
    assert g.on_neighbour_state(2, 1, 2, 3, 4, 0, 1.0, 5, now_s=1.0) == "stale"  # duplicate
    assert g.on_neighbour_state(2, 1, 2, 3, 4, 0, 0.5, 4, now_s=1.0) == "stale"  # reordered
    assert g.on_neighbour_state(4, 1, 2, 3, 4, 0, 2.0, 1, now_s=2.0) == "not a neighbour"
    assert g.on_neighbour_state(2, float("nan"), 2, 3, 4, 0, 2.0, 6, now_s=2.0) == "not finite"
    assert g.on_neighbour_state(1, 0, 0, 1, 0, 0, 2.0, 1, now_s=2.0) == ""  # the leader
    with pytest.raises(ValueError, match="FORM_K1"):
        g.set_param("FORM_K1", -1)
    assert g.param_values()["FORM_K1"] == CONTROL_PARAM_BY_NAME["FORM_K1"].default


def test_follower_anchors_the_leader_reference_by_position_on_its_own_ellipse() -> None:
    """The leader flies one ellipse, this follower a slightly different one (the ground
    station's fit): the leader's reference arc number would name another point on the
    follower's ellipse; its position plus its along-track lead does not."""
    leader_path = make_path(0.0, 0.0, 3.0, 2.0, 0.0, -1)
    fit_path = make_path(0.02, -0.01, 3.02, 1.99, 0.01, -1)  # arc origin moved
    g = FormationGuidance(2, {}, 1.0, {"FORM_U0": 0.5})
    g.set_path(fit_path)
    x, y = 3.0 * np.cos(2.0), 2.0 * np.sin(2.0)  # the leader, on its ellipse
    lead_m = 0.04  # its reference point is 4 cm ahead of it
    leader_arc = arc_coordinate(leader_path, x, y)[0]
    assert g.on_neighbour_state(
        LEADER_SYSID, x, y, 0.0, 0.0, 0.0, 10.0, 1,
        reference_arc_m=leader_arc + lead_m, arc_m=leader_arc, now_s=10.0,
    ) == ""  # fmt: skip
    arc0, t0 = g.virtual_leader
    assert t0 == 10.0
    assert arc0 == pytest.approx(arc_coordinate(fit_path, x, y)[0] + lead_m, abs=1e-9)
    assert abs((leader_arc + lead_m) - arc0) > 0.03  # what the raw number would have been
    # a new fit re-projects the same anchor
    moved = make_path(0.05, 0.0, 3.0, 2.0, 0.0, -1)
    g.set_path(moved)
    assert g.virtual_leader[0] == pytest.approx(arc_coordinate(moved, x, y)[0] + lead_m)
    # without the leader's own arc, the reference number is taken as it is
    assert (
        g.on_neighbour_state(
            LEADER_SYSID, x, y, 0.0, 0.0, 0.0, 11.0, 2, reference_arc_m=5.0, now_s=11.0
        )
        == ""
    )
    assert g.virtual_leader == (5.0, 11.0)
