"""The ground station: Vicon in, the fitted ellipse and the poses out, the vehicles' telemetry
tracked (docs/gcs.md); the operator services are :mod:`gcs.operator`, the web view
:mod:`gcs.web`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from gcs.app import GcsConfig as GcsConfig
    from gcs.app import GroundStation as GroundStation
    from gcs.ellipse_fit import FitResult as FitResult
    from gcs.ellipse_fit import SlidingEllipseFitter as SlidingEllipseFitter
    from gcs.ellipse_fit import fit_ellipse as fit_ellipse
    from gcs.vehicles import VehicleRegistry as VehicleRegistry
    from gcs.vehicles import VehicleState as VehicleState
    from gcs.vicon_client import ViconReceiver as ViconReceiver
    from gcs.vicon_client import ViconReceiverConfig as ViconReceiverConfig
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "GcsConfig": "gcs.app",
            "GroundStation": "gcs.app",
            "FitResult": "gcs.ellipse_fit",
            "SlidingEllipseFitter": "gcs.ellipse_fit",
            "fit_ellipse": "gcs.ellipse_fit",
            "VehicleRegistry": "gcs.vehicles",
            "VehicleState": "gcs.vehicles",
            "ViconReceiver": "gcs.vicon_client",
            "ViconReceiverConfig": "gcs.vicon_client",
        },
    )
