"""One follower's guidance step: heading law, speed law and USDE (docs/control.md, equations).

``follower_control`` is the whole per-step law of one flight controller, compiled. It sees
only the FC's own estimate (position, heading, ground velocity), the leader's arc coordinate
and the neighbours' predicted arc coordinates and rates; it writes the commands and the
diagnostics into ``out`` and advances the USDE filters in ``state``.

Order inside a step (docs/control.md, USDE): USDE estimates from the current filter states, then the
control, then the filter update with the applied (saturated) control.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from firmware_model.geometry import (
    PATH_LAM,
    PATH_PERIMETER,
    PATH_R0,
    arc_coordinate,
    course_turn,
    curvature,
    desired_heading,
    gap_error,
    path_function,
    path_local,
    wrap_angle,
    wrap_arc,
)
from firmware_model.params import HEADING_FF_WIND, HEADING_MODE_PAPER, SPEED_LAW_PAPER
from firmware_model.slots import (
    O_ARC,
    O_C,
    O_DHAT,
    O_EH_BAR,
    O_EP,
    O_ETH,
    O_FW_HAT,
    O_H1,
    O_M,
    O_OMEGA,
    O_PATH_M,
    O_SIZE,
    O_TURN_GAIN,
    O_U,
    P_ALIGN,
    P_CINV_HI,
    P_CINV_LO,
    P_DMAX,
    P_HDG_FF,
    P_HDG_MODE,
    P_JUMP,
    P_K1,
    P_K2,
    P_K3,
    P_LANE,
    P_SIGMA,
    P_SIGMA_UP,
    P_SLOT,
    P_SPD_LAW,
    P_TURN_USE,
    P_U0,
    P_U_LAG,
    P_UMAX,
    P_UMIN,
    P_VS_V,
    P_VS_W,
    P_WIND_FF,
    P_WMAX,
    S_EHF,
    S_H1F,
    S_H2F,
    S_INIT,
    S_MF,
    S_OMEGA,
    S_OMEGAF,
    S_SIZE,
    S_U,
    S_U_AIR,
    S_WX,
    S_WY,
)


@njit(cache=True)
def _clip(value: float, lo: float, hi: float) -> float:
    return min(max(value, lo), hi)


@njit(cache=True)
def cooperative_arc_error(
    params: np.ndarray,
    path: np.ndarray,
    own_arc_m: float,
    leader_arc_m: float,
    leader_weight: float,
    nb_arc_m: np.ndarray,
    nb_weight: np.ndarray,
    nb_slot_m: np.ndarray,
) -> float:
    """e_h = sum_j a_ij (wrapP(ell_i - ell_j) - s_ij) + b_i (wrapP(ell_i - ell_0) - s_i0),
    each term wrapped again if a desired gap beyond P/2 takes it out (``gap_error``)."""
    perimeter = path[PATH_PERIMETER]
    slot = params[P_SLOT]
    e_h = leader_weight * gap_error(own_arc_m - leader_arc_m, slot, perimeter)
    for j in range(nb_weight.shape[0]):
        w = nb_weight[j]
        if w != 0.0:
            e_h += w * gap_error(own_arc_m - nb_arc_m[j], slot - nb_slot_m[j], perimeter)
    return e_h


@njit(cache=True)
def sliding_variable(
    params: np.ndarray,
    path: np.ndarray,
    x: float,
    y: float,
    heading: float,
    vgx: float,
    vgy: float,
    airspeed: float,
) -> tuple[float, float, float, float, float]:
    """Heading-law terms: (m, h1, e_theta or e_chi, e_p, metric path error e_p/|grad|).

    Mode W (course) uses the ground course and ground speed, mode P the heading and airspeed.
    h1 is the known part of m' besides omega; with FORM_HDG_FF >= 1 it also carries
    -theta_d', the turn of the desired course along the measured ground velocity (the
    path's curvature), which the paper leaves to the USDE.
    """
    if int(params[P_HDG_FF]) == 0:
        gamma, gx, gy, gnorm = path_function(path, x, y)
        turn = 0.0
    else:
        gamma, gx, gy, gnorm, gxx, gyy, gxy = path_local(path, x, y)
        turn = course_turn(gx, gy, gnorm, gxx, gyy, gxy, vgx, vgy)
    return _sliding(params, path, gamma, gx, gy, gnorm, turn, heading, vgx, vgy, airspeed)


@njit(cache=True)
def _sliding(
    params: np.ndarray,
    path: np.ndarray,
    gamma: float,
    gx: float,
    gy: float,
    gnorm: float,
    course_turn_radps: float,
    heading: float,
    vgx: float,
    vgy: float,
    airspeed: float,
) -> tuple[float, float, float, float, float]:
    """``sliding_variable`` from the path's local terms (theta_d' used with FORM_HDG_FF)."""
    k1 = params[P_K1]
    e_p = gamma - params[P_LANE]
    theta_d = desired_heading(path, gx, gy)
    if int(params[P_HDG_MODE]) == HEADING_MODE_PAPER:
        e_th = wrap_angle(heading - theta_d)
        speed = airspeed
    else:
        e_th = wrap_angle(math.atan2(vgy, vgx) - theta_d)
        speed = math.hypot(vgx, vgy)
    m = wrap_angle(e_th - path[PATH_LAM] * math.atan(k1 * e_p))
    h1 = k1 * gnorm * speed * math.sin(e_th) / (1.0 + (k1 * e_p) ** 2)
    if int(params[P_HDG_FF]) != 0:
        h1 -= course_turn_radps
    return m, h1, e_th, e_p, e_p / gnorm


@njit(cache=True)
def heading_alignment(
    params: np.ndarray, path: np.ndarray, gamma: float, gx: float, gy: float, heading: float
) -> float:
    """The heading's angle from the course the heading law wants, wrap(theta - theta_d)
    - lam arctan(k1 e_p): mode P's sliding variable, independent of the airspeed."""
    approach = path[PATH_LAM] * math.atan(params[P_K1] * (gamma - params[P_LANE]))
    return wrap_angle(heading - desired_heading(path, gx, gy) - approach)


