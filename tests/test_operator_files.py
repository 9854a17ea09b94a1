"""Operator files: QGC WPL 110, the formation mission TOML and parameter files.

Parsing, writing, round trips with pymavlink's own readers (``mavwp``, ``mavparm``: what
MAVProxy uses), and errors that name the file and line. The last tests run the real
``formation`` CLI against a recording UDP socket: a bad file is refused with exit code 2
and not a single datagram leaves the process.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavparm, mavwp

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect
from firmware_model.mission import land_item, orbit_item, slot_item, takeoff_item
from formation_cli.mission_cmd import EXAMPLES
from gcs.operator import FormationMission, MissionFileError, load_mission_file
from gcs.operator.mission_client import same_mission
from gcs.operator.mission_file import (
    LAB_LANES_M,
    LAB_SLOTS_M,
    format_mission_toml,
    parse_mission_toml,
)
from gcs.operator.param_files import (
    ParamFileError,
    diff_params,
    format_mavproxy,
    format_qgc,
    parse_param_text,
    read_param_file,
)
from gcs.operator.plan import format_plan
from gcs.operator.wpl import format_wpl, parse_wpl, read_wpl, write_wpl

CLI = [sys.executable, "-m", "formation_cli.main"]
ITEMS = [
    takeoff_item(0, 1.5),
    slot_item(1, 0.5, -1.0, -1, 2),
    orbit_item(2, 0.5, -0.25, 3.0, 2.0, 0.3, 0.45, 1.5),
    land_item(3),
]
MINIMAL_TOML = """# the lab ellipse
center_x_m = 0.5
center_y_m = -0.25
semi_major_m = 3.0
semi_minor_m = 2.0
rotation_rad = 0.0
altitude_m = 1.5
speed_mps = 0.5
"""
BAD_PLAN = format_plan(ITEMS).replace("-1.5\n", '"high"\n', 1)
"""ITEMS as a .plan with the take-off altitude (params[6]) a string."""


# ---------------------------------------------------------------- QGC WPL 110


def test_wpl_round_trip_keeps_every_field() -> None:
    text = format_wpl(ITEMS)
    assert text.startswith("QGC WPL 110\n")
    back = parse_wpl(text, "x.waypoints")
    assert same_mission(back, ITEMS)
    assert back[2].world_xy() == pytest.approx((0.5, -0.25))
    assert math.isnan(back[1].z)


def test_wpl_columns_are_what_mavproxy_sends(tmp_path: Path) -> None:
    """pymavlink's mavwp (MAVProxy's reader) + MAVProxy's MISSION_ITEM_INT conversion give
    exactly our wire integers; a file mavwp writes reads back the same."""
    path = tmp_path / "ours.waypoints"
    write_wpl(path, ITEMS)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(ITEMS)
    for ours, theirs in zip(ITEMS, loader.wpoints, strict=True):
        located = ours.command in (dialect.MAV_CMD_NAV_TAKEOFF, dialect.MAV_CMD_NAV_LAND)
        scale = 1e7 if located else 1.0  # MAVProxy's wp_to_mission_item_int
        assert (int(theirs.x * scale), int(theirs.y * scale)) == (ours.x, ours.y)
        assert (theirs.command, theirs.frame) == (ours.command, ours.frame)
    saved = tmp_path / "theirs.waypoints"
    loader.save(str(saved))  # "%f" columns, as MAVProxy's wp save writes them
    assert same_mission(read_wpl(saved), ITEMS)


def test_wpl_reads_comments_spaces_and_nan() -> None:
    text = "QGC WPL 110\n# a comment\n\n0 1 1 22 0 0 0 0 0.000000 0.000000 -2.000000 1\n"
    (item,) = parse_wpl(text)
    assert (item.command, item.z) == (dialect.MAV_CMD_NAV_TAKEOFF, -2.0)


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("", 1, "empty file"),
        ("QGC WPL 100\n", 1, "header"),
        ("QGC WPL 110\n0\t1\t1\t22\t0\t0\t0\n", 2, "12 fields"),
        ("QGC WPL 110\n0 1 1 22 0 0 0 0 0 0 -1.5 1\n2 0 1 21 0 0 0 0 0 0 0 1\n", 3, "seq 2"),
        ("QGC WPL 110\n0 1 1 22 0 0 0 0 0 0 1.5 1\n", 2, "z is down"),
        ("QGC WPL 110\n0 1 2 177 1 0 0 0 0 0 0 1\n", 2, "not supported"),
        ("QGC WPL 110\n0 1 2 22 0 0 0 0 0 0 1.5 1\n", 2, "frame 2"),
        ("QGC WPL 110\n0 1 1 22 0 zero 0 0 0 0 1.5 1\n", 2, "numbers"),
        ("QGC WPL 110\n\n# c\n0 1 1 42800 -3 2 0 0 0 0 -1.5 1\n", 4, "semi-major"),
    ],
)
def test_wpl_errors_name_file_and_line(text: str, line: int, words: str) -> None:
    with pytest.raises(MissionFileError, match=rf"^m\.waypoints:{line}: .*{words}"):
        parse_wpl(text, "m.waypoints")


# ---------------------------------------------------------------- formation mission TOML


def test_minimal_formation_mission_gives_every_vehicle_the_lab_slots() -> None:
    mission = parse_mission_toml(MINIMAL_TOML)
    for sysid in range(1, 11):
        items = mission.to_items(sysid)
        assert [i.command for i in items] == [
            dialect.MAV_CMD_NAV_TAKEOFF,
            dialect.MAV_CMD_DO_FORMATION_SLOT,
            dialect.MAV_CMD_NAV_FORMATION_ORBIT,
            dialect.MAV_CMD_NAV_LAND,
        ]
        slot, orbit = items[1], items[2]
        role = (sysid - 1) % 5
        assert (slot.param1, slot.param2) == (LAB_LANES_M[role], LAB_SLOTS_M[role])
        assert (slot.param3, slot.param4) == (-1.0, 1.0), "clockwise, failsafe HOLD"
        assert orbit.world_xy() == pytest.approx((0.5, -0.25))
        assert (orbit.param1, orbit.param2, orbit.param4, orbit.z) == (3.0, 2.0, 0.5, -1.5)
    assert LAB_LANES_M == (0.0, 0.0, 0.5, 0.0, 0.5)  # sitl/scenarios/lab.toml
    assert LAB_SLOTS_M == (0.0, -0.5, -0.5, -1.0, -1.0)


def test_formation_mission_file_with_lanes_slots_and_failsafe(tmp_path: Path) -> None:
    path = tmp_path / "m.toml"
    path.write_text(
        MINIMAL_TOML
        + 'direction = 1\nfailsafe_action = "land"\nland = false\n'
        + "[lanes_m]\n3 = 1.0\n[slots_m]\n3 = -2.0\n"
    )
    mission = load_mission_file(path)
    assert isinstance(mission, FormationMission)
    items = mission.to_items(3)
    assert len(items) == 3, "no land item"
    assert (items[1].param1, items[1].param2, items[1].param3, items[1].param4) == (
        1.0,
        -2.0,
        1.0,
        2.0,
    )
    assert mission.to_items(2)[1].param2 == -0.5, "others keep the lab slots"


def test_assigned_places_permute_each_groups_followers() -> None:
    """Two groups of five: every follower takes the place of least arc travel from where
    it is; the leaders keep theirs, and the mission no longer asks for an assignment."""
    mission = parse_mission_toml(MINIMAL_TOML + "assign_slots = true\n")
    assert mission.assign_slots
    top = (0.5, 1.75)  # the ellipse (centre (0.5, -0.25), 3 x 2 m) at its top vertex
    # F1..F4 of group 1 sit at F4, F3, F2, F1's places (the slots count back, clockwise)
    arc_back = {-0.5: (-0.02, 1.75), -1.0: (-0.5, 1.72)}
    starts = {
        2: arc_back[-1.0],
        3: arc_back[-1.0],
        4: arc_back[-0.5],
        5: arc_back[-0.5],
    }
    positions = {1: top, **starts, 6: top, 7: arc_back[-0.5]}
    assigned = mission.with_assigned_places(positions)
    assert not assigned.assign_slots
    assert [assigned.slot_m(k) for k in (1, 2, 3, 4, 5)] == [0.0, -1.0, -1.0, -0.5, -0.5]
    assert sorted((assigned.lane_m(k), assigned.slot_m(k)) for k in (2, 3, 4, 5)) == sorted(
        zip(LAB_LANES_M[1:], LAB_SLOTS_M[1:], strict=True)
    )
    assert (assigned.lane_m(7), assigned.slot_m(7)) == (0.0, -0.5), "a group of one follower"
    text = format_mission_toml(mission)
    assert "assign_slots = true" in text and parse_mission_toml(text) == mission
    with pytest.raises(ValueError, match="vehicle 6, the leader"):
        mission.with_assigned_places({k: v for k, v in positions.items() if k != 6})


@pytest.mark.parametrize(
    ("old", "new", "line", "words"),
    [
        ("semi_minor_m = 2.0", "semi_minor_m = -2.0", 5, "semi_minor_m: must be >= 0.1"),
        ("speed_mps = 0.5", "speed_mps = 99.0", 8, "speed_mps"),
        ("", "foo = 1\n", 9, "foo: unknown key"),
        ("", 'failsafe_action = "panic"\n', 9, "failsafe_action"),
        ("", "direction = 0\n", 9, "direction: must be"),
        ("", "[lanes_m]\n2 = 0.0\n4 = 5000.0\n", 11, r"lanes_m\.4: FORM_LANE"),
        ("", "[slots_m]\nfour = 1.0\n", 10, "slots_m.four: key must be a system id"),
        ("", "altitude_m = 2.0\n", 9, "TOML syntax"),  # a duplicate key
        ("", "x = [1,\n", 9, "TOML syntax"),
    ],
)
def test_formation_mission_errors_name_file_and_line(
    old: str, new: str, line: int, words: str
) -> None:
    text = MINIMAL_TOML.replace(old, new) if old else MINIMAL_TOML + new
    with pytest.raises(MissionFileError, match=rf"^f\.toml:{line}: .*{words}"):
        parse_mission_toml(text, "f.toml")


def test_missing_key_and_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(MissionFileError, match=r"^g\.toml:1: missing key\(s\): altitude_m"):
        parse_mission_toml(MINIMAL_TOML.replace("altitude_m = 1.5\n", ""), "g.toml")
    odd = tmp_path / "mission.json"
    odd.write_text("{}")
    with pytest.raises(MissionFileError, match=r"mission\.json: unknown mission file type"):
        load_mission_file(odd)
    wpl = tmp_path / "m.waypoints"
    write_wpl(wpl, ITEMS)
    assert same_mission(load_mission_file(wpl), ITEMS)


# ---------------------------------------------------------------- parameter files


VALUES = {"FORM_K1": 1.2000000476837158, "ETM_MU": 0.0004, "FS_ACTION": 1.0, "TKO_ALT": 1.5}


def test_mavproxy_format_round_trips_through_mavparm(tmp_path: Path) -> None:
    path = tmp_path / "ours.parm"
    path.write_text(format_mavproxy(VALUES))
    theirs = mavparm.MAVParmDict()
    assert theirs.load(str(path))  # MAVProxy's param load reader (no vehicle: just parse)
    assert dict(theirs) == pytest.approx(VALUES)
    saved = tmp_path / "theirs.parm"
    theirs.save(str(saved))  # MAVProxy's param save writer ("%f")
    back = {e.name: e.value for e in read_param_file(saved)}
    assert back == pytest.approx(VALUES, rel=1e-5)


def test_qgc_format_and_mixed_separators() -> None:
    text = format_qgc(VALUES, {"FS_ACTION": dialect.MAV_PARAM_TYPE_INT32}, sysid=3)
    entries = parse_param_text(text, "q.params")
    assert {e.name: e.value for e in entries} == pytest.approx(VALUES)
    assert {e.name: e.param_type for e in entries}["FS_ACTION"] == dialect.MAV_PARAM_TYPE_INT32
    assert text.splitlines()[0] == "# Onboard parameters for Vehicle 3"
    entries = parse_param_text("FORM_K1,0.5  # comment\n\nTKO_ALT   2\n", "m.parm")
    assert [(e.name, e.value, e.line) for e in entries] == [
        ("FORM_K1", 0.5, 1),
        ("TKO_ALT", 2.0, 3),
    ]


@pytest.mark.parametrize(
    ("text", "line", "words"),
    [
        ("FORM_K1 0.5\nFORM_K2\n", 2, "expected NAME VALUE"),
        ("FORM_K1 abc\n", 1, "not a number"),
        ("FORM_K1 nan\n", 1, "not finite"),
        ("FORM_K1 0.5\n# x\nFORM_K1 0.6\n", 3, "already set on line 1"),
        ("FORM_K1 500\n", 1, "outside"),
        ("FORM_DIR 0\n", 1, "not one of"),
        ("TOO_LONG_PARAMETER_NAME 1\n", 1, "not a parameter name"),
        ("1\t1\tFORM_K1\t0.5\tREAL\n", 1, "QGC line"),
        ("# only comments\n", 1, "no parameters"),
    ],
)
def test_param_file_errors_name_file_and_line(text: str, line: int, words: str) -> None:
    with pytest.raises(ParamFileError, match=rf"^p\.parm:{line}: .*{words}"):
        parse_param_text(text, "p.parm")


def test_diff_against_defaults_and_files() -> None:
    diffs = diff_params(
        {"FORM_K1": 0.03, "FORM_K2": 0.7, "NEW_P": 1.0}, {"FORM_K1": 0.03, "FORM_K2": 0.5}
    )
    assert [(d.name, d.value, d.reference) for d in diffs] == [
        ("FORM_K2", 0.7, 0.5),
        ("NEW_P", 1.0, None),
    ]
    assert diff_params({"X": 0.1}, {"X": 0.10000000149011612}) == [], "float32-equal"


# ---------------------------------------------------------------- the CLI refuses bad files


class Recorder:
    """A UDP socket playing vehicle 1's API port: records what reaches it."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]

    def received(self, timeout_s: float) -> list[bytes]:
        self.sock.settimeout(timeout_s)
        out = []
        try:
            while True:
                out.append(self.sock.recv(65535))
                self.sock.settimeout(0.0)
        except (TimeoutError, BlockingIOError):
            return out

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def recorder():
    r = Recorder()
    yield r
    r.close()


