"""One flight controller's formation guidance: the control core wrapped for a single FC.

``FormationGuidance`` keeps what one FC knows: its parameter vector, the current ellipse,
its controller and trigger state, and a table of the neighbours' last broadcasts. Each
``step`` runs the same compiled ``follower_control`` and ``event_trigger`` as the batch
kernel, so a fleet of these objects reproduces a batch run to round-off
(tests/test_formation_fc.py). No I/O and no clock: time is passed in.

The leader term of e_h comes either from a virtual leader (its arc a known function of
time, docs/control.md) or from the leader vehicle's own broadcasts, predicted like any neighbour.
The leader vehicle itself tracks a virtual reference point moving at u0 from where it
started the formation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from firmware_model.controller import (
    cooperative_arc_error,
    follower_control,
    new_outputs,
    new_state,
)
from firmware_model.geometry import PATH_PERIMETER, arc_coordinate, wrap_arc
from firmware_model.layout import Layout
from firmware_model.params import CONTROL_PARAM_BY_NAME, CONTROL_PARAMS
from firmware_model.slots import (
    B_SEQ,
    B_SIZE,
    B_T,
    B_TURN,
    B_VALID,
    B_VX,
    B_VY,
    B_X,
    B_Y,
    O_ARC,
    O_EH_BAR,
    O_OMEGA,
    O_U,
    P_ETM_HORIZON,
    P_ETM_PRED,
    P_SLOT,
    P_U0,
    S_TRIGGERS,
    S_U,
    param_index,
    param_vector,
)
from firmware_model.trigger import predict, predict_neighbours, trigger_and_broadcast

LEADER_SYSID = 1
NEIGHBOUR_MAX_AGE_S = 5.0
"""A broadcast stamped more than this before the receiver's clock is implausible (the
links deliver in well under a second; a stale state is no use to the predictor either)."""
NEIGHBOUR_MAX_LEAD_S = 0.5
"""A broadcast stamped more than this after the receiver's clock is implausible (the FCs
share the formation clock; this is the tolerance of its synchronisation)."""


@dataclass
class NeighbourTrack:
    """What is known of one neighbour: its weight and rows of the guidance's stacks."""

    weight: float
    index: int = -1  # row in the neighbour stacks (-1: the leader, kept apart)
    broadcast: np.ndarray = field(default_factory=lambda: _empty())
    previous: np.ndarray = field(default_factory=lambda: _empty())
    predictor: int = 0
    received: int = 0


def _empty() -> np.ndarray:
    record = np.zeros(B_SIZE)
    record[B_SEQ] = -1.0
    return record


class Broadcast(NamedTuple):
    """A state broadcast to send (FORMATION_NEIGHBOUR_STATE; a tuple: cheap to make)."""

    x: float
    y: float
    vx: float
    vy: float
    turn_rate: float
    t_s: float
    seq: int
    speed_cmd: float
    arc_m: float
    trigger_count: int
    predictor: int
    slot_m: float
    reference_arc_m: float  # the leader's virtual reference at t_s; NaN from followers


class GuidanceOutput(NamedTuple):
    """Commands and diagnostics of one guidance step (a tuple: cheap to make at 100 Hz)."""

    airspeed_mps: float
    turn_rate_radps: float
    outputs: np.ndarray  # the O_* diagnostics
    broadcast: Broadcast | None


# Rows of ``FormationGuidance._nb``: one value per neighbour (columns: stack rows).
_NB = Layout(
    "FRESH",  # its last broadcast replaced an earlier one since the last step
    "PRED",  # the predictor its last broadcast asked for
    "WEIGHT",  # its weight a_ij
    "SLOT",  # its slot
    "ARC",  # its predicted arc at this step (written by the kernel)
    "RATE",  # its predicted arc rate
    "W",  # its weight at this step (0 until heard from)
)
NB_FRESH = _NB["FRESH"]
NB_PRED = _NB["PRED"]
NB_WEIGHT = _NB["WEIGHT"]
NB_SLOT = _NB["SLOT"]
NB_ARC = _NB["ARC"]
NB_RATE = _NB["RATE"]
NB_W = _NB["W"]
NB_ROWS = _NB.size


