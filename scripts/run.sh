#!/usr/bin/env bash
# The main job: `formation demo` - the SITL (lab scenario, five FCs behind ESP32-like links,
# Vicon stream), the ground station and the live 3D web view; it prints the view's URL,
# flies the formation mission and runs until Ctrl-C, then prints the metrics against the
# scenario's thresholds (exit 1 on a miss). Extra arguments go to `formation demo`, e.g.
# `--headless --duration 60` or `--scenario paper`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
. "$root/scripts/setup.sh"
cd "$root"
formation demo "$@"
