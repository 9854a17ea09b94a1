"""What the FC's MAVLink endpoint needs from the flight software below it.

The endpoint (``firmware_model.fc.endpoint``) drives a :class:`VehicleInterface`: the
FC's formation flight (``firmware_model.fc.flight.FormationFlight``) in the SITL and on
the FC, a kinematic fake in the endpoint's tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from firmware_model.fc.telemetry import (
    BatteryState,
    FormationStatusData,
    SensorHealth,
    VehicleState,
)
from firmware_model.mavlink import Message
from firmware_model.mission import MissionItem

Msg = Message


@dataclass(frozen=True)
class VehicleReply:
    """The vehicle's answer to a request: accepted, or refused with a reason."""

    accepted: bool = True
    reason: str = ""


class VehicleInterface(Protocol):
    """What the endpoint needs from the vehicle model / formation controller.

    Poses are in the world frame (x east, y north, z up). The ``request_*`` methods are
    called after the mode machine accepted a change; a refusal cancels a commanded change
    (the command is DENIED with the reason) and is logged for automatic ones.
    """

    def state(self, now_s: float) -> VehicleState: ...

    def battery(self, now_s: float) -> BatteryState: ...

    def sensor_health(self, now_s: float) -> SensorHealth: ...

    def formation_status(self, now_s: float) -> FormationStatusData | None: ...

    def request_arm(self, arm: bool, now_s: float) -> VehicleReply: ...

    def request_takeoff(self, altitude_m: float, now_s: float) -> VehicleReply: ...

    def request_land(self, now_s: float) -> VehicleReply: ...

    def request_hold(self, now_s: float) -> VehicleReply: ...

    def request_goto(
        self, target_m: tuple[float, float, float], speed_mps: float, now_s: float
    ) -> VehicleReply:
        """Fly to ``target_m`` (world frame) at up to ``speed_mps`` (waypoint guidance,
        ``firmware_model.waypoint_guidance``), then hold there (a mission's GoTo leg)."""
        ...

    def request_return(self, home_m: tuple[float, float, float], now_s: float) -> VehicleReply:
        """RTL: fly back over ``home_m`` (world frame) at the current altitude and land."""
        ...

    def request_turn(self, heading_rad: float, now_s: float) -> VehicleReply:
        """Hold here, turning in place to ``heading_rad`` (world, CCW from east) first (a
        mission item's yaw)."""
        ...

    def request_formation(
        self, mission: Sequence[MissionItem], start_seq: int, now_s: float
    ) -> VehicleReply: ...

    def take_outbound(self, now_s: float) -> Sequence[Msg]:
        """Messages the vehicle sends itself (e.g. FORMATION_NEIGHBOUR_STATE broadcasts)."""
        ...

    def on_ellipse(self, msg: Msg, now_s: float) -> str:
        """Use a FORMATION_ELLIPSE (inside its envelope); "" if used, else why not (e.g.
        reordered). Only a used one refreshes the ellipse-loss timer."""
        ...

    def on_vision_pose(self, msg: Msg, now_s: float) -> str:
        """A vision fix (inside its envelope) to the estimator; "" unless it is unusable."""
        ...

    def on_neighbour_state(self, msg: Msg, now_s: float) -> str:
        """A neighbour's broadcast (inside its envelope); "" if stored, else why not (not a
        neighbour, stale, outside the receiver's time window, slot beyond the path)."""
        ...

    def navigation_fault(self, now_s: float) -> str:
        """Why the vehicle's state must not be flown on now ("" if it may): the estimator
        diverged, not initialised or dead-reckoning too long, or the guidance output is
        not finite. The FC fails safe on it while armed."""
        ...

    def on_param_change(self, name: str, value: float) -> None:
        """Called for every parameter at boot and for each accepted change."""
        ...

    def on_reboot(self, now_s: float) -> None: ...
