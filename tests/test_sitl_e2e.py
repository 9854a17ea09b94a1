"""End to end: a SITL subprocess, five FCs, the formation flown entirely over MAVLink/UDP."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from mav_client import MavClient
from sitl_harness import SitlHandle, running_sitl

from firmware_model.mavlink import dialect, make_mav
from sitl.batch.metrics import follower_metrics
from sitl.batch.run import run_batch
from sitl.runtime.flash_files import store_params
from sitl.scenario import load_scenario

STANDBY = dialect.MAV_STATE_STANDBY  # booted, on the ground (the mode is HOLD)
MISSION = dialect.FORMATION_CUSTOM_MODE_MISSION  # flying the formation mission

LAB_ELLIPSE = (0.0, 0.0, 3.0, 2.0, 0.0)


class SmallGcs:
    """The test's ground station: heartbeats and ellipse packets to every FC, commands."""

    def __init__(self, sitl: SitlHandle) -> None:
        self.clients = [MavClient(sitl.api_port(s)) for s in range(1, sitl.vehicles + 1)]
        self.seq = 0

    def close(self) -> None:
        for c in self.clients:
            c.close()

    def cycle(self) -> None:
        self.seq += 1
        for sysid, c in enumerate(self.clients, start=1):
            c.heartbeat()
            c.ellipse(self.seq, sysid, *LAB_ELLIPSE)
            c.pump(0.0)

    def command_all(self, command: int, *params: float) -> list[int]:
        results = []
        for sysid, c in enumerate(self.clients, start=1):
            results.append(c.command(command, *params, target=sysid).result)
            self.cycle()
        return results

    def fly(self, until_exit: SitlHandle, period_s: float) -> None:
        for c in self.clients:
            c.heartbeat()
            c.wait("HEARTBEAT", 30, lambda m: m.system_status == STANDBY, on_idle=self.cycle)
        assert self.command_all(dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1) == [0] * 5
        assert self.command_all(dialect.MAV_CMD_MISSION_START, 0, 0) == [0] * 5
        for c in self.clients:
            c.wait("HEARTBEAT", 30, lambda m: m.custom_mode == MISSION, on_idle=self.cycle)
        while until_exit.process.poll() is None:
            self.cycle()
            time.sleep(period_s)


def _fly(tmp_path: Path, speed: float, duration_s: float) -> dict:
    with running_sitl(
        tmp_path, "--scenario", "lab", "--speed", str(speed), "--duration", str(duration_s)
    ) as sitl:
        gcs = SmallGcs(sitl)
        try:
            gcs.fly(sitl, 0.05 / speed)
        finally:
            gcs.close()
    return sitl.metrics()


def test_five_distinct_vehicles_heartbeat_to_the_gcs_port(tmp_path: Path) -> None:
    with running_sitl(tmp_path, "--scenario", "lab") as sitl:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", sitl.gcs_port))
        sock.settimeout(0.5)
        mav = make_mav(255, 190)
        seen: dict[int, object] = {}
        deadline = time.monotonic() + 20
        while len(seen) < 5 and time.monotonic() < deadline:
            try:
                data, addr = sock.recvfrom(65535)
            except TimeoutError:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    seen[msg.get_srcSystem()] = (msg, addr[1])
        sock.close()
    assert sorted(seen) == [1, 2, 3, 4, 5]
    for sysid, (msg, port) in seen.items():
        assert msg.type == dialect.MAV_TYPE_QUADROTOR
        assert msg.autopilot == dialect.MAV_AUTOPILOT_GENERIC
        assert msg.get_srcComponent() == 1
        assert port == sitl.local_base + sysid - 1


@pytest.fixture(scope="module")
def batch_lab() -> list[dict]:
    return follower_metrics(run_batch(load_scenario("lab"), seed=0))


@pytest.fixture(scope="module")
def fast_run(tmp_path_factory) -> dict:
    return _fly(tmp_path_factory.mktemp("fast"), speed=10.0, duration_s=75.0)


def test_formation_over_mavlink_meets_the_batch_accuracy(fast_run: dict, batch_lab) -> None:
    worst_path = max(m["max_path_error_after_30s_m"] for m in batch_lab)
    worst_arc = max(m["max_arc_error_after_30s_m"] for m in batch_lab)
    rows = fast_run["followers"]
    assert [r["id"] for r in rows] == [2, 3, 4, 5]
    for r in rows:
        assert r["samples"] > 3000, r  # >= 30 s of formation after the first 30 s
        assert r["max_path_error_m"] <= 1.2 * worst_path, (r, worst_path)
        assert r["max_arc_error_m"] <= 1.2 * worst_arc, (r, worst_arc)
        assert r["neighbour_estimate_error_max_m"] < 0.05
        assert r["triggers"] > 10
    assert all(e["malformed"] == 0 for e in fast_run["endpoints"])


def _scripted(tmp_path: Path, speed: float) -> dict:
    """The same run at a given speed: autostart at t = 3 s, ellipse and heartbeats over UDP."""
    args = ["--scenario", "lab", "--speed", str(speed), "--duration", "60", "--start-at", "3"]
    # The 1 s ellipse timeout is 0.1 s of wall time at 10x: a stall of this test process must
    # not park a follower in FAILSAFE HOLD, so the FCs are flashed to fly on (CONTINUE).
    flash = tmp_path / "flash"
    for sysid in range(1, 6):
        store_params(flash, sysid, {"FS_ACTION": 0.0})
    with running_sitl(tmp_path, *args, flash_dir=flash) as sitl:
        gcs = SmallGcs(sitl)
        try:
            while sitl.process.poll() is None:
                gcs.cycle()
                time.sleep(0.05 / speed)
        finally:
            gcs.close()
    return sitl.metrics()


def test_speed_factor_does_not_change_the_result(tmp_path: Path) -> None:
    fast = _scripted(tmp_path / "fast", 10.0)
    slow = _scripted(tmp_path / "slow", 1.0)
    for run, speed in ((fast, 10.0), (slow, 1.0)):  # ahead by one tick or 1 ms at most
        early_s = max(0.005 / speed, 0.001)
        assert run["deadlines"]["max_early_s"] <= early_s + 0.001, run["deadlines"]
    for fast_row, slow_row in zip(fast["followers"], slow["followers"], strict=True):
        assert fast_row["samples"] > 2000
        for key in ("max_path_error_m", "rms_path_error_m", "max_arc_error_m", "rms_arc_error_m"):
            assert fast_row[key] == pytest.approx(slow_row[key], rel=0.10), (
                key,
                fast_row,
                slow_row,
            )


def test_clean_shutdown_leaves_nothing_bound(tmp_path: Path) -> None:
    with running_sitl(tmp_path, "--scenario", "lab") as sitl:
        ports = [sitl.api_port(s) for s in range(1, 6)] + [sitl.local_base + i for i in range(5)]
    for port in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))  # would raise if the SITL still held it
        s.close()