@njit(cache=True)
def course_rate_gain(airspeed_mps: float, heading_rad: float, vgx: float, vgy: float) -> float:
    """d(course)/d(heading) in a steady wind: u (V_g . heading) / |V_g|^2, kept in [0.2, 5].

    The course turns faster than the heading into the wind and slower downwind; with the
    gain known, the heading USDE no longer sees (gain - 1) omega, which is its own command
    one step late (an algebraic loop that diverges once the gain exceeds 2, i.e. a wind
    along the heading above half the airspeed).
    """
    vg2 = vgx * vgx + vgy * vgy
    if vg2 < 1e-12:
        return 1.0
    along = vgx * math.cos(heading_rad) + vgy * math.sin(heading_rad)
    return _clip(airspeed_mps * along / vg2, 0.2, 5.0)


@njit(cache=True)
def saturation_aware_speed(
    params: np.ndarray,
    kappa: float,
    e_h_bar: float,
    d_hat: float,
    c_tilde: float,
    heading_error: float,
) -> float:
    """Airspeed of speed law 1: the paper's small-signal gain, the authority the limits allow.

    * desired arc rate v* = u0 - D tanh(k e / D), k = u0 sigma k3 (the paper's slope at
      e = 0), D = sigma u0 to slow down and FORM_SIGMA_UP u0 to catch up;
    * turn first: with the heading (not the course: it moves with the airspeed in a
      crosswind, which would close a loop through this law) more than FORM_ALIGN off the
      course the heading law wants, the airspeed is u_min; it rises linearly in the
      cosine to the law's value at FORM_ALIGN / 2 and above, so a vehicle pointing away
      turns on a tight circle instead of flying off at the speed its arc error asks for;
    * the lane's curvature ``kappa`` caps the airspeed where the turn it needs exceeds
      FORM_TURN_USE x omega_max.
    """
    u0 = params[P_U0]
    gain = u0 * params[P_SIGMA] * params[P_K3]
    authority = u0 * (params[P_SIGMA] if e_h_bar > 0.0 else params[P_SIGMA_UP])
    if authority > 0.0:
        v_star = u0 - authority * math.tanh(gain * e_h_bar / authority) - d_hat
    else:
        v_star = u0 - d_hat
    u = v_star / c_tilde
    u_min = params[P_UMIN]
    align = params[P_ALIGN]
    if align > 0.0:
        cos_lo = math.cos(align)
        weight = (math.cos(heading_error) - cos_lo) / (math.cos(0.5 * align) - cos_lo)
        u = u_min + (u - u_min) * _clip(weight, 0.0, 1.0)
    u_turn = params[P_TURN_USE] * params[P_WMAX] / max(abs(kappa), 1e-9)
    return _clip(min(u, u_turn), u_min, params[P_UMAX])


