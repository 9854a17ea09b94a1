"""The world around the flight controllers: bodies, wind, sensors, the navigation chain."""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from sitl.world.fleet_physics import FleetPhysics as FleetPhysics
    from sitl.world.navigation import InternalVision as InternalVision
    from sitl.world.navigation import attach_sensors as attach_sensors
    from sitl.world.sensors import SensorConfig as SensorConfig
    from sitl.world.sensors import SensorSuite as SensorSuite
    from sitl.world.vehicle import VehicleBody as VehicleBody
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "FleetPhysics": "sitl.world.fleet_physics",
            "InternalVision": "sitl.world.navigation",
            "attach_sensors": "sitl.world.navigation",
            "SensorConfig": "sitl.world.sensors",
            "SensorSuite": "sitl.world.sensors",
            "VehicleBody": "sitl.world.vehicle",
        },
    )
