"""Compiled batch simulation: R independent runs of the follower formation, in parallel.

Each run advances the world and the four flight controllers' guidance loops at the control
rate, with the event-triggered broadcasts delivered over a perfect network (the link model
is the SITL's job). Every FC runs ``firmware_model.controller.follower_control`` and
``firmware_model.trigger.event_trigger``: the same code as a single emulated FC.

Where an FC's estimate is exact (no sensor noise), the truth metrics take the projections
the FC has already made instead of computing them again: the arc coordinate, and in the
course law (mode W) the sliding variable and path error, which do not depend on the
airspeed. The values are the same to the bit; the saving is about a third of a step.

Metrics are accumulated in-kernel (``A_*`` slots) so Monte-Carlo sweeps keep no histories;
run 0 can additionally record decimated histories (``R_*`` fields) and trigger instants.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from firmware_model.controller import estimate_jump, follower_control_on_arc, sliding_variable
from firmware_model.geometry import (
    PATH_PERIMETER,
    arc_coordinate,
    floor_mod,
    gap_error,
    wrap_angle,
    wrap_arc,
)
from firmware_model.layout import Layout
from firmware_model.params import HEADING_MODE_PAPER
from firmware_model.slots import (
    B_SEQ,
    B_T,
    O_DHAT,
    O_EH_BAR,
    O_FW_HAT,
    O_H1,
    O_M,
    O_OMEGA,
    O_PATH_M,
    O_SIZE,
    O_TURN_GAIN,
    O_U,
    P_ETM_HORIZON,
    P_ETM_PRED,
    P_HDG_MODE,
    P_SLOT,
    P_U0,
    S_U,
)
from firmware_model.trigger import (
    predict,
    predict_arc,
    predict_arc_from,
    trigger_and_broadcast,
    write_broadcast,
)
from sitl.world.dynamics import (
    V_GUST_X,
    V_GUST_Y,
    V_THETA,
    V_U,
    V_X,
    V_Y,
    ground_velocity,
    mean_wind,
    step_vehicle,
)

# accumulators per run and follower
_A = Layout(
    "MAX_PATH",  # max |metric path error| after t_metrics [m]
    "LAST_OUT",  # last time |path error| > tolerance [s], -1 if never
    "MAX_EH",  # max |e_h| after t_metrics [m]
    "MAX_GAP",  # max pairwise arc-gap error after t_metrics [m]
    "TRIGGERS",
    "MIN_INTERVAL",  # [s]
    "SUM_INTERVAL",  # [s]
    "LAST_TRIGGER",  # time of the last broadcast [s]
    "USDE_W_SS",  # sum of squared heading-USDE errors after t_usde [(rad/s)^2]
    "USDE_V_SS",  # sum of squared along-track estimate errors after t_usde [(m/s)^2]
    "USDE_N",
    "NB_ERR_MAX",  # max |x_hat - x| of this follower's broadcast prediction [m]
    "ERR_ACC_MAX",  # max |e''| of the own trigger error, for the Zeno bound [m/s^2]
    "M_PREV",  # scratch: previous true m, known turn input, true h1 (USDE reference)
    "W_PREV",
    "H1_PREV",
    "ERR_X",  # scratch: the own trigger error e at the last step (measured position)
    "ERR_Y",
    "FINAL_PATH",  # |path error| at the end [m]
    "FW_HAT",  # scratch: this step's USDE estimates
    "DHAT",
    "ERR_X2",  # scratch: e one step earlier
    "ERR_Y2",
    "ERR_SEQ",  # scratch: the broadcast e was measured against
    "LAST_ARC_OUT",  # last time |e_h| > the arc tolerance [s], -1 if never
    "FINAL_ARC",  # |e_h| at the end [m]
)
A_MAX_PATH = _A["MAX_PATH"]
A_LAST_OUT = _A["LAST_OUT"]
A_MAX_EH = _A["MAX_EH"]
A_MAX_GAP = _A["MAX_GAP"]
A_TRIGGERS = _A["TRIGGERS"]
A_MIN_INTERVAL = _A["MIN_INTERVAL"]
A_SUM_INTERVAL = _A["SUM_INTERVAL"]
A_LAST_TRIGGER = _A["LAST_TRIGGER"]
A_USDE_W_SS = _A["USDE_W_SS"]
A_USDE_V_SS = _A["USDE_V_SS"]
A_USDE_N = _A["USDE_N"]
A_NB_ERR_MAX = _A["NB_ERR_MAX"]
A_ERR_ACC_MAX = _A["ERR_ACC_MAX"]
A_M_PREV = _A["M_PREV"]
A_W_PREV = _A["W_PREV"]
A_H1_PREV = _A["H1_PREV"]
A_ERR_X = _A["ERR_X"]
A_ERR_Y = _A["ERR_Y"]
A_FINAL_PATH = _A["FINAL_PATH"]
A_FW_HAT = _A["FW_HAT"]
A_DHAT = _A["DHAT"]
A_ERR_X2 = _A["ERR_X2"]
A_ERR_Y2 = _A["ERR_Y2"]
A_ERR_SEQ = _A["ERR_SEQ"]
A_LAST_ARC_OUT = _A["LAST_ARC_OUT"]
A_FINAL_ARC = _A["FINAL_ARC"]
A_SIZE = _A.size

# recorded fields (run 0)
_R = Layout(
    "X",
    "Y",
    "THETA",
    "U",
    "OMEGA",
    "PATH",  # true metric path error [m]
    "EH",  # true e_h [m]
    "EH_BAR",
    "FW_HAT",
    "DHAT",
    "D_TRUE",  # true along-track disturbance [m/s]
    "NB_ERR",
)
R_X = _R["X"]
R_Y = _R["Y"]
R_THETA = _R["THETA"]
R_U = _R["U"]
R_OMEGA = _R["OMEGA"]
R_PATH = _R["PATH"]
R_EH = _R["EH"]
R_EH_BAR = _R["EH_BAR"]
R_FW_HAT = _R["FW_HAT"]
R_DHAT = _R["DHAT"]
R_D_TRUE = _R["D_TRUE"]
R_NB_ERR = _R["NB_ERR"]
R_SIZE = _R.size

# noise draws per step and follower
_N = Layout(
    "X",
    "Y",
    "THETA",
    "VX",
    "VY",
    "GX",
    "GY",
)
N_X = _N["X"]
N_Y = _N["Y"]
N_THETA = _N["THETA"]
N_VX = _N["VX"]
N_VY = _N["VY"]
N_GX = _N["GX"]
N_GY = _N["GY"]
N_SIZE = _N.size

# noise standard deviations
_SD = Layout(
    "POS",
    "HEADING",
    "VEL",
)
SD_POS = _SD["POS"]
SD_HEADING = _SD["HEADING"]
SD_VEL = _SD["VEL"]
SD_SIZE = _SD.size


@njit(cache=True)
def _true_arc_error(
    perimeter: float,
    i: int,
    arcs: np.ndarray,
    leader_arc: float,
    adjacency: np.ndarray,
    leader_w: np.ndarray,
    slots: np.ndarray,
) -> float:
    lead = wrap_arc(arcs[i] - leader_arc, perimeter)
    if abs(lead - slots[i]) <= 0.5 * perimeter:
        e_h = leader_w[i] * lead - leader_w[i] * slots[i]
    else:  # a slot beyond half the perimeter (gap_error)
        e_h = leader_w[i] * wrap_arc(lead - slots[i], perimeter)
    for j in range(arcs.shape[0]):
        w = adjacency[i, j]
        if w != 0.0:
            e_h += w * gap_error(arcs[i] - arcs[j], slots[i] - slots[j], perimeter)
    return e_h


@njit(cache=True)
def _trigger_error_acceleration(
    acc: np.ndarray, broadcast: np.ndarray, xh: float, yh: float, meas: np.ndarray, dt_s: float
) -> None:
    """Sampled |e''| of a follower's own trigger error e = x_hat - x (the FC's position).

    A broadcast at step b makes e_b = 0; the first step after it counts 2 |e_b+1| / dt^2,
    later ones the second difference |e_k - 2 e_k-1 + e_k-2| / dt^2. With a_bar the largest,
    |e_b+n| <= a_bar (n dt)^2 / 2 holds exactly, so sqrt(2 sqrt(mu) / a_bar) bounds every
    event-triggered interval (docs/control.md, "Event trigger and Zeno").
    """
    ex = xh - meas[0]
    ey = yh - meas[1]
    if broadcast[B_SEQ] != acc[A_ERR_SEQ]:  # a new broadcast: e was 0 one step ago
        a = 2.0 * math.hypot(ex, ey)
        acc[A_ERR_SEQ] = broadcast[B_SEQ]
        acc[A_ERR_X2] = 0.0
        acc[A_ERR_Y2] = 0.0
    else:
        ddx = ex - 2.0 * acc[A_ERR_X] + acc[A_ERR_X2]
        ddy = ey - 2.0 * acc[A_ERR_Y] + acc[A_ERR_Y2]
        a = math.hypot(ddx, ddy)
        acc[A_ERR_X2] = acc[A_ERR_X]
        acc[A_ERR_Y2] = acc[A_ERR_Y]
    acc[A_ERR_X] = ex
    acc[A_ERR_Y] = ey
    acc[A_ERR_ACC_MAX] = max(acc[A_ERR_ACC_MAX], a / (dt_s * dt_s))


@njit(cache=True)
def initial_broadcasts(
    params: np.ndarray, vehicles: np.ndarray, wind: np.ndarray, broadcasts: np.ndarray
) -> None:
    """Neighbour estimates for the very first control step: the initial poses at airspeed u0.

    Each follower's real first broadcast follows its first control update (docs/control.md,
    event trigger).
    """
    n_runs, n_followers = vehicles.shape[0], vehicles.shape[1]
    for r in range(n_runs):
        for i in range(n_followers):
            v = vehicles[r, i]
            wx, wy = mean_wind(wind, i, 0.0)
            vgx, vgy = ground_velocity(v, wx, wy)
            write_broadcast(broadcasts[r, i], v[V_X], v[V_Y], vgx, vgy, 0.0, 0.0)


@njit(parallel=True, cache=True)
def run_steps(
    k_start: int,
    n_steps: int,
    dt_s: float,
    t_metrics_s: float,
    t_usde_s: float,
    tolerance_m: float,
    arc_tolerance_m: float,
    path: np.ndarray,
    params: np.ndarray,
    adjacency: np.ndarray,
    leader_w: np.ndarray,
    leader_arc0_m: float,
    limits: np.ndarray,
    wind: np.ndarray,
    wind_phase_s: np.ndarray,
    noise_sd: np.ndarray,
    noise: np.ndarray,
    vehicles: np.ndarray,
    controllers: np.ndarray,
    broadcasts: np.ndarray,
    previous: np.ndarray,
    fresh: np.ndarray,
    acc: np.ndarray,
    record: np.ndarray,
    record_every: int,
    events: np.ndarray,
    event_count: np.ndarray,
) -> None:
    """Advance every run by ``n_steps`` control steps starting at step ``k_start``.

    Shapes: params (N, P), vehicles (R, N, V), controllers (R, N, S), broadcasts (R, N, B),
    previous (R, N, B) the broadcast each one replaced, fresh (R, N) 1 while a replacement is
    not yet seen by the receivers, acc (R, N, A), noise (R, n_steps, N, 7) or (0, 0, 0, 0)
    for noise-free runs,
    record (n_rec, N, R_SIZE) for run 0 or empty, events (N, capacity) for run 0.
    """
    n_runs, n_followers = vehicles.shape[0], vehicles.shape[1]
    perimeter = path[PATH_PERIMETER]
    u0 = params[0, P_U0]
    noisy = noise.shape[0] > 0
    slots = np.empty(n_followers)
    for i in range(n_followers):
        slots[i] = params[i, P_SLOT]
    for r in prange(n_runs):
        out = np.empty(O_SIZE)
        nb_arc = np.empty(n_followers)
        nb_rate = np.empty(n_followers)
        nb_jump = np.empty(n_followers)
        true_arc = np.empty(n_followers)
        true_grad = np.empty((n_followers, 2))
        true_vg = np.empty((n_followers, 2))
        wind_now = np.empty((n_followers, 2))
        meas = np.empty((n_followers, 5))
        commands = np.empty((n_followers, 3))  # airspeed, turn rate, course-rate gain
        e_h_bar = np.empty(n_followers)
        exact = np.empty(n_followers, dtype=np.bool_)  # the FC's estimate is the truth
        fc_sliding = np.empty((n_followers, 3))  # the FC's m, h1 and metric path error
        for k in range(n_steps):
            step = k_start + k
            t = step * dt_s
            leader_arc = floor_mod(leader_arc0_m + u0 * t, perimeter)
            late = t >= t_metrics_s
            recording = r == 0 and record.shape[0] > 0 and step % record_every == 0
            rec_row = step // record_every
            # measurements (the FC's own estimate) and truth
            for i in range(n_followers):
                v = vehicles[r, i]
                if k == 0:
                    wind_now[i] = mean_wind(wind, i, t + wind_phase_s[r, i])
                vgx, vgy = ground_velocity(v, wind_now[i, 0], wind_now[i, 1])
                true_vg[i, 0] = vgx
                true_vg[i, 1] = vgy
                meas[i, 0] = v[V_X]
                meas[i, 1] = v[V_Y]
                meas[i, 2] = v[V_THETA]
                meas[i, 3] = vgx
                meas[i, 4] = vgy
                if noisy:
                    meas[i, 0] += noise_sd[SD_POS] * noise[r, k, i, N_X]
                    meas[i, 1] += noise_sd[SD_POS] * noise[r, k, i, N_Y]
                    meas[i, 2] += noise_sd[SD_HEADING] * noise[r, k, i, N_THETA]
                    meas[i, 3] += noise_sd[SD_VEL] * noise[r, k, i, N_VX]
                    meas[i, 4] += noise_sd[SD_VEL] * noise[r, k, i, N_VY]
                true_arc[i], true_grad[i, 0], true_grad[i, 1] = arc_coordinate(path, v[V_X], v[V_Y])
                exact[i] = (
                    meas[i, 0] == v[V_X]
                    and meas[i, 1] == v[V_Y]
                    and meas[i, 2] == v[V_THETA]
                    and meas[i, 3] == vgx
                    and meas[i, 4] == vgy
                )
            # neighbour estimates from the last broadcasts (same for every receiver here)
            for j in range(n_followers):
                pred_j = int(params[j, P_ETM_PRED])
                horizon_j = params[j, P_ETM_HORIZON]
                u0_j = params[j, P_U0]
                prediction = predict(broadcasts[r, j], t, pred_j)
                arc_h, rate_h = predict_arc_from(
                    path, broadcasts[r, j], t, pred_j, horizon_j, u0_j, prediction
                )
                nb_arc[j] = arc_h
                nb_rate[j] = rate_h
                nb_jump[j] = 0.0
                if fresh[r, j] != 0.0:
                    nb_jump[j] = predict_arc(path, previous[r, j], t, pred_j, horizon_j, u0_j)[0]
                    fresh[r, j] = 0.0
                xh, yh = prediction[0], prediction[1]
                err = math.hypot(xh - vehicles[r, j, V_X], yh - vehicles[r, j, V_Y])
                acc[r, j, A_NB_ERR_MAX] = max(acc[r, j, A_NB_ERR_MAX], err)
                if step > 0:  # (step 0 predicts from the initial poses, not a broadcast)
                    _trigger_error_acceleration(acc[r, j], broadcasts[r, j], xh, yh, meas[j], dt_s)
                if recording:
                    record[rec_row, j, R_NB_ERR] = err
            # guidance of every FC
            for i in range(n_followers):
                st = controllers[r, i]
                u_prev = st[S_U]
                jump = 0.0
                for j in range(n_followers):
                    if nb_jump[j] != 0.0 and adjacency[i, j] != 0.0:
                        jump += estimate_jump(path, adjacency[i, j], nb_jump[j], nb_arc[j])
                if exact[i]:
                    arc, ell_x, ell_y = true_arc[i], true_grad[i, 0], true_grad[i, 1]
                else:  # (a noisy estimate: its own projection)
                    arc, ell_x, ell_y = arc_coordinate(path, meas[i, 0], meas[i, 1])
                follower_control_on_arc(
                    params[i],
                    path,
                    st,
                    out,
                    meas[i, 0],
                    meas[i, 1],
                    meas[i, 2],
                    meas[i, 3],
                    meas[i, 4],
                    dt_s,
                    leader_arc,
                    leader_w[i],
                    nb_arc,
                    nb_rate,
                    adjacency[i],
                    slots,
                    jump,
                    arc,
                    ell_x,
                    ell_y,
                )
                u = out[O_U]
                omega = out[O_OMEGA]
                commands[i, 0] = u
                commands[i, 1] = omega
                commands[i, 2] = out[O_TURN_GAIN]
                e_h_bar[i] = out[O_EH_BAR]
                acc[r, i, A_FW_HAT] = out[O_FW_HAT]
                fc_sliding[i, 0] = out[O_M]
                fc_sliding[i, 1] = out[O_H1]
                fc_sliding[i, 2] = out[O_PATH_M]
                acc[r, i, A_DHAT] = out[O_DHAT]
                if recording:
                    record[rec_row, i, R_U] = u
                    record[rec_row, i, R_OMEGA] = omega
                    record[rec_row, i, R_EH_BAR] = out[O_EH_BAR]
                    record[rec_row, i, R_FW_HAT] = out[O_FW_HAT]
                    record[rec_row, i, R_DHAT] = out[O_DHAT]
                # the event trigger (the uncounted first broadcast after the first update)
                bc = broadcasts[r, i]
                previous[r, i] = bc
                last_t = bc[B_T]
                fired = trigger_and_broadcast(
                    params[i], st, bc, meas[i, 0], meas[i, 1], meas[i, 2], meas[i, 3],
                    meas[i, 4], u_prev, u, omega, e_h_bar[i], t, dt_s, step == 0,
                )  # fmt: skip
                if fired:
                    fresh[r, i] = 1.0
                if fired and step > 0:
                    interval = t - last_t
                    n = acc[r, i, A_TRIGGERS]
                    acc[r, i, A_MIN_INTERVAL] = (
                        interval if n == 0 else min(acc[r, i, A_MIN_INTERVAL], interval)
                    )
                    acc[r, i, A_SUM_INTERVAL] += interval
                    acc[r, i, A_TRIGGERS] = n + 1.0
                    acc[r, i, A_LAST_TRIGGER] = t
                    if r == 0 and events.shape[1] > 0:
                        c = event_count[i]
                        if c < events.shape[1]:
                            events[i, c] = t
                        event_count[i] = c + 1
            # truth metrics
            for i in range(n_followers):
                v = vehicles[r, i]
                if exact[i] and int(params[i, P_HDG_MODE]) != HEADING_MODE_PAPER:
                    # the course law's terms do not depend on the airspeed: on an exact
                    # estimate the FC's are the truth's, to the bit
                    m_true, h1_true, d_true = fc_sliding[i, 0], fc_sliding[i, 1], fc_sliding[i, 2]
                else:
                    m_true, h1_true, _, _, d_true = sliding_variable(
                        params[i],
                        path,
                        v[V_X],
                        v[V_Y],
                        v[V_THETA],
                        true_vg[i, 0],
                        true_vg[i, 1],
                        v[V_U],
                    )
                along_true = true_grad[i, 0] * (wind_now[i, 0] + v[V_GUST_X]) + true_grad[i, 1] * (
                    wind_now[i, 1] + v[V_GUST_Y]
                )
                # USDE errors: F over the previous step, on the true state, against the
                # estimate made from the data up to this step
                if step > 0 and t >= t_usde_s:
                    f_true = (
                        wrap_angle(m_true - acc[r, i, A_M_PREV]) / dt_s
                        - acc[r, i, A_W_PREV]
                        - acc[r, i, A_H1_PREV]
                    )
                    acc[r, i, A_USDE_W_SS] += (acc[r, i, A_FW_HAT] - f_true) ** 2
                    acc[r, i, A_USDE_V_SS] += (acc[r, i, A_DHAT] - along_true) ** 2
                    acc[r, i, A_USDE_N] += 1.0
                acc[r, i, A_M_PREV] = m_true
                acc[r, i, A_W_PREV] = commands[i, 1] * commands[i, 2]  # the known turn input
                acc[r, i, A_H1_PREV] = h1_true
                e_h = _true_arc_error(
                    perimeter, i, true_arc, leader_arc, adjacency, leader_w, slots
                )
                if abs(d_true) > tolerance_m:
                    acc[r, i, A_LAST_OUT] = t
                acc[r, i, A_FINAL_PATH] = abs(d_true)
                if abs(e_h) > arc_tolerance_m:
                    acc[r, i, A_LAST_ARC_OUT] = t
                acc[r, i, A_FINAL_ARC] = abs(e_h)
                if late:
                    acc[r, i, A_MAX_PATH] = max(acc[r, i, A_MAX_PATH], abs(d_true))
                    acc[r, i, A_MAX_EH] = max(acc[r, i, A_MAX_EH], abs(e_h))
                    gap_err = abs(gap_error(true_arc[i] - leader_arc, slots[i], perimeter))
                    for j in range(n_followers):
                        if j != i:
                            desired = slots[i] - slots[j]
                            err = gap_error(true_arc[i] - true_arc[j], desired, perimeter)
                            gap_err = max(gap_err, abs(err))
                    acc[r, i, A_MAX_GAP] = max(acc[r, i, A_MAX_GAP], gap_err)
                if recording:
                    record[rec_row, i, R_X] = v[V_X]
                    record[rec_row, i, R_Y] = v[V_Y]
                    record[rec_row, i, R_THETA] = v[V_THETA]
                    record[rec_row, i, R_PATH] = d_true
                    record[rec_row, i, R_EH] = e_h
                    record[rec_row, i, R_D_TRUE] = along_true
            # world
            t_next = (step + 1) * dt_s
            for i in range(n_followers):
                gx = noise[r, k, i, N_GX] if noisy else 0.0
                gy = noise[r, k, i, N_GY] if noisy else 0.0
                phase = wind_phase_s[r, i]
                wind_mid = mean_wind(wind, i, t + 0.5 * dt_s + phase)
                wind_end = mean_wind(wind, i, t_next + phase)
                step_vehicle(
                    vehicles[r, i],
                    limits,
                    wind,
                    dt_s,
                    commands[i, 0],
                    commands[i, 1],
                    (wind_now[i, 0], wind_now[i, 1]),
                    wind_mid,
                    wind_end,
                    gx,
                    gy,
                )
                wind_now[i, 0] = wind_end[0]
                wind_now[i, 1] = wind_end[1]


def empty_noise() -> np.ndarray:
    """The placeholder for noise-free runs."""
    return np.zeros((0, 0, 0, 0))
