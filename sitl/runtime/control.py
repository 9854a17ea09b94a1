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
``status``                                                    wind, links, power, cameras,
                                                              time, frozen
``wind``           ``scale`` (>= 0)                           the paper wind x scale (gusts
                                                              unchanged)
``link_profile``   ``vehicle`` (sysid), ``profile`` (name or  the vehicle's three bridge links
                   .toml path; optional with ``loss``),       restart on that profile (the
                   ``loss`` (optional, 0-1)                   current one if left out); with
                                                              ``loss``: independent loss of
                                                              that probability per datagram
                                                              instead of its burst model
``link_down``      ``vehicle``                                the vehicle's links drop
                                                              everything (off the air)
``link_up``        ``vehicle``                                back on the air
``partition``      ``vehicle``, ``duration_s`` (> 0)          off the air from now for that
                                                              long (simulated time)
``kill``           ``vehicle``                                its power cut: FC and bridge
                                                              stop, it drops to the floor
``restart``        ``vehicle``                                a killed vehicle boots again
                                                              from its flash
``freeze``         ``frozen`` (bool, default true)            simulated time stops / runs on
``metrics``                                                   the SITL's report so far (what
                                                              ``--metrics-json`` writes; a
                                                              non-finite number as null)
``camera``         ``name``, ``blocked`` (bool)               occlude / restore a Vicon camera
=================  =========================================  ===============================

A command applies at the simulated time at which the SITL loop reads it (between ticks), so
runs with control commands are not reproducible tick for tick. Bad requests (not JSON, not
an object, NaN/Infinity or a number outside the float range anywhere in it, an ``id`` that is
not null, a bool, a finite number or a string of at most ``MAX_ID_CHARS``, unknown command,
missing or bad argument) get ``ok: false`` with the reason (and ``id`` null if the id was the
problem) and change nothing. Every reply is encoded inside the same protection: one that
cannot be encoded as strict JSON becomes an error reply. Each kind of refusal is logged once
(``WarnOnce``); nothing here raises into the SITL loop, and one :meth:`SitlControl.handle`
serves at most ``MAX_REQUESTS_PER_CALL`` requests, so a flood cannot hold the loop.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import socket
from collections.abc import Callable
from typing import Any

import numpy as np

from firmware_model.warn_once import WarnOnce
from sitl.links.profile import LinkProfile, load_profile
from sitl.runtime.report import sitl_report
from sitl.world.dynamics import V_X, V_Y

log = logging.getLogger(__name__)

MAX_REQUEST_BYTES = 4096
MAX_REQUESTS_PER_CALL = 64
"""Requests one :meth:`SitlControl.handle` serves; the rest wait for the next wake-up."""
MAX_ID_CHARS = 128
MAX_PARTITION_S = 86_400.0
"""The longest partition one request makes (a simulated day; ``link_down`` is for ever)."""
MAX_WIND_SCALE = 10.0
"""The paper wind peaks near 3 m/s: x 10 is already beyond any hall's fans."""
SWITCH_SEED_TAG = 0x53574348  # "SWCH": the random streams of links restarted on a profile


def with_loss(profile: LinkProfile, loss: float) -> LinkProfile:
    """``profile`` with its burst-loss model replaced by independent loss ``loss`` per
    datagram (the Gilbert-Elliott chain held in its good state, losing ``loss`` there)."""
    return dataclasses.replace(
        profile,
        name=f"{profile.name}+loss{loss:g}",
        ge_p_good_to_bad=0.0,
        ge_loss_good=loss,
    )


