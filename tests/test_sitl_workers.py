"""A fleet over worker processes (``formation sitl --workers N``, sitl/workers.py).

In process: a worker's share of the fleet flies exactly as those vehicles do in the whole
fleet (sysids, ports, roles, random streams, telemetry phases). As a real subprocess: two
workers serve ten vehicles on the single-process port scheme, stop cleanly on SIGINT and
write one merged report. And the truth metrics, which a worker's parent merges, are
sampled only when asked for.
"""

from __future__ import annotations

import dataclasses
import json
import socket
import time
from pathlib import Path

import pytest
from mav_client import MavClient
from sitl_harness import free_port_block, running_sitl

from firmware_model.mavlink import dialect, encode, make_mav
from sitl.runtime import PortConfig, Sitl, SitlConfig
from sitl.scenario import load_scenario
from sitl.workers import WorkerShare, merge_reports, split_fleet, worker_configs

SIM_S = 14.0
ELLIPSE_PERIOD_S = 0.05


def test_split_fleet_shares_whole_groups_in_sysid_order() -> None:
    assert split_fleet(100, 2) == [WorkerShare(0, 50), WorkerShare(50, 50)]
    assert split_fleet(15, 2) == [WorkerShare(0, 5), WorkerShare(5, 10)]
    assert split_fleet(12, 3) == [WorkerShare(0, 5), WorkerShare(5, 5), WorkerShare(10, 2)]
    assert [s.sysids for s in split_fleet(10, 2)] == ["1-5", "6-10"]


