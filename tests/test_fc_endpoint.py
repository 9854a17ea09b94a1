"""FC endpoint: parsing robustness, addressing, telemetry rates and content, timesync."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model.fc.endpoint import FlightControllerEndpoint
from firmware_model.fc.telemetry import DEFAULT_RATES_HZ, FormationStatusData
from firmware_model.geodesy import GeodeticOrigin
from firmware_model.mavlink import dialect, make_mav, param_encoding
from firmware_model.modes import Behaviour, Phase
from formation_sitl.testing.endpoint import FcStack, Gcs, booted, of_type
from formation_sitl.testing.endpoint import (
    make_fc as build_fc,  # (for hypothesis: no function-scoped fixtures
)

D = dialect


def rates(messages_with_time: list, start: float, end: float) -> dict[str, float]:
    counts = Counter(m.get_type() for t, m in messages_with_time if start < t <= end)
    return {k: v / (end - start) for k, v in counts.items()}


def test_heartbeat_identity(fc) -> None:
    _, _, gcs = fc
    hb = of_type(gcs.run(gcs.now + 1.0), "HEARTBEAT")[-1]
    assert hb.type == D.MAV_TYPE_QUADROTOR
    assert hb.autopilot == D.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode == D.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == D.FORMATION_CUSTOM_MODE_HOLD  # on the ground: HOLD, disarmed
    assert hb.system_status == D.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == D.MAV_COMP_ID_AUTOPILOT1
    assert hb.get_header().mlen > 0 and hb.get_msgbuf()[0] == 0xFD, "MAVLink 2"


def test_default_rates(fc) -> None:
    _, _, gcs = fc
    start = gcs.now
    gcs.run(start + 10.0)
    measured = rates(gcs.log, start, start + 10.0)
    names = {msg_id: D.mavlink_map[msg_id].msgname for msg_id in DEFAULT_RATES_HZ}
    for msg_id, hz in DEFAULT_RATES_HZ.items():
        assert measured[names[msg_id]] == pytest.approx(hz, rel=0.11), names[msg_id]


def test_set_message_interval_changes_the_rate(fc) -> None:
    _, _, gcs = fc
    gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_ATTITUDE, 40_000)  # 25 Hz
    gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_SYS_STATUS, -1)
    gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_HEARTBEAT, 500_000)
    start = gcs.now
    gcs.run(start + 4.0)
    measured = rates(gcs.log, start, start + 4.0)
    assert measured["ATTITUDE"] == pytest.approx(25.0, rel=0.05)
    assert "SYS_STATUS" not in measured
    assert measured["HEARTBEAT"] == pytest.approx(2.0, rel=0.15)
    gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_ATTITUDE, 0)  # default
    start = gcs.now
    gcs.run(start + 4.0)
    assert rates(gcs.log, start, start + 4.0)["ATTITUDE"] == pytest.approx(10.0, rel=0.05)


def test_request_message_one_shot(fc) -> None:
    _, _, gcs = fc
    gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_HOME_POSITION, -1)
    gcs.run(gcs.now + 3.0)
    out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_HOME_POSITION)
    assert len(of_type(out, "HOME_POSITION")) == 1
    assert not of_type(gcs.run(gcs.now + 3.0), "HOME_POSITION")


def test_request_data_stream(fc) -> None:
    _, _, gcs = fc
    stop_all = D.MAVLink_request_data_stream_message(1, 1, D.MAV_DATA_STREAM_ALL, 0, 0)
    gcs.send(stop_all)
    start = gcs.now
    gcs.run(start + 2.0)
    quiet = rates(gcs.log, start, start + 2.0)
    assert set(quiet) <= {"HEARTBEAT", "TIMESYNC"}, quiet
    gcs.send(D.MAVLink_request_data_stream_message(1, 1, D.MAV_DATA_STREAM_POSITION, 5, 1))
    gcs.send(D.MAVLink_request_data_stream_message(1, 1, D.MAV_DATA_STREAM_EXTRA1, 0, 1))
    start = gcs.now
    gcs.run(start + 4.0)
    measured = rates(gcs.log, start, start + 4.0)
    assert measured["LOCAL_POSITION_NED"] == pytest.approx(5.0, rel=0.1)
    assert measured["ATTITUDE"] == pytest.approx(10.0, rel=0.1), "rate 0 = default"
    assert "SYS_STATUS" not in measured


def test_sr_parameters_set_default_rates(fc) -> None:
    _, _, gcs = fc
    gcs.send(D.MAVLink_param_set_message(1, 1, b"SR_STATUS_HZ", 0.0, 9))
    gcs.send(D.MAVLink_param_set_message(1, 1, b"SR_POS_HZ", 20.0, 9))
    start = gcs.now
    gcs.run(start + 2.0)
    measured = rates(gcs.log, start, start + 2.0)
    assert "FORMATION_STATUS" not in measured
    assert measured["LOCAL_POSITION_NED"] == pytest.approx(20.0, rel=0.05)


def test_telemetry_content_and_frames(fc) -> None:
    endpoint, vehicle, gcs = fc
    vehicle.status = FormationStatusData(path_error=0.25, trigger_count=7, formation_state=2)
    out = gcs.run(gcs.now + 1.0)
    pos = of_type(out, "LOCAL_POSITION_NED")[-1]
    assert (pos.x, pos.y, pos.z) == pytest.approx((4.0, 3.0, -0.0))  # north, east, down
    assert (pos.vx, pos.vy, pos.vz) == pytest.approx((-0.25, 0.5, 0.0))
    att = of_type(out, "ATTITUDE")[-1]
    assert att.yaw == pytest.approx(math.pi / 2)  # heading east -> yaw 90 deg
    assert att.yawspeed == pytest.approx(-0.1)
    status = of_type(out, "FORMATION_STATUS")[-1]
    assert status.path_error == pytest.approx(0.25) and status.trigger_count == 7
    assert status.time_boot_ms == pytest.approx((gcs.now - endpoint.boot_s) * 1000, abs=150)
    sys_status = of_type(out, "SYS_STATUS")[-1]
    vision = D.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    flow = D.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW
    assert sys_status.onboard_control_sensors_present & vision
    assert sys_status.onboard_control_sensors_health & vision
    assert sys_status.onboard_control_sensors_present & flow
    assert not sys_status.onboard_control_sensors_health & flow  # the fake's flow is unhealthy
    assert sys_status.voltage_battery == 15200 and sys_status.battery_remaining == 77
    ext = of_type(out, "EXTENDED_SYS_STATE")[-1]
    assert ext.landed_state == D.MAV_LANDED_STATE_ON_GROUND
    current = of_type(out, "MISSION_CURRENT")[-1]
    assert current.mission_state == D.MISSION_STATE_NO_MISSION and current.total == 0xFFFF


def test_formation_status_absent_when_vehicle_has_none(fc) -> None:
    _, vehicle, gcs = fc
    vehicle.status = None
    assert not of_type(gcs.run(gcs.now + 1.0), "FORMATION_STATUS")


def test_timesync_requests_are_answered(fc) -> None:
    endpoint, _, gcs = fc
    out = gcs.send(D.MAVLink_timesync_message(0, 123456789), 12.5)
    (reply,) = of_type(out, "TIMESYNC")
    assert reply.ts1 == 123456789
    assert reply.tc1 == round((12.5 - endpoint.boot_s) * 1e9)
    assert gcs.send(D.MAVLink_timesync_message(5, 6)) == [], "foreign replies are ignored"
    assert endpoint.timesync.offset_ns is None


def test_fc_estimates_the_gcs_clock_offset(fc: FcStack, make_fc, tmp_path: Path) -> None:
    endpoint, _, gcs = fc
    requests = [(t, m) for t, m in gcs.log if m.get_type() == "TIMESYNC"]
    assert len(requests) >= 1 and all(m.tc1 == 0 for _, m in requests)
    t_req, request = requests[-1]
    gcs_clock_ns = round((t_req + 100.0) * 1e9)  # the GCS clock runs 100 s ahead
    gcs.send(D.MAVLink_timesync_message(gcs_clock_ns, request.ts1), t_req + 0.004)
    assert endpoint.timesync.rtt_ns == pytest.approx(4e6, abs=1e3)
    expected = (100.0 + endpoint.boot_s) * 1e9 - 2e6  # reply midpoint assumption
    assert endpoint.timesync.offset_ns == pytest.approx(expected, abs=1e3)
    quiet, _, _ = make_fc(tmp_path / "q", timesync_period_s=0.0)
    assert not of_type(Gcs(quiet).run(2.0), "TIMESYNC")


def test_home_position_geodetic_and_sent_at_arming(tmp_path: Path) -> None:
    origin = GeodeticOrigin(48.0, 11.0, 500.0)
    _, _, gcs = booted(tmp_path, geodetic_origin=origin)
    out = gcs.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    out += gcs.tick(gcs.now + 0.01)
    (home,) = of_type(out, "HOME_POSITION")
    assert (home.x, home.y, home.z) == pytest.approx((4.0, 3.0, 0.0))
    assert home.latitude == pytest.approx(48.0e7 + 4.0 / 6371000.0 * 180 / math.pi * 1e7, abs=1)
    assert home.longitude > 11.0e7 and home.altitude == 500_000


def test_distinct_uid_per_vehicle(make_fc) -> None:
    uids = set()
    for sysid in range(1, 6):
        fc, _, gcs = make_fc(sysid=sysid)
        out = gcs.send(
            D.MAVLink_command_long_message(sysid, 1, D.MAV_CMD_REQUEST_MESSAGE, 0, 148, *[0] * 6)
        )
        (version,) = of_type(out, "AUTOPILOT_VERSION")
        assert version.get_srcSystem() == sysid
        uids.add((version.uid, bytes(version.uid2)))
    assert len(uids) == 5


def test_other_targets_are_ignored(fc) -> None:
    endpoint, vehicle, gcs = fc
    assert gcs.send(D.MAVLink_param_request_read_message(2, 1, b"FORM_K1", -1)) == []
    assert gcs.send(D.MAVLink_param_request_read_message(1, 7, b"FORM_K1", -1)) == []
    other = D.MAVLink_command_long_message(3, 1, 400, 0, 1, *[0] * 6)
    assert gcs.send(other) == []
    assert not endpoint.mode_state.armed
    gcs.ellipse(gcs.now, target=4)
    assert vehicle.ellipses == []
    assert endpoint.stats.other_target == 4
    # broadcast (0) is for everybody
    assert of_type(
        gcs.send(D.MAVLink_param_request_read_message(0, 0, b"FORM_K1", -1)), "PARAM_VALUE"
    )


def test_garbage_crc_and_truncation_are_counted_and_dropped(fc) -> None:
    endpoint, _, gcs = fc
    good = gcs.encode(D.MAVLink_param_request_read_message(1, 1, b"FORM_K1", -1))
    stats = endpoint.stats
    assert gcs.send_raw(b"\x00\x01garbage\xff" * 3) == []
    assert stats.malformed >= 1
    broken = bytearray(good)
    broken[-1] ^= 0xFF
    assert gcs.send_raw(bytes(broken)) == []
    assert stats.crc_errors == 1
    assert gcs.send_raw(good[:-5]) == []
    assert stats.truncated == 1
    assert of_type(gcs.send_raw(good), "PARAM_VALUE"), "the parser recovers at once"
    two = gcs.encode(D.MAVLink_param_request_read_message(1, 1, b"FORM_K2", -1))
    replies = of_type(gcs.send_raw(bytes(broken) + two), "PARAM_VALUE")
    assert [r.param_id for r in replies] == ["FORM_K2"]
    assert stats.handler_errors == 0


def test_unknown_message_ids_are_counted(fc) -> None:
    endpoint, _, gcs = fc
    # a MAVLink 2 frame for id 60000 (not in the dialect) with a made-up payload
    frame = bytearray([0xFD, 3, 0, 0, 0, 255, 190]) + (60000).to_bytes(3, "little") + b"abc"
    frame += b"\x00\x00"
    assert gcs.send_raw(bytes(frame)) == []
    assert endpoint.stats.unknown_ids == 1


def test_several_messages_in_one_datagram(fc) -> None:
    _, _, gcs = fc
    data = b"".join(
        gcs.encode(D.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        for name in ("FORM_K1", "FORM_K2", "FORM_K3")
    )
    replies = of_type(gcs.send_raw(data), "PARAM_VALUE")
    assert [r.param_id for r in replies] == ["FORM_K1", "FORM_K2", "FORM_K3"]


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise(tmp_path_factory, data: bytes) -> None:
    fc: FlightControllerEndpoint = build_fc(tmp_path_factory.mktemp("fuzz"))[0]
    fc.handle_datagram(data, 5.0)
    fc.handle_datagram(b"\xfd" + data, 5.0)
    fc.handle_datagram(b"\xfe" + data, 5.0)
    assert fc.stats.handler_errors == 0


def test_routing_to_the_vehicle(fc) -> None:
    endpoint, vehicle, gcs = fc
    gcs.ellipse(gcs.now)
    assert len(vehicle.ellipses) == 1 and endpoint.mode_state.last_ellipse_s == gcs.now
    gcs.send(D.MAVLink_vision_position_estimate_message(1000, 1.0, 2.0, -1.0, 0, 0, 0))
    assert len(vehicle.vision) == 1
    neighbour = make_mav(2, 1)
    state = D.MAVLink_formation_neighbour_state_message(1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    endpoint.handle_datagram(state.pack(neighbour), gcs.now)
    assert len(vehicle.neighbours) == 1
    own = make_mav(1, 1)  # an echo of this FC's own broadcast
    endpoint.handle_datagram(state.pack(own), gcs.now)
    assert len(vehicle.neighbours) == 1 and endpoint.stats.own_echo == 1


def test_vehicle_outbound_is_sent_with_own_ids(fc) -> None:
    _, vehicle, gcs = fc
    vehicle.outbound.append(
        D.MAVLink_formation_neighbour_state_message(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 0)
    )
    (sent,) = of_type(gcs.tick(gcs.now + 0.01), "FORMATION_NEIGHBOUR_STATE")
    assert sent.get_srcSystem() == 1 and sent.seq == 2


def test_sequence_numbers_increase(fc) -> None:
    _, _, gcs = fc
    out = gcs.run(gcs.now + 0.5)
    seqs = [m.get_seq() for m in out]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))


def test_gcs_loss_failsafe_through_the_endpoint(fc) -> None:
    endpoint, vehicle, gcs = fc
    gcs.command(400, 1)
    gcs.command(D.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
    gcs.run(gcs.now + 2.0)
    assert endpoint.mode_state.mode is Phase.HOLD
    gcs.send(D.MAVLink_param_set_message(1, 1, b"FS_GCS_TIMEOUT", 2.0, 9))
    gcs.send(D.MAVLink_param_set_message(1, 1, b"FS_ACTION", param_encoding.encode(2, 6), 6))
    out = gcs.run(gcs.now + 3.0, heartbeat=False)
    assert endpoint.mode_state.mode is Phase.FAILSAFE
    (text,) = of_type(out, "STATUSTEXT")
    assert "GCS" in text.text and text.severity == D.MAV_SEVERITY_CRITICAL
    assert vehicle.behaviour is Behaviour.LAND
    hb = of_type(out, "HEARTBEAT")[-1]
    assert hb.system_status == D.MAV_STATE_CRITICAL
    assert hb.custom_mode == D.FORMATION_CUSTOM_MODE_LAND  # the failsafe's action, no mode
    assert text.text == "Failsafe: GCS heartbeat lost -> LAND"
    gcs.run(gcs.now + 3.0, heartbeat=False)
    assert endpoint.mode_state.mode is Phase.STANDBY and vehicle.behaviour is Behaviour.IDLE


def test_ellipses_vision_and_gcs_heartbeats_only_from_the_ground_station(fc) -> None:
    endpoint, vehicle, gcs = fc
    other = Gcs(endpoint, sysid=250)  # on the same link, as an attacker would be
    fix = D.MAVLink_vision_position_estimate_message(1000, 1.0, 2.0, -1.0, 0, 0, 0)
    other.ellipse(gcs.now)
    other.send(fix, gcs.now)
    heard = endpoint.mode_state.last_gcs_s
    other.heartbeat(gcs.now + 0.5)
    assert vehicle.ellipses == [] and vehicle.vision == []
    assert endpoint.mode_state.last_gcs_s == heard
    dropped = endpoint.stats.dropped
    assert dropped["FORMATION_ELLIPSE: not from the ground station"] == 1
    assert dropped["VISION_POSITION_ESTIMATE: not from the ground station"] == 1
    assert dropped["HEARTBEAT: not from the ground station"] == 1
    endpoint.set_params({"MAV_GCS_SYSID": 0})
    other.send(fix, gcs.now)  # 0: any sender
    assert len(vehicle.vision) == 1
    endpoint.set_params({"MAV_GCS_SYSID": 250})
    gcs.ellipse(gcs.now)
    other.ellipse(gcs.now)
    assert len(vehicle.ellipses) == 1 and vehicle.ellipses[0].get_srcSystem() == 250


def test_ellipse_loss_failsafe_hold_then_resume(fc) -> None:
    endpoint, vehicle, gcs = fc
    gcs.command(400, 1)
    gcs.command(D.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
    gcs.run(gcs.now + 2.0, ellipse=True)
    gcs.command(D.MAV_CMD_DO_SET_MODE, D.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)  # PX4 split
    gcs.run(gcs.now + 1.0, ellipse=True)
    assert endpoint.mode_state.mode is Phase.MISSION
    gcs.run(gcs.now + 1.5)
    assert endpoint.mode_state.mode is Phase.FAILSAFE and vehicle.behaviour is Behaviour.HOLD
    gcs.run(gcs.now + 0.5, ellipse=True)
    assert endpoint.mode_state.mode is Phase.FAILSAFE, "HOLD waits for the operator"
    gcs.command(D.MAV_CMD_MISSION_START)
    assert endpoint.mode_state.mode is Phase.MISSION
    assert vehicle.behaviour is Behaviour.FORMATION


def test_empty_datagram(make_fc) -> None:
    fc, _, _ = make_fc()
    assert fc.handle_datagram(b"", 0.0) == []
    assert fc.stats.errors == 0
