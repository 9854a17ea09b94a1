"""The SITL as a test fixture for MAVLink integration tests (docs/testing_with_formation_sitl.md).

* :func:`sitl_fleet` / :func:`async_sitl_fleet`: N emulated vehicles (5-100, whole
  formations of five) on free ports for one ``with`` block, as a subprocess or in-process,
  yielding a :class:`SitlFleet` (connection strings, GCS and control ports, helpers);
* :class:`FleetControl` (``fleet.control``): partitions, link profile and loss, wind,
  kill and restart a vehicle, freeze the clock;
* the pytest plugin (``formation_sitl.testing.plugin``, registered through ``pytest11``):
  the ``sitl_fleet`` and ``sitl_vehicle`` fixtures, the ``sitl`` marker and ``--sitl-*``
  options, safe under pytest-xdist;
* :func:`reserve_ports`: a block of free UDP ports no other fixture on the machine holds;
* smaller doubles for unit tests: :mod:`~formation_sitl.testing.endpoint` (one real FC
  endpoint on a fake vehicle at simulated time, driven by bytes), :class:`FakeFleet`
  (fake vehicles on the wire, to test a ground station), :func:`feed_vicon` (a synthetic
  Vicon UDP stream), :func:`running_gcs` (the project's ground station in a thread).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from formation_sitl.testing.control import FleetControl as FleetControl
    from formation_sitl.testing.endpoint import FakeVehicle as FakeVehicle
    from formation_sitl.testing.endpoint import booted as booted
    from formation_sitl.testing.endpoint import make_fc as make_fc
    from formation_sitl.testing.fake_fleet import FakeFleet as FakeFleet
    from formation_sitl.testing.fleet import FleetOptions as FleetOptions
    from formation_sitl.testing.fleet import FleetPorts as FleetPorts
    from formation_sitl.testing.fleet import FleetVehicle as FleetVehicle
    from formation_sitl.testing.fleet import SitlExitError as SitlExitError
    from formation_sitl.testing.fleet import SitlFleet as SitlFleet
    from formation_sitl.testing.fleet import SitlStartError as SitlStartError
    from formation_sitl.testing.fleet import Timings as Timings
    from formation_sitl.testing.fleet import async_sitl_fleet as async_sitl_fleet
    from formation_sitl.testing.fleet import sitl_fleet as sitl_fleet
    from formation_sitl.testing.gcs_process import running_gcs as running_gcs
    from formation_sitl.testing.ports import NoFreePortsError as NoFreePortsError
    from formation_sitl.testing.ports import PortBlock as PortBlock
    from formation_sitl.testing.ports import PortsStillBoundError as PortsStillBoundError
    from formation_sitl.testing.ports import reserve_ports as reserve_ports
    from formation_sitl.testing.vicon_feed import feed_vicon as feed_vicon
    from gcs.web.sitl_client import SitlControlError as SitlControlError
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "FleetControl": "formation_sitl.testing.control",
            "FakeVehicle": "formation_sitl.testing.endpoint",
            "booted": "formation_sitl.testing.endpoint",
            "make_fc": "formation_sitl.testing.endpoint",
            "FakeFleet": "formation_sitl.testing.fake_fleet",
            "running_gcs": "formation_sitl.testing.gcs_process",
            "feed_vicon": "formation_sitl.testing.vicon_feed",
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
