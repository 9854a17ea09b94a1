"""Vicon emulator (sitl.vicon) and UDP Object Stream codec (sitl encoder, gcs decoder)."""

from __future__ import annotations

import ast
import contextlib
import logging
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.vicon_client import (
    MAX_ROTATION_RAD,
    MAX_TRANSLATION_MM,
    ViconDecodeError,
    ViconReceiver,
    ViconReceiverConfig,
    body_map_from_config,
    decode_object_stream,
)
from sitl.mocap.vicon import (
    CylinderOccluder,
    SphereOccluder,
    ViconCamera,
    ViconConfig,
    ViconEmulator,
    default_cameras,
    encode_frame_datagrams,
    encode_object_stream,
    items_per_datagram,
)

ROOT = Path(__file__).resolve().parents[1]

LEADER = ("leader", (1000.0, -2000.25, 1500.5), (0.01, -0.02, 1.5))
F1 = ("f1", (-12.5, 0.0, 999.875), (0.0, 0.0, -3.0))


def _golden_item(name: bytes, pos: tuple[float, ...], rot: tuple[float, ...]) -> bytes:
    """One item assembled field by field, independently of the encoder's struct layout."""
    return (
        bytes([0])  # item id
        + (72).to_bytes(2, "little")  # item data size
        + name
        + bytes(24 - len(name))  # NUL-padded name
        + b"".join(struct.pack("<d", v) for v in pos)
        + b"".join(struct.pack("<d", v) for v in rot)
    )


# ------------------------------------------------------------------------------- golden bytes


def test_golden_datagram_bytes() -> None:
    frame_number = 123456  # 0x0001E240
    expected = (
        (123456).to_bytes(4, "little")
        + bytes([2])
        + _golden_item(b"leader", LEADER[1], LEADER[2])
        + _golden_item(b"f1", F1[1], F1[2])
    )
    data = encode_object_stream(frame_number, [LEADER, F1])
    assert data == expected
    assert len(data) == 5 + 2 * 75
    # Hand-computed prefix: frame number LE, count, id, size 72 = 0x48, name, x = 1000.0 mm
    # (float64 0x408F400000000000).
    assert data[:8].hex() == "40e20100" + "02" + "00" + "4800"
    assert data[8:32] == b"leader" + bytes(18)
    assert data[32:40].hex() == "0000000000408f40"
    assert data[80:83].hex() == "004800"  # second item header at offset 5 + 75
    # The gcs decoder reads the independently built bytes.
    packet = decode_object_stream(expected)
    assert packet.frame_number == frame_number
    assert packet.objects == [LEADER, F1]


def test_decode_golden_and_roundtrip() -> None:
    packet = decode_object_stream(encode_object_stream(7, [LEADER, F1]))
    assert packet.frame_number == 7
    assert [o.name for o in packet.objects] == ["leader", "f1"]
    assert packet.objects[0].pos_mm == LEADER[1]
    assert packet.objects[1].euler_xyz_rad == F1[2]


_names = st.text(
    alphabet=st.characters(min_codepoint=33, max_codepoint=126), min_size=1, max_size=23
)
_mm = st.floats(-MAX_TRANSLATION_MM, MAX_TRANSLATION_MM, width=64)
_rad = st.floats(-MAX_ROTATION_RAD, MAX_ROTATION_RAD, width=64)


@settings(max_examples=60, deadline=None)
@given(
    frame=st.integers(0, 2**32 - 1),
    bodies=st.dictionaries(
        _names,
        st.tuples(st.tuples(_mm, _mm, _mm), st.tuples(_rad, _rad, _rad)),
        max_size=13,
    ),
)
def test_roundtrip_property(frame: int, bodies: dict) -> None:
    items = [(n, p, r) for n, (p, r) in bodies.items()]
    packet = decode_object_stream(encode_object_stream(frame, items))
    assert packet.frame_number == frame
    assert [(o.name, o.pos_mm, o.euler_xyz_rad) for o in packet.objects] == items


def test_name_too_long_is_an_error_naming_the_body() -> None:
    encode_object_stream(1, [("x" * 23, (0, 0, 0), (0, 0, 0))])  # 23 bytes + NUL fits
    with pytest.raises(ValueError, match="drone_with_a_very_long_name"):
        encode_object_stream(1, [("drone_with_a_very_long_name", (0, 0, 0), (0, 0, 0))])
    with pytest.raises(ValueError, match="empty"):
        encode_object_stream(1, [("", (0, 0, 0), (0, 0, 0))])
    with pytest.raises(ValueError, match="non-finite"):
        encode_object_stream(1, [("a", (math.nan, 0, 0), (0, 0, 0))])


