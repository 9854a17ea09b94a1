"""End to end over the emulated Wi-Fi medium: real SITL subprocesses, the lab scenario.

A test ground station on the GCS port (where QGroundControl would listen) sends heartbeats
and FORMATION_ELLIPSE to every FC's GCS-link port at 20 Hz of simulated time, so all its
traffic, the FCs' telemetry and the neighbour broadcasts cross the ESP32 link emulation.
Runs are scripted (``--start-at``) at speed 10 to keep the file short. The links' loss
draws follow each link's own datagram sequence (docs/links.md), but the GCS's datagrams are
paced on the wall clock and share the channel's airtime, so a subprocess run is close to,
not identical with, the in-process figures of docs/links.md, "Measured": the bounds below
leave room for that.
"""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from sitl_harness import SitlHandle, running_sitl

from firmware_model.mavlink import dialect, make_mav
from sitl.links.medium import BRIDGE_COMPONENT_ID, split_frames
from sitl.runtime.flash_files import store_params
from sitl.runtime.loop import message_id
from sitl.scenario import load_scenario

SPEED = 10.0
LAB_ELLIPSE = (0.0, 0.0, 3.0, 2.0, 0.0)
THRESHOLDS = load_scenario("lab").thresholds
PARTITION_RUN_S = 95.0
PARTITIONED = 3  # follower F2: heard by three FCs, the most connected one
PARTITION = (45.0, 50.0)
RECOVERY_FROM_S = 60.0
# On links that lose a third of the broadcasts or more (``degraded``) the refresh of the
# lab default (ETM_TMAX = 0.7 s, <= 2 Hz) leaves listeners stale for too long: the setting
# docs/links.md recommends there refreshes every 0.5 s (2.0-2.1 Hz).
LOSSY_LINK_SET = ["--set", "ETM_TMAX=0.5", "--set", "ETM_HORIZON=1.0"]
WANTED = {
    dialect.MAVLINK_MSG_ID_FORMATION_LINK_STATS,
    dialect.MAVLINK_MSG_ID_HEARTBEAT,
}


class LabGcs:
    """A ground station on the GCS port: 20 Hz heartbeats and ellipses to every FC's
    GCS-link port, and a reader of what the FCs and their bridges send back."""

    def __init__(self, sitl: SitlHandle) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", sitl.gcs_port))
        self.sock.setblocking(False)
        self.fcs = [("127.0.0.1", sitl.local_base + i) for i in range(sitl.vehicles)]
        self.mav = make_mav(255, 190)
        self.parsers: dict[tuple[int, int], object] = {}
        self.seq = 0
        self.link_stats: dict[tuple[int, int, int], list] = {}  # (sysid, direction, src)
        self.heartbeats: dict[tuple[int, int], int] = {}
        self.modes: dict[int, int] = {}  # last HEARTBEAT custom_mode of each FC
        self.datagrams = 0
        self.frames = 0

    def close(self) -> None:
        self.sock.close()

    def send(self, index: int, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.fcs[index])
        self.mav.seq = (self.mav.seq + 1) % 256

    def cycle(self) -> None:
        self.seq += 1
        for index in range(len(self.fcs)):
            self.send(
                index,
                dialect.MAVLink_heartbeat_message(
                    dialect.MAV_TYPE_GCS, dialect.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3
                ),
            )
            self.send(
                index,
                dialect.MAVLink_formation_ellipse_message(
                    self.seq, self.seq, index + 1, 1, *LAB_ELLIPSE[:2], 1.0, *LAB_ELLIPSE[2:],
                    0.0, 6.28, 0, dialect.FORMATION_ELLIPSE_FLAGS_FIT_VALID,
                ),
            )  # fmt: skip

    def drain(self) -> None:
        """Read every datagram; parse only the frames the tests look at (cheap)."""
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            self.datagrams += 1
            for frame in split_frames(data):
                self.frames += 1
                if message_id(frame) not in WANTED:
                    continue
                key = (frame[5], frame[6])  # system and component id of a MAVLink 2 frame
                parser = self.parsers.setdefault(key, make_mav(255, 190))
                for msg in parser.parse_buffer(frame) or []:
                    kind = msg.get_type()
                    if kind == "FORMATION_LINK_STATS":
                        half = (key[0], msg.direction, msg.src_system)
                        self.link_stats.setdefault(half, []).append(msg)
                    elif kind == "HEARTBEAT":
                        self.heartbeats[key] = self.heartbeats.get(key, 0) + 1
                        if key[1] == 1:
                            self.modes[key[0]] = msg.custom_mode

    def fly(self, sitl: SitlHandle, speed: float) -> None:
        """Cycle at 20 Hz of simulated time (paced on the wall) until the SITL exits."""
        period = 0.05 / speed
        next_t = time.monotonic()
        while sitl.process.poll() is None:
            self.cycle()
            self.drain()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.5:
                next_t = time.monotonic()
        self.drain()


