"""The only module that relies on viser's internals (viser 1.1, websockets 16).

viser has no API for the websocket handshake (Origin, path, cookies) or for which connection
a client came on, so the web view's access checks (:mod:`gcs.web.access`) hook in here:

1. :func:`start_server`: ``viser.ViserServer(...)`` starts its server inside the
   constructor with ``websockets.asyncio.server.serve(handler, host, port, ...,
   process_request=<viser's static file server>)``. For the duration of that call (under a
   lock) ``serve`` is replaced by a subclass that wraps ``process_request``: every page
   request and every opening handshake goes through the :class:`Gate` first (fail closed:
   anything the static server does not answer is checked as a websocket handshake).
2. :func:`track_clients`: ``ViserServer._websock_server`` (``viser.infra.WebsockServer``)
   keeps each live websocket in ``_live_connections[client_id]`` before it runs its
   connect callbacks, which run before the client's first message is handled.
3. :func:`guard_messages`: every incoming message goes through
   ``WebsockServer._handle_incoming_message(client_id, message)`` and the client
   connection's own (``WebsockClientConnection``, handed to the connect callbacks), both
   looked up on the instance, so instance attributes filter them before viser's handlers.

``tests/test_web_access.py::test_viser_hooks_*`` fail when a viser upgrade breaks one of
these, and :func:`start_server` / :func:`track_clients` raise at run time if the attribute
they need is gone.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import threading
from collections.abc import Callable
from typing import Any, Protocol

import viser
import viser._messages as vm
import websockets.asyncio.server as ws_server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

VIEWER_MESSAGES: tuple[type, ...] = (
    vm.ViewerCameraMessage,
    vm.GetRenderResponseMessage,
    vm.LocalStorageGetItemResponseMessage,
)
"""What a read-only client may send: its camera, and answers to the server's requests."""
NEVER_MESSAGES: tuple[type, ...] = (vm.ShareUrlRequest, vm.ShareUrlDisconnect)
"""Refused from everyone: a share request would open a public tunnel to the view."""

_SERVE_LOCK = threading.Lock()


class Gate(Protocol):
    """What :func:`start_server` calls (implemented by :class:`gcs.web.access.ViewGate`)."""

    def page(
        self, connection: ServerConnection, request: Request, response: Response
    ) -> Response: ...

    def websocket(self, connection: ServerConnection, request: Request) -> Response | None: ...


def is_websocket_upgrade(request: Request) -> bool:
    return any("websocket" in v.lower() for v in request.headers.get_all("Upgrade"))


def _guarded(static: Callable[..., Any] | None, gate: Gate) -> Callable[..., Any]:
    async def process_request(connection: ServerConnection, request: Request) -> Response | None:
        if static is not None and not is_websocket_upgrade(request):
            response = static(connection, request)
            if inspect.isawaitable(response):
                response = await response
            if response is not None:
                return gate.page(connection, request, response)
        return gate.websocket(connection, request)

    return process_request


def start_server(host: str, port: int, gate: Gate) -> viser.ViserServer:
    """A ``ViserServer`` whose HTTP requests and websocket handshakes pass ``gate`` first
    (module docstring, 1). viser's banner is swallowed (the caller prints the URL)."""
    original = ws_server.serve
    wrapped: list[object] = []

    class GuardedServe(original):  # type: ignore[misc, valid-type]
        def __init__(self, handler, *args, process_request=None, **kwargs) -> None:
            wrapped.append(process_request)
            super().__init__(
                handler, *args, process_request=_guarded(process_request, gate), **kwargs
            )

    with _SERVE_LOCK:
        ws_server.serve = GuardedServe
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            ws_server.serve = original
    if not wrapped or wrapped[-1] is None:
        stop_server(server)
        raise RuntimeError(
            f"viser {viser.__version__} did not start its server through "
            "websockets.asyncio.server.serve(process_request=...): the web view cannot "
            "check handshakes; gcs/web/viser_hooks.py needs updating for this viser"
        )
    return server


def stop_server(server: viser.ViserServer) -> None:
    with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
        server.stop()


def _websock_server(server: viser.ViserServer):
    infra = getattr(server, "_websock_server", None)
    if infra is None or not isinstance(getattr(infra, "_live_connections", None), dict):
        raise RuntimeError(
            f"viser {viser.__version__}: no _websock_server._live_connections; "
            "gcs/web/viser_hooks.py needs updating for this viser"
        )
    return infra


def track_clients(
    server: viser.ViserServer,
    opened: Callable[[int, ServerConnection | None], None],
    closed: Callable[[int], None],
) -> None:
    """``opened(client_id, websocket)`` for each new websocket client, before any of its
    messages is handled; ``closed(client_id)`` when it is gone (module docstring, 2)."""
    infra = _websock_server(server)

    def on_open(conn) -> None:  # a viser.infra.WebsockClientConnection
        opened(conn.client_id, infra._live_connections.get(conn.client_id))

    def on_close(conn) -> None:
        closed(conn.client_id)

    infra.on_client_connect(on_open)
    infra.on_client_disconnect(on_close)


def guard_messages(
    server: viser.ViserServer,
    is_operator: Callable[[int], bool],
    refused: Callable[[str, str], None],
) -> None:
    """Drop, before viser handles them, share requests from anyone and every message but
    :data:`VIEWER_MESSAGES` from a client that is not an operator; ``refused(kind,
    type name)`` is told of each once, kind "share" or "viewer" (module docstring, 3).
    Both dispatchers are filtered: the server's (shared GUI and scene) and each client
    connection's (its own GUI)."""
    infra = _websock_server(server)

    def allowed(client_id, message) -> str | None:
        if isinstance(message, NEVER_MESSAGES):
            return "share"
        if not isinstance(message, VIEWER_MESSAGES) and not is_operator(client_id):
            return "viewer"
        return None

    def guard(handle, report: bool):
        async def filtered(client_id, message) -> None:
            kind = allowed(client_id, message)
            if kind is None:
                await handle(client_id, message)
            elif report:
                refused(kind, type(message).__name__)

        return filtered

    infra._handle_incoming_message = guard(infra._handle_incoming_message, report=True)

    def on_open(conn) -> None:  # each client's own dispatcher (its client-scoped GUI)
        conn._handle_incoming_message = guard(conn._handle_incoming_message, report=False)

    infra.on_client_connect(on_open)
