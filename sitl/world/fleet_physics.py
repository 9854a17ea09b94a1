"""The fleet's 200 Hz chain in one compiled call: bodies, sensors and estimator prediction.

Per tick and vehicle: the body moves (unicycle in formation, position hold otherwise), the
altitude follows its vertical mode, the IMU and optical flow sample the truth
(``sitl.world.sensors.sensor_step``) and the FC's estimator predicts with the IMU and fuses the
flow (``firmware_model.estimator`` kernels). The state of every vehicle lives in stacked
arrays; each ``VehicleBody`` and ``OnboardEstimator`` works on its row (a view), so the
per-vehicle Python code and this kernel see the same numbers. The same functions run
one vehicle at a time in the unit tests of sensors and estimator.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_model.estimator import (
    ESTIMATE_POSITION_SLOTS,
    OnboardEstimator,
    flow_step_kernel,
    imu_step_kernel,
)
from firmware_model.fc.hardware import VerticalMode
from sitl.world.dynamics import (
    V_GUST_X,
    V_GUST_Y,
    V_OMEGA,
    V_SIZE,
    V_THETA,
    V_U,
    V_X,
    V_Y,
    W_SCALE,
    ground_velocity,
    step_vehicle_to,
)
from sitl.world.sensors import (
    NOISE_WIDTH,
    SO_AX,
    SO_AY,
    SO_AZ,
    SO_FLOW,
    SO_FQ,
    SO_FVX,
    SO_FVY,
    SO_GZ,
    SO_IMU,
    SO_SIZE,
    SS_SIZE,
    sensor_step,
)

# the FC's vertical modes (firmware_model.fc.hardware.VerticalMode), as the kernel's codes
VM_STILL = int(VerticalMode.STILL)
VM_CLIMB = int(VerticalMode.CLIMB)
VM_LAND = int(VerticalMode.LAND)
VM_HOVER = int(VerticalMode.HOVER)
VM_TO_ALT = int(VerticalMode.TO_ALT)

FLOW_NONE = -1  # no flow sample this tick
FLOW_INADMISSIBLE = -2  # invalid or below the minimum quality: not offered to the filter

GUST_WIDTH = 2
DRAW_WIDTH = NOISE_WIDTH + GUST_WIDTH
NOISE_BLOCK_TICKS = 256


@njit(cache=True)
def advance_fleet(
    t_s: float,
    dt_s: float,
    bodies: np.ndarray,
    limits: np.ndarray,
    wind: np.ndarray,
    wind_index: np.ndarray,
    formation: np.ndarray,
    commands: np.ndarray,
    z_m: np.ndarray,
    vz_mps: np.ndarray,
    vertical: np.ndarray,
    sensor_state: np.ndarray,
    sensor_cfg: np.ndarray,
    block: np.ndarray,
    row: int,
    est_f: np.ndarray,
    est_cfg: np.ndarray,
    est_ring: np.ndarray,
    est_meta: np.ndarray,
    flow_min_quality: float,
    flow_out: np.ndarray,
    wind_out: np.ndarray,
) -> int:
    """One tick for every vehicle; returns how many vehicles took a flow sample.

    ``vertical`` rows are (mode, target altitude, rate); ``block[i, row]`` vehicle i's
    standard normals of this tick (sensor noise, then gust); ``flow_out`` rows (code, vx, vy)
    where code is FLOW_NONE, FLOW_INADMISSIBLE or the estimator's flow kernel result.
    """
    out = np.empty(SO_SIZE)
    flows = 0
    for i in range(bodies.shape[0]):
        b = bodies[i]
        draws = block[i, row]
        if formation[i] != 0.0:
            wx, wy = step_vehicle_to(
                b,
                limits,
                wind,
                wind_index[i],
                t_s,
                dt_s,
                commands[i, 0],
                commands[i, 1],
                draws[NOISE_WIDTH],
                draws[NOISE_WIDTH + 1],
            )
        else:  # position hold: the attitude loop cancels wind and gusts
            b[V_U] = 0.0
            b[V_OMEGA] = 0.0
            b[V_GUST_X] = 0.0
            b[V_GUST_Y] = 0.0
            wx = 0.0
            wy = 0.0
        wind_out[i, 0] = wx
        wind_out[i, 1] = wy
        z_before = z_m[i]
        mode = int(vertical[i, 0])
        target = vertical[i, 1]
        rate = vertical[i, 2]
        if mode == VM_CLIMB:
            z_m[i] = min(target, z_m[i] + rate * dt_s)
        elif mode == VM_LAND:
            z_m[i] = max(0.0, z_m[i] - rate * dt_s)
        elif mode == VM_HOVER and target > 0.0:
            z_m[i] += (target - z_m[i]) * min(1.0, 2.0 * dt_s)
        elif mode == VM_TO_ALT and target > 0.0:
            z_m[i] += min(rate * dt_s, max(-rate * dt_s, target - z_m[i]))
        vz_mps[i] = (z_m[i] - z_before) / dt_s
        vgx, vgy = ground_velocity(b, wx, wy)
        sensor_step(
            sensor_state[i], sensor_cfg, draws, t_s, b[V_THETA], vgx, vgy, vz_mps[i],
            z_m[i], out,
        )  # fmt: skip
        if out[SO_IMU] != 0.0:
            imu_step_kernel(
                est_f[i], est_cfg, est_ring[i], est_meta[i], t_s,
                out[SO_AX], out[SO_AY], out[SO_AZ], out[SO_GZ],
            )  # fmt: skip
        flow_out[i, 0] = FLOW_NONE
        if out[SO_FLOW] != 0.0:
            flows += 1
            flow_out[i, 1] = out[SO_FVX]
            flow_out[i, 2] = out[SO_FVY]
            quality = out[SO_FQ]
            if quality > 0.0 and quality >= flow_min_quality:
                flow_out[i, 0] = flow_step_kernel(
                    est_f[i], est_cfg, est_ring[i], est_meta[i], out[SO_FVX], out[SO_FVY]
                )
            else:
                flow_out[i, 0] = FLOW_INADMISSIBLE
    return flows


@njit(cache=True)
def estimate_errors(
    est_f: np.ndarray, bodies: np.ndarray, z_m: np.ndarray, slots: np.ndarray
) -> np.ndarray:
    """|estimated - true position| of each vehicle (``slots``: x, y, z in a filter state)."""
    out = np.empty(len(z_m))
    for i in range(len(z_m)):
        dx = est_f[i, slots[0]] - bodies[i, V_X]
        dy = est_f[i, slots[1]] - bodies[i, V_Y]
        dz = est_f[i, slots[2]] - z_m[i]
        out[i] = math.sqrt(dx * dx + dy * dy + dz * dz)
    return out


class FleetPhysics:
    """Stacked state of every vehicle's body, altitude, sensors and estimator."""

    def __init__(
        self,
        n: int,
        limits: np.ndarray,
        wind: np.ndarray,
        sensor_cfg: np.ndarray,
        estimator_template: OnboardEstimator,
    ) -> None:
        self.n = n
        self.limits = limits
        self.wind = wind
        self.sensor_cfg = sensor_cfg
        self.bodies = np.zeros((n, V_SIZE))
        self.wind_index = np.zeros(n, dtype=np.int64)
        self.formation = np.zeros(n)
        self.commands = np.zeros((n, 2))
        self.z_m = np.zeros(n)
        self.vz_mps = np.zeros(n)
        self.vertical = np.zeros((n, 3))
        self.sensor_state = np.zeros((n, SS_SIZE))
        f, cfg, ring, meta = estimator_template.arrays
        self.est_cfg = cfg
        self.est_f = np.zeros((n, *f.shape))
        self.est_ring = np.zeros((n, *ring.shape))
        self.est_meta = np.zeros((n, *meta.shape), dtype=meta.dtype)
        self.flow_out = np.zeros((n, 3))
        self.wind_now = np.zeros((n, 2))
        self.estimators: list[OnboardEstimator | None] = [None] * n
        self.generators: list[np.random.Generator | None] = [None] * n
        self._block = np.zeros((n, NOISE_BLOCK_TICKS, DRAW_WIDTH))
        self._row = NOISE_BLOCK_TICKS
        self.flow_min_quality = float(estimator_template.config.flow_min_quality)

    def attach(self, i: int, estimator: OnboardEstimator, rng: np.random.Generator) -> None:
        """Vehicle ``i``'s estimator keeps its state in the stacks; its noise comes from ``rng``."""
        estimator.adopt_arrays(self.est_f[i], self.est_ring[i], self.est_meta[i])
        self.estimators[i] = estimator
        self.generators[i] = rng

    @property
    def wind_scale(self) -> float:
        """The paper wind's scale (the gusts are not scaled)."""
        return float(self.wind[W_SCALE])

    @wind_scale.setter
    def wind_scale(self, scale: float) -> None:
        self.wind[W_SCALE] = float(scale)

    def step(self, t_s: float, dt_s: float) -> None:
        if self._row >= self._block.shape[1]:
            self._refill()
        row = self._row
        self._row += 1
        flows = advance_fleet(
            t_s, dt_s, self.bodies, self.limits, self.wind, self.wind_index, self.formation,
            self.commands, self.z_m, self.vz_mps, self.vertical, self.sensor_state,
            self.sensor_cfg, self._block, row, self.est_f, self.est_cfg, self.est_ring,
            self.est_meta, self.flow_min_quality, self.flow_out, self.wind_now,
        )  # fmt: skip
        if not flows:  # (flow comes at 50 Hz: most ticks have none)
            return
        for i, (code, vx, vy) in enumerate(self.flow_out.tolist()):
            if code == FLOW_NONE:
                continue
            est = self.estimators[i]
            assert est is not None  # (flow comes only from attached vehicles)
            if code == FLOW_INADMISSIBLE:
                est.flow_admissible(0, False, vx, vy)
            else:
                est.record_flow(t_s, vx, vy, int(code))

    def estimate_errors_m(self) -> list[float]:
        """Every vehicle's 3D distance between its estimator's position and its true one."""
        return estimate_errors(self.est_f, self.bodies, self.z_m, ESTIMATE_POSITION_SLOTS).tolist()

    def _refill(self) -> None:
        """The next block of draws, each vehicle's from its own generator (reproducible)."""
        for i, rng in enumerate(self.generators):
            assert rng is not None, f"vehicle {i} is not attached"
            rng.standard_normal(out=self._block[i])  # (the same draws as a new array's)
        self._row = 0
