"""The loop's scale changes (issue 18) fly exactly as before: same datagrams, same physics.

A seeded SITL (lab, two groups, mixed link profiles, a partition, the 20 Hz ground station
injected into the medium, truth metrics on) is run twice in step: once as it runs, and once
with the pre-issue-18 loop, which polls the medium after every FC that sent something and
scans every link with something in flight (``medium_oracle.ScanningMedium``). Every datagram
sent to the GCS port, the physics arrays every 200 ticks and the report must be identical.
"""

from __future__ import annotations

import hashlib
import socket
from pathlib import Path

import numpy as np
import pytest
from medium_oracle import ScanningMedium

import sitl.runtime.loop as loop
from firmware_model.mavlink import dialect, make_mav
from sitl.runtime.loop import PortConfig, Sitl, SitlConfig
from sitl.scenario import load_scenario

VEHICLES = 10
SIM_S = 16.0
LINKS = [
    'links.profile="esp32"',
    'links.vehicles.3.profile="degraded"',
    'links.vehicles.8.profile="esp32-powersave"',
    "links.partitions=[[7, 9.0, 10.5]]",
]


class Run:
    """One SITL with its GCS sink, stepped by the test."""

    def __init__(self, tmp: Path, base: int) -> None:
        ports = PortConfig(api_base=base, local_base=base + VEHICLES, gcs_port=base + 2 * VEHICLES)
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sink.bind(("127.0.0.1", ports.gcs_port))
        self.sink.setblocking(False)
        self.sitl = Sitl(
            SitlConfig(
                scenario=load_scenario("lab", LINKS),
                flash_dir=tmp,
                vehicles=VEHICLES,
                ports=ports,
                start_at_s=3.0,
                metrics_from_s=6.0,
            )
        )
        self.telemetry: list[bytes] = []
        self.physics = hashlib.sha256()
        self.mav = make_mav(255, 190)

    def step(self, seq: int | None) -> None:
        sitl = self.sitl
        if seq is not None:
            for index in range(VEHICLES):
                for msg in (
                    dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
                    dialect.MAVLink_formation_ellipse_message(
                        0, seq, index + 1, 1, 0.0, 0.0, 1.5, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
                    ),
                ):
                    sitl.medium.to_fc(index, sitl.clock.now_s, msg.pack(self.mav))
                    self.mav.seq = (self.mav.seq + 1) % 256
        sitl.step()
        while True:
            try:
                self.telemetry.append(self.sink.recv(65536))
            except BlockingIOError:
                break
        if sitl.clock.ticks % 200 == 0:
            p = sitl.fleet.physics
            for array in (p.bodies, p.z_m, p.vz_mps, p.commands, p.sensor_state):
                self.physics.update(np.ascontiguousarray(array).tobytes())

    def report(self) -> dict:
        report = self.sitl.report()
        del report["deadlines"]  # (wall-clock timing)
        return report

    def close(self) -> None:
        self.sitl.close()
        self.sink.close()


def test_one_resolve_and_the_scheduled_poll_fly_exactly_as_the_old_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    base = min(probe.getsockname()[1], 60000)
    probe.close()
    (tmp_path / "new").mkdir()
    (tmp_path / "old").mkdir()
    new = Run(tmp_path / "new", base)
    with monkeypatch.context() as patch:
        patch.setattr(loop, "WifiMedium", ScanningMedium)
        old = Run(tmp_path / "old", base + 2 * VEHICLES + 1)
    assert isinstance(old.sitl.medium, ScanningMedium)
    assert not new.sitl.medium.delivers_at_once
    old.sitl.medium.delivers_at_once = True  # the old loop: resolve after every FC's tick
    try:
        seq = 0
        for k in range(round(SIM_S / loop.TICK_S)):
            gcs = None
            if k % 10 == 0:
                seq += 1
                gcs = seq
            new.step(gcs)
            old.step(gcs)
        assert len(new.telemetry) > 1000
        assert new.telemetry == old.telemetry
        assert new.physics.hexdigest() == old.physics.hexdigest()
        new_report, old_report = new.report(), old.report()
        assert new_report == old_report
        window = new_report["followers_from"]["followers"]  # (truth metrics from 6 s)
        in_formation = [f for f in window if f["samples"] > 0]
        assert len(in_formation) == 8
        assert sum(v["grouplink"]["lost"] for v in new_report["links"]["vehicles"]) > 0
    finally:
        new.close()
        old.close()
