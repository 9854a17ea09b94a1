"""The formation's claims on seeded headless runs: this project's law (the defaults), the
paper's law (``PAPER_LAW``) as it was reproduced, and what the paper-literal law cannot do."""

from __future__ import annotations

import numpy as np
import pytest

from firmware_model.geometry import (
    PATH_LAM,
    PATH_PERIMETER,
    arc_coordinate,
    point_at_anomaly,
    wrap_arc,
)
from firmware_model.params import PAPER_LAW
from sitl.batch import kernel as k
from sitl.batch.metrics import check_thresholds, follower_metrics, to_json
from sitl.batch.run import run_batch
from sitl.scenario import load_scenario

PAPER_LAW_SET = [f"{name}={value:g}" for name, value in PAPER_LAW.items()]
GOAL_PATH = "thresholds.path_error_m=0.15"  # settle times against the project's 0.15 m


def _metrics(name: str, *overrides: str, seed: int = 0) -> list[dict]:
    return follower_metrics(run_batch(load_scenario(name, list(overrides)), seed=seed))


@pytest.fixture(scope="module")
def project_law() -> list[dict]:
    return _metrics("paper", GOAL_PATH)


@pytest.fixture(scope="module")
def paper_law() -> list[dict]:
    return _metrics("paper", *PAPER_LAW_SET)


def test_the_defaults_meet_the_project_goals_on_every_follower(project_law: list[dict]) -> None:
    """Issue 17: path <= 0.15 m after 30 s, settled (within 0.15 m) in 15 s, arc <= 0.25 m,
    neighbour error <= 0.1 m, <= 2 Hz, no interval below 20 ms."""
    for m in project_law:
        assert m["max_path_error_after_30s_m"] <= 0.15, m
        assert m["settle_time_s"] is not None and m["settle_time_s"] <= 15.0, m
        assert m["max_arc_error_after_30s_m"] <= 0.25, m
        assert m["neighbour_estimate_error_max_m"] <= 0.1, m
        assert m["rate_hz"] <= 2.0, m
        assert m["min_interval_s"] >= 0.02, m
        # no Zeno behaviour: the observed minimum is above the analytic bound (docs/control.md)
        assert 0.0 < m["zeno_bound_s"] <= m["min_interval_s"], m


def test_the_defaults_pass_the_paper_scenario_check() -> None:
    assert check_thresholds(run_batch(load_scenario("paper"), record=False)) == []


def test_the_paper_law_still_reproduces_its_figures(paper_law: list[dict]) -> None:
    """``PAPER_LAW`` flies exactly what the paper's law flew before this project's law
    (docs/reproduction.md; issue 17's table)."""
    rounded = [
        [round(m[key], 3) for m in paper_law]
        for key in ("max_path_error_after_30s_m", "max_arc_error_after_30s_m")
    ]
    assert rounded == [[0.164, 0.180, 0.176, 0.180], [0.105, 0.270, 0.413, 0.141]]
    assert [m["triggers"] for m in paper_law] == [726, 782, 696, 757]
    assert [m["settle_time_s"] for m in paper_law] == pytest.approx([14.55, 13.0, 10.31, 11.0])


def test_the_paper_law_meets_the_papers_claims(paper_law: list[dict]) -> None:
    for m in paper_law:
        assert m["settle_time_s"] is not None and m["settle_time_s"] <= 30.0, m
        assert m["max_path_error_after_30s_m"] <= 0.3, m
        assert m["max_arc_error_after_30s_m"] <= 0.5, m
        assert m["neighbour_estimate_error_max_m"] < 0.2, m
        assert m["mean_interval_s"] >= 0.15, m
        assert 0.0 < m["zeno_bound_s"] <= m["min_interval_s"], m
        assert m["reduction_vs_20hz"] > 0.6, m
        assert m["usde_heading_rms"] < 0.01, m  # rad/s (reference: 0.002-0.010)
        assert m["usde_speed_rms"] < 0.15, m  # m/s (reference: 0.02-0.14)


def test_the_project_law_beats_the_paper_law_on_every_follower(
    project_law: list[dict], paper_law: list[dict]
) -> None:
    """Tighter lanes, smaller arc errors, fewer broadcasts at a smaller neighbour error."""
    for ours, paper in zip(project_law, paper_law, strict=True):
        assert ours["max_path_error_after_30s_m"] < 0.2 * paper["max_path_error_after_30s_m"]
        assert ours["max_arc_error_after_30s_m"] < 0.5 * paper["max_arc_error_after_30s_m"]
        assert ours["triggers"] < 0.35 * paper["triggers"]
        assert ours["neighbour_estimate_error_max_m"] <= paper["neighbour_estimate_error_max_m"]


