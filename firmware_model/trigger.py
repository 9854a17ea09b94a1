"""Neighbour prediction and the event trigger (docs/control.md, same section).

Every agent keeps, for itself and for each neighbour, the last broadcast
``(xbar, xbar_dot, turn rate, t_k)`` and predicts the position from it. The sender runs the
same prediction on its own broadcast and triggers a new one when the prediction error
crosses the threshold, so receivers' estimates stay within it (on a lossless link).

Predictors:
  * straight line (the paper): x_hat = xbar + (t - t_k) xbar_dot;
  * constant turn: the broadcast ground velocity rotates at the broadcast course rate,
    which removes the centripetal term that dominates dead-reckoning error on an ellipse.

A receiver whose neighbour's broadcast is older than the horizon ``ETM_HORIZON`` (> 0;
broadcasts were lost: the sender promises one every ``ETM_TMAX``) stops dead-reckoning in
the plane and advances the neighbour along the path from its prediction at the horizon at
the formation's arc rate u0 (the rate of the leader's reference, which every member
tracks): an agent in formation follows the ellipse, a stale velocity vector does not, and
the sampled arc rate of a vehicle whose speed swings by +-0.07 m/s (the lab) would carry
that swing on for seconds.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_model.controller import estimate_jump
from firmware_model.geometry import arc_coordinate
from firmware_model.params import ETM_DYNAMIC, PREDICTOR_TURN
from firmware_model.slots import (
    B_SEQ,
    B_SIZE,
    B_T,
    B_TURN,
    B_VALID,
    B_VX,
    B_VY,
    B_X,
    B_Y,
    P_ETM_BETA,
    P_ETM_MODE,
    P_ETM_MU,
    P_ETM_PRED,
    P_ETM_TAU,
    P_ETM_THETA,
    P_ETM_TMAX,
    P_ETM_TMIN,
    S_ETA,
    S_TICKS,
    S_TRIGGERS,
)

_SMALL_TURN = 1e-6


@njit(cache=True)
def predict(broadcast: np.ndarray, t_s: float, predictor: int) -> tuple[float, float, float, float]:
    """Predicted (x, y, vx, vy) at ``t_s`` from a broadcast."""
    tau = t_s - broadcast[B_T]
    vx = broadcast[B_VX]
    vy = broadcast[B_VY]
    w = broadcast[B_TURN]
    if predictor != PREDICTOR_TURN or abs(w * tau) < _SMALL_TURN:
        return broadcast[B_X] + tau * vx, broadcast[B_Y] + tau * vy, vx, vy
    sw = math.sin(w * tau)
    cw = math.cos(w * tau)
    along = sw / w
    across = (1.0 - cw) / w
    x = broadcast[B_X] + along * vx - across * vy
    y = broadcast[B_Y] + along * vy + across * vx
    return x, y, cw * vx - sw * vy, sw * vx + cw * vy


@njit(cache=True)
def predict_arc(
    path: np.ndarray,
    broadcast: np.ndarray,
    t_s: float,
    predictor: int,
    horizon_s: float,
    late_rate_mps: float,
) -> tuple[float, float]:
    """Predicted arc coordinate and arc rate of a neighbour at ``t_s``; past the horizon
    it moves on at ``late_rate_mps`` (u0, module docstring)."""
    return predict_arc_from(
        path, broadcast, t_s, predictor, horizon_s, late_rate_mps,
        predict(broadcast, t_s, predictor),
    )  # fmt: skip


@njit(cache=True)
def predict_arc_from(
    path: np.ndarray,
    broadcast: np.ndarray,
    t_s: float,
    predictor: int,
    horizon_s: float,
    late_rate_mps: float,
    prediction: tuple[float, float, float, float],
) -> tuple[float, float]:
    """``predict_arc`` with ``prediction`` = ``predict(broadcast, t_s, predictor)`` already
    made (a caller that also needs the predicted position makes it once)."""
    late_s = t_s - broadcast[B_T] - horizon_s
    late = horizon_s > 0.0 and late_s > 0.0
    t_pred = t_s - late_s if late else t_s
    xh, yh, vxh, vyh = predict(broadcast, t_pred, predictor) if late else prediction
    arc, ex, ey = arc_coordinate(path, xh, yh)
    if t_pred < t_s:
        return arc + late_rate_mps * (t_s - t_pred), late_rate_mps
    return arc, ex * vxh + ey * vyh


@njit(cache=True)
def course_rate(
    airspeed_mps: float, turn_rate_radps: float, heading_rad: float, vgx: float, vgy: float
) -> float:
    """Ground-course rate when the airspeed vector turns at ``turn_rate`` in a steady wind."""
    vg2 = vgx * vgx + vgy * vgy
    if vg2 < 1e-12:
        return 0.0
    along = vgx * math.cos(heading_rad) + vgy * math.sin(heading_rad)
    return airspeed_mps * turn_rate_radps * along / vg2


@njit(cache=True)
def write_broadcast(
    broadcast: np.ndarray, x: float, y: float, vx: float, vy: float, turn: float, t_s: float
) -> None:
    """Fill a broadcast with the sender's state at its trigger time."""
    broadcast[B_X] = x
    broadcast[B_Y] = y
    broadcast[B_VX] = vx
    broadcast[B_VY] = vy
    broadcast[B_TURN] = turn
    broadcast[B_T] = t_s
    broadcast[B_SEQ] += 1.0
    broadcast[B_VALID] = 1.0


