"""Mission and parameter files between this project and MAVProxy (a real subprocess).

Our QGC WPL file goes through MAVProxy's ``wp load`` onto vehicle 2 and the vehicle then
holds exactly the mission our own client would upload; a mission MAVProxy downloads and
writes with ``wp save`` reads back here item for item. Parameters likewise: a file saved by
``formation param save`` is loaded by MAVProxy's ``param load`` (the vehicle takes the
changed value), and MAVProxy's ``param save`` file reads here with every value.
"""

from __future__ import annotations

import asyncio
import re
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_harness import running_sitl
from test_mavproxy import STARTUP_TIMEOUT_S, SYSID, MavProxy, require_mavproxy

from firmware_model.ellipse import Ellipse
from firmware_model.fc.fc_params import all_params
from gcs.operator import FormationMission, Operator
from gcs.operator.mission_client import same_mission
from gcs.operator.param_files import read_param_file
from gcs.operator.wpl import read_wpl, write_wpl

CLI = [sys.executable, "-m", "formation_cli.main"]
OURS = FormationMission(Ellipse(0.5, -0.25, 3.0, 2.0, 0.25), 1.5, 0.5)  # centre off the origin
THEIRS = FormationMission(Ellipse(-1.0, 0.75, 2.5, 1.5, -0.5), 1.2, 0.4, failsafe_action="land")


def test_mission_and_parameter_files_work_both_ways_with_mavproxy(tmp_path: Path) -> None:
    require_mavproxy()
    ours = tmp_path / "ours.waypoints"
    write_wpl(ours, OURS.to_items(SYSID))
    saved = tmp_path / "saved_by_mavproxy.waypoints"
    with running_sitl(tmp_path, "--scenario", "lab") as sitl:
        api = sitl.api_port(SYSID)

        async def with_op(fn):
            op = await Operator.connect({SYSID: ("127.0.0.1", api)})
            try:
                return await fn(op)
            finally:
                await op.close()

        def op_run(fn):
            return asyncio.run(asyncio.wait_for(with_op(fn), 60.0))

        proxy = MavProxy(api, tmp_path)
        try:
            proxy.expect(rf"Detected vehicle {SYSID}:1", STARTUP_TIMEOUT_S)

            # our file -> MAVProxy wp load -> the vehicle holds exactly our mission
            proxy.send(f"wp load {ours}")
            proxy.expect(r"Loaded 4 waypoints from")
            proxy.expect(r"Sent all 4 waypoints", 10.0)
            proxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 10.0)
            stored = op_run(lambda op: op.download_mission(SYSID))
            assert same_mission(stored, OURS.to_items(SYSID))
            assert stored[2].world_xy() == pytest.approx((0.5, -0.25)), "centre not rescaled"

            # our upload -> MAVProxy wp save -> the file reads back here
            result = op_run(lambda op: op.upload_mission(THEIRS, SYSID))
            assert result[SYSID].ok
            proxy.send(f"wp save {saved}")
            proxy.expect(r"Saved 4 waypoints to", 15.0)
            assert same_mission(read_wpl(saved), THEIRS.to_items(SYSID))

            # parameters: ours -> MAVProxy param load; MAVProxy param save -> ours
            ours_parm = tmp_path / "ours.parm"
            address = ["--address", f"{SYSID}=127.0.0.1:{api}", "--vehicle", str(SYSID)]
            done = subprocess.run(
                [*CLI, "param", "save", str(ours_parm), *address],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert done.returncode == 0, done.stderr
            text, n = re.subn(r"(?m)^(FORM_K2\s+)0\.5$", r"\g<1>0.625", ours_parm.read_text())
            assert n == 1
            ours_parm.write_text(text)
            proxy.send("param fetch")
            count = int(proxy.expect(r"Received (\d+) parameters", 30.0).group(1))
            proxy.send(f"param load {ours_parm}")
            proxy.expect(r"changed FORM_K2 from 0\.50* to 0\.6250*", 10.0)
            k2 = op_run(lambda op: op.get_param(SYSID, "FORM_K2"))
            assert k2 == pytest.approx(0.625)
            theirs_parm = tmp_path / "theirs.parm"
            proxy.send(f"param save {theirs_parm}")
            proxy.expect(rf"Saved {count} parameters to", 10.0)
            values = op_run(lambda op: op.fetch_params(SYSID))
            # MAVProxy decodes INT32 values byte-wise only for a PX4 autopilot: from a
            # PARAM_VALUE of this GENERIC one it keeps the raw float (FORM_DIR -1 -> nan,
            # FS_ACTION 1 -> 1.4e-45; right only when they came by MAVFTP), so its file is
            # compared on the REAL32 parameters (docs/connecting.md, fc_services.md section 3)
            floats = {p.name for p in all_params() if p.kind != "int"}
            lines = theirs_parm.read_text().splitlines()
            kept = [line for line in lines if line.split()[:1] and line.split()[0] in floats]
            theirs_parm.write_text("\n".join(kept) + "\n")
            read = {e.name: e.value for e in read_param_file(theirs_parm)}
            assert set(read) == floats
            expected = {name: value for name, value in values.items() if name in floats}
            assert read == pytest.approx(expected, rel=1e-5, abs=1e-6)
        finally:
            proxy.close()
