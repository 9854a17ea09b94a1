"""MAVProxy (a standard MAVLink ground station not written here) against one SITL vehicle.

MAVProxy runs as a real subprocess on vehicle 2's API port (``--master=udpout:...``),
driven through its stdin like an operator at its prompt; its output is read line by line.
The test then checks from the side, with its own MAVLink client, that the FC really holds
what MAVProxy set and uploaded. docs/connecting.md describes the same session by hand.

MAVProxy is installed by scripts/setup.sh (``--no-deps``: pyserial is the only extra a
headless UDP session needs). Missing MAVProxy is a failure, not a skip.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mav_client import MavClient
from sitl_harness import running_sitl

from firmware_model.fc.fc_params import all_params
from firmware_model.mavlink import dialect
from firmware_model.mission import MissionItem

SYSID = 2
TEST_SYSID = 250  # the test's own client, distinct from MAVProxy (255)
STARTUP_TIMEOUT_S = 30.0

# QGC WPL 110: seq current frame command p1 p2 p3 p4 x y z autocontinue (tab-separated).
# MAVProxy's ``wp load`` sends MISSION_ITEM_INT x/y as int(x * 1e7) for commands its dialect
# marks as having a location (TAKEOFF, LAND: latitude/longitude) and as int(x), unscaled,
# for the others (the formation orbit, unknown to it). The FC expects local-frame metres *
# 1e4 (docs/protocol.md), so through MAVProxy the orbit centre must be written already
# scaled: x = north * 1e4, y = east * 1e4; z is down (altitude 1.5 m: -1.5). Takeoff x/y
# are ignored (kept 0); this land item's 0, 0 is the hall origin.
# World centre (x east 0.5 m, y north -0.25 m) -> LOCAL_NED x = -2500, y = 5000.
MISSION_FILE = """QGC WPL 110
0\t1\t1\t22\t0\t0\t0\t0\t0\t0\t-1.5\t1
1\t0\t2\t42801\t0.5\t-1\t-1\t1\t0\t0\t0\t1
2\t0\t1\t42800\t3\t2\t0.25\t0\t-2500\t5000\t-1.5\t1
3\t0\t1\t21\t0\t0\t0\t0\t0\t0\t0\t1
"""


def require_mavproxy() -> None:
    missing = [m for m in ("MAVProxy", "serial") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.fail(
            f"MAVProxy is not installed (missing modules: {', '.join(missing)}). "
            "Run scripts/setup.sh: it installs mavproxy==1.8.75 and pyserial==3.5 "
            "(pip --no-deps).",
            pytrace=False,
        )


class MavProxy:
    """A MAVProxy subprocess: commands to its stdin, its output line by line."""

    def __init__(self, port: int, workdir: Path, *, param_ftp: bool = False) -> None:
        """``param_ftp`` True keeps MAVProxy's MAVFTP parameter download at connect."""
        self.command = [
            sys.executable,
            "-u",
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpout:127.0.0.1:{port}",
            f"--target-system={SYSID}",
            "--target-component=1",
            "--no-state",  # no logs, no aircraft directory
            "--cmd=set param_ftp false",  # the PARAM_REQUEST_LIST path (FTP: test_fc_services)
        ]
        env = {**os.environ, "HOME": str(workdir), "PYTHONUNBUFFERED": "1"}  # no ~/.mavinit.scr
        if param_ftp:
            self.command.remove("--cmd=set param_ftp false")
        self.started_s = time.monotonic()
        self.process = subprocess.Popen(
            self.command,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=workdir,
            env=env,
        )
        self.output: list[str] = []
        self._lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self.output.append(line.rstrip())
            self._lines.put(line.rstrip())
        self._lines.put(None)

    def send(self, line: str) -> None:
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 10.0) -> re.Match:
        """The next output line matching ``pattern`` (earlier lines are passed over)."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            try:
                line = self._lines.get(timeout=max(0.01, remaining))
            except queue.Empty:
                line = ""
            if line is None or remaining <= 0:
                tail = "\n".join(self.output[-40:])
                why = "exited" if line is None else f"printed nothing like it in {timeout_s} s"
                raise AssertionError(f"MAVProxy {why}: expected {pattern!r}\n{tail}")
            match = re.search(pattern, line)
            if match:
                return match

    def close(self) -> bool:
        """End of input ends MAVProxy's prompt loop (it then unloads its modules and exits,
        always with code 1). True if it did; SIGTERM, then SIGKILL if it hangs."""
        with contextlib.suppress(OSError):
            self.process.stdin.close()
        try:
            self.process.wait(timeout=10)
            return True
        except subprocess.TimeoutExpired:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
            return False


def read_param(client: MavClient, name: str, timeout_s: float = 1.0) -> float:
    client.send(dialect.MAVLink_param_request_read_message(SYSID, 1, name.encode(), -1))
    return client.wait("PARAM_VALUE", timeout_s, lambda m: m.param_id == name).param_value


def download(client: MavClient) -> list[MissionItem]:
    mission = dialect.MAV_MISSION_TYPE_MISSION
    client.send(dialect.MAVLink_mission_request_list_message(SYSID, 1, mission))
    count = client.wait("MISSION_COUNT", 2.0).count
    items = []
    for seq in range(count):
        client.send(dialect.MAVLink_mission_request_int_message(SYSID, 1, seq, mission))
        msg = client.wait("MISSION_ITEM_INT", 2.0, lambda m, s=seq: m.seq == s)
        items.append(MissionItem.from_message(msg))
    client.send(dialect.MAVLink_mission_ack_message(SYSID, 1, 0, mission))
    return items


def test_mavproxy_connects_fetches_sets_and_uploads(tmp_path: Path) -> None:
    require_mavproxy()
    mission_path = tmp_path / "formation_f1.waypoints"
    mission_path.write_text(MISSION_FILE)
    count = len(all_params())
    with running_sitl(tmp_path, "--scenario", "lab") as sitl:
        port = sitl.api_port(SYSID)
        client = MavClient(port, sysid=TEST_SYSID)
        proxy = MavProxy(port, tmp_path)
        try:
            client.heartbeat()
            assert read_param(client, "FORM_K1") != pytest.approx(0.05)

            # connects: the vehicle's heartbeat seen
            proxy.expect(rf"Detected vehicle {SYSID}:1", STARTUP_TIMEOUT_S)

            # fetches the whole parameter list
            proxy.send("param fetch")
            proxy.expect(r"Requested parameter list")
            proxy.expect(rf"Received {count} parameters", 20.0)
            proxy.send("param status")
            proxy.expect(rf"Have {count}/{count} params")

            # sets a parameter; the FC reports the new value to another client
            proxy.send("param set FORM_K1 0.05")
            deadline = time.monotonic() + 10.0
            while read_param(client, "FORM_K1") != pytest.approx(0.05):
                assert time.monotonic() < deadline, "FORM_K1 not changed by MAVProxy"
            proxy.send("param show FORM_K1")
            proxy.expect(r"FORM_K1\s+0\.0500")  # MAVProxy saw the FC's echo

            # uploads a QGC WPL 110 file; the FC stores it
            proxy.send(f"wp load {mission_path}")
            proxy.expect(r"Loaded 4 waypoints from")
            proxy.expect(r"Sent all 4 waypoints", 10.0)
            proxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 10.0)
            items = download(client)
            assert [(i.command, i.frame) for i in items] == [
                (dialect.MAV_CMD_NAV_TAKEOFF, dialect.MAV_FRAME_LOCAL_NED),
                (dialect.MAV_CMD_DO_FORMATION_SLOT, dialect.MAV_FRAME_MISSION),
                (dialect.MAV_CMD_NAV_FORMATION_ORBIT, dialect.MAV_FRAME_LOCAL_NED),
                (dialect.MAV_CMD_NAV_LAND, dialect.MAV_FRAME_LOCAL_NED),
            ]
            takeoff, slot, orbit, land = items
            assert (takeoff.x, takeoff.y, takeoff.z) == (0, 0, -1.5)  # LOCAL_NED z down
            assert (slot.param1, slot.param2, slot.param3, slot.param4) == (0.5, -1.0, -1.0, 1.0)
            assert (orbit.param1, orbit.param2, orbit.param3, orbit.param4) == (3, 2, 0.25, 0)
            assert (orbit.x, orbit.y, orbit.z) == (-2500, 5000, -1.5), "x/y passed unscaled"
            assert orbit.world_xy() == (0.5, -0.25)
            assert (land.x, land.y, land.z) == (0, 0, 0)

            # and MAVProxy downloads the same mission back
            proxy.send("wp list")
            proxy.expect(r"Requesting 4 waypoints")
            proxy.expect(r"42800 1 -2500\.0+ 5000\.0+ -1\.50+ p1=3\.0 p2=2\.0 p3=0\.2 ", 10.0)
        finally:
            ended = proxy.close()
            client.close()
    output = "\n".join(proxy.output)
    assert "Failed to set" not in output and "ERROR in command" not in output, output
    assert ended and "Unloading module param" in output, f"no clean MAVProxy exit:\n{output}"
