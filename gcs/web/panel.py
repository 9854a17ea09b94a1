"""The side panel: a per-vehicle status table and live uPlot plots.

The table is one HTML element (one message when anything in it changes, none otherwise);
each row carries ``data-sysid``, ``data-mode`` and ``data-armed`` so that tests and scripts
can read it from the page. The plots (path error, arc error, trigger rate, link loss; one
series per vehicle) are pushed at ``plot_rate_hz``, not every frame.
"""

from __future__ import annotations

import html
import math
import time

import numpy as np
import viser
import viser.uplot as uplot

from gcs.web.history import History
from gcs.web.scene import vehicle_rgb
from gcs.web.state import FORMATION_STATE_NAMES, Snapshot, VehicleView, health_text

PLOTS = (
    (1, "path error [m]"),
    (2, "arc error [m]"),
    (3, "trigger rate [Hz]"),
    (4, "link loss [%]"),
)
TABLE_STYLE = (
    "<style>.fleet-status{overflow-x:auto}.fleet{border-collapse:collapse}"
    ".fleet td,.fleet th{padding:1px 2px;font-size:10px;text-align:right;white-space:nowrap}"
    ".fleet th{font-weight:600}.fleet .bad{color:#c0392b}.fleet .ok{color:#1e8449}"
    ".fleet-note{font-size:10.5px;color:#c0392b;margin-top:2px}</style>"
)
STATE_SHORT = {"IDLE": "idle", "JOINING": "join", "IN_FORMATION": "in", "FAILSAFE": "fail"}
"""FORMATION_STATE as its cell shows it (the full name is ``data-state`` and the tooltip)."""
HEALTH_LETTERS = (("vis", "V"), ("flow", "F"), ("imu", "I"))
RESUMABLE_MODES = ("HOLD",)
"""Modes an airborne vehicle stays in after a failsafe (link loss) until the operator starts
it again (a failsafe is a reason, not a mode: it shows HOLD or LAND)."""


