"""Operator controls of the web view: fleet and per-vehicle commands, the mission, parameters,
and (with a SITL) the simulator's own controls.

They exist only for operator clients (those that opened the view's token URL): each gets its
own :class:`ControlPanel` in its client-scoped GUI. Every button calls the operator API
(``gcs.operator``, through an ``OperatorThread``) or the SITL control client
(``gcs.web.sitl_client``) from viser's callback threads; one action runs at a time across
all panels (a second click while one runs is refused with a notice). The outcome of the last
action is shown on every panel in an HTML line with ``data-action`` and ``data-ok``
("ok/total"), so a test or a script can read it from the page.
"""

from __future__ import annotations

import html
import logging
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

log = logging.getLogger(__name__)

ACTION_TIMEOUT_S = 60.0
LINK_PROFILES = ("ideal", "esp32", "esp32-powersave", "degraded")


def outcome_text(results: dict[int, Any]) -> tuple[int, int, str]:
    """(ok count, total, "1 ok, 2 FAILED: reason, ...") of a per-vehicle result dict."""
    ok = sum(1 for r in results.values() if getattr(r, "ok", False))
    parts = []
    for sysid, r in sorted(results.items()):
        good = getattr(r, "ok", False)
        detail = getattr(r, "detail", "")
        parts.append(f"{sysid} ok" if good else f"{sysid} FAILED ({detail})")
    return ok, len(results), ", ".join(parts)


class OperatorControls:
    """The actions and the operator clients' panels; ``operator`` is a started
    ``gcs.operator.OperatorThread``.

    The controls are client-scoped GUI (``client.gui``): :meth:`attach` builds a
    :class:`ControlPanel` for one operator client (the web view calls it only for clients
    that presented the token), so a read-only client never receives them. The panels share
    one action lock and the outcome line (every operator tab shows the last outcome).
    """

    def __init__(
        self,
        operator,
        vehicles: tuple[int, ...] = (1, 2, 3, 4, 5),
        *,
        sitl=None,
        cameras: tuple[str, ...] = (),
        mission_defaults: dict[str, float] | None = None,
        on_camera: Callable[[str, bool], None] | None = None,
    ) -> None:
        self.operator = operator
        self.sitl = sitl
        self.vehicles = tuple(vehicles)
        self.cameras = tuple(cameras)
        self.mission_defaults = {
            "center_x_m": 0.0,
            "center_y_m": 0.0,
            "semi_major_m": 3.0,
            "semi_minor_m": 2.0,
            "rotation_deg": 0.0,
            "altitude_m": 1.5,
            "speed_mps": 0.5,
            **(mission_defaults or {}),
        }
        self.on_camera = on_camera
        self._busy = threading.Lock()
        self._panels_lock = threading.Lock()
        self.panels: dict[int, ControlPanel] = {}
        """Client id -> that operator client's panel."""
        self.last: dict[str, Any] = {}
        self._result_html = '<div class="op-result" data-action="" data-ok="">-</div>'

    def attach(self, client: viser.ClientHandle) -> None:
        """Build the controls for ``client`` (once per client)."""
        with self._panels_lock:
            if client.client_id not in self.panels:
                self.panels[client.client_id] = ControlPanel(self, client.gui)

    def detach(self, client_id: int) -> None:
        """Forget a client's panel (viser removes its GUI with the connection)."""
        with self._panels_lock:
            self.panels.pop(client_id, None)

    def _show(self, action: str, ok: int | None, total: int | None, text: str) -> None:
        okay = "" if ok is None else f"{ok}/{total}"
        self.last = {"action": action, "ok": ok, "total": total, "text": text}
        self._result_html = (
            f'<div class="op-result" data-action="{html.escape(action)}" data-ok="{okay}" '
            f'style="font-size:11px"><b>{html.escape(action)}</b>: {html.escape(text)}</div>'
        )
        with self._panels_lock:
            panels = list(self.panels.values())
        for panel in panels:
            panel.result.content = self._result_html

    def run_action(self, action: str, work: Callable[[], Any]) -> None:
        """Run one action (refused while another runs) and show its outcome."""
        if not self._busy.acquire(blocking=False):
            log.warning("%s refused: another action is running", action)
            return
        try:
            self._show(action, None, None, "running ...")
            outcome = work()
            if isinstance(outcome, dict):
                ok, total, text = outcome_text(outcome)
                self._show(action, ok, total, text)
            else:
                self._show(action, 1, 1, str(outcome))
        except Exception as exc:  # shown to the operator, never raised into viser
            log.warning("%s failed: %s", action, exc)
            self._show(action, 0, 1, f"error: {exc}")
        finally:
            self._busy.release()

    def run_operator(self, action: str, fn: Callable) -> None:
        """An operator API call as an action."""
        self.run_action(action, lambda: self.operator.call(fn, ACTION_TIMEOUT_S))


