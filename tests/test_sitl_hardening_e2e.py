"""Issue 12, part 1, over a real SITL subprocess at 1x: the crash rows (1, 2, 3, 15) sent as
an attacker on loopback would, to a flying FC's API port. Each of them once made the whole
SITL exit; now each is denied or dropped and counted, and the process keeps serving."""

from __future__ import annotations

import math
import time
from pathlib import Path

from mav_client import MavClient
from sitl_harness import SitlHandle, running_sitl

from firmware_model.mavlink import dialect
from sitl.runtime.flash_files import store_params

MISSION = dialect.FORMATION_CUSTOM_MODE_MISSION

D = dialect
LAB_ELLIPSE = (0.0, 0.0, 3.0, 2.0, 0.0)
TARGET = 3


class Ground:
    """Heartbeats and the lab ellipse to every FC at 20 Hz (called between the waits)."""

    def __init__(self, sitl: SitlHandle) -> None:
        self.clients = [MavClient(sitl.api_port(s)) for s in range(1, sitl.vehicles + 1)]
        self.seq = 0
        self._next_s = 0.0

    def close(self) -> None:
        for client in self.clients:
            client.close()

    def cycle(self) -> None:
        if time.monotonic() < self._next_s:
            return
        self._next_s = time.monotonic() + 0.05
        self.seq += 1
        for sysid, client in enumerate(self.clients, start=1):
            client.heartbeat()
            client.ellipse(self.seq, sysid, *LAB_ELLIPSE)
            client.pump(0.0)


def test_crash_rows_over_udp_the_sitl_survives_and_keeps_serving(tmp_path: Path) -> None:
    flash = tmp_path / "flash"
    for sysid in range(1, 6):  # a stall of this test process must not park FC 3 in HOLD
        store_params(flash, sysid, {"FS_ACTION": 0.0})
    with running_sitl(tmp_path, "--scenario", "lab", "--start-at", "2", flash_dir=flash) as sitl:
        ground = Ground(sitl)
        attacker = MavClient(sitl.api_port(TARGET), sysid=250)
        fc = ground.clients[TARGET - 1]
        try:
            fc.wait("HEARTBEAT", 40, lambda m: m.custom_mode == MISSION, on_idle=ground.cycle)
            # row 1: GET_MESSAGE_INTERVAL with param1 outside 0..65535
            for param1 in (-1.0, 65536.0, 1e30):
                ack = attacker.command(D.MAV_CMD_GET_MESSAGE_INTERVAL, param1, target=TARGET)
                assert ack.result == D.MAV_RESULT_DENIED
                ground.cycle()
            # row 2: one FORMATION_ELLIPSE with finite absurd values
            attacker.send(
                D.MAVLink_formation_ellipse_message(
                    0, 2**31, TARGET, 1, 3.4e38, -3.4e38, 1.0, 3.4e38, 3.4e38, 0.0, 0, 6, 9, 1
                )
            )
            # row 3: VISION_POSITION_ESTIMATE x = y = 3e38 at 50 Hz for 2 s; row 15: yaw = inf
            absurd = D.MAVLink_vision_position_estimate_message(0, 3e38, 3e38, -1.5, 0, 0, 0)
            inf_yaw = D.MAVLink_vision_position_estimate_message(0, 0, 0, -1.5, 0, 0, math.inf)
            for k in range(100):
                attacker.send(absurd)
                if k % 5 == 0:
                    attacker.send(inf_yaw)
                ground.cycle()
                time.sleep(0.02)
            # still there, still serving, still flying
            assert sitl.process.poll() is None
            ack = attacker.command(
                D.MAV_CMD_GET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_HEARTBEAT, target=TARGET
            )
            assert ack.result == D.MAV_RESULT_ACCEPTED
            reply = attacker.wait("MESSAGE_INTERVAL", 5)
            assert reply.interval_us == 1_000_000
            beat = fc.wait("HEARTBEAT", 5, on_idle=ground.cycle)
            assert beat.custom_mode == MISSION  # (a CONTINUE failsafe shows MISSION too: flying)
            status = fc.wait("FORMATION_STATUS", 5, on_idle=ground.cycle)
            assert math.isfinite(status.path_error) and abs(status.path_error) < 5.0  # (joining)
        finally:
            attacker.close()
            ground.close()
    dropped = sitl.metrics()["endpoints"][TARGET - 1]["dropped"]
    assert dropped["FORMATION_ELLIPSE.center_x"] == 1
    assert dropped["VISION_POSITION_ESTIMATE.x"] >= 95  # (loopback UDP: none lost)
    assert dropped["VISION_POSITION_ESTIMATE.yaw"] >= 19
    assert not [cause for cause in dropped if cause.startswith(("encode", "build"))]
    output = "\n".join(sitl.lines)
    assert "Traceback" not in output
    assert output.count("VISION_POSITION_ESTIMATE.x") == 1  # warned once, then counted
