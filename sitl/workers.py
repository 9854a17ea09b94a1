"""A large fleet over several worker processes: one SITL loop per share of the groups.

One Python loop carries about 100 FCs at 1x on this project's machines, with no margin
(docs/benchmarks.md); the groups of five never talk to each other, so ``formation sitl
--workers N`` runs each share of whole groups in its own process and uses N cores. The
fleet is the same as in one process: sysids, the port scheme (vehicle s on API port
``api_base + s - 1``), formation roles, flash files and each vehicle's random stream.
What differs is the radio: each worker is one Wi-Fi cell, with its own access point and
channel (one ESP32-class AP does not serve a hundred stations anyway), so airtime is
shared within a worker's vehicles only and the link draws come from a stream per cell.

The workers are spawned processes. Each builds its SITL, reports ready, and starts its
clock at a common monotonic instant the parent gives (``time.monotonic`` is system-wide
on Linux), so their simulated times agree to a tick. SIGINT or SIGTERM to the parent
stops every worker cleanly; each sends back its metrics report, which the parent merges
(``merge_reports``). A worker that dies takes the others down with an error naming it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing
import multiprocessing.connection
import threading
import time
from dataclasses import dataclass

from sitl.fleet import GROUP
from sitl.runtime import Sitl, SitlConfig, freeze_setup_objects, install_signal_handlers

log = logging.getLogger(__name__)

START_MARGIN_S = 0.1  # the common start lies this far after every worker is ready
POLL_S = 0.2
LOG_FORMAT = "%(asctime)s %(processName)s %(name)s %(levelname)s %(message)s"


@dataclass(frozen=True)
class WorkerShare:
    """The vehicles one worker runs: indices ``first_vehicle`` .. + ``vehicles`` - 1."""

    first_vehicle: int
    vehicles: int

    @property
    def sysids(self) -> str:
        return f"{self.first_vehicle + 1}-{self.first_vehicle + self.vehicles}"


def split_fleet(vehicles: int, workers: int) -> list[WorkerShare]:
    """Whole groups of five shared out as evenly as they go, in sysid order."""
    groups = -(-vehicles // GROUP)
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if workers > groups:
        raise ValueError(
            f"--workers {workers}: {vehicles} vehicles are only {groups} group(s) of {GROUP}"
        )
    shares, first = [], 0
    for k in range(workers):
        count = (groups * (k + 1) // workers - groups * k // workers) * GROUP
        count = min(count, vehicles - first)
        shares.append(WorkerShare(first, count))
        first += count
    return shares


def worker_configs(config: SitlConfig, workers: int) -> list[SitlConfig]:
    """Each worker's configuration; refuses what only one process can do."""
    if config.vicon_port is not None:
        raise ValueError(
            "--workers > 1: the emulated Vicon streams from one process; use --vicon-port 0"
        )
    if config.control_port is not None:
        raise ValueError("--workers > 1: the SITL control channel needs one process")
    config.ports.check(config.vehicles)
    return [
        dataclasses.replace(
            config,
            vehicles=share.vehicles,
            first_vehicle=share.first_vehicle,
            fleet_vehicles=config.vehicles,
            metrics_path=None,
        )
        for share in split_fleet(config.vehicles, workers)
    ]


def _worker_main(
    config: SitlConfig, conn: multiprocessing.connection.Connection, log_level: int
) -> None:
    """A worker process: build, report ready, start at the given instant, run, report."""
    logging.basicConfig(level=log_level, format=LOG_FORMAT)
    try:
        sitl = Sitl(config)
    except Exception as exc:  # (sent to the parent, which names the worker)
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    freeze_setup_objects()
    install_signal_handlers(sitl)
    try:
        conn.send(("ready", None))
        try:
            _, start_at = conn.recv()
        except EOFError:  # the parent went away before the start
            return
        time.sleep(max(0.0, start_at - time.monotonic()))
        sitl.restart_clock()
        sitl.run()
    finally:
        sitl.close()
    conn.send(("report", sitl.report()))


class WorkerError(RuntimeError):
    """A worker failed to start or died."""