def test_padding_and_split_over_datagrams() -> None:
    padded = encode_object_stream(3, [LEADER], pad_to_bytes=1024)
    assert len(padded) == 1024 and padded[80:] == bytes(1024 - 80)
    assert decode_object_stream(padded).objects[0].name == "leader"

    assert items_per_datagram(1024) == 13
    items = [(f"body{i}", (float(i), 0.0, 0.0), (0.0, 0.0, 0.0)) for i in range(20)]
    grams = encode_frame_datagrams(42, items, max_datagram_bytes=1024)
    assert [len(g) for g in grams] == [5 + 13 * 75, 5 + 7 * 75]
    packets = [decode_object_stream(g) for g in grams]
    assert {p.frame_number for p in packets} == {42}
    assert [o.name for p in packets for o in p.objects] == [n for n, _, _ in items]
    assert encode_frame_datagrams(5, []) == [encode_object_stream(5, [])]
    with pytest.raises(ValueError):
        encode_frame_datagrams(5, items, max_datagram_bytes=60)


# ---------------------------------------------------------------------------- decoder errors


def test_decoder_errors_are_clear() -> None:
    good = encode_object_stream(9, [LEADER, F1])
    cases = {
        "truncated_header": good[:3],
        "truncated_item": good[:-1],
        "bad_item_size": good[:6] + (71).to_bytes(2, "little") + good[8:],
        "bad_item_id": good[:5] + bytes([1]) + good[6:],
        "trailing_bytes": good[:4] + bytes([1]) + good[5:],  # count says 1, 75 bytes follow
    }
    for reason, data in cases.items():
        with pytest.raises(ViconDecodeError) as info:
            decode_object_stream(data)
        assert info.value.reason == reason, (reason, str(info.value))
        assert "frame 9" in str(info.value) or reason == "truncated_header"
    too_many = good[:4] + bytes([3]) + good[5:]
    with pytest.raises(ViconDecodeError, match="count says 3"):
        decode_object_stream(too_many)
    # Every strict prefix of a valid datagram is rejected.
    for cut in range(len(good)):
        with pytest.raises(ViconDecodeError):
            decode_object_stream(good[:cut])


def test_decoder_rejects_bad_payloads() -> None:
    def one(name: bytes, values: tuple[float, ...]) -> bytes:
        return struct.pack("<IBBH24s6d", 1, 1, 0, 72, name, *values)

    item = encode_object_stream(1, [LEADER])[5:]
    reasons = {
        "non_finite": one(b"leader", (math.nan, 0, 0, 0, 0, 0)),
        "out_of_range": one(b"leader", (1e308, 0, 0, 0, 0, 0)),
        "bad_name": one(b"\xff\xfe", (0,) * 6),
        "duplicate_name": struct.pack("<IB", 1, 2) + item + item,
    }
    for reason, data in reasons.items():
        with pytest.raises(ViconDecodeError) as info:
            decode_object_stream(data)
        assert info.value.reason == reason
    with pytest.raises(ViconDecodeError, match="no name"):
        decode_object_stream(one(b"", (0,) * 6))


@pytest.mark.parametrize(
    "values",
    [(1e308, 0, 0, 0, 0, 0), (0, -1.0000001e6, 0, 0, 0, 0), (0, 0, 3e38, 0, 0, 0),
     (0, 0, 0, 0, 0, 1e300), (0, 0, 0, -7.0, 0, 0)],
)  # fmt: skip
def test_one_absurd_finite_pose_cannot_start_a_track(values) -> None:
    """Found by the fuzz campaign: a first item at 1e308 mm initialised the track at
    1e305 m, and the genuine poses after it were gated out for 10 frames."""
    rx = ViconReceiver({"leader": 1})
    forged = struct.pack("<IBBH24s6d", 1, 1, 0, 72, b"leader", *values)
    assert rx.feed(forged, 0.0) == []
    assert rx.stats.malformed == {"out_of_range": 1}
    out = rx.feed(encode_object_stream(2, [LEADER]), 1 / 120)
    assert [s.accepted for s in out] == [True]
    np.testing.assert_allclose(rx.trackers[1].position_at(1 / 120)[0], np.array(LEADER[1]) / 1e3)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_decoder_fuzz_only_raises_decode_error(data: bytes) -> None:
    with contextlib.suppress(ViconDecodeError):
        decode_object_stream(data)


# ----------------------------------------------------------------------------------- receiver