def fly_lab(
    tmp_path: Path, *args: str, duration_s: float, params: dict[str, float] | None = None
) -> tuple[dict, LabGcs]:
    """A scripted lab run over the medium; returns the metrics JSON and the GCS's record.

    ``params`` are stored in every FC's flash before it boots (as an operator would have
    set them earlier), so that no request/reply traffic makes the run depend on timing.
    """
    flash = tmp_path / "flash"
    for sysid in range(1, 6):
        store_params(flash, sysid, params or {})
    cmd = ["--scenario", "lab", "--speed", str(SPEED), "--duration", str(duration_s), *args]
    with running_sitl(tmp_path, *cmd, flash_dir=flash) as sitl:
        gcs = LabGcs(sitl)
        try:
            gcs.fly(sitl, SPEED)
        finally:
            gcs.close()
    return sitl.metrics(), gcs


@pytest.fixture(scope="module")
def esp32_run(tmp_path_factory) -> tuple[dict, LabGcs]:
    return fly_lab(
        tmp_path_factory.mktemp("esp32"), "--links", "esp32", "--start-at", "3", duration_s=75.0
    )


@pytest.fixture(scope="module")
def esp32_straight_run(tmp_path_factory) -> tuple[dict, LabGcs]:
    return fly_lab(
        tmp_path_factory.mktemp("esp32-straight"),
        "--links", "esp32", "--set", "ETM_PRED=0", "--start-at", "3",
        duration_s=75.0,
    )  # fmt: skip


def _partition_run(tmp: Path, profile: str, *extra: str) -> tuple[dict, LabGcs]:
    start, end = PARTITION
    return fly_lab(
        tmp,
        *extra,
        "--set", f"links.profile={profile}",  # through the scenario overrides
        "--set", f"links.partitions=[[{PARTITIONED}, {start}, {end}]]",
        "--start-at", "3",
        "--metrics-from", str(RECOVERY_FROM_S),
        duration_s=PARTITION_RUN_S,
        params={"FS_ACTION": 0.0},  # fly on through a link loss (failsafe CONTINUE)
    )  # fmt: skip


@pytest.fixture(scope="module")
def esp32_partition_run(tmp_path_factory) -> tuple[dict, LabGcs]:
    return _partition_run(tmp_path_factory.mktemp("esp32-partition"), "esp32")


@pytest.fixture(scope="module")
def degraded_run(tmp_path_factory) -> tuple[dict, LabGcs]:
    return _partition_run(tmp_path_factory.mktemp("degraded"), "degraded", *LOSSY_LINK_SET)


def _path_within_threshold(rows: list[dict]) -> None:
    for r in rows:
        assert r["samples"] > 2500, r  # > 25 s in the window
        assert r["max_path_error_m"] <= THRESHOLDS.path_error_m, r


def _arc_within_threshold(rows: list[dict]) -> None:
    for r in rows:
        assert r["max_arc_error_m"] <= THRESHOLDS.arc_error_m, r


# --------------------------------------------------------------------------- esp32
def test_esp32_formation_holds_the_path_threshold_and_the_issue_arc_bound(esp32_run) -> None:
    """The shipped lab controller over esp32 links: path within the lab threshold, the
    cooperative arc error within the issue's 0.5 m (seed 0: 0.03-0.11 m; docs/links.md)."""
    metrics, _ = esp32_run
    rows = metrics["followers"]
    assert [r["id"] for r in rows] == [2, 3, 4, 5]
    _path_within_threshold(rows)
    for r in rows:
        assert r["max_arc_error_m"] <= 0.5, r
        assert r["rms_arc_error_m"] <= THRESHOLDS.arc_error_m / 2, r
        assert r["neighbour_estimate_error_max_m"] < THRESHOLDS.neighbour_error_m
    assert all(e["malformed"] == 0 for e in metrics["endpoints"])
    links = metrics["links"]
    assert links["mode"] == "medium" and {v["profile"] for v in links["vehicles"]} == {"esp32"}


def test_esp32_formation_meets_the_lab_arc_threshold_with_the_turn_predictor(esp32_run) -> None:
    """The shipped lab controller (constant-turn predictor, a broadcast at least every
    ETM_TMAX = 0.7 s, along-path prediction at u0 past ETM_HORIZON = 0.8 s) repairs what a lost
    broadcast leaves stale: the lab's arc threshold holds over esp32 links."""
    rows = esp32_run[0]["followers"]
    _arc_within_threshold(rows)
    for r in rows:  # lost broadcasts are visible in what the listeners hold, and bounded
        assert r["neighbour_held_arc_error_max_m"] < 3 * THRESHOLDS.neighbour_error_m, r


