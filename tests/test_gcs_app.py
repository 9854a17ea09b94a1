"""The ground station end to end over real UDP, without the SITL.

A ``GroundStation`` thread gets synthetic Vicon datagrams of five bodies (the leader fc1 on
the lab's 3 m x 2 m ellipse) at 120 Hz of mocap time, sent 10x faster than wall time, and
five fake vehicles heartbeat to its MAVLink port and record what it sends them. One
module-scoped run covers a lap (40 s of mocap time), then 5 s without the leader, then
malformed datagrams on both ports; the tests below check different parts of it.
"""

from __future__ import annotations

import ast
import math
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect, make_mav
from formation_sitl.testing.fake_fleet import FakeFleet
from formation_sitl.testing.gcs_process import GcsRunner, gcs_ports, running_gcs
from formation_sitl.testing.vicon_feed import RATE_HZ, feed_vicon, fleet_truth
from gcs.app import GcsConfig, GroundStation
from gcs.uplink import FIT_VALID, FROM_MISSION, MOCAP_STALE
from sitl.mocap.vicon import encode_object_stream

SPEED = 10.0
LAP_S = 40
GONE_S = 5
Msg = dialect.MAVLink_message


@dataclass
class LapRun:
    """What one module-scoped run recorded."""

    mav_port: int
    vicon_port: int
    fleet: FakeFleet
    gcs: GroundStation
    seq_before_mocap: int
    seq_after_lap: int
    seq_after_gone: int
    lap_wall_s: float
    status_lap: dict
    status_gone: dict
    status_end: dict
    cycles: list[tuple[int, float, float]]


def _telemetry(fleet: FakeFleet, t_s: float) -> None:
    """Once per mocap second: heartbeats and some telemetry from every fake vehicle."""
    for s in fleet.vehicles:
        fleet.heartbeat(s)
        fleet.send(
            s, dialect.MAVLink_local_position_ned_message(int(t_s * 1e3), 1.0, s, -1.5, 0, 0, 0)
        )
        fleet.send(
            s,
            dialect.MAVLink_formation_status_message(
                int(t_s * 1e3), 0.01, 0.0, 0.02, 0, 0, 0.5, 0, 3, 9, 0.01, 7, 2, 40, 12
            ),
        )


def _wait_processed(fleet: FakeFleet, gcs: GroundStation, datagrams: int) -> None:
    assert gcs.vicon is not None
    rx = gcs.vicon.receiver
    assert fleet.wait_for(lambda: rx.stats.datagrams >= datagrams, 30.0), rx.stats
    seq = gcs.uplink.seq
    assert fleet.wait_for(
        lambda: any(m.seq >= seq for m in fleet.messages(1, "FORMATION_ELLIPSE")), 10.0
    )


@pytest.fixture(scope="module")
def lap_run() -> LapRun:
    mav_port, vicon_port = gcs_ports()
    fleet = FakeFleet(mav_port)
    try:
        with running_gcs(GcsConfig(port=mav_port, vicon_port=vicon_port)) as gcs:
            fleet.heartbeat_all()
            assert fleet.wait_for(lambda: len(gcs.registry.vehicles) == 5, 10.0)
            seq0 = gcs.uplink.seq
            wall0 = time.monotonic()
            sent = feed_vicon(
                vicon_port,
                0,
                int(LAP_S * RATE_HZ),
                speed=SPEED,
                every_second=lambda t: _telemetry(fleet, t),
            )
            _wait_processed(fleet, gcs, sent)
            lap_wall = time.monotonic() - wall0
            fleet.send(3, dialect.MAVLink_timesync_message(0, 4242))  # the GCS is idle now
            assert fleet.wait_for(lambda: any(m.ts1 == 4242 for m in fleet.messages(3, "TIMESYNC")))
            status_lap, seq_lap = gcs.status(), gcs.uplink.seq
            sent += feed_vicon(
                vicon_port,
                int(LAP_S * RATE_HZ),
                int((LAP_S + GONE_S) * RATE_HZ),
                speed=SPEED,
                truth=lambda t: fleet_truth(t, with_leader=False),
                every_second=lambda t: _telemetry(fleet, t),
            )
            _wait_processed(fleet, gcs, sent)
            status_gone, seq_gone = gcs.status(), gcs.uplink.seq
            junk = _send_malformed(vicon_port, mav_port, fleet)
            start = int((LAP_S + GONE_S) * RATE_HZ)
            sent += junk + feed_vicon(
                vicon_port,
                start,
                start + int(RATE_HZ),
                speed=SPEED,
                truth=lambda t: fleet_truth(t, with_leader=False),
                every_second=lambda t: _telemetry(fleet, t),
            )
            _wait_processed(fleet, gcs, sent)
            status_end = gcs.status()
            cycles = list(gcs.uplink.stats.cycle_log)
    finally:
        fleet.close()
    return LapRun(
        mav_port,
        vicon_port,
        fleet,
        gcs,
        seq0,
        seq_lap,
        seq_gone,
        lap_wall,
        status_lap,
        status_gone,
        status_end,
        cycles,
    )


