"""Benchmark of the headless batch simulation (issue: control core).

Measures, in one process and side by side:
  * one paper run (120 s simulated) on one core, compiled kernel, best of 5;
  * the same code with numba's JIT disabled (the plain per-step Python loop), on a shorter
    run, as the reference the compiled kernel is compared with;
  * a 1000-run Monte-Carlo sweep of the paper scenario on all cores: wall and CPU time,
    with the load average around it (the wall time is the goal's figure on a quiet
    machine only).
Prints a Markdown table for docs/benchmarks.md.

    python benchmarks/bench_sim.py [--runs 1000] [--python-seconds 4]
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

import numba

from sitl.batch.run import run_batch
from sitl.scenario import load_scenario

PYTHON_REFERENCE = """
import sys, time
from sitl.batch.run import run_batch
from sitl.scenario import load_scenario
s = load_scenario("paper", ["duration_s=%s"])
t = time.perf_counter(); run_batch(s, record=False); w = time.perf_counter() - t
print(s.duration_s / w)
"""


def single_run_speed(repeats: int = 5) -> tuple[float, float]:
    scenario = load_scenario("paper")
    numba.set_num_threads(1)
    run_batch(scenario, record=False)  # compile or load the cache
    best = min(_timed(lambda: run_batch(scenario, record=False)) for _ in range(repeats))
    recorded = min(_timed(lambda: run_batch(scenario, record=True)) for _ in range(repeats))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    return scenario.duration_s / best, scenario.duration_s / recorded


def python_loop_speed(seconds: float) -> float:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run(
        [sys.executable, "-c", PYTHON_REFERENCE % seconds],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return float(out.stdout.strip().splitlines()[-1])


def monte_carlo_wall(runs: int) -> tuple[float, float, float, float]:
    """Wall and CPU seconds (this process, all threads) of ``runs`` seeded runs, and the
    1-minute load average before and after: on a shared machine the wall time is only the
    goal's figure when the load stayed near zero, the CPU time is the kernel's cost."""
    scenario = load_scenario("paper")
    run_batch(scenario, runs=2, record=False)
    load_before = os.getloadavg()[0]
    cpu = time.process_time()
    wall = _timed(lambda: run_batch(scenario, runs=runs, seed=1, record=False))
    return wall, time.process_time() - cpu, load_before, os.getloadavg()[0]


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--python-seconds", type=float, default=4.0)
    args = parser.parse_args()
    compiled, compiled_recorded = single_run_speed()
    reference = python_loop_speed(args.python_seconds)
    mc_wall, mc_cpu, load_before, load_after = monte_carlo_wall(args.runs)
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"numba {numba.__version__}, threads {numba.config.NUMBA_NUM_THREADS}"
    )
    print("| measurement | result |")
    print("|---|---|")
    print(f"| one paper run, 1 core, compiled, no histories | {compiled:.0f}x real time |")
    print(f"| one paper run, 1 core, compiled, 20 Hz histories | {compiled_recorded:.0f}x |")
    print(f"| same code, plain Python (NUMBA_DISABLE_JIT=1) | {reference:.2f}x real time |")
    print(f"| ratio compiled / plain Python | {compiled / reference:.0f} |")
    print(
        f"| {args.runs}-run Monte Carlo, paper, all cores | {mc_wall:.1f} s wall, "
        f"{mc_cpu:.1f} s CPU (load average {load_before:.2f} before, {load_after:.2f} after) |"
    )


if __name__ == "__main__":
    main()
