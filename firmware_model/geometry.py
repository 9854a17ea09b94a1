"""Ellipse geometry of the formation path (docs/control.md: path function, heading, arc).

The path is packed into a small float array (``make_path``) so that compiled control code
can take it as one argument; ``PATH_*`` name its slots. All functions here are scalar,
compiled with numba and pure; the batch loops that call them live with their callers.

gamma = R0 (rho - 1) increases outwards and is ~metres near the curve; the lane
``gamma = s_d`` is the homothetic ellipse scaled by ``1 + s_d / R0``.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
from numba import njit, types
from numba.extending import overload

from firmware_model.elliptic import ellipe_complete, ellipeinc_given_complete
from firmware_model.layout import Layout

_PATH = Layout(
    "CX",
    "CY",
    "A",
    "B",
    "PHI",
    "COS",
    "SIN",
    "R0",
    "M",  # elliptic parameter m_e = 1 - (a/b)^2
    "PERIMETER",
    "LAM",  # direction of travel: -1 clockwise, +1 counter-clockwise
    "E_COMPLETE",  # complete elliptic integral E(m_e), for the arc coordinate
)
PATH_CX = _PATH["CX"]
PATH_CY = _PATH["CY"]
PATH_A = _PATH["A"]
PATH_B = _PATH["B"]
PATH_PHI = _PATH["PHI"]
PATH_COS = _PATH["COS"]
PATH_SIN = _PATH["SIN"]
PATH_R0 = _PATH["R0"]
PATH_M = _PATH["M"]
PATH_PERIMETER = _PATH["PERIMETER"]
PATH_LAM = _PATH["LAM"]
PATH_E_COMPLETE = _PATH["E_COMPLETE"]
PATH_SIZE = _PATH.size

_RHO_MIN = 1e-9

MIN_SEMI_AXIS_M = 0.1
"""Smallest semi-axis of a path: below it, (a/b)^2 in the elliptic parameter overflows for
long ellipses, and no vehicle can fly a 10 cm ellipse anyway."""
MAX_SEMI_AXIS_M = 10_000.0
MAX_CENTRE_M = 10_000.0
"""Largest |x|, |y| of a path's centre (the path model works in metres of one hall/field)."""


def make_path(
    center_x_m: float,
    center_y_m: float,
    semi_major_m: float,
    semi_minor_m: float,
    rotation_rad: float,
    direction: int = -1,
) -> np.ndarray:
    """Pack an ellipse (centre, semi-axes along body p/q, rotation CCW from +x, direction).

    Raises ValueError outside the path model's limits: semi-axes in
    [MIN_SEMI_AXIS_M, MAX_SEMI_AXIS_M], |centre| <= MAX_CENTRE_M, everything finite.
    """
    values = [center_x_m, center_y_m, semi_major_m, semi_minor_m, rotation_rad]
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"ellipse parameters must be finite, got {values}")
    for axis in (semi_major_m, semi_minor_m):
        if not MIN_SEMI_AXIS_M <= axis <= MAX_SEMI_AXIS_M:
            raise ValueError(
                f"semi-axes must be in [{MIN_SEMI_AXIS_M:g}, {MAX_SEMI_AXIS_M:g}] m, "
                f"got {semi_major_m}, {semi_minor_m}"
            )
    if max(abs(center_x_m), abs(center_y_m)) > MAX_CENTRE_M:
        raise ValueError(
            f"centre must be within {MAX_CENTRE_M:g} m, got {center_x_m}, {center_y_m}"
        )
    if direction not in (-1, 1):
        raise ValueError(f"direction must be -1 (CW) or +1 (CCW), got {direction}")
    path = np.empty(PATH_SIZE)
    path[PATH_CX] = center_x_m
    path[PATH_CY] = center_y_m
    path[PATH_A] = semi_major_m
    path[PATH_B] = semi_minor_m
    path[PATH_PHI] = rotation_rad
    path[PATH_COS] = math.cos(rotation_rad)
    path[PATH_SIN] = math.sin(rotation_rad)
    path[PATH_R0] = math.sqrt(semi_major_m * semi_minor_m)
    m_e = 1.0 - (semi_major_m / semi_minor_m) ** 2
    path[PATH_M] = m_e
    e_complete = ellipe_complete(m_e)
    path[PATH_PERIMETER] = 4.0 * semi_minor_m * e_complete
    path[PATH_LAM] = float(direction)
    path[PATH_E_COMPLETE] = e_complete
    return path


_Real = TypeVar("_Real", float, np.ndarray)


@njit(cache=True)
def wrap_angle(angle_rad: float) -> float:
    """Wrap to (-pi, pi]."""
    return math.atan2(math.sin(angle_rad), math.cos(angle_rad))


def floor_mod(x: _Real, period: float) -> _Real:
    """``x % period`` (Python's floor modulo) for ``period > 0``, scalars or arrays.

    Compiled for a scalar, the common case |x| < period skips the library call: there the
    remainder is x or x + period, the bits fmod and its sign correction give.
    """
    return x % period


