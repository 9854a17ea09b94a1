"""Issue 12, part 1, the flight controller's side: one regression test per defect row.

Rows 1, 2, 8 and 15 over the sans-IO endpoint (formation_sitl.testing.endpoint); rows 2-5
and 18 over an in-process SITL (the real vehicles: estimator, guidance, physics), stepped in
simulated time with a scripted ground station and an attacker writing into an FC's downlink. The
crash rows over a real SITL subprocess are in test_sitl_hardening_e2e.py.
"""

from __future__ import annotations

import logging
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sitl_harness import free_port_block

from firmware_model import mission as fm
from firmware_model.estimator import HEALTH_DIVERGED
from firmware_model.fc import telemetry as tm
from firmware_model.fc.command_service import FcCommands
from firmware_model.fc.endpoint import NAVIGATION_CHECK_PERIOD_S
from firmware_model.formation import NEIGHBOUR_MAX_LEAD_S
from firmware_model.geodesy import GeodeticOrigin
from firmware_model.geometry import make_path
from firmware_model.mavlink import dialect, encode, heading_world_to_yaw_ned, make_mav
from firmware_model.modes import Behaviour, FailsafeAction, Phase
from firmware_model.slots import B_SEQ, B_T
from formation_sitl.testing.endpoint import FcStack, Gcs, booted, of_type, status_texts
from sitl.runtime.flash_files import store_params
from sitl.runtime.loop import PortConfig, Sitl, SitlConfig
from sitl.scenario import load_scenario
from sitl.world.dynamics import V_THETA, V_X, V_Y

D = dialect
ELLIPSE_PERIOD_S = 0.05
FORMATION = Phase.MISSION  # flying the formation mission (MISSION_START)


def decodable(fc, packets: list[bytes]) -> list:
    mav = make_mav(200, 1)
    out = []
    for packet in packets:
        out.extend(m for m in mav.parse_buffer(packet) or [] if m.get_type() != "BAD_DATA")
    assert len(out) == len(packets)
    return out


# ---------------------------------------------------------------- sans-IO endpoint


