"""Replay of a .tlog into the web view.

:class:`TlogReplay` reads a telemetry log (``gcs.operator.tlog.read_tlog``: the operator's
or any pymavlink-style .tlog), feeds its packets into a fresh
:class:`gcs.vehicles.VehicleRegistry` paced at ``speed`` x the recorded time, and puts a
snapshot into the slot ``rate_hz`` times per second. The ellipse is the direct fit of the
leader's replayed positions (``gcs.ellipse_fit.fit_ellipse_direct``) once it has enough of
them. At the end it keeps the last state (``done`` is set).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import ned_to_world
from gcs.ellipse_fit import EllipseFitError, fit_ellipse_direct
from gcs.operator.tlog import REPLAY_ADDRESS, TlogRecord, read_tlog
from gcs.vehicles import VehicleRegistry
from gcs.web.state import SnapshotSlot, snapshot_from_registry

log = logging.getLogger(__name__)

MIN_FIT_POINTS = 60


def _source_sysid(packet: bytes) -> int:
    """The system id in a MAVLink 2 (or 1) header; -1 if too short."""
    if len(packet) > 5 and packet[0] == 0xFD:
        return packet[5]
    return packet[3] if len(packet) > 3 else -1


class TlogReplay:
    """One log played into one slot (module docstring)."""

    def __init__(
        self,
        path: Path | str,
        slot: SnapshotSlot,
        *,
        speed: float = 1.0,
        rate_hz: float = 30.0,
        leader_sysid: int = 1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not speed > 0:
            raise ValueError(f"replay speed must be > 0, got {speed}")
        self.path = Path(path)
        self.records: list[TlogRecord] = list(read_tlog(self.path))
        if not self.records:
            raise ValueError(f"{self.path}: no MAVLink packets")
        self.slot = slot
        self.speed = speed
        self.period_s = 1.0 / rate_hz
        self.leader_sysid = leader_sysid
        self._clock = clock
        self.registry = VehicleRegistry()
        self.position = 0
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._leader_xy: list[tuple[float, float, float]] = []
        self._last_leader_msg = None
        self._ellipse: Ellipse | None = None
        self._next_fit = 0

    @property
    def duration_s(self) -> float:
        return self.records[-1].t_s - self.records[0].t_s

    def advance_to(self, rel_s: float) -> None:
        """Feed every record up to ``rel_s`` seconds after the first one."""
        t0 = self.records[0].t_s
        recs = self.records
        while self.position < len(recs) and recs[self.position].t_s - t0 <= rel_s:
            rec = recs[self.position]
            self.registry.handle_datagram(rec.packet, REPLAY_ADDRESS, rec.t_s - t0, rec.t_s)
            self.position += 1
            if _source_sysid(rec.packet) == self.leader_sysid:
                self._track_leader()

    def _track_leader(self) -> None:
        leader = self.registry.vehicle(self.leader_sysid)
        msg = None if leader is None else leader.last.get("LOCAL_POSITION_NED")
        if msg is None or msg is self._last_leader_msg:
            return
        self._last_leader_msg = msg
        x, y, z = ned_to_world(msg.x, msg.y, msg.z)
        self._leader_xy.append((float(x), float(y), float(z)))
        n = len(self._leader_xy)
        if n >= MIN_FIT_POINTS and n >= self._next_fit:
            self._next_fit = n + 30
            pts = np.array(self._leader_xy[-1500:])
            try:
                p = fit_ellipse_direct(pts[:, 0], pts[:, 1]).normalised()
            except (EllipseFitError, ValueError, np.linalg.LinAlgError):
                return
            if all(math.isfinite(v) for v in p.values()):
                self._ellipse = replace(p, center_z_m=float(np.mean(pts[:, 2])))

    def snapshot(self, rel_s: float):
        note = f"replay {self.path.name} {rel_s:.1f}/{self.duration_s:.1f} s"
        if self.done.is_set():
            note += " (end)"
        return snapshot_from_registry(
            self.registry,
            rel_s,
            ellipse=self._ellipse,
            ellipse_source="fitted",
            leader_sysid=self.leader_sysid,
            clock_source="replay",
            note=note,
        )

    def _run(self) -> None:
        start = self._clock()
        while not self._stop.is_set():
            rel = min((self._clock() - start) * self.speed, self.duration_s)
            self.advance_to(rel)
            if self.position >= len(self.records):
                self.done.set()
            self.slot.put(self.snapshot(rel))
            if self._stop.wait(self.period_s):
                break

    def start(self) -> TlogReplay:
        self._thread = threading.Thread(target=self._run, name="tlog-replay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
