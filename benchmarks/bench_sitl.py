"""Benchmark of the SITL process (issue: emulated flight controllers).

Runs ``formation sitl`` as a real subprocess, flying the formation (``--start-at``) with a
sink on the GCS port that receives every telemetry datagram, and reports for each case:
the child's CPU time per wall second (its share of one core; with ``--workers`` the sum
over its worker processes), ticks (summed over workers), missed deadlines (a tick more
than 10 ms of wall time late), the worst lateness and the telemetry rate. The SITL runs
with ``--no-truth-metrics`` (what it measures of itself for a metrics report; rows marked
"+ truth metrics" have them on) and the followers in formation are counted from their
FORMATION_STATUS telemetry.

    python benchmarks/bench_sitl.py cpu            # five FCs at 1x, without and with Vicon
    python benchmarks/bench_sitl.py speed          # highest speed factor with no misses
    python benchmarks/bench_sitl.py fleet          # FCs sustained at 1x, full telemetry
                                                   # (one process, then two workers)
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from firmware_model.mavlink import dialect, encode, make_mav
from sitl.links.medium import split_frames
from sitl.runtime.loop import message_id


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process and its live descendants (the SITL's
    workers; Linux /proc), 0 once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except (OSError, IndexError):
        return 0.0
    own = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return own + sum(_cpu_s(int(child)) for child in children)


ATTITUDE_ID = dialect.MAVLINK_MSG_ID_ATTITUDE
STATUS_ID = dialect.MAVLINK_MSG_ID_FORMATION_STATUS
CYCLE_S = 0.05  # the ground station's cycle: 20 Hz of simulated time


class SimTimeWatch:
    """The SITL's simulated time as the ground station sees it: the newest ATTITUDE
    time_boot_ms of any FC (FCs boot at t = 0). Lets the benchmark's GCS pace itself on
    simulated time, as the real one does (on the mocap frames), so a SITL that runs slower
    than asked is not sent more ellipses per simulated second."""

    def __init__(self) -> None:
        self.sim_s = 0.0
        self.changed = threading.Condition()
        self.in_formation: set[int] = set()  # followers whose FORMATION_STATUS said so
        self._mav = make_mav(255, 191)

    def saw_datagram(self, data: bytes) -> None:
        for frame in split_frames(data):
            if len(frame) < 14 or frame[0] != 0xFD:
                continue
            kind = message_id(frame)
            if kind == ATTITUDE_ID:
                t = int.from_bytes(frame[10:14], "little") / 1000.0
                if t > self.sim_s:
                    with self.changed:
                        self.sim_s = t
                        self.changed.notify_all()
            elif kind == STATUS_ID and (frame[5] - 1) % 5:  # a follower's status
                msg = self._mav.decode(bytearray(frame))
                if msg.formation_state == dialect.FORMATION_STATE_IN_FORMATION:
                    self.in_formation.add(frame[5])

    def wait_past(self, t_s: float, stop: threading.Event) -> None:
        with self.changed:
            while self.sim_s < t_s and not stop.is_set():
                self.changed.wait(timeout=0.05)


def uplink(vehicles: int, clock: SimTimeWatch, stop: threading.Event) -> None:
    """The ground station's share: the lab ellipse to every FC at 20 Hz and a heartbeat at
    1 Hz, both of simulated time."""
    mav = make_mav(255, 190)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    seq = 0
    while not stop.is_set():
        seq += 1
        for sysid in range(1, vehicles + 1):
            port = 30000 + sysid - 1
            ellipse = dialect.MAVLink_formation_ellipse_message(
                0, seq, sysid, 1, 0.0, 0.0, 1.0, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
            )
            sock.sendto(encode(ellipse, mav), ("127.0.0.1", port))
            if seq % 20 == 1:
                hb = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
                sock.sendto(encode(hb, mav), ("127.0.0.1", port))
        clock.wait_past(seq * CYCLE_S, stop)
    sock.close()


def run_case(
    vehicles: int,
    speed: float,
    sim_s: float,
    vicon: bool = False,
    workers: int = 1,
    truth: bool = False,
    checkout: Path | None = None,
    sitl_cpu: int | None = None,
) -> dict:
    """One SITL run; returns CPU share, deadlines and telemetry counts. ``vicon``: the SITL
    also streams its emulated Vicon (120 Hz) to a port nobody reads; ``workers``: the
    SITL's worker processes (CPU is the sum over them); ``truth``: it also samples its
    truth metrics (100 Hz), as with a metrics report for its own sake; ``checkout``: the
    source tree the SITL runs (``PYTHONPATH``; default: the installed one); ``sitl_cpu``:
    the one CPU the SITL process may run on (the ground station then runs on the others)."""
    tmp = Path(tempfile.mkdtemp())
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sink.settimeout(0.2)
    gcs_port = sink.getsockname()[1]
    received = [0]
    stop = threading.Event()
    clock = SimTimeWatch()

    def drain() -> None:
        while not stop.is_set():
            try:
                clock.saw_datagram(sink.recv(65535))
                received[0] += 1
            except TimeoutError:
                pass

    threads = [
        threading.Thread(target=drain, daemon=True),
        threading.Thread(target=uplink, args=(vehicles, clock, stop), daemon=True),
    ]
    for thread in threads:
        thread.start()
    metrics = tmp / "m.json"
    cmd = [
        sys.executable, "-m", "formation_cli.main", "sitl", "--scenario", "lab",
        "--vehicles", str(vehicles), "--speed", str(speed), "--duration", str(sim_s),
        "--start-at", "2", "--gcs-port", str(gcs_port), "--api-base", "30000",
        "--local-base", "40000", "--flash-dir", str(tmp / "flash"),
        "--metrics-json", str(metrics), "--truth-metrics" if truth else "--no-truth-metrics",
        "--vicon-port", str(_free_udp_port()) if vicon else "0", "--workers", str(workers),
        "--unsigned",  # (this ground station does not sign)
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(checkout)) if checkout is not None else None
    pin = None if sitl_cpu is None else (lambda: os.sched_setaffinity(0, {sitl_cpu}))
    load = os.getloadavg()[0]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env, preexec_fn=pin)
    proc.stdout.readline()  # "SITL ready": imports and compilation are done
    start = time.monotonic()
    cpu_start = _cpu_s(proc.pid)
    cpu_end = cpu_start
    while proc.poll() is None:
        cpu_end = max(cpu_end, _cpu_s(proc.pid))  # the last reading before it (or a worker) exits
        time.sleep(0.1)
    wall = time.monotonic() - start
    stop.set()
    for thread in threads:
        thread.join()
    sink.close()
    report = json.loads(metrics.read_text())
    cpu = cpu_end - cpu_start
    return {
        "vehicles": f"{vehicles}{f' ({workers} workers)' if workers > 1 else ''}"
        f"{' + truth metrics' if truth else ''}",
        "speed": speed,
        "wall_s": wall,
        "cpu_share": cpu / wall,
        "ticks": report["deadlines"]["ticks"],
        "missed": report["deadlines"]["missed"],
        "max_late_ms": 1000 * report["deadlines"]["max_late_s"],
        "achieved": report["deadlines"]["achieved_speed"],
        "telemetry_per_vehicle_hz": received[0] / wall / vehicles,
        "flying": len(clock.in_formation),
        "load": load,
    }


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _row(r: dict) -> str:
    return (
        f"| {r['vehicles']} | {r['speed']:g}x | {100 * r['cpu_share']:.1f} % | {r['ticks']} | "
        f"{r['missed']} | {r['max_late_ms']:.1f} ms | {r['achieved']:.2f}x | "
        f"{r['telemetry_per_vehicle_hz']:.0f} | {r['flying']} |"
    )


HEADER = (
    "| FCs | speed | CPU (% of one core) | ticks | missed | worst late | achieved "
    "| datagrams/s per FC | followers in formation |\n"
    "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", choices=("cpu", "speed", "fleet", "pace"))
    parser.add_argument("--seconds", type=float, default=40.0, help="simulated seconds per run")
    parser.add_argument("--runs", type=int, default=5, help="pace: 40x runs per checkout")
    parser.add_argument("--fleet-seconds", type=float, default=40.0, help="pace: 100 FCs at 1x")
    parser.add_argument(
        "--checkout",
        action="append",
        type=Path,
        help="pace: a source tree to run (repeatable, alternating run by run; default: this)",
    )
    args = parser.parse_args()
    if args.case == "pace":
        pace(args)
        return
    print(f"machine: {os.cpu_count()} cores; scenario lab; formation flying from t = 2 s")
    print(HEADER)
    if args.case == "cpu":
        print(_row(run_case(5, 1.0, args.seconds)))
        print(_row({**run_case(5, 1.0, args.seconds, vicon=True), "vehicles": "5 + Vicon"}))
        print(_row(run_case(5, 1.0, args.seconds, truth=True)))
    elif args.case == "speed":
        for speed in (10, 16, 20, 20, 20, 25, 30):
            print(_row(run_case(5, speed, args.seconds)), flush=True)
        for speed in (16, 20):
            print(_row(run_case(5, speed, args.seconds, truth=True)), flush=True)
    else:
        for vehicles, workers in ((25, 1), (50, 1), (100, 1), (100, 2), (125, 2), (150, 2)):
            print(_row(run_case(vehicles, 1.0, args.seconds, workers=workers)), flush=True)


def pace(args: argparse.Namespace) -> None:
    """Issue 18's paced figures: five FCs at 40x with the SITL alone on CPU 0 (the ground
    station on the others), ``--runs`` runs of ``--seconds``; then 100 FCs at 1x in one
    process for ``--fleet-seconds``; each checkout in turn, alternating run by run."""
    checkouts = args.checkout or [Path(__file__).resolve().parents[1]]
    others = set(range(os.cpu_count() or 1)) - {0}
    if others:
        os.sched_setaffinity(0, others)  # (this process: the ground station and the sink)
    fast: dict[Path, list[dict]] = {c: [] for c in checkouts}
    fleet: dict[Path, dict] = {}
    for r in range(args.runs):
        for c in checkouts if r % 2 == 0 else checkouts[::-1]:
            fast[c].append(run_case(5, 40.0, args.seconds, checkout=c, sitl_cpu=0))
    for c in checkouts:
        fleet[c] = run_case(100, 1.0, args.fleet_seconds, checkout=c)
    lines = [
        f"`bench_sitl.py pace --seconds {args.seconds:g} --runs {args.runs} --fleet-seconds "
        f"{args.fleet_seconds:g}`; {os.cpu_count()} logical CPUs; five FCs at 40x with the SITL "
        "pinned to CPU 0 and the ground station on the other; late = ticks more than 10 ms "
        "of wall time late; load = 1-minute load average at the run's start.",
        "",
        "| checkout | FCs | speed | runs | runs with no late tick | late ticks per run "
        "| worst late | achieved | CPU (% of one core) | followers in formation | load |",
        "|---|---:|---:|---:|---:|---|---|---|---|---:|---|",
    ]
    for c in checkouts:
        runs = fast[c]

        def each(key: str, fmt: str, scale: float = 1.0, runs: list[dict] = runs) -> str:
            return ", ".join(format(scale * r[key], fmt) for r in runs)

        lines.append(
            f"| {c.name} | 5 | 40x | {len(runs)} | {sum(r['missed'] == 0 for r in runs)} | "
            f"{each('missed', '.0f')} of {runs[0]['ticks']} | {each('max_late_ms', '.1f')} ms | "
            f"{each('achieved', '.2f')} | {each('cpu_share', '.0f', 100.0)} | "
            f"{min(r['flying'] for r in runs)}/4 | {each('load', '.1f')} |"
        )
    for c in checkouts:
        r = fleet[c]
        lines.append(
            f"| {c.name} | 100 | 1x | 1 | {int(r['missed'] == 0)} | {r['missed']} of "
            f"{r['ticks']} ({100 * r['missed'] / max(1, r['ticks']):.2f} %) | "
            f"{r['max_late_ms']:.1f} ms | {r['achieved']:.2f} | {100 * r['cpu_share']:.0f} | "
            f"{r['flying']}/80 | {r['load']:.1f} |"
        )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
