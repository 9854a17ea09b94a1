"""Benchmark of the operator services (issue 6) against a real SITL subprocess.

Each case starts ``formation sitl --scenario lab`` at 1x (free UDP ports, Vicon off, a
temporary flash folder: tests/sitl_harness.py), drives it from this process with the
operator API (``gcs.operator.Operator``, default timings) and stops it; one SITL at a time.

* ``mission``: a 100-item mission uploaded to all five vehicles at once on ``--links
  ideal``, then downloaded from all five and compared item for item; N repeats, each a
  different mission. Time = wall time from the first MISSION_COUNT to the fifth vehicle's
  final MISSION_ACK.
* ``mission-lossy``: the same on ``degraded`` raised to ~30 % bursty loss per link and
  direction (tests/operator_helpers.DEGRADED_30, as tests/test_operator_lossy.py).
* ``params``: full parameter download (PARAM_REQUEST_LIST, then PARAM_REQUEST_READ of what
  is missing) of one vehicle at a time on ``--links esp32``, all five, N repeats; then all
  five at once, N repeats.
* ``params-lossy``: the same at ~30 % loss.

The loss column is what the vehicles' bridges report (FORMATION_LINK_STATS, cumulative over
the run, mean of the five): uplink (FC -> network) / unicast downlink (network -> FC).

    python benchmarks/bench_operator.py mission [--repeats 5] [--items 100]
    python benchmarks/bench_operator.py mission-lossy [--timeout 300]
    python benchmarks/bench_operator.py params
    python benchmarks/bench_operator.py params-lossy
    python benchmarks/bench_operator.py all [--json results.json]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from operator_helpers import DEGRADED_30  # noqa: E402
from sitl_harness import running_sitl  # noqa: E402

from firmware_model.mavlink import dialect  # noqa: E402
from firmware_model.mission import (  # noqa: E402
    MissionItem,
    land_item,
    orbit_item,
    slot_item,
    takeoff_item,
)
from gcs.operator import Operator, OperatorError  # noqa: E402
from gcs.operator.connection import Subscription  # noqa: E402
from gcs.operator.mission_client import same_mission  # noqa: E402

ALL = [1, 2, 3, 4, 5]
LINKS = {
    "mission": ("--links", "ideal"),
    "mission-lossy": DEGRADED_30,
    "params": ("--links", "esp32"),
    "params-lossy": DEGRADED_30,
}
LINK_LABEL = {
    "mission": "ideal",
    "mission-lossy": "degraded, 30 %",
    "params": "esp32",
    "params-lossy": "degraded, 30 %",
}


def mission_items(n: int, variant: int) -> list[MissionItem]:
    """A valid n-item mission (take-off, slot, n - 3 orbits, land); ``variant`` shifts the
    orbit centres so that every repeat stores a mission different from the last."""
    items = [takeoff_item(0, 1.5), slot_item(1, 0.0, -0.5, -1, 1)]
    for k in range(n - 3):
        cx_m, cy_m = 0.01 * k + 0.1 * variant, -0.02 * k
        items.append(orbit_item(len(items), cx_m, cy_m, 3.0, 2.0, 0.001 * k, 0.5, 1.5))
    items.append(land_item(len(items)))
    return items


def stats_s(values: list[float]) -> dict[str, float]:
    """Median and max of a list of durations (NaN when empty)."""
    if not values:
        return {"n": 0, "median_s": math.nan, "max_s": math.nan}
    return {"n": len(values), "median_s": statistics.median(values), "max_s": max(values)}


class LinkLoss:
    """The newest FORMATION_LINK_STATS of every vehicle's bridge (uplink, unicast downlink)."""

    def __init__(self, op: Operator) -> None:
        self.subs: dict[int, Subscription] = {
            k: op.conn.subscribe(k, ("FORMATION_LINK_STATS",)) for k in ALL
        }

    async def read(self) -> tuple[float, float]:
        """Mean uplink and downlink loss rate over the vehicles (NaN: no report)."""
        up: list[float] = []
        down: list[float] = []
        for sub in self.subs.values():
            newest: dict[str, float] = {}
            while (msg := await sub.get(0.0)) is not None:
                if msg.direction == dialect.FORMATION_LINK_DIRECTION_FROM_VEHICLE:
                    newest["up"] = float(msg.loss_rate)
                elif msg.src_system == 255:  # from the GCS side, not the group link
                    newest["down"] = float(msg.loss_rate)
            sub.close()
            if "up" in newest:
                up.append(newest["up"])
            if "down" in newest:
                down.append(newest["down"])
        return (
            statistics.fmean(up) if up else math.nan,
            statistics.fmean(down) if down else math.nan,
        )


