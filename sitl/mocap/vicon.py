"""Vicon motion-capture emulator and the Vicon Tracker "UDP Object Stream" encoder.

Pure model: time and a ``numpy.random.Generator`` are passed in, no sockets, no clock.
The SITL calls :meth:`ViconEmulator.frame` once per capture instant (120 Hz), encodes the
result with :func:`encode_frame_datagrams` and sends the datagrams at
``frame.publish_time_s`` (capture time + latency) in simulated time.

World frame: the Vicon frame of the hall, origin at the hall centre, x along the 10 m wall,
y along the 8 m wall, z up; positions in the model are metres, on the wire millimetres.

Rotation convention of the six Euler angles (both here and in ``gcs``): "Euler XYZ" means
``R = Rx(rx) @ Ry(ry) @ Rz(rz)`` (intrinsic x, y', z''), so for a level body ``rz`` is the
heading. The emulator only adds noise to the angles; it never re-orders them.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

# --------------------------------------------------------------------------------------------
# Wire format (DESIGN.md section 3.1)
# --------------------------------------------------------------------------------------------

OBJECT_ITEM_ID = 0
"""Item id of a rigid-body object item."""
OBJECT_ITEM_DATA_SIZE = 72
"""Bytes after the 3-byte item header: char[24] name + 6 x float64."""
NAME_FIELD_BYTES = 24
MAX_NAME_BYTES = NAME_FIELD_BYTES - 1
"""A name must leave room for the terminating NUL."""
HEADER_BYTES = 5
ITEM_BYTES = 3 + OBJECT_ITEM_DATA_SIZE
DEFAULT_MAX_DATAGRAM_BYTES = 1024
"""Vicon Tracker's default UDP Object Stream buffer size."""
DEFAULT_PORT = 51001

_HEADER = struct.Struct("<IB")
_ITEM = struct.Struct("<BH24s6d")

ObjectItem = tuple[str, Sequence[float], Sequence[float]]
"""(name, translation_mm[3], rotation_euler_xyz_rad[3])."""


def _pack_item(name: str, pos_mm: Sequence[float], euler_xyz_rad: Sequence[float]) -> bytes:
    raw = name.encode("utf-8")
    if not raw:
        raise ValueError("Vicon body name must not be empty")
    if b"\x00" in raw:
        raise ValueError(f"Vicon body name {name!r} contains a NUL byte")
    if len(raw) > MAX_NAME_BYTES:
        raise ValueError(
            f"Vicon body name {name!r} is {len(raw)} bytes; the 24-byte name field holds at "
            f"most {MAX_NAME_BYTES} bytes plus the terminating NUL"
        )
    values = [float(v) for v in pos_mm] + [float(v) for v in euler_xyz_rad]
    if len(values) != 6:
        raise ValueError(f"Vicon body {name!r}: need 3 translations and 3 rotations")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"Vicon body {name!r}: non-finite pose {values}")
    return _ITEM.pack(OBJECT_ITEM_ID, OBJECT_ITEM_DATA_SIZE, raw, *values)


def encode_object_stream(
    frame_number: int, items: Iterable[ObjectItem], *, pad_to_bytes: int | None = None
) -> bytes:
    """Encode one UDP Object Stream datagram holding all ``items``.

    Layout (little-endian): uint32 frame number, uint8 item count, then per item uint8 id (0),
    uint16 data size (72), char[24] NUL-padded name, 3 x float64 translation (mm),
    3 x float64 Euler XYZ rotation (rad). ``pad_to_bytes`` zero-pads the datagram to a fixed
    size (Tracker's buffer size), as some receivers expect; ``None`` sends it unpadded.
    """
    if not 0 <= int(frame_number) < 2**32:
        raise ValueError(f"frame number {frame_number} does not fit in uint32")
    body = [_pack_item(name, pos, rot) for name, pos, rot in items]
    if len(body) > 255:
        raise ValueError(f"{len(body)} items do not fit in the uint8 item count (max 255)")
    data = _HEADER.pack(int(frame_number), len(body)) + b"".join(body)
    if pad_to_bytes is not None:
        if len(data) > pad_to_bytes:
            raise ValueError(f"datagram of {len(data)} bytes exceeds pad size {pad_to_bytes}")
        data += bytes(pad_to_bytes - len(data))
    return data


