"""The formation mission: an ellipse, altitude, speed, lanes, slots, failsafe action.

:class:`FormationMission` turns into each vehicle's items (``to_items(sysid)``), the
formation mission of docs/protocol.md section 5.3::

    0  MAV_CMD_NAV_TAKEOFF          to altitude_m
    1  MAV_CMD_DO_FORMATION_SLOT    lane, slot, direction, failsafe action
    2  MAV_CMD_NAV_FORMATION_ORBIT  the ellipse, speed, altitude_m
    3  MAV_CMD_NAV_LAND             (if ``land``)

Lanes and slots are per system id; vehicles without an entry get the SITL lab scenario's
(by role in a group of five: leader lane 0 / slot 0, F1-F4 lanes 0, 0.5, 0, 0.5 m and slots
-0.5, -0.5, -1.0, -1.0 m), so a mission with only the ellipse, altitude and speed is
complete for the whole fleet. With ``assign_slots`` the operator API permutes each group's
follower places on upload to the minimum arc travel from where the vehicles are
(:meth:`FormationMission.with_assigned_places`). The TOML file (``.toml``) holds the same
fields at the top level plus ``[lanes_m]`` / ``[slots_m]`` tables keyed by system id; errors
name the file and the line of the offending key. :func:`load_mission_file` reads this, a
QGC WPL 110 file (``.waypoints``, ``.txt``, ``.mission``, ``.wpl``) or a QGroundControl
``.plan`` (``gcs.operator.plan``); :func:`parse_mission_text` the same from text (the web
view's upload).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from firmware_model.assignment import assign_places
from firmware_model.config import (
    ConfigError,
    construct,
    convert,
    from_table,
    integer,
    join,
    number,
    parse_toml,
)
from firmware_model.config import table as config_table
from firmware_model.ellipse import Ellipse
from firmware_model.mission import (
    FRAME_LOCAL_NED,
    MAX_ALTITUDE_M,
    MissionItem,
    land_item,
    orbit_item,
    slot_item,
    takeoff_item,
    validate_mission,
)
from firmware_model.params import CONTROL_PARAM_BY_NAME
from gcs.operator.mission_limits import MISSION_CAPACITY
from gcs.operator.plan import PLAN_SUFFIX, parse_plan, read_plan
from gcs.operator.wpl import MissionFileError, parse_wpl, read_wpl

GROUP = 5
LAB_LANES_M = (0.0, 0.0, 0.5, 0.0, 0.5)
"""The lab scenario's lane s_d by role (leader, F1-F4)."""
LAB_SLOTS_M = (0.0, -0.5, -0.5, -1.0, -1.0)
"""The lab scenario's arc slot p_i by role (leader, F1-F4)."""
FAILSAFE_ACTIONS = {"continue": 0, "hold": 1, "land": 2}
WPL_SUFFIXES = (".waypoints", ".txt", ".mission", ".wpl")
ELLIPSE_KEYS = ("center_x_m", "center_y_m", "semi_major_m", "semi_minor_m", "rotation_rad")
"""The ellipse's keys, at the top level of a mission file (its height: ``altitude_m``)."""
MAX_TOML_BYTES = 1_000_000
"""A formation mission file is a few hundred bytes; a larger file is refused unread."""


def failsafe_number(action: str | int) -> int:
    """0/1/2 or continue/hold/land -> 0/1/2 (ValueError otherwise)."""
    if isinstance(action, str) and action.strip().lower() in FAILSAFE_ACTIONS:
        return FAILSAFE_ACTIONS[action.strip().lower()]
    if not isinstance(action, bool) and isinstance(action, int) and action in (0, 1, 2):
        return action
    raise ValueError(f"failsafe_action {action!r}: use continue, hold or land (0, 1, 2)")


