"""Onboard state estimator of one FC: IMU-driven Kalman filter with delayed vision and flow.

Pure model: time and every measurement are passed in; no I/O, no clock (DESIGN.md 2, 6).
See docs/estimator.md for the equations, the tuning and the measured accuracy.

Frames. World = the Vicon hall frame: x east, y north, z up; yaw (heading) counter-clockwise
from +x. Body = FLU (x forward, y left, z up). The caller (the FC endpoint) converts the
MAVLink NED/FRD messages into these frames before calling in.

Model. The vehicle is level (the SITL world is a planar unicycle plus vertical motion), so
the body-to-world rotation is the yaw rotation alone. The IMU delivers the body specific
force (accelerometer, +g on z at rest) and the body z rate (gyro). The filter rotates the
specific force into the world frame with its own (mid-step) yaw estimate and removes gravity.

States. Three decoupled axis blocks ``[p, v, b]`` (position, velocity, world-frame
accelerometer bias) for x, y and z, each with its own 3x3 covariance, and a heading block
``[yaw, gyro_bias]`` with a 2x2 covariance. Decoupling is exact for isotropic horizontal
measurement noise (vision, flow); the cross terms it drops (yaw error times acceleration,
the bias rotating with the body) are handled by noise inflation, see docs/estimator.md.

Delayed vision. A ring buffer keeps, for every IMU step of the last ``history_s``, the filter
snapshot after that step, the IMU input and the flow sample fused in it. A vision fix
stamped ``t_meas`` restarts from the snapshot just before it, predicts to exactly
``t_meas``, fuses, and re-propagates the stored IMU inputs and flow samples to now. For this
linear filter that is the exact delayed update.

The compiled kernels work on flat float arrays whose slots are the ``F_*`` / ``R_*`` / ``C_*``
constants below, so a batched caller can drive them directly.
"""

from __future__ import annotations

import enum
import math
import operator
from collections import deque
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

# --------------------------------------------------------------------------------------------
# Slots of the flat filter vector ``f``
# --------------------------------------------------------------------------------------------

# axis block: state [p, v, b] then the upper triangle of its covariance
A_P = 0
A_V = 1
A_B = 2
A_PP = 3
A_PV = 4
A_PB = 5
A_VV = 6
A_VB = 7
A_BB = 8
A_SIZE = 9

F_AX = 0  # x axis block
F_AY = 9  # y axis block
F_AZ = 18  # z axis block
F_PSI = 27  # yaw [rad], wrapped to (-pi, pi]
F_BG = 28  # gyro bias [rad/s]
F_YPP = 29  # yaw covariance: var(yaw), cov(yaw, bg), var(bg)
F_YPB = 30
F_YBB = 31
F_T = 32  # time of the state [s]
F_RATE = 33  # bias-corrected yaw rate of the last step [rad/s]
F_SIZE = 34
ESTIMATE_POSITION_SLOTS = np.array([F_AX + A_P, F_AY + A_P, F_AZ + A_P])  # x, y, z in ``f``
_estimate_values = operator.itemgetter(
    F_AX + A_P, F_AY + A_P, F_AZ + A_P, F_AX + A_V, F_AY + A_V, F_AZ + A_V, F_PSI, F_RATE
)  # what estimate() returns, in its order (from the state as a list)
_STD_SLOTS = np.array(
    [F_AX + A_PP, F_AY + A_PP, F_AZ + A_PP, F_AX + A_VV, F_AY + A_VV, F_AZ + A_VV, F_YPP]
)  # the variances std() takes the roots of
_horizontal_variances = operator.itemgetter(F_AX + A_PP, F_AY + A_PP, F_AX + A_VV, F_AY + A_VV)
_positions = operator.itemgetter(F_AX + A_P, F_AY + A_P, F_AZ + A_P)
_NO_OVERFLOW = 1e308  # values whose magnitudes sum to this sum to a finite float in any order

# ring row: the snapshot ``f`` after the step, then that step's inputs
R_DT = F_SIZE  # IMU interval ending at the row's time [s]
R_AX = F_SIZE + 1  # body specific force [m/s^2]
R_AY = F_SIZE + 2
R_AZ = F_SIZE + 3
R_GZ = F_SIZE + 4  # body z rate [rad/s]
R_FLOW = F_SIZE + 5  # 1 if a flow sample was fused in this step
R_FVX = F_SIZE + 6  # that flow sample, body frame [m/s]
R_FVY = F_SIZE + 7
R_VALID = F_SIZE + 8  # 1 if the snapshot holds an initialised state
R_SIZE = F_SIZE + 9

# ring bookkeeping (int64)
M_HEAD = 0  # index of the newest row
M_COUNT = 1  # rows in use
M_INIT = 2  # 1 once initialised from a vision fix
M_SIZE = 3

# compiled-kernel configuration vector
C_QA = 0  # accelerometer white-noise PSD [(m/s^2)^2 s]
C_QV = 1  # extra velocity random walk PSD (model mismatch) [(m/s)^2 / s]
C_QB = 2  # accelerometer-bias random walk PSD [(m/s^2)^2 / s]
C_QG = 3  # gyro white-noise PSD [rad^2 / s]
C_QBG = 4  # gyro-bias random walk PSD [(rad/s)^2 / s]
C_GRAVITY = 5  # [m/s^2]
C_YAW_CORR = 6  # correlation time given to the yaw-error acceleration error [s]
C_FLOW_K = 7  # flow noise std per metre of height [1/s]
C_FLOW_FLOOR = 8  # flow noise std floor [m/s]
C_FLOW_HMIN = 9  # minimum height for flow [m]
C_GROUND_Z = 10  # world z of the floor [m]
C_FLOW_GATE = 11  # flow chi-square gate (2 dof)
C_FLOW_YAW_N = 12  # flow samples sharing one yaw error (inflation of its share)
C_SIZE = 13

