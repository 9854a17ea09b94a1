"""Issue 14 rows 6, 8 and 10: CLI papercuts, packaging, the Chromium check of the test script.

Each test is a regression of one row: ``formation sitl --vehicles 7`` says what is wrong,
a closed stdout is not an error, every option has help (with the port defaults and their
environment variables), the SITL says what it does before it is ready, the port variables
are checked, the shipped example mission is found from anywhere, cvxpy is an extra with a
clear message, pymavlink is a range, the web view's upload error names the uploaded file,
and ``scripts/test.sh`` stops at once, in one line, without Chromium.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sitl_harness import free_port_block

from formation_cli.main import build_parser
from formation_cli.mission_cmd import EXAMPLES, mission_path

ROOT = Path(__file__).resolve().parents[1]
FORMATION = [sys.executable, "-m", "formation_cli.main"]


def _formation(*args: str, env: dict | None = None, timeout_s: float = 120.0):
    return subprocess.run(
        [*FORMATION, *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env={**os.environ, **(env or {})},
    )


def test_a_vehicle_count_that_is_not_whole_formations_is_refused_by_name() -> None:
    for count in ("7", "0", "255"):
        done = _formation("sitl", "--vehicles", count, "--vicon-port", "0", timeout_s=30)
        assert done.returncode == 2, done.stderr
        assert "argument --vehicles" in done.stderr and "multiple of 5 in 5-250" in done.stderr
        assert "SITL starting" not in done.stderr and "Traceback" not in done.stderr


def _options(parser: argparse.ArgumentParser, name: str):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, child in action.choices.items():
                yield from _options(child, f"{name} {sub}")
        elif not isinstance(action, argparse._HelpAction):
            yield name, action


def test_every_option_of_every_command_has_help_and_the_ports_name_their_defaults() -> None:
    missing = [
        (cmd, a.option_strings or a.dest) for cmd, a in _options(build_parser(), "formation")
        if not a.help
    ]  # fmt: skip
    assert missing == []
    sitl = _formation("sitl", "--help", timeout_s=30).stdout
    for text in ("(14550, or $FORMATION_GCS_PORT)", "(14540, or $FORMATION_API_BASE)",
                 "(18570, or $FORMATION_LOCAL_BASE)", "(51001, or $FORMATION_VICON_PORT)",
                 "seed of every random stream", "(.sitl-flash)"):  # fmt: skip
        assert text in " ".join(sitl.split()), sitl


def test_a_closed_stdout_ends_a_command_quietly() -> None:
    """``formation ... | head``: the reader is gone before the table is printed."""
    proc = subprocess.Popen([*FORMATION, "sim", "paper"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)  # fmt: skip
    proc.stdout.close()
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert b"Broken pipe" not in err and b"Traceback" not in err and b"error" not in err, err


def test_the_sitl_says_what_it_does_before_it_is_ready(tmp_path: Path) -> None:
    base = free_port_block(11)
    done = _formation(
        "sitl", "--duration", "0.5", "--vicon-port", "0", "--api-base", str(base),
        "--local-base", str(base + 5), "--gcs-port", str(base + 10),
        "--flash-dir", str(tmp_path / "flash"),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stderr.startswith("SITL starting: loading the compiled kernels"), done.stderr
    assert done.stdout.startswith("SITL ready")


def test_the_port_variables_move_the_defaults_and_bad_ones_are_refused(tmp_path: Path) -> None:
    base = free_port_block(11)
    env = {"FORMATION_API_BASE": str(base), "FORMATION_LOCAL_BASE": str(base + 5),
           "FORMATION_GCS_PORT": str(base + 10), "FORMATION_VICON_PORT": "0"}  # fmt: skip
    done = _formation("sitl", "--duration", "0.2", "--flash-dir", str(tmp_path), env=env)
    assert done.returncode == 0, done.stderr
    assert f"API 127.0.0.1:{base}-{base + 4}, telemetry to 127.0.0.1:{base + 10}" in done.stdout
    bad = _formation("cmd", "arm", env={"FORMATION_API_BASE": "14540x"}, timeout_s=30)
    assert bad.returncode == 2, bad.stderr
    assert "FORMATION_API_BASE='14540x' is not a port number 1-65535" in bad.stderr


def test_the_shipped_example_mission_is_found_from_any_directory(tmp_path, monkeypatch) -> None:
    """README: ``formation mission upload examples/lab_mission.toml`` from a pip install
    (no examples/ here): the copy shipped in the package is used, and said so."""
    monkeypatch.chdir(tmp_path)
    assert mission_path(Path("examples/lab_mission.toml")) == EXAMPLES / "lab_mission.toml"
    assert mission_path(Path("lab_mission.toml")) == EXAMPLES / "lab_mission.toml"
    own = tmp_path / "examples"
    own.mkdir()
    (own / "lab_mission.toml").write_text("center_x_m = 1.0\n")
    assert mission_path(Path("examples/lab_mission.toml")) == Path("examples/lab_mission.toml")
    assert mission_path(Path("elsewhere/lab_mission.toml")) == Path("elsewhere/lab_mission.toml")
    assert (ROOT / "examples" / "lab_mission.toml").resolve() == EXAMPLES / "lab_mission.toml"


def _pyproject() -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_packaging_ships_the_examples_and_keeps_cvxpy_and_pymavlink_optional_or_ranged() -> None:
    project = _pyproject()
    deps = project["project"]["dependencies"]
    assert not any(d.startswith("cvxpy") for d in deps), deps
    (pymavlink,) = [d for d in deps if d.startswith("pymavlink")]
    assert "==" not in pymavlink, pymavlink
    extras = project["project"]["optional-dependencies"]
    assert any(d.startswith("cvxpy") for d in extras["design"])
    assert "formation-sitl[design]" in extras["test"]  # the suite runs the LMI tests
    data = project["tool"]["setuptools"]["package-data"]["formation_cli"]
    assert "examples/*.toml" in data and (EXAMPLES / "lab_mission.toml").is_file()


def test_the_gain_design_without_cvxpy_says_how_to_install_it(monkeypatch) -> None:
    import numpy as np

    from firmware_model import gain_design as gd

    monkeypatch.setitem(sys.modules, "cvxpy", None)  # as if it were not installed
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'formation-sitl\[design\]'"):
        gd.design_hinf_gain(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]))


def test_the_web_views_upload_error_names_the_uploaded_file() -> None:
    from gcs.operator import MissionFileError
    from gcs.web.controls import mission_from_upload

    good = (EXAMPLES / "lab_mission.toml").read_bytes()
    assert mission_from_upload("lab.toml", good).semi_major_m == 3.0
    bad = good.replace(b"altitude_m = 1.5", b"altitude_m = -1")
    with pytest.raises(MissionFileError, match=r"^my mission\.toml:9: altitude_m must be"):
        mission_from_upload("my mission.toml", bad)
    with pytest.raises(MissionFileError, match=r"^x\.waypoints:1: empty file"):
        mission_from_upload("some/dir/x.waypoints", b"")  # the name only, never a path
    with pytest.raises(MissionFileError, match=r"^notes\.pdf: unknown mission file type"):
        mission_from_upload("notes.pdf", b"%PDF")
    with pytest.raises(MissionFileError, match=r"^m\.toml: not UTF-8"):
        mission_from_upload("m.toml", b"\xff\xfe")


def test_the_test_script_stops_at_once_in_one_line_without_chromium() -> None:
    env = {**os.environ, "FORMATION_CHROMIUM": "/nonexistent/chromium"}
    t0 = time.monotonic()
    done = subprocess.run(["bash", str(ROOT / "scripts" / "test.sh")], capture_output=True,
                          text=True, env=env, timeout=60)  # fmt: skip
    assert done.returncode == 1 and time.monotonic() - t0 < 10.0
    assert done.stdout == ""
    (line,) = done.stderr.splitlines()
    assert "/nonexistent/chromium" in line and "sudo apt-get install -y chromium" in line
    present = {**os.environ, "FORMATION_CHROMIUM": sys.executable}  # any executable
    ok = subprocess.run(["bash", str(ROOT / "scripts" / "need_chromium.sh")],
                        capture_output=True, text=True, env=present, timeout=30)  # fmt: skip
    assert ok.returncode == 0 and ok.stderr == ""
