"""What the FC software sees of its hardware: sensors in, actuator commands out.

The firmware (``firmware_model.fc.flight.FormationFlight``) drives its airframe only
through :class:`Airframe`, and takes vision fixes wired into the FC through
:class:`VisionSensor`; the SITL's world implements both (``sitl.world.vehicle``,
``sitl.world.navigation``), a real FC would implement them with its drivers. The IMU and
optical flow feed the FC's estimator inside the SITL's compiled fleet kernel (the 200 Hz
chain, ``sitl.world.fleet_physics``), on the estimator's own arrays.

World frame: x east, y north, z up.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import IntEnum
from typing import Protocol

from firmware_model.fc.telemetry import BatteryState


class VerticalMode(IntEnum):
    """What the altitude controller does (the airframe's vertical set-point)."""

    STILL = 0
    """On the ground, or holding the current altitude."""
    CLIMB = 1
    """Up at the given rate to the target altitude."""
    LAND = 2
    """Down at the given rate to the floor."""
    HOVER = 3
    """Settle on the target altitude (formation, hold)."""
    TO_ALT = 4
    """Towards the target altitude at the given rate, up or down (a mission's GoTo leg)."""


class Airframe(Protocol):
    """One FC's airframe: its height sensor and battery in, its motion set-points out."""

    def altitude_m(self) -> float:
        """Height above the hall origin, m (the height sensor)."""
        ...

    def battery(self, now_s: float) -> BatteryState:
        """The battery monitor's readings."""
        ...

    def set_motion(
        self, planar: bool, vertical: VerticalMode, target_alt_m: float, rate_mps: float
    ) -> None:
        """New set-points: ``planar`` flies the planar command (else the horizontal position
        is held), the vertical mode with its target and rate; the planar command is zeroed."""
        ...

    def command(self, airspeed_mps: float, turn_rate_radps: float) -> None:
        """The planar command: airspeed and turn rate (used while ``planar``)."""
        ...


class VisionFix(Protocol):
    """A vision (mocap) fix, world frame, taken at ``t_meas_s`` (any record with these)."""

    @property
    def t_meas_s(self) -> float: ...

    @property
    def x_m(self) -> float: ...

    @property
    def y_m(self) -> float: ...

    @property
    def z_m(self) -> float: ...

    @property
    def yaw_rad(self) -> float: ...


class VisionSensor(Protocol):
    """A vision input wired into the FC (the SITL's emulated mocap path)."""

    next_event_s: float
    """Before this (less 1e-9 s) :meth:`poll` has nothing to deliver."""

    def reset(self, now_s: float) -> None:
        """The FC restarted its navigation: fixes in flight are dropped."""
        ...

    def poll(self, t_s: float) -> Sequence[VisionFix]:
        """The fixes that arrived by ``t_s``, oldest first."""
        ...
