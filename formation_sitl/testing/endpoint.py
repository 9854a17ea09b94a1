"""One FC endpoint at simulated time, no sockets and no clock: for unit tests of MAVLink logic.

``make_fc(flash_dir)`` builds the real FC firmware endpoint
(``firmware_model.fc.endpoint.FlightControllerEndpoint``) on a ``FakeVehicle`` (a kinematic
stand-in that climbs and descends at fixed speeds and records every request) and a
``Gcs``: a pymavlink MAVLink object (sysid 255) that hands the endpoint bytes and decodes
its replies, with the time passed explicitly (``send(msg, now)``, ``tick(now)``,
``run(until)``). ``booted`` is the same past BOOT with a GCS heartbeat seen. Every
exchange is deterministic: the test owns the clock.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from firmware_model.fc.endpoint import (
    BatteryState,
    FlightControllerEndpoint,
    FormationStatusData,
    SensorHealth,
    VehicleReply,
    VehicleState,
)
from firmware_model.fc.flash import Flash
from firmware_model.mavlink import Message, dialect, make_mav
from firmware_model.mavlink.statustext_join import StatusTextJoiner
from firmware_model.mission import MissionItem
from firmware_model.modes import Behaviour
from sitl.runtime.flash_files import FileFlash

GCS_SYSID = 255
GCS_COMPID = dialect.MAV_COMP_ID_MISSIONPLANNER

Msg = Message


@dataclass
class FakeVehicle:
    """Kinematic stand-in: climbs and descends at fixed speeds, records every call."""

    climb_mps: float = 1.0
    healthy: bool = True
    refuse: set[str] = field(default_factory=set)
    status: FormationStatusData | None = field(default_factory=FormationStatusData)
    z: float = 0.0
    behaviour: Behaviour = Behaviour.IDLE
    target_z: float = 0.0
    last_s: float = 0.0
    calls: list[tuple] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    xy: tuple[float, float] = (3.0, 4.0)
    heading: float = 0.0
    goto_arrives: bool = True
    """GoTo: there at once (True) or staying put (a leg that stays current)."""
    outbound: list[Msg] = field(default_factory=list)
    ellipses: list[Msg] = field(default_factory=list)
    vision: list[Msg] = field(default_factory=list)
    neighbours: list[Msg] = field(default_factory=list)
    reboots: int = 0
    fault: str = ""
    """What ``navigation_fault`` reports (a test sets it to make the FC fail safe)."""

    def _advance(self, now_s: float) -> None:
        dt = max(0.0, now_s - self.last_s)
        self.last_s = max(self.last_s, now_s)
        if self.behaviour is Behaviour.CLIMB:
            self.z = min(self.target_z, self.z + self.climb_mps * dt)
        elif self.behaviour is Behaviour.LAND:
            self.z = max(0.0, self.z - self.climb_mps * dt)

    def _reply(self, name: str, *args: object) -> VehicleReply:
        self.calls.append((name, *args))
        if name in self.refuse:
            return VehicleReply(False, f"{name} refused by the fake")
        return VehicleReply()

    # ---- VehicleInterface

    def state(self, now_s: float) -> VehicleState:
        self._advance(now_s)
        return VehicleState(
            position_m=(*self.xy, self.z),
            velocity_mps=(0.5, -0.25, 0.0),
            heading_rad=self.heading,
            heading_rate_rps=0.1,
            landed=self.z <= 0.0 and self.behaviour is not Behaviour.CLIMB,
        )

    def battery(self, now_s: float) -> BatteryState:
        return BatteryState(15.2, 4.5, 77)

    def sensor_health(self, now_s: float) -> SensorHealth:
        return SensorHealth(flow=False, estimator_ok=self.healthy)

    def formation_status(self, now_s: float) -> FormationStatusData | None:
        return self.status

    def request_arm(self, arm: bool, now_s: float) -> VehicleReply:
        reply = self._reply("arm" if arm else "disarm", now_s)
        if reply.accepted:
            self.behaviour = Behaviour.GROUND if arm else Behaviour.IDLE
        return reply

    def request_takeoff(self, altitude_m: float, now_s: float) -> VehicleReply:
        reply = self._reply("takeoff", altitude_m)
        if reply.accepted:
            self._advance(now_s)
            self.behaviour, self.target_z = Behaviour.CLIMB, altitude_m
        return reply

    def request_land(self, now_s: float) -> VehicleReply:
        reply = self._reply("land")
        if reply.accepted:
            self._advance(now_s)
            self.behaviour = Behaviour.LAND
        return reply

    def request_hold(self, now_s: float) -> VehicleReply:
        reply = self._reply("hold")
        if reply.accepted:
            self._advance(now_s)
            self.behaviour = Behaviour.HOLD
        return reply

    def request_goto(
        self, target_m: tuple[float, float, float], speed_mps: float, now_s: float
    ) -> VehicleReply:
        """GoTo: the fake is there at once (unless ``goto_arrives`` is off)."""
        reply = self._reply("goto", target_m, speed_mps)
        if reply.accepted:
            self._advance(now_s)
            self.behaviour = Behaviour.HOLD
            if self.goto_arrives:
                self.xy, self.z = target_m[:2], target_m[2]
        return reply

    def request_turn(self, heading_rad: float, now_s: float) -> VehicleReply:
        """Turn: the fake faces ``heading_rad`` at once."""
        reply = self._reply("turn", heading_rad)
        if reply.accepted:
            self._advance(now_s)
            self.heading, self.behaviour = heading_rad, Behaviour.HOLD
        return reply

    def request_return(self, home_m: tuple[float, float, float], now_s: float) -> VehicleReply:
        """RTL: the fake is over home at once and descends."""
        reply = self._reply("return", home_m)
        if reply.accepted:
            self._advance(now_s)
            self.behaviour = Behaviour.LAND
        return reply

    def request_formation(
        self, mission: Sequence[MissionItem], start_seq: int, now_s: float
    ) -> VehicleReply:
        reply = self._reply("formation", len(mission), start_seq)
        if reply.accepted:
            self._advance(now_s)
            self.behaviour = Behaviour.FORMATION
        return reply

    def take_outbound(self, now_s: float) -> Sequence[Msg]:
        out, self.outbound = self.outbound, []
        return out

    def on_ellipse(self, msg: Msg, now_s: float) -> str:
        self.ellipses.append(msg)
        return ""

    def on_vision_pose(self, msg: Msg, now_s: float) -> str:
        self.vision.append(msg)
        return ""

    def on_neighbour_state(self, msg: Msg, now_s: float) -> str:
        self.neighbours.append(msg)
        return ""

    def navigation_fault(self, now_s: float) -> str:
        return self.fault

    def on_param_change(self, name: str, value: float) -> None:
        self.params[name] = value

    def on_reboot(self, now_s: float) -> None:
        self.reboots += 1
        self.behaviour = Behaviour.IDLE


class Gcs:
    """A pymavlink MAVLink object (sysid 255) talking bytes to one endpoint."""

    def __init__(self, fc: FlightControllerEndpoint, sysid: int = GCS_SYSID) -> None:
        self.fc = fc
        self.mav = make_mav(sysid, GCS_COMPID)
        self.now = fc.boot_s
        self.log: list[tuple[float, Msg]] = []
        self.ellipse_seq = 0

    def received(self) -> list[Msg]:
        """Every message received so far."""
        return [m for _, m in self.log]

    def encode(self, msg: Msg) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def _decode(self, packets: list[bytes]) -> list[Msg]:
        out: list[Msg] = []
        for packet in packets:
            out.extend(self.mav.parse_buffer(packet) or [])
        self.log.extend((self.now, m) for m in out)
        return out

    def send(self, msg: Msg, now: float | None = None) -> list[Msg]:
        if now is not None:
            self.now = now
        return self._decode(self.fc.handle_datagram(self.encode(msg), self.now))

    def send_raw(self, data: bytes, now: float | None = None) -> list[Msg]:
        if now is not None:
            self.now = now
        return self._decode(self.fc.handle_datagram(data, self.now))

    def tick(self, now: float) -> list[Msg]:
        self.now = now
        return self._decode(self.fc.tick(now))

    def run(
        self, until: float, dt: float = 0.01, heartbeat: bool = True, ellipse: bool = False
    ) -> list[Msg]:
        """Tick to ``until`` in steps of ``dt``; a GCS heartbeat every second and, with
        ``ellipse``, a FORMATION_ELLIPSE at 20 Hz."""
        out: list[Msg] = []
        steps = round((until - self.now) / dt)
        start = self.now
        next_hb = next_ellipse = start
        for i in range(1, steps + 1):
            t = start + i * dt
            if heartbeat and t >= next_hb:
                self.heartbeat(t)
                next_hb += 1.0
            if ellipse and t >= next_ellipse - 1e-9:
                self.ellipse(t)
                next_ellipse += 0.05
            out.extend(self.tick(t))
        return out

    def ellipse(self, now: float, target: int | None = None) -> list[Msg]:
        self.ellipse_seq += 1
        msg = dialect.MAVLink_formation_ellipse_message(
            round(now * 1e6),
            self.ellipse_seq,
            self.fc.sysid if target is None else target,
            1,
            0.0,
            0.0,
            1.5,
            3.0,
            2.0,
            0.0,
            0.01,
            6.2,
            200,
            dialect.FORMATION_ELLIPSE_FLAGS_FIT_VALID,
        )
        return self.send(msg, now)

    def heartbeat(self, now: float) -> list[Msg]:
        msg = dialect.MAVLink_heartbeat_message(
            dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, dialect.MAV_STATE_ACTIVE, 3
        )
        return self.send(msg, now)

    def command(self, command: int, *params: float, confirmation: int = 0) -> list[Msg]:
        p = list(params) + [0.0] * (7 - len(params))
        msg = dialect.MAVLink_command_long_message(self.fc.sysid, 1, command, confirmation, *p)
        return self.send(msg)


FcStack = tuple[FlightControllerEndpoint, FakeVehicle, Gcs]
"""What ``make_fc`` / ``booted`` (and the ``fc`` fixture) give: endpoint, vehicle, GCS."""


def of_type(messages: Sequence[Msg], kind: str) -> list[Msg]:
    return [m for m in messages if m.get_type() == kind]


def status_texts(messages: Sequence[Msg]) -> list[str]:
    """The whole texts of the STATUSTEXTs among ``messages`` (chunked ones joined)."""
    joiner = StatusTextJoiner()
    texts = (joiner.add(m) for m in of_type(messages, "STATUSTEXT"))
    return [text for text in texts if text is not None]


def make_fc(flash: Path | Flash, sysid: int = 1, **kwargs: object) -> FcStack:
    """An endpoint on a fake vehicle; ``flash``: a Flash, or a directory for the SITL's files."""
    if isinstance(flash, Path):
        flash = FileFlash(flash)
    vehicle = FakeVehicle()
    fc = FlightControllerEndpoint(sysid, vehicle, flash, **kwargs)  # type: ignore[arg-type]
    return fc, vehicle, Gcs(fc)


def booted(flash: Path | Flash, sysid: int = 1, **kwargs: object) -> FcStack:
    """An endpoint past BOOT (in STANDBY) with a GCS heartbeat seen."""
    fc, vehicle, gcs = make_fc(flash, sysid, **kwargs)
    gcs.run(1.2)
    assert fc.mode_state.mode == 1
    return fc, vehicle, gcs
