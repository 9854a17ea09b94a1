"""The parameter download's list phase against the 30 % bursty link (the lossy flake).

`test_operator_lossy.py::test_full_parameter_download_is_complete` failed now and then with
"no PARAM_VALUE after 11 PARAM_REQUEST_LIST". The cause: the link model's Gilbert-Elliott
chain steps per datagram (sitl/links/draws.py), and the operator's uplink to a vehicle
carries only its 1 Hz HEARTBEAT and the client's requests, so a bad spell of a few
datagrams lasts seconds and consecutive list requests one second apart share it.

These tests record the datagrams the real client sends (a fake connection, the client's
timings scaled by ``SCALE``, the heartbeat interleaved at its scaled period) and put them
through the link model's chain for the 30 % profile: exactly (the forward recursion over
the chain) and with a seeded draw that loses the first 22 datagrams, the old client's whole
list phase. Both fail with the old client (11 lists 1 s apart: P = 1.1e-3 per download,
and the seeded burst ends it in VehicleTimeoutError); no sockets, no wall-clock luck.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import fields, replace

import numpy as np
import pytest

from firmware_model.fc.fc_params import all_params
from firmware_model.mavlink import dialect
from gcs.operator.connection import HEARTBEAT_PERIOD_S, Subscription
from gcs.operator.param_client import ParamClient, ParamTiming
from gcs.operator.results import VehicleTimeoutError
from sitl.links.draws import LinkDraws
from sitl.links.profile import load_profile

SCALE = 0.2
"""Wall time per second of the client's timing (keeps the tests short)."""
HEARTBEAT_PHASE = 0.25
"""The heartbeat's offset in its period: far from the requests' instants (multiples of the
list timeout), so the recorded order does not depend on scheduling delays."""
PROFILE = load_profile("degraded", {"ge_p_good_to_bad": 0.106})  # operator_helpers.DEGRADED_30
ANSWER_LOSS = 0.299
"""Stationary loss of the same profile on the way back, for the one PARAM_VALUE that
answers a PARAM_REQUEST_READ. The downlink carries the FC's telemetry (tens of datagrams a
second), so its chain mixes between answers: taken as independent per answer. A
PARAM_REQUEST_LIST is answered by the whole table, any value of which gives the count: its
answer is taken as never lost."""
TABLE = all_params()


def scaled_timing() -> ParamTiming:
    t = ParamTiming()
    return replace(
        t, **{f.name: getattr(t, f.name) * SCALE for f in fields(t) if f.name.endswith("_s")}
    )


class FakeFc:
    """Answers like the FC's parameter service: LIST streams every value, READ one."""

    def __init__(self) -> None:
        self.values = {p.name: float(p.default) for p in TABLE}

    def value(self, index: int) -> dialect.MAVLink_param_value_message:
        p = TABLE[index]
        return dialect.MAVLink_param_value_message(
            p.name.encode(), self.values[p.name], dialect.MAV_PARAM_TYPE_REAL32, len(TABLE), index
        )

    def answer(self, msg) -> list:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            return [self.value(i) for i in range(len(TABLE))]
        if kind == "PARAM_REQUEST_READ" and 0 <= msg.param_index < len(TABLE):
            return [self.value(msg.param_index)]
        return []


class LossyConnection:
    """An OperatorConnection to vehicle 1 whose uplink datagrams (the client's requests and
    the heartbeat) each take ``lost()``; what gets through reaches ``fc``; answers arrive."""

    def __init__(self, lost: Callable[[], bool], fc: FakeFc | None) -> None:
        self.lost = lost
        self.fc = fc
        self.sent: list[tuple[str, bool]] = []
        """(kind, lost) of every uplink datagram, in order; kind HB for the heartbeat."""
        self._subs: list[Subscription] = []
        self._start: float | None = None
        self._heartbeats = 0

    def subscribe(self, sysid: int, types, where=None) -> Subscription:
        sub = Subscription(self, sysid, types, where)  # type: ignore[arg-type]
        self._subs.append(sub)
        return sub

    def _unsubscribe(self, sub: Subscription) -> None:
        self._subs.remove(sub)

    def _uplink(self, kind: str) -> bool:
        lost = self.lost()
        self.sent.append((kind, lost))
        return lost

    def send(self, sysid: int, msg) -> None:
        loop = asyncio.get_running_loop()
        if self._start is None:
            self._start = loop.time()
        period = HEARTBEAT_PERIOD_S * SCALE
        while self._start + (self._heartbeats + HEARTBEAT_PHASE) * period <= loop.time():
            self._uplink("HB")
            self._heartbeats += 1
        if self._uplink(msg.get_type()) or self.fc is None:
            return
        for answer in self.fc.answer(msg):
            for sub in list(self._subs):
                loop.call_soon(sub.offer, answer)


