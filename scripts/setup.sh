#!/usr/bin/env bash
# Create .venv (if needed) and install the project with its test extras into it.
# Sourced by run.sh and test.sh; safe to run repeatedly.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
if [ ! -x "$root/.venv/bin/python" ]; then
    "$python" -m venv "$root/.venv"
fi
# shellcheck disable=SC1091
. "$root/.venv/bin/activate"
if ! python -c "import formation_cli, numba, cvxpy, pymavlink, viser, pytest, mypy" 2>/dev/null \
    || [ "$root/pyproject.toml" -nt "$root/.venv/.installed" ]; then
    python -m pip install --quiet --upgrade pip
    python -m pip install --quiet -e "$root[test]"
    touch "$root/.venv/.installed"
fi
# MAVProxy for tests/test_mavproxy.py without its GUI extras (headless it needs only pyserial)
python -c "import serial, importlib.metadata as m; assert m.version('MAVProxy') == '1.8.75'" \
    2>/dev/null || python -m pip install --quiet --no-deps mavproxy==1.8.75 pyserial==3.5