@overload(floor_mod)
def _floor_mod_compiled(x, period):
    """The compiled ``floor_mod`` for numba's argument types (numba compares the
    implementation's signature with this one, so neither is annotated)."""
    if not isinstance(x, types.Float):
        return lambda x, period: x % period

    def scalar(x, period):
        if 0.0 < x < period:
            return x
        if -period < x < 0.0:
            return x + period
        return x % period

    return scalar


@njit(cache=True)
def wrap_arc(d_m: float, perimeter_m: float) -> float:
    """Wrap an arc difference to [-P/2, P/2)."""
    return floor_mod(d_m + 0.5 * perimeter_m, perimeter_m) - 0.5 * perimeter_m


@njit(cache=True)
def gap_error(gap_m: float, desired_m: float, perimeter_m: float) -> float:
    """wrapP(gap) - desired, itself wrapped once it leaves [-P/2, P/2): on a closed path a
    desired gap beyond half the perimeter (a ring formation) is the same place as its
    wrapped value, and unwrapped it could never be reached."""
    error = wrap_arc(gap_m, perimeter_m) - desired_m
    return error if abs(error) <= 0.5 * perimeter_m else wrap_arc(error, perimeter_m)


@njit(cache=True)
def body_coords(path: np.ndarray, x: float, y: float) -> tuple[float, float, float]:
    """Body-frame coordinates (p, q) and normalised radius rho (>= 1e-9)."""
    c = path[PATH_COS]
    s = path[PATH_SIN]
    dx = x - path[PATH_CX]
    dy = y - path[PATH_CY]
    p = c * dx + s * dy
    q = -s * dx + c * dy
    a = path[PATH_A]
    b = path[PATH_B]
    rho = math.sqrt(p * p / (a * a) + q * q / (b * b))
    if rho < _RHO_MIN:  # the centre itself: any direction will do, take +p
        return a * _RHO_MIN, 0.0, _RHO_MIN
    return p, q, rho


@njit(cache=True)
def _gradient(
    path: np.ndarray, p: float, q: float, rho: float
) -> tuple[float, float, float, float]:
    a = path[PATH_A]
    b = path[PATH_B]
    r0 = path[PATH_R0]
    g_p = r0 * p / (a * a * rho)
    g_q = r0 * q / (b * b * rho)
    c = path[PATH_COS]
    s = path[PATH_SIN]
    gx = c * g_p - s * g_q
    gy = s * g_p + c * g_q
    return r0 * (rho - 1.0), gx, gy, math.hypot(gx, gy)


@njit(cache=True)
def _hessian(path: np.ndarray, p: float, q: float, rho: float) -> tuple[float, float, float]:
    a2 = path[PATH_A] ** 2
    b2 = path[PATH_B] ** 2
    r0 = path[PATH_R0]
    rho3 = rho**3
    h_pp = r0 * (1.0 / (a2 * rho) - p * p / (a2 * a2 * rho3))
    h_qq = r0 * (1.0 / (b2 * rho) - q * q / (b2 * b2 * rho3))
    h_pq = -r0 * p * q / (a2 * b2 * rho3)
    c = path[PATH_COS]
    s = path[PATH_SIN]
    gxx = c * c * h_pp - 2.0 * c * s * h_pq + s * s * h_qq
    gyy = s * s * h_pp + 2.0 * c * s * h_pq + c * c * h_qq
    gxy = c * s * (h_pp - h_qq) + (c * c - s * s) * h_pq
    return gxx, gyy, gxy


@njit(cache=True)
def path_function(path: np.ndarray, x: float, y: float) -> tuple[float, float, float, float]:
    """gamma and its world gradient: (gamma, gx, gy, |grad|)."""
    p, q, rho = body_coords(path, x, y)
    return _gradient(path, p, q, rho)


@njit(cache=True)
def path_hessian(path: np.ndarray, x: float, y: float) -> tuple[float, float, float]:
    """World Hessian of gamma: (gxx, gyy, gxy)."""
    p, q, rho = body_coords(path, x, y)
    return _hessian(path, p, q, rho)


@njit(cache=True)
def path_local(
    path: np.ndarray, x: float, y: float
) -> tuple[float, float, float, float, float, float, float]:
    """``path_function`` and ``path_hessian`` at one point, from one projection:
    (gamma, gx, gy, |grad|, gxx, gyy, gxy)."""
    p, q, rho = body_coords(path, x, y)
    gamma, gx, gy, gnorm = _gradient(path, p, q, rho)
    gxx, gyy, gxy = _hessian(path, p, q, rho)
    return gamma, gx, gy, gnorm, gxx, gyy, gxy


@njit(cache=True)
def course_turn(
    gx: float, gy: float, gnorm: float, gxx: float, gyy: float, gxy: float, vx: float, vy: float
) -> float:
    """d(theta_d)/dt along (vx, vy) from the gradient and the Hessian (docs/control.md)."""
    return ((gx * gxy - gy * gxx) * vx + (gx * gyy - gy * gxy) * vy) / (gnorm * gnorm)


