#!/usr/bin/env bash
# The browser tests need a system Chromium (Playwright never downloads one). Check for it
# first, so that a machine without it learns so at once, in one line, and not after minutes
# of tests: install it with apt where this script may (root, the default path, apt-get
# present, as .ci/run does), otherwise stop with the command to run.
# The path is $FORMATION_CHROMIUM (tests/browser_harness.py reads the same), default
# /usr/bin/chromium. Exit 0: it is there; 1: it is missing and could not be installed.
set -euo pipefail
chromium="${FORMATION_CHROMIUM:-/usr/bin/chromium}"
[ -x "$chromium" ] && exit 0
if [ "$chromium" = /usr/bin/chromium ] && [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
    echo "scripts/test.sh: $chromium is missing: installing it (apt-get install -y chromium)" >&2
    { apt-get update -qq && apt-get install -y -qq chromium >/dev/null; } || true
    [ -x "$chromium" ] && exit 0
fi
echo "scripts/test.sh: the browser tests need Chromium at $chromium; run: sudo apt-get install -y chromium (or set FORMATION_CHROMIUM to its path)" >&2
exit 1
