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

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from formation_sitl.testing.control import FleetControl as FleetControl
    from formation_sitl.testing.fleet import FleetOptions as FleetOptions
    from formation_sitl.testing.fleet import FleetPorts as FleetPorts
    from formation_sitl.testing.fleet import FleetVehicle as FleetVehicle
    from formation_sitl.testing.fleet import SitlExitError as SitlExitError
    from formation_sitl.testing.fleet import SitlFleet as SitlFleet
    from formation_sitl.testing.fleet import SitlStartError as SitlStartError
    from formation_sitl.testing.fleet import Timings as Timings
    from formation_sitl.testing.fleet import async_sitl_fleet as async_sitl_fleet
    from formation_sitl.testing.fleet import sitl_fleet as sitl_fleet
    from formation_sitl.testing.ports import NoFreePortsError as NoFreePortsError
    from formation_sitl.testing.ports import PortBlock as PortBlock
    from formation_sitl.testing.ports import PortsStillBoundError as PortsStillBoundError
    from formation_sitl.testing.ports import reserve_ports as reserve_ports
    from gcs.web.sitl_client import SitlControlError as SitlControlError
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "FleetControl": "formation_sitl.testing.control",
            "FleetOptions": "formation_sitl.testing.fleet",
            "FleetPorts": "formation_sitl.testing.fleet",
            "FleetVehicle": "formation_sitl.testing.fleet",
            "SitlExitError": "formation_sitl.testing.fleet",
            "SitlFleet": "formation_sitl.testing.fleet",
            "SitlStartError": "formation_sitl.testing.fleet",
            "Timings": "formation_sitl.testing.fleet",
            "async_sitl_fleet": "formation_sitl.testing.fleet",
            "sitl_fleet": "formation_sitl.testing.fleet",
            "NoFreePortsError": "formation_sitl.testing.ports",
            "PortBlock": "formation_sitl.testing.ports",
            "PortsStillBoundError": "formation_sitl.testing.ports",
            "reserve_ports": "formation_sitl.testing.ports",
            "SitlControlError": "gcs.web.sitl_client",
        },
    )