@njit(cache=True)
def curvature(gx: float, gy: float, gnorm: float, gxx: float, gyy: float, gxy: float) -> float:
    """Curvature [1/m] of the level set through the point: div(grad / |grad|)."""
    return (gxx * gy * gy - 2.0 * gxy * gx * gy + gyy * gx * gx) / gnorm**3


@njit(cache=True)
def desired_heading(path: np.ndarray, gx: float, gy: float) -> float:
    """theta_d = atan2(lam gx, -lam gy): the tangent of the level set in the travel direction."""
    lam = path[PATH_LAM]
    return math.atan2(lam * gx, -lam * gy)


@njit(cache=True)
def desired_heading_rate(path: np.ndarray, x: float, y: float, vx: float, vy: float) -> float:
    """d(theta_d)/dt along a ground velocity (vx, vy); independent of the direction sign."""
    _, gx, gy, gnorm, gxx, gyy, gxy = path_local(path, x, y)
    return course_turn(gx, gy, gnorm, gxx, gyy, gxy, vx, vy)


@njit(cache=True)
def level_set_curvature(path: np.ndarray, x: float, y: float) -> float:
    """Curvature [1/m] of the level set of gamma through (x, y): div(grad / |grad|)."""
    _, gx, gy, gnorm, gxx, gyy, gxy = path_local(path, x, y)
    return curvature(gx, gy, gnorm, gxx, gyy, gxy)


@njit(cache=True)
def arc_coordinate(path: np.ndarray, x: float, y: float) -> tuple[float, float, float]:
    """Projected arc coordinate ell in [0, P) and its world gradient (ell_x, ell_y).

    The point is projected radially onto gamma = 0 (eccentric anomaly E); ell is the arc
    length from E = 0 in the direction of travel (incomplete elliptic integral).
    """
    p, q, rho = body_coords(path, x, y)
    a = path[PATH_A]
    b = path[PATH_B]
    lam = path[PATH_LAM]
    perimeter = path[PATH_PERIMETER]
    ecc = math.atan2(q / b, p / a)
    length = b * ellipeinc_given_complete(ecc, path[PATH_M], path[PATH_E_COMPLETE])
    arc = floor_mod(lam * length, perimeter)
    sin_e = math.sin(ecc)
    cos_e = math.cos(ecc)
    jac = math.sqrt(a * a * sin_e * sin_e + b * b * cos_e * cos_e)
    k = lam * jac / (a * b * rho * rho)
    c = path[PATH_COS]
    s = path[PATH_SIN]
    return arc, k * (-c * q - s * p), k * (-s * q + c * p)


@njit(cache=True)
def point_at_anomaly(path: np.ndarray, ecc: float, scale: float) -> tuple[float, float]:
    """World point at eccentric anomaly E on the ellipse scaled by ``scale`` (1 = path)."""
    p = scale * path[PATH_A] * math.cos(ecc)
    q = scale * path[PATH_B] * math.sin(ecc)
    c = path[PATH_COS]
    s = path[PATH_SIN]
    return path[PATH_CX] + c * p - s * q, path[PATH_CY] + s * p + c * q


@njit(cache=True)
def anomaly_speed(path: np.ndarray, ecc: float) -> float:
    """J(E) = |d point / dE| on gamma = 0."""
    a = path[PATH_A]
    b = path[PATH_B]
    return math.sqrt(a * a * math.sin(ecc) ** 2 + b * b * math.cos(ecc) ** 2)


def leader_track(
    path: np.ndarray, ecc0: float, speed_mps: float, times_s: np.ndarray
) -> np.ndarray:
    """Positions of the virtual leader (exactly on gamma = 0 at constant speed), by RK4 on E.

    E' = lam u0 / J(E). Returns an array of shape (len(times_s), 2). Used for plots.
    """
    lam = path[PATH_LAM]
    out = np.empty((len(times_s), 2))
    ecc = ecc0
    t_prev = float(times_s[0]) if len(times_s) else 0.0
    for k, t in enumerate(times_s):
        h = float(t) - t_prev
        if h > 0:

            def rate(e: float) -> float:
                return lam * speed_mps / anomaly_speed(path, e)

            k1 = rate(ecc)
            k2 = rate(ecc + 0.5 * h * k1)
            k3 = rate(ecc + 0.5 * h * k2)
            k4 = rate(ecc + h * k3)
            ecc += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
        t_prev = float(t)
        out[k] = point_at_anomaly(path, ecc, 1.0)
    return out


def anomaly_of(path: np.ndarray, x: float, y: float) -> float:
    """Eccentric anomaly of the radial projection of (x, y)."""
    p, q, _ = body_coords(path, x, y)
    return math.atan2(q / path[PATH_B], p / path[PATH_A])
