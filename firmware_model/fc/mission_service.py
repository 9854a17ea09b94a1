"""Vehicle side of the MAVLink mission protocol (sans-IO), MISSION_ITEM_INT only.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(0..n-1) -> MISSION_ACK. Items go to a staging
list; the stored mission is replaced (and written to flash) only after the last item has
arrived and the whole mission validated, so every failure leaves it intact. The vehicle
re-requests a missing item every ``item_timeout_s`` (spec: 250 ms) until
``upload_timeout_s`` (5 s) have passed without progress (the count or an expected item),
then gives up with MISSION_ACK OPERATION_CANCELLED. This is PX4's policy (retry every
250 ms, 5 s protocol timeout) rather than the spec's recommended 5 retries: with 30 %
loss each way a request/item round trip fails half of the time, and 5 retries would
abandon most 100-item uploads. An out-of-sequence item is dropped and the expected one
re-requested (spec); a duplicate of the previous item is dropped silently; each counts as
a retry, and more than ``max_retries`` (5) of those in a row end with INVALID_SEQUENCE.
``seq >= count`` is INVALID_SEQUENCE at once. A new MISSION_COUNT restarts the upload;
MISSION_ACK from the uploader cancels it silently. Legacy MISSION_ITEM replies are
accepted (float local x/y converted to metres * 1e4).

Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT and legacy
MISSION_REQUEST are both answered with MISSION_ITEM_INT; the client's MISSION_ACK ends it.
Downloads are stateless on the vehicle (the client drives the retries).

Mission types: only MAV_MISSION_TYPE_MISSION is stored. FENCE and RALLY: uploads of 0 items
and clears are accepted, uploads of more items get MAV_MISSION_UNSUPPORTED, downloads report
0 items (the FC does not declare the MISSION_FENCE / MISSION_RALLY capabilities).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware_model.fc.flash import MissionFlash
from firmware_model.fc.statustext import statustext
from firmware_model.mavlink import Message, dialect
from firmware_model.mission import FrameReference, MissionItem, validate_item, validate_mission

log = logging.getLogger(__name__)

TYPE_MISSION = dialect.MAV_MISSION_TYPE_MISSION
TYPE_ALL = dialect.MAV_MISSION_TYPE_ALL
UINT16_MAX = 0xFFFF

Msg = Message


@dataclass
class _Upload:
    """An upload in progress."""

    peer: tuple[int, int]
    count: int
    items: list[MissionItem] = field(default_factory=list)
    last_request_s: float = 0.0
    progress_s: float = 0.0
    """When the count or the last expected item arrived."""
    retries: int = 0
    """Out-of-sequence and duplicate items since the last expected one."""

    @property
    def expected(self) -> int:
        return len(self.items)


class MissionService:
    """Stored mission, current item, upload state machine and download answers."""

    def __init__(
        self,
        flash: MissionFlash,
        *,
        capacity: int = 500,
        item_timeout_s: float = 0.25,
        max_retries: int = 5,
        upload_timeout_s: float = 5.0,
        on_changed: Callable[[], None] | None = None,
        frame_reference: Callable[[], FrameReference] = FrameReference,
    ) -> None:
        self._flash = flash
        self.capacity = capacity
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self.upload_timeout_s = upload_timeout_s
        self._on_changed = on_changed or (lambda: None)
        self._frame_reference = frame_reference
        """Origin, home and envelope the uploaded items are checked against."""
        report = flash.load()
        self.load_report = report
        self._items: tuple[MissionItem, ...] = report.items
        self._upload: _Upload | None = None
        self.current_seq = 0
        self.reached_seq = -1
        """Last MISSION_ITEM_REACHED seq of the mission being flown (-1 none)."""
        self.executing = False
        """Set by the owner: the vehicle is flying the mission (MISSION_CURRENT state/mode)."""
        self.complete = False
        """Set by the owner: the mission ran to its end (MISSION_CURRENT COMPLETE)."""

    # ---- state

    @property
    def items(self) -> tuple[MissionItem, ...]:
        return self._items

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def mission_current(self) -> dialect.MAVLink_mission_current_message:
        """MISSION_CURRENT (state and mode from ``executing`` and the reached items)."""
        executing = self.executing
        total = len(self._items)
        if total == 0:
            state, total = dialect.MISSION_STATE_NO_MISSION, UINT16_MAX
        elif self.complete:
            state = dialect.MISSION_STATE_COMPLETE
        elif executing:
            state = dialect.MISSION_STATE_ACTIVE
        elif self.reached_seq >= 0:
            state = dialect.MISSION_STATE_PAUSED
        else:
            state = dialect.MISSION_STATE_NOT_STARTED
        mode = 1 if executing else 2 if state == dialect.MISSION_STATE_PAUSED else 0
        return dialect.MAVLink_mission_current_message(self.current_seq, total, state, mode)

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False (nothing changes) when out of range."""
        if not 0 <= seq < len(self._items):
            return False
        self.current_seq = seq
        self.reached_seq = min(self.reached_seq, seq - 1)
        self.complete = False
        return True

    def restart(self) -> None:
        """Mission (re)started from the current item: forget reached items after it."""
        self.reached_seq = self.current_seq - 1
        self.complete = False

    # ---- protocol

    def handle(self, msg: Msg, now_s: float) -> list[Msg]:
        """Handle one mission-protocol message addressed to this FC."""
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_SET_CURRENT": self._on_set_current,
        }.get(msg.get_type())
        return handler(msg, now_s) if handler else []

    def tick(self, now_s: float) -> list[Msg]:
        """Upload retries and the give-up timeout."""
        up = self._upload
        if up is None or now_s - up.last_request_s < self.item_timeout_s:
            return []
        if now_s - up.progress_s >= self.upload_timeout_s:
            log.warning("mission upload timed out at item %d of %d", up.expected, up.count)
            self._upload = None
            return [self._ack(up.peer, dialect.MAV_MISSION_OPERATION_CANCELLED, TYPE_MISSION)]
        up.last_request_s = now_s
        return [self._request(up)]

    # ---- upload

    def _ack(self, peer: tuple[int, int], result: int, mission_type: int) -> Msg:
        return dialect.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)

    def _request(self, up: _Upload) -> Msg:
        return dialect.MAVLink_mission_request_int_message(
            up.peer[0], up.peer[1], up.expected, TYPE_MISSION
        )

    def _on_count(self, msg: Msg, now_s: float) -> list[Msg]:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(msg.mission_type)
        count = int(msg.count)
        if mission_type != TYPE_MISSION:
            result = dialect.MAV_MISSION_ACCEPTED if count == 0 else dialect.MAV_MISSION_UNSUPPORTED
            return [self._ack(peer, result, mission_type)]
        if self._upload is not None:
            log.info("MISSION_COUNT during an upload: restarting it")
        self._upload = None
        if count > self.capacity:
            return [self._ack(peer, dialect.MAV_MISSION_NO_SPACE, mission_type)]
        if count == 0:
            return [self._ack(peer, self._store((), "upload of 0 items"), mission_type)]
        self._upload = _Upload(peer=peer, count=count, last_request_s=now_s, progress_s=now_s)
        return [self._request(self._upload)]

    def _on_item(self, msg: Msg, now_s: float) -> list[Msg]:
        up = self._upload
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if up is None or peer != up.peer:
            return []
        if int(getattr(msg, "mission_type", TYPE_MISSION)) != TYPE_MISSION:
            return self._fail(up, dialect.MAV_MISSION_INVALID_SEQUENCE, "item of another type")
        seq = int(msg.seq)
        if seq >= up.count:
            return self._fail(up, dialect.MAV_MISSION_INVALID_SEQUENCE, f"seq {seq} >= count")
        if seq != up.expected:
            up.retries += 1
            if up.retries > self.max_retries:
                return self._fail(
                    up, dialect.MAV_MISSION_INVALID_SEQUENCE, f"seq {seq}, expected {up.expected}"
                )
            if seq == up.expected - 1:
                return []  # duplicate of the previous item: the retry timer covers it
            up.last_request_s = now_s
            return [self._request(up)]
        item = MissionItem.from_message(msg)
        check = validate_item(item, self._frame_reference())
        if not check.ok:
            return self._fail(up, check.result, f"item {seq}: {check.reason}")
        up.items.append(item)
        up.retries = 0
        up.last_request_s = up.progress_s = now_s
        if up.expected < up.count:
            return [self._request(up)]
        self._upload = None
        final = validate_mission(up.items, self.capacity, self._frame_reference())
        if not final.ok:
            return self._fail(up, final.result, final.reason)
        return [self._ack(up.peer, self._store(tuple(up.items), "upload"), TYPE_MISSION)]

    def _fail(self, up: _Upload, result: int, reason: str) -> list[Msg]:
        log.warning("mission upload rejected (result %d): %s", result, reason)
        self._upload = None
        ack = self._ack(up.peer, result, TYPE_MISSION)
        return [*statustext(f"Mission rejected: {reason}"), ack]

    def _store(self, items: tuple[MissionItem, ...], what: str) -> int:
        """Persist then adopt ``items``; the MAV_MISSION_RESULT to acknowledge with."""
        try:
            self._flash.save(items)
        except (OSError, ValueError) as exc:
            log.error("mission %s not stored, flash write failed: %s", what, exc)
            return dialect.MAV_MISSION_ERROR
        self._items = items
        self.current_seq = 0
        self.reached_seq = -1
        self.complete = False
        self._on_changed()
        return dialect.MAV_MISSION_ACCEPTED

    def _on_ack(self, msg: Msg, now_s: float) -> list[Msg]:
        up = self._upload
        if up is not None and (msg.get_srcSystem(), msg.get_srcComponent()) == up.peer:
            log.info("mission upload cancelled by the client (type %d)", msg.type)
            self._upload = None
        return []  # otherwise the end of a download: nothing to do

    # ---- download, clear, current

    def _on_request_list(self, msg: Msg, now_s: float) -> list[Msg]:
        mission_type = int(msg.mission_type)
        count = len(self._items) if mission_type == TYPE_MISSION else 0
        return [
            dialect.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), count, mission_type
            )
        ]

    def _on_request(self, msg: Msg, now_s: float) -> list[Msg]:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(msg.mission_type)
        seq = int(msg.seq)
        if mission_type != TYPE_MISSION or not 0 <= seq < len(self._items):
            return [self._ack(peer, dialect.MAV_MISSION_INVALID_SEQUENCE, mission_type)]
        item = self._items[seq]
        return [item.to_message(peer[0], peer[1], current=seq == self.current_seq)]

    def _on_clear(self, msg: Msg, now_s: float) -> list[Msg]:
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = int(msg.mission_type)
        result = dialect.MAV_MISSION_ACCEPTED
        if mission_type in (TYPE_MISSION, TYPE_ALL):
            self._upload = None
            result = self._store((), "clear")
        return [self._ack(peer, result, mission_type)]

    def _on_set_current(self, msg: Msg, now_s: float) -> list[Msg]:
        seq = int(msg.seq)
        if self.set_current(seq):
            self._on_changed()
            return [self.mission_current()]
        reason = f"MISSION_SET_CURRENT {seq}: no such item ({len(self._items)} items)"
        log.warning(reason)
        return [*statustext(reason)]