def test_twice_the_wind_keeps_the_arc_error_within_half_a_metre() -> None:
    for ours in _metrics("paper", "wind.scale=2"):
        assert ours["max_arc_error_after_30s_m"] <= 0.5, ours
        assert ours["max_path_error_after_30s_m"] <= 0.15, ours
        assert ours["rate_hz"] <= 2.0, ours
    paper = _metrics("paper", "wind.scale=2", *PAPER_LAW_SET)
    assert max(m["max_arc_error_after_30s_m"] for m in paper) > 0.5  # F3: the paper misses


def test_each_law_removes_its_source_of_error() -> None:
    """Path floor: the desired course's turn left to the USDE; F3's arc peak: the lag of the
    along-track wind estimate as the path turns under the wind (docs/control.md)."""
    base = _metrics("paper", *PAPER_LAW_SET)
    curvature = _metrics("paper", *PAPER_LAW_SET, "FORM_HDG_FF=1")
    wind = _metrics("paper", *PAPER_LAW_SET, "FORM_WIND_FF=1")
    for b, c, w in zip(base, curvature, wind, strict=True):
        assert c["max_path_error_after_30s_m"] < 0.25 * b["max_path_error_after_30s_m"]
        assert w["max_arc_error_after_30s_m"] <= b["max_arc_error_after_30s_m"]
    assert wind[2]["max_arc_error_after_30s_m"] < 0.2 * base[2]["max_arc_error_after_30s_m"]


def test_paper_literal_heading_law_cannot_hold_the_lane() -> None:
    """Mode P: the crosswind leaves a bias ~ v_perp / (k1 u) (docs/control.md, heading law),
    metres for F3."""
    literal = _metrics("paper", *PAPER_LAW_SET, "FORM_HDG_MODE=1", "ETM_MU=1e-5")
    worst = max(m["max_path_error_after_30s_m"] for m in literal)
    assert worst > 3.0  # F3: 2.5 m/s crosswind / (0.03 * 20) = 4.2 m
    assert any(m["settle_time_s"] is None for m in literal)
    # and the paper's own threshold mu = 1e-5 m^2 sends more than 20 Hz periodic would
    assert all(m["rate_hz"] > 20.0 for m in literal)


def test_constant_turn_predictor_needs_far_fewer_broadcasts(paper_law: list[dict]) -> None:
    """>= 40 % fewer triggers than dead reckoning at equal or smaller estimate error."""
    turn = _metrics("paper", *PAPER_LAW_SET, "ETM_PRED=1", "ETM_MU=2e-3")
    for straight, better in zip(paper_law, turn, strict=True):
        assert better["triggers"] <= 0.6 * straight["triggers"], (straight, better)
        assert (
            better["neighbour_estimate_error_max_m"] <= straight["neighbour_estimate_error_max_m"]
        )
        assert better["max_path_error_after_30s_m"] <= 0.3
        assert better["max_arc_error_after_30s_m"] <= 0.5


def test_dynamic_trigger_matches_the_table3_rates() -> None:
    for m in _metrics("paper", *PAPER_LAW_SET, "ETM_MODE=1", "ETM_MU=1e-3"):
        assert 0.14 <= m["mean_interval_s"] <= 0.2, m
        assert m["max_path_error_after_30s_m"] <= 0.3
        assert 0.0 < m["zeno_bound_s"] <= m["min_interval_s"], m  # the bound holds here too


@pytest.mark.parametrize("topology", ["table1", "chain"])
def test_other_topologies_converge(topology: str) -> None:
    for m in _metrics("paper", f"topology={topology!r}".replace("'", '"')):
        assert m["max_path_error_after_30s_m"] <= 0.15, m
        assert m["max_arc_error_after_30s_m"] <= 0.5, m
        assert m["max_gap_error_after_30s_m"] < 1.0, m


def test_random_starts_converge_within_30_s() -> None:
    """A few of benchmarks/bench_random_starts.py's 500 starts, both directions."""
    for direction in (-1, 1):
        spread = [
            f"path.direction={direction}",
            "monte_carlo.position_spread_m=10",
            f"monte_carlo.heading_spread_rad={np.pi}",
            "duration_s=60",
        ]
        result = run_batch(load_scenario("paper", spread), runs=6, seed=4, record=False)
        assert result.accumulators[1:, :, k.A_MAX_EH].max() <= 0.5
        assert result.accumulators[1:, :, k.A_MAX_PATH].max() <= 0.2


def test_lab_scenario_meets_its_thresholds_at_2_hz() -> None:
    result = run_batch(load_scenario("lab"), seed=3)
    assert check_thresholds(result) == []
    for m in follower_metrics(result):
        assert m["max_path_error_after_30s_m"] <= 0.1
        assert m["settle_time_s"] <= 30.0
        assert m["rate_hz"] <= 2.0, m
        # the estimator's noise makes the trigger error rough: the bound degenerates
        assert m["zeno_bound_s"] < 0.02 < m["min_interval_s"], m