@dataclass(frozen=True)
class FormationMission:
    """What the operator plans; every field is checked on construction (ValueError)."""

    ellipse: Ellipse
    """The ellipse, inside the FC's envelope (``firmware_model.ellipse.ENVELOPE``: centre
    within 10 km, semi-axes in [0.1, 10000] m, rotation in [-2 pi, 2 pi]); its plane's
    height is ``altitude_m``."""
    altitude_m: float
    """Take-off and flight altitude above the hall origin, m, positive up."""
    speed_mps: float
    """Leader speed u0 (0 = keep the vehicle's FORM_U0)."""
    lanes_m: Mapping[int, float] = field(default_factory=dict)
    """Lane offset s_d by system id (missing: lab default by role)."""
    slots_m: Mapping[int, float] = field(default_factory=dict)
    """Arc slot p_i by system id, negative = behind the leader (missing: lab default)."""
    direction: int = -1
    """Direction of travel: -1 clockwise, +1 counter-clockwise."""
    failsafe_action: int | str = "hold"
    """continue / hold / land (0 / 1 / 2), the FC's action on ellipse or GCS loss."""
    land: bool = True
    """End the mission with a NAV_LAND item."""
    assign_slots: bool = False
    """On upload, give each group's followers the places (lane, slot) that minimise their
    total arc travel from where they are (``firmware_model.assignment``)."""

    def __post_init__(self) -> None:
        if not isinstance(self.ellipse, Ellipse):
            raise ConfigError("ellipse", f"must be an Ellipse, got {self.ellipse!r}")
        alt = number(self.altitude_m, "altitude_m")
        if not 0 < alt <= MAX_ALTITUDE_M:
            raise ConfigError(
                "altitude_m", f"must be in (0, {MAX_ALTITUDE_M:g}] m (positive up), got {alt:g}"
            )
        object.__setattr__(self, "altitude_m", alt)
        e = self.ellipse
        checked = Ellipse.checked(*e.values(), alt)  # (the plane's height: the altitude)
        object.__setattr__(self, "ellipse", checked)
        speed = number(self.speed_mps, "speed_mps")
        if speed != 0:
            try:
                CONTROL_PARAM_BY_NAME["FORM_U0"].validate(speed)
            except ValueError as exc:
                raise ConfigError("speed_mps", f"{exc} (or 0 = keep FORM_U0)") from None
        object.__setattr__(self, "speed_mps", speed)
        if isinstance(self.direction, bool) or self.direction not in (-1, 1):
            raise ConfigError("direction", f"must be -1 (clockwise) or +1, got {self.direction!r}")
        try:
            action = failsafe_number(self.failsafe_action)
        except ValueError as exc:
            raise ConfigError("failsafe_action", str(exc)) from None
        object.__setattr__(self, "failsafe_action", action)
        for name in ("land", "assign_slots"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(name, f"must be true or false, got {getattr(self, name)!r}")
        for table, param in (("lanes_m", "FORM_LANE"), ("slots_m", "FORM_SLOT")):
            checked_values = {}
            for sysid, value in dict(getattr(self, table)).items():
                if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 254:
                    raise ConfigError(f"{table}.{sysid}", "not a system id 1-254")
                where = f"{table}.{sysid}"
                try:
                    checked_values[sysid] = CONTROL_PARAM_BY_NAME[param].validate(
                        number(value, where)
                    )
                except ConfigError:
                    raise
                except ValueError as exc:
                    raise ConfigError(where, str(exc)) from None
            object.__setattr__(self, table, checked_values)

    def lane_m(self, sysid: int) -> float:
        """Lane of ``sysid`` (the lab default by role when not given)."""
        return self.lanes_m.get(sysid, LAB_LANES_M[(sysid - 1) % GROUP])

    def slot_m(self, sysid: int) -> float:
        """Arc slot of ``sysid`` (the lab default by role when not given)."""
        return self.slots_m.get(sysid, LAB_SLOTS_M[(sysid - 1) % GROUP])

    def with_assigned_places(
        self, positions: Mapping[int, tuple[float, float]]
    ) -> FormationMission:
        """The mission with each group's followers given the places that minimise their arc
        travel from ``positions`` (sysid -> world x, y; the vehicles to upload to, leaders
        included). The places are the mission's own (given or lab default by role); the
        leader of each group of five keeps its place. ValueError if a group's leader has no
        position."""
        path = self.ellipse.to_path(self.direction)
        lanes, slots = dict(self.lanes_m), dict(self.slots_m)
        groups: dict[int, list[int]] = {}
        for sysid in sorted(positions):
            if (sysid - 1) % GROUP:
                groups.setdefault(sysid - (sysid - 1) % GROUP, []).append(sysid)
        for leader, followers in groups.items():
            if leader not in positions:
                raise ValueError(f"assign_slots: no position of vehicle {leader}, the leader")
            places = [(self.lane_m(k), self.slot_m(k)) for k in followers]
            starts = [positions[k] for k in followers]
            order = assign_places(path, positions[leader], starts, places)
            for k, r in zip(followers, order, strict=True):
                lanes[k], slots[k] = places[r]
        return replace(self, lanes_m=lanes, slots_m=slots, assign_slots=False)

    def to_items(self, sysid: int, frame: int = FRAME_LOCAL_NED) -> list[MissionItem]:
        """Vehicle ``sysid``'s mission items."""
        items = [
            takeoff_item(0, self.altitude_m, frame),
            slot_item(
                1, self.lane_m(sysid), self.slot_m(sysid), self.direction, int(self.failsafe_action)
            ),
            orbit_item(2, *self.ellipse.values(), self.speed_mps, self.altitude_m, frame),
        ]
        if self.land:
            items.append(land_item(3, frame))
        check = validate_mission(items, len(items))
        if not check.ok:  # the constructor's checks make this unreachable; keep it loud
            raise ValueError(f"vehicle {sysid}: {check.reason}")
        return items

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> FormationMission:
        """From a mission file's table (the loader's rules; ConfigError naming the key)."""
        return from_table(cls, data)

    @classmethod
    def from_config(cls, data: Any, key: str = "") -> FormationMission:
        """The file's layout: the ellipse's keys at the top level with the other fields,
        ``[lanes_m]`` / ``[slots_m]`` tables keyed by system id."""
        data = config_table(data, key)
        names = [*ELLIPSE_KEYS, *(f.name for f in fields(cls) if f.name != "ellipse")]
        for name in data:
            if name not in names:
                raise ConfigError(join(key, str(name)), f"unknown key (known: {', '.join(names)})")
        required = [*ELLIPSE_KEYS, "altitude_m", "speed_mps"]
        missing = [name for name in required if name not in data]
        if missing:
            raise ConfigError(key, f"missing key(s): {', '.join(missing)}")
        kwargs: dict[str, Any] = {}
        for name, value in data.items():
            where = join(key, name)
            if name in ("lanes_m", "slots_m"):
                kwargs[name] = _by_sysid(value, where)
            elif name == "direction":
                kwargs[name] = integer(value, where)
            elif name in ("land", "assign_slots"):
                kwargs[name] = convert(value, bool, where)
            elif name == "failsafe_action":
                kwargs[name] = value  # (a name or a number: __post_init__'s rule)
            else:
                kwargs[name] = number(value, where)
        ellipse = Ellipse(*(kwargs.pop(name) for name in ELLIPSE_KEYS))
        return construct(cls, {"ellipse": ellipse, **kwargs}, key)


def _by_sysid(value: Any, key: str) -> dict[int, Any]:
    """A ``[lanes_m]`` / ``[slots_m]`` table: system id (as a key) -> metres."""
    if not isinstance(value, Mapping):
        raise ConfigError(key, "must be a table of system id = metres")
    out = {}
    for k, v in value.items():
        if not (str(k).isdecimal() and len(str(k)) <= 3):
            raise ConfigError(f"{key}.{str(k)[:20]}", "key must be a system id 1-254")
        out[int(k)] = v
    return out


# ---------------------------------------------------------------- TOML file

_HEADER = re.compile(r"^\s*\[\s*([^\]]+?)\s*\]")
_KEY = re.compile(r"^\s*\"?([A-Za-z0-9_\-]+)\"?\s*=")


def _key_line(text: str, table: str, key: str) -> int:
    """1-based line of ``key`` inside ``[table]`` ("" = top level); the table header line
    (or 1) when the key is not written out."""
    current = ""
    header_line = None
    for line_no, line in enumerate(text.splitlines(), start=1):
        head = _HEADER.match(line)
        if head:
            current = head.group(1).strip().strip('"')
            if current == (table or key) and header_line is None:
                header_line = line_no
            continue
        match = _KEY.match(line)
        if match and current == table and match.group(1) == key:
            return line_no
    return header_line or 1


def _error_line(text: str, key: str) -> int:
    """The line of a (dotted) key: ``name`` at the top level or ``table.name``."""
    if not key:
        return 1
    table_name, _, name = key.rpartition(".")
    return _key_line(text, table_name, name)


def parse_mission_toml(text: str, source: str = "<mission>") -> FormationMission:
    """A FormationMission from TOML text; MissionFileError naming ``source:line``."""
    try:
        data = parse_toml(text, source)
    except ConfigError as exc:
        match = re.search(r"line (\d+)", exc.problem)
        end = max(1, len(text.splitlines()))  # "at end of document"
        what = exc.problem
        line = match.group(1) if match else str(end if "end of document" in what else 1)
        if "nested too deeply" in what:
            raise MissionFileError(f"{source}:1: TOML arrays or tables nested too deeply") from None
        raise MissionFileError(f"{source}:{line}: TOML syntax: {what}") from None
    if not data:
        raise MissionFileError(
            f"{source}:1: empty mission file (nothing is sent; formation mission clear "
            "clears a mission)"
        )
    try:
        return FormationMission.from_mapping(data)
    except ConfigError as exc:
        raise MissionFileError(f"{source}:{_error_line(text, exc.key)}: {exc}") from None


def format_mission_toml(mission: FormationMission) -> str:
    """The TOML text of ``mission`` (round-trips through :func:`parse_mission_toml`)."""
    actions = {v: k for k, v in FAILSAFE_ACTIONS.items()}
    lines = ["# formation mission (docs/operator.md)"]
    lines += [
        f"{name} = {value!r}"
        for name, value in zip(ELLIPSE_KEYS, mission.ellipse.values(), strict=True)
    ]
    for f in fields(mission):
        value = getattr(mission, f.name)
        if f.name in ("ellipse", "lanes_m", "slots_m"):
            continue
        if f.name == "failsafe_action":
            lines.append(f'failsafe_action = "{actions[int(value)]}"')
        elif isinstance(value, bool):
            lines.append(f"{f.name} = {'true' if value else 'false'}")
        else:
            lines.append(f"{f.name} = {value!r}")
    for table in ("lanes_m", "slots_m"):
        values = getattr(mission, table)
        if values:
            lines += ["", f"[{table}]", *(f"{k} = {float(v)!r}" for k, v in sorted(values.items()))]
    return "\n".join(lines) + "\n"


def read_mission_toml(path: Path | str) -> FormationMission:
    """A FormationMission from a TOML file (at most MAX_TOML_BYTES; MissionFileError)."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            raw = handle.read(MAX_TOML_BYTES + 1)
    except OSError as exc:
        raise MissionFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise MissionFileError(f"{path}: larger than {MAX_TOML_BYTES} bytes: not a mission")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{path}: not UTF-8 text ({exc.reason})") from None
    return parse_mission_toml(text, str(path))


def mission_suffix(source: Path | str) -> str:
    """The lower-case suffix of a mission file's name, MissionFileError naming the file if
    it is not a mission file type (``.toml``, a WPL suffix, ``.plan``)."""
    suffix = Path(source).suffix.lower()
    if suffix in (".toml", *WPL_SUFFIXES, PLAN_SUFFIX):
        return suffix
    raise MissionFileError(
        f"{source}: unknown mission file type {suffix or '(none)'!r}: use .toml (formation "
        f"mission), {', '.join(WPL_SUFFIXES)} (QGC WPL 110) or {PLAN_SUFFIX} (QGroundControl)"
    )


def load_mission_file(
    path: Path | str, max_items: int = MISSION_CAPACITY
) -> FormationMission | list[MissionItem]:
    """A formation mission (``.toml``) or mission items (QGC WPL: ``.waypoints``, ``.txt``,
    ``.mission``, ``.wpl``; QGroundControl ``.plan``; at most ``max_items``);
    MissionFileError naming the file (and line or key) if it is bad, empty or too large."""
    suffix = mission_suffix(path)
    if suffix == ".toml":
        return read_mission_toml(path)
    if suffix == PLAN_SUFFIX:
        return read_plan(path, max_items)
    return read_wpl(path, max_items)


def parse_mission_text(
    text: str, source: str, max_items: int = MISSION_CAPACITY
) -> FormationMission | list[MissionItem]:
    """:func:`load_mission_file` for text already read, the type from ``source``'s suffix."""
    suffix = mission_suffix(source)
    if suffix == ".toml":
        return parse_mission_toml(text, source)
    if suffix == PLAN_SUFFIX:
        return parse_plan(text, source, max_items)
    return parse_wpl(text, source, max_items)
