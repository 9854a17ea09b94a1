"""Drawing geometry of the formation path: the ellipse, the lanes and the formation slots.

Pure numpy on a :class:`firmware_model.ellipse.Ellipse`. Conventions of
``firmware_model.geometry``: the lane ``gamma = s_d`` is the ellipse scaled about its centre
by ``1 + s_d / R0`` (R0 = sqrt(a b)); the arc coordinate of a point is the arc length, in the
direction of travel (lambda = -1 clockwise), from eccentric anomaly 0 to the point's radial
projection onto the path; follower i's slot is at arc ``ell_leader + p_i`` on its lane.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_model.ellipse import Ellipse

SAMPLES = 256
"""Points per closed curve."""


def ellipse_points(
    cx_m: float,
    cy_m: float,
    a_m: float,
    b_m: float,
    phi_rad: float,
    z_m: float,
    scale: float = 1.0,
    samples: int = SAMPLES,
) -> np.ndarray:
    """(samples + 1, 3) points of the (scaled) ellipse at height ``z_m``, closed."""
    e = np.linspace(0.0, 2.0 * math.pi, samples + 1)
    c, s = math.cos(phi_rad), math.sin(phi_rad)
    p = scale * a_m * np.cos(e)
    q = scale * b_m * np.sin(e)
    return np.column_stack([cx_m + c * p - s * q, cy_m + s * p + c * q, np.full_like(e, z_m)])


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """(N - 1, 2, 3) segments joining consecutive points (for ``add_line_segments``)."""
    return np.stack([points[:-1], points[1:]], axis=1)


def lane_scale(a_m: float, b_m: float, lane_m: float) -> float:
    """Scale of the lane ``gamma = lane_m`` relative to the path."""
    return 1.0 + lane_m / math.sqrt(a_m * b_m)


class ArcTable:
    """Arc length along the ellipse against eccentric anomaly, for the slot look-ups."""

    def __init__(self, a_m: float, b_m: float, samples: int = 2048) -> None:
        self.a_m, self.b_m = a_m, b_m
        e = np.linspace(0.0, 2.0 * math.pi, samples + 1)
        speed = np.sqrt((a_m * np.sin(e)) ** 2 + (b_m * np.cos(e)) ** 2)
        arc = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(e))])
        self.anomaly = e
        self.arc_ccw = arc
        self.perimeter_m = float(arc[-1])

    def arc_of_anomaly(self, ecc_rad: float, direction: int) -> float:
        """Arc coordinate (in the direction of travel) of the anomaly, in [0, P)."""
        e = ecc_rad % (2.0 * math.pi)
        s = float(np.interp(e, self.anomaly, self.arc_ccw))
        return (direction * s) % self.perimeter_m

    def anomaly_of_arc(self, arc_m: float, direction: int) -> float:
        """Inverse of :meth:`arc_of_anomaly`."""
        s = (direction * arc_m) % self.perimeter_m
        return float(np.interp(s, self.arc_ccw, self.anomaly))


def anomaly_of_point(
    cx_m: float, cy_m: float, a_m: float, b_m: float, phi_rad: float, x_m: float, y_m: float
) -> float:
    """Eccentric anomaly of the radial projection of (x, y) onto the ellipse."""
    c, s = math.cos(phi_rad), math.sin(phi_rad)
    dx, dy = x_m - cx_m, y_m - cy_m
    p = c * dx + s * dy
    q = -s * dx + c * dy
    return math.atan2(q / b_m, p / a_m)


def slot_points(
    ellipse: Ellipse,
    leader_xy_m: tuple[float, float],
    slots: dict[int, tuple[float, float]],
    direction: int = -1,
    table: ArcTable | None = None,
) -> dict[int, tuple[float, float, float]]:
    """Where each follower should be: sysid -> (x, y, z) for ``slots`` sysid -> (lane, p)."""
    e = ellipse
    a, b = e.semi_major_m, e.semi_minor_m
    table = table if table is not None else ArcTable(a, b)
    ecc0 = anomaly_of_point(*e.values(), *leader_xy_m)
    arc0 = table.arc_of_anomaly(ecc0, direction)
    c, s = math.cos(e.rotation_rad), math.sin(e.rotation_rad)
    out = {}
    for sysid, (lane_m, slot_m) in slots.items():
        ecc = table.anomaly_of_arc(arc0 + slot_m, direction)
        k = lane_scale(a, b, lane_m)
        p, q = k * a * math.cos(ecc), k * b * math.sin(ecc)
        out[sysid] = (e.center_x_m + c * p - s * q, e.center_y_m + s * p + c * q, e.center_z_m)
    return out
