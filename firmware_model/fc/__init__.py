"""The flight-controller application: sans-IO MAVLink services and the per-FC endpoint.

Bytes and simulated time in (every method takes ``now_s``), bytes out; no sockets, no wall
clock, no threads (tests/test_layering.py). The hardware it runs on is behind the protocols
of :mod:`firmware_model.fc.hardware` (the airframe, the vision sensor) and
:mod:`firmware_model.fc.flash` (the parameter and mission flash). See docs/fc_services.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from firmware_model.fc.endpoint import FlightControllerEndpoint as FlightControllerEndpoint
    from firmware_model.fc.fc_params import FC_PARAMS as FC_PARAMS
    from firmware_model.fc.flash import Flash as Flash
    from firmware_model.fc.flash import MemoryFlash as MemoryFlash
    from firmware_model.fc.flash import MissionFlash as MissionFlash
    from firmware_model.fc.flash import ParamFlash as ParamFlash
    from firmware_model.fc.flight import FormationFlight as FormationFlight
    from firmware_model.fc.hardware import Airframe as Airframe
    from firmware_model.fc.hardware import VerticalMode as VerticalMode
    from firmware_model.fc.hardware import VisionFix as VisionFix
    from firmware_model.fc.hardware import VisionSensor as VisionSensor
    from firmware_model.fc.interface import VehicleInterface as VehicleInterface
    from firmware_model.fc.interface import VehicleReply as VehicleReply
    from firmware_model.fc.navigation import NavEstimate as NavEstimate
    from firmware_model.fc.navigation import Navigation as Navigation
    from firmware_model.fc.telemetry import SensorHealth as SensorHealth
    from firmware_model.fc.telemetry import VehicleState as VehicleState
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "FlightControllerEndpoint": "firmware_model.fc.endpoint",
            "FC_PARAMS": "firmware_model.fc.fc_params",
            "Flash": "firmware_model.fc.flash",
            "MemoryFlash": "firmware_model.fc.flash",
            "MissionFlash": "firmware_model.fc.flash",
            "ParamFlash": "firmware_model.fc.flash",
            "FormationFlight": "firmware_model.fc.flight",
            "Airframe": "firmware_model.fc.hardware",
            "VerticalMode": "firmware_model.fc.hardware",
            "VisionFix": "firmware_model.fc.hardware",
            "VisionSensor": "firmware_model.fc.hardware",
            "VehicleInterface": "firmware_model.fc.interface",
            "VehicleReply": "firmware_model.fc.interface",
            "NavEstimate": "firmware_model.fc.navigation",
            "Navigation": "firmware_model.fc.navigation",
            "SensorHealth": "firmware_model.fc.telemetry",
            "VehicleState": "firmware_model.fc.telemetry",
        },
    )