def _send_malformed(vicon_port: int, mav_port: int, fleet: FakeFleet) -> int:
    """Three bad Vicon datagrams (three reasons) and three bad MAVLink datagrams."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = encode_object_stream(5_000_000, [("fc2", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))])
    bad_id = bytearray(good)
    bad_id[5] = 7
    for data in (b"\x01\x02", good[:-3], bytes(bad_id)):
        sock.sendto(data, ("127.0.0.1", vicon_port))
    v2 = fleet.vehicles[2]
    hb = dialect.MAVLink_heartbeat_message(2, 0, 129, 4, 4, 3).pack(make_mav(2, 1))
    bad_crc = bytearray(hb)
    bad_crc[-2] ^= 0x55
    for data in (hb[:-5], bytes(bad_crc), struct.pack("<8d", *range(8))):
        v2.sock.sendto(data, ("127.0.0.1", mav_port))
    sock.close()
    return 3


def _ellipses(run: LapRun, sysid: int, lo_seq: int, hi_seq: int) -> list[Msg]:
    return [m for m in run.fleet.messages(sysid, "FORMATION_ELLIPSE") if lo_seq < m.seq <= hi_seq]


# ------------------------------------------------------------------------------- discovery


def test_vehicles_discovered_with_mode_and_telemetry(lap_run: LapRun) -> None:
    vehicles = lap_run.status_lap["vehicles"]
    assert [v["sysid"] for v in vehicles] == [1, 2, 3, 4, 5]
    for v in vehicles:
        assert (v["mode"], v["armed"], v["link_ok"]) == ("MISSION", True, True)
        assert v["address"] == f"127.0.0.1:{lap_run.fleet.vehicles[v['sysid']].port}"
        assert v["position_world_m"] == [float(v["sysid"]), 1.0, 1.5]
        assert v["formation_status"]["formation_state"] == 2
        assert v["heartbeats"] >= LAP_S
    assert lap_run.status_lap["mavlink"]["before_heartbeat"] == 0


def test_timesync_request_answered_with_the_mocap_clock(lap_run: LapRun) -> None:
    replies = [m for m in lap_run.fleet.messages(3, "TIMESYNC") if m.ts1 == 4242]
    assert len(replies) == 1
    # The newest frame (39.99 s) + the Vicon latency (7.5 ms) + at most one frame period
    newest = (LAP_S * RATE_HZ - 1) / RATE_HZ
    assert newest + 0.0075 <= replies[0].tc1 * 1e-9 <= newest + 0.0075 + 1 / RATE_HZ + 1e-9


def test_gcs_heartbeat_is_1_hz_of_mocap_time(lap_run: LapRun) -> None:
    hbs = [m for m in lap_run.fleet.messages(1, "HEARTBEAT") if m.get_srcSystem() == 255]
    assert all(m.type == dialect.MAV_TYPE_GCS and m.get_srcComponent() == 190 for m in hbs)
    # 45+ mocap seconds in about 5 wall seconds: 1 Hz of wall time would give about 5.
    assert LAP_S + GONE_S - 1 <= len(hbs) <= LAP_S + GONE_S + 4


# ---------------------------------------------------------------------------- ellipse stream


def test_ellipse_stream_is_20_hz_of_mocap_time_10x_faster_than_wall(lap_run: LapRun) -> None:
    lap = [c for c in lap_run.cycles if lap_run.seq_before_mocap < c[0] <= lap_run.seq_after_lap]
    per_second = Counter(math.floor(t + 1e-9) for _, t, _ in lap)
    assert [per_second[s] for s in range(LAP_S)] == [20] * LAP_S
    walls = [w for _, _, w in lap]
    assert walls[-1] - walls[0] < LAP_S / 3  # mocap ran at about 10x wall time
    assert lap_run.status_lap["ellipse"]["rate_hz_gcs_time"] == pytest.approx(20.0, abs=0.1)
    assert lap_run.status_lap["clock"]["source"] == "mocap"
    assert lap_run.status_lap["clock"]["ellipse_cycles_skipped"] == 0
    # Every FC got every cycle once, in order; the followers the same values, the leader
    # the mission ellipse (leader_flies_mission).
    by_fc = {
        s: _ellipses(lap_run, s, lap_run.seq_before_mocap, lap_run.seq_after_lap)
        for s in range(1, 6)
    }
    seqs = [m.seq for m in by_fc[1]]
    assert seqs == list(range(lap_run.seq_before_mocap + 1, lap_run.seq_after_lap + 1))
    for s, msgs in by_fc.items():
        assert [m.seq for m in msgs] == seqs
        assert all(m.target_system == s and m.target_component == 1 for m in msgs)
        if s > 2:
            assert [m.center_x for m in msgs] == [m.center_x for m in by_fc[2]]
    assert all(m.flags & FROM_MISSION and m.semi_major == 3.0 for m in by_fc[1])
    assert by_fc[2][-1].flags & FIT_VALID


def test_mission_first_then_a_fit_close_to_the_truth(lap_run: LapRun) -> None:
    msgs = _ellipses(lap_run, 2, 0, lap_run.seq_after_lap)
    flags = [m.flags & (FIT_VALID | FROM_MISSION) for m in msgs]
    assert all(f in (FIT_VALID, FROM_MISSION) for f in flags)  # exactly one of the two
    first_fit = flags.index(FIT_VALID)
    assert first_fit > 0 and all(f == FIT_VALID for f in flags[first_fit:])
    for m in msgs[:first_fit]:
        assert (m.center_x, m.center_y, m.semi_major, m.semi_minor, m.rotation) == (0, 0, 3, 2, 0)
        assert m.center_z == pytest.approx(1.5) and math.isnan(m.fit_rms)
    for m in msgs:  # never a garbage packet
        values = (m.center_x, m.center_y, m.center_z, m.semi_major, m.semi_minor, m.rotation)
        assert all(math.isfinite(v) for v in values) and m.semi_major >= m.semi_minor > 0
    last = msgs[-1]
    assert math.hypot(last.center_x, last.center_y) < 0.005
    assert abs(last.semi_major - 3.0) < 0.005 and abs(last.semi_minor - 2.0) < 0.005
    assert abs(math.degrees(last.rotation)) < 0.5
    assert last.center_z == pytest.approx(1.5, abs=0.005)
    assert 0 < last.fit_rms < 0.005 and last.arc_coverage > math.radians(350)
    assert last.n_points > 500
    fit = lap_run.status_lap["ellipse"]["fit"]
    assert fit["last_good"]["method"] == "geometric" and fit["reasons"]["ok"] > 0


# ------------------------------------------------------------------------------- pose stream


def test_vision_poses_at_40_hz_in_ned(lap_run: LapRun) -> None:
    for sysid in range(1, 6):
        poses = [
            m
            for m in lap_run.fleet.messages(sysid, "VISION_POSITION_ESTIMATE")
            if m.usec < LAP_S * 1e6
        ]
        usec = np.array([m.usec for m in poses])
        assert set(np.diff(usec).tolist()) == {25_000}  # one every 3 frames: 40 Hz
        per_second = Counter(int(u // 1_000_000) for u in usec)
        assert all(per_second[s] == 40 for s in range(1, LAP_S - 1))
        err, yaw_err = [], []
        for m in poses:
            pos, rot = fleet_truth(m.usec * 1e-6)[f"fc{sysid}"]
            err.append((m.x - pos[1], m.y - pos[0], m.z + pos[2]))  # N = y, E = x, D = -z
            yaw_ned = math.pi / 2 - rot[2]
            yaw_err.append(math.remainder(m.yaw - yaw_ned, 2 * math.pi))
        err_m = np.linalg.norm(np.array(err)[40:], axis=1)  # after the tracker settled
        assert float(np.sqrt(np.mean(err_m**2))) < 0.003 and float(err_m.max()) < 0.012
        assert float(np.max(np.abs(yaw_err[40:]))) < 0.03
        assert all(abs(m.roll) < 0.03 and abs(m.pitch) < 0.03 for m in poses)


# ---------------------------------------------------------------------- degenerate / robust


def test_vanishing_leader_keeps_the_last_good_fit(lap_run: LapRun) -> None:
    before = _ellipses(lap_run, 2, 0, lap_run.seq_after_lap)[-1]
    gone = _ellipses(lap_run, 2, lap_run.seq_after_lap, lap_run.seq_after_gone)
    assert len(gone) == pytest.approx(GONE_S * 20, abs=2)  # the stream never stops
    assert all(m.flags & FIT_VALID for m in gone)
    assert all(m.flags & MOCAP_STALE for m in gone[12:])  # 0.5 s staleness limit + a cycle
    keys = ("center_x", "center_y", "center_z", "semi_major", "semi_minor", "rotation")
    late = gone[30:]  # the fitter has given up on the window (newest point > 1 s old)
    assert all(getattr(m, k) == getattr(late[0], k) for m in late for k in keys)
    assert all(abs(getattr(late[0], k) - getattr(before, k)) < 1e-3 for k in keys)
    reasons = lap_run.status_gone["ellipse"]["fit"]["reasons"]
    assert reasons["stale"] > 0
    poses, poses_lap = lap_run.status_gone["poses"], lap_run.status_lap["poses"]
    assert poses["unhealthy"]["1"] > poses_lap["unhealthy"].get("1", 0)
    assert poses["unhealthy"].get("2") == poses_lap["unhealthy"].get("2")
    leader_poses = lap_run.fleet.messages(1, "VISION_POSITION_ESTIMATE")
    assert max(m.usec for m in leader_poses) < (LAP_S + 0.3) * 1e6  # no pose without a fix


def test_malformed_datagrams_are_counted_and_dropped(lap_run: LapRun) -> None:
    vicon = lap_run.status_end["vicon"]
    assert vicon["malformed"] == {"truncated_header": 1, "truncated_item": 1, "bad_item_id": 1}
    assert lap_run.status_gone["vicon"]["malformed_total"] == 0
    mav, mav_before = lap_run.status_end["mavlink"], lap_run.status_gone["mavlink"]
    bad = sum(mav[k] - mav_before[k] for k in ("crc_errors", "malformed", "truncated"))
    assert bad >= 3 and mav["crc_errors"] - mav_before["crc_errors"] == 1
    # ...and the GCS kept serving: new cycles went out and vehicle 2 is still heard.
    assert lap_run.status_end["ellipse"]["seq"] >= lap_run.seq_after_gone + 18
    v2 = next(v for v in lap_run.status_end["vehicles"] if v["sysid"] == 2)
    assert v2["link_ok"]


def test_clean_shutdown_leaves_the_ports_bindable(lap_run: LapRun) -> None:
    assert lap_run.gcs.vicon is not None and lap_run.gcs.vicon.sock.fileno() == -1
    for port in (lap_run.mav_port, lap_run.vicon_port):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", port))
        s.close()
    timing = lap_run.gcs.status()["timing"]
    assert timing["wall_s"] > 0 and 0 < timing["cpu_share"] < 2


# --------------------------------------------------------------------------- separate runs


OneVehicle = tuple[FakeFleet, GroundStation, int]


@pytest.fixture
def one_vehicle(
    gcs_ports: tuple[int, int],
    fake_fleet: Callable[..., FakeFleet],
    gcs_runner: GcsRunner,
) -> OneVehicle:
    """A fake vehicle 1 and a GCS serving it: (fleet, gcs, the GCS's Vicon port)."""
    mav_port, vicon_port = gcs_ports
    fleet = fake_fleet(mav_port, sysids=(1,))
    return fleet, gcs_runner(GcsConfig(port=mav_port, vicon_port=vicon_port)), vicon_port


def test_wall_clock_fallback_without_mocap_then_mocap_takes_over(one_vehicle: OneVehicle) -> None:
    fleet, gcs, vicon_port = one_vehicle
    fleet.heartbeat(1)
    assert fleet.wait_for(lambda: len(fleet.messages(1, "FORMATION_ELLIPSE")) >= 6)
    got = fleet.received(1, "FORMATION_ELLIPSE")
    assert all(r.msg.flags == FROM_MISSION | MOCAP_STALE for r in got)
    gaps = np.diff([r.wall_s for r in got[1:6]])
    assert float(np.median(gaps)) == pytest.approx(0.05, abs=0.02)  # 20 Hz of wall time
    assert gcs.status()["clock"]["source"] == "wall"
    assert fleet.wait_for(lambda: len(fleet.messages(1, "HEARTBEAT")) >= 1, 3.0)
    sent = feed_vicon(vicon_port, 0, int(RATE_HZ), speed=1.0)
    assert fleet.wait_for(lambda: gcs.vicon.receiver.stats.datagrams >= sent)
    clock = gcs.status()["clock"]
    assert clock["source"] == "mocap" and clock["to_mocap"] == 1


def test_frame_numbering_restart_is_followed(one_vehicle: OneVehicle) -> None:
    fleet, gcs, vicon_port = one_vehicle
    fleet.heartbeat(1)
    sent = feed_vicon(vicon_port, 0, 240, speed=SPEED, first_frame_number=10_000_000)
    sent += feed_vicon(vicon_port, 0, 360, speed=SPEED)  # Tracker restarted at 0
    assert fleet.wait_for(lambda: gcs.vicon.receiver.stats.datagrams >= sent)
    status = gcs.status()
    assert status["vicon"]["resyncs"] == 1
    assert status["clock"]["gcs_time_s"] == pytest.approx(359 / 120)
    assert status["clock"]["backward_jumps"] == 1
    # the pose of the last frames is sent after they are received: wait for it
    last_usec = 359 / 120 * 1e6

    def latest_pose_usec() -> float:
        poses = fleet.messages(1, "VISION_POSITION_ESTIMATE")
        return poses[-1].usec if poses else -1.0

    assert fleet.wait_for(lambda: abs(latest_pose_usec() - last_usec) <= 30_000)
    assert latest_pose_usec() == pytest.approx(last_usec, abs=30_000)


def test_leader_outside_formation_mode_does_not_feed_the_fit(one_vehicle: OneVehicle) -> None:
    fleet, gcs, vicon_port = one_vehicle
    fleet.heartbeat(1, custom_mode=dialect.FORMATION_CUSTOM_MODE_TAKEOFF)
    assert fleet.wait_for(lambda: gcs.registry.vehicle(1) is not None)
    sent = feed_vicon(vicon_port, 0, int(3 * RATE_HZ), speed=SPEED)
    assert fleet.wait_for(lambda: gcs.vicon.receiver.stats.datagrams >= sent)
    assert gcs.fitter.n_points == 0
    assert gcs.status()["ellipse"]["fit"]["reasons"]["window_empty"] > 0


def _formation_status(path_error_m: float) -> dialect.MAVLink_formation_status_message:
    return dialect.MAVLink_formation_status_message(
        0, path_error_m, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0, 0, 0.0, 0, 0, 0, 0
    )


def test_leader_off_its_path_does_not_feed_the_fit(one_vehicle: OneVehicle) -> None:
    """A leader that reports FORMATION_STATUS feeds the fit only once it is on its path."""
    fleet, gcs, vicon_port = one_vehicle
    fleet.heartbeat(1)
    assert fleet.wait_for(lambda: gcs.registry.vehicle(1) is not None)
    fleet.send(1, _formation_status(0.2))  # still converging onto its ellipse
    assert fleet.wait_for(lambda: "FORMATION_STATUS" in gcs.registry.vehicle(1).last)
    sent = feed_vicon(vicon_port, 0, int(2 * RATE_HZ), speed=SPEED)
    assert fleet.wait_for(lambda: gcs.vicon.receiver.stats.datagrams >= sent)
    assert gcs.fitter.n_points == 0
    fleet.send(1, _formation_status(-0.01))  # on it
    assert fleet.wait_for(lambda: gcs.registry.vehicle(1).last["FORMATION_STATUS"].path_error < 0)
    more = feed_vicon(vicon_port, int(2 * RATE_HZ), int(3 * RATE_HZ), speed=SPEED)
    assert fleet.wait_for(lambda: gcs.vicon.receiver.stats.datagrams >= sent + more)
    assert gcs.fitter.n_points > 0


def test_config_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="port must be a UDP port"):
        GcsConfig(port=0)
    with pytest.raises(ValueError, match="both 14550"):
        GcsConfig(vicon_port=14550)
    with pytest.raises(ValueError, match="leader_sysid 9 has no Vicon body"):
        GcsConfig(leader_sysid=9)
    with pytest.raises(ValueError, match="pose_rate_hz"):
        GcsConfig(pose_rate_hz=500.0)
    with pytest.raises(ValueError, match="bodies.b reuses sysid 1"):
        GcsConfig(bodies={"a": 1, "b": 1})
    with pytest.raises(ValueError, match="mission.semi_minor_m: must be >= 0.1"):
        GcsConfig(mission=Ellipse(0.0, 0.0, 3.0, 0.0))
    with pytest.raises(ValueError, match=r"mission.semi_major_m: must be <= 10000, got 1e\+300"):
        GcsConfig.from_mapping({"mission": {"semi_major_m": 1e300}})  # not just "finite"
    with pytest.raises(ValueError, match="mission.center_x_m: must be <= 10000"):
        GcsConfig.from_mapping({"mission": {"center_x_m": 2e4}})
    with pytest.raises(ValueError, match="colour: unknown key"):
        GcsConfig.from_mapping({"colour": "red"})
    with pytest.raises(ValueError, match="mission.radius"):
        GcsConfig.from_mapping({"mission": {"radius": 2}})
    cfg = GcsConfig.from_mapping(
        {"bodies": {"lead": 1, "f": 2}, "mission": {"semi_major_m": 4.0}, "pose_rate_hz": 30},
        port=15000,
    )
    assert cfg.target_sysids == (1, 2) and cfg.port == 15000 and cfg.mission.semi_major_m == 4
    assert GcsConfig(pose_rate_hz=0).pose_rate_hz == 0  # forwarding off
    modes = GcsConfig.from_mapping({"fit_leader_modes": ["mission", 8388608]}).fit_leader_modes
    assert modes == (dialect.FORMATION_CUSTOM_MODE_MISSION, dialect.FORMATION_CUSTOM_MODE_FORMATION)
    assert GcsConfig().fit_leader_modes == modes  # the default: the modes flying the formation
    with pytest.raises(ValueError, match="fit_leader_modes: 'STANDBY' is not a mode"):
        GcsConfig.from_mapping({"fit_leader_modes": ["STANDBY"]})


def test_bind_failure_names_the_socket_and_leaves_nothing_bound() -> None:
    mav_port, vicon_port = gcs_ports()
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", vicon_port))
    try:
        with pytest.raises(OSError, match=f"Vicon: cannot bind UDP 127.0.0.1:{vicon_port}"):
            GroundStation(GcsConfig(port=mav_port, vicon_port=vicon_port))
    finally:
        blocker.close()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", mav_port))  # the MAVLink socket was closed again
    s.close()


def test_gcs_never_imports_sitl() -> None:
    """The dependency rule (DESIGN.md 2): gcs may import firmware_model, never sitl."""
    root = Path(__file__).resolve().parents[1] / "gcs"
    for path in sorted(root.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            assert not any(n.split(".")[0] == "sitl" for n in names), path.name
