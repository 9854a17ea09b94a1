"""The Wi-Fi links: the ESP32 bridge link model and the medium that routes through it."""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from sitl.links.link import Direction as Direction
    from sitl.links.link import Link as Link
    from sitl.links.link import LinkStats as LinkStats
    from sitl.links.link import duplex_links as duplex_links
    from sitl.links.medium import Delivery as Delivery
    from sitl.links.medium import DeliveryKind as DeliveryKind
    from sitl.links.medium import PassThrough as PassThrough
    from sitl.links.medium import WifiMedium as WifiMedium
    from sitl.links.profile import LinkProfile as LinkProfile
    from sitl.links.profile import load_profile as load_profile
    from sitl.links.profile import shipped_profiles as shipped_profiles
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "Direction": "sitl.links.link",
            "Link": "sitl.links.link",
            "LinkStats": "sitl.links.link",
            "duplex_links": "sitl.links.link",
            "Delivery": "sitl.links.medium",
            "DeliveryKind": "sitl.links.medium",
            "PassThrough": "sitl.links.medium",
            "WifiMedium": "sitl.links.medium",
            "LinkProfile": "sitl.links.profile",
            "load_profile": "sitl.links.profile",
            "shipped_profiles": "sitl.links.profile",
        },
    )
