"""The SITL's fleet: vehicles, their FC endpoints, and truth metrics of the formation.

Vehicles come in groups of five, each a copy of the scenario's formation: sysid 5g+1 is
the group's leader and 5g+2..5g+5 its followers, wired by the scenario's topology. One
group is the lab; more groups exist to load-test the SITL.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_model.estimator import EstimatorConfig, OnboardEstimator
from firmware_model.fc.endpoint import FlightControllerEndpoint
from firmware_model.fc.flight import FormationFlight
from firmware_model.fc.navigation import Navigation
from firmware_model.formation import FormationGuidance
from firmware_model.geometry import (
    PATH_A,
    PATH_B,
    PATH_CX,
    PATH_CY,
    PATH_PHI,
    arc_coordinate,
    make_path,
    wrap_arc,
)
from firmware_model.modes import Behaviour
from firmware_model.slots import (
    B_SIZE,
    B_VALID,
    P_SLOT,
    P_UMAX,
    P_WMAX,
    param_vector,
)
from firmware_model.trigger import predict
from sitl.runtime.flash_files import FileFlash
from sitl.scenario import Scenario
from sitl.world.dynamics import V_X, V_Y, limit_vector, wind_vector
from sitl.world.fleet_physics import FleetPhysics
from sitl.world.navigation import InternalVision, attach_sensors
from sitl.world.sensors import SensorConfig, sensor_config_vector
from sitl.world.truth_kernel import follower_truth_sample
from sitl.world.vehicle import VehicleBody

GROUP = 5


@dataclass
class FleetUnit:
    """One vehicle: its body in the world, its FC's flight software and MAVLink endpoint."""

    body: VehicleBody
    flight: FormationFlight
    endpoint: FlightControllerEndpoint

    @property
    def sysid(self) -> int:
        return self.flight.sysid


@dataclass
class TruthAccumulator:
    """Truth metrics of one follower, from its formation start + ``after_s``."""

    max_path_m: float = 0.0
    max_arc_m: float = 0.0
    max_nb_err_m: float = 0.0
    """Largest error of the prediction this follower's neighbours are meant to hold of it
    (its own last broadcast, predicted; what the trigger bounds)."""
    max_nb_held_err_m: float = 0.0
    """Largest along-path error of what this follower actually holds of its neighbours
    (the arc it predicts from the last broadcast it received from each, against their
    true arc): with lost broadcasts this exceeds ``max_nb_err_m``."""
    samples: int = 0
    path_sq: float = 0.0
    arc_sq: float = 0.0
    triggers_at_start: int = -1
    commanded_path: np.ndarray | None = None
    """The ellipse the follower was measured on, at the last sample."""


@dataclass
class EstimateAccumulator:
    """Position-estimate error of one FC against the truth."""

    samples: int = 0
    sum_sq_m2: float = 0.0
    max_m: float = 0.0

    def add(self, error_m: float) -> None:
        self.samples += 1
        self.sum_sq_m2 += error_m * error_m
        self.max_m = max(self.max_m, error_m)

    @property
    def rms_m(self) -> float | None:
        return math.sqrt(self.sum_sq_m2 / self.samples) if self.samples else None