@njit(cache=True)
def guidance_kernel(
    params: np.ndarray,
    path: np.ndarray,
    state: np.ndarray,
    out: np.ndarray,
    own: np.ndarray,
    records: np.ndarray,
    nb: np.ndarray,
    x: float,
    y: float,
    heading: float,
    vgx: float,
    vgy: float,
    t_s: float,
    dt_s: float,
    leader_arc_m: float,
    leader_weight: float,
    extra_jump_m: float,
) -> bool:
    """One FC's whole guidance step: neighbour predictions, control, event trigger.

    ``records`` holds the neighbours' last and previous broadcasts (``records[0]``,
    ``records[1]``), ``nb`` their ``NB_*`` rows: few arguments, as a call costs about
    0.1 us per argument. Writes the commands into ``out`` and, when it fires (always on
    the first step), the new broadcast into ``own``; returns whether it fired.
    """
    jump = extra_jump_m + predict_neighbours(
        path, t_s, records[0], records[1], nb[NB_FRESH], nb[NB_PRED], nb[NB_WEIGHT],
        nb[NB_ARC], nb[NB_RATE], nb[NB_W], params[P_ETM_HORIZON], params[P_U0],
    )  # fmt: skip
    u_prev = state[S_U]
    follower_control(
        params, path, state, out, x, y, heading, vgx, vgy, dt_s, leader_arc_m, leader_weight,
        nb[NB_ARC], nb[NB_RATE], nb[NB_W], nb[NB_SLOT], jump,
    )  # fmt: skip
    return trigger_and_broadcast(
        params, state, own, x, y, heading, vgx, vgy, u_prev, out[O_U], out[O_OMEGA],
        out[O_EH_BAR], t_s, dt_s, own[B_VALID] == 0.0,
    )  # fmt: skip