def items_per_datagram(max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES) -> int:
    """How many object items fit into one datagram of ``max_datagram_bytes``."""
    n = (max_datagram_bytes - HEADER_BYTES) // ITEM_BYTES
    if n < 1:
        raise ValueError(
            f"max datagram size {max_datagram_bytes} B cannot hold one item "
            f"({HEADER_BYTES + ITEM_BYTES} B)"
        )
    return min(n, 255)


def encode_frame_datagrams(
    frame_number: int,
    items: Iterable[ObjectItem],
    *,
    max_datagram_bytes: int = DEFAULT_MAX_DATAGRAM_BYTES,
    pad: bool = False,
) -> list[bytes]:
    """Encode one frame as one or more datagrams of at most ``max_datagram_bytes``.

    Items are split in order over as many datagrams as needed, each carrying the same frame
    number and its own item count (13 items per 1024-byte datagram). A frame with no visible
    body is one header-only datagram (count 0). ``pad`` zero-pads each datagram to
    ``max_datagram_bytes``.
    """
    all_items = list(items)
    per = items_per_datagram(max_datagram_bytes)
    chunks = [all_items[i : i + per] for i in range(0, len(all_items), per)] or [[]]
    pad_to = max_datagram_bytes if pad else None
    return [encode_object_stream(frame_number, chunk, pad_to_bytes=pad_to) for chunk in chunks]


# --------------------------------------------------------------------------------------------
# Cameras and occluders
# --------------------------------------------------------------------------------------------


class Occluder(Protocol):
    """Anything that can block the line of sight between a camera and a body."""

    def blocks_segments(self, p0_m: np.ndarray, p1_m: np.ndarray) -> np.ndarray:
        """Per row of the (k, 3) arrays: the segment ``p0_m -> p1_m`` passes through it."""
        ...


@dataclass(frozen=True)
class SphereOccluder:
    """A sphere (e.g. another vehicle, a hanging lamp)."""

    centre_m: tuple[float, float, float]
    radius_m: float

    def blocks_segments(self, p0_m: np.ndarray, p1_m: np.ndarray) -> np.ndarray:
        """The closest point of each segment to the centre lies inside the sphere."""
        c = np.asarray(self.centre_m, dtype=float)
        d = p1_m - p0_m
        dd = np.einsum("ij,ij->i", d, d)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where(dd > 0.0, np.einsum("ij,ij->i", c - p0_m, d) / dd, 0.0)
        closest = p0_m + np.clip(s, 0.0, 1.0)[:, None] * d
        return np.einsum("ij,ij->i", closest - c, closest - c) < self.radius_m**2


@dataclass(frozen=True)
class CylinderOccluder:
    """A vertical cylinder (pillar, net pole, person) from ``z_min_m`` to ``z_max_m``."""

    centre_xy_m: tuple[float, float]
    radius_m: float
    z_min_m: float = 0.0
    z_max_m: float = 3.0

    def blocks_segments(self, p0_m: np.ndarray, p1_m: np.ndarray) -> np.ndarray:
        """The part of each segment inside the infinite cylinder overlaps [z_min, z_max]."""
        d = p1_m - p0_m
        w = p0_m[:, :2] - np.asarray(self.centre_xy_m, dtype=float)
        qa = np.einsum("ij,ij->i", d[:, :2], d[:, :2])
        qb = 2.0 * np.einsum("ij,ij->i", w, d[:, :2])
        qc = np.einsum("ij,ij->i", w, w) - self.radius_m**2
        vertical = qa == 0.0
        disc = qb * qb - 4.0 * qa * qc
        root = np.sqrt(np.maximum(disc, 0.0))
        with np.errstate(invalid="ignore", divide="ignore"):
            s_lo = np.where(vertical, 0.0, np.maximum(0.0, (-qb - root) / (2.0 * qa)))
            s_hi = np.where(vertical, 1.0, np.minimum(1.0, (-qb + root) / (2.0 * qa)))
        crosses = np.where(vertical, qc < 0.0, (disc > 0.0) & (s_lo < s_hi))
        z_a = p0_m[:, 2] + s_lo * d[:, 2]
        z_b = p0_m[:, 2] + s_hi * d[:, 2]
        overlap_lo = np.maximum(np.minimum(z_a, z_b), self.z_min_m)
        overlap_hi = np.minimum(np.maximum(z_a, z_b), self.z_max_m)
        return crosses & (overlap_lo < overlap_hi)