# kernel return codes
K_ACCEPTED = 0
K_REJECTED = 1
K_STALE = 2
K_SKIPPED = 3

# FORMATION_ESTIMATOR_HEALTH bits (firmware_model/mavlink dialect; a test checks they match)
HEALTH_VISION_OK = 1
HEALTH_FLOW_OK = 2
HEALTH_IMU_OK = 4
HEALTH_DIVERGED = 8


# --------------------------------------------------------------------------------------------
# Compiled kernels
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _wrap(angle_rad: float) -> float:
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


@njit(cache=True)
def _axis_predict(f: np.ndarray, o: int, dt: float, a: float, q_acc: float, q_b: float) -> None:
    """Constant-acceleration step of one ``[p, v, b]`` block; ``a`` is the raw world accel."""
    u = a - f[o + A_B]
    p = f[o + A_P]
    v = f[o + A_V]
    f[o + A_P] = p + v * dt + 0.5 * u * dt * dt
    f[o + A_V] = v + u * dt
    h = 0.5 * dt * dt
    ppp = f[o + A_PP]
    ppv = f[o + A_PV]
    ppb = f[o + A_PB]
    pvv = f[o + A_VV]
    pvb = f[o + A_VB]
    pbb = f[o + A_BB]
    # A = F P with F = [[1, dt, -h], [0, 1, -dt], [0, 0, 1]], then P' = A F^T + Q
    a_pp = ppp + dt * ppv - h * ppb
    a_pv = ppv + dt * pvv - h * pvb
    a_pb = ppb + dt * pvb - h * pbb
    a_vv = pvv - dt * pvb
    a_vb = pvb - dt * pbb
    dt2 = dt * dt
    # the sample gives the mean acceleration, not when in the interval it acted (a velocity
    # step at its start moves the body 0.5 u dt^2 further): that much position uncertainty
    q_timing = (h * u) ** 2
    f[o + A_PP] = a_pp + dt * a_pv - h * a_pb + q_acc * dt2 * dt / 3.0 + q_timing
    f[o + A_PV] = a_pv - dt * a_pb + q_acc * 0.5 * dt2
    f[o + A_PB] = a_pb
    f[o + A_VV] = a_vv - dt * a_vb + q_acc * dt
    f[o + A_VB] = a_vb
    f[o + A_BB] = pbb + q_b * dt


@njit(cache=True)
def _axis_update(f: np.ndarray, o: int, i: int, innov: float, s: float) -> None:
    """Scalar update of state ``i`` (A_P or A_V) of a block; ``s`` = innovation variance."""
    if i == A_P:
        c0 = f[o + A_PP]
        c1 = f[o + A_PV]
        c2 = f[o + A_PB]
    else:
        c0 = f[o + A_PV]
        c1 = f[o + A_VV]
        c2 = f[o + A_VB]
    g = innov / s
    f[o + A_P] += c0 * g
    f[o + A_V] += c1 * g
    f[o + A_B] += c2 * g
    inv = 1.0 / s
    f[o + A_PP] -= c0 * c0 * inv
    f[o + A_PV] -= c0 * c1 * inv
    f[o + A_PB] -= c0 * c2 * inv
    f[o + A_VV] -= c1 * c1 * inv
    f[o + A_VB] -= c1 * c2 * inv
    f[o + A_BB] -= c2 * c2 * inv


@njit(cache=True)
def predict_kernel(
    f: np.ndarray, cfg: np.ndarray, dt: float, ax: float, ay: float, az: float, gz: float
) -> None:
    """Propagate ``f`` by ``dt`` with body specific force (ax, ay, az) and z rate gz.

    Does not touch ``f[F_T]`` (the caller owns time).
    """
    rate = gz - f[F_BG]
    dpsi = rate * dt
    psi_mid = f[F_PSI] + 0.5 * dpsi
    c = math.cos(psi_mid)
    s = math.sin(psi_mid)
    awx = c * ax - s * ay
    awy = s * ax + c * ay
    awz = az - cfg[C_GRAVITY]
    # the accelerometer bias is fixed in the body: turn its world-frame estimate with it
    cd = math.cos(dpsi)
    sd = math.sin(dpsi)
    bx = f[F_AX + A_B]
    by = f[F_AY + A_B]
    f[F_AX + A_B] = cd * bx - sd * by
    f[F_AY + A_B] = sd * bx + cd * by
    q_base = cfg[C_QA] + cfg[C_QV]
    # yaw error turns the horizontal acceleration: a slowly varying error of |a| * sigma_yaw
    q_h = q_base + (awx * awx + awy * awy) * f[F_YPP] * cfg[C_YAW_CORR]
    _axis_predict(f, F_AX, dt, awx, q_h, cfg[C_QB])
    _axis_predict(f, F_AY, dt, awy, q_h, cfg[C_QB])
    _axis_predict(f, F_AZ, dt, awz, q_base, cfg[C_QB])
    # heading: yaw' = yaw + (gz - bg) dt, F = [[1, -dt], [0, 1]]
    ypp = f[F_YPP]
    ypb = f[F_YPB]
    ybb = f[F_YBB]
    f[F_PSI] = _wrap(f[F_PSI] + dpsi)
    f[F_YPP] = ypp - 2.0 * dt * ypb + dt * dt * ybb + cfg[C_QG] * dt
    f[F_YPB] = ypb - dt * ybb
    f[F_YBB] = ybb + cfg[C_QBG] * dt
    f[F_RATE] = rate


