"""MAVProxy 1.8.75 doing standard things against one ``formation sitl --scenario lab``
subprocess (real time), vehicle 2: mode names with the pymavlink mode map, the parameter
download at connect (MAVFTP ``@PARAM/param.pck``) and how long it takes, the integer
parameter display (pinned: a MAVProxy fix must be noticed), and ``wp load`` of a plain
global-frame waypoint file, flown. Each test starts MAVProxy with its own temporary HOME
(the mode map lives in ``~/.pymavlink``). Missing MAVProxy is a failure, not a skip.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from sitl_harness import SitlHandle, running_sitl
from test_mavproxy import SYSID, MavProxy, require_mavproxy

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