@dataclass(frozen=True)
class ViconCamera:
    """One infrared camera: a viewing cone from ``position_m`` towards ``look_at_m``.

    ``fov_deg`` is the full cone angle; ``blocked`` forces the camera blind (for tests or a
    covered lens).
    """

    name: str
    position_m: tuple[float, float, float]
    look_at_m: tuple[float, float, float]
    fov_deg: float = 90.0
    max_range_m: float = 16.0
    blocked: bool = False

    def in_view(self, point_m: np.ndarray) -> bool:
        """The point lies inside the viewing cone and range (occluders not considered)."""
        if self.blocked:
            return False
        p = np.asarray(self.position_m, dtype=float)
        axis = np.asarray(self.look_at_m, dtype=float) - p
        ray = point_m - p
        dist = float(np.linalg.norm(ray))
        if dist == 0.0 or dist > self.max_range_m:
            return False
        cos_angle = float(ray @ axis) / (dist * float(np.linalg.norm(axis)))
        return cos_angle >= math.cos(math.radians(self.fov_deg) / 2.0)


def default_cameras(
    hall_x_m: float = 10.0, hall_y_m: float = 8.0, height_m: float = 3.0
) -> tuple[ViconCamera, ...]:
    """Six cameras: four corners and the middle of both long walls, aimed at the centre."""
    hx, hy = hall_x_m / 2.0, hall_y_m / 2.0
    target = (0.0, 0.0, 0.5)
    spots = [
        ("cam1", (-hx, -hy)),
        ("cam2", (0.0, -hy)),
        ("cam3", (hx, -hy)),
        ("cam4", (hx, hy)),
        ("cam5", (0.0, hy)),
        ("cam6", (-hx, hy)),
    ]
    return tuple(ViconCamera(n, (x, y, height_m), target) for n, (x, y) in spots)


# --------------------------------------------------------------------------------------------
# Emulator
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ViconConfig:
    """Vicon system model parameters (defaults: a six-camera lab system, DESIGN.md 1)."""

    rate_hz: float = 120.0
    """Capture rate."""
    pos_noise_std_m: float = 0.0025
    """Per-axis Gaussian position noise; 2.5 mm puts 95 % of samples within +-5 mm."""
    rot_noise_std_rad: float = math.radians(0.2)
    """Per-angle Gaussian rotation noise."""
    latency_min_s: float = 0.005
    latency_max_s: float = 0.010
    """Capture-to-publish latency, drawn uniformly per frame in [min, max]."""
    dropout_start_prob: float = 0.01
    """Per body and frame: probability that a burst starts; lost fraction 2p/(1+p) for 1-3
    frame bursts (0.01: 2 %; "1 in 8 frames" is p = 0.067)."""
    dropout_min_frames: int = 1
    dropout_max_frames: int = 3
    """Burst length, uniform in [min, max] frames."""
    outlier_prob: float = 0.0
    """Per body and frame: probability of a gross error (marker swap / ghost)."""
    outlier_magnitude_m: float = 0.10
    min_cameras: int = 2
    """A body is reconstructed only when at least this many cameras see it."""
    cameras: tuple[ViconCamera, ...] = field(default_factory=default_cameras)
    occluders: tuple[Occluder, ...] = ()
    first_frame_number: int = 0
    """Frame number at t = 0 s."""

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not 0 <= self.latency_min_s <= self.latency_max_s:
            raise ValueError("need 0 <= latency_min_s <= latency_max_s")
        if not 0 <= self.dropout_start_prob <= 1 or not 0 <= self.outlier_prob <= 1:
            raise ValueError("probabilities must be in [0, 1]")
        if not 1 <= self.dropout_min_frames <= self.dropout_max_frames:
            raise ValueError("need 1 <= dropout_min_frames <= dropout_max_frames")
        if self.min_cameras < 1:
            raise ValueError(f"min_cameras must be >= 1, got {self.min_cameras}")


