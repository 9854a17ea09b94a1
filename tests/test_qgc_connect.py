"""What QGroundControl does when it connects, done by a pymavlink client against every
vehicle of one ``formation sitl --scenario lab`` subprocess (real time).

QGC's connect sequence (its ``InitialConnectStateMachine`` and ``StandardModes``): the
vehicle's HEARTBEAT, REQUEST_MESSAGE AUTOPILOT_VERSION (148) and PROTOCOL_VERSION (300), the
whole parameter list (PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for any gap,
values decoded as AUTOPILOT_VERSION's capability bits say), MISSION_REQUEST_LIST for the
mission, fence and rally types, AVAILABLE_MODES requested one index at a time (p2 = 1..N,
N from the first answer) and CURRENT_MODE. Every step must complete on all five vehicles.
"""

from __future__ import annotations

import math
import struct
import time

import pytest
from mav_client import MavClient
from sitl_harness import SitlHandle, running_sitl

from firmware_model.fc.fc_params import all_params
from firmware_model.mavlink import dialect

D = dialect

SYSIDS = (1, 2, 3, 4, 5)
QGC_SYSID = 255
PROTOCOL_VERSION_ID = 300  # (not in pymavlink 2.4.50's common.xml: decoded by hand here)
TIMEOUT_S = 10.0
"""Per answer: generous, the machine running the suite may be loaded."""
EXPECTED_MODES = (
    (D.FORMATION_CUSTOM_MODE_HOLD, D.MAV_STANDARD_MODE_POSITION_HOLD, ""),
    (D.FORMATION_CUSTOM_MODE_TAKEOFF, D.MAV_STANDARD_MODE_TAKEOFF, ""),
    (D.FORMATION_CUSTOM_MODE_MISSION, D.MAV_STANDARD_MODE_MISSION, ""),
    (D.FORMATION_CUSTOM_MODE_RTL, D.MAV_STANDARD_MODE_SAFE_RECOVERY, ""),
    (D.FORMATION_CUSTOM_MODE_LAND, D.MAV_STANDARD_MODE_LAND, ""),
    (D.FORMATION_CUSTOM_MODE_FORMATION, D.MAV_STANDARD_MODE_NON_STANDARD, "FORMATION"),
)
"""docs/protocol.md 6.1: (custom_mode, standard_mode, mode_name) by mode_index 1..6."""


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    with running_sitl(tmp_path_factory.mktemp("qgc"), "--scenario", "lab") as handle:
        yield handle


def request_message(client: MavClient, sysid: int, msg_id: int, index: float = 0.0) -> None:
    ack = client.command(D.MAV_CMD_REQUEST_MESSAGE, msg_id, index, target=sysid, timeout_s=5.0)
    assert ack.result == D.MAV_RESULT_ACCEPTED, f"REQUEST_MESSAGE {msg_id} ({index}): {ack}"


def decode_param(value: float, param_type: int, capabilities: int) -> float:
    """PARAM_VALUE.param_value as QGC reads it: integers byte-wise or C-cast, as declared."""
    if param_type == D.MAV_PARAM_TYPE_REAL32:
        return value
    if capabilities & D.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE:
        return struct.unpack("<i", struct.pack("<f", value))[0]
    assert capabilities & D.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST, "no encoding declared"
    return value


def fetch_all_params(client: MavClient, sysid: int, capabilities: int) -> dict[int, tuple]:
    """PARAM_REQUEST_LIST, then each missing index by PARAM_REQUEST_READ (QGC's retry)."""
    client.send(D.MAVLink_param_request_list_message(sysid, 1))
    got: dict[int, tuple] = {}
    count = None
    for _attempt in range(5):
        try:
            while count is None or len(got) < count:
                msg = client.wait("PARAM_VALUE", 3.0, lambda m: m.get_srcSystem() == sysid)
                count = msg.param_count if count is None else count
                assert msg.param_count == count, "param_count changed during the download"
                value = decode_param(msg.param_value, msg.param_type, capabilities)
                got[msg.param_index] = (msg.param_id, msg.param_type, value)
            break
        except TimeoutError:
            assert count is not None, "no PARAM_VALUE after PARAM_REQUEST_LIST"
            for index in sorted(set(range(count)) - set(got)):
                client.send(D.MAVLink_param_request_read_message(sysid, 1, b"", index))
    assert count is not None and sorted(got) == list(range(count)), f"indices {sorted(got)}"
    return got