@pytest.mark.parametrize(
    ("vehicles", "workers", "message"),
    [(10, 3, "only 2 group"), (5, 0, "must be >= 1")],
)
def test_split_fleet_rejects_impossible_shares(vehicles: int, workers: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        split_fleet(vehicles, workers)


def _config(tmp: Path, **changes) -> SitlConfig:
    base = free_port_block(21)
    ports = PortConfig(api_base=base, local_base=base + 10, gcs_port=base + 20)
    config = SitlConfig(
        scenario=load_scenario("lab", ["metrics_after_s=4.0"]),
        flash_dir=tmp,
        vehicles=10,
        ports=ports,
        start_at_s=2.0,
        links_bypass=True,
    )
    return dataclasses.replace(config, **changes)


def test_worker_configs_refuse_what_needs_one_process(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="--vicon-port 0"):
        worker_configs(_config(tmp_path, vicon_port=51001), 2)
    with pytest.raises(ValueError, match="control channel"):
        worker_configs(_config(tmp_path, control_port=51002), 2)
    first, second = worker_configs(_config(tmp_path), 2)
    assert (second.first_vehicle, second.vehicles, second.fleet_vehicles) == (5, 5, 10)
    assert second.metrics_path is None  # the parent writes the merged report


def _fly(sitl: Sitl, sysids: range) -> dict:
    """Step ``SIM_S`` with the lab ellipse (20 Hz) and a heartbeat (1 Hz) to each FC."""
    mav = make_mav(255, 190)
    heartbeat = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    seq, next_s = 0, 0.0
    while sitl.clock.now_s < SIM_S:
        now = sitl.clock.now_s
        if now + 1e-9 >= next_s:
            seq, next_s = seq + 1, next_s + ELLIPSE_PERIOD_S
            for index, sysid in enumerate(sysids):
                ellipse = dialect.MAVLink_formation_ellipse_message(
                    0, seq, sysid, 1, 0.0, 0.0, 1.0, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
                )
                for msg in (ellipse, heartbeat) if seq % 20 == 1 else (ellipse,):
                    sitl.medium.to_fc(index, now, encode(msg, mav))
        sitl.step()
    return sitl.report()


def test_a_workers_share_flies_as_in_the_whole_fleet(tmp_path: Path) -> None:
    whole_config = _config(tmp_path / "whole")
    whole = Sitl(whole_config)
    try:
        api_port = whole.links[7][0].sock.getsockname()[1]
        whole_report = _fly(whole, range(1, 11))
    finally:
        whole.close()
    share_config = dataclasses.replace(
        whole_config,
        flash_dir=tmp_path / "share",
        vehicles=5,
        first_vehicle=5,
        fleet_vehicles=10,
    )
    share = Sitl(share_config)
    try:
        assert share.links[2][0].sock.getsockname()[1] == api_port  # vehicle 8's API port
        share_report = _fly(share, range(6, 11))
    finally:
        share.close()

    def rows(report: dict, key: str) -> list[dict]:
        return [r for r in report[key] if r.get("id", r.get("sysid")) > 5]

    flown = rows(share_report, "followers")
    assert [r["id"] for r in flown] == [7, 8, 9, 10]
    assert all(r["samples"] > 0 for r in flown)  # in formation and measured
    assert flown == rows(whole_report, "followers")
    assert rows(share_report, "estimators") == rows(whole_report, "estimators")
    assert rows(share_report, "endpoints") == rows(whole_report, "endpoints")


def test_merge_reports_adds_counts_and_keeps_the_worst() -> None:
    def report(first: int, ticks: int, missed: int, late: float, speed: float, air: float):
        vehicles = [{"sysid": first + k, "listeners": []} for k in range(5)]
        return {
            "scenario": "lab",
            "speed": 1.0,
            "sim_time_s": 10.0,
            "truth_metrics": True,
            "deadlines": {
                "ticks": ticks,
                "missed": missed,
                "max_late_s": late,
                "slipped_s": 0.0,
                "max_early_s": 0.004,
                "achieved_speed": speed,
            },
            "followers": [{"id": first + 1}],
            "estimators": [{"id": first}],
            "endpoints": [{"sysid": first}],
            "api_ports": [{"sysid": first, "peers": 1}],
            "links": {
                "mode": "medium",
                "partitions": [[first + 2, 1.0, 2.0]],
                "airtime_utilisation": air,
                "vehicles": vehicles,
                "api_bypass": False,
                "seed_offset": 0,
            },
        }

    merged = merge_reports(
        [report(1, 2000, 1, 0.012, 0.99, 0.1), report(6, 2000, 0, 0.004, 1.0, 0.3)]
    )
    d = merged["deadlines"]
    assert (d["ticks"], d["missed"], d["max_late_s"], d["achieved_speed"]) == (4000, 1, 0.012, 0.99)
    assert [r["id"] for r in merged["followers"]] == [2, 7]
    assert [r["sysid"] for r in merged["api_ports"]] == [1, 6] and merged["control"] is None
    assert merged["links"]["partitions"] == [[3, 1.0, 2.0], [8, 1.0, 2.0]]
    assert merged["links"]["airtime_utilisation"] == 0.3
    assert merged["links"]["cells"] == [
        {"sysids": [1, 5], "airtime_utilisation": 0.1},
        {"sysids": [6, 10], "airtime_utilisation": 0.3},
    ]
    assert merged["workers"] == 2


def _heartbeats(sock: socket.socket, want: set[int], timeout_s: float) -> set[int]:
    """The sysids heard heartbeating on the GCS port within ``timeout_s``."""
    mav = make_mav(255, 190)
    seen: set[int] = set()
    deadline = time.monotonic() + timeout_s
    while seen != want and time.monotonic() < deadline:
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        for msg in mav.parse_buffer(data) or []:
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                seen.add(msg.get_srcSystem())
    return seen


def test_two_worker_processes_serve_ten_vehicles(tmp_path: Path) -> None:
    with running_sitl(tmp_path, "--workers", "2", "--start-at", "2", vehicles=10) as sitl:
        assert any("2 worker processes" in line for line in sitl.lines)
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs.bind(("127.0.0.1", sitl.gcs_port))
        gcs.settimeout(0.1)
        try:
            assert _heartbeats(gcs, set(range(1, 11)), 20.0) == set(range(1, 11))
        finally:
            gcs.close()
        client = MavClient(sitl.api_port(8))  # a vehicle of the second worker, on its API port
        try:
            client.heartbeat()
            client.send(dialect.MAVLink_param_request_read_message(8, 1, b"FORM_SLOT", -1))
            value = client.wait(
                "PARAM_VALUE", 10.0, lambda m: m.get_srcSystem() == 8 and m.param_id == "FORM_SLOT"
            )
            assert value.param_count > 0
        finally:
            client.close()
    metrics = json.loads(sitl.metrics_path.read_text())
    assert metrics["workers"] == 2
    assert [e["sysid"] for e in metrics["endpoints"]] == list(range(1, 11))
    assert [c["sysids"] for c in metrics["links"]["cells"]] == [[1, 5], [6, 10]]
    assert [d["ticks"] > 0 for d in metrics["deadlines"]["workers"]] == [True, True]
    for port in range(sitl.api_base, sitl.api_base + 10):  # nothing left bound
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", port))


def test_truth_metrics_off_samples_nothing_and_changes_no_flight(tmp_path: Path) -> None:
    off = Sitl(_config(tmp_path / "off", vehicles=5, truth_metrics=False))
    try:
        report = _fly(off, range(1, 6))
        triggers = [u.vehicle.guidance.triggers for u in off.fleet.units]
    finally:
        off.close()
    assert report["truth_metrics"] is False
    assert [r["samples"] for r in report["followers"]] == [0, 0, 0, 0]
    assert report["estimators"] == []
    on = Sitl(_config(tmp_path / "on", vehicles=5))
    try:
        report_on = _fly(on, range(1, 6))
        assert [u.vehicle.guidance.triggers for u in on.fleet.units] == triggers
    finally:
        on.close()
    assert all(r["samples"] > 0 for r in report_on["followers"])
    assert report_on["endpoints"] == report["endpoints"]  # the same flight, measured or not


def test_no_truth_metrics_flag_keeps_the_loop_counters(tmp_path: Path) -> None:
    with running_sitl(tmp_path, "--no-truth-metrics", "--duration", "3") as sitl:
        sitl.process.wait(timeout=60)
    metrics = json.loads(sitl.metrics_path.read_text())
    assert metrics["truth_metrics"] is False
    assert metrics["deadlines"]["ticks"] == 600
