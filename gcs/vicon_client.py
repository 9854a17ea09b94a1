"""Vicon Tracker "UDP Object Stream" client: decoder, statistics and pose hand-off.

Datagram (little-endian): uint32 frame number, uint8 item count, then per item uint8 item id
(0 = object), uint16 item data size (72), char[24] NUL-padded name, 3 x float64 translation
(mm), 3 x float64 rotation (Euler XYZ, rad). Trailing zero bytes after the last item are
accepted (Tracker may pad datagrams to its buffer size); any other trailing byte is an error.

:class:`ViconReceiver` is the socket-free core of the receive loop: ``feed`` decodes a
datagram, counts and drops malformed ones (it never raises), maps body names to system ids
and hands the poses to one :class:`~gcs.tracking.PoseTracker` per vehicle. A frame may be
split over several datagrams with the same frame number.

Frame numbering (docs/gcs.md, "Frame numbers"): a datagram is *in sequence* if its frame is
the newest one or at most ``max_frame_jump`` frames (0.1 s at 120 Hz) ahead of it; only
those are used. Any other (older, or further ahead: a restarted numbering, a long outage, a
forged frame) is dropped and counted, and feeds a *candidate* numbering: the datagrams out
of sequence in a row that continue one another. The candidate takes over only once it has
``resync_after`` datagrams (12) *and* the current numbering has been silent for
``resync_quiet_s`` (0.25 s of arrival time): ahead of the old numbering it is accepted as a
gap, behind it as a restart (new trackers, the frame clock restarted). One datagram, or a
burst while the real stream still arrives, therefore never moves the numbering: a forged
frame far ahead costs nothing, one just ahead (within ``max_frame_jump``) at most the
genuine frames up to it.

Capture times: with a ``frame_clock`` (e.g. :class:`gcs.scheduler.MocapClock`) a pose's
``t_meas_s`` is its frame's time on the mocap clock; without one it is the arrival time
minus the known latency.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from firmware_model.warn_once import WarnOnce
from gcs.tracking import PoseTracker, TrackerConfig, yaw_from_euler_xyz

log = logging.getLogger(__name__)

OBJECT_ITEM_ID = 0
OBJECT_ITEM_DATA_SIZE = 72
NAME_FIELD_BYTES = 24
_HEADER = struct.Struct("<IB")
_ITEM_HEADER = struct.Struct("<BH")
_OBJECT = struct.Struct("<24s6d")
MAX_TRANSLATION_MM = 1e6
"""A translation beyond 1 km is no body in a capture volume (a forged or corrupt item)."""
MAX_ROTATION_RAD = 2 * math.pi
"""Tracker's Euler angles lie in [-pi, pi]; beyond 2 pi an item is corrupt."""


