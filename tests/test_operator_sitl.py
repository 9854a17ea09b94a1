"""The operator services against five real SITL vehicles over UDP (ideal links).

One SITL subprocess for the module (speed 4: take-off and landing are quicker; nothing
here depends on wall-clock timing). The operator is the real client: its own socket,
the vehicles' API ports, the mission, parameter and command protocols.
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
from operator_helpers import big_mission
from pymavlink import mavparm
from sitl_harness import running_sitl

from firmware_model.ellipse import Ellipse
from firmware_model.mavlink import dialect
from gcs.operator import FormationMission, Operator, OperatorThread
from gcs.operator.mission_client import same_mission

SPEED = 4.0
ALL = [1, 2, 3, 4, 5]
LAB = FormationMission(Ellipse(0.0, 0.0, 3.0, 2.0, 0.0), 1.5, 0.5)
CLI = [sys.executable, "-m", "formation_cli.main"]


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    with running_sitl(
        tmp_path_factory.mktemp("op"), "--scenario", "lab", "--speed", str(SPEED)
    ) as s:
        yield s


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 120.0))


async def connect(sitl) -> Operator:
    return await Operator.connect(api_base=sitl.api_base)


def test_hundred_item_mission_to_all_five_and_back(sitl) -> None:
    items = big_mission(100)

    async def body():
        op = await connect(sitl)
        try:
            seen: dict[int, list[int]] = {k: [] for k in ALL}
            t0 = time.perf_counter()
            results = await op.upload_mission(items, "all", lambda k, d, n: seen[k].append(d))
            elapsed = time.perf_counter() - t0
            stored = {k: await op.download_mission(k) for k in ALL}
            return results, elapsed, seen, stored
        finally:
            await op.close()

    results, elapsed, seen, stored = run(body())
    assert all(r.ok and r.items == 100 for r in results.values()), results
    for k in ALL:
        assert seen[k][-1] == 100 and seen[k] == sorted(seen[k]), "progress is monotonic"
        assert same_mission(stored[k], items), f"vehicle {k} holds another mission"
    print(f"100 items to 5 vehicles in {elapsed:.3f} s (benchmark: bench_operator.py)")


def test_formation_mission_with_defaults_gives_each_vehicle_its_own(sitl) -> None:
    async def body():
        op = await connect(sitl)
        try:
            results = await op.upload_mission(LAB)
            return results, {k: await op.download_mission(k) for k in ALL}
        finally:
            await op.close()

    results, stored = run(body())
    assert all(r.ok for r in results.values()), results
    for k in ALL:
        assert same_mission(stored[k], LAB.to_items(k))
    assert [stored[k][1].param2 for k in ALL] == [0.0, -0.5, -0.5, -1.0, -1.0], "lab slots"


def test_assign_slots_gives_the_places_of_least_travel_from_the_positions(sitl) -> None:
    mission = replace(LAB, assign_slots=True)

    async def body():
        op = await connect(sitl)
        try:
            missing = await op.wait_until(lambda v: "LOCAL_POSITION_NED" in v.last, "all", 10.0)
            assert not missing, missing
            positions = op.positions(ALL)
            results = await op.upload_mission(mission)
            return positions, results, {k: await op.download_mission(k) for k in ALL}
        finally:
            await op.close()

    positions, results, stored = run(body())
    assert all(r.ok for r in results.values()), results
    assigned = mission.with_assigned_places(positions)
    for k in ALL:
        assert same_mission(stored[k], assigned.to_items(k))
    places = sorted((stored[k][1].param1, stored[k][1].param2) for k in ALL)
    assert places == sorted((LAB.lane_m(k), LAB.slot_m(k)) for k in ALL), "the same places"


def test_upload_cancelled_midway_keeps_every_previous_mission(sitl) -> None:
    new = big_mission(100)

    async def body():
        op = await connect(sitl)
        try:
            assert all(r.ok for r in (await op.upload_mission(LAB)).values())
            progress = {k: 0 for k in ALL}
            at_cancel: dict[int, int] = {}
            task: asyncio.Task | None = None

            def on_progress(k: int, done: int, total: int) -> None:
                progress[k] = done
                if done >= 50 and not at_cancel and task is not None:
                    at_cancel.update(progress)
                    task.cancel()  # the operator stops in the middle of the transfer

            task = asyncio.ensure_future(op.upload_mission(new, "all", on_progress))
            with pytest.raises(asyncio.CancelledError):
                await task
            stored = {k: await op.download_mission(k) for k in ALL}
            again = await op.upload_mission(LAB, [2])  # the vehicle is not stuck
            return at_cancel, stored, again
        finally:
            await op.close()

    at_cancel, stored, again = run(body())
    assert max(at_cancel.values()) < 100, f"no upload had finished: {at_cancel}"
    for k in ALL:
        assert same_mission(stored[k], LAB.to_items(k)), f"vehicle {k} lost its mission"
    assert again[2].ok and again[2].detail == "accepted"


def test_parameters_download_set_and_files(sitl, tmp_path: Path) -> None:
    async def body():
        op = await connect(sitl)
        try:
            full = {k: await op.fetch_params(k) for k in ALL}
            counts = {k: op.params.known(k).count for k in ALL}
            k1 = await op.get_param(2, "FORM_K1")
            ok = await op.set_param([2, 3], "FORM_K1", 1.5)
            bad = await op.set_param(2, "FORM_K1", -1.0)  # below the range: rejected
            after = await op.get_param(2, "FORM_K1")
            ok_int = await op.set_param(2, "FS_ACTION", 2)
            back = await op.set_param([2, 3], "FORM_K1", k1)
            await op.set_param(2, "FS_ACTION", full[2]["FS_ACTION"])
            return full, counts, k1, ok, bad, after, ok_int, back
        finally:
            await op.close()

    full, counts, k1, ok, bad, after, ok_int, back = run(body())
    for k in ALL:
        assert len(full[k]) == counts[k] and counts[k] >= 35, "every index, once"
    assert full[2]["FORM_K1"] == pytest.approx(k1)
    assert full[1]["FORM_LANE"] == 0.0 and full[3]["FORM_LANE"] == 0.5, "the lab lanes"
    assert all(r.ok and r.value == pytest.approx(1.5) for r in ok.values()), ok
    assert not bad[2].ok and bad[2].value == pytest.approx(1.5) and "kept" in bad[2].detail
    assert after == pytest.approx(1.5)
    assert ok_int[2].ok and ok_int[2].value == 2.0
    assert all(r.ok for r in back.values())

    # the CLI: save in both formats, change, load back, diff
    target = ["--api-base", str(sitl.api_base), "--vehicle", "2"]
    parm, qgc = tmp_path / "v2.parm", tmp_path / "v2.params"
    for path in (parm, qgc):
        done = subprocess.run(
            [*CLI, "param", "save", str(path), *target], capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr
    mavproxy_view = mavparm.MAVParmDict()
    assert mavproxy_view.load(str(parm)) and len(mavproxy_view) == counts[2]
    assert mavproxy_view["FORM_K1"] == pytest.approx(k1)
    assert qgc.read_text().splitlines()[5].startswith("2\t1\tFORM_U0\t")
    set_done = subprocess.run(
        [*CLI, "param", "set", "FORM_K2", "0.75", *target], capture_output=True, text=True
    )
    assert set_done.returncode == 0, set_done.stdout + set_done.stderr
    diff = subprocess.run(
        [*CLI, "param", "diff", "--against", str(parm), *target], capture_output=True, text=True
    )
    assert diff.returncode == 0 and "1 of" in diff.stdout and "FORM_K2" in diff.stdout, diff.stdout
    load = subprocess.run(
        [*CLI, "param", "load", str(qgc), *target], capture_output=True, text=True
    )
    assert load.returncode == 0 and "1 changed" in load.stdout, load.stdout + load.stderr
    diff = subprocess.run(
        [*CLI, "param", "diff", "--against", str(parm), *target], capture_output=True, text=True
    )
    assert "0 of" in diff.stdout, diff.stdout
    unknown = tmp_path / "unknown.parm"
    unknown.write_text("FORM_K1 1.0\nNO_SUCH_PARAM 2\n")
    refused = subprocess.run(
        [*CLI, "param", "load", str(unknown), *target], capture_output=True, text=True
    )
    assert refused.returncode == 2 and f"{unknown}:2: NO_SUCH_PARAM" in refused.stderr


def test_commands_report_per_vehicle(sitl) -> None:
    async def body():
        op = await connect(sitl)
        try:
            out = {"arm": await op.arm([1, 2])}
            out["takeoff"] = await op.takeoff([1, 2], altitude_m=0.6)
            out["refused"] = await op.takeoff(3)  # not armed
            out["hold"] = await op.set_mode("HOLD", [1, 2])
            out["bad_mode"] = await op.set_mode("RTL", 3)  # on the ground: not airborne
            out["land"] = await op.land([1, 2])
            out["reboot"] = await op.reboot(4)
            silent = await op.wait_heartbeats("all", 5.0)
            armed = await op.wait_until(lambda v: not v.armed, [1, 2], 5.0)
            return out, silent, armed
        finally:
            await op.close()

    out, silent, armed = run(body())
    for name in ("arm", "takeoff", "hold", "land"):
        assert all(r.ok and r.result == 0 for r in out[name].values()), (name, out[name])
    refused = out["refused"][3]
    assert not refused.ok and refused.result == dialect.MAV_RESULT_DENIED
    assert "not armed" in refused.detail, refused.detail
    assert not out["bad_mode"][3].ok and out["bad_mode"][3].result == dialect.MAV_RESULT_DENIED
    assert out["reboot"][4].ok
    assert silent == []
    assert armed == [], "landed and disarmed (the heartbeats say so)"


def test_cli_exit_codes(sitl) -> None:
    base = ["--api-base", str(sitl.api_base)]
    partial = subprocess.run(
        [*CLI, "cmd", "disarm", "--vehicle", "2,6", "--count", "6", *base],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert partial.returncode == 1, partial.stdout + partial.stderr
    assert "vehicle 2: ok" in partial.stdout and "vehicle 6: FAILED" in partial.stdout
    unknown = subprocess.run(
        [*CLI, "cmd", "arm", "--vehicle", "9", *base], capture_output=True, text=True
    )
    assert unknown.returncode == 2 and "not in the address map" in unknown.stderr
    usage = subprocess.run([*CLI, "cmd", "fly"], capture_output=True, text=True)
    assert usage.returncode == 2


def test_operator_thread_for_synchronous_callers(sitl) -> None:
    with OperatorThread.start(api_base=sitl.api_base) as ot:
        results = ot.call(lambda op: op.upload_mission(LAB, [5]), timeout_s=30)
        stored = ot.call(lambda op: op.download_mission(5), timeout_s=30)
        value = ot.run(ot.op.get_param(5, "FORM_SLOT"), 10)
        assert ot.call(lambda op: op.wait_heartbeats([5], timeout_s=5.0), 10) == []
        assert ot.op.vehicle_state(5) is not None
    assert results[5].ok and same_mission(stored, LAB.to_items(5))
    assert value == pytest.approx(-1.0)