def test_receiver_counts_and_drops_without_raising() -> None:
    rx = ViconReceiver({"leader": 1, "f1": 2}, ViconReceiverConfig(latency_s=0.008))
    out = rx.feed(encode_object_stream(100, [LEADER, F1, ("ghost", (0, 0, 0), (0, 0, 0))]), 1.0)
    assert [(s.sysid, s.name) for s in out] == [(1, "leader"), (2, "f1")]
    assert out[0].t_meas_s == pytest.approx(0.992)
    np.testing.assert_allclose(out[0].pos_m, np.array(LEADER[1]) / 1000.0)
    assert out[0].yaw_rad == pytest.approx(
        math.atan2(
            math.cos(0.01) * math.sin(1.5) + math.sin(0.01) * math.sin(-0.02) * math.cos(1.5),
            math.cos(-0.02) * math.cos(1.5),
        )
    )
    assert rx.stats.unknown_bodies == {"ghost": 1}
    assert rx.trackers[1].initialised and rx.trackers[2].initialised

    assert rx.feed(b"\x01\x02", 1.01) == []
    assert rx.feed(encode_object_stream(101, [LEADER])[:-3], 1.01) == []
    assert dict(rx.stats.malformed) == {"truncated_header": 1, "truncated_item": 1}
    assert rx.feed(encode_object_stream(99, [LEADER]), 1.02) == []  # older frame
    assert rx.stats.stale_datagrams == 1
    rx.feed(encode_object_stream(104, [LEADER]), 1.03)
    assert rx.stats.missed_frames == 3 and rx.stats.frames == 2
    # Second datagram of the same (split) frame: new bodies pass, repeated ones do not.
    assert [s.name for s in rx.feed(encode_object_stream(104, [LEADER, F1]), 1.031)] == ["f1"]
    assert rx.stats.duplicate_poses == 1
    assert rx.stats.datagrams == 6 and rx.stats.malformed_total == 2


def test_receiver_frame_number_wraps() -> None:
    rx = ViconReceiver({"leader": 1})
    rx.feed(encode_object_stream(2**32 - 1, [LEADER]), 0.0)
    assert len(rx.feed(encode_object_stream(0, [LEADER]), 1 / 120)) == 1
    assert rx.stats.stale_datagrams == 0 and rx.stats.missed_frames == 0


PERIOD_S = 1 / 120


def stream(rx: ViconReceiver, frames: range, t0_s: float) -> float:
    """Feed frames (one datagram each) at 120 Hz of arrival time from ``t0_s``; returns the
    arrival time of the next one."""
    t = t0_s
    for k in frames:
        rx.feed(encode_object_stream(k, [LEADER]), t)
        t += PERIOD_S
    return t


def test_row17_one_forged_frame_far_ahead_discards_no_genuine_frame() -> None:
    rx = ViconReceiver({"leader": 1})
    t = stream(rx, range(1000, 1120), 0.0)
    assert rx.feed(encode_object_stream(2**31 - 2, [LEADER]), t) == []
    stream(rx, range(1120, 1480), t)  # 3 s of genuine frames after it
    s = rx.stats
    assert (s.frames, s.poses, s.jumped_datagrams) == (480, 480, 1)
    assert (s.stale_datagrams, s.resyncs, s.jumps) == (0, 0, 0)
    assert rx.last_frame_number == 1479


def test_a_forged_frame_just_ahead_costs_at_most_max_frame_jump_frames() -> None:
    rx = ViconReceiver({"leader": 1})
    t = stream(rx, range(0, 120), 0.0)
    rx.feed(encode_object_stream(119 + 12, [LEADER]), t)  # in sequence: taken
    stream(rx, range(120, 240), t)
    # genuine 120..130 are older, 131 repeats the forged frame's body: 12 frames lost
    assert rx.stats.stale_datagrams == 11 and rx.stats.duplicate_poses == 1
    assert rx.stats.resyncs == 0 and rx.last_frame_number == 239


def test_a_burst_of_forged_frames_does_not_take_over_while_the_stream_arrives() -> None:
    rx = ViconReceiver({"leader": 1})
    t = stream(rx, range(0, 120), 0.0)
    for k in range(240):  # a consistent forged numbering, all within one frame period
        rx.feed(encode_object_stream(5_000_000 + k, [LEADER]), t + k * 1e-6)
    stream(rx, range(120, 480), t)
    assert rx.stats.jumped_datagrams == 240 and rx.stats.jumps == 0
    assert rx.last_frame_number == 479 and rx.stats.frames == 480


