"""The loop's scale changes (issue 18) fly exactly as before: same datagrams, same physics.

A seeded SITL (lab, two groups, mixed link profiles, a partition, the 20 Hz ground station
injected into the medium, truth metrics on) is run twice in step: once as it runs, and once
with the pre-issue-18 loop, which polls the medium after every FC that sent something and
scans every link with something in flight (``medium_oracle.ScanningMedium``). Every datagram
sent to the GCS port, the physics arrays every 200 ticks and the report must be identical.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from medium_oracle import ScanningMedium
from seeded_sitl import SeededRun
from sitl_harness import free_port_block

import sitl.runtime.loop as loop

VEHICLES = 10
SIM_S = 16.0
LINKS = [
    'links.profile="esp32"',
    'links.vehicles.3.profile="degraded"',
    'links.vehicles.8.profile="esp32-powersave"',
    "links.partitions=[[7, 9.0, 10.5]]",
]


def test_one_resolve_and_the_scheduled_poll_fly_exactly_as_the_old_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    base = free_port_block(4 * VEHICLES + 2)
    (tmp_path / "new").mkdir()
    (tmp_path / "old").mkdir()
    new = SeededRun(tmp_path / "new", base, VEHICLES, LINKS, metrics_from_s=6.0)
    with monkeypatch.context() as patch:
        patch.setattr(loop, "WifiMedium", ScanningMedium)
        old = SeededRun(
            tmp_path / "old", base + 2 * VEHICLES + 1, VEHICLES, LINKS, metrics_from_s=6.0
        )
    assert isinstance(old.sitl.medium, ScanningMedium)
    assert not new.sitl.medium.delivers_at_once
    old.sitl.medium.delivers_at_once = True  # the old loop: resolve after every FC's tick
    try:
        for _ in range(round(SIM_S / loop.TICK_S)):
            new.step()
            old.step()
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
