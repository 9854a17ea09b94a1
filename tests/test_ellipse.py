"""The one ellipse type (firmware_model/ellipse.py): envelope, conversions, normal form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model import geometry as fg
from firmware_model.ellipse import ENVELOPE, Ellipse
from firmware_model.mavlink import dialect, make_mav, parse_datagram
from firmware_model.mavlink.envelope import check_message

LAB = Ellipse(0.4, -0.3, 3.0, 2.0, 0.44, 1.5)


def test_the_envelope_is_the_fcs_formation_ellipse_envelope() -> None:
    """Everything ``checked`` admits, the FC's inbound check admits on the wire, and the
    bounds are the path model's."""
    assert ENVELOPE["semi_major_m"].lo == fg.MIN_SEMI_AXIS_M
    assert ENVELOPE["semi_minor_m"].hi == fg.MAX_SEMI_AXIS_M
    assert ENVELOPE["center_x_m"].hi == fg.MAX_CENTRE_M
    extreme = Ellipse.checked(10_000.0, -10_000.0, 10_000.0, 0.1, -2 * math.pi, 50.0)
    msg = extreme.message(1, 2, 3, 1, 0.0, 6.28, 100, 1)
    assert check_message(msg) is None
    extreme.to_path()  # the path model takes it too


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ((0, 0, 1e300, 2, 0), "semi_major_m: must be <= 10000, got 1e+300"),
        ((0, 0, 3, 0.05, 0), "semi_minor_m: must be >= 0.1, got 0.05"),
        ((2e4, 0, 3, 2, 0), "center_x_m: must be <= 10000"),
        ((0, math.nan, 3, 2, 0), "center_y_m: must be finite, got nan"),
        ((0, 0, 3, 2, 7.0), "rotation_rad: must be <= 6.28319"),
        ((0, 0, 3, 2, 0, math.inf), "center_z_m: must be finite"),
        ((0, 0, "3", 2, 0), "semi_major_m: expected a number, got '3'"),
        ((0, 0, 3, True, 0), "semi_minor_m: expected a number"),
        ((2**64, 0, 3, 2, 0), "center_x_m: 1.84467e+19 is out of range"),
    ],
)
def test_checked_names_the_field_and_the_problem(values: tuple, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("+", r"\+").replace("(", r"\(")):
        Ellipse.checked(*values)


def test_the_wire_message_round_trips() -> None:
    msg = LAB.message(123_000, 7, 2, 1, 0.01, 6.2, 200, dialect.FORMATION_ELLIPSE_FLAGS_FIT_VALID)
    packet = msg.pack(make_mav(255, 190))
    (decoded,), _ = parse_datagram(make_mav(2, 1), packet)
    back = Ellipse.from_message(decoded)
    np.testing.assert_allclose(back.as_array(), LAB.as_array(), rtol=1e-6)  # (float32)
    assert back.center_z_m == pytest.approx(1.5)
    assert (decoded.seq, decoded.target_system, decoded.n_points) == (7, 2, 200)


def test_the_path_array_round_trips_in_the_plane() -> None:
    path = LAB.to_path(direction=1)
    assert path[fg.PATH_LAM] == 1.0
    np.testing.assert_array_equal(fg.make_path(*LAB.values(), 1), path)
    assert Ellipse.from_path(path) == Ellipse(*LAB.values())  # (a path has no height)


def test_normal_form_and_points() -> None:
    tall = Ellipse(1.0, 2.0, 2.0, 3.0, math.radians(10.0))
    e = tall.normalised()
    assert (e.semi_major_m, e.semi_minor_m) == (3.0, 2.0)
    assert e.rotation_rad == pytest.approx(math.radians(100.0) - math.pi)
    theta = np.linspace(0.0, 2 * np.pi, 7)
    path = e.to_path()
    for x, y in tall.points(theta):  # the same curve
        assert fg.path_function(path, x, y)[0] == pytest.approx(0.0, abs=1e-9)