@njit(cache=True)
def follower_control(
    params: np.ndarray,
    path: np.ndarray,
    state: np.ndarray,
    out: np.ndarray,
    x: float,
    y: float,
    heading: float,
    vgx: float,
    vgy: float,
    dt_s: float,
    leader_arc_m: float,
    leader_weight: float,
    nb_arc_m: np.ndarray,
    nb_arc_rate: np.ndarray,
    nb_weight: np.ndarray,
    nb_slot_m: np.ndarray,
    e_h_jump_m: float,
) -> None:
    """One guidance step of follower i: writes ``out[O_U]``, ``out[O_OMEGA]`` and diagnostics.

    ``(x, y, heading, vgx, vgy)`` is the FC's own estimate; ``nb_*`` are indexed by follower
    with zero weight for non-neighbours. ``e_h_jump_m`` is the step of e_h_bar caused by
    neighbour estimates replaced since the last step (``estimate_jump``); with USDE_JUMP on,
    the speed filter is shifted by it so a new broadcast is not mistaken for a disturbance.
    """
    arc, ell_x, ell_y = arc_coordinate(path, x, y)
    follower_control_on_arc(
        params, path, state, out, x, y, heading, vgx, vgy, dt_s, leader_arc_m, leader_weight,
        nb_arc_m, nb_arc_rate, nb_weight, nb_slot_m, e_h_jump_m, arc, ell_x, ell_y,
    )  # fmt: skip


