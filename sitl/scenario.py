"""Scenarios: TOML files loaded into typed, validated dataclasses.

A scenario is found by name (shipped in ``sitl/scenarios/``) or by path. Every key is
checked: an unknown key, a wrong type or a bad value raises ``ScenarioError`` naming the
file and the dotted key. ``--set key=value`` overrides use the same dotted keys
(``wind.scale=0.5``, ``followers.2.lane_m=1``, ``control.FORM_K1=0.05`` or just
``FORM_K1=0.05``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from firmware_model import topology as topo
from firmware_model.assignment import assign_places
from firmware_model.geometry import make_path
from firmware_model.params import CONTROL_PARAM_BY_NAME, validate_values
from sitl.link_model import LinkProfile, load_profile, override_profile


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the key."""


@dataclass(frozen=True)
class PathSpec:
    """The nominal ellipse (world frame: x east, y north)."""

    center_x_m: float
    center_y_m: float
    semi_major_m: float
    semi_minor_m: float
    rotation_rad: float = 0.0
    direction: int = -1  # -1 clockwise, +1 counter-clockwise

    def check(self) -> None:
        _positive(self, "semi_major_m", "semi_minor_m")
        if self.direction not in (-1, 1):
            raise ScenarioError(f"path.direction: must be -1 or 1, got {self.direction}")


@dataclass(frozen=True)
class PoseSpec:
    """A leader's initial pose."""

    x_m: float
    y_m: float
    heading_rad: float = 0.0


@dataclass(frozen=True)
class FollowerSpec:
    """A follower's initial pose and its place in the formation."""

    x_m: float
    y_m: float
    heading_rad: float = 0.0
    lane_m: float = 0.0  # s_d: lane offset, level-set units (~m), > 0 outside
    slot_m: float = 0.0  # p_i: arc position relative to the leader, < 0 behind


@dataclass(frozen=True)
class TopologySpec:
    """A named topology or a weighted edge list (followers 1..N, leader 0)."""

    name: str = "paper"
    edges: tuple[tuple[float, ...], ...] = ()
    directed: bool = False

    def build(self, n_followers: int) -> topo.Topology:
        if not self.edges:
            if self.name not in topo.NAMED:
                raise ScenarioError(
                    f"topology.name: unknown topology {self.name!r}; "
                    f"choose one of {sorted(topo.NAMED)} or give edges"
                )
            built = topo.by_name(self.name)
        else:
            edges = []
            for k, edge in enumerate(self.edges):
                if len(edge) not in (2, 3):
                    raise ScenarioError(f"topology.edges[{k}]: expected [i, j] or [i, j, weight]")
                i, j = (int(edge[0]) - 1, int(edge[1]) - 1)
                edges.append((i, j, float(edge[2]) if len(edge) == 3 else 1.0))
            try:
                built = topo.from_edges(self.name, n_followers, edges, self.directed)
            except ValueError as exc:
                raise ScenarioError(f"topology: {exc}") from None
        if built.size != n_followers:
            raise ScenarioError(
                f"topology: {built.name} has {built.size} followers, scenario has {n_followers}"
            )
        return built


@dataclass(frozen=True)
class VehicleSpec:
    """Actuator dynamics of the world's unicycles (limits come from the control table)."""

    speed_lag_s: float = 0.0
    turn_lag_s: float = 0.0

    def check(self) -> None:
        _non_negative(self, "speed_lag_s", "turn_lag_s")


@dataclass(frozen=True)
class WindSpec:
    """The paper's deterministic wind, scaled, plus an Ornstein-Uhlenbeck gust per axis."""

    model: str = "paper"  # "paper" or "none"
    scale: float = 1.0
    gust_std_mps: float = 0.0
    gust_tau_s: float = 2.0

    def check(self) -> None:
        if self.model not in ("paper", "none"):
            raise ScenarioError(f"wind.model: must be 'paper' or 'none', got {self.model!r}")
        _non_negative(self, "scale", "gust_std_mps")
        _positive(self, "gust_tau_s")


@dataclass(frozen=True)
class NoiseSpec:
    """White noise on the FC's own state estimate (position, heading, ground velocity)."""

    position_std_m: float = 0.0
    heading_std_rad: float = 0.0
    velocity_std_mps: float = 0.0

    def check(self) -> None:
        _non_negative(self, "position_std_m", "heading_std_rad", "velocity_std_mps")


