"""Who may use the web view (issue 12, row 9: a websocket from ``Origin:
http://evil.example.com`` armed all five vehicles).

Real websockets clients (the ``websockets`` package viser uses) against a real web view with
its operator controls, an ``OperatorThread`` and five fake vehicles on loopback that record
every COMMAND_LONG and acknowledge it: a foreign Origin is refused at the handshake (HTTP
403, even with the right token), a right-Origin client without the token is read-only (its
click on "Arm all" is dropped and counted, nothing reaches a vehicle) while the same click
from the operator's client arms all five; the page never carries the token; the bind rule;
the viser internals that :mod:`gcs.web.viser_hooks` relies on.
"""

from __future__ import annotations

import hmac
import http.client
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import msgspec
import pytest
import viser
import viser._messages as vm
import websockets.sync.client as ws_client
from sitl_harness import free_port_block
from websockets.exceptions import InvalidStatus

from firmware_model.mavlink import dialect
from formation_sitl.testing.fake_fleet import FakeFleet
from formation_sitl.testing.gcs_process import gcs_ports, running_gcs
from gcs.app import GcsConfig
from gcs.operator import OperatorThread
from gcs.operator.command_client import CommandTiming
from gcs.web import access, viser_hooks
from gcs.web.access import Role, ViewGate, check_view_host
from gcs.web.session import GcsViewSession
from gcs.web.state import SnapshotSlot
from gcs.web.view import ViewConfig, WebView

SUBPROTOCOL = f"viser-v{viser.__version__}"
CAMERA = vm.ViewerCameraMessage(
    (1.0, 0.0, 0.0, 0.0), (0.0, -7.0, 5.0), 1.0, 0.01, 100.0, 480, 640, (0.0, 0.0, 0.0),
    (0.0, 0.0, 1.0),
)  # fmt: skip
ARM = dialect.MAV_CMD_COMPONENT_ARM_DISARM
SYSIDS = (1, 2, 3, 4, 5)


