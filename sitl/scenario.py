"""Scenarios: TOML files loaded into typed, validated dataclasses.

A scenario is found by name (shipped in ``sitl/scenarios/``) or by path. Every key is
checked: an unknown key, a wrong type or a bad value raises ``ScenarioError`` naming the
file and the dotted key. Every number has a documented range (``bounded`` fields,
docs/scenarios.md), checked once by :meth:`Scenario.check`, and a batch run's size is
capped (:data:`MAX_FOLLOWER_STEPS`), so no scenario can overflow a float or allocate
absurd arrays. ``--set key=value`` overrides use the same dotted keys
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
from firmware_model.mission import MAX_SEMI_AXIS_M
from firmware_model.params import CONTROL_PARAM_BY_NAME, validate_values
from sitl.link_model import LinkProfile, load_profile, override_profile

TAU = 2 * math.pi
MAX_CENTER_M = 10_000.0
"""Path centre, per axis."""
MAX_POSITION_M = 20_000.0
"""Initial positions, per axis (the centre plus the largest semi-axis)."""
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


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the key."""


@dataclass(frozen=True)
class Range:
    """The allowed values of a numeric key: [low, high], (low, high] with ``low_open``."""

    low: float
    high: float
    low_open: bool = False
    unit: str = ""

    def check(self, key: str, value: float) -> None:
        """Raise ScenarioError naming ``key`` unless ``value`` is finite and inside."""
        span = f"{'(' if self.low_open else '['}{self.low:g}, {self.high:g}]"
        span += f" {self.unit}" if self.unit else ""
        if not math.isfinite(value):
            raise ScenarioError(f"{key}: must be finite, got {value} (range {span})")
        if value < self.low or (self.low_open and value == self.low):
            bound = f"> {self.low:g}" if self.low_open else f">= {self.low:g}"
            bound = "positive" if bound == "> 0" else bound
            raise ScenarioError(f"{key}: must be {bound}, got {value:.6g} (range {span})")
        if value > self.high:
            raise ScenarioError(f"{key}: must be <= {self.high:g}, got {value:.6g} (range {span})")


def bounded(
    low: float,
    high: float,
    default: Any = dataclasses.MISSING,
    *,
    low_open: bool = False,
    unit: str = "",
) -> Any:
    """A dataclass field whose value must lie in a :class:`Range` (checked by
    :func:`check_ranges`)."""
    return field(default=default, metadata={"range": Range(low, high, low_open, unit)})


def check_ranges(spec: Any, prefix: str = "") -> None:
    """Check every ``bounded`` field of ``spec`` and of the dataclasses (and tuples of
    them) it holds; errors name the dotted key (array items 1-based)."""
    for f in dataclasses.fields(spec):
        value = getattr(spec, f.name)
        key = prefix + f.name
        if "range" in f.metadata:
            f.metadata["range"].check(key, value)
        elif dataclasses.is_dataclass(value):
            check_ranges(value, key + ".")
        elif isinstance(value, tuple):
            for n, item in enumerate(value, start=1):
                if dataclasses.is_dataclass(item):
                    check_ranges(item, f"{key}.{n}.")


@dataclass(frozen=True)
class PathSpec:
    """The nominal ellipse (world frame: x east, y north)."""

    center_x_m: float = bounded(-MAX_CENTER_M, MAX_CENTER_M, unit="m")
    center_y_m: float = bounded(-MAX_CENTER_M, MAX_CENTER_M, unit="m")
    semi_major_m: float = bounded(0.0, MAX_SEMI_AXIS_M, low_open=True, unit="m")
    semi_minor_m: float = bounded(0.0, MAX_SEMI_AXIS_M, low_open=True, unit="m")
    rotation_rad: float = bounded(-TAU, TAU, 0.0, unit="rad")
    direction: int = -1  # -1 clockwise, +1 counter-clockwise

    def check(self) -> None:
        if self.direction not in (-1, 1):
            raise ScenarioError(f"path.direction: must be -1 or 1, got {self.direction}")


@dataclass(frozen=True)
class PoseSpec:
    """A leader's initial pose."""

    x_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    y_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    heading_rad: float = bounded(-TAU, TAU, 0.0, unit="rad")


