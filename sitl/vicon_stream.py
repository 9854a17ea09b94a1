"""The SITL's Vicon Tracker: the truth as UDP Object Stream datagrams, in simulated time.

:class:`ViconStreamer` is called from the SITL loop on every tick with the simulated time
and the true poses. It captures frame k at exactly ``k / rate_hz`` (120 Hz), with each
body's pose interpolated between the previous and the current tick, passes it through the
emulator (:class:`sitl.vicon.ViconEmulator`: noise, dropout bursts, line-of-sight
occlusion, latency), encodes it (:func:`sitl.vicon.encode_frame_datagrams`) and queues it.
A queued frame is sent at the first tick at or after its publish time (capture + the
emulated latency), in capture order as Tracker does; the latency the receiver sees is
therefore the emulated 5-10 ms plus the tick quantisation (0-5 ms at 200 Hz ticks).

Frame numbers are ``round(t * rate_hz) + first_frame_number``: with the default first
frame 0, frame k / 120 s is the simulated time, which is the mocap clock of the GCS.

The sending socket is bound explicitly to ``bind_host`` (the SITL's ``--host``, 127.0.0.1 by
default), like every other SITL socket: nothing listens on 0.0.0.0. Its port is
``source_port`` (the SITL's ``--vicon-source-port``; 0, the default, is any free one).
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
from collections import Counter, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sitl.scenario import ViconSpec
from sitl.vicon import (
    DEFAULT_MAX_DATAGRAM_BYTES,
    DEFAULT_PORT,
    BodyPose,
    ViconCamera,
    ViconConfig,
    ViconEmulator,
    default_cameras,
    encode_frame_datagrams,
)
from sitl.world import V_THETA, V_X, V_Y

log = logging.getLogger(__name__)

_EPS_S = 1e-9
MAX_CATCH_UP_FRAMES = 240
"""A tick that jumps further than this many frames captures only the newest ones."""


def _wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def interpolate_pose(a: BodyPose, b: BodyPose, alpha: float) -> BodyPose:
    """Pose between ``a`` (alpha 0) and ``b`` (alpha 1); angles along the short way."""
    (ax, ay, az), (ar, ap, aw) = a
    (bx, by, bz), (br, bp, bw) = b
    pos = (ax + alpha * (bx - ax), ay + alpha * (by - ay), az + alpha * (bz - az))
    rot = (
        _wrap_pi(ar + alpha * _wrap_pi(br - ar)),
        _wrap_pi(ap + alpha * _wrap_pi(bp - ap)),
        _wrap_pi(aw + alpha * _wrap_pi(bw - aw)),
    )
    return pos, rot


@dataclass
class StreamerStats:
    """What the streamer did."""

    frames: int = 0
    datagrams: int = 0
    bytes: int = 0
    send_errors: int = 0
    skipped_frames: int = 0
    """Frames never captured because a tick jumped too far (loop stalled)."""
    occluded: Counter[str] = field(default_factory=Counter)
    """Body-frames left out, by reason ("dropout", "line_of_sight")."""
    max_queue: int = 0
    latency_sum_s: float = 0.0
    latency_max_s: float = 0.0

    @property
    def mean_latency_s(self) -> float:
        """Mean capture-to-send latency in simulated time."""
        return self.latency_sum_s / self.datagrams if self.datagrams else math.nan


class ViconStreamer:
    """Emulated Vicon Tracker sending the Object Stream to ``host:port`` (module docstring)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        rng: np.random.Generator | None = None,
        config: ViconConfig | None = None,
        *,
        max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES,
        pad: bool = False,
        bind_host: str = "127.0.0.1",
        source_port: int = 0,
    ) -> None:
        self.address = (host, port)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.emulator = ViconEmulator(config)
        self.config = self.emulator.config
        self.max_datagram_bytes = max_datagram_bytes
        self.pad = pad
        self.stats = StreamerStats()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((bind_host, source_port))
        except OSError as exc:
            self.sock.close()
            raise OSError(
                exc.errno,
                f"Vicon stream: cannot bind {bind_host}:{source_port}: {exc.strerror}",
            ) from None
        self.sock.setblocking(False)
        self._queue: deque[tuple[float, float, list[bytes]]] = deque()
        self._next_k: int | None = None
        self._prev_t_s: float | None = None
        self._prev_poses: dict[str, BodyPose] = {}
        self._last_publish_s = -math.inf

    def _capture_k(self, now_s: float) -> int:
        """Index of the newest frame captured at or before ``now_s``."""
        return math.floor(now_s * self.config.rate_hz + _EPS_S * self.config.rate_hz)

    def _pose_at(self, t_s: float, now_s: float, name: str, pose: BodyPose) -> BodyPose:
        prev = self._prev_poses.get(name)
        if prev is None or self._prev_t_s is None or now_s <= self._prev_t_s:
            return pose
        alpha = (t_s - self._prev_t_s) / (now_s - self._prev_t_s)
        return interpolate_pose(prev, pose, min(1.0, max(0.0, alpha)))

    def tick(self, now_s: float, poses: Mapping[str, BodyPose]) -> int:
        """Capture the frames due by ``now_s`` and send the datagrams due; returns the count
        of datagrams sent. ``poses``: body name -> (pos_m[3], euler_xyz_rad[3]), the truth."""
        rate = self.config.rate_hz
        last_k = self._capture_k(now_s)
        if self._next_k is None:
            self._next_k = math.ceil(now_s * rate - _EPS_S * rate)
        if last_k - self._next_k + 1 > MAX_CATCH_UP_FRAMES:
            skip = last_k - MAX_CATCH_UP_FRAMES + 1 - self._next_k
            self.stats.skipped_frames += skip
            self._next_k += skip
        current = {name: (pos, rot) for name, (pos, rot) in poses.items()}
        for k in range(self._next_k, last_k + 1):
            t_k = k / rate
            bodies = {n: self._pose_at(t_k, now_s, n, p) for n, p in current.items()}
            frame = self.emulator.frame(t_k, bodies, self.rng)
            self.stats.frames += 1
            self.stats.occluded.update(frame.occluded.values())
            datagrams = encode_frame_datagrams(
                frame.frame_number,
                frame.items(),
                max_datagram_bytes=self.max_datagram_bytes,
                pad=self.pad,
            )
            publish_s = max(frame.publish_time_s, self._last_publish_s)  # Tracker is FIFO
            self._last_publish_s = publish_s
            self._queue.append((publish_s, t_k, datagrams))
        self._next_k = max(self._next_k, last_k + 1)
        self.stats.max_queue = max(self.stats.max_queue, len(self._queue))
        self._prev_t_s = now_s
        self._prev_poses = current
        return self._release(now_s)

    def _release(self, now_s: float) -> int:
        sent = 0
        while self._queue and self._queue[0][0] <= now_s + _EPS_S:
            _, capture_s, datagrams = self._queue.popleft()
            for data in datagrams:
                try:
                    self.sock.sendto(data, self.address)
                except OSError:
                    self.stats.send_errors += 1
                    continue
                sent += 1
                st = self.stats
                st.datagrams += 1
                st.bytes += len(data)
                st.latency_sum_s += now_s - capture_s
                st.latency_max_s = max(st.latency_max_s, now_s - capture_s)
        return sent

    @property
    def pending(self) -> int:
        """Frames captured but not sent yet."""
        return len(self._queue)

    def report(self) -> dict:
        """JSON-ready counters."""
        st = self.stats
        return {
            "address": f"{self.address[0]}:{self.address[1]}",
            "frames": st.frames,
            "datagrams": st.datagrams,
            "bytes": st.bytes,
            "send_errors": st.send_errors,
            "skipped_frames": st.skipped_frames,
            "occluded": dict(st.occluded),
            "mean_latency_s": st.mean_latency_s if st.datagrams else None,
            "max_latency_s": st.latency_max_s if st.datagrams else None,
        }

    def close(self) -> None:
        """Close the socket; frames still queued are dropped."""
        self._queue.clear()
        with contextlib.suppress(OSError):
            self.sock.close()


