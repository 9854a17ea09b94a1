"""The SITL-only control channel: JSON over UDP, for what only a simulator can change.

``formation sitl --control-port P`` binds UDP ``host:P``. Each datagram is one UTF-8 JSON
object, a request; the reply (one JSON object) goes back to the sender. The protocol is in
docs/web_view.md ("SITL control channel"); the GCS's client (``gcs/web/sitl_client.py``)
speaks it without importing ``sitl``.

Request: ``{"id": <any>, "cmd": NAME, ...arguments}``; reply: ``{"id": <same>, "ok": true,
"result": {...}}`` or ``{"id": <same>, "ok": false, "error": "<what was wrong>"}``.

=================  =========================================  ===============================
cmd                arguments                                  effect
=================  =========================================  ===============================
``status``                                                    wind, links, cameras, time
``wind``           ``scale`` (>= 0)                           the paper wind x scale (gusts
                                                              unchanged)
``link_profile``   ``vehicle`` (sysid), ``profile`` (name or  the vehicle's three bridge links
                   .toml path)                                restart on that profile
``link_down``      ``vehicle``                                the vehicle's links drop
                                                              everything (off the air)
``link_up``        ``vehicle``                                back on the air
``camera``         ``name``, ``blocked`` (bool)               occlude / restore a Vicon camera
=================  =========================================  ===============================

A command applies at the simulated time at which the SITL loop reads it (between ticks), so
runs with control commands are not reproducible tick for tick. Bad requests (not JSON, not
an object, unknown command, missing or bad argument) get ``ok: false`` with the reason and
change nothing; nothing here raises into the SITL loop.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import socket
from collections.abc import Callable
from typing import Any

import numpy as np

from sitl.link_model import Direction, Link, duplex_links, load_profile
from sitl.world import W_SCALE

log = logging.getLogger(__name__)

MAX_REQUEST_BYTES = 4096
SWITCH_SEED_TAG = 0x53574348  # "SWCH": the random streams of links restarted on a profile


class ControlError(ValueError):
    """A request the SITL refuses (the message goes into the reply)."""


class SitlControl:
    """The control socket of one SITL; :meth:`handle` serves what has arrived."""

    def __init__(self, sitl, host: str = "127.0.0.1", port: int = 0) -> None:
        self.sitl = sitl
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"SITL control channel: cannot bind {host}:{port}: {exc}") from None
        self.sock.setblocking(False)
        self.requests = 0
        self.errors = 0
        self._switches = 0
        self._down: set[int] = set()
        self.handlers: dict[str, Callable[[dict], dict]] = {
            "status": self._status,
            "wind": self._wind,
            "link_profile": self._link_profile,
            "link_down": lambda req: self._link_down(req, True),
            "link_up": lambda req: self._link_down(req, False),
            "camera": self._camera,
        }

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def handle(self) -> int:
        """Answer every request waiting on the socket; returns how many."""
        served = 0
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_REQUEST_BYTES)
            except (BlockingIOError, InterruptedError):
                return served
            except OSError:
                return served
            served += 1
            reply = self.reply_to(data)
            with contextlib.suppress(OSError):
                self.sock.sendto(json.dumps(reply, allow_nan=False).encode(), addr)

    def reply_to(self, data: bytes) -> dict:
        """The reply to one request datagram."""
        self.requests += 1
        req_id: Any = None
        try:
            try:
                req = json.loads(data.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise ControlError(f"not a JSON request: {exc}") from None
            if not isinstance(req, dict):
                raise ControlError("a request must be a JSON object")
            req_id = req.get("id")
            cmd = req.get("cmd")
            handler = self.handlers.get(cmd) if isinstance(cmd, str) else None
            if handler is None:
                raise ControlError(f"unknown cmd {cmd!r} (known: {', '.join(self.handlers)})")
            result = handler(req)
        except ControlError as exc:
            self.errors += 1
            return {"id": req_id, "ok": False, "error": str(exc)}
        except Exception as exc:  # never into the SITL loop
            self.errors += 1
            log.exception("control request failed")
            return {"id": req_id, "ok": False, "error": f"internal error: {exc}"}
        log.info("control: %s -> %s", req.get("cmd"), result)
        return {"id": req_id, "ok": True, "result": result}

    # ------------------------------------------------------------------ arguments

    def _vehicle_index(self, req: dict) -> int:
        sysid = req.get("vehicle")
        n = len(self.sitl.fleet.units)
        if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= n:
            raise ControlError(f"vehicle must be a system id 1-{n}, got {sysid!r}")
        return sysid - 1

    # ------------------------------------------------------------------ commands

    def _status(self, req: dict) -> dict:
        medium = self.sitl.medium
        vicon = self.sitl.vicon
        return {
            "t_s": self.sitl.clock.now_s,
            "wind_scale": float(self.sitl.fleet.physics.wind[W_SCALE]),
            "vehicles": {
                str(i + 1): {
                    "profile": "bypass" if p is None else p.name,
                    "down": i in self._down,
                }
                for i, p in enumerate(medium.profiles)
            },
            "cameras": {} if vicon is None else vicon.emulator.camera_blocked(),
        }

    def _wind(self, req: dict) -> dict:
        scale = req.get("scale")
        ok = isinstance(scale, (int, float)) and not isinstance(scale, bool)
        if not ok or not math.isfinite(scale) or scale < 0:
            raise ControlError(f"scale must be a number >= 0, got {scale!r}")
        wind = self.sitl.fleet.physics.wind
        old = float(wind[W_SCALE])
        wind[W_SCALE] = float(scale)
        return {"old_scale": old, "scale": float(scale)}

    def _link_profile(self, req: dict) -> dict:
        index = self._vehicle_index(req)
        name = req.get("profile")
        if not isinstance(name, str) or not name:
            raise ControlError(f"profile must be a profile name or .toml path, got {name!r}")
        medium = self.sitl.medium
        if medium.bypass:
            raise ControlError("the links are bypassed (--links none): no profile to change")
        try:
            profile = load_profile(name)
        except (ValueError, OSError) as exc:
            raise ControlError(str(exc)) from None
        self._switches += 1
        rng = np.random.default_rng([SWITCH_SEED_TAG, self.sitl.config.seed, index, self._switches])
        up, down = duplex_links(profile, rng, medium.channel)
        group = Link(profile, Direction.NET_TO_FC, rng.spawn(1)[0], channel=medium.channel)
        old = medium.profiles[index]
        # Datagrams still in the old links are dropped: the bridge restarts on the new profile.
        medium.uplinks[index], medium.downlinks[index], medium.grouplinks[index] = up, down, group
        medium.profiles[index] = profile
        now = self.sitl.clock.now_s
        for _, start, end in [p for p in medium.partitions if p[0] == index]:
            if end > now:
                for link in (up, down, group):
                    link.partition(start, end)
        if index in self._down:
            for link in (up, down, group):
                link.set_down(True)
        return {"vehicle": index + 1, "old_profile": old.name, "profile": profile.name}

    def _link_down(self, req: dict, down: bool) -> dict:
        index = self._vehicle_index(req)
        medium = self.sitl.medium
        for links in (medium.uplinks, medium.downlinks, medium.grouplinks):
            links[index].set_down(down)
        (self._down.add if down else self._down.discard)(index)
        return {"vehicle": index + 1, "down": down}

    def _camera(self, req: dict) -> dict:
        name = req.get("name")
        blocked = req.get("blocked", True)
        if not isinstance(name, str):
            raise ControlError(f"name must be a camera name, got {name!r}")
        if not isinstance(blocked, bool):
            raise ControlError(f"blocked must be true or false, got {blocked!r}")
        vicon = self.sitl.vicon
        if vicon is None:
            raise ControlError("the Vicon stream is off (--vicon-port 0)")
        try:
            vicon.emulator.set_camera_blocked(name, blocked)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        return {"name": name, "blocked": blocked}

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.sock.close()
