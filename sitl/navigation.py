"""A vehicle's navigation chain: sensor models from the truth into the onboard estimator.

The IMU and optical flow (``sitl.sensors``) sample the world's truth and feed the FC's
``OnboardEstimator`` (firmware) inside the fleet kernel (``sitl.fleet_physics``);
``Navigation`` owns the estimator and adds the vision fixes, either from
MAVLink (VISION_POSITION_ESTIMATE / ODOMETRY / ATT_POS_MOCAP from the ground station, inside
their envelopes: ``firmware_model.mavlink.envelope``) or, with
``internal_vision``, from an emulated mocap path (40 Hz, 3 mm, 10 ms late) for runs
without a ground station. Everything the FC knows of its own state comes out of
``estimate``.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np

from firmware_model.estimator import (
    EstimatorConfig,
    EstimatorHealth,
    OnboardEstimator,
    VisionOutcome,
)
from firmware_model.mavlink import dialect, ned_to_world, yaw_ned_to_heading_world
from sitl.fleet_physics import FleetPhysics
from sitl.sensors import (
    SensorConfig,
    VisionPose,
    initial_sensor_state,
    vision_pose_from_truth,
)

INTERNAL_VISION_RATE_HZ = 40.0
INTERNAL_VISION_LATENCY_S = 0.010


class NavEstimate(NamedTuple):
    """The FC's own state estimate, world frame (a tuple: cheap to make at 100 Hz per FC)."""

    x_m: float
    y_m: float
    z_m: float
    vx_mps: float
    vy_mps: float
    vz_mps: float
    heading_rad: float
    heading_rate_rps: float


class Navigation:
    """Sensors + estimator of one FC; the 200 Hz part runs in the fleet kernel."""

    def __init__(self, rng: np.random.Generator, internal_vision: bool = True) -> None:
        self.rng = rng
        self.internal_vision = internal_vision
        self.sensor_config = SensorConfig()
        self.estimator = OnboardEstimator(EstimatorConfig())
        self._pending: deque[VisionPose] = deque()
        self._next_vision_s = 0.0
        self.next_event_s = 0.0 if internal_vision else math.inf
        """Before this (less 1e-9 s), ``after_physics`` has nothing to do."""
        self.vision_messages = 0

    def attach(self, physics: FleetPhysics, index: int) -> None:
        """Run this vehicle's IMU, flow and estimator prediction in the fleet kernel."""
        physics.sensor_state[index] = initial_sensor_state(self.sensor_config, self.rng)
        physics.attach(index, self.estimator, self.rng)

    def reset(self, now_s: float) -> None:
        self.estimator.reset()
        self._pending.clear()
        self._next_vision_s = now_s
        if self.internal_vision:
            self.next_event_s = now_s

    def after_physics(self, t_s: float, body: np.ndarray, z_m: float) -> None:
        """The emulated mocap path, when enabled: a fix every 25 ms, 10 ms late."""
        if not self.internal_vision:
            return
        if t_s + 1e-9 >= self._next_vision_s:
            self._next_vision_s = t_s + 1.0 / INTERNAL_VISION_RATE_HZ
            self._pending.append(
                vision_pose_from_truth(
                    t_s, body, z_m, self.rng, latency_s=INTERNAL_VISION_LATENCY_S
                )
            )
        pending = self._pending
        while pending and pending[0].t_arrival_s <= t_s + 1e-9:
            pose = pending.popleft()
            self.estimator.update_vision(pose.t_meas_s, pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad)
        self.next_event_s = (
            min(self._next_vision_s, pending[0].t_arrival_s) if pending else self._next_vision_s
        )

    def on_vision_message(self, msg: dialect.MAVLink_message, now_s: float) -> str:
        """A mocap fix from the ground station (timestamps on the shared sim/mocap clock),
        its fields inside their envelope; "" once the estimator has it (accepted, gated or
        stale: its own counters), else why it could not take it."""
        kind = msg.get_type()
        if kind == "VISION_POSITION_ESTIMATE":
            north, east, down, yaw = msg.x, msg.y, msg.z, msg.yaw
            t_meas = msg.usec * 1e-6
        else:  # ODOMETRY (local NED/FRD: its envelope) or ATT_POS_MOCAP: attitude quaternion
            north, east, down = msg.x, msg.y, msg.z
            w, i, j, k = msg.q
            yaw = math.atan2(2.0 * (w * k + i * j), 1.0 - 2.0 * (j * j + k * k))
            t_meas = msg.time_usec * 1e-6
        x, y, z = ned_to_world(north, east, down)
        if not 0.0 <= now_s - t_meas <= 1.0:
            t_meas = now_s  # no shared time base: take it as fresh
        self.vision_messages += 1
        outcome = self.estimator.update_vision(
            t_meas, float(x), float(y), float(z), float(yaw_ned_to_heading_world(yaw))
        )
        return "no IMU sample yet" if outcome is VisionOutcome.INVALID else ""

    def estimate(self, now_s: float) -> NavEstimate:
        del now_s  # the estimate is at the last IMU sample (<= one tick old)
        return NavEstimate._make(self.estimator.estimate())

    def health(self, now_s: float) -> EstimatorHealth:
        return self.estimator.health(now_s)

    def health_bits(self, now_s: float) -> int:
        """FORMATION_ESTIMATOR_HEALTH bits (``health(now_s).bits``, cheaper)."""
        return self.estimator.health_bits(now_s)

    def fault(self, now_s: float) -> str:
        """Why the estimate must not be flown on ("" if it may): ``estimator.fault``."""
        return self.estimator.fault(now_s)
