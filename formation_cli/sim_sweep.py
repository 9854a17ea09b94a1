"""``formation sim ... --out FILE``: a sweep, its rows streamed to Parquet, resumable."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

MAX_SUMMARY_POINTS = 20
"""Design points listed one per line after a sweep (more: the totals only)."""


def run_sweep_command(args: argparse.Namespace) -> int:
    from sitl.batch.design import build_design, parse_grid, parse_random
    from sitl.batch.sweep import run_sweep
    from sitl.batch.sweep_store import SweepStore

    if args.out is None:
        raise ValueError("--grid, --random, --samples, --workers and --scheduler need --out FILE")
    for flag, given in (("--json", args.json), ("--plots", args.plots), ("--check", args.check)):
        if given:
            raise ValueError(f"{flag} is for a single batch; a sweep's rows go to --out")
    design = build_design(
        args.scenario,
        args.overrides,
        [parse_grid(text) for text in args.grid],
        [parse_random(text) for text in args.random],
        args.samples,
        args.runs,
        args.chunk_runs,
        args.seed,
    )
    store = SweepStore(args.out, design)
    where = _where(args)
    total = design.total_runs
    if not store.complete:
        bar = None
        if not args.no_progress:
            from tqdm import tqdm

            bar = tqdm(
                total=total,
                initial=store.resumed_runs,
                unit="run",
                desc=f"{design.scenarios[0].name} sweep",
                file=sys.stderr,
            )
        if store.resumed_runs:
            print(
                f"resuming: {store.resumed_runs} of {total} runs "
                f"({len(store.done)} of {len(design.chunks)} chunks) already in {store.parts}"
            )
        start = time.perf_counter()
        try:
            run_sweep(design, store, args.workers, args.scheduler, bar.update if bar else None)
        except KeyboardInterrupt:
            if bar is not None:
                bar.close()
            print(
                f"interrupted: {len(store.done)} of {len(design.chunks)} chunks kept in "
                f"{store.parts}; run the same command again to resume",
                file=sys.stderr,
            )
            return 130
        if bar is not None:
            bar.close()
        wall = time.perf_counter() - start
        flown = total - store.resumed_runs
        print(
            f"sweep {design.scenarios[0].name}: {len(design.values)} points x "
            f"{design.runs} runs = {total} runs ({flown} flown {where} in {wall:.1f} s wall, "
            f"{flown / max(wall, 1e-9):.1f} runs/s)"
        )
    else:
        print(f"{args.out} holds this sweep, complete: nothing to fly")
    table = store.finish()
    print(f"{table.num_rows} rows in {args.out}")
    print(summary(table, design))
    return 0


def _where(args: argparse.Namespace) -> str:
    if args.scheduler:
        return f"on the Dask cluster at {args.scheduler}"
    if args.workers:
        return f"on a local Dask cluster of {args.workers} workers"
    return "in this process"


def summary(table: Any, design: Any) -> str:
    """Per design point (up to MAX_SUMMARY_POINTS): runs, runs missing a claim, worst path
    error after the settling time (median and max over the runs)."""
    import numpy as np

    columns = table.to_pydict()
    point = np.asarray(columns["point"])
    missed = np.asarray(columns["claims_missed"])
    path_keys = [k for k in columns if k.endswith(".max_path_error_after_30s_m")]
    worst = np.max(np.array([columns[k] for k in path_keys], dtype=float), axis=0)
    lines = [f"{int((missed > 0).sum())} of {len(missed)} runs missed a claim"]
    if len(design.values) > MAX_SUMMARY_POINTS or not design.keys:
        return lines[0]
    lines.append("point  " + "  ".join(design.keys) + "  runs  missed  path>30s m (median, max)")
    for p, values in enumerate(design.values):
        mine = point == p
        text = "  ".join(f"{values[k]!r}" for k in design.keys)
        lines.append(
            f"{p:5d}  {text}  {int(mine.sum())}  {int((missed[mine] > 0).sum())}  "
            f"{np.median(worst[mine]):.3f}, {worst[mine].max():.3f}"
        )
    return "\n".join(lines)
