"""Incomplete elliptic integral of the second kind, compiled for the control loop.

scipy's ``ellipeinc`` cannot be called from numba code, so the arc coordinate uses
Carlson's symmetric forms (duplication theorem, 5th-order series termination):

    E(phi | m) = sin(phi) R_F(c^2, 1 - m s^2, 1) - m/3 sin(phi)^3 R_D(c^2, 1 - m s^2, 1)

for |phi| <= pi/2, extended by E(phi + k pi | m) = E(phi | m) + 2 k E(m). Any m < 1 works,
including the negative parameters of ellipses whose ``a > b``. Relative accuracy ~1e-15.
"""

from __future__ import annotations

import math

from numba import njit

_RF_TOL = 3.0e-3  # truncation error ~ tol^6 / 4 -> ~2e-16 relative
_RD_TOL = 3.0e-3


@njit(cache=True, fastmath=False)
def carlson_rf_rd(x: float, y: float, z: float) -> tuple[float, float]:
    """Carlson's R_F(x, y, z) and R_D(x, y, z) (non-negative x, y, at most one zero;
    z > 0) from one duplication sequence.

    Both run the same duplication step on the same (x, y, z); only their stopping tests
    and final series differ. So one loop carries the shared sequence and
    ends each function at the iteration where its own test stops it: each result is what a
    separate loop for that function gives, to the last bit, for about half the square roots.
    """
    total = 0.0
    fac = 1.0
    rf = 0.0
    rd = 0.0
    rf_done = False
    rd_done = False
    for it in range(64):
        sx = math.sqrt(x)
        sy = math.sqrt(y)
        sz = math.sqrt(z)
        lam = sx * (sy + sz) + sy * sz
        if not rd_done:
            total += fac / (sz * (z + lam))
            fac *= 0.25
        x = 0.25 * (x + lam)
        y = 0.25 * (y + lam)
        z = 0.25 * (z + lam)
        last = it == 63
        if not rf_done:
            mean = (x + y + z) / 3.0
            dx = 1.0 - x / mean
            dy = 1.0 - y / mean
            dz = 1.0 - z / mean
            if max(abs(dx), abs(dy), abs(dz)) < _RF_TOL or last:
                e2 = dx * dy - dz * dz
                e3 = dx * dy * dz
                rf = (1.0 + (e2 / 24.0 - 0.1 - 3.0 * e3 / 44.0) * e2 + e3 / 14.0) / math.sqrt(mean)
                rf_done = True
        if not rd_done:
            mean = 0.2 * (x + y + 3.0 * z)
            dx = (mean - x) / mean
            dy = (mean - y) / mean
            dz = (mean - z) / mean
            if max(abs(dx), abs(dy), abs(dz)) < _RD_TOL or last:
                ea = dx * dy
                eb = dz * dz
                ec = ea - eb
                ed = ea - 6.0 * eb
                ee = ed + ec + ec
                series = (
                    1.0
                    + ed * (-3.0 / 14.0 + 9.0 / 88.0 * ed - 4.5 / 26.0 * dz * ee)
                    + dz * (ee / 6.0 + dz * (-9.0 / 22.0 * ec + dz * 3.0 / 26.0 * ea))
                )
                rd = 3.0 * total + fac * series / (mean * math.sqrt(mean))
                rd_done = True
        if rf_done and rd_done:
            break
    return rf, rd


@njit(cache=True)
def ellipe_complete(m: float) -> float:
    """Complete integral E(m) = E(pi/2 | m), m < 1."""
    rf, rd = carlson_rf_rd(0.0, 1.0 - m, 1.0)
    return rf - m / 3.0 * rd


@njit(cache=True)
def ellipeinc(phi: float, m: float) -> float:
    """Incomplete integral E(phi | m) = int_0^phi sqrt(1 - m sin^2 t) dt, any real phi, m < 1."""
    outside = math.floor(phi / math.pi + 0.5) != 0.0  # beyond [-pi/2, pi/2): E(m) is needed
    return ellipeinc_given_complete(phi, m, ellipe_complete(m) if outside else 0.0)


@njit(cache=True)
def ellipeinc_given_complete(phi: float, m: float, complete: float) -> float:
    """``ellipeinc`` with E(m) = ``complete`` known (``ellipe_complete(m)``, computed once
    per path instead of on every call that leaves [-pi/2, pi/2])."""
    k = math.floor(phi / math.pi + 0.5)
    r = phi - k * math.pi
    s = math.sin(r)
    c = math.cos(r)
    y = 1.0 - m * s * s
    rf, rd = carlson_rf_rd(c * c, y, 1.0)
    base = s * rf - m / 3.0 * s * s * s * rd
    if k != 0.0:
        base += 2.0 * k * complete
    return base
