"""Onboard sensor models from world truth: IMU (accelerometer + gyro) and optical flow.

Pure: the caller passes the true state and time; randomness comes from the
``numpy.random.Generator`` handed to the suite (one per vehicle, e.g.
``np.random.default_rng([seed, sysid])``), so a seed reproduces every sample.

Frames: world x east, y north, z up, heading CCW from +x (``sitl.world.dynamics``); body FLU
(x along the heading, y left, z up). The vehicle is level, so body = world rotated by the heading.

IMU semantics: a delta-velocity / delta-angle IMU. Between two samples the suite integrates
the true ground-velocity change (rotated into the body with the mid-interval heading) and the
heading change, and a sample reports their means over its interval: exactly what the world's
integrator did, so an ideal IMU dead-reckons the world's trajectory. The accelerometer reads
specific force (+g on z at rest). Vision poses come from the ground station over MAVLink and
are not produced here; :func:`vision_pose_from_truth` is a test helper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from firmware_model.layout import Layout
from sitl.world.dynamics import V_THETA, V_X, V_Y, ground_velocity

GRAVITY_MPS2 = 9.80665


def _wrap(angle_rad: float) -> float:
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


@dataclass(frozen=True)
class ImuConfig:
    """Accelerometer and gyro error model."""

    rate_hz: float = 200.0
    accel_noise_mps2: float = 0.05
    """White noise, std per sample at ``rate_hz`` (scaled by sqrt(rate) off-nominal)."""
    accel_bias_init_mps2: float = 0.05
    """Std of the turn-on bias, per body axis."""
    accel_bias_rw_mps2_per_sqrt_s: float = 0.001
    """Bias random walk (the slow drift)."""
    gyro_noise_rps: float = 0.005
    gyro_bias_init_rps: float = 0.003
    gyro_bias_rw_rps_per_sqrt_s: float = 1e-4
    gravity_mps2: float = GRAVITY_MPS2


@dataclass(frozen=True)
class FlowConfig:
    """Optical-flow (plus range finder) ground-velocity sensor."""

    rate_hz: float = 50.0
    noise_mps_per_m: float = 0.03
    """Velocity noise std per metre of height above ground."""
    noise_floor_mps: float = 0.005
    min_height_m: float = 0.3
    """Below this the sensor reports invalid (out of focus / range finder minimum)."""
    max_height_m: float = 30.0
    max_flow_rate_rps: float = 8.0
    """Angular flow |v| / h at which the sensor saturates (quality 0, invalid)."""
    ground_z_m: float = 0.0


@dataclass(frozen=True)
class SensorConfig:
    imu: ImuConfig = field(default_factory=ImuConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    flow_enabled: bool = True


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Mean body specific force and z rate over ``(t_s - dt_s, t_s]``."""

    t_s: float
    dt_s: float
    ax_mps2: float
    ay_mps2: float
    az_mps2: float
    gz_rps: float


@dataclass(frozen=True, slots=True)
class FlowSample:
    """Ground velocity in the body frame, from flow scaled by the measured height."""

    t_s: float
    vx_body_mps: float
    vy_body_mps: float
    height_m: float
    """Range-finder height above ground (true height here)."""
    quality: int
    """0-255 (MAVLink OPTICAL_FLOW convention); 0 when invalid."""
    valid: bool


class VisionPose(NamedTuple):
    """A motion-capture pose (world frame) captured at ``t_meas_s``, delivered later (a
    tuple: several times cheaper to make than a frozen dataclass, 200 per simulated s)."""

    t_meas_s: float
    t_arrival_s: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class SensorReadings:
    """What a :meth:`SensorSuite.sample` call produced (None: nothing due)."""

    imu: ImuSample | None
    flow: FlowSample | None


def vision_pose_from_truth(
    t_meas_s: float,
    vehicle: np.ndarray,
    z_m: float,
    rng: np.random.Generator,
    *,
    pos_noise_m: float = 0.003,
    yaw_noise_rad: float = 0.005,
    latency_s: float = 0.010,
) -> VisionPose:
    """A noisy vision pose of the true state at ``t_meas_s``, arriving ``latency_s`` later."""
    nx, ny, nz, nyaw = rng.standard_normal(4).tolist()  # (floats: cheaper than numpy scalars)
    return VisionPose(
        t_meas_s,
        t_meas_s + latency_s,
        vehicle.item(V_X) + pos_noise_m * nx,
        vehicle.item(V_Y) + pos_noise_m * ny,
        float(z_m) + pos_noise_m * nz,
        _wrap(vehicle.item(V_THETA) + yaw_noise_rad * nyaw),
    )


