"""FC command protocol: every command acknowledged, long-running ACKs, retransmissions."""

from __future__ import annotations

import struct

import pytest

from firmware_model import mission as fm
from firmware_model.fc.command_service import CommandOutcome, CommandService
from firmware_model.fc.telemetry import CAPABILITIES, PROTOCOL_VERSION, ProtocolVersionMessage
from firmware_model.mavlink import dialect, param_encoding
from firmware_model.modes import Behaviour, FlightMode, Phase
from formation_sitl.testing.endpoint import Gcs, of_type

D = dialect
ACCEPTED = D.MAV_RESULT_ACCEPTED
CUSTOM = D.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def ack_of(messages: list, command: int):
    acks = [m for m in of_type(messages, "COMMAND_ACK") if m.command == command]
    assert len(acks) == 1, messages
    return acks[0]


def fly(gcs: Gcs, altitude: float = 1.0) -> None:
    assert ack_of(gcs.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1), 400).result == ACCEPTED
    gcs.command(D.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude)
    gcs.run(gcs.now + altitude / gcs.fc.vehicle.climb_mps + 0.5)
    assert gcs.fc.mode_state.mode is Phase.HOLD


def test_unknown_command_is_unsupported(fc) -> None:
    _, _, gcs = fc
    ack = ack_of(gcs.command(D.MAV_CMD_DO_SET_SERVO, 1, 1500), D.MAV_CMD_DO_SET_SERVO)
    assert ack.result == D.MAV_RESULT_UNSUPPORTED
    assert ack.target_system == 255 and ack.target_component == gcs.mav.srcComponent


def test_every_supported_command_gets_an_ack(fc) -> None:
    endpoint, _, gcs = fc
    for command in sorted(endpoint.commands.supported):
        if command == D.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            continue
        ack = ack_of(gcs.command(command), command)
        assert ack.result in (
            ACCEPTED,
            D.MAV_RESULT_DENIED,
            D.MAV_RESULT_TEMPORARILY_REJECTED,
            D.MAV_RESULT_IN_PROGRESS,
            D.MAV_RESULT_FAILED,
        )


def test_command_int_is_handled(fc) -> None:
    _, _, gcs = fc
    msg = D.MAVLink_command_int_message(
        1, 1, D.MAV_FRAME_LOCAL_NED, D.MAV_CMD_REQUEST_MESSAGE, 0, 0, 148, 0, 0, 0, 0, 0, 0
    )
    out = gcs.send(msg)
    assert ack_of(out, D.MAV_CMD_REQUEST_MESSAGE).result == ACCEPTED
    assert of_type(out, "AUTOPILOT_VERSION")


def test_arm_denied_when_estimator_unhealthy(fc) -> None:
    endpoint, vehicle, gcs = fc
    vehicle.healthy = False
    out = gcs.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_of(out, 400).result == D.MAV_RESULT_DENIED
    (text,) = of_type(out, "STATUSTEXT")
    assert "estimator" in text.text
    assert not endpoint.mode_state.armed
    vehicle.healthy = True
    assert ack_of(gcs.command(400, 1), 400).result == ACCEPTED
    assert endpoint.mode_state.armed and vehicle.behaviour is Behaviour.GROUND
    hb = of_type(gcs.run(gcs.now + 1.1), "HEARTBEAT")[-1]
    assert hb.base_mode & D.MAV_MODE_FLAG_SAFETY_ARMED
    assert ack_of(gcs.command(400, 0), 400).result == ACCEPTED
    assert not endpoint.mode_state.armed and vehicle.behaviour is Behaviour.IDLE


def test_arm_while_booting_is_temporarily_rejected(make_fc) -> None:
    _, _, gcs = make_fc()
    ack = ack_of(gcs.command(400, 1), 400)
    assert ack.result == D.MAV_RESULT_TEMPORARILY_REJECTED


def test_vehicle_refusal_denies_and_keeps_the_mode(fc) -> None:
    endpoint, vehicle, gcs = fc
    vehicle.refuse.add("arm")
    out = gcs.command(400, 1)
    assert ack_of(out, 400).result == D.MAV_RESULT_DENIED
    assert "refused" in of_type(out, "STATUSTEXT")[0].text
    assert endpoint.mode_state.mode is Phase.STANDBY


