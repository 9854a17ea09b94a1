"""The ground station's status report: what ``formation gcs --status-json`` writes.

``ground_station_status(gcs)``: its configuration, clock, vehicles, ellipse uplink, pose
forwarding, Vicon input, MAVLink counters and loop timing, as strict JSON (NaN and
infinities become null).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gcs.app import GroundStation


def ground_station_status(gcs: GroundStation) -> dict:
    """JSON-ready status: vehicles, uplink, fit, Vicon, clock, timing (NaN -> null)."""
    wall = gcs.wall_s()
    now = gcs.timebase.now(wall)
    vicon: dict[str, Any] = {}
    if gcs.vicon is not None:
        rx = gcs.vicon.receiver
        s = rx.stats
        vicon = {
            "datagrams": s.datagrams,
            "decoded": s.decoded,
            "frames": s.frames,
            "missed_frames": s.missed_frames,
            "stale_datagrams": s.stale_datagrams,
            "jumped_datagrams": s.jumped_datagrams,
            "resyncs": s.resyncs,
            "jumps": s.jumps,
            "malformed": dict(s.malformed),
            "malformed_total": s.malformed_total,
            "poses": s.poses,
            "duplicate_poses": s.duplicate_poses,
            "rejected_by_tracker": s.rejected_by_tracker,
            "unknown_bodies": dict(s.unknown_bodies),
            "last_frame_number": rx.last_frame_number,
            "trackers": {
                str(sysid): {**vars(t.stats), "healthy": t.healthy_at(now)}
                for sysid, t in sorted(rx.trackers.items())
            },
        }
    rx_stats = gcs.registry.stats
    link = gcs.link.counters if gcs.link is not None else None
    out = {
        "config": {
            "mavlink": f"{gcs.config.host}:{gcs.config.port}",
            "vicon": f"{gcs.config.vicon_host}:{gcs.config.vicon_port}",
            "bodies": dict(gcs.config.bodies),
            "leader_sysid": gcs.config.leader_sysid,
            "targets": list(gcs.config.target_sysids),
            "ellipse_rate_hz": gcs.config.ellipse_rate_hz,
            "pose_rate_hz": gcs.config.pose_rate_hz,
            "mission": None if gcs.config.mission is None else gcs.config.mission.to_dict(),
        },
        "clock": {
            "source": gcs.timebase.source(wall).value,
            "gcs_time_s": now,
            "speed_estimate": gcs.timebase.speed_estimate(),
            **vars(gcs.timebase.stats),
            "ellipse_cycles_skipped": gcs.ellipse_schedule.stats.skipped,
            "ellipse_reanchored": gcs.ellipse_schedule.stats.reanchored,
        },
        "vehicles": gcs.registry.summary(now),
        "ellipse": gcs.uplink.summary(),
        "poses": gcs.poses.summary(),
        "heartbeats_sent": gcs.heartbeats_sent,
        "vicon": vicon,
        "mavlink": {
            "datagrams": rx_stats.datagrams,
            "messages": rx_stats.messages,
            "crc_errors": rx_stats.crc_errors,
            "malformed": rx_stats.malformed,
            "truncated": rx_stats.truncated,
            "unknown_ids": rx_stats.unknown_ids,
            "signing": _signing(gcs),
            "before_heartbeat": rx_stats.before_heartbeat,
            "other_gcs": rx_stats.other_gcs,
            "wrong_source": rx_stats.wrong_source,
            "vehicles_refused": rx_stats.vehicles_refused,
            "vehicles_forgotten": rx_stats.vehicles_forgotten,
            "parsers": len(gcs.registry.parsers),
            "parsers_evicted": gcs.registry.parsers.evicted,
            "unhandled": dict(rx_stats.unhandled),
            "bad_by_peer": dict(gcs.registry.peer_bad),
            "sent": None if link is None else vars(link),
        },
        "timing": {
            **vars(gcs.stats),
            "cpu_share": gcs.stats.cpu_s / gcs.stats.wall_s if gcs.stats.wall_s else None,
        },
    }
    return _json_safe(out)


def _json_safe(value: Any) -> Any:
    """NaN/inf -> None, tuples -> lists, recursively (strict JSON)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _signing(gcs: GroundStation) -> dict:
    """The GCS's signing: the key's id (never the key) and its counts by cause."""
    state = gcs.registry.parsers.signing
    if state is None or not state.keyed or state.key is None:
        return {"key_id": None}
    return {"key_id": state.key.key_id_hex, "streams": state.streams, **state.counts.as_dict()}