# sensor state slots (one float vector per vehicle)
_SS = Layout(
    "PRIMED",
    "VX",  # ground velocity at the previous call [m/s]
    "VY",
    "VZ",
    "THETA",  # heading at the previous call [rad]
    "T_IMU",  # time of the last IMU sample [s]
    "DVX",  # body delta-velocity accumulated since the last sample [m/s]
    "DVY",
    "DVZ",
    "DTH",  # heading change accumulated since the last sample [rad]
    "BAX",  # true accelerometer bias, body frame [m/s^2]
    "BAY",
    "BAZ",
    "BG",  # true gyro bias [rad/s]
    "T_FLOW",  # next flow sample time [s]
)
SS_PRIMED = _SS["PRIMED"]
SS_VX = _SS["VX"]
SS_VY = _SS["VY"]
SS_VZ = _SS["VZ"]
SS_THETA = _SS["THETA"]
SS_T_IMU = _SS["T_IMU"]
SS_DVX = _SS["DVX"]
SS_DVY = _SS["DVY"]
SS_DVZ = _SS["DVZ"]
SS_DTH = _SS["DTH"]
SS_BAX = _SS["BAX"]
SS_BAY = _SS["BAY"]
SS_BAZ = _SS["BAZ"]
SS_BG = _SS["BG"]
SS_T_FLOW = _SS["T_FLOW"]
SS_SIZE = _SS.size

# sensor configuration slots
_SC = Layout(
    "IMU_RATE",
    "ACC_NOISE",
    "ACC_BIAS_RW",
    "GYRO_NOISE",
    "GYRO_BIAS_RW",
    "GRAVITY",
    "FLOW_RATE",
    "FLOW_K",
    "FLOW_FLOOR",
    "FLOW_HMIN",
    "FLOW_HMAX",
    "FLOW_MAX_RATE",
    "GROUND_Z",
    "FLOW_ON",
)
SC_IMU_RATE = _SC["IMU_RATE"]
SC_ACC_NOISE = _SC["ACC_NOISE"]
SC_ACC_BIAS_RW = _SC["ACC_BIAS_RW"]
SC_GYRO_NOISE = _SC["GYRO_NOISE"]
SC_GYRO_BIAS_RW = _SC["GYRO_BIAS_RW"]
SC_GRAVITY = _SC["GRAVITY"]
SC_FLOW_RATE = _SC["FLOW_RATE"]
SC_FLOW_K = _SC["FLOW_K"]
SC_FLOW_FLOOR = _SC["FLOW_FLOOR"]
SC_FLOW_HMIN = _SC["FLOW_HMIN"]
SC_FLOW_HMAX = _SC["FLOW_HMAX"]
SC_FLOW_MAX_RATE = _SC["FLOW_MAX_RATE"]
SC_GROUND_Z = _SC["GROUND_Z"]
SC_FLOW_ON = _SC["FLOW_ON"]
SC_SIZE = _SC.size

# outputs of one call
_SO = Layout(
    "IMU",  # 1 when an IMU sample is due
    "DT",
    "AX",
    "AY",
    "AZ",
    "GZ",
    "FLOW",  # 1 when a flow sample is due
    "FVX",
    "FVY",
    "FH",
    "FQ",  # quality 0-255
)
SO_IMU = _SO["IMU"]
SO_DT = _SO["DT"]
SO_AX = _SO["AX"]
SO_AY = _SO["AY"]
SO_AZ = _SO["AZ"]
SO_GZ = _SO["GZ"]
SO_FLOW = _SO["FLOW"]
SO_FVX = _SO["FVX"]
SO_FVY = _SO["FVY"]
SO_FH = _SO["FH"]
SO_FQ = _SO["FQ"]
SO_SIZE = _SO.size

NOISE_WIDTH = 10  # standard normals per call: 8 for the IMU, 2 for the flow


