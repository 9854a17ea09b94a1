"""Start-up and teardown of the test fixture (formation_sitl.testing.sitl_fleet).

For each way to run the SITL (subprocess, in-process) it starts a warm five-vehicle fleet
``--runs`` times (after one priming run that loads numba's cache) and times, per run:

* ``ready``: entering ``with sitl_fleet(...)`` until the SITL's sockets are bound and its
  loop runs (the block starts);
* ``heartbeats``: entering it until every vehicle has answered a HEARTBEAT on its API
  port (``fleet.wait_heartbeats()``): what a test waits for before its first assertion;
* ``teardown``: leaving the block until every process is gone and every port is free.

``--where`` also splits a subprocess's start-up into its stages (in a fresh interpreter
each time): the interpreter, importing the SITL's modules, loading the scenario, and
building the SITL (compiled kernels from the cache, the fleet, the sockets).

    python benchmarks/bench_fixture_startup.py [--runs 7] [--where]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time

from formation_sitl.testing import sitl_fleet

STAGES = r"""
import json, sys, time, tempfile
t0 = time.perf_counter()
from formation_cli.main import build_parser
from formation_cli.sitl_cmd import sitl_config
from sitl.runtime.loop import Sitl
t1 = time.perf_counter()
from formation_sitl.testing import reserve_ports
block = reserve_ports(13)
with tempfile.TemporaryDirectory() as flash:
    args = build_parser().parse_args(["sitl", "--api-base", str(block.base), "--local-base",
        str(block.base + 5), "--gcs-port", str(block.base + 10), "--vicon-port", "0",
        "--flash-dir", flash])
    config = sitl_config(args)
    t2 = time.perf_counter()
    sitl = Sitl(config)
    t3 = time.perf_counter()
    sitl.close()
print(json.dumps({"imports": t1 - t0, "scenario": t2 - t1, "sitl": t3 - t2}))
"""


def one_run(in_process: bool) -> dict[str, float]:
    t0 = time.monotonic()
    with sitl_fleet(in_process=in_process) as fleet:
        ready = time.monotonic() - t0
        fleet.wait_heartbeats()
        heartbeats = time.monotonic() - t0
    return {"ready": ready, "heartbeats": heartbeats, "teardown": fleet.timings.stop_s}


def summary(values: list[float]) -> str:
    return f"median {statistics.median(values):.3f}  min {min(values):.3f}  max {max(values):.3f}"


def where(runs: int) -> None:
    """The stages of a subprocess's start-up, each in a fresh interpreter."""
    rows: list[dict[str, float]] = []
    for _ in range(runs):
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", STAGES], check=True, capture_output=True, text=True
        ).stdout
        total = time.perf_counter() - t0
        stage = json.loads(out.strip().splitlines()[-1])
        stage["interpreter+exit"] = total - sum(stage.values())
        rows.append(stage)
    print(f"\nsubprocess start-up by stage ({runs} fresh interpreters), seconds:")
    for key in ("interpreter+exit", "imports", "scenario", "sitl"):
        print(f"  {key:18s} {summary([r[key] for r in rows])}")
    with tempfile.TemporaryDirectory():
        imports = subprocess.run(
            [sys.executable, "-X", "importtime", "-c", "import sitl.runtime.loop"],
            check=True,
            capture_output=True,
            text=True,
        ).stderr
    heaviest = []
    for line in imports.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[0].startswith("import time:") and parts[1].strip().isdigit():
            heaviest.append((int(parts[0].split(":")[1]), parts[2].rstrip()))
    print("  heaviest imports by own time (ms):")
    for own_us, name in sorted(heaviest, reverse=True)[:6]:
        print(f"    {own_us / 1000:7.1f}  {name.strip()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--where", action="store_true", help="split the subprocess start-up")
    args = parser.parse_args()
    for in_process in (False, True):
        one_run(in_process)  # priming: numba's cache loaded (compiled on a first run ever)
        rows = [one_run(in_process) for _ in range(args.runs)]
        name = "in-process" if in_process else "subprocess"
        print(f"\n{name}: warm five-vehicle fleet, {args.runs} runs, seconds")
        for key in ("ready", "heartbeats", "teardown"):
            print(f"  {key:11s} {summary([r[key] for r in rows])}")
    if args.where:
        where(args.runs)


if __name__ == "__main__":
    main()
