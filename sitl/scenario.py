"""Scenarios: TOML files loaded into typed, validated dataclasses.

A scenario is found by name (shipped in ``sitl/scenarios/``) or by path and loaded by the
project's configuration loader (``firmware_model.config``): an unknown key, a wrong type or
a bad value raises ``ScenarioError`` naming the file and the dotted key. Every number has a
documented range (``bounded`` fields, docs/scenarios.md), checked when its table is built,
and a batch run's size is capped (:data:`MAX_FOLLOWER_STEPS`), so no scenario can overflow
a float or allocate absurd arrays. ``--set key=value`` overrides use the same dotted keys
(``wind.scale=0.5``, ``followers.2.lane_m=1``, ``control.FORM_K1=0.05`` or just
``FORM_K1=0.05``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import numpy as np

from firmware_model import topology as topo
from firmware_model.assignment import assign_places
from firmware_model.config import (
    ConfigError,
    bounded,
    check_fields,
    check_ranges,
    construct,
    converted,
    from_table,
    integer,
    join,
    number,
    table,
)
from firmware_model.config import parse_toml as parse_config
from firmware_model.ellipse import Ellipse
from firmware_model.geodesy import MAX_ORIGIN_ALTITUDE_M, GeodeticOrigin
from firmware_model.params import CONTROL_PARAM_BY_NAME, validate_values
from firmware_model.ranges import Range
from sitl.links.profile import LinkProfile, apply_overrides, load_profile

__all__ = [
    "MAX_FOLLOWER_STEPS",
    "CameraSpec",
    "FollowerSpec",
    "LinksSpec",
    "PathSpec",
    "PoseSpec",
    "Scenario",
    "ScenarioError",
    "TopologySpec",
    "ViconSpec",
    "check_ranges",
    "load_scenario",
    "parse_scenario",
    "scenario_names",
]

TAU = 2 * math.pi
MAX_POSITION_M = 20_000.0
"""Initial positions, per axis (the centre plus the largest semi-axis)."""
MAX_SPREAD_M = 10_000.0
"""Monte-Carlo spreads and pass/fail thresholds, m."""
MAX_DURATION_S = 86_400.0
MAX_FOLLOWERS = 64
MAX_FOLLOWER_STEPS = 20_000_000
"""duration_s / control_dt_s x followers: a batch run records 8 bytes per follower and
step (160 MB at this cap); the lab's 120 s are 48,000."""
MAX_SYSID = 254
MAX_EDGE_WEIGHT = 1000.0
MAX_HALL_M = 1000.0
"""Vicon hall size and camera coordinates, per axis."""
MAX_CAMERAS = 64
MAX_FILE_BYTES = 1_000_000
"""A scenario is a few kB; a larger file is refused unread."""
ELLIPSE_KEYS = ("center_x_m", "center_y_m", "semi_major_m", "semi_minor_m", "rotation_rad")
"""The ``[path]`` table's ellipse keys (its plane's height is the flight altitude's, not the
scenario's)."""


DEFAULT_ORIGIN = GeodeticOrigin()


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the key."""


@dataclass(frozen=True)
class PathSpec:
    """The nominal path: an ellipse (world frame: x east, y north) and its direction."""

    ellipse: Ellipse
    direction: int = -1  # -1 clockwise, +1 counter-clockwise

    def __post_init__(self) -> None:
        if self.direction not in (-1, 1):
            raise ConfigError("direction", f"must be -1 or 1, got {self.direction}")

    def to_path(self) -> np.ndarray:
        """The control core's path array."""
        return self.ellipse.to_path(self.direction)

    @classmethod
    def from_config(cls, data: Any, key: str = "path") -> PathSpec:
        """From the flat ``[path]`` table (the ellipse's keys and ``direction``); the ellipse
        is checked against its envelope (``firmware_model.ellipse.ENVELOPE``)."""
        data = table(data, key)
        for name in data:
            if name not in (*ELLIPSE_KEYS, "direction"):
                raise ConfigError(join(key, str(name)), "unknown key")
        values = {}
        for name in ELLIPSE_KEYS:
            if name in data:
                values[name] = number(data[name], join(key, name))
            elif name != "rotation_rad":
                raise ConfigError(join(key, name), "missing")
        try:
            ellipse = Ellipse.checked(**values)
        except ConfigError as exc:
            raise exc.within(key) from None
        direction = integer(data.get("direction", -1), join(key, "direction"))
        return construct(cls, {"ellipse": ellipse, "direction": direction}, key)


