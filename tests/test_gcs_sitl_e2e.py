"""End to end: ``formation gcs`` and ``formation sitl`` as real subprocesses.

The SITL streams its emulated Vicon (UDP Object Stream, 120 Hz of simulated time) to the
ground station, which fuses it, fits the leader's ellipse and sends the fit at 20 Hz and
every vehicle's pose at 40 Hz over the emulated esp32 links; the FCs fuse only those poses
(``--vision mavlink``). The ground station is given a mission ellipse away from the
scenario's (centre +0.3/-0.2 m, rotated 0.1 rad): the leader flies that one, so the
ellipse the followers end up flying can only have come from the fit.

The arc error of this run is not reproducible: which broadcasts the esp32 link model loses,
and when the ground station's streams arrive between the SITL's ticks, follow the wall
clock, so its bound comes from the measured spread: 11 runs of this flight with the lab
defaults of issue 17 (k3 1.6 1/m; a neighbour whose 0.7 s refresh is missing advanced at
u0 from ETM_HORIZON = 0.8 s) gave a worst follower's max e_h of 0.097-0.178 m, mean
0.122 m, standard deviation 0.024 m, 10 of the 11 within the lab's 0.15 m threshold, every
follower at 1.44-1.51 Hz; the bound is the mean plus 3 standard deviations. Before (k3 2.4,
ETM_HORIZON 1.4 s at the neighbour's sampled arc rate) 20 runs gave 0.100-0.226 m, 13 of
them above 0.15 m, and the bound was 0.31 m; the error came from missed refreshes,
predicted on at the arc rate of the moment, in F2's seven-term e_h (docs/gcs.md, section
8). A run that falls behind real time on an overloaded machine is cut short by the
timeout and fails the sample count, not the bound.
"""

from __future__ import annotations

import json
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from sitl_harness import free_port_block, running_sitl

from formation_sitl.testing.gcs_process import start_gcs_process
from sitl.batch.metrics import follower_metrics
from sitl.batch.run import run_batch
from sitl.scenario import load_scenario

MISSION = (0.3, -0.2, 3.0, 2.0, 0.1, 1.5)  # cx, cy, a, b, rotation, altitude
SPEED = 2.0
DURATION_S = 80.0
E2E_ARC_M = 0.2  # every follower's max e_h: mean + 3 sd of 11 runs (module doc)
MAX_RATE_HZ = 2.0  # broadcasts per follower (issue 17)


@contextmanager
def running_gcs(tmp: Path, mav_port: int, vicon_port: int, *args: str) -> Iterator[Path]:
    """``formation gcs`` for the duration of the block; yields its status JSON path, which
    is written when it stops (it must stop cleanly)."""
    status = tmp / f"gcs-status-{mav_port}.json"
    proc, lines = start_gcs_process(
        "--port", str(mav_port), "--vicon-port", str(vicon_port),
        "--status-json", str(status), *args,
    )  # fmt: skip
    try:
        yield status
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        code = proc.wait(30.0)
    assert code == 0, "\n".join(lines)


def fly_with_gcs(tmp: Path, speed: float, duration_s: float) -> tuple[dict, dict]:
    """A scripted lab run (autostart at 2 s) under the real ground station, esp32 links."""
    base = free_port_block(2)
    mav_port, vicon_port = base, base + 1
    mission = ",".join(f"{v:g}" for v in MISSION)
    sitl_args = [
        "--scenario", "lab", "--links", "esp32", "--vision", "mavlink",
        "--gcs-port", str(mav_port), "--vicon-port", str(vicon_port),
        "--start-at", "2", "--speed", str(speed), "--duration", str(duration_s),
    ]  # fmt: skip
    with (
        running_gcs(tmp, mav_port, vicon_port, "--mission", mission) as status_path,
        running_sitl(tmp, *sitl_args) as sitl,
    ):
        sitl.process.wait(timeout=duration_s / speed + 120.0)
    return sitl.metrics(), json.loads(status_path.read_text())


@pytest.fixture(scope="module")
def gcs_run(tmp_path_factory) -> tuple[dict, dict]:
    return fly_with_gcs(tmp_path_factory.mktemp("gcs-e2e"), SPEED, DURATION_S)


@pytest.fixture(scope="module")
def batch_lab() -> list[dict]:
    return follower_metrics(run_batch(load_scenario("lab"), seed=0))


@pytest.mark.slow
def test_followers_fly_the_gcs_fitted_ellipse_within_the_batch_accuracy(gcs_run, batch_lab) -> None:
    metrics, status = gcs_run
    worst_path = max(m["max_path_error_after_30s_m"] for m in batch_lab)
    rows = metrics["followers"]
    assert [r["id"] for r in rows] == [2, 3, 4, 5]
    sent = status["ellipse"]["last_sent"]
    assert sent["flags"] & 1  # FIT_VALID
    for r in rows:
        assert r["samples"] > 3000, r  # > 30 s in formation after the first 30 s
        assert r["max_path_error_m"] <= 1.2 * worst_path, (r, worst_path)
        # over esp32 links, varying from run to run (module doc): the bound of its spread
        assert r["max_arc_error_m"] <= E2E_ARC_M, r
        assert r["trigger_rate_hz"] <= MAX_RATE_HZ, r
        flown = r["commanded_ellipse"]
        # the ellipse the follower flew is the ground station's fit ...
        assert flown["center_x_m"] == pytest.approx(sent["center_x"], abs=0.005)
        assert flown["center_y_m"] == pytest.approx(sent["center_y"], abs=0.005)
        assert flown["semi_major_m"] == pytest.approx(sent["semi_major"], abs=0.005)
        assert flown["semi_minor_m"] == pytest.approx(sent["semi_minor"], abs=0.005)
        # ... of the leader's track on the mission ellipse, not the scenario's truth (0, 0)
        cx, cy, a, b, rot, _ = MISSION
        assert flown["center_x_m"] == pytest.approx(cx, abs=0.02)
        assert flown["center_y_m"] == pytest.approx(cy, abs=0.02)
        assert flown["semi_major_m"] == pytest.approx(a, abs=0.03)
        assert flown["semi_minor_m"] == pytest.approx(b, abs=0.03)
        assert flown["rotation_rad"] == pytest.approx(rot, abs=0.01)


@pytest.mark.slow
def test_forwarded_poses_keep_every_estimate_within_a_centimetre(gcs_run) -> None:
    metrics, status = gcs_run
    rows = metrics["estimators"]
    assert [r["id"] for r in rows] == [1, 2, 3, 4, 5]
    for r in rows:
        assert r["samples"] > 5000, r
        assert r["rms_m"] <= 0.01, r
    assert metrics["vicon"]["frames"] >= 120 * (DURATION_S - 1)
    poses = status["poses"]
    assert all(poses["sent"][str(s)] > 30 * DURATION_S for s in range(1, 6)), poses


@pytest.mark.slow
def test_uplink_runs_at_20_hz_of_simulated_time_at_speed_10(tmp_path: Path) -> None:
    metrics, status = fly_with_gcs(tmp_path, 10.0, 30.0)
    assert status["clock"]["to_mocap"] >= 1  # the GCS ran on the Vicon frame clock
    assert status["ellipse"]["rate_hz_gcs_time"] == pytest.approx(20.0, abs=0.2)
    for fc in metrics["endpoints"]:
        # esp32 links lose ~1-2 % of the packets on the way
        assert fc["ellipse_rate_hz"] == pytest.approx(20.0, rel=0.05), fc