def test_takeoff_in_progress_then_accepted(fc) -> None:
    endpoint, vehicle, gcs = fc
    gcs.command(400, 1)
    first = ack_of(gcs.command(D.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0), 22)
    assert first.result == D.MAV_RESULT_IN_PROGRESS
    assert vehicle.calls[-1] == ("takeoff", 2.0)
    out = gcs.run(gcs.now + 3.0)
    acks = [m for m in of_type(out, "COMMAND_ACK") if m.command == 22]
    assert [a.result for a in acks[:-1]] == [D.MAV_RESULT_IN_PROGRESS] * (len(acks) - 1)
    assert len(acks) >= 3, "progress is reported while climbing"
    progress = [a.progress for a in acks[:-1]]
    assert progress == sorted(progress) and 0 < progress[-1] < 100
    assert acks[-1].result == ACCEPTED and acks[-1].progress == 100
    assert endpoint.mode_state.mode is Phase.HOLD
    ext = of_type(out, "EXTENDED_SYS_STATE")
    assert ext[0].landed_state == D.MAV_LANDED_STATE_TAKEOFF
    assert ext[-1].landed_state == D.MAV_LANDED_STATE_IN_AIR


def test_takeoff_uses_tko_alt_when_param7_is_zero(fc) -> None:
    endpoint, vehicle, gcs = fc
    gcs.command(400, 1)
    gcs.command(D.MAV_CMD_NAV_TAKEOFF)
    assert vehicle.calls[-1] == ("takeoff", pytest.approx(1.5))
    assert endpoint.mode_state.takeoff_alt_m == pytest.approx(1.5)


def test_takeoff_aborted_by_land_fails(fc) -> None:
    _, _, gcs = fc
    gcs.command(400, 1)
    gcs.command(D.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0)
    gcs.run(gcs.now + 0.5)
    land = ack_of(gcs.command(D.MAV_CMD_NAV_LAND), D.MAV_CMD_NAV_LAND)
    assert land.result == D.MAV_RESULT_IN_PROGRESS
    out = gcs.run(gcs.now + 0.1)
    assert ack_of(out, 22).result == D.MAV_RESULT_FAILED


def test_land_in_progress_until_disarmed(fc) -> None:
    endpoint, vehicle, gcs = fc
    fly(gcs)
    assert ack_of(gcs.command(D.MAV_CMD_NAV_LAND), 21).result == D.MAV_RESULT_IN_PROGRESS
    out = gcs.run(gcs.now + 3.0)
    acks = [m for m in of_type(out, "COMMAND_ACK") if m.command == 21]
    assert acks[-1].result == ACCEPTED
    assert all(a.result == D.MAV_RESULT_IN_PROGRESS for a in acks[:-1])
    assert endpoint.mode_state.mode is Phase.STANDBY
    assert vehicle.calls[-1][0] == "disarm"


def test_land_on_ground_denied(fc) -> None:
    _, _, gcs = fc
    assert ack_of(gcs.command(21), 21).result == D.MAV_RESULT_DENIED


def test_retransmission_is_idempotent(fc) -> None:
    endpoint, vehicle, gcs = fc
    first = ack_of(gcs.command(400, 1), 400)
    calls = len(vehicle.calls)
    executed = endpoint.commands.executed
    again = ack_of(gcs.command(400, 1, confirmation=1), 400)
    assert again.result == first.result == ACCEPTED
    assert endpoint.commands.executed == executed and len(vehicle.calls) == calls
    # a denied command is re-acked as denied, not executed again
    denied = ack_of(gcs.command(21), 21)
    assert ack_of(gcs.command(21, confirmation=2), 21).result == denied.result
    # a fresh command (confirmation 0) executes again
    gcs.command(400, 1)
    assert endpoint.commands.executed == executed + 2


def test_retransmission_window_expires(fc) -> None:
    endpoint, _, gcs = fc
    gcs.command(D.MAV_CMD_REQUEST_MESSAGE, 148)
    executed = endpoint.commands.executed
    gcs.now += 5.0
    gcs.command(D.MAV_CMD_REQUEST_MESSAGE, 148, confirmation=1)
    assert endpoint.commands.executed == executed + 1


def test_retransmitted_takeoff_reports_in_progress_once_executed(fc) -> None:
    endpoint, vehicle, gcs = fc
    gcs.command(400, 1)
    gcs.command(22, 0, 0, 0, 0, 0, 0, 2.0)
    takeoffs = [c for c in vehicle.calls if c[0] == "takeoff"]
    again = ack_of(gcs.command(22, 0, 0, 0, 0, 0, 0, 2.0, confirmation=1), 22)
    assert again.result == D.MAV_RESULT_IN_PROGRESS
    other = ack_of(gcs.command(22, 0, 0, 0, 0, 0, 0, 5.0), 22)
    assert other.result == D.MAV_RESULT_TEMPORARILY_REJECTED
    assert [c for c in vehicle.calls if c[0] == "takeoff"] == takeoffs


