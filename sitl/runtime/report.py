"""The SITL's report: truth metrics by window, the loop's timing and the links' counters.

:class:`MetricWindows` holds the run's truth-metric windows: the fleet's own (each
follower from its formation start + ``metrics_after_s``) and, with ``--metrics-from``, a
second accumulating from that time; for each, the broadcasts of every follower delivered
when its window opened, so a follower's delivered rate is its window's. ``sitl_report``
is what ``formation sitl --metrics-json`` writes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.schedule import TOLERANCE_S, Anchor, Periodic
from sitl.links.medium import WifiMedium
from sitl.runtime.fleet import METRICS_PERIOD_S, Fleet
from sitl.runtime.truth_metrics import TruthMetrics

if TYPE_CHECKING:
    from sitl.runtime.loop import Sitl


class MetricWindows:
    """The truth-metric windows of one SITL run (module docstring)."""

    def __init__(
        self,
        fleet: Fleet,
        medium: WifiMedium,
        listeners: list[list[int]],
        *,
        first_sysid: int,
        from_s: float | None,
    ) -> None:
        self.medium = medium
        self.listeners = listeners
        self.first_sysid = first_sysid
        self.from_s = from_s
        self._windows: list[tuple[TruthMetrics, dict[int, int]]] = [(fleet.metrics, {})]
        self._from_window: TruthMetrics | None = None
        self._from_sampling = Periodic(period_s=METRICS_PERIOD_S, anchor=Anchor.FIRING)
        if from_s is not None:
            self._from_window = TruthMetrics(fleet.units, fleet.physics, fleet.truth_path, 0.0)
            self._windows.append((self._from_window, {}))

    @property
    def has_from_window(self) -> bool:
        return self._from_window is not None

    def advance(self, now_s: float) -> None:
        """The metrics-from window's samples, and the delivery counts when windows open."""
        window = self._from_window
        if (
            window is not None
            and self.from_s is not None
            and now_s + TOLERANCE_S >= self.from_s
            and self._from_sampling.due(now_s)
        ):
            window.sample_truth(now_s)  # the same sampler, with its own window
        for metrics, marks in self._windows:
            if len(marks) < len(metrics.sampled):  # (followers measured since the last tick)
                for sysid in metrics.sampled[len(marks) :]:
                    marks[sysid] = self.medium.broadcast_deliveries(sysid - self.first_sysid)

    def follower_rows(self, window: int) -> list[dict]:
        """Truth metrics of one window, with each follower's broadcast delivery next to its
        trigger rate: ``delivered_rate_hz`` is the mean rate at which one of its listeners
        receives its broadcasts, ``delivered_to_listeners_hz`` the sum over its listeners."""
        metrics, marks = self._windows[window]
        rows = metrics.follower_rows()
        for row in rows:
            index = row["id"] - self.first_sysid
            listeners = len(self.listeners[index])
            seconds = row["samples"] * METRICS_PERIOD_S
            delivered = self.medium.broadcast_deliveries(index) - marks.get(row["id"], 0)
            ok = seconds > 0 and row["id"] in marks
            row["listeners"] = listeners
            row["broadcasts_delivered"] = delivered if ok else None
            row["delivered_to_listeners_hz"] = delivered / seconds if ok else None
            row["delivered_rate_hz"] = delivered / seconds / listeners if ok and listeners else None
            trig = row.get("trigger_rate_hz")
            row["delivery_ratio"] = (
                row["delivered_rate_hz"] / trig if ok and listeners and trig else None
            )
        return rows


def sitl_report(sitl: Sitl) -> dict:
    """Truth metrics of the formation plus the loop's timing and link counters."""
    stats = sitl.clock.deadlines
    report = {
        "scenario": sitl.config.scenario.name,
        "speed": sitl.config.speed,
        "sim_time_s": sitl.clock.now_s,
        "truth_metrics": sitl.config.truth_metrics,
        "deadlines": {
            "ticks": stats.ticks,
            "missed": stats.missed,
            "max_late_s": stats.max_late_s,
            "slipped_s": stats.slipped_s,
            "max_early_s": stats.max_early_s,
            "achieved_speed": sitl.clock.achieved_speed,
        },
        "followers": sitl.windows.follower_rows(0),
        "estimators": sitl.fleet.metrics.estimate_rows(),
        "endpoints": [
            {
                "sysid": unit.endpoint.sysid,
                "malformed": unit.endpoint.stats.errors,
                "messages_in": unit.endpoint.stats.messages,
                "messages_out": unit.endpoint.stats.messages_out,
                "ellipse_packets": unit.endpoint.stats.ellipses,
                "ellipse_rate_hz": unit.endpoint.stats.ellipse_rate_hz,
                "dropped": dict(unit.endpoint.stats.dropped),
                "signing": unit.endpoint.signing.report(),
            }
            for unit in sitl.fleet.units
        ],
        "links": dict(
            _with_fleet_sysids(sitl.medium.report(sitl.clock.now_s), sitl.config.first_vehicle),
            api_bypass=sitl.config.api_bypass,
            seed_offset=sitl.config.scenario.links.seed_offset,
        ),
        "vicon": sitl.vicon.report() if sitl.vicon is not None else None,
        "api_ports": [
            {
                "sysid": sitl.config.first_sysid + index,
                "peers": len(api.peers),
                "not_mavlink": api.counters.not_mavlink,
                "peers_replaced": api.counters.peers_replaced,
                "peers_expired": api.counters.peers_expired,
            }
            for index, (api, _) in enumerate(sitl.links)
        ],
        "control": None
        if sitl.control is None
        else {"requests": sitl.control.requests, "errors": sitl.control.errors},
    }
    if sitl.windows.has_from_window:
        report["followers_from"] = {
            "from_s": sitl.config.metrics_from_s,
            "followers": sitl.windows.follower_rows(1),
        }
    return report


def _with_fleet_sysids(links: dict, first_vehicle: int) -> dict:
    """A medium's report (local vehicle numbers) in the whole fleet's sysids."""
    if first_vehicle == 0:
        return links
    for row in links["vehicles"]:
        row["sysid"] += first_vehicle
        row["listeners"] = [j + first_vehicle for j in row["listeners"]]
    links["partitions"] = [[i + first_vehicle, s, e] for i, s, e in links["partitions"]]
    return links