async def connected_operator(api_base: int) -> Operator:
    """An operator connection once every vehicle has sent a HEARTBEAT."""
    op = await Operator.connect(api_base=api_base)
    silent = await op.wait_heartbeats("all", 10.0)
    if silent:
        await op.close()
        raise RuntimeError(f"vehicles {silent} sent no HEARTBEAT")
    return op


async def mission_case(api_base: int, repeats: int, n_items: int, timeout_s: float) -> dict:
    """Upload + verifying download to all five vehicles, ``repeats`` times."""
    op = await connected_operator(api_base)
    try:
        loss = LinkLoss(op)
        upload_s: list[float] = []
        verify_s: list[float] = []
        per_vehicle_s: list[float] = []
        runs = []
        for r in range(repeats):
            items = mission_items(n_items, r + 1)
            done_at: dict[int, float] = {}
            t0 = time.perf_counter()

            def progress(k: int, done: int, total: int, t0: float = t0, at: dict = done_at) -> None:
                if done == total:
                    at.setdefault(k, time.perf_counter() - t0)

            try:
                upload = op.upload_mission(items, "all", progress)
                results = await asyncio.wait_for(upload, timeout_s)
                uploaded = all(x.ok and x.items == n_items for x in results.values())
                detail = "; ".join(f"{k}: {x.detail}" for k, x in results.items())
            except asyncio.TimeoutError:
                uploaded, detail = False, f"not finished after {timeout_s:g} s"
            t_upload = time.perf_counter() - t0
            t1 = time.perf_counter()
            try:
                stored = await asyncio.wait_for(
                    asyncio.gather(*(op.download_mission(k) for k in ALL)), timeout_s
                )
                verified = all(same_mission(s, items) for s in stored)
            except (OperatorError, asyncio.TimeoutError) as exc:
                verified, detail = False, f"{detail} verify: {exc}".strip()
            t_verify = time.perf_counter() - t1
            ok = uploaded and verified
            if ok:
                upload_s.append(t_upload)
                verify_s.append(t_verify)
                per_vehicle_s.extend(done_at.values())
            runs.append({"ok": ok, "upload_s": t_upload, "verify_s": t_verify, "detail": detail})
            print(
                f"  run {r + 1}: upload {t_upload:.3f} s, verify {t_verify:.3f} s, "
                f"{'complete + verified' if ok else 'FAILED'} ({detail})",
                file=sys.stderr,
                flush=True,
            )
        await asyncio.sleep(1.1)  # one more link report
        up, down = await loss.read()
    finally:
        await op.close()
    return {
        "items": n_items,
        "runs": runs,
        "ok_runs": len(upload_s),
        "upload": stats_s(upload_s),
        "verify": stats_s(verify_s),
        "per_vehicle": stats_s(per_vehicle_s),
        "loss_up": up,
        "loss_down": down,
    }


async def params_case(api_base: int, repeats: int, timeout_s: float) -> dict:
    """Full parameter downloads: one vehicle at a time, then all five at once."""
    op = await connected_operator(api_base)
    try:
        loss = LinkLoss(op)
        one_s: list[float] = []
        five_s: list[float] = []
        failures: list[str] = []
        counts: set[int] = set()

        async def fetch(k: int, how: str) -> float | None:
            t0 = time.perf_counter()
            try:
                values = await asyncio.wait_for(op.fetch_params(k), timeout_s)
            except (OperatorError, asyncio.TimeoutError) as exc:
                failures.append(f"{how}: {exc or f'vehicle {k}: no result in {timeout_s:g} s'}")
                return None
            elapsed = time.perf_counter() - t0
            if len(values) != op.params.known(k).count:
                failures.append(f"{how}: vehicle {k}: {len(values)} of {op.params.known(k).count}")
                return None
            counts.add(len(values))
            return elapsed

        for r in range(repeats):
            singles = [await fetch(k, "one at a time") for k in ALL]
            one_s.extend(t for t in singles if t is not None)
            t0 = time.perf_counter()
            together = await asyncio.gather(*(fetch(k, "five at once") for k in ALL))
            if all(t is not None for t in together):
                five_s.append(time.perf_counter() - t0)
            shown = sorted(round(t, 3) for t in singles if t is not None)
            print(
                f"  run {r + 1}: one at a time {shown} s, five at once "
                f"{time.perf_counter() - t0:.3f} s, failures so far {len(failures)}",
                file=sys.stderr,
                flush=True,
            )
        await asyncio.sleep(1.1)
        up, down = await loss.read()
    finally:
        await op.close()
    return {
        "fetches": repeats * len(ALL),
        "complete": len(one_s),
        "five_complete": len(five_s),
        "params": sorted(counts),
        "one": stats_s(one_s),
        "five": stats_s(five_s),
        "failures": failures,
        "loss_up": up,
        "loss_down": down,
    }