def test_esp32_formation_meets_the_lab_thresholds_with_the_straight_predictor(
    esp32_straight_run,
) -> None:
    metrics, _ = esp32_straight_run
    rows = metrics["followers"]
    _path_within_threshold(rows)
    _arc_within_threshold(rows)
    for r in rows:
        assert r["neighbour_estimate_error_max_m"] < THRESHOLDS.neighbour_error_m


def test_metrics_have_the_trigger_rate_and_the_delivered_rate(esp32_run) -> None:
    metrics, _ = esp32_run
    for r in metrics["followers"]:
        assert r["listeners"] >= 1
        assert 0.5 < r["trigger_rate_hz"] < 10.0, r
        # two hops of ~2.4 % loss each: ~95 % of the broadcasts reach each listener (the
        # window's edges can count one broadcast more or less than the triggers)
        assert 0.85 < r["delivery_ratio"] <= 1.05, r
        assert r["delivered_rate_hz"] == pytest.approx(r["trigger_rate_hz"] * r["delivery_ratio"])
        assert r["delivered_to_listeners_hz"] == pytest.approx(
            r["delivered_rate_hz"] * r["listeners"]
        )
    vehicles = metrics["links"]["vehicles"]
    assert all(v["broadcasts_sent"] > 50 for v in vehicles)  # the leader too
    assert 0 < metrics["links"]["airtime_utilisation"] < 0.2


def test_link_stats_reach_the_gcs_port_with_plausible_counts(esp32_run) -> None:
    metrics, gcs = esp32_run
    final = {v["sysid"]: v for v in metrics["links"]["vehicles"]}
    from_v = dialect.FORMATION_LINK_DIRECTION_FROM_VEHICLE
    to_v = dialect.FORMATION_LINK_DIRECTION_TO_VEHICLE
    for sysid in range(1, 6):
        halves = [
            ("uplink", (sysid, from_v, sysid), (sysid, 0)),
            ("downlink", (sysid, to_v, 255), (255, sysid)),
        ]
        if sysid > 1:  # the leader hears nobody
            halves.append(("grouplink", (sysid, to_v, 0), (0, sysid)))
        for half, key, ends in halves:
            reports = gcs.link_stats[key]
            assert len(reports) > 60, half  # 1 Hz for 75 s, a few lost on the way
            last = reports[-1]
            assert last.link_id == sysid - 1 and (last.src_system, last.dst_system) == ends
            assert [r.sent for r in reports] == sorted(r.sent for r in reports)  # cumulative
            assert 0 < last.delivered <= last.sent <= final[sysid][half]["datagrams_sent"]
            assert last.sent - last.delivered >= last.lost
            assert 0.0 <= last.loss_rate < 0.1
            assert 1.0 < last.latency_p50 <= last.latency_p99 < 100.0
            assert last.delivered >= final[sysid][half]["datagrams_delivered"] - 300
        down = gcs.link_stats[(sysid, to_v, 255)][-1]
        assert down.delivered > 40 * 60  # 20 Hz heartbeat + ellipse for 70+ s
        assert down.lost > 0 and gcs.link_stats[(sysid, from_v, sysid)][-1].lost > 0
    assert not any(c == BRIDGE_COMPONENT_ID for _, c in gcs.heartbeats)  # no bridge HEARTBEAT
    assert all(gcs.heartbeats.get((s, 1), 0) > 60 for s in range(1, 6))
    assert gcs.frames > 1.3 * gcs.datagrams  # bridge batching: several messages per datagram


# --------------------------------------------------------------------------- partitions
def test_partitioned_follower_recovers_within_the_lab_thresholds_on_esp32(
    esp32_partition_run,
) -> None:
    """A 5 s partition of follower F2 (sysid 3): it flies on by itself (failsafe CONTINUE),
    and from 10 s after the partition it is back within the lab thresholds (seed 0:
    0.11 m). Since its listeners advance it at u0 once a refresh
    is missing (ETM_HORIZON 0.8 s) the partition costs little (seed 0: 0.14 m over the
    whole run; 1.1 m when they moved it on at its sampled arc rate after 1.4 s)."""
    metrics, gcs = esp32_partition_run
    whole = {r["id"]: r for r in metrics["followers"]}
    recovery = {r["id"]: r for r in metrics["followers_from"]["followers"]}
    # (that a partition drops everything of that FC is tests/test_medium.py's)
    assert whole[PARTITIONED]["max_arc_error_m"] <= 0.5
    _path_within_threshold([whole[PARTITIONED], recovery[PARTITIONED]])
    _arc_within_threshold([recovery[PARTITIONED]])
    for r in recovery.values():
        assert r["max_arc_error_m"] <= 0.5, r  # the others: the issue's bound
    assert gcs.modes == dict.fromkeys(range(1, 6), dialect.FORMATION_CUSTOM_MODE_MISSION)


