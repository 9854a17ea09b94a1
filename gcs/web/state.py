"""What the web view shows, as one immutable snapshot per frame, and the slot that hands it over.

The ground station's loop owns its state (registry, trackers, fitter) and is not locked, so
the view never reads it directly. Instead the GCS thread builds a :class:`Snapshot` (plain
numbers and tuples, no references into the GCS) at the view's rate and puts it into a
:class:`SnapshotSlot`; the view thread takes the newest one once per frame. A reference
swap is atomic in Python, so neither side waits for the other.

:func:`snapshot_from_registry` builds a snapshot from a :class:`gcs.vehicles.VehicleRegistry`
(plus, when the GCS has them, the Vicon trackers and the ellipse fitter); the replay of a
.tlog uses the same function on a registry fed from the log.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect, ned_to_world, yaw_ned_to_heading_world
from firmware_model.schedule import Periodic

HEALTH_VISION_OK = dialect.FORMATION_ESTIMATOR_HEALTH_VISION_OK
HEALTH_FLOW_OK = dialect.FORMATION_ESTIMATOR_HEALTH_FLOW_OK
HEALTH_IMU_OK = dialect.FORMATION_ESTIMATOR_HEALTH_IMU_OK
HEALTH_DIVERGED = dialect.FORMATION_ESTIMATOR_HEALTH_DIVERGED
FORMATION_STATE_NAMES = {
    value: entry.name.removeprefix("FORMATION_STATE_")
    for value, entry in dialect.enums["FORMATION_STATE"].items()
    if not entry.name.endswith("ENUM_END")
}
UINT16_MAX = 65535
SENSOR_TO_HEALTH = (
    (dialect.MAV_SYS_STATUS_SENSOR_VISION_POSITION, HEALTH_VISION_OK),
    (dialect.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW, HEALTH_FLOW_OK),
    (dialect.MAV_SYS_STATUS_SENSOR_3D_GYRO, HEALTH_IMU_OK),
)
"""SYS_STATUS health bits -> FORMATION_ESTIMATOR_HEALTH bits (before FORMATION_STATUS flows)."""


def health_text(bits: int | None) -> str:
    """Estimator health bits as short words ("vision flow imu", "DIVERGED")."""
    if bits is None:
        return "-"
    if bits & HEALTH_DIVERGED:
        return "DIVERGED"
    words = [
        name
        for bit, name in (
            (HEALTH_VISION_OK, "vis"),
            (HEALTH_FLOW_OK, "flow"),
            (HEALTH_IMU_OK, "imu"),
        )
        if bits & bit
    ]
    return " ".join(words) if words else "none"


@dataclass(frozen=True)
class LinkView:
    """One direction of a vehicle's bridge link (cumulative counters, as reported)."""

    link_id: int
    direction: int
    """``FORMATION_LINK_DIRECTION``: 0 to the vehicle, 1 from it."""
    sent: int
    lost: int
    loss_rate: float
    latency_p99_ms: float


@dataclass(frozen=True)
class VehicleView:
    """One vehicle as the operator sees it."""

    sysid: int
    mode: str
    """The flight mode's name (HOLD, TAKEOFF, MISSION, RTL, LAND, FORMATION)."""
    armed: bool
    link_ok: bool
    position_m: tuple[float, float, float] | None
    """World (x east, y north, z up): the Vicon track when healthy, else LOCAL_POSITION_NED."""
    heading_rad: float | None
    """World heading, CCW from east."""
    position_source: str = "-"
    """"vicon", "telemetry" or "-"."""
    battery_pct: float | None = None
    battery_v: float | None = None
    estimator_health: int | None = None
    estimator_ok: bool | None = None
    """SYS_STATUS's AHRS health bit: the FC would arm."""
    formation_state: int | None = None
    path_error_m: float | None = None
    arc_error_m: float | None = None
    neighbour_error_m: float | None = None
    trigger_count: int | None = None
    broadcast_seq: int | None = None
    """``seq`` of the newest FORMATION_NEIGHBOUR_STATE the GCS heard from this vehicle."""
    ellipse_seq: int | None = None
    links: tuple[LinkView, ...] = ()
    heartbeat_age_s: float | None = None
    airborne: bool = False
    """HEARTBEAT.base_mode has AUTO_ENABLED (the FCs set it while airborne)."""
    failsafe: bool = False
    """HEARTBEAT.system_status is MAV_STATE_CRITICAL: a failsafe chose the mode."""

    @property
    def link_sent(self) -> int:
        return sum(x.sent for x in self.links)

    @property
    def link_lost(self) -> int:
        return sum(x.lost for x in self.links)

    @property
    def worst_loss_rate(self) -> float | None:
        """The highest loss rate of its reported link directions (None if none reported)."""
        rates = [x.loss_rate for x in self.links if math.isfinite(x.loss_rate)]
        return max(rates) if rates else None


