"""Benchmark of sweeps (``formation sim ... --out``) on a local Dask cluster (issue 18).

Measures, in one sitting, in this order:
  * the scaling from 1 to 2 workers on a smaller sweep (default 1,000 runs), measured
    side by side (1, 2 workers, ``--repeats`` times): efficiency = T1 / (2 T2), from the
    best of each, the cluster's start timed apart, and the workers' CPU seconds per run;
  * a ``--runs`` sweep of the paper scenario (default 10,000 runs) on a LocalCluster of
    2 workers: wall time from the cluster's start to the merged Parquet file;
  * the single-machine path: one ``run_batch(paper, runs=N)`` against the same N runs as
    an in-process sweep (chunks one after another, the kernel on every core).
Each line records the load average before and after: the machine may be shared.
Prints a Markdown table for docs/benchmarks.md.

    python benchmarks/bench_sweep.py [--runs 10000] [--scaling-runs 1000] [--local-runs 500]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from sitl.batch.design import build_design
from sitl.batch.run import run_batch
from sitl.batch.sweep import dask_client, run_sweep
from sitl.batch.sweep_store import SweepStore
from sitl.scenario import load_scenario


def sweep_wall(runs: int, chunk_runs: int, workers: int | None, seed: int = 1) -> float:
    """Wall seconds of a paper sweep of ``runs`` runs into a fresh file (a local cluster of
    ``workers`` started and stopped within it; None: in this process)."""
    design = build_design("paper", [], [], [], 0, runs, chunk_runs, seed)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        store = SweepStore(Path(tmp) / "sweep.parquet", design)
        run_sweep(design, store, workers=workers)
        rows = store.finish().num_rows
        wall = time.perf_counter() - start
    assert rows == runs, rows
    return wall


def cluster_sweep(runs: int, chunk_runs: int, workers: int, seed: int = 1) -> dict:
    """On a local cluster already started (its start timed apart): the sweep's wall
    seconds and the CPU seconds its workers spent."""
    start = time.perf_counter()
    with dask_client(workers, None) as client:
        started = time.perf_counter() - start
        design = build_design("paper", [], [], [], 0, runs, chunk_runs, seed)
        address = client.scheduler.address
        cpu_before = client.run(time.process_time)
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            store = SweepStore(Path(tmp) / "sweep.parquet", design)
            run_sweep(design, store, scheduler=address)
            rows = store.finish().num_rows
            wall = time.perf_counter() - start
        cpu_after = client.run(time.process_time)
    assert rows == runs, rows
    cpu = sum(cpu_after[w] - cpu_before[w] for w in cpu_after)
    return {"start": started, "wall": wall, "cpu": cpu}


def measured(label: str, fn: Callable[[], dict]) -> tuple[dict, str]:
    before = os.getloadavg()[0]
    result = fn()
    after = os.getloadavg()[0]
    text = ", ".join(f"{k} {v:.1f} s" for k, v in result.items())
    print(f"  {label}: {text} (load {before:.2f} -> {after:.2f})", flush=True)
    return result, f"{before:.1f}-{after:.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--chunk-runs", type=int, default=250)
    parser.add_argument("--scaling-runs", type=int, default=1000)
    parser.add_argument("--scaling-chunk-runs", type=int, default=50)
    parser.add_argument("--local-runs", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; load {os.getloadavg()}")
    run_batch(load_scenario("paper"), runs=2, record=False)  # compile or load the cache
    rows = []

    print("scaling, side by side:")
    one, two, load1, load2 = [], [], [], []
    for _ in range(args.repeats):
        result, load = measured(
            "1 worker", lambda: cluster_sweep(args.scaling_runs, args.scaling_chunk_runs, 1)
        )
        one.append(result)
        load1.append(load)
        result, load = measured(
            "2 workers", lambda: cluster_sweep(args.scaling_runs, args.scaling_chunk_runs, 2)
        )
        two.append(result)
        load2.append(load)
    t1 = min(r["wall"] for r in one)
    t2 = min(r["wall"] for r in two)
    label = f"{args.scaling_runs}-run sweep, chunks of {args.scaling_chunk_runs}"
    for name, results, loads in ((f"{label}, 1 worker", one, load1), ("2 workers", two, load2)):
        rows.append(
            (
                name,
                ", ".join(f"{r['wall']:.1f}" for r in results) + " s",
                ", ".join(f"{r['cpu'] / args.scaling_runs * 1000:.0f}" for r in results),
                ", ".join(f"{r['start']:.1f}" for r in results) + " s",
                ", ".join(loads),
            )
        )
    rows.append(("efficiency T1 / (2 T2), best wall of each", f"{t1 / (2 * t2):.0%}", "", "", ""))

    print(f"{args.runs}-run sweep:")
    big, load_big = measured(
        "2 workers",
        lambda: {"wall": sweep_wall(args.runs, args.chunk_runs, 2)},
    )
    rows.append(
        (
            f"{args.runs}-run paper sweep, chunks of {args.chunk_runs}, local cluster of 2 "
            "workers (its start included)",
            f"{big['wall']:.0f} s ({args.runs / big['wall']:.1f} runs/s)",
            "",
            "",
            load_big,
        )
    )

    print("single machine, side by side:")
    scenario = load_scenario("paper")
    batch, load_b = measured(
        f"run_batch(runs={args.local_runs})",
        lambda: {"wall": _timed(lambda: run_batch(scenario, runs=args.local_runs, record=False))},
    )
    local, load_l = measured(
        "in-process sweep",
        lambda: {"wall": sweep_wall(args.local_runs, args.chunk_runs, None)},
    )
    rows.append(
        (f"`run_batch(paper, runs={args.local_runs})`", f"{batch['wall']:.1f} s", "", "", load_b)
    )
    rows.append(("the same runs, in-process sweep", f"{local['wall']:.1f} s", "", "", load_l))

    print(
        "\n| measurement | wall | worker CPU ms per run | cluster start | load average |"
        "\n|---|---|---|---|---|"
    )
    for row in rows:
        print("| " + " | ".join(row) + " |")


def _timed(fn: Callable[[], object]) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


if __name__ == "__main__":
    main()
