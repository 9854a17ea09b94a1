"""Truth metrics of the SITL's formation: each follower against the world's truth.

:class:`TruthMetrics` samples (100 Hz, by its owner) every in-formation follower's true
path and arc errors on the ellipse it was commanded, the error of what its neighbours
predict of it and of what it holds of them (``sitl.world.truth_kernel``), and each FC's
position-estimate error. One instance is one window: the fleet's own (from each follower's
formation start + ``after_s``) and, with ``--metrics-from``, the runtime's second one.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba.typed import List

from firmware_model.ellipse import Ellipse
from firmware_model.formation import FormationGuidance
from firmware_model.geometry import PATH_SIZE
from firmware_model.modes import Behaviour
from sitl.world.fleet_physics import FleetPhysics
from sitl.world.truth_kernel import (
    A_ARC_SQ,
    A_MAX_ARC,
    A_MAX_NB_ERR,
    A_MAX_NB_HELD,
    A_MAX_PATH,
    A_PATH_SQ,
    A_SAMPLES,
    A_SIZE,
    GROUP,
    fleet_truth_sample,
)

if TYPE_CHECKING:
    from sitl.runtime.fleet import FleetUnit


class TruthMetrics:
    """The truth metrics of one window (module docstring).

    Per follower (rows in fleet order) its accumulators (``truth_kernel.A_*`` columns:
    samples, largest path, arc, neighbour-prediction and held-neighbour errors, sums of
    squares), its formation start and the path of its last sample; per FC its estimate
    error's samples, sum of squares and largest value. The kernel reads the FCs' own
    arrays (their parameters, broadcasts, neighbour stacks: no copies); a follower's path
    is re-read when its FC takes a new one.
    """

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
        rows = [i for i in range(len(units)) if i % GROUP]  # (member 0 leads its group)
        self._guidance = [units[i].flight.guidance for i in rows]
        self._unit = np.array(rows, dtype=np.int64)
        self._first = self._unit - self._unit % GROUP
        self._members = np.minimum(GROUP, len(units) - self._first)
        most = max((len(g.neighbours) for g in self._guidance), default=0)
        self._nb_rows = np.zeros((len(rows), most), dtype=np.int64)
        self._nb_members = np.zeros((len(rows), most), dtype=np.int64)
        self._nb_weights = np.zeros((len(rows), most))
        self._nb_count = np.zeros(len(rows), dtype=np.int64)
        for f, (i, g) in enumerate(zip(rows, self._guidance, strict=True)):
            first_sysid = units[i - i % GROUP].flight.sysid
            for n, (sysid, track) in enumerate(g.neighbours.items()):  # (its own order)
                self._nb_rows[f, n] = track.index
                self._nb_members[f, n] = sysid - first_sysid
                self._nb_weights[f, n] = track.weight
            self._nb_count[f] = len(g.neighbours)
        self._leader_weight = np.array([g.leader_weight for g in self._guidance])
        self._params = List([u.flight.guidance.params for u in units])
        self._own = List([g.own for g in self._guidance])
        self._nb_bc = List([g.neighbour_broadcasts for g in self._guidance])
        self._nb_pred = List([g.neighbour_predictors for g in self._guidance])
        self._path_used = [self._path_of(g) for g in self._guidance]
        self._paths = List(self._path_used)
        self._start = np.full(len(rows), np.nan)
        self.accumulators = np.zeros((len(rows), A_SIZE))
        self._commanded = np.zeros((len(rows), PATH_SIZE))
        self._first_sample = np.zeros(len(rows), dtype=np.bool_)
        self._triggers_at_start = [-1] * len(rows)
        self.sampled: list[int] = []
        """The followers' system ids in the order of their first sample."""
        self._est_samples = np.zeros(len(units), dtype=np.int64)
        self._est_sum_sq = np.zeros(len(units))
        self._est_max = np.zeros(len(units))
        self._est_rows = np.array([u.body.index for u in units], dtype=np.int64)

    def _path_of(self, guidance: FormationGuidance) -> np.ndarray:
        return guidance.path if guidance.path is not None else self.truth_path

    def in_formation(self) -> np.ndarray:
        """Each FC's flight phase is FORMATION (fleet order)."""
        formation = Behaviour.FORMATION
        return np.array([u.flight.phase is formation for u in self.units], dtype=np.bool_)

    def sample_truth(self, now_s: float, in_formation: np.ndarray | None = None) -> None:
        """Add one sample of every in-formation follower to the truth metrics.

        Each follower is measured on the ellipse it was commanded (its FC's path: the
        ground station's fit, or the scenario's path when a test sends that), with its
        true position and the true positions of its leader and neighbours; a follower
        only when its whole group is in formation (``in_formation``: each FC's, computed
        here if not given).
        """
        if in_formation is None:
            in_formation = self.in_formation()
        used = self._path_used
        for f, g in enumerate(self._guidance):  # (a new ellipse is a new array)
            path = g.path if g.path is not None else self.truth_path
            if path is not used[f]:
                used[f] = path
                self._paths[f] = path
        new = fleet_truth_sample(
            now_s, self.after_s, self.physics.bodies, in_formation, self._unit, self._first,
            self._members, self._nb_rows, self._nb_members, self._nb_weights, self._nb_count,
            self._leader_weight, self._params, self._paths, self._own, self._nb_bc,
            self._nb_pred, self._start, self.accumulators, self._commanded, self._first_sample,
        )  # fmt: skip
        if new:
            for f in np.flatnonzero(self._first_sample).tolist():
                self._first_sample[f] = False
                self._triggers_at_start[f] = self._guidance[f].triggers
                self.sampled.append(self._guidance[f].sysid)

    def sample_estimates(self, now_s: float, in_formation: np.ndarray | None = None) -> None:
        """Add one sample of each in-formation FC's position-estimate error (3D, truth)."""
        del now_s  # the estimates are at the last IMU sample, the truth at this tick
        if in_formation is None:
            in_formation = self.in_formation()
        errors = np.array(self.physics.estimate_errors_m())[self._est_rows]
        self._est_samples += in_formation
        self._est_sum_sq += np.where(in_formation, errors * errors, 0.0)
        self._est_max = np.where(in_formation & (errors > self._est_max), errors, self._est_max)

    def estimate_rows(self) -> list[dict]:
        """Per FC: RMS and max of its position-estimate error while in formation."""
        rows = []
        for i in sorted(range(len(self.units)), key=lambda i: self.units[i].sysid):
            samples = int(self._est_samples[i])
            if samples:
                rms = math.sqrt(float(self._est_sum_sq[i]) / samples)
                rows.append(
                    {
                        "id": self.units[i].sysid,
                        "samples": samples,
                        "rms_m": rms,
                        "max_m": float(self._est_max[i]),
                    }
                )
        return rows

    def follower_rows(self) -> list[dict]:
        """Per follower: its truth metrics, JSON-ready."""
        rows = []
        for f, g in enumerate(self._guidance):
            a = self.accumulators[f].tolist()
            samples = int(a[A_SAMPLES])
            rows.append(
                {
                    "id": g.sysid,
                    "samples": samples,
                    "max_path_error_m": a[A_MAX_PATH],
                    "rms_path_error_m": math.sqrt(a[A_PATH_SQ] / samples) if samples else None,
                    "max_arc_error_m": a[A_MAX_ARC],
                    "rms_arc_error_m": math.sqrt(a[A_ARC_SQ] / samples) if samples else None,
                    "trigger_rate_hz": (
                        (g.triggers - self._triggers_at_start[f]) / (samples * 0.01)
                        if samples
                        else None
                    ),
                    "neighbour_estimate_error_max_m": a[A_MAX_NB_ERR],
                    "neighbour_held_arc_error_max_m": a[A_MAX_NB_HELD],
                    "commanded_ellipse": _ellipse_row(self._commanded[f]) if samples else None,
                    "triggers": g.triggers,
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
