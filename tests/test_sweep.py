"""Sweeps (``formation sim ... --out FILE``): designs, rows, Parquet, resume, Dask."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from sitl_harness import free_port_block

from sitl.batch.design import (
    DesignError,
    MissingExtraError,
    build_design,
    chunk_seed,
    chunk_sizes,
    parse_grid,
    parse_random,
)
from sitl.batch.metrics import METRIC_KEYS, follower_metrics
from sitl.batch.run import run_batch
from sitl.batch.sweep import dask_client, metric_column, run_sweep
from sitl.batch.sweep_store import SweepStore

SHORT = ["duration_s=40"]
"""Short paper runs: the metrics exist (after 30 s), a run takes tens of ms."""
PROCESS_TIMEOUT_S = 300.0


def _formation(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formation_cli.main", *args],
        capture_output=True,
        text=True,
        timeout=PROCESS_TIMEOUT_S,
        cwd=cwd,
    )


# ------------------------------------------------------------------ the design


def test_grid_and_random_axes_parse_and_combine() -> None:
    assert parse_grid("FORM_K1=[0.03, 0.05]").values == (0.03, 0.05)
    assert parse_grid("wind.scale=0:2:5").values == (0.0, 0.5, 1.0, 1.5, 2.0)
    assert parse_grid('topology=["paper", "chain"]').values == ("paper", "chain")
    ranged = parse_random("wind.gust_std_mps=0:0.5")
    assert (ranged.low, ranged.high) == (0.0, 0.5)
    grid = [parse_grid("FORM_K1=[0.03, 0.05]"), parse_grid("wind.scale=[0.5, 1]")]
    design = build_design("paper", SHORT, grid, [ranged], 3, 4, 2, seed=7)
    assert len(design.values) == 2 * 2 * 3
    assert {(v["FORM_K1"], v["wind.scale"]) for v in design.values} == {
        (0.03, 0.5),
        (0.03, 1),
        (0.05, 0.5),
        (0.05, 1),
    }
    gusts = [v["wind.gust_std_mps"] for v in design.values]
    assert all(0.0 <= g <= 0.5 for g in gusts) and len(set(gusts)) == 3
    for values, scenario in zip(design.values, design.scenarios, strict=True):
        assert scenario.control["FORM_K1"] == values["FORM_K1"]
        assert scenario.wind.scale == values["wind.scale"]
        assert scenario.wind.gust_std_mps == values["wind.gust_std_mps"]
        assert scenario.duration_s == 40
    assert design.total_runs == 12 * 4
    again = build_design("paper", SHORT, grid, [ranged], 3, 4, 2, seed=7)
    assert again.identity == design.identity
    other = build_design("paper", SHORT, grid, [ranged], 3, 4, 2, seed=8)
    assert other.identity != design.identity
    assert [v["wind.gust_std_mps"] for v in other.values] != gusts


@pytest.mark.parametrize(
    ("grid", "random", "message"),
    [
        (["wind.speed=[1, 2]"], [], "wind.speed: unknown key"),
        (["FORM_K9=[1, 2]"], [], "paper.toml: FORM_K9: unknown key"),
        (["wind.scale=[0.5, 11]"], [], "design point 1 (wind.scale=11): paper.toml: wind.scale"),
        (["wind.scale=[0.5, nan]"], [], "--grid wind.scale: nan is not a finite number"),
        (["wind.scale=nan:1:3"], [], "--grid wind.scale: 'nan' is not a finite number"),
        (["wind.scale=0:1:1"], [], "COUNT must be an integer in 2..10000"),
        (['topology=["chain", 1]'], [], "--grid topology: the values mix types (int, str)"),
        (["wind.scale=0.5"], [], "--grid wind.scale: expected [v1, v2, ...] or LOW:HIGH:COUNT"),
        ([], ["wind.scale=0:inf"], "--random wind.scale: 'inf' is not a finite number"),
        ([], ["wind.scale=2:1"], "--random wind.scale: LOW must be below HIGH"),
        ([], ["wind.scale=1:12"], "--random wind.scale=12.0: paper.toml: wind.scale: must be"),
        (['links.profile=["esp32", "degraded"]'], [], "--grid links.profile: not a batch sweep"),
        (["FORM_U0=[0.5, 1]"], [], "--grid FORM_U0: the key is also given by --set"),
    ],
)
def test_an_invalid_design_is_an_error_naming_the_key(grid, random, message) -> None:
    with pytest.raises(DesignError) as error:
        build_design(
            "paper",
            [*SHORT, "control.FORM_U0=20"],
            [parse_grid(g) for g in grid],
            [parse_random(r) for r in random],
            2 if random else 0,
            1,
            250,
            seed=0,
        )
    assert message in str(error.value)


def test_chunks_are_balanced_and_never_a_lone_nominal_run() -> None:
    assert chunk_sizes(1, 250) == [1]
    for runs in (2, 3, 5, 251, 999, 1000, 10_000):
        for chunk in (2, 3, 250):
            sizes = chunk_sizes(runs, chunk)
            assert sum(sizes) == runs
            assert min(sizes) >= 2 and max(sizes) - min(sizes) <= 1
            assert max(sizes) <= max(chunk, 3)
    seeds = {chunk_seed(0, p, c) for p in range(20) for c in range(20)}
    assert len(seeds) == 400 and all(0 <= s < 2**63 for s in seeds)


# ------------------------------------------------------------------ rows and the file


def test_a_row_is_the_run_of_run_batch_with_its_seed(tmp_path: Path) -> None:
    design = build_design("paper", SHORT, [parse_grid("FORM_K1=[0.03, 0.06]")], [], 0, 5, 3, 4)
    store = SweepStore(tmp_path / "s.parquet", design)
    run_sweep(design, store)
    table = store.finish().to_pylist()
    assert len(table) == 10 and not (tmp_path / "s.parquet.parts").exists()
    assert [(r["point"], r["chunk"], r["run"]) for r in table[:5]] == [
        (0, 0, 1),
        (0, 0, 2),
        (0, 0, 3),
        (0, 1, 1),
        (0, 1, 2),
    ]
    row = table[8]  # point 1, its second chunk (2 runs), run 1
    assert (row["point"], row["chunk"], row["run"], row["FORM_K1"]) == (1, 3, 1, 0.06)
    again = run_batch(design.scenarios[1], runs=2, seed=row["seed"], record=False)
    for follower in follower_metrics(again, 1):
        for metric in METRIC_KEYS:
            assert row[metric_column(follower["id"], metric)] == follower[metric]
    meta = pq.read_schema(tmp_path / "s.parquet").metadata[b"formation.sweep"]
    assert b'"grid": {"FORM_K1": [0.03, 0.06]}' in meta


def test_the_store_refuses_another_sweeps_file_or_parts(tmp_path: Path) -> None:
    out = tmp_path / "s.parquet"
    design = build_design("paper", SHORT, [], [], 0, 4, 2, seed=1)
    other = build_design("paper", SHORT, [], [], 0, 4, 2, seed=2)
    SweepStore(out, design)  # parts folder and its sweep.json
    with pytest.raises(ValueError, match="s.parquet.parts holds the parts of another sweep"):
        SweepStore(out, other)
    store = SweepStore(out, design)
    run_sweep(design, store)
    store.finish()
    with pytest.raises(ValueError, match="s.parquet exists and holds another sweep"):
        SweepStore(out, other)
    assert SweepStore(out, design).complete


def test_the_sweep_packages_are_an_extra_that_says_how_to_install_it(monkeypatch) -> None:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    project = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    extras = project["project"]["optional-dependencies"]
    names = {d.split(">")[0].split("=")[0] for d in extras["sweep"]}
    assert names == {"dask", "distributed", "pyarrow"}
    assert "formation-sitl[sweep]" in extras["test"]  # the suite runs these tests
    assert not any(d.startswith(tuple(names)) for d in project["project"]["dependencies"])
    design = build_design("paper", SHORT, [], [], 0, 2, 2, seed=0)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'formation-sitl\[sweep\]'"):
        SweepStore(Path("unused.parquet"), design)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with (
        pytest.raises(MissingExtraError, match="a distributed sweep needs dask.distributed"),
        dask_client(1, None),
    ):
        pass


# ------------------------------------------------------------------ the command


SWEEP = [
    "sim",
    "paper",
    "--set",
    "duration_s=40",
    "--grid",
    "FORM_K2=[1.5, 2.5]",
    "--runs",
    "24",
    "--chunk-runs",
    "2",
    "--seed",
    "3",
    "--no-progress",
]
"""2 points x 12 chunks of 2 runs: long enough to be interrupted after a few chunks."""


def _sweep(out: Path, *extra: str) -> subprocess.CompletedProcess:
    done = _formation(*SWEEP, "--out", str(out), *extra, cwd=out.parent)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Traceback" not in done.stdout + done.stderr
    return done


def _interrupt(out: Path, how: signal.Signals) -> subprocess.CompletedProcess:
    """Start the sweep, stop it with ``how`` once a part is written, then resume it."""
    process = subprocess.Popen(
        [sys.executable, "-m", "formation_cli.main", *SWEEP, "--out", str(out)],
        cwd=out.parent,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    parts = out.with_name(out.name + ".parts")
    deadline = time.monotonic() + PROCESS_TIMEOUT_S
    while not list(parts.glob("part-*.parquet")):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no part written"
        time.sleep(0.01)
    os.kill(process.pid, how)
    stdout, stderr = process.communicate(timeout=PROCESS_TIMEOUT_S)
    assert not out.exists(), "the sweep ended before it was interrupted"
    if how == signal.SIGINT:
        assert process.returncode == 130, stderr
        assert "run the same command again to resume" in stderr
        assert "Traceback" not in stderr
    else:
        assert process.returncode == -signal.SIGKILL
    kept = sum(pq.read_table(p).num_rows for p in parts.glob("part-*.parquet"))
    assert 0 < kept < 48
    resumed = _sweep(out)
    assert f"resuming: {kept} of 48 runs" in resumed.stdout
    assert f"({48 - kept} flown in this process" in resumed.stdout
    return resumed


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_an_interrupted_sweep_resumes_to_the_same_rows(tmp_path: Path, how) -> None:
    (tmp_path / "whole").mkdir()
    (tmp_path / "cut").mkdir()
    whole = tmp_path / "whole" / "s.parquet"
    cut = tmp_path / "cut" / "s.parquet"
    done = _sweep(whole)
    assert "48 rows in" in done.stdout and " of 48 runs missed a claim" in done.stdout
    _interrupt(cut, how)
    assert not cut.with_name("s.parquet.parts").exists()
    a, b = pq.read_table(whole), pq.read_table(cut)
    assert a.num_rows == 48 and a.equals(b)
    assert a.schema.metadata == b.schema.metadata
    again = _sweep(cut)
    assert "holds this sweep, complete: nothing to fly" in again.stdout


def test_a_dask_sweep_gives_the_rows_of_one_process(tmp_path: Path) -> None:
    here, dask = tmp_path / "here.parquet", tmp_path / "dask.parquet"
    args = ["--runs", "6", "--chunk-runs", "2", "--random", "FORM_K1=0.02:0.08", "--samples", "2"]
    _sweep(here, *args)
    done = _sweep(dask, *args, "--workers", "2")
    assert "flown on a local Dask cluster of 2 workers" in done.stdout
    a, b = pq.read_table(here), pq.read_table(dask)
    assert a.num_rows == 2 * 2 * 6
    assert a.equals(b)


def test_a_sweep_on_a_running_cluster(tmp_path: Path) -> None:
    """docs/metrics.md's commands: `dask scheduler`, `dask worker`, then `--scheduler`."""
    from distributed import Client

    port = free_port_block(1)
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    commands = [
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        [dask, "worker", address, "--host", "127.0.0.1", "--nworkers", "2", "--nthreads", "1"]
        + ["--no-dashboard"],
    ]
    services = []
    try:
        for k, command in enumerate(commands):
            log = open(tmp_path / f"service{k}.log", "w")  # noqa: SIM115 (closed below)
            services.append((subprocess.Popen(command, stdout=log, stderr=log), log))
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=120)
        args = ["--runs", "8", "--chunk-runs", "2"]
        here, there = tmp_path / "here.parquet", tmp_path / "there.parquet"
        _sweep(here, *args)
        done = _sweep(there, *args, "--scheduler", address)
        assert f"flown on the Dask cluster at {address}" in done.stdout
        assert pq.read_table(here).equals(pq.read_table(there))
    finally:
        for process, log in reversed(services):
            process.terminate()
            try:
                process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            log.close()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--grid", "wind.speed=[1, 2]", "--out", "s.parquet"], "wind.speed: unknown key"),
        (["--grid", "wind.scale=[1, nan]", "--out", "s.parquet"], "nan is not a finite number"),
        (["--random", "FORM_K1=-1:1", "--samples", "2", "--out", "s.parquet"], "FORM_K1"),
        (["--grid", "links.profile=['esp32']", "--out", "s.parquet"], "perfect network"),
        (["--grid", "wind.scale=[1, 2]"], "need --out FILE"),
        (["--out", "s.parquet", "--json", "x.json"], "--json is for a single batch"),
        (["--out", "s.parquet", "--workers", "0"], "--workers: 0 must be an integer"),
        (["--out", "s.parquet", "--chunk-runs", "1"], "--chunk-runs: 1 must be an integer"),
    ],
)
def test_bad_sweep_input_exits_2_naming_it(tmp_path: Path, args, message) -> None:
    done = _formation("sim", "paper", *args, cwd=tmp_path)
    assert done.returncode == 2, done.stdout + done.stderr
    assert message in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "s.parquet").exists()
