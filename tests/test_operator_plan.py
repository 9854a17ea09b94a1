"""QGroundControl .plan files (gcs/operator/plan.py) and the frames' x/y units.

``tests/data/qgc_lab.plan`` is laid out as QGroundControl 4 saves a plan (4-space indent,
sorted keys, ``null`` for NaN, editor keys ``Altitude`` / ``AltitudeMode`` / ``doJumpId``):
take-off at the lab origin, waypoints 2 m north, then 2 m east, a speed change, a loiter
2 m south, RTL. Reading gives the MISSION_ITEM_INT items QGC would upload; writing and
reading again gives the same items; every error names the item index and the key, and no
value (NaN, inf, 3.4e38, 2^63, a wrong type) ends in anything but MissionFileError.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from firmware_model.ellipse import Ellipse
from firmware_model.geodesy import GeodeticOrigin
from firmware_model.mavlink import dialect
from firmware_model.mission import MissionItem, orbit_item, takeoff_item
from gcs.operator import FormationMission, MissionFileError, load_mission_file
from gcs.operator.mission_file import parse_mission_text
from gcs.operator.mission_frames import INT32_MAX, location_to_int
from gcs.operator.mission_limits import item_problem
from gcs.operator.plan import (
    PLAN_BASE_BYTES,
    PLAN_BYTES_PER_ITEM,
    decode_plan,
    format_plan,
    parse_plan,
    read_plan,
    write_plan,
)
from gcs.operator.wpl import format_wpl, parse_wpl

LAB_PLAN = Path(__file__).resolve().parent / "data" / "qgc_lab.plan"
LAB_TEXT = LAB_PLAN.read_text()
NAN = math.nan
EXPECTED = [  # seq, command, frame, p1..p4, x, y, z, autocontinue
    (0, 22, 3, 0.0, 0.0, 0.0, NAN, 473977420, 85455940, 1.5),
    (1, 16, 3, 0.0, 0.0, 0.0, NAN, 473977600, 85455940, 1.5),
    (2, 178, 2, 1.0, 0.3, -1.0, 0.0, 0, 0, 0.0),
    (3, 16, 3, 2.0, 0.0, 0.0, NAN, 473977600, 85456206, 1.5),
    (4, 19, 3, 3.0, 0.0, 0.0, NAN, 473977240, 85456206, 1.5),
    (5, 20, 2, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0),
]
NORTH_EAST_M = {0: (0.0, 0.0), 1: (2.0, 0.0), 3: (2.0, 2.0), 4: (-2.0, 2.0)}
"""Where the located items are, metres from the lab origin (the note's test plan)."""


def dicts(items: list[MissionItem]) -> list[dict]:
    """Items as comparable dicts (NaN as None: NaN != NaN)."""
    return [item.to_dict() for item in items]


def lab_json() -> dict[str, Any]:
    return json.loads(LAB_TEXT)


# ---------------------------------------------------------------- reading QGC's file


def test_a_plan_as_qgc_writes_it_reads_as_the_items_qgc_uploads() -> None:
    items = decode_plan(LAB_TEXT, "qgc_lab.plan")
    want = [
        MissionItem(s, c, f, p1, p2, p3, p4, x, y, z, autocontinue=1)
        for s, c, f, p1, p2, p3, p4, x, y, z in EXPECTED
    ]
    assert dicts(items) == dicts(want)
    origin = GeodeticOrigin()  # the plannedHomePosition of the file: the lab origin
    for seq, (north, east) in NORTH_EAST_M.items():
        got = origin.project(items[seq].x / 1e7, items[seq].y / 1e7)
        assert got == pytest.approx((north, east), abs=0.02), seq  # degE7: ~1 cm


def test_read_write_read_gives_the_same_items(tmp_path: Path) -> None:
    items = decode_plan(LAB_TEXT, "qgc_lab.plan")
    text = format_plan(items)
    assert dicts(decode_plan(text, "again.plan")) == dicts(items)
    path = tmp_path / "again.plan"
    write_plan(path, items)
    assert path.read_text() == text


def test_the_written_plan_is_qgcs_layout() -> None:
    items = decode_plan(LAB_TEXT, "qgc_lab.plan")
    plan = json.loads(format_plan(items), parse_constant=pytest.fail)  # strict JSON: no NaN
    assert (plan["fileType"], plan["version"]) == ("Plan", 1)
    assert plan["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert plan["rallyPoints"] == {"points": [], "version": 2}
    mission = plan["mission"]
    assert mission["version"] == 2
    assert mission["firmwareType"] == dialect.MAV_AUTOPILOT_GENERIC
    assert mission["vehicleType"] == dialect.MAV_TYPE_QUADROTOR
    assert mission["plannedHomePosition"] == [47.397742, 8.545594, 488.0]
    ours = mission["items"]
    theirs = lab_json()["mission"]["items"]
    for mine, qgc in zip(ours, theirs, strict=True):  # every key QGC wrote, same value
        assert mine == qgc, qgc["doJumpId"]
    assert "Altitude" not in ours[2] and ours[1]["AltitudeMode"] == 1  # located items only


def test_the_reader_checks_what_the_fc_checks() -> None:
    """parse_plan refuses an item exactly when the FC's own rules (item_problem) do, and
    names the item: the first refused item of the lab plan, or none."""
    decoded = decode_plan(LAB_TEXT, "qgc_lab.plan")
    refused = [item.seq for item in decoded if item_problem(item) is not None]
    if not refused:
        assert dicts(parse_plan(LAB_TEXT, "qgc_lab.plan")) == dicts(decoded)
        return
    first = decoded[refused[0]]
    with pytest.raises(MissionFileError) as error:
        parse_plan(LAB_TEXT, "qgc_lab.plan")
    assert str(error.value) == (
        f"qgc_lab.plan: mission.items[{first.seq}] (command {first.command}, frame "
        f"{first.frame}): {item_problem(first)}"
    )


@pytest.mark.parametrize("altitude", [600, None, 3.4e38, -1.5])
def test_an_item_outside_the_fc_envelope_is_refused_by_index(altitude: float | None) -> None:
    """A take-off in LOCAL_ENU (z up) to 600 m, NaN (null), 3.4e38 (a float32) or below the
    floor: the FC's rule refuses it, and the reader names the item."""
    plan = lab_json()
    plan["mission"]["items"][1:] = []
    plan["mission"]["items"][0].update(frame=4, params=[0, 0, 0, 0, 0, 0, altitude])
    z = NAN if altitude is None else float(altitude)
    problem = item_problem(MissionItem(0, 22, 4, 0, 0, 0, 0, 0, 0, z))
    assert problem is not None and "altitude" in problem
    with pytest.raises(MissionFileError) as error:
        parse_plan(json.dumps(plan), "z.plan")
    assert str(error.value) == f"z.plan: mission.items[0] (command 22, frame 4): {problem}"


# ---------------------------------------------------------------- the formation mission


def test_the_formation_mission_round_trips_through_a_plan(tmp_path: Path) -> None:
    mission = FormationMission(Ellipse(0.5, -0.25, 3.0, 2.0, 0.3), 1.5, 0.5)
    items = mission.to_items(3)
    path = tmp_path / "v3.plan"
    write_plan(path, items)
    assert dicts(load_mission_file(path)) == dicts(items)  # the FC's rules pass
    assert dicts(read_plan(path)) == dicts(parse_mission_text(path.read_text(), "v3.plan"))
    plan = json.loads(path.read_text())
    orbit = plan["mission"]["items"][2]
    assert orbit["command"] == dialect.MAV_CMD_NAV_FORMATION_ORBIT
    assert orbit["params"][4:6] == [-0.25, 0.5]  # LOCAL_NED metres: north, east


def test_local_frames_are_metres_and_global_frames_degrees() -> None:
    enu = orbit_item(0, 2.5, -1.25, 3.0, 2.0, 0.0, 0.5, 1.5, dialect.MAV_FRAME_LOCAL_ENU)
    plan = json.loads(format_plan([enu]))
    assert plan["mission"]["items"][0]["params"][4:] == [2.5, -1.25, 1.5]  # east, north, up
    assert dicts(parse_plan(format_plan([enu]))) == dicts([enu])
    assert (enu.x, enu.y) == (25000, -12500)  # metres * 1e4
    assert location_to_int(47.39776, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0) == 473977600
    assert location_to_int(-180.0, dialect.MAV_FRAME_GLOBAL_INT, 1) == -1800000000
    assert location_to_int(0.0, dialect.MAV_FRAME_MISSION, 0) == 0


def test_null_is_nan_in_params_and_not_given_in_x_y() -> None:
    plan = lab_json()
    plan["mission"]["items"] = [
        {"autoContinue": False, "command": 21, "frame": 3,
         "params": [None, 0, 0, None, None, None, None], "type": "SimpleItem"},
    ]  # fmt: skip
    (item,) = decode_plan(json.dumps(plan))
    assert math.isnan(item.param1) and math.isnan(item.param4) and math.isnan(item.z)
    assert (item.x, item.y) == (INT32_MAX, INT32_MAX)  # MAVLink: "not given" (here)
    assert item.autocontinue == 0
    back = json.loads(format_plan([item]))["mission"]["items"][0]
    assert back["params"] == [None, 0.0, 0.0, None, None, None, None]
    assert back["autoContinue"] is False


def test_a_plan_cannot_hold_an_autocontinue_other_than_0_or_1() -> None:
    with pytest.raises(ValueError, match="item 0: autocontinue 2"):
        format_plan([MissionItem(0, 22, 4, z=1.5, autocontinue=2)])


# ---------------------------------------------------------------- errors name index and key


def _set(path: str, value: Any) -> dict[str, Any]:
    """The lab plan with the value at the dotted ``path`` (list indices as numbers)
    replaced (``value`` ``...`` deletes the key)."""
    plan = lab_json()
    *parents, last = path.split(".")
    node: Any = plan
    for part in parents:
        node = node[int(part)] if part.isdecimal() else node[part]
    key: Any = int(last) if last.isdecimal() else last
    if value is ...:
        del node[key]
    else:
        node[key] = value
    return plan


I0, I1, I2 = "mission.items[0]", "mission.items[1]", "mission.items[2]"
BAD_VALUES = [
    ("mission.items.2", {"type": "ComplexItem", "complexItemType": "survey"},
     f'{I2}: a ComplexItem ("survey")'),
    ("mission.items.1.type", "Waypoint", f'{I1}.type: must be "SimpleItem"'),
    ("mission.items.1.params.4", 95.0,
     f"{I1}.params[4] (x): latitude 95.0 degrees is beyond +-90"),
    ("mission.items.1.params.5", -180.5,
     f"{I1}.params[5] (y): longitude -180.5 degrees is beyond +-180"),
    ("mission.items.1.params.4", 2**63,
     f"{I1}.params[4] (x): 9.223372036854776e+18 does not fit MISSION_ITEM_INT's int32"),
    ("mission.items.2.params.4", 0.5, f"{I2}.params[4] (x): 0.5 must be a whole number"),
    ("mission.items.0.params.0", 3.4e39,
     f"{I0}.params[0] (p1): 3.4e+39 is beyond the float32 range"),
    ("mission.items.0.params.6", "1.5",
     f'{I0}.params[6] (z): must be a number or null, got "1.5"'),
    ("mission.items.0.params.3", True, f"{I0}.params[3] (p4): must be a number or null"),
    ("mission.items.0.params", [0, 0, 0, 0, 0, 0], f"{I0}.params: must be a list of 7"),
    ("mission.items.0.params", ..., f"{I0}: missing key 'params'"),
    ("mission.items.0.command", 2**63,
     f"{I0}.command: 9223372036854775808 is outside 0..65535"),
    ("mission.items.0.command", 16.5, f"{I0}.command: must be an integer, got 16.5"),
    ("mission.items.0.command", None, f"{I0}.command: must be an integer, got null"),
    ("mission.items.0.command", 1e300, f"{I0}.command: 1000000000000000052504760255204420248"),
    ("mission.items.0.frame", 99, f"{I0}.frame: 99 is not a MAV_FRAME"),
    ("mission.items.0.frame", -1, f"{I0}.frame: -1 is outside 0..255"),
    ("mission.items.0.autoContinue", 1, f"{I0}.autoContinue: must be true or false"),
    ("mission.items.3", 7, "mission.items[3]: must be a JSON object, got 7"),
    ("mission.items", [], "mission.items: no mission items; an empty upload would clear"),
    ("mission.items", {}, "mission.items: must be a list"),
    ("mission.items", ..., "mission: missing key 'items'"),
    ("mission.version", 1, "mission.version: 1 is outside 2..2"),
    ("mission", [], "mission: must be a JSON object"),
    ("fileType", "Mission", 'fileType: must be "Plan"'),
    ("version", 2, "version: 2 is outside 1..1"),
    ("geoFence.polygons", [{"inclusion": True, "polygon": [[47.3, 8.5]]}],
     "geoFence.polygons: 1 given: the vehicles have no geofence"),
    ("rallyPoints.points", [[47.3, 8.5, 10]], "rallyPoints.points: 1 given"),
]  # fmt: skip


@pytest.mark.parametrize(("path", "value", "words"), BAD_VALUES)
def test_a_bad_value_names_the_item_index_and_key(path: str, value: Any, words: str) -> None:
    text = json.dumps(_set(path, value))
    with pytest.raises(MissionFileError, match="^" + re.escape(f"bad.plan: {words}")):
        decode_plan(text, "bad.plan")


P2 = "mission.items[2].params[1] (p2)"
BAD_TEXTS = [
    (LAB_TEXT.replace("0.3,", "NaN,"), ": JSON: NaN is not JSON (QGC writes NaN as null)"),
    (LAB_TEXT.replace("0.3,", "-Infinity,"), ": JSON: -Infinity is not JSON"),
    (LAB_TEXT.replace("0.3,", "1e400,"), f": {P2}: inf is not finite"),
    (LAB_TEXT.replace("0.3,", "1" * 400 + ","),
     f": {P2}: {'1' * 37}... is beyond the float64 range"),
    (LAB_TEXT.replace("0.3,", "1" * 5000 + ","), ": JSON value: Exceeds the limit"),
    (LAB_TEXT.replace('"frame": 2,', '"frame": 2, "frame": 3,', 1),
     ": JSON: key 'frame' appears twice"),
    (LAB_TEXT.replace('"command": 178,', '"command": 178', 1),
     ":58: JSON syntax: Expecting ',' delimiter"),
    ("[" * 100_000, ": JSON nested too deeply"),
    ("[]", ": the file: must be a JSON object, got a list of 0"),
    ('{"fileType": "Plan", "version": 1, "mission": ' + "[" * 900 + "]" * 900 + "}",
     ": mission: must be a JSON object, got a list of 1"),
    ("", ":1: JSON syntax: Expecting value"),
]  # fmt: skip


@pytest.mark.parametrize(("text", "words"), BAD_TEXTS)
def test_a_bad_text_is_a_mission_file_error(text: str, words: str) -> None:
    with pytest.raises(MissionFileError, match="^" + re.escape("bad.plan" + words)):
        decode_plan(text, "bad.plan")


def test_a_whole_number_written_with_a_point_is_that_integer() -> None:
    """JSON has one number type: a generator that writes ``16.0`` means 16 (QGC reads
    command and frame with toInt)."""
    plan = _set("mission.items.1.command", 16.0)
    plan["mission"]["items"][1]["frame"] = 3.0
    plan["mission"]["version"] = 2.0
    assert dicts(decode_plan(json.dumps(plan))) == dicts(decode_plan(LAB_TEXT))


def test_more_items_than_the_vehicle_holds_are_refused() -> None:
    with pytest.raises(MissionFileError, match=r"mission\.items: 6 items, more than 5"):
        decode_plan(LAB_TEXT, "big.plan", max_items=5)
    assert len(decode_plan(LAB_TEXT, "six.plan", max_items=6)) == 6


def test_the_file_reader_limits_size_and_encoding(tmp_path: Path) -> None:
    big = tmp_path / "big.plan"
    big.write_bytes(b" " * (PLAN_BASE_BYTES + PLAN_BYTES_PER_ITEM * 3 + 1))
    with pytest.raises(MissionFileError, match=r"big\.plan: larger than \d+ bytes"):
        read_plan(big, max_items=3)
    binary = tmp_path / "binary.plan"
    binary.write_bytes(b"{\xff}")
    with pytest.raises(MissionFileError, match=r"binary\.plan: not UTF-8 text \(byte 1\)"):
        load_mission_file(binary)
    with pytest.raises(MissionFileError, match=r"missing\.plan: cannot read"):
        load_mission_file(tmp_path / "missing.plan")
    bom = tmp_path / "bom.plan"  # a Windows editor's byte order mark is not an error
    items = [takeoff_item(0, 1.5, dialect.MAV_FRAME_LOCAL_ENU)]
    bom.write_bytes(b"\xef\xbb\xbf" + format_plan(items).encode())
    assert dicts(read_plan(bom)) == dicts(items)


# ---------------------------------------------------------------- WPL global frames


def test_wpl_global_frames_are_degrees_for_every_command() -> None:
    waypoint = MissionItem(0, 16, dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 0, NAN,
                           473977600, 85455940, 1.5)  # fmt: skip
    orbit = MissionItem(1, dialect.MAV_CMD_NAV_FORMATION_ORBIT, dialect.MAV_FRAME_GLOBAL_INT,
                        3, 2, 0, 0.5, 473977420, 85455940, 489.5)  # fmt: skip
    lines = format_wpl([waypoint, orbit]).splitlines()
    assert lines[1].split("\t")[8:10] == ["47.3977600", "8.5455940"]
    assert lines[2].split("\t")[8:10] == ["47.3977420", "8.5455940"]  # not the raw integer
    for item, line in zip((waypoint, orbit), lines[1:], strict=True):
        text = "QGC WPL 110\n" + line.replace(f"{item.seq}\t", "0\t", 1) + "\n"
        if item_problem(item.with_seq(0)) is None:  # the FC's rules decide, as for a .plan
            assert dicts(parse_wpl(text, "g.waypoints")) == dicts([item.with_seq(0)])
        else:
            with pytest.raises(MissionFileError, match=r"^g\.waypoints:2: item 0: "):
                parse_wpl(text, "g.waypoints")


@pytest.mark.parametrize(
    ("x", "y", "words"),
    [
        ("91", "8.5", r"g\.waypoints:2: x: latitude 91\.0 degrees is beyond \+-90"),
        ("47.3", "-181", r"g\.waypoints:2: y: longitude -181\.0 degrees is beyond \+-180"),
        ("1e300", "8.5", r"g\.waypoints:2: x: 1e\+300 does not fit"),
    ],
)
def test_wpl_global_coordinates_outside_the_earth_are_refused(x: str, y: str, words: str) -> None:
    text = f"QGC WPL 110\n0\t1\t3\t16\t0\t0\t0\t0\t{x}\t{y}\t1.5\t1\n"
    with pytest.raises(MissionFileError, match=words):
        parse_wpl(text, "g.waypoints")


def test_wpl_local_x_that_overflows_when_scaled_is_an_error_not_a_crash() -> None:
    """1e302 m * 1e7 (MAVProxy's scaling of a positional command) is inf: refused by line
    (it used to raise OverflowError)."""
    text = "QGC WPL 110\n0\t0\t1\t21\tnan\tnan\tnan\tnan\t0\t1E302\tnan\t0\n"
    with pytest.raises(MissionFileError, match=r"^g\.waypoints:2: y '1E302' does not fit"):
        parse_wpl(text, "g.waypoints")


def test_the_web_views_upload_takes_a_plan() -> None:
    from gcs.web.controls import mission_from_upload

    items = FormationMission(Ellipse(0.0, 0.0, 3.0, 2.0, 0.0), 1.5, 0.5).to_items(2)
    got = mission_from_upload("some/dir/v2.plan", format_plan(items).encode())
    assert dicts(got) == dicts(items)
    bad = format_plan(items).replace('"autoContinue": true', '"autoContinue": "yes"', 1)
    with pytest.raises(MissionFileError, match=r"^v2\.plan: mission\.items\[0\]\.autoContinue"):
        mission_from_upload("v2.plan", bad.encode())
