"""The web view's model, without a browser: snapshots from real MAVLink bytes, the history's
rates and trails, the slot geometry against the firmware's path functions, the panel's
table, the view's update loop and port, the .tlog replay, the demo's threshold check."""

from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time
import urllib.request

import numpy as np
import pytest

from firmware_model import geometry as fg
from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect, heading_world_to_yaw_ned, make_mav, world_to_ned
from gcs.operator.tlog import TlogWriter
from gcs.vehicles import VehicleRegistry
from gcs.web.geometry import ArcTable, lane_scale, slot_points
from gcs.web.history import History
from gcs.web.panel import fleet_table
from gcs.web.replay import TlogReplay
from gcs.web.scene import SceneConfig, link_rgb, topology_listeners
from gcs.web.state import SnapshotSlot, snapshot_from_registry
from gcs.web.synthetic import lab_slots, synthetic_snapshot
from gcs.web.view import ViewConfig, WebView

ADDR = ("127.0.0.1", 40000)
D = dialect


def _packets(sysid: int, t_s: float, x: float, y: float, triggers: int) -> list[bytes]:
    """One vehicle's telemetry at time t, encoded as the FC would."""
    mav = make_mav(sysid, 1)
    north, east, down = world_to_ned(x, y, 1.5)
    base = D.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | D.MAV_MODE_FLAG_SAFETY_ARMED
    msgs = [
        D.MAVLink_heartbeat_message(
            D.MAV_TYPE_QUADROTOR, 0, base, D.FORMATION_CUSTOM_MODE_FORMATION, 4, 3
        ),
        D.MAVLink_local_position_ned_message(int(t_s * 1e3), north, east, down, 0.0, 0.5, 0.0),
        D.MAVLink_attitude_message(
            int(t_s * 1e3), 0.0, 0.0, heading_world_to_yaw_ned(0.3), 0, 0, 0
        ),
        D.MAVLink_sys_status_message(
            D.MAV_SYS_STATUS_SENSOR_VISION_POSITION,
            0,
            D.MAV_SYS_STATUS_SENSOR_VISION_POSITION | D.MAV_SYS_STATUS_AHRS,
            0,
            16200,
            -1,
            87,
            0,
            0,
            0,
            0,
            0,
            0,
        ),
        D.MAVLink_formation_status_message(
            int(t_s * 1e3), 0.04, 0.0, -0.07, 0, 0, 0.5, 0, triggers, 0, 0.01, 5, 2, 20, 9
        ),
        D.MAVLink_formation_neighbour_state_message(
            int(t_s * 1e6), triggers, x, y, 0.5, 0.0, 0.0, 0.5, 1.0, triggers, 1, 0.0, 0.0
        ),
    ]
    out = [m.pack(mav) for m in msgs]
    bridge = make_mav(sysid, D.MAV_COMP_ID_UDP_BRIDGE)
    stats = D.MAVLink_formation_link_stats_message(
        int(t_s * 1e6),
        sysid - 1,
        sysid,
        0,
        1,
        100 * int(t_s),
        0,
        3 * int(t_s),
        0,
        0,
        0,
        4,
        8,
        12.5,
        0.03,
    )
    out.append(stats.pack(bridge))
    return out


def _registry_at(t_s: float, triggers: int = 10) -> VehicleRegistry:
    reg = VehicleRegistry()
    for sysid in (1, 2):
        for p in _packets(sysid, t_s, 0.5 * sysid, -1.0, triggers):
            reg.handle_datagram(p, (ADDR[0], ADDR[1] + sysid), t_s, t_s)
    return reg


def test_snapshot_from_mavlink_bytes_holds_what_the_panel_shows() -> None:
    snap = snapshot_from_registry(_registry_at(2.0), 2.0)
    assert [v.sysid for v in snap.vehicles] == [1, 2]
    v = snap.vehicle(2)
    assert v.mode == "FORMATION" and v.armed and v.link_ok
    assert v.position_m == pytest.approx((1.0, -1.0, 1.5))
    assert v.heading_rad == pytest.approx(0.3) and v.position_source == "telemetry"
    assert v.battery_pct == 87.0 and v.battery_v == pytest.approx(16.2)
    assert v.estimator_health == 5 and v.formation_state == 2 and v.estimator_ok
    assert v.path_error_m == pytest.approx(0.04) and v.arc_error_m == pytest.approx(-0.07)
    assert v.trigger_count == 10 and v.broadcast_seq == 10
    assert v.worst_loss_rate == pytest.approx(0.03) and v.link_sent == 200
    assert snap.positions_m.shape == (2, 3) and np.isfinite(snap.positions_m).all()
    table = fleet_table(snap, History())
    assert table.count('class="vehicle-row"') == 2
    assert (
        'data-sysid="2" data-mode="FORMATION" data-armed="1" data-link="1" data-ready="1"' in table
    )
    assert "vis imu" in table and "87%" in table and "+0.040" in table


