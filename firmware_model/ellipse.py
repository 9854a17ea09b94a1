"""The formation ellipse: one frozen type for every place that holds one.

``Ellipse`` is a horizontal ellipse in the world frame (x east, y north): its centre, its
semi-axes (``semi_major_m`` along the direction ``rotation_rad``, counter-clockwise from
east, and ``semi_minor_m`` across it) and the height of its plane (``center_z_m``, 0 where
it is not known). It converts to and from what carries one:

* the FORMATION_ELLIPSE message (:meth:`Ellipse.from_message`, :meth:`Ellipse.message`);
* the control core's path array (:meth:`Ellipse.to_path`: ``geometry.make_path`` with a
  direction of travel; :meth:`Ellipse.from_path`);
* a table of a configuration file or an operator's input (:meth:`Ellipse.checked`).

Constructing one does not check it (the fitter makes many on the way to a fit); input from
outside goes through :meth:`Ellipse.checked`, whose envelope is the FC's own: the bounds
of the FORMATION_ELLIPSE message (``firmware_model.mavlink.envelope``, the path model's
limits), so nothing the ground station accepts is refused by the vehicles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from firmware_model.config import ConfigError, number
from firmware_model.geometry import (
    PATH_A,
    PATH_B,
    PATH_CX,
    PATH_CY,
    PATH_PHI,
    make_path,
)
from firmware_model.mavlink import Message, dialect
from firmware_model.mavlink.envelope import MAX_COORDINATE_M, MESSAGE_ENVELOPES
from firmware_model.ranges import Range

_WIRE = MESSAGE_ENVELOPES["FORMATION_ELLIPSE"]
ENVELOPE: dict[str, Range] = {
    "center_x_m": replace(_WIRE["center_x"], unit="m"),
    "center_y_m": replace(_WIRE["center_y"], unit="m"),
    "semi_major_m": replace(_WIRE["semi_major"], unit="m"),
    "semi_minor_m": replace(_WIRE["semi_minor"], unit="m"),
    "rotation_rad": replace(_WIRE["rotation"], unit="rad"),
    "center_z_m": Range(-MAX_COORDINATE_M, MAX_COORDINATE_M, unit="m"),
}
"""The bounds of every field of an ellipse from outside: the FC's FORMATION_ELLIPSE
envelope (the plane's height is not flown, only kept finite and within the hall's
coordinates)."""


def wrap_half_pi(angle_rad: float) -> float:
    """Wrap an axis angle (period pi) to (-pi/2, pi/2]."""
    if -math.pi / 2.0 < angle_rad <= math.pi / 2.0:
        return angle_rad
    return math.pi / 2.0 - (math.pi / 2.0 - angle_rad) % math.pi


@dataclass(frozen=True, slots=True)
class Ellipse:
    """A horizontal ellipse, world frame (module docstring)."""

    center_x_m: float
    """Centre, world x (east), m."""
    center_y_m: float
    """Centre, world y (north), m."""
    semi_major_m: float
    """Semi-axis along ``rotation_rad``, m (the ground station publishes a >= b)."""
    semi_minor_m: float
    """Semi-axis across it, m."""
    rotation_rad: float = 0.0
    """Direction of the semi-major axis, counter-clockwise from world +x (east)."""
    center_z_m: float = 0.0
    """Height of the ellipse's plane, m up (0 where not known)."""

    @classmethod
    def checked(
        cls,
        center_x_m: float,
        center_y_m: float,
        semi_major_m: float,
        semi_minor_m: float,
        rotation_rad: float = 0.0,
        center_z_m: float = 0.0,
    ) -> Ellipse:
        """An ellipse from outside: ``ConfigError`` (a ValueError) naming the first field
        that is not a number inside :data:`ENVELOPE`."""
        values = (center_x_m, center_y_m, semi_major_m, semi_minor_m, rotation_rad, center_z_m)
        numbers = []
        for name, value in zip(ENVELOPE, values, strict=True):
            checked = number(value, name)
            problem = ENVELOPE[name].problem(checked)
            if problem is not None:
                raise ConfigError(name, problem)
            numbers.append(checked)
        return cls(*numbers)

    def check(self) -> Ellipse:
        """This ellipse, if every field is inside :data:`ENVELOPE` (else ValueError)."""
        return Ellipse.checked(*self.values(), self.center_z_m)

    # ------------------------------------------------------------------ views

    def values(self) -> tuple[float, float, float, float, float]:
        """(centre x, centre y, semi-major, semi-minor, rotation): the ellipse in its plane."""
        return (
            self.center_x_m,
            self.center_y_m,
            self.semi_major_m,
            self.semi_minor_m,
            self.rotation_rad,
        )

    def as_array(self) -> np.ndarray:
        """(cx, cy, a, b, rotation) as an array."""
        return np.array(self.values())

    def normalised(self) -> Ellipse:
        """The same ellipse with a >= b and the rotation in (-pi/2, pi/2]."""
        a, b, phi = abs(self.semi_major_m), abs(self.semi_minor_m), self.rotation_rad
        if b > a:
            a, b, phi = b, a, phi + math.pi / 2.0
        return replace(self, semi_major_m=a, semi_minor_m=b, rotation_rad=wrap_half_pi(phi))

    def points(self, anomaly_rad: np.ndarray) -> np.ndarray:
        """World points (N, 2) at the eccentric anomalies ``anomaly_rad``."""
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        u = self.semi_major_m * np.cos(anomaly_rad)
        v = self.semi_minor_m * np.sin(anomaly_rad)
        return np.column_stack([self.center_x_m + c * u - s * v, self.center_y_m + s * u + c * v])

    # ------------------------------------------------------------------ conversions

    def to_path(self, direction: int = -1) -> np.ndarray:
        """The control core's path array, travelled clockwise (-1) or counter-clockwise (+1)
        (ValueError outside the path model's limits)."""
        return make_path(*self.values(), direction)

    @classmethod
    def from_path(cls, path: np.ndarray) -> Ellipse:
        """The ellipse of a path array (its plane's height unknown: 0)."""
        return cls(
            float(path[PATH_CX]),
            float(path[PATH_CY]),
            float(path[PATH_A]),
            float(path[PATH_B]),
            float(path[PATH_PHI]),
        )

    @classmethod
    def from_message(cls, msg: Message) -> Ellipse:
        """The ellipse of a FORMATION_ELLIPSE."""
        return cls(
            msg.center_x, msg.center_y, msg.semi_major, msg.semi_minor, msg.rotation, msg.center_z
        )

    def message(
        self,
        time_usec: int,
        seq: int,
        target_system: int,
        target_component: int,
        fit_rms: float,
        arc_coverage: float,
        n_points: int,
        flags: int,
    ) -> dialect.MAVLink_formation_ellipse_message:
        """FORMATION_ELLIPSE carrying this ellipse."""
        return dialect.MAVLink_formation_ellipse_message(
            time_usec,
            seq,
            target_system,
            target_component,
            self.center_x_m,
            self.center_y_m,
            self.center_z_m,
            self.semi_major_m,
            self.semi_minor_m,
            self.rotation_rad,
            fit_rms,
            arc_coverage,
            n_points,
            flags,
        )

    def to_dict(self) -> dict[str, float]:
        """The fields by name (JSON-ready)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}