@dataclass(frozen=True)
class FollowerSpec:
    """A follower's initial pose and its place in the formation."""

    x_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    y_m: float = bounded(-MAX_POSITION_M, MAX_POSITION_M, unit="m")
    heading_rad: float = bounded(-TAU, TAU, 0.0, unit="rad")
    lane_m: float = 0.0  # s_d: lane offset, level-set units (~m), > 0 outside (FORM_LANE)
    slot_m: float = 0.0  # p_i: arc position relative to the leader, < 0 behind (FORM_SLOT)

    def check(self, key: str) -> None:
        for name, param in (("lane_m", "FORM_LANE"), ("slot_m", "FORM_SLOT")):
            try:
                CONTROL_PARAM_BY_NAME[param].validate(getattr(self, name))
            except ValueError as exc:
                raise ScenarioError(f"{key}.{name}: {exc}") from None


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
            for k, edge in enumerate(self.edges, start=1):
                key = f"topology.edges.{k}"
                if len(edge) not in (2, 3):
                    raise ScenarioError(f"{key}: expected [i, j] or [i, j, weight]")
                for end in edge[:2]:
                    if not (end.is_integer() and 0 <= end <= n_followers):
                        raise ScenarioError(
                            f"{key}: {end:g} is not a vehicle (0 = leader, 1..{n_followers})"
                        )
                weight = edge[2] if len(edge) == 3 else 1.0
                Range(0.0, MAX_EDGE_WEIGHT, low_open=True).check(f"{key}.3", weight)
                edges.append((int(edge[0]) - 1, int(edge[1]) - 1, weight))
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

    speed_lag_s: float = bounded(0.0, 10.0, 0.0, unit="s")
    turn_lag_s: float = bounded(0.0, 10.0, 0.0, unit="s")


@dataclass(frozen=True)
class WindSpec:
    """The paper's deterministic wind, scaled, plus an Ornstein-Uhlenbeck gust per axis."""

    model: str = "paper"  # "paper" or "none"
    scale: float = bounded(0.0, 10.0, 1.0)
    gust_std_mps: float = bounded(0.0, 10.0, 0.0, unit="m/s")
    gust_tau_s: float = bounded(1e-3, 3600.0, 2.0, unit="s")

    def check(self) -> None:
        if self.model not in ("paper", "none"):
            raise ScenarioError(f"wind.model: must be 'paper' or 'none', got {self.model!r}")


@dataclass(frozen=True)
class NoiseSpec:
    """White noise on the FC's own state estimate (position, heading, ground velocity)."""

    position_std_m: float = bounded(0.0, 10.0, 0.0, unit="m")
    heading_std_rad: float = bounded(0.0, math.pi, 0.0, unit="rad")
    velocity_std_mps: float = bounded(0.0, 10.0, 0.0, unit="m/s")


@dataclass(frozen=True)
class MonteCarloSpec:
    """Randomisation of a Monte-Carlo sweep (uniform, +- spread around the nominal)."""

    position_spread_m: float = bounded(0.0, MAX_CENTER_M, 5.0, unit="m")
    heading_spread_rad: float = bounded(0.0, TAU, 0.5, unit="rad")
    wind_phase_spread_s: float = bounded(0.0, 100_000.0, 100.0, unit="s")