@njit(cache=True)
def _flow_apply(f: np.ndarray, cfg: np.ndarray, vbx: float, vby: float) -> tuple[int, float]:
    """Fuse a body-frame ground velocity at the current state: (code, NIS).

    Code K_ACCEPTED, K_REJECTED (gated) or K_SKIPPED (estimated height below the flow
    minimum). Noise std ``k * height + floor``, plus the yaw uncertainty's share.
    """
    height = f[F_AZ + A_P] - cfg[C_GROUND_Z]
    if height < cfg[C_FLOW_HMIN]:
        return K_SKIPPED, -1.0
    std = cfg[C_FLOW_K] * height + cfg[C_FLOW_FLOOR]
    c = math.cos(f[F_PSI])
    s = math.sin(f[F_PSI])
    zx = c * vbx - s * vby
    zy = s * vbx + c * vby
    r = std * std + (vbx * vbx + vby * vby) * f[F_YPP] * cfg[C_FLOW_YAW_N]
    ix = zx - f[F_AX + A_V]
    iy = zy - f[F_AY + A_V]
    sx = f[F_AX + A_VV] + r
    sy = f[F_AY + A_VV] + r
    nis = ix * ix / sx + iy * iy / sy
    if nis > cfg[C_FLOW_GATE]:
        return K_REJECTED, nis
    _axis_update(f, F_AX, A_V, ix, sx)
    _axis_update(f, F_AY, A_V, iy, sy)
    return K_ACCEPTED, nis


@njit(cache=True)
def imu_step_kernel(
    f: np.ndarray,
    cfg: np.ndarray,
    ring: np.ndarray,
    meta: np.ndarray,
    t: float,
    ax: float,
    ay: float,
    az: float,
    gz: float,
) -> int:
    """Predict to ``t`` (if initialised) and append the step to the ring. -1 if t <= last."""
    count = meta[M_COUNT]
    if count > 0:
        dt = t - f[F_T]
        if dt <= 0.0:
            return -1
        if meta[M_INIT] == 1:
            predict_kernel(f, cfg, dt, ax, ay, az, gz)
        else:
            f[F_RATE] = gz
    else:
        dt = 0.0
    f[F_T] = t
    size = ring.shape[0]
    head = (meta[M_HEAD] + 1) % size
    meta[M_HEAD] = head
    meta[M_COUNT] = min(count + 1, size)
    row = ring[head]
    row[:F_SIZE] = f
    row[R_DT] = dt
    row[R_AX] = ax
    row[R_AY] = ay
    row[R_AZ] = az
    row[R_GZ] = gz
    row[R_FLOW] = 0.0
    row[R_VALID] = float(meta[M_INIT])
    return 0


@njit(cache=True)
def flow_step_kernel(
    f: np.ndarray, cfg: np.ndarray, ring: np.ndarray, meta: np.ndarray, vbx: float, vby: float
) -> int:
    """Fuse a flow sample at the current step and record it for re-propagation.

    Returns the ``_flow_apply`` code, or K_STALE before initialisation (recorded only).
    Gated and pre-initialisation samples are recorded too: a re-propagation after a
    delayed fix (or the initialisation) re-gates them against the corrected state.
    """
    row = ring[meta[M_HEAD]]
    code = K_STALE
    if meta[M_INIT] == 1:
        code, _ = _flow_apply(f, cfg, vbx, vby)
        if code == K_ACCEPTED:
            row[:F_SIZE] = f
    if code != K_SKIPPED:
        row[R_FLOW] = 1.0
        row[R_FVX] = vbx
        row[R_FVY] = vby
    return code


@njit(cache=True)
def _set_initial_state(f: np.ndarray, init: np.ndarray) -> None:
    """Initial state and covariance from ``init`` (see ``vision_step_kernel``)."""
    for k in range(3):
        o = k * A_SIZE
        f[o + A_P] = init[k]
        f[o + A_V] = init[4 + k]
        f[o + A_B] = 0.0
        f[o + A_PP] = init[7]
        f[o + A_PV] = 0.0
        f[o + A_PB] = 0.0
        f[o + A_VV] = init[9 + k]
        f[o + A_VB] = 0.0
        f[o + A_BB] = init[12]
    f[F_PSI] = _wrap(init[3])
    f[F_BG] = 0.0
    f[F_YPP] = init[8]
    f[F_YPB] = 0.0
    f[F_YBB] = init[13]