def test_a_sweeps_run_0_is_the_nominal_single_run() -> None:
    """Noise, gusts and all: run 0 of a sweep is ``run_batch(scenario, seed)`` to the bit;
    the randomised runs start elsewhere."""
    scenario = load_scenario("lab", ["duration_s=20"])
    single = run_batch(scenario, seed=5, record=False)
    sweep = run_batch(scenario, runs=3, seed=5, record=False)
    assert sweep.runs == 3 and list(sweep.sweep_runs) == [1, 2, 3]
    np.testing.assert_array_equal(sweep.accumulators[0], single.accumulators[0])
    assert not np.array_equal(sweep.accumulators[1], single.accumulators[0])


def test_seeded_runs_are_reproducible_and_seeds_matter() -> None:
    scenario = load_scenario("lab")
    a = run_batch(scenario, runs=3, seed=7, record=False)
    b = run_batch(scenario, runs=3, seed=7, record=False)
    c = run_batch(scenario, runs=3, seed=8, record=False)
    np.testing.assert_array_equal(a.accumulators, b.accumulators)
    assert not np.array_equal(a.accumulators, c.accumulators)


def test_batched_runs_equal_the_single_run_to_round_off() -> None:
    nominal = [
        "monte_carlo.position_spread_m=0",
        "monte_carlo.heading_spread_rad=0",
        "monte_carlo.wind_phase_spread_s=0",
    ]
    scenario = load_scenario("paper", nominal)
    single = run_batch(scenario, runs=1, record=False)
    batch = run_batch(scenario, runs=5, record=False)
    for r in range(6):
        np.testing.assert_allclose(batch.accumulators[r], single.accumulators[0], rtol=1e-12)


def test_chunking_does_not_change_the_result() -> None:
    paper = load_scenario("paper", ["duration_s=20"])
    np.testing.assert_array_equal(
        run_batch(paper, chunk_s=20.0).accumulators, run_batch(paper, chunk_s=0.37).accumulators
    )


def test_monte_carlo_sweep_reports_distributions() -> None:
    result = run_batch(load_scenario("paper", ["duration_s=60"]), runs=16, seed=5)
    doc = to_json(result)
    assert doc["runs"] == 16
    dist = doc["distribution"]
    assert [row["id"] for row in dist] == [2, 3, 4, 5]
    for row in dist:
        path = row["max_path_error_after_30s_m"]
        assert path["missing"] == 0
        assert path["max"] <= 0.15
        assert path["min"] <= path["p50"] <= path["p95"] <= path["max"]
        assert row["triggers"]["std"] > 0  # the runs really differ
    assert result.accumulators[:, :, k.A_TRIGGERS].min() > 0
    # the headline rows are the nominal run's
    assert doc["followers"] == follower_metrics(result, 0)


def _pose_at_arc(path: np.ndarray, arc_m: float) -> tuple[float, float, float]:
    """The point of the path at arc coordinate ``arc_m``, heading along the travel."""
    ecc = np.linspace(0.0, 2.0 * np.pi, 7201)
    points = [point_at_anomaly(path, e, 1.0) for e in ecc]
    arcs = np.array([arc_coordinate(path, x, y)[0] for x, y in points])
    k = int(np.argmin(np.abs(wrap_arc(arcs - arc_m, path[PATH_PERIMETER]))))
    ahead = k - 1 if path[PATH_LAM] < 0 else k + 1  # the anomaly falls clockwise
    (x0, y0), (x1, y1) = points[k], points[ahead % len(points)]
    return x0, y0, float(np.arctan2(y1 - y0, x1 - x0))


def test_a_ring_formation_forms_and_assignment_shortens_the_join() -> None:
    """Slots beyond half the perimeter are reachable (``gap_error``), and the places of
    least arc travel form a ring joined with the places swapped faster than the fixed ones."""
    scenario = load_scenario("paper")
    path = scenario.path.to_path()
    leader_arc = arc_coordinate(path, scenario.leader.x_m, scenario.leader.y_m)[0]
    slots = [-k * path[PATH_PERIMETER] / 5 for k in range(1, 5)]
    ring = ["duration_s=90", "thresholds.arc_error_m=0.5"]
    for i, slot in enumerate(slots, start=1):
        ring += [f"followers.{i}.lane_m=0", f"followers.{i}.slot_m={slot}"]
        # each follower starts at the place of the follower opposite it in the ring
        x, y, heading = _pose_at_arc(path, leader_arc + slots[4 - i])
        ring += [f"followers.{i}.x_m={x}", f"followers.{i}.y_m={y}"]
        ring.append(f"followers.{i}.heading_rad={heading}")
    fixed = _metrics("paper", *ring)
    assigned = _metrics("paper", *ring, "assign_slots=true")
    for m in fixed + assigned:
        assert m["arc_settle_time_s"] is not None, m
    slowest = max(m["arc_settle_time_s"] for m in assigned)
    assert slowest < 0.5 * max(m["arc_settle_time_s"] for m in fixed)