def sensor_config_vector(config: SensorConfig) -> np.ndarray:
    """The ``SC_*`` vector of a configuration."""
    imu, flow = config.imu, config.flow
    cfg = np.zeros(SC_SIZE)
    cfg[SC_IMU_RATE] = imu.rate_hz
    cfg[SC_ACC_NOISE] = imu.accel_noise_mps2
    cfg[SC_ACC_BIAS_RW] = imu.accel_bias_rw_mps2_per_sqrt_s
    cfg[SC_GYRO_NOISE] = imu.gyro_noise_rps
    cfg[SC_GYRO_BIAS_RW] = imu.gyro_bias_rw_rps_per_sqrt_s
    cfg[SC_GRAVITY] = imu.gravity_mps2
    cfg[SC_FLOW_RATE] = flow.rate_hz
    cfg[SC_FLOW_K] = flow.noise_mps_per_m
    cfg[SC_FLOW_FLOOR] = flow.noise_floor_mps
    cfg[SC_FLOW_HMIN] = flow.min_height_m
    cfg[SC_FLOW_HMAX] = flow.max_height_m
    cfg[SC_FLOW_MAX_RATE] = flow.max_flow_rate_rps
    cfg[SC_GROUND_Z] = flow.ground_z_m
    cfg[SC_FLOW_ON] = 1.0 if config.flow_enabled else 0.0
    return cfg


