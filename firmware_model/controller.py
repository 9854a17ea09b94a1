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
    desired_heading,
    path_function,
    wrap_angle,
    wrap_arc,
)
from firmware_model.params import HEADING_MODE_PAPER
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
    O_U,
    P_CINV_HI,
    P_CINV_LO,
    P_DMAX,
    P_HDG_MODE,
    P_JUMP,
    P_K1,
    P_K2,
    P_K3,
    P_LANE,
    P_SIGMA,
    P_SLOT,
    P_U0,
    P_UMAX,
    P_UMIN,
    P_VS_V,
    P_VS_W,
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
    """e_h = sum_j a_ij (wrapP(ell_i - ell_j) - s_ij) + b_i (wrapP(ell_i - ell_0) - s_i0)."""
    perimeter = path[PATH_PERIMETER]
    slot = params[P_SLOT]
    e_h = leader_weight * (wrap_arc(own_arc_m - leader_arc_m, perimeter) - slot)
    for j in range(nb_weight.shape[0]):
        w = nb_weight[j]
        if w != 0.0:
            e_h += w * (wrap_arc(own_arc_m - nb_arc_m[j], perimeter) - (slot - nb_slot_m[j]))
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
    """
    k1 = params[P_K1]
    gamma, gx, gy, gnorm = path_function(path, x, y)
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
    return m, h1, e_th, e_p, e_p / gnorm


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
    u0 = params[P_U0]
    vs_w = params[P_VS_W]
    vs_v = params[P_VS_V]

    # --- speed law (docs/control.md: cooperative arc error, speed law) ---
    arc, ell_x, ell_y = arc_coordinate(path, x, y)
    e_h_bar = cooperative_arc_error(
        params, path, arc, leader_arc_m, leader_weight, nb_arc_m, nb_weight, nb_slot_m
    )
    degree = leader_weight
    nb_rate_sum = 0.0
    for j in range(nb_weight.shape[0]):
        degree += nb_weight[j]
        nb_rate_sum += nb_weight[j] * nb_arc_rate[j]
    c_gain = ell_x * math.cos(heading) + ell_y * math.sin(heading)
    c_bar = 1.0 / (1.0 + params[P_LANE] / path[PATH_R0])
    c_tilde = _clip(c_gain, params[P_CINV_LO] * c_bar, params[P_CINV_HI] * c_bar)

    if state[S_INIT] == 0.0:
        state[S_EHF] = e_h_bar
        state[S_H2F] = degree * c_gain * u0 - nb_rate_sum - leader_weight * u0
    elif int(params[P_JUMP]) != 0:
        state[S_EHF] += e_h_jump_m
    f_v_hat = (e_h_bar - state[S_EHF]) / vs_v - state[S_H2F]
    dmax = params[P_DMAX]
    d_hat = _clip(f_v_hat / degree, -dmax, dmax) if degree > 0.0 else 0.0
    v_star = u0 * (1.0 - params[P_SIGMA] * math.tanh(params[P_K3] * e_h_bar)) - d_hat
    u = _clip(v_star / c_tilde, params[P_UMIN], params[P_UMAX])
    h2 = degree * c_gain * u - nb_rate_sum - leader_weight * u0

    # --- heading law (docs/control.md: path error, heading law) ---
    m, h1, e_th, e_p, path_err = sliding_variable(params, path, x, y, heading, vgx, vgy, u)

    if state[S_INIT] == 0.0:
        state[S_MF] = m
        state[S_OMEGAF] = 0.0
        state[S_H1F] = 0.0
        state[S_INIT] = 1.0
    f_w_hat = wrap_angle(m - state[S_MF]) / vs_w - state[S_OMEGAF] - state[S_H1F]
    wmax = params[P_WMAX]
    omega = _clip(-h1 - params[P_K2] * m - f_w_hat, -wmax, wmax)

    # --- filter updates with the applied commands (docs/control.md, USDE) ---
    a_w = dt_s / vs_w
    a_v = dt_s / vs_v
    state[S_MF] = wrap_angle(state[S_MF] + a_w * wrap_angle(m - state[S_MF]))
    state[S_OMEGAF] += a_w * (omega - state[S_OMEGAF])
    state[S_H1F] += a_w * (h1 - state[S_H1F])
    state[S_EHF] += a_v * (e_h_bar - state[S_EHF])
    state[S_H2F] += a_v * (h2 - state[S_H2F])
    state[S_U] = u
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


def new_state(airspeed_mps: float) -> np.ndarray:
    """A fresh controller state (filters initialise on the first step)."""
    state = np.zeros(S_SIZE)
    state[S_U] = airspeed_mps
    return state


def new_outputs() -> np.ndarray:
    """An output buffer for ``follower_control``."""
    return np.zeros(O_SIZE)


@njit(cache=True)
def estimate_jump(path: np.ndarray, weight: float, old_arc_m: float, new_arc_m: float) -> float:
    """Step of e_h_bar when a neighbour's estimated arc jumps from ``old_arc`` to ``new_arc``."""
    return -weight * wrap_arc(new_arc_m - old_arc_m, path[PATH_PERIMETER])