def run_case(case: str, repeats: int, n_items: int, timeout_s: float) -> dict:
    """One SITL subprocess for the case; the result dict (with the case and link)."""
    with tempfile.TemporaryDirectory(prefix="bench-operator-") as tmp:
        args = ("--scenario", "lab", "--speed", "1", *LINKS[case])
        with running_sitl(Path(tmp), *args) as sitl:
            if case.startswith("mission"):
                coro = mission_case(sitl.api_base, repeats, n_items, timeout_s)
            else:
                coro = params_case(sitl.api_base, repeats, timeout_s)
            result = asyncio.run(coro)
    load = os.getloadavg()[0]
    return {
        "case": case,
        "links": LINK_LABEL[case],
        "repeats": repeats,
        "load_1min": load,
        **result,
    }


def _pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f} %"


def _s(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.3f} s"


def rows(r: dict) -> list[str]:
    """The markdown table rows of one case."""
    loss = f"{_pct(r['loss_up'])} / {_pct(r['loss_down'])}"
    if r["case"].startswith("mission"):
        u, v, one = r["upload"], r["verify"], r["per_vehicle"]
        return [
            f"| {r['items']}-item mission upload, all five at once | {r['links']} | {loss} | "
            f"{r['ok_runs']}/{r['repeats']} | {_s(u['median_s'])} | {_s(u['max_s'])} |",
            f"| the same, each vehicle's own finish | {r['links']} | {loss} | "
            f"{one['n']}/{len(ALL) * r['repeats']} | {_s(one['median_s'])} | {_s(one['max_s'])} |",
            f"| its verifying download, all five at once | {r['links']} | {loss} | "
            f"{r['ok_runs']}/{r['repeats']} | {_s(v['median_s'])} | {_s(v['max_s'])} |",
        ]
    one, five = r["one"], r["five"]
    count = "/".join(str(c) for c in r["params"]) or "?"
    return [
        f"| full parameter download ({count} params), one vehicle | {r['links']} | {loss} | "
        f"{r['complete']}/{r['fetches']} | {_s(one['median_s'])} | {_s(one['max_s'])} |",
        f"| full parameter download, all five at once | {r['links']} | {loss} | "
        f"{r['five_complete']}/{r['repeats']} | {_s(five['median_s'])} | {_s(five['max_s'])} |",
    ]


HEADER = (
    "| measurement | links | loss up / down | complete + verified | median | max |\n"
    "|---|---|---:|---:|---:|---:|"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", choices=(*LINKS, "all"))
    parser.add_argument("--repeats", type=int, default=5, help="repetitions per case (5)")
    parser.add_argument("--items", type=int, default=100, help="mission size (100)")
    parser.add_argument("--timeout", type=float, default=300.0, help="limit per transfer, s (300)")
    parser.add_argument("--json", type=Path, help="write every result here")
    args = parser.parse_args()
    cases = list(LINKS) if args.case == "all" else [args.case]
    print(f"machine: {os.cpu_count()} cores; scenario lab at 1x; operator default timings")
    results = []
    for case in cases:
        print(f"{case}: starting the SITL", file=sys.stderr, flush=True)
        results.append(run_case(case, args.repeats, args.items, args.timeout))
    print(HEADER)
    for r in results:
        print("\n".join(rows(r)))
    loads = ", ".join(f"{r['case']} {r['load_1min']:.2f}" for r in results)
    print(f"load average (1 min) at the end of each case: {loads}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