@njit(cache=True)
def vision_step_kernel(
    f: np.ndarray,
    cfg: np.ndarray,
    ring: np.ndarray,
    meta: np.ndarray,
    t_meas: float,
    meas: np.ndarray,
    mode: int,
    out: np.ndarray,
) -> None:
    """Fuse (mode 0) or initialise from (mode 1) a vision fix taken at ``t_meas``.

    ``meas`` (mode 0): x, y, z, yaw, var_pos, var_yaw, use_yaw, gate_pos, gate_yaw.
    ``meas`` (mode 1): x, y, z, yaw, vx, vy, vz, var_pos, var_yaw, var_vx, var_vy, var_vz,
    var_bias_acc, var_bias_gyro.
    ``out`` receives: position code, yaw code, position NIS, yaw NIS, restart row age.
    """
    out[0] = K_STALE
    out[1] = K_STALE
    out[2] = -1.0
    out[3] = -1.0
    out[4] = 0.0
    size = ring.shape[0]
    head = meta[M_HEAD]
    count = meta[M_COUNT]
    if count == 0:
        return
    # newest row at or before t_meas
    j = -1
    age = 0
    if t_meas >= f[F_T]:
        j = head
    else:
        idx = head
        for back in range(count):
            idx = (head - back) % size
            if ring[idx, F_T] <= t_meas:
                j = idx
                age = back
                break
    if j < 0:
        return
    if mode == 0 and ring[j, R_VALID] == 0.0:
        return
    out[4] = age
    # restart from row j, stepping to t_meas inside the following interval
    f[:] = ring[j, :F_SIZE]
    nxt = (j + 1) % size
    tau = 0.0
    if j != head:
        tau = t_meas - ring[j, F_T]
        if tau > 0.0 and mode == 0:
            row = ring[nxt]
            predict_kernel(f, cfg, tau, row[R_AX], row[R_AY], row[R_AZ], row[R_GZ])
    if mode == 1:
        _set_initial_state(f, meas)
        out[0] = K_ACCEPTED
        out[1] = K_ACCEPTED
        # older snapshots belong to the previous (if any) track: forget them
        idx = j
        for _ in range(count):
            ring[idx, R_VALID] = 0.0
            idx = (idx - 1) % size
            if idx == head:
                break
    else:
        s_x = f[F_AX + A_PP] + meas[4]
        s_y = f[F_AY + A_PP] + meas[4]
        s_z = f[F_AZ + A_PP] + meas[4]
        i_x = meas[0] - f[F_AX + A_P]
        i_y = meas[1] - f[F_AY + A_P]
        i_z = meas[2] - f[F_AZ + A_P]
        nis_p = i_x * i_x / s_x + i_y * i_y / s_y + i_z * i_z / s_z
        out[2] = nis_p
        pos_ok = nis_p <= meas[7]
        yaw_ok = False
        if meas[6] > 0.0:
            s_w = f[F_YPP] + meas[5]
            i_w = _wrap(meas[3] - f[F_PSI])
            nis_w = i_w * i_w / s_w
            out[3] = nis_w
            yaw_ok = nis_w <= meas[8]
            out[1] = K_ACCEPTED if yaw_ok else K_REJECTED
        else:
            out[1] = K_SKIPPED
        out[0] = K_ACCEPTED if pos_ok else K_REJECTED
        if not pos_ok and not yaw_ok:
            f[:] = ring[head, :F_SIZE]
            return
        if pos_ok:
            _axis_update(f, F_AX, A_P, i_x, s_x)
            _axis_update(f, F_AY, A_P, i_y, s_y)
            _axis_update(f, F_AZ, A_P, i_z, s_z)
        if yaw_ok:
            ypp = f[F_YPP]
            ypb = f[F_YPB]
            ybb = f[F_YBB]
            f[F_PSI] = _wrap(f[F_PSI] + ypp * i_w / s_w)
            f[F_BG] += ypb * i_w / s_w
            f[F_YPP] = ypp - ypp * ypp / s_w
            f[F_YPB] = ypb - ypp * ypb / s_w
            f[F_YBB] = ybb - ypb * ypb / s_w
    if j == head:
        ring[head, :F_SIZE] = f
        ring[head, R_VALID] = 1.0
        return
    # re-propagate the stored inputs (and re-fuse the stored flow samples) up to now
    first = True
    idx = j
    while idx != head:
        idx = (idx + 1) % size
        row = ring[idx]
        dt = row[R_DT] - tau if first else row[R_DT]
        first = False
        if dt > 0.0:
            predict_kernel(f, cfg, dt, row[R_AX], row[R_AY], row[R_AZ], row[R_GZ])
        f[F_T] = row[F_T]
        if row[R_FLOW] > 0.0:
            _flow_apply(f, cfg, row[R_FVX], row[R_FVY])
        row[:F_SIZE] = f
        row[R_VALID] = 1.0


