"""The side panel and the initial camera as an operator sees them (issue 14 rows 3 and 9).

No traceback while no vehicle is known (``formation gcs --view-port`` before the fleet
appears); in a real headless Chromium, the fleet table fits the docked panel, shows each
vehicle's formation state in its own column and says how to resume a vehicle left in
HOLD by a failsafe with its link up; the initial camera frames the path (lab and paper scale).
Synthetic snapshots, no SITL.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import subprocess
import sys

import pytest
from browser_harness import chromium_page
from sitl_harness import free_port_block

from gcs.web.history import History
from gcs.web.panel import SidePanel, fleet_table
from gcs.web.scene import SceneConfig
from gcs.web.state import SnapshotSlot
from gcs.web.synthetic import synthetic_snapshot
from gcs.web.view import ViewConfig, WebView, initial_camera

FORMATION = [sys.executable, "-m", "formation_cli.main"]


def _failsafe_fifth(t_s: float = 10.0, link_ok: bool = True):
    snap = synthetic_snapshot(t_s)
    vehicles = list(snap.vehicles)
    vehicles[4] = dataclasses.replace(
        vehicles[4], mode="HOLD", failsafe=True, formation_state=3, link_ok=link_ok,
        battery_pct=100.0,
        path_error_m=-0.123, arc_error_m=-1.234, estimator_health=7 | 8,
    )  # fmt: skip
    return dataclasses.replace(snap, vehicles=tuple(vehicles))


def test_no_vehicle_yet_pushes_frames_without_an_error(caplog) -> None:
    slot = SnapshotSlot()
    view = WebView(slot, ViewConfig(port=0))
    clock = [0.0]
    panel = SidePanel(view.server, plot_rate_hz=2.0, wall=lambda: clock[0])
    history = History()
    try:
        with caplog.at_level(logging.ERROR):
            view.push(synthetic_snapshot(0.0, n_vehicles=0))  # the view's own panel too
            for k, n in enumerate((0, 0, 5)):  # the fleet appears in the third plot period
                clock[0] = 0.5 * k
                snap = synthetic_snapshot(0.5 * k, n_vehicles=n)
                history.update(snap)
                panel.update(snap, history)
                assert len(panel._plots) == (4 if n else 0)
        assert panel._plot_sysids == (1, 2, 3, 4, 5)
        assert not caplog.records
    finally:
        view.stop()


def test_the_ground_station_with_its_view_logs_no_traceback_before_the_fleet() -> None:
    base = free_port_block(2)
    done = subprocess.run(
        [*FORMATION, "gcs", "--port", str(base), "--vicon-port", str(base + 1),
         "--view-port", "0", "--duration", "4"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "web view frame failed" not in done.stderr


def test_the_table_names_the_state_and_the_way_to_resume() -> None:
    table = fleet_table(_failsafe_fifth(), History())
    row = re.search(r'<tr class="vehicle-row" data-sysid="5".*?</tr>', table).group()
    assert 'data-state="FAILSAFE"' in row and '<td class="state"' in row and ">fail<" in row
    assert '<td class="mode bad" title="failsafe: HOLD">HOLD!</td>' in row
    assert 'data-waiting="5"' in table and "press Start (all) or 'start' for vehicle 5" in table
    lost = fleet_table(_failsafe_fifth(link_ok=False), History())
    assert 'class="fleet-note"' not in lost  # the link is still down: nothing to resume yet
    assert 'class="fleet-note"' not in fleet_table(synthetic_snapshot(10.0), History())


def test_in_chromium_the_table_fits_the_panel_and_shows_state_and_resume_note() -> None:
    slot = SnapshotSlot()
    view = WebView(slot, ViewConfig(port=0)).start()
    try:
        slot.put(_failsafe_fifth())
        with chromium_page() as (page, console):
            page.goto(view.url)
            page.locator(".vehicle-row").nth(4).wait_for(timeout=30_000)
            page.locator(".fleet-note").wait_for(timeout=30_000)
            fit = page.evaluate(
                """() => { const t = document.querySelector('table.fleet');
                           const box = t.closest('.fleet-status').parentElement;
                           return [t.getBoundingClientRect().width, box.clientWidth]; }"""
            )
            states = page.eval_on_selector_all(
                ".vehicle-row td.state", "cells => cells.map(c => c.textContent)"
            )
            note = page.locator(".fleet-note").inner_text()
            assert console.errors == [], console.errors
    finally:
        view.stop()
    table_px, panel_px = fit
    assert table_px <= panel_px, fit  # no column clipped
    assert states == ["in", "in", "in", "in", "fail"]
    assert "vehicle 5" in note and "resume" in note


def _distance(a, b) -> float:
    return math.dist(a, b)


def test_the_initial_camera_frames_the_path() -> None:
    lab = ViewConfig(scene=SceneConfig())
    position, look = initial_camera(lab)
    assert _distance(position, look) < 6.5  # the old default stood 9.4 m away
    assert abs(look[0]) < 2.0 and abs(look[1]) < 0.1 and look[2] == pytest.approx(1.2)
    paper = ViewConfig(scene=SceneConfig(focus_m=(10.0, -70.0, 0.0), view_extent_m=265.0))
    position, look = initial_camera(paper)
    assert _distance(look, (10.0, -70.0, 0.0)) < 0.25 * 265.0  # near the path's centre
    assert 150.0 < _distance(position, look) < 260.0  # the 240 m ellipse in view
