"""Per-follower metrics of a batch run (definitions in docs/metrics.md)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from firmware_model.slots import P_ETM_MU
from sitl.batch import kernel as k
from sitl.batch.run import BatchResult

PERIODIC_RATE_HZ = 20.0

METRIC_KEYS = (
    "max_path_error_after_30s_m",
    "settle_time_s",
    "max_arc_error_after_30s_m",
    "arc_settle_time_s",
    "max_gap_error_after_30s_m",
    "triggers",
    "mean_interval_s",
    "min_interval_s",
    "rate_hz",
    "reduction_vs_20hz",
    "usde_heading_rms",
    "usde_speed_rms",
    "neighbour_estimate_error_max_m",
    "zeno_bound_s",
)


def _follower_metrics(result: BatchResult, run: int, i: int) -> dict[str, float | None]:
    acc = result.accumulators[run, i]
    dt = result.scenario.control_dt_s
    duration = result.sim_time_s
    triggers = int(acc[k.A_TRIGGERS])
    last_out = acc[k.A_LAST_OUT]
    final_out = acc[k.A_FINAL_PATH] > result.scenario.thresholds.path_error_m
    settle = None if final_out else (0.0 if last_out < 0 else float(last_out + dt))
    arc_out = acc[k.A_LAST_ARC_OUT]
    arc_final_out = acc[k.A_FINAL_ARC] > result.scenario.thresholds.arc_error_m
    arc_settle = None if arc_final_out else (0.0 if arc_out < 0 else float(arc_out + dt))
    usde_n = max(acc[k.A_USDE_N], 1.0)
    rate = triggers / duration
    mu = result.params[i, P_ETM_MU]
    a_bar = acc[k.A_ERR_ACC_MAX]
    zeno = math.sqrt(2.0 * math.sqrt(mu) / a_bar) if a_bar > 0 else None
    return {
        "max_path_error_after_30s_m": float(acc[k.A_MAX_PATH]),
        "settle_time_s": settle,
        "max_arc_error_after_30s_m": float(acc[k.A_MAX_EH]),
        "arc_settle_time_s": arc_settle,
        "max_gap_error_after_30s_m": float(acc[k.A_MAX_GAP]),
        "triggers": triggers,
        "mean_interval_s": float(acc[k.A_SUM_INTERVAL] / triggers) if triggers else None,
        "min_interval_s": float(acc[k.A_MIN_INTERVAL]) if triggers else None,
        "rate_hz": float(rate),
        "reduction_vs_20hz": float(1.0 - rate / PERIODIC_RATE_HZ),
        "usde_heading_rms": float(math.sqrt(acc[k.A_USDE_W_SS] / usde_n)),
        "usde_speed_rms": float(math.sqrt(acc[k.A_USDE_V_SS] / usde_n)),
        "neighbour_estimate_error_max_m": float(acc[k.A_NB_ERR_MAX]),
        "zeno_bound_s": zeno,
    }


def follower_metrics(result: BatchResult, run: int = 0) -> list[dict[str, Any]]:
    """Metrics of every follower in one run, ids 2..N+1 (vehicle sysids)."""
    n = result.accumulators.shape[1]
    return [{"id": i + 2, **_follower_metrics(result, run, i)} for i in range(n)]


def distribution(result: BatchResult) -> list[dict[str, Any]]:
    """Per follower and metric: mean, std, min, p50, p95, max over the randomised runs (not
    the nominal run 0) and how many had no value."""
    n = result.accumulators.shape[1]
    rows = []
    for i in range(n):
        per_run = [_follower_metrics(result, r, i) for r in result.sweep_runs]
        row: dict[str, Any] = {"id": i + 2}
        for key in METRIC_KEYS:
            values = np.array([m[key] for m in per_run if m[key] is not None], dtype=float)
            missing = result.runs - len(values)
            if len(values) == 0:
                row[key] = {"missing": missing}
                continue
            row[key] = {
                "mean": float(values.mean()),
                "std": float(values.std()),
                "min": float(values.min()),
                "p50": float(np.percentile(values, 50)),
                "p95": float(np.percentile(values, 95)),
                "max": float(values.max()),
                "missing": missing,
            }
        rows.append(row)
    return rows


def threshold_failures(
    vid: int,
    path_error_m: float,
    arc_error_m: float | None,
    neighbour_error_m: float | None,
    mean_interval_s: float | None,
    thresholds,
    after_s: float,
    settled: bool = True,
) -> list[str]:
    """The failed claims of one follower (``settled``: its path error ended inside the
    threshold)."""
    th = thresholds
    failures = []
    if not settled or path_error_m > th.path_error_m:
        failures.append(
            f"vehicle {vid}: path error {path_error_m:.3f} m "
            f"> {th.path_error_m} m after {after_s:g} s"
        )
    if arc_error_m is not None and arc_error_m > th.arc_error_m:
        failures.append(f"vehicle {vid}: arc error {arc_error_m:.3f} m > {th.arc_error_m} m")
    if neighbour_error_m is not None and neighbour_error_m >= th.neighbour_error_m:
        failures.append(
            f"vehicle {vid}: neighbour estimate error "
            f"{neighbour_error_m:.3f} m >= {th.neighbour_error_m} m"
        )
    if mean_interval_s is not None and mean_interval_s < th.min_mean_interval_s:
        failures.append(
            f"vehicle {vid}: mean inter-event interval {mean_interval_s:.3f} s "
            f"< {th.min_mean_interval_s} s"
        )
    return failures


def check_thresholds(result: BatchResult, run: int = 0) -> list[str]:
    """Failed claims of a run (default: the nominal one), as human-readable lines (empty
    when everything holds)."""
    failures = []
    for m in follower_metrics(result, run):
        failures += threshold_failures(
            m["id"],
            m["max_path_error_after_30s_m"],
            m["max_arc_error_after_30s_m"],
            m["neighbour_estimate_error_max_m"],
            m["mean_interval_s"],
            result.scenario.thresholds,
            result.scenario.metrics_after_s,
            settled=m["settle_time_s"] is not None,
        )
    return failures


def check_sitl_rows(rows: list[dict[str, Any]], thresholds, after_s: float) -> list[str]:
    """The same claims on the SITL's truth metrics (``followers`` of ``--metrics-json``);
    a follower without samples (it never got into formation) fails."""
    failures = []
    for r in rows:
        if not r.get("samples"):
            failures.append(f"vehicle {r['id']}: no truth samples (never in formation)")
            continue
        rate = r.get("trigger_rate_hz")
        failures += threshold_failures(
            r["id"],
            r["max_path_error_m"],
            r["max_arc_error_m"],
            r["neighbour_estimate_error_max_m"],
            1.0 / rate if rate else None,
            thresholds,
            after_s,
        )
    return failures


def to_json(result: BatchResult) -> dict[str, Any]:
    """The JSON document of a run: the nominal run's ``followers``; a sweep adds the
    per-metric distributions over its randomised runs."""
    doc: dict[str, Any] = {
        "scenario": result.scenario.name,
        "runs": result.runs,
        "followers": follower_metrics(result, 0),
        "sim_time_s": result.sim_time_s,
        "wall_time_s": result.wall_time_s,
    }
    if result.runs > 1:
        doc["distribution"] = distribution(result)
    return doc