def test_mission_start_flies_the_mission(fc) -> None:
    endpoint, vehicle, gcs = fc
    items = [
        fm.takeoff_item(0, 1.2),
        fm.slot_item(1, 0, -1, 1, 2),
        fm.orbit_item(2, 0, 0, 3, 2, 0, 0, 1.2),
        fm.land_item(3),
    ]
    for item in items:
        endpoint.missions._items += (item,)
    gcs.command(400, 1)
    assert ack_of(gcs.command(D.MAV_CMD_MISSION_START), 300).result == ACCEPTED
    assert vehicle.calls[-1] == ("takeoff", pytest.approx(1.2))
    assert endpoint.mode_state.flight_failsafe_action == 2
    gcs.run(gcs.now + 2.0, ellipse=True)
    assert endpoint.mode_state.mode is Phase.MISSION
    assert vehicle.calls[-1] == ("formation", 4, 2)  # the orbit item is current
    current = of_type(gcs.run(gcs.now + 1.0, ellipse=True), "MISSION_CURRENT")[-1]
    assert current.mission_state == D.MISSION_STATE_ACTIVE and current.mission_mode == 1
    assert ack_of(gcs.command(300, 7), 300).result == D.MAV_RESULT_DENIED


def test_set_mode(fc) -> None:
    endpoint, vehicle, gcs = fc
    ack = ack_of(gcs.command(D.MAV_CMD_DO_SET_MODE, 0, FlightMode.HOLD), 176)
    assert ack.result == D.MAV_RESULT_DENIED, "base mode without CUSTOM_MODE_ENABLED"
    ack = ack_of(gcs.command(176, CUSTOM, 42), 176)
    assert ack.result == D.MAV_RESULT_DENIED
    fly(gcs)
    ack = ack_of(gcs.command(176, CUSTOM, FlightMode.FORMATION), 176)
    assert ack.result == ACCEPTED and endpoint.mode_state.mode is Phase.FORMATION
    assert vehicle.behaviour is Behaviour.FORMATION
    hb = of_type(gcs.run(gcs.now + 1.1), "HEARTBEAT")[-1]
    assert hb.custom_mode == D.FORMATION_CUSTOM_MODE_FORMATION == 0x00800000
    auto = D.MAV_MODE_FLAG_AUTO_ENABLED | D.MAV_MODE_FLAG_GUIDED_ENABLED
    assert hb.base_mode & auto == auto and hb.base_mode & D.MAV_MODE_FLAG_SAFETY_ARMED
    ack = ack_of(gcs.command(176, CUSTOM, FlightMode.LAND), 176)
    assert ack.result == ACCEPTED and vehicle.behaviour is Behaviour.LAND


def test_legacy_set_mode_message(fc) -> None:
    endpoint, _, gcs = fc
    fly(gcs)
    assert gcs.send(D.MAVLink_set_mode_message(1, CUSTOM, 0x00050000))[0].get_type() == "STATUSTEXT"
    assert endpoint.mode_state.mode is Phase.HOLD, "ArduCopter LOITER (5 << 16) is no mode"
    gcs.send(D.MAVLink_set_mode_message(1, CUSTOM, FlightMode.LAND))
    assert endpoint.mode_state.mode is Phase.LAND


def test_request_message_and_capabilities(fc) -> None:
    _, _, gcs = fc
    out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert out[0].result == ACCEPTED
    version = out[1]
    assert version.capabilities == CAPABILITIES
    assert version.capabilities & D.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & D.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert version.capabilities & D.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert version.capabilities & D.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not version.capabilities & D.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not version.capabilities & D.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT  # = C-cast
    out = gcs.command(D.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert of_type(out, "AUTOPILOT_VERSION")[0].uid == version.uid
    out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_HOME_POSITION)
    assert of_type(out, "HOME_POSITION")[0].x == pytest.approx(4.0)  # north = world y
    denied = ack_of(gcs.command(D.MAV_CMD_REQUEST_MESSAGE, 99999), 512)
    assert denied.result == D.MAV_RESULT_DENIED


