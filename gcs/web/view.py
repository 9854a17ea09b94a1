"""The web view: a Viser server, its scene and side panel, and the update loop.

``WebView(slot, config)`` serves on ``config.host:config.port`` (127.0.0.1 by default; port 0
picks a free one; viser moves on to the next port if the asked one is taken, so read
:attr:`WebView.url`). Its own thread runs the update loop at ``rate_hz``: take the newest
snapshot from the :class:`gcs.web.state.SnapshotSlot`, update the history, push the scene
and panel inside one ``server.atomic()`` (the browser applies a frame at once). A frame
without a new snapshot pushes nothing. Controls (operator, SITL) are attached by the
caller with :meth:`WebView.add_controls`.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import viser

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
    camera_position_m: tuple[float, float, float] = (2.2, -7.2, 5.6)
    """Initial camera for the 10 m hall (scaled with the hall's size)."""
    camera_look_at_m: tuple[float, float, float] = (0.0, 0.4, 0.6)
    trail_s: float = 35.0
    """Trail length (GCS seconds): about one lap of the lab ellipse."""

    def __post_init__(self) -> None:
        if isinstance(self.port, bool) or not isinstance(self.port, int):
            raise ValueError(f"view port must be an integer, got {self.port!r}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"view port must be 0-65535 (0: any free port), got {self.port}")
        if not (isinstance(self.rate_hz, (int, float)) and 0 < self.rate_hz <= 240):
            raise ValueError(f"view rate must be in (0, 240] Hz, got {self.rate_hz!r}")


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
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner; we print the URL
            self.server = viser.ViserServer(host=cfg.host, port=cfg.port, verbose=False)
        try:
            self.server.gui.configure_theme(control_width="large", show_share_button=False)
            self.server.gui.main_panel.dock_right()
            self.server.gui.set_panel_label(cfg.title)
            k = max(1.0, cfg.scene.hall_x_m / 10.0)  # frame larger halls (paper scale)
            self.server.initial_camera.position = tuple(k * c for c in cfg.camera_position_m)
            self.server.initial_camera.look_at = tuple(k * c for c in cfg.camera_look_at_m)
            self.scene = FleetScene(self.server, cfg.scene)
            self.panel = SidePanel(self.server, cfg.plot_rate_hz)
            self.history = History(trail_s=cfg.trail_s)
        except Exception:
            self._stop_server()
            raise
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
    def url(self) -> str:
        host = self.config.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.port}/"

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
        with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
            self.server.stop()