def _cli(recorder: Recorder, *args: str) -> subprocess.CompletedProcess:
    target = ["--api-base", str(recorder.port), "--count", "1", "--vehicle", "1"]
    return subprocess.run([*CLI, *args, *target], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize(
    ("name", "content", "command", "where"),
    [
        ("bad.toml", MINIMAL_TOML.replace("3.0", "-3.0"), ["mission", "upload"], "bad.toml:4:"),
        ("bad.waypoints", "QGC WPL 110\n0 1 1 22 0 0 0 0 0 0 0 1\n", ["mission", "upload"], ":2:"),
        ("bad.parm", "FORM_K1 0.5\nFORM_K2 x\n", ["param", "load"], "bad.parm:2:"),
        ("bad.plan", BAD_PLAN, ["mission", "upload"], "bad.plan: mission.items[0].params[6] (z)"),
    ],
)
def test_cli_refuses_a_bad_file_and_sends_nothing(
    tmp_path: Path, recorder: Recorder, name: str, content: str, command: list[str], where: str
) -> None:
    path = tmp_path / name
    path.write_text(content)
    done = _cli(recorder, *command, str(path))
    assert done.returncode == 2, done.stderr
    assert where in done.stderr and str(tmp_path) in done.stderr, done.stderr
    # the process has exited: anything it sent to the loopback port is already queued
    assert recorder.received(0.0) == []


@pytest.mark.parametrize(
    ("name", "content"), [("good.toml", MINIMAL_TOML), ("good.plan", format_plan(ITEMS))]
)
def test_cli_sends_when_the_file_is_good(
    tmp_path: Path, recorder: Recorder, name: str, content: str
) -> None:
    """The control for the test above: a good file does reach the (silent) vehicle."""
    path = tmp_path / name
    path.write_text(content)
    proc = subprocess.Popen(
        [*CLI, "mission", "upload", str(path), "--api-base", str(recorder.port), "--count", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        got = recorder.received(20.0)
    finally:
        proc.kill()
        proc.wait(10)
    assert got, "the CLI sent nothing for a good file"


def test_the_shipped_example_mission_is_the_lab_formation() -> None:
    mission = load_mission_file(EXAMPLES / "lab_mission.toml")
    assert isinstance(mission, FormationMission)
    for sysid in range(1, 6):
        assert mission.to_items(sysid) == FormationMission(
            Ellipse(0, 0, 3, 2, 0), 1.5, 0.5
        ).to_items(sysid)
