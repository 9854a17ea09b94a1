"""Capacity of the SITL loop: CPU of ``Sitl.step()`` per simulated second, unpaced.

Run: ``python benchmarks/bench_sitl_loop.py scale|truth [--checkout PATH ...] [--markdown F]``.

Builds the SITL in process (``sitl.runtime.loop.Sitl``, real sockets; a sink on the GCS port
drains the telemetry) and steps it without pacing, with a ground station injecting a
HEARTBEAT (1 Hz) and FORMATION_ELLIPSE (20 Hz) per FC into the downlinks in simulated time,
as in benchmarks/formation_links.py; ``--start-at 2``, the lab scenario. Only ``step()`` is
timed (CPU time of the process): the ground station's encoding and the sink's draining are
not the SITL's work. ``--warm`` simulated seconds run untimed first (the take-off), then
``--seconds`` are timed.

- ``scale``: one vehicle count per case (``--vehicles``, esp32 links, truth metrics off);
  the figure is CPU ms per simulated second per vehicle, whose flatness over the counts is
  the loop's linearity.
- ``truth``: one SITL with its truth metrics off and one with them on (``metrics_after_s=0``,
  so every in-formation follower is sampled from its start), built in one process and
  stepped alternately in blocks of 100 ticks so that both see the same machine load.

Every run is a child process (``--child``); with ``--checkout`` (repeatable) the children
import that checkout's code (``PYTHONPATH``), alternating checkouts run by run, so a
before/after comparison is paired in time on a shared, noisy machine. The machine, its load
(1-minute load average at each run's start) and the spread over ``--repeats`` runs are
printed as a Markdown section (also written to ``--markdown``), for docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
GCS_PERIOD_S = 0.05
DRAIN_EVERY_TICKS = 50
TICK_S = 0.005
BLOCK_TICKS = 100  # the alternation of the paired variants inside one child


class Runner:
    """One in-process SITL with its ground station and GCS sink."""

    def __init__(self, vehicles: int, profile: str, truth: bool, tmp: str, overrides: list[str]):
        from firmware_model.mavlink import dialect, make_mav
        from formation_sitl.testing import reserve_ports
        from sitl.runtime.loop import PortConfig, Sitl, SitlConfig
        from sitl.scenario import load_scenario

        base = reserve_ports(2 * vehicles + 1).base  # (held until the child exits)
        ports = PortConfig(api_base=base, local_base=base + vehicles, gcs_port=base + 2 * vehicles)
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sink.bind(("127.0.0.1", ports.gcs_port))
        self.sink.setblocking(False)
        scenario = load_scenario("lab", [f'links.profile="{profile}"', *overrides])
        self.sitl = Sitl(
            SitlConfig(
                scenario=scenario,
                flash_dir=Path(tmp),
                vehicles=vehicles,
                speed=1000.0,  # (never paced here)
                ports=ports,
                start_at_s=2.0,
                truth_metrics=truth,
            )
        )
        self.vehicles = vehicles
        self.dialect = dialect
        self.mav = make_mav(255, 190)
        self.heartbeat = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
        self.seq = 0
        self.next_gcs_s = 0.0
        self.ticks = 0
        self.cpu_s = 0.0

    def advance(self, ticks: int, timed: bool) -> None:
        from firmware_model.mavlink import encode

        sitl, clock = self.sitl, time.process_time
        for _ in range(ticks):
            now = sitl.clock.now_s
            if now + 1e-9 >= self.next_gcs_s:
                self.seq += 1
                self.next_gcs_s += GCS_PERIOD_S
                for index in range(self.vehicles):
                    ellipse = self.dialect.MAVLink_formation_ellipse_message(
                        0, self.seq, index + 1, 1, 0.0, 0.0, 1.0, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
                    )
                    for msg in (ellipse, self.heartbeat) if self.seq % 20 == 1 else (ellipse,):
                        sitl.medium.to_fc(index, now, encode(msg, self.mav))
                        self.mav.seq = (self.mav.seq + 1) % 256
            start = clock()
            sitl.step()
            if timed:
                self.cpu_s += clock() - start
            self.ticks += 1
            if self.ticks % DRAIN_EVERY_TICKS == 0:
                while True:
                    try:
                        self.sink.recv(65535)
                    except BlockingIOError:
                        break

    def flying(self) -> int:
        from firmware_model.modes import Behaviour

        return sum(
            u.flight.phase is Behaviour.FORMATION and not u.flight.guidance.is_leader
            for u in self.sitl.fleet.units
        )

    def close(self) -> None:
        self.sitl.close()
        self.sink.close()


def child(spec: dict) -> dict:
    """One run (in this process): the variants of ``spec`` stepped alternately, timed."""
    sys.path.insert(0, str(HERE))
    from sitl.runtime.loop import freeze_setup_objects

    load = os.getloadavg()[0]
    tmps = [tempfile.TemporaryDirectory() for _ in spec["truth"]]
    runners = [
        Runner(spec["vehicles"], spec["profile"], truth, tmp.name, spec["overrides"])
        for truth, tmp in zip(spec["truth"], tmps, strict=True)
    ]
    freeze_setup_objects()
    for runner in runners:
        runner.advance(round(spec["warm_s"] / TICK_S), timed=False)
    left, k = round(spec["seconds"] / TICK_S), 0
    while left > 0:
        block = min(BLOCK_TICKS, left)
        for runner in runners if k % 2 == 0 else runners[::-1]:
            runner.advance(block, timed=True)
        left -= block
        k += 1
    out = {
        "load": load,
        "variants": [
            {"cpu_ms_per_sim_s": 1000 * r.cpu_s / spec["seconds"], "flying": r.flying()}
            for r in runners
        ],
    }
    for runner in runners:
        runner.close()
    for tmp in tmps:
        tmp.cleanup()
    return out


def run_child(checkout: Path, spec: dict, attempts: int = 2) -> dict:
    """One child run; a failed one (on a shared machine: a port taken between the probe and
    the bind) is reported with its error and run again."""
    env = dict(os.environ, PYTHONPATH=str(checkout))
    for attempt in range(1, attempts + 1):
        proc = subprocess.run(
            [sys.executable, __file__, "--child", json.dumps(spec)],
            env=env,
            capture_output=True,
            text=True,
        )
        if proc.returncode == 0:
            return json.loads(proc.stdout.strip().splitlines()[-1])
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no output)"]
        print(f"# run failed (attempt {attempt}): {tail[0]}", file=sys.stderr, flush=True)
    raise RuntimeError(f"the run {spec} of {checkout} failed {attempts} times")


def machine() -> str:
    model = "unknown CPU"
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            model = line.split(":", 1)[1].strip()
            break
    return (
        f"{model}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}, "
        f"{platform.system()} {platform.release()}"
    )


def spread(values: list[float], digits: int = 2) -> str:
    """Median (min-max) of the runs."""
    med = statistics.median(values)
    return f"{med:.{digits}f} ({min(values):.{digits}f}-{max(values):.{digits}f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", nargs="?", choices=("scale", "truth"), default="scale")
    parser.add_argument("--vehicles", default="5,25,50,100,150,250", help="comma-separated")
    parser.add_argument("--profile", default="esp32", help="link profile")
    parser.add_argument("--seconds", type=float, default=10.0, help="timed simulated seconds")
    parser.add_argument("--warm", type=float, default=4.0, help="untimed simulated seconds first")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case and checkout")
    parser.add_argument(
        "--checkout",
        action="append",
        type=Path,
        help="a source tree to run (repeatable; default: this one), e.g. the code before",
    )
    parser.add_argument("--markdown", type=Path, help="also write the section here")
    parser.add_argument(
        "--from-log",
        type=Path,
        help="make the section from the per-run lines (stderr) of an earlier, maybe cut, run",
    )
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    checkouts = args.checkout or [HERE.parent]
    names = [str(c) for c in checkouts]
    counts = [int(v) for v in args.vehicles.split(",")]
    truth = [False] if args.case == "scale" else [False, True]
    overrides = [] if args.case == "scale" else ["metrics_after_s=0"]
    lines = [
        f"Machine: {machine()}; `bench_sitl_loop.py {' '.join(sys.argv[1:])}`; lab, "
        f"{args.profile} links, {args.warm:g} s untimed then {args.seconds:g} s timed, "
        f"up to {args.repeats} runs per row, alternating checkouts run by run; figures are "
        "median (min-max) over the runs; load = 1-minute load average at each run's start.",
        "",
    ]
    rows: dict[tuple[int, str], list[dict]] = {}
    if args.from_log:
        for line in args.from_log.read_text().splitlines():
            if line.startswith("# ") and " FCs, " in line:
                head, result = line[2:].split(": ", 1)
                n_text, name = head.split(" FCs, ")
                rows.setdefault((int(n_text), name), []).append(json.loads(result))
        counts = [n for n in counts if all((n, name) in rows for name in names)]
    for n in counts if not args.from_log else []:
        spec = {
            "vehicles": n,
            "profile": args.profile,
            "truth": truth,
            "seconds": args.seconds,
            "warm_s": args.warm,
            "overrides": overrides,
        }
        for r in range(args.repeats):
            order = list(zip(checkouts, names, strict=True))
            for checkout, name in order if r % 2 == 0 else order[::-1]:
                result = run_child(checkout, spec)
                rows.setdefault((n, name), []).append(result)
                print(f"# {n} FCs, {name}: {json.dumps(result)}", file=sys.stderr, flush=True)
    if args.case == "scale":
        lines += [
            "| checkout | FCs | CPU ms per simulated s | per FC | one core carries "
            "| followers in formation | load |",
            "|---|---:|---:|---:|---:|---:|---|",
        ]
        for n in counts:
            for name in names:
                runs = rows[(n, name)]
                cost = [run["variants"][0]["cpu_ms_per_sim_s"] for run in runs]
                lines.append(
                    f"| {Path(name).name} | {n} | {spread(cost, 1)} | "
                    f"{spread([c / n for c in cost])} | {1000 / statistics.median(cost):.1f}x | "
                    f"{min(run['variants'][0]['flying'] for run in runs)}/{n - n // 5} | "
                    f"{spread([run['load'] for run in runs])} |"
                )
    else:
        lines += [
            "| checkout | FCs | truth off, ms per sim s | truth on | slower by (paired) "
            "| followers in formation | load |",
            "|---|---:|---:|---:|---:|---:|---|",
        ]
        for n in counts:
            for name in names:
                runs = rows[(n, name)]
                off = [run["variants"][0]["cpu_ms_per_sim_s"] for run in runs]
                on = [run["variants"][1]["cpu_ms_per_sim_s"] for run in runs]
                slower = [100 * (b / a - 1) for a, b in zip(off, on, strict=True)]
                lines.append(
                    f"| {Path(name).name} | {n} | {spread(off, 1)} | {spread(on, 1)} | "
                    f"{spread(slower, 1)} % | "
                    f"{min(run['variants'][1]['flying'] for run in runs)}/{n - n // 5} | "
                    f"{spread([run['load'] for run in runs])} |"
                )
    text = "\n".join(lines)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + "\n")


if __name__ == "__main__":
    main()
