"""The world side of an FC's navigation: its sensors in the fleet kernel, an emulated mocap.

The IMU and optical flow (``sitl.world.sensors``) sample the world's truth and feed the FC's
``OnboardEstimator`` inside the fleet kernel (``sitl.world.fleet_physics``):
:func:`attach_sensors` wires one vehicle's sensors and estimator into it. For runs without a
ground station, :class:`InternalVision` is a vision input wired into the FC
(``firmware_model.fc.hardware.VisionSensor``): the truth as a mocap fix every 25 ms
(40 Hz, 3 mm, 10 ms late).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from firmware_model.estimator import OnboardEstimator
from firmware_model.schedule import Anchor, Periodic
from sitl.world.fleet_physics import FleetPhysics
from sitl.world.sensors import (
    SensorConfig,
    VisionPose,
    initial_sensor_state,
    vision_pose_from_truth,
)
from sitl.world.vehicle import VehicleBody

INTERNAL_VISION_RATE_HZ = 40.0
INTERNAL_VISION_LATENCY_S = 0.010


def attach_sensors(
    physics: FleetPhysics,
    index: int,
    estimator: OnboardEstimator,
    rng: np.random.Generator,
    config: SensorConfig | None = None,
) -> None:
    """Run vehicle ``index``'s IMU, flow and estimator prediction in the fleet kernel; its
    sensor noise comes from ``rng``."""
    physics.sensor_state[index] = initial_sensor_state(config or SensorConfig(), rng)
    physics.attach(index, estimator, rng)


class InternalVision:
    """The emulated mocap path of one vehicle, wired into its FC (a ``VisionSensor``)."""

    def __init__(self, body: VehicleBody, rng: np.random.Generator) -> None:
        self.body = body
        self.rng = rng
        self._pending: deque[VisionPose] = deque()
        self._fixes = Periodic(rate_hz=INTERNAL_VISION_RATE_HZ, anchor=Anchor.FIRING)
        self.next_event_s = 0.0
        """Before this (less 1e-9 s), ``poll`` has nothing to do."""

    def reset(self, now_s: float) -> None:
        self._pending.clear()
        self._fixes.restart(now_s)
        self.next_event_s = now_s

    def poll(self, t_s: float) -> list[VisionPose]:
        """A fix every 25 ms, 10 ms late: the ones that arrived by ``t_s``."""
        pending = self._pending
        if self._fixes.due(t_s):
            body = self.body
            pending.append(
                vision_pose_from_truth(
                    t_s, body.state, body.z_m, self.rng, latency_s=INTERNAL_VISION_LATENCY_S
                )
            )
        arrived = []
        while pending and pending[0].t_arrival_s <= t_s + 1e-9:
            arrived.append(pending.popleft())
        next_fix_s = self._fixes.next_s
        self.next_event_s = min(next_fix_s, pending[0].t_arrival_s) if pending else next_fix_s
        return arrived