def connect_like_qgc(client: MavClient, sysid: int) -> None:
    client.heartbeat()
    beat = client.wait("HEARTBEAT", TIMEOUT_S, lambda m: m.get_srcSystem() == sysid)
    assert (beat.type, beat.autopilot) == (D.MAV_TYPE_QUADROTOR, D.MAV_AUTOPILOT_GENERIC)
    assert beat.base_mode & D.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert beat.custom_mode == D.FORMATION_CUSTOM_MODE_HOLD

    request_message(client, sysid, D.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    version = client.wait("AUTOPILOT_VERSION", TIMEOUT_S)
    needed = D.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | D.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & needed == needed
    assert version.uid == 0x464F524D_00000000 | sysid  # "FORM" + system id

    request_message(client, sysid, PROTOCOL_VERSION_ID)
    frame = bytes(client.wait("UNKNOWN_300", TIMEOUT_S).data)  # the whole MAVLink 2 frame
    payload = frame[10 : 10 + frame[1]] + bytes(22)  # (trailing zeros are truncated)
    assert struct.unpack_from("<HHH", payload) == (200, 100, 200)  # version, min, max

    params = fetch_all_params(client, sysid, version.capabilities)
    table = all_params()
    assert [params[k][0] for k in range(len(params))] == [p.name for p in table]
    for k, p in enumerate(table):
        name, param_type, value = params[k]
        want = D.MAV_PARAM_TYPE_REAL32 if p.kind == "float" else D.MAV_PARAM_TYPE_INT32
        assert param_type == want, f"{name} type {param_type}"
        assert p.min <= value <= p.max, f"{name} = {value} decodes outside [{p.min}, {p.max}]"
        if p.kind != "float":
            assert value == int(value), f"{name} = {value} is no integer"

    for mission_type in (
        D.MAV_MISSION_TYPE_MISSION,
        D.MAV_MISSION_TYPE_FENCE,
        D.MAV_MISSION_TYPE_RALLY,
    ):
        client.send(D.MAVLink_mission_request_list_message(sysid, 1, mission_type))
        count = client.wait(
            "MISSION_COUNT", TIMEOUT_S, lambda m, t=mission_type: m.mission_type == t
        )
        assert count.count == 0, f"a fresh vehicle has {count.count} items of type {mission_type}"
        client.send(D.MAVLink_mission_ack_message(sysid, 1, D.MAV_MISSION_ACCEPTED, mission_type))

    modes = []
    index, number = 1, 1
    while index <= number:  # QGC: one index at a time until mode_index >= number_modes
        request_message(client, sysid, D.MAVLINK_MSG_ID_AVAILABLE_MODES, index)
        mode = client.wait("AVAILABLE_MODES", TIMEOUT_S, lambda m, k=index: m.mode_index == k)
        number = mode.number_modes
        name = mode.mode_name.rstrip("\0") if isinstance(mode.mode_name, str) else ""
        modes.append((mode.custom_mode, mode.standard_mode, name))
        index += 1
    assert tuple(modes) == EXPECTED_MODES

    request_message(client, sysid, D.MAVLINK_MSG_ID_CURRENT_MODE)
    current = client.wait("CURRENT_MODE", TIMEOUT_S)
    assert (current.custom_mode, current.standard_mode) == (
        D.FORMATION_CUSTOM_MODE_HOLD,
        D.MAV_STANDARD_MODE_POSITION_HOLD,
    )


@pytest.mark.parametrize("sysid", SYSIDS)
def test_the_qgc_connect_sequence_completes(sitl: SitlHandle, sysid: int) -> None:
    client = MavClient(sitl.api_port(sysid), sysid=QGC_SYSID)
    try:
        connect_like_qgc(client, sysid)
    finally:
        client.close()


MISSION_SYSID = 1
MISSION_ALT_M = 1.5
WAYPOINT_OFFSETS_NE_M = ((1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
ACCEPTANCE_M = 0.3  # WPN_ACC_RAD's default (p2 = 0)
INT32_MAX = 2**31 - 1  # x, y of a NAV_LAND: "here"


def waypoint(sysid: int, seq: int, command: int, north_m: float, east_m: float, z: float):
    """MISSION_ITEM_INT as QGC writes a local-frame item: x north, y east (m * 1e4), z down."""
    return D.MAVLink_mission_item_int_message(
        sysid, 1, seq, D.MAV_FRAME_LOCAL_NED, command, 0, 1, 0, 0, 0, float("nan"),
        INT32_MAX if math.isnan(north_m) else round(north_m * 1e4),
        INT32_MAX if math.isnan(east_m) else round(east_m * 1e4),
        z, D.MAV_MISSION_TYPE_MISSION,
    )  # fmt: skip


def test_a_local_ned_waypoint_mission_with_z_negative_up_is_accepted_and_flown(
    sitl: SitlHandle,
) -> None:
    client = MavClient(sitl.api_port(MISSION_SYSID), sysid=QGC_SYSID)
    try:
        client.heartbeat()
        start = client.wait("LOCAL_POSITION_NED", TIMEOUT_S)
        points = [(start.x + n, start.y + e) for n, e in WAYPOINT_OFFSETS_NE_M]
        items = [
            waypoint(MISSION_SYSID, k, D.MAV_CMD_NAV_WAYPOINT, n, e, -MISSION_ALT_M)
            for k, (n, e) in enumerate(points)
        ]
        nan = float("nan")
        items.append(waypoint(MISSION_SYSID, len(items), D.MAV_CMD_NAV_LAND, nan, nan, 0.0))
        client.send(D.MAVLink_mission_count_message(MISSION_SYSID, 1, len(items), 0))
        for item in items:
            client.wait("MISSION_REQUEST_INT", TIMEOUT_S, lambda m, s=item.seq: m.seq == s)
            client.send(item)
        assert client.wait("MISSION_ACK", TIMEOUT_S).type == D.MAV_MISSION_ACCEPTED

        prearm = D.MAV_SYS_STATUS_PREARM_CHECK
        client.wait(
            "SYS_STATUS",
            60.0,
            lambda m: m.onboard_control_sensors_health & prearm,
            client.heartbeat,
        )  # (QGC's "Ready To Fly")
        arm = client.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=MISSION_SYSID)
        assert arm.result == D.MAV_RESULT_ACCEPTED
        start_cmd = client.command(D.MAV_CMD_MISSION_START, 0, 0, target=MISSION_SYSID)
        assert start_cmd.result == D.MAV_RESULT_ACCEPTED
        closest_m = [math.inf] * len(points)
        reached: list[int] = []
        deadline = time.monotonic() + 120.0
        while len(reached) < len(items):
            assert time.monotonic() < deadline, f"reached only {reached}"
            client.heartbeat()  # (QGC's 1 Hz heartbeat keeps the GCS-loss failsafe quiet)
            client.pump(0.2)
            for msg in client.inbox:
                if msg.get_type() == "MISSION_ITEM_REACHED" and msg.seq not in reached:
                    reached.append(msg.seq)
                if msg.get_type() == "LOCAL_POSITION_NED":
                    for k, (n, e) in enumerate(points):
                        d = math.dist((msg.x, msg.y, msg.z), (n, e, -MISSION_ALT_M))
                        closest_m[k] = min(closest_m[k], d)
            client.inbox.clear()
        assert reached == list(range(len(items)))
        assert max(closest_m) <= ACCEPTANCE_M + 0.05, f"closest approaches {closest_m}"
        client.wait(
            "HEARTBEAT",
            60.0,
            lambda m: (
                m.get_srcSystem() == MISSION_SYSID
                and not m.base_mode & D.MAV_MODE_FLAG_SAFETY_ARMED
            ),
            client.heartbeat,
        )  # landed at the last waypoint and disarmed
        landed = client.wait("LOCAL_POSITION_NED", TIMEOUT_S)
        assert math.dist((landed.x, landed.y), points[-1]) <= ACCEPTANCE_M + 0.05
        assert abs(landed.z) < 0.05
    finally:
        client.close()