def test_a_restarted_numbering_takes_over_once_the_old_one_is_quiet() -> None:
    rx = ViconReceiver({"leader": 1})
    t = stream(rx, range(10_000, 10_240), 0.0)
    quiet_frames = math.ceil(rx.config.resync_quiet_s / PERIOD_S)  # Tracker restarted at 0
    stream(rx, range(0, 120), t)
    assert rx.stats.resyncs == 1 and rx.last_frame_number == 119
    assert rx.stats.stale_datagrams == quiet_frames  # the old numbering's quiet time


def test_a_long_outage_is_followed_as_a_gap_without_a_restart() -> None:
    rx = ViconReceiver({"leader": 1})
    t = stream(rx, range(0, 120), 0.0)
    t = stream(rx, range(1320, 1440), t + 10.0)  # 10 s without frames, then on
    s = rx.stats
    assert (s.jumps, s.resyncs) == (1, 0) and rx.last_frame_number == 1439
    assert s.jumped_datagrams == rx.config.resync_after - 1
    assert s.missed_frames == 1320 + rx.config.resync_after - 1 - 120
    assert rx.trackers[1].initialised


def test_dropped_vicon_input_is_logged_once_per_kind(caplog) -> None:
    rx = ViconReceiver({"leader": 1})
    with caplog.at_level(logging.WARNING, logger="gcs.vicon_client"):
        for k in range(50):
            rx.feed(b"\x01\x02", k * PERIOD_S)
            rx.feed(encode_object_stream(100 + k, [LEADER]), k * PERIOD_S)
            rx.feed(encode_object_stream(0, [LEADER]), k * PERIOD_S)
    assert rx.stats.malformed_total == 50 and rx.stats.stale_datagrams == 50
    assert len(caplog.records) == 2


def test_receiver_config_is_checked() -> None:
    with pytest.raises(ValueError, match="vicon.max_frame_jump"):
        ViconReceiverConfig(max_frame_jump=-1)
    with pytest.raises(ValueError, match="vicon.resync_quiet_s"):
        ViconReceiverConfig(resync_quiet_s=math.nan)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.binary(max_size=200), max_size=10))
def test_receiver_never_raises(datagrams: list[bytes]) -> None:
    rx = ViconReceiver({"leader": 1})
    for i, d in enumerate(datagrams):
        rx.feed(d, i * 0.01)
    assert rx.stats.datagrams == len(datagrams)


def test_body_map_from_config() -> None:
    assert body_map_from_config({"bodies": {"leader": 1, "f1": 2}}) == {"leader": 1, "f1": 2}
    assert body_map_from_config({"leader": 1}) == {"leader": 1}
    with pytest.raises(ValueError, match="bodies.f1 reuses sysid 1 of bodies.leader"):
        body_map_from_config({"bodies": {"leader": 1, "f1": 1}})
    with pytest.raises(ValueError, match="bodies.f2"):
        body_map_from_config({"bodies": {"f2": 300}})
    with pytest.raises(ValueError, match="bodies.f3"):
        body_map_from_config({"bodies": {"f3": "2"}})
    with pytest.raises(ValueError, match="bad body name"):
        body_map_from_config({"bodies": {"x" * 24: 3}})


# ----------------------------------------------------------------------------------- emulator


def test_noise_and_latency_statistics() -> None:
    emu = ViconEmulator(ViconConfig(dropout_start_prob=0.0))
    rng = np.random.default_rng(1)
    truth = np.array([0.5, -0.2, 1.0])
    errors, latencies, numbers = [], [], []
    for k in range(6000):
        f = emu.frame(k / 120.0, {"leader": (truth, (0.0, 0.0, 0.3))}, rng)
        errors.append(np.array(f.bodies["leader"].pos_mm) / 1000.0 - truth)
        latencies.append(f.publish_time_s - f.capture_time_s)
        numbers.append(f.frame_number)
    e = np.array(errors)
    std = e.std(axis=0)
    assert np.all(np.abs(std - 0.0025) < 0.0001), std
    assert np.all(np.abs(e.mean(axis=0)) < 0.0002)
    within = np.mean(np.abs(e) <= 0.005)
    assert 0.94 < within < 0.966, within  # 2 sigma: 95.4 %
    assert min(latencies) >= 0.005 and max(latencies) <= 0.010
    assert abs(np.mean(latencies) - 0.0075) < 0.0002
    assert numbers == list(range(6000))