@dataclass(frozen=True)
class PoseSpec:
    """A leader's initial pose."""

    x_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    y_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    heading_rad: float = bounded(-TAU, TAU, 0.0, unit="rad")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class FollowerSpec:
    """A follower's initial pose and its place in the formation."""

    x_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    y_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    heading_rad: float = bounded(-TAU, TAU, 0.0, unit="rad")
    lane_m: float = 0.0  # s_d: lane offset, level-set units (~m), > 0 outside (FORM_LANE)
    slot_m: float = 0.0  # p_i: arc position relative to the leader, < 0 behind (FORM_SLOT)

    def __post_init__(self) -> None:
        check_fields(self)
        for name, param in (("lane_m", "FORM_LANE"), ("slot_m", "FORM_SLOT")):
            try:
                CONTROL_PARAM_BY_NAME[param].validate(getattr(self, name))
            except ValueError as exc:
                raise ConfigError(name, str(exc)) from None


@dataclass(frozen=True)
class TopologySpec:
    """A named topology or a weighted edge list (followers 1..N, leader 0)."""

    name: str = "paper"
    edges: tuple[tuple[float, ...], ...] = ()
    directed: bool = False

    def build(self, n_followers: int) -> topo.Topology:
        if not self.edges:
            if self.name not in topo.NAMED:
                raise ConfigError(
                    "topology.name",
                    f"unknown topology {self.name!r}; "
                    f"choose one of {sorted(topo.NAMED)} or give edges",
                )
            built = topo.by_name(self.name)
        else:
            edges = []
            weight_range = Range(0.0, MAX_EDGE_WEIGHT, low_open=True)
            for k, edge in enumerate(self.edges, start=1):
                key = f"topology.edges.{k}"
                if len(edge) not in (2, 3):
                    raise ConfigError(key, "expected [i, j] or [i, j, weight]")
                for end in edge[:2]:
                    if not (end.is_integer() and 0 <= end <= n_followers):
                        raise ConfigError(
                            key, f"{end:g} is not a vehicle (0 = leader, 1..{n_followers})"
                        )
                weight = edge[2] if len(edge) == 3 else 1.0
                problem = weight_range.problem(weight)
                if problem is not None:
                    raise ConfigError(f"{key}.3", problem)
                edges.append((int(edge[0]) - 1, int(edge[1]) - 1, weight))
            try:
                built = topo.from_edges(self.name, n_followers, edges, self.directed)
            except ValueError as exc:
                raise ConfigError("topology", str(exc)) from None
        if built.size != n_followers:
            raise ConfigError(
                "topology", f"{built.name} has {built.size} followers, scenario has {n_followers}"
            )
        return built


@dataclass(frozen=True)
class OriginSpec:
    """The hall origin's WGS-84 position (``[origin]``): what GLOBAL_POSITION_INT, HOME_POSITION
    and GPS_GLOBAL_ORIGIN report (firmware_model.geodesy). Default: PX4 SITL's home."""

    latitude_deg: float = bounded(-90.0, 90.0, DEFAULT_ORIGIN.latitude_deg, unit="deg")
    longitude_deg: float = bounded(-180.0, 180.0, DEFAULT_ORIGIN.longitude_deg, unit="deg")
    altitude_m: float = bounded(
        -MAX_ORIGIN_ALTITUDE_M, MAX_ORIGIN_ALTITUDE_M, DEFAULT_ORIGIN.altitude_m, unit="m"
    )

    def __post_init__(self) -> None:
        check_fields(self)

    def geodetic(self) -> GeodeticOrigin:
        return GeodeticOrigin(self.latitude_deg, self.longitude_deg, self.altitude_m)


