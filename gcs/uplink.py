"""The two uplink streams: FORMATION_ELLIPSE (20 Hz) and VISION_POSITION_ESTIMATE (40 Hz).

:class:`EllipseUplink` publishes, once per cycle of the GCS clock, the ellipse of the
:class:`~gcs.ellipse_fit.SlidingEllipseFitter` (fed with the leader's fused track) to every
target FC, each copy addressed to its FC and all with the cycle's ``seq``:

* ``FIT_VALID`` with the last good fit and its quality (``fit_rms``, ``arc_coverage``,
  ``n_points``; ``SHORT_ARC_RULE_ACTIVE`` when it is a centre-only short-arc fit);
* else ``FROM_MISSION`` with the mission ellipse (``fit_rms`` NaN);
* ``MOCAP_STALE`` added when the leader has not been seen for ``leader_stale_s``.

``time_usec`` is the capture time (mocap clock) of the newest leader pose the published
fit used; for the mission ellipse, the cycle's GCS time. The fit runs *after* the cycle's
packets are sent, so a packet carries the fit made at the previous cycle (50 ms old) and
the datagram-to-packet latency never includes a fit. Fits are also rationed to
``fit_cpu_share`` of wall time, so an overloaded GCS (e.g. a SITL at a high speed factor)
fits less often instead of falling behind the 20 Hz stream.

:class:`PoseForwarder` sends each vehicle its own fused mocap pose in local NED (north =
world y, east = world x, down = -world z, yaw = wrap(pi/2 - heading)), ``usec`` = the
capture time on the mocap clock (the SITL's simulated time). A vehicle whose address is
shared with another vehicle (behind a router) gets no pose: VISION_POSITION_ESTIMATE has
no target field, so it would reach the wrong FC.
"""

from __future__ import annotations

import math
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from firmware_model.mavlink import Message, dialect
from gcs.ellipse_fit import EllipseSource, FitMethod, FitResult, SlidingEllipseFitter
from gcs.metrics import RateMeter, SampleWindow
from gcs.tracking import PoseTracker

Msg = Message
Address = tuple[str, int]
SendTo = Callable[[int, Msg], bool]
"""Send a message to the vehicle with this system id; False if it cannot be reached."""

FIT_VALID = dialect.FORMATION_ELLIPSE_FLAGS_FIT_VALID
FROM_MISSION = dialect.FORMATION_ELLIPSE_FLAGS_FROM_MISSION
SHORT_ARC = dialect.FORMATION_ELLIPSE_FLAGS_SHORT_ARC_RULE_ACTIVE
MOCAP_STALE = dialect.FORMATION_ELLIPSE_FLAGS_MOCAP_STALE
FLAG_NAMES = {FIT_VALID: "FIT_VALID", FROM_MISSION: "FROM_MISSION", SHORT_ARC: "SHORT_ARC"}
FLAG_NAMES[MOCAP_STALE] = "MOCAP_STALE"
_UNKNOWN_COVARIANCE = [math.nan] + [0.0] * 20
"""VISION_POSITION_ESTIMATE covariance "unknown": NaN in the first element (MAVLink)."""


def flag_names(flags: int) -> str:
    """``FIT_VALID|MOCAP_STALE`` style text of a flags value."""
    return "|".join(n for bit, n in FLAG_NAMES.items() if flags & bit) or "0"


def euler_xyz_to_ned_rpy(euler_xyz_rad: Sequence[float]) -> tuple[float, float, float]:
    """Vicon attitude (world ENU, body x forward / y left / z up, ``R = Rx Ry Rz``) ->
    MAVLink roll, pitch, yaw (local NED, body FRD, ZYX Euler)."""
    # R = Rx Ry Rz; R_ned = T R diag(1, -1, -1) with T swapping x/y and negating z, so
    # R_ned[2] = (-r20, r21, r22), R_ned[0, 0] = r10 and R_ned[1, 0] = r00.
    rx, ry, rz = (float(v) for v in euler_xyz_rad)
    cx, sx, cy, sy = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    r00, r10 = cy * cz, cx * sz + sx * sy * cz
    r20, r21, r22 = sx * sz - cx * sy * cz, sx * cz + cx * sy * sz, cx * cy
    roll = math.atan2(r21, r22)
    pitch = math.asin(max(-1.0, min(1.0, r20)))
    yaw = math.atan2(r00, r10)
    return roll, pitch, yaw


