"""QGroundControl .plan files (JSON): read into mission items, written from them.

The format is QGC's (``PlanMasterController``, ``MissionController``, ``MissionItem``):
top level ``fileType`` "Plan", ``version`` 1, ``mission``, ``geoFence``, ``rallyPoints``;
``mission`` has ``version`` 2, ``plannedHomePosition`` [lat, lon, alt AMSL],
``firmwareType``, ``vehicleType`` and ``items``. Each item is a ``SimpleItem``: ``command``,
``frame``, ``autoContinue`` (true/false) and ``params`` [p1, p2, p3, p4, x, y, z], the
floats of MISSION_ITEM (x/y in degrees in the global frames, metres in the local frames,
JSON ``null`` = NaN). Item ``i`` is mission item ``seq`` i (QGC sends the planned home only
to ArduPilot). The reader converts x/y to MISSION_ITEM_INT's integers
(``mission_frames.location_to_int``; ``null`` x/y = INT32_MAX, MAVLink's "not given"),
checks every item against the FC's own rules (``mission_limits.item_problem``) and names
the item index and the key of anything wrong (:class:`MissionFileError`). ``ComplexItem``\\ s
(survey, corridor scan, structure scan: patterns QGC expands when it uploads) and a
non-empty geofence or rally point list are refused: the vehicles fly mission items only,
and nothing of a file is dropped silently. Editor-only keys (``doJumpId``, ``Altitude``,
``AltitudeMode``, ``AMSLAltAboveTerrain``, ``cruiseSpeed``, ...) are not read: ``params``
is what QGC itself uploads. The writer emits what QGC 4 writes (4-space indent, sorted
keys), with ``Altitude`` / ``AltitudeMode`` for located items in global frames so that QGC's
editor shows them.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from firmware_model.geodesy import GeodeticOrigin
from firmware_model.mavlink import dialect
from firmware_model.mission import RELATIVE_ALT_FRAMES, MissionItem
from gcs.operator.mission_frames import (
    DEGREE_XY_FRAMES,
    INT32_MAX,
    MAV_FRAMES,
    TERRAIN_FRAMES,
    int_to_location,
    location_to_int,
)
from gcs.operator.mission_limits import MISSION_CAPACITY, item_problem
from gcs.operator.wpl import MissionFileError

PLAN_SUFFIX = ".plan"
PLAN_FILE_VERSION = 1
MISSION_VERSION = 2
FENCE_RALLY_VERSION = 2
PLAN_BASE_BYTES = 64 * 1024
PLAN_BYTES_PER_ITEM = 2048
"""A .plan larger than PLAN_BASE_BYTES + PLAN_BYTES_PER_ITEM * max_items is refused unread
(QGC writes a SimpleItem in ~400 bytes)."""
FLOAT32_MAX = 3.4028234663852886e38
LOCATED_COMMANDS = frozenset(
    c for c, entry in dialect.enums["MAV_CMD"].items() if getattr(entry, "has_location", False)
)
"""Commands with a location (common.xml's hasLocation): QGC shows their altitude."""
QGC_ALTITUDE_RELATIVE, QGC_ALTITUDE_ABSOLUTE, QGC_ALTITUDE_TERRAIN = 1, 2, 4
"""QGC's ``AltitudeMode`` values (QGroundControlQmlGlobal::AltMode) by frame."""
LAB_HOME = GeodeticOrigin()
"""The planned home written by default: the lab's geodetic origin (PX4 SITL's home)."""
_PARAM_NAMES = ("p1", "p2", "p3", "p4", "x", "y", "z")


class _PlanError(ValueError):
    """A value of the file that is wrong: ``key`` names where, ``problem`` what."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")


def _shown(value: Any) -> str:
    """A short rendering of a JSON value for an error message (a list or an object by its
    size only: rendering a deeply nested one could exhaust the recursion limit)."""
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return f"an object of {len(value)} keys"
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    text = repr(value) if number else json.dumps(value)  # (true, null, "text")
    return text if len(text) <= 40 else text[:37] + "..."


def _refuse_constant(name: str) -> float:
    raise _PlanError("JSON", f"{name} is not JSON (QGC writes NaN as null)")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _PlanError("JSON", f"key {key[:40]!r} appears twice in one object")
        out[key] = value
    return out


def _load_json(text: str, source: str) -> Any:
    try:
        return json.loads(text, parse_constant=_refuse_constant, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{source}:{exc.lineno}: JSON syntax: {exc.msg}") from None
    except _PlanError as exc:
        raise MissionFileError(f"{source}: {exc}") from None
    except RecursionError:
        raise MissionFileError(f"{source}: JSON nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise MissionFileError(f"{source}: JSON value: {exc}") from None


def _object(data: Any, key: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise _PlanError(key, f"must be a JSON object, got {_shown(data)}")
    return data


def _member(data: dict[str, Any], name: str, key: str) -> Any:
    if name not in data:
        raise _PlanError(key, f"missing key {name!r}")
    return data[name]


def _integer(value: Any, key: str, low: int, high: int) -> int:
    """A JSON integer (JSON has one number type: 16.0 is 16, 16.5 is refused)."""
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise _PlanError(key, f"must be an integer, got {_shown(value)}")
    if not low <= value <= high:
        raise _PlanError(key, f"{_shown(value)} is outside {low}..{high}")
    return value


def _number(value: Any, key: str) -> float:
    """A finite JSON number as a float (not null: the caller decides what null means)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _PlanError(key, f"must be a number or null, got {_shown(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise _PlanError(key, f"{_shown(value)} is beyond the float64 range") from None
    if not math.isfinite(number):
        raise _PlanError(key, f"{_shown(value)} is not finite (a number, or null for NaN)")
    return number


def _float32(value: Any, key: str) -> float:
    """params p1-p4 and z: null = NaN, else a finite float32."""
    if value is None:
        return math.nan
    number = _number(value, key)
    if abs(number) > FLOAT32_MAX:
        raise _PlanError(key, f"{_shown(value)} is beyond the float32 range (+-3.4028235e38)")
    return number


def _location(value: Any, frame: int, axis: int, key: str) -> int:
    """params x/y: null = INT32_MAX ("not given"), else the MISSION_ITEM_INT integer."""
    if value is None:
        return INT32_MAX
    try:
        return location_to_int(_number(value, key), frame, axis)
    except _PlanError:
        raise
    except ValueError as exc:
        raise _PlanError(key, str(exc)) from None


def _check_versions(plan: dict[str, Any]) -> dict[str, Any]:
    file_type = _member(plan, "fileType", "fileType")
    if file_type != "Plan":
        raise _PlanError("fileType", f'must be "Plan" (a QGC plan file), got {_shown(file_type)}')
    _integer(_member(plan, "version", "version"), "version", PLAN_FILE_VERSION, PLAN_FILE_VERSION)
    for name, lists in (("geoFence", ("circles", "polygons")), ("rallyPoints", ("points",))):
        if name not in plan:
            continue
        section = _object(plan[name], name)
        for entry in lists:
            content = section.get(entry, [])
            if not isinstance(content, list):
                raise _PlanError(f"{name}.{entry}", f"must be a list, got {_shown(content)}")
            if content:
                raise _PlanError(
                    f"{name}.{entry}",
                    f"{len(content)} given: the vehicles have no geofence or rally points "
                    "(only the mission would be uploaded); remove them",
                )
    mission = _object(_member(plan, "mission", "mission"), "mission")
    _integer(
        _member(mission, "version", "mission"), "mission.version", MISSION_VERSION, MISSION_VERSION
    )
    return mission


def _item(data: Any, seq: int, key: str) -> MissionItem:
    item = _object(data, key)
    kind = _member(item, "type", key)
    if kind == "ComplexItem":
        pattern = item.get("complexItemType", "?")
        raise _PlanError(
            key,
            f"a ComplexItem ({_shown(pattern)}): QGC expands survey, corridor and structure "
            "scan patterns into waypoints only when it uploads them; plan with simple items",
        )
    if kind != "SimpleItem":
        raise _PlanError(f"{key}.type", f'must be "SimpleItem", got {_shown(kind)}')
    command = _integer(_member(item, "command", key), f"{key}.command", 0, 0xFFFF)
    frame = _integer(_member(item, "frame", key), f"{key}.frame", 0, 0xFF)
    if frame not in MAV_FRAMES:
        raise _PlanError(f"{key}.frame", f"{frame} is not a MAV_FRAME (0-21)")
    auto = _member(item, "autoContinue", key)
    if not isinstance(auto, bool):
        raise _PlanError(f"{key}.autoContinue", f"must be true or false, got {_shown(auto)}")
    params = _member(item, "params", key)
    if not isinstance(params, list) or len(params) != 7:
        raise _PlanError(f"{key}.params", "must be a list of 7 values [p1, p2, p3, p4, x, y, z]")
    where = [f"{key}.params[{k}] ({name})" for k, name in enumerate(_PARAM_NAMES)]
    p1, p2, p3, p4 = (_float32(params[k], where[k]) for k in range(4))
    return MissionItem(
        seq,
        command,
        frame,
        p1,
        p2,
        p3,
        p4,
        x=_location(params[4], frame, 0, where[4]),
        y=_location(params[5], frame, 1, where[5]),
        z=_float32(params[6], where[6]),
        autocontinue=int(auto),
    )


def decode_plan(
    text: str, source: str = "<mission>", max_items: int = MISSION_CAPACITY
) -> list[MissionItem]:
    """The mission items of a .plan text as the file states them: the format, the value
    types and the MISSION_ITEM_INT ranges checked, not yet the FC's rules (that is
    :func:`parse_plan`). MissionFileError naming ``source`` and the key otherwise."""
    plan = _load_json(text, source)
    try:
        mission = _check_versions(_object(plan, "the file"))
        items = _member(mission, "items", "mission")
        if not isinstance(items, list):
            raise _PlanError("mission.items", f"must be a list, got {_shown(items)}")
        if not items:
            raise _PlanError(
                "mission.items",
                "no mission items; an empty upload would clear the vehicles' missions "
                "(use formation mission clear for that)",
            )
        if len(items) > max_items:
            raise _PlanError(
                "mission.items",
                f"{len(items)} items, more than {max_items} (the vehicle's capacity); "
                "nothing is sent",
            )
        return [_item(data, seq, f"mission.items[{seq}]") for seq, data in enumerate(items)]
    except _PlanError as exc:
        raise MissionFileError(f"{source}: {exc}") from None


def parse_plan(
    text: str, source: str = "<mission>", max_items: int = MISSION_CAPACITY
) -> list[MissionItem]:
    """The items of a .plan text, each checked as the FC checks it (``item_problem``);
    MissionFileError naming ``source``, the item index and the key otherwise."""
    items = decode_plan(text, source, max_items)
    for item in items:
        problem = item_problem(item)
        if problem is not None:
            raise MissionFileError(
                f"{source}: mission.items[{item.seq}] (command {item.command}, frame "
                f"{item.frame}): {problem}"
            )
    return items


def read_plan(path: Path | str, max_items: int = MISSION_CAPACITY) -> list[MissionItem]:
    """The items of a .plan file (:func:`parse_plan`); a file over
    PLAN_BASE_BYTES + PLAN_BYTES_PER_ITEM * max_items bytes is refused unread."""
    path = Path(path)
    limit = PLAN_BASE_BYTES + PLAN_BYTES_PER_ITEM * max_items
    try:
        with open(path, "rb") as handle:
            raw = handle.read(limit + 1)
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > limit:
        raise MissionFileError(
            f"{path}: larger than {limit} bytes: not a plan of at most {max_items} items"
        )
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    return parse_plan(text, str(path), max_items)


def _value(number: float) -> float | None:
    return None if math.isnan(number) else number


def _simple_item(item: MissionItem, index: int) -> dict[str, Any]:
    if item.autocontinue not in (0, 1):
        raise ValueError(f"item {index}: autocontinue {item.autocontinue} is not 0 or 1")
    xy = [
        None if raw == INT32_MAX else int_to_location(raw, item.frame) for raw in (item.x, item.y)
    ]
    out: dict[str, Any] = {
        "autoContinue": bool(item.autocontinue),
        "command": item.command,
        "doJumpId": index + 1,
        "frame": item.frame,
        "params": [*(_value(getattr(item, f"param{k}")) for k in range(1, 5)), *xy, _value(item.z)],
        "type": "SimpleItem",
    }
    if item.command in LOCATED_COMMANDS and item.frame in DEGREE_XY_FRAMES:
        if item.frame in RELATIVE_ALT_FRAMES:
            mode = QGC_ALTITUDE_RELATIVE
        elif item.frame in TERRAIN_FRAMES:
            mode = QGC_ALTITUDE_TERRAIN
        else:
            mode = QGC_ALTITUDE_ABSOLUTE
        out.update(AMSLAltAboveTerrain=None, Altitude=_value(item.z), AltitudeMode=mode)
    return out


def format_plan(items: Sequence[MissionItem], home: GeodeticOrigin = LAB_HOME) -> str:
    """The .plan text of ``items`` (item i as seq i), planned home ``home``: read back by
    :func:`decode_plan` into the same items, and by QGroundControl."""
    plan = {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": FENCE_RALLY_VERSION},
        "groundStation": "formation-sitl",
        "mission": {
            "firmwareType": dialect.MAV_AUTOPILOT_GENERIC,
            "items": [_simple_item(item, k) for k, item in enumerate(items)],
            "plannedHomePosition": [home.latitude_deg, home.longitude_deg, home.altitude_m],
            "vehicleType": dialect.MAV_TYPE_QUADROTOR,
            "version": MISSION_VERSION,
        },
        "rallyPoints": {"points": [], "version": FENCE_RALLY_VERSION},
        "version": PLAN_FILE_VERSION,
    }
    return json.dumps(plan, indent=4, sort_keys=True, allow_nan=False) + "\n"


def write_plan(
    path: Path | str, items: Sequence[MissionItem], home: GeodeticOrigin = LAB_HOME
) -> None:
    """Write ``items`` as a .plan file (:func:`format_plan`)."""
    Path(path).write_text(format_plan(items, home))
