#!/usr/bin/env bash
# The test suite. Each run isolates its ROS graph (own ROS_DOMAIN_ID, localhost-only
# discovery; see test/conftest.py). Extra arguments go to pytest; without a test path
# among them the whole test/ folder runs.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$ROOT/tools/venv.sh"
cd "$ROOT"
for a in "$@"; do
  case "$a" in test/*|*.py|*::*) exec python -m pytest -q -p no:cacheprovider "$@";; esac
done
exec python -m pytest -q -p no:cacheprovider "$@" test
