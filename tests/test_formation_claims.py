"""The paper's claims on seeded headless runs, and what the paper-literal law cannot do."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.batch import kernel as k
from sitl.batch.metrics import check_thresholds, follower_metrics, to_json
from sitl.batch.run import run_batch
from sitl.scenario import load_scenario


def _metrics(name: str, *overrides: str) -> list[dict]:
    return follower_metrics(run_batch(load_scenario(name, list(overrides)), seed=0))


@pytest.fixture(scope="module")
def paper_w() -> list[dict]:
    return _metrics("paper")


def test_paper_mode_w_meets_every_claim(paper_w: list[dict]) -> None:
    for m in paper_w:
        assert m["settle_time_s"] is not None and m["settle_time_s"] <= 30.0, m
        assert m["max_path_error_after_30s_m"] <= 0.3, m
        assert m["max_arc_error_after_30s_m"] <= 0.5, m
        assert m["neighbour_estimate_error_max_m"] < 0.2, m
        assert m["mean_interval_s"] >= 0.15, m
        # no Zeno behaviour: a positive minimum, above the analytic bound (docs/control.md)
        assert m["min_interval_s"] > 0.0
        assert 0.0 < m["zeno_bound_s"] <= m["min_interval_s"], m
        assert m["reduction_vs_20hz"] > 0.6, m


def test_paper_mode_w_usde_estimates_are_accurate(paper_w: list[dict]) -> None:
    for m in paper_w:
        assert m["usde_heading_rms"] < 0.01, m  # rad/s (reference: 0.002-0.010)
        assert m["usde_speed_rms"] < 0.15, m  # m/s (reference: 0.02-0.14)


def test_paper_literal_heading_law_cannot_hold_the_lane() -> None:
    """Mode P: the crosswind leaves a bias ~ v_perp / (k1 u) (docs/control.md, heading law),
    metres for F3."""
    literal = _metrics("paper", "FORM_HDG_MODE=1", "ETM_MU=1e-5")
    worst = max(m["max_path_error_after_30s_m"] for m in literal)
    assert worst > 3.0  # F3: 2.5 m/s crosswind / (0.03 * 20) = 4.2 m
    assert any(m["settle_time_s"] is None for m in literal)
    # and the paper's own threshold mu = 1e-5 m^2 sends more than 20 Hz periodic would
    assert all(m["rate_hz"] > 20.0 for m in literal)


def test_constant_turn_predictor_needs_far_fewer_broadcasts(paper_w: list[dict]) -> None:
    """>= 40 % fewer triggers than dead reckoning at equal or smaller estimate error."""
    turn = _metrics("paper", "ETM_PRED=1", "ETM_MU=2e-3")
    for straight, better in zip(paper_w, turn, strict=True):
        assert better["triggers"] <= 0.6 * straight["triggers"], (straight, better)
        assert (
            better["neighbour_estimate_error_max_m"] <= straight["neighbour_estimate_error_max_m"]
        )
        assert better["max_path_error_after_30s_m"] <= 0.3
        assert better["max_arc_error_after_30s_m"] <= 0.5


def test_dynamic_trigger_matches_the_table3_rates() -> None:
    for m in _metrics("paper", "ETM_MODE=1", "ETM_MU=1e-3"):
        assert 0.14 <= m["mean_interval_s"] <= 0.2, m
        assert m["max_path_error_after_30s_m"] <= 0.3


@pytest.mark.parametrize("topology", ["table1", "chain"])
def test_other_topologies_converge(topology: str) -> None:
    for m in _metrics("paper", f"topology={topology!r}".replace("'", '"')):
        assert m["max_path_error_after_30s_m"] <= 0.3, m
        assert m["max_arc_error_after_30s_m"] <= 0.6, m
        assert m["max_gap_error_after_30s_m"] < 3.0, m


def test_lab_scenario_converges_under_noise_and_gusts() -> None:
    result = run_batch(load_scenario("lab"), seed=3)
    assert check_thresholds(result) == []
    for m in follower_metrics(result):
        assert m["max_path_error_after_30s_m"] <= 0.1
        assert m["settle_time_s"] <= 30.0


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
    for r in range(5):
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
        assert path["max"] <= 0.3
        assert path["min"] <= path["p50"] <= path["p95"] <= path["max"]
        assert row["triggers"]["std"] > 0  # the runs really differ
    assert result.accumulators[:, :, k.A_TRIGGERS].min() > 0
