"""Flight modes as clients see and set them: the table, DO_SET_MODE decoding (full and PX4
split encodings), the commands that change modes (RTL, loiter, pause/continue, standard
mode), the standard modes microservice (AVAILABLE_MODES, CURRENT_MODE) and the pre-arm bit.

The encodings are what the clients send, measured (docs/connecting.md): MAVSDK 4.1
``hold()`` = DO_SET_MODE (129, 4, 3), ``return_to_launch()`` = (129, 4, 5),
``start_mission()`` = (129, 4, 4); MAVProxy 1.8.75 ``mode GUIDED`` / ``mode LOITER`` =
(1, 4, 0) / (1, 5, 0) (ArduCopter numbers), ``mode HOLD`` with a custom_mode_map.json =
(1, 50593792, 0); QGroundControl DO_SET_MODE(1, custom_mode).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_model import mission as fm
from firmware_model import modes
from firmware_model.fc import vehicle_modes as vm
from firmware_model.fc.flight import home_radius_m, steer_home
from firmware_model.mavlink import dialect
from firmware_model.modes import Behaviour, FailsafeAction, FlightMode, Phase
from formation_sitl.testing.endpoint import Gcs, of_type, status_texts

D = dialect
ACCEPTED = D.MAV_RESULT_ACCEPTED
DENIED = D.MAV_RESULT_DENIED
ARMED = D.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = D.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
PREARM = D.MAV_SYS_STATUS_PREARM_CHECK


def ack_of(messages: list, command: int):
    (ack,) = [m for m in of_type(messages, "COMMAND_ACK") if m.command == command]
    return ack


def texts(messages: list) -> list[str]:
    return status_texts(messages)


# ---------------------------------------------------------------- the table and decoding


def test_table_is_px4_layout_and_float32_exact() -> None:
    px4 = {"TAKEOFF": 2, "HOLD": 3, "MISSION": 4, "RTL": 5, "LAND": 6}  # AUTO sub modes
    for name, sub in px4.items():
        assert FlightMode[name] == 4 << 16 | sub << 24
    assert FlightMode.FORMATION == 128 << 16  # main mode 128: no PX4 mode
    for mode in FlightMode:
        assert float(np.float32(mode)) == mode, "DO_SET_MODE param2 carries it as float32"
        assert mode & 0xFFFF == 0, "bits 0-15 clear: never an ArduCopter number"
    assert [i.mode for i in vm.MODE_TABLE] == [
        FlightMode.HOLD,
        FlightMode.TAKEOFF,
        FlightMode.MISSION,
        FlightMode.RTL,
        FlightMode.LAND,
        FlightMode.FORMATION,
    ]


@pytest.mark.parametrize(
    ("base", "custom", "sub", "mode"),
    [
        (CUSTOM | ARMED, 4, 3, FlightMode.HOLD),  # MAVSDK hold()
        (CUSTOM | ARMED, 4, 5, FlightMode.RTL),  # MAVSDK return_to_launch()
        (CUSTOM | ARMED, 4, 4, FlightMode.MISSION),  # MAVSDK start_mission()
        (CUSTOM, 4, 2, FlightMode.TAKEOFF),
        (CUSTOM, 4, 6, FlightMode.LAND),
        (CUSTOM, 128, 0, FlightMode.FORMATION),
        (CUSTOM, 50593792, 0, FlightMode.HOLD),  # full form: MAVProxy with a map, QGC
        (CUSTOM | 4 | 8 | 16, 84148224, 0, FlightMode.RTL),  # pymavlink px4 flags
        (CUSTOM, 0x00800000, 0, FlightMode.FORMATION),
    ],
)
def test_decode_custom_mode_accepts_both_encodings(base, custom, sub, mode) -> None:
    assert vm.decode_custom_mode(base, custom, sub) is mode


@pytest.mark.parametrize(
    ("base", "custom", "sub", "reason"),
    [
        (ARMED, 4, 3, "base_mode 128 lacks CUSTOM_MODE_ENABLED"),
        (0, 50593792, 0, "lacks CUSTOM_MODE_ENABLED"),
        (CUSTOM, 4, 0, "0x00040000 is not a mode"),  # MAVProxy mode GUIDED (ArduCopter 4)
        (CUSTOM, 5, 0, "0x00050000 is not a mode"),  # MAVProxy mode LOITER (ArduCopter 5)
        (CUSTOM, 4, 1, "0x01040000 is not a mode"),  # PX4 AUTO.READY
        (CUSTOM, 3, 0, "0x00030000 is not a mode"),  # PX4 POSCTL
        (CUSTOM, 0, 0, "0x00000000 is not a mode"),
        (CUSTOM, 1000, 0, "0x000003e8 is not a mode"),
        (CUSTOM, 50593792, 3, "with sub mode 3: not a mode encoding"),
    ],
)
def test_decode_custom_mode_refuses_the_rest_with_a_reason(base, custom, sub, reason) -> None:
    result = vm.decode_custom_mode(base, custom, sub)
    assert isinstance(result, str) and reason in result
    if "not a mode" in reason and "encoding" not in reason:
        assert "(HOLD TAKEOFF MISSION RTL LAND FORMATION)" in result


def test_decode_standard_mode() -> None:
    expected = {1: "HOLD", 5: "RTL", 6: "MISSION", 7: "LAND", 8: "TAKEOFF"}
    for number, name in expected.items():
        assert vm.decode_standard_mode(number) is FlightMode[name]
    assert vm.decode_standard_mode(2) == "standard mode 2 (ORBIT) not supported"
    assert vm.decode_standard_mode(0) == "standard mode 0 (NON_STANDARD) not supported"
    assert vm.decode_standard_mode(200) == "standard mode 200 (unknown) not supported"


def test_flight_mode_of_every_phase_and_failsafe() -> None:
    shown = {
        Phase.BOOT: FlightMode.HOLD,
        Phase.STANDBY: FlightMode.HOLD,
        Phase.ARMED: FlightMode.HOLD,
        Phase.HOLD: FlightMode.HOLD,
        Phase.TAKEOFF: FlightMode.TAKEOFF,
        Phase.MISSION: FlightMode.MISSION,
        Phase.FORMATION: FlightMode.FORMATION,
        Phase.RTL: FlightMode.RTL,
        Phase.LAND: FlightMode.LAND,
    }
    for phase, mode in shown.items():
        assert modes.flight_mode(modes.ModeState(mode=phase)) is mode
    for action, mode in [
        (FailsafeAction.HOLD, FlightMode.HOLD),
        (FailsafeAction.LAND, FlightMode.LAND),
        (FailsafeAction.CONTINUE, FlightMode.MISSION),
    ]:
        state = modes.ModeState(
            mode=Phase.FAILSAFE, failsafe_action=action, resume_mode=Phase.MISSION
        )
        assert modes.flight_mode(state) is mode, "a failsafe is a reason, not a mode"
        assert modes.intended_mode(state) is FlightMode.MISSION
        message = vm.current_mode(state)
        assert (message.custom_mode, message.intended_custom_mode) == (mode, FlightMode.MISSION)


def test_available_modes_messages() -> None:
    messages = [vm.available_modes(k) for k in range(1, 7)]
    assert [m.mode_index for m in messages] == [1, 2, 3, 4, 5, 6]
    assert {m.number_modes for m in messages} == {6}
    assert [m.standard_mode for m in messages] == [1, 8, 6, 5, 7, 0]
    assert [m.custom_mode for m in messages] == [int(i.mode) for i in vm.MODE_TABLE]
    assert [m.mode_name for m in messages] == ["", "", "", "", "", "FORMATION"]
    assert {m.properties for m in messages} == {vm.MAV_MODE_PROPERTY_AUTO_MODE}


# ---------------------------------------------------------------- the endpoint


def fly(gcs: Gcs, altitude: float = 1.0) -> None:
    assert ack_of(gcs.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1), 400).result == ACCEPTED
    gcs.command(D.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude)
    gcs.run(gcs.now + altitude / gcs.fc.vehicle.climb_mps + 0.5)
    assert gcs.fc.mode_state.mode is Phase.HOLD


def fly_mission(gcs: Gcs) -> None:
    fc = gcs.fc
    for item in (
        fm.takeoff_item(0, 1.0),
        fm.slot_item(1, 0, -1, 1, 1),
        fm.orbit_item(2, 0, 0, 3, 2, 0, 0, 1.0),
        fm.land_item(3),
    ):
        fc.missions._items += (item,)
    gcs.command(400, 1)
    assert ack_of(gcs.command(D.MAV_CMD_MISSION_START), 300).result == ACCEPTED
    gcs.run(gcs.now + 2.0, ellipse=True)
    assert fc.mode_state.mode is Phase.MISSION and fc.vehicle.behaviour is Behaviour.FORMATION


def test_mavsdk_hold_in_the_formation_holds_and_start_mission_resumes(fc) -> None:
    endpoint, vehicle, gcs = fc
    fly_mission(gcs)
    out = gcs.command(D.MAV_CMD_DO_SET_MODE, CUSTOM | ARMED, 4, 3)  # MAVSDK hold()
    assert ack_of(out, 176).result == ACCEPTED
    assert endpoint.mode_state.mode is Phase.HOLD and vehicle.behaviour is Behaviour.HOLD
    hb = of_type(gcs.run(gcs.now + 1.1, ellipse=True), "HEARTBEAT")[-1]
    assert hb.custom_mode == D.FORMATION_CUSTOM_MODE_HOLD
    out = gcs.command(D.MAV_CMD_DO_SET_MODE, CUSTOM | ARMED, 4, 4)  # start_mission()
    assert ack_of(out, 176).result == ACCEPTED
    assert endpoint.mode_state.mode is Phase.MISSION and vehicle.behaviour is Behaviour.FORMATION


def test_mavsdk_return_to_launch_returns_home_lands_and_disarms(fc) -> None:
    endpoint, vehicle, gcs = fc
    fly_mission(gcs)
    out = gcs.command(D.MAV_CMD_DO_SET_MODE, CUSTOM | ARMED, 4, 5)  # return_to_launch()
    assert ack_of(out, 176).result == ACCEPTED
    assert endpoint.mode_state.mode is Phase.RTL
    assert vehicle.calls[-1] == ("return", endpoint.home_m), "home: the position at arming"
    assert all(c[0] != "formation" for c in vehicle.calls[-1:])
    hb = of_type(gcs.run(gcs.now + 0.5), "HEARTBEAT")
    assert all(h.custom_mode == D.FORMATION_CUSTOM_MODE_RTL for h in hb)
    gcs.run(gcs.now + 3.0)
    assert endpoint.mode_state.mode is Phase.STANDBY and not endpoint.mode_state.armed
    hb = of_type(gcs.run(gcs.now + 1.1), "HEARTBEAT")[-1]
    assert hb.custom_mode == D.FORMATION_CUSTOM_MODE_HOLD and not hb.base_mode & ARMED


@pytest.mark.parametrize(
    ("custom", "sub", "reason"),
    [
        (4, 0, "Mode denied: 0x00040000 is not a mode"),  # MAVProxy mode GUIDED
        (5, 0, "Mode denied: 0x00050000 is not a mode"),  # MAVProxy mode LOITER
        (6, 0, "Mode denied: 0x00060000 is not a mode"),  # MAVProxy mode RTL (ArduCopter 6)
    ],
)
def test_arducopter_numbers_are_denied_and_change_nothing(fc, custom, sub, reason) -> None:
    endpoint, vehicle, gcs = fc
    fly_mission(gcs)
    before = (endpoint.mode_state, list(vehicle.calls))
    out = gcs.command(D.MAV_CMD_DO_SET_MODE, CUSTOM, custom, sub)
    assert ack_of(out, 176).result == DENIED
    (text,) = texts(out)
    assert text.startswith(reason[:50])
    assert (endpoint.mode_state, vehicle.calls) == before


def test_set_mode_on_the_ground(fc) -> None:
    endpoint, vehicle, gcs = fc
    assert ack_of(gcs.command(176, CUSTOM, FlightMode.HOLD), 176).result == ACCEPTED
    assert endpoint.mode_state.mode is Phase.STANDBY, "HOLD on the ground: already HOLD"
    for mode, reason in [
        (FlightMode.RTL, "Mode RTL denied: not airborne"),
        (FlightMode.MISSION, "Mode MISSION denied: not armed"),
        (FlightMode.TAKEOFF, "Mode TAKEOFF denied: not armed"),
        (FlightMode.LAND, "Mode LAND denied: not airborne"),
    ]:
        out = gcs.command(176, CUSTOM, mode)
        assert ack_of(out, 176).result == DENIED and texts(out) == [reason]
    gcs.command(400, 1)
    out = gcs.command(176, CUSTOM, FlightMode.TAKEOFF)
    assert ack_of(out, 176).result == ACCEPTED and endpoint.mode_state.mode is Phase.TAKEOFF
    assert vehicle.calls[-1] == ("takeoff", pytest.approx(endpoint.default_takeoff_alt_m()))


def test_nav_return_to_launch(fc) -> None:
    endpoint, vehicle, gcs = fc
    out = gcs.command(D.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert ack_of(out, 20).result == DENIED and texts(out) == ["RTL denied: not airborne"]
    fly(gcs)
    assert ack_of(gcs.command(D.MAV_CMD_NAV_RETURN_TO_LAUNCH), 20).result == ACCEPTED
    assert endpoint.mode_state.mode is Phase.RTL and vehicle.calls[-1][0] == "return"


def test_loiter_unlimited_holds_here_only(fc) -> None:
    endpoint, _, gcs = fc
    out = gcs.command(D.MAV_CMD_NAV_LOITER_UNLIM)
    assert ack_of(out, 17).result == DENIED and texts(out) == ["loiter denied: not airborne"]
    fly_mission(gcs)
    out = gcs.command(D.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 0, 1.0, 2.0, 1.0)
    assert ack_of(out, 17).result == DENIED and endpoint.mode_state.mode is Phase.MISSION
    out = gcs.command(D.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, math.nan, math.nan, math.nan, 0)
    assert ack_of(out, 17).result == ACCEPTED and endpoint.mode_state.mode is Phase.HOLD


def test_pause_and_continue(fc) -> None:
    endpoint, _, gcs = fc
    out = gcs.command(D.MAV_CMD_DO_PAUSE_CONTINUE, 0)
    assert ack_of(out, 193).result == DENIED and texts(out) == ["pause denied: HOLD, no mission"]
    fly_mission(gcs)
    assert ack_of(gcs.command(D.MAV_CMD_DO_PAUSE_CONTINUE, 0), 193).result == ACCEPTED
    assert endpoint.mode_state.mode is Phase.HOLD
    assert ack_of(gcs.command(D.MAV_CMD_DO_PAUSE_CONTINUE, 1), 193).result == ACCEPTED
    assert endpoint.mode_state.mode is Phase.MISSION
    assert ack_of(gcs.command(D.MAV_CMD_DO_PAUSE_CONTINUE, 2), 193).result == DENIED  # envelope


def test_set_standard_mode(fc) -> None:
    endpoint, _, gcs = fc
    fly(gcs)
    out = gcs.command(D.MAV_CMD_DO_SET_STANDARD_MODE, D.MAV_STANDARD_MODE_ORBIT)
    assert ack_of(out, 262).result == D.MAV_RESULT_FAILED
    assert texts(out) == ["Mode denied: standard mode 2 (ORBIT) not supported"]
    out = gcs.command(D.MAV_CMD_DO_SET_STANDARD_MODE, D.MAV_STANDARD_MODE_LAND)
    assert ack_of(out, 262).result == ACCEPTED and endpoint.mode_state.mode is Phase.LAND


def test_request_available_modes_current_mode_and_monitor(fc) -> None:
    endpoint, _, gcs = fc
    out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_AVAILABLE_MODES, 0)
    assert ack_of(out, 512).result == ACCEPTED
    assert [m.mode_index for m in of_type(out, "AVAILABLE_MODES")] == [1, 2, 3, 4, 5, 6]
    for index in range(1, 7):  # QGroundControl's way: one index at a time
        out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_AVAILABLE_MODES, index)
        (message,) = of_type(out, "AVAILABLE_MODES")
        assert message.mode_index == index and message.number_modes == 6
    for index in (7, -1, 1.5, math.nan):
        out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_AVAILABLE_MODES, index)
        assert ack_of(out, 512).result == DENIED and not of_type(out, "AVAILABLE_MODES")
    out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_CURRENT_MODE)
    (current,) = of_type(out, "CURRENT_MODE")
    assert (current.standard_mode, current.custom_mode, current.intended_custom_mode) == (
        D.MAV_STANDARD_MODE_POSITION_HOLD,
        FlightMode.HOLD,
        FlightMode.HOLD,
    )
    out = gcs.command(D.MAV_CMD_REQUEST_MESSAGE, D.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR)
    assert [m.seq for m in of_type(out, "AVAILABLE_MODES_MONITOR")] == [0]
    interval = 1_000_000
    monitor = D.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR
    assert ack_of(gcs.command(511, monitor, interval), 511).result == ACCEPTED
    streamed = of_type(gcs.run(gcs.now + 3.05), "AVAILABLE_MODES_MONITOR")
    assert len(streamed) == 4, "at once, then at 1 Hz"


def test_current_mode_is_sent_on_every_change(fc) -> None:
    endpoint, _, gcs = fc
    gcs.command(400, 1)
    gcs.command(D.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
    first = of_type(gcs.run(gcs.now + 0.05), "CURRENT_MODE")
    assert [m.custom_mode for m in first] == [FlightMode.TAKEOFF]
    out = gcs.run(gcs.now + 1.5)
    assert FlightMode.HOLD in [m.custom_mode for m in of_type(out, "CURRENT_MODE")]
    gcs.command(D.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    (rtl,) = of_type(gcs.run(gcs.now + 0.05), "CURRENT_MODE")
    assert rtl.standard_mode == D.MAV_STANDARD_MODE_SAFE_RECOVERY
    assert rtl.custom_mode == rtl.intended_custom_mode == FlightMode.RTL


def test_failsafe_is_a_reason_current_mode_keeps_the_intended_mode(fc) -> None:
    endpoint, _, gcs = fc
    fly_mission(gcs)
    out = gcs.run(gcs.now + 1.5)  # no ellipse: FS_ELL_TIMEOUT 1 s, FS_ACTION HOLD (slot: 1)
    assert texts(out) == ["Failsafe: ellipse lost -> HOLD"]
    current = of_type(out, "CURRENT_MODE")[-1]  # (sent on the change, and at 0.5 Hz)
    assert (current.custom_mode, current.intended_custom_mode) == (
        FlightMode.HOLD,
        FlightMode.MISSION,
    )
    hb = of_type(gcs.run(gcs.now + 1.1), "HEARTBEAT")[-1]
    assert hb.custom_mode == FlightMode.HOLD and hb.system_status == D.MAV_STATE_CRITICAL


def test_sys_status_prearm_bit_follows_what_arm_would_do(make_fc) -> None:
    endpoint, vehicle, gcs = make_fc()

    def prearm() -> tuple[bool, bool, bool]:
        status = endpoint.build_message(D.MAVLINK_MSG_ID_SYS_STATUS, gcs.now)
        return (
            bool(status.onboard_control_sensors_present & PREARM),
            bool(status.onboard_control_sensors_enabled & PREARM),
            bool(status.onboard_control_sensors_health & PREARM),
        )

    assert prearm() == (True, True, False), "booting: ARM would be TEMPORARILY_REJECTED"
    gcs.run(gcs.now + 1.5)
    assert prearm() == (True, True, True)
    vehicle.healthy = False
    assert prearm() == (True, True, False)
    assert ack_of(gcs.command(400, 1), 400).result != ACCEPTED
    vehicle.healthy = True
    assert ack_of(gcs.command(400, 1), 400).result == ACCEPTED
    vehicle.healthy = False
    assert prearm() == (True, True, True), "always healthy while armed (the spec)"


# ---------------------------------------------------------------- RTL steering


def test_steer_home() -> None:
    radius = home_radius_m(0.1, 0.65)
    assert radius == pytest.approx(2 * 0.1 / 0.65)
    assert home_radius_m(0.0, 0.65) == 0.2
    speed, turn = steer_home(10.0, 0.0, 0.0, 0.5, radius, 0.65)  # straight ahead
    assert (speed, turn) == (pytest.approx(0.5), 0.0)
    speed, turn = steer_home(0.0, 10.0, 0.0, 0.5, radius, 0.65)  # home to the left
    assert speed == pytest.approx(0.0, abs=1e-12) and turn == 0.65
    speed, turn = steer_home(-10.0, -0.1, 0.0, 0.5, radius, 0.65)  # behind, right
    assert speed == 0.0 and turn == -0.65
    speed, _ = steer_home(radius * 1.5, 0.0, 0.0, 0.5, radius, 0.65)  # slowing down
    assert speed == pytest.approx(0.25)
