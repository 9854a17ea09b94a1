"""formation_sitl.testing, the SITL as other projects' test fixture: ports reserved and
proven free, fault injection over the control channel, the async twin, an interrupted run
leaving nothing behind, and the guide's examples run as a user would."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from mav_client import MavClient

from firmware_model.mavlink import dialect
from formation_sitl.testing import (
    FleetPorts,
    NoFreePortsError,
    SitlControlError,
    SitlStartError,
    async_sitl_fleet,
    reserve_ports,
    sitl_fleet,
)
from formation_sitl.testing.ports import udp_port_free
from gcs.vicon_client import decode_object_stream

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ("-p", "formation_sitl.testing.plugin")
"""(an installed formation-sitl registers it by its entry point; this checkout may not be
the installed one)"""


def _block_ports(fleet) -> list[int]:
    return list(range(fleet.ports.base, fleet.ports.base + FleetPorts.count(5)))


def _wait_until(check, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(0.05)


def test_a_fleet_has_its_connection_strings_and_frees_every_port(tmp_path: Path) -> None:
    with sitl_fleet(in_process=True, flash_dir=tmp_path) as fleet:
        ports = _block_ports(fleet)
        v3 = fleet.vehicle(3)
        assert v3.api_port == fleet.ports.api_base + 2
        assert v3.pymavlink == f"udpout:127.0.0.1:{v3.api_port}"
        assert v3.mavsdk == f"udpout://127.0.0.1:{v3.api_port}"
        assert v3.mavproxy == f"--master=udpout:127.0.0.1:{v3.api_port}"
        assert [v.sysid for v in fleet.vehicles] == [1, 2, 3, 4, 5]
        assert fleet.gcs_port not in {v.api_port for v in fleet.vehicles}
        assert fleet.wait_heartbeats(timeout_s=10) < 10
        assert not udp_port_free(v3.api_port)  # the SITL has it
        other = reserve_ports(16)  # another fixture never gets this fleet's ports
        try:
            assert not set(other.ports) & set(ports)
        finally:
            other.release()
        with pytest.raises(ValueError, match="no vehicle 6"):
            fleet.vehicle(6)
    assert all(udp_port_free(p) for p in ports)
    assert fleet.timings.stop_s > 0


def test_the_vicon_stream_goes_to_the_fleets_vicon_port(tmp_path: Path) -> None:
    with sitl_fleet(in_process=True, flash_dir=tmp_path, vicon=True) as fleet:
        assert fleet.vicon_port == fleet.ports.vicon_port
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind(("127.0.0.1", fleet.vicon_port))
            sock.settimeout(5.0)
            frame = decode_object_stream(sock.recv(65535))
        finally:
            sock.close()
        names = {body.name for body in frame.objects}
        assert names and names <= {"fc1", "fc2", "fc3", "fc4", "fc5"}, names
    with sitl_fleet(in_process=True, flash_dir=tmp_path) as fleet:
        assert fleet.vicon_port is None


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"vehicles": 3}, "multiple of 5 in 5-100"),
        ({"vehicles": 105}, "multiple of 5 in 5-100"),
        ({"speed": 0.0}, "speed must be a number in"),
    ],
)
def test_bad_options_are_refused_before_anything_starts(options: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message), sitl_fleet(**options):
        pass


def test_options_formation_sitl_refuses_are_an_error_naming_them(tmp_path: Path) -> None:
    with (
        pytest.raises(SitlStartError, match="refused the options"),
        sitl_fleet(in_process=True, flash_dir=tmp_path, extra_args=("--speed", "fast")),
    ):
        pass
    with (
        pytest.raises(SitlStartError, match="argument --speed"),
        sitl_fleet(flash_dir=tmp_path, extra_args=("--speed", "fast")),
    ):
        pass


def test_port_blocks_are_exclusive_across_processes(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FORMATION_SITL_PORTS", "21000-21063")  # four blocks of 16
    code = (
        "import sys; from formation_sitl.testing import reserve_ports; "
        "b = reserve_ports(16); print(b.base, flush=True); sys.stdin.read()"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout is not None
        held = int(child.stdout.readline())
        blocks = [reserve_ports(16) for _ in range(3)]
        bases = sorted(b.base for b in blocks)
        assert held not in bases and sorted([*bases, held]) == [21000, 21016, 21032, 21048]
        with pytest.raises(NoFreePortsError, match="no 16 free consecutive UDP ports"):
            reserve_ports(16)
        child.stdin.close()  # type: ignore[union-attr]
        child.wait(10)
        freed = reserve_ports(16)  # the child's block, given back with its process
        assert freed.base == held
        for b in [*blocks, freed]:
            b.release()
    finally:
        child.kill()
        child.wait()


def test_kill_and_restart_keep_the_flash_and_freeze_stops_time(tmp_path: Path) -> None:
    with sitl_fleet(in_process=True, flash_dir=tmp_path, links="ideal") as fleet:
        fleet.wait_heartbeats()
        client = MavClient(fleet.vehicle(2).api_port)
        try:
            client.heartbeat()
            client.send(dialect.MAVLink_param_set_message(2, 1, b"TKO_ALT", 2.0, 9))
            client.wait("PARAM_VALUE", 5, lambda m: m.param_id == "TKO_ALT")
            assert fleet.control.kill(2) == {"vehicle": 2, "powered": False}
            assert fleet.control.status()["powered_off"] == [2]
            with pytest.raises(SitlControlError, match="vehicle 2 is already off"):
                fleet.control.kill(2)
            with pytest.raises(TimeoutError, match=r"silent: \[2\]"):
                fleet._wait_heartbeats([2], 1.0)
            fleet.control.restart(2)
            with pytest.raises(SitlControlError, match="vehicle 2 is not off"):
                fleet.control.restart(2)
            fleet._wait_heartbeats([2], 5.0)
            client.inbox.clear()
            client.send(dialect.MAVLink_param_request_read_message(2, 1, b"TKO_ALT", -1))
            value = client.wait("PARAM_VALUE", 5, lambda m: m.param_id == "TKO_ALT")
            assert value.param_value == pytest.approx(2.0)  # from the flash it left
        finally:
            client.close()
        frozen_at = fleet.control.freeze()["t_s"]
        assert fleet.control.status()["frozen"] is True
        time.sleep(0.3)  # (the wall time that passes while simulated time must not)
        assert fleet.control.status()["t_s"] == frozen_at
        fleet.control.unfreeze()
        _wait_until(lambda: fleet.control.status()["t_s"] > frozen_at, 2.0, "time runs again")
        assert fleet.report()["sim_time_s"] > frozen_at


def test_partition_and_loss_silence_a_vehicle_until_healed(tmp_path: Path) -> None:
    with sitl_fleet(in_process=True, flash_dir=tmp_path, links="esp32") as fleet:
        fleet.wait_heartbeats()
        reply = fleet.control.partition(4, duration_s=1.5)
        assert reply["vehicle"] == 4 and reply["end_s"] - reply["start_s"] == 1.5
        with pytest.raises(TimeoutError):
            fleet._wait_heartbeats([4], 1.0)
        fleet._wait_heartbeats([4], 5.0)  # the partition ended by itself
        assert fleet.control.set_link_loss(4, 1.0)["profile"] == "esp32+loss1"
        with pytest.raises(TimeoutError):
            fleet._wait_heartbeats([4], 1.0)
        fleet.control.set_link_loss(4, 0.0, profile="ideal")
        fleet._wait_heartbeats([4], 5.0)
        with pytest.raises(SitlControlError, match="loss must be a probability"):
            fleet.control.set_link_loss(4, 2.0)
        with pytest.raises(SitlControlError, match=r"duration_s must be a number in \(0, 86400\]"):
            fleet.control.partition(4, duration_s=0.0)
        with pytest.raises(SitlControlError, match="frozen must be true or false"):
            fleet.control.request("freeze", frozen=1)
        with pytest.raises(SitlControlError, match="vehicle must be a system id 1-5"):
            fleet.control.kill(6)
        assert fleet.control.status()["powered_off"] == [] and not fleet.control.status()["frozen"]
        fleet.control.partition(5)
        with pytest.raises(TimeoutError):
            fleet._wait_heartbeats([5], 1.0)
        fleet.control.heal(5)
        fleet.wait_heartbeats()
        assert fleet.control.set_wind(0.5)["scale"] == 0.5


def test_the_async_fleet_waits_without_blocking_the_event_loop(tmp_path: Path) -> None:
    """The loop keeps running while the fleet starts (a start that blocked it would let
    the 10 ms ticker run at most once in the ~0.2 s an in-process start takes)."""

    async def main() -> tuple[float, int]:
        ticks = 0

        async def ticker() -> None:
            nonlocal ticks
            while True:
                ticks += 1
                await asyncio.sleep(0.01)

        task = asyncio.create_task(ticker())
        await asyncio.sleep(0)  # (the ticker's first tick)
        before = ticks
        async with async_sitl_fleet(in_process=True, flash_dir=tmp_path) as fleet:
            during_start = ticks - before
            took = await asyncio.to_thread(fleet.wait_heartbeats)
        task.cancel()
        return took, during_start

    took, ticks_during_start = asyncio.run(main())
    assert took < 10 and ticks_during_start >= 2


USER_TEST = """
import json, os, time
from pathlib import Path

