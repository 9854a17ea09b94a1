"""Who may use the web view: the bind rule, the Origin check and the operator token.

Anyone who can reach the view's port gets the page, the 3D scene and the fleet table (read
only). The operator controls need the view's token, random per view (``secrets``), printed
as the URL to open (``http://127.0.0.1:PORT/?token=T``):

* **Page request** (plain HTTP): a ``?token=`` that matches sets the cookie
  ``formation_view_PORT=T`` (HttpOnly, SameSite=Strict, Path=/). viser's page opens its
  websocket to the bare ``ws://host:port`` (it drops the query), so the cookie is how the
  browser presents the token at the handshake. No response body ever contains the token.
* **Websocket handshake**: the ``Origin`` must be the view's own (below), else HTTP 403
  before the upgrade; no ``Origin`` at all (a non-browser client: a web page cannot omit it)
  passes. The role is then OPERATOR if the token (query ``?token=`` or the cookie) matches,
  else VIEWER. Tokens are compared with :func:`hmac.compare_digest`.

The view's own origins are ``http://H:PORT`` for H in 127.0.0.1, localhost, [::1] and the
bound host; bound to a wildcard (0.0.0.0, ::, ""), also the origin whose host is an IP
literal equal to the request's ``Host``: a page loaded from this server by address (a DNS
name resolving to us - DNS rebinding - never passes, it is not an IP literal).

Binding beyond loopback needs ``allow_remote`` (``--allow-remote-view``): the token then
crosses the network in clear (plain HTTP).
"""

from __future__ import annotations

import enum
import hmac
import http
import ipaddress
import logging
import secrets
import weakref
from dataclasses import dataclass
from http.cookies import CookieError, SimpleCookie
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

from firmware_model.warn_once import WarnOnce

log = logging.getLogger(__name__)

TOKEN_BYTES = 24
"""Random bytes of a token (32 URL-safe characters)."""
LOOPBACK_ORIGIN_HOSTS = ("127.0.0.1", "localhost", "::1")
WILDCARD_HOSTS = frozenset({"", "0.0.0.0", "::"})
PAGE_HEADERS = {
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
}
"""Added to every page response: the token URL is never sent as a Referer, and no other
site can frame the view."""


class Role(enum.Enum):
    """What a websocket client may do."""

    OPERATOR = "operator"
    """Sees and uses the controls."""
    VIEWER = "viewer"
    """Sees the scene and the table; its control messages are refused."""


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback IP literal."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_view_host(host: str, allow_remote: bool) -> None:
    """The bind rule: a host beyond loopback only with ``allow_remote`` (ValueError)."""
    if not is_loopback(host) and not allow_remote:
        shown = host or '""'
        raise ValueError(
            f"web view host {shown} is beyond loopback: the view would be reachable from "
            "other machines (its operator token in clear over HTTP); pass "
            "--allow-remote-view to do it anyway, or use an SSH tunnel "
            "(ssh -L 8080:127.0.0.1:8080 host)"
        )


def remote_view_warning(host: str, port: int) -> str:
    """What the view logs when it is bound beyond loopback."""
    return (
        f"the web view listens on {host or '*'}:{port}, beyond loopback: anyone on the network "
        "can watch, and the operator token travels in clear (plain HTTP); use it on a "
        "trusted network only"
    )


def _ip_literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def _host_port(text: str, default_port: int) -> tuple[str, int] | None:
    """(lowercase host, port) of ``http://`` + ``text`` (a Host header), None if malformed."""
    try:
        parts = urlsplit(f"http://{text}")
        port = parts.port
    except ValueError:
        return None
    if not parts.hostname or parts.path or parts.query or parts.username is not None:
        return None
    return parts.hostname.lower(), default_port if port is None else port


def parse_origin(origin: str) -> tuple[str, int] | None:
    """(lowercase host, port) of an ``http://host[:port]`` origin; None for anything else
    (https, "null", a path, credentials, a bad port)."""
    try:
        parts = urlsplit(origin)
        port = parts.port
    except ValueError:
        return None
    if parts.scheme != "http" or not parts.hostname:
        return None
    if parts.path or parts.query or parts.fragment or parts.username is not None:
        return None
    return parts.hostname.lower(), 80 if port is None else port


@dataclass
class AccessStats:
    """What the gate refused or let in (since the view started)."""

    refused_origin: int = 0
    """Websocket handshakes refused (HTTP 403) for a foreign or malformed Origin."""
    wrong_token: int = 0
    """Requests (page or websocket) that carried a token that does not match."""
    operator_connections: int = 0
    viewer_connections: int = 0
    refused_controls: int = 0
    """Messages from viewers other than camera updates (button clicks, field edits,
    uploads, ...): dropped before viser handles them."""
    refused_share: int = 0
    """Share-tunnel requests (viser's public share URL), refused from everyone."""


