"""The web view: a Viser server, its scene and side panel, and the update loop.

``WebView(slot, config)`` serves on ``config.host:config.port`` (127.0.0.1 by default; a
host beyond loopback only with ``allow_remote``, and a warning; port 0 picks a free one;
viser moves on to the next port if the asked one is taken, so read :attr:`WebView.url`,
which carries the view's operator token). Every page request and websocket handshake
passes the view's :class:`gcs.web.access.ViewGate` (Origin check, token, roles;
:mod:`gcs.web.viser_hooks`). Its own thread runs the update loop at ``rate_hz``: take the
newest snapshot from the :class:`gcs.web.state.SnapshotSlot`, update the history, push the
scene and panel inside one ``server.atomic()`` (the browser applies a frame at once). A
frame without a new snapshot pushes nothing. Operator controls are per client: the caller
attaches them with :meth:`WebView.on_operator_connect` (only clients with the token get
them); a read-only client sees a note instead.
"""

from __future__ import annotations

import html
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import viser

from gcs.web import viser_hooks
from gcs.web.access import Role, ViewGate, check_view_host, is_loopback, remote_view_warning
from gcs.web.history import History
from gcs.web.panel import SidePanel
from gcs.web.scene import FleetScene, SceneConfig
from gcs.web.state import Snapshot, SnapshotSlot

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ViewConfig:
    """Where the view serves and how fast it updates."""

    host: str = "127.0.0.1"
    port: int = 8080
    rate_hz: float = 30.0
    plot_rate_hz: float = 2.0
    scene: SceneConfig = field(default_factory=SceneConfig)
    title: str = "formation GCS"
    camera_offset_m: tuple[float, float, float] = (1.0, -4.4, 3.3)
    """Initial camera, from the scene's ``focus_m``, for a ``view_extent_m`` of 7 m (scaled
    with it): from the south-south-east, 5.6 m from the lab ellipse's centre, which fills
    the viewport beside the panel."""
    trail_s: float = 35.0
    """Trail length (GCS seconds): about one lap of the lab ellipse."""
    allow_remote: bool = False
    """Serve on a host beyond loopback (``--allow-remote-view``)."""

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int):
            raise ValueError(f"view port must be an integer, got {self.port!r}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"view port must be 0-65535 (0: any free port), got {self.port}")
        if not (isinstance(self.rate_hz, (int, float)) and 0 < self.rate_hz <= 240):
            raise ValueError(f"view rate must be in (0, 240] Hz, got {self.rate_hz!r}")
        check_view_host(self.host, self.allow_remote)


PANEL_SHIFT = 0.2
"""The camera looks this fraction of the view extent east of the focus, so that the path
sits in the part of the page the docked panel leaves free."""


def initial_camera(config: ViewConfig) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The camera's start (position, look-at): the scene's focus plus the offset, both
    scaled to its view extent."""
    extent = config.scene.view_extent_m
    k = extent / 7.0
    fx, fy, fz = config.scene.focus_m
    look = (fx + PANEL_SHIFT * extent, fy, fz)
    position = tuple(c + k * o for c, o in zip(look, config.camera_offset_m, strict=True))
    return position, look


@dataclass
class ViewStats:
    """The update loop's counters (wall and CPU of its own thread)."""

    frames: int = 0
    """Frames pushed (a new snapshot each)."""
    idle_frames: int = 0
    """Frame slots without a new snapshot (nothing pushed)."""
    late_frames: int = 0
    """Frames that started more than one period late."""
    cpu_s: float = 0.0
    wall_s: float = 0.0
    push_s_max: float = 0.0
    push_s_sum: float = 0.0

    @property
    def cpu_share(self) -> float:
        return self.cpu_s / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def rate_hz(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else math.nan


class WebView:
    """Server + scene + panel + update thread (module docstring)."""

    def __init__(self, slot: SnapshotSlot, config: ViewConfig | None = None) -> None:
        self.slot = slot
        self.config = cfg = config if config is not None else ViewConfig()
        self.access = ViewGate(cfg.host)
        self.server = viser_hooks.start_server(cfg.host, cfg.port, self.access)
        try:
            viser_hooks.track_clients(
                self.server, self.access.client_opened, self.access.client_closed
            )
            viser_hooks.guard_messages(
                self.server,
                lambda client_id: self.access.role(client_id) is Role.OPERATOR,
                self.access.refused,
            )
            self.server.on_client_connect(self._show_role)
            self.server.gui.configure_theme(control_width="large", show_share_button=False)
            self.server.gui.main_panel.dock_right()
            self.server.gui.set_panel_label(cfg.title)
            self.server.initial_camera.position, self.server.initial_camera.look_at = (
                initial_camera(cfg)
            )
            self.scene = FleetScene(self.server, cfg.scene)
            self.panel = SidePanel(self.server, cfg.plot_rate_hz)
            self.history = History(trail_s=cfg.trail_s)
        except Exception:
            self._stop_server()
            raise
        if not is_loopback(cfg.host):
            log.warning(remote_view_warning(cfg.host, self.port))
        self.stats = ViewStats()
        self.frame_hooks: list[Callable[[Snapshot], None]] = []
        """Called in the update thread after each pushed frame (controls refresh)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_count = -1
        self.last_snapshot: Snapshot | None = None

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def viewer_url(self) -> str:
        """The page without the token: a read-only view."""
        host = self.config.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "", "::") else host
        shown = f"[{shown}]" if ":" in shown else shown
        return f"http://{shown}:{self.port}/"

    @property
    def url(self) -> str:
        """The operator's URL (with this view's token): what the CLI prints to open."""
        return f"{self.viewer_url}?token={self.access.token}"

    def on_operator_connect(self, cb: Callable[[viser.ClientHandle], None]) -> None:
        """``cb(client)`` for every client that presented the token (also those already
        connected). It runs on viser's event loop, before the client's next message, so the
        client is still connected (``cb`` must not block)."""

        async def for_operators(client: viser.ClientHandle) -> None:
            if self.access.role(client.client_id) is Role.OPERATOR:
                cb(client)

        self.server.on_client_connect(for_operators)

    def on_client_disconnect(self, cb: Callable[[int], None]) -> None:
        """``cb(client_id)`` when a client is gone."""
        self.server.on_client_disconnect(lambda client: cb(client.client_id))

    async def _show_role(self, client: viser.ClientHandle) -> None:
        role = self.access.role(client.client_id)
        if role is Role.OPERATOR:
            text = "operator: controls enabled"
        else:
            text = (
                "read-only view: the controls need the URL with the token "
                "(printed by formation gcs / formation demo)"
            )
        client.gui.add_html(
            f'<div class="view-role" data-role="{role.value}" style="font-size:11px">'
            f"{html.escape(text)}</div>",
            order=-1.0,
        )

    def start(self) -> WebView:
        """Start the update thread."""
        self._thread = threading.Thread(target=self._loop, name="web-view", daemon=True)
        self._thread.start()
        return self

    def push(self, snap: Snapshot) -> None:
        """One frame: history, scene, panel, hooks, atomically for the browser."""
        fired = self.history.update(snap)
        with self.server.atomic():
            self.scene.update(snap, self.history, fired)
            self.panel.update(snap, self.history)
            for hook in self.frame_hooks:
                hook(snap)
        self.last_snapshot = snap

    def _loop(self) -> None:
        period = 1.0 / self.config.rate_hz
        wall0, cpu0 = time.monotonic(), time.thread_time()
        next_s = wall0
        st = self.stats
        while not self._stop.is_set():
            now = time.monotonic()
            if now < next_s:
                if self._stop.wait(next_s - now):
                    break
                now = time.monotonic()
            if now - next_s > period:
                st.late_frames += 1
                next_s = now
            next_s += period
            count = self.slot.count
            snap = self.slot.get()
            if snap is None or count == self._last_count:
                st.idle_frames += 1
            else:
                self._last_count = count
                t0 = time.perf_counter()
                try:
                    self.push(snap)
                except Exception:  # a bad frame must not end the view
                    log.exception("web view frame failed")
                dt = time.perf_counter() - t0
                st.frames += 1
                st.push_s_sum += dt
                st.push_s_max = max(st.push_s_max, dt)
            st.cpu_s = time.thread_time() - cpu0
            st.wall_s = time.monotonic() - wall0

    def stop(self) -> None:
        """Stop the loop and the server (the port is free afterwards)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._stop_server()

    def _stop_server(self) -> None:
        viser_hooks.stop_server(self.server)
