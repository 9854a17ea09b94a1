"""The fuzz and kill -9 campaigns (benchmarks/fuzz_campaign.py, benchmarks/kill9_campaign.py)
in small configurations: the same scripts and checks as the measured runs in
docs/reliability.md, at 10^4 datagrams per target and 6 kills
(two of each action)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_fuzz_campaign_of_ten_thousand_datagrams_per_target_finds_no_problem(
    tmp_path: Path,
) -> None:
    out = tmp_path / "fuzz.json"
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / "fuzz_campaign.py"), "--datagrams", "10000",
         "--warmup", "2000", "--settle-s", "3", "--after-s", "2", "--no-check-formation",
         "--seed", "3", "--json", str(out)],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    summary = json.loads(out.read_text())
    assert summary["problems"] == [], done.stdout[-3000:]
    assert done.returncode == 0
    assert {name: p["sent"] for name, p in summary["phases"].items()} == dict.fromkeys(
        ("fc", "gcs", "vicon"), 10000
    )
    assert summary["monitor"]["samples"] > 0 and summary["answers_after"] == dict.fromkeys(
        ("fc", "gcs", "vicon"), True
    )
    fc3 = next(e for e in summary["fc_endpoints"] if e["sysid"] == 3)
    assert fc3["malformed"] > 0 and sum(fc3["dropped"].values()) > 0  # the fuzz got there


def test_kill9_campaign_of_six_kills_leaves_every_item_old_or_new(tmp_path: Path) -> None:
    out = tmp_path / "kill9.json"
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / "kill9_campaign.py"), "--iterations", "6",
         "--seed", "5", "--flash-dir", str(tmp_path / "flash"), "--json", str(out)],
        capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    summary = json.loads(out.read_text())
    assert summary["problems"] == 0 and done.returncode == 0, done.stdout[-3000:]
    assert summary["tmp_after_boot"] == 0
    assert [r["action"] for r in summary["results"]] == ["params", "mission", "key"] * 2
    keys = [r for r in summary["results"] if r["action"] == "key"]
    assert [r["mode"] for r in keys] == ["uniform", "at_write"]
    assert all(r["stored_key"] in (r["old"], r["new"]) for r in keys)
    assert summary["results"][3]["refuses_other_key"] is True  # (after the key change)