class ViewGate:
    """The access rules of one view (module docstring): the handshake and page checks that
    :mod:`gcs.web.viser_hooks` calls, the role of each websocket client, the counters."""

    def __init__(self, host: str, token: str | None = None) -> None:
        self.host = host
        self.token = token if token is not None else secrets.token_urlsafe(TOKEN_BYTES)
        self._token_bytes = self.token.encode()
        self.stats = AccessStats()
        self.warnings = WarnOnce(log)
        self._connection_roles: weakref.WeakKeyDictionary[ServerConnection, Role] = (
            weakref.WeakKeyDictionary()
        )
        self._client_roles: dict[int, Role] = {}

    # ------------------------------------------------------------------ rules

    def token_matches(self, candidate: str | None) -> bool:
        """Constant-time comparison with the view's token."""
        if candidate is None:
            return False
        return hmac.compare_digest(candidate.encode("utf-8", "replace"), self._token_bytes)

    @staticmethod
    def cookie_name(port: int) -> str:
        """Per port: cookies are per host, and two views may share 127.0.0.1."""
        return f"formation_view_{port}"

    def origin_allowed(self, origin: str, port: int, host_header: str | None) -> bool:
        """``origin`` is one of this view's own (module docstring)."""
        parsed = parse_origin(origin)
        if parsed is None:
            return False
        host, origin_port = parsed
        if origin_port != port:
            return False
        own = {h.lower() for h in LOOPBACK_ORIGIN_HOSTS}
        if self.host not in WILDCARD_HOSTS:
            own.add(self.host.lower())
        if host in own:
            return True
        if self.host in WILDCARD_HOSTS and host_header is not None and _ip_literal(host):
            return _host_port(host_header, 80) == (host, port)
        return False

    @staticmethod
    def _query_token(path: str) -> str | None:
        values = parse_qs(urlsplit(path).query).get("token")
        return values[0] if values else None

    def _cookie_token(self, request: Request, port: int) -> str | None:
        jar = SimpleCookie()
        try:
            jar.load("; ".join(request.headers.get_all("Cookie")))
        except CookieError:
            return None
        morsel = jar.get(self.cookie_name(port))
        return morsel.value if morsel is not None else None

    def _presented(self, token: str | None) -> bool:
        """Whether ``token`` matches; a wrong one is counted (and logged once)."""
        if token is None:
            return False
        if self.token_matches(token):
            return True
        self.stats.wrong_token += 1
        self.warnings.warn("token", "web view: a request with a wrong token (served read-only)")
        return False

    # ------------------------------------------------------------------ viser_hooks calls

    def page(self, connection: ServerConnection, request: Request, response: Response) -> Response:
        """A static file response on its way out: the token's cookie if the request had it."""
        port = connection.local_address[1]
        for name, value in PAGE_HEADERS.items():
            response.headers[name] = value
        if self._presented(self._query_token(request.path)):
            response.headers["Set-Cookie"] = (
                f"{self.cookie_name(port)}={self.token}; Path=/; HttpOnly; SameSite=Strict"
            )
            response.headers["Cache-Control"] = "no-store"
        return response

    def websocket(self, connection: ServerConnection, request: Request) -> Response | None:
        """An opening handshake: HTTP 403 for a foreign Origin, else None (go on) with the
        connection's role recorded."""
        port = connection.local_address[1]
        origins = request.headers.get_all("Origin")
        hosts = request.headers.get_all("Host")
        host_header = hosts[0] if len(hosts) == 1 else None
        if len(origins) > 1 or (origins and not self.origin_allowed(origins[0], port, host_header)):
            self.stats.refused_origin += 1
            self.warnings.warn(
                "origin",
                "web view: refused a websocket from Origin %r (only this view's own origins)",
                ", ".join(origins)[:200],
            )
            return connection.respond(
                http.HTTPStatus.FORBIDDEN, "Forbidden: not this view's origin.\n"
            )
        token = self._query_token(request.path)
        if token is None:
            token = self._cookie_token(request, port)
        role = Role.OPERATOR if self._presented(token) else Role.VIEWER
        self._connection_roles[connection] = role
        return None

    def client_opened(self, client_id: int, connection: ServerConnection | None) -> None:
        """viser made client ``client_id`` of ``connection`` (before any of its messages)."""
        role = self._connection_roles.get(connection, Role.VIEWER) if connection else Role.VIEWER
        self._client_roles[client_id] = role
        if role is Role.OPERATOR:
            self.stats.operator_connections += 1
        else:
            self.stats.viewer_connections += 1

    def client_closed(self, client_id: int) -> None:
        self._client_roles.pop(client_id, None)

    def role(self, client_id: int) -> Role:
        """The client's role (VIEWER for one the gate does not know: fail closed)."""
        return self._client_roles.get(client_id, Role.VIEWER)

    def refused(self, kind: str, message_type: str) -> None:
        """A message dropped by :func:`gcs.web.viser_hooks.guard_messages`: ``kind`` is
        "viewer" (a viewer's control message) or "share" (a share-tunnel request)."""
        if kind == "share":
            self.stats.refused_share += 1
            self.warnings.warn(
                "share", "web view: refused a %s (the view is never shared)", message_type
            )
        else:
            self.stats.refused_controls += 1
            self.warnings.warn(
                "viewer",
                "web view: refused a %s from a read-only client (no operator token)",
                message_type,
            )
