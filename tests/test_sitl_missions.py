"""Standard missions flown in the SITL (in-process): waypoints in LOCAL_NED, z down.

The truth is the SITL's Vicon stream (the world's poses plus the emulated mm-level noise).
"""

from __future__ import annotations

import math
import socket
import time
from pathlib import Path

from mav_client import MavClient

from firmware_model import mission as fm
from firmware_model.mavlink import dialect
from formation_sitl.testing import sitl_fleet
from gcs.vicon_client import decode_object_stream

ACCEPTANCE_M = 0.3  # WPN_ACC_RAD's default
ALTITUDE_M = 1.5
OFFSETS_M = [(1.2, 0.0), (1.2, 1.2), (0.0, 1.2), (-1.2, 1.2), (-1.2, 0.0)]
"""The five waypoints, east/north metres from the vehicle's start."""


class Truth:
    """The latest Vicon positions of one body, drained from the fleet's Vicon port."""

    def __init__(self, port: int, body: str) -> None:
        self.body = body
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.track: list[tuple[float, float, float]] = []

    def drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            for obj in decode_object_stream(data).objects:
                if obj.name == self.body:
                    self.track.append(tuple(v / 1000.0 for v in obj.pos_mm))

    def close(self) -> None:
        self.sock.close()


def upload(client: MavClient, items: list[fm.MissionItem], target: int) -> int:
    client.send(dialect.MAVLink_mission_count_message(target, 1, len(items), 0))
    while True:
        msg = _next(client, ("MISSION_REQUEST_INT", "MISSION_ACK"))
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        client.send(items[msg.seq].to_message(target, 1))


