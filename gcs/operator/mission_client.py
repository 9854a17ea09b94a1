"""Client side of the MAVLink mission protocol: upload, download, clear (MISSION_ITEM_INT).

Timeouts and retries are the spec's (mavlink.io, mission protocol, "Timeouts and Retries"):
1.5 s for MISSION_COUNT, MISSION_REQUEST_LIST and MISSION_CLEAR_ALL, 250 ms for mission
items, at most 5 retries of a message. On top of that a transfer the vehicle abandons
(MISSION_ACK OPERATION_CANCELLED after its own retries, or silence) is started again, up
to ``attempts`` times: the vehicle keeps its previous mission until a whole upload has
arrived, so a fresh start is always safe.

Upload: MISSION_COUNT -> the vehicle pulls each item with MISSION_REQUEST_INT (a legacy
MISSION_REQUEST is answered with MISSION_ITEM_INT too) -> MISSION_ACK. The vehicle drives
the item retries; the client answers every request. If the final MISSION_ACK is lost, the
client downloads the mission and compares it with what it sent. A cancelled upload task
sends MISSION_ACK OPERATION_CANCELLED so the vehicle stops waiting at once.

Download: MISSION_REQUEST_LIST -> MISSION_COUNT, then MISSION_REQUEST_INT per item, then the
client's MISSION_ACK ACCEPTED. A retried download continues where it stopped if the count
is unchanged.
"""

from __future__ import annotations

import asyncio
import logging
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from firmware_model.mavlink import dialect
from firmware_model.mission import MissionItem
from gcs.operator.connection import VEHICLE_COMPID, OperatorConnection
from gcs.operator.mission_limits import MISSION_CAPACITY, check_capacity, mission_problem
from gcs.operator.results import OperatorError, TransferResult

log = logging.getLogger(__name__)

TYPE_MISSION = dialect.MAV_MISSION_TYPE_MISSION
ACCEPTED = dialect.MAV_MISSION_ACCEPTED
RETRYABLE_RESULTS = frozenset(
    {
        dialect.MAV_MISSION_OPERATION_CANCELLED,
        dialect.MAV_MISSION_INVALID_SEQUENCE,
        dialect.MAV_MISSION_ERROR,
    }
)
"""Results a fresh attempt can cure (transport trouble, a busy vehicle); the others
(NO_SPACE, UNSUPPORTED, INVALID_PARAMx, ...) say the mission itself is refused."""

Progress = Callable[[int, int, int], None]
"""``progress(sysid, done_items, total_items)``."""


def result_name(code: int) -> str:
    entry = dialect.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name.removeprefix("MAV_MISSION_") if entry else f"result {code}"


@dataclass(frozen=True)
class MissionTiming:
    """Timeouts [s] and retry counts of the mission client."""

    default_timeout_s: float = 1.5
    """Spec: MISSION_COUNT, MISSION_REQUEST_LIST, MISSION_CLEAR_ALL."""
    item_timeout_s: float = 0.25
    """Spec: mission items (download)."""
    retries: int = 5
    """Spec: resends of one message before the attempt fails."""
    upload_silence_s: float = 3.0
    """Mid-upload: no request or ACK for this long means the vehicle gave up (it says so
    with an ACK, which may be lost; this project's FCs give up after 5 s without an item)."""
    attempts: int = 4
    """Upload: whole transfers tried. Download: failed rounds of ``retries`` requests in a
    row (a round that brings an item resets the count). A vehicle not heard from (no
    HEARTBEAT for 5 s) gets one round only."""


class MissionTransferError(OperatorError):
    """A download failed."""


def _f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def same_item(a: MissionItem, b: MissionItem) -> bool:
    """Equal as the wire carries them (float32 params and z; NaN equals NaN)."""

    def eq(x: float, y: float) -> bool:
        fx, fy = _f32(x), _f32(y)
        return fx == fy or (math.isnan(fx) and math.isnan(fy))

    return (a.seq, a.command, a.frame, a.x, a.y, a.autocontinue, a.mission_type) == (
        b.seq,
        b.command,
        b.frame,
        b.x,
        b.y,
        b.autocontinue,
        b.mission_type,
    ) and all(
        eq(getattr(a, f), getattr(b, f)) for f in ("param1", "param2", "param3", "param4", "z")
    )


def same_mission(a: Sequence[MissionItem], b: Sequence[MissionItem]) -> bool:
    return len(a) == len(b) and all(same_item(x, y) for x, y in zip(a, b, strict=True))


