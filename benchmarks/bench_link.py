"""Emulator overhead of ``sitl.links.link.Link``: wall-clock cost per packet (send + poll).

Run: ``python benchmarks/bench_link.py [--packets N]``.  Each case pushes N packets through
one link at a fixed simulated rate, polling after every send (the worst case for a
scheduler), and reports microseconds per packet and sustained packets per wall-second.
Wall-clock timing lives here, at the edge, never inside the model.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sitl.links.link import Direction, Link
from sitl.links.profile import load_profile

CASES: tuple[tuple[str, Direction, float], ...] = (
    ("ideal", Direction.FC_TO_NET, 1e-3),
    ("ideal", Direction.NET_TO_FC, 1e-3),
    ("esp32", Direction.FC_TO_NET, 1e-3),
    ("esp32", Direction.NET_TO_FC, 1e-3),
    ("esp32-powersave", Direction.NET_TO_FC, 1e-3),
    ("degraded", Direction.FC_TO_NET, 1e-3),
)
"""(profile, direction, simulated send interval in s)."""


def run_case(name: str, direction: Direction, interval_s: float, packets: int) -> dict:
    """Time ``packets`` send+poll pairs; return the measured numbers."""
    link = Link(load_profile(name), direction, np.random.default_rng(12345))
    payload = bytes(60)  # a typical MAVLink 2 telemetry message
    send, poll = link.send, link.poll
    delivered = 0
    t = 0.0
    start = time.perf_counter()
    for _ in range(packets):
        t += interval_s
        send(t, payload)
        delivered += len(poll(t))
    delivered += len(poll(t + 10.0))
    wall = time.perf_counter() - start
    return {
        "case": f"{name} {direction.value}",
        "us_per_pkt": wall / packets * 1e6,
        "pkt_per_s": packets / wall,
        "datagrams": delivered,
        "p50_ms": link.stats.latency_p50_ms,
    }


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--packets", type=int, default=200_000)
    args = parser.parse_args()
    print(f"{'case':<28} {'us/pkt':>8} {'pkt/s':>11} {'datagrams':>10} {'p50 ms':>8}")
    for name, direction, interval in CASES:
        r = run_case(name, direction, interval, args.packets)
        print(
            f"{r['case']:<28} {r['us_per_pkt']:>8.2f} {r['pkt_per_s']:>11,.0f} "
            f"{r['datagrams']:>10} {r['p50_ms']:>8.3f}"
        )


if __name__ == "__main__":
    main()
