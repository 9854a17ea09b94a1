"""The networked SITL: the loop, its clock, UDP edges, control channel, fleet and workers."""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from sitl.runtime.clock import SimClock as SimClock
    from sitl.runtime.control import SitlControl as SitlControl
    from sitl.runtime.flash_files import FileFlash as FileFlash
    from sitl.runtime.fleet import Fleet as Fleet
    from sitl.runtime.fleet import FleetUnit as FleetUnit
    from sitl.runtime.fleet import build_fleet as build_fleet
    from sitl.runtime.loop import PortConfig as PortConfig
    from sitl.runtime.loop import Sitl as Sitl
    from sitl.runtime.loop import SitlConfig as SitlConfig
    from sitl.runtime.truth_metrics import TruthMetrics as TruthMetrics
    from sitl.runtime.workers import SitlWorkers as SitlWorkers
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "PortConfig": "sitl.runtime.loop",
            "Sitl": "sitl.runtime.loop",
            "SitlConfig": "sitl.runtime.loop",
            "SimClock": "sitl.runtime.clock",
            "SitlControl": "sitl.runtime.control",
            "Fleet": "sitl.runtime.fleet",
            "FleetUnit": "sitl.runtime.fleet",
            "build_fleet": "sitl.runtime.fleet",
            "FileFlash": "sitl.runtime.flash_files",
            "TruthMetrics": "sitl.runtime.truth_metrics",
            "SitlWorkers": "sitl.runtime.workers",
        },
    )
