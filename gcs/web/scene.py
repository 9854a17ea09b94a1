"""The 3D scene of the web view: hall, cameras, vehicles, trails, paths, slots, trigger flashes.

World frame = the Vicon frame (x east, y north, z up, metres), which is viser's default
(+z up). Static parts are added once; :meth:`FleetScene.update` pushes the moving parts
from one snapshot (the caller wraps it in ``server.atomic()``). Every vehicle shares one
batched mesh (one instanced draw call, one message per frame for all positions), the trails
one line-segment node and the flashes another, so the cost per frame does not grow with a
node per vehicle. viser skips assignments that do not change a value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import viser

from gcs.web.geometry import (
    ArcTable,
    ellipse_points,
    lane_scale,
    polyline_segments,
    slot_points,
)
from gcs.web.history import History
from gcs.web.state import EllipseView, Snapshot

LEADER_RGB = (230, 57, 70)
FOLLOWER_RGBS = ((29, 120, 240), (40, 170, 90), (250, 160, 20), (150, 80, 210))
PATH_RGB = (20, 20, 20)
MISSION_RGB = (90, 90, 200)
LANE_RGB = (150, 150, 150)
LEADER_TRAIL_RGB = (230, 57, 70)
CAMERA_RGB = (60, 60, 60)
CAMERA_BLOCKED_RGB = (220, 30, 30)
LINK_GOOD_RGB = (30, 180, 60)
LINK_FAIR_RGB = (240, 180, 0)
LINK_BAD_RGB = (220, 30, 30)
LINK_UNKNOWN_RGB = (130, 130, 130)
HIDDEN_SCALE = 0.0


@dataclass(frozen=True)
class CameraSpec:
    """One Vicon camera as drawn: name, position, aim (the lab's six by default)."""

    name: str
    position_m: tuple[float, float, float]
    look_at_m: tuple[float, float, float] = (0.0, 0.0, 0.5)


def lab_cameras(hall_x_m: float = 10.0, hall_y_m: float = 8.0, height_m: float = 3.0):
    """The six cameras of the lab set-up (docs/vicon_and_fitting.md): four corners and the
    middle of both long walls, aimed at (0, 0, 0.5)."""
    hx, hy = hall_x_m / 2.0, hall_y_m / 2.0
    spots = [(-hx, -hy), (0.0, -hy), (hx, -hy), (hx, hy), (0.0, hy), (-hx, hy)]
    return tuple(CameraSpec(f"cam{k}", (x, y, height_m)) for k, (x, y) in enumerate(spots, 1))


@dataclass(frozen=True)
class SceneConfig:
    """What the scene needs besides the snapshots."""

    hall_x_m: float = 10.0
    hall_y_m: float = 8.0
    hall_z_m: float = 3.0
    cameras: tuple[CameraSpec, ...] = field(default_factory=lab_cameras)
    slots: dict[int, tuple[float, float]] = field(default_factory=dict)
    """Follower sysid -> (lane s_d m, arc slot p m): lanes and formation slots."""
    listeners: dict[int, tuple[int, ...]] = field(default_factory=lambda: topology_listeners())
    """sysid -> sysids that listen to its broadcasts (for the trigger flashes)."""
    direction: int = -1
    """Direction of travel (-1 clockwise)."""
    flash_s: float = 0.35
    """How long a trigger flash stays (GCS seconds)."""
    trail_every: int = 3
    """Trails are pushed every n-th frame."""
    max_trails: int = 20
    """Followers with a trail (the first ones by sysid); the leader's path is always drawn."""
    labels_per_frame: int = 6
    """Labels moved per frame, round robin: every frame for small fleets, at
    ``rate * labels_per_frame / N`` for large ones (one message per label, about 0.2 ms of
    CPU each: 6 keeps 100 vehicles at 30 Hz near 15 % of a core)."""
    vehicle_scale: float = 1.0
    focus_m: tuple[float, float, float] = (0.0, 0.0, 1.2)
    """Where the initial camera looks: the path's centre, a little below flight height."""
    view_extent_m: float = 7.0
    """Size of what the initial camera frames (the lab ellipse, 6 m x 4 m, and its lanes);
    the camera's distance scales with it."""


def topology_listeners(topology="paper", leader_sysid: int = 1) -> dict[int, tuple[int, ...]]:
    """sysid -> the sysids that listen to its broadcasts, for a follower topology (a
    ``firmware_model.topology.Topology`` or the name of one; followers are sysids 2..)."""
    from firmware_model.topology import by_name

    topo = by_name(topology) if isinstance(topology, str) else topology
    out = {leader_sysid: tuple(i + 2 for i in range(topo.size) if topo.leader_weights[i] > 0)}
    for j in range(topo.size):
        out[j + 2] = tuple(i + 2 for i in topo.listeners(j))
    return out


def vehicle_rgb(sysid: int, leader_sysid: int = 1) -> tuple[int, int, int]:
    """Leader red; followers blue, green, orange, purple (repeating)."""
    if sysid == leader_sysid:
        return LEADER_RGB
    return FOLLOWER_RGBS[(sysid - 2) % len(FOLLOWER_RGBS)]


def link_rgb(loss_rate: float | None) -> tuple[int, int, int]:
    """Green below 2 % loss, amber below 10 %, red above; grey when unknown."""
    if loss_rate is None or not math.isfinite(loss_rate):
        return LINK_UNKNOWN_RGB
    if loss_rate < 0.02:
        return LINK_GOOD_RGB
    if loss_rate < 0.10:
        return LINK_FAIR_RGB
    return LINK_BAD_RGB


def heading_wxyz(heading_rad: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions of rotations about +z (NaN heading: identity)."""
    h = np.nan_to_num(np.asarray(heading_rad, dtype=float), nan=0.0)
    out = np.zeros((len(h), 4))
    out[:, 0] = np.cos(h / 2.0)
    out[:, 3] = np.sin(h / 2.0)
    return out


def _look_at_wxyz(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Orientation of a viser camera frustum (looks along local +z, +y down) at ``target``."""
    forward = target - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.array([0.0, 0.0, 1.0]))
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rot = np.column_stack([right, down, forward])
    return viser.transforms.SO3.from_matrix(rot).wxyz


def dart_mesh(length_m: float = 0.30) -> tuple[np.ndarray, np.ndarray]:
    """A flat arrowhead (vertices, faces) pointing along +x: the vehicle with its heading."""
    s = length_m
    v = np.array(
        [
            [0.6 * s, 0.0, 0.0],
            [-0.4 * s, 0.35 * s, 0.0],
            [-0.2 * s, 0.0, 0.0],
            [-0.4 * s, -0.35 * s, 0.0],
            [-0.1 * s, 0.0, 0.12 * s],
        ]
    )
    f = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [0, 2, 1], [0, 3, 2]])
    return v, f


