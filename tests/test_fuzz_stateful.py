"""Stateful fuzzing (issue 12, part 4): Hypothesis state machines drive the parsers,
services and readers with genuine and absurd input interleaved, and check after every step
that no exception escaped, that state changed only by valid commands, and that nothing
became non-finite.

* ``FcMachine``: one FC endpoint (MAVLink parser, parameter, mission and command services,
  mode machine) on the real flight software (estimator, guidance, navigation) with a fake
  airframe: valid-CRC messages with absurd values of every type the FC handles
  (benchmarks/fuzz_messages.py), mutated packets, random bytes, valid parameter sets,
  a flight into formation, time.
* ``ParamServiceMachine`` / ``MissionServiceMachine``: the services' state through the
  endpoint with reboots: values always valid, flash equal to RAM, missions all or nothing.
* ``ViconMachine``: the GCS's Vicon receiver under a genuine stream and absurd datagrams.
* ``RegistryMachine``: the GCS's vehicle table under forged and absurd traffic.
* ``WplEditMachine``: a valid QGC WPL file edited line by line with nasty values.

The whole module runs in well under a minute (``stateful_step_count`` 30-50).
"""

from __future__ import annotations

import math
import random
import struct
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import (
    RuleBasedStateMachine,
    initialize,
    invariant,
    precondition,
    rule,
)

from firmware_model.estimator import OnboardEstimator
from firmware_model.fc.endpoint import FlightControllerEndpoint
from firmware_model.fc.fc_params import all_params
from firmware_model.fc.flash import MemoryFlash, MissionFlash, ParamFlash
from firmware_model.fc.flight import FormationFlight
from firmware_model.fc.hardware import VerticalMode
from firmware_model.fc.navigation import Navigation
from firmware_model.fc.telemetry import BatteryState
from firmware_model.formation import FormationGuidance
from firmware_model.mavlink import dialect, make_mav, param_encoding
from firmware_model.mission import (
    MissionItem,
    land_item,
    orbit_item,
    slot_item,
    takeoff_item,
    validate_mission,
)
from firmware_model.modes import Behaviour
from firmware_model.params import CONTROL_PARAM_BY_NAME, validate_values
from formation_sitl.testing.endpoint import GCS_COMPID, GCS_SYSID, Gcs, booted
from gcs.operator.mission_limits import mission_problem
from gcs.operator.wpl import MissionFileError, format_wpl, parse_wpl
from gcs.vehicles import VehicleRegistry
from gcs.vicon_client import ViconReceiver

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from fuzz_messages import AbsurdMessages, mutate, random_bytes, vicon_datagram  # noqa: E402

