#!/usr/bin/env bash
# The test suite: lint, the type check (mypy, configured in pyproject.toml), then every test
# (unit, property, protocol, end-to-end, browser, the documented commands). The system
# Chromium the browser tests need is checked first (and installed with apt when run as
# root): a missing one stops the run at once, in one line.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/need_chromium.sh"
. "$root/scripts/setup.sh"
cd "$root"
ruff check .
ruff format --check firmware_model sitl gcs formation_cli formation_sitl tests benchmarks scripts
mypy
python -m pytest "$@"