def test_history_rates_trails_and_trigger_flashes() -> None:
    h = History(trail_s=2.0, trail_hz=10.0, plot_period_s=0.25, rate_window_s=5.0)
    fired_total = []
    for k in range(0, 121):  # 12 s at 10 Hz, two triggers per second, 3 % loss
        t = k / 10.0
        snap = synthetic_snapshot(t, 5)
        fired_total += h.update(snap)
    s = h.series[3]
    assert s.trigger_rate_hz == pytest.approx(1.5, abs=0.25)  # the synthetic 1.5 Hz
    assert s.link_loss_pct == pytest.approx(1.0, abs=0.3)
    assert len(h.trail_points(3)) == 20  # 2 s at 10 Hz
    assert h.series[1].trigger_rate_hz == 0.0  # the leader does not trigger
    assert 2 in fired_total and 1 not in fired_total
    t_axis, ys = h.plot_arrays([2, 3], 1)
    assert len(t_axis) == len(ys[0]) > 40 and np.isfinite(ys[1]).all()
    h.update(synthetic_snapshot(0.0, 5))  # the clock went back: a restart
    assert len(h.trail_points(3)) == 1


def test_plot_arrays_are_finite_for_uplot() -> None:
    """uPlot has no NaN: gaps hold the previous value, leading gaps the first, none -> 0."""
    h = History(plot_period_s=0.25)
    for k in range(8):
        snap = synthetic_snapshot(k / 4.0, 3)
        vehicles = []
        for v in snap.vehicles:
            if v.sysid == 2 and k in (0, 1, 5):
                v = dataclasses.replace(v, path_error_m=None)
            if v.sysid == 3:
                v = dataclasses.replace(v, path_error_m=None)
            vehicles.append(v)
        h.update(dataclasses.replace(snap, vehicles=tuple(vehicles)))
    _, (leader, f1, f2) = h.plot_arrays([1, 2, 3], 1)
    assert all(np.isfinite(y).all() for y in (leader, f1, f2))
    raw = [p[1] for p in h.series[2].plot]
    assert f1[0] == f1[1] == raw[2] and f1[5] == raw[4]
    assert (f2 == 0.0).all()


def test_slots_sit_on_their_lanes_at_their_arc_offsets() -> None:
    e = Ellipse(0.4, -0.3, 3.0, 2.0, 0.44, 1.5)
    path = e.to_path(-1)
    leader = fg.point_at_anomaly(path, 1.1, 1.0)
    slots = {2: (0.0, -0.5), 3: (0.5, -0.5), 4: (0.0, -1.0), 5: (0.5, -1.0)}
    where = slot_points(e, leader, slots, direction=-1)
    arc0, _, _ = fg.arc_coordinate(path, *leader)
    perimeter = path[fg.PATH_PERIMETER]
    for sysid, (lane, slot) in slots.items():
        x, y, z = where[sysid]
        gamma, *_ = fg.path_function(path, x, y)
        arc, _, _ = fg.arc_coordinate(path, x, y)
        assert gamma == pytest.approx(lane, abs=2e-3)
        assert fg.wrap_arc(arc - arc0, perimeter) == pytest.approx(slot, abs=2e-3)
        assert z == 1.5
    assert ArcTable(3.0, 2.0).perimeter_m == pytest.approx(perimeter, rel=1e-5)
    assert lane_scale(3.0, 2.0, 0.5) == pytest.approx(1 + 0.5 / math.sqrt(6.0))


def test_link_colours_and_the_paper_topology_listeners() -> None:
    assert link_rgb(0.0) != link_rgb(0.05) != link_rgb(0.5)
    assert link_rgb(None) == link_rgb(float("nan"))
    listeners = topology_listeners("paper")
    assert listeners[1] == (2, 3)  # b = (1, 1, 0, 0)
    assert listeners[2] == (3, 4) and listeners[3] == (2, 4, 5) and listeners[5] == (3,)