class FormationGuidance:
    """Formation guidance of one FC (leader or follower)."""

    def __init__(
        self,
        sysid: int,
        neighbour_weights: dict[int, float],
        leader_weight: float,
        params: dict[str, float] | None = None,
        leader_sysid: int = LEADER_SYSID,
    ) -> None:
        if sysid == leader_sysid and (neighbour_weights or leader_weight):
            raise ValueError("the leader listens to nobody")
        self.sysid = sysid
        self.leader_sysid = leader_sysid
        self.params = param_vector(params)
        self.leader_weight = float(leader_weight)
        self.neighbours = {j: NeighbourTrack(w) for j, w in neighbour_weights.items()}
        self.leader = NeighbourTrack(leader_weight) if leader_weight > 0 else None
        self.path: np.ndarray | None = None
        self.state = new_state(self.params[P_U0])
        self.out = new_outputs()
        self.own = _empty()
        self.virtual_leader: tuple[float, float] | None = None  # (arc at t0, t0)
        self._leader_anchor: tuple[float, float, float, float] | None = None
        """(x, y, lead, t0) of the leader's last broadcast: its position and how far its
        reference point was ahead of it along its own path; re-projected on every path."""
        self._path_jump_m = 0.0
        self._last_fix = (0.0, 0.0, 0.0)  # position and time of the last step
        self._order = sorted(self.neighbours)
        k = len(self._order)
        self._records = np.zeros((2, k, B_SIZE))  # last and previous broadcast of each
        self._records[:, :, B_SEQ] = -1.0
        self._nb_bc, self._nb_prev = self._records
        self._nb = np.zeros((NB_ROWS, k))
        self._nb[NB_WEIGHT] = [self.neighbours[j].weight for j in self._order]
        self._nb_fresh = self._nb[NB_FRESH]  # (views: the kernel's rows by name)
        self._nb_pred = self._nb[NB_PRED]
        self._nb_weight = self._nb[NB_WEIGHT]
        self._nb_slot = self._nb[NB_SLOT]
        for row, j in enumerate(self._order):
            track = self.neighbours[j]
            track.index = row
            track.broadcast = self._nb_bc[row]
            track.previous = self._nb_prev[row]
        self.started = False

    @property
    def neighbour_broadcasts(self) -> np.ndarray:
        """The last broadcast held of each neighbour (rows: ``NeighbourTrack.index``)."""
        return self._nb_bc

    @property
    def neighbour_predictors(self) -> np.ndarray:
        """The predictor each neighbour's last broadcast asked for (same rows)."""
        return self._nb_pred

    @property
    def is_leader(self) -> bool:
        return self.sysid == self.leader_sysid

    @property
    def triggers(self) -> int:
        return int(self.state.item(S_TRIGGERS))

    def set_param(self, name: str, value: float) -> None:
        """Apply a validated parameter value (raises ValueError, keeping the old value)."""
        definition = CONTROL_PARAM_BY_NAME.get(name)
        if definition is None:
            raise KeyError(f"unknown parameter {name!r}")
        self.params[param_index(name)] = definition.validate(value)

    def param_values(self) -> dict[str, float]:
        return {p.name: float(self.params[i]) for i, p in enumerate(CONTROL_PARAMS)}

    def set_path(self, path: np.ndarray) -> None:
        """Use a new ellipse; the step it causes in e_h_bar is compensated like a jump."""
        if self.path is not None and self.started and not self.is_leader:
            before = self._arc_error(self.path)
            self._anchor_virtual_leader(path)
            self._path_jump_m += self._arc_error(path) - before
        self.path = path.copy()
        self._anchor_virtual_leader(self.path)

    def _anchor_virtual_leader(self, path: np.ndarray) -> None:
        """A follower's ell_0(t) on ``path``: the leader's broadcast position projected on
        it, plus the lead of the leader's reference along the leader's own path. Arc
        numbers are not comparable between two ellipses (the leader may fly the mission's
        while this FC flies the ground station's fit of the leader's track), positions and
        along-track offsets are."""
        if self._leader_anchor is None or self.is_leader:
            return
        x, y, lead_m, t0_s = self._leader_anchor
        arc_m = (arc_coordinate(path, x, y)[0] + lead_m) % path[PATH_PERIMETER]
        self.set_virtual_leader(arc_m, t0_s)

    def set_virtual_leader(self, arc_m: float, t0_s: float) -> None:
        """The leader's arc is ``arc_m + u0 (t - t0)``: a known function of time."""
        self.virtual_leader = (float(arc_m), float(t0_s))

    def on_neighbour_state(
        self,
        sysid: int,
        x: float,
        y: float,
        vx: float,
        vy: float,
        turn_rate: float,
        t_s: float,
        seq: int,
        slot_m: float = 0.0,
        predictor: int | None = None,
        reference_arc_m: float = math.nan,
        arc_m: float = math.nan,
        *,
        now_s: float,
    ) -> str:
        """Store a received broadcast; "" if stored, else why not (a bounded set of reasons).

        Plausibility, against the receiver's clock ``now_s`` and state: from a neighbour (or
        the leader), every number finite, stamped within [now - NEIGHBOUR_MAX_AGE_S, now +
        NEIGHBOUR_MAX_LEAD_S], the slot within the perimeter of the path in use. Order: a
        broadcast older than the one held (or as old, with a seq not above it) is a
        duplicate, reordered or replayed. The seq orders only broadcasts of one instant:
        time, checked against the receiver's clock, orders the stream, so neither a seq of
        2^32 - 1 nor a sender's reboot (seq from 0) can hold the real broadcasts back.

        A leader broadcast carrying its reference arc makes ell_0(t) a known function of time;
        with the leader's own arc ``arc_m`` too it is anchored by position (see
        ``_anchor_virtual_leader``), else the arc number is taken as it is.
        """
        track = self.leader if sysid == self.leader_sysid else self.neighbours.get(sysid)
        if track is None:
            return "not a neighbour"
        values = (x, y, vx, vy, turn_rate, t_s)
        if not (all(math.isfinite(v) for v in values) and math.isfinite(slot_m)):
            return "not finite"
        if not now_s - NEIGHBOUR_MAX_AGE_S <= t_s <= now_s + NEIGHBOUR_MAX_LEAD_S:
            return "time outside the receiver's window"
        if self.path is not None and abs(slot_m) > self.path.item(PATH_PERIMETER):
            return "slot beyond the path"
        bc = track.broadcast
        if bc[B_VALID] and (t_s < bc[B_T] or (t_s == bc[B_T] and seq <= bc[B_SEQ])):
            return "stale"  # duplicate, reordered or replayed
        track.previous[:] = bc
        bc[B_X], bc[B_Y], bc[B_VX], bc[B_VY], bc[B_TURN], bc[B_T] = values
        bc[B_SEQ] = float(seq)
        bc[B_VALID] = 1.0
        track.predictor = int(self.params[P_ETM_PRED] if predictor is None else predictor)
        track.received += 1
        if track.index >= 0:
            self._nb_slot[track.index] = float(slot_m)
            self._nb_pred[track.index] = track.predictor
            self._nb_fresh[track.index] = track.previous[B_VALID]
        if track is self.leader and math.isfinite(reference_arc_m):
            if math.isfinite(arc_m) and self.path is not None:
                lead_m = wrap_arc(reference_arc_m - arc_m, self.path[PATH_PERIMETER])
                self._leader_anchor = (x, y, lead_m, t_s)
                self._anchor_virtual_leader(self.path)
            else:
                self._leader_anchor = None
                self.set_virtual_leader(reference_arc_m, t_s)
        return ""

    def start(self, t_s: float, x: float, y: float) -> None:
        """Enter formation: the leader's reference starts at its own arc."""
        if self.path is None:
            raise RuntimeError("no ellipse: set_path before start")
        if not np.isfinite(self.state).all():  # (only a fault can have put a NaN there)
            self.state = new_state(self.params[P_U0])
        if self.is_leader:
            self.set_virtual_leader(arc_coordinate(self.path, x, y)[0], t_s)
        self.started = True

    def _leader_arc(self, path: np.ndarray, t_s: float) -> tuple[float, float]:
        """(leader arc, weight) at t; weight 0 when nothing is known of the leader yet."""
        if self.virtual_leader is not None:
            arc0, t0 = self.virtual_leader
            weight = 1.0 if self.is_leader else self.leader_weight
            # (.item: Python floats, the same arithmetic as numpy scalars' and cheaper)
            arc = (arc0 + self.params.item(P_U0) * (t_s - t0)) % path.item(PATH_PERIMETER)
            return arc, weight
        if self.leader is not None and self.leader.broadcast[B_VALID]:
            xh, yh, _, _ = predict(self.leader.broadcast, t_s, self.leader.predictor)
            return arc_coordinate(path, xh, yh)[0], self.leader_weight
        return 0.0, 0.0

    def _arc_error(self, path: np.ndarray) -> float:
        """e_h_bar at the last step's state, evaluated on ``path`` (for path-change jumps)."""
        x, y, t_s = self._last_fix
        own_arc = arc_coordinate(path, x, y)[0]
        leader_arc, leader_w = self._leader_arc(path, t_s)
        arcs = np.zeros(len(self._order))
        weights = np.zeros(len(self._order))
        no_jumps = np.zeros(len(self._order))
        predict_neighbours(
            path, t_s, self._nb_bc, self._nb_prev, no_jumps, self._nb_pred, self._nb_weight,
            arcs, np.zeros(len(self._order)), weights, self.params[P_ETM_HORIZON],
            self.params[P_U0],
        )  # fmt: skip
        return cooperative_arc_error(
            self.params, path, own_arc, leader_arc, leader_w, arcs, weights, self._nb_slot
        )

    def step(
        self, t_s: float, dt_s: float, x: float, y: float, heading: float, vgx: float, vgy: float
    ) -> GuidanceOutput:
        """One guidance step from the FC's own estimate; may return a broadcast to send."""
        path = self.path
        if path is None or not self.started:
            raise RuntimeError("formation not started")
        leader_arc, leader_w = self._leader_arc(path, t_s)
        if self.is_leader:
            self.params[P_SLOT] = 0.0
        fire = guidance_kernel(
            self.params, path, self.state, self.out, self.own, self._records, self._nb, x, y,
            heading, vgx, vgy, t_s, dt_s, leader_arc, leader_w, self._path_jump_m,
        )  # fmt: skip
        self._path_jump_m = 0.0
        u = self.out.item(O_U)
        omega = self.out.item(O_OMEGA)
        broadcast = None
        if fire:
            own = self.own
            broadcast = Broadcast(
                x=x,
                y=y,
                vx=float(own[B_VX]),
                vy=float(own[B_VY]),
                turn_rate=float(own[B_TURN]),
                t_s=t_s,
                seq=int(self.own[B_SEQ]),
                speed_cmd=u,
                arc_m=float(self.out[O_ARC]),
                trigger_count=self.triggers,
                predictor=int(self.params[P_ETM_PRED]),
                slot_m=float(self.params[P_SLOT]),
                reference_arc_m=leader_arc if self.is_leader else math.nan,
            )
        self._last_fix = (x, y, t_s)
        return GuidanceOutput(u, omega, self.out.copy(), broadcast)

    def own_prediction_error(self, t_s: float, x: float, y: float) -> float:
        """|x_hat - x| of the prediction the neighbours make of this FC."""
        if not self.own.item(B_VALID):
            return 0.0
        xh, yh, _, _ = predict(self.own, t_s, int(self.params.item(P_ETM_PRED)))
        return math.hypot(xh - x, yh - y)