@dataclass
class _Attempt:
    ok: bool
    detail: str
    retryable: bool = False
    ack_lost: bool = False
    done: int = 0


class MissionClient:
    """Mission transfers with one vehicle at a time (run several concurrently)."""

    def __init__(
        self,
        conn: OperatorConnection,
        timing: MissionTiming | None = None,
        capacity: int = MISSION_CAPACITY,
    ) -> None:
        self.conn = conn
        self.timing = timing or MissionTiming()
        self.capacity = check_capacity(capacity)
        """The vehicles' mission capacity: a larger mission is refused before sending."""
        self.compid = VEHICLE_COMPID

    def _subscribe(self, sysid: int, *types: str):
        return self.conn.subscribe(sysid, types, self.conn.for_us)

    # ------------------------------------------------------------------ upload

    async def upload(
        self,
        sysid: int,
        items: Sequence[MissionItem],
        progress: Progress | None = None,
    ) -> TransferResult:
        """Upload ``items`` (renumbered 0..n-1) to vehicle ``sysid``. Nothing is sent for
        a mission that is empty (an empty upload would clear the vehicle's mission: use
        :meth:`clear`), larger than ``capacity`` or invalid (``mission_problem``)."""
        mission = [item.with_seq(i) for i, item in enumerate(items)]
        problem = mission_problem(mission, self.capacity)
        if problem is not None:
            return TransferResult(False, f"not sent: {problem}", 0)
        report = progress or (lambda _s, _d, _n: None)
        last = _Attempt(False, "not attempted")
        for attempt in range(1, self.timing.attempts + 1):
            last = await self._upload_once(sysid, mission, report)
            if last.ack_lost:
                try:
                    stored = await self.download(sysid)
                except MissionTransferError as exc:
                    last = _Attempt(False, f"final ACK lost and download failed: {exc}", True)
                else:
                    if same_mission(stored, mission):
                        report(sysid, len(mission), len(mission))
                        return TransferResult(
                            True, "accepted (final ACK lost; verified)", len(mission)
                        )
                    last = _Attempt(
                        False, "final ACK lost and the vehicle holds another mission", True
                    )
            if last.ok:
                report(sysid, len(mission), len(mission))
                suffix = f" (attempt {attempt})" if attempt > 1 else ""
                return TransferResult(True, last.detail + suffix, len(mission))
            if not last.retryable:
                break
            log.info("vehicle %d: upload attempt %d failed: %s", sysid, attempt, last.detail)
        tries = f" after {attempt} attempts" if attempt > 1 else ""
        return TransferResult(False, last.detail + tries, last.done)

    async def _upload_once(
        self, sysid: int, mission: list[MissionItem], report: Progress
    ) -> _Attempt:
        t = self.timing
        n = len(mission)
        with self._subscribe(sysid, "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") as sub:
            self.conn.send(
                sysid, dialect.MAVLink_mission_count_message(sysid, self.compid, n, TYPE_MISSION)
            )
            counts_sent = 1
            highest = -1
            try:
                while True:
                    msg = await sub.get(t.default_timeout_s if highest < 0 else t.upload_silence_s)
                    if msg is None:
                        if highest < 0:
                            if counts_sent > t.retries:
                                return _Attempt(
                                    False,
                                    f"no answer to MISSION_COUNT ({counts_sent} sent)",
                                    retryable=self.heard_from(sysid),
                                )
                            self.conn.send(
                                sysid,
                                dialect.MAVLink_mission_count_message(
                                    sysid, self.compid, n, TYPE_MISSION
                                ),
                            )
                            counts_sent += 1
                            continue
                        if highest == n - 1:
                            return _Attempt(False, "final ACK lost", ack_lost=True, done=n - 1)
                        return _Attempt(
                            False,
                            f"vehicle went silent at item {highest + 1}/{n}",
                            retryable=True,
                            done=highest,
                        )
                    if int(getattr(msg, "mission_type", TYPE_MISSION)) != TYPE_MISSION:
                        continue
                    if msg.get_type() == "MISSION_ACK":
                        if msg.type == ACCEPTED:
                            if n == 0 or highest == n - 1:
                                return _Attempt(True, "accepted", done=n)
                            continue  # a late ACK of an earlier transfer
                        return _Attempt(
                            False,
                            f"vehicle refused: {result_name(msg.type)}",
                            retryable=msg.type in RETRYABLE_RESULTS,
                            done=max(highest, 0),
                        )
                    seq = int(msg.seq)
                    if not 0 <= seq < n:
                        continue
                    self.conn.send(sysid, mission[seq].to_message(sysid, self.compid))
                    if seq > highest:
                        highest = seq
                        report(sysid, seq, n)
            except asyncio.CancelledError:
                self.conn.send(
                    sysid,
                    dialect.MAVLink_mission_ack_message(
                        sysid, self.compid, dialect.MAV_MISSION_OPERATION_CANCELLED, TYPE_MISSION
                    ),
                )
                raise

    # ------------------------------------------------------------------ download

    async def _request_count(self, sysid: int) -> int:
        t = self.timing
        with self._subscribe(sysid, "MISSION_COUNT") as sub:
            for _ in range(t.retries + 1):
                self.conn.send(
                    sysid,
                    dialect.MAVLink_mission_request_list_message(sysid, self.compid, TYPE_MISSION),
                )
                msg = await sub.get(t.default_timeout_s)
                while msg is not None and int(msg.mission_type) != TYPE_MISSION:
                    msg = await sub.get(t.default_timeout_s)
                if msg is not None:
                    return int(msg.count)
        raise MissionTransferError(
            f"vehicle {sysid}: no MISSION_COUNT after {t.retries + 1} MISSION_REQUEST_LIST"
        )

    async def _request_item(self, sysid: int, seq: int) -> MissionItem | None:
        t = self.timing
        with self._subscribe(sysid, "MISSION_ITEM_INT", "MISSION_ACK") as sub:
            for _ in range(t.retries + 1):
                self.conn.send(
                    sysid,
                    dialect.MAVLink_mission_request_int_message(
                        sysid, self.compid, seq, TYPE_MISSION
                    ),
                )
                loop = asyncio.get_running_loop()
                deadline = loop.time() + t.item_timeout_s
                while (left := deadline - loop.time()) > 0:
                    msg = await sub.get(left)
                    if msg is None:
                        break
                    if msg.get_type() == "MISSION_ACK":
                        if msg.type == dialect.MAV_MISSION_INVALID_SEQUENCE:
                            return None  # the mission changed under us
                        continue
                    if int(msg.seq) == seq and int(msg.mission_type) == TYPE_MISSION:
                        return MissionItem.from_message(msg)
        return None

    async def download(self, sysid: int) -> list[MissionItem]:
        """The mission stored on vehicle ``sysid``; MissionTransferError if it fails."""
        items: list[MissionItem] = []
        count: int | None = None
        stalls = 0
        while True:
            try:
                new_count = await self._request_count(sysid)
            except MissionTransferError:
                stalls += 1
                if stalls >= self.timing.attempts or not self.heard_from(sysid):
                    raise
                continue
            if new_count != count:
                items, count = [], new_count
            while len(items) < count:
                item = await self._request_item(sysid, len(items))
                if item is None:
                    break
                items.append(item)
                stalls = 0
            else:
                self.conn.send(
                    sysid,
                    dialect.MAVLink_mission_ack_message(sysid, self.compid, ACCEPTED, TYPE_MISSION),
                )
                return items
            stalls += 1
            log.info("vehicle %d: download stalled at item %d/%d", sysid, len(items), count)
            if stalls >= self.timing.attempts:
                raise MissionTransferError(
                    f"vehicle {sysid}: download failed, item {len(items)}/{count} not received "
                    f"after {stalls} x {self.timing.retries + 1} requests"
                )

    def heard_from(self, sysid: int, within_s: float = 5.0) -> bool:
        """A HEARTBEAT from ``sysid`` within ``within_s`` (the link is up, just lossy)."""
        v = self.conn.registry.vehicle(sysid)
        return v is not None and self.conn.now_s() - v.link.last_heartbeat_s <= within_s

    # ------------------------------------------------------------------ clear

    async def clear(self, sysid: int) -> TransferResult:
        """MISSION_CLEAR_ALL (mission type MISSION), acknowledged."""
        t = self.timing
        with self._subscribe(sysid, "MISSION_ACK") as sub:
            for _ in range(t.retries + 1):
                self.conn.send(
                    sysid,
                    dialect.MAVLink_mission_clear_all_message(sysid, self.compid, TYPE_MISSION),
                )
                msg = await sub.get(t.default_timeout_s)
                if msg is None:
                    continue
                if msg.type == ACCEPTED:
                    return TransferResult(True, "cleared", 0)
                return TransferResult(False, f"vehicle refused: {result_name(msg.type)}", 0)
        return TransferResult(False, f"no MISSION_ACK after {t.retries + 1} MISSION_CLEAR_ALL", 0)
