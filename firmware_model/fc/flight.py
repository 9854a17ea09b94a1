"""The FC's formation flight: what runs below the MAVLink endpoint, on the FC.

``FormationFlight`` is what the endpoint drives (``firmware_model.fc.endpoint.
VehicleInterface``). It keeps the airframe's phase (a ``modes.Behaviour``: idle, ground,
climb, formation, hold, return, land) and sets the airframe's motion for it
(``firmware_model.fc.hardware.Airframe``); in FORMATION the guidance
(``FormationGuidance``, the control core) steers at 100 Hz on the FC's own estimate
(``firmware_model.fc.navigation``); in RETURN the go-home steering (:func:`steer_home`)
flies it back over home at its altitude, then it lands there; in every other phase the
airframe holds its horizontal position and moves only vertically. It turns the ellipse
(FORMATION_ELLIPSE or the mission's orbit item), the mission's slot item and the
parameters into the guidance's path and parameters, the guidance's broadcasts into
FORMATION_NEIGHBOUR_STATE messages and the neighbours' into the guidance's table.

The guidance is never flown on a non-finite state: a non-finite estimate skips the step and
a non-finite command stops the vehicle (zero speed and turn rate) and latches a guidance
fault until the formation phase is left. ``navigation_fault`` reports it, and the
estimator's own (DIVERGED, dead reckoning too long), to the endpoint, which fails safe on it.
No I/O and no clock: time is passed in.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from firmware_model.ellipse import Ellipse
from firmware_model.estimator import (
    HEALTH_DIVERGED,
    HEALTH_FLOW_OK,
    HEALTH_IMU_OK,
    HEALTH_VISION_OK,
)
from firmware_model.fc.hardware import Airframe, VerticalMode
from firmware_model.fc.interface import VehicleReply
from firmware_model.fc.navigation import Navigation
from firmware_model.fc.telemetry import (
    BatteryState,
    FormationStatusData,
    SensorHealth,
    VehicleState,
)
from firmware_model.formation import Broadcast, FormationGuidance, GuidanceOutput
from firmware_model.mavlink import Message, dialect
from firmware_model.mission import FrameReference, MissionItem, item_target_world
from firmware_model.modes import Behaviour
from firmware_model.params import CONTROL_PARAM_BY_NAME
from firmware_model.schedule import TOLERANCE_S, Anchor, Periodic
from firmware_model.slots import (
    O_DHAT,
    O_EH_BAR,
    O_ETH,
    O_FW_HAT,
    O_PATH_M,
    P_DIR,
    P_U0,
    P_UMIN,
    P_WMAX,
)
from firmware_model.waypoint_guidance import WaypointGains, steer_to_point

GUIDANCE_PERIOD_S = 0.01
ELLIPSE_RESTART_S = 1.0
AIRBORNE_ABOVE_M = 0.02
"""Above this height the airframe is airborne (not landed)."""
HOME_RADIUS_MIN_M = 0.2
"""RETURN is over home within max(this, two minimum-speed turn radii) of it."""
GOTO_SETTLE_M = 0.05
"""A GoTo ends in the position hold this close to its target (horizontally)."""
TURN_DONE_RAD = 0.02
"""A turn in place ends within this heading error (then the position hold)."""
HOME_TURN_GAIN = 2.0
"""Go-home turn rate per radian of bearing error, 1/s (saturated at FORM_WMAX)."""
Msg = Message
_LOCAL = FrameReference()
"""Orbit items reach the vehicle in a local frame (``mission_runner.local_items``)."""


def home_radius_m(speed_min_mps: float, turn_rate_max_radps: float) -> float:
    """How close RETURN must come to home: a unicycle at its minimum speed cannot reach
    points inside its turning circles, so two minimum turn radii (at least 0.2 m)."""
    return max(HOME_RADIUS_MIN_M, 2.0 * speed_min_mps / turn_rate_max_radps)


def steer_home(
    dx_m: float,
    dy_m: float,
    heading_rad: float,
    speed_mps: float,
    radius_m: float,
    turn_rate_max_radps: float,
) -> tuple[float, float]:
    """Airspeed and turn rate towards home, ``(dx, dy)`` away (world frame): turn rate
    ``HOME_TURN_GAIN`` x the bearing error (saturated), airspeed ``speed`` x the cosine of
    the error (not flying away while turning round) x the distance over 3 home radii (slowing
    down on the way in), both limited further by the airframe."""
    error = math.remainder(math.atan2(dy_m, dx_m) - heading_rad, math.tau)
    turn = max(-turn_rate_max_radps, min(turn_rate_max_radps, HOME_TURN_GAIN * error))
    approach = min(1.0, math.hypot(dx_m, dy_m) / (3.0 * radius_m))
    return speed_mps * max(0.0, math.cos(error)) * approach, turn


class FormationFlight:
    """Phase, guidance, ellipse, mission and neighbour traffic of one FC."""

    def __init__(
        self,
        sysid: int,
        guidance: FormationGuidance,
        navigation: Navigation,
        airframe: Airframe,
    ) -> None:
        self.sysid = sysid
        self.guidance = guidance
        self.navigation = navigation
        self.airframe = airframe
        self.phase = Behaviour.IDLE
        self.target_alt_m = 0.0
        """The altitude of the phase (climb, formation, hold)."""
        self.params: dict[str, float] = {}
        self.mission_path: np.ndarray | None = None
        self.ellipse_seq = 0
        self.ellipse_time_s = -math.inf
        self.last_output: GuidanceOutput | None = None
        self._outbound: list[Msg] = []
        self._mission: Sequence[MissionItem] = ()
        self._guidance = Periodic(period_s=GUIDANCE_PERIOD_S, anchor=Anchor.FIRING)
        self._state_cache: tuple[float, VehicleState] | None = None
        self._ellipse_values: tuple[float, ...] = ()
        self._ellipse_direction = 0
        self._guidance_fault = ""  # latched in formation when a command was not finite
        self._home_xy = (0.0, 0.0)  # RETURN's target (world x, y)
        self._goto: tuple[tuple[float, float, float], float] | None = None
        """A mission GoTo leg: its target (world) and speed; flown in the HOLD phase."""
        self._turn_to: float | None = None
        """A turn in place to this heading (world), then the hold (the HOLD phase)."""
        self._set_phase(Behaviour.IDLE)
        self.navigation.reset(0.0)

    # ------------------------------------------------------------------ phases

    @property
    def airborne(self) -> bool:
        return self.airframe.altitude_m() > AIRBORNE_ABOVE_M

    def _set_phase(self, phase: Behaviour, target_alt_m: float = 0.0) -> None:
        """Enter a phase: planar motion in formation only, and the vertical mode of the phase."""
        self.phase = phase
        self.target_alt_m = target_alt_m
        self._guidance_fault = ""
        self._goto = None
        self._turn_to = None
        formation = phase in (Behaviour.FORMATION, Behaviour.RETURN)  # the planar command
        if phase is Behaviour.CLIMB:
            vertical = (VerticalMode.CLIMB, target_alt_m, self.params.get("TKO_SPEED", 0.5))
        elif phase is Behaviour.LAND:
            vertical = (VerticalMode.LAND, 0.0, self.params.get("LND_SPEED", 0.3))
        elif formation or phase is Behaviour.HOLD:
            vertical = (VerticalMode.HOVER, target_alt_m, 0.0)  # (RETURN too: its altitude)
        else:
            vertical = (VerticalMode.STILL, 0.0, 0.0)
        self.airframe.set_motion(formation, *vertical)

    def on_reboot(self, now_s: float) -> None:
        if self.phase is Behaviour.IDLE:
            self.navigation.reset(now_s)

    def step(self, t_s: float) -> None:
        """After the world moved (every tick): vision fixes, and guidance when due."""
        navigation = self.navigation
        if t_s + TOLERANCE_S >= navigation.next_event_s:  # (most ticks: no vision fix to take)
            navigation.poll_vision(t_s)
        if self.phase is Behaviour.FORMATION and self._guidance.due(t_s):
            self._guide(t_s)
        elif self.phase is Behaviour.RETURN and self._guidance.due(t_s):
            self._return(t_s)
        elif self._goto is not None and self._guidance.due(t_s):
            self._fly_to(t_s)
        elif self._turn_to is not None and self._guidance.due(t_s):
            self._turn(t_s)

    def _turn(self, t_s: float) -> None:
        """A turn in place (zero airspeed, the unicycle's turn rate K_psi e, saturated at
        FORM_WMAX); within TURN_DONE_RAD of the heading the airframe holds its position."""
        est = self.navigation.estimate(t_s)
        if not math.isfinite(est.heading_rad):
            self.airframe.command(0.0, 0.0)
            return
        error = math.remainder(self._turn_to - est.heading_rad, math.tau)  # type: ignore[operator]
        if abs(error) <= TURN_DONE_RAD:
            self._set_phase(Behaviour.HOLD, self.target_alt_m)  # position hold
            return
        wmax = self.guidance.params.item(P_WMAX)
        self.airframe.command(0.0, max(-wmax, min(wmax, HOME_TURN_GAIN * error)))

    def _fly_to(self, t_s: float) -> None:
        """A GoTo leg: waypoint guidance towards the target on the estimate (the altitude
        follows the TO_ALT vertical mode); a non-finite estimate stops the vehicle."""
        est = self.navigation.estimate(t_s)
        if not math.isfinite(est.x_m + est.y_m + est.heading_rad):
            self.airframe.command(0.0, 0.0)
            return
        (x, y, z), speed = self._goto  # type: ignore[misc]  # (set: the caller checked)
        if math.hypot(x - est.x_m, y - est.y_m) <= GOTO_SETTLE_M:
            self._set_phase(Behaviour.HOLD, z)  # there: hold the position (and the altitude)
            return
        gains = WaypointGains(
            speed_max_mps=speed,
            accel_mps2=self.params.get("WPN_ACCEL", 0.5),
            turn_gain_per_s=HOME_TURN_GAIN,
            turn_rate_max_radps=self.guidance.params.item(P_WMAX),
        )
        self.airframe.command(*steer_to_point(x - est.x_m, y - est.y_m, est.heading_rad, gains))

    def _return(self, t_s: float) -> None:
        """RETURN: steer towards home; over it, descend (LAND, the mode machine's RTL
        disarms after touchdown). A non-finite estimate stops the vehicle (the FC fails
        safe on the navigation fault)."""
        est = self.navigation.estimate(t_s)
        if not math.isfinite(est.x_m + est.y_m + est.heading_rad):
            self.airframe.command(0.0, 0.0)
            return
        params = self.guidance.params
        wmax = params.item(P_WMAX)
        radius = home_radius_m(params.item(P_UMIN), wmax)
        dx, dy = self._home_xy[0] - est.x_m, self._home_xy[1] - est.y_m
        if math.hypot(dx, dy) <= radius:
            self._set_phase(Behaviour.LAND)
            return
        self.airframe.command(*steer_home(dx, dy, est.heading_rad, params.item(P_U0), radius, wmax))

    def _guide(self, t_s: float) -> None:
        airframe = self.airframe
        est = self.navigation.estimate(t_s)
        if self._guidance_fault or not math.isfinite(
            est.x_m + est.y_m + est.heading_rad + est.vx_mps + est.vy_mps
        ):
            airframe.command(0.0, 0.0)  # stop: nothing finite to steer on (the FC fails safe)
            return
        out = self.guidance.step(
            t_s, GUIDANCE_PERIOD_S, est.x_m, est.y_m, est.heading_rad, est.vx_mps, est.vy_mps
        )
        if not math.isfinite(out.airspeed_mps + out.turn_rate_radps):
            self._guidance_fault = "guidance command not finite"
            airframe.command(0.0, 0.0)
            return
        airframe.command(out.airspeed_mps, out.turn_rate_radps)
        self.last_output = out
        if out.broadcast is not None:
            self._outbound.append(_neighbour_message(out.broadcast))

    # ------------------------------------------------------------------ VehicleInterface

    def state(self, now_s: float) -> VehicleState:
        if self._state_cache is not None and self._state_cache[0] == now_s:
            return self._state_cache[1]
        est = self.navigation.estimate(now_s)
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
        return self.airframe.battery(now_s)

    def sensor_health(self, now_s: float) -> SensorHealth:
        bits = self.navigation.health_bits(now_s)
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
        bits = self.navigation.health_bits(now_s)
        est = self.navigation.estimate(now_s)
        if self.phase is not Behaviour.FORMATION:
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
        return self.navigation.fault(now_s)

    def request_arm(self, arm: bool, now_s: float) -> VehicleReply:
        if arm and not self.sensor_health(now_s).estimator_ok:
            return VehicleReply(False, "estimator not healthy: no vision fix")
        self._set_phase(Behaviour.GROUND if arm else Behaviour.IDLE)
        return VehicleReply()

    def request_takeoff(self, altitude_m: float, now_s: float) -> VehicleReply:
        self._set_phase(Behaviour.CLIMB, altitude_m)
        return VehicleReply()

    def request_land(self, now_s: float) -> VehicleReply:
        self._set_phase(Behaviour.LAND)
        return VehicleReply()

    def request_return(self, home_m: tuple[float, float, float], now_s: float) -> VehicleReply:
        self._home_xy = (home_m[0], home_m[1])
        self._set_phase(Behaviour.RETURN, max(self.airframe.altitude_m(), 0.0))
        self._guidance.restart(now_s)
        return VehicleReply()

    def request_hold(self, now_s: float) -> VehicleReply:
        self._set_phase(Behaviour.HOLD, max(self.airframe.altitude_m(), 0.0))
        return VehicleReply()

    def request_goto(
        self, target_m: tuple[float, float, float], speed_mps: float, now_s: float
    ) -> VehicleReply:
        """Fly to ``target_m``: planar waypoint guidance at up to ``speed_mps``, the altitude
        at TKO_SPEED up or LND_SPEED down (the HOLD phase); within GOTO_SETTLE_M of it the
        position hold takes over (the mission's executor decides arrival by its radii)."""
        if not all(math.isfinite(v) for v in (*target_m, speed_mps)) or speed_mps <= 0.0:
            return VehicleReply(False, f"go-to target {target_m} at {speed_mps} m/s not finite")
        self._set_phase(Behaviour.HOLD, max(self.airframe.altitude_m(), 0.0))
        z = target_m[2]
        climbing = z > self.airframe.altitude_m()
        rate = self.params.get("TKO_SPEED", 0.5) if climbing else self.params.get("LND_SPEED", 0.3)
        self.airframe.set_motion(True, VerticalMode.TO_ALT, z, rate)
        self.target_alt_m = z
        self._goto = (target_m, speed_mps)
        self._guidance.restart(now_s)
        return VehicleReply()

    def request_turn(self, heading_rad: float, now_s: float) -> VehicleReply:
        """Turn in place to ``heading_rad``, then hold (a mission item's yaw)."""
        if not math.isfinite(heading_rad):
            return VehicleReply(False, f"heading {heading_rad} not finite")
        altitude = max(self.airframe.altitude_m(), 0.0)
        self._set_phase(Behaviour.HOLD, altitude)
        self.airframe.set_motion(True, VerticalMode.HOVER, altitude, 0.0)
        self._turn_to = heading_rad
        self._guidance.restart(now_s)
        return VehicleReply()

    def request_formation(
        self, mission: Sequence[MissionItem], start_seq: int, now_s: float
    ) -> VehicleReply:
        self._mission = tuple(mission)
        self._apply_mission()
        if self.guidance.path is None:
            return VehicleReply(False, "no ellipse: neither FORMATION_ELLIPSE nor an orbit item")
        est = self.navigation.estimate(now_s)
        self.guidance.start(now_s, est.x_m, est.y_m)
        altitude = max(self.airframe.altitude_m(), self.target_alt_m)
        self._set_phase(Behaviour.FORMATION, altitude)
        self._guidance.restart(now_s)
        return VehicleReply()

    def _apply_mission(self) -> None:
        for item in self._mission:
            if item.command == dialect.MAV_CMD_NAV_FORMATION_ORBIT:
                target = item_target_world(item, _LOCAL)  # (local frames: the caller's)
                (cx, cy), altitude = target.xy_m or (0.0, 0.0), target.z_m
                direction = int(self.guidance.params[P_DIR])
                ellipse = Ellipse(cx, cy, item.param1, item.param2, item.param3, altitude)
                self.mission_path = ellipse.to_path(direction)
                if item.param4 > 0:
                    self.guidance.set_param("FORM_U0", item.param4)
                if self.target_alt_m <= 0 and altitude > 0:
                    self.target_alt_m = altitude
            elif item.command == dialect.MAV_CMD_DO_FORMATION_SLOT:
                self.guidance.set_param("FORM_LANE", item.param1)
                self.guidance.set_param("FORM_SLOT", item.param2)
                if item.param3 in (-1.0, 1.0):
                    self.guidance.set_param("FORM_DIR", item.param3)
        if self.guidance.path is None and self.mission_path is not None:
            self.guidance.set_path(self.mission_path)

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
        self.guidance.set_path(Ellipse.from_message(msg).to_path(direction))
        return ""

    def on_vision_pose(self, msg: Msg, now_s: float) -> str:
        return self.navigation.on_vision_message(msg, now_s)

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
            self.navigation.set_max_dead_reckoning(value)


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