class ViconDecodeError(ValueError):
    """A malformed datagram; ``reason`` is a short key for counters."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


class ViconObject(NamedTuple):
    """One rigid body of a datagram."""

    name: str
    pos_mm: tuple[float, float, float]
    euler_xyz_rad: tuple[float, float, float]


class ViconPacket(NamedTuple):
    """A decoded datagram."""

    frame_number: int
    objects: list[ViconObject]


def decode_object_stream(data: bytes | bytearray | memoryview) -> ViconPacket:
    """Decode one UDP Object Stream datagram; raises :class:`ViconDecodeError`."""
    buf = bytes(data)
    if len(buf) < _HEADER.size:
        raise ViconDecodeError(
            "truncated_header", f"datagram of {len(buf)} bytes is shorter than the 5-byte header"
        )
    frame_number, count = _HEADER.unpack_from(buf, 0)
    offset = _HEADER.size
    objects: list[ViconObject] = []
    seen: set[str] = set()
    for index in range(count):
        if len(buf) - offset < _ITEM_HEADER.size:
            raise ViconDecodeError(
                "truncated_item",
                f"frame {frame_number}: item count says {count} but the datagram ends in the "
                f"header of item {index} at byte {offset}",
            )
        item_id, size = _ITEM_HEADER.unpack_from(buf, offset)
        if item_id != OBJECT_ITEM_ID:
            raise ViconDecodeError(
                "bad_item_id", f"frame {frame_number}: item {index} has unknown id {item_id}"
            )
        if size != OBJECT_ITEM_DATA_SIZE:
            raise ViconDecodeError(
                "bad_item_size",
                f"frame {frame_number}: item {index} data size is {size}, expected "
                f"{OBJECT_ITEM_DATA_SIZE}",
            )
        offset += _ITEM_HEADER.size
        if len(buf) - offset < size:
            raise ViconDecodeError(
                "truncated_item",
                f"frame {frame_number}: item {index} needs {size} bytes, "
                f"{len(buf) - offset} left (item count {count})",
            )
        raw_name, *values = _OBJECT.unpack_from(buf, offset)
        offset += size
        name_bytes = raw_name.split(b"\x00", 1)[0]
        try:
            name = name_bytes.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ViconDecodeError(
                "bad_name", f"frame {frame_number}: item {index} name is not UTF-8: {raw_name!r}"
            ) from exc
        if not name:
            raise ViconDecodeError("bad_name", f"frame {frame_number}: item {index} has no name")
        if name in seen:
            raise ViconDecodeError(
                "duplicate_name", f"frame {frame_number}: body {name!r} appears twice"
            )
        if not all(math.isfinite(v) for v in values):
            raise ViconDecodeError(
                "non_finite", f"frame {frame_number}: body {name!r} has non-finite pose {values}"
            )
        if any(abs(v) > MAX_TRANSLATION_MM for v in values[:3]) or any(
            abs(v) > MAX_ROTATION_RAD for v in values[3:]
        ):
            raise ViconDecodeError(
                "out_of_range",
                f"frame {frame_number}: body {name!r} has a pose beyond +-{MAX_TRANSLATION_MM:g} "
                f"mm / +-2 pi rad: {values}",
            )
        seen.add(name)
        objects.append(ViconObject(name, tuple(values[:3]), tuple(values[3:])))
    trailing = buf[offset:]
    if trailing.strip(b"\x00"):
        raise ViconDecodeError(
            "trailing_bytes",
            f"frame {frame_number}: item count says {count} but {len(trailing)} non-padding "
            "bytes follow the last item",
        )
    return ViconPacket(frame_number, objects)


def body_map_from_config(config: Mapping[str, object]) -> dict[str, int]:
    """Body name -> MAVLink system id, from ``{"bodies": {name: sysid}}`` or ``{name: sysid}``.

    Names must fit the 24-byte name field (at most 23 bytes); sysids are integers 1..254
    (255 is the GCS) and unique. Errors name the offending key.
    """
    table = config.get("bodies", config)
    if not isinstance(table, Mapping):
        raise ValueError(f"vicon body map: 'bodies' must be a table, got {type(table).__name__}")
    out: dict[str, int] = {}
    owner: dict[int, str] = {}
    for name, sysid in table.items():
        if not isinstance(name, str) or not name or len(name.encode("utf-8")) >= 24:
            raise ValueError(f"vicon body map: bad body name {name!r} (1..23 bytes)")
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 254:
            raise ValueError(f"vicon body map: bodies.{name} must be a sysid 1..254, got {sysid!r}")
        if sysid in owner:
            raise ValueError(
                f"vicon body map: bodies.{name} reuses sysid {sysid} of bodies.{owner[sysid]}"
            )
        owner[sysid] = name
        out[name] = sysid
    return out


@dataclass
class ViconStats:
    """Receive-loop counters."""

    datagrams: int = 0
    decoded: int = 0
    malformed: Counter[str] = field(default_factory=Counter)
    """Dropped datagrams by ViconDecodeError reason."""
    stale_datagrams: int = 0
    """Datagrams of a frame older than the newest one (dropped)."""
    jumped_datagrams: int = 0
    """Datagrams more than ``max_frame_jump`` frames ahead of the newest one (dropped)."""
    frames: int = 0
    missed_frames: int = 0
    """Frame-number gaps (frames Tracker never delivered)."""
    poses: int = 0
    duplicate_poses: int = 0
    """A body repeated within one (split) frame."""
    unknown_bodies: Counter[str] = field(default_factory=Counter)
    rejected_by_tracker: int = 0
    resyncs: int = 0
    """Frame-numbering restarts accepted (an older numbering took over; module docstring)."""
    jumps: int = 0
    """Numberings ahead of the old one accepted (after an outage; module docstring)."""

    @property
    def malformed_total(self) -> int:
        """All malformed datagrams."""
        return sum(self.malformed.values())


@dataclass(frozen=True)
class ViconReceiverConfig:
    """Receive-side settings."""

    latency_s: float = 0.0075
    """Known Vicon latency: a pose arriving at t was captured at t - latency_s."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    max_frame_jump: int = 12
    """A newer frame at most this many frames ahead of the newest is in sequence."""
    resync_after: int = 12
    """Datagrams out of sequence, in a row and continuing one another, after which that
    numbering may take over (if ``resync_quiet_s`` holds too); 0 never."""
    resync_quiet_s: float = 0.25
    """Arrival time without an in-sequence datagram before another numbering may take over."""

    def __post_init__(self) -> None:
        for name in ("max_frame_jump", "resync_after"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"vicon.{name} must be an integer >= 0, got {value!r}")
        quiet = self.resync_quiet_s
        if not (isinstance(quiet, (int, float)) and math.isfinite(quiet) and quiet >= 0):
            raise ValueError(f"vicon.resync_quiet_s must be seconds >= 0, got {quiet!r}")