@dataclass
class EllipseStats:
    """What the ellipse stream did."""

    cycles: int = 0
    packets: int = 0
    no_address: Counter[int] = field(default_factory=Counter)
    """Cycles in which a target FC had no known address (not discovered yet)."""
    no_ellipse: int = 0
    """Cycles with neither a fit nor a mission ellipse (nothing sent)."""
    flags: Counter[str] = field(default_factory=Counter)
    fits: int = 0
    fits_deferred: int = 0
    """Cycles whose fit was skipped to keep within ``fit_cpu_share``."""
    fits_coalesced: int = 0
    """Fit requests replaced by a newer one before the sockets were idle (overload)."""
    fit_wall_s: SampleWindow = field(default_factory=SampleWindow)
    latency_s: SampleWindow = field(default_factory=SampleWindow)
    """Wall time from the arrival of the triggering Vicon datagram to the last send."""
    rate_gcs: RateMeter = field(default_factory=RateMeter)
    """Cycles per second of GCS (mocap) time."""
    rate_wall: RateMeter = field(default_factory=RateMeter)
    first_fit_valid_s: float | None = None
    cycle_log: deque[tuple[int, float, float]] = field(default_factory=lambda: deque(maxlen=8192))
    """(seq, GCS time, wall time) of the recent cycles that sent a packet."""


