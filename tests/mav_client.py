"""A small MAVLink test client on a raw UDP socket, speaking the project dialect.

It plays the ground station in integration tests before (and besides) the real one:
heartbeats, commands with acks, ellipse packets, and waiting for messages with timeouts.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from firmware_model.mavlink import dialect, make_mav, param_encoding

Msg = dialect.MAVLink_message


def param_number(msg: Msg) -> float:
    """The number a PARAM_VALUE carries: the FC encodes byte-wise (INT32 as its bytes)."""
    return param_encoding.decode(msg.param_value, msg.param_type)


def param_set_message(target: int, name: str, value: float, param_type: int) -> Msg:
    """PARAM_SET of ``value`` encoded byte-wise as ``param_type``."""
    field = param_encoding.encode(value, param_type)
    return dialect.MAVLink_param_set_message(target, 1, name.encode(), field, param_type)


class MavClient:
    """One UDP peer of one vehicle (its API port), as system 255."""

    def __init__(self, port: int, host: str = "127.0.0.1", sysid: int = 255) -> None:
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = make_mav(sysid, 190)
        self.inbox: list[Msg] = []

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: Msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def send_bytes(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def heartbeat(self) -> None:
        self.send(
            dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_GCS,
                dialect.MAV_AUTOPILOT_INVALID,
                0,
                0,
                dialect.MAV_STATE_ACTIVE,
                3,
            )
        )

    def pump(self, duration_s: float = 0.0) -> None:
        """Read everything that arrives within ``duration_s`` into the inbox."""
        end = time.monotonic() + duration_s
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                if time.monotonic() >= end:
                    return
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    self.inbox.append(msg)
            if time.monotonic() >= end:
                return

    def wait(
        self,
        kind: str,
        timeout_s: float = 5.0,
        where: Callable[[Msg], bool] = lambda m: True,
        on_idle: Callable[[], None] | None = None,
    ) -> Msg:
        """The first message of ``kind`` matching ``where`` (kept ones first); raises on timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            for k, msg in enumerate(self.inbox):
                if msg.get_type() == kind and where(msg):
                    del self.inbox[: k + 1]
                    return msg
            self.inbox = self.inbox[-200:]
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {kind} from {self.addr} within {timeout_s} s")
            self.pump(0.05)
            if on_idle is not None:
                on_idle()

    def command(
        self, command: int, *params: float, target: int, timeout_s: float = 3.0, retries: int = 3
    ) -> Msg:
        """COMMAND_LONG with retries; returns the final COMMAND_ACK (IN_PROGRESS skipped)."""
        values = list(params) + [0.0] * (7 - len(params))
        for attempt in range(retries):
            self.send(dialect.MAVLink_command_long_message(target, 1, command, attempt, *values))
            try:
                return self.wait(
                    "COMMAND_ACK",
                    timeout_s,
                    lambda m: m.command == command and m.result != dialect.MAV_RESULT_IN_PROGRESS,
                )
            except TimeoutError:
                continue
        raise TimeoutError(f"command {command} to {target}: no ack after {retries} tries")

    def ellipse(
        self, seq: int, target: int, cx: float, cy: float, a: float, b: float, phi: float
    ) -> None:
        self.send(
            dialect.MAVLink_formation_ellipse_message(
                int(time.monotonic() * 1e6),
                seq,
                target,
                1,
                cx,
                cy,
                1.0,
                a,
                b,
                phi,
                0.0,
                6.28,
                0,
                dialect.FORMATION_ELLIPSE_FLAGS_FIT_VALID,
            )
        )