class ControlPanel:
    """One operator client's folders: Commands, Mission, Parameters and (with a SITL) SITL.
    Its form fields are its own; the actions go through the shared :class:`OperatorControls`.
    """

    def __init__(self, controls: OperatorControls, gui: viser.GuiApi) -> None:
        self.controls = controls
        self.gui = gui
        ids = [str(v) for v in controls.vehicles]
        self.buttons: dict[str, viser.GuiButtonHandle] = {}
        with gui.add_folder("Commands", expand_by_default=True):
            self.result = gui.add_html(controls._result_html)
            fleet = [
                ("Arm all", lambda op: op.arm("all")),
                ("Take off all", lambda op: op.takeoff("all", wait=False)),
                ("Start", lambda op: op.start_formation("all")),
                ("Land all", lambda op: op.land("all", wait=False)),
                ("Disarm all", lambda op: op.disarm("all")),
            ]
            for label, fn in fleet:
                self._button(label, fn)
            self.vehicle = gui.add_dropdown("vehicle", ids, initial_value=ids[0])
            self.per_vehicle = gui.add_button_group(
                "this vehicle", ("arm", "take off", "start", "hold", "rtl", "land", "disarm")
            )
            self.per_vehicle.on_click(lambda event: self._vehicle_action(event.target.value))
        with gui.add_folder("Mission", expand_by_default=False):
            self.mission_fields = {
                key: gui.add_number(key, float(value), step=0.01)
                for key, value in controls.mission_defaults.items()
            }
            self._button("Upload mission", lambda op: op.upload_mission(self.form_mission()))
            self.mission_file = gui.add_upload_button(
                "Upload mission file (.toml, .waypoints, .plan)"
            )
            self.mission_file.on_upload(lambda event: self._upload_file(event.target.value))
        with gui.add_folder("Parameters", expand_by_default=False):
            self.param_vehicle = gui.add_dropdown("on", ["all", *ids], initial_value="all")
            self.param_name = gui.add_text("name", "FORM_U0")
            self.param_value = gui.add_number("value", 0.5, step=0.001)
            read = gui.add_button("Read parameter")
            read.on_click(lambda _: self._read_param())
            write = gui.add_button("Set parameter")
            write.on_click(lambda _: self._set_param())
        if controls.sitl is not None:
            self._sitl_folder(ids, controls.cameras)

    def _button(self, label: str, fn: Callable) -> viser.GuiButtonHandle:
        button = self.gui.add_button(label)
        button.on_click(lambda _: self.controls.run_operator(label, fn))
        self.buttons[label] = button
        return button

    # ------------------------------------------------------------------ actions

    def _vehicle_action(self, which: str) -> None:
        v = int(self.vehicle.value)
        actions = {
            "arm": lambda op: op.arm(v),
            "take off": lambda op: op.takeoff(v, wait=False),
            "start": lambda op: op.start_formation(v),
            "land": lambda op: op.land(v, wait=False),
            "hold": lambda op: op.hold(v),
            "rtl": lambda op: op.return_to_launch(v),
            "disarm": lambda op: op.disarm(v),
        }
        self.controls.run_operator(f"{which} {v}", actions[which])

    def form_mission(self):
        """The formation mission of the form's fields."""
        from firmware_model.ellipse import Ellipse
        from gcs.operator import FormationMission

        f = {k: h.value for k, h in self.mission_fields.items()}
        return FormationMission(
            ellipse=Ellipse(
                f["center_x_m"],
                f["center_y_m"],
                f["semi_major_m"],
                f["semi_minor_m"],
                math.radians(f["rotation_deg"]),
            ),
            altitude_m=f["altitude_m"],
            speed_mps=f["speed_mps"],
        )

    def _upload_file(self, uploaded) -> None:
        operator = self.controls.operator

        def work():
            mission = mission_from_upload(uploaded.name, uploaded.content)
            return operator.call(lambda op: op.upload_mission(mission), ACTION_TIMEOUT_S)

        self.controls.run_action(f"Upload {uploaded.name}", work)

    def _param_targets(self):
        v = self.param_vehicle.value
        return "all" if v == "all" else int(v)

    def _read_param(self) -> None:
        name = self.param_name.value.strip()
        target = self._param_targets()
        first = self.controls.vehicles[0] if target == "all" else target
        operator = self.controls.operator

        def work():
            value = operator.call(lambda op: op.get_param(first, name), ACTION_TIMEOUT_S)
            self.param_value.value = float(value)  # type: ignore[misc]  # (viser's typing)
            return f"{name} = {value:g} on {first}"

        self.controls.run_action(f"Read {name}", work)

    def _set_param(self) -> None:
        name = self.param_name.value.strip()
        value = float(self.param_value.value)
        target = self._param_targets()
        self.controls.run_operator(
            f"Set {name}={value:g}", lambda op: op.set_param(target, name, value)
        )

    # ------------------------------------------------------------------ SITL

    def _sitl_folder(self, ids: list[str], cameras: tuple[str, ...]) -> None:
        gui = self.gui
        sitl = self.controls.sitl
        run = self.controls.run_action
        with gui.add_folder("SITL", expand_by_default=False):
            self.wind = gui.add_slider("wind scale", 0.0, 0.2, 0.005, 0.025)
            apply_wind = gui.add_button("Set wind")
            apply_wind.on_click(
                lambda _: run("Set wind", lambda: _text(sitl.set_wind(self.wind.value)))
            )
            self.link_vehicle = gui.add_dropdown("link of", ids, initial_value=ids[-1])
            self.link_profile = gui.add_dropdown("profile", LINK_PROFILES, initial_value="esp32")
            set_profile = gui.add_button("Set link profile")
            set_profile.on_click(
                lambda _: run(
                    "Set link profile",
                    lambda: _text(
                        sitl.set_link_profile(int(self.link_vehicle.value), self.link_profile.value)
                    ),
                )
            )
            kill = gui.add_button_group("link", ("Kill link", "Restore link"))
            kill.on_click(
                lambda event: run(
                    event.target.value,
                    lambda: _text(
                        sitl.set_link_down(
                            int(self.link_vehicle.value), event.target.value == "Kill link"
                        )
                    ),
                )
            )
            if cameras:
                self.camera = gui.add_dropdown("camera", cameras, initial_value=cameras[0])
                occlude = gui.add_button_group("camera view", ("Occlude", "Restore"))
                occlude.on_click(lambda event: self._camera(event.target.value == "Occlude"))

    def _camera(self, blocked: bool) -> None:
        name = self.camera.value
        controls = self.controls

        def work():
            result = controls.sitl.set_camera_blocked(name, blocked)
            if controls.on_camera is not None:
                controls.on_camera(name, blocked)
            return _text(result)

        controls.run_action("Occlude camera" if blocked else "Restore camera", work)


def mission_from_upload(name: str, content: bytes):
    """The mission of an uploaded file (``.toml`` formation mission, QGC WPL 110 or a
    QGroundControl ``.plan``); a bad one raises MissionFileError naming the uploaded file's
    own name and the line or key."""
    from gcs.operator.mission_file import mission_suffix, parse_mission_text
    from gcs.operator.wpl import MissionFileError

    shown = Path(name).name or "the uploaded file"
    mission_suffix(shown)
    try:
        text = content.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MissionFileError(f"{shown}: not UTF-8 text (byte {exc.start})") from None
    return parse_mission_text(text, shown)


def _text(result: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in result.items())
