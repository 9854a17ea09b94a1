"""The onboard software of one flight controller (pure, deterministic; docs/architecture.md).

Its public API is below (imported when first used: ``firmware_model.exports``); the
flight-controller application is :mod:`firmware_model.fc`, the MAVLink dialect and frame
conventions :mod:`firmware_model.mavlink`. Importing the package configures the compiled
kernels' cache (``firmware_model.numba_cache``) before any kernel is compiled.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model import numba_cache as _numba_cache
from firmware_model.exports import lazy_exports

_numba_cache.configure()

if TYPE_CHECKING:
    from firmware_model.config import ConfigError as ConfigError
    from firmware_model.ellipse import Ellipse as Ellipse
    from firmware_model.estimator import OnboardEstimator as OnboardEstimator
    from firmware_model.formation import FormationGuidance as FormationGuidance
    from firmware_model.layout import Layout as Layout
    from firmware_model.mission import MissionItem as MissionItem
    from firmware_model.modes import Behaviour as Behaviour
    from firmware_model.modes import FlightMode as FlightMode
    from firmware_model.params import CONTROL_PARAMS as CONTROL_PARAMS
    from firmware_model.params import ParamDef as ParamDef
    from firmware_model.ranges import Range as Range
    from firmware_model.schedule import Periodic as Periodic
    from firmware_model.topology import Topology as Topology
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "ConfigError": "firmware_model.config",
            "Ellipse": "firmware_model.ellipse",
            "OnboardEstimator": "firmware_model.estimator",
            "FormationGuidance": "firmware_model.formation",
            "Layout": "firmware_model.layout",
            "MissionItem": "firmware_model.mission",
            "Behaviour": "firmware_model.modes",
            "FlightMode": "firmware_model.modes",
            "CONTROL_PARAMS": "firmware_model.params",
            "ParamDef": "firmware_model.params",
            "Range": "firmware_model.ranges",
            "Periodic": "firmware_model.schedule",
            "Topology": "firmware_model.topology",
        },
    )
