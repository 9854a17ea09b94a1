"""MAVProxy 1.8.75 doing standard things against one ``formation sitl --scenario lab``
subprocess (real time), vehicle 2: mode names with the pymavlink mode map, the parameter
download at connect (MAVFTP ``@PARAM/param.pck``) and how long it takes, the integer
parameter display (pinned: a MAVProxy fix must be noticed), and ``wp load`` of a plain
global-frame waypoint file, flown. Each test starts MAVProxy with its own temporary HOME
(the mode map lives in ``~/.pymavlink``). Missing MAVProxy is a failure, not a skip.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import pytest
from mav_client import MavClient
from sitl_harness import SitlHandle, running_sitl
from test_mavproxy import SYSID, MavProxy, require_mavproxy

from firmware_model.fc.fc_params import all_params
from firmware_model.mavlink import dialect

SIDE_SYSID = 250
DETECT_TIMEOUT_S = 60.0
MODE_MAP = (
    '{"2": {"50593792": "HOLD", "33816576": "TAKEOFF", "67371008": "MISSION", '
    '"84148224": "RTL", "100925440": "LAND", "8388608": "FORMATION"}}'
)
"""~/.pymavlink/custom_mode_map.json for MAV_TYPE_QUADROTOR (2): docs/connecting.md 5."""
MODE_NAMES = {"HOLD", "TAKEOFF", "MISSION", "RTL", "LAND", "FORMATION"}


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    with running_sitl(tmp_path_factory.mktemp("mavproxy"), "--scenario", "lab") as handle:
        yield handle


def mapped_home(tmp_path: Path) -> Path:
    (tmp_path / ".pymavlink").mkdir(exist_ok=True)
    (tmp_path / ".pymavlink" / "custom_mode_map.json").write_text(MODE_MAP)
    return tmp_path


def test_mavproxy_names_the_modes_with_the_mode_map(sitl: SitlHandle, tmp_path: Path) -> None:
    require_mavproxy()
    proxy = MavProxy(sitl.api_port(SYSID), mapped_home(tmp_path))
    try:
        proxy.expect(rf"Detected vehicle {SYSID}:1", DETECT_TIMEOUT_S)
        proxy.send("mode")
        listed = proxy.expect(r"Available modes:\s+(.*)").group(1)
        assert set(re.split(r",\s*", listed.strip())) == MODE_NAMES, listed
        proxy.send("status HEARTBEAT")
        proxy.expect(rf"custom_mode : {dialect.FORMATION_CUSTOM_MODE_HOLD}\b")
        proxy.send("mode MISSION")  # disarmed on the ground: refused with the reason
        proxy.expect(r"DO_SET_MODE: DENIED")
        proxy.expect(r"not armed", 5.0)
        proxy.send("mode HOLD")  # (1, 50593792, 0): the mode it is in
        proxy.expect(r"DO_SET_MODE: ACCEPTED")
    finally:
        proxy.close()


PARAM_FETCH_LIMIT_S = 2.0
"""The issue's bound: the whole parameter list within 2 s of MAVProxy seeing the vehicle."""


def test_mavproxy_fetches_every_parameter_within_2_s(sitl: SitlHandle, tmp_path: Path) -> None:
    """MAVFTP ``@PARAM/param.pck`` at connect. MAVProxy routes FTP replies by the session id
    it chose (``mavproxy_ftp._packet_worker``): replies in another session are dropped and
    it falls back to PARAM_REQUEST_LIST after ~11 s of retries."""
    require_mavproxy()
    count = len(all_params())
    proxy = MavProxy(sitl.api_port(SYSID), mapped_home(tmp_path), param_ftp=True)
    try:
        proxy.expect(rf"Detected vehicle {SYSID}:1", DETECT_TIMEOUT_S)
        detected_s = time.monotonic()
        got = proxy.expect(r"Received (\d+) parameters", 30.0)  # (by MAVFTP: "... (ftp)")
        fetch_s = time.monotonic() - detected_s
        assert int(got.group(1)) == count
        assert fetch_s < PARAM_FETCH_LIMIT_S, (
            f"parameters {fetch_s:.2f} s after detection "
            f"({time.monotonic() - proxy.started_s:.2f} s after start):\n"
            + "\n".join(proxy.output[-30:])
        )
        proxy.send("param show TKO_ALT")
        proxy.expect(r"TKO_ALT\s+1\.5\b")
    finally:
        proxy.close()


