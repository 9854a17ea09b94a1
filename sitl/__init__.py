"""The simulation around the flight controllers (docs/architecture.md).

``scenario`` (the typed scenario files) on top of five parts: ``batch`` (many formations,
compiled, perfect network), ``world`` (bodies, wind, sensors), ``links`` (the ESP32 Wi-Fi
link model and medium), ``mocap`` (the Vicon emulator and stream) and ``runtime`` (the
networked SITL's loop, clock, UDP edges, fleet and workers).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from sitl.batch.run import BatchResult as BatchResult
    from sitl.batch.run import run_batch as run_batch
    from sitl.runtime.loop import Sitl as Sitl
    from sitl.runtime.loop import SitlConfig as SitlConfig
    from sitl.scenario import Scenario as Scenario
    from sitl.scenario import ScenarioError as ScenarioError
    from sitl.scenario import load_scenario as load_scenario
    from sitl.scenario import parse_scenario as parse_scenario
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "Scenario": "sitl.scenario",
            "ScenarioError": "sitl.scenario",
            "load_scenario": "sitl.scenario",
            "parse_scenario": "sitl.scenario",
            "Sitl": "sitl.runtime.loop",
            "SitlConfig": "sitl.runtime.loop",
            "BatchResult": "sitl.batch.run",
            "run_batch": "sitl.batch.run",
        },
    )