class EllipseUplink:
    """FORMATION_ELLIPSE publication and the fit schedule (module docstring)."""

    def __init__(
        self,
        fitter: SlidingEllipseFitter,
        targets: Sequence[int],
        *,
        target_compid: int = 1,
        leader_stale_s: float = 0.5,
        fit_cpu_share: float = 0.5,
        mission_to: Sequence[int] = (),
        perf: Callable[[], float] = time.perf_counter,
    ) -> None:
        if not 0.0 < fit_cpu_share <= 1.0:
            raise ValueError(f"fit_cpu_share must be in (0, 1], got {fit_cpu_share}")
        self.fitter = fitter
        self.targets = tuple(targets)
        self.target_compid = target_compid
        self.leader_stale_s = leader_stale_s
        self.fit_cpu_share = fit_cpu_share
        self.mission_to = frozenset(mission_to)
        """FCs whose copy always carries the mission ellipse (e.g. the leader, so that it
        does not chase the fit of its own track)."""
        self._perf = perf
        self.seq = 0
        self.stats = EllipseStats()
        self.last_sent: dict | None = None
        self._good_pose_t_s: float | None = None
        self._good_result_id: int | None = None
        self._next_fit_perf_s = -math.inf

    def values(
        self, now_s: float, leader_seen_s: float | None, mission: bool = False
    ) -> dict | None:
        """The fields of this cycle's packet (without seq and target), or None; ``mission``:
        the mission ellipse whatever the fit."""
        fitter = self.fitter
        cur = fitter.current_ellipse()
        if mission and fitter.mission is not None:
            cur = cur._replace(ellipse=fitter.mission, source=EllipseSource.FROM_MISSION)
        if cur.source is EllipseSource.NONE or cur.ellipse is None:
            return None
        if cur.source is EllipseSource.FITTED and fitter.last_good is not None:
            good = fitter.last_good
            flags = FIT_VALID | (SHORT_ARC if good.method is FitMethod.CENTRE_ONLY else 0)
            rms, coverage, n = good.rms_residual_m, good.arc_coverage_rad, good.n_points
            t_usec_s = self._good_pose_t_s if self._good_pose_t_s is not None else good.t_s
        else:
            flags = FROM_MISSION
            last = fitter.last_result
            rms = math.nan
            coverage = last.arc_coverage_rad if last is not None else 0.0
            n = fitter.n_points
            t_usec_s = now_s
        if leader_seen_s is None or now_s - leader_seen_s > self.leader_stale_s:
            flags |= MOCAP_STALE
        return {
            "time_usec": max(0, round(t_usec_s * 1e6)),
            "ellipse": cur.ellipse,
            "fit_rms": rms,
            "arc_coverage": min(max(coverage, 0.0), 2.0 * math.pi),
            "n_points": min(int(n), 65535),
            "flags": flags,
        }

    def publish(
        self, now_s: float, leader_seen_s: float | None, send_to: SendTo, wall_s: float
    ) -> int:
        """One cycle: send the packet to every target; returns the number sent."""
        v = self.values(now_s, leader_seen_s)
        st = self.stats
        st.cycles += 1
        st.rate_gcs.mark(now_s)
        st.rate_wall.mark(wall_s)
        if v is None:
            st.no_ellipse += 1
            return 0
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        sent = 0
        mission_v = self.values(now_s, leader_seen_s, mission=True) if self.mission_to else v
        for sysid in self.targets:
            w = mission_v if sysid in self.mission_to and mission_v is not None else v
            msg = w["ellipse"].message(
                w["time_usec"],
                self.seq,
                sysid,
                self.target_compid,
                w["fit_rms"],
                w["arc_coverage"],
                w["n_points"],
                w["flags"],
            )
            if send_to(sysid, msg):
                sent += 1
            else:
                st.no_address[sysid] += 1
        st.packets += sent
        st.flags[flag_names(v["flags"])] += 1
        if v["flags"] & FIT_VALID and st.first_fit_valid_s is None:
            st.first_fit_valid_s = now_s
        self.last_sent = {"seq": self.seq, "gcs_time_s": now_s, **_wire_fields(v)}
        st.cycle_log.append((self.seq, now_s, wall_s))
        return sent

    def reset_rates(self) -> None:
        """Restart the rate meters (the GCS clock changed source or jumped back)."""
        self.stats.rate_gcs = RateMeter()
        self.stats.rate_wall = RateMeter()

    def maybe_fit(self, now_s: float) -> bool:
        """Run the fitter for the window ending at ``now_s`` unless over the CPU budget."""
        start = self._perf()
        if start < self._next_fit_perf_s:
            self.stats.fits_deferred += 1
            return False
        newest = self.fitter.newest_time_s
        result = self.fitter.fit(now_s)
        took = self._perf() - start
        self.stats.fits += 1
        self.stats.fit_wall_s.add(took)
        self._next_fit_perf_s = start + took / self.fit_cpu_share
        if result.valid:
            self._good_pose_t_s = newest
        return True

    def summary(self) -> dict:
        """JSON-ready statistics."""
        st = self.stats
        f = self.fitter
        last = f.last_result
        good = f.last_good
        return {
            "cycles": st.cycles,
            "packets": st.packets,
            "seq": self.seq,
            "rate_hz_gcs_time": st.rate_gcs.rate_hz,
            "rate_hz_wall_time": st.rate_wall.rate_hz,
            "no_address": {str(k): v for k, v in st.no_address.items()},
            "no_ellipse": st.no_ellipse,
            "flags": dict(st.flags),
            "latency_ms": st.latency_s.summary(1e3),
            "first_fit_valid_gcs_time_s": st.first_fit_valid_s,
            "last_sent": self.last_sent,
            "fit": {
                "fits": st.fits,
                "deferred_for_cpu": st.fits_deferred,
                "coalesced": st.fits_coalesced,
                "fit_time_ms": st.fit_wall_s.summary(1e3),
                "window_points": f.n_points,
                "reasons": dict(f.reason_counts),
                "rejected_points": dict(f.rejected_points),
                "last_result": None if last is None else _fit_dict(last),
                "last_good": None if good is None else _fit_dict(good),
            },
        }


def _wire_fields(values: dict) -> dict:
    """A packet's values with its ellipse as the FORMATION_ELLIPSE fields (for the status)."""
    e = values["ellipse"]
    return {
        "time_usec": values["time_usec"],
        "center_x": e.center_x_m,
        "center_y": e.center_y_m,
        "center_z": e.center_z_m,
        "semi_major": e.semi_major_m,
        "semi_minor": e.semi_minor_m,
        "rotation": e.rotation_rad,
        **{k: values[k] for k in ("fit_rms", "arc_coverage", "n_points", "flags")},
    }