def _num(value: float | None, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return fmt.format(value)


def health_letters(words: str) -> str:
    """``vis flow imu`` as ``VFI`` (a narrow cell); ``DIVERGED`` as ``DIV``."""
    if words == "DIVERGED":
        return "DIV"
    if words in ("-", "none"):
        return words
    present = words.split()
    return "".join(letter for word, letter in HEALTH_LETTERS if word in present)


def vehicle_row(v: VehicleView, leader_sysid: int, trigger_rate_hz: float | None) -> str:
    """One table row (HTML) for a vehicle."""
    r, g, b = vehicle_rgb(v.sysid, leader_sysid)
    loss = v.worst_loss_rate
    p99 = max((x.latency_p99_ms for x in v.links if math.isfinite(x.latency_p99_ms)), default=None)
    state = (
        FORMATION_STATE_NAMES.get(v.formation_state, "-") if v.formation_state is not None else "-"
    )
    health = health_text(v.estimator_health)
    est_bad = "DIVERGED" in health or v.estimator_ok is False
    link = f"{_num(loss, '{:.1%}')} {_num(p99, '{:.0f}ms')}" if v.link_ok else "LOST"
    cells = [
        f'<td style="color:rgb({r},{g},{b});font-weight:700">{v.sysid}</td>',
        f'<td class="mode{" bad" if v.failsafe else ""}"'
        f' title="{"failsafe: " if v.failsafe else ""}{html.escape(v.mode)}">'
        f"{html.escape(v.mode)}{'!' if v.failsafe else ''}</td>",
        f'<td class="state" title="formation state {html.escape(state)}">'
        f"{html.escape(STATE_SHORT.get(state, state))}</td>",
        f'<td class="{"ok" if v.armed else ""}">{"yes" if v.armed else "-"}</td>',
        f"<td>{_num(v.battery_pct, '{:.0f}%')}</td>",
        f'<td class="{"bad" if est_bad else ""}" title="estimator: {html.escape(health)}">'
        f"{html.escape(health_letters(health))}</td>",
        f'<td class="{"" if v.link_ok else "bad"}">{link}</td>',
        f"<td>{_num(trigger_rate_hz, '{:.2f}')}</td>",
        f"<td>{_num(v.path_error_m, '{:+.3f}')}</td>",
        f"<td>{_num(v.arc_error_m, '{:+.3f}')}</td>",
    ]
    ready = int(bool(v.estimator_ok))
    return (
        f'<tr class="vehicle-row" data-sysid="{v.sysid}" data-mode="{html.escape(v.mode)}" '
        f'data-armed="{int(v.armed)}" data-link="{int(v.link_ok)}" data-ready="{ready}" '
        f'data-state="{html.escape(state)}">' + "".join(cells) + "</tr>"
    )


def resume_note(snap: Snapshot) -> str:
    """What the operator must do for vehicles left hovering in HOLD with their link up
    (the FC does not resume the formation by itself when the link comes back)."""
    views = [v for v in snap.vehicles if v.mode in RESUMABLE_MODES and v.airborne and v.link_ok]
    waiting = [v.sysid for v in views]
    if not waiting:
        return ""
    ids = ", ".join(str(k) for k in waiting)
    one = f"'start' for vehicle {waiting[0]}" if len(waiting) == 1 else "'start' per vehicle"
    return (
        f'<div class="fleet-note" data-waiting="{ids}">vehicle{"s" if len(waiting) > 1 else ""} '
        f"{ids}: link up, still in {'/'.join(sorted({v.mode for v in views}))}"
        f"; the FC does not resume by itself: press Start (all) or {one} to resume</div>"
    )


def fleet_table(snap: Snapshot, history: History) -> str:
    """The whole table (HTML), and the resume note under it."""
    head = (
        "<tr><th>id</th><th>mode</th><th>state</th><th>arm</th><th>batt</th>"
        '<th title="estimator health: V vision, F flow, I IMU">est</th>'
        "<th>loss p99</th><th>trig Hz</th><th>path m</th><th>arc m</th></tr>"
    )
    rows = []
    for v in snap.vehicles:
        s = history.series.get(v.sysid)
        rows.append(vehicle_row(v, snap.leader_sysid, s.trigger_rate_hz if s else None))
    return (
        TABLE_STYLE
        + f'<div class="fleet-status" data-vehicles="{len(snap.vehicles)}">'
        + '<table class="fleet">'
        + head
        + "".join(rows)
        + "</table>"
        + resume_note(snap)
        + "</div>"
    )


def status_line(snap: Snapshot) -> str:
    """Clock, ellipse source and the build stamp (the latency probe reads ``data-built``)."""
    e = snap.ellipse
    ell = (
        "-" if e is None else f"{snap.ellipse_source} a={e.semi_major_m:.2f} b={e.semi_minor_m:.2f}"
    )
    note = f" | {html.escape(snap.note)}" if snap.note else ""
    return (
        f'<div class="gcs-status" data-built="{snap.built_wall_s * 1000.0:.1f}" '
        f'data-source="{snap.source_wall_s * 1000.0:.1f}" data-t="{snap.gcs_time_s:.3f}" '
        f'style="font-size:11px">t = {snap.gcs_time_s:.1f} s ({html.escape(snap.clock_source)}) '
        f"| ellipse {html.escape(ell)}{note}</div>"
    )


class SidePanel:
    """Table, status line and plots in one folder of the control panel."""

    def __init__(
        self,
        server: viser.ViserServer,
        plot_rate_hz: float = 2.0,
        table_rate_hz: float = 5.0,
        wall=time.monotonic,
    ) -> None:
        self.server = server
        gui = server.gui
        self._wall = wall
        self.plot_period_s = 1.0 / plot_rate_hz
        self.table_period_s = 1.0 / table_rate_hz
        self._next_plot_wall = -math.inf
        self._next_table_wall = -math.inf
        with gui.add_folder("Fleet", expand_by_default=True):
            self.status = gui.add_html('<div class="gcs-status">waiting for the GCS</div>')
            self.table = gui.add_html('<div class="fleet-status" data-vehicles="0"></div>')
        self._plot_sysids: tuple[int, ...] | None = None
        self._plots: list[viser.GuiUplotHandle] = []
        self._plot_folder = gui.add_folder("Plots", expand_by_default=True)
        self._table_html = ""
        self._status_html = ""

    def _rebuild_plots(self, sysids: tuple[int, ...], leader_sysid: int) -> None:
        for handle in self._plots:
            handle.remove()
        self._plots = []
        self._plot_sysids = sysids
        if not sysids:  # no vehicle known yet: no plots (nothing to draw)
            return
        empty = tuple(np.zeros(0) for _ in range(len(sysids) + 1))
        series = [uplot.Series(label="t [s]")]
        for s in sysids:
            r, g, b = vehicle_rgb(s, leader_sysid)
            series.append(uplot.Series(label=str(s), stroke=f"rgb({r},{g},{b})", width=1.5))
        with self._plot_folder:
            for _, title in PLOTS:
                self._plots.append(
                    self.server.gui.add_uplot(
                        empty,
                        tuple(series),
                        title=title,
                        scales={"x": uplot.Scale(time=False, auto=True)},
                        legend=uplot.Legend(show=False),
                        aspect=2.0,
                    )
                )

    def update(self, snap: Snapshot, history: History) -> None:
        """Push what changed (call inside ``server.atomic()``)."""
        text = status_line(snap)
        if text != self._status_html:
            self.status.content = text
            self._status_html = text
        now = self._wall()
        if now >= self._next_table_wall:
            self._next_table_wall = now + self.table_period_s
            table = fleet_table(snap, history)
            if table != self._table_html:
                self.table.content = table
                self._table_html = table
        if now < self._next_plot_wall:
            return
        self._next_plot_wall = now + self.plot_period_s
        sysids = tuple(v.sysid for v in snap.vehicles)
        if len(sysids) > 12:  # plots of the first dozen only: a legible chart
            sysids = sysids[:12]
        if sysids != self._plot_sysids:
            self._rebuild_plots(sysids, snap.leader_sysid)
        if not self._plots:
            return
        for handle, (column, _) in zip(self._plots, PLOTS, strict=True):
            t, ys = history.plot_arrays(list(sysids), column)
            handle.data = (t, *ys)
