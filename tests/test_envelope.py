"""Inbound envelopes (firmware_model.mavlink.envelope): one range rule per message and command."""

from __future__ import annotations

import math

import pytest

from firmware_model.geometry import MAX_SEMI_AXIS_M, MIN_SEMI_AXIS_M, make_path
from firmware_model.mavlink import dialect
from firmware_model.mavlink.envelope import (
    COMMAND_ENVELOPES,
    MESSAGE_ENVELOPES,
    Range,
    check_command,
    check_message,
)

D = dialect


def ellipse(cx=0.0, cy=0.0, a=3.0, b=2.0, rot=0.0) -> D.MAVLink_message:
    return D.MAVLink_formation_ellipse_message(0, 1, 3, 1, cx, cy, 1.5, a, b, rot, 0.0, 6.0, 9, 1)


def neighbour(**changes: float) -> D.MAVLink_message:
    fields = dict(
        time_usec=1_000_000, seq=1, x=1.0, y=2.0, vx=0.5, vy=0.0, turn_rate=0.1, speed_cmd=0.5,
        arc=3.0, trigger_count=1, predictor=1, slot=-0.5, reference_arc=math.nan,
    )  # fmt: skip
    fields.update(changes)
    return D.MAVLink_formation_neighbour_state_message(**fields)


def vision(x=1.0, y=2.0, z=-1.5, yaw=0.3) -> D.MAVLink_message:
    return D.MAVLink_vision_position_estimate_message(1, x, y, z, 0.0, 0.0, yaw)


def test_range_admits_finite_bounds_integers_choices_and_named_nan() -> None:
    r = Range(-1.0, 1.0)
    assert r.admits(0.5) and r.admits(-1.0) and r.admits(1.0)
    assert not any(r.admits(v) for v in (1.0001, math.nan, math.inf, -math.inf, 3.4e38))
    assert Range(0, 10, nan_ok=True).admits(math.nan)
    assert not Range(0, 10, integer=True).admits(2.5)
    assert Range(0, 10, integer=True).admits(7.0)
    two = Range(0, 1, integer=True, choices=frozenset({0, 1}))
    assert two.admits(1) and not two.admits(0.5) and not two.admits(2)


def test_every_envelope_field_exists_in_its_message() -> None:
    for name, rules in MESSAGE_ENVELOPES.items():
        msgtype = next(t for t in D.mavlink_map.values() if t.msgname == name)
        assert set(rules) <= set(msgtype.fieldnames), name
    for command in COMMAND_ENVELOPES:
        assert command in D.enums["MAV_CMD"]
        assert set(COMMAND_ENVELOPES[command]) <= set(range(1, 8))


def test_ellipse_envelope_is_the_path_models_limits() -> None:
    assert check_message(ellipse()) is None
    assert check_message(ellipse(a=2.0, b=3.0)) is None  # a < b is legal
    for bad, field in (
        (ellipse(cx=3.4e38), "center_x"),
        (ellipse(cy=-1e5), "center_y"),
        (ellipse(a=3.4e38), "semi_major"),
        (ellipse(b=0.0), "semi_minor"),
        (ellipse(b=-2.0), "semi_minor"),
        (ellipse(a=math.nan), "semi_major"),
        (ellipse(rot=math.inf), "rotation"),
        (ellipse(rot=7.0), "rotation"),
    ):
        violation = check_message(bad)
        assert violation is not None and violation.cause == f"FORMATION_ELLIPSE.{field}"
    # whatever passes the envelope is a path the model builds
    for a in (MIN_SEMI_AXIS_M, MAX_SEMI_AXIS_M):
        make_path(1e4, -1e4, a, MAX_SEMI_AXIS_M, 6.2, -1)
    with pytest.raises(ValueError, match="semi-axes"):
        make_path(0.0, 0.0, 1e4, 1e-200, 0.0, -1)  # (this overflowed before the limits)


def test_neighbour_envelope() -> None:
    assert check_message(neighbour()) is None
    assert check_message(neighbour(arc=math.nan, reference_arc=4.0)) is None
    for field, value in (
        ("slot", math.nan),
        ("slot", 2e4),
        ("x", 3e38),
        ("vy", math.inf),
        ("turn_rate", -1e4),
        ("predictor", 7),
        ("arc", math.inf),
    ):
        violation = check_message(neighbour(**{field: value}))
        assert violation is not None and violation.cause == f"FORMATION_NEIGHBOUR_STATE.{field}"
        assert field in violation.detail


def test_vision_envelopes() -> None:
    assert check_message(vision()) is None
    assert check_message(vision(x=3e38)).cause == "VISION_POSITION_ESTIMATE.x"
    assert check_message(vision(yaw=math.inf)).cause == "VISION_POSITION_ESTIMATE.yaw"
    odometry = D.MAVLink_odometry_message(
        1, D.MAV_FRAME_BODY_FRD, D.MAV_FRAME_BODY_FRD, 0, 0, 0, [1, 0, 0, 0],
        0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21,
    )  # fmt: skip
    assert check_message(odometry).cause == "ODOMETRY.frame_id"
    mocap = D.MAVLink_att_pos_mocap_message(1, [1.0, 0.0, math.nan, 0.0], 0.0, 0.0, 0.0)
    assert check_message(mocap).cause == "ATT_POS_MOCAP.q"
    stream = D.MAVLink_request_data_stream_message(1, 1, 0, 10, 2)
    assert check_message(stream).cause == "REQUEST_DATA_STREAM.start_stop"


def test_command_envelopes() -> None:
    get = D.MAV_CMD_GET_MESSAGE_INTERVAL
    assert check_command(get, (33.0, 0, 0, 0, 0, 0, 0)) is None
    for value in (-1.0, 65536.0, 1e30, math.nan, 2.5):
        violation = check_command(get, (value, 0, 0, 0, 0, 0, 0))
        assert violation is not None and violation.cause == "GET_MESSAGE_INTERVAL.param1"
    interval = D.MAV_CMD_SET_MESSAGE_INTERVAL
    assert check_command(interval, (30.0, 2.0**31, 0, 0, 0, 0, 0)).cause == (
        "SET_MESSAGE_INTERVAL.param2"
    )
    assert check_command(interval, (30.0, -1.0, 0, 0, 0, 0, 0)) is None
    takeoff = D.MAV_CMD_NAV_TAKEOFF
    assert check_command(takeoff, (0, 0, 0, 0, 0, 0, math.nan)) is None  # NaN: the default
    assert check_command(takeoff, (0, 0, 0, 0, 0, 0, 1e30)).cause == "NAV_TAKEOFF.param7"
    assert check_command(D.MAV_CMD_COMPONENT_ARM_DISARM, (0.5, 0, 0, 0, 0, 0, 0)) is not None
    assert check_command(D.MAV_CMD_NAV_LAND, (math.inf,) * 7) is None  # reads no parameter