@dataclass(frozen=True)
class MonteCarloSpec:
    """Randomisation of a Monte-Carlo sweep (uniform, +- spread around the nominal)."""

    position_spread_m: float = 5.0
    heading_spread_rad: float = 0.5
    wind_phase_spread_s: float = 100.0

    def check(self) -> None:
        _non_negative(self, "position_spread_m", "heading_spread_rad", "wind_phase_spread_s")


@dataclass(frozen=True)
class ThresholdSpec:
    """Pass/fail thresholds of a run (the paper's claims by default)."""

    path_error_m: float = 0.3
    arc_error_m: float = 0.5
    neighbour_error_m: float = 0.2
    min_mean_interval_s: float = 0.15

    def check(self) -> None:
        _positive(self, "path_error_m", "arc_error_m", "neighbour_error_m")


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
    seed_offset: int = 0

    def profile_for(self, sysid: int) -> LinkProfile:
        """The validated link profile of vehicle ``sysid`` (raises ScenarioError)."""
        own = dict(self.vehicles.get(sysid, {}))
        name = own.pop("profile", self.profile)
        key = f"links.vehicles.{sysid}" if sysid in self.vehicles else "links"
        try:
            profile = load_profile(name)
        except (ValueError, OSError) as exc:
            raise ScenarioError(f"{key}.profile: {exc}") from None
        try:
            if self.overrides:
                profile = override_profile(profile, self.overrides, "links.overrides")
            if own:
                profile = override_profile(profile, own, key)
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
        return profile

    def check(self) -> None:
        if self.seed_offset < 0:
            raise ScenarioError(f"links.seed_offset: must be >= 0, got {self.seed_offset}")
        for sysid in self.vehicles:
            if sysid < 1:
                raise ScenarioError(f"links.vehicles.{sysid}: system ids start at 1")
        for sysid in (0, *self.vehicles):  # 0: the fleet's profile
            self.profile_for(sysid)
        for k, (sysid, start, end) in enumerate(self.partitions, start=1):
            if sysid < 1 or not (0.0 <= start < end):
                raise ScenarioError(
                    f"links.partitions.{k}: expected [sysid >= 1, start_s >= 0, end_s > start_s],"
                    f" got {[sysid, start, end]}"
                )

    @classmethod
    def from_table(cls, data: Any, key: str = "links") -> LinksSpec:
        """Build from the raw ``[links]`` table; errors name the dotted key."""
        if not isinstance(data, dict):
            raise ScenarioError(f"{key}: expected a table, got {data!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        for name in data:
            if name not in names:
                raise ScenarioError(f"{key}.{name}: unknown key")
        kwargs: dict[str, Any] = {}
        if "profile" in data:
            kwargs["profile"] = _convert(data["profile"], str, f"{key}.profile")
        if "seed_offset" in data:
            kwargs["seed_offset"] = _convert(data["seed_offset"], int, f"{key}.seed_offset")
        if "overrides" in data:
            if not isinstance(data["overrides"], dict):
                raise ScenarioError(f"{key}.overrides: expected a table")
            kwargs["overrides"] = dict(data["overrides"])
        if "vehicles" in data:
            table = data["vehicles"]
            if not isinstance(table, dict):
                raise ScenarioError(f"{key}.vehicles: expected a table keyed by system id")
            vehicles = {}
            for sysid, own in table.items():
                if not str(sysid).isdigit():
                    raise ScenarioError(f"{key}.vehicles.{sysid}: expected a system id (1, 2, ...)")
                if not isinstance(own, dict):
                    raise ScenarioError(f"{key}.vehicles.{sysid}: expected a table")
                if "profile" in own:
                    _convert(own["profile"], str, f"{key}.vehicles.{sysid}.profile")
                vehicles[int(sysid)] = dict(own)
            kwargs["vehicles"] = vehicles
        if "partitions" in data:
            raw = data["partitions"]
            if not isinstance(raw, list):
                raise ScenarioError(f"{key}.partitions: expected [[sysid, start_s, end_s], ...]")
            parts = []
            for k, item in enumerate(raw, start=1):
                where = f"{key}.partitions.{k}"
                if not isinstance(item, list) or len(item) != 3:
                    raise ScenarioError(f"{where}: expected [sysid, start_s, end_s], got {item!r}")
                parts.append(
                    (
                        _convert(item[0], int, f"{where}.1"),
                        _convert(item[1], float, f"{where}.2"),
                        _convert(item[2], float, f"{where}.3"),
                    )
                )
            kwargs["partitions"] = tuple(parts)
        return cls(**kwargs)


@dataclass(frozen=True)
class CameraSpec:
    """One Vicon camera of the hall: where it hangs and where it looks."""

    name: str
    x_m: float
    y_m: float
    z_m: float
    look_at_x_m: float = 0.0
    look_at_y_m: float = 0.0
    look_at_z_m: float = 0.5
    fov_deg: float = 90.0

    def check(self, key: str) -> None:
        if not 0 < self.fov_deg < 180:
            raise ScenarioError(f"{key}.fov_deg: must be in (0, 180), got {self.fov_deg}")
        if (self.x_m, self.y_m, self.z_m) == (self.look_at_x_m, self.look_at_y_m, self.look_at_z_m):
            raise ScenarioError(f"{key}: the camera looks at its own position")


@dataclass(frozen=True)
class ViconSpec:
    """The SITL's emulated Vicon (sitl/vicon.py): the hall, its cameras, noise, dropouts.

    Without ``cameras`` the hall gets six: four corners and the middle of both long walls,
    ``camera_height_m`` up, aimed at the centre.
    """

    hall_x_m: float = 10.0
    hall_y_m: float = 8.0
    camera_height_m: float = 3.0
    cameras: tuple[CameraSpec, ...] = ()
    rate_hz: float = 120.0
    position_noise_std_m: float = 0.0025
    latency_min_s: float = 0.005
    latency_max_s: float = 0.010
    dropout_start_prob: float = 0.01
    dropout_max_frames: int = 3

    def check(self) -> None:
        _positive(self, "hall_x_m", "hall_y_m", "camera_height_m", "rate_hz")
        _non_negative(self, "position_noise_std_m", "latency_min_s", "dropout_start_prob")
        if self.latency_max_s < self.latency_min_s:
            raise ScenarioError("vicon.latency_max_s: must be >= vicon.latency_min_s")
        if self.dropout_start_prob > 1:
            raise ScenarioError("vicon.dropout_start_prob: must be <= 1")
        if self.dropout_max_frames < 1:
            raise ScenarioError("vicon.dropout_max_frames: must be >= 1")
        names = [c.name for c in self.cameras]
        for k, camera in enumerate(self.cameras, start=1):
            camera.check(f"vicon.cameras.{k}")
            if names.count(camera.name) > 1:
                raise ScenarioError(f"vicon.cameras.{k}: duplicate camera name {camera.name!r}")


@dataclass(frozen=True)
class Scenario:
    """Everything a headless run needs."""

    name: str
    path: PathSpec
    leader: PoseSpec
    followers: tuple[FollowerSpec, ...]
    description: str = ""
    duration_s: float = 120.0
    control_dt_s: float = 0.01
    metrics_after_s: float = 30.0
    usde_after_s: float = 5.0
    topology: TopologySpec = field(default_factory=TopologySpec)
    control: dict[str, float] = field(default_factory=dict)
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    wind: WindSpec = field(default_factory=WindSpec)
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    monte_carlo: MonteCarloSpec = field(default_factory=MonteCarloSpec)
    thresholds: ThresholdSpec = field(default_factory=ThresholdSpec)
    links: LinksSpec = field(default_factory=LinksSpec)
    vicon: ViconSpec = field(default_factory=ViconSpec)
    assign_slots: bool = False
    """Give the followers the places (lane, slot) that minimise the travel from their
    initial poses (``firmware_model.assignment``), as the ground station does on join."""

    def check(self) -> None:
        _positive(self, "duration_s", "control_dt_s")
        _non_negative(self, "metrics_after_s", "usde_after_s")
        if self.control_dt_s > 0.05:
            raise ScenarioError(f"control_dt_s: {self.control_dt_s} s is too coarse (<= 0.05)")
        if not self.followers:
            raise ScenarioError("followers: at least one follower is required")
        for name, value in self.control.items():
            if name not in CONTROL_PARAM_BY_NAME:
                raise ScenarioError(f"control.{name}: unknown parameter")
            try:
                validate_values({name: value})
            except ValueError as exc:
                raise ScenarioError(f"control.{name}: {exc}") from None
        for part in (self.path, self.vehicle, self.wind, self.noise, self.monte_carlo):
            part.check()
        self.thresholds.check()
        self.links.check()
        self.vicon.check()
        self.topology.build(len(self.followers))

    def with_assigned_places(self) -> Scenario:
        """The followers' places permuted to the minimum-travel assignment from their
        initial poses (the places themselves are the file's)."""
        p = self.path
        path = make_path(
            p.center_x_m, p.center_y_m, p.semi_major_m, p.semi_minor_m, p.rotation_rad, p.direction
        )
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


def _positive(spec: object, *names: str) -> None:
    for name in names:
        value = getattr(spec, name)
        if not (math.isfinite(value) and value > 0):
            raise ScenarioError(f"{_section(spec)}{name}: must be positive, got {value}")


def _non_negative(spec: object, *names: str) -> None:
    for name in names:
        value = getattr(spec, name)
        if not (math.isfinite(value) and value >= 0):
            raise ScenarioError(f"{_section(spec)}{name}: must be >= 0, got {value}")


_SECTIONS = {
    PathSpec: "path.",
    VehicleSpec: "vehicle.",
    WindSpec: "wind.",
    NoiseSpec: "noise.",
    MonteCarloSpec: "monte_carlo.",
    ThresholdSpec: "thresholds.",
    ViconSpec: "vicon.",
}


def _section(spec: object) -> str:
    return _SECTIONS.get(type(spec), "")


def _convert(value: Any, hint: Any, key: str) -> Any:
    """Convert a TOML value to the annotated type, or raise naming the key."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ScenarioError(f"{key}: expected a table, got {value!r}")
        return _build(hint, value, key + ".")
    if origin is tuple and hint is not tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ScenarioError(f"{key}: expected an array, got {value!r}")
        item_hint = args[0]
        return tuple(_convert(v, item_hint, f"{key}.{n + 1}") for n, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(f"{key}: expected a table, got {value!r}")
        return {k: _convert(v, float, f"{key}.{k}") for k, v in value.items()}
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not (
            isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        ):
            raise ScenarioError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{key}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{key}: expected a string, got {value!r}")
        return value
    if isinstance(hint, types.UnionType) or origin is typing.Union:
        return value
    raise ScenarioError(f"{key}: unsupported type {hint}")  # pragma: no cover


def _build(cls: type, data: dict[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ScenarioError(f"{prefix}{key}: unknown key")
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = prefix + f.name
        if f.name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ScenarioError(f"{key}: missing")
            continue
        value = data[f.name]
        if cls is Scenario and f.name == "topology" and isinstance(value, str):
            value = {"name": value}
        if cls is Scenario and f.name == "links":
            kwargs[f.name] = LinksSpec.from_table(value, key)
            continue
        kwargs[f.name] = _convert(value, hints[f.name], key)
    return cls(**kwargs)


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    folder = resources.files("sitl") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _read(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        source = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"{source}: cannot read: {exc.strerror}") from None
    else:
        shipped = resources.files("sitl") / "scenarios" / f"{name_or_path}.toml"
        if not shipped.is_file():
            raise ScenarioError(
                f"unknown scenario {name_or_path!r}; shipped: {', '.join(scenario_names())}"
            )
        source = f"{name_or_path}.toml"
        text = shipped.read_text()
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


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
    if not part.isdigit() or not 1 <= int(part) <= len(node):
        raise ScenarioError(f"--set {'.'.join(walked)}: index must be 1..{len(node)}")
    return node[int(part) - 1]


def load_scenario(name_or_path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Load, override and validate a scenario."""
    data, source = _read(name_or_path)
    if isinstance(data.get("topology"), str):  # the short form, so topology.* overrides work
        data["topology"] = {"name": data["topology"]}
    for text in overrides or []:
        parts, value = parse_override(text)
        apply_override(data, parts, value)
    try:
        scenario = _build(Scenario, data)
        scenario.check()
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return scenario.with_assigned_places() if scenario.assign_slots else scenario
