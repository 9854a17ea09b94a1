"""The SITL's Vicon set-up: the emulator's configuration from the scenario, the fleet's truth.

Glue between the scenario and the world on one side and the mocap emulation
(``sitl.mocap``, which knows neither) on the other.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol

from sitl.mocap.stream import truth_pose
from sitl.mocap.vicon import BodyPose, ViconCamera, ViconConfig, default_cameras
from sitl.scenario import ViconSpec
from sitl.world.vehicle import VehicleBody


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


class _Unit(Protocol):
    @property
    def sysid(self) -> int: ...

    @property
    def body(self) -> VehicleBody: ...


def fleet_poses(units: Iterable[_Unit], name_format: str = "fc{sysid}") -> dict[str, BodyPose]:
    """True poses of the SITL's vehicles (``fleet.units``), named ``fc1``.. by system id."""
    return {name_format.format(sysid=u.sysid): truth_pose(*u.body.true_pose()) for u in units}
