"""The SITL's Vicon streamer (sitl.vicon_stream) against a local UDP receiver.

The streamer is ticked like the SITL loop (5 ms of simulated time per tick, as fast as the
test runs); the receiver decodes with the GCS's decoder (an independent implementation).
"""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator

import numpy as np
import pytest

from gcs.vicon_client import decode_object_stream
from sitl.vicon import CylinderOccluder, ViconConfig
from sitl.vicon_stream import ViconStreamer, fleet_poses, interpolate_pose, truth_pose

TICK_S = 0.005


@pytest.fixture
def receiver() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    yield sock
    sock.close()


def _recv(sock: socket.socket, count: int) -> list[bytes]:
    """Exactly ``count`` datagrams (each waited for with a timeout)."""
    return [sock.recv(65535) for _ in range(count)]


def _poses(t_s: float) -> dict:
    """Two bodies moving at 1 m/s along x and y, turning at 1 rad/s."""
    return {
        "fc1": truth_pose(t_s, 0.0, 1.0, t_s),
        "fc2": truth_pose(0.0, t_s, 1.5, -t_s),
    }


def test_frames_at_120_hz_of_sim_time_with_latency(receiver: socket.socket) -> None:
    cfg = ViconConfig(pos_noise_std_m=0.0, rot_noise_std_rad=0.0, dropout_start_prob=0.0)
    streamer = ViconStreamer(port=receiver.getsockname()[1], config=cfg)
    released: list[tuple[float, int]] = []  # (tick time, datagrams sent at it)
    try:
        for i in range(1, 201):  # 1 s of simulated time
            now = i * TICK_S
            released.append((now, streamer.tick(now, _poses(now))))
        total = sum(n for _, n in released)
        packets = [decode_object_stream(d) for d in _recv(receiver, total)]
        pending = streamer.pending
    finally:
        streamer.close()
    frames = [p.frame_number for p in packets]
    # Frames k with k/120 in [5 ms, 1 s], each once, in order; the newest are still queued.
    assert frames == list(range(frames[0], frames[-1] + 1))
    assert frames[0] == 1 and 118 <= frames[-1] <= 119
    assert streamer.stats.frames == 120 and pending == 120 - len(frames) > 0
    # Each frame is the truth at exactly k/120 s (interpolated between ticks), in mm.
    for p in packets:
        t = p.frame_number / 120.0
        body = {o.name: o for o in p.objects}
        np.testing.assert_allclose(body["fc1"].pos_mm, (t * 1e3, 0.0, 1e3), atol=1e-6)
        np.testing.assert_allclose(body["fc2"].pos_mm, (0.0, t * 1e3, 1.5e3), atol=1e-6)
        assert body["fc1"].euler_xyz_rad[2] == pytest.approx(t, abs=1e-9)
    # Released no earlier than capture + latency_min, no later than + latency_max + 1 tick.
    st = streamer.stats
    assert st.datagrams == total
    assert 0.005 <= st.mean_latency_s <= 0.0125
    assert st.latency_max_s <= 0.010 + TICK_S + 1e-9
    sent_ticks = [now for now, n in released if n]
    assert all(now >= frames[0] / 120 + 0.005 for now in sent_ticks)


def test_noise_dropouts_and_occlusion_reach_the_wire(receiver: socket.socket) -> None:
    pillar = CylinderOccluder((0.0, 0.0), 20.0)  # everything is behind it
    cfg = ViconConfig(dropout_start_prob=0.05, occluders=())
    streamer = ViconStreamer(
        port=receiver.getsockname()[1], rng=np.random.default_rng(3), config=cfg
    )
    try:
        for i in range(1, 601):  # 3 s
            now = i * TICK_S
            streamer.tick(now, {"fc1": truth_pose(1.0, 1.0, 1.0, 0.0)})
        packets = [decode_object_stream(d) for d in _recv(receiver, streamer.stats.datagrams)]
        blocked = ViconStreamer(
            port=receiver.getsockname()[1],
            config=ViconConfig(dropout_start_prob=0.0, occluders=(pillar,)),
        )
        try:
            for i in range(1, 21):
                blocked.tick(i * TICK_S, {"fc1": truth_pose(1.0, 1.0, 1.0, 0.0)})
            empty = [decode_object_stream(d) for d in _recv(receiver, blocked.stats.datagrams)]
        finally:
            blocked.close()
    finally:
        streamer.close()
    seen = [p for p in packets if p.objects]
    lost = len(packets) - len(seen)
    assert lost == streamer.stats.occluded["dropout"] > 0  # occluded bodies are left out
    expected = 2 * 0.05 / 1.05  # burst of 1-3 frames
    assert lost / len(packets) == pytest.approx(expected, abs=0.05)
    xs = np.array([p.objects[0].pos_mm[0] for p in seen])
    assert 1.5 < float(np.std(xs)) < 3.5  # 2.5 mm noise
    assert empty and all(p.objects == [] for p in empty)  # a header-only datagram per frame
    assert blocked.stats.occluded["line_of_sight"] == blocked.stats.frames >= len(empty)


def test_catch_up_after_a_stall_is_bounded(receiver: socket.socket) -> None:
    streamer = ViconStreamer(port=receiver.getsockname()[1], config=ViconConfig())
    try:
        streamer.tick(0.005, _poses(0.005))
        streamer.tick(10.0, _poses(10.0))  # the loop stalled for 10 s
        assert streamer.stats.skipped_frames > 0
        assert streamer.stats.frames <= 241
    finally:
        streamer.close()


def test_interpolation_takes_the_short_way_round() -> None:
    a = ((0.0, 0.0, 0.0), (0.0, 0.0, math.pi - 0.1))
    b = ((1.0, 2.0, 3.0), (0.0, 0.0, -math.pi + 0.1))
    pos, rot = interpolate_pose(a, b, 0.5)
    np.testing.assert_allclose(pos, (0.5, 1.0, 1.5))
    assert abs(abs(rot[2]) - math.pi) < 1e-9


def test_fleet_poses_from_sitl_units() -> None:
    class V:
        def __init__(self, sysid: int) -> None:
            self.sysid = sysid
            self.body = np.array([1.0 * sysid, -2.0, 0.3, 0.5, 0.0, 0.0, 0.0])
            self.z_m = 1.2

    class U:
        def __init__(self, sysid: int) -> None:
            self.vehicle = V(sysid)

    poses = fleet_poses([U(1), U(2)])
    assert list(poses) == ["fc1", "fc2"]
    assert poses["fc2"] == ((2.0, -2.0, 1.2), (0.0, 0.0, 0.3))


def test_close_frees_nothing_bound_and_is_idempotent() -> None:
    streamer = ViconStreamer(port=9)  # discard port: sending to nobody is not an error
    streamer.tick(0.1, _poses(0.1))
    streamer.close()
    streamer.close()


def test_the_stream_is_sent_from_loopback_and_from_the_given_port() -> None:
    """Issue 14 row 5: no unbound (0.0.0.0, ephemeral) socket; ``source_port`` fixes it."""
    from sitl_harness import free_port_block

    any_port = ViconStreamer(port=9)
    try:
        assert any_port.sock.getsockname()[0] == "127.0.0.1"
    finally:
        any_port.close()
    port = free_port_block(1)
    fixed = ViconStreamer(port=9, source_port=port)
    try:
        assert fixed.sock.getsockname() == ("127.0.0.1", port)
        with pytest.raises(OSError, match=f"Vicon stream: cannot bind 127.0.0.1:{port}"):
            ViconStreamer(port=9, source_port=port)  # taken
    finally:
        fixed.close()
