"""Joining from anywhere on the ellipse: fixed places against slot assignment on join.

Run: ``python benchmarks/bench_slot_assignment.py [--configs 40] [--seed 2] [--ring]``.

Each configuration puts the paper scenario's four followers at random points all around
the ellipse (eccentric anomaly uniform, up to +-10 m off the path, heading along the
direction of travel +- 0.5 rad), the leader at its usual start, and flies it twice: with
the fixed places and with ``assign_slots`` (the places of least total arc travel,
``firmware_model.assignment``). The places are the paper's 2 x 2 formation (slots 20 m and
40 m behind the leader) or, with ``--ring``, a ring: the five vehicles evenly spaced
around the ellipse on one lane (slots -P/5, -2P/5, ...). The formation time is when the
last follower's arc error e_h enters 0.5 m for good (``arc_settle_time_s``). Prints a
Markdown table (docs/control.md, "Slot assignment on join").
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from firmware_model.assignment import assign_places
from firmware_model.geometry import make_path, point_at_anomaly
from sitl.batch.metrics import follower_metrics
from sitl.batch.run import run_batch
from sitl.scenario import load_scenario

ARC_TOLERANCE = "thresholds.arc_error_m=0.5"
RUN = "duration_s=150"


def join_poses(rng: np.random.Generator, path: np.ndarray, n: int) -> list[tuple[float, ...]]:
    """``n`` random poses around the whole ellipse, heading along the travel direction."""
    poses = []
    for _ in range(n):
        ecc = rng.uniform(0.0, 2.0 * math.pi)
        scale = 1.0 + rng.uniform(-10.0, 10.0) / path[7]
        x, y = point_at_anomaly(path, ecc, scale)
        tangent = math.atan2(path[3] * math.cos(ecc), -path[2] * math.sin(ecc))  # CCW
        heading = tangent + (math.pi if path[10] < 0 else 0.0) + rng.uniform(-0.5, 0.5)
        poses.append((x, y, heading))
    return poses


def formation_time(overrides: list[str]) -> tuple[float, float]:
    """(time until every follower's e_h stays within 0.5 m, its max after 30 s)."""
    rows = follower_metrics(run_batch(load_scenario("paper", overrides), record=False))
    settle = [m["arc_settle_time_s"] for m in rows]
    worst = math.inf if None in settle else max(settle)
    return worst, max(m["max_arc_error_after_30s_m"] for m in rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--ring", action="store_true", help="places evenly around the ellipse")
    args = parser.parse_args()
    scenario = load_scenario("paper")
    ring = []
    if args.ring:
        e = scenario.path.ellipse
        perimeter = make_path(0.0, 0.0, e.semi_major_m, e.semi_minor_m, 0.0)[9]
        n = len(scenario.followers)
        for k in range(1, n + 1):
            ring += [f"followers.{k}.lane_m=0", f"followers.{k}.slot_m={-k * perimeter / (n + 1)}"]
        scenario = load_scenario("paper", ring)
    path = scenario.path.to_path()
    places = [(f.lane_m, f.slot_m) for f in scenario.followers]
    leader = (scenario.leader.x_m, scenario.leader.y_m)
    rng = np.random.default_rng(args.seed)
    fixed, assigned, changed = [], [], 0
    start = time.perf_counter()
    for _ in range(args.configs):
        poses = join_poses(rng, path, len(places))
        overrides = [RUN, ARC_TOLERANCE, *ring]
        for k, (x, y, heading) in enumerate(poses, start=1):
            overrides += [f"followers.{k}.x_m={x}", f"followers.{k}.y_m={y}"]
            overrides.append(f"followers.{k}.heading_rad={heading}")
        order = assign_places(path, leader, [pose[:2] for pose in poses], places)
        changed += order != list(range(len(places)))
        fixed.append(formation_time(overrides))
        assigned.append(formation_time([*overrides, "assign_slots=true"]))
    wall = time.perf_counter() - start
    print("| places | configurations | formed (e_h <= 0.5 m) | median time | p90 time | max time |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, results in (("fixed", fixed), ("assigned on join", assigned)):
        times = np.array([t for t, _ in results])
        formed = np.isfinite(times)
        print(
            f"| {name} | {len(times)} | {formed.sum()} | {np.median(times):.1f} s | "
            f"{np.percentile(times, 90):.1f} s | {times.max():.1f} s |"
        )
    print(f"assignment changed the places in {changed} of {args.configs}; {wall:.0f} s wall")


if __name__ == "__main__":
    main()
