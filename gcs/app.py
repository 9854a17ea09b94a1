"""The ground-station process: configuration and the :class:`GroundStation` loop.

One thread, one selector over two UDP sockets (Vicon Object Stream, MAVLink). Every Vicon
datagram goes through the receiver and the trackers; a datagram that starts a new frame
advances the GCS clock (:class:`gcs.scheduler.TimeBase`) to the frame's capture time and
runs what is due on it, in this order: the FORMATION_ELLIPSE cycle (20 Hz), the pose
forwarding (40 Hz), the GCS HEARTBEAT (1 Hz). The fit for the next ellipse cycle runs once
the sockets are drained (or after ``MAX_FIT_DELAY_S`` of GCS time at the latest), so a
datagram never waits behind a fit unless the GCS is overloaded. Without mocap the clock
falls back to the wall clock and the loop wakes on the next due task. MAVLink datagrams
update the vehicle registry; TIMESYNC requests are answered.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import selectors
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from firmware_model.config import ConfigError, convert, converted, from_table, internal, table
from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import Message, dialect
from firmware_model.mavlink.signing import SigningKey
from firmware_model.schedule import Periodic
from gcs.ellipse_fit import SlidingEllipseFitter, SlidingFitterConfig
from gcs.mavlink_link import GCS_LINK_ID, Address, MavlinkLink, ground_signing
from gcs.operator.tlog import TlogWriter
from gcs.scheduler import ClockSource, TimeBase
from gcs.uplink import EllipseUplink, PoseForwarder
from gcs.vehicles import MODE_NAMES, VehicleRegistry
from gcs.vicon_client import ViconReceiverConfig, body_map_from_config
from gcs.vicon_socket import DEFAULT_BODIES, ViconArrival, ViconInput

log = logging.getLogger(__name__)

Msg = Message
FORMATION_FLIGHT_MODES = (
    dialect.FORMATION_CUSTOM_MODE_MISSION,
    dialect.FORMATION_CUSTOM_MODE_FORMATION,
)
"""The custom modes in which a vehicle flies the formation (MISSION on its orbit item, or
FORMATION)."""
MAX_SELECT_S = 0.05
"""Longest the loop sleeps before it looks at the stop event again."""
VICON_BATCH = 64
MAVLINK_BATCH = 8
"""Datagrams handled per wake-up; small for MAVLink so a Vicon frame never waits long."""
MAX_FIT_DELAY_S = 1.0
"""GCS time a requested fit may wait for idle sockets before it runs anyway."""


LAB_MISSION = Ellipse(0.0, 0.0, 3.0, 2.0, 0.0, center_z_m=1.5)
"""The mission ellipse by default: the lab's 3 m x 2 m ellipse, 1.5 m up (the FC's default
take-off altitude)."""


def mission_ellipse(values: Mapping[str, Any]) -> Ellipse:
    """The mission ellipse of a ``[mission]`` table (or ``--mission``): its keys on top of
    :data:`LAB_MISSION`, checked against the FC's envelope (ValueError naming the key)."""
    known = [f.name for f in fields(Ellipse)]
    for key in values:
        if key not in known:
            raise ConfigError(f"mission.{key}", f"unknown key (known: {', '.join(known)})")
    merged = {**LAB_MISSION.to_dict(), **values}
    try:
        return Ellipse.checked(**merged)
    except ConfigError as exc:
        raise exc.within("mission") from None


def _bodies(value: Any, key: str) -> dict[str, int]:
    """The ``bodies`` table: Vicon body name -> system id (checked by the receiver's rule)."""
    return body_map_from_config({"bodies": table(value, key)})


def _mission(value: Any, key: str) -> Ellipse | None:
    """``mission = false`` (none) or a table of the ellipse's fields."""
    if value is False:
        return None
    return mission_ellipse(table(value, key))


