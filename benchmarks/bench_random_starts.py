"""Formation from random starts: the paper scenario from 500 random initial poses.

Run: ``python benchmarks/bench_random_starts.py [--runs 250] [--law project|paper|both]``.

Each of ``--runs`` randomised runs per direction of travel (clockwise and counter-clockwise,
so 2 x 250 = 500 starts by default) moves every follower's start by up to +-10 m in x and y
from the paper's initial conditions and gives it any heading (+-pi), with the wind's phase
random (``[monte_carlo]``). 200 s runs; the metrics are the worst follower's, from 30 s
after the start to the end, and the time the formation takes to form (the last follower's
e_h within 0.5 m for good). The goals (issue 17): arc error e_h <= 0.5 m in >= 95 % of the
runs, path error <= 0.2 m in all. Prints a Markdown table (docs/control.md).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np

from firmware_model.params import PAPER_LAW
from sitl.batch import kernel as k
from sitl.batch.run import run_batch
from sitl.scenario import load_scenario

SPREAD = (
    "monte_carlo.position_spread_m=10",
    f"monte_carlo.heading_spread_rad={math.pi}",
    "duration_s=200",
    "thresholds.arc_error_m=0.5",
)
ARC_GOAL_M = 0.5
PATH_GOAL_M = 0.2
LAWS = {
    "project": (),
    "paper": tuple(f"{name}={value:g}" for name, value in PAPER_LAW.items()),
}


@dataclass
class SweepResult:
    """The worst follower's metrics of every randomised run, both directions."""

    law: str
    arc_m: np.ndarray
    path_m: np.ndarray
    formed_s: np.ndarray  # inf: not formed by the end
    wall_s: float

    @property
    def runs(self) -> int:
        return len(self.arc_m)

    def row(self) -> str:
        arc_ok = np.mean(self.arc_m <= ARC_GOAL_M)
        path_ok = np.mean(self.path_m <= PATH_GOAL_M)
        return (
            f"| {self.law} | {self.runs} | {arc_ok:.1%} | {np.median(self.arc_m):.3f} m | "
            f"{np.percentile(self.arc_m, 95):.3f} m | {self.arc_m.max():.3g} m | "
            f"{path_ok:.1%} | {self.path_m.max():.3f} m | "
            f"{np.median(self.formed_s):.1f} s | {np.percentile(self.formed_s, 95):.1f} s |"
        )


def sweep(law: str, runs: int, seed: int, extra: tuple[str, ...] = ()) -> SweepResult:
    """``runs`` random starts per direction with ``law``'s parameters."""
    arcs, paths, formed = [], [], []
    start = time.perf_counter()
    for direction in (-1, 1):
        overrides = [f"path.direction={direction}", *SPREAD, *LAWS[law], *extra]
        scenario = load_scenario("paper", overrides)
        result = run_batch(scenario, runs=runs, seed=seed, record=False)
        acc = result.accumulators[1:]  # the randomised runs (run 0 is the nominal one)
        arcs.append(acc[:, :, k.A_MAX_EH].max(axis=1))
        paths.append(acc[:, :, k.A_MAX_PATH].max(axis=1))
        settle = np.where(acc[:, :, k.A_LAST_ARC_OUT] < 0, 0.0, acc[:, :, k.A_LAST_ARC_OUT])
        settle = settle + scenario.control_dt_s
        settle[acc[:, :, k.A_FINAL_ARC] > scenario.thresholds.arc_error_m] = np.inf
        formed.append(settle.max(axis=1))
    wall = time.perf_counter() - start
    return SweepResult(
        law, np.concatenate(arcs), np.concatenate(paths), np.concatenate(formed), wall
    )


def table(results: list[SweepResult]) -> str:
    """The Markdown table of the sweeps."""
    lines = [
        "| law | runs | arc <= 0.5 m | arc median | arc p95 | arc max | path <= 0.2 m | "
        "path max | formed in, median | p95 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    return "\n".join(lines + [r.row() for r in results])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=250, help="random starts per direction")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--law", choices=("project", "paper", "both"), default="both")
    parser.add_argument("--set", dest="extra", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    laws = ("project", "paper") if args.law == "both" else (args.law,)
    results = [sweep(law, args.runs, args.seed, tuple(args.extra)) for law in laws]
    print(table(results))
    for r in results:
        print(f"{r.law}: {r.runs} runs in {r.wall_s:.0f} s wall")


if __name__ == "__main__":
    main()
