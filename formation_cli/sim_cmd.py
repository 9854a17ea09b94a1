"""``formation sim``: headless batch runs and Monte-Carlo sweeps of a scenario."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from formation_cli.arg_types import SEED, integer

MAX_RUNS = 100_000
MAX_POINTS = 100_000
MAX_WORKERS = 256
DEFAULT_CHUNK_RUNS = 250

TABLE_COLUMNS = (
    ("max_path_error_after_30s_m", "path>30s m", "{:.3f}"),
    ("settle_time_s", "settle s", "{:.1f}"),
    ("max_arc_error_after_30s_m", "e_h>30s m", "{:.3f}"),
    ("arc_settle_time_s", "e_h settle s", "{:.1f}"),
    ("max_gap_error_after_30s_m", "gap>30s m", "{:.3f}"),
    ("triggers", "triggers", "{:d}"),
    ("mean_interval_s", "mean int s", "{:.3f}"),
    ("min_interval_s", "min int s", "{:.3f}"),
    ("rate_hz", "rate Hz", "{:.2f}"),
    ("reduction_vs_20hz", "vs 20Hz", "{:.0%}"),
    ("usde_heading_rms", "usde_w rms", "{:.4f}"),
    ("usde_speed_rms", "usde_v rms", "{:.3f}"),
    ("neighbour_estimate_error_max_m", "nb err m", "{:.3f}"),
    ("zeno_bound_s", "zeno bnd s", "{:.3f}"),
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run a scenario headless and print per-follower metrics",
        description="Run a scenario headless (batch kernel, perfect network) and print metrics.",
    )
    p.add_argument("scenario", help="shipped scenario name (paper, lab) or a TOML path")
    p.add_argument(
        "--runs",
        type=integer(1, MAX_RUNS),
        default=1,
        help="randomised Monte-Carlo runs besides the nominal one (1: the nominal run only); "
        "in a sweep, the runs of each design point",
    )
    p.add_argument("--seed", type=SEED, default=0, help="random seed")
    p.add_argument("--json", type=Path, help="write the metrics as JSON here")
    p.add_argument("--plots", type=Path, help="write PNG figures into this folder")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario key, e.g. wind.scale=0.5 or FORM_K1=0.05 (repeatable)",
    )
    p.add_argument(
        "--check", action="store_true", help="exit 1 if the nominal run misses a threshold"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    sweep = p.add_argument_group(
        "sweeps", "a design of scenarios, one Parquet row per run (docs/metrics.md, Sweeps)"
    )
    sweep.add_argument(
        "--out", type=Path, help="fly a sweep: rows to this Parquet file (rerun to resume)"
    )
    sweep.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=VALUES",
        help="a grid axis: KEY=[v1, v2, ...] or KEY=LOW:HIGH:COUNT (repeatable: all combinations)",
    )
    sweep.add_argument(
        "--random",
        action="append",
        default=[],
        metavar="KEY=RANGE",
        help="a random axis: KEY=LOW:HIGH (uniform) or KEY=[v1, v2, ...] (repeatable)",
    )
    sweep.add_argument(
        "--samples",
        type=integer(1, MAX_POINTS),
        default=0,
        help="random design points (each combined with every grid point)",
    )
    sweep.add_argument(
        "--chunk-runs",
        type=integer(2, MAX_RUNS),
        default=DEFAULT_CHUNK_RUNS,
        help=f"runs per vectorised chunk (one task; default {DEFAULT_CHUNK_RUNS})",
    )
    where = sweep.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=integer(1, MAX_WORKERS),
        help="fly the chunks on a local Dask cluster of this many worker processes",
    )
    where.add_argument(
        "--scheduler", metavar="ADDRESS", help="fly the chunks on the Dask cluster at ADDRESS"
    )
    p.set_defaults(func=run)


def _cell(value: Any, fmt: str) -> str:
    return "-" if value is None else fmt.format(value)


def format_table(rows: list[dict[str, Any]]) -> str:
    """A fixed-width table, one row per follower."""
    header = ["id"] + [title for _, title, _ in TABLE_COLUMNS]
    body = [[str(r["id"])] + [_cell(r[key], fmt) for key, _, fmt in TABLE_COLUMNS] for r in rows]
    widths = [max(len(h), *(len(b[c]) for b in body)) for c, h in enumerate(header)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(b, widths, strict=True)) for b in body]
    return "\n".join(lines)


def format_distribution(rows: list[dict[str, Any]]) -> str:
    """Per metric and follower: mean +- std, p95 and max over the sweep."""
    lines = []
    for key, title, _ in TABLE_COLUMNS:
        parts = []
        for r in rows:
            d = r[key]
            if "mean" not in d:
                parts.append(f"{r['id']}: -")
                continue
            missing = f" ({d['missing']} n/a)" if d["missing"] else ""
            parts.append(
                f"{r['id']}: {d['mean']:.3g}+-{d['std']:.2g} p95 {d['p95']:.3g} "
                f"max {d['max']:.3g}{missing}"
            )
        lines.append(f"{title:>11}  " + " | ".join(parts))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    sweep = (args.grid, args.random, args.samples, args.workers, args.scheduler)
    if args.out is not None or any(sweep):
        from formation_cli.sim_sweep import run_sweep_command

        return run_sweep_command(args)
    from sitl.batch.metrics import check_thresholds, distribution, follower_metrics, to_json
    from sitl.batch.run import run_batch
    from sitl.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.overrides)
    progress = None
    bar = None
    if not args.no_progress and args.runs * scenario.duration_s >= 1000:
        from tqdm import tqdm

        bar = tqdm(total=100, unit="%", desc=f"{scenario.name} x{args.runs}", file=sys.stderr)

        def progress(done: int, total: int) -> None:
            bar.n = int(100 * done / total)
            bar.refresh()

    result = run_batch(scenario, runs=args.runs, seed=args.seed, record=True, progress=progress)
    if bar is not None:
        bar.close()
    kernel_runs = result.accumulators.shape[0]
    runs = "the nominal run" + (f" + {result.runs} randomised, each" if kernel_runs > 1 else ",")
    print(
        f"scenario {scenario.name}: {runs} {result.sim_time_s:g} s simulated "
        f"in {result.wall_time_s:.2f} s wall "
        f"({kernel_runs * result.sim_time_s / max(result.wall_time_s, 1e-9):.0f}x real time)"
    )
    if kernel_runs > 1:
        print("nominal run (the scenario as written):")
    print(format_table(follower_metrics(result, 0)))
    if kernel_runs > 1:
        missed = sum(1 for r in result.sweep_runs if check_thresholds(result, r))
        print(f"\ndistribution over the {result.runs} randomised runs ({missed} missed a claim):")
        print(format_distribution(distribution(result)))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(to_json(result), indent=2))
        print(f"metrics written to {args.json}")
    if args.plots:
        from sitl.batch.plots import write_figures

        files = write_figures(result, args.plots)
        print(f"{len(files)} figures written to {args.plots}")
    failures = check_thresholds(result, 0)
    for line in failures:
        print(f"threshold missed (nominal run): {line}")
    return 1 if args.check and failures else 0