def _modes(value: Any, key: str) -> tuple[int, ...] | None:
    """``fit_leader_modes``: custom modes by name (MISSION, FORMATION, ...) or number, or
    "any"."""
    if value == "any":
        return None
    if isinstance(value, (list, tuple)):
        value = [_mode_number(v, key) if isinstance(v, str) else v for v in value]
    return convert(value, tuple[int, ...], key)


def _mode_number(name: str, key: str) -> int:
    number = getattr(dialect, f"FORMATION_CUSTOM_MODE_{name.upper()}", None)
    if not isinstance(number, int):
        raise ConfigError(key, f"{name!r} is not a mode ({', '.join(MODE_NAMES.values())})")
    return number


def _path(value: Any, key: str) -> Path:
    if not isinstance(value, (str, os.PathLike)):
        raise ConfigError(key, f"expected a file path, got {value!r}")
    return Path(value)


def _task(rate_hz: float) -> Periodic:
    """A task on the grid ``k / rate_hz`` of the GCS clock (from its zero)."""
    return Periodic(rate_hz=rate_hz, start_s=0.0)


def _check_port(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 65535:
        raise ValueError(f"{name} must be a UDP port 1-65535, got {value!r}")


def _check_rate(name: str, value: object, high: float, allow_zero: bool = False) -> None:
    if isinstance(value, (int, float)) and math.isfinite(value):  # noqa: SIM102 (narrowing)
        if 0 < value <= high or (allow_zero and value == 0):
            return
    zero = "0 (off) or " if allow_zero else ""
    raise ValueError(f"{name} must be {zero}in (0, {high:g}] Hz, got {value!r}")


@dataclass(frozen=True)
class GcsConfig:
    """Everything ``formation gcs`` needs (defaults: the SITL's lab set-up)."""

    host: str = "127.0.0.1"
    """Address the MAVLink socket binds to (0.0.0.0 for vehicles on a real WLAN)."""
    port: int = 14550
    vicon_host: str = "127.0.0.1"
    vicon_port: int = 51001
    bodies: Mapping[str, int] = converted(_bodies, default_factory=lambda: dict(DEFAULT_BODIES))
    """Vicon body name -> MAVLink system id."""
    leader_sysid: int = 1
    targets: tuple[int, ...] | None = None
    """FCs that get the ellipse and their pose; None: every system id of ``bodies``."""
    target_compid: int = dialect.MAV_COMP_ID_AUTOPILOT1
    ellipse_rate_hz: float = 20.0
    pose_rate_hz: float = 40.0
    """VISION_POSITION_ESTIMATE rate per vehicle (30-50 Hz per PX4's guidance); 0 = off."""
    heartbeat_rate_hz: float = 1.0
    mission: Ellipse | None = converted(_mission, default=LAB_MISSION)
    """Published (FROM_MISSION) until a good fit exists; inside the FC's envelope (a
    ``[mission]`` table of its fields on top of :data:`LAB_MISSION`, or false)."""
    mocap_rate_hz: float = 120.0
    mocap_timeout_wall_s: float = 0.5
    """Wall time without a Vicon frame after which the GCS clock falls back to the wall."""
    leader_stale_s: float = 0.5
    """GCS time without a leader pose after which packets carry MOCAP_STALE."""
    link_timeout_s: float = 3.0
    max_other_vehicles: int = 16
    """Vehicles outside the configured ones (body map and targets) the registry lists; they
    get nothing from the GCS (docs/gcs.md, "Vehicle registry")."""
    fit_leader_modes: tuple[int, ...] | None = converted(_modes, default=FORMATION_FLIGHT_MODES)
    """Leader custom modes in which its poses feed the fit; None = always (no MAVLink)."""
    fit_max_leader_path_error_m: float | None = 0.05
    """A leader that reports FORMATION_STATUS feeds the fit only while its path error is
    within this: its approach to the path is not part of the path (docs/gcs.md); None: off."""
    fit_cpu_share: float = 0.5
    """At most this fraction of wall time is spent fitting; further fits are deferred."""
    signing_key: SigningKey | None = internal(default=None)
    """Sign every packet with this key (MAVLink 2 signing; docs/protocol.md, "Signing") and
    verify signed packets; None: unsigned."""
    leader_flies_mission: bool = True
    """The leader's copy carries the mission ellipse (FROM_MISSION) in every cycle while the
    followers get the fit, so that the leader does not chase the fit of its own track (a
    feedback loop that drifts; docs/gcs.md, section 3). False, or no mission: every FC
    gets the same."""
    vicon: ViconReceiverConfig = internal(default_factory=ViconReceiverConfig)
    fitter: SlidingFitterConfig = internal(default_factory=SlidingFitterConfig)
    sysid: int = 255
    compid: int = dialect.MAV_COMP_ID_MISSIONPLANNER
    tlog_path: Path | None = converted(_path, default=None)
    """Record every MAVLink packet sent and received to this .tlog (None: no log)."""

    def __post_init__(self) -> None:
        _check_port("port", self.port)
        if self.mission is not None:
            if not isinstance(self.mission, Ellipse):
                raise ValueError(f"mission must be an Ellipse or None, got {self.mission!r}")
            object.__setattr__(self, "mission", mission_ellipse(self.mission.to_dict()))
        _check_port("vicon_port", self.vicon_port)
        if self.port == self.vicon_port:
            raise ValueError(f"port and vicon_port are both {self.port}")
        body_map = body_map_from_config(dict(self.bodies))
        object.__setattr__(self, "bodies", body_map)
        sysids = set(body_map.values())
        if self.leader_sysid not in sysids:
            raise ValueError(
                f"leader_sysid {self.leader_sysid} has no Vicon body (bodies: {body_map})"
            )
        if self.targets is not None:
            object.__setattr__(self, "targets", tuple(self.targets))
            for t in self.targets:
                if isinstance(t, bool) or not isinstance(t, int) or not 1 <= t <= 254:
                    raise ValueError(f"targets: {t!r} is not a system id 1-254")
        _check_rate("ellipse_rate_hz", self.ellipse_rate_hz, self.mocap_rate_hz)
        _check_rate("pose_rate_hz", self.pose_rate_hz, self.mocap_rate_hz, allow_zero=True)
        _check_rate("heartbeat_rate_hz", self.heartbeat_rate_hz, 10.0)
        _check_rate("mocap_rate_hz", self.mocap_rate_hz, 10_000.0)
        for name in ("mocap_timeout_wall_s", "leader_stale_s", "link_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        others = self.max_other_vehicles
        if isinstance(others, bool) or not isinstance(others, int) or not 0 <= others <= 1024:
            raise ValueError(f"max_other_vehicles must be an integer 0-1024, got {others!r}")
        if not 0 < self.fit_cpu_share <= 1:
            raise ValueError(f"fit_cpu_share must be in (0, 1], got {self.fit_cpu_share}")
        gate = self.fit_max_leader_path_error_m
        if gate is not None and not (isinstance(gate, (int, float)) and gate > 0):
            raise ValueError(f"fit_max_leader_path_error_m must be > 0 or None, got {gate!r}")
        if self.tlog_path is not None:
            object.__setattr__(self, "tlog_path", Path(self.tlog_path))
        if not 1 <= self.sysid <= 255:
            raise ValueError(f"sysid must be 1-255, got {self.sysid}")

    @property
    def target_sysids(self) -> tuple[int, ...]:
        """The FCs the uplink serves."""
        return self.targets if self.targets is not None else tuple(sorted(self.bodies.values()))

    @property
    def configured_sysids(self) -> tuple[int, ...]:
        """The vehicles this GCS knows of: every body's and every target's system id."""
        return tuple(sorted(set(self.bodies.values()) | set(self.target_sysids)))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], **overrides: Any) -> GcsConfig:
        """From a configuration table (``formation gcs --config``) with the command line's
        ``overrides`` (None: not given) on top; ConfigError naming the key."""
        table = {**data, **{k: v for k, v in overrides.items() if v is not None}}
        return from_table(cls, table)