def test_holds_the_fleet(sitl_fleet):
    sitl_fleet.wait_heartbeats()
    info = {{"ports": list(range(sitl_fleet.ports.base, sitl_fleet.ports.base + 13)),
             "pids": sitl_fleet.pids}}
    Path({info!r}).write_text(json.dumps(info))
    if {fail!r}:
        assert False, "the user's test fails"
    time.sleep(600)  # until the runner interrupts it
"""


@pytest.mark.parametrize("how", ["SIGINT", "SIGKILL", "failure"])
def test_an_interrupted_or_failed_test_leaves_no_process_and_no_port(
    tmp_path: Path, how: str
) -> None:
    info = tmp_path / "info.json"
    user = tmp_path / "test_user.py"
    user.write_text(USER_TEST.format(info=str(info), fail=how == "failure"))
    run = subprocess.Popen(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *PLUGIN, str(user)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        _wait_until(lambda: info.exists() or run.poll() is not None, 180, "the fleet up")
        assert info.exists(), run.communicate()[0]
        held = json.loads(info.read_text())
        assert held["pids"] and all(psutil.pid_exists(p) for p in held["pids"])
        if how != "failure":
            run.send_signal(getattr(signal, how))
        out, _ = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    if how == "failure":
        assert "the user's test fails" in out and run.returncode == 1, out

    def gone(pid: int) -> bool:
        try:
            return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return True

    _wait_until(lambda: all(gone(p) for p in held["pids"]), 30, f"SITL gone after {how}")
    _wait_until(lambda: all(udp_port_free(p) for p in held["ports"]), 10, "ports free")


def test_the_guides_examples_pass_under_pytest_xdist() -> None:
    examples = ROOT / "formation_cli" / "examples"
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "2", str(examples)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "4 passed" in run.stdout, run.stdout


OPTIONS_TEST = """
import pytest