def test_mavproxy_shows_byte_wise_integers_as_tiny_floats(sitl: SitlHandle, tmp_path: Path) -> None:
    """Pinned (design note 3.4): MAVProxy 1.8.75 decodes a GENERIC autopilot's INT32 PARAM_VALUE
    C-cast, so FS_ACTION = 1, sent byte-wise, shows as 1 * 2^-149. When this fails, MAVProxy
    has learnt byte-wise decoding: update docs/connecting.md section 5."""
    require_mavproxy()
    count = len(all_params())
    proxy = MavProxy(sitl.api_port(SYSID), mapped_home(tmp_path))  # PARAM_REQUEST_LIST path
    try:
        proxy.expect(rf"Detected vehicle {SYSID}:1", DETECT_TIMEOUT_S)
        proxy.send("param fetch")
        proxy.expect(rf"Received {count} parameters", 30.0)
        proxy.send("param show FS_ACTION")
        proxy.expect(r"FS_ACTION\s+1\.401298464324817e-45")
        proxy.send("param show TKO_ALT")  # floats are right
        proxy.expect(r"TKO_ALT\s+1\.5\b")
    finally:
        proxy.close()


MISSION_ALT_M = 1.5
WAYPOINT_OFFSETS_NE_M = ((1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
EARTH_RADIUS_M = 6371000.0
ACCEPTANCE_M = 0.3  # WPN_ACC_RAD's default


def wpl_line(seq: int, command: int, lat: float, lon: float, alt: float) -> str:
    """A QGC WPL 110 row in GLOBAL_RELATIVE_ALT (3): seq current frame command p1-p4 x y z auto."""
    return f"{seq}\t0\t3\t{command}\t0\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t{alt}\t1"


def test_mavproxy_wp_load_of_a_plain_waypoint_file_is_flown(
    sitl: SitlHandle, tmp_path: Path
) -> None:
    require_mavproxy()
    side = MavClient(sitl.api_port(SYSID), sysid=SIDE_SYSID)
    proxy = MavProxy(sitl.api_port(SYSID), mapped_home(tmp_path))
    try:
        side.heartbeat()
        start = side.wait("GLOBAL_POSITION_INT", 10.0)
        lat0, lon0 = start.lat / 1e7, start.lon / 1e7
        cos_lat = math.cos(math.radians(lat0))
        degrees_per_m = math.degrees(1.0 / EARTH_RADIUS_M)
        points = [
            (lat0 + n * degrees_per_m, lon0 + e * degrees_per_m / cos_lat)
            for n, e in WAYPOINT_OFFSETS_NE_M
        ]
        rows = [wpl_line(k, 16, lat, lon, MISSION_ALT_M) for k, (lat, lon) in enumerate(points)]
        rows.append(wpl_line(len(rows), 21, *points[-1], 0.0))  # land at the last waypoint
        path = tmp_path / "square.waypoints"  # (no home row: MAVProxy sends line 0 as seq 0)
        path.write_text("QGC WPL 110\n" + "\n".join(rows) + "\n")

        proxy.expect(rf"Detected vehicle {SYSID}:1", DETECT_TIMEOUT_S)
        proxy.send(f"wp load {path}")
        proxy.expect(r"Loaded 4 waypoints from")
        proxy.expect(r"Sent all 4 waypoints", 10.0)
        proxy.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 10.0)
        side.send(dialect.MAVLink_mission_request_list_message(SYSID, 1, 0))
        assert side.wait("MISSION_COUNT", 5.0).count == 4
        for seq, (lat, lon) in enumerate([*points, points[-1]]):
            side.send(dialect.MAVLink_mission_request_int_message(SYSID, 1, seq, 0))
            item = side.wait("MISSION_ITEM_INT", 5.0, lambda m, s=seq: m.seq == s)
            assert item.frame == dialect.MAV_FRAME_GLOBAL_RELATIVE_ALT
            assert (item.x, item.y) == (round(lat * 1e7), round(lon * 1e7))
        side.send(dialect.MAVLink_mission_ack_message(SYSID, 1, 0, 0))

        proxy.send("arm throttle")
        proxy.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 20.0)
        proxy.send("mode MISSION")  # (1, 67371008, 0): an implicit takeoff, then the items
        proxy.expect(r"DO_SET_MODE: ACCEPTED")
        reached = []
        closest_m = [math.inf] * len(points)
        deadline = time.monotonic() + 120.0
        while len(reached) < 4:
            assert time.monotonic() < deadline, f"reached only {reached}"
            side.heartbeat()
            side.pump(0.2)
            for msg in side.inbox:
                if msg.get_type() == "MISSION_ITEM_REACHED" and msg.seq not in reached:
                    reached.append(msg.seq)
                if msg.get_type() == "GLOBAL_POSITION_INT":
                    for k, (lat, lon) in enumerate(points):
                        north = math.radians(msg.lat / 1e7 - lat) * EARTH_RADIUS_M
                        east = math.radians(msg.lon / 1e7 - lon) * EARTH_RADIUS_M * cos_lat
                        up = msg.relative_alt / 1e3 - MISSION_ALT_M
                        closest_m[k] = min(closest_m[k], math.sqrt(north**2 + east**2 + up**2))
            side.inbox.clear()
        assert reached == [0, 1, 2, 3]
        assert max(closest_m) <= ACCEPTANCE_M + 0.05, f"closest approaches {closest_m}"
        proxy.expect(r"DISARMED", 60.0)
    finally:
        proxy.close()
        side.close()
