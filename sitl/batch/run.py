"""Headless batch runs of a scenario: one nominal run or a vectorised Monte-Carlo sweep.

``run_batch`` turns a ``Scenario`` into the compiled kernel's arrays, advances them in
chunks (so random draws stay small and a progress bar can follow), and returns the
accumulated metrics plus, for run 0, decimated histories and trigger instants.

Run 0 is always the nominal run: the scenario as written (its noise and gusts included),
drawn from ``default_rng(seed)`` exactly as a single run, so a sweep's run 0 *is*
``run_batch(scenario, seed=seed)``. A sweep of N runs adds runs 1..N with randomised
initial poses and wind phases (``[monte_carlo]``), drawn from a second generator.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from firmware_model.controller import new_state
from firmware_model.geometry import anomaly_of, arc_coordinate, leader_track
from firmware_model.slots import B_SIZE, P_U0, P_UMAX, P_UMIN, P_WMAX, param_vector
from firmware_model.topology import Topology
from sitl.batch import kernel
from sitl.scenario import Scenario
from sitl.world.dynamics import (
    V_GUST_X,
    V_GUST_Y,
    V_SIZE,
    V_THETA,
    V_U,
    V_X,
    V_Y,
    limit_vector,
    wind_vector,
)

RECORD_RATE_HZ = 20.0


@dataclass
class BatchResult:
    """Accumulated metrics of every run and the histories of run 0."""

    scenario: Scenario
    topology: Topology
    params: np.ndarray  # (N, P)
    accumulators: np.ndarray  # (R, N, A_SIZE)
    record_times_s: np.ndarray  # (n_rec,)
    record: np.ndarray  # (n_rec, N, R_SIZE), empty when not recorded
    trigger_times_s: list[np.ndarray]  # run 0, per follower
    leader_xy: np.ndarray  # (n_rec, 2) leader positions at record times
    sim_time_s: float
    wall_time_s: float

    @property
    def runs(self) -> int:
        """Randomised runs of a sweep (1 for a single nominal run)."""
        return max(1, int(self.accumulators.shape[0]) - 1)

    @property
    def sweep_runs(self) -> range:
        """Indices of the randomised runs (empty for a single nominal run)."""
        return range(1, int(self.accumulators.shape[0]))


@dataclass
class KernelInputs:
    """The arrays the compiled kernel works on."""

    path: np.ndarray
    params: np.ndarray
    adjacency: np.ndarray
    leader_w: np.ndarray
    leader_arc0_m: float
    limits: np.ndarray
    wind: np.ndarray
    wind_phase_s: np.ndarray
    noise_sd: np.ndarray
    vehicles: np.ndarray
    controllers: np.ndarray
    broadcasts: np.ndarray
    previous: np.ndarray
    fresh: np.ndarray
    accumulators: np.ndarray


def prepare(
    scenario: Scenario,
    runs: int,
    rng: np.random.Generator,
    sweep_rng: np.random.Generator | None = None,
) -> KernelInputs:
    """Arrays for ``runs`` kernel runs: run 0 nominal (its gusts from ``rng``), runs 1.. with
    initial poses, wind phases and gusts from ``sweep_rng``."""
    n = len(scenario.followers)
    path = scenario.path.to_path()
    params = np.stack([param_vector(scenario.control_values(i)) for i in range(n)])
    topology = scenario.topology.build(n)
    limits = limit_vector(
        params[0, P_UMIN],
        params[0, P_UMAX],
        params[0, P_WMAX],
        scenario.vehicle.speed_lag_s,
        scenario.vehicle.turn_lag_s,
    )
    w = scenario.wind
    wind = wind_vector(w.model, w.scale, w.gust_std_mps, w.gust_tau_s)
    noise_sd = np.array(
        [
            scenario.noise.position_std_m,
            scenario.noise.heading_std_rad,
            scenario.noise.velocity_std_mps,
        ]
    )
    u0 = params[0, P_U0]
    vehicles = np.zeros((runs, n, V_SIZE))
    for i, f in enumerate(scenario.followers):
        vehicles[:, i, V_X] = f.x_m
        vehicles[:, i, V_Y] = f.y_m
        vehicles[:, i, V_THETA] = f.heading_rad
    vehicles[:, :, V_U] = u0
    wind_phase = np.zeros((runs, n))
    swept = runs - 1
    if swept > 0:
        if sweep_rng is None:
            raise ValueError("a sweep needs its own random generator")
        mc = scenario.monte_carlo
        vehicles[1:, :, V_X] += sweep_rng.uniform(-1, 1, (swept, n)) * mc.position_spread_m
        vehicles[1:, :, V_Y] += sweep_rng.uniform(-1, 1, (swept, n)) * mc.position_spread_m
        vehicles[1:, :, V_THETA] += sweep_rng.uniform(-1, 1, (swept, n)) * mc.heading_spread_rad
        wind_phase[1:] = sweep_rng.uniform(0, 1, (swept, n)) * mc.wind_phase_spread_s
    if scenario.wind.gust_std_mps > 0:
        gusts = _draws(rng, sweep_rng, runs, (n, 2)) * scenario.wind.gust_std_mps
        vehicles[:, :, V_GUST_X] = gusts[..., 0]
        vehicles[:, :, V_GUST_Y] = gusts[..., 1]
    controllers = np.stack([np.stack([new_state(u0) for _ in range(n)])] * runs)
    broadcasts = np.zeros((runs, n, B_SIZE))
    kernel.initial_broadcasts(params, vehicles, wind, broadcasts)
    accumulators = np.zeros((runs, n, kernel.A_SIZE))
    accumulators[:, :, kernel.A_LAST_OUT] = -1.0
    accumulators[:, :, kernel.A_LAST_ARC_OUT] = -1.0
    leader = scenario.leader
    return KernelInputs(
        path=path,
        params=params,
        adjacency=np.ascontiguousarray(topology.adjacency),
        leader_w=np.ascontiguousarray(topology.leader_weights),
        leader_arc0_m=float(arc_coordinate(path, leader.x_m, leader.y_m)[0]),
        limits=limits,
        wind=wind,
        wind_phase_s=wind_phase,
        noise_sd=noise_sd,
        vehicles=vehicles,
        controllers=controllers,
        broadcasts=broadcasts,
        previous=broadcasts.copy(),
        fresh=np.zeros((runs, n)),
        accumulators=accumulators,
    )


def _draws(
    rng: np.random.Generator, sweep_rng: np.random.Generator | None, runs: int, shape: tuple
) -> np.ndarray:
    """Standard normals for ``runs`` runs: run 0 from ``rng``, the others from ``sweep_rng``."""
    nominal = rng.standard_normal((1, *shape))
    if runs == 1:
        return nominal
    assert sweep_rng is not None
    return np.concatenate([nominal, sweep_rng.standard_normal((runs - 1, *shape))])


def run_batch(
    scenario: Scenario,
    runs: int = 1,
    seed: int = 0,
    record: bool = True,
    progress: Callable[[int, int], None] | None = None,
    chunk_s: float = 2.0,
) -> BatchResult:
    """Simulate ``scenario``: the nominal run, plus ``runs`` randomised ones when ``runs > 1``;
    ``progress(done_steps, total_steps)`` if given."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    rng = np.random.default_rng(seed)
    sweep_rng = np.random.default_rng([seed, 1]) if runs > 1 else None
    kernel_runs = runs + 1 if runs > 1 else 1
    inputs = prepare(scenario, kernel_runs, rng, sweep_rng)
    runs = kernel_runs
    dt = scenario.control_dt_s
    n = len(scenario.followers)
    total = int(round(scenario.duration_s / dt))
    record_every = max(1, int(round(1.0 / (RECORD_RATE_HZ * dt))))
    n_rec = (total + record_every - 1) // record_every if record else 0
    history = np.zeros((n_rec, n, kernel.R_SIZE))
    events = np.zeros((n, total if record else 0))
    event_count = np.zeros(n, dtype=np.int64)
    noisy = (
        scenario.wind.gust_std_mps > 0
        or scenario.noise.position_std_m > 0
        or scenario.noise.heading_std_rad > 0
        or scenario.noise.velocity_std_mps > 0
    )
    chunk = max(1, int(round(chunk_s / dt)))
    start = time.perf_counter()
    done = 0
    while done < total:
        steps = min(chunk, total - done)
        noise = (
            _draws(rng, sweep_rng, runs, (steps, n, kernel.N_SIZE))
            if noisy
            else kernel.empty_noise()
        )
        kernel.run_steps(
            done,
            steps,
            dt,
            scenario.metrics_after_s,
            scenario.usde_after_s,
            scenario.thresholds.path_error_m,
            scenario.thresholds.arc_error_m,
            inputs.path,
            inputs.params,
            inputs.adjacency,
            inputs.leader_w,
            inputs.leader_arc0_m,
            inputs.limits,
            inputs.wind,
            inputs.wind_phase_s,
            inputs.noise_sd,
            noise,
            inputs.vehicles,
            inputs.controllers,
            inputs.broadcasts,
            inputs.previous,
            inputs.fresh,
            inputs.accumulators,
            history,
            record_every,
            events,
            event_count,
        )
        done += steps
        if progress is not None:
            progress(done, total)
    wall = time.perf_counter() - start
    times = np.arange(n_rec) * record_every * dt
    leader = scenario.leader
    ecc0 = anomaly_of(inputs.path, leader.x_m, leader.y_m)
    leader_xy = (
        leader_track(inputs.path, ecc0, float(inputs.params[0, P_U0]), times)
        if record
        else np.zeros((0, 2))
    )
    triggers = [events[i, : min(event_count[i], events.shape[1])].copy() for i in range(n)]
    return BatchResult(
        scenario=scenario,
        topology=scenario.topology.build(n),
        params=inputs.params,
        accumulators=inputs.accumulators,
        record_times_s=times,
        record=history,
        trigger_times_s=triggers,
        leader_xy=leader_xy,
        sim_time_s=total * dt,
        wall_time_s=wall,
    )
