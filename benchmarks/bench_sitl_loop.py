"""Capacity of the SITL loop: CPU per simulated second, stepped as fast as it goes.

Run: ``python benchmarks/bench_sitl_loop.py [--seconds 60] [--repeats 3]``.

Builds the SITL in process (``sitl.runtime.loop.Sitl``, real sockets; a sink on the GCS port
drains the telemetry) and steps it without pacing, with a ground station injecting a
HEARTBEAT (1 Hz) and FORMATION_ELLIPSE (20 Hz) per FC into the downlinks in simulated
time, as in benchmarks/formation_links.py; ``--start-at 2``. The CPU seconds per simulated
second bound the speed factor one core can carry (``1 / cost``) with no pacing overhead
and no ground station on the machine: an upper bound for ``bench_sitl.py speed``, and
steadier on a noisy machine than a paced run. The best of ``--repeats`` runs is kept.
"""

from __future__ import annotations

import argparse
import socket
import tempfile
import time
from pathlib import Path

from formation_links import free_port_base

from firmware_model.mavlink import dialect, encode, make_mav
from firmware_model.modes import Behaviour
from sitl.runtime.loop import PortConfig, Sitl, SitlConfig, freeze_setup_objects
from sitl.scenario import load_scenario

GCS_PERIOD_S = 0.05
DRAIN_EVERY_TICKS = 50
CASES = (  # (FCs, links, truth metrics)
    (5, "ideal", True),
    (5, "esp32", True),
    (5, "esp32", False),
    (25, "esp32", True),
    (100, "esp32", True),
    (100, "esp32", False),
)


def _drain(sock: socket.socket) -> None:
    while True:
        try:
            sock.recv(65535)
        except BlockingIOError:
            return


def run(vehicles: int, profile: str, sim_s: float, truth: bool = True) -> dict:
    """One unpaced run; CPU per simulated second and the followers that flew (in formation
    at the end; ``truth``: the SITL also samples its truth metrics, 100 Hz)."""
    base = free_port_base(2 * vehicles + 1)
    ports = PortConfig(api_base=base, local_base=base + vehicles, gcs_port=base + 2 * vehicles)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    sink.bind(("127.0.0.1", ports.gcs_port))
    sink.setblocking(False)
    with tempfile.TemporaryDirectory() as tmp:
        config = SitlConfig(
            scenario=load_scenario("lab", [f'links.profile="{profile}"']),
            flash_dir=Path(tmp),
            vehicles=vehicles,
            speed=1000.0,  # (never paced here)
            ports=ports,
            start_at_s=2.0,
            truth_metrics=truth,
        )
        sitl = Sitl(config)
        mav = make_mav(255, 190)
        heartbeat = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
        seq, next_gcs_s = 0, 0.0
        ticks = round(sim_s / 0.005)
        try:
            freeze_setup_objects()  # as `formation sitl` does before its clock starts
            cpu_start = time.process_time()
            for k in range(ticks):
                now = sitl.clock.now_s
                if now + 1e-9 >= next_gcs_s:
                    seq += 1
                    next_gcs_s += GCS_PERIOD_S
                    for index in range(vehicles):
                        ellipse = dialect.MAVLink_formation_ellipse_message(
                            0, seq, index + 1, 1, 0.0, 0.0, 1.0, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
                        )
                        for msg in (ellipse, heartbeat) if seq % 20 == 1 else (ellipse,):
                            sitl.medium.to_fc(index, now, encode(msg, mav))
                            mav.seq = (mav.seq + 1) % 256
                sitl.step()
                if k % DRAIN_EVERY_TICKS == 0:
                    _drain(sink)
            cpu_s = time.process_time() - cpu_start
            flying = sum(
                u.flight.phase is Behaviour.FORMATION and not u.flight.guidance.is_leader
                for u in sitl.fleet.units
            )
        finally:
            sitl.close()
            sink.close()
    return {"cpu_ms_per_sim_s": 1000 * cpu_s / sim_s, "flying": flying}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case (best kept)")
    args = parser.parse_args()
    print(
        "| FCs | links | truth metrics | CPU per simulated s | one core carries "
        "| followers in formation |"
    )
    print("|---:|---|---|---:|---:|---:|")
    for vehicles, profile, truth in CASES:
        runs = [run(vehicles, profile, args.seconds, truth) for _ in range(args.repeats)]
        best = min(runs, key=lambda r: r["cpu_ms_per_sim_s"])
        cost = best["cpu_ms_per_sim_s"]
        print(
            f"| {vehicles} | {profile} | {'on' if truth else 'off'} | {cost:.1f} ms "
            f"| {1000 / cost:.1f}x | {best['flying']} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
