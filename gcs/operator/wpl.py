"""QGC WPL 110 mission files (the plain-text format of MAVProxy and Mission Planner).

::

    QGC WPL 110
    <seq> <current> <frame> <command> <p1> <p2> <p3> <p4> <x> <y> <z> <autocontinue>

one item per line, fields separated by tabs (any whitespace is read), ``#`` starts a
comment line. In the global frames (0, 3, 5, 6, 10, 11) x and y are latitude and
longitude in degrees for every command (``mission_frames.location_to_int``: within +-90 /
+-180, or INT32_MAX / 1e7 = "not given"). In the other frames they are written the way
MAVProxy writes and reads them, so that a file goes through ``wp load`` / ``wp save``
unchanged: for commands that MAVLink's common set marks as positional (NAV_WAYPOINT,
NAV_TAKEOFF, NAV_LAND, ...) the column is the MISSION_ITEM_INT integer / 1e7; for the
formation commands (ORBIT, SLOT, unknown to other tools) and the other commands it is the
MISSION_ITEM_INT integer itself, i.e. local-frame metres * 1e4 (an ORBIT centre 0.5 m north
is written 5000). Every item is checked as it is read (``mission_limits.item_problem``:
the FC's own validation and the wire's field types); errors name the file and line
(:class:`MissionFileError`). A file without items is refused (an empty upload would clear
the vehicles' missions), and so is one with more items than the vehicle holds: the reader
stops at item ``max_items + 1`` (default 500, this project's FCs), reading line by line.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

from firmware_model.mavlink import dialect
from firmware_model.mission import MissionItem
from gcs.operator.mission_frames import DEGREE_XY_FRAMES, location_to_int
from gcs.operator.mission_limits import MISSION_CAPACITY, item_problem
from gcs.operator.text_lines import file_lines, text_lines

HEADER = "QGC WPL 110"
INT32_MAX = 2**31 - 1
"""x = y = INT32_MAX: the vehicle's current position (firmware_model.mission.HERE)."""
_SIX_DECIMALS = 10
"""One step of a 6-decimal degree column ("%f") in units of 1e-7: INT32_MAX / 1e7 =
214.7483647 comes back as 214.748365, 3 units above INT32_MAX."""
LOCATION_SCALE = 1e7
POSITIONAL_COMMANDS = frozenset(
    c
    for c, entry in dialect.enums["MAV_CMD"].items()
    if getattr(entry, "has_location", False)
    and c not in (dialect.MAV_CMD_NAV_FORMATION_ORBIT, dialect.MAV_CMD_DO_FORMATION_SLOT)
)
"""Commands whose x/y other tools scale by 1e7 (common.xml's hasLocation)."""


class MissionFileError(ValueError):
    """A mission file that cannot be used; the message starts with ``file:line:`` (a
    .plan: ``file:`` and the key, ``mission.items[3].params[4] (x)``)."""


def _in_degrees_e7(command: int, frame: int) -> bool:
    """Whether the x/y columns are the MISSION_ITEM_INT integer / 1e7 (else the integer)."""
    return frame in DEGREE_XY_FRAMES or command in POSITIONAL_COMMANDS


def _column(value: int, command: int, frame: int) -> str:
    if _in_degrees_e7(command, frame):
        return f"{value / LOCATION_SCALE:.7f}"
    return str(int(value))


def _number(value: float) -> str:
    if math.isnan(value):
        return "nan"
    return f"{value:.9g}"


