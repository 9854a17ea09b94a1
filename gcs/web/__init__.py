"""The GCS web view: the 3D scene and side panel in the browser (docs/web_view.md)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from firmware_model.exports import lazy_exports

if TYPE_CHECKING:
    from gcs.web.scene import SceneConfig as SceneConfig
    from gcs.web.session import GcsViewSession as GcsViewSession
    from gcs.web.state import Snapshot as Snapshot
    from gcs.web.state import SnapshotSlot as SnapshotSlot
    from gcs.web.view import ViewConfig as ViewConfig
    from gcs.web.view import WebView as WebView
else:  # (the type checker sees the imports above, not the lazy hook)
    __all__, __getattr__, __dir__ = lazy_exports(
        __name__,
        {
            "GcsViewSession": "gcs.web.session",
            "Snapshot": "gcs.web.state",
            "SnapshotSlot": "gcs.web.state",
            "ViewConfig": "gcs.web.view",
            "WebView": "gcs.web.view",
            "SceneConfig": "gcs.web.scene",
        },
    )