@dataclass(frozen=True)
class VehicleSpec:
    """Actuator dynamics of the world's unicycles (limits come from the control table)."""

    speed_lag_s: float = bounded(0.0, 10.0, 0.0, unit="s")
    turn_lag_s: float = bounded(0.0, 10.0, 0.0, unit="s")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class WindSpec:
    """The paper's deterministic wind, scaled, plus an Ornstein-Uhlenbeck gust per axis."""

    model: str = "paper"  # "paper" or "none"
    scale: float = bounded(0.0, 10.0, 1.0)
    gust_std_mps: float = bounded(0.0, 10.0, 0.0, unit="m/s")
    gust_tau_s: float = bounded(1e-3, 3600.0, 2.0, unit="s")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.model not in ("paper", "none"):
            raise ConfigError("model", f"must be 'paper' or 'none', got {self.model!r}")


@dataclass(frozen=True)
class NoiseSpec:
    """White noise on the FC's own state estimate (position, heading, ground velocity)."""

    position_std_m: float = bounded(0.0, 10.0, 0.0, unit="m")
    heading_std_rad: float = bounded(0.0, math.pi, 0.0, unit="rad")
    velocity_std_mps: float = bounded(0.0, 10.0, 0.0, unit="m/s")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class MonteCarloSpec:
    """Randomisation of a Monte-Carlo sweep (uniform, +- spread around the nominal)."""

    position_spread_m: float = bounded(0.0, MAX_SPREAD_M, 5.0, unit="m")
    heading_spread_rad: float = bounded(0.0, TAU, 0.5, unit="rad")
    wind_phase_spread_s: float = bounded(0.0, 100_000.0, 100.0, unit="s")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class ThresholdSpec:
    """Pass/fail thresholds of a run (the paper's claims by default)."""

    path_error_m: float = bounded(0.0, MAX_SPREAD_M, 0.3, low_open=True, unit="m")
    arc_error_m: float = bounded(0.0, MAX_SPREAD_M, 0.5, low_open=True, unit="m")
    neighbour_error_m: float = bounded(0.0, MAX_SPREAD_M, 0.2, low_open=True, unit="m")
    min_mean_interval_s: float = bounded(0.0, 3600.0, 0.15, unit="s")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class LinksSpec:
    """The SITL's Wi-Fi medium (docs/links.md): link profiles, partitions and seeding.

    ``profile`` is a shipped profile name (``ideal``, ``esp32``, ``esp32-powersave``,
    ``degraded``) or the path of a profile TOML file; ``overrides`` are profile fields
    applied to every vehicle; ``vehicles`` maps a system id to its own ``profile`` and/or
    profile fields (``[links.vehicles.3] profile = "degraded"``). ``partitions`` are
    ``[sysid, start_s, end_s]``: that vehicle's links are both down in [start, end).
    ``seed_offset`` shifts the links' random streams without changing the rest of the run.
    """

    profile: str = "ideal"
    overrides: dict[str, Any] = field(default_factory=dict)
    vehicles: dict[int, dict[str, Any]] = field(default_factory=dict)
    partitions: tuple[tuple[int, float, float], ...] = ()
    seed_offset: int = bounded(0, 2**32 - 1, 0, integer=True)

    def __post_init__(self) -> None:
        check_fields(self)
        for sysid in self.vehicles:
            if not 1 <= sysid <= MAX_SYSID:
                raise ConfigError(f"vehicles.{sysid}", f"system ids are 1..{MAX_SYSID}")
        for sysid in (0, *self.vehicles):  # 0: the fleet's profile
            self._profile(sysid)
        for k, (sysid, start, end) in enumerate(self.partitions, start=1):
            if not (1 <= sysid <= MAX_SYSID and 0.0 <= start < end <= MAX_DURATION_S):
                raise ConfigError(
                    f"partitions.{k}",
                    f"expected [sysid 1..{MAX_SYSID}, start_s >= 0, start_s < end_s <= "
                    f"{MAX_DURATION_S:g}], got {[sysid, start, end]}",
                )

    def profile_for(self, sysid: int) -> LinkProfile:
        """The validated link profile of vehicle ``sysid`` (raises ScenarioError)."""
        try:
            return self._profile(sysid)
        except ConfigError as exc:
            raise ScenarioError(str(exc.within("links"))) from None

    def _profile(self, sysid: int) -> LinkProfile:
        own = dict(self.vehicles.get(sysid, {}))
        name = own.pop("profile", self.profile)
        key = f"vehicles.{sysid}" if sysid in self.vehicles else ""
        try:
            profile = load_profile(name)
        except (ValueError, OSError) as exc:
            raise ConfigError(join(key, "profile"), str(exc)) from None
        try:
            if self.overrides:
                profile = apply_overrides(profile, self.overrides)
        except ConfigError as exc:
            raise exc.within("overrides") from None
        if own:
            try:
                profile = apply_overrides(profile, own)
            except ConfigError as exc:
                raise exc.within(key) from None
        return profile

    @classmethod
    def from_config(cls, data: Any, key: str = "links") -> LinksSpec:
        """From the raw ``[links]`` table; errors name the dotted key."""
        data = table(data, key)
        kwargs: dict[str, Any] = {}
        for name, value in data.items():
            where = join(key, str(name))
            if name == "profile":
                if not isinstance(value, str):
                    raise ConfigError(where, f"expected a string, got {value!r}")
                kwargs[name] = value
            elif name == "seed_offset":
                kwargs[name] = integer(value, where)
            elif name == "overrides":
                kwargs[name] = dict(table(value, where))
            elif name == "vehicles":
                kwargs[name] = _link_vehicles(value, where)
            elif name == "partitions":
                kwargs[name] = _partitions(value, where)
            else:
                raise ConfigError(where, "unknown key")
        return construct(cls, kwargs, key)