@njit(cache=True)
def follower_control_on_arc(
    params: np.ndarray,
    path: np.ndarray,
    state: np.ndarray,
    out: np.ndarray,
    x: float,
    y: float,
    heading: float,
    vgx: float,
    vgy: float,
    dt_s: float,
    leader_arc_m: float,
    leader_weight: float,
    nb_arc_m: np.ndarray,
    nb_arc_rate: np.ndarray,
    nb_weight: np.ndarray,
    nb_slot_m: np.ndarray,
    e_h_jump_m: float,
    arc: float,
    ell_x: float,
    ell_y: float,
) -> None:
    """``follower_control`` with ``arc_coordinate(path, x, y)`` = ``(arc, ell_x, ell_y)``
    already known (the batch kernel has it from the truth when the estimate is exact)."""
    u0 = params[P_U0]
    vs_w = params[P_VS_W]
    vs_v = params[P_VS_V]

    # --- speed law (docs/control.md: cooperative arc error, speed law) ---
    e_h_bar = cooperative_arc_error(
        params, path, arc, leader_arc_m, leader_weight, nb_arc_m, nb_weight, nb_slot_m
    )
    degree = leader_weight
    nb_rate_sum = 0.0
    for j in range(nb_weight.shape[0]):
        degree += nb_weight[j]
        nb_rate_sum += nb_weight[j] * nb_arc_rate[j]
    cos_h = math.cos(heading)
    sin_h = math.sin(heading)
    c_gain = ell_x * cos_h + ell_y * sin_h
    c_bar = 1.0 / (1.0 + params[P_LANE] / path[PATH_R0])
    c_tilde = _clip(c_gain, params[P_CINV_LO] * c_bar, params[P_CINV_HI] * c_bar)
    # wind-vector estimate: the ground velocity minus the airspeed vector of the last
    # command, low-passed; its along-track part is known where the wind is, so the turn of
    # the path under a steady wind is no longer a disturbance for the speed USDE
    wind_ff = int(params[P_WIND_FF]) != 0
    if wind_ff:
        wx_meas = vgx - state[S_U_AIR] * cos_h
        wy_meas = vgy - state[S_U_AIR] * sin_h
        if state[S_INIT] == 0.0:
            state[S_WX] = wx_meas
            state[S_WY] = wy_meas
        d_ff = ell_x * state[S_WX] + ell_y * state[S_WY]
    else:
        d_ff = 0.0

    if state[S_INIT] == 0.0:
        state[S_EHF] = e_h_bar
        state[S_H2F] = degree * c_gain * u0 + degree * d_ff - nb_rate_sum - leader_weight * u0
    elif int(params[P_JUMP]) != 0:
        state[S_EHF] += e_h_jump_m
    f_v_hat = (e_h_bar - state[S_EHF]) / vs_v - state[S_H2F]
    dmax = params[P_DMAX]
    d_hat = _clip(d_ff + f_v_hat / degree, -dmax, dmax) if degree > 0.0 else 0.0
    law = int(params[P_SPD_LAW])
    if law == SPEED_LAW_PAPER and int(params[P_HDG_FF]) == 0:
        gamma, gx, gy, gnorm = path_function(path, x, y)
        kappa = turn = 0.0
    else:
        gamma, gx, gy, gnorm, gxx, gyy, gxy = path_local(path, x, y)
        kappa = curvature(gx, gy, gnorm, gxx, gyy, gxy)
        turn = course_turn(gx, gy, gnorm, gxx, gyy, gxy, vgx, vgy)
    if law == SPEED_LAW_PAPER:
        v_star = u0 * (1.0 - params[P_SIGMA] * math.tanh(params[P_K3] * e_h_bar)) - d_hat
        u = _clip(v_star / c_tilde, params[P_UMIN], params[P_UMAX])
    else:
        heading_error = heading_alignment(params, path, gamma, gx, gy, heading)
        u = saturation_aware_speed(params, kappa, e_h_bar, d_hat, c_tilde, heading_error)
    h2 = degree * c_gain * u + degree * d_ff - nb_rate_sum - leader_weight * u0

    # --- heading law (docs/control.md: path error, heading law) ---
    m, h1, e_th, e_p, path_err = _sliding(
        params, path, gamma, gx, gy, gnorm, turn, heading, vgx, vgy, u
    )

    if state[S_INIT] == 0.0:
        state[S_MF] = m
        state[S_OMEGAF] = 0.0
        state[S_H1F] = 0.0
        state[S_INIT] = 1.0
    f_w_hat = wrap_angle(m - state[S_MF]) / vs_w - state[S_OMEGAF] - state[S_H1F]
    wmax = params[P_WMAX]
    turn_gain = 1.0
    u_air = state[S_U_AIR]
    lag = params[P_U_LAG]
    u_air_next = u_air + (u - u_air) * (1.0 - math.exp(-dt_s / lag)) if lag > 0.0 else u
    if int(params[P_HDG_FF]) == HEADING_FF_WIND and int(params[P_HDG_MODE]) != HEADING_MODE_PAPER:
        turn_gain = course_rate_gain(
            u_air_next,
            heading,
            vgx + (u_air_next - u_air) * cos_h,
            vgy + (u_air_next - u_air) * sin_h,
        )
    omega = _clip((-h1 - params[P_K2] * m - f_w_hat) / turn_gain, -wmax, wmax)

    # --- filter updates with the applied commands (docs/control.md, USDE) ---
    a_w = dt_s / vs_w
    a_v = dt_s / vs_v
    state[S_MF] = wrap_angle(state[S_MF] + a_w * wrap_angle(m - state[S_MF]))
    state[S_OMEGAF] += a_w * (turn_gain * omega - state[S_OMEGAF])
    state[S_H1F] += a_w * (h1 - state[S_H1F])
    state[S_EHF] += a_v * (e_h_bar - state[S_EHF])
    state[S_H2F] += a_v * (h2 - state[S_H2F])
    if wind_ff:
        state[S_WX] += a_v * (wx_meas - state[S_WX])
        state[S_WY] += a_v * (wy_meas - state[S_WY])
    state[S_U] = u
    state[S_U_AIR] = u_air_next
    state[S_OMEGA] = omega

    out[O_U] = u
    out[O_OMEGA] = omega
    out[O_EP] = e_p
    out[O_PATH_M] = path_err
    out[O_ETH] = e_th
    out[O_EH_BAR] = e_h_bar
    out[O_FW_HAT] = f_w_hat
    out[O_DHAT] = d_hat
    out[O_M] = m
    out[O_H1] = h1
    out[O_ARC] = arc
    out[O_C] = c_gain
    out[O_TURN_GAIN] = turn_gain


def new_state(airspeed_mps: float) -> np.ndarray:
    """A fresh controller state (filters initialise on the first step)."""
    state = np.zeros(S_SIZE)
    state[S_U] = airspeed_mps
    state[S_U_AIR] = airspeed_mps
    return state


def new_outputs() -> np.ndarray:
    """An output buffer for ``follower_control``."""
    return np.zeros(O_SIZE)


@njit(cache=True)
def estimate_jump(path: np.ndarray, weight: float, old_arc_m: float, new_arc_m: float) -> float:
    """Step of e_h_bar when a neighbour's estimated arc jumps from ``old_arc`` to ``new_arc``."""
    return -weight * wrap_arc(new_arc_m - old_arc_m, path[PATH_PERIMETER])
