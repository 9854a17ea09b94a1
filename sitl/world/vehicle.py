"""One vehicle's body in the world: the airframe an FC flies (``Airframe``).

``VehicleBody`` is the world's unicycle plus an altitude, one row of the fleet's stacked
arrays (``sitl.world.fleet_physics.FleetPhysics``: the fleet kernel moves it). It
implements ``firmware_model.fc.hardware.Airframe``: the FC's motion set-points go into the
kernel's command and mode rows, its height sensor reads the true altitude and its battery
drains over an hour of flight. The FC never sees the planar truth: its position comes from
its estimator (IMU, flow and vision fixes).
"""

from __future__ import annotations

from firmware_model.fc.hardware import VerticalMode
from firmware_model.fc.telemetry import BatteryState
from sitl.world.dynamics import V_THETA, V_X, V_Y
from sitl.world.fleet_physics import FleetPhysics


class VehicleBody:
    """Row ``index`` of the fleet's physics, placed at its start pose."""

    def __init__(
        self,
        physics: FleetPhysics,
        index: int,
        start_xy_m: tuple[float, float],
        heading_rad: float,
    ) -> None:
        self.index = index
        self.physics = physics
        self.state = physics.bodies[index]  # a view: the fleet kernel moves it
        self._command = physics.commands[index]  # a view: (airspeed, turn rate) for the kernel
        self._start = (start_xy_m, heading_rad)
        self.reset()

    def reset(self) -> None:
        """Back to the start pose, on the ground, at rest."""
        (x, y), heading = self._start
        self.state[:] = 0.0
        self.state[V_X] = x
        self.state[V_Y] = y
        self.state[V_THETA] = heading
        self.physics.z_m[self.index] = 0.0
        self.physics.vz_mps[self.index] = 0.0

    @property
    def z_m(self) -> float:
        """True altitude, m."""
        return self.physics.z_m.item(self.index)

    def true_pose(self) -> tuple[float, float, float, float]:
        """True (x, y, z, heading): what the mocap sees."""
        state = self.state
        return float(state[V_X]), float(state[V_Y]), self.z_m, float(state[V_THETA])

    # ------------------------------------------------------------------ Airframe

    def altitude_m(self) -> float:
        return self.physics.z_m.item(self.index)

    def battery(self, now_s: float) -> BatteryState:
        remaining = max(0, 100 - int(now_s / 36.0))  # one hour of flight
        return BatteryState(
            voltage_v=16.8 - 0.02 * (100 - remaining), current_a=4.0, remaining_pct=remaining
        )

    def set_motion(
        self, planar: bool, vertical: VerticalMode, target_alt_m: float, rate_mps: float
    ) -> None:
        i = self.index
        physics = self.physics
        physics.formation[i] = 1.0 if planar else 0.0
        physics.commands[i] = 0.0
        physics.vertical[i] = (float(vertical), target_alt_m, rate_mps)

    def command(self, airspeed_mps: float, turn_rate_radps: float) -> None:
        command = self._command
        command[0] = airspeed_mps
        command[1] = turn_rate_radps
