"""Per-body CV Kalman tracker (gcs.tracking), alone and behind the Vicon receiver."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gcs.tracking import PoseTracker, TrackerConfig, wrap_pi, yaw_from_euler_xyz
from gcs.vicon_client import ViconReceiver, ViconReceiverConfig
from sitl.mocap.vicon import ViconConfig, ViconEmulator, encode_frame_datagrams

RATE_HZ = 120.0
SIGMA_M = 0.0025


def circle(t_s: float, radius_m: float = 2.0, speed_mps: float = 0.5) -> tuple[np.ndarray, ...]:
    """Position, velocity and heading on a horizontal circle at 1 m altitude."""
    w = speed_mps / radius_m
    pos = np.array([radius_m * math.cos(w * t_s), radius_m * math.sin(w * t_s), 1.0])
    vel = speed_mps * np.array([-math.sin(w * t_s), math.cos(w * t_s), 0.0])
    return pos, vel, wrap_pi(w * t_s + math.pi / 2)


def run(
    tracker: PoseTracker,
    duration_s: float,
    rng: np.random.Generator,
    skip=lambda k: False,
    corrupt=lambda k, z: z,
) -> dict[str, np.ndarray]:
    pos_err, vel_err, yaw_err, raw_err, healthy = [], [], [], [], []
    for k in range(int(duration_s * RATE_HZ)):
        t = k / RATE_HZ
        pos, vel, yaw = circle(t)
        z = corrupt(k, pos + rng.normal(0.0, SIGMA_M, 3))
        if not skip(k):
            tracker.update(t, z, wrap_pi(yaw + rng.normal(0.0, 0.005)))
        s = tracker.state_at(t)
        pos_err.append(s.pos_m - pos)
        vel_err.append(s.vel_mps - vel)
        yaw_err.append(wrap_pi(s.yaw_rad - yaw))
        raw_err.append(z - pos)
        healthy.append(s.healthy)
    return {k: np.array(v) for k, v in locals().items() if k.endswith(("_err", "healthy"))}


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e**2, axis=-1) if e.ndim > 1 else e**2)))


def test_converges_on_noisy_circle() -> None:
    tr = PoseTracker()
    r = run(tr, 10.0, np.random.default_rng(0))
    settled = slice(int(1.0 * RATE_HZ), None)
    assert rms(r["pos_err"][settled]) < 0.75 * rms(r["raw_err"][settled])
    assert rms(r["vel_err"][settled]) < 0.07
    assert rms(r["yaw_err"][settled]) < 0.004
    assert np.all(r["healthy"])
    assert np.linalg.norm(r["pos_err"][settled].mean(axis=0)) < 0.0003  # no lag bias
    assert tr.stats.rejected_gate <= 2 and tr.stats.initialisations == 1


def test_dropouts_bridged_then_lost() -> None:
    tr = PoseTracker(TrackerConfig(max_bridge_s=0.25))
    # 12-frame (100 ms) gaps every second are bridged by prediction.
    r = run(tr, 6.0, np.random.default_rng(1), skip=lambda k: k > 120 and k % 120 < 12)
    assert np.all(r["healthy"])
    assert np.max(np.linalg.norm(r["pos_err"][120:], axis=1)) < 0.010
    assert tr.stats.lost == 0
    # A 0.5 s gap exceeds max_bridge_s: unhealthy during the gap, re-initialised after.
    tr2 = PoseTracker(TrackerConfig(max_bridge_s=0.25))
    r2 = run(tr2, 3.0, np.random.default_rng(2), skip=lambda k: 120 <= k < 180)
    assert r2["healthy"][140] and not r2["healthy"][160]  # last fix at k = 119
    assert np.all(r2["healthy"][180:])
    assert tr2.stats.lost == 1 and tr2.stats.initialisations == 2
    assert np.linalg.norm(r2["pos_err"][-1]) < 0.005


def test_outliers_are_gated() -> None:
    rng_jumps = np.random.default_rng(5)
    bad = set(rng_jumps.choice(np.arange(200, 1200), size=20, replace=False).tolist())

    def corrupt(k: int, z: np.ndarray) -> np.ndarray:
        if k in bad:
            d = rng_jumps.normal(size=3)
            return z + 0.05 * d / np.linalg.norm(d)  # 5 cm marker jump
        return z

    clean = run(PoseTracker(), 10.0, np.random.default_rng(3))
    tr = PoseTracker()
    dirty = run(tr, 10.0, np.random.default_rng(3), corrupt=corrupt)
    assert tr.stats.rejected_gate >= len(bad)
    assert tr.stats.rejected_gate <= len(bad) + 3
    assert rms(dirty["pos_err"][120:]) < 1.05 * rms(clean["pos_err"][120:])
    assert np.max(np.linalg.norm(dirty["pos_err"][120:], axis=1)) < 0.008


def test_persistent_jump_reinitialises() -> None:
    cfg = TrackerConfig(reinit_after_rejects=10)
    tr = PoseTracker(cfg)
    r = run(
        tr,
        4.0,
        np.random.default_rng(4),
        corrupt=lambda k, z: z + (np.array([1.0, 0, 0]) if k >= 240 else 0.0),
    )
    assert tr.stats.reinit_after_rejects == 1
    assert tr.stats.rejected_gate == cfg.reinit_after_rejects - 1
    # After re-initialisation the track follows the moved body.
    assert np.linalg.norm(r["pos_err"][-1] - np.array([1.0, 0, 0])) < 0.005


def test_rejects_out_of_order_and_non_finite() -> None:
    tr = PoseTracker()
    assert tr.update(1.0, np.zeros(3), 0.0)
    assert not tr.update(0.5, np.zeros(3), 0.0)
    assert not tr.update(1.1, np.array([np.nan, 0, 0]), 0.0)
    assert not tr.update(1.1, np.zeros(3), math.inf)
    assert tr.stats.rejected_out_of_order == 1 and tr.stats.rejected_non_finite == 2
    s = PoseTracker().state_at(0.0)
    assert not s.healthy and np.all(np.isinf(s.cov))
    assert tr.state_at(1.0).cov.shape == (6, 6)


def test_yaw_wraps_smoothly() -> None:
    tr = PoseTracker()
    errs = []
    for k in range(600):
        t = k / RATE_HZ
        yaw = wrap_pi(math.pi - 0.5 + 0.5 * t)  # crosses +pi -> -pi at t = 1 s
        tr.update(t, np.zeros(3), yaw)
        errs.append(wrap_pi(tr.state_at(t).yaw_rad - yaw))
    assert max(abs(e) for e in errs[60:]) < 0.01
    assert tr.stats.rejected_yaw_gate == 0


def test_yaw_from_euler_xyz_matches_rotation_matrix() -> None:
    rng = np.random.default_rng(6)
    for _ in range(50):
        e = rng.uniform(-0.6, 0.6, 3) + np.array([0, 0, rng.uniform(-3, 3)])
        m = Rotation.from_euler("XYZ", e).as_matrix()  # intrinsic: Rx @ Ry @ Rz
        assert yaw_from_euler_xyz(e) == pytest.approx(math.atan2(m[1, 0], m[0, 0]), abs=1e-12)
    assert yaw_from_euler_xyz((0.0, 0.0, 2.0)) == pytest.approx(2.0)


def _vicon_run(latency_s: float, speed_mps: float = 1.0) -> float:
    """RMS error of the fused pose at the datagram arrival time vs the truth then."""
    emu = ViconEmulator(ViconConfig(dropout_start_prob=0.02))
    rx = ViconReceiver({"leader": 1}, ViconReceiverConfig(latency_s=latency_s))
    rng = np.random.default_rng(7)
    errs = []
    for k in range(int(6.0 * RATE_HZ)):
        t = k / RATE_HZ
        pos, _, yaw = circle(t, speed_mps=speed_mps)
        frame = emu.frame(t, {"leader": (pos, (0.0, 0.0, yaw))}, rng)
        for d in encode_frame_datagrams(frame.frame_number, frame.items()):
            rx.feed(d, frame.publish_time_s)
        now = frame.publish_time_s
        if k > 120 and frame.bodies:
            errs.append(rx.trackers[1].state_at(now).pos_m - circle(now, speed_mps=speed_mps)[0])
    return rms(np.array(errs))


def test_latency_compensation_reduces_error() -> None:
    compensated = _vicon_run(latency_s=0.0075)
    naive = _vicon_run(latency_s=0.0)  # treats the arrival time as the capture time
    # At 1 m/s, 7.5 mm of lag is removed; what remains is noise and the 5-10 ms jitter.
    assert naive > 0.0065
    assert compensated < 0.45 * naive, (compensated, naive)


def test_matches_full_matrix_kalman_filter() -> None:
    """The per-axis float implementation equals a textbook 6-state matrix KF."""
    cfg = TrackerConfig(gate_probability=0.999999999)
    tr = PoseTracker(cfg)
    rng = np.random.default_rng(9)
    r = cfg.meas_pos_std_m**2
    h = np.hstack([np.eye(3), np.zeros((3, 3))])
    x = p = None
    t_prev = 0.0
    t = 0.0
    for k in range(300):
        t += rng.uniform(0.004, 0.02)
        z = np.array([math.sin(t), math.cos(t), 0.1 * t]) + rng.normal(0, SIGMA_M, 3)
        tr.update(t, z)
        if k == 0:
            x = np.concatenate([z, np.zeros(3)])
            p = np.diag([r] * 3 + [cfg.init_vel_std_mps**2] * 3)
        else:
            dt = t - t_prev
            f = np.eye(6)
            f[:3, 3:] = dt * np.eye(3)
            q1 = cfg.accel_psd_m2ps3 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
            x = f @ x
            p = f @ p @ f.T + np.kron(q1, np.eye(3))
            s = h @ p @ h.T + r * np.eye(3)
            gain = p @ h.T @ np.linalg.inv(s)
            x = x + gain @ (z - h @ x)
            p = (np.eye(6) - gain @ h) @ p
        t_prev = t
    st = tr.state_at(t)
    np.testing.assert_allclose(st.pos_m, x[:3], atol=1e-12)
    np.testing.assert_allclose(st.vel_mps, x[3:], atol=1e-10)
    np.testing.assert_allclose(st.cov, p, rtol=1e-9, atol=1e-15)