def _link_vehicles(value: Any, key: str) -> dict[int, dict[str, Any]]:
    if not isinstance(value, dict):
        raise ConfigError(key, "expected a table keyed by system id")
    vehicles = {}
    for sysid, own in value.items():
        where = f"{key}.{sysid}"
        if not (str(sysid).isdecimal() and len(str(sysid)) <= 3):
            raise ConfigError(where, "expected a system id (1, 2, ...)")
        own = table(own, where)
        if "profile" in own and not isinstance(own["profile"], str):
            raise ConfigError(f"{where}.profile", f"expected a string, got {own['profile']!r}")
        vehicles[int(sysid)] = dict(own)
    return vehicles


def _partitions(value: Any, key: str) -> tuple[tuple[int, float, float], ...]:
    if not isinstance(value, list):
        raise ConfigError(key, "expected [[sysid, start_s, end_s], ...]")
    parts = []
    for k, item in enumerate(value, start=1):
        where = f"{key}.{k}"
        if not isinstance(item, list) or len(item) != 3:
            raise ConfigError(where, f"expected [sysid, start_s, end_s], got {item!r}")
        parts.append(
            (
                integer(item[0], f"{where}.1"),
                number(item[1], f"{where}.2"),
                number(item[2], f"{where}.3"),
            )
        )
    return tuple(parts)


@dataclass(frozen=True)
class CameraSpec:
    """One Vicon camera of the hall: where it hangs and where it looks."""

    name: str
    x_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, unit="m")
    y_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, unit="m")
    z_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, unit="m")
    look_at_x_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, 0.0, unit="m")
    look_at_y_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, 0.0, unit="m")
    look_at_z_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, 0.5, unit="m")
    fov_deg: float = bounded(0.0, 180.0, 90.0, low_open=True, unit="deg")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.fov_deg == 180:
            raise ConfigError("fov_deg", f"must be in (0, 180), got {self.fov_deg}")
        if (self.x_m, self.y_m, self.z_m) == (self.look_at_x_m, self.look_at_y_m, self.look_at_z_m):
            raise ConfigError("", "the camera looks at its own position")


