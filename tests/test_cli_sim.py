"""``formation sim`` as a user runs it: a real subprocess, JSON, figures and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from sitl.batch.metrics import METRIC_KEYS


def _formation(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "formation_cli.main", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_sim_prints_a_table_writes_json_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "metrics.json"
    plots = tmp_path / "plots"
    done = _formation("sim", "paper", "--json", str(out), "--plots", str(plots), "--check")
    assert done.returncode == 0, done.stderr
    assert "path>30s m" in done.stdout
    doc = json.loads(out.read_text())
    assert doc["scenario"] == "paper"
    assert doc["sim_time_s"] == 120.0 and doc["wall_time_s"] > 0
    assert [f["id"] for f in doc["followers"]] == [2, 3, 4, 5]
    for follower in doc["followers"]:
        assert set(METRIC_KEYS) <= set(follower)
    figures = sorted(p.name for p in plots.glob("*.png"))
    assert {"fig05_arc.png", "fig08_triggers.png", "fig09_paths.png"} <= set(figures)
    assert {"fig10_path.png", "fig11_speed_turn.png"} <= set(figures)
    assert all((plots / f).stat().st_size > 10_000 for f in figures)


def test_sim_monte_carlo_prints_distributions(tmp_path: Path) -> None:
    out = tmp_path / "mc.json"
    done = _formation("sim", "lab", "--runs", "4", "--seed", "2", "--json", str(out))
    assert done.returncode == 0, done.stderr
    assert "nominal run (the scenario as written):" in done.stdout
    assert "distribution over the 4 randomised runs" in done.stdout
    assert json.loads(out.read_text())["distribution"][0]["triggers"]["mean"] > 0


def test_check_fails_when_a_threshold_is_missed() -> None:
    done = _formation("sim", "paper", "--set", "FORM_HDG_MODE=1", "--check")
    assert done.returncode == 1
    assert "threshold missed (nominal run): vehicle 4: path error" in done.stdout


def test_bad_input_is_an_error_naming_the_key_not_a_traceback() -> None:
    done = _formation("sim", "paper", "--set", "wind.speed=3")
    assert done.returncode == 2
    assert "wind.speed: unknown key" in done.stderr
    assert "Traceback" not in done.stderr
    done = _formation("sim", "paper", "--runs", "0")
    assert done.returncode == 2 and "--runs" in done.stderr
