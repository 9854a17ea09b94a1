"""The web view in a real headless Chromium against a real SITL subprocess (issue 7).

One SITL (lab scenario, esp32 links, Vicon stream, ``--vision mavlink``), one ground station
(in a thread) with its web view and operator controls, one browser page for the module,
opened on the operator's token URL (``view.url``). The tests run in file order: load,
vehicles listed and shown, a mission from the form, arm all + start, screenshot; then, in
fresh browser contexts, the page without the token (read-only: no controls) and a foreign
page's websocket to the view (refused at the handshake: issue 12, row 9). Every wait is on a
DOM condition or a MAVLink message, with a timeout. Chromium missing = failure
(browser_harness).
"""

from __future__ import annotations

import http.server
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
import viser
from browser_harness import SCENE_VEHICLES_JS, chromium_page, scene_labels
from mav_client import MavClient
from sitl_harness import free_port_block, running_sitl

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect
from gcs.app import GcsConfig, GroundStation
from gcs.operator import FormationMission, OperatorThread
from gcs.web.scene import SceneConfig, lab_cameras
from gcs.web.session import GcsViewSession
from gcs.web.synthetic import lab_slots

pytestmark = pytest.mark.slow

FORMATION = dialect.FORMATION_CUSTOM_MODE_MISSION
ARMED = dialect.MAV_MODE_FLAG_SAFETY_ARMED
LOAD_TIMEOUT_MS = 30_000
ROWS = ".vehicle-row"
EVIL_HOST = "evil.example.com"
"""Resolved to 127.0.0.1 by the test's Chromium (``--host-resolver-rules``)."""
SUBPROTOCOL = f"viser-v{viser.__version__}"


@dataclass
class Live:
    sitl: object
    gcs: GroundStation
    session: GcsViewSession
    page: object
    console: object
    tmp: Path


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("web")
    vicon_port = free_port_block(2)
    control_port = vicon_port + 1
    args = ["--scenario", "lab", "--links", "esp32", "--vision", "mavlink"]
    args += ["--vicon-port", str(vicon_port), "--control-port", str(control_port)]
    with running_sitl(tmp, *args) as sitl:
        gcs = GroundStation(GcsConfig(port=sitl.gcs_port, vicon_port=vicon_port))
        stop = threading.Event()
        thread = threading.Thread(target=gcs.run, args=(stop,), daemon=True)
        thread.start()
        scene = SceneConfig(cameras=lab_cameras(), slots=lab_slots())
        session = GcsViewSession.start(
            gcs, port=0, scene=scene, api_base=sitl.api_base, sitl_control_port=control_port
        )
        try:
            resolve = f"--host-resolver-rules=MAP {EVIL_HOST} 127.0.0.1"
            with chromium_page(extra_args=(resolve,)) as (page, console):
                page.goto(session.view.url)
                yield Live(sitl, gcs, session, page, console, tmp)
        finally:
            session.close()
            stop.set()
            thread.join(10.0)
            gcs.close()


def _rows_where(page, condition_js: str, n: int = 5, timeout_ms: int = 30_000) -> None:
    """Wait until ``n`` table rows satisfy ``condition_js`` (a JS expression on ``r``)."""
    page.wait_for_function(
        f"() => Array.from(document.querySelectorAll('{ROWS}')).filter(r => {condition_js})"
        f".length === {n}",
        timeout=timeout_ms,
        polling=100,
    )