@dataclass(frozen=True)
class ViconSpec:
    """The SITL's emulated Vicon (sitl/mocap/vicon.py): the hall, its cameras, noise, dropouts.

    Without ``cameras`` the hall gets six: four corners and the middle of both long walls,
    ``camera_height_m`` up, aimed at the centre.
    """

    hall_x_m: float = bounded(0.0, MAX_HALL_M, 10.0, low_open=True, unit="m")
    hall_y_m: float = bounded(0.0, MAX_HALL_M, 8.0, low_open=True, unit="m")
    camera_height_m: float = bounded(0.0, 100.0, 3.0, low_open=True, unit="m")
    cameras: tuple[CameraSpec, ...] = ()
    rate_hz: float = bounded(1.0, 1000.0, 120.0, unit="Hz")
    position_noise_std_m: float = bounded(0.0, 1.0, 0.0025, unit="m")
    latency_min_s: float = bounded(0.0, 1.0, 0.005, unit="s")
    latency_max_s: float = bounded(0.0, 1.0, 0.010, unit="s")
    dropout_start_prob: float = bounded(0.0, 1.0, 0.01)
    dropout_max_frames: int = bounded(1, 10_000, 3, integer=True)

    def __post_init__(self) -> None:
        check_fields(self)
        if self.latency_max_s < self.latency_min_s:
            raise ConfigError("latency_max_s", "must be >= latency_min_s")
        if len(self.cameras) > MAX_CAMERAS:
            raise ConfigError("cameras", f"at most {MAX_CAMERAS} cameras")
        names = [c.name for c in self.cameras]
        for k, camera in enumerate(self.cameras, start=1):
            if names.count(camera.name) > 1:
                raise ConfigError(f"cameras.{k}", f"duplicate camera name {camera.name!r}")


def _topology(value: Any, key: str) -> TopologySpec:
    """``topology = "name"`` (short form) or a ``[topology]`` table."""
    if isinstance(value, str):
        return construct(TopologySpec, {"name": value}, key)
    return from_table(TopologySpec, value, key)


