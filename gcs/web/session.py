"""A running GCS with its web view: snapshots, view, operator controls, SITL controls.

``GcsViewSession.start(gcs, ...)`` hooks a :class:`gcs.web.state.GcsSnapshotPublisher` into
the ground station's loop, serves the :class:`gcs.web.view.WebView` and gives every operator
client (one that opened ``view.url``, with the token) the operator controls (an
``OperatorThread`` on the vehicles' API ports, or the one given) and, with
``sitl_control_port``, the SITL-only controls (its client socket on ``sitl_client_port``,
0: any free one). :meth:`close` undoes all of it.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from firmware_model.mavlink.signing import SigningKey
from gcs.mavlink_link import VIEW_OPERATOR_LINK_ID
from gcs.web.controls import OperatorControls
from gcs.web.scene import SceneConfig
from gcs.web.state import GcsSnapshotPublisher, SnapshotSlot
from gcs.web.view import ViewConfig, WebView

if TYPE_CHECKING:
    from gcs.app import GroundStation


@dataclass
class GcsViewSession:
    """What :meth:`start` set up."""

    gcs: GroundStation
    slot: SnapshotSlot
    view: WebView
    operator: object | None = None
    controls: OperatorControls | None = None
    sitl: object | None = None
    _owned: list = field(default_factory=list)

    @classmethod
    def start(
        cls,
        gcs: GroundStation,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        allow_remote: bool = False,
        rate_hz: float = 30.0,
        scene: SceneConfig | None = None,
        operator=None,
        api_base: int = 14540,
        vehicles: tuple[int, ...] = (1, 2, 3, 4, 5),
        sitl_control_port: int | None = None,
        sitl_client_port: int = 0,
        mission_defaults: dict[str, float] | None = None,
        signing_key: SigningKey | None = None,
    ) -> GcsViewSession:
        slot = SnapshotSlot()
        gcs.after_poll = GcsSnapshotPublisher(slot, rate_hz=max(60.0, 2 * rate_hz))
        config = ViewConfig(
            host=host,
            port=port,
            rate_hz=rate_hz,
            scene=scene or SceneConfig(),
            allow_remote=allow_remote,
        )
        view = WebView(slot, config)
        session = cls(gcs, slot, view)
        try:
            if operator is None:
                from gcs.operator import OperatorThread

                operator = OperatorThread.start(  # (its commands signed: link id 1)
                    api_host="127.0.0.1",
                    api_base=api_base,
                    count=len(vehicles),
                    signing_key=signing_key,
                    link_id=VIEW_OPERATOR_LINK_ID,
                )
                session._owned.append(operator)
            session.operator = operator
            if sitl_control_port is not None:
                from gcs.web.sitl_client import SitlControlClient

                session.sitl = SitlControlClient(sitl_control_port, bind_port=sitl_client_port)
                session._owned.append(session.sitl)
            cameras = tuple(c.name for c in view.config.scene.cameras)
            session.controls = controls = OperatorControls(
                operator,
                vehicles,
                sitl=session.sitl,
                cameras=cameras,
                on_camera=view.scene.set_camera_blocked,
                mission_defaults=mission_defaults,
            )
            view.on_operator_connect(controls.attach)
            view.on_client_disconnect(controls.detach)
            view.start()
        except BaseException:
            session.close()
            raise
        return session

    def close(self) -> None:
        """Stop the view and whatever the session opened; unhook the GCS."""
        with contextlib.suppress(Exception):
            self.view.stop()
        for thing in reversed(self._owned):
            with contextlib.suppress(Exception):
                thing.close()
        self._owned.clear()
        if getattr(self.gcs, "after_poll", None) is not None:
            self.gcs.after_poll = None
