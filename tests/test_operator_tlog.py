"""Telemetry logs: the operator's and the ground station's .tlog, read by pymavlink's
mavlogdump (the installed script, a real subprocess) and replayed by ``formation log
replay`` into the same vehicle states the live registry ended with."""

from __future__ import annotations

import asyncio
import collections
import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_harness import running_sitl

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect, make_mav
from gcs.operator import FormationMission, Operator
from gcs.operator.tlog import TlogWriter, read_tlog, split_packets

CLI = [sys.executable, "-m", "formation_cli.main"]
LAB = FormationMission(Ellipse(0.0, 0.0, 3.0, 2.0, 0.0), 1.5, 0.5)
TIME_DEPENDENT = {"address", "heartbeat_age_s", "link_ok"}
WITH_OUR_DIALECT = """
import runpy, shutil, sys
import pymavlink.dialects.v20 as v20
from firmware_model.mavlink import formation_dialect
sys.modules["pymavlink.dialects.v20.formation"] = formation_dialect
v20.formation = formation_dialect
sys.argv = ["mavlogdump.py", "--dialect", "formation", *sys.argv[1:]]
runpy.run_path(shutil.which("mavlogdump.py"), run_name="__main__")
"""


def mavlogdump(path: Path, *, our_dialect: bool = False) -> collections.Counter:
    """Message types mavlogdump prints for ``path`` (JSON lines), counted."""
    script = shutil.which("mavlogdump.py")
    assert script, "pymavlink's mavlogdump.py is not on PATH"
    cmd = [sys.executable, "-c", WITH_OUR_DIALECT] if our_dialect else [sys.executable, script]
    done = subprocess.run(
        [*cmd, "--format", "json", str(path)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return collections.Counter(
        json.loads(line)["meta"]["type"] for line in done.stdout.splitlines()
    )


def our_counts(path: Path) -> collections.Counter:
    names = {}
    for r in read_tlog(path):
        msgid = r.packet[7] | r.packet[8] << 8 | r.packet[9] << 16
        names[msgid] = names.get(msgid, 0) + 1
    return collections.Counter(
        {
            dialect.mavlink_map[i].msgname if i in dialect.mavlink_map else f"UNKNOWN_{i}": n
            for i, n in names.items()
        }
    )


def comparable(states: list[dict]) -> list[dict]:
    return [{k: v for k, v in s.items() if k not in TIME_DEPENDENT} for s in states]


def test_split_packets_and_writer_records(tmp_path: Path) -> None:
    mav = make_mav(7, 1)
    a = dialect.MAVLink_heartbeat_message(2, 0, 0, 0, 3, 3).pack(mav)
    b = dialect.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    assert split_packets(a + b) == [bytes(a), bytes(b)]
    assert split_packets(b"\x00\x01" + a + b[:-3]) == [bytes(a)], "garbage and a cut packet"
    path = tmp_path / "t.tlog"
    writer = TlogWriter(path, clock=lambda: 1700000000.25)
    writer.write_datagram(a + b)
    writer.close()
    records = list(read_tlog(path))
    assert [r.t_s for r in records] == [1700000000.25] * 2
    assert path.read_bytes()[:8] == (1700000000250000).to_bytes(8, "big")
    assert mavlogdump(path) == collections.Counter({"HEARTBEAT": 1, "ATTITUDE": 1})


def test_operator_run_tlog_dumps_and_replays_to_the_live_states(tmp_path: Path) -> None:
    tlog = tmp_path / "operator.tlog"
    with running_sitl(tmp_path, "--scenario", "lab", "--speed", "4") as sitl:

        async def body():
            op = await Operator.connect(api_base=sitl.api_base, tlog_path=tlog)
            try:
                assert all(r.ok for r in (await op.upload_mission(LAB)).values())
                await op.fetch_params(1)
                booted = await op.wait_until(
                    lambda v: v.system_status == dialect.MAV_STATE_STANDBY, "all", 10.0
                )
                assert booted == []
                armed = await op.arm([1, 2])
                assert all(r.ok for r in armed.values()), armed
                assert all(r.ok for r in (await op.start_formation([1, 2])).values())
                flying = await op.wait_until(lambda v: "FORMATION_STATUS" in v.last, [1, 2], 20.0)
                assert flying == []
                assert all(r.ok for r in (await op.set_mode("HOLD", [1, 2])).values())
                await op.wait_until(lambda v: v.mode_name == "HOLD", [1, 2], 5.0)
            finally:
                await op.close()  # the registry stops with the log: compare after it
            return op.registry.summary(op.conn.now_s())

        live = asyncio.run(asyncio.wait_for(body(), 120.0))

    ours = our_counts(tlog)
    dumped = mavlogdump(tlog)  # common + ardupilotmega: formation messages are UNKNOWN_<id>
    assert sum(dumped.values()) == sum(ours.values()) > 300
    for kind in ("HEARTBEAT", "MISSION_COUNT", "MISSION_ITEM_INT", "PARAM_VALUE", "COMMAND_ACK"):
        assert dumped[kind] == ours[kind] > 0, kind
    assert dumped[f"UNKNOWN_{dialect.MAVLINK_MSG_ID_FORMATION_STATUS}"] == ours["FORMATION_STATUS"]
    assert mavlogdump(tlog, our_dialect=True) == ours, "with the project dialect: every name"

    replay = subprocess.run(
        [*CLI, "log", "replay", str(tlog), "--json"], capture_output=True, text=True, timeout=60
    )
    assert replay.returncode == 0, replay.stderr
    replayed = json.loads(replay.stdout)["vehicles"]
    assert comparable(replayed) == comparable(json.loads(json.dumps(live, default=float)))
    by_id = {v["sysid"]: v for v in replayed}
    assert [by_id[k]["mode"] for k in (1, 2)] == ["HOLD", "HOLD"] and by_id[1]["armed"]
    assert by_id[3]["mode"] == "HOLD" and not by_id[3]["armed"] and "formation_status" in by_id[1]
    text = subprocess.run([*CLI, "log", "replay", str(tlog)], capture_output=True, text=True)
    assert text.returncode == 0 and "vehicle 1/1: HOLD" in text.stdout, text.stdout


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ground_station_tlog(tmp_path: Path) -> None:
    tlog = tmp_path / "gcs.tlog"
    with running_sitl(tmp_path, "--scenario", "lab") as sitl:
        gcs = subprocess.run(
            [*CLI, "gcs", "--port", str(sitl.gcs_port), "--vicon-port", str(_free_udp_port()),
             "--duration", "3", "--tlog", str(tlog)],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    assert gcs.returncode == 0, gcs.stdout + gcs.stderr
    ours = our_counts(tlog)
    assert mavlogdump(tlog, our_dialect=True) == ours
    assert ours["FORMATION_ELLIPSE"] > 0 and ours["HEARTBEAT"] > 10, ours
    sources = collections.Counter(r.packet[5] for r in read_tlog(tlog))
    assert set(sources) == {1, 2, 3, 4, 5, 255}, sources
    replay = subprocess.run(
        [*CLI, "log", "replay", str(tlog), "--json"], capture_output=True, text=True
    )
    states = json.loads(replay.stdout)["vehicles"]
    assert [v["sysid"] for v in states] == [1, 2, 3, 4, 5]
    assert all(v["mode"] == "HOLD" and not v["armed"] and v["heartbeats"] >= 2 for v in states)


@pytest.mark.parametrize("junk", [b"\x00" * 8 + b"\x42xyz", b""])
def test_replay_of_a_bad_file_is_an_error(tmp_path: Path, junk: bytes) -> None:
    path = tmp_path / "bad.tlog"
    path.write_bytes(junk)
    done = subprocess.run([*CLI, "log", "replay", str(path)], capture_output=True, text=True)
    if junk:
        assert done.returncode == 2 and "not a MAVLink packet" in done.stderr
    else:
        assert done.returncode == 0 and "0 packets" in done.stdout
