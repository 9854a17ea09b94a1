"""Helpers of the GCS tests (no tests here): a fake fleet, a Vicon feeder, a GCS thread.

Everything talks real UDP on loopback. ``FakeFleet`` plays the FCs on the wire (a socket
per vehicle, heartbeats to the GCS port, every received packet recorded with its arrival
time, COMMAND_LONGs acknowledged when asked); the FC behind the wire is faked once, in
fc_harness (``FakeVehicle``, under the real endpoint). The fixtures of tests/conftest.py
make and close these.
``feed_vicon`` sends synthetic Vicon frames (the leader on the lab's 3 m x 2 m ellipse)
paced at a speed factor of wall time; ``running_gcs`` runs a ``GroundStation`` in a thread.
Waiting is always on received packets with a timeout, never a bare sleep.
"""

from __future__ import annotations

import contextlib
import math
import selectors
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np
from sitl_harness import free_port_block

from firmware_model.mavlink import dialect, make_mav
from gcs.app import GcsConfig, GroundStation
from sitl.mocap.vicon import ViconConfig, ViconEmulator, encode_frame_datagrams

Msg = dialect.MAVLink_message
RATE_HZ = 120.0
A_M, B_M = 3.0, 2.0
LAP_S = 31.7
ALT_M = 1.5


def leader_pose(t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The leader on the lab ellipse (3 x 2 m at the origin, clockwise, 1.5 m up)."""
    w = -2.0 * math.pi / LAP_S
    th = math.pi / 2 + w * t_s
    pos = np.array([A_M * math.cos(th), B_M * math.sin(th), ALT_M])
    heading = math.atan2(B_M * math.cos(th) * w, -A_M * math.sin(th) * w)
    return pos, np.array([0.0, 0.0, heading])


def follower_pose(sysid: int, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Followers on a small circle each, at distinct places."""
    c = np.array([-1.0 + 0.5 * sysid, -0.5, 1.0])
    ang = 0.3 * t_s + sysid
    pos = c + 0.2 * np.array([math.cos(ang), math.sin(ang), 0.0])
    return pos, np.array([0.0, 0.0, ang + math.pi / 2])


def fleet_truth(t_s: float, with_leader: bool = True) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """fc1 (leader) .. fc5 at time t."""
    out = {f"fc{s}": follower_pose(s, t_s) for s in range(2, 6)}
    if with_leader:
        out = {"fc1": leader_pose(t_s), **out}
    return out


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


GcsRunner = Callable[[GcsConfig], GroundStation]
"""The ``gcs_runner`` fixture: a GroundStation serving in a thread until the test ends."""


def quiet_vicon() -> ViconConfig:
    """2.5 mm noise, no dropouts (deterministic frame counts)."""
    return ViconConfig(dropout_start_prob=0.0)


def feed_vicon(
    port: int,
    start_frame: int,
    end_frame: int,
    *,
    speed: float = 10.0,
    truth: Callable[[float], Mapping[str, tuple[np.ndarray, np.ndarray]]] = fleet_truth,
    config: ViconConfig | None = None,
    rng: np.random.Generator | None = None,
    every_second: Callable[[float], None] | None = None,
    first_frame_number: int = 0,
) -> int:
    """Send frames start..end-1 (capture t = k / 120 s) paced at ``speed`` x wall time.

    Frame numbers are ``k + first_frame_number``. ``every_second(t)`` runs at each whole
    mocap second (e.g. the fake vehicles' heartbeats). Returns the datagrams sent.
    """
    emu = ViconEmulator(config if config is not None else quiet_vicon())
    rng = rng if rng is not None else np.random.default_rng(1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    wall0 = time.monotonic()
    try:
        for k in range(start_frame, end_frame):
            t = k / RATE_HZ
            if every_second is not None and k % int(RATE_HZ) == 0:
                every_second(t)
            due = wall0 + (k - start_frame) / RATE_HZ / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing the input, not waiting for a result
            frame = emu.frame(t, truth(t), rng)
            for data in encode_frame_datagrams((k + first_frame_number) % 2**32, frame.items()):
                sock.sendto(data, ("127.0.0.1", port))
                sent += 1
    finally:
        sock.close()
    return sent


def gcs_ports() -> tuple[int, int]:
    """(MAVLink port, Vicon port), both free."""
    base = free_port_block(2)
    return base, base + 1


@contextlib.contextmanager
def running_gcs(config: GcsConfig) -> Iterator[GroundStation]:
    """A GroundStation serving in a thread for the duration of the block."""
    gcs = GroundStation(config)
    stop = threading.Event()
    thread = threading.Thread(target=gcs.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield gcs
    finally:
        stop.set()
        thread.join(10.0)
        gcs.close()
        assert not thread.is_alive(), "the GCS loop did not stop"


GCS_COMMAND = [sys.executable, "-m", "formation_cli.main", "gcs"]
GCS_READY_TIMEOUT_S = 60.0


def start_gcs_process(*args: str) -> tuple[subprocess.Popen, list[str]]:
    """``formation gcs ARGS`` as a subprocess, returned once it printed its ready line; its
    output lines keep arriving in the returned list."""
    proc = subprocess.Popen(
        [*GCS_COMMAND, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line.rstrip())
            if line.startswith("GCS ready"):
                ready.set()
        ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(GCS_READY_TIMEOUT_S) or proc.poll() is not None:
        proc.kill()
        raise AssertionError("GCS did not start:\n" + "\n".join(lines))
    return proc, lines