def _wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0) -> None:
    """Poll server-side state every 20 ms until ``predicate()`` holds."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


@dataclass
class Live:
    session: GcsViewSession
    fleet: FakeFleet

    @property
    def view(self) -> WebView:
        return self.session.view

    @property
    def port(self) -> int:
        return self.session.view.port

    @property
    def gate(self) -> ViewGate:
        return self.session.view.access


@pytest.fixture(scope="module")
def live() -> Iterator[Live]:
    fleet = FakeFleet(None, SYSIDS, ack_commands=True)
    timing = CommandTiming(ack_timeout_s=0.5, retries=2)
    operator = OperatorThread.start(vehicles=fleet.addresses, command_timing=timing)
    mav_port, vicon_port = gcs_ports()
    try:
        with running_gcs(GcsConfig(port=mav_port, vicon_port=vicon_port)) as gcs:
            session = GcsViewSession.start(gcs, port=0, operator=operator, vehicles=SYSIDS)
            try:
                yield Live(session, fleet)
            finally:
                session.close()
    finally:
        operator.close()
        fleet.close()


def _connect(port: int, origin: str | None, query: str = "", cookie: str | None = None):
    headers = {"Cookie": cookie} if cookie is not None else None
    return ws_client.connect(
        f"ws://127.0.0.1:{port}/{query}",
        origin=origin,
        subprotocols=[SUBPROTOCOL],
        additional_headers=headers,
        max_queue=None,
        open_timeout=10,
    )


def _send(ws, message) -> None:
    ws.send(msgspec.msgpack.encode(message.as_serializable_dict()))


def _click(uuid: str) -> vm.GuiUpdateMessage:
    """What the browser sends for a button click."""
    return vm.GuiUpdateMessage(uuid, {"value": True})


def _get(port: int, path: str) -> tuple[int, dict[str, str], bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.request("GET", path)
        r = conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        conn.close()


# --------------------------------------------------------------------------- row 9


def test_a_foreign_origin_is_refused_at_the_handshake_even_with_the_token(live) -> None:
    port, gate = live.port, live.gate
    before = gate.stats.refused_origin
    opened = gate.stats.operator_connections + gate.stats.viewer_connections
    foreign = [
        "http://evil.example.com",
        f"http://evil.example.com:{port}",
        f"http://127.0.0.1.evil.example.com:{port}",
        f"http://127.0.0.1:{port + 1}",
        f"https://127.0.0.1:{port}",
        "null",
        f"http://user@127.0.0.1:{port}",
    ]
    for origin in foreign:
        with pytest.raises(InvalidStatus) as refused:
            _connect(port, origin, f"?token={live.gate.token}")
        assert refused.value.response.status_code == 403, origin
        assert live.gate.token.encode() not in bytes(refused.value.response.body)
    assert gate.stats.refused_origin == before + len(foreign)
    assert gate.stats.operator_connections + gate.stats.viewer_connections == opened
    assert live.fleet.commands() == {s: [] for s in SYSIDS}


def test_without_the_token_a_right_origin_client_cannot_arm_and_the_operator_can(live) -> None:
    port, gate, controls = live.port, live.gate, live.session.controls
    # the operator's browser (token, the view's own origin) gets its own controls
    operator = _connect(port, f"http://127.0.0.1:{port}", f"?token={gate.token}")
    _send(operator, CAMERA)
    _wait_for(lambda: len(controls.panels) == 1)
    (panel,) = controls.panels.values()
    arm_uuid = panel.buttons["Arm all"]._impl.uuid
    refused0, share0, wrong0 = (
        gate.stats.refused_controls,
        gate.stats.refused_share,
        gate.stats.wrong_token,
    )
    # a read-only client that even knows the button's id; and one with a wrong token
    viewers = [
        _connect(port, f"http://localhost:{port}"),
        _connect(port, f"http://127.0.0.1:{port}", "?token=not-the-token"),
        _connect(port, None),  # a non-browser client (no Origin): read-only as well
    ]
    for ws in viewers:
        _send(ws, CAMERA)
        _send(ws, _click(arm_uuid))
        _send(ws, vm.ShareUrlRequest())
    _wait_for(lambda: gate.stats.refused_controls == refused0 + 3)
    _wait_for(lambda: gate.stats.refused_share == share0 + 3)
    assert gate.stats.wrong_token == wrong0 + 1
    assert len(controls.panels) == 1, "a viewer got controls"
    assert controls.last == {}, controls.last
    assert live.fleet.commands() == {s: [] for s in SYSIDS}
    # the same click from the operator's client arms all five, once each
    _send(operator, _click(arm_uuid))
    _wait_for(lambda: controls.last.get("ok") == 5)
    assert controls.last["action"] == "Arm all"
    assert live.fleet.commands() == {s: [ARM] for s in SYSIDS}
    for ws in [operator, *viewers]:
        ws.close()
    _wait_for(lambda: not controls.panels)


def test_the_token_page_sets_a_cookie_that_makes_the_websocket_an_operator(live) -> None:
    port, gate, controls = live.port, live.gate, live.session.controls
    status, headers, _ = _get(port, f"/?token={gate.token}")
    assert status == 200
    cookie = headers["set-cookie"]
    name = f"formation_view_{port}"
    assert cookie.startswith(f"{name}={gate.token};")
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    operators = gate.stats.operator_connections
    ws = _connect(port, f"http://127.0.0.1:{port}", cookie=f"other=1; {name}={gate.token}")
    try:
        _send(ws, CAMERA)
        _wait_for(lambda: len(controls.panels) == 1)
        assert gate.stats.operator_connections == operators + 1
    finally:
        ws.close()
    _wait_for(lambda: not controls.panels)
    # a cookie of another view (another port) or a stale token gives nothing
    viewers = gate.stats.viewer_connections
    for jar in (f"formation_view_{port + 1}={gate.token}", f"{name}=stale"):
        ws = _connect(port, f"http://127.0.0.1:{port}", cookie=jar)
        _send(ws, CAMERA)
        ws.close()
    _wait_for(lambda: gate.stats.viewer_connections == viewers + 2)
    assert not controls.panels


def test_the_http_side_never_serves_the_token(live) -> None:
    port, gate = live.port, live.gate
    token = gate.token.encode()
    wrong = gate.stats.wrong_token
    for path in ("/", "/index.html", f"/?token={gate.token}", "/?token=x", "/nothing/here"):
        status, headers, body = _get(port, path)
        assert status in (200, 404), path
        assert token not in body, path
        assert headers.get("referrer-policy") == "no-referrer" or status == 404, path
        assert ("set-cookie" in headers) == (path == f"/?token={gate.token}"), path
        if status == 200:
            assert headers["x-frame-options"] == "DENY"
    assert gate.stats.wrong_token == wrong + 1
    assert live.view.url == f"http://127.0.0.1:{port}/?token={gate.token}"
    assert live.view.viewer_url == f"http://127.0.0.1:{port}/"


# --------------------------------------------------------------------------- the rules


def test_the_view_accepts_only_its_own_origins() -> None:
    gate = ViewGate("127.0.0.1", token="t")
    for origin in ("http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080",
                   "HTTP://LOCALHOST:8080"):  # fmt: skip
        assert gate.origin_allowed(origin, 8080, None), origin
    for origin in ("http://127.0.0.1:8081", "http://127.0.0.1", "https://127.0.0.1:8080",
                   "http://127.0.0.2:8080", "http://localhost.evil.example.com:8080", "null",
                   "", "http://127.0.0.1:8080/x", "http://127.0.0.1:99999", "file://"):  # fmt: skip
        assert not gate.origin_allowed(origin, 8080, "127.0.0.1:8080"), origin
    # bound to a named host: that name too
    named = ViewGate("lab-gcs.local", token="t")
    assert named.origin_allowed("http://lab-gcs.local:8080", 8080, None)
    assert not named.origin_allowed("http://other.local:8080", 8080, "other.local:8080")
    # wildcard: a page loaded from us by IP address, never a DNS name (rebinding)
    wild = ViewGate("0.0.0.0", token="t")
    assert wild.origin_allowed("http://192.168.1.5:8080", 8080, "192.168.1.5:8080")
    assert not wild.origin_allowed("http://192.168.1.9:8080", 8080, "192.168.1.5:8080")
    assert not wild.origin_allowed("http://evil.example.com:8080", 8080, "evil.example.com:8080")
    assert not wild.origin_allowed("http://192.168.1.5:8080", 8080, None)


def test_tokens_are_compared_in_constant_time(monkeypatch) -> None:
    gate = ViewGate("127.0.0.1")
    assert len(gate.token) == 32 and ViewGate("127.0.0.1").token != gate.token
    calls = []
    compare = hmac.compare_digest

    def spy(a, b):
        calls.append((a, b))
        return compare(a, b)

    monkeypatch.setattr(access.hmac, "compare_digest", spy)
    assert gate.token_matches(gate.token)
    assert not gate.token_matches(gate.token[:-1] + "!")
    assert not gate.token_matches("\udcff")  # not even encodable: no exception
    assert not gate.token_matches(None)
    assert len(calls) == 3


def test_binding_beyond_loopback_needs_the_flag() -> None:
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.5"):
        check_view_host(host, allow_remote=False)
    for host in ("0.0.0.0", "", "::", "192.168.1.5", "lab-gcs.local"):
        with pytest.raises(ValueError, match="beyond loopback.*--allow-remote-view"):
            check_view_host(host, allow_remote=False)
        with pytest.raises(ValueError, match="--allow-remote-view"):
            ViewConfig(host=host)
        check_view_host(host, allow_remote=True)
        assert ViewConfig(host=host, allow_remote=True).allow_remote
    assert "beyond loopback" in access.remote_view_warning("0.0.0.0", 8080)


def test_the_cli_refuses_a_remote_view_without_the_flag_before_binding_anything() -> None:
    base = free_port_block(2)
    cli = [sys.executable, "-m", "formation_cli.main"]
    runs = [
        [*cli, "gcs", "--port", str(base), "--vicon-port", str(base + 1), "--view-port", "0",
         "--view-host", "0.0.0.0", "--duration", "30"],
        [*cli, "demo", "--view-host", "0.0.0.0", "--duration", "30"],
    ]  # fmt: skip
    for cmd in runs:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        out = done.stdout + done.stderr
        assert done.returncode == 2, out
        assert "web view host 0.0.0.0 is beyond loopback" in out and "--allow-remote-view" in out
        assert "GCS ready" not in out and "SITL ready" not in out, out


# --------------------------------------------------------------------------- viser internals


def test_viser_hooks_see_the_handshake_the_client_and_its_messages() -> None:
    """Fails when a viser (or websockets) upgrade breaks gcs/web/viser_hooks.py."""

    class RecordingGate:
        def __init__(self) -> None:
            self.pages: list[str] = []
            self.handshakes: list[tuple[object, str, str | None]] = []

        def page(self, connection, request, response):
            self.pages.append(request.path)
            return response

        def websocket(self, connection, request):
            self.handshakes.append((connection, request.path, request.headers.get("Origin")))
            return None if request.path == "/ok" else connection.respond(403, "no\n")

    gate = RecordingGate()
    server = viser_hooks.start_server("127.0.0.1", 0, gate)
    opened: list[tuple[int, object]] = []
    refused: list[tuple[str, str]] = []
    operators: set[int] = set()
    clicks: list[str] = []
    try:
        viser_hooks.track_clients(server, lambda cid, conn: opened.append((cid, conn)), print)
        viser_hooks.guard_messages(server, operators.__contains__, lambda *a: refused.append(a))
        # server-scoped inputs, which viser would act on for anyone
        button, marker = server.gui.add_button("shared"), server.gui.add_button("marker")
        for handle in (button, marker):

            @handle.on_click
            async def _(event) -> None:  # async: runs on viser's loop, in message order
                clicks.append(event.target.label)

        port = server.get_port()
        status, _, body = _get(port, "/?x=1")
        assert status == 200 and b"<html" in body[:200].lower()
        assert gate.pages == ["/?x=1"], "the page request did not pass the gate"
        with pytest.raises(InvalidStatus):
            ws_client.connect(f"ws://127.0.0.1:{port}/no", subprotocols=[SUBPROTOCOL])
        ws = ws_client.connect(
            f"ws://127.0.0.1:{port}/ok", origin=f"http://127.0.0.1:{port}",
            subprotocols=[SUBPROTOCOL], max_queue=None,
        )  # fmt: skip
        try:
            _wait_for(lambda: len(opened) == 1)
            (client_id, connection), (accepted, path, origin) = opened[0], gate.handshakes[1]
            assert connection is accepted, "the client is not linked to its handshake"
            assert (path, origin) == ("/ok", f"http://127.0.0.1:{port}")
            _send(ws, CAMERA)
            _wait_for(lambda: client_id in server.get_clients())  # camera messages pass
            _send(ws, _click(button._impl.uuid))  # not an operator: dropped
            _send(ws, vm.ShareUrlDisconnect())
            _wait_for(lambda: len(refused) == 2)
            assert refused == [("viewer", "GuiUpdateMessage"), ("share", "ShareUrlDisconnect")]
            operators.add(client_id)
            _send(ws, _click(marker._impl.uuid))  # handled after the dropped click would be
            _wait_for(lambda: clicks == ["marker"])
            _send(ws, _click(button._impl.uuid))  # an operator's passes
            _wait_for(lambda: clicks == ["marker", "shared"])
            assert len(refused) == 2
        finally:
            ws.close()
    finally:
        viser_hooks.stop_server(server)


def test_a_viewer_never_receives_the_operator_controls() -> None:
    view = WebView(SnapshotSlot(), ViewConfig(port=0))
    attached: list[int] = []
    view.on_operator_connect(lambda client: attached.append(client.client_id))
    try:
        port = view.port
        viewer = _connect(port, f"http://127.0.0.1:{port}")
        operator = _connect(port, f"http://127.0.0.1:{port}", f"?token={view.access.token}")
        for ws in (viewer, operator):
            _send(ws, CAMERA)
        _wait_for(lambda: len(view.server.get_clients()) == 2 and len(attached) == 1)
        roles = {cid: view.access.role(cid) for cid in view.server.get_clients()}
        assert sorted(roles.values(), key=lambda r: r.value) == [Role.OPERATOR, Role.VIEWER]
        assert roles[attached[0]] is Role.OPERATOR
        for ws in (viewer, operator):
            ws.close()
    finally:
        view.stop()