# --------------------------------------------------------------------------------------------
# Python wrapper
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise model, gates and timeouts of the onboard estimator (defaults: lab scale)."""

    imu_rate_hz: float = 200.0
    """Nominal IMU / estimator rate; the per-sample noise figures below refer to it."""
    accel_noise_mps2: float = 0.05
    """Accelerometer white noise, std per sample at ``imu_rate_hz``."""
    accel_bias_rw_mps2_per_sqrt_s: float = 0.003
    """Accelerometer bias random walk."""
    vel_rw_mps_per_sqrt_s: float = 0.005
    """Extra velocity random walk for model mismatch (gusts, vibration, sampling)."""
    gyro_noise_rps: float = 0.005
    """Gyro white noise, std per sample at ``imu_rate_hz``."""
    gyro_bias_rw_rps_per_sqrt_s: float = 2e-4
    """Gyro bias random walk."""
    gravity_mps2: float = 9.80665
    yaw_error_corr_s: float = 1.0
    """Correlation time given to the acceleration error |a| * yaw error (noise inflation)."""
    vision_pos_std_m: float = 0.003
    """Default vision position noise (used when the fix carries no covariance)."""
    vision_yaw_std_rad: float = 0.005
    """Default vision yaw noise."""
    vision_gate_chi2: float = 16.27
    """Position innovation gate: chi-square, 3 dof, p = 0.999."""
    yaw_gate_chi2: float = 10.83
    """Yaw innovation gate: chi-square, 1 dof, p = 0.999."""
    flow_gate_chi2: float = 13.82
    """Flow innovation gate: chi-square, 2 dof, p = 0.999."""
    flow_rate_hz: float = 50.0
    """Nominal flow rate (sets how many samples share one yaw error, see docs)."""
    flow_noise_mps_per_m: float = 0.03
    """Flow velocity noise per metre of height above ground."""
    flow_noise_floor_mps: float = 0.005
    flow_min_height_m: float = 0.3
    """Below this estimated height the flow is not fused (take-off, landing, on ground)."""
    flow_min_quality: int = 50
    """Flow samples of lower quality (0-255) are not fused."""
    ground_z_m: float = 0.0
    """World z of the floor (flow height reference)."""
    init_vel_std_mps: float = 25.0
    """Initial velocity std when no flow sample is at hand (the next fixes then fix it)."""
    init_accel_bias_std_mps2: float = 0.1
    init_gyro_bias_std_rps: float = 0.01
    history_s: float = 0.5
    """Length of the delayed-measurement history; older vision fixes are stale."""
    compensate_delay: bool = True
    """False: fuse vision fixes as if taken now (the naive update, for comparison)."""
    vision_timeout_s: float = 0.2
    flow_timeout_s: float = 0.2
    imu_timeout_s: float = 0.02
    max_pos_std_m: float = 0.5
    """Diverged when the horizontal position std exceeds this."""
    max_vel_std_mps: float = 1.0
    """Diverged when the horizontal velocity std exceeds this."""
    reject_diverged_s: float = 0.2
    """Diverged when every vision fix of this long has been rejected."""
    max_position_m: float = 10_000.0
    """Diverged when |x|, |y| or |z| of the estimate exceeds this: no fix outside it gets in
    (the FC's inbound envelope, ``firmware_model.mavlink.envelope.MAX_COORDINATE_M``)."""
    max_dead_reckoning_s: float = 2.0
    """Diverged when no vision fix has been accepted for this long (measurement time):
    IMU and flow alone bound the velocity, not the position (FC parameter FS_VIS_TIMEOUT)."""
    reset_after_s: float = 0.5
    """Re-initialise from vision after this long of rejected fixes (and at least 3)."""

    def __post_init__(self) -> None:
        for name in (
            "imu_rate_hz",
            "accel_noise_mps2",
            "gyro_noise_rps",
            "vision_pos_std_m",
            "vision_yaw_std_rad",
            "vision_gate_chi2",
            "yaw_gate_chi2",
            "flow_gate_chi2",
            "history_s",
            "vision_timeout_s",
            "flow_timeout_s",
            "imu_timeout_s",
            "max_dead_reckoning_s",
            "max_position_m",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"EstimatorConfig.{name} must be finite and > 0, got {value}")

    def kernel_vector(self) -> np.ndarray:
        """The ``C_*`` vector of the compiled kernels (PSDs from the per-sample figures)."""
        dt_nom = 1.0 / self.imu_rate_hz
        cfg = np.zeros(C_SIZE)
        cfg[C_QA] = self.accel_noise_mps2**2 * dt_nom
        cfg[C_QV] = self.vel_rw_mps_per_sqrt_s**2
        cfg[C_QB] = self.accel_bias_rw_mps2_per_sqrt_s**2
        cfg[C_QG] = self.gyro_noise_rps**2 * dt_nom
        cfg[C_QBG] = self.gyro_bias_rw_rps_per_sqrt_s**2
        cfg[C_GRAVITY] = self.gravity_mps2
        cfg[C_YAW_CORR] = self.yaw_error_corr_s
        cfg[C_FLOW_K] = self.flow_noise_mps_per_m
        cfg[C_FLOW_FLOOR] = self.flow_noise_floor_mps
        cfg[C_FLOW_HMIN] = self.flow_min_height_m
        cfg[C_GROUND_Z] = self.ground_z_m
        cfg[C_FLOW_GATE] = self.flow_gate_chi2
        cfg[C_FLOW_YAW_N] = max(1.0, self.yaw_error_corr_s * self.flow_rate_hz)
        return cfg


class VisionOutcome(enum.IntEnum):
    """What became of a vision fix (its position part)."""

    ACCEPTED = 0
    REJECTED = 1
    """Failed the innovation gate."""
    STALE = 2
    """Older than the history, out of order, or from before initialisation."""
    INITIALISED = 3
    """First fix: the filter was initialised from it."""
    RESET = 4
    """Fixes were rejected for ``reset_after_s``: the filter was re-initialised from this one."""
    INVALID = 5
    """Non-finite values or no IMU sample yet."""


@dataclass(frozen=True)
class EstimatorHealth:
    """Health report of the estimator at ``now_s``."""

    now_s: float
    initialised: bool
    vision_ok: bool
    """A vision fix (measurement time) accepted within ``vision_timeout_s``."""
    flow_ok: bool
    """A flow sample fused within ``flow_timeout_s``."""
    imu_ok: bool
    """A finite IMU sample within ``imu_timeout_s``."""
    diverged: bool
    """Initialised but untrustworthy: non-finite, std too large, vision rejected too long, or
    no vision fix accepted for ``max_dead_reckoning_s``."""
    pos_std_m: float
    vel_std_mps: float
    yaw_std_rad: float
    vision_accepted: int
    vision_rejected: int
    vision_stale: int
    yaw_accepted: int
    yaw_rejected: int
    flow_accepted: int
    flow_rejected: int
    flow_invalid: int
    imu_rejected: int
    resets: int
    vision_nis_mean: float
    """Mean position NIS of the accepted fixes (about 3 for a consistent filter)."""

    @property
    def position_ok(self) -> bool:
        """The estimate may be used for control."""
        return self.initialised and self.imu_ok and not self.diverged

    @property
    def bits(self) -> int:
        """FORMATION_ESTIMATOR_HEALTH bitmask; DIVERGED also while not initialised."""
        bits = HEALTH_VISION_OK if self.vision_ok else 0
        bits |= HEALTH_FLOW_OK if self.flow_ok else 0
        bits |= HEALTH_IMU_OK if self.imu_ok else 0
        bits |= HEALTH_DIVERGED if (self.diverged or not self.initialised) else 0
        return bits


class OnboardEstimator:
    """The FC's position/velocity/heading estimator (one per FC; see the module docstring).

    Call order per IMU tick: ``predict_imu`` then any ``update_flow`` of that tick, then any
    ``update_vision`` that arrived. ``estimate()`` is the state at the last IMU time.
    """

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config if config is not None else EstimatorConfig()
        cfg = self.config
        self._cfg = cfg.kernel_vector()
        rows = max(4, int(math.ceil(cfg.history_s * cfg.imu_rate_hz)) + 2)
        self._ring = np.zeros((rows, R_SIZE))
        self._f = np.zeros(F_SIZE)
        self._meta = np.zeros(M_SIZE, dtype=np.int64)
        self._meas = np.zeros(15)
        self._out = np.zeros(5)
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget everything (as after a reboot); the next vision fix initialises."""
        self._f[:] = 0.0
        self._ring[:] = 0.0
        self._meta[:] = 0
        self._t_vision = -math.inf
        self._t_vision_last_meas = -math.inf
        self._t_flow = -math.inf
        self._reject_since = math.nan
        self._reject_streak = 0
        self._last_rejected: tuple[float, float, float, float] | None = None
        self._flows: deque[tuple[float, float, float]] = deque(maxlen=64)
        self._nis_sum = 0.0
        self.vision_accepted = 0
        self.vision_rejected = 0
        self.vision_stale = 0
        self.yaw_accepted = 0
        self.yaw_rejected = 0
        self.flow_accepted = 0
        self.flow_rejected = 0
        self.flow_invalid = 0
        self.imu_rejected = 0
        self.resets = 0

    @property
    def initialised(self) -> bool:
        return bool(self._meta.item(M_INIT))  # (.item: cheaper than a numpy scalar)

    @property
    def time_s(self) -> float:
        """Time of the last IMU sample (the time of ``estimate()``)."""
        return self._t_imu

    def estimate(self) -> tuple[float, float, float, float, float, float, float, float]:
        """(x_m, y_m, z_m, vx_mps, vy_mps, vz_mps, yaw_rad, yaw_rate_rps), world frame."""
        return _estimate_values(self._f.tolist())  # (cheaper than numpy's fancy indexing)

    def std(self) -> tuple[float, float, float, float, float, float, float]:
        """1-sigma of (x, y, z, vx, vy, vz, yaw) from the covariance."""
        return tuple([math.sqrt(max(v, 0.0)) for v in self._f[_STD_SLOTS].tolist()])  # type: ignore[return-value]

    def accel_bias_world_mps2(self) -> tuple[float, float, float]:
        """Accelerometer bias estimate, world frame."""
        f = self._f
        return float(f[F_AX + A_B]), float(f[F_AY + A_B]), float(f[F_AZ + A_B])

    def gyro_bias_rps(self) -> float:
        return float(self._f[F_BG])

    # ---------------------------------------------------------------- measurements
    def predict_imu(
        self, t_s: float, ax_mps2: float, ay_mps2: float, az_mps2: float, gz_rps: float
    ) -> bool:
        """Propagate to ``t_s`` with the body specific force and z rate of (t_prev, t_s].

        Returns False (and counts ``imu_rejected``) for non-finite or non-increasing input.
        """
        if not (
            math.isfinite(ax_mps2)
            and math.isfinite(ay_mps2)
            and math.isfinite(az_mps2)
            and math.isfinite(gz_rps)
            and t_s > self._t_imu
        ):
            self.imu_rejected += 1
            return False
        imu_step_kernel(
            self._f, self._cfg, self._ring, self._meta, t_s, ax_mps2, ay_mps2, az_mps2, gz_rps
        )
        return True

    @property
    def _t_imu(self) -> float:
        """Time of the last IMU sample (-inf before the first): the time of the ring head."""
        return self._f.item(F_T) if self._meta.item(M_COUNT) > 0 else -math.inf

    def flow_admissible(self, quality: int, valid: bool, vx: float, vy: float) -> bool:
        """The sample may go to ``flow_step_kernel``; counts it as invalid otherwise."""
        if valid and quality >= self.config.flow_min_quality and math.isfinite(vx + vy):
            return True
        self.flow_invalid += 1
        return False

    def record_flow(self, t_s: float, vx: float, vy: float, code: int) -> bool:
        """Bookkeeping after ``flow_step_kernel`` returned ``code``; True if it was fused."""
        self._flows.append((t_s, vx, vy))
        if code == K_STALE:
            return False
        if code == K_SKIPPED:
            self.flow_invalid += 1
            return False
        if code == K_REJECTED:
            self.flow_rejected += 1
            return False
        self.flow_accepted += 1
        self._t_flow = t_s
        return True

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(f, cfg, ring, meta): the compiled kernels' arrays, for a batched caller.

        ``adopt_arrays`` lets a fleet keep every filter in one stacked array.
        """
        return self._f, self._cfg, self._ring, self._meta

    def adopt_arrays(self, f: np.ndarray, ring: np.ndarray, meta: np.ndarray) -> None:
        """Keep the filter state in caller-owned arrays (views into a fleet's stacks)."""
        f[:] = self._f
        ring[:] = self._ring
        meta[:] = self._meta
        self._f, self._ring, self._meta = f, ring, meta

    def update_flow(
        self,
        t_s: float,
        vx_body_mps: float,
        vy_body_mps: float,
        quality: int = 255,
        valid: bool = True,
    ) -> bool:
        """Fuse an optical-flow ground velocity (body FLU) measured at ``t_s`` (~ now).

        Not fused: invalid flag, quality below ``flow_min_quality``, estimated height below
        ``flow_min_height_m`` (counted ``flow_invalid``), or gated (``flow_rejected``).
        """
        if not self.flow_admissible(quality, valid, vx_body_mps, vy_body_mps):
            return False
        code = flow_step_kernel(
            self._f, self._cfg, self._ring, self._meta, vx_body_mps, vy_body_mps
        )
        return self.record_flow(t_s, vx_body_mps, vy_body_mps, code)

    def _flow_var(self, height_m: float) -> float:
        cfg = self.config
        std = cfg.flow_noise_mps_per_m * max(height_m, 0.0) + cfg.flow_noise_floor_mps
        return std * std

    def update_vision(
        self,
        t_meas_s: float,
        x_m: float,
        y_m: float,
        z_m: float,
        yaw_rad: float,
        *,
        pos_std_m: float | None = None,
        yaw_std_rad: float | None = None,
        use_yaw: bool = True,
    ) -> VisionOutcome:
        """Fuse a vision pose captured at ``t_meas_s`` (estimator clock; may be < now).

        The first fix initialises the filter (at ``t_meas_s``, then re-propagated to now).
        """
        cfg = self.config
        finite = math.isfinite
        if self._meta.item(M_COUNT) == 0 or not (
            finite(t_meas_s) and finite(x_m) and finite(y_m) and finite(z_m) and finite(yaw_rad)
        ):
            return VisionOutcome.INVALID
        var_p = (cfg.vision_pos_std_m if pos_std_m is None else pos_std_m) ** 2
        var_w = (cfg.vision_yaw_std_rad if yaw_std_rad is None else yaw_std_rad) ** 2
        t_eff = t_meas_s if cfg.compensate_delay else self._t_imu
        if not self.initialised:
            return self._initialise(t_meas_s, t_eff, (x_m, y_m, z_m, yaw_rad), var_p, var_w, False)
        if t_meas_s <= self._t_vision_last_meas:
            self.vision_stale += 1
            return VisionOutcome.STALE
        m = self._meas
        m[0] = x_m
        m[1] = y_m
        m[2] = z_m
        m[3] = yaw_rad
        m[4] = var_p
        m[5] = var_w
        m[6] = 1.0 if use_yaw else 0.0
        m[7] = cfg.vision_gate_chi2
        m[8] = cfg.yaw_gate_chi2
        out = self._out
        vision_step_kernel(self._f, self._cfg, self._ring, self._meta, t_eff, m, 0, out)
        pos_code = int(out.item(0))
        yaw_code = int(out.item(1))
        if pos_code == K_STALE:
            self.vision_stale += 1
            return VisionOutcome.STALE
        self._t_vision_last_meas = t_meas_s
        if yaw_code == K_ACCEPTED:
            self.yaw_accepted += 1
        elif yaw_code == K_REJECTED:
            self.yaw_rejected += 1
        if pos_code == K_ACCEPTED:
            self.vision_accepted += 1
            self._nis_sum += out.item(2)
            self._t_vision = t_meas_s
            self._reject_streak = 0
            self._reject_since = math.nan
            return VisionOutcome.ACCEPTED
        self.vision_rejected += 1
        if self._reject_streak == 0:
            self._reject_since = t_meas_s
        self._reject_streak += 1
        previous = self._last_rejected
        self._last_rejected = (t_meas_s, x_m, y_m, z_m)
        if self._reject_streak >= 3 and t_meas_s - self._reject_since >= cfg.reset_after_s:
            return self._initialise(
                t_meas_s, t_eff, (x_m, y_m, z_m, yaw_rad), var_p, var_w, True, previous
            )
        return VisionOutcome.REJECTED

    def _initialise(
        self,
        t_meas_s: float,
        t_eff_s: float,
        pose: tuple[float, float, float, float],
        var_p: float,
        var_w: float,
        is_reset: bool,
        previous: tuple[float, float, float, float] | None = None,
    ) -> VisionOutcome:
        """(Re-)initialise at the fix; velocity from flow, the previous fix of a rejected
        streak (reset), or zero with ``init_vel_std_mps``."""
        cfg = self.config
        x_m, y_m, z_m, yaw_rad = pose
        vx = vy = vz = 0.0
        var_vh = var_vz = cfg.init_vel_std_mps**2
        flow = next((fl for fl in reversed(self._flows) if fl[0] <= t_eff_s), None)
        if previous is not None and 0.0 < t_meas_s - previous[0] <= cfg.vision_timeout_s:
            span = t_meas_s - previous[0]
            vx = (x_m - previous[1]) / span
            vy = (y_m - previous[2]) / span
            vz = (z_m - previous[3]) / span
            var_vh = var_vz = 2.0 * var_p / span**2 + 0.1**2
        elif flow is not None and t_eff_s - flow[0] <= cfg.flow_timeout_s:
            c, s = math.cos(yaw_rad), math.sin(yaw_rad)
            vx = c * flow[1] - s * flow[2]
            vy = s * flow[1] + c * flow[2]
            var_vh = self._flow_var(z_m - cfg.ground_z_m) + 0.1**2
        m = self._meas
        m[:] = (
            x_m,
            y_m,
            z_m,
            yaw_rad,
            vx,
            vy,
            vz,
            var_p,
            var_w,
            var_vh,
            var_vh,
            var_vz,
            cfg.init_accel_bias_std_mps2**2,
            cfg.init_gyro_bias_std_rps**2,
            0.0,
        )
        out = self._out
        self._meta[M_INIT] = 1
        vision_step_kernel(self._f, self._cfg, self._ring, self._meta, t_eff_s, m, 1, out)
        if int(out[0]) == K_STALE:
            self._meta[M_INIT] = 1 if is_reset else 0
            self.vision_stale += 1
            return VisionOutcome.STALE
        self._t_vision = t_meas_s
        self._t_vision_last_meas = t_meas_s
        self._reject_streak = 0
        self._reject_since = math.nan
        self._last_rejected = None
        if is_reset:
            self.resets += 1
            return VisionOutcome.RESET
        return VisionOutcome.INITIALISED

    # ---------------------------------------------------------------- health
    def health(self, now_s: float | None = None) -> EstimatorHealth:
        """Health at ``now_s`` (default: the last IMU time)."""
        cfg = self.config
        now = self._t_imu if now_s is None else now_s
        init = self.initialised
        sx, sy, _, svx, svy, _, syaw = self.std()
        pos_std = max(sx, sy)
        vel_std = max(svx, svy)
        diverged = init and self._diverged(now)
        return EstimatorHealth(
            now_s=now,
            initialised=init,
            vision_ok=init and now - self._t_vision <= cfg.vision_timeout_s,
            flow_ok=init and now - self._t_flow <= cfg.flow_timeout_s,
            imu_ok=now - self._t_imu <= cfg.imu_timeout_s,
            diverged=diverged,
            pos_std_m=pos_std,
            vel_std_mps=vel_std,
            yaw_std_rad=syaw,
            vision_accepted=self.vision_accepted,
            vision_rejected=self.vision_rejected,
            vision_stale=self.vision_stale,
            yaw_accepted=self.yaw_accepted,
            yaw_rejected=self.yaw_rejected,
            flow_accepted=self.flow_accepted,
            flow_rejected=self.flow_rejected,
            flow_invalid=self.flow_invalid,
            imu_rejected=self.imu_rejected,
            resets=self.resets,
            vision_nis_mean=(
                self._nis_sum / self.vision_accepted if self.vision_accepted else math.nan
            ),
        )

    def health_bits(self, now_s: float | None = None) -> int:
        """``health(now_s).bits`` without the report: for the telemetry path."""
        cfg = self.config
        now = self._t_imu if now_s is None else now_s
        bits = HEALTH_IMU_OK if now - self._t_imu <= cfg.imu_timeout_s else 0
        if not self.initialised:
            return bits | HEALTH_DIVERGED
        if now - self._t_vision <= cfg.vision_timeout_s:
            bits |= HEALTH_VISION_OK
        if now - self._t_flow <= cfg.flow_timeout_s:
            bits |= HEALTH_FLOW_OK
        if self._diverged(now):
            bits |= HEALTH_DIVERGED
        return bits

    def set_max_dead_reckoning(self, seconds: float) -> None:
        """Change ``config.max_dead_reckoning_s`` (the FC's FS_VIS_TIMEOUT); must be > 0."""
        if not (math.isfinite(seconds) and seconds > 0.0):
            raise ValueError(f"max_dead_reckoning_s must be finite and > 0, got {seconds}")
        self.config = replace(self.config, max_dead_reckoning_s=float(seconds))

    def fault(self, now_s: float | None = None) -> str:
        """Why the estimate must not be flown on at ``now_s`` ("" if it may: ``position_ok``):
        a short, stable reason (it becomes the FC's failsafe reason and STATUSTEXT)."""
        now = self._t_imu if now_s is None else now_s
        if not self.initialised:
            return "estimator not initialised"
        if now - self._t_imu > self.config.imu_timeout_s:
            return "IMU silent"
        return self._divergence(now)

    def _diverged(self, now_s: float) -> bool:
        return bool(self._divergence(now_s))

    def _divergence(self, now_s: float) -> str:
        """Why the initialised estimate is untrustworthy ("" if it is not): non-finite,
        outside the envelope, std too large, every fix rejected too long, or dead-reckoning
        too long."""
        cfg = self.config
        f = self._f.tolist()  # (Python floats: several times cheaper than numpy calls here)
        # Non-finite: numpy's sum of the state is (a NaN or inf anywhere propagates). Values
        # whose magnitudes sum to a finite float this small sum to one in any order, numpy's
        # too; otherwise (NaN, inf or huge values) ask numpy's sum itself.
        if not sum(map(abs, f)) <= _NO_OVERFLOW and not math.isfinite(float(self._f.sum())):
            return "estimate not finite"
        if max(map(abs, _positions(f))) > cfg.max_position_m:
            return "estimate outside the envelope"
        var_x, var_y, var_vx, var_vy = _horizontal_variances(f)
        if max(var_x, var_y) > cfg.max_pos_std_m**2:
            return "position std too large"
        if max(var_vx, var_vy) > cfg.max_vel_std_mps**2:
            return "velocity std too large"
        if self._reject_streak > 0 and now_s - self._reject_since >= cfg.reject_diverged_s:
            return "vision fixes rejected"
        if now_s - self._t_vision > cfg.max_dead_reckoning_s:
            return "no vision fix (dead reckoning)"
        return ""
