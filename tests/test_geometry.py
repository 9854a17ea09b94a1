"""Ellipse geometry: elliptic integrals, derivatives against finite differences, arc length."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
import scipy.integrate
import scipy.special
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from firmware_model.elliptic import (
    carlson_rf_rd,
    ellipe_complete,
    ellipeinc,
    ellipeinc_given_complete,
)
from firmware_model.geometry import (
    PATH_E_COMPLETE,
    PATH_PERIMETER,
    PATH_R0,
    anomaly_speed,
    arc_coordinate,
    desired_heading,
    desired_heading_rate,
    floor_mod,
    make_path,
    path_function,
    path_hessian,
    point_at_anomaly,
    wrap_angle,
    wrap_arc,
)

PAPER = make_path(10.0, -70.0, 120.0, 80.0, 0.0, -1)
ROTATED = make_path(-1.0, 2.0, 3.0, 2.0, 0.7, 1)


@settings(max_examples=300, deadline=None)
@given(st.floats(-20.0, 20.0), st.floats(-50.0, 0.999))
def test_ellipeinc_matches_scipy(phi: float, m: float) -> None:
    ours = ellipeinc(phi, m)
    ref = scipy.special.ellipeinc(phi, m)
    assert ours == pytest.approx(ref, rel=1e-13, abs=1e-13)


@settings(max_examples=300, deadline=None)
@given(st.floats(0.0, 1e3), st.floats(1e-6, 1e3), st.floats(1e-6, 1e3))
def test_carlson_rf_rd_match_scipy(x: float, y: float, z: float) -> None:
    rf, rd = carlson_rf_rd(x, y, z)  # one duplication loop for both, each its own stop
    assert rf == pytest.approx(scipy.special.elliprf(x, y, z), rel=1e-13)
    assert rd == pytest.approx(scipy.special.elliprd(x, y, z), rel=1e-13)


@settings(max_examples=200, deadline=None)
@given(st.floats(-20.0, 20.0), st.floats(-50.0, 0.999))
def test_ellipeinc_given_the_complete_integral_is_ellipeinc(phi: float, m: float) -> None:
    assert ellipeinc_given_complete(phi, m, ellipe_complete(m)) == ellipeinc(phi, m)


def test_the_path_carries_its_complete_integral() -> None:
    m = 1 - 1.5**2
    assert PAPER[PATH_E_COMPLETE] == ellipe_complete(m)
    assert PAPER[PATH_PERIMETER] == 4 * 80 * PAPER[PATH_E_COMPLETE]


@njit
def _compiled_floor_mod(x: float, period: float) -> float:
    return floor_mod(x, period)


@settings(max_examples=300, deadline=None)
@given(
    st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(-2000.0, 2000.0),
        st.sampled_from([0.0, -0.0, 634.5, -634.5, 1e-300, -1e-300, -1e-17, 1269.0]),
    ),
    st.sampled_from([634.5, 1.0, 3.75]),
)
def test_compiled_floor_mod_is_pythons_modulo_to_the_bit(x: float, period: float) -> None:
    ours = _compiled_floor_mod(x, period)
    expected = x % period
    assert struct.pack("<d", ours) == struct.pack("<d", expected)


def test_perimeter_of_the_paper_ellipse() -> None:
    assert PAPER[PATH_PERIMETER] == pytest.approx(634.6176, abs=1e-4)
    assert 4 * 80 * ellipe_complete(1 - 1.5**2) == pytest.approx(PAPER[PATH_PERIMETER])


@pytest.mark.parametrize("ecc", [-7.0, -1.0, 0.3, 1.5707963, 3.0, 6.5, 13.0])
def test_arc_length_agrees_with_quadrature(ecc: float) -> None:
    a, b = 120.0, 80.0
    m = 1 - (a / b) ** 2
    quad, _ = scipy.integrate.quad(
        lambda e: anomaly_speed(PAPER, e), 0.0, ecc, epsabs=1e-13, epsrel=1e-13, limit=200
    )
    assert b * ellipeinc(ecc, m) == pytest.approx(quad, rel=1e-12)


def _fd_gradient(f, x: float, y: float, h: float) -> tuple[float, float]:
    return (f(x + h, y) - f(x - h, y)) / (2 * h), (f(x, y + h) - f(x, y - h)) / (2 * h)


@pytest.mark.parametrize("path", [PAPER, ROTATED], ids=["paper", "rotated"])
@pytest.mark.parametrize("point", [(0.3, 0.2), (1.1, -0.4), (-0.7, 0.9), (0.05, 1.3)])
def test_gradient_and_hessian_match_finite_differences(path, point) -> None:
    scale = path[PATH_R0]
    x = path[0] + point[0] * scale
    y = path[1] + point[1] * scale
    h = 1e-5 * scale
    gx, gy = _fd_gradient(lambda u, v: path_function(path, u, v)[0], x, y, h)
    _, ax, ay, norm = path_function(path, x, y)
    assert (ax, ay) == pytest.approx((gx, gy), rel=1e-6, abs=1e-8)
    assert norm == pytest.approx(math.hypot(gx, gy))
    gxx, gxy_a = _fd_gradient(lambda u, v: path_function(path, u, v)[1], x, y, h)
    gxy_b, gyy = _fd_gradient(lambda u, v: path_function(path, u, v)[2], x, y, h)
    hxx, hyy, hxy = path_hessian(path, x, y)
    tol = 1e-5 / scale
    assert hxx == pytest.approx(gxx, abs=tol)
    assert hyy == pytest.approx(gyy, abs=tol)
    assert hxy == pytest.approx(gxy_a, abs=tol)
    assert hxy == pytest.approx(gxy_b, abs=tol)


def test_gradient_norm_stays_within_homogeneous_bounds() -> None:
    rng = np.random.default_rng(1)
    lo, hi = math.sqrt(120 * 80) / 120, math.sqrt(120 * 80) / 80
    for x, y in rng.uniform(-300, 300, (500, 2)):
        norm = path_function(PAPER, x, y)[3]
        assert lo - 1e-12 <= norm <= hi + 1e-12


@pytest.mark.parametrize("path", [PAPER, ROTATED], ids=["paper", "rotated"])
def test_desired_heading_rate_matches_finite_differences(path) -> None:
    rng = np.random.default_rng(2)
    scale = path[PATH_R0]
    for _ in range(50):
        x, y = path[0] + rng.uniform(-1.5, 1.5) * scale, path[1] + rng.uniform(-1.5, 1.5) * scale
        vx, vy = rng.uniform(-1, 1, 2) * 20
        h = 1e-6

        def theta(s: float, x=x, y=y, vx=vx, vy=vy) -> float:
            _, gx, gy, _ = path_function(path, x + vx * s, y + vy * s)
            return desired_heading(path, gx, gy)

        fd = wrap_angle(theta(h) - theta(-h)) / (2 * h)
        assert desired_heading_rate(path, x, y, vx, vy) == pytest.approx(fd, rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("path", [PAPER, ROTATED], ids=["paper", "rotated"])
def test_arc_gradient_matches_finite_differences(path) -> None:
    rng = np.random.default_rng(3)
    scale = path[PATH_R0]
    perimeter = path[PATH_PERIMETER]
    for _ in range(50):
        x, y = path[0] + rng.uniform(-1.4, 1.4) * scale, path[1] + rng.uniform(-1.4, 1.4) * scale
        h = 1e-6 * scale

        def arc(u: float, v: float) -> float:
            return arc_coordinate(path, u, v)[0]

        fx = wrap_arc(arc(x + h, y) - arc(x - h, y), perimeter) / (2 * h)
        fy = wrap_arc(arc(x, y + h) - arc(x, y - h), perimeter) / (2 * h)
        _, ex, ey = arc_coordinate(path, x, y)
        assert (ex, ey) == pytest.approx((fx, fy), rel=1e-5, abs=1e-8)


@pytest.mark.parametrize("path", [PAPER, ROTATED], ids=["paper", "rotated"])
def test_arc_gradient_along_tangent_is_one_on_the_path(path) -> None:
    lam = path[10]
    for ecc in np.linspace(0, 2 * np.pi, 37):
        x, y = point_at_anomaly(path, ecc, 1.0)
        _, gx, gy, norm = path_function(path, x, y)
        tx, ty = lam * -gy / norm, lam * gx / norm
        _, ex, ey = arc_coordinate(path, x, y)
        assert ex * tx + ey * ty == pytest.approx(1.0, abs=1e-12)


def test_arc_rate_on_a_lane_is_one_over_k() -> None:
    lane = 20.0
    k = 1 + lane / PAPER[PATH_R0]
    for ecc in np.linspace(0.1, 6.0, 13):
        x, y = point_at_anomaly(PAPER, ecc, k)
        _, gx, gy, norm = path_function(PAPER, x, y)
        assert path_function(PAPER, x, y)[0] == pytest.approx(lane, abs=1e-9)
        tx, ty = -(-gy / norm), -(gx / norm)  # CW tangent
        _, ex, ey = arc_coordinate(PAPER, x, y)
        assert ex * tx + ey * ty == pytest.approx(1 / k, rel=0.02)


def test_arc_coordinate_increases_in_the_direction_of_travel_and_wraps() -> None:
    # the paper's leader at the top vertex, travelling clockwise (heading +x)
    arc0 = arc_coordinate(PAPER, 10.0, 10.0)[0]
    assert arc0 == pytest.approx(0.75 * PAPER[PATH_PERIMETER])
    arc1 = arc_coordinate(PAPER, 10.5, 10.0 - 1e-3)[0]
    assert 0 < arc1 - arc0 < 0.6
    assert wrap_arc(0.1 - (PAPER[PATH_PERIMETER] - 0.1), PAPER[PATH_PERIMETER]) == pytest.approx(
        0.2
    )