def fetch(conn: LossyConnection):
    async def body():
        return await ParamClient(conn, scaled_timing()).fetch_all(1)  # type: ignore[arg-type]

    return asyncio.run(asyncio.wait_for(body(), 60.0))


def p_every_request_fails(sent: list[tuple[str, bool]]) -> float:
    """P(no request of ``sent`` is delivered and answered) under PROFILE's chain, from its
    stationary state: per datagram the transition, then the loss draw (as LinkDraws)."""
    p, r = PROFILE.ge_p_good_to_bad, PROFILE.ge_r_bad_to_good
    loss = np.array([PROFILE.ge_loss_good, PROFILE.ge_loss_bad])
    step = np.array([[1 - p, p], [r, 1 - r]])
    state = np.array([r, p]) / (p + r)  # P(good), P(bad), joint with "all failed so far"
    unanswered = {
        "PARAM_REQUEST_LIST": loss,
        "PARAM_REQUEST_READ": loss + (1 - loss) * ANSWER_LOSS,
        "HB": np.ones(2),
    }
    for kind, _ in sent:
        state = (state @ step) * unanswered[kind]
    return float(state.sum())


def test_silent_vehicle_list_phase_makes_a_burst_loss_negligible() -> None:
    """The client's whole list phase against a silent vehicle: every request lost at this
    profile with P < 1e-6 (the old 11 lists 1 s apart: 1.1e-3, the flake)."""
    conn = LossyConnection(lambda: True, None)
    with pytest.raises(VehicleTimeoutError, match="no PARAM_VALUE"):
        fetch(conn)
    requests = [kind for kind, _ in conn.sent if kind != "HB"]
    assert requests.count("PARAM_REQUEST_LIST") >= 11
    assert p_every_request_fails(conn.sent) < 1e-6


def test_the_chain_computation_matches_the_link_models_draws() -> None:
    """The recursion is the link model's chain: the frequency with which three requests,
    each followed by a heartbeat, are all lost, over 100,000 such groups of seeded draws."""
    exact = p_every_request_fails([("PARAM_REQUEST_LIST", True), ("HB", True)] * 3)
    draw = link_draw(7, 600_000)
    lost = np.array([draw() for _ in range(600_000)]).reshape(-1, 6)
    measured = float(np.mean(lost[:, 0] & lost[:, 2] & lost[:, 4]))
    assert measured == pytest.approx(exact, rel=0.05)


def link_draw(seed: int, block: int) -> Callable[[], bool]:
    """The loss draws of a PROFILE link seeded with ``seed``, one per datagram."""
    draws = LinkDraws(PROFILE, np.random.default_rng(seed), block, 0.0)

    def lost() -> bool:
        i = draws.take()
        return draws.lost[i]

    return lost


BLOCK = 64
"""Draws per block of the seeded links (a seed's draws depend on the block size)."""


def burst_seed(length: int) -> int:
    """The first seed whose link (PROFILE) loses its first ``length`` datagrams."""
    for seed in range(100_000):
        lost = link_draw(seed, BLOCK)
        if all(lost() for _ in range(length)):
            return seed
    raise AssertionError("no such seed")


def test_download_completes_through_a_burst_that_swallowed_the_old_list_phase() -> None:
    """A seeded link whose first 22 datagrams are lost (the old client's 11 lists and 11
    heartbeats: it raised VehicleTimeoutError), then the model's own draws."""
    fc = FakeFc()
    conn = LossyConnection(link_draw(burst_seed(22), BLOCK), fc)
    values = fetch(conn)
    assert all(lost for _, lost in conn.sent[:22])
    assert list(values) == [p.name for p in TABLE]
    assert values == pytest.approx(fc.values)
