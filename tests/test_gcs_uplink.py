"""The uplink streams (gcs.uplink) without sockets: packet contents, flags, degenerate input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect
from gcs.ellipse_fit import SlidingEllipseFitter
from gcs.tracking import PoseTracker
from gcs.uplink import (
    FIT_VALID,
    FROM_MISSION,
    MOCAP_STALE,
    SHORT_ARC,
    EllipseUplink,
    PoseForwarder,
    euler_xyz_to_ned_rpy,
    flag_names,
)

MISSION = Ellipse(0.0, 0.0, 3.0, 2.0, 0.0, 1.5)
TARGETS = (1, 2, 3, 4, 5)


class Outbox:
    """A send_to that records what it is given; vehicles in ``missing`` are unreachable."""

    def __init__(self, missing: tuple[int, ...] = ()) -> None:
        self.sent: list[tuple[int, dialect.MAVLink_message]] = []
        self.missing = missing

    def __call__(self, sysid: int, msg: dialect.MAVLink_message) -> bool:
        if sysid in self.missing:
            return False
        self.sent.append((sysid, msg))
        return True


def ellipse_point(t_s: float, lap_s: float = 31.7) -> np.ndarray:
    th = math.pi / 2 - 2 * math.pi * t_s / lap_s
    return np.array([3.0 * math.cos(th), 2.0 * math.sin(th), 1.5])


def _cycle(up: EllipseUplink, now: float, seen: float | None, out: Outbox) -> dict:
    up.publish(now, seen, out, now)
    up.maybe_fit(now)
    return up.last_sent or {}


@pytest.mark.parametrize(
    ("euler", "note"),
    [((0.0, 0.0, 0.3), "level"), ((0.1, -0.2, 2.5), "tilted"), ((-0.3, 0.25, -2.9), "other")],
)
def test_vicon_attitude_to_ned_roll_pitch_yaw(euler: tuple[float, ...], note: str) -> None:
    r_enu_flu = Rotation.from_euler("XYZ", euler).as_matrix()  # R = Rx Ry Rz (Vicon)
    t = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    r_ned_frd = t @ r_enu_flu @ np.diag([1.0, -1.0, -1.0])
    yaw, pitch, roll = Rotation.from_matrix(r_ned_frd).as_euler("ZYX")
    assert euler_xyz_to_ned_rpy(euler) == pytest.approx((roll, pitch, yaw), abs=1e-9), note
    if note == "level":
        assert euler_xyz_to_ned_rpy(euler)[2] == pytest.approx(math.pi / 2 - 0.3)


def test_mission_until_a_good_fit_then_fit_valid() -> None:
    fitter = SlidingEllipseFitter(mission=MISSION)
    up = EllipseUplink(fitter, TARGETS, fit_cpu_share=1.0)
    out = Outbox(missing=(5,))
    first = _cycle(up, 0.0, None, out)
    assert first["flags"] == FROM_MISSION | MOCAP_STALE  # no leader seen yet
    assert (first["center_x"], first["semi_major"], first["center_z"]) == (0.0, 3.0, 1.5)
    assert math.isnan(first["fit_rms"])
    assert [s for s, _ in out.sent] == [1, 2, 3, 4] and up.stats.no_address[5] == 1
    msgs = [m for _, m in out.sent]
    assert {m.seq for m in msgs} == {1} and [m.target_system for m in msgs] == [1, 2, 3, 4]
    flags = []
    for k in range(1, 20 * 40):  # 40 s at 20 Hz, the leader sampled at 120 Hz
        now = k / 20
        for j in range(6):
            t = now - (5 - j) / 120
            fitter.add(t, ellipse_point(t))
        flags.append(_cycle(up, now, now, out)["flags"])
    first_valid = flags.index(next(f for f in flags if f & FIT_VALID))
    assert all(f == FROM_MISSION for f in flags[:first_valid])
    assert all(f & FIT_VALID and not f & FROM_MISSION for f in flags[first_valid:])
    assert any(f & SHORT_ARC for f in flags) and not flags[-1] & SHORT_ARC
    last = up.last_sent
    assert last is not None
    assert last["center_x"] == pytest.approx(0.0, abs=1e-6)
    assert last["semi_major"] == pytest.approx(3.0, abs=1e-6)
    assert last["semi_minor"] == pytest.approx(2.0, abs=1e-6)
    assert last["arc_coverage"] == pytest.approx(2 * math.pi, abs=0.05)
    # time_usec: the newest leader pose the published fit used (at the previous cycle,
    # decimated to 30 Hz)
    previous_cycle_s = last["gcs_time_s"] - 0.05
    assert previous_cycle_s - 1 / 30 - 1e-6 <= last["time_usec"] * 1e-6 <= previous_cycle_s
    assert flag_names(last["flags"]) == "FIT_VALID"


@pytest.mark.parametrize(
    ("points", "reason"),
    [
        ([(0.0, 0.0, 1.0)] * 3, "too_few_points"),
        ([(0.001 * (k % 3), 0.0, 1.0) for k in range(100)], "frozen"),
        ([(0.02 * k, 0.01 * k, 1.0) for k in range(100)], "collinear"),
    ],
)
def test_degenerate_leader_tracks_never_make_a_garbage_packet(
    points: list[tuple[float, float, float]], reason: str
) -> None:
    fitter = SlidingEllipseFitter(mission=MISSION)
    up = EllipseUplink(fitter, TARGETS)
    assert not fitter.add(0.0, np.array([math.nan, 0.0, 1.0]))  # NaN never enters the window
    for k, p in enumerate(points):
        fitter.add(k / 30, np.array(p))
    now = len(points) / 30
    v = _cycle(up, now, now, Outbox())
    assert fitter.reason_counts[reason] == 1 and fitter.rejected_points["non_finite"] == 1
    v = _cycle(up, now + 0.05, now, Outbox())
    assert v["flags"] == FROM_MISSION
    assert (v["center_x"], v["center_y"], v["semi_major"], v["semi_minor"]) == (0, 0, 3, 2)


def test_vanishing_leader_keeps_the_last_good_fit_and_counts_why() -> None:
    fitter = SlidingEllipseFitter(mission=MISSION)
    up = EllipseUplink(fitter, TARGETS, leader_stale_s=0.5, fit_cpu_share=1.0)
    for k in range(35 * 30):
        fitter.add(k / 30, ellipse_point(k / 30))
    good = _cycle(up, 35.0, 35.0, Outbox())
    good = _cycle(up, 35.05, 35.0, Outbox())
    assert good["flags"] == FIT_VALID
    later = [_cycle(up, 35.0 + k / 20, 35.0, Outbox()) for k in range(2, 800)]  # 40 s
    keys = ("center_x", "center_y", "center_z", "semi_major", "semi_minor", "rotation")
    # The window still fits while its newest point is < 1 s old; then the last good fit is
    # repeated unchanged.
    frozen = [v for v in later if v["gcs_time_s"] > 35.0 + 1.0 + 0.05 + 1e-9]
    assert all(v[k] == frozen[0][k] for v in frozen for k in keys)
    assert all(abs(frozen[0][k] - good[k]) < 1e-3 for k in keys)
    assert all(v["flags"] & FIT_VALID for v in later)
    assert all(v["flags"] & MOCAP_STALE for v in later[10:])
    assert fitter.reason_counts["stale"] > 0 and fitter.reason_counts["window_empty"] > 0


def test_the_leader_can_be_kept_on_the_mission_ellipse() -> None:
    fitter = SlidingEllipseFitter(mission=MISSION)
    up = EllipseUplink(fitter, TARGETS, fit_cpu_share=1.0, mission_to=(1,))
    for k in range(35 * 30):
        fitter.add(k / 30, ellipse_point(k / 30) + np.array([0.1, 0.0, 0.0]))  # shifted 10 cm
    _cycle(up, 35.0, 35.0, Outbox())
    out = Outbox()
    up.publish(35.05, 35.0, out, 0.0)
    by = {s: m for s, m in out.sent}
    assert by[1].flags == FROM_MISSION and by[1].center_x == 0.0 and math.isnan(by[1].fit_rms)
    for s in (2, 3, 4, 5):
        assert by[s].flags == FIT_VALID and by[s].center_x == pytest.approx(0.1, abs=1e-3)
    assert {m.seq for m in by.values()} == {up.seq}


def test_no_mission_and_no_fit_sends_nothing() -> None:
    up = EllipseUplink(SlidingEllipseFitter(), TARGETS)
    out = Outbox()
    assert up.publish(0.0, None, out, 0.0) == 0 and not out.sent
    assert up.stats.no_ellipse == 1 and up.seq == 0


def test_fits_are_rationed_to_the_cpu_share() -> None:
    readings = iter([0.0, 0.004, 0.010, 0.016, 0.020])  # perf_counter before/after each fit
    up = EllipseUplink(
        SlidingEllipseFitter(mission=MISSION),
        TARGETS,
        fit_cpu_share=0.25,
        perf=lambda: next(readings),
    )
    # A 4 ms fit at a 25 % share may run again only 16 ms after it started.
    assert [up.maybe_fit(k * 0.05) for k in range(3)] == [True, False, True]
    assert up.stats.fits == 2 and up.stats.fits_deferred == 1
    with pytest.raises(ValueError, match="fit_cpu_share"):
        EllipseUplink(SlidingEllipseFitter(), TARGETS, fit_cpu_share=0.0)


def test_pose_message_is_the_fused_track_in_ned() -> None:
    trackers = {2: PoseTracker()}
    fwd = PoseForwarder(lambda: trackers)
    heading = 0.4
    for k in range(60):  # moving east at 1 m/s, 120 Hz
        t = k / 120
        trackers[2].update(t, np.array([1.0 + t, 2.0, 1.2]), heading)
    fwd.note_attitude(2, (0.0, 0.0, heading))
    out = Outbox()
    now = 59 / 120
    assert fwd.forward(now, (1, 2), out) == 1
    assert fwd.stats.unhealthy[1] == 1  # no track for vehicle 1
    ((sysid, msg),) = out.sent
    assert sysid == 2 and msg.get_type() == "VISION_POSITION_ESTIMATE"
    assert msg.usec == round(now * 1e6)
    assert (msg.x, msg.y, msg.z) == pytest.approx((2.0, 1.0 + now, -1.2), abs=1e-4)
    assert msg.yaw == pytest.approx(math.pi / 2 - heading, abs=1e-3)
    assert (msg.roll, msg.pitch) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert math.isnan(msg.covariance[0]) and msg.reset_counter == 0
    assert fwd.forward(now + 1.0, (2,), out) == 0  # the track is stale: nothing is sent