GRAVITY = 9.80665
SETTINGS = settings(
    max_examples=10,
    stateful_step_count=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
TABLE = all_params()
TABLE_BY_NAME = {p.name: p for p in TABLE}
FLOAT_PARAMS = [p for p in TABLE if p.kind == "float" and not p.choices]


def f32(value: float) -> float:
    return struct.unpack("<f", struct.pack("<f", value))[0]


def valid_value(definition, u: float) -> float:
    """A float32-exact value inside the parameter's range, at fraction ``u`` of it."""
    value = f32(definition.min + u * (definition.max - definition.min))
    return min(max(value, f32(definition.min)), f32(definition.max))


def as_stored(definition, wire_value: float) -> float:
    """What the FC keeps for an accepted float32 ``wire_value``: a value that rounds onto a
    bound is the bound itself (param_service._snap_to_bounds)."""
    for bound in (definition.min, definition.max):
        if f32(bound) == wire_value:
            return float(bound)
    return definition.validate(wire_value)


def after_set(values: dict[str, float], name: str, wire_value: float) -> dict[str, float]:
    """The parameters after a PARAM_SET of ``name``: the value if it is valid (range, and
    the control table's cross rules such as FORM_UMIN <= FORM_UMAX), else unchanged."""
    try:
        new = {**values, name: as_stored(TABLE_BY_NAME[name], wire_value)}
        if name in CONTROL_PARAM_BY_NAME:
            validate_values({k: v for k, v in new.items() if k in CONTROL_PARAM_BY_NAME})
    except (KeyError, ValueError):
        return values
    return new


# ---------------------------------------------------------------- the FC on real flight software


class FakeAirframe:
    """Records the set-points; its height sensor reads ``height_m``."""

    def __init__(self) -> None:
        self.height_m = 0.0
        self.vz_mps = 0.0
        self.motions: list[tuple[bool, VerticalMode, float, float]] = []
        self.commands: list[tuple[float, float]] = []

    def altitude_m(self) -> float:
        return self.height_m

    def battery(self, now_s: float) -> BatteryState:
        return BatteryState(16.0, 3.0, 90)

    def set_motion(self, planar, vertical, target_alt_m, rate_mps) -> None:
        self.motions.append((planar, vertical, target_alt_m, rate_mps))

    def command(self, airspeed_mps: float, turn_rate_radps: float) -> None:
        self.commands.append((airspeed_mps, turn_rate_radps))

    def move(self, dt_s: float) -> float:
        """Climb or descend at the commanded rate (the planar position stays put); the
        vertical acceleration of the step, for the IMU."""
        vz = 0.0
        if self.motions:
            _, vertical, target_m, rate_mps = self.motions[-1]
            if vertical is VerticalMode.CLIMB and self.height_m < target_m:
                vz = min(rate_mps, (target_m - self.height_m) / dt_s)
            elif vertical is VerticalMode.LAND and self.height_m > 0.0:
                vz = -min(rate_mps, self.height_m / dt_s)
        self.height_m += vz * dt_s
        accel, self.vz_mps = (vz - self.vz_mps) / dt_s, vz
        return accel


class Fix(NamedTuple):
    t_meas_s: float
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float


class RestingVision:
    """A vision fix at (1, 2, height) every 25 ms: the vehicle stands still."""

    def __init__(self, airframe: FakeAirframe) -> None:
        self.airframe = airframe
        self.next_event_s = 0.0

    def reset(self, now_s: float) -> None:
        self.next_event_s = now_s

    def poll(self, t_s: float) -> list[Fix]:
        out = []
        while self.next_event_s <= t_s:
            out.append(Fix(self.next_event_s, 1.0, 2.0, self.airframe.height_m, 0.0))
            self.next_event_s += 0.025
        return out


def fc_fuzzer(endpoint: FlightControllerEndpoint, seed: int) -> AbsurdMessages:
    return AbsurdMessages(
        sorted(endpoint.port.handled),
        endpoint.sysid,
        endpoint.compid,
        source=(GCS_SYSID, GCS_COMPID),
        command_ids=sorted(endpoint.commands.supported) + [0, 1, 65535],
        param_names=[p.name for p in TABLE] + ["BOGUS"],
        seed=seed,
    )


class FcMachine(RuleBasedStateMachine):
    @initialize(seed=st.integers(0, 2**32 - 1))
    def boot(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.airframe = FakeAirframe()
        guidance = FormationGuidance(2, {3: 1.0}, 1.0, {"FORM_U0": 0.5}, leader_sysid=1)
        navigation = Navigation(OnboardEstimator(), RestingVision(self.airframe))
        self.flight = FormationFlight(2, guidance, navigation, self.airframe)
        self.flash = MemoryFlash()
        self.fc = FlightControllerEndpoint(2, self.flight, self.flash)
        self.gcs = Gcs(self.fc)
        self.now = 0.0
        self.fuzz = fc_fuzzer(self.fc, seed)
        self.genuine = [self.gcs.encode(m) for m in self._genuine_messages()]
        self.params = dict(self.fc.params.values)
        self.mission = self.fc.missions.items
        self.next_heartbeat_s = 0.0
        self.gcs.send(dialect.MAVLink_param_set_message(2, 1, b"TKO_SPEED", 5.0, 9))
        self.params["TKO_SPEED"] = 5.0  # a quick climb keeps the machine fast
        self.advance(1.2)

    def _genuine_messages(self) -> list:
        return [
            dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
            dialect.MAVLink_param_request_list_message(2, 1),
            dialect.MAVLink_param_set_message(2, 1, b"FORM_K1", 0.05, 9),
            dialect.MAVLink_formation_ellipse_message(
                0, 1, 2, 1, 0.0, 0.0, 1.5, 3.0, 2.0, 0.0, 0.0, 6.28, 0, 1
            ),
            dialect.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
            dialect.MAVLink_vision_position_estimate_message(1, 1.0, 2.0, 0.0, 0, 0, 0),
            dialect.MAVLink_mission_count_message(2, 1, 3, 0),
        ]

    def _send(self, data: bytes) -> None:
        self.gcs.send_raw(data, self.now)

    def advance(self, duration_s: float) -> None:
        """IMU at rest every 5 ms, the flight software's step, the endpoint's tick."""
        estimator = self.flight.navigation.estimator
        for k in range(max(2, round(duration_s / 0.005))):
            self.now += 0.005
            accel = self.airframe.move(0.005)
            estimator.predict_imu(self.now, 0.0, 0.0, GRAVITY + accel, 0.0)
            self.flight.step(self.now)
            if k % 2:
                self.fc.tick(self.now)  # its output: encoded, not needed here

    @rule(duration_s=st.sampled_from([0.05, 0.1, 0.5]))
    def time_passes(self, duration_s: float) -> None:
        self.fly(duration_s)

    @rule(n=st.integers(1, 20))
    def absurd_messages(self, n: int) -> None:
        for _ in range(n):
            name, values, data = self.fuzz.random_message()
            self._send(data)
            self._expect_param(name, values)
            self._expect_mission(name)

    @rule(n=st.integers(1, 20))
    def mutated_packets(self, n: int) -> None:
        for _ in range(n):
            self._send(mutate(self.rng.choice(self.genuine), self.rng))
            self._mission_may_change = True  # a mutation can still be a valid message
            self._params_may_change = True

    @rule()
    def random_datagram(self) -> None:
        self._send(random_bytes(self.rng))

    @rule(index=st.integers(0, len(FLOAT_PARAMS) - 1), u=st.floats(0, 1))
    def valid_param_set(self, index: int, u: float) -> None:
        definition = FLOAT_PARAMS[index]
        value = valid_value(definition, u)
        self.gcs.send(dialect.MAVLink_param_set_message(2, 1, definition.name.encode(), value, 9))
        self.params = after_set(self.params, definition.name, value)
        assert self.fc.params.values == self.params

    @precondition(lambda self: self.flight.phase is Behaviour.IDLE)
    @rule()
    def fly_into_formation(self) -> None:
        """Arm, take off, an ellipse, formation: the guidance runs on fuzzed state."""
        self.gcs.command(dialect.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.gcs.command(dialect.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5)
        for _ in range(120):  # climbing (at most 6 s)
            self.fly(0.05)
            if self.flight.phase is not Behaviour.CLIMB:
                break
        self.gcs.command(dialect.MAV_CMD_MISSION_START, 0, 0)
        self.fly(0.1)

    def fly(self, duration_s: float) -> None:
        """Time with the GCS's heartbeat (1 Hz) and ellipse (20 Hz)."""
        for _ in range(max(1, round(duration_s / 0.05))):
            if self.now >= self.next_heartbeat_s:
                self.gcs.heartbeat(self.now)
                self.next_heartbeat_s = self.now + 1.0
            self.gcs.ellipse(self.now)
            self.advance(0.05)

    # the expectation of each step's possible changes
    _params_may_change = False
    _mission_may_change = False
    _param_writes: set[str] = set()

    def _expect_param(self, name: str, values: dict) -> None:
        if name == "PARAM_SET":
            self._param_writes = {*self._param_writes, values["param_id"].decode("latin-1")}

    def _expect_mission(self, name: str) -> None:
        if name.startswith("MISSION_"):
            self._mission_may_change = True

    @invariant()
    def parameters_change_only_by_valid_sets(self) -> None:
        if not hasattr(self, "fc"):
            return
        now = self.fc.params.values
        changed = {k for k in now if now[k] != self.params[k]}
        if not self._params_may_change:
            assert changed <= self._param_writes, changed - self._param_writes
        for name, value in now.items():  # every stored value is valid
            assert TABLE_BY_NAME[name].validate(value) == value
        self.params = dict(now)
        self._param_writes = set()
        self._params_may_change = False

    @invariant()
    def missions_change_only_by_mission_messages(self) -> None:
        if not hasattr(self, "fc"):
            return
        items = self.fc.missions.items
        if not self._mission_may_change:
            assert items == self.mission
        assert validate_mission(items, 500).ok
        self.mission = items
        self._mission_may_change = False

    @invariant()
    def nothing_flies_on_a_non_finite_state(self) -> None:
        if not hasattr(self, "fc"):
            return
        assert all(math.isfinite(u) and math.isfinite(w) for u, w in self.airframe.commands)
        assert all(math.isfinite(z) and math.isfinite(r) for _, _, z, r in self.airframe.motions)
        est = self.flight.navigation.estimate(self.now)
        finite = all(math.isfinite(v) for v in (est.x_m, est.y_m, est.z_m))
        if not finite:  # a non-finite estimate is a failsafe, never flown on
            assert self.flight.navigation_fault(self.now)
            assert self.flight.phase not in (Behaviour.FORMATION,)
        assert self.fc.stats.handler_errors == 0


TestFcMachine = FcMachine.TestCase
TestFcMachine.settings = settings(SETTINGS, max_examples=5, stateful_step_count=25)


# ---------------------------------------------------------------- the services with reboots


def small_mission(n: int, shift: float) -> list[MissionItem]:
    items = [takeoff_item(0, 1.5), slot_item(1, 0.0, -0.5, -1, 1)]
    for k in range(max(0, n - 3)):
        items.append(orbit_item(len(items), 0.1 * k + shift, 0.0, 3.0, 2.0, 0.0, 0.5, 1.5))
    items.append(land_item(len(items)))
    return items


def stored(items) -> list[dict]:
    return [i.to_dict() for i in items]


class ServicesMachine(RuleBasedStateMachine):
    """Parameters and missions of one FC through its MAVLink port, with reboots."""

    @initialize()
    def boot(self) -> None:
        self.flash = MemoryFlash()
        self.fc, self.vehicle, self.gcs = booted(self.flash)
        self.params = dict(self.fc.params.values)
        self.mission: list[dict] = []
        self.gcs_mav = make_mav(GCS_SYSID, GCS_COMPID)

    @rule(index=st.integers(0, len(TABLE) - 1), u=st.floats(0, 1))
    def set_valid(self, index: int, u: float) -> None:
        definition = TABLE[index]
        if definition.choices:
            value = definition.choices[int(u * (len(definition.choices) - 1))]
        elif definition.kind == "int":
            value = float(round(definition.min + u * (definition.max - definition.min)))
        else:
            value = valid_value(definition, u)
        ptype = 6 if definition.kind == "int" else 9
        field = param_encoding.encode(value, ptype)  # byte-wise, as the FC reads it
        self.gcs.send(
            dialect.MAVLink_param_set_message(1, 1, definition.name.encode(), field, ptype)
        )
        self.params = after_set(self.params, definition.name, value)

    @rule(
        index=st.integers(0, len(TABLE) - 1),
        value=st.sampled_from(
            [math.nan, math.inf, -math.inf, 3.4028234663852886e38, -3e38, 1e30, 0.5, 1.4e-45]
        ),
    )
    def set_maybe_invalid(self, index: int, value: float) -> None:
        definition = TABLE[index]
        self.gcs.send(dialect.MAVLink_param_set_message(1, 1, definition.name.encode(), value, 9))
        self.params = after_set(self.params, definition.name, f32(value))

    @rule(name=st.sampled_from(["BOGUS", "", "FORM_K1\x00X", "\xff" * 16, "FORM_K1 "]))
    def set_odd_name(self, name: str) -> None:
        """Unknown names change nothing; the id ends at its first NUL (MAVLink char[16])."""
        self.gcs.send(dialect.MAVLink_param_set_message(1, 1, name.encode("latin-1"), 0.5, 9))
        known = name.split("\x00", 1)[0].strip()
        if known in TABLE_BY_NAME:
            self.params = after_set(self.params, known, 0.5)

    @rule(n=st.integers(3, 12), shift=st.floats(0, 1))
    def upload_whole(self, n: int, shift: float) -> None:
        items = small_mission(n, round(shift, 2))
        self._upload(items, len(items))
        assert self.acks and self.acks[-1].type == dialect.MAV_MISSION_ACCEPTED
        self.mission = stored(self.fc.missions.items)
        assert len(self.mission) == n

    @rule(n=st.integers(3, 12), upto=st.integers(0, 11))
    def upload_abandoned(self, n: int, upto: int) -> None:
        """A partial upload that the GCS abandons: the FC times out, nothing changes."""
        self._upload(small_mission(n, 0.5), min(upto, n - 1))
        self.gcs.run(self.gcs.now + 6.0, dt=0.1)

    @rule(
        n=st.integers(3, 12), bad=st.integers(0, 11), value=st.sampled_from([math.nan, 1e30, -5.0])
    )
    def upload_with_an_invalid_item(self, n: int, bad: int, value: float) -> None:
        items = small_mission(n, 0.25)
        k = min(bad, n - 1)
        items[k] = MissionItem(
            k, items[k].command, items[k].frame, value, value, value, value,
            items[k].x, items[k].y, value,
        )  # fmt: skip
        self._upload(items, len(items))
        if validate_mission(items, 500).ok:
            self.mission = stored(self.fc.missions.items)

    @rule()
    def clear(self) -> None:
        self.gcs.send(dialect.MAVLink_mission_clear_all_message(1, 1, 0))
        self.mission = []

    @rule()
    def reboot(self) -> None:
        self.gcs.command(dialect.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
        self.gcs.run(self.gcs.now + 1.2, dt=0.1)

    def _upload(self, items: list[MissionItem], serve: int) -> None:
        """MISSION_COUNT, then answer the FC's requests for the first ``serve`` items."""
        replies = self.gcs.send(dialect.MAVLink_mission_count_message(1, 1, len(items), 0))
        self.acks: list = []
        for served in range(4 * len(items) + 4):
            kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST")
            requests = [m for m in replies if m.get_type() in kinds]
            self.acks += [m for m in replies if m.get_type() == "MISSION_ACK"]
            if self.acks or not requests or served >= serve:
                return
            seq = requests[-1].seq
            replies = self.gcs.send(items[seq].to_message(1, 1))

    @invariant()
    def ram_flash_and_model_agree(self) -> None:
        if not hasattr(self, "fc"):
            return
        assert self.fc.params.values == self.params
        assert (
            ParamFlash(self.flash, 1, TABLE).load().values == self.params or not self.flash.writes
        )
        assert stored(self.fc.missions.items) == self.mission
        on_flash = MissionFlash(self.flash, 1, 500).load()
        assert not on_flash.corrupt and stored(on_flash.items) == self.mission


TestServicesMachine = ServicesMachine.TestCase
TestServicesMachine.settings = settings(SETTINGS, max_examples=8, stateful_step_count=30)


# ---------------------------------------------------------------- the GCS's Vicon receiver

BODIES = ("leader", "f1", "f2", "f3", "f4")


class ViconMachine(RuleBasedStateMachine):
    @initialize(seed=st.integers(0, 2**32 - 1))
    def start(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.rx = ViconReceiver({name: k + 1 for k, name in enumerate(BODIES)})
        self.frame = self.rng.randrange(2**32)
        self.t = 0.0
        self.samples: list = []

    @rule(n=st.integers(1, 30))
    def genuine_frames(self, n: int) -> None:
        for _ in range(n):
            self.frame = (self.frame + 1) % 2**32
            self.t += 1 / 120
            data = vicon_datagram(self.rng, self.frame, BODIES, absurd=False)
            self.samples += self.rx.feed(data, self.t)

    @rule(n=st.integers(1, 30))
    def absurd_datagrams(self, n: int) -> None:
        for _ in range(n):
            data = vicon_datagram(self.rng, self.frame, BODIES + ("ghost", "x" * 23))
            self.samples += self.rx.feed(data, self.t)

    @rule(n=st.integers(1, 10))
    def random_datagrams(self, n: int) -> None:
        for _ in range(n):
            self.samples += self.rx.feed(random_bytes(self.rng, 600), self.t)

    @rule(gap_s=st.sampled_from([0.1, 0.3, 2.0]))
    def outage(self, gap_s: float) -> None:
        self.t += gap_s

    @invariant()
    def only_finite_poses_pass(self) -> None:
        if not hasattr(self, "rx"):
            return
        for s in self.samples:
            assert np.all(np.isfinite(s.pos_m)) and math.isfinite(s.yaw_rad)
            assert math.isfinite(s.t_meas_s)
        self.samples = []
        stats = self.rx.stats
        assert stats.decoded + stats.malformed_total == stats.datagrams


TestViconMachine = ViconMachine.TestCase
TestViconMachine.settings = SETTINGS


# ---------------------------------------------------------------- the GCS's vehicle table

FLEET = [(k, 1) for k in range(1, 6)]


class RegistryMachine(RuleBasedStateMachine):
    @initialize(seed=st.integers(0, 2**32 - 1))
    def start(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.reg = VehicleRegistry(expected=FLEET)
        self.now = 0.0
        self.addr = {k: ("127.0.0.1", 14600 + k) for k, _ in FLEET}
        self.last_heard = dict.fromkeys(self.addr, -math.inf)
        self.mavs = {k: make_mav(k, 1) for k, _ in FLEET}
        for k in self.addr:
            self._heartbeat(k, self.addr[k])
        types = sorted(self.reg.handlers)
        self.fuzz = {
            k: AbsurdMessages(types, 255, 190, source=(k, 1), seed=seed + k) for k in self.addr
        }

    def _feed(self, data: bytes, addr) -> None:
        self.reg.handle_datagram(data, addr, self.now, self.now)

    def _heartbeat(self, k: int, addr) -> None:
        msg = dialect.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3)
        self._feed(msg.pack(self.mavs[k]), addr)
        if addr == self.addr[k]:
            self.last_heard[k] = self.now

    @rule(k=st.integers(1, 5))
    def genuine_heartbeat(self, k: int) -> None:
        self._heartbeat(k, self.addr[k])

    @rule(k=st.integers(1, 5), port=st.integers(20000, 20010), n=st.integers(1, 5))
    def forged_heartbeats(self, k: int, port: int, n: int) -> None:
        for _ in range(n):
            self._heartbeat(k, ("127.0.0.1", port))

    @rule(k=st.integers(1, 5), n=st.integers(1, 20))
    def absurd_telemetry_from_the_vehicle(self, k: int, n: int) -> None:
        for _ in range(n):
            self._feed(self.fuzz[k].random(), self.addr[k])
            self.last_heard[k] = self.now

    @rule(sysid=st.integers(6, 254), port=st.integers(30000, 30100))
    def strangers(self, sysid: int, port: int) -> None:
        mav = make_mav(sysid, self.rng.randrange(256))
        self._feed(
            dialect.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav), ("127.0.0.1", port)
        )

    @rule(port=st.integers(40000, 40500))
    def garbage(self, port: int) -> None:
        self._feed(random_bytes(self.rng, 300), ("127.0.0.1", port))

    @rule(dt=st.sampled_from([0.1, 1.0, 4.0, 70.0]))
    def time_passes(self, dt: float) -> None:
        self.now += dt
        self.reg.prune(self.now)

    @invariant()
    def addresses_move_only_after_silence_and_tables_stay_bounded(self) -> None:
        if not hasattr(self, "reg"):
            return
        for k, _ in FLEET:
            where = self.reg.address_of(k)
            if where is not None and where != self.addr[k]:
                assert self.now - self.last_heard[k] >= self.reg.move_after_silent_s
                self.addr[k] = where  # moved by the documented rule
                self.last_heard[k] = self.now
        assert len(self.reg.vehicles) <= len(FLEET) + self.reg.max_other_vehicles
        assert self.reg.stats.handler_errors == 0


TestRegistryMachine = RegistryMachine.TestCase
TestRegistryMachine.settings = SETTINGS


# ---------------------------------------------------------------- a WPL file, edited

NASTY = ["nan", "inf", "-inf", "1e39", "3.4028236e38", "1e300", "9223372036854775808", "1.5",
         "-1", "0", "", "x", "0x7fffffff", "1" * 400, "22", "21", "42800", "42801"]  # fmt: skip


class WplEditMachine(RuleBasedStateMachine):
    @initialize(n=st.integers(3, 8))
    def start(self, n: int) -> None:
        self.lines = format_wpl(small_mission(n, 0.0)).splitlines()

    @rule(data=st.data())
    def replace_a_field(self, data) -> None:
        row = data.draw(st.integers(0, len(self.lines) - 1))
        fields = self.lines[row].split("\t")
        col = data.draw(st.integers(0, len(fields) - 1))
        fields[col] = data.draw(st.sampled_from(NASTY))
        self.lines[row] = "\t".join(fields)

    @rule(data=st.data())
    def delete_or_duplicate_a_line(self, data) -> None:
        row = data.draw(st.integers(0, len(self.lines) - 1))
        if data.draw(st.booleans()) and len(self.lines) > 1:
            del self.lines[row]
        else:
            self.lines.insert(row, self.lines[row])

    @rule(text=st.text(max_size=40))
    def insert_garbage(self, text: str) -> None:
        self.lines.insert(len(self.lines) // 2, text)

    @invariant()
    def a_sendable_mission_or_an_error_naming_the_problem(self) -> None:
        if not hasattr(self, "lines"):
            return
        try:
            items = parse_wpl("\n".join(self.lines) + "\n")
        except MissionFileError as exc:
            assert str(exc)
            return
        assert mission_problem(items) is None
        assert validate_mission(items, 500).ok


TestWplEditMachine = WplEditMachine.TestCase
TestWplEditMachine.settings = settings(SETTINGS, max_examples=25)