def finite_json(value: Any) -> Any:
    """``value`` with every non-finite float (NaN of an empty window) replaced by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    if isinstance(value, np.generic):
        return finite_json(value.item())
    return value


class ControlError(ValueError):
    """A request the SITL refuses (the message goes into the reply)."""


def _no_constant(name: str) -> float:
    raise ControlError(f"{name} is not a number this channel accepts (finite numbers only)")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ControlError(f"number {text[:40]} is outside the float range")
    return value


def decode_request(data: bytes) -> dict:
    """One request datagram as a dict of finite JSON values; raises :class:`ControlError`."""
    try:
        req = json.loads(
            data.decode("utf-8"), parse_constant=_no_constant, parse_float=_finite_float
        )
    except ControlError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # (JSONDecodeError too)
        raise ControlError(f"not a JSON request: {str(exc)[:120]}") from None
    if not isinstance(req, dict):
        raise ControlError("a request must be a JSON object")
    req_id = req.get("id")
    if not (
        req_id is None
        or isinstance(req_id, (bool, int, float))
        or (isinstance(req_id, str) and len(req_id) <= MAX_ID_CHARS)
    ):
        raise ControlError(
            f"id must be null, a bool, a number or a string of <= {MAX_ID_CHARS} chars"
        )
    return req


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
        self.refusals = WarnOnce(log)
        self._switches = 0
        self.handlers: dict[str, Callable[[dict], dict]] = {
            "status": self._status,
            "wind": self._wind,
            "link_profile": self._link_profile,
            "link_down": lambda req: self._link_down(req, True),
            "link_up": lambda req: self._link_down(req, False),
            "partition": self._partition,
            "kill": self._kill,
            "restart": self._restart,
            "freeze": self._freeze,
            "metrics": lambda req: finite_json(sitl_report(self.sitl)),
            "camera": self._camera,
        }

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def fileno(self) -> int:
        return self.sock.fileno()

    def handle(self) -> int:
        """Answer the requests waiting on the socket (at most ``MAX_REQUESTS_PER_CALL``);
        returns how many."""
        served = 0
        while served < MAX_REQUESTS_PER_CALL:
            try:
                data, addr = self.sock.recvfrom(MAX_REQUEST_BYTES)
            except OSError:  # (BlockingIOError: nothing waiting)
                return served
            served += 1
            reply = self.reply_bytes(data)
            with contextlib.suppress(OSError):
                self.sock.sendto(reply, addr)
        return served

    def reply_bytes(self, data: bytes) -> bytes:
        """The encoded reply to one request datagram (never raises)."""
        reply = self.reply_to(data)
        try:
            return json.dumps(reply, allow_nan=False).encode()
        except (ValueError, TypeError, OverflowError, RecursionError) as exc:
            self.errors += 1
            self.refusals.warn("unencodable", "control: a reply was not strict JSON: %s", exc)
            error = f"internal error: the reply was not strict JSON ({exc})"
            return json.dumps({"id": None, "ok": False, "error": error}).encode()

    def reply_to(self, data: bytes) -> dict:
        """The reply to one request datagram (a dict that may still hold any value)."""
        self.requests += 1
        req_id: Any = None
        cmd: Any = None
        try:
            req = decode_request(data)
            req_id = req.get("id")
            cmd = req.get("cmd")
            handler = self.handlers.get(cmd) if isinstance(cmd, str) else None
            if handler is None:
                raise ControlError(
                    f"unknown cmd {str(cmd)[:40]!r} (known: {', '.join(self.handlers)})"
                )
            result = handler(req)
        except ControlError as exc:
            self.errors += 1
            kind = cmd if isinstance(cmd, str) and cmd in self.handlers else "request"
            self.refusals.warn(("refused", kind), "control: refused a %s: %s", kind, exc)
            return {"id": req_id, "ok": False, "error": str(exc)}
        except Exception as exc:  # never into the SITL loop
            self.errors += 1
            self.refusals.warn(
                ("internal", type(exc).__name__), "control: %s failed: %r", req_id, exc
            )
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
        now_s = self.sitl.clock.now_s
        units = self.sitl.fleet.units
        return {
            "t_s": now_s,
            "wind_scale": self.sitl.fleet.physics.wind_scale,
            "vehicles": {
                str(i + 1): {
                    "profile": "bypass" if p is None else p.name,
                    "down": i in medium.down,
                    **(_motion(units[i], now_s) if i < len(units) else {}),
                }
                for i, p in enumerate(medium.profiles)
            },
            "cameras": {} if vicon is None else vicon.emulator.camera_blocked(),
            "powered_off": sorted(i + 1 for i in self.sitl.fleet.powered_off),
            "frozen": self.sitl.clock.held,
        }

    def _wind(self, req: dict) -> dict:
        scale = req.get("scale")
        number = isinstance(scale, (int, float)) and not isinstance(scale, bool)
        if not isinstance(scale, (int, float)) or not number or not 0 <= scale <= MAX_WIND_SCALE:
            raise ControlError(f"scale must be a number in [0, {MAX_WIND_SCALE:g}], got {scale!r}")
        physics = self.sitl.fleet.physics
        old = physics.wind_scale
        physics.wind_scale = scale
        return {"old_scale": old, "scale": float(scale)}

    def _link_profile(self, req: dict) -> dict:
        index = self._vehicle_index(req)
        name = req.get("profile")
        loss = req.get("loss")
        if loss is not None and (
            isinstance(loss, bool) or not isinstance(loss, (int, float)) or not 0 <= loss <= 1
        ):
            raise ControlError(f"loss must be a probability in [0, 1], got {loss!r}")
        if not (isinstance(name, str) and name) and not (name is None and loss is not None):
            raise ControlError(f"profile must be a profile name or .toml path, got {name!r}")
        medium = self.sitl.medium
        if medium.bypass:
            raise ControlError("the links are bypassed (--links none): no profile to change")
        try:
            profile = load_profile(name) if name is not None else medium.profiles[index]
            if loss is not None:
                profile = with_loss(profile, float(loss))
        except (ValueError, OSError) as exc:
            raise ControlError(str(exc)) from None
        self._switches += 1
        rng = np.random.default_rng([SWITCH_SEED_TAG, self.sitl.config.seed, index, self._switches])
        old = medium.restart_links(index, profile, rng, self.sitl.clock.now_s)
        old_name = old.name if old is not None else "bypass"
        return {"vehicle": index + 1, "old_profile": old_name, "profile": profile.name}

    def _link_down(self, req: dict, down: bool) -> dict:
        index = self._vehicle_index(req)
        self.sitl.medium.set_down(index, down)
        return {"vehicle": index + 1, "down": down}

    def _partition(self, req: dict) -> dict:
        index = self._vehicle_index(req)
        duration = req.get("duration_s")
        if (
            isinstance(duration, bool)
            or not isinstance(duration, (int, float))
            or not 0 < duration <= MAX_PARTITION_S
        ):
            raise ControlError(
                f"duration_s must be a number in (0, {MAX_PARTITION_S:g}], got {duration!r}"
            )
        start = self.sitl.clock.now_s
        self.sitl.medium.partition(index, start, start + duration)
        return {"vehicle": index + 1, "start_s": start, "end_s": start + duration}

    def _kill(self, req: dict) -> dict:
        index = self._vehicle_index(req)
        try:
            self.sitl.kill_vehicle(index)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        return {"vehicle": index + 1, "powered": False}

    def _restart(self, req: dict) -> dict:
        index = self._vehicle_index(req)
        try:
            self.sitl.restart_vehicle(index)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        return {"vehicle": index + 1, "powered": True}

    def _freeze(self, req: dict) -> dict:
        frozen = req.get("frozen", True)
        if not isinstance(frozen, bool):
            raise ControlError(f"frozen must be true or false, got {frozen!r}")
        self.sitl.freeze(frozen)
        return {"frozen": frozen, "t_s": self.sitl.clock.now_s}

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


def _finite_or_none(values) -> list[float | None]:
    """JSON numbers; a non-finite value (which JSON cannot hold) as null."""
    return [float(v) if math.isfinite(v) else None for v in values]


def _motion(unit, now_s: float) -> dict:
    """Where a vehicle truly is, where its FC believes it is and what it commands (x east,
    y north, z up; m, m/s, rad/s); ``finite`` is False if any of them is not finite."""
    truth = (unit.body.state[V_X], unit.body.state[V_Y], unit.body.z_m)
    est = unit.flight.navigation.estimate(now_s)
    estimate = (est.x_m, est.y_m, est.z_m)
    command = tuple(unit.body.physics.commands[unit.body.index])
    values = (*truth, *estimate, *command)
    return {
        "position_m": _finite_or_none(truth),
        "estimate_m": _finite_or_none(estimate),
        "command": _finite_or_none(command),
        "finite": all(math.isfinite(v) for v in values),
    }
