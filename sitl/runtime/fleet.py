"""The SITL's fleet: vehicles, their FC endpoints, and the formation's truth metrics.

Vehicles come in groups of five, each a copy of the scenario's formation: sysid 5g+1 is
the group's leader and 5g+2..5g+5 its followers, wired by the scenario's topology. One
group is the lab; more groups exist to load-test the SITL.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from firmware_model.estimator import EstimatorConfig, OnboardEstimator
from firmware_model.fc.endpoint import FlightControllerEndpoint
from firmware_model.fc.flight import FormationFlight
from firmware_model.fc.navigation import Navigation
from firmware_model.formation import FormationGuidance
from firmware_model.geometry import (
    wrap_arc,
)
from firmware_model.modes import Behaviour
from firmware_model.schedule import Anchor, Periodic
from firmware_model.slots import (
    B_SIZE,
    B_VALID,
    P_UMAX,
    P_WMAX,
    param_vector,
)
from firmware_model.trigger import predict
from sitl.runtime.build_info import build_info
from sitl.runtime.flash_files import FileFlash
from sitl.runtime.truth_metrics import TruthMetrics
from sitl.scenario import Scenario
from sitl.world.dynamics import limit_vector, wind_vector
from sitl.world.fleet_physics import FleetPhysics
from sitl.world.navigation import InternalVision, attach_sensors
from sitl.world.sensors import SensorConfig, sensor_config_vector
from sitl.world.truth_kernel import GROUP
from sitl.world.vehicle import VehicleBody

METRICS_PERIOD_S = 0.01
"""The truth metrics' sample period (100 Hz)."""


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
class Fleet:
    """All vehicles of the SITL."""

    scenario: Scenario
    physics: FleetPhysics
    units: list[FleetUnit]
    truth_path: np.ndarray
    metrics: TruthMetrics
    """The truth metrics of the formation (its window: formation start + metrics_after_s)."""
    measure_truth: bool = True
    """Sample the truth metrics (100 Hz); off when nobody will read them."""
    powered_off: set[int] = field(default_factory=set)
    """Indices of the vehicles whose power is cut (``Sitl.kill_vehicle``): no flight software."""
    _sampling: Periodic = field(
        default_factory=lambda: Periodic(period_s=METRICS_PERIOD_S, anchor=Anchor.FIRING)
    )

    def advance(self, now_s: float, dt_s: float) -> None:
        self.physics.step(now_s, dt_s)
        off = self.powered_off
        for index, unit in enumerate(self.units):
            if not off or index not in off:
                unit.flight.step(now_s)
        if self.measure_truth and self._sampling.due(now_s):
            in_formation = self.metrics.in_formation()
            self.metrics.sample_truth(now_s, in_formation)
            self.metrics.sample_estimates(now_s, in_formation)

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
    truth_path = scenario.path.to_path()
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
        endpoint = FlightControllerEndpoint(
            sysid,
            flight,
            flash,
            param_defaults=defaults,
            rtc_s=time.time,
            geodetic_origin=scenario.origin.geodetic(),
            build=build_info(),
        )
        units.append(FleetUnit(body, flight, endpoint))
    metrics = TruthMetrics(units, physics, truth_path, scenario.metrics_after_s)
    return Fleet(scenario, physics, units, truth_path, metrics)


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
        fleet.metrics.after_s = 0.0  # the truth metrics' kernels too
        for k in range(1, 9):
            fleet.advance(k * 0.005, 0.005)
    # What only later ticks reach: one's own broadcast predicted for FORMATION_STATUS, an
    # arc difference wrapped when a path changes (a first use stalls a tick by 5-10 ms).
    broadcast = np.zeros(B_SIZE)
    broadcast[B_VALID] = 1.0
    for predictor in (0, 1):
        predict(broadcast, 0.01, predictor)
    wrap_arc(0.1, 10.0)
