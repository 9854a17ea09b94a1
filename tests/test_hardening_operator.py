"""Issue 12, part 1, rows 12, 13, 14 and 16: the operator's CLI, files and scenarios.

Each defect is replayed the way it was found: the real ``formation`` command as a
subprocess, against a real SITL (rows 12, 13) or against a recording UDP socket that
plays a vehicle (what is refused must not send a single datagram).
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from sitl_harness import running_sitl

from firmware_model.ellipse import Ellipse
from gcs.operator import FormationMission, MissionFileError, Operator
from gcs.operator.mission_client import same_mission
from gcs.operator.mission_limits import MISSION_CAPACITY, mission_problem
from gcs.operator.wpl import parse_wpl, read_wpl

CLI = [sys.executable, "-m", "formation_cli.main"]
LAB = FormationMission(Ellipse(0.0, 0.0, 3.0, 2.0, 0.0), 1.5, 0.5)
ORBIT_LINE = "0\t0\t1\t42800\t3\t2\t0\t0.5\t0\t0\t-1.5\t1"  # LOCAL_NED z down
"""One valid item (an ORBIT in LOCAL_NED); its seq column is rewritten per line."""


def formation(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout_s)


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 120.0))


PEAK_RSS = """
import runpy, sys
sys.argv = ["formation", *sys.argv[1:]]
try:
    runpy.run_module("formation_cli.main", run_name="__main__")
finally:
    with open("/proc/self/status") as status:
        kb = next(line.split()[1] for line in status if line.startswith("VmHWM"))
    print("peak-rss-kb", kb, file=sys.stderr)
