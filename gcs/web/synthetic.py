"""Synthetic snapshots: N vehicles on the lab ellipse, for the view's benchmark and tests.

Pure: time in, snapshot out. Vehicle 1 leads on the 3 m x 2 m ellipse (clockwise, 0.5 m/s,
1.5 m up); the others follow in groups of four on lanes 0 / 0.5 m, 0.5 m apart in arc
(the lab's slots), every group of five lifted by 0.3 m so that 100 vehicles stay apart.
Broadcast counters advance at about 1.5 Hz per follower, so trigger flashes fire.
"""

from __future__ import annotations

import math
import time

from firmware_model.ellipse import Ellipse
from gcs.web.state import LinkView, Snapshot, VehicleView, pack_positions

LAB_ELLIPSE = Ellipse(0.0, 0.0, 3.0, 2.0, 0.0, 1.5)
LAP_S = 31.7


def synthetic_snapshot(
    t_s: float, n_vehicles: int = 5, wall: float | None = None, source_wall: float | None = None
) -> Snapshot:
    """The fleet at time ``t_s`` (module docstring)."""
    wall = time.time() if wall is None else wall
    vehicles = []
    w = -2.0 * math.pi / LAP_S
    for k in range(n_vehicles):
        sysid = k + 1
        group, role = divmod(k, 5)
        lane = 0.5 * ((role - 1) % 2) if role else 0.0
        slot = -0.5 * ((role + 1) // 2) if role else 0.0
        scale = 1.0 + lane / math.sqrt(6.0)
        th = math.pi / 2 + w * t_s - slot / 2.5  # behind = later on a clockwise lap
        x, y = 3.0 * scale * math.cos(th), 2.0 * scale * math.sin(th)
        heading = math.atan2(2.0 * math.cos(th) * w, -3.0 * math.sin(th) * w)
        triggers = int(1.5 * t_s + 0.37 * k) if role else 0
        vehicles.append(
            VehicleView(
                sysid=sysid,
                mode="MISSION",
                armed=True,
                airborne=True,
                link_ok=True,
                position_m=(x, y, 1.5 + 0.3 * group),
                heading_rad=heading,
                position_source="vicon",
                battery_pct=95.0 - 0.1 * t_s,
                battery_v=16.4,
                estimator_health=7,
                formation_state=2,
                path_error_m=0.02 * math.sin(0.3 * t_s + k),
                arc_error_m=0.05 * math.cos(0.2 * t_s + k),
                neighbour_error_m=0.01,
                trigger_count=triggers,
                broadcast_seq=triggers,
                links=(LinkView(k, 1, int(50 * t_s), int(0.5 * t_s), 0.01, 8.0),),
                heartbeat_age_s=0.2,
            )
        )
    vehicles_t = tuple(vehicles)
    pos, hdg = pack_positions(vehicles_t)
    return Snapshot(
        gcs_time_s=t_s,
        built_wall_s=wall,
        source_wall_s=wall if source_wall is None else source_wall,
        vehicles=vehicles_t,
        ellipse=LAB_ELLIPSE,
        ellipse_source="fitted",
        clock_source="synthetic",
        positions_m=pos,
        headings_rad=hdg,
    )


def lab_slots() -> dict[int, tuple[float, float]]:
    """(lane, slot) of the four followers (the lab scenario's)."""
    return {
        2: (0.0, -0.5),
        3: (0.5, -0.5),
        4: (0.0, -1.0),
        5: (0.5, -1.0),
    }