def _free_tcp_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_view_serves_on_the_configured_port_pushes_frames_and_frees_the_port() -> None:
    port = _free_tcp_port()
    slot = SnapshotSlot()
    view = WebView(slot, ViewConfig(port=port, rate_hz=30.0, scene=SceneConfig(slots=lab_slots())))
    try:
        assert view.port == port and view.viewer_url == f"http://127.0.0.1:{port}/"
        assert view.url == f"http://127.0.0.1:{port}/?token={view.access.token}"
        view.start()
        page = urllib.request.urlopen(view.url, timeout=10).read()
        assert b"<html" in page[:200].lower()
        stop = threading.Event()

        def feed() -> None:
            k = 0
            while not stop.is_set():
                slot.put(synthetic_snapshot(k / 60.0, 5))
                k += 1
                stop.wait(1 / 60.0)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        deadline = time.monotonic() + 10.0
        while view.stats.frames < 30 and time.monotonic() < deadline:
            slot.wait_newer(slot.count, 1.0)
        stop.set()
        feeder.join(2.0)
        assert view.stats.frames >= 30
        assert view.scene.vehicle_count == 5
        assert view.history.series[2].trail.size > 0
    finally:
        view.stop()
    probe = socket.socket()
    # free again: nothing listens (SO_REUSEADDR, as any server sets, ignores the TIME_WAIT
    # of the connections the view closed)
    probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    probe.bind(("127.0.0.1", port))
    probe.close()
    with pytest.raises(ValueError, match="view port must be 0-65535"):
        ViewConfig(port=70000)


def test_tlog_replay_rebuilds_the_fleet_and_fits_the_leaders_ellipse(tmp_path) -> None:
    path = tmp_path / "flight.tlog"
    writer = TlogWriter(path)
    t0 = 1_700_000_000.0
    for k in range(400):  # 40 s at 10 Hz, the leader on a 3 x 2 m ellipse
        t = k / 10.0
        th = 2 * math.pi * t / 31.7
        for sysid, (x, y) in ((1, (3 * math.cos(th), 2 * math.sin(th))), (2, (0.0, -1.0))):
            for p in _packets(sysid, t, x, y, k // 5):
                writer.write_datagram(p, t0 + t)
    writer.close()
    slot = SnapshotSlot()
    replay = TlogReplay(path, slot)
    assert replay.duration_s == pytest.approx(39.9)
    replay.advance_to(20.0)
    snap = replay.snapshot(20.0)
    assert [v.sysid for v in snap.vehicles] == [1, 2]
    assert snap.vehicle(2).position_m == pytest.approx((0.0, -1.0, 1.5))
    replay.advance_to(40.0)
    snap = replay.snapshot(40.0)
    e = snap.ellipse
    assert e is not None and snap.ellipse_source == "fitted"
    assert (e.semi_major_m, e.semi_minor_m) == pytest.approx((3.0, 2.0), abs=0.01)
    assert (e.center_x_m, e.center_y_m) == pytest.approx((0.0, 0.0), abs=0.01)
    assert "replay flight.tlog" in replay.snapshot(40.0).note
    with pytest.raises(ValueError, match="no MAVLink packets"):
        empty = tmp_path / "empty.tlog"
        empty.write_bytes(b"")
        TlogReplay(empty, slot)


def test_the_demo_checks_the_sitl_rows_with_the_scenario_thresholds() -> None:
    from sitl.batch.metrics import check_sitl_rows
    from sitl.scenario import load_scenario

    th = load_scenario("lab").thresholds
    good = {"id": 2, "samples": 100, "max_path_error_m": 0.05, "max_arc_error_m": 0.1,
            "neighbour_estimate_error_max_m": 0.02, "trigger_rate_hz": 2.0}  # fmt: skip
    assert check_sitl_rows([good], th, 30.0) == []
    bad = dict(good, id=3, max_arc_error_m=0.27, trigger_rate_hz=10.0)
    failures = check_sitl_rows([bad, dict(good, id=4, samples=0)], th, 30.0)
    assert failures == [
        "vehicle 3: arc error 0.270 m > 0.15 m",
        "vehicle 3: mean inter-event interval 0.100 s < 0.15 s",
        "vehicle 4: no truth samples (never in formation)",
    ]
