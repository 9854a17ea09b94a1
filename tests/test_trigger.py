"""Neighbour predictors and the static/dynamic event trigger."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model.geometry import arc_coordinate, make_path
from firmware_model.params import ETM_DYNAMIC, PREDICTOR_STRAIGHT, PREDICTOR_TURN
from firmware_model.slots import (
    B_SEQ,
    B_T,
    P_ETM_MODE,
    P_ETM_MU,
    P_ETM_PRED,
    P_ETM_TMIN,
    S_ETA,
    S_SIZE,
    S_TRIGGERS,
    param_vector,
)
from firmware_model.trigger import (
    course_rate,
    event_trigger,
    new_broadcast,
    predict,
    predict_arc,
    predict_arc_from,
    steps_for,
    write_broadcast,
)


def _circle(t: float, radius: float = 50.0, speed: float = 20.0) -> tuple[float, ...]:
    w = speed / radius
    return (
        radius * math.cos(w * t),
        radius * math.sin(w * t),
        -speed * math.sin(w * t),
        speed * math.cos(w * t),
        w,
    )


def test_constant_turn_predictor_is_exact_on_a_circle() -> None:
    bc = new_broadcast()
    x, y, vx, vy, w = _circle(0.0)
    write_broadcast(bc, x, y, vx, vy, w, 0.0)
    for t in (0.1, 0.5, 2.0):
        px, py, pvx, pvy = predict(bc, t, PREDICTOR_TURN)
        tx, ty, tvx, tvy, _ = _circle(t)
        assert (px, py, pvx, pvy) == pytest.approx((tx, ty, tvx, tvy), abs=1e-9)


def test_straight_predictor_dead_reckons_and_errs_centripetally() -> None:
    bc = new_broadcast()
    x, y, vx, vy, w = _circle(0.0)
    write_broadcast(bc, x, y, vx, vy, w, 0.0)
    px, py, _, _ = predict(bc, 0.2, PREDICTOR_STRAIGHT)
    assert (px, py) == pytest.approx((x + 0.2 * vx, y + 0.2 * vy))
    tx, ty, *_ = _circle(0.2)
    # |error| ~ a t^2 / 2 with a = v^2 / r = 8 m/s^2
    assert math.hypot(px - tx, py - ty) == pytest.approx(8 * 0.2**2 / 2, rel=0.02)


def test_course_rate_equals_turn_rate_without_wind_and_scales_with_wind() -> None:
    assert course_rate(20.0, 0.3, 0.4, 20 * math.cos(0.4), 20 * math.sin(0.4)) == pytest.approx(0.3)
    # tailwind: the same heading rate turns the faster ground vector more slowly
    vg = 25.0
    assert course_rate(20.0, 0.3, 0.0, vg, 0.0) == pytest.approx(0.3 * 20 / 25)


def _trigger_times(params: np.ndarray, duration_s: float, dt_s: float) -> list[float]:
    """Fly a circle and return the trigger instants (straight predictor)."""
    state = np.zeros(S_SIZE)
    bc = new_broadcast()
    x, y, vx, vy, w = _circle(0.0)
    write_broadcast(bc, x, y, vx, vy, w, 0.0)
    times = []
    for k in range(1, int(duration_s / dt_s)):
        t = k * dt_s
        x, y, vx, vy, w = _circle(t)
        if event_trigger(params, state, bc, x, y, 0.0, t, dt_s):
            times.append(t)
            write_broadcast(bc, x, y, vx, vy, w, t)
    assert state[S_TRIGGERS] == len(times)
    assert bc[B_SEQ] == len(times)
    return times


def test_static_trigger_fires_when_the_error_reaches_sqrt_mu() -> None:
    params = param_vector({"ETM_MU": 0.05**2, "ETM_PRED": PREDICTOR_STRAIGHT})
    dt = 0.001
    times = _trigger_times(params, 5.0, dt)
    # a t^2 / 2 = 0.05 m with a = 8 m/s^2 -> t = 0.1118 s, quantised by the check period
    intervals = np.diff([0.0, *times])
    assert intervals.mean() == pytest.approx(math.sqrt(2 * 0.05 / 8), abs=2 * dt)
    assert intervals.min() >= math.sqrt(2 * 0.05 / 8) - 2 * dt  # the Zeno bound holds


def test_minimum_inter_event_time_is_respected() -> None:
    params = param_vector({"ETM_MU": 1e-6, "ETM_TMIN": 0.05, "ETM_PRED": PREDICTOR_STRAIGHT})
    times = _trigger_times(params, 2.0, 0.001)
    assert np.diff(times).min() >= 0.05 - 1e-9
    params[P_ETM_TMIN] = 0.0
    assert len(_trigger_times(params, 2.0, 0.001)) > len(times)


def test_maximum_inter_event_time_forces_a_broadcast_on_an_exact_prediction() -> None:
    """On a circle the constant-turn prediction is exact, so only ETM_TMAX fires."""
    params = param_vector({"ETM_MU": 0.05**2, "ETM_PRED": PREDICTOR_TURN})
    assert _trigger_times(params, 5.0, 0.001) == []
    params = param_vector({"ETM_MU": 0.05**2, "ETM_PRED": PREDICTOR_TURN, "ETM_TMAX": 0.5})
    times = _trigger_times(params, 5.0, 0.001)
    assert len(times) == 9  # 0.5 s .. 4.5 s
    assert np.diff([0.0, *times]) == pytest.approx(0.5, abs=1e-9)


def test_maximum_inter_event_time_is_counted_in_guidance_steps() -> None:
    """At 100 Hz a 0.5 s maximum is 50 steps; ``t - t_k >= 0.5`` on float times first held
    at the 51st (0.51 s intervals)."""
    params = param_vector({"ETM_MU": 0.05**2, "ETM_PRED": PREDICTOR_TURN, "ETM_TMAX": 0.5})
    times = _trigger_times(params, 5.0, 0.01)
    assert np.round(np.diff([0.0, *times]) / 0.01).astype(int).tolist() == [50] * 9
    assert steps_for(0.5, 0.01) == 50 and steps_for(0.505, 0.01) == 51


def test_prediction_past_the_horizon_follows_the_path() -> None:
    """A neighbour flying the ellipse, last heard 3 s ago: dead reckoning in the plane
    leaves the ellipse; past the horizon the prediction advances along it instead."""
    path = make_path(0.0, 0.0, 3.0, 2.0, 0.0, -1)
    speed = 0.5
    a = math.pi  # the end of the major axis: the sharpest turn
    x, y = 3.0 * math.cos(a), 2.0 * math.sin(a)
    tx, ty = -3.0 * math.sin(a), 2.0 * math.cos(a)
    norm = math.hypot(tx, ty)
    tx, ty = tx / norm, ty / norm
    arc0 = arc_coordinate(path, x, y)[0]
    if arc_coordinate(path, x + 0.01 * tx, y + 0.01 * ty)[0] < arc0:  # the way arcs grow
        tx, ty = -tx, -ty
    bc = new_broadcast()
    write_broadcast(bc, x, y, speed * tx, speed * ty, 0.0, 0.0)
    truth_arc = arc0 + speed * 3.0  # it flew on along the ellipse
    along = predict_arc(path, bc, 3.0, PREDICTOR_STRAIGHT, 1.0, speed)[0]
    straight = predict_arc(path, bc, 3.0, PREDICTOR_STRAIGHT, 0.0, speed)[0]
    assert abs(along - truth_arc) < 0.5 * abs(straight - truth_arc)
    assert abs(along - truth_arc) < 0.05
    # inside the horizon both are the plain prediction
    assert predict_arc(path, bc, 0.5, PREDICTOR_STRAIGHT, 1.0, speed) == predict_arc(
        path, bc, 0.5, PREDICTOR_STRAIGHT, 0.0, speed
    )


def test_past_the_horizon_a_neighbour_moves_at_the_formations_rate_not_its_sampled_one() -> None:
    """A broadcast taken at the top of a speed swing (0.6 m/s where the formation flies
    0.5): past the horizon the neighbour is advanced at u0, so the swing is not carried on."""
    path = make_path(0.0, 0.0, 3.0, 2.0, 0.0, -1)
    u0, horizon = 0.5, 0.8
    x, y = 0.0, 2.0  # the top of the ellipse: arcs grow along -x (direction -1)
    arc0 = arc_coordinate(path, x, y)[0]
    sign = 1.0 if arc_coordinate(path, x - 0.01, y)[0] > arc0 else -1.0
    bc = new_broadcast()
    write_broadcast(bc, x, y, -sign * 0.6, 0.0, 0.0, 0.0)
    at_horizon, rate_in = predict_arc(path, bc, horizon, PREDICTOR_STRAIGHT, horizon, u0)
    later, rate_late = predict_arc(path, bc, horizon + 2.0, PREDICTOR_STRAIGHT, horizon, u0)
    assert rate_in == pytest.approx(0.6, abs=0.05)  # inside: the broadcast's own rate
    assert rate_late == u0
    assert later - at_horizon == pytest.approx(2.0 * u0)


def test_dynamic_trigger_keeps_eta_non_negative_and_fires_less_often() -> None:
    static = param_vector({"ETM_MU": 1e-3, "ETM_PRED": PREDICTOR_STRAIGHT})
    dynamic = static.copy()
    dynamic[P_ETM_MODE] = ETM_DYNAMIC
    n_static = len(_trigger_times(static, 5.0, 0.002))
    state = np.zeros(S_SIZE)
    bc = new_broadcast()
    write_broadcast(bc, *_circle(0.0), 0.0)
    fired = 0
    for k in range(1, 2500):
        t = k * 0.002
        x, y, vx, vy, w = _circle(t)
        if event_trigger(dynamic, state, bc, x, y, 0.0, t, 0.002):
            fired += 1
            write_broadcast(bc, x, y, vx, vy, w, t)
        assert state[S_ETA] >= 0.0
    assert 0 < fired < n_static


def test_constant_turn_predictor_triggers_far_less_on_a_circle() -> None:
    params = param_vector({"ETM_MU": 1e-4})
    params[P_ETM_PRED] = PREDICTOR_STRAIGHT
    straight = len(_trigger_times(params, 5.0, 0.002))
    params[P_ETM_PRED] = PREDICTOR_TURN
    state = np.zeros(S_SIZE)
    bc = new_broadcast()
    write_broadcast(bc, *_circle(0.0), 0.0)
    turn = 0
    for k in range(1, 2500):
        t = k * 0.002
        x, y, *_ = _circle(t)
        turn += event_trigger(params, state, bc, x, y, 0.0, t, 0.002)
    assert straight > 20
    assert turn == 0
    assert bc[B_T] == 0.0
    assert params[P_ETM_MU] == 1e-4


@pytest.mark.parametrize("predictor", [PREDICTOR_STRAIGHT, PREDICTOR_TURN])
@pytest.mark.parametrize("t_s", [0.0, 0.3, 0.9, 2.5])
def test_predict_arc_from_a_prediction_made_once(predictor: int, t_s: float) -> None:
    """The kernel's shortcut (one prediction for the position and the arc): within the
    horizon (0.5 s here) the arc and arc rate of the prediction given, past it the arc at
    the horizon moved on at the late rate (20 m/s)."""
    path = make_path(10.0, -70.0, 120.0, 80.0, 0.0, -1)
    bc = new_broadcast()
    write_broadcast(bc, 3.0, 4.0, 19.0, -6.0, 0.2, 0.0)
    arc, rate = predict_arc_from(path, bc, t_s, predictor, 0.5, 20.0, predict(bc, t_s, predictor))
    if t_s <= 0.5:
        x, y, vx, vy = predict(bc, t_s, predictor)
        expected, ex, ey = arc_coordinate(path, x, y)
        assert (arc, rate) == (expected, ex * vx + ey * vy)
    else:
        x, y, _, _ = predict(bc, 0.5, predictor)
        assert arc == pytest.approx(arc_coordinate(path, x, y)[0] + 20.0 * (t_s - 0.5))
        assert rate == 20.0
