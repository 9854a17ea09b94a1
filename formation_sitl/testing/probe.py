"""A small MAVLink peer of the vehicles' API ports, for the fixture's waiting helpers.

One UDP socket per vehicle (an ephemeral port, a peer of that API port from its first
packet on, docs/sitl.md "API-port peers"), speaking as a ground station (system 255,
component 190): it sends a HEARTBEAT and a REQUEST_MESSAGE for the HEARTBEAT every
``RESEND_S`` and collects what comes back, until a condition holds or the timeout passes.
"""

from __future__ import annotations

import contextlib
import selectors
import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

from firmware_model.mavlink import dialect, make_mav

RESEND_S = 0.1
GCS_SYSID, GCS_COMPID = 255, 190
AUTOPILOT_COMPID = 1


class ApiProbe:
    """Peers of the API ports ``ports`` (vehicle ``sysids[k]`` on ``ports[k]``)."""

    def __init__(self, host: str, ports: Sequence[int], sysids: Sequence[int]) -> None:
        self.targets = list(zip(sysids, ports, strict=True))
        self.host = host
        self.selector = selectors.DefaultSelector()
        self.socks: list[socket.socket] = []
        self.mavs = {}
        try:
            for sysid, _ in self.targets:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.socks.append(sock)
                sock.bind((host, 0))
                sock.setblocking(False)
                self.selector.register(sock, selectors.EVENT_READ, sysid)
                self.mavs[sysid] = make_mav(GCS_SYSID, GCS_COMPID)
        except OSError:
            self.close()
            raise

    def _poke(self) -> None:
        for (sysid, port), sock in zip(self.targets, self.socks, strict=True):
            mav = self.mavs[sysid]
            beat = dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
            ask = dialect.MAVLink_command_long_message(
                sysid, AUTOPILOT_COMPID, dialect.MAV_CMD_REQUEST_MESSAGE, 0,
                dialect.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0,
            )  # fmt: skip
            with contextlib.suppress(OSError):  # (not bound yet: the next round sends again)
                sock.sendto(beat.pack(mav) + ask.pack(mav), (self.host, port))

    def until(
        self,
        done: Callable[[int, Any], bool],
        timeout_s: float,
        what: str,
    ) -> None:
        """Poke and read until ``done(sysid, message)`` returns True (for the last message
        received); TimeoutError naming ``what`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        next_poke = 0.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise TimeoutError(f"{what}: not within {timeout_s:g} s")
            if now >= next_poke:
                self._poke()
                next_poke = now + RESEND_S
            for key, _ in self.selector.select(min(next_poke, deadline) - now):
                sysid = key.data
                try:
                    data = key.fileobj.recv(65535)  # type: ignore[union-attr]
                except OSError:
                    continue
                for msg in self.mavs[sysid].parse_buffer(data) or []:
                    if msg.get_srcComponent() == AUTOPILOT_COMPID and done(
                        msg.get_srcSystem(), msg
                    ):
                        return

    def close(self) -> None:
        self.selector.close()
        for sock in self.socks:
            sock.close()
        self.socks = []