@dataclass(frozen=True)
class ViconBodySample:
    """A reconstructed body as Tracker reports it."""

    pos_mm: tuple[float, float, float]
    euler_xyz_rad: tuple[float, float, float]
    n_cameras: int


@dataclass(frozen=True)
class ViconFrame:
    """One capture: visible bodies, and why the others were left out."""

    frame_number: int
    capture_time_s: float
    publish_time_s: float
    """When Tracker sends the datagram (capture time + latency)."""
    bodies: dict[str, ViconBodySample]
    occluded: dict[str, str]
    """Occluded body -> reason ("dropout" or "line_of_sight")."""

    def items(self) -> list[ObjectItem]:
        """The frame's visible bodies as encoder items, in input order."""
        return [(n, s.pos_mm, s.euler_xyz_rad) for n, s in self.bodies.items()]


BodyPose = tuple[Sequence[float] | np.ndarray, Sequence[float] | np.ndarray]
"""(pos_m[3], euler_xyz_rad[3])."""


class ViconEmulator:
    """Turns true body poses into Vicon frames: noise, latency, dropouts, occlusion.

    State: the remaining length of each body's dropout burst. Deterministic for a given
    sequence of calls and generator.
    """

    def __init__(self, config: ViconConfig | None = None) -> None:
        self.config = config if config is not None else ViconConfig()
        self._burst_left: dict[str, int] = {}
        self.burst_lengths: Counter[int] = Counter()
        """Histogram of the dropout bursts started so far (length in frames)."""
        cams = self.config.cameras
        self._cam_pos = np.array([c.position_m for c in cams], dtype=float).reshape(-1, 3)
        axis = np.array([c.look_at_m for c in cams], dtype=float).reshape(-1, 3) - self._cam_pos
        self._cam_axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
        self._cam_cos_half_fov = np.array([math.cos(math.radians(c.fov_deg) / 2) for c in cams])
        self._cam_range = np.array([c.max_range_m for c in cams])
        self._cam_usable = np.array([not c.blocked for c in cams], dtype=bool)

    def set_camera_blocked(self, name: str, blocked: bool) -> None:
        """Blind (or restore) camera ``name`` from now on (ValueError for an unknown name)."""
        names = [c.name for c in self.config.cameras]
        if name not in names:
            raise ValueError(f"no camera {name!r} (cameras: {', '.join(names)})")
        self._cam_usable[names.index(name)] = not blocked

    def camera_blocked(self) -> dict[str, bool]:
        """Camera name -> blinded now."""
        cams = self.config.cameras
        return {c.name: not bool(u) for c, u in zip(cams, self._cam_usable, strict=True)}

    def frame_number_at(self, t_s: float) -> int:
        """The frame number of the capture at time ``t_s`` (wraps at 2**32)."""
        n = round(t_s * self.config.rate_hz) + self.config.first_frame_number
        return n % 2**32

    def cameras_seeing(self, point_m: np.ndarray, extra_occluders: Sequence[Occluder] = ()) -> int:
        """Number of cameras with an unobstructed view of ``point_m``."""
        points = np.asarray(point_m, dtype=float).reshape(1, 3)
        return int(self.cameras_seeing_points(points, extra_occluders)[0])

    def cameras_seeing_points(
        self, points_m: np.ndarray, extra_occluders: Sequence[Occluder] = ()
    ) -> np.ndarray:
        """Per row of the (n, 3) ``points_m``: the number of cameras with a clear view."""
        ray = points_m[:, None, :] - self._cam_pos[None, :, :]  # (n, c, 3)
        dist = np.linalg.norm(ray, axis=2)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos_angle = np.einsum("ncj,cj->nc", ray, self._cam_axis) / dist
        in_view = self._cam_usable & (dist > 0) & (dist <= self._cam_range)
        in_view &= cos_angle >= self._cam_cos_half_fov
        occluders = tuple(self.config.occluders) + tuple(extra_occluders)
        if occluders and in_view.any():
            body_i, cam_i = np.nonzero(in_view)
            p0, p1 = self._cam_pos[cam_i], points_m[body_i]
            blocked = np.zeros(len(body_i), dtype=bool)
            for occluder in occluders:
                blocked |= occluder.blocks_segments(p0, p1)
            in_view[body_i[blocked], cam_i[blocked]] = False
        return np.count_nonzero(in_view, axis=1)

    def _in_dropout(self, name: str, start_draw: float, rng: np.random.Generator) -> bool:
        """Advance ``name``'s dropout burst; ``start_draw`` ~ U(0, 1) may start a new one."""
        cfg = self.config
        left = self._burst_left.get(name, 0)
        if left > 0:
            self._burst_left[name] = left - 1
            return True
        if start_draw < cfg.dropout_start_prob:
            length = int(rng.integers(cfg.dropout_min_frames, cfg.dropout_max_frames + 1))
            self.burst_lengths[length] += 1
            self._burst_left[name] = length - 1
            return True
        return False

    def frame(
        self,
        t_s: float,
        bodies: Mapping[str, BodyPose],
        rng: np.random.Generator,
        extra_occluders: Sequence[Occluder] = (),
    ) -> ViconFrame:
        """Capture the true ``bodies`` at ``t_s``; ``extra_occluders`` e.g. other vehicles."""
        cfg = self.config
        visible: dict[str, ViconBodySample] = {}
        occluded: dict[str, str] = {}
        names = list(bodies)
        n = len(names)
        positions = np.array([bodies[k][0] for k in names], dtype=float).reshape(n, 3)
        angles = np.array([bodies[k][1] for k in names], dtype=float).reshape(n, 3)
        cameras = self.cameras_seeing_points(positions, extra_occluders).tolist()
        # Every draw is made for every body in every frame, so the random stream does not
        # depend on the camera geometry or on which bodies are visible.
        start_draws = rng.random(n).tolist()
        noisy_mm = (positions + rng.normal(0.0, cfg.pos_noise_std_m, (n, 3))) * 1000.0
        noisy_rad = angles + rng.normal(0.0, cfg.rot_noise_std_rad, (n, 3))
        if cfg.outlier_prob > 0:
            outlier = rng.random(n) < cfg.outlier_prob
            direction = rng.normal(size=(n, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            noisy_mm += (1000.0 * cfg.outlier_magnitude_m) * outlier[:, None] * direction
        noisy_rad = (noisy_rad + math.pi) % (2.0 * math.pi) - math.pi
        for i, name in enumerate(names):
            if self._in_dropout(name, start_draws[i], rng):
                occluded[name] = "dropout"
            elif cameras[i] < cfg.min_cameras:
                occluded[name] = "line_of_sight"
            else:
                pos_mm, rot = noisy_mm[i].tolist(), noisy_rad[i].tolist()
                visible[name] = ViconBodySample(tuple(pos_mm), tuple(rot), cameras[i])
        latency_s = float(rng.uniform(cfg.latency_min_s, cfg.latency_max_s))
        return ViconFrame(
            frame_number=self.frame_number_at(t_s),
            capture_time_s=float(t_s),
            publish_time_s=float(t_s) + latency_s,
            bodies=visible,
            occluded=occluded,
        )