def initial_sensor_state(config: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """A fresh ``SS_*`` vector with turn-on biases drawn from ``rng``."""
    state = np.zeros(SS_SIZE)
    state[SS_BAX : SS_BAZ + 1] = config.imu.accel_bias_init_mps2 * rng.standard_normal(3)
    state[SS_BG] = config.imu.gyro_bias_init_rps * rng.standard_normal()
    state[SS_T_FLOW] = -math.inf
    return state


@njit(cache=True)
def sensor_step(
    state: np.ndarray,
    cfg: np.ndarray,
    noise: np.ndarray,
    t_s: float,
    heading_rad: float,
    vx: float,
    vy: float,
    vz: float,
    z_m: float,
    out: np.ndarray,
) -> None:
    """Integrate the true motion since the last call; write the samples due into ``out``."""
    out[SO_IMU] = 0.0
    out[SO_FLOW] = 0.0
    if state[SS_PRIMED] == 0.0:
        state[SS_PRIMED] = 1.0
        state[SS_T_IMU] = t_s
        state[SS_T_FLOW] = t_s
    else:
        th_prev = state[SS_THETA]
        dth = math.atan2(math.sin(heading_rad - th_prev), math.cos(heading_rad - th_prev))
        mid = th_prev + 0.5 * dth
        dvx = vx - state[SS_VX]
        dvy = vy - state[SS_VY]
        c = math.cos(mid)
        s = math.sin(mid)
        state[SS_DVX] += c * dvx + s * dvy
        state[SS_DVY] += -s * dvx + c * dvy
        state[SS_DVZ] += vz - state[SS_VZ]
        state[SS_DTH] += dth
        if t_s - state[SS_T_IMU] >= (1.0 - 1e-6) / cfg[SC_IMU_RATE]:
            dt = t_s - state[SS_T_IMU]
            scale = math.sqrt(1.0 / (cfg[SC_IMU_RATE] * dt))
            acc = cfg[SC_ACC_NOISE] * scale
            out[SO_IMU] = 1.0
            out[SO_DT] = dt
            out[SO_AX] = state[SS_DVX] / dt + state[SS_BAX] + acc * noise[0]
            out[SO_AY] = state[SS_DVY] / dt + state[SS_BAY] + acc * noise[1]
            out[SO_AZ] = state[SS_DVZ] / dt + cfg[SC_GRAVITY] + state[SS_BAZ] + acc * noise[2]
            out[SO_GZ] = state[SS_DTH] / dt + state[SS_BG] + cfg[SC_GYRO_NOISE] * scale * noise[3]
            walk = cfg[SC_ACC_BIAS_RW] * math.sqrt(dt)
            state[SS_BAX] += walk * noise[4]
            state[SS_BAY] += walk * noise[5]
            state[SS_BAZ] += walk * noise[6]
            state[SS_BG] += cfg[SC_GYRO_BIAS_RW] * math.sqrt(dt) * noise[7]
            state[SS_T_IMU] = t_s
            state[SS_DVX] = 0.0
            state[SS_DVY] = 0.0
            state[SS_DVZ] = 0.0
            state[SS_DTH] = 0.0
    state[SS_VX] = vx
    state[SS_VY] = vy
    state[SS_VZ] = vz
    state[SS_THETA] = heading_rad
    if cfg[SC_FLOW_ON] != 0.0 and t_s >= state[SS_T_FLOW] - 1e-9:
        period = 1.0 / cfg[SC_FLOW_RATE]
        state[SS_T_FLOW] += period
        if state[SS_T_FLOW] <= t_s:
            state[SS_T_FLOW] = t_s + period
        h = z_m - cfg[SC_GROUND_Z]
        c = math.cos(heading_rad)
        s = math.sin(heading_rad)
        bx = c * vx + s * vy
        by = -s * vx + c * vy
        quality = 0.0
        if cfg[SC_FLOW_HMIN] <= h <= cfg[SC_FLOW_HMAX]:
            rate = math.hypot(bx, by) / h
            quality = float(round(255.0 * max(0.0, 1.0 - rate / cfg[SC_FLOW_MAX_RATE])))
        std = cfg[SC_FLOW_K] * max(h, 0.0) + cfg[SC_FLOW_FLOOR]
        out[SO_FLOW] = 1.0
        out[SO_FVX] = bx + std * noise[8]
        out[SO_FVY] = by + std * noise[9]
        out[SO_FH] = h
        out[SO_FQ] = quality


class NoiseBlocks:
    """Standard normals drawn from one generator in blocks, handed out a row at a time."""

    def __init__(self, rng: np.random.Generator, width: int, rows: int = 256) -> None:
        self.rng = rng
        self.width = width
        self.rows = rows
        self._block = np.empty((0, width))
        self._row = 0

    def next(self) -> np.ndarray:
        if self._row >= len(self._block):
            self._block = self.rng.standard_normal((self.rows, self.width))
            self._row = 0
        row = self._block[self._row]
        self._row += 1
        return row


class SensorSuite:
    """IMU + flow of one vehicle. Call :meth:`sample` after every world step.

    The IMU emits at most one sample per call, when its period has elapsed (exact 200 Hz
    when the world steps at 200 Hz or a multiple); the first call only primes the
    integrators. Flow emits when its period has elapsed. The model is ``sensor_step``
    (compiled), which the SITL's fleet kernel runs for every vehicle at once.
    """

    def __init__(self, config: SensorConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.cfg = sensor_config_vector(config)
        self.state = initial_sensor_state(config, rng)
        self.noise = NoiseBlocks(rng, NOISE_WIDTH)
        self._out = np.zeros(SO_SIZE)

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """True accelerometer bias, body frame (evolves)."""
        return self.state[SS_BAX : SS_BAZ + 1].copy()

    @property
    def gyro_bias_rps(self) -> float:
        """True gyro bias (evolves)."""
        return float(self.state[SS_BG])

    def sample(
        self,
        t_s: float,
        vehicle: np.ndarray,
        wind_x_mps: float,
        wind_y_mps: float,
        z_m: float,
        vz_mps: float = 0.0,
    ) -> SensorReadings:
        """Measurements due at ``t_s`` for a ``sitl.world.dynamics`` vehicle state and the mean
        wind.

        ``z_m`` / ``vz_mps`` are the true altitude and climb rate (the world is planar).
        """
        vx, vy = ground_velocity(vehicle, wind_x_mps, wind_y_mps)
        return self.sample_kinematics(t_s, float(vehicle[V_THETA]), vx, vy, z_m, vz_mps)

    def sample_kinematics(
        self,
        t_s: float,
        heading_rad: float,
        vx_mps: float,
        vy_mps: float,
        z_m: float,
        vz_mps: float = 0.0,
    ) -> SensorReadings:
        """Measurements due at ``t_s`` for the true heading, ground velocity and altitude."""
        out = self._out
        sensor_step(
            self.state, self.cfg, self.noise.next(), t_s, heading_rad, vx_mps, vy_mps,
            vz_mps, z_m, out,
        )  # fmt: skip
        return readings_from_outputs(t_s, out)


def readings_from_outputs(t_s: float, out: np.ndarray) -> SensorReadings:
    """The samples a ``sensor_step`` call produced."""
    imu = None
    if out[SO_IMU]:
        imu = ImuSample(
            t_s, float(out[SO_DT]), float(out[SO_AX]), float(out[SO_AY]), float(out[SO_AZ]),
            float(out[SO_GZ]),
        )  # fmt: skip
    flow = None
    if out[SO_FLOW]:
        quality = int(out[SO_FQ])
        flow = FlowSample(
            t_s, float(out[SO_FVX]), float(out[SO_FVY]), float(out[SO_FH]), quality, quality > 0
        )
    return SensorReadings(imu, flow)
