#!/usr/bin/env bash
# The wheel as a user gets it (issue 16): build it, install it into a fresh venv outside
# the source tree with only pytest, pytest-xdist and mavsdk from the package index, then
# from there: a ten-line user test of the sitl_fleet / sitl_vehicle fixtures (pymavlink and
# MAVSDK) alone and under `pytest -n 2`, the guide's example tests as shipped in the wheel,
# `formation sim paper --check` and a short `formation demo --headless`. Any failure stops
# the run with a non-zero exit (CI: .ci/run calls this after the test suite).
# Usage: bash scripts/check_wheel.sh [WORK_DIR]   (default: a temporary folder, removed)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
if [ $# -ge 1 ]; then
    work="$1"
    mkdir -p "$work"
else
    work="$(mktemp -d -t formation-wheel-XXXXXX)"
    trap 'rm -rf "$work"' EXIT
fi
unset PYTHONPATH VIRTUAL_ENV  # nothing of the source tree or another venv may leak in
export NUMBA_CACHE_DIR="$work/numba-cache"  # compiled afresh, as on a user's first run
step() { echo "check_wheel: $*" >&2; }
fail() { echo "check_wheel: FAILED: $*" >&2; exit 1; }

step "building the wheel"
"$python" -m pip wheel --quiet --no-deps --wheel-dir "$work/dist" "$root" || fail "pip wheel"
wheel="$(ls "$work"/dist/formation_sitl-*.whl)"
step "a fresh venv with $(basename "$wheel"), pytest, pytest-xdist, mavsdk"
"$python" -m venv "$work/venv" || fail "venv"
venv_python="$work/venv/bin/python"
"$venv_python" -m pip install --quiet "$wheel" pytest pytest-xdist mavsdk || fail "pip install"

user="$work/user"  # outside the source tree: only the installed package is importable
mkdir -p "$user"
cd "$user"
"$venv_python" - <<'PY' || fail "the wheel's contents"
import importlib.metadata as md
from pathlib import Path

import formation_cli, sitl, formation_sitl.testing
from firmware_model.mavlink import dialect
from sitl.links.profile import load_profile
from sitl.scenario import load_scenario

assert "site-packages" in formation_sitl.testing.__file__, formation_sitl.testing.__file__
plugins = [e.value for e in md.entry_points(group="pytest11") if e.dist.name == "formation-sitl"]
assert plugins == ["formation_sitl.testing.plugin"], plugins
for name in ("lab", "paper"):
    load_scenario(name)
for name in ("ideal", "esp32", "esp32-powersave", "degraded"):
    load_profile(name)
assert dialect.MAVLINK_MSG_ID_FORMATION_STATUS
examples = Path(formation_cli.__file__).parent / "examples"
assert sorted(p.name for p in examples.glob("test_example_*.py")) == [
    "test_example_endpoint.py", "test_example_faults.py", "test_example_mavsdk.py",
    "test_example_pymavlink.py",
]
print("wheel contents: dialect, scenarios, link profiles, examples, pytest11 plugin")
PY

cat > test_user.py <<'PY'
from mavsdk import ComponentType, Configuration, Mavsdk
from pymavlink import mavutil


def test_pymavlink(sitl_vehicle):
    link = mavutil.mavlink_connection(sitl_vehicle.pymavlink, source_system=255)
    link.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert link.recv_match(type="HEARTBEAT", blocking=True, timeout=10).get_srcSystem() == 1


def test_mavsdk(sitl_fleet):
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mavsdk.add_any_connection(sitl_fleet.vehicle(2).mavsdk)
    assert mavsdk.first_autopilot(10.0).is_connected()
    mavsdk.destroy()
PY
pytest=("$venv_python" -m pytest -q -p no:cacheprovider)
step "the user test, alone (the first SITL start compiles the kernels)"
"${pytest[@]}" test_user.py || fail "the user test"
step "the user test under pytest -n 2"
"${pytest[@]}" -n 2 test_user.py || fail "the user test under -n 2"
step "the guide's examples, as shipped"
cp "$("$venv_python" -c 'import formation_cli, pathlib; print(pathlib.Path(formation_cli.__file__).parent / "examples")')"/test_example_*.py .
"${pytest[@]}" -n 2 test_example_*.py || fail "the examples"
step "formation sim paper --check"
"$work/venv/bin/formation" sim paper --check > sim.txt || { cat sim.txt; fail "formation sim paper"; }
step "formation demo --headless (60 s simulated at 4x, on free ports)"
base="$("$venv_python" -c 'from formation_sitl.testing import reserve_ports; print(reserve_ports(13).base)')"
"$work/venv/bin/formation" demo --headless --duration 60 --speed 4 --api-base "$base" \
    --local-base $((base + 5)) --gcs-port $((base + 10)) --vicon-port $((base + 11)) \
    --control-port $((base + 12)) > demo.txt 2>&1 || { tail -40 demo.txt; fail "formation demo --headless"; }
grep -q "all thresholds met" demo.txt || { tail -40 demo.txt; fail "demo thresholds"; }
step "all passed"
