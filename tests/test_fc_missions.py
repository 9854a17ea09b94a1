"""FC mission protocol: upload/download, every rejection, clear, current, persistence."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_model import mission as fm
from firmware_model.fc.flash import MissionFlash
from firmware_model.mavlink import dialect
from firmware_model.mission import MissionItem, validate_item, validate_mission
from formation_sitl.testing.endpoint import FcStack, Gcs, booted, make_fc, of_type, status_texts
from sitl.runtime.flash_files import FileFlash, mission_file

MISSION = dialect.MAV_MISSION_TYPE_MISSION


def formation_mission() -> list[MissionItem]:
    return [
        fm.takeoff_item(0, 1.5),
        fm.slot_item(1, 0.5, -2.0, -1, 1),
        fm.orbit_item(2, 1.0, -0.5, 3.0, 2.0, 0.25, 0.75, 1.5),  # float32-exact
        fm.land_item(3),
    ]


def upload(gcs: Gcs, items: list[MissionItem], mission_type: int = MISSION) -> list:
    """Answer every MISSION_REQUEST_INT like a GCS; return all received messages."""
    sysid = gcs.fc.sysid
    received = gcs.send(dialect.MAVLink_mission_count_message(sysid, 1, len(items), mission_type))
    log = list(received)
    for _ in range(len(items) + 5):
        requests = of_type(received, "MISSION_REQUEST_INT")
        if not requests:
            break
        seq = requests[-1].seq
        received = gcs.send(items[seq].to_message(sysid, 1))
        log += received
    return log


def final_ack(messages: list) -> int:
    (ack,) = of_type(messages, "MISSION_ACK")
    return ack.type


def download(gcs: Gcs, mission_type: int = MISSION) -> list[MissionItem]:
    sysid = gcs.fc.sysid
    (count,) = of_type(
        gcs.send(dialect.MAVLink_mission_request_list_message(sysid, 1, mission_type)),
        "MISSION_COUNT",
    )
    items = []
    for seq in range(count.count):
        (item,) = of_type(
            gcs.send(dialect.MAVLink_mission_request_int_message(sysid, 1, seq, mission_type)),
            "MISSION_ITEM_INT",
        )
        items.append(MissionItem.from_message(item))
    gcs.send(dialect.MAVLink_mission_ack_message(sysid, 1, 0, mission_type))
    return items


def same(a: list[MissionItem], b: list[MissionItem] | tuple[MissionItem, ...]) -> bool:
    return [x.to_dict() for x in a] == [y.to_dict() for y in b]


@pytest.fixture
def fc_with_mission(tmp_path: Path):
    fc, vehicle, gcs = booted(tmp_path)
    assert final_ack(upload(gcs, formation_mission())) == dialect.MAV_MISSION_ACCEPTED
    return fc, vehicle, gcs


def test_item_helpers_encode_frames() -> None:
    ned = fm.orbit_item(0, 1.0, -2.0, 3, 2, 0, 0, 1.5)
    assert (ned.x, ned.y) == (-20000, 10000)  # x north, y east, metres * 1e4
    assert ned.z == -1.5  # LOCAL_NED z is down
    ref = fm.FrameReference()
    assert fm.item_target_world(ned, ref) == fm.ItemTarget((1.0, -2.0), 1.5)
    enu = fm.orbit_item(0, 1.0, -2.0, 3, 2, 0, 0, 1.5, frame=fm.FRAME_LOCAL_ENU)
    assert (enu.x, enu.y, enu.z) == (10000, -20000, 1.5)
    assert fm.item_target_world(enu, ref) == fm.ItemTarget((1.0, -2.0), 1.5)
    assert validate_mission(formation_mission(), 10).ok
    assert fm.takeoff_altitude(formation_mission(), ref) == 1.5
    land = fm.land_item(3)
    assert land.is_here and fm.item_target_world(land, ref).xy_m is None
    assert fm.slot_failsafe_action(formation_mission()) == 1


def test_upload_download_round_trip(fc_with_mission) -> None:
    fc, _, gcs = fc_with_mission
    assert same(formation_mission(), fc.missions.items)
    assert same(formation_mission(), download(gcs))
    ack = of_type(gcs.received(), "MISSION_ACK")[-1]
    assert ack.target_system == 255 and ack.mission_type == MISSION


def test_requests_are_int_only_and_legacy_request_is_answered_with_int(fc_with_mission) -> None:
    _, _, gcs = fc_with_mission
    assert not of_type(gcs.received(), "MISSION_REQUEST")
    reply = gcs.send(dialect.MAVLink_mission_request_message(1, 1, 2, MISSION))
    (item,) = of_type(reply, "MISSION_ITEM_INT")
    assert item.seq == 2 and item.command == fm.CMD_ORBIT


def test_legacy_mission_item_upload_is_converted(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    gcs.send(dialect.MAVLink_mission_count_message(1, 1, 1, MISSION))
    legacy = dialect.MAVLink_mission_item_message(
        1, 1, 0, fm.FRAME_LOCAL_NED, fm.CMD_ORBIT, 0, 1, 3.0, 2.0, 0.0, 0.0, 1.25, -0.5, -1.5
    )
    assert final_ack(gcs.send(legacy)) == dialect.MAV_MISSION_ACCEPTED
    assert (endpoint.missions.items[0].x, endpoint.missions.items[0].y) == (12500, -5000)


def expect_rejection(gcs: Gcs, items: list[MissionItem], code: int) -> None:
    fc = gcs.fc
    before = fc.missions.items
    assert final_ack(upload(gcs, items)) == code
    assert fc.missions.items == before
    assert same(formation_mission(), download(gcs))
    assert same(formation_mission(), MissionFlash(fc.flash, 1, 64).load().items)


@pytest.mark.parametrize(
    ("bad", "code"),
    [
        (
            MissionItem(1, dialect.MAV_CMD_DO_JUMP, fm.FRAME_MISSION),
            "MAV_MISSION_UNSUPPORTED",
        ),
        (
            MissionItem(1, fm.CMD_TAKEOFF, dialect.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, z=1.0),
            "UNSUPPORTED_FRAME",
        ),
        (MissionItem(1, fm.CMD_SLOT, fm.FRAME_LOCAL_NED, 0, 0, 1, 0), "UNSUPPORTED_FRAME"),
        (fm.orbit_item(1, 0, 0, 0.0, 2.0, 0, 0, 1.5), "INVALID_PARAM1"),
        (fm.orbit_item(1, 0, 0, 3.0, -2.0, 0, 0, 1.5), "INVALID_PARAM2"),
        (fm.orbit_item(1, 0, 0, 3.0, 2.0, math.inf, 0, 1.5), "INVALID_PARAM3"),
        (fm.orbit_item(1, 0, 0, 3.0, 2.0, 0, 99.0, 1.5), "INVALID_PARAM4"),
        (fm.orbit_item(1, 0, 0, 3.0, 2.0, 0, 0, -1.0), "INVALID_PARAM7"),
        (fm.takeoff_item(1, 0.0), "INVALID_PARAM7"),
        (fm.slot_item(1, 5000.0, 0, 1, 0), "INVALID_PARAM1"),
        (fm.slot_item(1, 0, 0, 0, 0), "INVALID_PARAM3"),
        (fm.slot_item(1, 0, 0, 1, 5), "INVALID_PARAM4"),
    ],
)
def test_bad_item_is_rejected_and_the_stored_mission_kept(fc_with_mission, bad, code) -> None:
    _, _, gcs = fc_with_mission
    full_code = getattr(dialect, code if code.startswith("MAV_") else f"MAV_MISSION_{code}")
    assert validate_item(bad).result == full_code
    expect_rejection(gcs, [fm.takeoff_item(0, 1.0), bad, fm.land_item(2)], full_code)


def test_no_space(tmp_path: Path) -> None:
    fc, _, gcs = booted(tmp_path, mission_capacity=4)
    assert final_ack(upload(gcs, formation_mission())) == dialect.MAV_MISSION_ACCEPTED
    too_many = [fm.land_item(i) for i in range(5)]
    reply = gcs.send(dialect.MAVLink_mission_count_message(1, 1, 5, MISSION))
    assert final_ack(reply) == dialect.MAV_MISSION_NO_SPACE
    assert not of_type(reply, "MISSION_REQUEST_INT")
    assert same(formation_mission(), fc.missions.items)
    assert len(too_many) == 5


def test_seq_beyond_count_is_invalid_sequence(fc_with_mission) -> None:
    fc, _, gcs = fc_with_mission
    gcs.send(dialect.MAVLink_mission_count_message(1, 1, 2, MISSION))
    reply = gcs.send(fm.land_item(7).to_message(1, 1))
    assert final_ack(reply) == dialect.MAV_MISSION_INVALID_SEQUENCE
    assert same(formation_mission(), fc.missions.items)


def test_out_of_sequence_item_is_re_requested_then_fails(fc_with_mission) -> None:
    fc, _, gcs = fc_with_mission
    gcs.send(dialect.MAVLink_mission_count_message(1, 1, 3, MISSION))
    gcs.send(fm.takeoff_item(0, 1.0).to_message(1, 1))
    reply = gcs.send(fm.land_item(2).to_message(1, 1))
    (request,) = of_type(reply, "MISSION_REQUEST_INT")
    assert request.seq == 1, "the expected item is re-requested (spec)"
    for _ in range(4):
        assert of_type(gcs.send(fm.land_item(2).to_message(1, 1)), "MISSION_REQUEST_INT")
    reply = gcs.send(fm.land_item(2).to_message(1, 1))
    assert final_ack(reply) == dialect.MAV_MISSION_INVALID_SEQUENCE
    assert same(formation_mission(), fc.missions.items)


def test_duplicate_item_is_ignored_and_upload_completes(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    items = formation_mission()
    gcs.send(dialect.MAVLink_mission_count_message(1, 1, len(items), MISSION))
    gcs.send(items[0].to_message(1, 1))
    assert gcs.send(items[0].to_message(1, 1)) == []  # late duplicate of item 0
    replies = []
    for item in items[1:]:
        replies = gcs.send(item.to_message(1, 1))
    assert final_ack(replies) == dialect.MAV_MISSION_ACCEPTED
    assert same(items, endpoint.missions.items)


def test_timeout_after_retries_keeps_the_stored_mission(fc_with_mission) -> None:
    fc, _, gcs = fc_with_mission
    start = gcs.now + 1.0
    gcs.send(dialect.MAVLink_mission_count_message(1, 1, 3, MISSION), start)
    gcs.send(fm.takeoff_item(0, 1.0).to_message(1, 1))
    received = gcs.run(start + 6.0, dt=0.01)
    requests = of_type(received, "MISSION_REQUEST_INT")
    assert [r.seq for r in requests] == [1] * 19, "every 250 ms for 5 s (PX4's policy)"
    times = [
        t for t, m in gcs.log if t >= start and m.get_type() == "MISSION_REQUEST_INT" and m.seq
    ]
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert all(g == pytest.approx(0.25, abs=0.011) for g in gaps), gaps
    assert final_ack(received) == dialect.MAV_MISSION_OPERATION_CANCELLED
    cancel_time = next(t for t, m in gcs.log if m.get_type() == "MISSION_ACK" and t > start)
    assert cancel_time - start == pytest.approx(5.0, abs=0.02)
    assert not fc.missions.uploading
    assert same(formation_mission(), fc.missions.items)


def test_new_count_restarts_the_upload(fc: FcStack) -> None:
    endpoint, _, gcs = fc
    gcs.send(dialect.MAVLink_mission_count_message(1, 1, 3, MISSION))
    gcs.send(fm.takeoff_item(0, 1.0).to_message(1, 1))
    assert final_ack(upload(gcs, formation_mission())) == dialect.MAV_MISSION_ACCEPTED
    assert same(formation_mission(), endpoint.missions.items)


def test_client_cancel_stops_upload_silently(fc_with_mission) -> None:
    fc, _, gcs = fc_with_mission
    gcs.send(dialect.MAVLink_mission_count_message(1, 1, 3, MISSION))
    cancel = dialect.MAVLink_mission_ack_message(1, 1, dialect.MAV_MISSION_OPERATION_CANCELLED, 0)
    assert gcs.send(cancel) == []
    assert not fc.missions.uploading
    assert not of_type(gcs.run(gcs.now + 2.0), "MISSION_REQUEST_INT")
    assert same(formation_mission(), fc.missions.items)


def test_clear_and_empty_upload(fc_with_mission) -> None:
    fc, _, gcs = fc_with_mission
    reply = gcs.send(dialect.MAVLink_mission_clear_all_message(1, 1, MISSION))
    assert final_ack(reply) == dialect.MAV_MISSION_ACCEPTED
    assert fc.missions.items == () and download(gcs) == []
    assert make_fc(fc.flash)[0].missions.items == ()
    assert final_ack(upload(gcs, formation_mission())) == dialect.MAV_MISSION_ACCEPTED
    assert final_ack(upload(gcs, [])) == dialect.MAV_MISSION_ACCEPTED
    assert fc.missions.items == ()


def test_fence_and_rally(fc_with_mission) -> None:
    fc, _, gcs = fc_with_mission
    fence = dialect.MAV_MISSION_TYPE_FENCE
    rally = dialect.MAV_MISSION_TYPE_RALLY
    assert download(gcs, fence) == [] and download(gcs, rally) == []
    reply = gcs.send(dialect.MAVLink_mission_count_message(1, 1, 2, fence))
    (ack,) = of_type(reply, "MISSION_ACK")
    assert ack.type == dialect.MAV_MISSION_UNSUPPORTED and ack.mission_type == fence
    assert final_ack(gcs.send(dialect.MAVLink_mission_count_message(1, 1, 0, rally))) == 0
    assert final_ack(gcs.send(dialect.MAVLink_mission_clear_all_message(1, 1, fence))) == 0
    assert same(formation_mission(), fc.missions.items)


def test_download_of_missing_item_is_nacked(fc_with_mission) -> None:
    _, _, gcs = fc_with_mission
    reply = gcs.send(dialect.MAVLink_mission_request_int_message(1, 1, 9, MISSION))
    assert final_ack(reply) == dialect.MAV_MISSION_INVALID_SEQUENCE


def test_set_current_reached_and_mission_current(fc_with_mission) -> None:
    fc, vehicle, gcs = fc_with_mission
    (current,) = of_type(
        gcs.send(dialect.MAVLink_mission_set_current_message(1, 1, 2)), "MISSION_CURRENT"
    )
    assert current.seq == 2 and current.total == 4
    assert current.mission_state == dialect.MISSION_STATE_NOT_STARTED
    (text,) = of_type(gcs.send(dialect.MAVLink_mission_set_current_message(1, 1, 9)), "STATUSTEXT")
    assert "no such item" in text.text
    assert fc.missions.current_seq == 2
    items = download(gcs)
    assert len(items) == 4
    item2 = of_type(
        gcs.send(dialect.MAVLink_mission_request_int_message(1, 1, 2, 0)), "MISSION_ITEM_INT"
    )
    assert item2[0].current == 1
    periodic = of_type(gcs.run(gcs.now + 1.1), "MISSION_CURRENT")
    assert periodic and periodic[-1].seq == 2


def test_mission_persists_across_endpoints(fc_with_mission) -> None:
    fc, _, _ = fc_with_mission
    fc2, _, gcs2 = make_fc(fc.flash)
    assert same(formation_mission(), fc2.missions.items)
    assert same(formation_mission(), download(gcs2))


def test_invalid_stored_mission_is_discarded(tmp_path: Path) -> None:
    store = MissionFlash(FileFlash(tmp_path), 1, 64)
    store.save([fm.takeoff_item(0, 1.0), fm.orbit_item(1, 0, 0, -3, 2, 0, 0, 1)])
    report = store.load()
    assert report.items == () and "semi-major" in report.rejected
    mission_file(tmp_path, 2).write_text("{broken")
    report2 = MissionFlash(FileFlash(tmp_path), 2, 64).load()
    assert report2.corrupt and report2.items == ()


ITEMS = st.one_of(
    st.builds(
        fm.orbit_item,
        st.just(0),
        st.floats(-100, 100),
        st.floats(-100, 100),
        st.floats(0.1, 100),
        st.floats(0.1, 100),
        st.floats(-6.3, 6.3),
        st.floats(0.05, 60),
        st.floats(0.1, 100),
        st.sampled_from([fm.FRAME_LOCAL_NED, fm.FRAME_LOCAL_ENU]),
    ),
    st.builds(
        fm.slot_item,
        st.just(0),
        st.floats(-100, 100),
        st.floats(-100, 100),
        st.sampled_from([-1, 1]),
        st.sampled_from([0, 1, 2]),
    ),
    st.builds(fm.takeoff_item, st.just(0), st.floats(0.1, 100)),
)


@settings(max_examples=40, deadline=None)
@given(st.lists(ITEMS, min_size=1, max_size=6))
def test_valid_missions_round_trip_exactly(tmp_path_factory, items) -> None:
    items = [item.with_seq(n) for n, item in enumerate(items)]
    fc, _, gcs = booted(tmp_path_factory.mktemp("fc"))
    assert final_ack(upload(gcs, items)) == dialect.MAV_MISSION_ACCEPTED
    # what comes back is exactly what went out, after the float32 rounding of the wire
    on_the_wire = [MissionItem.from_message(_wire(gcs, item)) for item in items]
    assert same(download(gcs), on_the_wire)
    assert fc.stats.handler_errors == 0


def _wire(gcs: Gcs, item: MissionItem):
    (msg,) = gcs.mav.parse_buffer(item.to_message(1, 1).pack(gcs.mav))
    return msg


# ---------------------------------------------------------------- commands x frames

ORIGIN = fm.FrameReference().origin
LAT, LON, _ = ORIGIN.world_to_geodetic(1.0, 2.0, 0.0)  # world (1 east, 2 north)
FRAME_XYZ = {
    fm.FRAME_LOCAL_NED: (20000, 10000, -1.5),
    fm.FRAME_LOCAL_ENU: (10000, 20000, 1.5),
    fm.FRAME_GLOBAL: (round(LAT * 1e7), round(LON * 1e7), ORIGIN.altitude_m + 1.5),
    fm.FRAME_GLOBAL_INT: (round(LAT * 1e7), round(LON * 1e7), ORIGIN.altitude_m + 1.5),
    fm.FRAME_GLOBAL_RELATIVE_ALT: (round(LAT * 1e7), round(LON * 1e7), 1.5),
    fm.FRAME_GLOBAL_RELATIVE_ALT_INT: (round(LAT * 1e7), round(LON * 1e7), 1.5),
    fm.FRAME_MISSION: (0, 0, 0.0),
}
"""A position 1 m east, 2 m north, 1.5 m up in every frame (MISSION: no position)."""
NAN = math.nan
COMMAND_PARAMS = {
    fm.CMD_WAYPOINT: (0.5, 1.0, 0.0, NAN),  # MAVSDK's upload
    fm.CMD_LOITER_UNLIM: (0.0, 0.0, 0.0, NAN),
    fm.CMD_LOITER_TIME: (5.0, 0.0, 2.0, NAN),
    fm.CMD_RTL: (0.0, 0.0, 0.0, 0.0),
    fm.CMD_LAND: (0.0, 0.0, 0.0, NAN),
    fm.CMD_TAKEOFF: (0.0, 0.0, 0.0, NAN),
    fm.CMD_DELAY: (2.0, -1.0, -1.0, -1.0),  # MAVSDK's loiter_time_s
    fm.CMD_CHANGE_SPEED: (1.0, 0.5, -1.0, 0.0),
    fm.CMD_ORBIT: (3.0, 2.0, 0.0, 0.0),
    fm.CMD_SLOT: (0.0, 0.0, 1.0, 1.0),
}
POSITION_FREE = {fm.CMD_RTL, fm.CMD_DELAY, fm.CMD_CHANGE_SPEED}


def _expected(command: int, frame: int) -> int:
    if frame not in FRAME_XYZ:
        return dialect.MAV_MISSION_UNSUPPORTED_FRAME
    if command == fm.CMD_SLOT:
        ok = frame == fm.FRAME_MISSION
    else:
        ok = frame != fm.FRAME_MISSION or command in POSITION_FREE
    return dialect.MAV_MISSION_ACCEPTED if ok else dialect.MAV_MISSION_UNSUPPORTED_FRAME


@pytest.mark.parametrize("frame", range(13))
@pytest.mark.parametrize("command", sorted(COMMAND_PARAMS))
def test_every_command_in_every_frame(command: int, frame: int) -> None:
    x, y, z = FRAME_XYZ.get(frame, (0, 0, 1.5))
    item = MissionItem(0, command, frame, *COMMAND_PARAMS[command], x=x, y=y, z=z)
    check = validate_item(item)
    assert check.result == _expected(command, frame), check.reason
    if not check.ok:
        assert f"frame {frame}" in check.reason


def test_global_frames_resolve_to_the_same_world_point() -> None:
    ref = fm.FrameReference(home_m=(0.0, 0.0, 0.0))
    for frame, (x, y, z) in FRAME_XYZ.items():
        if frame == fm.FRAME_MISSION:
            continue
        item = MissionItem(0, fm.CMD_WAYPOINT, frame, param4=NAN, x=x, y=y, z=z)
        target = fm.item_target_world(item, ref)
        assert target.xy_m == pytest.approx((1.0, 2.0), abs=0.02), frame
        assert target.z_m == pytest.approx(1.5), frame
    relative = MissionItem(0, fm.CMD_WAYPOINT, 6, param4=NAN, x=x, y=y, z=1.5)
    moved = fm.FrameReference(home_m=(0.0, 0.0, 2.0))
    assert fm.item_target_world(relative, moved).z_m == 3.5, "relative to home"
    here = MissionItem(0, fm.CMD_WAYPOINT, 1, param4=NAN, x=fm.HERE, y=fm.HERE, z=-2.0)
    assert fm.item_target_world(here, ref) == fm.ItemTarget(None, 2.0)


def _item(command: int, **changes: float) -> MissionItem:
    frame = fm.FRAME_MISSION if command in (fm.CMD_SLOT, fm.CMD_CHANGE_SPEED) else 1
    x, y, z = FRAME_XYZ[frame]
    p1, p2, p3, p4 = COMMAND_PARAMS[command]
    base = MissionItem(0, command, frame, p1, p2, p3, p4, x, y, z)
    return MissionItem(**{**base.__dict__, **changes})


@pytest.mark.parametrize(
    ("item", "code", "words"),
    [
        (_item(fm.CMD_WAYPOINT, param1=-1.0), "INVALID_PARAM1", "hold time"),
        (_item(fm.CMD_WAYPOINT, param2=NAN), "INVALID_PARAM2", "acceptance"),
        (_item(fm.CMD_WAYPOINT, param3=2.0), "INVALID_PARAM3", "pass radius"),
        (_item(fm.CMD_WAYPOINT, param4=math.inf), "INVALID_PARAM4", "yaw"),
        (_item(fm.CMD_WAYPOINT, z=1.5), "INVALID_PARAM7", "z is down"),
        (_item(fm.CMD_WAYPOINT, z=-600.0), "INVALID_PARAM7", "altitude 600"),
        (_item(fm.CMD_WAYPOINT, z=NAN), "INVALID_PARAM7", "altitude"),
        (_item(fm.CMD_WAYPOINT, x=200_000_000), "INVALID_PARAM5_X", "north 20000"),
        (_item(fm.CMD_WAYPOINT, y=-200_000_000), "INVALID_PARAM6_Y", "east -20000"),
        (
            _item(fm.CMD_WAYPOINT, frame=5, x=950_000_000, y=0, z=490.0),
            "INVALID_PARAM5_X",
            "latitude",
        ),
        (_item(fm.CMD_LOITER_TIME, param1=math.inf), "INVALID_PARAM1", "loiter time"),
        (_item(fm.CMD_LOITER_UNLIM, param4=-math.inf), "INVALID_PARAM4", "yaw"),
        (_item(fm.CMD_LAND, param2=1.0), "INVALID_PARAM2", "precision"),
        (_item(fm.CMD_LAND, x=fm.HERE, y=fm.HERE, param4=math.inf), "INVALID_PARAM4", "yaw"),
        (_item(fm.CMD_TAKEOFF, z=0.0), "INVALID_PARAM7", "altitude"),
        (_item(fm.CMD_DELAY, param1=-2.0), "INVALID_PARAM1", "delay"),
        (_item(fm.CMD_DELAY, param2=12.0), "INVALID_PARAM2", "time-of-day"),
        (_item(fm.CMD_DELAY, param4=0.0), "INVALID_PARAM4", "time-of-day"),
        (_item(fm.CMD_CHANGE_SPEED, param1=2.0), "INVALID_PARAM1", "speed type"),
        (_item(fm.CMD_CHANGE_SPEED, param2=0.0), "INVALID_PARAM2", "speed"),
        (_item(fm.CMD_CHANGE_SPEED, param2=1e9), "INVALID_PARAM2", "speed"),
        (_item(fm.CMD_CHANGE_SPEED, param3=50.0), "INVALID_PARAM3", "throttle"),
        (_item(fm.CMD_ORBIT, x=fm.HERE, y=fm.HERE), "INVALID_PARAM5_X", "INT32_MAX"),
    ],
)
def test_bad_parameters_name_what_was_wrong(item: MissionItem, code: str, words: str) -> None:
    check = validate_item(item)
    assert check.result == getattr(dialect, f"MAV_MISSION_{code}"), check.reason
    assert words in check.reason


def test_rejected_upload_says_why_in_a_statustext(fc_with_mission) -> None:
    _, _, gcs = fc_with_mission
    out = upload(gcs, [fm.takeoff_item(0, 1.0), _item(fm.CMD_WAYPOINT, z=1.5).with_seq(1)])
    assert final_ack(out) == dialect.MAV_MISSION_INVALID_PARAM7
    (text,) = status_texts(out)
    assert text.startswith("Mission rejected: item 1: z=1.5 in frame 1")


# ---------------------------------------------------------------- flown on the fake vehicle


def test_waypoint_mission_reports_reached_current_and_complete(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    items = [
        fm.takeoff_item(0, 1.0),
        fm.waypoint_item(1, 1.0, 0.0, 1.0),
        MissionItem(2, fm.CMD_CHANGE_SPEED, fm.FRAME_MISSION, 1.0, 0.8, -1.0),
        fm.waypoint_item(3, 2.0, 0.0, 1.0),
    ]
    assert final_ack(upload(gcs, items)) == dialect.MAV_MISSION_ACCEPTED
    gcs.command(400, 1)
    gcs.command(dialect.MAV_CMD_MISSION_START)
    out = gcs.run(gcs.now + 3.0)
    assert [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")] == [0, 1, 3]
    gotos = [c for c in vehicle.calls if c[0] == "goto"]
    assert gotos == [("goto", (1.0, 0.0, 1.0), 0.5), ("goto", (2.0, 0.0, 1.0), pytest.approx(0.8))]
    current = of_type(out, "MISSION_CURRENT")[-1]
    assert current.seq == 3 and current.mission_state == dialect.MISSION_STATE_COMPLETE
    assert endpoint.mode_state.mode.name == "MISSION", "COMPLETE holds in MISSION"
    assert not of_type(out, "STATUSTEXT"), "no ellipse needed away from the formation"


def test_rtl_item_switches_to_rtl_and_lands(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    items = [
        fm.takeoff_item(0, 1.0),
        fm.waypoint_item(1, 1.0, 0.0, 1.0),
        MissionItem(2, fm.CMD_RTL, fm.FRAME_MISSION),
    ]
    assert final_ack(upload(gcs, items)) == dialect.MAV_MISSION_ACCEPTED
    gcs.command(400, 1)
    gcs.command(dialect.MAV_CMD_MISSION_START)
    out = gcs.run(gcs.now + 2.0)
    assert any(c[0] == "return" for c in vehicle.calls)
    out += gcs.run(gcs.now + 3.0)
    assert [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")] == [0, 1, 2]
    assert endpoint.mode_state.mode.name == "STANDBY", "landed and disarmed"


def test_autocontinue_zero_pauses_until_mission_start(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    first = fm.waypoint_item(1, 1.0, 0.0, 1.0)
    items = [
        fm.takeoff_item(0, 1.0),
        MissionItem(**{**first.__dict__, "autocontinue": 0}),
        fm.waypoint_item(2, 2.0, 0.0, 1.0),
    ]
    assert final_ack(upload(gcs, items)) == dialect.MAV_MISSION_ACCEPTED
    gcs.command(400, 1)
    gcs.command(dialect.MAV_CMD_MISSION_START)
    out = gcs.run(gcs.now + 3.0)
    assert [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")] == [0, 1]
    current = of_type(out, "MISSION_CURRENT")[-1]
    assert (current.seq, current.mission_state, current.mission_mode) == (
        2,
        dialect.MISSION_STATE_PAUSED,
        2,
    )
    assert vehicle.xy == (1.0, 0.0)
    gcs.command(dialect.MAV_CMD_MISSION_START, 2)  # p1: the first item (the paused current)
    out = gcs.run(gcs.now + 1.0)
    assert [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")] == [2]
    assert of_type(out, "MISSION_CURRENT")[-1].mission_state == dialect.MISSION_STATE_COMPLETE
    endpoint.set_mission_current(1, gcs.now)  # DO_SET_MISSION_CURRENT: restart there
    out = gcs.run(gcs.now + 1.0)
    assert [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")] == [1]
    gcs.command(dialect.MAV_CMD_DO_SET_MODE, 1, 4, 4)  # MISSION again (PX4 split): go on
    out = gcs.run(gcs.now + 1.0)
    assert [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")] == [2]


# ---------------------------------------------------------------- commands 178, 192


def _ack(out: list, command: int):
    (ack,) = [m for m in of_type(out, "COMMAND_ACK") if m.command == command]
    return ack


def _flying_mission(gcs: Gcs) -> None:
    items = [fm.takeoff_item(0, 1.0), fm.waypoint_item(1, 30.0, 0.0, 1.0)]
    assert final_ack(upload(gcs, items)) == dialect.MAV_MISSION_ACCEPTED
    gcs.command(400, 1)
    gcs.command(dialect.MAV_CMD_MISSION_START)
    gcs.run(gcs.now + 2.0)


def test_change_speed_command_applies_to_the_flying_waypoint_leg(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    speed = dialect.MAV_CMD_DO_CHANGE_SPEED
    ack = _ack(gcs.command(speed, 1, 2.0, -1), speed)
    assert ack.result == dialect.MAV_RESULT_DENIED, "on the ground: nothing flies"
    vehicle.goto_arrives = False  # the leg stays current
    _flying_mission(gcs)
    assert _ack(gcs.command(speed, 1, 2.0, -1), speed).result == dialect.MAV_RESULT_ACCEPTED
    assert endpoint.mission_runner.executor.speed_mps == 2.0
    for bad in ((2, 1.0, -1), (1, 0.0, -1), (1, 1.0, 40)):
        out = gcs.command(speed, *bad)
        assert _ack(out, speed).result == dialect.MAV_RESULT_DENIED
        assert status_texts(out), "a refusal says why"


def test_reposition_flies_there_in_hold_and_holds(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    cmd = dialect.MAV_CMD_DO_REPOSITION
    assert _ack(gcs.command(cmd, -1, 1, 0, NAN, NAN, NAN, NAN), cmd).result == (
        dialect.MAV_RESULT_DENIED
    ), "on the ground"
    gcs.command(400, 1)
    gcs.command(dialect.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)
    gcs.run(gcs.now + 2.0)
    lat, lon, alt = ORIGIN.world_to_geodetic(5.0, 6.0, 2.0)
    out = gcs.command(cmd, -1, 0, 0, NAN, lat, lon, alt)
    assert _ack(out, cmd).result == dialect.MAV_RESULT_ACCEPTED, status_texts(out)
    (name, target, speed) = [c for c in vehicle.calls if c[0] == "goto"][-1]
    assert target == pytest.approx((5.0, 6.0, 2.0), abs=0.5) and speed == 0.5  # float32 degrees
    gcs.run(gcs.now + 0.5)
    assert vehicle.calls[-1] == ("hold",), "arrived: holds there"
    out = gcs.command(cmd, 1.0, 0, 0, 90.0, NAN, NAN, NAN)
    assert _ack(out, cmd).result == dialect.MAV_RESULT_DENIED and "yaw" in status_texts(out)[0]
    far_lat, far_lon, _ = ORIGIN.world_to_geodetic(20000.0, 0.0, 0.0)
    out = gcs.command(cmd, -1, 0, 0, NAN, far_lat, far_lon, NAN)
    assert _ack(out, cmd).result == dialect.MAV_RESULT_DENIED and "envelope" in status_texts(out)[0]


def test_reposition_needs_change_mode_outside_hold(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    cmd = dialect.MAV_CMD_DO_REPOSITION
    vehicle.goto_arrives = False
    _flying_mission(gcs)
    assert endpoint.mode_state.mode.name == "MISSION"
    out = gcs.command(cmd, -1, 0, 0, NAN, NAN, NAN, 3.0)
    assert _ack(out, cmd).result == dialect.MAV_RESULT_DENIED
    assert "CHANGE_MODE" in status_texts(out)[0]
    out = gcs.command(cmd, 0.8, 1, 0, NAN, NAN, NAN, ORIGIN.altitude_m + 3.0)
    assert _ack(out, cmd).result == dialect.MAV_RESULT_ACCEPTED
    assert endpoint.mode_state.mode.name == "HOLD"
    assert [c for c in vehicle.calls if c[0] == "goto"][-1][1:] == (
        (3.0, 4.0, 3.0),
        pytest.approx(0.8),
    )


def test_waypoint_yaw_turns_in_place_after_arrival(fc: FcStack) -> None:
    endpoint, vehicle, gcs = fc
    east = MissionItem(**{**fm.waypoint_item(1, 1.0, 0.0, 1.0).__dict__, "param4": 90.0})
    items = [fm.takeoff_item(0, 1.0), east, fm.land_item(2)]
    assert final_ack(upload(gcs, items)) == dialect.MAV_MISSION_ACCEPTED
    gcs.command(400, 1)
    gcs.command(dialect.MAV_CMD_MISSION_START)
    out = gcs.run(gcs.now + 4.0)
    turns = [c for c in vehicle.calls if c[0] == "turn"]
    assert turns == [("turn", pytest.approx(0.0, abs=1e-12))], "yaw 90 deg (east) = heading 0"
    names = [c[0] for c in vehicle.calls]
    assert names.index("goto") < names.index("turn") < names.index("land")
    assert [m.seq for m in of_type(out, "MISSION_ITEM_REACHED")] == [0, 1, 2]
