"""The SITL as a test fixture for MAVLink integration tests (docs/testing_with_formation_sitl.md).

* :func:`sitl_fleet` / :func:`async_sitl_fleet`: N emulated vehicles (5-100, whole
  formations of five) on free ports for one ``with`` block, as a subprocess or in-process,
  yielding a :class:`SitlFleet` (connection strings, GCS and control ports, helpers);
* :class:`FleetControl` (``fleet.control``): partitions, link profile and loss, wind,
  kill and restart a vehicle, freeze the clock;
* the pytest plugin (``formation_sitl.testing.plugin``, registered through ``pytest11``):
  the ``sitl_fleet`` and ``sitl_vehicle`` fixtures, the ``sitl`` marker and ``--sitl-*``
  options, safe under pytest-xdist;
* :func:`reserve_ports`: a block of free UDP ports no other fixture on the machine holds.
"""

from __future__ import annotations

from formation_sitl.testing.control import FleetControl, SitlControlError
from formation_sitl.testing.fleet import (
    FleetOptions,
    FleetPorts,
    FleetVehicle,
    SitlExitError,
    SitlFleet,
    SitlStartError,
    Timings,
    async_sitl_fleet,
    sitl_fleet,
)
from formation_sitl.testing.ports import (
    NoFreePortsError,
    PortBlock,
    PortsStillBoundError,
    reserve_ports,
)

__all__ = [
    "FleetControl",
    "FleetOptions",
    "FleetPorts",
    "FleetVehicle",
    "NoFreePortsError",
    "PortBlock",
    "PortsStillBoundError",
    "SitlControlError",
    "SitlExitError",
    "SitlFleet",
    "SitlStartError",
    "Timings",
    "async_sitl_fleet",
    "reserve_ports",
    "sitl_fleet",
]
