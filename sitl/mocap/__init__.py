"""The motion-capture emulation: the Vicon model and its UDP Object Stream sender."""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from sitl.mocap.stream import ViconStreamer as ViconStreamer
    from sitl.mocap.vicon import ViconCamera as ViconCamera
    from sitl.mocap.vicon import ViconConfig as ViconConfig
    from sitl.mocap.vicon import ViconEmulator as ViconEmulator
    from sitl.mocap.vicon import ViconFrame as ViconFrame
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "ViconCamera": "sitl.mocap.vicon",
            "ViconConfig": "sitl.mocap.vicon",
            "ViconEmulator": "sitl.mocap.vicon",
            "ViconFrame": "sitl.mocap.vicon",
            "ViconStreamer": "sitl.mocap.stream",
        },
    )