def format_wpl(items: Sequence[MissionItem]) -> str:
    """The text of a QGC WPL 110 file for ``items`` (seq 0 marked current)."""
    lines = [HEADER]
    for i, item in enumerate(items):
        fields = [
            str(i),
            "1" if i == 0 else "0",
            str(item.frame),
            str(item.command),
            *(_number(getattr(item, f"param{k}")) for k in range(1, 5)),
            _column(item.x, item.command, item.frame),
            _column(item.y, item.command, item.frame),
            _number(item.z),
            str(item.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def write_wpl(path: Path | str, items: Sequence[MissionItem]) -> None:
    """Write ``items`` as a QGC WPL 110 file."""
    Path(path).write_text(format_wpl(items))


def _to_int(text: str, command: int, frame: int, where: str, axis: int) -> int:
    name = "xy"[axis]
    try:
        value = float(text)
    except ValueError:
        raise MissionFileError(f"{where}: {name} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise MissionFileError(f"{where}: {name} {text!r} must be finite")
    if frame in DEGREE_XY_FRAMES:
        try:
            return location_to_int(value, frame, axis)
        except ValueError as exc:
            raise MissionFileError(f"{where}: {name}: {exc}") from None
    if command in POSITIONAL_COMMANDS:
        value *= LOCATION_SCALE  # (1e302 * 1e7 is inf: no integer)
    scaled = round(value) if math.isfinite(value) else None
    if (
        scaled is not None
        and command in POSITIONAL_COMMANDS
        and 0 <= scaled - INT32_MAX <= _SIX_DECIMALS
    ):
        scaled = INT32_MAX  # "here" (214.7483647) as MAVProxy's "%f" writes it: 214.748365
    if scaled is None or not -(2**31) <= scaled < 2**31:
        raise MissionFileError(f"{where}: {name} {text!r} does not fit MISSION_ITEM_INT")
    return scaled


def parse_wpl(
    text: str, source: str = "<mission>", max_items: int = MISSION_CAPACITY
) -> list[MissionItem]:
    """Items of a QGC WPL 110 text; MissionFileError naming ``source:line`` otherwise."""
    return _parse_lines(text_lines(text), source, max_items)


def read_wpl(path: Path | str, max_items: int = MISSION_CAPACITY) -> list[MissionItem]:
    """Items of a QGC WPL 110 file (MissionFileError naming the file and line), read line
    by line: it stops at the first of ``max_items + 1`` items (the vehicle's capacity)."""
    return _parse_lines(file_lines(path, MissionFileError), str(path), max_items)


def _parse_lines(
    lines: Iterable[tuple[int, str]], source: str, max_items: int
) -> list[MissionItem]:
    header_line = None
    items: list[MissionItem] = []
    for number, line in lines:
        stripped = line.strip()
        if header_line is None:
            if not stripped:
                continue
            if stripped != HEADER:
                raise MissionFileError(
                    f"{source}:{number}: expected the header {HEADER!r}, got {stripped[:40]!r}"
                )
            header_line = number
            continue
        if not stripped or stripped.startswith("#"):
            continue
        if len(items) == max_items:
            raise MissionFileError(
                f"{source}:{number}: more than {max_items} items (the vehicle's capacity); "
                "nothing is sent"
            )
        items.append(_item(stripped, f"{source}:{number}", len(items)))
    if header_line is None:
        raise MissionFileError(f"{source}:1: empty file (expected the header {HEADER!r})")
    if not items:
        raise MissionFileError(
            f"{source}:{header_line}: no mission items after the header; an empty upload "
            "would clear the vehicles' missions (use formation mission clear for that)"
        )
    return items


def _item(text: str, where: str, expected_seq: int) -> MissionItem:
    fields = text.split()
    if len(fields) != 12:
        raise MissionFileError(f"{where}: expected 12 fields, got {len(fields)}")
    try:
        seq, _current, frame, command = (int(f) for f in fields[:4])
        autocontinue = int(fields[11])
    except ValueError:
        raise MissionFileError(
            f"{where}: seq, current, frame, command and autocontinue must be integers"
        ) from None
    if seq != expected_seq:
        raise MissionFileError(f"{where}: seq {seq}, expected {expected_seq}")
    try:
        params = [float(f) for f in fields[4:8]]
        z = float(fields[10])
    except ValueError:
        raise MissionFileError(f"{where}: param1-4 and z must be numbers") from None
    item = MissionItem(
        seq,
        command,
        frame,
        params[0],
        params[1],
        params[2],
        params[3],
        x=_to_int(fields[8], command, frame, where, 0),
        y=_to_int(fields[9], command, frame, where, 1),
        z=z,
        autocontinue=autocontinue,
    )
    problem = item_problem(item)
    if problem is not None:
        raise MissionFileError(f"{where}: item {seq}: {problem}")
    return item