class SitlWorkers:
    """The fleet as worker processes, driven like one ``Sitl`` (run, stop_event, report)."""

    def __init__(self, config: SitlConfig, workers: int) -> None:
        self.config = config
        self.configs = worker_configs(config, workers)
        self.stop_event = threading.Event()
        self._reports: list[dict | None] = [None] * workers
        context = multiprocessing.get_context("spawn")
        self._conns: list[multiprocessing.connection.Connection] = []
        self._procs: list[multiprocessing.process.BaseProcess] = []
        for k, worker_config in enumerate(self.configs):
            parent_end, child_end = context.Pipe()
            proc = context.Process(
                target=_worker_main,
                args=(worker_config, child_end, logging.getLogger().getEffectiveLevel()),
                name=f"sitl-worker-{k}",
                daemon=True,
            )
            proc.start()
            child_end.close()
            self._conns.append(parent_end)
            self._procs.append(proc)
        try:
            for k in range(workers):
                self._expect(k, "ready")
        except BaseException:
            self.close()
            raise

    def _name(self, k: int) -> str:
        c = self.configs[k]
        return f"worker {k} (vehicles {c.first_sysid}-{c.first_vehicle + c.vehicles})"

    def _expect(self, k: int, what: str) -> object:
        """The next message of worker ``k``, which must be ``what``."""
        try:
            kind, payload = self._conns[k].recv()
        except EOFError:
            self._procs[k].join(timeout=5.0)
            code = self._procs[k].exitcode
            raise WorkerError(f"{self._name(k)} exited (code {code}) before '{what}'") from None
        if kind == "error":
            raise WorkerError(f"{self._name(k)}: {payload}")
        if kind != what:
            raise WorkerError(f"{self._name(k)}: sent '{kind}', expected '{what}'")
        return payload

    def run(self) -> None:
        """Start every worker at one instant; wait until all have stopped and reported.

        ``stop_event`` (the parent's signal handlers) stops them all with SIGTERM.
        """
        start_at = time.monotonic() + START_MARGIN_S
        for conn in self._conns:
            conn.send(("go", start_at))
        stopping = False
        pending = set(range(len(self._procs)))
        while pending:
            if self.stop_event.is_set() and not stopping:
                stopping = True
                for k in pending:
                    self._procs[k].terminate()  # SIGTERM: a clean stop, then a report
            ready = multiprocessing.connection.wait(
                [self._conns[k] for k in pending], timeout=POLL_S
            )
            for k in [k for k in pending if self._conns[k] in ready]:
                try:
                    self._reports[k] = self._expect(k, "report")
                except WorkerError:
                    self.stop_event.set()  # the others stop too
                    for j in pending - {k}:
                        self._procs[j].terminate()
                    raise
                pending.discard(k)
        self.stop_event.set()

    def close(self) -> None:
        """Wait for every worker to exit (killing stragglers), then write the merged
        metrics if asked and every worker reported."""
        for proc in self._procs:
            proc.join(timeout=5.0)
            if proc.is_alive():
                log.warning("%s did not stop; killing it", proc.name)
                proc.kill()
                proc.join()
        for conn in self._conns:
            conn.close()
        path = self.config.metrics_path
        if path is not None and all(r is not None for r in self._reports):
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(self.report(), indent=2))

    def report(self) -> dict:
        """The workers' reports merged into one, as one process would write it."""
        missing = [self._name(k) for k, r in enumerate(self._reports) if r is None]
        if missing:
            raise WorkerError(f"no report from {', '.join(missing)}")
        return merge_reports([r for r in self._reports if r is not None])


def merge_reports(reports: list[dict]) -> dict:
    """One metrics report of the whole fleet from its workers' reports (sysid order).

    Deadlines: tick and miss counts add up, the worst lateness and slip are the worst
    worker's, the achieved speed the slowest's; ``deadlines.workers`` keeps each. Links:
    each worker is a Wi-Fi cell, ``airtime_utilisation`` is the busiest cell's and
    ``links.cells`` lists every cell's.
    """
    first = reports[0]
    deadlines = [r["deadlines"] for r in reports]
    links = [r["links"] for r in reports]
    merged = {
        "scenario": first["scenario"],
        "speed": first["speed"],
        "sim_time_s": min(r["sim_time_s"] for r in reports),
        "truth_metrics": first["truth_metrics"],
        "workers": len(reports),
        "deadlines": {
            "ticks": sum(d["ticks"] for d in deadlines),
            "missed": sum(d["missed"] for d in deadlines),
            "max_late_s": max(d["max_late_s"] for d in deadlines),
            "slipped_s": max(d["slipped_s"] for d in deadlines),
            "max_early_s": max(d["max_early_s"] for d in deadlines),
            "achieved_speed": min(d["achieved_speed"] for d in deadlines),
            "workers": deadlines,
        },
        "followers": [row for r in reports for row in r["followers"]],
        "estimators": [row for r in reports for row in r["estimators"]],
        "endpoints": [row for r in reports for row in r["endpoints"]],
        "links": {
            "mode": links[0]["mode"],
            "partitions": [p for cell in links for p in cell["partitions"]],
            "airtime_utilisation": max(cell["airtime_utilisation"] for cell in links),
            "cells": [
                {
                    "sysids": [cell["vehicles"][0]["sysid"], cell["vehicles"][-1]["sysid"]],
                    "airtime_utilisation": cell["airtime_utilisation"],
                }
                for cell in links
            ],
            "vehicles": [v for cell in links for v in cell["vehicles"]],
            "api_bypass": links[0]["api_bypass"],
            "seed_offset": links[0]["seed_offset"],
        },
        "vicon": None,
        "api_ports": [row for r in reports for row in r["api_ports"]],
        "control": None,
    }
    if "followers_from" in first:
        merged["followers_from"] = {
            "from_s": first["followers_from"]["from_s"],
            "followers": [row for r in reports for row in r["followers_from"]["followers"]],
        }
    return merged
