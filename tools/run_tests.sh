#!/usr/bin/env bash
# The test suite. Each run isolates its ROS graph (own ROS_DOMAIN_ID, localhost-only
# discovery; see test/conftest.py). Extra arguments go to pytest; without a test path
# among them the whole test/ folder runs, on ROBOT_IMPEDANCE_TEST_WORKERS pytest-xdist
# workers (default 2, a module per worker at a time: its module-scoped node fixtures
# start once; each worker claims its own ROS domain; 0 or 1 runs in one process).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/tools/venv.sh"
cd "$ROOT"
for a in "$@"; do
  case "$a" in test/*|*.py|*::*) exec python -m pytest -q -p no:cacheprovider "$@";; esac
done
workers="${ROBOT_IMPEDANCE_TEST_WORKERS:-2}"
# One ROS domain forced for the run (ROBOT_IMPEDANCE_TEST_DOMAIN): one process, or the
# workers' nodes would meet on it.
if [ -n "${ROBOT_IMPEDANCE_TEST_DOMAIN:-}" ]; then workers=1; fi
if [ "$workers" = auto ] || { [ "$workers" -eq "$workers" ] 2>/dev/null && [ "$workers" -gt 1 ]; }; then
  exec python -m pytest -q -p no:cacheprovider -n "$workers" --dist loadfile "$@" test
fi
exec python -m pytest -q -p no:cacheprovider "$@" test
