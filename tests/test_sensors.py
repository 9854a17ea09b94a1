"""Sensor models: kinematics, frames, noise statistics, rates, validity, determinism."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from sitl.world import dynamics as world
from sitl.world.sensors import (
    FlowConfig,
    ImuConfig,
    SensorConfig,
    SensorSuite,
    vision_pose_from_truth,
)


# reference formulas the compiled model must follow (FlowConfig docs)
def flow_noise_std_mps(config: FlowConfig, height_m: float) -> float:
    """Flow velocity noise std at ``height_m`` (reference)."""
    return config.noise_mps_per_m * max(height_m, 0.0) + config.noise_floor_mps


def flow_quality(config: FlowConfig, height_m: float, speed_mps: float) -> int:
    """Quality 0-255: 0 outside the height range, falling linearly with the flow rate."""
    if not config.min_height_m <= height_m <= config.max_height_m:
        return 0
    rate = speed_mps / height_m
    return int(round(255.0 * max(0.0, 1.0 - rate / config.max_flow_rate_rps)))


QUIET_IMU = ImuConfig(
    accel_noise_mps2=0.0,
    accel_bias_init_mps2=0.0,
    accel_bias_rw_mps2_per_sqrt_s=0.0,
    gyro_noise_rps=0.0,
    gyro_bias_init_rps=0.0,
    gyro_bias_rw_rps_per_sqrt_s=0.0,
)
QUIET = SensorConfig(
    imu=QUIET_IMU, flow=replace(FlowConfig(), noise_mps_per_m=0.0, noise_floor_mps=0.0)
)


def _circle(speed_mps: float, turn_rps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    vehicle = np.zeros(world.V_SIZE)
    vehicle[world.V_U] = speed_mps
    vehicle[world.V_OMEGA] = turn_rps
    vehicle[world.V_THETA] = 0.7
    limits = np.array([0.0, 2.0 * speed_mps, 2.0, 0.0, 0.0])
    wind = np.array([float(world.WIND_NONE), 1.0, 0.0, 1.0])
    return vehicle, limits, wind


def _step(vehicle: np.ndarray, limits: np.ndarray, wind: np.ndarray, dt: float) -> None:
    zero = (0.0, 0.0)
    world.step_vehicle(
        vehicle,
        limits,
        wind,
        dt,
        vehicle[world.V_U],
        vehicle[world.V_OMEGA],
        zero,
        zero,
        zero,
        0.0,
        0.0,
    )


@pytest.mark.parametrize(("speed", "turn"), [(0.5, 0.4), (20.0, 0.4)])
def test_noise_free_imu_on_a_circle(speed: float, turn: float) -> None:
    vehicle, limits, wind = _circle(speed, turn)
    suite = SensorSuite(QUIET, np.random.default_rng(0))
    samples = []
    for k in range(400):
        _step(vehicle, limits, wind, 0.005)
        r = suite.sample((k + 1) * 0.005, vehicle, 0.0, 0.0, 1.0)
        if r.imu is not None:
            samples.append(r.imu)
    assert len(samples) == 399  # the first call primes
    ax = np.array([s.ax_mps2 for s in samples])
    ay = np.array([s.ay_mps2 for s in samples])
    az = np.array([s.az_mps2 for s in samples])
    gz = np.array([s.gz_rps for s in samples])
    # centripetal acceleration points left (body +y) for a CCW turn; no along-track part
    np.testing.assert_allclose(ay, speed * turn, rtol=1e-4)
    np.testing.assert_allclose(ax, 0.0, atol=1e-6 * speed * turn + 1e-9)
    np.testing.assert_allclose(az, QUIET_IMU.gravity_mps2, rtol=1e-12)
    np.testing.assert_allclose(gz, turn, rtol=1e-9)
    assert all(abs(s.dt_s - 0.005) < 1e-12 for s in samples)


def test_ideal_imu_dead_reckons_the_world() -> None:
    """Delta-velocity semantics: integrating noise-free samples reproduces the trajectory."""
    vehicle, limits, wind = _circle(20.0, 0.3)
    wind = np.array([float(world.WIND_PAPER), 1.0, 0.0, 1.0])
    suite = SensorSuite(QUIET, np.random.default_rng(0))
    t = 0.0
    dt = 0.005
    wx, wy = world.mean_wind(wind, 0, t)
    suite.sample(t, vehicle, wx, wy, 1.0)
    x, y, th = vehicle[world.V_X], vehicle[world.V_Y], vehicle[world.V_THETA]
    vx, vy = world.ground_velocity(vehicle, wx, wy)
    for k in range(2000):
        w_cmd = 0.3 * (1.0 + 0.5 * math.sin(0.5 * t))
        world.step_vehicle(
            vehicle,
            limits,
            wind,
            dt,
            20.0,
            w_cmd,
            world.mean_wind(wind, 0, t),
            world.mean_wind(wind, 0, t + dt / 2),
            world.mean_wind(wind, 0, t + dt),
            0.0,
            0.0,
        )
        t = (k + 1) * dt
        s = suite.sample(t, vehicle, *world.mean_wind(wind, 0, t), 1.0).imu
        mid = th + 0.5 * s.gz_rps * s.dt_s
        awx = math.cos(mid) * s.ax_mps2 - math.sin(mid) * s.ay_mps2
        awy = math.sin(mid) * s.ax_mps2 + math.cos(mid) * s.ay_mps2
        x += vx * dt + 0.5 * awx * dt * dt
        y += vy * dt + 0.5 * awy * dt * dt
        vx += awx * dt
        vy += awy * dt
        th += s.gz_rps * dt
    # 10 s and 200 m of pure integration: 3e-5 m measured
    assert math.hypot(x - vehicle[world.V_X], y - vehicle[world.V_Y]) < 1e-3
    tvx, tvy = world.ground_velocity(vehicle, *world.mean_wind(wind, 0, t))
    assert math.hypot(vx - tvx, vy - tvy) < 1e-6
    assert abs(math.remainder(th - vehicle[world.V_THETA], 2 * math.pi)) < 1e-9


def test_imu_noise_and_bias_statistics() -> None:
    cfg = SensorConfig(imu=replace(ImuConfig(), accel_bias_rw_mps2_per_sqrt_s=0.0))
    suite = SensorSuite(cfg, np.random.default_rng(1))
    vehicle = np.zeros(world.V_SIZE)
    bias = suite.accel_bias_mps2.copy()
    gbias = suite.gyro_bias_rps
    samples = [suite.sample(k * 0.005, vehicle, 0.0, 0.0, 1.0).imu for k in range(4001)][1:]
    ax = np.array([s.ax_mps2 for s in samples])
    az = np.array([s.az_mps2 for s in samples])
    gz = np.array([s.gz_rps for s in samples])
    assert abs(np.std(ax) - 0.05) < 0.005 and abs(np.std(gz) - 0.005) < 0.0005
    assert abs(np.mean(ax) - bias[0]) < 0.005
    assert abs(np.mean(az) - 9.80665 - bias[2]) < 0.005
    assert abs(np.mean(gz) - gbias) < 0.001  # includes the (small) random walk


def test_bias_drifts_slowly() -> None:
    cfg = SensorConfig(imu=ImuConfig())
    drifts = []
    for seed in range(20):
        suite = SensorSuite(cfg, np.random.default_rng(seed))
        b0 = suite.accel_bias_mps2.copy()
        vehicle = np.zeros(world.V_SIZE)
        for k in range(2001):  # 10 s
            suite.sample(k * 0.005, vehicle, 0.0, 0.0, 1.0)
        drifts.append(suite.accel_bias_mps2[0] - b0[0])
    expected = cfg.imu.accel_bias_rw_mps2_per_sqrt_s * math.sqrt(10.0)
    assert 0.5 * expected < float(np.std(drifts)) < 1.6 * expected


@pytest.mark.parametrize(("world_hz", "imu_count", "flow_count"), [(200, 200, 50), (1000, 200, 50)])
def test_rates(world_hz: int, imu_count: int, flow_count: int) -> None:
    suite = SensorSuite(SensorConfig(), np.random.default_rng(2))
    vehicle = np.zeros(world.V_SIZE)
    imu = flow = 0
    for k in range(world_hz + 1):  # t = 0 .. 1 s inclusive
        r = suite.sample(k / world_hz, vehicle, 0.0, 0.0, 1.0)
        imu += r.imu is not None
        flow += r.flow is not None
    assert imu == imu_count
    assert flow_count <= flow <= flow_count + 1


def test_slow_world_gives_longer_imu_intervals() -> None:
    suite = SensorSuite(SensorConfig(), np.random.default_rng(2))
    vehicle = np.zeros(world.V_SIZE)
    samples = [suite.sample(k * 0.01, vehicle, 0.0, 0.0, 1.0).imu for k in range(11)][1:]
    assert all(s is not None and abs(s.dt_s - 0.01) < 1e-12 for s in samples)


def test_flow_frame_noise_and_validity() -> None:
    vehicle = np.zeros(world.V_SIZE)
    vehicle[world.V_THETA] = math.pi / 2  # heading north
    vehicle[world.V_U] = 1.0
    suite = SensorSuite(QUIET, np.random.default_rng(3))
    f = suite.sample(0.0, vehicle, 0.2, 0.0, 1.0).flow  # 0.2 m/s east wind: drift to the right
    assert f is not None and f.valid and f.quality > 0
    assert f.vx_body_mps == pytest.approx(1.0) and f.vy_body_mps == pytest.approx(-0.2)
    cfg = FlowConfig()
    for h, std in ((1.0, 0.035), (3.0, 0.095)):
        assert flow_noise_std_mps(cfg, h) == pytest.approx(std)
        noisy = SensorSuite(SensorConfig(), np.random.default_rng(4))
        vs = []
        for k in range(2000):
            r = noisy.sample(k * 0.02, vehicle, 0.0, 0.0, h).flow
            vs.append(r.vx_body_mps)
        assert abs(np.std(vs) - std) < 0.1 * std
    assert flow_quality(cfg, 0.2, 0.5) == 0  # below the minimum height
    assert flow_quality(cfg, 40.0, 0.5) == 0  # above the range
    assert flow_quality(cfg, 1.0, 9.0) == 0  # saturated
    assert 0 < flow_quality(cfg, 5.0, 20.0) < 255
    low = SensorSuite(SensorConfig(), np.random.default_rng(5)).sample(0.0, vehicle, 0, 0, 0.1)
    assert low.flow is not None and not low.flow.valid and low.flow.quality == 0
    off = SensorSuite(SensorConfig(flow_enabled=False), np.random.default_rng(5))
    assert off.sample(0.0, vehicle, 0.0, 0.0, 1.0).flow is None


def test_vision_pose_helper() -> None:
    vehicle = np.zeros(world.V_SIZE)
    vehicle[world.V_X] = 1.0
    vehicle[world.V_THETA] = math.pi - 1e-4
    rng = np.random.default_rng(6)
    poses = [vision_pose_from_truth(1.0, vehicle, 1.5, rng, latency_s=0.008) for _ in range(3000)]
    assert all(p.t_arrival_s == pytest.approx(1.008) and p.t_meas_s == 1.0 for p in poses)
    xs = np.array([p.x_m for p in poses])
    assert abs(np.mean(xs) - 1.0) < 3e-4 and abs(np.std(xs) - 0.003) < 3e-4
    assert all(-math.pi < p.yaw_rad <= math.pi for p in poses)
    yaw_err = np.array(
        [math.remainder(p.yaw_rad - vehicle[world.V_THETA], 2 * math.pi) for p in poses]
    )
    assert abs(np.std(yaw_err) - 0.005) < 5e-4


def test_determinism() -> None:
    def run(seed: int) -> list[float]:
        suite = SensorSuite(SensorConfig(), np.random.default_rng(seed))
        vehicle, limits, wind = _circle(0.5, 0.4)
        out = []
        for k in range(200):
            _step(vehicle, limits, wind, 0.005)
            r = suite.sample((k + 1) * 0.005, vehicle, 0.0, 0.0, 1.0)
            if r.imu is not None:
                out += [r.imu.ax_mps2, r.imu.gz_rps]
            if r.flow is not None:
                out += [r.flow.vx_body_mps]
        return out

    assert run(7) == run(7)
    assert run(7) != run(8)