def test_dropout_burst_statistics() -> None:
    p = 0.05
    emu = ViconEmulator(ViconConfig(dropout_start_prob=p))
    rng = np.random.default_rng(2)
    seen = []
    for k in range(20000):
        f = emu.frame(k / 120.0, {"leader": ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))}, rng)
        seen.append("leader" in f.bodies)
        if "leader" not in f.bodies:
            assert f.occluded == {"leader": "dropout"}
    lost = ~np.array(seen)
    edges = np.diff(np.concatenate([[0], lost.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    runs = ends - starts
    hist = emu.burst_lengths
    n_bursts = sum(hist.values())
    assert set(hist) == {1, 2, 3}
    assert all(abs(hist[k] / n_bursts - 1 / 3) < 0.05 for k in (1, 2, 3)), hist
    assert sum(k * v for k, v in hist.items()) == lost.sum()
    # A burst starts in a frame with probability p unless one is already running.
    assert abs(n_bursts / (len(lost) - lost.sum() + n_bursts) - p) < 0.005
    # Runs of missing frames are single bursts unless a new one starts right after (p).
    assert np.mean(runs <= 3) > 1 - 2 * p
    assert abs(lost.mean() - 2 * p / (1 + p)) < 0.006  # renewal: p E[L] / (1 - p + p E[L])


def test_camera_blocking_occlusion() -> None:
    point = np.array([0.0, 0.0, 1.0])
    body = {"leader": (point, (0.0, 0.0, 0.0))}
    cams = default_cameras()
    assert ViconEmulator(ViconConfig(cameras=cams)).cameras_seeing(point) == 6

    def with_blocked(n: int) -> ViconEmulator:
        blocked = tuple(
            ViconCamera(c.name, c.position_m, c.look_at_m, c.fov_deg, c.max_range_m, i < n)
            for i, c in enumerate(cams)
        )
        return ViconEmulator(ViconConfig(cameras=blocked, dropout_start_prob=0.0))

    rng = np.random.default_rng(3)
    f4 = with_blocked(4).frame(0.0, body, rng)
    assert f4.bodies["leader"].n_cameras == 2
    f5 = with_blocked(5).frame(0.0, body, rng)
    assert f5.bodies == {} and f5.occluded == {"leader": "line_of_sight"}
    # The occluded body is left out of the datagram; the other one stays.
    other = {"f1": ((1.0, 1.0, 1.0), (0.0, 0.0, 0.0))}
    f = with_blocked(5).frame(0.0, {**body, **other}, rng)
    assert "f1" not in f.bodies or f.bodies["f1"].n_cameras >= 2
    names = [o.name for o in decode_object_stream(encode_object_stream(1, f.items())).objects]
    assert "leader" not in names


def test_occluder_geometry() -> None:
    point = np.array([0.0, 0.0, 1.0])
    # A pillar between cam1 (at -5, -4, 3) and the point blocks exactly that camera.
    pillar = CylinderOccluder((-2.5, -2.0), 0.3, 0.0, 3.0)
    emu = ViconEmulator(ViconConfig(occluders=(pillar,)))
    assert emu.cameras_seeing(point) == 5
    short = CylinderOccluder((-2.5, -2.0), 0.3, 0.0, 0.5)  # ray passes above it at z ~2 m
    assert ViconEmulator(ViconConfig(occluders=(short,))).cameras_seeing(point) == 6
    # A sphere around the body (e.g. passed as an extra occluder) hides it from all cameras.
    cage = SphereOccluder((0.0, 0.0, 1.0), 0.2)
    assert emu.cameras_seeing(point, (cage,)) == 0
    rng = np.random.default_rng(4)
    f = ViconEmulator(ViconConfig(dropout_start_prob=0.0)).frame(
        0.0, {"leader": (point, (0, 0, 0))}, rng, extra_occluders=(cage,)
    )
    assert f.occluded == {"leader": "line_of_sight"}


def test_default_layout_covers_lab_ellipse() -> None:
    emu = ViconEmulator()
    th = np.linspace(0.0, 2.0 * np.pi, 72, endpoint=False)
    for z in (0.3, 1.0, 2.0):
        for x, y in zip(3.0 * np.cos(th), 2.0 * np.sin(th), strict=True):
            assert emu.cameras_seeing(np.array([x, y, z])) >= 3


# ------------------------------------------------------------------------------- dependencies


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            roots.add(node.module.split(".")[0])
    return roots


def test_dependency_rule_for_vicon_and_fitting_modules() -> None:
    for name in ("vicon_client.py", "tracking.py", "ellipse_fit.py"):
        assert "sitl" not in _imported_roots(ROOT / "gcs" / name), name
    assert "gcs" not in _imported_roots(ROOT / "sitl" / "mocap" / "vicon.py")
