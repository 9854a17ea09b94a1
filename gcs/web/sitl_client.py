"""Client of the SITL control channel (JSON over UDP; protocol in docs/web_view.md).

The GCS never imports ``sitl``: this speaks the documented protocol on a socket of its own.
Each request carries a fresh ``id``; replies with another id (late answers to a request
that timed out) are skipped. A request is sent once per attempt, up to ``retries`` times.
"""

from __future__ import annotations

import itertools
import json
import socket
import time
from typing import Any


class SitlControlError(RuntimeError):
    """The SITL refused a request (``ok: false``) or did not answer."""


class SitlControlClient:
    """Requests to one SITL's control port, from a socket of its own (``bind_port``; 0: any
    free one)."""

    def __init__(
        self,
        port: int,
        host: str = "127.0.0.1",
        timeout_s: float = 1.0,
        retries: int = 3,
        bind_port: int = 0,
    ) -> None:
        self.address = (host, port)
        self.timeout_s = timeout_s
        self.retries = retries
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", bind_port))
        except OSError:
            self.sock.close()
            raise
        self._ids = itertools.count(1)

    def request(self, cmd: str, **args: Any) -> dict:
        """Send ``{"cmd": cmd, **args}``; the reply's ``result`` (SitlControlError otherwise)."""
        req_id = next(self._ids)
        payload = json.dumps({"id": req_id, "cmd": cmd, **args}).encode()
        for _ in range(self.retries):
            self.sock.sendto(payload, self.address)
            deadline = time.monotonic() + self.timeout_s
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.sock.settimeout(left)
                try:
                    data, _ = self.sock.recvfrom(65535)
                except TimeoutError:
                    break
                try:
                    reply = json.loads(data)
                except json.JSONDecodeError:
                    continue
                if not isinstance(reply, dict) or reply.get("id") != req_id:
                    continue
                if not reply.get("ok"):
                    raise SitlControlError(f"SITL refused {cmd}: {reply.get('error')}")
                return reply.get("result") or {}
        raise SitlControlError(
            f"SITL control {self.address[0]}:{self.address[1]}: no reply to {cmd} "
            f"after {self.retries} tries"
        )

    def status(self) -> dict:
        return self.request("status")

    def set_wind(self, scale: float) -> dict:
        return self.request("wind", scale=float(scale))

    def set_link_profile(self, vehicle: int, profile: str) -> dict:
        return self.request("link_profile", vehicle=int(vehicle), profile=profile)

    def set_link_down(self, vehicle: int, down: bool = True) -> dict:
        return self.request("link_down" if down else "link_up", vehicle=int(vehicle))

    def set_camera_blocked(self, name: str, blocked: bool = True) -> dict:
        return self.request("camera", name=name, blocked=bool(blocked))

    def close(self) -> None:
        self.sock.close()
