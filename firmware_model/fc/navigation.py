"""The FC's navigation: its onboard estimator and the vision fixes that reach it.

The IMU and optical flow feed the estimator at 200 Hz inside the SITL's compiled fleet
kernel (on the estimator's own arrays); this class adds the vision fixes, either from
MAVLink (VISION_POSITION_ESTIMATE / ODOMETRY / ATT_POS_MOCAP from the ground station, inside
their envelopes: ``firmware_model.mavlink.envelope``) or from a :class:`VisionSensor` wired
into the FC (the SITL's emulated mocap path, for runs without a ground station).
Everything the FC knows of its own state comes out of :meth:`Navigation.estimate`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from firmware_model.estimator import EstimatorHealth, OnboardEstimator, VisionOutcome
from firmware_model.fc.hardware import VisionSensor
from firmware_model.mavlink import Message, ned_to_world, yaw_ned_to_heading_world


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
    """One FC's estimator and its vision inputs."""

    def __init__(self, estimator: OnboardEstimator, vision: VisionSensor | None = None) -> None:
        self.estimator = estimator
        self.vision = vision
        self.vision_messages = 0

    @property
    def next_event_s(self) -> float:
        """Before this (less 1e-9 s), :meth:`poll_vision` has nothing to do."""
        return self.vision.next_event_s if self.vision is not None else math.inf

    def reset(self, now_s: float) -> None:
        """Restart the estimator (and the wired vision input) at ``now_s``."""
        self.estimator.reset()
        if self.vision is not None:
            self.vision.reset(now_s)

    def poll_vision(self, t_s: float) -> None:
        """The wired vision input's fixes that arrived by ``t_s``, into the estimator."""
        if self.vision is None:
            return
        update = self.estimator.update_vision
        for fix in self.vision.poll(t_s):
            update(fix.t_meas_s, fix.x_m, fix.y_m, fix.z_m, fix.yaw_rad)

    def on_vision_message(self, msg: Message, now_s: float) -> str:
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

    def set_max_dead_reckoning(self, seconds: float) -> None:
        """FS_VIS_TIMEOUT: dead reckoning without vision longer than this is DIVERGED."""
        self.estimator.set_max_dead_reckoning(seconds)