def _next(client: MavClient, kinds: tuple[str, ...], timeout_s: float = 3.0):
    """The next message of one of ``kinds``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for k, msg in enumerate(client.inbox):
            if msg.get_type() in kinds:
                del client.inbox[: k + 1]
                return msg
        client.pump(0.05)
    raise TimeoutError(f"none of {kinds} within {timeout_s} s")


def _arm(client: MavClient, idle) -> object:
    """ARM once the FC accepts it (the estimator needs its first vision fixes)."""
    deadline = time.monotonic() + 20.0
    while True:
        ack = client.command(400, 1, target=1)
        if ack.result != dialect.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() > deadline:
            return ack
        client.pump(0.2)
        idle()


def test_local_ned_waypoint_mission_is_flown_through_every_waypoint(tmp_path: Path) -> None:
    with sitl_fleet(in_process=True, flash_dir=tmp_path, vicon=True, links="ideal") as fleet:
        vehicle = fleet.vehicle(1)
        client = MavClient(vehicle.api_port)
        truth = Truth(fleet.vicon_port, "fc1")
        try:
            client.heartbeat()
            start = client.wait("LOCAL_POSITION_NED", 10.0, on_idle=client.heartbeat)
            east0, north0 = start.y, start.x  # NED: x north, y east
            waypoints = [(east0 + dx, north0 + dy) for dx, dy in OFFSETS_M]
            items = [fm.takeoff_item(0, ALTITUDE_M)] + [
                fm.waypoint_item(n + 1, x, y, ALTITUDE_M) for n, (x, y) in enumerate(waypoints)
            ]
            assert all(item.z == -ALTITUDE_M for item in items), "LOCAL_NED z is down"
            assert upload(client, items, 1) == dialect.MAV_MISSION_ACCEPTED

            def idle() -> None:
                client.heartbeat()
                truth.drain()

            client.wait(  # booted (arming would be TEMPORARILY_REJECTED before)
                "HEARTBEAT",
                20.0,
                lambda m: m.system_status == dialect.MAV_STATE_STANDBY,
                on_idle=idle,
            )
            arm = _arm(client, idle)
            assert arm.result == dialect.MAV_RESULT_ACCEPTED
            ack = client.command(dialect.MAV_CMD_MISSION_START, target=1)
            assert ack.result == dialect.MAV_RESULT_ACCEPTED
            reached: list[int] = []
            for seq in range(len(items)):
                msg = client.wait(
                    "MISSION_ITEM_REACHED", 60.0, lambda m, s=seq: m.seq == s, on_idle=idle
                )
                reached.append(msg.seq)
            assert reached == list(range(len(items)))
            done = client.wait(
                "MISSION_CURRENT",
                5.0,
                lambda m: m.mission_state == dialect.MISSION_STATE_COMPLETE,
                on_idle=idle,
            )
            assert done.seq == len(items) - 1 and done.total == len(items)
            client.wait(  # COMPLETE: the vehicle settles on the last point and holds there
                "LOCAL_POSITION_NED",
                10.0,
                lambda m: math.hypot(m.vx, m.vy) < 0.01,
                on_idle=idle,
            )
            truth.drain()
            px, py, _ = truth.track[-1]
            last = math.hypot(px - waypoints[-1][0], py - waypoints[-1][1])
            assert last < 0.1, f"holds {last:.3f} m from the last waypoint"
            assert truth.track, "no Vicon truth received"
            for x, y in waypoints:
                closest = min(math.hypot(px - x, py - y) for px, py, _ in truth.track)
                assert closest <= ACCEPTANCE_M, f"waypoint ({x:.2f}, {y:.2f}): {closest:.3f} m"
            altitude = [pz for *_, pz in truth.track[-50:]]
            assert all(abs(z - ALTITUDE_M) < 0.2 for z in altitude), "holds at 1.5 m at the end"
        finally:
            truth.close()
            client.close()


def test_rtl_item_returns_home_lands_and_disarms(tmp_path: Path) -> None:
    with sitl_fleet(in_process=True, flash_dir=tmp_path, vicon=True, links="ideal") as fleet:
        client = MavClient(fleet.vehicle(1).api_port)
        truth = Truth(fleet.vicon_port, "fc1")

        def idle() -> None:
            client.heartbeat()
            truth.drain()

        try:
            client.heartbeat()
            start = client.wait("LOCAL_POSITION_NED", 10.0, on_idle=client.heartbeat)
            home = (start.y, start.x)
            items = [
                fm.takeoff_item(0, ALTITUDE_M),
                fm.waypoint_item(1, home[0] + 1.5, home[1] + 0.5, ALTITUDE_M),
                fm.MissionItem(2, fm.CMD_RTL, fm.FRAME_MISSION),
            ]
            assert upload(client, items, 1) == dialect.MAV_MISSION_ACCEPTED
            client.wait(
                "HEARTBEAT",
                20.0,
                lambda m: m.system_status == dialect.MAV_STATE_STANDBY,
                on_idle=idle,
            )
            assert _arm(client, idle).result == dialect.MAV_RESULT_ACCEPTED
            ack = client.command(dialect.MAV_CMD_MISSION_START, target=1)
            assert ack.result == dialect.MAV_RESULT_ACCEPTED
            client.wait("MISSION_ITEM_REACHED", 60.0, lambda m: m.seq == 1, on_idle=idle)
            client.wait(  # the RTL item: mode RTL
                "HEARTBEAT",
                5.0,
                lambda m: m.custom_mode == dialect.FORMATION_CUSTOM_MODE_RTL,
                on_idle=idle,
            )
            client.wait("MISSION_ITEM_REACHED", 60.0, lambda m: m.seq == 2, on_idle=idle)
            client.wait(  # landed and disarmed
                "HEARTBEAT",
                10.0,
                lambda m: not m.base_mode & dialect.MAV_MODE_FLAG_SAFETY_ARMED,
                on_idle=idle,
            )
            truth.drain()
            px, py, pz = truth.track[-1]
            assert pz < 0.05, "on the floor"
            assert math.hypot(px - home[0], py - home[1]) < 0.5, "back over home"
        finally:
            truth.close()
            client.close()