class FleetScene:
    """Scene nodes and their per-frame update."""

    def __init__(self, server: viser.ViserServer, config: SceneConfig | None = None) -> None:
        self.server = server
        self.config = config if config is not None else SceneConfig()
        self.scene = server.scene
        self.frames = 0
        self._sysids: tuple[int, ...] = ()
        self._vehicles = None
        self._labels: dict[int, viser.LabelHandle] = {}
        self._label_text: dict[int, str] = {}
        self._label_cursor = 0
        self._camera_handles: dict[str, viser.CameraFrustumHandle] = {}
        self._blocked: set[str] = set()
        self._flashes: list[tuple[float, int, tuple[int, ...]]] = []
        self._ellipse_key: tuple | None = None
        self._arc_table: ArcTable | None = None
        self._build_static()
        self._trails = self.scene.add_line_segments(
            "/trails", np.zeros((1, 2, 3)), (200, 200, 200), thickness=0.025, visible=False
        )
        self._leader_trail = self.scene.add_line_segments(
            "/leader_path", np.zeros((1, 2, 3)), LEADER_TRAIL_RGB, thickness=0.03, visible=False
        )
        self._flash_lines = self.scene.add_line_segments(
            "/trigger_links", np.zeros((1, 2, 3)), LINK_UNKNOWN_RGB, thickness=0.03, visible=False
        )
        self._path = self.scene.add_line_segments(
            "/ellipse", np.zeros((1, 2, 3)), PATH_RGB, thickness=0.02, visible=False
        )
        self._lanes = self.scene.add_line_segments(
            "/lanes", np.zeros((1, 2, 3)), LANE_RGB, thickness=0.01, visible=False
        )
        self._slots = None
        self._slot_ids: tuple[int, ...] = ()

    # ------------------------------------------------------------------ static

    def _build_static(self) -> None:
        cfg = self.config
        sc = self.scene
        sc.set_up_direction("+z")
        sc.add_grid(
            "/hall/floor",
            width=cfg.hall_x_m,
            height=cfg.hall_y_m,
            cell_size=0.5,
            section_size=1.0,
            plane_color=(245, 245, 240),
            plane_opacity=1.0,
            shadow_opacity=0.0,
        )
        hx, hy, hz = cfg.hall_x_m / 2, cfg.hall_y_m / 2, cfg.hall_z_m
        corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        segs = []
        for k in range(4):
            (x0, y0), (x1, y1) = corners[k], corners[(k + 1) % 4]
            segs += [[(x0, y0, 0), (x1, y1, 0)], [(x0, y0, hz), (x1, y1, hz)]]
            segs.append([(x0, y0, 0), (x0, y0, hz)])
        sc.add_line_segments("/hall/bounds", np.array(segs, float), (120, 120, 140), thickness=0.01)
        for cam in cfg.cameras:
            pos = np.array(cam.position_m, float)
            self._camera_handles[cam.name] = sc.add_camera_frustum(
                f"/cameras/{cam.name}",
                fov=math.radians(60.0),
                aspect=1.25,
                scale=0.25,
                color=CAMERA_RGB,
                wxyz=_look_at_wxyz(pos, np.array(cam.look_at_m, float)),
                position=pos,
            )
            sc.add_label(
                f"/cameras/{cam.name}_label",
                cam.name,
                position=(pos[0], pos[1], pos[2] + 0.25),
                font_screen_scale=0.8,
            )

    def set_camera_blocked(self, name: str, blocked: bool) -> None:
        """Draw camera ``name`` red while it is occluded (SITL control)."""
        handle = self._camera_handles.get(name)
        if handle is None:
            return
        handle.color = CAMERA_BLOCKED_RGB if blocked else CAMERA_RGB
        (self._blocked.add if blocked else self._blocked.discard)(name)

    # ------------------------------------------------------------------ vehicles

    def _rebuild_vehicles(self, snap: Snapshot) -> None:
        """A new set of vehicles: one batched mesh for all of them, one label each."""
        sysids = tuple(v.sysid for v in snap.vehicles)
        n = len(sysids)
        if self._vehicles is not None:
            self._vehicles.remove()
        for sysid in [s for s in self._labels if s not in sysids]:
            self._labels.pop(sysid).remove()
            self._label_text.pop(sysid, None)
        self._sysids = sysids
        if n == 0:
            self._vehicles = None
            return
        vertices, faces = dart_mesh(0.5 * self.config.vehicle_scale)
        colors = np.array([vehicle_rgb(s, snap.leader_sysid) for s in sysids], dtype=np.uint8)
        self._vehicles = self.scene.add_batched_meshes_simple(
            "/vehicles",
            vertices,
            faces,
            batched_wxyzs=heading_wxyz(np.zeros(n)),
            batched_positions=np.zeros((n, 3)),
            batched_scales=np.zeros(n),
            batched_colors=colors,
            side="double",
            flat_shading=True,
            cast_shadow=False,
            receive_shadow=False,
            lod="off",
        )
        for s in sysids:
            if s not in self._labels:
                self._labels[s] = self.scene.add_label(
                    f"/labels/v{s}", str(s), position=(0.0, 0.0, -10.0), anchor="bottom-center"
                )

    def _update_vehicles(self, snap: Snapshot) -> None:
        if tuple(v.sysid for v in snap.vehicles) != self._sysids:
            self._rebuild_vehicles(snap)
        if self._vehicles is None:
            return
        pos = snap.positions_m
        known = np.all(np.isfinite(pos), axis=1)
        shown = np.where(known[:, None], pos, 0.0)
        self._vehicles.batched_positions = shown
        self._vehicles.batched_wxyzs = heading_wxyz(snap.headings_rad)
        self._vehicles.batched_scales = np.where(known, 1.0, HIDDEN_SCALE)
        n = len(snap.vehicles)
        budget = min(n, self.config.labels_per_frame)
        start = self._label_cursor % n
        self._label_cursor = start + budget
        for k in range(start, start + budget):
            i = k % n
            v = snap.vehicles[i]
            label = self._labels[v.sysid]
            text = _label_text(v, snap.leader_sysid)
            if self._label_text.get(v.sysid) != text:
                label.text = text
                self._label_text[v.sysid] = text
            if known[i]:
                label.position = (shown[i, 0], shown[i, 1], shown[i, 2] + 0.18)
            if label.visible != bool(known[i]):
                label.visible = bool(known[i])

    # ------------------------------------------------------------------ paths

    def _update_paths(self, snap: Snapshot) -> None:
        e = snap.ellipse
        if e is None:
            self._path.visible = False
            self._lanes.visible = False
            return
        key = (e.cx_m, e.cy_m, e.a_m, e.b_m, e.phi_rad, e.cz_m, e.source)
        if key != self._ellipse_key:
            self._ellipse_key = key
            self._arc_table = ArcTable(e.a_m, e.b_m)
            pts = ellipse_points(e.cx_m, e.cy_m, e.a_m, e.b_m, e.phi_rad, e.cz_m)
            self._path.points = polyline_segments(pts)
            rgb = PATH_RGB if e.source != "mission" else MISSION_RGB
            self._path.colors = np.array(rgb, dtype=np.uint8)
            self._path.visible = True
            lanes = sorted({lane for lane, _ in self.config.slots.values() if lane != 0.0})
            if lanes:
                segs = [
                    polyline_segments(
                        ellipse_points(
                            e.cx_m,
                            e.cy_m,
                            e.a_m,
                            e.b_m,
                            e.phi_rad,
                            e.cz_m,
                            lane_scale(e.a_m, e.b_m, lane),
                        )
                    )
                    for lane in lanes
                ]
                self._lanes.points = np.concatenate(segs)
                self._lanes.visible = True
        self._update_slots(snap, e)

    def _update_slots(self, snap: Snapshot, e: EllipseView) -> None:
        leader = snap.vehicle(snap.leader_sysid)
        slots = {s: v for s, v in self.config.slots.items() if snap.vehicle(s) is not None}
        if leader is None or leader.position_m is None or not slots:
            if self._slots is not None:
                self._slots.visible = False
            return
        where = slot_points(e, leader.position_m[:2], slots, self.config.direction, self._arc_table)
        ids = tuple(sorted(where))
        pts = np.array([where[s] for s in ids])
        if self._slots is None or ids != self._slot_ids:
            if self._slots is not None:
                self._slots.remove()
            ring_v, ring_f = _ring_mesh(0.12)
            self._slots = self.scene.add_batched_meshes_simple(
                "/slots",
                ring_v,
                ring_f,
                batched_wxyzs=heading_wxyz(np.zeros(len(ids))),
                batched_positions=pts,
                batched_colors=np.array([vehicle_rgb(s, snap.leader_sysid) for s in ids]),
                opacity=0.6,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
                lod="off",
            )
            self._slot_ids = ids
        self._slots.batched_positions = pts
        self._slots.visible = True

    # ------------------------------------------------------------------ trails, flashes

    def _update_trails(self, snap: Snapshot, history: History) -> None:
        segs, cols = [], []
        followers = [v for v in snap.vehicles if v.sysid != snap.leader_sysid]
        for v in followers[: self.config.max_trails]:
            pts = history.trail_points(v.sysid)
            if len(pts) >= 2:
                segs.append(polyline_segments(pts))
                rgb = np.array(vehicle_rgb(v.sysid, snap.leader_sysid), dtype=np.uint8)
                cols.append(np.broadcast_to(rgb, (len(pts) - 1, 2, 3)))
        if segs:
            self._trails.points = np.concatenate(segs)
            self._trails.colors = np.concatenate(cols)
            self._trails.visible = True
        leader = history.trail_points(snap.leader_sysid)
        if len(leader) >= 2:
            self._leader_trail.points = polyline_segments(leader)
            self._leader_trail.visible = True

    def _update_flashes(self, snap: Snapshot, fired: list[int]) -> None:
        now = snap.gcs_time_s
        cfg = self.config
        changed = bool(fired)
        for sysid in fired:
            self._flashes.append((now, sysid, cfg.listeners.get(sysid, ())))
        alive = [f for f in self._flashes if now - f[0] <= cfg.flash_s and now >= f[0]]
        changed |= len(alive) != len(self._flashes)
        self._flashes = alive
        if not changed:
            return
        segs, cols = [], []
        for _, src, heard_by in alive:
            a = snap.vehicle(src)
            if a is None or a.position_m is None:
                continue
            for dst in heard_by:
                b = snap.vehicle(dst)
                if b is None or b.position_m is None:
                    continue
                segs.append([a.position_m, b.position_m])
                rgb = link_rgb(b.worst_loss_rate)
                cols.append([rgb, rgb])
        if segs:
            self._flash_lines.points = np.array(segs, dtype=float)
            self._flash_lines.colors = np.array(cols, dtype=np.uint8)
            self._flash_lines.visible = True
        else:
            self._flash_lines.visible = False

    # ------------------------------------------------------------------ frame

    def update(self, snap: Snapshot, history: History, fired: list[int]) -> None:
        """Push one frame (call inside ``server.atomic()``)."""
        self._update_vehicles(snap)
        self._update_paths(snap)
        self._update_flashes(snap, fired)
        if self.frames % self.config.trail_every == 0:
            self._update_trails(snap, history)
        self.frames += 1

    @property
    def vehicle_count(self) -> int:
        return len(self._sysids)


def _label_text(v, leader_sysid: int) -> str:
    role = "leader" if v.sysid == leader_sysid else f"F{v.sysid - 1}"
    return f"{v.sysid} {role}"


def _ring_mesh(radius_m: float, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A flat annulus (vertices, faces) in the xy plane: a formation slot marker."""
    a = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    inner, outer = 0.7 * radius_m, radius_m
    v = np.concatenate(
        [
            np.column_stack([inner * np.cos(a), inner * np.sin(a), np.zeros(segments)]),
            np.column_stack([outer * np.cos(a), outer * np.sin(a), np.zeros(segments)]),
        ]
    )
    f = []
    for k in range(segments):
        k1 = (k + 1) % segments
        f += [[k, segments + k, segments + k1], [k, segments + k1, k1]]
    return v, np.array(f)
