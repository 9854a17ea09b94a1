"""Truth metrics of the SITL's formation: each follower against the world's truth.

:class:`TruthMetrics` samples (100 Hz, by its owner) every in-formation follower's true
path and arc errors on the ellipse it was commanded, the error of what its neighbours
predict of it and of what it holds of them (``sitl.world.truth_kernel``), and each FC's
position-estimate error. One instance is one window: the fleet's own (from each follower's
formation start + ``after_s``) and, with ``--metrics-from``, the runtime's second one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from firmware_model.ellipse import Ellipse
from firmware_model.formation import FormationGuidance
from firmware_model.geometry import arc_coordinate
from firmware_model.modes import Behaviour
from firmware_model.slots import P_SLOT
from sitl.world.dynamics import V_X, V_Y
from sitl.world.fleet_physics import FleetPhysics
from sitl.world.truth_kernel import follower_truth_sample

if TYPE_CHECKING:
    from sitl.runtime.fleet import FleetUnit

GROUP = 5
"""Vehicles per formation: a leader and four followers."""


@dataclass
class TruthAccumulator:
    """Truth metrics of one follower, from its formation start + ``after_s``."""

    max_path_m: float = 0.0
    max_arc_m: float = 0.0
    max_nb_err_m: float = 0.0
    """Largest error of the prediction this follower's neighbours are meant to hold of it
    (its own last broadcast, predicted; what the trigger bounds)."""
    max_nb_held_err_m: float = 0.0
    """Largest along-path error of what this follower actually holds of its neighbours
    (the arc it predicts from the last broadcast it received from each, against their
    true arc): with lost broadcasts this exceeds ``max_nb_err_m``."""
    samples: int = 0
    path_sq: float = 0.0
    arc_sq: float = 0.0
    triggers_at_start: int = -1
    commanded_path: np.ndarray | None = None
    """The ellipse the follower was measured on, at the last sample."""


@dataclass
class EstimateAccumulator:
    """Position-estimate error of one FC against the truth."""

    samples: int = 0
    sum_sq_m2: float = 0.0
    max_m: float = 0.0

    def add(self, error_m: float) -> None:
        self.samples += 1
        self.sum_sq_m2 += error_m * error_m
        self.max_m = max(self.max_m, error_m)

    @property
    def rms_m(self) -> float | None:
        return math.sqrt(self.sum_sq_m2 / self.samples) if self.samples else None


class TruthMetrics:
    """The truth metrics of one window (module docstring)."""

    def __init__(
        self,
        units: list[FleetUnit],
        physics: FleetPhysics,
        truth_path: np.ndarray,
        after_s: float,
    ) -> None:
        self.units = units
        self.physics = physics
        self.truth_path = truth_path
        self.after_s = after_s
        """A follower is measured from its formation start + this."""
        self.followers: dict[int, TruthAccumulator] = {}
        self.estimates: dict[int, EstimateAccumulator] = {}
        self._formation_start: dict[int, float] = {}
        self._layouts: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def sample_truth(self, now_s: float) -> None:
        """Add one sample of every in-formation follower to the truth metrics.

        Each follower is measured on the ellipse it was commanded (its FC's path: the
        ground station's fit, or the scenario's path when a test sends that), with its
        true position and the true positions of its leader and neighbours.
        """
        for group_start in range(0, len(self.units), GROUP):
            units = self.units[group_start : group_start + GROUP]
            group = [u.flight for u in units]
            if any(v.phase is not Behaviour.FORMATION for v in group):
                continue
            first_sysid = group[0].sysid
            bodies = [u.body.state for u in units]
            slots = np.array([v.guidance.params[P_SLOT] for v in group])
            arcs_on: dict[bytes, np.ndarray] = {}  # path -> every member's true arc on it
            for k, v in enumerate(group[1:], start=1):
                start = self._formation_start.setdefault(v.sysid, now_s)
                if now_s - start < self.after_s:
                    continue
                g = v.guidance
                path = g.path if g.path is not None else self.truth_path
                key = path.tobytes()
                arcs = arcs_on.get(key)
                if arcs is None:
                    arcs = np.array([arc_coordinate(path, b[V_X], b[V_Y])[0] for b in bodies])
                    arcs_on[key] = arcs
                rows, members, weights = self._neighbour_layout(g, first_sysid)
                d, e_h, own_error, held = follower_truth_sample(
                    path, arcs, k, bodies[k][V_X], bodies[k][V_Y], now_s, g.params, g.leader_weight,
                    g.own, g.neighbour_broadcasts, g.neighbour_predictors, rows, members,
                    weights, slots,
                )  # fmt: skip
                acc = self.followers.setdefault(v.sysid, TruthAccumulator())
                if acc.triggers_at_start < 0:
                    acc.triggers_at_start = g.triggers
                acc.arc_sq += e_h * e_h
                acc.max_path_m = max(acc.max_path_m, abs(d))
                acc.max_arc_m = max(acc.max_arc_m, abs(e_h))
                acc.max_nb_err_m = max(acc.max_nb_err_m, own_error)
                acc.max_nb_held_err_m = max(acc.max_nb_held_err_m, held)
                acc.commanded_path = path
                acc.samples += 1
                acc.path_sq += d * d

    def _neighbour_layout(
        self, guidance: FormationGuidance, first_sysid: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A follower's neighbours (in its own order): stack rows, group members, weights."""
        layout = self._layouts.get(guidance.sysid)
        if layout is None:
            tracks = list(guidance.neighbours.items())
            layout = (
                np.array([t.index for _, t in tracks], dtype=np.int64),
                np.array([j - first_sysid for j, _ in tracks], dtype=np.int64),
                np.array([t.weight for _, t in tracks]),
            )
            self._layouts[guidance.sysid] = layout
        return layout

    def sample_estimates(self, now_s: float) -> None:
        """Add one sample of each in-formation FC's position-estimate error (3D, truth)."""
        del now_s  # the estimates are at the last IMU sample, the truth at this tick
        errors = self.physics.estimate_errors_m()
        for unit in self.units:
            v = unit.flight
            if v.phase is Behaviour.FORMATION:
                acc = self.estimates.get(v.sysid)
                if acc is None:
                    acc = self.estimates[v.sysid] = EstimateAccumulator()
                acc.add(errors[unit.body.index])

    def estimate_rows(self) -> list[dict]:
        """Per FC: RMS and max of its position-estimate error while in formation."""
        return [
            {"id": sysid, "samples": acc.samples, "rms_m": acc.rms_m, "max_m": acc.max_m}
            for sysid, acc in sorted(self.estimates.items())
        ]

    def follower_rows(self) -> list[dict]:
        """Per follower (and a leader with samples): its truth metrics, JSON-ready."""
        rows = []
        for unit in self.units:
            v = unit.flight
            acc = self.followers.get(v.sysid)
            if v.guidance.is_leader and acc is None:
                continue
            acc = acc or TruthAccumulator()
            rows.append(
                {
                    "id": v.sysid,
                    "samples": acc.samples,
                    "max_path_error_m": acc.max_path_m,
                    "rms_path_error_m": math.sqrt(acc.path_sq / acc.samples)
                    if acc.samples
                    else None,
                    "max_arc_error_m": acc.max_arc_m,
                    "rms_arc_error_m": (
                        math.sqrt(acc.arc_sq / acc.samples) if acc.samples else None
                    ),
                    "trigger_rate_hz": (
                        (v.guidance.triggers - acc.triggers_at_start) / (acc.samples * 0.01)
                        if acc.samples
                        else None
                    ),
                    "neighbour_estimate_error_max_m": acc.max_nb_err_m,
                    "neighbour_held_arc_error_max_m": acc.max_nb_held_err_m,
                    "commanded_ellipse": _ellipse_row(acc.commanded_path),
                    "triggers": v.guidance.triggers,
                }
            )
        return rows


def _ellipse_row(path: np.ndarray | None) -> dict[str, float] | None:
    """A path array's ellipse as JSON-ready numbers (in its plane)."""
    if path is None:
        return None
    row = Ellipse.from_path(path).to_dict()
    del row["center_z_m"]  # (a path has no height)
    return row