@dataclass
class LoopStats:
    """The loop's own counters."""

    wakeups: int = 0
    vicon_datagrams: int = 0
    mavlink_datagrams: int = 0
    cpu_s: float = 0.0
    wall_s: float = 0.0


class GroundStation:
    """The GCS: sockets, vehicle registry, trackers, fitter and the uplink streams."""

    def __init__(self, config: GcsConfig | None = None, wall: Callable[[], float] | None = None):
        self.config = cfg = config if config is not None else GcsConfig()
        self._wall = wall if wall is not None else time.monotonic
        self.timebase = TimeBase(self._wall(), cfg.mocap_timeout_wall_s, 1.0 / cfg.mocap_rate_hz)
        self.registry = VehicleRegistry(
            cfg.sysid,
            self._formation_clock_ns,
            cfg.link_timeout_s,
            expected=[(s, cfg.target_compid) for s in cfg.configured_sysids],
            max_other_vehicles=cfg.max_other_vehicles,
        )
        mission = cfg.mission.normalised() if cfg.mission is not None else None
        self.fitter = SlidingEllipseFitter(cfg.fitter, mission)
        self.uplink = EllipseUplink(
            self.fitter,
            cfg.target_sysids,
            target_compid=cfg.target_compid,
            leader_stale_s=cfg.leader_stale_s,
            fit_cpu_share=cfg.fit_cpu_share,
            mission_to=(cfg.leader_sysid,) if cfg.leader_flies_mission and mission else (),
        )
        self.stats = LoopStats()
        self._leader_seen_s: float | None = None
        self._ellipse_task = _task(cfg.ellipse_rate_hz)
        self._pose_task = _task(cfg.pose_rate_hz) if cfg.pose_rate_hz > 0 else None
        self._heartbeat_task = _task(cfg.heartbeat_rate_hz)
        self.heartbeats_sent = 0
        self._fit_request_s: float | None = None
        self._fit_requested_since_s: float | None = None
        self.link: MavlinkLink | None = None
        self.vicon: ViconInput | None = None
        self.tlog: TlogWriter | None = None
        self.selector = selectors.DefaultSelector()
        try:
            if cfg.tlog_path is not None:
                self.tlog = TlogWriter(cfg.tlog_path)
            tap = self.tlog.write_datagram if self.tlog is not None else None
            signing = ground_signing(cfg.signing_key, GCS_LINK_ID)
            self.link = MavlinkLink(
                cfg.host, cfg.port, cfg.sysid, cfg.compid, tap=tap, signing=signing
            )
            self.registry.parsers.signing = signing
            self.vicon = ViconInput(
                cfg.vicon_host,
                cfg.vicon_port,
                cfg.bodies,
                cfg.vicon,
                cfg.mocap_rate_hz,
                wall=self._wall,
            )
        except OSError:
            self.close()
            raise
        self.poses = PoseForwarder(lambda: self.vicon.receiver.trackers if self.vicon else {})
        self.after_poll: Callable[[GroundStation], None] | None = None
        """Called in the loop's thread after every wake-up (the web view's snapshots)."""
        self.last_input_time_s: float | None = None
        """``time.time()`` of the last wake-up that received a datagram."""
        self.selector.register(self.vicon.sock, selectors.EVENT_READ, "vicon")
        self.selector.register(self.link.sock, selectors.EVENT_READ, "mavlink")

    # ------------------------------------------------------------------ clocks

    def now_s(self) -> float:
        """GCS time (mocap clock, or the wall-clock fallback)."""
        return self.timebase.now(self._wall())

    def wall_s(self) -> float:
        """The wall clock the GCS was given (monotonic seconds)."""
        return self._wall()

    @property
    def ellipse_schedule(self) -> Periodic:
        """The ellipse cycle's schedule on the GCS clock (its stats: skipped, reanchored)."""
        return self._ellipse_task

    def _formation_clock_ns(self) -> int:
        latency = self.config.vicon.latency_s
        return max(0, round(self.timebase.interpolated_now(self._wall(), latency) * 1e9))

    # ------------------------------------------------------------------ sending

    def _send_to(self, sysid: int, msg: Msg) -> bool:
        addr = self.registry.address_of(sysid, self.config.target_compid)
        if addr is None or self.link is None:
            return False
        return self.link.send(msg, addr)

    def _send_pose_to(self, sysid: int, msg: Msg) -> bool:
        addr = self.registry.address_of(sysid, self.config.target_compid)
        if addr is None or addr in self.registry.shared_addresses():
            return False
        return self.link is not None and self.link.send(msg, addr)

    def _send_heartbeat(self) -> None:
        """The GCS HEARTBEAT to the configured vehicles (never to unconfigured ones)."""
        if self.link is None:
            return
        hb = dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
        )
        packet = self.link.encode(hb)
        for addr in self.registry.addresses(expected_only=True):
            self.link.send_bytes(packet, addr)
        self.heartbeats_sent += 1

    # ------------------------------------------------------------------ inbound

    def _leader_feeds_fit(self) -> bool:
        modes = self.config.fit_leader_modes
        if modes is None:
            return True
        leader = self.registry.vehicle(self.config.leader_sysid, self.config.target_compid)
        if leader is None or leader.custom_mode not in modes:
            return False
        limit = self.config.fit_max_leader_path_error_m
        status = leader.last.get("FORMATION_STATUS")
        return limit is None or status is None or abs(status.path_error) <= limit

    def handle_vicon(self, arrival: ViconArrival) -> None:
        """One Vicon datagram (already through the receiver): fit input, clock, schedule."""
        self.stats.vicon_datagrams += 1
        if arrival.resynced:
            self.fitter.reset_window()
            self._leader_seen_s = None
        if arrival.new_frame_time_s is not None:
            tb = self.timebase.stats
            before = (tb.to_mocap, tb.backward_jumps)
            self.timebase.on_frame(arrival.new_frame_time_s, arrival.wall_s)
            if tb.to_mocap != before[0]:  # wall -> mocap: a new time scale, a new grid
                for task in self._tasks():
                    task.reset()
            if (tb.to_mocap, tb.backward_jumps) != before:
                self.uplink.reset_rates()
                self.poses.reset_rates()
        leader = self.config.leader_sysid
        for s in arrival.samples:
            if not s.accepted:
                continue
            self.poses.note_attitude(s.sysid, s.euler_xyz_rad)
            if s.sysid == leader:
                self._leader_seen_s = s.t_meas_s
                if self._leader_feeds_fit() and self.vicon is not None:
                    fused, _, _ = self.vicon.receiver.trackers[leader].position_at(s.t_meas_s)
                    self.fitter.add(s.t_meas_s, fused)
        if arrival.new_frame_time_s is not None:
            self.run_due(arrival.wall_s)

    def handle_mavlink(self, data: bytes, addr: Address) -> None:
        """One MAVLink datagram: registry update, replies."""
        self.stats.mavlink_datagrams += 1
        wall = self._wall()
        replies = self.registry.handle_datagram(data, addr, self.timebase.now(wall), wall)
        if self.link is not None:
            for msg, to in replies:
                self.link.send(msg, to)

    # ------------------------------------------------------------------ schedule

    def run_due(self, trigger_wall_s: float | None) -> None:
        """Run every task due at the current GCS time (latency measured from the trigger)."""
        wall = self._wall()
        now = self.timebase.now(wall)
        ellipse_due = self._ellipse_task.due(now)
        if ellipse_due:
            self.uplink.publish(now, self._leader_seen_s, self._send_to, wall)
            if trigger_wall_s is not None:
                self.uplink.stats.latency_s.add(self._wall() - trigger_wall_s)
        if self._pose_task is not None and self._pose_task.due(now):
            self.poses.forward(now, self.config.target_sysids, self._send_pose_to)
        if self._heartbeat_task.due(now):
            self._send_heartbeat()
            self.registry.prune(now)
        if ellipse_due:  # the fit for the next cycle, on the newest window, when idle
            if self._fit_request_s is not None:
                self.uplink.stats.fits_coalesced += 1
            self._fit_request_s = now
            if self._fit_requested_since_s is None:
                self._fit_requested_since_s = now

    def run_pending_fit(self, force: bool = False) -> bool:
        """Run the requested fit if the sockets are idle (or ``force``, or it waited too
        long); returns True if the fitter ran."""
        if self._fit_request_s is None:
            return False
        since = self._fit_requested_since_s
        waited = since is not None and self._fit_request_s - since >= MAX_FIT_DELAY_S
        if not (force or waited or not self.selector.select(0)):
            return False
        now, self._fit_request_s, self._fit_requested_since_s = self._fit_request_s, None, None
        return self.uplink.maybe_fit(now)

    def _tasks(self) -> list[Periodic]:
        tasks = [self._ellipse_task, self._heartbeat_task]
        return tasks if self._pose_task is None else [*tasks, self._pose_task]

    def _timeout_s(self, wall_s: float) -> float:
        tb = self.timebase
        if tb.source(wall_s) is ClockSource.MOCAP:
            return min(MAX_SELECT_S, max(0.0, tb.wall_until_fallback(wall_s)))
        now = tb.now(wall_s)
        tasks = [self._ellipse_task, self._heartbeat_task]
        nxt = min(t.next_time_s(now) for t in tasks)
        return min(MAX_SELECT_S, max(0.0, nxt - now))

    def poll(self, timeout_s: float | None = None) -> None:
        """One wake-up of the loop: wait (at most ``timeout_s``), handle what arrived."""
        wall = self._wall()
        timeout = self._timeout_s(wall) if timeout_s is None else timeout_s
        events = self.selector.select(timeout)
        self.stats.wakeups += 1
        if events:
            self.last_input_time_s = time.time()
        for key, _ in sorted(events, key=lambda e: e[0].data != "vicon"):
            if key.data == "vicon" and self.vicon is not None:
                for _ in range(VICON_BATCH):
                    arrival = self.vicon.read_one()
                    if arrival is None:
                        break
                    self.handle_vicon(arrival)
            elif key.data == "mavlink" and self.link is not None:
                for data, addr in self.link.receive(MAVLINK_BATCH):
                    self.handle_mavlink(data, addr)
        if self.timebase.source(self._wall()) is ClockSource.WALL:
            self.run_due(None)
        self.run_pending_fit()
        if self.after_poll is not None:
            self.after_poll(self)

    def run(self, stop_event: threading.Event, duration_s: float | None = None) -> None:
        """Serve until ``stop_event`` is set or ``duration_s`` of wall time has passed."""
        wall0, cpu0 = self._wall(), time.thread_time()
        try:
            while not stop_event.is_set():
                self.poll()
                if duration_s is not None and self._wall() - wall0 >= duration_s:
                    break
        finally:
            self.stats.cpu_s += time.thread_time() - cpu0
            self.stats.wall_s += self._wall() - wall0

    def close(self) -> None:
        """Close both sockets and the .tlog (idempotent); the ports are free afterwards."""
        for sock_owner in (self.vicon, self.link):
            if sock_owner is None:
                continue
            with contextlib.suppress(KeyError, ValueError):
                self.selector.unregister(sock_owner.sock)
            sock_owner.close()
        self.selector.close()
        if self.tlog is not None:
            self.tlog.close()

    # ------------------------------------------------------------------ report

    def status(self) -> dict:
        """JSON-ready status (``gcs.status.ground_station_status``)."""
        from gcs.status import ground_station_status

        return ground_station_status(self)