def _wait_for(predicate, timeout_s: float) -> None:
    """Poll ``predicate`` (server-side state) every 50 ms until it holds."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.05)


def _wait_result(page, action: str, ok: str, timeout_ms: int = 60_000) -> None:
    page.locator(f'.op-result[data-action="{action}"][data-ok="{ok}"]').wait_for(timeout=timeout_ms)


def test_page_loads_without_console_errors_and_lists_five_vehicles(live) -> None:
    page = live.page
    page.locator(ROWS).nth(4).wait_for(timeout=LOAD_TIMEOUT_MS)
    page.locator('.view-role[data-role="operator"]').wait_for(timeout=LOAD_TIMEOUT_MS)
    sysids = page.eval_on_selector_all(ROWS, "rows => rows.map(r => Number(r.dataset.sysid))")
    assert sysids == [1, 2, 3, 4, 5]
    assert page.locator(".fleet-status").get_attribute("data-vehicles") == "5"
    assert live.console.errors == [], live.console.errors


def test_five_vehicles_are_shown_in_the_scene(live) -> None:
    page = live.page
    # every vehicle has a Vicon track: five instances drawn at full scale inside the hall
    page.wait_for_function(
        f"() => {{ const v = ({SCENE_VEHICLES_JS})(); return v && v.length === 1 && "
        "v[0].count === 5 && v[0].positions.every(p => p[3] > 0.5); }",
        timeout=LOAD_TIMEOUT_MS,
        polling=200,
    )
    (batch,) = page.evaluate(SCENE_VEHICLES_JS)
    assert batch["visible"]
    for x, y, z, _ in batch["positions"]:
        assert abs(x) < 5.0 and abs(y) < 4.0 and -0.1 < z < 3.0
    truth = {v.sysid: v for v in live.gcs.registry.vehicles.values()}
    assert set(truth) == {1, 2, 3, 4, 5}
    assert sorted(scene_labels(page)) == [f"/labels/v{s}" for s in range(1, 6)]


def test_mission_from_the_form_is_on_every_vehicle(live) -> None:
    page = live.page
    page.get_by_text("Mission", exact=True).click()
    values = {"center_x_m": "0.25", "altitude_m": "1.6", "speed_mps": "0.45"}
    for name, text in values.items():
        field = page.get_by_label(name, exact=True)
        field.fill(text)
        field.press("Enter")
    (panel,) = live.session.controls.panels.values()  # this page's own controls
    fields = panel.mission_fields
    _wait_for(lambda: all(fields[k].value == float(v) for k, v in values.items()), 10.0)
    page.get_by_role("button", name="Upload mission", exact=True).click()
    _wait_result(page, "Upload mission", "5/5")
    expected = FormationMission(Ellipse(0.25, 0.0, 3.0, 2.0, 0.0), 1.6, 0.45)
    ot = OperatorThread.start(api_base=live.sitl.api_base, count=5)
    try:
        for sysid in range(1, 6):
            got = ot.call(lambda op, s=sysid: op.download_mission(s), 30.0)
            want = expected.to_items(sysid)
            assert [(i.seq, i.command, i.frame, i.x, i.y) for i in got] == [
                (i.seq, i.command, i.frame, i.x, i.y) for i in want
            ]
            for a, b in zip(got, want, strict=True):
                for name in ("param1", "param2", "param3", "param4", "z"):
                    va, vb = getattr(a, name), getattr(b, name)
                    assert (math.isnan(va) and math.isnan(vb)) or va == pytest.approx(vb, abs=1e-5)
    finally:
        ot.close()


def test_arm_all_then_start_puts_the_fleet_in_formation(live) -> None:
    page = live.page
    # what an operator waits for: every vehicle on the ground, its estimator healthy
    _rows_where(
        page, "r.dataset.mode === 'HOLD' && r.dataset.armed === '0' && r.dataset.ready === '1'"
    )
    page.get_by_role("button", name="Arm all", exact=True).click()
    _wait_result(page, "Arm all", "5/5")
    page.get_by_role("button", name="Start", exact=True).click()
    _wait_result(page, "Start", "5/5")
    _rows_where(page, "r.dataset.armed === '1' && r.dataset.mode === 'MISSION'", timeout_ms=60_000)
    # independently of the GCS and the page: each vehicle's own heartbeat on its API port
    for sysid in range(1, 6):
        client = MavClient(live.sitl.api_port(sysid))
        try:
            client.heartbeat()
            hb = client.wait(
                "HEARTBEAT",
                10.0,
                lambda m, s=sysid: m.get_srcSystem() == s and m.get_srcComponent() == 1,
                on_idle=client.heartbeat,
            )
        finally:
            client.close()
        assert hb.custom_mode == FORMATION and hb.base_mode & ARMED, (sysid, hb)


def test_screenshot_is_saved(live) -> None:
    page = live.page
    path = live.tmp / "web_view.png"
    page.screenshot(path=str(path))
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 50_000
    assert live.console.errors == [], live.console.errors


def test_the_page_without_the_token_is_read_only(live) -> None:
    page = live.page.context.browser.new_page()  # a new context: no cookie
    try:
        page.goto(live.session.view.viewer_url)
        page.locator(ROWS).nth(4).wait_for(timeout=LOAD_TIMEOUT_MS)
        page.locator('.view-role[data-role="viewer"]').wait_for(timeout=LOAD_TIMEOUT_MS)
        for name in ("Arm all", "Start", "Upload mission", "Set parameter", "Set wind"):
            assert page.get_by_role("button", name=name, exact=True).count() == 0, name
        assert len(live.session.controls.panels) == 1  # the operator's page only
        assert live.session.view.access.stats.refused_controls == 0
    finally:
        page.close()


@contextmanager
def foreign_site() -> Iterator[int]:
    """Another web site on this machine (a plain page on 127.0.0.1:PORT): what a page the
    operator opens looks like to the view once its name resolves to loopback (DNS
    rebinding) or it is another local app. Chromium's Local Network Access checks block a
    public site's websocket to 127.0.0.1 before it is sent; a loopback site passes them."""

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = b"<html><body>not the view</body></html>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server.server_port
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5.0)


def test_a_foreign_page_cannot_open_the_views_websocket(live) -> None:
    """Issue 12, row 9: a page from another origin opens a websocket to the view (with the
    token, even): the view refuses it at the handshake (HTTP 403)."""
    view = live.session.view
    refused = view.access.stats.refused_origin
    operators = view.access.stats.operator_connections
    with foreign_site() as port:
        for origin in (f"http://{EVIL_HOST}:{port}/", f"http://127.0.0.1:{port}/"):
            page = live.page.context.browser.new_page()
            try:
                page.goto(origin)
                outcome = page.evaluate(
                    """([url, protocol]) => new Promise(done => {
                         const ws = new WebSocket(url, [protocol]);
                         ws.onopen = () => done("open");
                         ws.onclose = () => done("closed");
                       })""",
                    [f"ws://127.0.0.1:{view.port}/?token={view.access.token}", SUBPROTOCOL],
                )
            finally:
                page.close()
            assert outcome == "closed", origin
    assert view.access.stats.refused_origin == refused + 2  # the view saw both and refused
    assert view.access.stats.operator_connections == operators