def test_command_line(sitl_fleet, sitl_vehicle):
    assert sitl_fleet.options.speed == 2.0 and sitl_fleet.options.in_process
    assert sitl_fleet.options.links == "ideal" and sitl_fleet.options.seed == 7
    assert sitl_vehicle == sitl_fleet.vehicle(1)
    assert sitl_fleet.flash_dir.parent.name.startswith("test_command_line")

@pytest.mark.sitl(vehicles=10, links="esp32")
def test_marker_wins(sitl_fleet, sitl_fleet_factory):
    assert sitl_fleet.options.vehicles == 10 and sitl_fleet.options.links == "esp32"
    other = sitl_fleet_factory(seed=3)
    assert other.options.seed == 3 and other.flash_dir != sitl_fleet.flash_dir
    assert other.ports.base != sitl_fleet.ports.base
    other.wait_heartbeats()

@pytest.mark.sitl(vehicles=7)
def test_bad_marker(sitl_fleet):
    pass
"""


def test_the_plugins_options_and_marker(tmp_path: Path) -> None:
    user = tmp_path / "test_options.py"
    user.write_text(OPTIONS_TEST)
    args = ["--sitl-speed", "2", "--sitl-in-process", "--sitl-links", "ideal", "--sitl-seed", "7"]
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *PLUGIN, *args, str(user)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "2 passed, 1 error" in run.stdout, run.stdout
    assert "vehicles must be a multiple of 5 in 5-100" in run.stdout, run.stdout
