"""QGC WPL 110 mission files (the plain-text format of MAVProxy and Mission Planner).

::

    QGC WPL 110
    <seq> <current> <frame> <command> <p1> <p2> <p3> <p4> <x> <y> <z> <autocontinue>

one item per line, fields separated by tabs (any whitespace is read), ``#`` starts a
comment line. x and y are written the way MAVProxy writes and reads them, so that a file
goes through ``wp load`` / ``wp save`` unchanged: for commands that MAVLink's common set
marks as positional (here NAV_TAKEOFF and NAV_LAND) the column is the MISSION_ITEM_INT
integer / 1e7; for the formation commands (ORBIT, SLOT, unknown to other tools) it is the
MISSION_ITEM_INT integer itself, i.e. local-frame metres * 1e4 (an ORBIT centre 0.5 m north
is written 5000). Every item is checked with ``firmware_model.mission.validate_item``;
errors name the file and line (:class:`MissionFileError`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from firmware_model.mavlink import dialect
from firmware_model.mission import MissionItem, validate_item

HEADER = "QGC WPL 110"
LOCATION_SCALE = 1e7
POSITIONAL_COMMANDS = frozenset(
    c
    for c, entry in dialect.enums["MAV_CMD"].items()
    if getattr(entry, "has_location", False)
    and c not in (dialect.MAV_CMD_NAV_FORMATION_ORBIT, dialect.MAV_CMD_DO_FORMATION_SLOT)
)
"""Commands whose x/y other tools scale by 1e7 (common.xml's hasLocation)."""


class MissionFileError(ValueError):
    """A mission file that cannot be used; the message starts with ``file:line:``."""


def _column(value: int, command: int) -> str:
    if command in POSITIONAL_COMMANDS:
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
            _column(item.x, item.command),
            _column(item.y, item.command),
            _number(item.z),
            str(item.autocontinue),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def write_wpl(path: Path | str, items: Sequence[MissionItem]) -> None:
    """Write ``items`` as a QGC WPL 110 file."""
    Path(path).write_text(format_wpl(items))


def _to_int(text: str, command: int, where: str, name: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise MissionFileError(f"{where}: {name} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise MissionFileError(f"{where}: {name} {text!r} must be finite")
    if command in POSITIONAL_COMMANDS:
        value *= LOCATION_SCALE
    scaled = round(value)
    if not -(2**31) <= scaled < 2**31:
        raise MissionFileError(f"{where}: {name} {text!r} does not fit MISSION_ITEM_INT")
    return scaled


def parse_wpl(text: str, source: str = "<mission>") -> list[MissionItem]:
    """Items of a QGC WPL 110 text; MissionFileError naming ``source:line`` otherwise."""
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise MissionFileError(f"{source}:1: empty file (expected the header {HEADER!r})")
    if lines[first].strip() != HEADER:
        raise MissionFileError(
            f"{source}:{first + 1}: expected the header {HEADER!r}, got {lines[first].strip()!r}"
        )
    items: list[MissionItem] = []
    for number, line in enumerate(lines[first + 1 :], start=first + 2):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        where = f"{source}:{number}"
        fields = stripped.split()
        if len(fields) != 12:
            raise MissionFileError(f"{where}: expected 12 fields, got {len(fields)}")
        try:
            seq, _current, frame, command = (int(f) for f in fields[:4])
            autocontinue = int(fields[11])
        except ValueError:
            raise MissionFileError(
                f"{where}: seq, current, frame, command and autocontinue must be integers"
            ) from None
        if seq != len(items):
            raise MissionFileError(f"{where}: seq {seq}, expected {len(items)}")
        try:
            params = [float(f) for f in fields[4:8]]
            z = float(fields[10])
        except ValueError:
            raise MissionFileError(f"{where}: param1-4 and z must be numbers") from None
        item = MissionItem(
            seq,
            command,
            frame,
            *params,
            x=_to_int(fields[8], command, where, "x"),
            y=_to_int(fields[9], command, where, "y"),
            z=z,
            autocontinue=autocontinue,
        )
        check = validate_item(item)
        if not check.ok:
            raise MissionFileError(f"{where}: item {seq}: {check.reason}")
        items.append(item)
    return items


def read_wpl(path: Path | str) -> list[MissionItem]:
    """Items of a QGC WPL 110 file (MissionFileError naming the file and line)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{path}: cannot read: {exc}") from None
    return parse_wpl(text, str(path))
