"""Ellipse fitting of the leader's path (gcs.ellipse_fit) at lab scale.

Lab case: semi-axes 3 m x 2 m rotated by 25 deg, centre (0.4, -0.3) m, leader at 0.5 m/s
sampled at 120 Hz (one lap = 31.7 s = 3800 samples). Unless a test says otherwise the points
carry *raw* Vicon-like noise, 2.5 mm per axis (95 % within +-5 mm), without the tracker;
``test_full_lap_through_vicon_and_tracker`` runs the whole chain instead.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model.ellipse import Ellipse, wrap_half_pi
from gcs.ellipse_fit import (
    EllipseSource,
    FitConfig,
    FitMethod,
    FitResult,
    SlidingEllipseFitter,
    SlidingFitterConfig,
    arc_coverage_rad,
    conic_to_ellipse,
    fit_ellipse,
    fit_ellipse_direct,
    orthogonal_distances,
    refine_geometric,
)
from gcs.vicon_client import ViconReceiver
from sitl.mocap.vicon import ViconConfig, ViconEmulator, encode_frame_datagrams

TRUE = Ellipse(0.4, -0.3, 3.0, 2.0, math.radians(25.0), center_z_m=1.0)
RATE_HZ = 120.0
SPEED_MPS = 0.5
SIGMA_M = 0.0025

PLAIN = FitConfig(refine=False, short_arc_rule=False)
REFINED = FitConfig(refine=True, short_arc_rule=False)
RULE = FitConfig(full_fit_coverage_rad=math.radians(361.0))  # centre-only below a full lap
# Shape prior as good as a previous full-lap fit (measured there: ~0.15 mm, ~0.005 deg; here
# 0.3 mm and 0.01 deg), centre deliberately 0.3 m off.
PRIOR = replace(
    TRUE,
    center_x_m=0.1,
    center_y_m=0.0,
    semi_major_m=3.0003,
    semi_minor_m=1.9997,
    rotation_rad=TRUE.rotation_rad + math.radians(0.01),
)


def lab_arc(
    span_deg: float,
    rng: np.random.Generator,
    sigma_m: float = SIGMA_M,
    start_rad: float | None = None,
    ellipse: Ellipse = TRUE,
) -> tuple[np.ndarray, np.ndarray]:
    """Times and noisy (x, y, z) samples of the leader flying ``span_deg`` of the ellipse."""
    t0 = rng.uniform(0.0, 2.0 * math.pi) if start_rad is None else start_rad
    dense = np.linspace(t0, t0 + math.radians(span_deg), 100001)
    pts = ellipse.points(dense)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    t = np.arange(int(arc[-1] / SPEED_MPS * RATE_HZ) + 1) / RATE_HZ
    xy = ellipse.points(np.interp(t * SPEED_MPS, arc, dense))
    xyz = np.column_stack([xy, np.full(t.size, ellipse.center_z_m)])
    return t, xyz + rng.normal(0.0, sigma_m, xyz.shape)


def errors(f: FitResult, truth: Ellipse = TRUE) -> np.ndarray:
    """Centre error, |a| error, |b| error (m) and angle error (deg)."""
    return np.array(
        [
            math.hypot(
                f.ellipse.center_x_m - truth.center_x_m, f.ellipse.center_y_m - truth.center_y_m
            ),
            abs(f.ellipse.semi_major_m - truth.semi_major_m),
            abs(f.ellipse.semi_minor_m - truth.semi_minor_m),
            math.degrees(abs(wrap_half_pi(f.ellipse.rotation_rad - truth.rotation_rad))),
        ]
    )


def monte_carlo(span_deg: float, config: FitConfig, seeds: range, **kw: float) -> np.ndarray:
    out = []
    for seed in seeds:
        _, p = lab_arc(span_deg, np.random.default_rng(seed), **kw)
        f = fit_ellipse(p[:, 0], p[:, 1], p[:, 2], config=config, shape_prior=PRIOR)
        assert f.valid, (span_deg, seed, f.reason)
        out.append(errors(f))
    return np.array(out)


# ------------------------------------------------------------------------------ conic algebra


def test_conic_to_ellipse_known_conic() -> None:
    e = conic_to_ellipse(np.array([1 / 9, 0.0, 1 / 4, 0.0, 0.0, -1.0]))
    assert (
        e.center_x_m,
        e.center_y_m,
        e.semi_major_m,
        e.semi_minor_m,
        e.rotation_rad,
    ) == pytest.approx((0, 0, 3, 2, 0), abs=1e-12)
    # Same conic scaled by -7 (sign and scale do not matter); major axis along y -> pi/2.
    e = conic_to_ellipse(-7 * np.array([1 / 4, 0.0, 1 / 9, 0.0, 0.0, -1.0]))
    assert (e.semi_major_m, e.semi_minor_m, e.rotation_rad) == pytest.approx(
        (3, 2, math.pi / 2), abs=1e-12
    )
    with pytest.raises(ValueError, match="not an ellipse"):
        conic_to_ellipse(np.array([1.0, 0.0, -1.0, 0.0, 0.0, -1.0]))  # hyperbola


def test_normalised_convention() -> None:
    e = Ellipse(0, 0, 2.0, 3.0, math.radians(10.0)).normalised()
    assert e.semi_major_m == 3.0 and e.semi_minor_m == 2.0
    assert e.rotation_rad == pytest.approx(math.radians(-80.0))
    assert wrap_half_pi(-math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_half_pi(math.pi / 2) == pytest.approx(math.pi / 2)


@settings(max_examples=60, deadline=None)
@given(
    cx=st.floats(-50, 50),
    cy=st.floats(-50, 50),
    a=st.floats(0.3, 100.0),
    ratio=st.floats(0.2, 0.9),
    phi=st.floats(-1.5707, 1.5707),
    span=st.floats(90.0, 360.0),
    start=st.floats(0.0, 6.28),
)
def test_direct_and_geometric_fit_exact_on_noiseless_arcs(
    cx: float, cy: float, a: float, ratio: float, phi: float, span: float, start: float
) -> None:
    truth = Ellipse(cx, cy, a, a * ratio, phi)
    xy = truth.points(np.linspace(start, start + math.radians(span), 200))
    for e in (
        fit_ellipse_direct(xy[:, 0], xy[:, 1]),
        refine_geometric(xy[:, 0], xy[:, 1], replace(truth, semi_major_m=a * 1.01)),
    ):
        assert e.semi_major_m >= e.semi_minor_m and -math.pi / 2 < e.rotation_rad <= math.pi / 2
        np.testing.assert_allclose(
            [e.center_x_m, e.center_y_m, e.semi_major_m, e.semi_minor_m],
            [cx, cy, a, a * ratio],
            rtol=1e-6,
            atol=1e-6 * a,
        )
        assert abs(wrap_half_pi(e.rotation_rad - phi)) < 1e-6


def test_orthogonal_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    th = rng.uniform(0, 2 * np.pi, 300)
    offset = rng.uniform(-0.5, 0.5, 300)
    base = TRUE.points(th)
    c, s = math.cos(TRUE.rotation_rad), math.sin(TRUE.rotation_rad)
    normal_body = np.column_stack([TRUE.semi_minor_m * np.cos(th), TRUE.semi_major_m * np.sin(th)])
    normal_body /= np.linalg.norm(normal_body, axis=1, keepdims=True)
    normal = normal_body @ np.array([[c, s], [-s, c]])
    pts = base + offset[:, None] * normal
    d = orthogonal_distances(TRUE, pts[:, 0], pts[:, 1])
    np.testing.assert_allclose(d, offset, atol=1e-9)
    dense = TRUE.points(np.linspace(0, 2 * np.pi, 200001))
    brute = np.min(np.linalg.norm(pts[:5, None, :] - dense[None], axis=2), axis=1)
    np.testing.assert_allclose(np.abs(d[:5]), brute, atol=1e-6)


def test_arc_coverage_measures_span() -> None:
    for span in (45.0, 180.0, 300.0):
        xy = TRUE.points(np.linspace(1.0, 1.0 + math.radians(span), 500))
        assert math.degrees(arc_coverage_rad(TRUE, xy[:, 0], xy[:, 1])) == pytest.approx(
            span, abs=0.5
        )
    xy = TRUE.points(np.linspace(0, 2 * np.pi, 500, endpoint=False))
    assert arc_coverage_rad(TRUE, xy[:, 0], xy[:, 1]) > math.radians(359)


# ------------------------------------------------------------------------------- lab accuracy


def test_accuracy_table_360_270_180(capsys: pytest.CaptureFixture[str]) -> None:
    seeds = range(6)
    rows = []
    for span in (360, 270, 180):
        for name, cfg in (("plain", PLAIN), ("refined", REFINED), ("rule", RULE)):
            if name == "rule" and span == 360:
                continue
            e = monte_carlo(span, cfg, seeds)
            rows.append((span, name, e.max(axis=0)))
    with capsys.disabled():
        print("\nspan  method    max over 6 seeds: centre mm  a mm   b mm   angle deg")
        for span, name, m in rows:
            print(
                f"{span:4d}  {name:8s}  {m[0] * 1e3:19.3f} {m[1] * 1e3:6.3f} "
                f"{m[2] * 1e3:6.3f} {m[3]:8.4f}"
            )
    for span, name, m in rows:
        # Goal: <= 5 mm centre, <= 5 mm axes, <= 0.5 deg. Required at 360 deg; at this
        # noise every method also meets it at 270 and 180 deg of coverage.
        assert m[0] <= 0.005 and max(m[1], m[2]) <= 0.005 and m[3] <= 0.5, (span, name, m)
    at360 = {name: m for span, name, m in rows if span == 360}
    for m in at360.values():
        assert m[0] < 0.0005 and max(m[1], m[2]) < 0.0005 and m[3] < 0.02


def test_short_arc_rule_and_refinement_beat_plain_fit() -> None:
    seeds = range(8)
    means = {}
    for span in (180, 120, 90):
        for name, cfg in (("plain", PLAIN), ("refined", REFINED), ("rule", RULE)):
            means[span, name] = monte_carlo(span, cfg, seeds).mean(axis=0)
    for span in (180, 120, 90):
        plain, rule = means[span, "plain"], means[span, "rule"]
        # The rule (centre only, shape of a previous full fit) wins at 180 deg and below.
        assert rule[0] < 0.6 * plain[0] and rule[0] < 0.001, (span, rule, plain)
    # The geometric refinement alone beats the algebraic fit once the arc is short; at 180
    # deg and Vicon noise both are sub-millimetre and statistically tied.
    assert np.all(means[120, "refined"][:3] < 0.85 * means[120, "plain"][:3])
    assert np.all(means[90, "refined"][:3] < 0.3 * means[90, "plain"][:3])
    assert means[180, "refined"][0] < 0.001 and means[180, "plain"][0] < 0.001
    assert means[90, "plain"][0] > 0.02  # the plain fit is unusable on a quarter lap


def test_geometric_refinement_removes_algebraic_shrinkage() -> None:
    """Signed axis errors on a 120 deg arc at 10 mm noise (a leader with path jitter)."""
    signed = {"plain": [], "refined": []}
    for seed in range(8):
        _, p = lab_arc(120, np.random.default_rng(100 + seed), sigma_m=0.010)
        for name, cfg in (("plain", PLAIN), ("refined", REFINED)):
            f = fit_ellipse(p[:, 0], p[:, 1], config=cfg)
            assert f.valid
            signed[name].append(
                (
                    f.ellipse.semi_major_m - TRUE.semi_major_m,
                    f.ellipse.semi_minor_m - TRUE.semi_minor_m,
                )
            )
    plain = np.mean(signed["plain"], axis=0)
    refined = np.mean(signed["refined"], axis=0)
    assert plain[0] < -0.03 and plain[1] < -0.02, plain  # the algebraic fit shrinks
    assert np.all(np.abs(refined) < 0.3 * np.abs(plain)), (refined, plain)


def test_outliers_rejected() -> None:
    rng = np.random.default_rng(11)
    _, p = lab_arc(360, rng)
    p = p[::4]  # 30 Hz
    bad = rng.choice(p.shape[0], size=p.shape[0] // 20, replace=False)  # 5 %
    # Gross errors pushed outwards (reflections, swapped markers): they bias a plain fit.
    radial = p[bad, :2] - np.array([TRUE.center_x_m, TRUE.center_y_m])
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    p[bad, :2] += rng.uniform(0.1, 0.5, (bad.size, 1)) * radial
    f = fit_ellipse(p[:, 0], p[:, 1], p[:, 2])
    assert f.valid and f.method is FitMethod.GEOMETRIC
    e = errors(f)
    assert e[0] < 0.001 and max(e[1], e[2]) < 0.001 and e[3] < 0.05, e
    assert bad.size <= f.n_outliers <= bad.size + 5 and f.rms_residual_m < 0.004
    raw = fit_ellipse_direct(p[:, 0], p[:, 1])  # no rejection
    assert abs(raw.semi_major_m - TRUE.semi_major_m) > 10 * max(e[1], 1e-4)


# ------------------------------------------------------------------------ sliding + degenerate


def feed(fitter: SlidingEllipseFitter, t: np.ndarray, p: np.ndarray, t_offset: float = 0.0) -> None:
    for ti, pi in zip(t, p, strict=True):
        fitter.add(float(ti) + t_offset, pi)


def test_startup_on_mission_then_full_fit() -> None:
    mission = replace(
        TRUE, center_x_m=0.38, center_y_m=-0.29
    )  # the leader's real centre is 2 cm off
    fitter = SlidingEllipseFitter(mission=mission)
    cur = fitter.current_ellipse()
    assert cur.source is EllipseSource.FROM_MISSION and cur.ellipse == mission
    t, p = lab_arc(400, np.random.default_rng(3), start_rad=0.0)
    results = {}
    fed_s = 0.0
    for check_s in (2.0, 9.0, 20.0, 33.0):
        sel = (t >= fed_s) & (t < check_s)
        feed(fitter, t[sel], p[sel])
        fed_s = check_s
        results[check_s] = fitter.fit(check_s)
    # 2 s = 1 m of path (~20 deg): too short, keep the mission ellipse.
    assert not results[2.0].valid and results[2.0].reason == "short_arc"
    assert fitter.reason_counts["short_arc"] == 1
    assert results[2.0].ellipse.center_x_m == mission.center_x_m  # the held ellipse, never garbage
    # ~9 s (~100 deg): centre-only fit with the mission shape finds the real centre.
    assert results[9.0].valid and results[9.0].method is FitMethod.CENTRE_ONLY
    assert errors(results[9.0])[0] < 0.002
    # After a lap: full geometric fit.
    assert results[33.0].valid and results[33.0].method is FitMethod.GEOMETRIC
    e = errors(results[33.0])
    assert e[0] < 0.005 and max(e[1], e[2]) < 0.005 and e[3] < 0.5
    assert fitter.current_ellipse().source is EllipseSource.FITTED
    assert results[33.0].ellipse.center_z_m == pytest.approx(TRUE.center_z_m, abs=0.001)
    assert fitter.n_points <= 35.0 * 30 + 1  # decimated to 30 Hz


def _good_fitter() -> tuple[SlidingEllipseFitter, float, FitResult]:
    fitter = SlidingEllipseFitter(SlidingFitterConfig(window_s=35.0))
    t, p = lab_arc(360, np.random.default_rng(5))
    feed(fitter, t, p)
    now = float(t[-1])
    good = fitter.fit(now)
    assert good.valid
    return fitter, now, good


@pytest.mark.parametrize(
    ("case", "reason"),
    [
        ("few", "too_few_points"),
        ("collinear", "collinear"),
        ("frozen", "frozen"),
        ("nan", "non_finite"),
        ("vanish", "window_empty"),
        ("stale", "stale"),
    ],
)
def test_degenerate_inputs_keep_last_good_fit(
    case: str, reason: str, caplog: pytest.LogCaptureFixture
) -> None:
    fitter, now, good = _good_fitter()
    window = SlidingFitterConfig().window_s
    t0 = now + window + 1.0  # everything before has expired
    if case == "few":
        feed(
            fitter,
            np.array([t0, t0 + 0.1, t0 + 0.2]),
            np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1.0]]),
        )
        now = t0 + 0.2
    elif case == "collinear":
        ts = t0 + np.arange(300) / 30
        feed(
            fitter,
            ts,
            np.column_stack([np.linspace(-2, 2, 300), np.linspace(-1, 1, 300), np.ones(300)]),
        )
        now = float(ts[-1])
    elif case == "frozen":
        ts = t0 + np.arange(300) / 30
        feed(fitter, ts, np.tile([1.0, 0.5, 1.0], (300, 1)))
        now = float(ts[-1])
    elif case == "nan":
        assert not fitter.add(now + 0.1, np.array([np.nan, 0.0, 1.0]))
        assert fitter.rejected_points["non_finite"] == 1
        xy = np.array([[0.0, 0.0], [np.nan, 1.0]] * 10)
        res = fit_ellipse(xy[:, 0], xy[:, 1], fallback=good.ellipse)
        assert (
            not res.valid
            and res.reason == reason
            and res.ellipse.center_x_m == good.ellipse.center_x_m
        )
        return
    elif case == "vanish":
        now = t0
    elif case == "stale":
        now = now + 2.0  # body gone for 2 s, window not yet empty
    with caplog.at_level(logging.WARNING, logger="gcs.ellipse_fit"):
        res = fitter.fit(now)
        res2 = fitter.fit(now + 0.05)
    assert not res.valid and res.reason == reason
    assert res2.reason == reason
    assert fitter.reason_counts[reason] == 2
    assert (
        sum("ellipse fit invalid" in r.message and reason in r.message for r in caplog.records) == 1
    )  # logged once per transition
    # The held ellipse is the last good fit, never garbage.
    assert res.ellipse.values() == good.ellipse.values()
    cur = fitter.current_ellipse()
    assert cur.source is EllipseSource.FITTED and cur.ellipse == good.ellipse


def test_random_blob_is_not_accepted_as_a_good_ellipse() -> None:
    rng = np.random.default_rng(8)
    xy = rng.uniform(-2, 2, (400, 2))
    res = fit_ellipse(xy[:, 0], xy[:, 1], config=RULE)
    assert not res.valid and res.reason in {"high_residual", "not_ellipse", "no_shape_prior"}


def test_no_mission_no_fit_means_nothing_to_send() -> None:
    fitter = SlidingEllipseFitter()
    assert fitter.current_ellipse().source is EllipseSource.NONE
    res = fitter.fit(0.0)
    assert not res.valid and res.reason == "window_empty" and math.isnan(res.ellipse.center_x_m)


def test_full_lap_through_vicon_and_tracker() -> None:
    """Emulator (noise, 1 % dropout bursts, latency) -> datagrams -> receiver -> CV tracker
    -> fused track at 120 Hz -> fitter: the 360 deg goal still holds after the tracker."""
    rng = np.random.default_rng(21)
    emu = ViconEmulator(ViconConfig(dropout_start_prob=0.01))
    rx = ViconReceiver({"leader": 1})
    fitter = SlidingEllipseFitter(mission=replace(TRUE, center_x_m=0.0, center_y_m=0.0))
    t_truth, xyz = lab_arc(365, rng, sigma_m=0.0)
    for t, pos in zip(t_truth, xyz, strict=True):
        frame = emu.frame(float(t), {"leader": (pos, (0.0, 0.0, 0.0))}, rng)
        for d in encode_frame_datagrams(frame.frame_number, frame.items()):
            rx.feed(d, frame.publish_time_s)
        s = rx.trackers[1].state_at(frame.publish_time_s)
        if s.healthy:
            fitter.add(frame.publish_time_s, s.pos_m)
    res = fitter.fit(float(t_truth[-1]) + 0.01)
    assert res.valid and res.method is FitMethod.GEOMETRIC
    e = errors(res)
    assert e[0] < 0.005 and max(e[1], e[2]) < 0.005 and e[3] < 0.5, e
    assert rx.trackers[1].stats.rejected_gate < 10