@dataclass(frozen=True)
class Snapshot:
    """Everything the view draws in one frame."""

    gcs_time_s: float
    """GCS time (the mocap clock = SITL simulated time, or the wall fallback)."""
    built_wall_s: float
    """``time.time()`` when it was built (for latency measurements)."""
    source_wall_s: float
    """``time.time()`` at which the newest datum in it reached the GCS (<= built_wall_s)."""
    vehicles: tuple[VehicleView, ...]
    ellipse: Ellipse | None = None
    """The ellipse the GCS publishes (fit, or the mission until a fit is good)."""
    ellipse_source: str = "-"
    """Where it came from: "fitted", "from_mission" (``gcs.ellipse_fit.EllipseSource``)."""
    leader_sysid: int = 1
    clock_source: str = "-"
    note: str = ""
    """A line for the status bar (e.g. replay progress)."""
    positions_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """(N, 3) positions of the vehicles, NaN where unknown (same order as ``vehicles``)."""
    headings_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @functools.cached_property
    def _by_sysid(self) -> dict[int, VehicleView]:
        return {v.sysid: v for v in self.vehicles}

    def vehicle(self, sysid: int) -> VehicleView | None:
        return self._by_sysid.get(sysid)


def pack_positions(vehicles: tuple[VehicleView, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The (N, 3) positions and (N,) headings of ``vehicles``; NaN where unknown."""
    pos = np.full((len(vehicles), 3), np.nan)
    hdg = np.full(len(vehicles), np.nan)
    for i, v in enumerate(vehicles):
        if v.position_m is not None:
            pos[i] = v.position_m
        if v.heading_rad is not None:
            hdg[i] = v.heading_rad
    return pos, hdg


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _vehicle_view(v, now_s: float, timeout_s: float, tracker=None) -> VehicleView:
    """A :class:`VehicleView` of a registry ``VehicleState`` (and its Vicon tracker)."""
    position: tuple[float, float, float] | None = None
    heading: float | None = None
    source = "-"
    if tracker is not None:
        pos, yaw, healthy = tracker.position_at(now_s)
        if healthy:
            position = (float(pos[0]), float(pos[1]), float(pos[2]))
            heading, source = float(yaw), "vicon"
    last = v.last
    if position is None:
        lpn = last.get("LOCAL_POSITION_NED")
        if lpn is not None:
            x, y, z = ned_to_world(lpn.x, lpn.y, lpn.z)
            position, source = (float(x), float(y), float(z)), "telemetry"
            att = last.get("ATTITUDE")
            if att is not None:
                heading = float(yaw_ned_to_heading_world(att.yaw))
            elif math.hypot(lpn.vx, lpn.vy) > 0.05:  # the course: atan2(north, east)
                heading = math.atan2(lpn.vx, lpn.vy)
    kwargs: dict = {}
    sys_status = last.get("SYS_STATUS")
    if sys_status is not None:
        if sys_status.battery_remaining >= 0:
            kwargs["battery_pct"] = float(sys_status.battery_remaining)
        if sys_status.voltage_battery != UINT16_MAX:
            kwargs["battery_v"] = sys_status.voltage_battery / 1000.0
        health = sys_status.onboard_control_sensors_health
        kwargs["estimator_ok"] = bool(health & dialect.MAV_SYS_STATUS_AHRS)
        kwargs["estimator_health"] = sum(h for bit, h in SENSOR_TO_HEALTH if health & bit)
    status = last.get("FORMATION_STATUS")
    if status is not None:
        kwargs.update(
            estimator_health=int(status.estimator_health),
            formation_state=int(status.formation_state),
            path_error_m=_finite(status.path_error),
            arc_error_m=_finite(status.arc_error),
            neighbour_error_m=_finite(status.neighbour_est_error),
            trigger_count=int(status.trigger_count),
            ellipse_seq=int(status.ellipse_seq),
        )
    nb = last.get("FORMATION_NEIGHBOUR_STATE")
    if nb is not None:
        kwargs["broadcast_seq"] = int(nb.seq)
    links = tuple(
        LinkView(
            int(m.link_id),
            int(m.direction),
            int(m.sent),
            int(m.lost),
            float(m.loss_rate),
            float(m.latency_p99),
        )
        for _, m in sorted(v.link_stats.items())
    )
    return VehicleView(
        sysid=v.sysid,
        mode=v.mode_name,
        armed=v.armed,
        link_ok=v.link_ok(now_s, timeout_s),
        position_m=position,
        heading_rad=heading,
        position_source=source,
        links=links,
        heartbeat_age_s=now_s - v.link.last_heartbeat_s,
        airborne=bool(v.base_mode & dialect.MAV_MODE_FLAG_AUTO_ENABLED),
        failsafe=v.system_status == dialect.MAV_STATE_CRITICAL,
        **kwargs,
    )


def snapshot_from_registry(
    registry,
    now_s: float,
    *,
    trackers: Mapping[int, object] | None = None,
    ellipse: Ellipse | None = None,
    ellipse_source: str = "-",
    leader_sysid: int = 1,
    clock_source: str = "-",
    source_wall_s: float | None = None,
    wall: Callable[[], float] = time.time,
    note: str = "",
) -> Snapshot:
    """A snapshot of every autopilot-component vehicle of ``registry`` at GCS time ``now_s``.

    Call it in the thread that owns ``registry`` (and ``trackers``).
    """
    trackers = trackers or {}
    timeout = registry.link_timeout_s
    vehicles = tuple(
        _vehicle_view(v, now_s, timeout, trackers.get(v.sysid))
        for key, v in sorted(registry.vehicles.items())
        if key[1] == dialect.MAV_COMP_ID_AUTOPILOT1
    )
    built = wall()
    pos, hdg = pack_positions(vehicles)
    return Snapshot(
        gcs_time_s=now_s,
        built_wall_s=built,
        source_wall_s=built if source_wall_s is None else min(source_wall_s, built),
        vehicles=vehicles,
        ellipse=ellipse,
        ellipse_source=ellipse_source if ellipse is not None else "-",
        leader_sysid=leader_sysid,
        clock_source=clock_source,
        note=note,
        positions_m=pos,
        headings_rad=hdg,
    )


def snapshot_of_gcs(gcs, wall: Callable[[], float] = time.time) -> Snapshot:
    """A snapshot of a running :class:`gcs.app.GroundStation`; call it in the GCS thread."""
    now = gcs.now_s()
    trackers = gcs.vicon.receiver.trackers if gcs.vicon is not None else {}
    current = gcs.fitter.current_ellipse()
    return snapshot_from_registry(
        gcs.registry,
        now,
        trackers=trackers,
        ellipse=current.ellipse,
        ellipse_source=current.source.value,
        leader_sysid=gcs.config.leader_sysid,
        clock_source=gcs.timebase.source(gcs._wall()).value,
        source_wall_s=getattr(gcs, "last_input_time_s", None),
        wall=wall,
    )


class SnapshotSlot:
    """The newest snapshot, handed from one producer thread to the view (lock-free swap).

    ``wait_newer`` lets a consumer block until a snapshot newer than the one it has arrives.
    """

    def __init__(self) -> None:
        self._snapshot: Snapshot | None = None
        self._count = 0
        self._cond = threading.Condition()

    def put(self, snapshot: Snapshot) -> None:
        with self._cond:
            self._snapshot = snapshot
            self._count += 1
            self._cond.notify_all()

    def get(self) -> Snapshot | None:
        return self._snapshot

    @property
    def count(self) -> int:
        """Snapshots put so far."""
        return self._count

    def wait_newer(self, count: int, timeout_s: float) -> bool:
        """Wait until more than ``count`` snapshots were put; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._count <= count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True


class GcsSnapshotPublisher:
    """Hooked into the GCS loop (``GroundStation.after_poll``): builds a snapshot at most
    ``rate_hz`` times per wall second and puts it into ``slot``."""

    def __init__(
        self,
        slot: SnapshotSlot,
        rate_hz: float = 60.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"snapshot rate must be > 0 Hz, got {rate_hz}")
        self.slot = slot
        self.period_s = 1.0 / rate_hz
        self._clock = clock
        self._sampling = Periodic(rate_hz=rate_hz)
        self.cpu_s = 0.0
        self.built = 0

    def __call__(self, gcs) -> None:
        if not self._sampling.due(self._clock()):
            return
        cpu0 = time.thread_time()
        self.slot.put(snapshot_of_gcs(gcs))
        self.cpu_s += time.thread_time() - cpu0
        self.built += 1