def test_protocol_version_wire_format(fc) -> None:
    endpoint, _, gcs = fc
    packets = endpoint.handle_datagram(
        gcs.encode(
            D.MAVLink_command_long_message(1, 1, D.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, *[0] * 6)
        ),
        gcs.now,
    )
    assert len(packets) == 2
    assert ack_of(gcs.mav.parse_buffer(packets[0]), 519).result == ACCEPTED
    raw = packets[1]
    assert raw[0] == 0xFD and int.from_bytes(raw[7:10], "little") == PROTOCOL_VERSION
    payload = raw[10 : 10 + raw[1]] + bytes(22)  # MAVLink 2 strips trailing zeros
    version, low, high = struct.unpack("<HHH", payload[:6])
    assert (version, low, high) == (200, 100, 200)
    # the CRC (with extra 217) is what the MAVLink C headers expect
    from pymavlink.generator.mavcrc import x25crc

    crc = x25crc(raw[1:-2])
    crc.accumulate(bytes([ProtocolVersionMessage.crc_extra]))
    assert crc.crc == int.from_bytes(raw[-2:], "little")


def test_message_intervals(fc) -> None:
    _, _, gcs = fc
    out = gcs.command(D.MAV_CMD_GET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_ATTITUDE)
    assert of_type(out, "MESSAGE_INTERVAL")[0].interval_us == 100_000
    assert ack_of(gcs.command(511, 30, 50_000), 511).result == ACCEPTED
    out = gcs.command(510, 30)
    assert of_type(out, "MESSAGE_INTERVAL")[0].interval_us == 50_000
    gcs.command(511, 30, -1)
    assert of_type(gcs.command(510, 30), "MESSAGE_INTERVAL")[0].interval_us == -1
    gcs.command(511, 30, 0)
    assert of_type(gcs.command(510, 30), "MESSAGE_INTERVAL")[0].interval_us == 100_000
    assert of_type(gcs.command(510, 12345), "MESSAGE_INTERVAL")[0].interval_us == 0
    assert ack_of(gcs.command(511, 12345, 1000), 511).result == D.MAV_RESULT_DENIED


def test_formation_slot_command_sets_parameters(fc) -> None:
    endpoint, vehicle, gcs = fc
    out = gcs.command(D.MAV_CMD_DO_FORMATION_SLOT, 1.5, -4.0, 1, 2)
    assert ack_of(out, D.MAV_CMD_DO_FORMATION_SLOT).result == ACCEPTED
    echoed = {
        m.param_id: param_encoding.decode(m.param_value, m.param_type)  # byte-wise
        for m in of_type(out, "PARAM_VALUE")
    }
    assert echoed == {"FORM_LANE": 1.5, "FORM_SLOT": -4.0, "FORM_DIR": 1.0, "FS_ACTION": 2.0}
    assert vehicle.params["FORM_SLOT"] == -4.0
    assert endpoint.mode_config.failsafe_action == 2
    out = gcs.command(D.MAV_CMD_DO_FORMATION_SLOT, 1.0, 0.0, 0, 0)
    assert ack_of(out, D.MAV_CMD_DO_FORMATION_SLOT).result == D.MAV_RESULT_DENIED
    assert endpoint.params.get("FORM_LANE") == 1.5, "all-or-nothing"


def test_reboot(fc) -> None:
    endpoint, vehicle, gcs = fc
    assert ack_of(gcs.command(246, 2), 246).result == D.MAV_RESULT_DENIED
    gcs.command(400, 1)
    assert ack_of(gcs.command(246, 1), 246).result == D.MAV_RESULT_DENIED
    gcs.command(400, 0)
    out = gcs.command(246, 1)
    assert ack_of(out, 246).result == ACCEPTED
    assert endpoint.boot_count == 2 and vehicle.reboots == 1
    assert endpoint.mode_state.mode is Phase.BOOT
    assert len(vehicle.params) > 30, "parameters pushed to the vehicle again"
    beats = []
    for k in range(1, 21):  # the first heartbeat follows within 0.1 s of the boot
        beats += of_type(gcs.tick(gcs.now + 0.01 * k), "HEARTBEAT")
    assert beats and beats[0].system_status == D.MAV_STATE_BOOT


def test_handler_exception_acks_failed() -> None:
    def broken(req, now):
        raise RuntimeError("boom")

    service = CommandService({1234: broken, 1: lambda r, t: CommandOutcome(ACCEPTED)})
    msg = D.MAVLink_command_long_message(1, 1, 1234, 0, 0, 0, 0, 0, 0, 0, 0)
    msg._header = D.MAVLink_header(msg.id, srcSystem=255, srcComponent=190)
    (ack,) = service.handle(msg, 0.0)
    assert ack.result == D.MAV_RESULT_FAILED