@dataclass(frozen=True)
class Scenario:
    """Everything a headless run needs."""

    name: str
    path: PathSpec
    leader: PoseSpec
    followers: tuple[FollowerSpec, ...]
    description: str = ""
    duration_s: float = bounded(0.0, MAX_DURATION_S, 120.0, low_open=True, unit="s")
    control_dt_s: float = bounded(1e-4, 0.05, 0.01, unit="s")
    metrics_after_s: float = bounded(0.0, MAX_DURATION_S, 30.0, unit="s")
    usde_after_s: float = bounded(0.0, MAX_DURATION_S, 5.0, unit="s")
    topology: TopologySpec = converted(_topology, default_factory=TopologySpec)
    signed: bool = False
    """``formation sitl`` signs with the user's key by default (created on first use;
    ``--unsigned`` opts out). docs/protocol.md, section "Signing"."""
    control: dict[str, float] = field(default_factory=dict)
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    wind: WindSpec = field(default_factory=WindSpec)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    monte_carlo: MonteCarloSpec = field(default_factory=MonteCarloSpec)
    thresholds: ThresholdSpec = field(default_factory=ThresholdSpec)
    links: LinksSpec = field(default_factory=LinksSpec)
    vicon: ViconSpec = field(default_factory=ViconSpec)
    origin: OriginSpec = field(default_factory=OriginSpec)
    assign_slots: bool = False
    """Give the followers the places (lane, slot) that minimise the travel from their
    initial poses (``firmware_model.assignment``), as the ground station does on join."""

    def __post_init__(self) -> None:
        """Its ranges, then the rules across keys (each table checked itself already)."""
        check_fields(self)
        if not 1 <= len(self.followers) <= MAX_FOLLOWERS:
            raise ConfigError(
                "followers", f"1..{MAX_FOLLOWERS} followers, got {len(self.followers)}"
            )
        steps = self.duration_s / self.control_dt_s * len(self.followers)
        if steps > MAX_FOLLOWER_STEPS:
            raise ConfigError(
                "duration_s",
                f"{self.duration_s:g} s at control_dt_s {self.control_dt_s:g} s "
                f"with {len(self.followers)} followers is {steps:.3g} follower steps, more "
                f"than a run may take ({MAX_FOLLOWER_STEPS:.0e})",
            )
        for name, value in self.control.items():
            if name not in CONTROL_PARAM_BY_NAME:
                raise ConfigError(f"control.{name}", "unknown parameter")
            try:
                validate_values({name: value})
            except ValueError as exc:
                raise ConfigError(f"control.{name}", str(exc)) from None
        self.topology.build(len(self.followers))

    def with_assigned_places(self) -> Scenario:
        """The followers' places permuted to the minimum-travel assignment from their
        initial poses (the places themselves are the file's)."""
        path = self.path.to_path()
        places = [(f.lane_m, f.slot_m) for f in self.followers]
        order = assign_places(
            path,
            (self.leader.x_m, self.leader.y_m),
            [(f.x_m, f.y_m) for f in self.followers],
            places,
        )
        followers = tuple(
            dataclasses.replace(f, lane_m=places[r][0], slot_m=places[r][1])
            for f, r in zip(self.followers, order, strict=True)
        )
        return dataclasses.replace(self, followers=followers)

    def control_values(self, follower: int) -> dict[str, float]:
        """Parameter-table values for one follower (its lane, slot and direction set)."""
        spec = self.followers[follower]
        values = dict(self.control)
        values["FORM_LANE"] = spec.lane_m
        values["FORM_SLOT"] = spec.slot_m
        values["FORM_DIR"] = self.path.direction
        return validate_values(values)


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    folder = resources.files("sitl") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _read(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        source = str(path)
        try:
            with open(path, "rb") as handle:
                raw = handle.read(MAX_FILE_BYTES + 1)
        except OSError as exc:
            raise ScenarioError(f"{source}: cannot read: {exc.strerror or exc}") from None
        if len(raw) > MAX_FILE_BYTES:
            raise ScenarioError(f"{source}: larger than {MAX_FILE_BYTES} bytes: not a scenario")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ScenarioError(f"{source}: not UTF-8 text ({exc.reason})") from None
    else:
        shipped = resources.files("sitl") / "scenarios" / f"{name_or_path}.toml"
        if not shipped.is_file():
            raise ScenarioError(
                f"unknown scenario {name_or_path!r}; shipped: {', '.join(scenario_names())}"
            )
        source = f"{name_or_path}.toml"
        text = shipped.read_text()
    return parse_toml(text, source), source


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """The TOML table of ``text`` (ScenarioError naming ``source`` and the line)."""
    try:
        return parse_config(text, source)
    except ConfigError as exc:
        raise ScenarioError(str(exc)) from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``key=value`` into a dotted key path and a TOML-typed value."""
    if "=" not in text:
        raise ScenarioError(f"--set {text!r}: expected key=value")
    key, raw = (s.strip() for s in text.split("=", 1))
    if not key:
        raise ScenarioError(f"--set {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    except RecursionError:
        raise ScenarioError(f"--set {key}: value nested too deeply") from None
    parts = key.split(".")
    if len(parts) == 1 and parts[0] in CONTROL_PARAM_BY_NAME:
        parts = ["control", parts[0]]
    return parts, value


def apply_override(data: dict[str, Any], parts: list[str], value: Any) -> None:
    """Set a dotted key in the raw scenario table (array items are 1-based)."""
    node: Any = data
    walked = []
    for part in parts[:-1]:
        walked.append(part)
        if isinstance(node, list):
            node = _list_item(node, part, walked)
        else:
            if part not in node:
                node[part] = {}
            node = node[part]
            if not isinstance(node, (dict, list)):
                raise ScenarioError(f"--set {'.'.join(walked)}: is not a table")
    last = parts[-1]
    if isinstance(node, list):
        raise ScenarioError(f"--set {'.'.join(parts)}: cannot replace an array item")
    node[last] = value


def _list_item(node: list, part: str, walked: list[str]) -> Any:
    if not (part.isdecimal() and len(part) <= 6) or not 1 <= int(part) <= len(node):
        raise ScenarioError(f"--set {'.'.join(walked)}: index must be 1..{len(node)}")
    return node[int(part) - 1]


def load_scenario(name_or_path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load, override and validate a scenario."""
    data, source = _read(name_or_path)
    return _scenario(data, source, overrides)


def parse_scenario(
    text: str, source: str = "<scenario>", overrides: list[str] | None = None
) -> Scenario:
    """A validated scenario from TOML text (ScenarioError naming ``source`` and the key)."""
    return _scenario(parse_toml(text, source), source, overrides)


def _scenario(data: dict[str, Any], source: str, overrides: list[str] | None) -> Scenario:
    if isinstance(data.get("topology"), str):  # the short form, so topology.* overrides work
        data["topology"] = {"name": data["topology"]}
    for text in overrides or []:
        parts, value = parse_override(text)
        apply_override(data, parts, value)
    try:
        scenario = from_table(Scenario, data)
    except ConfigError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return scenario.with_assigned_places() if scenario.assign_slots else scenario
