"""A synthetic Vicon stream for tests: the lab fleet's poses sent in Vicon's UDP format.

``feed_vicon`` sends frames (the leader on the lab's 3 m x 2 m ellipse, followers on small
circles) paced at a speed factor of wall time to a port, through the project's Vicon
emulator and datagram encoder (the format of Vicon DataStream's UDP object stream).
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Mapping

import numpy as np

from sitl.mocap.vicon import BodyPose, ViconConfig, ViconEmulator, encode_frame_datagrams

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


def quiet_vicon() -> ViconConfig:
    """2.5 mm noise, no dropouts (deterministic frame counts)."""
    return ViconConfig(dropout_start_prob=0.0)


def feed_vicon(
    port: int,
    start_frame: int,
    end_frame: int,
    *,
    speed: float = 10.0,
    truth: Callable[[float], Mapping[str, BodyPose]] = fleet_truth,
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