def vicon_config(spec: ViconSpec) -> ViconConfig:
    """The emulator's configuration from a scenario's ``[vicon]`` section."""
    cameras = tuple(
        ViconCamera(
            c.name,
            (c.x_m, c.y_m, c.z_m),
            (c.look_at_x_m, c.look_at_y_m, c.look_at_z_m),
            fov_deg=c.fov_deg,
        )
        for c in spec.cameras
    ) or default_cameras(spec.hall_x_m, spec.hall_y_m, spec.camera_height_m)
    return ViconConfig(
        rate_hz=spec.rate_hz,
        pos_noise_std_m=spec.position_noise_std_m,
        latency_min_s=spec.latency_min_s,
        latency_max_s=spec.latency_max_s,
        dropout_start_prob=spec.dropout_start_prob,
        dropout_max_frames=spec.dropout_max_frames,
        cameras=cameras,
    )


def truth_pose(x_m: float, y_m: float, z_m: float, heading_rad: float) -> BodyPose:
    """A level body at (x, y, z) heading ``heading_rad`` (CCW from east): Euler XYZ (0, 0, h)."""
    return (x_m, y_m, z_m), (0.0, 0.0, heading_rad)


class _Vehicle(Protocol):
    sysid: int
    body: np.ndarray
    z_m: float


class _Unit(Protocol):
    vehicle: _Vehicle


def fleet_poses(units: Iterable[_Unit], name_format: str = "fc{sysid}") -> dict[str, BodyPose]:
    """True poses of the SITL's vehicles (``fleet.units``), named ``fc1``.. by system id."""
    return {
        name_format.format(sysid=u.vehicle.sysid): truth_pose(
            float(u.vehicle.body[V_X]),
            float(u.vehicle.body[V_Y]),
            float(u.vehicle.z_m),
            float(u.vehicle.body[V_THETA]),
        )
        for u in units
    }
