"""A seeded in-process SITL with its ground station, stepped by a test (equivalence tests).

The lab scenario with ``--start-at 3``; a 20 Hz ground station (HEARTBEAT and the lab's
FORMATION_ELLIPSE to every FC) injected into the medium; a sink on the GCS port keeps every
datagram the SITL sends there; a digest of the physics arrays every 200 ticks.
"""

from __future__ import annotations

import hashlib
import socket
from pathlib import Path

import numpy as np

from firmware_model.mavlink import dialect, make_mav
from sitl.runtime.loop import PortConfig, Sitl, SitlConfig
from sitl.scenario import load_scenario

GCS_EVERY_TICKS = 10  # 20 Hz


class SeededRun:
    """One SITL with its GCS sink (module docstring)."""

    def __init__(
        self, tmp: Path, base: int, vehicles: int, overrides: list[str], **config: object
    ) -> None:
        ports = PortConfig(api_base=base, local_base=base + vehicles, gcs_port=base + 2 * vehicles)
        self.vehicles = vehicles
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sink.bind(("127.0.0.1", ports.gcs_port))
        self.sink.setblocking(False)
        self.sitl = Sitl(
            SitlConfig(
                scenario=load_scenario("lab", overrides),
                flash_dir=tmp,
                vehicles=vehicles,
                ports=ports,
                start_at_s=3.0,
                **config,  # type: ignore[arg-type]
            )
        )
        self.telemetry: list[bytes] = []
        self.physics = hashlib.sha256()
        self.mav = make_mav(255, 190)
        self.seq = 0

    def step(self) -> None:
        """The ground station's share of this tick, one tick, the sink drained."""
        sitl = self.sitl
        if sitl.clock.ticks % GCS_EVERY_TICKS == 0:
            self.seq += 1
            for index in range(self.vehicles):
                for msg in (
                    dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
                    dialect.MAVLink_formation_ellipse_message(
                        0, self.seq, index + 1, 1, 0.0, 0.0, 1.5, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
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
        """The SITL's report without its wall-clock timing."""
        report = self.sitl.report()
        del report["deadlines"]
        return report

    def close(self) -> None:
        self.sitl.close()
        self.sink.close()
