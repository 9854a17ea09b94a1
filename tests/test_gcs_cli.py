"""``formation gcs`` as a real subprocess: ready line, service, signals, status JSON."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
from pathlib import Path

import pytest

from formation_sitl.testing.fake_fleet import FakeFleet
from formation_sitl.testing.gcs_process import GCS_COMMAND, gcs_ports, start_gcs_process
from formation_sitl.testing.vicon_feed import feed_vicon


def test_serves_and_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    mav_port, vicon_port = gcs_ports()
    status_path = tmp_path / "status.json"
    proc, lines = start_gcs_process(
        "--port", str(mav_port), "--vicon-port", str(vicon_port),
        "--pose-rate", "30", "--status-json", str(status_path),
    )  # fmt: skip
    fleet = FakeFleet(mav_port, sysids=(1, 2))
    try:
        assert f"MAVLink 127.0.0.1:{mav_port}" in lines[0] and "poses 30 Hz" in lines[0]
        fleet.heartbeat_all()
        feed_vicon(vicon_port, 0, 240, speed=4.0, every_second=lambda t: fleet.heartbeat_all())
        assert fleet.wait_for(lambda: len(fleet.messages(2, "FORMATION_ELLIPSE")) >= 10)
        assert fleet.wait_for(lambda: len(fleet.messages(2, "VISION_POSITION_ESTIMATE")) >= 30)
    finally:
        fleet.close()
        proc.send_signal(signal.SIGINT)
        code = proc.wait(30.0)
    assert code == 0, "\n".join(lines)
    status = json.loads(status_path.read_text())
    assert [(v["sysid"], v["mode"]) for v in status["vehicles"]] == [
        (1, "MISSION"),  # the fake fleet's heartbeats: flying the formation mission
        (2, "MISSION"),
    ]
    assert status["ellipse"]["packets"] > 0 and status["vicon"]["frames"] == 240
    assert status["poses"]["rate_hz_gcs_time"]["2"] == pytest.approx(30.0, abs=0.5)
    assert status["timing"]["cpu_s"] > 0
    assert any(line.startswith("GCS stopped") for line in lines)
    for port in (mav_port, vicon_port):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.close()


def test_duration_and_sigterm(tmp_path: Path) -> None:
    mav_port, vicon_port = gcs_ports()
    proc, lines = start_gcs_process(
        "--port", str(mav_port), "--vicon-port", str(vicon_port), "--duration", "0.5"
    )
    assert proc.wait(30.0) == 0, "\n".join(lines)
    mav_port, vicon_port = gcs_ports()
    status_path = tmp_path / "s.json"
    proc, lines = start_gcs_process(
        "--port", str(mav_port), "--vicon-port", str(vicon_port), "--status-json", str(status_path)
    )
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30.0) == 0, "\n".join(lines)
    assert json.loads(status_path.read_text())["clock"]["source"] == "wall"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--pose-rate", "500"], "pose_rate_hz"),
        (["--body", "fc1=1", "--body", "x=1"], "reuses sysid 1"),
        (["--mission", "0,0,3,-2,0"], "mission.semi_minor_m"),
        (["--mission", "0,0,1e300,2,0"], "mission.semi_major_m: must be <= 10000"),  # not "finite"
        (["--mission", "2e4,0,3,2,0"], "mission.center_x_m: must be <= 10000"),
    ],
)
def test_bad_input_exits_2_naming_the_problem(args: list[str], message: str) -> None:
    mav_port, vicon_port = gcs_ports()
    result = subprocess.run(
        [*GCS_COMMAND, "--port", str(mav_port), "--vicon-port", str(vicon_port), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and message in result.stderr, result.stderr