def flying(tmp_path: Path, **kwargs):
    """An endpoint with the fake vehicle in FORMATION (ellipses at 20 Hz until now)."""
    fc, vehicle, gcs = booted(tmp_path, **kwargs)
    gcs.command(D.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command(D.MAV_CMD_MISSION_START, 0, 0)
    gcs.run(gcs.now + 3.0, ellipse=True)
    assert fc.mode_state.mode is FORMATION
    return fc, vehicle, gcs


@pytest.mark.parametrize("param1", [-1.0, 65536.0, 1e30, math.nan, math.inf, 2.5])
@pytest.mark.parametrize("kind", ["COMMAND_LONG", "COMMAND_INT"])
def test_row1_get_message_interval_out_of_range_is_denied(fc: FcStack, param1, kind) -> None:
    endpoint, _, gcs = fc
    command = D.MAV_CMD_GET_MESSAGE_INTERVAL
    if kind == "COMMAND_LONG":
        msg = D.MAVLink_command_long_message(1, 1, command, 0, param1, 0, 0, 0, 0, 0, 0)
    else:
        msg = D.MAVLink_command_int_message(1, 1, 0, command, 0, 0, param1, 0, 0, 0, 0, 0, 0)
    replies = gcs.send(msg)  # (this raised struct.error out of handle_datagram)
    (ack,) = of_type(replies, "COMMAND_ACK")
    assert ack.result == D.MAV_RESULT_DENIED
    assert not of_type(replies, "MESSAGE_INTERVAL")
    (text,) = status_texts(replies)
    assert "GET_MESSAGE_INTERVAL.param1" in text
    assert endpoint.commands.out_of_envelope.counts["GET_MESSAGE_INTERVAL.param1"] == 1
    # and the FC goes on serving: a valid request is answered
    out = gcs.command(command, D.MAVLINK_MSG_ID_HEARTBEAT)
    assert of_type(out, "MESSAGE_INTERVAL")[0].interval_us == 1_000_000


def test_row1_message_interval_replies_always_fit_their_int32(fc: FcStack) -> None:
    """An interval longer than 2^31 - 1 us (a legal SR_* rate of 1e-5 Hz) saturates."""
    endpoint, _, gcs = fc
    gcs.send(D.MAVLink_param_set_message(1, 1, b"SR_STATUS_HZ", 1e-5, D.MAV_PARAM_TYPE_REAL32))
    out = gcs.command(D.MAV_CMD_GET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_FORMATION_STATUS)
    assert of_type(out, "MESSAGE_INTERVAL")[0].interval_us == 2**31 - 1
    out = gcs.command(D.MAV_CMD_SET_MESSAGE_INTERVAL, D.MAVLINK_MSG_ID_ATTITUDE, 2.0**31)
    assert of_type(out, "COMMAND_ACK")[0].result == D.MAV_RESULT_DENIED


def absurd_ellipse(seq: int, target: int, a: float = 3.4e38, cx: float = 3.4e38) -> object:
    return D.MAVLink_formation_ellipse_message(
        0, seq, target, 1, cx, -cx, 1.0, a, a, 0.0, 0.0, 6.0, 9, 1
    )


def test_row2_absurd_finite_ellipse_is_dropped_and_counted(tmp_path: Path, caplog) -> None:
    fc, vehicle, gcs = flying(tmp_path)
    used = len(vehicle.ellipses)
    last = fc.mode_state.last_ellipse_s
    with caplog.at_level(logging.WARNING):
        for k in range(5):
            gcs.send(absurd_ellipse(10_000 + k, fc.sysid), gcs.now + 0.01)
    assert len(vehicle.ellipses) == used  # never reached the vehicle
    assert fc.mode_state.last_ellipse_s == last  # nor the loss timer
    assert fc.stats.dropped["FORMATION_ELLIPSE.center_x"] == 5
    assert sum("FORMATION_ELLIPSE.center_x" in r.getMessage() for r in caplog.records) == 1
    decodable(fc, fc.tick(gcs.now + 0.02))


def test_row2_tick_output_that_cannot_be_encoded_is_counted_not_raised(fc: FcStack) -> None:
    """The FC's own output must never raise out of tick: a vehicle message with a value
    its field cannot hold (NEIGHBOUR_STATE seq beyond uint32, x beyond float32) and a
    builder that raises are counted and left out; the rest goes out."""
    endpoint, vehicle, gcs = fc
    bad = D.MAVLink_formation_neighbour_state_message(1, 2**40, 1e39, 0, 0, 0, 0, 0, 0, 0, 0)
    good = D.MAVLink_formation_neighbour_state_message(1, 7, 1.0, 0, 0, 0, 0, 0, 0, 0, 0)
    vehicle.outbound = [bad, good]

    def broken(now_s: float):
        raise ArithmeticError("a model failed")

    vehicle.formation_status = broken  # type: ignore[method-assign]
    out = decodable(endpoint, endpoint.tick(gcs.now + 0.5))
    assert [m.seq for m in of_type(out, "FORMATION_NEIGHBOUR_STATE")] == [7]
    assert endpoint.stats.dropped["encode FORMATION_NEIGHBOUR_STATE"] == 1
    assert endpoint.stats.dropped["build FORMATION_STATUS"] == 1
    assert of_type(decodable(endpoint, endpoint.tick(gcs.now + 1.5)), "HEARTBEAT")


def test_row2_telemetry_saturates_absurd_model_values(tmp_path: Path) -> None:
    """Telemetry builders clamp model numbers to their wire types (float32, uint32,
    int32 lat/lon), so an absurd state is reported, never unencodable."""
    data = tm.FormationStatusData(path_error=1e39, arc_error=-1e300, trigger_count=2**40)
    msg = tm.formation_status(data, 5)
    (back,) = decodable(None, [encode(msg, make_mav(1, 1))])
    assert back.path_error == pytest.approx(3.4028235e38) and back.arc_error < -3.4e38
    assert back.trigger_count == 2**32 - 1
    state = tm.VehicleState(position_m=(1e39, -1e39, 1e39), velocity_mps=(1e39, 0, 0))
    decodable(None, [encode(tm.local_position_ned(state, 1), make_mav(1, 1))])
    home = tm.home_position((1e12, -1e12, 1e12), 0, GeodeticOrigin())
    (back,) = decodable(None, [encode(home, make_mav(1, 1))])
    assert abs(back.latitude) <= 900_000_000 and abs(back.longitude) <= 1_800_000_000


@pytest.mark.parametrize(
    ("item", "code"),
    [
        (fm.orbit_item(2, 0.0, 0.0, 3.0, 1e-30, 0.0, 0.0, 1.5), D.MAV_MISSION_INVALID_PARAM2),
        (fm.orbit_item(2, 0.0, 0.0, 0.05, 2.0, 0.0, 0.0, 1.5), D.MAV_MISSION_INVALID_PARAM1),
        (fm.orbit_item(2, 2e4, 0.0, 3.0, 2.0, 0.0, 0.0, 1.5), D.MAV_MISSION_INVALID_PARAM6_Y),
        (fm.orbit_item(2, 0.0, -2e5, 3.0, 2.0, 0.0, 0.0, 1.5), D.MAV_MISSION_INVALID_PARAM5_X),
    ],
)
def test_mission_orbit_outside_the_path_model_is_refused(item, code) -> None:
    """The mission's ellipse has the path model's limits too: a 1e-30 m axis made
    make_path overflow when the formation started (inside the FC's tick)."""
    assert fm.validate_item(item).result == code
    with pytest.raises(ValueError):
        make_path(*item.world_xy(), item.param1, item.param2, item.param3, -1)


def test_row8_invalid_ellipses_never_refresh_the_loss_timer(tmp_path: Path) -> None:
    """NaN / zero / negative axes at 20 Hz after the last valid ellipse, then silence: the
    ellipse-loss failsafe fires FS_ELL_TIMEOUT after the last valid one."""
    fc, vehicle, gcs = flying(tmp_path)
    last_valid = gcs.now
    invalid = [(math.nan, 2.0), (0.0, 2.0), (-3.0, 2.0), (3.0, math.inf)]
    t = last_valid
    while fc.mode_state.mode is FORMATION and t < last_valid + 5.0:
        t += ELLIPSE_PERIOD_S
        a, b = invalid[round(t / ELLIPSE_PERIOD_S) % len(invalid)]
        gcs.ellipse_seq += 1
        msg = D.MAVLink_formation_ellipse_message(
            0, gcs.ellipse_seq, 1, 1, 0.0, 0.0, 1.5, a, b, 0.0, 0.0, 6.2, 200, 1
        )
        gcs.send(msg, t)
        gcs.heartbeat(t)
        gcs.run(t + ELLIPSE_PERIOD_S - 0.01, heartbeat=False)
    assert fc.mode_state.mode is Phase.FAILSAFE
    assert fc.mode_state.failsafe_reason == "ellipse lost"
    timeout = fc.mode_config.ellipse_timeout_s
    assert timeout < fc.mode_state.entered_s - last_valid <= timeout + 0.1
    assert sum(fc.stats.dropped[f"FORMATION_ELLIPSE.{f}"] for f in ("semi_major", "semi_minor"))
    assert fc.stats.dropped_total == sum(fc.stats.dropped.values()) > 15


def test_row15_vision_yaw_inf_is_dropped_with_one_warning(fc: FcStack, caplog) -> None:
    endpoint, vehicle, gcs = fc
    fix = D.MAVLink_vision_position_estimate_message(1, 1.0, 2.0, -1.0, 0.0, 0.0, math.inf)
    with caplog.at_level(logging.DEBUG):
        for _ in range(100):
            gcs.send(fix, gcs.now + 0.02)
    assert vehicle.vision == []
    assert endpoint.stats.dropped["VISION_POSITION_ESTIMATE.yaw"] == 100
    assert endpoint.stats.handler_errors == 0
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "VISION_POSITION_ESTIMATE.yaw" in warnings[0].getMessage()
    assert not any(r.exc_info for r in caplog.records)


def test_navigation_fault_fails_safe_and_is_announced(tmp_path: Path) -> None:
    """The endpoint hands the vehicle's navigation fault to the mode machine at once and
    FORMATION_STATUS reads FAILSAFE, never IN_FORMATION; FS_ACTION CONTINUE lands."""
    fc, vehicle, gcs = flying(tmp_path)
    gcs.send(D.MAVLink_param_set_message(1, 1, b"FS_ACTION", 0, D.MAV_PARAM_TYPE_INT32))
    vehicle.status = tm.FormationStatusData(formation_state=D.FORMATION_STATE_IN_FORMATION)
    vehicle.fault = "no vision fix (dead reckoning)"
    out = gcs.run(gcs.now + NAVIGATION_CHECK_PERIOD_S + 0.02, ellipse=True)
    assert fc.mode_state.mode is Phase.FAILSAFE
    assert fc.mode_state.failsafe_action is FailsafeAction.LAND
    assert vehicle.behaviour is Behaviour.LAND
    texts = [m.text for m in of_type(out, "STATUSTEXT")]
    assert "Navigation: no vision fix (dead reckoning)" in texts
    assert any(t.startswith("Failsafe: no vision fix") and t.endswith("LAND") for t in texts)
    status = fc.build_message(D.MAVLINK_MSG_ID_FORMATION_STATUS, gcs.now)
    assert status.formation_state == D.FORMATION_STATE_FAILSAFE
    vehicle.fault = ""
    out = gcs.run(gcs.now + NAVIGATION_CHECK_PERIOD_S + 0.02, ellipse=True)
    assert any(m.text.startswith("Navigation OK") for m in of_type(out, "STATUSTEXT"))
    assert fc.mode_state.failsafe_action is FailsafeAction.LAND  # landing goes on


# ---------------------------------------------------------------- in-process SITL


class Lab:
    """The lab fleet in process (no link emulation), stepped in simulated time, with a
    scripted ground station (FORMATION_ELLIPSE 20 Hz, HEARTBEAT 1 Hz, and with
    ``vision="mavlink"`` VISION_POSITION_ESTIMATE 40 Hz from the truth) and attackers."""

    def __init__(self, tmp: Path, *, vision: str = "internal", fs_action: int | None = None):
        flash = tmp / "flash"
        if fs_action is not None:
            for sysid in range(1, 6):
                store_params(flash, sysid, {"FS_ACTION": float(fs_action)})
        base = free_port_block(11)
        self.sitl = Sitl(
            SitlConfig(
                scenario=load_scenario("lab"),
                flash_dir=flash,
                vehicles=5,
                ports=PortConfig(api_base=base, local_base=base + 5, gcs_port=base + 10),
                start_at_s=2.0,
                links_bypass=True,
                truth_metrics=False,
                vision=vision,
            )
        )
        self.mavs: dict[int, object] = {255: make_mav(255, 190)}
        self.gcs_alive = True
        self.vision = vision == "mavlink"
        self.seq = 0
        self._next_ellipse_s = 0.0
        self._next_vision_s = 0.0
        self.last_fix_s = -math.inf

    def close(self) -> None:
        self.sitl.close()

    @property
    def now(self) -> float:
        return self.sitl.clock.now_s

    def unit(self, sysid: int):
        return self.sitl.fleet.units[sysid - 1]

    def send(self, sysid: int, msg, src: int = 255) -> None:
        """``msg`` into FC ``sysid``'s downlink, as system ``src``."""
        mav = self.mavs.setdefault(src, make_mav(src, 1))
        self.sitl.medium.to_fc(sysid - 1, self.now, encode(msg, mav))
        mav.seq = (mav.seq + 1) % 256

    def _ground_station(self) -> None:
        now = self.now
        if now + 1e-9 >= self._next_ellipse_s:
            self._next_ellipse_s += ELLIPSE_PERIOD_S
            self.seq += 1
            hb = D.MAVLink_heartbeat_message(D.MAV_TYPE_GCS, 8, 0, 0, 4, 3)
            for sysid in range(1, 6):
                ellipse = D.MAVLink_formation_ellipse_message(
                    0, self.seq, sysid, 1, 0.0, 0.0, 1.5, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
                )
                self.send(sysid, ellipse)
                if self.seq % 20 == 1:
                    self.send(sysid, hb)
        if self.vision and now + 1e-9 >= self._next_vision_s:
            self._next_vision_s += 0.025
            self.last_fix_s = now
            for sysid in range(1, 6):
                body = self.unit(sysid).body
                state = body.state
                fix = D.MAVLink_vision_position_estimate_message(
                    round(now * 1e6), float(state[V_Y]), float(state[V_X]), -body.z_m,
                    0.0, 0.0, heading_world_to_yaw_ned(float(state[V_THETA])),
                )  # fmt: skip
                self.send(sysid, fix)

    def run_until(self, t_s: float, each=None) -> None:
        while self.now < t_s - 1e-9:
            if self.gcs_alive:
                self._ground_station()
            self.sitl.step()
            if each is not None:
                each(self)

    def in_formation(self) -> None:
        self.run_until(8.0)
        assert [self.unit(s).endpoint.mode_state.mode for s in range(1, 6)] == [FORMATION] * 5


@pytest.fixture
def lab(tmp_path: Path):
    fleet = Lab(tmp_path)
    yield fleet
    fleet.close()


def finite_flight(fleet: Lab, sysid: int):
    """A per-step check that FC ``sysid`` is never flown on a non-finite state."""

    def check(f: Lab) -> None:
        unit = f.unit(sysid)
        assert np.isfinite(unit.flight.navigation.estimate(f.now)).all()
        assert np.isfinite(f.sitl.fleet.physics.commands[sysid - 1]).all()

    return check


def status(fleet: Lab, sysid: int):
    return fleet.unit(sysid).endpoint.build_message(D.MAVLINK_MSG_ID_FORMATION_STATUS, fleet.now)


def test_row2_absurd_ellipse_leaves_the_flying_fc_on_its_path(lab: Lab) -> None:
    lab.in_formation()
    fc3 = lab.unit(3)
    path = fc3.flight.guidance.path.copy()
    lab.send(3, absurd_ellipse(10**6, 3))  # (float32 overflow packing NEIGHBOUR_STATE)
    lab.run_until(lab.now + 3.0, finite_flight(lab, 3))
    np.testing.assert_array_equal(fc3.flight.guidance.path, path)
    assert fc3.endpoint.stats.dropped["FORMATION_ELLIPSE.center_x"] == 1
    assert fc3.endpoint.mode_state.mode is FORMATION
    assert not [c for c in fc3.endpoint.stats.dropped if c.startswith(("encode", "build"))]


def test_row3_absurd_vision_fixes_are_dropped_and_never_reset_the_estimator(lab: Lab) -> None:
    lab.in_formation()
    fc3 = lab.unit(3)
    fix = D.MAVLink_vision_position_estimate_message(0, 3e38, 3e38, -1.5, 0.0, 0.0, 0.0)
    end = lab.now + 2.0
    while lab.now < end:  # 50 Hz for 2 s
        lab.send(3, fix)
        lab.run_until(lab.now + 0.02, finite_flight(lab, 3))
    assert fc3.endpoint.stats.dropped["VISION_POSITION_ESTIMATE.x"] == 100
    assert fc3.flight.navigation.estimator.resets == 0
    assert fc3.endpoint.mode_state.mode is FORMATION
    assert abs(fc3.flight.navigation.estimate(lab.now).x_m) < 4.0
    assert status(lab, 3).formation_state == D.FORMATION_STATE_IN_FORMATION


def test_row3_false_fixes_inside_the_envelope_are_gated_out(lab: Lab) -> None:
    """Fixes a plausible 9 km away among the real ones: the estimator's gate rejects every
    one of them, the real fixes keep it on track (no reset), the FC flies on."""
    lab.in_formation()
    fc3 = lab.unit(3)
    estimator = fc3.flight.navigation.estimator
    rejected = estimator.vision_rejected
    fix = D.MAVLink_vision_position_estimate_message(0, 9000.0, 9000.0, -1.5, 0.0, 0.0, 0.0)
    end = lab.now + 2.0
    while lab.now < end:
        lab.send(3, fix)
        lab.run_until(lab.now + 0.02, finite_flight(lab, 3))
        assert not fc3.flight.navigation.health_bits(lab.now) & HEALTH_DIVERGED
    assert estimator.vision_rejected - rejected == 100 and estimator.resets == 0
    assert fc3.endpoint.mode_state.mode is FORMATION
    assert abs(fc3.flight.navigation.estimate(lab.now).x_m) < 4.0


def test_row4_neighbour_state_with_nan_slot_is_dropped(lab: Lab) -> None:
    lab.in_formation()
    fc3 = lab.unit(3)
    forged = D.MAVLink_formation_neighbour_state_message(
        round(lab.now * 1e6), 10**6, 0.0, 2.0, 0.5, 0.0, 0.0, 0.5, 1.0, 1, 1, math.nan, math.nan
    )
    lab.send(3, forged, src=4)
    lab.run_until(lab.now + 10.0, finite_flight(lab, 3))
    assert fc3.endpoint.stats.dropped["FORMATION_NEIGHBOUR_STATE.slot"] == 1
    assert fc3.endpoint.mode_state.mode is FORMATION
    assert abs(fc3.flight.navigation.estimate(lab.now).z_m - 1.5) < 0.1
    assert fc3.flight.navigation_fault(lab.now) == ""
    assert status(lab, 3).formation_state == D.FORMATION_STATE_IN_FORMATION


def test_row4_a_non_finite_guidance_command_is_never_flown(lab: Lab) -> None:
    """Second line: should the guidance compute NaN anyway (here a NaN put into its slot
    table by hand), the vehicle stops at once and the FC fails safe at its next check."""
    lab.in_formation()
    fc3 = lab.unit(3)
    fc3.flight.guidance._nb_slot[:] = math.nan
    lab.run_until(lab.now + NAVIGATION_CHECK_PERIOD_S + 0.02, finite_flight(lab, 3))
    assert fc3.endpoint.mode_state.mode is Phase.FAILSAFE
    assert "guidance command not finite" in fc3.endpoint.mode_state.failsafe_reason
    assert fc3.flight.phase is Behaviour.HOLD
    assert status(lab, 3).formation_state == D.FORMATION_STATE_FAILSAFE


@pytest.mark.parametrize("forged_time", ["2^63 us", "now"])
def test_row5_a_forged_seq_and_time_cannot_poison_the_neighbour_stream(
    lab: Lab, forged_time: str
) -> None:
    lab.in_formation()
    fc3 = lab.unit(3)
    track = fc3.flight.guidance.neighbours[4]
    time_usec = 2**63 if forged_time == "2^63 us" else round(lab.now * 1e6)
    forged = D.MAVLink_formation_neighbour_state_message(
        time_usec, 2**32 - 1, 0.0, 2.0, 0.5, 0.0, 0.0, 0.5, 1.0, 1, 1, -0.5, math.nan
    )
    lab.send(3, forged, src=4)
    lab.run_until(lab.now + 0.01)
    attack_s, heard = lab.now, track.received
    if forged_time == "2^63 us":
        cause = "FORMATION_NEIGHBOUR_STATE: time outside the receiver's window"
        assert fc3.endpoint.stats.dropped[cause] == 1
    else:  # plausible, so it is stored; it must not outrank what comes next
        assert track.broadcast[B_SEQ] == 2**32 - 1
    worst_arc = 0.0

    def watch(f: Lab) -> None:
        nonlocal worst_arc
        if f.now > attack_s + 2.0:
            worst_arc = max(worst_arc, abs(status(f, 3).arc_error))

    lab.run_until(lab.now + 10.0, watch)
    assert track.received >= heard + 5  # the real neighbour is heard again
    assert track.broadcast[B_SEQ] < 2**32 - 1 and track.broadcast[B_T] > attack_s
    assert lab.now - track.broadcast[B_T] < 5.0
    # The lab is still forming 10-18 s after its start: unattacked, this follower's worst arc
    # error there is 0.382 m with the lab's defaults (the run is deterministic); the forged
    # message, stored as "now", adds 0.08 m (0.458 m); a poisoned stream gave 5.9 m.
    assert worst_arc < 0.6
    assert fc3.endpoint.mode_state.mode is FORMATION
    future = D.MAVLink_formation_neighbour_state_message(
        round((lab.now + 2 * NEIGHBOUR_MAX_LEAD_S) * 1e6), 1, 0, 2, 0, 0, 0, 0, 0, 0, 1, -0.5, 0
    )
    lab.send(3, future, src=4)
    lab.run_until(lab.now + 0.01)
    assert fc3.endpoint.stats.dropped[
        "FORMATION_NEIGHBOUR_STATE: time outside the receiver's window"
    ] == (2 if forged_time == "2^63 us" else 1)


def test_row18_gcs_gone_with_continue_lands_after_the_dead_reckoning_limit(tmp_path: Path) -> None:
    """The ground station (ellipses, heartbeats and the only vision fixes) is killed with
    FS_ACTION = CONTINUE: the ellipse failsafe flies on, but after FS_VIS_TIMEOUT without a
    fix the estimate is DIVERGED and every FC lands, never reporting IN_FORMATION."""
    fleet = Lab(tmp_path, vision="mavlink", fs_action=0)
    try:
        fleet.in_formation()
        fleet.run_until(12.0)
        fleet.gcs_alive = False
        killed_s, last_fix_s = fleet.now, fleet.last_fix_s
        units = [fleet.unit(s) for s in range(1, 6)]
        landing_s: dict[int, float] = {}
        errors: dict[int, float] = {}

        def watch(f: Lab) -> None:
            for unit in units:
                sysid = unit.endpoint.sysid
                state = unit.endpoint.mode_state
                if state.navigation_fault:
                    assert status(f, sysid).formation_state != D.FORMATION_STATE_IN_FORMATION
                if sysid not in landing_s and state.failsafe_action is FailsafeAction.LAND:
                    landing_s[sysid] = f.now
                    est = unit.flight.navigation.estimate(f.now)
                    body = unit.body.state
                    errors[sysid] = math.hypot(est.x_m - body[V_X], est.y_m - body[V_Y])

        fleet.run_until(killed_s + 1.5, watch)
        assert all(u.endpoint.mode_state.mode is Phase.FAILSAFE for u in units)
        assert all(u.flight.phase is Behaviour.FORMATION for u in units)  # CONTINUE flies on
        fleet.run_until(killed_s + 12.0, watch)
        limit = units[0].flight.navigation.estimator.config.max_dead_reckoning_s
        assert limit == 2.0  # FS_VIS_TIMEOUT's default reached the estimator
        for unit in units:
            sysid = unit.endpoint.sysid
            late = NAVIGATION_CHECK_PERIOD_S + 0.03
            assert last_fix_s + limit < landing_s[sysid] <= last_fix_s + limit + late, sysid
            assert errors[sysid] < 0.05  # (0.99 m after 22 s when nothing stopped it)
            assert unit.endpoint.mode_state.mode is Phase.STANDBY  # landed, disarmed
            assert "no vision fix" in unit.endpoint.mode_state.failsafe_reason
    finally:
        fleet.close()


def test_fs_vis_timeout_parameter_sets_the_dead_reckoning_limit(lab: Lab) -> None:
    gcs = Gcs(lab.unit(2).endpoint)
    gcs.now = lab.now
    out = gcs.send(D.MAVLink_param_set_message(2, 1, b"FS_VIS_TIMEOUT", 5.0, 9))
    assert of_type(out, "PARAM_VALUE")[0].param_value == 5.0
    assert lab.unit(2).flight.navigation.estimator.config.max_dead_reckoning_s == 5.0
    out = gcs.send(D.MAVLink_param_set_message(2, 1, b"FS_VIS_TIMEOUT", 0.0, 9))  # no "off"
    assert of_type(out, "PARAM_VALUE")[0].param_value == 5.0


# ---------------------------------------------------------------- valid-CRC absurd packets

HANDLED = sorted(
    msg_id
    for msg_id, msgtype in D.mavlink_map.items()
    if msgtype.msgname
    in {
        "HEARTBEAT", "TIMESYNC", "COMMAND_LONG", "COMMAND_INT", "REQUEST_DATA_STREAM",
        "SET_MODE", "FORMATION_ELLIPSE", "FORMATION_NEIGHBOUR_STATE",
        "VISION_POSITION_ESTIMATE", "ODOMETRY", "ATT_POS_MOCAP", "PARAM_REQUEST_LIST",
        "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
        "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK",
        "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT",
    }
)  # fmt: skip


def absurd_packet(mav, msg_id: int, payload: bytes, command: int | None) -> bytes:
    """A valid-CRC packet of ``msg_id`` whose fields are ``payload``'s bytes (any float bit
    pattern: NaN, inf, +-3.4e38, denormals; integers over their whole range), addressed
    to FC 1 (and, for commands, carrying ``command``)."""
    msgtype = D.mavlink_map[msg_id]
    body = payload[: msgtype.unpacker.size].ljust(msgtype.unpacker.size, b"\0")
    header = struct.pack("<BBBBBBBHB", 0xFD, len(body), 0, 0, 0, 255, 190, msg_id & 0xFFFF, 0)
    crc = D.x25crc(header[1:] + body)
    crc.accumulate(bytes([msgtype.crc_extra]))
    msg = mav.decode(bytearray(header + body + struct.pack("<H", crc.crc)))
    for name in ("target_system", "target_component"):
        if hasattr(msg, name):
            setattr(msg, name, 1)
    if command is not None and hasattr(msg, "command"):
        msg.command = command
    return msg.pack(mav)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(
        st.tuples(
            st.sampled_from(HANDLED),
            st.binary(min_size=0, max_size=255),
            st.sampled_from([None, *sorted(FcCommands(None).table())]),
        ),
        min_size=1,
        max_size=12,
    )
)
def test_valid_crc_absurd_packets_never_raise_and_replies_always_encode(
    tmp_path_factory, packets
) -> None:
    fc, _, gcs = flying(tmp_path_factory.mktemp("fuzz"))
    mav = make_mav(255, 190)
    for msg_id, payload, command in packets:
        data = absurd_packet(mav, msg_id, payload, command)
        decodable(fc, fc.handle_datagram(data, gcs.now))
        gcs.now += 0.01
        decodable(fc, fc.tick(gcs.now))
    assert fc.stats.handler_errors == 0
    assert not fc.commands.handler_errors.counts
    assert not [c for c in fc.stats.dropped if c.startswith(("encode", "build"))]