def test_degraded_links_keep_the_formation_bounded_through_a_partition(degraded_run) -> None:
    """About 20 % bursty loss per hop and a 5 s partition of one follower: every follower
    stays in formation and on its lane (path threshold) the whole time; the cooperative
    arc error is large but bounded (docs/links.md)."""
    metrics, gcs = degraded_run
    rows = metrics["followers"]
    _path_within_threshold(rows)
    for r in rows:  # formation from ~6 s, metrics 30 s later: no follower ever left it
        assert r["samples"] > (PARTITION_RUN_S - 6.0 - 30.0 - 1.0) * 100, r
        assert r["max_arc_error_m"] < 4.0, r  # less than a quarter of the ~16 m ellipse
        assert 0.35 < r["delivery_ratio"] < 0.85, r  # two lossy hops of ~20 % each
    mission = dialect.FORMATION_CUSTOM_MODE_MISSION
    assert gcs.modes == dict.fromkeys(range(1, 6), mission)  # no failsafe: it would HOLD
    assert metrics["links"]["partitions"] == [[PARTITIONED, *PARTITION]]


def test_degraded_partitioned_follower_recovers(degraded_run) -> None:
    """After the partition the follower is heard again, hears again, and flies its lane."""
    metrics, gcs = degraded_run
    cut = metrics["links"]["vehicles"][PARTITIONED - 1]
    assert cut["uplink"]["down_drops"] > 100  # ~40 messages/s for 5 s, batched
    assert cut["downlink"]["down_drops"] > 0.75 * 5 * 40  # 40 GCS datagrams/s (wall-paced)
    assert cut["grouplink"]["down_drops"] > 0
    recovery = metrics["followers_from"]
    assert recovery["from_s"] == RECOVERY_FROM_S
    _path_within_threshold(recovery["followers"])
    for r in recovery["followers"]:
        assert r["trigger_rate_hz"] > 0.5 and r["delivered_rate_hz"] > 0.3, r
    # The GCS hears nothing from the vehicle's bridge during the partition, then again.
    key = (PARTITIONED, dialect.FORMATION_LINK_DIRECTION_FROM_VEHICLE, PARTITIONED)
    times = [r.time_usec / 1e6 for r in gcs.link_stats[key]]
    assert not [t for t in times if PARTITION[0] + 0.05 < t < PARTITION[1]]
    # 1 Hz reports for the 44 s after it over a lossy, bursty uplink (about 35 arrive;
    # 29 in a run on a loaded machine): heard again, regularly.
    assert len([t for t in times if t > PARTITION[1] + 1.0]) > 15


def test_degraded_arc_error_recovers_after_the_partition(degraded_run) -> None:
    """From 10 s after the partition every follower is back within the issue's 0.5 m arc
    bound, with its RMS within the lab threshold (seed 0 in process, LOSSY_LINK_SET: max
    0.07-0.19 m, on links that lose 35-55 % of the broadcasts per listener; docs/links.md,
    "Measured")."""
    for r in degraded_run[0]["followers_from"]["followers"]:
        assert r["max_arc_error_m"] <= 0.5, r
        assert r["rms_arc_error_m"] <= THRESHOLDS.arc_error_m, r


# --------------------------------------------------------------------------- API bypass
def test_api_bypass_keeps_api_port_traffic_off_the_links(tmp_path: Path) -> None:
    """With --api-bypass the API port gets each FC packet at once, alone and lossless; the
    GCS link still crosses the (here degraded) medium."""
    args = ["--scenario", "lab", "--links", "degraded", "--api-bypass", "--duration", "12"]
    with running_sitl(tmp_path, *args, "--speed", "4") as sitl:
        api = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        api.bind(("127.0.0.1", 0))
        api.settimeout(0.2)
        mav = make_mav(255, 190)
        heartbeat = dialect.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
        frames_per_datagram = []
        fc_heartbeats = 0
        while sitl.process.poll() is None:
            api.sendto(heartbeat, ("127.0.0.1", sitl.api_port(2)))
            try:
                data, _ = api.recvfrom(65535)
            except TimeoutError:
                continue
            frames = split_frames(data)
            frames_per_datagram.append(len(frames))
            fc_heartbeats += sum(1 for f in frames if message_id(f) == 0)
        api.close()
    metrics = sitl.metrics()
    assert metrics["links"]["api_bypass"] is True
    assert set(frames_per_datagram) == {1}  # no bridge batching on the API port
    assert fc_heartbeats >= 10  # one a simulated second, none lost
    down = metrics["links"]["vehicles"][1]["downlink"]
    assert down["messages_sent"] == 0  # the API heartbeats never entered the link