class FrameClock(Protocol):
    """Frame number -> capture time on the mocap clock."""

    def time_of(self, frame_number: int) -> float:
        """Capture time of a frame (newer or equal to the last one) in seconds."""
        ...

    def restart(self) -> None:
        """The numbering restarted."""
        ...


class PoseSample(NamedTuple):
    """A pose handed to a tracker."""

    sysid: int
    name: str
    frame_number: int
    t_meas_s: float
    pos_m: np.ndarray
    yaw_rad: float
    accepted: bool
    euler_xyz_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The raw Vicon rotation (Euler XYZ) of this sample."""


class ViconReceiver:
    """Socket-free Vicon receive core (see module docstring)."""

    def __init__(
        self,
        body_to_sysid: Mapping[str, int],
        config: ViconReceiverConfig | None = None,
        on_pose: Callable[[PoseSample], None] | None = None,
        frame_clock: FrameClock | None = None,
    ) -> None:
        self.config = config if config is not None else ViconReceiverConfig()
        self.body_to_sysid = dict(body_to_sysid)
        self.trackers: dict[int, PoseTracker] = {}
        self._new_trackers()
        self.stats = ViconStats()
        self.on_pose = on_pose
        self.frame_clock = frame_clock
        self.last_frame_number: int | None = None
        self.last_frame_arrival_s: float | None = None
        self.last_frame_time_s: float | None = None
        """Capture time of the newest frame on the ``frame_clock`` (None without one)."""
        self._bodies_in_frame: set[str] = set()
        self._in_sequence_arrival_s = -math.inf
        self._candidate: tuple[int, int] | None = None
        """(newest frame, datagrams in a row) of the numbering that may take over."""
        self.dropped = WarnOnce(log)

    def _new_trackers(self) -> None:
        self.trackers = {
            sysid: PoseTracker(self.config.tracker) for sysid in self.body_to_sysid.values()
        }

    def _restart(self, frame_number: int) -> None:
        log.warning(
            "Vicon frame numbering restarted (frame %d after %s): new tracks",
            frame_number,
            self.last_frame_number,
        )
        self.stats.resyncs += 1
        self.last_frame_number = None
        self._new_trackers()
        if self.frame_clock is not None:
            self.frame_clock.restart()

    def _frame_order(self, frame_number: int) -> int:
        """0 the newest frame, +1 a newer one in sequence, -1 out of sequence (module
        docstring; uint32 wrap-around aware)."""
        if self.last_frame_number is None:
            return 1
        diff = (frame_number - self.last_frame_number) % 2**32
        if diff == 0:
            return 0
        return 1 if diff <= self.config.max_frame_jump else -1

    def _out_of_sequence(self, frame_number: int, arrival_time_s: float) -> bool:
        """Count a datagram out of sequence into the candidate numbering; True if that
        numbering takes over with it (it is then the newest frame)."""
        cfg = self.config
        assert self.last_frame_number is not None  # only called once a frame was taken
        ahead = (frame_number - self.last_frame_number) % 2**32 < 2**31
        cand = self._candidate
        if cand is not None and (frame_number - cand[0]) % 2**32 <= cfg.max_frame_jump:
            cand = (frame_number, cand[1] + 1)
        else:
            cand = (frame_number, 1)
        self._candidate = cand
        quiet = arrival_time_s - self._in_sequence_arrival_s >= cfg.resync_quiet_s
        if cfg.resync_after > 0 and cand[1] >= cfg.resync_after and quiet:
            self._candidate = None
            if ahead:
                log.warning(
                    "Vicon frame numbering jumped from %d to %d after %.2f s of silence",
                    self.last_frame_number,
                    frame_number,
                    arrival_time_s - self._in_sequence_arrival_s,
                )
                self.stats.jumps += 1
            else:
                self._restart(frame_number)
            return True
        if ahead:
            self.stats.jumped_datagrams += 1
        else:
            self.stats.stale_datagrams += 1
        self.dropped.warn(
            "ahead" if ahead else "older",
            "dropped Vicon frame %d: %s the newest frame %d (in sequence: up to %d ahead)",
            frame_number,
            "too far ahead of" if ahead else "older than",
            self.last_frame_number,
            cfg.max_frame_jump,
        )
        return False

    def feed(self, datagram: bytes, arrival_time_s: float) -> list[PoseSample]:
        """Process one datagram received at ``arrival_time_s``; returns the poses handed on."""
        self.stats.datagrams += 1
        try:
            packet = decode_object_stream(datagram)
        except ViconDecodeError as exc:
            self.stats.malformed[exc.reason] += 1
            self.dropped.warn(exc.reason, "dropped a malformed Vicon datagram: %s", exc)
            return []
        self.stats.decoded += 1
        order = self._frame_order(packet.frame_number)
        if order < 0:
            if not self._out_of_sequence(packet.frame_number, arrival_time_s):
                return []
            order = 1
        self._candidate = None
        self._in_sequence_arrival_s = arrival_time_s
        if order > 0:
            if self.last_frame_number is not None:
                gap = (packet.frame_number - self.last_frame_number) % 2**32 - 1
                self.stats.missed_frames += gap
            self.stats.frames += 1
            self.last_frame_number = packet.frame_number
            self.last_frame_arrival_s = arrival_time_s
            if self.frame_clock is not None:
                self.last_frame_time_s = self.frame_clock.time_of(packet.frame_number)
            self._bodies_in_frame = set()
        if self.frame_clock is not None and self.last_frame_time_s is not None:
            t_meas_s = self.last_frame_time_s
        else:
            t_meas_s = arrival_time_s - self.config.latency_s
        out: list[PoseSample] = []
        for obj in packet.objects:
            sysid = self.body_to_sysid.get(obj.name)
            if sysid is None:
                self.stats.unknown_bodies[obj.name] += 1
                continue
            if obj.name in self._bodies_in_frame:
                self.stats.duplicate_poses += 1
                continue
            self._bodies_in_frame.add(obj.name)
            pos_m = np.asarray(obj.pos_mm, dtype=float) / 1000.0
            yaw = yaw_from_euler_xyz(obj.euler_xyz_rad)
            accepted = self.trackers[sysid].update(t_meas_s, pos_m, yaw)
            self.stats.poses += 1
            if not accepted:
                self.stats.rejected_by_tracker += 1
            sample = PoseSample(
                sysid,
                obj.name,
                packet.frame_number,
                t_meas_s,
                pos_m,
                yaw,
                accepted,
                obj.euler_xyz_rad,
            )
            out.append(sample)
            if self.on_pose is not None:
                self.on_pose(sample)
        return out