"""
"""``python -m formation_cli.main`` that prints its own peak RSS (VmHWM: this program's,
unlike ru_maxrss, which keeps the forking parent's across exec)."""


def orbit_lines(n: int, first: int = 0) -> str:
    return "".join(f"{k}{ORBIT_LINE[1:]}\n" for k in range(first, first + n))


class Recorder:
    """A UDP socket playing vehicle 1's API port: records what reaches it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]

    def received(self) -> list[bytes]:
        out = []
        try:
            while True:
                out.append(self.sock.recv(65535))
        except BlockingIOError:
            return out

    def target(self) -> list[str]:
        return ["--api-base", str(self.port), "--count", "1", "--vehicle", "1"]


@pytest.fixture
def recorder():
    r = Recorder()
    yield r
    r.sock.close()


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    with running_sitl(tmp_path_factory.mktemp("hardening"), "--scenario", "lab") as s:
        yield s


# ---------------------------------------------------------------- row 12


def test_row12_param_set_int_with_fraction_is_refused(sitl) -> None:
    """``formation param set FS_ACTION 1.5`` printed "ok: set" and the vehicle got 2
    (LAND): the CLI rounded. Now it is refused with the reason and nothing is set."""
    base = ["--api-base", str(sitl.api_base), "--vehicle", "3"]
    before = formation("param", "get", "FS_ACTION", *base)
    assert before.returncode == 0, before.stderr
    assert before.stdout.split() == ["3", "FS_ACTION", "1"]
    done = formation("param", "set", "FS_ACTION", "1.5", *base)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "FS_ACTION is an integer parameter (INT32): 1.5 is not a whole number" in done.stderr
    assert "nothing is set (vehicle 3 keeps 1)" in done.stderr
    assert "ok" not in done.stdout
    after = formation("param", "get", "FS_ACTION", *base)
    assert after.stdout == before.stdout, "the vehicle keeps its value"
    # the control: a whole number is set (and put back)
    assert formation("param", "set", "FS_ACTION", "2", *base).returncode == 0
    assert formation("param", "get", "FS_ACTION", *base).stdout.split()[-1] == "2"
    assert formation("param", "set", "FS_ACTION", "1", *base).returncode == 0


def test_row12_operator_api_refuses_a_fraction_for_an_int_parameter(sitl) -> None:
    async def body():
        async with await Operator.connect(api_base=sitl.api_base) as op:
            refused = await op.set_param([2, 4], "FS_ACTION", 0.5)
            value = await op.get_param(2, "FS_ACTION")
            return refused, value

    refused, value = run(body())
    for k in (2, 4):
        r = refused[k]
        assert not r.ok and r.refused and r.value == 1.0, r
        assert "not a whole number" in r.detail and "keeps 1" in r.detail
    assert value == 1.0


def test_row12_param_load_refuses_a_fraction_for_an_int_parameter(sitl, tmp_path: Path) -> None:
    """A file with FS_ACTION 1.5 next to a valid value: nothing of it is set."""
    path = tmp_path / "mixed.parm"
    path.write_text("FORM_K1 0.9\nFS_ACTION 1.5\n")
    base = ["--api-base", str(sitl.api_base), "--vehicle", "4"]
    done = formation("param", "load", str(path), *base)
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"{path}:2: FS_ACTION is an integer parameter (INT32)" in done.stderr
    got = formation("param", "get", "FORM_K1", "FS_ACTION", *base).stdout.split()
    assert got[:2] == ["4", "FORM_K1"] and float(got[2]) == pytest.approx(1.2)
    assert got[3:] == ["4", "FS_ACTION", "1"], "nothing was set"


def test_row12_qgc_file_type_column_refuses_fractions(tmp_path: Path, recorder) -> None:
    path = tmp_path / "x.params"
    path.write_text("1\t1\tFS_ACTION\t1.5\t6\n")
    done = formation("param", "load", str(path), *recorder.target())
    assert done.returncode == 2
    assert f"{path}:1: FS_ACTION is an integer parameter (INT32)" in done.stderr
    assert recorder.received() == []


# ---------------------------------------------------------------- row 13


def test_row13_header_only_wpl_is_refused_and_wipes_nothing(sitl, tmp_path: Path) -> None:
    """A header-only WPL gave "5/5 ok" and every mission was wiped."""
    empty = tmp_path / "empty.waypoints"
    empty.write_text("QGC WPL 110\n# nothing else\n\n")

    async def upload_lab():
        async with await Operator.connect(api_base=sitl.api_base) as op:
            results = await op.upload_mission(LAB)
            assert all(r.ok for r in results.values()), results

    async def stored():
        async with await Operator.connect(api_base=sitl.api_base) as op:
            return {k: await op.download_mission(k) for k in range(1, 6)}

    run(upload_lab())
    done = formation("mission", "upload", str(empty), "--api-base", str(sitl.api_base))
    assert done.returncode == 2, done.stdout + done.stderr
    assert f"{empty}:1: no mission items after the header" in done.stderr
    assert "mission clear" in done.stderr and "ok" not in done.stdout
    missions = run(stored())
    for k, items in missions.items():
        assert same_mission(items, LAB.to_items(k)), f"vehicle {k} lost its mission"


def test_row13_empty_upload_through_the_api_never_clears(sitl) -> None:
    async def body():
        async with await Operator.connect(api_base=sitl.api_base) as op:
            assert (await op.upload_mission(LAB, [5]))[5].ok
            empty = await op.upload_mission([], [5])
            kept = await op.download_mission(5)
            cleared = await op.clear_mission([5])  # the operator asks: then it is cleared
            after = await op.download_mission(5)
            return empty[5], kept, cleared[5], after

    empty, kept, cleared, after = run(body())
    assert not empty.ok and empty.detail.startswith("not sent: the mission is empty")
    assert same_mission(kept, LAB.to_items(5))
    assert cleared.ok and after == []


def test_row13_empty_toml_mission_is_refused(tmp_path: Path, recorder) -> None:
    path = tmp_path / "empty.toml"
    path.write_text("\n# no keys\n")
    done = formation("mission", "upload", str(path), *recorder.target())
    assert done.returncode == 2
    assert f"{path}:1: empty mission file" in done.stderr
    assert recorder.received() == []


# ---------------------------------------------------------------- row 14


def test_row14_two_million_line_wpl_is_refused_early_in_bounded_memory(
    tmp_path: Path, recorder
) -> None:
    """A 2M-line (75 MB) WPL ran > 300 s to 1.38 GB RSS. Now the reader stops at item 501
    (the FCs hold 500) and the CLI exits 2 without sending anything."""
    path = tmp_path / "huge.waypoints"
    with open(path, "w") as f:
        f.write("QGC WPL 110\n")
        for first in range(0, 2_000_000, 100_000):
            f.write(orbit_lines(100_000, first))
    assert path.stat().st_size > 70e6
    # The same refusal of a 501-item file is the baseline: the interpreter and its
    # imports (numpy, scipy, pymavlink: ~250 MB) cost the same in both runs.
    small = tmp_path / "small.waypoints"
    small.write_text("QGC WPL 110\n" + orbit_lines(501, 0))

    def refuse(wpl: Path) -> float:
        done = subprocess.run(
            [sys.executable, "-c", PEAK_RSS, "mission", "upload", str(wpl), *recorder.target()],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 2, done.stdout + done.stderr
        assert f"{wpl}:502: more than 500 items (the vehicle's capacity)" in done.stderr
        assert "Traceback" not in done.stderr
        return int(done.stderr.rsplit("peak-rss-kb ", 1)[1]) / 1024

    growth_mb = refuse(path) - refuse(small)
    assert growth_mb < 50, f"peak RSS {growth_mb:.0f} MB above the small file's"
    assert recorder.received() == []


def test_row14_reader_stops_at_capacity_plus_one_item(tmp_path: Path) -> None:
    """Item 501 ends the read: the garbage after it is never looked at."""
    path = tmp_path / "m.waypoints"
    path.write_text("QGC WPL 110\n" + orbit_lines(MISSION_CAPACITY + 1) + "garbage\n")
    with pytest.raises(MissionFileError, match=rf"m\.waypoints:{MISSION_CAPACITY + 2}: more"):
        read_wpl(path)
    full = tmp_path / "full.waypoints"
    full.write_text("QGC WPL 110\n" + orbit_lines(MISSION_CAPACITY))
    items = read_wpl(full)
    assert len(items) == MISSION_CAPACITY and mission_problem(items) is None
    with pytest.raises(MissionFileError, match=r"full\.waypoints:12: more than 10 items"):
        read_wpl(full, max_items=10)


def test_row14_one_huge_line_is_refused_without_reading_it_whole(tmp_path: Path) -> None:
    path = tmp_path / "line.waypoints"
    path.write_text("QGC WPL 110\n" + "1" * 10_000_000)
    with pytest.raises(MissionFileError, match=r"line\.waypoints:2: line longer than 4096"):
        read_wpl(path)


def test_row14_an_oversized_mission_is_not_sent_through_the_api(sitl) -> None:
    items = read_wpl_text(orbit_lines(MISSION_CAPACITY) + orbit_lines(1, MISSION_CAPACITY))

    async def body():
        async with await Operator.connect(api_base=sitl.api_base) as op:
            return (await op.upload_mission(items, [1]))[1]

    result = run(body())
    assert not result.ok and "501 items exceed the vehicle's capacity of 500" in result.detail


def test_row14_the_client_capacity_is_the_fcs() -> None:
    """The operator refuses what this project's FCs would answer NO_SPACE to."""
    import inspect

    from firmware_model.fc.endpoint import FlightControllerEndpoint
    from firmware_model.fc.mission_service import MissionService

    fc = inspect.signature(FlightControllerEndpoint).parameters["mission_capacity"].default
    assert fc == inspect.signature(MissionService).parameters["capacity"].default
    assert fc == MISSION_CAPACITY


def read_wpl_text(lines: str):
    """Items from WPL lines (no capacity limit: the API's own check is under test)."""
    return parse_wpl("QGC WPL 110\n" + lines, max_items=10_000)


# ---------------------------------------------------------------- row 16


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["sim", "lab", "--set", "path.semi_major_m=1e300"], "path.semi_major_m: must be <="),
        (["sim", "lab", "--set", "duration_s=1e12"], "lab.toml: duration_s: must be <= 86400"),
        (["sim", "lab", "--set", "control_dt_s=1e-300"], "lab.toml: control_dt_s: must be >= "),
        (["sim", "lab", "--set", "duration_s=nan"], "lab.toml: duration_s: must be finite"),
        (["sim", "lab", "--set", "duration_s=0x" + "f" * 80], "2.13599e+96 is out of range"),
        (["sim", "lab", "--set", "path.center_x_m=1e300"], "path.center_x_m: must be <= 10000"),
        (["sim", "lab", "--set", "wind.scale=1e300"], "wind.scale: must be <= 10"),
        (["sitl", "--start-at", "nan"], "argument --start-at: nan must be a finite number"),
        (["sitl", "--duration", "-1"], "argument --duration: -1 must be a finite number in (0,"),
        (["sitl", "--speed", "inf"], "argument --speed"),
        (["demo", "--duration", "-1"], "argument --duration"),
        (["sitl", "--api-base", "70000"], "--api-base: 70000 must be an integer"),
    ],
)  # fmt: skip
def test_row16_absurd_scenario_and_cli_values_are_refused_by_name(
    args: list[str], message: str
) -> None:
    done = formation(*args)
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr, done.stderr
    assert "Traceback" not in done.stderr and "Error:" not in done.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["param", "set", "FORM_K1", "1e39"], "FORM_K1: 1e+39 is beyond the float32 range"),
        (["param", "set", "FORM_K1", "nan"], "FORM_K1: nan is not finite"),
        (["cmd", "takeoff", "--altitude", "1e39"], "takeoff altitude 1e+39 m must be in (0, 500]"),
    ],
)
def test_row16_absurd_operator_values_are_refused_before_sending(
    args: list[str], message: str, recorder
) -> None:
    done = formation(*args, *recorder.target())
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr and "Traceback" not in done.stderr
    assert recorder.received() == [], "nothing may leave the CLI"


def test_row16_mission_file_values_name_the_file_and_line(tmp_path: Path, recorder) -> None:
    toml = tmp_path / "far.toml"
    toml.write_text(
        "center_x_m = 1e300\ncenter_y_m = 0\nsemi_major_m = 3\nsemi_minor_m = 2\n"
        "rotation_rad = 0\naltitude_m = 1.5\nspeed_mps = 0.5\n"
    )
    done = formation("mission", "upload", str(toml), *recorder.target())
    assert done.returncode == 2 and f"{toml}:1: center_x_m: must be <= 10000" in done.stderr
    wpl = tmp_path / "big.waypoints"
    wpl.write_text("QGC WPL 110\n0\t0\t1\t42800\t3\t2\t1e39\t0.5\t0\t0\t-1.5\t1\n")
    done = formation("mission", "upload", str(wpl), *recorder.target())
    assert done.returncode == 2, done.stderr
    assert f"{wpl}:2: item 0: param3 1e+39 is beyond the float32 range" in done.stderr
    assert recorder.received() == []
