"""The operator at 30 % bursty loss: five SITL vehicles behind the `degraded` ESP32 link.

`degraded` loses ~20 % per link; the override raises the Gilbert-Elliott entry
probability so that every uplink and downlink loses ~30 % of its datagrams, in bursts
(operator_helpers.DEGRADED_30; the bridges' FORMATION_LINK_STATS confirm it). The SITL
runs at 1x: at a speed factor the FCs' 250 ms retry timer shrinks in wall time while the
Python processing delays do not, and with five concurrent transfers on a loaded machine
that alone produced duplicate items and abandoned uploads. A 100-item upload then takes
20-60 s per vehicle and the verifying download 15-60 s (the vehicles in parallel).
"""

from __future__ import annotations

import asyncio
import re
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from operator_helpers import DEGRADED_30, big_mission
from sitl_harness import running_sitl

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect
from gcs.operator import FormationMission, Operator
from gcs.operator.mission_client import same_mission
from gcs.operator.wpl import write_wpl

pytestmark = pytest.mark.slow

SPEED = 1.0
ALL = [1, 2, 3, 4, 5]
LAB = FormationMission(Ellipse(0.0, 0.0, 3.0, 2.0, 0.0), 1.5, 0.5)
CLI = [sys.executable, "-m", "formation_cli.main"]


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    args = ("--scenario", "lab", "--speed", str(SPEED), *DEGRADED_30)
    with running_sitl(tmp_path_factory.mktemp("lossy"), *args) as s:
        yield s


def run(coro, timeout_s: float = 300.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def connect(sitl) -> Operator:
    return await Operator.connect(api_base=sitl.api_base)


async def download_all(op: Operator) -> dict:
    stored = await asyncio.gather(*(op.download_mission(k) for k in ALL))
    return dict(zip(ALL, stored, strict=True))


async def latest_link_stats(sub) -> tuple:
    """The newest uplink and unicast-downlink FORMATION_LINK_STATS of one vehicle's bridge
    (it reports every second; the reports queued during the transfers are passed over)."""
    newest: dict[str, object] = {}
    while len(newest) < 2 or not sub.empty():
        msg = await sub.get(3.0)
        assert msg is not None, "no FORMATION_LINK_STATS"
        if msg.direction == dialect.FORMATION_LINK_DIRECTION_FROM_VEHICLE:
            newest["up"] = msg
        elif msg.src_system == 255:  # to the vehicle from the GCS side (not the group link)
            newest["down"] = msg
    sub.close()
    return newest["up"], newest["down"]


def test_hundred_items_to_all_five_complete_and_verified(sitl) -> None:
    items = big_mission(100)

    async def body():
        op = await connect(sitl)
        try:
            subs = {k: op.conn.subscribe(k, ("FORMATION_LINK_STATS",)) for k in ALL}
            results = await op.upload_mission(items)
            stored = await download_all(op)
            stats = {k: await latest_link_stats(subs[k]) for k in ALL}
            return results, stored, stats
        finally:
            await op.close()

    results, stored, stats = run(body())
    assert all(r.ok and r.items == 100 for r in results.values()), results
    for k in ALL:
        assert same_mission(stored[k], items), f"vehicle {k}"
    # The links really lost ~30 %: the bridges' own counters. A few hundred bursty
    # datagrams (mean burst ~3) give a standard error of ~0.045, so +-0.12 is ~2.7 sigma.
    for k in ALL:
        uplink, downlink = stats[k]
        assert 0.18 < uplink.loss_rate < 0.42 and uplink.sent > 1000, (k, uplink)
        assert 0.18 < downlink.loss_rate < 0.42 and downlink.sent > 200, (k, downlink)


def test_full_parameter_download_is_complete(sitl) -> None:
    async def body():
        op = await connect(sitl)
        try:
            full = await asyncio.gather(*(op.fetch_params(k) for k in ALL))
            return full, {k: op.params.known(k).count for k in ALL}
        finally:
            await op.close()

    full, counts = run(body())
    for k, values in zip(ALL, full, strict=True):
        assert len(values) == counts[k] >= 35, k
    assert [v["FORM_SLOT"] for v in full] == [0.0, -0.5, -0.5, -1.0, -1.0]


def test_upload_killed_midway_keeps_every_previous_mission(sitl, tmp_path: Path) -> None:
    async def upload_lab():
        op = await connect(sitl)
        try:
            return await op.upload_mission(LAB)
        finally:
            await op.close()

    assert all(r.ok for r in run(upload_lab()).values())
    path = tmp_path / "big.waypoints"
    write_wpl(path, big_mission(100))
    cmd = [*CLI, "mission", "upload", str(path), "--api-base", str(sitl.api_base)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    progress: dict[int, int] = {}
    midway = threading.Event()

    def watch() -> None:
        for line in proc.stderr:
            m = re.search(r"vehicle (\d) (\d+)/100", line)
            if m:
                progress[int(m.group(1))] = int(m.group(2))
                if int(m.group(2)) >= 25:
                    proc.send_signal(signal.SIGKILL)  # the operator's process dies mid-transfer
                    midway.set()

    threading.Thread(target=watch, daemon=True).start()
    try:
        assert midway.wait(120.0), "the upload never got to 25 %"
    finally:
        proc.kill()
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    assert max(progress.values()) < 100, progress

    async def check():
        op = await connect(sitl)
        try:
            at_once = await download_all(op)
            await asyncio.sleep(6.0 / SPEED)  # past the FCs' 5 s upload timeout
            later = await download_all(op)
            again = await op.upload_mission(LAB, [3])
            return at_once, later, again
        finally:
            await op.close()

    at_once, later, again = run(check())
    for k in ALL:
        assert same_mission(at_once[k], LAB.to_items(k)), f"vehicle {k} during the upload"
        assert same_mission(later[k], LAB.to_items(k)), f"vehicle {k} after the timeout"
    assert again[3].ok
