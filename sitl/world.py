"""The simulated world: unicycle vehicles, the paper's wind and a seeded lab gust model.

Everything is compiled and pure: state lives in caller-owned arrays, time and the random
draws (standard normals from the caller's ``numpy.random.Generator``) are passed in.

Vehicle state slots (``V_*``): position, heading, the actual (lagged) airspeed and turn
rate, and the gust state. The airspeed command is held constant over a step (ZOH) and the
position advanced by the exact unicycle chord; the wind is integrated by Simpson's rule.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

V_X = 0
V_Y = 1
V_THETA = 2
V_U = 3  # actual airspeed [m/s]
V_OMEGA = 4  # actual turn rate [rad/s]
V_GUST_X = 5  # gust velocity [m/s]
V_GUST_Y = 6
V_SIZE = 7

WIND_NONE = 0
WIND_PAPER = 1

# wind configuration vector
W_MODEL = 0
W_SCALE = 1  # multiplies the paper wind speed
W_GUST_STD = 2  # stationary std of each gust axis [m/s]
W_GUST_TAU = 3  # gust correlation time [s]
W_SIZE = 4

# vehicle limits and actuator lag
L_UMIN = 0
L_UMAX = 1
L_WMAX = 2
L_TAU_U = 3  # airspeed lag time constant [s], 0 = none
L_TAU_W = 4  # turn-rate lag time constant [s], 0 = none
L_SIZE = 5


@njit(cache=True)
def paper_wind(index: int, t_s: float) -> tuple[float, float]:
    """Wind vector of follower ``index`` (0-based, cycled mod 4) at time t (docs/control.md,
    the paper scenario)."""
    k = index % 4
    if k == 0:
        v = math.atan(t_s / 100.0) / 2.0
        psi = math.pi / 7.0 * math.sin(math.pi * t_s / 300.0)
    elif k == 1:
        v = math.cos(math.pi * t_s / 100.0)
        psi = math.pi / 4.0 * math.cos(math.pi * t_s / 50.0)
    elif k == 2:
        v = 2.0 * math.atan(t_s / 25.0) - 0.001 * t_s
        psi = math.pi / 4.0 * math.sin(math.pi * t_s / 50.0)
    else:
        v = math.sin(math.pi * t_s / 150.0)
        psi = math.pi / 5.0 * math.cos(math.pi * t_s / 50.0)
    return v * math.cos(psi), v * math.sin(psi)


@njit(cache=True)
def mean_wind(wind: np.ndarray, index: int, t_s: float) -> tuple[float, float]:
    """The deterministic part of the wind (no gust)."""
    if int(wind[W_MODEL]) == WIND_PAPER:
        wx, wy = paper_wind(index, t_s)
        return wind[W_SCALE] * wx, wind[W_SCALE] * wy
    return 0.0, 0.0


@njit(cache=True)
def ground_velocity(vehicle: np.ndarray, wind_x: float, wind_y: float) -> tuple[float, float]:
    """True ground velocity: airspeed vector plus the mean wind given plus the gust."""
    wx, wy = wind_x, wind_y
    u = vehicle[V_U]
    th = vehicle[V_THETA]
    return (
        u * math.cos(th) + wx + vehicle[V_GUST_X],
        u * math.sin(th) + wy + vehicle[V_GUST_Y],
    )


@njit(cache=True)
def step_vehicle(
    vehicle: np.ndarray,
    limits: np.ndarray,
    wind: np.ndarray,
    dt_s: float,
    u_cmd: float,
    omega_cmd: float,
    wind_start: tuple[float, float],
    wind_mid: tuple[float, float],
    wind_end: tuple[float, float],
    gust_noise_x: float,
    gust_noise_y: float,
) -> None:
    """Advance one vehicle by ``dt_s`` under held commands (ZOH).

    ``wind_*`` are the mean wind at the start, middle and end of the step (Simpson's rule);
    the gust is held over the step and then advanced (exact OU update).
    """
    u_cmd = min(max(u_cmd, limits[L_UMIN]), limits[L_UMAX])
    omega_cmd = min(max(omega_cmd, -limits[L_WMAX]), limits[L_WMAX])
    tau_u = limits[L_TAU_U]
    tau_w = limits[L_TAU_W]
    vehicle[V_U] += (u_cmd - vehicle[V_U]) * (1.0 - math.exp(-dt_s / tau_u) if tau_u > 0 else 1.0)
    vehicle[V_OMEGA] += (omega_cmd - vehicle[V_OMEGA]) * (
        1.0 - math.exp(-dt_s / tau_w) if tau_w > 0 else 1.0
    )
    u = vehicle[V_U]
    w = vehicle[V_OMEGA]
    th = vehicle[V_THETA]
    half = 0.5 * w * dt_s
    sinc = math.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0
    chord = u * dt_s * sinc
    wind_x = (wind_start[0] + 4.0 * wind_mid[0] + wind_end[0]) / 6.0
    wind_y = (wind_start[1] + 4.0 * wind_mid[1] + wind_end[1]) / 6.0
    vehicle[V_X] += chord * math.cos(th + half) + dt_s * (wind_x + vehicle[V_GUST_X])
    vehicle[V_Y] += chord * math.sin(th + half) + dt_s * (wind_y + vehicle[V_GUST_Y])
    vehicle[V_THETA] = math.atan2(math.sin(th + w * dt_s), math.cos(th + w * dt_s))
    std = wind[W_GUST_STD]
    if std > 0.0:
        decay = math.exp(-dt_s / wind[W_GUST_TAU])
        drive = std * math.sqrt(1.0 - decay * decay)
        vehicle[V_GUST_X] = decay * vehicle[V_GUST_X] + drive * gust_noise_x
        vehicle[V_GUST_Y] = decay * vehicle[V_GUST_Y] + drive * gust_noise_y


@njit(cache=True)
def step_vehicle_to(
    vehicle: np.ndarray,
    limits: np.ndarray,
    wind: np.ndarray,
    index: int,
    t_end_s: float,
    dt_s: float,
    u_cmd: float,
    omega_cmd: float,
    gust_noise_x: float,
    gust_noise_y: float,
) -> tuple[float, float]:
    """``step_vehicle`` over (t_end - dt, t_end] with the wind evaluated here; returns the
    mean wind at ``t_end_s`` (one compiled call per vehicle and tick for the SITL)."""
    wind_end = mean_wind(wind, index, t_end_s)
    step_vehicle(
        vehicle,
        limits,
        wind,
        dt_s,
        u_cmd,
        omega_cmd,
        mean_wind(wind, index, t_end_s - dt_s),
        mean_wind(wind, index, t_end_s - 0.5 * dt_s),
        wind_end,
        gust_noise_x,
        gust_noise_y,
    )
    return wind_end


def wind_vector(model: str, scale: float, gust_std_mps: float, gust_tau_s: float) -> np.ndarray:
    """The ``W_*`` vector of a wind specification (scenario ``[wind]``)."""
    wind = np.zeros(W_SIZE)
    wind[W_MODEL] = WIND_PAPER if model == "paper" else WIND_NONE
    wind[W_SCALE] = scale
    wind[W_GUST_STD] = gust_std_mps
    wind[W_GUST_TAU] = gust_tau_s
    return wind


def limit_vector(
    speed_min_mps: float,
    speed_max_mps: float,
    turn_rate_max_radps: float,
    speed_lag_s: float,
    turn_lag_s: float,
) -> np.ndarray:
    """The ``L_*`` vector: actuator limits and first-order lags."""
    limits = np.zeros(L_SIZE)
    limits[L_UMIN] = speed_min_mps
    limits[L_UMAX] = speed_max_mps
    limits[L_WMAX] = turn_rate_max_radps
    limits[L_TAU_U] = speed_lag_s
    limits[L_TAU_W] = turn_lag_s
    return limits