@dataclass
class Fleet:
    """All vehicles of the SITL."""

    scenario: Scenario
    physics: FleetPhysics
    units: list[FleetUnit]
    truth_path: np.ndarray
    metrics_after_s: float
    measure_truth: bool = True
    """Sample the truth metrics (100 Hz); off when nobody will read them."""
    truth: dict[int, TruthAccumulator] = field(default_factory=dict)
    estimates: dict[int, EstimateAccumulator] = field(default_factory=dict)
    _formation_start: dict[int, float] = field(default_factory=dict)
    _next_metrics_s: float = 0.0
    _layouts: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)

    def advance(self, now_s: float, dt_s: float) -> None:
        self.physics.step(now_s, dt_s)
        for unit in self.units:
            unit.flight.step(now_s)
        if self.measure_truth and now_s + 1e-9 >= self._next_metrics_s:
            self._next_metrics_s = now_s + 0.01
            self.sample_truth(now_s)
            self.sample_estimates(now_s)

    def sample_truth(self, now_s: float) -> None:
        """Add one sample of every in-formation follower to the truth metrics.

        Each follower is measured on the ellipse it was commanded (its FC's path: the
        ground station's fit, or the scenario's path when a test sends that), with its
        true position and the true positions of its leader and neighbours.
        """
        for group_start in range(0, len(self.units), GROUP):
            units = self.units[group_start : group_start + GROUP]
            group = [u.flight for u in units]
            if any(v.phase is not Behaviour.FORMATION for v in group):
                continue
            first_sysid = group[0].sysid
            bodies = [u.body.state for u in units]
            slots = np.array([v.guidance.params[P_SLOT] for v in group])
            arcs_on: dict[bytes, np.ndarray] = {}  # path -> every member's true arc on it
            for k, v in enumerate(group[1:], start=1):
                start = self._formation_start.setdefault(v.sysid, now_s)
                if now_s - start < self.metrics_after_s:
                    continue
                g = v.guidance
                path = g.path if g.path is not None else self.truth_path
                key = path.tobytes()
                arcs = arcs_on.get(key)
                if arcs is None:
                    arcs = np.array([arc_coordinate(path, b[V_X], b[V_Y])[0] for b in bodies])
                    arcs_on[key] = arcs
                rows, members, weights = self._neighbour_layout(g, first_sysid)
                d, e_h, own_error, held = follower_truth_sample(
                    path, arcs, k, bodies[k][V_X], bodies[k][V_Y], now_s, g.params, g.leader_weight,
                    g.own, g.neighbour_broadcasts, g.neighbour_predictors, rows, members,
                    weights, slots,
                )  # fmt: skip
                acc = self.truth.setdefault(v.sysid, TruthAccumulator())
                if acc.triggers_at_start < 0:
                    acc.triggers_at_start = g.triggers
                acc.arc_sq += e_h * e_h
                acc.max_path_m = max(acc.max_path_m, abs(d))
                acc.max_arc_m = max(acc.max_arc_m, abs(e_h))
                acc.max_nb_err_m = max(acc.max_nb_err_m, own_error)
                acc.max_nb_held_err_m = max(acc.max_nb_held_err_m, held)
                acc.commanded_path = path
                acc.samples += 1
                acc.path_sq += d * d

    def _neighbour_layout(
        self, guidance: FormationGuidance, first_sysid: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A follower's neighbours (in its own order): stack rows, group members, weights."""
        layout = self._layouts.get(guidance.sysid)
        if layout is None:
            tracks = list(guidance.neighbours.items())
            layout = (
                np.array([t.index for _, t in tracks], dtype=np.int64),
                np.array([j - first_sysid for j, _ in tracks], dtype=np.int64),
                np.array([t.weight for _, t in tracks]),
            )
            self._layouts[guidance.sysid] = layout
        return layout

    def sample_estimates(self, now_s: float) -> None:
        """Add one sample of each in-formation FC's position-estimate error (3D, truth)."""
        del now_s  # the estimates are at the last IMU sample, the truth at this tick
        errors = self.physics.estimate_errors_m()
        for unit in self.units:
            v = unit.flight
            if v.phase is Behaviour.FORMATION:
                acc = self.estimates.get(v.sysid)
                if acc is None:
                    acc = self.estimates[v.sysid] = EstimateAccumulator()
                acc.add(errors[unit.body.index])

    def estimate_metrics(self) -> list[dict]:
        """Per FC: RMS and max of its position-estimate error while in formation."""
        return [
            {"id": sysid, "samples": acc.samples, "rms_m": acc.rms_m, "max_m": acc.max_m}
            for sysid, acc in sorted(self.estimates.items())
        ]

    def listeners(self) -> list[list[int]]:
        """For each vehicle, the indices of the vehicles that listen to its broadcasts."""
        index_of = {u.sysid: k for k, u in enumerate(self.units)}
        heard_by: list[list[int]] = [[] for _ in self.units]
        for k, unit in enumerate(self.units):
            g = unit.flight.guidance
            sources = list(g.neighbours)
            if g.leader is not None:
                sources.append(g.leader_sysid)
            for sysid in sources:
                heard_by[index_of[sysid]].append(k)
        return heard_by

    def truth_metrics(self) -> list[dict]:
        rows = []
        for unit in self.units:
            v = unit.flight
            acc = self.truth.get(v.sysid)
            if v.guidance.is_leader and acc is None:
                continue
            acc = acc or TruthAccumulator()
            rows.append(
                {
                    "id": v.sysid,
                    "samples": acc.samples,
                    "max_path_error_m": acc.max_path_m,
                    "rms_path_error_m": math.sqrt(acc.path_sq / acc.samples)
                    if acc.samples
                    else None,
                    "max_arc_error_m": acc.max_arc_m,
                    "rms_arc_error_m": (
                        math.sqrt(acc.arc_sq / acc.samples) if acc.samples else None
                    ),
                    "trigger_rate_hz": (
                        (v.guidance.triggers - acc.triggers_at_start) / (acc.samples * 0.01)
                        if acc.samples
                        else None
                    ),
                    "neighbour_estimate_error_max_m": acc.max_nb_err_m,
                    "neighbour_held_arc_error_max_m": acc.max_nb_held_err_m,
                    "commanded_ellipse": _ellipse_row(acc.commanded_path),
                    "triggers": v.guidance.triggers,
                }
            )
        return rows


def _ellipse_row(path: np.ndarray | None) -> dict[str, float] | None:
    """A path array's ellipse as JSON-ready numbers."""
    if path is None:
        return None
    keys = ("center_x_m", "center_y_m", "semi_major_m", "semi_minor_m", "rotation_rad")
    slots = (PATH_CX, PATH_CY, PATH_A, PATH_B, PATH_PHI)
    return {key: float(path[slot]) for key, slot in zip(keys, slots, strict=True)}


def _world_arrays(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Limits (no minimum speed: a quadcopter can hover) and wind of the SITL's world."""
    params = param_vector(scenario.control_values(0))
    limits = limit_vector(
        0.0,
        params[P_UMAX],
        params[P_WMAX],
        scenario.vehicle.speed_lag_s,
        scenario.vehicle.turn_lag_s,
    )
    w = scenario.wind
    return limits, wind_vector(w.model, w.scale, w.gust_std_mps, w.gust_tau_s)


def build_fleet(
    scenario: Scenario,
    vehicles: int,
    flash_dir: Path,
    rng: np.random.Generator,
    internal_vision: bool = True,
    first_index: int = 0,
) -> Fleet:
    """Vehicles 1..N with their FCs; the scenario's control values seed each FC's flash.

    ``first_index`` builds the part of a larger fleet that starts at that vehicle (a whole
    group): sysids, formation roles and each vehicle's random stream are those it has in
    the whole fleet built from the same ``rng``.
    """
    if vehicles < 1:
        raise ValueError(f"--vehicles must be >= 1, got {vehicles}")
    if first_index < 0 or first_index % GROUP:
        raise ValueError(f"a fleet part starts at a group of {GROUP}, not vehicle {first_index}")
    n_followers = len(scenario.followers)
    if n_followers != GROUP - 1:
        raise ValueError(f"the SITL flies groups of one leader and {GROUP - 1} followers")
    topology = scenario.topology.build(n_followers)
    flash = FileFlash(flash_dir)
    limits, wind = _world_arrays(scenario)
    spec = scenario.path
    truth_path = make_path(
        spec.center_x_m,
        spec.center_y_m,
        spec.semi_major_m,
        spec.semi_minor_m,
        spec.rotation_rad,
        spec.direction,
    )
    physics = FleetPhysics(
        vehicles,
        limits,
        wind,
        sensor_config_vector(SensorConfig()),
        OnboardEstimator(EstimatorConfig()),
    )
    units = []
    for _ in range(first_index):  # the streams of the vehicles before this part
        rng.integers(2**63)
    for index in range(vehicles):
        group, role = divmod(first_index + index, GROUP)
        sysid = first_index + index + 1
        leader_sysid = group * GROUP + 1
        if role == 0:
            pose = scenario.leader
            values = dict(scenario.control_values(0), FORM_LANE=0.0, FORM_SLOT=0.0)
            guidance = FormationGuidance(sysid, {}, 0.0, values, leader_sysid=leader_sysid)
            start, heading = (pose.x_m, pose.y_m), pose.heading_rad
        else:
            f = role - 1
            spec_f = scenario.followers[f]
            weights = {
                leader_sysid + 1 + j: float(topology.adjacency[f, j])
                for j in topology.neighbours(f)
            }
            guidance = FormationGuidance(
                sysid,
                weights,
                float(topology.leader_weights[f]),
                scenario.control_values(f),
                leader_sysid=leader_sysid,
            )
            start, heading = (spec_f.x_m, spec_f.y_m), spec_f.heading_rad
        child = np.random.default_rng(rng.integers(2**63))
        physics.wind_index[index] = max(role - 1, 0)
        estimator = OnboardEstimator(EstimatorConfig())
        attach_sensors(physics, index, estimator, child)
        body = VehicleBody(physics, index, start, heading)
        vision = InternalVision(body, child) if internal_vision else None
        flight = FormationFlight(sysid, guidance, Navigation(estimator, vision), body)
        defaults = guidance.param_values()
        endpoint = FlightControllerEndpoint(sysid, flight, flash, param_defaults=defaults)
        units.append(FleetUnit(body, flight, endpoint))
    return Fleet(scenario, physics, units, truth_path, scenario.metrics_after_s)


def warm_up_compiled_code(scenario: Scenario) -> None:
    """Compile (or load from numba's cache) every kernel a tick uses, before the clock runs."""
    with tempfile.TemporaryDirectory() as flash:
        fleet = build_fleet(scenario, GROUP, Path(flash), np.random.default_rng(0))
        for unit in fleet.units:
            flight = unit.flight
            flight.guidance.set_path(fleet.truth_path)
            est = flight.navigation.estimate(0.0)
            flight.guidance.start(0.0, est.x_m, est.y_m)
            flight.phase = Behaviour.FORMATION
        fleet.metrics_after_s = 0.0  # the truth metrics' kernels too
        for k in range(1, 9):
            fleet.advance(k * 0.005, 0.005)
    # What only later ticks reach: one's own broadcast predicted for FORMATION_STATUS, an
    # arc difference wrapped when a path changes (a first use stalls a tick by 5-10 ms).
    broadcast = np.zeros(B_SIZE)
    broadcast[B_VALID] = 1.0
    for predictor in (0, 1):
        predict(broadcast, 0.01, predictor)
    wrap_arc(0.1, 10.0)