@njit(cache=True)
def event_trigger(
    params: np.ndarray,
    state: np.ndarray,
    own_broadcast: np.ndarray,
    x: float,
    y: float,
    e_kappa: float,
    t_s: float,
    dt_s: float,
) -> bool:
    """Decide whether to broadcast now; updates the dynamic-ETM variable in ``state``.

    ``own_broadcast`` is the agent's last broadcast; the caller writes the new one when this
    returns True (and counts it). The broadcast's age for ETM_TMIN and ETM_TMAX is counted
    in guidance steps (``S_TICKS``), not as a difference of float times: 0.5 s at 100 Hz is
    50 steps, where ``t - t_k >= 0.5`` held only at the 51st.
    """
    xh, yh, _, _ = predict(own_broadcast, t_s, int(params[P_ETM_PRED]))
    ex = xh - x
    ey = yh - y
    err2 = ex * ex + ey * ey
    threshold = params[P_ETM_TAU] ** 2 * e_kappa * e_kappa + params[P_ETM_MU]
    dynamic = int(params[P_ETM_MODE]) == ETM_DYNAMIC
    eta = state[S_ETA]
    limit = threshold + eta / params[P_ETM_THETA] if dynamic else threshold
    ticks = state[S_TICKS] + 1.0
    state[S_TICKS] = ticks
    tmax = params[P_ETM_TMAX]
    overdue = tmax > 0.0 and ticks >= steps_for(tmax, dt_s)  # refreshes a lost broadcast
    fire = (err2 >= limit or overdue) and ticks >= steps_for(params[P_ETM_TMIN], dt_s)
    if dynamic:
        residual = threshold if fire else threshold - err2  # e resets to 0 at a trigger
        state[S_ETA] = max(0.0, eta + dt_s * (-params[P_ETM_BETA] * eta + residual))
    if fire:
        state[S_TRIGGERS] += 1.0
        state[S_TICKS] = 0.0
    return fire


@njit(cache=True)
def trigger_and_broadcast(
    params: np.ndarray,
    state: np.ndarray,
    own_broadcast: np.ndarray,
    x: float,
    y: float,
    heading: float,
    vgx: float,
    vgy: float,
    u_prev: float,
    u: float,
    omega: float,
    e_kappa: float,
    t_s: float,
    dt_s: float,
    first: bool,
) -> bool:
    """After a control step (airspeed ``u_prev`` -> ``u``, turn rate ``omega``): broadcast
    the agent's state into ``own_broadcast`` on its ``first`` step (not counted) or when
    :func:`event_trigger` fires; returns whether it broadcast.

    The broadcast velocity is the measured ground velocity with the new airspeed applied
    along the heading (the command just sent), its turn rate the ground-course rate of that
    command. The broadcast's age in guidance steps (``S_TICKS``) restarts at 0. The FC
    (``formation.guidance_kernel``) and the batch kernel both run this.
    """
    vgx_new = vgx + (u - u_prev) * math.cos(heading)
    vgy_new = vgy + (u - u_prev) * math.sin(heading)
    if not first and not event_trigger(params, state, own_broadcast, x, y, e_kappa, t_s, dt_s):
        return False
    turn = course_rate(u, omega, heading, vgx_new, vgy_new)
    write_broadcast(own_broadcast, x, y, vgx_new, vgy_new, turn, t_s)
    state[S_TICKS] = 0.0
    return True


@njit(cache=True)
def steps_for(duration_s: float, dt_s: float) -> float:
    """The number of guidance steps of ``dt_s`` that first reach ``duration_s``."""
    return math.ceil(duration_s / dt_s - 1e-6)


def new_broadcast() -> np.ndarray:
    """An empty broadcast record (nothing received yet)."""
    record = np.zeros(B_SIZE)
    record[B_SEQ] = -1.0
    return record


@njit(cache=True)
def predict_neighbours(
    path: np.ndarray,
    t_s: float,
    broadcasts: np.ndarray,
    previous: np.ndarray,
    fresh: np.ndarray,
    predictors: np.ndarray,
    weights: np.ndarray,
    arc_out: np.ndarray,
    rate_out: np.ndarray,
    weight_out: np.ndarray,
    horizon_s: float,
    late_rate_mps: float,
) -> float:
    """Predicted arc and arc rate of every neighbour at ``t_s`` (rows of ``broadcasts``;
    past ``horizon_s`` along the path at ``late_rate_mps``).

    Neighbours never heard from get weight 0. Returns the step of e_h_bar caused by the
    broadcasts that replaced an earlier one since the last call (and clears ``fresh``).
    """
    jump = 0.0
    for k in range(broadcasts.shape[0]):
        bc = broadcasts[k]
        if bc[B_VALID] == 0.0:
            arc_out[k] = 0.0
            rate_out[k] = 0.0
            weight_out[k] = 0.0
            continue
        predictor = int(predictors[k])
        arc, rate = predict_arc(path, bc, t_s, predictor, horizon_s, late_rate_mps)
        arc_out[k] = arc
        rate_out[k] = rate
        weight_out[k] = weights[k]
        if fresh[k] != 0.0:
            old_arc = predict_arc(path, previous[k], t_s, predictor, horizon_s, late_rate_mps)[0]
            jump += estimate_jump(path, weights[k], old_arc, arc)
            fresh[k] = 0.0
    return jump