def _fit_dict(r: FitResult) -> dict:
    e = r.ellipse
    return {
        "valid": r.valid,
        "reason": r.reason,
        "method": r.method.value,
        "center_m": [e.center_x_m, e.center_y_m, e.center_z_m],
        "semi_axes_m": [e.semi_major_m, e.semi_minor_m],
        "rotation_rad": e.rotation_rad,
        "rms_residual_m": r.rms_residual_m,
        "arc_coverage_rad": r.arc_coverage_rad,
        "n_points": r.n_points,
        "n_outliers": r.n_outliers,
        "gcs_time_s": r.t_s,
    }


@dataclass
class PoseStats:
    """What the pose stream did."""

    cycles: int = 0
    sent: Counter[int] = field(default_factory=Counter)
    unhealthy: Counter[int] = field(default_factory=Counter)
    """Cycles a vehicle's track was not healthy (no recent fix): nothing sent."""
    no_address: Counter[int] = field(default_factory=Counter)
    rate_gcs: dict[int, RateMeter] = field(default_factory=dict)


class PoseForwarder:
    """VISION_POSITION_ESTIMATE to each vehicle from its own track (module docstring)."""

    def __init__(self, trackers: Callable[[], Mapping[int, PoseTracker]]) -> None:
        self._trackers = trackers
        self._attitude: dict[int, tuple[float, float, float]] = {}
        self.stats = PoseStats()

    def note_attitude(self, sysid: int, euler_xyz_rad: Sequence[float]) -> None:
        """The newest accepted raw Vicon rotation of a body (for roll and pitch)."""
        self._attitude[sysid] = (float(euler_xyz_rad[0]), float(euler_xyz_rad[1]),
                                 float(euler_xyz_rad[2]))  # fmt: skip

    def message(self, sysid: int, now_s: float) -> Msg | None:
        """The pose message for ``sysid`` at GCS time ``now_s`` (None if not tracked)."""
        tracker = self._trackers().get(sysid)
        if tracker is None:
            return None
        pos, heading, healthy = tracker.position_at(now_s)
        if not healthy:
            return None
        roll, pitch, _ = euler_xyz_to_ned_rpy(self._attitude.get(sysid, (0.0, 0.0, 0.0)))
        yaw = math.remainder(math.pi / 2 - heading, 2 * math.pi)  # heading_world_to_yaw_ned
        return dialect.MAVLink_vision_position_estimate_message(
            max(0, round(now_s * 1e6)),
            float(pos[1]),  # north = world y
            float(pos[0]),  # east = world x
            -float(pos[2]),  # down = -world z
            roll,
            pitch,
            yaw,
            _UNKNOWN_COVARIANCE,
            (tracker.stats.initialisations - 1) % 256,
        )

    def reset_rates(self) -> None:
        """Restart the rate meters (the GCS clock changed source or jumped back)."""
        self.stats.rate_gcs = {}

    def forward(self, now_s: float, sysids: Sequence[int], send_to: SendTo) -> int:
        """One cycle: each vehicle's pose to it; returns the number sent."""
        st = self.stats
        st.cycles += 1
        sent = 0
        for sysid in sysids:
            msg = self.message(sysid, now_s)
            if msg is None:
                st.unhealthy[sysid] += 1
                continue
            if not send_to(sysid, msg):
                st.no_address[sysid] += 1
                continue
            st.sent[sysid] += 1
            st.rate_gcs.setdefault(sysid, RateMeter()).mark(now_s)
            sent += 1
        return sent

    def summary(self) -> dict:
        """JSON-ready statistics."""
        st = self.stats
        return {
            "cycles": st.cycles,
            "sent": {str(k): v for k, v in sorted(st.sent.items())},
            "rate_hz_gcs_time": {str(k): m.rate_hz for k, m in sorted(st.rate_gcs.items())},
            "unhealthy": {str(k): v for k, v in sorted(st.unhealthy.items())},
            "no_address": {str(k): v for k, v in sorted(st.no_address.items())},
        }
