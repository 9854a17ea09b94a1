"""Fake vehicles on the wire, for testing a ground station (no FC behind them).

``FakeFleet`` plays the FCs on real loopback UDP: a socket per vehicle, heartbeats to the
GCS port, every received packet recorded with its wall arrival time, COMMAND_LONGs
acknowledged ACCEPTED when asked. Waiting is on received packets with a timeout
(``wait_for``), never a bare sleep. For a real FC endpoint at simulated time see
:mod:`formation_sitl.testing.endpoint`; for whole emulated vehicles, :func:`sitl_fleet`.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware_model.mavlink import Message, dialect, make_mav

Msg = Message


@dataclass
class Received:
    """A message a fake vehicle received, with its wall arrival time."""

    wall_s: float
    msg: Msg


@dataclass
class WireVehicle:
    """One vehicle of a ``FakeFleet`` on the wire: a socket, an encoder, what it got."""

    sysid: int
    sock: socket.socket
    mav: dialect.MAVLink
    parser: dialect.MAVLink
    inbox: list[Received] = field(default_factory=list)

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def address(self) -> tuple[str, int]:
        return self._address

    def __post_init__(self) -> None:
        self._address = self.sock.getsockname()

    def of_type(self, kind: str) -> list[Msg]:
        return [r.msg for r in self.inbox if r.msg.get_type() == kind]


class FakeFleet:
    """Fake vehicles heartbeating to the GCS (``gcs_port``); a thread records what they
    receive and, with ``ack_commands``, answers each COMMAND_LONG with COMMAND_ACK
    ACCEPTED to its sender (so an operator's action completes at once)."""

    def __init__(
        self,
        gcs_port: int | None,
        sysids: tuple[int, ...] = (1, 2, 3, 4, 5),
        *,
        ack_commands: bool = False,
    ) -> None:
        self.gcs = None if gcs_port is None else ("127.0.0.1", gcs_port)
        self.ack_commands = ack_commands
        self.vehicles: dict[int, WireVehicle] = {}
        self.selector = selectors.DefaultSelector()
        for s in sysids:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            v = WireVehicle(s, sock, make_mav(s, 1), make_mav(255, 0))
            self.vehicles[s] = v
            self.selector.register(sock, selectors.EVENT_READ, v)
        self.cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            for key, _ in self.selector.select(0.05):
                v: WireVehicle = key.data
                while True:
                    try:
                        data, sender = v.sock.recvfrom(65535)
                    except (BlockingIOError, OSError):
                        break
                    now = time.monotonic()
                    msgs = v.parser.parse_buffer(data) or []
                    with self.cond:
                        v.inbox.extend(Received(now, m) for m in msgs)
                        self.cond.notify_all()
                    if self.ack_commands:
                        self._ack(v, msgs, sender)

    @staticmethod
    def _ack(v: WireVehicle, msgs: list[Msg], sender: tuple[str, int]) -> None:
        for msg in msgs:
            if msg.get_type() == "COMMAND_LONG":
                ack = dialect.MAVLink_command_ack_message(
                    msg.command, dialect.MAV_RESULT_ACCEPTED, 0, 0, msg.get_srcSystem(),
                    msg.get_srcComponent(),
                )  # fmt: skip
                v.sock.sendto(ack.pack(v.mav), sender)

    @property
    def addresses(self) -> dict[int, tuple[str, int]]:
        """Each vehicle's (host, port), as the operator's ``vehicles`` map takes them."""
        return {s: v.address for s, v in self.vehicles.items()}

    def commands(self) -> dict[int, list[int]]:
        """The COMMAND_LONG command ids each vehicle received, in order."""
        with self.cond:
            return {
                s: [m.command for m in v.of_type("COMMAND_LONG")] for s, v in self.vehicles.items()
            }

    def send(self, sysid: int, msg: Msg) -> None:
        assert self.gcs is not None, "this fleet has no GCS to send to"
        v = self.vehicles[sysid]
        v.sock.sendto(msg.pack(v.mav), self.gcs)

    def heartbeat(
        self,
        sysid: int,
        custom_mode: int = dialect.FORMATION_CUSTOM_MODE_MISSION,
        armed: bool = True,
    ) -> None:
        base = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base |= dialect.MAV_MODE_FLAG_SAFETY_ARMED
        self.send(
            sysid,
            dialect.MAVLink_heartbeat_message(
                dialect.MAV_TYPE_QUADROTOR, dialect.MAV_AUTOPILOT_GENERIC, base, custom_mode, 4, 3
            ),
        )

    def heartbeat_all(self, custom_mode: int = dialect.FORMATION_CUSTOM_MODE_MISSION) -> None:
        for s in self.vehicles:
            self.heartbeat(s, custom_mode)

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
        """Wait (on received packets) until ``predicate()`` holds; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.1))
        return True

    def messages(self, sysid: int, kind: str) -> list[Msg]:
        with self.cond:
            return self.vehicles[sysid].of_type(kind)

    def received(self, sysid: int, kind: str) -> list[Received]:
        with self.cond:
            return [r for r in self.vehicles[sysid].inbox if r.msg.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        for v in self.vehicles.values():
            self.selector.unregister(v.sock)
            v.sock.close()
        self.selector.close()