@dataclass(frozen=True)
class ThresholdSpec:
    """Pass/fail thresholds of a run (the paper's claims by default)."""

    path_error_m: float = bounded(0.0, MAX_CENTER_M, 0.3, low_open=True, unit="m")
    arc_error_m: float = bounded(0.0, MAX_CENTER_M, 0.5, low_open=True, unit="m")
    neighbour_error_m: float = bounded(0.0, MAX_CENTER_M, 0.2, low_open=True, unit="m")
    min_mean_interval_s: float = bounded(0.0, 3600.0, 0.15, unit="s")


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
    seed_offset: int = bounded(0, 2**32 - 1, 0)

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
        for sysid in self.vehicles:
            if not 1 <= sysid <= MAX_SYSID:
                raise ScenarioError(f"links.vehicles.{sysid}: system ids are 1..{MAX_SYSID}")
        for sysid in (0, *self.vehicles):  # 0: the fleet's profile
            self.profile_for(sysid)
        for k, (sysid, start, end) in enumerate(self.partitions, start=1):
            if not (1 <= sysid <= MAX_SYSID and 0.0 <= start < end <= MAX_DURATION_S):
                raise ScenarioError(
                    f"links.partitions.{k}: expected [sysid 1..{MAX_SYSID}, start_s >= 0, "
                    f"start_s < end_s <= {MAX_DURATION_S:g}], got {[sysid, start, end]}"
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
                if not (str(sysid).isdecimal() and len(str(sysid)) <= 3):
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
    x_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, unit="m")
    y_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, unit="m")
    z_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, unit="m")
    look_at_x_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, 0.0, unit="m")
    look_at_y_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, 0.0, unit="m")
    look_at_z_m: float = bounded(-MAX_HALL_M, MAX_HALL_M, 0.5, unit="m")
    fov_deg: float = bounded(0.0, 180.0, 90.0, low_open=True, unit="deg")

    def check(self, key: str) -> None:
        if self.fov_deg == 180:
            raise ScenarioError(f"{key}.fov_deg: must be in (0, 180), got {self.fov_deg}")
        if (self.x_m, self.y_m, self.z_m) == (self.look_at_x_m, self.look_at_y_m, self.look_at_z_m):
            raise ScenarioError(f"{key}: the camera looks at its own position")


@dataclass(frozen=True)
class ViconSpec:
    """The SITL's emulated Vicon (sitl/vicon.py): the hall, its cameras, noise, dropouts.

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
    dropout_max_frames: int = bounded(1, 10_000, 3)

    def check(self) -> None:
        if self.latency_max_s < self.latency_min_s:
            raise ScenarioError("vicon.latency_max_s: must be >= vicon.latency_min_s")
        if len(self.cameras) > MAX_CAMERAS:
            raise ScenarioError(f"vicon.cameras: at most {MAX_CAMERAS} cameras")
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
    duration_s: float = bounded(0.0, MAX_DURATION_S, 120.0, low_open=True, unit="s")
    control_dt_s: float = bounded(1e-4, 0.05, 0.01, unit="s")
    metrics_after_s: float = bounded(0.0, MAX_DURATION_S, 30.0, unit="s")
    usde_after_s: float = bounded(0.0, MAX_DURATION_S, 5.0, unit="s")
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
        """Every range (:func:`check_ranges`), then the rules across keys."""
        check_ranges(self)
        if not 1 <= len(self.followers) <= MAX_FOLLOWERS:
            raise ScenarioError(
                f"followers: 1..{MAX_FOLLOWERS} followers, got {len(self.followers)}"
            )
        steps = self.duration_s / self.control_dt_s * len(self.followers)
        if steps > MAX_FOLLOWER_STEPS:
            raise ScenarioError(
                f"duration_s: {self.duration_s:g} s at control_dt_s {self.control_dt_s:g} s "
                f"with {len(self.followers)} followers is {steps:.3g} follower steps, more "
                f"than a run may take ({MAX_FOLLOWER_STEPS:.0e})"
            )
        for k, follower in enumerate(self.followers, start=1):
            follower.check(f"followers.{k}")
        for name, value in self.control.items():
            if name not in CONTROL_PARAM_BY_NAME:
                raise ScenarioError(f"control.{name}: unknown parameter")
            try:
                validate_values({name: value})
            except ValueError as exc:
                raise ScenarioError(f"control.{name}: {exc}") from None
        self.path.check()
        self.wind.check()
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


INT64 = 2**63
"""TOML integers are 64-bit (tomllib reads larger ones too: refused here)."""


def _short(value: float) -> str:
    return f"{value:.6g}" if abs(value) < 1e300 else f"{str(value)[:12]}..."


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
        if isinstance(value, int) and not -INT64 <= value < INT64:
            raise ScenarioError(f"{key}: {_short(value)} is out of range")
        if not math.isfinite(value):
            raise ScenarioError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not (
            isinstance(value, int) or (isinstance(value, float) and value.is_integer())
        ):
            raise ScenarioError(f"{key}: expected an integer, got {value!r}")
        if not -INT64 <= value < INT64:
            raise ScenarioError(f"{key}: {_short(value)} is out of range")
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
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    except RecursionError:
        raise ScenarioError(f"{source}: arrays or tables nested too deeply") from None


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
        scenario = _build(Scenario, data)
        scenario.check()
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    return scenario.with_assigned_places() if scenario.assign_slots else scenario
