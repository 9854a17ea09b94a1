"""Onboard estimator: accuracy, delayed vision, gating, health, determinism, cost.

A unicycle from ``sitl.world`` flies a perturbed circle (turn rate modulated, so the path is
egg/ellipse-shaped) at lab scale (0.5 m/s, 1 m altitude) and paper scale (20 m/s, 5 m, the
paper's wind); ``sitl.sensors`` supplies IMU (200 Hz) and flow (50 Hz); vision fixes at
40 Hz with 3 mm noise and 10 ms latency are taken at instants off the IMU grid.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model.estimator import (
    A_BB,
    A_P,
    A_PP,
    A_SIZE,
    C_GRAVITY,
    C_SIZE,
    F_AX,
    F_SIZE,
    HEALTH_DIVERGED,
    HEALTH_FLOW_OK,
    HEALTH_IMU_OK,
    HEALTH_VISION_OK,
    EstimatorConfig,
    EstimatorHealth,
    OnboardEstimator,
    VisionOutcome,
    predict_kernel,
)
from sitl import world
from sitl.sensors import SensorConfig, SensorSuite, vision_pose_from_truth

DT_S = 0.005


@dataclass(frozen=True)
class Scale:
    speed_mps: float
    turn_rps: float
    z_m: float
    gust_std_mps: float
    wind_model: int


SCALES = {
    "lab": Scale(0.5, 0.4, 1.0, 0.05, world.WIND_NONE),
    "paper": Scale(20.0, 0.4, 5.0, 0.2, world.WIND_PAPER),
}


@dataclass
class Flight:
    t_s: np.ndarray
    err: np.ndarray
    """Columns: ex, ey, ez [m], evx, evy [m/s], eyaw [rad]."""
    std: np.ndarray
    """Columns: filter 1-sigma of x, y [m]."""
    est: OnboardEstimator
    t_init_s: float
    outcomes: list[tuple[float, VisionOutcome]] = field(default_factory=list)
    health: list[EstimatorHealth] = field(default_factory=list)
    health_bits: list[int] = field(default_factory=list)  # health_bits() at the same times
    states: list[tuple[float, ...]] = field(default_factory=list)

    def window(self, t0_s: float, t1_s: float = math.inf) -> np.ndarray:
        return (self.t_s >= t0_s) & (self.t_s < t1_s)

    def pos_rms_m(self, mask: np.ndarray) -> float:
        return float(np.sqrt(np.mean(self.err[mask, 0] ** 2 + self.err[mask, 1] ** 2)))

    def vel_rms_mps(self, mask: np.ndarray) -> float:
        return float(np.sqrt(np.mean(self.err[mask, 3] ** 2 + self.err[mask, 4] ** 2)))

    def pos_max_m(self, mask: np.ndarray) -> float:
        return float(np.max(np.hypot(self.err[mask, 0], self.err[mask, 1])))


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def fly(
    scale: str = "lab",
    seed: int = 1,
    duration_s: float = 8.0,
    *,
    config: EstimatorConfig | None = None,
    estimator: OnboardEstimator | None = None,
    flow: bool = True,
    z_m: float | None = None,
    vision_hz: float = 40.0,
    latency_s: float = 0.010,
    vision_ok: Callable[[float], bool] = lambda t: True,
    vision_offset_m: Callable[[float], float] = lambda t: 0.0,
    vision_yaw_offset_rad: Callable[[float], float] = lambda t: 0.0,
    imu_until_s: float = math.inf,
    log_health: bool = False,
) -> Flight:
    """Fly, sense, estimate; errors are sampled after every IMU step."""
    sc = SCALES[scale]
    z = sc.z_m if z_m is None else z_m
    rng = np.random.default_rng(seed)
    vision_rng = np.random.default_rng([seed, 7])
    vehicle = np.zeros(world.V_SIZE)
    vehicle[world.V_X] = 1.0
    vehicle[world.V_THETA] = 0.3
    vehicle[world.V_U] = sc.speed_mps
    vehicle[world.V_OMEGA] = sc.turn_rps
    limits = np.array([0.0, 2.0 * sc.speed_mps, 2.0, 0.2, 0.1])
    wind = np.array([float(sc.wind_model), 1.0, sc.gust_std_mps, 2.0])
    suite = SensorSuite(SensorConfig(flow_enabled=flow), rng)
    est = estimator or OnboardEstimator(config)
    pending = []
    next_vision_s = 0.1017
    rows, stds, times = [], [], []
    flight = Flight(np.zeros(0), np.zeros((0, 6)), np.zeros((0, 2)), est, math.nan)
    for k in range(int(round(duration_s / DT_S))):
        t0 = k * DT_S
        t = (k + 1) * DT_S
        w_cmd = sc.turn_rps * (1.0 + 0.5 * math.sin(2.0 * sc.turn_rps * t0))
        gust = rng.standard_normal(2)
        before = vehicle.copy()
        world.step_vehicle(
            vehicle,
            limits,
            wind,
            DT_S,
            sc.speed_mps,
            w_cmd,
            world.mean_wind(wind, 0, t0),
            world.mean_wind(wind, 0, t0 + 0.5 * DT_S),
            world.mean_wind(wind, 0, t),
            gust[0],
            gust[1],
        )
        wx, wy = world.mean_wind(wind, 0, t)
        readings = suite.sample(t, vehicle, wx, wy, z)
        if readings.imu is not None and t <= imu_until_s:
            s = readings.imu
            est.predict_imu(s.t_s, s.ax_mps2, s.ay_mps2, s.az_mps2, s.gz_rps)
        if readings.flow is not None and t <= imu_until_s:
            f = readings.flow
            est.update_flow(f.t_s, f.vx_body_mps, f.vy_body_mps, f.quality, f.valid)
        while next_vision_s <= t + 1e-12:
            # truth at the capture instant, interpolated inside the world step
            a = (next_vision_s - t0) / DT_S
            truth = before + a * (vehicle - before)
            dth = _wrap(vehicle[world.V_THETA] - before[world.V_THETA])
            truth[world.V_THETA] = before[world.V_THETA] + a * dth
            pose = vision_pose_from_truth(next_vision_s, truth, z, vision_rng, latency_s=latency_s)
            if vision_ok(next_vision_s):
                pending.append(pose)
            next_vision_s += 1.0 / vision_hz
        while pending and pending[0].t_arrival_s <= t + 1e-12 and t <= imu_until_s:
            p = pending.pop(0)
            outcome = est.update_vision(
                p.t_meas_s,
                p.x_m + vision_offset_m(p.t_meas_s),
                p.y_m,
                p.z_m,
                p.yaw_rad + vision_yaw_offset_rad(p.t_meas_s),
            )
            flight.outcomes.append((p.t_meas_s, outcome))
            if outcome == VisionOutcome.INITIALISED:
                flight.t_init_s = t
        if log_health:
            flight.health.append(est.health(t))
            flight.health_bits.append(est.health_bits(t))
        if est.initialised and t <= imu_until_s:
            x, y, ze, vx, vy, _, yaw, _ = est.estimate()
            tvx, tvy = world.ground_velocity(vehicle, wx, wy)
            rows.append(
                (
                    x - vehicle[world.V_X],
                    y - vehicle[world.V_Y],
                    ze - z,
                    vx - tvx,
                    vy - tvy,
                    _wrap(yaw - vehicle[world.V_THETA]),
                )
            )
            sx, sy = est.std()[:2]
            stds.append((sx, sy))
            times.append(t)
            flight.states.append(est.estimate())
    flight.t_s = np.array(times)
    flight.err = np.array(rows).reshape(-1, 6)
    flight.std = np.array(stds).reshape(-1, 2)
    return flight


# ------------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("scale", ["lab", "paper"])
@pytest.mark.parametrize("flow", [True, False])
def test_converges_after_first_vision_fix(scale: str, flow: bool) -> None:
    f = fly(scale, seed=3, duration_s=2.0, flow=flow, log_health=True)
    assert f.outcomes[0][1] == VisionOutcome.INITIALISED
    assert f.health[0].bits & HEALTH_DIVERGED and not f.health[0].initialised
    settled = f.window(f.t_init_s + 0.5)
    assert f.pos_max_m(settled) < 0.01
    assert np.max(np.hypot(f.err[settled, 3], f.err[settled, 4])) < 0.1
    assert np.max(np.abs(f.err[settled, 5])) < 0.01
    h = f.est.health()
    assert h.position_ok and h.vision_ok and h.imu_ok and h.flow_ok == flow
    assert h.resets == 0


@pytest.mark.parametrize("scale", ["lab", "paper"])
def test_accuracy_with_vision_imu_flow(scale: str) -> None:
    f = fly(scale, seed=1, duration_s=10.0)
    m = f.window(2.0)
    pos_rms = f.pos_rms_m(m)
    vel_rms = f.vel_rms_mps(m)
    yaw_rms = float(np.sqrt(np.mean(f.err[m, 5] ** 2)))
    print(f"{scale}: pos {pos_rms * 1e3:.2f} mm vel {vel_rms * 1e3:.1f} mm/s yaw {yaw_rms:.4f}")
    assert pos_rms <= 0.01  # the requirement; measured ~1.5 mm
    assert pos_rms <= 0.003
    assert vel_rms <= 0.015
    assert yaw_rms <= 0.002
    assert float(np.sqrt(np.mean(f.err[m, 2] ** 2))) <= 0.003
    h = f.est.health()
    # a consistent filter: mean NIS of a 3-D fix ~ 3, almost nothing gated, std ~ error
    assert 2.0 <= h.vision_nis_mean <= 4.0
    assert h.vision_rejected + h.flow_rejected <= 0.01 * (h.vision_accepted + h.flow_accepted)
    ratio = pos_rms / float(np.sqrt(np.mean(f.std[m, 0] ** 2 + f.std[m, 1] ** 2)))
    assert 0.6 <= ratio <= 1.5


@pytest.mark.parametrize("scale", ["lab", "paper"])
@pytest.mark.parametrize("flow", [True, False])
def test_vision_dropout_bridged(scale: str, flow: bool) -> None:
    gap = (5.0, 6.0)
    f = fly(
        scale,
        seed=2,
        duration_s=7.0,
        flow=flow,
        vision_ok=lambda t: not gap[0] <= t < gap[1],
        log_health=True,
    )
    during = f.window(gap[0] + 0.05, gap[1] + 0.01)
    drift = f.pos_max_m(during)
    print(f"{scale} flow={flow}: drift over a 1 s vision gap {drift * 1e3:.1f} mm")
    assert drift < 0.03
    # the covariance grows and covers the drift
    assert np.all(np.hypot(f.err[during, 0], f.err[during, 1]) < 4.0 * f.std[during, 0] + 1e-3)
    assert f.std[during, 0][-1] > 3.0 * f.std[f.window(4.0, 5.0), 0].mean()
    # vision_ok drops, flow_ok holds, not diverged; back to normal after the gap
    hs = [h for h in f.health if gap[0] + 0.3 < h.now_s < gap[1]]
    assert hs and not any(h.vision_ok for h in hs) and not any(h.diverged for h in hs)
    assert all(h.flow_ok == flow and h.imu_ok for h in hs)
    assert f.pos_max_m(f.window(gap[1] + 0.5)) < 0.01
    assert f.est.health().vision_ok


def test_vision_outlier_is_gated_and_counted() -> None:
    t_bad = 4.0

    def jump(t: float) -> float:
        return 1.0 if abs(t - t_bad) < 0.0125 else 0.0

    clean = fly("lab", seed=4, duration_s=6.0)
    f = fly("lab", seed=4, duration_s=6.0, vision_offset_m=jump)
    rejected = [t for t, o in f.outcomes if o == VisionOutcome.REJECTED]
    assert len(rejected) == 1 and abs(rejected[0] - t_bad) < 0.0125
    assert f.est.health().vision_rejected == clean.est.health().vision_rejected + 1
    assert f.pos_max_m(f.window(2.0)) < 0.01
    assert f.est.health().resets == 0


def test_yaw_outlier_gated_separately() -> None:
    flip = lambda t: math.pi if abs(t - 3.0) < 0.0125 else 0.0  # noqa: E731
    clean = fly("lab", seed=5, duration_s=4.0).est.health()
    f = fly("lab", seed=5, duration_s=4.0, vision_yaw_offset_rad=flip)
    h = f.est.health()
    assert h.yaw_rejected == clean.yaw_rejected + 1
    assert h.vision_rejected == clean.vision_rejected  # the position part was fused
    assert float(np.max(np.abs(f.err[f.window(1.0), 5]))) < 0.01


def test_persistent_jump_flags_divergence_then_resets() -> None:
    """A re-origined mocap frame: every fix from t = 3 s is 0.5 m off."""
    f = fly(
        "paper",
        seed=6,
        duration_s=5.0,
        vision_offset_m=lambda t: 0.5 if t >= 3.0 else 0.0,
        log_health=True,
    )
    kinds = [o for t, o in f.outcomes if t >= 3.0]
    assert kinds[0] == VisionOutcome.REJECTED
    assert VisionOutcome.RESET in kinds
    assert f.est.health().resets == 1
    assert any(h.diverged for h in f.health if 3.25 < h.now_s < 3.5)
    assert not f.health[-1].diverged
    settled = f.window(4.3)
    ex = f.err[settled, 0] - 0.5
    assert float(np.max(np.hypot(ex, f.err[settled, 1]))) < 0.02


def test_a_velocity_step_in_one_sample_keeps_the_fixes_in() -> None:
    """A paper-scale body at rest jumps to 20 m/s in one IMU sample (the kinematic world
    model changes the velocity at the start of a step): the constant-acceleration
    prediction is u dt^2 / 2 = 5 cm short, the covariance says so, the next fixes are
    fused, and the estimate is never DIVERGED (the FC would fail safe on it)."""
    est = OnboardEstimator()
    rng = np.random.default_rng(11)
    g = est.config.gravity_mps2
    x_m, v_mps, z_m = 0.0, 0.0, 1.5
    next_fix_s, t_step_s = 0.1, 2.0
    outcomes = []
    for k in range(1, int(round(4.0 / DT_S)) + 1):
        t = k * DT_S
        v_new = 20.0 if t > t_step_s + 1e-9 else 0.0
        ax, v_mps = (v_new - v_mps) / DT_S, v_new
        x_m += v_mps * DT_S  # the world's step: the new velocity over the whole step
        assert est.predict_imu(t, ax, 0.0, g, 0.0)
        if t + 1e-9 >= next_fix_s:
            next_fix_s += 0.025
            noise = 0.003 * rng.standard_normal(3)
            outcome = est.update_vision(t, x_m + noise[0], noise[1], z_m + noise[2], 0.0)
            outcomes.append((t, outcome))
            if t > 1.0:  # (converged from the first fixes)
                assert est.fault(t) == "", (t, est.fault(t))
    after = [o for t, o in outcomes if t_step_s < t <= t_step_s + 0.5]  # (the reset's wait)
    assert len(after) == 20 and all(o is VisionOutcome.ACCEPTED for o in after), after
    assert est.health().resets == 0
    assert abs(est.estimate()[0] - x_m) < 0.01


# ------------------------------------------------------------------------- delay handling


@pytest.mark.parametrize(("scale", "factor"), [("lab", 0.5), ("paper", 0.05)])
def test_delay_compensation_beats_naive_update(scale: str, factor: float) -> None:
    good = fly(scale, seed=7, duration_s=6.0)
    naive = fly(scale, seed=7, duration_s=6.0, config=EstimatorConfig(compensate_delay=False))
    m = good.window(2.0)
    rms_good = good.pos_rms_m(m)
    rms_naive = naive.pos_rms_m(naive.window(2.0))
    print(f"{scale}: delayed update {rms_good * 1e3:.2f} mm vs naive {rms_naive * 1e3:.2f} mm")
    assert rms_good < factor * rms_naive


def test_delayed_fixes_reach_the_undelayed_state() -> None:
    """Re-propagation is exact: a fix fused late equals the same fix fused on time."""
    # vision stops at 2.5 s; at 3 s both filters have fused the same fixes
    on_time = fly("paper", seed=8, duration_s=3.0, latency_s=0.0, vision_ok=lambda t: t < 2.5)
    late = fly("paper", seed=8, duration_s=3.0, latency_s=0.040, vision_ok=lambda t: t < 2.5)
    assert on_time.est.health().vision_accepted == late.est.health().vision_accepted
    np.testing.assert_allclose(on_time.states[-1], late.states[-1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(on_time.est.std(), late.est.std(), rtol=1e-9)


def test_stale_and_out_of_order_fixes() -> None:
    est = OnboardEstimator(EstimatorConfig(history_s=0.2))
    assert est.update_vision(0.0, 0.0, 0.0, 1.0, 0.0) == VisionOutcome.INVALID  # no IMU yet
    t = 0.0
    for _ in range(100):
        t += DT_S
        est.predict_imu(t, 0.0, 0.0, 9.80665, 0.0)
    assert est.update_vision(t - 0.3, 0.0, 0.0, 1.0, 0.0) == VisionOutcome.STALE  # too old
    assert not est.initialised
    assert est.update_vision(t - 0.05, 0.0, 0.0, 1.0, 0.0) == VisionOutcome.INITIALISED
    assert est.update_vision(t - 0.06, 0.0, 0.0, 1.0, 0.0) == VisionOutcome.STALE  # reordered
    assert est.update_vision(t - 0.01, 0.0, 0.0, 1.0, 0.0) == VisionOutcome.ACCEPTED
    assert est.update_vision(t + 0.5, 0.0, 0.0, 1.0, 0.0) == VisionOutcome.ACCEPTED  # future
    assert est.health().vision_stale == 2
    assert est.update_vision(t, math.nan, 0.0, 1.0, 0.0) == VisionOutcome.INVALID


# ------------------------------------------------------------------------- health


def test_health_flags_follow_timeouts() -> None:
    cfg = EstimatorConfig()
    f = fly("lab", seed=9, duration_s=4.0, vision_ok=lambda t: t < 3.0, log_health=True)
    times = np.array([h.now_s for h in f.health])

    def at(t: float) -> EstimatorHealth:
        return f.health[int(np.argmin(np.abs(times - t)))]

    assert f.health_bits == [h.bits for h in f.health]  # the cheap path agrees throughout
    assert at(2.9).vision_ok and at(2.9).flow_ok and at(2.9).imu_ok
    assert at(2.9).bits == HEALTH_VISION_OK | HEALTH_FLOW_OK | HEALTH_IMU_OK
    last_fix = max(t for t, o in f.outcomes if o == VisionOutcome.ACCEPTED)
    assert at(last_fix + cfg.vision_timeout_s - 0.01).vision_ok
    assert not at(last_fix + cfg.vision_timeout_s + 0.01).vision_ok
    h = at(3.9)
    assert h.flow_ok and not h.diverged and h.position_ok
    assert h.bits == HEALTH_FLOW_OK | HEALTH_IMU_OK
    # the IMU stops: health at a later 'now' reports it
    assert f.est.health(f.est.time_s + 0.01).imu_ok
    assert not f.est.health(f.est.time_s + cfg.imu_timeout_s + 0.01).imu_ok
    assert not f.est.health(f.est.time_s + 1.0).flow_ok
    late = f.est.time_s + cfg.imu_timeout_s + 0.01
    assert f.est.health_bits(late) == f.est.health(late).bits


def test_flow_invalid_below_min_height() -> None:
    f = fly("lab", seed=10, duration_s=2.0, z_m=0.2)
    h = f.est.health()
    assert h.flow_accepted == 0 and h.flow_invalid > 40
    assert not h.flow_ok and h.vision_ok and h.position_ok


def test_diverged_without_any_aiding() -> None:
    cfg = EstimatorConfig(max_pos_std_m=0.05)
    f = fly(
        "lab",
        seed=11,
        duration_s=8.0,
        config=cfg,
        flow=False,
        vision_ok=lambda t: t < 2.0,
        log_health=True,
    )
    # (while converging from the first fix without flow the velocity std is large: diverged)
    assert f.health_bits == [h.bits for h in f.health]  # the cheap path agrees, diverged too
    assert not any(h.diverged for h in f.health if 1.0 < h.now_s < 2.5)
    first = next(h.now_s for h in f.health if h.diverged and h.now_s > 1.0)
    assert 2.5 < first < 8.0
    assert f.health[-1].diverged and f.health[-1].bits & HEALTH_DIVERGED
    assert not f.health[-1].position_ok


def test_health_bits_match_dialect() -> None:
    from firmware_model.mavlink import dialect

    assert HEALTH_VISION_OK == dialect.FORMATION_ESTIMATOR_HEALTH_VISION_OK
    assert HEALTH_FLOW_OK == dialect.FORMATION_ESTIMATOR_HEALTH_FLOW_OK
    assert HEALTH_IMU_OK == dialect.FORMATION_ESTIMATOR_HEALTH_IMU_OK
    assert HEALTH_DIVERGED == dialect.FORMATION_ESTIMATOR_HEALTH_DIVERGED


def test_imu_input_validation_and_config_errors() -> None:
    est = OnboardEstimator()
    assert est.predict_imu(0.01, 0.0, 0.0, 9.8, 0.0)
    assert not est.predict_imu(0.01, 0.0, 0.0, 9.8, 0.0)  # not increasing
    assert not est.predict_imu(0.02, math.nan, 0.0, 9.8, 0.0)
    assert est.health().imu_rejected == 2
    with pytest.raises(ValueError, match="vision_timeout_s"):
        EstimatorConfig(vision_timeout_s=0.0)


# ------------------------------------------------------------------------- kernels


def _dense_block(f: np.ndarray, o: int) -> np.ndarray:
    pp, pv, pb, vv, vb, bb = f[o + 3 : o + 9]
    return np.array([[pp, pv, pb], [pv, vv, vb], [pb, vb, bb]])


@settings(max_examples=40, deadline=None, database=None)
@given(
    dt=st.floats(1e-4, 0.05),
    seed=st.integers(0, 2**31 - 1),
)
def test_axis_predict_matches_dense_reference(dt: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    f = np.zeros(F_SIZE)
    for o in (0, 9, 18):
        m = rng.standard_normal((3, 3))
        p = m @ m.T + 1e-3 * np.eye(3)
        f[o : o + 3] = rng.standard_normal(3)
        f[o + 3 : o + 9] = (p[0, 0], p[0, 1], p[0, 2], p[1, 1], p[1, 2], p[2, 2])
    cfg = np.zeros(C_SIZE)
    cfg[:4] = (1e-4, 1e-4, 1e-5, 1e-6)
    cfg[C_GRAVITY] = 9.80665
    f0 = f.copy()
    predict_kernel(f, cfg, dt, 0.0, 0.0, 9.80665, 0.0)  # no rotation, zero net z accel
    h = 0.5 * dt * dt
    F = np.array([[1.0, dt, -h], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    q = cfg[0] + cfg[1]
    Q = q * np.array([[dt**3 / 3, dt**2 / 2, 0], [dt**2 / 2, dt, 0], [0, 0, 0]])
    Q[2, 2] = cfg[2] * dt
    for o in (0, 9, 18):
        timing = np.zeros((3, 3))
        timing[0, 0] = (h * f0[o + 2]) ** 2  # the net acceleration is minus the bias
        expected = F @ _dense_block(f0, o) @ F.T + Q + timing
        np.testing.assert_allclose(_dense_block(f, o), expected, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(f[o : o + 3], F @ f0[o : o + 3], rtol=1e-12, atol=1e-12)


@settings(max_examples=25, deadline=None, database=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(20, 200))
def test_covariance_stays_positive_definite(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    est = OnboardEstimator()
    t = 0.0
    for _ in range(5):
        t += DT_S
        est.predict_imu(t, 0.0, 0.0, 9.80665, 0.0)
    est.update_vision(t, 0.0, 0.0, 1.0, 0.0)
    for _ in range(n):
        t += float(rng.uniform(0.001, 0.02))
        a = rng.normal(0.0, 3.0, 3)
        est.predict_imu(t, a[0], a[1], 9.80665 + a[2], float(rng.normal(0.0, 1.0)))
        r = rng.uniform()
        if r < 0.3:
            est.update_flow(t, *rng.normal(0.0, 1.0, 2))
        elif r < 0.5:
            lag = float(rng.uniform(0.0, 0.1))
            est.update_vision(t - lag, *rng.normal(0.0, 0.05, 3), float(rng.normal(0, 0.1)))
    f = est._f
    for o in (0, A_SIZE, 2 * A_SIZE):
        assert np.all(np.linalg.eigvalsh(_dense_block(f, o)) > 0.0)
        assert f[o + A_PP] > 0.0 and f[o + A_BB] > 0.0
    assert np.all(np.isfinite(f))
    assert F_AX == 0


# ------------------------------------------------------------------------- determinism, cost


def test_determinism_with_seeds() -> None:
    a = fly("lab", seed=12, duration_s=2.0)
    b = fly("lab", seed=12, duration_s=2.0)
    c = fly("lab", seed=13, duration_s=2.0)
    np.testing.assert_array_equal(a.err, b.err)
    assert a.outcomes == b.outcomes
    assert not np.array_equal(a.err[:100], c.err[:100])


def test_predict_step_cost() -> None:
    est = OnboardEstimator()
    t = 0.0
    for _ in range(10):
        t += DT_S
        est.predict_imu(t, 0.1, 0.2, 9.8, 0.01)
    est.update_vision(t, 0.0, 0.0, 1.0, 0.0)
    n = 5000
    start = time.perf_counter()
    for _ in range(n):
        t += DT_S
        est.predict_imu(t, 0.1, 0.2, 9.8, 0.01)
    per_step_us = (time.perf_counter() - start) / n * 1e6
    print(f"predict_imu: {per_step_us:.2f} us/step")
    assert per_step_us < 20.0


def test_config_replace_keeps_validation() -> None:
    cfg = replace(EstimatorConfig(), history_s=1.0)
    est = OnboardEstimator(cfg)
    assert est._ring.shape[0] >= 200


def test_row18_dead_reckoning_on_flow_alone_is_bounded_in_time() -> None:
    """Row 18 of issue 12: on IMU and flow alone the position std stays far below its
    bound for many seconds while the truth drifts away; no vision fix for
    max_dead_reckoning_s must flag the estimate DIVERGED, with a reason, and a fix clears it."""
    cfg = EstimatorConfig(max_dead_reckoning_s=2.0)
    f = fly("lab", seed=12, duration_s=12.0, config=cfg, log_health=True,
            vision_ok=lambda t: not 4.0 <= t < 10.0)  # fmt: skip
    last_fix = max(t for t, o in f.outcomes if o == VisionOutcome.ACCEPTED and t < 4.0)
    assert f.health_bits == [h.bits for h in f.health]  # the cheap path agrees
    gap = [h for h in f.health if 4.0 <= h.now_s < 10.0]
    ok = [h for h in gap if h.now_s <= last_fix + 2.0 - 0.01]
    flagged = [h for h in gap if h.now_s >= last_fix + 2.0 + 0.01]
    assert ok and all(h.flow_ok and not h.diverged for h in ok)
    assert flagged and all(h.diverged and h.bits & HEALTH_DIVERGED for h in flagged)
    assert all(h.pos_std_m < cfg.max_pos_std_m for h in flagged)  # the std would not tell
    assert not f.health[-1].diverged and f.est.fault() == ""  # fixes again after the gap
    in_gap = fly("lab", seed=12, duration_s=7.0, config=cfg, vision_ok=lambda t: t < 4.0)
    assert in_gap.est.fault() == "no vision fix (dead reckoning)"
    f.est.set_max_dead_reckoning(30.0)
    assert f.est.config.max_dead_reckoning_s == 30.0
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="max_dead_reckoning_s"):
            f.est.set_max_dead_reckoning(bad)


def test_fault_names_why_the_estimate_cannot_be_flown_on() -> None:
    est = OnboardEstimator(EstimatorConfig())
    assert est.fault(0.0) == "estimator not initialised"
    f = fly("lab", seed=13, duration_s=2.0)
    assert f.est.fault() == ""
    assert f.est.fault(f.est.time_s + 1.0) == "IMU silent"
    f.est.arrays[0][F_AX + A_P] = 1e5
    assert f.est.fault() == "estimate outside the envelope"
    assert f.est.health().diverged
    f.est.arrays[0][F_AX + A_P] = math.nan
    assert f.est.fault() == "estimate not finite"
