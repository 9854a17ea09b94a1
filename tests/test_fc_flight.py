"""The FC's formation flight (firmware_model/fc/flight.py) on a fake airframe.

The firmware's whole view of the hardware is ``Airframe`` (height, battery in; motion
set-points and commands out) and a wired ``VisionSensor``; here both are test doubles and
the estimator is the real one, fed by hand with a level, resting IMU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import pytest

from firmware_model.estimator import OnboardEstimator
from firmware_model.fc.flight import FormationFlight
from firmware_model.fc.hardware import VerticalMode
from firmware_model.fc.navigation import Navigation
from firmware_model.fc.telemetry import BatteryState
from firmware_model.formation import FormationGuidance
from firmware_model.mavlink import dialect
from firmware_model.modes import Behaviour

GRAVITY = 9.80665


class Fix(NamedTuple):
    t_meas_s: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float


@dataclass
class FakeAirframe:
    """Records the set-points; ``height_m`` is what its height sensor reads."""

    height_m: float = 0.0
    motions: list[tuple[bool, VerticalMode, float, float]] = field(default_factory=list)
    commands: list[tuple[float, float]] = field(default_factory=list)

    def altitude_m(self) -> float:
        return self.height_m

    def battery(self, now_s: float) -> BatteryState:
        return BatteryState(16.0, 3.0, 90)

    def set_motion(
        self, planar: bool, vertical: VerticalMode, target_alt_m: float, rate_mps: float
    ) -> None:
        self.motions.append((planar, vertical, target_alt_m, rate_mps))

    def command(self, airspeed_mps: float, turn_rate_radps: float) -> None:
        self.commands.append((airspeed_mps, turn_rate_radps))


@dataclass
class FakeVision:
    """Delivers the fixes queued in ``fixes`` at the next poll."""

    fixes: list[Fix] = field(default_factory=list)
    next_event_s: float = 0.0
    resets: list[float] = field(default_factory=list)

    def reset(self, now_s: float) -> None:
        self.resets.append(now_s)

    def poll(self, t_s: float) -> list[Fix]:
        out, self.fixes = self.fixes, []
        return out


def _flight() -> tuple[FormationFlight, FakeAirframe, FakeVision]:
    airframe, vision = FakeAirframe(), FakeVision()
    guidance = FormationGuidance(2, {3: 1.0}, 1.0, {"FORM_U0": 0.5}, leader_sysid=1)
    flight = FormationFlight(2, guidance, Navigation(OnboardEstimator(), vision), airframe)
    for name, value in {"TKO_SPEED": 0.4, "LND_SPEED": 0.2}.items():
        flight.on_param_change(name, value)
    return flight, airframe, vision


def _rest(flight: FormationFlight, vision: FakeVision, until_s: float) -> None:
    """A level IMU at rest every 5 ms and a vision fix at (1, 2, 0) every 25 ms."""
    estimator = flight.navigation.estimator
    for k in range(1, round(until_s / 0.005) + 1):
        t = k * 0.005
        estimator.predict_imu(t, 0.0, 0.0, GRAVITY, 0.0)
        if k % 5 == 0:
            vision.fixes.append(Fix(t, 1.0, 2.0, 0.0, 0.0))
        flight.step(t)


def _ellipse(seq: int, a_m: float = 3.0) -> dialect.MAVLink_message:
    return dialect.MAVLink_formation_ellipse_message(
        0, seq, 2, 1, 0.0, 0.0, 1.5, a_m, 2.0, 0.0, 0.0, 6.28, 0, 1
    )


def test_every_phase_sets_the_airframe_motion_of_the_phase() -> None:
    flight, airframe, vision = _flight()
    assert airframe.motions == [(False, VerticalMode.STILL, 0.0, 0.0)]  # power-on: idle
    assert vision.resets == [0.0]  # the navigation (and its vision input) start at 0
    _rest(flight, vision, 1.0)
    assert flight.sensor_health(1.0).estimator_ok
    assert flight.request_arm(True, 1.0).accepted
    assert flight.request_takeoff(1.5, 1.0).accepted
    airframe.height_m = 1.5
    assert flight.request_hold(2.0).accepted
    assert flight.on_ellipse(_ellipse(1), 2.0) == ""
    assert flight.request_formation((), 0, 2.0).accepted
    assert flight.request_land(3.0).accepted
    assert airframe.motions[1:] == [
        (False, VerticalMode.STILL, 0.0, 0.0),  # armed on the ground
        (False, VerticalMode.CLIMB, 1.5, 0.4),  # TKO_SPEED
        (False, VerticalMode.HOVER, 1.5, 0.0),  # hold where it is
        (True, VerticalMode.HOVER, 1.5, 0.0),  # formation: the only planar phase
        (False, VerticalMode.LAND, 0.0, 0.2),  # LND_SPEED
    ]
    assert flight.phase is Behaviour.LAND


def test_arming_needs_a_healthy_estimator_and_formation_an_ellipse() -> None:
    flight, airframe, _ = _flight()
    reply = flight.request_arm(True, 0.0)
    assert not reply.accepted and "estimator" in reply.reason
    reply = flight.request_formation((), 0, 0.0)
    assert not reply.accepted and "no ellipse" in reply.reason
    assert flight.phase is Behaviour.IDLE and len(airframe.motions) == 1


def test_guidance_steers_at_100_hz_in_formation_only_and_stops_on_a_bad_state() -> None:
    flight, airframe, vision = _flight()
    _rest(flight, vision, 1.0)
    assert airframe.commands == []  # not in formation: nothing steers
    flight.on_ellipse(_ellipse(1), 1.0)
    flight.request_formation((), 0, 1.0)
    estimator = flight.navigation.estimator
    for k in range(1, 21):  # 0.1 s of 200 Hz ticks
        t = 1.0 + k * 0.005
        estimator.predict_imu(t, 0.0, 0.0, GRAVITY, 0.0)
        flight.step(t)
    assert len(airframe.commands) == 10
    assert all(math.isfinite(u) and math.isfinite(w) for u, w in airframe.commands)
    assert flight.take_outbound(1.1)[0].get_type() == "FORMATION_NEIGHBOUR_STATE"
    flight.guidance.state[:] = math.nan  # a fault inside the control core
    flight.step(1.2)
    assert airframe.commands[-1] == (0.0, 0.0)
    assert flight.navigation_fault(1.2) == "guidance command not finite"


def test_ellipse_duplicates_are_refused_and_a_restarted_gcs_is_taken() -> None:
    flight, _, _ = _flight()
    assert flight.on_ellipse(_ellipse(5), 1.0) == ""
    path = flight.guidance.path
    assert flight.on_ellipse(_ellipse(5, a_m=4.0), 1.5) == "duplicate or reordered"
    assert flight.on_ellipse(_ellipse(6), 1.55) == ""
    assert flight.guidance.path is path  # the same ellipse again: nothing recomputed
    assert flight.on_ellipse(_ellipse(1, a_m=4.0), 3.0) == ""  # > 1 s later: a new GCS
    assert flight.guidance.path[2] == pytest.approx(4.0)
    assert flight.ellipse_seq == 1


def test_reboot_restarts_navigation_only_when_idle() -> None:
    flight, _, vision = _flight()
    _rest(flight, vision, 1.0)
    flight.on_reboot(1.0)
    assert vision.resets == [0.0, 1.0] and not flight.navigation.estimator.initialised
    _rest(flight, vision, 1.0)  # (the estimator's clock starts again)
    assert flight.request_arm(True, 1.0).accepted
    flight.on_reboot(1.0)
    assert vision.resets == [0.0, 1.0]
