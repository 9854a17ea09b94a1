"""One simulated vehicle: the body in the world, its sensors, estimator and guidance.

``SimulatedVehicle`` is what an FC endpoint drives (``sitl.fc.endpoint.VehicleInterface``).
The body is the world's unicycle plus an altitude; the FC sees it only through the
onboard estimator (IMU, flow and vision fixes), never the truth. In FORMATION the
guidance (``FormationGuidance``, the control core) steers at 100 Hz; in every other
phase the vehicle holds its horizontal position and moves only vertically.

The guidance is never flown on a non-finite state: a non-finite estimate skips the step and
a non-finite command stops the vehicle (zero speed and turn rate) and latches a guidance
fault until the formation phase is left. ``navigation_fault`` reports it, and the
estimator's own (DIVERGED, dead reckoning too long), to the FC, which fails safe on it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_model.estimator import (
    HEALTH_DIVERGED,
    HEALTH_FLOW_OK,
    HEALTH_IMU_OK,
    HEALTH_VISION_OK,
)
from firmware_model.formation import Broadcast, FormationGuidance, GuidanceOutput
from firmware_model.geometry import make_path
from firmware_model.mavlink import dialect, mission_local_to_world
from firmware_model.mission import MissionItem
from firmware_model.params import CONTROL_PARAM_BY_NAME
from firmware_model.slots import O_DHAT, O_EH_BAR, O_ETH, O_FW_HAT, O_PATH_M, P_DIR
from sitl.fc.endpoint import (
    BatteryState,
    FormationStatusData,
    SensorHealth,
    VehicleReply,
    VehicleState,
)
from sitl.fleet_physics import VM_CLIMB, VM_HOVER, VM_LAND, VM_STILL, FleetPhysics
from sitl.navigation import Navigation
from sitl.world import V_THETA, V_X, V_Y

GUIDANCE_PERIOD_S = 0.01
ELLIPSE_RESTART_S = 1.0
Msg = dialect.MAVLink_message


@dataclass
class Phase:
    """What the body is doing: one of idle, ground, climb, formation, hold, land."""

    name: str = "idle"
    target_alt_m: float = 0.0


class SimulatedVehicle:
    """Body, sensors, estimator and guidance of one FC."""

    def __init__(
        self,
        sysid: int,
        physics: FleetPhysics,
        index: int,
        guidance: FormationGuidance,
        navigation: Navigation,
        start_xy_m: tuple[float, float],
        heading_rad: float,
    ) -> None:
        self.sysid = sysid
        self.index = index
        self.physics = physics
        self.guidance = guidance
        self.nav = navigation
        self._start = (start_xy_m, heading_rad)
        self.body = physics.bodies[index]  # a view: the fleet kernel moves it
        self._command = physics.commands[index]  # a view: (airspeed, turn rate) for the kernel
        self.phase = Phase()
        self.params: dict[str, float] = {}
        self.mission_path: np.ndarray | None = None
        self.ellipse_seq = 0
        self.ellipse_time_s = -math.inf
        self.last_output: GuidanceOutput | None = None
        self._outbound: list[Msg] = []
        self._reached: list[int] = []
        self._mission: Sequence[MissionItem] = ()
        self._next_guidance_s = 0.0
        self._state_cache: tuple[float, VehicleState] | None = None
        self._ellipse_values: tuple[float, ...] = ()
        self._ellipse_direction = 0
        self._guidance_fault = ""  # latched in formation when a command was not finite
        self.reset(0.0)

    # ------------------------------------------------------------------ lifecycle

    def reset(self, now_s: float) -> None:
        (x, y), heading = self._start
        self.body[:] = 0.0
        self.body[V_X] = x
        self.body[V_Y] = y
        self.body[V_THETA] = heading
        self.physics.z_m[self.index] = 0.0
        self.physics.vz_mps[self.index] = 0.0
        self._set_phase(Phase())
        self.nav.reset(now_s)

    def on_reboot(self, now_s: float) -> None:
        if self.phase.name == "idle":
            self.nav.reset(now_s)

    # ------------------------------------------------------------------ physics

    @property
    def z_m(self) -> float:
        return self.physics.z_m.item(self.index)

    @property
    def airborne(self) -> bool:
        return self.z_m > 0.02

    def _set_phase(self, phase: Phase) -> None:
        """Enter a phase: planar motion in formation only, and the vertical mode of the phase."""
        self.phase = phase
        self._guidance_fault = ""
        i = self.index
        physics = self.physics
        physics.formation[i] = 1.0 if phase.name == "formation" else 0.0
        physics.commands[i] = 0.0
        if phase.name == "climb":
            physics.vertical[i] = (VM_CLIMB, phase.target_alt_m, self.params.get("TKO_SPEED", 0.5))
        elif phase.name == "land":
            physics.vertical[i] = (VM_LAND, 0.0, self.params.get("LND_SPEED", 0.3))
        elif phase.name in ("formation", "hold"):
            physics.vertical[i] = (VM_HOVER, phase.target_alt_m, 0.0)
        else:
            physics.vertical[i] = (VM_STILL, 0.0, 0.0)

    def after_physics(self, t_s: float) -> None:
        """After the fleet kernel moved the body: vision fixes, and guidance when due."""
        if t_s + 1e-9 >= self.nav.next_event_s:  # (most ticks have no vision fix to make)
            self.nav.after_physics(t_s, self.body, self.z_m)
        if self.phase.name == "formation" and t_s + 1e-9 >= self._next_guidance_s:
            self._next_guidance_s = t_s + GUIDANCE_PERIOD_S
            self._guide(t_s)

    def _guide(self, t_s: float) -> None:
        command = self._command
        est = self.nav.estimate(t_s)
        if self._guidance_fault or not math.isfinite(
            est.x_m + est.y_m + est.heading_rad + est.vx_mps + est.vy_mps
        ):
            command[:] = 0.0  # stop: nothing finite to steer on (the FC fails safe)
            return
        out = self.guidance.step(
            t_s, GUIDANCE_PERIOD_S, est.x_m, est.y_m, est.heading_rad, est.vx_mps, est.vy_mps
        )
        if not math.isfinite(out.airspeed_mps + out.turn_rate_radps):
            self._guidance_fault = "guidance command not finite"
            command[:] = 0.0
            return
        command[0] = out.airspeed_mps
        command[1] = out.turn_rate_radps
        self.last_output = out
        if out.broadcast is not None:
            self._outbound.append(_neighbour_message(out.broadcast))

    # ------------------------------------------------------------------ VehicleInterface

    def state(self, now_s: float) -> VehicleState:
        if self._state_cache is not None and self._state_cache[0] == now_s:
            return self._state_cache[1]
        est = self.nav.estimate(now_s)
        state = VehicleState(
            position_m=(est.x_m, est.y_m, est.z_m),
            velocity_mps=(est.vx_mps, est.vy_mps, est.vz_mps),
            heading_rad=est.heading_rad,
            heading_rate_rps=est.heading_rate_rps,
            landed=not self.airborne,
        )
        self._state_cache = (now_s, state)
        return state

    def battery(self, now_s: float) -> BatteryState:
        remaining = max(0, 100 - int(now_s / 36.0))  # one hour of flight
        return BatteryState(
            voltage_v=16.8 - 0.02 * (100 - remaining), current_a=4.0, remaining_pct=remaining
        )

    def sensor_health(self, now_s: float) -> SensorHealth:
        bits = self.nav.health_bits(now_s)
        imu_ok = bool(bits & HEALTH_IMU_OK)
        vision_ok = bool(bits & HEALTH_VISION_OK)
        position_ok = imu_ok and not bits & HEALTH_DIVERGED  # DIVERGED until initialised
        return SensorHealth(
            imu=imu_ok,
            flow=bool(bits & HEALTH_FLOW_OK) or not self.airborne,
            vision=vision_ok,
            estimator_ok=position_ok and vision_ok,
        )

    def formation_status(self, now_s: float) -> FormationStatusData | None:
        out = self.last_output
        if out is None:
            return None
        bits = self.nav.health_bits(now_s)
        est = self.nav.estimate(now_s)
        if self.phase.name != "formation":
            state = dialect.FORMATION_STATE_IDLE
        elif self._guidance_fault or bits & HEALTH_DIVERGED:
            state = dialect.FORMATION_STATE_FAILSAFE  # never IN_FORMATION on a bad state
        else:
            state = dialect.FORMATION_STATE_IN_FORMATION
        age_ms = (now_s - self.ellipse_time_s) * 1000.0
        outputs = out.outputs.tolist()
        return FormationStatusData(
            path_error=outputs[O_PATH_M],
            heading_error=outputs[O_ETH],
            arc_error=outputs[O_EH_BAR],
            usde_heading=outputs[O_FW_HAT],
            usde_speed=outputs[O_DHAT],
            speed_cmd=out.airspeed_mps,
            turn_rate_cmd=out.turn_rate_radps,
            trigger_count=self.guidance.triggers,
            broadcasts_received=sum(n.received for n in self.guidance.neighbours.values()),
            neighbour_est_error=self.guidance.own_prediction_error(now_s, est.x_m, est.y_m),
            estimator_health=int(bits),
            formation_state=state,
            ellipse_age_ms=int(min(age_ms, 0xFFFFFFFF)) if math.isfinite(age_ms) else 0xFFFFFFFF,
            ellipse_seq=self.ellipse_seq,
        )

    def navigation_fault(self, now_s: float) -> str:
        if self._guidance_fault:
            return self._guidance_fault
        return self.nav.fault(now_s)

    def request_arm(self, arm: bool, now_s: float) -> VehicleReply:
        if arm and not self.sensor_health(now_s).estimator_ok:
            return VehicleReply(False, "estimator not healthy: no vision fix")
        self._set_phase(Phase("ground" if arm else "idle"))
        return VehicleReply()

    def request_takeoff(self, altitude_m: float, now_s: float) -> VehicleReply:
        self._set_phase(Phase("climb", altitude_m))
        return VehicleReply()

    def request_land(self, now_s: float) -> VehicleReply:
        self._set_phase(Phase("land"))
        return VehicleReply()

    def request_hold(self, now_s: float) -> VehicleReply:
        self._set_phase(Phase("hold", max(self.z_m, 0.0)))
        return VehicleReply()

    def request_formation(
        self, mission: Sequence[MissionItem], start_seq: int, now_s: float
    ) -> VehicleReply:
        self._mission = tuple(mission)
        self._apply_mission()
        if self.guidance.path is None:
            return VehicleReply(False, "no ellipse: neither FORMATION_ELLIPSE nor an orbit item")
        est = self.nav.estimate(now_s)
        self.guidance.start(now_s, est.x_m, est.y_m)
        self._set_phase(Phase("formation", max(self.z_m, self.phase.target_alt_m)))
        self._next_guidance_s = now_s
        for item in self._mission:
            if item.command == dialect.MAV_CMD_NAV_TAKEOFF:
                self._reached.append(item.seq)
        return VehicleReply()

    def _apply_mission(self) -> None:
        for item in self._mission:
            if item.command == dialect.MAV_CMD_NAV_FORMATION_ORBIT:
                cx, cy = mission_local_to_world(item.x, item.y)
                direction = int(self.guidance.params[P_DIR])
                self.mission_path = make_path(
                    cx, cy, item.param1, item.param2, item.param3, direction
                )
                if item.param4 > 0:
                    self.guidance.set_param("FORM_U0", item.param4)
                if self.phase.target_alt_m <= 0 and item.z > 0:
                    self.phase = Phase(self.phase.name, item.z)
            elif item.command == dialect.MAV_CMD_DO_FORMATION_SLOT:
                self.guidance.set_param("FORM_LANE", item.param1)
                self.guidance.set_param("FORM_SLOT", item.param2)
                if item.param3 in (-1.0, 1.0):
                    self.guidance.set_param("FORM_DIR", item.param3)
        if self.guidance.path is None and self.mission_path is not None:
            self.guidance.set_path(self.mission_path)

    def take_reached_items(self) -> Sequence[int]:
        reached, self._reached = self._reached, []
        return reached

    def take_outbound(self, now_s: float) -> Sequence[Msg]:
        out, self._outbound = self._outbound, []
        return out

    def on_ellipse(self, msg: Msg, now_s: float) -> str:
        """Fly a new ellipse (its values inside the envelope: the path model's limits).
        Within ``ELLIPSE_RESTART_S`` of the last, a seq not above it is a duplicate or
        reordered; after that a lower seq is a restarted ground station."""
        if msg.seq <= self.ellipse_seq and now_s - self.ellipse_time_s < ELLIPSE_RESTART_S:
            return "duplicate or reordered"
        values = (msg.center_x, msg.center_y, msg.semi_major, msg.semi_minor, msg.rotation)
        self.ellipse_seq = int(msg.seq)
        self.ellipse_time_s = now_s
        direction = int(self.guidance.params.item(P_DIR))
        if values == self._ellipse_values and direction == self._ellipse_direction:
            return ""  # the same ellipse again: nothing to recompute
        self._ellipse_values = values
        self._ellipse_direction = direction
        self.guidance.set_path(make_path(*values, direction))
        return ""

    def on_vision_pose(self, msg: Msg, now_s: float) -> str:
        return self.nav.on_vision_message(msg, now_s)

    def on_neighbour_state(self, msg: Msg, now_s: float) -> str:
        return self.guidance.on_neighbour_state(
            msg.get_srcSystem(),
            msg.x,
            msg.y,
            msg.vx,
            msg.vy,
            msg.turn_rate,
            msg.time_usec * 1e-6,
            msg.seq,
            msg.slot,
            msg.predictor,
            msg.reference_arc,
            msg.arc,
            now_s=now_s,
        )

    def on_param_change(self, name: str, value: float) -> None:
        self.params[name] = value
        if name in CONTROL_PARAM_BY_NAME:
            self.guidance.set_param(name, value)
        elif name == "FS_VIS_TIMEOUT":
            self.nav.estimator.set_max_dead_reckoning(value)


def _neighbour_message(b: Broadcast) -> Msg:
    return dialect.MAVLink_formation_neighbour_state_message(
        time_usec=int(round(b.t_s * 1e6)),
        seq=b.seq & 0xFFFFFFFF,
        x=b.x,
        y=b.y,
        vx=b.vx,
        vy=b.vy,
        turn_rate=b.turn_rate,
        speed_cmd=b.speed_cmd,
        arc=b.arc_m,
        trigger_count=b.trigger_count,
        predictor=b.predictor,
        slot=b.slot_m,
        reference_arc=b.reference_arc_m,
    )
